//! Validation of policy messages: every rejection fires, with its reason, and only when it should.

use shared_types::{
    MAX_DU, MAX_DX, PolicyField, PolicyHeader, PolicyLimits, PolicyMsg, PolicyRejected, StatusMsg,
    WhichDim, Zeroed,
};

const TOKEN: u64 = 0xfeed_beef;

fn limits() -> PolicyLimits {
    PolicyLimits {
        token: TOKEN,
        dx: 4,
        du: 2,
        horizon: Some(10),
        dt_ns: Some(50_000_000),
        max_feedback: 100.0,
        max_feedforward: 50.0,
        ..PolicyLimits::shape_only(0, 0, 0, 0.0)
    }
}

/// A valid 10-step policy, dX = 4, dU = 2, with L = 0.5 I.
fn valid() -> Box<PolicyMsg> {
    let mut p = PolicyMsg::new_boxed();
    p.reset(PolicyHeader {
        token: TOKEN,
        policy_id: 7,
        condition: 0,
        horizon: 10,
        dx: 4,
        du: 2,
        dt: 0.05,
    });
    for t in 0..10 {
        for i in 0..2 {
            p.set_noise_chol(t, i, i, 0.5);
            for j in 0..4 {
                p.set_feedback(t, i, j, (i + j) as f64 - 1.0);
            }
        }
        p.feedforward[t][0] = 1.0;
    }
    p
}

#[test]
fn accepts_a_valid_policy() {
    assert_eq!(valid().validate(&limits(), Some(6)), Ok(()));
    assert_eq!(valid().validate(&limits(), None), Ok(()));
}

#[test]
fn rejects_policy_with_wrong_token() {
    let mut p = valid();
    p.token = 1;
    assert_eq!(p.validate(&limits(), None), Err(PolicyRejected::Untrusted));
}

#[test]
fn rejects_policy_with_wrong_dimensions() {
    let mut p = valid();
    p.dx = 5;
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::DimensionMismatch {
            which: WhichDim::Dx,
            expected: 4,
            got: 5
        })
    );
    let mut p = valid();
    p.du = 3;
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::DimensionMismatch {
            which: WhichDim::Du,
            expected: 2,
            got: 3
        })
    );
}

#[test]
fn rejects_policy_with_wrong_or_impossible_horizon() {
    let mut p = valid();
    p.horizon = 11;
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::HorizonMismatch {
            expected: 10,
            got: 11
        })
    );
    p.horizon = 5000;
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::HorizonOutOfRange { got: 5000 })
    );
    p.horizon = 0;
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::HorizonOutOfRange { got: 0 })
    );
}

#[test]
fn rejects_policy_with_wrong_time_step() {
    let mut p = valid();
    p.dt = 0.01;
    assert!(matches!(
        p.validate(&limits(), None),
        Err(PolicyRejected::TimeStepMismatch { .. })
    ));
    p.dt = f64::NAN;
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::NonFinite {
            field: PolicyField::Dt,
            step: 0
        })
    );
}

#[test]
fn rejects_policy_with_nan_or_inf_gain() {
    let mut p = valid();
    p.set_feedback(3, 1, 2, f64::NAN);
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::NonFinite {
            field: PolicyField::Feedback,
            step: 3
        })
    );
    let mut p = valid();
    p.feedforward[9][1] = f64::INFINITY;
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::NonFinite {
            field: PolicyField::Feedforward,
            step: 9
        })
    );
    let mut p = valid();
    p.x_hat[0][3] = f64::NEG_INFINITY;
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::NonFinite {
            field: PolicyField::XHat,
            step: 0
        })
    );
}

#[test]
fn ignores_garbage_outside_the_used_block() {
    let mut p = valid();
    // Entry (0, 4) lies beyond dX = 4 and (2, 0) beyond dU = 2: not part of the policy.
    p.feedback[2][2 * 4 + 1] = 0.0;
    p.feedback[2][60] = f64::NAN;
    p.feedforward[2][5] = f64::NAN;
    assert_eq!(p.validate(&limits(), None), Ok(()));
}

#[test]
fn rejects_noise_factor_that_is_not_a_cholesky_factor() {
    let mut p = valid();
    p.set_noise_chol(4, 0, 1, 0.1); // above the diagonal
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::NoiseFactorNotLowerTriangular { step: 4 })
    );
    let mut p = valid();
    p.set_noise_chol(5, 1, 1, 0.0);
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::NoiseFactorDiagonalNotPositive { step: 5 })
    );
    let mut p = valid();
    p.set_noise_chol(5, 0, 0, -1.0);
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::NoiseFactorDiagonalNotPositive { step: 5 })
    );
    // Below the diagonal is fine.
    let mut p = valid();
    p.set_noise_chol(5, 1, 0, 0.3);
    assert_eq!(p.validate(&limits(), None), Ok(()));
}

#[test]
fn rejects_gains_above_the_bound() {
    let mut p = valid();
    p.set_feedback(8, 0, 0, 100.5);
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::GainAboveBound {
            field: PolicyField::Feedback,
            step: 8
        })
    );
    let mut p = valid();
    p.feedforward[1][0] = 30.0;
    p.u_hat[1][0] = 30.0;
    assert_eq!(
        p.validate(&limits(), None),
        Err(PolicyRejected::GainAboveBound {
            field: PolicyField::Feedforward,
            step: 1
        })
    );
}

/// [`limits`] with a state range, per-joint command limits and a noise bound.
fn bounded() -> PolicyLimits {
    let mut l = limits();
    l.x_hat_min = [-3.0; MAX_DX];
    l.x_hat_max = [3.0; MAX_DX];
    l.mean_command_max = [f64::INFINITY; MAX_DU];
    l.mean_command_max[..2].copy_from_slice(&[20.0, 2.0]);
    l.max_noise = 1.0;
    l
}

#[test]
fn bounded_limits_accept_the_valid_policy() {
    assert_eq!(valid().validate(&bounded(), None), Ok(()));
}

#[test]
fn rejects_a_huge_noise_factor() {
    // L = 1e6·I: lower-triangular, positive diagonal, finite, and full-torque random exploration.
    let mut p = valid();
    for t in 0..10 {
        for i in 0..2 {
            p.set_noise_chol(t, i, i, 1e6);
        }
    }
    assert_eq!(
        p.validate(&limits(), None),
        Ok(()),
        "shape checks alone pass it"
    );
    assert_eq!(
        p.validate(&bounded(), None),
        Err(PolicyRejected::NoiseAboveBound { row: 0, step: 0 })
    );
    // An off-diagonal entry counts too.
    let mut p = valid();
    p.set_noise_chol(6, 1, 0, -1.5);
    assert_eq!(
        p.validate(&bounded(), None),
        Err(PolicyRejected::NoiseAboveBound { row: 1, step: 6 })
    );
}

#[test]
fn rejects_an_operating_point_outside_the_state_range() {
    let mut p = valid();
    p.x_hat[0][2] = 1e300;
    assert_eq!(
        p.validate(&limits(), None),
        Ok(()),
        "finite, so it passed before"
    );
    assert_eq!(
        p.validate(&bounded(), None),
        Err(PolicyRejected::OperatingPointOutOfRange { index: 2, step: 0 })
    );
    let mut p = valid();
    p.x_hat[9][3] = -3.01;
    assert_eq!(
        p.validate(&bounded(), None),
        Err(PolicyRejected::OperatingPointOutOfRange { index: 3, step: 9 })
    );
    // On the bound is inside.
    let mut p = valid();
    p.x_hat[9][3] = -3.0;
    assert_eq!(p.validate(&bounded(), None), Ok(()));
}

#[test]
fn rejects_a_mean_command_beyond_the_command_limit() {
    let mut p = valid();
    // Joint 1's limit is 2: k + û = 1.5 + 0.6 is beyond it, though far below max_feedforward.
    p.feedforward[4][1] = 1.5;
    p.u_hat[4][1] = 0.6;
    assert_eq!(p.validate(&limits(), None), Ok(()));
    assert_eq!(
        p.validate(&bounded(), None),
        Err(PolicyRejected::MeanCommandAboveLimit { joint: 1, step: 4 })
    );
    let mut p = valid();
    p.feedforward[4][1] = -2.0;
    assert_eq!(
        p.validate(&bounded(), None),
        Ok(()),
        "on the limit is inside"
    );
}

#[test]
fn rejects_policy_id_that_goes_backwards() {
    let p = valid();
    assert_eq!(
        p.validate(&limits(), Some(7)),
        Err(PolicyRejected::IdNotIncreasing { last: 7, got: 7 })
    );
    assert_eq!(
        p.validate(&limits(), Some(9)),
        Err(PolicyRejected::IdNotIncreasing { last: 9, got: 7 })
    );
}

#[test]
fn rejection_survives_the_wire() {
    let all = [
        PolicyRejected::Untrusted,
        PolicyRejected::DimensionMismatch {
            which: WhichDim::Du,
            expected: 6,
            got: 7,
        },
        PolicyRejected::DimensionMismatch {
            which: WhichDim::Dx,
            expected: 12,
            got: 3,
        },
        PolicyRejected::HorizonOutOfRange { got: 1001 },
        PolicyRejected::HorizonMismatch {
            expected: 100,
            got: 99,
        },
        PolicyRejected::TimeStepMismatch {
            expected_ns: 10,
            got_ns: 20,
        },
        PolicyRejected::NonFinite {
            field: PolicyField::NoiseChol,
            step: 42,
        },
        PolicyRejected::NoiseFactorNotLowerTriangular { step: 1 },
        PolicyRejected::NoiseFactorDiagonalNotPositive { step: 2 },
        PolicyRejected::GainAboveBound {
            field: PolicyField::Feedforward,
            step: 3,
        },
        PolicyRejected::IdNotIncreasing {
            last: 1 << 40,
            got: 5,
        },
        PolicyRejected::OperatingPointOutOfRange {
            index: 17,
            step: 999,
        },
        PolicyRejected::MeanCommandAboveLimit { joint: 5, step: 3 },
        PolicyRejected::NoiseAboveBound { row: 4, step: 77 },
    ];
    for r in all {
        let (c, a, b) = r.to_wire();
        assert_eq!(PolicyRejected::from_wire(c, a, b), Some(r));
        assert!(!r.to_string().is_empty());
        // Through the status message, as the learner reads it.
        let mut s = StatusMsg::new_boxed();
        (s.last_reject_code, s.last_reject_a, s.last_reject_b) = (c, a, b);
        assert_eq!(s.last_reject(), Some(r));
    }
    assert_eq!(PolicyRejected::from_wire(0, 0, 0), None);
    assert_eq!(PolicyRejected::from_wire(99, 0, 0), None);
}

#[test]
#[allow(clippy::needless_range_loop)]
fn control_law_matches_the_formula() {
    let mut p = valid();
    p.x_hat[2] = [0.0; 32];
    p.x_hat[2][0] = 1.0;
    p.u_hat[2][1] = 2.0;
    p.set_noise_chol(2, 1, 0, 0.25);
    let x = [2.0, -1.0, 0.5, 3.0];
    let eps = [1.0, -2.0];
    let mut u = [0.0; 2];
    p.control(2, &x, &eps, &mut u);
    for i in 0..2 {
        let mut want = p.feedforward[2][i] + p.u_hat[2][i];
        for (j, xj) in x.iter().enumerate() {
            want += p.feedback_at(2, i, j) * (xj - p.x_hat[2][j]);
        }
        for (j, ej) in eps.iter().enumerate() {
            want += p.noise_chol_at(2, i, j) * ej;
        }
        assert!((u[i] - want).abs() < 1e-12, "u[{i}] = {} want {want}", u[i]);
    }
}

#[test]
fn control_law_never_panics_on_short_slices_or_late_steps() {
    let p = valid();
    let mut u = [0.0; 1];
    p.control(10_000, &[1.0], &[], &mut u);
    p.control(0, &[], &[], &mut []);
}

/// `valid()` as a plan for episode 3 from step 2.
fn plan(id: u64) -> Box<PolicyMsg> {
    let mut p = valid();
    p.policy_id = id;
    p.episode_id = 3;
    p.start_step = 2;
    p
}

#[test]
fn refuses_a_plan_with_id_0_which_stands_for_the_policy() {
    assert_eq!(plan(1).validate_plan(&limits(), None, (3, 2)), Ok(()));
    assert_eq!(
        plan(0).validate_plan(&limits(), None, (3, 2)),
        Err(PolicyRejected::IdNotIncreasing { last: 0, got: 0 })
    );
    assert_eq!(
        plan(0).validate_plan(&limits(), Some(4), (3, 2)),
        Err(PolicyRejected::IdNotIncreasing { last: 4, got: 0 })
    );
}
