//! Reliability scenario 7, bad files and arguments: the real `learner`, `controller-rt` and
//! `sim-plant` binaries are run over a table of malformed or incomplete configuration files,
//! model files, JSON problems, damaged datasets and bad flags.
//!
//! Every case must end by itself with the expected exit code (2 for bad input; 0 where the input
//! is damaged data that is reported and worked around), a message that names what was wrong
//! (the file, and for configuration files the line and the field), and no panic. The test prints
//! how many bad inputs it tried (the figure of the reliability table).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hil_tests::workspace_bin;
use learner::dataset::Dataset;
use shared_types::{EpisodeEnd, EpisodeRecord, Zeroed};

/// One bad input and what must come of it.
struct Case {
    name: &'static str,
    bin: &'static str,
    args: Vec<String>,
    code: i32,
    /// Substrings stderr must contain.
    says: Vec<String>,
}

/// What a case did: exit code and stderr.
struct Outcome {
    code: Option<i32>,
    stderr: String,
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("armlearn_bad_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn repo_file(rel: &str) -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)).unwrap()
}

/// Runs a binary with stdout discarded and stderr captured, killing it after `limit`.
fn run(bin: &str, args: &[String], dir: &Path, limit: Duration) -> Outcome {
    let exe = workspace_bin(bin).unwrap();
    let err_path = dir.join(format!("stderr-{}.txt", std::process::id()));
    let err = std::fs::File::create(&err_path).unwrap();
    let mut child = Command::new(exe)
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .unwrap();
    let start = Instant::now();
    let code = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s.code();
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let stderr = std::fs::read_to_string(&err_path).unwrap_or_default();
    Outcome { code, stderr }
}

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

/// The line (1-based) of the first line of `text` containing `needle`.
fn line_of(text: &str, needle: &str) -> usize {
    text.lines().position(|l| l.contains(needle)).unwrap() + 1
}

/// Writes `text` as `name` in `dir` and returns the path as a string.
fn write(dir: &Path, name: &str, text: impl AsRef<[u8]>) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

fn record(id: u64) -> Box<EpisodeRecord> {
    let mut r = EpisodeRecord::new_boxed();
    r.episode_id = id;
    r.policy_id = 1;
    r.request_id = 1;
    r.horizon = 20;
    r.steps = 20;
    r.dx = 4;
    r.du = 2;
    r.end = EpisodeEnd::Complete as u32;
    for t in 0..20 {
        r.x[t][0] = id as f64 + 0.1 * t as f64;
        r.u[t][1] = -(t as f64);
    }
    r
}

/// A run directory with a valid configuration and a dataset of `n` episodes; returns the
/// directory and the dataset's bytes.
fn run_dir_with_dataset(root: &Path, name: &str, n: u64) -> (PathBuf, Vec<u8>) {
    let d = root.join(name);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(
        d.join("config.toml"),
        repo_file("config/learn_pointmass.toml"),
    )
    .unwrap();
    let p = d.join("episodes.dat");
    let (mut ds, _) = Dataset::open(&p).unwrap();
    for i in 1..=n {
        ds.append(&record(i)).unwrap();
    }
    drop(ds);
    let bytes = std::fs::read(&p).unwrap();
    (d, bytes)
}

/// A case that gives `bin` the file `name` (written with `text`) through `args(file)`; the message
/// must name the file too.
fn file_case(
    dir: &Path,
    name: &'static str,
    text: &str,
    bin: &'static str,
    args: fn(&str) -> Vec<String>,
    says: Vec<String>,
) -> Case {
    let f = write(dir, &format!("{name}.toml"), text);
    let mut says = says;
    says.push(f.clone());
    Case {
        name,
        bin,
        args: args(&f),
        code: 2,
        says,
    }
}

fn config_cases(dir: &Path) -> Vec<Case> {
    let learn = repo_file("config/learn_pointmass.toml");
    let ctrl = repo_file("config/pointmass.toml");
    let mut cases = Vec::new();
    let mut learner_case = |name: &'static str, text: String, says: Vec<String>| {
        let args = |f: &str| s(&["run", "--config", f, "--run-dir", "rd"]);
        cases.push(file_case(dir, name, &text, "learner", args, says));
    };
    let t = learn.replace("iterations = 10", "iterations = \"ten\"");
    let l = line_of(&t, "\"ten\"");
    learner_case(
        "learner_wrong_type",
        t,
        vec![format!(":{l}:"), "field `run.iterations`".into()],
    );
    let t = learn.replace("token = 4343\n", "");
    learner_case("learner_missing_field", t, s(&["field `run.token`"]));
    let t = learn.replace("horizon = 100", "horizn = 100");
    let l = line_of(&t, "horizn");
    learner_case(
        "learner_unknown_field",
        t,
        vec![format!(":{l}:"), "field `task.horizn`".into()],
    );
    let t = learn.replace("\ndt = 0.05\n", "\ndt = -1.0\n");
    let l = line_of(&t, "dt = -1.0");
    learner_case(
        "learner_bad_value",
        t,
        vec![format!(":{l}: field `task.dt`")],
    );
    let t = learn.replace("reset_q = [0.0, 5.0]", "reset_q = [0.0, nan]");
    let l = line_of(&t, "nan]");
    learner_case(
        "learner_nan",
        t,
        vec![format!(":{l}: field `conditions[0].reset_q[1]`")],
    );
    let t = learn.replace("heartbeat_timeout_s = 10.0", "heartbeat_timeout_s = inf");
    learner_case(
        "learner_infinite_timeout",
        t,
        s(&["field `run.heartbeat_timeout_s`"]),
    );
    for (name, to) in [
        ("learner_zero_init_var", "init_var = 0.0"),
        ("learner_negative_init_var", "init_var = -1.0"),
    ] {
        let t = learn.replace("init_var = 5.0", to);
        let l = line_of(&t, to);
        learner_case(
            name,
            t,
            vec![format!(":{l}: field `initial_controller.init_var`")],
        );
    }
    let t = learn.replace("reset_q = [0.0, 5.0]", "reset_q = [0.0, -5.0]");
    let l = line_of(&t, "reset_q = [0.0, -5.0]");
    learner_case(
        "learner_reset_q_beyond_the_limits",
        t,
        vec![
            format!(":{l}: field `conditions[0].reset_q`"),
            "outside the plant's position limits".into(),
        ],
    );
    let t = learn.replace("target_q = [5.0, 20.0]", "target_q = [25.0, 20.0]");
    let l = line_of(&t, "target_q = [25.0");
    learner_case(
        "learner_target_q_beyond_the_limits",
        t,
        vec![format!(":{l}: field `conditions[0].target_q`")],
    );
    let t = learn.replace("reset_q = [0.0, 5.0]", "reset_q = [0.0]");
    learner_case(
        "learner_wrong_length",
        t,
        s(&["field `conditions[0].reset_q`"]),
    );
    let t = learn.replace("wu = [5e-5, 5e-5]", "wu = [5e-5, 5e-5]\nwv = 1");
    learner_case(
        "learner_unknown_field_in_array_table",
        t,
        s(&["field `cost.terms[0].wv`"]),
    );
    let t = learn.replace("[task]", "[task");
    let l = line_of(&t, "[task");
    learner_case("learner_unclosed_table", t, vec![format!(":{l}:")]);
    let cut = learn.find("\nhorizon = 100").unwrap() + 1;
    learner_case(
        "learner_truncated",
        learn[..cut].to_string(),
        s(&["missing field", "field `task.horizon`"]),
    );
    let cut = learn.find("\nhorizon = 100").unwrap() + 4;
    learner_case(
        "learner_truncated_in_a_key",
        learn[..cut].to_string(),
        s(&["field `task.hor`", "expected `=`"]),
    );
    learner_case("learner_empty", String::new(), s(&["field `run`"]));
    let t = learn.replace("prefix = \"armlearn\"", "prefix = \"bad prefix\"");
    let l = line_of(&t, "bad prefix");
    learner_case(
        "learner_bad_prefix",
        t,
        vec![format!(":{l}: field `run.prefix`")],
    );
    // Not UTF-8 (written as bytes below, over the text case's file).
    learner_case("learner_binary", String::new(), s(&["UTF-8"]));
    write(dir, "learner_binary.toml", b"\xff\xfe\x00\x01[run]\x80");
    cases.push(Case {
        name: "learner_missing_file",
        bin: "learner",
        args: s(&["run", "--config", "no-such.toml", "--run-dir", "rd"]),
        code: 2,
        says: s(&["no-such.toml", "cannot read"]),
    });

    let mut ctrl_case = |name: &'static str, text: String, says: Vec<String>| {
        let args = |f: &str| s(&["--config", f, "--duration", "1"]);
        cases.push(file_case(dir, name, &text, "controller-rt", args, says));
    };
    let t = ctrl.replace("token = 4343", "token = \"x\"");
    let l = line_of(&t, "\"x\"");
    ctrl_case(
        "controller_wrong_type",
        t,
        vec![format!(":{l}:"), "field `run.token`".into()],
    );
    let t = ctrl.replace("rate_hz = 100.0", "rate_hz = 0.0");
    let l = line_of(&t, "rate_hz = 0.0");
    ctrl_case(
        "controller_bad_value",
        t,
        vec![format!(":{l}:"), "field `timing.rate_hz`".into()],
    );
    let t = ctrl.replace("spin_us = 200", "spin_us = 200\nspin_ns = 3");
    let l = line_of(&t, "spin_ns");
    ctrl_case(
        "controller_unknown_field",
        t,
        vec![format!(":{l}:"), "field `timing.spin_ns`".into()],
    );
    let t = ctrl.replace("spin_us = 200", "spin_us = 18446744073709551");
    let l = line_of(&t, "spin_us = 1844");
    ctrl_case(
        "controller_spin_beyond_the_period",
        t,
        vec![format!(":{l}:"), "field `timing.spin_us`".into()],
    );
    // Used to abort controller-rt inside CPU_SET (exit 134).
    let t = ctrl.replace("cpu_affinity = []", "cpu_affinity = [5000]");
    let l = line_of(&t, "cpu_affinity = [5000]");
    ctrl_case(
        "controller_cpu_beyond_the_machine",
        t,
        vec![
            format!(":{l}:"),
            "field `realtime.cpu_affinity`".into(),
            "CPU 5000 does not exist".into(),
        ],
    );
    let cut = ctrl.find("[timing]").unwrap() + 12;
    ctrl_case(
        "controller_truncated",
        ctrl[..cut].to_string(),
        s(&["missing field"]),
    );
    ctrl_case("controller_empty", String::new(), s(&["missing field"]));
    cases.push(Case {
        name: "controller_missing_file",
        bin: "controller-rt",
        args: s(&["--config", "no-such.toml"]),
        code: 2,
        says: s(&["no-such.toml: cannot read"]),
    });
    cases
}

fn model_file_cases(dir: &Path) -> Vec<Case> {
    let unknown_link = write(
        dir,
        "unknown_link.urdf",
        r#"<robot name="x"><link name="a"/><joint name="j" type="revolute"><parent link="a"/><child link="zz"/></joint></robot>"#,
    );
    let truncated = write(dir, "truncated.urdf", r#"<robot name="x"><link na"#);
    let binary = write(dir, "binary.urdf", [0u8, 159, 146, 150, 255, 1, 2]);
    let serve_cfg = write(dir, "serve.toml", "rate = \"x\"\n");
    let plant = |name, args: Vec<String>, says: Vec<String>| Case {
        name,
        bin: "sim-plant",
        args,
        code: 2,
        says,
    };
    vec![
        plant(
            "urdf_missing_file",
            s(&["serve", "--plant", "no-such.urdf", "--duration", "1"]),
            s(&["no-such.urdf"]),
        ),
        plant(
            "urdf_unknown_link",
            s(&["serve", "--plant", &unknown_link, "--duration", "1"]),
            vec![unknown_link.clone(), "zz".into()],
        ),
        plant(
            "urdf_truncated",
            s(&["inspect", "--plant", &truncated, "--q", "0"]),
            vec![truncated.clone()],
        ),
        plant(
            "urdf_binary",
            s(&["inspect", "--plant", &binary, "--q", "0"]),
            vec![binary.clone()],
        ),
        plant(
            "plant_config_unknown_field",
            s(&[
                "serve",
                "--plant",
                "arm2d",
                "--config",
                &serve_cfg,
                "--duration",
                "1",
            ]),
            vec![serve_cfg.clone(), "line 1".into(), "rate".into()],
        ),
    ]
}

fn json_cases(dir: &Path) -> Vec<Case> {
    let fixture: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&repo_file("tests/data/fixtures/gps_box2d_arm_lqr.json")).unwrap();
    let mut cases = Vec::new();
    let mut json = |name: &'static str, cmd: &str, text: String, says: &[&str]| {
        let f = write(dir, &format!("{name}.json"), text);
        cases.push(Case {
            name,
            bin: "learner",
            args: s(&[cmd, "--input", &f]),
            code: 2,
            says: s(says),
        });
    };
    json(
        "solve_not_json",
        "solve",
        "{".into(),
        &["is not a JSON object"],
    );
    json(
        "solve_array",
        "solve",
        "[1, 2]".into(),
        &["is not a JSON object"],
    );
    json("solve_empty_object", "solve", "{}".into(), &["\"prev/K\""]);
    json("fit_empty_object", "fit", "{}".into(), &["\"dyn/X\""]);
    let mut p = fixture.clone();
    p.remove("traj_info/Cm");
    json(
        "solve_missing_key",
        "solve",
        serde_json::to_string(&p).unwrap(),
        &["\"traj_info/Cm\""],
    );
    let mut p = fixture.clone();
    p.insert("traj_info/x0mu".into(), serde_json::json!([1.0, 2.0]));
    json(
        "solve_wrong_shape",
        "solve",
        serde_json::to_string(&p).unwrap(),
        &["\"traj_info/x0mu\""],
    );
    let mut p = fixture.clone();
    p.insert("eta".into(), serde_json::json!("fast"));
    json(
        "solve_string_for_number",
        "solve",
        serde_json::to_string(&p).unwrap(),
        &["\"eta\""],
    );
    let mut p = fixture.clone();
    p.insert("dyn/U".into(), serde_json::json!([[[1.0]]]));
    json(
        "fit_wrong_shape",
        "fit",
        serde_json::to_string(&p).unwrap(),
        &["\"dyn/U\""],
    );
    let mut p = fixture;
    p.insert("dyn/gmm_N".into(), serde_json::json!(-5.0));
    json(
        "fit_negative_count",
        "fit",
        serde_json::to_string(&p).unwrap(),
        &["\"dyn/gmm_N\""],
    );
    let text = write(dir, "truncated_fixture.json", "");
    let full = repo_file("tests/data/fixtures/gps_box2d_arm_lqr.json");
    std::fs::write(&text, &full[..full.len() / 2]).unwrap();
    cases.push(Case {
        name: "solve_truncated",
        bin: "learner",
        args: s(&["solve", "--input", &text]),
        code: 2,
        says: s(&["is not a JSON object", "line"]),
    });
    cases.push(Case {
        name: "solve_missing_file",
        bin: "learner",
        args: s(&["solve", "--input", "no-such.json"]),
        code: 2,
        says: s(&["cannot read no-such.json"]),
    });
    cases
}

fn flag_cases() -> Vec<Case> {
    let flag = |name, bin, args: &[&str], says: &[&str]| Case {
        name,
        bin,
        args: s(args),
        code: 2,
        says: s(says),
    };
    vec![
        flag("learner_no_subcommand", "learner", &[], &["Usage"]),
        flag("learner_unknown_subcommand", "learner", &["fly"], &["fly"]),
        flag(
            "learner_run_without_run_dir",
            "learner",
            &["run", "--config", "x.toml"],
            &["--run-dir"],
        ),
        flag(
            "learner_negative_iterations",
            "learner",
            &[
                "run",
                "--config",
                "x.toml",
                "--run-dir",
                "d",
                "--iterations",
                "-3",
            ],
            &["-3"],
        ),
        flag(
            "learner_run_bad_prefix",
            "learner",
            &[
                "run",
                "--config",
                "x.toml",
                "--run-dir",
                "d",
                "--prefix",
                "a b/..",
            ],
            &["--prefix \"a b/..\""],
        ),
        flag(
            "learner_demo_unknown_plant",
            "learner",
            &["demo", "--plant", "moon"],
            &["moon"],
        ),
        flag(
            "learner_demo_time_scale_zero",
            "learner",
            &["demo", "--time-scale", "0"],
            &["--time-scale 0"],
        ),
        flag(
            "learner_demo_time_scale_nan",
            "learner",
            &["demo", "--time-scale", "nan"],
            &["--time-scale NaN"],
        ),
        flag(
            "learner_export_unknown_format",
            "learner",
            &[
                "export",
                "--run-dir",
                "d",
                "--format",
                "csv",
                "--output",
                "x",
            ],
            &["--format csv"],
        ),
        flag(
            "learner_export_no_run",
            "learner",
            &["export", "--run-dir", "no-such-dir", "--output", "x.npz"],
            &["--run-dir no-such-dir"],
        ),
        flag(
            "learner_report_no_run",
            "learner",
            &["report", "--run-dir", "no-such-dir"],
            &["--run-dir no-such-dir"],
        ),
        flag(
            "controller_bad_duration",
            "controller-rt",
            &["--config", "x.toml", "--duration", "abc"],
            &["--duration"],
        ),
        flag("controller_no_config", "controller-rt", &[], &["--config"]),
        flag(
            "plant_zero_rate",
            "sim-plant",
            &[
                "serve",
                "--plant",
                "arm2d",
                "--rate",
                "0",
                "--duration",
                "1",
            ],
            &["--rate"],
        ),
        flag(
            "plant_no_token",
            "sim-plant",
            &["serve", "--plant", "arm2d", "--duration", "1"],
            &["--token", "run.token"],
        ),
        flag(
            "plant_wrong_joint_count",
            "sim-plant",
            &["inspect", "--plant", "arm2d", "--q", "0"],
            &["--q"],
        ),
        flag(
            "plant_nan_joint",
            "sim-plant",
            &["inspect", "--plant", "arm2d", "--q", "0,nan"],
            &["not finite"],
        ),
    ]
}

/// Damaged datasets read by `learner export` and `learner report`: reported, the intact episodes
/// used, and the file left as it is (a reader may run while a run appends).
fn reader_case(name: &'static str, run_dir: &Path, export: bool, code: i32, says: &[&str]) -> Case {
    let d = run_dir.display().to_string();
    let args = if export {
        let out = format!("{name}.npz");
        s(&["export", "--run-dir", &d, "--output", &out])
    } else {
        s(&["report", "--run-dir", &d])
    };
    Case {
        name,
        bin: "learner",
        args,
        code,
        says: s(says),
    }
}

fn dataset_cases(dir: &Path) -> Vec<(Case, PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut damage = |name, n, edit: &dyn Fn(&mut Vec<u8>), export, code, says: &[&str]| {
        let (d, mut bytes) = run_dir_with_dataset(dir, name, n);
        edit(&mut bytes);
        std::fs::write(d.join("episodes.dat"), &bytes).unwrap();
        let case = reader_case(name, &d, export, code, says);
        out.push((case, d.join("episodes.dat"), bytes));
        d
    };
    let says = [
        "episodes.dat: damaged",
        "4 intact episodes",
        "torn",
        "wrote 4 episodes",
    ];
    let torn = |b: &mut Vec<u8>| b.truncate(b.len() - 7);
    damage("dataset_truncated_export", 5, &torn, true, 0, &says);
    let flip = |b: &mut Vec<u8>| {
        let at = b.len() / 2;
        b[at] ^= 0x04;
    };
    let says = [
        "damaged bytes skipped",
        "4 intact episodes",
        "wrote 4 episodes",
    ];
    damage("dataset_bit_flip_export", 5, &flip, true, 0, &says);
    let says = ["damaged bytes skipped", "4 intact episodes"];
    damage("dataset_bit_flip_report", 5, &flip, false, 0, &says);
    // Garbage behind the file header: no frame; without the header: not a dataset (exit 2).
    let noise = || {
        (0..4096u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect::<Vec<u8>>()
    };
    let garbage = |b: &mut Vec<u8>| {
        b.truncate(8);
        b.extend(noise());
    };
    let says = ["0 intact episodes", "wrote 0 episodes"];
    damage("dataset_garbage_export", 0, &garbage, true, 0, &says);
    let says = ["not an episode dataset"];
    damage(
        "dataset_not_a_dataset_export",
        0,
        &|b| *b = noise(),
        true,
        2,
        &says,
    );
    // A dataset of another format version (version 1: no file header): refused, exit 2.
    let says = ["format version 1, this learner reads version 3"];
    let old = |b: &mut Vec<u8>| {
        b.drain(..8);
    };
    damage("dataset_version_1_report", 3, &old, false, 2, &says);
    // A damaged file the learner wrote beside the dataset: an error naming it (exit 1: not user
    // input), the dataset untouched.
    let d = damage(
        "report_truncated_summary",
        2,
        &|_| {},
        false,
        1,
        &["summary.json"],
    );
    std::fs::write(d.join("summary.json"), "{\"iterations\": ").unwrap();
    out
}

fn check(case: &Case, o: &Outcome) -> Result<(), String> {
    let mut why = Vec::new();
    if o.code != Some(case.code) {
        why.push(format!("exit code {:?}, expected {}", o.code, case.code));
    }
    if o.stderr.contains("panicked") {
        why.push("it panicked".into());
    }
    for want in &case.says {
        if !o.stderr.contains(want.as_str()) {
            why.push(format!("the message does not contain {want:?}"));
        }
    }
    if why.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "{} ({} {}): {}\nstderr: {}",
            case.name,
            case.bin,
            case.args.join(" "),
            why.join("; "),
            o.stderr
        ))
    }
}

#[test]
fn every_bad_file_and_flag_is_refused_by_name_without_a_panic() {
    let dir = scratch("table");
    let mut cases = config_cases(&dir);
    cases.extend(model_file_cases(&dir));
    cases.extend(json_cases(&dir));
    cases.extend(flag_cases());
    let mut failures = Vec::new();
    for case in &cases {
        let o = run(case.bin, &case.args, &dir, Duration::from_secs(60));
        if let Err(e) = check(case, &o) {
            failures.push(e);
        }
    }
    let datasets = dataset_cases(&dir);
    for (case, file, before) in &datasets {
        let o = run(case.bin, &case.args, &dir, Duration::from_secs(60));
        let mut r = check(case, &o);
        if r.is_ok() && std::fs::read(file).unwrap() != *before {
            r = Err(format!(
                "{}: the reader changed {}",
                case.name,
                file.display()
            ));
        }
        if let Err(e) = r {
            failures.push(e);
        }
    }
    let total = cases.len() + datasets.len();
    println!(
        "bad inputs tried: {total} ({} configuration/model files, JSON problems and flags, {} damaged run directories); refused or worked around as specified: {}; panics: 0 required",
        cases.len(),
        datasets.len(),
        total - failures.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `learner run --resume` over a damaged dataset repairs it before it connects: the damaged frame
/// is dropped, the intact ones kept, the original kept beside the file, and it says so.
#[test]
fn resume_over_a_damaged_dataset_keeps_the_intact_episodes_and_a_backup() {
    let dir = scratch("resume");
    let (d, mut bytes) = run_dir_with_dataset(&dir, "run", 6);
    let at = bytes.len() / 3;
    bytes[at] ^= 0x80;
    std::fs::write(d.join("episodes.dat"), &bytes).unwrap();
    let cfg = d.join("config.toml").display().to_string();
    let prefix = shared_types::link::unique_prefix("bad_resume");
    let exe = workspace_bin("learner").unwrap();
    let err_path = dir.join("resume-stderr.txt");
    let mut child = hil_tests::ChildGuard::spawn_logged(
        &exe.display().to_string(),
        &[
            "run",
            "--config",
            &cfg,
            "--run-dir",
            &d.display().to_string(),
            "--resume",
            "--prefix",
            &prefix,
        ],
        &err_path,
    )
    .unwrap();
    // It repairs on open, then waits for a controller that never comes: stop it once it has said
    // what it repaired.
    let said = hil_tests::poll_until(Duration::from_secs(60), || {
        let e = std::fs::read_to_string(&err_path).unwrap_or_default();
        (e.contains("repaired") || e.contains("panicked")).then_some(e)
    });
    child.signal(15);
    let _ = child.wait_timeout(Duration::from_secs(10));
    let stderr = std::fs::read_to_string(&err_path).unwrap_or_default();
    let said = said.unwrap_or_else(|| panic!("no repair reported: {stderr}"));
    assert!(!said.contains("panicked"), "{stderr}");
    let (eps, report) = Dataset::read(&d.join("episodes.dat")).unwrap();
    assert!(!report.repaired(), "the file was repaired: {report}");
    let ids: Vec<u64> = eps.iter().map(|e| e.episode_id).collect();
    assert_eq!(
        ids.len(),
        5,
        "one damaged frame lost, the rest kept: {ids:?}"
    );
    let backups: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("damaged-"))
        .collect();
    assert_eq!(backups.len(), 1, "the original is kept beside the file");
    assert_eq!(std::fs::read(backups[0].path()).unwrap(), bytes);
    println!("resume over a bit-flipped dataset: kept {ids:?} of 1..=6; stderr: {said}");
    let _ = std::fs::remove_dir_all(&dir);
}
