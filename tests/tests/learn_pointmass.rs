//! Hardware-in-the-loop: the published Box2D point-mass scenario learns over the real links —
//! three OS processes (`sim-plant serve --plant pointmass` in its velocity_set mode,
//! `controller-rt`, the learner) started by `learner demo`, the fixed-rate executor in the loop,
//! in simulated time (`--clock sim`: the plant is the clock of a lockstep with the executor, as
//! fast as the CPU allows). Lockstep, because a learning outcome must not depend on how the host
//! schedules the three processes: the seed fixes the run, so the assertions hold or fail the same
//! on every machine.
//!
//! Asserts what learning must show (the cost falls clearly from the motionless level, the final
//! distance to the target is small, no command beyond the limits, every iteration used its five
//! clean episodes) and prints the figures.

use std::time::Duration;

mod common;

#[test]
fn published_pointmass_scenario_learns_over_the_real_links() {
    let run = hil_tests::learner_demo("pointmass", &["--clock", "sim"], Duration::from_secs(170));
    for m in &run.metrics {
        println!(
            "iteration {}: mean cost {:.1}, final distance {:.3} m",
            m["iteration"],
            m["mean_cost"].as_f64().unwrap_or(f64::NAN),
            m["final_ee_distance"].as_f64().unwrap_or(f64::NAN)
        );
    }
    // Seed 0, this test's, in lockstep (the same on every run): mean final distance 0.0203 m at
    // the last iteration, its noise-free episode 0.03 mm from the target, cost 301.18 against the
    // known-model optimum 301.63 (measured 2026-12-25). Over seeds 1–10 (docs/simulated_time.md)
    // the final distance is 0.002–0.128 m (mean 0.032) and the cost 300.85–310.35: the seed
    // decides, so the bound is seed 0's figure with a quarter of margin, 0.025 m — the claim for
    // this seed — and not the spread over seeds.
    common::assert_pointmass_learned(&run.summary, &run.metrics, 0.025);
    let nf = run.f("noise_free_final_ee_distance");
    assert!(
        nf < 0.001,
        "the noise-free episode ends within 1 mm: {nf} m"
    );
    let (last, opt) = (run.f("mean_cost_last"), run.f("known_model_optimal_cost"));
    assert!(
        (last - opt).abs() < 0.01 * opt,
        "the cost {last} within 1 % of the known-model optimum {opt}"
    );
    // The plant publishes once per policy step (20 Hz): each step must act on the next state.
    let (repeated, steps) = run.repeated_states();
    assert!(steps >= 50 * 100, "{steps} recorded steps");
    assert_eq!(
        repeated, 0,
        "{repeated} of {steps} steps repeat the previous step's state"
    );
    run.finish();
}
