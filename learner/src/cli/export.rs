//! `learner export --run-dir DIR --format npz --output FILE`: the dataset as NumPy arrays.
//!
//! Arrays (N episodes, padded to the longest T with NaN; `steps` says how many rows are real):
//! `X` N×T×dX, `U` N×T×dU, `noise` N×T×dU, `steps`, `episode_id`, `policy_id`, `request_id`,
//! `condition`, `end` (EpisodeEnd code), `clean` (1 if fit for learning), `noise_seed`.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::dataset::Dataset;
use crate::npz::{NpyArray, write_npz};

/// Arguments of `learner export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The run directory.
    #[arg(long)]
    pub run_dir: PathBuf,
    /// Output format (only `npz`).
    #[arg(long, default_value = "npz")]
    pub format: String,
    /// The output file.
    #[arg(long)]
    pub output: PathBuf,
}

/// Runs `learner export`.
pub fn run(args: &ExportArgs) -> anyhow::Result<()> {
    if args.format != "npz" {
        return Err(super::UsageError(format!(
            "--format {}: only `npz` is supported",
            args.format
        ))
        .into());
    }
    let n = export_npz(&args.run_dir, &args.output)?;
    eprintln!("wrote {n} episodes to {}", args.output.display());
    Ok(())
}

/// Writes the run's dataset as `.npz`; returns the number of episodes.
pub fn export_npz(run_dir: &Path, output: &Path) -> anyhow::Result<usize> {
    let path = run_dir.join("episodes.dat");
    if !path.exists() {
        return Err(super::UsageError(format!(
            "--run-dir {}: no dataset (episodes.dat) there",
            run_dir.display()
        ))
        .into());
    }
    let (eps, damage) = Dataset::read(&path)?;
    if damage.repaired() {
        eprintln!(
            "learner export: {}: damaged: {damage} (exporting the intact episodes; `learner run --resume` repairs the file)",
            path.display()
        );
    }
    let eps = &eps;
    let n = eps.len();
    let t_max = eps.iter().map(|e| e.x.len()).max().unwrap_or(0);
    let dx = eps
        .iter()
        .find_map(|e| e.x.first().map(|v| v.len()))
        .unwrap_or(0);
    let du = eps
        .iter()
        .find_map(|e| e.u.first().map(|v| v.len()))
        .unwrap_or(0);
    let mut x = vec![f64::NAN; n * t_max * dx];
    let mut u = vec![f64::NAN; n * t_max * du];
    let mut noise = vec![f64::NAN; n * t_max * du];
    for (i, e) in eps.iter().enumerate() {
        anyhow::ensure!(
            e.x.first().is_none_or(|v| v.len() == dx) && e.u.first().is_none_or(|v| v.len() == du),
            "episode {} has other dimensions than the first episode",
            e.episode_id
        );
        for t in 0..e.x.len() {
            let bx = (i * t_max + t) * dx;
            x[bx..bx + dx].copy_from_slice(e.x[t].as_slice());
            let bu = (i * t_max + t) * du;
            u[bu..bu + du].copy_from_slice(e.u[t].as_slice());
            noise[bu..bu + du].copy_from_slice(e.eps[t].as_slice());
        }
    }
    let ints = |f: &dyn Fn(&crate::dataset::Episode) -> i64| NpyArray::I64 {
        shape: vec![n],
        data: eps.iter().map(f).collect(),
    };
    let file =
        std::fs::File::create(output).with_context(|| format!("creating {}", output.display()))?;
    write_npz(
        std::io::BufWriter::new(file),
        &[
            (
                "X",
                NpyArray::F64 {
                    shape: vec![n, t_max, dx],
                    data: x,
                },
            ),
            (
                "U",
                NpyArray::F64 {
                    shape: vec![n, t_max, du],
                    data: u,
                },
            ),
            (
                "noise",
                NpyArray::F64 {
                    shape: vec![n, t_max, du],
                    data: noise,
                },
            ),
            ("steps", ints(&|e| e.x.len() as i64)),
            ("episode_id", ints(&|e| e.episode_id as i64)),
            ("policy_id", ints(&|e| e.policy_id as i64)),
            ("request_id", ints(&|e| e.request_id as i64)),
            ("condition", ints(&|e| i64::from(e.condition))),
            ("end", ints(&|e| i64::from(e.end))),
            ("clean", ints(&|e| i64::from(e.clean))),
            ("noise_seed", ints(&|e| e.noise_seed as i64)),
        ],
    )
    .with_context(|| format!("writing {}", output.display()))?;
    Ok(n)
}
