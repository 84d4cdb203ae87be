//! Reliability scenario 9, load: the published point-mass scenario learns over the real links
//! (`learner demo`: sim-plant, controller-rt and the learner as three processes, 10× real time)
//! while one busy-loop process per core competes for the CPU.
//!
//! Asserts that nothing crashes, that the controller counts and reports its deadline misses
//! (`controller-rt --summary`), that no episode is lost or stored twice (the dataset's episode ids
//! are exactly 1..=N, every iteration used its five episodes), and that learning still reaches
//! its target. Prints the figures. The hogs are killed when the test ends, pass or fail
//! ([`ChildGuard`]).
//!
//! It keeps the wall clock (`--clock wall --time-scale 10`): what it tests is how the real-time
//! executor copes when the host's scheduling is bad (deadline misses counted, no episode lost),
//! which simulated time, where nothing runs against a clock, would not show.

use std::time::Duration;

use hil_tests::{ChildGuard, learner_demo};
use learner::dataset::Dataset;

mod common;

/// Busy-loop processes, one per core (the machines of this project have two; more cores get
/// more hogs).
fn start_hogs() -> Vec<ChildGuard> {
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    (0..cores.max(2))
        .map(|_| ChildGuard::spawn("sh", &["-c", "while :; do :; done"]).unwrap())
        .collect()
}

/// CPU time [s] a process has used so far (utime + stime from /proc), to show the hogs ran.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .map_or("", |(_, rest)| rest)
        .split_whitespace()
        .collect();
    let ticks: u64 = [11, 12]
        .iter()
        .filter_map(|&i| fields.get(i).and_then(|v| v.parse::<u64>().ok()))
        .sum();
    ticks as f64 / 100.0
}

#[test]
fn pointmass_learns_with_a_cpu_hog_on_every_core_and_loses_no_episode() {
    let hogs = start_hogs();
    let run = learner_demo(
        "pointmass",
        &["--clock", "wall", "--time-scale", "10"],
        Duration::from_secs(300),
    );
    let wall = run.wall_s;
    let hog_cpu: Vec<f64> = hogs.iter().map(|h| cpu_seconds(h.id())).collect();
    drop(hogs);
    let (summary, ctrl, metrics) = (&run.summary, &run.controller, &run.metrics);

    // Deadline misses are counted and reported.
    let ticks = ctrl["ticks"]
        .as_u64()
        .expect("controller summary has ticks");
    let misses = ctrl["deadline_misses"]
        .as_u64()
        .expect("controller summary counts deadline misses");
    // Every tick the controller counts went through its lateness histogram, and every release
    // time of the run was either ticked or skipped: ticks + skipped against the run's wall time
    // at 10× the configured rate (independent of the miss counting). (It used to assert
    // `misses <= ticks`, which no count could break.) Measured 2026-12-25 under the hogs: 42 878
    // ticks + 14 900 skipped = 57 778 against 57 780 (the last release is cut by the stop).
    let skipped = ctrl["skipped_periods"].as_u64().expect("skipped_periods");
    let histogram: u64 = ctrl["lateness_buckets_us"]
        .as_array()
        .expect("lateness_buckets_us")
        .iter()
        .map(|b| b[1].as_u64().unwrap_or(0))
        .sum();
    assert_eq!(histogram, ticks, "lateness histogram against ticks: {ctrl}");
    let releases = ctrl["duration_s"].as_f64().unwrap() * ctrl["rate_hz"].as_f64().unwrap() * 10.0;
    println!(
        "load: ticks {ticks} + skipped {skipped} = {}, releases in the run's wall time {releases:.0}",
        ticks + skipped
    );
    let ratio = (ticks + skipped) as f64 / releases;
    assert!(
        (0.99..=1.001).contains(&ratio),
        "ticks + skipped periods = {} against {releases:.0} release times: {ctrl}",
        ticks + skipped
    );
    assert!(ticks > 0, "{ctrl}");

    // No data lost: every episode the controller published is in the dataset once, ids 1..=N.
    let (episodes, damage) = Dataset::read(&run.dir.join("episodes.dat")).unwrap();
    assert!(!damage.repaired(), "dataset damaged: {damage}");
    let mut ids: Vec<u64> = episodes.iter().map(|e| e.episode_id).collect();
    ids.sort_unstable();
    let n = ids.len() as u64;
    assert_eq!(ids, (1..=n).collect::<Vec<_>>(), "episode ids complete");
    assert_eq!(
        ctrl["episodes"].as_u64(),
        Some(n),
        "every published episode stored: {ctrl}"
    );
    // Learning still reaches its target, every iteration with its five clean episodes.
    // Real time on a loaded host cannot be repeated: the bound is not the lockstep claim (0.025 m
    // for seed 0, learn_pointmass.rs) but what real-time runs have shown (0.003–0.130 m over six
    // idle runs of seeds 1–3, docs/results/box2d_arm.md) with room for the load.
    common::assert_pointmass_learned(summary, metrics, 0.5);
    let f = |k: &str| summary[k].as_f64().unwrap_or(f64::NAN);
    let (first, last) = (f("mean_cost_first"), f("mean_cost_last"));

    let safety = &ctrl["safety_events"];
    let dropped: u64 = metrics
        .iter()
        .filter_map(|m| m["episodes_dropped"].as_u64())
        .sum();
    println!(
        "load: {} busy-loop processes ({:?} s of CPU each) during {wall:.1} s of learning; controller: {ticks} ticks, {misses} deadline misses ({:.2} %), longest run {}, lateness p99 {} µs, max {} µs, safety events {}, tick-thread allocations after start {}; dataset: {n} episodes, ids 1..={n}, none lost, {dropped} not fit for learning (re-run); cost {first:.0} → {last:.1}, final distance {:.3} m",
        hog_cpu.len(),
        hog_cpu,
        100.0 * misses as f64 / ticks as f64,
        ctrl["max_consecutive_misses"],
        ctrl["lateness_us"]["p99"],
        ctrl["lateness_us"]["max"],
        safety["total"],
        ctrl["allocations_after_start"],
        f("final_ee_distance"),
    );
    run.finish();
}
