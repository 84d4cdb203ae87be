//! Helpers for the hardware-in-the-loop tests that start the real processes.
//!
//! Every test uses its own iceoryx2 prefix ([`shared_types::link::unique_prefix`]) and kills the
//! processes it started when it ends, pass or fail ([`ChildGuard`]).

use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

pub mod bridge;
pub mod rig;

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

    /// Starts `program` with `args`; stdout is piped, stderr goes to the file `log` (created).
    pub fn spawn_logged(
        program: &str,
        args: &[&str],
        log: &std::path::Path,
    ) -> std::io::Result<Self> {
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(log)?)
            .spawn()?;
        Ok(Self {
            child: Some(child),
            name: program.to_string(),
        })
    }

    /// [`Self::spawn_logged`] with extra environment variables (e.g. `LD_PRELOAD`).
    pub fn spawn_logged_with_env(
        program: &str,
        args: &[&str],
        env: &[(&str, &str)],
        log: &std::path::Path,
    ) -> std::io::Result<Self> {
        let child = Command::new(program)
            .args(args)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(log)?)
            .spawn()?;
        Ok(Self {
            child: Some(child),
            name: program.to_string(),
        })
    }

    /// Whether the process is still running (not exited, not reaped).
    pub fn running(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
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

/// The run's trust token (`token = N` of the `[run]` table) of a controller or learner
/// configuration file, as text: what `sim-plant serve --token` needs to accept the commands of a
/// controller-rt started with that file. Panics (a test helper) when the file has none.
pub fn run_token(config: &std::path::Path) -> String {
    let text = std::fs::read_to_string(config)
        .unwrap_or_else(|e| panic!("reading {}: {e}", config.display()));
    text.lines()
        .filter_map(|l| l.trim().strip_prefix("token"))
        .filter_map(|rest| rest.trim_start().strip_prefix('='))
        .map(|v| v.split('#').next().unwrap_or("").trim().to_string())
        .find(|v| v.parse::<u64>().is_ok())
        .unwrap_or_else(|| panic!("{}: no `token = N`", config.display()))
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

/// A finished `learner demo` run: its directory and what it wrote there.
pub struct DemoRun {
    /// The run directory.
    pub dir: std::path::PathBuf,
    /// `summary.json`.
    pub summary: serde_json::Value,
    /// `metrics.jsonl`, one value per line (what the seed fixes).
    pub metrics: Vec<serde_json::Value>,
    /// `timings.jsonl`, one value per line (the measured times of each iteration).
    pub timings: Vec<serde_json::Value>,
    /// `controller-summary.json` (controller-rt's `--summary`).
    pub controller: serde_json::Value,
    /// Wall time of the whole demo [s].
    pub wall_s: f64,
}

impl DemoRun {
    /// A number of `summary.json` (NaN when absent or null).
    pub fn f(&self, key: &str) -> f64 {
        self.summary[key].as_f64().unwrap_or(f64::NAN)
    }

    /// A number of every `metrics.jsonl` line, in order (NaN where absent or null).
    pub fn per_iteration(&self, key: &str) -> Vec<f64> {
        self.metrics
            .iter()
            .map(|m| m[key].as_f64().unwrap_or(f64::NAN))
            .collect()
    }

    /// Steps of the dataset's episodes whose recorded state equals the previous step's, bit for
    /// bit, and all steps. A moving, noise-driven arm never repeats a state: a repeat is a policy
    /// step that acted on the plant state an earlier step had already used.
    pub fn repeated_states(&self) -> (usize, usize) {
        let (episodes, _) = learner::dataset::Dataset::read(&self.dir.join("episodes.dat"))
            .unwrap_or_else(|e| panic!("the run's dataset: {e}"));
        let mut repeated = 0;
        let mut steps = 0;
        for e in &episodes {
            steps += e.x.len();
            repeated += e.x.windows(2).filter(|w| w[0] == w[1]).count();
        }
        (repeated, steps)
    }

    /// Prints the summary and the executor's counters, and removes the run directory.
    pub fn finish(self) {
        println!("summary: {}", self.summary);
        let c = &self.controller;
        println!(
            "controller-rt: ticks {} deadline misses {} episodes {} safety {}; wall time {:.1} s",
            c["ticks"], c["deadline_misses"], c["episodes"], c["safety_events"], self.wall_s
        );
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Runs `learner demo --plant PLANT ARGS...` in a fresh run directory (e.g. `&["--clock",
/// "sim"]`, or `&["--clock", "wall", "--time-scale", "10"]`) and waits up to `timeout` for it;
/// panics (this is for tests) unless it succeeded and printed where its report is. The directory
/// is left for [`DemoRun::finish`] to remove, so a failed assertion keeps it.
pub fn learner_demo(plant: &str, args: &[&str], timeout: Duration) -> DemoRun {
    let learner = workspace_bin("learner").unwrap();
    let dir = std::env::temp_dir().join(format!("armlearn_hil_{plant}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.display().to_string();
    let started = std::time::Instant::now();
    let mut all = vec!["demo", "--plant", plant, "--run-dir", &d];
    all.extend_from_slice(args);
    let mut demo = ChildGuard::spawn(&learner.display().to_string(), &all).unwrap();
    let (status, out) = demo.wait_timeout(timeout).unwrap();
    let wall_s = started.elapsed().as_secs_f64();
    assert!(
        status.success(),
        "learner demo {all:?} failed ({status:?}); logs in {d}"
    );
    assert!(
        out.trim().ends_with("report.md"),
        "prints where the report is: {out}"
    );
    let json = |name: &str| -> serde_json::Value {
        let text = std::fs::read_to_string(dir.join(name)).unwrap();
        serde_json::from_str(&text).unwrap()
    };
    let lines = |name: &str| -> Vec<serde_json::Value> {
        std::fs::read_to_string(dir.join(name))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    DemoRun {
        summary: json("summary.json"),
        controller: json("controller-summary.json"),
        metrics: lines("metrics.jsonl"),
        timings: lines("timings.jsonl"),
        dir,
        wall_s,
    }
}

pub use learner::cli::demo::set_key;

/// The controller's status heartbeat, watched from a test: the newest status, and waits on it.
pub struct StatusWatch {
    sub: shared_types::link::Sub<shared_types::StatusMsg>,
    /// The newest status received so far.
    pub last: Option<shared_types::StatusMsg>,
}

impl std::fmt::Debug for StatusWatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StatusWatch")
            .field("last", &self.last)
            .finish()
    }
}

impl StatusWatch {
    /// Subscribes to the status topic on `link`.
    pub fn new(link: &shared_types::link::Link) -> Result<Self, shared_types::link::LinkError> {
        Ok(Self {
            sub: link.subscriber()?,
            last: None,
        })
    }

    /// Reads what arrived; the newest status so far.
    pub fn poll(&mut self) -> Option<shared_types::StatusMsg> {
        let mut last = self.last;
        let _ = self.sub.drain(|s| last = Some(*s));
        self.last = last;
        last
    }

    /// Polls (calling `also` each time, for a test's other subscribers) until a status satisfies
    /// `f`; panics naming `what` and the last status after `secs` seconds.
    pub fn wait(
        &mut self,
        what: &str,
        secs: u64,
        mut also: impl FnMut(),
        f: impl Fn(&shared_types::StatusMsg) -> bool,
    ) -> shared_types::StatusMsg {
        let t0 = Instant::now();
        loop {
            also();
            if let Some(s) = self.poll()
                && f(&s)
            {
                return s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(secs),
                "timed out waiting for {what}; last status {:?}",
                self.last
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}
