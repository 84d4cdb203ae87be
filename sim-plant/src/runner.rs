//! [`PlantRunner`]: what a hardware stand-in does between two link messages, without the link.
//!
//! `sim-plant serve` is meant to be a thin shell over this type: it receives commands, calls
//! [`PlantRunner::apply_command`] (NaN refused, over-limit clamped, both counted), calls
//! [`PlantRunner::tick`] once per link period (zero-order hold of the newest command over the
//! physics steps of the period, then one sensor reading), and publishes
//! [`PlantRunner::measurement`]. Its watchdog calls [`PlantRunner::engage_hold`] when commands
//! stop, which holds the pose where it fired, as a real arm drops out of torque mode.
//!
//! Configuration comes from the `[plant]` table of a run's TOML file ([`PlantConfig`]).

use serde::Deserialize;

use crate::any::AnyPlant;
use crate::error::{SimError, check_vec};
use crate::integrator::{IntegratorSettings, Method, Simulator};
use crate::jaco2::{Jaco2Settings, Jaco2Variant, jaco2};
use crate::plant::{ActuatorMode, Plant};
use crate::sensor::{Sensor, SensorFault, SensorSettings};

/// The `[plant]` table of a run configuration; every field is optional.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Plant name: `arm2d`, `pointmass`, `jaco2`, `jaco2_7dof`, or a path to a `.urdf` file.
    pub plant: String,
    /// Actuator mode (`torque`, `gravity_compensated_torque`, `motor_speed`, `velocity_set`);
    /// default: the plant's published one (`arm2d` motor_speed, `pointmass` velocity_set,
    /// otherwise torque).
    pub mode: Option<String>,
    /// Link rate \[Hz\]: states published and commands applied per second. Default: 100 Hz for
    /// `jaco2` (the Jaco 2 API's rate), 1000 Hz for URDFs, the Box2D rate (20 Hz) for the GPS
    /// worlds. At most the physics rate.
    pub rate_hz: Option<f64>,
    /// Integration method: `rk4` or `semi_implicit_euler`.
    pub integrator: String,
    /// Physics step \[s\] (continuous plants).
    pub physics_dt: f64,
    /// Largest joint rotation per RK4 substep \[rad\].
    pub max_substep_rotation: f64,
    /// Jaco 2 only: lump the finger links into the hand.
    pub fingers: bool,
    /// `jaco2` and URDFs: joint friction (ASSUMED figures for the Jaco 2).
    pub friction: bool,
    /// `jaco2` and URDFs: rotor inertia (ASSUMED figures for the Jaco 2).
    pub armature: bool,
    /// Enforce joint position limits as hard stops.
    pub position_limits: bool,
    /// Initial joint positions [rad or m]; default: `home` for `jaco2`, the published start for
    /// the GPS worlds, zeros for URDFs.
    pub initial_q: Option<Vec<f64>>,
    /// Seed of the sensor noise.
    pub seed: u64,
    /// Position noise standard deviation [rad or m].
    pub position_noise_std: f64,
    /// Velocity noise standard deviation [rad/s or m/s].
    pub velocity_noise_std: f64,
    /// Quantise positions to the encoder resolution (`jaco2`: the published figures).
    pub encoder_quantization: bool,
    /// Measurement latency [physics steps].
    pub latency_steps: usize,
    /// Report velocities scaled like the Jaco 2 firmware (≈ 0.5; `jaco2` only).
    pub firmware_velocity_scale: bool,
    /// Safe-hold servo bandwidth [rad/s]: per joint `kp = M_ii ω²`, `kd = 2 ζ M_ii ω` with
    /// `M(q)` at the pose where the hold fired.
    pub hold_bandwidth: f64,
    /// Safe-hold damping ratio ζ.
    pub hold_damping_ratio: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        let integ = IntegratorSettings::default();
        Self {
            plant: "jaco2".into(),
            mode: None,
            rate_hz: None,
            integrator: "rk4".into(),
            physics_dt: integ.physics_dt,
            max_substep_rotation: integ.max_substep_rotation,
            fingers: false,
            friction: false,
            armature: false,
            position_limits: true,
            initial_q: None,
            seed: 0,
            position_noise_std: 0.0,
            velocity_noise_std: 0.0,
            encoder_quantization: false,
            latency_steps: 0,
            firmware_velocity_scale: false,
            hold_bandwidth: 30.0,
            hold_damping_ratio: 1.0,
        }
    }
}

impl PlantConfig {
    /// Parses a `[plant]` table from TOML text (`source` names it in error messages).
    pub fn from_toml(text: &str, source: &str) -> Result<Self, SimError> {
        toml::from_str(text).map_err(|e| SimError::Toml {
            path: source.to_string(),
            message: e.to_string(),
        })
    }
}

/// What [`PlantRunner::apply_command`] did with a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandOutcome {
    /// Taken as it was.
    Accepted,
    /// Some entries exceeded the effort limits and were clamped.
    Clamped,
    /// Refused (wrong length or a non-finite entry); the previous command stays in force.
    Rejected,
}

/// A simulated plant stepped at its link rate, with sensing, command checks and a safe hold.
#[derive(Debug, Clone)]
pub struct PlantRunner {
    sim: Simulator<AnyPlant>,
    sensor: Sensor,
    steps_per_period: usize,
    period: f64,
    command: Vec<f64>,
    holding: bool,
    hold_q: Vec<f64>,
    hold_kp: Vec<f64>,
    hold_kd: Vec<f64>,
    hold_mass: Vec<f64>,
    hold_bandwidth: f64,
    hold_damping_ratio: f64,
    hold_u: Vec<f64>,
    hold_x: Vec<f64>,
    measured: Vec<f64>,
    clamped: u64,
    rejected: u64,
    initial: Vec<f64>,
    /// The impulse's torque and the physics steps it still lasts ([`Self::start_impulse`]).
    impulse_tau: Vec<f64>,
    impulse_left: u64,
    impulse_on: bool,
    impulse_steps: u64,
}

fn bad(field: &'static str, message: String) -> SimError {
    SimError::InvalidSettings { field, message }
}

impl PlantRunner {
    /// Builds the plant, integrator and sensor from `config`, and puts the plant at its initial
    /// state. All buffers are allocated here.
    pub fn new(config: &PlantConfig) -> Result<Self, SimError> {
        let mode = config.mode.as_deref().map(str::parse).transpose()?;
        let plant = match config.plant.as_str() {
            "jaco2" | "jaco2_7dof" => AnyPlant::Chain(jaco2(&Jaco2Settings {
                variant: if config.plant == "jaco2" {
                    Jaco2Variant::J2n6s300
                } else {
                    Jaco2Variant::J2s7s300
                },
                mode: mode.unwrap_or(ActuatorMode::Torque),
                fingers: config.fingers,
                friction: config.friction,
                armature: config.armature,
                position_limits: config.position_limits,
            })?),
            name if name.to_ascii_lowercase().ends_with(".urdf") => {
                AnyPlant::Chain(crate::plant::ChainPlant::from_urdf_file(
                    name,
                    None,
                    crate::plant::ChainPlantSettings {
                        mode: mode.unwrap_or(ActuatorMode::Torque),
                        friction: config.friction,
                        armature: config.armature,
                        position_limits: config.position_limits,
                        ..crate::plant::ChainPlantSettings::default()
                    },
                )?)
            }
            name => AnyPlant::from_name(name, mode)?,
        };
        let method = match config.integrator.as_str() {
            "rk4" => Method::Rk4,
            "semi_implicit_euler" => Method::SemiImplicitEuler,
            other => {
                return Err(bad(
                    "integrator",
                    format!("{other:?} (expected rk4 or semi_implicit_euler)"),
                ));
            }
        };
        let sim = Simulator::new(
            plant,
            IntegratorSettings {
                method,
                physics_dt: config.physics_dt,
                max_substep_rotation: config.max_substep_rotation,
                ..IntegratorSettings::default()
            },
        )?;
        let plant = sim.plant();
        let n = plant.nq();
        let is_jaco = config.plant == "jaco2" || config.plant == "jaco2_7dof";
        let figures = if is_jaco {
            let variant = if config.plant == "jaco2" {
                Jaco2Variant::J2n6s300
            } else {
                Jaco2Variant::J2s7s300
            };
            Some(crate::jaco2::jaco2_figures(variant)?)
        } else {
            None
        };
        let default_rate = match (&plant, is_jaco) {
            (_, true) => 100.0,
            _ => plant.discrete_period().map_or(1000.0, |h| 1.0 / h),
        };
        let rate = config.rate_hz.unwrap_or(default_rate);
        if !(rate.is_finite() && rate > 0.0) {
            return Err(bad("rate_hz", format!("{rate} (expected > 0 Hz)")));
        }
        let period = 1.0 / rate;
        let steps_per_period = sim.steps_in(period).map_err(|_| {
            bad(
                "rate_hz",
                format!(
                    "{rate} Hz: the link period must be a whole number of {} s steps",
                    sim.dt()
                ),
            )
        })?;
        let sensor = Sensor::new(
            SensorSettings {
                seed: config.seed,
                position_noise_std: config.position_noise_std,
                velocity_noise_std: config.velocity_noise_std,
                encoder_resolution: match (&figures, config.encoder_quantization) {
                    (Some(f), true) => f.encoder_resolution.clone(),
                    (None, true) => {
                        return Err(bad(
                            "encoder_quantization",
                            format!("no encoder figures for plant {}", config.plant),
                        ));
                    }
                    (_, false) => Vec::new(),
                },
                latency_steps: config.latency_steps,
                velocity_scale: match (&figures, config.firmware_velocity_scale) {
                    (Some(f), true) => f.reported_velocity_scale,
                    (None, true) => {
                        return Err(bad(
                            "firmware_velocity_scale",
                            format!("no firmware figures for plant {}", config.plant),
                        ));
                    }
                    (_, false) => 1.0,
                },
            },
            n,
        )?;
        let q0 = match (&config.initial_q, &figures) {
            (Some(q), _) => q.clone(),
            (None, Some(f)) => f.named_poses.get("home").cloned().unwrap_or(vec![0.0; n]),
            (None, None) => match plant.name() {
                "arm2d" => crate::arm2d::X0[..2].to_vec(),
                "pointmass" => crate::pointmass::X0[..2].to_vec(),
                _ => vec![0.0; n],
            },
        };
        check_vec("initial_q", &q0, n)?;
        for (field, v) in [
            ("hold_bandwidth", config.hold_bandwidth),
            ("hold_damping_ratio", config.hold_damping_ratio),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, format!("{v} (expected a finite value > 0)")));
            }
        }
        let mut initial = q0;
        initial.extend(std::iter::repeat_n(0.0, n));
        let mut runner = Self {
            sim,
            sensor,
            steps_per_period,
            period,
            command: vec![0.0; n],
            holding: false,
            hold_q: vec![0.0; n],
            hold_kp: vec![0.0; n],
            hold_kd: vec![0.0; n],
            hold_mass: vec![0.0; n * n],
            hold_bandwidth: config.hold_bandwidth,
            hold_damping_ratio: config.hold_damping_ratio,
            hold_u: vec![0.0; n],
            hold_x: vec![0.0; 2 * n],
            measured: vec![0.0; 2 * n],
            clamped: 0,
            rejected: 0,
            initial: initial.clone(),
            impulse_tau: vec![0.0; n],
            impulse_left: 0,
            impulse_on: false,
            impulse_steps: 0,
        };
        runner.reset(&initial)?;
        Ok(runner)
    }

    /// The simulator (plant, state, time).
    pub fn simulator(&self) -> &Simulator<AnyPlant> {
        &self.sim
    }

    /// Link period \[s\].
    pub fn period(&self) -> f64 {
        self.period
    }

    /// Physics steps per link period.
    pub fn steps_per_period(&self) -> usize {
        self.steps_per_period
    }

    /// The latest measurement `[q; q̇]` (what a hardware bridge would publish).
    pub fn measurement(&self) -> &[f64] {
        &self.measured
    }

    /// The command in force.
    pub fn command(&self) -> &[f64] {
        &self.command
    }

    /// Commands clamped so far.
    pub fn clamped_commands(&self) -> u64 {
        self.clamped
    }

    /// Commands refused so far.
    pub fn rejected_commands(&self) -> u64 {
        self.rejected
    }

    /// Whether the safe hold is engaged.
    pub fn holding(&self) -> bool {
        self.holding
    }

    /// The initial state the runner was built with.
    pub fn initial_state(&self) -> &[f64] {
        &self.initial
    }

    /// Puts the plant at `x`, clears the hold, the command, the sensor history and the counters.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    /// An impulse in progress ends; a payload stays.
    pub fn reset(&mut self, x: &[f64]) -> Result<(), SimError> {
        self.stop_impulse();
        self.sim.reset(x)?;
        self.sensor.reset();
        self.command.fill(0.0);
        self.holding = false;
        self.clamped = 0;
        self.rejected = 0;
        self.sensor.measure(self.sim.state(), &mut self.measured)
    }

    /// Takes a new command (held until the next one): non-finite or wrong-length commands are
    /// refused, entries beyond the effort limits are clamped; both are counted.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn apply_command(&mut self, u: &[f64]) -> CommandOutcome {
        if u.len() != self.command.len() || u.iter().any(|v| !v.is_finite()) {
            self.rejected += 1;
            return CommandOutcome::Rejected;
        }
        let plant = self.sim.plant();
        let limited = matches!(
            plant.mode(),
            ActuatorMode::Torque | ActuatorMode::GravityCompensatedTorque
        );
        let mut outcome = CommandOutcome::Accepted;
        for (i, (c, &v)) in self.command.iter_mut().zip(u).enumerate() {
            let lim = if limited {
                plant
                    .limits()
                    .effort
                    .get(i)
                    .copied()
                    .unwrap_or(f64::INFINITY)
            } else {
                f64::INFINITY
            };
            *c = v.clamp(-lim, lim);
            if *c != v {
                outcome = CommandOutcome::Clamped;
            }
        }
        if outcome == CommandOutcome::Clamped {
            self.clamped += 1;
        }
        outcome
    }

    /// Engages the safe hold at the current pose (idempotent): torque plants get gravity
    /// compensation plus a critically damped joint servo toward that pose (gains from the mass
    /// matrix there), servo plants a zero target speed / velocity.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn engage_hold(&mut self) -> Result<(), SimError> {
        if self.holding {
            return Ok(());
        }
        let n = self.hold_q.len();
        self.hold_q.copy_from_slice(&self.sim.state()[..n]);
        let (p, d) = self.sim.plant_and_data();
        p.mass_matrix(d, &self.hold_q, &mut self.hold_mass)?;
        let (w, z) = (self.hold_bandwidth, self.hold_damping_ratio);
        for i in 0..n {
            let m = self.hold_mass[i * n + i];
            self.hold_kp[i] = m * w * w;
            self.hold_kd[i] = 2.0 * z * m * w;
        }
        self.holding = true;
        Ok(())
    }

    /// Starts an external torque impulse: `tau` (one entry per joint) added to the joint torques
    /// of the next `duration_s` of physics, rounded to whole physics steps (at least one), then
    /// removed; a new impulse replaces one in progress. Returns the steps it lasts. Refused by
    /// a discrete-time servo mode ([`Plant::set_external_torque`]), for a non-finite entry and
    /// a duration that is not finite and > 0.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn start_impulse(&mut self, tau: &[f64], duration_s: f64) -> Result<u64, SimError> {
        check_vec("impulse torque", tau, self.impulse_tau.len())?;
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return Err(bad(
                "impulse",
                format!("{duration_s} s (expected a finite duration > 0)"),
            ));
        }
        if self.sim.plant().discrete_period().is_some() {
            let (p, d) = self.sim.plant_and_data();
            // Refused with the plant's own reason.
            p.set_external_torque(d, tau)?;
        }
        let steps = ((duration_s / self.sim.dt()).round() as u64).max(1);
        self.stop_impulse();
        self.impulse_tau.copy_from_slice(tau);
        self.impulse_left = steps;
        Ok(steps)
    }

    /// Ends an impulse in progress (no-op without one).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn stop_impulse(&mut self) {
        self.impulse_left = 0;
        if self.impulse_on {
            self.impulse_on = false;
            self.impulse_tau.fill(0.0);
            let (p, d) = self.sim.plant_and_data();
            let _ = p.set_external_torque(d, &self.impulse_tau);
        }
    }

    /// Physics steps of the impulse in progress still to come.
    pub fn impulse_remaining(&self) -> u64 {
        self.impulse_left
    }

    /// Physics steps run under an impulse since the runner was built.
    pub fn impulse_steps(&self) -> u64 {
        self.impulse_steps
    }

    /// Attaches a point mass at the end effector ([`Plant::set_payload`]) from the next physics
    /// step on; 0 kg removes it. Kept by [`Self::reset`].
    pub fn set_payload(&mut self, mass_kg: f64, offset: [f64; 3]) -> Result<(), SimError> {
        self.sim.plant_mut().set_payload(mass_kg, offset)
    }

    /// Injects a sensor fault (NaN or frozen readings) from the next physics step on; cleared by
    /// [`SensorFault::None`] or [`Self::reset`].
    pub fn set_sensor_fault(&mut self, fault: SensorFault) {
        self.sensor.set_fault(fault);
    }

    /// Releases the safe hold: the last accepted command applies again.
    pub fn release_hold(&mut self) {
        self.holding = false;
    }

    /// Advances one link period with the command in force (or the safe hold) and returns the
    /// measurement at its end (the sensor samples every physics step, so latency counts steps).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn tick(&mut self) -> Result<&[f64], SimError> {
        for _ in 0..self.steps_per_period {
            self.physics_step()?;
            self.sensor.measure(self.sim.state(), &mut self.measured)?;
        }
        Ok(&self.measured)
    }

    /// One physics step under the command in force or the hold, and the impulse in progress.
    fn physics_step(&mut self) -> Result<(), SimError> {
        if self.impulse_left > 0 && !self.impulse_on {
            let (p, d) = self.sim.plant_and_data();
            p.set_external_torque(d, &self.impulse_tau)?;
            self.impulse_on = true;
        }
        let r = self.actuated_step();
        if self.impulse_on {
            self.impulse_steps += 1;
            self.impulse_left = self.impulse_left.saturating_sub(1);
            if self.impulse_left == 0 {
                self.stop_impulse();
            }
        }
        r
    }

    fn actuated_step(&mut self) -> Result<(), SimError> {
        {
            match self.holding {
                false => self.sim.step(&self.command)?,
                true => {
                    let n = self.hold_q.len();
                    let mode = self.sim.plant().mode();
                    match mode {
                        ActuatorMode::MotorSpeed | ActuatorMode::VelocitySet => {
                            self.hold_u.fill(0.0)
                        }
                        ActuatorMode::Torque | ActuatorMode::GravityCompensatedTorque => {
                            let x = self.sim.state();
                            self.hold_x.copy_from_slice(x);
                            let (q, qd) = self.hold_x.split_at(n);
                            let (p, d) = self.sim.plant_and_data();
                            if mode == ActuatorMode::Torque {
                                p.gravity(d, q, &mut self.hold_u)?;
                            } else {
                                // The plant's own base adds gravity compensation.
                                self.hold_u.fill(0.0);
                            }
                            for i in 0..n {
                                self.hold_u[i] += self.hold_kp[i] * (self.hold_q[i] - q[i])
                                    - self.hold_kd[i] * qd[i];
                            }
                        }
                    }
                    let u = std::mem::take(&mut self.hold_u);
                    let r = self.sim.step(&u);
                    self.hold_u = u;
                    r?;
                }
            }
        }
        Ok(())
    }
}
