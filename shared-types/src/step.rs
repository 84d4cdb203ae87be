//! The step message: what the controller took at one policy step of an episode, published on
//! `<prefix>/controller/step` for MPC (its "state in") and the simulated plant's disturbances.

use crate::{MAX_DU, MAX_DX};

/// One policy step of an episode, as the executor took it: the state `x_t` it built and the
/// action `u_t` it commanded (after clamping). Published by controller-rt's tick after every
/// policy step of every episode (allocation-free, like the command). 384 bytes, 8-byte aligned.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct StepMsg {
    /// The run's trust token (a planner drops a step without it).
    pub token: u64,
    /// The controller's episode id (what a plan for this episode carries in `episode_id`).
    pub episode_id: u64,
    /// The episode's policy.
    pub policy_id: u64,
    /// The plan whose gains produced `u` (0: the episode's policy).
    pub plan_id: u64,
    /// The request the episode belongs to.
    pub request_id: u64,
    /// The stamp of the plant state `x` was built from [ns], plant's clock.
    pub stamp_ns: u64,
    /// The episode's condition.
    pub condition: u32,
    /// The step taken, 0-based: `x` is `x_step`, `u` is `u_step`.
    pub step: u32,
    /// The episode's horizon [steps].
    pub horizon: u32,
    /// Entries used in `x`.
    pub dx: u32,
    /// Entries used in `u`.
    pub du: u32,
    /// 1: the request asks for plans (`ControlRequest::planned`); 0: the policy alone.
    pub planned: u32,
    /// `x_t` (state units).
    pub x: [f64; MAX_DX],
    /// `u_t` as commanded after clamping (action units).
    pub u: [f64; MAX_DU],
}

impl StepMsg {
    /// An all-zero message.
    pub const ZERO: StepMsg = StepMsg {
        token: 0,
        episode_id: 0,
        policy_id: 0,
        plan_id: 0,
        request_id: 0,
        stamp_ns: 0,
        condition: 0,
        step: 0,
        horizon: 0,
        dx: 0,
        du: 0,
        planned: 0,
        x: [0.0; MAX_DX],
        u: [0.0; MAX_DU],
    };

    /// `x_t`, its used entries.
    pub fn x(&self) -> &[f64] {
        self.x.get(..(self.dx as usize).min(MAX_DX)).unwrap_or(&[])
    }

    /// `u_t`, its used entries.
    pub fn u(&self) -> &[f64] {
        self.u.get(..(self.du as usize).min(MAX_DU)).unwrap_or(&[])
    }
}
