//! The soak with faults (`scripts/soak.sh`, not in CI): `sim-plant serve`, `controller-rt` and
//! `learner run` on the point mass, on the wall clock at a time scale, for a set wall time, while a
//! seeded fault injector kills and restarts the learner, stalls the plant, sends bad and untrusted
//! policies and forged learner-link messages, and loads the CPU. At the end it stops everything
//! cleanly, audits the run directory and the summaries, and writes the figures.
//!
//! `soak --out DIR [--duration-s 1800] [--time-scale 5] [--seed 1] [--bin-dir DIR]
//!  [--prefix P] [--mean-gap-s 12]`
//!
//! Checks: no episode lost or stored twice (the controller's episode ids against the dataset),
//! no command beyond the limits at the plant (its own summary), no panic (the logs and exit
//! codes), every safety event explained (each one the controller's status reported falls in the
//! window of an injected fault that causes its kind, or is a limit breach of an exploring
//! episode), every bad or untrusted policy refused, no forged record stored. Writes
//! `DIR/figures.md` and `DIR/figures.json` (and keeps the logs, configurations and run
//! directory in `DIR`); prints the table. Exit 0 when every check passed, 1 when one failed, 2 on
//! a bad flag, 130 when interrupted (the figures so far are still written).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hil_tests::rig::{RunAudit, unsafe_commands};
use hil_tests::{ChildGuard, set_key};
use serde_json::{Value, json};
use shared_types::link::{Link, Pub, Sub, monotonic_ns, shutdown_requested};
use shared_types::rng::Rng;
use shared_types::{
    AdminMsg, AdminOp, AdminStatus, PolicyHeader, PolicyMsg, SafetyEvent, StatusMsg, Zeroed,
};

/// The soak (see the module doc).
#[derive(Debug, clap::Parser)]
#[command(
    version,
    after_help = "Exit codes: 0 every check passed, 1 a check failed or a process could not run, 2 bad flag, 130 interrupted."
)]
struct Args {
    /// Output folder (logs, configurations, run directory, figures.md, figures.json).
    #[arg(long)]
    out: PathBuf,
    /// Wall time of the soak [s] (faults run until then; the stop and the audit come after).
    #[arg(long, default_value_t = 1800.0)]
    duration_s: f64,
    /// Plant and controller seconds per wall second.
    #[arg(long, default_value_t = 5.0)]
    time_scale: f64,
    /// Seed of the fault schedule (and of the run's token).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Mean wall time between two faults [s].
    #[arg(long, default_value_t = 12.0)]
    mean_gap_s: f64,
    /// Folder of the binaries (sim-plant, controller-rt, learner, link-peer); default: this
    /// binary's folder.
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// iceoryx2 prefix (default: unique to this process).
    #[arg(long)]
    prefix: Option<String>,
    #[command(flatten)]
    verbosity: cli_common::Verbosity,
}

/// The point mass's policy shape (config/learn_pointmass.toml).
const DX: u32 = 4;
const DU: u32 = 2;
const HORIZON: u32 = 100;
const DT: f64 = 0.05;
/// What `link-peer --role forge` adds to the episode id of a record it forges (its
/// `FORGED_EPISODE_OFFSET`): ids from here in the dataset are forged ones.
const FORGED_BASE: u64 = 1_000_000;

/// The kinds of fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    LearnerKill,
    PlantStop,
    PlantDropStates,
    BadPolicy,
    UntrustedPolicy,
    Forged,
    CpuLoad,
}

impl Kind {
    const ALL: [Kind; 7] = [
        Kind::LearnerKill,
        Kind::PlantStop,
        Kind::PlantDropStates,
        Kind::BadPolicy,
        Kind::UntrustedPolicy,
        Kind::Forged,
        Kind::CpuLoad,
    ];
    fn name(self) -> &'static str {
        match self {
            Kind::LearnerKill => "learner SIGKILL + resume",
            Kind::PlantStop => "plant SIGSTOP/SIGCONT",
            Kind::PlantDropStates => "plant drops states (admin)",
            Kind::BadPolicy => "bad policy (run token)",
            Kind::UntrustedPolicy => "untrusted policy (wrong token)",
            Kind::Forged => "forged records + statuses (no token)",
            Kind::CpuLoad => "CPU load (busy loop per core)",
        }
    }
    fn key(self) -> &'static str {
        match self {
            Kind::LearnerKill => "learner_kill",
            Kind::PlantStop => "plant_stop",
            Kind::PlantDropStates => "plant_drop_states",
            Kind::BadPolicy => "bad_policy",
            Kind::UntrustedPolicy => "untrusted_policy",
            Kind::Forged => "forged",
            Kind::CpuLoad => "cpu_load",
        }
    }
    /// Whether a fault of this kind can make the controller hold on a stale state (or the plant
    /// hold for want of commands).
    fn explains_stale(self) -> bool {
        matches!(
            self,
            Kind::PlantStop | Kind::PlantDropStates | Kind::CpuLoad
        )
    }
}

/// One injected fault: its kind, what exactly, and its window on the monotonic clock \[ns\].
#[derive(Debug, Clone)]
struct Fault {
    kind: Kind,
    what: String,
    start_ns: u64,
    end_ns: u64,
}

/// A safety event seen on the status: when, how many, the bits of the last kind.
#[derive(Debug, Clone, Copy)]
struct SafetySeen {
    stamp_ns: u64,
    count: u64,
    bits: u32,
}

/// What the soak's status subscriber saw.
#[derive(Default)]
struct Seen {
    last: Option<StatusMsg>,
    /// (episodes_total after, stamp) at each increase: episode id n was published at the first
    /// stamp whose total is ≥ n.
    episodes: Vec<(u64, u64)>,
    safety: Vec<SafetySeen>,
    /// (stamp, deadline misses since the previous status) where misses were counted.
    misses: Vec<(u64, u64)>,
    statuses: u64,
    /// Statuses that were not the controller's (a seq far from the running one's): forged ones
    /// that reached this subscriber.
    odd_statuses: u64,
}

struct Soak {
    args: Args,
    bin_dir: PathBuf,
    prefix: String,
    token: u64,
    learn_cfg: PathBuf,
    controller_cfg: PathBuf,
    run_dir: PathBuf,
    _link: Link,
    status: Sub<StatusMsg>,
    policy: Pub<PolicyMsg>,
    admin: Pub<AdminMsg>,
    acks: Sub<AdminMsg>,
    admin_seq: u64,
    seen: Seen,
    faults: Vec<Fault>,
    /// Bad policies sent: (id, what, refused with).
    policies: Vec<(u64, String, Option<String>)>,
    learners: u32,
    learner_exits: Vec<String>,
    /// Each time no learner ran (a kill, the final stop): the largest episode id stored before
    /// it, and when a learner listened again (u64::MAX: never).
    gaps: Vec<(u64, u64)>,
    /// Bad policies whose id a status showed as the active policy.
    installed: Vec<u64>,
    /// Forged records and statuses published (what link-peer says it sent).
    forged_sent: u64,
    forged_statuses: u64,
    notes: Vec<String>,
}

fn main() {
    let args = <Args as clap::Parser>::parse();
    cli_common::init_logging(args.verbosity);
    shared_types::link::install_shutdown_handler();
    let code = match run(args) {
        Ok(true) => 0,
        Ok(false) => 1,
        Err(e) => {
            eprintln!("soak: {e}");
            1
        }
    };
    // Interrupted: 130, whatever the checks of the shortened soak said.
    let code = if shutdown_requested() { 130 } else { code };
    std::process::exit(code);
}

fn bad_flag(msg: &str) -> ! {
    eprintln!("soak: {msg}");
    std::process::exit(2);
}

fn run(args: Args) -> Result<bool, String> {
    if !(args.duration_s.is_finite() && args.duration_s >= 30.0) {
        bad_flag(&format!(
            "--duration-s {}: must be at least 30 s",
            args.duration_s
        ));
    }
    if !(args.time_scale.is_finite() && (1.0..=20.0).contains(&args.time_scale)) {
        bad_flag(&format!(
            "--time-scale {}: must be 1 to 20",
            args.time_scale
        ));
    }
    if !(args.mean_gap_s.is_finite() && args.mean_gap_s >= 2.0) {
        bad_flag(&format!(
            "--mean-gap-s {}: must be at least 2 s",
            args.mean_gap_s
        ));
    }
    let bin_dir = match &args.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()
            .map_err(|e| format!("current_exe: {e}"))?
            .parent()
            .map(Path::to_path_buf)
            .ok_or("no folder of this binary")?,
    };
    for b in ["sim-plant", "controller-rt", "learner", "link-peer"] {
        if !bin_dir.join(b).is_file() {
            bad_flag(&format!(
                "{} is missing: build the binaries first (`cargo build --release --workspace --bins`)",
                bin_dir.join(b).display()
            ));
        }
    }
    if args.out.exists() && std::fs::read_dir(&args.out).map_or(true, |mut d| d.next().is_some()) {
        bad_flag(&format!(
            "--out {}: exists and is not empty (the soak never overwrites a soak)",
            args.out.display()
        ));
    }
    std::fs::create_dir_all(&args.out)
        .map_err(|e| format!("creating {}: {e}", args.out.display()))?;
    let prefix = args
        .prefix
        .clone()
        .unwrap_or_else(|| shared_types::link::unique_prefix(&format!("soak{}", args.seed)));
    shared_types::link::validate_prefix(&prefix).unwrap_or_else(|e| bad_flag(&e.to_string()));

    // Configurations: the published point-mass ones with the run's token, the time scale and the
    // rig's stale-state limit (200 ticks of 100 Hz: 0.4 s of wall time at 5x), a learner run that outlasts the
    // soak (it is stopped at the end) and waits 30 s for a controller that went away.
    let mut rng = Rng::new(args.seed);
    let token = 1 + (rng.next_u64() >> 16);
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let read = |f: &str| {
        std::fs::read_to_string(root.join("config").join(f)).map_err(|e| format!("config/{f}: {e}"))
    };
    let ctrl = read("pointmass.toml")?;
    let ctrl = set_key(&ctrl, "token", &token.to_string());
    let ctrl = set_key(&ctrl, "time_scale", &format!("{:.1}", args.time_scale));
    let ctrl = set_key(&ctrl, "stale_ticks", "200");
    let learn = read("learn_pointmass.toml")?;
    let learn = set_key(&learn, "token", &token.to_string());
    let learn = set_key(&learn, "iterations", "100000");
    let learn = set_key(&learn, "heartbeat_timeout_s", "30.0");
    let controller_cfg = args.out.join("controller.toml");
    let learn_cfg = args.out.join("learn.toml");
    std::fs::write(&controller_cfg, ctrl).map_err(|e| e.to_string())?;
    std::fs::write(&learn_cfg, learn).map_err(|e| e.to_string())?;

    let link = Link::open(&prefix, "soak").map_err(|e| e.to_string())?;
    let status = link.subscriber::<StatusMsg>().map_err(|e| e.to_string())?;
    let policy = link.publisher::<PolicyMsg>().map_err(|e| e.to_string())?;
    let admin = link.publisher::<AdminMsg>().map_err(|e| e.to_string())?;
    let acks = link.subscriber::<AdminMsg>().map_err(|e| e.to_string())?;
    let mut s = Soak {
        run_dir: args.out.join("run"),
        args,
        bin_dir,
        prefix,
        token,
        learn_cfg,
        controller_cfg,
        _link: link,
        status,
        policy,
        admin,
        acks,
        admin_seq: 0,
        seen: Seen::default(),
        faults: Vec::new(),
        policies: Vec::new(),
        learners: 0,
        learner_exits: Vec::new(),
        gaps: Vec::new(),
        installed: Vec::new(),
        forged_sent: 0,
        forged_statuses: 0,
        notes: Vec::new(),
    };
    s.soak(rng)
}

impl Soak {
    fn bin(&self, name: &str) -> String {
        self.bin_dir.join(name).display().to_string()
    }

    fn spawn(&self, name: &str, args: &[&str], log: &str) -> Result<ChildGuard, String> {
        ChildGuard::spawn_logged(&self.bin(name), args, &self.args.out.join(log))
            .map_err(|e| format!("starting {name}: {e}"))
    }

    fn spawn_learner(&mut self, resume: bool) -> Result<ChildGuard, String> {
        self.learners += 1;
        let (cfg, rd) = (
            self.learn_cfg.display().to_string(),
            self.run_dir.display().to_string(),
        );
        let mut a = vec![
            "run",
            "--config",
            &cfg,
            "--run-dir",
            &rd,
            "--prefix",
            &self.prefix,
        ];
        if resume {
            a.push("--resume");
        }
        let log = format!("learner-{}.log", self.learners);
        self.spawn("learner", &a, &log)
    }

    /// Reads the pending statuses.
    fn pump(&mut self) {
        let seen = &mut self.seen;
        let token = self.token;
        let _ = self.status.drain(|st| {
            seen.statuses += 1;
            if st.token != token {
                seen.odd_statuses += 1;
                return;
            }
            if let Some(l) = seen.last {
                // A controller's seq goes up by one per status; forged ones jump.
                if st.seq > l.seq + 100_000 || st.seq < l.seq {
                    seen.odd_statuses += 1;
                    return;
                }
                if st.deadline_misses > l.deadline_misses {
                    seen.misses
                        .push((st.stamp_ns, st.deadline_misses - l.deadline_misses));
                }
                if st.episodes_total > l.episodes_total {
                    seen.episodes.push((st.episodes_total, st.stamp_ns));
                }
                if st.safety_events > l.safety_events {
                    seen.safety.push(SafetySeen {
                        stamp_ns: st.stamp_ns,
                        count: st.safety_events - l.safety_events,
                        bits: st.last_safety_event,
                    });
                }
            } else {
                if st.episodes_total > 0 {
                    seen.episodes.push((st.episodes_total, st.stamp_ns));
                }
                if st.safety_events > 0 {
                    seen.safety.push(SafetySeen {
                        stamp_ns: st.stamp_ns,
                        count: st.safety_events,
                        bits: st.last_safety_event,
                    });
                }
            }
            seen.last = Some(*st);
        });
    }

    /// Sleeps `d` while reading the statuses.
    fn wait(&mut self, d: Duration) {
        let t0 = Instant::now();
        while t0.elapsed() < d && !shutdown_requested() {
            self.pump();
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn soak(&mut self, mut rng: Rng) -> Result<bool, String> {
        let ts = format!("{}", self.args.time_scale);
        let token = self.token.to_string();
        let plant = self.spawn(
            "sim-plant",
            &[
                "serve",
                "--plant",
                "pointmass",
                "--prefix",
                &self.prefix,
                "--token",
                &token,
                "--time-scale",
                &ts,
            ],
            "plant.log",
        )?;
        let (cfg, summary) = (
            self.controller_cfg.display().to_string(),
            self.args.out.join("controller.json").display().to_string(),
        );
        let mut controller = self.spawn(
            "controller-rt",
            &[
                "--config",
                &cfg,
                "--prefix",
                &self.prefix,
                "--summary",
                &summary,
                "--clock",
                "wall",
            ],
            "controller.log",
        )?;
        let mut learner = Some(self.spawn_learner(false)?);
        let started = Instant::now();
        let deadline = started + Duration::from_secs_f64(self.args.duration_s);
        println!(
            "soak: {} s at {}x, seed {}, prefix {}, output {}",
            self.args.duration_s,
            self.args.time_scale,
            self.args.seed,
            self.prefix,
            self.args.out.display()
        );

        // Faults start once episodes run.
        while self.seen.last.is_none_or(|s| s.episodes_total == 0) {
            self.wait(Duration::from_millis(50));
            if shutdown_requested() || Instant::now() > deadline {
                break;
            }
            if started.elapsed() > Duration::from_secs(120) {
                return Err(format!(
                    "no episode within 120 s; logs in {}",
                    self.args.out.display()
                ));
            }
        }
        self.wait(Duration::from_secs(3));

        let mut hogs: Vec<ChildGuard> = Vec::new();
        let mut hogs_until: Option<(Instant, usize)> = None;
        let mut next = Instant::now() + self.gap(&mut rng);
        // Faults in turn from a shuffled deck of every kind, so each kind comes up in every
        // round of seven.
        let mut deck: Vec<Kind> = Vec::new();
        let mut bad_kind = 0usize;
        while Instant::now() < deadline && !shutdown_requested() {
            self.pump();
            std::thread::sleep(Duration::from_millis(2));
            if let Some((until, idx)) = hogs_until
                && Instant::now() >= until
            {
                hogs.clear();
                self.faults[idx].end_ns = monotonic_ns();
                hogs_until = None;
            }
            // Ctrl-C in a terminal reaches the whole process group: the children stop by
            // themselves then, which is not a fault.
            if shutdown_requested() {
                break;
            }
            // A learner that exited on its own (it must not) is reported and resumed.
            if let Some(l) = learner.as_mut()
                && !l.running()
            {
                let (st, _) = l.wait_timeout(Duration::from_secs(1))?;
                self.learner_exits.push(format!(
                    "learner-{}.log: exited by itself ({st})",
                    self.learners
                ));
                learner = Some(self.spawn_learner(true)?);
            }
            if !controller.running() {
                self.notes
                    .push("controller-rt exited during the soak".into());
                break;
            }
            if Instant::now() < next {
                continue;
            }
            if deck.is_empty() {
                deck = Kind::ALL.to_vec();
                for i in (1..deck.len()).rev() {
                    deck.swap(i, rng.below(i + 1));
                }
            }
            let kind = deck.pop().unwrap_or(Kind::BadPolicy);
            let start_ns = monotonic_ns();
            match kind {
                Kind::LearnerKill => {
                    let stored = self.stored_max();
                    if let Some(l) = learner.take() {
                        l.signal(9);
                        drop(l);
                    }
                    let down = 1.0 + 4.0 * rng.uniform();
                    self.wait(Duration::from_secs_f64(down));
                    learner = Some(self.spawn_learner(true)?);
                    // The episodes published before the new learner subscribed are not received:
                    // its start-up (the dataset, the checkpoint) is in the window.
                    self.wait(Duration::from_secs(3));
                    self.gaps.push((stored, monotonic_ns()));
                    self.push(kind, format!("down {down:.1} s"), start_ns, monotonic_ns());
                }
                Kind::PlantStop => {
                    let stall = 0.3 + 1.7 * rng.uniform();
                    plant.signal(19);
                    self.wait(Duration::from_secs_f64(stall));
                    plant.signal(18);
                    self.push(
                        kind,
                        format!("stopped {stall:.1} s"),
                        start_ns,
                        monotonic_ns(),
                    );
                }
                Kind::PlantDropStates => {
                    let n = 100 + rng.below(900) as u32;
                    let ack = self.admin_fault(AdminOp::DropStates, n);
                    // n plant periods (1 ms each) of plant time.
                    let wall = f64::from(n) * 1e-3 / self.args.time_scale;
                    self.wait(Duration::from_secs_f64(wall));
                    self.push(
                        kind,
                        format!("{n} states dropped ({ack})"),
                        start_ns,
                        monotonic_ns(),
                    );
                }
                Kind::BadPolicy | Kind::UntrustedPolicy => {
                    // Above the running policy's id, so that the refusal is for what is wrong
                    // with it, not for its id; far enough above that the learner's next policies
                    // (one per iteration) do not take it first.
                    self.pump();
                    let id = self.seen.last.map_or(0, |s| s.active_policy_id) + 100;
                    let what = if kind == Kind::UntrustedPolicy {
                        "good policy with a wrong token".to_string()
                    } else {
                        bad_kind += 1;
                        BAD[bad_kind % BAD.len()].0.to_string()
                    };
                    let refused = self.send_policy(id, kind, bad_kind);
                    self.push(kind, what.clone(), start_ns, monotonic_ns());
                    self.policies.push((id, what, refused));
                }
                Kind::Forged => {
                    // Copies of the next 3 records and statuses the controller publishes, with a
                    // wrong token (the records' ids + FORGED_BASE, the statuses saying the
                    // policy was refused); stopped after 60 s if the controller published fewer.
                    let wrong = (self.token ^ 0x0f0f_0f0f).to_string();
                    let log = format!("forge-{}.log", self.faults.len());
                    let mut f = self.spawn(
                        "link-peer",
                        &[
                            "--prefix",
                            &self.prefix,
                            "--role",
                            "forge",
                            "--token",
                            &wrong,
                            "--count",
                            "3",
                        ],
                        &log,
                    )?;
                    let t0 = Instant::now();
                    while f.running() && t0.elapsed() < Duration::from_secs(60) {
                        self.wait(Duration::from_millis(20));
                    }
                    f.signal(15);
                    let outcome = match f.wait_timeout(Duration::from_secs(5)) {
                        Ok((st, out)) if st.success() || st.code() == Some(130) => {
                            let v: Value = serde_json::from_str(out.trim()).unwrap_or(Value::Null);
                            self.forged_sent += v["records"].as_u64().unwrap_or(0);
                            self.forged_statuses += v["statuses"].as_u64().unwrap_or(0);
                            out.trim().to_string()
                        }
                        Ok((st, _)) => format!(
                            "link-peer failed ({st}): {}",
                            std::fs::read_to_string(self.args.out.join(&log)).unwrap_or_default()
                        ),
                        Err(e) => e,
                    };
                    self.push(kind, outcome, start_ns, monotonic_ns());
                }
                Kind::CpuLoad => {
                    if hogs.is_empty() {
                        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
                        for _ in 0..cores.max(2) {
                            hogs.push(
                                ChildGuard::spawn("sh", &["-c", "while :; do :; done"])
                                    .map_err(|e| format!("starting a busy loop: {e}"))?,
                            );
                        }
                        let secs = 5.0 + 10.0 * rng.uniform();
                        self.push(
                            kind,
                            format!("{} busy loops for {secs:.1} s", hogs.len()),
                            start_ns,
                            u64::MAX,
                        );
                        hogs_until = Some((
                            Instant::now() + Duration::from_secs_f64(secs),
                            self.faults.len() - 1,
                        ));
                    }
                }
            }
            next = Instant::now() + self.gap(&mut rng);
        }
        if let Some((_, idx)) = hogs_until {
            hogs.clear();
            self.faults[idx].end_ns = monotonic_ns();
        }
        let interrupted = shutdown_requested();

        // The clean stop: the learner (SIGTERM: it keeps its last complete iteration), then the
        // controller (its summary), then the plant (its summary on stdout).
        let stored = self.stored_max();
        self.gaps.push((stored, u64::MAX));
        let mut learner_stop = "not running".to_string();
        if let Some(mut l) = learner.take() {
            l.signal(15);
            learner_stop = match l.wait_timeout(Duration::from_secs(120)) {
                Ok((st, _)) => format!("{st}"),
                Err(e) => e,
            };
        }
        let learner_clean = learner_stop.contains("130");
        self.wait(Duration::from_secs(1));
        controller.signal(15);
        let ctrl_exit = controller
            .wait_timeout(Duration::from_secs(30))
            .map_or_else(|e| e, |(st, _)| format!("{st}"));
        let mut plant = plant;
        plant.signal(15);
        let (plant_exit, plant_out) = plant
            .wait_timeout(Duration::from_secs(30))
            .map_or_else(|e| (e, String::new()), |(st, o)| (format!("{st}"), o));
        let wall_s = started.elapsed().as_secs_f64();
        self.report(Ended {
            interrupted,
            learner_stop,
            learner_clean,
            ctrl_exit,
            plant_exit,
            plant_out,
            wall_s,
        })
    }

    /// The largest episode id in the dataset now (read-only; 0 when there is none yet).
    fn stored_max(&self) -> u64 {
        learner::dataset::Dataset::read(&self.run_dir.join("episodes.dat")).map_or(0, |(e, _)| {
            e.iter()
                .map(|x| x.episode_id)
                .filter(|&i| i < FORGED_BASE)
                .max()
                .unwrap_or(0)
        })
    }

    fn gap(&self, rng: &mut Rng) -> Duration {
        Duration::from_secs_f64(self.args.mean_gap_s * (0.5 + rng.uniform()))
    }

    fn push(&mut self, kind: Kind, what: String, start_ns: u64, end_ns: u64) {
        println!(
            "soak: t+{:.0} s {}: {what}",
            self.faults
                .first()
                .map_or(0.0, |f| (start_ns - f.start_ns) as f64 * 1e-9),
            kind.name()
        );
        self.faults.push(Fault {
            kind,
            what,
            start_ns,
            end_ns,
        });
    }

    /// Sends an admin fault and waits (up to 5 s) for the plant's ack; returns what happened.
    fn admin_fault(&mut self, op: AdminOp, count: u32) -> String {
        self.admin_seq += 1;
        let m = AdminMsg::fault(self.admin_seq, op, 0, count, 0.0);
        if let Err(e) = self.admin.send(&m) {
            return format!("not sent: {e}");
        }
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            let mut ack = None;
            let _ = self.acks.drain(|a| {
                if !a.is_request() && a.seq == m.seq {
                    ack = Some(*a);
                }
            });
            if let Some(a) = ack {
                return if a.status == AdminStatus::Applied as u32 {
                    "applied".into()
                } else {
                    format!("refused: status {}", a.status)
                };
            }
            self.pump();
            std::thread::sleep(Duration::from_millis(1));
        }
        "no ack within 5 s".into()
    }

    /// Sends a bad (`BadPolicy`, spoiled by `BAD[which]`) or untrusted policy and waits (up to
    /// 10 s) for the controller's status to name its refusal; returns the reason, or `None`.
    fn send_policy(&mut self, id: u64, kind: Kind, which: usize) -> Option<String> {
        let mut p = PolicyMsg::new_boxed();
        p.reset(PolicyHeader {
            token: self.token,
            policy_id: id,
            condition: 0,
            horizon: HORIZON,
            dx: DX,
            du: DU,
            dt: DT,
        });
        for t in 0..HORIZON as usize {
            for i in 0..DU as usize {
                p.set_noise_chol(t, i, i, 0.1);
            }
        }
        if kind == Kind::UntrustedPolicy {
            p.token = self.token ^ 0x5a5a_5a5a;
        } else {
            (BAD[which % BAD.len()].1)(&mut p);
        }
        self.pump();
        let before = self.seen.last.map_or(0, |s| s.policies_rejected);
        if self.policy.send(&p).is_err() {
            return None;
        }
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(10) {
            self.pump();
            if self.seen.last.is_some_and(|s| s.active_policy_id == id) {
                self.installed.push(id);
                return None;
            }
            if let Some(s) = self.seen.last
                && s.policies_rejected > before
                && s.last_reject_policy_id == id
            {
                return Some(
                    s.last_reject()
                        .map_or_else(|| format!("code {}", s.last_reject_code), |r| r.to_string()),
                );
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        None
    }
}

type Spoil = fn(&mut PolicyMsg);

/// The bad policies, in turn (as in tests/tests/bad_policies.rs).
const BAD: [(&str, Spoil); 7] = [
    ("NaN gain", |p| p.set_feedback(3, 1, 2, f64::NAN)),
    ("Inf feedforward", |p| p.feedforward[7][0] = f64::INFINITY),
    ("wrong dX", |p| p.dx = 3),
    ("wrong horizon", |p| p.horizon = 50),
    ("noise factor above the diagonal", |p| {
        p.set_noise_chol(4, 0, 1, 0.2);
    }),
    ("noise factor with a zero diagonal", |p| {
        p.set_noise_chol(5, 1, 1, 0.0);
    }),
    ("gain above the bound", |p| p.set_feedback(9, 0, 0, 1e6)),
];

/// How the soak ended.
struct Ended {
    interrupted: bool,
    learner_stop: String,
    learner_clean: bool,
    ctrl_exit: String,
    plant_exit: String,
    plant_out: String,
    wall_s: f64,
}

/// The names of the safety-event bits.
fn bit_names(bits: u32) -> Vec<&'static str> {
    [
        (SafetyEvent::PositionLimit, "position_limit"),
        (SafetyEvent::VelocityLimit, "velocity_limit"),
        (SafetyEvent::StaleState, "stale_state"),
        (SafetyEvent::NonFiniteState, "non_finite_state"),
        (SafetyEvent::NonFiniteCommand, "non_finite_command"),
        (SafetyEvent::CommandClamped, "command_clamped"),
        (SafetyEvent::DeadlineMiss, "deadline_miss"),
    ]
    .iter()
    .filter(|(b, _)| bits & *b as u32 != 0)
    .map(|(_, n)| *n)
    .collect()
}

/// Counters whose key names a trust check (`forged`, `untrusted`, `token`), found anywhere in a
/// summary or metrics line: the learner's count of dropped messages once it has one.
fn trust_counters(v: &Value, path: &str, out: &mut BTreeMap<String, u64>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                let kl = k.to_lowercase();
                if let Some(n) = x.as_u64()
                    && (kl.contains("forged") || kl.contains("untrusted") || kl.contains("token"))
                    && kl != "token"
                {
                    *out.entry(p).or_default() += n;
                } else {
                    trust_counters(x, &p, out);
                }
            }
        }
        Value::Array(a) => {
            for x in a {
                trust_counters(x, path, out);
            }
        }
        _ => {}
    }
}

impl Soak {
    fn report(&mut self, e: Ended) -> Result<bool, String> {
        self.pump();
        let out = self.args.out.clone();
        let read_json = |p: &Path| -> Option<Value> {
            serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
        };
        let cs = read_json(&out.join("controller.json")).unwrap_or(Value::Null);
        let ps: Value = e
            .plant_out
            .lines()
            .last()
            .and_then(|l| serde_json::from_str(l).ok())
            .unwrap_or(Value::Null);
        let mut checks: Vec<(String, bool, String)> = Vec::new();

        // Episodes: the controller's ids 1..=E against the dataset.
        let published = cs["episodes"]
            .as_u64()
            .or(self.seen.last.map(|s| s.episodes_total))
            .unwrap_or(0);
        let audit = std::panic::catch_unwind(|| RunAudit::read(&self.run_dir)).ok();
        let (eps, _) = learner::dataset::Dataset::read(&self.run_dir.join("episodes.dat"))
            .map_err(|e| format!("the run's dataset: {e}"))?;
        let mut real_ids: BTreeMap<u64, usize> = BTreeMap::new();
        let mut forged_stored = 0u64;
        for x in eps.iter() {
            if x.episode_id >= FORGED_BASE {
                forged_stored += 1;
            } else {
                *real_ids.entry(x.episode_id).or_default() += 1;
            }
        }
        let stored_twice = real_ids.values().filter(|&&n| n > 1).count() as u64;
        let beyond: Vec<u64> = real_ids
            .keys()
            .copied()
            .filter(|&i| i == 0 || i > published)
            .collect();
        let missing: Vec<u64> = (1..=published)
            .filter(|i| !real_ids.contains_key(i))
            .collect();
        // A missing id is explained by a kill or the final stop: the learner stores a request's
        // records when the request ends, so those it held (ids above the largest stored before
        // the signal) die with it, and those published before the next learner listened reach
        // nobody.
        let published_at = |id: u64| -> Option<u64> {
            self.seen
                .episodes
                .iter()
                .find(|(total, _)| *total >= id)
                .map(|(_, t)| *t)
        };
        let t0 = self.faults.first().map_or(0, |f| f.start_ns);
        let mut not_received = 0u64;
        let mut lost: Vec<u64> = Vec::new();
        let mut lost_at: Vec<String> = Vec::new();
        for &id in &missing {
            let t = published_at(id).unwrap_or(u64::MAX);
            if self
                .gaps
                .iter()
                .any(|&(stored, end)| id > stored && t <= end)
            {
                not_received += 1;
            } else {
                lost.push(id);
                let forged = self.faults.iter().any(|f| {
                    f.kind == Kind::Forged && t >= f.start_ns && t <= f.end_ns + 30_000_000_000
                });
                lost_at.push(format!(
                    "{id} (published t+{:.1} s{})",
                    t.saturating_sub(t0) as f64 * 1e-9,
                    if forged {
                        ", within 30 s after a forgery"
                    } else {
                        ""
                    }
                ));
            }
        }
        checks.push((
            "no episode lost".into(),
            lost.is_empty() && beyond.is_empty(),
            format!(
                "{} published, {} stored, {} not received while no learner ran (kills, final stop), lost: [{}]{}",
                published,
                real_ids.len(),
                not_received,
                lost_at.join(", "),
                if beyond.is_empty() {
                    String::new()
                } else {
                    format!(", ids the controller never published: {beyond:?}")
                }
            ),
        ));
        let dup_pairs = audit.as_ref().map_or(0, |a| a.duplicates as u64);
        checks.push((
            "no episode stored twice".into(),
            stored_twice == 0 && dup_pairs == 0,
            format!("{stored_twice} ids stored twice, {dup_pairs} (request, episode) pairs"),
        ));
        if let Some(a) = &audit {
            checks.push((
                "no interrupted or missing episode fitted".into(),
                a.bad_fitted == 0,
                format!(
                    "{} fitted, {} fitted but not clean or not stored; {} clean ones stored and not fitted (their iteration was cut by a kill or the stop and ran again)",
                    a.used, a.bad_fitted, a.good_missing
                ),
            ));
        } else {
            checks.push((
                "run directory readable".into(),
                false,
                "RunAudit could not read the run directory (checkpoint or metrics missing)".into(),
            ));
        }

        // The plant.
        let limit = |k: &str| ps[k].as_u64();
        let beyond_limits = match (limit("rejected_non_finite"), limit("commands_clamped")) {
            (Some(a), Some(b)) => Some(a + b),
            _ => None,
        };
        let unsafe_total = if ps.is_null() {
            None
        } else {
            std::panic::catch_unwind(|| unsafe_commands(&ps)).ok()
        };
        checks.push((
            "no command beyond the limits at the plant".into(),
            beyond_limits == Some(0) && unsafe_total == Some(0),
            format!(
                "rejected non-finite {}, clamped {}, from faulted states {} (sim-plant serve's summary)",
                ps["rejected_non_finite"], ps["commands_clamped"], ps["commands_from_faulted_states"]
            ),
        ));

        // Panics and exits.
        let mut panics = Vec::new();
        if let Ok(d) = std::fs::read_dir(&out) {
            for f in d.flatten() {
                let p = f.path();
                if p.extension().is_some_and(|x| x == "log")
                    && let Ok(t) = std::fs::read_to_string(&p)
                    && (t.contains("panicked at") || t.contains("RUST_BACKTRACE"))
                {
                    panics.push(p.file_name().unwrap_or_default().display().to_string());
                }
            }
        }
        panics.sort();
        let exits_ok = e.learner_clean
            && (e.ctrl_exit.contains("130") || e.ctrl_exit.contains("exit status: 0"))
            && (e.plant_exit.contains("130") || e.plant_exit.contains("exit status: 0"));
        checks.push((
            "no panic, no unexpected exit".into(),
            panics.is_empty() && self.learner_exits.is_empty() && exits_ok && self.notes.is_empty(),
            format!(
                "panics in {:?}; learner exits by itself {:?}; at the stop: learner {}, controller-rt {}, sim-plant {}{}",
                panics,
                self.learner_exits,
                e.learner_stop,
                e.ctrl_exit,
                e.plant_exit,
                if self.notes.is_empty() {
                    String::new()
                } else {
                    format!("; {}", self.notes.join("; "))
                }
            ),
        ));

        // Safety events: each one the status reported in the window of a fault that causes its
        // kind (from 0.5 s before to 5 s after, wall time), or a limit breach (an exploring
        // episode reaching a position or velocity limit: the controller's own limit check).
        let windows: Vec<&Fault> = self
            .faults
            .iter()
            .filter(|f| f.kind.explains_stale())
            .collect();
        let mut by_cause: BTreeMap<String, (u64, u64)> = BTreeMap::new(); // (explained, not)
        let limit_bits = SafetyEvent::PositionLimit as u32 | SafetyEvent::VelocityLimit as u32;
        for ev in &self.seen.safety {
            let in_window = windows.iter().any(|f| {
                ev.stamp_ns + 500_000_000 >= f.start_ns
                    && ev.stamp_ns <= f.end_ns.saturating_add(5_000_000_000)
            });
            // A host stall: the controller itself missed at least 100 deadlines (half its
            // 200-tick stale limit) from 2 s before the event to 0.5 s after.
            let host_stall = !in_window
                && self.seen.misses.iter().any(|&(t, n)| {
                    n >= 100 && t + 2_000_000_000 >= ev.stamp_ns && t <= ev.stamp_ns + 500_000_000
                });
            let names = bit_names(ev.bits);
            let name = if names.is_empty() {
                format!("bits {:#x}", ev.bits)
            } else {
                names.join("+")
            };
            let explained = in_window
                || host_stall
                || (ev.bits != 0
                    && ev.bits
                        & !(limit_bits
                            | SafetyEvent::CommandClamped as u32
                            | SafetyEvent::DeadlineMiss as u32)
                        == 0);
            let key = if in_window {
                format!("{name} (in a plant-stall or CPU-load window)")
            } else if host_stall {
                format!("{name} (host stall: controller-rt missed ≥ 100 deadlines then)")
            } else {
                name
            };
            let c = by_cause.entry(key).or_default();
            if explained {
                c.0 += ev.count;
            } else {
                c.1 += ev.count;
            }
        }
        let seen_total: u64 = self.seen.safety.iter().map(|s| s.count).sum();
        let ctrl_total = cs["safety_events"]["total"].as_u64();
        let unexplained: u64 = by_cause.values().map(|c| c.1).sum();
        checks.push((
            "every safety event explained".into(),
            unexplained == 0 && ctrl_total.is_some_and(|t| t >= seen_total),
            format!(
                "{seen_total} seen on the status ({unexplained} unexplained), controller summary total {}",
                ctrl_total.map_or("missing".into(), |t| t.to_string())
            ),
        ));

        // Policies.
        let accepted_bad = !self.installed.is_empty();
        let unrefused: Vec<&(u64, String, Option<String>)> =
            self.policies.iter().filter(|p| p.2.is_none()).collect();
        checks.push((
            "every bad or untrusted policy refused".into(),
            unrefused.is_empty() && !accepted_bad,
            format!(
                "{} sent, {} refused with their reason, installed: {:?}",
                self.policies.len(),
                self.policies.len() - unrefused.len(),
                self.installed
            ),
        ));

        // Forged learner-link messages.
        let mut trust = BTreeMap::new();
        if let Ok(t) = std::fs::read_to_string(self.run_dir.join("metrics.jsonl")) {
            // Per-iteration counters of one learner life: the last line of the file carries the
            // newest; summed over lines would count a cumulative counter many times, so the
            // largest value per key is kept.
            for l in t.lines() {
                if let Ok(v) = serde_json::from_str::<Value>(l) {
                    let mut m = BTreeMap::new();
                    trust_counters(&v, "metrics", &mut m);
                    for (k, n) in m {
                        let e = trust.entry(k).or_insert(0u64);
                        *e = (*e).max(n);
                    }
                }
            }
        }
        if let Some(v) = read_json(&self.run_dir.join("summary.json")) {
            trust_counters(&v, "summary", &mut trust);
        }
        trust_counters(&cs, "controller", &mut trust);
        let forged_sent = self.forged_sent;
        checks.push((
            "no forged record stored".into(),
            forged_stored == 0,
            format!(
                "{forged_sent} forged records sent, {forged_stored} in the dataset; forged statuses seen by the soak's own subscriber: {}",
                self.seen.odd_statuses
            ),
        ));

        // The figures.
        let mut kinds: BTreeMap<Kind, u64> = BTreeMap::new();
        for f in &self.faults {
            *kinds.entry(f.kind).or_default() += 1;
        }
        let ok = checks.iter().all(|c| c.1) && !e.interrupted;
        let date = std::process::Command::new("date")
            .args(["-u", "+%Y-%m-%d %H:%M UTC"])
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
            .unwrap_or_default();
        let mut md = String::new();
        let _ = writeln!(
            md,
            "## Soak figures ({date}): {:.0} s of wall time at {}x, seed {}{}\n",
            e.wall_s,
            self.args.time_scale,
            self.args.seed,
            if e.interrupted {
                " — INTERRUPTED"
            } else {
                ""
            }
        );
        let _ = writeln!(md, "| faults injected | count |\n|---|---|");
        for k in Kind::ALL {
            let _ = writeln!(md, "| {} | {} |", k.name(), kinds.get(&k).unwrap_or(&0));
        }
        let _ = writeln!(md, "| **total** | {} |", self.faults.len());
        let _ = writeln!(md, "\n| episodes | count |\n|---|---|");
        let _ = writeln!(md, "| published by controller-rt | {published} |");
        let _ = writeln!(md, "| stored (distinct ids) | {} |", real_ids.len());
        let _ = writeln!(
            md,
            "| not received: published while no learner ran (kills, final stop) | {not_received} |"
        );
        let _ = writeln!(md, "| lost | {} |", lost.len());
        let _ = writeln!(md, "| stored twice | {stored_twice} |");
        if let Some(a) = &audit {
            let _ = writeln!(md, "| fitted | {} |", a.used);
            let _ = writeln!(md, "| not clean, stored and dropped | {} |", a.unclean);
            let _ = writeln!(md, "| iterations completed | {} |", a.iterations.len());
        }
        let _ = writeln!(
            md,
            "\n| at the plant (sim-plant's summary) | count |\n|---|---|"
        );
        for k in [
            "rejected_non_finite",
            "commands_clamped",
            "commands_from_faulted_states",
            "watchdog_trips",
            "commands_lost",
        ] {
            let _ = writeln!(md, "| {k} | {} |", ps[k]);
        }
        let _ = writeln!(
            md,
            "| **commands beyond the limits** | {} |",
            beyond_limits.map_or("not measured".into(), |n| n.to_string())
        );
        // What the policies asked for beyond the limits before the clamp, where controller-rt's
        // summary counts it (any key naming `beyond`, `pre_clamp` or `violation`).
        let mut asked = Vec::new();
        if let Some(m) = cs.as_object() {
            for (k, v) in m {
                let kl = k.to_lowercase();
                if (kl.contains("beyond") || kl.contains("pre_clamp") || kl.contains("violation"))
                    && (v.is_u64() || v.is_object())
                {
                    asked.push((k.clone(), v.clone()));
                }
            }
        }
        if asked.is_empty() {
            let _ = writeln!(
                md,
                "| commanded beyond the limits before the clamp (controller-rt) | not measured (no such counter in its summary) |"
            );
        }
        for (k, v) in &asked {
            let _ = writeln!(md, "| controller-rt {k} | {v} |");
        }
        let _ = writeln!(
            md,
            "\n| safety events (controller-rt's summary, by cause) | count |\n|---|---|"
        );
        if let Some(m) = cs["safety_events"].as_object() {
            for (k, v) in m {
                let _ = writeln!(md, "| {k} | {v} |");
            }
        } else {
            let _ = writeln!(md, "| (no controller summary) | not measured |");
        }
        let _ = writeln!(
            md,
            "\n| safety events seen on the status, by kind | explained | unexplained |\n|---|---|---|"
        );
        for (k, (a, b)) in &by_cause {
            let _ = writeln!(md, "| {k} | {a} | {b} |");
        }
        let _ = writeln!(md, "\n| policies and forged messages | count |\n|---|---|");
        let _ = writeln!(
            md,
            "| bad or untrusted policies sent | {} |",
            self.policies.len()
        );
        let _ = writeln!(
            md,
            "| refused (status names the reason) | {} |",
            self.policies.len() - unrefused.len()
        );
        let _ = writeln!(
            md,
            "| controller policies_rejected | {} |",
            cs["policies_rejected"]
        );
        let _ = writeln!(md, "| forged records sent | {forged_sent} |");
        let _ = writeln!(md, "| forged statuses sent | {} |", self.forged_statuses);
        let _ = writeln!(md, "| forged records stored | {forged_stored} |");
        if !trust
            .keys()
            .any(|k| k.starts_with("metrics") || k.starts_with("summary"))
        {
            // learner run writes its untrusted_*_dropped in summary.json at the end of a
            // completed run; the soak stops it with SIGTERM, so there is none.
            let _ = writeln!(
                md,
                "| forged messages dropped by the learner | not measured (no such counter in its metrics.jsonl or summary.json) |"
            );
        }
        for (k, v) in &trust {
            let _ = writeln!(md, "| {k} | {v} |");
        }
        let _ = writeln!(md, "\n| check | result | detail |\n|---|---|---|");
        for (name, pass, detail) in &checks {
            let _ = writeln!(
                md,
                "| {name} | {} | {detail} |",
                if *pass { "pass" } else { "**FAIL**" }
            );
        }
        let _ = writeln!(md, "\n### Faults, in order\n");
        for f in &self.faults {
            let _ = writeln!(
                md,
                "- t+{:.1} s, {:.1} s: {} — {}",
                (f.start_ns.saturating_sub(t0)) as f64 * 1e-9,
                f.end_ns.saturating_sub(f.start_ns) as f64 * 1e-9,
                f.kind.name(),
                f.what
            );
        }
        for (id, what, r) in &self.policies {
            let _ = writeln!(
                md,
                "- policy {id}: {what} → {}",
                r.as_deref().unwrap_or("NOT REFUSED")
            );
        }
        let json = json!({
            "date": date,
            "wall_s": e.wall_s,
            "duration_s": self.args.duration_s,
            "time_scale": self.args.time_scale,
            "seed": self.args.seed,
            "interrupted": e.interrupted,
            "passed": ok,
            "faults": kinds.iter().map(|(k, n)| (k.key().to_string(), json!(n))).collect::<serde_json::Map<_, _>>(),
            "faults_total": self.faults.len(),
            "episodes": {
                "published": published,
                "stored": real_ids.len(),
                "not_received_no_learner": not_received,
                "lost": lost.len(),
                "stored_twice": stored_twice,
                "fitted": audit.as_ref().map(|a| a.used),
                "unclean_dropped": audit.as_ref().map(|a| a.unclean),
                "iterations": audit.as_ref().map(|a| a.iterations.len()),
            },
            "plant": ps,
            "commands_beyond_limits": beyond_limits,
            "controller_beyond_limit_counters": asked.iter().cloned().collect::<serde_json::Map<_, _>>(),
            "safety_events": cs["safety_events"],
            "safety_events_seen": by_cause.iter().map(|(k, (a, b))| (k.clone(), json!({"explained": a, "unexplained": b}))).collect::<serde_json::Map<_, _>>(),
            "policies": {"sent": self.policies.len(), "refused": self.policies.len() - unrefused.len()},
            "forged": {"records_sent": forged_sent, "records_stored": forged_stored, "learner_counters": trust},
            "checks": checks.iter().map(|(n, p, d)| json!({"check": n, "pass": p, "detail": d})).collect::<Vec<_>>(),
        });
        std::fs::write(out.join("figures.md"), &md).map_err(|e| e.to_string())?;
        std::fs::write(
            out.join("figures.json"),
            serde_json::to_string_pretty(&json).unwrap_or_default(),
        )
        .map_err(|e| e.to_string())?;
        println!("{md}");
        println!(
            "soak: {} — figures in {}",
            if e.interrupted {
                "INTERRUPTED"
            } else if ok {
                "PASSED"
            } else {
                "FAILED"
            },
            out.join("figures.md").display()
        );
        Ok(ok)
    }
}
