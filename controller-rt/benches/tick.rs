//! One tick's compute: the policy step (u = K(x − x̂) + k + û + Lε), the clamp, the noise draw and
//! the record row, for dX = 12, dU = 6 and dX = 32, dU = 8 (targets < 1 µs and < 2 µs); and a
//! whole `Executor::step` with the Jaco 2 configuration (dX = 18 with forward kinematics); and a
//! whole policy step of a planned episode (its 5 ticks) with a new plan swapped in at every step
//! (MPC) against the same without plans.

mod fixture;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use controller_rt::executor::{compute_step, record_row};
use controller_rt::{Executor, Settings, plan_exchange, policy_exchange};
use shared_types::rng::Rng;
use shared_types::{
    EpisodeRecord, MAX_DU, MAX_DX, MAX_JOINTS, MAX_T, PlantState, PolicyMsg, Zeroed,
};

fn kernel(c: &mut Criterion) {
    let mut g = c.benchmark_group("tick_compute");
    for (dx, du) in [(12u32, 6u32), (32, 8)] {
        let p = fixture::policy(dx, du, MAX_T as u32, 0.01, 1);
        let mut rec = EpisodeRecord::new_boxed();
        rec.dx = dx;
        rec.du = du;
        let mut rng = Rng::new(3);
        let mut x = [0.0; MAX_DX];
        for (j, v) in x.iter_mut().enumerate() {
            *v = 0.1 * j as f64;
        }
        let mut eps = [0.0; MAX_DU];
        let mut u = [0.0; MAX_JOINTS];
        let max = [5.0; MAX_JOINTS];
        let mut t = 0usize;
        g.bench_function(
            BenchmarkId::new("policy_clamp_noise_record", format!("dx{dx}_du{du}")),
            |b| {
                b.iter(|| {
                    rng.fill_normal(&mut eps[..du as usize]);
                    let o = compute_step(&p, t, black_box(&x), &eps, &mut u, &max);
                    record_row(&mut rec, t, &x, &u, &eps, t as u64);
                    t = (t + 1) % MAX_T;
                    black_box(o)
                })
            },
        );
    }
    g.finish();
}

fn executor_step(c: &mut Criterion) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/jaco2.toml");
    let s = Settings::load(&path).unwrap();
    let (dx, du) = (s.layout.dx as u32, s.du() as u32);
    let dt = s.policy_dt_ns() as f64 * 1e-9;
    let (slots, mut intake) = policy_exchange(s.policy_limits());
    let mut p = fixture::policy(dx, du, s.horizon, dt, s.token);
    p.policy_id = 1;
    intake.offer(&p).unwrap();
    let period = s.period_ns;
    let mut exec = Executor::new(s, slots);
    let mut st = PlantState::ZERO;
    st.n_joints = 6;
    st.q = [3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 0.0, 0.0];
    let mut now = 1_000_000_000u64;
    exec.step(now, Some(&st));
    let req = fixture::endless_episodes(exec.settings().token, &st.q[..6]);
    exec.handle_request(&req);
    c.bench_function("executor_step_jaco2_dx18_du6", |b| {
        b.iter(|| {
            now += period;
            st.seq += 1;
            st.stamp_ns = now;
            // A reading that changes (a frozen one would be a safe-stop after 20 states).
            st.q[0] = 3.0 + 1e-6 * (st.seq % 2) as f64;
            exec.step(now, Some(black_box(&st)));
            exec.record_published();
            black_box(exec.command().u[0])
        })
    });
    // (Only when it ran, not filtered out.)
    let c = exec.counters();
    assert!(
        c.ticks < 100 || (c.policy_steps > 1000 && c.safety_events() == 0),
        "{c:?}"
    );
}

/// A policy step's ticks of a planned Jaco 2 episode, timed alone (`iter_custom`); with `swap`, a
/// new plan from the next step is offered (untimed: the intake thread's work) before each;
/// without, the same 2.9 MB copy goes to a scratch buffer, so both start from the same caches.
fn planned_step(c: &mut Criterion) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/jaco2.toml");
    let s = Settings::load(&path).unwrap();
    let (dx, du) = (s.layout.dx as u32, s.du() as u32);
    let dt = s.policy_dt_ns() as f64 * 1e-9;
    let ticks = s.ticks_per_step;
    let mut g = c.benchmark_group("executor_policy_step_jaco2_planned");
    g.sample_size(30);
    for swap in [false, true] {
        let s = s.clone();
        let (slots, mut intake) = policy_exchange(s.policy_limits());
        let (plan_slots, mut plans) = plan_exchange(s.policy_limits());
        let mut p = fixture::policy(dx, du, s.horizon, dt, s.token);
        p.policy_id = 1;
        intake.offer(&p).unwrap();
        let mut plan = fixture::policy(dx, du, s.horizon, dt, s.token);
        let mut scratch = PolicyMsg::new_boxed();
        let period = s.period_ns;
        let mut exec = Executor::with_plans(s, slots, plan_slots);
        let mut st = PlantState::ZERO;
        st.n_joints = 6;
        st.q = [3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 0.0, 0.0];
        let mut now = 1_000_000_000u64;
        exec.step(now, Some(&st));
        let mut req = fixture::endless_episodes(exec.settings().token, &st.q[..6]);
        req.planned = 1;
        exec.handle_request(&req);
        let mut id = 0;
        let name = if swap {
            "plan_swap_every_step"
        } else {
            "policy_only"
        };
        g.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iters {
                    let (episode, next) = exec.plans().unwrap().running();
                    if swap && episode != 0 && next < exec.settings().horizon {
                        id += 1;
                        plan.policy_id = id;
                        plan.episode_id = episode;
                        plan.start_step = next;
                        plans.offer(&plan).unwrap();
                    } else {
                        // SAFETY: both are valid PolicyMsg and do not overlap; copied in place.
                        unsafe { core::ptr::copy_nonoverlapping(&*plan, &mut *scratch, 1) };
                        black_box(&scratch);
                    }
                    let t0 = std::time::Instant::now();
                    for _ in 0..ticks {
                        now += period;
                        st.seq += 1;
                        st.stamp_ns = now;
                        st.q[0] = 3.0 + 1e-6 * (st.seq % 2) as f64;
                        exec.step(now, Some(black_box(&st)));
                        exec.record_published();
                        black_box(exec.take_step());
                    }
                    total += t0.elapsed();
                }
                total
            })
        });
        let c = exec.counters();
        assert!(
            c.ticks < 100 || (c.policy_steps > 1000 && c.safety_events() == 0),
            "{c:?}"
        );
        if swap && c.ticks >= 100 {
            // Every step but an episode's first runs a plan of its own.
            assert!(c.plans_applied * 10 > c.policy_steps * 9, "{c:?}");
        }
    }
    g.finish();
}

criterion_group!(benches, kernel, executor_step, planned_step);
criterion_main!(benches);
