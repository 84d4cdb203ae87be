//! The run directory: everything a learning run stores, so it can be inspected, reported and
//! resumed.
//!
//! ```text
//! DIR/config.toml        the configuration used (copied at the start; resume checks it)
//! DIR/episodes.dat       the append-only dataset of episode records (see `dataset`)
//! DIR/policies/itNNN_cC.policy   the policy run in iteration NNN for condition C (postcard)
//! DIR/policies/itNNN_cC.refusedP.policy   policy P of that iteration, refused by controller-rt
//! DIR/metrics.jsonl      one line per iteration and condition: what the seed fixes
//! DIR/timings.jsonl      one line per iteration and condition: the measured times
//! DIR/checkpoint.json    the last complete iteration (written atomically, by rename)
//! DIR/summary.json       written at the end
//! DIR/report.md, *.png   written by `learner report`
//! ```
//!
//! Every write that matters is made atomic (write a temporary file, fsync, rename), so a crash
//! leaves either the old or the new file, never half of one.
//!
//! What a seed fixes is kept apart from what is measured: in simulated time (lockstep) two runs
//! with one seed write the same `episodes.dat`, `policies/`, `metrics.jsonl` and
//! `checkpoint.json`, byte for byte, and the same `summary.json` but for its
//! [`MEASURED_SUMMARY_KEYS`]; the measured times (CPU and wall time of the learner's stages) go
//! to `timings.jsonl` (the report, controller-rt's summary and the two programs' logs of a
//! `learner demo` are measured too; `learner::compare` compares none of them).

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use learner_core::dynamics::PriorState;
use learner_core::gps::{ControllerState, StepEstimates};
use shared_types::encode::{decode_policy, encode_policy, policy_encoded_max};
use shared_types::{PolicyMsg, Zeroed};

/// Run-directory failures.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// An I/O error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file has bad contents.
    #[error("{path}: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A file of another format version than this learner reads (it is left as it is).
    #[error(
        "{path}: format version {found}, this learner reads version {reads}; resume it with the \
         learner that wrote it, or start a new run directory"
    )]
    Version {
        /// The file.
        path: PathBuf,
        /// Its version (1 for a file without one: those written before versions were).
        found: u64,
        /// The version this learner reads and writes.
        reads: u64,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RunDirError + '_ {
    move |source| RunDirError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The value of a metric missing from an older file.
fn nan() -> f64 {
    f64::NAN
}

/// A metric that does not apply (a joint error without a target pose) is NaN, which JSON writes as
/// `null`: read `null` back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// One line of `metrics.jsonl`: one iteration of one condition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    /// Iteration (0-based).
    pub iteration: usize,
    /// Condition.
    pub condition: usize,
    /// Mean over the iteration's episodes of the summed true cost.
    pub mean_cost: f64,
    /// Mean final end-effector distance to the target [m] (point mass: to its target).
    #[serde(deserialize_with = "nan_if_null")]
    pub final_ee_distance: f64,
    /// Mean final joint error (2-norm) [rad].
    #[serde(deserialize_with = "nan_if_null")]
    pub final_joint_error: f64,
    /// KL divergence of the new controller from the old (GPS; `null` for the model-based
    /// algorithms, which have no trust region).
    #[serde(deserialize_with = "nan_if_null")]
    pub kl: f64,
    /// The dual variable η of the update (GPS; `null` otherwise).
    #[serde(deserialize_with = "nan_if_null")]
    pub eta: f64,
    /// The step multiplier used (GPS; `null` otherwise).
    #[serde(deserialize_with = "nan_if_null")]
    pub step_mult: f64,
    /// Episodes fitted.
    pub episodes_used: usize,
    /// Episodes dropped (aborted, safety event, other policy id).
    pub episodes_dropped: usize,
    /// The Laplace estimate of the new controller's expected cost (GPS), or the cost of the
    /// next plan under the learned model (the model-based algorithms).
    #[serde(deserialize_with = "nan_if_null")]
    pub expected_cost: f64,
}

/// One line of `timings.jsonl`: the measured times of one iteration of one condition (kept out of
/// `metrics.jsonl`, which a seed fixes).
///
/// Run directories of before `timings.jsonl` had these keys in `metrics.jsonl`; they are read
/// from there ([`RunDir::read_timings`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationTimings {
    /// Iteration (0-based).
    pub iteration: usize,
    /// Condition.
    pub condition: usize,
    /// Time fitting dynamics (prior update + fit) [ms of the learner thread's CPU time].
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub fit_ms: f64,
    /// Time of the trajectory update [ms of the learner thread's CPU time].
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub update_ms: f64,
    /// Wall time of the iteration for this condition (episodes included) [s].
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub wall_s: f64,
}

/// The keys of `summary.json` whose values are measured times, not fixed by the seed: a
/// comparison of two runs of one seed skips exactly these.
pub const MEASURED_SUMMARY_KEYS: &[&str] = &[
    "wall_s_per_iteration",
    "learner_ms_per_iteration",
    "mpc_plan_latency_ms_median",
    "mpc_plan_latency_ms_p99",
];

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Iterations run.
    pub iterations: usize,
    /// Mean cost of the first iteration (mean over conditions).
    pub mean_cost_first: f64,
    /// Mean cost of the last iteration.
    pub mean_cost_last: f64,
    /// Final end-effector distance of the last iteration [m].
    #[serde(deserialize_with = "nan_if_null")]
    pub final_ee_distance: f64,
    /// Final joint error of the last iteration [rad].
    #[serde(deserialize_with = "nan_if_null")]
    pub final_joint_error: f64,
    /// Expected (Laplace) cost of the last controller.
    pub expected_cost_last: f64,
    /// Cost of a noise-free episode of the last policy on the plant.
    pub noise_free_cost_last: f64,
    /// Final end-effector distance of that noise-free episode [m].
    #[serde(deserialize_with = "nan_if_null")]
    pub noise_free_final_ee_distance: f64,
    /// Final joint error of that noise-free episode [rad] (absent in runs of before 2026-12-21).
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub noise_free_final_joint_error: f64,
    /// The known-model optimum (constrained iLQR on the simulator's model), if computed.
    pub known_model_optimal_cost: Option<f64>,
    /// Final end-effector distance of the optimum's trajectory [m], if computed (`null` also
    /// when the task has no end-effector target).
    #[serde(default)]
    pub known_model_optimal_final_ee_distance: Option<f64>,
    /// Final joint error of the optimum's trajectory [rad], if computed (`null` also when the
    /// task has no joint target).
    #[serde(default)]
    pub known_model_optimal_final_joint_error: Option<f64>,
    /// Policy steps whose command, as the policy asked for it before the controller's clamp,
    /// exceeded the command (torque or velocity) limit of at least one joint, summed over every
    /// episode record in the dataset (`EpisodeRecord::clamp_events`; the recorded `u` is the
    /// clamped command, so it never shows them). Not a count of commands that reached the plant
    /// beyond its limits: those are `plant_commands_clamped`.
    pub torque_limit_violations: u64,
    /// The plant's own count of commands it refused or clamped, as it flagged them on its states
    /// (`COMMAND_REJECTED`) during the episodes this learner process received (a resumed run
    /// counts from its resume); 0 unless the plant's limits are tighter than the controller's.
    #[serde(default)]
    pub plant_commands_clamped: u64,
    /// Episode records dropped because they did not carry the run's token.
    #[serde(default)]
    pub untrusted_records_dropped: u64,
    /// Status messages dropped because they did not carry the run's token.
    #[serde(default)]
    pub untrusted_statuses_dropped: u64,
    /// Policies sent again under a new id because the controller already had theirs (one
    /// published before a crash); not refused updates.
    #[serde(default)]
    pub policy_ids_retaken: u64,
    /// Requests sent again under a new id because the controller already had theirs.
    #[serde(default)]
    pub request_ids_retaken: u64,
    /// Wall time per iteration [s].
    pub wall_s_per_iteration: f64,
    /// The learner's own time (fit + update) per iteration [ms of its thread's CPU time].
    pub learner_ms_per_iteration: f64,
    /// The algorithm (`gps`, `mpc`, `mbrl-v0.5`, `mbrl-v1.0`; absent before 2026-12-25: `gps`).
    #[serde(default = "gps_name")]
    pub algorithm: String,
    /// The iteration at which a model-based run stopped learning because the executor aborted
    /// every episode of its plan (`null`: it ran every iteration).
    #[serde(default)]
    pub stopped_at_iteration: Option<usize>,
    /// Episodes in the dataset (every episode the controller ran for the run, the evaluation's
    /// included).
    #[serde(default)]
    pub episodes_total: u64,
    /// Transitions `(x_t, u_t, x_{t+1})` of the episodes learnt from.
    #[serde(default)]
    pub transitions_used: u64,
    /// The evaluation's episode (b): noise-free, undisturbed, re-planned by MPC on the learned
    /// model: its cost (`null` when not run: no `[disturbance]`).
    #[serde(default)]
    pub mpc_noise_free_cost: Option<f64>,
    /// Its final end-effector distance [m].
    #[serde(default)]
    pub mpc_noise_free_final_ee_distance: Option<f64>,
    /// The disturbance of episodes (c) and (d) (`none`, `impulse`, `payload`).
    #[serde(default)]
    pub disturbance: Option<String>,
    /// (c): noise-free, disturbed, the last policy alone: its final end-effector distance [m].
    #[serde(default)]
    pub disturbed_final_ee_distance: Option<f64>,
    /// (d): the same disturbance and seed, with MPC: its final end-effector distance [m].
    #[serde(default)]
    pub disturbed_mpc_final_ee_distance: Option<f64>,
    /// (c)'s cost.
    #[serde(default)]
    pub disturbed_cost: Option<f64>,
    /// (d)'s cost.
    #[serde(default)]
    pub disturbed_mpc_cost: Option<f64>,
    /// MPC's plan latency over episodes (b) and (d) (state in → plan published, the planner's
    /// `mpc.jsonl`), median [ms]. Measured.
    #[serde(default)]
    pub mpc_plan_latency_ms_median: Option<f64>,
    /// The same, 99th percentile [ms]. Measured.
    #[serde(default)]
    pub mpc_plan_latency_ms_p99: Option<f64>,
}

fn gps_name() -> String {
    "gps".into()
}

/// One episode of the evaluation after learning, a line of `evaluation.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluationEpisode {
    /// `a`: noise-free, undisturbed, the last policy alone; `b`: the same with MPC; `c`: disturbed
    /// alone; `d`: disturbed with MPC.
    pub label: String,
    /// The condition.
    pub condition: usize,
    /// Its request (with `episode_id`, its key in `episodes.dat`).
    pub request_id: u64,
    /// Its episode id.
    pub episode_id: u64,
    /// The policy that ran.
    pub policy_id: u64,
    /// Whether any step ran on an MPC plan.
    pub planned: bool,
    /// Plans that produced at least one action.
    pub plans_applied: u32,
    /// The disturbance it ran under (`none`, `impulse`, `payload`).
    pub disturbance: String,
    /// Whether it ran to the end without a safety event.
    pub clean: bool,
    /// Its cost.
    pub cost: f64,
    /// Its final end-effector distance [m] (`null` without an end-effector target).
    #[serde(deserialize_with = "nan_if_null")]
    pub final_ee_distance: f64,
    /// Its final joint error [rad] (`null` without a joint target).
    #[serde(deserialize_with = "nan_if_null")]
    pub final_joint_error: f64,
}

/// Per-condition state carried from one iteration to the next.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConditionState {
    /// Step multiplier.
    pub step_mult: f64,
    /// Dual variable η.
    pub eta: f64,
    /// File (under `policies/`) of the controller to run next (it gets its id when published).
    pub policy_file: String,
    /// The controller to run next and its operating point, exactly (always written; if absent,
    /// `policy_file` is read instead).
    #[serde(default)]
    pub controller: Option<ControllerState>,
    /// The step-size rule's inputs for the next iteration (absent when an estimate was not
    /// finite: the rule then skips an iteration).
    #[serde(default)]
    pub step_estimates: Option<StepEstimates>,
    /// The dynamics prior's mixture and generator (always written; if absent, a resume refits the
    /// prior on the buffered episodes).
    #[serde(default)]
    pub prior: Option<PriorState>,
}

/// `checkpoint.json`: the last complete iteration.
///
/// The file carries [`CHECKPOINT_FORMAT_VERSION`] beside these fields (`"format_version"`); a
/// file of another version is refused ([`RunDirError::Version`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Iterations completed (the next one to run).
    pub next_iteration: usize,
    /// Next policy id to assign.
    pub next_policy_id: u64,
    /// Next control request id.
    pub next_request_id: u64,
    /// `[request_id, episode_id]` of every episode used for learning so far, in order (so none is
    /// fitted twice, and the dynamics prior can be rebuilt on resume).
    pub episodes_used: Vec<[u64; 2]>,
    /// Per condition.
    pub conditions: Vec<ConditionState>,
}

/// The format version of `checkpoint.json` this learner writes, and the only one it resumes.
///
/// 1: the files without a `format_version` (before 2026-12-22). 2: the generators became the
/// workspace's one (`shared_types::rng`): the exploration and sensor noise of a seed changed, so a
/// version-1 run resumed now would not go on as it started.
pub const CHECKPOINT_FORMAT_VERSION: u64 = 2;

/// What `checkpoint.json` holds: the version, then the checkpoint's fields.
#[derive(Serialize)]
struct VersionedCheckpoint<'a> {
    format_version: u64,
    #[serde(flatten)]
    checkpoint: &'a Checkpoint,
}

/// The version of a `checkpoint.json`, read before anything else of it.
#[derive(Deserialize)]
struct CheckpointVersion {
    /// Absent in version 1.
    format_version: Option<u64>,
}

/// A run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RunDirError> {
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp).map_err(io(&tmp))?;
    f.write_all(bytes).map_err(io(&tmp))?;
    f.sync_all().map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// `v` as one JSON line, or an error naming `path`.
fn json_line<T: Serialize>(path: &Path, v: &T) -> Result<String, RunDirError> {
    serde_json::to_string(v).map_err(|e| RunDirError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("not written: {e}"),
    })
}

/// Appends `v` as one line to the JSON-lines file `path` (created if missing) and flushes it.
fn append_jsonl<T: Serialize>(path: &Path, v: &T) -> Result<(), RunDirError> {
    let line = json_line(path, v)?;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io(path))?;
    writeln!(f, "{line}").map_err(io(path))?;
    f.sync_data().map_err(io(path))
}

/// Replaces the JSON-lines file `path` with `items`, one a line (atomically).
fn write_jsonl<T: Serialize>(path: &Path, items: &[T]) -> Result<(), RunDirError> {
    let mut text = String::new();
    for v in items {
        text.push_str(&json_line(path, v)?);
        text.push('\n');
    }
    write_atomic(path, text.as_bytes())
}

/// Every line of the JSON-lines file `path` (none if it is missing); a torn last line (a crash
/// mid-write) is ignored, any other bad line is an error naming the file and the line.
fn read_jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>, RunDirError> {
    if !path.exists() {
        return Ok(vec![]);
    }
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let mut out = Vec::with_capacity(lines.len());
    for (i, l) in lines.iter().enumerate() {
        match serde_json::from_str(l) {
            Ok(m) => out.push(m),
            Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => break,
            Err(e) => {
                return Err(RunDirError::Corrupt {
                    path: path.to_path_buf(),
                    reason: format!("line {}: {e}", i + 1),
                });
            }
        }
    }
    Ok(out)
}

impl RunDir {
    /// Creates (or opens) a run directory.
    pub fn create(root: &Path) -> Result<Self, RunDirError> {
        std::fs::create_dir_all(root.join("policies")).map_err(io(root))?;
        Ok(Self {
            root: root.to_path_buf(),
        })
    }

    /// The directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// A file in it.
    pub fn path(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// Stores the configuration used.
    pub fn write_config(&self, text: &str) -> Result<(), RunDirError> {
        write_atomic(&self.path("config.toml"), text.as_bytes())
    }

    /// The stored configuration, if any.
    pub fn read_config(&self) -> Result<Option<String>, RunDirError> {
        let p = self.path("config.toml");
        if !p.exists() {
            return Ok(None);
        }
        std::fs::read_to_string(&p).map(Some).map_err(io(&p))
    }

    /// Appends one metrics line (and flushes it).
    pub fn append_metrics(&self, m: &IterationMetrics) -> Result<(), RunDirError> {
        append_jsonl(&self.path("metrics.jsonl"), m)
    }

    /// Every metrics line; a torn last line (a crash mid-write) is ignored.
    pub fn read_metrics(&self) -> Result<Vec<IterationMetrics>, RunDirError> {
        read_jsonl(&self.path("metrics.jsonl"))
    }

    /// Appends one line of measured times (and flushes it).
    pub fn append_timings(&self, t: &IterationTimings) -> Result<(), RunDirError> {
        append_jsonl(&self.path("timings.jsonl"), t)
    }

    /// Every line of measured times; a torn last line is ignored. A run directory of before
    /// `timings.jsonl` has them in `metrics.jsonl`: read from there (NaN where a line has none).
    pub fn read_timings(&self) -> Result<Vec<IterationTimings>, RunDirError> {
        let p = self.path("timings.jsonl");
        if p.exists() {
            read_jsonl(&p)
        } else {
            read_jsonl(&self.path("metrics.jsonl"))
        }
    }

    /// Keeps only the metrics and times of iterations before `next_iteration` (on resume: an
    /// iteration that did not complete is run again and must not be counted twice). The times of
    /// a run directory of before `timings.jsonl` move there.
    pub fn truncate_metrics(&self, next_iteration: usize) -> Result<(), RunDirError> {
        let timings: Vec<IterationTimings> = self
            .read_timings()?
            .into_iter()
            .filter(|t| t.iteration < next_iteration)
            .collect();
        write_jsonl(&self.path("timings.jsonl"), &timings)?;
        let metrics: Vec<IterationMetrics> = self
            .read_metrics()?
            .into_iter()
            .filter(|m| m.iteration < next_iteration)
            .collect();
        write_jsonl(&self.path("metrics.jsonl"), &metrics)
    }

    /// The policy file name of an iteration and condition.
    pub fn policy_name(iteration: usize, condition: usize) -> String {
        format!("it{iteration:03}_c{condition}.policy")
    }

    /// The name a refused policy is kept under: `itNNN_cC.policy` becomes
    /// `itNNN_cC.refusedP.policy`, `P` its policy id.
    pub fn refused_policy_name(name: &str, policy_id: u64) -> String {
        let stem = name.strip_suffix(".policy").unwrap_or(name);
        format!("{stem}.refused{policy_id}.policy")
    }

    /// Stores `p`, a policy controller-rt refused that was stored as `name`, under
    /// [`refused_policy_name`](Self::refused_policy_name) too, so that the policy run instead
    /// (stored under `name` next) does not take its only copy; `name` itself is left alone (a
    /// checkpoint may name it). Returns the new name.
    pub fn keep_refused_policy(&self, name: &str, p: &PolicyMsg) -> Result<String, RunDirError> {
        let kept = Self::refused_policy_name(name, p.policy_id);
        self.write_policy(&kept, p)?;
        Ok(kept)
    }

    /// Stores a policy.
    pub fn write_policy(&self, name: &str, p: &PolicyMsg) -> Result<(), RunDirError> {
        let path = self.root.join("policies").join(name);
        let mut buf =
            vec![0u8; policy_encoded_max(p.horizon as usize, p.dx as usize, p.du as usize)];
        let n = encode_policy(p, &mut buf)
            .map_err(|e| RunDirError::Corrupt {
                path: path.clone(),
                reason: e.to_string(),
            })?
            .len();
        write_atomic(&path, &buf[..n])
    }

    /// Reads a stored policy.
    pub fn read_policy(&self, name: &str) -> Result<Box<PolicyMsg>, RunDirError> {
        let path = self.root.join("policies").join(name);
        let bytes = std::fs::read(&path).map_err(io(&path))?;
        let mut p = PolicyMsg::new_boxed();
        match decode_policy(&bytes, &mut p) {
            Ok(n) if n == bytes.len() => Ok(p),
            Ok(n) => Err(RunDirError::Corrupt {
                path,
                reason: format!("{} trailing bytes", bytes.len() - n),
            }),
            // A policy file of another encoding version (its first byte).
            Err(shared_types::encode::DecodeError::Version { got }) => Err(RunDirError::Version {
                path,
                found: u64::from(got),
                reads: u64::from(shared_types::encode::FORMAT_VERSION),
            }),
            Err(e) => Err(RunDirError::Corrupt {
                path,
                reason: e.to_string(),
            }),
        }
    }

    /// Stores the checkpoint.
    pub fn write_checkpoint(&self, c: &Checkpoint) -> Result<(), RunDirError> {
        // Compact: the prior's mixture is thousands of numbers.
        let p = self.path("checkpoint.json");
        let versioned = VersionedCheckpoint {
            format_version: CHECKPOINT_FORMAT_VERSION,
            checkpoint: c,
        };
        let text = serde_json::to_string(&versioned).map_err(|e| RunDirError::Corrupt {
            path: p.clone(),
            reason: format!("not written: {e}"),
        })?;
        write_atomic(&p, text.as_bytes())
    }

    /// The checkpoint, if one was written; a file of another format version than
    /// [`CHECKPOINT_FORMAT_VERSION`] is an error naming both versions (the file is left alone).
    pub fn read_checkpoint(&self) -> Result<Option<Checkpoint>, RunDirError> {
        let p = self.path("checkpoint.json");
        if !p.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&p).map_err(io(&p))?;
        let corrupt = |e: serde_json::Error| RunDirError::Corrupt {
            path: p.clone(),
            reason: e.to_string(),
        };
        let found = serde_json::from_str::<CheckpointVersion>(&text)
            .map_err(corrupt)?
            .format_version
            .unwrap_or(1);
        if found != CHECKPOINT_FORMAT_VERSION {
            return Err(RunDirError::Version {
                path: p,
                found,
                reads: CHECKPOINT_FORMAT_VERSION,
            });
        }
        serde_json::from_str(&text).map(Some).map_err(corrupt)
    }

    /// Stores the summary.
    pub fn write_summary(&self, s: &Summary) -> Result<(), RunDirError> {
        let text = serde_json::to_string_pretty(s).unwrap_or_default();
        write_atomic(&self.path("summary.json"), text.as_bytes())
    }

    /// Writes `evaluation.json` (the evaluation's episodes, atomically).
    pub fn write_evaluation(&self, eps: &[EvaluationEpisode]) -> Result<(), RunDirError> {
        let p = self.path("evaluation.json");
        let text = serde_json::to_string_pretty(eps).map_err(|e| RunDirError::Corrupt {
            path: p.clone(),
            reason: format!("not written: {e}"),
        })?;
        write_atomic(&p, text.as_bytes())
    }

    /// `evaluation.json`, if written.
    pub fn read_evaluation(&self) -> Result<Option<Vec<EvaluationEpisode>>, RunDirError> {
        let p = self.path("evaluation.json");
        if !p.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&p).map_err(io(&p))?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| RunDirError::Corrupt {
                path: p,
                reason: e.to_string(),
            })
    }

    /// The summary, if written.
    pub fn read_summary(&self) -> Result<Option<Summary>, RunDirError> {
        let p = self.path("summary.json");
        if !p.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&p).map_err(io(&p))?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| RunDirError::Corrupt {
                path: p,
                reason: e.to_string(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::PolicyHeader;

    /// A run directory in a fresh temporary directory, removed when the returned guard drops,
    /// pass or fail.
    fn tmp(name: &str) -> (tempfile::TempDir, RunDir) {
        let d = tempfile::Builder::new()
            .prefix(&format!("armlearn_rd_{name}_"))
            .tempdir()
            .unwrap();
        let rd = RunDir::create(d.path()).unwrap();
        (d, rd)
    }

    fn metrics(it: usize) -> IterationMetrics {
        IterationMetrics {
            iteration: it,
            condition: 0,
            mean_cost: 100.0 / (it + 1) as f64,
            final_ee_distance: 0.1,
            final_joint_error: 0.2,
            kl: 20.0,
            eta: 1.0,
            step_mult: 1.0,
            episodes_used: 5,
            episodes_dropped: 0,
            expected_cost: 90.0,
        }
    }

    fn timings(it: usize) -> IterationTimings {
        IterationTimings {
            iteration: it,
            condition: 0,
            fit_ms: 1.0 + it as f64,
            update_ms: 2.0,
            wall_s: 3.0,
        }
    }

    #[test]
    fn metrics_append_and_a_torn_last_line_is_ignored() {
        let (_dir, rd) = tmp("metrics");
        for i in 0..3 {
            rd.append_metrics(&metrics(i)).unwrap();
        }
        let p = rd.path("metrics.jsonl");
        let mut text = std::fs::read_to_string(&p).unwrap();
        text.push_str("{\"iteration\": 3, \"cond");
        std::fs::write(&p, text).unwrap();
        let back = rd.read_metrics().unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!(back[2], metrics(2));
        rd.truncate_metrics(2).unwrap();
        assert_eq!(rd.read_metrics().unwrap().len(), 2);
    }

    #[test]
    fn the_times_go_to_their_own_file_and_are_truncated_with_the_metrics() {
        let (_dir, rd) = tmp("timings");
        for i in 0..3 {
            rd.append_metrics(&metrics(i)).unwrap();
            rd.append_timings(&timings(i)).unwrap();
        }
        let text = std::fs::read_to_string(rd.path("metrics.jsonl")).unwrap();
        for key in ["fit_ms", "update_ms", "wall_s"] {
            assert!(!text.contains(key), "metrics.jsonl has no {key}: {text}");
        }
        assert_eq!(
            rd.read_timings().unwrap(),
            (0..3).map(timings).collect::<Vec<_>>()
        );
        rd.truncate_metrics(1).unwrap();
        assert_eq!(rd.read_metrics().unwrap(), vec![metrics(0)]);
        assert_eq!(rd.read_timings().unwrap(), vec![timings(0)]);
    }

    #[test]
    fn the_times_of_a_run_of_before_timings_jsonl_are_read_from_its_metrics() {
        let (_dir, rd) = tmp("oldtimings");
        // A line as the learner wrote it before 2026-12-22: the times among the metrics.
        let old = r#"{"iteration":0,"condition":0,"mean_cost":100.0,"final_ee_distance":0.1,"final_joint_error":0.2,"kl":20.0,"eta":1.0,"step_mult":1.0,"episodes_used":5,"episodes_dropped":0,"fit_ms":1.0,"update_ms":2.0,"expected_cost":90.0,"wall_s":3.0}"#;
        let older = old.replace(r#"{"iteration":0"#, r#"{"iteration":1"#);
        std::fs::write(rd.path("metrics.jsonl"), format!("{old}\n{older}\n")).unwrap();
        assert_eq!(
            rd.read_metrics().unwrap(),
            vec![metrics(0), {
                let mut m = metrics(0);
                m.iteration = 1;
                m
            }]
        );
        assert_eq!(rd.read_timings().unwrap()[0], timings(0));
        // A resume's truncation moves them to timings.jsonl.
        rd.truncate_metrics(1).unwrap();
        assert!(rd.path("timings.jsonl").exists());
        assert_eq!(rd.read_timings().unwrap(), vec![timings(0)]);
        assert_eq!(rd.read_metrics().unwrap(), vec![metrics(0)]);
    }

    #[test]
    fn the_measured_summary_keys_are_keys_of_the_summary() {
        let s = Summary {
            iterations: 1,
            mean_cost_first: 1.0,
            mean_cost_last: 1.0,
            final_ee_distance: 1.0,
            final_joint_error: 1.0,
            expected_cost_last: 1.0,
            noise_free_cost_last: 1.0,
            noise_free_final_ee_distance: 1.0,
            noise_free_final_joint_error: 1.0,
            known_model_optimal_cost: None,
            known_model_optimal_final_ee_distance: None,
            known_model_optimal_final_joint_error: None,
            torque_limit_violations: 0,
            plant_commands_clamped: 0,
            untrusted_records_dropped: 0,
            untrusted_statuses_dropped: 0,
            policy_ids_retaken: 0,
            request_ids_retaken: 0,
            wall_s_per_iteration: 1.0,
            learner_ms_per_iteration: 1.0,
            algorithm: "gps".into(),
            stopped_at_iteration: None,
            episodes_total: 0,
            transitions_used: 0,
            mpc_noise_free_cost: None,
            mpc_noise_free_final_ee_distance: None,
            disturbance: None,
            disturbed_final_ee_distance: None,
            disturbed_mpc_final_ee_distance: None,
            disturbed_cost: None,
            disturbed_mpc_cost: None,
            mpc_plan_latency_ms_median: Some(1.0),
            mpc_plan_latency_ms_p99: Some(2.0),
        };
        let v = serde_json::to_value(&s).unwrap();
        for key in MEASURED_SUMMARY_KEYS {
            assert!(v.get(key).is_some(), "{key} is not a summary key: {v}");
        }
    }

    #[test]
    fn a_metric_that_does_not_apply_reads_back_as_nan() {
        // The Jaco reach has no target pose: its joint error is NaN, written as null.
        let (_dir, rd) = tmp("nan");
        let mut m = metrics(0);
        m.final_joint_error = f64::NAN;
        rd.append_metrics(&m).unwrap();
        let back = rd.read_metrics().unwrap();
        assert_eq!(back.len(), 1);
        assert!(back[0].final_joint_error.is_nan());
        assert_eq!(back[0].final_ee_distance, 0.1);
    }

    #[test]
    fn a_summary_written_before_the_final_error_keys_still_loads() {
        let old = r#"{"iterations": 10, "mean_cost_first": 405.1, "mean_cost_last": 150.1,
            "final_ee_distance": 3.68, "final_joint_error": 0.259, "expected_cost_last": 146.7,
            "noise_free_cost_last": 149.7, "noise_free_final_ee_distance": 3.49,
            "known_model_optimal_cost": 150.3, "torque_limit_violations": 0,
            "wall_s_per_iteration": 6.88, "learner_ms_per_iteration": 28.3}"#;
        let s: Summary = serde_json::from_str(old).unwrap();
        assert!(s.noise_free_final_joint_error.is_nan());
        assert_eq!(s.known_model_optimal_cost, Some(150.3));
        assert_eq!(s.known_model_optimal_final_ee_distance, None);
        assert_eq!(s.known_model_optimal_final_joint_error, None);
    }

    #[test]
    fn policies_and_checkpoints_round_trip() {
        let (_dir, rd) = tmp("policy");
        let mut p = PolicyMsg::new_boxed();
        p.reset(PolicyHeader {
            token: 1,
            policy_id: 3,
            condition: 0,
            horizon: 20,
            dx: 7,
            du: 2,
            dt: 0.05,
        });
        p.set_feedback(4, 1, 6, 0.25);
        let name = RunDir::policy_name(0, 0);
        rd.write_policy(&name, &p).unwrap();
        assert_eq!(*rd.read_policy(&name).unwrap(), *p);
        let c = Checkpoint {
            next_iteration: 1,
            next_policy_id: 4,
            next_request_id: 2,
            episodes_used: vec![[1, 0], [1, 1], [2, 2]],
            conditions: vec![ConditionState {
                step_mult: 1.0,
                eta: 2.0,
                policy_file: name,
                controller: None,
                step_estimates: Some(StepEstimates {
                    previous: 150.25,
                    predicted: 0.1 + 0.2,
                }),
                prior: None,
            }],
        };
        rd.write_checkpoint(&c).unwrap();
        assert_eq!(rd.read_checkpoint().unwrap(), Some(c));
    }

    #[test]
    fn a_checkpoint_of_another_format_version_is_refused_naming_both_versions() {
        let (_dir, rd) = tmp("oldck");
        // Version 1: a checkpoint as the learner wrote it before format versions (no
        // `format_version`), with its generator state in the prior.
        let v1 = r#"{"next_iteration":3,"next_policy_id":5,"next_request_id":9,"episodes_used":[[1,0]],"conditions":[{"step_mult":0.5,"eta":2.0,"policy_file":"it003_c0.policy","prior":{"rng":[1,2,3,4],"n_points":40,"gmm":null,"buffered":1}}]}"#;
        let newer = v1.replacen('{', r#"{"format_version":3,"#, 1);
        for (text, found) in [(v1.to_string(), 1), (newer, 3)] {
            let path = rd.path("checkpoint.json");
            std::fs::write(&path, &text).unwrap();
            let e = rd.read_checkpoint().unwrap_err();
            assert!(
                matches!(e, RunDirError::Version { found: f, reads: 2, .. } if f == found),
                "{e:?}"
            );
            let msg = e.to_string();
            assert!(msg.starts_with(&format!("{}: ", path.display())), "{msg}");
            assert!(
                msg.contains(&format!(
                    "format version {found}, this learner reads version 2; resume it with the \
                     learner that wrote it, or start a new run directory"
                )),
                "{msg}"
            );
            assert_eq!(
                std::fs::read_to_string(&path).unwrap(),
                text,
                "left as it was"
            );
        }
    }

    #[test]
    fn a_policy_file_of_another_encoding_version_is_refused_naming_both_versions() {
        let (_dir, rd) = tmp("polversion");
        let mut p = PolicyMsg::new_boxed();
        p.reset(shared_types::PolicyHeader {
            token: 1,
            policy_id: 2,
            condition: 0,
            horizon: 3,
            dx: 2,
            du: 1,
            dt: 0.01,
        });
        rd.write_policy("it000_c0.policy", &p).unwrap();
        assert_eq!(*rd.read_policy("it000_c0.policy").unwrap(), *p);
        let path = rd.path("policies").join("it000_c0.policy");
        let current = std::fs::read(&path).unwrap();
        assert_eq!(current[0], shared_types::encode::FORMAT_VERSION);
        for found in [0u8, 2] {
            let mut bytes = current.clone();
            bytes[0] = found;
            std::fs::write(&path, &bytes).unwrap();
            let e = rd.read_policy("it000_c0.policy").unwrap_err();
            assert!(
                matches!(e, RunDirError::Version { found: f, reads: 1, .. } if f == u64::from(found)),
                "{e}"
            );
            assert!(
                e.to_string().contains(&format!(
                    "{}: format version {found}, this learner reads version 1",
                    path.display()
                )),
                "{e}"
            );
            assert_eq!(std::fs::read(&path).unwrap(), bytes);
        }
    }

    #[test]
    fn a_checkpoint_file_names_its_format_version_first() {
        let (_dir, rd) = tmp("ckversion");
        let c = Checkpoint {
            next_iteration: 0,
            next_policy_id: 1,
            next_request_id: 1,
            episodes_used: vec![],
            conditions: vec![],
        };
        rd.write_checkpoint(&c).unwrap();
        let text = std::fs::read_to_string(rd.path("checkpoint.json")).unwrap();
        assert!(text.starts_with(r#"{"format_version":2,"#), "{text}");
        assert_eq!(CHECKPOINT_FORMAT_VERSION, 2);
    }

    #[test]
    fn a_refused_policy_is_kept_beside_the_one_run_instead() {
        let (_dir, rd) = tmp("refused");
        let name = RunDir::policy_name(5, 1);
        let policy = |id: u64, k: f64| {
            let mut p = PolicyMsg::new_boxed();
            p.reset(PolicyHeader {
                token: 1,
                policy_id: id,
                condition: 1,
                horizon: 10,
                dx: 4,
                du: 2,
                dt: 0.05,
            });
            p.set_feedback(0, 0, 0, k);
            p
        };
        let refused = policy(9, 250.0);
        rd.write_policy(&name, &refused).unwrap();
        let kept = rd.keep_refused_policy(&name, &refused).unwrap();
        assert_eq!(kept, "it005_c1.refused9.policy");
        // The iteration's file is still there (a checkpoint may name it) until the previous
        // controller, run again, is stored under its name.
        assert_eq!(*rd.read_policy(&name).unwrap(), *refused);
        let previous = policy(10, 2.0);
        rd.write_policy(&name, &previous).unwrap();
        assert_eq!(*rd.read_policy(&kept).unwrap(), *refused);
        assert_eq!(*rd.read_policy(&name).unwrap(), *previous);
    }

    #[test]
    fn a_damaged_policy_file_is_an_error_naming_the_file() {
        let (_dir, rd) = tmp("badpolicy");
        std::fs::write(
            rd.root().join("policies").join("x.policy"),
            b"\x01\x02garbage",
        )
        .unwrap();
        let e = rd.read_policy("x.policy").unwrap_err().to_string();
        assert!(e.contains("x.policy"), "{e}");
    }
}
