//! CPU time of the Jaco 2 hot path, for use under `perf stat` on a loaded machine
//! (task-clock counts only the time the process actually ran).
//!
//! `perf stat -e task-clock cargo run --release -p sim-plant --example step_cost`

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use std::hint::black_box;
use std::time::Instant;

use sim_plant::{IntegratorSettings, Jaco2Settings, Simulator, jaco2};

fn main() -> Result<(), sim_plant::SimError> {
    let plant = jaco2(&Jaco2Settings::default())?;
    let mut x = [0.0; 12];
    x[..6].copy_from_slice(&[4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233]);
    x[6..].copy_from_slice(&[0.3, -0.2, 0.4, 0.5, -0.6, 0.7]);
    let mut sim = Simulator::new(plant, IntegratorSettings::default())?;
    let mut next = [0.0; 12];
    let n = 1_000_000;
    let cpu0 = cpu_time();
    let t = Instant::now();
    for _ in 0..n {
        sim.step_from(black_box(&x), black_box(&[0.1; 6]), &mut next)?;
        black_box(&next);
    }
    let wall = t.elapsed().as_secs_f64();
    let cpu = cpu_time() - cpu0;
    println!(
        "RK4 step: {:.3} us wall, {:.3} us CPU per step ({n} steps)",
        wall / n as f64 * 1e6,
        cpu / n as f64 * 1e6
    );
    Ok(())
}

/// CPU time of this process [s] from /proc/self/stat (utime + stime, in clock ticks of 10 ms).
fn cpu_time() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = s
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let ticks: f64 = fields.get(11).and_then(|v| v.parse().ok()).unwrap_or(0.0)
        + fields.get(12).and_then(|v| v.parse().ok()).unwrap_or(0.0);
    ticks / 100.0
}
