//! `sim-plant serve --clock sim`: the plant as the clock of a lockstep, with this test as the
//! participant (standing in for controller-rt, speaking its side of the protocol through
//! `shared_types::link::lockstep::Participant`).
//!
//! Shows: states come on the tick grid (every tick for the Jaco 2, every fifth for the 20 Hz Box2D
//! arm under 100 Hz ticks), stamped with simulated time; the same commands give bit-identical
//! states in two runs; the command delay is what it says (a command answering the state of
//! period j acts over period j + delay); and a participant that stops answering is named by the
//! plant, which exits 1 after its timeout instead of waiting forever; an impulse armed through the
//! admin service and started by a step message acts from the period that reads the message, the
//! same in two runs to the bit.

use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};

use shared_types::link::lockstep::{Participant, WaitSettings};
use shared_types::link::{Link, Pub, Sub, unique_prefix};
use shared_types::lockstep::participant;
use shared_types::{AdminMsg, AdminStatus, Command, CommandMode, PlantState, StepMsg};

const BIN: &str = env!("CARGO_BIN_EXE_sim-plant");
/// The run's trust token the plant is started with, and the commands carry.
const TOKEN: u64 = 1818;
const TOKEN_ARG: &str = "1818";

struct Plant(Child);

impl Plant {
    fn start(prefix: &str, extra: &[&str]) -> Self {
        let mut args = vec![
            "serve", "--clock", "sim", "--prefix", prefix, "--token", TOKEN_ARG,
        ];
        args.extend_from_slice(extra);
        let child = Process::new(BIN)
            .args(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        Self(child)
    }

    /// SIGTERM, then the summary it prints.
    fn stop(mut self) -> (i32, serde_json::Value, String) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc_kill(self.0.id() as i32, 15) };
        self.wait()
    }

    fn wait(&mut self) -> (i32, serde_json::Value, String) {
        let out = std::mem::replace(&mut self.0, Process::new("true").spawn().unwrap())
            .wait_with_output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        let v = serde_json::from_str(text.trim()).unwrap_or(serde_json::Value::Null);
        (
            out.status.code().unwrap_or(-1),
            v,
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    }
}

impl Drop for Plant {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

struct Controller {
    _link: Link,
    me: Participant,
    states: Sub<PlantState>,
    commands: Pub<Command>,
    seq: u64,
}

impl Controller {
    fn join(prefix: &str, period_ns: u64, timeout: Duration) -> Self {
        let link = Link::open(prefix, "test-controller").unwrap();
        let mut me = Participant::open(
            &link,
            participant::CONTROLLER,
            period_ns,
            WaitSettings {
                timeout,
                ..WaitSettings::default()
            },
        )
        .unwrap();
        let states = link.subscriber().unwrap();
        let commands = link.publisher().unwrap();
        me.join(&|| false).unwrap();
        Self {
            _link: link,
            me,
            states,
            commands,
            seq: 0,
        }
    }

    /// One tick: the states that came with it, then our command (torque `u`, or the plant's hold
    /// for `None`), then the answer and the wait for the next tick.
    fn tick(&mut self, u: Option<&[f64]>) -> Vec<PlantState> {
        let mut got = Vec::new();
        self.states.drain(|s| got.push(*s)).unwrap();
        let mut c = Command::ZERO;
        c.seq = self.seq;
        c.token = TOKEN;
        self.seq += 1;
        c.stamp_ns = self.me.current().unwrap().sim_ns;
        match u {
            Some(u) => {
                c.mode = CommandMode::Torque as u32;
                c.n_joints = u.len() as u32;
                c.u[..u.len()].copy_from_slice(u);
            }
            None => c.mode = CommandMode::Hold as u32,
        }
        self.commands.send(&c).unwrap();
        self.me.advance(&|| false).unwrap();
        got
    }
}

/// `n` ticks of the Jaco 2 under a torque that changes every tick; the states seen.
fn jaco_run(prefix: &str, delay: &str, n: usize) -> Vec<PlantState> {
    let plant = Plant::start(prefix, &["--plant", "jaco2", "--command-delay", delay]);
    let mut c = Controller::join(prefix, 10_000_000, Duration::from_secs(10));
    let mut seen = Vec::new();
    for k in 0..n {
        let a = 0.3 * (k as f64 * 0.1).sin();
        seen.extend(c.tick(Some(&[a, 0.0, -a, 0.1, 0.0, 0.0])));
    }
    c.me.leave();
    let (code, summary, err) = plant.stop();
    assert_eq!(code, 0, "{err}");
    assert_eq!(summary["clock"], "sim");
    assert!(summary["lockstep_ticks"].as_u64().unwrap() >= n as u64);
    seen
}

#[test]
fn states_come_on_the_tick_grid_stamped_with_simulated_time_and_repeat_bit_for_bit() {
    let a = jaco_run(&unique_prefix("ls_det_a"), "1", 300);
    let b = jaco_run(&unique_prefix("ls_det_b"), "1", 300);
    assert_eq!(a.len(), 300, "one state per tick");
    for (i, s) in a.iter().enumerate() {
        assert_eq!(s.seq, i as u64);
        assert_eq!(
            s.stamp_ns,
            i as u64 * 10_000_000,
            "stamped with simulated time"
        );
    }
    assert!(a[299].q[0] != a[0].q[0], "the torque moved the arm");
    for (x, y) in a.iter().zip(&b) {
        let bits = |s: &PlantState| {
            s.q.iter()
                .chain(&s.qd)
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(x), bits(y), "state {} differs between two runs", x.seq);
        assert_eq!(x.flags, y.flags);
    }
}

#[test]
fn the_command_delay_shifts_the_response_by_whole_periods() {
    // One torque pulse on joint 0 at tick 20 (the command that answers state 20): without delay
    // state 21 already moves; with one period of delay only state 22 does.
    let run = |delay: &str, name: &str| {
        let prefix = unique_prefix(name);
        let plant = Plant::start(&prefix, &["--plant", "jaco2", "--command-delay", delay]);
        let mut c = Controller::join(&prefix, 10_000_000, Duration::from_secs(10));
        let mut seen = Vec::new();
        for k in 0..40 {
            let u = if k == 20 { 5.0 } else { 0.0 };
            seen.extend(c.tick(Some(&[u, 0.0, 0.0, 0.0, 0.0, 0.0])));
        }
        c.me.leave();
        let (code, _, err) = plant.stop();
        assert_eq!(code, 0, "{err}");
        seen
    };
    let accel = |s: &[PlantState], i: usize| s[i + 1].qd[0] - 2.0 * s[i].qd[0] + s[i - 1].qd[0];
    let d0 = run("0", "ls_delay0");
    let d1 = run("1", "ls_delay1");
    // The pulse shows as a kink in joint 0's velocity: at state 21 without delay, 22 with it.
    let kink = |s: &[PlantState]| {
        (2..38)
            .max_by(|&i, &j| accel(s, i).abs().total_cmp(&accel(s, j).abs()))
            .unwrap()
    };
    assert_eq!(
        kink(&d0),
        21,
        "no delay: the command acts over the next period"
    );
    assert_eq!(kink(&d1), 22, "one period of delay");
}

#[test]
fn a_box2d_plant_publishes_every_fifth_tick_of_a_100_hz_lockstep() {
    let prefix = unique_prefix("ls_box2d");
    let plant = Plant::start(&prefix, &["--plant", "arm2d", "--tick-hz", "100"]);
    let link = Link::open(&prefix, "test-controller").unwrap();
    let mut me = Participant::open(
        &link,
        participant::CONTROLLER,
        10_000_000,
        WaitSettings::default(),
    )
    .unwrap();
    let states: Sub<PlantState> = link.subscriber().unwrap();
    me.join(&|| false).unwrap();
    let mut at_tick = Vec::new();
    for k in 0..50u64 {
        states.drain(|s| at_tick.push((k, s.stamp_ns))).unwrap();
        me.advance(&|| false).unwrap();
    }
    me.leave();
    let (code, summary, err) = plant.stop();
    assert_eq!(code, 0, "{err}");
    assert_eq!(at_tick.len(), 10, "{at_tick:?}");
    for (i, (k, stamp)) in at_tick.iter().enumerate() {
        assert_eq!(*k, 5 * i as u64, "a state every fifth tick");
        assert_eq!(*stamp, *k * 10_000_000);
    }
    assert_eq!(
        summary["command_delay_periods"], 0,
        "no delay for the Box2D worlds"
    );
}

#[test]
fn a_silent_participant_is_named_and_the_plant_exits_1_after_its_timeout() {
    let prefix = unique_prefix("ls_silent");
    let mut plant = Plant::start(&prefix, &["--plant", "jaco2", "--lockstep-timeout", "1.5"]);
    let mut c = Controller::join(&prefix, 10_000_000, Duration::from_secs(10));
    for _ in 0..10 {
        c.tick(None);
    }
    // Stop answering (as a SIGKILLed controller would).
    let t0 = Instant::now();
    let (code, _, err) = plant.wait();
    let waited = t0.elapsed();
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("controller-rt stopped answering") && err.contains("tick 10"),
        "{err}"
    );
    assert!(waited < Duration::from_secs(30), "{waited:?}");
}

#[test]
fn a_plant_that_stops_ticking_is_named_by_the_participant() {
    let prefix = unique_prefix("ls_plant_gone");
    let plant = Plant::start(&prefix, &["--plant", "jaco2"]);
    let mut c = Controller::join(&prefix, 10_000_000, Duration::from_millis(1500));
    c.tick(None);
    drop(plant); // SIGKILL
    let e = c.me.advance(&|| false);
    let e = match e {
        Ok(_) => c.me.advance(&|| false).unwrap_err(),
        Err(e) => e,
    };
    let msg = e.to_string();
    assert!(msg.contains("sim-plant stopped answering"), "{msg}");
}

#[test]
fn lockstep_flags_are_checked() {
    let out = Process::new(BIN)
        .args([
            "serve",
            "--plant",
            "arm2d",
            "--clock",
            "sim",
            "--tick-hz",
            "30",
            "--token",
            TOKEN_ARG,
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--tick-hz") && err.contains("whole number of ticks"),
        "{err}"
    );
    let out = Process::new(BIN)
        .args([
            "serve",
            "--plant",
            "jaco2",
            "--clock",
            "sim",
            "--time-scale",
            "2",
            "--token",
            TOKEN_ARG,
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--time-scale"));
    let out = Process::new(BIN)
        .args([
            "serve",
            "--plant",
            "jaco2",
            "--tick-hz",
            "100",
            "--token",
            TOKEN_ARG,
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--clock sim"));
}

/// A lockstep run of the Jaco 2 under a constant torque: a step message (policy step
/// `tick / 5`, episode 1) with every fifth tick's command, and `impulse` (if any) requested at
/// tick 3. Returns the states and the plant's summary.
fn impulse_run(name: &str, impulse: Option<AdminMsg>) -> (Vec<PlantState>, serde_json::Value) {
    let prefix = unique_prefix(name);
    let plant = Plant::start(&prefix, &["--plant", "jaco2"]);
    let mut c = Controller::join(&prefix, 10_000_000, Duration::from_secs(10));
    let link = Link::open(&prefix, "test-disturber").unwrap();
    let steps: Pub<StepMsg> = link.publisher().unwrap();
    let admin: Pub<AdminMsg> = link.publisher().unwrap();
    let acks: Sub<AdminMsg> = link.subscriber().unwrap();
    let mut seen = Vec::new();
    for k in 0..60u64 {
        if k == 3
            && let Some(m) = impulse
        {
            admin.send(&m).unwrap();
        }
        if k % 5 == 0 {
            let mut s = StepMsg::ZERO;
            s.episode_id = 1;
            s.step = (k / 5) as u32;
            s.horizon = 12;
            steps.send(&s).unwrap();
        }
        seen.extend(c.tick(Some(&[0.5, 0.0, -0.5, 0.1, 0.0, 0.0])));
    }
    let mut got_ack = Vec::new();
    acks.drain(|a| {
        if !a.is_request() {
            got_ack.push(a.status)
        }
    })
    .unwrap();
    if impulse.is_some() {
        assert_eq!(got_ack, vec![AdminStatus::Applied as u32]);
    }
    c.me.leave();
    let (code, summary, err) = plant.stop();
    assert_eq!(code, 0, "{err}");
    (seen, summary)
}

#[test]
fn an_impulse_starts_with_the_period_that_reads_its_step_and_repeats_bit_for_bit() {
    // Policy step 4 is announced with tick 20's command: the impulse acts over period 20, so
    // state 21 is the first it changes.
    let m = AdminMsg::impulse(1, 4, 0.03, &[4.0, -3.0, 2.0, 0.0, 0.0, 0.5], 1);
    let (a, sa) = impulse_run("ls_imp_a", Some(m));
    let (b, sb) = impulse_run("ls_imp_b", Some(m));
    let (c, _) = impulse_run("ls_imp_none", None);
    let bits = |s: &PlantState| {
        s.q.iter()
            .chain(&s.qd)
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(a.len(), 60);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(bits(x), bits(y), "state {} differs between two runs", x.seq);
    }
    for (x, y) in a.iter().zip(&c).take(21) {
        assert_eq!(bits(x), bits(y), "state {}: nothing before the step", x.seq);
    }
    assert_ne!(
        bits(&a[21]),
        bits(&c[21]),
        "the impulse acts over period 20"
    );
    for s in [&sa, &sb] {
        assert_eq!(s["impulses_applied"], 1, "{s}");
        assert_eq!(s["impulse_state_seq"], serde_json::json!([21]), "{s}");
        assert_eq!(s["impulse_physics_steps"], 30, "{s}");
        assert_eq!(s["steps_received"], 12, "{s}");
    }
}
