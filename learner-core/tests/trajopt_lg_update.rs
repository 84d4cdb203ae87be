//! The KL-constrained linear-Gaussian update: KL identities, the η search, PD repair, torque
//! limits, the Laplace estimate and the step-size rule.

use learner_core::traj_opt::kl::traj_kl;
use learner_core::traj_opt::lg_update::{
    ActionLimits, LgUpdate, LgUpdateSettings, LgUpdateStatus, StepSizeRule, estimate_cost,
    forward_pass, project_into_limits,
};
use learner_core::traj_opt::testing::{TestRng, random_lg_problem};
use nalgebra::{DMatrix, DVector};

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]

    #[test]
    fn kl_of_a_controller_with_itself_is_zero_and_kl_to_another_is_nonnegative(
        nx in 1usize..6, nu in 1usize..4, t in 1usize..15, seed in proptest::prelude::any::<u64>(), eta in 0.01f64..100.0
    ) {
        let (prev, info) = random_lg_problem(nx, nu, t, seed);
        let dist = forward_pass(&prev, &info);
        let kl = traj_kl(&prev, &prev, &dist);
        proptest::prop_assert!(kl.abs() < 1e-12, "{}", kl);
        let r = LgUpdate::new(&prev, &info, LgUpdateSettings::default()).unwrap().solve_at(eta);
        proptest::prop_assert!(r.status.is_ok());
        proptest::prop_assert!(r.kl >= 0.0 && traj_kl(&r.controller, &prev, &r.distribution) >= 0.0);
    }
}

#[test]
fn kl_matches_the_expected_conditional_gaussian_kl() {
    // Independent formula: E_x KL(N(Kx+k, S) ‖ N(K̄x+k̄, S̄)) =
    // ½ [tr(S̄⁻¹S) − m + log det S̄ − log det S + E_x (Δᵀ S̄⁻¹ Δ)],  Δ = (K−K̄)x + (k−k̄).
    let (prev, info) = random_lg_problem(4, 2, 15, 2);
    let mut solver = LgUpdate::new(&prev, &info, LgUpdateSettings::default()).unwrap();
    let report = solver.solve_at(0.5);
    let new = &report.controller;
    let dist = &report.distribution;
    let (nx, nu) = (4, 2);
    let mut total = 0.0;
    for t in 0..15 {
        let (s, sb) = (&new.pol_covar[t], &prev.pol_covar[t]);
        let pb = sb.clone().try_inverse().unwrap();
        let dk = &new.feedback[t] - &prev.feedback[t];
        let dkk = &new.feedforward[t] - &prev.feedforward[t];
        let mx = dist.mu[t].rows(0, nx).into_owned();
        let sxx = dist.sigma[t].view((0, 0), (nx, nx)).into_owned();
        let dm = &dk * &mx + &dkk;
        let e_quad = dm.dot(&(&pb * &dm)) + (dk.transpose() * &pb * &dk).component_mul(&sxx).sum();
        let kl = 0.5
            * ((&pb * s).trace() - nu as f64 + sb.determinant().ln() - s.determinant().ln()
                + e_quad);
        total += kl.max(0.0);
    }
    // Two algebraically equal forms; rounding only (1e-10 relative, gps_algorithm.md 7.2).
    assert!(
        (report.kl - total).abs() < 1e-10 * total.max(1.0),
        "{} vs {total}",
        report.kl
    );
}

#[test]
fn eta_search_converges_inside_the_kl_band_on_random_problems() {
    for seed in 0..5 {
        let (prev, info) = random_lg_problem(6, 2, 30, seed);
        let settings = LgUpdateSettings::builder().kl_step(0.2).build().unwrap();
        let mut solver = LgUpdate::new(&prev, &info, settings).unwrap();
        let r = solver.solve(1.0);
        assert_eq!(
            r.status,
            LgUpdateStatus::Converged,
            "seed {seed}: {:?}",
            r.eta_history
        );
        assert!((r.kl - r.epsilon).abs() < 0.1 * r.epsilon);
        assert!(
            (r.expected_cost - estimate_cost(&r.controller, &info)).abs()
                < 1e-9 * r.expected_cost.abs().max(1.0)
        );
    }
}

#[test]
fn larger_eta_gives_a_smaller_kl() {
    let (prev, info) = random_lg_problem(5, 2, 20, 3);
    let mut solver = LgUpdate::new(&prev, &info, LgUpdateSettings::default()).unwrap();
    let kls: Vec<f64> = [0.01, 0.1, 1.0, 10.0, 100.0]
        .iter()
        .map(|&e| solver.solve_at(e).kl)
        .collect();
    assert!(kls.windows(2).all(|w| w[1] < w[0]), "{kls:?}");
}

#[test]
fn non_pd_quu_is_repaired_by_raising_eta_as_gps_does() {
    let (prev, mut info) = random_lg_problem(3, 1, 10, 4);
    // Last step: Q_uu = C_uu/η + P̄ = −1/η + 2 (prev Σ = 0.5), PD only for η > 0.5.
    info.cost.cm[9][(3, 3)] = -1.0;
    let mut solver = LgUpdate::new(&prev, &info, LgUpdateSettings::default()).unwrap();
    let r = solver.solve_at(0.1);
    assert_eq!(r.status, LgUpdateStatus::Solved);
    // gps_algorithm.md 2.3: the tries are η0 + 1e-4·2^j; the first PD one is j = 12.
    assert_eq!(r.eta, 0.1 + 1e-4 * 4096.0);
    assert_eq!(r.backward_passes, 14);
}

#[test]
fn impossible_pd_repair_gives_a_typed_status() {
    let (mut prev, info) = random_lg_problem(3, 1, 10, 5);
    // An indefinite anchor precision: Q_uu → P̄ as η grows, so no η helps.
    prev.inv_pol_covar[4] = -DMatrix::identity(1, 1);
    let mut solver = LgUpdate::new(&prev, &info, LgUpdateSettings::default()).unwrap();
    let r = solver.solve(1.0);
    assert_eq!(r.status, LgUpdateStatus::NotPositiveDefinite { t: 4 });
    assert!(!r.status.is_ok());
}

/// Symmetric limits at half the largest mean action (`|u|`, the last 2 of 8 entries) of a
/// predicted trajectory, and that bound.
fn half_of_the_peak_action(mu: &[DVector<f64>]) -> (f64, ActionLimits) {
    let peak = mu.iter().map(|m| m.rows(6, 2).amax()).fold(0.0, f64::max);
    let bound = 0.5 * peak;
    (
        bound,
        ActionLimits::symmetric(&DVector::from_element(2, bound)),
    )
}

/// A previous controller whose mean action leaves the limits (the executor clamped it): against
/// it, no η meets a tight KL bound, since every controller inside the limits is far from it;
/// against its projection into the limits (what actually ran), the KL is a small fraction.
#[test]
fn a_reference_projected_into_the_limits_removes_most_of_an_unreachable_kl() {
    let (mut prev, info) = random_lg_problem(6, 2, 40, 6);
    // A confident previous controller (small Σ̄), as after a few iterations of learning.
    for t in 0..40 {
        prev.pol_covar[t] *= 1e-4;
        prev.chol_pol_covar[t] *= 1e-2;
        prev.inv_pol_covar[t] *= 1e4;
    }
    let (bound, limits) = half_of_the_peak_action(&forward_pass(&prev, &info).mu);
    let settings = LgUpdateSettings::builder()
        .action_limits(limits.clone())
        .kl_step(0.001)
        .build()
        .unwrap();

    let raw = LgUpdate::new(&prev, &info, settings.clone())
        .unwrap()
        .solve(1.0);
    assert!(
        raw.kl > 1.1 * raw.epsilon,
        "the unprojected reference should make the bound unreachable: KL {} ε {} ({:?})",
        raw.kl,
        raw.epsilon,
        raw.status
    );

    let mut reference = prev.clone();
    let changed = project_into_limits(&mut reference, &info, &limits);
    assert!(
        changed > 0,
        "the limits never bind, so this would test nothing"
    );
    // Only k moved; the mean action is inside the limits all along its predicted trajectory.
    assert_eq!(reference.feedback, prev.feedback);
    assert_eq!(reference.pol_covar, prev.pol_covar);
    for (t, mu) in forward_pass(&reference, &info).mu.iter().enumerate() {
        for i in 0..2 {
            assert!(
                mu[6 + i].abs() <= bound * (1.0 + 1e-12),
                "t {t}: u{i} = {}",
                mu[6 + i]
            );
        }
    }
    let r = LgUpdate::new(&reference, &info, settings)
        .unwrap()
        .solve(1.0);
    // With box-DDP's zero feedback rows on clamped steps the bound itself is still not met
    // (229.6 → 5.3 against ε = 0.04 here), but the step no η could shrink is gone.
    assert!(r.kl < 0.05 * raw.kl, "projected KL {} raw {}", r.kl, raw.kl);
}

#[test]
fn torque_limits_hold_for_the_mean_action_along_the_predicted_trajectory() {
    let (prev, info) = random_lg_problem(6, 2, 40, 6);
    let mut free = LgUpdate::new(&prev, &info, LgUpdateSettings::default()).unwrap();
    let unconstrained = free.solve(1.0);
    let (bound, limits) = half_of_the_peak_action(&unconstrained.distribution.mu);
    let settings = LgUpdateSettings::builder()
        .action_limits(limits)
        .build()
        .unwrap();
    let mut solver = LgUpdate::new(&prev, &info, settings).unwrap();
    let r = solver.solve(1.0);
    assert!(r.status.is_ok(), "{:?}", r.status);
    // The box QP in the backward pass sets the mean at the nominal state; the forward pass
    // shifts k where the new trajectory moved the mean out again.
    assert!(
        r.projected_steps < 40,
        "{} projected steps",
        r.projected_steps
    );
    let active = r
        .distribution
        .mu
        .iter()
        .filter(|m| m.rows(6, 2).amax() >= bound - 1e-9)
        .count();
    assert!(
        active > 0,
        "the limits never bind, so this would test nothing"
    );
    for (t, mu) in r.distribution.mu.iter().enumerate() {
        for i in 0..2 {
            assert!(
                mu[6 + i].abs() <= bound + 1e-12,
                "t {t}: u{i} = {} > {bound}",
                mu[6 + i]
            );
        }
    }
    // The forward pass agrees with the controller that is returned.
    let again = forward_pass(&r.controller, &info);
    let err = again
        .mu
        .iter()
        .zip(&r.distribution.mu)
        .map(|(a, b)| (a - b).amax())
        .fold(0.0, f64::max);
    assert!(err < 1e-12);
}

#[test]
fn laplace_estimate_agrees_with_monte_carlo() {
    let (prev, info) = random_lg_problem(3, 1, 8, 7);
    let laplace = estimate_cost(&prev, &info);
    let mut r = TestRng::new(99);
    let mut gauss = || r.normal();
    let n = 20_000;
    let l0 = info.x0sigma.clone().cholesky().unwrap().l();
    let mut total = 0.0;
    for _ in 0..n {
        let e0 = DVector::from_fn(3, |_, _| gauss());
        let mut x = &info.x0mu + &l0 * e0;
        for t in 0..8 {
            let eu = DVector::from_fn(1, |_, _| gauss());
            let u = &prev.feedback[t] * &x
                + &prev.feedforward[t]
                + prev.chol_pol_covar[t].transpose() * eu;
            let mut y = DVector::zeros(4);
            y.rows_mut(0, 3).copy_from(&x);
            y.rows_mut(3, 1).copy_from(&u);
            total +=
                info.cost.cc[t] + info.cost.cv[t].dot(&y) + 0.5 * y.dot(&(&info.cost.cm[t] * &y));
            let ld = info.dynamics.dyn_covar[t].clone().cholesky().unwrap().l();
            let ex = DVector::from_fn(3, |_, _| gauss());
            x = &info.dynamics.fm[t] * &y + &info.dynamics.fv[t] + ld * ex;
        }
    }
    let mc = total / n as f64;
    // Exact for linear-Gaussian systems; 2% covers the Monte-Carlo error at 20k samples.
    assert!(
        (mc - laplace).abs() < 0.02 * laplace.abs(),
        "mc {mc} vs laplace {laplace}"
    );
}

#[test]
fn step_size_rule_follows_the_gps_formula() {
    let rule = StepSizeRule::default();
    // Predicted = actual improvement: 10 / (2·1e-4) clipped to 5.
    assert_eq!(rule.adjust(1.0, 100.0, 90.0, 90.0), 5.0);
    // Actual improvement half the predicted: 10 / (2·5) = 1.
    assert_eq!(rule.adjust(2.0, 100.0, 90.0, 95.0), 2.0);
    // Actual got worse: 10 / (2·20) = 0.25.
    assert_eq!(rule.adjust(1.0, 100.0, 90.0, 110.0), 0.25);
    // Clipped to [min_step_mult, max_step_mult] = [0.01, 10].
    assert_eq!(rule.adjust(4.0, 100.0, 90.0, 90.0), 10.0);
    assert_eq!(rule.adjust(0.05, 100.0, 110.0, 90.0), 0.01);
}

#[test]
fn same_inputs_give_bit_identical_updates() {
    let (prev, info) = random_lg_problem(5, 2, 20, 8);
    let a = LgUpdate::new(&prev, &info, LgUpdateSettings::default())
        .unwrap()
        .solve(1.0);
    let b = LgUpdate::new(&prev, &info, LgUpdateSettings::default())
        .unwrap()
        .solve(1.0);
    assert_eq!(a, b);
}

#[test]
fn settings_builder_rejects_out_of_range_values() {
    assert!(LgUpdateSettings::builder().kl_step(-1.0).build().is_err());
    assert!(
        LgUpdateSettings::builder()
            .eta_bracket(1.0, 0.5)
            .build()
            .is_err()
    );
    assert!(
        LgUpdateSettings::builder()
            .max_iterations(0)
            .build()
            .is_err()
    );
}

#[test]
fn kl_shortcut_for_own_marginals_agrees_with_the_general_form() {
    let (prev, info) = random_lg_problem(6, 2, 25, 9);
    let mut solver = LgUpdate::new(&prev, &info, LgUpdateSettings::default()).unwrap();
    let r = solver.solve_at(0.3);
    let general = traj_kl(&r.controller, &prev, &r.distribution);
    // Rounding only: E[rᵀ Σ⁻¹ r] = nu exactly in exact arithmetic.
    assert!(
        (r.kl - general).abs() < 1e-12 * general,
        "{} vs {general}",
        r.kl
    );
}

#[test]
fn search_kl_from_m_bar_agrees_with_the_general_form_at_every_step_of_a_search() {
    // The search takes the previous controller's term as ⟨M̄, Σ⟩ + r̄ᵀP̄r̄; check every iterate
    // of a search, also with torque limits (a projected controller), against traj_kl.
    let (prev, info) = random_lg_problem(12, 4, 60, 21);
    let peak = {
        let r = LgUpdate::new(&prev, &info, LgUpdateSettings::default())
            .unwrap()
            .solve(1.0);
        r.distribution
            .mu
            .iter()
            .map(|m| m.rows(12, 4).amax())
            .fold(0.0, f64::max)
    };
    let limited = LgUpdateSettings::builder()
        .action_limits(ActionLimits::symmetric(&DVector::from_element(
            4,
            0.5 * peak,
        )))
        .build()
        .unwrap();
    for settings in [LgUpdateSettings::default(), limited] {
        let mut solver = LgUpdate::new(&prev, &info, settings).unwrap();
        for eta in [1e-2, 0.3, 1.0, 10.0, 1e3] {
            let r = solver.solve_at(eta);
            assert!(r.status.is_ok());
            let general = traj_kl(&r.controller, &prev, &r.distribution);
            assert!(
                (r.kl - general).abs() <= 1e-10 * general.max(1e-3),
                "eta {eta}: {} vs {general}",
                r.kl
            );
        }
    }
}

#[test]
fn log_secant_search_converges_with_fewer_passes_than_gps_in_total() {
    use learner_core::traj_opt::lg_update::EtaSearch;
    let mut total = (0, 0);
    for seed in 0..8 {
        for (nx, nu, t) in [(6, 2, 30), (10, 3, 50)] {
            for kl_step in [0.05, 0.2, 1.0] {
                for eta0 in [1.0, 1e-3, 1e3] {
                    let (prev, info) = random_lg_problem(nx, nu, t, seed);
                    let run = |rule| {
                        let settings = LgUpdateSettings::builder()
                            .kl_step(kl_step)
                            .eta_search(rule)
                            .build()
                            .unwrap();
                        LgUpdate::new(&prev, &info, settings).unwrap().solve(eta0)
                    };
                    let (g, s) = (run(EtaSearch::Gps), run(EtaSearch::LogSecant));
                    assert_eq!(
                        s.status,
                        LgUpdateStatus::Converged,
                        "seed {seed} kl_step {kl_step} eta0 {eta0}: {:?}",
                        s.eta_history
                    );
                    assert!((s.kl - s.epsilon).abs() < 0.1 * s.epsilon);
                    // Not never worse per problem: at most two extra passes (measured on these
                    // 144 problems: one extra in 10, two in 1 (seed 6, nx 6, kl_step 1, eta0 1e-3);
                    // on the problems of the generator before shared_types::rng, one in 13).
                    assert!(
                        s.backward_passes <= g.backward_passes + 2,
                        "seed {seed}: {:?} vs {:?}",
                        s.eta_history,
                        g.eta_history
                    );
                    total.0 += g.backward_passes;
                    total.1 += s.backward_passes;
                }
            }
        }
    }
    // Measured: 928 GPS passes vs 680 log-secant passes over these 144 problems.
    assert!(
        total.1 * 10 < total.0 * 9,
        "gps {} vs log-secant {}",
        total.0,
        total.1
    );
}
