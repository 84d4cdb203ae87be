//! The point mass of the published GPS Box2D experiment (`box2d_pointmass_example`).
//!
//! A 1 kg body in the plane (no gravity), linear damping 0.1 1/s, inside walls
//! x ∈ [−20, 20] m, y ∈ [0, 40] m (modelled as inelastic stops on the body origin; the published
//! world collides the arrow-head shape with an edge chain). State `[x, y, vx, vy]`, the body origin.
//!
//! Two actuator modes:
//! - [`ActuatorMode::VelocitySet`] (the published action): every 0.05 s step sets the body's
//!   velocity to `u` [m/s]; Box2D then damps it (`v = u / (1 + h c)`) and moves the body `h v`;
//! - [`ActuatorMode::Torque`] (force mode): `m a = F − m c v`, continuous, |F| ≤ 100 N per axis
//!   (a chosen bound, not a published one).

use crate::chain::ChainData;
use crate::error::{SimError, check_len, check_vec};
use crate::model::ChainModel;
use crate::plant::{ActuatorMode, ChainPlant, ChainPlantData, ChainPlantSettings, Limits, Plant};

/// Box2D step of the published experiment \[s\].
pub const DT: f64 = 0.05;
/// Published start `[x, y, vx, vy]`.
pub const X0: [f64; 4] = [0.0, 5.0, 0.0, 0.0];
/// Published target position \[m\].
pub const TARGET: [f64; 2] = [5.0, 20.0];
pub use robot_model::builtin::pointmass::{LINEAR_DAMPING, MASS, MAX_FORCE, WALLS};

/// The rigid-body model: two prismatic joints (x, then y) carrying the 1 kg body
/// ([`robot_model::builtin::pointmass::model`]).
pub fn pointmass_model() -> Result<ChainModel, SimError> {
    Ok(robot_model::builtin::pointmass::model()?)
}

/// Settings of the [`PointMass`] plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointMassSettings {
    /// [`ActuatorMode::VelocitySet`] (published) or [`ActuatorMode::Torque`] (force).
    pub mode: ActuatorMode,
}

impl Default for PointMassSettings {
    fn default() -> Self {
        Self {
            mode: ActuatorMode::VelocitySet,
        }
    }
}

/// The GPS Box2D point mass.
#[derive(Debug, Clone)]
pub struct PointMass {
    inner: ChainPlant,
    mode: ActuatorMode,
}

impl PointMass {
    /// Builds the point mass in the given mode.
    pub fn new(settings: PointMassSettings) -> Result<Self, SimError> {
        if !matches!(
            settings.mode,
            ActuatorMode::Torque | ActuatorMode::VelocitySet
        ) {
            return Err(SimError::UnsupportedMode {
                plant: "pointmass".into(),
                mode: settings.mode.to_string(),
            });
        }
        let inner = ChainPlant::new(
            "pointmass",
            pointmass_model()?,
            ChainPlantSettings {
                friction: true,
                ..ChainPlantSettings::default()
            },
        )?;
        Ok(Self {
            inner,
            mode: settings.mode,
        })
    }
}

impl Plant for PointMass {
    type Data = ChainPlantData;

    fn create_data(&self) -> ChainPlantData {
        self.inner.create_data()
    }

    fn name(&self) -> &str {
        "pointmass"
    }

    fn chain(&self) -> &ChainModel {
        self.inner.chain()
    }

    fn chain_data<'a>(&self, data: &'a mut ChainPlantData) -> &'a mut ChainData {
        &mut data.chain
    }

    fn mode(&self) -> ActuatorMode {
        self.mode
    }

    fn limits(&self) -> &Limits {
        self.inner.limits()
    }

    fn derivative(
        &self,
        data: &mut ChainPlantData,
        x: &[f64],
        u: &[f64],
        xdot: &mut [f64],
    ) -> Result<(), SimError> {
        match self.mode {
            ActuatorMode::Torque => self.inner.derivative(data, x, u, xdot),
            mode => Err(SimError::UnsupportedMode {
                plant: "pointmass".into(),
                mode: format!("{mode} (discrete: use discrete_step)"),
            }),
        }
    }

    fn discrete_period(&self) -> Option<f64> {
        (self.mode == ActuatorMode::VelocitySet).then_some(DT)
    }

    fn discrete_step(
        &self,
        _data: &mut ChainPlantData,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Result<(), SimError> {
        if self.mode != ActuatorMode::VelocitySet {
            return Err(SimError::UnsupportedMode {
                plant: "pointmass".into(),
                mode: format!("{} (continuous: use an integrator)", self.mode),
            });
        }
        check_vec("x", x, 4)?;
        check_vec("u", u, 2)?;
        check_len("x_next", x_next, 4)?;
        let damp = 1.0 / (1.0 + DT * LINEAR_DAMPING);
        for i in 0..2 {
            let v = u[i] * damp;
            x_next[2 + i] = v;
            x_next[i] = x[i] + DT * v;
        }
        self.inner.limits().project(x_next);
        Ok(())
    }

    fn forward_dynamics(
        &self,
        data: &mut ChainPlantData,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> Result<(), SimError> {
        self.inner.forward_dynamics(data, q, qd, tau, qdd)
    }

    fn mass_matrix(
        &self,
        data: &mut ChainPlantData,
        q: &[f64],
        m: &mut [f64],
    ) -> Result<(), SimError> {
        self.inner.mass_matrix(data, q, m)
    }

    fn energy(&self, data: &mut ChainPlantData, x: &[f64]) -> Result<f64, SimError> {
        self.inner.energy(data, x)
    }
    /// Torque (force) mode only (velocity_set sets the velocity).
    fn set_external_torque(&self, data: &mut ChainPlantData, tau: &[f64]) -> Result<(), SimError> {
        match self.mode {
            ActuatorMode::Torque => self.inner.set_external_torque(data, tau),
            mode => Err(SimError::UnsupportedMode {
                plant: "pointmass".into(),
                mode: format!("{mode} (no external force: the velocity is set every step)"),
            }),
        }
    }

    /// Torque (force) mode only.
    fn set_payload(&mut self, mass_kg: f64, offset: [f64; 3]) -> Result<(), SimError> {
        match self.mode {
            ActuatorMode::Torque => self.inner.set_payload(mass_kg, offset),
            mode => Err(SimError::UnsupportedMode {
                plant: "pointmass".into(),
                mode: format!("{mode} (no payload: the velocity is set every step)"),
            }),
        }
    }

    fn payload(&self) -> (f64, [f64; 3]) {
        self.inner.payload()
    }
}
