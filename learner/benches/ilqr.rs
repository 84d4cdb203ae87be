//! Benchmark: one iLQR / box-DDP iteration of a Jaco 2 reach with the true model (analytic
//! derivatives of a semi-implicit Euler step), T = 100, dt = 0.01 s: derivatives along the
//! trajectory, the backward pass with the box-QP torque limits, and the line-search rollout(s).
//! Also the parts alone (derivatives; backward pass) and a whole solve.
//!
//! `cargo bench -p learner --bench ilqr`

use std::hint::black_box;
use std::time::Duration;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use learner::baseline::jaco_reach_problem;
use learner_core::traj_opt::ilqr::{Ilqr, IlqrSettings};
use nalgebra::DVector;

fn benches(c: &mut Criterion) {
    let (dynamics, cost, x0, limits) = jaco_reach_problem(0.01).expect("the Jaco reach");
    let settings = IlqrSettings::builder()
        .max_iterations(200)
        .action_limits(limits)
        .build();
    let us = vec![DVector::zeros(6); 100];
    let fresh = || Ilqr::new(&dynamics, &cost, &x0, us.clone(), settings.clone()).expect("valid");

    // The first iteration from zero torques (the arm held by the base's gravity compensation).
    c.bench_function("ilqr_jaco2_reach_iteration_t100", |b| {
        b.iter_batched(
            fresh,
            |mut s| black_box(s.iterate().map(|_| s.cost()).ok()),
            BatchSize::SmallInput,
        )
    });
    // A mid-solve iteration: after three accepted iterations.
    c.bench_function("ilqr_jaco2_reach_iteration_t100_after_3", |b| {
        b.iter_batched(
            || {
                let mut s = fresh();
                for _ in 0..3 {
                    let _ = s.iterate();
                }
                s
            },
            |mut s| black_box(s.iterate().map(|_| s.cost()).ok()),
            BatchSize::SmallInput,
        )
    });
    let mut s = fresh();
    c.bench_function("ilqr_jaco2_reach_derivatives_t100", |b| {
        b.iter(|| {
            s.calc_diff();
            black_box(s.jacobians().0[0][(0, 0)])
        })
    });
    c.bench_function("ilqr_jaco2_reach_backward_t100", |b| {
        b.iter(|| black_box(s.backward()))
    });
    c.bench_function("ilqr_jaco2_reach_solve_t100", |b| {
        b.iter_batched(
            fresh,
            |mut s| black_box(s.solve().cost),
            BatchSize::SmallInput,
        )
    });
}

criterion_group! {
    name = ilqr;
    config = Criterion::default().warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3)).sample_size(30);
    targets = benches
}
criterion_main!(ilqr);
