//! Hardware-in-the-loop: the Jaco 2 learns to reach a point 18 cm from its start over the real
//! links — `sim-plant serve` (torque mode with the base's gravity compensation, the actuators'
//! rotor inertia on), `controller-rt` at 100 Hz and the learner, started by `learner demo --plant
//! jaco2`, the plant and the executor 2× faster than real time.
//!
//! Asserts what issue 7 asks of the reach: within 15 iterations of 5 episodes the mean final
//! end-effector distance is below 1 cm, no torque command beyond the limits reached the plant, and
//! the noise-free cost of the learned controller is within 10 % of the known-model optimum (when
//! the run computed one). Prints the figures.

use std::time::Duration;

use hil_tests::{ChildGuard, workspace_bin};

#[test]
fn jaco2_learns_to_reach_over_the_real_links() {
    let learner = workspace_bin("learner").unwrap();
    let dir = std::env::temp_dir().join(format!("armlearn_hil_jaco2_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.display().to_string();
    let mut demo = ChildGuard::spawn(
        &learner.display().to_string(),
        &[
            "demo",
            "--plant",
            "jaco2",
            "--time-scale",
            "2",
            "--run-dir",
            &d,
        ],
    )
    .unwrap();
    let (status, out) = demo.wait_timeout(Duration::from_secs(1500)).unwrap();
    assert!(
        status.success(),
        "learner demo failed ({status:?}); logs in {d}"
    );
    assert!(
        out.trim().ends_with("report.md"),
        "prints where the report is: {out}"
    );

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    println!("summary: {summary}");
    let f = |k: &str| summary[k].as_f64().unwrap_or(f64::NAN);
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = metrics
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 15, "one line per iteration");
    let dist: Vec<f64> = lines
        .iter()
        .map(|m| m["final_ee_distance"].as_f64().unwrap())
        .collect();
    println!("mean final end-effector distance per iteration [m]: {dist:.4?}");
    assert!(dist[0] > 0.15, "starts 18 cm away: {}", dist[0]);
    let best = dist.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(
        best < 0.01,
        "within 15 iterations the mean final distance falls below 1 cm: {dist:.4?}"
    );
    let last = dist[dist.len() - 1];
    assert!(last < 0.02, "and stays near it: {last}");
    assert_eq!(summary["torque_limit_violations"].as_u64(), Some(0));
    if let Some(opt) = summary["known_model_optimal_cost"].as_f64() {
        let nf = f("noise_free_cost_last");
        println!("noise-free cost {nf:.3}, known-model optimum {opt:.3}");
        assert!(
            (nf - opt).abs() <= 0.1 * opt.abs(),
            "noise-free cost {nf} within 10 % of the known-model optimum {opt}"
        );
    }
    let ctrl: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("controller-summary.json")).unwrap(),
    )
    .unwrap();
    println!(
        "controller-rt: ticks {} deadline misses {} episodes {} safety {}",
        ctrl["ticks"], ctrl["deadline_misses"], ctrl["episodes"], ctrl["safety_events"]
    );
    let _ = std::fs::remove_dir_all(&dir);
}
