//! `learner replay --run-dir DIR [--keep]`: runs a recorded lockstep run again and reports the
//! first difference.
//!
//! A lockstep run (`learner demo --clock sim`) is fixed by what `DIR/run.json` records — plant,
//! seed, iterations, the command delay and the CPU kernels the numerics ran on — so running it
//! again must store the same bits. The replay forces the recorded kernels before anything
//! computes, runs the demo into a fresh `DIR/replay-<unix time>`, compares it with `DIR`
//! ([`crate::compare`]) and prints the first difference, or `replay identical: …`. The replay's
//! directory is removed when it is identical (unless `--keep`) and kept when it differs.
//!
//! Exit codes: 0 identical, 1 a difference (or a failed run), 2 a directory that cannot be
//! replayed (no `run.json`, a wall-clock run, kernels this CPU cannot run), 130 interrupted.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow};
use clap::ValueEnum;

use super::UsageError;
use super::demo::{Clock, DemoArgs, DemoPlant};
use crate::compare::{Outcome, compare_run_dirs};
use crate::config::{AlgorithmKind, DisturbanceKind};
use crate::run_info::{self, RunInfo};
use learner_core::cpu::{self, Kernels};

/// Arguments of `learner replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The run directory of a lockstep run (`learner demo --clock sim`).
    #[arg(long)]
    pub run_dir: PathBuf,
    /// Keep the replay's directory (`DIR/replay-<unix time>`) when it is identical too.
    #[arg(long)]
    pub keep: bool,
}

/// Why a run directory cannot be replayed exactly.
const LOCKSTEP_ONLY: &str = "only a lockstep run (learner demo --clock sim) replays exactly";

/// What `DIR/run.json` records, if the run can be replayed exactly.
fn replayable(dir: &Path) -> Result<RunInfo, UsageError> {
    if !dir.is_dir() {
        return Err(UsageError(format!(
            "--run-dir {}: no such directory",
            dir.display()
        )));
    }
    let path = dir.join(run_info::FILE);
    let info = RunInfo::read(dir)
        .map_err(|e| UsageError(e.to_string()))?
        .ok_or_else(|| UsageError(format!("{}: not there: {LOCKSTEP_ONLY}", path.display())))?;
    if info.clock != "sim" {
        return Err(UsageError(format!(
            "{}: clock `{}`: {LOCKSTEP_ONLY}",
            path.display(),
            info.clock
        )));
    }
    if info.resumed {
        return Err(UsageError(format!(
            "{}: the run was resumed (learner run --resume): a replay runs straight through, so it cannot repeat the interrupted iteration's records",
            path.display()
        )));
    }
    Ok(info)
}

/// The demo's arguments for the recorded run, into `dir`.
fn demo_args(info: &RunInfo, dir: &Path) -> Result<DemoArgs, UsageError> {
    let plant = DemoPlant::from_str(&info.plant, false).map_err(|_| {
        UsageError(format!(
            "{}: plant `{}`: expected jaco2, arm2d or pointmass",
            run_info::FILE,
            info.plant
        ))
    })?;
    let algorithm = AlgorithmKind::from_name(&info.algorithm).ok_or_else(|| {
        UsageError(format!(
            "{}: algorithm `{}`: expected gps, mpc, mbrl-v0.5 or mbrl-v1.0",
            run_info::FILE,
            info.algorithm
        ))
    })?;
    let disturbance = DisturbanceKind::from_str(&info.disturbance, false).map_err(|_| {
        UsageError(format!(
            "{}: disturbance `{}`: expected none, impulse or payload",
            run_info::FILE,
            info.disturbance
        ))
    })?;
    let mpc_model = match info.mpc_model.as_str() {
        "learned" => crate::mpc::ModelKind::Learned,
        "true" => crate::mpc::ModelKind::True,
        other => {
            return Err(UsageError(format!(
                "{}: mpc_model `{other}`: expected learned or true",
                run_info::FILE
            )));
        }
    };
    Ok(DemoArgs {
        plant,
        algorithm,
        mpc_model,
        disturbance: (disturbance != DisturbanceKind::None).then_some(disturbance),
        no_baseline: info.no_baseline,
        iterations: Some(info.iterations),
        run_dir: Some(dir.to_path_buf()),
        clock: Clock::Sim,
        time_scale: info.time_scale,
        command_delay: info.command_delay_periods,
        seed: Some(info.seed),
    })
}

/// Runs the recorded run again into `dir`.
fn rerun(info: &RunInfo, dir: &Path, v: cli_common::Verbosity) -> anyhow::Result<()> {
    let args = demo_args(info, dir)?;
    super::demo::run_demo(&args, v).map(|_| ())
}

/// Runs `learner replay`: the outcome on stdout, progress on stderr.
pub fn run(args: &ReplayArgs, v: cli_common::Verbosity) -> anyhow::Result<()> {
    let dir = &args.run_dir;
    let info = replayable(dir)?;
    let kernels = Kernels::parse(&info.kernels).ok_or_else(|| {
        UsageError(format!(
            "{}: kernels `{}`: expected avx512, avx2 or portable",
            dir.join(run_info::FILE).display(),
            info.kernels
        ))
    })?;
    cpu::force(kernels).map_err(|e| {
        UsageError(format!(
            "{}: the run was made on the {kernels} kernels, and {e}: it cannot be replayed \
             exactly on this machine",
            dir.display()
        ))
    })?;
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let replay = dir.join(format!("replay-{stamp}"));
    if replay.exists() {
        return Err(UsageError(format!(
            "{}: already there (a replay started this second?): try again",
            replay.display()
        ))
        .into());
    }
    tracing::info!(
        "replaying {} ({}, seed {}, {} iterations, {} kernels) into {}",
        dir.display(),
        info.plant,
        info.seed,
        info.iterations,
        kernels,
        replay.display()
    );
    rerun(&info, &replay, v)
        .with_context(|| format!("the replay in {} (kept)", replay.display()))?;
    let outcome = compare_run_dirs(dir, &replay)
        .with_context(|| format!("comparing {} with {}", dir.display(), replay.display()))?;
    match outcome {
        Outcome::Identical(counts) => {
            println!("replay identical: {counts}");
            if args.keep {
                tracing::info!("the replay is kept in {}", replay.display());
            } else {
                std::fs::remove_dir_all(&replay)
                    .with_context(|| format!("removing {}", replay.display()))?;
            }
            Ok(())
        }
        Outcome::Differs(d) => {
            println!("replay differs: {d}");
            Err(anyhow!(
                "the replay differs from the recorded run; it is kept in {}",
                replay.display()
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(clock: &str) -> RunInfo {
        RunInfo {
            format_version: run_info::RUN_INFO_VERSION,
            plant: "arm2d".into(),
            clock: clock.into(),
            seed: 5,
            iterations: 2,
            command_delay_periods: Some(1),
            resumed: false,
            time_scale: None,
            kernels: "portable".into(),
            learner_version: "0.1.0".into(),
            algorithm: "mbrl-v1.0".into(),
            disturbance: "impulse".into(),
            mpc_model: "learned".into(),
            no_baseline: true,
        }
    }

    #[test]
    fn a_directory_without_run_json_or_of_the_wall_clock_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let e = replayable(d.path()).unwrap_err().to_string();
        assert!(
            e.contains("run.json: not there: only a lockstep run"),
            "{e}"
        );
        info("wall").write(d.path()).unwrap();
        let e = replayable(d.path()).unwrap_err().to_string();
        assert!(
            e.contains("clock `wall`: only a lockstep run (learner demo --clock sim)"),
            "{e}"
        );
        info("sim").write(d.path()).unwrap();
        assert_eq!(replayable(d.path()).unwrap(), info("sim"));
        let e = replayable(&d.path().join("nope")).unwrap_err().to_string();
        assert!(e.contains("no such directory"), "{e}");
    }

    #[test]
    fn the_demo_is_run_with_the_recorded_plant_seed_iterations_and_command_delay() {
        let a = demo_args(&info("sim"), Path::new("x/replay-1")).unwrap();
        assert_eq!(a.plant, DemoPlant::Arm2d);
        assert_eq!(a.seed, Some(5));
        assert_eq!(a.iterations, Some(2));
        assert_eq!(a.run_dir.as_deref(), Some(Path::new("x/replay-1")));
        assert_eq!(a.time_scale, None);
        assert_eq!(a.clock, Clock::Sim);
        assert_eq!(a.command_delay, Some(1));
        // A run made without the known-model baseline is replayed without it (else its summary
        // differs in the baseline's keys).
        assert!(a.no_baseline);
        let mut bad = info("sim");
        bad.plant = "ur5".into();
        let e = demo_args(&bad, Path::new("x")).unwrap_err().to_string();
        assert!(
            e.contains("plant `ur5`: expected jaco2, arm2d or pointmass"),
            "{e}"
        );
    }
}
