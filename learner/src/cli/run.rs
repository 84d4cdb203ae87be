//! `learner run --config FILE.toml --run-dir DIR [--resume]`: the learning loop against a running
//! controller-rt (and its plant).

use std::path::PathBuf;

use anyhow::Context;

use crate::config::RunConfig;
use crate::run::{RunOptions, run as run_loop};

/// Arguments of `learner run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The run configuration (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// The run directory (created; with --resume, continued).
    #[arg(long)]
    pub run_dir: PathBuf,
    /// Continue the run in --run-dir from its last complete iteration.
    #[arg(long)]
    pub resume: bool,
    /// Override the configuration's iceoryx2 prefix.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Override the number of iterations.
    #[arg(long)]
    pub iterations: Option<usize>,
}

/// Runs `learner run`: progress on stderr (see [`crate::progress`]), the summary as one JSON line
/// on stdout.
pub fn run(args: &RunArgs, v: cli_common::Verbosity) -> anyhow::Result<()> {
    cli_common::install_signal_handlers();
    if let Some(p) = &args.prefix
        && shared_types::link::validate_prefix(p).is_err()
    {
        return Err(super::UsageError(format!(
            "--prefix {p:?}: expected 1-64 characters of A-Z a-z 0-9 _ - separated by '/'"
        ))
        .into());
    }
    let (cfg, text) = RunConfig::load(&args.config)?;
    if args.resume {
        // Every stored file of another format version is refused before anything is written.
        crate::dataset::Dataset::check_version(&args.run_dir.join("episodes.dat"))?;
        crate::rundir::RunDir::create(&args.run_dir)?.read_checkpoint()?;
        // A demo run's record of how it was made says it was resumed: `learner replay` runs
        // straight through and refuses it.
        if let Some(mut info) = crate::run_info::RunInfo::read(&args.run_dir)?
            && !info.resumed
        {
            info.resumed = true;
            info.write(&args.run_dir)?;
        }
    }
    // The MPC process, for the algorithm's planned episodes or the evaluation's (b) and (d).
    let planner = if cfg.needs_mpc() {
        std::fs::create_dir_all(&args.run_dir)
            .with_context(|| format!("creating {}", args.run_dir.display()))?;
        let exe = std::env::current_exe().context("locating the learner executable")?;
        let prefix = args
            .prefix
            .clone()
            .unwrap_or_else(|| cfg.run.prefix.clone());
        Some(crate::mpc::spawn_planner_with(
            &exe,
            &args.run_dir,
            &prefix,
            crate::mpc::ModelKind::Learned,
            &["--config".into(), args.config.display().to_string()],
        )?)
    } else {
        None
    };
    let opts = RunOptions {
        resume: args.resume,
        prefix: args.prefix.clone(),
        iterations: args.iterations,
        // The per-condition detail line (beside the progress's k/N, mean and ETA), unless -q.
        verbose: !v.quiet,
        skip_baseline: false,
        mpc: planner.is_some(),
    };
    let mut progress = crate::progress::Progress::stderr("learner run", v.quiet);
    let s = match run_loop(&cfg, &text, &args.run_dir, &opts, &mut progress) {
        Err(crate::run::RunError::Client(crate::client::ClientError::Interrupted)) => {
            return Err(super::Interrupted(format!(
                "the run directory {} is resumable: run the same command with --resume",
                args.run_dir.display()
            ))
            .into());
        }
        r => r.with_context(|| format!("run in {}", args.run_dir.display()))?,
    };
    drop(progress);
    drop(planner);
    println!("{}", serde_json::to_string(&s)?);
    Ok(())
}
