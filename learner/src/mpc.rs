//! `learner mpc`: the receding-horizon planner as its own process, beside controller-rt.
//!
//! For every step `s` of a `planned` episode that controller-rt reports on
//! `<prefix>/controller/step` ([`StepMsg`]: `x_s`, `u_s` after clamping), with the run's token and
//! `s + 1 < T`, the planner
//! 1. loads the model file of the step's `policy_id` (`<run_dir>/models/policy-<id>.model`,
//!    [`crate::mpc_model`]; read once and kept);
//! 2. predicts `x_{s+1}` from `(x_s, u_s)` with the model (one policy step of latency, as on the
//!    real link: the plan for step `s + 1` is computed while step `s` runs);
//! 3. plans steps `s + 1 … T − 1` ([`learner_core::mpc::Planner`]) on the learned model
//!    ([`ModelKind::Learned`]) or on the simulator's ([`ModelKind::True`],
//!    [`crate::baseline::PlantDynamics`], simulated plants only: the yardstick), warm-started from
//!    its previous plan of the episode rolled out closed loop, or, for the episode's first plan,
//!    from the base policy's nominal actions; a fixed iteration budget;
//! 4. publishes it on `<prefix>/plan` with `start_step = s + 1`, the episode's id, the run's token,
//!    plan id `episode_id · 1024 + s + 1` (increasing over a run, the same in every lockstep run
//!    of a seed, and telling which episode and step it was for), the base policy's noise factors;
//! 5. appends a line to `<run_dir>/mpc.jsonl` ([`PlanLine`]: the latency from the step message's
//!    arrival to the plan's publication, iterations, predicted cost, the model of each planned
//!    transition).
//!
//! It exits when `--duration` ends, on SIGTERM/SIGINT, or when the controller that published
//! steps leaves, writing `<run_dir>/mpc_summary.json` ([`MpcSummary`]: latency median, p99).
//! Steps that arrive while a plan is computed are not queued: only the newest is planned for
//! (`steps_skipped` counts the others).

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use learner_core::cost::{Cost, Penalized};
use learner_core::mpc::{
    DataTrust, LearnedModel, ModelSettings, Plan, PlanSettings, Planner, StepModel, TrueModel,
    WarmStart, write_plan,
};
use learner_core::traj_opt::ilqr::{Dynamics, IlqrSettings};
use learner_core::traj_opt::lg_update::{ActionLimits, LinearGaussianController};
use nalgebra::DVector;
use serde::{Deserialize, Serialize};
use shared_types::link::{Link, Topic, monotonic_ns};
use shared_types::rng::Rng;
use shared_types::{PolicyHeader, PolicyMsg, StepMsg};
use tracing::{info, warn};

use crate::baseline::{PlantDynamics, SpeedPenalty, plant_dynamics};
use crate::cli::UsageError;
use crate::config::RunConfig;
use crate::config::StateBlock;
use crate::mpc_model::{MpcModelFile, model_path, read_model};
use crate::rundir::RunDirError;

/// Which model the planner plans on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// The learned model of the model file (per-step fits near the data, the GMM elsewhere).
    Learned,
    /// The simulator's own model (sim-plant's, analytic derivatives): the yardstick.
    True,
}

impl ModelKind {
    /// The flag's spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Learned => "learned",
            Self::True => "true",
        }
    }
}

/// The weight of the plans' speed penalty `½ w Σ_j max(0, |q̇_j| − v_j)²` per step (the task's
/// `velocity_limits` `v`, the executor's limits less their margin): a plan that would drive a
/// joint past them would end the episode (the executor aborts at its limit), so the planner's
/// cost keeps them, as the known-model baseline's does.
pub const SPEED_PENALTY_WEIGHT: f64 = 1e3;

/// The default iteration budget per plan.
pub const DEFAULT_ITERATIONS: usize = 2;

/// What `learner mpc` was asked to do.
#[derive(Debug, Clone)]
pub struct MpcOptions {
    /// The run directory (models in, `mpc.jsonl` and `mpc_summary.json` out).
    pub run_dir: PathBuf,
    /// The learn configuration (default: the run directory's `config.toml`).
    pub config: Option<PathBuf>,
    /// The service prefix (default: the configuration's).
    pub prefix: Option<String>,
    /// The model planned on.
    pub model: ModelKind,
    /// Stop after this many seconds (none: until the link closes or a signal).
    pub duration_s: Option<f64>,
    /// iLQR iterations per plan (≥ 1).
    pub iterations: usize,
}

/// One line of `mpc.jsonl`: one plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanLine {
    /// The controller's episode id.
    pub episode: u64,
    /// The episode's policy.
    pub policy_id: u64,
    /// The step whose state came in (`s`).
    pub step: u32,
    /// The plan's first step (`s + 1`).
    pub start_step: u32,
    /// The plan's id.
    pub plan_id: u64,
    /// From the step message's arrival to the plan's publication [ms, wall].
    pub latency_ms: f64,
    /// iLQR iterations.
    pub iterations: usize,
    /// The planner's cost of steps `s + 1 … T − 1` along the plan, under the model (the run's
    /// cost, plus the speed penalty of [`SPEED_PENALTY_WEIGHT`] where the plan breaks the
    /// task's `velocity_limits`).
    pub predicted_cost: f64,
    /// How the solve ended (`converged`, `max_iterations`, …).
    pub status: String,
    /// The model of each planned transition `s + 1 … T − 2`, one letter each: `s` the step's fit,
    /// `g` the GMM conditioned at (x, u), `t` the true model.
    pub models: String,
    /// Feedback entries clipped to the executor's bound.
    pub clipped_gains: usize,
}

/// What `learner mpc` did, written to `mpc_summary.json` at exit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MpcSummary {
    /// The model planned on.
    pub model: ModelKind,
    /// Plans published.
    pub plans: usize,
    /// Step messages of planned episodes not planned for (a newer one had arrived).
    pub steps_skipped: usize,
    /// Step messages refused (another token, dimensions, no model file).
    pub steps_refused: usize,
    /// Median plan latency [ms] (none without plans).
    pub latency_ms_median: Option<f64>,
    /// 99th percentile of the plan latency [ms].
    pub latency_ms_p99: Option<f64>,
    /// Largest plan latency [ms].
    pub latency_ms_max: Option<f64>,
    /// Mean iLQR iterations per plan.
    pub iterations_mean: Option<f64>,
    /// Why it stopped.
    pub stopped: String,
}

/// The `q`-quantile (0…1) of `v` by the nearest rank (NaN when empty).
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let rank = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len());
    s[rank - 1]
}

/// Median and p99 of the plan latencies in a run directory's `mpc.jsonl` (none when there is no
/// file or no plan): the figures a run's summary reports.
pub fn latency_figures(run_dir: &Path) -> Result<Option<(f64, f64)>, RunDirError> {
    let path = run_dir.join("mpc.jsonl");
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|source| RunDirError::Io {
        path: path.clone(),
        source,
    })?;
    let mut lat = Vec::new();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    for (i, l) in lines.iter().enumerate() {
        match serde_json::from_str::<PlanLine>(l) {
            Ok(p) => lat.push(p.latency_ms),
            // A torn last line (killed mid-write).
            Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => {}
            Err(e) => {
                return Err(RunDirError::Corrupt {
                    path,
                    reason: format!("line {}: {e}", i + 1),
                });
            }
        }
    }
    Ok((!lat.is_empty()).then(|| (quantile(&lat, 0.5), quantile(&lat, 0.99))))
}

/// The plan latencies (state in → plan published) of the episodes `episode_ids`, from the
/// MPC process's `mpc.jsonl` (one line per plan: `episode` or `episode_id`, `latency_ms`)
/// [ms]; none when the file is missing. Lines that do not parse are skipped.
pub fn latencies(run_dir: &Path, episode_ids: &[u64]) -> Vec<f64> {
    let Ok(text) = std::fs::read_to_string(run_dir.join("mpc.jsonl")) else {
        return Vec::new();
    };
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| {
            let e = v.get("episode").or_else(|| v.get("episode_id"));
            e.and_then(serde_json::Value::as_u64)
                .is_some_and(|e| episode_ids.contains(&e))
        })
        .filter_map(|v| v.get("latency_ms").and_then(serde_json::Value::as_f64))
        .collect()
}

/// Line-search steps of a plan: four (1 … 1/8), not iLQR's ten — a plan is due every policy
/// step, and an iteration whose step does not pass by 1/8 leaves the warm start (a valid plan)
/// in place.
pub const PLAN_ALPHAS: [f64; 4] = [1.0, 0.5, 0.25, 0.125];

/// The planner's cost: the run's `cost`, with the speed penalty of [`SPEED_PENALTY_WEIGHT`] when
/// the task has `velocity_limits` (and joint velocities in its state).
pub fn planning_cost<'a>(
    cfg: &RunConfig,
    cost: &'a dyn Cost,
) -> Penalized<'a, Option<SpeedPenalty>> {
    let t = &cfg.task;
    let penalty = match (
        &t.velocity_limits,
        t.block_start(StateBlock::JointVelocities),
    ) {
        (Some(limits), Some(qd_at)) => Some(SpeedPenalty {
            qd_at,
            limits: limits.clone(),
            positions: None,
            weight: SPEED_PENALTY_WEIGHT,
        }),
        _ => None,
    };
    Penalized {
        inner: cost,
        penalty,
    }
}

/// The iLQR settings of a plan: the task's torque limits, `iterations` per plan, the line
/// search of [`PLAN_ALPHAS`].
pub fn plan_settings(cfg: &RunConfig, iterations: usize) -> PlanSettings {
    let mut s = IlqrSettings::builder().max_iterations(iterations).build();
    s.alphas = PLAN_ALPHAS.to_vec();
    if let Some(l) = &cfg.task.action_limits {
        s.action_limits = Some(ActionLimits::symmetric(&DVector::from_column_slice(l)));
    }
    s
}

/// A policy's model file and the model built from it.
struct PolicyModel {
    file: MpcModelFile,
    learned: Option<LearnedModel>,
    /// The trust region of the learned model's data (none on the true model or with zero
    /// weights).
    trust: Option<DataTrust>,
}

/// The episode being planned.
struct EpisodePlan {
    episode: u64,
    plan: Plan,
}

/// The planner's state between steps.
struct State {
    cfg: RunConfig,
    run_dir: PathBuf,
    kind: ModelKind,
    settings: PlanSettings,
    max_feedback: f64,
    truth: Option<PlantDynamics>,
    models: HashMap<u64, PolicyModel>,
    missing: HashMap<u64, String>,
    costs: HashMap<u32, Box<dyn Cost>>,
    last: Option<EpisodePlan>,
    latencies: Vec<f64>,
    iterations_sum: usize,
    refused: usize,
    warned_token: bool,
}

/// Plans `t0 …` on `model`.
fn plan_on<M: StepModel>(
    model: &M,
    cost: &dyn Cost,
    horizon: usize,
    settings: &PlanSettings,
    t0: usize,
    x: &DVector<f64>,
    warm: WarmStart<'_>,
) -> anyhow::Result<Plan> {
    let mut planner = Planner::new(model, cost, horizon, settings.clone())?;
    Ok(planner.plan(t0, x, warm)?)
}

impl State {
    fn new(
        cfg: RunConfig,
        run_dir: PathBuf,
        kind: ModelKind,
        iterations: usize,
    ) -> anyhow::Result<Self> {
        let truth = match kind {
            ModelKind::True => Some(plant_dynamics(&cfg, None).map_err(|e| {
                UsageError(format!(
                    "--model true needs the simulator's model of plant {:?}: {e}",
                    cfg.task.plant
                ))
            })?),
            ModelKind::Learned => None,
        };
        if let Some(t) = &truth
            && (t.nx() != cfg.task.dx() || t.nu() != cfg.task.du())
        {
            return Err(UsageError(format!(
                "--model true: the plant's model has dX = {}, dU = {}, the task {}, {}",
                t.nx(),
                t.nu(),
                cfg.task.dx(),
                cfg.task.du()
            ))
            .into());
        }
        Ok(Self {
            settings: plan_settings(&cfg, iterations),
            max_feedback: cfg.algorithm.max_feedback.unwrap_or(f64::INFINITY),
            cfg,
            run_dir,
            kind,
            truth,
            models: HashMap::new(),
            missing: HashMap::new(),
            costs: HashMap::new(),
            last: None,
            latencies: Vec::new(),
            iterations_sum: 0,
            refused: 0,
            warned_token: false,
        })
    }

    /// Loads (once) the model of `policy_id`; `false` (warned once) when there is none.
    fn load(&mut self, policy_id: u64) -> bool {
        if self.models.contains_key(&policy_id) {
            return true;
        }
        let path = model_path(&self.run_dir, policy_id);
        let loaded = read_model(&path)
            .map_err(|e| e.to_string())
            .and_then(|file| {
                let t = &self.cfg.task;
                if (file.model.dx, file.model.du, file.model.horizon) != (t.dx(), t.du(), t.horizon)
                {
                    return Err(format!(
                        "{}: dX = {}, dU = {}, T = {}, the task has {}, {}, {}",
                        path.display(),
                        file.model.dx,
                        file.model.du,
                        file.model.horizon,
                        t.dx(),
                        t.du(),
                        t.horizon
                    ));
                }
                let (learned, trust) = match self.kind {
                    ModelKind::Learned => {
                        let settings = ModelSettings::default();
                        let weights = self.cfg.mpc.trust_weights();
                        let trust = (!weights.is_zero())
                            .then(|| {
                                DataTrust::new(
                                    &file.model,
                                    &file.base_steps(),
                                    weights,
                                    settings.regularization,
                                )
                            })
                            .transpose()
                            .map_err(|e| format!("{}: {e}", path.display()))?;
                        let learned = LearnedModel::new(&file.model, settings)
                            .map_err(|e| format!("{}: {e}", path.display()))?;
                        (Some(learned), trust)
                    }
                    ModelKind::True => (None, None),
                };
                Ok(PolicyModel {
                    file,
                    learned,
                    trust,
                })
            });
        match loaded {
            Ok(m) => {
                self.models.insert(policy_id, m);
                true
            }
            Err(e) => {
                if self.missing.insert(policy_id, e.clone()).is_none() {
                    warn!("no plans for policy {policy_id}: {e}");
                }
                false
            }
        }
    }

    fn cost(&mut self, condition: u32) -> Result<(), String> {
        if !self.costs.contains_key(&condition) {
            let c = crate::run::build_cost(&self.cfg, condition as usize, None)
                .map_err(|e| format!("condition {condition}: {e}"))?;
            self.costs.insert(condition, c);
        }
        Ok(())
    }

    /// Whether a step message asks for a plan this planner can make.
    fn accepts(&mut self, s: &StepMsg) -> bool {
        if s.planned == 0 {
            return false;
        }
        let t = &self.cfg.task;
        if s.token != self.cfg.run.token {
            if !self.warned_token {
                warn!(
                    "step messages with token {} (the run's is {}): ignored",
                    s.token, self.cfg.run.token
                );
                self.warned_token = true;
            }
            self.refused += 1;
            return false;
        }
        if (s.dx as usize, s.du as usize, s.horizon as usize) != (t.dx(), t.du(), t.horizon) {
            warn!(
                "step {} of episode {}: dX = {}, dU = {}, T = {}, the task has {}, {}, {}",
                s.step,
                s.episode_id,
                s.dx,
                s.du,
                s.horizon,
                t.dx(),
                t.du(),
                t.horizon
            );
            self.refused += 1;
            return false;
        }
        if s.step as usize + 1 >= t.horizon {
            return false;
        }
        if !self.load(s.policy_id) {
            self.refused += 1;
            return false;
        }
        if let Err(e) = self.cost(s.condition) {
            warn!("no plans for {e}");
            self.refused += 1;
            return false;
        }
        true
    }

    /// The plan for the steps after `s`, from the predicted `x_{s+1}`.
    fn plan(&mut self, s: &StepMsg) -> anyhow::Result<Plan> {
        let t_len = self.cfg.task.horizon;
        let (dx, du) = (self.cfg.task.dx(), self.cfg.task.du());
        let step = s.step as usize;
        let x = DVector::from_column_slice(&s.x[..dx]);
        let u = DVector::from_column_slice(&s.u[..du]);
        let pm = &self.models[&s.policy_id];
        let planning = planning_cost(&self.cfg, self.costs[&s.condition].as_ref());
        // With the trust region of the learned model's data (none on the true model).
        let trusted;
        let cost: &dyn Cost = match &pm.trust {
            Some(trust) => {
                trusted = Penalized {
                    inner: &planning,
                    penalty: trust,
                };
                &trusted
            }
            None => &planning,
        };
        let mut x1 = DVector::zeros(dx);
        let previous = self
            .last
            .as_ref()
            .filter(|e| e.episode == s.episode_id)
            .map(|e| &e.plan);
        let nominal: Vec<DVector<f64>> = pm.file.nominal_u[step + 1..]
            .iter()
            .map(|v| DVector::from_column_slice(v))
            .collect();
        let warm = match previous {
            Some(p) => WarmStart::Plan(p),
            None => WarmStart::Controls(&nominal),
        };
        let plan = match (&pm.learned, &self.truth) {
            (Some(m), _) => {
                let mut w = m.work();
                m.predict(&mut w, step, &x, &u, &mut x1);
                plan_on(m, cost, t_len, &self.settings, step + 1, &x1, warm)?
            }
            (None, Some(truth)) => {
                let mut d = truth.create_data();
                truth.calc(&mut d, &x, &u, &mut x1);
                let m = TrueModel(truth);
                plan_on(&m, cost, t_len, &self.settings, step + 1, &x1, warm)?
            }
            (None, None) => anyhow::bail!("no model to plan on"),
        };
        Ok(plan)
    }
}

/// Runs the planner until `stop()`, the duration, or the controller leaving (see the module doc).
pub fn run(opts: &MpcOptions, stop: &dyn Fn() -> bool) -> anyhow::Result<MpcSummary> {
    if opts.iterations == 0 {
        return Err(UsageError("--iterations must be at least 1".into()).into());
    }
    if let Some(d) = opts.duration_s
        && !(d.is_finite() && d > 0.0)
    {
        return Err(UsageError(format!(
            "--duration {d}: must be a positive number of seconds"
        ))
        .into());
    }
    if !opts.run_dir.is_dir() {
        return Err(UsageError(format!(
            "--run-dir {}: not a directory",
            opts.run_dir.display()
        ))
        .into());
    }
    let cfg = match &opts.config {
        Some(p) => RunConfig::load(p)?.0,
        None => {
            let p = opts.run_dir.join("config.toml");
            if !p.exists() {
                return Err(UsageError(format!(
                    "{}: no configuration (pass --config FILE)",
                    p.display()
                ))
                .into());
            }
            RunConfig::load(&p)?.0
        }
    };
    let prefix = opts
        .prefix
        .clone()
        .unwrap_or_else(|| cfg.run.prefix.clone());
    let mut state = State::new(cfg, opts.run_dir.clone(), opts.model, opts.iterations)?;
    let link = Link::open(&prefix, "mpc").context("opening the links")?;
    let steps = link.subscriber_on::<StepMsg>(Topic::Step)?;
    let plans = link.publisher_on::<PolicyMsg>(Topic::Plan)?;
    let jsonl_path = opts.run_dir.join("mpc.jsonl");
    let mut jsonl = std::io::BufWriter::new(
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&jsonl_path)
            .with_context(|| format!("opening {}", jsonl_path.display()))?,
    );
    info!(
        "planning on the {} model, {} iteration(s) per plan, prefix {prefix}",
        opts.model.as_str(),
        opts.iterations
    );
    let start = Instant::now();
    let mut skipped = 0usize;
    let mut seen_controller = false;
    let stopped;
    loop {
        if stop() {
            stopped = "signal".to_string();
            break;
        }
        if opts
            .duration_s
            .is_some_and(|d| start.elapsed().as_secs_f64() >= d)
        {
            stopped = "duration".to_string();
            break;
        }
        let mut newest: Option<(StepMsg, u64)> = None;
        while let Some(s) = steps.receive()? {
            let s = *s;
            if !state.accepts(&s) {
                continue;
            }
            if newest.is_some() {
                skipped += 1;
            }
            newest = Some((s, monotonic_ns()));
        }
        let publishers = steps.publishers();
        seen_controller |= publishers > 0;
        let Some((s, arrived_ns)) = newest else {
            if seen_controller && publishers == 0 {
                stopped = "the controller left".to_string();
                break;
            }
            std::thread::sleep(Duration::from_micros(200));
            continue;
        };
        let plan = match state.plan(&s) {
            Ok(p) => p,
            Err(e) => {
                warn!(
                    "step {} of episode {}: no plan: {e:#}",
                    s.step, s.episode_id
                );
                state.refused += 1;
                continue;
            }
        };
        let t = &state.cfg.task;
        let header = PolicyHeader {
            token: state.cfg.run.token,
            policy_id: s.episode_id * 1024 + u64::from(s.step) + 1,
            condition: s.condition,
            horizon: t.horizon as u32,
            dx: t.dx() as u32,
            du: t.du() as u32,
            dt: t.dt,
        };
        let noise = &state.models[&s.policy_id].file.noise_chol;
        let mut written = Ok(0);
        plans.send_with(|p| {
            written = write_plan(&plan, noise, header, s.episode_id, state.max_feedback, p);
            p.created_ns = monotonic_ns();
        })?;
        let latency_ms = (monotonic_ns() - arrived_ns) as f64 * 1e-6;
        let clipped = written.map_err(|e| anyhow::anyhow!("plan message: {e}"))?;
        state.latencies.push(latency_ms);
        state.iterations_sum += plan.iterations;
        let line = PlanLine {
            episode: s.episode_id,
            policy_id: s.policy_id,
            step: s.step,
            start_step: plan.t0 as u32,
            plan_id: header.policy_id,
            latency_ms,
            iterations: plan.iterations,
            predicted_cost: plan.cost,
            status: format!("{:?}", plan.status).to_lowercase(),
            models: plan.models.iter().map(|m| m.letter()).collect(),
            clipped_gains: clipped,
        };
        serde_json::to_writer(&mut jsonl, &line)?;
        jsonl.write_all(b"\n")?;
        jsonl.flush()?;
        state.last = Some(EpisodePlan {
            episode: s.episode_id,
            plan,
        });
    }
    let n = state.latencies.len();
    let summary = MpcSummary {
        model: opts.model,
        plans: n,
        steps_skipped: skipped,
        steps_refused: state.refused,
        latency_ms_median: (n > 0).then(|| quantile(&state.latencies, 0.5)),
        latency_ms_p99: (n > 0).then(|| quantile(&state.latencies, 0.99)),
        latency_ms_max: (n > 0).then(|| state.latencies.iter().copied().fold(0.0, f64::max)),
        iterations_mean: (n > 0).then(|| state.iterations_sum as f64 / n as f64),
        stopped,
    };
    let text = serde_json::to_string_pretty(&summary)?;
    crate::rundir::write_atomic(&opts.run_dir.join("mpc_summary.json"), text.as_bytes())?;
    info!(
        "{} plans, latency median {:.3} ms, p99 {:.3} ms ({}); {} steps skipped, {} refused",
        n,
        summary.latency_ms_median.unwrap_or(f64::NAN),
        summary.latency_ms_p99.unwrap_or(f64::NAN),
        summary.stopped,
        skipped,
        state.refused
    );
    Ok(summary)
}

/// A running `learner mpc` process; SIGTERM (then SIGKILL after 5 s) when dropped.
#[derive(Debug)]
pub struct PlannerChild {
    child: Child,
    log: PathBuf,
}

impl PlannerChild {
    /// The process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Its log (stdout and stderr): `<run_dir>/mpc.log`.
    pub fn log(&self) -> &Path {
        &self.log
    }

    /// How it exited, if it did.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// SIGTERM, then SIGKILL after 5 s; how it exited.
    pub fn stop(&mut self) -> Option<ExitStatus> {
        if let Some(s) = self.exited() {
            return Some(s);
        }
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: kill(2) on our own child, not yet reaped.
        unsafe { libc::kill(pid, libc::SIGTERM) };
        for _ in 0..500 {
            if let Some(s) = self.exited() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        warn!("learner mpc did not stop on SIGTERM; killing it");
        let _ = self.child.kill();
        self.child.wait().ok()
    }
}

impl Drop for PlannerChild {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Starts `learner mpc` (this executable) for `run_dir` on `prefix` with `model`, its output in
/// `<run_dir>/mpc.log`; the guard stops it when dropped. `learner run` / `demo` call it for the
/// algorithms that plan every step.
pub fn spawn_planner(
    run_dir: &Path,
    prefix: &str,
    model: ModelKind,
) -> anyhow::Result<PlannerChild> {
    let exe = std::env::current_exe().context("finding the learner executable")?;
    spawn_planner_with(&exe, run_dir, prefix, model, &[])
}

/// [`spawn_planner`] with the learner executable `exe` and `extra` arguments (for example
/// `--config FILE`, `--iterations N`).
pub fn spawn_planner_with(
    exe: &Path,
    run_dir: &Path,
    prefix: &str,
    model: ModelKind,
    extra: &[String],
) -> anyhow::Result<PlannerChild> {
    let log = run_dir.join("mpc.log");
    let out = std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
    let err = out.try_clone()?;
    let child = Command::new(exe)
        .arg("mpc")
        .arg("--run-dir")
        .arg(run_dir)
        .args(["--prefix", prefix, "--model", model.as_str()])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .with_context(|| format!("starting {} mpc", exe.display()))?;
    Ok(PlannerChild { child, log })
}

/// One simulated episode: its states and actions, `T` of each.
pub type SimulatedEpisode = (Vec<DVector<f64>>, Vec<DVector<f64>>);

/// `n` episodes of `controller` (`u_t = K_t x_t + k_t + noise_scale · R_tᵀ ε_t`, clamped into
/// `limits`) from `x0` on the simulator's model: `(x, u)` per episode, `T` of each (`T` = the
/// controller's horizon). Data for a learned model without the links (the planner's benchmark
/// and tests).
pub fn simulate_episodes(
    dynamics: &PlantDynamics,
    x0: &DVector<f64>,
    controller: &LinearGaussianController,
    limits: Option<&[f64]>,
    noise_scale: f64,
    n: usize,
    seed: u64,
) -> Vec<SimulatedEpisode> {
    let mut rng = Rng::new(seed);
    let mut data = dynamics.create_data();
    let nu = dynamics.nu();
    let t_len = controller.horizon();
    (0..n)
        .map(|_| {
            let (mut xs, mut us) = (Vec::with_capacity(t_len), Vec::with_capacity(t_len));
            let mut x = x0.clone();
            for t in 0..t_len {
                let eps = DVector::from_fn(nu, |_, _| rng.normal());
                let mut u = &controller.feedback[t] * &x + &controller.feedforward[t];
                u += controller.chol_pol_covar[t].transpose() * eps * noise_scale;
                if let Some(l) = limits {
                    for i in 0..nu {
                        u[i] = u[i].clamp(-l[i], l[i]);
                    }
                }
                let mut next = DVector::zeros(x.len());
                dynamics.calc(&mut data, &x, &u, &mut next);
                xs.push(std::mem::replace(&mut x, next));
                us.push(u);
            }
            (xs, us)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baseline::jaco_reach_problem;
    use learner_core::traj_opt::ilqr::IlqrStatus;

    #[test]
    fn the_latencies_of_the_asked_episodes_are_read_from_mpc_jsonl() {
        let d = tempfile::tempdir().unwrap();
        assert!(latencies(d.path(), &[1]).is_empty());
        std::fs::write(
            d.path().join("mpc.jsonl"),
            "{\"episode\":3,\"latency_ms\":1.5}\n{\"episode\":4,\"latency_ms\":2.5}\nnot json\n{\"episode_id\":3,\"latency_ms\":0.5}\n",
        )
        .unwrap();
        assert_eq!(latencies(d.path(), &[3]), vec![1.5, 0.5]);
    }

    #[test]
    fn quantiles_are_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), 50.0);
        assert_eq!(quantile(&v, 0.99), 99.0);
        assert_eq!(quantile(&[3.0], 0.99), 3.0);
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn latency_figures_come_from_mpc_jsonl_and_a_torn_line_is_ignored() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(latency_figures(dir.path()).unwrap(), None);
        let line = |ms: f64| PlanLine {
            episode: 1,
            policy_id: 2,
            step: 3,
            start_step: 4,
            plan_id: 1028,
            latency_ms: ms,
            iterations: 2,
            predicted_cost: -1.0,
            status: "max_iterations".into(),
            models: "ssg".into(),
            clipped_gains: 0,
        };
        let mut text = String::new();
        for ms in [1.0, 3.0, 2.0] {
            text.push_str(&serde_json::to_string(&line(ms)).unwrap());
            text.push('\n');
        }
        text.push_str("{\"episode\":1,\"pol");
        std::fs::write(dir.path().join("mpc.jsonl"), &text).unwrap();
        assert_eq!(latency_figures(dir.path()).unwrap(), Some((2.0, 3.0)));
        std::fs::write(dir.path().join("mpc.jsonl"), "garbage\n{}\n").unwrap();
        let e = latency_figures(dir.path()).unwrap_err().to_string();
        assert!(e.contains("mpc.jsonl") && e.contains("line 1"), "{e}");
    }

    /// The run's cost evaluated from a knot on (what the planner asks of it) equals the full
    /// evaluation there: every term of the Jaco 2 reach's cost (action, end effector with its
    /// ramp, joint velocities).
    #[test]
    fn the_runs_cost_from_a_knot_on_is_the_full_cost_there() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/learn_jaco2.toml");
        let (cfg, _) = RunConfig::load(&path).unwrap();
        let cost = crate::run::build_cost(&cfg, 0, None).unwrap();
        let (t_n, dx, du) = (cfg.task.horizon, cfg.task.dx(), cfg.task.du());
        let mut rng = Rng::new(3);
        let x: Vec<DVector<f64>> = (0..t_n)
            .map(|_| {
                DVector::from_fn(
                    dx,
                    |i, _| if i < 6 { 2.0 } else { 0.0 } + 0.3 * rng.normal(),
                )
            })
            .collect();
        let u: Vec<DVector<f64>> = (0..t_n - 1)
            .map(|_| DVector::from_fn(du, |_, _| rng.normal()))
            .collect();
        let full = cost.eval(&x, &u);
        let mut part = cost.create_data(t_n, dx, du);
        for first in [0, 37, t_n - 1] {
            cost.calc_diff_from(&mut part, &x, &u, first);
            for t in first..t_n {
                assert_eq!(part.l[t], full.l[t], "knot {t} from {first}");
                assert_eq!(part.lx[t], full.lx[t]);
                assert_eq!(part.lxx[t], full.lxx[t]);
                assert_eq!(part.lu[t], full.lu[t]);
                assert_eq!(part.luu[t], full.luu[t]);
                assert_eq!(part.lux[t], full.lux[t]);
            }
        }
    }

    /// The planner on the true Jaco 2 model (the simulator's, analytic derivatives): pushed
    /// mid-reach, re-planning from the measured state costs less than running on the gains of
    /// the plan made before the push.
    #[test]
    fn replanning_after_a_push_on_the_true_jaco_model_beats_the_old_plans_gains() {
        let (dynamics, cost, x0, limits) = jaco_reach_problem(0.01).unwrap();
        let t_len = 60;
        let truth = TrueModel(&dynamics);
        let settings = IlqrSettings::builder()
            .max_iterations(60)
            .action_limits(limits.clone())
            .build();
        let mut planner = Planner::new(&truth, &cost, t_len, settings).unwrap();
        let before = planner.plan(0, &x0, WarmStart::Controls(&[])).unwrap();
        assert!(before.iterations > 1);
        // A push at step 20: the shoulder and elbow get 0.4 rad/s more.
        let t0 = 20;
        let mut pushed = before.x_at(t0).unwrap().clone();
        pushed[7] += 0.4;
        pushed[8] -= 0.4;
        // (a) the old plan's gains from the pushed state, on the true model.
        let run = |plan: &Plan| -> f64 {
            let mut data = dynamics.create_data();
            let mut xs = vec![pushed.clone()];
            let mut us = Vec::new();
            for t in t0..t_len - 1 {
                let x = &xs[t - t0];
                let mut u =
                    plan.u_at(t).unwrap() + plan.k_at(t).unwrap() * (x - plan.x_at(t).unwrap());
                for i in 0..6 {
                    u[i] = u[i].clamp(limits.lo[i], limits.hi[i]);
                }
                let mut next = DVector::zeros(12);
                dynamics.calc(&mut data, x, &u, &mut next);
                xs.push(next);
                us.push(u);
            }
            // The tail's cost, as the planner counts it (the knots before t0 are padding).
            let mut full_x = vec![pushed.clone(); t0];
            full_x.extend(xs);
            let mut full_u = vec![DVector::zeros(6); t0];
            full_u.extend(us);
            cost.eval(&full_x, &full_u).l[t0..].iter().sum()
        };
        let old_gains = run(&before);
        // (b) a re-plan from the pushed state, warm-started from the old plan, 3 iterations.
        let mut replanned = planner
            .plan_with_budget(t0, &pushed, WarmStart::Plan(&before), 3)
            .unwrap();
        assert_eq!(replanned.t0, t0);
        assert!(
            replanned
                .models
                .iter()
                .all(|m| *m == learner_core::mpc::ModelUsed::True)
        );
        let new_gains = run(&replanned);
        assert!(
            new_gains < old_gains,
            "re-planned {new_gains} vs the old plan's gains {old_gains}"
        );
        // The plan's own prediction is the true model's rollout of it.
        assert!((replanned.cost - new_gains).abs() < 1e-6 * new_gains.abs().max(1.0));
        // Converged from the pushed state it is better still (or equal).
        replanned = planner
            .plan_with_budget(t0, &pushed, WarmStart::Plan(&replanned), 40)
            .unwrap();
        assert!(matches!(
            replanned.status,
            IlqrStatus::Converged | IlqrStatus::MaxIterations
        ));
        assert!(run(&replanned) <= new_gains + 1e-9);
    }
}
