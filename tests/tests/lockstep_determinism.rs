//! Simulated time is bit-reproducible: two lockstep runs of one seed (`learner demo --clock sim
//! --iterations 2 --seed 5`, three OS processes each) store the same bits, and `learner replay`
//! of one of them says so — for every scenario, one test each.
//!
//! So that "identical" cannot come from a comparison that sees nothing: the runs hold episodes,
//! policies and metrics; a run of another seed differs, first at the token (derived from the
//! seed) of its first policy; and one flipped bit of a recorded episode is named by its episode,
//! step and field.

use std::path::{Path, PathBuf};
use std::time::Duration;

use hil_tests::{ChildGuard, workspace_bin};
use learner::cli::demo::sim_token;
use learner::compare::{Outcome, Place, compare_run_dirs};

/// Generous: a lockstep run goes as fast as the CPU allows, on a machine the tests share.
const RUN_TIMEOUT: Duration = Duration::from_secs(900);
const SEED: u64 = 5;

/// Runs `learner ARGS` and returns its stdout; panics unless it exits with `code`.
fn learner(args: &[&str], code: i32, what: &str) -> String {
    let exe = workspace_bin("learner").unwrap();
    let mut p = ChildGuard::spawn(&exe.display().to_string(), args).unwrap();
    let (status, out) = p
        .wait_timeout(RUN_TIMEOUT)
        .unwrap_or_else(|e| panic!("{what}: {e}"));
    assert_eq!(
        status.code(),
        Some(code),
        "{what}: {status:?}; stdout {out}"
    );
    out
}

/// A lockstep demo run of `plant` with `seed` into `dir`.
fn demo(plant: &str, seed: u64, dir: &Path) {
    let (seed, d) = (seed.to_string(), dir.display().to_string());
    let args = [
        "demo",
        "--plant",
        plant,
        "--clock",
        "sim",
        "--iterations",
        "2",
        "--seed",
        &seed,
        "--run-dir",
        &d,
    ];
    learner(
        &args,
        0,
        &format!("learner demo --plant {plant} --seed {seed}"),
    );
}

/// The first difference; panics if there is none.
fn differs(a: &Path, b: &Path) -> learner::compare::Difference {
    match compare_run_dirs(a, b).unwrap() {
        Outcome::Differs(d) => *d,
        Outcome::Identical(c) => panic!("{} and {} are identical ({c})", a.display(), b.display()),
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

fn lockstep_runs_of_one_seed_are_identical(plant: &str) {
    let base: PathBuf =
        std::env::temp_dir().join(format!("armlearn_lockstep_{plant}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let (d1, d2) = (base.join("run1"), base.join("run2"));
    demo(plant, SEED, &d1);
    demo(plant, SEED, &d2);

    let counts = match compare_run_dirs(&d1, &d2).unwrap() {
        Outcome::Identical(c) => c,
        Outcome::Differs(d) => panic!("{plant}: two lockstep runs of seed {SEED} differ: {d}"),
    };
    assert!(
        counts.episodes >= 2 && counts.policies >= 3 && counts.metric_lines >= 2,
        "{plant}: the runs hold what two iterations make: {counts}"
    );
    println!("{plant}: two runs of seed {SEED}: identical: {counts}");

    // `learner replay` of the first: identical, and its directory removed.
    let d = d1.display().to_string();
    let out = learner(&["replay", "--run-dir", &d], 0, "learner replay");
    assert!(
        out.lines()
            .any(|l| l == format!("replay identical: {counts}")),
        "{plant}: {out}"
    );
    let left: Vec<_> = std::fs::read_dir(&d1)
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().starts_with("replay-"))
        .collect();
    assert!(
        left.is_empty(),
        "{plant}: the replay's directory is removed"
    );

    // Another seed: the first thing it changes is the run's trust token (a lockstep demo
    // derives it from the seed), in the first policy the run stores.
    let d3 = base.join("seed6");
    demo(plant, SEED + 1, &d3);
    let diff = differs(&d1, &d3);
    assert!(
        diff.file == "policies/it000_c0.policy"
            && diff.place == (Place::Policy { step: None })
            && diff.what == "token"
            && diff.recorded == sim_token(SEED).to_string()
            && diff.replayed == sim_token(SEED + 1).to_string(),
        "{plant}: seed {} against {SEED}: {diff}",
        SEED + 1
    );
    let episodes = |d: &Path| std::fs::read(d.join("episodes.dat")).unwrap();
    assert_ne!(
        episodes(&d1),
        episodes(&d3),
        "{plant}: another seed, other episodes"
    );
    println!("{plant}: seed {} against {SEED}: {diff}", SEED + 1);

    // One flipped bit in a copy of the recorded run: the low bit of the last episode's last
    // stamp (a varint; the frame ends with the 2-byte plan-id trailer of an episode of its
    // policy alone, `plans_applied` 0 and no ids) is named by its episode, step and field.
    let d4 = base.join("flipped");
    copy_dir(&d1, &d4);
    let path = d4.join("episodes.dat");
    let mut bytes = std::fs::read(&path).unwrap();
    let at = bytes.len() - 3;
    assert_eq!(
        bytes[at + 1..],
        [0, 0],
        "{plant}: the last frame's plan-id trailer"
    );
    bytes[at] ^= 1;
    std::fs::write(&path, &bytes).unwrap();
    let (episodes, _) = learner::dataset::Dataset::read(&d1.join("episodes.dat")).unwrap();
    let last = episodes.last().unwrap();
    let diff = differs(&d1, &d4);
    let step = last.x.len() - 1;
    assert!(
        matches!(
            diff.place,
            Place::Episode { condition, episode_id, request_id, step: Some(t), .. }
                if condition == last.condition
                    && episode_id == last.episode_id
                    && request_id == last.request_id
                    && t == step
        ) && diff.what == "stamp_ns",
        "{plant}: expected episode {} step {step} stamp_ns: {diff}",
        last.episode_id
    );
    println!("{plant}: one flipped bit: {diff}");

    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn arm2d_lockstep_runs_of_one_seed_are_identical_and_replay_identically() {
    lockstep_runs_of_one_seed_are_identical("arm2d");
}

#[test]
fn pointmass_lockstep_runs_of_one_seed_are_identical_and_replay_identically() {
    lockstep_runs_of_one_seed_are_identical("pointmass");
}

#[test]
fn jaco2_lockstep_runs_of_one_seed_are_identical_and_replay_identically() {
    lockstep_runs_of_one_seed_are_identical("jaco2");
}
