//! The learning iteration, in process, on the simulator directly (no links, no executor): the
//! published Box2D arm scenario learns to reach its target. This checks the algorithm; the
//! hardware-in-the-loop tests in the top-level `tests/` run the same loop over the real links.

use learner::config::RunConfig;
use learner::dataset::Episode;
use learner::gps::{initial_controller, iterate_timed, learner_settings, trajectories};
use learner_core::gps::{ConditionLearner, ControllerState, LearnerState};
use learner_core::traj_opt::lg_update::LinearGaussianController;
use nalgebra::DVector;
use shared_types::rng::Rng;
use sim_plant::any::AnyPlant;
use sim_plant::integrator::{IntegratorSettings, Simulator};

const ARM: &str = r#"
[run]
token = 7
iterations = 10
samples_per_iteration = 5
[task]
plant = "arm2d"
horizon = 100
dt = 0.05
joints = 2
state = ["joint_positions", "joint_velocities", "ee_points"]
ee_points = [[0.0, 0.0, 0.0]]
[[conditions]]
reset_q = [2.356194490192345, 1.5707963267948966]
target_q = [0.0, 0.0]
[initial_controller]
kind = "lqr"
init_var = 0.1
stiffness = 0.01
init_gains = [0.0, 0.0]
[[cost.terms]]
kind = "action"
weight = 1e-5
wu = [1.0, 1.0]
[[cost.terms]]
kind = "state"
weight = 1.0
block = "joint_positions"
wp = [1.0, 1.0]
"#;

fn state(q: &[f64], qd: &[f64]) -> DVector<f64> {
    let u = |a: f64| (-a.sin(), a.cos());
    let (a, b) = (u(q[0]), u(q[0] + q[1]));
    DVector::from_vec(vec![
        q[0],
        q[1],
        qd[0],
        qd[1],
        9.5 * a.0 + 4.5 * b.0,
        15.0 + 9.5 * a.1 + 4.5 * b.1,
        0.0,
    ])
}

fn rollout(
    sim: &mut Simulator<AnyPlant>,
    c: &LinearGaussianController,
    q0: &[f64],
    rng: &mut Rng,
    noisy: bool,
) -> Episode {
    sim.reset(&[q0[0], q0[1], 0.0, 0.0]).unwrap();
    let (mut xs, mut us, mut es) = (vec![], vec![], vec![]);
    for t in 0..c.horizon() {
        let s = sim.state().to_vec();
        let x = state(&s[..2], &s[2..]);
        let eps = DVector::from_fn(2, |_, _| if noisy { rng.normal() } else { 0.0 });
        let u = &c.feedback[t] * &x + &c.feedforward[t] + c.chol_pol_covar[t].transpose() * &eps;
        sim.advance(u.as_slice(), 0.05).unwrap();
        xs.push(x);
        us.push(u);
        es.push(eps);
    }
    Episode {
        episode_id: 0,
        policy_id: 0,
        request_id: 0,
        condition: 0,
        end: 0,
        clean: true,
        deadline_misses: 0,
        clamp_events: 0,
        safety_events: 0,
        noise_seed: 0,
        x: xs,
        u: us,
        eps: es,
        plan_id: Vec::new(),
        plans_applied: 0,
    }
}

/// The simulator and a learner for the scenario `text`, at its initial pose.
fn setup(text: &str) -> (Simulator<AnyPlant>, ConditionLearner, RunConfig, [f64; 2]) {
    let cfg = RunConfig::parse(text, "arm.toml").unwrap();
    let plant = AnyPlant::from_name("arm2d", None).unwrap();
    let sim = Simulator::new(plant, IntegratorSettings::default()).unwrap();
    let q0 = [0.75 * std::f64::consts::PI, std::f64::consts::FRAC_PI_2];
    let x0 = state(&q0, &[0.0, 0.0]);
    let init = initial_controller(&cfg, &x0).unwrap();
    let learner =
        ConditionLearner::new(init, vec![x0.clone(); 100], 1.0, learner_settings(&cfg)).unwrap();
    (sim, learner, cfg, q0)
}

#[test]
fn published_arm_scenario_learns_to_reach_in_process() {
    let (mut sim, mut learner, cfg, q0) = setup(ARM);
    let cost = learner::run::build_cost(&cfg, 0, None).unwrap();
    let mut rng = Rng::new(1);
    let mut costs = vec![];
    for it in 0..10 {
        let eps: Vec<Episode> = (0..5)
            .map(|_| rollout(&mut sim, &learner.controller, &q0, &mut rng, true))
            .collect();
        let refs: Vec<&Episode> = eps.iter().collect();
        let timed = iterate_timed(&mut learner, &refs, cost.as_ref(), 0).unwrap();
        let r = &timed.report;
        println!(
            "iteration {it}: mean cost {:.1}, kl {:.2}, eta {:.3e}, step_mult {:.2}, expected {:.1}, fit {:.1} ms, update {:.1} ms, EM iterations {}",
            r.mean_cost,
            r.kl,
            r.eta,
            r.step_mult,
            r.expected_cost,
            timed.fit_ms,
            timed.update_ms,
            r.em_iterations
        );
        costs.push(r.mean_cost);
    }
    let last = rollout(&mut sim, &learner.controller, &q0, &mut rng, false);
    let qf = &last.x[99];
    let err = (qf[0].powi(2) + qf[1].powi(2)).sqrt();
    println!("noise-free final joint error {err:.3} rad, costs {costs:?}");
    assert!(costs[9] < 0.5 * costs[0], "the cost falls: {costs:?}");
    // The known-model baseline, from zero controls and from the learned actions: box-DDP on the
    // simulator's model ends at or below the learned noise-free cost, not in the local optimum
    // that zero controls lead to.
    let learned = cost.eval(&last.x, &last.u).total();
    let b = learner::baseline::known_model_optimum(&cfg, 0, cost.as_ref(), None, Some(&last.u))
        .unwrap();
    let zero = learner::baseline::known_model_optimum(&cfg, 0, cost.as_ref(), None, None).unwrap();
    println!(
        "known-model baseline {:.2} ({:?}, from the learned actions: {}); from zero controls {:.2}; learned noise-free {learned:.2}",
        b.cost, b.status, b.from_start, zero.cost
    );
    assert!(
        b.cost <= learned + 1e-6 * learned.abs(),
        "{} vs {learned}",
        b.cost
    );
    // The baseline's figure is the cost of a trajectory the plant really follows: its controls,
    // replayed open loop on the simulator (not the baseline's own model of it), give states whose
    // cost is the figure. (It used to assert `b.cost <= zero.cost`, true by construction: the
    // baseline is the lower of the two starts.)
    sim.reset(&[q0[0], q0[1], 0.0, 0.0]).unwrap();
    let mut xs = Vec::new();
    for u in &b.controls {
        let s = sim.state().to_vec();
        xs.push(state(&s[..2], &s[2..]));
        sim.advance(u.as_slice(), 0.05).unwrap();
    }
    let s = sim.state().to_vec();
    xs.push(state(&s[..2], &s[2..]));
    assert_eq!(xs.len(), b.states.len());
    let replayed = cost.eval(&xs, &b.controls).total();
    println!("the baseline's controls replayed on the simulator: cost {replayed:.6}");
    assert!(
        (replayed - b.cost).abs() <= 1e-6 * b.cost.abs(),
        "replayed {replayed} against the baseline's {}",
        b.cost
    );
}

/// With `algorithm.max_feedback` (controller-rt's gain bound) below the gains the arm learns
/// (about 4 after a few iterations), every update keeps its gains within the bound by taking a
/// smaller step (a larger η, a smaller KL), and the arm still learns.
#[test]
fn updates_keep_their_gains_within_the_controllers_bound() {
    let bound = 1.0;
    let text = format!(
        "{ARM}[algorithm]\nkl_step = 0.2\nmin_step_mult = 0.01\nmax_step_mult = 10.0\neta0 = 1.0\nmax_feedback = {bound}\n"
    );
    let (mut sim, mut learner, cfg, q0) = setup(&text);
    let cost = learner::run::build_cost(&cfg, 0, None).unwrap();
    let mut rng = Rng::new(1);
    let (mut costs, mut limited) = (vec![], 0);
    for it in 0..6 {
        let eps: Vec<Episode> = (0..5)
            .map(|_| rollout(&mut sim, &learner.controller, &q0, &mut rng, true))
            .collect();
        let refs: Vec<&Episode> = eps.iter().collect();
        let r = learner
            .iterate(&trajectories(&refs), cost.as_ref(), 0)
            .unwrap();
        let gain = r
            .controller
            .feedback
            .iter()
            .map(|k| k.amax())
            .fold(0.0, f64::max);
        println!(
            "iteration {it}: mean cost {:.1}, kl {:.2}, eta {:.3e}, max |K| {gain:.3}, extra passes {}",
            r.mean_cost, r.kl, r.eta, r.gain_bound_passes
        );
        assert!(
            gain <= bound,
            "iteration {it}: max |K| {gain} above {bound}"
        );
        assert!(
            r.kl.is_finite() && r.kl >= 0.0,
            "iteration {it}: kl {}",
            r.kl
        );
        limited += usize::from(r.gain_bound_passes > 0);
        costs.push(r.mean_cost);
    }
    assert!(limited > 0, "the bound shortened at least one step");
    assert!(costs[5] < 0.8 * costs[0], "the cost still falls: {costs:?}");
}

/// A learner restored from its state and its controller (through JSON, as the run directory's
/// checkpoint keeps them), the previous controller and the episodes its prior held goes on
/// exactly as the uninterrupted one:
/// the same step multiplier, η, KL and controller, bit for bit. One restored without the saved
/// state (as from a checkpoint of an older version) goes another way.
#[test]
fn a_restored_learner_continues_exactly_as_the_uninterrupted_one() {
    let (mut sim, mut learner, cfg, q0) = setup(ARM);
    let cost = learner::run::build_cost(&cfg, 0, None).unwrap();
    let mut rng = Rng::new(3);
    let mut seen: Vec<Episode> = vec![];
    let mut previous = None;
    for _ in 0..3 {
        let eps: Vec<Episode> = (0..5)
            .map(|_| rollout(&mut sim, &learner.controller, &q0, &mut rng, true))
            .collect();
        previous = Some((learner.controller.clone(), learner.nominal.clone()));
        learner
            .iterate(
                &trajectories(&eps.iter().collect::<Vec<_>>()),
                cost.as_ref(),
                0,
            )
            .unwrap();
        seen.extend(eps);
    }
    let text = serde_json::to_string(&learner.state()).unwrap();
    let state: LearnerState = serde_json::from_str(&text).unwrap();
    assert_eq!(state, learner.state(), "the JSON round trip is exact");
    let text = serde_json::to_string(&ControllerState::of(&learner.controller, &learner.nominal));
    let (controller, nominal) = serde_json::from_str::<ControllerState>(&text.unwrap())
        .unwrap()
        .controller(100, 7, 2)
        .unwrap();
    assert_eq!(
        (&controller, &nominal),
        (&learner.controller, &learner.nominal)
    );
    assert!(state.step_estimates.is_some() && state.prior.is_some());
    let mut bad = ControllerState::of(&learner.controller, &learner.nominal);
    bad.feedback[3].pop();
    let e = bad.controller(100, 7, 2).unwrap_err();
    assert!(e.contains("feedback[3]: 13 values, not 2×7"), "{e}");
    let buffer: Vec<&Episode> = seen.iter().collect();
    let restore = |state: &LearnerState| {
        ConditionLearner::restore(
            controller.clone(),
            nominal.clone(),
            previous.clone(),
            state,
            &trajectories(&buffer),
            learner_settings(&cfg),
        )
        .unwrap()
    };
    let mut restored = restore(&state);
    let mut rebuilt = restore(&LearnerState {
        step_estimates: None,
        prior: None,
        ..state.clone()
    });
    let mut differs = false;
    for it in 3..6 {
        let eps: Vec<Episode> = (0..5)
            .map(|_| rollout(&mut sim, &learner.controller, &q0, &mut rng, true))
            .collect();
        let refs: Vec<&Episode> = eps.iter().collect();
        let a = learner
            .iterate(&trajectories(&refs), cost.as_ref(), 0)
            .unwrap();
        let b = restored
            .iterate(&trajectories(&refs), cost.as_ref(), 0)
            .unwrap();
        let c = rebuilt
            .iterate(&trajectories(&refs), cost.as_ref(), 0)
            .unwrap();
        println!(
            "iteration {it}: step_mult {} / {} / {} (uninterrupted / restored / rebuilt), eta {} / {} / {}",
            a.step_mult, b.step_mult, c.step_mult, a.eta, b.eta, c.eta
        );
        for (what, x, y) in [
            ("step_mult", a.step_mult, b.step_mult),
            ("eta", a.eta, b.eta),
            ("kl", a.kl, b.kl),
            ("expected cost", a.expected_cost, b.expected_cost),
        ] {
            assert_eq!(
                x.to_bits(),
                y.to_bits(),
                "iteration {it}: {what} {x} vs {y}"
            );
        }
        assert_eq!(
            a.controller, b.controller,
            "iteration {it}: the controllers"
        );
        differs |= a.step_mult != c.step_mult || a.controller != c.controller;
    }
    assert_eq!(learner.state(), restored.state());
    assert!(
        differs,
        "without the saved state the restored learner goes another way"
    );
}
