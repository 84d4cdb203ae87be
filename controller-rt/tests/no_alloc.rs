//! Zero heap allocations in the tick, the iceoryx2 link calls included: 100 000+ ticks through
//! episode boundaries, a policy swap, a rejected policy, a stale-state hold and a safe-stop, on
//! real iceoryx2 ports (in-process, unique prefix), counted by a per-thread counting allocator.
//!
//! iceoryx2 is pinned to 0.9.3 because 0.10.0 allocates in every `loan_uninit`; if a dependency
//! update brings an allocation into the tick, this test fails.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::{Duration, Instant};

use common::*;
use controller_rt::io::spawn_policy_intake;
use controller_rt::{Executor, LinkIo, ManualClock, Runner, policy_exchange};
use shared_types::link::{Link, unique_prefix};
use shared_types::{
    Command, ControlRequest, ControllerMode, EpisodeRecord, PlantState, PolicyMsg, StatusMsg,
};

struct CountingAlloc;
thread_local! {
    static ENABLED: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}
#[inline]
fn bump() {
    let _ = ENABLED.try_with(|e| {
        if e.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}
// SAFETY: forwards to the system allocator; the thread-locals are const and need no allocation.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        bump();
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        bump();
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        bump();
        unsafe { System.realloc(p, l, n) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}
#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    COUNT.with(|c| c.set(0));
    ENABLED.with(|e| e.set(true));
    let r = f();
    ENABLED.with(|e| e.set(false));
    (r, COUNT.with(|c| c.get()))
}

#[test]
fn the_counter_sees_allocations() {
    let (_, n) = counted(|| format!("{:?}", [1.0; 7]));
    assert!(n >= 1);
}

/// The plant and learner sides, in the test thread (their calls are not counted).
struct World {
    state_pub: shared_types::link::Pub<PlantState>,
    cmd_sub: shared_types::link::Sub<Command>,
    policy_pub: shared_types::link::Pub<PolicyMsg>,
    control_pub: shared_types::link::Pub<ControlRequest>,
    episode_sub: shared_types::link::Sub<EpisodeRecord>,
    status_sub: shared_types::link::Sub<StatusMsg>,
    plant: FakePlant,
    episodes: Vec<(u64, u64, u32, u32)>, // (episode id, policy id, end, steps)
    statuses: u64,
    last_status: Option<StatusMsg>,
    total_allocs: u64,
    counted_ticks: u64,
    request_id: u64,
    _link: Link,
}

impl World {
    fn publish_policy(&self, p: &PolicyMsg) {
        self.policy_pub
            // SAFETY: both are valid PolicyMsg; copied in place (2.9 MB never touches the stack).
            .send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(p, dst, 1) })
            .unwrap();
    }
}

#[test]
fn a_hundred_thousand_ticks_with_swaps_rejections_and_holds_do_not_allocate() {
    let prefix = unique_prefix("no_alloc");
    let s = settings(SMALL);
    let period = s.period_ns as f64 * 1e-9;
    let (slots, intake) = policy_exchange(s.policy_limits());
    let intake = spawn_policy_intake(&prefix, intake, |_, _| {}).unwrap();
    let io = LinkIo::open(&prefix).unwrap();
    let link = Link::open(&prefix, "world").unwrap();
    let mut w = World {
        state_pub: link.publisher().unwrap(),
        cmd_sub: link.subscriber().unwrap(),
        policy_pub: link.publisher().unwrap(),
        control_pub: link.publisher().unwrap(),
        episode_sub: link.subscriber().unwrap(),
        status_sub: link.subscriber().unwrap(),
        plant: FakePlant::new(2),
        episodes: Vec::new(),
        statuses: 0,
        last_status: None,
        total_allocs: 0,
        counted_ticks: 0,
        request_id: 0,
        _link: link,
    };
    let exec = Executor::new(s, slots);
    let mut r = Runner::new(ManualClock::new(1_000_000_000), io, exec);

    // One tick of the world: plant publishes, controller ticks (counted or not), plant applies
    // the command, learner reads.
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
        while let Some(e) = w.episode_sub.receive().unwrap() {
            w.episodes.push((e.episode_id, e.policy_id, e.end, e.steps));
        }
        while let Some(st) = w.status_sub.receive().unwrap() {
            w.statuses += 1;
            w.last_status = Some(*st);
        }
    };
    let wait_ready = |r: &Runner<ManualClock, LinkIo>, id: u64| {
        let t0 = Instant::now();
        while r.exec.slots().ready_id() != Some(id) {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "policy {id} never arrived"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    };
    let wait_rejected = |r: &Runner<ManualClock, LinkIo>, n: u64| {
        let t0 = Instant::now();
        while r.exec.slots().rejected() < n {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "rejection never came"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    };
    let request = |w: &mut World, n: u32| {
        w.request_id += 1;
        w.control_pub
            .send(&run_request(w.request_id, 0, n, true))
            .unwrap();
    };

    // Warm-up, not counted: the ports connect (first sends allocate), every path runs once.
    let t0 = Instant::now();
    while r.exec.mode() != ControllerMode::Hold || w.statuses == 0 {
        assert!(t0.elapsed() < Duration::from_secs(60));
        tick(&mut r, &mut w, false);
    }
    w.publish_policy(&policy(1, TOKEN, |t, i| 0.1 * (t + i) as f64));
    wait_ready(&r, 1);
    w.publish_policy(&policy(2, TOKEN + 1, |_, _| 0.0)); // untrusted
    wait_rejected(&r, 1);
    request(&mut w, 3);
    for _ in 0..500 {
        tick(&mut r, &mut w, false);
    }
    assert_eq!(w.episodes.len(), 3, "warm-up episodes");

    // Counted: 100 000+ ticks.
    let mut phase = 0;
    let mut k = 0u64;
    request(&mut w, 5000);
    while w.counted_ticks < 100_000 || phase < 5 {
        k += 1;
        match (phase, k) {
            (0, 20_000) => {
                // A new policy: swapped in at the next boundary.
                w.publish_policy(&policy(3, TOKEN, |_, _| 0.2));
                wait_ready(&r, 3);
                phase = 1;
            }
            (1, 30_000) => {
                // A rejected policy (NaN gain); the running one stays.
                let mut bad = policy(4, TOKEN, |_, _| 0.2);
                bad.feedback[3][0] = f64::NAN;
                w.publish_policy(&bad);
                wait_rejected(&r, 2);
                phase = 2;
            }
            (2, 50_000) => {
                // A stalled plant: the watchdog holds and aborts the episode.
                w.plant.publishing = false;
                phase = 3;
            }
            (3, 50_020) => {
                w.plant.publishing = true;
                request(&mut w, 2000);
                phase = 4;
            }
            (4, 70_000) => {
                // A NaN state: safe-stop, then told to stop and run again.
                w.plant.st.q[0] = f64::NAN;
                phase = 5;
            }
            (5, 70_010) => {
                w.plant.st.q[0] = 0.0;
                w.plant.st.qd = [0.0; 8];
                w.request_id += 1;
                w.control_pub.send(&stop_request(w.request_id)).unwrap();
            }
            (5, 70_020) => {
                request(&mut w, 2000);
            }
            _ => {}
        }
        tick(&mut r, &mut w, true);
    }
    for _ in 0..20 {
        tick(&mut r, &mut w, false);
    }
    intake.stop();

    let c = *r.exec.counters();
    eprintln!(
        "counted {} ticks, {} episodes, {} statuses, {} allocations",
        w.counted_ticks,
        w.episodes.len(),
        w.statuses,
        w.total_allocs
    );
    let ids: std::collections::BTreeSet<u64> = w.episodes.iter().map(|e| e.1).collect();
    assert!(
        ids.contains(&1) && ids.contains(&3),
        "both policies ran: {ids:?}"
    );
    assert!(w.episodes.len() > 300, "{} episodes", w.episodes.len());
    for pair in w.episodes.windows(2) {
        assert_eq!(pair[1].0, pair[0].0 + 1, "every record arrived, in order");
    }
    assert_eq!(r.exec.slots().rejected(), 2);
    assert_eq!(c.stale_state, 1);
    assert_eq!(c.non_finite_state, 1);
    assert!(w.statuses > 1000);
    assert_eq!(r.link_errors.send + r.link_errors.receive, 0);
    assert_eq!(
        w.total_allocs, 0,
        "{} allocations in {} counted ticks",
        w.total_allocs, w.counted_ticks
    );
}
