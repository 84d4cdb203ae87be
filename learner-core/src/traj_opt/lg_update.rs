//! The KL-constrained update of a time-varying linear-Gaussian controller.
//!
//! Given fitted dynamics `p(x' | x, u) = N(F y + f, D)`, a quadratic cost expansion and the
//! controller `p̄(u | x) = N(K̄ x + k̄, Σ̄)` the samples came from, solve
//! `min_p E_p[Σ c]  s.t.  KL(p(τ) ‖ p̄(τ)) ≤ ε` through its Lagrangian: for a dual variable η the
//! optimum is the maximum-entropy LQR solution of the cost `C/η − log p̄(u|x)`, i.e.
//! `C̃ = C/η + M̄`, `c̃ = c/η + v̄` with `M̄ = [[K̄ᵀP̄K̄, −K̄ᵀP̄], [−P̄K̄, P̄]]`,
//! `v̄ = [K̄ᵀP̄k̄; −P̄k̄]`, `P̄ = Σ̄⁻¹`, and the new covariance is `Σ_t = Q_uu,t⁻¹`.
//! η is found by the GPS dual search: geometric bisection in the bracket `[1e-8, 1e16]`, at most a
//! factor 10 per step, until the KL is within 10 % of `ε = kl_step · step_mult · T`
//! (`shared/reference/gps_algorithm.md`, sections 2.1–2.8).
//!
//! Differences from the published code, on purpose: both Cholesky factorisations (of `Q_uu` and of
//! `Σ`) are guarded and raise η by the same rule (`η0 + 1e-4·2^j`); failure is a status, not an
//! exception; optional torque limits keep the mean action inside the box along the predicted
//! trajectory: a box QP for the mean action at the nominal state in the backward pass (zero
//! rows of `K` for clamped dimensions, as in box-DDP), and where the forward pass finds the mean
//! outside, `k` shifted onto the box. With limits the
//! trust region's reference should be the previous controller as the executor ran it, clamped:
//! [`project_into_limits`].

use nalgebra::{DMatrix, DVector};

use super::box_qp::{BoxQpSettings, BoxQpWorkspace};
use super::kernels::{cholesky_upper_small, gemm_acc};
use super::kl::kl_per_step_with_m_bar;
use super::linalg::{cholesky_in_place, dot, is_psd, symmetrize};
use super::lqr::{LqrWorkspace, transpose_into};
use super::{TrajOptError, check_len};

pub use super::linear_gaussian::{
    ActionLimits, CostExpansion, LinearGaussianController, LinearGaussianDynamics, PSD_TOL,
    TrajDistribution, TrajInfo,
};

/// Settings of the KL-constrained update (GPS defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct LgUpdateSettings {
    /// KL budget per time step (`base_kl_step`, 0.2).
    pub kl_step: f64,
    /// Step multiplier from the step-size rule (1.0).
    pub step_mult: f64,
    /// Lower end of the η bracket (1e-8).
    pub min_eta: f64,
    /// Upper end of the η bracket, and the limit of the PD repair (1e16).
    pub max_eta: f64,
    /// Dual iterations (`DGD_MAX_ITER`, 50).
    pub max_iterations: usize,
    /// Converged when `|KL − ε| < tolerance · ε` (0.1).
    pub tolerance: f64,
    /// First increment of the PD repair (1e-4; tries `η0 + 1e-4·2^j`).
    pub pd_delta0: f64,
    /// Optional torque limits on the mean action.
    pub action_limits: Option<ActionLimits>,
    /// Box-QP settings (used with limits).
    pub box_qp: BoxQpSettings,
    /// How to search for η (GPS-compatible by default).
    pub eta_search: EtaSearch,
}

/// The rule that picks the next η of the dual search.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EtaSearch {
    /// GPS's geometric bisection in `[min_eta, max_eta]`, at most a factor 10 per step
    /// (reproduces the published η sequence exactly).
    #[default]
    Gps,
    /// Safeguarded secant / false position on `log KL(log η) = log ε` (KL falls monotonically
    /// with η and is close to a power law in it), falling back to the GPS step when the secant is
    /// not informative. The band test is the same. On 144 random problems of the test suite it
    /// took 24 % fewer backward passes in total (678 vs 896), but one pass more than GPS on 13 of
    /// them, so it is not the default.
    LogSecant,
}

/// State of the log-secant search: the last point and the bracket, in `(log η, log KL − log ε)`.
#[derive(Debug, Clone, Copy, Default)]
struct LogSecant {
    last: Option<(f64, f64)>,
    lo: Option<(f64, f64)>,
    hi: Option<(f64, f64)>,
}

impl LogSecant {
    fn next(&mut self, eta: f64, kl: f64, epsilon: f64, gps_next: f64, bounds: (f64, f64)) -> f64 {
        let s = eta.ln();
        let g = kl.max(1e-300).ln() - epsilon.ln();
        if g > 0.0 {
            self.lo = Some((s, g));
        } else {
            self.hi = Some((s, g));
        }
        let last = self.last.replace((s, g));
        let (lo_b, hi_b) = (bounds.0.ln(), bounds.1.ln());
        let candidate = match (self.lo, self.hi) {
            (Some((sl, gl)), Some((sh, gh))) => {
                // False position inside the bracket, kept 10 % away from its ends.
                let x = sl - gl * (sh - sl) / (gh - gl);
                let w = sh - sl;
                x.clamp(sl + 0.1 * w, sh - 0.1 * w)
            }
            _ => match last {
                Some((s1, g1)) if (g - g1).abs() > 1e-12 => {
                    // Secant from the last two points, in the right direction, at most ×100.
                    let x = s - g * (s - s1) / (g - g1);
                    let step = (x - s).clamp(-100f64.ln(), 100f64.ln());
                    if (g > 0.0) == (step > 0.0) {
                        s + step
                    } else {
                        gps_next.ln()
                    }
                }
                _ => gps_next.ln(),
            },
        };
        if candidate.is_finite() {
            candidate.clamp(lo_b, hi_b).exp()
        } else {
            gps_next
        }
    }
}

impl Default for LgUpdateSettings {
    fn default() -> Self {
        Self {
            kl_step: 0.2,
            step_mult: 1.0,
            min_eta: 1e-8,
            max_eta: 1e16,
            max_iterations: 50,
            tolerance: 0.1,
            pd_delta0: 1e-4,
            action_limits: None,
            box_qp: BoxQpSettings::default(),
            eta_search: EtaSearch::Gps,
        }
    }
}

impl LgUpdateSettings {
    /// A builder starting from the defaults.
    pub fn builder() -> LgUpdateSettingsBuilder {
        LgUpdateSettingsBuilder { s: Self::default() }
    }

    /// Checks that every setting is in range.
    pub fn validate(&self) -> Result<(), TrajOptError> {
        let pos = |name: &'static str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(TrajOptError::Setting {
                    name,
                    reason: format!("must be finite and > 0, got {x}"),
                })
            }
        };
        pos("kl_step", self.kl_step)?;
        pos("step_mult", self.step_mult)?;
        pos("min_eta", self.min_eta)?;
        pos("max_eta", self.max_eta)?;
        pos("tolerance", self.tolerance)?;
        pos("pd_delta0", self.pd_delta0)?;
        if self.min_eta >= self.max_eta {
            return Err(TrajOptError::Setting {
                name: "min_eta",
                reason: "must be below max_eta".into(),
            });
        }
        if self.max_iterations == 0 {
            return Err(TrajOptError::Setting {
                name: "max_iterations",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// Builder of [`LgUpdateSettings`].
#[derive(Debug, Clone)]
pub struct LgUpdateSettingsBuilder {
    s: LgUpdateSettings,
}

impl LgUpdateSettingsBuilder {
    /// KL budget per time step.
    pub fn kl_step(mut self, x: f64) -> Self {
        self.s.kl_step = x;
        self
    }
    /// Step multiplier.
    pub fn step_mult(mut self, x: f64) -> Self {
        self.s.step_mult = x;
        self
    }
    /// η bracket.
    pub fn eta_bracket(mut self, min_eta: f64, max_eta: f64) -> Self {
        self.s.min_eta = min_eta;
        self.s.max_eta = max_eta;
        self
    }
    /// Dual iterations.
    pub fn max_iterations(mut self, n: usize) -> Self {
        self.s.max_iterations = n;
        self
    }
    /// Relative KL band.
    pub fn tolerance(mut self, x: f64) -> Self {
        self.s.tolerance = x;
        self
    }
    /// Torque limits on the mean action.
    pub fn action_limits(mut self, limits: ActionLimits) -> Self {
        self.s.action_limits = Some(limits);
        self
    }
    /// The η search rule.
    pub fn eta_search(mut self, rule: EtaSearch) -> Self {
        self.s.eta_search = rule;
        self
    }
    /// Validates and returns the settings.
    pub fn build(self) -> Result<LgUpdateSettings, TrajOptError> {
        self.s.validate()?;
        Ok(self.s)
    }
}

/// How an update ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LgUpdateStatus {
    /// The dual search brought the KL within the band around ε.
    Converged,
    /// A single pass at a given η succeeded (no search was asked for).
    Solved,
    /// The dual search ran out of iterations (the last controller is returned).
    MaxIterations,
    /// `Q_uu` could not be made positive definite even at the largest η.
    NotPositiveDefinite {
        /// The time step of the last failure.
        t: usize,
    },
    /// The policy covariance `Σ = Q_uu⁻¹` could not be factored even at the largest η.
    CovarianceNotPositiveDefinite {
        /// The time step of the last failure.
        t: usize,
    },
    /// The KL or the cost came out non-finite.
    NonFinite,
}

impl LgUpdateStatus {
    /// A short snake-case name for files and logs.
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::Solved => "solved",
            Self::MaxIterations => "max_iterations",
            Self::NotPositiveDefinite { .. } => "not_positive_definite",
            Self::CovarianceNotPositiveDefinite { .. } => "covariance_not_positive_definite",
            Self::NonFinite => "non_finite",
        }
    }

    /// Whether the returned controller is usable.
    pub fn is_ok(&self) -> bool {
        matches!(self, Self::Converged | Self::Solved | Self::MaxIterations)
    }
}

/// The result of an update.
#[derive(Debug, Clone, PartialEq)]
pub struct LgUpdateReport {
    /// How it ended.
    pub status: LgUpdateStatus,
    /// The new controller (the last one computed; meaningful when `status.is_ok()`).
    pub controller: LinearGaussianController,
    /// Its forward pass through the dynamics.
    pub distribution: TrajDistribution,
    /// The η of the returned controller (after any PD repair).
    pub eta: f64,
    /// The η the dual search would try next (GPS carries this over; equals `eta` when converged).
    pub next_eta: f64,
    /// `KL(p ‖ p̄)` of the returned controller.
    pub kl: f64,
    /// The KL budget ε.
    pub epsilon: f64,
    /// Laplace estimate of the expected cost of the returned controller.
    pub expected_cost: f64,
    /// Backward passes run (PD retries included).
    pub backward_passes: usize,
    /// The η of every dual iteration, in order.
    pub eta_history: Vec<f64>,
    /// Time steps whose mean action had to be projected into the torque limits in the forward pass.
    pub projected_steps: usize,
}

enum PassFail {
    Quu(usize),
    Covariance(usize),
}

/// The update solver: validated problem, precomputed `−log p̄` terms and all workspaces.
#[derive(Debug, Clone)]
pub struct LgUpdate<'a> {
    prev: &'a LinearGaussianController,
    info: &'a TrajInfo,
    settings: LgUpdateSettings,
    nx: usize,
    nu: usize,
    m_bar: Vec<DMatrix<f64>>,
    v_bar: Vec<DVector<f64>>,
    /// `log det Σ̄_t` of the previous controller, for the KL.
    prev_log_det: Vec<f64>,
    /// `F_tᵀ`, `(nx+nu) × nx`, for every pass of the search.
    ft: Vec<DMatrix<f64>>,
    lqr: LqrWorkspace,
    quu: DMatrix<f64>,
    qu_eff: DVector<f64>,
    u0: DVector<f64>,
    col: Vec<f64>,
    lo: DVector<f64>,
    hi: DVector<f64>,
    box_ws: BoxQpWorkspace,
    kt_quu: DMatrix<f64>,
    fwd: ForwardWorkspace,
    kl_steps: Vec<f64>,
    kl_r: Vec<f64>,
    nominal: Option<Vec<DVector<f64>>>,
}

impl<'a> LgUpdate<'a> {
    /// Validates the problem and the settings and allocates the workspaces.
    pub fn new(
        prev: &'a LinearGaussianController,
        info: &'a TrajInfo,
        settings: LgUpdateSettings,
    ) -> Result<Self, TrajOptError> {
        settings.validate()?;
        prev.validate()?;
        let (nx, nu, t) = (prev.nx(), prev.nu(), prev.horizon());
        if t == 0 {
            return Err(TrajOptError::Dimension {
                what: "controller".into(),
                expected: "T ≥ 1".into(),
                got: "0".into(),
            });
        }
        check_len("traj_info", info.horizon(), t)?;
        info.validate(nx, nu)?;
        for (i, s) in prev.pol_covar.iter().enumerate() {
            if !is_psd(s, PSD_TOL) {
                return Err(TrajOptError::NotPsd {
                    what: format!("prev.pol_covar[{i}]"),
                });
            }
        }
        if let Some(l) = &settings.action_limits {
            l.validate(nu)?;
        }
        let n = nx + nu;
        // M̄ = [[K̄ᵀP̄K̄, −K̄ᵀP̄], [−P̄K̄, P̄]] and v̄ = [K̄ᵀP̄k̄; −P̄k̄], with K̄ᵀP̄ = (P̄K̄)ᵀ.
        let mut m_bar = Vec::with_capacity(t);
        let mut v_bar = Vec::with_capacity(t);
        let mut pk = vec![0.0; nu * nx];
        let mut kt = vec![0.0; nx * nu];
        let mut pkk = vec![0.0; nu];
        for i in 0..t {
            let (k, kk, p) = (
                prev.feedback[i].as_slice(),
                prev.feedforward[i].as_slice(),
                prev.inv_pol_covar[i].as_slice(),
            );
            pk.fill(0.0);
            gemm_acc(false, nu, nx, nu, p, nu, k, nu, &mut pk, nu);
            transpose_into(k, nu, nx, &mut kt);
            let mut m = DMatrix::zeros(n, n);
            let ms = m.as_mut_slice();
            gemm_acc(false, nx, nx, nu, &kt, nx, &pk, nu, ms, n);
            for j in 0..nx {
                for a in 0..nu {
                    let x = -pk[j * nu + a];
                    ms[j * n + nx + a] = x;
                    ms[(nx + a) * n + j] = x;
                }
            }
            for b in 0..nu {
                ms[(nx + b) * n + nx..(nx + b + 1) * n].copy_from_slice(&p[b * nu..(b + 1) * nu]);
            }
            pkk.fill(0.0);
            gemm_acc(false, nu, 1, nu, p, nu, kk, nu, &mut pkk, nu);
            let mut v = DVector::zeros(n);
            let vs = v.as_mut_slice();
            gemm_acc(false, nx, 1, nu, &kt, nx, &pkk, nu, vs, n);
            for (d, x) in vs[nx..].iter_mut().zip(&pkk) {
                *d = -x;
            }
            m_bar.push(m);
            v_bar.push(v);
        }
        let prev_log_det = (0..t).map(|i| prev.log_det_pol_covar(i)).collect();
        let ft = info
            .dynamics
            .fm
            .iter()
            .map(|f| {
                let mut ft = DMatrix::zeros(n, nx);
                transpose_into(f.as_slice(), nx, n, ft.as_mut_slice());
                ft
            })
            .collect();
        let (lo, hi) = match &settings.action_limits {
            Some(l) => (l.lo.clone(), l.hi.clone()),
            None => (
                DVector::from_element(nu, f64::NEG_INFINITY),
                DVector::from_element(nu, f64::INFINITY),
            ),
        };
        Ok(Self {
            prev,
            info,
            settings,
            nx,
            nu,
            m_bar,
            v_bar,
            prev_log_det,
            ft,
            lqr: LqrWorkspace::new(nx, nu),
            quu: DMatrix::zeros(nu, nu),
            qu_eff: DVector::zeros(nu),
            u0: DVector::zeros(nu),
            col: vec![0.0; nu],
            lo,
            hi,
            box_ws: BoxQpWorkspace::new(nu),
            kt_quu: DMatrix::zeros(nx, nu),
            fwd: ForwardWorkspace::new(nx, nu),
            kl_steps: vec![0.0; t],
            kl_r: vec![0.0; nu],
            nominal: None,
        })
    }

    /// The horizon.
    pub fn horizon(&self) -> usize {
        self.prev.horizon()
    }

    /// Storage for a controller of this problem's size.
    pub fn new_controller(&self) -> LinearGaussianController {
        LinearGaussianController::zeros(self.nx, self.nu, self.horizon())
    }

    /// Storage for a trajectory distribution of this problem's size.
    pub fn new_distribution(&self) -> TrajDistribution {
        let n = self.nx + self.nu;
        TrajDistribution {
            mu: vec![DVector::zeros(n); self.horizon()],
            sigma: vec![DMatrix::zeros(n, n); self.horizon()],
        }
    }

    /// One backward pass at exactly this η (no repair), writing the controller into `out`.
    fn backward_once(
        &mut self,
        eta: f64,
        out: &mut LinearGaussianController,
    ) -> Result<(), PassFail> {
        let (nx, nu) = (self.nx, self.nu);
        let t_len = self.horizon();
        let limited = self.settings.action_limits.is_some() && self.nominal.is_some();
        self.lqr.reset_value();
        for t in (0..t_len).rev() {
            let dynamics =
                (t + 1 < t_len).then(|| (&self.info.dynamics.fm[t], &self.info.dynamics.fv[t]));
            self.lqr.q_function_aug(
                &self.info.cost.cm[t],
                &self.info.cost.cv[t],
                Some((eta, &self.m_bar[t], &self.v_bar[t])),
                dynamics,
                Some(&self.ft[t]),
            );
            if !self.lqr.factor_quu() {
                return Err(PassFail::Quu(t));
            }
            // Σ = Q_uu⁻¹, its upper factor, and Σ⁻¹ = Q_uu.
            out.inv_pol_covar[t].copy_from(&self.lqr.q.view((nx, nx), (nu, nu)));
            let sigma = &mut out.pol_covar[t];
            sigma.copy_from(&self.lqr.quu_inv);
            let chol = &mut out.chol_pol_covar[t];
            match cholesky_upper_small(nu, sigma.as_slice(), nu, chol.as_mut_slice()) {
                Some(true) => {}
                Some(false) => return Err(PassFail::Covariance(t)),
                None => {
                    chol.copy_from(sigma);
                    if !cholesky_in_place(chol, nu) {
                        return Err(PassFail::Covariance(t));
                    }
                    chol.transpose_mut();
                }
            }
            if limited {
                self.constrained_gains(t, &mut out.feedback[t], &mut out.feedforward[t]);
            } else {
                self.lqr
                    .gains_and_value(&mut out.feedback[t], &mut out.feedforward[t]);
            }
        }
        Ok(())
    }

    /// Box-DDP gains about the nominal state `x̄_t`: the mean action `u* = argmin` of the local
    /// model inside the limits, zero feedback on clamped dimensions, and the general value update.
    fn constrained_gains(
        &mut self,
        t: usize,
        feedback: &mut DMatrix<f64>,
        feedforward: &mut DVector<f64>,
    ) {
        let (nx, nu) = (self.nx, self.nu);
        let Some(nominal) = self.nominal.as_ref() else {
            return;
        };
        let xbar = &nominal[t];
        let q = &self.lqr.q;
        self.quu.copy_from(&q.view((nx, nx), (nu, nu)));
        self.qu_eff.copy_from(&self.lqr.qv.rows(nx, nu));
        self.qu_eff.gemv(1.0, &q.view((nx, 0), (nu, nx)), xbar, 1.0);
        // Start from the unconstrained mean action.
        self.u0.gemv(-1.0, &self.lqr.quu_inv, &self.qu_eff, 0.0);
        let _ = self.box_ws.solve(
            &self.settings.box_qp,
            &self.quu,
            &self.qu_eff,
            &self.lo,
            &self.hi,
            &self.u0,
        );
        feedback.fill(0.0);
        {
            let (idx, l) = self.box_ws.free_factor();
            let nf = idx.len();
            let col = &mut self.col[..nf];
            for j in 0..nx {
                for (a, &i) in idx.iter().enumerate() {
                    col[a] = q[(nx + i, j)];
                }
                super::linalg::cholesky_solve_slice(l, nf, col);
                for (a, &i) in idx.iter().enumerate() {
                    feedback[(i, j)] = -col[a];
                }
            }
        }
        feedforward.copy_from(self.box_ws.x());
        feedforward.gemv(-1.0, feedback, xbar, 1.0);
        // V = Q_xx + Kᵀ Q_uu K + Q_xu K + Kᵀ Q_ux,  v = q_x + Kᵀ Q_uu k + Kᵀ q_u + Q_xu k.
        let q_xu = q.view((0, nx), (nx, nu));
        self.kt_quu.gemm_tr(1.0, feedback, &self.quu, 0.0);
        let vxx = &mut self.lqr.vxx;
        vxx.copy_from(&q.view((0, 0), (nx, nx)));
        vxx.gemm(1.0, &self.kt_quu, feedback, 1.0);
        vxx.gemm(1.0, &q_xu, feedback, 1.0);
        vxx.gemm_tr(1.0, feedback, &q.view((nx, 0), (nu, nx)), 1.0);
        symmetrize(vxx);
        let vx = &mut self.lqr.vx;
        vx.copy_from(&self.lqr.qv.rows(0, nx));
        vx.gemv(1.0, &self.kt_quu, feedforward, 1.0);
        vx.gemv_tr(1.0, feedback, &self.lqr.qv.rows(nx, nu), 1.0);
        vx.gemv(1.0, &q_xu, feedforward, 1.0);
    }

    /// The backward pass at η with the GPS repair: on a non-PD factor, retry at
    /// `η0 + δ0·2^j` until `max_eta`. Returns the η used.
    pub fn backward(
        &mut self,
        eta0: f64,
        out: &mut LinearGaussianController,
    ) -> (Result<f64, LgUpdateStatus>, usize) {
        let mut eta = eta0;
        let mut delta = self.settings.pd_delta0;
        let mut passes = 0;
        loop {
            passes += 1;
            match self.backward_once(eta, out) {
                Ok(()) => return (Ok(eta), passes),
                Err(fail) => {
                    if eta >= self.settings.max_eta {
                        let status = match fail {
                            PassFail::Quu(t) => LgUpdateStatus::NotPositiveDefinite { t },
                            PassFail::Covariance(t) => {
                                LgUpdateStatus::CovarianceNotPositiveDefinite { t }
                            }
                        };
                        return (Err(status), passes);
                    }
                    eta = (eta0 + delta).min(self.settings.max_eta);
                    delta *= 2.0;
                }
            }
        }
    }

    /// The forward pass of `controller` through the dynamics into `dist`. With torque limits it
    /// also projects the controller: where the mean action leaves the box, the offending entries
    /// of `k` are shifted so that the mean is the clamped action (`K` stays), so the mean stays
    /// inside at every step. Returns the number of projected steps.
    pub fn forward(
        &mut self,
        controller: &mut LinearGaussianController,
        dist: &mut TrajDistribution,
    ) -> usize {
        let project = self.settings.action_limits.is_some();
        forward_impl(
            self.info,
            controller,
            dist,
            if project {
                Some((&self.lo, &self.hi))
            } else {
                None
            },
            &mut self.fwd,
            Some(&self.ft),
        )
    }

    /// The KL divergence of `controller` (with forward pass `dist`) from the previous controller.
    pub fn kl(&mut self, controller: &LinearGaussianController, dist: &TrajDistribution) -> f64 {
        kl_per_step_with_m_bar(
            controller,
            self.prev,
            &self.m_bar,
            &self.prev_log_det,
            dist,
            &mut self.kl_r,
            &mut self.kl_steps,
        )
    }

    /// Per-step KL of the last [`kl`](Self::kl) call.
    pub fn kl_steps(&self) -> &[f64] {
        &self.kl_steps
    }

    fn set_nominal_from(&mut self, dist: &TrajDistribution) {
        if self.settings.action_limits.is_none() {
            return;
        }
        let nx = self.nx;
        let nominal = self
            .nominal
            .get_or_insert_with(|| vec![DVector::zeros(nx); dist.mu.len()]);
        for (n, m) in nominal.iter_mut().zip(dist.mu.iter()) {
            n.copy_from(&m.rows(0, nx));
        }
    }

    fn init_nominal(&mut self) {
        if self.settings.action_limits.is_some() && self.nominal.is_none() {
            let mut prev = self.prev.clone();
            let mut dist = self.new_distribution();
            forward_impl(
                self.info,
                &mut prev,
                &mut dist,
                None,
                &mut self.fwd,
                Some(&self.ft),
            );
            self.set_nominal_from(&dist);
        }
    }

    /// One backward + forward pass at a given η (the PD repair may raise it): status `Solved`.
    pub fn solve_at(&mut self, eta: f64) -> LgUpdateReport {
        self.init_nominal();
        let mut ctrl = self.new_controller();
        let mut dist = self.new_distribution();
        let (res, passes) = self.backward(eta, &mut ctrl);
        let epsilon = self.epsilon();
        match res {
            Err(status) => self.failed(status, ctrl, dist, eta, passes, vec![eta]),
            Ok(eta) => {
                let projected = self.forward(&mut ctrl, &mut dist);
                let kl = self.kl(&ctrl, &dist);
                let expected_cost = laplace_cost(&self.info.cost, &dist);
                let status = if kl.is_finite() && expected_cost.is_finite() {
                    LgUpdateStatus::Solved
                } else {
                    LgUpdateStatus::NonFinite
                };
                LgUpdateReport {
                    status,
                    controller: ctrl,
                    distribution: dist,
                    eta,
                    next_eta: eta,
                    kl,
                    epsilon,
                    expected_cost,
                    backward_passes: passes,
                    eta_history: vec![eta],
                    projected_steps: projected,
                }
            }
        }
    }

    /// `ε = kl_step · step_mult · T`.
    pub fn epsilon(&self) -> f64 {
        self.settings.kl_step * self.settings.step_mult * self.horizon() as f64
    }

    fn failed(
        &self,
        status: LgUpdateStatus,
        controller: LinearGaussianController,
        distribution: TrajDistribution,
        eta: f64,
        passes: usize,
        eta_history: Vec<f64>,
    ) -> LgUpdateReport {
        LgUpdateReport {
            status,
            controller,
            distribution,
            eta,
            next_eta: eta,
            kl: f64::NAN,
            epsilon: self.epsilon(),
            expected_cost: f64::NAN,
            backward_passes: passes,
            eta_history,
            projected_steps: 0,
        }
    }

    /// The GPS dual search on η from `eta0` (see the module docs).
    pub fn solve(&mut self, eta0: f64) -> LgUpdateReport {
        self.init_nominal();
        let epsilon = self.epsilon();
        let (mut min_eta, mut max_eta) = (self.settings.min_eta, self.settings.max_eta);
        let mut eta = eta0;
        let mut ctrl = self.new_controller();
        let mut dist = self.new_distribution();
        let mut passes = 0;
        let mut history = Vec::new();
        let mut last = (f64::NAN, f64::NAN, 0usize);
        let mut secant = LogSecant::default();
        for _ in 0..self.settings.max_iterations {
            let (res, p) = self.backward(eta, &mut ctrl);
            passes += p;
            eta = match res {
                Ok(e) => e,
                Err(status) => return self.failed(status, ctrl, dist, eta, passes, history),
            };
            history.push(eta);
            // The nominal of the box QP stays the reference's predicted trajectory for the
            // whole search: moved to each pass's trajectory, it made the KL a function of the
            // path of the search and not of η alone, and the bisection wandered to its limit.
            let projected = self.forward(&mut ctrl, &mut dist);
            let kl = self.kl(&ctrl, &dist);
            if !kl.is_finite() {
                return self.failed(LgUpdateStatus::NonFinite, ctrl, dist, eta, passes, history);
            }
            let con = kl - epsilon;
            last = (eta, kl, projected);
            if con.abs() < self.settings.tolerance * epsilon {
                let expected_cost = laplace_cost(&self.info.cost, &dist);
                return LgUpdateReport {
                    status: LgUpdateStatus::Converged,
                    controller: ctrl,
                    distribution: dist,
                    eta,
                    next_eta: eta,
                    kl,
                    epsilon,
                    expected_cost,
                    backward_passes: passes,
                    eta_history: history,
                    projected_steps: projected,
                };
            }
            if con < 0.0 {
                max_eta = eta;
            } else {
                min_eta = eta;
            }
            let gps_next = if con < 0.0 {
                (min_eta * max_eta).sqrt().max(0.1 * max_eta)
            } else {
                (min_eta * max_eta).sqrt().min(10.0 * min_eta)
            };
            eta = match self.settings.eta_search {
                EtaSearch::Gps => gps_next,
                EtaSearch::LogSecant => secant.next(
                    eta,
                    kl,
                    epsilon,
                    gps_next,
                    (self.settings.min_eta, self.settings.max_eta),
                ),
            };
        }
        let expected_cost = laplace_cost(&self.info.cost, &dist);
        LgUpdateReport {
            status: LgUpdateStatus::MaxIterations,
            controller: ctrl,
            distribution: dist,
            eta: last.0,
            next_eta: eta,
            kl: last.1,
            epsilon,
            expected_cost,
            backward_passes: passes,
            eta_history: history,
            projected_steps: last.2,
        }
    }
}

/// Buffers of the forward pass, allocated once per problem size.
#[derive(Debug, Clone)]
struct ForwardWorkspace {
    /// `K Σ_xx`, `nu × nx`.
    ks: Vec<f64>,
    /// `Kᵀ`, `nx × nu`.
    kt: Vec<f64>,
    /// `F Σ_t`, `nx × (nx+nu)`.
    fs: Vec<f64>,
    /// `Fᵀ`, `(nx+nu) × nx`, when the caller has not transposed the dynamics.
    ft: Vec<f64>,
}

impl ForwardWorkspace {
    fn new(nx: usize, nu: usize) -> Self {
        let n = nx + nu;
        Self {
            ks: vec![0.0; nu * nx],
            kt: vec![0.0; nx * nu],
            fs: vec![0.0; nx * n],
            ft: vec![0.0; n * nx],
        }
    }
}

/// The forward pass: means, then `Σ_ux = K Σ_xx`, `Σ_uu = K Σ_xx Kᵀ + Σ_pol` and
/// `Σ_{t+1,xx} = (F Σ_t) Fᵀ + D` (upper triangle, then mirrored), into `dist`'s storage.
fn forward_impl(
    info: &TrajInfo,
    c: &mut LinearGaussianController,
    dist: &mut TrajDistribution,
    limits: Option<(&DVector<f64>, &DVector<f64>)>,
    ws: &mut ForwardWorkspace,
    f_transposed: Option<&[DMatrix<f64>]>,
) -> usize {
    let t_len = info.horizon();
    let nx = info.x0mu.len();
    let nu = c.nu();
    let n = nx + nu;
    let mut projected = 0;
    dist.mu[0].rows_mut(0, nx).copy_from(&info.x0mu);
    dist.sigma[0]
        .view_mut((0, 0), (nx, nx))
        .copy_from(&info.x0sigma);
    for t in 0..t_len {
        // Mean action, projected into the limits if asked.
        let (mu_x, mu_u) = dist.mu[t].as_mut_slice().split_at_mut(nx);
        let mut out = false;
        // μ_u = k + K μ_x, column by column (the same order of additions per entry).
        mu_u.copy_from_slice(c.feedforward[t].as_slice());
        for (kj, xj) in c.feedback[t].as_slice().chunks_exact(nu).zip(mu_x.iter()) {
            for (u, k) in mu_u.iter_mut().zip(kj) {
                *u += k * xj;
            }
        }
        for i in 0..nu {
            let mut u = mu_u[i];
            if let Some((lo, hi)) = limits
                && (u < lo[i] || u > hi[i])
            {
                let uc = u.clamp(lo[i], hi[i]);
                c.feedforward[t][i] += uc - u;
                u = uc;
                out = true;
            }
            mu_u[i] = u;
        }
        if out {
            projected += 1;
        }
        // Σ_ux = K Σ_xx, Σ_uu = K Σ_xx Kᵀ + Σ_pol (Σ_xx symmetric).
        let kf = c.feedback[t].as_slice();
        let pc = c.pol_covar[t].as_slice();
        {
            let sig = dist.sigma[t].as_mut_slice();
            let ksl = ws.ks.as_mut_slice();
            ksl.fill(0.0);
            gemm_acc(false, nu, nx, nx, kf, nu, sig, n, ksl, nu);
            for j in 0..nx {
                for a in 0..nu {
                    let x = ksl[j * nu + a];
                    sig[j * n + nx + a] = x;
                    sig[(nx + a) * n + j] = x;
                }
            }
            transpose_into(kf, nu, nx, &mut ws.kt);
            for j in 0..nu {
                sig[(nx + j) * n + nx..(nx + j) * n + n].copy_from_slice(&pc[j * nu..(j + 1) * nu]);
            }
            gemm_acc(
                false,
                nu,
                nu,
                nx,
                ksl,
                nu,
                &ws.kt,
                nx,
                &mut sig[nx * n + nx..],
                n,
            );
        }
        if t + 1 < t_len {
            let fm = &info.dynamics.fm[t];
            let (head, tail) = dist.mu.split_at_mut(t + 1);
            let mut next_mu = tail[0].rows_mut(0, nx);
            next_mu.copy_from(&info.dynamics.fv[t]);
            next_mu.gemv(1.0, fm, &head[t], 1.0);
            let (sh, st) = dist.sigma.split_at_mut(t + 1);
            // F Σ_t, then Σ_{t+1,xx} = (F Σ_t) Fᵀ + D (upper triangle, mirrored).
            let f = fm.as_slice();
            let sig = sh[t].as_slice();
            let fsl = ws.fs.as_mut_slice();
            fsl.fill(0.0);
            gemm_acc(false, nx, n, n, f, nx, sig, n, fsl, nx);
            let fts = match f_transposed {
                Some(all) => all[t].as_slice(),
                None => {
                    transpose_into(f, nx, n, &mut ws.ft);
                    ws.ft.as_slice()
                }
            };
            let next = st[0].as_mut_slice();
            let d = info.dynamics.dyn_covar[t].as_slice();
            for j in 0..nx {
                next[j * n..j * n + j + 1].copy_from_slice(&d[j * nx..j * nx + j + 1]);
            }
            gemm_acc(true, nx, nx, n, fsl, nx, fts, n, next, n);
            for j in 0..nx {
                for i in (j + 1)..nx {
                    next[j * n + i] = next[i * n + j];
                }
            }
        }
    }
    projected
}

/// The forward pass of a controller through the dynamics (no limits): the Gaussian
/// state-action marginals `N(μ_t, Σ_t)`.
pub fn forward_pass(controller: &LinearGaussianController, info: &TrajInfo) -> TrajDistribution {
    let (nx, nu, t) = (controller.nx(), controller.nu(), controller.horizon());
    let n = nx + nu;
    let mut dist = TrajDistribution {
        mu: vec![DVector::zeros(n); t],
        sigma: vec![DMatrix::zeros(n, n); t],
    };
    let mut c = controller.clone();
    forward_impl(
        info,
        &mut c,
        &mut dist,
        None,
        &mut ForwardWorkspace::new(nx, nu),
        None,
    );
    dist
}

/// The controller as the executor runs it under action limits, to first order: where its mean
/// action along its own predicted trajectory (`info`'s dynamics) leaves the box, `k` is shifted
/// so that the mean is the clamped action (the feedback stays). Returns the number of steps
/// changed.
///
/// The executor clamps every command, so a previous controller whose mean action lies beyond a
/// limit was in effect this projected one; as the reference of the KL trust region, the
/// projection keeps the constraint satisfiable (η → ∞ gives KL → 0), where the unprojected
/// controller can sit hundreds of nats away from anything inside the limits.
pub fn project_into_limits(
    controller: &mut LinearGaussianController,
    info: &TrajInfo,
    limits: &ActionLimits,
) -> usize {
    let (nx, nu, t) = (controller.nx(), controller.nu(), controller.horizon());
    let n = nx + nu;
    let mut dist = TrajDistribution {
        mu: vec![DVector::zeros(n); t],
        sigma: vec![DMatrix::zeros(n, n); t],
    };
    forward_impl(
        info,
        controller,
        &mut dist,
        Some((&limits.lo, &limits.hi)),
        &mut ForwardWorkspace::new(nx, nu),
        None,
    )
}

/// The Laplace estimate of the expected cost:
/// `Σ_t cc_t + ½ tr(Σ_t Cm_t) + ½ μ_tᵀ Cm_t μ_t + μ_tᵀ cv_t`.
pub fn laplace_cost(cost: &CostExpansion, dist: &TrajDistribution) -> f64 {
    let mut total = 0.0;
    for t in 0..cost.cm.len() {
        let (cm, mu) = (cost.cm[t].as_slice(), dist.mu[t].as_slice());
        let n = mu.len();
        // μᵀ C μ column by column, without forming C μ in a new vector.
        let quad: f64 = cm
            .chunks_exact(n)
            .zip(mu)
            .map(|(col, mj)| dot(col, mu) * mj)
            .sum();
        total += cost.cc[t]
            + 0.5 * dot(cm, dist.sigma[t].as_slice())
            + 0.5 * quad
            + dot(mu, cost.cv[t].as_slice());
    }
    total
}

/// Laplace estimate of the expected cost of `controller` under `info` (forward pass included).
pub fn estimate_cost(controller: &LinearGaussianController, info: &TrajInfo) -> f64 {
    laplace_cost(&info.cost, &forward_pass(controller, info))
}

/// The GPS step-size rule: adapt `step_mult` from predicted vs actual improvement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSizeRule {
    /// Lower limit of `step_mult` (0.01).
    pub min_step_mult: f64,
    /// Upper limit of `step_mult` (10).
    pub max_step_mult: f64,
}

impl Default for StepSizeRule {
    fn default() -> Self {
        Self {
            min_step_mult: 0.01,
            max_step_mult: 10.0,
        }
    }
}

impl StepSizeRule {
    /// The new `step_mult` from three Laplace cost estimates: `previous` (previous controller,
    /// previous dynamics and cost), `predicted` (current controller, previous dynamics and cost)
    /// and `actual` (current controller, current dynamics and cost).
    ///
    /// Modelling the improvement as `a·KL + b·KL²`, the best multiplier is
    /// `predicted_impr / (2 max(1e-4, predicted_impr − actual_impr))`, clipped to `[0.1, 5]`, then
    /// the product with `step_mult` is clipped to `[min_step_mult, max_step_mult]`.
    pub fn adjust(&self, step_mult: f64, previous: f64, predicted: f64, actual: f64) -> f64 {
        let predicted_impr = previous - predicted;
        let actual_impr = previous - actual;
        let new_mult = predicted_impr / (2.0 * (predicted_impr - actual_impr).max(1e-4));
        let new_mult = if new_mult.is_nan() {
            1.0
        } else {
            new_mult.clamp(0.1, 5.0)
        };
        (new_mult * step_mult).clamp(self.min_step_mult, self.max_step_mult)
    }
}

/// Convenience: the whole KL-constrained update (η search from `eta0`).
pub fn update(
    prev: &LinearGaussianController,
    info: &TrajInfo,
    settings: LgUpdateSettings,
    eta0: f64,
) -> Result<LgUpdateReport, TrajOptError> {
    Ok(LgUpdate::new(prev, info, settings)?.solve(eta0))
}
