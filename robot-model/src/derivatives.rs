//! Analytic derivatives of the inverse dynamics (RNEA) w.r.t. `q` and `q̇`.
//!
//! # Maths
//! World-frame spatial vectors about the origin, as in [`crate::chain`]: body velocities
//! `v_i = Σ_{j⪯i} S_j q̇_j`, accelerations `a_i = a_0 + Σ_{j⪯i} (S_j q̈_j + v_j × S_j q̇_j)`
//! (`a_0 = −g`), body forces `f_i = I_i a_i + v_i ×* I_i v_i`, subtree forces `F_i = Σ_{l⪰i} f_l`
//! and `τ_i = S_iᵀ F_i`. Turning joint `k` moves its subtree rigidly with the twist `S_k`, so
//! every world quantity of the subtree changes by `S_k ×` (motions), `S_k ×*` (forces) or
//! `S_k ×* I − I S_k ×` (inertias), except for the parts inherited from the parent `λ(k)`, which
//! stay put. With `ψ_k = S_k × v_λ(k)` and `α_k = S_k × a_λ(k) − ψ_k × v_λ(k)`, the composite
//! inertia `I^c_i = Σ_{l⪰i} I_l` and `B^c_i = Σ_{l⪰i} (I_l (v_l×) − (· ×* I_l v_l) − (v_l×*) I_l)`,
//! this gives (the derivation of Carpentier & Mansard 2018 in world axes):
//!
//! - `k ⪯ i`: `∂τ_i/∂q_k = S_iᵀ (B^c_i ψ_k − I^c_i α_k)`, `∂τ_i/∂q̇_k = −S_iᵀ (B^c_i S_k + 2 I^c_i ψ_k)`;
//! - `k ≻ i`: `∂τ_i/∂q_k = S_iᵀ (S_k ×* F_k + B^c_k ψ_k − I^c_k α_k)`,
//!   `∂τ_i/∂q̇_k = −S_iᵀ (B^c_k S_k + 2 I^c_k ψ_k)`;
//! - zero when neither joint is an ancestor of the other.
//!
//! The workspace lives in [`ChainData`]; nothing allocates per call.

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use crate::chain::{ChainData, body_newton_euler};
use crate::error::{ModelError, check_len, check_vec};
use crate::model::ChainModel;

type V3 = Vector3<f64>;
type M3 = Matrix3<f64>;
type V6 = Vector6<f64>;
type M6 = Matrix6<f64>;

#[inline]
fn six(a: &V3, b: &V3) -> V6 {
    V6::new(a.x, a.y, a.z, b.x, b.y, b.z)
}

#[inline]
fn top(m: &V6) -> V3 {
    V3::new(m[0], m[1], m[2])
}

#[inline]
fn bottom(m: &V6) -> V3 {
    V3::new(m[3], m[4], m[5])
}

/// Motion cross product `a × b` of `(ω, v)` twists.
#[inline]
fn cross_motion(a: &V6, b: &V6) -> V6 {
    let (aw, av, bw, bv) = (top(a), bottom(a), top(b), bottom(b));
    six(&aw.cross(&bw), &(aw.cross(&bv) + av.cross(&bw)))
}

/// Force cross product `m ×* f` of a twist and a `(moment, force)` wrench.
#[inline]
fn cross_force(m: &V6, f: &V6) -> V6 {
    let (mw, mv, fnn, ff) = (top(m), bottom(m), top(f), bottom(f));
    six(&(mw.cross(&fnn) + mv.cross(&ff)), &mw.cross(&ff))
}

fn blocks(a: &M3, b: &M3, c: &M3, d: &M3) -> M6 {
    let mut m = M6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(a);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(b);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(c);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(d);
    m
}

/// `B = I (v×) − X(I v) − (v×*) I`, where `X(h) ψ = ψ ×* h`; as `(v×*) = −(v×)ᵀ` and `I` is
/// symmetric, `B = P + Pᵀ − X(I v)` with `P = I (v×)`.
fn b_matrix(inertia: &M6, v: &V6) -> M6 {
    let (w, lv) = (top(v).cross_matrix(), bottom(v).cross_matrix());
    let z = M3::zeros();
    let p = inertia * blocks(&w, &z, &lv, &w);
    let h = inertia * v;
    let (hn, hf) = (top(&h).cross_matrix(), bottom(&h).cross_matrix());
    let x = blocks(&(-hn), &(-hf), &(-hf), &z);
    p + p.transpose() - x
}

impl ChainModel {
    /// Inverse dynamics `τ = RNEA(q, q̇, q̈)` and its partial derivatives `∂τ/∂q`, `∂τ/∂q̇`
    /// (row-major n × n, entry `[i n + k] = ∂τ_i/∂x_k`) of the rigid bodies (no friction, no
    /// armature; `∂τ/∂q̈` is the mass matrix). Maths in the module documentation.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    #[allow(clippy::too_many_arguments)]
    pub fn rnea_derivatives(
        &self,
        data: &mut ChainData,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        tau: &mut [f64],
        dtau_dq: &mut [f64],
        dtau_dqd: &mut [f64],
    ) -> Result<(), ModelError> {
        let n = self.nq();
        self.check_data(data)?;
        check_vec("q", q, n)?;
        check_vec("qd", qd, n)?;
        check_vec("qdd", qdd, n)?;
        check_len("tau", tau, n)?;
        check_len("dtau_dq", dtau_dq, n * n)?;
        check_len("dtau_dqd", dtau_dqd, n * n)?;
        self.rnea_derivatives_checked(data, true, q, qd, qdd, tau, dtau_dq, dtau_dqd);
        Ok(())
    }

    /// [`Self::rnea_derivatives`] once the arguments are validated (as it does); `fk: false`
    /// reuses the kinematics already in `data` (the caller evaluated this `q` last).
    #[allow(clippy::too_many_arguments)]
    pub fn rnea_derivatives_checked(
        &self,
        data: &mut ChainData,
        fk: bool,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        tau: &mut [f64],
        dtau_dq: &mut [f64],
        dtau_dqd: &mut [f64],
    ) {
        let n = self.nq();
        if fk {
            self.fk_checked(data, q);
        }
        let a0 = -self.gravity;
        // At rest every B vanishes (it is linear in the body twists): the gravity derivative.
        let moving = qd.iter().any(|v| *v != 0.0);
        let d = &mut data.deriv;
        for (i, ((j, &qdi), &qddi)) in self.joints.iter().zip(qd).zip(qdd).enumerate() {
            let (head, tail) = data.bodies.split_at_mut(i);
            let parent = j.parent.and_then(|p| head.get(p));
            let b = &mut tail[0];
            body_newton_euler(j.inertial.mass, parent, &a0, qdi, Some(qddi), b);
            let m = j.inertial.mass;
            let hx = b.h.cross_matrix();
            let inertia = blocks(&b.jo, &hx, &(-hx), &(M3::identity() * m));
            d.bc[i] = if moving {
                b_matrix(&inertia, &six(&b.vel_w, &b.vel_v))
            } else {
                M6::zeros()
            };
            d.ic[i] = inertia;
            d.s[i] = six(&b.s_w, &b.s_v);
        }
        // Backward sweep: subtree forces, composite I and B.
        for i in (0..n).rev() {
            let (head, tail) = data.bodies.split_at_mut(i);
            let b = &tail[0];
            tau[i] = b.s_w.dot(&b.f_n) + b.s_v.dot(&b.f_f);
            if let Some(p) = self.joints[i].parent {
                if let Some(pb) = head.get_mut(p) {
                    pb.f_n += b.f_n;
                    pb.f_f += b.f_f;
                }
                let (ic, bc) = (d.ic[i], d.bc[i]);
                d.ic[p] += ic;
                d.bc[p] += bc;
            }
        }
        for (k, j) in self.joints.iter().enumerate() {
            let (vl, al) = match j.parent.and_then(|p| data.bodies.get(p)) {
                Some(p) => (six(&p.vel_w, &p.vel_v), six(&p.acc_w, &p.acc_v)),
                None => (V6::zeros(), six(&V3::zeros(), &a0)),
            };
            let b = &data.bodies[k];
            let s = d.s[k];
            let psi = cross_motion(&s, &vl);
            let alpha = cross_motion(&s, &al) - cross_motion(&psi, &vl);
            let f = six(&b.f_n, &b.f_f);
            let (ic, bc) = (&d.ic[k], &d.bc[k]);
            d.phi[k] = cross_force(&s, &f) + bc * psi - ic * alpha;
            d.theta[k] = -(bc * s) - 2.0 * (ic * psi);
            d.u[k] = ic * s;
            d.w[k] = bc.tr_mul(&s);
            d.psi[k] = psi;
            d.alpha[k] = alpha;
        }
        dtau_dq.fill(0.0);
        dtau_dqd.fill(0.0);
        for i in 0..n {
            let mut k = Some(i);
            while let Some(kk) = k {
                let (ui, wi) = (&d.u[i], &d.w[i]);
                dtau_dq[i * n + kk] = wi.dot(&d.psi[kk]) - ui.dot(&d.alpha[kk]);
                dtau_dqd[i * n + kk] = -wi.dot(&d.s[kk]) - 2.0 * ui.dot(&d.psi[kk]);
                if kk != i {
                    // Joint i is a strict descendant of kk.
                    dtau_dq[kk * n + i] = d.s[kk].dot(&d.phi[i]);
                    dtau_dqd[kk * n + i] = d.s[kk].dot(&d.theta[i]);
                }
                k = self.joints[kk].parent;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const Q: [f64; 6] = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];
    const QD: [f64; 6] = [0.3, -0.2, 0.4, 0.5, -0.6, 0.7];
    const QDD: [f64; 6] = [1.1, -0.7, 0.3, 2.0, -1.5, 0.9];

    fn assert_close(what: &str, got: f64, want: f64, tol: f64) {
        assert!(
            (got - want).abs() <= tol * (1.0 + want.abs()),
            "{what}: analytic {got} vs finite difference {want}"
        );
    }

    #[test]
    fn point_velocity_derivative_matches_central_differences() {
        let model = &crate::builtin::load("jaco2").unwrap();
        let mut d = model.create_data();
        let frame = model.end_effector;
        let body = model.frames[frame].body;
        let offset = V3::new(0.01, -0.02, 0.05);
        let vel = |d: &mut ChainData, q: &[f64]| {
            model.forward_kinematics(d, q).unwrap();
            let p = model.frame_pose(d, frame).unwrap().transform_point(&offset);
            let mut jac = [0.0; 36];
            model.point_jacobian(d, body, &p, &mut jac).unwrap();
            let v: Vec<f64> = (0..3)
                .map(|r| (0..6).map(|k| jac[r * 6 + k] * QD[k]).sum())
                .collect();
            (p, v)
        };
        let (p, _) = vel(&mut d, &Q);
        let mut out = [0.0; 18];
        model
            .point_velocity_derivative(&mut d, body, &p, &QD, &mut out)
            .unwrap();
        let h = 1e-6;
        for k in 0..6 {
            let (mut qp, mut qm) = (Q, Q);
            qp[k] += h;
            qm[k] -= h;
            let ((_, vp), (_, vm)) = (vel(&mut d, &qp), vel(&mut d, &qm));
            for r in 0..3 {
                let fd = (vp[r] - vm[r]) / (2.0 * h);
                assert_close(&format!("dv[{r}]/dq[{k}]"), out[r * 6 + k], fd, 1e-7);
            }
        }
    }

    #[test]
    fn rnea_derivatives_match_central_differences_on_the_jaco() {
        let model = &crate::builtin::load("jaco2").unwrap();
        let mut d = model.create_data();
        let n = 6;
        let (mut tau, mut dq, mut dqd) = ([0.0; 6], [0.0; 36], [0.0; 36]);
        model
            .rnea_derivatives(&mut d, &Q, &QD, &QDD, &mut tau, &mut dq, &mut dqd)
            .unwrap();
        let mut want = [0.0; 6];
        model.rnea(&mut d, &Q, &QD, &QDD, &mut want).unwrap();
        for i in 0..n {
            assert_close("tau", tau[i], want[i], 1e-12);
        }
        let h = 1e-6;
        let (mut tp, mut tm) = ([0.0; 6], [0.0; 6]);
        for k in 0..n {
            for (wrt, out) in [(0, &dq), (1, &dqd)] {
                let (mut qp, mut qm, mut vp, mut vm) = (Q, Q, QD, QD);
                if wrt == 0 {
                    qp[k] += h;
                    qm[k] -= h;
                } else {
                    vp[k] += h;
                    vm[k] -= h;
                }
                model.rnea(&mut d, &qp, &vp, &QDD, &mut tp).unwrap();
                model.rnea(&mut d, &qm, &vm, &QDD, &mut tm).unwrap();
                for i in 0..n {
                    let fd = (tp[i] - tm[i]) / (2.0 * h);
                    assert_close(&format!("dtau[{i}]/d{wrt}[{k}]"), out[i * n + k], fd, 1e-6);
                }
            }
        }
    }
}
