//! The robot description on the actuator link (`<prefix>/robot`): what the plant side is.
//!
//! The plant (a simulator or a hardware bridge) publishes one [`RobotDescription`] at start-up,
//! with history, so a controller that connects later still gets it. The controller compares it
//! with its own robot model before it commands anything and refuses to run on a difference: the
//! two sides cannot disagree about the kinematics the end-effector state is computed with.
//!
//! Only the kinematics and the limits travel (joint origins, axes, limits, the end-effector
//! frame); mass properties are the plant's own business.

use crate::MAX_JOINTS;

/// Kind of a joint in a [`JointDescription`] (`kind` field).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum JointDescKind {
    /// Rotation about the axis with position limits.
    Revolute = 0,
    /// Rotation about the axis, unlimited.
    Continuous = 1,
    /// Translation along the axis.
    Prismatic = 2,
}

impl JointDescKind {
    /// Decodes a wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Revolute,
            1 => Self::Continuous,
            2 => Self::Prismatic,
            _ => return None,
        })
    }

    /// The name used in messages (`revolute`, `continuous`, `prismatic`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Revolute => "revolute",
            Self::Continuous => "continuous",
            Self::Prismatic => "prismatic",
        }
    }
}

/// One movable joint of a [`RobotDescription`]. 112 bytes, 8-byte aligned.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct JointDescription {
    /// [`JointDescKind`] as `u32`.
    pub kind: u32,
    /// Index of the parent joint's body, −1 for the fixed base (a serial chain: `j − 1`).
    pub parent: i32,
    /// Joint frame origin in the parent body frame \[m\] (fixed joints merged in).
    pub origin_xyz: [f64; 3],
    /// Joint frame orientation in the parent body frame, URDF roll-pitch-yaw \[rad\]
    /// (`R = Rz(yaw) Ry(pitch) Rx(roll)`).
    pub origin_rpy: [f64; 3],
    /// Unit joint axis in the joint frame.
    pub axis: [f64; 3],
    /// Lower position limit [rad or m], −∞ when unlimited.
    pub position_min: f64,
    /// Upper position limit [rad or m], +∞ when unlimited.
    pub position_max: f64,
    /// Velocity limit [rad/s or m/s], +∞ when none.
    pub velocity_max: f64,
    /// Effort limit [N·m or N], +∞ when none.
    pub effort_max: f64,
}

impl JointDescription {
    /// An all-zero joint (unused slots).
    pub const ZERO: JointDescription = JointDescription {
        kind: 0,
        parent: 0,
        origin_xyz: [0.0; 3],
        origin_rpy: [0.0; 3],
        axis: [0.0; 3],
        position_min: 0.0,
        position_max: 0.0,
        velocity_max: 0.0,
        effort_max: 0.0,
    };
}

/// The plant's robot: joint count, joints, end-effector frame. 984 bytes, 8-byte aligned.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct RobotDescription {
    /// Joints in use (≤ [`MAX_JOINTS`]); equals `PlantState.n_joints`.
    pub n_joints: u32,
    /// Body the end-effector frame is fixed to (a joint index), −1 for the base.
    pub ee_parent: i32,
    /// The model's name, UTF-8, NUL-padded (for messages only; not compared).
    pub name: [u8; 32],
    /// The joints, base to tip; entries from `n_joints` on are zero.
    pub joints: [JointDescription; MAX_JOINTS],
    /// End-effector frame origin in its body frame \[m\].
    pub ee_xyz: [f64; 3],
    /// End-effector frame orientation in its body frame, roll-pitch-yaw \[rad\].
    pub ee_rpy: [f64; 3],
}

impl RobotDescription {
    /// An empty description (no joints).
    pub const EMPTY: RobotDescription = RobotDescription {
        n_joints: 0,
        ee_parent: -1,
        name: [0; 32],
        joints: [JointDescription::ZERO; MAX_JOINTS],
        ee_xyz: [0.0; 3],
        ee_rpy: [0.0; 3],
    };

    /// The joints in use (at most [`MAX_JOINTS`], whatever `n_joints` says).
    pub fn used_joints(&self) -> &[JointDescription] {
        let n = (self.n_joints as usize).min(MAX_JOINTS);
        self.joints.get(..n).unwrap_or(&[])
    }

    /// The name as text (up to the first NUL; invalid UTF-8 gives `"?"`).
    pub fn name_str(&self) -> &str {
        let end = self
            .name
            .iter()
            .position(|b| *b == 0)
            .unwrap_or(self.name.len());
        core::str::from_utf8(self.name.get(..end).unwrap_or(&[])).unwrap_or("?")
    }

    /// Sets the name, cut to 31 bytes on a character boundary.
    pub fn set_name(&mut self, name: &str) {
        self.name = [0; 32];
        let mut end = name.len().min(31);
        while !name.is_char_boundary(end) {
            end -= 1;
        }
        if let (Some(dst), Some(src)) = (self.name.get_mut(..end), name.as_bytes().get(..end)) {
            dst.copy_from_slice(src);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_name_is_cut_on_a_character_boundary() {
        let mut d = RobotDescription::EMPTY;
        d.set_name("j2n6s300");
        assert_eq!(d.name_str(), "j2n6s300");
        d.set_name(&"é".repeat(20));
        assert_eq!(d.name_str(), "é".repeat(15));
        assert_eq!(d.name[31], 0);
    }

    #[test]
    fn used_joints_never_reads_past_the_array() {
        let mut d = RobotDescription::EMPTY;
        d.n_joints = 1000;
        assert_eq!(d.used_joints().len(), MAX_JOINTS);
        assert_eq!(JointDescKind::from_u32(3), None);
    }
}
