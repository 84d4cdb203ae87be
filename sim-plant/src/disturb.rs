//! The disturbances of a simulated plant ([`AdminOp::Impulse`], [`AdminOp::Payload`]), without
//! the link: `sim-plant serve` and the Kinova stand-in library apply the same rules through this
//! type. The semantics are [`shared_types::AdminOp`]'s; `sim-plant serve`'s module docs say when
//! an impulse starts relative to the step message, in plant periods.

use shared_types::{AdminMsg, AdminOp, AdminStatus, MAX_JOINTS, StepMsg};

use crate::plant::Plant;
use crate::runner::PlantRunner;

/// The largest impulse torque entry accepted [N·m or N].
pub const MAX_IMPULSE_TORQUE: f64 = 1000.0;
/// The largest payload accepted \[kg\].
pub const MAX_PAYLOAD_KG: f64 = 20.0;
/// The largest payload offset from the end effector accepted, per axis \[m\].
pub const MAX_PAYLOAD_OFFSET_M: f64 = 2.0;

/// An armed [`AdminOp::Impulse`].
#[derive(Debug, Clone, Copy)]
struct ArmedImpulse {
    /// The policy step whose message starts it.
    step: u32,
    duration_s: f64,
    tau: [f64; MAX_JOINTS],
    /// Episodes it still applies to (0: every one).
    episodes_left: u32,
    /// The episode it last started in (once per episode).
    last_episode: Option<u64>,
}

/// The armed impulse of a plant (the impulse in progress and the payload live in its
/// [`PlantRunner`]).
#[derive(Debug, Clone, Default)]
pub struct Disturbances {
    impulse: Option<ArmedImpulse>,
}

impl Disturbances {
    /// Nothing armed.
    pub fn new() -> Self {
        Self::default()
    }

    /// Applies an [`AdminOp::Impulse`] (arms it, replacing one armed) or an [`AdminOp::Payload`]
    /// (on `runner`'s plant from its next physics step) request; `None` for every other op.
    /// `BadValue`: a duration outside (0, 1] s, `n_joints` other than the plant's, a torque
    /// entry not finite or beyond its joint's effort limit (or [`MAX_IMPULSE_TORQUE`]), a mass
    /// outside
    /// [0, [`MAX_PAYLOAD_KG`]], an offset entry not finite or beyond [`MAX_PAYLOAD_OFFSET_M`],
    /// or a plant whose actuator sets velocities (the Box2D worlds' published modes).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn apply(&mut self, m: &AdminMsg, runner: &mut PlantRunner) -> Option<AdminStatus> {
        let n = runner.simulator().plant().nq().min(MAX_JOINTS);
        let velocity_servo = runner.simulator().plant().discrete_period().is_some();
        Some(match AdminOp::from_u32(m.op)? {
            AdminOp::Impulse => {
                let tau = &m.q[..n];
                // A push beyond the joint's own effort limit is off the scale this plant
                // models (and drives the light wrist of a Jaco 2 to a diverging integration).
                let effort = &runner.simulator().plant().limits().effort;
                let within = |j: usize, t: f64| {
                    let e = effort.get(j).copied().filter(|e| e.is_finite() && *e > 0.0);
                    t.is_finite()
                        && t.abs() <= e.unwrap_or(MAX_IMPULSE_TORQUE).min(MAX_IMPULSE_TORQUE)
                };
                if !(m.value > 0.0 && m.value <= 1.0)
                    || m.n_joints as usize != n
                    || tau.iter().enumerate().any(|(j, t)| !within(j, *t))
                    || velocity_servo
                {
                    return Some(AdminStatus::BadValue);
                }
                let mut armed = ArmedImpulse {
                    step: m.count,
                    duration_s: m.value,
                    tau: [0.0; MAX_JOINTS],
                    episodes_left: m.joint,
                    last_episode: None,
                };
                armed.tau[..n].copy_from_slice(tau);
                self.impulse = Some(armed);
                AdminStatus::Applied
            }
            AdminOp::Payload => {
                let offset = [m.q[0], m.q[1], m.q[2]];
                // A velocity-servo plant has no payload; refused before asking it (its error
                // allocates a message, and this runs in the plant's loop).
                if velocity_servo
                    || !(0.0..=MAX_PAYLOAD_KG).contains(&m.value)
                    || offset
                        .iter()
                        .any(|v| !(v.is_finite() && v.abs() <= MAX_PAYLOAD_OFFSET_M))
                    || runner.set_payload(m.value, offset).is_err()
                {
                    return Some(AdminStatus::BadValue);
                }
                AdminStatus::Applied
            }
            _ => return None,
        })
    }

    /// Disarms the impulse (`Reset`, `ClearFaults`); `stop` also ends one in progress
    /// (`ClearFaults`: `Reset` does it by resetting the runner).
    pub fn disarm(&mut self, runner: &mut PlantRunner, stop: bool) {
        self.impulse = None;
        if stop {
            runner.stop_impulse();
        }
    }

    /// Reads one step message (at the start of a plant period, after the admin requests): the
    /// armed impulse starts on `runner` with this period's physics when the message reports
    /// its step (exactly) of an episode it has not started in. Returns whether it started.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn on_step(&mut self, s: &StepMsg, runner: &mut PlantRunner) -> bool {
        let Some(a) = self.impulse.as_mut() else {
            return false;
        };
        if s.step != a.step || a.last_episode == Some(s.episode_id) {
            return false;
        }
        a.last_episode = Some(s.episode_id);
        let armed = *a;
        match armed.episodes_left {
            0 => {}
            1 => self.impulse = None,
            k => a.episodes_left = k - 1,
        }
        let n = runner.simulator().plant().nq().min(MAX_JOINTS);
        // Checked when armed (lengths, values, the plant's mode): it does not fail here.
        runner
            .start_impulse(&armed.tau[..n], armed.duration_s)
            .is_ok()
    }

    /// Whether an impulse is armed (not yet started in the episodes it applies to).
    pub fn armed(&self) -> bool {
        self.impulse.is_some()
    }
}
