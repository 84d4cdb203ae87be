//! iLQR / box-DDP on the test plants, derivative checks, and the state-constrained reach.

use learner_core::cost::{Cost, CostData, QuadraticCost};
use learner_core::traj_opt::constrained::{
    ConstrainedSettings, ConstrainedStatus, LinearStateConstraint, solve_constrained,
};
use learner_core::traj_opt::ilqr::{
    Dynamics, Ilqr, IlqrSettings, IlqrStatus, finite_difference_dynamics,
};
use learner_core::traj_opt::lg_update::ActionLimits;
use learner_core::traj_opt::models::{PendulumModel, TwoLinkArmModel};
use learner_core::traj_opt::testing::TestRng;
use nalgebra::{DMatrix, DVector};

/// A model that hides the analytic derivatives, so the trait's finite differences are used.
struct FiniteDifferenced<D>(D);

impl<D: Dynamics> Dynamics for FiniteDifferenced<D> {
    type Data = D::Data;
    fn nx(&self) -> usize {
        self.0.nx()
    }
    fn nu(&self) -> usize {
        self.0.nu()
    }
    fn create_data(&self) -> D::Data {
        self.0.create_data()
    }
    fn calc(&self, d: &mut D::Data, x: &DVector<f64>, u: &DVector<f64>, xn: &mut DVector<f64>) {
        self.0.calc(d, x, u, xn)
    }
}

/// Checks analytic derivatives against central differences at random points (one suite for
/// every model).
fn check_derivatives<D: Dynamics>(model: &D, scale: f64, seed: u64) {
    let (nx, nu) = (model.nx(), model.nu());
    let mut r = TestRng::new(seed);
    let mut data = model.create_data();
    for _ in 0..20 {
        let x = r.vector(nx, scale);
        let u = r.vector(nu, scale);
        let (mut fx, mut fu) = (DMatrix::zeros(nx, nx), DMatrix::zeros(nx, nu));
        let (mut gx, mut gu) = (DMatrix::zeros(nx, nx), DMatrix::zeros(nx, nu));
        model.calc_diff(&mut data, &x, &u, &mut fx, &mut fu);
        finite_difference_dynamics(model, &mut data, &x, &u, &mut gx, &mut gu);
        // Central differences with h = 1e-6: truncation ~1e-12, rounding ~1e-10.
        let ex = (&fx - &gx).amax() / fx.amax().max(1.0);
        let eu = (&fu - &gu).amax() / fu.amax().max(1.0);
        assert!(
            ex < 1e-8 && eu < 1e-8,
            "fx error {ex:e}, fu error {eu:e} at x = {x}, u = {u}"
        );
    }
}

#[test]
fn pendulum_derivatives_match_finite_differences() {
    check_derivatives(&PendulumModel::default(), 3.0, 1);
}

#[test]
fn two_link_arm_derivatives_match_finite_differences() {
    check_derivatives(&TwoLinkArmModel::default(), 3.0, 2);
}

/// The quadratic cost through the trait's finite-difference default.
struct FdCost(QuadraticCost);

impl Cost for FdCost {
    fn calc(&self, data: &mut CostData, x: &[DVector<f64>], u: &[DVector<f64>]) {
        self.0.calc(data, x, u)
    }
}

fn arm_cost(goal: [f64; 2]) -> QuadraticCost {
    QuadraticCost {
        x_goal: DVector::from_vec(vec![goal[0], goal[1], 0.0, 0.0]),
        q: DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 1.0, 0.1, 0.1])),
        r: DMatrix::identity(2, 2) * 1e-2,
        qf: DMatrix::identity(4, 4) * 100.0,
    }
}

#[test]
fn cost_derivatives_match_finite_differences() {
    let c = arm_cost([1.0, 0.5]);
    let mut r = TestRng::new(3);
    // Two knots: a running one (x, u) and the terminal one (x).
    let (x, u) = (r.vector(4, 1.0), r.vector(2, 1.0));
    let (xs, us) = (vec![x.clone(), x], vec![u]);
    let (mut a, mut b) = (CostData::zeros(2, 4, 2), CostData::zeros(2, 4, 2));
    c.calc_diff(&mut a, &xs, &us);
    FdCost(c).calc_diff(&mut b, &xs, &us);
    // Second differences with h = 1e-4 of a quadratic: exact up to rounding ~1e-8.
    assert!((&a.lx[0] - &b.lx[0]).amax() < 1e-7 && (&a.lu[0] - &b.lu[0]).amax() < 1e-7);
    assert!(
        (&a.lxx[0] - &b.lxx[0]).amax() < 1e-5
            && (&a.luu[0] - &b.luu[0]).amax() < 1e-5
            && (&a.lux[0] - &b.lux[0]).amax() < 1e-5
    );
    assert!((&a.lx[1] - &b.lx[1]).amax() < 1e-6 && (&a.lxx[1] - &b.lxx[1]).amax() < 1e-3);
    assert_eq!(
        (b.lu[1].amax(), b.luu[1].amax()),
        (0.0, 0.0),
        "no action at the terminal knot"
    );
}

fn arm_reach(
    limit: f64,
    t: usize,
) -> (
    TwoLinkArmModel,
    QuadraticCost,
    DVector<f64>,
    Vec<DVector<f64>>,
    IlqrSettings,
) {
    let model = TwoLinkArmModel {
        dt: 0.02,
        ..TwoLinkArmModel::default()
    };
    let settings = IlqrSettings::builder()
        .action_limits(ActionLimits::symmetric(&DVector::from_element(2, limit)))
        .build();
    (
        model,
        arm_cost([1.0, 0.5]),
        DVector::zeros(4),
        vec![DVector::zeros(2); t],
        settings,
    )
}

#[test]
fn box_ddp_reaches_the_goal_inside_the_torque_limits() {
    let (model, cost, x0, us, settings) = arm_reach(3.0, 120);
    let mut solver = Ilqr::new(&model, &cost, &x0, us, settings).unwrap();
    let initial = solver.cost();
    let report = solver.solve();
    assert_eq!(report.status, IlqrStatus::Converged, "{report:?}");
    assert!(
        report.cost < 0.5 * initial,
        "cost {} from {initial}",
        report.cost
    );
    let peak = solver.us.iter().map(|u| u.amax()).fold(0.0, f64::max);
    assert!(peak <= 3.0, "torque {peak}");
    // The limits bind somewhere (otherwise this would not test them).
    assert!(peak >= 3.0 - 1e-9, "torque limit never active: {peak}");
    let xt = &solver.xs[120];
    assert!(
        (xt[0] - 1.0).abs() < 0.05 && (xt[1] - 0.5).abs() < 0.05,
        "final state {xt}"
    );
}

#[test]
fn finite_difference_fallback_gives_the_same_solution() {
    let (model, cost, x0, us, settings) = arm_reach(3.0, 40);
    let mut a = Ilqr::new(&model, &cost, &x0, us.clone(), settings.clone()).unwrap();
    let ra = a.solve();
    let fd = FiniteDifferenced(model);
    let mut b = Ilqr::new(&fd, &cost, &x0, us, settings).unwrap();
    let rb = b.solve();
    assert_eq!(ra.status, IlqrStatus::Converged);
    assert_eq!(rb.status, IlqrStatus::Converged);
    assert!(
        (ra.cost - rb.cost).abs() < 1e-6 * ra.cost,
        "{} vs {}",
        ra.cost,
        rb.cost
    );
}

#[test]
fn pendulum_swings_up_with_a_torque_limit_below_gravity() {
    let model = PendulumModel::default();
    let cost = QuadraticCost {
        x_goal: DVector::from_vec(vec![std::f64::consts::PI, 0.0]),
        q: DMatrix::from_diagonal(&DVector::from_vec(vec![0.1, 0.01])),
        r: DMatrix::identity(1, 1) * 1e-2,
        qf: DMatrix::identity(2, 2) * 100.0,
    };
    // m g l = 9.81 N·m > 4 N·m: the pendulum must pump energy.
    let settings = IlqrSettings::builder()
        .max_iterations(300)
        .action_limits(ActionLimits::symmetric(&DVector::from_element(1, 4.0)))
        .build();
    let mut solver = Ilqr::new(
        &model,
        &cost,
        &DVector::zeros(2),
        vec![DVector::zeros(1); 250],
        settings,
    )
    .unwrap();
    let report = solver.solve();
    assert_eq!(report.status, IlqrStatus::Converged, "{report:?}");
    let xt = &solver.xs[250];
    assert!(
        (xt[0] - std::f64::consts::PI).abs() < 0.1,
        "final state {xt}"
    );
    assert!(solver.us.iter().all(|u| u[0].abs() <= 4.0));
}

struct NanModel;

impl Dynamics for NanModel {
    type Data = ();
    fn nx(&self) -> usize {
        1
    }
    fn nu(&self) -> usize {
        1
    }
    fn create_data(&self) {}
    fn calc(&self, _: &mut (), _x: &DVector<f64>, _u: &DVector<f64>, xn: &mut DVector<f64>) {
        xn[0] = f64::NAN;
    }
}

#[test]
fn a_model_that_returns_nan_gives_the_non_finite_status() {
    let cost = QuadraticCost {
        x_goal: DVector::zeros(1),
        q: DMatrix::identity(1, 1),
        r: DMatrix::identity(1, 1),
        qf: DMatrix::identity(1, 1),
    };
    let mut solver = Ilqr::new(
        &NanModel,
        &cost,
        &DVector::zeros(1),
        vec![DVector::zeros(1); 5],
        IlqrSettings::default(),
    )
    .unwrap();
    assert_eq!(solver.solve().status, IlqrStatus::NonFinite);
}

#[test]
fn reach_whose_unconstrained_optimum_breaks_a_joint_limit_ends_inside_it() {
    let (model, cost, x0, us, ilqr_settings) = arm_reach(5.0, 100);
    // Unconstrained (torque limits only): the shoulder goes to about 1.0 rad.
    let mut free = Ilqr::new(&model, &cost, &x0, us.clone(), ilqr_settings.clone()).unwrap();
    assert_eq!(free.solve().status, IlqrStatus::Converged);
    let q1_max_free = free.xs.iter().map(|x| x[0]).fold(f64::MIN, f64::max);
    let limit = 0.8;
    assert!(
        q1_max_free > limit + 0.1,
        "precondition: the unconstrained reach passes the limit ({q1_max_free})"
    );
    let constraint = LinearStateConstraint::state_box(4, &[(0, f64::NEG_INFINITY, limit)]);
    let settings = ConstrainedSettings {
        ilqr: ilqr_settings,
        ..ConstrainedSettings::default()
    };
    let report = solve_constrained(&model, &cost, &x0, us, &constraint, &settings).unwrap();
    assert_eq!(
        report.status,
        ConstrainedStatus::Converged,
        "{:?} after {} iterations",
        report.status,
        report.iterations
    );
    let q1_max = report.xs.iter().map(|x| x[0]).fold(f64::MIN, f64::max);
    // Converged to violation_tolerance = 1e-7.
    assert!(q1_max <= limit + 1e-7, "q1 reaches {q1_max}");
    assert!(report.max_violation <= 1e-7);
    assert!(
        report.us.iter().all(|u| u.amax() <= 5.0),
        "torque limits stay hard"
    );
    // The elbow still reaches its target; the shoulder ends at the limit.
    let xt = report.xs.last().unwrap();
    assert!(
        (xt[0] - limit).abs() < 0.02 && (xt[1] - 0.5).abs() < 0.05,
        "final state {xt}"
    );
}
