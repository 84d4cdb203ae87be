//! Issue 18, "the whole loop": `learner run` + `controller-rt` + `jaco-bridge serve` + the
//! project's stand-in for the vendor's Kinova library learn the Jaco 2 reach as they do with
//! `sim-plant`, under the real-arm profile's limits (`config/jaco2_real.toml`; the controller's
//! and the learner's real-arm files, `config/jaco2_real_controller.toml` and
//! `config/learn_jaco2_real.toml`, which keep inside them).
//!
//! Simulated time: the bridge is the lockstep's clock (`--clock sim`), the controller answers its
//! ticks (`--clock sim`), and the stand-in's 100 Hz base loop advances only when the bridge steps
//! it (`clock = "stepped"`): the run is fixed by its seed, whatever the machine's load. (The real
//! arm always runs in real time.)
//!
//! Asserts the claim: the last of 15 iterations' mean final end-effector distance below
//! 1 cm, the noise-free cost c within 10 % of the known-model optimum c* computed under the same
//! limits ((c − c*)/|c*| ≤ 0.10), and that no torque beyond the profile's `torque_max` reached
//! the library (every `SendAngularTorqueCommand` of the stand-in's call log). Prints the figures.
//!
//! Measured on 2026-12-25 (seed 0, dev build, this machine kind): last iteration 1.9 mm (from
//! 186 mm), noise-free episode 2.5 mm and −56.92 against c* = −57.24 (0.57 % above); 51 895
//! torque commands reached the library, none beyond the limits (the largest 1.39 N·m, joint 2);
//! 60 s. On sim-plant the same configurations gave 2.6 mm and 1.0 % for this seed
//! (docs/real-arm.md).

use std::time::Duration;

use hil_tests::bridge::{BridgeRig, RigClock, read_json, torques_beyond, wait_exit};
use hil_tests::rig::stop;

/// The run's seed.
const SEED: u64 = 0;

#[test]
fn the_reach_learns_over_the_bridge_and_the_standin_library_within_the_real_arm_limits() {
    let rig = BridgeRig::new("bridge_learns", RigClock::Sim, 15, SEED, "");
    let bridge = rig.spawn_bridge(&["--lockstep-timeout", "60"]);
    let ctrl = rig.spawn_controller("controller");
    let mut learner = rig.spawn_learner();
    let (code, out) = wait_exit(&mut learner, "learner run", Duration::from_secs(1200));
    assert_eq!(
        code,
        Some(0),
        "the run completes: {out}\nlearner:\n{}\nbridge:\n{}\ncontroller:\n{}",
        rig.log("learner"),
        rig.log("bridge"),
        rig.log("controller")
    );
    stop(ctrl, "controller-rt");
    let bridge_out = stop(bridge, "jaco-bridge");

    let metrics: Vec<serde_json::Value> =
        std::fs::read_to_string(rig.run_dir.join("metrics.jsonl"))
            .expect("metrics.jsonl")
            .lines()
            .map(|l| serde_json::from_str(l).expect("a metrics line"))
            .collect();
    let dist: Vec<f64> = metrics
        .iter()
        .map(|m| m["final_ee_distance"].as_f64().unwrap_or(f64::NAN))
        .collect();
    println!("mean final end-effector distance per iteration [m]: {dist:.4?}");
    assert_eq!(dist.len(), 15, "one metrics line per iteration");
    assert!(dist[0] > 0.15, "starts 18 cm away: {}", dist[0]);
    let last = dist[dist.len() - 1];
    assert!(
        last < 0.01,
        "the last iteration's mean final distance is below 1 cm: {dist:.4?}"
    );

    let s = read_json(&rig.run_dir.join("summary.json"));
    let opt = s["known_model_optimal_cost"]
        .as_f64()
        .filter(|v| v.is_finite())
        .unwrap_or_else(|| panic!("the run computed no known-model optimum: {s}"));
    let nf = s["noise_free_cost_last"].as_f64().unwrap_or(f64::NAN);
    let above = (nf - opt) / opt.abs();
    println!(
        "noise-free cost {nf:.3}, known-model optimum under the same limits {opt:.3} ({:.2} % above); noise-free final distance {:.4} m",
        100.0 * above,
        s["noise_free_final_ee_distance"]
            .as_f64()
            .unwrap_or(f64::NAN)
    );
    // The claim: ≤ 10 % above. Below the optimum by more than 0.5 % would mean the optimum is not
    // one (computed under other limits than the run's).
    assert!(
        (-0.005..=0.10).contains(&above),
        "noise-free cost {nf} is {:.2} % above the known-model optimum {opt} (claim: ≤ 10 %)",
        100.0 * above
    );
    assert_eq!(s["torque_limit_violations"].as_u64(), Some(0), "{s}");

    // What reached the library: every torque command within the profile's limits, and there were
    // torque commands (the run drove the arm through the bridge, in torque mode).
    let calls = rig.calls();
    let sent = calls
        .iter()
        .filter(|c| c.call == "SendAngularTorqueCommand")
        .count();
    let beyond = torques_beyond(&calls, &rig.torque_max);
    println!(
        "the library received {} calls, {sent} torque commands, {} beyond torque_max {:?}",
        calls.len(),
        beyond.len(),
        rig.torque_max
    );
    // 90 episodes of 5 s at 100 Hz at least.
    assert!(sent > 45_000, "the reach ran in torque mode: {sent}");
    assert!(
        beyond.is_empty(),
        "torques beyond the limits reached the library: {:?}",
        &beyond[..beyond.len().min(10)]
    );
    println!(
        "bridge summary: {}",
        bridge_out.lines().last().unwrap_or("")
    );
    println!(
        "FIGURES scenario=bridge_learns seed={SEED} last_mm={:.2} noise_free_mm={:.2} c={nf:.3} c_star={opt:.3} above_pct={:.2} torque_commands={sent} beyond={}",
        1000.0 * last,
        1000.0
            * s["noise_free_final_ee_distance"]
                .as_f64()
                .unwrap_or(f64::NAN),
        100.0 * above,
        beyond.len()
    );
    rig.remove();
}
