//! Comparing two robot descriptions: the plant's (from the actuator link) and the controller's
//! own (no_std).
//!
//! [`compare`] returns the first [`Difference`], whose message names the joint, the field and
//! both values, e.g. `joint 3 origin y: plant -0.4100 m, controller -0.4200 m`. Lengths and
//! angles agree within [`LENGTH_TOLERANCE`] / [`ANGLE_TOLERANCE`]; orientations are compared as
//! rotation matrices (so `rpy` (π, 0, π) and (0, π, 0) are the same), limits relatively.

use core::fmt;

use shared_types::{JointDescKind, JointDescription, RobotDescription};

use crate::transform::rotation_rpy;

/// Two lengths closer than this agree \[m\].
pub const LENGTH_TOLERANCE: f64 = 1e-6;
/// Two orientations whose rotation matrices differ by less than this in every entry agree
/// (about this many radians).
pub const ANGLE_TOLERANCE: f64 = 1e-6;
/// Two finite limits agree within this relative tolerance.
pub const LIMIT_TOLERANCE: f64 = 1e-9;

/// Which field differs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// The number of joints.
    JointCount,
    /// A joint's kind (revolute, continuous, prismatic; values are the wire codes).
    Kind,
    /// A joint's parent body (−1: the base).
    Parent,
    /// A joint origin's coordinate (0 = x, 1 = y, 2 = z) \[m\].
    Origin(usize),
    /// A joint origin's orientation; the values are roll, pitch or yaw (0, 1, 2) \[rad\].
    Orientation(usize),
    /// A joint axis component (0 = x, 1 = y, 2 = z).
    Axis(usize),
    /// The lower position limit [rad or m].
    PositionMin,
    /// The upper position limit [rad or m].
    PositionMax,
    /// The velocity limit [rad/s or m/s].
    VelocityMax,
    /// The effort limit [N·m or N].
    EffortMax,
    /// The end-effector frame's body (−1: the base).
    EeParent,
    /// The end-effector frame's coordinate (0 = x, 1 = y, 2 = z) \[m\].
    EeOrigin(usize),
    /// The end-effector frame's orientation; roll, pitch or yaw (0, 1, 2) \[rad\].
    EeOrientation(usize),
}

/// The first difference between the plant's description and the controller's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Difference {
    /// The joint, from 1 (0 for the joint count and the end-effector frame).
    pub joint: usize,
    /// The field.
    pub field: Field,
    /// The plant's value.
    pub plant: f64,
    /// The controller's value.
    pub controller: f64,
}

const XYZ: [&str; 3] = ["x", "y", "z"];
const RPY: [&str; 3] = ["roll", "pitch", "yaw"];

fn kind_name(code: f64) -> &'static str {
    JointDescKind::from_u32(code as u32).map_or("unknown", JointDescKind::name)
}

impl fmt::Display for Difference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (p, c) = (self.plant, self.controller);
        let xyz = |i: usize| XYZ.get(i).copied().unwrap_or("?");
        let rpy = |i: usize| RPY.get(i).copied().unwrap_or("?");
        let j = self.joint;
        match self.field {
            Field::JointCount => write!(f, "joint count: plant {p}, controller {c}"),
            Field::Kind => write!(
                f,
                "joint {j} kind: plant {}, controller {}",
                kind_name(p),
                kind_name(c)
            ),
            Field::Parent => write!(f, "joint {j} parent body: plant {p}, controller {c}"),
            Field::Origin(i) => write!(
                f,
                "joint {j} origin {}: plant {p:.4} m, controller {c:.4} m",
                xyz(i)
            ),
            Field::Orientation(i) => write!(
                f,
                "joint {j} origin {}: plant {p:.4} rad, controller {c:.4} rad",
                rpy(i)
            ),
            Field::Axis(i) => write!(
                f,
                "joint {j} axis {}: plant {p:.4}, controller {c:.4}",
                xyz(i)
            ),
            Field::PositionMin => {
                write!(
                    f,
                    "joint {j} lower position limit: plant {p:.4}, controller {c:.4}"
                )
            }
            Field::PositionMax => {
                write!(
                    f,
                    "joint {j} upper position limit: plant {p:.4}, controller {c:.4}"
                )
            }
            Field::VelocityMax => {
                write!(
                    f,
                    "joint {j} velocity limit: plant {p:.4}, controller {c:.4}"
                )
            }
            Field::EffortMax => {
                write!(f, "joint {j} effort limit: plant {p:.4}, controller {c:.4}")
            }
            Field::EeParent => {
                write!(f, "end-effector frame's body: plant {p}, controller {c}")
            }
            Field::EeOrigin(i) => write!(
                f,
                "end-effector frame origin {}: plant {p:.4} m, controller {c:.4} m",
                xyz(i)
            ),
            Field::EeOrientation(i) => write!(
                f,
                "end-effector frame {}: plant {p:.4} rad, controller {c:.4} rad",
                rpy(i)
            ),
        }
    }
}

fn limit_agrees(a: f64, b: f64) -> bool {
    if a.is_infinite() || b.is_infinite() || a.is_nan() || b.is_nan() {
        return a == b;
    }
    libm::fabs(a - b) <= LIMIT_TOLERANCE * (1.0 + libm::fabs(a).max(libm::fabs(b)))
}

/// The first `i` where `a` and `b` differ by more than `tol` (or one is NaN).
fn first_apart(a: &[f64; 3], b: &[f64; 3], tol: f64) -> Option<usize> {
    a.iter()
        .zip(b)
        .position(|(x, y)| libm::fabs(x - y) > tol || (x - y).is_nan())
}

/// The roll/pitch/yaw component to report for two orientations that differ: the first one that
/// differs, else (a different rpy of nearly the same rotation) the largest difference.
fn orientation_apart(a: &[f64; 3], b: &[f64; 3]) -> Option<usize> {
    let ra = rotation_rpy(*a);
    let rb = rotation_rpy(*b);
    let same = ra
        .iter()
        .zip(rb.iter())
        .all(|(x, y)| libm::fabs(x - y) <= ANGLE_TOLERANCE);
    if same {
        return None;
    }
    Some(first_apart(a, b, ANGLE_TOLERANCE).unwrap_or(0))
}

fn joint_difference(k: usize, p: &JointDescription, c: &JointDescription) -> Option<Difference> {
    let d = |field, plant, controller| Difference {
        joint: k + 1,
        field,
        plant,
        controller,
    };
    if p.kind != c.kind {
        return Some(d(Field::Kind, f64::from(p.kind), f64::from(c.kind)));
    }
    if p.parent != c.parent {
        return Some(d(Field::Parent, f64::from(p.parent), f64::from(c.parent)));
    }
    if let Some(i) = first_apart(&p.origin_xyz, &c.origin_xyz, LENGTH_TOLERANCE) {
        return Some(d(Field::Origin(i), p.origin_xyz[i], c.origin_xyz[i]));
    }
    if let Some(i) = orientation_apart(&p.origin_rpy, &c.origin_rpy) {
        return Some(d(Field::Orientation(i), p.origin_rpy[i], c.origin_rpy[i]));
    }
    if let Some(i) = first_apart(&p.axis, &c.axis, ANGLE_TOLERANCE) {
        return Some(d(Field::Axis(i), p.axis[i], c.axis[i]));
    }
    for (field, a, b) in [
        (Field::PositionMin, p.position_min, c.position_min),
        (Field::PositionMax, p.position_max, c.position_max),
        (Field::VelocityMax, p.velocity_max, c.velocity_max),
        (Field::EffortMax, p.effort_max, c.effort_max),
    ] {
        if !limit_agrees(a, b) {
            return Some(d(field, a, b));
        }
    }
    None
}

/// The first difference between the plant's description `plant` and the controller's
/// `controller` (names are not compared), or `None` when they describe the same robot.
pub fn compare(plant: &RobotDescription, controller: &RobotDescription) -> Option<Difference> {
    if plant.n_joints != controller.n_joints {
        return Some(Difference {
            joint: 0,
            field: Field::JointCount,
            plant: f64::from(plant.n_joints),
            controller: f64::from(controller.n_joints),
        });
    }
    let joints = plant.used_joints().iter().zip(controller.used_joints());
    for (k, (p, c)) in joints.enumerate() {
        if let Some(d) = joint_difference(k, p, c) {
            return Some(d);
        }
    }
    let d = |field, plant, controller| Difference {
        joint: 0,
        field,
        plant,
        controller,
    };
    if plant.ee_parent != controller.ee_parent {
        return Some(d(
            Field::EeParent,
            f64::from(plant.ee_parent),
            f64::from(controller.ee_parent),
        ));
    }
    if let Some(i) = first_apart(&plant.ee_xyz, &controller.ee_xyz, LENGTH_TOLERANCE) {
        return Some(d(Field::EeOrigin(i), plant.ee_xyz[i], controller.ee_xyz[i]));
    }
    if let Some(i) = orientation_apart(&plant.ee_rpy, &controller.ee_rpy) {
        return Some(d(
            Field::EeOrientation(i),
            plant.ee_rpy[i],
            controller.ee_rpy[i],
        ));
    }
    None
}
