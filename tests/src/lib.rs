//! Helpers for the hardware-in-the-loop tests that start the real processes.
//!
//! Every test uses its own iceoryx2 prefix ([`shared_types::link::unique_prefix`]) and kills the
//! processes it started when it ends, pass or fail ([`ChildGuard`]).

use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A child process that is killed (and reaped) when the guard drops.
#[derive(Debug)]
pub struct ChildGuard {
    child: Option<Child>,
    name: String,
}

impl ChildGuard {
    /// Starts `program` with `args`; stdout is piped, stderr inherited.
    pub fn spawn(program: &str, args: &[&str]) -> std::io::Result<Self> {
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()?;
        Ok(Self {
            child: Some(child),
            name: program.to_string(),
        })
    }

    /// Like [`ChildGuard::spawn`], with stderr written to `stderr` (a log file the test reads).
    pub fn spawn_with_stderr(
        program: &str,
        args: &[&str],
        stderr: std::fs::File,
    ) -> std::io::Result<Self> {
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()?;
        Ok(Self {
            child: Some(child),
            name: program.to_string(),
        })
    }

    /// The process id.
    pub fn id(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// Waits up to `timeout` for the process to exit; returns its status and stdout.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Result<(ExitStatus, String), String> {
        let start = Instant::now();
        let Some(child) = self.child.as_mut() else {
            return Err(format!("{} was already reaped", self.name));
        };
        loop {
            match child.try_wait() {
                Ok(Some(status)) => {
                    let mut out = String::new();
                    if let Some(mut s) = child.stdout.take() {
                        use std::io::Read;
                        let _ = s.read_to_string(&mut out);
                    }
                    self.child = None;
                    return Ok((status, out));
                }
                Ok(None) if start.elapsed() > timeout => {
                    return Err(format!("{} did not exit within {timeout:?}", self.name));
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(10)),
                Err(e) => return Err(format!("waiting for {}: {e}", self.name)),
            }
        }
    }

    /// Sends a signal (e.g. `libc`'s SIGKILL = 9, SIGTERM = 15) to the process.
    pub fn signal(&self, sig: i32) {
        if let Some(c) = &self.child {
            // Safe: kill(2) with a pid we own.
            let _ = Command::new("kill")
                .arg(format!("-{sig}"))
                .arg(c.id().to_string())
                .status();
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Polls `f` until it returns `Some`, or `timeout` passes.
pub fn poll_until<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if start.elapsed() > timeout {
            return None;
        }
        std::thread::sleep(Duration::from_micros(50));
    }
}

/// The `sim-plant` binary of this build: `target/<profile>/sim-plant`, found from the test
/// executable's path (`target/<profile>/deps/<test>-<hash>`), or `$SIM_PLANT_BIN` if set.
///
/// Cargo's `CARGO_BIN_EXE_<name>` only names binaries of the test's own package, so the tests
/// look next to themselves; the binary must already be built, which `cargo test -p sim-plant -p
/// hil-tests` and CI's `cargo nextest run --workspace` do (they build every binary of the packages
/// they test before running any test). Returns an error naming the path when it is missing.
pub fn sim_plant_bin() -> Result<std::path::PathBuf, String> {
    if let Some(p) = std::env::var_os("SIM_PLANT_BIN") {
        return Ok(p.into());
    }
    workspace_bin("sim-plant")
}

/// Starts `learner demo --plant <plant> --time-scale 10 --run-dir <run_dir>`: the whole system
/// (sim-plant, controller-rt and the learner as three processes) at 10× real time.
pub fn learner_demo(plant: &str, run_dir: &std::path::Path) -> Result<ChildGuard, String> {
    let learner = workspace_bin("learner")?;
    let d = run_dir.display().to_string();
    let args = [
        "demo",
        "--plant",
        plant,
        "--time-scale",
        "10",
        "--run-dir",
        &d,
    ];
    ChildGuard::spawn(&learner.display().to_string(), &args)
        .map_err(|e| format!("starting {}: {e}", learner.display()))
}

/// A binary of the workspace (`learner`, `controller-rt`, `sim-plant`) in the target directory of
/// this test executable. `cargo test --workspace` and `cargo nextest run --workspace` build every
/// package's binaries before its integration tests run, so they are there.
pub fn workspace_bin(name: &str) -> Result<std::path::PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("current_exe: {e}"))?;
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .ok_or_else(|| format!("cannot find the target directory from {}", exe.display()))?;
    let bin = profile_dir.join(name);
    if bin.is_file() {
        Ok(bin)
    } else {
        Err(format!(
            "{} is missing: build it first (`cargo test --workspace` or `cargo build -p {name}`)",
            bin.display()
        ))
    }
}
