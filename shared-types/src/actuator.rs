//! The actuator link: plant state up, command down. This is what a hardware bridge speaks.

use crate::MAX_JOINTS;

/// Status bits of a [`PlantState`] (`flags`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[repr(transparent)]
pub struct StateFlags(pub u32);

impl StateFlags {
    /// The plant is in its safe hold (its command watchdog fired, or it was told to hold).
    pub const HOLD: u32 = 1 << 0;
    /// `tau` holds measured joint torques (otherwise it is zero and meaningless).
    pub const TORQUE_MEASURED: u32 = 1 << 1;
    /// The plant is a simulation.
    pub const SIMULATED: u32 = 1 << 2;
    /// A fault was injected into this state on purpose (simulation tests only).
    pub const FAULT_INJECTED: u32 = 1 << 3;
    /// The last command was refused or clamped by the plant (NaN, or beyond a limit).
    pub const COMMAND_REJECTED: u32 = 1 << 4;
    /// The plant adds gravity compensation to commanded torques (the Jaco 2's torque mode).
    pub const GRAVITY_COMPENSATED: u32 = 1 << 5;

    /// Whether `bit` is set.
    pub const fn has(self, bit: u32) -> bool {
        self.0 & bit != 0
    }
}

/// One measurement of the plant, published at the link rate.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct PlantState {
    /// Sequence number, +1 per published state, from 0 at plant start.
    pub seq: u64,
    /// Time of the measurement [ns], plant's monotonic clock.
    pub stamp_ns: u64,
    /// Number of joints in use (≤ [`MAX_JOINTS`]); entries beyond are zero.
    pub n_joints: u32,
    /// Status bits, see [`StateFlags`].
    pub flags: u32,
    /// Joint positions [rad] (prismatic joints [m]).
    pub q: [f64; MAX_JOINTS],
    /// Joint velocities [rad/s] (prismatic joints [m/s]).
    pub qd: [f64; MAX_JOINTS],
    /// Measured joint torques [N·m] where the hardware has them (flag `TORQUE_MEASURED`).
    pub tau: [f64; MAX_JOINTS],
}

impl PlantState {
    /// An all-zero state.
    pub const ZERO: PlantState = PlantState {
        seq: 0,
        stamp_ns: 0,
        n_joints: 0,
        flags: 0,
        q: [0.0; MAX_JOINTS],
        qd: [0.0; MAX_JOINTS],
        tau: [0.0; MAX_JOINTS],
    };

    /// The used joint count, clamped to [`MAX_JOINTS`] so slicing never fails.
    pub fn joints(&self) -> usize {
        (self.n_joints as usize).min(MAX_JOINTS)
    }

    /// Whether every used position and velocity is finite.
    pub fn is_finite(&self) -> bool {
        let n = self.joints();
        self.q[..n]
            .iter()
            .chain(&self.qd[..n])
            .all(|v| v.is_finite())
    }
}

/// How a [`Command`]'s `u` is to be applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandMode {
    /// Joint torques [N·m].
    Torque = 0,
    /// Joint velocity targets [rad/s] (the Box2D arm's motor speed, the point mass's velocity set).
    Velocity = 1,
    /// Hold the current pose (the plant's own safe hold); `u` is ignored.
    Hold = 2,
}

impl CommandMode {
    /// Decodes a wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            0 => Some(Self::Torque),
            1 => Some(Self::Velocity),
            2 => Some(Self::Hold),
            _ => None,
        }
    }
}

/// One actuator command, answering one state.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct Command {
    /// Sequence number, +1 per published command, from 0 at controller start.
    pub seq: u64,
    /// The `seq` of the [`PlantState`] this command was computed from.
    pub state_seq: u64,
    /// Time the command was computed [ns], controller's monotonic clock.
    pub stamp_ns: u64,
    /// The run's trust token (controller-rt's `run.token`): the plant side (sim-plant, a hardware
    /// bridge) refuses a command whose token is not the one it was started with, so that no other
    /// local process can drive the plant through the command topic.
    pub token: u64,
    /// A [`CommandMode`] as `u32`.
    pub mode: u32,
    /// Number of joints in use (≤ [`MAX_JOINTS`]).
    pub n_joints: u32,
    /// The command per joint, in the unit of `mode` ([N·m] or [rad/s]).
    pub u: [f64; MAX_JOINTS],
}

impl Command {
    /// An all-zero torque command.
    pub const ZERO: Command = Command {
        seq: 0,
        state_seq: 0,
        stamp_ns: 0,
        token: 0,
        mode: CommandMode::Torque as u32,
        n_joints: 0,
        u: [0.0; MAX_JOINTS],
    };

    /// The used joint count, clamped to [`MAX_JOINTS`].
    pub fn joints(&self) -> usize {
        (self.n_joints as usize).min(MAX_JOINTS)
    }
}
