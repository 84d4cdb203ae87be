//! Hardware-in-the-loop: the published Box2D arm scenario learns over the real links — three OS
//! processes (`sim-plant serve`, `controller-rt`, the learner) started by `learner demo`, the
//! fixed-rate executor in the loop, in simulated time (`--clock sim`: the plant is the clock of a
//! lockstep with the executor, as fast as the CPU allows). Lockstep, because a learning outcome
//! must not depend on how the host schedules the three processes: the seed fixes the run, so the
//! assertions hold or fail the same on every machine.
//!
//! Asserts what learning must show (the cost falls to the published level's neighbourhood, no
//! command beyond the limits, every iteration used its five clean episodes, no episode stored
//! twice) and prints the figures.

use std::time::Duration;

use hil_tests::workspace_bin;

#[test]
fn published_arm_scenario_learns_over_the_real_links() {
    let run = hil_tests::learner_demo("arm2d", &["--clock", "sim"], Duration::from_secs(1200));
    let (first, last) = (run.f("mean_cost_first"), run.f("mean_cost_last"));
    assert!(
        first > 300.0,
        "starts from the initial controller's cost: {first}"
    );
    // The README's claim is a cost ≤ 153 (published 150). Seed 0, this test's, gives 149.14
    // (noise-free 148.59, the known-model optimum 149.03) in lockstep, the same on every run;
    // over seeds 1–10 (docs/simulated_time.md) the cost is 148.69–150.18 in nine and 156.05 in
    // one (seed 6), the optimum 148.9–149.8 over seeds 1–3: the claim's bound leaves seed 0 a
    // margin of 3.9, more than the spread of the nine seeds that meet it (1.5).
    assert!(
        last < 0.5 * first && last <= 153.0,
        "the cost falls from {first} to {last} (claim: ≤ 153)"
    );
    let nf = run.f("noise_free_cost_last");
    assert!(nf <= 153.0, "noise-free cost {nf} (claim: ≤ 153)");
    // The known-model optimum and its own final joint error, which the report sets beside the
    // learned controller's: the cost weighs the whole swing, so its optimum ends off target too.
    let opt = run.f("known_model_optimal_cost");
    assert!(
        opt > 145.0 && opt <= 153.0,
        "known-model optimum {opt} (149.03 for seed 0)"
    );
    assert!(
        last - opt < 0.03 * opt,
        "the learned cost {last} within 3 % of the known-model optimum {opt} (seed 0: 0.07 %)"
    );
    let opt_error = run.f("known_model_optimal_final_joint_error");
    assert!(
        (0.0..1.0).contains(&opt_error),
        "the optimum's final joint error {opt_error}"
    );
    let nf_error = run.f("noise_free_final_joint_error");
    assert!(
        (0.0..1.0).contains(&nf_error),
        "noise-free final joint error {nf_error}"
    );
    let report = std::fs::read_to_string(run.dir.join("report.md")).unwrap();
    assert!(report.contains("| known-model optimum: final joint error [rad] |"));
    assert_eq!(run.summary["torque_limit_violations"].as_u64(), Some(0));
    // The plant publishes once per policy step (20 Hz): each step must act on the next state.
    let (repeated, steps) = run.repeated_states();
    assert!(steps >= 50 * 100, "{steps} recorded steps");
    assert_eq!(
        repeated, 0,
        "{repeated} of {steps} steps repeat the previous step's state"
    );
    assert_eq!(run.metrics.len(), 10, "one line per iteration");
    assert_eq!(
        run.timings.len(),
        10,
        "one line of measured times per iteration"
    );
    for (i, m) in run.metrics.iter().enumerate() {
        assert_eq!(m["iteration"].as_u64(), Some(i as u64));
        assert_eq!(m["episodes_used"].as_u64(), Some(5));
    }

    let npz = run.dir.join("data.npz");
    let st = std::process::Command::new(workspace_bin("learner").unwrap())
        .args(["export", "--run-dir"])
        .arg(&run.dir)
        .args(["--format", "npz", "--output"])
        .arg(&npz)
        .status()
        .unwrap();
    assert!(st.success());
    run.finish();
}
