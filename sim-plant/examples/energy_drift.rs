//! Measures the energy drift of the unforced, frictionless Jaco 2 released at rest from the
//! `horizontal` pose, for several integrator settings (the measurement behind the default).
//!
//! `cargo run --release -p sim-plant --example energy_drift`

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use std::time::Instant;

use sim_plant::{IntegratorSettings, Jaco2Settings, Method, Plant, Simulator, jaco2};

fn main() -> Result<(), sim_plant::SimError> {
    let pi = std::f64::consts::PI;
    let mut x0 = [0.0; 12];
    x0[..6].copy_from_slice(&[pi, pi / 2.0, pi, pi, 0.0, pi / 2.0]);
    let cases: Vec<(&str, IntegratorSettings)> = vec![
        ("default", IntegratorSettings::default()),
        (
            "RK4 1 kHz, no substeps",
            IntegratorSettings {
                max_substep_rotation: f64::INFINITY,
                ..IntegratorSettings::default()
            },
        ),
        (
            "RK4 10 kHz, no substeps",
            IntegratorSettings {
                physics_dt: 1e-4,
                max_substep_rotation: f64::INFINITY,
                ..IntegratorSettings::default()
            },
        ),
        (
            "RK4 1 kHz, substeps <= 10 mrad",
            IntegratorSettings {
                max_substep_rotation: 1e-2,
                ..IntegratorSettings::default()
            },
        ),
        (
            "RK4 1 kHz, substeps <= 2 mrad",
            IntegratorSettings {
                max_substep_rotation: 2e-3,
                max_substeps: 256,
                ..IntegratorSettings::default()
            },
        ),
        (
            "semi-implicit Euler 1 kHz",
            IntegratorSettings {
                method: Method::SemiImplicitEuler,
                ..IntegratorSettings::default()
            },
        ),
    ];
    for armature in [false, true] {
        println!("armature {armature}:");
        for (name, settings) in &cases {
            let plant = jaco2(&Jaco2Settings {
                armature,
                position_limits: false,
                ..Jaco2Settings::default()
            })?;
            let mut sim = Simulator::new(plant, settings.clone())?;
            sim.reset(&x0)?;
            let e0 = {
                let (p, d) = sim.plant_and_data();
                p.energy(d, &x0)?
            };
            let mut worst: f64 = 0.0;
            let mut worst_half: f64 = 0.0;
            let mut vmax: f64 = 0.0;
            let t = Instant::now();
            let steps = (2.0 / sim.dt()).round() as usize;
            for k in 0..steps {
                sim.step(&[0.0; 6])?;
                let x = sim.state().to_vec();
                vmax = x[6..].iter().fold(vmax, |m, v| m.max(v.abs()));
                let (p, d) = sim.plant_and_data();
                let de = (p.energy(d, &x)? - e0).abs();
                worst = worst.max(de);
                if k < steps / 4 {
                    worst_half = worst_half.max(de);
                }
            }
            println!(
                "  {name:34} max |dE| 0.5 s {worst_half:9.2e} J, 2 s {worst:9.2e} J; max |qd| {vmax:6.1} rad/s; wall {:6.1} ms",
                t.elapsed().as_secs_f64() * 1e3
            );
        }
    }
    Ok(())
}
