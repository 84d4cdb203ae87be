//! The application side of the learning iteration: the core's [`ConditionLearner`] fed from the
//! run configuration and the dataset, its stages timed, and controllers converted to and from the
//! link's policy message.
//!
//! The iteration itself (cost, fit, KL-constrained update, step adjustment) is
//! [`learner_core::gps`], on plain data; this module is the thin shell around it.

use learner_core::cost::Cost;
use learner_core::dynamics::FitSettings;
use learner_core::dynamics::{GmmSettings, PriorGmmSettings};
use learner_core::gps::{
    ConditionLearner, GpsError, InitialControllerSettings, IterationReport,
    LEARNER_EM_MAX_ITERATIONS, LearnerSettings, StateLayout, Trajectory,
};
use learner_core::traj_opt::lg_update::{LinearGaussianController, StepSizeRule};
use nalgebra::{DMatrix, DVector};

use crate::clock::thread_cpu_ms;
use crate::config::{InitialController, RunConfig, StateBlock};
use crate::dataset::Episode;

/// The learner's settings from the run configuration.
pub fn learner_settings(cfg: &RunConfig) -> LearnerSettings {
    let d = &cfg.dynamics;
    let prior = PriorGmmSettings {
        max_clusters: d.max_clusters.max(2),
        min_samples_per_cluster: d.min_samples_per_cluster,
        max_samples: d.max_samples,
        strength: d.strength,
        seed: cfg.run.seed,
        gmm: GmmSettings {
            max_iterations: LEARNER_EM_MAX_ITERATIONS,
            ..GmmSettings::default()
        },
        ..PriorGmmSettings::default()
    };
    LearnerSettings {
        kl_step: cfg.algorithm.kl_step,
        step_rule: StepSizeRule {
            min_step_mult: cfg.algorithm.min_step_mult,
            max_step_mult: cfg.algorithm.max_step_mult,
        },
        action_limits: cfg.task.action_limits.clone(),
        max_feedback: cfg.algorithm.max_feedback,
        fit: FitSettings {
            regularization: d.regularization,
            ..FitSettings::default()
        },
        prior,
    }
}

/// The task's state layout as the core needs it.
pub fn state_layout(cfg: &RunConfig) -> StateLayout {
    let task = &cfg.task;
    StateLayout {
        horizon: task.horizon,
        dt: task.dt,
        dx: task.dx(),
        du: task.du(),
        joint_positions: task.block_start(StateBlock::JointPositions),
        joint_velocities: task.block_start(StateBlock::JointVelocities),
    }
}

/// The configured initial controller as the core's settings.
pub fn initial_controller_settings(init: &InitialController) -> InitialControllerSettings {
    match init.clone() {
        InitialController::Lqr {
            init_var,
            stiffness,
            stiffness_vel,
            final_weight,
            init_gains,
            init_acc,
        } => InitialControllerSettings::Lqr {
            init_var,
            stiffness,
            stiffness_vel,
            final_weight,
            init_gains,
            init_acc,
        },
        InitialController::Pd {
            init_var,
            pos_gains,
            vel_gains_mult,
        } => InitialControllerSettings::Pd {
            init_var,
            pos_gains,
            vel_gains_mult,
        },
    }
}

/// The configured initial controller of a condition whose initial state is `x0` (published
/// `init_lqr` / `init_pd`, [`learner_core::gps::initial_controller`]).
pub fn initial_controller(
    cfg: &RunConfig,
    x0: &DVector<f64>,
) -> Result<LinearGaussianController, GpsError> {
    learner_core::gps::initial_controller(
        &initial_controller_settings(&cfg.initial_controller),
        &state_layout(cfg),
        x0,
    )
}

/// Episodes as the core's trajectories.
pub fn trajectories<'a>(episodes: &[&'a Episode]) -> Vec<Trajectory<'a>> {
    episodes
        .iter()
        .map(|e| Trajectory { x: &e.x, u: &e.u })
        .collect()
}

/// An iteration's report and the learner's own time in its stages.
#[derive(Debug, Clone)]
pub struct TimedIteration {
    /// What the iteration produced.
    pub report: IterationReport,
    /// Prior update + fit [ms of this thread's CPU time].
    pub fit_ms: f64,
    /// Trajectory update (step adjustment included) [ms of this thread's CPU time].
    pub update_ms: f64,
}

/// One iteration of `learner` on `episodes`, the fit and the update timed.
///
/// The learner's own time is the CPU time of this thread ([`crate::clock`]), not wall time, which
/// on two shared cores also counts the waits for the plant's and the executor's turns.
pub fn iterate_timed(
    learner: &mut ConditionLearner,
    episodes: &[&Episode],
    cost: &dyn Cost,
    condition: usize,
) -> Result<TimedIteration, GpsError> {
    let trajectories = trajectories(episodes);
    let evaluated = learner.evaluate_cost(&trajectories, cost, condition)?;
    let tf = thread_cpu_ms();
    let model = learner.fit(&trajectories)?;
    let fit_ms = thread_cpu_ms() - tf;
    let tu = thread_cpu_ms();
    let report = learner.update(evaluated, model)?;
    let update_ms = thread_cpu_ms() - tu;
    Ok(TimedIteration {
        report,
        fit_ms,
        update_ms,
    })
}

/// Writes a controller into a policy message about its nominal trajectory: `x̂_t` = `nominal[t]`,
/// `û_t = K_t x̂_t + k_t` (the mean action there), feedforward 0, `L = Rᵀ`; the same law as GPS's
/// `u = K x + k + Rᵀ ε`, in the form whose terms the controller can bound (`|û| ≤` its limit).
/// Steps without a nominal state use `x̂ = 0`, `û = k`.
pub fn controller_to_policy(
    c: &LinearGaussianController,
    nominal: &[DVector<f64>],
    p: &mut shared_types::PolicyMsg,
    header: shared_types::PolicyHeader,
) {
    p.reset(header);
    let (nx, nu) = (c.nx(), c.nu());
    for t in 0..c.horizon().min(shared_types::MAX_T) {
        let xh = nominal.get(t).filter(|x| x.len() == nx);
        let uh = match xh {
            Some(x) => &c.feedback[t] * x + &c.feedforward[t],
            None => c.feedforward[t].clone(),
        };
        if let Some(x) = xh {
            p.x_hat[t][..nx].copy_from_slice(x.as_slice());
        }
        for i in 0..nu {
            p.u_hat[t][i] = uh[i];
            for j in 0..nx {
                p.set_feedback(t, i, j, c.feedback[t][(i, j)]);
            }
            for j in 0..=i {
                // L = Rᵀ is lower-triangular: L[i, j] = R[j, i].
                p.set_noise_chol(t, i, j, c.chol_pol_covar[t][(j, i)]);
            }
        }
    }
}

/// Reads a controller back from a policy message (`Σ = L Lᵀ`).
pub fn policy_to_controller(
    p: &shared_types::PolicyMsg,
) -> Result<LinearGaussianController, GpsError> {
    let (t_n, nx, nu) = (p.steps(), p.dx as usize, p.du as usize);
    let mut k = Vec::with_capacity(t_n);
    let mut kk = Vec::with_capacity(t_n);
    let mut cov = Vec::with_capacity(t_n);
    for t in 0..t_n {
        k.push(DMatrix::from_fn(nu, nx, |i, j| p.feedback_at(t, i, j)));
        let mut ff = DVector::from_fn(nu, |i, _| p.feedforward[t][i] + p.u_hat[t][i]);
        // u = K (x − x̂) + k + û  ⇒  GPS k = k + û − K x̂.
        let xh = DVector::from_fn(nx, |j, _| p.x_hat[t][j]);
        ff -= &k[t] * xh;
        kk.push(ff);
        let l = DMatrix::from_fn(nu, nu, |i, j| p.noise_chol_at(t, i, j));
        cov.push(&l * l.transpose());
    }
    LinearGaussianController::from_covariance(k, kk, cov)
        .map_err(|e| GpsError::Initial(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::{PolicyHeader, PolicyMsg, Zeroed};

    #[test]
    fn controller_survives_the_policy_message() {
        let k = vec![DMatrix::from_fn(2, 4, |i, j| (i * 4 + j) as f64 * 0.1); 3];
        let kk = vec![DVector::from_vec(vec![0.5, -0.25]); 3];
        let cov = vec![DMatrix::from_row_slice(2, 2, &[2.0, 0.3, 0.3, 1.0]); 3];
        let c = LinearGaussianController::from_covariance(k, kk, cov).unwrap();
        let mut p = PolicyMsg::new_boxed();
        let nominal = vec![DVector::from_vec(vec![0.3, -0.1, 0.0, 2.0]); 3];
        controller_to_policy(
            &c,
            &nominal,
            &mut p,
            PolicyHeader {
                token: 1,
                policy_id: 1,
                condition: 0,
                horizon: 3,
                dx: 4,
                du: 2,
                dt: 0.05,
            },
        );
        let limits = shared_types::PolicyLimits {
            token: 1,
            dx: 4,
            du: 2,
            horizon: Some(3),
            dt_ns: None,
            max_feedback: 10.0,
            max_feedforward: 10.0,
            ..shared_types::PolicyLimits::shape_only(0, 0, 0, 0.0)
        };
        assert_eq!(p.validate(&limits, None), Ok(()));
        let back = policy_to_controller(&p).unwrap();
        for t in 0..3 {
            assert!((&back.pol_covar[t] - &c.pol_covar[t]).norm() < 1e-12);
            assert_eq!(back.feedback[t], c.feedback[t]);
            assert!((&back.feedforward[t] - &c.feedforward[t]).norm() < 1e-12);
        }
        // The policy's control law with ε is u = K x + k + Rᵀ ε.
        let x = [0.1, 0.2, 0.3, 0.4];
        let eps = [1.0, -1.0];
        let mut u = [0.0; 2];
        p.control(1, &x, &eps, &mut u);
        let want = &c.feedback[1] * DVector::from_column_slice(&x)
            + &c.feedforward[1]
            + c.chol_pol_covar[1].transpose() * DVector::from_column_slice(&eps);
        assert!((DVector::from_column_slice(&u) - want).norm() < 1e-12);
    }
}
