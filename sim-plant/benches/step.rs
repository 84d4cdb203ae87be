//! Benchmarks: one RK4 physics step of the Jaco 2 (four forward-dynamics evaluations), one
//! forward-dynamics evaluation, the analytic derivatives of the joint accelerations and of a
//! semi-implicit Euler step, and simulated seconds per wall second at 1 kHz.
//!
//! `cargo bench -p sim-plant`

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use sim_plant::derivatives::{AccelerationDerivatives, StepDerivatives, step_derivatives};
use sim_plant::{IntegratorSettings, Jaco2Settings, Method, Plant, Simulator, jaco2};

const HOME: [f64; 6] = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];

fn home_state() -> [f64; 12] {
    let mut x = [0.0; 12];
    x[..6].copy_from_slice(&HOME);
    x[6..].copy_from_slice(&[0.3, -0.2, 0.4, 0.5, -0.6, 0.7]);
    x
}

fn benches(c: &mut Criterion) {
    let plant = jaco2(&Jaco2Settings::default()).unwrap();
    let x = home_state();

    let mut d = plant.create_data();
    let mut qdd = [0.0; 6];
    c.bench_function("jaco2_forward_dynamics", |b| {
        b.iter(|| {
            plant
                .forward_dynamics(
                    &mut d,
                    black_box(&x[..6]),
                    black_box(&x[6..]),
                    &[0.1; 6],
                    &mut qdd,
                )
                .unwrap();
            black_box(qdd[0])
        })
    });

    let mut acc = AccelerationDerivatives::new(6);
    c.bench_function("jaco2_acceleration_derivatives", |b| {
        b.iter(|| {
            plant
                .acceleration_derivatives(&mut d, black_box(&x), &[0.1; 6], &mut acc)
                .unwrap();
            black_box(acc.jac[0])
        })
    });

    // The discrete step iLQR differentiates: one semi-implicit Euler step of 10 ms, with fx, fu.
    let euler = IntegratorSettings {
        method: Method::SemiImplicitEuler,
        physics_dt: 0.01,
        ..IntegratorSettings::default()
    };
    let mut ws = StepDerivatives::new(6);
    let (mut xn, mut fx, mut fu) = ([0.0; 12], [0.0; 144], [0.0; 72]);
    c.bench_function("jaco2_euler_step_derivatives_10ms", |b| {
        b.iter(|| {
            step_derivatives(
                &plant,
                &mut d,
                &mut ws,
                &euler,
                1,
                black_box(&x),
                &[0.1; 6],
                &mut xn,
                &mut fx,
                &mut fu,
            )
            .unwrap();
            black_box(fx[0])
        })
    });

    let mut sim = Simulator::new(plant.clone(), IntegratorSettings::default()).unwrap();
    let mut next = [0.0; 12];
    c.bench_function("jaco2_rk4_step_1khz", |b| {
        b.iter(|| {
            sim.step_from(black_box(&x), black_box(&[0.1; 6]), &mut next)
                .unwrap();
            black_box(next[0])
        })
    });

    // Simulated seconds per wall second: 1 s of the arm at 1 kHz tracking a slow sinusoid about
    // `home` with PD feedback and the gravity torque of `home` as feedforward (normal motion: one
    // RK4 step per millisecond; the controller's own cost is a few multiplications).
    let mut g_home = [0.0; 6];
    plant.gravity(&mut d, &HOME, &mut g_home).unwrap();
    let kp = [10.0, 10.0, 10.0, 1.0, 1.0, 1.0];
    let kd = [1.0, 1.0, 1.0, 0.05, 0.05, 0.05];
    c.bench_function("jaco2_simulate_1s_at_1khz", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let mut sim = Simulator::new(plant.clone(), IntegratorSettings::default()).unwrap();
                sim.reset(&home_state()).unwrap();
                let mut u = [0.0; 6];
                let t = Instant::now();
                for k in 0..1000 {
                    let x = sim.state();
                    let s = 0.2 * (k as f64 * 1e-3 * std::f64::consts::PI).sin();
                    for i in 0..6 {
                        u[i] = g_home[i] + kp[i] * (HOME[i] + s - x[i]) - kd[i] * x[6 + i];
                    }
                    sim.step(&u).unwrap();
                }
                total += t.elapsed();
                black_box(sim.state()[0]);
            }
            total
        })
    });
}

criterion_group! {
    name = step;
    config = Criterion::default().warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3));
    targets = benches
}
criterion_main!(step);
