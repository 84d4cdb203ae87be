//! Robustness the published code lacks: constant state dimensions, too few episodes, non-finite
//! data; the command line is tested in the learner crate (`fit_cli_robustness`).

use learner_core::dynamics::{
    DynamicsError, DynamicsPriorGmm, FitSettings, PriorGmmSettings, SmallSampleRule,
    XuRegularization, fit_initial_state, fit_lr, fit_lr_prior,
};
use nalgebra::{DMatrix, DVector};
use shared_types::rng::Rng;

/// Episodes of a 3-state, 1-input linear system whose last state component is always 0.25.
fn with_constant_dimension(
    n: usize,
    t: usize,
    seed: u64,
) -> (Vec<DMatrix<f64>>, Vec<DMatrix<f64>>) {
    let mut rng = Rng::new(seed);
    let mut xs = Vec::new();
    let mut us = Vec::new();
    for _ in 0..n {
        let mut x = DMatrix::zeros(t, 3);
        let mut u = DMatrix::zeros(t, 1);
        let mut xt = DVector::from_vec(vec![rng.normal(), rng.normal(), 0.25]);
        for s in 0..t {
            let ut = rng.normal();
            x.row_mut(s).tr_copy_from(&xt);
            u[(s, 0)] = ut;
            xt = DVector::from_vec(vec![
                0.9 * xt[0] + 0.1 * xt[1] + 0.01 * rng.normal(),
                0.8 * xt[1] + 0.5 * ut + 0.01 * rng.normal(),
                0.25,
            ]);
        }
        xs.push(x);
        us.push(u);
    }
    (xs, us)
}

fn all_finite(fit: &learner_core::dynamics::LinearGaussianDynamics) -> bool {
    fit.fm.iter().all(|m| m.iter().all(|v| v.is_finite()))
        && fit.fv.iter().all(|m| m.iter().all(|v| v.is_finite()))
        && fit
            .dyn_covar
            .iter()
            .all(|m| m.iter().all(|v| v.is_finite()))
}

#[test]
fn constant_state_dimension_gives_finite_usable_fits() {
    let (x, u) = with_constant_dimension(30, 20, 1);
    let variants = [
        FitSettings::default(),
        FitSettings {
            regularization: 0.0,
            ..FitSettings::default()
        },
        FitSettings::gps_compatible(),
    ];
    for settings in &variants {
        let fit = fit_lr(&x, &u, settings).unwrap();
        assert!(all_finite(&fit), "{settings:?}");
        // Usable: no huge gains on the constant component (the true gains are below 1).
        let gmax = fit.fm.iter().map(|m| m.abs().max()).fold(0.0, f64::max);
        assert!(gmax < 2.0, "{settings:?}: max |F| = {gmax}");
        for t in 0..19 {
            let xu = DVector::from_vec(vec![x[0][(t, 0)], x[0][(t, 1)], 0.25, u[0][(t, 0)]]);
            let pred = &fit.fm[t] * xu + &fit.fv[t];
            // The constant component is predicted to rounding (1e-9 absolute on 0.25).
            assert!(
                (pred[2] - 0.25).abs() < 1e-9,
                "{settings:?} step {t}: {}",
                pred[2]
            );
        }
    }
    // Zero regularisation needs the jitter fallback, and says so.
    let fit = fit_lr(&x, &u, &variants[1]).unwrap();
    assert!(fit.jitter.iter().take(19).all(|&j| j > 0.0));
    // The GMM prior on the same data (EM sees a zero-variance dimension) is finite too.
    let mut prior = DynamicsPriorGmm::new(PriorGmmSettings {
        max_clusters: 3,
        min_samples_per_cluster: 20,
        ..PriorGmmSettings::default()
    })
    .unwrap();
    prior.update(&x, &u).unwrap();
    let fit = fit_lr_prior(&x[..5], &u[..5], &prior, &FitSettings::default()).unwrap();
    assert!(all_finite(&fit));
    let (mu, sigma) = fit_initial_state(&x, Some(&prior), &FitSettings::default()).unwrap();
    assert!(mu.iter().chain(sigma.iter()).all(|v| v.is_finite()));
    assert!(
        sigma[(2, 2)] >= 1e-6,
        "the initial-state variance floor holds"
    );
}

#[test]
fn one_episode_is_rejected_by_default_and_prior_dominated_when_allowed() {
    let (x, u) = with_constant_dimension(20, 10, 2);
    let mut prior = DynamicsPriorGmm::new(PriorGmmSettings {
        max_clusters: 2,
        min_samples_per_cluster: 20,
        ..PriorGmmSettings::default()
    })
    .unwrap();
    prior.update(&x, &u).unwrap();
    let err = fit_lr_prior(&x[..1], &u[..1], &prior, &FitSettings::default()).unwrap_err();
    assert!(
        matches!(
            err,
            DynamicsError::TooFewEpisodes {
                n: 1,
                needed: 2,
                ..
            }
        ),
        "{err}"
    );
    let allow = FitSettings {
        small_sample: SmallSampleRule::Allow,
        ..FitSettings::default()
    };
    let fit = fit_lr_prior(&x[..1], &u[..1], &prior, &allow).unwrap();
    assert!(all_finite(&fit));
    // Prior-dominated: the one-episode fit is close to the fit with all data (same system).
    let full = fit_lr(&x, &u, &FitSettings::default()).unwrap();
    let diff = (&fit.fm[3] - &full.fm[3]).abs().max();
    println!("one-episode fit with prior vs 20-episode plain fit: max |ΔF| = {diff:.3}");
    assert!(diff < 0.5);
}

#[test]
fn too_few_episodes_without_prior_is_rejected_unless_allowed() {
    let (x, u) = with_constant_dimension(4, 10, 3);
    let err = fit_lr(&x, &u, &FitSettings::default()).unwrap_err();
    assert!(
        matches!(
            err,
            DynamicsError::TooFewEpisodes {
                n: 4,
                needed: 5,
                ..
            }
        ),
        "{err}"
    );
    let allow = FitSettings {
        small_sample: SmallSampleRule::Allow,
        xu_regularization: XuRegularization::Diagonal,
        ..FitSettings::default()
    };
    assert!(all_finite(&fit_lr(&x, &u, &allow).unwrap()));
}

#[test]
fn non_finite_data_is_rejected_naming_episode_and_step() {
    let (mut x, mut u) = with_constant_dimension(8, 10, 4);
    x[3][(6, 1)] = f64::NAN;
    let err = fit_lr(&x, &u, &FitSettings::default()).unwrap_err();
    assert_eq!(
        err,
        DynamicsError::NonFinite {
            what: "x",
            episode: 3,
            step: 6,
            component: 1
        }
    );
    assert!(err.to_string().contains("episode 3, step 6"), "{err}");
    x[3][(6, 1)] = 0.0;
    u[5][(2, 0)] = f64::INFINITY;
    let err = fit_lr(&x, &u, &FitSettings::default()).unwrap_err();
    assert!(matches!(
        err,
        DynamicsError::NonFinite {
            what: "u",
            episode: 5,
            step: 2,
            ..
        }
    ));
    let mut prior = DynamicsPriorGmm::new(PriorGmmSettings::default()).unwrap();
    assert!(matches!(
        prior.update(&x, &u),
        Err(DynamicsError::NonFinite { .. })
    ));
}
