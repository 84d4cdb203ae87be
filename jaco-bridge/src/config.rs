//! The bridge's profile (`config/jaco2_real.toml`): which arm, its conventions, the safety limits
//! the bridge enforces every cycle, and the limits it sets in the arm's firmware at start-up.
//!
//! Units: the bridge's own limits are SI (rad, rad/s, N·m, m, ms); the firmware's are the
//! vendor's (N·m, °/s, ms), as the vendor's calls take them.
//!
//! [`BridgeConfig::load`] reads and validates a profile: unknown keys are refused, every vector
//! has one entry per joint of the robot model, every limit is finite and positive, the torque
//! and speed limits stay within the model's, the firmware's torque maximum covers the bridge's.
//! An error names the file, the line, the field and the value ([`ConfigError`]).

use std::path::{Path, PathBuf};

use robot_model::ChainModel;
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
    /// The folder of the profile file: a relative `arm.model` path is relative to it (set by
    /// [`BridgeConfig::load`] / [`BridgeConfig::parse`], not read from the file).
    #[serde(skip)]
    pub dir: PathBuf,
    /// The profile file as named (set by [`BridgeConfig::load`] / [`BridgeConfig::parse`]).
    #[serde(skip)]
    pub file: String,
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
    /// The `KinovaDevice.DeviceType` the arm must report; an arm of another type is refused at
    /// start-up. Default: the type of a shipped `model` (`jaco2` 3, `jaco2_7dof` 8,
    /// [`device_type_of_model`]); required with a model file.
    #[serde(default)]
    pub device_type: Option<i32>,
    /// Whether the arm reports velocities as 0..180 (positive) and 360..181 (negative) °/s.
    pub velocity_wrapped: bool,
    /// The factor the firmware applies to the velocities it reports: reported = scale · true, so
    /// the bridge divides by it (default 1; the real Jaco 2 reports about half, 0.5).
    #[serde(default)]
    pub reported_velocity_scale: Option<f64>,
    /// Per joint, URDF q = sign · (vendor angle + offset) · π/180 [°] (default 0).
    #[serde(default)]
    pub angle_offset_deg: Option<Vec<f64>>,
    /// Per joint, +1 or −1 (default +1); also applies to velocities and torques.
    #[serde(default)]
    pub sign: Option<Vec<f64>>,
}

/// The `KinovaDevice.DeviceType` of a shipped robot model (the vendor's `ROBOT_TYPE` as
/// kinova-ros's `KinovaTypes.h` numbers it: 3 JACOV2_6DOF_SERVICE, the j2n6s300; 8
/// SPHERICAL_7DOF_SERVICE, the j2s7s300); `None` for other names and model files. Type 6
/// (JACOV2_6DOF_ASSISTIVE) is not mapped: that it has the j2n6s300's kinematics is not verified,
/// so such an arm needs a profile that says `device_type = 6`.
pub fn device_type_of_model(model: &str) -> Option<i32> {
    match model {
        "jaco2" => Some(3),
        "jaco2_7dof" => Some(8),
        _ => None,
    }
}

/// The shipped robot model of a DeviceType (the inverse of [`device_type_of_model`]).
pub fn shipped_model_of_device_type(device_type: i32) -> Option<&'static str> {
    match device_type {
        3 => Some("jaco2"),
        8 => Some("jaco2_7dof"),
        _ => None,
    }
}

impl ArmConfig {
    /// The DeviceType the arm must report: `device_type`, else the shipped model's
    /// ([`device_type_of_model`]); `None` only for a model file without `device_type` (which a
    /// loaded profile refuses).
    pub fn expected_device_type(&self) -> Option<i32> {
        self.device_type
            .or_else(|| device_type_of_model(&self.model))
    }

    /// The conventions `check` assumes without a profile: `model`, velocities in the wrapped
    /// encoding (kinova-ros's default), no offsets, no sign flips, any device type.
    pub fn defaults(model: &str) -> Self {
        Self {
            model: model.to_string(),
            serial: None,
            library: None,
            device_type: None,
            velocity_wrapped: true,
            reported_velocity_scale: None,
            angle_offset_deg: None,
            sign: None,
        }
    }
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

impl FirmwareConfig {
    /// `SetGravityType`'s argument for [`FirmwareConfig::gravity`] (`None` if it is neither
    /// `"manual_input"` nor `"optimal"`; a loaded profile always has one).
    pub fn gravity_type(&self) -> Option<i32> {
        match self.gravity.as_str() {
            "manual_input" => Some(kinova_api::MANUAL_INPUT),
            "optimal" => Some(kinova_api::OPTIMAL),
            _ => None,
        }
    }
}

/// The longest stale-command time accepted [ms]: a second without a command is far beyond any
/// controller's hiccup; longer is a typo.
pub const MAX_STALE_COMMAND_MS: f64 = 1000.0;
/// The shortest stale-command time accepted [ms]: two periods of the 100 Hz loop.
pub const MIN_STALE_COMMAND_MS: f64 = 20.0;
/// The shortest firmware torque-inactivity time accepted [ms]: three base periods (the bridge's
/// grid and the base loop's drift against each other by up to a period).
pub const MIN_TORQUE_INACTIVITY_MS: i32 = 30;
/// The longest firmware torque-inactivity time accepted [ms]: the firmware's fallback must come
/// soon after the bridge died.
pub const MAX_TORQUE_INACTIVITY_MS: i32 = 2000;

/// The largest `arm.reported_velocity_scale` accepted [1]: a firmware reporting velocities more
/// than ten times too fast is a typo.
pub const MAX_VELOCITY_SCALE: f64 = 10.0;

/// A profile that cannot be used: the file, the line (0 when the field is not written in the
/// file), the field (`limits.torque_max[1]`) and what is wrong, with the value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}:{line}: {field}: {message}")]
pub struct ConfigError {
    /// The profile's path as given.
    pub file: String,
    /// 1-based line of the field (or of its table), 0 if neither is in the file.
    pub line: usize,
    /// The dotted field path.
    pub field: String,
    /// What is wrong, naming the value.
    pub message: String,
}

impl BridgeConfig {
    /// Reads, parses and validates a profile.
    pub fn load(path: &Path) -> Result<BridgeConfig, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: file.clone(),
            line: 0,
            field: String::new(),
            message: format!("cannot read the profile: {e}"),
        })?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::parse(&text, &file, &dir)
    }

    /// Parses and validates profile text; `file` names it in errors, `dir` is the folder a
    /// relative `arm.model` path is taken from.
    pub fn parse(text: &str, file: &str, dir: &Path) -> Result<BridgeConfig, ConfigError> {
        let mut cfg: BridgeConfig = toml::from_str(text).map_err(|e| {
            let line = e.span().map_or(0, |s| line_of_offset(text, s.start));
            ConfigError {
                file: file.to_string(),
                line,
                field: field_on_line(text, line),
                message: e.message().trim().to_string(),
            }
        })?;
        cfg.dir = dir.to_path_buf();
        cfg.file = file.to_string();
        let v = Validator { text, file };
        let model = cfg.model().map_err(|e| v.err("arm.model", e.message))?;
        v.validate(&cfg, &model)?;
        Ok(cfg)
    }

    /// The robot model `arm.model` names (a shipped one, or a file relative to the profile).
    /// The error names only the field and the model's error (no line: see [`BridgeConfig::load`],
    /// which has already loaded it once).
    pub fn model(&self) -> Result<ChainModel, ConfigError> {
        robot_model::builtin::load_by_name_or_path(&self.arm.model, &self.dir, None).map_err(|e| {
            ConfigError {
                file: String::new(),
                line: 0,
                field: "arm.model".into(),
                message: format!("{:?}: {e}", self.arm.model),
            }
        })
    }

    /// The joints of the model (= the length of every per-joint vector of a loaded profile).
    pub fn joints(&self) -> usize {
        self.limits.torque_max.len()
    }
}

/// 1-based line of a byte offset.
fn line_of_offset(text: &str, offset: usize) -> usize {
    let mut end = offset.min(text.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    text[..end].matches('\n').count() + 1
}

/// `table.key` of the key written on `line` (1-based), for parse errors; the table alone for a
/// header, a comment or a continuation line.
fn field_on_line(text: &str, line: usize) -> String {
    let mut table = String::new();
    for (i, l) in text.lines().enumerate() {
        let t = l.trim();
        if let Some(rest) = t.strip_prefix('[') {
            table = rest.split(']').next().unwrap_or("").trim().to_string();
        }
        if i + 1 == line {
            let key = t.split('=').next().unwrap_or("").trim();
            let bare = !key.is_empty()
                && t.contains('=')
                && key
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
            return match (bare, table.is_empty()) {
                (true, true) => key.to_string(),
                (true, false) => format!("{table}.{key}"),
                (false, _) => table,
            };
        }
    }
    table
}

struct Validator<'a> {
    text: &'a str,
    file: &'a str,
}

impl Validator<'_> {
    /// The line of `field` (`limits.torque_max[2]`): the element's, else the key's, else its
    /// table's; 0 if none is written.
    fn line(&self, field: &str) -> usize {
        let Ok(doc) = toml::de::DeTable::parse(self.text) else {
            return 0;
        };
        let root = toml::de::DeValue::Table(doc.into_inner());
        let mut cur = &root;
        let mut line = 0;
        for part in field.split('.') {
            let (key, index) = match part.split_once('[') {
                Some((k, rest)) => (k, rest.trim_end_matches(']').parse::<usize>().ok()),
                None => (part, None),
            };
            let Some(v) = cur.get(key) else { break };
            line = line_of_offset(self.text, v.span().start);
            cur = v.get_ref();
            if let Some(i) = index {
                let Some(e) = cur.get(i) else { break };
                line = line_of_offset(self.text, e.span().start);
                cur = e.get_ref();
            }
        }
        line
    }

    fn err(&self, field: &str, message: impl Into<String>) -> ConfigError {
        ConfigError {
            file: self.file.to_string(),
            line: self.line(field),
            field: field.to_string(),
            message: message.into(),
        }
    }

    /// A per-joint vector: `n` entries, each finite and, if `positive`, above 0.
    fn per_joint(
        &self,
        field: &str,
        v: &[f64],
        n: usize,
        unit: &str,
        positive: bool,
    ) -> Result<(), ConfigError> {
        if v.len() != n {
            return Err(self.err(
                field,
                format!(
                    "{} entries, the model has {n} joints (one value per joint) [{unit}]",
                    v.len()
                ),
            ));
        }
        for (i, &x) in v.iter().enumerate() {
            let f = format!("{field}[{i}]");
            if !x.is_finite() {
                return Err(self.err(&f, format!("{x} {unit} is not finite")));
            }
            if positive && x <= 0.0 {
                return Err(self.err(&f, format!("{x} {unit} must be positive")));
            }
        }
        Ok(())
    }

    fn positive(&self, field: &str, x: f64, unit: &str) -> Result<(), ConfigError> {
        if !x.is_finite() {
            return Err(self.err(field, format!("{x} {unit} is not finite")));
        }
        if x <= 0.0 {
            return Err(self.err(field, format!("{x} {unit} must be positive")));
        }
        Ok(())
    }

    fn validate(&self, cfg: &BridgeConfig, model: &ChainModel) -> Result<(), ConfigError> {
        let n = model.nq();
        let name = &cfg.arm.model;
        if n == 0 || n > kinova_api::MAX_ACTUATORS {
            return Err(self.err(
                "arm.model",
                format!(
                    "{name:?} has {n} joints; a Kinova Gen2 arm has 1 to {} actuators",
                    kinova_api::MAX_ACTUATORS
                ),
            ));
        }
        for j in &model.joints {
            for (what, x, unit) in [
                ("effort limit", j.effort_limit, "N·m"),
                ("velocity limit", j.velocity_limit, "rad/s"),
            ] {
                if !(x.is_finite() && x > 0.0) {
                    return Err(self.err(
                        "arm.model",
                        format!(
                            "{name:?}: joint {} has the {what} {x} {unit}; the bridge checks its limits against the model's, which must be finite and positive",
                            j.name
                        ),
                    ));
                }
            }
        }
        self.arm(&cfg.arm, n)?;
        self.limits(&cfg.limits, &cfg.firmware, model)?;
        self.firmware(&cfg.firmware, &cfg.limits, model)
    }

    fn arm(&self, arm: &ArmConfig, n: usize) -> Result<(), ConfigError> {
        let shipped = device_type_of_model(&arm.model);
        match (arm.device_type, shipped) {
            (None, None) => {
                return Err(self.err(
                    "arm.device_type",
                    format!(
                        "required with the model {:?} (not a shipped Jaco 2 model): the KinovaDevice.DeviceType of the arm it describes (jaco-bridge check prints it), so that another arm is refused",
                        arm.model
                    ),
                ));
            }
            (Some(t), Some(s)) if t != s => {
                if let Some(other) = shipped_model_of_device_type(t) {
                    return Err(self.err(
                        "arm.device_type",
                        format!(
                            "{t} is the DeviceType of the shipped model {other:?}, not of arm.model = {:?} (DeviceType {s})",
                            arm.model
                        ),
                    ));
                }
            }
            _ => {}
        }
        if let Some(s) = &arm.serial
            && s.trim().is_empty()
        {
            return Err(self.err(
                "arm.serial",
                "an empty serial number (leave it out to use the first arm)",
            ));
        }
        if let Some(l) = &arm.library
            && (l.is_empty() || l.contains('/'))
        {
            return Err(self.err(
                "arm.library",
                format!("{l:?}: a file name in the SDK folder (e.g. \"USBCommandLayerUbuntu.so\"), no path"),
            ));
        }
        if let Some(k) = arm.reported_velocity_scale
            && !(k.is_finite() && k > 0.0 && k <= MAX_VELOCITY_SCALE)
        {
            return Err(self.err(
                "arm.reported_velocity_scale",
                format!("{k} is outside (0, {MAX_VELOCITY_SCALE}] (reported velocity = scale · true velocity)"),
            ));
        }
        if let Some(o) = &arm.angle_offset_deg {
            self.per_joint("arm.angle_offset_deg", o, n, "°", false)?;
        }
        if let Some(s) = &arm.sign {
            self.per_joint("arm.sign", s, n, "1", false)?;
            for (i, &x) in s.iter().enumerate() {
                if x != 1.0 && x != -1.0 {
                    return Err(
                        self.err(&format!("arm.sign[{i}]"), format!("{x}: a sign is 1 or -1"))
                    );
                }
            }
        }
        Ok(())
    }

    fn limits(
        &self,
        l: &LimitsConfig,
        fw: &FirmwareConfig,
        model: &ChainModel,
    ) -> Result<(), ConfigError> {
        let n = model.nq();
        self.per_joint("limits.torque_max", &l.torque_max, n, "N·m", true)?;
        self.per_joint("limits.velocity_max", &l.velocity_max, n, "rad/s", true)?;
        for (i, j) in model.joints.iter().enumerate() {
            let t = l.torque_max[i];
            if t > j.effort_limit {
                return Err(self.err(
                    &format!("limits.torque_max[{i}]"),
                    format!(
                        "{t} N·m is beyond the model's effort limit {} N·m of {}",
                        j.effort_limit, j.name
                    ),
                ));
            }
            if let Some(&c) = fw.torque_command_max.get(i)
                && t > c
            {
                return Err(self.err(
                    &format!("limits.torque_max[{i}]"),
                    format!(
                        "{t} N·m is beyond firmware.torque_command_max[{i}] = {c} N·m (the firmware would clamp what the bridge allows)"
                    ),
                ));
            }
            let v = l.velocity_max[i];
            if v > j.velocity_limit {
                return Err(self.err(
                    &format!("limits.velocity_max[{i}]"),
                    format!(
                        "{v} rad/s is beyond the model's velocity limit {} rad/s of {}",
                        j.velocity_limit, j.name
                    ),
                ));
            }
        }
        self.positive("limits.position_margin", l.position_margin, "rad")?;
        for j in &model.joints {
            if let Some([lo, hi]) = j.position_limit
                && 2.0 * l.position_margin >= hi - lo
            {
                return Err(self.err(
                    "limits.position_margin",
                    format!(
                        "{} rad leaves nothing of {}'s range {lo}..{hi} rad",
                        l.position_margin, j.name
                    ),
                ));
            }
        }
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            let (lo, hi) = (l.workspace_min[i], l.workspace_max[i]);
            if !lo.is_finite() {
                return Err(self.err(
                    &format!("limits.workspace_min[{i}]"),
                    format!("{lo} m ({axis}) is not finite"),
                ));
            }
            if !hi.is_finite() {
                return Err(self.err(
                    &format!("limits.workspace_max[{i}]"),
                    format!("{hi} m ({axis}) is not finite"),
                ));
            }
            if lo >= hi {
                return Err(self.err(
                    &format!("limits.workspace_min[{i}]"),
                    format!("{lo} m ({axis}) must be below workspace_max[{i}] = {hi} m"),
                ));
            }
        }
        let s = l.stale_command_ms;
        if !(s.is_finite() && s > 0.0 && s <= MAX_STALE_COMMAND_MS) {
            return Err(self.err(
                "limits.stale_command_ms",
                format!("{s} ms is outside (0, {MAX_STALE_COMMAND_MS}] ms"),
            ));
        }
        if s < MIN_STALE_COMMAND_MS {
            return Err(self.err(
                "limits.stale_command_ms",
                format!(
                    "{s} ms is below {MIN_STALE_COMMAND_MS} ms (two periods of the 100 Hz loop: a shorter time finds every command stale)"
                ),
            ));
        }
        Ok(())
    }

    fn firmware(
        &self,
        fw: &FirmwareConfig,
        l: &LimitsConfig,
        model: &ChainModel,
    ) -> Result<(), ConfigError> {
        let n = model.nq();
        let t = fw.torque_inactivity_ms;
        if t <= 0 || t > MAX_TORQUE_INACTIVITY_MS {
            return Err(self.err(
                "firmware.torque_inactivity_ms",
                format!("{t} ms is outside (0, {MAX_TORQUE_INACTIVITY_MS}] ms"),
            ));
        }
        let least = (l.stale_command_ms + 10.0).max(f64::from(MIN_TORQUE_INACTIVITY_MS));
        if f64::from(t) < least {
            return Err(self.err(
                "firmware.torque_inactivity_ms",
                format!(
                    "{t} ms is below {least} ms: at least {MIN_TORQUE_INACTIVITY_MS} ms (three base periods, so the firmware does not drop torque mode between two commands) and one period above limits.stale_command_ms = {} ms (the bridge acts first)",
                    l.stale_command_ms
                ),
            ));
        }
        self.per_joint(
            "firmware.torque_command_max",
            &fw.torque_command_max,
            n,
            "N·m",
            true,
        )?;
        for (i, j) in model.joints.iter().enumerate() {
            let c = fw.torque_command_max[i];
            if c > j.effort_limit {
                return Err(self.err(
                    &format!("firmware.torque_command_max[{i}]"),
                    format!(
                        "{c} N·m is beyond the model's effort limit {} N·m of {}",
                        j.effort_limit, j.name
                    ),
                ));
            }
        }
        self.per_joint(
            "firmware.actuator_max_velocity_deg_s",
            &fw.actuator_max_velocity_deg_s,
            n,
            "°/s",
            true,
        )?;
        // Compared as true speeds: the value is sent as it is (whether the firmware compares it
        // with the true or the reported speed is not verified; the profile's comment says so).
        for (i, j) in model.joints.iter().enumerate() {
            let f = fw.actuator_max_velocity_deg_s[i];
            let lo = l.velocity_max[i].to_degrees();
            let hi = j.velocity_limit.to_degrees();
            if f < lo - 1e-9 || f > hi + 1e-9 {
                return Err(self.err(
                    &format!("firmware.actuator_max_velocity_deg_s[{i}]"),
                    format!(
                        "{f} °/s is outside [{lo:.1}, {hi:.1}] °/s: at least limits.velocity_max[{i}] (the bridge acts first) and at most the model's velocity limit of {} (else the firmware's backstop is no protection)",
                        j.name
                    ),
                ));
            }
        }
        let k = fw.torque_safety_factor;
        if !(k.is_finite() && k > 0.0 && k <= 1.0) {
            return Err(self.err(
                "firmware.torque_safety_factor",
                format!(
                    "{k} is outside (0, 1] (kinova-ros: the velocity threshold at which the robot switches from torque to position control, between 0 and 1)"
                ),
            ));
        }
        if fw.gravity_type().is_none() {
            return Err(self.err(
                "firmware.gravity",
                format!(
                    "{:?}: expected \"manual_input\" (the base's defaults) or \"optimal\" (estimated)",
                    fw.gravity
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped real-arm profile.
    const REAL: &str = include_str!("../../config/jaco2_real.toml");

    fn parse(text: &str) -> Result<BridgeConfig, ConfigError> {
        BridgeConfig::parse(text, "p.toml", Path::new("."))
    }

    /// The real profile with `from` (a whole line, trimmed) replaced by `to`.
    fn with(from: &str, to: &str) -> String {
        let mut hit = false;
        let out: Vec<String> = REAL
            .lines()
            .map(|l| {
                if l.trim() == from {
                    hit = true;
                    to.to_string()
                } else {
                    l.to_string()
                }
            })
            .collect();
        assert!(hit, "no line {from:?} in config/jaco2_real.toml");
        out.join("\n")
    }

    fn line_of(text: &str, needle: &str) -> usize {
        text.lines().position(|l| l.contains(needle)).unwrap() + 1
    }

    fn key_line(key: &str) -> String {
        REAL.lines()
            .find(|l| l.trim_start().starts_with(&format!("{key} =")))
            .unwrap_or_else(|| panic!("{key} not in the profile"))
            .trim()
            .to_string()
    }

    #[test]
    fn the_real_profile_loads() {
        let cfg = BridgeConfig::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/jaco2_real.toml"
        )))
        .unwrap();
        assert_eq!(cfg.joints(), 6);
        assert_eq!(cfg.model().unwrap().nq(), 6);
        assert_eq!(cfg.firmware.gravity_type(), Some(kinova_api::MANUAL_INPUT));
    }

    #[test]
    fn a_torque_limit_beyond_the_effort_names_file_line_field_and_value() {
        let text = with(
            &key_line("torque_max"),
            "torque_max = [10.0, 90.0, 10.0, 5.0, 5.0, 5.0]",
        );
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field, "limits.torque_max[1]");
        assert_eq!(e.line, line_of(&text, "torque_max = [10.0, 90.0"));
        assert_eq!(e.file, "p.toml");
        assert!(
            e.message.contains("90 N·m") && e.message.contains("80"),
            "{e}"
        );
        assert!(
            e.to_string()
                .starts_with(&format!("p.toml:{}: limits.torque_max[1]: ", e.line))
        );
    }

    #[test]
    fn a_torque_limit_beyond_the_firmware_maximum_is_refused() {
        let text = with(
            &key_line("torque_max"),
            "torque_max = [10.0, 20.0, 10.0, 5.0, 5.0, 19.0]",
        );
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field, "limits.torque_max[5]");
        assert!(e.message.contains("firmware.torque_command_max[5]"), "{e}");
    }

    #[test]
    fn a_wrong_vector_length_is_refused() {
        let text = with(&key_line("velocity_max"), "velocity_max = [0.3, 0.3, 0.3]");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field, "limits.velocity_max");
        assert!(
            e.message.contains("3 entries") && e.message.contains("6 joints"),
            "{e}"
        );
        assert_eq!(e.line, line_of(&text, "velocity_max = [0.3, 0.3, 0.3]"));
    }

    #[test]
    fn a_speed_limit_beyond_the_model_is_refused() {
        let text = with(
            &key_line("velocity_max"),
            "velocity_max = [0.3, 0.3, 0.3, 0.3, 0.9, 0.3]",
        );
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field, "limits.velocity_max[4]");
        assert!(e.message.contains("0.9 rad/s"), "{e}");
    }

    #[test]
    fn non_finite_and_non_positive_limits_are_refused() {
        let text = with(
            &key_line("velocity_max"),
            "velocity_max = [0.3, nan, 0.3, 0.3, 0.3, 0.3]",
        );
        assert_eq!(parse(&text).unwrap_err().field, "limits.velocity_max[1]");
        let text = with(&key_line("position_margin"), "position_margin = 0.0");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field, "limits.position_margin");
        assert!(e.message.contains("positive"), "{e}");
        let text = with(
            &key_line("torque_safety_factor"),
            "torque_safety_factor = inf",
        );
        assert_eq!(
            parse(&text).unwrap_err().field,
            "firmware.torque_safety_factor"
        );
    }

    #[test]
    fn ranges_of_times_workspace_gravity_and_signs() {
        for (key, bad, field) in [
            (
                "stale_command_ms",
                "stale_command_ms = 0.0",
                "limits.stale_command_ms",
            ),
            (
                "stale_command_ms",
                "stale_command_ms = 1500.0",
                "limits.stale_command_ms",
            ),
            (
                "torque_inactivity_ms",
                "torque_inactivity_ms = 0",
                "firmware.torque_inactivity_ms",
            ),
            (
                "torque_inactivity_ms",
                "torque_inactivity_ms = 2500",
                "firmware.torque_inactivity_ms",
            ),
            ("gravity", "gravity = \"estimated\"", "firmware.gravity"),
            (
                "workspace_min",
                "workspace_min = [-0.9, 0.95, 0.05]",
                "limits.workspace_min[1]",
            ),
            (
                "sign",
                "sign = [1.0, 1.0, -1.0, 1.0, 0.5, 1.0]",
                "arm.sign[4]",
            ),
        ] {
            let text = with(&key_line(key), bad);
            let e = parse(&text).unwrap_err();
            assert_eq!(e.field, field, "{bad}: {e}");
            assert_eq!(e.line, line_of(&text, bad), "{bad}: {e}");
        }
    }

    #[test]
    fn unknown_keys_and_parse_errors_name_their_line() {
        let text = with(
            &key_line("stale_command_ms"),
            "stale_command_ms = 50.0\nstale_ms = 3",
        );
        let e = parse(&text).unwrap_err();
        assert_eq!(e.line, line_of(&text, "stale_ms = 3"), "{e}");
        assert!(e.message.contains("unknown field `stale_ms`"), "{e}");
        assert_eq!(e.field, "limits.stale_ms");
        let text = with(&key_line("position_margin"), "position_margin = \"wide\"");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.line, line_of(&text, "position_margin = \"wide\""), "{e}");
        assert_eq!(e.field, "limits.position_margin");
    }

    #[test]
    fn an_unknown_model_and_a_relative_model_file() {
        let text = with(&key_line("model"), "model = \"jaco3\"");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field, "arm.model");
        assert_eq!(e.line, line_of(&text, "model = \"jaco3\""));
        assert!(e.message.contains("jaco3"), "{e}");

        // A model file next to the profile, named relatively: the shipped j2n6s300 file.
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("arm.toml"),
            robot_model::builtin::JACO2_J2N6S300_TOML,
        )
        .unwrap();
        let p = dir.path().join("profile.toml");
        std::fs::write(&p, with(&key_line("model"), "model = \"arm.toml\"")).unwrap();
        let cfg = BridgeConfig::load(&p).unwrap();
        assert_eq!(cfg.model().unwrap().nq(), 6);
        let missing = dir.path().join("other.toml");
        std::fs::write(
            &missing,
            with(&key_line("model"), "model = \"nothere.toml\""),
        )
        .unwrap();
        let e = BridgeConfig::load(&missing).unwrap_err();
        assert_eq!(e.field, "arm.model");
        assert!(e.message.contains("nothere.toml"), "{e}");
    }

    #[test]
    fn the_device_type_defaults_to_the_shipped_models_and_a_model_file_requires_it() {
        // Without device_type: the shipped model's type is expected.
        let cfg = parse(&with("device_type = 3", "")).unwrap();
        assert_eq!(cfg.arm.device_type, None);
        assert_eq!(cfg.arm.expected_device_type(), Some(3));
        // Another shipped model's type is a contradiction.
        let text = with("device_type = 3", "device_type = 8");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field, "arm.device_type");
        assert_eq!(e.line, line_of(&text, "device_type = 8"));
        assert!(e.message.contains("\"jaco2_7dof\""), "{e}");
        // An unmapped type (e.g. 6, JACOV2_6DOF_ASSISTIVE) is the user's statement.
        let cfg = parse(&with("device_type = 3", "device_type = 6")).unwrap();
        assert_eq!(cfg.arm.expected_device_type(), Some(6));

        // A model file needs device_type.
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("arm.toml"),
            robot_model::builtin::JACO2_J2N6S300_TOML,
        )
        .unwrap();
        let text = with(&key_line("model"), "model = \"arm.toml\"");
        let e = BridgeConfig::parse(&with_in(&text, "device_type = 3", ""), "p.toml", dir.path())
            .unwrap_err();
        assert_eq!(e.field, "arm.device_type");
        assert!(e.message.contains("required"), "{e}");
        let cfg = BridgeConfig::parse(&text, "p.toml", dir.path()).unwrap();
        assert_eq!(cfg.arm.expected_device_type(), Some(3));
    }

    /// `text` with the line `from` (trimmed) replaced by `to`.
    fn with_in(text: &str, from: &str, to: &str) -> String {
        assert!(text.lines().any(|l| l.trim() == from), "no line {from:?}");
        text.lines()
            .map(|l| if l.trim() == from { to } else { l })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn times_must_fit_the_100_hz_loop_and_the_firmware_comes_after_the_bridge() {
        let e = parse(&with(
            &key_line("stale_command_ms"),
            "stale_command_ms = 15.0",
        ))
        .unwrap_err();
        assert_eq!(e.field, "limits.stale_command_ms");
        assert!(e.message.contains("below 20 ms"), "{e}");
        for bad in ["torque_inactivity_ms = 20", "torque_inactivity_ms = 55"] {
            let e = parse(&with(&key_line("torque_inactivity_ms"), bad)).unwrap_err();
            assert_eq!(e.field, "firmware.torque_inactivity_ms", "{bad}");
            assert!(e.message.contains("stale_command_ms = 50"), "{e}");
        }
        parse(&with(
            &key_line("torque_inactivity_ms"),
            "torque_inactivity_ms = 60",
        ))
        .unwrap();
        // With a short stale time the floor is 30 ms.
        let text = with(&key_line("stale_command_ms"), "stale_command_ms = 20.0");
        let e = BridgeConfig::parse(
            &with_in(
                &text,
                &key_line("torque_inactivity_ms"),
                "torque_inactivity_ms = 29",
            ),
            "p.toml",
            Path::new("."),
        )
        .unwrap_err();
        assert!(e.message.contains("below 30 ms"), "{e}");
    }

    #[test]
    fn the_firmware_speed_lies_between_the_bridge_s_and_the_model_s() {
        for (bad, joint) in [
            (
                "actuator_max_velocity_deg_s = [30.0, 30.0, 30.0, 40.0, 3000.0, 40.0]",
                4,
            ),
            (
                "actuator_max_velocity_deg_s = [30.0, 5.0, 30.0, 40.0, 40.0, 40.0]",
                1,
            ),
        ] {
            let e = parse(&with(&key_line("actuator_max_velocity_deg_s"), bad)).unwrap_err();
            assert_eq!(
                e.field,
                format!("firmware.actuator_max_velocity_deg_s[{joint}]"),
                "{e}"
            );
        }
    }

    #[test]
    fn the_torque_safety_factor_is_at_most_1() {
        let line = key_line("torque_safety_factor");
        for bad in ["torque_safety_factor = 5.0", "torque_safety_factor = 0.0"] {
            let e = parse(&with(&line, bad)).unwrap_err();
            assert_eq!(e.field, "firmware.torque_safety_factor");
            assert!(e.message.contains("(0, 1]"), "{e}");
        }
        parse(&with(&line, "torque_safety_factor = 0.5")).unwrap();
    }

    #[test]
    fn a_model_without_finite_limits_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let model = robot_model::builtin::JACO2_J2N6S300_TOML;
        let no_effort = model.replacen("effort_limit = 80.0", "# no effort", 1);
        assert_ne!(
            no_effort, model,
            "the model file changed: no joint 2 effort line"
        );
        std::fs::write(dir.path().join("arm.toml"), no_effort).unwrap();
        let text = with(&key_line("model"), "model = \"arm.toml\"");
        let e = BridgeConfig::parse(&text, "p.toml", dir.path()).unwrap_err();
        assert_eq!(e.field, "arm.model");
        assert!(e.message.contains("effort limit inf"), "{e}");
    }

    /// The largest |gravity torque| of `model` per joint over random poses within its limits.
    fn largest_gravity(model: &ChainModel, samples: usize) -> Vec<f64> {
        let n = model.nq();
        let mut data = model.create_data();
        let (mut q, mut g, mut most) = (vec![0.0; n], vec![0.0; n], vec![0.0f64; n]);
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..samples {
            for (qi, j) in q.iter_mut().zip(&model.joints) {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let u = (x >> 11) as f64 / (1u64 << 53) as f64;
                let pi = std::f64::consts::PI;
                let [lo, hi] = j.position_limit.unwrap_or([-pi, pi]);
                *qi = lo + u * (hi - lo);
            }
            model.gravity_torque(&mut data, &q, &mut g).unwrap();
            for (m, gi) in most.iter_mut().zip(&g) {
                *m = m.max(gi.abs());
            }
        }
        most
    }

    /// Should the firmware clamp the total torque (gravity included) rather than the command on
    /// top of its compensation, the profile's maximum still lets every allowed command through.
    #[test]
    fn the_firmware_torque_maximum_covers_the_limit_plus_gravity_up_to_the_effort() {
        let cfg = parse(REAL).unwrap();
        let model = cfg.model().unwrap();
        let g = largest_gravity(&model, 5000);
        assert!(g[1] > 18.0, "joint 2's gravity torque {}", g[1]);
        for (i, j) in model.joints.iter().enumerate() {
            let need = (cfg.limits.torque_max[i] + g[i]).min(j.effort_limit);
            let have = cfg.firmware.torque_command_max[i];
            assert!(
                have >= need,
                "joint {}: torque_command_max {have} < torque_max {} + gravity {:.1} (capped at {})",
                i + 1,
                cfg.limits.torque_max[i],
                g[i],
                j.effort_limit
            );
        }
    }

    #[test]
    fn a_missing_file_is_named() {
        let e = BridgeConfig::load(Path::new("no/such/profile.toml")).unwrap_err();
        assert_eq!(e.file, "no/such/profile.toml");
        assert!(e.message.contains("cannot read"), "{e}");
    }
}
