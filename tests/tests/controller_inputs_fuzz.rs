//! Reliability scenario 8 (the controller's message checks): controller-rt's executor, with the
//! shipped arm2d configuration, fed sequences of arbitrary control requests (every field any
//! value: token, kind, ids, joint count, NaN/Inf/huge reset poses) and arbitrary plant states
//! (NaN, Inf, beyond the limits, wrong joint counts, random flags), interleaved with ticks.
//!
//! The executor must neither panic nor command anything unsafe: every command it leaves is finite
//! and within the configured `command_max` of each joint, whatever came in.

use std::sync::atomic::{AtomicU64, Ordering};

use controller_rt::{Executor, Settings, policy_exchange};
use proptest::prelude::*;
use shared_types::{ControlRequest, PlantState};

const CONFIG: &str = include_str!("../../config/arm2d.toml");

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        -4.0f64..4.0,
        Just(0.0),
    ]
}

fn request(token: u64) -> impl Strategy<Value = ControlRequest> {
    (
        (
            prop_oneof![Just(token), any::<u64>()],
            any::<u64>(),
            any::<u64>(),
            any::<u64>(),
        ),
        (
            prop_oneof![Just(1u32), Just(2), any::<u32>()],
            any::<u32>(),
            0u32..4,
            any::<u32>(),
        ),
        (prop_oneof![Just(2u32), any::<u32>()], any::<u32>()),
        proptest::array::uniform8(any_f64()),
    )
        .prop_map(
            |(
                (token, request_id, policy_id, noise_seed),
                (kind, condition, n_episodes, noisy),
                (n_joints, reserved),
                reset_q,
            )| ControlRequest {
                token,
                request_id,
                policy_id,
                noise_seed,
                kind,
                condition,
                n_episodes,
                noisy,
                n_joints,
                planned: reserved,
                reset_q,
            },
        )
}

fn state() -> impl Strategy<Value = PlantState> {
    (
        (
            any::<u64>(),
            any::<u64>(),
            prop_oneof![Just(2u32), any::<u32>()],
            any::<u32>(),
        ),
        proptest::array::uniform8(any_f64()),
        proptest::array::uniform8(any_f64()),
        proptest::array::uniform8(any_f64()),
    )
        .prop_map(
            |((seq, stamp_ns, n_joints, flags), q, qd, tau)| PlantState {
                seq,
                stamp_ns,
                n_joints,
                flags,
                q,
                qd,
                tau,
            },
        )
}

/// One input to the executor between ticks.
#[derive(Debug, Clone)]
enum Input {
    Request(ControlRequest),
    /// A plant state (arbitrary) for the next tick.
    State(PlantState),
    /// A well-formed state at rest at `q` (so requests get past the "no state" checks).
    Rest([f64; 2]),
    /// A tick without a fresh state.
    Nothing,
}

fn inputs(token: u64) -> impl Strategy<Value = Vec<Input>> {
    proptest::collection::vec(
        prop_oneof![
            request(token).prop_map(Input::Request),
            state().prop_map(Input::State),
            (-2.0f64..2.0, -2.0f64..2.0).prop_map(|(a, b)| Input::Rest([a, b])),
            Just(Input::Nothing),
        ],
        1..120,
    )
}

fn settings() -> Settings {
    Settings::from_toml_str(CONFIG, "arm2d.toml").unwrap_or_else(|e| panic!("{e}"))
}

/// Requests accepted and states that raised a safety event, over all cases (to show the inputs
/// reach past the first checks).
static ACCEPTED: AtomicU64 = AtomicU64::new(0);
static SAFETY: AtomicU64 = AtomicU64::new(0);

/// Runs one sequence through a fresh executor, checking every command.
fn run_sequence(seq: &[Input]) -> Result<(), TestCaseError> {
    let s = settings();
    let (max, period) = (s.command_max, s.period_ns);
    let (slots, _intake) = policy_exchange(s.policy_limits());
    let mut ex = Executor::new(s, slots);
    let mut now = 1_000_000_000u64;
    let mut rest = PlantState::ZERO;
    rest.n_joints = 2;
    for input in seq {
        let fresh = match input {
            Input::Request(r) => {
                ex.handle_request(r);
                None
            }
            Input::State(st) => Some(*st),
            Input::Rest(q) => {
                rest.seq += 1;
                rest.stamp_ns = now;
                rest.q[..2].copy_from_slice(q);
                Some(rest)
            }
            Input::Nothing => None,
        };
        // Several ticks per input, so holds, resets and episodes get to run.
        for k in 0..5 {
            now += period;
            ex.step(now, if k == 0 { fresh.as_ref() } else { None });
            let c = ex.command();
            for (j, (u, m)) in c.u.iter().zip(&max).take(c.joints()).enumerate() {
                prop_assert!(
                    u.is_finite() && u.abs() <= *m,
                    "joint {} commanded {} (limit {}) after {:?}",
                    j,
                    u,
                    m,
                    input
                );
            }
        }
    }
    ACCEPTED.fetch_add(ex.counters().requests_accepted, Ordering::Relaxed);
    SAFETY.fetch_add(ex.counters().safety_events(), Ordering::Relaxed);
    Ok(())
}

#[test]
fn arbitrary_requests_and_states_never_make_the_executor_panic_or_command_beyond_its_limits() {
    // The executor and its settings are large values: give the property a roomy stack (the debug
    // build of the test keeps several copies on it).
    let t = std::thread::Builder::new().stack_size(64 << 20).spawn(|| {
        let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
            cases: 48,
            ..ProptestConfig::default()
        });
        runner
            .run(&inputs(settings().policy_limits().token), |seq| {
                run_sequence(&seq)
            })
            .map_err(|e| e.to_string())
    });
    let result = t.unwrap().join().unwrap();
    assert!(result.is_ok(), "{}", result.unwrap_err());
    let (accepted, safety) = (
        ACCEPTED.load(Ordering::Relaxed),
        SAFETY.load(Ordering::Relaxed),
    );
    println!(
        "48 sequences: {accepted} requests accepted, {safety} safety events raised, no command beyond the limits"
    );
    assert!(
        accepted > 0 && safety > 0,
        "the inputs reach past the first checks"
    );
}
