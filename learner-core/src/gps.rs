//! The learning iteration on plain data: the lectures' model-based RL step for one condition.
//!
//! Given the episodes the current controller produced, one iteration
//! 1. evaluates the cost and its derivatives on every episode and averages the quadratic
//!    expansions about the origin (`traj_info/cc, cv, Cm`);
//! 2. updates the GMM dynamics prior with the episodes and fits per-step linear-Gaussian dynamics
//!    and the initial-state distribution;
//! 3. from the second iteration on, adapts the step multiplier from the predicted and the actual
//!    improvement (three Laplace estimates);
//! 4. solves the KL-constrained, torque-limited LQR update for the next controller.
//!
//! The iteration runs as three stages the caller can time or observe one by one:
//! [`ConditionLearner::evaluate_cost`], [`ConditionLearner::fit`] and [`ConditionLearner::update`]
//! ([`ConditionLearner::iterate`] runs all three).
//!
//! Nothing here knows about processes, links, files or clocks: the learning loop (the `learner`
//! crate's run) feeds it the episodes as [`Trajectory`] slices and ships the controller it returns.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::cost::{Cost, quadratic_about_origin};
use crate::dynamics::{
    DynamicsError, DynamicsPriorGmm, FitSettings, PriorGmmSettings, PriorState, fit_initial_state,
    fit_lr_prior,
};
use crate::traj_opt::TrajOptError;
use crate::traj_opt::lg_update::{
    ActionLimits, CostExpansion, LgUpdate, LgUpdateReport, LgUpdateSettings, LgUpdateStatus,
    LinearGaussianController, LinearGaussianDynamics, StepSizeRule, TrajInfo, estimate_cost,
    project_into_limits,
};
use crate::traj_opt::lqr::{LqrProblem, LqrStatus, solve as lqr_solve};

/// Failures of a learning iteration.
#[derive(Debug, thiserror::Error)]
pub enum GpsError {
    /// The dynamics could not be fitted.
    #[error("dynamics fit: {0}")]
    Dynamics(#[from] DynamicsError),
    /// The trajectory optimiser refused its input.
    #[error("trajectory update: {0}")]
    TrajOpt(#[from] TrajOptError),
    /// The numerics ran but produced no usable controller.
    #[error("trajectory update failed: {0}")]
    UpdateFailed(&'static str),
    /// No usable episode.
    #[error("no usable episode for condition {0}")]
    NoEpisodes(usize),
    /// The initial controller could not be built.
    #[error("initial controller: {0}")]
    Initial(String),
}

/// What one iteration for one condition produced.
#[derive(Debug, Clone)]
pub struct IterationReport {
    /// The next controller.
    pub controller: LinearGaussianController,
    /// Mean over the episodes of the summed true cost.
    pub mean_cost: f64,
    /// KL of the new controller's trajectory distribution from the old one's.
    pub kl: f64,
    /// η of the update.
    pub eta: f64,
    /// The step multiplier used.
    pub step_mult: f64,
    /// Laplace estimate of the new controller's expected cost under the fitted model.
    pub expected_cost: f64,
    /// Status of the update.
    pub status: LgUpdateStatus,
    /// EM iterations of the prior update.
    pub em_iterations: usize,
    /// Extra backward/forward passes that brought the new gains within `max_feedback` (0: the
    /// update's gains were within it, or there is no bound).
    pub gain_bound_passes: usize,
}

/// One episode as the learner sees it: its states and actions, `T` of each.
#[derive(Debug, Clone, Copy)]
pub struct Trajectory<'a> {
    /// `x_t`, `t < T`.
    pub x: &'a [DVector<f64>],
    /// `u_t`, `t < T`.
    pub u: &'a [DVector<f64>],
}

/// What [`ConditionLearner::evaluate_cost`] produced: the mean cost of the episodes and their
/// averaged quadratic cost expansion.
#[derive(Debug, Clone)]
pub struct CostEvaluation {
    /// Mean over the episodes of the summed true cost.
    pub mean_cost: f64,
    /// `cc, cv, Cm` per step, about the origin.
    pub expansion: CostExpansion,
}

/// What [`ConditionLearner::fit`] produced: the fitted dynamics and initial-state distribution.
#[derive(Debug, Clone)]
pub struct FittedDynamics {
    /// Per-step linear-Gaussian dynamics.
    pub dynamics: LinearGaussianDynamics,
    /// Mean of the initial state.
    pub x0mu: DVector<f64>,
    /// Covariance of the initial state.
    pub x0sigma: DMatrix<f64>,
    /// EM iterations of the prior update.
    pub em_iterations: usize,
}

/// The learner's state for one condition, carried between iterations.
#[derive(Debug, Clone)]
pub struct ConditionLearner {
    /// The controller the next episodes run with.
    pub controller: LinearGaussianController,
    /// Its predicted mean state trajectory `x̂_t` (the operating point sent with the policy).
    pub nominal: Vec<DVector<f64>>,
    /// The step multiplier.
    pub step_mult: f64,
    /// The dual variable η carried over.
    pub eta: f64,
    prior: DynamicsPriorGmm,
    /// The controller that ran before `controller` (what a refused update falls back to).
    previous: Option<LinearGaussianController>,
    previous_nominal: Vec<DVector<f64>>,
    /// The step-size rule's inputs from the last iteration, for the next one.
    step_estimates: Option<StepEstimates>,
    settings: LearnerSettings,
}

/// The two Laplace cost estimates the step-size rule takes from the last iteration's model: of
/// the controller that ran then (`previous`) and of the one that runs next (`predicted`). The
/// next iteration compares them with its own estimate of the latter under the new model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepEstimates {
    /// The estimated cost of the controller that ran, under its own iteration's model.
    pub previous: f64,
    /// The estimated cost of the updated controller, under the same model.
    pub predicted: f64,
}

/// A controller and its operating point exactly, for a checkpoint. (A policy file holds what the
/// executor runs, `û = K x̂ + k`, from which `k` comes back only to rounding.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerState {
    /// `K_t`, column-major `dU×dX`.
    pub feedback: Vec<Vec<f64>>,
    /// `k_t`.
    pub feedforward: Vec<Vec<f64>>,
    /// `Σ_t`, column-major `dU×dU`.
    pub pol_covar: Vec<Vec<f64>>,
    /// `R_t` (`Σ_t = R_tᵀ R_t`), column-major.
    pub chol_pol_covar: Vec<Vec<f64>>,
    /// `Σ_t⁻¹`, column-major.
    pub inv_pol_covar: Vec<Vec<f64>>,
    /// `x̂_t`.
    pub nominal: Vec<Vec<f64>>,
}

impl ControllerState {
    /// The state of `controller` with its operating point `nominal`.
    pub fn of(controller: &LinearGaussianController, nominal: &[DVector<f64>]) -> Self {
        let flat = |v: &[DMatrix<f64>]| v.iter().map(|m| m.as_slice().to_vec()).collect();
        let vecs = |v: &[DVector<f64>]| v.iter().map(|m| m.as_slice().to_vec()).collect();
        Self {
            feedback: flat(&controller.feedback),
            feedforward: vecs(&controller.feedforward),
            pol_covar: flat(&controller.pol_covar),
            chol_pol_covar: flat(&controller.chol_pol_covar),
            inv_pol_covar: flat(&controller.inv_pol_covar),
            nominal: vecs(nominal),
        }
    }

    /// The controller and operating point, for `horizon` steps of `dx` states and `du` actions;
    /// an error names the first list or entry of the wrong size, or what
    /// [`LinearGaussianController::validate`] refuses.
    pub fn controller(
        &self,
        horizon: usize,
        dx: usize,
        du: usize,
    ) -> Result<(LinearGaussianController, Vec<DVector<f64>>), String> {
        let mats = |name: &str, v: &[Vec<f64>], r: usize, c: usize| {
            if v.len() != horizon {
                return Err(format!("{name}: {} steps, not {horizon}", v.len()));
            }
            v.iter()
                .enumerate()
                .map(|(t, m)| {
                    if m.len() == r * c {
                        Ok(DMatrix::from_column_slice(r, c, m))
                    } else {
                        Err(format!("{name}[{t}]: {} values, not {r}×{c}", m.len()))
                    }
                })
                .collect::<Result<Vec<_>, String>>()
        };
        let vecs = |name: &str, v: &[Vec<f64>], n: usize| {
            Ok::<_, String>(
                mats(name, v, n, 1)?
                    .into_iter()
                    .map(|m| DVector::from_column_slice(m.as_slice()))
                    .collect::<Vec<_>>(),
            )
        };
        let c = LinearGaussianController {
            feedback: mats("feedback", &self.feedback, du, dx)?,
            feedforward: vecs("feedforward", &self.feedforward, du)?,
            pol_covar: mats("pol_covar", &self.pol_covar, du, du)?,
            chol_pol_covar: mats("chol_pol_covar", &self.chol_pol_covar, du, du)?,
            inv_pol_covar: mats("inv_pol_covar", &self.inv_pol_covar, du, du)?,
        };
        c.validate().map_err(|e| e.to_string())?;
        let nominal = vecs("nominal", &self.nominal, dx)?;
        if let Some(t) = nominal
            .iter()
            .position(|x| x.iter().any(|v| !v.is_finite()))
        {
            return Err(format!("nominal[{t}] is not finite"));
        }
        Ok((c, nominal))
    }
}

/// A condition learner's state between iterations besides its controllers (the checkpoint keeps
/// the next one as a [`ControllerState`], the run directory the previous one as a policy file)
/// and its prior's trajectories (which its dataset keeps): what a resumed run needs to go on
/// exactly as an uninterrupted one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerState {
    /// The step multiplier.
    pub step_mult: f64,
    /// η carried over.
    pub eta: f64,
    /// The step-size rule's inputs for the next iteration (none before the first update, after a
    /// refused one, or when an estimate was not finite).
    pub step_estimates: Option<StepEstimates>,
    /// The dynamics prior; `None` rebuilds it from the buffered trajectories by one EM run (what
    /// checkpoints written before this state existed need).
    pub prior: Option<PriorState>,
}

/// Settings of the iteration (the application builds them from its run configuration).
#[derive(Debug, Clone)]
pub struct LearnerSettings {
    /// KL step per time step.
    pub kl_step: f64,
    /// The step-size rule.
    pub step_rule: StepSizeRule,
    /// Symmetric action limits for the mean action.
    pub action_limits: Option<Vec<f64>>,
    /// The largest feedback gain the controller accepts (`algorithm.max_feedback`).
    pub max_feedback: Option<f64>,
    /// Dynamics fit settings.
    pub fit: FitSettings,
    /// Prior settings.
    pub prior: PriorGmmSettings,
}

/// EM iterations per prior update in the learner (the library default is 100).
///
/// The cap applies to cold and warm starts alike. EM gains little after about 10 iterations on
/// the arm (it creeps at ~1e-3 nats per point per iteration for tens of iterations), while each
/// iteration costs about 1.2 ms there: in the in-process arm test (4 rollout seeds) the mean
/// final cost was 151.2 with this cap against 149.8 with 100, with 10 EM iterations per update
/// instead of 26–38 on average (up to 82).
pub const LEARNER_EM_MAX_ITERATIONS: usize = 10;

fn to_matrix(rows: &[DVector<f64>]) -> DMatrix<f64> {
    let n = rows.first().map_or(0, |r| r.len());
    DMatrix::from_fn(rows.len(), n, |t, j| rows[t][j])
}

impl ConditionLearner {
    /// A learner starting from `controller`.
    pub fn new(
        controller: LinearGaussianController,
        nominal: Vec<DVector<f64>>,
        eta0: f64,
        settings: LearnerSettings,
    ) -> Result<Self, GpsError> {
        let prior = DynamicsPriorGmm::new(settings.prior.clone())?;
        Ok(Self {
            controller,
            nominal,
            step_mult: 1.0,
            eta: eta0,
            prior,
            previous: None,
            previous_nominal: Vec::new(),
            step_estimates: None,
            settings,
        })
    }

    /// The learner as it was when `state` was taken ([`state`](Self::state)), running
    /// `controller` with its operating point `nominal` next, with `previous` (controller and
    /// operating point) the one that ran before it, and `buffer` the episodes the prior held
    /// (oldest first; a longer list is cut to the newest the prior kept). With a saved prior, the
    /// next iteration computes exactly what it would have without the interruption; without one,
    /// the prior is refitted on `buffer`.
    pub fn restore(
        controller: LinearGaussianController,
        nominal: Vec<DVector<f64>>,
        previous: Option<(LinearGaussianController, Vec<DVector<f64>>)>,
        state: &LearnerState,
        buffer: &[Trajectory<'_>],
        settings: LearnerSettings,
    ) -> Result<Self, GpsError> {
        let mut l = Self::new(controller, nominal, state.eta, settings)?;
        l.step_mult = state.step_mult;
        l.step_estimates = state.step_estimates;
        if let Some((ctrl, nominal)) = previous {
            l.previous = Some(ctrl);
            l.previous_nominal = nominal;
        }
        match &state.prior {
            Some(p) => {
                let x: Vec<DMatrix<f64>> = buffer.iter().map(|e| to_matrix(e.x)).collect();
                let u: Vec<DMatrix<f64>> = buffer.iter().map(|e| to_matrix(e.u)).collect();
                l.prior = DynamicsPriorGmm::restore(l.settings.prior.clone(), p, &x, &u)?;
            }
            None => l.warm_prior(buffer)?,
        }
        Ok(l)
    }

    /// The dynamics prior (the mixture over `[x, u, x']` of the buffered episodes) as the last
    /// [`fit`](Self::fit) left it: what a learned model for MPC is built from
    /// ([`crate::mpc::LearnedModelData::from_fit`]).
    pub fn prior(&self) -> &DynamicsPriorGmm {
        &self.prior
    }

    /// The state [`restore`](Self::restore) takes.
    pub fn state(&self) -> LearnerState {
        LearnerState {
            step_mult: self.step_mult,
            eta: self.eta,
            step_estimates: self.step_estimates,
            prior: Some(self.prior.state()),
        }
    }

    /// Takes back the last update (the controller refused the new policy, e.g. a gain above its
    /// bound): the previous controller runs again, and the step is halved, so the next update
    /// stays closer to it. Returns false when there is no previous controller.
    pub fn reject_last_update(&mut self) -> bool {
        let Some(ctrl) = self.previous.take() else {
            return false;
        };
        self.controller = ctrl;
        self.nominal = std::mem::take(&mut self.previous_nominal);
        self.step_estimates = None;
        self.step_mult = (0.5 * self.step_mult).max(self.settings.step_rule.min_step_mult);
        true
    }

    /// Replays past episodes into the prior's buffer, without an update of the controller.
    fn warm_prior(&mut self, episodes: &[Trajectory<'_>]) -> Result<(), GpsError> {
        if episodes.len() >= 2 {
            let x: Vec<DMatrix<f64>> = episodes.iter().map(|e| to_matrix(e.x)).collect();
            let u: Vec<DMatrix<f64>> = episodes.iter().map(|e| to_matrix(e.u)).collect();
            self.prior.update(&x, &u)?;
        }
        Ok(())
    }

    /// One iteration from the episodes the current controller produced: the three stages
    /// [`evaluate_cost`](Self::evaluate_cost), [`fit`](Self::fit) and [`update`](Self::update)
    /// in turn.
    pub fn iterate(
        &mut self,
        episodes: &[Trajectory<'_>],
        cost: &dyn Cost,
        condition: usize,
    ) -> Result<IterationReport, GpsError> {
        let cost = self.evaluate_cost(episodes, cost, condition)?;
        let model = self.fit(episodes)?;
        self.update(cost, model)
    }

    /// Stage 1: the cost and its derivatives on every episode, averaged into one quadratic
    /// expansion about the origin. Fails on an empty list (`condition` names it).
    pub fn evaluate_cost(
        &self,
        episodes: &[Trajectory<'_>],
        cost: &dyn Cost,
        condition: usize,
    ) -> Result<CostEvaluation, GpsError> {
        if episodes.is_empty() {
            return Err(GpsError::NoEpisodes(condition));
        }
        let derivs: Vec<_> = episodes.iter().map(|e| cost.eval(e.x, e.u)).collect();
        let mean_cost = derivs.iter().map(|d| d.total()).sum::<f64>() / episodes.len() as f64;
        let samples: Vec<_> = episodes
            .iter()
            .zip(&derivs)
            .map(|(e, d)| (e.x, e.u, d))
            .collect();
        Ok(CostEvaluation {
            mean_cost,
            expansion: quadratic_about_origin(&samples),
        })
    }

    /// Stage 2: the dynamics prior updated with the episodes, and the per-step linear-Gaussian
    /// dynamics and initial-state distribution fitted under it.
    pub fn fit(&mut self, episodes: &[Trajectory<'_>]) -> Result<FittedDynamics, GpsError> {
        let x: Vec<DMatrix<f64>> = episodes.iter().map(|e| to_matrix(e.x)).collect();
        let u: Vec<DMatrix<f64>> = episodes.iter().map(|e| to_matrix(e.u)).collect();
        let em = self.prior.update(&x, &u)?;
        let dynamics = fit_lr_prior(&x, &u, &self.prior, &self.settings.fit)?;
        let (x0mu, x0sigma) = fit_initial_state(&x, Some(&self.prior), &self.settings.fit)?;
        Ok(FittedDynamics {
            dynamics: LinearGaussianDynamics {
                fm: dynamics.fm,
                fv: dynamics.fv,
                dyn_covar: dynamics.dyn_covar,
            },
            x0mu,
            x0sigma,
            em_iterations: em.iterations,
        })
    }

    /// Stage 3: the step multiplier adapted from the last iteration's estimates, then the
    /// KL-constrained (and torque-limited) update of the controller on the fitted model; the new
    /// controller becomes the current one.
    pub fn update(
        &mut self,
        cost: CostEvaluation,
        model: FittedDynamics,
    ) -> Result<IterationReport, GpsError> {
        let CostEvaluation {
            mean_cost,
            expansion,
        } = cost;
        let em_iterations = model.em_iterations;
        let info = TrajInfo {
            dynamics: model.dynamics,
            cost: expansion,
            x0mu: model.x0mu,
            x0sigma: model.x0sigma,
        };
        if let Some(StepEstimates {
            previous,
            predicted,
        }) = self.step_estimates.take()
        {
            let actual = estimate_cost(&self.controller, &info);
            if previous.is_finite() && predicted.is_finite() && actual.is_finite() {
                self.step_mult =
                    self.settings
                        .step_rule
                        .adjust(self.step_mult, previous, predicted, actual);
            }
        }
        let mut b = LgUpdateSettings::builder()
            .kl_step(self.settings.kl_step)
            .step_mult(self.step_mult);
        // The trust region's reference: the current controller as the executor ran it, its mean
        // clamped into the limits along the new model's prediction (`project_into_limits`).
        let mut reference = None;
        if let Some(l) = &self.settings.action_limits {
            let limits = ActionLimits::symmetric(&DVector::from_column_slice(l));
            let mut projected = self.controller.clone();
            if project_into_limits(&mut projected, &info, &limits) > 0 {
                reference = Some(projected);
            }
            b = b.action_limits(limits);
        }
        let settings = b.build()?;
        let mut update = LgUpdate::new(
            reference.as_ref().unwrap_or(&self.controller),
            &info,
            settings,
        )?;
        let mut report = update.solve(self.eta);
        if !report.status.is_ok() {
            return Err(GpsError::UpdateFailed(report.status.as_str()));
        }
        // The next search starts from this search's η, not from one raised for the gain bound.
        let next_eta = report.next_eta;
        let mut gain_bound_passes = 0;
        if let Some(bound) = self.settings.max_feedback
            && max_gain(&report.controller) > bound
        {
            (report, gain_bound_passes) = within_gain_bound(&mut update, report, bound);
        }
        // The next iteration's step-size inputs, under this iteration's model.
        // (Only finite ones: the rule ignores others, and JSON has no NaN.)
        let previous = estimate_cost(&self.controller, &info);
        let predicted = estimate_cost(&report.controller, &info);
        self.step_estimates =
            (previous.is_finite() && predicted.is_finite()).then_some(StepEstimates {
                previous,
                predicted,
            });
        self.eta = next_eta;
        let nx = self.controller.nx();
        let report_nominal: Vec<DVector<f64>> = report
            .distribution
            .mu
            .iter()
            .map(|m| m.rows(0, nx).into_owned())
            .collect();
        let new = report.controller;
        self.previous_nominal = std::mem::take(&mut self.nominal);
        self.nominal = report_nominal;
        self.previous = Some(std::mem::replace(&mut self.controller, new.clone()));
        Ok(IterationReport {
            controller: new,
            mean_cost,
            kl: report.kl,
            eta: report.eta,
            step_mult: self.step_mult,
            expected_cost: report.expected_cost,
            status: report.status,
            em_iterations,
            gain_bound_passes,
        })
    }
}

/// Where the learner finds what it needs in the state vector, and the task's sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct StateLayout {
    /// Horizon `T` [policy steps].
    pub horizon: usize,
    /// Policy time step [s].
    pub dt: f64,
    /// State dimension dX.
    pub dx: usize,
    /// Action dimension dU (one per joint).
    pub du: usize,
    /// First index of the joint positions [rad], if the state has them.
    pub joint_positions: Option<usize>,
    /// First index of the joint velocities [rad/s], if the state has them.
    pub joint_velocities: Option<usize>,
}

/// The initial controller of a condition.
#[derive(Debug, Clone, PartialEq)]
pub enum InitialControllerSettings {
    /// The LQR "hold x0" controller on guessed dynamics (published `init_lqr`).
    Lqr {
        /// Action noise variance.
        init_var: f64,
        /// Position stiffness.
        stiffness: f64,
        /// Velocity stiffness, relative to `stiffness`.
        stiffness_vel: f64,
        /// Weight of the final step.
        final_weight: f64,
        /// Guessed gain per joint (B = dt² diag(gains)); `None`: 1 each.
        init_gains: Option<Vec<f64>>,
        /// Guessed constant acceleration per joint; `None`: 0 each.
        init_acc: Option<Vec<f64>>,
    },
    /// The PD controller holding x0 (published `init_pd`).
    Pd {
        /// Action noise variance.
        init_var: f64,
        /// Position gain.
        pos_gains: f64,
        /// Velocity gain relative to the position gain.
        vel_gains_mult: f64,
    },
}

/// The initial controller of a condition (published `init_lqr` / `init_pd`).
///
/// Both act on the joint blocks of the state ([`StateLayout`]); `x0` is the condition's initial
/// state.
pub fn initial_controller(
    init: &InitialControllerSettings,
    layout: &StateLayout,
    x0: &DVector<f64>,
) -> Result<LinearGaussianController, GpsError> {
    let (t_n, dx, du, dt) = (layout.horizon, layout.dx, layout.du, layout.dt);
    let q_at = layout.joint_positions;
    let qd_at = layout.joint_velocities;
    match init {
        InitialControllerSettings::Pd {
            init_var,
            pos_gains,
            vel_gains_mult,
        } => {
            let mut k = DMatrix::zeros(du, dx);
            for i in 0..du {
                if let Some(q) = q_at {
                    k[(i, q + i)] = -pos_gains;
                }
                if let Some(qd) = qd_at {
                    k[(i, qd + i)] = -pos_gains * vel_gains_mult;
                }
            }
            let kk = -(&k * x0);
            LinearGaussianController::from_covariance(
                vec![k; t_n],
                vec![kk; t_n],
                vec![DMatrix::identity(du, du) * *init_var; t_n],
            )
            .map_err(|e| GpsError::Initial(e.to_string()))
        }
        InitialControllerSettings::Lqr {
            init_var,
            stiffness,
            stiffness_vel,
            final_weight,
            init_gains,
            init_acc,
        } => {
            let (Some(q), Some(qd)) = (q_at, qd_at) else {
                return Err(GpsError::Initial(
                    "init_lqr needs joint positions and velocities in the state".into(),
                ));
            };
            let gains = init_gains.clone().unwrap_or_else(|| vec![1.0; du]);
            let acc = init_acc.clone().unwrap_or_else(|| vec![0.0; du]);
            let n = dx + du;
            // Guessed dynamics: q' = q + dt q̇ + dt² B u + dt² a, q̇' = q̇ + dt B u + dt a.
            let mut fm = DMatrix::zeros(dx, n);
            let mut fv = DVector::zeros(dx);
            for i in 0..du {
                fm[(q + i, q + i)] = 1.0;
                fm[(q + i, qd + i)] = dt;
                fm[(q + i, dx + i)] = dt * dt * gains[i];
                fm[(qd + i, qd + i)] = 1.0;
                fm[(qd + i, dx + i)] = dt * gains[i];
                fv[q + i] = dt * dt * acc[i];
                fv[qd + i] = dt * acc[i];
            }
            // Cost: diag [stiffness (q), stiffness·stiffness_vel (q̇), 0 (rest), 1 (u)] / init_var,
            // centred on x0.
            let mut h = DVector::zeros(n);
            for i in 0..du {
                h[q + i] = *stiffness;
                h[qd + i] = stiffness * stiffness_vel;
                h[dx + i] = 1.0;
            }
            let h = h / *init_var;
            let mut y0 = DVector::zeros(n);
            y0.rows_mut(0, dx).copy_from(x0);
            let cm0 = DMatrix::from_diagonal(&h);
            let cv0 = -(&cm0 * &y0);
            let mut cm = vec![cm0.clone(); t_n];
            let mut cv = vec![cv0.clone(); t_n];
            if let (Some(c), Some(v)) = (cm.last_mut(), cv.last_mut()) {
                *c *= *final_weight;
                *v *= *final_weight;
            }
            let problem = LqrProblem {
                nx: dx,
                nu: du,
                fm: vec![fm.clone(); t_n],
                fv: vec![fv; t_n],
                cm,
                cv,
            };
            let (status, sol) = lqr_solve(&problem)?;
            if status != LqrStatus::Solved {
                return Err(GpsError::Initial(format!(
                    "LQR of the initial controller: {status:?}"
                )));
            }
            // Σ_t = Q_uu⁻¹ with Q_uu = C_uu + F_uᵀ V_{t+1} F_u.
            let fu = fm.columns(dx, du).into_owned();
            let mut covs = Vec::with_capacity(t_n);
            for t in 0..t_n {
                let mut quu = problem.cm[t].view((dx, dx), (du, du)).into_owned();
                if t + 1 < t_n {
                    quu += fu.transpose() * &sol.vxx[t + 1] * &fu;
                }
                let quu = 0.5 * (&quu + quu.transpose());
                let inv = quu
                    .clone()
                    .try_inverse()
                    .ok_or_else(|| GpsError::Initial(format!("Q_uu singular at {t}")))?;
                covs.push(0.5 * (&inv + inv.transpose()));
            }
            LinearGaussianController::from_covariance(sol.feedback, sol.feedforward, covs)
                .map_err(|e| GpsError::Initial(e.to_string()))
        }
    }
}

/// The largest `|K_ij|` over the horizon.
fn max_gain(c: &LinearGaussianController) -> f64 {
    c.feedback.iter().map(|k| k.amax()).fold(0.0, f64::max)
}

/// Passes at most for [`within_gain_bound`]: η grows 4× per pass from the KL search's η (up to
/// 4¹⁶ ≈ 4·10⁹ times it), then bisects the last bracket in log η.
const GAIN_BOUND_GROWTH_PASSES: usize = 16;
const GAIN_BOUND_BISECTIONS: usize = 5;

/// An update whose gains stay within `bound`: the KL search's η raised until they do (a larger η
/// stays closer to the reference controller, whose gains the controller accepted), then the
/// smallest such η found by bisection, so the step is shortened no more than needed. Returns the
/// report and the passes it took; the search's own report if no η within reach satisfies the
/// bound (the controller then refuses the policy, and the run takes it back).
fn within_gain_bound(
    update: &mut LgUpdate<'_>,
    report: LgUpdateReport,
    bound: f64,
) -> (LgUpdateReport, usize) {
    let mut passes = 0;
    let mut lo = report.eta;
    let mut found = None;
    let mut eta = lo;
    for _ in 0..GAIN_BOUND_GROWTH_PASSES {
        eta *= 4.0;
        passes += 1;
        let r = update.solve_at(eta);
        if !r.status.is_ok() {
            continue;
        }
        if max_gain(&r.controller) <= bound {
            found = Some(r);
            break;
        }
        lo = r.eta;
        eta = eta.max(r.eta);
    }
    let Some(mut best) = found else {
        return (report, passes);
    };
    // `r.eta` is the η a pass used: at least the one asked for (a non-PD `Q_uu` raises it).
    for _ in 0..GAIN_BOUND_BISECTIONS {
        let mid = (lo * best.eta).sqrt();
        passes += 1;
        let r = update.solve_at(mid);
        if r.status.is_ok() && r.eta < best.eta && max_gain(&r.controller) <= bound {
            best = r;
        } else {
            lo = if r.status.is_ok() {
                r.eta.min(best.eta)
            } else {
                mid
            };
        }
    }
    (best, passes)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two joints, `x = [q; q̇]`, T = 20, dt = 0.05 s.
    fn layout() -> StateLayout {
        StateLayout {
            horizon: 20,
            dt: 0.05,
            dx: 4,
            du: 2,
            joint_positions: Some(0),
            joint_velocities: Some(2),
        }
    }

    /// `init_lqr` with the configuration's defaults but for the given fields.
    fn lqr(
        init_var: f64,
        stiffness: f64,
        init_gains: Option<Vec<f64>>,
    ) -> InitialControllerSettings {
        InitialControllerSettings::Lqr {
            init_var,
            stiffness,
            stiffness_vel: 0.5,
            final_weight: 1.0,
            init_gains,
            init_acc: None,
        }
    }

    #[test]
    fn lqr_initial_controller_with_zero_gains_is_pure_exploration() {
        let c = lqr(0.1, 0.01, Some(vec![0.0, 0.0]));
        let x0 = DVector::from_vec(vec![1.0, 0.5, 0.0, 0.0]);
        let ctrl = initial_controller(&c, &layout(), &x0).unwrap();
        for t in 0..20 {
            assert!(ctrl.feedback[t].norm() < 1e-12 && ctrl.feedforward[t].norm() < 1e-12);
            assert!((&ctrl.pol_covar[t] - DMatrix::identity(2, 2) * 0.1).norm() < 1e-12);
        }
    }

    #[test]
    fn lqr_initial_controller_holds_x0() {
        let c = lqr(1.0, 1.0, None);
        let x0 = DVector::from_vec(vec![1.0, 0.5, 0.0, 0.0]);
        let ctrl = initial_controller(&c, &layout(), &x0).unwrap();
        // At x0 the hold controller commands (almost) nothing; away from it, it pushes back.
        let u0 = &ctrl.feedback[0] * &x0 + &ctrl.feedforward[0];
        assert!(u0.norm() < 1e-9, "{u0}");
        let mut x = x0.clone();
        x[0] += 0.1;
        let u = &ctrl.feedback[0] * &x + &ctrl.feedforward[0];
        assert!(u[0] < 0.0);
    }

    #[test]
    fn pd_initial_controller_matches_the_published_gains() {
        let c = InitialControllerSettings::Pd {
            init_var: 5.0,
            pos_gains: 10.0,
            vel_gains_mult: 0.01,
        };
        let x0 = DVector::from_vec(vec![1.0, 0.5, 0.0, 0.0]);
        let ctrl = initial_controller(&c, &layout(), &x0).unwrap();
        assert_eq!(ctrl.feedback[3][(1, 1)], -10.0);
        assert!((ctrl.feedback[3][(1, 3)] + 0.1).abs() < 1e-15);
        assert!((&ctrl.feedback[3] * &x0 + &ctrl.feedforward[3]).norm() < 1e-12);
        assert_eq!(ctrl.pol_covar[0][(0, 0)], 5.0);
    }

    #[test]
    fn lqr_initial_controller_needs_the_joint_blocks() {
        let mut l = layout();
        l.joint_velocities = None;
        let x0 = DVector::from_vec(vec![1.0, 0.5, 0.0, 0.0]);
        let e = initial_controller(&lqr(1.0, 1.0, None), &l, &x0).unwrap_err();
        assert!(
            e.to_string().contains("joint positions and velocities"),
            "{e}"
        );
    }
}
