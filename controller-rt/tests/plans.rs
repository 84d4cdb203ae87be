//! Plans (MPC) in the executor, on a manual clock and a fake link: a plan runs from its start
//! step (or, for a step already passed, from the first step not yet started), the newer of two
//! plans in one step runs, bad plans are refused with their reason on the status's
//! `last_plan_reject_*` while the running gains stay, and no plan leaks into another episode.

mod common;

use common::*;
use controller_rt::{Executor, ManualClock, PolicyIntake, Runner, plan_exchange, policy_exchange};
use shared_types::{
    ControlRequest, ControllerMode, EpisodeEnd, EpisodeRecord, PolicyMsg, PolicyRejected,
    StatusMsg, WhichDim,
};

struct T {
    r: TestRunner,
    /// The policies' intake (kept: its slots stay the executor's).
    _intake: PolicyIntake,
    plans: PolicyIntake,
    plant: FakePlant,
}

/// The SMALL configuration (T = 10 steps of 5 ticks) with the plan exchange; policy 1 (all
/// zero) offered.
fn with_plans() -> T {
    let s = settings(SMALL);
    let (slots, mut intake) = policy_exchange(s.policy_limits());
    let (plan_slots, plans) = plan_exchange(s.policy_limits());
    let exec = Executor::with_plans(s, slots, plan_slots);
    let r = Runner::new(ManualClock::new(1_000_000_000), FakeIo::default(), exec);
    intake.offer(&policy(1, TOKEN, |_, _| 0.0)).unwrap();
    let mut t = T {
        r,
        _intake: intake,
        plans,
        plant: FakePlant::new(2),
    };
    t.drive(5);
    t
}

fn planned_request(id: u64, n: u32) -> ControlRequest {
    let mut r = run_request(id, 1, n, false);
    r.planned = 1;
    r
}

/// A plan for `episode` from `start`: K = 0, k_t[i] = value + 0.01 t + 0.001 i, L = I.
fn plan(id: u64, episode: u64, start: u32, value: f64) -> Box<PolicyMsg> {
    let mut p = policy(id, TOKEN, move |t, i| {
        value + 0.01 * t as f64 + 0.001 * i as f64
    });
    p.start_step = start;
    p.episode_id = episode;
    p
}

fn row(value: f64, t: usize) -> f64 {
    value + 0.01 * t as f64
}

impl T {
    fn drive(&mut self, n: usize) {
        drive(&mut self.r, &mut self.plant, n);
    }
    /// Drives until `n` policy steps were taken since start (all episodes).
    fn until_steps(&mut self, n: usize) {
        for _ in 0..2000 {
            if self.r.io.steps.len() >= n {
                return;
            }
            self.drive(1);
        }
        panic!("only {} steps", self.r.io.steps.len());
    }
    fn until_episodes(&mut self, n: usize) {
        for _ in 0..5000 {
            if self.r.io.episodes.len() >= n {
                return;
            }
            self.drive(1);
        }
        panic!("only {} episodes", self.r.io.episodes.len());
    }
    /// The episode the last step was taken in.
    fn episode(&self) -> u64 {
        self.r.io.steps.last().unwrap().episode_id
    }
    /// The first step not yet started in the episode running.
    fn next_step(&self) -> u32 {
        self.r.io.steps.last().unwrap().step + 1
    }
    fn status(&mut self) -> StatusMsg {
        self.drive(1);
        *self.r.io.statuses.last().unwrap()
    }
    fn record(&self, k: usize) -> &EpisodeRecord {
        &self.r.io.episodes[k]
    }
}

#[test]
fn a_plan_runs_from_its_start_step_and_the_record_and_the_steps_name_it() {
    let mut t = with_plans();
    t.r.io.requests.push_back(planned_request(1, 1));
    t.until_steps(3);
    let ep = t.episode();
    assert_eq!(t.next_step(), 3);
    assert_eq!(t.plans.offer(&plan(7, ep, 3, 1.0)), Ok(7));
    t.until_episodes(1);
    let rec = t.record(0);
    assert_eq!(EpisodeEnd::from_u32(rec.end), Some(EpisodeEnd::Complete));
    assert_eq!((rec.steps, rec.policy_id, rec.plans_applied), (10, 1, 1));
    for s in 0..10 {
        let (want_id, want_u) = if s < 3 { (0, 0.0) } else { (7, row(1.0, s)) };
        assert_eq!(rec.plan_id[s], want_id, "step {s}");
        assert_eq!(rec.u[s][0], want_u, "step {s}: the plan's row {s}");
        assert_eq!(rec.u[s][1], if s < 3 { 0.0 } else { want_u + 0.001 });
    }
    // Every policy step went out on the step topic, as recorded.
    let steps = &t.r.io.steps;
    assert_eq!(steps.len(), 10);
    for (s, m) in steps.iter().enumerate() {
        assert_eq!(
            (m.token, m.episode_id, m.policy_id, m.request_id, m.step),
            (TOKEN, ep, 1, 1, s as u32)
        );
        assert_eq!((m.horizon, m.dx, m.du, m.planned), (10, 4, 2, 1));
        assert_eq!(m.plan_id, rec.plan_id[s]);
        assert_eq!(m.x(), &rec.x[s][..4]);
        assert_eq!(m.u(), &rec.u[s][..2]);
        assert_eq!(m.stamp_ns, rec.stamp_ns[s]);
    }
    // Steps 1 and 2 ran without a plan, 4..9 on the plan of step 3: 8 late steps.
    let c = *t.r.exec.counters();
    assert_eq!((c.plans_applied, c.plan_steps_late), (1, 8));
    let st = t.status();
    assert_eq!(
        (st.plans_applied, st.plans_accepted, st.plans_rejected),
        (1, 1, 0)
    );
    assert_eq!((st.plan_steps_late, st.active_plan_id), (8, 0));
    assert_eq!(t.r.timing.deadline_misses, 0);
}

#[test]
fn a_plan_for_a_step_already_passed_runs_from_the_first_step_not_yet_started() {
    let mut t = with_plans();
    t.r.io.requests.push_back(planned_request(1, 1));
    t.until_steps(5);
    let ep = t.episode();
    // Made from step 1's state, arriving after step 4: valid, used from step 5 with its row 5.
    assert_eq!(t.plans.offer(&plan(3, ep, 2, 1.0)), Ok(3));
    t.until_episodes(1);
    let rec = t.record(0);
    for s in 0..10 {
        let (want_id, want_u) = if s < 5 { (0, 0.0) } else { (3, row(1.0, s)) };
        assert_eq!((rec.plan_id[s], rec.u[s][0]), (want_id, want_u), "step {s}");
    }
    assert_eq!(rec.plans_applied, 1);
}

#[test]
fn a_plan_with_id_0_which_stands_for_the_policy_is_refused_and_never_runs() {
    let mut t = with_plans();
    t.r.io.requests.push_back(planned_request(1, 1));
    t.until_steps(2);
    let ep = t.episode();
    let zero = PolicyRejected::IdNotIncreasing { last: 0, got: 0 };
    assert_eq!(t.plans.offer(&plan(0, ep, 2, 1.0)), Err(zero));
    let st = t.status();
    assert_eq!(st.last_plan_reject(), Some(zero));
    assert_eq!((st.plans_accepted, st.plans_rejected), (0, 1));
    t.until_steps(5);
    assert_eq!(t.plans.offer(&plan(1, ep, 5, 2.0)), Ok(1));
    t.until_episodes(1);
    let rec = t.record(0);
    for s in 0..10 {
        let (want_id, want_u) = if s < 5 { (0, 0.0) } else { (1, row(2.0, s)) };
        assert_eq!((rec.plan_id[s], rec.u[s][0]), (want_id, want_u), "step {s}");
    }
    assert_eq!(rec.plans_applied, 1);
}

/// The lockstep wait for step t's plan ends on the refusal of a plan the planner made for step
/// t of this episode (it answered), not on the refusal of a stale plan (an earlier episode's, or
/// one made for an earlier step) nor of a foreign (untrusted) message.
#[test]
fn only_the_refusal_of_a_plan_for_this_step_ends_the_wait_for_it() {
    let mut t = with_plans();
    t.r.io.requests.push_back(planned_request(1, 2));
    t.until_steps(11);
    let ep = t.episode();
    let prev = t.r.io.steps[0].episode_id;
    assert!(ep > prev);
    assert_eq!(t.next_step(), 1);
    assert!(t.r.exec.waits_for_plan(), "step 1 waits for its plan");
    let stale = PolicyRejected::PlanForAnotherEpisode {
        got: prev,
        running: ep,
    };
    assert_eq!(t.plans.offer(&plan(5, prev, 9, 1.0)), Err(stale));
    assert!(t.r.exec.waits_for_plan(), "a stale plan's refusal");
    let mut untrusted = plan(6, ep, 1, 1.0);
    untrusted.token = TOKEN + 1;
    assert_eq!(t.plans.offer(&untrusted), Err(PolicyRejected::Untrusted));
    assert!(t.r.exec.waits_for_plan(), "a foreign message's refusal");
    let nan = PolicyRejected::NonFinite {
        field: shared_types::PolicyField::Feedback,
        step: 9,
    };
    let mut early = plan(7, ep, 0, 1.0);
    early.feedback[9][0] = f64::NAN;
    assert_eq!(t.plans.offer(&early), Err(nan));
    assert!(
        t.r.exec.waits_for_plan(),
        "the refusal of a plan for step 0"
    );
    let mut bad = plan(8, ep, 1, 1.0);
    bad.feedback[9][0] = f64::NAN;
    assert_eq!(t.plans.offer(&bad), Err(nan));
    assert!(!t.r.exec.waits_for_plan(), "the planner answered step 1");
    assert!(!t.r.exec.waits_for_plan(), "and step 1 does not wait again");
}

#[test]
fn of_two_plans_in_one_step_the_newer_runs_and_a_later_one_swaps_in_mid_episode() {
    let mut t = with_plans();
    t.r.io.requests.push_back(planned_request(1, 1));
    t.until_steps(3);
    let ep = t.episode();
    assert_eq!(t.plans.offer(&plan(1, ep, 3, 1.0)), Ok(1));
    assert_eq!(t.plans.offer(&plan(2, ep, 3, 2.0)), Ok(2));
    t.until_steps(6);
    assert_eq!(t.plans.offer(&plan(3, ep, 6, 3.0)), Ok(3));
    t.until_episodes(1);
    let rec = t.record(0);
    for s in 0..10 {
        let (want_id, want_u) = match s {
            0..3 => (0, 0.0),
            3..6 => (2, row(2.0, s)),
            _ => (3, row(3.0, s)),
        };
        assert_eq!((rec.plan_id[s], rec.u[s][0]), (want_id, want_u), "step {s}");
    }
    assert_eq!(rec.plans_applied, 2, "plan 1 never ran");
    let st = t.status();
    assert_eq!((st.plans_accepted, st.plans_applied), (2 + 1, 2));
}

#[test]
fn bad_plans_are_refused_with_their_reason_and_the_running_gains_stay() {
    let mut t = with_plans();
    t.r.io.requests.push_back(planned_request(1, 1));
    t.until_steps(2);
    let ep = t.episode();
    assert_eq!(t.plans.offer(&plan(10, ep, 2, 1.0)), Ok(10));
    t.until_steps(3);
    let mut refused = 0;
    let mut check = |t: &mut T, p: Box<PolicyMsg>, want: PolicyRejected| {
        assert_eq!(t.plans.offer(&p), Err(want));
        refused += 1;
        let st = t.status();
        assert_eq!(st.last_plan_reject(), Some(want), "{want:?}");
        assert_eq!(st.last_plan_reject_id, p.policy_id);
        assert_eq!(st.plans_rejected, refused);
        // The policies' rejection fields are the learner's: untouched.
        assert_eq!(
            (
                st.last_reject_code,
                st.last_reject_policy_id,
                st.policies_rejected
            ),
            (0, 0, 0)
        );
        assert_eq!(t.r.exec.plan_in_use(), 10, "the running plan stays");
    };
    let mut untrusted = plan(11, ep, 3, 9.0);
    untrusted.token = TOKEN + 1;
    check(&mut t, untrusted, PolicyRejected::Untrusted);
    let mut dims = policy_dims(12, TOKEN, 3, 2, 10, 0.05, |_, _| 9.0);
    dims.episode_id = ep;
    dims.start_step = t.next_step();
    check(
        &mut t,
        dims,
        PolicyRejected::DimensionMismatch {
            which: WhichDim::Dx,
            expected: 4,
            got: 3,
        },
    );
    let next = t.next_step();
    check(
        &mut t,
        plan(13, ep + 1, next, 9.0),
        PolicyRejected::PlanForAnotherEpisode {
            got: ep + 1,
            running: ep,
        },
    );
    check(
        &mut t,
        plan(14, ep, 10, 9.0),
        PolicyRejected::StartBeyondHorizon {
            start: 10,
            horizon: 10,
        },
    );
    let next = t.next_step();
    check(
        &mut t,
        plan(15, ep, next + 1, 9.0),
        PolicyRejected::PlanStartsAhead {
            start: next + 1,
            next,
        },
    );
    let next = t.next_step();
    check(
        &mut t,
        plan(9, ep, next, 9.0),
        PolicyRejected::IdNotIncreasing { last: 10, got: 9 },
    );
    let mut nan = plan(16, ep, next, 9.0);
    nan.feedback[9][0] = f64::NAN;
    let t9 = PolicyRejected::NonFinite {
        field: shared_types::PolicyField::Feedback,
        step: 9,
    };
    check(&mut t, nan, t9);
    assert!(t.next_step() < 10, "still in the episode");
    t.until_episodes(1);
    let rec = t.record(0);
    for s in 2..10 {
        assert_eq!((rec.plan_id[s], rec.u[s][0]), (10, row(1.0, s)), "step {s}");
    }
    assert_eq!(rec.plans_applied, 1);
}

#[test]
fn plans_never_leak_into_the_next_episode_nor_past_a_stop() {
    let mut t = with_plans();
    t.r.io.requests.push_back(planned_request(1, 2));
    t.until_steps(2);
    let ep1 = t.episode();
    assert_eq!(t.plans.offer(&plan(1, ep1, 2, 1.0)), Ok(1));
    t.until_episodes(1);
    assert_eq!(t.record(0).plan_id[9], 1);
    // The second episode: its policy alone until a plan for it comes; one for the first is
    // refused.
    t.until_steps(10 + 2);
    let ep2 = t.episode();
    assert_eq!(ep2, ep1 + 1);
    assert_eq!(
        t.plans.offer(&plan(2, ep1, 2, 5.0)),
        Err(PolicyRejected::PlanForAnotherEpisode {
            got: ep1,
            running: ep2
        })
    );
    t.until_episodes(2);
    let rec = t.record(1);
    assert_eq!(rec.episode_id, ep2);
    assert!(
        rec.plan_id[..10].iter().all(|id| *id == 0),
        "{:?}",
        &rec.plan_id[..10]
    );
    assert!(rec.u[..10].iter().all(|u| u[0] == 0.0));
    assert_eq!(rec.plans_applied, 0);
    assert_eq!(t.status().active_plan_id, 0);

    // A plan runs, the learner stops the request mid-episode and asks again: the new episode
    // starts on its policy.
    t.r.io.requests.push_back(planned_request(2, 1));
    t.until_steps(20 + 3);
    let ep3 = t.episode();
    assert_eq!(t.plans.offer(&plan(3, ep3, 3, 1.0)), Ok(3));
    t.until_steps(20 + 5);
    assert_eq!(t.r.exec.plan_in_use(), 3);
    t.r.io.requests.push_back(stop_request(3));
    t.until_episodes(3);
    assert_eq!(t.record(2).end, EpisodeEnd::AbortedStop as u32);
    assert_eq!(t.r.exec.plan_in_use(), 0);
    let next = t.next_step();
    assert_eq!(
        t.plans.offer(&plan(4, ep3, next, 1.0)),
        Err(PolicyRejected::PlanForAnotherEpisode {
            got: ep3,
            running: 0
        }),
        "no episode runs after the stop"
    );
    t.drive(20);
    assert_eq!(t.r.exec.mode(), ControllerMode::Hold);
    t.r.io.requests.push_back(planned_request(4, 1));
    t.until_episodes(4);
    let rec = t.record(3);
    assert!(rec.plan_id[..10].iter().all(|id| *id == 0));
    assert!(rec.u[..10].iter().all(|u| u[0] == 0.0));
}

#[test]
fn an_episode_that_is_not_planned_takes_no_plan_and_counts_nothing_late() {
    let mut t = with_plans();
    t.r.io.requests.push_back(run_request(1, 1, 1, false));
    t.until_steps(3);
    let ep = t.episode();
    assert_eq!(
        t.plans.offer(&plan(1, ep, 3, 1.0)),
        Err(PolicyRejected::PlanForAnotherEpisode {
            got: ep,
            running: 0
        })
    );
    t.until_episodes(1);
    let rec = t.record(0);
    assert!(rec.plan_id[..10].iter().all(|id| *id == 0));
    assert!(
        t.r.io
            .steps
            .iter()
            .all(|m| m.planned == 0 && m.plan_id == 0)
    );
    assert_eq!(
        t.r.io.steps.len(),
        10,
        "every step goes out, planned or not"
    );
    assert_eq!(t.r.exec.counters().plan_steps_late, 0);
}

#[test]
fn an_executor_without_plans_publishes_its_steps_and_runs_its_policies() {
    let (mut r, mut intake, _clock) = runner(settings(SMALL));
    let mut plant = FakePlant::new(2);
    intake.offer(&policy(1, TOKEN, |_, _| 0.5)).unwrap();
    drive(&mut r, &mut plant, 5);
    let mut req = run_request(1, 1, 1, false);
    req.planned = 1;
    r.io.requests.push_back(req);
    for _ in 0..200 {
        drive(&mut r, &mut plant, 1);
    }
    assert_eq!(r.io.episodes.len(), 1);
    assert!(r.io.episodes[0].u[..10].iter().all(|u| u[0] == 0.5));
    assert_eq!(r.io.steps.len(), 10);
    assert!(r.exec.plans().is_none());
}

/// Random plans (ids, episodes, start steps, gains up to and beyond the bounds, NaN now and then)
/// at random moments of planned episodes, with Stops and new requests between: the executor never
/// panics, never commands beyond the limits, every accepted plan runs only in its own episode and
/// from its start step, and the records name only accepted plans.
#[test]
fn random_plans_at_random_moments_never_break_the_rules() {
    use shared_types::rng::Rng;
    use std::collections::HashMap;
    let mut t = with_plans();
    let mut rng = Rng::new(19);
    let max = t.r.exec.settings().command_max;
    let (mut request_id, mut plan_id) = (0u64, 0u64);
    // Accepted plans: id → (episode, start).
    let mut accepted: HashMap<u64, (u64, u32)> = HashMap::new();
    let mut offers = 0;
    for _ in 0..12_000 {
        if t.r.exec.mode() == ControllerMode::Hold && t.r.io.requests.is_empty() {
            request_id += 1;
            t.r.io
                .requests
                .push_back(planned_request(request_id, 1 + rng.below(3) as u32));
        }
        if rng.below(400) == 0 {
            request_id += 1;
            t.r.io.requests.push_back(stop_request(request_id));
        }
        if rng.below(3) == 0 && !t.r.io.steps.is_empty() {
            let (ep, next) = (t.episode(), t.next_step());
            plan_id += if rng.below(10) == 0 {
                0
            } else {
                1 + rng.below(2) as u64
            };
            let episode = match rng.below(8) {
                0 => ep + 1,
                1 => ep.saturating_sub(1),
                _ => ep,
            };
            let start = match rng.below(6) {
                0 => next + 1,
                1 => 10,
                2 => 0,
                _ => next.saturating_sub(rng.below(3) as u32),
            };
            let value = 20.0 * (rng.uniform() - 0.5);
            let mut p = plan(plan_id, episode, start, value);
            for row in p.feedback.iter_mut().take(10) {
                for k in row.iter_mut().take(8) {
                    *k = 40.0 * (rng.uniform() - 0.5);
                }
            }
            if rng.below(20) == 0 {
                p.x_hat[rng.below(10)][rng.below(4)] = f64::NAN;
            }
            offers += 1;
            if t.plans.offer(&p).is_ok() {
                accepted.insert(plan_id, (episode, start));
            }
        }
        t.drive(1 + rng.below(3));
        let c = *t.r.exec.command();
        for (u, m) in c.u.iter().zip(max.iter()).take(2) {
            assert!(u.abs() <= *m, "command {u} beyond ±{m}");
        }
    }
    assert!(
        offers > 2000 && accepted.len() > 300,
        "{offers} offers, {} accepted",
        accepted.len()
    );
    let mut applied = 0;
    for rec in &t.r.io.episodes {
        for s in 0..rec.steps as usize {
            let id = rec.plan_id[s];
            if id == 0 {
                continue;
            }
            let (ep, start) = accepted[&id];
            assert_eq!(ep, rec.episode_id, "plan {id} in another episode");
            assert!(
                start as usize <= s,
                "plan {id} from {start} ran at step {s}"
            );
            applied += 1;
        }
    }
    eprintln!(
        "{offers} offers, {} accepted, {applied} planned steps",
        accepted.len()
    );
    assert!(applied > 500, "{applied} planned steps");
    assert_eq!(t.r.exec.counters().safety_events(), 0);
}
