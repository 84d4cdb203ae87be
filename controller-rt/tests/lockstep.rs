//! The lockstep clock against an in-process stand-in for `sim-plant serve --clock sim`: one plant
//! tick per executor tick on the plant's time, and a plant that stops ticking, never comes, or
//! ticks at another rate named as such.

mod common;

use std::time::{Duration, Instant};

use common::master::Master;
use common::*;
use controller_rt::{Clock, Executor, LinkIo, LockstepClock, Runner, policy_exchange};
use shared_types::ControllerMode;
use shared_types::link::lockstep::LockstepError;
use shared_types::link::{Link, unique_prefix};

const P: u64 = 10_000_000;

#[test]
fn each_tick_runs_on_one_plant_tick_on_the_plants_time_and_a_clean_exit_leaves() {
    let prefix = unique_prefix("lockstep_run");
    let s = settings(SMALL);
    let master = Master::spawn(&prefix, P, None);
    let (slots, _intake) = policy_exchange(s.policy_limits());
    let (io, _side) = LinkIo::open(&prefix).unwrap();
    let mut clock = LockstepClock::open(&io.link, P, Duration::from_secs(10), || false).unwrap();
    let first = clock.join().unwrap();
    assert_eq!(clock.now_ns(), first.sim_ns);
    let mut r = Runner::new(clock, io, Executor::new(s, slots));
    for k in 1..=300u64 {
        r.tick();
        assert_eq!(r.clock.now_ns(), first.sim_ns + k * P, "tick {k}");
    }
    assert!(r.clock.error().is_none());
    assert_eq!(r.exec.mode(), ControllerMode::Hold);
    assert_eq!(r.timing.deadline_misses, 0);
    assert!(
        r.timing.lateness.percentiles().max <= 1.0,
        "lateness 0 (its bucket, 1 µs)"
    );
    let stats = r.clock.stats();
    assert_eq!(stats.wait.waits, 300);
    assert_eq!(stats.sim_ns, 300 * P);
    r.clock.leave();
    let report = master.join();
    assert!(report.deserted, "{report:?}");
    // The joined tick, then one per executor tick (the last one answered or not).
    assert!((300..=301).contains(&report.ticks), "{report:?}");
}

#[test]
fn the_clock_names_the_plant_when_it_stops_ticking() {
    let prefix = unique_prefix("lockstep_silent");
    let master = Master::spawn(&prefix, P, Some(20));
    let link = Link::open(&prefix, "controller").unwrap();
    let mut clock = LockstepClock::open(&link, P, Duration::from_secs(1), || false).unwrap();
    clock.join().unwrap();
    let t0 = Instant::now();
    while clock.error().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(30), "no error");
        let d = clock.now_ns() + P;
        clock.sleep_until(d);
    }
    let e = clock.error().unwrap();
    let LockstepError::PlantSilent {
        last_seq, waited_s, ..
    } = e
    else {
        panic!("{e:?}");
    };
    assert_eq!(last_seq, Some(19));
    assert!(waited_s >= 1.0, "{waited_s}");
    let msg = e.to_string();
    assert!(
        msg.contains("sim-plant") && msg.contains("tick 19"),
        "{msg}"
    );
    // The clock stays where it stopped and holds no longer.
    let now = clock.now_ns();
    clock.sleep_until(now + 10 * P);
    assert_eq!(clock.now_ns(), now);
    assert!(!clock.hold_still());
    master.stop();
}

#[test]
fn joining_without_a_plant_names_sim_plant() {
    let prefix = unique_prefix("lockstep_none");
    let link = Link::open(&prefix, "controller").unwrap();
    let mut clock = LockstepClock::open(&link, P, Duration::from_secs(1), || false).unwrap();
    let e = clock.join().unwrap_err();
    assert!(
        matches!(e, LockstepError::PlantSilent { last_seq: None, .. }),
        "{e:?}"
    );
    assert!(e.to_string().contains("sim-plant serve --clock sim"), "{e}");
}

#[test]
fn a_plant_ticking_at_another_rate_is_refused() {
    let prefix = unique_prefix("lockstep_period");
    let master = Master::spawn(&prefix, 2 * P, None);
    let link = Link::open(&prefix, "controller").unwrap();
    let mut clock = LockstepClock::open(&link, P, Duration::from_secs(5), || false).unwrap();
    assert_eq!(
        clock.join(),
        Err(LockstepError::PeriodMismatch {
            plant_ns: 2 * P,
            ours_ns: P
        })
    );
    master.stop();
}

#[test]
fn a_shutdown_interrupts_the_wait_for_a_silent_plant() {
    let prefix = unique_prefix("lockstep_stop");
    let master = Master::spawn(&prefix, P, Some(5));
    let link = Link::open(&prefix, "controller").unwrap();
    let t0 = Instant::now();
    let stop = move || t0.elapsed() > Duration::from_millis(500);
    let mut clock = LockstepClock::open(&link, P, Duration::from_secs(30), stop).unwrap();
    clock.join().unwrap();
    while clock.error().is_none() {
        let d = clock.now_ns() + P;
        clock.sleep_until(d);
    }
    assert_eq!(clock.error(), Some(LockstepError::Interrupted));
    assert!(
        t0.elapsed() < Duration::from_secs(20),
        "not the 30 s timeout"
    );
    master.stop();
}
