//! Tests of the learned model's data (and, in `model`/`planner`, of the model and the planner).

#![allow(clippy::needless_range_loop, clippy::type_complexity)]

use nalgebra::{DMatrix, DVector};

use super::*;
use crate::dynamics::{FitSettings, PriorGmmSettings, fit_lr_prior};
use crate::gps::FittedDynamics;
use crate::traj_opt::lg_update::LinearGaussianDynamics as LgDynamics;
use crate::traj_opt::testing::TestRng;
use shared_types::PolicyHeader;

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
                let u = r.vector(self.b.ncols(), 1.0);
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

// ---- the model ----

use crate::cost::{Cost, CostData, Penalty, QuadraticCost};
use crate::traj_opt::ilqr::{Dynamics, Ilqr, IlqrSettings, IlqrStatus};
use crate::traj_opt::lg_update::ActionLimits;
use crate::traj_opt::models::PendulumModel;

impl Dynamics for LinearSystem {
    type Data = ();
    fn nx(&self) -> usize {
        2
    }
    fn nu(&self) -> usize {
        1
    }
    fn create_data(&self) {}
    fn calc(&self, _: &mut (), x: &DVector<f64>, u: &DVector<f64>, x_next: &mut DVector<f64>) {
        x_next.copy_from(&self.c);
        x_next.gemv(1.0, &self.a, x, 1.0);
        x_next.gemv(1.0, &self.b, u, 1.0);
    }
    fn calc_diff(
        &self,
        _: &mut (),
        _: &DVector<f64>,
        _: &DVector<f64>,
        fx: &mut DMatrix<f64>,
        fu: &mut DMatrix<f64>,
    ) {
        fx.copy_from(&self.a);
        fu.copy_from(&self.b);
    }
}

#[test]
fn the_mixture_conditioned_anywhere_recovers_a_and_b_of_a_linear_system() {
    let sys = LinearSystem::new();
    let (xs, us) = sys.episodes(20, 30, 0.01, 4);
    let (prior, _) = fit(&xs, &us, 4);
    assert!(prior.gmm().unwrap().clusters() >= 2);
    let data = LearnedModelData::global(&prior, 2, 1, 30).unwrap();
    let model = LearnedModel::new(&data, ModelSettings::default()).unwrap();
    let mut w = model.work();
    let ab = DMatrix::from_fn(
        2,
        3,
        |i, j| {
            if j < 2 { sys.a[(i, j)] } else { sys.b[(i, 0)] }
        },
    );
    for (x, u) in [([0.0, 0.0], 0.0), ([0.8, -0.5], 0.7), ([-1.0, 1.2], -0.9)] {
        let (x, u) = (DVector::from_row_slice(&x), DVector::from_element(1, u));
        assert_eq!(model.linear_at(&mut w, 5, &x, &u), ModelUsed::Mixture);
        let err = (w.fm() - &ab).amax();
        assert!(err < 0.02, "F = {} vs [A B] = {ab}", w.fm());
        assert!((w.fv() - &sys.c).amax() < 0.02, "f = {}", w.fv());
        // The prediction is the linear model's.
        let mut xn = DVector::zeros(2);
        model.predict(&mut w, 5, &x, &u, &mut xn);
        let truth = &sys.a * &x + &sys.b * &u + &sys.c;
        assert!((xn - truth).amax() < 0.03);
    }
}

#[test]
fn the_step_fit_answers_near_its_data_and_the_mixture_away_from_it() {
    let sys = LinearSystem::new();
    let (xs, us) = sys.episodes(8, 10, 0.01, 5);
    let (prior, fitted) = fit(&xs, &us, 2);
    let data = LearnedModelData::from_fit(&prior, &fitted, &trajectories(&xs, &us)).unwrap();
    let model = LearnedModel::new(&data, ModelSettings::default()).unwrap();
    let mut w = model.work();
    let t = 3;
    let mean = &data.steps[t].mean;
    let (x, u) = (
        DVector::from_row_slice(&mean[..2]),
        DVector::from_row_slice(&mean[2..]),
    );
    assert_eq!(model.linear_at(&mut w, t, &x, &u), ModelUsed::StepFit);
    assert_eq!(w.fm().as_slice(), &data.steps[t].fm[..]);
    // Every episode's own point is near its step.
    for e in 0..8 {
        let (d2, thr) = model.distance2(&mut w, t, &xs[e][t], &us[e][t]).unwrap();
        assert!(d2 <= thr, "episode {e}: d² = {d2} > {thr}");
    }
    // Far from the data: the mixture.
    let far = DVector::from_row_slice(&[mean[0] + 30.0, mean[1] - 30.0]);
    let (d2, thr) = model.distance2(&mut w, t, &far, &u).unwrap();
    assert!(d2 > thr);
    assert_eq!(model.linear_at(&mut w, t, &far, &u), ModelUsed::Mixture);
    // Beyond the fitted steps: the mixture; never near: the mixture everywhere.
    assert_eq!(model.linear_at(&mut w, 9, &x, &u), ModelUsed::Mixture);
    let never = LearnedModel::new(
        &data,
        ModelSettings {
            near_sigmas: f64::NEG_INFINITY,
            ..ModelSettings::default()
        },
    )
    .unwrap();
    assert_eq!(never.linear_at(&mut w, t, &x, &u), ModelUsed::Mixture);
}

#[test]
fn a_model_with_a_singular_cluster_is_refused_naming_it() {
    let sys = LinearSystem::new();
    let (xs, us) = sys.episodes(6, 10, 0.01, 6);
    let (prior, _) = fit(&xs, &us, 2);
    let mut data = LearnedModelData::global(&prior, 2, 1, 10).unwrap();
    data.gmm.sigma[1] = vec![0.0; 25];
    let e = LearnedModel::new(&data, ModelSettings::default()).unwrap_err();
    assert!(
        e.to_string().contains("cluster 1") || e.to_string().contains("sigma[1]"),
        "{e}"
    );
}

// ---- the planner ----

fn pendulum_problem(t_len: usize) -> (PendulumModel, QuadraticCost, DVector<f64>) {
    let model = PendulumModel::default();
    let cost = QuadraticCost {
        x_goal: DVector::from_vec(vec![std::f64::consts::PI, 0.0]),
        q: DMatrix::from_diagonal(&DVector::from_vec(vec![0.1, 0.01])),
        r: DMatrix::from_element(1, 1, 1e-3),
        qf: DMatrix::from_diagonal(&DVector::from_vec(vec![100.0, 10.0])),
    };
    let _ = t_len;
    (model, cost, DVector::from_vec(vec![0.0, 0.0]))
}

fn settings(iterations: usize, limit: f64) -> IlqrSettings {
    IlqrSettings::builder()
        .max_iterations(iterations)
        .action_limits(ActionLimits::symmetric(&DVector::from_element(1, limit)))
        .build()
}

#[test]
fn a_plan_from_the_start_is_the_ilqr_optimum() {
    let t_len = 80;
    let (model, cost, x0) = pendulum_problem(t_len);
    let s = settings(200, 4.0);
    let mut ilqr = Ilqr::new(
        &model,
        &cost,
        &x0,
        vec![DVector::zeros(1); t_len - 1],
        s.clone(),
    )
    .unwrap();
    let report = ilqr.solve();
    assert_eq!(report.status, IlqrStatus::Converged);
    let true_model = TrueModel(&model);
    let mut planner = Planner::new(&true_model, &cost, t_len, s).unwrap();
    let plan = planner.plan(0, &x0, WarmStart::Controls(&[])).unwrap();
    assert_eq!(plan.status, IlqrStatus::Converged);
    assert!(
        (plan.cost - report.cost).abs() < 1e-6 * report.cost.abs(),
        "{} vs {}",
        plan.cost,
        report.cost
    );
    assert_eq!(plan.xs.len(), t_len);
    assert_eq!(plan.us.len(), t_len - 1);
    assert!(plan.models.iter().all(|m| *m == ModelUsed::True));
    for t in 0..t_len - 1 {
        assert!((&plan.us[t] - &ilqr.us[t]).amax() < 1e-3);
    }
}

#[test]
fn a_plan_from_a_later_step_optimises_only_the_rest() {
    let t_len = 80;
    let (model, cost, x0) = pendulum_problem(t_len);
    let true_model = TrueModel(&model);
    let mut planner = Planner::new(&true_model, &cost, t_len, settings(200, 4.0)).unwrap();
    let full = planner.plan(0, &x0, WarmStart::Controls(&[])).unwrap();
    let t0 = 30;
    let tail = planner
        .plan(t0, full.x_at(t0).unwrap(), WarmStart::Controls(&[]))
        .unwrap();
    assert_eq!(
        (tail.t0, tail.xs.len(), tail.us.len()),
        (t0, t_len - t0, t_len - 1 - t0)
    );
    // Bellman: the rest of the optimum is optimal for the rest.
    let rest: f64 = {
        let d = cost.eval(&full.xs, &full.us);
        d.l[t0..].iter().sum()
    };
    assert!(
        (tail.cost - rest).abs() < 1e-4 * rest.abs(),
        "{} vs {rest}",
        tail.cost
    );
    // The last step alone is a plan without controls; beyond it, refused.
    let last = planner
        .plan(t_len - 1, &x0, WarmStart::Controls(&[]))
        .unwrap();
    assert_eq!((last.xs.len(), last.us.len(), last.iterations), (1, 0, 0));
    assert!(planner.plan(t_len, &x0, WarmStart::Controls(&[])).is_err());
    assert!(
        planner
            .plan(0, &DVector::zeros(3), WarmStart::Controls(&[]))
            .is_err()
    );
}

#[test]
fn the_shifted_previous_plan_warm_starts_in_fewer_iterations() {
    let t_len = 80;
    let (model, cost, x0) = pendulum_problem(t_len);
    let true_model = TrueModel(&model);
    let mut planner = Planner::new(&true_model, &cost, t_len, settings(200, 4.0)).unwrap();
    let first = planner.plan(0, &x0, WarmStart::Controls(&[])).unwrap();
    // One step later, the measured state is a little off the plan.
    let t0 = 1;
    let x1 = first.x_at(t0).unwrap() + DVector::from_vec(vec![0.02, -0.05]);
    let warm = planner.plan(t0, &x1, WarmStart::Plan(&first)).unwrap();
    let cold = planner.plan(t0, &x1, WarmStart::Controls(&[])).unwrap();
    assert_eq!(warm.status, IlqrStatus::Converged);
    assert_eq!(cold.status, IlqrStatus::Converged);
    assert!(
        warm.iterations < cold.iterations,
        "warm {} vs cold {}",
        warm.iterations,
        cold.iterations
    );
    assert!(
        warm.cost <= cold.cost * (1.0 - 1e-6)
            || (warm.cost - cold.cost).abs() < 1e-3 * cold.cost.abs()
    );
    // The budget is a budget.
    let one = planner
        .plan_with_budget(t0, &x1, WarmStart::Controls(&[]), 1)
        .unwrap();
    assert_eq!((one.iterations, one.status), (1, IlqrStatus::MaxIterations));
}

#[test]
fn a_plan_on_the_learned_model_of_a_linear_system_is_the_true_models_plan() {
    let sys = LinearSystem::new();
    let (xs, us) = sys.episodes(20, 30, 0.005, 7);
    let (prior, fitted) = fit(&xs, &us, 4);
    let data = LearnedModelData::from_fit(&prior, &fitted, &trajectories(&xs, &us)).unwrap();
    let learned = LearnedModel::new(&data, ModelSettings::default()).unwrap();
    let cost = QuadraticCost {
        x_goal: DVector::from_vec(vec![0.5, -0.3]),
        q: DMatrix::identity(2, 2),
        r: DMatrix::from_element(1, 1, 0.1),
        qf: DMatrix::identity(2, 2) * 10.0,
    };
    let x0 = DVector::from_vec(vec![-0.4, 0.6]);
    let s = settings(20, 2.0);
    let mut on_learned = Planner::new(&learned, &cost, 30, s.clone()).unwrap();
    let p = on_learned.plan(0, &x0, WarmStart::Controls(&[])).unwrap();
    let truth = TrueModel(&sys);
    let mut on_truth = Planner::new(&truth, &cost, 30, s).unwrap();
    let q = on_truth.plan(0, &x0, WarmStart::Controls(&[])).unwrap();
    // The per-step fits' own errors (20 transitions each) make the actions differ step by step;
    // on average they agree.
    let mean_diff = (0..29)
        .map(|t| (p.us[t][0] - q.us[t][0]).abs())
        .sum::<f64>()
        / 29.0;
    assert!(mean_diff < 0.05, "mean |Δu| = {mean_diff}");
    // The learned plan's actions run on the true system cost about what the true plan costs.
    let (run, _) = {
        let mut x = vec![x0.clone()];
        for t in 0..29 {
            let next = &sys.a * &x[t] + &sys.b * &p.us[t] + &sys.c;
            x.push(next);
        }
        (cost.eval(&x, &p.us).total(), ())
    };
    assert!(run <= q.cost * 1.02 + 1e-9, "{run} vs {}", q.cost);
    let (s_fit, mix, tru) = p.model_counts();
    assert_eq!(tru, 0);
    assert_eq!(s_fit + mix, 29);
}

#[test]
fn a_written_plan_is_a_valid_plan_message_from_its_start() {
    use shared_types::{PolicyLimits, PolicyMsg, Zeroed};
    let t_len = 40;
    let (model, cost, x0) = pendulum_problem(t_len);
    let true_model = TrueModel(&model);
    let mut planner = Planner::new(&true_model, &cost, t_len, settings(50, 4.0)).unwrap();
    let plan = planner.plan(12, &x0, WarmStart::Controls(&[])).unwrap();
    let noise = vec![vec![0.3]; t_len];
    let header = PolicyHeader {
        token: 7,
        policy_id: 5,
        condition: 0,
        horizon: t_len as u32,
        dx: 2,
        du: 1,
        dt: 0.02,
    };
    let mut p = PolicyMsg::new_boxed();
    let big = planner::write_plan(&plan, &noise, header, 99, 1e9, &mut p).unwrap();
    assert_eq!(big, 0);
    assert_eq!((p.start_step, p.episode_id, p.policy_id), (12, 99, 5));
    let limits = PolicyLimits::shape_only(7, 2, 1, 1e9);
    assert_eq!(p.validate_plan(&limits, Some(4), (99, 12)), Ok(()));
    for t in 0..12 {
        assert_eq!(p.x_hat[t][..2], [0.0, 0.0]);
        assert_eq!(p.noise_chol[t][0], 0.0);
    }
    for t in 12..t_len - 1 {
        assert_eq!(p.x_hat[t][..2], *plan.x_at(t).unwrap().as_slice());
        assert_eq!(p.u_hat[t][0], plan.u_at(t).unwrap()[0]);
        assert_eq!(p.feedback_at(t, 0, 1), plan.k_at(t).unwrap()[(0, 1)]);
        assert_eq!(p.feedforward[t][0], 0.0);
    }
    assert_eq!(p.u_hat[t_len - 1][0], 0.0);
    // The control law at a step is the plan's: û + K (x − x̂).
    let t = 20;
    let x = [0.3, -0.2];
    let mut u = [0.0];
    p.control(t, &x, &[0.0], &mut u);
    let dx = DVector::from_row_slice(&x) - plan.x_at(t).unwrap();
    let want = plan.u_at(t).unwrap()[0] + (plan.k_at(t).unwrap() * dx)[0];
    assert!((u[0] - want).abs() < 1e-12);
    // Gains beyond the executor's bound are clipped to it, and counted.
    let kmax = plan.feedback.iter().map(|k| k.amax()).fold(0.0, f64::max);
    assert!(kmax > 0.0);
    let clipped = planner::write_plan(&plan, &noise, header, 99, 0.5 * kmax, &mut p).unwrap();
    assert!(clipped > 0);
    assert!(
        p.validate_plan(
            &PolicyLimits::shape_only(7, 2, 1, 0.5 * kmax),
            None,
            (99, 12)
        )
        .is_ok()
    );
    // Too few noise rows: refused.
    assert!(planner::write_plan(&plan, &noise[..3], header, 99, 1e9, &mut p).is_err());
}

/// `x' = A x + B u` with 18 states and 6 controls: the Jaco's size, which the planner's
/// fixed-size backward pass takes.
struct Linear18x6 {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
}

impl Dynamics for Linear18x6 {
    type Data = ();
    fn nx(&self) -> usize {
        18
    }
    fn nu(&self) -> usize {
        6
    }
    fn create_data(&self) {}
    fn calc(&self, _: &mut (), x: &DVector<f64>, u: &DVector<f64>, x_next: &mut DVector<f64>) {
        x_next.gemv(1.0, &self.a, x, 0.0);
        x_next.gemv(1.0, &self.b, u, 1.0);
    }
    fn calc_diff(
        &self,
        _: &mut (),
        _: &DVector<f64>,
        _: &DVector<f64>,
        fx: &mut DMatrix<f64>,
        fu: &mut DMatrix<f64>,
    ) {
        fx.copy_from(&self.a);
        fu.copy_from(&self.b);
    }
}

#[test]
fn the_fixed_size_backward_pass_plans_what_the_ilqr_does() {
    let mut r = TestRng::new(12);
    let dynamics = Linear18x6 {
        a: DMatrix::identity(18, 18) + r.matrix(18, 18, 0.03),
        b: r.matrix(18, 6, 0.1),
    };
    let cost = QuadraticCost {
        x_goal: r.vector(18, 1.0),
        q: r.spd(18, 1.0, 0.1),
        r: r.spd(6, 0.1, 0.01),
        qf: r.spd(18, 1.0, 1.0),
    };
    let x0 = r.vector(18, 0.5);
    let t_len = 25;
    let s = IlqrSettings::builder()
        .max_iterations(50)
        .action_limits(ActionLimits::symmetric(&DVector::from_element(6, 0.8)))
        .build();
    let mut ilqr = Ilqr::new(
        &dynamics,
        &cost,
        &x0,
        vec![DVector::zeros(6); t_len - 1],
        s.clone(),
    )
    .unwrap();
    let report = ilqr.solve();
    let truth = TrueModel(&dynamics);
    let mut planner = Planner::new(&truth, &cost, t_len, s).unwrap();
    let plan = planner.plan(0, &x0, WarmStart::Controls(&[])).unwrap();
    assert!(
        (plan.cost - report.cost).abs() < 1e-6 * report.cost.abs(),
        "{} vs {}",
        plan.cost,
        report.cost
    );
    for t in 0..t_len - 1 {
        assert!((&plan.us[t] - &ilqr.us[t]).amax() < 1e-4);
    }
}

/// The data of a fit on the linear system's random-action episodes, a base controller, and a
/// trajectory off both.
fn trust_setup(
    du: usize,
) -> (
    LearnedModelData,
    Vec<BaseStep>,
    Vec<DVector<f64>>,
    Vec<DVector<f64>>,
) {
    let mut sys = LinearSystem::new();
    if du == 2 {
        sys.b = DMatrix::from_row_slice(2, 2, &[0.05, -0.1, 0.3, 0.2]);
    }
    let (xs, us) = sys.episodes(8, 10, 0.01, 5);
    let (prior, fitted) = fit(&xs, &us, 2);
    let data = LearnedModelData::from_fit(&prior, &fitted, &trajectories(&xs, &us)).unwrap();
    let mut r = TestRng::new(11);
    let base = (0..9)
        .map(|_| BaseStep {
            feedback: DMatrix::from_fn(du, 2, |_, _| r.normal()),
            x: r.vector(2, 1.0),
            u: r.vector(du, 1.0),
            // Lower-triangular with a positive diagonal: a full factor for dU = 2.
            noise_chol: DMatrix::from_fn(du, du, |i, j| match i.cmp(&j) {
                std::cmp::Ordering::Less => 0.0,
                std::cmp::Ordering::Equal => 0.3 + r.normal().abs(),
                std::cmp::Ordering::Greater => 0.5 * r.normal(),
            }),
        })
        .collect();
    let x: Vec<DVector<f64>> = (0..10).map(|_| r.vector(2, 1.5)).collect();
    let u: Vec<DVector<f64>> = (0..9).map(|_| r.vector(du, 1.5)).collect();
    (data, base, x, u)
}

fn trust_cost(trust: &DataTrust, x: &[DVector<f64>], u: &[DVector<f64>]) -> CostData {
    let mut d = CostData::zeros(x.len(), 2, u[0].len());
    trust.add(&mut d, x, u, true, 0);
    d
}

const REG: f64 = 1e-6;

fn weights(action: f64, state: f64) -> TrustWeights {
    TrustWeights { action, state }
}

#[test]
fn the_trust_regions_action_term_is_the_base_controllers_noise_weighted_distance() {
    for du in [1, 2] {
        let (data, base, x, u) = trust_setup(du);
        let trust = DataTrust::new(&data, &base, weights(0.7, 0.0), REG).unwrap();
        let d = trust_cost(&trust, &x, &u);
        for t in 0..9 {
            let b = &base[t];
            let r = &u[t] - (&b.feedback * (&x[t] - &b.x) + &b.u);
            let sigma = &b.noise_chol * b.noise_chol.transpose();
            let want = 0.5 * 0.7 * (r.transpose() * sigma.try_inverse().unwrap() * &r)[(0, 0)];
            assert!(
                (d.l[t] - want).abs() <= 1e-9 * want.max(1.0),
                "dU = {du}, step {t}: {} against {want}",
                d.l[t]
            );
            // Zero at the base controller's action, whatever the state.
            let mut us = u.clone();
            us[t] = &b.feedback * (&x[t] - &b.x) + &b.u;
            let z = trust_cost(&trust, &x, &us);
            assert!(
                z.l[t].abs() <= 1e-12 && z.lu[t].amax() <= 1e-9,
                "dU = {du}, step {t}: {}",
                z.l[t]
            );
        }
        // The terminal knot has no action and no fit: nothing is added there.
        assert_eq!(d.l[9], 0.0);
    }
}

#[test]
fn the_trust_regions_state_term_is_the_states_marginal_distance_and_the_terms_add() {
    let (data, base, x, u) = trust_setup(1);
    // Without the action term no base controller is needed.
    let state = DataTrust::new(&data, &[], weights(0.0, 1.0), REG).unwrap();
    let action = DataTrust::new(&data, &base, weights(1.0, 0.0), REG).unwrap();
    let both = DataTrust::new(&data, &base, weights(1.0, 1.0), REG).unwrap();
    let (ds, da, db) = (
        trust_cost(&state, &x, &u),
        trust_cost(&action, &x, &u),
        trust_cost(&both, &x, &u),
    );
    for t in 0..9 {
        let s = &data.steps[t];
        let mut sxx = DMatrix::from_fn(2, 2, |i, j| s.cov[j * 3 + i]);
        for i in 0..2 {
            sxx[(i, i)] += REG;
        }
        let ex = &x[t] - DVector::from_row_slice(&s.mean[..2]);
        let dx2 = (ex.transpose() * sxx.cholesky().unwrap().inverse() * &ex)[(0, 0)];
        assert!(
            (ds.l[t] - 0.5 * dx2).abs() <= 1e-9 * dx2.max(1.0),
            "step {t}"
        );
        // The state term does not depend on the action.
        assert_eq!(ds.lu[t][0], 0.0);
        assert_eq!(ds.luu[t][(0, 0)], 0.0);
        assert!((ds.l[t] + da.l[t] - db.l[t]).abs() <= 1e-9 * db.l[t].max(1.0));
    }
}

#[test]
fn the_trust_regions_derivatives_are_its_values_finite_differences() {
    for du in [1, 2] {
        let (data, base, x, u) = trust_setup(du);
        let trust = DataTrust::new(&data, &base, weights(2.0, 0.3), REG).unwrap();
        let d = trust_cost(&trust, &x, &u);
        let n = 2 + du;
        let t = 4;
        let value = |x: &[DVector<f64>], u: &[DVector<f64>]| {
            let mut c = CostData::zeros(x.len(), 2, du);
            trust.add(&mut c, x, u, false, 0);
            c.l[t]
        };
        let grad = |x: &[DVector<f64>], u: &[DVector<f64>]| {
            let c = trust_cost(&trust, x, u);
            (0..n)
                .map(|i| if i < 2 { c.lx[t][i] } else { c.lu[t][i - 2] })
                .collect::<Vec<f64>>()
        };
        // ∂²l/∂z_r∂z_c from the blocks lxx, luu and lux (dU×dX).
        let hess = |r: usize, c: usize| match (r < 2, c < 2) {
            (true, true) => d.lxx[t][(r, c)],
            (false, false) => d.luu[t][(r - 2, c - 2)],
            (false, true) => d.lux[t][(r - 2, c)],
            (true, false) => d.lux[t][(c - 2, r)],
        };
        let g0 = grad(&x, &u);
        let h = 1e-5;
        for i in 0..n {
            let (mut xp, mut up) = (x.to_vec(), u.to_vec());
            let (mut xm, mut um) = (x.to_vec(), u.to_vec());
            if i < 2 {
                xp[t][i] += h;
                xm[t][i] -= h;
            } else {
                up[t][i - 2] += h;
                um[t][i - 2] -= h;
            }
            let fd = (value(&xp, &up) - value(&xm, &um)) / (2.0 * h);
            assert!(
                (fd - g0[i]).abs() <= 1e-5 * g0[i].abs().max(1.0),
                "dU = {du}, entry {i}: {fd} against {}",
                g0[i]
            );
            let (gp, gm) = (grad(&xp, &up), grad(&xm, &um));
            for r in 0..n {
                let fd = (gp[r] - gm[r]) / (2.0 * h);
                assert!(
                    (fd - hess(r, i)).abs() <= 1e-5 * fd.abs().max(1.0),
                    "dU = {du}, ({r}, {i}): {fd} against {}",
                    hess(r, i)
                );
            }
        }
        // Knots before `first` are left alone.
        let mut c = CostData::zeros(x.len(), 2, du);
        trust.add(&mut c, &x, &u, true, 5);
        assert!(c.l[..5].iter().all(|v| *v == 0.0) && c.l[5] > 0.0);
    }
}

#[test]
fn the_trust_region_refuses_bad_weights_and_a_base_controller_that_does_not_fit_naming_them() {
    let (data, base, _, _) = trust_setup(1);
    for (w, b, field) in [
        (weights(-1.0, 0.0), &base[..], "trust.action"),
        (weights(0.0, f64::NAN), &base[..], "trust.state"),
        (weights(1.0, 0.0), &base[..3], "base controller"),
    ] {
        let e = DataTrust::new(&data, b, w, REG).unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    }
    let mut wide = base.clone();
    wide[2].feedback = DMatrix::zeros(1, 3);
    let e = DataTrust::new(&data, &wide, weights(1.0, 0.0), REG)
        .unwrap_err()
        .to_string();
    assert!(e.contains("base controller step 2"), "{e}");
    let mut singular = base;
    singular[1].noise_chol[(0, 0)] = 0.0;
    let e = DataTrust::new(&data, &singular, weights(1.0, 0.0), REG)
        .unwrap_err()
        .to_string();
    assert!(e.contains("base controller step 1"), "{e}");
}
