//! The three processes for real: `sim-plant serve --plant jaco2` (gravity-compensated torque mode,
//! 2× real time) as the plant, `controller-rt` with the shipped `config/jaco2.toml`, and
//! `learner-stub` as the learner. Every episode record arrives intact — checked by the learners
//! and by this test, which subscribes to every record: episode ids one after another, dimensions,
//! lengths, policy ids, stamps never going backwards (and rarely repeating) — and SIGKILLing a learner in the middle of its request
//! neither stops nor slows the controller: its tick rate and deadline misses stay as before, the
//! request's episodes go on, the plant sees no command gap and no watchdog trip, and the tick
//! thread allocates nothing although the learners connect (and one dies) after start-up.
//!
//! The stub's policy is scaled for the Jaco (`--gain-scale 1e-6 --noise 1e-4`): its wrist
//! (5.8e-4 kg·m², 0.84 rad/s limit) gains about 86 rad/s per N·m held over one 0.05 s step, so
//! the stub's default unit-scale gains and 0.3 N·m noise breach the velocity limit within a step.
//! For the same reason the hold and reset PD gains of the shipped configuration are replaced here:
//! against the rigid-body model (no rotor inertia) and with the one-tick delay of the link, the
//! 100 Hz zero-order-hold PD with kd = [4, 8, 4, 0.8, 0.8, 0.2] N·m·s/rad is unstable once
//! anything moves the arm (kd·dt·(M⁻¹)ᵢᵢ = 1.8, 0.35, 1.0, 1.8, 3.3, 3.7 at the home pose) — every
//! episode after the first ended in a velocity-limit abort. The gains below put kd·dt·(M⁻¹)ᵢᵢ at
//! 0.2 and kp·dt²·(M⁻¹)ᵢᵢ at 0.02 on every joint, which a linear model of the loop with the delay
//! finds stable.
//!
//! Needs the `sim-plant`, `controller-rt` and `learner-stub` binaries built (`cargo build -p
//! sim-plant -p controller-rt`, or a workspace test run).
//!
//! On the wall clock (2× real time), not in lockstep: the test is about the tick's rate and deadline
//! misses while a learner dies, which only real time has.

use std::time::{Duration, Instant};

use hil_tests::{ChildGuard, StatusWatch, set_key, workspace_bin};
use shared_types::link::{Link, Sub, unique_prefix};
use shared_types::{ControllerMode, EpisodeEnd, EpisodeRecord, PlantState, StatusMsg};

const SIGKILL: i32 = 9;
const SIGTERM: i32 = 15;
const TIME_SCALE: f64 = 2.0;
const HORIZON: u32 = 100;
const DX: u32 = 18;
const DU: u32 = 6;

/// Every episode record, checked as it arrives.
struct Records {
    sub: Sub<EpisodeRecord>,
    /// (episode id, policy id, end) of every record, in arrival order.
    seen: Vec<(u64, u64, u32)>,
    /// Steps that repeated the previous step's state, and steps, over all records.
    repeated: (usize, usize),
}

/// Why a record is not intact, or how many of its steps repeat the previous step's plant state
/// (the plant stalled for a policy step; the stale-state watchdog allows 100 ticks here).
fn check(rec: &EpisodeRecord, previous: Option<u64>) -> Result<usize, String> {
    if let Some(p) = previous
        && rec.episode_id != p + 1
    {
        return Err(format!("episode {} after {p}", rec.episode_id));
    }
    if !(rec.policy_id == 1 || rec.policy_id == 2) {
        return Err(format!("policy id {}", rec.policy_id));
    }
    if (rec.dx, rec.du, rec.horizon) != (DX, DU, HORIZON) {
        return Err(format!("dims {} {} {}", rec.dx, rec.du, rec.horizon));
    }
    let complete = rec.end == EpisodeEnd::Complete as u32;
    if EpisodeEnd::from_u32(rec.end).is_none() || complete != (rec.steps == rec.horizon) {
        return Err(format!("end {} with {} steps", rec.end, rec.steps));
    }
    let stamps = &rec.stamp_ns[..rec.steps()];
    if let Some(t) = stamps.windows(2).position(|w| w[1] < w[0]) {
        return Err(format!("stamp {} before stamp {t}", t + 1));
    }
    let repeats = stamps.windows(2).filter(|w| w[1] == w[0]).count();
    let finite = (0..rec.steps()).all(|t| {
        rec.x[t][..rec.dx()].iter().all(|v| v.is_finite())
            && rec.u[t][..rec.du()].iter().all(|v| v.is_finite())
    });
    if !finite {
        return Err("a non-finite x or u".into());
    }
    Ok(repeats)
}

impl Records {
    fn poll(&mut self) {
        while let Some(rec) = self.sub.receive().unwrap() {
            match check(&rec, self.seen.last().map(|r| r.0)) {
                Ok(n) => self.repeated = (self.repeated.0 + n, self.repeated.1 + rec.steps()),
                Err(why) => panic!("record {} is not intact: {why}", rec.episode_id),
            }
            self.seen.push((rec.episode_id, rec.policy_id, rec.end));
        }
    }
}

/// Polls for `d`; the status then.
fn watch(obs: &mut StatusWatch, records: &mut Records, d: Duration) -> StatusMsg {
    let t0 = Instant::now();
    obs.wait(
        "a status",
        d.as_secs() + 10,
        || records.poll(),
        |_| t0.elapsed() >= d,
    )
}

/// Ticks per second and deadline misses per tick between two statuses.
fn rates(a: &StatusMsg, b: &StatusMsg) -> (f64, f64) {
    let secs = (b.stamp_ns - a.stamp_ns) as f64 * 1e-9;
    let ticks = (b.ticks - a.ticks) as f64;
    (
        ticks / secs,
        (b.deadline_misses - a.deadline_misses) as f64 / ticks,
    )
}

#[test]
fn jaco_records_arrive_intact_and_a_killed_learner_costs_the_controller_nothing() {
    let t_start = Instant::now();
    let prefix = unique_prefix("three_process");
    let dir = std::env::temp_dir();
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let cfg = std::fs::read_to_string(format!("{root}/config/jaco2.toml")).unwrap();
    // The stub's token; 2× real time; the stale-state watchdog at 1 s of plant time (0.5 s of
    // wall time) so that a VM stall does not abort an episode.
    let cfg = set_key(&cfg, "token", "77");
    let cfg = set_key(&cfg, "time_scale", &TIME_SCALE.to_string());
    let cfg = set_key(&cfg, "stale_ticks", "100");
    // The hold and reset PD gains (see the top of the file).
    let mut replaced = 0;
    let cfg: String = cfg
        .lines()
        .map(|l| {
            if l.starts_with("kp = [") {
                replaced += 1;
                "kp = [4.4, 45.0, 7.7, 0.87, 0.48, 0.11]"
            } else if l.starts_with("kd = [") {
                replaced += 1;
                "kd = [0.44, 4.5, 0.77, 0.087, 0.048, 0.011]"
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_eq!(replaced, 4, "the hold and reset gains of config/jaco2.toml");
    let cfg_path = dir.join(format!("{prefix}.toml"));
    std::fs::write(&cfg_path, cfg).unwrap();
    let summary = dir.join(format!("{prefix}.summary.json"));

    let link = Link::open(&prefix, "test-observer").unwrap();
    let states: Sub<PlantState> = link.subscriber().unwrap();
    let mut obs = StatusWatch::new(&link).unwrap();
    let mut records = Records {
        sub: link.subscriber().unwrap(),
        seen: Vec::new(),
        repeated: (0, 0),
    };
    let mut plant = ChildGuard::spawn(
        &workspace_bin("sim-plant").unwrap().display().to_string(),
        &[
            "serve",
            "--plant",
            "jaco2",
            "--mode",
            "gravity_compensated_torque",
            "--rate",
            "100",
            "--time-scale",
            &TIME_SCALE.to_string(),
            "--prefix",
            &prefix,
            "--token",
            "77",
        ],
    )
    .unwrap();
    // The episodes start (and are reset to) where the plant starts.
    let q0 = hil_tests::poll_until(Duration::from_secs(30), || {
        let mut q = None;
        let _ = states.drain(|s| q = Some(s.q));
        q
    })
    .expect("no state from sim-plant");
    drop(states);
    let reset_q = q0[..DU as usize]
        .iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join(",");
    let mut ctrl = ChildGuard::spawn(
        &workspace_bin("controller-rt")
            .unwrap()
            .display()
            .to_string(),
        &[
            "--config",
            cfg_path.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--summary",
            summary.to_str().unwrap(),
        ],
    )
    .unwrap();
    obs.wait(
        "the controller to hold the arm",
        30,
        || records.poll(),
        |s| s.mode == ControllerMode::Hold as u32,
    );

    let stub = workspace_bin("learner-stub").unwrap().display().to_string();
    let stub_args = |episodes: &str, policy: &str, request: &str| -> Vec<String> {
        [
            "--prefix",
            &prefix,
            "--token",
            "77",
            "--episodes",
            episodes,
            "--policy-id",
            policy,
            "--request-id",
            request,
            "--dx",
            &DX.to_string(),
            "--du",
            &DU.to_string(),
            "--horizon",
            &HORIZON.to_string(),
            "--dt",
            "0.05",
            "--gain-scale",
            "1e-6",
            "--noise",
            "1e-4",
            "--reset-q",
            &reset_q,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };

    // Learner A: three episodes, each checked intact by the stub itself.
    let a_args = stub_args("3", "1", "1");
    let a_args: Vec<&str> = a_args.iter().map(String::as_str).collect();
    let mut a = ChildGuard::spawn(&stub, &a_args).unwrap();
    let (status, out) = a.wait_timeout(Duration::from_secs(60)).unwrap();
    assert!(status.success(), "learner A: {status:?}\n{out}");
    assert_eq!(out.matches(" ok\n").count(), 3, "{out}");
    assert!(out.contains("done 3") && !out.contains("BAD"), "{out}");
    // (A stall longer than the stale-state watchdog could abort one — end 2 — and the stub asks
    // again; a limit abort — end 1 — would mean the policy or the PD is wrong for the Jaco.)
    assert!(
        !out.contains("(end 1)"),
        "no episode tripped a limit: {out}"
    );

    // Learner B asks for many episodes; the controller's pace while B lives ...
    let before = obs
        .wait("a status", 10, || records.poll(), |_| true)
        .episodes_total;
    let b_args = stub_args("100000", "2", "100");
    let mut b_args: Vec<&str> = b_args.iter().map(String::as_str).collect();
    b_args.push("--linger");
    let b = ChildGuard::spawn(&stub, &b_args).unwrap();
    let s0 = obs.wait(
        "learner B's first episode",
        30,
        || records.poll(),
        |s| s.episodes_total > before,
    );
    let s1 = watch(&mut obs, &mut records, Duration::from_secs(3));
    // ... and after it is killed in the middle of an episode.
    b.signal(SIGKILL);
    drop(b);
    let s2 = obs.wait(
        "a status after the kill",
        10,
        || records.poll(),
        |s| s.seq > s1.seq,
    );
    let s3 = watch(&mut obs, &mut records, Duration::from_secs(3));
    let s4 = obs.wait(
        "two more of B's episodes after its death",
        30,
        || records.poll(),
        |s| s.episodes_total >= s2.episodes_total + 2,
    );
    let (alive, dead) = (rates(&s0, &s1), rates(&s2, &s3));
    eprintln!(
        "ticks/s and misses/tick: learner alive {alive:?}, killed {dead:?} (nominal {} ticks/s)",
        100.0 * TIME_SCALE
    );
    assert!(
        dead.0 > 0.5 * 100.0 * TIME_SCALE,
        "the controller slowed to {} ticks/s after the learner died",
        dead.0
    );
    assert!(
        dead.1 <= alive.1 + 0.2,
        "deadline misses went from {} to {} per tick",
        alive.1,
        dead.1
    );
    assert_eq!(s4.request_id, 100, "still running B's request: {s4:?}");
    assert!(
        matches!(
            ControllerMode::from_u32(s4.mode),
            Some(ControllerMode::Reset | ControllerMode::RunEpisode)
        ),
        "still running B's request: {s4:?}"
    );

    // Stop the controller (SIGTERM: a Hold to the plant, the summary), then the plant.
    ctrl.signal(SIGTERM);
    let (status, _) = ctrl.wait_timeout(Duration::from_secs(20)).unwrap();
    assert!(status.success(), "controller exit: {status:?}");
    watch(&mut obs, &mut records, Duration::from_millis(200));
    plant.signal(SIGTERM);
    let (status, plant_out) = plant.wait_timeout(Duration::from_secs(20)).unwrap();
    assert!(status.success(), "plant exit: {status:?}");
    let text = std::fs::read_to_string(&summary).unwrap();
    let c: serde_json::Value = serde_json::from_str(&text).unwrap();
    let p: serde_json::Value =
        serde_json::from_str(plant_out.lines().last().unwrap_or("{}")).unwrap();
    eprintln!("controller: {text}\nplant: {p}");
    let _ = std::fs::remove_file(&summary);
    let _ = std::fs::remove_file(&cfg_path);

    // Every record the controller made reached this test, intact and in order; both policies ran.
    let n = c["episodes"].as_u64().unwrap();
    assert_eq!(records.seen.len() as u64, n, "records seen of {n}");
    assert_eq!(c["episodes_published"].as_u64(), Some(n));
    assert!(records.seen.iter().any(|r| r.1 == 1) && records.seen.iter().any(|r| r.1 == 2));
    let complete = records
        .seen
        .iter()
        .filter(|r| r.2 == EpisodeEnd::Complete as u32)
        .count();
    assert!(complete >= 5, "{complete} complete episodes of {n}");
    // The plant runs at the tick rate, 5 ticks per policy step: a repeated state needs a stall of
    // a whole step, which the VM does now and then, never often (a plant at the policy rate would
    // repeat every other step).
    eprintln!(
        "{} of {} recorded steps repeat the previous step's state",
        records.repeated.0, records.repeated.1
    );
    assert!(
        records.repeated.0 * 20 < records.repeated.1,
        "{:?}",
        records.repeated
    );
    assert_eq!(c["safety_events"]["position_limit"], 0, "{text}");
    assert_eq!(c["safety_events"]["velocity_limit"], 0, "{text}");
    // The controller: no link error, and no allocation on the tick thread after start-up,
    // although every learner connected after it (and one died).
    assert_eq!(c["allocations_after_start"], 0, "{text}");
    for k in ["receive", "send"] {
        assert_eq!(c["link_errors"][k], 0, "{text}");
    }
    // The plant: every command arrived (no sequence gap), none refused, and it never went
    // without one long enough for its watchdog.
    assert_eq!(p["commands_lost"], 0, "{p}");
    assert_eq!(p["commands_rejected"], 0, "{p}");
    assert_eq!(p["watchdog_trips"], 0, "{p}");
    let ticks = c["ticks"].as_u64().unwrap();
    assert!(
        p["commands_received"].as_u64().unwrap() >= ticks,
        "{ticks} ticks, plant: {p}"
    );
    eprintln!("took {:.1} s", t_start.elapsed().as_secs_f64());
}
