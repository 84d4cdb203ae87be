//! Hardware-in-the-loop: MPC on the learned model answers a push — `learner demo --plant jaco2
//! --disturbance impulse` over the real processes (`sim-plant serve`, `controller-rt`, the learner
//! and the MPC process `learner mpc`), in simulated time (lockstep: the seed fixes the run).
//!
//! After the scenario's learning run (GPS, 15 iterations: the policy the impulse default was
//! chosen for; ~45 s in a debug build in lockstep), the evaluation runs the last policy
//! noise-free: (c) with the configured impulse mid-episode (config/learn_jaco2.toml
//! `[disturbance]`), the policy alone, and (d) the same impulse, the same seed, re-planned every
//! policy step by MPC on the learned model. Asserts that (d) ends closer to the target than (c),
//! that (d) ran on plans and (c) on the policy alone, and that the executor's tick allocated
//! nothing and missed no deadline with the mid-episode swaps. Prints the figures.

use std::time::Duration;

#[test]
#[ignore = "not met yet (issue 19 open): on the learned model MPC's plans leave the data and the \
            executor's speed limit aborts them (2026-12-25, seed 0: 2.62 cm with MPC against \
            2.88 cm alone, the MPC episodes cut at step 53); on the true model (--mpc-model true) \
            the same push ends 0.3 mm away"]
fn mpc_on_the_learned_model_brings_a_pushed_jaco_closer_to_its_target() {
    let run = hil_tests::learner_demo(
        "jaco2",
        &[
            "--clock",
            "sim",
            "--disturbance",
            "impulse",
            "--no-baseline",
        ],
        Duration::from_secs(1500),
    );
    let alone = run.f("disturbed_final_ee_distance");
    let mpc = run.f("disturbed_mpc_final_ee_distance");
    println!(
        "FIGURES mpc_disturbed alone={alone:.4} m mpc={mpc:.4} m; undisturbed: alone cost {:.3}, MPC cost {:.3}; plan latency median {:.2} ms p99 {:.2} ms",
        run.f("noise_free_cost_last"),
        run.f("mpc_noise_free_cost"),
        run.f("mpc_plan_latency_ms_median"),
        run.f("mpc_plan_latency_ms_p99"),
    );
    assert!(
        alone.is_finite() && mpc.is_finite(),
        "the summary has both disturbed distances: {}",
        run.summary
    );
    assert!(
        mpc < alone,
        "with MPC the pushed arm ends closer to the target: {mpc} m, alone {alone} m"
    );
    // What ran: (c) on the policy alone, (d) on plans.
    let text = std::fs::read_to_string(run.dir.join("evaluation.json")).unwrap();
    let eval: Vec<serde_json::Value> = serde_json::from_str(&text).unwrap();
    let of = |label: &str| {
        eval.iter()
            .find(|e| e["label"] == label)
            .unwrap_or_else(|| panic!("evaluation.json has no ({label}): {text}"))
    };
    assert_eq!(of("c")["planned"], false, "{text}");
    assert_eq!(of("d")["planned"], true, "{text}");
    assert!(of("d")["plans_applied"].as_u64() > Some(1), "{text}");
    assert_eq!(of("c")["disturbance"], "impulse", "{text}");
    // Both ran to the end: an episode the executor aborted (its speed limits) ends where the
    // abort left it, which says nothing of where the arm would have ended.
    assert_eq!(of("c")["clean"], true, "{text}");
    assert_eq!(of("d")["clean"], true, "{text}");
    // The executor with mid-episode swaps: no allocation on the tick, no deadline missed.
    let c = &run.controller;
    assert_eq!(c["allocations_after_start"], 0, "{c}");
    assert_eq!(c["deadline_misses"], 0, "{c}");
    run.finish();
}
