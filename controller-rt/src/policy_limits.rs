//! What a policy must satisfy, from the configuration and the robot model
//! ([`crate::config::Settings::policy_limits`]).
//!
//! Beside the shape, dt, horizon and gain checks, a policy's operating point x̂, its mean command
//! at the nominal state `k + û`, and its noise factor L are bounded (issue 21, item 1):
//!
//! - **x̂** per state component, with a margin:
//!   - joint position with finite limits: `[min − w/10, max + w/10]`, `w = max − min`;
//!     a continuous (unlimited) joint: `±`[`CONTINUOUS_POSITION_BOUND`];
//!   - joint velocity: `±1.5 · velocity_max`;
//!   - end-effector point coordinate: `±1.1 · R`, `R` the robot's reach (the sum of the joint
//!     origins' distances, the end-effector frame's offset and the point's, plus each prismatic
//!     joint's largest travel);
//!   - end-effector point velocity: `±1.1 · (R · Σ_revolute velocity_max + Σ_prismatic
//!     velocity_max)`.
//!
//!   The learned Jaco 2 policies of the demo (seed 0, 15 iterations) keep x̂ well inside: joint 2
//!   2.93–3.10 rad (limits 0.82–5.46), joint 3 0.73–1.00 (0.33–5.95), joint velocities ≤ 0.26 rad/s
//!   (limit 0.63), the point within 0.51 m of the base; the point-mass policies' velocity x̂
//!   reaches 49.8 m/s (limit 60).
//! - **k + û** per joint: `≤ 1.1 · command_max` (and `≤ max_feedforward`, as before): a nominal
//!   command beyond the limit is clamped on every tick anyway; the learned point-mass policies
//!   sit exactly on their limit (50 m/s: a velocity command), the Jaco's at ≤ 0.25 N·m (gravity is compensated).
//! - **L** every entry `≤ policy.max_noise` [command unit]; default a quarter of the smallest
//!   `command_max` (Jaco 2: 5 N·m; arm2d: 2.5 rad/s, point mass: 12.5 m/s, both velocity commands).
//!   Measured largest entries of the learned policies: Jaco 2 0.102 N·m (init_var 0.01), arm2d
//!   0.316 rad/s (0.1), point mass 2.24 m/s (5.0).

use robot_model::JointKind;
use shared_types::{MAX_DU, MAX_DX, PolicyLimits};

use crate::config::Settings;

/// The bound on x̂ of an unlimited joint's position [rad or m]: 16 turns, far beyond where a
/// continuous joint's reported angle gets in an episode, and small enough that `K·x̂` stays a
/// bounded number.
pub const CONTINUOUS_POSITION_BOUND: f64 = 100.0;
/// Margin on the joint position range, as a fraction of its width.
pub const POSITION_MARGIN_FRACTION: f64 = 0.1;
/// x̂ velocities up to this multiple of the velocity limit.
pub const VELOCITY_FACTOR: f64 = 1.5;
/// End-effector x̂ up to this multiple of the reach (and of the reach's speed).
pub const WORKSPACE_FACTOR: f64 = 1.1;
/// `k + û` up to this multiple of the command limit.
pub const MEAN_COMMAND_FACTOR: f64 = 1.1;

impl Settings {
    /// What a policy must satisfy.
    ///
    /// The state range of x̂, the per-joint bound on `k + û` and the noise bound come from
    /// [`crate::policy_limits`].
    pub fn policy_limits(&self) -> PolicyLimits {
        policy_limits(self)
    }
}

/// The limits for `s` (see the module documentation).
fn policy_limits(s: &Settings) -> PolicyLimits {
    let n = s.n_joints.min(MAX_DU);
    let mut x_hat_min = [f64::NEG_INFINITY; MAX_DX];
    let mut x_hat_max = [f64::INFINITY; MAX_DX];
    let mut k = 0;
    let mut put = |k: &mut usize, lo: f64, hi: f64| {
        if let (Some(a), Some(b)) = (x_hat_min.get_mut(*k), x_hat_max.get_mut(*k)) {
            *a = lo;
            *b = hi;
        }
        *k += 1;
    };
    if s.layout.joint_positions {
        for j in 0..n {
            let (lo, hi) = (s.position_min[j], s.position_max[j]);
            if lo.is_finite() && hi.is_finite() {
                let m = POSITION_MARGIN_FRACTION * (hi - lo);
                put(&mut k, lo - m, hi + m);
            } else {
                put(
                    &mut k,
                    if lo.is_finite() {
                        lo - POSITION_MARGIN_FRACTION * CONTINUOUS_POSITION_BOUND
                    } else {
                        -CONTINUOUS_POSITION_BOUND
                    },
                    if hi.is_finite() {
                        hi + POSITION_MARGIN_FRACTION * CONTINUOUS_POSITION_BOUND
                    } else {
                        CONTINUOUS_POSITION_BOUND
                    },
                );
            }
        }
    }
    if s.layout.joint_velocities {
        for j in 0..n {
            let v = VELOCITY_FACTOR * s.velocity_max[j];
            put(&mut k, -v, v);
        }
    }
    let np = s.layout.n_points;
    if np > 0 {
        let (reach, speed) = reach_and_speed(s);
        for p in &s.layout.points[..np.min(s.layout.points.len())] {
            let r = WORKSPACE_FACTOR * (reach + norm(p));
            for _ in 0..3 {
                put(&mut k, -r, r);
            }
        }
        if s.layout.ee_velocities {
            for p in &s.layout.points[..np.min(s.layout.points.len())] {
                let v = WORKSPACE_FACTOR * (speed.0 * (reach + norm(p)) + speed.1);
                for _ in 0..3 {
                    put(&mut k, -v, v);
                }
            }
        }
    }
    let mut mean_command_max = [f64::INFINITY; MAX_DU];
    for (m, c) in mean_command_max.iter_mut().zip(&s.command_max[..n]) {
        *m = MEAN_COMMAND_FACTOR * c;
    }
    PolicyLimits {
        token: s.token,
        dx: s.layout.dx as u32,
        du: s.du() as u32,
        horizon: Some(s.horizon),
        dt_ns: Some(s.policy_dt_ns()),
        max_feedback: s.max_feedback,
        max_feedforward: s.max_feedforward,
        x_hat_min,
        x_hat_max,
        mean_command_max,
        max_noise: s.max_noise,
    }
}

fn norm(p: &[f64; 3]) -> f64 {
    (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
}

/// The robot's reach from its base to the end-effector frame [m] (without the state's points),
/// and (Σ revolute velocity limits [rad/s], Σ prismatic velocity limits [m/s]); infinite without
/// a robot model.
fn reach_and_speed(s: &Settings) -> (f64, (f64, f64)) {
    let Some(robot) = &s.robot else {
        return (f64::INFINITY, (f64::INFINITY, f64::INFINITY));
    };
    let mut reach = robot.chain.end_effector().1.translation.norm();
    let (mut w, mut v) = (0.0, 0.0);
    for (j, joint) in robot.chain.joints().iter().enumerate() {
        reach += joint.origin.translation.norm();
        let vmax = s
            .velocity_max
            .get(j)
            .copied()
            .unwrap_or(joint.velocity_limit);
        match joint.kind {
            JointKind::Prismatic => {
                reach += joint
                    .position_limit
                    .map_or(f64::INFINITY, |[lo, hi]| lo.abs().max(hi.abs()));
                v += vmax;
            }
            JointKind::Revolute | JointKind::Continuous => w += vmax,
        }
    }
    (reach, (w, v))
}
