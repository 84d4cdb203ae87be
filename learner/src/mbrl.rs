//! The lectures' model-based RL before GPS, per condition: one global learned model and an iLQR
//! plan on it (`[algorithm] kind = "mbrl-v0.5"`, `"mbrl-v1.0"`, and `"mpc"`'s iterations).
//!
//! - **The model**: the GMM over `[x_t; u_t; x_{t+1}]` of every episode given to it (the dynamics
//!   prior of GPS, its buffer raised to hold them all: [`model_prior_settings`]), and per-step
//!   linear-Gaussian fits `x_{t+1} ≈ F_t [x_t; u_t] + f_t` on the same episodes under that prior
//!   (Bayesian linear regression with the GMM's normal-inverse-Wishart prior at each step).
//!   v0.5 fits it once, on iteration 0's episodes of the initial controller; v1.0 and MPC add each
//!   iteration's episodes and refit.
//! - **The plan**: the MPC process's planner (`learner_core::mpc::Planner`, one iLQR for v0.5,
//!   v1.0 and MPC) from the condition's start on that model (the per-step fits near their data,
//!   the GMM conditioned at `(x, u)` elsewhere), the run's cost plus a penalty beyond 40 % of the
//!   executor's speed limits and inside the joint position limits
//!   ([`crate::baseline::SpeedPenalty`]), actions in the limits, warm-started from the previous
//!   plan's actions. Its gains `K_t` (clipped to
//!   `algorithm.max_feedback`), states `x̂_t` (made consistent with the arm:
//!   [`consistent_nominal`]) and actions `û_t` become the next policy
//!   `u = K_t (x − x̂_t) + û_t + L_t ε_t`, with the exploration noise `L_t` of the initial
//!   controller.
//!
//! The plan trusts the model everywhere it goes: no trust region keeps it near the data (GPS's KL
//! bound does), which is the distribution mismatch the lectures warn of.

use learner_core::cost::Cost;
use learner_core::dynamics::{
    DynamicsPriorGmm, FitSettings, LinearGaussianDynamics, PriorGmmSettings, PriorState,
    fit_lr_prior,
};
use learner_core::gps::{GpsError, Trajectory};
use learner_core::traj_opt::lg_update::LinearGaussianController;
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
    ) -> Result<&mut Plan, GpsError> {
        let data = self
            .learned_model()
            .map_err(|e| GpsError::Initial(e.to_string()))?;
        let t_n = data.horizon;
        let nu = data.du;
        let warm = match &self.plan {
            Some(p) if p.u.len() == t_n => p.u.clone(),
            _ => vec![DVector::zeros(nu); t_n],
        };
        let mut plan = plan_on_learned_model(&data, cost, x0, &warm, limits, iterations)?;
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

/// The penalty of a plan on the learned model: beyond [`PLAN_SPEED_FRACTION`] of the task's
/// speed limits and within [`PLAN_POSITION_MARGIN`] of the plant's joint position limits, of
/// weight [`PLAN_SPEED_WEIGHT`] (`None` without speed limits or joint velocities in the state).
pub fn plan_penalty(cfg: &RunConfig) -> Option<crate::baseline::SpeedPenalty> {
    let task = &cfg.task;
    let qd_at = task.block_start(crate::config::StateBlock::JointVelocities)?;
    let v = task.velocity_limits.as_ref()?;
    Some(crate::baseline::SpeedPenalty {
        qd_at,
        limits: v.iter().map(|b| b * PLAN_SPEED_FRACTION).collect(),
        positions: task
            .block_start(crate::config::StateBlock::JointPositions)
            .map(|q| (q, plan_position_ranges(cfg, PLAN_POSITION_MARGIN))),
        weight: PLAN_SPEED_WEIGHT,
    })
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

/// The plan from the condition's start on the learned model with the MPC process's planner
/// (`learner_core::mpc::Planner`: iLQR over the per-step fits near their data and the GMM
/// conditioned at `(x, u)` elsewhere), `iterations` at most, from the controls `warm`, actions
/// within `limits`. The plan has `T` states, actions and gains (the last action and gain repeat
/// the step before: the last step's action moves nothing the cost sees).
pub fn plan_on_learned_model(
    data: &learner_core::mpc::LearnedModelData,
    cost: &dyn Cost,
    x0: &DVector<f64>,
    warm: &[DVector<f64>],
    limits: Option<&[f64]>,
    iterations: usize,
) -> Result<Plan, GpsError> {
    use learner_core::mpc::{LearnedModel, ModelSettings, Planner, WarmStart};
    use learner_core::traj_opt::ilqr::IlqrSettings;
    let err = |e: learner_core::mpc::MpcError| GpsError::Initial(format!("the plan: {e}"));
    let model = LearnedModel::new(data, ModelSettings::default()).map_err(err)?;
    let mut settings = IlqrSettings::builder().max_iterations(iterations.max(1));
    if let Some(l) = limits {
        let b = DVector::from_column_slice(l);
        settings = settings
            .action_limits(learner_core::traj_opt::linear_gaussian::ActionLimits::symmetric(&b));
    }
    let t_n = data.horizon;
    let mut planner = Planner::new(&model, cost, t_n, settings.build()).map_err(err)?;
    let p = planner
        .plan(0, x0, WarmStart::Controls(&warm[..warm.len().min(t_n - 1)]))
        .map_err(err)?;
    let mut u = p.us.clone();
    let mut k = p.feedback.clone();
    if let (Some(lu), Some(lk)) = (u.last().cloned(), k.last().cloned()) {
        u.push(lu);
        k.push(lk);
    }
    if !(p.cost.is_finite() && p.xs.len() == t_n && u.len() == t_n) {
        return Err(GpsError::UpdateFailed(
            "the plan on the learned model is not finite",
        ));
    }
    Ok(Plan {
        x: p.xs,
        u,
        k,
        cost: p.cost,
        iterations: p.iterations,
        gains_clipped: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Box2D arm scenario, its initial controller's noisy episodes on the simulator's model.
    #[test]
    fn the_plan_on_the_learned_model_improves_on_the_initial_controller() {
        let cfg = RunConfig::parse(
            include_str!("../../config/learn_arm2d.toml"),
            "learn_arm2d.toml",
        )
        .unwrap();
        let x0 = crate::run::initial_state(&cfg, 0).unwrap();
        let initial = crate::gps::initial_controller(&cfg, &x0).unwrap();
        let dynamics = crate::baseline::plant_dynamics(&cfg, None).unwrap();
        let limits = cfg.task.action_limits.clone();
        let eps =
            crate::mpc::simulate_episodes(&dynamics, &x0, &initial, limits.as_deref(), 1.0, 5, 3);
        let cost = crate::run::build_cost(&cfg, 0, None).unwrap();
        let trajectories: Vec<Trajectory<'_>> =
            eps.iter().map(|(x, u)| Trajectory { x, u }).collect();
        let start = eps
            .iter()
            .map(|(x, u)| cost.eval(x, u).total())
            .sum::<f64>()
            / eps.len() as f64;
        let mut m = ModelLearner::new(&cfg, &initial).unwrap();
        m.fit(&trajectories).unwrap();
        assert_eq!(m.episodes(), 5);
        let plan = m
            .replan(cost.as_ref(), &x0, limits.as_deref(), 20, Some(100.0))
            .unwrap()
            .clone();
        assert_eq!((plan.x.len(), plan.u.len(), plan.k.len()), (100, 100, 100));
        assert!(
            plan.cost < start,
            "plan {} vs the episodes' {start}",
            plan.cost
        );
        assert!(plan.k.iter().all(|k| k.amax() <= 100.0));
        assert!(plan.u.iter().all(|u| u.amax() <= 10.0 + 1e-9));
        // The policy: û = K x̂ + k, the initial controller's noise.
        let (c, nominal) = m
            .controller((initial.clone(), vec![x0.clone(); 100]))
            .unwrap();
        let u5 = &c.feedback[5] * &nominal[5] + &c.feedforward[5];
        assert!((u5 - &plan.u[5]).norm() < 1e-9);
        assert_eq!(c.pol_covar[7], initial.pol_covar[7]);
        assert!(m.take_back().is_some() && m.take_back().is_none());
    }
}
