//! The controller and the plant cannot disagree about the robot: `sim-plant serve` publishes its
//! robot description on `<prefix>/robot`, and `controller-rt` compares it with its own model at
//! start-up. One link length changed on the controller's side: refused, exit 2, naming the joint,
//! the field and both values; the same model: it runs; no plant at all: refused, saying so.

use std::path::{Path, PathBuf};
use std::time::Duration;

use hil_tests::{ChildGuard, workspace_bin};
use shared_types::link::unique_prefix;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// A directory of this test's files, removed when the test ends (pass or fail).
struct Dir(PathBuf);

impl Dir {
    fn new(prefix: &str) -> Self {
        let d = std::env::temp_dir().join(format!("armlearn_{prefix}"));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A controller configuration (config/jaco2.toml) in `dir` whose robot model is `model`.
fn controller_config(dir: &Path, model: &str, wait_s: f64) -> String {
    let text = std::fs::read_to_string(format!("{ROOT}/config/jaco2.toml")).unwrap();
    let text = text.replace("model = \"jaco2\"", &format!("model = {model:?}"));
    let text = text.replace(
        "wait_for_description = 10.0",
        &format!("wait_for_description = {wait_s:.1}"),
    );
    assert!(text.contains(&format!("model = {model:?}")));
    let path = dir.join("controller.toml");
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

/// Runs controller-rt with `cfg` on `prefix` for at most `duration` s; its exit code and stderr.
fn run_controller(dir: &Path, cfg: &str, prefix: &str, duration: &str) -> (Option<i32>, String) {
    let log = dir.join("controller.log");
    let mut c = ChildGuard::spawn_logged(
        &workspace_bin("controller-rt")
            .unwrap()
            .display()
            .to_string(),
        &["--config", cfg, "--prefix", prefix, "--duration", duration],
        &log,
    )
    .unwrap();
    let (status, _) = c.wait_timeout(Duration::from_secs(60)).unwrap();
    (status.code(), std::fs::read_to_string(&log).unwrap())
}

/// `sim-plant serve` of the Jaco 2 with the token of the controller configuration `cfg`.
fn serve_jaco(prefix: &str, cfg: &str) -> ChildGuard {
    let token = hil_tests::run_token(Path::new(cfg));
    ChildGuard::spawn(
        &workspace_bin("sim-plant").unwrap().display().to_string(),
        &[
            "serve", "--plant", "jaco2", "--prefix", prefix, "--token", &token,
        ],
    )
    .unwrap()
}

#[test]
fn a_controller_whose_model_has_another_link_length_refuses_to_run_and_names_it() {
    let prefix = unique_prefix("robot_differs");
    let dir = Dir::new(&prefix);
    // The shipped j2n6s300 model with joint 3 (the upper arm) 1 cm longer.
    let model =
        std::fs::read_to_string(format!("{ROOT}/robot-model/models/jaco2_j2n6s300.toml")).unwrap();
    let changed = model.replacen(
        "origin_xyz = [0.0, -0.41, 0.0]",
        "origin_xyz = [0.0, -0.42, 0.0]",
        1,
    );
    assert_ne!(model, changed, "the model file has joint 3's origin");
    std::fs::write(dir.path().join("longer_arm.toml"), changed).unwrap();
    let cfg = controller_config(dir.path(), "longer_arm.toml", 20.0);
    let _plant = serve_jaco(&prefix, &cfg);
    let (code, log) = run_controller(dir.path(), &cfg, &prefix, "30");
    assert_eq!(code, Some(2), "exit code; log:\n{log}");
    assert!(
        log.contains(
            "robot model differs from the plant's: joint 3 origin y: plant -0.4100 m, controller -0.4200 m"
        ),
        "{log}"
    );
}

#[test]
fn a_controller_with_the_plants_model_runs() {
    let prefix = unique_prefix("robot_matches");
    let dir = Dir::new(&prefix);
    let cfg = controller_config(dir.path(), "jaco2", 20.0);
    let _plant = serve_jaco(&prefix, &cfg);
    let (code, log) = run_controller(dir.path(), &cfg, &prefix, "2");
    assert_eq!(code, Some(0), "exit code; log:\n{log}");
    assert!(log.contains("robot description matches"), "{log}");
}

#[test]
fn a_controller_refuses_to_run_when_no_plant_describes_its_robot() {
    let prefix = unique_prefix("robot_missing");
    let dir = Dir::new(&prefix);
    let cfg = controller_config(dir.path(), "jaco2", 1.0);
    let (code, log) = run_controller(dir.path(), &cfg, &prefix, "30");
    assert_eq!(code, Some(2), "exit code; log:\n{log}");
    assert!(
        log.contains(&format!(
            "the plant published no robot description on {prefix}/robot"
        )),
        "{log}"
    );
}
