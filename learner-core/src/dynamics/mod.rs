//! Dynamics learning: per-time-step linear-Gaussian fits with a GMM prior.
//!
//! From `N` recorded episodes (states `x_t`, actions `u_t`, `t = 0..T`) this module fits, for every
//! step `t < T-1`, the local model
//!
//! ```text
//! p(x_{t+1} | x_t, u_t) = N(F_t [x_t; u_t] + f_t, N_t)
//! ```
//!
//! by conditioning a joint Gaussian over `y = [x_t; u_t; x_{t+1}]` (dimension `D = 2dX + dU`):
//! with the joint mean `μ` and covariance `Σ`, split into the `xu` block and the `x'` block,
//!
//! ```text
//! F_t = Σ_{x',xu} Σ_{xu,xu}⁻¹,   f_t = μ_{x'} − F_t μ_{xu},   N_t = Σ_{x'x'} − F_t Σ_{xu,xu} F_tᵀ.
//! ```
//!
//! * Without a prior ([`fit_lr`]), `Σ` is the empirical `1/N` covariance of the `N` points of step `t`
//!   ("Version 1.0" of the lectures).
//! * With a normal-inverse-Wishart prior `(μ0, Φ, m, n0)` ([`fit_lr_prior`], "Version 2.0"), `Σ` is
//!   the posterior covariance `(Φ + S + N m/(N+m) (μ̂−μ0)(μ̂−μ0)ᵀ) / (N + n0)` with the empirical
//!   scatter `S` and mean `μ̂` (see [`niw`]).
//! * The prior of step `t` comes from a Gaussian mixture over all buffered `(x, u, x')` tuples
//!   ([`DynamicsPriorGmm`], fitted by EM in [`gmm`]): the mixture is moment-matched to one Gaussian
//!   under the responsibilities of step `t`'s points, and counts as about one pseudo-sample
//!   (`strength`).
//!
//! In both cases a configurable `regularization` is added to the `xu` block: to its diagonal by
//! default, or — to reproduce the published code, which does this — to every entry of the block
//! ([`XuRegularization`]).
//!
//! # Data layout
//!
//! Episodes are passed as slices of matrices, one per episode: `x[i]` is `T×dX` (row `t` is
//! `x_tᵀ`), `u[i]` is `T×dU`. Every episode has the same `T`. Results are per step, `T` slots, the
//! last (`t = T−1`) left at zero as in the published code.
//!
//! # Use from a learning loop
//!
//! ```
//! use learner_core::dynamics::{
//!     DynamicsPriorGmm, FitSettings, PriorGmmSettings, fit_initial_state, fit_lr_prior,
//! };
//! use nalgebra::DMatrix;
//!
//! // One iteration's episodes: T = 10 steps of dX = 2 states and dU = 1 action each.
//! let x: Vec<DMatrix<f64>> = (0..5)
//!     .map(|i| DMatrix::from_fn(10, 2, |t, j| ((i * 10 + t) as f64 * 0.37 + j as f64).sin()))
//!     .collect();
//! let u: Vec<DMatrix<f64>> = (0..5)
//!     .map(|i| DMatrix::from_fn(10, 1, |t, _| ((i * 10 + t) as f64 * 0.71).cos()))
//!     .collect();
//!
//! let mut prior = DynamicsPriorGmm::new(PriorGmmSettings {
//!     max_clusters: 2,
//!     ..PriorGmmSettings::default()
//! })?;
//! let report = prior.update(&x, &u)?; // EM, warm-started from the last iteration's mixture
//! let settings = FitSettings::default();
//! let dynamics = fit_lr_prior(&x, &u, &prior, &settings)?;
//! let (x0mu, x0sigma) = fit_initial_state(&x, Some(&prior), &settings)?;
//! assert_eq!(dynamics.fm.len(), 10); // T slots, the last one zero
//! assert_eq!(dynamics.fm[0].shape(), (2, 3)); // dX × (dX + dU)
//! assert_eq!((x0mu.len(), x0sigma.shape()), (2, (2, 2)));
//! assert!(report.iterations >= 1);
//! # Ok::<(), learner_core::dynamics::DynamicsError>(())
//! ```
//!
//! # Key design decision
//!
//! The published code's quirks (a 19-trajectory buffer for `max_samples = 20`, a stale GMM point
//! count, an `(1 + dX)`-inflated initial-state covariance) are reproduced only behind explicit flags
//! ([`GpsQuirks`]), and so is its regularisation of every entry of the `[x, u]` block rather than
//! its diagonal ([`XuRegularization::EveryEntry`], [`FitSettings::gps_compatible`]); the defaults
//! are the corrected behaviour. With the quirk, the fit reproduces the peer's fixture to 3e-12
//! with the stored GMM; with the diagonal regularisation it differs from it by up to 60 %
//! in directions the five episodes do not determine (the predictions on the data agree).
//!
//! | behaviour | default (corrected) | parity switch (published code) |
//! | --- | --- | --- |
//! | regularisation of the `[x, u]` block | `reg · I` | [`XuRegularization::EveryEntry`]: `reg · 11ᵀ` |
//! | trajectory buffer for `max_samples = M` | `M` trajectories | [`GpsQuirks::buffer_off_by_one`]: `M − 1` |
//! | `N_gmm` in the prior's pseudo-counts | current point count | [`GpsQuirks::stale_point_count`]: count at the last re-initialisation |
//! | initial-state covariance with the prior | `(Φ + N V + …)/(N + n0)`, floored | [`GpsQuirks::inflated_x0sigma`]: `V + Φ + …/(N + n0)` |
//! | new mixture | k-means++ seeding | [`GmmInit::RandomLabels`] (numpy's stream cannot be matched anyway) |
//! | `[x, u]` block not PD | growing diagonal jitter, reported | (the published code fails or returns NaN) |
//!
//! [`FitSettings::gps_compatible`] and [`PriorGmmSettings::gps_examples`] switch them all on.
//!
//! The E-step of EM is one blocked triangular product per cluster, `Z = L⁻¹ (X − μ 1ᵀ)` with the
//! inverse Cholesky factor, over all points at once (matrix–matrix products), which is where its
//! time goes; the per-step fit evaluates the prior with one E-step over all steps' points.

pub mod episodes;
mod fastexp;
pub mod fit;
pub mod gmm;
pub mod linreg;
pub mod niw;
pub mod prior;

pub use episodes::validate_episodes;
pub use fit::{
    FitSettings, LinearGaussianDynamics, SmallSampleRule, fit_initial_state, fit_lr, fit_lr_prior,
};
pub use gmm::{Gmm, GmmInit, GmmReport, GmmSettings, GmmState, GmmStatus};
pub use linreg::XuRegularization;
pub use niw::NiwPrior;
pub use prior::{DynamicsPriorGmm, GpsQuirks, PriorGmmSettings, PriorState};

/// Errors of dynamics fitting: bad data, bad settings, or numerics that cannot proceed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    /// No episodes were given.
    #[error("no episodes given")]
    NoEpisodes,
    /// The number of state and action episodes differ.
    #[error("{x} state episodes but {u} action episodes")]
    EpisodeCountMismatch {
        /// Number of state episodes.
        x: usize,
        /// Number of action episodes.
        u: usize,
    },
    /// An episode's matrix has the wrong shape.
    #[error("episode {episode}: {what} is {got_rows}×{got_cols}, expected {rows}×{cols} (T×d)")]
    EpisodeShape {
        /// `"x"` or `"u"`.
        what: &'static str,
        /// Episode index.
        episode: usize,
        /// Expected rows (T).
        rows: usize,
        /// Expected columns (dX or dU).
        cols: usize,
        /// Rows found.
        got_rows: usize,
        /// Columns found.
        got_cols: usize,
    },
    /// Episodes are too short to give a transition (T < 2).
    #[error("episodes have T = {t} steps, at least 2 are needed for a transition")]
    TooShort {
        /// The horizon found.
        t: usize,
    },
    /// A NaN or infinity in the data.
    #[error("non-finite {what} in episode {episode}, step {step}, component {component}")]
    NonFinite {
        /// `"x"` or `"u"`.
        what: &'static str,
        /// Episode index.
        episode: usize,
        /// Time step.
        step: usize,
        /// Component index within x_t or u_t.
        component: usize,
    },
    /// Too few episodes for the requested fit (see [`SmallSampleRule`]).
    #[error("{n} episodes are too few: {needed} needed ({why})")]
    TooFewEpisodes {
        /// Episodes given.
        n: usize,
        /// Episodes needed.
        needed: usize,
        /// Why that many.
        why: &'static str,
    },
    /// A setting is out of range.
    #[error("invalid setting {field}: {reason}")]
    InvalidSettings {
        /// The setting.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A prior or GMM does not match the data dimension.
    #[error("{what} has dimension {got}, the data has {expected}")]
    DimensionMismatch {
        /// Which object.
        what: &'static str,
        /// The data's dimension.
        expected: usize,
        /// The object's dimension.
        got: usize,
    },
    /// A GMM component covariance is not symmetric positive definite.
    #[error("GMM cluster {cluster}: covariance is not positive definite")]
    ClusterNotPositiveDefinite {
        /// The cluster index.
        cluster: usize,
    },
    /// A GMM parameter is malformed (non-finite mean, weights that do not normalise, …).
    #[error("GMM: {reason}")]
    InvalidGmm {
        /// What is wrong.
        reason: String,
    },
    /// The `[x, u]` block of step `step` stayed indefinite even after adding jitter.
    #[error("step {step}: the [x, u] covariance block is not positive definite even with jitter")]
    NotPositiveDefinite {
        /// The time step.
        step: usize,
    },
}
