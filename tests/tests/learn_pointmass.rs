//! Hardware-in-the-loop: the published Box2D point-mass scenario learns over the real links —
//! three OS processes (`sim-plant serve --plant pointmass` in its velocity_set mode,
//! `controller-rt`, the learner) started by `learner demo`, the fixed-rate executor in the loop,
//! the plant and the executor 10× faster than real time.
//!
//! Asserts what learning must show (the cost falls clearly from the motionless level, the final
//! distance to the target is small, no command beyond the limits, every iteration used its five
//! clean episodes) and prints the figures.

use std::time::Duration;

use hil_tests::learner_demo;

mod common;

#[test]
fn published_pointmass_scenario_learns_over_the_real_links() {
    let dir = std::env::temp_dir().join(format!("armlearn_hil_pointmass_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.display().to_string();
    let started = std::time::Instant::now();
    let mut demo = learner_demo("pointmass", &dir).unwrap();
    let (status, out) = demo.wait_timeout(Duration::from_secs(170)).unwrap();
    let wall = started.elapsed().as_secs_f64();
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
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = metrics
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for m in &lines {
        println!(
            "iteration {}: mean cost {:.1}, final distance {:.3} m",
            m["iteration"],
            m["mean_cost"].as_f64().unwrap_or(f64::NAN),
            m["final_ee_distance"].as_f64().unwrap_or(f64::NAN)
        );
    }
    println!("wall time {wall:.1} s");
    common::assert_pointmass_learned(&summary, &lines);
    let _ = std::fs::remove_dir_all(&dir);
}
