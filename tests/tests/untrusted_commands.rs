//! Issue 18: every command carries the run's trust token, and `sim-plant serve` refuses commands
//! without it. While `controller-rt --config config/jaco2.toml` holds the simulated Jaco 2, a
//! stray process (`link-peer --role forge-commands`) publishes torque commands on
//! `<prefix>/command` with another token, one per plant state, with plausible sequence numbers.
//! The plant refuses every one (`rejected_untrusted` in its summary equals what the forger sent,
//! nothing else is refused), flags them on its states, logs the first, and the arm does not move
//! beyond the hold's own jitter.
//!
//! Fails if sim-plant stopped checking the token: the count would be 0 and 10 N·m on every joint
//! (clamped at the wrist's effort limits) moves the arm far beyond the hold's jitter.

use std::path::Path;
use std::time::{Duration, Instant};

use hil_tests::rig::stop_and_read_summary;
use hil_tests::{ChildGuard, run_token, workspace_bin};
use shared_types::link::{Link, Sub, unique_prefix};
use shared_types::{PlantState, StateFlags};

/// Forged commands: 3 s of plant states at 100 Hz.
const FORGED: u64 = 300;

/// The largest |q_i − q_ref_i| over the states received in `d` (and whether any carried `flag`).
fn deviation(
    states: &Sub<PlantState>,
    q_ref: &[f64; 8],
    n: usize,
    d: Duration,
    flag: u32,
) -> (f64, usize, bool) {
    let t0 = Instant::now();
    let (mut dev, mut count, mut flagged) = (0.0_f64, 0, false);
    while t0.elapsed() < d {
        let _ = states.drain(|s| {
            count += 1;
            flagged |= StateFlags(s.flags).has(flag);
            for (q, r) in s.q.iter().zip(q_ref).take(n) {
                dev = dev.max((q - r).abs());
            }
        });
        std::thread::sleep(Duration::from_millis(1));
    }
    (dev, count, flagged)
}

#[test]
fn forged_commands_without_the_run_token_are_all_refused_and_the_arm_holds_still() {
    let prefix = unique_prefix("untrusted_cmd");
    let dir = std::env::temp_dir().join(format!("armlearn_{prefix}"));
    std::fs::create_dir_all(&dir).unwrap();
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let cfg = root.join("config/jaco2.toml");
    let token = run_token(&cfg);
    let wrong = (token.parse::<u64>().unwrap() ^ 0x5a5a).to_string();
    let bin = |n: &str| workspace_bin(n).unwrap().display().to_string();

    // Our subscriber exists before the plant starts.
    let link = Link::open(&prefix, "observer").unwrap();
    let states: Sub<PlantState> = link.subscriber().unwrap();
    let plant = ChildGuard::spawn_logged(
        &bin("sim-plant"),
        &[
            "serve",
            "--plant",
            "jaco2",
            "--mode",
            "gravity_compensated_torque",
            "--prefix",
            &prefix,
            "--token",
            &token,
        ],
        &dir.join("plant.log"),
    )
    .unwrap();
    let summary = dir.join("controller.json");
    let ctrl = ChildGuard::spawn_logged(
        &bin("controller-rt"),
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--summary",
            summary.to_str().unwrap(),
        ],
        &dir.join("controller.log"),
    )
    .unwrap();

    // The controller drives the plant (its states without HOLD) for 2 s: the hold has settled.
    let t0 = Instant::now();
    let mut driven_since: Option<Instant> = None;
    let mut q_ref = [0.0; 8];
    let mut n = 0;
    let (mut got, mut flags) = (0u64, 0u32);
    while driven_since.is_none_or(|t| t.elapsed() < Duration::from_secs(2)) {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "controller-rt never took over the plant ({got} states, last flags {flags:#x}); controller log:\n{}\nplant log:\n{}",
            std::fs::read_to_string(dir.join("controller.log")).unwrap_or_default(),
            std::fs::read_to_string(dir.join("plant.log")).unwrap_or_default()
        );
        let _ = states.drain(|s| {
            got += 1;
            flags = s.flags;
            if StateFlags(s.flags).has(StateFlags::HOLD) {
                driven_since = None;
            } else if driven_since.is_none() {
                driven_since = Some(Instant::now());
            }
            q_ref = s.q;
            n = s.n_joints as usize;
        });
        std::thread::sleep(Duration::from_millis(2));
    }
    assert_eq!(n, 6);
    // The hold's own jitter over 2 s, from the pose it holds now.
    let (jitter, seen, rejected_before) = deviation(
        &states,
        &q_ref,
        n,
        Duration::from_secs(2),
        StateFlags::COMMAND_REJECTED | StateFlags::HOLD,
    );
    assert!(seen > 100, "{seen} states in 2 s");
    assert!(
        !rejected_before,
        "no command refused, no hold before the forger"
    );

    let mut forger = ChildGuard::spawn_logged(
        env!("CARGO_BIN_EXE_link-peer"),
        &[
            "--prefix",
            &prefix,
            "--role",
            "forge-commands",
            "--token",
            &wrong,
            "--count",
            &FORGED.to_string(),
            "--u0",
            "10",
        ],
        &dir.join("forger.log"),
    )
    .unwrap();
    let (moved, seen, flagged) = deviation(
        &states,
        &q_ref,
        n,
        Duration::from_secs(4),
        StateFlags::COMMAND_REJECTED,
    );
    let (status, out) = forger.wait_timeout(Duration::from_secs(60)).unwrap();
    let forger_log = std::fs::read_to_string(dir.join("forger.log")).unwrap_or_default();
    assert!(status.success(), "forger: {out} {forger_log}");
    let sent: serde_json::Value = serde_json::from_str(out.lines().last().unwrap_or("{}")).unwrap();
    assert_eq!(sent["commands"].as_u64(), Some(FORGED), "{out}");
    // After the forger: the controller still holds the pose.
    let (after, _, held) = deviation(
        &states,
        &q_ref,
        n,
        Duration::from_millis(500),
        StateFlags::HOLD,
    );

    drop(ctrl); // SIGKILL: the plant's watchdog holds
    let ps = stop_and_read_summary(plant, "sim-plant");
    let plant_log = std::fs::read_to_string(dir.join("plant.log")).unwrap_or_default();
    println!(
        "forged {FORGED} commands: rejected_untrusted {}, states during forging {seen}; \
         hold jitter {jitter:.2e} rad, largest deviation while forged {moved:.2e} rad, after {after:.2e} rad",
        ps["rejected_untrusted"]
    );
    assert_eq!(
        ps["rejected_untrusted"].as_u64(),
        Some(FORGED),
        "every forged command refused as untrusted: {ps}"
    );
    assert_eq!(
        ps["commands_rejected"].as_u64(),
        Some(FORGED),
        "nothing else refused: {ps}"
    );
    assert!(ps["commands_applied"].as_u64().unwrap_or(0) > 500, "{ps}");
    assert!(flagged, "the refusals flag COMMAND_REJECTED on the states");
    assert!(!held, "the forger did not make the plant hold");
    // Simulated, noise-free sensors: the hold's jitter is the controller's own; a forged 10 N·m
    // would move the wrist by radians.
    let bound = (3.0 * jitter).max(1e-3);
    assert!(
        moved <= bound && after <= bound,
        "the arm moved {moved:.3e} rad while forged commands came (after: {after:.3e}); the hold's jitter is {jitter:.3e}"
    );
    // The first refusal is logged with its token and seq, the rest only counted.
    let warned = plant_log
        .lines()
        .filter(|l| l.contains("without this run's trust token"))
        .count();
    assert_eq!(warned, 1, "{plant_log}");
    assert!(
        plant_log.contains(&format!("token {wrong}, seq ")),
        "{plant_log}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
