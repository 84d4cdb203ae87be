//! Item 11 of issue 21: a stray process on the learner link (`link-peer --role forge`) publishes
//! copies of the controller's episode records and statuses with a wrong token — the records
//! under new episode ids, the statuses saying that the requested policy was refused — and policies
//! with a wrong token under the learner's next id, which the controller refuses as untrusted,
//! naming that id. The learner
//! drops and counts every one: none is stored in the dataset, no update is thrown away, and the
//! run completes with no episode lost.

use std::time::Duration;

use hil_tests::ChildGuard;
use hil_tests::rig::Rig;

#[test]
fn forged_records_and_statuses_are_dropped_counted_and_never_stored() {
    let rig = Rig::pointmass("forged", 2);
    let plant = rig.spawn_plant("plant");
    let ctrl = rig.spawn_controller("controller");
    let learner = rig.spawn_learner();
    let mut forger = ChildGuard::spawn_logged(
        env!("CARGO_BIN_EXE_link-peer"),
        &[
            "--prefix",
            &rig.prefix,
            "--role",
            "forge",
            "--token",
            "12345",
            "--count",
            "4",
        ],
        &rig.dir.join("forger.log"),
    )
    .expect("starting the forger");
    let (forged, forger_out) = forger
        .wait_timeout(Duration::from_secs(120))
        .expect("the forger ends after its forgeries");
    assert!(forged.success(), "forger: {forger_out}");
    let sent: serde_json::Value =
        serde_json::from_str(forger_out.lines().last().unwrap_or("{}")).unwrap();
    assert_eq!(
        (
            sent["records"].as_u64(),
            sent["statuses"].as_u64(),
            sent["policies"].as_u64()
        ),
        (Some(4), Some(4), Some(4)),
        "{sent}"
    );

    let (cs, _ps, a) = rig.finish(learner, ctrl, "controller", plant);
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(rig.run_dir.join("summary.json")).expect("summary.json"),
    )
    .unwrap();
    let dropped = |k: &str| summary[k].as_u64().unwrap_or(u64::MAX);
    let (records, statuses) = (
        dropped("untrusted_records_dropped"),
        dropped("untrusted_statuses_dropped"),
    );
    // Each forgery was published while the learner was subscribed; a status may be overwritten
    // in the learner's 16-sample buffer while it fits (the link's safe overflow), never taken.
    assert_eq!(
        records, 4,
        "every forged record dropped and counted: {summary}"
    );
    assert!(
        (1..=4).contains(&statuses),
        "forged statuses dropped and counted: {summary}"
    );
    let (ds, _) = learner::dataset::Dataset::open(&rig.run_dir.join("episodes.dat")).unwrap();
    let forged_stored = ds
        .episodes()
        .iter()
        .filter(|e| e.episode_id >= 1_000_000)
        .count();
    assert_eq!(forged_stored, 0, "no forged record in the dataset");
    let log = rig.log("learner");
    assert!(
        !log.contains("rejected policy"),
        "a forged rejection was believed:\n{log}"
    );
    assert!(log.contains("without this run's token"), "{log}");
    assert_eq!(cs["requests_untrusted"].as_u64(), Some(0), "{cs}");
    // The forged policies were refused as untrusted, naming the learner's next ids; the learner's
    // own policies under those ids were accepted (the run completes with no update thrown away).
    assert!(
        cs["policies_rejected"].as_u64().is_some_and(|n| n >= 1),
        "the controller refused the forged policies: {cs}"
    );
    a.assert_complete(2, 5);
    println!(
        "FIGURES item=11 forged_records_sent=4 forged_statuses_sent=4 records_dropped={records} \
         statuses_dropped={statuses} forged_stored={forged_stored} episodes_lost={}",
        a.lost()
    );
    let _ = std::fs::remove_dir_all(&rig.dir);
}
