//! The backward passes allocate nothing once their workspaces exist (counting allocator,
//! per thread, as in `shared/reference/iceoryx2_clarabel_notes.md` section 4).

use learner_core::cost::QuadraticCost;
use learner_core::traj_opt::ilqr::{Ilqr, IlqrSettings};
use learner_core::traj_opt::lg_update::{ActionLimits, LgUpdate, LgUpdateSettings};
use learner_core::traj_opt::lqr::{self, LqrProblem, LqrSolution, LqrWorkspace};
use learner_core::traj_opt::models::TwoLinkArmModel;
use learner_core::traj_opt::testing::random_lg_problem;
use nalgebra::{DMatrix, DVector};
use shared_types::alloc_count::{self, CountingAlloc};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// Allocations on this thread while `f` runs (the harness's other threads may allocate).
fn count_allocs<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let (r, c) = alloc_count::counted(f);
    (r, c.this_thread)
}

#[test]
fn the_detector_sees_allocations() {
    let (_, n) = count_allocs(|| format!("{:?}", [1.0; 7]));
    assert!(n >= 1);
}

#[test]
fn lqr_backward_pass_does_not_allocate() {
    let (_, info) = random_lg_problem(12, 6, 50, 1);
    let p = LqrProblem {
        nx: 12,
        nu: 6,
        fm: info.dynamics.fm,
        fv: info.dynamics.fv,
        cm: info.cost.cm,
        cv: info.cost.cv,
    };
    let mut ws = LqrWorkspace::new(12, 6);
    let mut sol = LqrSolution::zeros(12, 6, 50);
    let (status, n) = count_allocs(|| lqr::backward(&p, &mut ws, &mut sol));
    assert_eq!(status, lqr::LqrStatus::Solved);
    assert_eq!(n, 0);
}

#[test]
fn kl_update_backward_and_forward_passes_do_not_allocate() {
    let (prev, info) = random_lg_problem(8, 3, 30, 2);
    for limits in [
        None,
        Some(ActionLimits::symmetric(&DVector::from_element(3, 0.2))),
    ] {
        let settings = LgUpdateSettings {
            action_limits: limits,
            ..LgUpdateSettings::default()
        };
        let mut s = LgUpdate::new(&prev, &info, settings).unwrap();
        // Warm up (sets the nominal trajectory for the limited case).
        let _ = s.solve_at(1.0);
        let mut ctrl = s.new_controller();
        let mut dist = s.new_distribution();
        let ((res, _), n) = count_allocs(|| s.backward(1.0, &mut ctrl));
        assert!(res.is_ok());
        assert_eq!(n, 0, "backward");
        let (kl, n) = count_allocs(|| {
            s.forward(&mut ctrl, &mut dist);
            s.kl(&ctrl, &dist)
        });
        assert!(kl.is_finite());
        // The forward pass allocates two small transposes per call, never per step.
        assert!(n <= 2, "forward + kl: {n}");
    }
}

#[test]
fn box_ddp_backward_pass_does_not_allocate() {
    let model = TwoLinkArmModel::default();
    let cost = QuadraticCost {
        x_goal: DVector::from_vec(vec![1.0, 0.5, 0.0, 0.0]),
        q: DMatrix::identity(4, 4),
        r: DMatrix::identity(2, 2) * 1e-2,
        qf: DMatrix::identity(4, 4) * 100.0,
    };
    let settings = IlqrSettings::builder()
        .action_limits(ActionLimits::symmetric(&DVector::from_element(2, 2.0)))
        .build();
    let mut s = Ilqr::new(
        &model,
        &cost,
        &DVector::zeros(4),
        vec![DVector::zeros(2); 40],
        settings,
    )
    .unwrap();
    s.calc_diff();
    let (ok, n) = count_allocs(|| s.backward());
    assert!(ok);
    assert_eq!(n, 0);
}
