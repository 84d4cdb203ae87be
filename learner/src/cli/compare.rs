//! `learner compare --algorithms gps,mpc,mbrl-v0.5,mbrl-v1.0 --plant P --seeds 0,1,2 --out DIR`:
//! the lectures' model-based RL progression side by side — every algorithm on the same scenario
//! (`learner demo`'s built-in one, simulated time) and the same seeds, one run directory each
//! (`DIR/<algorithm>-seed<S>`), then `DIR/comparison.md` (the table: cost per iteration, final
//! distance, data used, wall time), `DIR/comparison.json` (the same numbers) and the plots
//! `DIR/comparison_cost.png`, `DIR/comparison_distance.png`.
//!
//! A run that fails is in the table with its error, and the others go on. The known-model
//! baseline (10–30 s for the Jaco 2) is computed in the first run only.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

use super::UsageError;
use super::demo::{Clock, DemoArgs, DemoPlant, run_demo};
use crate::config::{AlgorithmKind, DisturbanceKind};
use crate::plot::{Figure, PALETTE, Plot, Series};
use crate::rundir::{IterationMetrics, RunDir, Summary};

/// Arguments of `learner compare`.
#[derive(Debug, Clone, clap::Args)]
pub struct CompareArgs {
    /// The algorithms, comma-separated (`gps`, `mpc`, `mbrl-v0.5`, `mbrl-v1.0`).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "mbrl-v0.5,mbrl-v1.0,mpc,gps"
    )]
    pub algorithms: Vec<AlgorithmKind>,
    /// The plant and its built-in scenario.
    #[arg(long, value_enum, default_value_t = DemoPlant::Arm2d)]
    pub plant: DemoPlant,
    /// The seeds, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub seeds: Vec<u64>,
    /// Learning iterations (default: the scenario's).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// The evaluation's disturbance in every run (`learner demo --disturbance`).
    #[arg(long, value_enum)]
    pub disturbance: Option<DisturbanceKind>,
    /// The output directory (created; it must not hold a comparison already).
    #[arg(long)]
    pub out: PathBuf,
}

/// One run of the comparison, as the table shows it.
#[derive(Debug, Clone, Serialize)]
pub struct RunRow {
    /// The algorithm.
    pub algorithm: String,
    /// The seed.
    pub seed: u64,
    /// Its run directory.
    pub run_dir: PathBuf,
    /// Why it failed, if it did.
    pub error: Option<String>,
    /// Mean cost per iteration (mean over the conditions).
    pub cost_per_iteration: Vec<f64>,
    /// Final end-effector distance per iteration [m].
    pub distance_per_iteration: Vec<f64>,
    /// Its summary.
    pub summary: Option<Summary>,
}

/// The mean and the spread (half the range) of the finite values of `v`.
fn mean_spread(v: &[f64]) -> Option<(f64, f64)> {
    let f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if f.is_empty() {
        return None;
    }
    let m = f.iter().sum::<f64>() / f.len() as f64;
    let lo = f.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some((m, 0.5 * (hi - lo)))
}

fn fmt_ms(v: &[f64], prec: usize) -> String {
    match mean_spread(v) {
        Some((m, s)) if v.len() > 1 => format!("{m:.prec$} ± {s:.prec$}"),
        Some((m, _)) => format!("{m:.prec$}"),
        None => super::report::NOT_APPLICABLE.into(),
    }
}

/// Per iteration, the mean over conditions of `f`.
fn per_iteration(metrics: &[IterationMetrics], f: fn(&IterationMetrics) -> f64) -> Vec<f64> {
    let n = metrics.iter().map(|m| m.iteration + 1).max().unwrap_or(0);
    (0..n)
        .map(|it| {
            let v: Vec<f64> = metrics
                .iter()
                .filter(|m| m.iteration == it)
                .map(f)
                .collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        })
        .collect()
}

/// Runs `learner compare`: the runs, then the table and the plots; the table's path on stdout.
pub fn run(args: &CompareArgs, v: cli_common::Verbosity) -> anyhow::Result<()> {
    let path = run_comparison(args, v)?;
    println!("{}", path.display());
    Ok(())
}

/// The comparison as a library function; returns the path of `comparison.md`.
pub fn run_comparison(args: &CompareArgs, v: cli_common::Verbosity) -> anyhow::Result<PathBuf> {
    if args.algorithms.is_empty() || args.seeds.is_empty() {
        return Err(
            UsageError("--algorithms and --seeds need at least one value each".into()).into(),
        );
    }
    super::demo::check_disturbance(args.plant, args.disturbance)?;
    if args.out.join("comparison.md").exists() {
        return Err(UsageError(format!(
            "--out {}: already holds a comparison (comparison.md); pick another directory",
            args.out.display()
        ))
        .into());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut rows = Vec::new();
    let mut first = true;
    for &alg in &args.algorithms {
        for &seed in &args.seeds {
            let dir = args.out.join(format!("{}-seed{seed}", alg.name()));
            let demo = DemoArgs {
                mpc_model: crate::mpc::ModelKind::Learned,
                plant: args.plant,
                iterations: args.iterations,
                run_dir: Some(dir.clone()),
                clock: Clock::Sim,
                time_scale: None,
                command_delay: None,
                seed: Some(seed),
                algorithm: alg,
                disturbance: args.disturbance,
                no_baseline: !first,
            };
            first = false;
            tracing::info!(
                "compare: {} seed {seed} on {} into {}",
                alg.name(),
                args.plant.name(),
                dir.display()
            );
            let error = match run_demo(&demo, v) {
                Ok(_) => None,
                Err(e) => {
                    if e.downcast_ref::<super::Interrupted>().is_some() {
                        return Err(e);
                    }
                    tracing::warn!("compare: {} seed {seed} failed: {e:#}", alg.name());
                    Some(format!("{e:#}"))
                }
            };
            rows.push(read_row(alg, seed, &dir, error));
        }
    }
    write_comparison(args, &rows)
}

/// What a run directory holds for the table.
fn read_row(alg: AlgorithmKind, seed: u64, dir: &Path, error: Option<String>) -> RunRow {
    let rd = RunDir::create(dir).ok();
    let metrics = rd
        .as_ref()
        .and_then(|r| r.read_metrics().ok())
        .unwrap_or_default();
    RunRow {
        algorithm: alg.name().into(),
        seed,
        run_dir: dir.to_path_buf(),
        error,
        cost_per_iteration: per_iteration(&metrics, |m| m.mean_cost),
        distance_per_iteration: per_iteration(&metrics, |m| m.final_ee_distance),
        summary: rd.and_then(|r| r.read_summary().ok().flatten()),
    }
}

/// Writes `comparison.md`, `comparison.json` and the plots; returns the table's path.
pub fn write_comparison(args: &CompareArgs, rows: &[RunRow]) -> anyhow::Result<PathBuf> {
    let out = &args.out;
    let algs: Vec<&str> = {
        let mut a: Vec<&str> = Vec::new();
        for r in rows {
            if !a.contains(&r.algorithm.as_str()) {
                a.push(&r.algorithm);
            }
        }
        a
    };
    fn of<'r>(rows: &'r [RunRow], alg: &'r str) -> impl Iterator<Item = &'r RunRow> + 'r {
        rows.iter().filter(move |r| r.algorithm == alg)
    }
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# The model-based RL progression on `{}`\n\nSeeds {:?}, simulated time (lockstep), `learner demo`'s built-in scenario{}; one run directory per algorithm and seed beside this file. Mean ± spread (half the range) over the seeds.\n",
        args.plant.name(),
        args.seeds,
        args.disturbance
            .map(|d| format!(", evaluation disturbance `{}`", d.name()))
            .unwrap_or_default()
    );
    let _ = writeln!(
        md,
        "| algorithm | runs ok | cost, first iteration | cost, last iteration | final distance, last iteration [m] | noise-free cost | noise-free final distance [m] | episodes run | transitions learnt from | learning stopped at | wall time per iteration [s] |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for alg in &algs {
        let ok: Vec<&Summary> = of(rows, alg).filter_map(|r| r.summary.as_ref()).collect();
        let n = of(rows, alg).count();
        let col = |f: fn(&Summary) -> f64| ok.iter().map(|s| f(s)).collect::<Vec<_>>();
        let stopped: Vec<String> = ok
            .iter()
            .filter_map(|s| s.stopped_at_iteration.map(|i| i.to_string()))
            .collect();
        let _ = writeln!(
            md,
            "| {alg} | {}/{n} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            ok.len(),
            fmt_ms(&col(|s| s.mean_cost_first), 2),
            fmt_ms(&col(|s| s.mean_cost_last), 2),
            fmt_ms(&col(|s| s.final_ee_distance), 4),
            fmt_ms(&col(|s| s.noise_free_cost_last), 2),
            fmt_ms(&col(|s| s.noise_free_final_ee_distance), 4),
            fmt_ms(&col(|s| s.episodes_total as f64), 0),
            fmt_ms(&col(|s| s.transitions_used as f64), 0),
            if stopped.is_empty() {
                super::report::NOT_APPLICABLE.to_string()
            } else {
                stopped.join(", ")
            },
            fmt_ms(&col(|s| s.wall_s_per_iteration), 2),
        );
    }
    if args.disturbance.is_some() {
        let _ = writeln!(
            md,
            "\n## The evaluation\n\n| algorithm | (a) alone: cost | (b) MPC: cost | (c) disturbed alone: distance [m] | (d) disturbed + MPC: distance [m] | (c) cost | (d) cost |\n| --- | --- | --- | --- | --- | --- | --- |"
        );
        for alg in &algs {
            let ok: Vec<&Summary> = of(rows, alg).filter_map(|r| r.summary.as_ref()).collect();
            let col = |f: fn(&Summary) -> Option<f64>| {
                ok.iter()
                    .map(|s| f(s).unwrap_or(f64::NAN))
                    .collect::<Vec<_>>()
            };
            let _ = writeln!(
                md,
                "| {alg} | {} | {} | {} | {} | {} | {} |",
                fmt_ms(
                    &ok.iter()
                        .map(|s| s.noise_free_cost_last)
                        .collect::<Vec<_>>(),
                    3
                ),
                fmt_ms(&col(|s| s.mpc_noise_free_cost), 3),
                fmt_ms(&col(|s| s.disturbed_final_ee_distance), 4),
                fmt_ms(&col(|s| s.disturbed_mpc_final_ee_distance), 4),
                fmt_ms(&col(|s| s.disturbed_cost), 3),
                fmt_ms(&col(|s| s.disturbed_mpc_cost), 3),
            );
        }
    }
    let n_it = rows
        .iter()
        .map(|r| r.cost_per_iteration.len())
        .max()
        .unwrap_or(0);
    let _ = writeln!(
        md,
        "\n## Cost per iteration\n\nMean episode cost of each iteration's episodes (mean ± spread over the seeds).\n"
    );
    let _ = write!(md, "| iteration |");
    for alg in &algs {
        let _ = write!(md, " {alg} |");
    }
    let _ = write!(md, "\n| --- |");
    for _ in &algs {
        let _ = write!(md, " --- |");
    }
    let _ = writeln!(md);
    for it in 0..n_it {
        let _ = write!(md, "| {it} |");
        for alg in &algs {
            let v: Vec<f64> = of(rows, alg)
                .filter_map(|r| r.cost_per_iteration.get(it).copied())
                .collect();
            let _ = write!(md, " {} |", fmt_ms(&v, 2));
        }
        let _ = writeln!(md);
    }
    let failed: Vec<&RunRow> = rows.iter().filter(|r| r.error.is_some()).collect();
    if !failed.is_empty() {
        let _ = writeln!(md, "\n## Runs that failed\n");
        for r in failed {
            let _ = writeln!(
                md,
                "- {} seed {}: {}",
                r.algorithm,
                r.seed,
                r.error.as_deref().unwrap_or_default()
            );
        }
    }
    // The plots: mean over the seeds per iteration.
    let mean_series = |f: fn(&RunRow) -> &Vec<f64>| -> Vec<Series> {
        algs.iter()
            .enumerate()
            .map(|(i, alg)| {
                let pts = (0..n_it)
                    .filter_map(|it| {
                        let v: Vec<f64> = of(rows, alg)
                            .filter_map(|r| f(r).get(it).copied())
                            .collect();
                        mean_spread(&v).map(|(m, _)| (it as f64, m))
                    })
                    .collect();
                Series::line(*alg, pts, PALETTE[i % PALETTE.len()])
            })
            .collect()
    };
    let plots = [
        (
            "comparison_cost.png",
            "Mean episode cost per iteration (mean over the seeds)",
            "cost (summed over the episode)",
            mean_series(|r| &r.cost_per_iteration),
            false,
        ),
        (
            "comparison_distance.png",
            "Final end-effector distance per iteration (mean over the seeds)",
            "distance [m] (log scale)",
            mean_series(|r| &r.distance_per_iteration),
            true,
        ),
    ];
    for (file, title, y, series, log_y) in plots {
        Figure::single(
            720,
            400,
            Plot {
                title: title.into(),
                x_label: "iteration".into(),
                integer_x: true,
                y_label: y.into(),
                log_y,
                series,
                ..Plot::default()
            },
        )
        .save(&out.join(file))
        .with_context(|| format!("writing {file}"))?;
        let _ = writeln!(md, "\n![{title}]({file})");
    }
    let json = serde_json::to_string_pretty(rows).context("the comparison as JSON")?;
    crate::rundir::write_atomic(&out.join("comparison.json"), json.as_bytes())?;
    let path = out.join("comparison.md");
    crate::rundir::write_atomic(&path, md.as_bytes())?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(cost: f64, d: f64) -> Summary {
        serde_json::from_value(serde_json::json!({
            "iterations": 2, "mean_cost_first": 10.0, "mean_cost_last": cost,
            "final_ee_distance": d, "final_joint_error": null, "expected_cost_last": 1.0,
            "noise_free_cost_last": cost, "noise_free_final_ee_distance": d,
            "known_model_optimal_cost": null, "torque_limit_violations": 0,
            "wall_s_per_iteration": 1.0, "learner_ms_per_iteration": 2.0,
            "algorithm": "gps", "episodes_total": 11, "transitions_used": 990
        }))
        .unwrap()
    }

    #[test]
    fn the_table_shows_every_algorithm_its_iterations_and_a_failed_run() {
        let d = tempfile::tempdir().unwrap();
        let row = |alg: &str, seed, cost: Vec<f64>, s: Option<Summary>, e: Option<&str>| RunRow {
            algorithm: alg.into(),
            seed,
            run_dir: d.path().join(alg),
            error: e.map(str::to_string),
            distance_per_iteration: cost.iter().map(|c| c / 100.0).collect(),
            cost_per_iteration: cost,
            summary: s,
        };
        let rows = vec![
            row("gps", 0, vec![10.0, 4.0], Some(summary(4.0, 0.04)), None),
            row("gps", 1, vec![12.0, 6.0], Some(summary(6.0, 0.06)), None),
            row("mbrl-v0.5", 0, vec![10.0], None, Some("it broke")),
        ];
        let args = CompareArgs {
            algorithms: vec![AlgorithmKind::Gps, AlgorithmKind::MbrlV05],
            plant: DemoPlant::Arm2d,
            seeds: vec![0, 1],
            iterations: None,
            disturbance: None,
            out: d.path().to_path_buf(),
        };
        let p = write_comparison(&args, &rows).unwrap();
        let md = std::fs::read_to_string(p).unwrap();
        assert!(
            md.contains("| gps | 2/2 | 10.00 ± 0.00 | 5.00 ± 1.00 | 0.0500 ± 0.0100 |"),
            "{md}"
        );
        assert!(md.contains("| mbrl-v0.5 | 0/1 |"), "{md}");
        assert!(md.contains("| 1 | 5.00 ± 1.00 | — |"), "{md}");
        assert!(md.contains("- mbrl-v0.5 seed 0: it broke"), "{md}");
        for f in [
            "comparison_cost.png",
            "comparison_distance.png",
            "comparison.json",
        ] {
            assert!(d.path().join(f).is_file(), "{f}");
        }
    }

    #[test]
    fn a_disturbance_on_a_velocity_servo_plant_is_refused_before_any_run() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("cmp");
        let args = CompareArgs {
            algorithms: vec![AlgorithmKind::Gps],
            plant: DemoPlant::Arm2d,
            seeds: vec![0],
            iterations: None,
            disturbance: Some(crate::config::DisturbanceKind::Impulse),
            out: out.clone(),
        };
        let e = run_comparison(&args, cli_common::Verbosity::default()).unwrap_err();
        assert!(e.downcast_ref::<UsageError>().is_some(), "{e}");
        assert!(e.to_string().contains("velocity servo"), "{e}");
        assert!(!out.exists(), "nothing is written");
    }

    #[test]
    fn the_algorithms_and_seeds_parse_as_lists() {
        #[derive(Debug, clap::Parser)]
        struct Cli {
            #[command(flatten)]
            c: CompareArgs,
        }
        use clap::Parser;
        let c = Cli::try_parse_from([
            "compare",
            "--algorithms",
            "gps,mbrl-v1.0",
            "--seeds",
            "3,4",
            "--plant",
            "jaco2",
            "--out",
            "x",
        ])
        .unwrap()
        .c;
        assert_eq!(
            c.algorithms,
            vec![AlgorithmKind::Gps, AlgorithmKind::MbrlV10]
        );
        assert_eq!(c.seeds, vec![3, 4]);
        assert!(Cli::try_parse_from(["compare", "--algorithms", "v3", "--out", "x"]).is_err());
    }
}
