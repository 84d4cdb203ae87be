//! The configuration of a learning run (`learner run --config FILE.toml`).
//!
//! One TOML file per run; every field is documented below with its unit. Unknown fields are
//! errors (a typo must not silently fall back to a default), and every error names the file, the
//! line and column, and the field.

use std::path::Path;

use serde::{Deserialize, Serialize};

use learner_core::cost::{NormKind, Ramp};

/// A configuration error: the file, where in it, and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: cannot read the file: {error}")]
    Read {
        /// The file.
        path: String,
        /// Why (not a `source`: the message already says it, once).
        error: std::io::Error,
    },
    /// The TOML does not parse or does not match the schema.
    #[error("{path}:{line}:{column}: {}{message}", field_part(.field))]
    Parse {
        /// The file.
        path: String,
        /// Line (1-based; 0 when toml gives no position).
        line: usize,
        /// Column (1-based; 0 when toml gives no position).
        column: usize,
        /// The field, dotted (`run.iterations`, `cost.terms[1].wp`); empty when unknown.
        field: String,
        /// toml's message.
        message: String,
    },
    /// A value is out of range or inconsistent with another.
    #[error("{path}:{line}: field `{field}`: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// The line of the field, or of its table when the field itself is not written (1-based;
        /// 0 when neither is in the file).
        line: usize,
        /// The field, dotted (`cost.terms[1].wp`).
        field: String,
        /// What is wrong.
        message: String,
    },
}

fn field_part(field: &str) -> String {
    if field.is_empty() {
        String::new()
    } else {
        format!("field `{field}`: ")
    }
}

/// The whole run configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// How the run talks to the controller and how long it runs.
    pub run: RunSection,
    /// The task: horizon, time step, dimensions and the state layout.
    pub task: TaskSection,
    /// The conditions (initial poses and targets); at least one.
    pub conditions: Vec<Condition>,
    /// The initial controller.
    pub initial_controller: InitialController,
    /// The cost.
    pub cost: CostSection,
    /// The trajectory update.
    #[serde(default)]
    pub algorithm: AlgorithmSection,
    /// Dynamics fitting.
    #[serde(default)]
    pub dynamics: DynamicsSection,
    /// The disturbance of the evaluation after learning (none by default).
    #[serde(default)]
    pub disturbance: DisturbanceSection,
    /// The MPC planner's trust region (`learner mpc` on the learned model).
    #[serde(default)]
    pub mpc: MpcSection,
}

/// `[run]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// iceoryx2 service prefix (overridable with `--prefix`).
    #[serde(default = "default_prefix")]
    pub prefix: String,
    /// Trust token: must equal controller-rt's `token`; policies and requests carry it.
    pub token: u64,
    /// Learning iterations.
    pub iterations: usize,
    /// Episodes per iteration and condition.
    pub samples_per_iteration: usize,
    /// Seed of the learner's random choices (exploration noise seeds, GMM initialisation).
    #[serde(default)]
    pub seed: u64,
    /// Time to wait for one episode record before retrying the request [s].
    #[serde(default = "default_episode_timeout")]
    pub episode_timeout_s: f64,
    /// Requests retried before the run stops with an error.
    #[serde(default = "default_retries")]
    pub retries: usize,
    /// Time without a controller heartbeat after which the controller is considered gone [s].
    #[serde(default = "default_heartbeat_timeout")]
    pub heartbeat_timeout_s: f64,
}

fn default_prefix() -> String {
    "armlearn".into()
}
fn default_episode_timeout() -> f64 {
    30.0
}
fn default_retries() -> usize {
    3
}
fn default_heartbeat_timeout() -> f64 {
    5.0
}

/// A block of the state vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateBlock {
    /// Joint positions [rad], one per joint.
    JointPositions,
    /// Joint velocities [rad/s], one per joint.
    JointVelocities,
    /// End-effector points [m], 3 per point, relative to the base (from forward kinematics).
    EePoints,
    /// End-effector point velocities [m/s], 3 per point.
    EePointVelocities,
}

/// `[task]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSection {
    /// The plant: `arm2d`, `pointmass`, `jaco2` or a URDF path (for kinematics and the baseline).
    pub plant: String,
    /// Horizon `T` [policy steps].
    pub horizon: usize,
    /// Policy time step [s].
    pub dt: f64,
    /// Number of joints (actuated degrees of freedom).
    pub joints: usize,
    /// The state layout, in order; dX is the sum of the block sizes.
    pub state: Vec<StateBlock>,
    /// End-effector points in the end-effector frame [m], when the state has `ee_points`.
    #[serde(default)]
    pub ee_points: Vec<[f64; 3]>,
    /// Symmetric action limits (torque [N·m] or speed [rad/s]); the update keeps the mean action
    /// inside them.
    #[serde(default)]
    pub action_limits: Option<Vec<f64>>,
    /// The plant has its actuators' reflected rotor inertia (sim-plant's `armature`), as
    /// `sim-plant serve` runs it; the known-model baseline uses the same model. Default false.
    #[serde(default)]
    pub armature: bool,
    /// Joint speed limits [rad/s] the executor enforces (controller-rt's `velocity_max` less its
    /// `velocity_margin`: an episode beyond them is aborted); the known-model baseline keeps to
    /// them. Default: none.
    #[serde(default)]
    pub velocity_limits: Option<Vec<f64>>,
}

impl TaskSection {
    /// Size of a state block.
    pub fn block_size(&self, b: StateBlock) -> usize {
        match b {
            StateBlock::JointPositions | StateBlock::JointVelocities => self.joints,
            StateBlock::EePoints | StateBlock::EePointVelocities => 3 * self.ee_points.len().max(1),
        }
    }
    /// State dimension dX.
    pub fn dx(&self) -> usize {
        self.state.iter().map(|b| self.block_size(*b)).sum()
    }
    /// Action dimension dU (one per joint).
    pub fn du(&self) -> usize {
        self.joints
    }
    /// The first index of a block, if the layout has it.
    pub fn block_start(&self, b: StateBlock) -> Option<usize> {
        let mut i = 0;
        for s in &self.state {
            if *s == b {
                return Some(i);
            }
            i += self.block_size(*s);
        }
        None
    }
}

/// `[[conditions]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Condition {
    /// Initial joint positions [rad].
    pub reset_q: Vec<f64>,
    /// Target joint positions [rad] (for the joint error metric and state costs).
    #[serde(default)]
    pub target_q: Option<Vec<f64>>,
    /// Target end-effector points [m], 3 per point (for the distance metric and FK costs).
    #[serde(default)]
    pub target_ee: Option<Vec<f64>>,
}

/// `[initial_controller]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum InitialController {
    /// The LQR "hold x0" controller on guessed dynamics (published `init_lqr`).
    Lqr {
        /// Action noise variance.
        #[serde(default = "one")]
        init_var: f64,
        /// Position stiffness.
        #[serde(default = "one")]
        stiffness: f64,
        /// Velocity stiffness, relative to `stiffness`.
        #[serde(default = "half")]
        stiffness_vel: f64,
        /// Weight of the final step.
        #[serde(default = "one")]
        final_weight: f64,
        /// Guessed gain per joint (B = dt² diag(gains)); the Box2D arm example uses 0.
        #[serde(default)]
        init_gains: Option<Vec<f64>>,
        /// Guessed constant acceleration per joint.
        #[serde(default)]
        init_acc: Option<Vec<f64>>,
    },
    /// The PD controller holding x0 (published `init_pd`).
    Pd {
        /// Action noise variance.
        #[serde(default = "ten")]
        init_var: f64,
        /// Position gain.
        #[serde(default = "ten")]
        pos_gains: f64,
        /// Velocity gain relative to the position gain.
        #[serde(default = "vel_mult")]
        vel_gains_mult: f64,
    },
}

fn one() -> f64 {
    1.0
}
fn half() -> f64 {
    0.5
}
fn ten() -> f64 {
    10.0
}
fn vel_mult() -> f64 {
    0.01
}

/// `[cost]`: a weighted sum of terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CostSection {
    /// The terms.
    pub terms: Vec<CostTerm>,
}

/// One cost term.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum CostTerm {
    /// `weight · ½ Σ w_u u²`.
    Action {
        /// Weight of the term.
        weight: f64,
        /// Per-action weights.
        wu: Vec<f64>,
    },
    /// Distance of a state block to the condition's target (`target_q` for joint positions,
    /// `target_ee` for end-effector points, zero for velocity blocks).
    State {
        /// Weight of the term.
        weight: f64,
        /// The block.
        block: StateBlock,
        /// Per-dimension weights.
        wp: Vec<f64>,
        /// Norm.
        #[serde(default = "l1l2")]
        norm: NormKind,
        /// l1 weight.
        #[serde(default)]
        l1: f64,
        /// l2 weight.
        #[serde(default = "one")]
        l2: f64,
        /// Smoothing of the l1 part.
        #[serde(default = "alpha_state")]
        alpha: f64,
        /// Time profile.
        #[serde(default = "constant")]
        ramp: Ramp,
        /// Last-step multiplier.
        #[serde(default = "one")]
        final_multiplier: f64,
    },
    /// Distance of the end-effector points (forward kinematics of the joint positions) to the
    /// condition's `target_ee`.
    EndEffector {
        /// Weight of the term.
        weight: f64,
        /// Per-coordinate weights (3 per point).
        wp: Vec<f64>,
        /// Norm (published default: log-l2).
        #[serde(default = "logl2")]
        norm: NormKind,
        /// l1 weight.
        #[serde(default)]
        l1: f64,
        /// l2 weight.
        #[serde(default = "one")]
        l2: f64,
        /// Smoothing.
        #[serde(default = "alpha_fk")]
        alpha: f64,
        /// Time profile.
        #[serde(default = "constant")]
        ramp: Ramp,
        /// Last-step multiplier.
        #[serde(default = "one")]
        final_multiplier: f64,
    },
}

fn l1l2() -> NormKind {
    NormKind::L1L2
}
fn logl2() -> NormKind {
    NormKind::LogL2
}
fn alpha_state() -> f64 {
    1e-2
}
fn alpha_fk() -> f64 {
    1e-5
}
fn constant() -> Ramp {
    Ramp::Constant
}

/// Which learning algorithm a run uses (`[algorithm] kind`, `learner demo --algorithm`): the
/// lectures' model-based RL progression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
pub enum AlgorithmKind {
    /// v2.0, guided policy search: local linear-Gaussian models under a GMM prior and a KL trust
    /// region (the default; the loop as it always was).
    #[default]
    #[serde(rename = "gps")]
    #[value(name = "gps")]
    Gps,
    /// v1.5: v1.0, with every episode from iteration 1 on re-planned at every policy step by the
    /// MPC process (`learner mpc`) on the latest learned model.
    #[serde(rename = "mpc")]
    #[value(name = "mpc")]
    Mpc,
    /// v0.5: iteration 0 runs the initial controller (its noise as exploration); one global model
    /// (the GMM over `[x, u, x']` + per-step fits) is fitted on those episodes once; every later
    /// iteration runs the iLQR plan on it from the condition's start.
    #[serde(rename = "mbrl-v0.5")]
    #[value(name = "mbrl-v0.5")]
    MbrlV05,
    /// v1.0: v0.5, refitting the model on all data and re-planning (warm-started) every iteration.
    #[serde(rename = "mbrl-v1.0")]
    #[value(name = "mbrl-v1.0")]
    MbrlV10,
}

impl AlgorithmKind {
    /// The name in the configuration and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Gps => "gps",
            Self::Mpc => "mpc",
            Self::MbrlV05 => "mbrl-v0.5",
            Self::MbrlV10 => "mbrl-v1.0",
        }
    }

    /// Every kind, in the lectures' order.
    pub const ALL: [AlgorithmKind; 4] = [Self::MbrlV05, Self::MbrlV10, Self::Mpc, Self::Gps];

    /// The kind of a name (`gps`, `mpc`, `mbrl-v0.5`, `mbrl-v1.0`).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Whether the iterations plan on a global learned model (v0.5, v1.0, MPC) rather than run
    /// GPS's KL-constrained update.
    pub fn is_model_based_planning(self) -> bool {
        !matches!(self, Self::Gps)
    }
}

/// `[algorithm]` (the whole section may be left out for the published values, and so may each
/// field; `max_feedback` may be left out for no bound).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlgorithmSection {
    /// The algorithm: `"gps"` (default), `"mpc"`, `"mbrl-v0.5"` or `"mbrl-v1.0"`.
    #[serde(default)]
    pub kind: AlgorithmKind,
    /// KL step per time step (ε = kl_step · step_mult · T). GPS only.
    #[serde(default = "default_kl_step")]
    pub kl_step: f64,
    /// Lower bound of the step multiplier. GPS only.
    #[serde(default = "default_min_step_mult")]
    pub min_step_mult: f64,
    /// Upper bound of the step multiplier. GPS only.
    #[serde(default = "default_max_step_mult")]
    pub max_step_mult: f64,
    /// Initial η. GPS only.
    #[serde(default = "one")]
    pub eta0: f64,
    /// Largest `|K_ij|` of a new controller: controller-rt's `policy.max_feedback`, which refuses
    /// a policy with a larger gain. With it, an update whose gains exceed it takes a smaller step
    /// (a larger η) instead; without it, a refused policy costs an iteration (the previous
    /// controller runs again). The model-based algorithms clip their plans' gains to it.
    #[serde(default)]
    pub max_feedback: Option<f64>,
    /// iLQR iterations of the model-based algorithms' plan from the condition's start, per
    /// learning iteration (v0.5, v1.0, MPC's iterations; default 20).
    #[serde(default = "default_plan_iterations")]
    pub plan_iterations: usize,
}

fn default_kl_step() -> f64 {
    0.2
}
fn default_min_step_mult() -> f64 {
    0.01
}
fn default_max_step_mult() -> f64 {
    10.0
}
fn default_plan_iterations() -> usize {
    20
}

impl Default for AlgorithmSection {
    fn default() -> Self {
        Self {
            kind: AlgorithmKind::Gps,
            kl_step: 0.2,
            min_step_mult: 0.01,
            max_step_mult: 10.0,
            eta0: 1.0,
            max_feedback: None,
            plan_iterations: default_plan_iterations(),
        }
    }
}

/// What disturbs the evaluation episodes (c) and (d) after learning (`[disturbance] kind`,
/// `learner demo --disturbance`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum DisturbanceKind {
    /// No disturbed evaluation (the default).
    #[default]
    None,
    /// An external torque impulse mid-episode (sim-plant's admin `Impulse`).
    Impulse,
    /// A point mass at the end effector for the whole episode (sim-plant's admin `Payload`).
    Payload,
}

impl DisturbanceKind {
    /// The name in the configuration and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Impulse => "impulse",
            Self::Payload => "payload",
        }
    }
}

/// `[disturbance]`: the disturbance of the evaluation after learning. With a kind other than
/// `none`, the run ends with four noise-free episodes of the last policy, on the same seed: (a)
/// undisturbed alone, (b) undisturbed with MPC, (c) disturbed alone, (d) disturbed with MPC.
/// Simulated plants only (sim-plant's admin service).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceSection {
    /// `"none"` (default), `"impulse"` or `"payload"`.
    #[serde(default)]
    pub kind: DisturbanceKind,
    /// Impulse: it starts at the first plant period after policy step `step` [policy steps].
    #[serde(default = "default_disturbance_step")]
    pub step: u32,
    /// Impulse: how long it lasts [s] (0 < duration ≤ 1).
    #[serde(default = "default_disturbance_duration")]
    pub duration_s: f64,
    /// Impulse: the torque added to each joint [N·m, or N for a prismatic joint], one per joint
    /// (empty: none; required for `kind = "impulse"`).
    #[serde(default)]
    pub tau: Vec<f64>,
    /// Payload: the point mass at the end effector [kg] (0 to 20).
    #[serde(default = "one")]
    pub payload_kg: f64,
    /// Payload: where it sits in the end-effector frame [m].
    #[serde(default)]
    pub payload_offset: [f64; 3],
}

fn default_disturbance_step() -> u32 {
    50
}
fn default_disturbance_duration() -> f64 {
    0.1
}

impl Default for DisturbanceSection {
    fn default() -> Self {
        Self {
            kind: DisturbanceKind::None,
            step: default_disturbance_step(),
            duration_s: default_disturbance_duration(),
            tau: Vec::new(),
            payload_kg: 1.0,
            payload_offset: [0.0; 3],
        }
    }
}

/// `[mpc]`: the trust region of the plans `learner mpc` makes on the learned model
/// ([`learner_core::mpc::trust`]): each planned step's cost gains
/// `½ (action_trust · d²_{u|x} + state_trust · d²_x)`, the squared Mahalanobis distances of the
/// plan's action from the data's action at that state (the base controller's, with its
/// exploration noise: GPS's KL term) and of its state from the data's states. Zero weights: no
/// trust region. Plans on the true model (`--mpc-model true`) have none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MpcSection {
    /// `w_u` (≥ 0).
    #[serde(default = "default_action_trust")]
    pub action_trust: f64,
    /// `w_x` (≥ 0).
    #[serde(default = "default_state_trust")]
    pub state_trust: f64,
}

fn default_action_trust() -> f64 {
    0.1
}
fn default_state_trust() -> f64 {
    0.01
}

impl Default for MpcSection {
    fn default() -> Self {
        Self {
            action_trust: default_action_trust(),
            state_trust: default_state_trust(),
        }
    }
}

impl MpcSection {
    /// The weights as the planner takes them.
    pub fn trust_weights(&self) -> learner_core::mpc::TrustWeights {
        learner_core::mpc::TrustWeights {
            action: self.action_trust,
            state: self.state_trust,
        }
    }
}

/// `[dynamics]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsSection {
    /// Regularisation added to the [x, u] block of the joint covariance.
    pub regularization: f64,
    /// GMM: largest number of clusters.
    pub max_clusters: usize,
    /// GMM: points per cluster used to choose the number of clusters.
    pub min_samples_per_cluster: usize,
    /// Trajectories kept in the prior's buffer.
    pub max_samples: usize,
    /// Prior strength (pseudo-count).
    pub strength: f64,
}

impl Default for DynamicsSection {
    fn default() -> Self {
        Self {
            regularization: 1e-6,
            max_clusters: 20,
            min_samples_per_cluster: 40,
            max_samples: 20,
            strength: 1.0,
        }
    }
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let mut end = offset.min(text.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    let before = &text[..end];
    let line = before.matches('\n').count() + 1;
    let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, col)
}

/// The dotted path each line of a TOML text belongs to, for naming fields in errors: a `key = …`
/// line gives `table.key` (`run.iterations`, `cost.terms[1].wp`, counting `[[…]]` tables from 0),
/// a continuation line of a multi-line array the key it continues, a line with a bare word (a key
/// cut short) `table.word`, a table header, comment or blank line its table.
fn line_paths(text: &str) -> Vec<String> {
    let mut seen: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
    let (mut table, mut last) = (String::new(), String::new());
    let mut open_brackets = 0i64;
    let join = |t: &str, k: &str| {
        if t.is_empty() {
            k.to_string()
        } else {
            format!("{t}.{k}")
        }
    };
    let mut out = Vec::new();
    for l in text.lines() {
        let t = l.trim();
        if let Some(name) = t.strip_prefix("[[") {
            let name = name.split("]]").next().unwrap_or("").trim().to_string();
            let n = seen.entry(name.clone()).or_insert(0);
            table = format!("{name}[{n}]");
            *n += 1;
            last = table.clone();
            out.push(table.clone());
            continue;
        }
        if let Some(name) = t.strip_prefix('[') {
            table = name.split(']').next().unwrap_or("").trim().to_string();
            last = table.clone();
            out.push(table.clone());
            continue;
        }
        if t.is_empty() || t.starts_with('#') {
            out.push(table.clone());
            continue;
        }
        let depth_of = |v: &str| {
            let v = v.split('#').next().unwrap_or("");
            v.matches('[').count() as i64 - v.matches(']').count() as i64
        };
        if open_brackets > 0 {
            // A continuation line of a multi-line array.
            open_brackets += depth_of(t);
        } else {
            let (k, v) = t.split_once('=').unwrap_or((t, ""));
            let k = k.trim();
            if !k.is_empty()
                && k.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "_-.\"' ".contains(c))
            {
                last = join(&table, k);
            }
            open_brackets = depth_of(v);
        }
        out.push(last.clone());
    }
    out
}

/// The first line (1-based) of `field` (`cost.terms[1].wp`) or, when it is not written, of the
/// nearest enclosing table that is; 0 when none is.
fn line_of(paths: &[String], field: &str) -> usize {
    let mut f = field;
    loop {
        if let Some(i) = paths.iter().position(|p| p == f) {
            return i + 1;
        }
        match f.rfind(['.', '[']) {
            Some(i) => f = &f[..i],
            None => return 0,
        }
    }
}

/// The dotted path of every non-finite float in a TOML table (`nan` and `inf` are valid TOML).
fn non_finite(prefix: &str, v: &toml::Value, out: &mut Vec<String>) {
    match v {
        toml::Value::Float(x) if !x.is_finite() => out.push(prefix.to_string()),
        toml::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                non_finite(&format!("{prefix}[{i}]"), x, out);
            }
        }
        toml::Value::Table(t) => {
            for (k, x) in t {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                non_finite(&p, x, out);
            }
        }
        _ => {}
    }
}

/// The longest time [s] a timeout may be (one day: longer is a typo, and `Duration` overflows).
const MAX_TIMEOUT_S: f64 = 86_400.0;

impl RunConfig {
    /// Whether the run has episodes MPC re-plans (`kind = "mpc"`, or the evaluation's (b) and
    /// (d) with a disturbance): `learner run` / `demo` then start the MPC process.
    pub fn needs_mpc(&self) -> bool {
        self.algorithm.kind == AlgorithmKind::Mpc || self.disturbance.kind != DisturbanceKind::None
    }

    /// Reads, parses and validates a configuration file.
    pub fn load(path: &Path) -> Result<(Self, String), ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Read {
            path: p.clone(),
            error,
        })?;
        let cfg = Self::parse(&text, &p)?;
        Ok((cfg, text))
    }

    /// Parses and validates configuration text; `path` names it in errors.
    pub fn parse(text: &str, path: &str) -> Result<Self, ConfigError> {
        let paths = line_paths(text);
        let cfg: RunConfig = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map_or((0, 0), |s| line_col(text, s.start));
            let message = e.message().trim().to_string();
            let mut field = paths.get(line.wrapping_sub(1)).cloned().unwrap_or_default();
            // "missing field `token`" points at the table that lacks it: name the field in it.
            if let Some(missing) = message
                .strip_prefix("missing field `")
                .and_then(|m| m.split('`').next())
            {
                field = if field.is_empty() {
                    missing.to_string()
                } else {
                    format!("{field}.{missing}")
                };
            }
            // "unknown field `wq`" in a tagged table points at the table (or the array of tables):
            // name the key itself, the first one spelt so at or after that point.
            let mut at = (line, column);
            if let Some(unknown) = message
                .strip_prefix("unknown field `")
                .and_then(|m| m.split('`').next())
                && let Some(i) = (line.saturating_sub(1)..paths.len()).find(|&i| {
                    paths[i].rsplit('.').next() == Some(unknown)
                        && paths.get(i.wrapping_sub(1)) != Some(&paths[i])
                })
            {
                field.clone_from(&paths[i]);
                at = (i + 1, 1);
            }
            ConfigError::Parse {
                path: path.into(),
                line: at.0,
                column: at.1,
                field,
                message,
            }
        })?;
        let mut bad_floats = Vec::new();
        if let Ok(table) = toml::from_str::<toml::Table>(text) {
            non_finite("", &toml::Value::Table(table), &mut bad_floats);
        }
        if let Some(field) = bad_floats.first() {
            return Err(ConfigError::Invalid {
                path: path.into(),
                line: line_of(&paths, field),
                field: field.clone(),
                message: "not a finite number (nan and inf are not accepted anywhere)".into(),
            });
        }
        cfg.validate(path, &paths)?;
        Ok(cfg)
    }

    fn validate(&self, path: &str, paths: &[String]) -> Result<(), ConfigError> {
        let bad = |field: &str, message: String| ConfigError::Invalid {
            path: path.into(),
            line: line_of(paths, field),
            field: field.into(),
            message,
        };
        if self.run.token == 0 {
            return Err(bad(
                "run.token",
                "0 is refused: it is the default of an unset field (a zero-initialised message carries it); pick a non-zero token (controller-rt's run.token)".into(),
            ));
        }
        let t = &self.task;
        if t.horizon == 0 || t.horizon > shared_types::MAX_T {
            return Err(bad(
                "task.horizon",
                format!("{} is not in 1..={}", t.horizon, shared_types::MAX_T),
            ));
        }
        if !(t.dt.is_finite() && t.dt > 0.0) {
            return Err(bad(
                "task.dt",
                format!("{} is not a positive time step [s]", t.dt),
            ));
        }
        if t.joints == 0 || t.joints > shared_types::MAX_DU {
            return Err(bad(
                "task.joints",
                format!("{} is not in 1..={}", t.joints, shared_types::MAX_DU),
            ));
        }
        if t.state.is_empty() || t.dx() > shared_types::MAX_DX {
            return Err(bad(
                "task.state",
                format!("dX = {} is not in 1..={}", t.dx(), shared_types::MAX_DX),
            ));
        }
        let has_ee = t
            .state
            .iter()
            .any(|b| matches!(b, StateBlock::EePoints | StateBlock::EePointVelocities));
        if has_ee && t.ee_points.is_empty() {
            return Err(bad(
                "task.ee_points",
                "the state has end-effector blocks but no points are given".into(),
            ));
        }
        if let Some(l) = &t.action_limits
            && (l.len() != t.joints || l.iter().any(|v| !(v.is_finite() && *v > 0.0)))
        {
            return Err(bad(
                "task.action_limits",
                format!("need {} positive limits, got {l:?}", t.joints),
            ));
        }
        if let Some(l) = &t.velocity_limits
            && (l.len() != t.joints || l.iter().any(|v| !(v.is_finite() && *v > 0.0)))
        {
            return Err(bad(
                "task.velocity_limits",
                format!("need {} positive limits [rad/s], got {l:?}", t.joints),
            ));
        }
        if shared_types::link::validate_prefix(&self.run.prefix).is_err() {
            return Err(bad(
                "run.prefix",
                format!(
                    "{:?}: expected 1-64 characters of A-Z a-z 0-9 _ - separated by '/'",
                    self.run.prefix
                ),
            ));
        }
        if self.run.iterations == 0 {
            return Err(bad("run.iterations", "must be at least 1".into()));
        }
        if self.run.samples_per_iteration < 2 {
            return Err(bad(
                "run.samples_per_iteration",
                "the dynamics fit needs at least 2 episodes".into(),
            ));
        }
        if !(self.run.episode_timeout_s > 0.0 && self.run.episode_timeout_s <= MAX_TIMEOUT_S) {
            return Err(bad(
                "run.episode_timeout_s",
                format!("must be in (0, {MAX_TIMEOUT_S}] [s]"),
            ));
        }
        if self.conditions.is_empty() {
            return Err(bad(
                "conditions",
                "at least one [[conditions]] table is needed".into(),
            ));
        }
        for (i, c) in self.conditions.iter().enumerate() {
            if c.reset_q.len() != t.joints {
                return Err(bad(
                    &format!("conditions[{i}].reset_q"),
                    format!("need {} joint positions", t.joints),
                ));
            }
            if let Some(q) = &c.target_q
                && q.len() != t.joints
            {
                return Err(bad(
                    &format!("conditions[{i}].target_q"),
                    format!("need {} joint positions", t.joints),
                ));
            }
            if let Some(e) = &c.target_ee
                && e.len() != 3 * t.ee_points.len().max(1)
            {
                return Err(bad(
                    &format!("conditions[{i}].target_ee"),
                    format!(
                        "need {} coordinates (3 per point)",
                        3 * t.ee_points.len().max(1)
                    ),
                ));
            }
        }
        // The plant (its kinematics and the baseline need it), its joint count, and the joint
        // positions of the conditions against its position limits.
        {
            use sim_plant::plant::Plant;
            let plant = sim_plant::any::AnyPlant::from_name(&t.plant, None)
                .map_err(|e| bad("task.plant", format!("{:?}: {e}", t.plant)))?;
            if plant.nq() != t.joints {
                return Err(bad(
                    "task.joints",
                    format!("{}: the plant {:?} has {}", t.joints, t.plant, plant.nq()),
                ));
            }
            let limits = &plant.limits().position;
            for (i, c) in self.conditions.iter().enumerate() {
                let qs = [
                    ("reset_q", Some(&c.reset_q)),
                    ("target_q", c.target_q.as_ref()),
                ];
                for (key, q) in qs {
                    let Some(q) = q else { continue };
                    for (j, (v, lim)) in q.iter().zip(limits).enumerate() {
                        if let Some([lo, hi]) = lim
                            && !(lo..=hi).contains(&v)
                        {
                            return Err(bad(
                                &format!("conditions[{i}].{key}"),
                                format!(
                                    "joint {j}: {v} is outside the plant's position limits [{lo}, {hi}]"
                                ),
                            ));
                        }
                    }
                }
            }
        }
        // The initial controller's numbers: a zero or negative noise variance or stiffness makes
        // no positive-definite controller and would fail only when the run starts.
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("{v} must be a finite number > 0")))
            }
        };
        let non_negative = |field: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("{v} must be a finite number ≥ 0")))
            }
        };
        match &self.initial_controller {
            InitialController::Lqr {
                init_var,
                stiffness,
                stiffness_vel,
                final_weight,
                init_gains,
                init_acc,
            } => {
                for (field, v) in [
                    ("initial_controller.init_gains", init_gains),
                    ("initial_controller.init_acc", init_acc),
                ] {
                    if let Some(v) = v
                        && v.len() != t.joints
                    {
                        return Err(bad(
                            field,
                            format!("need {} values (one per joint), got {}", t.joints, v.len()),
                        ));
                    }
                }
                positive("initial_controller.init_var", *init_var)?;
                positive("initial_controller.stiffness", *stiffness)?;
                non_negative("initial_controller.stiffness_vel", *stiffness_vel)?;
                positive("initial_controller.final_weight", *final_weight)?;
            }
            InitialController::Pd {
                init_var,
                pos_gains,
                vel_gains_mult,
            } => {
                positive("initial_controller.init_var", *init_var)?;
                non_negative("initial_controller.pos_gains", *pos_gains)?;
                non_negative("initial_controller.vel_gains_mult", *vel_gains_mult)?;
            }
        }
        if self.cost.terms.is_empty() {
            return Err(bad("cost.terms", "at least one cost term is needed".into()));
        }
        for (i, term) in self.cost.terms.iter().enumerate() {
            let f = |s: &str| format!("cost.terms[{i}].{s}");
            match term {
                CostTerm::Action { wu, .. } if wu.len() != t.du() => {
                    return Err(bad(&f("wu"), format!("need {} weights", t.du())));
                }
                CostTerm::State { block, wp, .. } => {
                    if t.block_start(*block).is_none() {
                        return Err(bad(&f("block"), format!("{block:?} is not in task.state")));
                    }
                    if wp.len() != t.block_size(*block) {
                        return Err(bad(
                            &f("wp"),
                            format!("need {} weights", t.block_size(*block)),
                        ));
                    }
                }
                CostTerm::EndEffector { wp, .. } => {
                    if wp.len() != 3 * t.ee_points.len().max(1) {
                        return Err(bad(
                            &f("wp"),
                            format!("need {} weights", 3 * t.ee_points.len().max(1)),
                        ));
                    }
                    if self.conditions.iter().any(|c| c.target_ee.is_none()) {
                        return Err(bad(
                            &f("kind"),
                            "every condition needs target_ee for this term".into(),
                        ));
                    }
                }
                _ => {}
            }
        }
        if !(self.run.heartbeat_timeout_s > 0.0 && self.run.heartbeat_timeout_s <= MAX_TIMEOUT_S) {
            return Err(bad(
                "run.heartbeat_timeout_s",
                format!("must be in (0, {MAX_TIMEOUT_S}] [s]"),
            ));
        }
        let a = &self.algorithm;
        for (field, v) in [
            ("algorithm.kl_step", a.kl_step),
            ("algorithm.min_step_mult", a.min_step_mult),
            ("algorithm.eta0", a.eta0),
        ] {
            if v <= 0.0 {
                return Err(bad(field, format!("{v} must be > 0")));
            }
        }
        if let Some(v) = a.max_feedback
            && !(v > 0.0 && v.is_finite())
        {
            return Err(bad(
                "algorithm.max_feedback",
                format!("{v} must be a finite number > 0"),
            ));
        }
        if a.min_step_mult > a.max_step_mult {
            return Err(bad(
                "algorithm.max_step_mult",
                format!(
                    "{} is below min_step_mult = {}",
                    a.max_step_mult, a.min_step_mult
                ),
            ));
        }
        let d = &self.dynamics;
        if d.regularization < 0.0 {
            return Err(bad("dynamics.regularization", "must be ≥ 0".into()));
        }
        for (field, v, min) in [
            ("dynamics.max_clusters", d.max_clusters, 1),
            (
                "dynamics.min_samples_per_cluster",
                d.min_samples_per_cluster,
                1,
            ),
            ("dynamics.max_samples", d.max_samples, 2),
        ] {
            if v < min {
                return Err(bad(field, format!("{v} must be ≥ {min}")));
            }
        }
        if a.plan_iterations == 0 || a.plan_iterations > 1000 {
            return Err(bad(
                "algorithm.plan_iterations",
                format!("{} is not in 1..=1000", a.plan_iterations),
            ));
        }
        let ds = &self.disturbance;
        if ds.tau.len() > t.joints
            || (ds.kind == DisturbanceKind::Impulse && ds.tau.len() != t.joints)
        {
            return Err(bad(
                "disturbance.tau",
                format!(
                    "need {} torques (one per joint), got {}",
                    t.joints,
                    ds.tau.len()
                ),
            ));
        }
        if ds.kind == DisturbanceKind::Impulse && ds.step as usize >= t.horizon {
            return Err(bad(
                "disturbance.step",
                format!("{} is not below the horizon {}", ds.step, t.horizon),
            ));
        }
        if !(ds.duration_s > 0.0 && ds.duration_s <= 1.0) {
            return Err(bad(
                "disturbance.duration_s",
                format!("{} is not in (0, 1] [s]", ds.duration_s),
            ));
        }
        if !(0.0..=20.0).contains(&ds.payload_kg) {
            return Err(bad(
                "disturbance.payload_kg",
                format!("{} is not in [0, 20] [kg]", ds.payload_kg),
            ));
        }
        for (field, w) in [
            ("mpc.action_trust", self.mpc.action_trust),
            ("mpc.state_trust", self.mpc.state_trust),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return Err(bad(field, format!("{w} is not a finite weight ≥ 0")));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const ARM: &str = r#"
[run]
token = 7
iterations = 10
samples_per_iteration = 5

[task]
plant = "arm2d"
horizon = 100
dt = 0.05
joints = 2
state = ["joint_positions", "joint_velocities", "ee_points"]
ee_points = [[0.0, 0.0, 0.0]]

[[conditions]]
reset_q = [2.356194490192345, 1.5707963267948966]
target_q = [0.0, 0.0]

[initial_controller]
kind = "lqr"
init_var = 0.1
stiffness = 0.01
init_gains = [0.0, 0.0]

[[cost.terms]]
kind = "action"
weight = 1e-5
wu = [1.0, 1.0]

[[cost.terms]]
kind = "state"
weight = 1.0
block = "joint_positions"
wp = [1.0, 1.0]
"#;

    #[test]
    fn parses_the_published_arm_scenario() {
        let c = RunConfig::parse(ARM, "arm.toml").unwrap();
        assert_eq!(c.task.dx(), 7);
        assert_eq!(c.task.block_start(StateBlock::EePoints), Some(4));
        assert_eq!(c.algorithm.kl_step, 0.2);
        assert_eq!(c.run.prefix, "armlearn");
    }

    #[test]
    fn a_typo_names_file_line_and_field() {
        let text = ARM.replace("samples_per_iteration = 5", "samples_per_iteraton = 5");
        let e = RunConfig::parse(&text, "arm.toml").unwrap_err().to_string();
        assert!(e.starts_with("arm.toml:"), "{e}");
        assert!(e.contains("samples_per_iteraton"), "{e}");
        let (line, _) = line_col(&text, text.find("samples_per_iteraton").unwrap());
        assert!(e.contains(&format!(":{line}:")), "{e}");
    }

    #[test]
    fn inconsistent_values_name_the_field() {
        let e = RunConfig::parse(&ARM.replace("wu = [1.0, 1.0]", "wu = [1.0]"), "a.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("cost.terms[0].wu"), "{e}");
        let e = RunConfig::parse(&ARM.replace("horizon = 100", "horizon = 0"), "a.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("task.horizon"), "{e}");
        let e = RunConfig::parse(
            &ARM.replace(
                "reset_q = [2.356194490192345, 1.5707963267948966]",
                "reset_q = [1.0]",
            ),
            "a.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("conditions[0].reset_q"), "{e}");
    }

    #[test]
    fn wrong_type_is_reported_with_its_line() {
        let e = RunConfig::parse(
            &ARM.replace("iterations = 10", "iterations = \"ten\""),
            "a.toml",
        )
        .unwrap_err();
        match e {
            ConfigError::Parse { line, message, .. } => {
                assert!(line > 1);
                assert!(!message.is_empty());
            }
            other => panic!("{other}"),
        }
    }

    #[test]
    fn a_wrong_type_names_the_field() {
        let text = ARM.replace("iterations = 10", "iterations = \"ten\"");
        let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
        let line = text.lines().position(|l| l.contains("\"ten\"")).unwrap() + 1;
        assert!(
            e.starts_with(&format!("a.toml:{line}:")) && e.contains("field `run.iterations`"),
            "{e}"
        );
    }

    #[test]
    fn token_0_is_refused_naming_file_line_and_field() {
        let text = ARM.replace("token = 7\n", "token = 0\n");
        let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
        let line = text.lines().position(|l| l == "token = 0").unwrap() + 1;
        assert!(
            e.starts_with(&format!("a.toml:{line}: field `run.token`"))
                && e.contains("0 is refused"),
            "{e}"
        );
    }

    #[test]
    fn a_missing_field_is_named_with_its_table() {
        let e = RunConfig::parse(&ARM.replace("token = 7\n", ""), "a.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("field `run.token`"), "{e}");
    }

    #[test]
    fn a_field_in_the_second_array_table_is_named_with_its_index() {
        let text = ARM.replace("wp = [1.0, 1.0]", "wp = [1.0, 1.0]\nwq = 2");
        let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
        assert!(e.contains("field `cost.terms[1].wq`"), "{e}");
    }

    #[test]
    fn non_finite_numbers_are_rejected_with_their_line() {
        let text = ARM.replace("target_q = [0.0, 0.0]", "target_q = [0.0, nan]");
        let e = RunConfig::parse(&text, "a.toml").unwrap_err();
        let line = text.lines().position(|l| l.contains("nan")).unwrap() + 1;
        match &e {
            ConfigError::Invalid { line: l, field, .. } => {
                assert_eq!(
                    (*l, field.as_str()),
                    (line, "conditions[0].target_q[1]"),
                    "{e}"
                );
            }
            other => panic!("{other}"),
        }
        let e = RunConfig::parse(
            &ARM.replace(
                "samples_per_iteration = 5",
                "samples_per_iteration = 5\nheartbeat_timeout_s = inf",
            ),
            "a.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("run.heartbeat_timeout_s"), "{e}");
    }

    #[test]
    fn initial_controller_values_that_fail_at_run_time_are_refused_with_their_line() {
        for (from, to, field) in [
            (
                "init_var = 0.1",
                "init_var = 0.0",
                "initial_controller.init_var",
            ),
            (
                "init_var = 0.1",
                "init_var = -1.0",
                "initial_controller.init_var",
            ),
            (
                "stiffness = 0.01",
                "stiffness = -0.01",
                "initial_controller.stiffness",
            ),
        ] {
            let text = ARM.replace(from, to);
            let line = text.lines().position(|l| l == to).unwrap() + 1;
            let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
            assert!(
                e.starts_with(&format!("a.toml:{line}: field `{field}`")),
                "{to}: {e}"
            );
        }
        // Found by config_fuzz: a guessed gain per joint, of which an empty list gave none, and
        // the run's start panicked indexing it.
        let text = ARM.replace("init_gains = [0.0, 0.0]", "init_gains = []");
        let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
        assert!(e.contains("field `initial_controller.init_gains`"), "{e}");
        // A small positive variance is fine.
        let text = ARM.replace("init_var = 0.1", "init_var = 1e-3");
        assert!(RunConfig::parse(&text, "a.toml").is_ok());
    }

    #[test]
    fn joint_positions_outside_the_plants_limits_are_refused() {
        // The point mass moves within its walls, x in [-20, 20] m and y in [0, 40] m.
        const PM: &str = include_str!("../../config/learn_pointmass.toml");
        assert!(RunConfig::parse(PM, "p.toml").is_ok());
        for (from, to, field, what) in [
            (
                "reset_q = [0.0, 5.0]",
                "reset_q = [0.0, -5.0]",
                "conditions[0].reset_q",
                "joint 1: -5 is outside",
            ),
            (
                "target_q = [5.0, 20.0]",
                "target_q = [25.0, 20.0]",
                "conditions[0].target_q",
                "joint 0: 25 is outside",
            ),
        ] {
            let text = PM.replace(from, to);
            let line = text.lines().position(|l| l == to).unwrap() + 1;
            let e = RunConfig::parse(&text, "p.toml").unwrap_err().to_string();
            assert!(
                e.starts_with(&format!("p.toml:{line}: field `{field}`")) && e.contains(what),
                "{to}: {e}"
            );
        }
    }

    #[test]
    fn an_invalid_value_names_its_line() {
        let text = ARM.replace("horizon = 100", "horizon = 0");
        let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
        let line = text
            .lines()
            .position(|l| l.contains("horizon = 0"))
            .unwrap()
            + 1;
        assert!(
            e.starts_with(&format!("a.toml:{line}: field `task.horizon`")),
            "{e}"
        );
    }

    #[test]
    fn the_algorithm_kind_parses_defaults_to_gps_and_an_unknown_one_is_named() {
        assert_eq!(
            RunConfig::parse(ARM, "a.toml").unwrap().algorithm.kind,
            AlgorithmKind::Gps
        );
        for kind in AlgorithmKind::ALL {
            let text = format!("{ARM}\n[algorithm]\nkind = \"{}\"\n", kind.name());
            let c = RunConfig::parse(&text, "a.toml").unwrap();
            assert_eq!(c.algorithm.kind, kind);
            // The other fields keep their published values.
            assert_eq!(
                (c.algorithm.kl_step, c.algorithm.plan_iterations),
                (0.2, 20)
            );
            assert_eq!(AlgorithmKind::from_name(kind.name()), Some(kind));
        }
        let text = format!("{ARM}\n[algorithm]\nkind = \"mbrl-v2\"\n");
        let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
        let line = text.lines().position(|l| l.contains("mbrl-v2")).unwrap() + 1;
        assert!(
            e.starts_with(&format!("a.toml:{line}:"))
                && e.contains("field `algorithm.kind`")
                && e.contains("mbrl-v0.5"),
            "{e}"
        );
        let text = format!("{ARM}\n[algorithm]\nplan_iterations = 0\n");
        let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
        assert!(e.contains("field `algorithm.plan_iterations`"), "{e}");
    }

    #[test]
    fn the_disturbance_is_validated_naming_its_field() {
        let c = RunConfig::parse(ARM, "a.toml").unwrap();
        assert_eq!(c.disturbance.kind, DisturbanceKind::None);
        let ok = format!(
            "{ARM}\n[disturbance]\nkind = \"impulse\"\nstep = 40\nduration_s = 0.2\ntau = [1.0, 2.0]\n"
        );
        let c = RunConfig::parse(&ok, "a.toml").unwrap();
        assert_eq!(
            (
                c.disturbance.kind,
                c.disturbance.step,
                c.disturbance.tau.len()
            ),
            (DisturbanceKind::Impulse, 40, 2)
        );
        for (from, to, field) in [
            ("tau = [1.0, 2.0]", "tau = [1.0]", "disturbance.tau"),
            ("step = 40", "step = 100", "disturbance.step"),
            (
                "duration_s = 0.2",
                "duration_s = 0.0",
                "disturbance.duration_s",
            ),
            (
                "duration_s = 0.2",
                "duration_s = 2.0",
                "disturbance.duration_s",
            ),
            ("kind = \"impulse\"", "kind = \"push\"", "disturbance.kind"),
        ] {
            let text = ok.replace(from, to);
            let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
            assert!(e.contains(&format!("field `{field}`")), "{to}: {e}");
        }
        let text = format!("{ARM}\n[disturbance]\nkind = \"payload\"\npayload_kg = 25.0\n");
        let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
        assert!(e.contains("field `disturbance.payload_kg`"), "{e}");
        // A payload needs no torques.
        let text = format!("{ARM}\n[disturbance]\nkind = \"payload\"\n");
        assert!(RunConfig::parse(&text, "a.toml").is_ok());
    }

    #[test]
    fn the_mpc_trust_region_defaults_and_refuses_a_negative_weight_naming_it() {
        let c = RunConfig::parse(ARM, "a.toml").unwrap();
        assert_eq!((c.mpc.action_trust, c.mpc.state_trust), (0.1, 0.01));
        let text = format!("{ARM}\n[mpc]\naction_trust = 0.0\nstate_trust = 0.5\n");
        let c = RunConfig::parse(&text, "a.toml").unwrap();
        assert_eq!(c.mpc.trust_weights().state, 0.5);
        assert!(!c.mpc.trust_weights().is_zero());
        for (text, field) in [
            ("action_trust = -0.1", "mpc.action_trust"),
            ("state_trust = -1.0", "mpc.state_trust"),
            ("trust = 1.0", "trust"),
        ] {
            let text = format!("{ARM}\n[mpc]\n{text}\n");
            let e = RunConfig::parse(&text, "a.toml").unwrap_err().to_string();
            assert!(e.contains(field), "{text}: {e}");
        }
    }

    #[test]
    fn an_unreadable_file_says_so_once() {
        let e = RunConfig::load(Path::new("/nonexistent/run.toml"))
            .unwrap_err()
            .to_string();
        assert_eq!(e.matches("No such file").count(), 1, "{e}");
    }

    #[test]
    fn a_position_inside_a_multibyte_character_does_not_panic() {
        assert_eq!(line_col("é\nx", 1), (1, 1));
    }
}
