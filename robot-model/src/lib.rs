//! The robot description of armlearn, in one place: model files, forward kinematics and
//! rigid-body dynamics, used by the simulator (`sim-plant`), the controller (`controller-rt`),
//! the learner's known-model baseline and a hardware bridge.
//!
//! # Problem
//! Every process must agree on the robot: the controller computes end-effector points from the
//! joint angles on its tick, the simulator integrates the rigid-body dynamics, the learner
//! plans on the same model. One description, loaded one way, computed one way.
//!
//! # Maths
//! A model is a kinematic tree (in practice a serial chain) of movable joints; joint `i`'s body
//! sits at `T_i = T_parent · origin_i · J_i(q_i)` with `J` a rotation about (revolute) or a
//! translation along (prismatic) the joint axis ([`transform::joint_frame`], the one FK step).
//! Dynamics `M(q) q̈ + C(q, q̇) q̇ + g(q) = τ`: `g` and `C q̇` by the recursive Newton–Euler
//! algorithm, `M` by the composite-rigid-body algorithm, in world-frame spatial vectors
//! ([`chain`]), with analytic RNEA derivatives ([`derivatives`]).
//!
//! # Key design decision
//! Two sizes, one kinematics. The dynamic-size [`model::ChainModel`] / [`chain::ChainData`]
//! (std, Model/Data split: the data is made once, nothing allocates per call) serves the
//! simulator and the learner; the fixed-size [`fixed::FixedChain`] (no_std, no heap, capacity
//! [`shared_types::MAX_JOINTS`]) serves the controller's tick. Both place bodies with the same
//! [`transform::joint_frame`], so they agree to the bit. Without the `std` feature the crate is
//! `no_std` without `alloc`: [`transform`], [`fixed`] and [`compare`] (checking the plant's
//! [`shared_types::RobotDescription`] against one's own).
//!
//! Where to start: [`builtin::load`] (a shipped model by name), [`model::ChainModel`],
//! [`fixed::FixedChain`].
#![cfg_attr(not(feature = "std"), no_std)]

pub mod compare;
pub mod fixed;
pub mod transform;

#[cfg(feature = "std")]
pub mod builtin;
#[cfg(feature = "std")]
pub mod chain;
#[cfg(feature = "std")]
pub mod derivatives;
#[cfg(feature = "std")]
pub mod error;
#[cfg(feature = "std")]
pub mod loader;
#[cfg(feature = "std")]
pub mod model;

pub use compare::{Difference, compare};
pub use fixed::{FixedChain, FixedChainError, FixedData, FixedJoint};
pub use transform::{JointKind, Pose};

#[cfg(feature = "std")]
pub use chain::ChainData;
#[cfg(feature = "std")]
pub use error::ModelError;
#[cfg(feature = "std")]
pub use model::ChainModel;
