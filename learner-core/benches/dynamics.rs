//! Benchmarks of dynamics learning at the size of the Jaco 2 task: `T = 100`, `dX = 26`, `dU = 6`,
//! a 20-episode buffer, 20 clusters, `N = 5` new episodes per iteration.
//!
//! Run with `cargo bench -p learner-core --bench dynamics`. The data are rollouts of a random
//! two-regime piecewise-linear system (seeded) under a fixed nominal force plus exploration
//! noise from nearly the same initial state, as a learning loop records them: a tube of points
//! along time, which is what the mixture clusters in practice. The EM iteration count on
//! unstructured blob data (random initial states, white inputs) is printed too.

mod cpu_time;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use learner_core::dynamics::{
    DynamicsPriorGmm, FitSettings, GmmSettings, PriorGmmSettings, fit_initial_state, fit_lr_prior,
};
use nalgebra::{DMatrix, DVector};
use shared_types::rng::Rng;
use std::hint::black_box;

const T: usize = 100;
const DX: usize = 26;
const DU: usize = 6;

struct System {
    a: [DMatrix<f64>; 2],
    b: [DMatrix<f64>; 2],
}

fn system(rng: &mut Rng) -> System {
    system_sized(DX, DU, rng)
}

/// A random two-regime system with `dx` states and `du` inputs.
fn system_sized(dx: usize, du: usize, rng: &mut Rng) -> System {
    let mk_a = |rng: &mut Rng| {
        DMatrix::from_fn(dx, dx, |r, c| {
            (if r == c { 0.97 } else { 0.0 }) + 0.03 * rng.normal() / (dx as f64).sqrt()
        })
    };
    let a = [mk_a(rng), mk_a(rng)];
    let b = [
        DMatrix::from_fn(dx, du, |_, _| 0.1 * rng.normal()),
        DMatrix::from_fn(dx, du, |_, _| 0.1 * rng.normal()),
    ];
    System { a, b }
}

/// Episodes as a learning loop records them: every episode starts near the same state and follows
/// the same smooth nominal force plus exploration noise, so the points form a tube along time
/// that crosses the regime boundary (`x_0 = 0`) part-way.
fn episodes(sys: &System, n: usize, rng: &mut Rng) -> (Vec<DMatrix<f64>>, Vec<DMatrix<f64>>) {
    let (dx, du) = sys.b[0].shape();
    let mut xs = Vec::new();
    let mut us = Vec::new();
    for _ in 0..n {
        let mut x = DMatrix::zeros(T, dx);
        let mut u = DMatrix::zeros(T, du);
        let mut xt = DVector::from_fn(
            dx,
            |r, _| if r == 0 { -1.0 } else { 0.0 } + 0.01 * rng.normal(),
        );
        for t in 0..T {
            let phase = t as f64 / T as f64 * std::f64::consts::TAU;
            let ut = DVector::from_fn(du, |r, _| (phase + r as f64).sin() + 0.1 * rng.normal());
            x.row_mut(t).tr_copy_from(&xt);
            u.row_mut(t).tr_copy_from(&ut);
            let r = usize::from(xt[0] > 0.0);
            xt = &sys.a[r] * &xt
                + &sys.b[r] * &ut
                + DVector::from_fn(
                    dx,
                    |r, _| if r == 0 { 0.04 } else { 0.0 } + 0.01 * rng.normal(),
                );
        }
        xs.push(x);
        us.push(u);
    }
    (xs, us)
}

/// Unstructured data: random initial states and white inputs fill a blob with no clusters, the
/// slow case for EM (reported for comparison).
fn blob_episodes(sys: &System, n: usize, rng: &mut Rng) -> (Vec<DMatrix<f64>>, Vec<DMatrix<f64>>) {
    let mut xs = Vec::new();
    let mut us = Vec::new();
    for _ in 0..n {
        let mut x = DMatrix::zeros(T, DX);
        let mut u = DMatrix::zeros(T, DU);
        let mut xt = DVector::from_fn(DX, |_, _| rng.normal());
        for t in 0..T {
            let ut = DVector::from_fn(DU, |_, _| rng.normal());
            x.row_mut(t).tr_copy_from(&xt);
            u.row_mut(t).tr_copy_from(&ut);
            let r = usize::from(xt[0] > 0.0);
            xt = &sys.a[r] * &xt
                + &sys.b[r] * &ut
                + DVector::from_fn(DX, |_, _| 0.01 * rng.normal());
        }
        xs.push(x);
        us.push(u);
    }
    (xs, us)
}

/// Median thread-CPU time of `reps` runs of `f` [ms].
fn cpu_median(reps: usize, mut f: impl FnMut()) -> f64 {
    let mut v: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = cpu_time::thread_cpu_ms();
            f();
            cpu_time::thread_cpu_ms() - t0
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[reps / 2]
}

fn settings() -> PriorGmmSettings {
    PriorGmmSettings {
        max_clusters: 20,
        min_samples_per_cluster: 40,
        max_samples: 20,
        ..PriorGmmSettings::default()
    }
}

/// The Box2D arm's size (`dX = 7`, `dU = 2`, `T = 100`): the learner's fit of one iteration as
/// `ConditionLearner::iterate` runs it (prior update with 5 new episodes into a full 20-episode
/// buffer, per-step fit, initial state).
fn arm_bench(c: &mut Criterion) {
    let mut rng = Rng::new(7);
    let sys = system_sized(7, 2, &mut rng);
    let (bx, bu) = episodes(&sys, 20, &mut rng);
    let (nx, nu) = episodes(&sys, 5, &mut rng);
    let mut prior = DynamicsPriorGmm::new(settings()).expect("settings");
    let first = prior.update(&bx, &bu).expect("first update");
    let fit = FitSettings::default();
    let mut p = prior.clone();
    let warm = p.update(&nx, &nu).expect("warm update");
    eprintln!(
        "arm size (D = 16): EM cold start {} iterations ({:?}); warm-started update {} iterations ({:?}), {} clusters, {} points",
        first.iterations,
        first.status,
        warm.iterations,
        warm.status,
        p.gmm().map_or(0, |g| g.clusters()),
        p.point_count()
    );
    {
        // The E-step alone at the arm's size (the register-chunked kernel, `D ≤ 32`).
        let mut all_x = bx[5..].to_vec();
        all_x.extend_from_slice(&nx);
        let mut all_u = bu[5..].to_vec();
        all_u.extend_from_slice(&nu);
        let data = learner_core::dynamics::episodes::all_points(&all_x, &all_u);
        let gmm = p.gmm().expect("gmm").clone();
        let name = format!(
            "dynamics/e_step arm size ({} points, D={}, K={})",
            data.ncols(),
            data.nrows(),
            gmm.clusters()
        );
        c.bench_function(&name, |b| b.iter(|| black_box(gmm.log_obs(&data))));
    }
    let mut capped_settings = settings();
    capped_settings.gmm.max_iterations = learner_core::gps::LEARNER_EM_MAX_ITERATIONS;
    let mut capped = DynamicsPriorGmm::new(capped_settings).expect("settings");
    capped.update(&bx, &bu).expect("first update");
    for (name, start) in [
        (
            "dynamics/arm_fit (dX=7, dU=2, T=100, N=5, buffer 20, K=20; EM to convergence)",
            &prior,
        ),
        (
            "dynamics/arm_fit (dX=7, dU=2, T=100, N=5, buffer 20, K=20; learner's EM cap)",
            &capped,
        ),
    ] {
        let mut p = start.clone();
        let r = p.update(&nx, &nu).expect("update");
        eprintln!("{name}: {} EM iterations ({:?})", r.iterations, r.status);
        c.bench_function(name, |b| {
            b.iter_batched(
                || start.clone(),
                |mut p| {
                    p.update(&nx, &nu).expect("update");
                    let d = fit_lr_prior(&nx, &nu, &p, &fit).expect("fit");
                    let x0 = fit_initial_state(&nx, Some(&p), &fit).expect("x0");
                    black_box((d, x0))
                },
                BatchSize::LargeInput,
            )
        });
    }
}

fn benches(c: &mut Criterion) {
    let mut rng = Rng::new(42);
    let sys = system(&mut rng);
    let (bx, bu) = episodes(&sys, 20, &mut rng);
    let (nx, nu) = episodes(&sys, 5, &mut rng);
    let mut prior = DynamicsPriorGmm::new(settings()).expect("settings");
    let first = prior.update(&bx, &bu).expect("first update");
    let fit = FitSettings::default();
    {
        let (cx, cu) = blob_episodes(&sys, 20, &mut rng);
        let (dx, du) = blob_episodes(&sys, 5, &mut rng);
        let mut p = DynamicsPriorGmm::new(settings()).expect("settings");
        p.update(&cx, &cu).expect("blob update");
        let start = std::time::Instant::now();
        let warm = p.update(&dx, &du).expect("blob warm update");
        eprintln!(
            "EM on unstructured blob data: warm-started update {} iterations ({:?}) in {:.0} ms",
            warm.iterations,
            warm.status,
            start.elapsed().as_secs_f64() * 1e3
        );
    }
    {
        let mut p = prior.clone();
        let warm = p.update(&nx, &nu).expect("warm update");
        eprintln!(
            "EM: cold start {} iterations ({:?}); warm-started update {} iterations ({:?}), {} clusters, {} points",
            first.iterations,
            first.status,
            warm.iterations,
            warm.status,
            p.gmm().map_or(0, |g| g.clusters()),
            p.point_count()
        );
        eprintln!(
            "EM log-likelihood per point, warm start: {:?}",
            warm.history
                .iter()
                .map(|l| l / p.point_count() as f64)
                .collect::<Vec<_>>()
        );
    }

    {
        // Thread-CPU medians of the same operations (steady under other users' load).
        let mut all_x = bx[5..].to_vec();
        all_x.extend_from_slice(&nx);
        let mut all_u = bu[5..].to_vec();
        all_u.extend_from_slice(&nu);
        let data = learner_core::dynamics::episodes::all_points(&all_x, &all_u);
        let mut warm = prior.clone();
        warm.update(&nx, &nu).expect("update");
        let gmm = warm.gmm().expect("gmm").clone();
        let total = cpu_median(15, || {
            let mut p = prior.clone();
            p.update(&nx, &nu).expect("update");
            black_box(fit_lr_prior(&nx, &nu, &p, &fit).expect("fit"));
        });
        let fit_only = cpu_median(15, || {
            black_box(fit_lr_prior(&nx, &nu, &warm, &fit).expect("fit"));
        });
        let e = cpu_median(15, || {
            black_box(gmm.log_obs(&data));
        });
        let two = GmmSettings {
            max_iterations: 2,
            tolerance: 0.0,
            tolerance_per_point: 0.0,
            ..GmmSettings::default()
        };
        let em2 = cpu_median(15, || {
            let mut g = gmm.clone();
            black_box(g.em(&data, &two).expect("em"));
        });
        eprintln!(
            "thread-CPU medians: update+fit {total:.1} ms, fit {fit_only:.1} ms, E-step {e:.1} ms, \
             one EM iteration (E+M) {:.1} ms",
            em2 - e
        );
    }

    c.bench_function(
        "dynamics/prior_update_and_fit (N=5, buffer 20, K=20)",
        |b| {
            b.iter_batched(
                || prior.clone(),
                |mut p| {
                    p.update(&nx, &nu).expect("update");
                    black_box(fit_lr_prior(&nx, &nu, &p, &fit).expect("fit"))
                },
                BatchSize::LargeInput,
            )
        },
    );

    let mut warm = prior.clone();
    warm.update(&nx, &nu).expect("update");
    c.bench_function("dynamics/fit_lr_prior (N=5, T=100)", |b| {
        b.iter(|| black_box(fit_lr_prior(&nx, &nu, &warm, &fit).expect("fit")))
    });

    // One EM iteration = E-step + M-step. em() with max_iterations = 2 runs E, M, E; the E-step
    // alone is benchmarked too, so one iteration = em2 − e_step.
    let mut all_x = bx[5..].to_vec();
    all_x.extend_from_slice(&nx);
    let mut all_u = bu[5..].to_vec();
    all_u.extend_from_slice(&nu);
    let data = learner_core::dynamics::episodes::all_points(&all_x, &all_u);
    let gmm = warm.gmm().expect("gmm").clone();
    c.bench_function("dynamics/e_step (1980 points, D=58, K=20)", |b| {
        b.iter(|| black_box(gmm.log_obs(&data)))
    });
    let two = GmmSettings {
        max_iterations: 2,
        tolerance: 0.0,
        tolerance_per_point: 0.0,
        ..GmmSettings::default()
    };
    c.bench_function("dynamics/em_2_iterations (E, M, E)", |b| {
        b.iter_batched(
            || gmm.clone(),
            |mut g| black_box(g.em(&data, &two).expect("em")),
            BatchSize::LargeInput,
        )
    });
}

criterion_group! {
    name = dynamics;
    config = Criterion::default().sample_size(20);
    targets = arm_bench, benches
}
criterion_main!(dynamics);
