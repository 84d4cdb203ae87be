//! The learning loop's side of the MPC process (`learner mpc`), started when the algorithm or the
//! evaluation asks for it.
//!
//! PLACEHOLDER until `learner::mpc::spawn_planner` (helper `plan`) is on this branch: starting
//! it returns an error naming what is missing.

use std::path::Path;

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
