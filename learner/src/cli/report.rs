//! `learner report --run-dir DIR`: a Markdown report with PNG plots of a run.
//!
//! Plots: mean cost per iteration (log scale), final end-effector distance and joint error per
//! iteration, η / KL / step multiplier per iteration, and the last iteration's joint trajectories
//! against the target.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::config::{RunConfig, StateBlock};
use crate::dataset::Dataset;
use crate::plot::{PALETTE, Plot, Series};
use crate::rundir::RunDir;

/// Arguments of `learner report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// The run directory.
    #[arg(long)]
    pub run_dir: PathBuf,
}

/// Runs `learner report`.
pub fn run(args: &ReportArgs) -> anyhow::Result<()> {
    let path = write_report(&args.run_dir)?;
    println!("{}", path.display());
    Ok(())
}

fn series(points: Vec<(f64, f64)>, k: usize) -> Series {
    Series {
        points,
        color: PALETTE[k % PALETTE.len()],
        markers: false,
    }
}

/// Writes `report.md` and its plots into the run directory; returns the report's path.
pub fn write_report(dir: &Path) -> anyhow::Result<PathBuf> {
    if !dir.join("config.toml").is_file() {
        return Err(super::UsageError(format!(
            "--run-dir {}: no run there (config.toml is missing)",
            dir.display()
        ))
        .into());
    }
    let rd = RunDir::create(dir)?;
    let cfg_text = rd
        .read_config()?
        .with_context(|| format!("{} has no config.toml", dir.display()))?;
    let cfg = RunConfig::parse(&cfg_text, &rd.path("config.toml").display().to_string())?;
    let metrics = rd.read_metrics()?;
    let summary = rd.read_summary()?;
    let n_cond = cfg.conditions.len();
    let by_cond = |f: &dyn Fn(&crate::rundir::IterationMetrics) -> f64| -> Vec<Series> {
        (0..n_cond)
            .map(|c| {
                series(
                    metrics
                        .iter()
                        .filter(|m| m.condition == c)
                        .map(|m| (m.iteration as f64, f(m)))
                        .collect(),
                    c,
                )
            })
            .collect()
    };
    let save = |name: &str, log_y: bool, s: Vec<Series>| -> anyhow::Result<()> {
        Plot {
            width: 560,
            height: 320,
            log_y,
            series: s,
        }
        .save(&rd.path(name))
        .with_context(|| format!("writing {name}"))
    };
    save("cost.png", true, by_cond(&|m| m.mean_cost))?;
    save("ee_distance.png", true, by_cond(&|m| m.final_ee_distance))?;
    save("joint_error.png", true, by_cond(&|m| m.final_joint_error))?;
    let c0 = |f: &dyn Fn(&crate::rundir::IterationMetrics) -> f64| -> Vec<(f64, f64)> {
        metrics
            .iter()
            .filter(|m| m.condition == 0)
            .map(|m| (m.iteration as f64, f(m)))
            .collect()
    };
    save(
        "eta_kl_step.png",
        true,
        vec![
            series(c0(&|m| m.eta), 0),
            series(c0(&|m| m.kl), 1),
            series(c0(&|m| m.step_mult), 2),
        ],
    )?;

    // The last iteration's joint trajectories against the target (condition 0).
    let mut traj_note = String::from("no dataset");
    let ds_path = rd.path("episodes.dat");
    if ds_path.exists() {
        let (episodes, damage) = Dataset::read(&ds_path)?;
        if damage.repaired() {
            eprintln!(
                "learner report: {}: damaged: {damage} (the report uses the intact episodes; `learner run --resume` repairs the file)",
                ds_path.display()
            );
        }
        let last_policy = episodes
            .iter()
            .filter(|e| e.condition == 0 && e.clean)
            .map(|e| e.policy_id)
            .max();
        if let (Some(pid), Some(q)) = (
            last_policy,
            cfg.task.block_start(StateBlock::JointPositions),
        ) {
            let eps: Vec<_> = episodes
                .iter()
                .filter(|e| e.policy_id == pid && e.condition == 0)
                .collect();
            let mut s = Vec::new();
            for j in 0..cfg.task.joints {
                for e in &eps {
                    s.push(series(
                        e.x.iter()
                            .enumerate()
                            .filter_map(|(t, x)| Some((t as f64 * cfg.task.dt, *x.get(q + j)?)))
                            .collect(),
                        j,
                    ));
                }
                if let Some(tq) = &cfg.conditions[0].target_q {
                    let t_end = cfg.task.horizon as f64 * cfg.task.dt;
                    s.push(Series {
                        points: vec![(0.0, tq[j]), (t_end, tq[j])],
                        color: PALETTE[6],
                        markers: false,
                    });
                }
            }
            save("trajectories.png", false, s)?;
            traj_note = format!("{} episodes of policy {pid}", eps.len());
        }
    }

    let mut md = String::new();
    let _ = writeln!(md, "# Learning run: {}\n", dir.display());
    let _ = writeln!(
        md,
        "Plant `{}`, T = {}, dt = {} s, {} condition(s), {} episodes per iteration.\n",
        cfg.task.plant, cfg.task.horizon, cfg.task.dt, n_cond, cfg.run.samples_per_iteration
    );
    if let Some(s) = &summary {
        let _ = writeln!(md, "## Summary\n\n| quantity | value |\n| --- | --- |");
        let _ = writeln!(md, "| iterations | {} |", s.iterations);
        let _ = writeln!(
            md,
            "| mean cost, first iteration | {:.3} |",
            s.mean_cost_first
        );
        let _ = writeln!(
            md,
            "| mean cost, last iteration | {:.3} |",
            s.mean_cost_last
        );
        let _ = writeln!(
            md,
            "| expected (Laplace) cost of the last controller | {:.3} |",
            s.expected_cost_last
        );
        let _ = writeln!(
            md,
            "| noise-free episode of the last controller: cost | {:.3} |",
            s.noise_free_cost_last
        );
        let _ = writeln!(
            md,
            "| noise-free episode: final end-effector distance [m] | {:.4} |",
            s.noise_free_final_ee_distance
        );
        let _ = writeln!(
            md,
            "| noise-free episode: final joint error [rad] | {:.4} |",
            s.noise_free_final_joint_error
        );
        match s.known_model_optimal_cost {
            Some(k) => {
                let _ = writeln!(
                    md,
                    "| known-model optimum (constrained iLQR on the true model, the better of two starts: zero controls and the noise-free episode's actions) | {k:.3} |"
                );
                // The optimum's own final errors: what the cost itself asks for at the last step
                // (the cost weighs the whole trajectory, so even its optimum may end off target).
                if let Some(e) = s.known_model_optimal_final_ee_distance {
                    let _ = writeln!(
                        md,
                        "| known-model optimum: final end-effector distance [m] | {e:.4} |"
                    );
                }
                if let Some(e) = s.known_model_optimal_final_joint_error {
                    let _ = writeln!(
                        md,
                        "| known-model optimum: final joint error [rad] | {e:.4} |"
                    );
                }
                if s.noise_free_cost_last < k - 1e-6 * k.abs().max(1.0) {
                    // box-DDP also starts from the episode's actions and only accepts steps
                    // that lower the cost, so the difference is in the start: the figure's is
                    // the exact reset pose at rest.
                    let _ = writeln!(
                        md,
                        "| note | the learned controller's noise-free episode costs less than the known-model figure, a local optimum from the exact reset pose at rest: the episode starts where the plant was when it began, and on the model the same actions from the exact pose cost more |"
                    );
                }
            }
            None => {
                let _ = writeln!(md, "| known-model optimum | not computed for this plant |");
            }
        }
        let _ = writeln!(
            md,
            "| final end-effector distance, last iteration [m] | {:.4} |",
            s.final_ee_distance
        );
        let _ = writeln!(
            md,
            "| final joint error, last iteration [rad] | {:.4} |",
            s.final_joint_error
        );
        let _ = writeln!(
            md,
            "| torque-limit violations sent | {} |",
            s.torque_limit_violations
        );
        let _ = writeln!(
            md,
            "| wall time per iteration [s] | {:.2} |",
            s.wall_s_per_iteration
        );
        let _ = writeln!(
            md,
            "| learner time per iteration (fit + update) [ms] | {:.1} |\n",
            s.learner_ms_per_iteration
        );
    }
    let _ = writeln!(
        md,
        "## Cost per iteration\n\nMean over the iteration's episodes of the summed true cost (log scale; one line per condition).\n\n![cost](cost.png)\n"
    );
    let _ = writeln!(
        md,
        "## Final end-effector distance [m] per iteration\n\n![ee](ee_distance.png)\n"
    );
    let _ = writeln!(
        md,
        "## Final joint error [rad] per iteration\n\n![joint](joint_error.png)\n"
    );
    let _ = writeln!(
        md,
        "## η (blue), KL (orange), step multiplier (green), condition 0\n\n![eta](eta_kl_step.png)\n"
    );
    let _ = writeln!(
        md,
        "## Last iteration's joint trajectories [rad] against time [s], condition 0\n\n{traj_note}; one colour per joint, the target in black.\n\n![traj](trajectories.png)\n"
    );
    let _ = writeln!(
        md,
        "## Per iteration\n\n| iteration | condition | mean cost | ee [m] | joint [rad] | KL | η | step | used | dropped | fit [ms] | update [ms] |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for m in &metrics {
        let _ = writeln!(
            md,
            "| {} | {} | {:.3} | {:.4} | {:.4} | {:.2} | {:.3e} | {:.2} | {} | {} | {:.1} | {:.1} |",
            m.iteration,
            m.condition,
            m.mean_cost,
            m.final_ee_distance,
            m.final_joint_error,
            m.kl,
            m.eta,
            m.step_mult,
            m.episodes_used,
            m.episodes_dropped,
            m.fit_ms,
            m.update_ms
        );
    }
    let path = rd.path("report.md");
    crate::rundir::write_atomic(&path, md.as_bytes())?;
    Ok(path)
}
