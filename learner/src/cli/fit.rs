//! `learner fit`: per-step linear-Gaussian dynamics fits (with a GMM prior) from a JSON dataset.

use std::path::PathBuf;

/// Arguments of `learner fit`.
#[derive(Debug, clap::Args)]
pub struct FitArgs {
    /// The JSON dataset (`dyn/X`, `dyn/U`, and a prior or `"prior"` settings).
    #[arg(long)]
    pub input: PathBuf,
    /// Where to write the JSON result (stdout when absent).
    #[arg(long)]
    pub output: Option<PathBuf>,
}

/// Runs `learner fit`.
pub fn run(_args: &FitArgs) -> anyhow::Result<()> {
    anyhow::bail!("learner fit is not built yet")
}
