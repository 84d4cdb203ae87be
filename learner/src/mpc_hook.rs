//! The learning loop's side of MPC: the learned model written for the MPC process before each
//! planned request, and the process itself (`learner mpc`), started when the algorithm or the
//! evaluation asks for it.
//!
//! PLACEHOLDER until `learner::mpc_model` and `learner::mpc::spawn_planner` (helper `plan`) are
//! on this branch: both return an error naming what is missing.

use std::path::Path;

use learner_core::dynamics::GmmState;
use nalgebra::{DMatrix, DVector};

/// One step's fit `F_t`, `f_t`, and the mean and covariance of `[x_t; u_t]` of its data.
pub type StepModel = (DMatrix<f64>, DVector<f64>, DVector<f64>, DMatrix<f64>);

/// What the model file of one policy holds, as the learning loop has it.
#[derive(Debug, Clone)]
pub struct ModelInputs {
    /// The policy's id.
    pub policy_id: u64,
    /// Its condition.
    pub condition: usize,
    /// The GMM over `[x_t; u_t; x_{t+1}]`.
    pub gmm: GmmState,
    /// Per step: `F_t`, `f_t`, and the mean and covariance of `[x_t; u_t]` of the fit's data.
    pub steps: Vec<StepModel>,
    /// The policy's nominal states and actions (the planner's warm start).
    pub nominal_x: Vec<DVector<f64>>,
    /// The policy's nominal actions.
    pub nominal_u: Vec<DVector<f64>>,
    /// The policy's noise factors `L_t` (`Σ_t = L_t L_tᵀ`), the plans' exploration noise.
    pub noise_chol: Vec<DMatrix<f64>>,
}

/// Writes `<run_dir>/models/policy-<policy_id>.model`.
pub fn write_model(run_dir: &Path, m: &ModelInputs) -> Result<(), String> {
    let _ = (run_dir, m);
    Err("MPC: the model file (learner::mpc_model) is not in this build yet".into())
}

/// The MPC process, stopped when dropped.
#[derive(Debug)]
pub struct Planner {
    _private: (),
}

impl Planner {
    /// Starts `learner mpc` on the run directory and prefix.
    pub fn spawn(run_dir: &Path, prefix: &str) -> Result<Self, String> {
        let _ = (run_dir, prefix);
        Err("MPC: the planner process (learner mpc) is not in this build yet".into())
    }

    /// The plan latencies of the episodes `episode_ids` from `mpc.jsonl` [ms].
    pub fn latencies(run_dir: &Path, episode_ids: &[u64]) -> Vec<f64> {
        let _ = (run_dir, episode_ids);
        Vec::new()
    }
}
