//! iLQR / box-DDP for a known nonlinear model, with hard torque limits.
//!
//! Horizon `T`: controls `u_0 … u_{T−1}`, states `x_0 … x_T`, cost
//! `Σ_{t<T} ℓ(t, x_t, u_t) + ℓ_T(x_T)`. Each iteration linearises the dynamics
//! (`f_x`, `f_u`, analytic or by finite differences), expands the cost to second order, runs the
//! Riccati backward pass with Levenberg–Marquardt regularisation `Q_uu + μ I` and, with torque
//! limits, a box-constrained QP per step for the feedforward (clamped dimensions get zero
//! feedback: box-DDP, Tassa et al. 2014), then a backtracking line search on the closed-loop
//! rollout `u = clamp(ū + α k + K (x − x̄))`. μ follows Tassa's schedule (multiplicative factor that
//! itself grows on failures and shrinks on successes).
//!
//! The model side follows crocoddyl's Model / Data split: a [`Dynamics`] model is immutable and
//! creates its workspace once (`create_data`); `calc` fills the next state, `calc_diff` the
//! derivatives. The cost is a [`crate::cost::Cost`] model of the same shape over the `T + 1`
//! knots `(x_t, u_t)`, the last one terminal (no control).

use nalgebra::{DMatrix, DVector};

use crate::cost::{Cost, CostData};

use super::box_qp::{BoxQpSettings, BoxQpWorkspace};
use super::kernels::gemm_acc;
use super::linalg::{cholesky_in_place, cholesky_solve_columns, cholesky_solve_vector, symmetrize};
use super::linear_gaussian::ActionLimits;
use super::{TrajOptError, check_vec};

/// Discrete-time dynamics `x' = f(x, u)` with derivatives.
pub trait Dynamics {
    /// The workspace of one evaluation (created once, reused).
    type Data;
    /// State dimension.
    fn nx(&self) -> usize;
    /// Control dimension.
    fn nu(&self) -> usize;
    /// Creates the workspace.
    fn create_data(&self) -> Self::Data;
    /// The next state `x' = f(x, u)` into `x_next`.
    fn calc(
        &self,
        data: &mut Self::Data,
        x: &DVector<f64>,
        u: &DVector<f64>,
        x_next: &mut DVector<f64>,
    );
    /// The Jacobians `f_x` (`nx×nx`) and `f_u` (`nx×nu`) at `(x, u)`. The default uses central
    /// finite differences ([`finite_difference_dynamics`]).
    fn calc_diff(
        &self,
        data: &mut Self::Data,
        x: &DVector<f64>,
        u: &DVector<f64>,
        fx: &mut DMatrix<f64>,
        fu: &mut DMatrix<f64>,
    ) {
        finite_difference_dynamics(self, data, x, u, fx, fu);
    }
}

/// Central finite differences of the dynamics, step `1e-6 · max(1, |z_i|)` (error `O(h²)`,
/// about 1e-10 relative for smooth models). Allocates; a fallback, not a fast path.
pub fn finite_difference_dynamics<D: Dynamics + ?Sized>(
    model: &D,
    data: &mut D::Data,
    x: &DVector<f64>,
    u: &DVector<f64>,
    fx: &mut DMatrix<f64>,
    fu: &mut DMatrix<f64>,
) {
    let nx = model.nx();
    let (mut xp, mut xm) = (DVector::zeros(nx), DVector::zeros(nx));
    let mut z = x.clone();
    for i in 0..x.len() {
        let h = 1e-6 * x[i].abs().max(1.0);
        z[i] = x[i] + h;
        model.calc(data, &z, u, &mut xp);
        z[i] = x[i] - h;
        model.calc(data, &z, u, &mut xm);
        z[i] = x[i];
        fx.column_mut(i).copy_from(&((&xp - &xm) / (2.0 * h)));
    }
    let mut w = u.clone();
    for i in 0..u.len() {
        let h = 1e-6 * u[i].abs().max(1.0);
        w[i] = u[i] + h;
        model.calc(data, x, &w, &mut xp);
        w[i] = u[i] - h;
        model.calc(data, x, &w, &mut xm);
        w[i] = u[i];
        fu.column_mut(i).copy_from(&((&xp - &xm) / (2.0 * h)));
    }
}

/// Settings of the iLQR solver.
#[derive(Debug, Clone, PartialEq)]
pub struct IlqrSettings {
    /// Maximum iterations (100).
    pub max_iterations: usize,
    /// Converged when the relative cost improvement of an accepted step is below this (1e-9).
    pub tolerance: f64,
    /// Converged when `mean_t max_i |k_t,i| / (|u_t,i| + 1)` is below this (1e-6).
    pub gradient_tolerance: f64,
    /// Initial regularisation μ (1e-6).
    pub mu_init: f64,
    /// μ below this is set to 0 (1e-8).
    pub mu_min: f64,
    /// Give up when μ exceeds this (1e10).
    pub mu_max: f64,
    /// The schedule's base factor (1.6, Tassa et al.).
    pub mu_factor: f64,
    /// Line-search steps, tried in order (1, ½, …, 2⁻⁹).
    pub alphas: Vec<f64>,
    /// Accept a step when actual / expected reduction exceeds this (1e-4).
    pub min_reduction_ratio: f64,
    /// Hard torque limits.
    pub action_limits: Option<ActionLimits>,
    /// Box-QP settings.
    pub box_qp: BoxQpSettings,
}

impl Default for IlqrSettings {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            tolerance: 1e-9,
            gradient_tolerance: 1e-6,
            mu_init: 1e-6,
            mu_min: 1e-8,
            mu_max: 1e10,
            mu_factor: 1.6,
            alphas: (0..10).map(|i| 0.5_f64.powi(i)).collect(),
            min_reduction_ratio: 1e-4,
            action_limits: None,
            box_qp: BoxQpSettings::default(),
        }
    }
}

impl IlqrSettings {
    /// A builder starting from the defaults.
    pub fn builder() -> IlqrSettingsBuilder {
        IlqrSettingsBuilder { s: Self::default() }
    }

    /// Checks ranges.
    pub fn validate(&self, nu: usize) -> Result<(), TrajOptError> {
        let bad = |name: &'static str, reason: &str| {
            Err(TrajOptError::Setting {
                name,
                reason: reason.into(),
            })
        };
        if self.max_iterations == 0 {
            return bad("max_iterations", "must be at least 1");
        }
        if self.mu_factor <= 1.0 || self.mu_factor.is_nan() {
            return bad("mu_factor", "must be > 1");
        }
        if !(self.mu_init >= 0.0 && self.mu_max > self.mu_init) {
            return bad("mu_init", "need 0 ≤ mu_init < mu_max");
        }
        if self.alphas.is_empty() || self.alphas.iter().any(|a| !(*a > 0.0 && *a <= 1.0)) {
            return bad("alphas", "need at least one step in (0, 1]");
        }
        if let Some(l) = &self.action_limits
            && (l.lo.len() != nu
                || l.hi.len() != nu
                || l.lo
                    .iter()
                    .zip(l.hi.iter())
                    .any(|(a, b)| a > b || a.is_nan() || b.is_nan()))
        {
            return bad("action_limits", "need nu entries with lo ≤ hi");
        }
        Ok(())
    }
}

/// Builder of [`IlqrSettings`].
#[derive(Debug, Clone)]
pub struct IlqrSettingsBuilder {
    s: IlqrSettings,
}

impl IlqrSettingsBuilder {
    /// Maximum iterations.
    pub fn max_iterations(mut self, n: usize) -> Self {
        self.s.max_iterations = n;
        self
    }
    /// Relative cost tolerance.
    pub fn tolerance(mut self, x: f64) -> Self {
        self.s.tolerance = x;
        self
    }
    /// Initial regularisation.
    pub fn mu_init(mut self, x: f64) -> Self {
        self.s.mu_init = x;
        self
    }
    /// Hard torque limits.
    pub fn action_limits(mut self, l: ActionLimits) -> Self {
        self.s.action_limits = Some(l);
        self
    }
    /// Returns the settings (validated against the control dimension by the solver).
    pub fn build(self) -> IlqrSettings {
        self.s
    }
}

/// How an iLQR solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IlqrStatus {
    /// The cost stopped improving or the step vanished.
    Converged,
    /// The iteration limit was reached.
    MaxIterations,
    /// μ exceeded `mu_max` (no descent step found).
    RegularizationLimit,
    /// A rollout or derivative came out non-finite.
    NonFinite,
}

/// Outcome of one iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IterationOutcome {
    /// A step was accepted with this step length.
    Accepted {
        /// The line-search step.
        alpha: f64,
        /// The new cost.
        cost: f64,
    },
    /// The backward pass failed or no step was accepted; μ was raised.
    Rejected,
    /// Converged (no further change).
    Converged,
}

/// The result of a solve.
#[derive(Debug, Clone, PartialEq)]
pub struct IlqrReport {
    /// How it ended.
    pub status: IlqrStatus,
    /// Iterations run.
    pub iterations: usize,
    /// Final cost.
    pub cost: f64,
    /// Final regularisation.
    pub mu: f64,
}

/// The iLQR / box-DDP solver with all its buffers.
pub struct Ilqr<'a, D: Dynamics, C: Cost + ?Sized> {
    model: &'a D,
    cost_model: &'a C,
    settings: IlqrSettings,
    data: D::Data,
    nx: usize,
    nu: usize,
    /// Nominal states `x_0 … x_T`.
    pub xs: Vec<DVector<f64>>,
    /// Nominal controls `u_0 … u_{T−1}`.
    pub us: Vec<DVector<f64>>,
    /// Feedback gains of the last backward pass.
    pub feedback: Vec<DMatrix<f64>>,
    /// Feedforward steps of the last backward pass.
    pub feedforward: Vec<DVector<f64>>,
    fx: Vec<DMatrix<f64>>,
    fu: Vec<DMatrix<f64>>,
    cd: CostData,
    /// The values of the candidate trajectories (the line search's, `simulate`'s).
    cd_trial: CostData,
    new_xs: Vec<DVector<f64>>,
    new_us: Vec<DVector<f64>>,
    cost: f64,
    mu: f64,
    dmu: f64,
    dv: (f64, f64),
    // backward buffers
    vx: DVector<f64>,
    vxx: DMatrix<f64>,
    qx: DVector<f64>,
    qu: DVector<f64>,
    qxx: DMatrix<f64>,
    quu: DMatrix<f64>,
    qux: DMatrix<f64>,
    vfx: DMatrix<f64>,
    vfu: DMatrix<f64>,
    chol: DMatrix<f64>,
    lo: DVector<f64>,
    hi: DVector<f64>,
    box_ws: BoxQpWorkspace,
    fxt: DMatrix<f64>,
    fut: DMatrix<f64>,
    kt: DMatrix<f64>,
    quxt: DMatrix<f64>,
    w: DMatrix<f64>,
    rows: Vec<f64>,
    lo_t: DVector<f64>,
    hi_t: DVector<f64>,
    quu_k: DVector<f64>,
    dx: DVector<f64>,
    iterations: usize,
}

impl<'a, D: Dynamics, C: Cost + ?Sized> Ilqr<'a, D, C> {
    /// Validates and allocates; rolls out the initial controls `us` from `x0` (clamped into the
    /// limits).
    pub fn new(
        model: &'a D,
        cost: &'a C,
        x0: &DVector<f64>,
        us: Vec<DVector<f64>>,
        settings: IlqrSettings,
    ) -> Result<Self, TrajOptError> {
        let (nx, nu) = (model.nx(), model.nu());
        settings.validate(nu)?;
        check_vec(|| "x0".into(), x0, nx)?;
        if us.is_empty() {
            return Err(TrajOptError::Dimension {
                what: "us".into(),
                expected: "T ≥ 1 controls".into(),
                got: "0".into(),
            });
        }
        for (t, u) in us.iter().enumerate() {
            check_vec(|| format!("us[{t}]"), u, nu)?;
        }
        let t_len = us.len();
        let (lo, hi) = match &settings.action_limits {
            Some(l) => (l.lo.clone(), l.hi.clone()),
            None => (
                DVector::from_element(nu, f64::NEG_INFINITY),
                DVector::from_element(nu, f64::INFINITY),
            ),
        };
        let mut s = Self {
            model,
            cost_model: cost,
            data: model.create_data(),
            nx,
            nu,
            xs: vec![x0.clone(); t_len + 1],
            us,
            feedback: vec![DMatrix::zeros(nu, nx); t_len],
            feedforward: vec![DVector::zeros(nu); t_len],
            fx: vec![DMatrix::zeros(nx, nx); t_len],
            fu: vec![DMatrix::zeros(nx, nu); t_len],
            cd: cost.create_data(t_len + 1, nx, nu),
            cd_trial: cost.create_data(t_len + 1, nx, nu),
            new_xs: vec![x0.clone(); t_len + 1],
            new_us: vec![DVector::zeros(nu); t_len],
            cost: 0.0,
            mu: settings.mu_init,
            dmu: 1.0,
            dv: (0.0, 0.0),
            vx: DVector::zeros(nx),
            vxx: DMatrix::zeros(nx, nx),
            qx: DVector::zeros(nx),
            qu: DVector::zeros(nu),
            qxx: DMatrix::zeros(nx, nx),
            quu: DMatrix::zeros(nu, nu),
            qux: DMatrix::zeros(nu, nx),
            vfx: DMatrix::zeros(nx, nx),
            vfu: DMatrix::zeros(nx, nu),
            chol: DMatrix::zeros(nu, nu),
            lo,
            hi,
            box_ws: BoxQpWorkspace::new(nu),
            fxt: DMatrix::zeros(nx, nx),
            fut: DMatrix::zeros(nu, nx),
            kt: DMatrix::zeros(nx, nu),
            quxt: DMatrix::zeros(nx, nu),
            w: DMatrix::zeros(nu, nx),
            rows: vec![0.0; nu * nx],
            lo_t: DVector::zeros(nu),
            hi_t: DVector::zeros(nu),
            quu_k: DVector::zeros(nu),
            dx: DVector::zeros(nx),
            iterations: 0,
            settings,
        };
        for u in s.us.iter_mut() {
            for i in 0..nu {
                u[i] = u[i].clamp(s.lo[i], s.hi[i]);
            }
        }
        for t in 0..t_len {
            let (head, tail) = s.xs.split_at_mut(t + 1);
            s.model.calc(&mut s.data, &head[t], &s.us[t], &mut tail[0]);
        }
        s.cost_model.calc(&mut s.cd_trial, &s.xs, &s.us);
        s.cost = s.cd_trial.total();
        Ok(s)
    }

    /// The horizon `T`.
    pub fn horizon(&self) -> usize {
        self.us.len()
    }

    /// The cost of the nominal trajectory.
    pub fn cost(&self) -> f64 {
        self.cost
    }

    /// The current regularisation μ.
    pub fn mu(&self) -> f64 {
        self.mu
    }

    fn increase_mu(&mut self) {
        let f = self.settings.mu_factor;
        self.dmu = (self.dmu * f).max(f);
        self.mu = (self.mu * self.dmu).max(self.settings.mu_min);
    }

    fn decrease_mu(&mut self) {
        let f = self.settings.mu_factor;
        self.dmu = (self.dmu / f).min(1.0 / f);
        self.mu *= self.dmu;
        if self.mu < self.settings.mu_min {
            self.mu = 0.0;
        }
    }

    /// Derivatives of dynamics and cost along the nominal trajectory.
    pub fn calc_diff(&mut self) {
        let t_len = self.horizon();
        for t in 0..t_len {
            self.model.calc_diff(
                &mut self.data,
                &self.xs[t],
                &self.us[t],
                &mut self.fx[t],
                &mut self.fu[t],
            );
        }
        self.cost_model.calc_diff(&mut self.cd, &self.xs, &self.us);
    }

    /// The backward pass at the current μ; `false` if some `Q_uu + μI` was not positive definite.
    /// The Jaco's size (nx = 12, nu = 6) runs on fixed-size matrices.
    pub fn backward(&mut self) -> bool {
        if self.nx == 12 && self.nu == 6 {
            return self.backward_fixed::<12, 6>();
        }
        self.backward_dynamic()
    }

    /// [`Self::backward`] on dynamic-size matrices.
    fn backward_dynamic(&mut self) -> bool {
        let (nx, nu) = (self.nx, self.nu);
        let t_len = self.horizon();
        self.vx.copy_from(&self.cd.lx[t_len]);
        self.vxx.copy_from(&self.cd.lxx[t_len]);
        self.dv = (0.0, 0.0);
        for t in (0..t_len).rev() {
            let (fx, fu, cd) = (&self.fx[t], &self.fu[t], &self.cd);
            self.qx.copy_from(&cd.lx[t]);
            self.qx.gemv_tr(1.0, fx, &self.vx, 1.0);
            self.qu.copy_from(&cd.lu[t]);
            self.qu.gemv_tr(1.0, fu, &self.vx, 1.0);
            // Column-major products by the register-tiled kernel (nalgebra's dynamic gemm packs
            // its operands, which costs more than the multiply at these sizes).
            self.vfx.fill(0.0);
            gemm_acc(
                false,
                nx,
                nx,
                nx,
                self.vxx.as_slice(),
                nx,
                fx.as_slice(),
                nx,
                self.vfx.as_mut_slice(),
                nx,
            );
            self.vfu.fill(0.0);
            gemm_acc(
                false,
                nx,
                nu,
                nx,
                self.vxx.as_slice(),
                nx,
                fu.as_slice(),
                nx,
                self.vfu.as_mut_slice(),
                nx,
            );
            fx.transpose_to(&mut self.fxt);
            fu.transpose_to(&mut self.fut);
            self.qxx.copy_from(&cd.lxx[t]);
            gemm_acc(
                false,
                nx,
                nx,
                nx,
                self.fxt.as_slice(),
                nx,
                self.vfx.as_slice(),
                nx,
                self.qxx.as_mut_slice(),
                nx,
            );
            symmetrize(&mut self.qxx);
            self.quu.copy_from(&cd.luu[t]);
            gemm_acc(
                false,
                nu,
                nu,
                nx,
                self.fut.as_slice(),
                nu,
                self.vfu.as_slice(),
                nx,
                self.quu.as_mut_slice(),
                nu,
            );
            symmetrize(&mut self.quu);
            self.qux.copy_from(&cd.lux[t]);
            gemm_acc(
                false,
                nu,
                nx,
                nx,
                self.fut.as_slice(),
                nu,
                self.vfx.as_slice(),
                nx,
                self.qux.as_mut_slice(),
                nu,
            );
            if !self.gains(t) {
                return false;
            }
            let (k_fb, k_ff) = (&self.feedback[t], &self.feedforward[t]);
            // V = Q_xx + Kᵀ (Q_uu K + Q_ux) + Q_uxᵀ K,  v = Q_x + Kᵀ (Q_uu k + Q_u) + Q_uxᵀ k.
            self.quu_k += &self.qu;
            self.vx.copy_from(&self.qx);
            self.vx.gemv_tr(1.0, k_fb, &self.quu_k, 1.0);
            self.vx.gemv_tr(1.0, &self.qux, k_ff, 1.0);
            self.w.copy_from(&self.qux);
            gemm_acc(
                false,
                nu,
                nx,
                nu,
                self.quu.as_slice(),
                nu,
                k_fb.as_slice(),
                nu,
                self.w.as_mut_slice(),
                nu,
            );
            k_fb.transpose_to(&mut self.kt);
            self.qux.transpose_to(&mut self.quxt);
            self.vxx.copy_from(&self.qxx);
            gemm_acc(
                false,
                nx,
                nx,
                nu,
                self.kt.as_slice(),
                nx,
                self.w.as_slice(),
                nu,
                self.vxx.as_mut_slice(),
                nx,
            );
            gemm_acc(
                false,
                nx,
                nx,
                nu,
                self.quxt.as_slice(),
                nx,
                k_fb.as_slice(),
                nu,
                self.vxx.as_mut_slice(),
                nx,
            );
            symmetrize(&mut self.vxx);
        }
        true
    }

    /// [`Self::backward`] on fixed-size `NX × NX` / `NU` matrices (fully unrolled products).
    fn backward_fixed<const NX: usize, const NU: usize>(&mut self) -> bool {
        use nalgebra::{SMatrix, SVector};
        let t_len = self.horizon();
        let mut vx = SVector::<f64, NX>::from_column_slice(self.cd.lx[t_len].as_slice());
        let mut vxx = SMatrix::<f64, NX, NX>::from_column_slice(self.cd.lxx[t_len].as_slice());
        self.dv = (0.0, 0.0);
        for t in (0..t_len).rev() {
            let cd = &self.cd;
            let fx = SMatrix::<f64, NX, NX>::from_column_slice(self.fx[t].as_slice());
            let fu = SMatrix::<f64, NX, NU>::from_column_slice(self.fu[t].as_slice());
            let qx = SVector::<f64, NX>::from_column_slice(cd.lx[t].as_slice()) + fx.tr_mul(&vx);
            let qu = SVector::<f64, NU>::from_column_slice(cd.lu[t].as_slice()) + fu.tr_mul(&vx);
            let vfx = vxx * fx;
            let vfu = vxx * fu;
            let mut qxx =
                SMatrix::<f64, NX, NX>::from_column_slice(cd.lxx[t].as_slice()) + fx.tr_mul(&vfx);
            qxx = (qxx + qxx.transpose()) * 0.5;
            let mut quu =
                SMatrix::<f64, NU, NU>::from_column_slice(cd.luu[t].as_slice()) + fu.tr_mul(&vfu);
            quu = (quu + quu.transpose()) * 0.5;
            let qux =
                SMatrix::<f64, NU, NX>::from_column_slice(cd.lux[t].as_slice()) + fu.tr_mul(&vfx);
            self.qu.as_mut_slice().copy_from_slice(qu.as_slice());
            self.quu.as_mut_slice().copy_from_slice(quu.as_slice());
            self.qux.as_mut_slice().copy_from_slice(qux.as_slice());
            if !self.gains(t) {
                return false;
            }
            let k_fb = SMatrix::<f64, NU, NX>::from_column_slice(self.feedback[t].as_slice());
            let k_ff = SVector::<f64, NU>::from_column_slice(self.feedforward[t].as_slice());
            let w = quu * k_fb + qux;
            vx = qx + k_fb.tr_mul(&(quu * k_ff + qu)) + qux.tr_mul(&k_ff);
            vxx = qxx + k_fb.tr_mul(&w) + qux.tr_mul(&k_fb);
            vxx = (vxx + vxx.transpose()) * 0.5;
        }
        self.vx.as_mut_slice().copy_from_slice(vx.as_slice());
        self.vxx.as_mut_slice().copy_from_slice(vxx.as_slice());
        true
    }

    /// Gains of step `t` from `self.quu` (without μ), `self.qu`, `self.qux`: adds μ, solves the box
    /// QP (limits) or the plain Newton step, removes μ again, and adds the step's expected-decrease
    /// terms to `self.dv` (`self.quu_k` = `Q_uu k` after the call).
    fn gains(&mut self, t: usize) -> bool {
        let (nx, nu) = (self.nx, self.nu);
        for i in 0..nu {
            self.quu[(i, i)] += self.mu;
        }
        let (k_fb, k_ff) = (&mut self.feedback[t], &mut self.feedforward[t]);
        if self.settings.action_limits.is_some() {
            let u = &self.us[t];
            self.lo_t.copy_from(&self.lo);
            self.lo_t -= u;
            self.hi_t.copy_from(&self.hi);
            self.hi_t -= u;
            let status = self.box_ws.solve(
                &self.settings.box_qp,
                &self.quu,
                &self.qu,
                &self.lo_t,
                &self.hi_t,
                k_ff,
            );
            if !status.is_ok() {
                return false;
            }
            k_ff.copy_from(self.box_ws.x());
            k_fb.fill(0.0);
            // Free rows of K: −H_ff⁻¹ Q_ux,f (all nx columns at once, row-major scratch).
            let (idx, l) = self.box_ws.free_factor();
            let nf = idx.len();
            for (a, &i) in idx.iter().enumerate() {
                for j in 0..nx {
                    self.rows[a * nx + j] = self.qux[(i, j)];
                }
            }
            cholesky_solve_rows(l, nf, &mut self.rows[..nf * nx], nx);
            for (a, &i) in idx.iter().enumerate() {
                for j in 0..nx {
                    k_fb[(i, j)] = -self.rows[a * nx + j];
                }
            }
        } else {
            self.chol.copy_from(&self.quu);
            if !cholesky_in_place(&mut self.chol, nu) {
                return false;
            }
            k_ff.copy_from(&self.qu);
            cholesky_solve_vector(&self.chol, nu, k_ff);
            k_ff.neg_mut();
            k_fb.copy_from(&self.qux);
            cholesky_solve_columns(&self.chol, nu, k_fb);
            k_fb.neg_mut();
        }
        // Remove the regularisation from the value update.
        for i in 0..nu {
            self.quu[(i, i)] -= self.mu;
        }
        self.dv.0 += k_ff.dot(&self.qu);
        self.quu_k.gemv(1.0, &self.quu, k_ff, 0.0);
        self.dv.1 += 0.5 * k_ff.dot(&self.quu_k);
        true
    }

    /// Closed-loop rollout at step `alpha` into the candidate buffers; returns its cost.
    fn rollout(&mut self, alpha: f64) -> f64 {
        let t_len = self.horizon();
        let nu = self.nu;
        self.new_xs[0].copy_from(&self.xs[0]);
        for t in 0..t_len {
            let u = &mut self.new_us[t];
            u.copy_from(&self.us[t]);
            u.axpy(alpha, &self.feedforward[t], 1.0);
            self.dx.copy_from(&self.new_xs[t]);
            self.dx -= &self.xs[t];
            u.gemv(1.0, &self.feedback[t], &self.dx, 1.0);
            for i in 0..nu {
                u[i] = u[i].clamp(self.lo[i], self.hi[i]);
            }
            let (head, tail) = self.new_xs.split_at_mut(t + 1);
            self.model.calc(&mut self.data, &head[t], u, &mut tail[0]);
        }
        self.cost_model
            .calc(&mut self.cd_trial, &self.new_xs, &self.new_us);
        self.cd_trial.total()
    }

    /// One iteration: derivatives, backward pass (raising μ until it succeeds or passes
    /// `mu_max`), and the line search.
    pub fn iterate(&mut self) -> Result<IterationOutcome, IlqrStatus> {
        self.iterations += 1;
        self.calc_diff();
        loop {
            if self.backward() {
                break;
            }
            self.increase_mu();
            if self.mu > self.settings.mu_max {
                return Err(IlqrStatus::RegularizationLimit);
            }
        }
        // Gradient test (Tassa): a vanishing feedforward means a stationary point.
        let t_len = self.horizon();
        let g: f64 = (0..t_len)
            .map(|t| {
                (0..self.nu)
                    .map(|i| self.feedforward[t][i].abs() / (self.us[t][i].abs() + 1.0))
                    .fold(0.0, f64::max)
            })
            .sum::<f64>()
            / t_len as f64;
        if g < self.settings.gradient_tolerance {
            self.decrease_mu();
            return Ok(IterationOutcome::Converged);
        }
        let alphas = self.settings.alphas.clone();
        for alpha in alphas {
            let new_cost = self.rollout(alpha);
            if !new_cost.is_finite() {
                continue;
            }
            let expected = -alpha * (self.dv.0 + alpha * self.dv.1);
            let actual = self.cost - new_cost;
            let accept = if expected > 0.0 {
                actual / expected > self.settings.min_reduction_ratio
            } else {
                actual > 0.0
            };
            if accept {
                std::mem::swap(&mut self.xs, &mut self.new_xs);
                std::mem::swap(&mut self.us, &mut self.new_us);
                let old = self.cost;
                self.cost = new_cost;
                self.decrease_mu();
                if actual < self.settings.tolerance * old.abs().max(1e-12) {
                    return Ok(IterationOutcome::Converged);
                }
                return Ok(IterationOutcome::Accepted {
                    alpha,
                    cost: new_cost,
                });
            }
        }
        self.increase_mu();
        if self.mu > self.settings.mu_max {
            return Err(IlqrStatus::RegularizationLimit);
        }
        Ok(IterationOutcome::Rejected)
    }

    /// Iterates until convergence, the iteration limit or a failure.
    pub fn solve(&mut self) -> IlqrReport {
        if !self.cost.is_finite() {
            return self.report(IlqrStatus::NonFinite);
        }
        for _ in 0..self.settings.max_iterations {
            match self.iterate() {
                Ok(IterationOutcome::Converged) => return self.report(IlqrStatus::Converged),
                Ok(_) => {}
                Err(status) => return self.report(status),
            }
        }
        self.report(IlqrStatus::MaxIterations)
    }

    fn report(&self, status: IlqrStatus) -> IlqrReport {
        IlqrReport {
            status,
            iterations: self.iterations,
            cost: self.cost,
            mu: self.mu,
        }
    }

    /// The model.
    pub fn model(&self) -> &D {
        self.model
    }

    /// The cost.
    pub fn cost_model(&self) -> &C {
        self.cost_model
    }

    /// Linearisation `f_x`, `f_u` along the nominal trajectory (valid after [`calc_diff`](Self::calc_diff)).
    pub fn jacobians(&self) -> (&[DMatrix<f64>], &[DMatrix<f64>]) {
        (&self.fx, &self.fu)
    }

    /// Cost derivatives along the nominal trajectory (valid after [`calc_diff`](Self::calc_diff)).
    pub fn cost_derivatives(&self) -> &CostData {
        &self.cd
    }

    /// Replaces the nominal controls and rolls them out open loop (clamped into the limits).
    pub fn set_controls(&mut self, us: &[DVector<f64>]) -> f64 {
        let t_len = self.horizon();
        for t in 0..t_len {
            for i in 0..self.nu {
                self.us[t][i] = us[t][i].clamp(self.lo[i], self.hi[i]);
            }
            let (head, tail) = self.xs.split_at_mut(t + 1);
            self.model
                .calc(&mut self.data, &head[t], &self.us[t], &mut tail[0]);
        }
        self.cost_model.calc(&mut self.cd_trial, &self.xs, &self.us);
        self.cost = self.cd_trial.total();
        self.cost
    }

    /// The settings.
    pub fn settings(&self) -> &IlqrSettings {
        &self.settings
    }

    /// Rolls out controls open loop from the nominal `x_0` without changing the solver; returns
    /// the states and the cost.
    pub fn simulate(&mut self, us: &[DVector<f64>]) -> (Vec<DVector<f64>>, f64) {
        let t_len = us.len();
        let mut xs = vec![self.xs[0].clone(); t_len + 1];
        for t in 0..t_len {
            let (head, tail) = xs.split_at_mut(t + 1);
            self.model
                .calc(&mut self.data, &head[t], &us[t], &mut tail[0]);
        }
        let mut data = self.cost_model.create_data(t_len + 1, self.nx, self.nu);
        self.cost_model.calc(&mut data, &xs, us);
        (xs, data.total())
    }
}

/// Solves `L Lᵀ X = B` for `B` of `n` rows and `m` columns stored row-major in `b` (the columns
/// are solved together, so the inner loops run along contiguous rows).
fn cholesky_solve_rows(l: &DMatrix<f64>, n: usize, b: &mut [f64], m: usize) {
    for i in 0..n {
        for k in 0..i {
            let lik = l[(i, k)];
            let (head, tail) = b.split_at_mut(i * m);
            for (x, y) in tail[..m].iter_mut().zip(&head[k * m..(k + 1) * m]) {
                *x -= lik * y;
            }
        }
        let inv = 1.0 / l[(i, i)];
        b[i * m..(i + 1) * m].iter_mut().for_each(|x| *x *= inv);
    }
    for i in (0..n).rev() {
        for k in (i + 1)..n {
            let lki = l[(k, i)];
            let (head, tail) = b.split_at_mut(k * m);
            for (x, y) in head[i * m..(i + 1) * m].iter_mut().zip(&tail[..m]) {
                *x -= lki * y;
            }
        }
        let inv = 1.0 / l[(i, i)];
        b[i * m..(i + 1) * m].iter_mut().for_each(|x| *x *= inv);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cost::QuadraticCost;

    /// `x' = A x + B u` with 12 states and 6 controls, the size the fixed-size path takes.
    struct Linear12x6 {
        a: DMatrix<f64>,
        b: DMatrix<f64>,
    }

    impl Dynamics for Linear12x6 {
        type Data = ();
        fn nx(&self) -> usize {
            12
        }
        fn nu(&self) -> usize {
            6
        }
        fn create_data(&self) {}
        fn calc(&self, _: &mut (), x: &DVector<f64>, u: &DVector<f64>, x_next: &mut DVector<f64>) {
            x_next.gemv(1.0, &self.a, x, 0.0);
            x_next.gemv(1.0, &self.b, u, 1.0);
        }
        fn calc_diff(
            &self,
            _: &mut (),
            _: &DVector<f64>,
            _: &DVector<f64>,
            fx: &mut DMatrix<f64>,
            fu: &mut DMatrix<f64>,
        ) {
            fx.copy_from(&self.a);
            fu.copy_from(&self.b);
        }
    }

    #[test]
    fn fixed_size_backward_pass_equals_the_dynamic_one() {
        let mut r = crate::traj_opt::testing::TestRng::new(11);
        let dynamics = Linear12x6 {
            a: DMatrix::identity(12, 12) + r.matrix(12, 12, 0.05),
            b: r.matrix(12, 6, 0.1),
        };
        let cost = QuadraticCost {
            x_goal: r.vector(12, 1.0),
            q: r.spd(12, 1.0, 0.1),
            r: r.spd(6, 0.1, 0.01),
            qf: r.spd(12, 1.0, 1.0),
        };
        let x0 = r.vector(12, 0.5);
        let limits = ActionLimits::symmetric(&DVector::from_element(6, 0.8));
        for limited in [false, true] {
            let mut b = IlqrSettings::builder();
            if limited {
                b = b.action_limits(limits.clone());
            }
            let us = vec![DVector::from_element(6, 0.5); 30];
            let mut s = Ilqr::new(&dynamics, &cost, &x0, us, b.build()).unwrap();
            s.calc_diff();
            assert!(s.backward_dynamic());
            let (k, kf, dv) = (s.feedback.clone(), s.feedforward.clone(), s.dv);
            assert!(s.backward_fixed::<12, 6>());
            for t in 0..30 {
                assert!((&k[t] - &s.feedback[t]).amax() < 1e-9 * (1.0 + k[t].amax()));
                assert!((&kf[t] - &s.feedforward[t]).amax() < 1e-9 * (1.0 + kf[t].amax()));
            }
            assert!((dv.0 - s.dv.0).abs() < 1e-9 * (1.0 + dv.0.abs()));
            assert!((dv.1 - s.dv.1).abs() < 1e-9 * (1.0 + dv.1.abs()));
        }
    }
}
