//! Control requests (learner → controller) and status (controller → learner).

use crate::MAX_JOINTS;

/// What a [`ControlRequest`] asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// Run `n_episodes` episodes of `condition` with policy `policy_id`.
    RunEpisodes = 1,
    /// Abort what runs and hold.
    Stop = 2,
}

impl ControlKind {
    /// Decodes a wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            1 => Some(Self::RunEpisodes),
            2 => Some(Self::Stop),
            _ => None,
        }
    }
}

/// A request from the learner to the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct ControlRequest {
    /// The run's trust token.
    pub token: u64,
    /// Request id, strictly increasing; episode records and status name it.
    pub request_id: u64,
    /// The policy to run (must be installed, or arrive before the episode starts).
    pub policy_id: u64,
    /// Seed of the exploration noise of the first episode (episode i uses `noise_seed + i`).
    pub noise_seed: u64,
    /// A [`ControlKind`] as `u32`.
    pub kind: u32,
    /// The condition.
    pub condition: u32,
    /// How many episodes.
    pub n_episodes: u32,
    /// 1: draw exploration noise ε; 0: noise-free (ε = 0).
    pub noisy: u32,
    /// Joints used in `reset_q`.
    pub n_joints: u32,
    /// 1: MPC re-plans this request's episodes (the controller publishes each step on
    /// `<prefix>/controller/step` and, on simulated time, waits at each step from the second
    /// for the plan of that step); 0: the policy alone.
    pub planned: u32,
    /// The pose to reset to before each episode [rad].
    pub reset_q: [f64; MAX_JOINTS],
}

/// The controller's mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControllerMode {
    /// Waiting for the first plant state.
    Starting = 0,
    /// Holding the current pose (PD, gravity-compensated where the model allows).
    Hold = 1,
    /// Moving to the condition's initial pose.
    Reset = 2,
    /// Running an episode.
    RunEpisode = 3,
    /// Safe-stop after a fault (NaN/Inf): zero-velocity hold until told otherwise.
    SafeStop = 4,
}

impl ControllerMode {
    /// Decodes a wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Starting,
            1 => Self::Hold,
            2 => Self::Reset,
            3 => Self::RunEpisode,
            4 => Self::SafeStop,
            _ => return None,
        })
    }
}

/// A rejected policy as carried in [`StatusMsg`]: decode with
/// [`crate::PolicyRejected::from_wire`]`(code, a, b)`.
pub type RejectWire = (u32, u64, u64);

/// The controller's heartbeat and counters, published at a fixed rate and on every mode change.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct StatusMsg {
    /// The run's trust token (the controller's `run.token`): the learner drops a status without
    /// it (cross-talk from another run, a misconfigured or stray process).
    pub token: u64,
    /// Sequence number, +1 per status.
    pub seq: u64,
    /// Time [ns], controller's monotonic clock.
    pub stamp_ns: u64,
    /// Ticks since start.
    pub ticks: u64,
    /// Ticks that missed their deadline.
    pub deadline_misses: u64,
    /// The id of the installed (active) policy (0: none).
    pub active_policy_id: u64,
    /// The request in progress (or the last one).
    pub request_id: u64,
    /// Episodes published since start.
    pub episodes_total: u64,
    /// Safety events since start.
    pub safety_events: u64,
    /// The policy id of the last rejected policy.
    pub last_reject_policy_id: u64,
    /// Detail `a` of the last rejection.
    pub last_reject_a: u64,
    /// Detail `b` of the last rejection.
    pub last_reject_b: u64,
    /// The highest policy id the controller accepted (ready or active; 0: none). A learner that
    /// starts or resumes takes its next policy id above it (a ready policy it published before a
    /// crash would otherwise be republished with a taken id).
    pub last_accepted_policy_id: u64,
    /// The id of the last accepted `Stop` request (0: none); `request_id` names the last accepted
    /// `RunEpisodes` request. A learner takes its next request id above both.
    pub stop_request_id: u64,
    /// A [`ControllerMode`] as `u32`.
    pub mode: u32,
    /// Episodes of the current request done.
    pub episodes_done: u32,
    /// Episodes of the current request asked for.
    pub episodes_requested: u32,
    /// Policies accepted since start.
    pub policies_accepted: u32,
    /// Policies rejected since start.
    pub policies_rejected: u32,
    /// Code of the last rejection (0: none).
    pub last_reject_code: u32,
    /// Longest run of consecutive deadline misses.
    pub max_consecutive_misses: u32,
    /// Bits of the last safety event kind ([`crate::SafetyEvent`]).
    pub last_safety_event: u32,
    /// The plan in use, from the plan service (0: none, or the episode's policy).
    pub active_plan_id: u64,
    /// Plans applied (used for at least one step) since start.
    pub plans_applied: u64,
    /// The id of the last rejected plan (plans have ids of their own; see `last_reject_*` for
    /// policies and requests).
    pub last_plan_reject_id: u64,
    /// Detail `a` of the last plan rejection.
    pub last_plan_reject_a: u64,
    /// Detail `b` of the last plan rejection.
    pub last_plan_reject_b: u64,
    /// Plans accepted since start.
    pub plans_accepted: u32,
    /// Plans rejected since start.
    pub plans_rejected: u32,
    /// Code of the last plan rejection ([`crate::PolicyRejected::code`]; 0: none).
    pub last_plan_reject_code: u32,
    /// Steps of planned episodes (from the second) taken before their plan had arrived: they
    /// ran on the gains in force (on simulated time, waits for a plan that timed out).
    pub plan_steps_late: u32,
}

impl StatusMsg {
    /// The last plan rejection, decoded.
    pub fn last_plan_reject(&self) -> Option<crate::PolicyRejected> {
        crate::PolicyRejected::from_wire(
            self.last_plan_reject_code,
            self.last_plan_reject_a,
            self.last_plan_reject_b,
        )
    }

    /// The last rejection, decoded.
    pub fn last_reject(&self) -> Option<crate::PolicyRejected> {
        crate::PolicyRejected::from_wire(
            self.last_reject_code,
            self.last_reject_a,
            self.last_reject_b,
        )
    }
}
