//! The whole controller process's allocation rate in steady state (issue 21, item 12).
//!
//! `controller-rt --config config/jaco2.toml` holds the simulated Jaco 2 (`sim-plant serve
//! --plant jaco2`), no learner, under an `LD_PRELOAD` malloc counter (`tests/shim/malloc_count.c`,
//! built here with `cc`) that counts malloc/calloc/realloc/memalign calls per thread and writes
//! them twice a second. From 3 s after start to a second before the stop (at least 5 s), the
//! process must make fewer than one allocation per second on all its threads together (measured:
//! 0). Before the fix the intake thread's once-a-second dead-node cleanup made about 2,400 per
//! second (2,421/s in this test, 2,396/s on the release build), and the tick thread none.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use hil_tests::{ChildGuard, workspace_bin};
use shared_types::link::unique_prefix;

/// `(ms since the shim started, thread name) → calls so far`, per snapshot time.
type Snapshots = BTreeMap<u64, BTreeMap<String, u64>>;

fn parse(text: &str) -> Snapshots {
    let mut out = Snapshots::new();
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if let [ms, tid, name, n] = f[..]
            && let (Ok(ms), Ok(n)) = (ms.parse::<u64>(), n.parse::<u64>())
        {
            // Snapshots are taken every 500 ms; group by the half second.
            let at = ms / 500 * 500;
            out.entry(at)
                .or_default()
                .insert(format!("{name}:{tid}"), n);
        }
    }
    out
}

#[test]
fn controller_holding_the_jaco_allocates_nothing_in_steady_state() {
    let prefix = unique_prefix("proc_alloc");
    let dir = std::env::temp_dir().join(format!("armlearn_{prefix}"));
    std::fs::create_dir_all(&dir).unwrap();
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let shim = dir.join("malloc_count.so");
    let cc = std::process::Command::new("cc")
        .args(["-shared", "-fPIC", "-O2", "-o"])
        .arg(&shim)
        .arg(root.join("tests/shim/malloc_count.c"))
        .arg("-lpthread")
        .status()
        .expect("running cc (the C compiler) to build the malloc counter");
    assert!(cc.success(), "cc failed to build the malloc counter");

    let counts = dir.join("counts.txt");
    let summary = dir.join("summary.json");
    let bin = |n: &str| workspace_bin(n).unwrap().display().to_string();
    let cfg = root.join("config/jaco2.toml").display().to_string();
    let token = hil_tests::run_token(Path::new(&cfg));
    let _plant = ChildGuard::spawn_logged(
        &bin("sim-plant"),
        &[
            "serve", "--plant", "jaco2", "--prefix", &prefix, "--token", &token,
        ],
        &dir.join("plant.log"),
    )
    .unwrap();
    let started = Instant::now();
    let mut ctrl = ChildGuard::spawn_logged_with_env(
        &bin("controller-rt"),
        &[
            "--config",
            &cfg,
            "--prefix",
            &prefix,
            "--summary",
            &summary.display().to_string(),
        ],
        &[
            ("LD_PRELOAD", &shim.display().to_string()),
            ("MALLOC_COUNT_OUT", &counts.display().to_string()),
            ("MALLOC_COUNT_PERIOD_MS", "500"),
        ],
        &dir.join("controller.log"),
    )
    .unwrap();
    std::thread::sleep(Duration::from_secs(10));
    assert!(ctrl.running(), "controller-rt exited early (see {dir:?})");
    // The window ends a second before the stop: the shutdown (summary, joins) allocates.
    let stop_ms = started.elapsed().as_millis() as u64;
    ctrl.signal(2);
    let (status, _) = ctrl.wait_timeout(Duration::from_secs(30)).unwrap();
    assert!(status.success() || status.code() == Some(130), "{status:?}");

    let text = std::fs::read_to_string(&counts).expect("the shim wrote its counts");
    let snaps = parse(&text);
    let total = |m: &BTreeMap<String, u64>| m.values().sum::<u64>();
    let (&t0, first) = snaps.range(3000..).next().expect("a snapshot after 3 s");
    let (&t1, last) = snaps
        .range(..stop_ms.saturating_sub(1000))
        .next_back()
        .unwrap();
    let span_s = (t1 - t0) as f64 / 1000.0;
    assert!(span_s >= 5.0, "steady-state window only {span_s} s");
    assert!(
        total(first) > 100,
        "the shim counted only {} start-up allocations: is it counting at all?",
        total(first)
    );
    let per_thread: Vec<String> = last
        .iter()
        .map(|(k, v)| format!("{k} {}", v - first.get(k).copied().unwrap_or(0)))
        .collect();
    let steady = total(last) - total(first);
    let rate = steady as f64 / span_s;
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let ticks = v["ticks"].as_u64().unwrap_or(0);
    println!(
        "FIGURES process_allocations start_up={} steady_state={steady} over {span_s:.1} s \
         ({rate:.2}/s; per thread: {}) ticks={ticks}",
        total(first),
        per_thread.join(", ")
    );
    assert!(ticks > 500, "the controller ticked: {ticks}");
    assert!(
        rate < 1.0,
        "{steady} allocations in {span_s:.1} s of steady state ({rate:.1}/s); per thread: {}",
        per_thread.join(", ")
    );
    let _ = std::fs::remove_dir_all(&dir);
}
