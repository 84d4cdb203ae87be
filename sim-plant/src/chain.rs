//! Rigid-body algorithms on a [`ChainModel`]: forward kinematics, frame Jacobians, RNEA, CRBA and
//! forward dynamics by a Cholesky solve of the mass matrix.
//!
//! Everything is computed in the root ("world") frame, with spatial vectors taken about the world
//! origin. In that form a joint's motion subspace is `S = (z, o × z)` for a revolute joint with
//! unit axis `z` through the point `o`, `(0, z)` for a prismatic one; body velocities add along the
//! tree (`V_i = V_parent + S_i q̇_i`) and composite inertias are plain sums, so no spatial
//! transforms are needed. A body's inertia about the world origin is kept as (mass `m`, first
//! moment `h = m c`, rotational inertia `J_O`); its momentum for a velocity `(ω, v)` is
//! `(J_O ω + h × v, m v + ω × h)`.
//!
//! All per-step work happens in the preallocated [`ChainData`]; nothing allocates after
//! [`ChainData::new`].

use nalgebra::{Matrix3, Vector3};

use crate::error::{SimError, check_len, check_vec};
use crate::model::{ChainModel, JointKind, Pose, rotation_axis_angle};

type V3 = Vector3<f64>;
type M3 = Matrix3<f64>;

/// Workspace of the rigid-body algorithms for one [`ChainModel`] (the "Data" of the Model/Data split).
#[derive(Debug, Clone)]
pub struct ChainData {
    n: usize,
    /// World rotation of each body frame.
    rot: Vec<M3>,
    /// World position of each body frame origin \[m\].
    pos: Vec<V3>,
    /// Angular part of each joint's world motion subspace.
    s_w: Vec<V3>,
    /// Linear part (about the world origin) of each joint's motion subspace.
    s_v: Vec<V3>,
    /// First moment `m c` of each body about the world origin [kg·m].
    h: Vec<V3>,
    /// Rotational inertia of each body about the world origin [kg·m²].
    jo: Vec<M3>,
    mc: Vec<f64>,
    hc: Vec<V3>,
    jc: Vec<M3>,
    vel_w: Vec<V3>,
    vel_v: Vec<V3>,
    acc_w: Vec<V3>,
    acc_v: Vec<V3>,
    f_n: Vec<V3>,
    f_f: Vec<V3>,
    /// Joint-space mass matrix, row-major n × n.
    mass: Vec<f64>,
    /// Its Cholesky factor (lower, row-major).
    chol: Vec<f64>,
    /// Bias torques `C(q, q̇) q̇ + g(q)`.
    bias: Vec<f64>,
    /// Zero vector of length n.
    zeros: Vec<f64>,
}

impl ChainData {
    /// Allocates the workspace for `model`.
    pub fn new(model: &ChainModel) -> Self {
        let n = model.nq();
        Self {
            n,
            rot: vec![M3::identity(); n],
            pos: vec![V3::zeros(); n],
            s_w: vec![V3::zeros(); n],
            s_v: vec![V3::zeros(); n],
            h: vec![V3::zeros(); n],
            jo: vec![M3::zeros(); n],
            mc: vec![0.0; n],
            hc: vec![V3::zeros(); n],
            jc: vec![M3::zeros(); n],
            vel_w: vec![V3::zeros(); n],
            vel_v: vec![V3::zeros(); n],
            acc_w: vec![V3::zeros(); n],
            acc_v: vec![V3::zeros(); n],
            f_n: vec![V3::zeros(); n],
            f_f: vec![V3::zeros(); n],
            mass: vec![0.0; n * n],
            chol: vec![0.0; n * n],
            bias: vec![0.0; n],
            zeros: vec![0.0; n],
        }
    }

    /// The mass matrix of the last [`ChainModel::crba`] or forward-dynamics call (row-major).
    pub fn mass_matrix(&self) -> &[f64] {
        &self.mass
    }

    /// World pose of body `i` after the last forward-kinematics pass.
    pub fn body_pose(&self, i: usize) -> Option<Pose> {
        Some(Pose {
            rotation: *self.rot.get(i)?,
            translation: *self.pos.get(i)?,
        })
    }
}

#[inline]
fn momentum(m: f64, h: &V3, j: &M3, w: &V3, v: &V3) -> (V3, V3) {
    (j * w + h.cross(v), v * m + w.cross(h))
}

impl ChainModel {
    /// Creates the workspace for this model.
    pub fn create_data(&self) -> ChainData {
        ChainData::new(self)
    }

    /// Checks that `data` was made for this model.
    pub(crate) fn check_data(&self, data: &ChainData) -> Result<(), SimError> {
        if data.n != self.nq() {
            return Err(SimError::DimensionMismatch {
                what: "ChainData (made for another model)",
                expected: self.nq(),
                got: data.n,
            });
        }
        Ok(())
    }

    /// Forward kinematics: world poses of all bodies, joint motion subspaces and body inertias
    /// about the world origin, at `q`.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn forward_kinematics(&self, data: &mut ChainData, q: &[f64]) -> Result<(), SimError> {
        self.check_data(data)?;
        check_vec("q", q, self.nq())?;
        self.fk_checked(data, q);
        Ok(())
    }

    /// Forward kinematics once `data` and `q` have been validated.
    fn fk_checked(&self, data: &mut ChainData, q: &[f64]) {
        for (i, j) in self.joints.iter().enumerate() {
            let (rp, pp) = match j.parent {
                Some(p) => (data.rot[p], data.pos[p]),
                None => (M3::identity(), V3::zeros()),
            };
            let rj = rp * j.origin.rotation;
            let oj = rp * j.origin.translation + pp;
            let z = if j.axis == V3::z() {
                rj.column(2).into()
            } else {
                rj * j.axis
            };
            match j.kind {
                JointKind::Revolute | JointKind::Continuous => {
                    data.rot[i] = if j.axis == V3::z() {
                        // Fast path for the URDF-usual +z axis: rj · Rz(q) mixes two columns.
                        let (sn, cs) = q[i].sin_cos();
                        let (c0, c1) = (rj.column(0), rj.column(1));
                        M3::from_columns(&[
                            c0 * cs + c1 * sn,
                            c1 * cs - c0 * sn,
                            rj.column(2).into(),
                        ])
                    } else {
                        rj * rotation_axis_angle(&j.axis, q[i])
                    };
                    data.pos[i] = oj;
                    data.s_w[i] = z;
                    data.s_v[i] = oj.cross(&z);
                }
                JointKind::Prismatic => {
                    data.rot[i] = rj;
                    data.pos[i] = oj + z * q[i];
                    data.s_w[i] = V3::zeros();
                    data.s_v[i] = z;
                }
            }
            let b = &j.inertial;
            let r = data.rot[i];
            let c = data.pos[i] + r * b.com;
            let bi = &b.inertia;
            let ic = if bi[(0, 1)] == 0.0 && bi[(0, 2)] == 0.0 && bi[(1, 2)] == 0.0 {
                // Principal axes along the body axes (the URDF-usual case): Σ_k I_k r_k r_kᵀ,
                // six unique entries.
                let d = [bi[(0, 0)], bi[(1, 1)], bi[(2, 2)]];
                let e = |a: usize, b: usize| {
                    d[0] * r[(a, 0)] * r[(b, 0)]
                        + d[1] * r[(a, 1)] * r[(b, 1)]
                        + d[2] * r[(a, 2)] * r[(b, 2)]
                };
                let (xx, yy, zz, xy, xz, yz) =
                    (e(0, 0), e(1, 1), e(2, 2), e(0, 1), e(0, 2), e(1, 2));
                M3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz)
            } else {
                r * bi * r.transpose()
            };
            // Parallel axis to the world origin: J_O = I_c + m (|c|² 1 − c cᵀ).
            let m = b.mass;
            let (mx, my, mz) = (m * c.x, m * c.y, m * c.z);
            let (pxy, pxz, pyz) = (-mx * c.y, -mx * c.z, -my * c.z);
            let (pxx, pyy, pzz) = (
                my * c.y + mz * c.z,
                mx * c.x + mz * c.z,
                mx * c.x + my * c.y,
            );
            data.h[i] = V3::new(mx, my, mz);
            data.jo[i] = ic + M3::new(pxx, pxy, pxz, pxy, pyy, pyz, pxz, pyz, pzz);
        }
    }

    /// World pose of frame `frame` (an index into `self.frames`) after [`Self::forward_kinematics`].
    pub fn frame_pose(&self, data: &ChainData, frame: usize) -> Result<Pose, SimError> {
        let f = self.frames.get(frame).ok_or(SimError::DimensionMismatch {
            what: "frame index",
            expected: self.frames.len(),
            got: frame,
        })?;
        Ok(match f.body {
            Some(b) => Pose {
                rotation: data.rot[b],
                translation: data.pos[b],
            }
            .compose(&f.placement),
            None => f.placement,
        })
    }

    /// Frame Jacobian `J(q)` (6 × n, row-major) of frame `frame` after forward kinematics: rows
    /// 0–2 map `q̇` to the linear velocity of the frame origin, rows 3–5 to the angular velocity,
    /// both in world axes.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn frame_jacobian(
        &self,
        data: &ChainData,
        frame: usize,
        jac: &mut [f64],
    ) -> Result<(), SimError> {
        let n = self.nq();
        check_len("jacobian", jac, 6 * n)?;
        jac.fill(0.0);
        let p = self.frame_pose(data, frame)?.translation;
        let mut body = self.frames[frame].body;
        while let Some(b) = body {
            // Velocity of the point p: v_O + ω × p.
            let lin = data.s_v[b] + data.s_w[b].cross(&p);
            for r in 0..3 {
                jac[r * n + b] = lin[r];
                jac[(r + 3) * n + b] = data.s_w[b][r];
            }
            body = self.joints[b].parent;
        }
        Ok(())
    }

    /// Recursive Newton–Euler inverse dynamics after forward kinematics:
    /// `tau = M(q) q̈ + C(q, q̇) q̇ + g(q)` (rigid bodies only: no friction, no armature).
    fn rnea_after_fk(&self, data: &mut ChainData, qd: &[f64], qdd: &[f64], tau: &mut [f64]) {
        let n = self.nq();
        let a0 = -self.gravity;
        for i in 0..n {
            let j = &self.joints[i];
            let (vw, vv, aw, av) = match j.parent {
                Some(p) => (data.vel_w[p], data.vel_v[p], data.acc_w[p], data.acc_v[p]),
                None => (V3::zeros(), V3::zeros(), V3::zeros(), a0),
            };
            let (sw, sv) = (data.s_w[i], data.s_v[i]);
            let (jw, jv) = (sw * qd[i], sv * qd[i]);
            let (wi, vi) = (vw + jw, vv + jv);
            // Ṡ q̇ = V_i × (S q̇).
            let cw = wi.cross(&jw);
            let cv = wi.cross(&jv) + vi.cross(&jw);
            let (ai_w, ai_v) = (aw + sw * qdd[i] + cw, av + sv * qdd[i] + cv);
            let m = j.inertial.mass;
            let (hh, jo) = (&data.h[i], &data.jo[i]);
            let (ia_n, ia_f) = momentum(m, hh, jo, &ai_w, &ai_v);
            let (pl, pp) = momentum(m, hh, jo, &wi, &vi);
            data.f_n[i] = ia_n + wi.cross(&pl) + vi.cross(&pp);
            data.f_f[i] = ia_f + wi.cross(&pp);
            data.vel_w[i] = wi;
            data.vel_v[i] = vi;
            data.acc_w[i] = ai_w;
            data.acc_v[i] = ai_v;
        }
        for i in (0..n).rev() {
            tau[i] = data.s_w[i].dot(&data.f_n[i]) + data.s_v[i].dot(&data.f_f[i]);
            if let Some(p) = self.joints[i].parent {
                let (fnn, ff) = (data.f_n[i], data.f_f[i]);
                data.f_n[p] += fnn;
                data.f_f[p] += ff;
            }
        }
    }

    /// Inverse dynamics (RNEA): `tau = M(q) q̈ + C(q, q̇) q̇ + g(q)` of the rigid bodies.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn rnea(
        &self,
        data: &mut ChainData,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        tau: &mut [f64],
    ) -> Result<(), SimError> {
        let n = self.nq();
        check_vec("qd", qd, n)?;
        check_vec("qdd", qdd, n)?;
        check_len("tau", tau, n)?;
        self.forward_kinematics(data, q)?;
        self.rnea_after_fk(data, qd, qdd, tau);
        Ok(())
    }

    /// Generalised gravity torque `g(q)`: the torque that holds the chain still at `q` [N·m].
    pub fn gravity_torque(
        &self,
        data: &mut ChainData,
        q: &[f64],
        g: &mut [f64],
    ) -> Result<(), SimError> {
        let n = self.nq();
        check_len("gravity", g, n)?;
        self.forward_kinematics(data, q)?;
        let zeros = std::mem::take(&mut data.zeros);
        self.rnea_after_fk(data, &zeros, &zeros, g);
        data.zeros = zeros;
        Ok(())
    }

    /// Composite-rigid-body mass matrix after forward kinematics, into `data.mass`.
    fn crba_after_fk(&self, data: &mut ChainData, armature: bool) {
        let n = self.nq();
        for i in 0..n {
            data.mc[i] = self.joints[i].inertial.mass;
            data.hc[i] = data.h[i];
            data.jc[i] = data.jo[i];
        }
        for i in (0..n).rev() {
            if let Some(p) = self.joints[i].parent {
                let (m, h, j) = (data.mc[i], data.hc[i], data.jc[i]);
                data.mc[p] += m;
                data.hc[p] += h;
                data.jc[p] += j;
            }
        }
        data.mass.fill(0.0);
        for i in 0..n {
            let (fl, fp) = momentum(
                data.mc[i],
                &data.hc[i],
                &data.jc[i],
                &data.s_w[i],
                &data.s_v[i],
            );
            let mut k = Some(i);
            while let Some(j) = k {
                let mij = data.s_w[j].dot(&fl) + data.s_v[j].dot(&fp);
                data.mass[i * n + j] = mij;
                data.mass[j * n + i] = mij;
                k = self.joints[j].parent;
            }
            if armature {
                data.mass[i * n + i] += self.joints[i].armature;
            }
        }
    }

    /// Joint-space mass matrix `M(q)` (row-major n × n) by the composite-rigid-body algorithm;
    /// with `armature` the joints' reflected rotor inertias are added to the diagonal.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn crba(
        &self,
        data: &mut ChainData,
        q: &[f64],
        armature: bool,
        mass: &mut [f64],
    ) -> Result<(), SimError> {
        let n = self.nq();
        check_len("mass_matrix", mass, n * n)?;
        self.forward_kinematics(data, q)?;
        self.crba_after_fk(data, armature);
        mass.copy_from_slice(&data.mass);
        Ok(())
    }

    /// Forward dynamics `q̈ = M(q)⁻¹ (tau − C(q, q̇) q̇ − g(q))` by RNEA, CRBA and a Cholesky solve;
    /// `tau` is the total joint torque (friction already included by the caller).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn forward_dynamics(
        &self,
        data: &mut ChainData,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        armature: bool,
        qdd: &mut [f64],
    ) -> Result<(), SimError> {
        let n = self.nq();
        self.check_data(data)?;
        check_vec("q", q, n)?;
        check_vec("qd", qd, n)?;
        check_vec("tau", tau, n)?;
        check_len("qdd", qdd, n)?;
        self.forward_dynamics_checked(data, q, qd, tau, armature, qdd)
    }

    /// Forward dynamics once every argument has been validated (lengths and finiteness).
    pub(crate) fn forward_dynamics_checked(
        &self,
        data: &mut ChainData,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        armature: bool,
        qdd: &mut [f64],
    ) -> Result<(), SimError> {
        let n = self.nq();
        self.fk_checked(data, q);
        let zeros = std::mem::take(&mut data.zeros);
        let mut bias = std::mem::take(&mut data.bias);
        self.rnea_after_fk(data, qd, &zeros, &mut bias);
        data.zeros = zeros;
        self.crba_after_fk(data, armature);
        for i in 0..n {
            qdd[i] = tau[i] - bias[i];
        }
        data.bias = bias;
        solve_spd(&data.mass, &mut data.chol, n, qdd)?;
        Ok(())
    }

    /// Kinetic and potential energy at `(q, q̇)` \[J\]; potential is `−Σ m g·c` (zero at the root
    /// origin). With `armature`, the rotor energy `½ Σ I_a q̇²` is included in the kinetic part.
    pub fn energy(
        &self,
        data: &mut ChainData,
        q: &[f64],
        qd: &[f64],
        armature: bool,
    ) -> Result<(f64, f64), SimError> {
        let n = self.nq();
        check_vec("qd", qd, n)?;
        self.forward_kinematics(data, q)?;
        let mut kinetic = 0.0;
        let mut potential = 0.0;
        for (i, &qdi) in qd.iter().enumerate() {
            let (vw, vv) = match self.joints[i].parent {
                Some(p) => (data.vel_w[p], data.vel_v[p]),
                None => (V3::zeros(), V3::zeros()),
            };
            let wi = vw + data.s_w[i] * qdi;
            let vi = vv + data.s_v[i] * qdi;
            data.vel_w[i] = wi;
            data.vel_v[i] = vi;
            let m = self.joints[i].inertial.mass;
            let (l, p) = momentum(m, &data.h[i], &data.jo[i], &wi, &vi);
            kinetic += 0.5 * (wi.dot(&l) + vi.dot(&p));
            potential -= self.gravity.dot(&data.h[i]);
            if armature {
                kinetic += 0.5 * self.joints[i].armature * qdi * qdi;
            }
        }
        Ok((kinetic, potential))
    }
}

/// Cholesky factorisation `A = L Lᵀ` of a symmetric row-major n × n matrix into the lower
/// triangle of `l` (the strict upper triangle of `l` is left as it was).
///
/// # Real-time
/// Does not allocate, block, or panic.
pub fn cholesky_in_place(a: &[f64], l: &mut [f64], n: usize) -> Result<(), SimError> {
    check_len("cholesky input", a, n * n)?;
    check_len("cholesky factor", l, n * n)?;
    for j in 0..n {
        // Rows 0..=j of L are final; split so row j can be read while rows below are written.
        let (done, rest) = l.split_at_mut((j + 1) * n);
        let row_j = &mut done[j * n..(j + 1) * n];
        let d = a[j * n + j] - dot(&row_j[..j], &row_j[..j]);
        if !(d > 0.0 && d.is_finite()) {
            return Err(SimError::NotPositiveDefinite { pivot: j });
        }
        let d = d.sqrt();
        row_j[j] = d;
        let inv = 1.0 / d;
        let row_j = &row_j[..j];
        for (r, row_i) in rest.chunks_exact_mut(n).enumerate() {
            let i = j + 1 + r;
            row_i[j] = (a[i * n + j] - dot(&row_i[..j], row_j)) * inv;
        }
    }
    Ok(())
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves `L Lᵀ x = b` in place (`b` becomes `x`) with the factor of [`cholesky_in_place`].
///
/// # Real-time
/// Does not allocate, block, or panic.
pub fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) -> Result<(), SimError> {
    check_len("cholesky factor", l, n * n)?;
    check_len("right-hand side", b, n)?;
    for (i, row) in l.chunks_exact(n).enumerate() {
        let s = b[i] - dot(&row[..i], &b[..i]);
        b[i] = s / row[i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    Ok(())
}

/// Solves `A x = b` in place for a symmetric positive-definite row-major `A` (n × n), using
/// `scratch` (n × n) for the factor; sizes up to 8 use a fixed-size, fully unrolled path.
///
/// # Real-time
/// Does not allocate, block, or panic.
pub fn solve_spd(a: &[f64], scratch: &mut [f64], n: usize, b: &mut [f64]) -> Result<(), SimError> {
    check_len("matrix", a, n * n)?;
    check_len("right-hand side", b, n)?;
    match n {
        1 => solve_spd_fixed::<1>(a, b),
        2 => solve_spd_fixed::<2>(a, b),
        3 => solve_spd_fixed::<3>(a, b),
        4 => solve_spd_fixed::<4>(a, b),
        5 => solve_spd_fixed::<5>(a, b),
        6 => solve_spd_fixed::<6>(a, b),
        7 => solve_spd_fixed::<7>(a, b),
        8 => solve_spd_fixed::<8>(a, b),
        _ => {
            cholesky_in_place(a, scratch, n)?;
            cholesky_solve(scratch, n, b)
        }
    }
}

// Index loops over the fixed-size factor read as the textbook algorithm and unroll fully.
#[allow(clippy::needless_range_loop)]
fn solve_spd_fixed<const N: usize>(a: &[f64], b: &mut [f64]) -> Result<(), SimError> {
    // A = L D Lᵀ with unit lower L: no square roots on the (latency-bound) critical path.
    let mut l = [[0.0f64; N]; N];
    for (i, row) in l.iter_mut().enumerate() {
        row.copy_from_slice(&a[i * N..(i + 1) * N]);
    }
    let mut d = [0.0f64; N];
    let mut inv = [0.0f64; N];
    for j in 0..N {
        // w_k = l_jk d_k, reused by every row below.
        let mut w = [0.0f64; N];
        let mut dj = l[j][j];
        for k in 0..j {
            w[k] = l[j][k] * d[k];
            dj -= l[j][k] * w[k];
        }
        if !(dj > 0.0 && dj.is_finite()) {
            return Err(SimError::NotPositiveDefinite { pivot: j });
        }
        d[j] = dj;
        inv[j] = 1.0 / dj;
        for i in (j + 1)..N {
            let mut s = l[i][j];
            for k in 0..j {
                s -= l[i][k] * w[k];
            }
            l[i][j] = s * inv[j];
        }
    }
    let mut x = [0.0f64; N];
    x.copy_from_slice(&b[..N]);
    for i in 0..N {
        let mut s = x[i];
        for k in 0..i {
            s -= l[i][k] * x[k];
        }
        x[i] = s;
    }
    for i in 0..N {
        x[i] *= inv[i];
    }
    for i in (0..N).rev() {
        let mut s = x[i];
        for k in (i + 1)..N {
            s -= l[k][i] * x[k];
        }
        x[i] = s;
    }
    b[..N].copy_from_slice(&x);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_and_dynamic_spd_solves_agree() {
        for n in 1..=10 {
            // A = B Bᵀ + n I is symmetric positive definite.
            let b: Vec<f64> = (0..n * n)
                .map(|k| ((k * 7 + 3) % 11) as f64 / 11.0 - 0.5)
                .collect();
            let mut a = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    a[i * n + j] = (0..n).map(|k| b[i * n + k] * b[j * n + k]).sum::<f64>()
                        + if i == j { n as f64 } else { 0.0 };
                }
            }
            let rhs: Vec<f64> = (0..n).map(|i| i as f64 - 1.5).collect();
            let mut x = rhs.clone();
            let mut scratch = vec![0.0; n * n];
            solve_spd(&a, &mut scratch, n, &mut x).unwrap();
            let mut y = rhs.clone();
            cholesky_in_place(&a, &mut scratch, n).unwrap();
            cholesky_solve(&scratch, n, &mut y).unwrap();
            for i in 0..n {
                let ax: f64 = (0..n).map(|j| a[i * n + j] * x[j]).sum();
                assert!((ax - rhs[i]).abs() < 1e-12, "n = {n}");
                assert!((x[i] - y[i]).abs() < 1e-12, "n = {n}");
            }
        }
    }

    #[test]
    fn solve_reports_an_indefinite_matrix() {
        let a = [1.0, 2.0, 2.0, 1.0];
        let mut b = [1.0, 1.0];
        let mut s = [0.0; 4];
        assert!(matches!(
            solve_spd(&a, &mut s, 2, &mut b),
            Err(SimError::NotPositiveDefinite { pivot: 1 })
        ));
    }
}
