//! The linear-Gaussian objects the trajectory optimisers share: the controller, the fitted
//! dynamics, the quadratic cost expansion, the trajectory distribution and the action limits.
//!
//! Plain data with their validation; the KL-constrained update ([`super::lg_update`]) and the KL
//! divergence ([`super::kl`]) both build on them.

use nalgebra::{DMatrix, DVector};

use super::linalg::{cholesky_in_place, cholesky_solve_columns, is_psd, symmetrize};
use super::{TrajOptError, check_len, check_mat, check_vec};

/// A time-varying linear-Gaussian controller `u_t = K_t x_t + k_t + R_tᵀ ε_t`, `ε_t ~ N(0, I)`,
/// in the GPS representation (no separate operating point).
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGaussianController {
    /// `K_t`, `nu × nx`.
    pub feedback: Vec<DMatrix<f64>>,
    /// `k_t`, length `nu`.
    pub feedforward: Vec<DVector<f64>>,
    /// `Σ_t`, the action noise covariance, `nu × nu`.
    pub pol_covar: Vec<DMatrix<f64>>,
    /// `R_t`, the upper Cholesky factor with `Σ_t = R_tᵀ R_t`.
    pub chol_pol_covar: Vec<DMatrix<f64>>,
    /// `Σ_t⁻¹`.
    pub inv_pol_covar: Vec<DMatrix<f64>>,
}

impl LinearGaussianController {
    /// A zero controller with identity covariance, for storage.
    pub fn zeros(nx: usize, nu: usize, t: usize) -> Self {
        Self {
            feedback: vec![DMatrix::zeros(nu, nx); t],
            feedforward: vec![DVector::zeros(nu); t],
            pol_covar: vec![DMatrix::identity(nu, nu); t],
            chol_pol_covar: vec![DMatrix::identity(nu, nu); t],
            inv_pol_covar: vec![DMatrix::identity(nu, nu); t],
        }
    }

    /// Builds a controller from gains and covariances, computing the Cholesky factor and the
    /// inverse; fails if a covariance is not positive definite.
    pub fn from_covariance(
        feedback: Vec<DMatrix<f64>>,
        feedforward: Vec<DVector<f64>>,
        pol_covar: Vec<DMatrix<f64>>,
    ) -> Result<Self, TrajOptError> {
        let mut chol = Vec::with_capacity(pol_covar.len());
        let mut inv = Vec::with_capacity(pol_covar.len());
        for (t, s) in pol_covar.iter().enumerate() {
            let nu = s.nrows();
            let mut l = s.clone();
            if s.ncols() != nu || !cholesky_in_place(&mut l, nu) {
                return Err(TrajOptError::NotPsd {
                    what: format!("pol_covar[{t}]"),
                });
            }
            let mut i = DMatrix::identity(nu, nu);
            cholesky_solve_columns(&l, nu, &mut i);
            symmetrize(&mut i);
            chol.push(l.transpose());
            inv.push(i);
        }
        let c = Self {
            feedback,
            feedforward,
            pol_covar,
            chol_pol_covar: chol,
            inv_pol_covar: inv,
        };
        c.validate()?;
        Ok(c)
    }

    /// The horizon `T`.
    pub fn horizon(&self) -> usize {
        self.feedforward.len()
    }

    /// The state dimension.
    pub fn nx(&self) -> usize {
        self.feedback.first().map_or(0, |k| k.ncols())
    }

    /// The control dimension.
    pub fn nu(&self) -> usize {
        self.feedforward.first().map_or(0, |k| k.len())
    }

    /// `log det Σ_t` from the Cholesky factor.
    pub fn log_det_pol_covar(&self, t: usize) -> f64 {
        let r = &self.chol_pol_covar[t];
        (0..r.nrows()).map(|i| r[(i, i)].ln()).sum::<f64>() * 2.0
    }

    /// Checks dimensions, finiteness, and that each Cholesky factor is upper triangular with a
    /// positive diagonal.
    pub fn validate(&self) -> Result<(), TrajOptError> {
        let (t, nx, nu) = (self.horizon(), self.nx(), self.nu());
        check_len("feedback", self.feedback.len(), t)?;
        check_len("pol_covar", self.pol_covar.len(), t)?;
        check_len("chol_pol_covar", self.chol_pol_covar.len(), t)?;
        check_len("inv_pol_covar", self.inv_pol_covar.len(), t)?;
        for i in 0..t {
            check_mat(|| format!("feedback[{i}]"), &self.feedback[i], nu, nx)?;
            check_vec(|| format!("feedforward[{i}]"), &self.feedforward[i], nu)?;
            check_mat(|| format!("pol_covar[{i}]"), &self.pol_covar[i], nu, nu)?;
            check_mat(
                || format!("chol_pol_covar[{i}]"),
                &self.chol_pol_covar[i],
                nu,
                nu,
            )?;
            check_mat(
                || format!("inv_pol_covar[{i}]"),
                &self.inv_pol_covar[i],
                nu,
                nu,
            )?;
            let r = &self.chol_pol_covar[i];
            let upper = (0..nu).all(|a| r[(a, a)] > 0.0 && (0..a).all(|b| r[(a, b)] == 0.0));
            if !upper {
                return Err(TrajOptError::NotPsd {
                    what: format!("chol_pol_covar[{i}] (upper triangular, positive diagonal)"),
                });
            }
        }
        Ok(())
    }
}

/// Fitted time-varying linear-Gaussian dynamics `x_{t+1} ~ N(F_t y_t + f_t, D_t)`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGaussianDynamics {
    /// `F_t`, `nx × (nx+nu)` (slot `T−1` unused).
    pub fm: Vec<DMatrix<f64>>,
    /// `f_t`, length `nx`.
    pub fv: Vec<DVector<f64>>,
    /// `D_t`, `nx × nx`, symmetric PSD.
    pub dyn_covar: Vec<DMatrix<f64>>,
}

/// A quadratic expansion of the cost about the origin: `c_t(y) ≈ cc_t + cv_tᵀ y + ½ yᵀ Cm_t y`.
#[derive(Debug, Clone, PartialEq)]
pub struct CostExpansion {
    /// `Cm_t`, `(nx+nu)²`, symmetric.
    pub cm: Vec<DMatrix<f64>>,
    /// `cv_t`, length `nx+nu`.
    pub cv: Vec<DVector<f64>>,
    /// `cc_t`, the constant terms.
    pub cc: Vec<f64>,
}

/// Everything the update needs about one condition: dynamics, cost, initial-state distribution.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajInfo {
    /// The fitted dynamics.
    pub dynamics: LinearGaussianDynamics,
    /// The cost expansion.
    pub cost: CostExpansion,
    /// Mean of the initial state.
    pub x0mu: DVector<f64>,
    /// Covariance of the initial state.
    pub x0sigma: DMatrix<f64>,
}

impl TrajInfo {
    /// The horizon `T`.
    pub fn horizon(&self) -> usize {
        self.cost.cm.len()
    }

    /// Checks dimensions, finiteness and that the covariances are symmetric PSD.
    pub fn validate(&self, nx: usize, nu: usize) -> Result<(), TrajOptError> {
        let t = self.horizon();
        let n = nx + nu;
        check_len("dynamics.fm", self.dynamics.fm.len(), t)?;
        check_len("dynamics.fv", self.dynamics.fv.len(), t)?;
        check_len("dynamics.dyn_covar", self.dynamics.dyn_covar.len(), t)?;
        check_len("cost.cv", self.cost.cv.len(), t)?;
        check_len("cost.cc", self.cost.cc.len(), t)?;
        for i in 0..t {
            check_mat(|| format!("dynamics.fm[{i}]"), &self.dynamics.fm[i], nx, n)?;
            check_vec(|| format!("dynamics.fv[{i}]"), &self.dynamics.fv[i], nx)?;
            check_mat(
                || format!("dynamics.dyn_covar[{i}]"),
                &self.dynamics.dyn_covar[i],
                nx,
                nx,
            )?;
            check_mat(|| format!("cost.cm[{i}]"), &self.cost.cm[i], n, n)?;
            check_vec(|| format!("cost.cv[{i}]"), &self.cost.cv[i], n)?;
            if !self.cost.cc[i].is_finite() {
                return Err(TrajOptError::NonFinite {
                    what: format!("cost.cc[{i}]"),
                });
            }
            if !is_psd(&self.dynamics.dyn_covar[i], PSD_TOL) {
                return Err(TrajOptError::NotPsd {
                    what: format!("dynamics.dyn_covar[{i}]"),
                });
            }
        }
        check_vec(|| "x0mu".into(), &self.x0mu, nx)?;
        check_mat(|| "x0sigma".into(), &self.x0sigma, nx, nx)?;
        if !is_psd(&self.x0sigma, PSD_TOL) {
            return Err(TrajOptError::NotPsd {
                what: "x0sigma".into(),
            });
        }
        Ok(())
    }
}

/// Relative tolerance of the PSD checks on input covariances (fitted covariances are PSD only up
/// to rounding: the fixture's `dyn_covar` has eigenvalues near −1e−17 relative).
pub const PSD_TOL: f64 = 1e-9;

/// The Gaussian state-action marginals `N(μ_t, Σ_t)` of a controller under the dynamics.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajDistribution {
    /// `μ_t = [μ_x; μ_u]`, length `nx+nu`.
    pub mu: Vec<DVector<f64>>,
    /// `Σ_t`, `(nx+nu)²`.
    pub sigma: Vec<DMatrix<f64>>,
}

/// Torque (action) limits `lo ≤ u ≤ hi`, per dimension.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionLimits {
    /// Lower bounds.
    pub lo: DVector<f64>,
    /// Upper bounds.
    pub hi: DVector<f64>,
}

impl ActionLimits {
    /// Symmetric limits `−b ≤ u ≤ b`.
    pub fn symmetric(b: &DVector<f64>) -> Self {
        Self {
            lo: -b,
            hi: b.clone(),
        }
    }

    pub(crate) fn validate(&self, nu: usize) -> Result<(), TrajOptError> {
        if self.lo.len() != nu || self.hi.len() != nu {
            return Err(TrajOptError::Dimension {
                what: "action limits".into(),
                expected: format!("{nu}"),
                got: format!("{}/{}", self.lo.len(), self.hi.len()),
            });
        }
        if self
            .lo
            .iter()
            .zip(self.hi.iter())
            .any(|(l, h)| l.is_nan() || h.is_nan() || l > h)
        {
            return Err(TrajOptError::Setting {
                name: "action_limits",
                reason: "need lo ≤ hi, no NaN".into(),
            });
        }
        Ok(())
    }
}
