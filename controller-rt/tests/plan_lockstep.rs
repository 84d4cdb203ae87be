//! MPC in simulated time, on the real ports against an in-process stand-in for `sim-plant serve
//! --clock sim`: the planner is a participant with one policy step of latency. At each step
//! `t ≥ 1` of a planned episode the tick holds the plant's time still until the plan made from
//! step `t − 1` is there, however long the planner takes, so that plan runs at step `t`; a planner
//! that stops answering costs one `mpc.plan_wait_s` and the episode completes on the last gains.
//! The tick's waits for plans and for its steps to go out allocate nothing (counted per thread).

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::master::Master;
use common::*;
use controller_rt::{
    Executor, LinkIo, LockstepClock, Runner, plan_exchange, policy_exchange,
    spawn_intake_with_plans,
};
use shared_types::alloc_count::{self, CountingAlloc};
use shared_types::link::{Link, Pub, Sub, Topic, unique_prefix};
use shared_types::{ControlRequest, ControllerMode, EpisodeRecord, PolicyMsg, StepMsg};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// What the planner made: (episode id, the step it planned from, plan id).
type Made = Vec<(u64, u32, u64)>;

/// The planner and the learner, on one thread: policy 1 (zero) and a request for `n` planned
/// episodes; for each step `s` of a planned episode with `s + 1 < T`, after `delay` of "compute",
/// a plan from `s + 1` whose feedforward names it (`0.01 · id`), unless `silent(k, s)` (`k` the
/// episode's index); until `n` records arrived.
fn planner_and_learner(
    prefix: &str,
    n: u32,
    delay: Duration,
    silent: impl Fn(u64, u32) -> bool,
) -> (Made, Vec<Box<EpisodeRecord>>) {
    let link = Link::open(prefix, "learner").unwrap();
    let policy_pub: Pub<PolicyMsg> = link.publisher().unwrap();
    let control: Pub<ControlRequest> = link.publisher().unwrap();
    let episodes: Sub<EpisodeRecord> = link.subscriber().unwrap();
    let steps: Sub<StepMsg> = link.subscriber().unwrap();
    let plans: Pub<PolicyMsg> = link.publisher_on(Topic::Plan).unwrap();
    let send = |p: &Pub<PolicyMsg>, m: &PolicyMsg| {
        // SAFETY: both are valid PolicyMsg; copied in place.
        p.send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(m, dst, 1) })
            .unwrap();
    };
    let t0 = Instant::now();
    while policy_pub.subscribers() == 0 || control.subscribers() == 0 || plans.subscribers() == 0 {
        assert!(t0.elapsed() < Duration::from_secs(30), "no controller");
        std::thread::sleep(Duration::from_millis(1));
    }
    send(&policy_pub, &policy(1, TOKEN, |_, _| 0.0));
    let mut req = run_request(1, 1, n, false);
    req.planned = 1;
    control.send(&req).unwrap();
    let (mut made, mut recs) = (Made::new(), Vec::new());
    let mut first_episode = None;
    let mut id = 0;
    while recs.len() < n as usize {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "{} records",
            recs.len()
        );
        while let Some(m) = steps.receive().unwrap() {
            assert_eq!(m.token, TOKEN);
            let k = m.episode_id - *first_episode.get_or_insert(m.episode_id);
            if m.planned != 1 || m.step + 1 >= m.horizon || silent(k, m.step) {
                continue;
            }
            std::thread::sleep(delay);
            id += 1;
            let mut p = policy(id, TOKEN, move |_, _| 0.01 * id as f64);
            p.start_step = m.step + 1;
            p.episode_id = m.episode_id;
            send(&plans, &p);
            made.push((m.episode_id, m.step, id));
        }
        while let Some(e) = episodes.receive().unwrap() {
            recs.push(Box::new(*e));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    (made, recs)
}

struct Ran {
    made: Made,
    recs: Vec<Box<EpisodeRecord>>,
    counters: controller_rt::Counters,
    gated_s: f64,
    plans_rejected: u64,
    plan_waits: controller_rt::runner::PlanWaits,
    /// Allocations on the tick thread after the warm-up.
    allocs: u64,
}

/// Runs the controller (this thread) in lockstep with the stand-in plant, the learner gate on,
/// against [`planner_and_learner`].
fn run(
    tag: &str,
    config: &str,
    n: u32,
    delay: Duration,
    silent: impl Fn(u64, u32) -> bool + Send + 'static,
) -> Ran {
    run_with(tag, config, move |p| {
        planner_and_learner(p, n, delay, silent)
    })
}

/// As [`run`], against `other` (on its own thread, given the prefix).
fn run_with(
    tag: &str,
    config: &str,
    other: impl FnOnce(&str) -> (Made, Vec<Box<EpisodeRecord>>) + Send + 'static,
) -> Ran {
    let prefix = unique_prefix(tag);
    let s = settings(config);
    let period = s.period_ns;
    let (slots, intake) = policy_exchange(s.policy_limits());
    let (plan_slots, plan_intake) = plan_exchange(s.policy_limits());
    let (io, side) = LinkIo::open(&prefix).unwrap();
    let intake =
        spawn_intake_with_plans(&prefix, side, intake, plan_intake, |_, _| {}, |_, _| {}).unwrap();
    let master = Master::spawn(&prefix, period, None);
    let done = Arc::new(AtomicBool::new(false));
    let d = done.clone();
    let mut clock = LockstepClock::open(&io.link, period, Duration::from_secs(10), move || {
        d.load(Ordering::SeqCst)
    })
    .unwrap();
    clock.join().unwrap();
    let mut r = Runner::new(clock, io, Executor::with_plans(s, slots, plan_slots));
    while r.exec.mode() != ControllerMode::Hold || r.exec.counters().ticks < 50 {
        r.tick();
    }
    r.set_learner_gate(true);
    let (p, d) = (prefix.clone(), done.clone());
    let other = std::thread::spawn(move || {
        let out = other(&p);
        d.store(true, Ordering::SeqCst);
        out
    });
    let mut allocs = 0;
    while !done.load(Ordering::SeqCst) {
        let ((), n) = alloc_count::counted(|| r.tick());
        allocs += n.this_thread;
        assert!(r.clock.error().is_none(), "{:?}", r.clock.error());
    }
    let (made, recs) = other.join().unwrap();
    r.clock.leave();
    let report = master.join();
    intake.stop();
    assert_eq!(r.timing.deadline_misses, 0);
    // Every step reached the plant before its next period (deterministic disturbances).
    let c = *r.exec.counters();
    assert_eq!(
        (report.steps_seen, report.steps_late),
        (c.policy_steps, 0),
        "{report:?}"
    );
    Ran {
        made,
        recs,
        counters: c,
        gated_s: r.clock.stats().gated_ns as f64 * 1e-9,
        plans_rejected: r.exec.plans().unwrap().rejected(),
        plan_waits: r.plan_waits(),
        allocs,
    }
}

/// The plan made from step `s` of `episode`.
fn made_from(made: &Made, episode: u64, s: usize) -> Option<u64> {
    made.iter()
        .find(|m| m.0 == episode && m.1 as usize == s)
        .map(|m| m.2)
}

#[test]
fn in_lockstep_the_plan_made_from_step_t_minus_1_runs_at_step_t_however_slow_the_planner() {
    // 20 ms of planning per step: four times the wall time the lockstep needs for a whole step.
    let ran = run(
        "plan_lockstep",
        SMALL,
        3,
        Duration::from_millis(20),
        |_, _| false,
    );
    assert_eq!(ran.recs.len(), 3);
    for rec in &ran.recs {
        assert_eq!((rec.steps, rec.end), (10, 0), "complete");
        assert_eq!(rec.plan_id[0], 0, "step 0 runs the policy");
        for t in 1..10 {
            let want = made_from(&ran.made, rec.episode_id, t - 1).unwrap();
            assert_eq!(rec.plan_id[t], want, "episode {} step {t}", rec.episode_id);
            assert_eq!(rec.u[t][0], 0.01 * want as f64, "its gains ran");
        }
        assert_eq!(rec.plans_applied, 9);
    }
    let c = ran.counters;
    assert_eq!(
        (c.plans_applied, c.plan_steps_late, c.plan_waits_expired),
        (27, 0, 0)
    );
    assert_eq!(ran.plans_rejected, 0);
    let w = ran.plan_waits;
    eprintln!(
        "{} waits for 27 plans of 20 ms: {:.3} s, {:.2} ms each beyond the planner's time, \
         longest {:.2} ms",
        w.ticks,
        w.wall_ns as f64 * 1e-9,
        (w.wall_ns as f64 * 1e-6 / 27.0) - 20.0,
        w.max_ns as f64 * 1e-6
    );
    assert_eq!(w.ticks, 27, "one wait per planned step");
    assert_eq!(ran.allocs, 0, "allocations on the tick");
    assert!(
        ran.gated_s > 27.0 * 0.015,
        "the plant's time stood still: {} s",
        ran.gated_s
    );
}

#[test]
fn a_planner_that_stops_answering_costs_one_wait_and_the_episode_completes() {
    let config = format!("{SMALL}[mpc]\nplan_wait_s = 0.5\n");
    // Silent from step 4 of the first episode on (its plans for steps 5..9 never come); it
    // answers every step of the second.
    let ran = run(
        "plan_lockstep_silent",
        &config,
        2,
        Duration::ZERO,
        |k, s| k == 0 && s >= 4,
    );
    let (a, b) = (&ran.recs[0], &ran.recs[1]);
    assert_eq!(
        (a.steps, a.end, b.steps, b.end),
        (10, 0, 10, 0),
        "both complete"
    );
    let last = made_from(&ran.made, a.episode_id, 3).unwrap();
    for t in 1..10 {
        let want = made_from(&ran.made, a.episode_id, (t - 1).min(3)).unwrap();
        assert_eq!(
            a.plan_id[t], want,
            "step {t}: the last accepted gains go on"
        );
    }
    assert_eq!(a.plan_id[9], last);
    for t in 1..10 {
        assert_eq!(
            b.plan_id[t],
            made_from(&ran.made, b.episode_id, t - 1).unwrap()
        );
    }
    let c = ran.counters;
    // One wait ran out (at step 5); steps 5..9 ran on the plan from step 3.
    assert_eq!((c.plan_waits_expired, c.plan_steps_late), (1, 5));
    assert!(ran.gated_s >= 0.5, "{} s", ran.gated_s);
    assert_eq!(ran.allocs, 0, "allocations on the tick");
}

#[test]
fn a_stop_ends_the_wait_for_a_plan_at_once() {
    // A planner that never answers, a wait of up to a minute, and the learner's Stop after 0.3 s.
    let config = format!("{SMALL}[mpc]\nplan_wait_s = 60.0\n");
    let t0 = Instant::now();
    let ran = run_with("plan_lockstep_stop", &config, |prefix| {
        let link = Link::open(prefix, "learner").unwrap();
        let policy_pub: Pub<PolicyMsg> = link.publisher().unwrap();
        let control: Pub<ControlRequest> = link.publisher().unwrap();
        let episodes: Sub<EpisodeRecord> = link.subscriber().unwrap();
        let steps: Sub<StepMsg> = link.subscriber().unwrap();
        while policy_pub.subscribers() == 0 || control.subscribers() == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
        let p = policy(1, TOKEN, |_, _| 0.0);
        // SAFETY: both are valid PolicyMsg; copied in place.
        policy_pub
            .send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(&*p, dst, 1) })
            .unwrap();
        let mut req = run_request(1, 1, 1, false);
        req.planned = 1;
        control.send(&req).unwrap();
        while steps.receive().unwrap().is_none() {
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(Duration::from_millis(300));
        control.send(&stop_request(2)).unwrap();
        loop {
            if let Some(e) = episodes.receive().unwrap() {
                return (Made::new(), vec![Box::new(*e)]);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    });
    let rec = &ran.recs[0];
    assert_eq!(
        (rec.end, rec.steps),
        (shared_types::EpisodeEnd::AbortedStop as u32, 1)
    );
    assert_eq!(ran.counters.plan_waits_expired, 0);
    assert_eq!(ran.allocs, 0, "allocations on the tick");
    assert!(t0.elapsed() < Duration::from_secs(30), "{:?}", t0.elapsed());
}
