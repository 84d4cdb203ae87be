//! `jaco-bridge check`: a user's first sanity check of the conventions, signs and offsets. Loads
//! the SDK, finds the arm, reads its identity, angles, velocities and torques, and sets the
//! measured joint torques beside the gravity torques our robot model predicts at that pose.
//!
//! It never moves the arm: no `SwitchTrajectoryTorque(TORQUE)`, no torque command, no firmware
//! setting; the arm stays in the position mode it holds itself in.
//!
//! Which channel is compared: `GetAngularForce`, the total joint torque the actuators measure,
//! gravity included (in position mode at rest it is the torque that holds the arm up, the model's
//! g(q)). In torque mode the base compensates gravity itself, but that changes what is commanded,
//! not what is measured. `GetAngularForceGravityFree` (the measured torque less the firmware's
//! own gravity estimate) is shown too: near 0 at rest when the firmware's gravity parameters fit.

use std::fmt;
use std::path::{Path, PathBuf};

use kinova_api::MAX_ACTUATORS;

use crate::arm::{Arm, ArmMode};
use crate::config::{ArmConfig, BridgeConfig};
use crate::vendor::{
    BridgeError, Conventions, Identity, Vendor, VendorReading, model_for_device_type,
};

/// A joint's measured torque disagrees with the model's gravity torque when
/// |τ_measured − g| > [`TOLERANCE_ABS`] + [`TOLERANCE_REL`] · |g|: chosen, not measured, to pass
/// a model whose inertials are solid-cylinder approximations (the model file says so) and torque
/// sensors with an offset of about a newton-metre, and to catch a sign flip (measured ≈ −g) or an
/// angle offset (g of the wrong pose) wherever the gravity torque is larger than a few N·m.
pub const TOLERANCE_ABS: f64 = 2.0;
/// The relative part of the tolerance [1].
pub const TOLERANCE_REL: f64 = 0.25;

/// Whether a measured torque disagrees with the model's [N·m].
pub fn disagrees(measured: f64, model: f64) -> bool {
    let d = (measured - model).abs();
    // A non-finite reading disagrees.
    d.is_nan() || d > TOLERANCE_ABS + TOLERANCE_REL * model.abs()
}

/// What `check` found.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckReport {
    /// The library loaded.
    pub library: PathBuf,
    /// Who the arm is.
    pub identity: Identity,
    /// The robot model's name (`jaco2`, or a file).
    pub model: String,
    /// Where the conventions came from: the profile file, or `None` for the defaults.
    pub profile: Option<String>,
    /// The conventions used.
    pub conventions: Conventions,
    /// Joints (the model's).
    pub joints: usize,
    /// The mode the base reports.
    pub mode: ArmMode,
    /// Raw readings, the vendor's units.
    pub raw: VendorReading,
    /// Joint angles, URDF [rad].
    pub q: Vec<f64>,
    /// Joint velocities, URDF [rad/s].
    pub qd: Vec<f64>,
    /// Measured joint torques (`GetAngularForce`, gravity included), URDF sign [N·m].
    pub tau: Vec<f64>,
    /// `GetAngularForceGravityFree`, URDF sign [N·m].
    pub tau_gravity_free: Vec<f64>,
    /// The model's gravity torque g(q) [N·m].
    pub gravity: Vec<f64>,
    /// Joints (0-based) whose measured torque disagrees with g(q) ([`disagrees`]).
    pub disagreeing: Vec<usize>,
    /// Joints (0-based) outside the model's position limits (an angle offset, or the wrong model).
    pub outside_limits: Vec<usize>,
}

impl CheckReport {
    /// Every joint's torque agrees with the model and every angle is inside its limits.
    pub fn agrees(&self) -> bool {
        self.disagreeing.is_empty() && self.outside_limits.is_empty()
    }
}

/// Runs the check: loads `sdk/library`, connects (the profile's `[arm]`, or the defaults and the
/// shipped model of the arm's DeviceType without one; `serial` overrides the profile's), reads
/// once, compares. Never moves the arm.
pub fn run(
    sdk: &Path,
    library: &str,
    cfg: Option<&BridgeConfig>,
    serial: Option<&str>,
) -> Result<CheckReport, BridgeError> {
    let vendor = Vendor::load(sdk, library)?;
    let mut arm_cfg = match cfg {
        Some(c) => c.arm.clone(),
        // The model is chosen from the DeviceType once connected: read all seven actuators,
        // expect no DeviceType (no model named yet).
        None => ArmConfig::defaults(""),
    };
    if let Some(s) = serial {
        arm_cfg.serial = Some(s.to_string());
    }
    let read_joints = cfg.map_or(MAX_ACTUATORS, BridgeConfig::joints);
    let mut arm = vendor.connect(&arm_cfg, read_joints)?;
    let identity = arm.identity().clone();
    let (model, model_name) = match cfg {
        Some(c) => (c.model()?, c.arm.model.clone()),
        None => {
            let name = model_for_device_type(identity.device_type).ok_or_else(|| {
                BridgeError::UnknownDeviceType {
                    serial: identity.serial.clone(),
                    device_type: identity.device_type,
                }
            })?;
            arm_cfg.model = name.to_string();
            let m = robot_model::builtin::load(name)
                .map_err(|e| BridgeError::Conventions(format!("the shipped model {name}: {e}")))?;
            (m, name.to_string())
        }
    };
    let n = model.nq();
    let conventions = Conventions::from_config(&arm_cfg, n)?;
    let vendor_err = |error| BridgeError::Vendor { error };
    let mode = arm.mode().map_err(vendor_err)?;
    let raw = arm.read_vendor().map_err(vendor_err)?;
    let c = &conventions;
    let q: Vec<f64> = (0..n)
        .map(|i| c.angle_to_urdf(i, raw.angle_deg[i]))
        .collect();
    let qd: Vec<f64> = (0..n)
        .map(|i| c.velocity_to_urdf(i, raw.velocity_deg_s[i]))
        .collect();
    let tau: Vec<f64> = (0..n)
        .map(|i| c.torque(i, f64::from(raw.torque[i])))
        .collect();
    let tau_gravity_free: Vec<f64> = (0..n)
        .map(|i| c.torque(i, f64::from(raw.torque_gravity_free[i])))
        .collect();
    let mut gravity = vec![0.0; n];
    let mut data = model.create_data();
    model
        .gravity_torque(&mut data, &q, &mut gravity)
        .map_err(|e| {
            BridgeError::Conventions(format!(
                "the model's gravity torque at the arm's pose q = {q:?} rad: {e}"
            ))
        })?;
    let disagreeing = (0..n).filter(|&i| disagrees(tau[i], gravity[i])).collect();
    let outside_limits = model
        .joints
        .iter()
        .enumerate()
        .filter(|(i, j)| {
            j.position_limit
                .is_some_and(|[lo, hi]| !(lo..=hi).contains(&q[*i]))
        })
        .map(|(i, _)| i)
        .collect();
    Ok(CheckReport {
        library: vendor.path().to_path_buf(),
        identity,
        model: model_name,
        profile: cfg.map(|c| c.file.clone()),
        conventions,
        joints: n,
        mode,
        raw,
        q,
        qd,
        tau,
        tau_gravity_free,
        gravity,
        disagreeing,
        outside_limits,
    })
}

fn version(v: &[i32; 3]) -> String {
    format!("{}.{}.{}", v[0], v[1], v[2])
}

fn joint_list(js: &[usize]) -> String {
    js.iter()
        .map(|j| (j + 1).to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let id = &self.identity;
        writeln!(f, "library: {}", self.library.display())?;
        writeln!(
            f,
            "arm: serial {}, model {:?}, DeviceType {}, firmware {}",
            id.serial,
            id.model,
            id.device_type,
            version(&id.firmware)
        )?;
        writeln!(f, "API version: {}", version(&id.api_version))?;
        match &self.profile {
            Some(p) => writeln!(
                f,
                "robot model: {} ({} joints), conventions from the profile {p}",
                self.model, self.joints
            )?,
            None => writeln!(
                f,
                "robot model: {} ({} joints) for DeviceType {} (no profile: velocities decoded as wrapped and taken as true (scale 1), no angle offsets, no sign flips; give --config to use a profile's)",
                self.model, self.joints, id.device_type
            )?,
        }
        writeln!(
            f,
            "mode: {} (check never moves the arm)",
            match self.mode {
                ArmMode::Position => "position",
                ArmMode::Torque => "torque",
            }
        )?;
        if self.mode == ArmMode::Torque {
            writeln!(
                f,
                "warning: the arm was found in torque mode (a program left it there, e.g. a bridge that was killed): check switches it to position mode, which holds the pose, when it closes the API"
            )?;
        }
        writeln!(
            f,
            "joint  angle [°]   q [rad]   vel raw [°/s]  q̇ [rad/s]  τ measured [N·m]  g(q) model [N·m]  τ − g [N·m]  τ gravity-free [N·m]"
        )?;
        for i in 0..self.joints {
            let mark = if self.disagreeing.contains(&i) {
                "  DISAGREES"
            } else if self.outside_limits.contains(&i) {
                "  OUTSIDE LIMITS"
            } else {
                ""
            };
            writeln!(
                f,
                "{:>5}  {:>9.3}  {:>8.4}  {:>13.3}  {:>9.4}  {:>16.3}  {:>16.3}  {:>11.3}  {:>20.3}{mark}",
                i + 1,
                self.raw.angle_deg[i],
                self.q[i],
                self.raw.velocity_deg_s[i],
                self.qd[i],
                self.tau[i],
                self.gravity[i],
                self.tau[i] - self.gravity[i],
                self.tau_gravity_free[i],
            )?;
        }
        writeln!(
            f,
            "compared: GetAngularForce (the measured joint torque, gravity included) with the model's gravity torque g(q) at the measured pose; tolerance {TOLERANCE_ABS} N·m + {}% of |g|. τ gravity-free is GetAngularForceGravityFree (the firmware's own gravity estimate removed; near 0 at rest).",
            TOLERANCE_REL * 100.0
        )?;
        if !self.outside_limits.is_empty() {
            writeln!(
                f,
                "joint {} outside the model's position limits: an angle offset (arm.angle_offset_deg) or the wrong model",
                joint_list(&self.outside_limits)
            )?;
        }
        if self.disagreeing.is_empty() {
            writeln!(
                f,
                "result: the measured torques agree with the model on all {} joints",
                self.joints
            )
        } else {
            writeln!(
                f,
                "result: joint {} disagree with the model: a sign problem shows as τ ≈ −g (arm.sign), an angle offset as g of another pose (arm.angle_offset_deg); a joint whose g is small tells little, so rerun at another pose",
                joint_list(&self.disagreeing)
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sign_flip_disagrees_and_a_small_error_does_not() {
        assert!(!disagrees(19.0, 19.2));
        assert!(!disagrees(0.5, 0.0));
        assert!(disagrees(-19.0, 19.2));
        assert!(disagrees(5.4 - 4.0, 5.4 + 4.0));
        assert!(disagrees(f64::NAN, 1.0));
    }

    #[test]
    fn the_report_names_the_channel_and_the_disagreeing_joints() {
        let arm = ArmConfig::defaults("jaco2");
        let r = CheckReport {
            library: PathBuf::from("sdk/USBCommandLayerUbuntu.so"),
            identity: Identity {
                serial: "PJ00000001".into(),
                model: "Jaco2".into(),
                firmware: [6, 2, 5],
                device_type: 3,
                api_version: [5, 2, 0],
            },
            model: "jaco2".into(),
            profile: None,
            conventions: Conventions::from_config(&arm, 2).unwrap(),
            joints: 2,
            mode: ArmMode::Position,
            raw: VendorReading::default(),
            q: vec![0.0, 1.0],
            qd: vec![0.0, 0.0],
            tau: vec![0.0, -19.0],
            tau_gravity_free: vec![0.0, 0.0],
            gravity: vec![0.0, 19.0],
            disagreeing: vec![1],
            outside_limits: vec![],
        };
        let s = r.to_string();
        assert!(
            s.contains("serial PJ00000001") && s.contains("firmware 6.2.5"),
            "{s}"
        );
        assert!(s.contains("API version: 5.2.0"), "{s}");
        assert!(
            s.contains("GetAngularForce (the measured joint torque, gravity included)"),
            "{s}"
        );
        assert!(s.contains("result: joint 2 disagree"), "{s}");
        assert!(
            s.lines()
                .any(|l| l.starts_with("    2") && l.ends_with("DISAGREES")),
            "{s}"
        );
        assert!(!r.agrees());
    }
}
