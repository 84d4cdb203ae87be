//! The 2-link arm of the published GPS Box2D experiment (`box2d_arm_example`).
//!
//! Geometry (from `shared/models/box2d_arm.toml`): two identical 1 m × 10 m boxes of density 0.5
//! (m = 5 kg, I = 42.0833 kg·m² about the centre), joint 1 at (0, 15), 9.5 m joint to joint, the
//! second link's centre 4.5 m past joint 2; no gravity. `q1` is link 1's direction measured from
//! straight up, counter-clockwise; `q2` is relative. The end-effector point is link 2's centre.
//!
//! Two actuator modes:
//! - [`ActuatorMode::Torque`]: the standard planar 2-link arm `M(q) q̈ + C(q, q̇) q̇ = τ`
//!   (|τ| ≤ 400 N·m), continuous;
//! - [`ActuatorMode::MotorSpeed`] (the published action): `u` is the joints' motor target speed
//!   [rad/s]; Box2D's motors (400 N·m) servo toward it. Discrete at the published 20 Hz step, solved
//!   with [`crate::box2d`] exactly as Box2D's island solver does (8 velocity and 3 position
//!   iterations, warm starting).
//!
//! Not modelled: the published world lets link 2 collide with the 2 m × 2 m base square at
//! (0, 15) (only jointed pairs are exempt). The reference rollouts never touch it, and a reaching
//! task toward the upright target rarely does; a trajectory that sweeps link 2 through the base
//! passes through it here. Box2D's sleeping is irrelevant: setting a motor speed every step keeps
//! the bodies awake.

use core::f64::consts::PI;

use crate::box2d::{Body, RevoluteJoint, World};
use crate::chain::ChainData;
use crate::error::{SimError, check_len, check_vec};
use crate::model::ChainModel;
use crate::plant::{ActuatorMode, ChainPlant, ChainPlantData, ChainPlantSettings, Limits, Plant};

/// Box2D step of the published experiment \[s\] (20 Hz).
pub const DT: f64 = 0.05;
/// Published initial state `[q1, q2, q̇1, q̇2]`: (0.75 π, 0.5 π, 0, 0).
pub const X0: [f64; 4] = [0.75 * PI, 0.5 * PI, 0.0, 0.0];
/// Published target joint angles (straight up).
pub const TARGET_Q: [f64; 2] = [0.0, 0.0];

pub use robot_model::builtin::arm2d::{
    BASE, L1, LC1, LC2, LINK_INERTIA, LINK_MASS, MAX_MOTOR_TORQUE,
};

/// The rigid-body model of the arm (planar chain about world z, gravity off):
/// [`robot_model::builtin::arm2d::model`].
pub fn arm2d_model() -> Result<ChainModel, SimError> {
    Ok(robot_model::builtin::arm2d::model()?)
}

/// Direction of a link at absolute angle `a` from straight up: `(−sin a, cos a)`.
fn dir(a: f64) -> [f64; 2] {
    [-a.sin(), a.cos()]
}

/// Builds the Box2D world of the arm at `x = [q1, q2, q̇1, q̇2]` (fresh: no warm-start impulses).
pub fn box2d_world(x: &[f64; 4], u: [f64; 2]) -> World {
    let (bodies, joints) = arm_parts(x, u);
    World {
        bodies: bodies.to_vec(),
        joints: joints.to_vec(),
        velocity_iterations: 8,
        position_iterations: 3,
        warm_starting: true,
        inv_dt0: 0.0,
    }
}

/// Resets `world` to a fresh arm world at `x` without allocating.
fn reset_world(world: &mut World, x: &[f64; 4], u: [f64; 2]) {
    let (bodies, joints) = arm_parts(x, u);
    world.bodies.clear();
    world.bodies.extend_from_slice(&bodies);
    world.joints.clear();
    world.joints.extend_from_slice(&joints);
    world.inv_dt0 = 0.0;
}

/// Bodies (base, link 1, link 2) and joints (in solve order) of the arm at `x`.
fn arm_parts(x: &[f64; 4], u: [f64; 2]) -> ([Body; 3], [RevoluteJoint; 2]) {
    let [q1, q2, w1, dq2] = *x;
    let w2 = w1 + dq2;
    let (d1, d12) = (dir(q1), dir(q1 + q2));
    let c1 = [BASE[0] + LC1 * d1[0], BASE[1] + LC1 * d1[1]];
    let j2 = [BASE[0] + L1 * d1[0], BASE[1] + L1 * d1[1]];
    let c2 = [j2[0] + LC2 * d12[0], j2[1] + LC2 * d12[1]];
    let vel = |w: f64, r: [f64; 2]| [-w * r[1], w * r[0]];
    let v1 = vel(w1, [c1[0] - BASE[0], c1[1] - BASE[1]]);
    let vj2 = vel(w1, [j2[0] - BASE[0], j2[1] - BASE[1]]);
    let v2r = vel(w2, [c2[0] - j2[0], c2[1] - j2[1]]);
    let mut link1 = Body::dynamic(LINK_MASS, LINK_INERTIA, c1, q1 + PI);
    link1.v = v1;
    link1.w = w1;
    let mut link2 = Body::dynamic(LINK_MASS, LINK_INERTIA, c2, q1 + PI + q2);
    link2.v = [vj2[0] + v2r[0], vj2[1] + v2r[1]];
    link2.w = w2;
    // Island order of the GPS world: joint 2 (link 1 → link 2) is solved before joint 1.
    let mut joint2 = RevoluteJoint::new(1, 2, [0.0, -(LC1 - 0.5)], [0.0, LC2], 0.0);
    let mut joint1 = RevoluteJoint::new(0, 1, [0.0, 0.0], [0.0, LC1], PI);
    for (j, s) in [(&mut joint1, u[0]), (&mut joint2, u[1])] {
        j.enable_motor = true;
        j.max_motor_torque = MAX_MOTOR_TORQUE;
        j.motor_speed = s;
    }
    ([Body::fixed(BASE, 0.0), link1, link2], [joint2, joint1])
}

/// Settings of the [`Arm2d`] plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arm2dSettings {
    /// [`ActuatorMode::MotorSpeed`] (published) or [`ActuatorMode::Torque`].
    pub mode: ActuatorMode,
}

impl Default for Arm2dSettings {
    fn default() -> Self {
        Self {
            mode: ActuatorMode::MotorSpeed,
        }
    }
}

/// Workspace of the [`Arm2d`] plant: the rigid-body workspace and the Box2D world carried from
/// step to step (its warm-start impulses and the bodies' exact positions).
#[derive(Debug, Clone)]
pub struct Arm2dData {
    inner: ChainPlantData,
    world: World,
    last_x: [f64; 4],
    world_valid: bool,
}

impl Arm2dData {
    /// End-effector point as Box2D reports it (link 2's body position) after the last
    /// motor-speed step, `None` before the first one.
    pub fn box2d_end_effector(&self) -> Option<[f64; 2]> {
        self.world_valid.then(|| self.world.bodies[2].c)
    }

    /// The rigid-body workspace.
    pub fn chain_data_mut(&mut self) -> &mut ChainData {
        &mut self.inner.chain
    }

    /// Forgets the carried Box2D world: the next step starts from a fresh world.
    pub fn reset_world(&mut self) {
        self.world_valid = false;
    }
}

/// The GPS Box2D 2-link arm.
#[derive(Debug, Clone)]
pub struct Arm2d {
    inner: ChainPlant,
    mode: ActuatorMode,
}

impl Arm2d {
    /// Builds the arm in the given mode.
    pub fn new(settings: Arm2dSettings) -> Result<Self, SimError> {
        if !matches!(
            settings.mode,
            ActuatorMode::Torque | ActuatorMode::MotorSpeed
        ) {
            return Err(SimError::UnsupportedMode {
                plant: "arm2d".into(),
                mode: settings.mode.to_string(),
            });
        }
        let inner = ChainPlant::new("arm2d", arm2d_model()?, ChainPlantSettings::default())?;
        Ok(Self {
            inner,
            mode: settings.mode,
        })
    }
}

impl Plant for Arm2d {
    type Data = Arm2dData;

    fn create_data(&self) -> Arm2dData {
        Arm2dData {
            inner: self.inner.create_data(),
            world: box2d_world(&X0, [0.0; 2]),
            last_x: [f64::NAN; 4],
            world_valid: false,
        }
    }

    fn name(&self) -> &str {
        "arm2d"
    }

    fn chain(&self) -> &ChainModel {
        self.inner.chain()
    }

    fn chain_data<'a>(&self, data: &'a mut Arm2dData) -> &'a mut ChainData {
        &mut data.inner.chain
    }

    fn mode(&self) -> ActuatorMode {
        self.mode
    }

    fn limits(&self) -> &Limits {
        self.inner.limits()
    }

    fn derivative(
        &self,
        data: &mut Arm2dData,
        x: &[f64],
        u: &[f64],
        xdot: &mut [f64],
    ) -> Result<(), SimError> {
        match self.mode {
            ActuatorMode::Torque => self.inner.derivative(&mut data.inner, x, u, xdot),
            mode => Err(SimError::UnsupportedMode {
                plant: "arm2d".into(),
                mode: format!("{mode} (discrete: use discrete_step)"),
            }),
        }
    }

    fn reset_data(&self, data: &mut Arm2dData) {
        data.reset_world();
    }

    fn discrete_period(&self) -> Option<f64> {
        (self.mode == ActuatorMode::MotorSpeed).then_some(DT)
    }

    fn discrete_step(
        &self,
        data: &mut Arm2dData,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Result<(), SimError> {
        if self.mode != ActuatorMode::MotorSpeed {
            return Err(SimError::UnsupportedMode {
                plant: "arm2d".into(),
                mode: format!("{} (continuous: use an integrator)", self.mode),
            });
        }
        check_vec("x", x, 4)?;
        check_vec("u", u, 2)?;
        check_len("x_next", x_next, 4)?;
        let xa = [x[0], x[1], x[2], x[3]];
        let same = data.world_valid && xa.iter().zip(&data.last_x).all(|(a, b)| a == b);
        if same {
            data.world.joints[1].motor_speed = u[0];
            data.world.joints[0].motor_speed = u[1];
        } else {
            reset_world(&mut data.world, &xa, [u[0], u[1]]);
        }
        data.world.step(DT)?;
        let w = &data.world;
        let (j1, j2) = (&w.joints[1], &w.joints[0]);
        let out = [
            j1.angle(&w.bodies),
            j2.angle(&w.bodies),
            j1.speed(&w.bodies),
            j2.speed(&w.bodies),
        ];
        x_next.copy_from_slice(&out);
        data.last_x = out;
        data.world_valid = true;
        Ok(())
    }

    fn forward_dynamics(
        &self,
        data: &mut Arm2dData,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> Result<(), SimError> {
        self.inner
            .forward_dynamics(&mut data.inner, q, qd, tau, qdd)
    }

    fn mass_matrix(&self, data: &mut Arm2dData, q: &[f64], m: &mut [f64]) -> Result<(), SimError> {
        self.inner.mass_matrix(&mut data.inner, q, m)
    }

    fn energy(&self, data: &mut Arm2dData, x: &[f64]) -> Result<f64, SimError> {
        self.inner.energy(&mut data.inner, x)
    }
    /// Torque mode only (the motor-speed servo sets velocities).
    fn set_external_torque(&self, data: &mut Arm2dData, tau: &[f64]) -> Result<(), SimError> {
        match self.mode {
            ActuatorMode::Torque => self.inner.set_external_torque(&mut data.inner, tau),
            mode => Err(SimError::UnsupportedMode {
                plant: "arm2d".into(),
                mode: format!("{mode} (no external torque: the motors set the speeds)"),
            }),
        }
    }

    /// Torque mode only (the Box2D world has its own bodies).
    fn set_payload(&mut self, mass_kg: f64, offset: [f64; 3]) -> Result<(), SimError> {
        match self.mode {
            ActuatorMode::Torque => self.inner.set_payload(mass_kg, offset),
            mode => Err(SimError::UnsupportedMode {
                plant: "arm2d".into(),
                mode: format!("{mode} (no payload: the Box2D world has its own bodies)"),
            }),
        }
    }

    fn payload(&self) -> (f64, [f64; 3]) {
        self.inner.payload()
    }
}
