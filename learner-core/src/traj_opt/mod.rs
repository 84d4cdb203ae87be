//! Trajectory optimisation: LQR, the KL-constrained linear-Gaussian update, constrained iLQR.
//!
//! The maths follows the model-based RL / guided-policy-search lectures, with `y_t = [x_t; u_t]`,
//! time-varying affine dynamics `x_{t+1} = F_t y_t + f_t` and quadratic costs with cross terms
//! `c_t(y) = ½ yᵀ C_t y + yᵀ c_t`:
//!
//! - [`lqr`]: the Riccati backward recursion and the forward rollout (exact for LQ problems);
//! - [`lg_update`]: the KL-constrained update of a time-varying linear-Gaussian controller on
//!   fitted linear-Gaussian dynamics (η-augmented cost, maximum-entropy covariance `Σ = Q_uu⁻¹`,
//!   forward pass of the trajectory distribution, the dual search on η, the Laplace cost estimate
//!   and the step-size rule), optionally inside torque limits;
//! - [`linear_gaussian`]: the controller, dynamics, cost expansion and trajectory distribution
//!   the optimisers share;
//! - [`kl`]: the closed-form KL divergence between two trajectory distributions;
//! - [`box_qp`]: the projected-Newton box-constrained QP used per time step for hard torque limits;
//! - [`ilqr`]: iLQR / box-DDP for a known nonlinear model behind the [`ilqr::Dynamics`] and
//!   [`crate::cost::Cost`] traits (line search, Levenberg–Marquardt schedule);
//! - [`constrained`]: linear state constraints (joint limits) over the horizon by a sequential
//!   sparse QP solved with clarabel, warm-started by box-DDP;
//! - [`models`]: small test plants with analytic derivatives (pendulum, planar 2-link arm);
//! - [`kernels`], [`linalg`]: the small dense kernels (register-tiled GEMM with a run-time AVX2+FMA
//!   path, guarded Cholesky), and a private size-specialised Riccati step for `nx = 12`,
//!   `nu = 6` (the Jaco 2) that `lqr` and `lg_update` take at that size; [`testing`]: seeded
//!   random problems for tests and benchmarks.
//!
//! The learning loop calls [`lg_update::LgUpdate::new`] then [`lg_update::LgUpdate::solve`] (η
//! search from the η carried over) per condition, [`lg_update::estimate_cost`] for the three
//! Laplace estimates and [`lg_update::StepSizeRule::adjust`] for `step_mult`; known-model
//! planning uses [`ilqr::Ilqr`] or, with joint limits, [`constrained::solve_constrained`].
//!
//! Key design decision: dynamic-size nalgebra matrices with workspaces allocated once per problem
//! (the learner sizes are only known at run time); the per-step kernels write into preallocated
//! buffers. Solvers return a report with a status when the numerics ran but failed, and
//! [`TrajOptError`] only for malformed input.

// Index loops mirror the maths (sums over i, j, k) in the small dense kernels.
#![allow(clippy::needless_range_loop)]

pub mod box_qp;
pub mod constrained;
mod fixed;
pub mod ilqr;
pub mod kernels;
pub mod kl;
pub mod lg_update;
pub mod linalg;
pub mod linear_gaussian;
pub mod lqr;
pub mod models;
pub mod testing;

/// Malformed input to a trajectory optimiser (wrong dimensions, non-finite values, bad settings).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajOptError {
    /// An array has the wrong dimensions.
    #[error("{what}: expected {expected}, got {got}")]
    Dimension {
        /// Which array (for example `"fm[3]"`).
        what: String,
        /// The expected shape, as text.
        expected: String,
        /// The shape found.
        got: String,
    },
    /// An input holds NaN or infinity.
    #[error("{what}: non-finite value")]
    NonFinite {
        /// Which array.
        what: String,
    },
    /// A setting is out of its range.
    #[error("setting {name}: {reason}")]
    Setting {
        /// The setting.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A covariance is not positive semi-definite.
    #[error("{what}: not a symmetric positive semi-definite matrix")]
    NotPsd {
        /// Which array.
        what: String,
    },
}

pub(crate) fn check_mat(
    what: impl Fn() -> String,
    m: &nalgebra::DMatrix<f64>,
    r: usize,
    c: usize,
) -> Result<(), TrajOptError> {
    if m.nrows() != r || m.ncols() != c {
        return Err(TrajOptError::Dimension {
            what: what(),
            expected: format!("{r}×{c}"),
            got: format!("{}×{}", m.nrows(), m.ncols()),
        });
    }
    if !m.as_slice().iter().all(|x| x.is_finite()) {
        return Err(TrajOptError::NonFinite { what: what() });
    }
    Ok(())
}

pub(crate) fn check_vec(
    what: impl Fn() -> String,
    v: &nalgebra::DVector<f64>,
    n: usize,
) -> Result<(), TrajOptError> {
    if v.len() != n {
        return Err(TrajOptError::Dimension {
            what: what(),
            expected: format!("{n}"),
            got: format!("{}", v.len()),
        });
    }
    if !v.as_slice().iter().all(|x| x.is_finite()) {
        return Err(TrajOptError::NonFinite { what: what() });
    }
    Ok(())
}

pub(crate) fn check_len(what: &str, len: usize, t: usize) -> Result<(), TrajOptError> {
    if len != t {
        return Err(TrajOptError::Dimension {
            what: what.into(),
            expected: format!("{t} time steps"),
            got: format!("{len}"),
        });
    }
    Ok(())
}
