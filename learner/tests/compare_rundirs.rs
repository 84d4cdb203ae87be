//! `learner::compare` on pairs of run directories written with the run directory's and the
//! dataset's own writers, alike but for one value: the comparison names exactly that value, says
//! "identical" when only measured times differ, and reports the earliest of
//! two differences in the order the run made them. And `learner replay` refuses, with exit 2 and
//! before it runs anything, a directory it cannot replay exactly.

use std::path::Path;

use learner::compare::{Counts, Outcome, Place, compare_run_dirs};
use learner::dataset::Dataset;
use learner::rundir::{Checkpoint, ConditionState, RunDir, Summary};
use shared_types::{EpisodeEnd, EpisodeRecord, PolicyMsg, Zeroed};

const ITERATIONS: usize = 2;
const EPISODES: usize = 3;
const T: usize = 10;
const DX: usize = 7;
const DU: usize = 2;

/// The one change the second directory of a pair gets.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Tweak {
    None,
    /// `x[i]` of an episode's step, nudged by one unit in the last place.
    EpisodeX {
        episode: usize,
        step: usize,
        i: usize,
    },
    /// The stamp of an episode's step.
    EpisodeStamp {
        episode: usize,
        step: usize,
    },
    /// `u[0]` of an episode's step: `0.0` becomes `-0.0`.
    EpisodeNegativeZero {
        episode: usize,
        step: usize,
    },
    /// One episode fewer at the end.
    LastEpisodeMissing,
    /// `K[1,4]` of a policy's step.
    PolicyGain {
        iteration: usize,
        step: usize,
    },
    /// The policies' trust token.
    PolicyToken,
    /// A policy file left out.
    PolicyMissing {
        iteration: usize,
    },
    /// `kl` of a metrics line.
    MetricsKl {
        line: usize,
    },
    /// The measured times of every metrics line (of before `timings.jsonl`: not compared).
    MetricsTimes,
    /// `eta` of the checkpoint's condition.
    CheckpointEta,
    /// `mean_cost_last` of the summary.
    SummaryCost,
    /// The summary's measured times (not compared).
    SummaryTimes,
}

fn next_up(v: f64) -> f64 {
    f64::from_bits(v.to_bits() + 1)
}

fn policy(iteration: usize, token: u64, tweak: Tweak) -> Box<PolicyMsg> {
    let mut p = PolicyMsg::new_boxed();
    p.token = token;
    p.policy_id = 1 + iteration as u64;
    p.horizon = T as u32;
    p.dx = DX as u32;
    p.du = DU as u32;
    p.dt = 0.05;
    for t in 0..T {
        for r in 0..DU {
            for c in 0..DX {
                p.feedback[t][r + c * DU] = 0.1 * r as f64 - 0.01 * c as f64 + iteration as f64;
            }
            p.noise_chol[t][r + r * DU] = 0.5;
            p.feedforward[t][r] = t as f64 / 7.0;
            p.u_hat[t][r] = 0.3;
        }
        p.x_hat[t][..DX].fill(1.0 / 3.0);
    }
    if let Tweak::PolicyGain { iteration: i, step } = tweak
        && i == iteration
    {
        let v = &mut p.feedback[step][1 + 4 * DU];
        *v = next_up(*v);
    }
    p
}

/// A run directory like one of `learner demo --iterations 2` (one condition), with `tweak`.
fn synthetic_run(dir: &Path, tweak: Tweak) {
    let rd = RunDir::create(dir).unwrap();
    let token = if tweak == Tweak::PolicyToken { 99 } else { 7 };
    for it in 0..=ITERATIONS {
        if tweak == (Tweak::PolicyMissing { iteration: it }) {
            continue;
        }
        rd.write_policy(&RunDir::policy_name(it, 0), &policy(it, token, tweak))
            .unwrap();
    }
    let (mut ds, _) = Dataset::open(&rd.path("episodes.dat")).unwrap();
    let mut n = 0;
    let mut metrics = String::new();
    for it in 0..ITERATIONS {
        for e in 0..EPISODES {
            if tweak == Tweak::LastEpisodeMissing && n + 1 == ITERATIONS * EPISODES {
                continue;
            }
            let mut r = EpisodeRecord::new_boxed();
            r.episode_id = 1 + n as u64;
            r.request_id = 1 + it as u64;
            r.policy_id = 1 + it as u64;
            r.noise_seed = 1000 + n as u64;
            r.horizon = T as u32;
            r.steps = T as u32;
            r.dx = DX as u32;
            r.du = DU as u32;
            r.end = EpisodeEnd::Complete as u32;
            for t in 0..T {
                for j in 0..DX {
                    r.x[t][j] = (t * DX + j) as f64 / 9.0 + e as f64;
                }
                r.u[t][1] = -(t as f64) / 3.0;
                r.eps[t][..DU].fill(0.25 * e as f64 - 0.1);
                r.stamp_ns[t] = (t as u64) * 50_000_000;
            }
            match tweak {
                Tweak::EpisodeX { episode, step, i } if episode == n => {
                    r.x[step][i] = next_up(r.x[step][i]);
                }
                Tweak::EpisodeStamp { episode, step } if episode == n => r.stamp_ns[step] += 1,
                Tweak::EpisodeNegativeZero { episode, step } if episode == n => {
                    r.u[step][0] = -0.0;
                }
                _ => {}
            }
            ds.append(&r).unwrap();
            n += 1;
        }
        // Written as text: the keys of a line as `RunDir::append_metrics` writes them, and the
        // measured times that lines of before `timings.jsonl` carried.
        let mut m = serde_json::json!({
            "iteration": it,
            "condition": 0,
            "mean_cost": 100.0 / (it + 1) as f64,
            "final_ee_distance": 0.1,
            "final_joint_error": null,
            "kl": 0.2,
            "eta": 1.5,
            "step_mult": 1.0,
            "episodes_used": EPISODES,
            "episodes_dropped": 0,
            "expected_cost": 90.0,
            "fit_ms": 1.0,
            "update_ms": 2.0,
            "wall_s": 3.0,
        });
        match tweak {
            Tweak::MetricsKl { line } if line == it + 1 => m["kl"] = 0.21.into(),
            Tweak::MetricsTimes => {
                m["fit_ms"] = 1.5.into();
                m["update_ms"] = 2.5.into();
                m["wall_s"] = 3.5.into();
            }
            _ => {}
        }
        metrics.push_str(&format!("{m}\n"));
    }
    std::fs::write(rd.path("metrics.jsonl"), metrics).unwrap();
    rd.write_checkpoint(&Checkpoint {
        next_iteration: ITERATIONS,
        next_policy_id: 1 + ITERATIONS as u64 + 1,
        next_request_id: 1 + ITERATIONS as u64,
        episodes_used: (1..=(ITERATIONS * EPISODES) as u64)
            .map(|e| [1, e])
            .collect(),
        conditions: vec![ConditionState {
            step_mult: 1.0,
            eta: if tweak == Tweak::CheckpointEta {
                next_up(2.0)
            } else {
                2.0
            },
            policy_file: RunDir::policy_name(ITERATIONS, 0),
            controller: None,
            step_estimates: None,
            prior: None,
        }],
    })
    .unwrap();
    let measured = tweak == Tweak::SummaryTimes;
    rd.write_summary(&Summary {
        iterations: ITERATIONS,
        mean_cost_first: 100.0,
        mean_cost_last: if tweak == Tweak::SummaryCost {
            50.000001
        } else {
            50.0
        },
        final_ee_distance: 0.1,
        final_joint_error: f64::NAN,
        expected_cost_last: 90.0,
        noise_free_cost_last: 49.0,
        noise_free_final_ee_distance: 0.09,
        noise_free_final_joint_error: f64::NAN,
        known_model_optimal_cost: Some(40.0),
        known_model_optimal_final_ee_distance: None,
        known_model_optimal_final_joint_error: None,
        torque_limit_violations: 0,
        plant_commands_clamped: 0,
        untrusted_records_dropped: 0,
        untrusted_statuses_dropped: 0,
        policy_ids_retaken: 0,
        request_ids_retaken: 0,
        wall_s_per_iteration: if measured { 7.0 } else { 6.0 },
        learner_ms_per_iteration: if measured { 31.0 } else { 30.0 },
        algorithm: "gps".into(),
        stopped_at_iteration: None,
        episodes_total: 0,
        transitions_used: 0,
        mpc_noise_free_cost: None,
        mpc_noise_free_final_ee_distance: None,
        disturbance: None,
        disturbed_final_ee_distance: None,
        disturbed_mpc_final_ee_distance: None,
        disturbed_cost: None,
        disturbed_mpc_cost: None,
        mpc_plan_latency_ms_median: None,
        mpc_plan_latency_ms_p99: None,
    })
    .unwrap();
    // Files of the machine, not the run: never compared.
    let stamp = if measured { "2" } else { "1" };
    std::fs::write(rd.path("timings.jsonl"), stamp).unwrap();
    std::fs::write(rd.path("controller-rt.log"), stamp).unwrap();
}

/// The comparison of an untouched run with one tweaked by `tweak`.
fn compare(tweak: Tweak) -> Outcome {
    let a = tempfile::Builder::new()
        .prefix("armlearn_cmp_a_")
        .tempdir()
        .unwrap();
    let b = tempfile::Builder::new()
        .prefix("armlearn_cmp_b_")
        .tempdir()
        .unwrap();
    synthetic_run(a.path(), Tweak::None);
    synthetic_run(b.path(), tweak);
    compare_run_dirs(a.path(), b.path()).unwrap()
}

fn message(tweak: Tweak) -> String {
    match compare(tweak) {
        Outcome::Differs(d) => d.to_string(),
        Outcome::Identical(c) => panic!("{tweak:?}: reported identical ({c})"),
    }
}

#[test]
fn two_copies_of_one_run_are_identical() {
    let o = compare(Tweak::None);
    assert_eq!(
        o,
        Outcome::Identical(Counts {
            episodes: ITERATIONS * EPISODES,
            policies: ITERATIONS + 1,
            metric_lines: ITERATIONS,
        })
    );
    assert_eq!(
        o.to_string(),
        "identical: 6 episodes, 3 policies, 2 metric lines"
    );
}

#[test]
fn measured_times_are_not_compared() {
    for t in [Tweak::MetricsTimes, Tweak::SummaryTimes] {
        assert!(matches!(compare(t), Outcome::Identical(_)), "{t:?}");
    }
}

#[test]
fn the_policies_token_is_compared() {
    assert_eq!(
        message(Tweak::PolicyToken),
        "policies/it000_c0.policy: token recorded 7 replayed 99"
    );
}

#[test]
fn an_episode_value_one_ulp_off_is_named_by_iteration_episode_step_and_index() {
    let x = (4 * DX + 5) as f64 / 9.0 + 1.0;
    let msg = message(Tweak::EpisodeX {
        episode: 4,
        step: 4,
        i: 5,
    });
    assert_eq!(
        msg,
        format!(
            "episodes.dat, iteration 1, condition 0, episode 5 (request 2), step 4: x[5] \
             recorded {x:?} replayed {:?}",
            next_up(x)
        )
    );
}

#[test]
fn an_episode_stamp_and_a_negative_zero_are_differences() {
    let msg = message(Tweak::EpisodeStamp {
        episode: 0,
        step: 9,
    });
    assert_eq!(
        msg,
        "episodes.dat, iteration 0, condition 0, episode 1 (request 1), step 9: stamp_ns \
         recorded 450000000 replayed 450000001"
    );
    let msg = message(Tweak::EpisodeNegativeZero {
        episode: 2,
        step: 3,
    });
    assert_eq!(
        msg,
        "episodes.dat, iteration 0, condition 0, episode 3 (request 1), step 3: u[0] recorded \
         0.0 replayed -0.0"
    );
}

#[test]
fn a_missing_episode_is_counted() {
    assert_eq!(
        message(Tweak::LastEpisodeMissing),
        "episodes.dat: episodes recorded 6 replayed 5"
    );
}

#[test]
fn a_policy_gain_is_named_by_file_step_and_entry() {
    let k = 0.1 - 0.04 + 2.0;
    assert_eq!(
        message(Tweak::PolicyGain {
            iteration: 2,
            step: 6
        }),
        format!(
            "policies/it002_c0.policy, step 6: K[1,4] recorded {k:?} replayed {:?}",
            next_up(k)
        )
    );
}

#[test]
fn a_policy_file_missing_from_one_directory_is_a_difference() {
    assert_eq!(
        message(Tweak::PolicyMissing { iteration: 1 }),
        "policies/it001_c0.policy: file recorded present replayed missing"
    );
}

#[test]
fn a_policy_file_that_does_not_decode_is_compared_byte_by_byte() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    synthetic_run(a.path(), Tweak::None);
    synthetic_run(b.path(), Tweak::None);
    let p = b.path().join("policies").join("it001_c0.policy");
    let mut bytes = std::fs::read(&p).unwrap();
    bytes.truncate(40);
    let at = 3;
    let was = bytes[at];
    bytes[at] ^= 0x55;
    std::fs::write(&p, &bytes).unwrap();
    let Outcome::Differs(d) = compare_run_dirs(a.path(), b.path()).unwrap() else {
        panic!("identical");
    };
    assert_eq!(d.place, Place::Byte(at));
    assert_eq!(
        d.to_string(),
        format!(
            "policies/it001_c0.policy, byte 3: byte recorded {was:#04x} replayed {:#04x}",
            was ^ 0x55
        )
    );
}

#[test]
fn a_metrics_value_is_named_by_line_and_key() {
    assert_eq!(
        message(Tweak::MetricsKl { line: 2 }),
        "metrics.jsonl line 2 (iteration 1, condition 0): key kl recorded 0.2 replayed 0.21"
    );
}

#[test]
fn a_checkpoint_value_is_named_by_its_key_path() {
    assert_eq!(
        message(Tweak::CheckpointEta),
        format!(
            "checkpoint.json: key conditions[0].eta recorded 2.0 replayed {:?}",
            next_up(2.0)
        )
    );
}

#[test]
fn a_summary_value_is_named_by_its_key() {
    assert_eq!(
        message(Tweak::SummaryCost),
        "summary.json: key mean_cost_last recorded 50.0 replayed 50.000001"
    );
}

#[test]
fn of_two_differences_the_one_the_run_made_first_is_reported() {
    // An episode of iteration 0 and the policy of iteration 2 (made after it), in both orders of
    // the directories: the episode, each time.
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    synthetic_run(
        a.path(),
        Tweak::PolicyGain {
            iteration: 2,
            step: 0,
        },
    );
    synthetic_run(
        b.path(),
        Tweak::EpisodeX {
            episode: 1,
            step: 2,
            i: 0,
        },
    );
    for (x, y) in [(a.path(), b.path()), (b.path(), a.path())] {
        let Outcome::Differs(d) = compare_run_dirs(x, y).unwrap() else {
            panic!("identical");
        };
        assert_eq!(
            d.place,
            Place::Episode {
                iteration: Some(0),
                condition: 0,
                episode_id: 2,
                request_id: 1,
                step: Some(2),
            },
            "{d}"
        );
    }
    // A metrics line of iteration 0 comes before the policy of iteration 1.
    let c = tempfile::tempdir().unwrap();
    synthetic_run(c.path(), Tweak::MetricsKl { line: 1 });
    let d = tempfile::tempdir().unwrap();
    synthetic_run(
        d.path(),
        Tweak::PolicyGain {
            iteration: 1,
            step: 0,
        },
    );
    let Outcome::Differs(diff) = compare_run_dirs(c.path(), d.path()).unwrap() else {
        panic!("identical");
    };
    assert!(
        diff.to_string().starts_with("metrics.jsonl line 1"),
        "{diff}"
    );
}

#[test]
fn learner_replay_refuses_a_run_it_cannot_replay_exactly_with_exit_2() {
    let d = tempfile::tempdir().unwrap();
    synthetic_run(d.path(), Tweak::None);
    let replay = || {
        std::process::Command::new(env!("CARGO_BIN_EXE_learner"))
            .args(["replay", "--run-dir"])
            .arg(d.path())
            .output()
            .unwrap()
    };
    let out = replay();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(
            "run.json: not there: only a lockstep run (learner demo --clock sim) replays exactly"
        ),
        "{err}"
    );
    let mut info = learner::run_info::RunInfo {
        format_version: learner::run_info::RUN_INFO_VERSION,
        plant: "arm2d".into(),
        clock: "wall".into(),
        seed: 5,
        iterations: 2,
        command_delay_periods: None,
        resumed: false,
        time_scale: Some(5.0),
        kernels: "portable".into(),
        learner_version: "0.1.0".into(),
        algorithm: "gps".into(),
        disturbance: "none".into(),
        mpc_model: "learned".into(),
        no_baseline: false,
    };
    info.write(d.path()).unwrap();
    let out = replay();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("clock `wall`: only a lockstep run"), "{err}");
    info.clock = "sim".into();
    info.kernels = "sse9".into();
    info.write(d.path()).unwrap();
    let out = replay();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("kernels `sse9`: expected avx512, avx2 or portable"),
        "{err}"
    );
    let left = std::fs::read_dir(d.path())
        .unwrap()
        .filter_map(Result::ok)
        .any(|e| e.file_name().to_string_lossy().starts_with("replay-"));
    assert!(!left, "nothing is run, no replay directory made");
}
