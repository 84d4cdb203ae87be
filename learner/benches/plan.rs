//! Benchmark: the MPC planner's latency on the Jaco 2 reach (`config/learn_jaco2.toml`: dX = 18,
//! dU = 6, T = 100 steps of 0.05 s) on a learned model fitted on simulated episodes (10 episodes
//! of the initial controller with its exploration noise on the simulator's model, the learner's
//! own fit: GMM prior + per-step fits), for the remaining horizons 100, 50 and 10 steps: one
//! warm-started iLQR iteration, and the default budget of `learner mpc`
//! ([`learner::mpc::DEFAULT_ITERATIONS`]). The warm start is the plan of the step before, and
//! the state planned from is that plan's prediction pushed off it (0.05 rad/s on every joint).
//! The planner's cost is `learner mpc`'s: the run's cost with the speed penalty
//! ([`planning_cost`]) and the trust region of the model's data at the config's `[mpc]` weights
//! ([`Trusted`], as the process plans on the learned model).
//! Also: writing a plan into the link's message, and one prediction of the model.
//!
//! After criterion's figures, the same plans are timed one by one (300 each) for the median and
//! the 99th percentile, which criterion does not print.
//!
//! `cargo bench -p learner --bench plan`

use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

use criterion::Criterion;
use learner::baseline::plant_dynamics;
use learner::config::RunConfig;
use learner::gps::{initial_controller, learner_settings};
use learner::mpc::{DEFAULT_ITERATIONS, plan_settings, planning_cost, quantile, simulate_episodes};
use learner::mpc_model::MpcModelFile;
use learner::run::build_cost;
use learner_core::cost::{Cost, Penalized};
use learner_core::gps::{ConditionLearner, Trajectory};
use learner_core::mpc::{
    DataTrust, LearnedModel, LearnedModelData, ModelSettings, Plan, Planner, WarmStart, write_plan,
};
use nalgebra::DVector;
use shared_types::{PolicyHeader, PolicyMsg, Zeroed};

struct Setup {
    cfg: RunConfig,
    model: LearnedModel,
    cost: Box<dyn Cost>,
    file: MpcModelFile,
    nominal: Vec<DVector<f64>>,
}

fn setup() -> Setup {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/learn_jaco2.toml");
    let (cfg, _) = RunConfig::load(&path).expect("config/learn_jaco2.toml");
    let dynamics = plant_dynamics(&cfg, None).expect("the Jaco 2 model");
    let mut data = learner_core::traj_opt::ilqr::Dynamics::create_data(&dynamics);
    let n = cfg.task.joints;
    let x0 = dynamics.state_of(&mut data, &cfg.conditions[0].reset_q, &vec![0.0; n]);
    let controller = initial_controller(&cfg, &x0).expect("the initial controller");
    let episodes = simulate_episodes(
        &dynamics,
        &x0,
        &controller,
        cfg.task.action_limits.as_deref(),
        1.0,
        10,
        7,
    );
    let traj: Vec<Trajectory<'_>> = episodes.iter().map(|(x, u)| Trajectory { x, u }).collect();
    let t_len = cfg.task.horizon;
    let nominal: Vec<DVector<f64>> = (0..t_len)
        .map(|t| episodes.iter().map(|(x, _)| &x[t]).sum::<DVector<f64>>() / episodes.len() as f64)
        .collect();
    let mut learner = ConditionLearner::new(
        controller.clone(),
        nominal.clone(),
        1.0,
        learner_settings(&cfg),
    )
    .expect("a learner");
    let fitted = learner.fit(&traj).expect("the fit");
    let data = LearnedModelData::from_fit(learner.prior(), &fitted, &traj).expect("the model");
    let model = LearnedModel::new(&data, ModelSettings::default()).expect("the model");
    let file = MpcModelFile::from_controller(1, 0, data, &controller, &nominal);
    let cost = build_cost(&cfg, 0, None).expect("the cost");
    Setup {
        cfg,
        model,
        cost,
        file,
        nominal,
    }
}

/// Per remaining horizon: the start step, the state, the previous plan (on the planner's cost).
fn cases(s: &Setup, cost: &dyn Cost) -> Vec<(usize, usize, DVector<f64>, Plan)> {
    let (cfg, model, file, nominal) = (&s.cfg, &s.model, &s.file, &s.nominal);
    let (t_len, n) = (cfg.task.horizon, cfg.task.joints);
    let settings = plan_settings(cfg, DEFAULT_ITERATIONS);
    let mut cases = Vec::new();
    for remaining in [100, 50, 10] {
        let t0 = t_len - remaining;
        let mut planner = Planner::new(model, cost, t_len, settings.clone()).unwrap();
        let from = t0.saturating_sub(1);
        let us: Vec<DVector<f64>> = file.nominal_u[from..]
            .iter()
            .map(|v| DVector::from_column_slice(v))
            .collect();
        let first = planner
            .plan_with_budget(from, &nominal[from], WarmStart::Controls(&us), 10)
            .unwrap();
        let mut x = first.x_at(t0).unwrap().clone();
        for j in 0..n {
            x[n + j] += 0.05;
        }
        cases.push((remaining, t0, x, first));
    }
    cases
}

fn main() {
    let s = setup();
    // The planner's cost, as `learner mpc` plans with it on the learned model (the speed
    // penalty and the trust region on top).
    let weights = s.cfg.mpc.trust_weights();
    let trust = DataTrust::new(
        &s.file.model,
        &s.file.base_steps(),
        weights,
        ModelSettings::default().regularization,
    )
    .expect("the trust region");
    let planning = planning_cost(&s.cfg, s.cost.as_ref());
    let trusted = Penalized {
        inner: &planning,
        penalty: &trust,
    };
    let cost: &dyn Cost = if weights.is_zero() {
        &planning
    } else {
        &trusted
    };
    let cases = cases(&s, cost);
    let t_len = s.cfg.task.horizon;
    let mut c = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sample_size(30)
        .configure_from_args();
    let mut percentiles = Vec::new();
    for (remaining, t0, x, prev) in &cases {
        for (label, budget) in [("1_iteration", 1), ("default_budget", DEFAULT_ITERATIONS)] {
            let settings = plan_settings(&s.cfg, budget);
            let mut planner = Planner::new(&s.model, cost, t_len, settings).expect("a planner");
            let name = format!("mpc_plan_jaco2_learned_remaining_{remaining}_{label}");
            c.bench_function(&name, |b| {
                b.iter(|| black_box(planner.plan(*t0, x, WarmStart::Plan(prev)).unwrap().cost))
            });
            let mut times = Vec::with_capacity(300);
            let mut plan = None;
            for _ in 0..300 {
                let t = Instant::now();
                // A fresh planner per plan, as `learner mpc` makes one.
                let settings = plan_settings(&s.cfg, budget);
                let mut fresh = Planner::new(&s.model, cost, t_len, settings).unwrap();
                plan = Some(black_box(
                    fresh.plan(*t0, x, WarmStart::Plan(prev)).unwrap(),
                ));
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let plan = plan.unwrap();
            let (fit, mix, _) = plan.model_counts();
            percentiles.push(format!(
                "{name}: median {:.3} ms, p99 {:.3} ms (300 plans; {} iterations, {} rollouts, models: {fit} step fit, {mix} mixture)",
                quantile(&times, 0.5),
                quantile(&times, 0.99),
                plan.iterations,
                plan.rollouts
            ));
        }
    }
    // Writing the plan into the link's message (2.9 MB: zeroed, then the rows filled).
    let (_, _, _, prev) = &cases[0];
    let mut msg = PolicyMsg::new_boxed();
    let header = PolicyHeader {
        token: 1,
        policy_id: 1,
        condition: 0,
        horizon: t_len as u32,
        dx: s.cfg.task.dx() as u32,
        du: s.cfg.task.du() as u32,
        dt: s.cfg.task.dt,
    };
    c.bench_function("mpc_write_plan_message_t100", |b| {
        b.iter(|| {
            black_box(write_plan(
                prev,
                &s.file.noise_chol,
                header,
                1,
                500.0,
                &mut msg,
            ))
        })
    });
    let mut w = s.model.work();
    let (_, t0, x, prev) = &cases[1];
    let u = prev.u_at(*t0).unwrap().clone();
    let mut next = DVector::zeros(x.len());
    c.bench_function("mpc_learned_model_predict", |b| {
        b.iter(|| black_box(s.model.predict(&mut w, *t0, x, &u, &mut next)))
    });
    c.final_summary();
    for p in percentiles {
        println!("{p}");
    }
}
