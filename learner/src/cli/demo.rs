//! `learner demo [--plant arm2d|pointmass|jaco2] [--iterations N] [--run-dir DIR] [--clock
//! sim|wall]`: the whole system in one command — starts `sim-plant serve` and `controller-rt`,
//! runs the learning loop, stops them, writes the report.
//!
//! The configurations are built in (the files in `config/`, with a trust token and a private
//! iceoryx2 prefix per run) and written into the run directory with `run.json` (how the run was
//! made, [`crate::run_info`]), so a run can be repeated by hand or by `learner replay`. The two
//! other programs are looked up beside this executable; when they are missing and the demo runs
//! under `cargo run`, it builds them first.
//!
//! Two clocks ([`Clock`]). `sim` (the default): simulated time, the plant (`sim-plant serve
//! --clock sim`) is the clock of a lockstep with `controller-rt --clock sim`, the run goes as fast
//! as the CPU allows and a seed fixes it, to the bit: the trust token is derived from the seed
//! ([`sim_token`]), so two runs of one seed send the same messages. `wall`: real time, times
//! `--time-scale`, with a fresh token per run; how the host schedules the three processes then
//! moves the arm too.
//!
//! The children die with the demo (`PR_SET_PDEATHSIG`), and one that exits while the learning
//! loop runs stops the run within about a second ([`ProcessExited`]), leaving the run directory
//! resumable.

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, bail};

use super::UsageError;
use crate::config::{AlgorithmKind, DisturbanceKind, RunConfig};
use crate::run::{RunOptions, run as run_loop};
use crate::run_info::{RUN_INFO_VERSION, RunInfo};
use crate::rundir::Summary;

/// Arguments of `learner demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    /// The plant and its built-in scenario.
    #[arg(long, value_enum, default_value_t = DemoPlant::Jaco2)]
    pub plant: DemoPlant,
    /// Learning iterations (default: the scenario's).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// The run directory (default: runs/demo-<plant>-<unix time>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// `sim`: simulated time, plant and controller in lockstep, as fast as the CPU allows, fixed
    /// by the seed; `wall`: real time, times --time-scale.
    #[arg(long, value_enum, default_value_t = Clock::Sim)]
    pub clock: Clock,
    /// With --clock wall: simulated seconds per wall second (plant and controller together; 1 =
    /// real time; default: 2 for jaco2, as its hil test runs it, 5 for the Box2D scenarios).
    #[arg(long)]
    pub time_scale: Option<f64>,
    /// Plant periods a command waits before the plant applies it, 0 to 100 (`sim-plant serve
    /// --command-delay`; default: the plant's, 1 for jaco2, the real arm's one-cycle delay, and 0
    /// for the Box2D worlds; with --clock wall only when given).
    #[arg(long, value_name = "PERIODS")]
    pub command_delay: Option<u32>,
    /// Seed of the run (exploration noise, the prior's EM); default: the scenario's.
    #[arg(long)]
    pub seed: Option<u64>,
    /// The learning algorithm, the lectures' progression: `mbrl-v0.5` (a global model fitted
    /// once on the initial controller's episodes, its iLQR plan run), `mbrl-v1.0` (refitted on
    /// all data and re-planned every iteration), `mpc` (v1.0 with every episode re-planned each
    /// step by the MPC process), `gps` (guided policy search; `[algorithm] kind` of the run's
    /// configuration).
    #[arg(long, value_enum, default_value_t = AlgorithmKind::Gps)]
    pub algorithm: AlgorithmKind,
    /// After learning, evaluate the last policy disturbed, alone and with MPC, beside the
    /// undisturbed episodes (`[disturbance]` of the scenario's configuration: an impulse
    /// mid-episode, or a payload at the end effector). The Jaco 2 scenario only: the Box2D ones
    /// are velocity servos.
    #[arg(long, value_enum)]
    pub disturbance: Option<DisturbanceKind>,
    /// Skip the known-model baseline (its summary keys are then null).
    #[arg(long)]
    pub no_baseline: bool,
    /// The model MPC plans on: `learned` (the run's learned model) or `true` (the simulator's
    /// own model, analytic derivatives: the yardstick).
    #[arg(long, value_enum, default_value_t = crate::mpc::ModelKind::Learned)]
    pub mpc_model: crate::mpc::ModelKind,
}

/// Where a demo's time comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Clock {
    /// Simulated time: the plant is the clock of a lockstep with the controller.
    Sim,
    /// Real time (times the time scale).
    Wall,
}

impl Clock {
    /// The name used on the command line and in `run.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Wall => "wall",
        }
    }
}

/// The plants `learner demo` has a built-in scenario for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DemoPlant {
    /// The Kinova Jaco 2's reach (6 joints, torque control).
    Jaco2,
    /// The published Box2D two-link arm.
    Arm2d,
    /// The published Box2D point mass (velocity control).
    Pointmass,
}

impl DemoPlant {
    /// The name used on the command line and in file names.
    pub fn name(self) -> &'static str {
        match self {
            Self::Jaco2 => "jaco2",
            Self::Arm2d => "arm2d",
            Self::Pointmass => "pointmass",
        }
    }
}

/// A finished demo run.
#[derive(Debug, Clone)]
pub struct DemoOutcome {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Its `summary.json`.
    pub summary: Summary,
    /// Its `report.md`.
    pub report: PathBuf,
}

/// `sim-plant` or `controller-rt` exited while the demo ran it: exits 1. The message says how
/// it exited and how to resume the run.
#[derive(Debug, thiserror::Error)]
#[error("{name} {how} {when}; {resume}")]
pub struct ProcessExited {
    /// `sim-plant` or `controller-rt`.
    pub name: &'static str,
    /// How: `exited with code 1`, `was killed by signal 9 (SIGKILL)`.
    pub how: String,
    /// When: at start, while the learning loop ran, after it.
    pub when: &'static str,
    /// What the run directory holds and how to go on.
    pub resume: String,
}

/// The trust token of a lockstep run of `seed`: SplitMix64 of the seed, masked to 62 bits (the
/// configurations take 0 ..= 2^63 - 1), never 0. Two runs of one seed send identical messages.
pub fn sim_token(seed: u64) -> u64 {
    let t = splitmix64(seed) & ((1 << 62) - 1);
    if t == 0 { 1 } else { t }
}

/// The first output of SplitMix64 (Steele, Lea and Flood 2014; Vigna's `splitmix64.c`) seeded
/// with `x`.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

struct Scenario {
    learner: &'static str,
    controller: &'static str,
    plant_args: &'static [&'static str],
    /// `sim-plant serve --config` file, written into the run directory.
    plant_config: Option<&'static str>,
    /// The time scale without `--time-scale`.
    time_scale: f64,
    /// `sim-plant serve`'s command delay for the plant [plant periods] without
    /// `--command-delay`.
    command_delay: u32,
}

fn scenario(plant: DemoPlant) -> Scenario {
    match plant {
        DemoPlant::Arm2d => Scenario {
            learner: include_str!("../../../config/learn_arm2d.toml"),
            controller: include_str!("../../../config/arm2d.toml"),
            plant_args: &["--plant", "arm2d"],
            plant_config: None,
            time_scale: 5.0,
            command_delay: 0,
        },
        DemoPlant::Pointmass => Scenario {
            learner: include_str!("../../../config/learn_pointmass.toml"),
            controller: include_str!("../../../config/pointmass.toml"),
            plant_args: &["--plant", "pointmass", "--mode", "velocity_set"],
            plant_config: None,
            time_scale: 5.0,
            command_delay: 0,
        },
        DemoPlant::Jaco2 => Scenario {
            learner: include_str!("../../../config/learn_jaco2.toml"),
            controller: include_str!("../../../config/jaco2.toml"),
            plant_args: &["--plant", "jaco2"],
            plant_config: Some(include_str!("../../../config/sim_jaco2.toml")),
            time_scale: 2.0,
            command_delay: 1,
        },
    }
}

/// `text` (a TOML file) with the first line `key = ...` (any indentation) replaced by
/// `key = value`.
pub fn set_key(text: &str, key: &str, value: &str) -> String {
    let mut done = false;
    text.lines()
        .map(|l| {
            if !done && l.trim_start().starts_with(&format!("{key} =")) {
                done = true;
                format!("{key} = {value}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

/// `text` (a TOML file) with `key = value` in `[table]`: the key's line replaced when the table
/// has it, else added after the table's header; the table appended when the text has none.
pub fn set_table_key(text: &str, table: &str, key: &str, value: &str) -> String {
    let header = format!("[{table}]");
    let mut out: Vec<String> = Vec::new();
    let (mut in_table, mut done, mut seen) = (false, false, false);
    for l in text.lines() {
        let t = l.trim_start();
        if t.starts_with('[') {
            if in_table && !done {
                // The table ends without the key: add it at its end.
                out.push(format!("{key} = {value}"));
                done = true;
            }
            in_table = t.trim_end() == header;
            seen |= in_table;
        } else if in_table && !done && t.starts_with(&format!("{key} =")) {
            out.push(format!("{key} = {value}"));
            done = true;
            continue;
        }
        out.push(l.to_string());
    }
    if in_table && !done {
        out.push(format!("{key} = {value}"));
    } else if !seen {
        out.push(String::new());
        out.push(header);
        out.push(format!("{key} = {value}"));
    }
    out.join("\n") + "\n"
}

fn sibling(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the learner executable")?;
    let dir = exe
        .parent()
        .context("the learner executable has no directory")?;
    Ok(dir.join(name))
}

/// Finds (or, under `cargo run`, builds) the plant and controller programs.
fn programs() -> anyhow::Result<(PathBuf, PathBuf)> {
    let (plant, ctrl) = (sibling("sim-plant")?, sibling("controller-rt")?);
    if plant.exists() && ctrl.exists() {
        return Ok((plant, ctrl));
    }
    let Ok(cargo) = std::env::var("CARGO") else {
        bail!(
            "{} or {} is missing: build them with `cargo build --release -p sim-plant -p controller-rt`",
            plant.display(),
            ctrl.display()
        );
    };
    let release = plant.parent().is_some_and(|d| d.ends_with("release"));
    tracing::info!("building sim-plant and controller-rt ...");
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "-p", "sim-plant", "-p", "controller-rt"]);
    if release {
        cmd.arg("--release");
    }
    let status = cmd.status().context("running cargo build")?;
    if !status.success() || !plant.exists() || !ctrl.exists() {
        bail!("building sim-plant and controller-rt failed");
    }
    Ok((plant, ctrl))
}

/// The largest `--command-delay` (`sim-plant serve`'s limit).
const MAX_COMMAND_DELAY: u32 = 100;

/// What a demo run starts, all decided before anything starts: the configurations, the
/// programs' arguments and the line that says which clock runs.
#[derive(Debug)]
struct Plan {
    /// The learner's configuration (text, as stored in the run directory) and parsed.
    learn_cfg: String,
    cfg: RunConfig,
    /// controller-rt's configuration, written to `DIR/controller.toml`.
    ctrl_cfg: String,
    /// `sim-plant serve`'s configuration file, if the scenario has one (`DIR/sim-plant.toml`).
    plant_cfg: Option<&'static str>,
    /// `sim-plant`'s arguments (from `serve` on) and controller-rt's.
    plant_args: Vec<String>,
    ctrl_args: Vec<String>,
    /// How the run was made.
    info: RunInfo,
    /// `jaco2: simulated time (lockstep, ...), seed 0` / `jaco2: wall clock, 2× real time, seed 0`.
    mode: String,
}

/// `text`'s `[table] key` as a number (a built-in configuration's).
fn toml_number(text: &str, table: &str, key: &str) -> anyhow::Result<f64> {
    let t: toml::Table = text.parse().context("a built-in configuration")?;
    let v = t.get(table).and_then(|s| s.get(key));
    v.and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        .with_context(|| format!("the built-in controller configuration has no {table}.{key}"))
}

/// Refuses a disturbance the scenario's plant cannot take: sim-plant refuses both kinds on a
/// velocity servo (the Box2D scenarios'), and saying so before the learning run beats failing
/// after it.
pub(crate) fn check_disturbance(
    plant: DemoPlant,
    disturbance: Option<DisturbanceKind>,
) -> Result<(), UsageError> {
    match disturbance {
        Some(d) if d != DisturbanceKind::None && plant != DemoPlant::Jaco2 => {
            Err(UsageError(format!(
                "--disturbance {}: the {} scenario's plant is a velocity servo (its commands are speeds), which takes no external torque and no payload; the Jaco 2 scenario (--plant jaco2) takes both",
                d.name(),
                plant.name()
            )))
        }
        _ => Ok(()),
    }
}

/// The run's plan in `dir` on iceoryx2 prefix `prefix`; `wall_token` is the wall clock's fresh
/// token. Bad flags are [`UsageError`]s.
fn plan(args: &DemoArgs, dir: &Path, prefix: &str, wall_token: u64) -> anyhow::Result<Plan> {
    let sc = scenario(args.plant);
    let plant_name = args.plant.name();
    if let Some(x) = args.time_scale
        && !(1.0..=100.0).contains(&x)
    {
        return Err(UsageError(format!("--time-scale {x}: expected 1 to 100")).into());
    }
    if let Some(d) = args.command_delay
        && d > MAX_COMMAND_DELAY
    {
        return Err(UsageError(format!(
            "--command-delay {d}: expected 0 to {MAX_COMMAND_DELAY} plant periods"
        ))
        .into());
    }
    if let (Clock::Sim, Some(x)) = (args.clock, args.time_scale) {
        return Err(UsageError(format!(
            "--time-scale {x} needs --clock wall: with --clock sim (the default) the plant is the clock and the run goes as fast as the CPU allows"
        ))
        .into());
    }
    check_disturbance(args.plant, args.disturbance)?;
    let mut learn_cfg = sc.learner.to_string();
    if let Some(seed) = args.seed {
        learn_cfg = set_key(&learn_cfg, "seed", &seed.to_string());
    }
    // Written into the run directory's config.toml, so that a resume runs as many.
    if let Some(n) = args.iterations {
        learn_cfg = set_key(&learn_cfg, "iterations", &n.to_string());
    }
    learn_cfg = set_table_key(
        &learn_cfg,
        "algorithm",
        "kind",
        &format!("\"{}\"", args.algorithm.name()),
    );
    if let Some(d) = args.disturbance {
        learn_cfg = set_table_key(
            &learn_cfg,
            "disturbance",
            "kind",
            &format!("\"{}\"", d.name()),
        );
    }
    let seed = RunConfig::parse(&learn_cfg, "built-in learner configuration")?
        .run
        .seed;
    let token = match args.clock {
        Clock::Sim => sim_token(seed),
        Clock::Wall => wall_token,
    };
    learn_cfg = set_key(&learn_cfg, "token", &token.to_string());
    let cfg = RunConfig::parse(&learn_cfg, "built-in learner configuration")?;
    let mut ctrl_cfg = set_key(sc.controller, "token", &token.to_string());

    let mut plant_args: Vec<String> = vec!["serve".into()];
    plant_args.extend(sc.plant_args.iter().map(|s| s.to_string()));
    if sc.plant_config.is_some() {
        plant_args.extend(["--config".into(), path_arg(&dir.join("sim-plant.toml"))]);
    }
    plant_args.extend(["--prefix".into(), prefix.to_string()]);
    // The plant refuses commands without the run's trust token (controller-rt stamps it).
    plant_args.extend(["--token".into(), token.to_string()]);
    let mut ctrl_args = vec![
        "--config".to_string(),
        path_arg(&dir.join("controller.toml")),
        "--prefix".into(),
        prefix.to_string(),
        "--summary".into(),
        path_arg(&dir.join("controller-summary.json")),
    ];
    let (mode, time_scale, command_delay) = match args.clock {
        Clock::Sim => {
            // The controller's configuration keeps its time scale (1) and stale-state limit: its
            // ticks come when the plant's do.
            let delay = args.command_delay.unwrap_or(sc.command_delay);
            let rate_hz = toml_number(sc.controller, "timing", "rate_hz")?;
            plant_args.extend([
                "--clock".into(),
                "sim".into(),
                "--tick-hz".into(),
                format!("{rate_hz}"),
                "--command-delay".into(),
                delay.to_string(),
            ]);
            ctrl_args.extend(["--clock".into(), "sim".into()]);
            let periods = if delay == 1 { "period" } else { "periods" };
            (
                format!(
                    "{plant_name}: simulated time (lockstep at {rate_hz} Hz, command delay {delay} plant {periods}), seed {seed}"
                ),
                None,
                Some(delay),
            )
        }
        Clock::Wall => {
            // The executor's stale-state limit scaled with the time scale (its ticks come
            // faster, the plant's scheduling jitter does not shrink).
            let time_scale = args.time_scale.unwrap_or(sc.time_scale);
            ctrl_cfg = set_key(&ctrl_cfg, "time_scale", &format!("{time_scale:.1}"));
            let stale = toml_number(sc.controller, "plant", "stale_ticks").unwrap_or(20.0);
            ctrl_cfg = set_key(
                &ctrl_cfg,
                "stale_ticks",
                &((stale * time_scale).ceil() as u64).to_string(),
            );
            plant_args.extend(["--time-scale".into(), format!("{time_scale}")]);
            if let Some(d) = args.command_delay {
                plant_args.extend(["--command-delay".into(), d.to_string()]);
            }
            (
                format!("{plant_name}: wall clock, {time_scale}× real time, seed {seed}"),
                Some(time_scale),
                None,
            )
        }
    };
    let mut mode = mode;
    if args.algorithm != AlgorithmKind::Gps {
        mode.push_str(&format!(", algorithm {}", args.algorithm.name()));
    }
    if let Some(d) = args.disturbance {
        mode.push_str(&format!(", disturbance {}", d.name()));
    }
    let info = RunInfo {
        format_version: RUN_INFO_VERSION,
        plant: plant_name.into(),
        clock: args.clock.name().into(),
        seed,
        iterations: args.iterations.unwrap_or(cfg.run.iterations),
        command_delay_periods: command_delay,
        resumed: false,
        time_scale,
        kernels: learner_core::cpu::active().name().into(),
        learner_version: env!("CARGO_PKG_VERSION").into(),
        algorithm: args.algorithm.name().into(),
        disturbance: args.disturbance.unwrap_or_default().name().into(),
        mpc_model: args.mpc_model.as_str().into(),
        no_baseline: args.no_baseline,
    };
    Ok(Plan {
        learn_cfg,
        cfg,
        ctrl_cfg,
        plant_cfg: sc.plant_config,
        plant_args,
        ctrl_args,
        info,
        mode,
    })
}

fn path_arg(p: &Path) -> String {
    p.display().to_string()
}

/// `a b c` of a program and its arguments, for a message.
fn command_line(exe: &str, args: &[String]) -> String {
    std::iter::once(exe)
        .chain(args.iter().map(String::as_str))
        .collect::<Vec<_>>()
        .join(" ")
}

/// A child program of the demo, its output in a log file of the run directory.
struct Proc {
    child: Child,
    name: &'static str,
    log: PathBuf,
}

impl Proc {
    /// Starts `exe` with `args`, stdout and stderr into `log`. The child gets SIGTERM when the
    /// thread that started it ends (`PR_SET_PDEATHSIG`; the demo starts its children from the
    /// thread that runs it), so a killed demo leaves no process behind.
    fn spawn(name: &'static str, exe: &Path, args: &[String], log: &Path) -> anyhow::Result<Self> {
        let out =
            std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone()?;
        let parent = std::process::id() as libc::pid_t;
        let mut cmd = Command::new(exe);
        cmd.args(args).stdin(Stdio::null()).stdout(out).stderr(err);
        // SAFETY: between fork and exec the closure calls only prctl(2) and getppid(2), which
        // are async-signal-safe, and allocates nothing.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The demo died before the prctl: nobody would stop this child.
                if libc::getppid() != parent {
                    return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
                }
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {}", exe.display()))?;
        Ok(Self {
            child,
            name,
            log: log.to_path_buf(),
        })
    }

    /// SIGTERM, then SIGKILL after 5 s.
    fn stop(&mut self) {
        if self.exited().is_some() {
            return;
        }
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: kill(2) on our own child, not yet reaped.
        unsafe { libc::kill(pid, libc::SIGTERM) };
        for _ in 0..500 {
            if self.exited().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        tracing::warn!("{} did not stop on SIGTERM; killing it", self.name);
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// How the child exited, if it did.
    fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.stop();
    }
}

/// `exited with code 1` / `was killed by signal 9 (SIGKILL)`.
fn describe_exit(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited with code {c}"),
        (None, Some(s)) => {
            let name = match s {
                libc::SIGKILL => " (SIGKILL)",
                libc::SIGTERM => " (SIGTERM)",
                libc::SIGINT => " (SIGINT)",
                libc::SIGSEGV => " (SIGSEGV)",
                libc::SIGABRT => " (SIGABRT)",
                libc::SIGBUS => " (SIGBUS)",
                _ => "",
            };
            format!("was killed by signal {s}{name}")
        }
        (None, None) => format!("exited ({status})"),
    }
}

/// The last `n` lines of the file `path` (what a child said last), or why there are none.
fn last_lines(path: &Path, n: usize) -> String {
    match std::fs::read(path) {
        Ok(bytes) => {
            let text = String::from_utf8_lossy(&bytes);
            let lines: Vec<&str> = text.lines().collect();
            let tail = &lines[lines.len().saturating_sub(n)..];
            if tail.is_empty() {
                "(it wrote nothing)".into()
            } else {
                tail.iter()
                    .map(|l| format!("  {l}"))
                    .collect::<Vec<_>>()
                    .join("\n")
            }
        }
        Err(e) => format!("(not readable: {e})"),
    }
}

/// A child's exit, seen by the [`Watcher`].
#[derive(Debug, Clone)]
struct Exit {
    name: &'static str,
    status: ExitStatus,
}

/// Watches the children from a thread while the learning loop runs: when one exits (unless the
/// demo itself was stopped by a signal), it logs which and how, with the last lines of its log,
/// and requests the shutdown that the learner's loops poll, so the run stops within about a
/// second.
struct Watcher {
    procs: Arc<Mutex<Vec<Proc>>>,
    done: Arc<AtomicBool>,
    exit: Arc<Mutex<Option<Exit>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Watcher {
    /// How often the children are polled.
    const PERIOD: Duration = Duration::from_millis(100);

    fn start(procs: Vec<Proc>, shutdown: &'static AtomicBool) -> Self {
        let procs = Arc::new(Mutex::new(procs));
        let done = Arc::new(AtomicBool::new(false));
        let exit = Arc::new(Mutex::new(None));
        let thread = {
            let (procs, done, exit) = (procs.clone(), done.clone(), exit.clone());
            std::thread::Builder::new()
                .name("demo-watcher".into())
                .spawn(move || watch(&procs, &done, &exit, shutdown))
                .ok()
        };
        if thread.is_none() {
            tracing::warn!(
                "no thread to watch sim-plant and controller-rt: a crash of either is noticed only by the learner's time-outs"
            );
        }
        Self {
            procs,
            done,
            exit,
            thread,
        }
    }

    /// Stops watching, then stops the children (SIGTERM); returns the exit seen while watching.
    fn stop(mut self) -> Option<Exit> {
        self.done.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Ok(mut procs) = self.procs.lock() {
            // controller-rt first: it leaves the lockstep before the plant goes.
            for p in procs.iter_mut().rev() {
                p.stop();
            }
        }
        self.exit.lock().ok().and_then(|e| e.clone())
    }
}

fn watch(
    procs: &Mutex<Vec<Proc>>,
    done: &AtomicBool,
    exit: &Mutex<Option<Exit>>,
    shutdown: &AtomicBool,
) {
    while !done.load(Ordering::SeqCst) {
        std::thread::sleep(Watcher::PERIOD);
        // The demo was stopped by a signal (Ctrl-C reaches the children too): their exit is
        // expected.
        if cli_common::stop_signal().is_some() {
            return;
        }
        let Ok(mut procs) = procs.lock() else {
            return;
        };
        for p in procs.iter_mut() {
            if let Some(status) = p.exited() {
                tracing::error!(
                    "{} (pid {}) {} while the learning loop ran; the last lines of {}:\n{}",
                    p.name,
                    p.child.id(),
                    describe_exit(status),
                    p.log.display(),
                    last_lines(&p.log, 12)
                );
                if let Ok(mut e) = exit.lock() {
                    *e = Some(Exit {
                        name: p.name,
                        status,
                    });
                }
                shutdown.store(true, Ordering::SeqCst);
                return;
            }
        }
    }
}

/// Runs `learner demo`: progress on stderr (see [`crate::progress`]), the report's path on stdout.
pub fn run(args: &DemoArgs, v: cli_common::Verbosity) -> anyhow::Result<()> {
    let out = run_demo(args, v)?;
    let s = &out.summary;
    tracing::info!(
        "done. cost {:.2} → {:.2} (noise-free {:.2}), final end-effector distance {:.4} m (noise-free {:.4} m), {:.1} s and {:.1} ms of learner time per iteration",
        s.mean_cost_first,
        s.mean_cost_last,
        s.noise_free_cost_last,
        s.final_ee_distance,
        s.noise_free_final_ee_distance,
        s.wall_s_per_iteration,
        s.learner_ms_per_iteration
    );
    println!("{}", out.report.display());
    Ok(())
}

/// A demo run as a library function (`learner demo`, `learner replay`): starts `sim-plant serve`
/// and `controller-rt` on the clock `args.clock`, writes `run.json` and the configurations into
/// the run directory, runs the learning loop and the report, and stops the programs.
///
/// Installs the SIGINT/SIGTERM handlers. Call it from a thread that outlives the run (the main
/// thread): the children get SIGTERM when the thread that started them ends. Errors: a bad flag
/// or a run directory that already holds a run is a [`UsageError`] (exit 2); SIGINT/SIGTERM an
/// [`super::Interrupted`] (exit 130); a child that exits before the end a [`ProcessExited`]
/// (exit 1; the process's shutdown flag stays set, so this process runs no other demo). Both
/// leave the run directory resumable.
pub fn run_demo(args: &DemoArgs, v: cli_common::Verbosity) -> anyhow::Result<DemoOutcome> {
    // The flag the learner's loops poll, before the handlers that set it (this order keeps
    // cli_common's handler, which also records the signal).
    let shutdown = shared_types::link::install_shutdown_handler();
    cli_common::install_signal_handlers();
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let plant_name = args.plant.name();
    let dir = args
        .run_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/demo-{plant_name}-{stamp}")));
    let wall_token = (stamp ^ (u64::from(std::process::id()) << 20)) & ((1 << 62) - 1);
    let prefix = format!("demo{}", std::process::id());
    let plan = plan(args, &dir, &prefix, wall_token)?;
    if dir.join("checkpoint.json").exists() {
        return Err(UsageError(format!(
            "--run-dir {}: already holds a run (checkpoint.json); resume it with `learner run --config {}/config.toml --run-dir {} --resume`, or pick another --run-dir",
            dir.display(),
            dir.display(),
            dir.display()
        ))
        .into());
    }
    let (plant_exe, ctrl_exe) = programs()?;
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    plan.info.write(&dir)?;
    let ctrl_path = dir.join("controller.toml");
    std::fs::write(&ctrl_path, &plan.ctrl_cfg)
        .with_context(|| format!("writing {}", ctrl_path.display()))?;
    if let Some(text) = plan.plant_cfg {
        let path = dir.join("sim-plant.toml");
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    let resume = format!(
        "the run directory is resumable: start `{}` and `{}`, and run `learner run --config {}/config.toml --run-dir {} --prefix {prefix} --resume`",
        command_line("sim-plant", &plan.plant_args),
        command_line("controller-rt", &plan.ctrl_args),
        dir.display(),
        dir.display()
    );

    tracing::info!("{}", plan.mode);
    let plant = Proc::spawn(
        "sim-plant",
        &plant_exe,
        &plan.plant_args,
        &dir.join("sim-plant.log"),
    )?;
    let ctrl = Proc::spawn(
        "controller-rt",
        &ctrl_exe,
        &plan.ctrl_args,
        &dir.join("controller-rt.log"),
    )?;
    tracing::info!(
        "sim-plant (pid {}) and controller-rt (pid {}) on prefix `{prefix}`; run directory {}",
        plant.child.id(),
        ctrl.child.id(),
        dir.display()
    );
    let mut procs = vec![plant, ctrl];
    std::thread::sleep(Duration::from_millis(300));
    for p in &mut procs {
        if let Some(status) = p.exited() {
            let how = describe_exit(status);
            tracing::error!(
                "{} {how} at start; the last lines of {}:\n{}",
                p.name,
                p.log.display(),
                last_lines(&p.log, 12)
            );
            return Err(ProcessExited {
                name: p.name,
                how,
                when: "at start",
                resume: format!("see {}", p.log.display()),
            }
            .into());
        }
    }
    // The MPC process, for the algorithm's planned episodes or the evaluation's (b) and (d); it
    // reads the configuration the run directory is given.
    let planner = if plan.cfg.needs_mpc() {
        let cfg_path = dir.join("config.toml");
        std::fs::write(&cfg_path, &plan.learn_cfg)
            .with_context(|| format!("writing {}", cfg_path.display()))?;
        let exe = std::env::current_exe().context("locating the learner executable")?;
        let p = crate::mpc::spawn_planner_with(
            &exe,
            &dir,
            &prefix,
            args.mpc_model,
            &["--config".into(), path_arg(&cfg_path)],
        )?;
        tracing::info!("learner mpc (pid {}) on prefix `{prefix}`", p.id());
        Some(p)
    } else {
        None
    };
    let watcher = Watcher::start(procs, shutdown);
    let opts = RunOptions {
        resume: false,
        prefix: Some(prefix),
        iterations: args.iterations,
        // The per-condition detail line (beside the progress's k/N, mean and ETA), unless -q.
        verbose: !v.quiet,
        skip_baseline: args.no_baseline,
        mpc: planner.is_some(),
    };
    let mut progress = crate::progress::Progress::stderr("learner demo", v.quiet);
    let result = run_loop(&plan.cfg, &plan.learn_cfg, &dir, &opts, &mut progress);
    drop(progress);
    let exit = watcher.stop();
    drop(planner);
    match (result, exit) {
        (Ok(summary), None) => {
            let report = super::report::write_report(&dir)?;
            Ok(DemoOutcome {
                run_dir: dir,
                summary,
                report,
            })
        }
        (Ok(_), Some(e)) => Err(ProcessExited {
            name: e.name,
            how: describe_exit(e.status),
            when: "before the demo stopped it",
            resume: format!(
                "the learning run itself finished (summary.json in {})",
                dir.display()
            ),
        }
        .into()),
        (Err(err), Some(e)) => {
            tracing::warn!("the learning loop stopped: {err}");
            Err(ProcessExited {
                name: e.name,
                how: describe_exit(e.status),
                when: "while the learning loop ran",
                resume,
            }
            .into())
        }
        (Err(crate::run::RunError::Client(crate::client::ClientError::Interrupted)), None) => {
            Err(super::Interrupted(resume).into())
        }
        (Err(e), None) => Err(e).with_context(|| format!("learning run in {}", dir.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The learner keeps its gains within the controller's bound only if both say the same.
    #[test]
    fn every_scenario_bounds_the_learners_gains_by_the_controllers() {
        for plant in [DemoPlant::Arm2d, DemoPlant::Pointmass, DemoPlant::Jaco2] {
            let s = scenario(plant);
            let cfg = crate::config::RunConfig::parse(s.learner, "learner.toml").unwrap();
            let ctrl: toml::Table = s.controller.parse().unwrap();
            let bound = ctrl["policy"]["max_feedback"].as_float();
            assert_eq!(cfg.algorithm.max_feedback, bound, "{plant:?}");
        }
    }

    /// `learner demo ARGS...` as clap parses it.
    fn parse(args: &[&str]) -> Result<DemoArgs, clap::Error> {
        #[derive(Debug, clap::Parser)]
        struct Cli {
            #[command(flatten)]
            demo: DemoArgs,
        }
        use clap::Parser;
        Cli::try_parse_from(std::iter::once("demo").chain(args.iter().copied())).map(|c| c.demo)
    }

    fn plan_of(args: &[&str], wall_token: u64) -> anyhow::Result<Plan> {
        plan(
            &parse(args).unwrap(),
            Path::new("/tmp/run"),
            "demo1",
            wall_token,
        )
    }

    /// The `[table] key` of a configuration text.
    fn key(text: &str, table: &str, key: &str) -> toml::Value {
        let t: toml::Table = text.parse().unwrap();
        t[table][key].clone()
    }

    fn usage_message(args: &[&str]) -> String {
        let e = plan_of(args, 7).unwrap_err();
        e.downcast_ref::<UsageError>()
            .unwrap_or_else(|| panic!("{args:?}: not a usage error: {e:#}"))
            .to_string()
    }

    #[test]
    fn the_token_of_a_seed_is_fixed_62_bits_and_never_0() {
        // SplitMix64's first output of seed 0 (splitmix64.c), masked to 62 bits.
        assert_eq!(splitmix64(0), 0xe220_a839_7b1d_cdaf);
        assert_eq!(sim_token(0), 0x2220_a839_7b1d_cdaf);
        assert_eq!(sim_token(5), sim_token(5));
        assert_ne!(sim_token(5), sim_token(6));
        for seed in [0, 1, 2, 42, u64::MAX] {
            let t = sim_token(seed);
            assert!(t > 0 && t < 1 << 62, "{seed}: {t}");
        }
        // The seed whose SplitMix64 output is 0 (its mixer maps 0 to 0) still gets a token.
        let zero = 0x9e37_79b9_7f4a_7c15u64.wrapping_neg();
        assert_eq!(splitmix64(zero), 0);
        assert_eq!(sim_token(zero), 1);
    }

    #[test]
    fn the_clock_is_simulated_unless_asked_for_the_wall() {
        assert_eq!(parse(&[]).unwrap().clock, Clock::Sim);
        assert_eq!(parse(&["--clock", "wall"]).unwrap().clock, Clock::Wall);
        assert!(parse(&["--clock", "moon"]).is_err());
    }

    #[test]
    fn a_time_scale_with_the_simulated_clock_is_a_usage_error_naming_both_flags() {
        for args in [
            &["--time-scale", "10"][..],
            &["--clock", "sim", "--time-scale", "2"],
        ] {
            let m = usage_message(args);
            assert!(m.contains("--time-scale") && m.contains("--clock"), "{m}");
        }
        // Out of range is said first, whatever the clock.
        assert_eq!(
            usage_message(&["--time-scale", "0"]),
            "--time-scale 0: expected 1 to 100"
        );
        let m = usage_message(&["--clock", "wall", "--command-delay", "101"]);
        assert!(
            m.starts_with("--command-delay 101: expected 0 to 100"),
            "{m}"
        );
    }

    #[test]
    fn lockstep_runs_the_plant_as_the_clock_at_the_controllers_rate() {
        let p = plan_of(&["--plant", "jaco2", "--seed", "3"], 7).unwrap();
        let joined = p.plant_args.join(" ");
        assert!(
            joined.ends_with("--clock sim --tick-hz 100 --command-delay 1"),
            "{joined}"
        );
        assert!(!joined.contains("--time-scale"), "{joined}");
        assert!(
            p.ctrl_args.join(" ").ends_with("--clock sim"),
            "{:?}",
            p.ctrl_args
        );
        // The controller keeps its time scale and stale-state limit; both get the seed's token.
        assert_eq!(
            key(&p.ctrl_cfg, "timing", "time_scale").as_float(),
            Some(1.0)
        );
        assert_eq!(
            key(&p.ctrl_cfg, "plant", "stale_ticks").as_integer(),
            Some(10)
        );
        let token = i64::try_from(sim_token(3)).unwrap();
        assert_eq!(key(&p.ctrl_cfg, "run", "token").as_integer(), Some(token));
        assert_eq!(p.cfg.run.token, sim_token(3));
        assert!(
            joined.contains(&format!("--token {} ", sim_token(3))),
            "the plant gets the run's token: {joined}"
        );
        assert_eq!(p.cfg.run.seed, 3);
        assert_eq!(
            (
                p.info.clock.as_str(),
                p.info.seed,
                p.info.command_delay_periods,
                p.info.time_scale
            ),
            ("sim", 3, Some(1), None)
        );
        assert_eq!(p.info.iterations, p.cfg.run.iterations);
        assert_eq!(
            p.mode,
            "jaco2: simulated time (lockstep at 100 Hz, command delay 1 plant period), seed 3"
        );
        // The Box2D worlds apply a command over the next period, as published; a flag overrides.
        let arm = plan_of(&["--plant", "arm2d", "--iterations", "4"], 7).unwrap();
        assert!(arm.plant_args.join(" ").ends_with("--command-delay 0"));
        assert_eq!(arm.info.iterations, 4);
        let arm = plan_of(&["--plant", "arm2d", "--command-delay", "2"], 7).unwrap();
        assert!(arm.plant_args.join(" ").ends_with("--command-delay 2"));
        assert_eq!(arm.info.command_delay_periods, Some(2));
    }

    #[test]
    fn two_lockstep_runs_of_one_seed_get_the_same_configurations() {
        // Another process (another fresh wall-clock token) changes nothing in lockstep.
        let (a, b) = (
            plan_of(&["--seed", "9"], 1).unwrap(),
            plan_of(&["--seed", "9"], 2).unwrap(),
        );
        assert_eq!((&a.learn_cfg, &a.ctrl_cfg), (&b.learn_cfg, &b.ctrl_cfg));
        let c = plan_of(&["--seed", "10"], 1).unwrap();
        assert_ne!(a.cfg.run.token, c.cfg.run.token);
    }

    #[test]
    fn the_wall_clock_runs_as_before_with_a_fresh_token() {
        let p = plan_of(&["--plant", "jaco2", "--clock", "wall"], 77).unwrap();
        let joined = p.plant_args.join(" ");
        assert!(
            joined.ends_with("--prefix demo1 --token 77 --time-scale 2"),
            "{joined}"
        );
        assert!(!joined.contains("--clock"), "{joined}");
        assert!(
            !p.ctrl_args.iter().any(|a| a == "--clock"),
            "{:?}",
            p.ctrl_args
        );
        assert_eq!(
            key(&p.ctrl_cfg, "timing", "time_scale").as_float(),
            Some(2.0)
        );
        assert_eq!(
            key(&p.ctrl_cfg, "plant", "stale_ticks").as_integer(),
            Some(20)
        );
        assert_eq!(key(&p.ctrl_cfg, "run", "token").as_integer(), Some(77));
        assert_eq!(p.cfg.run.token, 77);
        assert_eq!(
            (
                p.info.clock.as_str(),
                p.info.command_delay_periods,
                p.info.time_scale
            ),
            ("wall", None, Some(2.0))
        );
        assert_eq!(p.mode, "jaco2: wall clock, 2× real time, seed 0");
        let p = plan_of(
            &[
                "--plant",
                "pointmass",
                "--clock",
                "wall",
                "--time-scale",
                "10",
            ],
            1,
        )
        .unwrap();
        assert!(p.plant_args.join(" ").ends_with("--time-scale 10"));
        assert_eq!(
            key(&p.ctrl_cfg, "plant", "stale_ticks").as_integer(),
            Some(200)
        );
    }

    #[test]
    fn the_algorithm_and_the_disturbance_go_into_the_configuration_and_run_json() {
        let p = plan_of(&["--plant", "arm2d"], 7).unwrap();
        assert_eq!(p.cfg.algorithm.kind, AlgorithmKind::Gps);
        assert_eq!(p.cfg.disturbance.kind, DisturbanceKind::None);
        assert_eq!(
            (p.info.algorithm.as_str(), p.info.disturbance.as_str()),
            ("gps", "none")
        );
        // The Box2D scenarios' velocity servos take no disturbance: refused before the run.
        for plant in ["arm2d", "pointmass"] {
            for d in ["impulse", "payload"] {
                let e = plan_of(&["--plant", plant, "--disturbance", d], 7)
                    .err()
                    .unwrap();
                assert!(e.downcast_ref::<UsageError>().is_some(), "{e}");
                assert!(e.to_string().contains("velocity servo"), "{e}");
            }
            assert!(plan_of(&["--plant", plant, "--disturbance", "none"], 7).is_ok());
        }
        for plant in ["jaco2"] {
            for kind in AlgorithmKind::ALL {
                let p = plan_of(
                    &[
                        "--plant",
                        plant,
                        "--algorithm",
                        kind.name(),
                        "--disturbance",
                        "impulse",
                    ],
                    7,
                )
                .unwrap();
                assert_eq!(p.cfg.algorithm.kind, kind);
                assert_eq!(p.cfg.disturbance.kind, DisturbanceKind::Impulse);
                // The scenario's own [algorithm] values are kept.
                assert!(p.cfg.algorithm.max_feedback.is_some());
                assert_eq!(p.info.algorithm, kind.name());
                assert_eq!(p.info.disturbance, "impulse");
                // The text stored in the run directory says it too.
                let again = RunConfig::parse(&p.learn_cfg, "config.toml").unwrap();
                assert_eq!(again, p.cfg);
            }
        }
        let p = plan_of(&["--plant", "jaco2", "--disturbance", "payload"], 7).unwrap();
        assert_eq!(p.cfg.disturbance.kind, DisturbanceKind::Payload);
        assert!(p.mode.ends_with(", disturbance payload"), "{}", p.mode);
        assert!(parse(&["--algorithm", "mbrl-v2"]).is_err());
        assert!(parse(&["--disturbance", "push"]).is_err());
    }

    #[test]
    fn a_table_key_is_replaced_added_or_its_table_appended() {
        let t = "[a]\nkind = 1\n[b]\nkind = 2\nx = 3\n";
        assert_eq!(
            set_table_key(t, "b", "kind", "9"),
            "[a]\nkind = 1\n[b]\nkind = 9\nx = 3\n"
        );
        assert_eq!(
            set_table_key(t, "a", "y", "5"),
            "[a]\nkind = 1\ny = 5\n[b]\nkind = 2\nx = 3\n"
        );
        assert_eq!(set_table_key(t, "b", "y", "5"), format!("{t}y = 5\n"));
        assert_eq!(
            set_table_key(t, "c", "k", "1"),
            format!("{t}\n[c]\nk = 1\n")
        );
    }

    #[test]
    fn an_exit_is_told_by_its_code_or_signal() {
        assert_eq!(
            describe_exit(ExitStatus::from_raw(3 << 8)),
            "exited with code 3"
        );
        assert_eq!(
            describe_exit(ExitStatus::from_raw(libc::SIGKILL)),
            "was killed by signal 9 (SIGKILL)"
        );
    }

    #[test]
    fn the_last_lines_of_a_log_are_kept() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("x.log");
        std::fs::write(&p, "a\nb\nc\n").unwrap();
        assert_eq!(last_lines(&p, 2), "  b\n  c");
        std::fs::write(&p, "").unwrap();
        assert_eq!(last_lines(&p, 2), "(it wrote nothing)");
        assert!(last_lines(&d.path().join("none"), 2).starts_with("(not readable"));
    }

    /// The watcher's shutdown flag (a test's own, not the process's).
    static TEST_SHUTDOWN: AtomicBool = AtomicBool::new(false);

    #[test]
    fn a_child_that_exits_is_named_and_stops_the_run() {
        let d = tempfile::tempdir().unwrap();
        let sh = |name, script: &str, log: &str| {
            let args = vec!["-c".to_string(), script.to_string()];
            Proc::spawn(name, Path::new("/bin/sh"), &args, &d.path().join(log)).unwrap()
        };
        let procs = vec![
            sh("sim-plant", "sleep 20", "plant.log"),
            sh("controller-rt", "echo lockstep timeout; exit 3", "ctrl.log"),
        ];
        let w = Watcher::start(procs, &TEST_SHUTDOWN);
        let t0 = std::time::Instant::now();
        while !TEST_SHUTDOWN.load(Ordering::SeqCst) && t0.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(
            TEST_SHUTDOWN.load(Ordering::SeqCst),
            "the shutdown is requested"
        );
        let e = w.stop().expect("the exit is reported");
        assert_eq!(e.name, "controller-rt");
        assert_eq!(e.status.code(), Some(3));
        assert_eq!(
            last_lines(&d.path().join("ctrl.log"), 5),
            "  lockstep timeout"
        );
    }

    #[test]
    fn a_child_dies_with_the_thread_that_started_it() {
        let d = tempfile::tempdir().unwrap();
        let log = d.path().join("sleep.log");
        // The starting thread ends without stopping its child (as a killed demo would).
        let pid = std::thread::spawn(move || {
            let args = vec!["20".to_string()];
            let p = Proc::spawn("sleep", Path::new("/bin/sleep"), &args, &log).unwrap();
            let pid = p.child.id();
            std::mem::forget(p);
            pid
        })
        .join()
        .unwrap();
        let mut status = 0;
        // SAFETY: waitpid(2) on our own child; it exits within 20 s in any case.
        let got = unsafe { libc::waitpid(pid as libc::pid_t, &mut status, 0) };
        assert_eq!(got, pid as libc::pid_t);
        assert_eq!(
            describe_exit(ExitStatus::from_raw(status)),
            "was killed by signal 15 (SIGTERM)"
        );
    }
}
