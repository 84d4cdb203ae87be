//! Shared by the tests that load the stand-in library (`kinova-standin`).
//!
//! Needs the stand-in built (`cargo build -p kinova-standin`, or a test build of the workspace).
//! Each test loads its own copy of the library (a copy in a temporary SDK folder, named as the
//! vendor's `USBCommandLayerUbuntu.so`): a copy at another path is another instance, so tests
//! in one process do not share the stand-in's state. The stand-in reads its configuration from
//! `KINOVA_STANDIN_CONFIG` in `InitAPI`; the tests set it under one lock.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use jaco_bridge::config::BridgeConfig;
use jaco_bridge::vendor::DEFAULT_LIBRARY;

/// Serialises the environment variable and `InitAPI` across the tests of this process.
pub static ENV: Mutex<()> = Mutex::new(());

/// The SRDF home pose of the j2n6s300 [rad] (robot-model's named pose `home`): the model's
/// gravity torques there are about (0, −2.8, 5.4, −1.6, −0.05, 0) N·m.
pub const HOME: [f64; 6] = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];

/// The stand-in library of this build: `target/<profile>/libkinova_standin.so` (what `cargo
/// build -p kinova-standin` leaves), else its copy in `deps/` (what a test build of the
/// workspace, `cargo nextest run --workspace`, leaves).
pub fn standin_library() -> PathBuf {
    // The test binary is target/<profile>/deps/standin-<hash>.
    let exe = std::env::current_exe().unwrap();
    let deps = exe.parent().unwrap();
    let profile_dir = deps.parent().unwrap();
    let name = "libkinova_standin.so";
    [profile_dir.join(name), deps.join(name)]
        .into_iter()
        .find(|p| p.is_file())
        .unwrap_or_else(|| {
            panic!(
                "{} is missing: run `cargo build -p kinova-standin` first",
                profile_dir.join(name).display()
            )
        })
}

/// A temporary SDK folder holding a copy of the stand-in named as the vendor's command layer,
/// and the stand-in's configuration file.
pub struct Sdk {
    /// The folder.
    pub dir: tempfile::TempDir,
}

impl Sdk {
    pub fn new(standin_toml: &str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        std::fs::copy(standin_library(), dir.path().join(DEFAULT_LIBRARY)).unwrap();
        let log = dir.path().join("calls.jsonl");
        std::fs::write(
            dir.path().join("standin.toml"),
            format!(
                "call_log = {:?}\nreported_velocity_scale = 0.5\n{standin_toml}",
                log.display().to_string()
            ),
        )
        .unwrap();
        Sdk { dir }
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Runs `f` with `KINOVA_STANDIN_CONFIG` pointing at this folder's configuration.
    pub fn with_env<T>(&self, f: impl FnOnce() -> T) -> T {
        let _g = ENV.lock().unwrap_or_else(|e| e.into_inner());
        // SAFETY: every access to the environment in this test binary happens under `ENV`
        // (nextest runs one test per process anyway), so nothing reads it concurrently.
        unsafe { std::env::set_var("KINOVA_STANDIN_CONFIG", self.path().join("standin.toml")) };
        f()
    }

    /// The calls the stand-in received, one JSON object each.
    pub fn calls(&self) -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(self.path().join("calls.jsonl")).unwrap_or_default();
        text.lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }
}

/// config/jaco2_real.toml as it is (the stand-in's configurations below mimic the real arm's
/// velocity scale, 0.5).
pub fn real_profile() -> BridgeConfig {
    BridgeConfig::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/jaco2_real.toml"
    )))
    .unwrap()
}

pub fn deg(q: &[f64]) -> String {
    let v: Vec<String> = q.iter().map(|x| format!("{}", x.to_degrees())).collect();
    format!("[{}]", v.join(", "))
}

pub fn home_config() -> String {
    format!("clock = \"stepped\"\ninitial_q_deg = {}\n", deg(&HOME))
}
