//! Model loaders: the project's own TOML model format and URDF (through `urdf-rs`).
//!
//! Both produce a [`TreeDescription`], which [`TreeDescription::build`] turns into a
//! [`ChainModel`].
//!
//! # TOML model format (schema_version = 1)
//!
//! ```toml
//! schema_version = 1
//! name = "j2n6s300"
//! gravity = [0.0, 0.0, -9.81]        # m/s², root frame
//! end_effector = "end_effector"      # default frame for the end-effector position
//!
//! [[links]]
//! name = "link_1"
//! mass = 0.7477                      # kg
//! com = [0.0, -0.002, -0.0605]       # m, link frame
//! inertia = [ixx, ixy, ixz, iyy, iyz, izz]   # kg·m², about the COM, link-frame axes
//!
//! [[joints]]
//! name = "joint_1"
//! type = "continuous"                # revolute | continuous | prismatic | fixed
//! parent = "link_base"
//! child = "link_1"
//! origin_xyz = [0.0, 0.0, 0.15675]   # m
//! origin_rpy = [0.0, 3.14159265358979, 0.0]   # rad, R = Rz(y) Ry(p) Rx(r)
//! axis = [0.0, 0.0, 1.0]
//! position_limit = [0.82, 5.46]      # rad (optional; revolute only)
//! velocity_limit = 0.6283            # rad/s (optional)
//! effort_limit = 40.0                # N·m (optional)
//! viscous_damping = 0.5              # N·m·s/rad (optional; used when the plant enables friction)
//! coulomb_friction = 1.0             # N·m (optional; idem)
//! armature = 0.1                     # kg·m² (optional; used when the plant enables armature)
//! ```
//!
//! Other top-level tables (sources, sensing figures, named poses) are allowed and read by the
//! plants that need them.

use serde::Deserialize;

use crate::error::ModelError;
use crate::model::{
    ChainModel, DescJoint, DescJointKind, DescLink, Inertial, JointKind, Pose, TreeDescription,
};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TomlLink {
    name: String,
    #[serde(default)]
    mass: f64,
    #[serde(default)]
    com: [f64; 3],
    #[serde(default)]
    inertia: [f64; 6],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TomlJoint {
    name: String,
    #[serde(rename = "type")]
    kind: String,
    parent: String,
    child: String,
    #[serde(default)]
    origin_xyz: [f64; 3],
    #[serde(default)]
    origin_rpy: [f64; 3],
    #[serde(default = "default_axis")]
    axis: [f64; 3],
    position_limit: Option<[f64; 2]>,
    velocity_limit: Option<f64>,
    effort_limit: Option<f64>,
    #[serde(default)]
    viscous_damping: f64,
    #[serde(default)]
    coulomb_friction: f64,
    #[serde(default)]
    armature: f64,
}

fn default_axis() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}

#[derive(Debug, Deserialize)]
struct TomlModel {
    schema_version: u32,
    name: String,
    #[serde(default)]
    gravity: [f64; 3],
    end_effector: Option<String>,
    links: Vec<TomlLink>,
    joints: Vec<TomlJoint>,
}

/// The largest joint origin offset a model may give [m]: a serial arm's links are centimetres to
/// metres; beyond this a value is a unit or typing mistake.
pub const MAX_ORIGIN_XYZ_M: f64 = 100.0;

/// Checks a joint origin: `xyz` finite and within ±[`MAX_ORIGIN_XYZ_M`], `rpy` finite and within
/// ±2π (one turn). The message names the key and the value.
fn check_origin(xyz: &[f64; 3], rpy: &[f64; 3]) -> Result<(), String> {
    if let Some(v) = xyz
        .iter()
        .find(|v| !(v.is_finite() && v.abs() <= MAX_ORIGIN_XYZ_M))
    {
        return Err(format!(
            "origin xyz {xyz:?}: {v} is not a finite offset within ±{MAX_ORIGIN_XYZ_M} m"
        ));
    }
    let turn = 2.0 * core::f64::consts::PI;
    if let Some(v) = rpy
        .iter()
        .find(|v| !(v.is_finite() && v.abs() <= turn + 1e-9))
    {
        return Err(format!(
            "origin rpy {rpy:?}: {v} is not a finite angle within ±2π rad"
        ));
    }
    Ok(())
}

/// The 1-based line of `key` in the `n`-th `[[joints]]` table of a TOML model (0 if not found).
fn joint_key_line(text: &str, n: usize, key: &str) -> usize {
    let mut seen = 0;
    let mut inside = false;
    for (i, l) in text.lines().enumerate() {
        let t = l.trim_start();
        if t.starts_with("[[joints]]") {
            inside = seen == n;
            seen += 1;
        } else if t.starts_with('[') {
            inside = false;
        } else if inside && t.starts_with(key) && t[key.len()..].trim_start().starts_with('=') {
            return i + 1;
        }
    }
    0
}

/// Parses a TOML model (see the module docs) into a [`TreeDescription`] and the default
/// end-effector frame name; `path` only names the source in error messages.
pub fn parse_toml_model(
    text: &str,
    path: &str,
) -> Result<(TreeDescription, Option<String>), ModelError> {
    let m: TomlModel = toml::from_str(text).map_err(|e| ModelError::Toml {
        path: path.to_string(),
        message: e.to_string(),
    })?;
    if m.schema_version != 1 {
        return Err(ModelError::Toml {
            path: path.to_string(),
            message: format!("schema_version {} (expected 1)", m.schema_version),
        });
    }
    let links = m
        .links
        .iter()
        .map(|l| DescLink {
            name: l.name.clone(),
            inertial: Inertial::new(l.mass, l.com, l.inertia),
        })
        .collect();
    let mut joints = Vec::with_capacity(m.joints.len());
    for (n, j) in m.joints.iter().enumerate() {
        if let Err(message) = check_origin(&j.origin_xyz, &j.origin_rpy) {
            let key = if message.starts_with("origin xyz") {
                "origin_xyz"
            } else {
                "origin_rpy"
            };
            return Err(ModelError::Toml {
                path: path.to_string(),
                message: format!(
                    "line {}: joints[{n}].{key} (joint {}): {message}",
                    joint_key_line(text, n, key),
                    j.name
                ),
            });
        }
        let kind = match j.kind.as_str() {
            "revolute" => DescJointKind::Movable(JointKind::Revolute),
            "continuous" => DescJointKind::Movable(JointKind::Continuous),
            "prismatic" => DescJointKind::Movable(JointKind::Prismatic),
            "fixed" => DescJointKind::Fixed,
            other => {
                return Err(ModelError::Toml {
                    path: path.to_string(),
                    message: format!(
                        "joint {}: type {other:?} (expected revolute, continuous, prismatic or fixed)",
                        j.name
                    ),
                });
            }
        };
        let position_limit = match kind {
            DescJointKind::Movable(JointKind::Continuous) | DescJointKind::Fixed => None,
            _ => j.position_limit,
        };
        joints.push(DescJoint {
            name: j.name.clone(),
            kind,
            parent: j.parent.clone(),
            child: j.child.clone(),
            origin: Pose::from_xyz_rpy(j.origin_xyz, j.origin_rpy),
            axis: j.axis,
            position_limit,
            velocity_limit: j.velocity_limit.unwrap_or(f64::INFINITY),
            effort_limit: j.effort_limit.unwrap_or(f64::INFINITY),
            damping: j.viscous_damping,
            friction: j.coulomb_friction,
            armature: j.armature,
        });
    }
    Ok((
        TreeDescription {
            name: m.name,
            links,
            joints,
            gravity: m.gravity,
        },
        m.end_effector,
    ))
}

/// Loads a TOML model from text into a [`ChainModel`].
pub fn chain_from_toml(text: &str, path: &str) -> Result<ChainModel, ModelError> {
    let (desc, ee) = parse_toml_model(text, path)?;
    desc.build(ee.as_deref()).map_err(|e| ModelError::Toml {
        path: path.to_string(),
        message: e.to_string(),
    })
}

/// Parses URDF text into a [`TreeDescription`]; `path` only names the source in error messages.
///
/// Revolute, continuous, prismatic and fixed joints are supported; floating, planar and
/// spherical joints are refused. Mimic tags are ignored (the joint is simulated as independent).
/// A URDF has no gravity; `gravity` is used.
pub fn parse_urdf(
    text: &str,
    path: &str,
    gravity: [f64; 3],
) -> Result<TreeDescription, ModelError> {
    let robot = urdf_rs::read_from_string(text).map_err(|e| ModelError::Urdf {
        path: path.to_string(),
        message: e.to_string(),
    })?;
    let links = robot
        .links
        .iter()
        .map(|l| {
            let i = &l.inertial;
            let local = Inertial::new(
                i.mass.value,
                [0.0; 3],
                [
                    i.inertia.ixx,
                    i.inertia.ixy,
                    i.inertia.ixz,
                    i.inertia.iyy,
                    i.inertia.iyz,
                    i.inertia.izz,
                ],
            );
            // The inertial origin may be rotated: lump the tensor at that pose into the link frame.
            let mut inertial = Inertial::zero();
            inertial.lump(&local, &Pose::from_xyz_rpy(i.origin.xyz.0, i.origin.rpy.0));
            DescLink {
                name: l.name.clone(),
                inertial,
            }
        })
        .collect();
    let mut joints = Vec::with_capacity(robot.joints.len());
    for j in &robot.joints {
        use urdf_rs::JointType as T;
        let kind = match j.joint_type {
            T::Revolute => DescJointKind::Movable(JointKind::Revolute),
            T::Continuous => DescJointKind::Movable(JointKind::Continuous),
            T::Prismatic => DescJointKind::Movable(JointKind::Prismatic),
            T::Fixed => DescJointKind::Fixed,
            ref other => {
                return Err(ModelError::Urdf {
                    path: path.to_string(),
                    message: format!(
                        "joint {}: type {other:?} is not supported (revolute, continuous, prismatic, fixed)",
                        j.name
                    ),
                });
            }
        };
        if let Err(message) = check_origin(&j.origin.xyz.0, &j.origin.rpy.0) {
            return Err(ModelError::Urdf {
                path: path.to_string(),
                message: format!("joint {}: {message}", j.name),
            });
        }
        let lim = &j.limit;
        let position_limit = match kind {
            DescJointKind::Movable(JointKind::Revolute | JointKind::Prismatic)
                if lim.lower.is_finite() && lim.upper.is_finite() && lim.lower < lim.upper =>
            {
                Some([lim.lower, lim.upper])
            }
            _ => None,
        };
        let positive_or_inf = |x: f64| if x > 0.0 { x } else { f64::INFINITY };
        let (damping, friction) = j
            .dynamics
            .as_ref()
            .map_or((0.0, 0.0), |d| (d.damping, d.friction));
        joints.push(DescJoint {
            name: j.name.clone(),
            kind,
            parent: j.parent.link.clone(),
            child: j.child.link.clone(),
            origin: Pose::from_xyz_rpy(j.origin.xyz.0, j.origin.rpy.0),
            axis: j.axis.xyz.0,
            position_limit,
            velocity_limit: positive_or_inf(lim.velocity),
            effort_limit: positive_or_inf(lim.effort),
            damping,
            friction,
            armature: 0.0,
        });
    }
    Ok(TreeDescription {
        name: robot.name,
        links,
        joints,
        gravity,
    })
}

/// Loads a URDF file into a [`ChainModel`]; `end_effector` names the default end-effector frame.
pub fn chain_from_urdf_file(
    path: &str,
    gravity: [f64; 3],
    end_effector: Option<&str>,
) -> Result<ChainModel, ModelError> {
    let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
        path: path.to_string(),
        source,
    })?;
    parse_urdf(&text, path, gravity)?
        .build(end_effector)
        .map_err(|e| ModelError::Urdf {
            path: path.to_string(),
            message: e.to_string(),
        })
}
