//! The simulated Gen2 base: sim-plant's Jaco 2 (the configuration of `config/sim_jaco2.toml`:
//! gravity-compensated torque mode, rotor inertia on) behind the firmware's conventions — degrees,
//! the 100 Hz loop with its one-period command delay, the position/torque mode switch, the
//! firmware's own limits and fallbacks.

use kinova_api::{INACTIVITY_ZERO_TORQUE, MAX_ACTUATORS, POSITION, TORQUE};
use shared_types::{AdminMsg, AdminOp, AdminStatus, StepMsg};
use sim_plant::disturb::Disturbances;
use sim_plant::{AnyData, AnyPlant, Plant, PlantConfig, PlantRunner};

use crate::config::{PERIOD_MS, Settings};

/// The `[plant]` table `sim-plant serve --plant jaco2 --config config/sim_jaco2.toml` runs with.
const SIM_JACO2_TOML: &str = include_str!("../../config/sim_jaco2.toml");

#[derive(serde::Deserialize)]
struct SimFile {
    plant: PlantConfig,
}

/// A mode change the firmware made by itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// No torque command for the inactivity time.
    Inactivity,
    /// A joint beyond `SetActuatorMaxVelocity`.
    MaxVelocity,
    /// The device disappeared (`faults.disappear_after_periods`).
    DeviceGone,
    /// The simulation failed (a physics error): the stand-in's own fault, every later call 666.
    Fault,
}

impl Event {
    /// The call log's `event`.
    pub fn as_str(self) -> &'static str {
        match self {
            Event::Inactivity => "inactivity",
            Event::MaxVelocity => "max_velocity",
            Event::DeviceGone => "device_gone",
            Event::Fault => "fault",
        }
    }
}

/// What the getters report, in the vendor's units, refreshed at the end of each period (unless
/// the sensor is frozen).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reading {
    /// Joint angles [deg].
    pub q_deg: [f32; MAX_ACTUATORS],
    /// Joint velocities [°/s], signed (encoded on the way out).
    pub qd_deg: [f32; MAX_ACTUATORS],
    /// Total joint torques [N·m] (gravity included).
    pub tau: [f32; MAX_ACTUATORS],
    /// Joint torques without gravity [N·m].
    pub tau_gravity_free: [f32; MAX_ACTUATORS],
}

/// The firmware settings a caller made (recorded; some act).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Firmware {
    /// `SetTorqueCommandMax` [N·m] (default: the model's effort limits).
    pub torque_max: [f64; MAX_ACTUATORS],
    /// `SetActuatorMaxVelocity` [°/s] (default: none).
    pub max_velocity_deg: [f64; MAX_ACTUATORS],
    /// `SetTorqueInactivityTimeMainController` [ms].
    pub inactivity_ms: u64,
    /// `SetTorqueInactivityType`: [`INACTIVITY_ZERO_TORQUE`] (the Jaco 2's documented default:
    /// the command is set to zero, the base stays in torque mode) or `INACTIVITY_POSITION`
    /// (back to position mode).
    pub inactivity_type: i32,
    /// `SetTorqueRateLimiter` (recorded only).
    pub rate_limiter: Option<[f64; MAX_ACTUATORS]>,
    /// `SetTorqueControlType`.
    pub torque_control_type: i32,
    /// `SetGravityType`.
    pub gravity_type: i32,
    /// `SetTorqueSafetyFactor`.
    pub safety_factor: f32,
}

/// The simulated base.
pub struct Base {
    n: usize,
    runner: PlantRunner,
    data: AnyData,
    gravity: Vec<f64>,
    mass: Vec<f64>,
    hold_bandwidth: f64,
    hold_damping: f64,
    sign: [f64; MAX_ACTUATORS],
    offset: [f64; MAX_ACTUATORS],
    velocity_scale: f64,
    hold_q: [f64; MAX_ACTUATORS],
    hold_kp: [f64; MAX_ACTUATORS],
    hold_kd: [f64; MAX_ACTUATORS],
    mode: i32,
    /// Completed base-loop periods.
    period: u64,
    /// The newest torque command [N·m] (clamped) and the period it came in.
    latest: [f64; MAX_ACTUATORS],
    last_activity: u64,
    /// The inactivity fallback zeroed the command (type 1) and no command came since.
    zeroed: bool,
    /// The command acting over the current period.
    active: [f64; MAX_ACTUATORS],
    /// The torque the actuators applied over the last period, gravity excluded.
    applied: [f64; MAX_ACTUATORS],
    reading: Reading,
    /// The firmware settings.
    pub firmware: Firmware,
    frozen_after: Option<u64>,
    disappear_after: Option<u64>,
    gone: bool,
    events: u32,
    disturb: Disturbances,
    /// Impulses started, and the base-loop period each started in (the first 64).
    impulses: Vec<u64>,
}

impl Base {
    /// The simulated Jaco 2 of `settings`, in position mode (holding its initial pose; torque mode
    /// with `start_in_torque_mode`), at period 0.
    pub fn new(settings: &Settings) -> Result<Base, String> {
        let file: SimFile = toml::from_str(SIM_JACO2_TOML)
            .map_err(|e| format!("config/sim_jaco2.toml: {}", e.message()))?;
        let mut config = file.plant;
        config.plant = if settings.joints == 7 {
            "jaco2_7dof".into()
        } else {
            "jaco2".into()
        };
        let (sign, offset) = (settings.sign, settings.angle_offset_deg);
        config.initial_q = settings.initial_q_deg.as_ref().map(|q| {
            q.iter()
                .enumerate()
                .map(|(i, d)| (sign[i] * (d + offset[i])).to_radians())
                .collect()
        });
        let runner = PlantRunner::new(&config).map_err(|e| format!("the simulated arm: {e}"))?;
        let plant = runner.simulator().plant();
        let n = plant.nq();
        if n != settings.joints {
            return Err(format!(
                "the simulated arm has {n} joints, the configuration {}",
                settings.joints
            ));
        }
        let mut torque_max = [0.0; MAX_ACTUATORS];
        for (t, e) in torque_max.iter_mut().zip(&plant.limits().effort) {
            *t = *e;
        }
        let data = plant.create_data();
        let mut base = Base {
            n,
            data,
            gravity: vec![0.0; n],
            mass: vec![0.0; n * n],
            hold_bandwidth: config.hold_bandwidth,
            hold_damping: config.hold_damping_ratio,
            sign,
            offset,
            velocity_scale: settings.reported_velocity_scale,
            hold_q: [0.0; MAX_ACTUATORS],
            hold_kp: [0.0; MAX_ACTUATORS],
            hold_kd: [0.0; MAX_ACTUATORS],
            runner,
            mode: TORQUE,
            period: 0,
            latest: [0.0; MAX_ACTUATORS],
            last_activity: 0,
            zeroed: false,
            active: [0.0; MAX_ACTUATORS],
            applied: [0.0; MAX_ACTUATORS],
            reading: Reading::default(),
            firmware: Firmware {
                torque_max,
                max_velocity_deg: [f64::INFINITY; MAX_ACTUATORS],
                inactivity_ms: settings.inactivity_ms,
                inactivity_type: settings.inactivity_type,
                rate_limiter: None,
                torque_control_type: kinova_api::DIRECTTORQUE,
                gravity_type: kinova_api::MANUAL_INPUT,
                safety_factor: 1.0,
            },
            frozen_after: settings.faults.frozen_after_periods,
            disappear_after: settings.faults.disappear_after_periods,
            gone: false,
            events: 0,
            disturb: Disturbances::new(),
            impulses: Vec::with_capacity(64),
        };
        base.enter_position()?;
        if settings.start_in_torque_mode {
            base.switch(TORQUE)?;
        }
        base.refresh_reading()?;
        Ok(base)
    }

    /// Joints.
    pub fn joints(&self) -> usize {
        self.n
    }

    /// [`POSITION`] or [`TORQUE`].
    pub fn mode(&self) -> i32 {
        self.mode
    }

    /// Completed base-loop periods.
    pub fn period(&self) -> u64 {
        self.period
    }

    /// Whether the device has disappeared.
    pub fn gone(&self) -> bool {
        self.gone
    }

    /// Mode changes the firmware made by itself so far.
    pub fn events(&self) -> u32 {
        self.events
    }

    /// What the getters report.
    pub fn reading(&self) -> &Reading {
        &self.reading
    }

    /// The simulated state `[q; q̇]` [rad, rad/s] (for tests).
    pub fn state(&self) -> &[f64] {
        self.runner.simulator().state()
    }

    /// The newest torque command [N·m], as the vendor's API gives it.
    pub fn latest_command(&self) -> [f32; MAX_ACTUATORS] {
        std::array::from_fn(|i| {
            if i < self.n {
                (self.sign[i] * self.latest[i]) as f32
            } else {
                0.0
            }
        })
    }

    /// The pose position mode holds [deg].
    pub fn hold_pose_deg(&self) -> [f32; MAX_ACTUATORS] {
        std::array::from_fn(|i| {
            if i < self.n {
                self.vendor_deg(i, self.hold_q[i]) as f32
            } else {
                0.0
            }
        })
    }

    /// The vendor's angle of joint `i` [deg] from the model's [rad] (the inverse of the
    /// bridge's `q = sign · (vendor + offset)`).
    fn vendor_deg(&self, i: usize, q: f64) -> f64 {
        self.sign[i] * q.to_degrees() - self.offset[i]
    }

    /// `SwitchTrajectoryTorque`: [`POSITION`] holds the pose where it is; [`TORQUE`] starts with
    /// a zero command over gravity compensation.
    pub fn switch(&mut self, mode: i32) -> Result<(), String> {
        match mode {
            POSITION => self.enter_position(),
            TORQUE if self.mode != TORQUE => {
                self.latest = [0.0; MAX_ACTUATORS];
                self.active = [0.0; MAX_ACTUATORS];
                self.last_activity = self.period;
                self.zeroed = false;
                self.runner.release_hold();
                self.mode = TORQUE;
                Ok(())
            }
            _ => Ok(()),
        }
    }

    fn enter_position(&mut self) -> Result<(), String> {
        if self.mode == POSITION {
            return Ok(());
        }
        self.runner
            .engage_hold()
            .map_err(|e| format!("the hold: {e}"))?;
        // The same gains as the runner's hold (per joint kp = M_ii ω², kd = 2 ζ M_ii ω at the pose
        // where it engaged), to report the torque it applies.
        let n = self.n;
        self.hold_q[..n].copy_from_slice(&self.runner.simulator().state()[..n]);
        let plant = self.runner.simulator().plant();
        plant
            .mass_matrix(&mut self.data, &self.hold_q[..n], &mut self.mass)
            .map_err(|e| format!("the hold: {e}"))?;
        let (w, z) = (self.hold_bandwidth, self.hold_damping);
        for i in 0..n {
            let m = self.mass[i * n + i];
            self.hold_kp[i] = m * w * w;
            self.hold_kd[i] = 2.0 * z * m * w;
        }
        self.mode = POSITION;
        Ok(())
    }

    /// `SendAngularTorqueCommand` [N·m] (the vendor's signs), already checked finite: clamped by `SetTorqueCommandMax`,
    /// it acts over the period after the one it arrived in. Ignored in position mode.
    pub fn command(&mut self, u: &[f32]) {
        if self.mode != TORQUE {
            return;
        }
        for (i, &v) in u.iter().enumerate().take(self.n) {
            let m = self.firmware.torque_max[i];
            self.latest[i] = self.sign[i] * f64::from(v).clamp(-m, m);
        }
        self.last_activity = self.period;
        self.zeroed = false;
    }

    /// An admin request (the disturbances, read at the start of a period): `Impulse` and
    /// `Payload` as `sim-plant serve` applies them ([`Disturbances`]), `ClearFaults` disarms
    /// and ends an impulse; every other op is `UnknownOp` (the stand-in's faults come from its
    /// configuration).
    pub fn admin(&mut self, m: &AdminMsg) -> AdminStatus {
        match AdminOp::from_u32(m.op) {
            Some(AdminOp::ClearFaults) => {
                self.disturb.disarm(&mut self.runner, true);
                AdminStatus::Applied
            }
            _ => self
                .disturb
                .apply(m, &mut self.runner)
                .unwrap_or(AdminStatus::UnknownOp),
        }
    }

    /// A controller's step message (read at the start of a period, after the admin requests):
    /// an armed impulse for its step starts with this period's physics.
    pub fn step_message(&mut self, s: &StepMsg) {
        if self.disturb.on_step(s, &mut self.runner) && self.impulses.len() < 64 {
            self.impulses.push(self.period);
        }
    }

    /// The base-loop periods impulses started in (the first 64): the period whose physics the
    /// impulse first acts in is the next one completed.
    pub fn impulses(&self) -> &[u64] {
        &self.impulses
    }

    /// The payload in force: mass \[kg\], offset \[m\] in the end-effector frame.
    pub fn payload(&self) -> (f64, [f64; 3]) {
        self.runner.simulator().plant().payload()
    }

    /// One base-loop period: the physics under the command that arrived during the previous
    /// period (or the hold), then the firmware's checks and a new reading.
    pub fn tick(&mut self) -> Result<Option<Event>, String> {
        let n = self.n;
        if self.mode == TORQUE {
            self.runner.apply_command(&self.active[..n]);
            self.applied = self.active;
        }
        self.runner
            .tick()
            .map_err(|e| format!("the physics: {e}"))?;
        self.period += 1;
        self.active = self.latest;
        let mut event = None;
        if !self.gone && self.disappear_after.is_some_and(|p| self.period >= p) {
            self.gone = true;
            event = Some(Event::DeviceGone);
        } else if self.mode == TORQUE {
            let qd = &self.runner.simulator().state()[n..];
            if (0..n).any(|i| qd[i].to_degrees().abs() > self.firmware.max_velocity_deg[i]) {
                event = Some(Event::MaxVelocity);
            } else if !self.zeroed
                && (self.period - self.last_activity) * PERIOD_MS >= self.firmware.inactivity_ms
            {
                event = Some(Event::Inactivity);
            }
        }
        match event {
            Some(Event::Inactivity) if self.firmware.inactivity_type == INACTIVITY_ZERO_TORQUE => {
                // Type 1: the torque command is set to zero, the base stays in torque mode (the
                // arm floats on the gravity compensation alone) until a new command comes.
                self.events += 1;
                self.latest = [0.0; MAX_ACTUATORS];
                self.active = [0.0; MAX_ACTUATORS];
                self.zeroed = true;
            }
            Some(_) => {
                self.events += 1;
                self.enter_position()?;
            }
            None => {}
        }
        if self.frozen_after.is_none_or(|p| self.period < p) {
            self.refresh_reading()?;
        }
        Ok(event)
    }

    fn refresh_reading(&mut self) -> Result<(), String> {
        let n = self.n;
        let x = self.runner.measurement();
        let (q, qd) = x.split_at(n);
        if self.mode == POSITION {
            for i in 0..n {
                self.applied[i] =
                    self.hold_kp[i] * (self.hold_q[i] - q[i]) - self.hold_kd[i] * qd[i];
            }
        }
        let plant: &AnyPlant = self.runner.simulator().plant();
        plant
            .gravity(&mut self.data, q, &mut self.gravity)
            .map_err(|e| format!("the gravity torque: {e}"))?;
        let mut r = Reading::default();
        for i in 0..n {
            let s = self.sign[i];
            r.q_deg[i] = self.vendor_deg(i, q[i]) as f32;
            r.qd_deg[i] = (self.velocity_scale * s * qd[i].to_degrees()) as f32;
            r.tau[i] = (s * (self.gravity[i] + self.applied[i])) as f32;
            r.tau_gravity_free[i] = (s * self.applied[i]) as f32;
        }
        self.reading = r;
        Ok(())
    }
}
