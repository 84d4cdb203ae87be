//! Box-constrained QP by projected Newton: `min ½ xᵀH x + gᵀx  s.t.  lo ≤ x ≤ hi`.
//!
//! The method of Tassa, Mansard and Todorov (2014, "Control-limited differential dynamic
//! programming"): clamp, find the active set (a variable at a bound whose gradient pushes it out),
//! factor the free block of `H` only when the set changes, take the Newton step on the free set with
//! the clamped variables fixed, and do an Armijo line search along the projected path. On the small
//! per-time-step problems of DDP it converges in a handful of iterations and, unlike an interior
//! point method, returns an exactly feasible point and the exact free set, which the DDP gains need.

use nalgebra::{DMatrix, DVector};

use super::linalg::{cholesky_in_place, cholesky_solve_slice};

/// Settings of the projected-Newton box QP (defaults from Tassa et al. 2014, `boxQP.m`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxQpSettings {
    /// Maximum Newton iterations (100).
    pub max_iterations: usize,
    /// Converged when the norm of the free gradient is below this (1e-8).
    pub min_grad: f64,
    /// Stop when the relative improvement of the objective is below this (1e-8).
    pub min_rel_improve: f64,
    /// Line-search step factor (0.6).
    pub step_dec: f64,
    /// Smallest line-search step before giving up (1e-22).
    pub min_step: f64,
    /// Armijo sufficient-decrease parameter (0.1).
    pub armijo: f64,
}

impl Default for BoxQpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            min_grad: 1e-8,
            min_rel_improve: 1e-8,
            step_dec: 0.6,
            min_step: 1e-22,
            armijo: 0.1,
        }
    }
}

/// How a box QP ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoxQpStatus {
    /// The free gradient vanished.
    Converged,
    /// Every variable is at a bound with its gradient pointing outwards.
    AllClamped,
    /// The objective stopped improving (relative improvement below the setting).
    SmallImprovement,
    /// The iteration limit was reached.
    MaxIterations,
    /// The free block of `H` is not positive definite.
    NotPositiveDefinite,
    /// The line search found no decrease.
    LineSearchFailed,
}

impl BoxQpStatus {
    /// Whether `x` is a usable solution (everything except a non-PD Hessian).
    pub fn is_ok(self) -> bool {
        !matches!(self, BoxQpStatus::NotPositiveDefinite)
    }
}

/// Buffers and result of a box QP of dimension `n`, allocated once.
#[derive(Debug, Clone)]
pub struct BoxQpWorkspace {
    n: usize,
    x: DVector<f64>,
    xc: DVector<f64>,
    grad: DVector<f64>,
    search: DVector<f64>,
    rhs: Vec<f64>,
    free: Vec<bool>,
    free_idx: Vec<usize>,
    n_free: usize,
    hff_chol: DMatrix<f64>,
    /// Newton iterations of the last solve.
    pub iterations: usize,
}

impl BoxQpWorkspace {
    /// Buffers for dimension `n`.
    pub fn new(n: usize) -> Self {
        Self {
            n,
            x: DVector::zeros(n),
            xc: DVector::zeros(n),
            grad: DVector::zeros(n),
            search: DVector::zeros(n),
            rhs: vec![0.0; n],
            free: vec![true; n],
            free_idx: Vec::with_capacity(n),
            n_free: 0,
            hff_chol: DMatrix::zeros(n, n),
            iterations: 0,
        }
    }

    /// The solution of the last solve.
    pub fn x(&self) -> &DVector<f64> {
        &self.x
    }

    /// Which variables are free (not clamped) at the solution.
    pub fn free(&self) -> &[bool] {
        &self.free
    }

    /// Indices of the free variables at the solution, and the lower Cholesky factor of `H_ff`
    /// in the leading `n_free × n_free` block of the returned matrix.
    pub fn free_factor(&self) -> (&[usize], &DMatrix<f64>) {
        (&self.free_idx[..self.n_free], &self.hff_chol)
    }

    fn objective(h: &DMatrix<f64>, g: &DVector<f64>, x: &DVector<f64>) -> f64 {
        let n = x.len();
        let mut v = 0.0;
        for i in 0..n {
            let mut hx = 0.0;
            for j in 0..n {
                hx += h[(i, j)] * x[j];
            }
            v += x[i] * (g[i] + 0.5 * hx);
        }
        v
    }

    fn update_free(
        &mut self,
        h: &DMatrix<f64>,
        g: &DVector<f64>,
        lo: &DVector<f64>,
        hi: &DVector<f64>,
    ) -> bool {
        let n = self.n;
        for i in 0..n {
            let mut s = g[i];
            for j in 0..n {
                s += h[(i, j)] * self.x[j];
            }
            self.grad[i] = s;
        }
        let mut changed = false;
        for i in 0..n {
            let clamped = (self.x[i] <= lo[i] && self.grad[i] > 0.0)
                || (self.x[i] >= hi[i] && self.grad[i] < 0.0);
            if self.free[i] == clamped {
                changed = true;
            }
            self.free[i] = !clamped;
        }
        changed
    }

    fn factor_free(&mut self, h: &DMatrix<f64>) -> bool {
        self.free_idx.clear();
        for i in 0..self.n {
            if self.free[i] {
                self.free_idx.push(i);
            }
        }
        self.n_free = self.free_idx.len();
        for (a, &i) in self.free_idx.iter().enumerate() {
            for (b, &j) in self.free_idx.iter().enumerate() {
                self.hff_chol[(a, b)] = h[(i, j)];
            }
        }
        cholesky_in_place(&mut self.hff_chol, self.n_free)
    }

    /// Solves the box QP from the starting point `x0` (clamped into the box first).
    ///
    /// `h` must be symmetric (`n×n`), `lo ≤ hi` element-wise (infinite bounds are allowed).
    /// After the solve, [`free`](Self::free) and [`free_factor`](Self::free_factor) describe the
    /// active set at the returned point.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic (for inputs of the workspace's dimension).
    pub fn solve(
        &mut self,
        settings: &BoxQpSettings,
        h: &DMatrix<f64>,
        g: &DVector<f64>,
        lo: &DVector<f64>,
        hi: &DVector<f64>,
        x0: &DVector<f64>,
    ) -> BoxQpStatus {
        let n = self.n;
        for i in 0..n {
            self.x[i] = x0[i].clamp(lo[i], hi[i]);
            if !self.x[i].is_finite() {
                self.x[i] = 0.0_f64.clamp(lo[i], hi[i]);
            }
        }
        let mut value = Self::objective(h, g, &self.x);
        let mut old_value = 0.0;
        let mut status = BoxQpStatus::MaxIterations;
        self.iterations = 0;
        for iter in 0..settings.max_iterations {
            self.iterations = iter + 1;
            if iter > 0 && (old_value - value) < settings.min_rel_improve * old_value.abs() {
                status = BoxQpStatus::SmallImprovement;
                break;
            }
            old_value = value;
            let changed = self.update_free(h, g, lo, hi);
            if self.free.iter().all(|f| !f) {
                status = BoxQpStatus::AllClamped;
                break;
            }
            if (iter == 0 || changed) && !self.factor_free(h) {
                return BoxQpStatus::NotPositiveDefinite;
            }
            let gnorm: f64 = self.free_idx[..self.n_free]
                .iter()
                .map(|&i| self.grad[i] * self.grad[i])
                .sum::<f64>()
                .sqrt();
            if gnorm < settings.min_grad {
                status = BoxQpStatus::Converged;
                break;
            }
            // Newton step on the free set, clamped variables held: H_ff z = g_f + H_fc x_c.
            for (a, &i) in self.free_idx[..self.n_free].iter().enumerate() {
                let mut s = g[i];
                for j in 0..n {
                    if !self.free[j] {
                        s += h[(i, j)] * self.x[j];
                    }
                }
                self.rhs[a] = s;
            }
            cholesky_solve_slice(&self.hff_chol, self.n_free, &mut self.rhs[..self.n_free]);
            self.search.fill(0.0);
            for (a, &i) in self.free_idx[..self.n_free].iter().enumerate() {
                self.search[i] = -self.rhs[a] - self.x[i];
            }
            let sdotg = self.search.dot(&self.grad);
            if sdotg >= 0.0 {
                // No descent left (numerically at the optimum).
                status = BoxQpStatus::Converged;
                break;
            }
            let mut step = 1.0;
            loop {
                for i in 0..n {
                    self.xc[i] = (self.x[i] + step * self.search[i]).clamp(lo[i], hi[i]);
                }
                let vc = Self::objective(h, g, &self.xc);
                if (vc - value) / (step * sdotg) >= settings.armijo {
                    self.x.copy_from(&self.xc);
                    value = vc;
                    break;
                }
                step *= settings.step_dec;
                if step < settings.min_step {
                    status = BoxQpStatus::LineSearchFailed;
                    break;
                }
            }
            if status == BoxQpStatus::LineSearchFailed {
                break;
            }
        }
        // Make the reported active set and factor match the returned point.
        self.update_free(h, g, lo, hi);
        if !self.factor_free(h) {
            return BoxQpStatus::NotPositiveDefinite;
        }
        status
    }
}
