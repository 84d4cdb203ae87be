//! The lectures' model-based RL before GPS, per condition: one global learned model and an iLQR
//! plan on it (`[algorithm] kind = "mbrl-v0.5"`, `"mbrl-v1.0"`, and `"mpc"`'s iterations).
//!
//! - **The model**: the GMM over `[x_t; u_t; x_{t+1}]` of every episode given to it (the dynamics
//!   prior of GPS, its buffer raised to hold them all: [`model_prior_settings`]), and per-step
//!   linear-Gaussian fits `x_{t+1} ≈ F_t [x_t; u_t] + f_t` on the same episodes under that prior
//!   (Bayesian linear regression with the GMM's normal-inverse-Wishart prior at each step).
//!   v0.5 fits it once, on iteration 0's episodes of the initial controller; v1.0 and MPC add each
//!   iteration's episodes and refit.
//! - **The plan**: iLQR from the condition's start on the per-step fits (time-varying affine
//!   dynamics, the configured non-quadratic cost expanded to second order about the current
//!   nominal each iteration, Levenberg–Marquardt regularisation of `Q_uu`, a backtracking line
//!   search on the model's rollout, actions clamped into the limits), warm-started from the
//!   previous plan's actions. Its feedback gains `K_t`, states `x̂_t` and actions `û_t` become the
//!   next policy `u = K_t (x − x̂_t) + û_t + L_t ε_t`, with the exploration noise `L_t` of the
//!   initial controller.
//!
//! The plan trusts the model everywhere it goes: no trust region keeps it near the data (GPS's KL
//! bound does), which is the distribution mismatch the lectures warn of.

use learner_core::cost::{Cost, quadratic_about_origin};
use learner_core::dynamics::{
    DynamicsPriorGmm, FitSettings, LinearGaussianDynamics, PriorGmmSettings, PriorState,
    fit_lr_prior,
};
use learner_core::gps::{GpsError, Trajectory};
use learner_core::traj_opt::lg_update::LinearGaussianController;
use learner_core::traj_opt::lqr::{LqrProblem, LqrStatus, solve as lqr_solve};
use nalgebra::{DMatrix, DVector};

use crate::config::RunConfig;

/// The prior settings of the model-based algorithms: GPS's (`[dynamics]`), the buffer raised to
/// every episode the run collects (`run.iterations × run.samples_per_iteration`, at least
/// `dynamics.max_samples`), so the GMM is fitted on all data.
pub fn model_prior_settings(cfg: &RunConfig) -> PriorGmmSettings {
    let mut s = crate::gps::learner_settings(cfg).prior;
    let all = cfg.run.iterations * cfg.run.samples_per_iteration + 1;
    s.max_samples = s.max_samples.max(all);
    s
}

/// An iLQR plan over the whole horizon: what the next policy runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Planned states `x̂_t`, `T`.
    pub x: Vec<DVector<f64>>,
    /// Planned actions `û_t`, `T`.
    pub u: Vec<DVector<f64>>,
    /// Feedback gains `K_t` (`dU×dX`), `T`.
    pub k: Vec<DMatrix<f64>>,
    /// The plan's cost under the model.
    pub cost: f64,
    /// iLQR iterations that improved the cost.
    pub iterations: usize,
    /// Gain entries clipped to `algorithm.max_feedback`.
    pub gains_clipped: usize,
}

/// One condition's global model and plan.
#[derive(Debug, Clone)]
pub struct ModelLearner {
    prior: DynamicsPriorGmm,
    fit_settings: FitSettings,
    /// The episodes the model is fitted on (`T×dX`, `T×dU`), oldest first.
    x: Vec<DMatrix<f64>>,
    u: Vec<DMatrix<f64>>,
    /// The per-step fits on them (after the first [`fit`](Self::fit)).
    pub fitted: Option<LinearGaussianDynamics>,
    /// The exploration noise covariance `Σ_t` of the plans' policies (the initial controller's).
    noise: Vec<DMatrix<f64>>,
    /// The last plan.
    pub plan: Option<Plan>,
    /// The controller that ran before the last plan's (what a refused policy falls back to).
    previous: Option<(LinearGaussianController, Vec<DVector<f64>>)>,
}

fn rows(m: &DMatrix<f64>) -> Vec<DVector<f64>> {
    (0..m.nrows()).map(|t| m.row(t).transpose()).collect()
}

fn to_matrix(rows: &[DVector<f64>]) -> DMatrix<f64> {
    let n = rows.first().map_or(0, |r| r.len());
    DMatrix::from_fn(rows.len(), n, |t, j| rows[t][j])
}

impl ModelLearner {
    /// A learner with no data yet; its plans explore with `initial`'s noise.
    pub fn new(cfg: &RunConfig, initial: &LinearGaussianController) -> Result<Self, GpsError> {
        Ok(Self {
            prior: DynamicsPriorGmm::new(model_prior_settings(cfg))?,
            fit_settings: crate::gps::learner_settings(cfg).fit,
            x: Vec::new(),
            u: Vec::new(),
            fitted: None,
            noise: initial.pol_covar.clone(),
            plan: None,
            previous: None,
        })
    }

    /// The learner as a checkpoint left it: the prior's `state` over the `buffer` episodes it
    /// held (re-fitted per step, exactly as before), the plan to warm-start from (`current`'s
    /// actions and gains about its nominal).
    pub fn restore(
        cfg: &RunConfig,
        initial: &LinearGaussianController,
        state: &PriorState,
        buffer: &[Trajectory<'_>],
        current: (&LinearGaussianController, &[DVector<f64>]),
    ) -> Result<Self, GpsError> {
        let mut l = Self::new(cfg, initial)?;
        l.x = buffer.iter().map(|e| to_matrix(e.x)).collect();
        l.u = buffer.iter().map(|e| to_matrix(e.u)).collect();
        l.prior = DynamicsPriorGmm::restore(model_prior_settings(cfg), state, &l.x, &l.u)?;
        if l.x.len() >= 2 {
            l.fitted = Some(fit_lr_prior(&l.x, &l.u, &l.prior, &l.fit_settings)?);
        }
        let (c, nominal) = current;
        if nominal.len() == c.horizon() {
            l.plan = Some(Plan {
                x: nominal.to_vec(),
                u: (0..c.horizon())
                    .map(|t| &c.feedback[t] * &nominal[t] + &c.feedforward[t])
                    .collect(),
                k: c.feedback.clone(),
                cost: f64::NAN,
                iterations: 0,
                gains_clipped: 0,
            });
        }
        Ok(l)
    }

    /// The prior's state, for the checkpoint.
    pub fn prior_state(&self) -> PriorState {
        self.prior.state()
    }

    /// The prior (the GMM over `[x, u, x']`).
    pub fn prior(&self) -> &DynamicsPriorGmm {
        &self.prior
    }

    /// The episodes the model is fitted on.
    pub fn episodes(&self) -> usize {
        self.x.len()
    }

    /// Adds `episodes` to the model's data and refits it: the GMM by EM (warm-started), then the
    /// per-step fits on all its data. Returns the EM iterations.
    pub fn fit(&mut self, episodes: &[Trajectory<'_>]) -> Result<usize, GpsError> {
        let x: Vec<DMatrix<f64>> = episodes.iter().map(|e| to_matrix(e.x)).collect();
        let u: Vec<DMatrix<f64>> = episodes.iter().map(|e| to_matrix(e.u)).collect();
        let em = self.prior.update(&x, &u)?;
        self.x.extend(x);
        self.u.extend(u);
        self.fitted = Some(fit_lr_prior(
            &self.x,
            &self.u,
            &self.prior,
            &self.fit_settings,
        )?);
        Ok(em.iterations)
    }

    /// The model as the MPC process reads it: the mixture, and per step the fit with the mean
    /// and posterior covariance of `[x_t; u_t]` over the model's data.
    pub fn learned_model(
        &self,
    ) -> Result<learner_core::mpc::LearnedModelData, learner_core::mpc::MpcError> {
        let fitted = self
            .fitted
            .as_ref()
            .ok_or_else(|| learner_core::mpc::MpcError::Invalid {
                field: "steps".into(),
                reason: "no model fitted yet".into(),
            })?;
        let fd = learner_core::gps::FittedDynamics {
            dynamics: learner_core::traj_opt::lg_update::LinearGaussianDynamics {
                fm: fitted.fm.clone(),
                fv: fitted.fv.clone(),
                dyn_covar: fitted.dyn_covar.clone(),
            },
            x0mu: DVector::zeros(0),
            x0sigma: DMatrix::zeros(0, 0),
            em_iterations: 0,
        };
        let xs: Vec<Vec<DVector<f64>>> = self.x.iter().map(rows).collect();
        let us: Vec<Vec<DVector<f64>>> = self.u.iter().map(rows).collect();
        let trajectories: Vec<Trajectory<'_>> = xs
            .iter()
            .zip(&us)
            .map(|(x, u)| Trajectory { x, u })
            .collect();
        learner_core::mpc::LearnedModelData::from_fit(&self.prior, &fd, &trajectories)
    }

    /// The noise covariances `Σ_t` of the plans' policies.
    pub fn noise(&self) -> &[DMatrix<f64>] {
        &self.noise
    }

    /// Plans from `x0` on the fitted model with `cost` (iLQR, `iterations` at most), warm-started
    /// from the last plan's actions (zeros at first), actions within `limits`, gains clipped to
    /// `max_feedback`. The plan is kept ([`plan`](Self::plan)).
    pub fn replan(
        &mut self,
        cost: &dyn Cost,
        x0: &DVector<f64>,
        limits: Option<&[f64]>,
        iterations: usize,
        max_feedback: Option<f64>,
        tracking: Option<&DVector<f64>>,
    ) -> Result<&mut Plan, GpsError> {
        let fit = self
            .fitted
            .as_ref()
            .ok_or(GpsError::UpdateFailed("no model fitted yet"))?;
        let (t_n, nu) = (fit.fm.len(), fit.fm[0].ncols() - x0.len());
        let warm = match &self.plan {
            Some(p) if p.u.len() == t_n => p.u.clone(),
            _ => vec![DVector::zeros(nu); t_n],
        };
        let mut plan = ilqr_on_fits(fit, cost, x0, warm, limits, iterations, tracking)?;
        if let Some(b) = max_feedback {
            for k in &mut plan.k {
                for v in k.iter_mut() {
                    if v.abs() > b {
                        *v = v.signum() * b;
                        plan.gains_clipped += 1;
                    }
                }
            }
        }
        Ok(self.plan.insert(plan))
    }

    /// The last plan as a controller and its nominal states: `K_t`, `k_t = û_t − K_t x̂_t`, and
    /// the initial controller's noise `Σ_t`. Remembers `running` (the controller it replaces) for
    /// [`take_back`](Self::take_back).
    pub fn controller(
        &mut self,
        running: (LinearGaussianController, Vec<DVector<f64>>),
    ) -> Result<(LinearGaussianController, Vec<DVector<f64>>), GpsError> {
        let p = self
            .plan
            .as_ref()
            .ok_or(GpsError::UpdateFailed("no plan yet"))?;
        let kk = (0..p.u.len())
            .map(|t| &p.u[t] - &p.k[t] * &p.x[t])
            .collect();
        let c = LinearGaussianController::from_covariance(p.k.clone(), kk, self.noise.clone())
            .map_err(|e| GpsError::Initial(e.to_string()))?;
        self.previous = Some(running);
        Ok((c, p.x.clone()))
    }

    /// The controller that ran before the last plan's, once (a refused policy falls back to it).
    pub fn take_back(&mut self) -> Option<(LinearGaussianController, Vec<DVector<f64>>)> {
        self.previous.take()
    }
}

/// The fraction of the executor's speed limits (`task.velocity_limits`) a plan keeps to: the
/// plan's speeds are a learned model's prediction, and the arm that runs the policy deviates
/// from them.
pub const PLAN_SPEED_FRACTION: f64 = 0.4;

/// The weight of the plan's speed penalty, per (rad/s)² beyond the limit and step.
pub const PLAN_SPEED_WEIGHT: f64 = 1e5;

/// How far inside the plant's joint position limits a plan keeps [rad] (the executor aborts an
/// episode within its `position_margin`, 0.05 rad for the Jaco 2).
pub const PLAN_POSITION_MARGIN: f64 = 0.15;

/// A cost plus `½ w Σ_j max(0, |q̇_j| − v_j)²` and `½ w Σ_j (distance of q_j beyond [lo_j, hi_j])²`
/// per step: the plan on a learned model kept within the executor's speed limits `v` and inside
/// the joint position limits (both abort an episode beyond them), as the known-model baseline
/// keeps to the speed limits.
pub struct SpeedLimited<'a> {
    /// The run's cost.
    pub inner: &'a dyn Cost,
    /// The first joint-velocity index of the state.
    pub qd_at: usize,
    /// The limits `v_j` [rad/s].
    pub limits: Vec<f64>,
    /// The first joint-position index of the state and the ranges `[lo_j, hi_j]` (`None`:
    /// unlimited).
    pub positions: Option<(usize, Vec<Option<[f64; 2]>>)>,
    /// `w`.
    pub weight: f64,
}

impl SpeedLimited<'_> {
    fn add(&self, data: &mut learner_core::cost::CostData, x: &[DVector<f64>], diff: bool) {
        for (t, xt) in x.iter().enumerate() {
            let mut hinge = |i: usize, e: f64, sign: f64| {
                if e > 0.0 {
                    data.l[t] += 0.5 * self.weight * e * e;
                    if diff {
                        data.lx[t][i] += self.weight * e * sign;
                        data.lxx[t][(i, i)] += self.weight;
                    }
                }
            };
            for (j, v) in self.limits.iter().enumerate() {
                let i = self.qd_at + j;
                hinge(i, xt[i].abs() - v, xt[i].signum());
            }
            if let Some((q_at, ranges)) = &self.positions {
                for (j, r) in ranges.iter().enumerate() {
                    if let Some([lo, hi]) = r {
                        let i = q_at + j;
                        hinge(i, xt[i] - hi, 1.0);
                        hinge(i, lo - xt[i], -1.0);
                    }
                }
            }
        }
    }
}

/// The joint position ranges a plan keeps to: the plant's limits less `margin` (`None` for an
/// unlimited joint).
pub fn plan_position_ranges(cfg: &RunConfig, margin: f64) -> Vec<Option<[f64; 2]>> {
    use sim_plant::plant::Plant;
    sim_plant::any::AnyPlant::from_name(&cfg.task.plant, None)
        .map(|p| {
            p.limits()
                .position
                .iter()
                .map(|l| l.map(|[lo, hi]| [lo + margin, hi - margin]))
                .collect()
        })
        .unwrap_or_default()
}

impl Cost for SpeedLimited<'_> {
    fn calc(
        &self,
        data: &mut learner_core::cost::CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
    ) {
        self.inner.calc(data, x, u);
        self.add(data, x, false);
    }
    fn calc_diff(
        &self,
        data: &mut learner_core::cost::CostData,
        x: &[DVector<f64>],
        u: &[DVector<f64>],
    ) {
        self.inner.calc_diff(data, x, u);
        self.add(data, x, true);
    }
}

/// Makes a plan's states `x̂_t` consistent with the arm, in place: joint positions clamped into
/// the plant's position limits less `margin` [rad], joint speeds into `task.velocity_limits`
/// (when given), and the end-effector points and their velocities recomputed from the joints by
/// the plant's kinematics. A plan on a learned model predicts the end-effector blocks by the
/// model's linear fits, which far from the data put them where the arm cannot be (and
/// controller-rt refuses a policy whose `x̂` leaves its state range); the policy's feedback then
/// acts about a state the arm can be in.
pub fn consistent_nominal(
    cfg: &RunConfig,
    kin: Option<&crate::baseline::PlantKinematics>,
    margin: f64,
    xs: &mut [DVector<f64>],
) {
    use crate::config::StateBlock;
    use learner_core::cost::Kinematics;
    use sim_plant::plant::Plant;
    let task = &cfg.task;
    let n = task.joints;
    let q_at = task.block_start(StateBlock::JointPositions);
    let qd_at = task.block_start(StateBlock::JointVelocities);
    let ee_at = task.block_start(StateBlock::EePoints);
    let eev_at = task.block_start(StateBlock::EePointVelocities);
    let limits = sim_plant::any::AnyPlant::from_name(&task.plant, None)
        .map(|p| p.limits().position.clone())
        .unwrap_or_default();
    for x in xs.iter_mut() {
        if let Some(q) = q_at {
            for (j, lim) in limits.iter().enumerate().take(n) {
                if let Some([lo, hi]) = lim {
                    x[q + j] = x[q + j].clamp(lo + margin, hi - margin);
                }
            }
        }
        if let (Some(qd), Some(v)) = (qd_at, &task.velocity_limits) {
            for (j, b) in v.iter().enumerate().take(n) {
                x[qd + j] = x[qd + j].clamp(-0.95 * b, 0.95 * b);
            }
        }
        let (Some(q), Some(k)) = (q_at, kin) else {
            continue;
        };
        let qv: Vec<f64> = x.as_slice()[q..q + n].to_vec();
        let (p, jac) = k.points_and_jacobian(&qv);
        if p.iter().any(|v| !v.is_finite()) {
            continue;
        }
        if let Some(e) = ee_at
            && e + p.len() <= x.len()
        {
            x.rows_mut(e, p.len()).copy_from(&p);
        }
        if let (Some(ev), Some(qd)) = (eev_at, qd_at) {
            let v = &jac * x.rows(qd, n);
            if ev + v.len() <= x.len() {
                x.rows_mut(ev, v.len()).copy_from(&v);
            }
        }
    }
}

/// How much stiffer than the initial controller's hold the plans' tracking is (its state weights
/// × this): a plan on a learned model leads the arm where the model is least accurate, and weak
/// gains let the arm drift from the plan into the executor's limits.
pub const TRACKING_STIFFNESS: f64 = 100.0;

/// The tracking weights of the plans' feedback: the initial controller's LQR hold cost
/// (`init_lqr`: `stiffness / init_var` on the joint positions, `stiffness · stiffness_vel /
/// init_var` on the joint speeds, `1 / init_var` on the actions), so the plan's policy holds to
/// its nominal against the exploration noise at least as the initial controller held its start
/// (with the task's cost alone the gains come out weak: the cost hardly weighs the state). `None`
/// for `init_pd`.
pub fn tracking_weights(cfg: &RunConfig) -> Option<DVector<f64>> {
    use crate::config::{InitialController, StateBlock};
    let InitialController::Lqr {
        init_var,
        stiffness,
        stiffness_vel,
        ..
    } = &cfg.initial_controller
    else {
        return None;
    };
    let task = &cfg.task;
    let (dx, du) = (task.dx(), task.du());
    let mut h = DVector::zeros(dx + du);
    if let Some(q) = task.block_start(StateBlock::JointPositions) {
        h.rows_mut(q, task.joints).fill(stiffness / init_var);
    }
    if let Some(qd) = task.block_start(StateBlock::JointVelocities) {
        h.rows_mut(qd, task.joints)
            .fill(stiffness * stiffness_vel / init_var);
    }
    h.rows_mut(0, dx).scale_mut(TRACKING_STIFFNESS);
    h.rows_mut(dx, du).fill(1.0 / init_var);
    Some(h)
}

/// The model's rollout of `us` from `x0`: `T` states (`x_{t+1} = F_t [x_t; u_t] + f_t`).
fn rollout(
    fit: &LinearGaussianDynamics,
    x0: &DVector<f64>,
    us: &[DVector<f64>],
) -> Vec<DVector<f64>> {
    let nx = x0.len();
    let mut xs = Vec::with_capacity(us.len());
    let mut x = x0.clone();
    for (t, u) in us.iter().enumerate() {
        if t + 1 < us.len() {
            let mut y = DVector::zeros(nx + u.len());
            y.rows_mut(0, nx).copy_from(&x);
            y.rows_mut(nx, u.len()).copy_from(u);
            let next = &fit.fm[t] * y + &fit.fv[t];
            xs.push(std::mem::replace(&mut x, next));
        } else {
            xs.push(x.clone());
        }
    }
    xs
}

fn clamp(u: &mut DVector<f64>, limits: Option<&[f64]>) {
    if let Some(l) = limits {
        for (v, b) in u.iter_mut().zip(l) {
            *v = v.clamp(-b, *b);
        }
    }
}

/// iLQR on time-varying affine dynamics (the per-step fits) with a non-quadratic cost: per
/// iteration the cost's second-order expansion about the nominal, an LQR backward pass (`μ I`
/// added to `C_uu`), and a line search `u = ū + α (K x̄ + k − ū) + K (x − x̄)` on the model's
/// rollout; μ grows ×10 on a failed iteration and shrinks ÷2 on a success.
///
/// The feedback gains come from a last backward pass about the final nominal with `tracking`
/// (diagonal weights over `[x; u]`, when given) added to the cost's Hessian: an LQR tracking
/// controller about the plan at least as stiff as that cost makes it ([`tracking_weights`]).
pub fn ilqr_on_fits(
    fit: &LinearGaussianDynamics,
    cost: &dyn Cost,
    x0: &DVector<f64>,
    mut us: Vec<DVector<f64>>,
    limits: Option<&[f64]>,
    iterations: usize,
    tracking: Option<&DVector<f64>>,
) -> Result<Plan, GpsError> {
    let (nx, t_n) = (x0.len(), us.len());
    let nu = us.first().map_or(0, |u| u.len());
    for u in &mut us {
        clamp(u, limits);
    }
    let mut xs = rollout(fit, x0, &us);
    let mut j = cost.eval(&xs, &us).total();
    if !j.is_finite() {
        return Err(GpsError::UpdateFailed(
            "the warm start's cost is not finite",
        ));
    }
    let mut mu = 1e-6;
    let mut accepted = 0;
    let mut gains = vec![DMatrix::zeros(nu, nx); t_n];
    let mut have_gains = false;
    // The optimisation passes, then one pass about the final nominal for the gains (with the
    // tracking weights), however the optimisation ended.
    let mut last_pass = false;
    for _ in 0..iterations.max(1) + 40 {
        let d = cost.eval(&xs, &us);
        let e = quadratic_about_origin(&[(&xs, &us, &d)]);
        let mut cm = e.cm;
        for c in &mut cm {
            for i in nx..nx + nu {
                c[(i, i)] += mu;
            }
            if last_pass && let Some(h) = tracking {
                for i in 0..(nx + nu).min(h.len()) {
                    c[(i, i)] += h[i];
                }
            }
        }
        let problem = LqrProblem {
            nx,
            nu,
            fm: fit.fm.clone(),
            fv: fit.fv.clone(),
            cm,
            cv: e.cv,
        };
        let (status, sol) = lqr_solve(&problem)?;
        if status != LqrStatus::Solved {
            mu = (mu * 10.0).max(1e-4);
            if mu > 1e10 {
                break;
            }
            if !last_pass && mu > 1e3 {
                last_pass = true;
                mu = 1e-6;
            }
            continue;
        }
        if last_pass {
            gains.clone_from(&sol.feedback);
            have_gains = true;
            break;
        }
        if accepted >= iterations {
            last_pass = true;
            mu = 1e-6;
            continue;
        }
        let mut improved = false;
        for alpha in (0..10).map(|i| 0.5_f64.powi(i)) {
            let mut x = x0.clone();
            let mut new_x = Vec::with_capacity(t_n);
            let mut new_u = Vec::with_capacity(t_n);
            for t in 0..t_n {
                let star = &sol.feedback[t] * &xs[t] + &sol.feedforward[t];
                let mut u = &us[t] + alpha * (star - &us[t]) + &sol.feedback[t] * (&x - &xs[t]);
                clamp(&mut u, limits);
                let next = if t + 1 < t_n {
                    let mut y = DVector::zeros(nx + nu);
                    y.rows_mut(0, nx).copy_from(&x);
                    y.rows_mut(nx, nu).copy_from(&u);
                    Some(&fit.fm[t] * y + &fit.fv[t])
                } else {
                    None
                };
                new_x.push(x.clone());
                new_u.push(u);
                if let Some(n) = next {
                    x = n;
                }
            }
            let jn = cost.eval(&new_x, &new_u).total();
            if jn.is_finite() && jn < j {
                xs = new_x;
                us = new_u;
                j = jn;
                improved = true;
                break;
            }
        }
        if improved {
            accepted += 1;
            mu = (mu * 0.5).max(1e-6);
        } else {
            mu = (mu * 10.0).max(1e-4);
            // Converged (no descent left) when even a tiny step does not help at a large μ.
            if mu > 1e3 {
                last_pass = true;
                mu = 1e-6;
            }
        }
    }
    if !have_gains {
        return Err(GpsError::UpdateFailed(
            "iLQR on the learned model: no positive-definite backward pass",
        ));
    }
    Ok(Plan {
        x: xs,
        u: us,
        k: gains,
        cost: j,
        iterations: accepted,
        gains_clipped: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use learner_core::cost::{ActionCost, NormKind, NormWeights, Ramp, StateCost, SumCost};

    /// A double integrator per joint, `x = [q; q̇]`, dt = 0.05: the per-step "fits" exact.
    fn double_integrator(t_n: usize) -> LinearGaussianDynamics {
        let dt = 0.05;
        let mut fm = DMatrix::zeros(2, 3);
        fm[(0, 0)] = 1.0;
        fm[(0, 1)] = dt;
        fm[(1, 1)] = 1.0;
        fm[(0, 2)] = dt * dt;
        fm[(1, 2)] = dt;
        LinearGaussianDynamics {
            fm: vec![fm; t_n],
            fv: vec![DVector::zeros(2); t_n],
            dyn_covar: vec![DMatrix::identity(2, 2) * 1e-6; t_n],
            jitter: vec![0.0; t_n],
        }
    }

    fn reach_cost() -> SumCost {
        let mut c = SumCost::default();
        c.terms.push((1e-3, Box::new(ActionCost { wu: vec![1.0] })));
        c.terms.push((
            1.0,
            Box::new(StateCost {
                start: 0,
                target: vec![1.0],
                wp: vec![1.0],
                norm: NormWeights {
                    kind: NormKind::L1L2,
                    l1: 0.0,
                    l2: 1.0,
                    alpha: 1e-2,
                },
                ramp: Ramp::Constant,
                final_multiplier: 1.0,
            }),
        ));
        c
    }

    #[test]
    fn the_plan_reaches_the_target_on_the_model_within_the_limits() {
        let fit = double_integrator(60);
        let cost = reach_cost();
        let x0 = DVector::from_vec(vec![0.0, 0.0]);
        let start = cost
            .eval(
                &rollout(&fit, &x0, &vec![DVector::zeros(1); 60]),
                &vec![DVector::zeros(1); 60],
            )
            .total();
        let p = ilqr_on_fits(
            &fit,
            &cost,
            &x0,
            vec![DVector::zeros(1); 60],
            Some(&[5.0]),
            20,
            None,
        )
        .unwrap();
        assert!(p.cost < 0.2 * start, "{} vs {start}", p.cost);
        assert!((p.x[59][0] - 1.0).abs() < 0.05, "{}", p.x[59]);
        assert!(p.u.iter().all(|u| u[0].abs() <= 5.0));
        // The feedback pushes back towards the plan: more position → less action.
        assert!(p.k[10][(0, 0)] < 0.0, "{}", p.k[10]);
        assert!(p.iterations >= 1);
    }
}
