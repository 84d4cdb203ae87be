//! Benchmarks of the trajectory optimisers (issue 3), T = 100.
//!
//! Run: `cargo bench -p learner --bench trajopt`.

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use learner::traj_opt::ilqr::{Ilqr, IlqrSettings, QuadraticCost};
use learner::traj_opt::lg_update::{ActionLimits, LgUpdate, LgUpdateSettings};
use learner::traj_opt::lqr::{self, LqrProblem, LqrSolution, LqrWorkspace};
use learner::traj_opt::models::TwoLinkArmModel;
use learner::traj_opt::testing::random_lg_problem;
use nalgebra::{DMatrix, DVector};
use std::hint::black_box;

const T: usize = 100;

/// A well-conditioned LQ problem (the dynamics and cost of a random KL-update problem).
fn lq_problem(nx: usize, nu: usize) -> LqrProblem {
    let (_, info) = random_lg_problem(nx, nu, T, 42);
    LqrProblem {
        nx,
        nu,
        fm: info.dynamics.fm,
        fv: info.dynamics.fv,
        cm: info.cost.cm,
        cv: info.cost.cv,
    }
}

fn bench_lqr_backward(c: &mut Criterion) {
    for (nx, nu) in [(12, 6), (32, 8)] {
        let p = lq_problem(nx, nu);
        let mut ws = LqrWorkspace::new(nx, nu);
        let mut sol = LqrSolution::zeros(nx, nu, T);
        c.bench_function(&format!("lqr_backward/n{nx}_m{nu}_T{T}"), |b| {
            b.iter(|| black_box(lqr::backward(black_box(&p), &mut ws, &mut sol)))
        });
    }
}

fn bench_kl_update(c: &mut Criterion) {
    let (prev, info) = random_lg_problem(26, 6, T, 7);
    // Report how many passes the search takes on this problem.
    let r = LgUpdate::new(&prev, &info, LgUpdateSettings::default())
        .unwrap()
        .solve(1.0);
    eprintln!(
        "kl_update dX=26 dU=6: status {:?}, {} backward passes, eta {:?}",
        r.status, r.backward_passes, r.eta_history
    );
    c.bench_function("kl_update/eta_search_dx26_du6_T100", |b| {
        b.iter(|| {
            let mut s =
                LgUpdate::new(black_box(&prev), &info, LgUpdateSettings::default()).unwrap();
            black_box(s.solve(1.0))
        })
    });
    let mut s = LgUpdate::new(&prev, &info, LgUpdateSettings::default()).unwrap();
    let mut ctrl = s.new_controller();
    c.bench_function("kl_update/one_backward_dx26_du6_T100", |b| {
        b.iter(|| black_box(s.backward(black_box(1.0), &mut ctrl)))
    });
    let limits = ActionLimits::symmetric(&DVector::from_element(6, 0.5));
    let settings = LgUpdateSettings::builder()
        .action_limits(limits)
        .build()
        .unwrap();
    c.bench_function("kl_update/eta_search_torque_limited_dx26_du6_T100", |b| {
        b.iter(|| {
            let mut s = LgUpdate::new(black_box(&prev), &info, settings.clone()).unwrap();
            black_box(s.solve(1.0))
        })
    });
}

fn bench_ilqr(c: &mut Criterion) {
    let model = TwoLinkArmModel {
        dt: 0.02,
        ..TwoLinkArmModel::default()
    };
    let cost = QuadraticCost {
        x_goal: DVector::from_vec(vec![1.0, 0.5, 0.0, 0.0]),
        q: DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 1.0, 0.1, 0.1])),
        r: DMatrix::identity(2, 2) * 1e-2,
        qf: DMatrix::identity(4, 4) * 100.0,
    };
    let settings = IlqrSettings::builder()
        .action_limits(ActionLimits::symmetric(&DVector::from_element(2, 5.0)))
        .build();
    let x0 = DVector::zeros(4);
    c.bench_function("ilqr/one_iteration_two_link_arm_reach_T100", |b| {
        b.iter_batched(
            || {
                Ilqr::new(
                    &model,
                    &cost,
                    &x0,
                    vec![DVector::zeros(2); T],
                    settings.clone(),
                )
                .unwrap()
            },
            |mut s| black_box(s.iterate()),
            BatchSize::SmallInput,
        )
    });
}

criterion_group!(benches, bench_lqr_backward, bench_kl_update, bench_ilqr);
criterion_main!(benches);
