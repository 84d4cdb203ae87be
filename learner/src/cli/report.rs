//! `learner report --run-dir DIR`: a Markdown report with PNG plots of a run.
//!
//! Plots (each with a title, axis names with units and a legend): the mean cost per iteration
//! against the known-model optimum; the final end-effector distance and joint error per
//! iteration; the trust region's η, KL and step multiplier; the trajectory distribution of the
//! first and last iteration (mean ± 2σ over the iteration's episodes, per joint and per
//! end-effector coordinate, with the target) and the end-effector distance over time. A value that
//! does not apply (no target of that kind) reads "—".

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use sim_plant::{AnyPlant, Plant};

use crate::config::{RunConfig, StateBlock};
use crate::dataset::{Dataset, Episode};
use crate::plot::{BLACK_RGB, Band, Figure, PALETTE, Plot, Series};
use crate::rundir::{IterationMetrics, RunDir};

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

/// What the report prints for a value that does not apply.
pub const NOT_APPLICABLE: &str = "—";

/// `v` with `prec` decimals, or "—" when it is not finite (does not apply).
pub fn fmt_value(v: f64, prec: usize) -> String {
    if v.is_finite() {
        format!("{v:.prec$}")
    } else {
        NOT_APPLICABLE.to_string()
    }
}

fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| NOT_APPLICABLE.to_string(), |v| fmt_value(v, prec))
}

/// Mean and standard deviation over episodes at each time step (episodes shorter than `t` are
/// left out of step `t`).
fn mean_std(series: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
    let t_max = series.iter().map(Vec::len).max().unwrap_or(0);
    (0..t_max)
        .map(|t| {
            let v: Vec<f64> = series
                .iter()
                .filter_map(|s| s.get(t).copied())
                .filter(|v| v.is_finite())
                .collect();
            if v.is_empty() {
                return (f64::NAN, f64::NAN);
            }
            let n = v.len() as f64;
            let m = v.iter().sum::<f64>() / n;
            let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
            (m, var.sqrt())
        })
        .unzip()
}

/// The distribution of one quantity over an iteration's episodes: mean line and ±2σ band.
fn distribution(
    label: &str,
    dt: f64,
    values: &[Vec<f64>],
    color: [u8; 3],
    series: &mut Vec<Series>,
    bands: &mut Vec<Band>,
) {
    let (m, s) = mean_std(values);
    let x: Vec<f64> = (0..m.len()).map(|t| t as f64 * dt).collect();
    bands.push(Band {
        label: Some(format!("{label}: mean ± 2σ")),
        x: x.clone(),
        lower: m.iter().zip(&s).map(|(m, s)| m - 2.0 * s).collect(),
        upper: m.iter().zip(&s).map(|(m, s)| m + 2.0 * s).collect(),
        color,
    });
    series.push(Series {
        label: None,
        points: x.into_iter().zip(m).collect(),
        color,
        style: crate::plot::Style::Line,
    });
}

/// One run's data, as the report reads it.
struct RunData {
    cfg: RunConfig,
    metrics: Vec<IterationMetrics>,
    episodes: Vec<Episode>,
    /// The policy id that ran in iteration `i` for condition `c`: `policy_ids[i][c]`.
    policy_ids: Vec<Vec<Option<u64>>>,
    /// The evaluation's episodes (`evaluation.json`; empty for runs of before it).
    evaluation: Vec<crate::rundir::EvaluationEpisode>,
}

impl RunData {
    /// The clean episodes of iteration `it`, condition `c`.
    fn iteration_episodes(&self, it: usize, c: usize) -> Vec<&Episode> {
        let Some(pid) = self
            .policy_ids
            .get(it)
            .and_then(|p| p.get(c).copied().flatten())
        else {
            return Vec::new();
        };
        self.episodes
            .iter()
            .filter(|e| e.policy_id == pid && e.condition as usize == c && e.clean)
            .collect()
    }

    /// The evaluation episode `label` (`a`–`d`) of condition `c`, if the run has it.
    fn evaluation_episode(&self, label: &str, c: usize) -> Option<&Episode> {
        let ev = self
            .evaluation
            .iter()
            .find(|e| e.label == label && e.condition == c)?;
        self.episodes
            .iter()
            .find(|e| e.request_id == ev.request_id && e.episode_id == ev.episode_id)
    }

    /// The noise-free episode of the final controller (after the last iteration's), if any.
    fn noise_free_episode(&self, last_it: usize, c: usize) -> Option<&Episode> {
        if !self.evaluation.is_empty() {
            return self.evaluation_episode("a", c);
        }
        let pid = self.policy_ids.get(last_it)?.get(c).copied().flatten()?;
        self.episodes
            .iter()
            .rfind(|e| e.condition as usize == c && e.clean && e.policy_id > pid)
    }

    fn joint_unit(&self) -> &'static str {
        if self.cfg.task.plant == "pointmass" {
            "m"
        } else {
            "rad"
        }
    }
}

/// The end-effector position of every step of `e` (needs the joint positions in the state).
fn ee_path(
    plant: &AnyPlant,
    data: &mut sim_plant::AnyData,
    e: &Episode,
    q_at: usize,
    joints: usize,
) -> Vec<[f64; 3]> {
    e.x.iter()
        .map(|x| {
            x.as_slice()
                .get(q_at..q_at + joints)
                .and_then(|q| plant.frame_position(data, None, q).ok())
                .unwrap_or([f64::NAN; 3])
        })
        .collect()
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
    let timings = rd.read_timings()?;
    let summary = rd.read_summary()?;
    let n_cond = cfg.conditions.len();
    let n_it = metrics.iter().map(|m| m.iteration + 1).max().unwrap_or(0);
    let ds_path = rd.path("episodes.dat");
    let episodes = if ds_path.exists() {
        let (episodes, damage) = Dataset::read(&ds_path)?;
        if damage.repaired() {
            tracing::warn!(
                "{}: damaged: {damage} (the report uses the intact episodes; `learner run --resume` repairs the file)",
                ds_path.display()
            );
        }
        episodes
    } else {
        Vec::new()
    };
    let policy_ids = (0..n_it)
        .map(|it| {
            (0..n_cond)
                .map(|c| {
                    rd.read_policy(&RunDir::policy_name(it, c))
                        .ok()
                        .map(|p| p.policy_id)
                })
                .collect()
        })
        .collect();
    let run = RunData {
        cfg,
        metrics,
        episodes,
        policy_ids,
        evaluation: rd.read_evaluation()?.unwrap_or_default(),
    };
    let cfg = &run.cfg;
    let metrics = &run.metrics;

    let save = |name: &str, fig: Figure| -> anyhow::Result<()> {
        fig.save(&rd.path(name))
            .with_context(|| format!("writing {name}"))
    };
    let by_cond = |f: &dyn Fn(&IterationMetrics) -> f64| -> Vec<Series> {
        (0..n_cond)
            .map(|c| {
                Series::line(
                    format!("condition {c}"),
                    metrics
                        .iter()
                        .filter(|m| m.condition == c)
                        .map(|m| (m.iteration as f64, f(m)))
                        .collect(),
                    PALETTE[c % PALETTE.len()],
                )
            })
            .collect()
    };
    let any_finite =
        |f: &dyn Fn(&IterationMetrics) -> f64| metrics.iter().any(|m| f(m).is_finite());
    let span = (0.0, n_it.saturating_sub(1) as f64);
    let mut pictures: Vec<(&str, &str, String)> = Vec::new();

    // Cost per iteration, against the known-model optimum.
    let mut cost = by_cond(&|m| m.mean_cost);
    if let Some(k) = summary.as_ref().and_then(|s| s.known_model_optimal_cost) {
        cost.push(Series::dashed(
            "known-model optimum (box-DDP)",
            vec![(span.0, k), (span.1, k)],
            BLACK_RGB,
        ));
    }
    save(
        "cost.png",
        Figure::single(
            640,
            360,
            Plot {
                title: "Mean episode cost per iteration".into(),
                x_label: "iteration".into(),
                integer_x: true,
                y_label: "cost (summed over the episode, log scale)".into(),
                log_y: true,
                series: cost,
                ..Plot::default()
            },
        ),
    )?;
    pictures.push((
        "Cost per iteration",
        "cost.png",
        "Mean over the iteration's episodes of the summed true cost, one line per condition; dashed: the known-model optimum (mean over the conditions).".into(),
    ));
    if any_finite(&|m| m.final_ee_distance) {
        save(
            "ee_distance.png",
            Figure::single(
                640,
                360,
                Plot {
                    title: "Final end-effector distance to the target per iteration".into(),
                    x_label: "iteration".into(),
                    integer_x: true,
                    y_label: "distance [m] (log scale)".into(),
                    log_y: true,
                    series: by_cond(&|m| m.final_ee_distance),
                    ..Plot::default()
                },
            ),
        )?;
        pictures.push((
            "Final end-effector distance per iteration",
            "ee_distance.png",
            "Mean over the iteration's episodes of the distance at the last step.".into(),
        ));
    }
    if any_finite(&|m| m.final_joint_error) {
        let unit = run.joint_unit();
        save(
            "joint_error.png",
            Figure::single(
                640,
                360,
                Plot {
                    title: "Final joint error per iteration".into(),
                    x_label: "iteration".into(),
                    integer_x: true,
                    y_label: format!("‖q − q_target‖ [{unit}] (log scale)"),
                    log_y: true,
                    series: by_cond(&|m| m.final_joint_error),
                    ..Plot::default()
                },
            ),
        )?;
        pictures.push((
            "Final joint error per iteration",
            "joint_error.png",
            "Mean over the iteration's episodes of the joint-space distance at the last step."
                .into(),
        ));
    }
    let c0 = |f: &dyn Fn(&IterationMetrics) -> f64| -> Vec<(f64, f64)> {
        metrics
            .iter()
            .filter(|m| m.condition == 0)
            .map(|m| (m.iteration as f64, f(m)))
            .collect()
    };
    save(
        "eta_kl_step.png",
        Figure::single(
            640,
            360,
            Plot {
                title: "Trust region per iteration, condition 0".into(),
                x_label: "iteration".into(),
                integer_x: true,
                y_label: "value (log scale)".into(),
                log_y: true,
                series: vec![
                    Series::line("η (KL dual variable)", c0(&|m| m.eta), PALETTE[0]),
                    Series::line("KL(p ‖ p_old) [nats]", c0(&|m| m.kl), PALETTE[1]),
                    Series::line("step multiplier", c0(&|m| m.step_mult), PALETTE[2]),
                ],
                ..Plot::default()
            },
        ),
    )?;
    pictures.push((
        "Trust region",
        "eta_kl_step.png",
        "The dual variable η that enforces KL ≤ ε, the KL divergence of the new trajectory distribution from the old, and the step multiplier that scales ε.".into(),
    ));

    // Trajectory distributions, condition 0: the first and the last iteration.
    let traj_notes = trajectory_pictures(&run, n_it, &rd, &mut pictures)?;
    evaluation_picture(&run, &rd, &mut pictures)?;

    let mut md = String::new();
    let _ = writeln!(md, "# Learning run: {}\n", dir.display());
    let _ = writeln!(
        md,
        "Plant `{}`, T = {}, dt = {} s, {} condition(s), {} episodes per iteration.\n",
        cfg.task.plant, cfg.task.horizon, cfg.task.dt, n_cond, cfg.run.samples_per_iteration
    );
    if let Some(s) = &summary {
        let ju = run.joint_unit();
        let rows: Vec<(String, String)> = vec![
            ("iterations".into(), s.iterations.to_string()),
            (
                "mean cost, first iteration".into(),
                fmt_value(s.mean_cost_first, 3),
            ),
            (
                "mean cost, last iteration".into(),
                fmt_value(s.mean_cost_last, 3),
            ),
            (
                "expected (Laplace) cost of the last controller".into(),
                fmt_value(s.expected_cost_last, 3),
            ),
            (
                "noise-free episode of the last controller: cost".into(),
                fmt_value(s.noise_free_cost_last, 3),
            ),
            (
                "noise-free episode: final end-effector distance [m]".into(),
                fmt_value(s.noise_free_final_ee_distance, 4),
            ),
            (
                format!("noise-free episode: final joint error [{ju}]"),
                fmt_value(s.noise_free_final_joint_error, 4),
            ),
            (
                "known-model optimum: box-DDP with speed penalties on the simulator's own model, the better of two starts (zero controls, the noise-free episode's actions)".into(),
                s.known_model_optimal_cost
                    .map_or_else(|| "not computed for this plant".into(), |k| fmt_value(k, 3)),
            ),
            (
                "known-model optimum: final end-effector distance [m]".into(),
                fmt_opt(s.known_model_optimal_final_ee_distance, 4),
            ),
            (
                format!("known-model optimum: final joint error [{ju}]"),
                fmt_opt(s.known_model_optimal_final_joint_error, 4),
            ),
            (
                "final end-effector distance, last iteration [m]".into(),
                fmt_value(s.final_ee_distance, 4),
            ),
            (
                format!("final joint error, last iteration [{ju}]"),
                fmt_value(s.final_joint_error, 4),
            ),
            (
                "policy steps beyond the command limits, before the clamp".into(),
                s.torque_limit_violations.to_string(),
            ),
            (
                "commands the plant clamped or refused (its own flags)".into(),
                s.plant_commands_clamped.to_string(),
            ),
            (
                "untrusted messages dropped (records / statuses)".into(),
                format!(
                    "{} / {}",
                    s.untrusted_records_dropped, s.untrusted_statuses_dropped
                ),
            ),
            ("algorithm".into(), s.algorithm.clone()),
            (
                "learning stopped early (every episode of the plan aborted) at iteration".into(),
                s.stopped_at_iteration
                    .map_or_else(|| NOT_APPLICABLE.to_string(), |i| i.to_string()),
            ),
            (
                "episodes run / transitions learnt from".into(),
                format!("{} / {}", s.episodes_total, s.transitions_used),
            ),
            (
                "(b) noise-free with MPC: cost".into(),
                fmt_opt(s.mpc_noise_free_cost, 3),
            ),
            (
                "(b) noise-free with MPC: final end-effector distance [m]".into(),
                fmt_opt(s.mpc_noise_free_final_ee_distance, 4),
            ),
            (
                "disturbance of (c) and (d)".into(),
                s.disturbance.clone().unwrap_or_else(|| NOT_APPLICABLE.into()),
            ),
            (
                "(c) disturbed, the controller alone: cost / final end-effector distance [m]"
                    .into(),
                format!(
                    "{} / {}",
                    fmt_opt(s.disturbed_cost, 3),
                    fmt_opt(s.disturbed_final_ee_distance, 4)
                ),
            ),
            (
                "(d) disturbed, with MPC: cost / final end-effector distance [m]".into(),
                format!(
                    "{} / {}",
                    fmt_opt(s.disturbed_mpc_cost, 3),
                    fmt_opt(s.disturbed_mpc_final_ee_distance, 4)
                ),
            ),
            (
                "MPC plan latency (state in → plan published), median / p99 [ms]".into(),
                format!(
                    "{} / {}",
                    fmt_opt(s.mpc_plan_latency_ms_median, 2),
                    fmt_opt(s.mpc_plan_latency_ms_p99, 2)
                ),
            ),
            (
                "wall time per iteration [s]".into(),
                fmt_value(s.wall_s_per_iteration, 2),
            ),
            (
                "learner time per iteration (fit + update) [ms]".into(),
                fmt_value(s.learner_ms_per_iteration, 1),
            ),
        ];
        let _ = writeln!(md, "## Summary\n\n| quantity | value |\n| --- | --- |");
        for (k, v) in rows {
            let _ = writeln!(md, "| {k} | {v} |");
        }
        if let Some(k) = s.known_model_optimal_cost
            && s.noise_free_cost_last < k - 1e-6 * k.abs().max(1.0)
        {
            // box-DDP also starts from the episode's actions and only accepts steps that lower
            // the cost, so the difference is in the start: the figure's is the exact reset pose
            // at rest.
            let _ = writeln!(
                md,
                "| note | the learned controller's noise-free episode costs less than the known-model figure, a local optimum from the exact reset pose at rest: the episode starts where the plant was when it began, and on the model the same actions from the exact pose cost more |"
            );
        }
        let _ = writeln!(md);
    }
    for (title, file, caption) in &pictures {
        let _ = writeln!(md, "## {title}\n\n{caption}\n\n![{title}]({file})\n");
    }
    if !traj_notes.is_empty() {
        let _ = writeln!(md, "{traj_notes}\n");
    }
    let ju = run.joint_unit();
    let _ = writeln!(
        md,
        "## Per iteration\n\n| iteration | condition | mean cost | ee [m] | joint [{ju}] | KL | η | step | used | dropped | fit [ms] | update [ms] |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for m in metrics {
        // The measured times of the line, from timings.jsonl ("—" where it has none).
        let t = timings
            .iter()
            .rfind(|t| t.iteration == m.iteration && t.condition == m.condition);
        let (fit_ms, update_ms) = t.map_or((f64::NAN, f64::NAN), |t| (t.fit_ms, t.update_ms));
        let eta = if m.eta.is_finite() {
            format!("{:.3e}", m.eta)
        } else {
            NOT_APPLICABLE.into()
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {eta} | {} | {} | {} | {} | {} |",
            m.iteration,
            m.condition,
            fmt_value(m.mean_cost, 3),
            fmt_value(m.final_ee_distance, 4),
            fmt_value(m.final_joint_error, 4),
            fmt_value(m.kl, 2),
            fmt_value(m.step_mult, 2),
            m.episodes_used,
            m.episodes_dropped,
            fmt_value(fit_ms, 1),
            fmt_value(update_ms, 1)
        );
    }
    let path = rd.path("report.md");
    crate::rundir::write_atomic(&path, md.as_bytes())?;
    Ok(path)
}

/// The labels of the evaluation's episodes and what they are.
const EVALUATION_LABELS: [(&str, &str); 4] = [
    ("a", "(a) undisturbed, the controller alone"),
    ("b", "(b) undisturbed, with MPC"),
    ("c", "(c) disturbed, the controller alone"),
    ("d", "(d) disturbed, with MPC"),
];

/// The end-effector distance to the target over time of the evaluation's episodes (a)–(d) of
/// condition 0 (`evaluation_distance.png`), when the run has (b), (c) or (d) and an end-effector
/// target.
fn evaluation_picture(
    run: &RunData,
    rd: &RunDir,
    pictures: &mut Vec<(&'static str, &'static str, String)>,
) -> anyhow::Result<()> {
    let task = &run.cfg.task;
    let (Some(target), Some(q_at)) = (
        run.cfg.conditions[0].target_ee.as_ref(),
        task.block_start(StateBlock::JointPositions),
    ) else {
        return Ok(());
    };
    if !run.evaluation.iter().any(|e| e.label != "a") {
        return Ok(());
    }
    let Ok(plant) = AnyPlant::from_name(&task.plant, None) else {
        return Ok(());
    };
    let mut data = plant.create_data();
    let mut series = Vec::new();
    for (i, (label, name)) in EVALUATION_LABELS.iter().enumerate() {
        let Some(e) = run.evaluation_episode(label, 0) else {
            continue;
        };
        let points = ee_path(&plant, &mut data, e, q_at, task.joints)
            .iter()
            .enumerate()
            .map(|(t, p)| {
                let d = (0..3)
                    .map(|k| (p[k] - target.get(k).copied().unwrap_or(0.0)).powi(2))
                    .sum::<f64>()
                    .sqrt();
                (t as f64 * task.dt, d)
            })
            .collect();
        let color = PALETTE[i % PALETTE.len()];
        series.push(if *label == "a" || *label == "c" {
            Series::dashed(*name, points, color)
        } else {
            Series::line(*name, points, color)
        });
    }
    let d = &run.cfg.disturbance;
    let what = match d.kind {
        crate::config::DisturbanceKind::Impulse => format!(
            "an impulse of {:?} N·m for {} s from policy step {} ({:.2} s)",
            d.tau,
            d.duration_s,
            d.step,
            f64::from(d.step) * task.dt
        ),
        crate::config::DisturbanceKind::Payload => {
            format!("a payload of {} kg at the end effector", d.payload_kg)
        }
        crate::config::DisturbanceKind::None => "none".into(),
    };
    rd_save(
        rd,
        "evaluation_distance.png",
        Figure::single(
            760,
            400,
            Plot {
                title: "End-effector distance to the target: the last policy alone and with MPC"
                    .into(),
                x_label: "time [s]".into(),
                y_label: "distance [m]".into(),
                series,
                ..Plot::default()
            },
        ),
    )?;
    pictures.push((
        "Disturbed and undisturbed, alone and with MPC",
        "evaluation_distance.png",
        format!(
            "Noise-free episodes of the last policy, condition 0, the same seed: dashed the policy alone, solid re-planned by MPC every policy step on the learned model; disturbance of (c) and (d): {what}."
        ),
    ));
    Ok(())
}

/// The trajectory-distribution pictures of condition 0 (first and last iteration): joint
/// positions, end-effector coordinates, end-effector distance over time. Returns a note for
/// what could not be drawn.
fn trajectory_pictures(
    run: &RunData,
    n_it: usize,
    rd: &RunDir,
    pictures: &mut Vec<(&'static str, &'static str, String)>,
) -> anyhow::Result<String> {
    let cfg = &run.cfg;
    let task = &cfg.task;
    let Some(last_it) = n_it.checked_sub(1) else {
        return Ok("No iteration has finished: no trajectories to draw.".into());
    };
    let last = run.iteration_episodes(last_it, 0);
    let first = run.iteration_episodes(0, 0);
    if last.is_empty() {
        return Ok(format!(
            "No clean episode of iteration {last_it} (condition 0) is in the dataset: no trajectories to draw."
        ));
    }
    let Some(q_at) = task.block_start(StateBlock::JointPositions) else {
        return Ok("The state has no joint positions: no trajectories to draw.".into());
    };
    let joints = task.joints;
    let dt = task.dt;
    let t_end = task.horizon.saturating_sub(1) as f64 * dt;
    let cond = &cfg.conditions[0];
    let noise_free = run.noise_free_episode(last_it, 0);
    let unit = run.joint_unit();
    let (c_first, c_last) = (PALETTE[1], PALETTE[0]);
    let it_label = |it: usize| format!("iteration {it}");
    let show_first = last_it > 0 && !first.is_empty();

    // Joint positions, one panel per joint.
    let panels: Vec<Plot> = (0..joints)
        .map(|j| {
            let (mut series, mut bands) = (Vec::new(), Vec::new());
            let values = |eps: &[&Episode]| -> Vec<Vec<f64>> {
                eps.iter()
                    .map(|e| {
                        e.x.iter()
                            .map(|x| x.get(q_at + j).copied().unwrap_or(f64::NAN))
                            .collect()
                    })
                    .collect()
            };
            if show_first {
                distribution(
                    &it_label(0),
                    dt,
                    &values(&first),
                    c_first,
                    &mut series,
                    &mut bands,
                );
            }
            distribution(
                &it_label(last_it),
                dt,
                &values(&last),
                c_last,
                &mut series,
                &mut bands,
            );
            if let Some(e) = noise_free {
                series.push(Series::line(
                    "noise-free, final controller",
                    e.x.iter()
                        .enumerate()
                        .map(|(t, x)| (t as f64 * dt, x.get(q_at + j).copied().unwrap_or(f64::NAN)))
                        .collect(),
                    PALETTE[2],
                ));
            }
            if let Some(tq) = &cond.target_q
                && let Some(g) = tq.get(j)
            {
                series.push(Series::dashed(
                    "target",
                    vec![(0.0, *g), (t_end, *g)],
                    BLACK_RGB,
                ));
            }
            Plot {
                hide_legend: j > 0,
                title: format!("joint {}", j + 1),
                x_label: "time [s]".into(),
                y_label: format!("q{} [{unit}]", j + 1),
                bands,
                series,
                ..Plot::default()
            }
        })
        .collect();
    let cols = joints.clamp(1, 3);
    let rows = joints.div_ceil(cols) as u32;
    let n_eps = |eps: &[&Episode]| eps.len();
    let what = if show_first {
        format!(
            "iteration 0 ({} episodes) and iteration {last_it} ({} episodes)",
            n_eps(&first),
            n_eps(&last)
        )
    } else {
        format!("iteration {last_it} ({} episodes)", n_eps(&last))
    };
    rd_save(
        rd,
        "trajectories.png",
        Figure {
            width: 380 * cols as u32,
            height: 300 * rows + 40,
            title: Some(
                "Joint positions, condition 0: mean ± 2σ over each iteration's episodes".into(),
            ),
            columns: cols,
            panels,
        },
    )?;
    pictures.push((
        "Joint trajectories",
        "trajectories.png",
        format!(
            "The trajectory distribution of {what}: the mean over the iteration's episodes and a band of ± 2 standard deviations, per joint; the noise-free episode of the final controller; the target dashed."
        ),
    ));

    // End-effector coordinates and distance, from the simulator's forward kinematics.
    let Ok(plant) = AnyPlant::from_name(&task.plant, None) else {
        return Ok(format!(
            "Plant `{}` has no kinematics here: no end-effector trajectories.",
            task.plant
        ));
    };
    if plant.nq() != joints {
        return Ok(String::new());
    }
    let mut data = plant.create_data();
    let mut paths = |eps: &[&Episode]| -> Vec<Vec<[f64; 3]>> {
        eps.iter()
            .map(|e| ee_path(&plant, &mut data, e, q_at, joints))
            .collect()
    };
    let first_paths = paths(&first);
    let last_paths = paths(&last);
    let nf_path = noise_free.map(|e| paths(&[e]).remove(0));
    let axes = ["x", "y", "z"];
    let panels: Vec<Plot> = (0..3)
        .map(|k| {
            let (mut series, mut bands) = (Vec::new(), Vec::new());
            let coord = |ps: &[Vec<[f64; 3]>]| -> Vec<Vec<f64>> {
                ps.iter()
                    .map(|p| p.iter().map(|v| v[k]).collect())
                    .collect()
            };
            if show_first {
                distribution(
                    &it_label(0),
                    dt,
                    &coord(&first_paths),
                    c_first,
                    &mut series,
                    &mut bands,
                );
            }
            distribution(
                &it_label(last_it),
                dt,
                &coord(&last_paths),
                c_last,
                &mut series,
                &mut bands,
            );
            if let Some(p) = &nf_path {
                series.push(Series::line(
                    "noise-free, final controller",
                    p.iter()
                        .enumerate()
                        .map(|(t, v)| (t as f64 * dt, v[k]))
                        .collect(),
                    PALETTE[2],
                ));
            }
            if let Some(g) = cond.target_ee.as_ref().and_then(|t| t.get(k)) {
                series.push(Series::dashed(
                    "target",
                    vec![(0.0, *g), (t_end, *g)],
                    BLACK_RGB,
                ));
            }
            Plot {
                hide_legend: k > 0,
                title: format!("end effector {}", axes[k]),
                x_label: "time [s]".into(),
                y_label: format!("{} [m]", axes[k]),
                bands,
                series,
                ..Plot::default()
            }
        })
        .collect();
    rd_save(
        rd,
        "ee_trajectories.png",
        Figure {
            width: 1140,
            height: 340,
            title: Some(
                "End-effector position, condition 0: mean ± 2σ over each iteration's episodes"
                    .into(),
            ),
            columns: 3,
            panels,
        },
    )?;
    pictures.push((
        "End-effector trajectories",
        "ee_trajectories.png",
        format!(
            "The end effector's position in the base frame (forward kinematics of the recorded joint positions), {what}: mean ± 2σ per coordinate; the target dashed."
        ),
    ));
    let Some(target) = cond.target_ee.as_ref().filter(|t| t.len() >= 3) else {
        return Ok(String::new());
    };
    let dist = |ps: &[Vec<[f64; 3]>]| -> Vec<Vec<f64>> {
        ps.iter()
            .map(|p| {
                p.iter()
                    .map(|v| {
                        ((v[0] - target[0]).powi(2)
                            + (v[1] - target[1]).powi(2)
                            + (v[2] - target[2]).powi(2))
                        .sqrt()
                    })
                    .collect()
            })
            .collect()
    };
    let (mut series, mut bands) = (Vec::new(), Vec::new());
    if show_first {
        distribution(
            &it_label(0),
            dt,
            &dist(&first_paths),
            c_first,
            &mut series,
            &mut bands,
        );
    }
    distribution(
        &it_label(last_it),
        dt,
        &dist(&last_paths),
        c_last,
        &mut series,
        &mut bands,
    );
    if let Some(p) = &nf_path {
        let d = dist(std::slice::from_ref(p)).remove(0);
        series.push(Series::line(
            "noise-free, final controller",
            d.into_iter()
                .enumerate()
                .map(|(t, v)| (t as f64 * dt, v))
                .collect(),
            PALETTE[2],
        ));
    }
    rd_save(
        rd,
        "ee_distance_time.png",
        Figure::single(
            640,
            360,
            Plot {
                title: "End-effector distance to the target over the episode, condition 0".into(),
                x_label: "time [s]".into(),
                y_label: "distance [m]".into(),
                bands,
                series,
                ..Plot::default()
            },
        ),
    )?;
    pictures.push((
        "End-effector distance over time",
        "ee_distance_time.png",
        format!("The distance to the target at each step, {what}: mean ± 2σ."),
    ));
    Ok(String::new())
}

fn rd_save(rd: &RunDir, name: &str, fig: Figure) -> anyhow::Result<()> {
    fig.save(&rd.path(name))
        .with_context(|| format!("writing {name}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_that_does_not_apply_reads_as_a_dash() {
        assert_eq!(fmt_value(f64::NAN, 3), "—");
        assert_eq!(fmt_value(1.23456, 2), "1.23");
        assert_eq!(fmt_opt(None, 2), "—");
        assert_eq!(fmt_opt(Some(f64::NAN), 2), "—");
    }

    #[test]
    fn mean_and_std_are_per_step_over_the_episodes() {
        let (m, s) = mean_std(&[vec![1.0, 2.0], vec![3.0, 2.0], vec![2.0]]);
        assert_eq!(m, vec![2.0, 2.0]);
        assert!((s[0] - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(s[1], 0.0);
    }
}
