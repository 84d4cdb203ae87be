//! Hardware-in-the-loop: the Jaco 2 learns to reach a point 18 cm from its start over the real
//! links — `sim-plant serve` (torque mode with the base's gravity compensation, the actuators'
//! rotor inertia on), `controller-rt` at 100 Hz and the learner, started by `learner demo --plant
//! jaco2`, in simulated time (`--clock sim`: the plant is the clock of a lockstep with the
//! executor, with the real arm's one-cycle command delay, as fast as the CPU allows). Lockstep,
//! because a learning outcome must not depend on how the host schedules the three processes: the
//! seed fixes the run, so the assertions hold or fail the same on every machine.
//!
//! Asserts what issue 7 asks of the reach: after 15 iterations of 5 episodes the last
//! iteration's mean final end-effector distance is below 1 cm, no torque command beyond the
//! limits reached the plant, and the noise-free cost of the learned controller is within 5 % of
//! the known-model optimum (the claim: 10 %), which the run must have computed. Prints the
//! figures.
//!
//! The spread these bounds were set against, measured in lockstep on 2026-12-22 (seeds 1–10, this
//! machine kind; docs/simulated_time.md): last-iteration mean final distance 2.8–5.9 mm in 7 of
//! 10 seeds and 12.3–18.7 mm in three, best iteration below 1 cm in 9 of 10, noise-free final
//! distance 1.2–9.2 mm and noise-free cost 0.9–3.6 % above the optimum in all ten. This test's
//! seed (0, the demo's) ends at 9.7 mm, its noise-free episode at 21.8 mm (bound: 2.5 cm) and
//! 2.2 % above the optimum.

use std::time::Duration;

#[test]
fn jaco2_learns_to_reach_over_the_real_links() {
    let run = hil_tests::learner_demo("jaco2", &["--clock", "sim"], Duration::from_secs(1500));
    let dist = run.per_iteration("final_ee_distance");
    println!("mean final end-effector distance per iteration [m]: {dist:.4?}");
    assert_eq!(dist.len(), 15, "one metrics line per iteration");
    assert!(dist[0] > 0.15, "starts 18 cm away: {}", dist[0]);
    // The claim (README): the last iteration's mean final distance is below 1 cm. Seed 0, this
    // test's, ends at 9.7 mm in lockstep, the same on every run (measured again 2026-12-25: 9.74
    // mm); seeds 1–10 end at 2.8–5.9 mm in seven and 12.3–18.7 mm in three. The test used to
    // take the best of the 15 iterations (4.3 mm for seed 0), which says less than the claim.
    let last = dist[dist.len() - 1];
    assert!(
        last < 0.01,
        "the last iteration's mean final distance is below 1 cm: {dist:.4?}"
    );
    let nf = run.f("noise_free_final_ee_distance");
    assert!(
        nf < 0.025,
        "the last controller's noise-free episode ends within 2.5 cm: {nf}"
    );
    assert_eq!(run.summary["torque_limit_violations"].as_u64(), Some(0));
    // The known-model optimum must be there: a baseline that returns nothing fails the test.
    let opt = run.summary["known_model_optimal_cost"]
        .as_f64()
        .filter(|v| v.is_finite())
        .unwrap_or_else(|| {
            panic!(
                "the run computed no known-model optimum: {}",
                run.summary["known_model_optimal_cost"]
            )
        });
    let nf = run.f("noise_free_cost_last");
    let above = (nf - opt) / opt.abs();
    println!(
        "noise-free cost {nf:.3}, known-model optimum {opt:.3} ({:.1} % above)",
        100.0 * above
    );
    // The claim is ≤ 10 % above the optimum; seed 0 gives 2.2 %, seeds 1–10 0.9–3.6 %: the bound
    // is 5 %; below the optimum by more than 0.5 % would mean the optimum is not one (no seed of
    // 0–10 ends below it).
    assert!(
        (-0.005..=0.05).contains(&above),
        "noise-free cost {nf} is {:.2} % above the known-model optimum {opt} (bound 5 %)",
        100.0 * above
    );
    run.finish();
}
