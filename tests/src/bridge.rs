//! The real-arm rig: `jaco-bridge serve` over the project's stand-in for the vendor library
//! (`kinova-standin`), with `controller-rt` and `learner run` on the real-arm configurations
//! (`config/jaco2_real.toml`, `config/jaco2_real_controller.toml`, `config/learn_jaco2_real.toml`),
//! and the stand-in's call log read back: what reached "the arm".
//!
//! Every rig has its own iceoryx2 prefix, trust token and temporary directory; the processes it
//! starts are [`ChildGuard`]s, so they die with the test, pass or fail.

use std::path::{Path, PathBuf};
use std::time::Duration;

use shared_types::link::{monotonic_ns, unique_prefix};

use crate::rig::bin;
use crate::{ChildGuard, set_key};

/// The repository's root (this crate's parent).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

/// The file name of the stand-in library cargo builds.
pub const STANDIN_LIBRARY: &str = "libkinova_standin.so";

/// The folder holding the stand-in library of this build, `target/<profile>/` (the test
/// executable's profile), or `$KINOVA_STANDIN_DIR` if set. The library is a `cdylib`, which
/// `cargo nextest run` does not build for the tests of another package: build it first with
/// `cargo build -p kinova-standin` (scripts/test.sh does, before nextest). The error says so.
pub fn standin_sdk() -> Result<PathBuf, String> {
    let dir = match std::env::var_os("KINOVA_STANDIN_DIR") {
        Some(d) => PathBuf::from(d),
        None => {
            let exe = std::env::current_exe().map_err(|e| format!("current_exe: {e}"))?;
            exe.parent()
                .and_then(Path::parent)
                .map(Path::to_path_buf)
                .ok_or_else(|| format!("cannot find the target directory from {}", exe.display()))?
        }
    };
    let lib = dir.join(STANDIN_LIBRARY);
    if lib.is_file() {
        Ok(dir)
    } else {
        Err(format!(
            "{} is missing: build the stand-in library first (`cargo build -p kinova-standin`, \
             as scripts/test.sh does before nextest)",
            lib.display()
        ))
    }
}

/// Whose clock runs the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RigClock {
    /// Simulated time: the bridge is the lockstep's clock (`--clock sim`), the controller answers
    /// its ticks, the stand-in's base loop advances only when the bridge steps it
    /// (`clock = "stepped"`).
    Sim,
    /// Real time: the stand-in's own 100 Hz base-loop thread, the bridge's 10 ms grid, the
    /// controller's wall clock: what a real arm does.
    Wall,
}

/// The files and names of one real-arm rig.
#[derive(Debug)]
pub struct BridgeRig {
    /// The temporary directory (configurations, logs, summaries, the call log, the run directory).
    pub dir: PathBuf,
    /// The iceoryx2 prefix.
    pub prefix: String,
    /// The run's trust token (bridge, controller, learner).
    pub token: u64,
    /// The learner's run directory.
    pub run_dir: PathBuf,
    /// The stand-in's call log (JSON lines).
    pub call_log: PathBuf,
    /// The bridge's summary file (`--summary`).
    pub bridge_summary: PathBuf,
    /// The bridge's profile: `config/jaco2_real.toml` (on the wall clock a copy with the
    /// firmware's inactivity time at 150 ms, see [`BridgeRig::new`]).
    pub profile: PathBuf,
    /// The stand-in's configuration file (`KINOVA_STANDIN_CONFIG`).
    pub standin_cfg: PathBuf,
    /// The profile's `[limits] torque_max` [N·m].
    pub torque_max: Vec<f64>,
    /// The profile's `[limits] stale_command_ms` [ms] (the bridge leaves torque mode when the
    /// newest trusted command is older).
    pub stale_command_ms: f64,
    clock: RigClock,
    controller_cfg: PathBuf,
    learn_cfg: PathBuf,
}

fn read_config(name: &str) -> String {
    let p = repo_root().join("config").join(name);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// `[table] key` of a TOML text as a number, if it is there.
fn toml_number(text: &str, table: &str, key: &str) -> Option<f64> {
    let t: toml::Table = text.parse().ok()?;
    let v = t.get(table)?.get(key)?;
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

/// `[table] key` of a TOML text as a list of numbers (panics: a test's own configuration).
fn toml_floats(text: &str, table: &str, key: &str) -> Vec<f64> {
    let t: toml::Table = text.parse().unwrap_or_else(|e| panic!("TOML: {e}"));
    t.get(table)
        .and_then(|t| t.get(key))
        .and_then(toml::Value::as_array)
        .and_then(|a| {
            a.iter()
                .map(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
                .collect()
        })
        .unwrap_or_else(|| panic!("no [{table}] {key} list of numbers"))
}

impl BridgeRig {
    /// Writes the configurations: the controller's and the learner's real-arm files with the
    /// rig's token (the learner: `iterations` iterations, seed `seed`), and the stand-in's
    /// (`clock` as the rig's, the call log in the rig's directory, then `standin_extra`: more
    /// TOML lines, e.g. `"[faults]\ndisappear_after_periods = 300"`).
    pub fn new(
        name: &str,
        clock: RigClock,
        iterations: usize,
        seed: u64,
        standin_extra: &str,
    ) -> Self {
        let prefix = unique_prefix(name);
        let dir = std::env::temp_dir().join(format!("armlearn_{prefix}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("creating the rig directory");
        let token = ((u64::from(std::process::id()) << 16) ^ (monotonic_ns() & 0xffff)) | 1;
        let ctrl = set_key(
            &read_config("jaco2_real_controller.toml"),
            "token",
            &token.to_string(),
        );
        let learn = read_config("learn_jaco2_real.toml");
        let learn = set_key(&learn, "token", &token.to_string());
        let learn = set_key(&learn, "seed", &seed.to_string());
        let learn = set_key(&learn, "iterations", &iterations.to_string());
        let controller_cfg = dir.join("controller.toml");
        let learn_cfg = dir.join("learn.toml");
        std::fs::write(&controller_cfg, ctrl).expect("writing controller.toml");
        std::fs::write(&learn_cfg, learn).expect("writing learn.toml");
        let call_log = dir.join("calls.jsonl");
        let standin_cfg = dir.join("standin.toml");
        let clock_name = match clock {
            RigClock::Sim => "stepped",
            RigClock::Wall => "wall",
        };
        // The real-arm profile as shipped; the stand-in mimics the firmware it describes (the
        // real Jaco 2 reports about half its joint velocities: the profile's
        // reported_velocity_scale, which the bridge divides by).
        let real = read_config("jaco2_real.toml");
        let profile = match clock {
            RigClock::Sim => repo_root().join("config").join("jaco2_real.toml"),
            // On the wall clock, the one change: the firmware's inactivity fallback at 150 ms
            // instead of 100. The stand-in's base-loop thread, when the VM stalls it for up to
            // 10 periods, catches up with a burst of periods in which the commands the bridge
            // sent meanwhile do not count, and 100 ms of such a burst trips its inactivity
            // fallback although the bridge never stopped commanding (a stand-in artifact: a real
            // base keeps its own time). The bridge's own stale-command time (50 ms), which the
            // tests are about, is unchanged.
            RigClock::Wall => {
                let p = dir.join("jaco2_real.toml");
                std::fs::write(&p, set_key(&real, "torque_inactivity_ms", "150"))
                    .expect("writing the profile");
                p
            }
        };
        let torque_max = toml_floats(&real, "limits", "torque_max");
        let stale_command_ms = toml_number(&real, "limits", "stale_command_ms")
            .unwrap_or_else(|| panic!("config/jaco2_real.toml: no [limits] stale_command_ms"));
        let scale = toml_number(&real, "arm", "reported_velocity_scale").unwrap_or(1.0);
        std::fs::write(
            &standin_cfg,
            format!(
                "clock = \"{clock_name}\"\ncall_log = \"{}\"\nreported_velocity_scale = {scale:?}\n{standin_extra}\n",
                call_log.display()
            ),
        )
        .expect("writing standin.toml");
        Self {
            run_dir: dir.join("run"),
            bridge_summary: dir.join("bridge-summary.json"),
            dir,
            prefix,
            token,
            call_log,
            profile,
            standin_cfg,
            torque_max,
            stale_command_ms,
            clock,
            controller_cfg,
            learn_cfg,
        }
    }

    /// `jaco-bridge serve` on the stand-in (`--sdk target/<profile> --library
    /// libkinova_standin.so`) with the real-arm profile, the rig's token, prefix and clock, its
    /// summary to [`BridgeRig::bridge_summary`], then `extra` flags; stderr to `<dir>/bridge.log`.
    pub fn spawn_bridge(&self, extra: &[&str]) -> ChildGuard {
        let sdk = standin_sdk().unwrap_or_else(|e| panic!("{e}"));
        let sdk = sdk.display().to_string();
        let profile = self.profile.display().to_string();
        let token = self.token.to_string();
        let summary = self.bridge_summary.display().to_string();
        let clock = match self.clock {
            RigClock::Sim => "sim",
            RigClock::Wall => "wall",
        };
        let mut args = vec![
            "serve",
            "--sdk",
            &sdk,
            "--library",
            STANDIN_LIBRARY,
            "--config",
            &profile,
            "--token",
            &token,
            "--prefix",
            &self.prefix,
            "--clock",
            clock,
            "--summary",
            &summary,
        ];
        args.extend_from_slice(extra);
        let cfg = self.standin_cfg.display().to_string();
        ChildGuard::spawn_logged_with_env(
            &bin("jaco-bridge"),
            &args,
            &[("KINOVA_STANDIN_CONFIG", &cfg)],
            &self.dir.join("bridge.log"),
        )
        .expect("starting jaco-bridge")
    }

    /// `controller-rt` on the real-arm configuration (`--clock sim` in a simulated rig), its
    /// summary to `<dir>/<log>.json`; stderr to `<dir>/<log>.log`.
    pub fn spawn_controller(&self, log: &str) -> ChildGuard {
        let extra: &[&str] = match self.clock {
            RigClock::Sim => &["--clock", "sim"],
            RigClock::Wall => &[],
        };
        crate::rig::spawn_controller_in(&self.dir, &self.controller_cfg, &self.prefix, log, extra)
    }

    /// `learner run` on the real-arm configuration; stderr to `<dir>/learner.log`.
    pub fn spawn_learner(&self) -> ChildGuard {
        crate::rig::spawn_learner_in(
            &self.dir,
            &self.learn_cfg,
            &self.run_dir,
            &self.prefix,
            &["-q"],
        )
    }

    /// A log file's text (empty when missing).
    pub fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default()
    }

    /// The stand-in's call log so far.
    pub fn calls(&self) -> Vec<Call> {
        read_call_log(&self.call_log).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Polls the call log (every 20 ms) until `f` holds for it; panics naming `what`, the last
    /// calls and the bridge's log after `timeout`.
    pub fn wait_for_calls(
        &self,
        what: &str,
        timeout: Duration,
        f: impl Fn(&[Call]) -> bool,
    ) -> Vec<Call> {
        let t0 = std::time::Instant::now();
        loop {
            let calls = read_call_log(&self.call_log).unwrap_or_default();
            if f(&calls) {
                return calls;
            }
            if t0.elapsed() > timeout {
                let tail = &calls[calls.len().saturating_sub(5)..];
                panic!(
                    "timed out after {timeout:?} waiting for {what}; the last calls {tail:?}\nbridge:\n{}\ncontroller:\n{}",
                    self.log("bridge"),
                    self.log("controller")
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Polls until the arm is in torque mode now (see [`torque_mode_at`] for the log's last
    /// call) and the library received `n` torque commands since the last switch into it; returns
    /// the call log.
    pub fn wait_for_torque_mode(&self, n: usize, timeout: Duration) -> Vec<Call> {
        self.wait_for_calls(
            &format!("torque mode and {n} torque commands"),
            timeout,
            |calls| in_torque_mode_for(calls, n),
        )
    }

    /// The moment of a fault, read right after injecting it: the call log's last line.
    pub fn mark(&self) -> Mark {
        mark_of(&self.calls())
    }

    /// The bound, in base-loop periods, on a reaction to a stale command: the stale time in
    /// periods plus 2 (the cycle it is seen in and the one-period grid).
    pub fn stale_bound_periods(&self) -> u64 {
        (self.stale_command_ms / 10.0).ceil() as u64 + 2
    }

    /// The bridge's summary file (panics naming the file when it is missing or not JSON).
    pub fn summary(&self) -> serde_json::Value {
        read_json(&self.bridge_summary)
    }

    /// Removes the rig's directory (call it when the test passed; a failed one keeps it).
    pub fn remove(self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A process of the test's own on the command topic: it publishes `Command`s with the token it
/// is given (the run's, or a stranger's), as any local process could.
pub struct CommandSender {
    _link: shared_types::link::Link,
    pub_: shared_types::link::Pub<shared_types::Command>,
    seq: u64,
}

impl std::fmt::Debug for CommandSender {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CommandSender")
            .field("seq", &self.seq)
            .finish()
    }
}

impl CommandSender {
    /// Opens a command publisher on `prefix`.
    pub fn new(prefix: &str) -> Self {
        let link = shared_types::link::Link::open(prefix, "test-commander")
            .unwrap_or_else(|e| panic!("opening the link: {e}"));
        let pub_ = link
            .publisher()
            .unwrap_or_else(|e| panic!("a command publisher: {e}"));
        Self {
            _link: link,
            pub_,
            seq: 1_000_000,
        }
    }

    /// Publishes one torque command `u` (6 joints) with `token`.
    pub fn send(&mut self, token: u64, u: &[f64]) {
        let mut c = shared_types::Command::ZERO;
        self.seq += 1;
        c.seq = self.seq;
        c.stamp_ns = monotonic_ns();
        c.token = token;
        c.n_joints = u.len() as u32;
        c.u[..u.len()].copy_from_slice(u);
        self.pub_
            .send(&c)
            .unwrap_or_else(|e| panic!("publishing a command: {e}"));
    }
}

/// A JSON file (panics naming it).
pub fn read_json(p: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Waits up to `timeout` for `p` to exit; its exit code (`None`: killed by a signal) and stdout.
pub fn wait_exit(p: &mut ChildGuard, what: &str, timeout: Duration) -> (Option<i32>, String) {
    let (status, out) = p
        .wait_timeout(timeout)
        .unwrap_or_else(|e| panic!("{what}: {e}"));
    (status.code(), out)
}

/// One call the stand-in received (a line of its call log).
#[derive(Debug, Clone, PartialEq)]
pub struct Call {
    /// Order of the call, from 0.
    pub seq: u64,
    /// The base loop's period when it was received.
    pub period: u64,
    /// `CLOCK_MONOTONIC` [ns].
    pub t_ns: u64,
    /// The function (`SendAngularTorqueCommand`, ...) or `firmware` for a change the base made by
    /// itself.
    pub call: String,
    /// The return code (1 = success).
    pub ret: i64,
    /// The base's mode after the call (`position` / `torque`).
    pub mode: String,
    /// The first `joints` floats of an array argument (non-finite ones as NaN / ±∞).
    pub values: Option<Vec<f64>>,
    /// The int or float argument.
    pub arg: Option<f64>,
    /// A firmware event (`inactivity`, `max_velocity`, `device_gone`).
    pub event: Option<String>,
}

/// A number of the log: a JSON number, or the strings `"NaN"`, `"inf"`, `"-inf"`.
fn log_number(v: &serde_json::Value) -> Option<f64> {
    match v {
        serde_json::Value::Number(n) => n.as_f64(),
        serde_json::Value::String(s) => match s.as_str() {
            "NaN" => Some(f64::NAN),
            "inf" => Some(f64::INFINITY),
            "-inf" => Some(f64::NEG_INFINITY),
            _ => None,
        },
        _ => None,
    }
}

/// Reads a call log; an error names the file and line.
pub fn read_call_log(path: &Path) -> Result<Vec<Call>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("the stand-in's call log {}: {e}", path.display()))?;
    let mut calls = Vec::new();
    for (i, line) in text.lines().enumerate() {
        // The last line may be cut short by a process killed mid-write.
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = match serde_json::from_str(line) {
            Ok(v) => v,
            Err(_) if i + 1 == text.lines().count() => break,
            Err(e) => return Err(format!("{}:{}: {e}: {line}", path.display(), i + 1)),
        };
        let u = |k: &str| v[k].as_u64();
        let values = match &v["values"] {
            serde_json::Value::Array(a) => Some(
                a.iter()
                    .map(|x| {
                        log_number(x).ok_or_else(|| {
                            format!("{}:{}: a value is not a number: {x}", path.display(), i + 1)
                        })
                    })
                    .collect::<Result<Vec<f64>, String>>()?,
            ),
            _ => None,
        };
        calls.push(Call {
            seq: u("seq").ok_or_else(|| format!("{}:{}: no seq", path.display(), i + 1))?,
            period: u("period").unwrap_or(0),
            t_ns: u("t_ns").unwrap_or(0),
            call: v["call"].as_str().unwrap_or("").to_string(),
            ret: v["ret"].as_i64().unwrap_or(0),
            mode: v["mode"].as_str().unwrap_or("").to_string(),
            values,
            arg: log_number(&v["arg"]),
            event: v["event"].as_str().map(str::to_string),
        });
    }
    Ok(calls)
}

/// The torque commands the library received (`SendAngularTorqueCommand`) with an entry beyond
/// `torque_max` or not finite: `(seq, joint, value)`.
pub fn torques_beyond(calls: &[Call], torque_max: &[f64]) -> Vec<(u64, usize, f64)> {
    let mut out = Vec::new();
    for c in calls
        .iter()
        .filter(|c| c.call == "SendAngularTorqueCommand")
    {
        for (j, &v) in c.values.iter().flatten().enumerate() {
            let max = torque_max.get(j).copied().unwrap_or(0.0);
            // NaN is beyond too.
            if v.is_nan() || v.abs() > max {
                out.push((c.seq, j, v));
            }
        }
    }
    out
}

/// `SwitchTrajectoryTorque(mode)` calls (0 = position, 1 = torque) that returned 1.
pub fn switches(calls: &[Call], mode: i64) -> Vec<&Call> {
    calls
        .iter()
        .filter(|c| {
            c.call == "SwitchTrajectoryTorque"
                && c.ret == 1
                && c.arg.map(|a| a as i64) == Some(mode)
        })
        .collect()
}

/// The torque commands sent after the call with sequence number `seq` and before the next
/// switch into torque mode (a re-entry): they would have reached an arm meant to be in position
/// mode.
pub fn torques_after_until_reentry(calls: &[Call], seq: u64) -> Vec<&Call> {
    let mut out = Vec::new();
    for c in calls.iter().filter(|c| c.seq > seq) {
        if c.call == "SwitchTrajectoryTorque" && c.arg.map(|a| a as i64) == Some(1) {
            break;
        }
        if c.call == "SendAngularTorqueCommand" {
            out.push(c);
        }
    }
    out
}

/// The bridge's cycles between the last torque command before the call `sw` (a switch to
/// position mode) and `sw`: the `GetAngularPosition` calls in between (the bridge reads the arm
/// once per cycle, then sends the cycle's torques or switches). 1 = the switch came in the cycle
/// after the last torque, i.e. torque mode was left in the very cycle the bridge stopped
/// sending; `None` when no torque came before `sw`.
pub fn cycles_from_last_torque(calls: &[Call], sw: &Call) -> Option<usize> {
    let last = calls
        .iter()
        .filter(|c| c.seq < sw.seq && c.call == "SendAngularTorqueCommand")
        .map(|c| c.seq)
        .max()?;
    Some(
        calls
            .iter()
            .filter(|c| c.seq > last && c.seq < sw.seq && c.call == "GetAngularPosition")
            .count(),
    )
}

/// A moment in the call log: its last line when a fault was injected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mark {
    /// The last call's `seq` (later calls came after the fault).
    pub seq: u64,
    /// Its base-loop period.
    pub period: u64,
    /// Its `CLOCK_MONOTONIC` time [ns].
    pub t_ns: u64,
    /// Whether the arm was in torque mode then ([`torque_mode_at`]).
    pub torque: bool,
}

/// The mark of a call log: its last line (an empty log: seq 0, not in torque mode).
pub fn mark_of(calls: &[Call]) -> Mark {
    match calls.last() {
        Some(c) => Mark {
            seq: c.seq,
            period: c.period,
            t_ns: c.t_ns,
            torque: torque_mode_at(calls, c.seq),
        },
        None => Mark {
            seq: 0,
            period: 0,
            t_ns: 0,
            torque: false,
        },
    }
}

/// Whether the arm was in torque mode after the call `seq`: the last successful
/// `SwitchTrajectoryTorque` up to it asked for torque (1), and the base reported torque mode
/// after the call (no firmware fallback since).
pub fn torque_mode_at(calls: &[Call], seq: u64) -> bool {
    let upto = || calls.iter().rev().filter(move |c| c.seq <= seq);
    let last_switch = upto().find(|c| c.call == "SwitchTrajectoryTorque" && c.ret == 1);
    let last = upto().next();
    last_switch.is_some_and(|c| c.arg.map(|a| a as i64) == Some(1))
        && last.is_some_and(|c| c.mode == "torque")
}

/// Whether the log ends in torque mode with at least `n` torque commands since the last
/// successful switch into it.
pub fn in_torque_mode_for(calls: &[Call], n: usize) -> bool {
    let Some(last) = calls.last() else {
        return false;
    };
    let Some(on) = switches(calls, 1).last().map(|c| c.seq) else {
        return false;
    };
    torque_mode_at(calls, last.seq)
        && calls
            .iter()
            .filter(|c| c.seq > on && c.call == "SendAngularTorqueCommand")
            .count()
            >= n
}

/// The first `SwitchTrajectoryTorque(0)` (position mode; whatever it answered) after the call
/// `seq`.
pub fn first_position_switch_after(calls: &[Call], seq: u64) -> Option<&Call> {
    calls.iter().find(|c| {
        c.seq > seq && c.call == "SwitchTrajectoryTorque" && c.arg.map(|a| a as i64) == Some(0)
    })
}

/// The longest time [ms] between two consecutive calls from the call `from` to the call `to`:
/// the bridge calls the library every 10 ms cycle, so a gap of more than a few periods is the VM
/// (or the bridge) stalled — a window in which a bound in periods says nothing.
pub fn longest_gap_ms(calls: &[Call], from: u64, to: u64) -> f64 {
    let w: Vec<&Call> = calls
        .iter()
        .filter(|c| c.seq >= from && c.seq <= to && c.call != "firmware")
        .collect();
    w.windows(2)
        .map(|p| p[1].t_ns.saturating_sub(p[0].t_ns) as f64 * 1e-6)
        .fold(0.0, f64::max)
}

/// A stall of the VM in a test's window: the longest gap between calls beyond this [ms] (two
/// bridge cycles and a half) makes the attempt inconclusive; the test retries it.
pub const STALL_MS: f64 = 25.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_call_log_is_read_with_its_non_finite_values_and_a_cut_last_line() {
        let d = std::env::temp_dir().join(format!("armlearn_calllog_{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("calls.jsonl");
        std::fs::write(
            &p,
            concat!(
                r#"{"seq":0,"period":0,"t_ns":5,"call":"InitAPI","ret":1,"mode":"position"}"#,
                "\n",
                r#"{"seq":1,"period":3,"t_ns":9,"call":"SwitchTrajectoryTorque","ret":1,"mode":"torque","arg":1}"#,
                "\n",
                r#"{"seq":2,"period":4,"t_ns":9,"call":"SendAngularTorqueCommand","ret":1,"mode":"torque","values":[0.5,-20.5,"NaN",0,0,0]}"#,
                "\n",
                r#"{"seq":3,"period":4,"t_ns":9,"call":"SwitchTrajectoryTorque","ret":1,"mode":"position","arg":0}"#,
                "\n",
                r#"{"seq":4,"period":5,"t_ns":9,"call":"SendAngularTorqueCommand","ret":1,"mode":"position","values":[0,0,0,0,0,0]}"#,
                "\n",
                r#"{"seq":5,"per"#
            ),
        )
        .unwrap();
        let calls = read_call_log(&p).unwrap();
        assert_eq!(calls.len(), 5);
        assert_eq!(calls[1].arg, Some(1.0));
        let beyond = torques_beyond(&calls, &[10.0, 20.0, 10.0, 5.0, 5.0, 5.0]);
        assert_eq!(beyond.len(), 2, "{beyond:?}");
        assert_eq!((beyond[0].0, beyond[0].1, beyond[0].2), (2, 1, -20.5));
        assert!(beyond[1].2.is_nan());
        assert_eq!(switches(&calls, 0).len(), 1);
        assert_eq!(torques_after_until_reentry(&calls, 3).len(), 1);
        assert_eq!(cycles_from_last_torque(&calls, &calls[3]), Some(0));
        assert_eq!(cycles_from_last_torque(&calls, &calls[1]), None);
        // A bad line before the last one is an error naming the file and line.
        std::fs::write(&p, "{\"seq\":0}\nnot json\n{\"seq\":2}\n").unwrap();
        let e = read_call_log(&p).unwrap_err();
        assert!(e.contains("calls.jsonl:2"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn the_profiles_torque_limits_are_read() {
        let t = toml_floats(
            "[arm]\ntorque_max = [1.0]\n[limits]\n# x\ntorque_max = [10.0, 20.0, 5] # N·m\n",
            "limits",
            "torque_max",
        );
        assert_eq!(t, vec![10.0, 20.0, 5.0]);
    }
}
