//! Item 3 of issue 21: the learner is SIGKILLed exactly between publishing a policy and its
//! activation — the controller's status shows the new policy accepted (ready) while the old one is
//! still active, the reset before its episode still under way (lengthened here to 0.8 s of wall
//! time). `learner run --resume` starts while that policy is still ready: it takes its next ids
//! above the ones the status reports, so no update is thrown away (no "rejected policy", no
//! halved step) and the run completes with no episode lost.

use std::time::Duration;

use hil_tests::ChildGuard;
use hil_tests::rig::{Rig, StatusWatch};

#[test]
fn a_learner_killed_between_publish_and_activation_resumes_without_losing_the_update() {
    // settle_time 8 s of plant time = 0.8 s of wall time at 10×: the window to kill in.
    let rig = Rig::pointmass_with("killpub", 3, &[("settle_time", "8.0")]);
    let plant = rig.spawn_plant("plant");
    let ctrl = rig.spawn_controller("controller");
    let mut watch = StatusWatch::open(&rig.prefix, "probe");
    let mut first = rig.spawn_learner();

    // After the first iteration (a checkpoint to resume from), the next policy accepted and not
    // yet active.
    let metrics = rig.run_dir.join("metrics.jsonl");
    let t0 = std::time::Instant::now();
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) < 1 {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no first iteration"
        );
        watch.sleep(Duration::from_millis(20));
    }
    let base = watch.poll(|_| {}).expect("a status");
    let ready = watch.until(
        "a policy accepted and not yet active",
        Duration::from_secs(60),
        |s| {
            s.policies_accepted > base.policies_accepted
                && s.last_accepted_policy_id > s.active_policy_id
                && s.active_policy_id != 0
        },
    );
    first.signal(9);
    let _ = first.wait_timeout(Duration::from_secs(10));
    std::fs::rename(
        rig.dir.join("learner.log"),
        rig.dir.join("learner-first.log"),
    )
    .unwrap();
    let mut args = vec![
        "run".to_string(),
        "--config".into(),
        rig.dir.join("learn.toml").display().to_string(),
        "--run-dir".into(),
        rig.run_dir.display().to_string(),
        "--prefix".into(),
        rig.prefix.clone(),
    ];
    args.push("--resume".into());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let second = ChildGuard::spawn_logged(
        &hil_tests::workspace_bin("learner")
            .unwrap()
            .display()
            .to_string(),
        &args,
        &rig.dir.join("learner.log"),
    )
    .unwrap();
    // The killed learner's policy was still ready (not active) when the resumed one started.
    let now = watch.poll(|_| {}).unwrap();
    println!(
        "killed with policy {} ready (active {}); at resume: active {}, last accepted {}",
        ready.last_accepted_policy_id,
        ready.active_policy_id,
        now.active_policy_id,
        now.last_accepted_policy_id
    );

    let (cs, ps, a) = rig.finish(second, ctrl, "controller", plant);
    let log = rig.log("learner");
    // The scenario happened: the resumed learner found the killed one's policy still ready (were
    // it active by then, `active + 1` alone would have avoided the collision).
    assert!(
        log.contains(&format!(
            "controller holds policy {} accepted and not yet active",
            ready.last_accepted_policy_id
        )),
        "the resumed learner did not start while the policy was ready:\n{log}"
    );
    assert!(
        !log.contains("rejected policy"),
        "an update was thrown away:\n{log}"
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rig.run_dir.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(cs["policies_rejected"].as_u64(), Some(0), "{cs}");
    a.assert_complete(3, 5);
    println!(
        "FIGURES item=3 killed_with_ready_policy={} policy_ids_retaken={} request_ids_retaken={} \
         policies_rejected={} episodes_lost={} plant_commands_lost={}",
        ready.last_accepted_policy_id,
        s["policy_ids_retaken"],
        s["request_ids_retaken"],
        cs["policies_rejected"],
        a.lost(),
        ps["commands_lost"]
    );
    let _ = std::fs::remove_dir_all(&rig.dir);
}
