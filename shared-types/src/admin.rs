//! The simulation-only admin service (`<prefix>/admin`): tests reset a simulated plant and inject
//! faults into its states. A hardware bridge does not speak it.
//!
//! One payload, [`AdminMsg`], travels both ways on one topic: a test publishes a request
//! (`status` = [`AdminStatus::Request`]); the plant answers every request with an ack, the same
//! message with `status` set to the outcome and `state_seq` set. Each side ignores the other
//! direction (a subscriber also receives its own node's messages).

use crate::MAX_JOINTS;

/// What an [`AdminMsg`] asks the plant to do. Faults last `count` states (at least 1) and set
/// `StateFlags::FAULT_INJECTED` on every state they touch; faults of different kinds may overlap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum AdminOp {
    /// Put the plant at `q`, `qd` (`n_joints` entries), clear every fault, and hold there until
    /// the next fresh command (as at start-up).
    Reset = 1,
    /// Do not publish the next `count` states; their sequence numbers are used up, so the
    /// receiver sees a gap of `count` (the first state after the gap is flagged).
    DropStates = 2,
    /// Publish the next `count` states `value` ms late (their `stamp_ns` stays the measurement
    /// time; order is kept).
    DelayStates = 3,
    /// Report NaN as position and velocity of `joint` for `count` states.
    NanJoint = 4,
    /// Report the last good position and velocity again for `count` states (a frozen encoder);
    /// `seq` and `stamp_ns` advance as usual.
    FreezeSensor = 5,
    /// Publish the last state again, byte for byte but flagged (same `seq`, same `stamp_ns`),
    /// in place of the next `count` states (a hung bridge re-sending its buffer); the next new
    /// state continues the sequence with no gap.
    RepeatState = 6,
    /// Report `joint` `value` beyond its upper position limit (`value` > 0 [rad or m]) for
    /// `count` states; refused for a joint without limits.
    BeyondLimit = 7,
    /// Add `value` [rad/s or m/s] to the reported velocity of `joint` for `count` states.
    VelocitySpike = 8,
    /// End every fault now (and disarm an armed [`AdminOp::Impulse`]; a payload stays).
    ClearFaults = 9,
    /// Arm an external torque impulse: from the plant period that reads the controller's report
    /// of policy step `count` (exactly) of an episode (its step service,
    /// `<prefix>/controller/step`, read at each period start), add `q[j]` [N·m, or N for a
    /// prismatic joint; |`q[j]`| ≤ the joint's effort limit and ≤ 1000] to joint `j`'s applied torque (`n_joints` entries, the
    /// plant's joint count) for `value` seconds (0 < `value` ≤ 1; whole physics steps), at most
    /// once per episode. `joint` = how many episodes it applies to (1: once; 0: every episode
    /// until `ClearFaults` or `Reset`). The plant's physics only: the torque is not reported in
    /// the state. Re-arming replaces it. Simulation only; refused by plants whose actuator sets
    /// velocities (the Box2D worlds' published modes).
    Impulse = 10,
    /// Attach a point mass of `value` kg (0 ≤ `value` ≤ 20; 0 removes it) at `q[0..3]` [m, each
    /// |·| ≤ 2] in the end-effector frame, from the next period until changed (`Reset` keeps
    /// it). Simulation only; refused like [`AdminOp::Impulse`].
    Payload = 11,
}

impl AdminOp {
    /// Decodes a wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::Reset,
            2 => Self::DropStates,
            3 => Self::DelayStates,
            4 => Self::NanJoint,
            5 => Self::FreezeSensor,
            6 => Self::RepeatState,
            7 => Self::BeyondLimit,
            8 => Self::VelocitySpike,
            9 => Self::ClearFaults,
            10 => Self::Impulse,
            11 => Self::Payload,
            _ => return None,
        })
    }
}

/// Direction and outcome of an [`AdminMsg`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum AdminStatus {
    /// A request (test → plant).
    Request = 0,
    /// Ack: applied; the op affects states from `state_seq` on.
    Applied = 1,
    /// Ack: refused, `op` is not an [`AdminOp`].
    UnknownOp = 2,
    /// Ack: refused, `joint` is not below the plant's joint count.
    BadJoint = 3,
    /// Ack: refused, `count`, `value`, `n_joints`, `q` or `qd` is out of range or not finite.
    BadValue = 4,
    /// Ack: refused, the joint has no position limit ([`AdminOp::BeyondLimit`]).
    NoLimit = 5,
}

impl AdminStatus {
    /// Decodes a wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Request,
            1 => Self::Applied,
            2 => Self::UnknownOp,
            3 => Self::BadJoint,
            4 => Self::BadValue,
            5 => Self::NoLimit,
            _ => return None,
        })
    }
}

/// A request to, or an ack from, a simulated plant's admin service. 176 bytes, 8-byte aligned.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct AdminMsg {
    /// Request id chosen by the sender; the ack echoes it.
    pub seq: u64,
    /// Ack: the plant's state sequence counter when the op took effect, i.e. the `seq` of the
    /// first new state it affects (for [`AdminOp::RepeatState`] the copies carry
    /// `state_seq − 1`). Zero in requests.
    pub state_seq: u64,
    /// An [`AdminOp`] as `u32`.
    pub op: u32,
    /// An [`AdminStatus`] as `u32`: 0 in requests, the outcome in acks.
    pub status: u32,
    /// Joint index (0-based) for the per-joint faults.
    pub joint: u32,
    /// Number of states a fault lasts (≥ 1).
    pub count: u32,
    /// Delay \[ms\] ([`AdminOp::DelayStates`]), overshoot [rad or m] ([`AdminOp::BeyondLimit`]),
    /// spike [rad/s or m/s] ([`AdminOp::VelocitySpike`]); otherwise 0.
    pub value: f64,
    /// [`AdminOp::Reset`]: entries used in `q` and `qd` (the plant's joint count).
    pub n_joints: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// [`AdminOp::Reset`]: joint positions [rad or m].
    pub q: [f64; MAX_JOINTS],
    /// [`AdminOp::Reset`]: joint velocities [rad/s or m/s].
    pub qd: [f64; MAX_JOINTS],
}

impl AdminMsg {
    /// An all-zero message.
    pub const ZERO: AdminMsg = AdminMsg {
        seq: 0,
        state_seq: 0,
        op: 0,
        status: 0,
        joint: 0,
        count: 0,
        value: 0.0,
        n_joints: 0,
        reserved: 0,
        q: [0.0; MAX_JOINTS],
        qd: [0.0; MAX_JOINTS],
    };

    /// A fault request: `op` on `joint` for `count` states with `value`.
    pub const fn fault(seq: u64, op: AdminOp, joint: u32, count: u32, value: f64) -> Self {
        let mut m = Self::ZERO;
        m.seq = seq;
        m.op = op as u32;
        m.joint = joint;
        m.count = count;
        m.value = value;
        m
    }

    /// A reset request to `q`, `qd` (at most [`MAX_JOINTS`] entries each; `qd` shorter than `q`
    /// is padded with zeros).
    pub fn reset(seq: u64, q: &[f64], qd: &[f64]) -> Self {
        let mut m = Self::ZERO;
        m.seq = seq;
        m.op = AdminOp::Reset as u32;
        let n = q.len().min(MAX_JOINTS);
        m.n_joints = n as u32;
        for (d, s) in m.q.iter_mut().zip(q) {
            *d = *s;
        }
        for (d, s) in m.qd.iter_mut().zip(qd).take(n) {
            *d = *s;
        }
        m
    }

    /// An impulse request ([`AdminOp::Impulse`]): `tau` (one entry per joint) for `duration_s`
    /// from policy step `step`, for `episodes` episodes (0: every one).
    pub fn impulse(seq: u64, step: u32, duration_s: f64, tau: &[f64], episodes: u32) -> Self {
        let mut m = Self::ZERO;
        m.seq = seq;
        m.op = AdminOp::Impulse as u32;
        m.count = step;
        m.value = duration_s;
        m.joint = episodes;
        let n = tau.len().min(MAX_JOINTS);
        m.n_joints = n as u32;
        for (d, s) in m.q.iter_mut().zip(tau) {
            *d = *s;
        }
        m
    }

    /// A payload request ([`AdminOp::Payload`]): `mass_kg` at `offset` [m] in the end-effector
    /// frame.
    pub fn payload(seq: u64, mass_kg: f64, offset: [f64; 3]) -> Self {
        let mut m = Self::ZERO;
        m.seq = seq;
        m.op = AdminOp::Payload as u32;
        m.value = mass_kg;
        m.n_joints = 3;
        for (d, s) in m.q.iter_mut().zip(offset) {
            *d = s;
        }
        m
    }

    /// Whether this is a request (not an ack).
    pub const fn is_request(&self) -> bool {
        self.status == AdminStatus::Request as u32
    }
}
