//! The learner's algorithms on plain data: model-based reinforcement learning of a robot arm by
//! guided policy search (the linear-Gaussian, trajectory-centric part).
//!
//! # Problem
//!
//! An arm runs a time-varying linear-Gaussian controller `u_t ~ N(K_t x_t + k_t, Σ_t)` for `T`
//! steps from a few initial conditions. From a handful of such episodes per iteration the learner
//! fits local dynamics and improves the controller without a model of the arm, each step staying
//! close enough to the controller that produced the data for the fitted model to hold.
//!
//! # Maths
//!
//! One iteration for one condition ([`gps::ConditionLearner`]):
//!
//! 1. **Cost** ([`cost`]): the cost model's value and derivatives along every episode, averaged
//!    into one quadratic expansion `c_t(y) ≈ cc_t + cv_tᵀ y + ½ yᵀ Cm_t y`, `y = [x; u]`.
//! 2. **Fit** ([`dynamics`]): per-step linear-Gaussian dynamics
//!    `p(x_{t+1} | x_t, u_t) = N(F_t [x_t; u_t] + f_t, N_t)`, conditioned from a joint Gaussian
//!    whose normal-inverse-Wishart prior comes from a Gaussian mixture over all buffered
//!    transitions (EM, warm-started between iterations).
//! 3. **Update** ([`traj_opt::lg_update`]): `min E[Σ c_t]` subject to
//!    `KL(p_new(τ) ‖ p_old(τ)) ≤ ε`, by dual descent on η over LQR backward passes of the
//!    η-augmented cost; the maximum-entropy covariance is `Σ_t = Q_uu⁻¹`.
//! 4. **Step adjustment** ([`traj_opt::lg_update::StepSizeRule`]): `ε` grows or shrinks with the
//!    ratio of the actual to the predicted improvement (three Laplace cost estimates).
//!
//! Known-model planning (the baseline a run is compared with) uses iLQR / box-DDP
//! ([`traj_opt::ilqr`]) over the same cost family, and [`traj_opt::constrained`] adds joint
//! limits as a sparse QP.
//!
//! # Key decision: plain data, no I/O
//!
//! Everything here is a function or a type on plain data (nalgebra vectors and matrices, slices of
//! states and actions, settings structs): no files, no processes or links, no clock, no run
//! configuration. The `learner` crate is the application around it: it reads the configuration
//! and the dataset, talks to the executor, measures time around the stages it calls here, and
//! writes checkpoints and reports. Costs and dynamics follow crocoddyl's model / data split: a
//! model holds immutable parameters and creates its workspace once (`create_data`), `calc` fills
//! values and `calc_diff` derivatives, so each solver is written once over a trait.

pub mod cost;
pub mod cpu;
pub mod dynamics;
pub mod gps;
pub mod mpc;
pub mod traj_opt;
