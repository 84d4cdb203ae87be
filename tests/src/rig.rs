//! The fault-injection rig: a `learner run` over the real links on the point mass (the fastest
//! plant), 10× faster than real time, with probes on the controller's status and the plant's
//! admin service, and an audit of the run directory afterwards.
//!
//! Every rig has its own iceoryx2 prefix and temporary directory; the processes it starts are
//! [`ChildGuard`]s, so they die with the test, pass or fail.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use shared_types::link::{Link, Pub, Sub, monotonic_ns, unique_prefix};
use shared_types::{AdminMsg, AdminOp, AdminStatus, ControllerMode, StatusMsg};

use crate::{ChildGuard, set_key, workspace_bin};

/// Plant and controller seconds per wall second. The rig keeps the wall clock (not the lockstep of
/// `--clock sim`): its tests are about what real time does to the system — stalls, kills, late,
/// missing and bad states, watchdogs — which simulated time would take away.
pub const TIME_SCALE: f64 = 10.0;

/// The files and names of one rig.
#[derive(Debug)]
pub struct Rig {
    /// The temporary directory (configurations, logs, summaries, the run directory).
    pub dir: PathBuf,
    /// The iceoryx2 prefix.
    pub prefix: String,
    /// The learner's run directory.
    pub run_dir: PathBuf,
    /// The run's trust token (controller and learner configurations, `sim-plant serve --token`).
    pub token: u64,
    controller_cfg: PathBuf,
    learn_cfg: PathBuf,
}

/// A workspace binary's path (panics naming how to build it when it is missing).
pub(crate) fn bin(name: &str) -> String {
    workspace_bin(name)
        .unwrap_or_else(|e| panic!("{e}"))
        .display()
        .to_string()
}

impl Rig {
    /// Writes the configurations: config/pointmass.toml and config/learn_pointmass.toml with a
    /// per-run token, the time scale, the stale-state limit scaled with it (as `learner demo`
    /// does: 200 ticks = 0.2 s of wall time), `iterations` learning iterations, and a heartbeat
    /// time-out of 30 s (the learner waits that long for a controller that went away).
    pub fn pointmass(name: &str, iterations: usize) -> Self {
        Self::pointmass_with(name, iterations, &[])
    }

    /// [`Rig::pointmass`] with some keys of the controller's configuration set to other values
    /// (`(key, value)`, as TOML text).
    pub fn pointmass_with(name: &str, iterations: usize, controller_keys: &[(&str, &str)]) -> Self {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
        let prefix = unique_prefix(name);
        let dir = std::env::temp_dir().join(format!("armlearn_{prefix}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("creating the rig directory");
        let token = (u64::from(std::process::id()) << 8) ^ (monotonic_ns() & 0xffff);
        let read = |f: &str| {
            std::fs::read_to_string(format!("{root}/config/{f}"))
                .unwrap_or_else(|e| panic!("config/{f}: {e}"))
        };
        let ctrl = read("pointmass.toml");
        let ctrl = set_key(&ctrl, "token", &token.to_string());
        let ctrl = set_key(&ctrl, "time_scale", &format!("{TIME_SCALE:.1}"));
        let mut ctrl = set_key(&ctrl, "stale_ticks", "200");
        for (k, v) in controller_keys {
            ctrl = set_key(&ctrl, k, v);
        }
        let learn = read("learn_pointmass.toml");
        let learn = set_key(&learn, "token", &token.to_string());
        let learn = set_key(&learn, "iterations", &iterations.to_string());
        let learn = set_key(&learn, "heartbeat_timeout_s", "30.0");
        let controller_cfg = dir.join("controller.toml");
        let learn_cfg = dir.join("learn.toml");
        std::fs::write(&controller_cfg, ctrl).expect("writing controller.toml");
        std::fs::write(&learn_cfg, learn).expect("writing learn.toml");
        Self {
            run_dir: dir.join("run"),
            dir,
            prefix,
            token,
            controller_cfg,
            learn_cfg,
        }
    }

    /// `sim-plant serve --plant pointmass` at the time scale; stderr to `<dir>/<log>.log`.
    pub fn spawn_plant(&self, log: &str) -> ChildGuard {
        let ts = format!("{TIME_SCALE}");
        let token = self.token.to_string();
        let args = [
            "serve",
            "--plant",
            "pointmass",
            "--prefix",
            &self.prefix,
            "--token",
            &token,
            "--time-scale",
            &ts,
        ];
        ChildGuard::spawn_logged(
            &bin("sim-plant"),
            &args,
            &self.dir.join(format!("{log}.log")),
        )
        .expect("starting sim-plant")
    }

    /// `controller-rt` writing its summary to `<dir>/<log>.json`; stderr to `<dir>/<log>.log`.
    pub fn spawn_controller(&self, log: &str) -> ChildGuard {
        spawn_controller_in(&self.dir, &self.controller_cfg, &self.prefix, log, &[])
    }

    /// `learner run`; stderr to `<dir>/learner.log`.
    pub fn spawn_learner(&self) -> ChildGuard {
        spawn_learner_in(&self.dir, &self.learn_cfg, &self.run_dir, &self.prefix, &[])
    }

    /// Waits for the learner to finish (it must succeed), stops the controller and the plant, and
    /// returns the controller's summary (`<dir>/<controller_log>.json`), the plant's and the
    /// audit of the run directory.
    pub fn finish(
        &self,
        mut learner: ChildGuard,
        controller: ChildGuard,
        controller_log: &str,
        plant: ChildGuard,
    ) -> (serde_json::Value, serde_json::Value, RunAudit) {
        let (status, out) = learner
            .wait_timeout(Duration::from_secs(120))
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(
            status.success(),
            "the run completes: {out}\n{}",
            self.log("learner")
        );
        stop(controller, "controller-rt");
        let cs = self.controller_summary(controller_log);
        let ps = stop_and_read_summary(plant, "sim-plant");
        (cs, ps, RunAudit::read(&self.run_dir))
    }

    /// A log file's text (empty when missing).
    pub fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default()
    }

    /// A controller summary (`<dir>/<name>.json`).
    pub fn controller_summary(&self, name: &str) -> serde_json::Value {
        let p = self.dir.join(format!("{name}.json"));
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
    }
}

/// `controller-rt --config cfg --prefix prefix` with `extra` flags, its summary to
/// `<dir>/<log>.json` and stderr to `<dir>/<log>.log` (the rigs' one way to start it).
pub fn spawn_controller_in(
    dir: &Path,
    cfg: &Path,
    prefix: &str,
    log: &str,
    extra: &[&str],
) -> ChildGuard {
    let cfg = cfg.display().to_string();
    let summary = dir.join(format!("{log}.json")).display().to_string();
    let mut args = vec!["--config", &cfg, "--prefix", prefix, "--summary", &summary];
    args.extend_from_slice(extra);
    ChildGuard::spawn_logged(
        &bin("controller-rt"),
        &args,
        &dir.join(format!("{log}.log")),
    )
    .expect("starting controller-rt")
}

/// `learner run --config cfg --run-dir run_dir --prefix prefix` with `extra` flags; stderr to
/// `<dir>/learner.log`.
pub fn spawn_learner_in(
    dir: &Path,
    cfg: &Path,
    run_dir: &Path,
    prefix: &str,
    extra: &[&str],
) -> ChildGuard {
    let cfg = cfg.display().to_string();
    let rd = run_dir.display().to_string();
    let mut args = vec![
        "run",
        "--config",
        &cfg,
        "--run-dir",
        &rd,
        "--prefix",
        prefix,
    ];
    args.extend_from_slice(extra);
    ChildGuard::spawn_logged(&bin("learner"), &args, &dir.join("learner.log"))
        .expect("starting the learner")
}

/// Stops a process with SIGTERM, waits for it, and returns its stdout.
pub fn stop(mut p: ChildGuard, what: &str) -> String {
    p.signal(15);
    let (_, out) = p
        .wait_timeout(Duration::from_secs(20))
        .unwrap_or_else(|e| panic!("{what}: {e}"));
    out
}

/// Stops a process with SIGTERM and returns the JSON summary it printed last on stdout.
pub fn stop_and_read_summary(p: ChildGuard, what: &str) -> serde_json::Value {
    let out = stop(p, what);
    let last = out.lines().last().unwrap_or("");
    serde_json::from_str(last).unwrap_or_else(|e| panic!("{what} summary `{last}`: {e}"))
}

/// The controller's status heartbeats, read by the test (its own node on the rig's prefix).
pub struct StatusWatch {
    _link: Link,
    sub: Sub<StatusMsg>,
    /// Statuses read by [`StatusWatch::sleep`] and not yet looked at.
    backlog: std::collections::VecDeque<StatusMsg>,
    /// The newest status seen.
    pub last: Option<StatusMsg>,
}

impl std::fmt::Debug for StatusWatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StatusWatch")
            .field("last", &self.last)
            .finish()
    }
}

impl StatusWatch {
    /// Subscribes to `<prefix>/status`.
    pub fn open(prefix: &str, role: &str) -> Self {
        let link = Link::open(prefix, role).expect("opening the status probe");
        let sub = link.subscriber::<StatusMsg>().expect("status subscriber");
        Self {
            _link: link,
            sub,
            backlog: std::collections::VecDeque::new(),
            last: None,
        }
    }

    /// Reads every pending status (the backlog first); calls `each` on each, oldest first;
    /// returns the newest.
    pub fn poll(&mut self, mut each: impl FnMut(&StatusMsg)) -> Option<StatusMsg> {
        let mut last = self.last;
        for s in self.backlog.drain(..) {
            each(&s);
            last = Some(s);
        }
        let _ = self.sub.drain(|s| {
            each(s);
            last = Some(*s);
        });
        self.last = last;
        self.last
    }

    /// Sleeps for `d` while reading the statuses into the backlog (the subscriber's buffer
    /// holds 16: a longer sleep would lose the oldest), for the next [`StatusWatch::poll`].
    pub fn sleep(&mut self, d: Duration) {
        let t0 = Instant::now();
        while t0.elapsed() < d {
            let backlog = &mut self.backlog;
            let _ = self.sub.drain(|s| backlog.push_back(*s));
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Polls until a status satisfies `f` (checked on every status, oldest first), or panics
    /// after `timeout` naming `what`.
    pub fn until(
        &mut self,
        what: &str,
        timeout: Duration,
        f: impl Fn(&StatusMsg) -> bool,
    ) -> StatusMsg {
        let t0 = Instant::now();
        loop {
            let mut hit = None;
            self.poll(|s| {
                if hit.is_none() && f(s) {
                    hit = Some(*s);
                }
            });
            if let Some(s) = hit {
                return s;
            }
            assert!(
                t0.elapsed() < timeout,
                "timed out after {timeout:?} waiting for {what}; last status {:?}",
                self.last
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// After a fault sent at `fault_ns` while `before` was current: waits for the controller's
    /// hold (its safety-event count goes up, not in an episode), then for a later episode to
    /// run (it resumed). Returns the time from the fault to the hold's status \[ms\].
    pub fn hold_then_resume(&mut self, before: &StatusMsg, fault_ns: u64, what: &str) -> f64 {
        let held = self.until(what, Duration::from_secs(20), |s| {
            s.safety_events > before.safety_events
        });
        assert_ne!(
            held.mode,
            ControllerMode::RunEpisode as u32,
            "{what}: {held:?}"
        );
        self.until("a later episode", Duration::from_secs(30), |s| {
            s.mode == ControllerMode::RunEpisode as u32 && s.episodes_total > held.episodes_total
        });
        ms_between(fault_ns, held.stamp_ns)
    }

    /// Waits until the controller runs an episode and is `into` wall time into it (still
    /// running then): the moment to inject a fault mid-episode. Returns that status.
    pub fn mid_episode(&mut self, into: Duration, timeout: Duration) -> StatusMsg {
        let t0 = Instant::now();
        loop {
            let running = |s: &StatusMsg| s.mode == ControllerMode::RunEpisode as u32;
            let s = self.until("an episode", timeout, running);
            self.sleep(into);
            if let Some(now) = self.poll(|_| {})
                && running(&now)
                && now.episodes_total == s.episodes_total
            {
                return now;
            }
            assert!(t0.elapsed() < timeout, "no episode ran for {into:?}");
        }
    }
}

/// The test's client of the plant's admin service (fault injection).
pub struct AdminClient {
    _link: Link,
    tx: Pub<AdminMsg>,
    acks: Sub<AdminMsg>,
    seq: u64,
}

impl std::fmt::Debug for AdminClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AdminClient")
            .field("seq", &self.seq)
            .finish()
    }
}

impl AdminClient {
    /// Opens `<prefix>/admin` (publisher and ack subscriber).
    pub fn open(prefix: &str) -> Self {
        let link = Link::open(prefix, "fault-injector").expect("opening the admin client");
        let tx = link.publisher::<AdminMsg>().expect("admin publisher");
        let acks = link.subscriber::<AdminMsg>().expect("admin subscriber");
        Self {
            _link: link,
            tx,
            acks,
            seq: 0,
        }
    }

    /// Injects one fault and waits (up to 5 s) for the plant's ack, which must say `Applied`.
    /// Returns the monotonic time the request was sent \[ns\] and the ack.
    pub fn inject(&mut self, op: AdminOp, joint: u32, count: u32, value: f64) -> (u64, AdminMsg) {
        self.seq += 1;
        let m = AdminMsg::fault(self.seq, op, joint, count, value);
        let t0 = Instant::now();
        let sent_ns = monotonic_ns();
        self.tx.send(&m).expect("sending the admin request");
        loop {
            let mut ack = None;
            let _ = self.acks.drain(|a| {
                if !a.is_request() && a.seq == m.seq {
                    ack = Some(*a);
                }
            });
            if let Some(a) = ack {
                assert_eq!(
                    a.status,
                    AdminStatus::Applied as u32,
                    "{op:?} refused: {a:?}"
                );
                return (sent_ns, a);
            }
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "no ack for {op:?} from the plant"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// What the run directory says about the episodes: every record stored, every episode fitted
/// (the checkpoint's `episodes_used`), and the learner's per-iteration metrics.
#[derive(Debug, Clone, PartialEq)]
pub struct RunAudit {
    /// Records in the dataset.
    pub records: usize,
    /// Records stored twice (same request and episode id).
    pub duplicates: usize,
    /// Records that are not clean (aborted or with safety events).
    pub unclean: usize,
    /// Episodes fitted.
    pub used: usize,
    /// Fitted episodes whose record is missing or not clean (interrupted episodes fitted).
    pub bad_fitted: usize,
    /// Clean exploration records (noise seed ≠ 0) that were not fitted (good episodes lost).
    pub good_missing: usize,
    /// `episodes_dropped` summed over metrics.jsonl.
    pub dropped: u64,
    /// `episodes_used` per metrics line.
    pub used_per_iteration: Vec<u64>,
    /// Iterations in metrics.jsonl, in order.
    pub iterations: Vec<u64>,
}

impl RunAudit {
    /// Episodes lost: interrupted ones fitted plus good ones not fitted (must be 0).
    pub fn lost(&self) -> usize {
        self.bad_fitted + self.good_missing
    }

    /// Reads `run_dir` (after the learner exited).
    pub fn read(run_dir: &Path) -> Self {
        let (ds, _) = learner::dataset::Dataset::open(&run_dir.join("episodes.dat"))
            .unwrap_or_else(|e| panic!("dataset: {e}"));
        let eps = ds.episodes();
        let ck: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(run_dir.join("checkpoint.json")).expect("checkpoint.json"),
        )
        .expect("checkpoint.json is JSON");
        let used: Vec<(u64, u64)> = ck["episodes_used"]
            .as_array()
            .expect("episodes_used")
            .iter()
            .map(|p| (p[0].as_u64().unwrap_or(0), p[1].as_u64().unwrap_or(0)))
            .collect();
        let mut ids: Vec<(u64, u64)> = eps.iter().map(|e| (e.request_id, e.episode_id)).collect();
        ids.sort_unstable();
        ids.dedup();
        let bad_fitted = used
            .iter()
            .filter(|(r, e)| {
                !eps.iter()
                    .any(|x| x.request_id == *r && x.episode_id == *e && x.clean)
            })
            .count();
        let good_missing = eps
            .iter()
            .filter(|x| x.clean && x.noise_seed != 0)
            .filter(|x| !used.contains(&(x.request_id, x.episode_id)))
            .count();
        let metrics: Vec<serde_json::Value> =
            std::fs::read_to_string(run_dir.join("metrics.jsonl"))
                .expect("metrics.jsonl")
                .lines()
                .map(|l| serde_json::from_str(l).expect("a metrics line is JSON"))
                .collect();
        Self {
            records: eps.len(),
            duplicates: eps.len() - ids.len(),
            unclean: eps.iter().filter(|x| !x.clean).count(),
            used: used.len(),
            bad_fitted,
            good_missing,
            dropped: metrics
                .iter()
                .map(|m| m["episodes_dropped"].as_u64().unwrap_or(0))
                .sum(),
            used_per_iteration: metrics
                .iter()
                .map(|m| m["episodes_used"].as_u64().unwrap_or(0))
                .collect(),
            iterations: metrics
                .iter()
                .map(|m| m["iteration"].as_u64().unwrap_or(u64::MAX))
                .collect(),
        }
    }

    /// Asserts a complete run: `iterations` metrics lines in order, `per_iteration` episodes
    /// fitted in each, no episode stored twice, none lost.
    pub fn assert_complete(&self, iterations: u64, per_iteration: u64) {
        assert_eq!(
            self.iterations,
            (0..iterations).collect::<Vec<_>>(),
            "each iteration once: {self:?}"
        );
        assert!(
            self.used_per_iteration.iter().all(|&u| u == per_iteration),
            "{self:?}"
        );
        assert_eq!((self.duplicates, self.lost()), (0, 0), "{self:?}");
    }

    /// Asserts at least `faults` episodes dropped (counted in metrics.jsonl), and exactly the
    /// records that are not clean.
    pub fn assert_dropped_at_least(&self, faults: u64) {
        assert!(
            self.dropped >= faults,
            "every bad episode dropped and counted: {self:?}"
        );
        assert_eq!(self.dropped as usize, self.unclean, "{self:?}");
    }

    /// Whether the dataset holds the episode.
    pub fn has(run_dir: &Path, request_id: u64, episode_id: u64) -> bool {
        learner::dataset::Dataset::open(&run_dir.join("episodes.dat"))
            .map(|(d, _)| d.contains(request_id, episode_id))
            .unwrap_or(false)
    }
}

/// Unsafe commands the plant received (its `sim-plant serve` summary): non-finite entries,
/// entries beyond its limits (clamped), and commands computed from a state it corrupted.
pub fn unsafe_commands(plant_summary: &serde_json::Value) -> u64 {
    [
        "rejected_non_finite",
        "commands_clamped",
        "commands_from_faulted_states",
    ]
    .iter()
    .map(|k| {
        plant_summary[*k]
            .as_u64()
            .unwrap_or_else(|| panic!("no {k} in {plant_summary}"))
    })
    .sum()
}

/// Milliseconds from `from_ns` to `to_ns` (monotonic clock, shared by the processes).
pub fn ms_between(from_ns: u64, to_ns: u64) -> f64 {
    to_ns as f64 * 1e-6 - from_ns as f64 * 1e-6
}
