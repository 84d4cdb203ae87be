//! Forward kinematics of a serial chain of fixed transforms and revolute z-axis joints, for the
//! end-effector points of the state vector.
//!
//! Joint `j`'s frame is `F_j = F_{j-1} · Rz(q_{j-1}) · Trans(xyz_j) · Rz(yaw) Ry(pitch) Rx(roll)`
//! (the URDF convention, `F_{-1} · Rz(q_{-1})` = the base frame), and the joint turns its child
//! about `F_j`'s local z axis. A point `p` given in the last child frame is at
//! `F_n · Rz(q_n) · p`; its velocity is `Σ_j q̇_j · z_j × (p − o_j)`, with `o_j`, `z_j` the origin
//! and the z axis of `F_j` in the base frame.

use shared_types::MAX_JOINTS;

/// A rigid transform: rotation (row-major) and translation [m].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Rotation matrix, `r[row][col]`.
    pub r: [[f64; 3]; 3],
    /// Translation [m].
    pub p: [f64; 3],
}

impl Transform {
    /// The identity.
    pub const IDENTITY: Transform = Transform {
        r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        p: [0.0; 3],
    };

    /// `Trans(xyz) · Rz(yaw) Ry(pitch) Rx(roll)` with `rpy = [roll, pitch, yaw]` [m, rad].
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        let (sr, cr) = rpy[0].sin_cos();
        let (sp, cp) = rpy[1].sin_cos();
        let (sy, cy) = rpy[2].sin_cos();
        Transform {
            r: [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ],
            p: xyz,
        }
    }

    /// `self · other`.
    pub fn mul(&self, o: &Transform) -> Transform {
        let mut r = [[0.0; 3]; 3];
        let mut p = self.p;
        for (i, (ri, pi)) in r.iter_mut().zip(p.iter_mut()).enumerate() {
            for (j, rij) in ri.iter_mut().enumerate() {
                *rij = (0..3).map(|k| self.r[i][k] * o.r[k][j]).sum();
            }
            *pi += (0..3).map(|k| self.r[i][k] * o.p[k]).sum::<f64>();
        }
        Transform { r, p }
    }

    /// `self · Rz(q)`: rotates the columns x and y.
    fn mul_rz(&self, q: f64) -> Transform {
        let (s, c) = q.sin_cos();
        let mut t = *self;
        for row in t.r.iter_mut() {
            let (x, y) = (row[0], row[1]);
            row[0] = c * x + s * y;
            row[1] = -s * x + c * y;
        }
        t
    }

    /// Applies the transform to a point.
    pub fn apply(&self, v: [f64; 3]) -> [f64; 3] {
        let mut out = self.p;
        for (i, o) in out.iter_mut().enumerate() {
            *o += self.r[i][0] * v[0] + self.r[i][1] * v[1] + self.r[i][2] * v[2];
        }
        out
    }
}

/// A serial chain of up to [`MAX_JOINTS`] revolute z-axis joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainModel {
    n: usize,
    joints: [Transform; MAX_JOINTS],
}

/// The workspace of [`ChainModel::calc`]: joint frames of the last evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainData {
    origin: [[f64; 3]; MAX_JOINTS],
    axis: [[f64; 3]; MAX_JOINTS],
    tip: Transform,
}

impl ChainModel {
    /// A chain from each joint's fixed transform (parent frame to joint frame); `None` for more
    /// than [`MAX_JOINTS`] joints.
    pub fn new(joints: &[Transform]) -> Option<Self> {
        if joints.len() > MAX_JOINTS {
            return None;
        }
        let mut j = [Transform::IDENTITY; MAX_JOINTS];
        j[..joints.len()].copy_from_slice(joints);
        Some(Self {
            n: joints.len(),
            joints: j,
        })
    }

    /// Number of joints.
    pub fn joints(&self) -> usize {
        self.n
    }

    /// A workspace for [`ChainModel::calc`].
    pub fn create_data(&self) -> ChainData {
        ChainData {
            origin: [[0.0; 3]; MAX_JOINTS],
            axis: [[0.0; 3]; MAX_JOINTS],
            tip: Transform::IDENTITY,
        }
    }

    /// Evaluates the joint frames at `q` (missing entries count as 0).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn calc(&self, data: &mut ChainData, q: &[f64]) {
        let mut t = Transform::IDENTITY;
        for (j, ((fixed, o), z)) in self
            .joints
            .iter()
            .zip(data.origin.iter_mut())
            .zip(data.axis.iter_mut())
            .take(self.n)
            .enumerate()
        {
            t = t.mul(fixed);
            *o = t.p;
            *z = [t.r[0][2], t.r[1][2], t.r[2][2]];
            t = t.mul_rz(q.get(j).copied().unwrap_or(0.0));
        }
        data.tip = t;
    }

    /// The base-frame position [m] of point `p` (given in the last child frame) after `calc`.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn point(&self, data: &ChainData, p: [f64; 3]) -> [f64; 3] {
        data.tip.apply(p)
    }

    /// The base-frame velocity [m/s] of the point at base-frame position `pos` for joint
    /// velocities `qd`, after `calc`.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn point_velocity(&self, data: &ChainData, pos: [f64; 3], qd: &[f64]) -> [f64; 3] {
        let mut v = [0.0; 3];
        for ((o, z), w) in data
            .origin
            .iter()
            .zip(data.axis.iter())
            .zip(qd)
            .take(self.n)
        {
            let d = [pos[0] - o[0], pos[1] - o[1], pos[2] - o[2]];
            v[0] += w * (z[1] * d[2] - z[2] * d[1]);
            v[1] += w * (z[2] * d[0] - z[0] * d[2]);
            v[2] += w * (z[0] * d[1] - z[1] * d[0]);
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::{FRAC_PI_2, FRAC_PI_3, PI};

    /// The j2n6s300 chain of `tests/data/models/jaco2.toml` (kinova-ros URDF origins).
    fn jaco() -> ChainModel {
        let j = [
            ([0.0, 0.0, 0.15675], [0.0, PI, 0.0]),
            ([0.0, 0.0016, -0.11875], [-FRAC_PI_2, 0.0, PI]),
            ([0.0, -0.41, 0.0], [0.0, PI, 0.0]),
            ([0.0, 0.2073, -0.0114], [-FRAC_PI_2, 0.0, PI]),
            ([0.0, -0.03703, -0.06414], [FRAC_PI_3, 0.0, PI]),
            ([0.0, -0.03703, -0.06414], [FRAC_PI_3, 0.0, PI]),
        ]
        .map(|(x, r)| Transform::from_xyz_rpy(x, r));
        ChainModel::new(&j).unwrap()
    }
    const EE: [f64; 3] = [0.0, 0.0, -0.16];

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    #[test]
    fn jaco_end_effector_matches_the_reference_poses() {
        // Reference values: shared/models/README.md section 5 (6 decimals, so 1e-6 m tolerance).
        let cases = [
            ([PI; 6], [0.0, 0.259456, 0.876941]),
            (
                [PI, FRAC_PI_2, PI, PI, 0.0, FRAC_PI_2],
                [-0.905579, 0.083862, 0.2755],
            ),
            (
                [0.3, 2.2, 1.2, -0.8, 1.9, 0.4],
                [-0.049096, 0.018897, 0.463570],
            ),
        ];
        let m = jaco();
        let mut d = m.create_data();
        for (q, want) in cases {
            m.calc(&mut d, &q);
            let got = m.point(&d, EE);
            assert!(close(got, want, 1.5e-6), "q {q:?}: {got:?} vs {want:?}");
        }
    }

    #[test]
    fn point_velocity_matches_finite_differences() {
        let m = jaco();
        let mut d = m.create_data();
        let q = [0.3, 2.2, 1.2, -0.8, 1.9, 0.4];
        let qd = [0.1, -0.2, 0.3, 0.4, -0.5, 0.6];
        m.calc(&mut d, &q);
        let p = m.point(&d, EE);
        let v = m.point_velocity(&d, p, &qd);
        let h = 1e-6;
        let qp: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a + h * b).collect();
        let qm: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a - h * b).collect();
        m.calc(&mut d, &qp);
        let pp = m.point(&d, EE);
        m.calc(&mut d, &qm);
        let pm = m.point(&d, EE);
        let fd = [0, 1, 2].map(|i| (pp[i] - pm[i]) / (2.0 * h));
        assert!(close(v, fd, 1e-8), "{v:?} vs {fd:?}");
    }
}
