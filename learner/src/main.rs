//! The `learner` binary: the offline learner's command line (see DESIGN.md, Command-line contract).

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use cli_common::{EXIT_CODES_HELP, SERVICE_EXIT_CODES_HELP, Verbosity, exit};
use learner::cli;

#[derive(Debug, Parser)]
#[command(
    name = "learner",
    version,
    about = "Model-based RL learner for robot arms",
    after_help = EXIT_CODES_HELP
)]
struct Cli {
    #[command(flatten)]
    verbosity: Verbosity,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// One KL-constrained LQR update from a JSON problem.
    #[command(after_help = EXIT_CODES_HELP)]
    Solve(cli::solve::SolveArgs),
    /// Per-step linear-Gaussian dynamics fits from a JSON dataset.
    #[command(after_help = EXIT_CODES_HELP)]
    Fit(cli::fit::FitArgs),
    /// The whole system in one command: plant, controller and learner; ends with a report.
    #[command(after_help = EXIT_CODES_HELP)]
    Demo(cli::demo::DemoArgs),
    /// The learning loop against a running controller-rt.
    #[command(after_help = EXIT_CODES_HELP)]
    Run(cli::run::RunArgs),
    /// A Markdown report with PNG plots of a run.
    #[command(after_help = EXIT_CODES_HELP)]
    Report(cli::report::ReportArgs),
    /// The run's episodes and learned controllers as NumPy arrays.
    #[command(after_help = EXIT_CODES_HELP)]
    Export(cli::export::ExportArgs),
    /// Runs a recorded lockstep run again and reports the first difference.
    #[command(after_help = EXIT_CODES_HELP)]
    Replay(cli::replay::ReplayArgs),
    /// The model-based RL progression side by side: algorithms × seeds, a table and plots.
    #[command(after_help = EXIT_CODES_HELP)]
    Compare(cli::compare::CompareArgs),
    /// The receding-horizon planner (MPC) beside a running controller-rt: re-plans the rest of
    /// every planned episode at each step.
    #[command(after_help = SERVICE_EXIT_CODES_HELP)]
    Mpc(cli::mpc::MpcArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli_common::init_logging_to(cli.verbosity, learner::progress::LogWriter);
    let v = cli.verbosity;
    let result = match &cli.command {
        Command::Solve(args) => cli::solve::run(args),
        Command::Fit(args) => cli::fit::run(args),
        Command::Export(args) => cli::export::run(args),
        Command::Run(args) => cli::run::run(args, v),
        Command::Demo(args) => cli::demo::run(args, v),
        Command::Report(args) => cli::report::run(args),
        Command::Replay(args) => cli::replay::run(args, v),
        Command::Compare(args) => cli::compare::run(args, v),
        Command::Mpc(args) => cli::mpc::run(args),
    };
    match result {
        Ok(()) => ExitCode::from(exit::DONE),
        Err(err) if err.downcast_ref::<cli::Interrupted>().is_some() => {
            eprintln!("learner: {err:#}");
            ExitCode::from(exit::INTERRUPTED)
        }
        Err(err) => {
            eprintln!("learner: {err:#}");
            if is_bad_input(&err) {
                ExitCode::from(exit::BAD_INPUT)
            } else {
                ExitCode::from(exit::FAILURE)
            }
        }
    }
}

/// Whether anything in the error's chain is bad input from outside (a file, a flag): exit 2.
/// A run directory's file of another format version (or a dataset that is not one) counts too.
fn is_bad_input(err: &anyhow::Error) -> bool {
    use learner::dataset::DatasetError;
    use learner::run::RunError;
    use learner::rundir::RunDirError;
    let version = |e: &RunDirError| matches!(e, RunDirError::Version { .. });
    let dataset = |e: &DatasetError| {
        matches!(
            e,
            DatasetError::Version { .. } | DatasetError::NotADataset { .. }
        )
    };
    err.chain().any(|e| {
        e.downcast_ref::<learner::json_io::InputError>().is_some()
            || e.downcast_ref::<learner::config::ConfigError>().is_some()
            || e.downcast_ref::<cli::UsageError>().is_some()
            || e.downcast_ref::<RunDirError>().is_some_and(version)
            || e.downcast_ref::<DatasetError>().is_some_and(dataset)
            || match e.downcast_ref::<RunError>() {
                Some(RunError::Config(_)) => true,
                Some(RunError::RunDir(r)) => version(r),
                Some(RunError::Dataset(d)) => dataset(d),
                _ => false,
            }
    })
}
