//! The episode record the controller sends back to the learner.

use crate::{MAX_DU, MAX_DX, MAX_T};

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum EpisodeEnd {
    /// All `horizon` steps ran.
    Complete = 0,
    /// Aborted: a joint position or velocity limit (with margin) was breached; the arm holds.
    AbortedLimit = 1,
    /// Aborted: no fresh plant state for the configured number of ticks.
    AbortedStaleState = 2,
    /// Aborted: NaN/Inf in the state or the computed command; safe-stop.
    AbortedNonFinite = 3,
    /// Aborted on request (stop) or shutdown.
    AbortedStop = 4,
    /// Aborted: the plant reported its own hold (its watchdog fired).
    AbortedPlantHold = 5,
    /// Aborted: a frozen sensor (fresh states, every channel bit-identical for the configured
    /// number of states while a non-zero command acts); safe-stop.
    AbortedFrozenState = 6,
}

impl EpisodeEnd {
    /// Decodes a wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Complete,
            1 => Self::AbortedLimit,
            2 => Self::AbortedStaleState,
            3 => Self::AbortedNonFinite,
            4 => Self::AbortedStop,
            5 => Self::AbortedPlantHold,
            6 => Self::AbortedFrozenState,
            _ => return None,
        })
    }
}

/// Kinds of safety event, as bits of [`EpisodeRecord::safety_events`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum SafetyEvent {
    /// A command was clamped to the torque (or velocity) limit.
    CommandClamped = 1 << 0,
    /// A joint position limit (with margin) was breached.
    PositionLimit = 1 << 1,
    /// A joint velocity limit (with margin) was breached.
    VelocityLimit = 1 << 2,
    /// The plant state went stale.
    StaleState = 1 << 3,
    /// NaN/Inf in the state.
    NonFiniteState = 1 << 4,
    /// NaN/Inf in the computed command.
    NonFiniteCommand = 1 << 5,
    /// A deadline was missed.
    DeadlineMiss = 1 << 6,
    /// The sensor froze: fresh states whose every channel stayed bit-identical.
    FrozenState = 1 << 7,
}

/// One recorded episode: `x_t`, `u_t`, `ε_t` and timestamps per policy step.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct EpisodeRecord {
    /// The run's trust token (the controller's `run.token`): the learner drops a record without
    /// it (cross-talk from another run, a misconfigured or stray process). Not stored in the
    /// dataset.
    pub token: u64,
    /// Episode id, unique and increasing over the controller's life (and continued across
    /// restarts from the configured start id).
    pub episode_id: u64,
    /// The id of the policy that ran (0: the built-in hold / initial controller).
    pub policy_id: u64,
    /// The control request this episode answers.
    pub request_id: u64,
    /// Start of the episode [ns], controller's monotonic clock.
    pub start_ns: u64,
    /// The noise seed used (ε is reproducible from it).
    pub noise_seed: u64,
    /// The condition.
    pub condition: u32,
    /// The policy horizon `T` [steps].
    pub horizon: u32,
    /// Steps actually recorded (`horizon` when complete).
    pub steps: u32,
    /// State dimension `dX`.
    pub dx: u32,
    /// Action dimension `dU`.
    pub du: u32,
    /// An [`EpisodeEnd`] as `u32`.
    pub end: u32,
    /// Ticks during the episode that missed their deadline.
    pub deadline_misses: u32,
    /// Bits of [`SafetyEvent`] seen during the episode.
    pub safety_events: u32,
    /// Policy steps whose command, as the policy computed it (before the clamp), exceeded the
    /// command (torque or velocity) limit of at least one joint; the recorded `u` is clamped.
    pub clamp_events: u32,
    /// Fresh plant states during the episode that carried the plant's own `COMMAND_REJECTED`
    /// flag (it refused or clamped a command): the plant's count, as seen over the link. Not
    /// stored in the dataset.
    pub plant_clamp_events: u32,
    /// Plans (MPC) that produced at least one step's action in the episode.
    pub plans_applied: u32,
    /// Limit breaches (position or velocity) during the episode.
    pub limit_events: u32,
    /// `x_t` per step, dX (state units).
    pub x: [[f64; MAX_DX]; MAX_T],
    /// `u_t` per step as commanded after clamping, dU (action unit).
    pub u: [[f64; MAX_DU]; MAX_T],
    /// `ε_t` per step, dU (unitless, standard normal).
    pub eps: [[f64; MAX_DU]; MAX_T],
    /// Time of the state `x_t` [ns], plant's clock.
    pub stamp_ns: [u64; MAX_T],
    /// Which policy produced `u_t`: 0 = the episode's policy (`policy_id`), otherwise the id of
    /// the plan (MPC) whose gains ran at step `t`.
    pub plan_id: [u64; MAX_T],
}

impl EpisodeRecord {
    /// Steps clamped to [`MAX_T`].
    pub fn steps(&self) -> usize {
        (self.steps as usize).min(MAX_T)
    }
    /// dX clamped to [`MAX_DX`].
    pub fn dx(&self) -> usize {
        (self.dx as usize).min(MAX_DX)
    }
    /// dU clamped to [`MAX_DU`].
    pub fn du(&self) -> usize {
        (self.du as usize).min(MAX_DU)
    }
    /// Whether the episode ran to the end with no safety event that makes its data untrustworthy
    /// (clamps and deadline misses alone do not).
    pub fn is_clean(&self) -> bool {
        let bad = SafetyEvent::PositionLimit as u32
            | SafetyEvent::VelocityLimit as u32
            | SafetyEvent::StaleState as u32
            | SafetyEvent::NonFiniteState as u32
            | SafetyEvent::NonFiniteCommand as u32
            | SafetyEvent::FrozenState as u32;
        self.end == EpisodeEnd::Complete as u32
            && self.safety_events & bad == 0
            && self.steps == self.horizon
    }
    /// Clears the header and the counters (arrays are left as they are; only `steps` rows count).
    pub fn clear_header(&mut self) {
        self.token = 0;
        self.plant_clamp_events = 0;
        self.plans_applied = 0;
        self.episode_id = 0;
        self.policy_id = 0;
        self.request_id = 0;
        self.start_ns = 0;
        self.noise_seed = 0;
        self.condition = 0;
        self.horizon = 0;
        self.steps = 0;
        self.dx = 0;
        self.du = 0;
        self.end = EpisodeEnd::Complete as u32;
        self.deadline_misses = 0;
        self.safety_events = 0;
        self.clamp_events = 0;
        self.limit_events = 0;
    }
}
