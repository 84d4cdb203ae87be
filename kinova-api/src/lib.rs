//! The Kinova Gen2 API ("Kinova API", Jaco 2) as C declares it: the structs, enums, return codes
//! and function signatures of the command layer (`USBCommandLayerUbuntu.so`) that a torque-mode
//! bridge calls.
//!
//! One place for the ABI, shared by the two sides of it: `jaco-bridge` resolves these symbols in
//! the vendor's library at run time (its `vendor` module, with `libloading`), and `kinova-standin`
//! exports them (the project's stand-in library, our simulated Jaco 2 behind the vendor's API).
//! Each exported function of the stand-in is checked against the alias here at compile time, so
//! the two cannot disagree.
//!
//! Written from the facts in `docs/kinova_jaco2_sdk.md` (gathered from the public kinova-ros driver's
//! headers, BSD-3, and from loading the vendor's x86-64 libraries); no vendor code is used.
//!
//! Conventions of the vendor API: angles in degrees, velocities in degrees per second (on some
//! firmware/API versions encoded as 0..180 for positive and 360..181 for negative values, see
//! [`decode_velocity_deg`]), torques in N·m. Every function returns an `int`, [`NO_ERROR_KINOVA`]
//! (1) on success. The Gen2 base's main loop runs at 100 Hz.
#![no_std]
#![allow(non_snake_case)]

use core::ffi::{c_char, c_float, c_int, c_uint};

/// Success.
pub const NO_ERROR_KINOVA: c_int = 1;
/// Unknown error.
pub const UNKNOWN_ERROR: c_int = 666;
/// libusb could not be loaded.
pub const ERROR_LOAD_USB_LIBRARY: c_int = 1001;
/// The Jaco connection failed.
pub const ERROR_JACO_CONNECTION: c_int = 1007;
/// The USB interface could not be claimed.
pub const ERROR_CLAIM_INTERFACE: c_int = 1008;
/// The API is not initialised.
pub const ERROR_NOT_INITIALIZED: c_int = 1010;
/// libusb: no such device.
pub const ERROR_LIBUSB_NO_DEVICE: c_int = 1011;
/// libusb: resource busy.
pub const ERROR_LIBUSB_BUSY: c_int = 1012;
/// No arm found (what `InitAPI` returns on a machine without an arm).
pub const ERROR_NO_DEVICE_FOUND: c_int = 1015;
/// The operation did not complete.
pub const ERROR_OPERATION_INCOMPLETE: c_int = 1016;
/// RS485 time-out.
pub const ERROR_RS485_TIMEOUT: c_int = 1020;
/// Communication time-out.
pub const ERROR_COMM_TIMEOUT: c_int = 1022;
/// `InitAPI` failed.
pub const ERROR_INIT_API: c_int = 2001;
/// The communication layer (or libusb under it) could not be loaded.
pub const ERROR_LOAD_COMM_DLL: c_int = 2002;
/// Communication failed.
pub const ERROR_COMMUNICATION: c_int = 2004;
/// An invalid parameter.
pub const ERROR_INVALID_PARAM: c_int = 2100;
/// The API is not initialised (command layer).
pub const ERROR_API_NOT_INITIALIZED: c_int = 2101;
/// A NACK was received.
pub const ERROR_NACK_RECEIVED: c_int = 9999;

/// The name of a return code, for messages (`"ERROR_NO_DEVICE_FOUND"`), or `None` if it is not
/// one of the codes above.
pub const fn code_name(code: c_int) -> Option<&'static str> {
    Some(match code {
        NO_ERROR_KINOVA => "NO_ERROR_KINOVA",
        UNKNOWN_ERROR => "UNKNOWN_ERROR",
        ERROR_LOAD_USB_LIBRARY => "ERROR_LOAD_USB_LIBRARY",
        ERROR_JACO_CONNECTION => "ERROR_JACO_CONNECTION",
        ERROR_CLAIM_INTERFACE => "ERROR_CLAIM_INTERFACE",
        ERROR_NOT_INITIALIZED => "ERROR_NOT_INITIALIZED",
        ERROR_LIBUSB_NO_DEVICE => "ERROR_LIBUSB_NO_DEVICE",
        ERROR_LIBUSB_BUSY => "ERROR_LIBUSB_BUSY",
        ERROR_NO_DEVICE_FOUND => "ERROR_NO_DEVICE_FOUND",
        ERROR_OPERATION_INCOMPLETE => "ERROR_OPERATION_INCOMPLETE",
        ERROR_RS485_TIMEOUT => "ERROR_RS485_TIMEOUT",
        ERROR_COMM_TIMEOUT => "ERROR_COMM_TIMEOUT",
        ERROR_INIT_API => "ERROR_INIT_API",
        ERROR_LOAD_COMM_DLL => "ERROR_LOAD_COMM_DLL",
        ERROR_COMMUNICATION => "ERROR_COMMUNICATION",
        ERROR_INVALID_PARAM => "ERROR_INVALID_PARAM",
        ERROR_API_NOT_INITIALIZED => "ERROR_API_NOT_INITIALIZED",
        ERROR_NACK_RECEIVED => "ERROR_NACK_RECEIVED",
        _ => return None,
    })
}

/// `COMMAND_SIZE`: the length of the float arrays of the torque commands and limits.
pub const COMMAND_SIZE: usize = 70;
/// The length of `GetDevices`' array.
pub const MAX_KINOVA_DEVICE: usize = 20;
/// Joints an `AngularInfo` carries.
pub const MAX_ACTUATORS: usize = 7;

/// `GENERALCONTROL_TYPE`: `SwitchTrajectoryTorque`'s argument (and `GetTrajectoryTorqueMode`'s
/// answer).
pub const POSITION: c_int = 0;
/// Torque mode.
pub const TORQUE: c_int = 1;

/// `TORQUECONTROL_TYPE`: direct joint torques.
pub const DIRECTTORQUE: c_int = 0;
/// Angular impedance.
pub const IMPEDANCEANGULAR: c_int = 1;
/// Cartesian impedance.
pub const IMPEDANCECARTESIAN: c_int = 2;

/// `GRAVITY_TYPE`: the base's default gravity parameters.
pub const MANUAL_INPUT: c_int = 0;
/// Parameters estimated by `RunGravityZEstimationSequence`.
pub const OPTIMAL: c_int = 1;

/// One arm as `GetDevices` lists it. 60 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KinovaDevice {
    /// NUL-terminated serial number.
    pub SerialNumber: [c_char; 20],
    /// NUL-terminated model name.
    pub Model: [c_char; 20],
    /// Firmware version, major.
    pub VersionMajor: c_int,
    /// Firmware version, minor.
    pub VersionMinor: c_int,
    /// Firmware version, release.
    pub VersionRelease: c_int,
    /// The kind of robot (`ROBOT_TYPE`).
    pub DeviceType: c_int,
    /// The device's id on the bus.
    pub DeviceID: c_int,
}

impl KinovaDevice {
    /// An all-zero device.
    pub const ZERO: KinovaDevice = KinovaDevice {
        SerialNumber: [0; 20],
        Model: [0; 20],
        VersionMajor: 0,
        VersionMinor: 0,
        VersionRelease: 0,
        DeviceType: 0,
        DeviceID: 0,
    };
}

/// Seven actuator values (degrees, degrees per second or N·m by the call). 28 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AngularInfo {
    /// Joint 1 (the base).
    pub Actuator1: c_float,
    /// Joint 2.
    pub Actuator2: c_float,
    /// Joint 3.
    pub Actuator3: c_float,
    /// Joint 4.
    pub Actuator4: c_float,
    /// Joint 5.
    pub Actuator5: c_float,
    /// Joint 6.
    pub Actuator6: c_float,
    /// Joint 7 (7-DoF arms only).
    pub Actuator7: c_float,
}

impl AngularInfo {
    /// The seven values as an array, joint 1 first.
    pub const fn to_array(&self) -> [c_float; MAX_ACTUATORS] {
        [
            self.Actuator1,
            self.Actuator2,
            self.Actuator3,
            self.Actuator4,
            self.Actuator5,
            self.Actuator6,
            self.Actuator7,
        ]
    }

    /// From an array, joint 1 first.
    pub const fn from_array(a: [c_float; MAX_ACTUATORS]) -> Self {
        Self {
            Actuator1: a[0],
            Actuator2: a[1],
            Actuator3: a[2],
            Actuator4: a[3],
            Actuator5: a[4],
            Actuator6: a[5],
            Actuator7: a[6],
        }
    }
}

/// The three fingers. 12 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FingersPosition {
    /// Finger 1.
    pub Finger1: c_float,
    /// Finger 2.
    pub Finger2: c_float,
    /// Finger 3.
    pub Finger3: c_float,
}

/// The answer of `GetAngularPosition`, `GetAngularVelocity`, `GetAngularForce`, … 40 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AngularPosition {
    /// The arm's joints.
    pub Actuators: AngularInfo,
    /// The fingers.
    pub Fingers: FingersPosition,
}

const _: () = {
    use core::mem::{align_of, size_of};
    assert!(size_of::<KinovaDevice>() == 60 && align_of::<KinovaDevice>() == 4);
    assert!(size_of::<AngularInfo>() == 28);
    assert!(size_of::<FingersPosition>() == 12);
    assert!(size_of::<AngularPosition>() == 40 && align_of::<AngularPosition>() == 4);
};

/// A velocity as the vendor's API reports it [°/s] decoded into a signed one: on the firmware/API
/// versions that encode velocities as 0..180 for positive and 360..181 for negative values, a
/// value above 180 is `v − 360`. `wrapped` says whether the arm encodes so.
pub fn decode_velocity_deg(v: f32, wrapped: bool) -> f32 {
    if wrapped && v > 180.0 { v - 360.0 } else { v }
}

/// The inverse of [`decode_velocity_deg`] with `wrapped`: a signed velocity [°/s] in the
/// 0..180 / 360..181 encoding (what the stand-in library reports).
pub fn encode_velocity_deg(v: f32) -> f32 {
    if v < 0.0 { v + 360.0 } else { v }
}

/// `int f(void)`: `InitAPI`, `CloseAPI`, `RefresDevicesList`, `StartControlAPI`,
/// `StopControlAPI`, `SetAngularControl`.
pub type VoidFn = unsafe extern "C" fn() -> c_int;
/// `int GetDevices(KinovaDevice devices[MAX_KINOVA_DEVICE], int *result)`: the number of arms.
pub type GetDevicesFn = unsafe extern "C" fn(*mut KinovaDevice, *mut c_int) -> c_int;
/// `int SetActiveDevice(KinovaDevice device)` (by value).
pub type SetActiveDeviceFn = unsafe extern "C" fn(KinovaDevice) -> c_int;
/// `int GetAngularPosition(AngularPosition *)` and the other `GetAngular*` calls.
pub type GetAngularFn = unsafe extern "C" fn(*mut AngularPosition) -> c_int;
/// `int f(int)`: `SwitchTrajectoryTorque`, `SetTorqueControlType`, `SetGravityType`,
/// `SetTorqueInactivityType` ([`INACTIVITY_POSITION`] or [`INACTIVITY_ZERO_TORQUE`]),
/// `SetTorqueInactivityTimeMainController` [ms].
pub type IntArgFn = unsafe extern "C" fn(c_int) -> c_int;
/// `int GetTrajectoryTorqueMode(int *)`: [`POSITION`] or [`TORQUE`].
pub type GetIntFn = unsafe extern "C" fn(*mut c_int) -> c_int;
/// `int f(float)`: `SetTorqueSafetyFactor`.
pub type FloatArgFn = unsafe extern "C" fn(c_float) -> c_int;
/// `int f(float[COMMAND_SIZE])`: `SendAngularTorqueCommand`, `SetTorqueCommandMax`,
/// `SetActuatorMaxVelocity`, `SetTorqueRateLimiter`.
pub type FloatArrayFn = unsafe extern "C" fn(*mut c_float) -> c_int;
/// `int GetAPIVersion(int version[3])`.
pub type GetApiVersionFn = unsafe extern "C" fn(*mut c_int) -> c_int;
/// `int GetSystemErrorCount(unsigned int *)`.
pub type GetUintFn = unsafe extern "C" fn(*mut c_uint) -> c_int;
/// The stand-in library's own `int ArmlearnStandInStep(int periods)`: advance the simulated arm by
/// `periods` base-loop periods (10 ms each) in its stepped clock. The vendor's libraries have no
/// such symbol; `jaco-bridge --clock sim` needs it.
pub type StandInStepFn = unsafe extern "C" fn(c_int) -> c_int;

/// `SetTorqueInactivityType(0)`: after the inactivity time the robot returns to position mode.
pub const INACTIVITY_POSITION: c_int = 0;
/// `SetTorqueInactivityType(1)`: after the inactivity time the torque commands are set to zero
/// and the robot stays in torque mode (the documented default of the Jaco 2 and Mico; not
/// verified on an arm here, see docs/kinova_jaco2_sdk.md).
pub const INACTIVITY_ZERO_TORQUE: c_int = 1;

/// The name of [`StandInStepFn`]'s symbol.
pub const STANDIN_STEP_SYMBOL: &str = "ArmlearnStandInStep";

/// Every vendor symbol `jaco-bridge` resolves at start-up, in the order it resolves them.
pub const BRIDGE_SYMBOLS: [&str; 25] = [
    "InitAPI",
    "CloseAPI",
    "RefresDevicesList",
    "GetDevices",
    "SetActiveDevice",
    "StartControlAPI",
    "StopControlAPI",
    "SetAngularControl",
    "GetAngularPosition",
    "GetAngularVelocity",
    "GetAngularForce",
    "GetAngularForceGravityFree",
    "GetAngularCommand",
    "SwitchTrajectoryTorque",
    "GetTrajectoryTorqueMode",
    "SetTorqueControlType",
    "SendAngularTorqueCommand",
    "SetTorqueSafetyFactor",
    "SetGravityType",
    "SetTorqueCommandMax",
    "SetActuatorMaxVelocity",
    "SetTorqueInactivityType",
    "SetTorqueInactivityTimeMainController",
    "GetAPIVersion",
    "GetSystemErrorCount",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocities_decode_from_the_360_encoding_and_back() {
        for v in [-179.0_f32, -12.5, -0.25, 0.0, 0.25, 12.5, 179.0] {
            assert_eq!(decode_velocity_deg(encode_velocity_deg(v), true), v);
        }
        assert_eq!(decode_velocity_deg(350.0, true), -10.0);
        assert_eq!(decode_velocity_deg(350.0, false), 350.0);
        assert_eq!(decode_velocity_deg(180.0, true), 180.0);
    }

    #[test]
    fn codes_have_names_and_unknown_ones_do_not() {
        assert_eq!(code_name(1015), Some("ERROR_NO_DEVICE_FOUND"));
        assert_eq!(code_name(2002), Some("ERROR_LOAD_COMM_DLL"));
        assert_eq!(code_name(4), None);
    }
}
