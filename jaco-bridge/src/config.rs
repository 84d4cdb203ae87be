//! The bridge's profile (`config/jaco2_real.toml`): which arm, its conventions, the safety limits
//! the bridge enforces every cycle, and the limits it sets in the arm's firmware at start-up.
//!
//! Units: the bridge's own limits are SI (rad, rad/s, N·m, m, ms); the firmware's are the
//! vendor's (N·m, °/s, ms), as the vendor's calls take them.

use serde::Deserialize;

/// The whole profile.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeConfig {
    /// The arm and its conventions.
    pub arm: ArmConfig,
    /// What the bridge enforces every cycle.
    pub limits: LimitsConfig,
    /// What the bridge sets in the firmware at start-up.
    pub firmware: FirmwareConfig,
}

/// `[arm]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// The robot model (a shipped one, `jaco2` / `jaco2_7dof`, or a model file relative to the
    /// profile): its description is published on `<prefix>/robot`, its kinematics check the
    /// workspace box and its dynamics give `check`'s gravity torques.
    pub model: String,
    /// The serial number of the arm to use (default: the first one found).
    #[serde(default)]
    pub serial: Option<String>,
    /// The command layer's file name in the SDK folder (default `USBCommandLayerUbuntu.so`;
    /// `EthCommandLayerUbuntu.so` for Ethernet).
    #[serde(default)]
    pub library: Option<String>,
    /// Whether the arm reports velocities as 0..180 (positive) and 360..181 (negative) °/s.
    pub velocity_wrapped: bool,
    /// Per joint, URDF q = sign · (vendor angle + offset) · π/180 [°] (default 0).
    #[serde(default)]
    pub angle_offset_deg: Option<Vec<f64>>,
    /// Per joint, +1 or −1 (default +1); also applies to velocities and torques.
    #[serde(default)]
    pub sign: Option<Vec<f64>>,
}

/// `[limits]`: each a reason to leave torque mode within one period.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    /// |commanded torque| per joint [N·m]: a command beyond it is refused and the arm goes to
    /// position mode.
    pub torque_max: Vec<f64>,
    /// |joint velocity| per joint [rad/s].
    pub velocity_max: Vec<f64>,
    /// A joint closer than this to a position limit of the model [rad].
    pub position_margin: f64,
    /// The box the end effector must stay in, base frame [m] (the table, the walls).
    pub workspace_min: [f64; 3],
    /// Its other corner [m].
    pub workspace_max: [f64; 3],
    /// No fresh trusted command for this long in torque mode [ms].
    pub stale_command_ms: f64,
}

/// `[firmware]`: the arm's own limits, set at start-up so that it is protected when the bridge
/// itself dies.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FirmwareConfig {
    /// `SetTorqueInactivityTimeMainController` [ms]: the base leaves torque mode by itself when
    /// no torque command came for this long.
    pub torque_inactivity_ms: i32,
    /// `SetTorqueCommandMax` per joint [N·m].
    pub torque_command_max: Vec<f64>,
    /// `SetActuatorMaxVelocity` per joint [°/s].
    pub actuator_max_velocity_deg_s: Vec<f64>,
    /// `SetTorqueSafetyFactor` [1].
    pub torque_safety_factor: f64,
    /// `SetGravityType`: `"manual_input"` (the base's defaults) or `"optimal"` (estimated).
    pub gravity: String,
}
