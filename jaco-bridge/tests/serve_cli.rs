//! `jaco-bridge serve` and `stop` as processes, over the stand-in library
//! (`target/<profile>/libkinova_standin.so`, built by `cargo build -p kinova-standin`; CI's
//! `cargo nextest run --workspace` builds it): exit codes, the summary line and file, the dry run
//! seen from the library's call log, a vendor error mid-run, the stepped clock refused.

use std::path::{Path, PathBuf};
use std::process::{Child, Command as Proc, Output, Stdio};
use std::time::{Duration, Instant};

use shared_types::link::{Link, Pub, Sub, monotonic_ns, unique_prefix};
use shared_types::{Command, PlantState, StateFlags};

const TOKEN: u64 = 31337;

fn bridge() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_jaco-bridge"))
}

/// The folder holding the stand-in library (this test's target/<profile>).
fn sdk() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    let lib = dir.join("libkinova_standin.so");
    assert!(
        lib.is_file(),
        "{} is missing: build it first (cargo build -p kinova-standin)",
        lib.display()
    );
    dir
}

fn profile() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/jaco2_real.toml")
}

struct Run {
    dir: tempfile::TempDir,
    prefix: String,
}

impl Run {
    fn new(name: &str, standin: &str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("calls.jsonl");
        std::fs::write(
            dir.path().join("standin.toml"),
            format!(
                "reported_velocity_scale = 0.5\ncall_log = {:?}\n{standin}",
                log.display().to_string()
            ),
        )
        .unwrap();
        // The shipped profile with the two time limits a stall of the VM can trip (the host
        // stalls it for 10-160 ms every few seconds): these tests are about exits, counts and
        // the call log, not about the 50 ms stale-command time or the firmware's 100 ms
        // inactivity fallback (tests/tests/bridge_faults.rs keeps those).
        let shipped = std::fs::read_to_string(profile()).unwrap();
        let relaxed = shipped
            .replace("stale_command_ms = 50.0", "stale_command_ms = 1000.0")
            .replace("torque_inactivity_ms = 100", "torque_inactivity_ms = 2000");
        assert_ne!(relaxed, shipped, "the profile's time limits moved");
        std::fs::write(dir.path().join("profile.toml"), relaxed).unwrap();
        Self {
            dir,
            prefix: unique_prefix(name),
        }
    }

    fn relaxed_profile(&self) -> PathBuf {
        self.dir.path().join("profile.toml")
    }

    fn serve(&self, extra: &[&str]) -> Proc {
        self.serve_at(&sdk(), extra)
    }

    fn serve_at(&self, sdk_dir: &Path, extra: &[&str]) -> Proc {
        let mut p = Proc::new(bridge());
        p.arg("serve")
            .arg("--sdk")
            .arg(sdk_dir)
            .args(["--library", "libkinova_standin.so", "--config"])
            .arg(self.relaxed_profile())
            .args(["--prefix", &self.prefix])
            .arg("--summary")
            .arg(self.dir.path().join("summary.json"))
            .args(extra)
            .env(
                "KINOVA_STANDIN_CONFIG",
                self.dir.path().join("standin.toml"),
            )
            .env_remove("KINOVA_SDK_DIR");
        p
    }

    fn spawn(&self, extra: &[&str]) -> Guard {
        Guard(Some(
            self.serve(extra)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
        ))
    }

    fn stop(&self) -> Output {
        Proc::new(bridge())
            .args(["stop", "--prefix", &self.prefix, "--timeout", "30"])
            .output()
            .unwrap()
    }

    fn summary_file(&self) -> serde_json::Value {
        serde_json::from_str(
            &std::fs::read_to_string(self.dir.path().join("summary.json")).unwrap(),
        )
        .unwrap()
    }

    fn calls(&self) -> Vec<serde_json::Value> {
        std::fs::read_to_string(self.dir.path().join("calls.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }
}

/// A `serve` child that is killed (SIGKILL) and reaped when dropped: a test that fails before it
/// waits for the bridge leaves none running.
struct Guard(Option<Child>);

impl Guard {
    fn id(&self) -> u32 {
        self.0.as_ref().map_or(0, Child::id)
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn wait(mut child: Guard) -> (Output, serde_json::Value) {
    let out = child
        .0
        .take()
        .expect("a running child")
        .wait_with_output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let line = stdout.lines().last().unwrap_or("").to_string();
    let v = serde_json::from_str(&line).unwrap_or_else(|e| {
        panic!(
            "no summary line ({e}): {stdout}\nstderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out, v)
}

/// A controller in this process: answers each state with a trusted torque command.
struct Controller {
    states: Sub<PlantState>,
    commands: Pub<Command>,
    seq: u64,
    _link: Link,
}

impl Controller {
    fn open(prefix: &str) -> Self {
        let link = Link::open(prefix, "controller").unwrap();
        Self {
            states: link.subscriber().unwrap(),
            commands: link.publisher().unwrap(),
            seq: 0,
            _link: link,
        }
    }

    /// Answers for `d`; returns the states seen out of hold.
    fn run_for(&mut self, d: Duration, u: f64) -> u64 {
        let t0 = Instant::now();
        let mut out_of_hold = 0;
        while t0.elapsed() < d {
            while let Some(st) = self.states.receive_quiet().unwrap() {
                if !StateFlags(st.flags).has(StateFlags::HOLD) {
                    out_of_hold += 1;
                }
                let mut c = Command::ZERO;
                c.seq = self.seq;
                c.state_seq = st.seq;
                c.stamp_ns = monotonic_ns();
                c.token = TOKEN;
                c.n_joints = 6;
                c.u[..6].fill(u);
                self.commands.send(&c).unwrap();
                self.seq += 1;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        out_of_hold
    }
}

#[test]
fn serve_needs_the_token() {
    let r = Run::new("no_token", "");
    let out = r.serve(&["--duration", "1"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("needs the run's trust token: --token"),
        "{err}"
    );
}

#[test]
fn stop_with_no_bridge_running_fails_naming_the_prefix() {
    let r = Run::new("stop_none", "");
    let out = r.stop();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no jaco-bridge serve is running") && err.contains(&r.prefix),
        "{err}"
    );
}

#[test]
fn the_sim_clock_is_refused_when_the_library_runs_in_real_time() {
    let r = Run::new("sim_wall", "clock = \"wall\"\n");
    let out = r
        .serve(&["--token", "1", "--clock", "sim", "--duration", "1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--clock sim") && err.contains("ArmlearnStandInStep"),
        "{err}"
    );
}

#[test]
fn torque_mode_with_a_trusted_controller_then_stop_leaves_it_and_exits_0() {
    let r = Run::new("serve_stop", "");
    let child = r.spawn(&["--token", &TOKEN.to_string()]);
    let mut ctl = Controller::open(&r.prefix);
    let t0 = Instant::now();
    let mut out_of_hold = 0;
    while out_of_hold < 30 && t0.elapsed() < Duration::from_secs(30) {
        out_of_hold += ctl.run_for(Duration::from_millis(50), 0.02);
    }
    // `jaco-bridge stop` on a thread, the controller answering until it returns: a slow start of
    // the stop process must not make the commands stale.
    let stop = std::thread::scope(|sc| {
        let h = sc.spawn(|| r.stop());
        while !h.is_finished() {
            ctl.run_for(Duration::from_millis(20), 0.02);
        }
        h.join().unwrap()
    });
    assert_eq!(
        stop.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&stop.stderr)
    );
    let (out, s) = wait(child);
    assert!(out_of_hold >= 30, "never out of hold: {s}");
    assert_eq!(out.status.code(), Some(0));
    assert_eq!(s, r.summary_file(), "the file holds the line");
    assert_eq!(s["end"], "stop");
    assert_eq!(s["torque_mode_entries"], 1);
    assert_eq!(s["safety_events"]["user_stop"], 1);
    assert_eq!(s["max_abs_torque_sent"][0], 0.02);
    assert_eq!(s["safety_events_total"], 1, "{s}");
    let calls = r.calls();
    let switch = |arg: i64| {
        calls
            .iter()
            .filter(|c| c["call"] == "SwitchTrajectoryTorque" && c["arg"] == arg)
            .count()
    };
    assert_eq!(switch(1), 1, "torque mode entered once");
    // The last switch is to position mode, and no torque follows it.
    let last_switch = calls
        .iter()
        .rposition(|c| c["call"] == "SwitchTrajectoryTorque")
        .unwrap();
    assert_eq!(calls[last_switch]["arg"], 0);
    assert!(
        !calls[last_switch..]
            .iter()
            .any(|c| c["call"] == "SendAngularTorqueCommand")
    );
    let sent = calls
        .iter()
        .filter(|c| c["call"] == "SendAngularTorqueCommand")
        .count() as u64;
    assert_eq!(sent, s["torque_cycles"].as_u64().unwrap());
}

#[test]
fn a_dry_run_never_enters_torque_mode_nor_sends_a_torque() {
    let r = Run::new("dry_run", "");
    let child = r.spawn(&[
        "--token",
        &TOKEN.to_string(),
        "--dry-run",
        "--duration",
        "2",
    ]);
    let mut ctl = Controller::open(&r.prefix);
    let in_torque = ctl.run_for(Duration::from_millis(1500), 0.5);
    assert_eq!(in_torque, 0, "every state says HOLD");
    let (out, s) = wait(child);
    assert_eq!(out.status.code(), Some(0));
    assert_eq!(s["end"], "duration");
    assert!(s["would_send"].as_u64().unwrap() > 10, "{s}");
    assert_eq!(s["would_enter_torque_mode"], 1);
    assert_eq!(s["torque_mode_entries"], 0);
    assert_eq!(s["max_abs_torque_would_send"][2], 0.5);
    let calls = r.calls();
    assert!(
        !calls
            .iter()
            .any(|c| c["call"] == "SendAngularTorqueCommand")
    );
    assert!(
        !calls
            .iter()
            .any(|c| c["call"] == "SwitchTrajectoryTorque" && c["arg"] == 1)
    );
}

#[test]
fn the_device_gone_mid_run_ends_in_position_mode_with_exit_1() {
    let r = Run::new("gone", "[faults]\ndisappear_after_periods = 100\n");
    let child = r.spawn(&["--token", &TOKEN.to_string(), "--duration", "30"]);
    let mut ctl = Controller::open(&r.prefix);
    ctl.run_for(Duration::from_secs(2), 0.2);
    let (out, s) = wait(child);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(s["end"], "vendor_error");
    assert!(s["failure"].as_str().unwrap().contains("1011"), "{s}");
    assert_eq!(s["safety_events"]["vendor_error"], 1);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("ERROR_LIBUSB_NO_DEVICE"), "{err}");
}

#[test]
fn sigint_ends_with_130_and_sigterm_with_0_both_with_the_summary() {
    for (sig, code) in [(libc::SIGINT, 130), (libc::SIGTERM, 0)] {
        let r = Run::new("signal", "");
        let child = r.spawn(&["--token", &TOKEN.to_string()]);
        // In torque mode (out of hold) under a trusted controller when the signal comes.
        let mut ctl = Controller::open(&r.prefix);
        let t0 = Instant::now();
        let mut out_of_hold = 0;
        while out_of_hold < 30 {
            assert!(t0.elapsed() < Duration::from_secs(30), "never out of hold");
            out_of_hold += ctl.run_for(Duration::from_millis(50), 0.02);
        }
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(child.id() as i32, sig) };
        let (out, s) = wait(child);
        assert_eq!(out.status.code(), Some(code));
        assert_eq!(s["end"], "signal");
        assert_eq!(s["safety_events"]["shutdown"], 1);
        assert_eq!(s["torque_mode_entries"], 1, "{s}");
        // The arm left torque mode: the last switch is to position mode, no torque after it.
        let calls = r.calls();
        let last_switch = calls
            .iter()
            .rposition(|c| c["call"] == "SwitchTrajectoryTorque")
            .expect("switches");
        assert_eq!(calls[last_switch]["arg"], 0, "signal {sig}");
        assert_eq!(calls[last_switch]["ret"], 1, "signal {sig}");
        assert!(
            !calls[last_switch..]
                .iter()
                .any(|c| c["call"] == "SendAngularTorqueCommand"),
            "signal {sig}: a torque after the switch to position mode"
        );
    }
}

/// `check` or `serve` as a process; returns (exit code, stderr).
fn start_up(sub: &str, standin: &str, sdk_dir: Option<&Path>) -> (Option<i32>, String) {
    let r = Run::new("start_up", standin);
    let mut p = if sub == "serve" {
        r.serve_at(
            &sdk_dir.map_or_else(sdk, Path::to_path_buf),
            &["--token", "1", "--duration", "1"],
        )
    } else {
        let mut p = Proc::new(bridge());
        p.arg("check")
            .arg("--sdk")
            .arg(sdk_dir.map_or_else(sdk, Path::to_path_buf))
            .args(["--library", "libkinova_standin.so", "--config"])
            .arg(profile())
            .env("KINOVA_STANDIN_CONFIG", r.dir.path().join("standin.toml"));
        p
    };
    let out = p.output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn check_and_serve_exit_2_naming_the_cause_and_code_at_start_up() {
    let empty = tempfile::tempdir().unwrap();
    for sub in ["check", "serve"] {
        let (code, err) = start_up(sub, "[faults]\nno_device = true\n", None);
        assert_eq!(code, Some(2), "{sub}: {err}");
        assert!(
            err.contains("InitAPI returned 1015 (ERROR_NO_DEVICE_FOUND)"),
            "{sub}: {err}"
        );
        let (code, err) = start_up(sub, "[faults]\ncomm_layer_missing = true\n", None);
        assert_eq!(code, Some(2), "{sub}: {err}");
        assert!(
            err.contains("InitAPI returned 2002 (ERROR_LOAD_COMM_DLL)"),
            "{sub}: {err}"
        );
        let (code, err) = start_up(sub, "", Some(empty.path()));
        assert_eq!(code, Some(2), "{sub}: {err}");
        assert!(
            err.contains("library not found:") && err.contains("--sdk"),
            "{sub}: {err}"
        );
    }
}

#[test]
fn check_prints_the_arm_and_never_moves_it() {
    let r = Run::new("check_ok", "");
    let out = Proc::new(bridge())
        .arg("check")
        .arg("--sdk")
        .arg(sdk())
        .args(["--library", "libkinova_standin.so", "--config"])
        .arg(profile())
        .env("KINOVA_STANDIN_CONFIG", r.dir.path().join("standin.toml"))
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("serial PJ00000001"), "{text}");
    let calls = r.calls();
    assert!(
        !calls
            .iter()
            .any(|c| c["call"] == "SendAngularTorqueCommand")
    );
    assert!(
        !calls
            .iter()
            .any(|c| c["call"] == "SwitchTrajectoryTorque" && c["arg"] == 1)
    );
}
