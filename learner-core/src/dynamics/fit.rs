//! Per-time-step linear-Gaussian dynamics fits, with or without the GMM prior, and the
//! initial-state distribution.

use nalgebra::{DMatrix, DVector};

use super::DynamicsError;
use super::episodes::{population_variance, step_points, validate_episodes};
use super::linreg::{XuRegularization, condition, regularize_xu};
use super::niw::{mean_and_scatter, posterior_covariance};
use super::prior::DynamicsPriorGmm;

/// What to do with fewer episodes than the fit can determine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SmallSampleRule {
    /// Fail with [`DynamicsError::TooFewEpisodes`]: without a prior when `N < dX + dU + 1` (the
    /// `[x, u]` covariance is rank-deficient), with a prior when `N < 2` (as the published code).
    #[default]
    Reject,
    /// Fit with any `N ≥ 1`: with a prior the fit is prior-dominated; without one, it is held
    /// up by the regularisation alone (ridge regression).
    Allow,
}

/// Settings of the per-step fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitSettings {
    /// Added to the `[x, u]` block of every step's covariance (1e-6).
    pub regularization: f64,
    /// Where the regularisation goes: the diagonal (default) or every entry of the block (the
    /// published code; needed for parity with its results).
    pub xu_regularization: XuRegularization,
    /// Too few episodes: error or fit (see [`SmallSampleRule`]).
    pub small_sample: SmallSampleRule,
    /// Floor of the initial-state variances (1e-6, `initial_state_var` of the published code).
    pub initial_state_var: f64,
}

impl Default for FitSettings {
    fn default() -> Self {
        Self {
            regularization: 1e-6,
            xu_regularization: XuRegularization::Diagonal,
            small_sample: SmallSampleRule::Reject,
            initial_state_var: 1e-6,
        }
    }
}

impl FitSettings {
    /// The published code's fit: regularisation on every entry of the `[x, u]` block.
    pub fn gps_compatible() -> Self {
        Self {
            xu_regularization: XuRegularization::EveryEntry,
            ..Self::default()
        }
    }

    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), DynamicsError> {
        if !(self.regularization >= 0.0 && self.regularization.is_finite()) {
            return Err(DynamicsError::InvalidSettings {
                field: "regularization",
                reason: format!("must be finite and >= 0, got {}", self.regularization),
            });
        }
        if !(self.initial_state_var >= 0.0 && self.initial_state_var.is_finite()) {
            return Err(DynamicsError::InvalidSettings {
                field: "initial_state_var",
                reason: format!("must be finite and >= 0, got {}", self.initial_state_var),
            });
        }
        Ok(())
    }
}

/// Time-varying linear-Gaussian dynamics `x_{t+1} ~ N(fm[t] [x_t; u_t] + fv[t], dyn_covar[t])`.
///
/// `T` slots; the last (`t = T−1`) is zero, as in the published code.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGaussianDynamics {
    /// `F_t` (`dX×(dX+dU)`).
    pub fm: Vec<DMatrix<f64>>,
    /// `f_t` (`dX`).
    pub fv: Vec<DVector<f64>>,
    /// `N_t` (`dX×dX`).
    pub dyn_covar: Vec<DMatrix<f64>>,
    /// Jitter added to step `t`'s `[x, u]` block beyond the regularisation (0 unless it was not
    /// positive definite).
    pub jitter: Vec<f64>,
}

/// Fits per-step dynamics by plain linear regression (the `1/N` joint covariance of each step).
pub fn fit_lr(
    x: &[DMatrix<f64>],
    u: &[DMatrix<f64>],
    settings: &FitSettings,
) -> Result<LinearGaussianDynamics, DynamicsError> {
    fit_impl(x, u, None, settings)
}

/// Fits per-step dynamics by Bayesian linear regression with the GMM prior's normal-inverse-Wishart
/// prior for each step.
pub fn fit_lr_prior(
    x: &[DMatrix<f64>],
    u: &[DMatrix<f64>],
    prior: &DynamicsPriorGmm,
    settings: &FitSettings,
) -> Result<LinearGaussianDynamics, DynamicsError> {
    fit_impl(x, u, Some(prior), settings)
}

fn fit_impl(
    x: &[DMatrix<f64>],
    u: &[DMatrix<f64>],
    prior: Option<&DynamicsPriorGmm>,
    settings: &FitSettings,
) -> Result<LinearGaussianDynamics, DynamicsError> {
    settings.validate()?;
    let (n, t_len, dx, du) = validate_episodes(x, u)?;
    if settings.small_sample == SmallSampleRule::Reject {
        let (needed, why) = match prior {
            None => (
                dx + du + 1,
                "without a prior the [x, u] covariance needs dX + dU + 1 episodes for full rank; \
                 use a prior or SmallSampleRule::Allow",
            ),
            Some(_) => (
                2,
                "one episode has no scatter; use SmallSampleRule::Allow for a prior-dominated fit",
            ),
        };
        if n < needed {
            return Err(DynamicsError::TooFewEpisodes { n, needed, why });
        }
    }
    let nxu = dx + du;
    let mut out = LinearGaussianDynamics {
        fm: vec![DMatrix::zeros(dx, nxu); t_len],
        fv: vec![DVector::zeros(dx); t_len],
        dyn_covar: vec![DMatrix::zeros(dx, dx); t_len],
        jitter: vec![0.0; t_len],
    };
    // All steps' points, step after step, so that the prior's E-step runs once over all of them.
    let d = 2 * dx + du;
    let mut points = DMatrix::zeros(d, n * (t_len - 1));
    for t in 0..t_len - 1 {
        points
            .columns_mut(t * n, n)
            .copy_from(&step_points(x, u, t));
    }
    let priors = match prior {
        Some(p) => Some(p.eval_groups(&points, n)?),
        None => None,
    };
    for t in 0..t_len - 1 {
        let y = points.columns(t * n, n).into_owned();
        let (mu, scatter) = mean_and_scatter(&y);
        let mut sigma = match &priors {
            None => scatter / n as f64,
            Some(ps) => {
                let niw = &ps[t];
                if n as f64 + niw.n0 <= 0.0 || niw.n0.is_nan() {
                    return Err(DynamicsError::InvalidSettings {
                        field: "prior point count",
                        reason: format!(
                            "N + n0 = {} + {} is not positive (N_gmm too small for D)",
                            n, niw.n0
                        ),
                    });
                }
                posterior_covariance(niw, &mu, &scatter, n)
            }
        };
        regularize_xu(
            &mut sigma,
            nxu,
            settings.regularization,
            settings.xu_regularization,
        );
        let c = condition(&mu, &sigma, dx, du, t)?;
        out.fm[t] = c.fm;
        out.fv[t] = c.fv;
        out.dyn_covar[t] = c.covar;
        out.jitter[t] = c.jitter;
    }
    Ok(out)
}

/// Fits the initial-state distribution `(x0mu, x0sigma)` of the episodes `x`.
///
/// `x0mu` is the mean of the `x_0`, `V = diag(max(var(x_0), initial_state_var))`. With a prior
/// whose buffer is not empty, its initial-state prior `(μ0, Φ, m, n0)` is applied:
/// `x0sigma = (Φ + N V + N m/(N+m) (x0mu − μ0)(x0mu − μ0)ᵀ) / (N + n0)` with its diagonal floored
/// at `initial_state_var` again, or with
/// [`GpsQuirks::inflated_x0sigma`](super::GpsQuirks) the published
/// `V + Φ + N m/(N+m) (x0mu − μ0)(x0mu − μ0)ᵀ / (N + n0)`.
pub fn fit_initial_state(
    x: &[DMatrix<f64>],
    prior: Option<&DynamicsPriorGmm>,
    settings: &FitSettings,
) -> Result<(DVector<f64>, DMatrix<f64>), DynamicsError> {
    settings.validate()?;
    let Some(first) = x.first() else {
        return Err(DynamicsError::NoEpisodes);
    };
    let dx = first.ncols();
    for (i, xi) in x.iter().enumerate() {
        if xi.nrows() == 0 || xi.ncols() != dx {
            return Err(DynamicsError::EpisodeShape {
                what: "x",
                episode: i,
                rows: first.nrows().max(1),
                cols: dx,
                got_rows: xi.nrows(),
                got_cols: xi.ncols(),
            });
        }
        if let Some(component) = (0..dx).find(|&c| !xi[(0, c)].is_finite()) {
            return Err(DynamicsError::NonFinite {
                what: "x",
                episode: i,
                step: 0,
                component,
            });
        }
    }
    let n = x.len() as f64;
    let x0 = DMatrix::from_fn(dx, x.len(), |r, c| x[c][(0, r)]);
    let x0mu = x0.column_mean();
    let var = population_variance(&x0, &x0mu).map(|v| v.max(settings.initial_state_var));
    let v = DMatrix::from_diagonal(&var);
    let Some((niw, quirk)) =
        prior.and_then(|p| Some((p.initial_state()?, p.settings().quirks.inflated_x0sigma)))
    else {
        return Ok((x0mu, v));
    };
    if niw.mu0.len() != dx {
        return Err(DynamicsError::DimensionMismatch {
            what: "initial-state prior",
            expected: dx,
            got: niw.mu0.len(),
        });
    }
    let d = &x0mu - &niw.mu0;
    let shift = n * niw.m / (n + niw.m);
    let mut outer = &d * d.transpose() * shift;
    let sigma = if quirk {
        outer /= n + niw.n0;
        v + &niw.phi + outer
    } else {
        let mut s = (&niw.phi + v * n + outer) / (n + niw.n0);
        for i in 0..dx {
            s[(i, i)] = s[(i, i)].max(settings.initial_state_var);
        }
        s
    };
    Ok((x0mu, sigma))
}
