//! The learning loop over the real links: `learner run`.

use std::time::{Duration, Instant};

use learner_core::gps::{
    ConditionLearner, ControllerState, CostEvaluation, FittedDynamics, IterationReport,
    LearnerState,
};
use nalgebra::DVector;
use shared_types::{PolicyHeader, PolicyMsg, PolicyRejected, Zeroed};
use tracing::{debug, info, warn};

use crate::baseline::PlantKinematics;
use crate::client::{ControllerClient, blank_request};
use crate::clock::thread_cpu_ms;
use crate::config::{AlgorithmKind, CostTerm, DisturbanceKind, RunConfig, StateBlock};
use crate::dataset::{Dataset, Episode};
use crate::gps::{
    controller_to_policy, initial_controller, learner_settings, policy_to_controller, trajectories,
};
use crate::mbrl::ModelLearner;
use crate::rundir::{Checkpoint, ConditionState, IterationMetrics, IterationTimings, RunDir};
use learner_core::cost::{
    ActionCost, Cost, EndEffectorCost, Kinematics, NormWeights, StateCost, SumCost,
};

/// Builds the configured cost for a condition. `kinematics` is needed only by end-effector terms
/// (built from `task.plant` when `None`).
pub fn build_cost(
    cfg: &RunConfig,
    condition: usize,
    kinematics: Option<&str>,
) -> Result<Box<dyn Cost>, String> {
    let task = &cfg.task;
    let cond = cfg
        .conditions
        .get(condition)
        .ok_or_else(|| format!("no condition {condition}"))?;
    let mut sum = SumCost::default();
    for term in &cfg.cost.terms {
        match term {
            CostTerm::Action { weight, wu } => sum
                .terms
                .push((*weight, Box::new(ActionCost { wu: wu.clone() }))),
            CostTerm::State {
                weight,
                block,
                wp,
                norm,
                l1,
                l2,
                alpha,
                ramp,
                final_multiplier,
            } => {
                let start = task
                    .block_start(*block)
                    .ok_or_else(|| format!("{block:?} not in the state"))?;
                let n = task.block_size(*block);
                let target = match block {
                    StateBlock::JointPositions => {
                        cond.target_q.clone().unwrap_or_else(|| vec![0.0; n])
                    }
                    StateBlock::EePoints => cond.target_ee.clone().unwrap_or_else(|| vec![0.0; n]),
                    _ => vec![0.0; n],
                };
                sum.terms.push((
                    *weight,
                    Box::new(StateCost {
                        start,
                        target,
                        wp: wp.clone(),
                        norm: NormWeights {
                            kind: *norm,
                            l1: *l1,
                            l2: *l2,
                            alpha: *alpha,
                        },
                        ramp: *ramp,
                        final_multiplier: *final_multiplier,
                    }),
                ));
            }
            CostTerm::EndEffector {
                weight,
                wp,
                norm,
                l1,
                l2,
                alpha,
                ramp,
                final_multiplier,
            } => {
                let kin = PlantKinematics::new(kinematics.unwrap_or(&task.plant), &task.ee_points)?;
                let target = cond
                    .target_ee
                    .clone()
                    .ok_or("end-effector cost needs target_ee")?;
                if target.len() != 3 * kin.points() || wp.len() != target.len() {
                    return Err(format!(
                        "end-effector cost: {} end-effector point(s) need {} target_ee and wp values, got {} and {}",
                        kin.points(),
                        3 * kin.points(),
                        target.len(),
                        wp.len()
                    ));
                }
                let q_start = task
                    .block_start(StateBlock::JointPositions)
                    .ok_or("end-effector cost needs joint positions in the state")?;
                sum.terms.push((
                    *weight,
                    Box::new(EndEffectorCost {
                        kinematics: Box::new(kin),
                        q_start,
                        target,
                        wp: wp.clone(),
                        norm: NormWeights {
                            kind: *norm,
                            l1: *l1,
                            l2: *l2,
                            alpha: *alpha,
                        },
                        ramp: *ramp,
                        final_multiplier: *final_multiplier,
                    }),
                ));
            }
        }
    }
    Ok(Box::new(sum))
}

/// Failures of a learning run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The run directory.
    #[error(transparent)]
    RunDir(#[from] crate::rundir::RunDirError),
    /// The dataset.
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    /// The controller link.
    #[error(transparent)]
    Client(#[from] crate::client::ClientError),
    /// The learning iteration.
    #[error(transparent)]
    Gps(#[from] learner_core::gps::GpsError),
    /// The learned model for MPC.
    #[error(transparent)]
    Mpc(#[from] learner_core::mpc::MpcError),
    /// The plant's admin service (the evaluation's disturbances).
    #[error(transparent)]
    Admin(#[from] crate::client::AdminError),
    /// Anything else, with a message naming it.
    #[error("{0}")]
    Other(String),
}

/// Options of `learner run`.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Continue from the run directory's checkpoint.
    pub resume: bool,
    /// Override of `run.prefix`.
    pub prefix: Option<String>,
    /// Override of `run.iterations`.
    pub iterations: Option<usize>,
    /// Log one line per iteration and condition at info level (otherwise at debug level).
    pub verbose: bool,
    /// Skip the known-model baseline (its summary keys are then `null`): the comparison of the
    /// algorithms runs many runs and needs it once per scenario at most.
    pub skip_baseline: bool,
    /// An MPC process (`learner mpc`) serves the run's prefix and run directory (`learner run` /
    /// `demo` start one when [`RunConfig::needs_mpc`]): planned episodes may be requested.
    pub mpc: bool,
}

/// The initial state of a condition: joint positions, zero velocities, end-effector points.
pub fn initial_state(cfg: &RunConfig, condition: usize) -> Result<DVector<f64>, RunError> {
    let task = &cfg.task;
    let q = &cfg.conditions[condition].reset_q;
    let mut x = DVector::zeros(task.dx());
    let mut i = 0;
    for b in &task.state {
        let n = task.block_size(*b);
        match b {
            StateBlock::JointPositions => x.rows_mut(i, n).copy_from_slice(q),
            StateBlock::EePoints => {
                let kin =
                    PlantKinematics::new(&task.plant, &task.ee_points).map_err(RunError::Other)?;
                let (p, _) = kin.points_and_jacobian(q);
                if p.len() != n {
                    return Err(RunError::Other(format!(
                        "the end-effector points give {} values, the state's block {n}",
                        p.len()
                    )));
                }
                x.rows_mut(i, n).copy_from(&p);
            }
            _ => {}
        }
        i += n;
    }
    Ok(x)
}

/// Final end-effector distance [m] and joint error [rad] of an episode for a condition (NaN when
/// the condition has no such target).
pub fn final_errors(
    cfg: &RunConfig,
    condition: usize,
    x: &[DVector<f64>],
    kin: Option<&PlantKinematics>,
) -> (f64, f64) {
    let task = &cfg.task;
    let cond = &cfg.conditions[condition];
    let Some(last) = x.last() else {
        return (f64::NAN, f64::NAN);
    };
    let q_at = task.block_start(StateBlock::JointPositions);
    let joint = match (&cond.target_q, q_at) {
        (Some(t), Some(s)) => t
            .iter()
            .enumerate()
            .map(|(j, g)| (last[s + j] - g).powi(2))
            .sum::<f64>()
            .sqrt(),
        _ => f64::NAN,
    };
    let ee = match (&cond.target_ee, kin, q_at) {
        (Some(t), Some(k), Some(s)) => {
            let (p, _) = k.points_and_jacobian(&last.as_slice()[s..s + task.joints]);
            p.iter()
                .zip(t)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                .sqrt()
        }
        (Some(t), None, _) => match task.block_start(StateBlock::EePoints) {
            Some(e) => t
                .iter()
                .enumerate()
                .map(|(j, g)| (last[e + j] - g).powi(2))
                .sum::<f64>()
                .sqrt(),
            None => f64::NAN,
        },
        _ => f64::NAN,
    };
    (ee, joint)
}

/// The median and the 99th percentile (nearest rank) of `v`, `None` when it is empty.
fn percentiles(v: &[f64]) -> (Option<f64>, Option<f64>) {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return (None, None);
    }
    s.sort_by(f64::total_cmp);
    let rank = |p: f64| s[((p * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
    (Some(rank(0.5)), Some(rank(0.99)))
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Runs (or resumes) a learning run against a running controller-rt; returns the summary.
///
/// The stages of the run (a private `LearningRun`) in order: per iteration and condition collect (publish the
/// controller, gather its episodes), fit, update, record; a checkpoint per iteration; then the
/// noise-free evaluation, the known-model baseline and the report. `obs` hears of each.
pub fn run(
    cfg: &RunConfig,
    cfg_text: &str,
    run_dir: &std::path::Path,
    opts: &RunOptions,
    obs: &mut dyn crate::observer::RunObserver,
) -> Result<crate::rundir::Summary, RunError> {
    let mut run = LearningRun::open(cfg, cfg_text, run_dir, opts)?;
    let n_cond = cfg.conditions.len();
    obs.run_started(run.next_iteration, run.iterations, n_cond);
    for it in run.next_iteration..run.iterations {
        run.iteration(it, obs)?;
        if run.stopped_at.is_some() {
            break;
        }
    }
    obs.evaluation_started();
    let noise_free = run.evaluate()?;
    obs.baseline_started(n_cond);
    let optima = if opts.skip_baseline {
        None
    } else {
        run.baseline(&noise_free)
    };
    obs.baseline_done();
    let summary = run.report(&noise_free, optima)?;
    obs.run_finished();
    Ok(summary)
}

/// Episodes of one policy: the clean ones, how many were dropped, and the controller's refusal
/// of the policy if it refused it.
type Collected = (Vec<Episode>, usize, Option<PolicyRejected>);

/// The noise-free episode of each condition's last controller.
#[derive(Debug, Default)]
struct NoiseFree {
    /// Its cost, per condition that has one.
    cost: Vec<f64>,
    /// Its final end-effector distance [m].
    ee: Vec<f64>,
    /// Its final joint error [rad].
    joint: Vec<f64>,
    /// Its actions, per condition (the known-model baseline starts from them).
    u: Vec<Option<Vec<DVector<f64>>>>,
    /// The evaluation's episodes (a)–(d), as `evaluation.json` lists them.
    episodes: Vec<crate::rundir::EvaluationEpisode>,
}

/// The mean of the `f` of the evaluation episodes labelled `label`, `None` without any.
fn eval_mean(
    eps: &[crate::rundir::EvaluationEpisode],
    label: &str,
    f: fn(&crate::rundir::EvaluationEpisode) -> f64,
) -> Option<f64> {
    let v: Vec<f64> = eps.iter().filter(|e| e.label == label).map(f).collect();
    (!v.is_empty()).then(|| mean(&v))
}

/// A learning run in progress: everything its stages share, from the run directory and the link
/// to the learners and the counters a checkpoint keeps.
struct LearningRun<'a> {
    cfg: &'a RunConfig,
    opts: &'a RunOptions,
    rd: RunDir,
    dataset: Dataset,
    client: ControllerClient,
    /// The message every policy is written into before it is published or stored.
    policy: Box<PolicyMsg>,
    learners: Vec<ConditionLearner>,
    /// The algorithm.
    kind: AlgorithmKind,
    /// Per condition, the global model and plan of the model-based algorithms (`None` for GPS).
    models: Vec<Option<ModelLearner>>,
    /// GPS: per condition, the learned model of the last iteration's fit (what MPC plans on in
    /// the evaluation), when the run needs one.
    gps_models: Vec<Option<learner_core::mpc::LearnedModelData>>,
    costs: Vec<Box<dyn Cost>>,
    kin: Option<PlantKinematics>,
    /// The last iteration to run, exclusive.
    iterations: usize,
    next_iteration: usize,
    next_policy_id: u64,
    next_request_id: u64,
    /// `[request id, episode id]` of every episode learnt from, in order.
    used: Vec<[u64; 2]>,
    all_metrics: Vec<IterationMetrics>,
    /// The iteration at which a model-based run stopped learning (every episode of its plan
    /// aborted), if it did.
    stopped_at: Option<usize>,
    /// The admin client of a simulated plant (the evaluation's disturbances), once opened.
    admin: Option<crate::client::AdminClient>,
    /// Policies resent under a new id because the controller already had theirs.
    policy_ids_retaken: u64,
    /// Requests resent under a new id because the controller already had theirs.
    request_ids_retaken: u64,
    run_start: Instant,
    iterations_here: usize,
    learner_ms: f64,
}

impl<'a> LearningRun<'a> {
    /// Opens the run directory and the dataset, builds the learners (fresh, or restored from the
    /// checkpoint with `--resume`) and connects to the controller.
    fn open(
        cfg: &'a RunConfig,
        cfg_text: &str,
        run_dir: &std::path::Path,
        opts: &'a RunOptions,
    ) -> Result<Self, RunError> {
        let rd = RunDir::create(run_dir)?;
        let checkpoint = rd.read_checkpoint()?;
        if checkpoint.is_some() && !opts.resume {
            return Err(RunError::Other(format!(
                "{} already holds a run (checkpoint.json); use --resume to continue it, or another --run-dir",
                run_dir.display()
            )));
        }
        // The dataset first: one of another format version is refused before the configuration
        // is written.
        let (dataset, report) = Dataset::open(&rd.path("episodes.dat"))?;
        if opts.resume {
            if let Some(stored) = rd.read_config()?
                && stored != cfg_text
            {
                warn!("the configuration differs from the one stored in the run directory");
            }
        } else {
            rd.write_config(cfg_text)?;
        }
        if report.repaired() {
            warn!("dataset repaired on open: {report:?}");
        }
        let n_cond = cfg.conditions.len();
        let kin = PlantKinematics::new(&cfg.task.plant, &cfg.task.ee_points).ok();
        let costs: Vec<Box<dyn Cost>> = (0..n_cond)
            .map(|c| build_cost(cfg, c, None))
            .collect::<Result<_, _>>()
            .map_err(RunError::Other)?;
        let mut next_iteration = 0;
        let mut next_policy_id = 1;
        let mut next_request_id = 1;
        let mut used: Vec<[u64; 2]> = Vec::new();
        let (learners, models) = match &checkpoint {
            Some(ck) if opts.resume => {
                next_iteration = ck.next_iteration;
                next_policy_id = ck.next_policy_id;
                next_request_id = ck.next_request_id;
                used = ck.episodes_used.clone();
                restore_learners(cfg, &rd, &dataset, ck)?
            }
            _ => (fresh_learners(cfg)?, fresh_models(cfg)?),
        };

        let prefix = opts
            .prefix
            .clone()
            .unwrap_or_else(|| cfg.run.prefix.clone());
        let mut client =
            ControllerClient::open(&prefix, cfg.run.token, cfg.run.heartbeat_timeout_s)?;
        let status = client.wait_for_controller(Duration::from_secs_f64(
            cfg.run.heartbeat_timeout_s.max(30.0),
        ))?;
        // Above every id the controller already has: a policy published before a crash may be
        // ready there (accepted, not yet active), a Stop accepted.
        // A rejection of an untrusted policy (code 1) or request (101) names a stray process's
        // id, which must not push ours (up to overflow).
        let untrusted_reject = matches!(status.last_reject_code, 1 | 101);
        let rejected_id = if untrusted_reject {
            0
        } else {
            status.last_reject_policy_id
        };
        next_request_id = next_request_id
            .max(status.request_id.saturating_add(1))
            .max(status.stop_request_id.saturating_add(1));
        next_policy_id = next_policy_id
            .max(status.active_policy_id.saturating_add(1))
            .max(status.last_accepted_policy_id.saturating_add(1))
            .max(rejected_id.saturating_add(1));
        if opts.resume && status.last_accepted_policy_id > status.active_policy_id {
            tracing::info!(
                "resuming while the controller holds policy {} accepted and not yet active \
                 (active: {}); the next policy id is {next_policy_id}",
                status.last_accepted_policy_id,
                status.active_policy_id
            );
        }
        let all_metrics = rd.read_metrics()?;
        Ok(Self {
            cfg,
            opts,
            rd,
            dataset,
            client,
            policy: PolicyMsg::new_boxed(),
            learners,
            kind: cfg.algorithm.kind,
            models,
            gps_models: vec![None; n_cond],
            costs,
            kin,
            iterations: opts.iterations.unwrap_or(cfg.run.iterations),
            next_iteration,
            next_policy_id,
            next_request_id,
            used,
            all_metrics,
            admin: None,
            stopped_at: None,
            policy_ids_retaken: 0,
            request_ids_retaken: 0,
            run_start: Instant::now(),
            iterations_here: 0,
            learner_ms: 0.0,
        })
    }

    /// The header of policy `id` for condition `c`.
    fn header(&self, id: u64, c: usize) -> PolicyHeader {
        let task = &self.cfg.task;
        PolicyHeader {
            token: self.cfg.run.token,
            policy_id: id,
            condition: c as u32,
            horizon: task.horizon as u32,
            dx: task.dx() as u32,
            du: task.du() as u32,
            dt: task.dt,
        }
    }

    /// One iteration: every condition's episodes collected, its dynamics fitted, its controller
    /// updated and recorded; then the checkpoint.
    fn iteration(
        &mut self,
        it: usize,
        obs: &mut dyn crate::observer::RunObserver,
    ) -> Result<(), RunError> {
        let n_cond = self.cfg.conditions.len();
        let mut states = Vec::with_capacity(n_cond);
        for c in 0..n_cond {
            let c_start = Instant::now();
            let n = self.cfg.run.samples_per_iteration;
            // MPC (v1.5): from iteration 1 on, the MPC process re-plans every episode.
            let planned = self.kind == AlgorithmKind::Mpc && it >= 1;
            let collected = self.collect(c, n, true, Some(&RunDir::policy_name(it, c)), planned);
            let (episodes, dropped) = match collected {
                // A model-based plan that the executor aborts in every episode (its speed or
                // position limits) gives no data to learn from: the learning stops, and the
                // evaluation runs the controller before it.
                Err(RunError::Client(crate::client::ClientError::Timeout(attempts, _)))
                    if self.kind.is_model_based_planning() && it > 0 =>
                {
                    warn!(
                        "iteration {it} condition {c}: no clean episode of the {} plan in {attempts} attempts (aborted by the executor's limits); the learning stops, the evaluation runs the previous controller",
                        self.kind.name()
                    );
                    self.take_back(c);
                    self.stopped_at = Some(it);
                    return Ok(());
                }
                other => other?,
            };
            for e in &episodes {
                self.used.push([e.request_id, e.episode_id]);
            }
            let refs: Vec<&Episode> = episodes.iter().collect();
            let (r, fit_ms, update_ms) = if self.kind.is_model_based_planning() {
                self.model_step(it, c, &refs)?
            } else {
                let (cost, model, fit_ms) = self.fit(c, &refs)?;
                if self.cfg.disturbance.kind != DisturbanceKind::None {
                    self.gps_models[c] = Some(learner_core::mpc::LearnedModelData::from_fit(
                        self.learners[c].prior(),
                        &model,
                        &trajectories(&refs),
                    )?);
                }
                let (r, update_ms) = self.update(c, cost, model)?;
                (r, fit_ms, update_ms)
            };
            self.learner_ms += fit_ms + update_ms;
            let errs: Vec<(f64, f64)> = episodes
                .iter()
                .map(|e| final_errors(self.cfg, c, &e.x, self.kin.as_ref()))
                .collect();
            let m = IterationMetrics {
                iteration: it,
                condition: c,
                mean_cost: r.mean_cost,
                final_ee_distance: mean(&errs.iter().map(|e| e.0).collect::<Vec<_>>()),
                final_joint_error: mean(&errs.iter().map(|e| e.1).collect::<Vec<_>>()),
                kl: r.kl,
                eta: r.eta,
                step_mult: r.step_mult,
                episodes_used: episodes.len(),
                episodes_dropped: dropped,
                expected_cost: r.expected_cost,
            };
            let t = IterationTimings {
                iteration: it,
                condition: c,
                fit_ms,
                update_ms,
                wall_s: c_start.elapsed().as_secs_f64(),
            };
            if r.gain_bound_passes > 0 {
                warn!(
                    "iteration {it} condition {c}: the update's gains exceeded algorithm.max_feedback; η raised to {:.2e} ({} extra passes)",
                    r.eta, r.gain_bound_passes
                );
            }
            self.log_iteration(&m, &t);
            self.rd.append_metrics(&m)?;
            self.rd.append_timings(&t)?;
            obs.iteration_done(&m, self.iterations);
            self.all_metrics.push(m);
            states.push(self.publish_next(it, c)?);
        }
        self.checkpoint(it, states)
    }

    /// Stage collect: publishes condition `c`'s controller as the next policy (stored as `file`
    /// when given) and collects `n` episodes of it. A policy the controller refuses (it keeps
    /// the arm safe and says why) is taken back: the previous controller runs again, and the
    /// next update takes a smaller step. Returns the clean episodes and how many were dropped.
    fn collect(
        &mut self,
        c: usize,
        n: usize,
        noisy: bool,
        file: Option<&str>,
        planned: bool,
    ) -> Result<(Vec<Episode>, usize), RunError> {
        let mut dropped_before = 0;
        loop {
            let pid = self.publish(c, file, planned)?;
            let (clean, dropped, rejected) = self.request_episodes(c, pid, n, noisy, planned)?;
            dropped_before += dropped;
            match rejected {
                None => return Ok((clean, dropped_before)),
                // The controller already has this id (a policy published before a crash or a
                // restart, ready there): not a refused update. Take the next id and resend.
                Some(PolicyRejected::IdNotIncreasing { last, .. }) => {
                    self.next_policy_id = self.next_policy_id.max(last + 1);
                    self.policy_ids_retaken += 1;
                    info!(
                        "controller-rt already has policy id {last} (policy {pid} not above it); sending the same controller again as policy {}",
                        self.next_policy_id
                    );
                }
                Some(reason) if self.take_back(c) => {
                    // A copy for diagnosis: failing to write it does not stop the run.
                    let kept = match file.map(|f| self.rd.keep_refused_policy(f, &self.policy)) {
                        Some(Ok(name)) => format!(" (kept as policies/{name})"),
                        Some(Err(e)) => format!(" (not kept: {e})"),
                        None => String::new(),
                    };
                    warn!(
                        "controller-rt rejected policy {pid} ({reason}){kept}; running the previous controller again with a halved step"
                    );
                }
                Some(reason) => {
                    return Err(crate::client::ClientError::PolicyRejected {
                        policy_id: pid,
                        reason,
                    }
                    .into());
                }
            }
        }
    }

    /// Stage publish: condition `c`'s controller as policy `next_policy_id`, stored as `file`
    /// when given and sent to the controller; for `planned` episodes its learned model is written
    /// for the MPC process first, and the process started. Returns the policy id.
    fn publish(&mut self, c: usize, file: Option<&str>, planned: bool) -> Result<u64, RunError> {
        let pid = self.next_policy_id;
        self.next_policy_id += 1;
        if planned {
            self.write_model(c, pid)?;
            self.ensure_planner()?;
        }
        let header = self.header(pid, c);
        let learner = &self.learners[c];
        controller_to_policy(
            &learner.controller,
            &learner.nominal,
            &mut self.policy,
            header,
        );
        if let Some(f) = file {
            self.rd.write_policy(f, &self.policy)?;
        }
        self.client.publish_policy(&self.policy)?;
        Ok(pid)
    }

    /// Collects `n` clean episodes of `policy_id` for condition `c`, retrying aborted requests;
    /// every record that comes goes into the dataset.
    fn request_episodes(
        &mut self,
        c: usize,
        policy_id: u64,
        n: usize,
        noisy: bool,
        planned: bool,
    ) -> Result<Collected, RunError> {
        let cfg = self.cfg;
        let task = &cfg.task;
        let t_n = task.horizon;
        let mut clean = Vec::new();
        let mut dropped = 0;
        let mut attempts = 0;
        let mut no_plant_since: Option<Instant> = None;
        while clean.len() < n {
            if attempts > cfg.run.retries + n {
                return Err(crate::client::ClientError::Timeout(
                    attempts,
                    cfg.run.episode_timeout_s,
                )
                .into());
            }
            attempts += 1;
            let mut req = blank_request();
            req.request_id = self.next_request_id;
            self.next_request_id += 1;
            req.policy_id = policy_id;
            req.condition = c as u32;
            req.n_episodes = (n - clean.len()) as u32;
            req.noisy = u32::from(noisy);
            // MPC re-plans these episodes (controller-rt waits for, and applies, its plans).
            req.planned = u32::from(planned);
            req.noise_seed = cfg
                .run
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add(req.request_id * 1000);
            req.n_joints = task.joints as u32;
            req.reset_q[..task.joints].copy_from_slice(&cfg.conditions[c].reset_q);
            let timeout = Duration::from_secs_f64(cfg.run.episode_timeout_s);
            let mut got = match self.client.run_request(req, timeout) {
                // Busy: the controller still runs an earlier request (of a learner that died, or
                // one we gave up on): stop it and ask again.
                Err(crate::client::ClientError::RequestRejected { code: 103, .. }) => {
                    self.client.stop(self.next_request_id)?;
                    self.next_request_id += 1;
                    std::thread::sleep(Duration::from_millis(200));
                    continue;
                }
                // Not ready: the controller holds without fresh plant states (a plant that died,
                // froze or went silent). Wait for the plant, up to the heartbeat time-out; these
                // refusals are not attempts.
                Err(e @ crate::client::ClientError::RequestRejected { code: 108, .. }) => {
                    attempts -= 1;
                    let since = *no_plant_since.get_or_insert_with(|| {
                        warn!(
                            "controller-rt has no fresh plant state (request {} refused); waiting up to {:.0} s (run.heartbeat_timeout_s) for the plant",
                            req.request_id, cfg.run.heartbeat_timeout_s
                        );
                        Instant::now()
                    });
                    if since.elapsed().as_secs_f64() > cfg.run.heartbeat_timeout_s {
                        return Err(e.into());
                    }
                    std::thread::sleep(Duration::from_millis(100));
                    continue;
                }
                // The controller already has this request id (a request or a Stop of ours sent
                // before a crash): take the next id and ask again; not an attempt.
                Err(crate::client::ClientError::RequestRejected {
                    code: 102, a: last, ..
                }) => {
                    attempts -= 1;
                    self.next_request_id = self.next_request_id.max(last + 1);
                    self.request_ids_retaken += 1;
                    info!(
                        "controller-rt already has request id {last} (request {} not above it); asking again as request {}",
                        req.request_id, self.next_request_id
                    );
                    continue;
                }
                // The reset did not settle in time (a loaded machine): ask again, within the
                // attempt budget.
                Err(crate::client::ClientError::RequestRejected { code: 109, .. }) => {
                    warn!(
                        "controller-rt's reset for request {} did not settle; asking again",
                        req.request_id
                    );
                    std::thread::sleep(Duration::from_millis(500));
                    continue;
                }
                other => other?,
            };
            if let Some(reason) = got.rejected {
                // The request ends without an episode; its record (and any other that comes)
                // still goes into the dataset, so that no episode id is missing there.
                let stop_id = self.next_request_id;
                self.next_request_id += 1;
                self.client
                    .end_rejected(req.request_id, stop_id, timeout, &mut got)?;
                for r in got.stray.iter().chain(&got.records) {
                    if !self.dataset.contains(r.request_id, r.episode_id) {
                        self.dataset.append(r)?;
                        dropped += 1;
                    }
                }
                return Ok((clean, dropped, Some(reason)));
            }
            for r in &got.stray {
                if !self.dataset.contains(r.request_id, r.episode_id) {
                    self.dataset.append(r)?;
                    dropped += 1;
                    warn!(
                        "dropped episode {} of the earlier request {} (policy {}, end {}, {} of {} steps)",
                        r.episode_id, r.request_id, r.policy_id, r.end, r.steps, r.horizon
                    );
                }
            }
            if no_plant_since.take().is_some() {
                info!("the plant is back; request {} accepted", req.request_id);
            }
            if got.records.is_empty() {
                // Nothing came: the controller may still be busy with the old request.
                let _ = self.client.stop(self.next_request_id);
                self.next_request_id += 1;
                std::thread::sleep(Duration::from_millis(200));
                continue;
            }
            for r in &got.records {
                if !self.dataset.contains(r.request_id, r.episode_id) {
                    self.dataset.append(r)?;
                }
                let e = Episode::from_record(r);
                if e.clean && e.policy_id == policy_id && e.x.len() == t_n {
                    clean.push(e);
                } else {
                    dropped += 1;
                    let why = self
                        .client
                        .last_status()
                        .filter(|s| {
                            s.last_reject_code > 100 && s.last_reject_policy_id == r.request_id
                        })
                        .map(|s| format!(", request rejected with code {}", s.last_reject_code))
                        .unwrap_or_default();
                    warn!(
                        "dropped episode {} of request {} (policy {}, end {}, {} of {} steps, safety bits {:#x}{why})",
                        r.episode_id,
                        r.request_id,
                        r.policy_id,
                        r.end,
                        r.steps,
                        r.horizon,
                        r.safety_events
                    );
                }
            }
        }
        Ok((clean, dropped, None))
    }

    /// Stage fit: condition `c`'s cost on its episodes, and its dynamics prior and model fitted
    /// to them. Returns both and the learner's time in the fit [ms of thread CPU time].
    fn fit(
        &mut self,
        c: usize,
        episodes: &[&Episode],
    ) -> Result<(CostEvaluation, FittedDynamics, f64), RunError> {
        let trajectories = trajectories(episodes);
        let learner = &mut self.learners[c];
        let cost = learner.evaluate_cost(&trajectories, self.costs[c].as_ref(), c)?;
        // The learner's own time: CPU time of this thread (crate::clock), not wall time, which
        // on two shared cores also counts the waits for the plant's and the executor's turns.
        let t0 = thread_cpu_ms();
        let model = learner.fit(&trajectories)?;
        Ok((cost, model, thread_cpu_ms() - t0))
    }

    /// Stage update: condition `c`'s KL-constrained update on the fitted model. Returns its
    /// report and the learner's time in it [ms of thread CPU time].
    fn update(
        &mut self,
        c: usize,
        cost: CostEvaluation,
        model: FittedDynamics,
    ) -> Result<(IterationReport, f64), RunError> {
        let t0 = thread_cpu_ms();
        let report = self.learners[c].update(cost, model)?;
        Ok((report, thread_cpu_ms() - t0))
    }

    /// Transitions `(x_t, u_t, x_{t+1})` of the episodes learnt from.
    fn transitions_used(&self) -> u64 {
        let used: std::collections::HashSet<[u64; 2]> = self.used.iter().copied().collect();
        self.dataset
            .episodes()
            .iter()
            .filter(|e| used.contains(&[e.request_id, e.episode_id]))
            .map(|e| e.x.len().saturating_sub(1) as u64)
            .sum()
    }

    /// Takes back condition `c`'s last update after the controller refused its policy: GPS's
    /// previous controller with a halved step, or the model-based algorithms' previous
    /// controller. False when there is none.
    fn take_back(&mut self, c: usize) -> bool {
        match self.models[c].as_mut().map(ModelLearner::take_back) {
            None => self.learners[c].reject_last_update(),
            Some(Some((ctrl, nominal))) => {
                self.learners[c].controller = ctrl;
                self.learners[c].nominal = nominal;
                true
            }
            Some(None) => false,
        }
    }

    /// The model-based algorithms' iteration for condition `c` on its episodes of iteration
    /// `it`: their mean cost; the global model fitted (v0.5: on iteration 0 only; v1.0 and MPC:
    /// every iteration, on all data); the iLQR plan from the condition's start on it (after each
    /// fit, warm-started from the last plan) made the next controller. Returns the iteration's
    /// report (no KL, η or step multiplier: `NaN`; the expected cost is the plan's cost under the
    /// model) and the learner's time in the fit and the plan [ms of thread CPU time].
    fn model_step(
        &mut self,
        it: usize,
        c: usize,
        episodes: &[&Episode],
    ) -> Result<(IterationReport, f64, f64), RunError> {
        if episodes.is_empty() {
            return Err(learner_core::gps::GpsError::NoEpisodes(c).into());
        }
        let mean_cost = mean(
            &episodes
                .iter()
                .map(|e| self.costs[c].eval(&e.x, &e.u).total())
                .collect::<Vec<_>>(),
        );
        let refit = self.kind != AlgorithmKind::MbrlV05 || it == 0;
        let x0 = initial_state(self.cfg, c)?;
        let alg = &self.cfg.algorithm;
        let model = self.models[c]
            .as_mut()
            .ok_or_else(|| RunError::Other(format!("condition {c} has no learned model")))?;
        let t0 = thread_cpu_ms();
        let em_iterations = if refit {
            model.fit(&trajectories(episodes))?
        } else {
            0
        };
        let fit_ms = thread_cpu_ms() - t0;
        let t1 = thread_cpu_ms();
        if refit || model.plan.is_none() {
            let speed =
                crate::mbrl::plan_penalty(self.cfg).map(|penalty| learner_core::cost::Penalized {
                    inner: self.costs[c].as_ref(),
                    penalty,
                });
            let cost: &dyn Cost = match &speed {
                Some(s) => s,
                None => self.costs[c].as_ref(),
            };
            let plan = model.replan(
                cost,
                &x0,
                self.cfg.task.action_limits.as_deref(),
                alg.plan_iterations,
                alg.max_feedback,
            )?;
            debug!(
                "iteration {it} condition {c}: plan cost {:.3} after {} iLQR iterations, largest |x̂|: {:?}, largest |K|: {:.1}",
                plan.cost,
                plan.iterations,
                (0..plan.x[0].len())
                    .map(|i| plan.x.iter().map(|x| x[i].abs()).fold(0.0, f64::max))
                    .collect::<Vec<_>>(),
                plan.k.iter().map(|k| k.amax()).fold(0.0, f64::max)
            );
            crate::mbrl::consistent_nominal(self.cfg, self.kin.as_ref(), 0.06, &mut plan.x);
            if plan.gains_clipped > 0 {
                warn!(
                    "iteration {it} condition {c}: {} gains of the plan clipped to algorithm.max_feedback",
                    plan.gains_clipped
                );
            }
        }
        let learner = &mut self.learners[c];
        let running = (learner.controller.clone(), learner.nominal.clone());
        let (ctrl, nominal) = model.controller(running)?;
        let update_ms = thread_cpu_ms() - t1;
        let expected_cost = model.plan.as_ref().map_or(f64::NAN, |p| p.cost);
        learner.controller = ctrl.clone();
        learner.nominal = nominal;
        Ok((
            IterationReport {
                controller: ctrl,
                mean_cost,
                kl: f64::NAN,
                eta: f64::NAN,
                step_mult: f64::NAN,
                expected_cost,
                status: learner_core::traj_opt::lg_update::LgUpdateStatus::Converged,
                em_iterations,
                gain_bound_passes: 0,
            },
            fit_ms,
            update_ms,
        ))
    }

    /// The per-iteration line: at info level with `-v` (`RunOptions::verbose`), at debug level
    /// otherwise.
    fn log_iteration(&self, m: &IterationMetrics, t: &IterationTimings) {
        // A figure that does not apply (no target of that kind) is NaN: shown as "—".
        let or_dash = |v: f64, unit: &str| {
            if v.is_nan() {
                "—".to_string()
            } else {
                format!("{v:.4} {unit}")
            }
        };
        let line = format!(
            "iteration {:>3} condition {}: cost {:>10.2}  ee {}  joint {}  kl {:>7.2}  eta {:.2e}  step {:.2}  used {} dropped {}  learner {:.1} ms  wall {:.1} s",
            m.iteration,
            m.condition,
            m.mean_cost,
            or_dash(m.final_ee_distance, "m"),
            or_dash(m.final_joint_error, "rad"),
            m.kl,
            m.eta,
            m.step_mult,
            m.episodes_used,
            m.episodes_dropped,
            t.fit_ms + t.update_ms,
            t.wall_s
        );
        if self.opts.verbose {
            info!("{line}");
        } else {
            debug!("{line}");
        }
    }

    /// Stores condition `c`'s next controller as the policy file of iteration `it + 1` (before
    /// the checkpoint names it) and returns its state for the checkpoint.
    fn publish_next(&mut self, it: usize, c: usize) -> Result<ConditionState, RunError> {
        let next_name = RunDir::policy_name(it + 1, c);
        let header = self.header(0, c);
        let learner = &self.learners[c];
        controller_to_policy(
            &learner.controller,
            &learner.nominal,
            &mut self.policy,
            header,
        );
        self.rd.write_policy(&next_name, &self.policy)?;
        let state = learner.state();
        // The model-based algorithms keep their global model's prior (GPS's is not used).
        let prior = match &self.models[c] {
            Some(m) => Some(m.prior_state()),
            None => state.prior,
        };
        Ok(ConditionState {
            step_mult: state.step_mult,
            eta: state.eta,
            policy_file: next_name,
            controller: Some(ControllerState::of(&learner.controller, &learner.nominal)),
            step_estimates: state.step_estimates,
            prior,
        })
    }

    /// Stage checkpoint: what a resume needs after iteration `it`.
    fn checkpoint(&mut self, it: usize, states: Vec<ConditionState>) -> Result<(), RunError> {
        self.rd.write_checkpoint(&Checkpoint {
            next_iteration: it + 1,
            next_policy_id: self.next_policy_id,
            next_request_id: self.next_request_id,
            episodes_used: self.used.clone(),
            conditions: states,
        })?;
        self.iterations_here += 1;
        Ok(())
    }

    /// The evaluation after learning, per condition: (a) a noise-free episode of the last
    /// controller; with MPC (`kind = "mpc"`) or a disturbance, (b) the same with MPC re-planning
    /// it; with a disturbance (`[disturbance]`), (c) the same disturbed, the controller alone, and
    /// (d) disturbed with MPC — the same policy, noise-free, so the same seed and disturbance.
    /// Every episode is stored and listed in `evaluation.json`.
    fn evaluate(&mut self) -> Result<NoiseFree, RunError> {
        let n_cond = self.cfg.conditions.len();
        let mut nf = NoiseFree {
            u: vec![None; n_cond],
            ..NoiseFree::default()
        };
        let dist = self.cfg.disturbance.kind;
        let mut with_mpc = self.kind == AlgorithmKind::Mpc || dist != DisturbanceKind::None;
        if with_mpc && let Err(e) = self.ensure_planner() {
            // The evaluation goes on without its MPC episodes (their summary keys are null).
            warn!("the evaluation's MPC episodes (b) and (d) are not run: {e}");
            with_mpc = false;
        }
        for c in 0..n_cond {
            let (eps, _) = self.collect(c, 1, false, None, false)?;
            let Some(e) = eps.first() else { continue };
            nf.cost.push(self.costs[c].eval(&e.x, &e.u).total());
            let (ee, joint) = final_errors(self.cfg, c, &e.x, self.kin.as_ref());
            nf.ee.push(ee);
            nf.joint.push(joint);
            nf.u[c] = Some(e.u.clone());
            nf.episodes.push(self.evaluation_episode("a", c, e, false));
            let pid = e.policy_id;
            if with_mpc {
                self.write_model(c, pid)?;
                let b = self.evaluation_request(c, pid, true, false)?;
                nf.episodes.push(self.evaluation_episode("b", c, &b, false));
            }
            if dist != DisturbanceKind::None {
                let cc = self.evaluation_request(c, pid, false, true)?;
                nf.episodes.push(self.evaluation_episode("c", c, &cc, true));
                if with_mpc {
                    let d = self.evaluation_request(c, pid, true, true)?;
                    nf.episodes.push(self.evaluation_episode("d", c, &d, true));
                }
                if dist == DisturbanceKind::Payload
                    && let Some(admin) = self.admin.as_mut()
                {
                    // Off again for what follows (acknowledged once simulated time runs).
                    admin.send(
                        shared_types::AdminMsg::payload(0, 0.0, [0.0; 3]),
                        "removing the payload",
                        Duration::from_secs(5),
                    )?;
                }
            }
        }
        if !nf.episodes.is_empty() {
            self.rd.write_evaluation(&nf.episodes)?;
        }
        Ok(nf)
    }

    /// The line of `evaluation.json` for episode `e` of condition `c`.
    fn evaluation_episode(
        &self,
        label: &str,
        c: usize,
        e: &Episode,
        disturbed: bool,
    ) -> crate::rundir::EvaluationEpisode {
        let (ee, joint) = final_errors(self.cfg, c, &e.x, self.kin.as_ref());
        crate::rundir::EvaluationEpisode {
            label: label.into(),
            condition: c,
            request_id: e.request_id,
            episode_id: e.episode_id,
            policy_id: e.policy_id,
            planned: e.planned(),
            plans_applied: e.plans_applied,
            disturbance: if disturbed {
                self.cfg.disturbance.kind.name().into()
            } else {
                "none".into()
            },
            clean: e.clean,
            cost: self.costs[c].eval(&e.x, &e.u).total(),
            final_ee_distance: ee,
            final_joint_error: joint,
        }
    }

    /// Arms the configured disturbance for the next episode through the plant's admin service.
    fn arm_disturbance(&mut self) -> Result<(), RunError> {
        let d = &self.cfg.disturbance;
        let prefix = self.client_prefix();
        if self.admin.is_none() {
            self.admin = Some(crate::client::AdminClient::open(&prefix)?);
        }
        let Some(admin) = self.admin.as_mut() else {
            return Ok(());
        };
        let wait = Duration::from_secs(5);
        match d.kind {
            DisturbanceKind::None => {}
            DisturbanceKind::Impulse => admin.send(
                shared_types::AdminMsg::impulse(0, d.step, d.duration_s, &d.tau, 1),
                &format!(
                    "the impulse {:?} N·m for {} s after step {}",
                    d.tau, d.duration_s, d.step
                ),
                wait,
            )?,
            DisturbanceKind::Payload => admin.send(
                shared_types::AdminMsg::payload(0, d.payload_kg, d.payload_offset),
                &format!("the payload of {} kg", d.payload_kg),
                wait,
            )?,
        }
        Ok(())
    }

    /// The iceoryx2 prefix of the run.
    fn client_prefix(&self) -> String {
        self.opts
            .prefix
            .clone()
            .unwrap_or_else(|| self.cfg.run.prefix.clone())
    }

    /// One noise-free evaluation episode of policy `pid` (already published) for condition `c`,
    /// re-planned by MPC when `planned`, disturbed when `disturbed`: one request, its record
    /// whatever it is (a disturbance may abort it; it is not asked again, which would run it
    /// undisturbed), stored in the dataset.
    fn evaluation_request(
        &mut self,
        c: usize,
        pid: u64,
        planned: bool,
        disturbed: bool,
    ) -> Result<Episode, RunError> {
        if planned {
            self.ensure_planner()?;
        }
        let timeout = Duration::from_secs_f64(self.cfg.run.episode_timeout_s);
        for _ in 0..=self.cfg.run.retries {
            if disturbed {
                self.arm_disturbance()?;
            }
            let mut req = blank_request();
            req.request_id = self.next_request_id;
            self.next_request_id += 1;
            req.policy_id = pid;
            req.condition = c as u32;
            req.n_episodes = 1;
            req.noisy = 0;
            req.planned = u32::from(planned);
            req.noise_seed = self.cfg.run.seed.wrapping_mul(1_000_003);
            let task = &self.cfg.task;
            req.n_joints = task.joints as u32;
            req.reset_q[..task.joints].copy_from_slice(&self.cfg.conditions[c].reset_q);
            let got = match self.client.run_request(req, timeout) {
                // Busy or not ready: ask again (no episode ran, so an armed impulse waits).
                Err(crate::client::ClientError::RequestRejected {
                    code: 103 | 108 | 109,
                    ..
                }) => {
                    let _ = self.client.stop(self.next_request_id);
                    self.next_request_id += 1;
                    std::thread::sleep(Duration::from_millis(200));
                    continue;
                }
                other => other?,
            };
            for r in &got.stray {
                if !self.dataset.contains(r.request_id, r.episode_id) {
                    self.dataset.append(r)?;
                }
            }
            if let Some(r) = got.records.first() {
                if !self.dataset.contains(r.request_id, r.episode_id) {
                    self.dataset.append(r)?;
                }
                if disturbed && let Some(admin) = self.admin.as_mut() {
                    admin.settle(Duration::from_secs(5))?;
                }
                let e = Episode::from_record(r);
                if !e.clean {
                    warn!(
                        "evaluation episode {} of condition {c} (MPC {planned}, disturbed {disturbed}) ended early (end {}, {} of {} steps, safety bits {:#x})",
                        e.episode_id, r.end, r.steps, r.horizon, r.safety_events
                    );
                }
                return Ok(e);
            }
            if let Some(reason) = got.rejected {
                return Err(crate::client::ClientError::PolicyRejected {
                    policy_id: pid,
                    reason,
                }
                .into());
            }
        }
        Err(crate::client::ClientError::Timeout(
            self.cfg.run.retries + 1,
            self.cfg.run.episode_timeout_s,
        )
        .into())
    }

    /// Whether planned episodes can run: an MPC process serves the run ([`RunOptions::mpc`]).
    fn ensure_planner(&mut self) -> Result<(), RunError> {
        if self.opts.mpc {
            Ok(())
        } else {
            Err(RunError::Other(format!(
                "planned episodes need the MPC process on prefix `{}` (learner run and learner demo start it when the configuration asks for MPC)",
                self.client_prefix()
            )))
        }
    }

    /// Writes the learned model behind policy `pid` of condition `c` for the MPC process
    /// (`models/policy-<pid>.model`): the model-based algorithms' global model, or GPS's prior
    /// and last per-step fit.
    fn write_model(&mut self, c: usize, pid: u64) -> Result<(), RunError> {
        let task = &self.cfg.task;
        let model = match &self.models[c] {
            Some(m) => Some(m.learned_model()?),
            // A resumed run has no fit of its own yet: the prior's mixture alone.
            None => match &self.gps_models[c] {
                Some(m) => Some(m.clone()),
                None => Some(learner_core::mpc::LearnedModelData::global(
                    self.learners[c].prior(),
                    task.dx(),
                    task.du(),
                    task.horizon,
                )?),
            },
        };
        let Some(model) = model else {
            return Err(RunError::Other(format!(
                "MPC for policy {pid}: condition {c} has no learned model yet"
            )));
        };
        let learner = &self.learners[c];
        let ctrl = &learner.controller;
        let t_n = ctrl.horizon();
        let file = crate::mpc_model::MpcModelFile {
            policy_id: pid,
            condition: c as u32,
            model,
            nominal_x: (0..t_n)
                .map(|t| {
                    learner
                        .nominal
                        .get(t)
                        .map_or_else(|| vec![0.0; ctrl.nx()], |x| x.as_slice().to_vec())
                })
                .collect(),
            nominal_u: (0..t_n)
                .map(|t| {
                    let u = match learner.nominal.get(t) {
                        Some(x) => &ctrl.feedback[t] * x + &ctrl.feedforward[t],
                        None => ctrl.feedforward[t].clone(),
                    };
                    u.as_slice().to_vec()
                })
                .collect(),
            // L = Rᵀ (Σ = Rᵀ R), column-major.
            noise_chol: ctrl
                .chol_pol_covar
                .iter()
                .map(|r| r.transpose().as_slice().to_vec())
                .collect(),
            feedback: ctrl
                .feedback
                .iter()
                .map(|k| k.as_slice().to_vec())
                .collect(),
        };
        file.validate()
            .map_err(|e| RunError::Other(format!("the model file of policy {pid}: {e}")))?;
        crate::mpc_model::write_model(self.rd.root(), &file)?;
        Ok(())
    }

    /// The known-model optimum of each condition, from the noise-free episode's actions: its
    /// cost and its trajectory's final errors (`None` when the baseline does not apply).
    fn baseline(&self, nf: &NoiseFree) -> Option<Vec<(f64, (f64, f64))>> {
        crate::baseline::summary_optima(self.cfg, &self.costs, &nf.u).map(|o| {
            o.iter()
                .enumerate()
                .map(|(c, b)| {
                    (
                        b.cost,
                        final_errors(self.cfg, c, &b.states, self.kin.as_ref()),
                    )
                })
                .collect()
        })
    }

    /// Stage report: the run's summary, written to the run directory.
    fn report(
        &self,
        nf: &NoiseFree,
        optima: Option<Vec<(f64, (f64, f64))>>,
    ) -> Result<crate::rundir::Summary, RunError> {
        let all_metrics = &self.all_metrics;
        let first: Vec<f64> = all_metrics
            .iter()
            .filter(|m| m.iteration == 0)
            .map(|m| m.mean_cost)
            .collect();
        let last_it = all_metrics.iter().map(|m| m.iteration).max().unwrap_or(0);
        let last: Vec<&IterationMetrics> = all_metrics
            .iter()
            .filter(|m| m.iteration == last_it)
            .collect();
        // A figure that does not apply (no target of that kind: NaN) is `None`, as the file reads
        // back.
        let optimum_mean = |f: fn(&(f64, (f64, f64))) -> f64| {
            optima
                .as_ref()
                .map(|o| mean(&o.iter().map(f).collect::<Vec<_>>()))
                .filter(|v| !v.is_nan())
        };
        let iterations_here = self.iterations_here.max(1) as f64;
        let planned_ids: Vec<u64> = nf
            .episodes
            .iter()
            .filter(|e| e.label == "b" || e.label == "d")
            .map(|e| e.episode_id)
            .collect();
        let latency = percentiles(&crate::mpc::latencies(self.rd.root(), &planned_ids));
        let summary = crate::rundir::Summary {
            iterations: last_it + 1,
            mean_cost_first: mean(&first),
            mean_cost_last: mean(&last.iter().map(|m| m.mean_cost).collect::<Vec<_>>()),
            final_ee_distance: mean(&last.iter().map(|m| m.final_ee_distance).collect::<Vec<_>>()),
            final_joint_error: mean(&last.iter().map(|m| m.final_joint_error).collect::<Vec<_>>()),
            expected_cost_last: mean(&last.iter().map(|m| m.expected_cost).collect::<Vec<_>>()),
            noise_free_cost_last: mean(&nf.cost),
            noise_free_final_ee_distance: mean(&nf.ee),
            noise_free_final_joint_error: mean(&nf.joint),
            known_model_optimal_cost: optimum_mean(|o| o.0),
            known_model_optimal_final_ee_distance: optimum_mean(|o| o.1.0),
            known_model_optimal_final_joint_error: optimum_mean(|o| o.1.1),
            torque_limit_violations: self
                .dataset
                .episodes()
                .iter()
                .map(|e| u64::from(e.clamp_events))
                .sum(),
            plant_commands_clamped: self.client.plant_clamp_events(),
            untrusted_records_dropped: self.client.untrusted().records,
            untrusted_statuses_dropped: self.client.untrusted().statuses,
            policy_ids_retaken: self.policy_ids_retaken,
            request_ids_retaken: self.request_ids_retaken,
            wall_s_per_iteration: self.run_start.elapsed().as_secs_f64() / iterations_here,
            learner_ms_per_iteration: self.learner_ms / iterations_here,
            algorithm: self.kind.name().into(),
            stopped_at_iteration: self.stopped_at,
            episodes_total: self.dataset.episodes().len() as u64,
            transitions_used: self.transitions_used(),
            mpc_noise_free_cost: eval_mean(&nf.episodes, "b", |e| e.cost),
            mpc_noise_free_final_ee_distance: eval_mean(&nf.episodes, "b", |e| e.final_ee_distance)
                .filter(|v| !v.is_nan()),
            disturbance: (self.cfg.disturbance.kind != DisturbanceKind::None)
                .then(|| self.cfg.disturbance.kind.name().to_string()),
            disturbed_final_ee_distance: eval_mean(&nf.episodes, "c", |e| e.final_ee_distance)
                .filter(|v| !v.is_nan()),
            disturbed_mpc_final_ee_distance: eval_mean(&nf.episodes, "d", |e| e.final_ee_distance)
                .filter(|v| !v.is_nan()),
            disturbed_cost: eval_mean(&nf.episodes, "c", |e| e.cost),
            disturbed_mpc_cost: eval_mean(&nf.episodes, "d", |e| e.cost),
            mpc_plan_latency_ms_median: latency.0,
            mpc_plan_latency_ms_p99: latency.1,
        };
        self.rd.write_summary(&summary)?;
        Ok(summary)
    }
}

/// Fresh learners, one per condition, from the configured initial controller.
fn fresh_learners(cfg: &RunConfig) -> Result<Vec<ConditionLearner>, RunError> {
    let settings = learner_settings(cfg);
    (0..cfg.conditions.len())
        .map(|c| {
            let x0 = initial_state(cfg, c)?;
            Ok(ConditionLearner::new(
                initial_controller(cfg, &x0)?,
                vec![x0; cfg.task.horizon],
                cfg.algorithm.eta0,
                settings.clone(),
            )?)
        })
        .collect()
}

/// The model-based algorithms' fresh models, one per condition (none for GPS).
fn fresh_models(cfg: &RunConfig) -> Result<Vec<Option<ModelLearner>>, RunError> {
    (0..cfg.conditions.len())
        .map(|c| {
            if !cfg.algorithm.kind.is_model_based_planning() {
                return Ok(None);
            }
            let x0 = initial_state(cfg, c)?;
            Ok(Some(ModelLearner::new(
                cfg,
                &initial_controller(cfg, &x0)?,
            )?))
        })
        .collect()
}

/// Learners and models.
type Restored = (Vec<ConditionLearner>, Vec<Option<ModelLearner>>);

/// The learners as the checkpoint `ck` left them: their controllers, the previous ones (for a
/// refused first policy), their state and the episodes their priors held; for the model-based
/// algorithms, their models (the prior's state over the episodes it held: all of the condition's
/// for v1.0 and MPC, iteration 0's for v0.5).
fn restore_learners(
    cfg: &RunConfig,
    rd: &RunDir,
    dataset: &Dataset,
    ck: &Checkpoint,
) -> Result<Restored, RunError> {
    let n_cond = cfg.conditions.len();
    let task = &cfg.task;
    let (t_n, dx, du) = (task.horizon, task.dx(), task.du());
    if ck.conditions.len() != n_cond {
        return Err(RunError::Other(
            "the checkpoint has another number of conditions".into(),
        ));
    }
    let next_iteration = ck.next_iteration;
    let used = &ck.episodes_used;
    rd.truncate_metrics(next_iteration)?;
    let settings = learner_settings(cfg);
    // A policy file as a controller and its operating point.
    let controller_of = |p: &PolicyMsg| -> Result<_, RunError> {
        let nominal: Vec<DVector<f64>> = (0..p.steps())
            .map(|t| DVector::from_column_slice(&p.x_hat[t][..dx]))
            .collect();
        Ok((policy_to_controller(p)?, nominal))
    };
    let by_id: std::collections::HashMap<[u64; 2], &Episode> = dataset
        .episodes()
        .iter()
        .map(|e| ([e.request_id, e.episode_id], e))
        .collect();
    let missing = used.iter().filter(|id| !by_id.contains_key(*id)).count();
    if missing > 0 {
        warn!(
            "{missing} of the {} episodes the checkpoint lists as learnt from are not in the dataset; the dynamics prior's buffer is refilled without them",
            used.len()
        );
    }
    let bad_state = |c: usize, e: String| {
        RunError::Other(format!(
            "{}: condition {c}'s learner state: {e}",
            rd.path("checkpoint.json").display()
        ))
    };
    let mut learners = Vec::with_capacity(n_cond);
    let mut models = Vec::with_capacity(n_cond);
    let kind = cfg.algorithm.kind;
    for (c, cs) in ck.conditions.iter().enumerate() {
        // Exactly as it was, or (older checkpoints) from the policy file.
        let (ctrl, nominal) = match &cs.controller {
            Some(s) => s.controller(t_n, dx, du).map_err(|e| bad_state(c, e))?,
            None => controller_of(&*rd.read_policy(&cs.policy_file)?)?,
        };
        // The controller that ran in the last complete iteration: what a refused first
        // policy falls back to. Without it the run goes on, but cannot fall back.
        let previous = next_iteration.checked_sub(1).and_then(|it| {
            let name = RunDir::policy_name(it, c);
            let read = rd.read_policy(&name).map_err(RunError::from);
            read.and_then(|p| controller_of(&p))
                .inspect_err(|e| {
                    warn!(
                        "policies/{name}, the controller of the last iteration, is unusable ({e}); a refused policy cannot fall back to it"
                    )
                })
                .ok()
        });
        // The episodes learnt from, in the order the prior took them (the prior keeps
        // the newest it held).
        let past: Vec<&Episode> = used
            .iter()
            .filter_map(|id| by_id.get(id).copied())
            .filter(|e| e.condition as usize == c)
            .collect();
        if kind.is_model_based_planning() {
            let buffer: Vec<&Episode> = if kind == AlgorithmKind::MbrlV05 {
                past.iter()
                    .take(cfg.run.samples_per_iteration)
                    .copied()
                    .collect()
            } else {
                past.clone()
            };
            let x0 = initial_state(cfg, c)?;
            let initial = initial_controller(cfg, &x0)?;
            let model = match &cs.prior {
                Some(p) => ModelLearner::restore(
                    cfg,
                    &initial,
                    p,
                    &trajectories(&buffer),
                    (&ctrl, &nominal),
                )
                .map_err(|e| bad_state(c, e.to_string()))?,
                None => ModelLearner::new(cfg, &initial)?,
            };
            models.push(Some(model));
        } else {
            models.push(None);
        }
        let state = LearnerState {
            step_mult: cs.step_mult,
            eta: cs.eta,
            step_estimates: cs.step_estimates,
            // The model-based algorithms' prior is their model's, restored above.
            prior: if kind.is_model_based_planning() {
                None
            } else {
                cs.prior.clone()
            },
        };
        let gps_buffer = if kind.is_model_based_planning() {
            Vec::new()
        } else {
            trajectories(&past)
        };
        learners.push(
            ConditionLearner::restore(
                ctrl,
                nominal,
                previous,
                &state,
                &gps_buffer,
                settings.clone(),
            )
            .map_err(|e| bad_state(c, e.to_string()))?,
        );
    }
    info!(
        "resuming at iteration {next_iteration} with {} episodes already used",
        used.len()
    );
    Ok((learners, models))
}
