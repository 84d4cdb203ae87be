//! `learner solve`: one KL-constrained LQR update of a linear-Gaussian controller from a JSON problem.

use std::path::PathBuf;

/// Arguments of `learner solve`.
#[derive(Debug, clap::Args)]
pub struct SolveArgs {
    /// The JSON problem (key names of the fixture README: `prev/*`, `traj_info/*`, optional `eta`).
    #[arg(long)]
    pub input: PathBuf,
    /// Where to write the JSON result (stdout when absent).
    #[arg(long)]
    pub output: Option<PathBuf>,
}

/// Runs `learner solve`.
pub fn run(_args: &SolveArgs) -> anyhow::Result<()> {
    anyhow::bail!("learner solve is not built yet")
}
