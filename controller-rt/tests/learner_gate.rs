//! The learner gate: when the executor only waits for the learner
//! (`Executor::waits_for_learner`), and the runner holding its clock still meanwhile (in
//! simulated time the plant's time then stands still while the learner computes).

mod common;

use common::*;
use controller_rt::{Clock, ManualClock, Runner};
use shared_types::ControllerMode;

/// The gate's question with what the fake link says.
fn waits(r: &TestRunner) -> bool {
    r.exec
        .waits_for_learner(!r.io.requests.is_empty(), r.io.refuse_episodes == 0)
}

/// Drives until `f`, at most `n` ticks; returns the ticks it took.
fn drive_until(
    r: &mut TestRunner,
    plant: &mut FakePlant,
    n: usize,
    mut f: impl FnMut(&TestRunner) -> bool,
) -> usize {
    for k in 0..n {
        if f(r) {
            return k;
        }
        drive(r, plant, 1);
    }
    panic!("not within {n} ticks");
}

#[test]
fn an_idle_executor_waits_for_the_learner_until_a_request_is_waiting() {
    let (mut r, _intake, _clock) = runner(settings(SMALL));
    let mut plant = FakePlant::new(2);
    drive(&mut r, &mut plant, 5);
    assert_eq!(r.exec.mode(), ControllerMode::Hold);
    assert!(waits(&r), "idle, nothing asked");
    assert!(
        !r.exec.waits_for_learner(true, true),
        "a request is waiting"
    );
    r.io.requests.push_back(run_request(1, 0, 1, false));
    assert!(!waits(&r));
    drive(&mut r, &mut plant, 1);
    assert_eq!(r.exec.mode(), ControllerMode::Reset);
    assert!(!waits(&r), "a reset runs on the plant's time");
}

#[test]
fn a_settled_reset_waits_for_the_policy_it_names_and_not_once_it_is_ready() {
    let (mut r, mut intake, _clock) = runner(settings(SMALL));
    let mut plant = FakePlant::new(2);
    drive(&mut r, &mut plant, 5);
    r.io.requests.push_back(run_request(1, 7, 1, false));
    drive(&mut r, &mut plant, 1);
    drive_until(&mut r, &mut plant, 400, waits);
    assert_eq!(r.exec.mode(), ControllerMode::Reset, "settled, no policy 7");
    // Another policy does not end the wait for policy 7.
    intake.offer(&policy(3, TOKEN, |_, _| 0.0)).unwrap();
    assert!(waits(&r));
    // A Stop waiting does.
    r.io.requests.push_back(stop_request(2));
    assert!(!waits(&r));
    r.io.requests.clear();
    intake.offer(&policy(7, TOKEN, |_, _| 0.0)).unwrap();
    assert!(!waits(&r), "policy 7 is ready");
    drive(&mut r, &mut plant, 1);
    assert_eq!(r.exec.mode(), ControllerMode::RunEpisode);
    assert!(!waits(&r), "an episode runs on the plant's time");
}

#[test]
fn a_rejection_of_the_wanted_policy_ends_the_wait_for_one_tick_to_report_it() {
    let (mut r, mut intake, _clock) = runner(settings(SMALL));
    let mut plant = FakePlant::new(2);
    drive(&mut r, &mut plant, 5);
    r.io.requests.push_back(run_request(1, 7, 1, false));
    drive(&mut r, &mut plant, 1);
    drive_until(&mut r, &mut plant, 400, waits);
    assert!(intake.offer(&policy(7, TOKEN + 1, |_, _| 0.0)).is_err());
    assert!(!waits(&r), "the rejection is to be reported");
    drive(&mut r, &mut plant, 1);
    assert!(r.exec.last_reject().is_some());
    assert!(waits(&r), "reported; policy 7 is still missing");
}

#[test]
fn a_policy_request_for_the_newest_waits_only_while_there_is_none() {
    let (mut r, mut intake, _clock) = runner(settings(SMALL));
    let mut plant = FakePlant::new(2);
    drive(&mut r, &mut plant, 5);
    r.io.requests.push_back(run_request(1, 0, 2, false));
    drive(&mut r, &mut plant, 1);
    drive_until(&mut r, &mut plant, 400, waits);
    intake.offer(&policy(1, TOKEN, |_, _| 0.0)).unwrap();
    assert!(!waits(&r));
    // Two episodes run back to back: no wait between them with the policy active.
    let mut waited = 0;
    while r.exec.counters().episodes < 2 {
        drive(&mut r, &mut plant, 1);
        waited += usize::from(waits(&r) && r.exec.counters().episodes < 2);
        assert!(r.exec.counters().ticks < 2000);
    }
    assert_eq!(waited, 0);
    assert!(waits(&r), "done; idle again");
}

#[test]
fn a_record_without_a_free_buffer_waits_for_one() {
    let (mut r, mut intake, _clock) = runner(settings(SMALL));
    let mut plant = FakePlant::new(2);
    drive(&mut r, &mut plant, 5);
    intake.offer(&policy(1, TOKEN, |_, _| 1.0)).unwrap();
    r.io.requests.push_back(run_request(1, 0, 2, false));
    r.io.refuse_episodes = 3;
    drive_until(&mut r, &mut plant, 1000, |r| {
        r.exec.pending_record().is_some()
    });
    assert!(waits(&r), "no buffer back");
    assert!(
        r.exec.waits_for_learner(true, false),
        "a waiting request does not end it: it would record into the same buffer"
    );
    assert!(!r.exec.waits_for_learner(false, true), "a buffer is back");
}

/// A manual clock that holds still `budget` times, counting the calls.
struct HoldingClock {
    inner: ManualClock,
    holds: u64,
    budget: u64,
}

impl Clock for HoldingClock {
    fn now_ns(&self) -> u64 {
        self.inner.now_ns()
    }
    fn sleep_until(&mut self, deadline_ns: u64) {
        self.inner.sleep_until(deadline_ns);
    }
    fn hold_still(&mut self) -> bool {
        if self.holds >= self.budget {
            return false;
        }
        self.holds += 1;
        true
    }
}

#[test]
fn the_gate_holds_the_clock_while_the_executor_waits_for_the_learner_and_only_with_the_gate_on() {
    let s = settings(SMALL);
    let (slots, _intake) = controller_rt::policy_exchange(s.policy_limits());
    let clock = ManualClock::new(1_000_000_000);
    let holding = HoldingClock {
        inner: clock.clone(),
        holds: 0,
        budget: 25,
    };
    let mut r = Runner::new(
        holding,
        FakeIo::default(),
        controller_rt::Executor::new(s, slots),
    );
    let mut plant = FakePlant::new(2);
    let dt = r.exec.settings().period_ns as f64 * 1e-9;
    let mut tick = |r: &mut Runner<HoldingClock, FakeIo>| {
        plant.st.seq += 1;
        plant.st.stamp_ns = r.next_release();
        r.io.states.push_back(plant.st);
        r.tick();
        let c = *r.exec.command();
        plant.apply(&c, dt);
    };
    for _ in 0..5 {
        tick(&mut r);
    }
    assert_eq!(r.clock.holds, 0, "gate off");
    assert!(r.exec.waits_for_learner(false, true));
    r.set_learner_gate(true);
    let before = clock.now_ns();
    tick(&mut r);
    assert_eq!(
        r.clock.holds, 25,
        "held until the clock would not hold longer"
    );
    assert_eq!(clock.now_ns(), before + 10_000_000, "one period, not more");
    // A request waiting: no hold.
    r.clock.budget = 100;
    r.io.requests.push_back(run_request(1, 0, 1, false));
    tick(&mut r);
    assert_eq!(r.clock.holds, 25);
    assert_eq!(r.exec.mode(), ControllerMode::Reset);
}

#[test]
fn while_the_plant_still_holds_itself_time_passes_and_a_request_waits_for_it_to_let_go() {
    let (mut r, _intake, _clock) = runner(settings(SMALL));
    r.set_learner_gate(true);
    let mut plant = FakePlant::new(2);
    // The plant holds itself (as from its start-up until its first fresh command).
    plant.st.flags |= shared_types::StateFlags::HOLD;
    drive(&mut r, &mut plant, 3);
    assert_eq!(r.exec.mode(), ControllerMode::Hold);
    assert!(r.exec.plant_holds_before_hold());
    assert!(!waits(&r), "the plant's time must pass, not the learner's");
    r.io.requests.push_back(run_request(1, 0, 1, false));
    drive(&mut r, &mut plant, 2);
    assert_eq!(r.io.requests.len(), 1, "the request waits in the mailbox");
    assert_eq!(
        r.exec.counters().requests_rejected,
        0,
        "not refused as not ready"
    );
    // The plant lets go: the request is taken on the next tick.
    plant.st.flags &= !shared_types::StateFlags::HOLD;
    drive(&mut r, &mut plant, 2);
    assert!(r.io.requests.is_empty());
    assert_eq!(r.exec.mode(), ControllerMode::Reset);
    assert_eq!(r.exec.counters().requests_rejected, 0);
}
