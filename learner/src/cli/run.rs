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

/// Runs `learner run`.
pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    shared_types::link::install_shutdown_handler();
    if let Some(p) = &args.prefix
        && shared_types::link::validate_prefix(p).is_err()
    {
        return Err(super::UsageError(format!(
            "--prefix {p:?}: expected 1-64 characters of A-Z a-z 0-9 _ - separated by '/'"
        ))
        .into());
    }
    let (cfg, text) = RunConfig::load(&args.config)?;
    let opts = RunOptions {
        resume: args.resume,
        prefix: args.prefix.clone(),
        iterations: args.iterations,
        verbose: true,
    };
    let s = run_loop(
        &cfg,
        &text,
        &args.run_dir,
        &opts,
        &mut crate::observer::NoObserver,
    )
    .with_context(|| format!("run in {}", args.run_dir.display()))?;
    println!("{}", serde_json::to_string(&s)?);
    Ok(())
}
