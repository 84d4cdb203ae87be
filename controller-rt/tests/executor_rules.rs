//! The executor on a manual clock and a fake link: punctual ticks, zero-order hold, swap only at
//! the episode boundary, and each safety rule firing once and only when it should.

mod common;

use common::*;
use controller_rt::{LastReject, RequestRejected};
use shared_types::rng::Rng;
use shared_types::{
    CommandMode, ControllerMode, EpisodeEnd, PolicyRejected, SafetyEvent, StateFlags,
};

const P: u64 = 10_000_000; // 100 Hz

fn small() -> TestRunnerParts {
    let (r, intake, clock) = runner(settings(SMALL));
    TestRunnerParts {
        r,
        intake,
        clock,
        plant: FakePlant::new(2),
    }
}

struct TestRunnerParts {
    r: TestRunner,
    intake: controller_rt::PolicyIntake,
    clock: controller_rt::ManualClock,
    plant: FakePlant,
}

impl TestRunnerParts {
    fn drive(&mut self, n: usize) {
        drive(&mut self.r, &mut self.plant, n);
    }
    /// Offers policy 1 (all zero), requests `n` episodes of it and drives until one runs.
    fn run_zero_policy(&mut self, n: u32) {
        self.intake.offer(&policy(1, TOKEN, |_, _| 0.0)).unwrap();
        self.r.io.requests.push_back(run_request(1, 1, n, false));
        for _ in 0..1000 {
            if self.r.exec.mode() == ControllerMode::RunEpisode {
                return;
            }
            self.drive(1);
        }
        panic!("no episode started");
    }
    /// Drives until `n` episode records were published (at most `max` ticks).
    fn until_episodes(&mut self, n: usize, max: usize) {
        for _ in 0..max {
            if self.r.io.episodes.len() >= n {
                return;
            }
            self.drive(1);
        }
        panic!(
            "only {} episodes after {max} ticks",
            self.r.io.episodes.len()
        );
    }
}

#[test]
fn ticks_are_released_on_the_period_and_late_ticks_are_counted() {
    let mut t = small();
    t.drive(100);
    let stamps: Vec<u64> = t.r.io.commands.iter().map(|c| c.stamp_ns).collect();
    for (k, w) in stamps.windows(2).enumerate() {
        assert_eq!(w[1] - w[0], P, "tick {k}");
    }
    assert_eq!(t.r.timing.deadline_misses, 0);
    assert_eq!(t.r.timing.lateness.max_ns(), 0);
    // One wake-up 2.5 periods late: its own deadline and one skipped release are missed.
    t.clock.delay_next_wake(5 * P / 2);
    t.drive(4);
    assert_eq!(t.r.timing.deadline_misses, 2);
    assert_eq!(t.r.timing.max_consecutive, 2);
    assert_eq!(t.r.timing.skipped, 1);
    let s = &t.r.io.commands;
    let n = s.len();
    // After the late tick the loop is back on the grid (no burst of catch-up ticks).
    assert_eq!(s[n - 1].stamp_ns - s[n - 2].stamp_ns, P);
    assert_eq!((s[n - 1].stamp_ns - s[0].stamp_ns) % P, 0);
}

#[test]
fn starts_holding_with_the_plant_hold_and_then_pd_holds_the_first_pose() {
    let mut t = small();
    t.plant.publishing = false;
    t.drive(3);
    assert!(
        t.r.io
            .commands
            .iter()
            .all(|c| c.mode == CommandMode::Hold as u32)
    );
    assert_eq!(t.r.exec.mode(), ControllerMode::Starting);
    t.plant.publishing = true;
    t.plant.st.q = [0.3, -0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    t.drive(200);
    assert_eq!(t.r.exec.mode(), ControllerMode::Hold);
    assert!((t.plant.st.q[0] - 0.3).abs() < 1e-6 && (t.plant.st.q[1] + 0.2).abs() < 1e-6);
    assert_eq!(t.r.exec.counters().safety_events(), 0);
    let modes: Vec<u32> = t.r.io.statuses.iter().map(|s| s.mode).collect();
    assert!(modes.contains(&(ControllerMode::Starting as u32)));
    assert!(modes.contains(&(ControllerMode::Hold as u32)));
}

#[test]
fn the_policy_command_is_held_for_whole_policy_steps() {
    let mut t = small();
    t.drive(5);
    t.intake
        .offer(&policy(1, TOKEN, |s, i| {
            (s + 1) as f64 * if i == 0 { 0.5 } else { -0.5 }
        }))
        .unwrap();
    t.r.io.requests.push_back(run_request(1, 1, 1, false));
    t.until_episodes(1, 1000);
    let rec = &t.r.io.episodes[0];
    assert_eq!(EpisodeEnd::from_u32(rec.end), Some(EpisodeEnd::Complete));
    assert!(rec.is_clean());
    assert_eq!(
        (rec.steps, rec.horizon, rec.policy_id, rec.request_id),
        (10, 10, 1, 1)
    );
    for t_ in 0..10 {
        assert_eq!(rec.u[t_][0], (t_ + 1) as f64 * 0.5);
        assert_eq!(rec.u[t_][1], -((t_ + 1) as f64) * 0.5);
        assert_eq!(rec.eps[t_][..2], [0.0, 0.0]);
    }
    // The commands during the episode: each policy value for exactly 5 consecutive ticks.
    let first =
        t.r.io
            .commands
            .iter()
            .position(|c| c.u[0] == 0.5 && c.u[1] == -0.5)
            .unwrap();
    for k in 0..50 {
        let want = (k / 5 + 1) as f64 * 0.5;
        assert_eq!(
            t.r.io.commands[first + k].u[0],
            want,
            "tick {k} of the episode"
        );
    }
    // The state stamps recorded are those of the states at each policy step (5 ticks apart).
    for w in rec.stamp_ns[..10].windows(2) {
        assert_eq!(w[1] - w[0], 5 * P);
    }
    assert_eq!(rec.x[0][..4], [0.0, 0.0, 0.0, 0.0]);
}

#[test]
fn a_new_policy_is_swapped_in_only_at_the_episode_boundary() {
    let mut t = small();
    t.drive(5);
    t.intake.offer(&policy(1, TOKEN, |_, _| 1.0)).unwrap();
    t.r.io.requests.push_back(run_request(1, 0, 2, false));
    // Into the first episode, then a new policy arrives.
    for _ in 0..1000 {
        if t.r.exec.mode() == ControllerMode::RunEpisode {
            break;
        }
        t.drive(1);
    }
    t.drive(12);
    t.intake.offer(&policy(2, TOKEN, |_, _| 2.0)).unwrap();
    t.until_episodes(1, 1000);
    assert_eq!(t.r.io.episodes[0].policy_id, 1);
    assert!(
        t.r.io.episodes[0].u[..10].iter().all(|u| u[0] == 1.0),
        "no mid-episode swap"
    );
    t.until_episodes(2, 1000);
    let e2 = &t.r.io.episodes[1];
    assert_eq!((e2.policy_id, e2.end), (2, EpisodeEnd::Complete as u32));
    assert!(e2.u[..10].iter().all(|u| u[0] == 2.0));
    assert_eq!(e2.episode_id, t.r.io.episodes[0].episode_id + 1);
    assert_eq!(t.r.exec.slots().active_id(), 2);
    assert_eq!(t.r.exec.mode(), ControllerMode::Hold);
    let last = t.r.io.statuses.last().unwrap();
    assert_eq!((last.episodes_done, last.episodes_requested), (2, 2));
}

#[test]
fn a_rejected_policy_is_reported_and_the_running_one_stays() {
    let mut t = small();
    t.drive(5);
    t.intake.offer(&policy(1, TOKEN, |_, _| 1.0)).unwrap();
    assert_eq!(
        t.intake.offer(&policy(2, TOKEN + 1, |_, _| 9.0)),
        Err(PolicyRejected::Untrusted)
    );
    let mut bad = policy(3, TOKEN, |_, _| 1.0);
    bad.feedforward[4][1] = f64::NAN;
    assert!(matches!(
        t.intake.offer(&bad),
        Err(PolicyRejected::NonFinite { step: 4, .. })
    ));
    t.r.io.requests.push_back(run_request(1, 0, 1, false));
    t.until_episodes(1, 1000);
    assert_eq!(t.r.io.episodes[0].policy_id, 1);
    let st = t.r.io.statuses.last().unwrap();
    assert_eq!(st.policies_rejected, 2);
    assert_eq!(st.policies_accepted, 1);
    assert!(matches!(
        st.last_reject(),
        Some(PolicyRejected::NonFinite { step: 4, .. })
    ));
    assert_eq!(st.last_reject_policy_id, 3);
}

#[test]
fn noise_is_seeded_per_episode_and_recorded() {
    let mut t = small();
    t.drive(5);
    t.intake.offer(&policy(1, TOKEN, |_, _| 0.0)).unwrap();
    t.r.io.requests.push_back(run_request(1, 1, 2, true));
    t.until_episodes(2, 2000);
    for (i, rec) in t.r.io.episodes.iter().enumerate() {
        assert_eq!(rec.noise_seed, 1000 + i as u64);
        let mut rng = Rng::new(rec.noise_seed);
        for s in 0..10 {
            for j in 0..2 {
                let e = rng.normal();
                assert_eq!(rec.eps[s][j], e);
                assert_eq!(rec.u[s][j], e, "u = L ε with L = I and k = 0");
            }
        }
    }
}

#[test]
fn clamping_is_counted_but_keeps_the_episode_clean() {
    let mut t = small();
    t.drive(5);
    // k + û stays 0 (a mean command beyond the limits is refused, issue 21): the feedback term
    // K (x − x̂) asks for about 50 N·m against the 10 N·m limit, from the reset pose q = 0.
    let mut p = policy(1, TOKEN, |_, _| 0.0);
    for step in 0..10 {
        for i in 0..2 {
            p.set_feedback(step, i, i, 100.0);
            p.x_hat[step][i] = -0.5;
        }
    }
    t.intake.offer(&p).unwrap();
    t.r.io.requests.push_back(run_request(1, 1, 1, false));
    t.plant.damping = 50.0; // keep the arm slow under 10 N·m (0.2 rad/s)
    t.until_episodes(1, 1000);
    let rec = &t.r.io.episodes[0];
    assert_eq!(
        rec.clamp_events,
        10,
        "steps {} end {} u {:?}",
        rec.steps,
        rec.end,
        &rec.u[..10]
    );
    assert_eq!(rec.u[3][0], 10.0);
    assert_eq!(rec.steps, 10, "{:?}", rec.end);
    assert!(
        rec.is_clean(),
        "clamps alone do not make the data untrustworthy"
    );
    assert_eq!(t.r.exec.counters().safety_events(), 0);
}

#[test]
fn a_position_limit_breach_aborts_once_and_holds() {
    let mut t = small();
    t.drive(5);
    // From 2.5 rad, 10 N·m on a unit mass with damping 3 (at most 3.3 rad/s, below the 4.5 rad/s
    // velocity limit) passes 2.9 rad within the 10 steps.
    t.plant.damping = 3.0;
    t.intake
        .offer(&policy(1, TOKEN, |_, i| if i == 0 { 10.0 } else { 0.0 }))
        .unwrap();
    let mut r = run_request(1, 1, 1, false);
    r.reset_q[0] = 2.5;
    t.r.io.requests.push_back(r);
    t.until_episodes(1, 1000);
    let rec = &t.r.io.episodes[0];
    assert_eq!(
        EpisodeEnd::from_u32(rec.end),
        Some(EpisodeEnd::AbortedLimit)
    );
    assert!(rec.safety_events & SafetyEvent::PositionLimit as u32 != 0);
    assert!(!rec.is_clean());
    assert!(rec.steps < 10);
    assert_eq!(t.r.exec.mode(), ControllerMode::Hold);
    t.drive(300);
    let c = t.r.exec.counters();
    assert_eq!(c.position_limit, 1, "fires once");
    assert_eq!(c.velocity_limit, 0, "only the rule that was breached");
    assert_eq!((c.stale_state, c.non_finite_state), (0, 0));
    assert_eq!(t.r.io.episodes.len(), 1);
}

#[test]
fn a_velocity_limit_breach_aborts_once() {
    let mut t = small();
    t.drive(5);
    t.plant.damping = 0.0;
    // Joint 1 has no position limit; 10 N·m reaches 4.5 rad/s in 0.45 s.
    t.intake
        .offer(&policy(1, TOKEN, |_, i| if i == 1 { 10.0 } else { 0.0 }))
        .unwrap();
    t.r.io.requests.push_back(run_request(1, 1, 1, false));
    t.until_episodes(1, 1000);
    let rec = &t.r.io.episodes[0];
    assert_eq!(
        EpisodeEnd::from_u32(rec.end),
        Some(EpisodeEnd::AbortedLimit)
    );
    assert!(rec.safety_events & SafetyEvent::VelocityLimit as u32 != 0);
    t.drive(100);
    let c = t.r.exec.counters();
    assert_eq!((c.velocity_limit, c.position_limit), (1, 0));
}

#[test]
fn the_watchdog_holds_after_stale_ticks_and_not_before() {
    let mut t = small();
    t.drive(10);
    t.plant.publishing = false;
    t.drive(4); // stale_ticks = 5: four ticks without a state are tolerated
    assert_eq!(t.r.exec.counters().stale_state, 0);
    assert_ne!(t.r.exec.command().mode, CommandMode::Hold as u32);
    t.plant.publishing = true;
    t.drive(3);
    t.plant.publishing = false;
    t.drive(5);
    assert_eq!(t.r.exec.counters().stale_state, 1);
    assert_eq!(
        t.r.exec.command().mode,
        CommandMode::Hold as u32,
        "the plant's own hold"
    );
    t.drive(50);
    assert_eq!(
        t.r.exec.counters().stale_state,
        1,
        "fires once per stale spell"
    );
    t.plant.publishing = true;
    t.drive(5);
    assert_eq!(t.r.exec.command().mode, CommandMode::Torque as u32);
    assert_eq!(t.r.exec.mode(), ControllerMode::Hold);
    assert_eq!(t.r.exec.counters().safety_events(), 1);
}

#[test]
fn a_stale_state_aborts_a_running_episode() {
    let mut t = small();
    t.drive(5);
    t.run_zero_policy(3);
    t.drive(7);
    t.plant.publishing = false;
    t.drive(6);
    assert_eq!(t.r.io.episodes.len(), 1);
    let rec = &t.r.io.episodes[0];
    assert_eq!(
        EpisodeEnd::from_u32(rec.end),
        Some(EpisodeEnd::AbortedStaleState)
    );
    assert!(rec.safety_events & SafetyEvent::StaleState as u32 != 0);
    t.plant.publishing = true;
    t.drive(200);
    assert_eq!(t.r.io.episodes.len(), 1, "the request ends on an abort");
}

#[test]
fn a_non_finite_state_safe_stops_until_told_otherwise() {
    let mut t = small();
    t.drive(10);
    t.plant.st.qd[1] = f64::NAN;
    t.drive(20);
    assert_eq!(t.r.exec.mode(), ControllerMode::SafeStop);
    assert_eq!(t.r.exec.counters().non_finite_state, 1);
    assert_eq!(t.r.exec.command().mode, CommandMode::Hold as u32);
    t.plant.st.qd[1] = 0.0;
    t.drive(20);
    assert_eq!(
        t.r.exec.mode(),
        ControllerMode::SafeStop,
        "stays until told"
    );
    t.r.io.requests.push_back(stop_request(1));
    t.drive(2);
    assert_eq!(t.r.exec.mode(), ControllerMode::Hold);
    assert_eq!(t.r.exec.command().mode, CommandMode::Torque as u32);
    let c = t.r.exec.counters();
    assert_eq!(
        (c.non_finite_state, c.non_finite_command, c.stale_state),
        (1, 0, 0)
    );
}

#[test]
fn a_non_finite_command_safe_stops() {
    let mut t = small();
    t.drive(5);
    let mut p = policy(1, TOKEN, |_, _| 0.0);
    for s in 0..10 {
        p.set_feedback(s, 0, 1, 1000.0); // u0 = 1000 q1
    }
    t.intake.offer(&p).unwrap();
    t.r.io.requests.push_back(run_request(1, 1, 1, false));
    for _ in 0..1000 {
        if t.r.exec.mode() == ControllerMode::RunEpisode {
            break;
        }
        t.drive(1);
    }
    t.plant.st.q[1] = 1e306; // finite, no position limit on joint 1, but 1000 × 1e306 = inf
    t.plant.damping = 0.0;
    t.drive(5);
    assert_eq!(t.r.exec.mode(), ControllerMode::SafeStop);
    let rec = &t.r.io.episodes[0];
    assert_eq!(
        EpisodeEnd::from_u32(rec.end),
        Some(EpisodeEnd::AbortedNonFinite)
    );
    assert!(rec.safety_events & SafetyEvent::NonFiniteCommand as u32 != 0);
    let c = t.r.exec.counters();
    assert_eq!((c.non_finite_command, c.non_finite_state), (1, 0));
}

#[test]
fn the_plant_hold_flag_aborts_the_episode() {
    let mut t = small();
    t.drive(5);
    t.run_zero_policy(1);
    t.plant.st.flags = StateFlags::HOLD;
    t.drive(2);
    let rec = &t.r.io.episodes[0];
    assert_eq!(
        EpisodeEnd::from_u32(rec.end),
        Some(EpisodeEnd::AbortedPlantHold)
    );
    assert_eq!(t.r.exec.counters().plant_hold, 1);
}

#[test]
fn untrusted_and_malformed_requests_are_rejected_with_a_reason() {
    let mut t = small();
    t.drive(5);
    let mut r = run_request(5, 1, 1, false);
    r.token = 1;
    t.r.io.requests.push_back(r);
    t.drive(1);
    assert_eq!(
        t.r.exec.last_reject(),
        Some(LastReject::Request {
            request_id: 5,
            reason: RequestRejected::Untrusted
        })
    );
    let st = t.r.io.statuses.last().unwrap();
    assert_eq!(
        RequestRejected::from_wire(st.last_reject_code, st.last_reject_a, st.last_reject_b),
        Some(RequestRejected::Untrusted)
    );
    let mut r = run_request(6, 1, 1, false);
    r.reset_q[0] = 2.95; // inside the limit, but within the 0.1 rad margin
    t.r.io.requests.push_back(r);
    t.drive(1);
    assert!(matches!(
        t.r.exec.last_reject(),
        Some(LastReject::Request {
            reason: RequestRejected::ResetPoseOutOfLimits { joint: 0 },
            ..
        })
    ));
    assert_eq!(t.r.exec.mode(), ControllerMode::Hold);
    // A request for a policy that never comes ends with a record and PolicyUnavailable.
    t.r.io.requests.push_back(run_request(7, 42, 1, false));
    t.until_episodes(1, 1000);
    assert_eq!(t.r.io.episodes[0].steps, 0);
    assert!(matches!(
        t.r.exec.last_reject(),
        Some(LastReject::Request {
            reason: RequestRejected::PolicyUnavailable { policy_id: 42 },
            ..
        })
    ));
    assert_eq!(t.r.exec.counters().safety_events(), 0);
}

#[test]
fn the_reset_moves_to_the_requested_pose_before_the_episode() {
    let mut t = small();
    t.drive(5);
    t.intake.offer(&policy(1, TOKEN, |_, _| 0.0)).unwrap();
    let mut r = run_request(1, 1, 1, false);
    r.reset_q[0] = 0.8;
    r.reset_q[1] = -0.5;
    t.r.io.requests.push_back(r);
    t.until_episodes(1, 3000);
    let rec = &t.r.io.episodes[0];
    assert_eq!(rec.end, EpisodeEnd::Complete as u32);
    assert!((rec.x[0][0] - 0.8).abs() < 0.01 && (rec.x[0][1] + 0.5).abs() < 0.01);
    let modes: Vec<u32> = t.r.io.statuses.iter().map(|s| s.mode).collect();
    let pos = |m: ControllerMode| modes.iter().position(|x| *x == m as u32).unwrap();
    assert!(pos(ControllerMode::Reset) < pos(ControllerMode::RunEpisode));
}

#[test]
fn the_arm2d_state_has_the_published_layout_with_the_end_effector_point() {
    // config/arm2d.toml: x = [q1, q2, q̇1, q̇2, ee_x, ee_y, ee_z]; at the published x0 the EE
    // (link 2's centre) is at (−3.535534, 5.100505) (shared/models/README.md, section 5).
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/arm2d.toml");
    let s = controller_rt::Settings::load(&path).unwrap();
    assert_eq!(s.layout.dx, 7);
    let token = s.token;
    let (mut r, mut intake, _clock) = runner(s);
    let mut plant = FakePlant::new(2);
    drive(&mut r, &mut plant, 5);
    intake
        .offer(&policy_dims(1, token, 7, 2, 100, 0.05, |_, _| 0.0))
        .unwrap();
    let mut req = run_request(1, 1, 1, false);
    req.token = token;
    req.reset_q[0] = 0.75 * std::f64::consts::PI;
    req.reset_q[1] = 0.5 * std::f64::consts::PI;
    r.io.requests.push_back(req);
    for _ in 0..5000 {
        if !r.io.episodes.is_empty() {
            break;
        }
        drive(&mut r, &mut plant, 1);
    }
    let rec = &r.io.episodes[0];
    assert_eq!(rec.end, EpisodeEnd::Complete as u32);
    let x = &rec.x[0];
    // Settled within 0.02 rad of x0: the EE moves at most 14 m × 0.02 rad ≈ 0.3 m.
    assert!((x[0] - req.reset_q[0]).abs() < 0.02 && (x[1] - req.reset_q[1]).abs() < 0.02);
    let ee = |q1: f64, q2: f64| {
        (
            -9.5 * q1.sin() - 4.5 * (q1 + q2).sin(),
            15.0 + 9.5 * q1.cos() + 4.5 * (q1 + q2).cos(),
        )
    };
    let (ex, ey) = ee(x[0], x[1]);
    assert!((x[4] - ex).abs() < 1e-9 && (x[5] - ey).abs() < 1e-9 && x[6] == 0.0);
    let (rx, ry) = ee(req.reset_q[0], req.reset_q[1]);
    assert!((rx + 3.535534).abs() < 1e-6 && (ry - 5.100505).abs() < 1e-6);
}

#[test]
fn a_state_with_another_joint_count_is_ignored_and_the_watchdog_holds() {
    let mut t = small();
    t.drive(10);
    t.plant.st.n_joints = 3;
    t.drive(4);
    assert_eq!(t.r.exec.counters().stale_state, 0);
    t.drive(1);
    assert_eq!(t.r.exec.counters().stale_state, 1);
    assert_eq!(t.r.exec.counters().wrong_joint_count, 5);
    assert_eq!(t.r.exec.command().mode, CommandMode::Hold as u32);
}

#[test]
fn a_reading_beyond_a_limit_is_not_acted_on_and_the_hold_keeps_the_last_good_pose() {
    let mut t = small();
    t.drive(5);
    t.run_zero_policy(1);
    t.drive(3);
    let good_q0 = t.plant.st.q[0];
    // One bad reading (joint 0 at 3.5 rad, beyond its 3 rad limit), then three ticks without a
    // fresh state: the plant's own hold every tick, the episode aborted once.
    let mut bad = t.plant.st;
    bad.seq += 1;
    bad.stamp_ns = t.r.next_release();
    bad.q[0] = 3.5;
    t.plant.st.seq = bad.seq;
    t.r.io.states.push_back(bad);
    t.plant.publishing = false;
    t.drive(4);
    let n = t.r.io.commands.len();
    assert!(
        t.r.io.commands[n - 4..]
            .iter()
            .all(|c| c.mode == CommandMode::Hold as u32),
        "no command computed from the bad reading"
    );
    assert_eq!(t.r.io.episodes.len(), 1);
    assert_eq!(
        EpisodeEnd::from_u32(t.r.io.episodes[0].end),
        Some(EpisodeEnd::AbortedLimit)
    );
    // Good readings again: the PD hold at the last good pose, not at 3.5 rad.
    t.plant.publishing = true;
    t.drive(200);
    assert_eq!(t.r.exec.command().mode, CommandMode::Torque as u32);
    assert!(
        (t.plant.st.q[0] - good_q0).abs() < 0.05,
        "held at {} (last good {good_q0})",
        t.plant.st.q[0]
    );
    assert_eq!(t.r.exec.counters().position_limit, 1);
}

#[test]
fn a_repeated_state_is_not_fresh_so_the_stale_state_watchdog_sees_through_it() {
    let mut t = small();
    t.drive(10);
    t.plant.publishing = false;
    let last = t.plant.st;
    for _ in 0..8 {
        t.r.io.states.push_back(last);
        t.drive(1);
    }
    let c = *t.r.exec.counters();
    assert_eq!((c.repeated_states, c.stale_state), (8, 1));
    assert_eq!(t.r.exec.command().mode, CommandMode::Hold as u32);
    // A restarted plant counts from 0 again, with newer stamps: fresh.
    t.plant.st.seq = 0;
    t.plant.publishing = true;
    t.drive(5);
    assert_eq!(t.r.exec.command().mode, CommandMode::Torque as u32);
    assert_eq!(t.r.exec.counters().repeated_states, 8);
}

#[test]
fn ticks_skipped_under_load_count_toward_the_stale_state_limit() {
    let mut t = small();
    t.drive(10);
    t.plant.publishing = false;
    t.drive(1);
    assert_eq!(t.r.exec.counters().stale_state, 0);
    // One wake-up 6 periods late: more than stale_ticks = 5 periods without a state.
    t.clock.delay_next_wake(6 * P);
    t.drive(1);
    assert_eq!(t.r.exec.counters().stale_state, 1);
    assert_eq!(t.r.exec.command().mode, CommandMode::Hold as u32);
}

#[test]
fn a_request_while_the_plant_holds_itself_is_not_ready_and_clears_a_safe_stop() {
    let mut t = small();
    t.drive(5);
    t.plant.st.qd[1] = f64::NAN;
    t.drive(1);
    assert_eq!(t.r.exec.mode(), ControllerMode::SafeStop);
    // The plant answered the safe-stop with its own hold.
    t.plant.st.qd[1] = 0.0;
    t.plant.st.flags |= StateFlags::HOLD;
    t.drive(3);
    t.intake.offer(&policy(1, TOKEN, |_, _| 0.0)).unwrap();
    t.r.io.requests.push_back(run_request(1, 1, 1, false));
    t.drive(1);
    assert!(matches!(
        t.r.exec.last_reject(),
        Some(LastReject::Request {
            request_id: 1,
            reason: RequestRejected::NotReady
        })
    ));
    assert_eq!(
        t.r.exec.mode(),
        ControllerMode::Hold,
        "the safe-stop is cleared"
    );
    assert_eq!(t.r.exec.command().mode, CommandMode::Torque as u32);
    // The plant lets go at the controller's command; asked again, the episode runs.
    t.plant.st.flags &= !StateFlags::HOLD;
    t.drive(1);
    t.r.io.requests.push_back(run_request(2, 1, 1, false));
    t.until_episodes(1, 1000);
    assert!(t.r.io.episodes[0].is_clean());
}

/// A plant that publishes once per policy step (a discrete-time plant such as the Box2D worlds at
/// 20 Hz), its state arriving either just before the tick that reads it or one tick late: every
/// policy step answers the plant's next state, none reused and none skipped, whatever the phase
/// of the plant's clock (`plant.state_per_step`). The first step waits for a tick that brings a
/// state (so it does not act on one nearly a step old), a later step whose state is late waits
/// for it, and the steps stay on the tick that brings the plant's state.
#[test]
fn policy_steps_lock_to_a_plant_that_publishes_once_per_step() {
    let mut waits = 0;
    for offset in 0..5u64 {
        let (mut r, mut intake, _clock) = runner(settings(
            &SMALL.replace("stale_ticks = 5", "stale_ticks = 20\nstate_per_step = true"),
        ));
        let mut plant = FakePlant::new(2);
        let dt = P as f64 * 1e-9;
        intake
            .offer(&policy(1, TOKEN, |s, i| (s + i) as f64 * 0.1))
            .unwrap();
        let mut late: Option<shared_types::PlantState> = None;
        let mut k = 0u64;
        while r.io.episodes.len() < 3 {
            assert!(
                k < 2000,
                "offset {offset}: {} episodes",
                r.io.episodes.len()
            );
            if k == 10 {
                r.io.requests.push_back(run_request(1, 1, 3, false));
            }
            if let Some(s) = late.take() {
                r.io.states.push_back(s);
            }
            if (k + offset).is_multiple_of(5) {
                // The plant's period i: measured on its grid, sent on time or a tick late.
                let i = (k + offset) / 5;
                let mut s = plant.st;
                s.seq = i + 1;
                s.stamp_ns = r.next_release();
                if (i * 7 + 3) % 5 < 2 {
                    late = Some(s);
                } else {
                    r.io.states.push_back(s);
                }
            }
            r.tick();
            let c = *r.exec.command();
            plant.apply(&c, dt);
            k += 1;
        }
        for rec in &r.io.episodes {
            assert!(rec.is_clean(), "offset {offset}");
            assert_eq!(rec.steps, 10);
            // The first state is at most a tick older than the episode's start.
            assert!(
                rec.stamp_ns[0] + P >= rec.start_ns,
                "offset {offset}: first state {} for a start at {}",
                rec.stamp_ns[0],
                rec.start_ns
            );
            for w in rec.stamp_ns[..10].windows(2) {
                assert_eq!(
                    w[1] - w[0],
                    5 * P,
                    "offset {offset}: {:?}",
                    &rec.stamp_ns[..10]
                );
            }
        }
        waits += r.exec.counters().step_waits;
    }
    // Steps did wait: for the first state of an episode, or for a late one.
    assert!(waits > 0);
}

/// After a late state the steps come back to the tick that brings the plant's state: a step
/// whose state is already there on its last tick is taken then, a tick early, so one late state
/// does not leave every later command with less time to reach the plant.
#[test]
fn after_a_late_state_the_steps_come_back_to_the_plant() {
    let (mut r, mut intake, _clock) = runner(settings(
        &SMALL.replace("stale_ticks = 5", "stale_ticks = 20\nstate_per_step = true"),
    ));
    let mut plant = FakePlant::new(2);
    let dt = P as f64 * 1e-9;
    intake
        .offer(&policy(
            1,
            TOKEN,
            |s, i| if i == 0 { (s + 1) as f64 } else { 0.0 },
        ))
        .unwrap();
    // Tick of arrival of each plant state, by stamp; the tick each step's command first showed.
    let mut arrived = std::collections::HashMap::new();
    let mut step_tick = [None; 10];
    let mut late: Option<(u64, shared_types::PlantState)> = None;
    let mut first_period = None;
    for k in 0..400u64 {
        if k == 10 {
            r.io.requests.push_back(run_request(1, 1, 1, false));
        }
        if let Some((at, s)) = late
            && at == k
        {
            r.io.states.push_back(s);
            arrived.insert(s.stamp_ns, k);
            late = None;
        }
        if k.is_multiple_of(5) {
            let i = k / 5;
            let mut s = plant.st;
            s.seq = i + 1;
            s.stamp_ns = r.next_release();
            // The state of the episode's third step comes 3 ticks late.
            if r.exec.mode() == ControllerMode::RunEpisode
                && first_period.is_some_and(|f| i == f + 3)
            {
                late = Some((k + 3, s));
            } else {
                r.io.states.push_back(s);
                arrived.insert(s.stamp_ns, k);
            }
        }
        r.tick();
        let c = *r.exec.command();
        // The plant period before the one of the episode's first step.
        if r.exec.mode() == ControllerMode::RunEpisode && first_period.is_none() && c.u[0] == 1.0 {
            first_period = Some(k / 5 - 1);
        }
        for (t, st) in step_tick.iter_mut().enumerate() {
            if st.is_none() && c.u[0] == (t + 1) as f64 {
                *st = Some(k);
            }
        }
        plant.apply(&c, dt);
    }
    let rec = &r.io.episodes[0];
    assert_eq!(rec.steps, 10);
    let lag: Vec<u64> = (0..10)
        .map(|t| step_tick[t].unwrap() - arrived[&rec.stamp_ns[t]])
        .collect();
    // Each step on the tick its state arrived (the third waited for it), except the two after
    // the late one (2, then 1).
    assert_eq!(
        lag,
        [0, 0, 0, 2, 1, 0, 0, 0, 0, 0],
        "ticks from state to step"
    );
    assert!(r.exec.counters().steps_early >= 2);
}

/// Without `plant.state_per_step` the steps keep every `ticks_per_step`-th tick whatever the
/// states do: a plant that publishes every tick but misses a few keeps its cadence, and the
/// flag needs a stale-state limit above a policy step.
#[test]
fn without_state_per_step_the_steps_keep_their_ticks() {
    let mut t = small();
    t.drive(5);
    t.run_zero_policy(1);
    // No state on three ticks in the middle of a step, then every tick again.
    t.drive(1);
    t.plant.publishing = false;
    t.drive(3);
    t.plant.publishing = true;
    t.until_episodes(1, 1000);
    let rec = &t.r.io.episodes[0];
    assert_eq!(rec.steps, 10);
    for w in rec.stamp_ns[..10].windows(2) {
        assert_eq!(w[1] - w[0], 5 * P, "{:?}", &rec.stamp_ns[..10]);
    }
    let c = t.r.exec.counters();
    assert_eq!((c.step_waits, c.steps_early), (0, 0));

    let e = controller_rt::Settings::from_toml_str(
        &SMALL.replace("stale_ticks = 5", "stale_ticks = 5\nstate_per_step = true"),
        "test.toml",
    )
    .unwrap_err();
    assert_eq!(e.field, "plant.stale_ticks", "{e}");
}

impl TestRunnerParts {
    /// `n` ticks in which the plant's readings are frozen at `at` (q, q̇, τ) while its `seq` and
    /// `stamp_ns` advance; the plant itself keeps moving underneath.
    fn drive_frozen(&mut self, at: &shared_types::PlantState, n: usize) {
        let dt = self.r.exec.settings().period_ns as f64 * 1e-9;
        for _ in 0..n {
            self.plant.st.seq += 1;
            let mut st = *at;
            st.seq = self.plant.st.seq;
            st.stamp_ns = self.r.next_release();
            self.r.io.states.push_back(st);
            self.r.tick();
            let c = *self.r.exec.command();
            self.plant.apply(&c, dt);
        }
    }
}

#[test]
fn a_frozen_sensor_under_a_non_zero_command_safe_stops_with_its_own_cause() {
    let mut t = small();
    assert_eq!(t.r.exec.settings().frozen_states, 20, "the default");
    t.drive(5);
    t.intake.offer(&policy(1, TOKEN, |_, _| 1.0)).unwrap();
    t.r.io.requests.push_back(run_request(1, 1, 1, false));
    for _ in 0..1000 {
        if t.r.exec.mode() == ControllerMode::RunEpisode {
            break;
        }
        t.drive(1);
    }
    t.drive(3);
    let at = t.plant.st;
    // 19 frozen states (the first repeats the last live one: 20 readings alike) do not trip.
    t.drive_frozen(&at, 19);
    assert_eq!(t.r.exec.mode(), ControllerMode::RunEpisode);
    assert_eq!(t.r.exec.counters().frozen_state, 0);
    t.drive_frozen(&at, 2);
    assert_eq!(t.r.exec.mode(), ControllerMode::SafeStop);
    assert_eq!(t.r.exec.command().mode, CommandMode::Hold as u32);
    let c = *t.r.exec.counters();
    assert_eq!(
        (c.frozen_state, c.stale_state, c.non_finite_state),
        (1, 0, 0)
    );
    assert_eq!(c.safety_events(), 1);
    let rec = &t.r.io.episodes[0];
    assert_eq!(
        EpisodeEnd::from_u32(rec.end),
        Some(EpisodeEnd::AbortedFrozenState)
    );
    assert!(rec.safety_events & SafetyEvent::FrozenState as u32 != 0);
    assert!(!rec.is_clean());
    // Counted once: the readings stay frozen, the controller stays in safe-stop.
    t.drive_frozen(&at, 50);
    assert_eq!(t.r.exec.counters().frozen_state, 1);
    assert_eq!(t.r.exec.mode(), ControllerMode::SafeStop);
    let st = t.r.io.statuses.last().unwrap();
    assert_eq!(st.last_safety_event, SafetyEvent::FrozenState as u32);
}

#[test]
fn readings_that_change_in_one_bit_are_not_frozen() {
    let mut t = small();
    t.drive(5);
    t.run_zero_policy(1);
    t.intake.offer(&policy(2, TOKEN, |_, _| 1.0)).unwrap();
    t.until_episodes(1, 1000);
    t.r.io.requests.push_back(run_request(2, 2, 1, false));
    for _ in 0..1000 {
        if t.r.exec.mode() == ControllerMode::RunEpisode {
            break;
        }
        t.drive(1);
    }
    t.drive(3);
    let mut at = t.plant.st;
    for k in 0..30 {
        // The velocity of joint 1 toggles its last bit: not bit-identical.
        at.qd[1] = f64::from_bits(at.qd[1].to_bits() ^ (k & 1));
        t.drive_frozen(&at, 1);
    }
    assert_eq!(t.r.exec.counters().frozen_state, 0);
    assert_eq!(t.r.exec.mode(), ControllerMode::RunEpisode);
}

#[test]
fn frozen_readings_at_rest_or_under_a_zero_command_are_not_a_fault() {
    let mut t = small();
    t.drive(5);
    // Holding: a real arm at rest repeats its quantised readings.
    let at = t.plant.st;
    t.drive_frozen(&at, 100);
    assert_eq!(t.r.exec.mode(), ControllerMode::Hold);
    // A policy that commands exactly zero (noise-free): the arm is not driven.
    t.run_zero_policy(1);
    let at = t.plant.st;
    t.drive_frozen(&at, 40);
    assert_eq!(t.r.exec.counters().frozen_state, 0);
    assert_eq!(t.r.exec.counters().safety_events(), 0);
    // With the rule off (0), even a driven arm's frozen readings are not acted on.
    let text = SMALL.replace("stale_ticks = 5", "stale_ticks = 5\nfrozen_states = 0");
    let (r, intake, clock) = runner(settings(&text));
    let mut t = TestRunnerParts {
        r,
        intake,
        clock,
        plant: FakePlant::new(2),
    };
    t.drive(5);
    t.intake.offer(&policy(1, TOKEN, |_, _| 1.0)).unwrap();
    t.r.io.requests.push_back(run_request(1, 1, 1, false));
    for _ in 0..1000 {
        if t.r.exec.mode() == ControllerMode::RunEpisode {
            break;
        }
        t.drive(1);
    }
    let at = t.plant.st;
    t.drive_frozen(&at, 40);
    assert_eq!(t.r.exec.counters().frozen_state, 0);
}

#[test]
fn a_measured_torque_that_changes_keeps_the_readings_live() {
    let mut t = small();
    t.drive(5);
    t.intake.offer(&policy(1, TOKEN, |_, _| 1.0)).unwrap();
    t.r.io.requests.push_back(run_request(1, 1, 1, false));
    for _ in 0..1000 {
        if t.r.exec.mode() == ControllerMode::RunEpisode {
            break;
        }
        t.drive(1);
    }
    let mut at = t.plant.st;
    at.flags |= StateFlags::TORQUE_MEASURED;
    for k in 0..30 {
        at.tau[0] = k as f64;
        t.drive_frozen(&at, 1);
    }
    assert_eq!(t.r.exec.counters().frozen_state, 0);
    // Unflagged, the same τ is not a channel: q and q̇ alone are frozen.
    at.flags &= !StateFlags::TORQUE_MEASURED;
    for k in 0..30 {
        at.tau[0] = k as f64;
        t.drive_frozen(&at, 1);
    }
    assert_eq!(t.r.exec.counters().frozen_state, 1);
}

#[test]
fn status_and_records_carry_the_token_the_accepted_ids_and_the_plant_clamps() {
    let mut t = small();
    t.drive(5);
    t.intake.offer(&policy(3, TOKEN, |_, _| 1.0)).unwrap();
    t.r.io.requests.push_back(stop_request(7));
    t.drive(2);
    let st = *t.r.io.statuses.last().unwrap();
    assert_eq!(st.token, TOKEN);
    // Ready, not active: the status still names it as accepted.
    assert_eq!((st.active_policy_id, st.last_accepted_policy_id), (0, 3));
    assert_eq!((st.request_id, st.stop_request_id), (0, 7));
    // An untrusted request is refused and counted, and names nothing on the status's ids.
    let mut bad = run_request(50, 3, 1, false);
    bad.token = TOKEN + 1;
    t.r.io.requests.push_back(bad);
    t.r.io.requests.push_back(run_request(8, 3, 1, false));
    t.drive(1);
    assert_eq!(t.r.exec.counters().requests_untrusted, 1);
    // Every state of the run says the plant clamped the last command.
    for _ in 0..1000 {
        if t.r.exec.mode() == ControllerMode::RunEpisode {
            break;
        }
        t.drive(1);
    }
    t.plant.st.flags = StateFlags::COMMAND_REJECTED;
    t.until_episodes(1, 1000);
    let rec = &t.r.io.episodes[0];
    assert_eq!(rec.token, TOKEN);
    assert_eq!(rec.request_id, 8);
    assert!(
        rec.plant_clamp_events >= 40 && rec.plant_clamp_events <= 51,
        "{}",
        rec.plant_clamp_events
    );
    assert_eq!(rec.clamp_events, 0);
    t.drive(2);
    let st = *t.r.io.statuses.last().unwrap();
    assert_eq!((st.active_policy_id, st.last_accepted_policy_id), (3, 3));
    assert_eq!((st.request_id, st.stop_request_id), (8, 7));
}

#[test]
fn every_command_carries_the_run_token_in_every_mode() {
    let mut t = small();
    t.plant.publishing = false;
    t.drive(3); // Starting: the plant's own hold
    t.plant.publishing = true;
    t.drive(50); // Hold: the PD hold
    t.run_zero_policy(1);
    t.until_episodes(1, 5000); // an episode, then back to hold
    let c = &t.r.io.commands;
    let modes: Vec<u32> = c.iter().map(|c| c.mode).collect();
    assert!(modes.contains(&(CommandMode::Hold as u32)));
    assert!(modes.iter().any(|m| *m != CommandMode::Hold as u32));
    assert!(c.len() > 100);
    for (k, cmd) in c.iter().enumerate() {
        assert_eq!(
            cmd.token, TOKEN,
            "command {k} (seq {}, mode {})",
            cmd.seq, cmd.mode
        );
    }
}
