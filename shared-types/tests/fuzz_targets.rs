//! The fuzz targets of `fuzz/` on stable Rust, in CI: the same bodies
//! (`shared_types::fuzz_bodies`), first over every file of the committed corpus
//! (`fuzz/corpus/<target>/`), then over random and mutated inputs (proptest strategies, seeded)
//! for a bounded time per target.
//!
//! - `ARMLEARN_FUZZ_SECS`: seconds of random and mutated inputs per target (default 20: the three
//!   targets take about a minute together; 0 replays the corpus only).
//! - `ARMLEARN_FUZZ_SEED`: the seed (decimal or 0x-hex); by default a new one per run, printed with
//!   the number of runs, so a finding can be repeated.
//! - `ARMLEARN_WRITE_CORPUS=1`: rewrite the corpus seeds (after a format change) instead of
//!   checking them.
//!
//! A panic in a body is a finding: the input is written to `CARGO_TARGET_TMPDIR` and the test
//! fails naming the file, the seed and the run; put the file into the target's corpus folder to
//! keep it as a regression input. cargo-fuzz (coverage-guided, nightly flags) stays for long runs
//! by hand: see `fuzz/README.md`.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::strategy::ValueTree;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use shared_types::encode::{
    decode_episode, decode_policy, encode_episode, encode_policy, episode_encoded_max,
    policy_encoded_max,
};
use shared_types::fuzz_bodies::{self, EpisodeDecode, PolicyDecode, PolicyImage};
use shared_types::{EpisodeEnd, EpisodeRecord, PolicyHeader, PolicyMsg, SafetyEvent, Zeroed};

fn corpus_dir(target: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../fuzz/corpus")).join(target)
}

/// Seconds of random and mutated inputs per target.
fn budget() -> Duration {
    match std::env::var("ARMLEARN_FUZZ_SECS")
        .ok()
        .filter(|v| !v.is_empty())
    {
        None => Duration::from_secs(20),
        Some(v) => match v.trim().parse::<f64>() {
            Ok(s) if s.is_finite() && s >= 0.0 => Duration::from_secs_f64(s),
            _ => panic!("ARMLEARN_FUZZ_SECS={v:?}: expected a number of seconds ≥ 0"),
        },
    }
}

fn seed() -> u64 {
    match std::env::var("ARMLEARN_FUZZ_SEED")
        .ok()
        .filter(|v| !v.is_empty())
    {
        Some(v) => {
            let v = v.trim();
            let parsed = match v.strip_prefix("0x") {
                Some(h) => u64::from_str_radix(h, 16),
                None => v.parse(),
            };
            parsed.unwrap_or_else(|_| panic!("ARMLEARN_FUZZ_SEED={v:?}: expected an integer"))
        }
        None => {
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64);
            t ^ (u64::from(std::process::id()) << 32)
        }
    }
}

/// The committed seeds of a target, sorted by name.
fn corpus(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = corpus_dir(target);
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    out.sort();
    assert!(!out.is_empty(), "{}: no corpus files", dir.display());
    out
}

/// One change to a corpus input.
#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(Index, u8),
    SetByte(Index, u8),
    Cut(Index),
    Insert(Index, Vec<u8>),
    Remove(Index, usize),
    /// Eight bytes at a position replaced by an interesting value (0, all ones, NaN, ±inf, huge).
    Word(Index, u64),
    /// A piece of another corpus input copied over a position.
    Splice(Index, Index, Index, usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let words = prop::sample::select(vec![
        0,
        u64::MAX,
        f64::NAN.to_bits(),
        f64::INFINITY.to_bits(),
        f64::NEG_INFINITY.to_bits(),
        1e308f64.to_bits(),
        (-0.0f64).to_bits(),
        u64::from(u32::MAX),
        1001,
        0x80,
    ]);
    prop_oneof![
        (any::<Index>(), 0..8u8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        (any::<Index>(), any::<u8>()).prop_map(|(i, v)| Mutation::SetByte(i, v)),
        any::<Index>().prop_map(Mutation::Cut),
        (any::<Index>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, v)| Mutation::Insert(i, v)),
        (any::<Index>(), 1..64usize).prop_map(|(i, n)| Mutation::Remove(i, n)),
        (any::<Index>(), words).prop_map(|(i, w)| Mutation::Word(i, w)),
        (any::<Index>(), any::<Index>(), any::<Index>(), 1..256usize)
            .prop_map(|(o, from, to, n)| Mutation::Splice(o, from, to, n)),
    ]
}

fn apply(input: &mut Vec<u8>, m: &Mutation, corpus: &[(String, Vec<u8>)]) {
    let at = |i: &Index, len: usize| if len == 0 { 0 } else { i.index(len) };
    match m {
        Mutation::FlipBit(i, b) if !input.is_empty() => {
            let p = at(i, input.len());
            input[p] ^= 1 << b;
        }
        Mutation::SetByte(i, v) if !input.is_empty() => {
            let p = at(i, input.len());
            input[p] = *v;
        }
        Mutation::Cut(i) => input.truncate(at(i, input.len() + 1)),
        Mutation::Insert(i, v) => {
            let p = at(i, input.len() + 1);
            input.splice(p..p, v.iter().copied());
        }
        Mutation::Remove(i, n) if !input.is_empty() => {
            let p = at(i, input.len());
            input.drain(p..(p + n).min(input.len()));
        }
        Mutation::Word(i, w) if input.len() >= 8 => {
            let p = at(i, input.len() - 7);
            input[p..p + 8].copy_from_slice(&w.to_le_bytes());
        }
        Mutation::Splice(o, from, to, n) => {
            let other = &corpus[o.index(corpus.len())].1;
            if !other.is_empty() {
                let s = from.index(other.len());
                let piece = &other[s..(s + n).min(other.len())];
                let p = at(to, input.len() + 1);
                let end = (p + piece.len()).min(input.len());
                input.splice(p..end, piece.iter().copied());
            }
        }
        _ => {}
    }
}

/// An input: random bytes, or a corpus input with a few mutations.
#[derive(Debug, Clone)]
enum Input {
    Random(Vec<u8>),
    Mutated(Index, Vec<Mutation>),
}

fn input() -> impl Strategy<Value = Input> {
    prop_oneof![
        1 => prop::collection::vec(any::<u8>(), 0..4096).prop_map(Input::Random),
        4 => (any::<Index>(), prop::collection::vec(mutation(), 1..8))
            .prop_map(|(i, m)| Input::Mutated(i, m)),
    ]
}

/// Runs the body over the corpus, then over random and mutated inputs for the budget; returns the
/// number of runs.
fn fuzz(target: &str, budget: Duration, mut body: impl FnMut(&[u8])) -> u64 {
    let corpus = corpus(target);
    let seed = seed();
    let mut run = |data: &[u8], what: &dyn Fn() -> String| {
        if catch_unwind(AssertUnwindSafe(|| body(data))).is_err() {
            let file = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
                .join(format!("fuzz-{target}-{seed:#x}.bin"));
            std::fs::write(&file, data).unwrap();
            panic!(
                "fuzz target {target}: {} panicked (seed {seed:#x}); the input ({} bytes) is in {}",
                what(),
                data.len(),
                file.display()
            );
        }
    };
    for (name, data) in &corpus {
        run(data, &|| format!("corpus file {name}"));
    }
    let mut rng_seed = [0u8; 32];
    rng_seed[..8].copy_from_slice(&seed.to_le_bytes());
    rng_seed[8..8 + target.len().min(24)]
        .copy_from_slice(&target.as_bytes()[..target.len().min(24)]);
    let mut runner = TestRunner::new_with_rng(
        Config::default(),
        TestRng::from_seed(RngAlgorithm::ChaCha, &rng_seed),
    );
    let strategy = input();
    let start = Instant::now();
    let (mut random, mut mutated) = (0u64, 0u64);
    let mut data = Vec::new();
    while start.elapsed() < budget {
        let case = strategy.new_tree(&mut runner).unwrap().current();
        match &case {
            Input::Random(bytes) => {
                random += 1;
                data.clone_from(bytes);
            }
            Input::Mutated(i, ms) => {
                mutated += 1;
                data.clone_from(&corpus[i.index(corpus.len())].1);
                for m in ms {
                    apply(&mut data, m, &corpus);
                }
            }
        }
        let n = random + mutated;
        run(&data, &|| format!("run {n} ({case:?})"));
    }
    let runs = corpus.len() as u64 + random + mutated;
    println!(
        "fuzz target {target}: {runs} runs ({} corpus files, {random} random, {mutated} mutated) \
         in {:.1} s, seed {seed:#x}",
        corpus.len(),
        start.elapsed().as_secs_f64()
    );
    runs
}

#[test]
fn policy_decode() {
    let mut b = PolicyDecode::default();
    assert!(fuzz("policy_decode", budget(), |d| b.run(d)) > 0);
}

#[test]
fn episode_decode() {
    let mut b = EpisodeDecode::default();
    assert!(fuzz("episode_decode", budget(), |d| b.run(d)) > 0);
}

#[test]
fn policy_image() {
    let mut b = PolicyImage::default();
    assert!(fuzz("policy_image", budget(), |d| b.run(d)) > 0);
}

#[test]
fn a_panicking_body_fails_the_harness_naming_the_input() {
    // A body with a planted bug: it panics on any input the corpus does not hold (so the first
    // random or mutated input finds it, and the corpus replay passes).
    let known: Vec<Vec<u8>> = corpus("episode_decode").into_iter().map(|c| c.1).collect();
    let e = catch_unwind(AssertUnwindSafe(|| {
        fuzz("episode_decode", Duration::from_secs(60), |d| {
            assert!(known.iter().any(|k| k == d), "planted")
        });
    }))
    .expect_err("the harness fails");
    let msg = e.downcast_ref::<String>().cloned().unwrap_or_default();
    assert!(msg.contains("fuzz target episode_decode: run 1 ("), "{msg}");
    let file = msg.rsplit("is in ").next().unwrap();
    assert!(std::fs::metadata(file).is_ok(), "{msg}");
    let _ = std::fs::remove_file(file);
}

// The corpus seeds: valid encodings and a few truncated and bit-flipped ones, made here and
// committed (`ARMLEARN_WRITE_CORPUS=1` rewrites them after a format change).

fn record(steps: u32, horizon: u32, dx: u32, du: u32, end: EpisodeEnd) -> Box<EpisodeRecord> {
    let mut r = EpisodeRecord::new_boxed();
    r.episode_id = 7;
    r.policy_id = 3;
    r.request_id = 5;
    r.start_ns = 1_000_000;
    r.noise_seed = 42;
    r.horizon = horizon;
    r.steps = steps;
    r.dx = dx;
    r.du = du;
    r.end = end as u32;
    for t in 0..steps as usize {
        for j in 0..dx as usize {
            r.x[t][j] = 0.25 * (t + j) as f64 - 1.0;
        }
        for j in 0..du as usize {
            r.u[t][j] = -0.5 * t as f64 + j as f64;
            r.eps[t][j] = 0.1 * j as f64 - 0.3;
        }
        r.stamp_ns[t] = 1_000_000 + 10_000_000 * t as u64;
    }
    r
}

fn policy(horizon: u32, dx: u32, du: u32) -> Box<PolicyMsg> {
    let mut p = PolicyMsg::new_boxed();
    p.reset(PolicyHeader {
        token: 0x5eed,
        policy_id: 2,
        condition: 0,
        horizon,
        dx,
        du,
        dt: 0.01,
    });
    for t in 0..horizon as usize {
        for i in 0..du as usize {
            p.set_noise_chol(t, i, i, 0.5);
            for j in 0..dx as usize {
                p.set_feedback(t, i, j, 0.1 * (i + j) as f64 - 0.2);
            }
        }
        p.x_hat[t][0] = 0.3;
    }
    p
}

fn episode_bytes(r: &EpisodeRecord) -> Vec<u8> {
    let mut buf = vec![0u8; episode_encoded_max(r.steps(), r.dx(), r.du())];
    let n = encode_episode(r, &mut buf).unwrap().len();
    buf.truncate(n);
    buf
}

fn policy_bytes(p: &PolicyMsg) -> Vec<u8> {
    let mut buf = vec![0u8; policy_encoded_max(p.steps(), p.dx as usize, p.du as usize)];
    let n = encode_policy(p, &mut buf).unwrap().len();
    buf.truncate(n);
    buf
}

/// The raw bytes of a policy payload's first `n` bytes (the header, then the first rows).
fn image_prefix(p: &PolicyMsg, n: usize) -> Vec<u8> {
    // SAFETY: `PolicyMsg` is `#[repr(C)]` integers and floats without padding; every byte is
    // initialised.
    let bytes = unsafe {
        std::slice::from_raw_parts((p as *const PolicyMsg).cast::<u8>(), size_of::<PolicyMsg>())
    };
    bytes[..n].to_vec()
}

fn seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let flip = |mut v: Vec<u8>, at: usize| {
        let at = at.min(v.len() - 1);
        v[at] ^= 0x04;
        v
    };
    let mut out: Vec<(String, Vec<u8>)> = match target {
        "episode_decode" => {
            let full = episode_bytes(&record(5, 5, 4, 2, EpisodeEnd::Complete));
            let mut limit = record(3, 8, 4, 2, EpisodeEnd::AbortedLimit);
            limit.safety_events = SafetyEvent::PositionLimit as u32;
            limit.limit_events = 1;
            let limit = episode_bytes(&limit);
            vec![
                ("valid-complete-5x4x2".into(), full.clone()),
                ("valid-aborted-limit-3of8".into(), limit),
                (
                    "valid-stopped-0of10".into(),
                    episode_bytes(&record(0, 10, 4, 2, EpisodeEnd::AbortedStop)),
                ),
                ("cut-complete-half".into(), full[..full.len() / 2].to_vec()),
                ("flip-complete-header".into(), flip(full.clone(), 20)),
                (
                    "flip-complete-row".into(),
                    flip(full.clone(), full.len() / 2),
                ),
            ]
        }
        "policy_decode" => {
            let full = policy_bytes(&policy(3, 4, 2));
            let mut nan = policy(2, 2, 1);
            nan.feedforward[1][0] = f64::NAN;
            let mut upper = policy(2, 2, 2);
            upper.set_noise_chol(0, 0, 1, 0.2);
            vec![
                ("valid-3x4x2".into(), full.clone()),
                ("valid-1x1x1".into(), policy_bytes(&policy(1, 1, 1))),
                ("refused-nan-feedforward".into(), policy_bytes(&nan)),
                ("refused-upper-noise-factor".into(), policy_bytes(&upper)),
                ("cut-3x4x2-half".into(), full[..full.len() / 2].to_vec()),
                ("flip-3x4x2-row".into(), flip(full.clone(), full.len() / 2)),
            ]
        }
        "policy_image" => {
            let p = policy(3, 4, 2);
            vec![
                ("header-3x4x2".into(), image_prefix(&p, 48)),
                ("prefix-3x4x2-1k".into(), image_prefix(&p, 1024)),
            ]
        }
        _ => unreachable!("unknown target {target}"),
    };
    out.sort();
    out
}

#[test]
fn the_corpus_holds_the_seeds_of_every_target() {
    let write = std::env::var("ARMLEARN_WRITE_CORPUS").is_ok_and(|v| v == "1");
    let mut total = 0;
    for target in fuzz_bodies::TARGETS {
        let want = seeds(target);
        let dir = corpus_dir(target);
        if write {
            std::fs::create_dir_all(&dir).unwrap();
            for (name, bytes) in &want {
                std::fs::write(dir.join(name), bytes).unwrap();
            }
        }
        let have = corpus(target);
        for (name, bytes) in &want {
            total += bytes.len();
            let found = have.iter().find(|(n, _)| n == name);
            assert!(
                found.is_some_and(|(_, b)| b == bytes),
                "{}/{name} is missing or differs from what the seeds are now (a format changed?): \
                 rewrite them with ARMLEARN_WRITE_CORPUS=1 cargo nextest run -p shared-types \
                 --test fuzz_targets the_corpus",
                dir.display()
            );
        }
    }
    // The valid seeds are valid (and the refused and cut ones are not): they reach the deep checks (the validator's accept path, the
    // control law, the round trip).
    let mut p = PolicyMsg::new_boxed();
    let mut r = EpisodeRecord::new_boxed();
    for (name, bytes) in seeds("policy_decode") {
        let ok = decode_policy(&bytes, &mut p).is_ok() && fuzz_bodies::receive(&p, 1e6);
        if !name.starts_with("flip-") {
            assert_eq!(ok, name.starts_with("valid-"), "policy seed {name}");
        }
    }
    for (name, bytes) in seeds("episode_decode") {
        let ok = decode_episode(&bytes, &mut r).is_ok();
        if !name.starts_with("flip-") {
            assert_eq!(ok, name.starts_with("valid-"), "episode seed {name}");
        }
    }
    // Small: a few kB in the repository, no huge files.
    assert!(total < 16 * 1024, "{total} bytes of seeds");
}
