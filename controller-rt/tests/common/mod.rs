//! Test helpers: a fake link, a damped double-integrator plant, policies and requests.
#![allow(dead_code)]

pub mod master;

use std::collections::VecDeque;

use controller_rt::{
    Executor, Io, IoError, ManualClock, PolicyIntake, Runner, Settings, policy_exchange,
};
use shared_types::{
    Command, CommandMode, ControlKind, ControlRequest, EpisodeRecord, MAX_JOINTS, PlantState,
    PolicyHeader, PolicyMsg, StatusMsg, StepMsg, Zeroed,
};

/// The small 2-joint configuration of the tests (100 Hz, dt = 5 ticks, T = 10).
pub const SMALL: &str = r#"
[run]
token = 77
[timing]
rate_hz = 100.0
[plant]
n_joints = 2
command_mode = "torque"
command_max = [10.0, 10.0]
position_min = [-3.0, -inf]
position_max = [3.0, inf]
velocity_max = [5.0, 5.0]
position_margin = 0.1
velocity_margin = 0.5
stale_ticks = 5
[hold]
kp = [20.0, 20.0]
kd = [2.0, 2.0]
[reset]
kp = [20.0, 20.0]
kd = [8.0, 8.0]
max_speed = 1.0
settle_position = 0.01
settle_velocity = 0.05
settle_time = 0.05
timeout = 5.0
[policy]
dt = 0.05
horizon = 10
max_feedback = 1000.0
max_feedforward = 100.0
wait_for_policy = 0.5
"#;
pub const TOKEN: u64 = 77;

/// A link that records what the tick sends and replays what the test queues.
#[derive(Default)]
pub struct FakeIo {
    pub states: VecDeque<PlantState>,
    pub requests: VecDeque<ControlRequest>,
    pub commands: Vec<Command>,
    pub episodes: Vec<Box<EpisodeRecord>>,
    pub statuses: Vec<StatusMsg>,
    pub steps: Vec<StepMsg>,
    /// Hand-overs of a record to refuse (as when no empty buffer is back from the intake thread).
    pub refuse_episodes: u32,
}

impl Io for FakeIo {
    fn latest_state(&mut self, out: &mut PlantState) -> Result<bool, IoError> {
        let mut got = false;
        while let Some(s) = self.states.pop_front() {
            *out = s;
            got = true;
        }
        Ok(got)
    }
    fn next_request(&mut self, out: &mut ControlRequest) -> Result<bool, IoError> {
        Ok(self.requests.pop_front().map(|r| *out = r).is_some())
    }
    fn send_command(&mut self, c: &Command) -> Result<(), IoError> {
        self.commands.push(*c);
        Ok(())
    }
    fn hand_over_episode(&mut self, rec: &mut Box<EpisodeRecord>) -> Result<(), IoError> {
        if self.refuse_episodes > 0 {
            self.refuse_episodes -= 1;
            return Err(IoError::MailboxFull(shared_types::link::Topic::Episode));
        }
        let mut b = EpisodeRecord::new_boxed();
        core::mem::swap(rec, &mut b);
        self.episodes.push(b);
        Ok(())
    }
    fn send_status(&mut self, s: &StatusMsg) -> Result<(), IoError> {
        self.statuses.push(*s);
        Ok(())
    }
    fn request_waiting(&self) -> bool {
        !self.requests.is_empty()
    }
    fn record_buffer_free(&self) -> bool {
        self.refuse_episodes == 0
    }
    fn send_step(&mut self, s: &StepMsg) -> Result<(), IoError> {
        self.steps.push(*s);
        Ok(())
    }
    fn steps_pending(&self) -> bool {
        false
    }
}

/// Unit-mass joints with viscous damping: q̈ = u − c q̇ (torque), q̇ = u (velocity), q̇ = 0 (hold).
pub struct FakePlant {
    pub st: PlantState,
    pub damping: f64,
    /// When false, no state is published (a stalled link).
    pub publishing: bool,
}

impl FakePlant {
    pub fn new(n: usize) -> Self {
        let mut st = PlantState::ZERO;
        st.n_joints = n as u32;
        Self {
            st,
            damping: 5.0,
            publishing: true,
        }
    }
    pub fn apply(&mut self, c: &Command, dt: f64) {
        let n = self.st.joints();
        for j in 0..n {
            match CommandMode::from_u32(c.mode) {
                Some(CommandMode::Torque) => {
                    self.st.qd[j] += (c.u[j] - self.damping * self.st.qd[j]) * dt;
                }
                Some(CommandMode::Velocity) => self.st.qd[j] = c.u[j],
                _ => self.st.qd[j] = 0.0,
            }
            self.st.q[j] += self.st.qd[j] * dt;
        }
    }
}

pub type TestRunner = Runner<ManualClock, FakeIo>;

pub fn settings(text: &str) -> Settings {
    Settings::from_toml_str(text, "test.toml").unwrap_or_else(|e| panic!("{e}"))
}

/// A runner on a manual clock starting at 1 s, with a fake link.
pub fn runner(s: Settings) -> (TestRunner, PolicyIntake, ManualClock) {
    let (slots, intake) = policy_exchange(s.policy_limits());
    let clock = ManualClock::new(1_000_000_000);
    let exec = Executor::new(s, slots);
    (
        Runner::new(clock.clone(), FakeIo::default(), exec),
        intake,
        clock,
    )
}

/// Runs `n` ticks: the plant publishes (if it does), the tick runs, the plant applies the command.
pub fn drive(r: &mut TestRunner, plant: &mut FakePlant, n: usize) {
    let dt = r.exec.settings().period_ns as f64 * 1e-9;
    for _ in 0..n {
        if plant.publishing {
            plant.st.seq += 1;
            plant.st.stamp_ns = r.next_release();
            r.io.states.push_back(plant.st);
        }
        r.tick();
        let c = *r.exec.command();
        plant.apply(&c, dt);
    }
}

/// A valid policy for the SMALL configuration: K = 0, k_t[i] = ff(t, i), L = I.
pub fn policy(id: u64, token: u64, ff: impl Fn(usize, usize) -> f64) -> Box<PolicyMsg> {
    policy_dims(id, token, 4, 2, 10, 0.05, ff)
}

pub fn policy_dims(
    id: u64,
    token: u64,
    dx: u32,
    du: u32,
    horizon: u32,
    dt: f64,
    ff: impl Fn(usize, usize) -> f64,
) -> Box<PolicyMsg> {
    let mut p = PolicyMsg::new_boxed();
    p.reset(PolicyHeader {
        token,
        policy_id: id,
        condition: 0,
        horizon,
        dx,
        du,
        dt,
    });
    for t in 0..horizon as usize {
        for i in 0..du as usize {
            p.feedforward[t][i] = ff(t, i);
            p.set_noise_chol(t, i, i, 1.0);
        }
    }
    p
}

pub fn run_request(id: u64, policy_id: u64, n: u32, noisy: bool) -> ControlRequest {
    ControlRequest {
        token: TOKEN,
        request_id: id,
        policy_id,
        noise_seed: 1000,
        kind: ControlKind::RunEpisodes as u32,
        condition: 0,
        n_episodes: n,
        noisy: u32::from(noisy),
        n_joints: 2,
        planned: 0,
        reset_q: [0.0; MAX_JOINTS],
    }
}

pub fn stop_request(id: u64) -> ControlRequest {
    let mut r = run_request(id, 0, 0, false);
    r.kind = ControlKind::Stop as u32;
    r
}
