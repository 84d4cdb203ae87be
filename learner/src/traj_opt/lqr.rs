//! LQR for time-varying affine dynamics and quadratic costs with cross terms.
//!
//! Problem (horizon `T`, `y_t = [x_t; u_t]`, `n = nx + nu`):
//!
//! ```text
//! min  Σ_{t<T} ½ y_tᵀ C_t y_t + y_tᵀ c_t     s.t.  x_{t+1} = F_t y_t + f_t,  x_0 given.
//! ```
//!
//! Backward recursion, with `V_T = 0`, `v_T = 0`:
//! `Q_t = C_t + F_tᵀ V_{t+1} F_t`, `q_t = c_t + F_tᵀ (V_{t+1} f_t + v_{t+1})`,
//! `K_t = −Q_uu⁻¹ Q_ux`, `k_t = −Q_uu⁻¹ q_u`, `V_t = Q_xx + Q_xu K_t`, `v_t = q_x + Q_xu k_t`.
//! The dynamics of the last step (`F_{T−1}`, `f_{T−1}`) are not used, as in GPS.

use nalgebra::{DMatrix, DVector};

use super::linalg::{cholesky_in_place, cholesky_solve_columns, cholesky_solve_vector, symmetrize};
use super::{TrajOptError, check_len, check_mat, check_vec};

/// A time-varying LQ problem: affine dynamics and quadratic costs, one entry per time step.
#[derive(Debug, Clone, PartialEq)]
pub struct LqrProblem {
    /// State dimension.
    pub nx: usize,
    /// Control dimension.
    pub nu: usize,
    /// `F_t`, `nx × (nx+nu)`, `T` entries (the last one is not used).
    pub fm: Vec<DMatrix<f64>>,
    /// `f_t`, length `nx`, `T` entries (the last one is not used).
    pub fv: Vec<DVector<f64>>,
    /// `C_t`, `(nx+nu) × (nx+nu)`, symmetric, `T` entries.
    pub cm: Vec<DMatrix<f64>>,
    /// `c_t`, length `nx+nu`, `T` entries.
    pub cv: Vec<DVector<f64>>,
}

impl LqrProblem {
    /// The horizon `T`.
    pub fn horizon(&self) -> usize {
        self.cm.len()
    }

    /// Checks dimensions and finiteness of every array.
    pub fn validate(&self) -> Result<(), TrajOptError> {
        let t = self.horizon();
        let (nx, n) = (self.nx, self.nx + self.nu);
        if t == 0 {
            return Err(TrajOptError::Dimension {
                what: "cm".into(),
                expected: "at least one time step".into(),
                got: "0".into(),
            });
        }
        check_len("fm", self.fm.len(), t)?;
        check_len("fv", self.fv.len(), t)?;
        check_len("cv", self.cv.len(), t)?;
        for i in 0..t {
            check_mat(|| format!("fm[{i}]"), &self.fm[i], nx, n)?;
            check_vec(|| format!("fv[{i}]"), &self.fv[i], nx)?;
            check_mat(|| format!("cm[{i}]"), &self.cm[i], n, n)?;
            check_vec(|| format!("cv[{i}]"), &self.cv[i], n)?;
        }
        Ok(())
    }
}

/// The outcome of an LQR backward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LqrStatus {
    /// Every `Q_uu` was positive definite; the gains are the unique optimum.
    Solved,
    /// `Q_uu` at this time step was not positive definite (the problem is not strictly convex in u).
    NotPositiveDefinite {
        /// The time step.
        t: usize,
    },
}

/// Gains and value function of an LQR backward pass.
#[derive(Debug, Clone, PartialEq)]
pub struct LqrSolution {
    /// `K_t`, `nu × nx`.
    pub feedback: Vec<DMatrix<f64>>,
    /// `k_t`, length `nu`.
    pub feedforward: Vec<DVector<f64>>,
    /// `V_t`, the quadratic term of the cost-to-go at `t`, `nx × nx`.
    pub vxx: Vec<DMatrix<f64>>,
    /// `v_t`, the linear term of the cost-to-go at `t`.
    pub vx: Vec<DVector<f64>>,
}

impl LqrSolution {
    /// Zeroed storage for horizon `t`.
    pub fn zeros(nx: usize, nu: usize, t: usize) -> Self {
        Self {
            feedback: vec![DMatrix::zeros(nu, nx); t],
            feedforward: vec![DVector::zeros(nu); t],
            vxx: vec![DMatrix::zeros(nx, nx); t],
            vx: vec![DVector::zeros(nx); t],
        }
    }
}

/// Buffers for one backward step, allocated once per problem size.
#[derive(Debug, Clone)]
pub struct LqrWorkspace {
    pub(crate) nx: usize,
    pub(crate) nu: usize,
    /// `Q_t`, `(nx+nu)²`.
    pub(crate) q: DMatrix<f64>,
    /// `q_t`.
    pub(crate) qv: DVector<f64>,
    /// `V_{t+1} F_t`.
    pub(crate) vf: DMatrix<f64>,
    /// `V_{t+1} f_t + v_{t+1}`.
    pub(crate) w: DVector<f64>,
    /// Cholesky factor of `Q_uu` (lower).
    pub(crate) quu_chol: DMatrix<f64>,
    /// `V_{t+1}` on entry of a step, `V_t` on exit.
    pub(crate) vxx: DMatrix<f64>,
    /// `v_{t+1}` on entry of a step, `v_t` on exit.
    pub(crate) vx: DVector<f64>,
}

impl LqrWorkspace {
    /// Buffers for state dimension `nx` and control dimension `nu`.
    pub fn new(nx: usize, nu: usize) -> Self {
        let n = nx + nu;
        Self {
            nx,
            nu,
            q: DMatrix::zeros(n, n),
            qv: DVector::zeros(n),
            vf: DMatrix::zeros(nx, n),
            w: DVector::zeros(nx),
            quu_chol: DMatrix::zeros(nu, nu),
            vxx: DMatrix::zeros(nx, nx),
            vx: DVector::zeros(nx),
        }
    }

    /// Resets the carried value function to zero (the terminal condition).
    pub(crate) fn reset_value(&mut self) {
        self.vxx.fill(0.0);
        self.vx.fill(0.0);
    }

    /// Forms `Q_t`, `q_t` from the cost `C_t`, `c_t`, the dynamics (none at the last step) and
    /// the carried `V_{t+1}`, `v_{t+1}`; symmetrises `Q_t`.
    pub(crate) fn q_function(
        &mut self,
        cm: &DMatrix<f64>,
        cv: &DVector<f64>,
        dynamics: Option<(&DMatrix<f64>, &DVector<f64>)>,
    ) {
        self.q.copy_from(cm);
        self.qv.copy_from(cv);
        if let Some((fm, fv)) = dynamics {
            self.vf.gemm(1.0, &self.vxx, fm, 0.0);
            self.q.gemm_tr(1.0, fm, &self.vf, 1.0);
            self.w.copy_from(&self.vx);
            self.w.gemv(1.0, &self.vxx, fv, 1.0);
            self.qv.gemv_tr(1.0, fm, &self.w, 1.0);
        }
        symmetrize(&mut self.q);
    }

    /// Factors `Q_uu` into `quu_chol`; `false` if it is not positive definite.
    pub(crate) fn factor_quu(&mut self) -> bool {
        let (nx, nu) = (self.nx, self.nu);
        self.quu_chol.copy_from(&self.q.view((nx, nx), (nu, nu)));
        cholesky_in_place(&mut self.quu_chol, nu)
    }

    /// With `Q_uu` factored: `K = −Q_uu⁻¹ Q_ux`, `k = −Q_uu⁻¹ q_u`, and the value function
    /// `V = Q_xx + Q_xu K` (symmetrised), `v = q_x + Q_xu k` into the carried buffers.
    pub(crate) fn gains_and_value(
        &mut self,
        feedback: &mut DMatrix<f64>,
        feedforward: &mut DVector<f64>,
    ) {
        let (nx, nu) = (self.nx, self.nu);
        feedback.copy_from(&self.q.view((nx, 0), (nu, nx)));
        cholesky_solve_columns(&self.quu_chol, nu, feedback);
        feedback.neg_mut();
        feedforward.copy_from(&self.qv.rows(nx, nu));
        cholesky_solve_vector(&self.quu_chol, nu, feedforward);
        feedforward.neg_mut();
        self.vxx.copy_from(&self.q.view((0, 0), (nx, nx)));
        self.vxx
            .gemm(1.0, &self.q.view((0, nx), (nx, nu)), feedback, 1.0);
        symmetrize(&mut self.vxx);
        self.vx.copy_from(&self.qv.rows(0, nx));
        self.vx
            .gemv(1.0, &self.q.view((0, nx), (nx, nu)), feedforward, 1.0);
    }
}

/// Runs the LQR backward pass into `solution` (sized by [`LqrSolution::zeros`]).
///
/// The problem must have passed [`LqrProblem::validate`]. Allocates nothing.
pub fn backward(
    problem: &LqrProblem,
    ws: &mut LqrWorkspace,
    solution: &mut LqrSolution,
) -> LqrStatus {
    let t_len = problem.horizon();
    ws.reset_value();
    for t in (0..t_len).rev() {
        let dynamics = (t + 1 < t_len).then(|| (&problem.fm[t], &problem.fv[t]));
        ws.q_function(&problem.cm[t], &problem.cv[t], dynamics);
        if !ws.factor_quu() {
            return LqrStatus::NotPositiveDefinite { t };
        }
        ws.gains_and_value(&mut solution.feedback[t], &mut solution.feedforward[t]);
        solution.vxx[t].copy_from(&ws.vxx);
        solution.vx[t].copy_from(&ws.vx);
    }
    LqrStatus::Solved
}

/// Solves an LQ problem: validates it, then runs the backward pass.
pub fn solve(problem: &LqrProblem) -> Result<(LqrStatus, LqrSolution), TrajOptError> {
    problem.validate()?;
    let mut ws = LqrWorkspace::new(problem.nx, problem.nu);
    let mut sol = LqrSolution::zeros(problem.nx, problem.nu, problem.horizon());
    let status = backward(problem, &mut ws, &mut sol);
    Ok((status, sol))
}

/// Rolls the affine law `u_t = K_t x_t + k_t` through the dynamics from `x0`; returns the states
/// `x_0 … x_{T−1}` and the controls `u_0 … u_{T−1}`.
pub fn forward(
    problem: &LqrProblem,
    solution: &LqrSolution,
    x0: &DVector<f64>,
) -> (Vec<DVector<f64>>, Vec<DVector<f64>>) {
    let t_len = problem.horizon();
    let (nx, nu) = (problem.nx, problem.nu);
    let mut xs = Vec::with_capacity(t_len);
    let mut us = Vec::with_capacity(t_len);
    let mut x = x0.clone();
    let mut y = DVector::zeros(nx + nu);
    for t in 0..t_len {
        let mut u = solution.feedforward[t].clone();
        u.gemv(1.0, &solution.feedback[t], &x, 1.0);
        if t + 1 < t_len {
            y.rows_mut(0, nx).copy_from(&x);
            y.rows_mut(nx, nu).copy_from(&u);
            let mut xn = problem.fv[t].clone();
            xn.gemv(1.0, &problem.fm[t], &y, 1.0);
            xs.push(std::mem::replace(&mut x, xn));
        } else {
            xs.push(x.clone());
        }
        us.push(u);
    }
    (xs, us)
}
