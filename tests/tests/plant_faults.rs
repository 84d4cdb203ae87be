//! Reliability, scenario 3: the plant is killed, its states stop, repeat, or its process freezes,
//! each in the middle of an episode of a `learner run`. The controller holds within its
//! stale-state limit (a repeated state is not fresh), resumes when fresh states return, the
//! episode is dropped and counted (controller summary `stale_state`, learner metrics
//! `episodes_dropped`), nothing is lost, and the run completes.

use std::time::Duration;

use hil_tests::rig::{AdminClient, Rig, StatusWatch, unsafe_commands};
use shared_types::AdminOp;
use shared_types::link::monotonic_ns;

#[test]
fn the_controller_holds_on_a_killed_silent_repeating_or_frozen_plant_and_the_run_completes() {
    let rig = Rig::pointmass("plantfault", 3);
    let plant = rig.spawn_plant("plant-1");
    let ctrl = rig.spawn_controller("controller");
    let mut watch = StatusWatch::open(&rig.prefix, "probe");
    let learner = rig.spawn_learner();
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
        watch.hold_then_resume(&before, fault_ns, "hold (killed)"),
    ));

    // 2. No states for 100 plant periods (0.5 s of wall time; the limit is 0.2 s).
    let mut admin = AdminClient::open(&rig.prefix);
    let before = watch.mid_episode(mid, wait);
    let (fault_ns, _) = admin.inject(AdminOp::DropStates, 0, 100, 0.0);
    hold_ms.push((
        "no states",
        watch.hold_then_resume(&before, fault_ns, "hold (dropped)"),
    ));

    // 3. The same state again, byte for byte, for 100 periods (a hung bridge).
    let before = watch.mid_episode(mid, wait);
    let (fault_ns, _) = admin.inject(AdminOp::RepeatState, 0, 100, 0.0);
    hold_ms.push((
        "repeated",
        watch.hold_then_resume(&before, fault_ns, "hold (repeated)"),
    ));

    // 4. The plant's process frozen for a second (SIGSTOP, then SIGCONT).
    let before = watch.mid_episode(mid, wait);
    let fault_ns = monotonic_ns();
    plant.signal(19);
    watch.sleep(Duration::from_secs(1));
    plant.signal(18);
    hold_ms.push((
        "frozen",
        watch.hold_then_resume(&before, fault_ns, "hold (frozen)"),
    ));

    let (cs, ps, a) = rig.finish(learner, ctrl, "controller", plant);
    println!("plant (after the restart): {ps}");
    println!(
        "controller: safety events {}, states repeated {}, episodes {}",
        cs["safety_events"], cs["states_repeated"], cs["episodes"]
    );

    // Each fault: a stale spell and a dropped episode (a host stall of more than the 0.2 s limit
    // on this shared machine adds one of each, counted the same way); the repeats were seen as
    // not fresh.
    let stale = cs["safety_events"]["stale_state"].as_u64().unwrap();
    assert!(stale >= 4, "{cs}");
    assert!(cs["states_repeated"].as_u64().unwrap() >= 1, "{cs}");
    assert_eq!(ps["faults_injected"].as_u64(), Some(2), "{ps}");
    let unsafe_commands = unsafe_commands(&ps);
    assert_eq!(unsafe_commands, 0, "{ps}");
    println!("audit: {a:?}");
    a.assert_complete(3, 5);
    a.assert_dropped_at_least(4);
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
         states_repeated_ignored={} stale_spells={stale}",
        a.lost(),
        a.dropped,
        figures.join(", "),
        plant_hold.join(", "),
        cs["states_repeated"]
    );
    let _ = std::fs::remove_dir_all(&rig.dir);
}
