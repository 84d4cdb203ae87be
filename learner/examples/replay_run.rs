//! Replays a finished single-condition run's learning offline: the same configuration, the
//! episodes its dataset holds, iteration by iteration through the learner (fit + KL-constrained
//! update), printing what each update did. The learner is deterministic given its episodes, so
//! this reproduces a run's updates (up to changes in the code since) without the plant, for
//! studying an update that went wrong.
//!
//! Run: `cargo run --release -p learner --example replay_run -- RUN_DIR`.

use learner::config::RunConfig;
use learner::dataset::{Dataset, Episode};
use learner::gps::{initial_controller, learner_settings, trajectories};
use learner::run::{build_cost, initial_state};
use learner_core::gps::ConditionLearner;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = PathBuf::from(std::env::args().nth(1).ok_or("usage: replay_run RUN_DIR")?);
    let (cfg, _) = RunConfig::load(&dir.join("config.toml"))?;
    let (mut episodes, _) = Dataset::read(&dir.join("episodes.dat"))?;
    // Only the clean episodes were fitted (a refused policy's request leaves a record of no
    // steps, and aborted episodes are dropped).
    episodes.retain(|e| e.clean && e.x.len() == cfg.task.horizon);
    let x0 = initial_state(&cfg, 0)?;
    let cost = build_cost(&cfg, 0, None)?;
    let mut learner = ConditionLearner::new(
        initial_controller(&cfg, &x0)?,
        vec![x0; cfg.task.horizon],
        cfg.algorithm.eta0,
        learner_settings(&cfg),
    )?;
    let n = cfg.run.samples_per_iteration;
    for (it, batch) in episodes.chunks(n).enumerate() {
        if batch.len() < n {
            break;
        }
        let refs: Vec<&Episode> = batch.iter().collect();
        let r = learner.iterate(&trajectories(&refs), cost.as_ref(), 0)?;
        println!(
            "iteration {it}: policy {} cost {:.1} kl {:.2} eta {:.3e} step {:.2} expected {:.1} status {:?} EM {}, max |K| {:.1} at step 0, {:.1} after",
            batch[0].policy_id,
            r.mean_cost,
            r.kl,
            r.eta,
            r.step_mult,
            r.expected_cost,
            r.status,
            r.em_iterations,
            learner.controller.feedback[0].amax(),
            learner.controller.feedback[1..]
                .iter()
                .map(|k| k.amax())
                .fold(0.0, f64::max)
        );
    }
    Ok(())
}
