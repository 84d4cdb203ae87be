//! Rigid transforms and the one joint-frame routine every forward-kinematics path is built on.
//!
//! Both forward kinematics of this crate, the dynamic-size one of [`crate::chain`] (std) and the
//! fixed-size one of [`crate::fixed`] (no_std, the controller's tick), place each body with
//! [`joint_frame`], so they compute the same numbers by construction (a test checks it).
//!
//! Everything here is `no_std`: the trigonometry is the std one when the `std` feature is on (so
//! the simulator's results do not change with this crate's features) and `libm` without it.

// The controller's tick runs this code: no panic path (the same lints as controller-rt's rt/).
#![deny(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]

use nalgebra::{Matrix3, Vector3};

type V3 = Vector3<f64>;
type M3 = Matrix3<f64>;

/// `(sin x, cos x)` from the platform's maths library (std) or `libm` (no_std).
#[inline]
fn sin_cos_lib(x: f64) -> (f64, f64) {
    #[cfg(feature = "std")]
    {
        x.sin_cos()
    }
    #[cfg(not(feature = "std"))]
    {
        (libm::sin(x), libm::cos(x))
    }
}

/// A rigid transform: `p_parent = rotation * p_child + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation of the child frame in the parent frame.
    pub rotation: Matrix3<f64>,
    /// Position of the child origin in the parent frame \[m\].
    pub translation: Vector3<f64>,
}

impl Pose {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// URDF convention: `Trans(xyz) · Rz(yaw) · Ry(pitch) · Rx(roll)`.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        Self {
            rotation: rotation_rpy(rpy),
            translation: Vector3::from(xyz),
        }
    }

    /// `self ∘ other`: the pose of `other`'s child in `self`'s parent.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// Maps a point from the child frame to the parent frame.
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// The URDF `(xyz, rpy)` of this pose: the translation and [`rpy_from_rotation`].
    pub fn to_xyz_rpy(&self) -> ([f64; 3], [f64; 3]) {
        (self.translation.into(), rpy_from_rotation(&self.rotation))
    }
}

/// `Rz(yaw) · Ry(pitch) · Rx(roll)` (URDF fixed-axis roll-pitch-yaw).
pub fn rotation_rpy(rpy: [f64; 3]) -> Matrix3<f64> {
    let (sr, cr) = sin_cos_lib(rpy[0]);
    let (sp, cp) = sin_cos_lib(rpy[1]);
    let (sy, cy) = sin_cos_lib(rpy[2]);
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
    let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
    let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
    rz * ry * rx
}

/// The roll-pitch-yaw `[roll, pitch, yaw]` \[rad\] of a rotation (inverse of [`rotation_rpy`],
/// pitch in `[−π/2, π/2]`; at `|pitch| = π/2` roll is taken as 0).
pub fn rpy_from_rotation(r: &Matrix3<f64>) -> [f64; 3] {
    let sp = -r[(2, 0)];
    if libm::fabs(sp) >= 1.0 - 1e-12 {
        let pitch = libm::copysign(core::f64::consts::FRAC_PI_2, sp);
        // Gimbal lock: only yaw − roll·sign is defined; put it all in yaw.
        let yaw = libm::atan2(-r[(0, 1)], r[(1, 1)]);
        return [0.0, pitch, yaw];
    }
    let roll = libm::atan2(r[(2, 1)], r[(2, 2)]);
    let pitch = libm::asin(sp);
    let yaw = libm::atan2(r[(1, 0)], r[(0, 0)]);
    [roll, pitch, yaw]
}

/// Rotation by `angle` \[rad\] about the unit vector `axis` (Rodrigues).
pub fn rotation_axis_angle(axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    let (s, c) = sin_cos_lib(angle);
    let t = 1.0 - c;
    let (x, y, z) = (axis.x, axis.y, axis.z);
    Matrix3::new(
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
    )
}

/// `(sin x, cos x)` by Cody–Waite reduction to `[−π/4, π/4]` and the fdlibm kernel polynomials
/// (degree 13 / 14): within 2 ulp of the libm result for |x| ≤ 1e5 rad, fewer instructions
/// than the libm call (6 calls per forward-dynamics evaluation). Larger or
/// non-finite arguments go to the maths library.
// The fdlibm constants as published (they round to the intended doubles).
#[allow(clippy::excessive_precision)]
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    const TWO_OVER_PI: f64 = core::f64::consts::FRAC_2_PI;
    // π/2 split in a 33-bit head (exact n·head for |n| < 2^20) and the rest.
    const PIO2_HI: f64 = 1.570_796_326_734_125_614_17;
    const PIO2_LO: f64 = 6.077_100_506_506_192_249_32e-11;
    if x.is_nan() || libm::fabs(x) > 1e5 {
        return sin_cos_lib(x);
    }
    // Round to nearest by the 1.5·2^52 shift (no libm call; exact for |x · 2/π| < 2^51).
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    let n = (x * TWO_OVER_PI + SHIFT) - SHIFT;
    let r = (x - n * PIO2_HI) - n * PIO2_LO;
    let z = r * r;
    let s = r + r
        * z
        * (-1.666_666_666_666_663_243_48e-1
            + z * (8.333_333_333_322_489_461_24e-3
                + z * (-1.984_126_982_985_794_931_34e-4
                    + z * (2.755_731_370_707_006_767_89e-6
                        + z * (-2.505_076_025_340_686_341_95e-8
                            + z * 1.589_690_995_211_550_102_21e-10)))));
    let c = 1.0 - 0.5 * z
        + z * z
            * (4.166_666_666_666_660_190_37e-2
                + z * (-1.388_888_888_887_410_957_49e-3
                    + z * (2.480_158_728_947_672_941_78e-5
                        + z * (-2.755_731_435_139_066_330_35e-7
                            + z * (2.087_572_321_298_174_827_90e-9
                                + z * -1.135_964_755_778_819_482_65e-11)))));
    match (n as i64) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// Kind of a movable joint (fixed joints are merged away when a model is built).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, with position limits.
    Revolute,
    /// Rotation about the axis, unlimited.
    Continuous,
    /// Translation along the axis.
    Prismatic,
}

/// World placement of one body and its joint's motion subspace, from [`joint_frame`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyFrame {
    /// World rotation of the body frame.
    pub rot: Matrix3<f64>,
    /// World position of the body frame origin \[m\].
    pub pos: Vector3<f64>,
    /// Angular part of the joint's world motion subspace (the world joint axis, or 0 for a
    /// prismatic joint).
    pub s_w: Vector3<f64>,
    /// Linear part, about the world origin, of the joint's world motion subspace (`o × z` for a
    /// revolute joint through `o`, `z` for a prismatic one).
    pub s_v: Vector3<f64>,
}

/// Places the body of one joint: the joint frame is `parent ∘ origin` (`parent` `None`: the
/// world), the joint moves its body by `q` \[rad or m\] about or along the unit `axis` (joint
/// frame).
///
/// The one forward-kinematics step of this crate: both the dynamic-size and the fixed-size
/// chains call it.
///
/// # Real-time
/// Does not allocate, block, or panic.
#[inline]
pub fn joint_frame(
    parent: Option<(&M3, &V3)>,
    origin: &Pose,
    axis: &V3,
    kind: JointKind,
    q: f64,
) -> BodyFrame {
    let (rj, oj) = match parent {
        Some((prot, ppos)) => (prot * origin.rotation, prot * origin.translation + ppos),
        None => (origin.rotation, origin.translation),
    };
    let z_axis = *axis == V3::z();
    let z: V3 = if z_axis {
        rj.column(2).into()
    } else {
        rj * axis
    };
    match kind {
        JointKind::Revolute | JointKind::Continuous => {
            let rot = if z_axis {
                // Fast path for the URDF-usual +z axis: rj · Rz(q) mixes two columns.
                let (sn, cs) = sin_cos(q);
                let (c0, c1) = (rj.column(0), rj.column(1));
                M3::from_columns(&[c0 * cs + c1 * sn, c1 * cs - c0 * sn, z])
            } else {
                rj * rotation_axis_angle(axis, q)
            };
            BodyFrame {
                rot,
                pos: oj,
                s_w: z,
                s_v: oj.cross(&z),
            }
        }
        JointKind::Prismatic => BodyFrame {
            rot: rj,
            pos: oj + z * q,
            s_w: V3::zeros(),
            s_v: z,
        },
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
mod tests {
    use super::*;

    #[test]
    fn rpy_follows_the_urdf_fixed_axis_convention() {
        // Yaw of 90° maps x to y; roll of 90° maps y to z.
        let r = rotation_rpy([0.0, 0.0, core::f64::consts::FRAC_PI_2]);
        assert!((r * Vector3::x() - Vector3::y()).norm() < 1e-15);
        let r = rotation_rpy([core::f64::consts::FRAC_PI_2, 0.0, 0.0]);
        assert!((r * Vector3::y() - Vector3::z()).norm() < 1e-15);
        let a = Vector3::new(1.0, 2.0, 2.0) / 3.0;
        let r = rotation_axis_angle(&a, 0.7);
        assert!((r * a - a).norm() < 1e-15);
        assert!((r.determinant() - 1.0).abs() < 1e-14);
    }

    #[test]
    // The model files' rounded angles, as written there.
    #[allow(clippy::approx_constant)]
    fn rpy_from_rotation_inverts_rotation_rpy() {
        for rpy in [
            [0.1, -0.4, 2.0],
            [-1.5707963267949, 0.0, 3.14159265358979],
            [1.0471975511966, 0.0, 3.14159265358979],
            [0.0, core::f64::consts::FRAC_PI_2, 0.3],
            [0.0, 3.14159265358979, 0.0],
        ] {
            let r = rotation_rpy(rpy);
            let back = rotation_rpy(rpy_from_rotation(&r));
            assert!((r - back).norm() < 1e-12, "{rpy:?}");
        }
    }

    #[test]
    fn fast_sin_cos_matches_libm_to_a_few_ulp() {
        let mut worst: f64 = 0.0;
        for k in -200_000..=200_000 {
            let x = k as f64 * 1.234_567e-4 * (1.0 + libm::sin(k as f64 * 0.37) * 1e-3);
            let (s, c) = sin_cos(x);
            let (s0, c0) = sin_cos_lib(x);
            worst = worst.max((s - s0).abs()).max((c - c0).abs());
        }
        for x in [
            0.0,
            -0.0,
            1e-300,
            1e5,
            -1e5,
            3.0e4,
            core::f64::consts::FRAC_PI_4,
        ] {
            let (s, c) = sin_cos(x);
            let (s0, c0) = sin_cos_lib(x);
            worst = worst.max((s - s0).abs()).max((c - c0).abs());
        }
        assert!(worst < 4.5e-16, "worst error {worst:e}");
        let (s, c) = sin_cos(f64::NAN);
        assert!(s.is_nan() && c.is_nan());
        assert_eq!(sin_cos(2e6), sin_cos_lib(2e6));
    }
}
