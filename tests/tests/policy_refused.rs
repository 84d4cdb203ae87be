//! Reliability: controller-rt refuses some of the learner's policies (here its feedback bound,
//! `policy.max_feedback`, is set to 5 (m/s)/m, below the gains the point mass learns after a few
//! iterations). Each refusal takes the update back: the learner runs the previous controller
//! again and takes a halved step next time. The run completes, and no episode record is lost:
//! the request naming a refused policy ends with an aborted record of no steps, which is stored
//! (and counted as dropped) like every other record, so the dataset's episode ids are exactly
//! 1..=N, as many as the controller published.

use hil_tests::rig::Rig;
use shared_types::Zeroed;

#[test]
fn refused_policies_are_taken_back_and_every_episode_record_is_stored() {
    let rig = Rig::pointmass_with("refused", 8, &[("max_feedback", "5.0")]);
    let plant = rig.spawn_plant("plant");
    let ctrl = rig.spawn_controller("controller");
    let learner = rig.spawn_learner();
    let (cs, _ps, audit) = rig.finish(learner, ctrl, "controller", plant);
    let log = rig.log("learner");
    let refusals = log.matches("running the previous controller again").count();
    println!("refusals {refusals}; controller {cs}; audit {audit:?}");
    assert!(
        refusals >= 1,
        "the bound refuses at least one policy (the gains grow past 5): {log}"
    );
    assert!(
        cs["policies_rejected"].as_u64().unwrap_or(0) >= refusals as u64,
        "the controller counts its refusals: {cs}"
    );
    audit.assert_complete(8, 5);
    // Every record the controller published is stored once, ids 1..=N.
    let (episodes, damage) =
        learner::dataset::Dataset::read(&rig.run_dir.join("episodes.dat")).unwrap();
    assert!(!damage.repaired(), "dataset damaged: {damage}");
    let mut ids: Vec<u64> = episodes.iter().map(|e| e.episode_id).collect();
    ids.sort_unstable();
    let n = ids.len() as u64;
    assert_eq!(ids, (1..=n).collect::<Vec<_>>(), "episode ids complete");
    assert_eq!(cs["episodes"].as_u64(), Some(n), "{cs}");
    // Each refused request left one record (aborted, no steps), and nothing else is unclean. The
    // records of refusals during the iterations are counted as dropped in metrics.jsonl; one
    // during the final noise-free episode is not (it has no metrics line).
    assert_eq!(audit.unclean, refusals, "{audit:?}");
    // The last iteration's per-condition line (`iteration   7 condition 0: cost …`, logged by
    // learner::run): refusals logged before it happened during the iterations.
    let in_iterations = log.rfind(" condition 0: cost ").map_or(0, |end| {
        log[..end]
            .matches("running the previous controller again")
            .count()
    });
    assert_eq!(audit.dropped, in_iterations as u64, "{audit:?}\n{log}");
    // Each policy refused during the iterations is kept beside the one run instead, with the
    // gain the controller refused.
    let policies = rig.run_dir.join("policies");
    let mut kept: Vec<String> = std::fs::read_dir(&policies)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".refused"))
        .collect();
    kept.sort();
    assert_eq!(kept.len(), in_iterations, "{kept:?}\n{log}");
    for name in &kept {
        assert!(
            log.contains(&format!("kept as policies/{name}")),
            "{name}\n{log}"
        );
        let bytes = std::fs::read(policies.join(name)).unwrap();
        let mut p = shared_types::PolicyMsg::new_boxed();
        shared_types::encode::decode_policy(&bytes, &mut p).unwrap();
        let (t, dx, du) = (p.horizon as usize, p.dx as usize, p.du as usize);
        let max_k = (0..t)
            .flat_map(|s| (0..du).flat_map(move |i| (0..dx).map(move |j| (s, i, j))))
            .map(|(s, i, j)| p.feedback_at(s, i, j).abs())
            .fold(0.0, f64::max);
        assert!(max_k > 5.0, "{name}: max |K| {max_k}");
    }
    let _ = std::fs::remove_dir_all(&rig.dir);
}
