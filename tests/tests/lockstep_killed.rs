//! A process killed in simulated time: `learner demo --clock sim` on the Box2D arm, controller-rt
//! SIGKILLed after the second iteration. Nobody waits forever: the demo names the process that
//! died and how, within seconds, and exits 1 with the resume instructions; the plant dies with the
//! demo (no orphan keeps waiting for its lockstep). The run directory stays resumable: a fresh
//! plant and controller in lockstep and `learner run --resume` finish the run, with every
//! iteration once and no episode lost or stored twice (and `learner replay`, which runs straight
//! through, refuses the resumed run).
//!
//! (That the plant alone names a silent controller, and controller-rt a silent plant, after the
//! lockstep's wall-clock timeout is shown by `sim-plant/tests/lockstep.rs` and controller-rt's
//! lockstep tests.)

use std::time::{Duration, Instant};

use hil_tests::rig::RunAudit;
use hil_tests::{ChildGuard, poll_until, workspace_bin};
use shared_types::link::unique_prefix;

const ITERATIONS: usize = 6;

/// The pid of `parent`'s child process named `name`.
fn child_named(parent: u32, name: &str) -> Option<u32> {
    let children =
        std::fs::read_to_string(format!("/proc/{parent}/task/{parent}/children")).ok()?;
    children
        .split_whitespace()
        .filter_map(|p| p.parse::<u32>().ok())
        .find(|p| {
            std::fs::read_to_string(format!("/proc/{p}/comm")).is_ok_and(|c| c.trim() == name)
        })
}

fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .is_ok_and(|s| s.split_whitespace().nth(2).is_none_or(|st| st != "Z"))
}

fn metric_lines(dir: &std::path::Path) -> usize {
    std::fs::read_to_string(dir.join("metrics.jsonl")).map_or(0, |t| t.lines().count())
}

#[test]
fn a_killed_controller_is_named_the_plant_goes_with_the_demo_and_the_run_resumes() {
    let dir = std::env::temp_dir().join(format!("armlearn_hil_lskill_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run_dir = dir.join("run");
    std::fs::create_dir_all(&dir).unwrap();
    let learner = workspace_bin("learner").unwrap().display().to_string();
    let rd = run_dir.display().to_string();
    let log = dir.join("demo.log");
    let mut demo = ChildGuard::spawn_logged(
        &learner,
        &[
            "demo",
            "--plant",
            "arm2d",
            "--clock",
            "sim",
            "--iterations",
            &ITERATIONS.to_string(),
            "--run-dir",
            &rd,
        ],
        &log,
    )
    .unwrap();
    let pids = poll_until(Duration::from_secs(60), || {
        Some((
            child_named(demo.id(), "controller-rt")?,
            child_named(demo.id(), "sim-plant")?,
        ))
    });
    let (ctrl, plant) = pids.expect("the demo starts controller-rt and sim-plant");
    poll_until(Duration::from_secs(300), || {
        (metric_lines(&run_dir) >= 2).then_some(())
    })
    .expect("two iterations done");
    // kill(1) on a process this test's child started.
    let _ = std::process::Command::new("kill")
        .args(["-9", &ctrl.to_string()])
        .status();
    let killed_at = Instant::now();
    let (status, _) = demo.wait_timeout(Duration::from_secs(60)).unwrap();
    let noticed = killed_at.elapsed();
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(status.code(), Some(1), "{text}");
    assert!(
        text.contains("controller-rt") && text.contains("SIGKILL"),
        "names the process and how it ended: {text}"
    );
    assert!(text.contains("resumable"), "{text}");
    assert!(
        noticed < Duration::from_secs(30),
        "noticed after {noticed:?}"
    );
    assert!(
        poll_until(Duration::from_secs(10), || (!alive(plant)).then_some(())).is_some(),
        "sim-plant ends with the demo"
    );
    let done = metric_lines(&run_dir);
    assert!(
        done < ITERATIONS,
        "the run stopped early: {done} iterations"
    );

    // Resume with a fresh plant and controller in lockstep.
    let prefix = unique_prefix("lskill");
    // The token the demo wrote into the run directory's controller configuration.
    let token = hil_tests::run_token(&run_dir.join("controller.toml"));
    let _plant = ChildGuard::spawn(
        &workspace_bin("sim-plant").unwrap().display().to_string(),
        &[
            "serve",
            "--plant",
            "arm2d",
            "--prefix",
            &prefix,
            "--token",
            &token,
            "--clock",
            "sim",
            "--tick-hz",
            "100",
        ],
    )
    .unwrap();
    let _ctrl = ChildGuard::spawn(
        &workspace_bin("controller-rt")
            .unwrap()
            .display()
            .to_string(),
        &[
            "--config",
            &format!("{rd}/controller.toml"),
            "--prefix",
            &prefix,
            "--clock",
            "sim",
        ],
    )
    .unwrap();
    let mut resumed = ChildGuard::spawn(
        &learner,
        &[
            "-q",
            "run",
            "--config",
            &format!("{rd}/config.toml"),
            "--run-dir",
            &rd,
            "--prefix",
            &prefix,
            "--resume",
        ],
    )
    .unwrap();
    let (status, _) = resumed.wait_timeout(Duration::from_secs(600)).unwrap();
    assert!(status.success(), "the resumed run finishes: {status:?}");
    assert_eq!(metric_lines(&run_dir), ITERATIONS);
    RunAudit::read(&run_dir).assert_complete(ITERATIONS as u64, 5);
    // A replay runs straight through: it refuses a resumed run instead of reporting a difference.
    let out = std::process::Command::new(&learner)
        .args(["replay", "--run-dir", &rd])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("resumed"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
