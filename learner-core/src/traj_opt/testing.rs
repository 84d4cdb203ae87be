//! Deterministic random problems for tests and benchmarks (reproducible by seed).

use nalgebra::{DMatrix, DVector};
use shared_types::rng::Rng;

use super::linear_gaussian::{
    CostExpansion, LinearGaussianController, LinearGaussianDynamics, TrajInfo,
};
use super::lqr::LqrProblem;

/// Uniform numbers, matrices and vectors for random test problems, from the workspace's generator
/// ([`shared_types::rng::Rng`]).
#[derive(Debug, Clone)]
pub struct TestRng(Rng);

impl TestRng {
    /// A source whose whole stream is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        Self(Rng::new(seed))
    }

    /// Uniform in `[a, b)`.
    pub fn uniform(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.0.uniform()
    }

    /// A standard-normal sample.
    pub fn normal(&mut self) -> f64 {
        self.0.normal()
    }

    /// A matrix with entries uniform in `[-s, s)`.
    pub fn matrix(&mut self, r: usize, c: usize, s: f64) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| self.uniform(-s, s))
    }

    /// A vector with entries uniform in `[-s, s)`.
    pub fn vector(&mut self, n: usize, s: f64) -> DVector<f64> {
        DVector::from_fn(n, |_, _| self.uniform(-s, s))
    }

    /// A symmetric positive definite matrix `M Mᵀ / n + d I`.
    pub fn spd(&mut self, n: usize, s: f64, d: f64) -> DMatrix<f64> {
        let m = self.matrix(n, n, s);
        &m * m.transpose() / n as f64 + DMatrix::identity(n, n) * d
    }
}

/// A random strictly convex LQ problem: `F` entries in `[-1, 1)`, `C = M Mᵀ/n + 0.1 I`.
pub fn random_lqr_problem(nx: usize, nu: usize, t: usize, seed: u64) -> LqrProblem {
    let mut r = TestRng::new(seed);
    let n = nx + nu;
    LqrProblem {
        nx,
        nu,
        fm: (0..t).map(|_| r.matrix(nx, n, 1.0)).collect(),
        fv: (0..t).map(|_| r.vector(nx, 1.0)).collect(),
        cm: (0..t).map(|_| r.spd(n, 1.0, 0.1)).collect(),
        cv: (0..t).map(|_| r.vector(n, 1.0)).collect(),
    }
}

/// A random KL-update problem resembling a fitted arm: near-identity stable dynamics with small
/// noise, a quadratic cost pulling the state to a random target, and a previous controller with
/// small gains and covariance `0.5 I`.
pub fn random_lg_problem(
    nx: usize,
    nu: usize,
    t: usize,
    seed: u64,
) -> (LinearGaussianController, TrajInfo) {
    let mut r = TestRng::new(seed);
    let n = nx + nu;
    let mut fm = Vec::with_capacity(t);
    let mut fv = Vec::with_capacity(t);
    let mut dyn_covar = Vec::with_capacity(t);
    let mut cm = Vec::with_capacity(t);
    let mut cv = Vec::with_capacity(t);
    let target = r.vector(nx, 1.0);
    for _ in 0..t {
        let mut f = DMatrix::zeros(nx, n);
        let a = DMatrix::identity(nx, nx) * 0.97 + r.matrix(nx, nx, 0.05 / (nx as f64).sqrt());
        f.view_mut((0, 0), (nx, nx)).copy_from(&a);
        f.view_mut((0, nx), (nx, nu))
            .copy_from(&r.matrix(nx, nu, 0.1));
        fm.push(f);
        fv.push(r.vector(nx, 0.01));
        dyn_covar.push(r.spd(nx, 0.03, 1e-4));
        let mut c = DMatrix::zeros(n, n);
        c.view_mut((0, 0), (nx, nx)).copy_from(&r.spd(nx, 0.3, 1.0));
        c.view_mut((nx, nx), (nu, nu))
            .copy_from(&(DMatrix::identity(nu, nu) * 1e-2));
        let mut y = DVector::zeros(n);
        y.rows_mut(0, nx).copy_from(&target);
        cv.push(-(&c * &y));
        cm.push(c);
    }
    let prev = LinearGaussianController::from_covariance(
        (0..t).map(|_| r.matrix(nu, nx, 0.05)).collect(),
        (0..t).map(|_| r.vector(nu, 0.1)).collect(),
        vec![DMatrix::identity(nu, nu) * 0.5; t],
    )
    .expect("0.5 I is positive definite");
    let info = TrajInfo {
        dynamics: LinearGaussianDynamics { fm, fv, dyn_covar },
        cost: CostExpansion {
            cm,
            cv,
            cc: vec![0.0; t],
        },
        x0mu: r.vector(nx, 0.5),
        x0sigma: DMatrix::identity(nx, nx) * 1e-2,
    };
    (prev, info)
}
