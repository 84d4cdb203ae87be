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

use super::fixed;
use super::kernels::{cholesky_inverse, gemm_acc};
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
    /// `F_tᵀ`, `(nx+nu) × nx`.
    pub(crate) ft: DMatrix<f64>,
    /// Scratch of the factorisation of `Q_uu` (its Cholesky factor, then a product).
    pub(crate) quu_chol: DMatrix<f64>,
    /// `Q_uu⁻¹`.
    pub(crate) quu_inv: DMatrix<f64>,
    /// `V_{t+1}` on entry of a step, `V_t` on exit (after [`backward`], a spent buffer: the
    /// pass hands its values to the solution by swapping buffers).
    pub(crate) vxx: DMatrix<f64>,
    /// `v_{t+1}` on entry of a step, `v_t` on exit (after [`backward`], as `vxx`).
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
            ft: DMatrix::zeros(nx + nu, nx),
            quu_chol: DMatrix::zeros(nu, nu),
            quu_inv: DMatrix::zeros(nu, nu),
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
    /// the carried `V_{t+1}`, `v_{t+1}`; `Q_t` comes out symmetric.
    ///
    /// Column-oriented (every inner loop an axpy over a contiguous column, so it vectorises
    /// without reassociating sums) and using symmetry: only the upper triangle of `Fᵀ (V F)` is
    /// formed, then mirrored. Only the upper triangle of `C_t` is read (it is symmetric by contract), so
    /// `Q_t` is exactly symmetric, as GPS makes it by averaging.
    pub(crate) fn q_function(
        &mut self,
        cm: &DMatrix<f64>,
        cv: &DVector<f64>,
        dynamics: Option<(&DMatrix<f64>, &DVector<f64>)>,
    ) {
        self.q_function_aug(cm, cv, None, dynamics, None);
    }

    /// [`q_function`](Self::q_function) for the η-augmented cost `C/η + M̄`, `c/η + v̄` when
    /// `aug = Some((η, M̄, v̄))`, formed on the fly (no copy of the augmented cost; `C/η` is
    /// computed as `C · (1/η)`). `f_transposed` is `F_tᵀ` if the caller has it (a search that
    /// runs many passes on the same dynamics transposes them once).
    ///
    /// For `nx = 12`, `nu = 6` the dynamics terms come from the size-specialised step
    /// (`traj_opt::fixed`), equal to this general path to rounding.
    pub(crate) fn q_function_aug(
        &mut self,
        cm: &DMatrix<f64>,
        cv: &DVector<f64>,
        aug: Option<(f64, &DMatrix<f64>, &DVector<f64>)>,
        dynamics: Option<(&DMatrix<f64>, &DVector<f64>)>,
        f_transposed: Option<&DMatrix<f64>>,
    ) {
        let n = self.nx + self.nu;
        let q = self.q.as_mut_slice();
        let c = cm.as_slice();
        // The whole matrix in one pass (the strict lower triangle is overwritten by the mirror).
        if let Some((eta, m_bar, v_bar)) = aug {
            let r = 1.0 / eta;
            for ((qi, ci), mi) in q.iter_mut().zip(c).zip(m_bar.as_slice()) {
                *qi = ci * r + mi;
            }
            for ((qi, ci), vi) in self.qv.iter_mut().zip(cv.iter()).zip(v_bar.iter()) {
                *qi = ci * r + vi;
            }
        } else {
            q.copy_from_slice(c);
            self.qv.copy_from(cv);
        }
        if let Some((fm, fv)) = dynamics {
            let done = fixed::has_fixed(self.nx, self.nu)
                && fixed::add_dynamics(
                    self.nx,
                    self.nu,
                    fixed::DynamicsArgs {
                        q: self.q.as_mut_slice(),
                        qv: self.qv.as_mut_slice(),
                        v: self.vxx.as_slice(),
                        vx: self.vx.as_slice(),
                        f: fm.as_slice(),
                        fv: fv.as_slice(),
                        ft_given: f_transposed.map(|ft| ft.as_slice()),
                        ft: self.ft.as_mut_slice(),
                        vf: self.vf.as_mut_slice(),
                        w: self.w.as_mut_slice(),
                    },
                );
            if done {
                return;
            }
            self.add_dynamics_general(fm, fv, f_transposed);
        }
        mirror_upper(self.q.as_mut_slice(), n);
    }

    /// The general-size part of [`q_function_aug`](Self::q_function_aug) that adds the
    /// dynamics terms to `Q` (upper triangle) and `q`.
    pub(super) fn add_dynamics_general(
        &mut self,
        fm: &DMatrix<f64>,
        fv: &DVector<f64>,
        f_transposed: Option<&DMatrix<f64>>,
    ) {
        let (nx, n) = (self.nx, self.nx + self.nu);
        let q = self.q.as_mut_slice();
        {
            let f = fm.as_slice();
            let v = self.vxx.as_slice();
            // W = V F.
            let w = self.vf.as_mut_slice();
            w.fill(0.0);
            gemm_acc(false, nx, n, nx, v, nx, f, nx, w, nx);
            // Fᵀ, then the upper triangle of Q += Fᵀ W.
            let ft = match f_transposed {
                Some(ft) => ft.as_slice(),
                None => {
                    transpose_into(f, nx, n, self.ft.as_mut_slice());
                    self.ft.as_slice()
                }
            };
            gemm_acc(true, n, n, nx, ft, n, w, nx, q, n);
            // w = V f + v, q = c + Fᵀ w.
            let wv = self.w.as_mut_slice();
            wv.copy_from_slice(self.vx.as_slice());
            gemm_acc(false, nx, 1, nx, v, nx, fv.as_slice(), nx, wv, nx);
            gemm_acc(false, n, 1, nx, ft, n, wv, nx, self.qv.as_mut_slice(), n);
        }
    }

    /// Factors `Q_uu` and inverts it into `quu_inv`; `false` if it is not
    /// positive definite.
    pub(crate) fn factor_quu(&mut self) -> bool {
        let (nx, nu) = (self.nx, self.nu);
        let n = nx + nu;
        cholesky_inverse(
            nu,
            &self.q.as_slice()[nx * n + nx..],
            n,
            self.quu_chol.as_mut_slice(),
            self.quu_inv.as_mut_slice(),
        )
    }

    /// With `Q_uu` factored: `K = −Q_uu⁻¹ Q_ux`, `k = −Q_uu⁻¹ q_u`, and the value function
    /// `V = Q_xx + Q_xu K` (upper triangle formed, then mirrored), `v = q_x + Q_xu k` into the
    /// carried buffers.
    pub(crate) fn gains_and_value(
        &mut self,
        feedback: &mut DMatrix<f64>,
        feedforward: &mut DVector<f64>,
    ) {
        let (nx, nu) = (self.nx, self.nu);
        if fixed::has_fixed(nx, nu)
            && fixed::gains_and_value(
                nx,
                nu,
                fixed::GainsArgs {
                    q: self.q.as_slice(),
                    qv: self.qv.as_slice(),
                    inv: self.quu_inv.as_slice(),
                    kf: feedback.as_mut_slice(),
                    kk: feedforward.as_mut_slice(),
                    v: self.vxx.as_mut_slice(),
                    vx: self.vx.as_mut_slice(),
                },
            )
        {
            return;
        }
        self.gains_and_value_general(feedback, feedforward);
    }

    /// [`gains_and_value`](Self::gains_and_value) for any size.
    pub(super) fn gains_and_value_general(
        &mut self,
        feedback: &mut DMatrix<f64>,
        feedforward: &mut DVector<f64>,
    ) {
        let (nx, nu) = (self.nx, self.nu);
        let n = nx + nu;
        let q = self.q.as_slice();
        let inv = self.quu_inv.as_slice();
        let kf = feedback.as_mut_slice();
        kf.fill(0.0);
        gemm_acc(false, nu, nx, nu, inv, nu, &q[nx..], n, kf, nu);
        kf.iter_mut().for_each(|x| *x = -*x);
        let kk = feedforward.as_mut_slice();
        kk.fill(0.0);
        gemm_acc(
            false,
            nu,
            1,
            nu,
            inv,
            nu,
            &self.qv.as_slice()[nx..],
            n,
            kk,
            nu,
        );
        kk.iter_mut().for_each(|x| *x = -*x);
        // V = Q_xx + Q_xu K (upper), Q_xu[:, a] = Q[0..nx, nx + a].
        let v = self.vxx.as_mut_slice();
        for (vj, qj) in v.chunks_exact_mut(nx).zip(q.chunks_exact(n)) {
            vj.copy_from_slice(&qj[..nx]);
        }
        gemm_acc(true, nx, nx, nu, &q[nx * n..], n, kf, nu, v, nx);
        mirror_upper(v, nx);
        let vx = self.vx.as_mut_slice();
        vx.copy_from_slice(&self.qv.as_slice()[..nx]);
        gemm_acc(false, nx, 1, nu, &q[nx * n..], n, kk, nu, vx, nx);
    }
}

/// Copies the upper triangle of a column-major `n×n` matrix onto its lower triangle.
#[inline]
pub(crate) fn mirror_upper(m: &mut [f64], n: usize) {
    let m = &mut m[..n * n];
    for j in 0..n {
        for i in (j + 1)..n {
            m[j * n + i] = m[i * n + j];
        }
    }
}

/// `out = Aᵀ` for a column-major `r×c` matrix `a` (`out` is `c×r`, column-major).
#[inline]
pub(crate) fn transpose_into(a: &[f64], r: usize, c: usize, out: &mut [f64]) {
    let (a, out) = (&a[..r * c], &mut out[..r * c]);
    for k in 0..r {
        for i in 0..c {
            out[k * c + i] = a[i * r + k];
        }
    }
}

/// Runs the LQR backward pass into `solution` (sized by [`LqrSolution::zeros`]).
///
/// The problem must have passed [`LqrProblem::validate`], and `ws` and `solution` must be of
/// its sizes (panics otherwise). Allocates nothing.
pub fn backward(
    problem: &LqrProblem,
    ws: &mut LqrWorkspace,
    solution: &mut LqrSolution,
) -> LqrStatus {
    let t_len = problem.horizon();
    let (nx, nu) = (problem.nx, problem.nu);
    // The buffers are swapped below, not copied: a wrong size would pass silently.
    assert!(
        (ws.nx, ws.nu) == (nx, nu)
            && solution.feedback.len() == t_len
            && solution.feedforward.len() == t_len
            && solution.vxx.len() == t_len
            && solution.vx.len() == t_len
            && solution.vxx.iter().all(|m| m.shape() == (nx, nx))
            && solution.vx.iter().all(|v| v.len() == nx),
        "lqr::backward: workspace or solution not of the problem's sizes"
    );
    ws.reset_value();
    for t in (0..t_len).rev() {
        let dynamics = (t + 1 < t_len).then(|| (&problem.fm[t], &problem.fv[t]));
        ws.q_function(&problem.cm[t], &problem.cv[t], dynamics);
        if t + 1 < t_len {
            // `V_{t+1}` is used up: it goes to the solution by a swap of buffers instead of a
            // copy, and the gains overwrite the whole buffer the workspace gets back.
            std::mem::swap(&mut ws.vxx, &mut solution.vxx[t + 1]);
            std::mem::swap(&mut ws.vx, &mut solution.vx[t + 1]);
        }
        if !ws.factor_quu() {
            return LqrStatus::NotPositiveDefinite { t };
        }
        ws.gains_and_value(&mut solution.feedback[t], &mut solution.feedforward[t]);
    }
    if t_len > 0 {
        std::mem::swap(&mut ws.vxx, &mut solution.vxx[0]);
        std::mem::swap(&mut ws.vx, &mut solution.vx[0]);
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
