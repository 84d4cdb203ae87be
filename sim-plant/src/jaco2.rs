//! The Kinova Jaco 2 plants, built from the project's own model files (embedded in `robot-model`):
//! `robot-model/models/jaco2_j2n6s300.toml` (6 DoF, curved wrist; the default) and
//! `robot-model/models/jaco2_j2s7s300.toml` (7 DoF, spherical wrist).

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::error::SimError;
use crate::loader::parse_toml_model;
use crate::model::Inertial;
use crate::plant::{ActuatorMode, ChainPlant, ChainPlantSettings};

use robot_model::builtin::{JACO2_J2N6S300_PATH, JACO2_J2S7S300_PATH};
pub use robot_model::builtin::{JACO2_J2N6S300_TOML, JACO2_J2S7S300_TOML};

/// Which Jaco 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Jaco2Variant {
    /// j2n6s300: 6 DoF, curved 60° wrist, 3 fingers.
    #[default]
    J2n6s300,
    /// j2s7s300: 7 DoF, spherical wrist, 3 fingers.
    J2s7s300,
}

impl Jaco2Variant {
    fn file(self) -> (&'static str, &'static str) {
        match self {
            Self::J2n6s300 => (JACO2_J2N6S300_TOML, JACO2_J2N6S300_PATH),
            Self::J2s7s300 => (JACO2_J2S7S300_TOML, JACO2_J2S7S300_PATH),
        }
    }

    /// The plant name: `jaco2` (6 DoF) or `jaco2_7dof`.
    pub fn plant_name(self) -> &'static str {
        match self {
            Self::J2n6s300 => "jaco2",
            Self::J2s7s300 => "jaco2_7dof",
        }
    }
}

/// Options of the Jaco 2 plant; the default is the rigid-body URDF model in plain torque mode.
#[derive(Debug, Clone, PartialEq)]
pub struct Jaco2Settings {
    /// Which arm (default: the 6-DoF j2n6s300).
    pub variant: Jaco2Variant,
    /// `Torque` (plain joint torques) or `GravityCompensatedTorque` (the real arm's torque mode,
    /// in which the base adds its gravity compensation to the command).
    pub mode: ActuatorMode,
    /// Lump the six finger links (60 g) into the hand ("with fingers" reference values).
    pub fingers: bool,
    /// Joint viscous + Coulomb friction, ASSUMED figures (no public Jaco 2 data).
    pub friction: bool,
    /// Reflected rotor inertia (armature), ASSUMED figures.
    pub armature: bool,
    /// Joint position limits of joints 2 and 3 as inelastic hard stops.
    pub position_limits: bool,
}

impl Default for Jaco2Settings {
    fn default() -> Self {
        Self {
            variant: Jaco2Variant::J2n6s300,
            mode: ActuatorMode::Torque,
            fingers: false,
            friction: false,
            armature: false,
            position_limits: true,
        }
    }
}

#[derive(Debug, Deserialize)]
struct HandWithFingers {
    link: String,
    mass: f64,
    com: [f64; 3],
    inertia: [f64; 6],
}

#[derive(Debug, Deserialize)]
struct FrictionTable {
    coulomb_smoothing_velocity: f64,
}

#[derive(Debug, Deserialize)]
struct SensingTable {
    encoder_resolution: Vec<f64>,
    reported_velocity_scale: f64,
}

#[derive(Debug, Deserialize)]
struct Extras {
    hand_with_fingers: HandWithFingers,
    friction: FrictionTable,
    sensing: SensingTable,
    named_poses: BTreeMap<String, Vec<f64>>,
}

/// Figures of the real arm's sensing and named poses, from the model file.
#[derive(Debug, Clone, PartialEq)]
pub struct Jaco2Figures {
    /// Encoder resolution per joint [rad/count].
    pub encoder_resolution: Vec<f64>,
    /// Factor the firmware applies to reported joint velocities (about 0.5 on the real arm).
    pub reported_velocity_scale: f64,
    /// Named joint configurations \[rad\] (`candle`, `home`, `horizontal`, …).
    pub named_poses: BTreeMap<String, Vec<f64>>,
}

fn extras(variant: Jaco2Variant) -> Result<Extras, SimError> {
    let (text, path) = variant.file();
    toml::from_str(text).map_err(|e| SimError::Toml {
        path: path.into(),
        message: e.to_string(),
    })
}

/// Sensing figures and named poses of a Jaco 2 model file.
pub fn jaco2_figures(variant: Jaco2Variant) -> Result<Jaco2Figures, SimError> {
    let e = extras(variant)?;
    Ok(Jaco2Figures {
        encoder_resolution: e.sensing.encoder_resolution,
        reported_velocity_scale: e.sensing.reported_velocity_scale,
        named_poses: e.named_poses,
    })
}

/// Builds a Jaco 2 plant (the 6-DoF j2n6s300 unless `settings.variant` says otherwise).
pub fn jaco2(settings: &Jaco2Settings) -> Result<ChainPlant, SimError> {
    let (text, path) = settings.variant.file();
    let (mut desc, ee) = parse_toml_model(text, path)?;
    let extras = extras(settings.variant)?;
    if settings.fingers {
        let h = &extras.hand_with_fingers;
        let link = desc
            .links
            .iter_mut()
            .find(|l| l.name == h.link)
            .ok_or_else(|| SimError::InvalidModel {
                model: desc.name.clone(),
                message: format!("hand_with_fingers names unknown link {}", h.link),
            })?;
        link.inertial = Inertial::new(h.mass, h.com, h.inertia);
    }
    let model = desc.build(ee.as_deref())?;
    ChainPlant::new(
        settings.variant.plant_name(),
        model,
        ChainPlantSettings {
            mode: settings.mode,
            friction: settings.friction,
            armature: settings.armature,
            coulomb_smoothing_velocity: extras.friction.coulomb_smoothing_velocity,
            position_limits: settings.position_limits,
        },
    )
}
