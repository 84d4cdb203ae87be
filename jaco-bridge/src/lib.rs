//! `jaco-bridge`: the plant side of the actuator link for a real Kinova Jaco 2 (Gen2, 6 and 7
//! joints), drop-in for `sim-plant serve`, and the last line of safety between our software and
//! the arm.
//!
//! - [`vendor`]: the vendor's Kinova API loaded at run time from the user's SDK folder
//!   (`libloading`, every symbol resolved at start-up), and [`vendor::KinovaArm`], the [`arm::Arm`]
//!   over it (degrees → the URDF's radians, the velocity encoding, the 70-float command).
//! - [`config`]: the bridge's profile (`config/jaco2_real.toml`): torque, speed and joint-limit
//!   margins, the workspace box, the stale-command time, the firmware's own limits.
//! - [`safety`]: the rules that decide, every cycle, whether the arm gets torques or goes back to
//!   position mode, and why (no IPC, no clock, no vendor calls: unit-tested, benchmarked,
//!   allocation-free).
//! - [`serve`]: the cycle on the link (wall clock at the arm's 100 Hz, or lockstep with the
//!   stand-in library's stepped clock), the guard that leaves torque mode on every way out.
//! - [`check`]: `jaco-bridge check`, the first sanity check of conventions, signs and offsets.

pub mod arm;
pub mod check;
pub mod config;
pub mod fake;
pub mod safety;
pub mod serve;
pub mod stop;
pub mod vendor;
