//! The TOML configuration: parsed, validated, and turned into [`Settings`] (plain fixed-size data
//! the executor copies at start-up).
//!
//! Every field, its unit and its default are documented in `config/jaco2.toml`. A bad file gets a
//! [`ConfigError`] naming the file, the line and column, and the field.

use core::fmt;
use std::path::Path;

use serde::Deserialize;
use shared_types::{CommandMode, MAX_DU, MAX_DX, MAX_JOINTS, MAX_T};

pub use crate::realtime::RealtimeSettings;
use robot_model::FixedChain;

/// Largest number of end-effector points in the state vector.
pub const MAX_EE_POINTS: usize = 4;

/// A configuration problem: where it is and what was expected.
///
/// Not a `Copy` enum like the real-time errors: it carries the file name and the field path so
/// the message is complete, and it only ever occurs at start-up.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    /// The file (or the name given to an in-memory text).
    pub file: String,
    /// Line, from 1 (0 when unknown).
    pub line: usize,
    /// Column, from 1 (0 when unknown).
    pub column: usize,
    /// The field, as `section.key`.
    pub field: String,
    /// What is wrong and what was expected.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if self.line > 0 {
            write!(f, ":{}:{}", self.line, self.column)?;
        }
        if !self.field.is_empty() {
            write!(f, ": field `{}`", self.field)?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for ConfigError {}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileConfig {
    run: RunSection,
    #[serde(default)]
    timing: TimingSection,
    #[serde(default)]
    realtime: RealtimeSection,
    plant: PlantSection,
    hold: GainsSection,
    reset: ResetSection,
    policy: PolicySection,
    #[serde(default)]
    state: StateSection,
    robot: Option<RobotSection>,
    #[serde(default)]
    mpc: MpcSection,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct MpcSection {
    plan_wait_s: f64,
}
impl Default for MpcSection {
    fn default() -> Self {
        Self { plan_wait_s: 5.0 }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunSection {
    token: u64,
    #[serde(default = "one")]
    first_episode_id: u64,
    #[serde(default = "ten")]
    status_rate_hz: f64,
}
fn one() -> u64 {
    1
}
fn ten() -> f64 {
    10.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct TimingSection {
    rate_hz: f64,
    spin_us: u64,
    time_scale: f64,
    clock: String,
}
impl Default for TimingSection {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            spin_us: 200,
            time_scale: 1.0,
            clock: "wall".into(),
        }
    }
}

/// Whose time the executor ticks on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ClockKind {
    /// The wall clock (`CLOCK_MONOTONIC`): real time, for hardware and real-time simulation.
    #[default]
    Wall,
    /// The simulated plant's time, in lockstep with it ([`crate::lockstep`]).
    Sim,
}

impl ClockKind {
    /// `"wall"` or `"sim"`, as in the configuration and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Wall => "wall",
            Self::Sim => "sim",
        }
    }

    /// From its name (`"wall"`, `"sim"`).
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "wall" => Some(Self::Wall),
            "sim" => Some(Self::Sim),
            _ => None,
        }
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RealtimeSection {
    sched_fifo_priority: u32,
    mlockall: bool,
    cpu_affinity: Vec<usize>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlantSection {
    n_joints: usize,
    command_mode: String,
    command_max: Vec<f64>,
    position_min: Vec<f64>,
    position_max: Vec<f64>,
    velocity_max: Vec<f64>,
    #[serde(default)]
    position_margin: f64,
    #[serde(default)]
    velocity_margin: f64,
    stale_ticks: u32,
    #[serde(default)]
    state_per_step: bool,
    #[serde(default = "default_frozen_states")]
    frozen_states: u32,
}

/// The frozen-sensor rule's default: 20 fresh states in a row with every channel bit-identical
/// while a policy commands a non-zero command (1 s of a 20 Hz plant, 0.2 s of a 100 Hz one). A
/// simulated plant integrates in double precision, so any non-zero command changes its readings
/// at the next state; a real arm's encoders are quantised and repeat their value when the arm
/// barely moves (at rest, against friction or a stop), so a hardware configuration sets
/// `plant.frozen_states` above the longest such run it measured under a policy (0 turns the rule
/// off).
fn default_frozen_states() -> u32 {
    20
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GainsSection {
    kp: Vec<f64>,
    kd: Vec<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ResetSection {
    kp: Vec<f64>,
    kd: Vec<f64>,
    max_speed: f64,
    settle_position: f64,
    settle_velocity: f64,
    settle_time: f64,
    timeout: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PolicySection {
    dt: f64,
    horizon: u32,
    max_feedback: f64,
    max_feedforward: f64,
    /// Largest |L_ij| of a policy's noise factor [command unit]; default: a quarter of the
    /// smallest `plant.command_max` ([`crate::policy_limits`]).
    #[serde(default)]
    max_noise: Option<f64>,
    #[serde(default = "five")]
    wait_for_policy: f64,
}
fn five() -> f64 {
    5.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct StateSection {
    joint_positions: bool,
    joint_velocities: bool,
    ee_points: Vec<[f64; 3]>,
    ee_velocities: bool,
}
impl Default for StateSection {
    fn default() -> Self {
        Self {
            joint_positions: true,
            joint_velocities: true,
            ee_points: Vec::new(),
            ee_velocities: false,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotSection {
    model: String,
    end_effector: Option<String>,
    #[serde(default = "ten")]
    wait_for_description: f64,
}

/// Which parts make up the policy's state vector `x`, in this order: joint positions, joint
/// velocities, end-effector points (3 each), their velocities (3 each).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateLayout {
    /// Include `q` [rad].
    pub joint_positions: bool,
    /// Include `q̇` [rad/s].
    pub joint_velocities: bool,
    /// Number of end-effector points used.
    pub n_points: usize,
    /// The points in the robot model's end-effector frame [m].
    pub points: [[f64; 3]; MAX_EE_POINTS],
    /// Include the points' velocities [m/s].
    pub ee_velocities: bool,
    /// The resulting `dX`.
    pub dx: usize,
}

/// The reset move's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResetSettings {
    /// Position gain per joint [command unit / rad].
    pub kp: [f64; MAX_JOINTS],
    /// Velocity gain per joint [command unit / (rad/s)].
    pub kd: [f64; MAX_JOINTS],
    /// Speed of the reference's ramp toward the goal [rad/s].
    pub max_speed: f64,
    /// Settled when every |q − goal| is below this [rad] ...
    pub settle_position: f64,
    /// ... and every |q̇| below this [rad/s] ...
    pub settle_velocity: f64,
    /// ... for this many consecutive ticks.
    pub settle_ticks: u32,
    /// Give up after this many ticks.
    pub timeout_ticks: u64,
}

/// The validated configuration, as plain data.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// The trust token policies and control requests must carry.
    pub token: u64,
    /// The first episode id.
    pub first_episode_id: u64,
    /// Tick rate [Hz].
    pub rate_hz: f64,
    /// Tick period [ns] in plant time.
    pub period_ns: u64,
    /// Tick period [ns] in wall time: `period_ns / time_scale` (a simulated plant run faster than
    /// real time; 1 on hardware). With [`ClockKind::Sim`], `period_ns` (the clock is the plant's).
    pub wall_period_ns: u64,
    /// Whose time the executor ticks on (`timing.clock`; `--clock` overrides it).
    pub clock: ClockKind,
    /// Ticks per policy step (zero-order hold).
    pub ticks_per_step: u32,
    /// Spin this long before each deadline [ns].
    pub spin_ns: u64,
    /// Heartbeat status every this many ticks.
    pub status_every_ticks: u64,
    /// Real-time setup.
    pub realtime: RealtimeSettings,
    /// Joints on the link (= dU).
    pub n_joints: usize,
    /// How commands are applied (torque or velocity).
    pub command_mode: CommandMode,
    /// Command limit per joint [N·m] or [rad/s].
    pub command_max: [f64; MAX_JOINTS],
    /// Lower position limit [rad] (−inf: none).
    pub position_min: [f64; MAX_JOINTS],
    /// Upper position limit [rad] (+inf: none).
    pub position_max: [f64; MAX_JOINTS],
    /// Velocity limit [rad/s].
    pub velocity_max: [f64; MAX_JOINTS],
    /// Margin inside the position limits [rad].
    pub position_margin: f64,
    /// Margin below the velocity limits [rad/s].
    pub velocity_margin: f64,
    /// Ticks without a fresh state before the watchdog holds.
    pub stale_ticks: u32,
    /// The plant publishes one state per policy step (a discrete-time plant, or a sensor at the
    /// policy's rate): the policy steps follow its states (see [`crate::rt::executor`]).
    pub state_per_step: bool,
    /// Fresh states in a row with every channel bit-identical, while a policy commands a
    /// non-zero command, after which the sensor counts as frozen (safe-stop); 0: off
    /// (`plant.frozen_states`, default 20: see the configuration files).
    pub frozen_states: u32,
    /// Hold PD position gain [command unit / rad].
    pub hold_kp: [f64; MAX_JOINTS],
    /// Hold PD velocity gain [command unit / (rad/s)].
    pub hold_kd: [f64; MAX_JOINTS],
    /// Reset move.
    pub reset: ResetSettings,
    /// Policy horizon T [steps].
    pub horizon: u32,
    /// Largest |K_ij| accepted.
    pub max_feedback: f64,
    /// Largest |k_i + û_i| accepted [command unit].
    pub max_feedforward: f64,
    /// Largest |L_ij| of a policy's noise factor accepted [command unit] (`policy.max_noise`).
    pub max_noise: f64,
    /// Ticks to wait, after the reset, for the requested policy to arrive.
    pub policy_wait_ticks: u64,
    /// In simulated time, the wall time a step of a planned episode waits for its plan (MPC)
    /// before it goes on with the gains in force [ns] (`mpc.plan_wait_s`, default 5 s).
    pub plan_wait_ns: u64,
    /// The state vector.
    pub layout: StateLayout,
    /// The robot model (`[robot]`), if the configuration names one.
    pub robot: Option<RobotSettings>,
}

/// The robot model the configuration names, loaded.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSettings {
    /// `robot.model` as written (a shipped model's name or a model file).
    pub model: String,
    /// The model's own name (from the model file).
    pub name: String,
    /// Its fixed-size kinematics, with the end-effector frame the points are given in.
    pub chain: FixedChain,
    /// The model with its own (default) end-effector frame: what the plant publishes, so what is
    /// compared. `robot.end_effector` picks the frame the state's points are given in, which is
    /// the controller's choice of state layout, not a property of the robot.
    pub plant_view: FixedChain,
    /// How long to wait at start-up for the plant's description [s] ([`crate::robot_check`]).
    pub wait_for_description_s: f64,
}

impl RobotSettings {
    /// The description to compare with the plant's (`<prefix>/robot`).
    pub fn description(&self) -> shared_types::RobotDescription {
        self.plant_view.description(&self.name)
    }
}

impl Settings {
    /// dU (one action per joint).
    pub fn du(&self) -> usize {
        self.n_joints
    }
    /// The policy step [ns].
    pub fn policy_dt_ns(&self) -> u64 {
        self.period_ns * u64::from(self.ticks_per_step)
    }

    /// Reads and validates a configuration file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: name.clone(),
            line: 0,
            column: 0,
            field: String::new(),
            message: format!("cannot read the file: {e}"),
        })?;
        Self::from_toml_str(&text, &name)
    }

    /// Parses and validates configuration text; `file` names it in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, ConfigError> {
        let raw: FileConfig = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((0, 0));
            ConfigError {
                file: file.to_string(),
                line,
                column,
                field: field_at(text, line),
                message: e.message().trim().to_string(),
            }
        })?;
        let v = Validator { text, file };
        v.build(raw)
    }
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, col)
}

/// `section.key` of the key on `line` (1-based), for parse errors.
fn field_at(text: &str, line: usize) -> String {
    let mut section = String::new();
    for (i, l) in text.lines().enumerate() {
        let t = l.trim();
        if t.starts_with('[') {
            section = t.trim_matches(|c| c == '[' || c == ']').to_string();
        }
        if i + 1 == line {
            let key = t.split('=').next().unwrap_or("").trim();
            if key.starts_with('[') || key.starts_with('#') || key.is_empty() {
                return section;
            }
            return if section.is_empty() {
                key.to_string()
            } else {
                format!("{section}.{key}")
            };
        }
    }
    section
}

struct Validator<'a> {
    text: &'a str,
    file: &'a str,
}

impl Validator<'_> {
    /// Finds `key = ...` in `[section]` (or the section header when the key is absent).
    fn locate(&self, section: &str, key: &str) -> (usize, usize) {
        let mut in_section = false;
        let mut header = (0, 0);
        for (i, l) in self.text.lines().enumerate() {
            let t = l.trim_start();
            if t.starts_with('[') {
                let name = t.split(']').next().unwrap_or("").trim_matches('[').trim();
                in_section = name == section;
                if in_section && header == (0, 0) {
                    header = (i + 1, 1);
                }
                continue;
            }
            if in_section && t.starts_with(key) && t[key.len()..].trim_start().starts_with('=') {
                return (i + 1, l.len() - t.len() + 1);
            }
        }
        header
    }

    fn err(&self, section: &str, key: &str, message: String) -> ConfigError {
        let (line, column) = self.locate(section, key);
        ConfigError {
            file: self.file.to_string(),
            line,
            column,
            field: format!("{section}.{key}"),
            message,
        }
    }

    fn positive(&self, section: &str, key: &str, v: f64, unit: &str) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(
                section,
                key,
                format!("expected a positive finite number [{unit}], got {v}"),
            ))
        }
    }

    fn non_negative(
        &self,
        section: &str,
        key: &str,
        v: f64,
        unit: &str,
    ) -> Result<f64, ConfigError> {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.err(
                section,
                key,
                format!("expected a finite number >= 0 [{unit}], got {v}"),
            ))
        }
    }

    /// A per-joint array of exactly `n` entries; `allow_inf` for limits that may be absent.
    fn joints(
        &self,
        section: &str,
        key: &str,
        v: &[f64],
        n: usize,
        min: f64,
        allow_inf: bool,
    ) -> Result<[f64; MAX_JOINTS], ConfigError> {
        if v.len() != n {
            return Err(self.err(
                section,
                key,
                format!(
                    "expected {n} entries (one per joint, plant.n_joints), got {}",
                    v.len()
                ),
            ));
        }
        let mut out = [0.0; MAX_JOINTS];
        for (i, (o, &x)) in out.iter_mut().zip(v).enumerate() {
            let ok = !x.is_nan() && (allow_inf || x.is_finite()) && x >= min;
            if !ok {
                return Err(self.err(
                    section,
                    key,
                    format!("entry {i} is {x}: expected a number >= {min}"),
                ));
            }
            *o = x;
        }
        Ok(out)
    }

    fn build(&self, raw: FileConfig) -> Result<Settings, ConfigError> {
        let rate_hz = self.positive("timing", "rate_hz", raw.timing.rate_hz, "Hz")?;
        if !(1.0..=20_000.0).contains(&rate_hz) {
            return Err(self.err(
                "timing",
                "rate_hz",
                format!("expected 1..=20000 Hz, got {rate_hz}"),
            ));
        }
        let period_ns = (1e9 / rate_hz).round() as u64;
        let time_scale = self.positive("timing", "time_scale", raw.timing.time_scale, "")?;
        if !(1.0..=100.0).contains(&time_scale) {
            return Err(self.err(
                "timing",
                "time_scale",
                format!("expected 1..=100 (plant seconds per wall second), got {time_scale}"),
            ));
        }
        // The clock spins for the last spin_us before each deadline, in wall time: more than a
        // tick period of wall time (`period / time_scale`) would spin through whole periods (and
        // a huge value overflowed to a wait that never sleeps).
        let wall_period_ns = (period_ns as f64 / time_scale).round() as u64;
        if raw.timing.spin_us.saturating_mul(1000) > wall_period_ns {
            return Err(self.err(
                "timing",
                "spin_us",
                format!(
                    "{} µs is longer than the tick period in wall time ({} µs at {rate_hz} Hz, \
                     time scale {time_scale})",
                    raw.timing.spin_us,
                    wall_period_ns / 1000
                ),
            ));
        }
        let clock = ClockKind::from_name(&raw.timing.clock).ok_or_else(|| {
            self.err(
                "timing",
                "clock",
                format!("expected \"wall\" or \"sim\", got {:?}", raw.timing.clock),
            )
        })?;
        if clock == ClockKind::Sim && time_scale != 1.0 {
            return Err(self.err(
                "timing",
                "time_scale",
                format!("{time_scale}: the time scale applies to clock = \"wall\" only"),
            ));
        }
        let dt = self.positive("policy", "dt", raw.policy.dt, "s")?;
        let ratio = dt * rate_hz;
        let ticks_per_step = ratio.round();
        if ticks_per_step < 1.0 || (ratio - ticks_per_step).abs() > 1e-6 {
            return Err(self.err(
                "policy",
                "dt",
                format!(
                    "the policy step must be a whole number of ticks: dt = {dt} s is {ratio} ticks at {rate_hz} Hz"
                ),
            ));
        }
        if raw.run.token == 0 {
            return Err(self.err(
                "run",
                "token",
                "0 is refused: it is the default of an unset field (a zero-initialised command carries it); pick a non-zero token".into(),
            ));
        }
        let status_rate = self.positive("run", "status_rate_hz", raw.run.status_rate_hz, "Hz")?;
        let status_every_ticks = ((rate_hz / status_rate).round() as u64).max(1);

        let rt = &raw.realtime;
        let fifo_priority = match rt.sched_fifo_priority {
            0 => None,
            p @ 1..=99 => Some(p as i32),
            p => {
                return Err(self.err(
                    "realtime",
                    "sched_fifo_priority",
                    format!("expected 0 (off) or 1..=99, got {p}"),
                ));
            }
        };

        let realtime = RealtimeSettings {
            fifo_priority,
            mlockall: rt.mlockall,
            cpu_affinity: rt.cpu_affinity.clone(),
        };
        shared_types::rt_setup::check(&crate::realtime::request(&realtime))
            .map_err(|e| self.err("realtime", "cpu_affinity", e.to_string()))?;

        let p = &raw.plant;
        let n = p.n_joints;
        if n == 0 || n > MAX_JOINTS || n > MAX_DU {
            return Err(self.err(
                "plant",
                "n_joints",
                format!("expected 1..={MAX_JOINTS}, got {n}"),
            ));
        }
        let command_mode = match p.command_mode.as_str() {
            "torque" => CommandMode::Torque,
            "velocity" => CommandMode::Velocity,
            other => {
                return Err(self.err(
                    "plant",
                    "command_mode",
                    format!("expected \"torque\" or \"velocity\", got \"{other}\""),
                ));
            }
        };
        let command_max = self.joints("plant", "command_max", &p.command_max, n, 0.0, false)?;
        let position_min = self.joints(
            "plant",
            "position_min",
            &p.position_min,
            n,
            f64::NEG_INFINITY,
            true,
        )?;
        let position_max = self.joints(
            "plant",
            "position_max",
            &p.position_max,
            n,
            f64::NEG_INFINITY,
            true,
        )?;
        let velocity_max = self.joints("plant", "velocity_max", &p.velocity_max, n, 0.0, true)?;
        let position_margin =
            self.non_negative("plant", "position_margin", p.position_margin, "rad")?;
        let velocity_margin =
            self.non_negative("plant", "velocity_margin", p.velocity_margin, "rad/s")?;
        for i in 0..n {
            if position_min[i] + 2.0 * position_margin >= position_max[i] {
                return Err(self.err(
                    "plant",
                    "position_max",
                    format!(
                        "joint {i}: position_max ({}) must exceed position_min ({}) by more than twice position_margin",
                        position_max[i], position_min[i]
                    ),
                ));
            }
            if velocity_max[i] <= velocity_margin {
                return Err(self.err(
                    "plant",
                    "velocity_max",
                    format!(
                        "joint {i}: velocity_max ({}) must exceed velocity_margin ({velocity_margin})",
                        velocity_max[i]
                    ),
                ));
            }
        }
        if p.stale_ticks == 0 {
            return Err(self.err(
                "plant",
                "stale_ticks",
                "expected at least 1 tick".to_string(),
            ));
        }

        let hold_kp = self.joints("hold", "kp", &raw.hold.kp, n, 0.0, false)?;
        let hold_kd = self.joints("hold", "kd", &raw.hold.kd, n, 0.0, false)?;
        let r = &raw.reset;
        let reset = ResetSettings {
            kp: self.joints("reset", "kp", &r.kp, n, 0.0, false)?,
            kd: self.joints("reset", "kd", &r.kd, n, 0.0, false)?,
            max_speed: self.positive("reset", "max_speed", r.max_speed, "rad/s")?,
            settle_position: self.positive("reset", "settle_position", r.settle_position, "rad")?,
            settle_velocity: self.positive(
                "reset",
                "settle_velocity",
                r.settle_velocity,
                "rad/s",
            )?,
            settle_ticks: (self.non_negative("reset", "settle_time", r.settle_time, "s")? * rate_hz)
                .round()
                .max(1.0) as u32,
            timeout_ticks: (self.positive("reset", "timeout", r.timeout, "s")? * rate_hz).round()
                as u64,
        };

        let plan_wait_s = raw.mpc.plan_wait_s;
        if !(plan_wait_s.is_finite() && plan_wait_s > 0.0 && plan_wait_s <= 3600.0) {
            return Err(self.err(
                "mpc",
                "plan_wait_s",
                format!("expected a number of seconds, 0 < s <= 3600, got {plan_wait_s}"),
            ));
        }
        let plan_wait_ns = (plan_wait_s * 1e9).round() as u64;
        let pol = &raw.policy;
        if pol.horizon == 0 || pol.horizon as usize > MAX_T {
            return Err(self.err(
                "policy",
                "horizon",
                format!("expected 1..={MAX_T} steps, got {}", pol.horizon),
            ));
        }
        let max_feedback = self.positive("policy", "max_feedback", pol.max_feedback, "")?;
        let max_feedforward =
            self.positive("policy", "max_feedforward", pol.max_feedforward, "")?;
        let max_noise = match pol.max_noise {
            Some(v) => self.positive("policy", "max_noise", v, "command unit")?,
            None => default_max_noise(&command_max[..n]),
        };
        let policy_wait_ticks =
            (self.non_negative("policy", "wait_for_policy", pol.wait_for_policy, "s")? * rate_hz)
                .round() as u64;

        let s = &raw.state;
        if s.ee_points.len() > MAX_EE_POINTS {
            return Err(self.err(
                "state",
                "ee_points",
                format!("at most {MAX_EE_POINTS} points, got {}", s.ee_points.len()),
            ));
        }
        let mut points = [[0.0; 3]; MAX_EE_POINTS];
        points[..s.ee_points.len()].copy_from_slice(&s.ee_points);
        if s.ee_velocities && s.ee_points.is_empty() {
            return Err(self.err(
                "state",
                "ee_velocities",
                "ee_velocities needs at least one entry in ee_points".to_string(),
            ));
        }
        let np = s.ee_points.len();
        let dx = n * usize::from(s.joint_positions)
            + n * usize::from(s.joint_velocities)
            + 3 * np
            + 3 * np * usize::from(s.ee_velocities);
        if dx == 0 || dx > MAX_DX {
            return Err(self.err(
                "state",
                "joint_positions",
                format!("the state vector has dX = {dx}; expected 1..={MAX_DX}"),
            ));
        }
        let layout = StateLayout {
            joint_positions: s.joint_positions,
            joint_velocities: s.joint_velocities,
            n_points: np,
            points,
            ee_velocities: s.ee_velocities,
            dx,
        };
        let robot = match &raw.robot {
            Some(r) => Some(self.robot(r, n)?),
            None => None,
        };
        if np > 0 && robot.is_none() {
            return Err(self.err(
                "state",
                "ee_points",
                "end-effector points need the robot model: add [robot] model = \"jaco2\" (or a model file)"
                    .to_string(),
            ));
        }

        if p.state_per_step && f64::from(p.stale_ticks) <= ticks_per_step {
            return Err(self.err(
                "plant",
                "stale_ticks",
                format!(
                    "a plant that publishes once per policy step ({ticks_per_step} ticks, plant.state_per_step) needs more ticks than that before its state is stale, got {}",
                    p.stale_ticks
                ),
            ));
        }
        Ok(Settings {
            token: raw.run.token,
            first_episode_id: raw.run.first_episode_id,
            rate_hz,
            period_ns,
            wall_period_ns,
            clock,
            ticks_per_step: ticks_per_step as u32,
            spin_ns: raw.timing.spin_us.saturating_mul(1000),
            status_every_ticks,
            realtime,
            n_joints: n,
            command_mode,
            command_max,
            position_min,
            position_max,
            velocity_max,
            position_margin,
            velocity_margin,
            stale_ticks: p.stale_ticks,
            state_per_step: p.state_per_step,
            frozen_states: p.frozen_states,
            hold_kp,
            hold_kd,
            reset,
            horizon: pol.horizon,
            max_feedback,
            max_feedforward,
            max_noise,
            policy_wait_ticks,
            plan_wait_ns,
            layout,
            robot,
        })
    }

    /// Loads `[robot]`: a shipped model by name or a model file relative to the configuration
    /// file; its joints must be the plant's.
    fn robot(&self, r: &RobotSection, n: usize) -> Result<RobotSettings, ConfigError> {
        let base = Path::new(self.file).parent().unwrap_or(Path::new(""));
        let model =
            robot_model::builtin::load_by_name_or_path(&r.model, base, r.end_effector.as_deref())
                .map_err(|e| self.err("robot", "model", e.to_string()))?;
        if model.nq() != n {
            return Err(self.err(
                "robot",
                "model",
                format!(
                    "the model {} has {} joints; plant.n_joints is {n}",
                    model.name,
                    model.nq()
                ),
            ));
        }
        let chain = model
            .fixed_chain()
            .map_err(|e| self.err("robot", "model", e.to_string()))?;
        let plant_view = match r.end_effector {
            None => chain,
            Some(_) => robot_model::builtin::load_by_name_or_path(&r.model, base, None)
                .and_then(|m| m.fixed_chain())
                .map_err(|e| self.err("robot", "model", e.to_string()))?,
        };
        let wait_for_description_s =
            self.positive("robot", "wait_for_description", r.wait_for_description, "s")?;
        Ok(RobotSettings {
            model: r.model.clone(),
            name: model.name.clone(),
            chain,
            plant_view,
            wait_for_description_s,
        })
    }
}

/// The default `policy.max_noise`: a quarter of the smallest positive command limit.
pub fn default_max_noise(command_max: &[f64]) -> f64 {
    let smallest = command_max
        .iter()
        .copied()
        .filter(|v| *v > 0.0)
        .fold(f64::INFINITY, f64::min);
    if smallest.is_finite() {
        0.25 * smallest
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small valid configuration (2 joints) the tests edit.
    pub(crate) const SMALL: &str = r#"
[run]
token = 77
[timing]
rate_hz = 100.0
[plant]
n_joints = 2
command_mode = "torque"
command_max = [10.0, 10.0]
position_min = [-3.0, -inf]
position_max = [3.0, inf]
velocity_max = [5.0, 5.0]
position_margin = 0.1
velocity_margin = 0.5
stale_ticks = 5
[hold]
kp = [20.0, 20.0]
kd = [2.0, 2.0]
[reset]
kp = [20.0, 20.0]
kd = [2.0, 2.0]
max_speed = 1.0
settle_position = 0.01
settle_velocity = 0.05
settle_time = 0.05
timeout = 5.0
[policy]
dt = 0.05
horizon = 10
max_feedback = 1000.0
max_feedforward = 100.0
"#;

    #[test]
    fn the_clock_is_wall_by_default_sim_on_request_and_anything_else_is_refused() {
        let s = Settings::from_toml_str(SMALL, "small.toml").unwrap();
        assert_eq!(s.clock, ClockKind::Wall);
        let sim = SMALL.replace("rate_hz = 100.0", "rate_hz = 100.0\nclock = \"sim\"");
        let s = Settings::from_toml_str(&sim, "sim.toml").unwrap();
        assert_eq!(s.clock, ClockKind::Sim);
        assert_eq!(s.wall_period_ns, s.period_ns);
        let bad = SMALL.replace("rate_hz = 100.0", "rate_hz = 100.0\nclock = \"simulated\"");
        let e = Settings::from_toml_str(&bad, "bad.toml").unwrap_err();
        assert_eq!(e.field, "timing.clock");
        assert!(e.message.contains("\"simulated\""), "{e}");
        let scaled = sim.replace("clock = \"sim\"", "clock = \"sim\"\ntime_scale = 2.0");
        let e = Settings::from_toml_str(&scaled, "bad.toml").unwrap_err();
        assert_eq!(e.field, "timing.time_scale");
        assert!(e.message.contains("wall"), "{e}");
    }

    #[test]
    fn the_plan_wait_is_5_s_by_default_and_must_be_a_positive_number_of_seconds() {
        let s = Settings::from_toml_str(SMALL, "small.toml").unwrap();
        assert_eq!(s.plan_wait_ns, 5_000_000_000);
        let set = |v: &str| format!("{SMALL}[mpc]\nplan_wait_s = {v}\n");
        let s = Settings::from_toml_str(&set("0.25"), "mpc.toml").unwrap();
        assert_eq!(s.plan_wait_ns, 250_000_000);
        for bad in ["0.0", "-1.0", "nan", "inf", "4000.0"] {
            let text = set(bad);
            let e = Settings::from_toml_str(&text, "bad.toml").unwrap_err();
            assert_eq!(e.field, "mpc.plan_wait_s", "{bad}: {e}");
            let line = text
                .lines()
                .position(|l| l.starts_with("plan_wait_s"))
                .unwrap()
                + 1;
            assert_eq!(e.line, line, "{bad}: {e}");
            assert!(e.message.contains("0 < s <= 3600"), "{e}");
        }
        let e = Settings::from_toml_str(&format!("{SMALL}[mpc]\nplan_wait = 1.0\n"), "bad.toml")
            .unwrap_err();
        assert!(e.to_string().contains("plan_wait"), "{e}");
    }

    #[test]
    fn parses_a_small_configuration() {
        let s = Settings::from_toml_str(SMALL, "small.toml").unwrap();
        assert_eq!(s.ticks_per_step, 5);
        assert_eq!(s.period_ns, 10_000_000);
        assert_eq!(s.layout.dx, 4);
        assert_eq!(s.position_max[1], f64::INFINITY);
    }

    #[test]
    fn token_0_is_refused_naming_file_line_and_field() {
        let bad = SMALL.replace("token = 77", "token = 0");
        let e = Settings::from_toml_str(&bad, "bad.toml").unwrap_err();
        let line = bad.lines().position(|l| l == "token = 0").unwrap() + 1;
        assert_eq!(
            (e.file.as_str(), e.line, e.field.as_str()),
            ("bad.toml", line, "run.token")
        );
        assert!(e.message.contains("0 is refused"), "{e}");
    }

    #[test]
    fn a_type_error_names_file_line_and_field() {
        let bad = SMALL.replace("stale_ticks = 5", "stale_ticks = \"five\"");
        let e = Settings::from_toml_str(&bad, "bad.toml").unwrap_err();
        let line = bad.lines().position(|l| l.contains("\"five\"")).unwrap() + 1;
        assert_eq!((e.file.as_str(), e.line), ("bad.toml", line));
        assert_eq!(e.field, "plant.stale_ticks");
        assert!(
            e.to_string().starts_with(&format!("bad.toml:{line}:")),
            "{e}"
        );
    }

    #[test]
    fn a_missing_section_is_not_named_after_a_comment() {
        let e = Settings::from_toml_str("# a comment\n", "bad.toml").unwrap_err();
        assert!(!e.field.contains('#'), "{e}");
        assert!(e.to_string().contains("missing field"), "{e}");
    }

    #[test]
    fn an_unreadable_file_has_no_made_up_position() {
        let e = Settings::load(Path::new("/nonexistent/c.toml")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("/nonexistent/c.toml: cannot read"),
            "{e}"
        );
    }

    #[test]
    fn an_unknown_field_is_named() {
        let bad = SMALL.replace("[hold]\n", "[hold]\nkpp = 3\n");
        let e = Settings::from_toml_str(&bad, "bad.toml").unwrap_err();
        assert_eq!(e.field, "hold.kpp", "{e}");
    }

    #[test]
    fn a_policy_step_that_is_not_a_whole_number_of_ticks_is_rejected() {
        let bad = SMALL.replace("dt = 0.05", "dt = 0.055");
        let e = Settings::from_toml_str(&bad, "bad.toml").unwrap_err();
        assert_eq!(e.field, "policy.dt");
        let line = bad.lines().position(|l| l.starts_with("dt =")).unwrap() + 1;
        assert_eq!(e.line, line);
    }

    #[test]
    fn a_wrong_joint_count_is_rejected() {
        let bad = SMALL.replace("kd = [2.0, 2.0]\n[reset]", "kd = [2.0]\n[reset]");
        let e = Settings::from_toml_str(&bad, "bad.toml").unwrap_err();
        assert_eq!(e.field, "hold.kd");
        assert!(e.message.contains("expected 2 entries"), "{e}");
    }

    #[test]
    fn the_shipped_configurations_are_valid() {
        for f in ["jaco2.toml", "arm2d.toml", "pointmass.toml"] {
            let p = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../config")
                .join(f);
            let s = Settings::load(&p).unwrap_or_else(|e| panic!("{e}"));
            assert!(s.layout.dx <= MAX_DX);
            let robot = s.robot.unwrap_or_else(|| panic!("{f} names a robot model"));
            assert_eq!(robot.chain.nq(), s.n_joints, "{f}");
        }
    }

    fn with_robot(robot: &str) -> String {
        format!("{SMALL}[robot]\n{robot}\n")
    }

    #[test]
    fn the_robot_model_is_loaded_by_name() {
        let s = Settings::from_toml_str(&with_robot("model = \"arm2d\""), "c.toml").unwrap();
        let r = s.robot.unwrap();
        assert_eq!((r.model.as_str(), r.name.as_str()), ("arm2d", "arm2d"));
        assert_eq!(r.wait_for_description_s, 10.0);
        assert_eq!(r.description().n_joints, 2);
    }

    #[test]
    fn a_robot_model_with_another_joint_count_is_rejected() {
        let e = Settings::from_toml_str(&with_robot("model = \"jaco2\""), "c.toml").unwrap_err();
        assert_eq!(e.field, "robot.model");
        assert!(
            e.message.contains("has 6 joints; plant.n_joints is 2"),
            "{e}"
        );
    }

    #[test]
    fn an_unknown_robot_model_is_named() {
        let e = Settings::from_toml_str(&with_robot("model = \"jaco3\""), "c.toml").unwrap_err();
        assert_eq!(e.field, "robot.model");
        assert!(e.message.contains("\"jaco3\""), "{e}");
        assert!(
            e.message.contains("jaco2, jaco2_7dof, arm2d, pointmass"),
            "{e}"
        );
    }

    #[test]
    fn a_robot_model_file_is_found_relative_to_the_configuration() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("planar.urdf"),
            r#"<robot name="planar"><link name="base"/><link name="a"/><link name="b"/>
<joint name="j1" type="continuous"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/></joint>
<joint name="j2" type="continuous"><parent link="a"/><child link="b"/><origin xyz="1 0 0"/><axis xyz="0 0 1"/></joint>
</robot>"#,
        )
        .unwrap();
        let cfg = dir.path().join("c.toml");
        std::fs::write(&cfg, with_robot("model = \"planar.urdf\"")).unwrap();
        let s = Settings::load(&cfg).unwrap();
        assert_eq!(s.robot.unwrap().name, "planar");
        std::fs::write(&cfg, with_robot("model = \"missing.urdf\"")).unwrap();
        let e = Settings::load(&cfg).unwrap_err();
        assert!(e.message.contains("missing.urdf"), "{e}");
    }

    #[test]
    fn a_spin_longer_than_the_period_is_a_configuration_error() {
        let bad = SMALL.replace("[timing]", "[timing]\nspin_us = 10001");
        let e = Settings::from_toml_str(&bad, "c.toml").unwrap_err();
        assert_eq!(e.field, "timing.spin_us", "{e}");
        assert!(e.message.contains("longer than the tick period"), "{e}");
        assert!(e.line > 0, "{e}");
        let ok = SMALL.replace("[timing]", "[timing]\nspin_us = 10000");
        assert!(Settings::from_toml_str(&ok, "c.toml").is_ok());
        // At 5 times real time the tick period is 2 ms of wall time, which the spin must fit in.
        let fast = SMALL.replace("[timing]", "[timing]\nspin_us = 10000\ntime_scale = 5.0");
        let e = Settings::from_toml_str(&fast, "c.toml").unwrap_err();
        assert_eq!(e.field, "timing.spin_us", "{e}");
        assert!(e.message.contains("2000 µs"), "{e}");
    }

    #[test]
    fn a_cpu_the_machine_does_not_have_is_a_configuration_error() {
        let bad = SMALL.replace("[timing]", "[realtime]\ncpu_affinity = [100000]\n[timing]");
        let e = Settings::from_toml_str(&bad, "c.toml").unwrap_err();
        assert_eq!(e.field, "realtime.cpu_affinity");
        assert!(e.message.contains("CPU 100000 does not exist"), "{e}");
    }
}
