//! The arm as the bridge's cycle sees it: one reading per base-loop period in the URDF's units,
//! torques out, the position/torque mode switch. [`crate::vendor::KinovaArm`] implements it over
//! the vendor's API (degrees, the velocity encoding, the 70-float command); tests and the cycle
//! benchmark implement it with a fake.

use shared_types::MAX_JOINTS;

/// The mode the arm's base runs in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmMode {
    /// Position mode: the base holds the arm at its pose by itself (the safe state).
    Position,
    /// Torque mode: the base applies the commanded torques on top of its gravity compensation.
    Torque,
}

/// One reading of the arm, already converted into the URDF's convention.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmReading {
    /// Joints in use.
    pub n: usize,
    /// Joint positions [rad].
    pub q: [f64; MAX_JOINTS],
    /// Joint velocities [rad/s].
    pub qd: [f64; MAX_JOINTS],
    /// Measured joint torques [N·m] (`GetAngularForce`).
    pub tau: [f64; MAX_JOINTS],
}

impl ArmReading {
    /// An all-zero reading of `n` joints.
    pub const fn zero(n: usize) -> Self {
        Self {
            n,
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            tau: [0.0; MAX_JOINTS],
        }
    }
}

/// A vendor call that did not return `NO_ERROR_KINOVA`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VendorError {
    /// The function called (`"GetAngularPosition"`).
    pub call: &'static str,
    /// What it returned.
    pub code: i32,
}

impl VendorError {
    /// A code the vendor never returns (its codes are positive): the bridge refused to make the
    /// call because an argument had the wrong length.
    pub const REFUSED_LENGTH: i32 = -1;
    /// The bridge refused to make the call because a value was not finite (NaN, ±inf, or beyond
    /// `f32` once converted).
    pub const REFUSED_NON_FINITE: i32 = -2;
}

impl core::fmt::Display for VendorError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.code {
            Self::REFUSED_LENGTH => {
                return write!(
                    f,
                    "{} not called: the bridge refused a vector of the wrong length",
                    self.call
                );
            }
            Self::REFUSED_NON_FINITE => {
                return write!(
                    f,
                    "{} not called: the bridge refused a non-finite value (NaN, infinite, or beyond f32)",
                    self.call
                );
            }
            _ => {}
        }
        match kinova_api::code_name(self.code) {
            Some(name) => write!(f, "{} returned {} ({name})", self.call, self.code),
            None => write!(f, "{} returned {}", self.call, self.code),
        }
    }
}

impl std::error::Error for VendorError {}

/// The arm behind the bridge.
///
/// # Real-time
/// The per-cycle calls ([`Arm::read`], [`Arm::send_torques`], [`Arm::mode`]) must not allocate
/// in the bridge's own code (the vendor's library is outside the bridge's counting).
pub trait Arm {
    /// Joints in use.
    fn joints(&self) -> usize;
    /// Reads positions, velocities and measured torques into `out`. On `Err`, `out` may be
    /// partly updated (a later call of the three failed): the caller discards it.
    fn read(&mut self, out: &mut ArmReading) -> Result<(), VendorError>;
    /// Sends one torque command (N·m, `joints()` entries) for the next base-loop period. A
    /// command of another length or with a value not finite (as sent) is refused without calling
    /// the arm ([`VendorError::REFUSED_LENGTH`], [`VendorError::REFUSED_NON_FINITE`]).
    fn send_torques(&mut self, tau: &[f64]) -> Result<(), VendorError>;
    /// Switches the base to `mode`.
    fn set_mode(&mut self, mode: ArmMode) -> Result<(), VendorError>;
    /// The mode the base reports (`GetTrajectoryTorqueMode`): the firmware may leave torque mode
    /// by itself.
    fn mode(&mut self) -> Result<ArmMode, VendorError>;
    /// Simulated time only (the stand-in library's stepped clock): advance the arm by one
    /// base-loop period. `None` when the library has no stepped clock (the vendor's).
    fn step(&mut self) -> Option<Result<(), VendorError>> {
        None
    }
}
