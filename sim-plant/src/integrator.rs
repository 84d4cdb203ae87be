//! Fixed-step integration of a [`Plant`]: RK4 or semi-implicit Euler at a physics step, with
//! zero-order hold of the command over a link period.
//!
//! The physics step `h` (default 1 ms) is the unit of simulated time. RK4 may split a physics
//! step into equal substeps when the fastest joint would turn more than
//! [`IntegratorSettings::max_substep_rotation`] in it, so fast, chaotic motion (a free-falling
//! Jaco wrist spins at 20–70 rad/s) keeps its energy while normal motion costs one RK4 step per
//! millisecond. Discrete-time plants ([`Plant::discrete_period`]) are stepped by the plant itself
//! at their own period.

use crate::error::{SimError, check_len, check_vec};
use crate::plant::Plant;

/// Integration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Classic 4th-order Runge–Kutta (four derivative evaluations per (sub)step).
    Rk4,
    /// Semi-implicit (symplectic) Euler: `q̇ ← q̇ + h q̈(q, q̇)`, then `q ← q + h q̇`.
    SemiImplicitEuler,
}

/// Settings of a [`Simulator`]; see [`IntegratorSettings::default`] for the measured default.
#[derive(Debug, Clone, PartialEq)]
pub struct IntegratorSettings {
    /// Integration method.
    pub method: Method,
    /// Physics step \[s\] (ignored by discrete-time plants, which use their own period).
    pub physics_dt: f64,
    /// Largest joint rotation per RK4 substep \[rad\]: a physics step is split into
    /// `ceil(max |q̇| h / max_substep_rotation)` substeps (at most `max_substeps`).
    /// `f64::INFINITY` turns the refinement off.
    pub max_substep_rotation: f64,
    /// Upper bound on substeps per physics step.
    pub max_substeps: usize,
}

impl Default for IntegratorSettings {
    /// RK4 at 1 kHz, split into substeps of at most 10 mrad of joint rotation (at most 64).
    ///
    /// Measured on the unforced, frictionless Jaco released at rest from `horizontal` (its wrist
    /// reaches 250 rad/s): energy drift over 2 s is 7.2e-7 J with this default, 0.59 J with plain
    /// RK4 at 1 kHz, 1.5e-5 J with RK4 at 10 kHz (2.7× the default's cost on that run), 16 J
    /// with semi-implicit Euler at 1 kHz. Below 10 rad/s on every joint (all normal motion: the
    /// arm's velocity limits are 0.63–0.84 rad/s) a physics step is one RK4 step.
    /// `cargo run --release -p sim-plant --example energy_drift` reproduces the table.
    fn default() -> Self {
        Self {
            method: Method::Rk4,
            physics_dt: 1e-3,
            max_substep_rotation: 1e-2,
            max_substeps: 64,
        }
    }
}

impl IntegratorSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), SimError> {
        if !(self.physics_dt > 0.0 && self.physics_dt.is_finite()) {
            return Err(SimError::InvalidSettings {
                field: "physics_dt",
                message: format!("{} (expected a finite step > 0 s)", self.physics_dt),
            });
        }
        if self.max_substep_rotation.is_nan() || self.max_substep_rotation <= 0.0 {
            return Err(SimError::InvalidSettings {
                field: "max_substep_rotation",
                message: format!(
                    "{} (expected > 0 rad, or infinity)",
                    self.max_substep_rotation
                ),
            });
        }
        if self.max_substeps == 0 {
            return Err(SimError::InvalidSettings {
                field: "max_substeps",
                message: "0 (expected at least 1)".into(),
            });
        }
        Ok(())
    }
}

/// A plant, its workspace, its integrator buffers and its current state.
#[derive(Debug, Clone)]
pub struct Simulator<P: Plant> {
    plant: P,
    data: P::Data,
    settings: IntegratorSettings,
    x: Vec<f64>,
    time: f64,
    steps: u64,
    limit_hits: u64,
    k1: Vec<f64>,
    k2: Vec<f64>,
    k3: Vec<f64>,
    k4: Vec<f64>,
    xt: Vec<f64>,
    xn: Vec<f64>,
}

impl<P: Plant> Simulator<P> {
    /// Validates the settings and allocates every buffer; the state starts at zero.
    pub fn new(plant: P, settings: IntegratorSettings) -> Result<Self, SimError> {
        settings.validate()?;
        let nx = plant.nx();
        let data = plant.create_data();
        Ok(Self {
            plant,
            data,
            settings,
            x: vec![0.0; nx],
            time: 0.0,
            steps: 0,
            limit_hits: 0,
            k1: vec![0.0; nx],
            k2: vec![0.0; nx],
            k3: vec![0.0; nx],
            k4: vec![0.0; nx],
            xt: vec![0.0; nx],
            xn: vec![0.0; nx],
        })
    }

    /// The plant.
    pub fn plant(&self) -> &P {
        &self.plant
    }

    /// The plant, to change it between steps (a payload: [`Plant::set_payload`]).
    pub fn plant_mut(&mut self) -> &mut P {
        &mut self.plant
    }

    /// The plant and its workspace, for queries (gravity, kinematics) between steps.
    pub fn plant_and_data(&mut self) -> (&P, &mut P::Data) {
        (&self.plant, &mut self.data)
    }

    /// The settings in use.
    pub fn settings(&self) -> &IntegratorSettings {
        &self.settings
    }

    /// Current state `x = [q; q̇]`.
    pub fn state(&self) -> &[f64] {
        &self.x
    }

    /// Simulated time since the last reset \[s\].
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Physics steps since the last reset.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Physics steps that ended on a position limit since the last reset.
    pub fn limit_hits(&self) -> u64 {
        self.limit_hits
    }

    /// The step every call to [`Self::step`] advances \[s\]: the plant's discrete period if it has
    /// one, else the physics step.
    pub fn dt(&self) -> f64 {
        self.plant
            .discrete_period()
            .unwrap_or(self.settings.physics_dt)
    }

    /// Sets the state and restarts time, step and limit counters.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn reset(&mut self, x: &[f64]) -> Result<(), SimError> {
        check_vec("x", x, self.plant.nx())?;
        self.x.copy_from_slice(x);
        self.time = 0.0;
        self.steps = 0;
        self.limit_hits = 0;
        self.plant.reset_data(&mut self.data);
        Ok(())
    }

    /// Advances the state by one step [`Self::dt`] with the command `u` held constant.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn step(&mut self, u: &[f64]) -> Result<(), SimError> {
        let mut xn = std::mem::take(&mut self.xn);
        let x = std::mem::take(&mut self.x);
        let r = self.step_from(&x, u, &mut xn);
        self.x = x;
        if r.is_ok() {
            std::mem::swap(&mut self.x, &mut xn);
            self.steps += 1;
            // From the step count, so that long runs do not accumulate rounding.
            self.time = self.steps as f64 * self.dt();
        }
        self.xn = xn;
        r.map(|hit| {
            if hit {
                self.limit_hits += 1;
            }
        })
    }

    /// Advances by `duration` seconds (a whole number of steps) with `u` held; returns the
    /// number of steps taken.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn advance(&mut self, u: &[f64], duration: f64) -> Result<usize, SimError> {
        let n = self.steps_in(duration)?;
        for _ in 0..n {
            self.step(u)?;
        }
        Ok(n)
    }

    /// Number of steps in `duration`, which must be a positive whole multiple of [`Self::dt`].
    pub fn steps_in(&self, duration: f64) -> Result<usize, SimError> {
        let ratio = duration / self.dt();
        let n = ratio.round();
        if !(n >= 1.0 && (ratio - n).abs() < 1e-6 && n < 1e12) {
            return Err(SimError::InvalidSettings {
                field: "duration",
                message: format!(
                    "{duration} s is not a positive whole number of {} s steps",
                    self.dt()
                ),
            });
        }
        Ok(n as usize)
    }

    /// One step from an arbitrary state: `x_next = F(x, u)`; does not touch the simulator's
    /// state. Returns whether a position limit clamped the result.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn step_from(
        &mut self,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Result<bool, SimError> {
        let nx = self.plant.nx();
        check_vec("x", x, nx)?;
        check_vec("u", u, self.plant.nu())?;
        check_len("x_next", x_next, nx)?;
        if self.plant.discrete_period().is_some() {
            self.plant.discrete_step(&mut self.data, x, u, x_next)?;
            return Ok(self.plant.project_limits(x_next));
        }
        let h = self.settings.physics_dt;
        let nq = self.plant.nq();
        match self.settings.method {
            Method::SemiImplicitEuler => {
                self.plant.derivative(&mut self.data, x, u, &mut self.k1)?;
                for i in 0..nq {
                    let v = x[nq + i] + h * self.k1[nq + i];
                    x_next[nq + i] = v;
                    x_next[i] = x[i] + h * v;
                }
                Ok(self.plant.project_limits(x_next))
            }
            Method::Rk4 => {
                let vmax = x[nq..].iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let want = (vmax * h / self.settings.max_substep_rotation).ceil();
                let n = if want.is_finite() && want > 1.0 {
                    (want as usize).min(self.settings.max_substeps)
                } else {
                    1
                };
                let hs = h / n as f64;
                x_next.copy_from_slice(x);
                let mut hit = false;
                for _ in 0..n {
                    self.rk4_substep(x_next, u, hs)?;
                    hit |= self.plant.project_limits(x_next);
                }
                Ok(hit)
            }
        }
    }

    /// One RK4 step of size `h`, in place.
    fn rk4_substep(&mut self, x: &mut [f64], u: &[f64], h: f64) -> Result<(), SimError> {
        fn axpy(out: &mut [f64], x: &[f64], a: f64, k: &[f64]) {
            for ((o, &xi), &ki) in out.iter_mut().zip(x).zip(k) {
                *o = xi + a * ki;
            }
        }
        let (p, d) = (&self.plant, &mut self.data);
        p.derivative(d, x, u, &mut self.k1)?;
        axpy(&mut self.xt, x, 0.5 * h, &self.k1);
        p.derivative(d, &self.xt, u, &mut self.k2)?;
        axpy(&mut self.xt, x, 0.5 * h, &self.k2);
        p.derivative(d, &self.xt, u, &mut self.k3)?;
        axpy(&mut self.xt, x, h, &self.k3);
        p.derivative(d, &self.xt, u, &mut self.k4)?;
        let (k1, k2, k3, k4) = (&self.k1, &self.k2, &self.k3, &self.k4);
        for (i, xi) in x.iter_mut().enumerate() {
            *xi += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        Ok(())
    }
}
