//! Reliability, scenario 6: sim-plant reports bad sensor data in the middle of an episode of a
//! `learner run` — NaN on a joint, a joint beyond its limit, a velocity spike. The controller
//! safe-stops (NaN) or aborts and holds (a limit), with the plant's own hold while the reading is
//! bad; no command is computed from a bad reading (the plant checks every command's `state_seq`
//! against the states it corrupted), the episode is dropped and counted, nothing is lost, and the
//! run completes.

use std::time::Duration;

use hil_tests::rig::{AdminClient, Rig, StatusWatch, unsafe_commands};
use shared_types::AdminOp;

#[test]
fn bad_sensor_data_is_never_acted_on_and_each_bad_episode_is_dropped() {
    let rig = Rig::pointmass("badsensor", 3);
    let plant = rig.spawn_plant("plant");
    let ctrl = rig.spawn_controller("controller");
    let mut watch = StatusWatch::open(&rig.prefix, "probe");
    let mut admin = AdminClient::open(&rig.prefix);
    let learner = rig.spawn_learner();

    // Point-mass joints: x ∈ [−20, 20] m (controller limit ±21 m), speed limit 60 m/s.
    let faults = [
        ("NaN on joint 0", AdminOp::NanJoint, 0, 1, 0.0),
        (
            "joint 0 2 m beyond its limit",
            AdminOp::BeyondLimit,
            0,
            3,
            2.0,
        ),
        (
            "joint 1 velocity +100 m/s",
            AdminOp::VelocitySpike,
            1,
            1,
            100.0,
        ),
    ];
    for (what, op, joint, count, value) in faults {
        let before = watch.mid_episode(Duration::from_millis(100), Duration::from_secs(40));
        let (fault_ns, _) = admin.inject(op, joint, count, value);
        watch.hold_then_resume(&before, fault_ns, what);
    }

    let (cs, ps, a) = rig.finish(learner, ctrl, "controller", plant);
    println!("plant: {ps}");
    println!("controller safety events: {}", cs["safety_events"]);

    let ev = &cs["safety_events"];
    let counts = ["non_finite_state", "position_limit", "velocity_limit"].map(|k| ev[k].as_u64());
    assert_eq!(counts, [Some(1), Some(1), Some(1)], "each rule once: {cs}");
    assert_eq!(ps["faults_injected"].as_u64(), Some(3), "{ps}");
    let unsafe_commands = unsafe_commands(&ps);
    assert_eq!(
        unsafe_commands, 0,
        "nothing computed from a bad reading: {ps}"
    );
    let hold_ms: Vec<f64> = ps["fault_to_hold_ms"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|v| v.as_f64())
        .collect();
    assert_eq!(
        hold_ms.len(),
        3,
        "the plant's own hold after each fault: {ps}"
    );
    println!("audit: {a:?}");
    a.assert_complete(3, 5);
    a.assert_dropped_at_least(3);
    let hold: Vec<String> = hold_ms.iter().map(|v| format!("{v:.1}")).collect();
    println!(
        "FIGURES scenario=6 faults_injected=3 (NaN, beyond limit ×3 states, velocity spike) episodes_lost={} \
         episodes_dropped={} unsafe_commands={unsafe_commands} max_abs_command={:.1} \
         time_to_hold_ms=[{}] (fault in force → plant receives Hold)",
        a.lost(),
        a.dropped,
        ps["max_abs_command"].as_f64().unwrap_or(f64::NAN),
        hold.join(", ")
    );
    let _ = std::fs::remove_dir_all(&rig.dir);
}
