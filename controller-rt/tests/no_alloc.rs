//! Zero heap allocations in the tick, the iceoryx2 link calls included: 100 000+ ticks through
//! episode boundaries, a policy swap, a rejected policy, mid-episode plan swaps (MPC) and a
//! rejected plan, every policy step published, a stale-state hold and a safe-stop, while one
//! learner (with its planner) disconnects and another (and a status observer) connects after
//! start-up, on real iceoryx2 ports (in-process, unique prefix), counted by a per-thread counting
//! allocator.
//!
//! iceoryx2 is pinned to 0.9.3 because 0.10.0 allocates in every `loan_uninit`; and since a port
//! allocates when it sets up a connection to a new peer, the learner's ports are on the intake
//! thread (see `controller_rt::io`). If a dependency update or a change of that layout brings an
//! allocation into the tick, this test fails.

mod common;

use shared_types::alloc_count::{self, CountingAlloc};
use std::time::{Duration, Instant};

use common::*;
use controller_rt::{
    Executor, Io, LinkIo, ManualClock, Runner, plan_exchange, policy_exchange, spawn_intake,
    spawn_intake_with_plans,
};
use shared_types::link::{Link, Pub, Sub, Topic, unique_prefix};
use shared_types::{
    Command, ControlRequest, ControllerMode, EpisodeRecord, PlantState, PolicyMsg, StatusMsg,
    StepMsg,
};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// Allocations on this thread while `f` runs (the harness's other threads may allocate).
fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let (r, c) = alloc_count::counted(f);
    (r, c.this_thread)
}

#[test]
fn the_counter_sees_allocations() {
    let (_, n) = counted(|| format!("{:?}", [1.0; 7]));
    assert!(n >= 1);
}

/// A learner's four ports and its planner's two (its own node); dropping them disconnects it.
struct LearnerPorts {
    policy: Pub<PolicyMsg>,
    control: Pub<ControlRequest>,
    episodes: Sub<EpisodeRecord>,
    status: Sub<StatusMsg>,
    steps: Sub<StepMsg>,
    plan: Pub<PolicyMsg>,
    _link: Link,
}

/// A learner and what it received (kept after it disconnects).
#[derive(Default)]
struct Learner {
    ports: Option<LearnerPorts>,
    episodes: Vec<(u64, u64, u32, u32, u32)>, // (episode id, policy id, end, steps, plans applied)
    statuses: u64,
}

impl Learner {
    fn connect(prefix: &str, name: &str) -> Self {
        let link = Link::open(prefix, name).unwrap();
        Self {
            ports: Some(LearnerPorts {
                policy: link.publisher().unwrap(),
                control: link.publisher().unwrap(),
                episodes: link.subscriber().unwrap(),
                status: link.subscriber().unwrap(),
                steps: link.subscriber().unwrap(),
                plan: link.publisher_on(Topic::Plan).unwrap(),
                _link: link,
            }),
            ..Self::default()
        }
    }
    fn ports(&self) -> &LearnerPorts {
        self.ports.as_ref().expect("a connected learner")
    }
    fn publish_policy(&self, p: &PolicyMsg) {
        self.ports()
            .policy
            // SAFETY: both are valid PolicyMsg; copied in place (2.9 MB never touches the stack).
            .send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(p, dst, 1) })
            .unwrap();
    }
    fn publish_plan(&self, p: &PolicyMsg) {
        self.ports()
            .plan
            // SAFETY: both are valid PolicyMsg; copied in place.
            .send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(p, dst, 1) })
            .unwrap();
    }
    fn poll(&mut self) {
        let Some(p) = &self.ports else { return };
        while let Some(e) = p.episodes.receive().unwrap() {
            self.episodes
                .push((e.episode_id, e.policy_id, e.end, e.steps, e.plans_applied));
        }
        self.statuses += p.status.drain(|_| {}).unwrap() as u64;
    }
}

/// The plant and learner sides, in the test thread (their calls are not counted).
struct World {
    state_pub: Pub<PlantState>,
    cmd_sub: Sub<Command>,
    plant: FakePlant,
    a: Learner,
    b: Learner,
    observer: Option<(Sub<StatusMsg>, Link)>,
    observed: u64,
    total_allocs: u64,
    counted_ticks: u64,
    request_id: u64,
    /// The last plan id published, the last episode planned, steps seen by the planner.
    plan_id: u64,
    planned_episode: u64,
    steps_seen: u64,
    /// Episodes that got two plans in one step (and a refused one).
    doubled: u64,
    ticks: u64,
    _link: Link,
}

impl World {
    fn request(&mut self, who: char, n: u32) {
        self.request_id += 1;
        let l = if who == 'a' { &self.a } else { &self.b };
        let mut r = run_request(self.request_id, 0, n, true);
        r.planned = 1;
        l.ports().control.send(&r).unwrap();
    }

    /// The planner of the connected learner, after a tick: in every third planned episode, once
    /// its step 2 is published, a plan from step 3 (waited for until it is ready, so the swap
    /// happens on the tick it would on a real link without delay); every 12th episode a second
    /// plan in the same step, and one with a bad token.
    fn plan(&mut self, r: &Runner<ManualClock, LinkIo>) {
        let (episode, next) = r.exec.plans().unwrap().running();
        if episode == 0
            || !episode.is_multiple_of(3)
            || next != 3
            || self.planned_episode == episode
        {
            return;
        }
        let l = match (&self.a.ports, &self.b.ports) {
            (Some(_), _) => &self.a,
            (None, Some(_)) => &self.b,
            _ => return,
        };
        self.planned_episode = episode;
        wait_for("step 2 published", || !r.io.steps_pending());
        let mut seen = None;
        wait_for("step 2 received", || {
            while let Some(m) = l.ports().steps.receive().unwrap() {
                self.steps_seen += 1;
                seen = Some(*m);
            }
            seen.is_some_and(|m| m.episode_id == episode && m.step == 2)
        });
        let m = seen.unwrap();
        assert_eq!((m.token, m.planned, m.horizon), (TOKEN, 1, 10));
        let plans = r.exec.plans().unwrap();
        let rejected = plans.rejected();
        let n = if episode.is_multiple_of(12) { 2 } else { 1 };
        for k in 0..n {
            self.plan_id += 1;
            let mut p = policy(self.plan_id, TOKEN, move |t, i| {
                0.3 + 0.01 * (t + i + k) as f64
            });
            p.start_step = 3;
            p.episode_id = episode;
            l.publish_plan(&p);
        }
        let id = self.plan_id;
        wait_for("the plan", || plans.ready_id() == Some(id));
        if n == 2 {
            self.doubled += 1;
            let mut bad = policy(self.plan_id + 1, TOKEN + 1, |_, _| 0.0);
            bad.start_step = 3;
            bad.episode_id = episode;
            l.publish_plan(&bad);
            wait_for("the plan's rejection", || plans.rejected() == rejected + 1);
        }
    }
}

fn wait_for(what: &str, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < Duration::from_secs(60), "{what} never came");
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn a_hundred_thousand_ticks_with_swaps_rejections_holds_and_late_learners_do_not_allocate() {
    let prefix = unique_prefix("no_alloc");
    let s = settings(SMALL);
    let period = s.period_ns as f64 * 1e-9;
    let (slots, intake) = policy_exchange(s.policy_limits());
    let (plan_slots, plan_intake) = plan_exchange(s.policy_limits());
    let (io, learner_side) = LinkIo::open(&prefix).unwrap();
    let intake = spawn_intake_with_plans(
        &prefix,
        learner_side,
        intake,
        plan_intake,
        |_, _| {},
        |_, _| {},
    )
    .unwrap();
    let link = Link::open(&prefix, "plant").unwrap();
    let mut w = World {
        state_pub: link.publisher().unwrap(),
        cmd_sub: link.subscriber().unwrap(),
        plant: FakePlant::new(2),
        a: Learner::connect(&prefix, "learner-a"),
        b: Learner::default(),
        observer: None,
        observed: 0,
        total_allocs: 0,
        counted_ticks: 0,
        request_id: 0,
        plan_id: 0,
        planned_episode: 0,
        steps_seen: 0,
        doubled: 0,
        ticks: 0,
        _link: link,
    };
    let exec = Executor::with_plans(s, slots, plan_slots);
    let mut r = Runner::new(ManualClock::new(1_000_000_000), io, exec);

    // One tick of the world: plant publishes, controller ticks (counted or not), plant applies
    // the command, the learners read.
    let tick = |r: &mut Runner<ManualClock, LinkIo>, w: &mut World, count: bool| {
        if w.plant.publishing {
            w.plant.st.seq += 1;
            w.plant.st.stamp_ns = r.next_release();
            w.state_pub.send(&w.plant.st).unwrap();
        }
        if count {
            let ((), n) = counted(|| r.tick());
            w.total_allocs += n;
            w.counted_ticks += 1;
        } else {
            r.tick();
        }
        while let Some(c) = w.cmd_sub.receive().unwrap() {
            let c = *c;
            w.plant.apply(&c, period);
        }
        // The world runs far faster than real time: every 40 ticks (8 steps and 4 statuses, of
        // the outgoing mailbox's 64) it lets the intake thread catch up, so no step is dropped.
        w.ticks += 1;
        if w.ticks.is_multiple_of(40) {
            wait_for("the intake thread", || !r.io.steps_pending());
        }
        w.plan(r);
        w.a.poll();
        w.b.poll();
        if let Some((sub, _)) = &w.observer {
            w.observed += sub.drain(|_| {}).unwrap() as u64;
        }
        if r.exec.pending_record().is_some() {
            // A record waits for the intake thread to return a buffer: let it run.
            std::thread::yield_now();
        }
    };

    // Warm-up, not counted: the plant's ports connect (first sends allocate), every path runs once.
    let t0 = Instant::now();
    while r.exec.mode() != ControllerMode::Hold || w.a.statuses == 0 {
        assert!(t0.elapsed() < Duration::from_secs(60));
        tick(&mut r, &mut w, false);
    }
    w.a.publish_policy(&policy(1, TOKEN, |t, i| 0.1 * (t + i) as f64));
    wait_for("policy 1", || r.exec.slots().ready_id() == Some(1));
    w.a.publish_policy(&policy(2, TOKEN + 1, |_, _| 0.0)); // untrusted
    wait_for("the first rejection", || r.exec.slots().rejected() == 1);
    w.request('a', 3);
    let t0 = Instant::now();
    while w.a.episodes.len() < 3 {
        assert!(t0.elapsed() < Duration::from_secs(60), "warm-up episodes");
        tick(&mut r, &mut w, false);
    }

    // Counted: 100 000+ ticks.
    let mut phase = 0;
    let mut k = 0u64;
    w.request('a', 5000);
    while w.counted_ticks < 100_000 || phase < 8 {
        k += 1;
        match (phase, k) {
            (0, 20_000) => {
                // A new policy: swapped in at the next boundary.
                w.a.publish_policy(&policy(3, TOKEN, |_, _| 0.2));
                wait_for("policy 3", || r.exec.slots().ready_id() == Some(3));
                phase = 1;
            }
            (1, 30_000) => {
                // A rejected policy (NaN gain); the running one stays.
                let mut bad = policy(4, TOKEN, |_, _| 0.2);
                bad.feedback[3][0] = f64::NAN;
                w.a.publish_policy(&bad);
                wait_for("the second rejection", || r.exec.slots().rejected() == 2);
                phase = 2;
            }
            (2, 40_000) => {
                // Learner A goes away in the middle of its request; the episodes go on.
                w.a.ports = None;
                phase = 3;
            }
            (3, 45_000) => {
                // Learner B connects after start-up and publishes a policy.
                w.b = Learner::connect(&prefix, "learner-b");
                w.b.publish_policy(&policy(5, TOKEN, |_, _| -0.1));
                wait_for("policy 5", || r.exec.slots().ready_id() == Some(5));
                phase = 4;
            }
            (4, 50_000) => {
                // A stalled plant: the watchdog holds and aborts the episode.
                w.plant.publishing = false;
                phase = 5;
            }
            (5, 50_020) => {
                w.plant.publishing = true;
                w.request('b', 2000);
                phase = 6;
            }
            (6, 60_000) => {
                // A status observer connects late too.
                let l = Link::open(&prefix, "observer").unwrap();
                w.observer = Some((l.subscriber().unwrap(), l));
                phase = 7;
            }
            (7, 70_000) => {
                // A NaN state: safe-stop, then told to stop and run again.
                w.plant.st.q[0] = f64::NAN;
                phase = 8;
            }
            (8, 70_010) => {
                w.plant.st.q[0] = 0.0;
                w.plant.st.qd = [0.0; 8];
                w.request_id += 1;
                let stop = stop_request(w.request_id);
                w.b.ports().control.send(&stop).unwrap();
            }
            (8, 70_020) => w.request('b', 2000),
            _ => {}
        }
        tick(&mut r, &mut w, true);
    }
    // Stop, and let every record reach the learner.
    w.request_id += 1;
    w.b.ports()
        .control
        .send(&stop_request(w.request_id))
        .unwrap();
    let t0 = Instant::now();
    while r.exec.mode() != ControllerMode::Hold
        || r.exec.pending_record().is_some()
        || intake.counts().episodes_published < r.exec.counters().episodes
    {
        assert!(t0.elapsed() < Duration::from_secs(60), "the last records");
        tick(&mut r, &mut w, false);
    }
    for _ in 0..200 {
        tick(&mut r, &mut w, false);
    }
    let published = intake.stop();

    let c = *r.exec.counters();
    let plans = r.exec.plans().unwrap();
    eprintln!(
        "counted {} ticks, {} episodes (A got {}, B {}), statuses A {} B {} observer {}, \
         {} mailbox-full ticks, {} allocations; plans {} accepted, {} applied, {} rejected; \
         {} steps published",
        w.counted_ticks,
        c.episodes,
        w.a.episodes.len(),
        w.b.episodes.len(),
        w.a.statuses,
        w.b.statuses,
        w.observed,
        r.link_errors.mailbox_full,
        w.total_allocs,
        plans.accepted(),
        c.plans_applied,
        plans.rejected(),
        published.steps_published,
    );
    // Mid-episode swaps happened, in both learners' episodes, and the tick took every one.
    let planned = |l: &Learner| l.episodes.iter().filter(|e| e.4 > 0).count();
    assert!(
        planned(&w.a) > 50 && planned(&w.b) > 50,
        "{} {}",
        planned(&w.a),
        planned(&w.b)
    );
    // Of two plans in one step only the second runs (an episode may end before its plan ran).
    let (accepted, doubled) = (plans.accepted(), w.doubled);
    assert!(
        (accepted - doubled - 2..=accepted - doubled).contains(&c.plans_applied),
        "{} applied of {accepted} accepted, {doubled} superseded",
        c.plans_applied
    );
    assert!(
        doubled >= 20 && plans.rejected() == doubled,
        "{}",
        plans.rejected()
    );
    assert_eq!(
        published.steps_published, c.policy_steps,
        "every step went out"
    );
    assert!(w.steps_seen > 1000, "{}", w.steps_seen);
    let ids: std::collections::BTreeSet<u64> =
        w.a.episodes
            .iter()
            .chain(&w.b.episodes)
            .map(|e| e.1)
            .collect();
    assert!(
        ids.contains(&1) && ids.contains(&3) && ids.contains(&5),
        "the three policies ran: {ids:?}"
    );
    for got in [&w.a.episodes, &w.b.episodes] {
        assert!(got.len() > 50, "{} episodes", got.len());
        for pair in got.windows(2) {
            assert_eq!(pair[1].0, pair[0].0 + 1, "every record arrived, in order");
        }
    }
    assert!(w.b.episodes[0].0 > w.a.episodes.last().unwrap().0);
    assert_eq!(
        published.episodes_published, c.episodes,
        "every record was published"
    );
    assert_eq!(r.exec.slots().rejected(), 2);
    assert_eq!(c.stale_state, 1);
    assert_eq!(c.non_finite_state, 1);
    assert!(w.a.statuses > 100 && w.b.statuses > 100 && w.observed > 100);
    assert_eq!(r.link_errors.send + r.link_errors.receive, 0);
    assert_eq!(published.send_errors + published.receive_errors, 0);
    assert_eq!(
        w.total_allocs, 0,
        "{} allocations in {} counted ticks",
        w.total_allocs, w.counted_ticks
    );
}

/// The limit of the design, shown: a new peer of one of the tick's own (plant) ports — here a
/// second command subscriber — makes the tick allocate once to connect to it. This is why the
/// learner's ports are not on the tick thread, and shows the counter would see it.
#[test]
fn a_new_peer_on_a_tick_port_is_what_allocates() {
    let prefix = unique_prefix("no_alloc_peer");
    let s = settings(SMALL);
    let (slots, _intake) = policy_exchange(s.policy_limits());
    let (io, _learner_side) = LinkIo::open(&prefix).unwrap();
    let link = Link::open(&prefix, "plant").unwrap();
    let state_pub: Pub<PlantState> = link.publisher().unwrap();
    let _cmd_sub: Sub<Command> = link.subscriber().unwrap();
    let mut r = Runner::new(ManualClock::new(1_000_000_000), io, Executor::new(s, slots));
    let mut st = FakePlant::new(2).st;
    let mut ticks = |r: &mut Runner<ManualClock, LinkIo>, n: usize| {
        let mut allocs = 0;
        for _ in 0..n {
            st.seq += 1;
            st.stamp_ns = r.next_release();
            state_pub.send(&st).unwrap();
            allocs += counted(|| r.tick()).1;
        }
        allocs
    };
    ticks(&mut r, 50);
    assert_eq!(ticks(&mut r, 50), 0, "steady state");
    let extra: Sub<Command> = link.subscriber().unwrap();
    let n = ticks(&mut r, 50);
    assert!(n > 0, "connecting to a new command subscriber allocates");
    assert_eq!(ticks(&mut r, 50), 0, "once");
    drop(extra);
}

/// SMALL with the arm2d robot model and one end-effector point with its velocity (dX = 10).
fn with_end_effector() -> String {
    let text = SMALL.replace(
        "[policy]",
        "[state]\nee_points = [[0.0, 0.0, 0.0]]\nee_velocities = true\n[policy]",
    );
    format!("{text}[robot]\nmodel = \"arm2d\"\n")
}

#[test]
fn end_effector_points_on_the_tick_come_from_the_robot_model_and_do_not_allocate() {
    let s = settings(&with_end_effector());
    assert_eq!(s.layout.dx, 10);
    let dt = s.period_ns as f64 * 1e-9;
    let period = s.period_ns;
    let (slots, mut intake) = policy_exchange(s.policy_limits());
    let mut exec = Executor::new(s, slots);
    intake
        .offer(&policy_dims(1, TOKEN, 10, 2, 10, 0.05, |t, i| {
            0.5 * (t as f64 * 0.3 + i as f64).sin()
        }))
        .unwrap();
    let model = robot_model::builtin::load("arm2d").unwrap();
    let fixed = model.fixed_chain().unwrap();
    let mut data = fixed.create_data();
    let mut plant = FakePlant::new(2);
    plant.st.q[..2].copy_from_slice(&[0.3, -0.2]);
    let mut now = 1_000_000_000u64;
    let (mut allocs, mut counted_ticks, mut records, mut checked) = (0u64, 0u64, 0u64, 0usize);
    let mut requested = false;
    let t0 = Instant::now();
    while records < 6 {
        assert!(t0.elapsed() < Duration::from_secs(60), "{records} episodes");
        plant.st.seq += 1;
        plant.st.stamp_ns = now;
        // The first two episodes are warm-up (every path runs once), the rest are counted.
        let count = records >= 2;
        let st = plant.st;
        let ((), n) = counted(|| exec.step(now, Some(&st)));
        if count {
            allocs += n;
            counted_ticks += 1;
        }
        if exec.mode() == ControllerMode::Hold && !requested {
            exec.handle_request(&run_request(1, 1, 6, true));
            requested = true;
        }
        plant.apply(exec.command(), dt);
        if let Some(rec) = exec.pending_record() {
            records += 1;
            // x = [q1, q2, q̇1, q̇2, p (3), ṗ (3)]: p and ṗ by the model's kinematics.
            for x in rec.x.iter().take(rec.steps as usize) {
                fixed.calc(&mut data, &x[..2]);
                let p = fixed.ee_point(&data, [0.0; 3]);
                let v = fixed.ee_point_velocity(&data, p, &x[2..4]);
                assert_eq!(&x[4..7], &p, "end-effector point at q {:?}", &x[..2]);
                assert_eq!(&x[7..10], &v, "end-effector velocity");
                checked += 1;
            }
            exec.record_published();
        }
        now += period;
    }
    assert!(checked >= 60, "{checked} steps checked");
    assert!(counted_ticks > 100, "{counted_ticks} ticks counted");
    assert_eq!(allocs, 0, "{allocs} allocations in {counted_ticks} ticks");
}

/// What the learner thread of the lockstep test saw.
#[derive(Debug, Default)]
struct LockstepLearner {
    /// (episode id, policy id, end).
    episodes: Vec<(u64, u64, u32)>,
    /// Plant ticks before and after each 300 ms wait while the controller waited for it.
    stood_still: Vec<(u64, u64)>,
    /// Statuses received during a 1.5 s gated wait at the end.
    statuses_while_gated: u64,
}

/// The learner of the lockstep test, on its own thread: it lets the controller wait idle, then
/// for a policy its request names, then idle again, checking each time that the plant's time
/// stood still.
fn lockstep_learner(
    prefix: &str,
    master_ticks: &std::sync::atomic::AtomicU64,
    n: u32,
) -> LockstepLearner {
    use std::sync::atomic::Ordering;
    let link = Link::open(prefix, "learner").unwrap();
    let policy_pub: Pub<PolicyMsg> = link.publisher().unwrap();
    let control: Pub<ControlRequest> = link.publisher().unwrap();
    let episodes: Sub<EpisodeRecord> = link.subscriber().unwrap();
    let status: Sub<StatusMsg> = link.subscriber().unwrap();
    let mut out = LockstepLearner::default();
    wait_for("the controller's subscribers", || {
        policy_pub.subscribers() > 0 && control.subscribers() > 0
    });
    // Until the plant's time stands still for 100 ms, then 300 ms more.
    let still = |out: &mut LockstepLearner| {
        let mut last = (master_ticks.load(Ordering::SeqCst), Instant::now());
        wait_for("the plant's time to stand still", || {
            let t = master_ticks.load(Ordering::SeqCst);
            if t != last.0 {
                last = (t, Instant::now());
            }
            last.1.elapsed() > Duration::from_millis(100)
        });
        let before = master_ticks.load(Ordering::SeqCst);
        std::thread::sleep(Duration::from_millis(300));
        out.stood_still
            .push((before, master_ticks.load(Ordering::SeqCst)));
    };
    let send_policy = |p: &PolicyMsg| {
        // SAFETY: both are valid PolicyMsg; copied in place.
        policy_pub
            .send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(p, dst, 1) })
            .unwrap();
    };
    let collect = |out: &mut LockstepLearner, k: usize| {
        let t0 = Instant::now();
        while out.episodes.len() < k {
            assert!(t0.elapsed() < Duration::from_secs(120), "episodes");
            while let Some(e) = episodes.receive().unwrap() {
                out.episodes.push((e.episode_id, e.policy_id, e.end));
            }
            let _ = status.drain(|_| {});
            std::thread::sleep(Duration::from_millis(1));
        }
    };
    // Idle: the controller waits for a request.
    still(&mut out);
    send_policy(&policy(1, TOKEN, |t, i| 0.1 * (t + i) as f64));
    control.send(&run_request(1, 1, n, true)).unwrap();
    collect(&mut out, n as usize);
    // A request for a policy not sent yet: the controller waits for it after its reset.
    control.send(&run_request(2, 2, n, true)).unwrap();
    still(&mut out);
    send_policy(&policy(2, TOKEN, |_, _| -0.2));
    collect(&mut out, 2 * n as usize);
    // Idle again, long enough for the intake thread to repeat the last status.
    still(&mut out);
    let _ = status.drain(|_| {});
    std::thread::sleep(Duration::from_millis(1500));
    out.statuses_while_gated = status.drain(|_| {}).unwrap() as u64;
    out
}

/// In simulated time, on the real ports: the tick waits for a Clockmaster's ticks (another
/// thread) and, with the learner gate on, holds the plant's time still while it only waits for a
/// learner (idle, then for a policy its request names); thousands of ticks and 40 episodes on
/// the counted thread, gated waits included, allocate nothing.
#[test]
fn lockstep_ticks_with_gated_waits_and_episodes_do_not_allocate() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    let prefix = unique_prefix("no_alloc_lockstep");
    let s = settings(SMALL);
    let period = s.period_ns;
    let (slots, intake) = policy_exchange(s.policy_limits());
    let (io, learner_side) = LinkIo::open(&prefix).unwrap();
    let intake = spawn_intake(&prefix, learner_side, intake, |_, _| {}).unwrap();
    let master = common::master::Master::spawn(&prefix, period, None);
    let done = Arc::new(AtomicBool::new(false));
    let d = done.clone();
    let mut clock =
        controller_rt::LockstepClock::open(&io.link, period, Duration::from_secs(10), move || {
            d.load(Ordering::SeqCst)
        })
        .unwrap();
    clock.join().unwrap();
    let mut r = Runner::new(clock, io, Executor::new(s, slots));
    // Warm-up, not counted, as in the binary: the first state, then a heartbeat.
    while r.exec.mode() != ControllerMode::Hold || r.exec.counters().ticks < 50 {
        r.tick();
        assert!(r.clock.error().is_none());
    }
    r.set_learner_gate(true);

    let n = 20;
    let (ticks, p2) = (master.ticks.clone(), prefix.clone());
    let d = done.clone();
    let learner = std::thread::spawn(move || {
        let out = lockstep_learner(&p2, &ticks, n);
        d.store(true, Ordering::SeqCst);
        out
    });
    let (mut allocs, mut counted_ticks) = (0u64, 0u64);
    while !done.load(Ordering::SeqCst) {
        let ((), a) = counted(|| r.tick());
        allocs += a;
        counted_ticks += 1;
        assert!(r.clock.error().is_none(), "{:?}", r.clock.error());
    }
    let seen = learner.join().unwrap();
    r.clock.leave();
    let report = master.join();
    let published = intake.stop();
    let stats = r.clock.stats();
    eprintln!(
        "lockstep: counted {counted_ticks} ticks, {} episodes, {allocs} allocations; {stats:?}; \
         stood still {:?}; {} statuses while gated ({} repeated); master {report:?}",
        seen.episodes.len(),
        seen.stood_still,
        seen.statuses_while_gated,
        published.statuses_repeated,
    );
    assert_eq!(seen.episodes.len(), 2 * n as usize);
    for (k, e) in seen.episodes.iter().enumerate() {
        let want = if k < n as usize { 1 } else { 2 };
        assert_eq!((e.1, e.2), (want, 0), "episode {k}: policy, complete");
    }
    for (before, after) in &seen.stood_still {
        assert_eq!(before, after, "the plant's time stood still while gated");
    }
    assert!(seen.statuses_while_gated >= 1 && published.statuses_repeated >= 1);
    assert!(
        stats.gated_ticks >= 3 && stats.gated_ns > 900_000_000,
        "{stats:?}"
    );
    assert!(stats.wait.keepalives >= 3, "{stats:?}");
    assert!(report.deserted && report.error.is_none(), "{report:?}");
    assert_eq!(r.timing.deadline_misses, 0);
    assert!(counted_ticks > 2000, "{counted_ticks} ticks");
    assert_eq!(
        allocs, 0,
        "{allocs} allocations in {counted_ticks} counted lockstep ticks"
    );
}

/// The tick's link calls fail without allocating (issue 21, item 2): the state receive and the
/// command send use `receive_quiet` / `send_quiet`, whose error is a `Copy` [`LinkFault`] with
/// iceoryx2's own error code. Made to fail for real: a subscriber holding its two borrowed
/// samples cannot receive a third (`ExceedsMaxBorrows`); a publisher holding its two loans cannot
/// loan a third (`ExceedsMaxLoans`). The allocating variants (`receive`, `send`, which build a
/// `LinkError` of `String`s) are counted on the same failures, so this test sees an allocation
/// on the error path when there is one.
#[test]
fn a_failing_receive_and_a_failing_send_on_the_tick_paths_do_not_allocate() {
    use shared_types::Zeroed;
    use shared_types::link::{FaultCause, LinkFault, LoanError, ReceiveError, Topic};
    let prefix = unique_prefix("no_alloc_fail");
    let link = Link::open(&prefix, "t").unwrap();
    let states: Pub<PlantState> = link.publisher().unwrap();
    let sub: Sub<PlantState> = link.subscriber().unwrap();
    let state = *PlantState::new_boxed();
    let command = *Command::new_boxed();
    for _ in 0..4 {
        states.send_quiet(&state).unwrap();
    }

    // Receive: hold the two borrowed samples.
    let _a = sub.receive().unwrap().unwrap();
    let _b = sub.receive().unwrap().unwrap();
    let _ = sub.receive_quiet(); // warm-up, not counted
    let (mut quiet_allocs, mut loud_allocs) = (0, 0);
    for _ in 0..100 {
        let (r, n) = counted(|| sub.receive_quiet());
        quiet_allocs += n;
        assert!(
            matches!(
                r,
                Err(LinkFault {
                    topic: Topic::State,
                    cause: FaultCause::Receive(ReceiveError::ExceedsMaxBorrows)
                })
            ),
            "{r:?}"
        );
        let (r, n) = counted(|| sub.receive().map(|_| ()));
        loud_allocs += n;
        assert!(r.is_err());
    }
    assert_eq!(quiet_allocs, 0, "a failing receive_quiet allocated");
    assert!(
        loud_allocs >= 100,
        "the allocating receive allocated {loud_allocs} times in 100 failures: the counter would not see it"
    );
    // The descriptive error, made off the tick.
    let e = sub.receive_quiet().unwrap_err();
    let text = e.describe(&prefix).to_string();
    assert!(
        text.contains(&format!("{prefix}/state")) && text.contains("ExceedsMaxBorrows"),
        "{text}"
    );

    // Send: hold the publisher's two loans (send_with loans until its closure returns).
    let commands: Pub<Command> = link.publisher().unwrap();
    let (mut quiet_allocs, mut loud_allocs, mut failures) = (0, 0, 0);
    commands
        .send_with(|_| {
            commands
                .send_with(|_| {
                    let _ = commands.send_quiet(&command); // warm-up
                    for _ in 0..100 {
                        let (r, n) = counted(|| commands.send_quiet(&command));
                        quiet_allocs += n;
                        if matches!(
                            r,
                            Err(LinkFault {
                                topic: Topic::Command,
                                cause: FaultCause::Loan(LoanError::ExceedsMaxLoans)
                            })
                        ) {
                            failures += 1;
                        }
                        let (r, n) = counted(|| commands.send(&command));
                        loud_allocs += n;
                        assert!(r.is_err());
                    }
                })
                .unwrap();
        })
        .unwrap();
    assert_eq!(failures, 100, "send_quiet did fail with ExceedsMaxLoans");
    assert_eq!(quiet_allocs, 0, "a failing send_quiet allocated");
    assert!(
        loud_allocs >= 100,
        "the allocating send allocated {loud_allocs} times in 100 failures"
    );
}
