//! The shipped robot models, by name: `jaco2` (Kinova j2n6s300, 6 DoF), `jaco2_7dof` (j2s7s300),
//! and the two worlds of the published GPS Box2D experiments, `arm2d` (a planar 2-link arm) and
//! `pointmass` (a body on two prismatic joints); [`load_file`] reads a URDF or TOML model file.
//!
//! The Jaco 2 model files are this project's own (`robot-model/models/`, written by
//! `models/generate.py`), embedded at compile time.

use std::path::Path;

use crate::error::ModelError;
use crate::loader::{chain_from_urdf_file, parse_toml_model};
use crate::model::ChainModel;

/// The embedded j2n6s300 model file.
pub const JACO2_J2N6S300_TOML: &str = include_str!("../models/jaco2_j2n6s300.toml");
/// The embedded j2s7s300 model file.
pub const JACO2_J2S7S300_TOML: &str = include_str!("../models/jaco2_j2s7s300.toml");
/// The embedded j2n6s300 model file's path, as named in messages.
pub const JACO2_J2N6S300_PATH: &str = "models/jaco2_j2n6s300.toml";
/// The embedded j2s7s300 model file's path, as named in messages.
pub const JACO2_J2S7S300_PATH: &str = "models/jaco2_j2s7s300.toml";

/// The names [`load`] knows.
pub const NAMES: [&str; 4] = ["jaco2", "jaco2_7dof", "arm2d", "pointmass"];

/// Gravity given to a URDF, which has none [m/s²].
pub const URDF_GRAVITY: [f64; 3] = [0.0, 0.0, -9.81];

/// The shipped model called `name` (one of [`NAMES`]).
pub fn load(name: &str) -> Result<ChainModel, ModelError> {
    match name {
        "jaco2" => jaco2_toml(JACO2_J2N6S300_TOML, JACO2_J2N6S300_PATH),
        "jaco2_7dof" => jaco2_toml(JACO2_J2S7S300_TOML, JACO2_J2S7S300_PATH),
        "arm2d" => arm2d::model(),
        "pointmass" => pointmass::model(),
        other => Err(ModelError::UnknownModel {
            name: other.to_string(),
            message: format!(
                "not a shipped model (expected one of {}) nor a path ending in .urdf or .toml",
                NAMES.join(", ")
            ),
        }),
    }
}

fn jaco2_toml(text: &str, path: &str) -> Result<ChainModel, ModelError> {
    let (desc, ee) = parse_toml_model(text, path)?;
    desc.build(ee.as_deref())
}

/// A model file: a URDF (`.urdf`, gravity [`URDF_GRAVITY`]) or a TOML model (`.toml`, the format
/// of [`crate::loader`]); `end_effector` names the end-effector frame (default: the file's, else
/// the last body's).
pub fn load_file(path: &Path, end_effector: Option<&str>) -> Result<ChainModel, ModelError> {
    let shown = path.display().to_string();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("urdf") => chain_from_urdf_file(&shown, URDF_GRAVITY, end_effector),
        Some("toml") => {
            let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
                path: shown.clone(),
                source,
            })?;
            let (desc, file_ee) = parse_toml_model(&text, &shown)?;
            desc.build(end_effector.or(file_ee.as_deref()))
                .map_err(|e| ModelError::Toml {
                    path: shown,
                    message: e.to_string(),
                })
        }
        _ => Err(ModelError::UnknownModel {
            name: shown,
            message: "a model file must end in .urdf or .toml".into(),
        }),
    }
}

/// A shipped model by name ([`NAMES`]), else a model file ([`load_file`]; a relative path is
/// taken relative to `base`), with its end-effector frame (`None`: the model's default).
pub fn load_by_name_or_path(
    name_or_path: &str,
    base: &Path,
    end_effector: Option<&str>,
) -> Result<ChainModel, ModelError> {
    if NAMES.contains(&name_or_path) {
        let mut model = load(name_or_path)?;
        if let Some(ee) = end_effector {
            model.end_effector = model.frame_index(ee)?;
        }
        return Ok(model);
    }
    let lower = name_or_path.to_ascii_lowercase();
    if lower.ends_with(".urdf") || lower.ends_with(".toml") {
        return load_file(&base.join(name_or_path), end_effector);
    }
    load(name_or_path)
}

/// The planar 2-link arm of the GPS Box2D experiment (`box2d_arm_example`): 5 kg links 10 m by
/// 1 m, joint 1 at (0, 15), 9.5 m joint to joint, the end effector at link 2's centre.
pub mod arm2d {
    use crate::error::ModelError;
    use crate::model::{
        ChainModel, DescJoint, DescJointKind, DescLink, Inertial, JointKind, Pose, TreeDescription,
    };

    /// Link mass \[kg\] (10 m² × 0.5 kg/m²).
    pub const LINK_MASS: f64 = 5.0;
    /// Link inertia about its centre [kg·m²]: m (w² + l²) / 12 = 5 · 101 / 12.
    pub const LINK_INERTIA: f64 = 5.0 * 101.0 / 12.0;
    /// Joint 1 to joint 2 \[m\].
    pub const L1: f64 = 9.5;
    /// Joint 1 to link 1's centre \[m\].
    pub const LC1: f64 = 5.0;
    /// Joint 2 to link 2's centre (the end-effector point) \[m\].
    pub const LC2: f64 = 4.5;
    /// Joint 1 (the base point) in the world \[m\].
    pub const BASE: [f64; 2] = [0.0, 15.0];
    /// Motor torque limit [N·m].
    pub const MAX_MOTOR_TORQUE: f64 = 400.0;
    /// The rigid-body model of the arm (planar chain about world z, gravity off).
    pub fn model() -> Result<ChainModel, ModelError> {
        let link = |name: &str| DescLink {
            name: name.into(),
            inertial: Inertial::new(
                LINK_MASS,
                [0.0, LC1, 0.0],
                [
                    LINK_MASS * 100.0 / 12.0,
                    0.0,
                    0.0,
                    LINK_MASS / 12.0,
                    0.0,
                    LINK_INERTIA,
                ],
            ),
        };
        let mut link2 = link("link_2");
        link2.inertial.com.y = LC2;
        let joint = |name: &str, parent: &str, child: &str, y: [f64; 3]| DescJoint {
            name: name.into(),
            kind: DescJointKind::Movable(JointKind::Continuous),
            parent: parent.into(),
            child: child.into(),
            origin: Pose::from_xyz_rpy(y, [0.0; 3]),
            axis: [0.0, 0.0, 1.0],
            position_limit: None,
            velocity_limit: f64::INFINITY,
            effort_limit: MAX_MOTOR_TORQUE,
            damping: 0.0,
            friction: 0.0,
            armature: 0.0,
        };
        let mut ee = joint(
            "end_effector_fixed",
            "link_2",
            "end_effector",
            [0.0, LC2, 0.0],
        );
        ee.kind = DescJointKind::Fixed;
        TreeDescription {
            name: "arm2d".into(),
            links: vec![
                DescLink {
                    name: "base".into(),
                    inertial: Inertial::zero(),
                },
                link("link_1"),
                link2,
                DescLink {
                    name: "end_effector".into(),
                    inertial: Inertial::zero(),
                },
            ],
            joints: vec![
                joint("joint_1", "base", "link_1", [BASE[0], BASE[1], 0.0]),
                joint("joint_2", "link_1", "link_2", [0.0, L1, 0.0]),
                ee,
            ],
            gravity: [0.0; 3],
        }
        .build(Some("end_effector"))
    }
}

/// The point mass of the GPS Box2D experiment (`box2d_pointmass_example`): a 1 kg body on two
/// prismatic joints (x, then y) inside the walls.
pub mod pointmass {
    use crate::error::ModelError;
    use crate::model::{
        ChainModel, DescJoint, DescJointKind, DescLink, Inertial, JointKind, Pose, TreeDescription,
    };

    /// Body mass \[kg\].
    pub const MASS: f64 = 1.0;
    /// Box2D linear damping [1/s].
    pub const LINEAR_DAMPING: f64 = 0.1;
    /// Force bound in force mode \[N\] (chosen, not published).
    pub const MAX_FORCE: f64 = 100.0;
    /// Walls: x range and y range \[m\].
    pub const WALLS: [[f64; 2]; 2] = [[-20.0, 20.0], [0.0, 40.0]];

    /// The rigid-body model: two prismatic joints (x, then y) carrying the 1 kg body.
    pub fn model() -> Result<ChainModel, ModelError> {
        let joint =
            |name: &str, parent: &str, child: &str, axis: [f64; 3], lim: [f64; 2]| DescJoint {
                name: name.into(),
                kind: DescJointKind::Movable(JointKind::Prismatic),
                parent: parent.into(),
                child: child.into(),
                origin: Pose::identity(),
                axis,
                position_limit: Some(lim),
                velocity_limit: f64::INFINITY,
                effort_limit: MAX_FORCE,
                damping: MASS * LINEAR_DAMPING,
                friction: 0.0,
                armature: 0.0,
            };
        let link = |name: &str, mass: f64| DescLink {
            name: name.into(),
            inertial: Inertial::new(mass, [0.0; 3], [0.0; 6]),
        };
        TreeDescription {
            name: "pointmass".into(),
            links: vec![
                link("world", 0.0),
                link("carriage_x", 0.0),
                link("body", MASS),
            ],
            joints: vec![
                joint("x", "world", "carriage_x", [1.0, 0.0, 0.0], WALLS[0]),
                joint("y", "carriage_x", "body", [0.0, 1.0, 0.0], WALLS[1]),
            ],
            gravity: [0.0; 3],
        }
        .build(Some("body"))
    }
}
