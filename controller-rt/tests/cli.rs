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
}
