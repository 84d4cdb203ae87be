//! The command line: a bad configuration exits 2 with a message naming the file, the line and the
//! field, without a panic; `--duration` ends the run and `--summary` is written.

mod common;

use std::process::Command;

fn controller() -> Command {
    Command::new(env!("CARGO_BIN_EXE_controller-rt"))
}

#[test]
fn a_bad_configuration_names_file_line_and_field() {
    let prefix = shared_types::link::unique_prefix("cli_bad");
    let path = std::env::temp_dir().join(format!("{prefix}.toml"));
    let text = common::SMALL.replace("max_speed = 1.0", "max_speed = -1.0");
    std::fs::write(&path, &text).unwrap();
    let out = controller()
        .args(["--config", path.to_str().unwrap(), "--prefix", &prefix])
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&path);
    let err = String::from_utf8_lossy(&out.stderr);
    let line = text
        .lines()
        .position(|l| l.starts_with("max_speed"))
        .unwrap()
        + 1;
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("{}:{line}:", path.display())),
        "names file and line: {err}"
    );
    assert!(err.contains("reset.max_speed"), "names the field: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_missing_file_is_reported() {
    let out = controller()
        .args(["--config", "/nonexistent/x.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/x.toml"));
}

#[test]
fn a_timed_run_without_a_plant_ends_and_writes_its_summary() {
    let prefix = shared_types::link::unique_prefix("cli_run");
    let dir = std::env::temp_dir();
    let cfg = dir.join(format!("{prefix}.toml"));
    let summary = dir.join(format!("{prefix}.json"));
    std::fs::write(&cfg, common::SMALL).unwrap();
    let out = controller()
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--duration",
            "1",
            "--summary",
            summary.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let _ = std::fs::remove_file(&cfg);
    let _ = std::fs::remove_file(&summary);
    assert!(v["ticks"].as_u64().unwrap() > 0);
    assert_eq!(v["episodes"], 0);
    assert_eq!(v["allocations_after_start"], 0);
    assert_eq!(v["clock"], "wall");
    assert!(v.get("lockstep").is_none());
}

/// Runs controller-rt on SMALL with `args`; returns (exit code, stderr).
fn run_small(prefix: &str, args: &[&str]) -> (Option<i32>, String) {
    let cfg = std::env::temp_dir().join(format!("{prefix}.toml"));
    std::fs::write(&cfg, common::SMALL).unwrap();
    let out = controller()
        .args(["--config", cfg.to_str().unwrap(), "--prefix", prefix])
        .args(args)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&cfg);
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_lockstep_flags_exit_2_naming_the_flag() {
    let prefix = shared_types::link::unique_prefix("cli_lockstep_flags");
    for bad in ["0", "-1", "inf", "nan"] {
        let (code, err) = run_small(&prefix, &["--clock", "sim", "--lockstep-timeout", bad]);
        assert_eq!(code, Some(2), "{bad}: {err}");
        assert!(err.contains("--lockstep-timeout"), "{bad}: {err}");
    }
    let (code, err) = run_small(&prefix, &["--clock", "sim", "--time-scale", "2"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--time-scale applies to --clock wall only"),
        "{err}"
    );
    let (code, err) = run_small(&prefix, &["--clock", "simulated"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--clock"), "{err}");
}

#[test]
fn in_simulated_time_without_a_plant_it_names_sim_plant_and_exits_1() {
    let prefix = shared_types::link::unique_prefix("cli_lockstep_none");
    let (code, err) = run_small(&prefix, &["--clock", "sim", "--lockstep-timeout", "1"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("sim-plant serve --clock sim"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn in_simulated_time_it_ticks_on_the_plant_holds_still_without_a_learner_and_leaves() {
    let prefix = shared_types::link::unique_prefix("cli_lockstep_run");
    let master = common::master::Master::spawn(&prefix, 10_000_000, None);
    let summary = std::env::temp_dir().join(format!("{prefix}.json"));
    let (code, err) = run_small(
        &prefix,
        &[
            "--clock",
            "sim",
            "--duration",
            "1.5",
            "--summary",
            summary.to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(0), "{err}");
    let report = master.join();
    assert!(report.deserted, "left the lockstep: {report:?}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let _ = std::fs::remove_file(&summary);
    assert_eq!(v["clock"], "sim");
    assert_eq!(v["deadline_misses"], 0);
    assert_eq!(v["allocations_after_start"], 0);
    let ticks = v["ticks"].as_u64().unwrap();
    // The first states (until the plant lets go of its own hold), then the gate holds the
    // plant's time: no learner asks for anything.
    assert!((2..100).contains(&ticks), "{ticks} ticks");
    assert!(report.ticks.abs_diff(ticks) <= 1, "{report:?} vs {ticks}");
    let l = &v["lockstep"];
    assert_eq!(l["waits"].as_u64(), Some(ticks));
    assert!(l["gated_on_learner_s"].as_f64().unwrap() > 0.5, "{l}");
    assert_eq!(l["gated_ticks"], 1);
    assert!(l["keepalives"].as_u64().unwrap() >= 1, "{l}");
    assert!(v["statuses_repeated"].as_u64().unwrap() >= 1, "{v}");
    // No planned episode: no wait for a plan, no step.
    assert_eq!(
        (
            l["plan_wait_ticks"].as_u64(),
            l["waited_for_plans_s"].as_f64()
        ),
        (Some(0), Some(0.0))
    );
    assert_eq!(
        (v["policy_steps"].as_u64(), v["steps_published"].as_u64()),
        (Some(0), Some(0))
    );
}
