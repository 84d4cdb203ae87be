//! The learning loop over the real links: `learner run`.

use std::sync::Mutex;

use nalgebra::{DMatrix, DVector};
use sim_plant::any::{AnyData, AnyPlant};
use sim_plant::plant::Plant;

use crate::config::{CostTerm, RunConfig, StateBlock};
use crate::cost::{ActionCost, Cost, EndEffectorCost, Kinematics, NormWeights, StateCost, SumCost};

/// End-effector kinematics from the simulator's own model of the plant (frame origin of the
/// end effector, world axes).
pub struct PlantKinematics {
    inner: Mutex<(AnyPlant, AnyData)>,
    joints: usize,
}

impl std::fmt::Debug for PlantKinematics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlantKinematics").field("joints", &self.joints).finish()
    }
}

impl PlantKinematics {
    /// The kinematics of a named plant (`arm2d`, `pointmass`, `jaco2`, a URDF path).
    pub fn new(plant: &str) -> Result<Self, String> {
        let p = AnyPlant::from_name(plant, None).map_err(|e| format!("plant {plant}: {e}"))?;
        let d = p.create_data();
        let joints = p.nq();
        Ok(Self { inner: Mutex::new((p, d)), joints })
    }
}

impl Kinematics for PlantKinematics {
    fn joints(&self) -> usize {
        self.joints
    }
    fn points(&self) -> usize {
        1
    }
    fn points_and_jacobian(&self, q: &[f64]) -> (DVector<f64>, DMatrix<f64>) {
        let n = self.joints;
        let mut guard = match self.inner.lock() {
            Ok(g) => g,
            Err(poisoned) => poisoned.into_inner(),
        };
        let (p, d) = &mut *guard;
        let pos = p.frame_position(d, None, q).unwrap_or([f64::NAN; 3]);
        let mut jac = vec![0.0; 6 * n];
        if p.frame_jacobian(d, None, q, &mut jac).is_err() {
            jac.fill(f64::NAN);
        }
        (DVector::from_column_slice(&pos), DMatrix::from_row_slice(3, n, &jac[..3 * n]))
    }
}

/// Builds the configured cost for a condition. `kinematics` is needed only by end-effector terms
/// (built from `task.plant` when `None`).
pub fn build_cost(cfg: &RunConfig, condition: usize, kinematics: Option<&str>) -> Result<Box<dyn Cost>, String> {
    let task = &cfg.task;
    let cond = cfg.conditions.get(condition).ok_or_else(|| format!("no condition {condition}"))?;
    let mut sum = SumCost::default();
    for term in &cfg.cost.terms {
        match term {
            CostTerm::Action { weight, wu } => sum.terms.push((*weight, Box::new(ActionCost { wu: wu.clone() }))),
            CostTerm::State { weight, block, wp, norm, l1, l2, alpha, ramp, final_multiplier } => {
                let start = task.block_start(*block).ok_or_else(|| format!("{block:?} not in the state"))?;
                let n = task.block_size(*block);
                let target = match block {
                    StateBlock::JointPositions => cond.target_q.clone().unwrap_or_else(|| vec![0.0; n]),
                    StateBlock::EePoints => cond.target_ee.clone().unwrap_or_else(|| vec![0.0; n]),
                    _ => vec![0.0; n],
                };
                sum.terms.push((
                    *weight,
                    Box::new(StateCost {
                        start,
                        target,
                        wp: wp.clone(),
                        norm: NormWeights { kind: *norm, l1: *l1, l2: *l2, alpha: *alpha },
                        ramp: *ramp,
                        final_multiplier: *final_multiplier,
                    }),
                ));
            }
            CostTerm::EndEffector { weight, wp, norm, l1, l2, alpha, ramp, final_multiplier } => {
                let kin = PlantKinematics::new(kinematics.unwrap_or(&task.plant))?;
                let q_start =
                    task.block_start(StateBlock::JointPositions).ok_or("end-effector cost needs joint positions in the state")?;
                sum.terms.push((
                    *weight,
                    Box::new(EndEffectorCost {
                        kinematics: Box::new(kin),
                        q_start,
                        target: cond.target_ee.clone().ok_or("end-effector cost needs target_ee")?,
                        wp: wp.clone(),
                        norm: NormWeights { kind: *norm, l1: *l1, l2: *l2, alpha: *alpha },
                        ramp: *ramp,
                        final_multiplier: *final_multiplier,
                    }),
                ));
            }
        }
    }
    Ok(Box::new(sum))
}
