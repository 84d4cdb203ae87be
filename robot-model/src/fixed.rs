//! Fixed-capacity forward kinematics for the controller's tick (no_std, no heap).
//!
//! A [`FixedChain`] holds up to [`MAX_JOINTS`] joints in arrays; [`FixedChain::calc`] places
//! every body with the same [`joint_frame`] routine as the dynamic-size [`crate::chain`], so the
//! two agree to the bit (tested). On top of it: the end-effector frame's pose, points fixed in
//! it, and their velocities `v = Σ_k q̇_k (s_v,k + s_w,k × p)` over the joints that carry the
//! end effector.

// The controller's tick runs this code: no panic path (the same lints as controller-rt's rt/).
#![deny(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]

use nalgebra::{Matrix3, Vector3};
use shared_types::{JointDescKind, JointDescription, MAX_JOINTS, RobotDescription};

use crate::transform::{BodyFrame, JointKind, Pose, joint_frame, rotation_rpy};

type V3 = Vector3<f64>;

/// One movable joint of a [`FixedChain`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedJoint {
    /// Index of the parent body (smaller than this joint's), `None` for the base.
    pub parent: Option<usize>,
    /// Joint frame in the parent body frame.
    pub origin: Pose,
    /// Unit joint axis in the joint frame.
    pub axis: Vector3<f64>,
    /// Joint kind.
    pub kind: JointKind,
    /// Position limits `[lower, upper]` [rad or m], `None` if unlimited.
    pub position_limit: Option<[f64; 2]>,
    /// Velocity limit [rad/s or m/s] (infinite if none).
    pub velocity_limit: f64,
    /// Effort limit [N·m or N] (infinite if none).
    pub effort_limit: f64,
}

impl FixedJoint {
    /// The filler of unused slots.
    fn unused() -> FixedJoint {
        FixedJoint {
            parent: None,
            origin: Pose::identity(),
            axis: V3::z(),
            kind: JointKind::Continuous,
            position_limit: None,
            velocity_limit: f64::INFINITY,
            effort_limit: f64::INFINITY,
        }
    }
}

/// Why a [`FixedChain`] cannot be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FixedChainError {
    /// More joints than [`MAX_JOINTS`].
    TooManyJoints {
        /// The joints given.
        got: usize,
    },
    /// A joint's parent is not an earlier joint.
    BadParent {
        /// The joint.
        joint: usize,
    },
    /// The end-effector body is not one of the joints.
    BadEndEffector {
        /// The body given.
        body: usize,
    },
    /// A description field is not a valid value (kind code, non-finite number).
    BadDescription {
        /// The joint (`usize::MAX`: the end-effector frame).
        joint: usize,
    },
}

impl core::fmt::Display for FixedChainError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::TooManyJoints { got } => {
                write!(
                    f,
                    "{got} joints: at most {MAX_JOINTS} fit the fixed-size chain"
                )
            }
            Self::BadParent { joint } => write!(
                f,
                "joint {}: its parent must be an earlier joint or the base",
                joint + 1
            ),
            Self::BadEndEffector { body } => {
                write!(f, "end-effector body {body} is not one of the joints")
            }
            Self::BadDescription { joint } if *joint == usize::MAX => {
                write!(f, "the end-effector frame has a non-finite value")
            }
            Self::BadDescription { joint } => {
                write!(f, "joint {}: unknown kind or a non-finite value", joint + 1)
            }
        }
    }
}

impl core::error::Error for FixedChainError {}

/// A kinematic chain (a tree in general) of at most [`MAX_JOINTS`] joints with one end-effector
/// frame, in fixed-size arrays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedChain {
    n: usize,
    joints: [FixedJoint; MAX_JOINTS],
    ee_body: Option<usize>,
    ee_placement: Pose,
}

/// The workspace of [`FixedChain::calc`]: the body frames of the last evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedData {
    frames: [BodyFrame; MAX_JOINTS],
}

impl FixedChain {
    /// A chain of `joints` whose end-effector frame sits at `ee_placement` in body `ee_body`
    /// (`None`: the base).
    pub fn new(
        joints: &[FixedJoint],
        ee_body: Option<usize>,
        ee_placement: Pose,
    ) -> Result<Self, FixedChainError> {
        if joints.len() > MAX_JOINTS {
            return Err(FixedChainError::TooManyJoints { got: joints.len() });
        }
        let mut arr = [FixedJoint::unused(); MAX_JOINTS];
        for (i, (dst, j)) in arr.iter_mut().zip(joints).enumerate() {
            if j.parent.is_some_and(|p| p >= i) {
                return Err(FixedChainError::BadParent { joint: i });
            }
            *dst = *j;
        }
        if let Some(b) = ee_body
            && b >= joints.len()
        {
            return Err(FixedChainError::BadEndEffector { body: b });
        }
        Ok(Self {
            n: joints.len(),
            joints: arr,
            ee_body,
            ee_placement,
        })
    }

    /// The chain a [`RobotDescription`] describes (the inverse of [`Self::description`] up to
    /// the rounding of roll-pitch-yaw).
    pub fn from_description(d: &RobotDescription) -> Result<Self, FixedChainError> {
        let n = d.n_joints as usize;
        if n > MAX_JOINTS {
            return Err(FixedChainError::TooManyJoints { got: n });
        }
        let mut joints = [FixedJoint::unused(); MAX_JOINTS];
        for (i, (dst, j)) in joints.iter_mut().zip(d.used_joints()).enumerate() {
            let finite = j
                .origin_xyz
                .iter()
                .chain(&j.origin_rpy)
                .chain(&j.axis)
                .all(|x| x.is_finite());
            let kind = match JointDescKind::from_u32(j.kind) {
                Some(JointDescKind::Revolute) => JointKind::Revolute,
                Some(JointDescKind::Continuous) => JointKind::Continuous,
                Some(JointDescKind::Prismatic) => JointKind::Prismatic,
                None => return Err(FixedChainError::BadDescription { joint: i }),
            };
            if !finite {
                return Err(FixedChainError::BadDescription { joint: i });
            }
            let limited = j.position_min.is_finite() && j.position_max.is_finite();
            *dst = FixedJoint {
                parent: usize::try_from(j.parent).ok(),
                origin: Pose {
                    rotation: rotation_rpy(j.origin_rpy),
                    translation: V3::from(j.origin_xyz),
                },
                axis: V3::from(j.axis),
                kind,
                position_limit: limited.then_some([j.position_min, j.position_max]),
                velocity_limit: j.velocity_max,
                effort_limit: j.effort_max,
            };
        }
        if !d.ee_xyz.iter().chain(&d.ee_rpy).all(|x| x.is_finite()) {
            return Err(FixedChainError::BadDescription { joint: usize::MAX });
        }
        let ee = Pose {
            rotation: rotation_rpy(d.ee_rpy),
            translation: V3::from(d.ee_xyz),
        };
        Self::new(
            joints.get(..n).unwrap_or(&[]),
            usize::try_from(d.ee_parent).ok(),
            ee,
        )
    }

    /// The description of this chain for the actuator link (named `name`).
    pub fn description(&self, name: &str) -> RobotDescription {
        let mut d = RobotDescription::EMPTY;
        d.set_name(name);
        d.n_joints = self.n as u32;
        for (dst, j) in d.joints.iter_mut().zip(self.joints()) {
            let (xyz, rpy) = j.origin.to_xyz_rpy();
            let [lo, hi] = j
                .position_limit
                .unwrap_or([f64::NEG_INFINITY, f64::INFINITY]);
            *dst = JointDescription {
                kind: match j.kind {
                    JointKind::Revolute => JointDescKind::Revolute,
                    JointKind::Continuous => JointDescKind::Continuous,
                    JointKind::Prismatic => JointDescKind::Prismatic,
                } as u32,
                parent: j.parent.map_or(-1, |p| p as i32),
                origin_xyz: xyz,
                origin_rpy: rpy,
                axis: j.axis.into(),
                position_min: lo,
                position_max: hi,
                velocity_max: j.velocity_limit,
                effort_max: j.effort_limit,
            };
        }
        d.ee_parent = self.ee_body.map_or(-1, |b| b as i32);
        let (xyz, rpy) = self.ee_placement.to_xyz_rpy();
        d.ee_xyz = xyz;
        d.ee_rpy = rpy;
        d
    }

    /// Number of joints.
    pub fn nq(&self) -> usize {
        self.n
    }

    /// The joints.
    pub fn joints(&self) -> &[FixedJoint] {
        self.joints.get(..self.n).unwrap_or(&[])
    }

    /// The end-effector frame: its body (`None`: the base) and its pose in that body.
    pub fn end_effector(&self) -> (Option<usize>, &Pose) {
        (self.ee_body, &self.ee_placement)
    }

    /// A workspace for [`Self::calc`].
    pub fn create_data(&self) -> FixedData {
        let zero = BodyFrame {
            rot: Matrix3::identity(),
            pos: V3::zeros(),
            s_w: V3::zeros(),
            s_v: V3::zeros(),
        };
        FixedData {
            frames: [zero; MAX_JOINTS],
        }
    }

    /// Places every body at `q` [rad or m] (missing entries count as 0).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn calc(&self, data: &mut FixedData, q: &[f64]) {
        for (i, j) in self.joints().iter().enumerate() {
            let parent = j
                .parent
                .and_then(|p| data.frames.get(p))
                .map(|f| (f.rot, f.pos));
            let qi = q.get(i).copied().unwrap_or(0.0);
            let frame = joint_frame(
                parent.as_ref().map(|(r, p)| (r, p)),
                &j.origin,
                &j.axis,
                j.kind,
                qi,
            );
            if let Some(slot) = data.frames.get_mut(i) {
                *slot = frame;
            }
        }
    }

    /// Body `i`'s frame after [`Self::calc`].
    pub fn body_frame<'a>(&self, data: &'a FixedData, i: usize) -> Option<&'a BodyFrame> {
        data.frames.get(..self.n)?.get(i)
    }

    /// World pose of the end-effector frame after [`Self::calc`].
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn ee_pose(&self, data: &FixedData) -> Pose {
        match self.ee_body.and_then(|b| data.frames.get(b)) {
            Some(f) => Pose {
                rotation: f.rot,
                translation: f.pos,
            }
            .compose(&self.ee_placement),
            None => self.ee_placement,
        }
    }

    /// World position \[m\] of the point `p` given in the end-effector frame, after
    /// [`Self::calc`].
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn ee_point(&self, data: &FixedData, p: [f64; 3]) -> [f64; 3] {
        self.ee_pose(data).transform_point(&V3::from(p)).into()
    }

    /// World velocity \[m/s\] of the point at world position `pos`, fixed to the end-effector
    /// body, for joint velocities `qd` (missing entries count as 0), after [`Self::calc`].
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn ee_point_velocity(&self, data: &FixedData, pos: [f64; 3], qd: &[f64]) -> [f64; 3] {
        let p = V3::from(pos);
        let mut v = V3::zeros();
        let mut body = self.ee_body;
        // At most n steps: parents are strictly earlier joints.
        for _ in 0..self.n {
            let Some(b) = body else { break };
            let (Some(f), Some(j)) = (data.frames.get(b), self.joints.get(b)) else {
                break;
            };
            let w = qd.get(b).copied().unwrap_or(0.0);
            v += (f.s_v + f.s_w.cross(&p)) * w;
            body = j.parent;
        }
        v.into()
    }
}
