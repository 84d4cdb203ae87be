//! Replays the dynamics fits of a finished run (its configuration and dataset), iteration by
//! iteration, and prints the learner thread's CPU time of each fit: a repeatable workload for
//! profiling the fit on real data (`valgrind --tool=callgrind`).
//!
//! Run: `cargo run --release -p learner --example replay_fit -- RUN_DIR`.

use learner::config::RunConfig;
use learner::dataset::Dataset;
use learner::gps::learner_settings;
use learner_core::dynamics::{DynamicsPriorGmm, fit_initial_state, fit_lr_prior};
use nalgebra::{DMatrix, DVector};
use std::path::PathBuf;

fn to_matrix(rows: &[DVector<f64>]) -> DMatrix<f64> {
    let n = rows.first().map_or(0, |r| r.len());
    DMatrix::from_fn(rows.len(), n, |t, j| rows[t][j])
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = PathBuf::from(std::env::args().nth(1).ok_or("usage: replay_fit RUN_DIR")?);
    let (cfg, _) = RunConfig::load(&dir.join("config.toml"))?;
    let (episodes, _) = Dataset::read(&dir.join("episodes.dat"))?;
    let settings = learner_settings(&cfg);
    let mut prior = DynamicsPriorGmm::new(settings.prior.clone())?;
    let n = cfg.run.samples_per_iteration;
    let mut total = 0.0;
    for (it, batch) in episodes.chunks(n).enumerate() {
        if batch.len() < n {
            break;
        }
        let x: Vec<DMatrix<f64>> = batch.iter().map(|e| to_matrix(&e.x)).collect();
        let u: Vec<DMatrix<f64>> = batch.iter().map(|e| to_matrix(&e.u)).collect();
        let t0 = learner::clock::thread_cpu_ms();
        let em = prior.update(&x, &u)?;
        let d = fit_lr_prior(&x, &u, &prior, &settings.fit)?;
        let x0 = fit_initial_state(&x, Some(&prior), &settings.fit)?;
        let ms = learner::clock::thread_cpu_ms() - t0;
        total += ms;
        println!(
            "iteration {it}: fit {ms:.2} ms, EM {:?} after {} iterations, {} restarts, |F_0| {:.3}, |x0| {:.3}",
            em.status,
            em.iterations,
            em.restarts,
            d.fm[0].norm(),
            x0.0.norm()
        );
    }
    println!("total {total:.1} ms");
    Ok(())
}
