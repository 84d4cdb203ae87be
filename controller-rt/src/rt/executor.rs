//! The executor: one tick of the controller, from the newest plant state to the command, with the
//! modes, the episode recording and the safety rules. No IPC, no threads, no clock: the caller
//! passes the time and the state in and publishes what comes out ([`crate::rt::runner`]).
//!
//! Modes: `Starting` (no state yet: the plant is told to hold), `Hold` (PD hold of the pose where
//! the hold began; the Jaco's torque mode adds gravity compensation), `Reset` (PD move along a
//! speed-limited ramp to the request's `reset_q`, until settled), `RunEpisode` (the policy at
//! every `ticks_per_step`-th tick, zero-order hold in between; with a plant that publishes once
//! per step, `plant.state_per_step`, the steps follow its states: the first waits for a tick
//! that brings a state, a later one for a state newer than the previous step's, and one whose
//! state is already there on its last tick is taken then), `SafeStop` (after NaN/Inf: the
//! plant's own hold until a control request clears it).
//!
//! Plans (MPC; [`Executor::with_plans`]): in an episode of a `planned` request, each policy step
//! `t` first takes the newest ready plan from the plan exchange (a swap of slot states: two plans
//! in one step, the second runs) and uses its row `t` when the plan is for this episode and
//! starts at or before `t` (a plan for a step already passed runs from the first step not yet
//! started), else the episode policy's row `t`. The record's `plan_id[t]` says which ran, its
//! `plans_applied` counts the plans that ran a step; `plan_steps_late` counts steps `t ≥ 1` that
//! ran without a plan starting at `t`. After every tick the executor publishes the planned episode
//! running and its first step not yet started for the plan intake's validation (none between
//! episodes, in a reset, after a Stop or an abort, or for a request that is not planned), so a
//! plan never outlives its episode. Every policy step, planned or not, is kept for the step topic
//! ([`Executor::take_step`]). In simulated time the runner holds the clock while
//! [`Executor::waits_for_plan`].
//!
//! Safety rules, each counted once per occurrence (a rising edge), reported in the status and in
//! the episode record: command clamp; position limit (with margin) and velocity limit (with
//! margin) during a reset or an episode → the episode is aborted and the arm holds; no fresh state
//! for `stale_ticks` tick periods of the clock (skipped ticks count) → hold (the plant's own hold
//! while the state stays stale); NaN/Inf in the state or the computed command → safe-stop; the
//! plant's HOLD flag during an episode → abort.
//!
//! Bad sensor data is never acted on: a state that breaches a limit (in any mode) gets the
//! plant's own hold until a state within the limits arrives, and the controller's hold pose is
//! then the last pose that was within the limits, not the bad reading; a state that repeats the
//! last one (its `seq` and `stamp_ns` not newer: a hung bridge re-sending its buffer) is not
//! fresh (counted in `repeated_states`), so the stale-state watchdog sees through it. A restarted
//! plant (`seq` from 0 again, a newer `stamp_ns`) is fresh.

use core::fmt;

use shared_types::{
    Command, CommandMode, ControlKind, ControlRequest, ControllerMode, EpisodeEnd, EpisodeRecord,
    MAX_DU, MAX_DX, MAX_JOINTS, PlantState, PolicyMsg, PolicyRejected, SafetyEvent, StateFlags,
    StatusMsg, StepMsg, Zeroed,
};

use crate::config::Settings;
use crate::rt::slots::{PlanSlots, PolicySlots, Rejection};
use crate::rt::timing::TickTiming;
use robot_model::FixedData;
use shared_types::rng::Rng;

/// Why a control request was refused, or why an accepted one ended early.
///
/// On the status message these use codes from 100 up in `last_reject_code` (policy rejections use
/// 1–10), with `last_reject_policy_id` = the request id; see [`RequestRejected::to_wire`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RequestRejected {
    /// The token is not this run's.
    Untrusted,
    /// The request id is not above the last one accepted.
    IdNotIncreasing {
        /// The last accepted request id.
        last: u64,
        /// In the request.
        got: u64,
    },
    /// Episodes are already running (send `Stop` first).
    Busy,
    /// The kind is neither `RunEpisodes` nor `Stop`.
    UnknownKind {
        /// In the request.
        kind: u32,
    },
    /// `n_episodes` is 0.
    NoEpisodes,
    /// `n_joints` differs from the plant's.
    JointCountMismatch {
        /// Configured.
        expected: u32,
        /// In the request.
        got: u32,
    },
    /// `reset_q` is not finite or not inside the position limits less the margin.
    ResetPoseOutOfLimits {
        /// The joint.
        joint: u32,
    },
    /// No plant state yet, the state is stale, non-finite or beyond a limit, or the plant holds
    /// itself (its `HOLD` flag: it lets go at the controller's next command; ask again).
    NotReady,
    /// The reset did not settle within the configured time (the request ended).
    ResetTimeout,
    /// The requested policy did not arrive within the configured wait (the request ended).
    PolicyUnavailable {
        /// The policy asked for.
        policy_id: u64,
    },
}

impl RequestRejected {
    /// `(code, a, b)` for the status message (codes 101–110).
    pub fn to_wire(&self) -> (u32, u64, u64) {
        match *self {
            Self::Untrusted => (101, 0, 0),
            Self::IdNotIncreasing { last, got } => (102, last, got),
            Self::Busy => (103, 0, 0),
            Self::UnknownKind { kind } => (104, u64::from(kind), 0),
            Self::NoEpisodes => (105, 0, 0),
            Self::JointCountMismatch { expected, got } => {
                (106, u64::from(expected), u64::from(got))
            }
            Self::ResetPoseOutOfLimits { joint } => (107, u64::from(joint), 0),
            Self::NotReady => (108, 0, 0),
            Self::ResetTimeout => (109, 0, 0),
            Self::PolicyUnavailable { policy_id } => (110, policy_id, 0),
        }
    }

    /// Decodes `(code, a, b)`; `None` for codes outside 101–110.
    pub fn from_wire(code: u32, a: u64, b: u64) -> Option<Self> {
        Some(match code {
            101 => Self::Untrusted,
            102 => Self::IdNotIncreasing { last: a, got: b },
            103 => Self::Busy,
            104 => Self::UnknownKind { kind: a as u32 },
            105 => Self::NoEpisodes,
            106 => Self::JointCountMismatch {
                expected: a as u32,
                got: b as u32,
            },
            107 => Self::ResetPoseOutOfLimits { joint: a as u32 },
            108 => Self::NotReady,
            109 => Self::ResetTimeout,
            110 => Self::PolicyUnavailable { policy_id: a },
            _ => return None,
        })
    }
}

impl fmt::Display for RequestRejected {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Untrusted => f.write_str("control request token does not match this run's token"),
            Self::IdNotIncreasing { last, got } => {
                write!(
                    f,
                    "request id {got} is not above the last accepted id {last}"
                )
            }
            Self::Busy => f.write_str("episodes are already running; send Stop first"),
            Self::UnknownKind { kind } => write!(f, "unknown request kind {kind}"),
            Self::NoEpisodes => f.write_str("n_episodes is 0"),
            Self::JointCountMismatch { expected, got } => {
                write!(f, "n_joints mismatch: expected {expected}, got {got}")
            }
            Self::ResetPoseOutOfLimits { joint } => {
                write!(
                    f,
                    "reset_q of joint {joint} is not finite or outside the limits"
                )
            }
            Self::NotReady => f.write_str(
                "no fresh plant state within the limits, or the plant holds itself; ask again",
            ),
            Self::ResetTimeout => f.write_str("the reset did not settle in time"),
            Self::PolicyUnavailable { policy_id } => {
                write!(f, "policy {policy_id} did not arrive in time")
            }
        }
    }
}

impl core::error::Error for RequestRejected {}

/// What the last rejection was (policy or request), for the status message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LastReject {
    /// A policy was rejected.
    Policy {
        /// Its id.
        policy_id: u64,
        /// Why.
        reason: PolicyRejected,
    },
    /// A control request was refused or ended early.
    Request {
        /// Its id.
        request_id: u64,
        /// Why.
        reason: RequestRejected,
    },
}

/// Safety and bookkeeping counters since start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Ticks stepped.
    pub ticks: u64,
    /// Ticks (or policy steps) whose command was clamped.
    pub clamped: u64,
    /// Position-limit breaches.
    pub position_limit: u64,
    /// Velocity-limit breaches.
    pub velocity_limit: u64,
    /// Times the state went stale.
    pub stale_state: u64,
    /// Non-finite states.
    pub non_finite_state: u64,
    /// Non-finite commands.
    pub non_finite_command: u64,
    /// Episodes aborted because the plant reported its hold.
    pub plant_hold: u64,
    /// Frozen sensors: `frozen_states` fresh states in a row, every channel bit-identical, while
    /// a policy commanded a non-zero command (safe-stop).
    pub frozen_state: u64,
    /// Control requests dropped because their token is not this run's (also counted in
    /// `requests_rejected`).
    pub requests_untrusted: u64,
    /// Episode records produced.
    pub episodes: u64,
    /// Control requests accepted.
    pub requests_accepted: u64,
    /// Control requests refused or ended early.
    pub requests_rejected: u64,
    /// Mode changes.
    pub mode_changes: u64,
    /// States ignored because their `n_joints` differs from the configuration.
    pub wrong_joint_count: u64,
    /// States ignored because they repeat the last one (`seq` and `stamp_ns` not newer).
    pub repeated_states: u64,
    /// Fresh states received (new `seq` or `stamp_ns`, the configured joint count), whether or
    /// not they were then acted on.
    pub fresh_states: u64,
    /// Ticks a due policy step waited for a state: for an episode's first, a tick that brings
    /// one (up to a policy step's ticks with a plant that publishes once per step, without any
    /// jitter); for a later one, a state newer than the previous step's (a late state).
    pub step_waits: u64,
    /// Policy steps taken a tick early because their state was already there (a plant that
    /// publishes once per step, coming back to the tick that brings its state after a wait).
    pub steps_early: u64,
    /// Policy steps taken (each published on the step topic).
    pub policy_steps: u64,
    /// Plans (MPC) that produced at least one step's action.
    pub plans_applied: u64,
    /// Steps of planned episodes, from the second, that ran without a plan starting at that
    /// step (on older gains: the plan was late, refused, or never came).
    pub plan_steps_late: u64,
    /// Waits for a plan (simulated time) that ran out of `mpc.plan_wait_s`; each turns the
    /// waiting off for the rest of its episode.
    pub plan_waits_expired: u64,
}

impl Counters {
    /// Safety events other than clamps (the status's `safety_events`).
    pub fn safety_events(&self) -> u64 {
        self.position_limit
            + self.velocity_limit
            + self.stale_state
            + self.non_finite_state
            + self.non_finite_command
            + self.plant_hold
            + self.frozen_state
    }
}

#[derive(Debug, Clone, Copy)]
struct Request {
    request_id: u64,
    policy_id: u64,
    noise_seed: u64,
    condition: u32,
    n_episodes: u32,
    done: u32,
    noisy: bool,
    /// MPC re-plans these episodes (`ControlRequest::planned`).
    planned: bool,
    reset_q: [f64; MAX_JOINTS],
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// No request.
    Idle,
    /// Moving to the reset pose.
    Reset,
    /// Settled; waiting for the policy.
    WaitPolicy,
    /// Running the policy.
    Run,
}

/// The controller's state machine and its preallocated buffers.
pub struct Executor {
    s: Settings,
    slots: PolicySlots,
    mode: ControllerMode,
    mode_changed: bool,
    phase: Phase,
    state: PlantState,
    have_state: bool,
    /// Tick periods since the last fresh state, counted on the clock (skipped ticks included).
    since_fresh: u32,
    /// When the last fresh state was taken \[ns\].
    fresh_ns: u64,
    stale: bool,
    breach: bool,
    hold_q: [f64; MAX_JOINTS],
    /// The last fresh pose within the limits, and whether there was one.
    good_q: [f64; MAX_JOINTS],
    have_good: bool,
    reset_ref: [f64; MAX_JOINTS],
    settle: u32,
    phase_ticks: u64,
    req: Option<Request>,
    last_request_id: Option<u64>,
    step_t: usize,
    tick_in_step: u32,
    /// `counters.fresh_states` when the last policy step was taken.
    step_fresh: u64,
    /// Whether this tick took a fresh state.
    fresh_tick: bool,
    horizon: usize,
    record: Box<EpisodeRecord>,
    record_pending: bool,
    next_episode_id: u64,
    rng: Rng,
    x: [f64; MAX_DX],
    eps: [f64; MAX_DU],
    u: [f64; MAX_JOINTS],
    command: Command,
    chain_data: Option<FixedData>,
    counters: Counters,
    last_safety_event: u32,
    last_reject: Option<LastReject>,
    status_seq: u64,
    progress: (u64, u32, u32),
    resume_next: bool,
    /// Fresh states in a row that repeated the previous one's values bit for bit while a
    /// non-zero policy command acted (the frozen-sensor rule).
    frozen_run: u32,
    /// The highest policy id seen accepted (ready or active), for the status.
    max_accepted_policy: u64,
    /// The last accepted `Stop` request's id, for the status.
    stop_request_id: u64,
    /// The plan exchange (MPC), if plans are taken at all.
    plans: Option<PlanSlots>,
    /// The last plan rejection (never in `last_reject`: the learner matches that to its policies).
    last_plan_reject: Option<Rejection>,
    /// The plan whose gains ran at the last policy step of the episode running (0: its policy).
    plan_in_use: u64,
    /// The last plan counted in `plans_applied`.
    last_applied_plan: u64,
    /// The rest of this episode does not wait for plans (a wait ran out of `plan_wait_s`).
    plan_wait_off: bool,
    /// The step (+1; 0: none) whose wait for a plan a plan rejection ended.
    plan_wait_released: usize,
    /// The last policy step, for the step topic, and whether it is still to be published.
    step_msg: StepMsg,
    step_ready: bool,
}

impl fmt::Debug for Executor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Executor")
            .field("mode", &self.mode)
            .field("phase", &self.phase)
            .field("counters", &self.counters)
            .finish()
    }
}

fn mode_of(kind: CommandMode) -> u32 {
    kind as u32
}

impl Executor {
    /// Makes the executor without plans (every episode runs its policy alone) and allocates its
    /// buffers (the 0.4 MB episode record).
    pub fn new(settings: Settings, slots: PolicySlots) -> Self {
        Self::build(settings, slots, None)
    }

    /// Makes the executor with the plan exchange (MPC, [`crate::rt::slots::plan_exchange`]).
    pub fn with_plans(settings: Settings, slots: PolicySlots, plans: PlanSlots) -> Self {
        Self::build(settings, slots, Some(plans))
    }

    fn build(settings: Settings, slots: PolicySlots, plans: Option<PlanSlots>) -> Self {
        let mut command = Command::ZERO;
        command.n_joints = settings.n_joints as u32;
        command.mode = CommandMode::Hold as u32;
        // Every command carries the run's trust token: the plant side refuses any other.
        command.token = settings.token;
        let chain_data = settings.robot.as_ref().map(|r| r.chain.create_data());
        Self {
            next_episode_id: settings.first_episode_id,
            s: settings,
            slots,
            mode: ControllerMode::Starting,
            mode_changed: true,
            phase: Phase::Idle,
            state: PlantState::ZERO,
            have_state: false,
            since_fresh: 0,
            fresh_ns: 0,
            stale: false,
            breach: false,
            hold_q: [0.0; MAX_JOINTS],
            good_q: [0.0; MAX_JOINTS],
            have_good: false,
            reset_ref: [0.0; MAX_JOINTS],
            settle: 0,
            phase_ticks: 0,
            req: None,
            last_request_id: None,
            step_t: 0,
            tick_in_step: 0,
            step_fresh: 0,
            fresh_tick: false,
            horizon: 0,
            record: EpisodeRecord::new_boxed(),
            record_pending: false,
            rng: Rng::new(0),
            x: [0.0; MAX_DX],
            eps: [0.0; MAX_DU],
            u: [0.0; MAX_JOINTS],
            command,
            chain_data,
            counters: Counters::default(),
            last_safety_event: 0,
            last_reject: None,
            status_seq: 0,
            progress: (0, 0, 0),
            resume_next: false,
            frozen_run: 0,
            max_accepted_policy: 0,
            stop_request_id: 0,
            plans,
            last_plan_reject: None,
            plan_in_use: 0,
            last_applied_plan: 0,
            plan_wait_off: false,
            plan_wait_released: 0,
            step_msg: StepMsg::ZERO,
            step_ready: false,
        }
    }

    /// The settings in use.
    pub fn settings(&self) -> &Settings {
        &self.s
    }
    /// The current mode.
    pub fn mode(&self) -> ControllerMode {
        self.mode
    }
    /// The counters.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }
    /// The policy slots.
    pub fn slots(&self) -> &PolicySlots {
        &self.slots
    }
    /// The last rejection.
    pub fn last_reject(&self) -> Option<LastReject> {
        self.last_reject
    }
    /// The plan exchange, if the executor takes plans.
    pub fn plans(&self) -> Option<&PlanSlots> {
        self.plans.as_ref()
    }
    /// The last plan rejection seen.
    pub fn last_plan_reject(&self) -> Option<Rejection> {
        self.last_plan_reject
    }
    /// The plan whose gains ran at the last policy step of the episode running (0: its policy,
    /// or no episode runs).
    pub fn plan_in_use(&self) -> u64 {
        self.plan_in_use
    }
    /// The policy step taken by the last [`Executor::step`], once, for the step topic
    /// (`<prefix>/controller/step`): `None` when that tick took no step or it was taken already.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn take_step(&mut self) -> Option<&StepMsg> {
        core::mem::take(&mut self.step_ready).then_some(&self.step_msg)
    }
    /// The command computed by the last [`Executor::step`].
    pub fn command(&self) -> &Command {
        &self.command
    }
    /// Whether the mode changed since the last [`Executor::take_mode_change`].
    pub fn take_mode_change(&mut self) -> bool {
        core::mem::take(&mut self.mode_changed)
    }
    /// A finished episode record waiting to be published, if any.
    pub fn pending_record(&self) -> Option<&EpisodeRecord> {
        self.record_pending.then_some(&*self.record)
    }
    /// The pending record's buffer, to hand it over by swapping it for an empty one (no copy);
    /// then call [`Executor::record_published`].
    pub fn pending_record_mut(&mut self) -> Option<&mut Box<EpisodeRecord>> {
        self.record_pending.then_some(&mut self.record)
    }
    /// Marks the pending record as published (the buffer is reused for the next episode).
    pub fn record_published(&mut self) {
        self.record_pending = false;
    }

    /// Whether the next tick would only wait for the learner, so that in simulated time
    /// (lockstep) the clock must not advance until this changes ([`crate::rt::runner`]'s learner
    /// gate): (a) nothing to do — no request, no next attempt, no record pending, and no control
    /// request waiting (`request_waiting`); (b) settled after a reset, waiting for a policy that
    /// is neither ready nor active, with no rejection of it to report and no request (a `Stop`)
    /// waiting; (c) a finished record waits for an empty buffer from the intake thread
    /// (`record_buffer_free` false). The rules are the same in every mode; this only says when
    /// time passing would change nothing but the wall clock.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn waits_for_learner(&self, request_waiting: bool, record_buffer_free: bool) -> bool {
        if self.plant_holds_before_hold() {
            // No plant state yet, or the plant still holds itself while the controller holds
            // the arm (it lets go at the controller's next commands): time has to pass for the
            // plant, whatever the learner does.
            return false;
        }
        if self.record_pending {
            return !record_buffer_free;
        }
        if request_waiting {
            return false;
        }
        match self.phase {
            Phase::Idle => self.req.is_none() && !self.resume_next,
            Phase::WaitPolicy => {
                let want = self.req.map_or(0, |r| r.policy_id);
                let have = if want == 0 {
                    self.slots.ready_id().is_some() || self.slots.active().is_some()
                } else {
                    self.slots.active_id() == want || self.slots.ready_id() == Some(want)
                };
                let rejected = self
                    .slots
                    .peek_rejection()
                    .is_some_and(|r| want == 0 || r.policy_id == want);
                !have && !rejected
            }
            Phase::Reset | Phase::Run => false,
        }
    }

    /// Whether the next tick would only wait for a plan (MPC), so that in simulated time the
    /// clock must not advance until this changes (the runner's gate, with
    /// [`Executor::plan_wait_expired`] after `mpc.plan_wait_s` of wall time): in an episode of a
    /// `planned` request, the next step `t ≥ 1` has no plan for this episode with
    /// `start_step ≥ t` active or ready, no plan rejection that answers this step came since the
    /// last one seen (one ends the wait for this step: the planner answered), and no wait ran out
    /// in this episode. A rejection answers step `t` if the refused plan carried the run's token
    /// and named this episode and a `start_step ≥ t` ([`Rejection::answers_plan_wait`]); the
    /// refusal of a stale plan (of an earlier episode, or made for an earlier step, e.g. after a
    /// wait ran out) does not end the wait, so one late answer does not make the next steps'
    /// timing depend on wall time. The rejection seqlock holds only the newest rejection: if a
    /// stale one overwrites an answering one before the tick looks, the wait goes on (at most
    /// until `plan_wait_s`).
    /// A ready plan is swapped in here (the newest wins, as at a step).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic (a few compare-and-swaps; no copy).
    pub fn waits_for_plan(&mut self) -> bool {
        let planned = self.req.is_some_and(|r| r.planned);
        let t = self.step_t;
        if self.phase != Phase::Run
            || !planned
            || self.plan_wait_off
            || t == 0
            || t >= self.horizon
            || self.plan_wait_released == t + 1
        {
            return false;
        }
        let Some(pl) = self.plans.as_mut() else {
            return false;
        };
        let ep = self.record.episode_id;
        if pl
            .peek_rejection()
            .is_some_and(|r| r.answers_plan_wait(ep, t))
        {
            self.plan_wait_released = t + 1;
            return false;
        }
        if pl.ready_id().is_some() {
            pl.swap_to(None);
        }
        !pl.active()
            .is_some_and(|p| p.episode_id == ep && p.start_step as usize >= t)
    }

    /// The wait for a plan ran out of `mpc.plan_wait_s`: the step goes on with the gains in
    /// force, and the rest of this episode does not wait (a planner that stopped answering costs
    /// one wait).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn plan_wait_expired(&mut self) {
        if !self.plan_wait_off {
            self.plan_wait_off = true;
            self.counters.plan_waits_expired += 1;
        }
    }

    /// Whether the executor waits for the plant, not the learner: no plant state yet, or idle in
    /// the controller's own hold while the plant still holds itself (its `HOLD` flag, as from
    /// start-up until its first fresh command); a request now would be refused as not ready.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn plant_holds_before_hold(&self) -> bool {
        self.mode == ControllerMode::Starting
            || (self.mode == ControllerMode::Hold
                && self.phase == Phase::Idle
                && self.req.is_none()
                && !self.resume_next
                && StateFlags(self.state.flags).has(StateFlags::HOLD))
    }

    fn set_mode(&mut self, m: ControllerMode) {
        if self.mode != m {
            self.mode = m;
            self.mode_changed = true;
            self.counters.mode_changes += 1;
        }
    }

    fn event(&mut self, e: SafetyEvent) {
        self.last_safety_event = e as u32;
        // The record belongs to the attempt from its reset on.
        if self.phase != Phase::Idle {
            self.record.safety_events |= e as u32;
        }
    }

    fn reject_request(&mut self, request_id: u64, reason: RequestRejected) {
        self.counters.requests_rejected += 1;
        self.last_reject = Some(LastReject::Request { request_id, reason });
        self.mode_changed = true; // publish a status now
    }

    fn enter_hold(&mut self) {
        let n = self.s.n_joints;
        // Never hold at a reading beyond the limits (bad sensor data would become the target).
        let (pos, vel) = self.limit_breach();
        let from = if (pos || vel) && self.have_good {
            self.good_q
        } else {
            self.state.q
        };
        for (h, q) in self.hold_q.iter_mut().zip(from.iter()).take(n) {
            *h = *q;
        }
        self.phase = Phase::Idle;
        self.set_mode(ControllerMode::Hold);
    }

    /// Handles one control request (call before [`Executor::step`] in the same tick).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn handle_request(&mut self, r: &ControlRequest) {
        if r.token != self.s.token {
            self.counters.requests_untrusted += 1;
            self.reject_request(r.request_id, RequestRejected::Untrusted);
            return;
        }
        if let Some(last) = self.last_request_id
            && r.request_id <= last
        {
            self.reject_request(
                r.request_id,
                RequestRejected::IdNotIncreasing {
                    last,
                    got: r.request_id,
                },
            );
            return;
        }
        match ControlKind::from_u32(r.kind) {
            Some(ControlKind::Stop) => {
                self.last_request_id = Some(r.request_id);
                self.stop_request_id = r.request_id;
                self.counters.requests_accepted += 1;
                self.abort_request(EpisodeEnd::AbortedStop);
                self.req = None;
                if self.have_state && !self.stale && self.state.is_finite() {
                    self.enter_hold();
                }
                self.mode_changed = true;
            }
            Some(ControlKind::RunEpisodes) => {
                if self.phase != Phase::Idle || self.req.is_some() {
                    self.reject_request(r.request_id, RequestRejected::Busy);
                    return;
                }
                if r.n_episodes == 0 {
                    self.reject_request(r.request_id, RequestRejected::NoEpisodes);
                    return;
                }
                if r.n_joints as usize != self.s.n_joints {
                    self.reject_request(
                        r.request_id,
                        RequestRejected::JointCountMismatch {
                            expected: self.s.n_joints as u32,
                            got: r.n_joints,
                        },
                    );
                    return;
                }
                for j in 0..self.s.n_joints {
                    let (Some(q), Some(lo), Some(hi)) = (
                        r.reset_q.get(j),
                        self.s.position_min.get(j),
                        self.s.position_max.get(j),
                    ) else {
                        continue;
                    };
                    let m = self.s.position_margin;
                    if !q.is_finite() || *q <= lo + m || *q >= hi - m {
                        self.reject_request(
                            r.request_id,
                            RequestRejected::ResetPoseOutOfLimits { joint: j as u32 },
                        );
                        return;
                    }
                }
                if !self.have_state || self.stale || !self.state.is_finite() {
                    self.reject_request(r.request_id, RequestRejected::NotReady);
                    return;
                }
                // A request clears a safe-stop: the controller's own hold from the next tick.
                if self.mode == ControllerMode::SafeStop {
                    self.enter_hold();
                }
                // The plant still holds itself (after the controller's safe-stop, a bad reading
                // or the plant's watchdog), or the reading is beyond a limit: a reset now would
                // abort at once. Not ready; the plant lets go at the next hold command.
                let (pos, vel) = self.limit_breach();
                if pos || vel || StateFlags(self.state.flags).has(StateFlags::HOLD) {
                    self.reject_request(r.request_id, RequestRejected::NotReady);
                    return;
                }
                self.last_request_id = Some(r.request_id);
                self.counters.requests_accepted += 1;
                self.req = Some(Request {
                    request_id: r.request_id,
                    policy_id: r.policy_id,
                    noise_seed: r.noise_seed,
                    condition: r.condition,
                    n_episodes: r.n_episodes,
                    done: 0,
                    noisy: r.noisy != 0,
                    planned: r.planned != 0,
                    reset_q: r.reset_q,
                });
                self.progress = (r.request_id, 0, r.n_episodes);
                self.begin_reset();
                self.mode_changed = true;
            }
            None => {
                self.reject_request(r.request_id, RequestRejected::UnknownKind { kind: r.kind })
            }
        }
    }

    fn begin_reset(&mut self) {
        self.reset_ref = self.state.q;
        self.settle = 0;
        self.phase_ticks = 0;
        self.phase = Phase::Reset;
        self.set_mode(ControllerMode::Reset);
        // The record of this attempt: header now, rows once it runs.
        let Some(req) = self.req else { return };
        let rec = &mut *self.record;
        rec.clear_header();
        rec.token = self.s.token;
        rec.episode_id = self.next_episode_id;
        rec.request_id = req.request_id;
        rec.condition = req.condition;
        rec.noise_seed = if req.noisy {
            req.noise_seed.wrapping_add(u64::from(req.done))
        } else {
            0
        };
        rec.dx = self.s.layout.dx as u32;
        rec.du = self.s.du() as u32;
        rec.policy_id = req.policy_id;
        rec.horizon = self.s.horizon;
        rec.end = EpisodeEnd::AbortedStop as u32;
    }

    /// Ends the current attempt (if any) with `end`, publishing its record; the request goes on
    /// only after a complete episode.
    fn end_attempt(&mut self, end: EpisodeEnd) {
        if self.phase == Phase::Idle {
            return;
        }
        let Some(mut req) = self.req else {
            self.phase = Phase::Idle;
            return;
        };
        self.plan_in_use = 0;
        let rec = &mut *self.record;
        rec.end = end as u32;
        rec.steps = if self.phase == Phase::Run {
            self.step_t as u32
        } else {
            0
        };
        self.record_pending = true;
        self.next_episode_id += 1;
        self.counters.episodes += 1;
        req.done += 1;
        self.req = Some(req);
        self.progress = (req.request_id, req.done, req.n_episodes);
        self.phase = Phase::Idle;
        self.mode_changed = true;
        if end == EpisodeEnd::Complete && req.done < req.n_episodes {
            // The next attempt begins once this record is published (the buffer is reused).
            self.resume_next = true;
            for (h, q) in self.hold_q.iter_mut().zip(self.state.q.iter()) {
                *h = *q;
            }
        } else {
            self.req = None;
            self.enter_hold();
        }
    }

    /// Ends the attempt (if any) and the whole request, also between two episodes.
    fn abort_request(&mut self, end: EpisodeEnd) {
        self.end_attempt(end);
        if self.resume_next {
            self.resume_next = false;
            self.req = None;
            self.enter_hold();
        }
    }

    /// Counts deadline misses against the running episode (called by the loop after a tick).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn note_deadline_misses(&mut self, missed: u64) {
        if missed > 0 && self.phase == Phase::Run {
            self.record.deadline_misses = self
                .record
                .deadline_misses
                .saturating_add(missed.min(u64::from(u32::MAX)) as u32);
            self.record.safety_events |= SafetyEvent::DeadlineMiss as u32;
        }
    }

    /// One tick: takes the newest plant state (`None`: no fresh state this tick) and computes the
    /// command ([`Executor::command`]); a finished episode leaves its record pending.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn step(&mut self, now_ns: u64, fresh: Option<&PlantState>) {
        self.step_ready = false;
        if let Some(r) = self.plans.as_mut().and_then(|p| p.take_rejection()) {
            self.last_plan_reject = Some(r);
            self.mode_changed = true; // publish a status now
        }
        self.step_inner(now_ns, fresh);
        // The episode running, for the plan intake's validation: a planned episode's id and its
        // first step not yet started, else none (an episode that is not planned runs its policy
        // alone: every plan is refused as for another episode).
        let planned = self.req.is_some_and(|r| r.planned);
        let running = if self.phase == Phase::Run && planned {
            (self.record.episode_id, self.step_t as u32)
        } else {
            (0, 0)
        };
        if let Some(p) = self.plans.as_mut() {
            p.set_running(running.0, running.1);
        }
    }

    fn step_inner(&mut self, now_ns: u64, fresh: Option<&PlantState>) {
        self.counters.ticks += 1;
        if let Some(r) = self.slots.take_rejection() {
            self.last_reject = Some(LastReject::Policy {
                policy_id: r.policy_id,
                reason: r.reason,
            });
            self.mode_changed = true;
        }
        let n = self.s.n_joints;
        // A state for another joint count (a mis-configured plant) is ignored: the watchdog then
        // holds the plant.
        let fresh = match fresh {
            Some(st) if st.n_joints as usize != n => {
                self.counters.wrong_joint_count += 1;
                None
            }
            Some(st)
                if self.have_state
                    && st.seq <= self.state.seq
                    && st.stamp_ns <= self.state.stamp_ns =>
            {
                self.counters.repeated_states += 1;
                None
            }
            f => f,
        };
        self.fresh_tick = fresh.is_some();
        match fresh {
            Some(st) => {
                self.note_frozen(st);
                self.counters.fresh_states += 1;
                self.state = *st;
                self.have_state = true;
                self.since_fresh = 0;
                self.fresh_ns = now_ns;
            }
            // Counted on the clock, not per tick run: ticks skipped under load count too, so the
            // hold comes `stale_ticks` periods after the last state whatever the scheduler did.
            None if self.have_state => {
                let periods = now_ns.saturating_sub(self.fresh_ns) / self.s.wall_period_ns.max(1);
                self.since_fresh = u32::try_from(periods).unwrap_or(u32::MAX);
            }
            None => {}
        }
        self.command.stamp_ns = now_ns;
        self.command.state_seq = self.state.seq;
        if !self.have_state {
            self.command_plant_hold();
            return;
        }
        if self.mode == ControllerMode::Starting {
            self.enter_hold();
        }

        // NaN/Inf in the state: safe-stop.
        if fresh.is_some() && !self.state.is_finite() {
            if self.mode != ControllerMode::SafeStop {
                self.counters.non_finite_state += 1;
                self.event(SafetyEvent::NonFiniteState);
                self.abort_request(EpisodeEnd::AbortedNonFinite);
                self.set_mode(ControllerMode::SafeStop);
            }
            self.command_plant_hold();
            return;
        }

        // Frozen sensor: fresh states, values bit-identical, while the policy commands.
        if self.s.frozen_states > 0 && self.frozen_run >= self.s.frozen_states {
            self.frozen_run = 0;
            if self.mode != ControllerMode::SafeStop {
                self.counters.frozen_state += 1;
                self.event(SafetyEvent::FrozenState);
                self.abort_request(EpisodeEnd::AbortedFrozenState);
                self.set_mode(ControllerMode::SafeStop);
            }
            self.command_plant_hold();
            return;
        }

        // Stale-state watchdog.
        if self.since_fresh >= self.s.stale_ticks {
            if !self.stale {
                self.stale = true;
                self.counters.stale_state += 1;
                self.event(SafetyEvent::StaleState);
                self.abort_request(EpisodeEnd::AbortedStaleState);
                self.mode_changed = true;
            }
            self.command_plant_hold();
            return;
        }
        if self.stale {
            // Fresh again: hold where the arm is now.
            self.stale = false;
            self.mode_changed = true;
            if self.mode != ControllerMode::SafeStop {
                self.enter_hold();
            }
        }
        if self.mode == ControllerMode::SafeStop {
            self.command_plant_hold();
            return;
        }

        if matches!(self.phase, Phase::Reset | Phase::WaitPolicy | Phase::Run) {
            if StateFlags(self.state.flags).has(StateFlags::HOLD) {
                self.counters.plant_hold += 1;
                self.abort_request(EpisodeEnd::AbortedPlantHold);
            } else if fresh.is_some() {
                self.check_limits();
            }
        } else {
            self.breach = false;
        }
        // A reading beyond a limit is not acted on: the plant holds itself until one within the
        // limits arrives (the hold pose is then the last one within them, see `enter_hold`).
        let (pos, vel) = self.limit_breach();
        if pos || vel {
            self.command_plant_hold();
            return;
        }
        if fresh.is_some() {
            self.good_q = self.state.q;
            self.have_good = true;
        }

        if self.resume_next && !self.record_pending && self.phase == Phase::Idle {
            self.resume_next = false;
            self.begin_reset();
        }
        match self.phase {
            Phase::Idle => {
                let (kp, kd, r) = (self.s.hold_kp, self.s.hold_kd, self.hold_q);
                self.pd(&kp, &kd, &r);
            }
            Phase::Reset | Phase::WaitPolicy => self.reset_tick(),
            Phase::Run => {}
        }
        if self.phase == Phase::Run {
            if fresh.is_some() && StateFlags(self.state.flags).has(StateFlags::COMMAND_REJECTED) {
                self.record.plant_clamp_events = self.record.plant_clamp_events.saturating_add(1);
            }
            self.run_tick();
        }
        if self.mode != ControllerMode::SafeStop {
            self.finish_command();
        }
    }

    /// The frozen-sensor rule's count, before the fresh state `st` replaces the previous one:
    /// +1 when, during an episode's run and with a non-zero command in force (the last one sent),
    /// every channel of `st` — q, q̇ and, where measured, τ — is bit-identical to the previous
    /// fresh state's; otherwise back to 0. At rest (hold, reset, zero command) a real arm's
    /// quantised readings repeat, so nothing is counted there.
    fn note_frozen(&mut self, st: &PlantState) {
        let n = self.s.n_joints;
        let commanding = self.phase == Phase::Run
            && self.command.mode != CommandMode::Hold as u32
            && self.command.u.iter().take(n).any(|u| *u != 0.0);
        if !(commanding && self.have_state) {
            self.frozen_run = 0;
            return;
        }
        let same = |a: &[f64; MAX_JOINTS], b: &[f64; MAX_JOINTS]| {
            a.iter()
                .zip(b.iter())
                .take(n)
                .all(|(x, y)| x.to_bits() == y.to_bits())
        };
        let torque = StateFlags(st.flags).has(StateFlags::TORQUE_MEASURED);
        let frozen = same(&st.q, &self.state.q)
            && same(&st.qd, &self.state.qd)
            && (!torque || same(&st.tau, &self.state.tau));
        self.frozen_run = if frozen {
            self.frozen_run.saturating_add(1)
        } else {
            0
        };
    }

    fn command_plant_hold(&mut self) {
        self.command.mode = CommandMode::Hold as u32;
        self.command.u = [0.0; MAX_JOINTS];
        self.command.seq = self.command.seq.wrapping_add(1);
    }

    fn finish_command(&mut self) {
        self.command.mode = mode_of(self.s.command_mode);
        self.command.u = [0.0; MAX_JOINTS];
        for (c, u) in self
            .command
            .u
            .iter_mut()
            .zip(self.u.iter())
            .take(self.s.n_joints)
        {
            *c = *u;
        }
        self.command.seq = self.command.seq.wrapping_add(1);
    }

    /// Whether the current state is beyond a position limit, a velocity limit (margins included).
    fn limit_breach(&self) -> (bool, bool) {
        let s = &self.s;
        let mut pos = false;
        let mut vel = false;
        for j in 0..s.n_joints {
            let (Some(q), Some(qd), Some(lo), Some(hi), Some(vm)) = (
                self.state.q.get(j),
                self.state.qd.get(j),
                s.position_min.get(j),
                s.position_max.get(j),
                s.velocity_max.get(j),
            ) else {
                continue;
            };
            pos |= *q < lo + s.position_margin || *q > hi - s.position_margin;
            vel |= qd.abs() > vm - s.velocity_margin;
        }
        (pos, vel)
    }

    fn check_limits(&mut self) {
        let (pos, vel) = self.limit_breach();
        if (pos || vel) && !self.breach {
            self.breach = true;
            if pos {
                self.counters.position_limit += 1;
                self.record.limit_events += 1;
                self.event(SafetyEvent::PositionLimit);
            }
            if vel {
                self.counters.velocity_limit += 1;
                self.record.limit_events += 1;
                self.event(SafetyEvent::VelocityLimit);
            }
            self.abort_request(EpisodeEnd::AbortedLimit);
        } else if !(pos || vel) {
            self.breach = false;
        }
    }

    /// PD toward `r`: `u = kp (r − q) − kd q̇`, clamped.
    fn pd(&mut self, kp: &[f64; MAX_JOINTS], kd: &[f64; MAX_JOINTS], r: &[f64; MAX_JOINTS]) {
        let n = self.s.n_joints;
        for j in 0..n {
            let (Some(u), Some(kp), Some(kd), Some(r), Some(q), Some(qd)) = (
                self.u.get_mut(j),
                kp.get(j),
                kd.get(j),
                r.get(j),
                self.state.q.get(j),
                self.state.qd.get(j),
            ) else {
                continue;
            };
            *u = kp * (r - q) - kd * qd;
        }
        if self.clamp() {
            self.counters.clamped += 1;
        }
    }

    /// Clamps `u` to the command limits; returns whether anything was clamped.
    fn clamp(&mut self) -> bool {
        let mut any = false;
        for (u, m) in self
            .u
            .iter_mut()
            .zip(self.s.command_max.iter())
            .take(self.s.n_joints)
        {
            let c = u.clamp(-m, *m);
            any |= c != *u;
            *u = c;
        }
        any
    }

    fn reset_tick(&mut self) {
        let Some(req) = self.req else {
            self.enter_hold();
            return;
        };
        self.phase_ticks += 1;
        let n = self.s.n_joints;
        let step = self.s.reset.max_speed * self.s.period_ns as f64 * 1e-9;
        let mut settled = true;
        for j in 0..n {
            let (Some(r), Some(g), Some(q), Some(qd)) = (
                self.reset_ref.get_mut(j),
                req.reset_q.get(j),
                self.state.q.get(j),
                self.state.qd.get(j),
            ) else {
                continue;
            };
            *r += (g - *r).clamp(-step, step);
            settled &= (q - g).abs() < self.s.reset.settle_position
                && qd.abs() < self.s.reset.settle_velocity;
        }
        let (kp, kd, r) = (self.s.reset.kp, self.s.reset.kd, self.reset_ref);
        self.pd(&kp, &kd, &r);
        self.settle = if settled { self.settle + 1 } else { 0 };
        if self.phase == Phase::Reset {
            if self.settle >= self.s.reset.settle_ticks {
                // The policy is looked for from the next tick on, never on the tick that
                // settled: whether it is there is then known before that tick's step (the
                // learner gate, `waits_for_learner`), so in simulated time the tick the episode
                // begins on does not depend on when the policy arrived.
                self.phase = Phase::WaitPolicy;
                self.phase_ticks = 0;
                return;
            } else if self.phase_ticks > self.s.reset.timeout_ticks {
                self.reject_request(req.request_id, RequestRejected::ResetTimeout);
                self.end_attempt(EpisodeEnd::AbortedStop);
                return;
            }
        }
        if self.phase == Phase::WaitPolicy {
            // The episode boundary: the only place where the active policy changes.
            let want = (req.policy_id != 0).then_some(req.policy_id);
            let have = match want {
                Some(id) => self.slots.active_id() == id || self.slots.swap_to(Some(id)),
                None => {
                    self.slots.swap_to(None);
                    self.slots.active().is_some()
                }
            };
            if have {
                self.start_episode();
            } else if self.phase_ticks > self.s.policy_wait_ticks {
                self.reject_request(
                    req.request_id,
                    RequestRejected::PolicyUnavailable {
                        policy_id: req.policy_id,
                    },
                );
                self.end_attempt(EpisodeEnd::AbortedStop);
            }
        }
    }

    fn start_episode(&mut self) {
        let Some(p) = self.slots.active() else { return };
        self.horizon = p.steps();
        let id = p.policy_id;
        self.record.policy_id = id;
        self.record.horizon = self.horizon as u32;
        self.record.start_ns = self.command.stamp_ns;
        self.record.end = EpisodeEnd::Complete as u32;
        let seed = self.record.noise_seed;
        self.rng.reseed(seed);
        self.step_t = 0;
        self.tick_in_step = 0;
        self.plan_in_use = 0;
        self.plan_wait_off = false;
        self.plan_wait_released = 0;
        self.phase = Phase::Run;
        self.set_mode(ControllerMode::RunEpisode);
    }

    fn build_x(&mut self) {
        let n = self.s.n_joints;
        let l = self.s.layout;
        let mut k = 0;
        let mut put = |x: &mut [f64; MAX_DX], v: f64| {
            if let Some(e) = x.get_mut(k) {
                *e = v;
            }
            k += 1;
        };
        if l.joint_positions {
            for q in self.state.q.iter().take(n) {
                put(&mut self.x, *q);
            }
        }
        if l.joint_velocities {
            for qd in self.state.qd.iter().take(n) {
                put(&mut self.x, *qd);
            }
        }
        let chain = self.s.robot.as_ref().map(|r| &r.chain);
        if let (Some(chain), Some(data)) = (chain, self.chain_data.as_mut()) {
            if l.n_points > 0 {
                chain.calc(data, self.state.q.get(..n).unwrap_or(&[]));
            }
            let mut pos = [[0.0; 3]; crate::config::MAX_EE_POINTS];
            for (p, local) in pos.iter_mut().zip(l.points.iter()).take(l.n_points) {
                *p = chain.ee_point(data, *local);
                for v in p.iter() {
                    put(&mut self.x, *v);
                }
            }
            if l.ee_velocities {
                for p in pos.iter().take(l.n_points) {
                    let v =
                        chain.ee_point_velocity(data, *p, self.state.qd.get(..n).unwrap_or(&[]));
                    for c in v {
                        put(&mut self.x, c);
                    }
                }
            }
        }
    }

    fn run_tick(&mut self) {
        let new_states = self.counters.fresh_states.saturating_sub(self.step_fresh);
        let follow = self.s.state_per_step;
        if follow
            && self.step_t > 0
            && self.step_t < self.horizon
            && self.tick_in_step + 1 == self.s.ticks_per_step
            && new_states == 1
        {
            // The plant's next state is already here on the step's last tick: the step is taken
            // now, a tick early, so that after a late state the steps come back to the tick that
            // brings the state (see below).
            self.counters.steps_early += 1;
            self.tick_in_step = 0;
        }
        if self.tick_in_step == 0 {
            if self.step_t >= self.horizon {
                self.end_attempt(EpisodeEnd::Complete);
                // Hold until the next attempt begins (next tick) or for good.
                let (kp, kd, r) = (self.s.hold_kp, self.s.hold_kd, self.hold_q);
                self.pd(&kp, &kd, &r);
                return;
            }
            // With a plant that publishes once per policy step (`plant.state_per_step`: a
            // discrete-time plant, or a sensor at the policy's rate) the first step is taken on a
            // tick that brought a state, and a later one waits, a tick at a time, for a state
            // newer than the previous step's instead of reusing the old one; with the early step
            // above, the steps stay on the tick that brings the plant's state, so no state is
            // used twice and each command has nearly a whole step to reach the plant. A plant
            // that stops publishing is the stale-state watchdog's (it aborts the episode). Other
            // plants: a step every `ticks_per_step` ticks, on the newest state.
            let waiting = follow
                && if self.step_t == 0 {
                    !self.fresh_tick
                } else {
                    new_states == 0
                };
            if waiting {
                self.counters.step_waits += 1;
                return;
            }
            if self.policy_step().is_err() {
                return;
            }
            self.step_fresh = self.counters.fresh_states;
        }
        self.tick_in_step += 1;
        if self.tick_in_step >= self.s.ticks_per_step {
            self.tick_in_step = 0;
        }
    }

    /// One policy step: x, ε, u = π(x, ε), clamp, record. Err: a non-finite command (safe-stop).
    fn policy_step(&mut self) -> Result<(), ()> {
        self.build_x();
        let du = self.s.du();
        let noisy = self.req.is_some_and(|r| r.noisy);
        if noisy {
            self.rng
                .fill_normal(self.eps.get_mut(..du).unwrap_or(&mut []));
        } else {
            self.eps = [0.0; MAX_DU];
        }
        let t = self.step_t;
        let planned = self.req.is_some_and(|r| r.planned);
        // MPC: the newest ready plan is taken (two in one step: the second runs), and its row t
        // is used when it is for this episode and starts at or before t (a plan for a step
        // already passed runs from here); else the episode's policy's row t.
        if let Some(pl) = self.plans.as_mut()
            && pl.ready_id().is_some()
        {
            pl.swap_to(None);
        }
        let ep = self.record.episode_id;
        let plan = self.plans.as_ref().and_then(|pl| pl.active()).filter(|p| {
            planned && p.episode_id == ep && p.start_step as usize <= t && t < p.steps()
        });
        let (p, plan_id, plan_start): (&PolicyMsg, u64, Option<u32>) = match plan {
            Some(p) => (p, p.policy_id, Some(p.start_step)),
            None => match self.slots.active() {
                Some(p) => (p, 0, None),
                None => return Err(()),
            },
        };
        let out = compute_step(p, t, &self.x, &self.eps, &mut self.u, &self.s.command_max);
        if out == StepOutcome::NonFinite {
            self.counters.non_finite_command += 1;
            self.event(SafetyEvent::NonFiniteCommand);
            self.abort_request(EpisodeEnd::AbortedNonFinite);
            self.set_mode(ControllerMode::SafeStop);
            self.command_plant_hold();
            return Err(());
        }
        if out == StepOutcome::Clamped {
            self.counters.clamped += 1;
            self.record.clamp_events += 1;
            self.record.safety_events |= SafetyEvent::CommandClamped as u32;
        }
        record_row(
            &mut self.record,
            t,
            &self.x,
            &self.u,
            &self.eps,
            self.state.stamp_ns,
        );
        if let Some(d) = self.record.plan_id.get_mut(t) {
            *d = plan_id;
        }
        self.plan_in_use = plan_id;
        if plan_id != 0 && plan_id != self.last_applied_plan {
            self.last_applied_plan = plan_id;
            self.counters.plans_applied += 1;
            self.record.plans_applied = self.record.plans_applied.saturating_add(1);
        }
        if planned && t >= 1 && plan_start != Some(t as u32) {
            self.counters.plan_steps_late += 1;
        }
        self.fill_step_msg(t, plan_id, planned);
        self.counters.policy_steps += 1;
        self.step_t += 1;
        Ok(())
    }

    /// The step topic's message for step `t`, as recorded.
    fn fill_step_msg(&mut self, t: usize, plan_id: u64, planned: bool) {
        let rec = &*self.record;
        let m = &mut self.step_msg;
        m.token = self.s.token;
        m.episode_id = rec.episode_id;
        m.policy_id = rec.policy_id;
        m.plan_id = plan_id;
        m.request_id = rec.request_id;
        m.stamp_ns = self.state.stamp_ns;
        m.condition = rec.condition;
        m.step = t as u32;
        m.horizon = self.horizon as u32;
        m.dx = rec.dx;
        m.du = rec.du;
        m.planned = u32::from(planned);
        m.x = self.x;
        m.u = [0.0; MAX_DU];
        for (d, s) in m.u.iter_mut().zip(self.u.iter()).take(rec.du()) {
            *d = *s;
        }
        self.step_ready = true;
    }

    /// Fills a status message from the executor and the loop's timing.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn fill_status(&mut self, st: &mut StatusMsg, now_ns: u64, timing: &TickTiming) {
        self.status_seq += 1;
        st.token = self.s.token;
        st.seq = self.status_seq;
        st.stamp_ns = now_ns;
        st.ticks = self.counters.ticks;
        st.deadline_misses = timing.deadline_misses;
        st.max_consecutive_misses = timing.max_consecutive.min(u64::from(u32::MAX)) as u32;
        st.active_policy_id = self.slots.active_id();
        // Policy ids only increase (the intake refuses any other), so the highest id seen ready
        // or active is the last accepted one, even when a newer one superseded it unseen.
        self.max_accepted_policy = self
            .max_accepted_policy
            .max(st.active_policy_id)
            .max(self.slots.ready_id().unwrap_or(0));
        st.last_accepted_policy_id = self.max_accepted_policy;
        st.stop_request_id = self.stop_request_id;
        st.request_id = self.progress.0;
        st.episodes_total = self.counters.episodes;
        st.safety_events = self.counters.safety_events();
        st.last_safety_event = self.last_safety_event;
        st.mode = self.mode as u32;
        st.episodes_done = self.progress.1;
        st.episodes_requested = self.progress.2;
        st.policies_accepted = self.slots.accepted().min(u64::from(u32::MAX)) as u32;
        st.policies_rejected = self.slots.rejected().min(u64::from(u32::MAX)) as u32;
        let (id, (code, a, b)) = match self.last_reject {
            Some(LastReject::Policy { policy_id, reason }) => (policy_id, reason.to_wire()),
            Some(LastReject::Request { request_id, reason }) => (request_id, reason.to_wire()),
            None => (0, (0, 0, 0)),
        };
        st.last_reject_policy_id = id;
        st.last_reject_code = code;
        st.last_reject_a = a;
        st.last_reject_b = b;
        let sat = |v: u64| v.min(u64::from(u32::MAX)) as u32;
        st.active_plan_id = self.plan_in_use;
        st.plans_applied = self.counters.plans_applied;
        st.plan_steps_late = sat(self.counters.plan_steps_late);
        let (accepted, rejected) = self
            .plans
            .as_ref()
            .map_or((0, 0), |p| (p.accepted(), p.rejected()));
        st.plans_accepted = sat(accepted);
        st.plans_rejected = sat(rejected);
        let (id, (code, a, b)) = match self.last_plan_reject {
            Some(r) => (r.policy_id, r.reason.to_wire()),
            None => (0, (0, 0, 0)),
        };
        st.last_plan_reject_id = id;
        st.last_plan_reject_code = code;
        st.last_plan_reject_a = a;
        st.last_plan_reject_b = b;
    }
}

/// What [`compute_step`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepOutcome {
    /// The command is within the limits.
    Ok,
    /// At least one entry was clamped.
    Clamped,
    /// The command is not finite (nothing was clamped; do not send it).
    NonFinite,
}

/// The policy part of a tick: `u = K_t (x − x̂_t) + k_t + û_t + L_t ε` for the policy's dX, dU, then
/// the clamp to `±max` per entry.
///
/// # Real-time
/// Does not allocate, block, or panic.
#[inline]
pub fn compute_step(
    p: &shared_types::PolicyMsg,
    t: usize,
    x: &[f64; MAX_DX],
    eps: &[f64; MAX_DU],
    u: &mut [f64; MAX_JOINTS],
    max: &[f64; MAX_JOINTS],
) -> StepOutcome {
    let dx = (p.dx as usize).min(MAX_DX);
    let du = (p.du as usize).min(MAX_DU).min(MAX_JOINTS);
    let (Some(xs), Some(es), Some(us)) = (x.get(..dx), eps.get(..du), u.get_mut(..du)) else {
        return StepOutcome::NonFinite;
    };
    p.control(t, xs, es, us);
    if !us.iter().all(|v| v.is_finite()) {
        return StepOutcome::NonFinite;
    }
    let mut clamped = false;
    for (v, m) in us.iter_mut().zip(max.iter()) {
        let c = v.clamp(-m, *m);
        clamped |= c != *v;
        *v = c;
    }
    if clamped {
        StepOutcome::Clamped
    } else {
        StepOutcome::Ok
    }
}

/// Writes row `t` of an episode record: `x_t` (dX), `u_t` and `ε_t` (dU) and the state's stamp;
/// sets `steps = t + 1`. Out-of-range rows are ignored.
///
/// # Real-time
/// Does not allocate, block, or panic.
#[inline]
pub fn record_row(
    rec: &mut EpisodeRecord,
    t: usize,
    x: &[f64; MAX_DX],
    u: &[f64; MAX_JOINTS],
    eps: &[f64; MAX_DU],
    stamp_ns: u64,
) {
    let (dx, du) = (rec.dx(), rec.du());
    if let (Some(xr), Some(ur), Some(er), Some(sr)) = (
        rec.x.get_mut(t),
        rec.u.get_mut(t),
        rec.eps.get_mut(t),
        rec.stamp_ns.get_mut(t),
    ) {
        for (d, s) in xr.iter_mut().zip(x.iter()).take(dx) {
            *d = *s;
        }
        for (d, s) in ur.iter_mut().zip(u.iter()).take(du) {
            *d = *s;
        }
        for (d, s) in er.iter_mut().zip(eps.iter()).take(du) {
            *d = *s;
        }
        *sr = stamp_ns;
        rec.steps = (t + 1) as u32;
    }
}
