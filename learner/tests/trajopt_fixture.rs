//! Conformance with the peer's LQR test suite (`shared/fixtures/gps_box2d_arm_lqr.json`).
//!
//! Tolerances from `shared/fixtures/README.md`: backward at `final_eta` → `new/*` and forward →
//! `forward/*` to 1e-9 in max |a−b| / max |b| per array.

use std::path::Path;

use learner::cli::solve::{SolveProblem, problem_from_json};
use learner::json_io::JsonProblem;
use learner_core::traj_opt::lg_update::{LgUpdate, LinearGaussianController, forward_pass};
use nalgebra::{DMatrix, DVector};

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/data/fixtures/gps_box2d_arm_lqr.json"
);

/// Fixture README: 1e-9 relative for the backward and forward passes.
const TOL: f64 = 1e-9;

fn load() -> (JsonProblem, SolveProblem) {
    let json = JsonProblem::from_file(Path::new(FIXTURE)).expect("fixture readable");
    let problem = problem_from_json(&json).expect("fixture is a valid problem");
    (json, problem)
}

fn rel_err_mats(got: &[DMatrix<f64>], want: &[DMatrix<f64>]) -> f64 {
    let num = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).amax())
        .fold(0.0, f64::max);
    let den = want.iter().map(|b| b.amax()).fold(0.0, f64::max);
    num / den
}

fn rel_err_vecs(got: &[DVector<f64>], want: &[DVector<f64>]) -> f64 {
    let num = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).amax())
        .fold(0.0, f64::max);
    let den = want.iter().map(|b| b.amax()).fold(0.0, f64::max);
    num / den
}

fn expected_new(json: &JsonProblem, t: usize, du: usize, dx: usize) -> LinearGaussianController {
    LinearGaussianController {
        feedback: json.matrices("new/K", Some(t), du, dx).unwrap(),
        feedforward: json.vectors("new/k", Some(t), du).unwrap(),
        pol_covar: json.matrices("new/pol_covar", Some(t), du, du).unwrap(),
        chol_pol_covar: json
            .matrices("new/chol_pol_covar", Some(t), du, du)
            .unwrap(),
        inv_pol_covar: json.matrices("new/inv_pol_covar", Some(t), du, du).unwrap(),
    }
}

#[test]
fn backward_pass_at_final_eta_reproduces_the_fixture_controller() {
    let (json, problem) = load();
    let eta = json.scalar("final_eta").unwrap();
    let (t, du, dx) = (problem.prev.horizon(), problem.prev.nu(), problem.prev.nx());
    let want = expected_new(&json, t, du, dx);
    let mut solver = LgUpdate::new(&problem.prev, &problem.info, problem.settings.clone()).unwrap();
    let mut got = solver.new_controller();
    let (res, passes) = solver.backward(eta, &mut got);
    // gps_algorithm.md 7.2: Q_uu is PD everywhere at final_eta, so η is not raised.
    assert_eq!(res, Ok(eta));
    assert_eq!(passes, 1);
    let errs = [
        ("K", rel_err_mats(&got.feedback, &want.feedback)),
        ("k", rel_err_vecs(&got.feedforward, &want.feedforward)),
        ("pol_covar", rel_err_mats(&got.pol_covar, &want.pol_covar)),
        (
            "chol_pol_covar",
            rel_err_mats(&got.chol_pol_covar, &want.chol_pol_covar),
        ),
        (
            "inv_pol_covar",
            rel_err_mats(&got.inv_pol_covar, &want.inv_pol_covar),
        ),
    ];
    eprintln!("backward errors: {errs:?}");
    for (name, e) in errs {
        assert!(e < TOL, "new/{name}: relative error {e:e}");
    }
}

#[test]
fn forward_pass_of_the_fixture_controller_reproduces_mu_and_sigma() {
    let (json, problem) = load();
    let (t, du, dx) = (problem.prev.horizon(), problem.prev.nu(), problem.prev.nx());
    let new = expected_new(&json, t, du, dx);
    let dist = forward_pass(&new, &problem.info);
    let mu = json.vectors("forward/mu", Some(t), dx + du).unwrap();
    let sigma = json
        .matrices("forward/sigma", Some(t), dx + du, dx + du)
        .unwrap();
    let (em, es) = (
        rel_err_vecs(&dist.mu, &mu),
        rel_err_mats(&dist.sigma, &sigma),
    );
    eprintln!("forward errors: mu {em:e}, sigma {es:e}");
    assert!(em < TOL, "forward/mu: {em:e}");
    assert!(es < TOL, "forward/sigma: {es:e}");
}

#[test]
fn kl_at_final_eta_matches_the_reference_run() {
    let (json, problem) = load();
    let eta = json.scalar("final_eta").unwrap();
    let mut solver = LgUpdate::new(&problem.prev, &problem.info, problem.settings.clone()).unwrap();
    let report = solver.solve_at(eta);
    // gps_algorithm.md 7.2: KL(new ‖ prev) at final_eta = 70.52 (4 significant digits given).
    assert!((report.kl - 70.52).abs() < 0.006, "kl = {}", report.kl);
}

#[test]
fn eta_search_on_the_fixture_converges_inside_the_kl_band_at_final_eta() {
    let (json, mut problem) = load();
    problem.settings.step_mult = 3.5; // gps_algorithm.md 7.2: step_mult was about 3.2–3.9
    let mut solver = LgUpdate::new(&problem.prev, &problem.info, problem.settings.clone()).unwrap();
    let report = solver.solve(1.0);
    eprintln!(
        "eta history {:?}, kl {}, eps {}",
        report.eta_history, report.kl, report.epsilon
    );
    assert_eq!(
        report.status,
        learner_core::traj_opt::lg_update::LgUpdateStatus::Converged
    );
    assert!((report.kl - report.epsilon).abs() < 0.1 * report.epsilon);
    // gps_algorithm.md 7.2: the discrete η sequence of the DGD is reproduced exactly; from
    // η0 = 1 it ends at the fixture's final_eta (1 → 0.1 → 0.316 → 0.178 → 0.133 → 0.154).
    let final_eta = json.scalar("final_eta").unwrap();
    assert!(
        (report.eta - final_eta).abs() <= 1e-15 * final_eta,
        "{} vs {final_eta}",
        report.eta
    );
}
