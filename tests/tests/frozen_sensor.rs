//! Item 10 of issue 21: a frozen sensor — sim-plant's `FreezeSensor` fault: `seq` and `stamp_ns`
//! advance, q and q̇ stay bit-identical — in the middle of an episode. controller-rt safe-stops
//! after `plant.frozen_states` such states (10 in config/pointmass.toml) with its own counted
//! cause, the episode is dropped and counted, and the run completes with no episode lost.

use std::time::Duration;

use hil_tests::rig::{AdminClient, Rig, StatusWatch, unsafe_commands};
use shared_types::{AdminOp, ControllerMode, SafetyEvent};

#[test]
fn a_frozen_sensor_safe_stops_with_its_own_cause_and_the_run_completes() {
    let rig = Rig::pointmass("frozen", 2);
    let plant = rig.spawn_plant("plant");
    let ctrl = rig.spawn_controller("controller");
    let mut watch = StatusWatch::open(&rig.prefix, "probe");
    let mut admin = AdminClient::open(&rig.prefix);
    let learner = rig.spawn_learner();

    let before = watch.mid_episode(Duration::from_millis(100), Duration::from_secs(40));
    // 15 frozen states (0.75 s of the plant's 20 Hz): the rule needs 10.
    let (fault_ns, _) = admin.inject(AdminOp::FreezeSensor, 0, 15, 0.0);
    let held = watch.until(
        "the frozen-sensor safe-stop",
        Duration::from_secs(20),
        |s| s.safety_events > before.safety_events,
    );
    assert_eq!(held.mode, ControllerMode::SafeStop as u32, "{held:?}");
    assert_eq!(held.last_safety_event, SafetyEvent::FrozenState as u32);
    let ms = hil_tests::rig::ms_between(fault_ns, held.stamp_ns);
    watch.until("a later episode", Duration::from_secs(30), |s| {
        s.mode == ControllerMode::RunEpisode as u32 && s.episodes_total > held.episodes_total
    });

    let (cs, ps, a) = rig.finish(learner, ctrl, "controller", plant);
    let ev = &cs["safety_events"];
    assert_eq!(ev["frozen_state"].as_u64(), Some(1), "{cs}");
    assert_eq!(
        ev["stale_state"].as_u64(),
        Some(0),
        "fresh states all along: {cs}"
    );
    assert_eq!(ps["faults_injected"].as_u64(), Some(1), "{ps}");
    assert_eq!(unsafe_commands(&ps), 0, "{ps}");
    a.assert_complete(2, 5);
    a.assert_dropped_at_least(1);
    println!(
        "FIGURES item=10 faults_injected=1 frozen_state={} episodes_lost={} episodes_dropped={} \
         fault_to_safe_stop_ms={ms:.1}",
        ev["frozen_state"],
        a.lost(),
        a.dropped
    );
    let _ = std::fs::remove_dir_all(&rig.dir);
}
