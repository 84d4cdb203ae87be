//! The known-model baseline: the torque-limited iLQR of the simulator's own model on the run's task
//! and cost, from a condition's start, gives the optimum the learned controller is measured
//! against (`known_model_optimal_cost` in `summary.json`, with the optimum's final errors).
//!
//! This module is the learner's one seam to the simulator's model (`sim-plant`): the baseline's
//! dynamics and cost, and [`PlantKinematics`], the end-effector kinematics the run's end-effector
//! costs and final-error metrics use. Nothing else in the learner imports `sim_plant`.
//!
//! # Model
//! [`PlantDynamics`] is the policy-step map of a sim-plant plant over the controller's state
//! vector: `x = [q, q̇, ee points, their velocities]` in the task's block order. One policy step of
//! `dt` holds `u` constant over `dt / h` physics steps of the plant's own integrator (the
//! simulator's default: RK4 at 1 kHz with its substep rule; the Box2D plants step at their own
//! 20 Hz), exactly as `sim-plant serve` advances the plant; the next features are functions of the
//! next `q`, `q̇` (points `p = T_ee(q) o`, velocities `J_p(q) q̇`). For continuous-time chain plants
//! (the Jaco) `f_x`, `f_u` are analytic: the chain rule through every RK4 stage of the step
//! ([`sim_plant::derivatives::step_derivatives`]) and through the feature map (`J_p` and
//! `∂(J_p q̇)/∂q`); the discrete Box2D plants (`arm2d` motor speed, `pointmass` velocity set) use
//! central finite differences of the same step.
//!
//! # Cost
//! The run's own cost model (T knots, time ramps on the last one) is the iLQR's over `T − 1`
//! controls: `x_{T−1}` is the terminal knot, evaluated without an action (the last action moves
//! no state the cost sees, so 0 is its optimum, and the cost takes it as 0).

use std::cell::RefCell;
use std::sync::Mutex;
use tracing::warn;

use nalgebra::{DMatrix, DVector, Vector3};
use sim_plant::any::{AnyData, AnyPlant};
use sim_plant::chain::ChainData;
use sim_plant::derivatives::{StepDerivatives, step_derivatives};
use sim_plant::jaco2::{Jaco2Settings, Jaco2Variant, jaco2};
use sim_plant::model::ChainModel;
use sim_plant::plant::{ActuatorMode, ChainPlant, ChainPlantData, Plant};
use sim_plant::{IntegratorSettings, Simulator};

use crate::config::{RunConfig, StateBlock};
use learner_core::cost::{Cost, CostData, Kinematics, Penalized, Penalty};
use learner_core::traj_opt::TrajOptError;
use learner_core::traj_opt::ilqr::{
    Dynamics, Ilqr, IlqrSettings, IlqrStatus, finite_difference_dynamics,
};
use learner_core::traj_opt::lg_update::ActionLimits;

/// Why the baseline could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    /// The plant could not be built or stepped.
    #[error("baseline plant {plant}: {message}")]
    Plant {
        /// The plant name.
        plant: String,
        /// What went wrong.
        message: String,
    },
    /// The task does not fit the model.
    #[error("baseline task: {0}")]
    Task(String),
    /// The trajectory optimiser rejected the problem.
    #[error("baseline iLQR: {0}")]
    TrajOpt(#[from] TrajOptError),
}

/// The policy-step dynamics of a plant over the controller's state vector (see the module doc).
#[derive(Debug, Clone)]
pub struct PlantDynamics {
    sim: Simulator<AnyPlant>,
    chain: Option<ChainPlant>,
    steps: usize,
    n: usize,
    layout: Vec<(StateBlock, usize)>,
    points: Vec<[f64; 3]>,
    dx: usize,
    q_at: usize,
    qd_at: usize,
}

/// Workspace of [`PlantDynamics`].
#[derive(Debug, Clone)]
pub struct PlantDynamicsData {
    sim: Simulator<AnyPlant>,
    kin: AnyData,
    chain: Option<(ChainPlantData, StepDerivatives)>,
    a: Vec<f64>,
    b: Vec<f64>,
    u: Vec<f64>,
    fx: Vec<f64>,
    fu: Vec<f64>,
    g: Vec<f64>,
    jac: Vec<f64>,
    dv: Vec<f64>,
}

impl PlantDynamics {
    /// The map of `dt` seconds of `plant` under `settings` (continuous plants) over the state
    /// blocks `layout` (which must hold the joint positions and velocities); `ee_points` are the
    /// points in the end-effector frame (none: its origin).
    pub fn new(
        plant: AnyPlant,
        settings: IntegratorSettings,
        dt: f64,
        layout: &[StateBlock],
        ee_points: &[[f64; 3]],
    ) -> Result<Self, BaselineError> {
        let name = plant.name().to_string();
        let plant_err = |e: sim_plant::SimError| BaselineError::Plant {
            plant: name.clone(),
            message: e.to_string(),
        };
        let chain = match &plant {
            AnyPlant::Chain(c) if plant.discrete_period().is_none() => Some(c.clone()),
            _ => None,
        };
        let n = plant.nq();
        let sim = Simulator::new(plant, settings).map_err(plant_err)?;
        let steps = sim.steps_in(dt).map_err(plant_err)?;
        let points = if ee_points.is_empty() {
            vec![[0.0; 3]]
        } else {
            ee_points.to_vec()
        };
        let mut at = 0;
        let mut blocks = Vec::new();
        for b in layout {
            blocks.push((*b, at));
            at += match b {
                StateBlock::JointPositions | StateBlock::JointVelocities => n,
                StateBlock::EePoints | StateBlock::EePointVelocities => 3 * points.len(),
            };
        }
        let find = |want: StateBlock| {
            blocks
                .iter()
                .find(|(b, _)| *b == want)
                .map(|(_, s)| *s)
                .ok_or_else(|| {
                    BaselineError::Task(format!(
                        "the state needs {want:?} for the known-model dynamics"
                    ))
                })
        };
        let (q_at, qd_at) = (
            find(StateBlock::JointPositions)?,
            find(StateBlock::JointVelocities)?,
        );
        Ok(Self {
            sim,
            chain,
            steps,
            n,
            layout: blocks,
            points,
            dx: at,
            q_at,
            qd_at,
        })
    }

    /// Physics steps per policy step.
    pub fn steps_per_policy_step(&self) -> usize {
        self.steps
    }

    /// Whether `f_x`, `f_u` are analytic (continuous-time chain plants).
    pub fn analytic(&self) -> bool {
        self.chain.is_some()
    }

    /// The state vector of joint positions `q` and velocities `qd` (features from kinematics).
    pub fn state_of(&self, data: &mut PlantDynamicsData, q: &[f64], qd: &[f64]) -> DVector<f64> {
        let mut s = vec![0.0; 2 * self.n];
        s[..self.n].copy_from_slice(q);
        s[self.n..].copy_from_slice(qd);
        let mut x = DVector::zeros(self.dx);
        self.features(data, &s, &mut x);
        x
    }

    /// The controller's state vector of the plant state `s = [q; q̇]` into `x`.
    fn features(&self, data: &mut PlantDynamicsData, s: &[f64], x: &mut DVector<f64>) {
        let n = self.n;
        let (q, qd) = s.split_at(n);
        let plant = self.sim.plant();
        let model = plant.chain();
        let cd = plant.chain_data(&mut data.kin);
        let have_ee = self
            .layout
            .iter()
            .any(|(b, _)| matches!(b, StateBlock::EePoints | StateBlock::EePointVelocities));
        let pose = if have_ee && model.forward_kinematics(cd, q).is_ok() {
            model.frame_pose(cd, model.end_effector).ok()
        } else {
            None
        };
        let body = model.frames.get(model.end_effector).and_then(|f| f.body);
        for &(block, at) in &self.layout {
            match block {
                StateBlock::JointPositions => x.rows_mut(at, n).copy_from_slice(q),
                StateBlock::JointVelocities => x.rows_mut(at, n).copy_from_slice(qd),
                StateBlock::EePoints | StateBlock::EePointVelocities => {
                    for (k, o) in self.points.iter().enumerate() {
                        let Some(pose) = pose else {
                            x.rows_mut(at + 3 * k, 3).fill(f64::NAN);
                            continue;
                        };
                        let p = pose.transform_point(&nalgebra::Vector3::from(*o));
                        let v = if block == StateBlock::EePoints {
                            p
                        } else if model.point_jacobian(cd, body, &p, &mut data.jac).is_ok() {
                            nalgebra::Vector3::from_fn(|r, _| {
                                (0..n).map(|c| data.jac[r * n + c] * qd[c]).sum()
                            })
                        } else {
                            nalgebra::Vector3::repeat(f64::NAN)
                        };
                        x.rows_mut(at + 3 * k, 3).copy_from(&v);
                    }
                }
            }
        }
    }

    /// `[q; q̇]` from the state vector into `data.a`.
    fn plant_state(&self, data: &mut PlantDynamicsData, x: &DVector<f64>) {
        let n = self.n;
        data.a[..n].copy_from_slice(&x.as_slice()[self.q_at..self.q_at + n]);
        data.a[n..].copy_from_slice(&x.as_slice()[self.qd_at..self.qd_at + n]);
    }

    /// Rows of `∂x/∂[q; q̇]` of the feature map at the plant state `data.b`, into `data.g`
    /// (dX × 2n, row-major).
    fn feature_jacobian(&self, data: &mut PlantDynamicsData) -> bool {
        let n = self.n;
        let n2 = 2 * n;
        data.g.fill(0.0);
        let plant = self.sim.plant();
        let model = plant.chain();
        let cd = plant.chain_data(&mut data.kin);
        let (q, qd) = data.b.split_at(n);
        if model.forward_kinematics(cd, q).is_err() {
            return false;
        }
        let body = model.frames.get(model.end_effector).and_then(|f| f.body);
        let Ok(pose) = model.frame_pose(cd, model.end_effector) else {
            return false;
        };
        for &(block, at) in &self.layout {
            match block {
                StateBlock::JointPositions => {
                    for i in 0..n {
                        data.g[(at + i) * n2 + i] = 1.0;
                    }
                }
                StateBlock::JointVelocities => {
                    for i in 0..n {
                        data.g[(at + i) * n2 + n + i] = 1.0;
                    }
                }
                StateBlock::EePoints | StateBlock::EePointVelocities => {
                    for (k, o) in self.points.iter().enumerate() {
                        let p = pose.transform_point(&nalgebra::Vector3::from(*o));
                        if model.point_jacobian(cd, body, &p, &mut data.jac).is_err() {
                            return false;
                        }
                        let vel = block == StateBlock::EePointVelocities;
                        if vel
                            && model
                                .point_velocity_derivative(cd, body, &p, qd, &mut data.dv)
                                .is_err()
                        {
                            return false;
                        }
                        for r in 0..3 {
                            let row = (at + 3 * k + r) * n2;
                            for c in 0..n {
                                let j = data.jac[r * n + c];
                                if vel {
                                    data.g[row + c] = data.dv[r * n + c];
                                    data.g[row + n + c] = j;
                                } else {
                                    data.g[row + c] = j;
                                }
                            }
                        }
                    }
                }
            }
        }
        true
    }
}

impl Dynamics for PlantDynamics {
    type Data = PlantDynamicsData;

    fn nx(&self) -> usize {
        self.dx
    }

    fn nu(&self) -> usize {
        self.n
    }

    fn create_data(&self) -> PlantDynamicsData {
        let n = self.n;
        let plant = self.sim.plant();
        PlantDynamicsData {
            sim: self.sim.clone(),
            kin: plant.create_data(),
            chain: self
                .chain
                .as_ref()
                .map(|c| (c.create_data(), StepDerivatives::new(n))),
            a: vec![0.0; 2 * n],
            b: vec![0.0; 2 * n],
            u: vec![0.0; n],
            fx: vec![0.0; 4 * n * n],
            fu: vec![0.0; 2 * n * n],
            g: vec![0.0; self.dx * 2 * n],
            jac: vec![0.0; 6 * n],
            dv: vec![0.0; 3 * n],
        }
    }

    fn calc(
        &self,
        data: &mut PlantDynamicsData,
        x: &DVector<f64>,
        u: &DVector<f64>,
        x_next: &mut DVector<f64>,
    ) {
        self.plant_state(data, x);
        data.u.copy_from_slice(u.as_slice());
        for _ in 0..self.steps {
            if data.sim.step_from(&data.a, &data.u, &mut data.b).is_err() {
                x_next.fill(f64::NAN);
                return;
            }
            std::mem::swap(&mut data.a, &mut data.b);
        }
        let s = std::mem::take(&mut data.a);
        self.features(data, &s, x_next);
        data.a = s;
    }

    fn calc_diff(
        &self,
        data: &mut PlantDynamicsData,
        x: &DVector<f64>,
        u: &DVector<f64>,
        fx: &mut DMatrix<f64>,
        fu: &mut DMatrix<f64>,
    ) {
        let Some(chain) = &self.chain else {
            finite_difference_dynamics(self, data, x, u, fx, fu);
            return;
        };
        let n = self.n;
        let n2 = 2 * n;
        self.plant_state(data, x);
        data.u.copy_from_slice(u.as_slice());
        let ok = match &mut data.chain {
            Some((cd, ws)) => step_derivatives(
                chain,
                cd,
                ws,
                data.sim.settings(),
                self.steps,
                &data.a,
                &data.u,
                &mut data.b,
                &mut data.fx,
                &mut data.fu,
            )
            .is_ok(),
            None => false,
        };
        if ok && self.layout.len() == 2 && self.dx == n2 && self.q_at == 0 && self.qd_at == n {
            // x = [q; q̇]: the step's own Jacobians.
            // Row-major into column-major.
            fx.as_mut_slice().copy_from_slice(&data.fx);
            fx.transpose_mut();
            for r in 0..n2 {
                for c in 0..n {
                    fu[(r, c)] = data.fu[r * n + c];
                }
            }
            return;
        }
        if !ok || !self.feature_jacobian(data) {
            fx.fill(f64::NAN);
            fu.fill(f64::NAN);
            return;
        }
        // fx = G · ∂s'/∂s · P (P picks q, q̇ out of x), fu = G · ∂s'/∂u.
        fx.fill(0.0);
        for r in 0..self.dx {
            let grow = &data.g[r * n2..(r + 1) * n2];
            for c in 0..n2 {
                let col = if c < n {
                    self.q_at + c
                } else {
                    self.qd_at + c - n
                };
                let v: f64 = (0..n2).map(|m| grow[m] * data.fx[m * n2 + c]).sum();
                fx[(r, col)] = v;
            }
            for c in 0..n {
                fu[(r, c)] = (0..n2).map(|m| grow[m] * data.fu[m * n + c]).sum();
            }
        }
    }
}

/// The baseline of one condition.
#[derive(Debug, Clone, PartialEq)]
pub struct Baseline {
    /// The optimal noise-free cost (the run's cost of the iLQR trajectory).
    pub cost: f64,
    /// How the iLQR ended.
    pub status: IlqrStatus,
    /// iLQR iterations.
    pub iterations: usize,
    /// Whether the derivatives were analytic.
    pub analytic: bool,
    /// The optimal controls `u_0 … u_{T−2}` (`u_{T−1} = 0`).
    pub controls: Vec<DVector<f64>>,
    /// The optimal states `x_0 … x_{T−1}` (the controller's state vectors).
    pub states: Vec<DVector<f64>>,
    /// The weight of the speed penalty that kept the optimum inside the task's
    /// `velocity_limits` (`None`: not needed, or the task has none).
    pub speed_penalty: Option<f64>,
    /// Whether the optimum came from the given start (the learned controller's actions) rather
    /// than from zero controls.
    pub from_start: bool,
}

/// How far beyond a speed limit (relative) the penalised optimum may stay.
const SPEED_TOLERANCE: f64 = 1e-3;

/// `½ w Σ_j max(0, |q̇_j| − v_j)²` per step, and with `positions` `½ w Σ_j (distance of q_j
/// beyond [lo_j, hi_j])²`: a [`Penalty`] that pushes the known-model optimum, MPC's plans and
/// the model-based plans inside the executor's speed limits `v` (and joint position limits; the
/// executor aborts an episode beyond either).
pub struct SpeedPenalty {
    /// First state index of the joint velocities.
    pub qd_at: usize,
    /// The speed limits `v` [rad/s], one per joint.
    pub limits: Vec<f64>,
    /// The first joint-position index of the state and the ranges `[lo_j, hi_j]` (`None`:
    /// unlimited; no position term at all: `None`).
    pub positions: Option<(usize, Vec<Option<[f64; 2]>>)>,
    /// The weight `w`.
    pub weight: f64,
}

impl Penalty for SpeedPenalty {
    fn add(
        &self,
        data: &mut CostData,
        x: &[DVector<f64>],
        _u: &[DVector<f64>],
        diff: bool,
        first: usize,
    ) {
        for (t, xt) in x.iter().enumerate().skip(first) {
            let mut hinge = |i: usize, e: f64, sign: f64| {
                if e > 0.0 {
                    data.l[t] += 0.5 * self.weight * e * e;
                    if diff {
                        data.lx[t][i] += self.weight * e * sign;
                        data.lxx[t][(i, i)] += self.weight;
                    }
                }
            };
            for (j, v) in self.limits.iter().enumerate() {
                let i = self.qd_at + j;
                hinge(i, xt[i].abs() - v, xt[i].signum());
            }
            if let Some((q_at, ranges)) = &self.positions {
                for (j, r) in ranges.iter().enumerate() {
                    if let Some([lo, hi]) = r {
                        let i = q_at + j;
                        hinge(i, xt[i] - hi, 1.0);
                        hinge(i, lo - xt[i], -1.0);
                    }
                }
            }
        }
    }
}

/// The actuator mode the baseline assumes for a plant name when none is given: the modes
/// `learner demo` runs the plants in (`jaco2`: the real arm's gravity-compensated torque mode;
/// `arm2d`: motor speed; `pointmass`: velocity set; URDF chains: torque).
pub fn default_mode(plant: &str) -> Option<ActuatorMode> {
    match plant {
        "jaco2" | "jaco2_7dof" => Some(ActuatorMode::GravityCompensatedTorque),
        _ => None,
    }
}

/// The simulator's policy-step model of the run's plant ([`PlantDynamics`]): the plant as
/// `sim-plant serve` runs it (`mode`, else [`default_mode`]; the actuators' rotor inertia when
/// the task says so), the simulator's default integrator, over the task's state layout at the
/// task's `dt`. The known-model baseline and MPC's true-model yardstick (`learner mpc --model
/// true`) plan on it.
pub fn plant_dynamics(
    cfg: &RunConfig,
    mode: Option<ActuatorMode>,
) -> Result<PlantDynamics, BaselineError> {
    let task = &cfg.task;
    let mode = mode.or_else(|| default_mode(&task.plant));
    let plant_err = |e: sim_plant::SimError| BaselineError::Plant {
        plant: task.plant.clone(),
        message: e.to_string(),
    };
    let plant = match task.plant.as_str() {
        // The plant as sim-plant serve runs it: with the actuators' rotor inertia when the task
        // says so.
        name @ ("jaco2" | "jaco2_7dof") if task.armature => AnyPlant::Chain(
            jaco2(&Jaco2Settings {
                variant: if name == "jaco2" {
                    Jaco2Variant::J2n6s300
                } else {
                    Jaco2Variant::J2s7s300
                },
                mode: mode.unwrap_or(ActuatorMode::Torque),
                armature: true,
                ..Jaco2Settings::default()
            })
            .map_err(plant_err)?,
        ),
        _ => AnyPlant::from_name(&task.plant, mode).map_err(plant_err)?,
    };
    let dynamics = PlantDynamics::new(
        plant,
        IntegratorSettings::default(),
        task.dt,
        &task.state,
        &task.ee_points,
    )?;
    Ok(dynamics)
}

/// The known-model optimum of condition `condition` of `cfg` under `cost` (the run's cost of that
/// condition): builds the plant (`mode`, else [`default_mode`]) with the simulator's default
/// integrator, the [`PlantDynamics`] over the task's state layout at the task's `dt`, and runs the
/// torque-limited iLQR (box-DDP, limits = the task's `action_limits`) from the condition's start
/// (`reset_q`, at rest) with zero initial controls, and also from `start` when given (for
/// example the actions of the learned controller's noise-free episode; clamped into the limits):
/// box-DDP finds a local optimum, and the lower of the two is the figure.
pub fn known_model_optimum(
    cfg: &RunConfig,
    condition: usize,
    cost: &dyn Cost,
    mode: Option<ActuatorMode>,
    start: Option<&[DVector<f64>]>,
) -> Result<Baseline, BaselineError> {
    let task = &cfg.task;
    let cond = cfg
        .conditions
        .get(condition)
        .ok_or_else(|| BaselineError::Task(format!("no condition {condition}")))?;
    if task.horizon < 2 {
        return Err(BaselineError::Task(format!(
            "horizon {} (the baseline needs at least 2 steps)",
            task.horizon
        )));
    }
    let dynamics = plant_dynamics(cfg, mode)?;
    let n = dynamics.nu();
    if cond.reset_q.len() != n || n != task.joints {
        return Err(BaselineError::Task(format!(
            "condition {condition}: reset_q has {} entries, the plant {} joints, the task {}",
            cond.reset_q.len(),
            n,
            task.joints
        )));
    }
    if dynamics.nx() != task.dx() {
        return Err(BaselineError::Task(format!(
            "the state layout gives dX = {}, the task {}",
            dynamics.nx(),
            task.dx()
        )));
    }
    let mut data = dynamics.create_data();
    let x0 = dynamics.state_of(&mut data, &cond.reset_q, &vec![0.0; n]);
    let mut settings = IlqrSettings::builder().max_iterations(300).build();
    if let Some(l) = &task.action_limits {
        settings.action_limits = Some(ActionLimits::symmetric(&DVector::from_column_slice(l)));
    }
    let solve_from = |us: Vec<DVector<f64>>, from_start: bool| -> Result<Baseline, BaselineError> {
        let mut ilqr = Ilqr::new(&dynamics, cost, &x0, us, settings.clone())?;
        let report = ilqr.solve();
        Ok(Baseline {
            cost: report.cost,
            status: report.status,
            iterations: report.iterations,
            analytic: dynamics.analytic(),
            controls: ilqr.us.clone(),
            states: ilqr.xs.clone(),
            speed_penalty: None,
            from_start,
        })
    };
    let steps = task.horizon - 1;
    if let Some(start) = start {
        if start.len() < steps {
            return Err(BaselineError::Task(format!(
                "condition {condition}: the start has {} actions, the horizon needs {steps}",
                start.len()
            )));
        }
        if let Some(t) = start[..steps]
            .iter()
            .position(|u| u.len() != n || u.iter().any(|v| !v.is_finite()))
        {
            return Err(BaselineError::Task(format!(
                "condition {condition}: start action {t} is not {n} finite numbers"
            )));
        }
    }
    let mut baseline = solve_from(vec![DVector::zeros(n); steps], false)?;
    if let Some(start) = start {
        let us = start[..steps]
            .iter()
            .map(|u| match &task.action_limits {
                Some(l) => DVector::from_fn(n, |i, _| u[i].clamp(-l[i], l[i])),
                None => u.clone(),
            })
            .collect();
        let other = solve_from(us, true)?;
        if other.cost.is_finite() && (baseline.cost.is_nan() || other.cost < baseline.cost) {
            baseline = other;
        }
    }
    // The executor's speed limits are state constraints box-DDP cannot see (and the log-l2
    // cost's indefinite Hessian rules out a convex QP over the horizon): when the optimum breaks
    // them, add a quadratic penalty on the excess speed and raise its weight until the
    // trajectory keeps to them; the figure is the run's own cost of that trajectory.
    if let Some(limits) = &task.velocity_limits {
        let qd_at = task
            .block_start(StateBlock::JointVelocities)
            .ok_or_else(|| BaselineError::Task("velocity_limits need joint_velocities".into()))?;
        let excess = |xs: &[DVector<f64>]| {
            xs.iter()
                .flat_map(|x| {
                    limits
                        .iter()
                        .enumerate()
                        .map(move |(j, v)| x[qd_at + j].abs() / v)
                })
                .fold(0.0, f64::max)
        };
        let mut weight = 1e2;
        while excess(&baseline.states) > 1.0 + SPEED_TOLERANCE && weight <= 1e8 {
            let penalised = Penalized {
                inner: cost,
                penalty: SpeedPenalty {
                    qd_at,
                    limits: limits.to_vec(),
                    positions: None,
                    weight,
                },
            };
            let mut ilqr = Ilqr::new(
                &dynamics,
                &penalised,
                &x0,
                baseline.controls.clone(),
                settings.clone(),
            )?;
            let report = ilqr.solve();
            baseline.status = report.status;
            baseline.iterations += report.iterations;
            baseline.controls = ilqr.us.clone();
            baseline.states = ilqr.xs.clone();
            baseline.speed_penalty = Some(weight);
            weight *= 10.0;
        }
        if baseline.speed_penalty.is_some() {
            baseline.cost = cost.eval(&baseline.states, &baseline.controls).total();
        }
    }
    Ok(baseline)
}

/// The known-model optimum of every condition of a run (`known_model_optimal_cost` and the
/// optimum's final errors in `summary.json`): [`known_model_optimum`] with each condition's cost
/// and start (`starts[c]`, when there is one); `None` (with a message on stderr) when a
/// condition fails.
pub fn summary_optima(
    cfg: &RunConfig,
    costs: &[Box<dyn Cost>],
    starts: &[Option<Vec<DVector<f64>>>],
) -> Option<Vec<Baseline>> {
    let mut optima = Vec::with_capacity(costs.len());
    for (c, cost) in costs.iter().enumerate() {
        let start = starts.get(c).and_then(|s| s.as_deref());
        match known_model_optimum(cfg, c, cost.as_ref(), None, start) {
            Ok(b) if b.cost.is_finite() => optima.push(b),
            Ok(b) => {
                warn!("known-model baseline, condition {c}: {:?}", b.status);
                return None;
            }
            Err(e) => {
                warn!("known-model baseline, condition {c}: {e}");
                return None;
            }
        }
    }
    (!optima.is_empty()).then_some(optima)
}

/// A reach of a chain's end effector for the iLQR benchmark and tests: running cost
/// `½ w_u |u|² + ½ w_v |q̇|² + ½ w_p |p(q) − p*|²`, terminal `½ w_T |p(q) − p*|² + ½ w_v |q̇|²`
/// over `x = [q; q̇]`, with the Gauss–Newton Hessian of the position term.
pub struct ReachCost {
    model: ChainModel,
    data: RefCell<ChainData>,
    jac: RefCell<Vec<f64>>,
    target: Vector3<f64>,
    /// Action weight.
    pub w_u: f64,
    /// Joint-velocity weight.
    pub w_v: f64,
    /// Running end-effector weight.
    pub w_p: f64,
    /// Terminal end-effector weight.
    pub w_terminal: f64,
}

impl ReachCost {
    /// A reach of `model`'s end-effector frame origin to `target` \[m\].
    pub fn new(
        model: &ChainModel,
        target: [f64; 3],
        w_u: f64,
        w_v: f64,
        w_p: f64,
        w_terminal: f64,
    ) -> Self {
        let n = model.nq();
        Self {
            data: RefCell::new(model.create_data()),
            jac: RefCell::new(vec![0.0; 6 * n]),
            model: model.clone(),
            target: Vector3::from(target),
            w_u,
            w_v,
            w_p,
            w_terminal,
        }
    }

    /// End-effector position error `p(q) − p*` at `q`, and (with `jac`) the position Jacobian
    /// rows into `self.jac`.
    pub fn error(&self, q: &[f64], with_jacobian: bool) -> Vector3<f64> {
        let mut d = self.data.borrow_mut();
        let frame = self.model.end_effector;
        if self.model.forward_kinematics(&mut d, q).is_err() {
            return Vector3::repeat(f64::NAN);
        }
        let Ok(pose) = self.model.frame_pose(&d, frame) else {
            return Vector3::repeat(f64::NAN);
        };
        if with_jacobian {
            let mut j = self.jac.borrow_mut();
            if self.model.frame_jacobian(&d, frame, &mut j).is_err() {
                j.fill(f64::NAN);
            }
        }
        pose.translation - self.target
    }

    fn split<'x>(&self, x: &'x DVector<f64>) -> (&'x [f64], &'x [f64]) {
        x.as_slice().split_at(self.model.nq())
    }

    fn position_terms(
        &self,
        w: f64,
        q: &[f64],
        lx: &mut DVector<f64>,
        lxx: &mut DMatrix<f64>,
    ) -> f64 {
        let n = self.model.nq();
        let e = self.error(q, true);
        let j = self.jac.borrow();
        for a in 0..n {
            lx[a] += w * (0..3).map(|r| j[r * n + a] * e[r]).sum::<f64>();
            for b in 0..n {
                lxx[(a, b)] += w * (0..3).map(|r| j[r * n + a] * j[r * n + b]).sum::<f64>();
            }
        }
        0.5 * w * e.norm_squared()
    }

    fn velocity_terms(&self, qd: &[f64], lx: &mut DVector<f64>, lxx: &mut DMatrix<f64>) -> f64 {
        let n = self.model.nq();
        for (i, v) in qd.iter().enumerate() {
            lx[n + i] += self.w_v * v;
            lxx[(n + i, n + i)] += self.w_v;
        }
        0.5 * self.w_v * qd.iter().map(|v| v * v).sum::<f64>()
    }

    /// `ℓ(x, u)` at a knot with an action.
    fn running(&self, x: &DVector<f64>, u: &DVector<f64>) -> f64 {
        let (q, qd) = self.split(x);
        0.5 * self.w_u * u.norm_squared()
            + 0.5 * self.w_v * qd.iter().map(|v| v * v).sum::<f64>()
            + 0.5 * self.w_p * self.error(q, false).norm_squared()
    }

    /// `ℓ_T(x)` at the terminal knot.
    fn terminal(&self, x: &DVector<f64>) -> f64 {
        let (q, qd) = self.split(x);
        0.5 * self.w_v * qd.iter().map(|v| v * v).sum::<f64>()
            + 0.5 * self.w_terminal * self.error(q, false).norm_squared()
    }
}

impl Cost for ReachCost {
    fn calc(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        for (t, xt) in x.iter().enumerate() {
            data.l[t] = match u.get(t) {
                Some(ut) => self.running(xt, ut),
                None => self.terminal(xt),
            };
        }
    }
    fn calc_diff(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        for (t, xt) in x.iter().enumerate() {
            let (q, qd) = self.split(xt);
            let (lx, lxx) = (&mut data.lx[t], &mut data.lxx[t]);
            lx.fill(0.0);
            lxx.fill(0.0);
            data.lux[t].fill(0.0);
            match u.get(t) {
                Some(ut) => {
                    data.lu[t].copy_from(&(ut * self.w_u));
                    data.luu[t].fill_with_identity();
                    data.luu[t] *= self.w_u;
                    data.l[t] = 0.5 * self.w_u * ut.norm_squared()
                        + self.velocity_terms(qd, lx, lxx)
                        + self.position_terms(self.w_p, q, lx, lxx);
                }
                None => {
                    data.lu[t].fill(0.0);
                    data.luu[t].fill(0.0);
                    data.l[t] = self.velocity_terms(qd, lx, lxx)
                        + self.position_terms(self.w_terminal, q, lx, lxx);
                }
            }
        }
    }
}

/// The Jaco 2 reach of the iLQR benchmark and tests: the j2n6s300 in its gravity-compensated
/// torque mode, `x = [q; q̇]`, one semi-implicit Euler step of `dt` per control (the discrete model
/// DDP libraries use), from the SRDF home pose at rest to a point 18 cm away (10 cm towards the base
/// axis, 15 cm down, as `config/learn_jaco2.toml`); the torque limits are the model's effort limits.
pub fn jaco_reach_problem(
    dt: f64,
) -> Result<(PlantDynamics, ReachCost, DVector<f64>, ActionLimits), BaselineError> {
    let plant = sim_plant::jaco2(&sim_plant::Jaco2Settings {
        mode: ActuatorMode::GravityCompensatedTorque,
        ..sim_plant::Jaco2Settings::default()
    })
    .map_err(|e| BaselineError::Plant {
        plant: "jaco2".into(),
        message: e.to_string(),
    })?;
    let limits = DVector::from_vec(plant.limits().effort.clone());
    let cost = ReachCost::new(
        plant.chain(),
        [0.1127, -0.2566, 0.3570],
        1e-3,
        1e-2,
        1.0,
        1e3,
    );
    let dynamics = PlantDynamics::new(
        AnyPlant::Chain(plant),
        IntegratorSettings {
            method: sim_plant::Method::SemiImplicitEuler,
            physics_dt: dt,
            ..IntegratorSettings::default()
        },
        dt,
        &[StateBlock::JointPositions, StateBlock::JointVelocities],
        &[],
    )?;
    let home = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];
    let mut x0 = DVector::zeros(12);
    x0.rows_mut(0, 6).copy_from_slice(&home);
    Ok((dynamics, cost, x0, ActionLimits::symmetric(&limits)))
}

/// End-effector kinematics from the simulator's own model of the plant: the task's end-effector
/// points (offsets in the end-effector frame; none: its origin), world axes, through the robot
/// model's [`robot_model::chain::ChainModel::frame_points`], the definition the baseline's state
/// features and the controller's share.
pub struct PlantKinematics {
    inner: Mutex<(AnyPlant, AnyData)>,
    joints: usize,
    points: Vec<[f64; 3]>,
}

impl std::fmt::Debug for PlantKinematics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlantKinematics")
            .field("joints", &self.joints)
            .field("points", &self.points)
            .finish()
    }
}

impl PlantKinematics {
    /// The kinematics of the points `ee_points` (none: the frame origin) of a named plant
    /// (`arm2d`, `pointmass`, `jaco2`, a URDF path).
    pub fn new(plant: &str, ee_points: &[[f64; 3]]) -> Result<Self, String> {
        let p = AnyPlant::from_name(plant, None).map_err(|e| format!("plant {plant}: {e}"))?;
        let d = p.create_data();
        let joints = p.nq();
        let points = if ee_points.is_empty() {
            vec![[0.0; 3]]
        } else {
            ee_points.to_vec()
        };
        Ok(Self {
            inner: Mutex::new((p, d)),
            joints,
            points,
        })
    }
}

impl Kinematics for PlantKinematics {
    fn joints(&self) -> usize {
        self.joints
    }
    fn points(&self) -> usize {
        self.points.len()
    }
    fn points_and_jacobian(&self, q: &[f64]) -> (DVector<f64>, DMatrix<f64>) {
        let (n, k) = (self.joints, self.points.len());
        let mut guard = match self.inner.lock() {
            Ok(g) => g,
            Err(poisoned) => poisoned.into_inner(),
        };
        let (p, d) = &mut *guard;
        let mut pos = vec![0.0; 3 * k];
        let mut jac = vec![0.0; 3 * k * n];
        let model = p.chain();
        let ee = model.end_effector;
        let cd = p.chain_data(d);
        let ok = model.forward_kinematics(cd, q).is_ok()
            && model
                .frame_points(cd, ee, &self.points, &mut pos, &mut jac)
                .is_ok();
        if !ok {
            pos.fill(f64::NAN);
            jac.fill(f64::NAN);
        }
        (
            DVector::from_column_slice(&pos),
            DMatrix::from_row_slice(3 * k, n, &jac),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(name: &str) -> RunConfig {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config")
            .join(name);
        RunConfig::load(&path).unwrap().0
    }

    /// The Jaco 2 reach with two end-effector points, the second off the frame origin, and the
    /// end-effector cost term `cost` (its `kind` line and the block the state cost sees).
    fn two_points(cost: &str) -> RunConfig {
        let text = format!(
            r#"
[run]
token = 7
iterations = 1
samples_per_iteration = 5
[task]
plant = "jaco2"
horizon = 20
dt = 0.05
joints = 6
state = ["joint_positions", "joint_velocities", "ee_points"]
ee_points = [[0.0, 0.0, 0.0], [0.05, -0.02, 0.12]]
[[conditions]]
reset_q = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233]
target_ee = [0.1, -0.3, 0.4, 0.12, -0.3, 0.5]
[initial_controller]
kind = "lqr"
init_var = 0.1
stiffness = 0.01
init_gains = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
[[cost.terms]]
{cost}
weight = 1.0
wp = [1.0, 2.0, 3.0, 0.5, 1.5, 2.5]
norm = "log_l2"
l1 = 0.1
l2 = 10.0
alpha = 1e-5
ramp = "quadratic"
final_multiplier = 10.0
"#
        );
        RunConfig::parse(&text, "two_points.toml").unwrap()
    }

    #[test]
    fn end_effector_cost_applies_every_configured_point_as_the_baseline_does() {
        // The learner's end-effector cost (forward kinematics of the joint block) against the same
        // norm on the state's end-effector block, which the baseline's model of the plant fills
        // with the configured points: on the same trajectory the two are one cost. Before the
        // offsets were applied the learner's kinematics gave the frame origin alone, and the cost
        // zipped its 3 values against the 6 targets.
        let learner_cfg = two_points(r#"kind = "end_effector""#);
        let state_cfg = two_points("kind = \"state\"\nblock = \"ee_points\"");
        let learner_cost = crate::run::build_cost(&learner_cfg, 0, None).unwrap();
        let state_cost = crate::run::build_cost(&state_cfg, 0, None).unwrap();
        let task = &learner_cfg.task;
        let plant = AnyPlant::from_name("jaco2", None).unwrap();
        let dynamics = PlantDynamics::new(
            plant,
            IntegratorSettings::default(),
            task.dt,
            &task.state,
            &task.ee_points,
        )
        .unwrap();
        let mut data = dynamics.create_data();
        let q0 = &learner_cfg.conditions[0].reset_q;
        let xs: Vec<DVector<f64>> = (0..task.horizon)
            .map(|t| {
                let q: Vec<f64> = q0
                    .iter()
                    .enumerate()
                    .map(|(j, v)| v + 0.02 * t as f64 * (j as f64 - 2.5))
                    .collect();
                dynamics.state_of(&mut data, &q, &[0.1; 6])
            })
            .collect();
        let us = vec![DVector::zeros(6); task.horizon - 1];
        let (a, b) = (
            learner_cost.eval(&xs, &us).total(),
            state_cost.eval(&xs, &us).total(),
        );
        assert!(a.is_finite() && a != 0.0, "{a}");
        assert!(
            (a - b).abs() <= 1e-9 * b.abs(),
            "the learner's end-effector cost {a}, the baseline's on the same trajectory {b}"
        );
        // And the learner's initial state holds both points, as the baseline's does.
        let x0 = crate::run::initial_state(&learner_cfg, 0).unwrap();
        let b0 = dynamics.state_of(&mut data, q0, &[0.0; 6]);
        assert!((x0 - b0).amax() < 1e-12);
    }

    #[test]
    fn point_mass_optimum_is_at_most_the_learned_noise_free_cost() {
        // README: the learned point mass's mean cost ends at 302–316 over 3 runs.
        let cfg = config("learn_pointmass.toml");
        let cost = crate::run::build_cost(&cfg, 0, None).unwrap();
        let b = known_model_optimum(&cfg, 0, cost.as_ref(), None, None).unwrap();
        eprintln!(
            "learn_pointmass.toml: known-model optimum {:.3} ({:?}, {} iterations)",
            b.cost, b.status, b.iterations
        );
        assert_eq!(b.status, IlqrStatus::Converged);
        assert!(!b.analytic);
        assert!(b.cost > 250.0 && b.cost < 302.0, "{}", b.cost);
        assert!(b.controls.iter().all(|u| u.iter().all(|v| v.abs() <= 50.0)));
    }

    #[test]
    fn arm_baseline_converges_inside_the_speed_limits() {
        let cfg = config("learn_arm2d.toml");
        let cost = crate::run::build_cost(&cfg, 0, None).unwrap();
        let b = known_model_optimum(&cfg, 0, cost.as_ref(), None, None).unwrap();
        eprintln!(
            "learn_arm2d.toml: known-model iLQR cost {:.3} ({:?}, {} iterations)",
            b.cost, b.status, b.iterations
        );
        assert_eq!(b.status, IlqrStatus::Converged);
        // From rest at (0.75 π, 0.5 π): 401 with zero speeds; the iLQR must improve on it.
        assert!(b.cost < 0.6 * 400.0, "{}", b.cost);
        assert!(b.controls.iter().all(|u| u.iter().all(|v| v.abs() <= 10.0)));
    }

    #[test]
    fn jaco_reach_optimum_keeps_to_the_executors_speed_limits() {
        // config/learn_jaco2.toml: the plant with its rotor inertia, the executor's speed limits.
        let cfg = config("learn_jaco2.toml");
        let cost = crate::run::build_cost(&cfg, 0, None).unwrap();
        let b = known_model_optimum(&cfg, 0, cost.as_ref(), None, None).unwrap();
        let limits = cfg.task.velocity_limits.clone().unwrap();
        let fastest = b
            .states
            .iter()
            .flat_map(|x| {
                (0..6)
                    .map(|j| x[6 + j].abs() / limits[j])
                    .collect::<Vec<_>>()
            })
            .fold(0.0, f64::max);
        eprintln!(
            "learn_jaco2.toml: known-model optimum {:.3} ({:?}, speed penalty {:?}, {} iterations), fastest joint at {:.4} of its limit",
            b.cost, b.status, b.speed_penalty, b.iterations, fastest
        );
        assert!(b.analytic);
        assert!(fastest <= 1.0 + SPEED_TOLERANCE, "{fastest}");
        assert!(b.controls.iter().all(|u| {
            u.iter()
                .zip(cfg.task.action_limits.as_ref().unwrap())
                .all(|(v, l)| v.abs() <= *l)
        }));
        // The learned controller's noise-free cost over the links is about −56 (README).
        assert!(b.cost < -50.0, "{}", b.cost);
    }

    #[test]
    fn baseline_errors_name_what_is_wrong() {
        let mut cfg = config("learn_pointmass.toml");
        let cost = crate::run::build_cost(&cfg, 0, None).unwrap();
        let e = known_model_optimum(&cfg, 3, cost.as_ref(), None, None).unwrap_err();
        assert!(e.to_string().contains("no condition 3"), "{e}");
        let short = vec![DVector::zeros(2); 10];
        let e = known_model_optimum(&cfg, 0, cost.as_ref(), None, Some(&short)).unwrap_err();
        assert!(e.to_string().contains("the start has 10 actions"), "{e}");
        let mut bad = vec![DVector::zeros(2); cfg.task.horizon];
        bad[7][1] = f64::NAN;
        let e = known_model_optimum(&cfg, 0, cost.as_ref(), None, Some(&bad)).unwrap_err();
        assert!(e.to_string().contains("start action 7"), "{e}");
        cfg.task.state = vec![StateBlock::JointPositions];
        let e = known_model_optimum(&cfg, 0, cost.as_ref(), None, None).unwrap_err();
        assert!(e.to_string().contains("JointVelocities"), "{e}");
        cfg.task.plant = "nonsense".into();
        let e = known_model_optimum(&cfg, 0, cost.as_ref(), None, None).unwrap_err();
        assert!(e.to_string().contains("nonsense"), "{e}");
    }

    #[test]
    fn jaco_reach_converges_inside_the_torque_limits() {
        let (dynamics, cost, x0, limits) = jaco_reach_problem(0.01).unwrap();
        assert!(dynamics.analytic());
        let settings = IlqrSettings::builder()
            .max_iterations(200)
            .action_limits(limits.clone())
            .build();
        let us = vec![DVector::zeros(6); 100];
        let mut ilqr = Ilqr::new(&dynamics, &cost, &x0, us, settings).unwrap();
        let start = ilqr.cost();
        let report = ilqr.solve();
        assert_eq!(report.status, IlqrStatus::Converged, "{report:?}");
        assert!(report.cost < 0.05 * start, "{report:?} from {start}");
        let last = ilqr.xs.last().unwrap();
        let dist = cost.error(&last.as_slice()[..6], false).norm();
        assert!(dist < 0.01, "final distance {dist} m");
        for (t, u) in ilqr.us.iter().enumerate() {
            for i in 0..6 {
                assert!(
                    u[i] >= limits.lo[i] && u[i] <= limits.hi[i],
                    "u[{t}][{i}] = {} outside ±{}",
                    u[i],
                    limits.hi[i]
                );
            }
        }
    }

    #[test]
    fn analytic_feature_map_derivatives_match_finite_differences() {
        // The Jaco over the learner's 18-entry state (q, q̇, tool point, its velocity), two RK4
        // physics steps of 1 ms per policy step.
        let plant = AnyPlant::from_name("jaco2", default_mode("jaco2")).unwrap();
        let layout = [
            StateBlock::JointPositions,
            StateBlock::JointVelocities,
            StateBlock::EePoints,
            StateBlock::EePointVelocities,
        ];
        let dynamics = PlantDynamics::new(
            plant,
            IntegratorSettings::default(),
            0.002,
            &layout,
            &[[0.0, 0.01, 0.02]],
        )
        .unwrap();
        assert_eq!((dynamics.nx(), dynamics.steps_per_policy_step()), (18, 2));
        let mut d = dynamics.create_data();
        let x = dynamics.state_of(
            &mut d,
            &[4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233],
            &[0.3, -0.2, 0.4, 0.5, -0.6, 0.7],
        );
        let u = DVector::from_vec(vec![0.5, -2.0, 1.0, 0.3, 0.2, -0.1]);
        let (mut fx, mut fu) = (DMatrix::zeros(18, 18), DMatrix::zeros(18, 6));
        dynamics.calc_diff(&mut d, &x, &u, &mut fx, &mut fu);
        let (mut fx_fd, mut fu_fd) = (DMatrix::zeros(18, 18), DMatrix::zeros(18, 6));
        finite_difference_dynamics(&dynamics, &mut d, &x, &u, &mut fx_fd, &mut fu_fd);
        for (a, b, what) in [(&fx, &fx_fd, "fx"), (&fu, &fu_fd, "fu")] {
            for r in 0..a.nrows() {
                for c in 0..a.ncols() {
                    assert!(
                        (a[(r, c)] - b[(r, c)]).abs() < 1e-6 * (1.0 + b[(r, c)].abs()),
                        "{what}[{r},{c}]: analytic {} vs finite difference {}",
                        a[(r, c)],
                        b[(r, c)]
                    );
                }
            }
        }
    }
}
