//! Analytic derivatives of the plant dynamics: of the joint accelerations `q̈ = FD(q, q̇, u)`
//! w.r.t. `q`, `q̇`, `u`, and of the discrete step `x' = F(x, u)` (the simulator's own
//! integrator, substeps and limits included).
//!
//! # Maths
//! The rigid-body part is the RNEA derivative of [`robot_model::derivatives`]:
//! `∂q̈/∂x = M⁻¹ (∂τ_applied/∂x − ∂τ_id/∂x)` at `q̈ = FD(q, q̇, u)` and `∂q̈/∂u = M⁻¹
//! ∂τ_applied/∂u`; the applied torque's own derivatives are the clamp (zero where the command
//! saturates), the base's gravity compensation `∂g/∂q` (the RNEA derivative at `q̇ = q̈ = 0`) and
//! the friction `−(d + c/v · sech²(q̇/v))`. The discrete step is differentiated stage by stage
//! (RK4) or update by update (semi-implicit Euler) with the chain rule, so the Jacobians are those
//! of exactly the map [`crate::Simulator::step_from`] computes; a joint clamped by a position limit
//! gets zero rows.
//!
//! All workspaces are allocated once; nothing allocates per call.

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use nalgebra::Matrix6;

use crate::error::{SimError, check_len, check_vec};
use crate::integrator::{IntegratorSettings, Method};
use crate::plant::{ActuatorMode, ChainPlant, ChainPlantData, Plant};

type M6 = Matrix6<f64>;

/// `A X = B` for a symmetric positive-definite row-major `a` (n × n, lower triangle read) and
/// `b` (n × m, row-major, overwritten by `X`), by `L D Lᵀ` into `l` (n × n) and `dinv` (n).
pub(crate) fn ldlt_solve_columns(
    a: &[f64],
    n: usize,
    l: &mut [f64],
    dinv: &mut [f64],
    b: &mut [f64],
    m: usize,
) -> Result<(), SimError> {
    if n == 6 && m == 18 {
        return solve_6x18(a, b);
    }
    for j in 0..n {
        let mut dj = a[j * n + j];
        for k in 0..j {
            dj -= l[j * n + k] * l[j * n + k] * dinv[k];
        }
        if !(dj > 0.0 && dj.is_finite()) {
            return Err(SimError::NotPositiveDefinite { pivot: j });
        }
        dinv[j] = 1.0 / dj;
        // l holds L·D below the diagonal while factoring: l_ij d_j.
        for i in (j + 1)..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k] * dinv[k];
            }
            l[i * n + j] = s;
        }
    }
    // Turn L·D into unit L.
    for j in 0..n {
        for i in (j + 1)..n {
            l[i * n + j] *= dinv[j];
        }
    }
    for i in 0..n {
        for k in 0..i {
            let lik = l[i * n + k];
            if lik != 0.0 {
                for c in 0..m {
                    b[i * m + c] -= lik * b[k * m + c];
                }
            }
        }
    }
    for i in 0..n {
        for c in 0..m {
            b[i * m + c] *= dinv[i];
        }
    }
    for i in (0..n).rev() {
        for k in (i + 1)..n {
            let lki = l[k * n + i];
            if lki != 0.0 {
                for c in 0..m {
                    b[i * m + c] -= lki * b[k * m + c];
                }
            }
        }
    }
    Ok(())
}

/// The 6-joint case of [`ldlt_solve_columns`] (the Jaco's `[∂q̈/∂q | ∂q̈/∂q̇ | ∂q̈/∂u]`) on
/// fixed-size matrices, fully unrolled.
fn solve_6x18(a: &[f64], b: &mut [f64]) -> Result<(), SimError> {
    let m = M6::from_fn(|i, j| a[i.max(j) * 6 + i.min(j)]);
    let chol = nalgebra::Cholesky::new(m).ok_or(SimError::NotPositiveDefinite { pivot: 0 })?;
    let mut x = nalgebra::SMatrix::<f64, 6, 18>::from_row_slice(b);
    chol.solve_mut(&mut x);
    for (i, row) in b.chunks_exact_mut(18).enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = x[(i, c)];
        }
    }
    Ok(())
}

/// Workspace and results of [`ChainPlant::acceleration_derivatives`].
#[derive(Debug, Clone)]
pub struct AccelerationDerivatives {
    n: usize,
    /// `q̈` at the evaluation point.
    pub qdd: Vec<f64>,
    /// `[∂q̈/∂q | ∂q̈/∂q̇ | ∂q̈/∂u]`, row-major n × 3n.
    pub jac: Vec<f64>,
    tau: Vec<f64>,
    g: Vec<f64>,
    dg: Vec<f64>,
    dtau_dq: Vec<f64>,
    dtau_dqd: Vec<f64>,
    active: Vec<f64>,
    fric: Vec<f64>,
    zeros: Vec<f64>,
    l: Vec<f64>,
    dinv: Vec<f64>,
}

impl AccelerationDerivatives {
    /// Allocates the workspace for a plant with `n` joints.
    pub fn new(n: usize) -> Self {
        Self {
            n,
            qdd: vec![0.0; n],
            jac: vec![0.0; 3 * n * n],
            tau: vec![0.0; n],
            g: vec![0.0; n],
            dg: vec![0.0; n * n],
            dtau_dq: vec![0.0; n * n],
            dtau_dqd: vec![0.0; n * n],
            active: vec![0.0; n],
            fric: vec![0.0; n],
            zeros: vec![0.0; n],
            l: vec![0.0; n * n],
            dinv: vec![0.0; n],
        }
    }

    /// `∂q̈_i/∂q_k`.
    pub fn dq(&self, i: usize, k: usize) -> f64 {
        self.jac[i * 3 * self.n + k]
    }

    /// `∂q̈_i/∂q̇_k`.
    pub fn dqd(&self, i: usize, k: usize) -> f64 {
        self.jac[i * 3 * self.n + self.n + k]
    }

    /// `∂q̈_i/∂u_k`.
    pub fn du(&self, i: usize, k: usize) -> f64 {
        self.jac[i * 3 * self.n + 2 * self.n + k]
    }
}

impl ChainPlant {
    /// Joint accelerations `q̈ = FD(q, q̇, u)` for the command `u` in the plant's actuator mode
    /// (clamp, gravity compensation, friction, armature as [`Plant::derivative`]) and their
    /// analytic derivatives w.r.t. `q`, `q̇`, `u`, into `out`.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn acceleration_derivatives(
        &self,
        data: &mut ChainPlantData,
        x: &[f64],
        u: &[f64],
        out: &mut AccelerationDerivatives,
    ) -> Result<(), SimError> {
        let n = self.nq();
        check_vec("x", x, 2 * n)?;
        check_vec("u", u, n)?;
        if out.n != n {
            return Err(SimError::DimensionMismatch {
                what: "AccelerationDerivatives (made for another plant)",
                expected: n,
                got: out.n,
            });
        }
        let model = self.chain();
        model.check_data(&data.chain)?;
        let (q, qd) = x.split_at(n);
        let gc = self.mode() == ActuatorMode::GravityCompensatedTorque;
        if gc {
            model.rnea_derivatives_checked(
                &mut data.chain,
                true,
                q,
                &out.zeros,
                &out.zeros,
                &mut out.g,
                &mut out.dg,
                &mut out.dtau_dqd,
            );
        } else {
            out.g.fill(0.0);
        }
        let settings = self.settings();
        for i in 0..n {
            let lim = self.limits().effort[i];
            let t = u[i] + out.g[i];
            out.active[i] = if t.abs() <= lim { 1.0 } else { 0.0 };
            out.tau[i] = t.clamp(-lim, lim);
            out.fric[i] = 0.0;
            if settings.friction {
                let j = &model.joints[i];
                let v = settings.coulomb_smoothing_velocity;
                let th = (qd[i] / v).tanh();
                out.tau[i] -= j.damping * qd[i] + j.friction * th;
                out.fric[i] = j.damping + j.friction / v * (1.0 - th * th);
            }
        }
        model.forward_dynamics_checked(
            &mut data.chain,
            q,
            qd,
            &out.tau,
            settings.armature,
            &mut out.qdd,
        )?;
        // The mass matrix (armature included) and the kinematics of this q are in data.chain.
        model.rnea_derivatives_checked(
            &mut data.chain,
            false,
            q,
            qd,
            &out.qdd,
            &mut out.tau,
            &mut out.dtau_dq,
            &mut out.dtau_dqd,
        );
        let m3 = 3 * n;
        for i in 0..n {
            for k in 0..n {
                let mut a = -out.dtau_dq[i * n + k];
                if gc {
                    a += out.active[i] * out.dg[i * n + k];
                }
                out.jac[i * m3 + k] = a;
                out.jac[i * m3 + n + k] = -out.dtau_dqd[i * n + k];
                out.jac[i * m3 + 2 * n + k] = 0.0;
            }
            out.jac[i * m3 + n + i] -= out.fric[i];
            out.jac[i * m3 + 2 * n + i] = out.active[i];
        }
        ldlt_solve_columns(
            data.chain.mass_matrix(),
            n,
            &mut out.l,
            &mut out.dinv,
            &mut out.jac,
            m3,
        )
    }
}

/// Workspace of [`step_derivatives`]: the state, its stages and their derivatives w.r.t.
/// `z = (x₀, u)`.
#[derive(Debug, Clone)]
pub struct StepDerivatives {
    n: usize,
    acc: AccelerationDerivatives,
    x: Vec<f64>,
    xs: Vec<f64>,
    d: Vec<f64>,
    ds: Vec<f64>,
    dk: Vec<f64>,
    dsum: Vec<f64>,
    k: Vec<f64>,
    ksum: Vec<f64>,
    before: Vec<f64>,
}

impl StepDerivatives {
    /// Allocates the workspace for a plant with `n` joints.
    pub fn new(n: usize) -> Self {
        let (nx, nz) = (2 * n, 3 * n);
        Self {
            n,
            acc: AccelerationDerivatives::new(n),
            x: vec![0.0; nx],
            xs: vec![0.0; nx],
            d: vec![0.0; nx * nz],
            ds: vec![0.0; nx * nz],
            dk: vec![0.0; nx * nz],
            dsum: vec![0.0; nx * nz],
            k: vec![0.0; nx],
            ksum: vec![0.0; nx],
            before: vec![0.0; nx],
        }
    }

    /// Stage derivative at state `xs` with `∂xs/∂z = ds`: `k = f(xs, u)` into `self.k` and
    /// `∂k/∂z = A ds + [0 | B]` into `self.dk`.
    fn stage(
        &mut self,
        plant: &ChainPlant,
        data: &mut ChainPlantData,
        u: &[f64],
    ) -> Result<(), SimError> {
        let n = self.n;
        let nz = 3 * n;
        plant.acceleration_derivatives(data, &self.xs, u, &mut self.acc)?;
        self.k[..n].copy_from_slice(&self.xs[n..]);
        self.k[n..].copy_from_slice(&self.acc.qdd);
        // Rows 0..n: ∂q̇/∂z = rows n..2n of ds.
        let (dk_q, dk_v) = self.dk.split_at_mut(n * nz);
        dk_q.copy_from_slice(&self.ds[n * nz..]);
        let jac = &self.acc.jac;
        for i in 0..n {
            let row = &mut dk_v[i * nz..(i + 1) * nz];
            row.fill(0.0);
            for m in 0..2 * n {
                // ∂q̈_i/∂x_m times row m of ds (x = [q; q̇] = the first 2n columns of jac).
                let a = jac[i * nz + m];
                if a != 0.0 {
                    let ds_row = &self.ds[m * nz..(m + 1) * nz];
                    for (r, s) in row.iter_mut().zip(ds_row) {
                        *r += a * s;
                    }
                }
            }
            for c in 0..n {
                row[2 * n + c] += jac[i * nz + 2 * n + c];
            }
        }
        Ok(())
    }
}

/// `steps` simulator steps `x' = F(x, u)` from `x` under constant `u`, exactly as
/// [`crate::Simulator::step_from`] (RK4 with its substep rule, or semi-implicit Euler; position
/// limits projected), with the Jacobians `fx = ∂x'/∂x` (2n × 2n) and `fu = ∂x'/∂u` (2n × n),
/// row-major. Only continuous-time chain plants (torque modes).
///
/// # Real-time
/// Does not allocate, block, or panic.
#[allow(clippy::too_many_arguments)]
pub fn step_derivatives(
    plant: &ChainPlant,
    data: &mut ChainPlantData,
    ws: &mut StepDerivatives,
    settings: &IntegratorSettings,
    steps: usize,
    x: &[f64],
    u: &[f64],
    x_next: &mut [f64],
    fx: &mut [f64],
    fu: &mut [f64],
) -> Result<(), SimError> {
    let n = plant.nq();
    let (nx, nz) = (2 * n, 3 * n);
    if ws.n != n {
        return Err(SimError::DimensionMismatch {
            what: "StepDerivatives (made for another plant)",
            expected: n,
            got: ws.n,
        });
    }
    check_vec("x", x, nx)?;
    check_vec("u", u, n)?;
    check_len("x_next", x_next, nx)?;
    check_len("fx", fx, nx * nx)?;
    check_len("fu", fu, nx * n)?;
    settings.validate()?;
    ws.x.copy_from_slice(x);
    ws.d.fill(0.0);
    for i in 0..nx {
        ws.d[i * nz + i] = 1.0;
    }
    let h = settings.physics_dt;
    for _ in 0..steps {
        match settings.method {
            Method::SemiImplicitEuler if steps == 1 => {
                // One step from z itself: ∂v'/∂z = [h a_q, I + h a_q̇, h a_u], ∂q'/∂z = [I, h I, 0]
                // + h ∂v'/∂z, without the products with ∂x/∂z = [I | 0].
                ws.xs.copy_from_slice(&ws.x);
                plant.acceleration_derivatives(data, &ws.xs, u, &mut ws.acc)?;
                for i in 0..n {
                    ws.x[n + i] += h * ws.acc.qdd[i];
                    ws.x[i] += h * ws.x[n + i];
                }
                for r in 0..n {
                    for c in 0..nz {
                        let id = if c == n + r { 1.0 } else { 0.0 };
                        let dv = id + h * ws.acc.jac[r * nz + c];
                        ws.d[(n + r) * nz + c] = dv;
                        ws.d[r * nz + c] += h * dv;
                    }
                }
            }
            Method::SemiImplicitEuler => {
                ws.xs.copy_from_slice(&ws.x);
                ws.ds.copy_from_slice(&ws.d);
                ws.stage(plant, data, u)?;
                // v' = v + h q̈, q' = q + h v'.
                for i in 0..n {
                    ws.x[n + i] += h * ws.k[n + i];
                    ws.x[i] += h * ws.x[n + i];
                }
                for r in 0..n {
                    for c in 0..nz {
                        let dv = ws.d[(n + r) * nz + c] + h * ws.dk[(n + r) * nz + c];
                        ws.d[(n + r) * nz + c] = dv;
                        ws.d[r * nz + c] += h * dv;
                    }
                }
            }
            Method::Rk4 => {
                let vmax = ws.x[n..].iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let want = (vmax * h / settings.max_substep_rotation).ceil();
                let subs = if want.is_finite() && want > 1.0 {
                    (want as usize).min(settings.max_substeps)
                } else {
                    1
                };
                let hs = h / subs as f64;
                for _ in 0..subs {
                    rk4_substep(plant, data, ws, u, hs)?;
                    project(plant, ws);
                }
                continue;
            }
        }
        project(plant, ws);
    }
    x_next.copy_from_slice(&ws.x);
    for r in 0..nx {
        fx[r * nx..(r + 1) * nx].copy_from_slice(&ws.d[r * nz..r * nz + nx]);
        fu[r * n..(r + 1) * n].copy_from_slice(&ws.d[r * nz + nx..(r + 1) * nz]);
    }
    Ok(())
}

/// Position limits on the propagated state: clamped entries get zero derivative rows.
fn project(plant: &ChainPlant, ws: &mut StepDerivatives) {
    let nz = 3 * ws.n;
    ws.before.copy_from_slice(&ws.x);
    if plant.project_limits(&mut ws.x) {
        for (r, (a, b)) in ws.x.iter().zip(&ws.before).enumerate() {
            if a != b {
                ws.d[r * nz..(r + 1) * nz].fill(0.0);
            }
        }
    }
}

fn rk4_substep(
    plant: &ChainPlant,
    data: &mut ChainPlantData,
    ws: &mut StepDerivatives,
    u: &[f64],
    h: f64,
) -> Result<(), SimError> {
    // Stage weights and the offsets of the next stage's state.
    const W: [f64; 4] = [1.0, 2.0, 2.0, 1.0];
    const NEXT: [f64; 3] = [0.5, 0.5, 1.0];
    ws.xs.copy_from_slice(&ws.x);
    ws.ds.copy_from_slice(&ws.d);
    ws.ksum.fill(0.0);
    ws.dsum.fill(0.0);
    for s in 0..4 {
        ws.stage(plant, data, u)?;
        for (a, k) in ws.ksum.iter_mut().zip(&ws.k) {
            *a += W[s] * k;
        }
        for (a, k) in ws.dsum.iter_mut().zip(&ws.dk) {
            *a += W[s] * k;
        }
        if s < 3 {
            let c = NEXT[s] * h;
            for ((xs, x), k) in ws.xs.iter_mut().zip(&ws.x).zip(&ws.k) {
                *xs = x + c * k;
            }
            for ((ds, d), k) in ws.ds.iter_mut().zip(&ws.d).zip(&ws.dk) {
                *ds = d + c * k;
            }
        }
    }
    for (x, k) in ws.x.iter_mut().zip(&ws.ksum) {
        *x += h / 6.0 * k;
    }
    for (d, k) in ws.d.iter_mut().zip(&ws.dsum) {
        *d += h / 6.0 * k;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrator::Simulator;
    use crate::jaco2::{Jaco2Settings, jaco2};

    const Q: [f64; 6] = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];
    const QD: [f64; 6] = [0.3, -0.2, 0.4, 0.5, -0.6, 0.7];

    fn assert_close(what: &str, got: f64, want: f64, tol: f64) {
        assert!(
            (got - want).abs() <= tol * (1.0 + want.abs()),
            "{what}: analytic {got} vs finite difference {want}"
        );
    }

    #[test]
    fn generic_and_fixed_size_column_solves_agree() {
        let n = 6;
        let a: Vec<f64> = (0..36)
            .map(|k| {
                let (i, j) = (k / 6, k % 6);
                let base = 1.0 / (1.0 + i as f64 + j as f64);
                if i == j { base + 2.0 } else { base }
            })
            .collect();
        let b0: Vec<f64> = (0..n * 18).map(|k| (k as f64 * 0.37).sin()).collect();
        let mut fixed = b0.clone();
        solve_6x18(&a, &mut fixed).unwrap();
        // The generic path, through a 6 × 9 and a 6 × 9 half (m ≠ 18).
        let (mut l, mut dinv) = (vec![0.0; 36], vec![0.0; 6]);
        for half in 0..2 {
            let mut part: Vec<f64> = (0..n)
                .flat_map(|i| b0[i * 18 + 9 * half..i * 18 + 9 * half + 9].to_vec())
                .collect();
            ldlt_solve_columns(&a, n, &mut l, &mut dinv, &mut part, 9).unwrap();
            for i in 0..n {
                for c in 0..9 {
                    let f = fixed[i * 18 + 9 * half + c];
                    assert!((part[i * 9 + c] - f).abs() < 1e-12, "{i},{c}");
                }
            }
        }
        // And A X = B.
        for i in 0..n {
            for c in 0..18 {
                let ax: f64 = (0..n).map(|k| a[i * n + k] * fixed[k * 18 + c]).sum();
                assert!((ax - b0[i * 18 + c]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn acceleration_derivatives_match_central_differences_in_every_torque_mode() {
        for (mode, friction, armature) in [
            (ActuatorMode::Torque, false, false),
            (ActuatorMode::GravityCompensatedTorque, true, true),
        ] {
            let plant = jaco2(&Jaco2Settings {
                mode,
                friction,
                armature,
                ..Jaco2Settings::default()
            })
            .unwrap();
            let mut data = plant.create_data();
            let mut out = AccelerationDerivatives::new(6);
            let mut x = [0.0; 12];
            x[..6].copy_from_slice(&Q);
            x[6..].copy_from_slice(&QD);
            // Joint 1 saturates (its derivative w.r.t. u must be 0).
            let u = [0.5, 200.0, -1.0, 0.3, 0.2, -0.1];
            plant
                .acceleration_derivatives(&mut data, &x, &u, &mut out)
                .unwrap();
            // Finite differences of q̈ (up to 1.7e3 rad/s² here, the light wrist behind a saturated
            // shoulder) carry rounding noise of about 1e-14 · max |q̈| / h.
            let h = 1e-5;
            let noise = 1e-14 * out.qdd.iter().fold(0.0f64, |m, a| m.max(a.abs())) / h;
            let f = |data: &mut ChainPlantData, x: &[f64], u: &[f64]| {
                let mut xd = [0.0; 12];
                plant.derivative(data, x, u, &mut xd).unwrap();
                xd
            };
            let x0 = f(&mut data, &x, &u);
            for i in 0..6 {
                assert_close("qdd", out.qdd[i], x0[6 + i], 1e-12);
            }
            for k in 0..12 {
                let (mut xp, mut xm) = (x, x);
                xp[k] += h;
                xm[k] -= h;
                let (fp, fm) = (f(&mut data, &xp, &u), f(&mut data, &xm, &u));
                for i in 0..6 {
                    let fd = (fp[6 + i] - fm[6 + i]) / (2.0 * h);
                    let got = if k < 6 {
                        out.dq(i, k)
                    } else {
                        out.dqd(i, k - 6)
                    };
                    assert_close(&format!("{mode}: dqdd[{i}]/dx[{k}]"), got, fd, 1e-5 + noise);
                }
            }
            for k in 0..6 {
                let (mut up, mut um) = (u, u);
                up[k] += h;
                um[k] -= h;
                let (fp, fm) = (f(&mut data, &x, &up), f(&mut data, &x, &um));
                for i in 0..6 {
                    let fd = (fp[6 + i] - fm[6 + i]) / (2.0 * h);
                    assert_close(
                        &format!("{mode}: dqdd[{i}]/du[{k}]"),
                        out.du(i, k),
                        fd,
                        1e-5 + noise,
                    );
                }
            }
        }
    }

    #[test]
    fn step_derivatives_match_central_differences_of_the_simulator_step() {
        for (method, dt, steps) in [
            (Method::Rk4, 1e-3, 10),
            (Method::SemiImplicitEuler, 0.01, 1),
            (Method::SemiImplicitEuler, 0.005, 3),
        ] {
            let settings = IntegratorSettings {
                method,
                physics_dt: dt,
                ..IntegratorSettings::default()
            };
            let plant = jaco2(&Jaco2Settings {
                mode: ActuatorMode::GravityCompensatedTorque,
                ..Jaco2Settings::default()
            })
            .unwrap();
            let mut data = plant.create_data();
            let mut ws = StepDerivatives::new(6);
            let mut x = [0.0; 12];
            x[..6].copy_from_slice(&Q);
            x[6..].copy_from_slice(&QD);
            let u = [0.5, -2.0, 1.0, 0.3, 0.2, -0.1];
            let (mut xn, mut fx, mut fu) = ([0.0; 12], [0.0; 144], [0.0; 72]);
            step_derivatives(
                &plant, &mut data, &mut ws, &settings, steps, &x, &u, &mut xn, &mut fx, &mut fu,
            )
            .unwrap();
            let mut sim = Simulator::new(plant.clone(), settings.clone()).unwrap();
            let mut roll = |x: &[f64], u: &[f64]| {
                let (mut a, mut b) = ([0.0; 12], [0.0; 12]);
                a.copy_from_slice(x);
                for _ in 0..steps {
                    sim.step_from(&a, u, &mut b).unwrap();
                    a = b;
                }
                a
            };
            let want = roll(&x, &u);
            for i in 0..12 {
                assert_close("x_next", xn[i], want[i], 1e-13);
            }
            let h = 1e-6;
            for k in 0..12 {
                let (mut xp, mut xm) = (x, x);
                xp[k] += h;
                xm[k] -= h;
                let (p, m) = (roll(&xp, &u), roll(&xm, &u));
                for i in 0..12 {
                    let fd = (p[i] - m[i]) / (2.0 * h);
                    assert_close(&format!("{method:?} fx[{i},{k}]"), fx[i * 12 + k], fd, 1e-6);
                }
            }
            for k in 0..6 {
                let (mut up, mut um) = (u, u);
                up[k] += h;
                um[k] -= h;
                let (p, m) = (roll(&x, &up), roll(&x, &um));
                for i in 0..12 {
                    let fd = (p[i] - m[i]) / (2.0 * h);
                    assert_close(&format!("{method:?} fu[{i},{k}]"), fu[i * 6 + k], fd, 1e-6);
                }
            }
        }
    }
}
