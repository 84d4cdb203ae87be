//! The Jaco 2 reach of a `learner run` configuration, in process: the learning iteration on the
//! simulator directly (no links, no executor), to tune a configuration in seconds instead of
//! minutes. The executor's rules that matter to learning are reproduced: commands clamped to the
//! action limits, an episode aborted (and dropped) when a joint speed passes its limit.
//!
//! `cargo run --release -p learner --example reach_in_process -- config/learn_jaco2.toml [--seed N] [--delay S] [--jitter RAD]`
//!
//! The plant's rotor inertia and the speed limits come from the configuration's `[task]`
//! (`armature`, `velocity_limits`).

use anyhow::Context;
use learner::config::RunConfig;
use learner::dataset::Episode;
use learner::gps::{initial_controller, iterate_timed, learner_settings};
use learner_core::gps::ConditionLearner;
use learner_core::traj_opt::lg_update::LinearGaussianController;
use nalgebra::DVector;
use shared_types::rng::Rng;
use sim_plant::any::AnyPlant;
use sim_plant::integrator::{IntegratorSettings, Simulator};
use sim_plant::jaco2::{Jaco2Settings, jaco2};
use sim_plant::plant::{ActuatorMode, Plant};

struct Reach {
    sim: Simulator<AnyPlant>,
    cfg: RunConfig,
    /// The executor's joint speed limits [rad/s]: an episode beyond them is aborted.
    speed_limit: Vec<f64>,
    /// The command reaches the plant this long after the state it answers [s] (the link's one
    /// tick over controller-rt and sim-plant serve).
    delay: f64,
    /// Uniform spread of the start pose about the condition's [rad] (the reset's settle band).
    jitter: f64,
}

impl Reach {
    /// x = [q, q̇, p, ṗ] with p the end effector.
    fn features(&mut self) -> anyhow::Result<DVector<f64>> {
        let s = self.sim.state().to_vec();
        let (q, qd) = s.split_at(6);
        let (plant, data) = self.sim.plant_and_data();
        let p = plant.frame_position(data, None, q).context("fk")?;
        let mut jac = [0.0; 36];
        plant
            .frame_jacobian(data, None, q, &mut jac)
            .context("jacobian")?;
        let v: Vec<f64> = (0..3)
            .map(|r| (0..6).map(|c| jac[r * 6 + c] * qd[c]).sum())
            .collect();
        Ok(DVector::from_iterator(
            18,
            q.iter().chain(qd).chain(&p).chain(&v).copied(),
        ))
    }

    fn rollout(
        &mut self,
        c: &LinearGaussianController,
        rng: &mut Rng,
        noisy: bool,
    ) -> anyhow::Result<Episode> {
        let q0 = &self.cfg.conditions[0].reset_q;
        let jitter = self.jitter;
        let x0: Vec<f64> = q0
            .iter()
            .map(|q| q + jitter * (2.0 * rng.uniform() - 1.0))
            .chain([0.0; 6])
            .collect();
        let mut previous = vec![0.0; 6];
        self.sim.reset(&x0).context("reset")?;
        let limits = self
            .cfg
            .task
            .action_limits
            .clone()
            .unwrap_or(vec![f64::INFINITY; 6]);
        let (mut xs, mut us, mut es) = (vec![], vec![], vec![]);
        let mut clean = true;
        for t in 0..c.horizon() {
            let x = self.features()?;
            if (0..6).any(|j| x[6 + j].abs() > self.speed_limit[j]) {
                clean = false;
                break;
            }
            let eps = DVector::from_fn(6, |_, _| if noisy { rng.normal() } else { 0.0 });
            let mut u =
                &c.feedback[t] * &x + &c.feedforward[t] + c.chol_pol_covar[t].transpose() * &eps;
            for (ui, l) in u.iter_mut().zip(&limits) {
                *ui = ui.clamp(-l, *l);
            }
            if self.delay > 0.0 {
                self.sim.advance(&previous, self.delay).context("step")?;
            }
            self.sim
                .advance(u.as_slice(), self.cfg.task.dt - self.delay)
                .context("step")?;
            previous.copy_from_slice(u.as_slice());
            xs.push(x);
            us.push(u);
            es.push(eps);
        }
        Ok(Episode {
            episode_id: 0,
            policy_id: 0,
            request_id: 0,
            condition: 0,
            end: 0,
            clean,
            deadline_misses: 0,
            clamp_events: 0,
            safety_events: 0,
            noise_seed: 0,
            x: xs,
            u: us,
            eps: es,
            plan_id: Vec::new(),
            plans_applied: 0,
        })
    }

    fn distance(&self, x: &DVector<f64>) -> anyhow::Result<f64> {
        let target = self.cfg.conditions[0]
            .target_ee
            .as_ref()
            .context("target_ee")?;
        Ok((0..3)
            .map(|i| (x[12 + i] - target[i]).powi(2))
            .sum::<f64>()
            .sqrt())
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args
        .first()
        .context("usage: reach_in_process CONFIG.toml [--seed N] [--delay S] [--jitter RAD]")?;
    let flag = |name: &str, default: f64| -> anyhow::Result<f64> {
        match args.iter().position(|a| a == name) {
            Some(i) => args
                .get(i + 1)
                .and_then(|s| s.parse().ok())
                .with_context(|| format!("{name} needs a number")),
            None => Ok(default),
        }
    };
    let delay = flag("--delay", 0.0)?;
    let jitter = flag("--jitter", 0.0)?;
    let seed = flag("--seed", 1.0)? as u64;
    let text = std::fs::read_to_string(path).context("read config")?;
    let cfg = RunConfig::parse(&text, path).context("config")?;
    let plant = jaco2(&Jaco2Settings {
        mode: ActuatorMode::GravityCompensatedTorque,
        armature: cfg.task.armature,
        ..Jaco2Settings::default()
    })
    .context("jaco2")?;
    let sim =
        Simulator::new(AnyPlant::Chain(plant), IntegratorSettings::default()).context("sim")?;
    let cost = learner::run::build_cost(&cfg, 0, None).map_err(anyhow::Error::msg)?;
    let speed_limit = cfg
        .task
        .velocity_limits
        .clone()
        .unwrap_or_else(|| vec![f64::INFINITY; 6]);
    let mut reach = Reach {
        sim,
        cfg,
        speed_limit,
        delay,
        jitter,
    };
    let q0 = reach.cfg.conditions[0].reset_q.clone();
    reach
        .sim
        .reset(&q0.iter().copied().chain([0.0; 6]).collect::<Vec<_>>())
        .context("reset")?;
    let x0 = reach.features()?;
    println!("start distance {:.4} m", reach.distance(&x0)?);
    let init = initial_controller(&reach.cfg, &x0).context("initial controller")?;
    let t_n = reach.cfg.task.horizon;
    let mut learner = ConditionLearner::new(
        init,
        vec![x0.clone(); t_n],
        1.0,
        learner_settings(&reach.cfg),
    )
    .context("learner")?;
    let mut rng = Rng::new(seed);
    let n = reach.cfg.run.samples_per_iteration;
    for it in 0..reach.cfg.run.iterations {
        let all: Vec<Episode> = (0..n)
            .map(|_| reach.rollout(&learner.controller, &mut rng, true))
            .collect::<anyhow::Result<_>>()?;
        let eps: Vec<&Episode> = all.iter().filter(|e| e.clean).collect();
        let dist: Vec<f64> = eps
            .iter()
            .map(|e| reach.distance(e.x.last().context("an empty episode")?))
            .collect::<anyhow::Result<_>>()?;
        if eps.len() < 2 {
            println!("iteration {it}: {} of {n} episodes aborted", n - eps.len());
            return Ok(());
        }
        // Largest joint speed over the episodes, as a fraction of its limit.
        let speed = eps
            .iter()
            .flat_map(|e| e.x.iter())
            .flat_map(|x| {
                (0..6)
                    .map(|j| x[6 + j].abs() / reach.speed_limit[j])
                    .collect::<Vec<_>>()
            })
            .fold(0.0, f64::max);
        let timed = iterate_timed(&mut learner, &eps, cost.as_ref(), 0).context("iterate")?;
        let r = &timed.report;
        let nf = reach.rollout(&learner.controller, &mut rng, false)?;
        println!(
            "iteration {it}: cost {:.2}, dist {:.4} m ({} dropped), speed {:.2} of the limit, kl {:.2}, eta {:.2e}, step {:.2}, expected {:.2}, fit {:.1} ms, update {:.1} ms; next noise-free: cost {:.2}, dist {:.4}{}",
            r.mean_cost,
            dist.iter().sum::<f64>() / dist.len() as f64,
            n - eps.len(),
            speed,
            r.kl,
            r.eta,
            r.step_mult,
            r.expected_cost,
            timed.fit_ms,
            timed.update_ms,
            cost.eval(&nf.x, &nf.u).total(),
            reach.distance(nf.x.last().context("an empty episode")?)?,
            if nf.clean { "" } else { " (aborted)" }
        );
    }
    Ok(())
}
