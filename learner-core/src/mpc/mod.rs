//! Receding-horizon MPC on a learned model (the lectures' "version 1.5"), on plain data.
//!
//! # What is here
//!
//! * [`LearnedModelData`]: the learned dynamics as plain, serialisable numbers — the Gaussian
//!   mixture over `[x_t; u_t; x_{t+1}]` of all buffered transitions (the GMM prior of the
//!   dynamics fit) and, per step, the per-step linear fit with the statistics that say where it
//!   holds ([`StepFit`]). The learner writes it into a model file after each iteration; the
//!   `learner mpc` process reads it.
//! * [`LearnedModel`] ([`model`]): a linear model `x' ≈ A x + B u + c` at any `(t, x, u)`:
//!   - **near step t's data** — the squared Mahalanobis distance of `[x; u]` from the step's
//!     `[x; u]` Gaussian at most [`ModelSettings::near_threshold`] — the **per-step fit** `F_t`,
//!     `f_t`: it was fitted on exactly that step's transitions (with the GMM as its prior), so
//!     where the arm is where the data was, it is the sharpest model there is;
//!   - **elsewhere** (a push, a payload, the planner exploring a different trajectory) the
//!     per-step fit extrapolates a linearisation beyond where it was measured, so the model is the
//!     **GMM conditioned at `(x, u)`**: the clusters' responsibilities for `[x; u]` (their
//!     marginals over `[x; u]`) weight the clusters' conditional linear regressions of `x'` on
//!     `[x; u]` — the lectures' global model, conditioned into a local one. The mixture covers all
//!     buffered data (every condition and iteration the buffer holds), so it answers where the
//!     step's own episodes never went, as well as the data anywhere allows.
//!
//!   The step's `[x; u]` Gaussian is the one the per-step fit itself conditioned (the
//!   normal-inverse-Wishart posterior's `[x; u]` block: the step's scatter plus the prior's), so
//!   "near" means "where the fit's own joint Gaussian puts its mass".
//! * The planner ([`planner`]): iLQR / box-DDP over the remaining steps `t0..T−1` of an episode
//!   on a time-indexed model ([`StepModel`]: the learned one, or any
//!   [`Dynamics`](crate::traj_opt::ilqr::Dynamics) such as the simulator's, the yardstick),
//!   warm-started from the previous plan shifted (or a given nominal), with a fixed iteration
//!   budget and the action limits, and [`planner::write_plan`] to put a plan into a
//!   [`shared_types::PolicyMsg`] (rows `t0..`).
//!
//! Nothing here does I/O: files, links and clocks are the `learner` crate's.

pub mod model;
pub mod planner;
pub mod trust;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::dynamics::episodes::step_points;
use crate::dynamics::niw::{mean_and_scatter, posterior_covariance};
use crate::dynamics::{DynamicsError, DynamicsPriorGmm, GmmState};
use crate::gps::{FittedDynamics, Trajectory};
use crate::traj_opt::TrajOptError;

pub use model::{LearnedModel, LearnedModelWork, ModelSettings, ModelUsed};
pub use planner::{Plan, PlanSettings, Planner, StepModel, TrueModel, WarmStart, write_plan};
pub use trust::{BaseStep, DataTrust, TrustWeights};

/// Errors of the MPC module: a model or a plan request that does not fit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcError {
    /// A field of a model (or of the data given to build one) is malformed.
    #[error("learned model: {field}: {reason}")]
    Invalid {
        /// The field (for example `steps[3].fm`).
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The mixture or a per-step statistic could not be computed.
    #[error("learned model: {0}")]
    Dynamics(#[from] DynamicsError),
    /// The planner refused its input.
    #[error("planner: {0}")]
    TrajOpt(#[from] TrajOptError),
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> MpcError {
    MpcError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

/// One step's linear fit and the statistics of the data it was fitted on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepFit {
    /// `F_t`, `dX×(dX+dU)`, column-major: `x_{t+1} ≈ F_t [x_t; u_t] + f_t`.
    pub fm: Vec<f64>,
    /// `f_t`, `dX`.
    pub fv: Vec<f64>,
    /// The mean of the step's `[x_t; u_t]` (`dX+dU`): the data's.
    pub mean: Vec<f64>,
    /// The covariance of the step's `[x_t; u_t]` (`(dX+dU)²`, column-major): the `[x; u]` block
    /// of the joint Gaussian the fit conditioned (the normal-inverse-Wishart posterior: the
    /// step's scatter and the prior's, over `N + n0`), which decides what is "near" the step's
    /// data.
    pub cov: Vec<f64>,
    /// The number of transitions the fit saw at this step.
    pub samples: usize,
}

/// The learned dynamics as plain data (the model file's payload; see the module doc).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnedModelData {
    /// State dimension `dX`.
    pub dx: usize,
    /// Action dimension `dU`.
    pub du: usize,
    /// The episode horizon `T` [steps].
    pub horizon: usize,
    /// The mixture over `[x_t; u_t; x_{t+1}]` (dimension `2dX + dU`).
    pub gmm: GmmState,
    /// Per-step fits of steps `0..steps.len()` (at most `T − 1`; may be empty: the mixture alone).
    pub steps: Vec<StepFit>,
}

impl LearnedModelData {
    /// The model of an iteration: the mixture of `prior` (as the fit used it) and, per step
    /// `t < T − 1`, the fit's `F_t`, `f_t` from `fitted` with the mean and the posterior
    /// covariance of `[x_t; u_t]` over `episodes` (the episodes `fitted` was fitted on, under the
    /// same `prior`: call it right after [`ConditionLearner::fit`](crate::gps::ConditionLearner::fit),
    /// with [`ConditionLearner::prior`](crate::gps::ConditionLearner::prior)).
    pub fn from_fit(
        prior: &DynamicsPriorGmm,
        fitted: &FittedDynamics,
        episodes: &[Trajectory<'_>],
    ) -> Result<Self, MpcError> {
        let gmm = prior
            .gmm()
            .ok_or_else(|| invalid("gmm", "the prior has no mixture yet (no fit ran)"))?;
        let first = episodes
            .first()
            .ok_or_else(|| invalid("episodes", "none given"))?;
        let t_len = first.x.len();
        let dx = first.x.first().map_or(0, |v| v.len());
        let du = first.u.first().map_or(0, |v| v.len());
        if t_len < 2 || dx == 0 || du == 0 {
            return Err(invalid(
                "episodes",
                format!("T = {t_len}, dX = {dx}, dU = {du} (need T ≥ 2, dX, dU ≥ 1)"),
            ));
        }
        let to_matrix = |rows: &[DVector<f64>], d: usize, what: &str, i: usize| {
            if rows.len() != t_len || rows.iter().any(|r| r.len() != d) {
                return Err(invalid(
                    format!("episodes[{i}].{what}"),
                    format!("not {t_len} vectors of {d}"),
                ));
            }
            Ok(DMatrix::from_fn(t_len, d, |t, j| rows[t][j]))
        };
        let mut xs = Vec::with_capacity(episodes.len());
        let mut us = Vec::with_capacity(episodes.len());
        for (i, e) in episodes.iter().enumerate() {
            xs.push(to_matrix(e.x, dx, "x", i)?);
            us.push(to_matrix(e.u, du, "u", i)?);
        }
        let dyn_ = &fitted.dynamics;
        let n = dx + du;
        if dyn_.fm.len() < t_len - 1 || dyn_.fv.len() < t_len - 1 {
            return Err(invalid(
                "fitted.dynamics",
                format!(
                    "{} steps, the episodes need {}",
                    dyn_.fm.len().min(dyn_.fv.len()),
                    t_len - 1
                ),
            ));
        }
        let d = 2 * dx + du;
        let ne = episodes.len();
        let mut points = DMatrix::zeros(d, ne * (t_len - 1));
        for t in 0..t_len - 1 {
            points
                .columns_mut(t * ne, ne)
                .copy_from(&step_points(&xs, &us, t));
        }
        let priors = prior.eval_groups(&points, ne)?;
        let mut steps = Vec::with_capacity(t_len - 1);
        for (t, niw) in priors.iter().enumerate().take(t_len - 1) {
            let y = points.columns(t * ne, ne).into_owned();
            let (mu, scatter) = mean_and_scatter(&y);
            let sigma = posterior_covariance(niw, &mu, &scatter, ne);
            if dyn_.fm[t].shape() != (dx, n) || dyn_.fv[t].len() != dx {
                return Err(invalid(
                    format!("fitted.dynamics.fm[{t}]"),
                    format!("not {dx}×{n}"),
                ));
            }
            steps.push(StepFit {
                fm: dyn_.fm[t].as_slice().to_vec(),
                fv: dyn_.fv[t].as_slice().to_vec(),
                mean: mu.rows(0, n).iter().copied().collect(),
                cov: sigma.view((0, 0), (n, n)).iter().copied().collect(),
                samples: ne,
            });
        }
        let data = Self {
            dx,
            du,
            horizon: t_len,
            gmm: gmm.state(),
            steps,
        };
        data.validate()?;
        Ok(data)
    }

    /// The mixture alone (no per-step fits): the global model of `prior` for episodes of
    /// `horizon` steps.
    pub fn global(
        prior: &DynamicsPriorGmm,
        dx: usize,
        du: usize,
        horizon: usize,
    ) -> Result<Self, MpcError> {
        let gmm = prior
            .gmm()
            .ok_or_else(|| invalid("gmm", "the prior has no mixture yet (no fit ran)"))?;
        let data = Self {
            dx,
            du,
            horizon,
            gmm: gmm.state(),
            steps: Vec::new(),
        };
        data.validate()?;
        Ok(data)
    }

    /// Checks dimensions and finiteness of every field (the mixture's positive definiteness is
    /// checked when a [`LearnedModel`] is built from it).
    pub fn validate(&self) -> Result<(), MpcError> {
        let (dx, du) = (self.dx, self.du);
        if dx == 0 || du == 0 {
            return Err(invalid("dx/du", format!("dX = {dx}, dU = {du} (need ≥ 1)")));
        }
        if self.horizon < 2 {
            return Err(invalid(
                "horizon",
                format!("{} (need at least 2 steps)", self.horizon),
            ));
        }
        let n = dx + du;
        let d = 2 * dx + du;
        let g = &self.gmm;
        let k = g.mu.len();
        if k == 0 || g.sigma.len() != k || g.logmass.len() != k {
            return Err(invalid(
                "gmm",
                format!(
                    "{k} means, {} covariances, {} log-masses (must be equal and > 0)",
                    g.sigma.len(),
                    g.logmass.len()
                ),
            ));
        }
        for i in 0..k {
            check(&format!("gmm.mu[{i}]"), &g.mu[i], d)?;
            check(&format!("gmm.sigma[{i}]"), &g.sigma[i], d * d)?;
        }
        check("gmm.logmass", &g.logmass, k)?;
        if self.steps.len() > self.horizon - 1 {
            return Err(invalid(
                "steps",
                format!(
                    "{} fits for a horizon of {} (at most T − 1 transitions)",
                    self.steps.len(),
                    self.horizon
                ),
            ));
        }
        for (t, s) in self.steps.iter().enumerate() {
            check(&format!("steps[{t}].fm"), &s.fm, dx * n)?;
            check(&format!("steps[{t}].fv"), &s.fv, dx)?;
            check(&format!("steps[{t}].mean"), &s.mean, n)?;
            check(&format!("steps[{t}].cov"), &s.cov, n * n)?;
        }
        Ok(())
    }
}

fn check(field: &str, v: &[f64], len: usize) -> Result<(), MpcError> {
    if v.len() != len {
        return Err(invalid(
            field,
            format!("{} numbers, expected {len}", v.len()),
        ));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(invalid(field, format!("entry {i} is {}", v[i])));
    }
    Ok(())
}

#[cfg(test)]
mod tests;
