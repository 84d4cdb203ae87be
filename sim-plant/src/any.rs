//! [`AnyPlant`]: every plant behind one type, chosen at run time by name (`--plant`).

use crate::arm2d::{Arm2d, Arm2dData, Arm2dSettings};
use crate::chain::ChainData;
use crate::error::SimError;
use crate::jaco2::{Jaco2Settings, Jaco2Variant, jaco2};
use crate::model::ChainModel;
use crate::plant::{ActuatorMode, ChainPlant, ChainPlantData, ChainPlantSettings, Limits, Plant};
use crate::pointmass::{PointMass, PointMassSettings};

/// One of the plants of this crate.
#[derive(Debug, Clone)]
pub enum AnyPlant {
    /// A serial chain: `jaco2` or a URDF.
    Chain(ChainPlant),
    /// The GPS Box2D 2-link arm.
    Arm2d(Arm2d),
    /// The GPS Box2D point mass.
    PointMass(PointMass),
}

/// Workspace of an [`AnyPlant`] (the variant matches the plant's).
#[derive(Debug, Clone)]
pub enum AnyData {
    /// For [`AnyPlant::Chain`] and [`AnyPlant::PointMass`].
    Chain(ChainPlantData),
    /// For [`AnyPlant::Arm2d`].
    Arm2d(Arm2dData),
}

impl AnyPlant {
    /// Builds a plant from its command-line name: `arm2d`, `pointmass`, `jaco2` (6 DoF),
    /// `jaco2_7dof`, or a path to a `.urdf` file. `mode` overrides the plant's default actuator mode (`arm2d`: motor_speed,
    /// `pointmass`: velocity_set, chains: torque).
    pub fn from_name(name: &str, mode: Option<ActuatorMode>) -> Result<Self, SimError> {
        Ok(match name {
            "arm2d" => Self::Arm2d(Arm2d::new(Arm2dSettings {
                mode: mode.unwrap_or(ActuatorMode::MotorSpeed),
            })?),
            "pointmass" => Self::PointMass(PointMass::new(PointMassSettings {
                mode: mode.unwrap_or(ActuatorMode::VelocitySet),
            })?),
            "jaco2" | "jaco2_7dof" => Self::Chain(jaco2(&Jaco2Settings {
                variant: if name == "jaco2" {
                    Jaco2Variant::J2n6s300
                } else {
                    Jaco2Variant::J2s7s300
                },
                mode: mode.unwrap_or(ActuatorMode::Torque),
                ..Jaco2Settings::default()
            })?),
            path if path.to_ascii_lowercase().ends_with(".urdf") => {
                Self::Chain(ChainPlant::from_urdf_file(
                    path,
                    None,
                    ChainPlantSettings {
                        mode: mode.unwrap_or(ActuatorMode::Torque),
                        ..ChainPlantSettings::default()
                    },
                )?)
            }
            other => {
                return Err(SimError::InvalidSettings {
                    field: "plant",
                    message: format!(
                        "{other:?} (expected arm2d, pointmass, jaco2, jaco2_7dof or a path ending in .urdf)"
                    ),
                });
            }
        })
    }
}

fn wrong_data() -> SimError {
    SimError::InvalidSettings {
        field: "data",
        message: "workspace was made by another plant".into(),
    }
}

macro_rules! dispatch {
    ($self:ident, $data:ident, |$p:ident, $d:ident| $body:expr) => {
        match ($self, $data) {
            (AnyPlant::Chain($p), AnyData::Chain($d)) => $body,
            (AnyPlant::PointMass($p), AnyData::Chain($d)) => $body,
            (AnyPlant::Arm2d($p), AnyData::Arm2d($d)) => $body,
            _ => Err(wrong_data()),
        }
    };
}

impl Plant for AnyPlant {
    type Data = AnyData;

    fn create_data(&self) -> AnyData {
        match self {
            Self::Chain(p) => AnyData::Chain(p.create_data()),
            Self::PointMass(p) => AnyData::Chain(p.create_data()),
            Self::Arm2d(p) => AnyData::Arm2d(p.create_data()),
        }
    }

    fn name(&self) -> &str {
        match self {
            Self::Chain(p) => p.name(),
            Self::PointMass(p) => p.name(),
            Self::Arm2d(p) => p.name(),
        }
    }

    fn chain(&self) -> &ChainModel {
        match self {
            Self::Chain(p) => p.chain(),
            Self::PointMass(p) => p.chain(),
            Self::Arm2d(p) => p.chain(),
        }
    }

    fn chain_data<'a>(&self, data: &'a mut AnyData) -> &'a mut ChainData {
        match data {
            AnyData::Chain(d) => &mut d.chain,
            AnyData::Arm2d(d) => d.chain_data_mut(),
        }
    }

    fn mode(&self) -> ActuatorMode {
        match self {
            Self::Chain(p) => p.mode(),
            Self::PointMass(p) => p.mode(),
            Self::Arm2d(p) => p.mode(),
        }
    }

    fn limits(&self) -> &Limits {
        match self {
            Self::Chain(p) => p.limits(),
            Self::PointMass(p) => p.limits(),
            Self::Arm2d(p) => p.limits(),
        }
    }

    fn derivative(
        &self,
        data: &mut AnyData,
        x: &[f64],
        u: &[f64],
        xdot: &mut [f64],
    ) -> Result<(), SimError> {
        dispatch!(self, data, |p, d| p.derivative(d, x, u, xdot))
    }

    fn reset_data(&self, data: &mut AnyData) {
        if let AnyData::Arm2d(d) = data {
            d.reset_world();
        }
    }

    fn discrete_period(&self) -> Option<f64> {
        match self {
            Self::Chain(p) => p.discrete_period(),
            Self::PointMass(p) => p.discrete_period(),
            Self::Arm2d(p) => p.discrete_period(),
        }
    }

    fn discrete_step(
        &self,
        data: &mut AnyData,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Result<(), SimError> {
        dispatch!(self, data, |p, d| p.discrete_step(d, x, u, x_next))
    }

    fn forward_dynamics(
        &self,
        data: &mut AnyData,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> Result<(), SimError> {
        dispatch!(self, data, |p, d| p.forward_dynamics(d, q, qd, tau, qdd))
    }

    fn mass_matrix(&self, data: &mut AnyData, q: &[f64], m: &mut [f64]) -> Result<(), SimError> {
        dispatch!(self, data, |p, d| p.mass_matrix(d, q, m))
    }

    fn energy(&self, data: &mut AnyData, x: &[f64]) -> Result<f64, SimError> {
        dispatch!(self, data, |p, d| p.energy(d, x))
    }
    fn set_external_torque(&self, data: &mut AnyData, tau: &[f64]) -> Result<(), SimError> {
        dispatch!(self, data, |p, d| p.set_external_torque(d, tau))
    }

    fn set_payload(&mut self, mass_kg: f64, offset: [f64; 3]) -> Result<(), SimError> {
        match self {
            Self::Chain(p) => p.set_payload(mass_kg, offset),
            Self::PointMass(p) => p.set_payload(mass_kg, offset),
            Self::Arm2d(p) => p.set_payload(mass_kg, offset),
        }
    }

    fn payload(&self) -> (f64, [f64; 3]) {
        match self {
            Self::Chain(p) => p.payload(),
            Self::PointMass(p) => p.payload(),
            Self::Arm2d(p) => p.payload(),
        }
    }
}
