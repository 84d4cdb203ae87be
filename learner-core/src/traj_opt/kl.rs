//! Closed-form KL divergence between two trajectory distributions under the same dynamics.
//!
//! Both distributions share the initial state and dynamics, so the trajectory KL is the sum over
//! time of the expected KL between the controllers' conditionals,
//! `KL_t = E_{(x,u) ~ N(μ_t, Σ_t)} [log p(u|x) − log p̄(u|x)]`, where `N(μ_t, Σ_t)` is the
//! new controller's state-action marginal from the forward pass. For a conditional
//! `u | x ~ N(K x + k, S)` and `r = u − K x − k = A y − k`, `A = [−K, I]`:
//! `E[rᵀ S⁻¹ r] = tr(S⁻¹ A Σ Aᵀ) + (A μ − k)ᵀ S⁻¹ (A μ − k)`, so
//! `KL_t = ½ (E[r̄ᵀ P̄ r̄] − E[rᵀ P r]) + ½ (log det S̄ − log det S)`, clipped at 0 as in GPS.
//!
//! Inside the η search the previous controller's term is taken from the matrix the augmented
//! cost already holds: `Āᵀ P̄ Ā = M̄` with `Ā = [−K̄, I]`, so `tr(P̄ Ā Σ Āᵀ) = ⟨M̄, Σ⟩`, one
//! Frobenius product per step instead of two small matrix products
//! (`kl_per_step_with_m_bar`, used by `LgUpdate`, which holds `M̄`).

use nalgebra::{DMatrix, DVector};

use super::kernels::gemm_acc;
use super::linalg::dot;
use super::linear_gaussian::{LinearGaussianController, TrajDistribution};

/// Buffers for the KL evaluation, allocated once per problem size.
#[derive(Debug, Clone)]
pub struct KlWorkspace {
    a: DMatrix<f64>,
    a_sigma: DMatrix<f64>,
    a_sigma_at: DMatrix<f64>,
    r: DVector<f64>,
    pr: DVector<f64>,
    neg_k: DMatrix<f64>,
    neg_kt: DMatrix<f64>,
}

impl KlWorkspace {
    /// Buffers for state dimension `nx`, control dimension `nu`.
    pub fn new(nx: usize, nu: usize) -> Self {
        let n = nx + nu;
        Self {
            a: DMatrix::zeros(nu, n),
            a_sigma: DMatrix::zeros(nu, n),
            a_sigma_at: DMatrix::zeros(nu, nu),
            r: DVector::zeros(nu),
            pr: DVector::zeros(nu),
            neg_k: DMatrix::zeros(nu, nx),
            neg_kt: DMatrix::zeros(nx, nu),
        }
    }

    /// `E[rᵀ P r]` for the conditional of `c` at step `t` under `N(mu, sigma)`.
    fn expected_quadratic(
        &mut self,
        c: &LinearGaussianController,
        t: usize,
        mu: &DVector<f64>,
        sigma: &DMatrix<f64>,
    ) -> f64 {
        let nu = c.feedforward[t].len();
        let nx = c.feedback[t].ncols();
        let n = nx + nu;
        let kf = c.feedback[t].as_slice();
        let sig = sigma.as_slice();
        // A Σ with A = [−K, I]: (AΣ)[:, j] = Σ[nx.., j] − K Σ[0..nx, j].
        let asg = self.a_sigma.as_mut_slice();
        for j in 0..n {
            asg[j * nu..(j + 1) * nu].copy_from_slice(&sig[j * n + nx..(j + 1) * n]);
        }
        let nk = self.neg_k.as_mut_slice();
        for (d, s) in nk.iter_mut().zip(kf) {
            *d = -s;
        }
        gemm_acc(false, nu, n, nx, nk, nu, sig, n, asg, nu);
        // A Σ Aᵀ = (AΣ)[:, nx..] − (AΣ)[:, ..nx] Kᵀ.
        let asa = self.a_sigma_at.as_mut_slice();
        for j in 0..nu {
            asa[j * nu..(j + 1) * nu].copy_from_slice(&asg[(nx + j) * nu..(nx + j + 1) * nu]);
        }
        let nkt = self.neg_kt.as_mut_slice();
        for a in 0..nu {
            for l in 0..nx {
                nkt[a * nx + l] = nk[l * nu + a];
            }
        }
        gemm_acc(false, nu, nu, nx, asg, nu, nkt, nx, asa, nu);
        self.a.view_mut((0, 0), (nu, nx)).copy_from(&c.feedback[t]);
        self.a.view_mut((0, 0), (nu, nx)).neg_mut();
        self.a.view_mut((0, nx), (nu, nu)).fill_with_identity();
        let p = &c.inv_pol_covar[t];
        let trace: f64 = p
            .iter()
            .zip(self.a_sigma_at.iter())
            .map(|(x, y)| x * y)
            .sum();
        self.r.copy_from(&c.feedforward[t]);
        self.r.gemv(1.0, &self.a, mu, -1.0);
        self.pr.gemv(1.0, p, &self.r, 0.0);
        trace + self.r.dot(&self.pr)
    }

    /// Per-step KL divergences `KL_t(p ‖ p̄)` into `out` (length `T`), with `dist` the
    /// state-action marginals under which to take the expectation (normally the forward pass of
    /// `new`). Returns the sum.
    pub fn kl_per_step(
        &mut self,
        new: &LinearGaussianController,
        prev: &LinearGaussianController,
        dist: &TrajDistribution,
        out: &mut [f64],
    ) -> f64 {
        self.kl_impl(new, prev, dist, out, false)
    }

    /// As [`kl_per_step`](Self::kl_per_step) when `dist` is known to be the forward pass of
    /// `new`: then `u − K x − k ~ N(0, Σ)` exactly and `E[rᵀ Σ⁻¹ r] = nu`, which halves the work.
    /// Agrees with the general form to rounding.
    pub fn kl_per_step_own_marginals(
        &mut self,
        new: &LinearGaussianController,
        prev: &LinearGaussianController,
        dist: &TrajDistribution,
        out: &mut [f64],
    ) -> f64 {
        self.kl_impl(new, prev, dist, out, true)
    }

    fn kl_impl(
        &mut self,
        new: &LinearGaussianController,
        prev: &LinearGaussianController,
        dist: &TrajDistribution,
        out: &mut [f64],
        own: bool,
    ) -> f64 {
        let mut total = 0.0;
        for (t, out_t) in out.iter_mut().enumerate().take(new.horizon()) {
            let e_new = if own {
                new.nu() as f64
            } else {
                self.expected_quadratic(new, t, &dist.mu[t], &dist.sigma[t])
            };
            let e_prev = self.expected_quadratic(prev, t, &dist.mu[t], &dist.sigma[t]);
            let kl = 0.5 * (e_prev - e_new)
                + 0.5 * (prev.log_det_pol_covar(t) - new.log_det_pol_covar(t));
            *out_t = kl.max(0.0);
            total += *out_t;
        }
        total
    }
}

/// Per-step KL divergences into `out` when `dist` is the forward pass of `new` (as
/// [`KlWorkspace::kl_per_step_own_marginals`]), with the previous controller's quadratic term
/// from precomputed matrices: `m_bar[t] = Āᵀ P̄ Ā`, `Ā = [−K̄, I]` (the `M̄` of the augmented
/// cost), and `prev_log_det[t] = log det Σ̄_t`. Then
/// `E[r̄ᵀ P̄ r̄] = ⟨M̄_t, Σ_t⟩ + r̄ᵀ P̄ r̄` with `r̄ = μ_u − K̄ μ_x − k̄`. `r` is scratch of length
/// `nu`. Returns the sum; agrees with the general form to rounding. The slices must be of the
/// problem's sizes (the caller, `LgUpdate`, sizes them once), or it panics.
///
/// Does not allocate or block.
pub(crate) fn kl_per_step_with_m_bar(
    new: &LinearGaussianController,
    prev: &LinearGaussianController,
    m_bar: &[DMatrix<f64>],
    prev_log_det: &[f64],
    dist: &TrajDistribution,
    r: &mut [f64],
    out: &mut [f64],
) -> f64 {
    let (nx, nu) = (new.nx(), new.nu());
    let r = &mut r[..nu];
    let mut total = 0.0;
    for (t, out_t) in out.iter_mut().enumerate().take(new.horizon()) {
        let trace = dot(m_bar[t].as_slice(), dist.sigma[t].as_slice());
        // r̄ = μ_u − k̄ − K̄ μ_x, column by column.
        let mu = dist.mu[t].as_slice();
        for ((ra, ua), ka) in r.iter_mut().zip(&mu[nx..]).zip(prev.feedforward[t].iter()) {
            *ra = ua - ka;
        }
        for (kj, xj) in prev.feedback[t].as_slice().chunks_exact(nu).zip(&mu[..nx]) {
            for (ra, k) in r.iter_mut().zip(kj) {
                *ra -= k * xj;
            }
        }
        let r: &[f64] = r;
        let quad: f64 = prev.inv_pol_covar[t]
            .as_slice()
            .chunks_exact(nu)
            .zip(r.iter())
            .map(|(col, rb)| dot(col, r) * rb)
            .sum();
        let kl =
            0.5 * (trace + quad - nu as f64) + 0.5 * (prev_log_det[t] - new.log_det_pol_covar(t));
        *out_t = kl.max(0.0);
        total += *out_t;
    }
    total
}

/// The total KL divergence `KL(p ‖ p̄)` between the trajectory distributions of `new` (whose
/// forward pass is `dist`) and `prev`, under the same dynamics.
pub fn traj_kl(
    new: &LinearGaussianController,
    prev: &LinearGaussianController,
    dist: &TrajDistribution,
) -> f64 {
    let mut ws = KlWorkspace::new(new.nx(), new.nu());
    let mut out = vec![0.0; new.horizon()];
    ws.kl_per_step(new, prev, dist, &mut out)
}
