//! The `sim-plant inspect` command-line contract (DESIGN.md): one JSON object on stdout, usage
//! errors with exit code 2 and a message naming the flag.

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_sim-plant");
const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/data/models/j2s6s200.urdf"
);

fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(BIN).args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn inspect_prints_the_reference_values_of_the_jaco_at_horizontal() {
    let q = "3.141592653589793,1.5707963267948966,3.141592653589793,3.141592653589793,0,1.5707963267948966";
    let (code, out, err) = run(&["inspect", "--plant", "jaco2", "--q", q]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let obj = v.as_object().unwrap();
    let mut keys: Vec<&str> = obj.keys().map(String::as_str).collect();
    keys.sort();
    assert_eq!(keys, ["ee_pos", "gravity", "mass_matrix", "qdd"]);
    let ee = floats(&v["ee_pos"]);
    assert!((ee[0] + 0.905579).abs() < 1e-6 && (ee[2] - 0.2755).abs() < 1e-6);
    let g = floats(&v["gravity"]);
    assert!((g[1] - 19.055753).abs() < 1e-6);
    let m = v["mass_matrix"].as_array().unwrap();
    assert_eq!(m.len(), 6);
    assert!((floats(&m[0])[0] - 1.306854).abs() < 1e-6);
    let qdd = floats(&v["qdd"]);
    assert!((qdd[2] + 49.54853).abs() < 1e-5);
}

#[test]
fn inspect_accepts_negative_values_velocities_torques_frames_and_urdf_files() {
    let (code, out, err) = run(&[
        "inspect",
        "--plant",
        "arm2d",
        "--q",
        "-0.5,0.25",
        "--qd",
        "0.1,-0.1",
        "--tau",
        "100,0",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("\"qdd\""));
    let (code, out, err) = run(&[
        "inspect",
        "--plant",
        URDF,
        "--frame",
        "j2s6s200_link_6",
        "--q",
        "0,3.141592653589793,3.141592653589793,0,3.141592653589793,0",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(floats(&v["gravity"]).len(), 6);
    let (code, _, err) = run(&["inspect", "--plant", "pointmass", "--q", "0,5"]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn bad_flags_exit_with_code_2_and_name_the_flag() {
    for (args, flag) in [
        (vec!["inspect", "--plant", "jaco2", "--q", "1,2"], "--q"),
        (
            vec!["inspect", "--plant", "jaco2", "--q", "1,2,x,4,5,6"],
            "--q",
        ),
        (
            vec!["inspect", "--plant", "arm2d", "--q", "1,2", "--qd", "1"],
            "--qd",
        ),
        (
            vec![
                "inspect", "--plant", "arm2d", "--q", "1,2", "--tau", "1,nan",
            ],
            "--tau",
        ),
        (
            vec!["inspect", "--plant", "robot9000", "--q", "1"],
            "--plant",
        ),
        (
            vec!["inspect", "--plant", "/no/such.urdf", "--q", "1"],
            "--plant",
        ),
        (
            vec![
                "inspect", "--plant", "arm2d", "--q", "1,2", "--frame", "nope",
            ],
            "--frame",
        ),
        (vec!["inspect", "--q", "1,2"], "--plant"),
        (
            vec!["inspect", "--plant", "arm2d", "--q", "1,2", "--bogus"],
            "--bogus",
        ),
    ] {
        let (code, out, err) = run(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(out.is_empty(), "{args:?}: stdout {out}");
        assert!(err.contains(flag), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn serve_bad_flags_exit_with_code_2_and_name_the_flag() {
    for (args, flag) in [
        (vec!["serve", "--plant", "jaco2", "--rate", "0"], "--rate"),
        (vec!["serve", "--plant", "jaco2", "--rate", "300"], "--rate"),
        (
            vec!["serve", "--plant", "jaco2", "--watchdog-ms", "-1"],
            "--watchdog-ms",
        ),
        (
            vec!["serve", "--plant", "jaco2", "--time-scale", "0"],
            "--time-scale",
        ),
        (
            vec!["serve", "--plant", "jaco2", "--duration", "nan"],
            "--duration",
        ),
        (
            vec!["serve", "--plant", "jaco2", "--mode", "motor_speed"],
            "--mode",
        ),
        (
            vec!["serve", "--plant", "jaco2", "--prefix", "a b"],
            "--prefix",
        ),
        (vec!["serve", "--plant", "robot9000"], "--plant"),
        (
            vec!["serve", "--plant", "jaco2", "--config", "/no/such.toml"],
            "--config",
        ),
        (
            vec!["serve", "--plant", "jaco2", "--rt-priority", "0"],
            "--rt-priority",
        ),
        (vec!["serve"], "--plant"),
    ] {
        let (code, out, err) = run(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(out.is_empty(), "{args:?}: stdout {out}");
        assert!(err.contains(flag), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn serve_without_the_run_token_exits_2_naming_the_flag() {
    let (code, out, err) = run(&["serve", "--plant", "jaco2", "--duration", "0.1"]);
    assert_eq!(code, 2, "{err}");
    assert!(out.is_empty(), "{out}");
    assert!(
        err.contains(
            "sim-plant serve needs the run's trust token: --token (controller-rt's run.token)"
        ),
        "{err}"
    );
    let (code, _, err) = run(&["serve", "--plant", "jaco2", "--token", "x"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--token"), "{err}");
}

#[test]
fn serve_refuses_token_0_from_the_flag_and_the_config_file() {
    let (code, out, err) = run(&[
        "serve",
        "--plant",
        "jaco2",
        "--duration",
        "0.1",
        "--token",
        "0",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(out.is_empty(), "{out}");
    assert!(err.contains("token 0 is refused"), "{err}");
    let dir = std::env::temp_dir().join(format!("sim_plant_cli_token0_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("serve.toml");
    std::fs::write(&path, "[serve]\ntoken = 0\n").unwrap();
    let p = path.to_str().unwrap();
    let (code, _, err) = run(&[
        "serve",
        "--plant",
        "jaco2",
        "--duration",
        "0.1",
        "--config",
        p,
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("token 0 is refused") && err.contains("[serve] token"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn serve_config_file_errors_name_the_file_line_and_field() {
    let dir = std::env::temp_dir().join(format!("sim_plant_cli_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "[plant]\nrate_hz = 100.0\n[serve]\nwatchdog = 3\n").unwrap();
    let p = path.to_str().unwrap();
    let (code, _, err) = run(&["serve", "--plant", "jaco2", "--config", p]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(p) && err.contains("line 4") && err.contains("watchdog"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn serve_runs_for_its_duration_and_prints_a_json_summary() {
    let prefix = format!("t{}_cli_serve", std::process::id());
    let dir = std::env::temp_dir().join(format!("sim_plant_cli_ok_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("serve.toml");
    std::fs::write(
        &path,
        "[plant]\nfriction = true\n[serve]\nwatchdog_ms = 100.0\ntoken = 18\n",
    )
    .unwrap();
    let (code, out, err) = run(&[
        "serve",
        "--plant",
        "arm2d",
        "--prefix",
        &prefix,
        "--duration",
        "0.5",
        "--time-scale",
        "4",
        "--config",
        path.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["plant"], "arm2d");
    assert_eq!(v["mode"], "motor_speed");
    assert_eq!(v["watchdog_ms"], 100.0);
    assert_eq!(v["time_scale"], 4.0);
    // 20 Hz Box2D rate, 4x real time: about 40 states in 0.5 s (fewer if the VM stalls).
    let n = v["states_published"].as_u64().unwrap();
    assert!(n > 0 && n <= 41, "{n}");
    assert_eq!(v["commands_received"], 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn serve_takes_the_token_from_its_config_file_and_the_flag_wins() {
    use shared_types::link::{Link, unique_prefix};
    use shared_types::{Command as Cmd, CommandMode, PlantState};
    let prefix = unique_prefix("cli_token");
    let dir = std::env::temp_dir().join(format!("sim_plant_cli_token_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("serve.toml");
    std::fs::write(&path, "[serve]\ntoken = 1\n").unwrap();
    let link = Link::open(&prefix, "test").unwrap();
    let states = link.subscriber::<PlantState>().unwrap();
    let commands = link.publisher::<Cmd>().unwrap();
    let child = Command::new(BIN)
        .args([
            "serve",
            "--plant",
            "jaco2",
            "--prefix",
            &prefix,
            "--duration",
            "3",
            "--config",
            path.to_str().unwrap(),
            "--token",
            "2",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // A state: the plant and its command subscriber are up.
    let t0 = std::time::Instant::now();
    while states.receive().unwrap().is_none() {
        assert!(t0.elapsed().as_secs() < 30, "no state from sim-plant");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    for (seq, token) in [(0, 1), (1, 2)] {
        let mut c = Cmd::ZERO;
        c.seq = seq;
        c.token = token;
        c.mode = CommandMode::Torque as u32;
        c.n_joints = 6;
        commands.send(&c).unwrap();
    }
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    let v: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!(
        (
            v["rejected_untrusted"].as_u64(),
            v["commands_applied"].as_u64()
        ),
        (Some(1), Some(1)),
        "the file's token 1 refused, the flag's 2 taken: {v}"
    );
    assert!(err.contains("token 1, seq 0"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
