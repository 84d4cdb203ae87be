//! `learner export --run-dir DIR --format npz|json --output FILE`: the run's episodes and learned
//! controllers as arrays, for Python (`numpy.load`, or `json.load` and nothing else installed).
//!
//! Episodes (N episodes, padded to the longest T with NaN; `steps` says how many rows are real):
//! `X` N×T×dX, `U` N×T×dU, `noise` N×T×dU, `steps`, `episode_id`, `policy_id`, `request_id`,
//! `condition`, `end` (EpisodeEnd code), `clean` (1 if fit for learning), `noise_seed`.
//!
//! Controllers (the policy files `policies/itNNN_cC.policy`; I iterations + 1, C conditions; entry
//! `[i, c]` is the controller that ran in iteration `i`, the last one the controller learned after
//! the last update; a missing file is NaN, `controller_present` 0), for
//! `u_t = K_t (x_t - x̂_t) + k_t + û_t + L_t ε_t`:
//! `K` I×C×T×dU×dX (feedback), `k` I×C×T×dU (feed-forward), `x_hat` I×C×T×dX, `u_hat` I×C×T×dU,
//! `noise_chol` I×C×T×dU×dU (L_t, lower triangular: Σ_t = L_t L_tᵀ), `controller_policy_id` I×C,
//! `controller_present` I×C, `controller_dt` (the policy step [s], one value).
//!
//! JSON: one object, each array as nested lists (NaN as null).

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::dataset::Dataset;
use crate::npz::{NpyArray, write_npz};
use crate::rundir::RunDir;

/// The export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// NumPy `.npz` (`numpy.load(FILE)`).
    Npz,
    /// One JSON object of nested lists (`json.load`), NaN as null.
    Json,
}

/// `--format`: an [`ExportFormat`]; a bad value is named with the flag (`--format csv: ...`), and
/// help lists the formats.
#[derive(Debug, Clone, Copy)]
struct FormatParser;

impl clap::builder::TypedValueParser for FormatParser {
    type Value = ExportFormat;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        _arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<ExportFormat, clap::Error> {
        use clap::ValueEnum;
        let s = value.to_string_lossy();
        ExportFormat::from_str(&s, true).map_err(|_| {
            clap::Error::raw(
                clap::error::ErrorKind::InvalidValue,
                format!("--format {s}: expected one of npz, json\n"),
            )
            .with_cmd(cmd)
        })
    }

    fn possible_values(
        &self,
    ) -> Option<Box<dyn Iterator<Item = clap::builder::PossibleValue> + '_>> {
        use clap::ValueEnum;
        Some(Box::new(
            ExportFormat::value_variants()
                .iter()
                .filter_map(ExportFormat::to_possible_value),
        ))
    }
}

/// Arguments of `learner export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The run directory.
    #[arg(long)]
    pub run_dir: PathBuf,
    /// Output format.
    #[arg(long, value_parser = FormatParser, default_value = "npz")]
    pub format: ExportFormat,
    /// The output file.
    #[arg(long)]
    pub output: PathBuf,
}

/// Runs `learner export`.
pub fn run(args: &ExportArgs) -> anyhow::Result<()> {
    let (n, c) = export(&args.run_dir, &args.output, args.format)?;
    tracing::info!(
        "wrote {n} episodes and {c} controllers to {}",
        args.output.display()
    );
    Ok(())
}

/// Writes the run's episodes and controllers as `.npz`; returns the number of episodes.
pub fn export_npz(run_dir: &Path, output: &Path) -> anyhow::Result<usize> {
    export(run_dir, output, ExportFormat::Npz).map(|(n, _)| n)
}

/// Writes the run's episodes and controllers in `format`; returns the numbers of episodes and of
/// controllers.
pub fn export(
    run_dir: &Path,
    output: &Path,
    format: ExportFormat,
) -> anyhow::Result<(usize, usize)> {
    let (n, mut arrays) = episode_arrays(run_dir)?;
    let (n_ctrl, ctrl) = controller_arrays(run_dir)?;
    arrays.extend(ctrl);
    let file =
        std::fs::File::create(output).with_context(|| format!("creating {}", output.display()))?;
    let w = std::io::BufWriter::new(file);
    match format {
        ExportFormat::Npz => write_npz(w, &arrays),
        ExportFormat::Json => crate::npz::write_json(w, &arrays),
    }
    .with_context(|| format!("writing {}", output.display()))?;
    Ok((n, n_ctrl))
}

fn episode_arrays(run_dir: &Path) -> anyhow::Result<(usize, Vec<(&'static str, NpyArray)>)> {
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
        tracing::warn!(
            "{}: damaged: {damage} (exporting the intact episodes; `learner run --resume` repairs the file)",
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
    let f64s = |shape: Vec<usize>, data| NpyArray::F64 { shape, data };
    Ok((
        n,
        vec![
            ("X", f64s(vec![n, t_max, dx], x)),
            ("U", f64s(vec![n, t_max, du], u)),
            ("noise", f64s(vec![n, t_max, du], noise)),
            ("steps", ints(&|e| e.x.len() as i64)),
            ("episode_id", ints(&|e| e.episode_id as i64)),
            ("policy_id", ints(&|e| e.policy_id as i64)),
            ("request_id", ints(&|e| e.request_id as i64)),
            ("condition", ints(&|e| i64::from(e.condition))),
            ("end", ints(&|e| i64::from(e.end))),
            ("clean", ints(&|e| i64::from(e.clean))),
            ("noise_seed", ints(&|e| e.noise_seed as i64)),
        ],
    ))
}

/// `itNNN_cC.policy` → `(NNN, C)`; refused copies and other files are not controllers that ran.
fn parse_policy_name(name: &str) -> Option<(usize, usize)> {
    let rest = name.strip_prefix("it")?.strip_suffix(".policy")?;
    let (it, c) = rest.split_once("_c")?;
    Some((it.parse().ok()?, c.parse().ok()?))
}

fn controller_arrays(run_dir: &Path) -> anyhow::Result<(usize, Vec<(&'static str, NpyArray)>)> {
    let dir = run_dir.join("policies");
    let mut found = Vec::new();
    if dir.is_dir() {
        for entry in
            std::fs::read_dir(&dir).with_context(|| format!("listing {}", dir.display()))?
        {
            let entry = entry.with_context(|| format!("listing {}", dir.display()))?;
            if let Some(ic) = entry.file_name().to_str().and_then(parse_policy_name) {
                found.push(ic);
            }
        }
    }
    let n_it = found.iter().map(|f| f.0 + 1).max().unwrap_or(0);
    let n_cond = found.iter().map(|f| f.1 + 1).max().unwrap_or(0);
    let rd = RunDir::create(run_dir)?;
    let mut policies = Vec::with_capacity(found.len());
    for &(i, c) in &found {
        let name = RunDir::policy_name(i, c);
        let p = rd
            .read_policy(&name)
            .with_context(|| format!("reading policies/{name}"))?;
        policies.push((i, c, p));
    }
    let first = policies.first().map(|(_, _, p)| p);
    let (t_n, dx, du) = first.map_or((0, 0, 0), |p| {
        (p.horizon as usize, p.dx as usize, p.du as usize)
    });
    let dt = first.map_or(f64::NAN, |p| p.dt);
    let cells = n_it * n_cond;
    let mut k_fb = vec![f64::NAN; cells * t_n * du * dx];
    let mut k_ff = vec![f64::NAN; cells * t_n * du];
    let mut x_hat = vec![f64::NAN; cells * t_n * dx];
    let mut u_hat = vec![f64::NAN; cells * t_n * du];
    let mut chol = vec![f64::NAN; cells * t_n * du * du];
    let mut ids = vec![-1i64; cells];
    let mut present = vec![0i64; cells];
    for (i, c, p) in &policies {
        anyhow::ensure!(
            (p.horizon as usize, p.dx as usize, p.du as usize) == (t_n, dx, du),
            "policies/{}: T {} dX {} dU {}, another shape than the first policy's (T {t_n} dX {dx} dU {du})",
            RunDir::policy_name(*i, *c),
            p.horizon,
            p.dx,
            p.du
        );
        let cell = i * n_cond + c;
        ids[cell] = p.policy_id as i64;
        present[cell] = 1;
        for t in 0..t_n {
            let ct = cell * t_n + t;
            // K and L are packed column-major; the arrays are C order (row-major).
            for r in 0..du {
                for col in 0..dx {
                    k_fb[(ct * du + r) * dx + col] = p.feedback[t][r + col * du];
                }
                for col in 0..du {
                    chol[(ct * du + r) * du + col] = p.noise_chol[t][r + col * du];
                }
            }
            k_ff[ct * du..(ct + 1) * du].copy_from_slice(&p.feedforward[t][..du]);
            u_hat[ct * du..(ct + 1) * du].copy_from_slice(&p.u_hat[t][..du]);
            x_hat[ct * dx..(ct + 1) * dx].copy_from_slice(&p.x_hat[t][..dx]);
        }
    }
    let f64s = |shape: Vec<usize>, data| NpyArray::F64 { shape, data };
    let ints = |data| NpyArray::I64 {
        shape: vec![n_it, n_cond],
        data,
    };
    Ok((
        policies.len(),
        vec![
            ("K", f64s(vec![n_it, n_cond, t_n, du, dx], k_fb)),
            ("k", f64s(vec![n_it, n_cond, t_n, du], k_ff)),
            ("x_hat", f64s(vec![n_it, n_cond, t_n, dx], x_hat)),
            ("u_hat", f64s(vec![n_it, n_cond, t_n, du], u_hat)),
            ("noise_chol", f64s(vec![n_it, n_cond, t_n, du, du], chol)),
            ("controller_policy_id", ints(ids)),
            ("controller_present", ints(present)),
            ("controller_dt", f64s(vec![1], vec![dt])),
        ],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn policy_file_names_give_iteration_and_condition() {
        assert_eq!(parse_policy_name("it003_c1.policy"), Some((3, 1)));
        assert_eq!(parse_policy_name("it012_c0.policy"), Some((12, 0)));
        assert_eq!(parse_policy_name("it003_c1.refused7.policy"), None);
        assert_eq!(parse_policy_name("notes.txt"), None);
    }
}
