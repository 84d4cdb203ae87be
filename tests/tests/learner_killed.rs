//! Reliability, scenario 1: the learner is SIGKILLed in the middle of an iteration. The controller
//! keeps commanding the plant (no watchdog trip, no lost command), `learner run --resume` continues
//! from the last complete iteration, and the dataset has no duplicated episode; learning still
//! lowers the cost.
//!
//! On the wall clock (10× real time), not in lockstep: it shows that the controller keeps commanding
//! the plant, in real time, while no learner is there.

use std::time::{Duration, Instant};

use hil_tests::rig::RunAudit;
use hil_tests::{ChildGuard, set_key, workspace_bin};
use shared_types::link::unique_prefix;

#[test]
fn killed_learner_resumes_without_losing_or_duplicating_an_episode() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let dir = std::env::temp_dir().join(format!("armlearn_hil_kill_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let prefix = unique_prefix("kill");
    let token = "91919";
    let ctrl = std::fs::read_to_string(format!("{root}/config/arm2d.toml")).unwrap();
    let ctrl = set_key(
        &set_key(&set_key(&ctrl, "token", token), "time_scale", "10.0"),
        "stale_ticks",
        "200",
    );
    std::fs::write(dir.join("controller.toml"), ctrl).unwrap();
    let learn = std::fs::read_to_string(format!("{root}/config/learn_arm2d.toml")).unwrap();
    let learn = set_key(&set_key(&learn, "token", token), "iterations", "4");
    std::fs::write(dir.join("learn.toml"), learn).unwrap();
    let run_dir = dir.join("run");
    let (d, rd) = (dir.display().to_string(), run_dir.display().to_string());
    let summary_plant = dir.join("plant.json");

    let plant = ChildGuard::spawn(
        &workspace_bin("sim-plant").unwrap().display().to_string(),
        &[
            "serve",
            "--plant",
            "arm2d",
            "--prefix",
            &prefix,
            "--token",
            token,
            "--time-scale",
            "10",
        ],
    )
    .unwrap();
    let ctrl_summary = format!("{d}/controller.json");
    let mut controller = ChildGuard::spawn(
        &workspace_bin("controller-rt")
            .unwrap()
            .display()
            .to_string(),
        &[
            "--config",
            &format!("{d}/controller.toml"),
            "--prefix",
            &prefix,
            "--summary",
            &ctrl_summary,
        ],
    )
    .unwrap();
    let learner = workspace_bin("learner").unwrap().display().to_string();
    let args = [
        "run",
        "--config",
        &format!("{d}/learn.toml"),
        "--run-dir",
        &rd,
        "--prefix",
        &prefix,
    ];
    let mut first = ChildGuard::spawn(&learner, &args).unwrap();

    // Kill it once the first iteration is stored and the second is under way.
    let start = Instant::now();
    let metrics = run_dir.join("metrics.jsonl");
    loop {
        let lines = std::fs::read_to_string(&metrics)
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if lines >= 1 {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "the first iteration never completed"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    first.signal(9);
    let _ = first.wait_timeout(Duration::from_secs(10));
    let killed_at = Instant::now();

    // The controller goes on without it.
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        controller.wait_timeout(Duration::from_millis(10)).is_err(),
        "controller-rt is still running"
    );

    // The checkpoint carries what the step-size rule and the dynamics prior need to go on as
    // without the kill.
    let ck: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("checkpoint.json")).unwrap())
            .unwrap();
    let cond = &ck["conditions"][0];
    assert!(
        cond["step_estimates"]["predicted"].is_f64(),
        "step estimates in the checkpoint: {}",
        cond["step_estimates"]
    );
    // K = ⌊5 · 99 / 40⌋ = 12 clusters after one iteration, 20 (the most) after more.
    let k = if ck["next_iteration"] == 1 { 12 } else { 20 };
    assert_eq!(
        cond["prior"]["gmm"]["mu"].as_array().map(Vec::len),
        Some(k),
        "the prior's mixture in the checkpoint after {} iterations",
        ck["next_iteration"]
    );

    let resume = [&args[..], &["--resume"]].concat();
    let mut second = ChildGuard::spawn(&learner, &resume).unwrap();
    let (status, out) = second.wait_timeout(Duration::from_secs(900)).unwrap();
    assert!(status.success(), "resumed run failed: {out}");
    let resumed_s = killed_at.elapsed().as_secs_f64();
    println!("the resumed run ended {resumed_s:.1} s after the kill; summary {out}");

    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&metrics)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let its: Vec<u64> = lines
        .iter()
        .map(|m| m["iteration"].as_u64().unwrap())
        .collect();
    assert_eq!(its, vec![0, 1, 2, 3], "each iteration once");
    let s: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    // A sanity check, not a learning target: the resumed run lowers the cost (without a kill,
    // about 410 → 165–185 in these 4 iterations; in one CI run under load the update of
    // iteration 0 took a poor step and the step multiplier then fell: 410 → 314). A resume that
    // lost the controller or the model would stay near 410.
    assert!(
        s["mean_cost_last"].as_f64().unwrap() < 0.85 * s["mean_cost_first"].as_f64().unwrap(),
        "still learns: {s}"
    );

    // No (request, episode) stored twice.
    let npz = dir.join("d.npz");
    assert!(
        std::process::Command::new(&learner)
            .args(["export", "--run-dir", &rd, "--format", "npz", "--output"])
            .arg(&npz)
            .status()
            .unwrap()
            .success()
    );
    let script = r#"
import sys, zipfile, struct
z = zipfile.ZipFile(sys.argv[1])
def ints(n):
    b = z.read(n + '.npy'); hl = struct.unpack('<H', b[8:10])[0]
    return struct.unpack('<%dq' % (len(b[10+hl:]) // 8), b[10+hl:])
pairs = list(zip(ints('request_id'), ints('episode_id')))
print(len(pairs), len(set(pairs)))
"#;
    if let Ok(o) = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(&npz)
        .output()
    {
        let t = String::from_utf8_lossy(&o.stdout);
        let v: Vec<usize> = t
            .split_whitespace()
            .filter_map(|x| x.parse().ok())
            .collect();
        assert_eq!(v.len(), 2, "{t}");
        assert_eq!(v[0], v[1], "no episode stored twice: {t}");
        println!("dataset: {} episodes, all distinct", v[0]);
    }

    // The plant never lost its commands: stop it and read its summary.
    controller.signal(15);
    let _ = controller.wait_timeout(Duration::from_secs(10));
    plant.signal(15);
    let mut plant = plant;
    let (_, plant_out) = plant.wait_timeout(Duration::from_secs(10)).unwrap();
    let _ = summary_plant;
    let last = plant_out.lines().last().unwrap_or("{}");
    let ps: serde_json::Value = serde_json::from_str(last).unwrap_or_default();
    println!("plant: {ps}");
    // The controller's exit Hold may trip nothing (the plant is then holding); before that, none.
    assert_eq!(ps["commands_lost"].as_u64(), Some(0), "{ps}");
    assert_eq!(
        ps["watchdog_trips"].as_u64(),
        Some(0),
        "the plant never went without commands: {ps}"
    );
    let a = RunAudit::read(&run_dir);
    assert_eq!((a.duplicates, a.bad_fitted), (0, 0), "{a:?}");
    println!(
        "FIGURES scenario=1 faults_injected=1 episodes_stored_twice={} interrupted_fitted={} \
         clean_stored_not_fitted={} (the killed iteration's episodes: it restarts from its checkpoint) \
         plant_watchdog_trips={} commands_lost={} kill_to_resumed_run_done_s={:.1}",
        a.duplicates,
        a.bad_fitted,
        a.good_missing,
        ps["watchdog_trips"],
        ps["commands_lost"],
        resumed_s
    );
    let _ = std::fs::remove_dir_all(&dir);
}
