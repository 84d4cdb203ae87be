//! The shipped configurations' policy limits (issue 21, item 1): policies the learner actually
//! learned pass them (stored in `tests/data/`: the last policy of `learner demo` for each plant,
//! seed 0), and a huge noise factor, a huge operating point, or a mean command beyond the torque
//! limits derived from the same configuration is refused.

use std::path::Path;

use controller_rt::config::Settings;
use shared_types::encode::decode_policy;
use shared_types::{PolicyMsg, PolicyRejected, Zeroed};

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn settings(plant: &str) -> Settings {
    Settings::load(&root().join("config").join(format!("{plant}.toml"))).expect("shipped config")
}

/// A learned policy, with the shipped configuration's token (the demo picks a fresh one).
fn learned(plant: &str, s: &Settings) -> Box<PolicyMsg> {
    let path = root().join(format!("controller-rt/tests/data/{plant}_learned.policy"));
    let bytes = std::fs::read(&path).expect("fixture");
    let mut p = PolicyMsg::new_boxed();
    decode_policy(&bytes, &mut p).expect("a policy file");
    p.token = s.token;
    p
}

#[test]
fn learned_policies_of_every_shipped_plant_are_accepted() {
    for plant in ["jaco2", "arm2d", "pointmass"] {
        let s = settings(plant);
        let p = learned(plant, &s);
        assert_eq!(p.validate(&s.policy_limits(), None), Ok(()), "{plant}");
    }
}

#[test]
fn jaco2_limits_refuse_huge_noise_operating_points_and_mean_commands() {
    let s = settings("jaco2");
    let limits = s.policy_limits();
    assert_eq!(
        s.max_noise, 5.0,
        "default: a quarter of the smallest command_max (20 N·m)"
    );

    // L = 1e6·I.
    let mut p = learned("jaco2", &s);
    for t in 0..p.steps() {
        for i in 0..6 {
            for j in 0..=i {
                p.set_noise_chol(t, i, j, if i == j { 1e6 } else { 0.0 });
            }
        }
    }
    assert_eq!(
        p.validate(&limits, None),
        Err(PolicyRejected::NoiseAboveBound { row: 0, step: 0 })
    );

    // x̂ = 1e300 on any component: a joint angle, a velocity, an end-effector coordinate.
    for index in [0, 1, 7, 14, 17] {
        let mut p = learned("jaco2", &s);
        p.x_hat[3][index] = 1e300;
        assert_eq!(
            p.validate(&limits, None),
            Err(PolicyRejected::OperatingPointOutOfRange {
                index: index as u32,
                step: 3
            }),
            "x_hat[{index}]"
        );
    }
    // Joint 2 (limits 0.82..5.46 rad) just beyond its margin of a tenth of the range.
    let mut p = learned("jaco2", &s);
    p.x_hat[0][1] = 5.46288055874225 + 0.47;
    assert_eq!(
        p.validate(&limits, None),
        Err(PolicyRejected::OperatingPointOutOfRange { index: 1, step: 0 })
    );

    // k + û of the wrist (20 N·m) at 25 N·m: below max_feedforward (80), above 1.1 × the limit.
    let mut p = learned("jaco2", &s);
    p.feedforward[50][5] = 20.0;
    p.u_hat[50][5] = 5.0;
    assert_eq!(
        p.validate(&limits, None),
        Err(PolicyRejected::MeanCommandAboveLimit { joint: 5, step: 50 })
    );
}
