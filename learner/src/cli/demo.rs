//! `learner demo [--plant arm2d|pointmass|jaco2] [--iterations N] [--run-dir DIR]`: the whole system
//! in one command — starts `sim-plant serve` and `controller-rt`, runs the learning loop, stops
//! them, writes the report.
//!
//! The configurations are built in (the files in `config/`, with a fresh trust token and a private
//! iceoryx2 prefix per run) and written into the run directory, so a run can be repeated by hand.
//! The two other programs are looked up beside this executable; when they are missing and the
//! demo runs under `cargo run`, it builds them first.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{Context, bail};

use crate::config::RunConfig;
use crate::run::{RunOptions, run as run_loop};

/// Arguments of `learner demo`.
#[derive(Debug, clap::Args)]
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
    /// Simulated seconds per wall second (plant and controller together; 1 = real time; default:
    /// 2 for jaco2, as its hil test runs it, 5 for the Box2D scenarios).
    #[arg(long)]
    pub time_scale: Option<f64>,
    /// Seed of the run (exploration noise, the prior's EM); default: the scenario's.
    #[arg(long)]
    pub seed: Option<u64>,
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

struct Scenario {
    learner: &'static str,
    controller: &'static str,
    plant_args: &'static [&'static str],
    /// `sim-plant serve --config` file, written into the run directory.
    plant_config: Option<&'static str>,
    /// The time scale without `--time-scale`.
    time_scale: f64,
}

fn scenario(plant: DemoPlant) -> Scenario {
    match plant {
        DemoPlant::Arm2d => Scenario {
            learner: include_str!("../../../config/learn_arm2d.toml"),
            controller: include_str!("../../../config/arm2d.toml"),
            plant_args: &["--plant", "arm2d"],
            plant_config: None,
            time_scale: 5.0,
        },
        DemoPlant::Pointmass => Scenario {
            learner: include_str!("../../../config/learn_pointmass.toml"),
            controller: include_str!("../../../config/pointmass.toml"),
            plant_args: &["--plant", "pointmass", "--mode", "velocity_set"],
            plant_config: None,
            time_scale: 5.0,
        },
        DemoPlant::Jaco2 => Scenario {
            learner: include_str!("../../../config/learn_jaco2.toml"),
            controller: include_str!("../../../config/jaco2.toml"),
            plant_args: &["--plant", "jaco2"],
            plant_config: Some(include_str!("../../../config/sim_jaco2.toml")),
            time_scale: 2.0,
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

struct Proc {
    child: Child,
    name: &'static str,
}

impl Proc {
    fn spawn(name: &'static str, exe: &Path, args: &[String], log: &Path) -> anyhow::Result<Self> {
        let out =
            std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone()?;
        let child = Command::new(exe)
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .with_context(|| format!("starting {}", exe.display()))?;
        Ok(Self { child, name })
    }

    /// SIGTERM, then SIGKILL after 5 s.
    fn stop(&mut self) {
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(pid, libc::SIGTERM) };
        for _ in 0..500 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        tracing::warn!("{} did not stop on SIGTERM; killing it", self.name);
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    fn exited(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if !self.exited() {
            self.stop();
        }
    }
}

/// Runs `learner demo`: progress on stderr (see [`crate::progress`]), the report's path on stdout.
pub fn run(args: &DemoArgs, v: cli_common::Verbosity) -> anyhow::Result<()> {
    cli_common::install_signal_handlers();
    let sc = scenario(args.plant);
    let plant_name = args.plant.name();
    let time_scale = args.time_scale.unwrap_or(sc.time_scale);
    if !(1.0..=100.0).contains(&time_scale) {
        return Err(
            super::UsageError(format!("--time-scale {time_scale}: expected 1 to 100")).into(),
        );
    }
    let (plant_exe, ctrl_exe) = programs()?;
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let dir = args
        .run_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/demo-{plant_name}-{stamp}")));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let token = (stamp ^ (u64::from(std::process::id()) << 20)) & ((1 << 62) - 1);
    let prefix = format!("demo{}", std::process::id());

    // The configurations of this run: a fresh token; the executor's stale-state limit scaled with
    // the time scale (its ticks come faster, the plant's scheduling jitter does not shrink).
    let mut ctrl_cfg = set_key(sc.controller, "token", &token.to_string());
    ctrl_cfg = set_key(&ctrl_cfg, "time_scale", &format!("{:.1}", time_scale));
    let stale: u64 = sc
        .controller
        .lines()
        .find_map(|l| {
            l.trim()
                .strip_prefix("stale_ticks =")
                .and_then(|v| v.trim().parse().ok())
        })
        .unwrap_or(20);
    ctrl_cfg = set_key(
        &ctrl_cfg,
        "stale_ticks",
        &((stale as f64 * time_scale).ceil() as u64).to_string(),
    );
    let mut learn_cfg = set_key(sc.learner, "token", &token.to_string());
    if let Some(seed) = args.seed {
        learn_cfg = set_key(&learn_cfg, "seed", &seed.to_string());
    }
    let ctrl_path = dir.join("controller.toml");
    std::fs::write(&ctrl_path, &ctrl_cfg)?;
    let (cfg, _) = (
        RunConfig::parse(&learn_cfg, "built-in learner configuration")?,
        (),
    );

    let mut plant_args: Vec<String> = sc.plant_args.iter().map(|s| s.to_string()).collect();
    if let Some(text) = sc.plant_config {
        let path = dir.join("sim-plant.toml");
        std::fs::write(&path, text)?;
        plant_args.extend(["--config".into(), path.display().to_string()]);
    }
    plant_args.extend([
        "--prefix".into(),
        prefix.clone(),
        "--time-scale".into(),
        format!("{}", time_scale),
    ]);
    let mut plant = Proc::spawn(
        "sim-plant",
        &plant_exe,
        &[vec!["serve".into()], plant_args].concat(),
        &dir.join("sim-plant.log"),
    )?;
    let ctrl_args = vec![
        "--config".to_string(),
        ctrl_path.display().to_string(),
        "--prefix".into(),
        prefix.clone(),
        "--summary".into(),
        dir.join("controller-summary.json").display().to_string(),
    ];
    let mut ctrl = Proc::spawn(
        "controller-rt",
        &ctrl_exe,
        &ctrl_args,
        &dir.join("controller-rt.log"),
    )?;
    tracing::info!(
        "{plant_name}: sim-plant (pid {}) and controller-rt (pid {}) on prefix `{prefix}`, {}× real time; run directory {}",
        plant.child.id(),
        ctrl.child.id(),
        time_scale,
        dir.display()
    );
    std::thread::sleep(Duration::from_millis(300));
    if plant.exited() || ctrl.exited() {
        bail!(
            "sim-plant or controller-rt exited at start: see {}",
            dir.display()
        );
    }
    let opts = RunOptions {
        resume: false,
        prefix: Some(prefix),
        iterations: args.iterations,
        // The per-condition detail line (beside the progress's k/N, mean and ETA), unless -q.
        verbose: !v.quiet,
    };
    let mut progress = crate::progress::Progress::stderr("learner demo", v.quiet);
    let result = run_loop(&cfg, &learn_cfg, &dir, &opts, &mut progress);
    drop(progress);
    ctrl.stop();
    plant.stop();
    match result {
        Ok(s) => {
            let report = super::report::write_report(&dir)?;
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
            println!("{}", report.display());
            Ok(())
        }
        Err(crate::run::RunError::Client(crate::client::ClientError::Interrupted)) => {
            Err(super::Interrupted(format!(
                "the run directory is resumable: start sim-plant serve and controller-rt with {} and run `learner run --config {}/config.toml --run-dir {} --resume`",
                ctrl_path.display(),
                dir.display(),
                dir.display()
            ))
            .into())
        }
        Err(e) => Err(e).with_context(|| format!("learning run in {}", dir.display())),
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
}
