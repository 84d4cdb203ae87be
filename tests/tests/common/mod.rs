//! What the point-mass learning runs must show, shared by learn_pointmass.rs and load.rs.

/// Asserts the learning targets of the published point-mass scenario on a run's `summary.json`
/// and `metrics.jsonl` lines: the cost falls from the motionless level (about 12,500 per episode)
/// to below a tenth of it, the final distance to the target is below 0.5 m, no command beyond the
/// plant's limits reached it (`plant_commands_clamped`), and each of the 10 iterations used its
/// five clean episodes.
pub fn assert_pointmass_learned(summary: &serde_json::Value, metrics: &[serde_json::Value]) {
    let f = |k: &str| summary[k].as_f64().unwrap_or(f64::NAN);
    let (first, last) = (f("mean_cost_first"), f("mean_cost_last"));
    assert!(
        first > 8000.0,
        "starts from the initial controller's cost: {first}"
    );
    assert!(
        last < 0.1 * first,
        "the cost falls clearly from {first} to {last}"
    );
    assert!(
        f("final_ee_distance") < 0.5,
        "final distance {} m",
        f("final_ee_distance")
    );
    // Nothing beyond the plant's limits reached it (its own flags). The policies do ask beyond
    // controller-rt's limits now and then (exploration noise near the 50 m/s limit: 69 of the
    // 5,000 exploration steps in one run of 2026-12-25), which the controller clamps and
    // `torque_limit_violations` counts (checked against the dataset in command_limits.rs).
    assert_eq!(
        summary["plant_commands_clamped"].as_u64(),
        Some(0),
        "{summary}"
    );
    assert!(
        summary["torque_limit_violations"].is_u64(),
        "the pre-clamp count is reported: {summary}"
    );
    println!(
        "policy steps beyond the command limits (clamped): {}",
        summary["torque_limit_violations"]
    );
    assert_eq!(metrics.len(), 10, "one line per iteration");
    for (i, m) in metrics.iter().enumerate() {
        assert_eq!(m["iteration"].as_u64(), Some(i as u64), "{m}");
        assert_eq!(m["episodes_used"].as_u64(), Some(5), "{m}");
    }
}
