//! The stand-in's configuration: the TOML file named by `KINOVA_STANDIN_CONFIG` (every key
//! optional), parsed and validated into [`Settings`].

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// The base loop's period [ms] (the Gen2 base runs at 100 Hz).
pub const PERIOD_MS: u64 = 10;

/// The names a fault rule may name: every exported vendor symbol and the step.
pub fn known_call(name: &str) -> bool {
    kinova_api::BRIDGE_SYMBOLS.contains(&name) || name == kinova_api::STANDIN_STEP_SYMBOL
}

/// How the base loop advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// A background thread runs one period every 10 ms of CLOCK_MONOTONIC.
    Wall,
    /// `ArmlearnStandInStep` advances the periods.
    Stepped,
}

/// `[[faults.fail]]`: after `after` calls of `call` that this rule let pass, `times` calls
/// return `code` (0 = forever).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FailRule {
    /// The exported function's name.
    pub call: String,
    /// The return code the failing calls give.
    pub code: i32,
    /// Calls let pass first.
    #[serde(default)]
    pub after: u64,
    /// Calls that fail (0: every call from then on).
    #[serde(default)]
    pub times: u64,
}

/// `[[faults.slow]]`: after `after` calls of `call`, `times` calls take `ms` longer (0 = forever).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlowRule {
    /// The exported function's name.
    pub call: String,
    /// Extra time each slow call takes [ms].
    pub ms: u64,
    /// Calls at normal speed first.
    #[serde(default)]
    pub after: u64,
    /// Slow calls (0: every call from then on).
    #[serde(default)]
    pub times: u64,
}

/// The `[faults]` table.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Faults {
    /// `InitAPI` returns 1015 (ERROR_NO_DEVICE_FOUND); `CloseAPI` then 1.
    #[serde(default)]
    pub no_device: bool,
    /// `InitAPI` returns 2002 (ERROR_LOAD_COMM_DLL).
    #[serde(default)]
    pub comm_layer_missing: bool,
    /// Error codes from chosen calls.
    #[serde(default)]
    pub fail: Vec<FailRule>,
    /// From this base-loop period on the device is gone (every call returns 1011).
    #[serde(default)]
    pub disappear_after_periods: Option<u64>,
    /// From this base-loop period on the readings repeat the last one.
    #[serde(default)]
    pub frozen_after_periods: Option<u64>,
    /// Calls that take longer.
    #[serde(default)]
    pub slow: Vec<SlowRule>,
}

/// The file as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    joints: Option<u32>,
    clock: Option<String>,
    velocity_wrapped: Option<bool>,
    initial_q_deg: Option<Vec<f64>>,
    sign: Option<Vec<f64>>,
    angle_offset_deg: Option<Vec<f64>>,
    reported_velocity_scale: Option<f64>,
    inactivity_ms: Option<i64>,
    inactivity_type: Option<i64>,
    start_in_torque_mode: Option<bool>,
    serial: Option<String>,
    device_type: Option<i32>,
    call_log: Option<PathBuf>,
    admin_prefix: Option<String>,
    #[serde(default)]
    faults: Faults,
}

/// The validated settings.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// 6 (j2n6s300) or 7 (j2s7s300).
    pub joints: usize,
    /// Wall or stepped clock.
    pub clock: Clock,
    /// Report velocities in the 0..180 / 360..181 encoding.
    pub velocity_wrapped: bool,
    /// The initial pose [deg]; `None`: the simulated plant's (its `home`).
    pub initial_q_deg: Option<Vec<f64>>,
    /// Per joint ±1, jaco-bridge's profile convention: the model's angle = sign · (the vendor's
    /// angle + offset) (velocities and torques: sign ·), so the stand-in can mimic an arm whose
    /// conventions differ from the URDF's. Default: all +1.
    pub sign: [f64; kinova_api::MAX_ACTUATORS],
    /// Per joint offset [deg] (see `sign`). Default: all 0.
    pub angle_offset_deg: [f64; kinova_api::MAX_ACTUATORS],
    /// Reported velocity = scale · true velocity (the real Jaco 2's firmware: about 0.5).
    /// Default 1.
    pub reported_velocity_scale: f64,
    /// The torque-inactivity fallback [ms].
    pub inactivity_ms: u64,
    /// What the inactivity fallback does (`SetTorqueInactivityType` overrides): 1 (the Jaco 2's
    /// documented default) sets the torque command to zero and stays in torque mode, 0 returns
    /// to position mode. Default 1.
    pub inactivity_type: i32,
    /// `InitAPI` finds the base in torque mode (a program left it there, e.g. a bridge killed
    /// while the firmware kept torque mode). Default false: position mode.
    pub start_in_torque_mode: bool,
    /// The device's serial number.
    pub serial: String,
    /// `KinovaDevice.DeviceType`.
    pub device_type: i32,
    /// Where every call is logged, one JSON line each.
    pub call_log: Option<PathBuf>,
    /// The prefix of the simulation-only admin service and the controller's step messages
    /// (`<prefix>/admin`, `<prefix>/controller/step`) the base loop reads for the disturbances
    /// (`AdminOp::Impulse`, `AdminOp::Payload`, `AdminOp::ClearFaults`); `None`: no admin service.
    pub admin_prefix: Option<String>,
    /// The fault switches.
    pub faults: Faults,
}

impl Settings {
    /// The settings without a configuration file.
    pub fn defaults() -> Result<Settings, String> {
        Self::from_file(File::default())
    }

    /// The model name `GetDevices` reports (at most 19 bytes: `KinovaDevice.Model` is 20).
    pub fn model(&self) -> &'static str {
        if self.joints == 7 {
            "Jaco2 7DOF stand-in"
        } else {
            "Jaco2 6DOF stand-in"
        }
    }

    /// Reads and validates `path`; the error is one line, `<file>: <field>: <what>`.
    pub fn load(path: &Path) -> Result<Settings, String> {
        let shown = path.display();
        let text =
            std::fs::read_to_string(path).map_err(|e| format!("{shown}: cannot read: {e}"))?;
        Self::parse(&text).map_err(|e| format!("{shown}: {e}"))
    }

    /// Parses TOML text; the error is `<field>: <what>` (line given for syntax errors).
    pub fn parse(text: &str) -> Result<Settings, String> {
        let file: File = toml::from_str(text).map_err(|e| {
            let msg = e.message().replace('\n', " ");
            match e.span() {
                Some(span) => {
                    let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
                    let key = text
                        .lines()
                        .nth(line - 1)
                        .and_then(|l| l.split_once('='))
                        .map(|(k, _)| k.trim().trim_start_matches('{').trim().to_string())
                        .filter(|k| !k.is_empty());
                    match key {
                        Some(k) => format!("{k}: {msg} (line {line})"),
                        None => format!("line {line}: {msg}"),
                    }
                }
                None => msg,
            }
        })?;
        Self::from_file(file)
    }

    fn from_file(f: File) -> Result<Settings, String> {
        let joints = match f.joints.unwrap_or(6) {
            j @ (6 | 7) => j as usize,
            j => return Err(format!("joints: {j} (expected 6 or 7)")),
        };
        let clock = match f.clock.as_deref().unwrap_or("wall") {
            "wall" => Clock::Wall,
            "stepped" => Clock::Stepped,
            c => return Err(format!("clock: {c:?} (expected \"wall\" or \"stepped\")")),
        };
        if let Some(q) = &f.initial_q_deg {
            if q.len() != joints {
                return Err(format!(
                    "initial_q_deg: {} values (expected {joints}, one per joint)",
                    q.len()
                ));
            }
            if let Some(v) = q.iter().find(|v| !v.is_finite()) {
                return Err(format!("initial_q_deg: {v} (expected finite degrees)"));
            }
        }
        let per_joint = |field: &str, v: &Option<Vec<f64>>, default: f64| {
            let mut out = [default; kinova_api::MAX_ACTUATORS];
            if let Some(v) = v {
                if v.len() != joints {
                    return Err(format!(
                        "{field}: {} values (expected {joints}, one per joint)",
                        v.len()
                    ));
                }
                if let Some(x) = v.iter().find(|x| !x.is_finite()) {
                    return Err(format!("{field}: {x} (expected finite values)"));
                }
                out[..joints].copy_from_slice(v);
            }
            Ok(out)
        };
        let sign = per_joint("sign", &f.sign, 1.0)?;
        if let Some(x) = sign.iter().find(|x| x.abs() != 1.0) {
            return Err(format!("sign: {x} (expected 1 or -1)"));
        }
        let angle_offset_deg = per_joint("angle_offset_deg", &f.angle_offset_deg, 0.0)?;
        let reported_velocity_scale = f.reported_velocity_scale.unwrap_or(1.0);
        if !(reported_velocity_scale.is_finite() && reported_velocity_scale > 0.0) {
            return Err(format!(
                "reported_velocity_scale: {reported_velocity_scale} (expected a finite factor > 0)"
            ));
        }
        let inactivity_ms = match f.inactivity_ms.unwrap_or(250) {
            ms @ 1..=3_600_000 => ms as u64,
            ms => return Err(format!("inactivity_ms: {ms} (expected 1..=3600000 ms)")),
        };
        let inactivity_type = match f.inactivity_type.unwrap_or(1) {
            t @ 0..=1 => t as i32,
            t => {
                return Err(format!(
                    "inactivity_type: {t} (expected 0: back to position mode, or 1: zero torque, the default)"
                ));
            }
        };
        let serial = f.serial.unwrap_or_else(|| "PJ00000001".into());
        if serial.is_empty() || serial.len() > 19 || !serial.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(format!(
                "serial: {serial:?} (expected 1 to 19 printable ASCII characters)"
            ));
        }
        let device_type = f.device_type.unwrap_or(if joints == 7 { 8 } else { 3 });
        if let Some(p) = &f.admin_prefix {
            shared_types::link::validate_prefix(p)
                .map_err(|e| format!("admin_prefix: {p:?}: {}", e.reason))?;
        }
        for (i, r) in f.faults.fail.iter().enumerate() {
            if !known_call(&r.call) {
                return Err(format!(
                    "faults.fail[{i}].call: {:?} (not an exported function)",
                    r.call
                ));
            }
            if r.code == kinova_api::NO_ERROR_KINOVA {
                return Err(format!(
                    "faults.fail[{i}].code: 1 is NO_ERROR_KINOVA, success (a failing call returns an error code)"
                ));
            }
        }
        for (i, r) in f.faults.slow.iter().enumerate() {
            if !known_call(&r.call) {
                return Err(format!(
                    "faults.slow[{i}].call: {:?} (not an exported function)",
                    r.call
                ));
            }
            if r.ms > 60_000 {
                return Err(format!(
                    "faults.slow[{i}].ms: {} (expected ≤ 60000 ms)",
                    r.ms
                ));
            }
        }
        Ok(Settings {
            joints,
            clock,
            velocity_wrapped: f.velocity_wrapped.unwrap_or(true),
            initial_q_deg: f.initial_q_deg,
            sign,
            angle_offset_deg,
            reported_velocity_scale,
            inactivity_ms,
            inactivity_type,
            start_in_torque_mode: f.start_in_torque_mode.unwrap_or(false),
            admin_prefix: f.admin_prefix,
            serial,
            device_type,
            call_log: f.call_log,
            faults: f.faults,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_documented_ones() {
        let s = Settings::defaults().unwrap();
        assert_eq!(s, Settings::parse("").unwrap());
        assert_eq!(s.joints, 6);
        assert_eq!(s.clock, Clock::Wall);
        assert!(s.velocity_wrapped);
        assert_eq!(s.inactivity_ms, 250);
        assert_eq!(s.inactivity_type, 1);
        assert_eq!(s.serial, "PJ00000001");
        assert_eq!(s.device_type, 3);
        assert_eq!(s.model(), "Jaco2 6DOF stand-in");
        assert_eq!(Settings::parse("joints = 7").unwrap().device_type, 8);
    }

    #[test]
    fn bad_files_name_the_field() {
        for (text, field) in [
            ("joints = 5", "joints:"),
            ("clock = \"fast\"", "clock:"),
            ("initial_q_deg = [1.0, 2.0]", "initial_q_deg:"),
            ("inactivity_ms = 0", "inactivity_ms:"),
            ("inactivity_type = 2", "inactivity_type:"),
            ("serial = \"a very long serial number\"", "serial:"),
            (
                "[faults]\nfail = [{ call = \"Nope\", code = 1022 }]",
                "faults.fail[0].call:",
            ),
            (
                "[faults]\nfail = [{ call = \"GetAngularForce\", code = 1 }]",
                "faults.fail[0].code:",
            ),
            (
                "[faults]\nslow = [{ call = \"InitAPI\", ms = 99999 }]",
                "faults.slow[0].ms:",
            ),
            ("joints = \"six\"", "joints:"),
            ("jionts = 6", "unknown field"),
            ("sign = [1, 1, 1, 1, 1, 0.5]", "sign:"),
            ("angle_offset_deg = [0.0]", "angle_offset_deg:"),
            ("reported_velocity_scale = 0.0", "reported_velocity_scale:"),
        ] {
            let e = Settings::parse(text).unwrap_err();
            assert!(e.contains(field), "{text:?}: {e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn fault_rules_parse() {
        let s = Settings::parse(
            "clock = \"stepped\"\n[faults]\nfail = [{ call = \"GetAngularPosition\", code = 1022, after = 100, times = 1 }]\n\
             disappear_after_periods = 500\nfrozen_after_periods = 300\nslow = [{ call = \"GetAngularForce\", ms = 30 }]\n",
        )
        .unwrap();
        assert_eq!(s.clock, Clock::Stepped);
        assert_eq!(s.faults.fail[0].code, 1022);
        assert_eq!(s.faults.fail[0].after, 100);
        assert_eq!(s.faults.disappear_after_periods, Some(500));
        assert_eq!(s.faults.frozen_after_periods, Some(300));
        assert_eq!(s.faults.slow[0].ms, 30);
        assert_eq!(s.faults.slow[0].times, 0);
    }
}
