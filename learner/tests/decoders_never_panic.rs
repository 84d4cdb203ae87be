//! Reliability scenario 8 (the learner's decoders): random and mutated bytes fed to the readers
//! of outside data — JSON problem files (`learner solve` / `learner fit`) and the episode dataset
//! — give errors, never panics, and what they accept is consistent. (The run configuration is
//! fuzzed with the other TOML files in tests/tests/config_fuzz.rs.)

use std::path::PathBuf;

use learner::cli::{fit, solve};
use learner::dataset::Dataset;
use learner::json_io::JsonProblem;
use proptest::prelude::*;
use serde_json::{Map, Value, json};
use shared_types::{EpisodeEnd, EpisodeRecord, Zeroed};

const FIXTURE: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/data/fixtures/gps_box2d_arm_lqr.json"
));

fn fixture() -> Map<String, Value> {
    serde_json::from_str(FIXTURE).unwrap()
}

/// A JSON value of an unexpected kind or shape for any key.
fn weird_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        Just(json!("text")),
        Just(json!(true)),
        Just(json!([])),
        Just(json!([[]])),
        Just(json!({})),
        any::<f64>().prop_map(|x| json!(x)),
        prop_oneof![
            Just(-1.0),
            Just(0.0),
            Just(1e300),
            Just(-1e300),
            Just(1e-300)
        ]
        .prop_map(|x| json!(x)),
        proptest::collection::vec(-1e3f64..1e3, 0..9).prop_map(|v| json!(v)),
        proptest::collection::vec(proptest::collection::vec(-1e3f64..1e3, 0..4), 0..4)
            .prop_map(|v| json!(v)),
    ]
}

/// Replaces part of an array value: one row dropped, or one number replaced.
fn mutate_inside(v: &mut Value, pick: usize, with: &Value) {
    match v {
        Value::Array(a) if !a.is_empty() => {
            let i = pick % a.len();
            if pick.is_multiple_of(3) {
                a.remove(i);
            } else {
                mutate_inside(&mut a[i], pick / 7, with);
            }
        }
        other => *other = with.clone(),
    }
}

fn record(id: u64, steps: u32) -> Box<EpisodeRecord> {
    let mut r = EpisodeRecord::new_boxed();
    r.episode_id = id;
    r.request_id = 1;
    r.policy_id = 1;
    r.horizon = steps;
    r.steps = steps;
    r.dx = 4;
    r.du = 2;
    r.end = EpisodeEnd::Complete as u32;
    for t in 0..steps as usize {
        r.x[t][1] = id as f64 - t as f64;
        r.u[t][0] = 0.5 * t as f64;
    }
    r
}

/// A fresh directory and the dataset path in it; the directory is removed when the returned guard
/// drops, pass or fail.
fn tmp(name: &str) -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::Builder::new()
        .prefix(&format!("armlearn_dec_{name}_"))
        .tempdir()
        .unwrap();
    let p = d.path().join("episodes.dat");
    (d, p)
}

/// A dataset of `n` episodes; returns the bytes and each frame's byte range.
fn dataset(path: &std::path::Path, n: u64) -> (Vec<u8>, Vec<(usize, usize)>) {
    let _ = std::fs::remove_file(path);
    let (mut ds, _) = Dataset::open(path).unwrap();
    let mut ranges = Vec::new();
    // After the file header (its damage is a refusal, tested in the dataset's unit tests).
    let mut start = std::fs::metadata(path).unwrap().len() as usize;
    for i in 1..=n {
        ds.append(&record(i, 5 + i as u32)).unwrap();
        let end = std::fs::metadata(path).unwrap().len() as usize;
        ranges.push((start, end));
        start = end;
    }
    drop(ds);
    (std::fs::read(path).unwrap(), ranges)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn random_text_is_not_a_problem_and_says_so(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let text = String::from_utf8_lossy(&bytes);
        if let Ok(p) = JsonProblem::from_str(&text) {
            prop_assert!(solve::problem_from_json(&p).is_err());
            prop_assert!(fit::read_problem(&p).is_err());
        }
    }

    #[test]
    fn a_fixture_with_one_key_replaced_is_solved_or_refused_by_name(
        key in 0usize..64, value in weird_value(),
    ) {
        let mut p = fixture();
        let keys: Vec<String> = p.keys().cloned().collect();
        let k = keys[key % keys.len()].clone();
        p.insert(k.clone(), value);
        let problem = JsonProblem::from_map(p);
        match solve::problem_from_json(&problem) {
            Ok(sp) => {
                let _ = solve::solve_problem(&sp);
            }
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
        if let Ok(fp) = fit::read_problem(&problem) {
            let _ = fit::fit_parsed(&fp);
        }
    }

    #[test]
    fn a_fixture_with_one_entry_mutated_is_solved_or_refused(
        key in 0usize..64, pick in any::<usize>(), value in weird_value(),
    ) {
        let mut p = fixture();
        let keys: Vec<String> = p.keys().cloned().collect();
        let k = keys[key % keys.len()].clone();
        if let Some(v) = p.get_mut(&k) {
            mutate_inside(v, pick, &value);
        }
        let problem = JsonProblem::from_map(p);
        if let Ok(sp) = solve::problem_from_json(&problem) {
            let _ = solve::solve_problem(&sp);
        }
        if let Ok(fp) = fit::read_problem(&problem) {
            let _ = fit::fit_parsed(&fp);
        }
    }

    #[test]
    fn random_bytes_read_as_a_dataset_give_no_episode_and_no_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..4096), with_magic in any::<bool>(),
    ) {
        let (_dir, path) = tmp("random");
        // Random bytes without the file header are refused as a whole (not a dataset, or one of
        // another version); behind the header they are read as damaged frames.
        std::fs::write(&path, &bytes).unwrap();
        if !bytes.is_empty() {
            prop_assert!(Dataset::read(&path).is_err());
        }
        let mut b = b"ALDS\x02\x00\x00\x00".to_vec();
        b.extend_from_slice(&bytes);
        if with_magic && b.len() > 24 {
            b[8..12].copy_from_slice(b"ALEP");
        }
        std::fs::write(&path, &b).unwrap();
        let (eps, report) = Dataset::read(&path).unwrap();
        prop_assert_eq!(eps.len(), report.frames);
        prop_assert!(eps.is_empty(), "a CRC-32 collision on random bytes");
    }

    #[test]
    fn a_mutated_dataset_keeps_every_untouched_frame_and_nothing_else(
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
        cut in proptest::option::of(any::<usize>()),
    ) {
        let (_dir, path) = tmp("mutated");
        let (mut bytes, ranges) = dataset(&path, 6);
        let mut touched = vec![false; ranges.len()];
        let first = ranges[0].0;
        for (pos, val) in &flips {
            let i = first + pos % (bytes.len() - first);
            bytes[i] ^= val | 1;
            touched[ranges.iter().position(|(s, e)| (*s..*e).contains(&i)).unwrap()] = true;
        }
        if let Some(c) = cut {
            let c = first + c % (bytes.len() - first);
            bytes.truncate(c);
            for (f, (_, e)) in ranges.iter().enumerate() {
                if *e > c {
                    touched[f] = true;
                }
            }
        }
        std::fs::write(&path, &bytes).unwrap();
        let (eps, report) = Dataset::read(&path).unwrap();
        let kept: Vec<u64> = eps.iter().map(|e| e.episode_id).collect();
        let want: Vec<u64> = (1..=6u64).filter(|&i| !touched[i as usize - 1]).collect();
        prop_assert_eq!(&kept, &want, "{}", report);
        for e in &eps {
            let orig = learner::dataset::Episode::from_record(&record(e.episode_id, 5 + e.episode_id as u32));
            prop_assert_eq!(e, &orig);
        }
        // Opening repairs it to exactly the kept frames.
        let (ds, _) = Dataset::open(&path).unwrap();
        let reopened: Vec<u64> = ds.episodes().iter().map(|e| e.episode_id).collect();
        prop_assert_eq!(reopened, want);
    }
}
