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

/// One lockstep run on the real ports with the learner gate: a learner thread that waits
/// `delay` of wall time before each policy (the first after its request's reset, so the
/// controller waits for it). Returns every record's contents, bit for bit.
fn gated_run(delay: Duration) -> Vec<Vec<u64>> {
    use shared_types::link::{Pub, Sub};
    use shared_types::{ControlRequest, EpisodeRecord, PolicyMsg};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    let prefix = unique_prefix("lockstep_determinism");
    let s = settings(SMALL);
    let (slots, intake) = policy_exchange(s.policy_limits());
    let (io, side) = LinkIo::open(&prefix).unwrap();
    let intake = controller_rt::spawn_intake(&prefix, side, intake, |_, _| {}).unwrap();
    let master = Master::spawn(&prefix, P, None);
    let done = Arc::new(AtomicBool::new(false));
    let d = done.clone();
    let mut clock = LockstepClock::open(&io.link, P, Duration::from_secs(10), move || {
        d.load(Ordering::SeqCst)
    })
    .unwrap();
    clock.join().unwrap();
    let mut r = Runner::new(clock, io, Executor::new(s, slots));
    while r.exec.mode() != ControllerMode::Hold || r.exec.counters().ticks < 50 {
        r.tick();
    }
    r.set_learner_gate(true);
    let (p2, d) = (prefix.clone(), done.clone());
    let learner = std::thread::spawn(move || {
        let link = Link::open(&p2, "learner").unwrap();
        let policy_pub: Pub<PolicyMsg> = link.publisher().unwrap();
        let control: Pub<ControlRequest> = link.publisher().unwrap();
        let episodes: Sub<EpisodeRecord> = link.subscriber().unwrap();
        let t0 = Instant::now();
        while policy_pub.subscribers() == 0 || control.subscribers() == 0 {
            assert!(t0.elapsed() < Duration::from_secs(60));
            std::thread::sleep(Duration::from_millis(1));
        }
        let send_policy = |p: &PolicyMsg| {
            // SAFETY: both are valid PolicyMsg; copied in place.
            policy_pub
                .send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(p, dst, 1) })
                .unwrap();
        };
        let mut out = Vec::new();
        let collect = |k: usize, out: &mut Vec<Vec<u64>>| {
            let t0 = Instant::now();
            while out.len() < k {
                assert!(t0.elapsed() < Duration::from_secs(60), "episodes");
                while let Some(e) = episodes.receive().unwrap() {
                    let mut v = vec![e.episode_id, e.policy_id, e.start_ns, u64::from(e.end)];
                    v.push(u64::from(e.steps));
                    for t in 0..e.steps as usize {
                        v.extend(e.x[t].iter().map(|x| x.to_bits()));
                        v.extend(e.u[t].iter().map(|x| x.to_bits()));
                        v.extend(e.eps[t].iter().map(|x| x.to_bits()));
                        v.push(e.stamp_ns[t]);
                    }
                    out.push(v);
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        };
        std::thread::sleep(delay);
        control.send(&run_request(1, 1, 3, true)).unwrap();
        std::thread::sleep(delay);
        send_policy(&policy(1, TOKEN, |t, i| 0.3 * (t as f64 - 4.0 + i as f64)));
        collect(3, &mut out);
        std::thread::sleep(delay);
        control.send(&run_request(2, 2, 2, true)).unwrap();
        std::thread::sleep(delay);
        send_policy(&policy(2, TOKEN, |t, _| -0.2 * t as f64));
        collect(5, &mut out);
        d.store(true, Ordering::SeqCst);
        out
    });
    while !done.load(Ordering::SeqCst) {
        r.tick();
        assert!(r.clock.error().is_none(), "{:?}", r.clock.error());
    }
    let out = learner.join().unwrap();
    r.clock.leave();
    assert!(master.join().deserted);
    intake.stop();
    out
}

#[test]
fn with_the_learner_gate_the_learners_speed_does_not_change_the_run() {
    let quick = gated_run(Duration::ZERO);
    let slow = gated_run(Duration::from_millis(150));
    assert_eq!(quick.len(), 5);
    for (k, (a, b)) in quick.iter().zip(&slow).enumerate() {
        assert!(a.len() > 5 + 10 * 4, "episode {k} ran");
        assert_eq!(
            a, b,
            "episode {k} (id, policy, start, end, steps, rows) bit for bit"
        );
    }
}
