//! The vendor's Kinova API (the Gen2 command layer, `USBCommandLayerUbuntu.so`), loaded at run
//! time from the user's SDK folder, and [`KinovaArm`], the [`Arm`] over it.
//!
//! [`Vendor::load`] opens the library with `RTLD_NOW | RTLD_GLOBAL` (the command layer then opens
//! its communication layer by bare file name, which needs its symbols global) and resolves every
//! symbol of [`kinova_api::BRIDGE_SYMBOLS`] at once into typed function pointers; the stand-in's
//! [`kinova_api::STANDIN_STEP_SYMBOL`] is optional. The library is leaked, so the pointers live
//! as long as the process. [`Vendor::connect`] finds the arm and takes control of it.
//!
//! Conventions ([`Conventions`]): the vendor's angles are degrees, URDF q = sign · (angle +
//! offset) · π/180; velocities °/s (decoded from the 0..180 / 360..181 encoding when the profile
//! says so), qd = sign · v · π/180; torques N·m, τ = sign · τ_vendor both ways.

use std::ffi::{CStr, c_int};
use std::path::{Path, PathBuf};

use kinova_api as k;
use kinova_api::{AngularPosition, COMMAND_SIZE, KinovaDevice, MAX_ACTUATORS, MAX_KINOVA_DEVICE};
use shared_types::MAX_JOINTS;

use crate::arm::{Arm, ArmMode, ArmReading, VendorError};
use crate::config::{ArmConfig, ConfigError, FirmwareConfig};

/// The command layer's file name when neither `--library` nor the profile names one.
pub const DEFAULT_LIBRARY: &str = "USBCommandLayerUbuntu.so";

/// Why the bridge could not start on the arm. Each is one line naming the cause (and the vendor's
/// return code and its name) and what to do; all are start-up failures, exit 2.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// No file at the library's path.
    #[error(
        "library not found: {} (give the Kinova SDK folder with --sdk or KINOVA_SDK_DIR, and the command layer's file name with --library)",
        path.display()
    )]
    LibraryNotFound {
        /// The path tried.
        path: PathBuf,
    },
    /// `dlopen` refused the file (not a shared library, a wrong architecture, a missing
    /// dependency such as libusb-1.0).
    #[error(
        "cannot load {}: {message} (a missing dependency, e.g. libusb-1.0.so.0, shows here: install libusb-1.0-0)",
        path.display()
    )]
    LoadFailed {
        /// The library.
        path: PathBuf,
        /// `dlerror()`'s text.
        message: String,
    },
    /// A symbol of [`kinova_api::BRIDGE_SYMBOLS`] is not in the library.
    #[error(
        "symbol missing: `{name}` in {} (is it the Kinova Gen2 command layer, USBCommandLayerUbuntu.so?)",
        path.display()
    )]
    SymbolMissing {
        /// The first missing symbol, in `BRIDGE_SYMBOLS`' order.
        name: &'static str,
        /// The library.
        path: PathBuf,
    },
    /// A vendor call at start-up did not return `NO_ERROR_KINOVA`.
    #[error("{error}: {}", start_up_hint(error.call, error.code))]
    Vendor {
        /// The call and its code.
        error: VendorError,
    },
    /// `GetDevices` listed no arm.
    #[error(
        "no arm found: GetDevices listed none after InitAPI succeeded (plug the arm in and power it on; check the USB permissions)"
    )]
    NoArm,
    /// No arm with the serial number asked for.
    #[error("no arm with serial {serial:?}: found {}", found.join(", "))]
    SerialNotFound {
        /// The serial asked for.
        serial: String,
        /// The serials found.
        found: Vec<String>,
    },
    /// The arm is not of the profile's model.
    #[error(
        "the arm {serial} ({model}) reports DeviceType {device_type}; the profile's arm.device_type expects {expected}: use a profile written for this arm's model (arm.model and arm.device_type; jaco2 is DeviceType 3, jaco2_7dof 8)"
    )]
    WrongModel {
        /// The arm's serial.
        serial: String,
        /// The arm's model name.
        model: String,
        /// What it reports.
        device_type: i32,
        /// What the profile expects.
        expected: i32,
    },
    /// `check` without a profile, on an arm whose DeviceType has no shipped model.
    #[error(
        "the arm {serial} reports DeviceType {device_type}, for which there is no shipped robot model: give its profile with --config"
    )]
    UnknownDeviceType {
        /// The arm's serial.
        serial: String,
        /// What it reports.
        device_type: i32,
    },
    /// The conventions do not fit the arm (joint count, vector lengths).
    #[error("{0}")]
    Conventions(String),
    /// `--clock sim` with a library that has no stepped clock.
    #[error(
        "--clock sim needs the stand-in library's `{}` symbol, which {} lacks (the vendor's arm runs in real time only)",
        kinova_api::STANDIN_STEP_SYMBOL,
        path.display()
    )]
    NoSteppedClock {
        /// The library.
        path: PathBuf,
    },
    /// The profile.
    #[error(transparent)]
    Config(#[from] ConfigError),
}

impl BridgeError {
    /// The process's exit code: 2 (bad input / a start-up failure of the environment) for all.
    pub fn exit_code(&self) -> u8 {
        cli_common::exit::BAD_INPUT
    }
}

/// What to do about a vendor code at start-up.
fn start_up_hint(call: &str, code: i32) -> &'static str {
    match (call, code) {
        (_, k::ERROR_NO_DEVICE_FOUND) => {
            "no arm found on USB: plug the arm in, power it on, check the USB permissions (a udev rule) and that no other program holds it"
        }
        (_, k::ERROR_LOAD_COMM_DLL) => {
            "the command layer could not load the communication layer USBCommLayerUbuntu.so or libusb-1.0: put the SDK folder on LD_LIBRARY_PATH, install libusb-1.0-0"
        }
        (_, k::ERROR_LOAD_USB_LIBRARY) => "libusb-1.0 could not be loaded: install libusb-1.0-0",
        (_, k::ERROR_CLAIM_INTERFACE | k::ERROR_LIBUSB_BUSY) => {
            "the arm's USB interface is busy: close the other program using the arm (Kinova's Development Center, a ROS driver)"
        }
        (_, k::ERROR_LIBUSB_NO_DEVICE) => {
            "the arm is gone from USB: check the cable and the arm's power"
        }
        (_, k::ERROR_COMM_TIMEOUT | k::ERROR_RS485_TIMEOUT | k::ERROR_COMMUNICATION) => {
            "the arm does not answer: check the cable, power-cycle the arm"
        }
        (_, k::ERROR_NOT_INITIALIZED | k::ERROR_API_NOT_INITIALIZED) => {
            "the API is not initialised (InitAPI did not succeed)"
        }
        ("InitAPI", k::ERROR_INIT_API) => {
            "InitAPI failed (the stand-in library prints the reason on stderr); check the SDK installation"
        }
        _ => "see the Kinova API's return codes; power-cycle the arm and retry",
    }
}

/// A start-up vendor call's result.
fn vcheck(call: &'static str, code: c_int) -> Result<(), BridgeError> {
    if code == k::NO_ERROR_KINOVA {
        Ok(())
    } else {
        Err(BridgeError::Vendor {
            error: VendorError { call, code },
        })
    }
}

/// A per-cycle vendor call's result.
#[inline]
fn rcheck(call: &'static str, code: c_int) -> Result<(), VendorError> {
    if code == k::NO_ERROR_KINOVA {
        Ok(())
    } else {
        Err(VendorError { call, code })
    }
}

/// The loaded vendor library: every function the bridge calls, resolved at start-up.
#[derive(Debug)]
pub struct Vendor {
    path: PathBuf,
    init_api: k::VoidFn,
    close_api: k::VoidFn,
    refresh_devices_list: k::VoidFn,
    get_devices: k::GetDevicesFn,
    set_active_device: k::SetActiveDeviceFn,
    start_control_api: k::VoidFn,
    stop_control_api: k::VoidFn,
    set_angular_control: k::VoidFn,
    get_angular_position: k::GetAngularFn,
    get_angular_velocity: k::GetAngularFn,
    get_angular_force: k::GetAngularFn,
    get_angular_force_gravity_free: k::GetAngularFn,
    get_angular_command: k::GetAngularFn,
    switch_trajectory_torque: k::IntArgFn,
    get_trajectory_torque_mode: k::GetIntFn,
    set_torque_control_type: k::IntArgFn,
    send_angular_torque_command: k::FloatArrayFn,
    set_torque_safety_factor: k::FloatArgFn,
    set_gravity_type: k::IntArgFn,
    set_torque_command_max: k::FloatArrayFn,
    set_actuator_max_velocity: k::FloatArrayFn,
    set_torque_inactivity_type: k::IntArgFn,
    set_torque_inactivity_time: k::IntArgFn,
    get_api_version: k::GetApiVersionFn,
    get_system_error_count: k::GetUintFn,
    step: Option<k::StandInStepFn>,
}

/// A symbol's address as the fn-pointer type `T`; `None` for a null address (dlsym can return
/// one without an error, and a null `extern "C" fn` is undefined behaviour).
///
/// # Safety
/// `T` must be an `unsafe extern "C" fn` type (pointer-sized, checked at compile time) whose
/// signature is that of the function at `p`.
unsafe fn fn_from_address<T: Copy>(p: *mut core::ffi::c_void) -> Option<T> {
    const { assert!(core::mem::size_of::<T>() == core::mem::size_of::<*mut core::ffi::c_void>()) };
    if p.is_null() {
        None
    } else {
        // SAFETY: same size (above), non-null, and the caller's contract on `T`.
        Some(unsafe { core::mem::transmute_copy::<*mut core::ffi::c_void, T>(&p) })
    }
}

/// `name` as a NUL-terminated byte string for `dlsym`.
fn c_name(name: &str) -> Vec<u8> {
    let mut b = Vec::with_capacity(name.len() + 1);
    b.extend_from_slice(name.as_bytes());
    b.push(0);
    b
}

impl Vendor {
    /// Opens `sdk_dir/library` and resolves every symbol the bridge calls (the first missing
    /// one, in [`kinova_api::BRIDGE_SYMBOLS`]' order, is named). The library stays loaded for
    /// the rest of the process.
    pub fn load(sdk_dir: &Path, library: &str) -> Result<&'static Vendor, BridgeError> {
        // An empty folder means the current one: "./" keeps dlopen from searching the library
        // path for a bare name (it would load another file than the one checked here).
        let dir = if sdk_dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            sdk_dir
        };
        let path = dir.join(library);
        if !path.is_file() {
            return Err(BridgeError::LibraryNotFound { path });
        }
        use libloading::os::unix::{Library, RTLD_GLOBAL, RTLD_NOW};
        // SAFETY: loading a shared library runs its initialisers; the file is the user's Kinova
        // command layer (or the project's stand-in), whose initialisers are what every program
        // using the vendor's API runs. RTLD_NOW resolves every relocation now (no lazy failure
        // mid-run), RTLD_GLOBAL makes its symbols visible to the comm layer it opens itself.
        let lib = unsafe { Library::open(Some(&path), RTLD_NOW | RTLD_GLOBAL) }.map_err(|e| {
            BridgeError::LoadFailed {
                path: path.clone(),
                // libloading's DlOpen displays dlerror()'s text as it is.
                message: e.to_string(),
            }
        })?;
        let lib: &'static Library = Box::leak(Box::new(lib));

        // Name the first missing symbol in the published order before resolving the types.
        for name in k::BRIDGE_SYMBOLS {
            // SAFETY: only looks the symbol up; the untyped pointer is never called.
            let found = unsafe { lib.get::<*const core::ffi::c_void>(&c_name(name)) };
            // dlsym may give a null address without an error (a weak or IFUNC symbol): as absent.
            if found.is_err() || found.is_ok_and(|p| p.is_null()) {
                return Err(BridgeError::SymbolMissing {
                    name,
                    path: path.clone(),
                });
            }
        }
        /// Resolves one symbol as the fn-pointer type `T`.
        ///
        /// # Safety
        /// `T` must be the C signature the library exports under `name` (kinova-api's aliases).
        unsafe fn get<T: Copy>(
            lib: &'static Library,
            name: &'static str,
            path: &Path,
        ) -> Result<T, BridgeError> {
            // SAFETY: only looks the symbol up as an untyped address.
            let p = match unsafe { lib.get::<*mut core::ffi::c_void>(&c_name(name)) } {
                Ok(s) => *s,
                Err(_) => core::ptr::null_mut(),
            };
            // SAFETY: the caller guarantees `T` is the symbol's fn-pointer signature; the
            // library is leaked, so the address stays valid for the rest of the process.
            unsafe { fn_from_address(p) }.ok_or_else(|| BridgeError::SymbolMissing {
                name,
                path: path.to_path_buf(),
            })
        }
        // SAFETY (every `get` below): each alias is kinova-api's transcription of the vendor's
        // C signature (docs/kinova_jaco2_sdk.md), the same the stand-in library is checked
        // against at compile time.
        let v = unsafe {
            Vendor {
                init_api: get(lib, "InitAPI", &path)?,
                close_api: get(lib, "CloseAPI", &path)?,
                refresh_devices_list: get(lib, "RefresDevicesList", &path)?,
                get_devices: get(lib, "GetDevices", &path)?,
                set_active_device: get(lib, "SetActiveDevice", &path)?,
                start_control_api: get(lib, "StartControlAPI", &path)?,
                stop_control_api: get(lib, "StopControlAPI", &path)?,
                set_angular_control: get(lib, "SetAngularControl", &path)?,
                get_angular_position: get(lib, "GetAngularPosition", &path)?,
                get_angular_velocity: get(lib, "GetAngularVelocity", &path)?,
                get_angular_force: get(lib, "GetAngularForce", &path)?,
                get_angular_force_gravity_free: get(lib, "GetAngularForceGravityFree", &path)?,
                get_angular_command: get(lib, "GetAngularCommand", &path)?,
                switch_trajectory_torque: get(lib, "SwitchTrajectoryTorque", &path)?,
                get_trajectory_torque_mode: get(lib, "GetTrajectoryTorqueMode", &path)?,
                set_torque_control_type: get(lib, "SetTorqueControlType", &path)?,
                send_angular_torque_command: get(lib, "SendAngularTorqueCommand", &path)?,
                set_torque_safety_factor: get(lib, "SetTorqueSafetyFactor", &path)?,
                set_gravity_type: get(lib, "SetGravityType", &path)?,
                set_torque_command_max: get(lib, "SetTorqueCommandMax", &path)?,
                set_actuator_max_velocity: get(lib, "SetActuatorMaxVelocity", &path)?,
                set_torque_inactivity_type: get(lib, "SetTorqueInactivityType", &path)?,
                set_torque_inactivity_time: get(
                    lib,
                    "SetTorqueInactivityTimeMainController",
                    &path,
                )?,
                get_api_version: get(lib, "GetAPIVersion", &path)?,
                get_system_error_count: get(lib, "GetSystemErrorCount", &path)?,
                step: get(lib, k::STANDIN_STEP_SYMBOL, &path).ok(),
                path,
            }
        };
        Ok(Box::leak(Box::new(v)))
    }

    /// The library's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the library has the stand-in's stepped clock (`ArmlearnStandInStep`).
    pub fn has_stepped_clock(&self) -> bool {
        self.step.is_some()
    }

    /// [`BridgeError::NoSteppedClock`] unless [`Vendor::has_stepped_clock`].
    pub fn require_stepped_clock(&self) -> Result<(), BridgeError> {
        if self.has_stepped_clock() {
            Ok(())
        } else {
            Err(BridgeError::NoSteppedClock {
                path: self.path.clone(),
            })
        }
    }

    /// Finds the arm and takes control of it: `InitAPI`, `GetDevices` (the first arm, or
    /// `arm.serial`), the model check (`arm.device_type`, else the shipped model's type), `SetActiveDevice`, `StartControlAPI`,
    /// `SetAngularControl`, `GetAPIVersion`. `joints` is the robot model's joint count.
    pub fn connect(
        &'static self,
        arm: &ArmConfig,
        joints: usize,
    ) -> Result<KinovaArm, BridgeError> {
        let conv = Conventions::from_config(arm, joints)?;
        // SAFETY: `InitAPI` takes no arguments; the function pointer is the library's.
        vcheck("InitAPI", unsafe { (self.init_api)() })?;
        // From here on the API is initialised: the session's drop closes it on every way out.
        let mut session = Session {
            v: self,
            control: false,
        };
        let mut devices = [KinovaDevice::ZERO; MAX_KINOVA_DEVICE];
        let mut result: c_int = 0;
        // SAFETY: `devices` has MAX_KINOVA_DEVICE entries, as the C declaration
        // `KinovaDevice devices[MAX_KINOVA_DEVICE]` asks; `result` is a valid int.
        let count = unsafe { (self.get_devices)(devices.as_mut_ptr(), &mut result) };
        vcheck("GetDevices", result)?;
        let found = &devices[..usize::try_from(count).unwrap_or(0).min(MAX_KINOVA_DEVICE)];
        if found.is_empty() {
            return Err(BridgeError::NoArm);
        }
        let device = match &arm.serial {
            None => found[0],
            Some(s) => *found
                .iter()
                .find(|d| c_text(&d.SerialNumber) == *s)
                .ok_or_else(|| BridgeError::SerialNotFound {
                    serial: s.clone(),
                    found: found.iter().map(|d| c_text(&d.SerialNumber)).collect(),
                })?,
        };
        let serial = c_text(&device.SerialNumber);
        let model = c_text(&device.Model);
        if let Some(expected) = arm.expected_device_type()
            && device.DeviceType != expected
        {
            return Err(BridgeError::WrongModel {
                serial,
                model,
                device_type: device.DeviceType,
                expected,
            });
        }
        // SAFETY: `SetActiveDevice` takes the struct by value, as declared (60 bytes, repr(C)).
        vcheck("SetActiveDevice", unsafe {
            (self.set_active_device)(device)
        })?;
        // SAFETY: no arguments.
        vcheck("StartControlAPI", unsafe { (self.start_control_api)() })?;
        session.control = true;
        // SAFETY: no arguments.
        vcheck("SetAngularControl", unsafe { (self.set_angular_control)() })?;
        let mut api = [0 as c_int; 3];
        // SAFETY: `int version[3]`: three ints.
        vcheck("GetAPIVersion", unsafe {
            (self.get_api_version)(api.as_mut_ptr())
        })?;
        let identity = Identity {
            serial,
            model,
            firmware: [
                device.VersionMajor,
                device.VersionMinor,
                device.VersionRelease,
            ],
            device_type: device.DeviceType,
            api_version: api,
        };
        Ok(KinovaArm {
            session,
            conv,
            identity,
            buf: AngularPosition::default(),
            cmd: [0.0; COMMAND_SIZE],
        })
    }
}

/// A NUL-terminated C string in a fixed array (lossy UTF-8; the whole array if no NUL).
fn c_text(a: &[core::ffi::c_char]) -> String {
    let bytes: Vec<u8> = a.iter().map(|&c| c as u8).collect();
    match CStr::from_bytes_until_nul(&bytes) {
        Ok(s) => s.to_string_lossy().into_owned(),
        Err(_) => String::from_utf8_lossy(&bytes).into_owned(),
    }
}

/// The API from a successful `InitAPI` on: closes it on drop (and, if control was started,
/// first switches to position mode and stops the control API: an arm found or left in torque
/// mode is never handed back in it).
#[derive(Debug)]
struct Session {
    v: &'static Vendor,
    control: bool,
}

impl Drop for Session {
    fn drop(&mut self) {
        if self.control {
            // SAFETY: `int f(int)` with POSITION; the API was initialised and control started.
            let _ = unsafe { (self.v.switch_trajectory_torque)(k::POSITION) };
            // SAFETY: no arguments; the API was initialised and control started.
            let _ = unsafe { (self.v.stop_control_api)() };
        }
        // SAFETY: no arguments; the API was initialised.
        let _ = unsafe { (self.v.close_api)() };
    }
}

/// Who the arm is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    /// `KinovaDevice.SerialNumber`.
    pub serial: String,
    /// `KinovaDevice.Model`.
    pub model: String,
    /// Firmware version: major, minor, release.
    pub firmware: [i32; 3],
    /// `KinovaDevice.DeviceType` (the vendor's `ROBOT_TYPE`).
    pub device_type: i32,
    /// `GetAPIVersion`.
    pub api_version: [i32; 3],
}

/// The shipped robot model of a `KinovaDevice.DeviceType` (the vendor's `ROBOT_TYPE`, as
/// kinova-ros's `KinovaTypes.h` numbers it: 3 JACOV2_6DOF_SERVICE, the j2n6s300; 8
/// SPHERICAL_7DOF_SERVICE, the j2s7s300), for `check` without a profile
/// ([`crate::config::shipped_model_of_device_type`]).
pub fn model_for_device_type(device_type: i32) -> Option<&'static str> {
    crate::config::shipped_model_of_device_type(device_type)
}

/// The vendor's conventions against the URDF's, per joint (pure: unit-tested without a library).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conventions {
    /// Joints in use (≤ 7).
    pub n: usize,
    /// URDF q = sign · (angle + offset) · π/180 [°].
    pub offset_deg: [f64; MAX_ACTUATORS],
    /// ±1.
    pub sign: [f64; MAX_ACTUATORS],
    /// Velocities in the 0..180 / 360..181 encoding.
    pub velocity_wrapped: bool,
    /// Reported velocity = scale · true velocity [1].
    pub velocity_scale: f64,
}

impl Conventions {
    /// From the profile's `[arm]`, for a model of `joints` joints.
    pub fn from_config(arm: &ArmConfig, joints: usize) -> Result<Self, BridgeError> {
        if joints == 0 || joints > MAX_ACTUATORS || joints > MAX_JOINTS {
            return Err(BridgeError::Conventions(format!(
                "the model has {joints} joints; a Kinova Gen2 arm has 1 to {MAX_ACTUATORS}"
            )));
        }
        let mut c = Conventions {
            n: joints,
            offset_deg: [0.0; MAX_ACTUATORS],
            sign: [1.0; MAX_ACTUATORS],
            velocity_wrapped: arm.velocity_wrapped,
            velocity_scale: arm.reported_velocity_scale.unwrap_or(1.0),
        };
        let k = c.velocity_scale;
        if !(k.is_finite() && k > 0.0) {
            return Err(BridgeError::Conventions(format!(
                "arm.reported_velocity_scale = {k}: a positive factor"
            )));
        }
        for (field, src, dst) in [
            (
                "arm.angle_offset_deg",
                &arm.angle_offset_deg,
                &mut c.offset_deg,
            ),
            ("arm.sign", &arm.sign, &mut c.sign),
        ] {
            if let Some(v) = src {
                if v.len() != joints {
                    return Err(BridgeError::Conventions(format!(
                        "{field} has {} entries, the model has {joints} joints",
                        v.len()
                    )));
                }
                dst[..joints].copy_from_slice(v);
            }
        }
        if let Some(i) = c.sign[..joints].iter().position(|&s| s != 1.0 && s != -1.0) {
            return Err(BridgeError::Conventions(format!(
                "arm.sign[{i}] = {}: a sign is 1 or -1",
                c.sign[i]
            )));
        }
        Ok(c)
    }

    /// Joint `i`'s vendor angle [°] → URDF [rad].
    #[inline]
    pub fn angle_to_urdf(&self, i: usize, deg: f32) -> f64 {
        self.sign[i] * (f64::from(deg) + self.offset_deg[i]).to_radians()
    }

    /// The inverse of [`Conventions::angle_to_urdf`]: URDF [rad] → the vendor's angle [°].
    #[inline]
    pub fn urdf_to_angle_deg(&self, i: usize, q: f64) -> f64 {
        (self.sign[i] * q).to_degrees() - self.offset_deg[i]
    }

    /// Joint `i`'s vendor velocity [°/s, encoded if wrapped, scaled by the firmware] → URDF
    /// [rad/s]: decoded, divided by the scale, signed.
    #[inline]
    pub fn velocity_to_urdf(&self, i: usize, v: f32) -> f64 {
        let decoded = f64::from(k::decode_velocity_deg(v, self.velocity_wrapped));
        self.sign[i] * (decoded / self.velocity_scale).to_radians()
    }

    /// Joint `i`'s vendor torque → URDF [N·m] (and back: the sign is its own inverse).
    #[inline]
    pub fn torque(&self, i: usize, tau: f64) -> f64 {
        self.sign[i] * tau
    }

    /// Fills the vendor's 70-float command: joint torques [N·m] in the first `n` entries, the
    /// rest 0. Refuses (`cmd` then all 0) a `tau` of another length than `n`
    /// ([`VendorError::REFUSED_LENGTH`]) or a value not finite as an `f32` (NaN, ±inf, or beyond
    /// `f32::MAX`: [`VendorError::REFUSED_NON_FINITE`]).
    #[inline]
    pub fn command(&self, tau: &[f64], cmd: &mut [f32; COMMAND_SIZE]) -> Result<(), VendorError> {
        *cmd = [0.0; COMMAND_SIZE];
        let refuse = |code| VendorError {
            call: "SendAngularTorqueCommand",
            code,
        };
        if tau.len() != self.n {
            return Err(refuse(VendorError::REFUSED_LENGTH));
        }
        for (i, (c, &t)) in cmd.iter_mut().zip(tau).enumerate() {
            let v = self.torque(i, t) as f32;
            if !v.is_finite() {
                *cmd = [0.0; COMMAND_SIZE];
                return Err(refuse(VendorError::REFUSED_NON_FINITE));
            }
            *c = v;
        }
        Ok(())
    }
}

/// A per-joint firmware limit as the vendor's 70 floats: the `n` joints' values, the unused
/// actuator slots up to [`MAX_ACTUATORS`] the largest of them (what the firmware does with a 0
/// limit on a slot without an actuator is not known), the rest 0. Refused without calling the
/// vendor: another length than `n` ([`VendorError::REFUSED_LENGTH`]), a value not finite as an
/// `f32` ([`VendorError::REFUSED_NON_FINITE`]).
pub fn firmware_vector(
    call: &'static str,
    src: &[f64],
    n: usize,
) -> Result<[f32; COMMAND_SIZE], VendorError> {
    if src.len() != n || n == 0 || n > MAX_ACTUATORS {
        return Err(VendorError {
            call,
            code: VendorError::REFUSED_LENGTH,
        });
    }
    let mut a = [0.0f32; COMMAND_SIZE];
    for (d, &s) in a.iter_mut().zip(src) {
        *d = s as f32;
        if !d.is_finite() {
            return Err(VendorError {
                call,
                code: VendorError::REFUSED_NON_FINITE,
            });
        }
    }
    let largest = a[..n].iter().copied().fold(f32::MIN, f32::max);
    for d in &mut a[n..MAX_ACTUATORS] {
        *d = largest;
    }
    Ok(a)
}

/// Raw readings in the vendor's units, for `check`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct VendorReading {
    /// `GetAngularPosition` [°].
    pub angle_deg: [f32; MAX_ACTUATORS],
    /// `GetAngularVelocity` [°/s], as reported (encoded if the arm wraps).
    pub velocity_deg_s: [f32; MAX_ACTUATORS],
    /// `GetAngularForce` [N·m] (gravity included).
    pub torque: [f32; MAX_ACTUATORS],
    /// `GetAngularForceGravityFree` [N·m].
    pub torque_gravity_free: [f32; MAX_ACTUATORS],
}

/// Switches the arm to position mode from a drop guard or a panic hook: a copy of the
/// `SwitchTrajectoryTorque` function pointer. Two prohibitions (not enforced): never after the
/// [`KinovaArm`] it came from was dropped (the API is closed then; calling into a closed vendor
/// API is undefined), and never from a signal handler (the vendor's library, and the stand-in's
/// mutex, are not async-signal-safe: an interrupted call would deadlock). serve's guard and hook
/// live inside the arm's lifetime, and its signal handlers only set flags.
#[derive(Clone, Copy)]
pub struct PositionSwitch(k::IntArgFn);

impl core::fmt::Debug for PositionSwitch {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("PositionSwitch")
    }
}

impl PositionSwitch {
    /// `SwitchTrajectoryTorque(POSITION)`: the vendor's return code (1 = done).
    pub fn engage(&self) -> i32 {
        // SAFETY: the pointer is the leaked library's `SwitchTrajectoryTorque`, `int f(int)`.
        unsafe { (self.0)(k::POSITION) }
    }
}

/// The arm over the vendor's API. Dropping it switches to position mode, stops the control API
/// and closes the API.
#[derive(Debug)]
pub struct KinovaArm {
    session: Session,
    conv: Conventions,
    identity: Identity,
    buf: AngularPosition,
    cmd: [f32; COMMAND_SIZE],
}

impl KinovaArm {
    /// Who the arm is.
    pub fn identity(&self) -> &Identity {
        &self.identity
    }

    /// The conventions in use.
    pub fn conventions(&self) -> &Conventions {
        &self.conv
    }

    fn v(&self) -> &'static Vendor {
        self.session.v
    }

    /// One `GetAngular*` call into the arm's buffer, returning the seven actuator values.
    #[inline]
    fn get(
        &mut self,
        call: &'static str,
        f: k::GetAngularFn,
    ) -> Result<[f32; MAX_ACTUATORS], VendorError> {
        // SAFETY: `buf` is a valid, writable `AngularPosition` (repr(C), the 40 bytes the call
        // fills).
        rcheck(call, unsafe { f(&mut self.buf) })?;
        Ok(self.buf.Actuators.to_array())
    }

    /// Sets the firmware's own limits: `SetTorqueControlType(DIRECTTORQUE)`, `SetGravityType`,
    /// `SetTorqueSafetyFactor`, `SetTorqueCommandMax` [N·m], `SetActuatorMaxVelocity` [°/s],
    /// `SetTorqueInactivityType(0)` (back to position mode, not the Jaco 2's default of zero
    /// torque in torque mode), `SetTorqueInactivityTimeMainController` [ms]. Per-joint vectors
    /// as [`firmware_vector`] makes them (refused without a call if their length is not `n`).
    pub fn apply_firmware_limits(&mut self, fw: &FirmwareConfig) -> Result<(), VendorError> {
        let v = self.v();
        let n = self.conv.n;
        let fill = |call, src: &[f64]| firmware_vector(call, src, n);
        let gravity = fw.gravity_type().ok_or(VendorError {
            call: "SetGravityType",
            code: VendorError::REFUSED_NON_FINITE,
        })?;
        // SAFETY (each call below): `int f(int)` / `int f(float)` with a plain value, or
        // `int f(float[70])` with a pointer to 70 floats that lives across the call.
        unsafe {
            rcheck(
                "SetTorqueControlType",
                (v.set_torque_control_type)(k::DIRECTTORQUE),
            )?;
            rcheck("SetGravityType", (v.set_gravity_type)(gravity))?;
            rcheck(
                "SetTorqueSafetyFactor",
                (v.set_torque_safety_factor)(fw.torque_safety_factor as f32),
            )?;
            let mut a = fill("SetTorqueCommandMax", &fw.torque_command_max)?;
            rcheck(
                "SetTorqueCommandMax",
                (v.set_torque_command_max)(a.as_mut_ptr()),
            )?;
            let mut a = fill("SetActuatorMaxVelocity", &fw.actuator_max_velocity_deg_s)?;
            rcheck(
                "SetActuatorMaxVelocity",
                (v.set_actuator_max_velocity)(a.as_mut_ptr()),
            )?;
            // Type 0: after the inactivity time the arm returns to position mode. The Jaco 2's
            // default (1) only zeroes the torque and stays in torque mode, floating on the gravity
            // compensation: no protection when the bridge dies (docs/kinova_jaco2_sdk.md).
            rcheck(
                "SetTorqueInactivityType",
                (v.set_torque_inactivity_type)(k::INACTIVITY_POSITION),
            )?;
            rcheck(
                "SetTorqueInactivityTimeMainController",
                (v.set_torque_inactivity_time)(fw.torque_inactivity_ms),
            )?;
        }
        Ok(())
    }

    /// A handle that switches the arm to position mode (for the drop guard and the panic hook).
    pub fn position_switch(&self) -> PositionSwitch {
        PositionSwitch(self.v().switch_trajectory_torque)
    }

    /// `GetAngularForceGravityFree` in the URDF's sign [N·m], `n` entries of `out`.
    pub fn read_gravity_free(&mut self, out: &mut [f64]) -> Result<(), VendorError> {
        let a = self.get(
            "GetAngularForceGravityFree",
            self.v().get_angular_force_gravity_free,
        )?;
        for (i, (o, &t)) in out.iter_mut().zip(&a).take(self.conv.n).enumerate() {
            *o = self.conv.torque(i, f64::from(t));
        }
        Ok(())
    }

    /// `GetAngularCommand` in the vendor's units (what the base is executing: in torque mode the
    /// torque command in force [N·m], in position mode the pose it holds [°]).
    pub fn read_command_raw(&mut self) -> Result<[f32; MAX_ACTUATORS], VendorError> {
        self.get("GetAngularCommand", self.v().get_angular_command)
    }

    /// `GetSystemErrorCount`: the errors the base has recorded.
    pub fn system_error_count(&mut self) -> Result<u32, VendorError> {
        let mut n: core::ffi::c_uint = 0;
        // SAFETY: `n` is a valid, writable unsigned int.
        rcheck("GetSystemErrorCount", unsafe {
            (self.v().get_system_error_count)(&mut n)
        })?;
        Ok(n)
    }

    /// `RefresDevicesList` (sic): has the API look for arms again (`connect` does not need it).
    pub fn refresh_devices_list(&mut self) -> Result<(), VendorError> {
        // SAFETY: no arguments; the API is initialised.
        rcheck("RefresDevicesList", unsafe {
            (self.v().refresh_devices_list)()
        })
    }

    /// Every reading in the vendor's own units (for `check`).
    pub fn read_vendor(&mut self) -> Result<VendorReading, VendorError> {
        let v = self.v();
        Ok(VendorReading {
            angle_deg: self.get("GetAngularPosition", v.get_angular_position)?,
            velocity_deg_s: self.get("GetAngularVelocity", v.get_angular_velocity)?,
            torque: self.get("GetAngularForce", v.get_angular_force)?,
            torque_gravity_free: self.get(
                "GetAngularForceGravityFree",
                v.get_angular_force_gravity_free,
            )?,
        })
    }
}

impl Arm for KinovaArm {
    fn joints(&self) -> usize {
        self.conv.n
    }

    fn read(&mut self, out: &mut ArmReading) -> Result<(), VendorError> {
        let v = self.v();
        let n = self.conv.n;
        out.n = n;
        let c = self.conv;
        let q = self.get("GetAngularPosition", v.get_angular_position)?;
        for (i, (o, &x)) in out.q.iter_mut().zip(&q).take(n).enumerate() {
            *o = c.angle_to_urdf(i, x);
        }
        let qd = self.get("GetAngularVelocity", v.get_angular_velocity)?;
        for (i, (o, &x)) in out.qd.iter_mut().zip(&qd).take(n).enumerate() {
            *o = c.velocity_to_urdf(i, x);
        }
        let tau = self.get("GetAngularForce", v.get_angular_force)?;
        for (i, (o, &x)) in out.tau.iter_mut().zip(&tau).take(n).enumerate() {
            *o = c.torque(i, f64::from(x));
        }
        Ok(())
    }

    fn send_torques(&mut self, tau: &[f64]) -> Result<(), VendorError> {
        self.conv.command(tau, &mut self.cmd)?;
        // SAFETY: `cmd` holds COMMAND_SIZE (70) floats, as `float Command[COMMAND_SIZE]` asks.
        rcheck("SendAngularTorqueCommand", unsafe {
            (self.v().send_angular_torque_command)(self.cmd.as_mut_ptr())
        })
    }

    fn set_mode(&mut self, mode: ArmMode) -> Result<(), VendorError> {
        let m = match mode {
            ArmMode::Position => k::POSITION,
            ArmMode::Torque => k::TORQUE,
        };
        // SAFETY: `int f(int)` with POSITION or TORQUE.
        rcheck("SwitchTrajectoryTorque", unsafe {
            (self.v().switch_trajectory_torque)(m)
        })
    }

    /// Anything but `TORQUE` is reported as position mode: the bridge then sends no torques.
    fn mode(&mut self) -> Result<ArmMode, VendorError> {
        let mut m: c_int = -1;
        // SAFETY: `m` is a valid, writable int.
        rcheck("GetTrajectoryTorqueMode", unsafe {
            (self.v().get_trajectory_torque_mode)(&mut m)
        })?;
        Ok(if m == k::TORQUE {
            ArmMode::Torque
        } else {
            ArmMode::Position
        })
    }

    fn step(&mut self) -> Option<Result<(), VendorError>> {
        let f = self.v().step?;
        // SAFETY: the stand-in's `int ArmlearnStandInStep(int periods)`.
        Some(rcheck(k::STANDIN_STEP_SYMBOL, unsafe { f(1) }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm(offset: Option<Vec<f64>>, sign: Option<Vec<f64>>, wrapped: bool) -> ArmConfig {
        ArmConfig {
            angle_offset_deg: offset,
            sign,
            velocity_wrapped: wrapped,
            ..ArmConfig::defaults("jaco2")
        }
    }

    #[test]
    fn angles_velocities_and_torques_take_offsets_and_signs() {
        let c = Conventions::from_config(
            &arm(
                Some(vec![0.0, -180.0, 10.0, 0.0, 0.0, 0.0]),
                Some(vec![1.0, -1.0, 1.0, 1.0, 1.0, -1.0]),
                true,
            ),
            6,
        )
        .unwrap();
        let pi = std::f64::consts::PI;
        assert!((c.angle_to_urdf(0, 90.0) - pi / 2.0).abs() < 1e-12);
        // Joint 2: sign −1, offset −180°: 270° → −(270 − 180)° = −π/2.
        assert!((c.angle_to_urdf(1, 270.0) + pi / 2.0).abs() < 1e-12);
        assert!((c.urdf_to_angle_deg(1, -pi / 2.0) - 270.0).abs() < 1e-9);
        assert!((c.angle_to_urdf(2, 80.0) - pi / 2.0).abs() < 1e-12);
        // Velocities: 350 °/s encoded is −10 °/s; joint 2's sign flips it.
        assert!((c.velocity_to_urdf(0, 350.0) + 10f64.to_radians()).abs() < 1e-12);
        assert!((c.velocity_to_urdf(1, 350.0) - 10f64.to_radians()).abs() < 1e-12);
        assert!((c.velocity_to_urdf(0, 12.5) - 12.5f64.to_radians()).abs() < 1e-12);
        assert_eq!(c.torque(5, 2.0), -2.0);
        assert_eq!(c.torque(4, 2.0), 2.0);
        let mut cmd = [9.0f32; COMMAND_SIZE];
        c.command(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &mut cmd)
            .unwrap();
        assert_eq!(&cmd[..7], &[1.0, -2.0, 3.0, 4.0, 5.0, -6.0, 0.0]);
        assert!(cmd[7..].iter().all(|&x| x == 0.0));
    }

    #[test]
    fn a_command_of_the_wrong_length_or_not_finite_is_refused_unsent() {
        let c = Conventions::from_config(&arm(None, None, true), 6).unwrap();
        let mut cmd = [9.0f32; COMMAND_SIZE];
        for (tau, code) in [
            (&[1.0; 5][..], VendorError::REFUSED_LENGTH),
            (&[1.0; 7][..], VendorError::REFUSED_LENGTH),
            (
                &[1.0, 1.0, f64::NAN, 1.0, 1.0, 1.0][..],
                VendorError::REFUSED_NON_FINITE,
            ),
            (
                &[1.0, 1.0, 1.0, 1.0, 1.0, f64::INFINITY][..],
                VendorError::REFUSED_NON_FINITE,
            ),
            // Finite as f64, infinite as the f32 the vendor takes.
            (
                &[1.0, 1e39, 1.0, 1.0, 1.0, 1.0][..],
                VendorError::REFUSED_NON_FINITE,
            ),
        ] {
            let e = c.command(tau, &mut cmd).unwrap_err();
            assert_eq!(e.code, code, "{tau:?}");
            assert!(cmd.iter().all(|&x| x == 0.0), "{tau:?}: {cmd:?}");
            assert!(
                e.to_string()
                    .starts_with("SendAngularTorqueCommand not called: the bridge refused"),
                "{e}"
            );
        }
    }

    #[test]
    fn firmware_vectors_fill_the_unused_actuators_with_the_largest_value() {
        let a = firmware_vector("SetTorqueCommandMax", &[1.0, 4.0, 2.0, 1.0, 1.0, 1.0], 6).unwrap();
        assert_eq!(&a[..7], &[1.0, 4.0, 2.0, 1.0, 1.0, 1.0, 4.0]);
        assert!(a[7..].iter().all(|&x| x == 0.0));
        let e = firmware_vector("SetTorqueCommandMax", &[1.0; 5], 6).unwrap_err();
        assert_eq!(e.code, VendorError::REFUSED_LENGTH);
        assert_eq!(e.call, "SetTorqueCommandMax");
        let e = firmware_vector(
            "SetActuatorMaxVelocity",
            &[1.0, 1.0, 1.0, 1.0, 1.0, 1e40],
            6,
        )
        .unwrap_err();
        assert_eq!(e.code, VendorError::REFUSED_NON_FINITE);
    }

    #[test]
    fn a_null_symbol_address_is_no_function() {
        // SAFETY: `VoidFn` is a pointer-sized `unsafe extern "C" fn`; the null address is
        // refused before anything could call it, and a real address is only converted.
        assert!(unsafe { fn_from_address::<k::VoidFn>(core::ptr::null_mut()) }.is_none());
        extern "C" fn one() -> c_int {
            1
        }
        let f: k::VoidFn = one;
        // SAFETY: the address of `one`, whose signature is `VoidFn`'s.
        let g = unsafe { fn_from_address::<k::VoidFn>(f as *mut core::ffi::c_void) }.unwrap();
        // SAFETY: `one` takes nothing and returns 1.
        assert_eq!(unsafe { g() }, 1);
    }

    #[test]
    fn an_empty_sdk_folder_is_the_current_one() {
        let e = Vendor::load(Path::new(""), "no_such_kinova_library.so").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("library not found: ./no_such_kinova_library.so"),
            "{e}"
        );
    }

    #[test]
    fn a_firmware_reporting_half_the_velocity_is_scaled_back() {
        let mut a = arm(None, Some(vec![1.0, -1.0, 1.0, 1.0, 1.0, 1.0]), true);
        a.reported_velocity_scale = Some(0.5);
        let c = Conventions::from_config(&a, 6).unwrap();
        // 10 °/s reported is 20 °/s; 350 encoded is −10 reported, −20 true; joint 2 flips it.
        assert!((c.velocity_to_urdf(0, 10.0) - 20f64.to_radians()).abs() < 1e-12);
        assert!((c.velocity_to_urdf(0, 350.0) + 20f64.to_radians()).abs() < 1e-12);
        assert!((c.velocity_to_urdf(1, 350.0) - 20f64.to_radians()).abs() < 1e-12);
        a.reported_velocity_scale = Some(0.0);
        assert!(Conventions::from_config(&a, 6).is_err());
    }

    #[test]
    fn unwrapped_velocities_are_taken_as_they_are() {
        let c = Conventions::from_config(&arm(None, None, false), 6).unwrap();
        assert!((c.velocity_to_urdf(0, 350.0) - 350f64.to_radians()).abs() < 1e-9);
    }

    #[test]
    fn conventions_that_do_not_fit_are_refused() {
        let e = Conventions::from_config(&arm(Some(vec![0.0; 5]), None, true), 6).unwrap_err();
        assert!(
            e.to_string().contains("arm.angle_offset_deg has 5 entries"),
            "{e}"
        );
        let e = Conventions::from_config(
            &arm(None, Some(vec![1.0, 1.0, 0.0, 1.0, 1.0, 1.0]), true),
            6,
        )
        .unwrap_err();
        assert!(e.to_string().contains("arm.sign[2]"), "{e}");
        assert!(Conventions::from_config(&arm(None, None, true), 8).is_err());
    }

    #[test]
    fn a_folder_without_the_library_is_library_not_found() {
        let dir = tempfile::tempdir().unwrap();
        let e = Vendor::load(dir.path(), DEFAULT_LIBRARY).unwrap_err();
        let want = format!(
            "library not found: {}/USBCommandLayerUbuntu.so (give the Kinova SDK folder with --sdk or KINOVA_SDK_DIR, and the command layer's file name with --library)",
            dir.path().display()
        );
        assert_eq!(e.to_string(), want);
        assert_eq!(e.exit_code(), 2);
    }

    #[test]
    fn a_library_without_the_api_names_the_first_missing_symbol() {
        let dir = Path::new("/lib/x86_64-linux-gnu");
        if !dir.join("libc.so.6").is_file() {
            panic!("this test needs /lib/x86_64-linux-gnu/libc.so.6");
        }
        let e = Vendor::load(dir, "libc.so.6").unwrap_err();
        assert_eq!(
            e.to_string(),
            "symbol missing: `InitAPI` in /lib/x86_64-linux-gnu/libc.so.6 (is it the Kinova Gen2 command layer, USBCommandLayerUbuntu.so?)"
        );
        assert_eq!(e.exit_code(), 2);
    }

    #[test]
    fn a_file_that_is_no_library_is_a_load_failure_with_dlerror_text() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(DEFAULT_LIBRARY), b"not an ELF file").unwrap();
        let e = Vendor::load(dir.path(), DEFAULT_LIBRARY).unwrap_err();
        let s = e.to_string();
        assert!(
            s.starts_with(&format!(
                "cannot load {}/USBCommandLayerUbuntu.so: ",
                dir.path().display()
            )),
            "{s}"
        );
        // dlerror's own words.
        assert!(
            s.contains("invalid ELF header") || s.contains("file too short"),
            "{s}"
        );
    }

    #[test]
    fn start_up_codes_say_what_to_do() {
        let e = BridgeError::Vendor {
            error: VendorError {
                call: "InitAPI",
                code: 1015,
            },
        };
        assert!(
            e.to_string()
                .starts_with("InitAPI returned 1015 (ERROR_NO_DEVICE_FOUND): no arm found on USB"),
            "{e}"
        );
        let e = BridgeError::Vendor {
            error: VendorError {
                call: "InitAPI",
                code: 2002,
            },
        };
        let s = e.to_string();
        assert!(s.starts_with("InitAPI returned 2002 (ERROR_LOAD_COMM_DLL): the command layer could not load the communication layer USBCommLayerUbuntu.so or libusb-1.0"), "{s}");
        assert!(
            s.contains("LD_LIBRARY_PATH") && s.contains("libusb-1.0-0"),
            "{s}"
        );
        let e = BridgeError::Vendor {
            error: VendorError {
                call: "GetDevices",
                code: 1022,
            },
        };
        assert!(
            e.to_string()
                .starts_with("GetDevices returned 1022 (ERROR_COMM_TIMEOUT): "),
            "{e}"
        );
        let e = BridgeError::WrongModel {
            serial: "PJ1".into(),
            model: "m".into(),
            device_type: 8,
            expected: 3,
        };
        assert!(e.to_string().contains("DeviceType 8") && e.to_string().contains("expects 3"));
        let e = BridgeError::SerialNotFound {
            serial: "X".into(),
            found: vec!["PJ1".into(), "PJ2".into()],
        };
        assert_eq!(e.to_string(), "no arm with serial \"X\": found PJ1, PJ2");
    }

    #[test]
    fn device_types_map_to_the_shipped_models() {
        assert_eq!(model_for_device_type(3), Some("jaco2"));
        assert_eq!(model_for_device_type(8), Some("jaco2_7dof"));
        assert_eq!(model_for_device_type(5), None);
    }
}
