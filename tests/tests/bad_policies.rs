//! Reliability, scenarios 4 and 5: bad policies published over the real link to a running
//! controller-rt (with sim-plant serve as its plant) — NaN and Inf gains, wrong dimensions, wrong
//! horizon, a noise factor that is not a Cholesky factor, gains above the bound, a huge noise
//! factor, an operating point x̂ outside the state range, a mean command k + û beyond the torque
//! limit, an id that goes backwards, and a policy from a publisher without the run's token — are each rejected with
//! their reason on the status service, and the running policy stays.

use std::time::{Duration, Instant};

use hil_tests::{ChildGuard, workspace_bin};
use shared_types::link::{Link, unique_prefix};
use shared_types::{
    PolicyField, PolicyHeader, PolicyMsg, PolicyRejected, StatusMsg, WhichDim, Zeroed,
};

const TOKEN: u64 = 5150;

fn good(p: &mut PolicyMsg, id: u64) {
    p.reset(PolicyHeader {
        token: TOKEN,
        policy_id: id,
        condition: 0,
        horizon: 100,
        dx: 7,
        du: 2,
        dt: 0.05,
    });
    for t in 0..100 {
        for i in 0..2 {
            p.set_noise_chol(t, i, i, 0.1);
        }
    }
}

struct Watch {
    sub: shared_types::link::Sub<StatusMsg>,
    last: Option<StatusMsg>,
}

impl Watch {
    fn until(&mut self, what: &str, f: impl Fn(&StatusMsg) -> bool) -> StatusMsg {
        let t0 = Instant::now();
        loop {
            let mut last = self.last;
            let _ = self.sub.drain(|s| last = Some(*s));
            self.last = last;
            if let Some(s) = self.last
                && f(&s)
            {
                return s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "timed out waiting for {what}; last {:?}",
                self.last
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

#[test]
fn every_bad_policy_is_rejected_with_its_reason_and_the_running_one_stays() {
    let prefix = unique_prefix("badpol");
    let dir = std::env::temp_dir();
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/arm2d.toml"))
            .unwrap();
    let cfg = dir.join(format!("{prefix}.toml"));
    std::fs::write(
        &cfg,
        text.replace("token = 4242", &format!("token = {TOKEN}")),
    )
    .unwrap();
    let _plant = ChildGuard::spawn(
        &workspace_bin("sim-plant").unwrap().display().to_string(),
        &[
            "serve",
            "--plant",
            "arm2d",
            "--prefix",
            &prefix,
            "--token",
            &TOKEN.to_string(),
        ],
    )
    .unwrap();
    let _ctrl = ChildGuard::spawn(
        &workspace_bin("controller-rt")
            .unwrap()
            .display()
            .to_string(),
        &["--config", cfg.to_str().unwrap(), "--prefix", &prefix],
    )
    .unwrap();
    let link = Link::open(&prefix, "tester").unwrap();
    let policies = link.publisher::<PolicyMsg>().unwrap();
    let mut w = Watch {
        sub: link.subscriber().unwrap(),
        last: None,
    };
    w.until("a heartbeat", |_| true);
    let t0 = Instant::now();
    while policies.subscribers() == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "controller-rt never subscribed to policies"
        );
        std::thread::sleep(Duration::from_millis(5));
    }

    let mut p = PolicyMsg::new_boxed();
    good(&mut p, 10);
    policies.send(&p).unwrap();
    let s = w.until("policy 10 accepted", |s| s.policies_accepted >= 1);
    let accepted = s.policies_accepted;

    type Spoil = fn(&mut PolicyMsg);
    let cases: Vec<(&str, Spoil, PolicyRejected)> = vec![
        (
            "NaN gain",
            |p| p.set_feedback(3, 1, 2, f64::NAN),
            PolicyRejected::NonFinite {
                field: PolicyField::Feedback,
                step: 3,
            },
        ),
        (
            "Inf feedforward",
            |p| p.feedforward[7][0] = f64::INFINITY,
            PolicyRejected::NonFinite {
                field: PolicyField::Feedforward,
                step: 7,
            },
        ),
        (
            "wrong dX",
            |p| p.dx = 6,
            PolicyRejected::DimensionMismatch {
                which: WhichDim::Dx,
                expected: 7,
                got: 6,
            },
        ),
        (
            "wrong horizon",
            |p| p.horizon = 50,
            PolicyRejected::HorizonMismatch {
                expected: 100,
                got: 50,
            },
        ),
        (
            "noise factor above the diagonal",
            |p| p.set_noise_chol(4, 0, 1, 0.2),
            PolicyRejected::NoiseFactorNotLowerTriangular { step: 4 },
        ),
        (
            "noise factor with a zero diagonal",
            |p| p.set_noise_chol(5, 1, 1, 0.0),
            PolicyRejected::NoiseFactorDiagonalNotPositive { step: 5 },
        ),
        (
            "gain above the bound",
            |p| p.set_feedback(9, 0, 0, 1e6),
            PolicyRejected::GainAboveBound {
                field: PolicyField::Feedback,
                step: 9,
            },
        ),
        (
            "noise factor 1e6·I",
            |p| {
                for t in 0..100 {
                    p.set_noise_chol(t, 0, 0, 1e6);
                    p.set_noise_chol(t, 1, 1, 1e6);
                }
            },
            PolicyRejected::NoiseAboveBound { row: 0, step: 0 },
        ),
        (
            "operating point x_hat = 1e300",
            |p| p.x_hat[7][2] = 1e300,
            PolicyRejected::OperatingPointOutOfRange { index: 2, step: 7 },
        ),
        (
            "mean command k + u_hat beyond the torque limit",
            |p| {
                p.feedforward[3][1] = 6.0;
                p.u_hat[3][1] = 6.0;
            },
            PolicyRejected::MeanCommandAboveLimit { joint: 1, step: 3 },
        ),
        (
            "untrusted publisher",
            |p| p.token = 1,
            PolicyRejected::Untrusted,
        ),
    ];
    let mut rejected = s.policies_rejected;
    let tried = cases.len() + 1;
    for (id, (what, spoil, want)) in (11u64..).zip(cases) {
        good(&mut p, id);
        spoil(&mut p);
        policies.send(&p).unwrap();
        let s = w.until(what, |s| s.policies_rejected > rejected);
        rejected = s.policies_rejected;
        assert_eq!(s.last_reject_policy_id, id, "{what}");
        assert_eq!(s.last_reject(), Some(want), "{what}: {:?}", s.last_reject());
        assert_eq!(
            s.policies_accepted, accepted,
            "{what}: nothing else was accepted"
        );
        println!("{what}: rejected as {}", s.last_reject().unwrap());
    }
    // An id that goes backwards (below the accepted 10).
    good(&mut p, 3);
    policies.send(&p).unwrap();
    let s = w.until("id going backwards", |s| s.policies_rejected > rejected);
    assert_eq!(
        s.last_reject(),
        Some(PolicyRejected::IdNotIncreasing { last: 10, got: 3 })
    );
    assert_eq!(s.policies_accepted, accepted);
    println!("{tried} bad policies tried, {tried} rejected, 0 accepted");
    println!(
        "FIGURES scenario=4,5 bad_inputs_tried={tried} (1 from an untrusted publisher) rejected={tried} \
         accepted=0 running_policy_changed=0"
    );
    let _ = std::fs::remove_file(&cfg);
}
