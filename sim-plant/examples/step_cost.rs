//! CPU time of the Jaco 2 hot path (one RK4 step; simulated seconds per second), for use under `perf stat` on a loaded machine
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
    // Simulated seconds per second: 100 s at 1 kHz tracking a slow sinusoid about `home` (the
    // criterion bench's workload).
    let home = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];
    let mut x0 = [0.0; 12];
    x0[..6].copy_from_slice(&home);
    sim.reset(&x0)?;
    let mut g = [0.0; 6];
    {
        let (p, d) = sim.plant_and_data();
        sim_plant::Plant::gravity(p, d, &home, &mut g)?;
    }
    let (kp, kd) = (
        [10.0, 10.0, 10.0, 1.0, 1.0, 1.0],
        [1.0, 1.0, 1.0, 0.05, 0.05, 0.05],
    );
    let mut u = [0.0; 6];
    let cpu0 = cpu_time();
    let t = Instant::now();
    for k in 0..100_000 {
        let x = sim.state();
        let s = 0.2 * (k as f64 * 1e-3 * std::f64::consts::PI).sin();
        for i in 0..6 {
            u[i] = g[i] + kp[i] * (home[i] + s - x[i]) - kd[i] * x[6 + i];
        }
        sim.step(&u)?;
    }
    let wall = t.elapsed().as_secs_f64();
    let cpu = cpu_time() - cpu0;
    println!(
        "simulated seconds per second at 1 kHz: {:.0} (wall), {:.0} (CPU)",
        100.0 / wall,
        100.0 / cpu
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
