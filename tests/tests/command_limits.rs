//! Item 5 of issue 21: `torque_limit_violations` counts what the policy asked for beyond the
//! controller's command limits, before the clamp. With controller-rt's limit lowered to 2 m/s
//! under a learner that plans for 50 m/s, the policies ask beyond it: the count is non-zero and
//! equals the controller's per-episode clamp counts in the dataset; nothing beyond the plant's own
//! limits reaches it (its flags, counted by the learner, and its summary both say 0).

use hil_tests::rig::Rig;

#[test]
fn commands_asked_beyond_the_limits_are_counted_before_the_clamp() {
    // The noise bound stays that of the 50 m/s limit the learner plans for (its default follows
    // command_max: a quarter of 2 m/s would refuse the initial controller's noise, sqrt(5) m/s).
    let rig = Rig::pointmass_with(
        "limits",
        2,
        &[
            ("command_max", "[2.0, 2.0]"),
            ("max_feedforward", "200.0\nmax_noise = 12.5"),
        ],
    );
    let plant = rig.spawn_plant("plant");
    let ctrl = rig.spawn_controller("controller");
    let learner = rig.spawn_learner();
    let (cs, ps, a) = rig.finish(learner, ctrl, "controller", plant);
    let s: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(rig.run_dir.join("summary.json")).expect("summary.json"),
    )
    .unwrap();
    let (ds, _) = learner::dataset::Dataset::open(&rig.run_dir.join("episodes.dat")).unwrap();
    let in_dataset: u64 = ds
        .episodes()
        .iter()
        .map(|e| u64::from(e.clamp_events))
        .sum();
    let violations = s["torque_limit_violations"].as_u64().unwrap();
    assert!(violations > 0, "the policies ask beyond 2 m/s: {s}");
    assert_eq!(violations, in_dataset, "{s}");
    assert!(
        cs["safety_events"]["clamped_commands"].as_u64().unwrap() >= violations,
        "the controller clamped at least those: {cs}"
    );
    assert_eq!(s["plant_commands_clamped"].as_u64(), Some(0), "{s}");
    assert_eq!(ps["commands_clamped"].as_u64(), Some(0), "{ps}");
    assert_eq!(a.duplicates, 0, "{a:?}");
    println!(
        "FIGURES item=5 torque_limit_violations={violations} plant_commands_clamped={} \
         plant_summary_commands_clamped={}",
        s["plant_commands_clamped"], ps["commands_clamped"]
    );
    let _ = std::fs::remove_dir_all(&rig.dir);
}
