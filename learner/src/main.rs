//! The `learner` binary: the offline learner's command line (see DESIGN.md, Command-line contract).

use clap::{Parser, Subcommand};
use learner::cli;

#[derive(Debug, Parser)]
#[command(
    name = "learner",
    version,
    about = "Model-based RL learner for robot arms"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// One KL-constrained LQR update from a JSON problem.
    Solve(cli::solve::SolveArgs),
    /// Per-step linear-Gaussian dynamics fits from a JSON dataset.
    Fit(cli::fit::FitArgs),
    /// The whole system in one command: plant, controller and learner; ends with a report.
    Demo(cli::demo::DemoArgs),
    /// The learning loop against a running controller-rt.
    Run(cli::run::RunArgs),
    /// A Markdown report with PNG plots of a run.
    Report(cli::report::ReportArgs),
    /// The run's dataset as NumPy arrays.
    Export(cli::export::ExportArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Solve(args) => cli::solve::run(args),
        Command::Fit(args) => cli::fit::run(args),
        Command::Export(args) => cli::export::run(args),
        Command::Run(args) => cli::run::run(args),
        Command::Demo(args) => cli::demo::run(args),
        Command::Report(args) => cli::report::run(args),
    };
    if let Err(err) = result {
        eprintln!("learner: {err:#}");
        let code = if err.downcast_ref::<learner::json_io::InputError>().is_some()
            || err.downcast_ref::<learner::config::ConfigError>().is_some()
            || err.downcast_ref::<cli::UsageError>().is_some()
        {
            cli::EXIT_BAD_INPUT
        } else {
            1
        };
        std::process::exit(code);
    }
}
