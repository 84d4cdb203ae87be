//! Reliability, scenario 2: controller-rt is SIGKILLed in the middle of an episode of a `learner
//! run`. The plant's command watchdog holds the arm within its time-out; the learner sees the
//! heartbeat stop, says so and waits; a restarted controller (on the same prefix, over the dead
//! one's shared-memory resources) connects, the learner asks again, the interrupted episode is
//! never stored nor fitted, no good episode is missing, and the run completes.
//!
//! On the wall clock, not in lockstep: the plant's watchdog and the learner's heartbeat are real-time
//! mechanisms (a killed process in lockstep: tests/tests/lockstep_killed.rs).

use std::time::{Duration, Instant};

use hil_tests::rig::{Rig, RunAudit, StatusWatch, stop, stop_and_read_summary, unsafe_commands};
use shared_types::ControllerMode;
use shared_types::link::monotonic_ns;

#[test]
fn killed_controller_leaves_the_plant_holding_and_a_restarted_one_finishes_the_run() {
    let rig = Rig::pointmass("ctrlkill", 3);
    let plant = rig.spawn_plant("plant");
    let mut ctrl = rig.spawn_controller("controller-1");
    let mut watch = StatusWatch::open(&rig.prefix, "probe");
    let mut learner = rig.spawn_learner();

    // Kill it in an episode of the second iteration (the first one is fitted and stored).
    let metrics = rig.run_dir.join("metrics.jsonl");
    let t0 = Instant::now();
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) < 1 {
        assert!(
            t0.elapsed() < Duration::from_secs(60) && learner.running(),
            "the first iteration never completed; {}",
            rig.log("learner")
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    watch.mid_episode(Duration::from_millis(100), Duration::from_secs(30));
    let kill_ns = monotonic_ns();
    ctrl.signal(9);
    ctrl.wait_timeout(Duration::from_secs(10)).unwrap();
    // The dead controller's last word: an episode in flight (request, episodes done before it).
    let last = watch.poll(|_| {}).unwrap();
    assert_eq!(
        last.mode,
        ControllerMode::RunEpisode as u32,
        "killed mid-episode: {last:?}"
    );
    let (rid, done_before) = (last.request_id, u64::from(last.episodes_done));
    // Episode ids count from run.first_episode_id = 1, one per attempt.
    let interrupted = 1 + last.episodes_total;

    // The learner notices (after 2 s without a heartbeat) and waits.
    std::thread::sleep(Duration::from_secs(3));
    assert!(learner.running(), "the learner waits for the controller");
    assert!(
        rig.log("learner").contains("heartbeat stopped"),
        "the learner says the heartbeat stopped: {}",
        rig.log("learner")
    );
    let restart_ns = monotonic_ns();
    let ctrl2 = rig.spawn_controller("controller-2");

    let (status, out) = learner.wait_timeout(Duration::from_secs(120)).unwrap();
    let log = rig.log("learner");
    assert!(status.success(), "the run completes: {out}\n{log}");
    assert!(log.contains("is back"), "{log}");
    let back_line = log.lines().find(|l| l.contains("is back")).unwrap_or("");
    println!("{back_line}");
    stop(ctrl2, "controller-rt");
    let cs = rig.controller_summary("controller-2");
    println!(
        "restarted controller: episodes {}, requests accepted {}, safety events {}",
        cs["episodes"], cs["requests_accepted"], cs["safety_events"]
    );
    let ps = stop_and_read_summary(plant, "sim-plant");
    println!("plant: {ps}");

    // The plant held the arm once, within its time-out, and saw nothing unsafe.
    assert_eq!(ps["watchdog_trips"].as_u64(), Some(1), "{ps}");
    let trip_ms = ps["watchdog_trip_ms"][0].as_f64().unwrap();
    let watchdog_ms = ps["watchdog_ms"].as_f64().unwrap();
    assert!(trip_ms >= watchdog_ms, "{ps}");
    assert!(
        ps["hold_releases"].as_u64().unwrap() >= 2,
        "released by each controller: {ps}"
    );
    let unsafe_commands = unsafe_commands(&ps);
    assert_eq!(unsafe_commands, 0, "{ps}");

    // The dataset: the interrupted episode never stored, so never fitted; nothing lost.
    let a = RunAudit::read(&rig.run_dir);
    println!("audit: {a:?}");
    assert!(
        !RunAudit::has(&rig.run_dir, rid, interrupted),
        "episode {interrupted} of request {rid} was interrupted"
    );
    a.assert_complete(3, 5);
    let s: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert!(
        s["mean_cost_last"].as_f64().unwrap() < s["mean_cost_first"].as_f64().unwrap(),
        "still learns: {s}"
    );
    println!(
        "FIGURES scenario=2 faults_injected=1 episodes_lost={} unsafe_commands={unsafe_commands} \
         time_to_hold_ms={trip_ms:.1} (plant watchdog {watchdog_ms} ms; from the last command) \
         restart_after_s={:.1} interrupted=request {rid} episode {interrupted} (after {done_before} done) \
         records={} used={} unclean={}",
        a.lost(),
        (restart_ns - kill_ns) as f64 * 1e-9,
        a.records,
        a.used,
        a.unclean
    );
    let _ = std::fs::remove_dir_all(&rig.dir);
}
