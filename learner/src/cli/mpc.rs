//! `learner mpc --run-dir DIR [--config FILE] [--prefix NAME] [--model learned|true]
//! [--duration S] [--iterations N]`: the receding-horizon planner beside controller-rt (see
//! [`crate::mpc`]).

use std::path::PathBuf;

use crate::mpc::{DEFAULT_ITERATIONS, ModelKind, MpcOptions, run as run_planner};

/// Arguments of `learner mpc`.
#[derive(Debug, clap::Args)]
pub struct MpcArgs {
    /// The run directory: model files in `models/`, `mpc.jsonl` and `mpc_summary.json` out.
    #[arg(long)]
    pub run_dir: PathBuf,
    /// The learn configuration (TOML; default: the run directory's `config.toml`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override the configuration's iceoryx2 prefix.
    #[arg(long)]
    pub prefix: Option<String>,
    /// The model planned on: the learned one, or the simulator's (simulated plants only).
    #[arg(long, value_enum, default_value_t = ModelKind::Learned)]
    pub model: ModelKind,
    /// Stop after this many seconds (default: until the controller leaves or SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// iLQR iterations per plan.
    #[arg(long, default_value_t = DEFAULT_ITERATIONS)]
    pub iterations: usize,
}

/// Runs `learner mpc`: the summary as one JSON line on stdout at exit.
pub fn run(args: &MpcArgs) -> anyhow::Result<()> {
    cli_common::install_signal_handlers();
    if let Some(p) = &args.prefix
        && shared_types::link::validate_prefix(p).is_err()
    {
        return Err(super::UsageError(format!(
            "--prefix {p:?}: expected 1-64 characters of A-Z a-z 0-9 _ - separated by '/'"
        ))
        .into());
    }
    let opts = MpcOptions {
        run_dir: args.run_dir.clone(),
        config: args.config.clone(),
        prefix: args.prefix.clone(),
        model: args.model,
        duration_s: args.duration,
        iterations: args.iterations,
    };
    let summary = run_planner(&opts, &shared_types::link::shutdown_requested)?;
    println!("{}", serde_json::to_string(&summary)?);
    if cli_common::interrupted() {
        return Err(super::Interrupted("learner mpc stopped by SIGINT".into()).into());
    }
    Ok(())
}
