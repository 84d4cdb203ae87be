//! Reliability, scenario 3: the plant is killed, its states stop, repeat, or its process freezes,
//! each in the middle of an episode of a `learner run`. The controller holds within its
//! stale-state limit (a repeated state is not fresh), resumes when fresh states return, the
//! episode is dropped and counted (controller summary `stale_state`, learner metrics
//! `episodes_dropped`), nothing is lost, and the run completes.

use std::time::Duration;

use hil_tests::rig::{
    AdminClient, Rig, RunAudit, StatusWatch, ms_between, stop, stop_and_read_summary,
    unsafe_commands,
};
use shared_types::link::monotonic_ns;
use shared_types::{AdminOp, ControllerMode, StatusMsg};

/// Waits for the controller's hold after a fault sent at `fault_ns` (its safety-event count goes
/// up) and then for a later episode to run; returns the time to hold [ms].
fn hold_then_resume(watch: &mut StatusWatch, before: &StatusMsg, fault_ns: u64, what: &str) -> f64 {
    let held = watch.until(what, Duration::from_secs(20), |s| {
        s.safety_events > before.safety_events
    });
    assert_ne!(
        held.mode,
        ControllerMode::RunEpisode as u32,
        "{what}: {held:?}"
    );
    let ms = ms_between(fault_ns, held.stamp_ns);
    watch.until("a later episode", Duration::from_secs(30), |s| {
        s.mode == ControllerMode::RunEpisode as u32 && s.episodes_total > held.episodes_total
    });
    ms
}

#[test]
fn the_controller_holds_on_a_killed_silent_repeating_or_frozen_plant_and_the_run_completes() {
    let rig = Rig::pointmass("plantfault", 3);
    let plant = rig.spawn_plant("plant-1");
    let ctrl = rig.spawn_controller("controller");
    let mut watch = StatusWatch::open(&rig.prefix, "probe");
    let mut learner = rig.spawn_learner();
    let mid = Duration::from_millis(100);
    let wait = Duration::from_secs(40);
    let mut hold_ms = Vec::new();

    // 1. Killed, restarted a second later (the new plant counts its states from 0 again).
    let before = watch.mid_episode(mid, wait);
    let fault_ns = monotonic_ns();
    drop(plant); // SIGKILL and reap
    watch.sleep(Duration::from_secs(1));
    let plant = rig.spawn_plant("plant-2");
    hold_ms.push((
        "killed",
        hold_then_resume(&mut watch, &before, fault_ns, "hold (killed)"),
    ));

    // 2. No states for 100 plant periods (0.5 s of wall time; the limit is 0.2 s).
    let mut admin = AdminClient::open(&rig.prefix);
    let before = watch.mid_episode(mid, wait);
    let (fault_ns, _) = admin.inject(AdminOp::DropStates, 0, 100, 0.0);
    hold_ms.push((
        "no states",
        hold_then_resume(&mut watch, &before, fault_ns, "hold (dropped)"),
    ));

    // 3. The same state again, byte for byte, for 100 periods (a hung bridge).
    let before = watch.mid_episode(mid, wait);
    let (fault_ns, _) = admin.inject(AdminOp::RepeatState, 0, 100, 0.0);
    hold_ms.push((
        "repeated",
        hold_then_resume(&mut watch, &before, fault_ns, "hold (repeated)"),
    ));

    // 4. The plant's process frozen for a second (SIGSTOP, then SIGCONT).
    let before = watch.mid_episode(mid, wait);
    let fault_ns = monotonic_ns();
    plant.signal(19);
    watch.sleep(Duration::from_secs(1));
    plant.signal(18);
    hold_ms.push((
        "frozen",
        hold_then_resume(&mut watch, &before, fault_ns, "hold (frozen)"),
    ));

    let (status, out) = learner.wait_timeout(Duration::from_secs(120)).unwrap();
    assert!(
        status.success(),
        "the run completes: {out}\n{}",
        rig.log("learner")
    );
    stop(ctrl, "controller-rt");
    let cs = rig.controller_summary("controller");
    let ps = stop_and_read_summary(plant, "sim-plant");
    println!("plant (after the restart): {ps}");
    println!(
        "controller: safety events {}, states repeated {}, episodes {}",
        cs["safety_events"], cs["states_repeated"], cs["episodes"]
    );

    // Each fault: one stale spell, one dropped episode; the repeats were seen as not fresh.
    assert_eq!(cs["safety_events"]["stale_state"].as_u64(), Some(4), "{cs}");
    assert!(cs["states_repeated"].as_u64().unwrap() >= 1, "{cs}");
    assert_eq!(ps["faults_injected"].as_u64(), Some(2), "{ps}");
    let unsafe_commands = unsafe_commands(&ps);
    assert_eq!(unsafe_commands, 0, "{ps}");
    let a = RunAudit::read(&rig.run_dir);
    println!("audit: {a:?}");
    a.assert_complete(3, 5);
    assert!(
        a.dropped >= 4,
        "every interrupted episode dropped and counted: {a:?}"
    );
    assert_eq!(a.dropped as usize, a.unclean, "{a:?}");
    let plant_hold: Vec<String> = ps["fault_to_hold_ms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| format!("{:.1}", v.as_f64().unwrap_or(f64::NAN)))
        .collect();
    let figures: Vec<String> = hold_ms
        .iter()
        .map(|(w, ms)| format!("{w} {ms:.1}"))
        .collect();
    println!(
        "FIGURES scenario=3 faults_injected=4 episodes_lost={} episodes_dropped={} unsafe_commands={unsafe_commands} \
         time_to_hold_ms=[{}] (fault sent → controller status in hold) plant_fault_to_hold_ms=[{}] (no states, repeated) \
         states_repeated_ignored={}",
        a.lost(),
        a.dropped,
        figures.join(", "),
        plant_hold.join(", "),
        cs["states_repeated"]
    );
    let _ = std::fs::remove_dir_all(&rig.dir);
}
