//! Conformance with the peer's fixture (`shared/fixtures/gps_box2d_arm_lqr.json`): the dynamics fit
//! of `dyn/X`, `dyn/U` with the stored GMM prior (no refit) reproduces `dyn/Fm`, `dyn/fv`,
//! `dyn/dyn_covar` for `t < T−1`.
//!
//! The published code adds the regularisation to every entry of the `[x, u]` block (not its
//! diagonal), so these tests use `FitSettings::gps_compatible()` / `"gps_quirks": true`.
//!
//! Tolerance: 1e-6 in max|a−b| / max|b| per array, from the fixture README (the regression is
//! conditioned around 1e7; the published code itself reproduces them to about 1e-9).

use learner::cli::fit::{fit_parsed, read_problem};
use learner::json_io::JsonProblem;
use learner_core::dynamics::{
    DynamicsPriorGmm, FitSettings, Gmm, GpsQuirks, PriorGmmSettings, fit_initial_state,
    fit_lr_prior,
};
use nalgebra::{DMatrix, DVector};

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/data/fixtures/gps_box2d_arm_lqr.json"
);

fn load() -> JsonProblem {
    JsonProblem::from_file(std::path::Path::new(FIXTURE)).expect("fixture readable")
}

fn rel_err<'a>(a: impl Iterator<Item = &'a f64>, b: impl Iterator<Item = &'a f64>) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (x, y) in a.zip(b) {
        num = num.max((x - y).abs());
        den = den.max(y.abs());
    }
    num / den
}

struct Fixture {
    x: Vec<DMatrix<f64>>,
    u: Vec<DMatrix<f64>>,
    prior_x: Vec<DMatrix<f64>>,
    prior_u: Vec<DMatrix<f64>>,
    gmm: Gmm,
    gmm_n: usize,
    strength: f64,
    fm: Vec<DMatrix<f64>>,
    fv: Vec<DVector<f64>>,
    covar: Vec<DMatrix<f64>>,
}

fn fixture() -> Fixture {
    let p = load();
    let (t, dx, du) = (100, 7, 2);
    let d = 2 * dx + du;
    let mu = p.vectors("dyn/gmm_mu", Some(20), d).unwrap();
    let sigma = p.matrices("dyn/gmm_sigma", Some(20), d, d).unwrap();
    let logmass = DVector::from_vec(p.array("dyn/gmm_logmass", &[Some(20), Some(1)]).unwrap().1);
    Fixture {
        x: p.matrices("dyn/X", Some(5), t, dx).unwrap(),
        u: p.matrices("dyn/U", Some(5), t, du).unwrap(),
        prior_x: p.matrices("dyn/prior_X", Some(19), t, dx).unwrap(),
        prior_u: p.matrices("dyn/prior_U", Some(19), t, du).unwrap(),
        gmm: Gmm::new(mu, sigma, logmass).unwrap(),
        gmm_n: p.scalar("dyn/gmm_N").unwrap() as usize,
        strength: p.scalar("dyn/prior_strength").unwrap(),
        fm: p.matrices("dyn/Fm", Some(t), dx, dx + du).unwrap(),
        fv: p.vectors("dyn/fv", Some(t), dx).unwrap(),
        covar: p.matrices("dyn/dyn_covar", Some(t), dx, dx).unwrap(),
    }
}

#[test]
fn fit_with_stored_gmm_reproduces_fixture_dynamics() {
    let f = fixture();
    let settings = PriorGmmSettings {
        strength: f.strength,
        ..PriorGmmSettings::default()
    };
    let prior = DynamicsPriorGmm::from_gmm(f.gmm.clone(), f.gmm_n, settings).unwrap();
    let dynamics = fit_lr_prior(&f.x, &f.u, &prior, &FitSettings::gps_compatible()).unwrap();
    let t = 99;
    let e_fm = rel_err(
        dynamics.fm[..t].iter().flat_map(|m| m.iter()),
        f.fm[..t].iter().flat_map(|m| m.iter()),
    );
    let e_fv = rel_err(
        dynamics.fv[..t].iter().flat_map(|m| m.iter()),
        f.fv[..t].iter().flat_map(|m| m.iter()),
    );
    let e_cov = rel_err(
        dynamics.dyn_covar[..t].iter().flat_map(|m| m.iter()),
        f.covar[..t].iter().flat_map(|m| m.iter()),
    );
    println!("fixture dynamics: Fm {e_fm:.2e}, fv {e_fv:.2e}, dyn_covar {e_cov:.2e}");
    // Fixture README: 1e-6 for the dynamics fit.
    assert!(e_fm < 1e-6 && e_fv < 1e-6 && e_cov < 1e-6);
    assert!(dynamics.jitter.iter().all(|&j| j == 0.0));
    // The last slot is zero, as in the fixture.
    assert!(dynamics.fm[99].iter().all(|&v| v == 0.0));
}

#[test]
fn initial_state_with_buffered_prior_matches_fixture_traj_info() {
    let f = fixture();
    let p = load();
    let x0mu_ref = p.vector("traj_info/x0mu", 7).unwrap();
    let x0sigma_ref = p.matrix("traj_info/x0sigma", 7, 7).unwrap();
    for quirks in [GpsQuirks::default(), GpsQuirks::all()] {
        let settings = PriorGmmSettings {
            quirks,
            ..PriorGmmSettings::default()
        };
        let mut prior = DynamicsPriorGmm::from_gmm(f.gmm.clone(), f.gmm_n, settings).unwrap();
        prior.set_buffer(&f.prior_x, &f.prior_u).unwrap();
        let (mu, sigma) = fit_initial_state(&f.x, Some(&prior), &FitSettings::default()).unwrap();
        let (e_mu, e_sigma) = (
            rel_err(mu.iter(), x0mu_ref.iter()),
            rel_err(sigma.iter(), x0sigma_ref.iter()),
        );
        println!("{quirks:?}: x0mu {e_mu:.2e}, x0sigma {e_sigma:.2e}");
        // x0mu: a mean of five float64 numbers, relative 1e-15.
        assert!(e_mu < 1e-15, "{quirks:?}");
        if quirks.inflated_x0sigma {
            // The published formula: same operations, relative 1e-12.
            assert!(e_sigma < 1e-12, "{quirks:?}");
        } else {
            // The corrected formula differs only by the prior's mean-shift term, ~1e-12 absolute
            // on a 1e-6 floor (the x_0 agree to float32 resolution): relative 1e-5 bounds it.
            assert!(e_sigma < 1e-5, "{quirks:?}");
        }
    }
}

#[test]
fn cli_library_path_reproduces_fixture_dynamics() {
    let p = load();
    // The fixture's inputs only, plus the parity switch.
    let mut map = serde_json::Map::new();
    for key in [
        "dyn/X",
        "dyn/U",
        "dyn/gmm_mu",
        "dyn/gmm_sigma",
        "dyn/gmm_logmass",
        "dyn/gmm_N",
        "dyn/prior_strength",
        "dyn/prior_X",
        "dyn/prior_U",
    ] {
        map.insert(key.into(), p.get(key).unwrap().clone());
    }
    map.insert("gps_quirks".into(), serde_json::Value::Bool(true));
    let input = JsonProblem::from_map(map);
    let fp = read_problem(&input).unwrap();
    let out = JsonProblem::from_map(match fit_parsed(&fp).unwrap().into_value() {
        serde_json::Value::Object(o) => o,
        _ => unreachable!(),
    });
    let fm = out.matrices("dyn/Fm", Some(100), 7, 9).unwrap();
    let want = p.matrices("dyn/Fm", Some(100), 7, 9).unwrap();
    let e = rel_err(
        fm[..99].iter().flat_map(|m| m.iter()),
        want[..99].iter().flat_map(|m| m.iter()),
    );
    // Fixture README: 1e-6.
    assert!(e < 1e-6, "{e}");
    assert!(out.scalar("fit_ms").unwrap() >= 0.0);
    assert_eq!(out.scalar("dyn/gmm_N").unwrap(), 990.0);
}
