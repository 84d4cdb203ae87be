//! `learner mpc` as a process: bad input exits 2 naming the problem; `--duration` ends it by
//! itself (exit 0, summary written); the spawn guard (`learner::mpc::spawn_planner_with`) stops it
//! when dropped, and SIGTERM still writes the summary.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use learner::mpc::{ModelKind, MpcSummary, spawn_planner_with};
use shared_types::link::unique_prefix;

const EXE: &str = env!("CARGO_BIN_EXE_learner");

fn run_dir(name: &str) -> tempfile::TempDir {
    let dir = tempfile::Builder::new().prefix(name).tempdir().unwrap();
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/learn_pointmass.toml");
    std::fs::copy(cfg, dir.path().join("config.toml")).unwrap();
    dir
}

fn mpc(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(EXE).arg("mpc").args(args).output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_input_exits_2_naming_it() {
    let (code, err) = mpc(&["--run-dir", "/nonexistent/run"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("/nonexistent/run") && err.contains("not a directory"),
        "{err}"
    );
    let empty = tempfile::tempdir().unwrap();
    let d = empty.path().display().to_string();
    let (code, err) = mpc(&["--run-dir", &d]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("config.toml") && err.contains("--config"),
        "{err}"
    );
    let dir = run_dir("mpc_bad");
    let d = dir.path().display().to_string();
    for (flag, value, says) in [
        ("--duration", "0", "--duration"),
        ("--iterations", "0", "--iterations"),
        ("--prefix", "no spaces", "--prefix"),
        ("--model", "oracle", "oracle"),
    ] {
        let (code, err) = mpc(&["--run-dir", &d, flag, value]);
        assert_eq!(code, Some(2), "{flag} {value}: {err}");
        assert!(err.contains(says), "{flag} {value}: {err}");
    }
    let bad_cfg = dir.path().join("bad.toml");
    std::fs::write(&bad_cfg, "[run]\ntoken = \"x\"\n").unwrap();
    let (code, err) = mpc(&["--run-dir", &d, "--config", &bad_cfg.display().to_string()]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("bad.toml"), "{err}");
}

#[test]
fn the_duration_ends_it_with_a_summary() {
    let dir = run_dir("mpc_dur");
    let d = dir.path().display().to_string();
    let prefix = unique_prefix("mpcdur");
    let out = Command::new(EXE)
        .args([
            "mpc",
            "--run-dir",
            &d,
            "--prefix",
            &prefix,
            "--duration",
            "0.5",
        ])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: MpcSummary = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("mpc_summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!((s.plans, s.stopped.as_str()), (0, "duration"));
    // The same summary on stdout, one line.
    let line = String::from_utf8_lossy(&out.stdout);
    assert_eq!(serde_json::from_str::<MpcSummary>(line.trim()).unwrap(), s);
}

#[test]
fn the_guard_stops_the_planner_when_dropped() {
    let dir = run_dir("mpc_guard");
    let prefix = unique_prefix("mpcguard");
    let mut child =
        spawn_planner_with(Path::new(EXE), dir.path(), &prefix, ModelKind::Learned, &[]).unwrap();
    let pid = child.id();
    // It runs (it waits for steps) until stopped.
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(1) {
        assert!(
            child.exited().is_none(),
            "{}",
            std::fs::read_to_string(child.log()).unwrap()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(Path::new(&format!("/proc/{pid}")).exists());
    drop(child);
    assert!(!Path::new(&format!("/proc/{pid}")).exists(), "reaped");
    // SIGTERM: a clean stop, with its summary.
    let s: MpcSummary = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("mpc_summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(s.stopped, "signal");
}
