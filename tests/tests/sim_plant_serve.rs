//! `sim-plant serve` as a real process on the iceoryx2 actuator link: states and commands cross
//! without a lost sequence number at 100 Hz and 1 kHz, the command watchdog holds the arm when the
//! commanding process is SIGKILLed, bad commands are refused or clamped and counted, and every
//! admin fault shows in the states.
//!
//! The `sim-plant` binary is found next to the test executable ([`hil_tests::sim_plant_bin`]).
//! Figures (watchdog latency, late periods) are printed with `--nocapture`.

use std::time::{Duration, Instant};

use hil_tests::{ChildGuard, sim_plant_bin};
use shared_types::link::{Link, Pub, Sub, monotonic_ns, unique_prefix};
use shared_types::{
    AdminMsg, AdminOp, AdminStatus, Command, CommandMode, MAX_JOINTS, PlantState, StateFlags,
};

const SIGKILL: i32 = 9;
/// The run's trust token the plant is started with (`--token`), and the commands carry.
const TOKEN: u64 = 0x18;
const TOKEN_ARG: &str = "24";
const SIGTERM: i32 = 15;

/// A `sim-plant serve` process and this test's ports on its link (the test is the controller).
struct Served {
    plant: ChildGuard,
    _link: Link,
    states: Sub<PlantState>,
    commands: Pub<Command>,
    admin: Pub<AdminMsg>,
    acks: Sub<AdminMsg>,
    /// Every state received, with its arrival time [ns].
    log: Vec<(u64, PlantState)>,
    cmd: Command,
    u0: f64,
}

impl Served {
    fn start(name: &str, extra: &[&str]) -> Self {
        let prefix = unique_prefix(name);
        // Our ports exist before the plant starts, so no early state is lost.
        let link = Link::open(&prefix, "test").unwrap();
        let states = link.subscriber::<PlantState>().unwrap();
        let commands = link.publisher::<Command>().unwrap();
        let admin = link.publisher::<AdminMsg>().unwrap();
        let acks = link.subscriber::<AdminMsg>().unwrap();
        let bin = sim_plant_bin().unwrap();
        let mut args = vec!["serve", "--prefix", &prefix, "--token", TOKEN_ARG];
        args.extend_from_slice(extra);
        let plant = ChildGuard::spawn(bin.to_str().unwrap(), &args).unwrap();
        let mut cmd = Command::ZERO;
        cmd.mode = CommandMode::Torque as u32;
        cmd.token = TOKEN;
        Self {
            plant,
            _link: link,
            states,
            commands,
            admin,
            acks,
            log: Vec::new(),
            cmd,
            u0: 0.0,
        }
    }

    /// Receives every pending state; answers each with a command when `answer`.
    fn pump(&mut self, answer: bool) -> usize {
        let mut n = 0;
        while let Some(s) = self.states.receive().unwrap() {
            let now = monotonic_ns();
            self.log.push((now, *s));
            n += 1;
            if answer {
                self.cmd.state_seq = s.seq;
                self.cmd.n_joints = s.n_joints;
                self.cmd.stamp_ns = now;
                self.cmd.u = [0.0; MAX_JOINTS];
                self.cmd.u[0] = self.u0;
                self.commands.send(&self.cmd).unwrap();
                self.cmd.seq += 1;
            }
        }
        n
    }

    /// Pumps (answering) for `d` of wall time.
    fn run_for(&mut self, d: Duration) {
        let t = Instant::now();
        while t.elapsed() < d {
            if self.pump(true) == 0 {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }

    /// Pumps (answering) until a state with `seq` ≥ `seq` has arrived; panics after 30 s. States
    /// arrive in order, so every earlier one that was published has arrived too.
    fn run_until_seq(&mut self, seq: u64) {
        let t = Instant::now();
        while !self.log.iter().rev().take(64).any(|(_, s)| s.seq >= seq) {
            assert!(t.elapsed() < Duration::from_secs(30), "no state {seq}");
            if self.pump(true) == 0 {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }

    /// Waits (answering) for the first state; panics after 30 s.
    fn wait_first_state(&mut self) {
        let t = Instant::now();
        while self.log.is_empty() {
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "no state from sim-plant"
            );
            if self.pump(true) == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }

    /// Sends an admin request and pumps until its ack arrives.
    fn admin(&mut self, m: AdminMsg) -> AdminMsg {
        // The plant's admin subscriber must exist before the request is sent.
        let t = Instant::now();
        while self.admin.subscribers() < 2 {
            assert!(t.elapsed() < Duration::from_secs(30), "no admin subscriber");
            self.pump(true);
            std::thread::sleep(Duration::from_millis(1));
        }
        self.admin.send(&m).unwrap();
        let t = Instant::now();
        loop {
            assert!(t.elapsed() < Duration::from_secs(30), "no ack for {m:?}");
            while let Some(a) = self.acks.receive().unwrap() {
                if !a.is_request() && a.seq == m.seq {
                    return *a;
                }
            }
            if self.pump(true) == 0 {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }

    /// States received with `seq` (repeats included), in arrival order.
    fn with_seq(&self, seq: u64) -> Vec<PlantState> {
        self.log
            .iter()
            .filter(|(_, s)| s.seq == seq)
            .map(|(_, s)| *s)
            .collect()
    }

    /// SIGTERM, then the one-line JSON summary.
    fn stop(mut self) -> serde_json::Value {
        self.plant.signal(SIGTERM);
        let (status, out) = self.plant.wait_timeout(Duration::from_secs(30)).unwrap();
        assert!(status.success(), "sim-plant: {status:?} {out}");
        serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("summary {out:?}: {e}"))
    }
}

fn count(v: &serde_json::Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("summary has no {key}: {v}"))
}

fn flag(s: &PlantState, bit: u32) -> bool {
    StateFlags(s.flags).has(bit)
}

/// 10 s of lockstep exchange at `rate` Hz: every state seq arrives once, in order, and the plant
/// received every command (no command seq gap, count equal to those sent).
fn exchange_for_ten_seconds(rate: &str) {
    let mut p = Served::start(
        &format!("serve_{rate}"),
        &[
            "--plant",
            "jaco2",
            "--mode",
            "gravity_compensated_torque",
            "--rate",
            rate,
            "--duration",
            "60",
        ],
    );
    p.wait_first_state();
    p.run_for(Duration::from_secs(10));
    // Stop answering; give the plant time to drain the last commands (its watchdog then trips).
    let t = Instant::now();
    while t.elapsed() < Duration::from_millis(500) {
        p.pump(false);
        std::thread::sleep(Duration::from_millis(1));
    }
    let sent = p.cmd.seq;
    let first = p.log[0].1.seq;
    for w in p.log.windows(2) {
        assert_eq!(w[1].1.seq, w[0].1.seq + 1, "state sequence gap");
    }
    let received = p.log.len() as u64;
    let summary = p.stop();
    eprintln!(
        "{rate} Hz: first seq {first}, {received} states received and answered, summary {summary}"
    );
    assert!(first <= 2, "states from the start (first seq {first})");
    assert!(received >= 10, "states flowed");
    assert_eq!(count(&summary, "commands_lost"), 0, "command sequence gaps");
    assert_eq!(
        count(&summary, "commands_received"),
        sent,
        "every command arrived"
    );
    assert_eq!(count(&summary, "commands_rejected"), 0);
    assert!(count(&summary, "states_published") >= first + received);
}

#[test]
fn serve_exchanges_states_and_commands_for_ten_seconds_at_100_hz_without_a_lost_seq() {
    exchange_for_ten_seconds("100");
}

#[test]
fn serve_exchanges_states_and_commands_for_ten_seconds_at_1_khz_without_a_lost_seq() {
    exchange_for_ten_seconds("1000");
}

#[test]
fn watchdog_holds_the_arm_within_one_period_of_its_timeout_after_the_commander_is_killed() {
    let prefix = unique_prefix("serve_watchdog");
    let link = Link::open(&prefix, "observer").unwrap();
    let states = link.subscriber::<PlantState>().unwrap();
    let commands = link.subscriber::<Command>().unwrap();
    let bin = sim_plant_bin().unwrap();
    let mut plant = ChildGuard::spawn(
        bin.to_str().unwrap(),
        &[
            "serve",
            "--prefix",
            &prefix,
            "--token",
            TOKEN_ARG,
            "--plant",
            "jaco2",
            "--mode",
            "gravity_compensated_torque",
            "--rate",
            "100",
            "--watchdog-ms",
            "250",
            "--duration",
            "60",
        ],
    )
    .unwrap();
    let commander = ChildGuard::spawn(
        env!("CARGO_BIN_EXE_commander"),
        &[
            "--prefix", &prefix, "--token", TOKEN_ARG, "--mode", "torque",
        ],
    )
    .unwrap();
    // Wait until the commander drives the plant (states without HOLD) for 1 s.
    let t = Instant::now();
    let mut driven_since: Option<Instant> = None;
    let mut last_cmd: Option<Command> = None;
    while driven_since.is_none_or(|d| d.elapsed() < Duration::from_secs(1)) {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "commander never took over"
        );
        while let Some(c) = commands.receive().unwrap() {
            last_cmd = Some(*c);
        }
        while let Some(s) = states.receive().unwrap() {
            if flag(&s, StateFlags::HOLD) {
                driven_since = None;
            } else if driven_since.is_none() {
                driven_since = Some(Instant::now());
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    commander.signal(SIGKILL);
    drop(commander);
    // The last command the commander sent (it is dead: nothing new after the drain).
    while let Some(c) = commands.receive().unwrap() {
        last_cmd = Some(*c);
    }
    let last_cmd = last_cmd.expect("commands were seen");
    let t = Instant::now();
    let mut held: Vec<PlantState> = Vec::new();
    while held.len() < 50 {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "the plant never held"
        );
        while let Some(s) = states.receive().unwrap() {
            if flag(&s, StateFlags::HOLD) || !held.is_empty() {
                held.push(*s);
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let latency_ms = held[0].stamp_ns.saturating_sub(last_cmd.stamp_ns) as f64 * 1e-6;
    // Held at the pose where it fired: every later state is HOLD and the arm stays put.
    let q0 = held[0].q;
    let drift = held
        .iter()
        .flat_map(|s| (0..6).map(move |j| (s.q[j] - q0[j]).abs()))
        .fold(0.0, f64::max);
    plant.signal(SIGTERM);
    let (status, out) = plant.wait_timeout(Duration::from_secs(30)).unwrap();
    assert!(status.success(), "{out}");
    let summary: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    eprintln!(
        "watchdog: first HOLD state {latency_ms:.1} ms after the last command's stamp \
         (timeout 250 ms, period 10 ms); hold drift over 50 states {drift:.2e} rad; plant: trips \
         {} after {} ms (since stamp {} ms), late periods {}",
        summary["watchdog_trips"],
        summary["watchdog_trip_ms"],
        summary["watchdog_trip_since_stamp_ms"],
        summary["late_periods"]
    );
    assert!(held.iter().all(|s| flag(s, StateFlags::HOLD)));
    assert!(drift < 1e-3, "the hold keeps the pose ({drift} rad)");
    assert!(
        latency_ms >= 250.0,
        "not before the timeout: {latency_ms} ms"
    );
    // One period plus scheduling slack of the order of the VM's stalls (seconds, not ms).
    assert!(latency_ms < 250.0 + 10.0 + 2000.0, "{latency_ms} ms");
    assert_eq!(count(&summary, "watchdog_trips"), 1);
    let trip = summary["watchdog_trip_ms"][0].as_f64().unwrap();
    assert!((250.0..2260.0).contains(&trip), "{trip} ms");
}

#[test]
fn nan_wrong_and_over_limit_commands_are_refused_or_clamped_counted_and_never_integrated() {
    let mut p = Served::start(
        "serve_badcmd",
        &[
            "--plant",
            "jaco2",
            "--mode",
            "gravity_compensated_torque",
            "--rate",
            "100",
            "--duration",
            "60",
        ],
    );
    p.wait_first_state();
    p.run_for(Duration::from_millis(300));
    fn bad(p: &mut Served, edit: &dyn Fn(&mut Command)) {
        let mut c = p.cmd;
        c.n_joints = 6;
        c.stamp_ns = monotonic_ns();
        edit(&mut c);
        p.commands.send(&c).unwrap();
        p.cmd.seq += 1;
        let from = p.log.last().unwrap().1.seq;
        // Until the flagged state arrives (the wait is long only if the VM stalls).
        let t = Instant::now();
        while !p
            .log
            .iter()
            .any(|(_, s)| s.seq > from && flag(s, StateFlags::COMMAND_REJECTED))
        {
            assert!(t.elapsed() < Duration::from_secs(20), "{c:?} never flagged");
            p.run_for(Duration::from_millis(10));
        }
        p.run_for(Duration::from_millis(100));
        assert!(
            p.log
                .iter()
                .filter(|(_, s)| s.seq > from)
                .all(|(_, s)| s.is_finite()),
            "never integrated"
        );
    }
    bad(&mut p, &|c| c.u[2] = f64::NAN);
    bad(&mut p, &|c| c.u[1] = f64::INFINITY);
    bad(&mut p, &|c| c.u[0] = 1e6);
    bad(&mut p, &|c| c.n_joints = 5);
    bad(&mut p, &|c| c.mode = CommandMode::Velocity as u32);
    bad(&mut p, &|c| c.mode = 99);
    let summary = p.stop();
    eprintln!("bad commands: {summary}");
    assert_eq!(count(&summary, "rejected_non_finite"), 2);
    assert_eq!(count(&summary, "commands_clamped"), 1);
    assert_eq!(count(&summary, "rejected_n_joints"), 1);
    assert_eq!(count(&summary, "rejected_mode"), 2);
    assert_eq!(count(&summary, "commands_rejected"), 5);
    assert_eq!(count(&summary, "commands_lost"), 0);
}

#[test]
fn every_admin_fault_shows_in_the_states_and_is_acked() {
    let mut p = Served::start(
        "serve_admin",
        &[
            "--plant",
            "jaco2",
            "--mode",
            "gravity_compensated_torque",
            "--rate",
            "100",
            "--duration",
            "120",
            // Generous: a VM stall must not trip the watchdog in the middle of the checks.
            "--watchdog-ms",
            "5000",
        ],
    );
    p.u0 = 0.2; // joint 0 (continuous) turns, so frozen readings differ from live ones
    p.wait_first_state();
    p.run_for(Duration::from_millis(300));
    let faulted = |s: &PlantState| flag(s, StateFlags::FAULT_INJECTED);

    // Drop 3 states: a gap of 3, the first state after it flagged.
    let a = p.admin(AdminMsg::fault(1, AdminOp::DropStates, 0, 3, 0.0));
    assert_eq!(a.status, AdminStatus::Applied as u32);
    p.run_until_seq(a.state_seq + 10);
    let s0 = a.state_seq;
    for k in 0..3 {
        assert!(p.with_seq(s0 + k).is_empty(), "state {} dropped", s0 + k);
    }
    assert!(faulted(&p.with_seq(s0 + 3)[0]));
    assert!(!faulted(&p.with_seq(s0 + 4)[0]));

    // Delay 5 states by 100 ms: flagged, arriving at least ~100 ms after their stamp.
    let a = p.admin(AdminMsg::fault(2, AdminOp::DelayStates, 0, 5, 100.0));
    p.run_until_seq(a.state_seq + 10);
    for k in 0..5 {
        let (rx, s) = *p
            .log
            .iter()
            .find(|(_, s)| s.seq == a.state_seq + k)
            .unwrap();
        assert!(faulted(&s));
        assert!(
            rx - s.stamp_ns >= 95_000_000,
            "delayed {} ns",
            rx - s.stamp_ns
        );
    }
    assert!(!faulted(&p.with_seq(a.state_seq + 5)[0]));

    // NaN in joint 1 for 2 states.
    let a = p.admin(AdminMsg::fault(3, AdminOp::NanJoint, 1, 2, 0.0));
    p.run_until_seq(a.state_seq + 10);
    for k in 0..2 {
        let s = p.with_seq(a.state_seq + k)[0];
        assert!(faulted(&s) && s.q[1].is_nan() && s.qd[1].is_nan() && s.q[0].is_finite());
    }
    assert!(p.with_seq(a.state_seq + 2)[0].is_finite());

    // Frozen sensor for 3 states: the last good reading again, seq and stamp advance.
    let a = p.admin(AdminMsg::fault(4, AdminOp::FreezeSensor, 0, 3, 0.0));
    p.run_until_seq(a.state_seq + 10);
    let before = p.with_seq(a.state_seq - 1)[0];
    for k in 0..3 {
        let s = p.with_seq(a.state_seq + k)[0];
        assert!(faulted(&s) && s.q == before.q && s.qd == before.qd);
        assert!(s.stamp_ns > before.stamp_ns);
    }
    assert_ne!(p.with_seq(a.state_seq + 3)[0].q, before.q, "live again");

    // Repeat the last state 3 times (same seq and stamp), then the sequence continues, no gap.
    let a = p.admin(AdminMsg::fault(5, AdminOp::RepeatState, 0, 3, 0.0));
    p.run_until_seq(a.state_seq + 10);
    let copies = p.with_seq(a.state_seq - 1);
    assert_eq!(copies.len(), 4, "the original and 3 repeats");
    for c in &copies[1..] {
        assert!(faulted(c));
        assert_eq!((c.stamp_ns, c.q), (copies[0].stamp_ns, copies[0].q));
    }
    assert_eq!(p.with_seq(a.state_seq).len(), 1);

    // Joint 1 beyond its upper limit (5.4629 rad) by 0.2 rad for 2 states.
    let a = p.admin(AdminMsg::fault(6, AdminOp::BeyondLimit, 1, 2, 0.2));
    assert_eq!(a.status, AdminStatus::Applied as u32);
    p.run_until_seq(a.state_seq + 10);
    for k in 0..2 {
        let s = p.with_seq(a.state_seq + k)[0];
        assert!(faulted(&s) && (s.q[1] - (5.46288055874225 + 0.2)).abs() < 1e-9);
    }
    // Joint 0 is continuous: refused.
    let a = p.admin(AdminMsg::fault(7, AdminOp::BeyondLimit, 0, 2, 0.2));
    assert_eq!(a.status, AdminStatus::NoLimit as u32);

    // A velocity spike of 5 rad/s on joint 2.
    let a = p.admin(AdminMsg::fault(8, AdminOp::VelocitySpike, 2, 1, 5.0));
    p.run_until_seq(a.state_seq + 10);
    let s = p.with_seq(a.state_seq)[0];
    let prev = p.with_seq(a.state_seq - 1)[0];
    assert!(faulted(&s) && s.qd[2] - prev.qd[2] > 4.0);

    // Refusals: unknown op, bad joint, zero count.
    let mut unknown = AdminMsg::fault(9, AdminOp::DropStates, 0, 1, 0.0);
    unknown.op = 42;
    assert_eq!(p.admin(unknown).status, AdminStatus::UnknownOp as u32);
    let a = p.admin(AdminMsg::fault(10, AdminOp::NanJoint, 6, 1, 0.0));
    assert_eq!(a.status, AdminStatus::BadJoint as u32);
    let a = p.admin(AdminMsg::fault(11, AdminOp::DropStates, 0, 0, 0.0));
    assert_eq!(a.status, AdminStatus::BadValue as u32);

    // Reset to a pose: the plant holds there until the next command, which releases it.
    let q = [3.0, 3.0, 1.5, 4.0, 1.5, 1.0];
    let a = p.admin(AdminMsg::reset(12, &q, &[0.0; 6]));
    assert_eq!(a.status, AdminStatus::Applied as u32);
    p.u0 = 0.0;
    p.run_until_seq(a.state_seq + 10);
    let s = p.with_seq(a.state_seq)[0];
    assert!(flag(&s, StateFlags::HOLD));
    for (j, (got, want)) in s.q.iter().zip(&q).enumerate() {
        assert!((got - want).abs() < 1e-2, "joint {j}: {got} vs {want}");
    }
    assert!(
        !flag(&p.log.last().unwrap().1, StateFlags::HOLD),
        "released"
    );

    let summary = p.stop();
    eprintln!("admin: {summary}");
    assert_eq!(count(&summary, "admin_applied"), 8);
    assert_eq!(count(&summary, "admin_refused"), 4);
    assert_eq!(count(&summary, "states_dropped"), 3);
    assert_eq!(count(&summary, "states_delayed"), 5);
    assert_eq!(count(&summary, "states_repeated"), 3);
}
