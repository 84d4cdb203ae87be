//! Benchmarks of the trajectory optimisers (issue 3), T = 100.
//!
//! Run: `cargo bench -p learner-core --bench trajopt`.
//!
//! Times are **thread CPU time** (`CLOCK_THREAD_CPUTIME_ID`), not wall time: the development
//! machine is shared by several builds, and CPU time is what the solver costs. Set
//! `TRAJOPT_BENCH_WALL=1` to measure wall time instead.
//!
//! Measured 2026-12-21 on an AMD EPYC with AVX-512 (family 26), idle but for the benchmark,
//! thread CPU time, final code of the day: `lqr_backward` n=12/m=6 49.2 µs (target 60), n=32/m=8
//! 364 µs (target 800), KL update 4.16 ms (target 8); n=12 alternated with the build before the
//! day's changes (the AVX-512 step of `traj_opt::fixed`, six 12-row columns per tile; the
//! buffer swap; the register transposes): 45.3 / 44.7 / 48.7 µs against 58.3 / 59.3 / 60.2 µs.
//! The host is slower by spells (the unchanged KL update 6.6–7.7 ms): then n=12 took 55–78 µs
//! against 73–105 µs, so the 60 µs target is met only outside them. Callgrind
//! (which runs the AVX2 step: valgrind has no AVX-512), one n=12 pass: 0.77 M → 0.69 M
//! instructions (the value function goes to the solution by a swap of buffers, not a copy)
//! → 0.64 M (`Fᵀ`, `K` and the mirrored triangles of `Q` and `V` by 4×4 register transposes).
//!
//! Measured 2026-12-17 on the 2-core development VM, now an AMD EPYC with AVX2 + FMA and no
//! AVX-512 (load 4–5 from other builds), thread CPU time, criterion intervals, run alternately
//! with the previous build: `lqr_backward` n=12/m=6 178–184 µs with the size-specialised step
//! (`traj_opt::fixed`, 12-row AVX2 tiles), against 328–339 µs for the general path on the same
//! machine; n=32/m=8 (general path, unchanged) 1.98–2.03 ms against 1.99–2.12 ms. On this
//! machine neither target (60 µs, 0.8 ms) is met. Callgrind, one n=12/m=6 pass: 2.43 M
//! instructions before, 0.77 M after. Measure instruction counts with
//! `valgrind --tool=callgrind --toggle-collect='learner_core::traj_opt::lqr::backward*' <bench binary>
//! --bench --profile-time 2 lqr_backward/n12` (divide by the number of calls of `backward`).
//!
//! Measured 2026-12-12 on the 2-core development VM (Xeon with AVX-512, load 2–4 from other
//! builds, so ±15 %), thread CPU time, criterion intervals: `lqr_backward` n=12/m=6
//! 112–117 µs (target 60 µs), n=32/m=8 0.71–0.76 ms (target 0.8 ms); KL update with the GPS
//! η search, dX=26/dU=6, 8.2–9.5 ms in 6 backward passes (target 8 ms), with the log-secant
//! search 6.0–6.9 ms; one backward pass of it 0.46–0.50 ms. Before the AVX-512 kernel and the
//! unrolled Cholesky: 150–170 µs, 0.85–1.0 ms and 10 ms.
//!
//! KL update after the KL from `M̄` (2026-12-17, issue 3), measured on another VM: AMD EPYC with
//! AVX2 + FMA and no AVX-512 (so `gemm_acc`'s 8 × 4 tiles), 2 vCPUs, load 4–6.7, which makes
//! these figures 2–3× the Xeon's and not comparable with them; old and new binaries alternated,
//! four criterion runs each (medians): GPS search 24.6–28.1 ms before → 22.4–26.9 ms after
//! (runs paired in time: 25.0/25.8/28.1/24.6 → 22.5/22.4/26.9/22.8), still 6 backward passes
//! and the same η sequence `[1, 10, 3.162, 5.623, 7.499, 6.494]`; log-secant search
//! 18.3–19.7 → 15.3–15.9 ms; torque-limited GPS search 30.2–42.3 → 29.0–31.8 ms; one
//! backward pass (unchanged code) 1.29–1.69 ms both, which is the noise. Callgrind
//! instructions per update (`LgUpdate::new` + `solve`, `--toggle-collect` on both):
//! GPS search 175.1 M → 147.0 M (−16 %): KL 26.8 M → 3.7 M per search, Laplace cost
//! 4.9 M → 0.9 M, setup 11.3 M → 10.4 M; forward passes 71 M and backward passes 61 M
//! unchanged. Torque-limited search 230.8 M → 202.7 M. Paired runs: 4–13 % less CPU time.
//! Callgrind: `valgrind --tool=callgrind
//! --toggle-collect='learner_core::traj_opt::lg_update::LgUpdate::solve'
//! --toggle-collect='learner_core::traj_opt::lg_update::LgUpdate::new'
//! target/release/deps/trajopt-<hash> --bench kl_update/eta_search_dx26 --profile-time 3`, then
//! divide by the calls (`callgrind_annotate --tree=calling`; the bench binary makes one more
//! `LgUpdate` than it solves).

mod cpu_time;

use criterion::{BatchSize, Criterion};
use learner_core::cost::QuadraticCost;
use learner_core::traj_opt::ilqr::{Ilqr, IlqrSettings};
use learner_core::traj_opt::lg_update::{ActionLimits, EtaSearch, LgUpdate, LgUpdateSettings};
use learner_core::traj_opt::lqr::{self, LqrProblem, LqrSolution, LqrWorkspace};
use learner_core::traj_opt::models::TwoLinkArmModel;
use learner_core::traj_opt::testing::random_lg_problem;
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

fn bench_lqr_backward<M: criterion::measurement::Measurement + 'static>(c: &mut Criterion<M>) {
    for (nx, nu) in [(12, 6), (32, 8)] {
        let p = lq_problem(nx, nu);
        let mut ws = LqrWorkspace::new(nx, nu);
        let mut sol = LqrSolution::zeros(nx, nu, T);
        c.bench_function(&format!("lqr_backward/n{nx}_m{nu}_T{T}"), |b| {
            b.iter(|| black_box(lqr::backward(black_box(&p), &mut ws, &mut sol)))
        });
    }
}

fn bench_kl_update<M: criterion::measurement::Measurement + 'static>(c: &mut Criterion<M>) {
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
    let secant = LgUpdateSettings::builder()
        .eta_search(EtaSearch::LogSecant)
        .build()
        .unwrap();
    c.bench_function("kl_update/eta_search_log_secant_dx26_du6_T100", |b| {
        b.iter(|| {
            let mut s = LgUpdate::new(black_box(&prev), &info, secant.clone()).unwrap();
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

fn bench_ilqr<M: criterion::measurement::Measurement + 'static>(c: &mut Criterion<M>) {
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

/// Thread CPU time as a criterion measurement.
struct ThreadCpuTime;

struct NanosFormatter;

impl criterion::measurement::ValueFormatter for NanosFormatter {
    fn scale_values(&self, typical: f64, values: &mut [f64]) -> &'static str {
        let (factor, unit) = if typical < 1e3 {
            (1.0, "ns")
        } else if typical < 1e6 {
            (1e-3, "µs")
        } else if typical < 1e9 {
            (1e-6, "ms")
        } else {
            (1e-9, "s")
        };
        values.iter_mut().for_each(|v| *v *= factor);
        unit
    }
    fn scale_throughputs(
        &self,
        _typical: f64,
        _t: &criterion::Throughput,
        values: &mut [f64],
    ) -> &'static str {
        values.iter_mut().for_each(|v| *v = 1e9 / *v);
        "elem/s"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

impl criterion::measurement::Measurement for ThreadCpuTime {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        cpu_time::thread_cpu_ns()
    }
    fn end(&self, i: u64) -> u64 {
        cpu_time::thread_cpu_ns().saturating_sub(i)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn criterion::measurement::ValueFormatter {
        &NanosFormatter
    }
}

fn main() {
    if std::env::var_os("TRAJOPT_BENCH_WALL").is_some() {
        let mut c = Criterion::default().configure_from_args();
        run_all(&mut c);
        c.final_summary();
    } else {
        let mut c = Criterion::default()
            .with_measurement(ThreadCpuTime)
            .configure_from_args();
        run_all(&mut c);
        c.final_summary();
    }
}

fn run_all<M: criterion::measurement::Measurement + 'static>(c: &mut Criterion<M>) {
    bench_lqr_backward(c);
    bench_kl_update(c);
    bench_ilqr(c);
}
