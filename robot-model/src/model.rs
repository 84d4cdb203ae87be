//! Kinematic-tree models: bodies, joints and frames, built from a link/joint description.
//!
//! A [`ChainModel`] is immutable after construction. Fixed joints are merged away at build time: a
//! link attached by a fixed joint becomes a frame of its parent body, and its inertia is lumped
//! into that body. Bodies are numbered depth-first in description order, so a body's parent always
//! has a smaller index (a serial chain is numbered base to tip).

use nalgebra::{Matrix3, Vector3};

use shared_types::RobotDescription;

use crate::error::ModelError;
use crate::fixed::{FixedChain, FixedJoint};
pub use crate::transform::{JointKind, Pose, rotation_axis_angle, rotation_rpy, rpy_from_rotation};

/// Mass properties of one rigid body, in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertial {
    /// Mass \[kg\].
    pub mass: f64,
    /// Centre of mass in the body frame \[m\].
    pub com: Vector3<f64>,
    /// Rotational inertia about the centre of mass, body-frame axes [kg·m²].
    pub inertia: Matrix3<f64>,
}

impl Inertial {
    /// A massless body.
    pub fn zero() -> Self {
        Self {
            mass: 0.0,
            com: Vector3::zeros(),
            inertia: Matrix3::zeros(),
        }
    }

    /// Builds an inertial from the six URDF tensor entries about the COM.
    pub fn new(mass: f64, com: [f64; 3], i: [f64; 6]) -> Self {
        let [ixx, ixy, ixz, iyy, iyz, izz] = i;
        Self {
            mass,
            com: Vector3::from(com),
            inertia: Matrix3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz),
        }
    }

    /// Adds `other`, whose frame sits at `pose` in this body's frame (rigid lumping).
    pub fn lump(&mut self, other: &Inertial, pose: &Pose) {
        let m = self.mass + other.mass;
        if m <= 0.0 {
            return;
        }
        let c2 = pose.transform_point(&other.com);
        let i2 = pose.rotation * other.inertia * pose.rotation.transpose();
        let com = (self.com * self.mass + c2 * other.mass) / m;
        let shift = |mass: f64, d: Vector3<f64>| -> Matrix3<f64> {
            (Matrix3::identity() * d.dot(&d) - d * d.transpose()) * mass
        };
        self.inertia =
            self.inertia + shift(self.mass, self.com - com) + i2 + shift(other.mass, c2 - com);
        self.com = com;
        self.mass = m;
    }
}

/// One movable joint and the body it carries.
#[derive(Debug, Clone, PartialEq)]
pub struct JointModel {
    /// Joint name (from the model file).
    pub name: String,
    /// Name of the body (link) this joint moves.
    pub child_link: String,
    /// Joint kind.
    pub kind: JointKind,
    /// Index of the parent body, `None` for a joint on the fixed root.
    pub parent: Option<usize>,
    /// Joint frame in the parent body frame.
    pub origin: Pose,
    /// Unit joint axis in the joint frame.
    pub axis: Vector3<f64>,
    /// Position limits `[lower, upper]` [rad or m], `None` if unlimited.
    pub position_limit: Option<[f64; 2]>,
    /// Velocity limit [rad/s or m/s] (infinite if the model gives none).
    pub velocity_limit: f64,
    /// Effort limit [N·m or N] (infinite if the model gives none).
    pub effort_limit: f64,
    /// Viscous damping [N·m·s/rad]; applied only when the plant enables friction.
    pub damping: f64,
    /// Coulomb friction [N·m]; applied only when the plant enables friction.
    pub friction: f64,
    /// Reflected rotor inertia [kg·m²]; added only when the plant enables armature.
    pub armature: f64,
    /// Mass properties of the child body (fixed descendants lumped in), in the child frame.
    pub inertial: Inertial,
}

/// A named frame rigidly attached to a body (or to the root).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameModel {
    /// Frame name (the URDF link name, or a named frame of a TOML model).
    pub name: String,
    /// Body the frame is fixed to, `None` for the root.
    pub body: Option<usize>,
    /// Frame pose in the body frame.
    pub placement: Pose,
}

/// An immutable kinematic tree (in practice a serial chain) with its mass properties.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainModel {
    /// Model name.
    pub name: String,
    /// Movable joints, one per body, parents before children.
    pub joints: Vec<JointModel>,
    /// Named frames: every link, plus extra frames of the model file.
    pub frames: Vec<FrameModel>,
    /// Gravity in the root frame [m/s²].
    pub gravity: Vector3<f64>,
    /// Index into `frames` of the default end-effector frame.
    pub end_effector: usize,
    /// Mass fixed to the root (does not move; not part of the dynamics) \[kg\].
    pub root_mass: f64,
}

impl ChainModel {
    /// Number of movable joints (= bodies = position coordinates).
    pub fn nq(&self) -> usize {
        self.joints.len()
    }

    /// Index of the frame called `name`.
    pub fn frame_index(&self, name: &str) -> Result<usize, ModelError> {
        self.frames
            .iter()
            .position(|f| f.name == name)
            .ok_or_else(|| ModelError::UnknownFrame {
                name: name.to_string(),
                known: self
                    .frames
                    .iter()
                    .map(|f| f.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Total mass of the moving bodies \[kg\].
    pub fn moving_mass(&self) -> f64 {
        self.joints.iter().map(|j| j.inertial.mass).sum()
    }
}

impl ChainModel {
    /// The fixed-size chain ([`FixedChain`], the controller's tick) of this model, with the
    /// default end-effector frame.
    pub fn fixed_chain(&self) -> Result<FixedChain, ModelError> {
        self.fixed_chain_at(self.end_effector)
    }

    /// The fixed-size chain of this model with frame `frame` (an index into `frames`) as its
    /// end effector.
    pub fn fixed_chain_at(&self, frame: usize) -> Result<FixedChain, ModelError> {
        let f = self
            .frames
            .get(frame)
            .ok_or(ModelError::DimensionMismatch {
                what: "frame index",
                expected: self.frames.len(),
                got: frame,
            })?;
        let joints: Vec<FixedJoint> = self
            .joints
            .iter()
            .map(|j| FixedJoint {
                parent: j.parent,
                origin: j.origin,
                axis: j.axis,
                kind: j.kind,
                position_limit: j.position_limit,
                velocity_limit: j.velocity_limit,
                effort_limit: j.effort_limit,
            })
            .collect();
        FixedChain::new(&joints, f.body, f.placement).map_err(|e| ModelError::InvalidModel {
            model: self.name.clone(),
            message: e.to_string(),
        })
    }

    /// The description of this model for the actuator link (`<prefix>/robot`).
    pub fn description(&self) -> Result<RobotDescription, ModelError> {
        Ok(self.fixed_chain()?.description(&self.name))
    }
}

/// Kind of a joint in a [`TreeDescription`] (before fixed joints are merged).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DescJointKind {
    /// A movable joint.
    Movable(JointKind),
    /// A rigid connection.
    Fixed,
}

/// A joint of a link/joint tree as read from a model file.
#[derive(Debug, Clone, PartialEq)]
pub struct DescJoint {
    /// Joint name.
    pub name: String,
    /// Movable or fixed.
    pub kind: DescJointKind,
    /// Parent link name.
    pub parent: String,
    /// Child link name.
    pub child: String,
    /// Joint frame in the parent link frame.
    pub origin: Pose,
    /// Joint axis in the joint frame (normalised at build time).
    pub axis: [f64; 3],
    /// Position limits, if any.
    pub position_limit: Option<[f64; 2]>,
    /// Velocity limit (infinite if none).
    pub velocity_limit: f64,
    /// Effort limit (infinite if none).
    pub effort_limit: f64,
    /// Viscous damping.
    pub damping: f64,
    /// Coulomb friction.
    pub friction: f64,
    /// Reflected rotor inertia.
    pub armature: f64,
}

/// A link of a link/joint tree as read from a model file.
#[derive(Debug, Clone, PartialEq)]
pub struct DescLink {
    /// Link name.
    pub name: String,
    /// Its mass properties in its own frame.
    pub inertial: Inertial,
}

/// A link/joint tree as read from a URDF or TOML file, before fixed joints are merged.
#[derive(Debug, Clone, PartialEq)]
pub struct TreeDescription {
    /// Model name.
    pub name: String,
    /// Links (any order).
    pub links: Vec<DescLink>,
    /// Joints (their order fixes the numbering of the bodies).
    pub joints: Vec<DescJoint>,
    /// Gravity in the root frame [m/s²].
    pub gravity: [f64; 3],
}

impl TreeDescription {
    /// Builds the model: merges fixed joints, numbers bodies depth-first, picks the end effector.
    ///
    /// `end_effector` names the default end-effector frame; without it the first frame whose name
    /// ends in `end_effector` is taken, else the last body's frame.
    pub fn build(&self, end_effector: Option<&str>) -> Result<ChainModel, ModelError> {
        let invalid = |message: String| ModelError::InvalidModel {
            model: self.name.clone(),
            message,
        };
        let link_index = |name: &str| self.links.iter().position(|l| l.name == name);
        for j in &self.joints {
            for l in [&j.parent, &j.child] {
                if link_index(l).is_none() {
                    return Err(invalid(format!("joint {} names unknown link {l}", j.name)));
                }
            }
        }
        let mut roots = self
            .links
            .iter()
            .filter(|l| !self.joints.iter().any(|j| j.child == l.name));
        let root = roots
            .next()
            .ok_or_else(|| invalid("no root link (every link is some joint's child)".into()))?;
        if let Some(other) = roots.next() {
            return Err(invalid(format!(
                "more than one root link ({} and {}): the links must form one tree",
                root.name, other.name
            )));
        }
        for (k, j) in self.joints.iter().enumerate() {
            if self.joints[..k].iter().any(|o| o.child == j.child) {
                return Err(invalid(format!("link {} has two parent joints", j.child)));
            }
        }

        let mut model = ChainModel {
            name: self.name.clone(),
            joints: Vec::new(),
            frames: Vec::new(),
            gravity: Vector3::from(self.gravity),
            end_effector: 0,
            root_mass: 0.0,
        };
        // Depth-first walk. Stack entry: (link, parent body, pose of the link's joint frame in the
        // parent body frame, the movable joint that carries the link if any).
        type Entry<'a> = (
            usize,
            Option<usize>,
            Pose,
            Option<(&'a DescJoint, JointKind)>,
        );
        let root_index = link_index(&root.name).unwrap_or(0);
        let mut stack: Vec<Entry> = vec![(root_index, None, Pose::identity(), None)];
        let mut visited = vec![false; self.links.len()];
        while let Some((li, parent_body, origin, movable)) = stack.pop() {
            if visited[li] {
                return Err(invalid("the link graph has a cycle".into()));
            }
            visited[li] = true;
            let link = &self.links[li];
            let (body, pose) = match movable {
                Some((j, kind)) => {
                    let axis = Vector3::from(j.axis);
                    let norm = axis.norm();
                    if !(norm > 1e-12 && norm.is_finite()) {
                        return Err(invalid(format!("joint {} has a zero axis", j.name)));
                    }
                    model.joints.push(JointModel {
                        name: j.name.clone(),
                        child_link: j.child.clone(),
                        kind,
                        parent: parent_body,
                        origin,
                        axis: axis / norm,
                        position_limit: j.position_limit,
                        velocity_limit: j.velocity_limit,
                        effort_limit: j.effort_limit,
                        damping: j.damping,
                        friction: j.friction,
                        armature: j.armature,
                        inertial: Inertial::zero(),
                    });
                    (Some(model.joints.len() - 1), Pose::identity())
                }
                None => (parent_body, origin),
            };
            model.frames.push(FrameModel {
                name: link.name.clone(),
                body,
                placement: pose,
            });
            match body {
                Some(b) => model.joints[b].inertial.lump(&link.inertial, &pose),
                None => model.root_mass += link.inertial.mass,
            }
            // Push children in reverse so the first joint in the file is visited first.
            for j in self.joints.iter().rev().filter(|j| j.parent == link.name) {
                let ci = link_index(&j.child).unwrap_or(0);
                let child_origin = pose.compose(&j.origin);
                let mov = match j.kind {
                    DescJointKind::Fixed => None,
                    DescJointKind::Movable(kind) => Some((j, kind)),
                };
                stack.push((ci, body, child_origin, mov));
            }
        }
        if visited.iter().any(|v| !v) {
            return Err(invalid("some links are not connected to the root".into()));
        }
        model.end_effector = match end_effector {
            Some(name) => model
                .frame_index(name)
                .map_err(|e| invalid(format!("end_effector: {e}")))?,
            None => model
                .frames
                .iter()
                .position(|f| f.name.ends_with("end_effector"))
                .or_else(|| {
                    let last = model.joints.len().checked_sub(1)?;
                    model.frames.iter().position(|f| f.body == Some(last))
                })
                .unwrap_or(0),
        };
        for j in &model.joints {
            if j.inertial.mass.is_nan() || j.inertial.mass < 0.0 {
                return Err(invalid(format!(
                    "body of joint {} has negative mass",
                    j.name
                )));
            }
        }
        Ok(model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lumping_two_point_masses_gives_the_parallel_axis_inertia() {
        let mut a = Inertial::new(1.0, [-1.0, 0.0, 0.0], [0.0; 6]);
        let b = Inertial::new(1.0, [0.0; 3], [0.0; 6]);
        a.lump(&b, &Pose::from_xyz_rpy([1.0, 0.0, 0.0], [0.0; 3]));
        assert_eq!(a.mass, 2.0);
        assert!(a.com.norm() < 1e-15);
        // Two 1 kg points 1 m from the COM along x: Iyy = Izz = 2, Ixx = 0.
        assert!((a.inertia - Matrix3::from_diagonal(&Vector3::new(0.0, 2.0, 2.0))).norm() < 1e-15);
    }

    #[test]
    fn rejects_a_model_with_two_roots() {
        let desc = TreeDescription {
            name: "two".into(),
            links: vec![
                DescLink {
                    name: "a".into(),
                    inertial: Inertial::zero(),
                },
                DescLink {
                    name: "b".into(),
                    inertial: Inertial::zero(),
                },
            ],
            joints: vec![],
            gravity: [0.0; 3],
        };
        let err = desc.build(None).unwrap_err();
        assert!(err.to_string().contains("more than one root"), "{err}");
    }
}
