//! `learner run --resume` over a run directory whose checkpoint or dataset has another format
//! version: the built binary refuses it, naming the file and both versions, before it connects or
//! writes.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const CONFIG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../config/learn_pointmass.toml"
);

/// Every file under `dir` with its bytes, sorted by path.
fn snapshot(dir: &std::path::Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let bytes = std::fs::read(&p).unwrap();
                out.push((p, bytes));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn resume_refuses_a_checkpoint_written_before_format_versions_and_keeps_the_run_directory() {
    let tmp = tempfile::Builder::new()
        .prefix("learner-checkpoint-version-")
        .tempdir()
        .unwrap();
    let run_dir = tmp.path().join("run");
    std::fs::create_dir_all(run_dir.join("policies")).unwrap();
    let config = std::fs::read_to_string(CONFIG).unwrap();
    std::fs::write(run_dir.join("config.toml"), &config).unwrap();
    // A version-1 checkpoint (no `format_version`), as the learner wrote it before 2026-12-22.
    let v1 = r#"{"next_iteration":2,"next_policy_id":3,"next_request_id":4,"episodes_used":[[1,0]],"conditions":[{"step_mult":1.0,"eta":1.0,"policy_file":"it002_c0.policy","prior":{"rng":[1,2,3,4],"n_points":40,"gmm":null,"buffered":1}}]}"#;
    std::fs::write(run_dir.join("checkpoint.json"), v1).unwrap();
    std::fs::write(run_dir.join("episodes.dat"), b"").unwrap();
    let before = snapshot(&run_dir);

    let prefix = format!("ckv{}", std::process::id());
    let mut child = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["run", "--config", CONFIG, "--run-dir"])
        .arg(&run_dir)
        .args(["--resume", "--prefix", &prefix])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // It must refuse before it waits for a controller; one that waits is stopped and fails.
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("learner run --resume did not refuse the version-1 checkpoint within 60 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert_eq!(status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "{}: format version 1, this learner reads version 2; resume it with the learner that \
             wrote it, or start a new run directory",
            run_dir.join("checkpoint.json").display()
        )),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(
        snapshot(&run_dir),
        before,
        "nothing in the run directory changed"
    );
}

/// Runs `learner run --resume` over `run_dir`; returns its exit code and stderr (it must end
/// within 60 s: one that waits for a controller is stopped and fails).
fn resume(run_dir: &std::path::Path, tag: &str) -> (Option<i32>, String) {
    let prefix = format!("{tag}{}", std::process::id());
    let mut child = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["run", "--config", CONFIG, "--run-dir"])
        .arg(run_dir)
        .args(["--resume", "--prefix", &prefix])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("learner run --resume did not refuse within 60 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    (status.code(), stderr)
}

#[test]
fn resume_refuses_a_dataset_of_another_version_and_keeps_the_run_directory() {
    let tmp = tempfile::Builder::new()
        .prefix("learner-dataset-version-")
        .tempdir()
        .unwrap();
    let config = std::fs::read_to_string(CONFIG).unwrap();
    // A frame as version 1 wrote them (no file header), the header of version 2 (before the
    // per-step plan ids: read by the report, not appended to) and of a newer version 4.
    let frame = b"ALEP\x05\x00\x00\x00\x00\x00\x00\x00hello".to_vec();
    let mut v2 = b"ALDS\x02\x00\x00\x00".to_vec();
    v2.extend_from_slice(&frame);
    let mut newer = b"ALDS\x04\x00\x00\x00".to_vec();
    newer.extend_from_slice(&frame);
    for (bytes, found) in [(frame, 1), (v2, 2), (newer, 4)] {
        let run_dir = tmp.path().join(format!("run{found}"));
        std::fs::create_dir_all(run_dir.join("policies")).unwrap();
        std::fs::write(run_dir.join("config.toml"), &config).unwrap();
        std::fs::write(run_dir.join("episodes.dat"), &bytes).unwrap();
        // A demo run's record, which a resume would mark as resumed.
        let run_json = r#"{"format_version": 1, "plant": "pointmass", "clock": "sim", "seed": 1,
            "iterations": 2, "command_delay_periods": 1, "resumed": false, "time_scale": null,
            "kernels": "portable", "learner_version": "0.1.0"}"#;
        std::fs::write(run_dir.join("run.json"), run_json).unwrap();
        let before = snapshot(&run_dir);
        let (code, stderr) = resume(&run_dir, "dsv");
        assert_eq!(code, Some(2), "{stderr}");
        assert!(
            stderr.contains(&format!(
                "dataset {}: format version {found}, this learner reads version 3",
                run_dir.join("episodes.dat").display()
            )),
            "{stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert_eq!(
            snapshot(&run_dir),
            before,
            "nothing in the run directory changed"
        );
    }
}
