//! Simulated arms that stand in for the hardware on the actuator link.
//!
//! # Problem
//! The controller and the learner must run, and be tested, without a robot. `sim-plant` provides
//! plants that behave like the real ones where it matters to them: the Kinova Jaco 2 (j2n6s300)
//! from the project's own model file, any serial-chain URDF, and the two worlds of the published
//! GPS Box2D experiments (`arm2d`, `pointmass`) in their published actuator modes.
//!
//! # Maths
//! A plant is continuous, `ẋ = f(x, u)` with `x = [q; q̇]`; rigid chains follow
//! `M(q) q̈ + C(q, q̇) q̇ + g(q) = τ`, with `g` and `C q̇` from the recursive Newton–Euler algorithm
//! and `M` from the composite-rigid-body algorithm, all in world-frame spatial vectors
//! ([`chain`], from the `robot-model` crate, the one home of the robot description, its
//! kinematics and dynamics); `q̈` is a Cholesky solve. An [`integrator::Simulator`] advances a plant with RK4 or
//! semi-implicit Euler at a fixed physics step, substepped under the link period (zero-order hold
//! of the command). The Box2D motor-speed servo of `arm2d` and the velocity-set point mass are
//! discrete-time plants at the published 20 Hz step ([`box2d`] reproduces Box2D's
//! sequential-impulse solver for them).
//!
//! # Key design decision
//! Model/Data split as in crocoddyl: plants and models are immutable, every call works in a
//! workspace made once by `create_data()`, so stepping never allocates. The link layer
//! (`sim-plant serve`) is a thin shell over [`runner::PlantRunner`], which combines an
//! [`integrator::Simulator`], a [`sensor::Sensor`], command checks and the safe hold.

pub mod any;
// The robot model lives in `robot-model`; these paths stay for the learner and older code.
pub use robot_model::{chain, loader, model};
pub mod arm2d;
pub mod box2d;
pub mod derivatives;
pub mod disturb;
pub mod error;
pub mod integrator;
pub mod jaco2;
pub mod linearize;
pub mod plant;
pub mod pointmass;
pub mod runner;
pub mod sensor;
pub mod serve;

pub use any::{AnyData, AnyPlant};
pub use error::SimError;
pub use integrator::{IntegratorSettings, Method, Simulator};
pub use jaco2::{Jaco2Settings, Jaco2Variant, jaco2};
pub use plant::{ActuatorMode, ChainPlant, ChainPlantSettings, Limits, Plant};
pub use runner::{CommandOutcome, PlantConfig, PlantRunner};
pub use serve::{
    ClockMode, MAX_COMMAND_DELAY, ServeCore, ServeReport, ServeSettings, lockstep_periods, serve,
    serve_lockstep,
};
