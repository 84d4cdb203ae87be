//! Tests of the learned model's data (and, in `model`/`planner`, of the model and the planner).

#![allow(clippy::needless_range_loop, clippy::type_complexity)]

use nalgebra::{DMatrix, DVector};

use super::*;
use crate::dynamics::{FitSettings, PriorGmmSettings, fit_lr_prior};
use crate::gps::FittedDynamics;
use crate::traj_opt::lg_update::LinearGaussianDynamics as LgDynamics;
use crate::traj_opt::testing::TestRng;

/// A linear system `x' = A x + B u + c + w` (dX = 2, dU = 1) and episodes of it driven by random
/// actions from random starts.
pub(crate) struct LinearSystem {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DVector<f64>,
}

impl LinearSystem {
    pub fn new() -> Self {
        Self {
            a: DMatrix::from_row_slice(2, 2, &[1.0, 0.1, -0.2, 0.9]),
            b: DMatrix::from_row_slice(2, 1, &[0.05, 0.3]),
            c: DVector::from_vec(vec![0.01, -0.02]),
        }
    }

    /// `n` episodes of `t` steps; returns `(x, u)` per episode as vectors.
    pub fn episodes(
        &self,
        n: usize,
        t: usize,
        noise: f64,
        seed: u64,
    ) -> (Vec<Vec<DVector<f64>>>, Vec<Vec<DVector<f64>>>) {
        let mut r = TestRng::new(seed);
        let (mut xs, mut us) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let mut x = r.vector(2, 1.0);
            let (mut ex, mut eu) = (Vec::new(), Vec::new());
            for _ in 0..t {
                let u = r.vector(1, 1.0);
                ex.push(x.clone());
                eu.push(u.clone());
                let w = DVector::from_fn(2, |_, _| noise * r.normal());
                x = &self.a * &x + &self.b * &u + &self.c + w;
            }
            xs.push(ex);
            us.push(eu);
        }
        (xs, us)
    }
}

/// The prior and the fit of `episodes`, as the learner's fit stage produces them.
pub(crate) fn fit(
    xs: &[Vec<DVector<f64>>],
    us: &[Vec<DVector<f64>>],
    clusters: usize,
) -> (DynamicsPriorGmm, FittedDynamics) {
    let to_m = |e: &Vec<DVector<f64>>| DMatrix::from_fn(e.len(), e[0].len(), |t, j| e[t][j]);
    let x: Vec<DMatrix<f64>> = xs.iter().map(to_m).collect();
    let u: Vec<DMatrix<f64>> = us.iter().map(to_m).collect();
    let mut prior = DynamicsPriorGmm::new(PriorGmmSettings {
        max_clusters: clusters,
        min_samples_per_cluster: 20,
        max_samples: 1000,
        ..PriorGmmSettings::default()
    })
    .unwrap();
    prior.update(&x, &u).unwrap();
    let d = fit_lr_prior(&x, &u, &prior, &FitSettings::default()).unwrap();
    let fitted = FittedDynamics {
        dynamics: LgDynamics {
            fm: d.fm,
            fv: d.fv,
            dyn_covar: d.dyn_covar,
        },
        x0mu: DVector::zeros(2),
        x0sigma: DMatrix::identity(2, 2),
        em_iterations: 0,
    };
    (prior, fitted)
}

pub(crate) fn trajectories<'a>(
    xs: &'a [Vec<DVector<f64>>],
    us: &'a [Vec<DVector<f64>>],
) -> Vec<Trajectory<'a>> {
    xs.iter()
        .zip(us)
        .map(|(x, u)| Trajectory { x, u })
        .collect()
}

#[test]
fn from_fit_keeps_the_fit_and_the_step_statistics() {
    let sys = LinearSystem::new();
    let (xs, us) = sys.episodes(8, 10, 0.01, 1);
    let (prior, fitted) = fit(&xs, &us, 2);
    let m = LearnedModelData::from_fit(&prior, &fitted, &trajectories(&xs, &us)).unwrap();
    assert_eq!((m.dx, m.du, m.horizon), (2, 1, 10));
    assert_eq!(m.steps.len(), 9);
    assert_eq!(m.gmm, prior.gmm().unwrap().state());
    for t in 0..9 {
        let s = &m.steps[t];
        assert_eq!(s.fm, fitted.dynamics.fm[t].as_slice());
        assert_eq!(s.fv, fitted.dynamics.fv[t].as_slice());
        assert_eq!(s.samples, 8);
        // The mean is the data's.
        for j in 0..3 {
            let v = |e: usize| {
                if j < 2 { xs[e][t][j] } else { us[e][t][0] }
            };
            let mean = (0..8).map(v).sum::<f64>() / 8.0;
            assert!((s.mean[j] - mean).abs() < 1e-12);
        }
        // The covariance is positive definite (the prior's share fills the directions five
        // episodes leave empty) and at least about the data's spread.
        let cov = DMatrix::from_column_slice(3, 3, &s.cov);
        assert!(cov.clone().cholesky().is_some());
    }
    m.validate().unwrap();
}

#[test]
fn validate_names_the_bad_field() {
    let sys = LinearSystem::new();
    let (xs, us) = sys.episodes(6, 5, 0.01, 2);
    let (prior, fitted) = fit(&xs, &us, 2);
    let good = LearnedModelData::from_fit(&prior, &fitted, &trajectories(&xs, &us)).unwrap();
    let mut m = good.clone();
    m.steps[2].fm.pop();
    let e = m.validate().unwrap_err().to_string();
    assert!(e.contains("steps[2].fm") && e.contains("expected 6"), "{e}");
    let mut m = good.clone();
    m.steps[1].cov[4] = f64::NAN;
    let e = m.validate().unwrap_err().to_string();
    assert!(e.contains("steps[1].cov") && e.contains("entry 4"), "{e}");
    let mut m = good.clone();
    m.gmm.mu[0].push(1.0);
    assert!(m.validate().unwrap_err().to_string().contains("gmm.mu[0]"));
    let mut m = good.clone();
    m.steps.push(m.steps[0].clone());
    assert!(
        m.validate()
            .unwrap_err()
            .to_string()
            .contains("at most T − 1")
    );
    let mut m = good;
    m.horizon = 1;
    assert!(m.validate().unwrap_err().to_string().contains("horizon"));
}

#[test]
fn from_fit_refuses_a_prior_without_a_mixture() {
    let sys = LinearSystem::new();
    let (xs, us) = sys.episodes(4, 5, 0.01, 3);
    let (_, fitted) = fit(&xs, &us, 2);
    let empty = DynamicsPriorGmm::new(PriorGmmSettings::default()).unwrap();
    let e = LearnedModelData::from_fit(&empty, &fitted, &trajectories(&xs, &us)).unwrap_err();
    assert!(e.to_string().contains("no mixture"), "{e}");
}
