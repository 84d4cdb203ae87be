//! The simulated plant's disturbances over the real link (wall clock): an impulse armed through
//! the admin service starts only with the period that reads its step on `<prefix>/controller/step`
//! (this test publishes the step messages, standing in for controller-rt), and a payload acts from
//! the state its ack names. The arm is the Jaco 2 in gravity-compensated torque mode under u = 0,
//! so it stays still (below 1e-9 rad/s: the base's compensation and the dynamics' bias differ only
//! by rounding) until a disturbance moves it (above 1e-3 rad/s within a period).

use std::time::{Duration, Instant};

use hil_tests::{ChildGuard, sim_plant_bin};
use shared_types::link::{Link, Pub, Sub, unique_prefix};
use shared_types::{AdminMsg, AdminStatus, Command, CommandMode, PlantState, StepMsg};

const TOKEN: u64 = 0x19;
const TOKEN_ARG: &str = "25";
const SIGTERM: i32 = 15;
/// Joint speeds below this are "still" [rad/s].
const STILL: f64 = 1e-9;
/// The Jaco 2's `home` pose.
const HOME: [f64; 6] = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];

struct Rig {
    plant: ChildGuard,
    _link: Link,
    states: Sub<PlantState>,
    commands: Pub<Command>,
    admin: Pub<AdminMsg>,
    acks: Sub<AdminMsg>,
    steps: Pub<StepMsg>,
    log: Vec<PlantState>,
    cmd: Command,
}

impl Rig {
    fn start() -> Self {
        let prefix = unique_prefix("disturb");
        let link = Link::open(&prefix, "test").unwrap();
        let states = link.subscriber::<PlantState>().unwrap();
        let commands = link.publisher::<Command>().unwrap();
        let admin = link.publisher::<AdminMsg>().unwrap();
        let acks = link.subscriber::<AdminMsg>().unwrap();
        let steps = link.publisher::<StepMsg>().unwrap();
        let bin = sim_plant_bin().unwrap();
        let args = [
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
            "--duration",
            "120",
            // A VM stall must not trip the watchdog (its hold would move the arm).
            "--watchdog-ms",
            "5000",
        ];
        let plant = ChildGuard::spawn(bin.to_str().unwrap(), &args).unwrap();
        let mut cmd = Command::ZERO;
        cmd.mode = CommandMode::Torque as u32;
        cmd.token = TOKEN;
        cmd.n_joints = 6;
        Self {
            plant,
            _link: link,
            states,
            commands,
            admin,
            acks,
            steps,
            log: Vec::new(),
            cmd,
        }
    }

    /// Answers every pending state with u = 0; returns how many arrived.
    fn pump(&mut self) -> usize {
        let mut n = 0;
        while let Some(s) = self.states.receive().unwrap() {
            self.log.push(*s);
            n += 1;
            self.cmd.state_seq = s.seq;
            self.cmd.stamp_ns = shared_types::link::monotonic_ns();
            self.commands.send(&self.cmd).unwrap();
            self.cmd.seq += 1;
        }
        n
    }

    fn last_seq(&self) -> Option<u64> {
        self.log.last().map(|s| s.seq)
    }

    /// Pumps until a state with `seq` ≥ `seq` has arrived; panics after 30 s.
    fn run_until_seq(&mut self, seq: u64) {
        let t = Instant::now();
        while self.last_seq().is_none_or(|s| s < seq) {
            assert!(t.elapsed() < Duration::from_secs(30), "no state {seq}");
            if self.pump() == 0 {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }

    /// Sends an admin request once the plant subscribes, pumps until its ack.
    fn admin(&mut self, m: AdminMsg) -> AdminMsg {
        let t = Instant::now();
        while self.admin.subscribers() < 2 {
            assert!(t.elapsed() < Duration::from_secs(30), "no admin subscriber");
            self.pump();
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
            if self.pump() == 0 {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }

    /// Publishes policy step `step` of `episode` once the plant subscribes.
    fn step(&mut self, episode: u64, step: u32) {
        let t = Instant::now();
        while self.steps.subscribers() < 1 {
            assert!(t.elapsed() < Duration::from_secs(30), "no step subscriber");
            self.pump();
            std::thread::sleep(Duration::from_millis(1));
        }
        let mut s = StepMsg::ZERO;
        s.token = TOKEN;
        s.episode_id = episode;
        s.step = step;
        s.horizon = 20;
        self.steps.send(&s).unwrap();
    }

    fn state(&self, seq: u64) -> PlantState {
        *self
            .log
            .iter()
            .find(|s| s.seq == seq)
            .unwrap_or_else(|| panic!("no state {seq}"))
    }

    fn stop(mut self) -> serde_json::Value {
        self.plant.signal(SIGTERM);
        let (status, out) = self.plant.wait_timeout(Duration::from_secs(30)).unwrap();
        assert!(status.success(), "sim-plant: {status:?} {out}");
        serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("summary {out:?}: {e}"))
    }
}

fn speed(s: &PlantState) -> f64 {
    s.qd[..6].iter().fold(0.0, |m, v| m.max(v.abs()))
}

#[test]
fn an_impulse_moves_the_arm_only_after_its_step_message_and_a_payload_from_its_ack() {
    let mut r = Rig::start();
    r.run_until_seq(30);
    assert!(speed(r.log.last().unwrap()) < STILL, "still under u = 0");

    // 0.5 N·m on joint 0 (vertical axis) for 50 ms from policy step 5 of episode 9, once.
    let a = r.admin(AdminMsg::impulse(
        1,
        5,
        0.05,
        &[0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
        1,
    ));
    assert_eq!(a.status, AdminStatus::Applied as u32);
    for k in 0..5 {
        r.step(9, k);
        let s = r.last_seq().unwrap();
        r.run_until_seq(s + 3);
    }
    r.step(8, 5); // step 5 of another episode comes first: it starts there (any episode)
    let before = r.last_seq().unwrap();
    r.run_until_seq(before + 30);
    r.step(9, 5); // once: not again
    let s = r.last_seq().unwrap();
    r.run_until_seq(s + 5);
    let first = (0..=before + 30)
        .find(|&k| speed(&r.state(k)) > STILL)
        .expect("the impulse moved the arm");
    assert!(
        first > before,
        "moved at state {first}, the step came after {before}"
    );
    assert!(speed(&r.state(first)) > 1e-3, "{:?}", r.state(first).qd);
    let after = r.state(first + 10);
    assert!(after.qd[0] > 0.05, "joint 0 spins up: {:?}", after.qd);

    // Reset to home (still), then a payload: the arm falls from the ack's state on.
    let a = r.admin(AdminMsg::reset(2, &HOME, &[0.0; 6]));
    assert_eq!(a.status, AdminStatus::Applied as u32);
    r.run_until_seq(a.state_seq + 20);
    let still = r.last_seq().unwrap();
    assert!(speed(&r.state(still)) < STILL, "{:?}", r.state(still).qd);
    let p = r.admin(AdminMsg::payload(3, 2.0, [0.0, 0.0, 0.05]));
    assert_eq!(p.status, AdminStatus::Applied as u32);
    r.run_until_seq(p.state_seq + 20);
    for k in still..p.state_seq {
        assert!(
            speed(&r.state(k)) < STILL,
            "state {k} before the payload moves"
        );
    }
    assert!(
        speed(&r.state(p.state_seq)) > 1e-3,
        "the payload pulls from its ack's state: {:?}",
        r.state(p.state_seq).qd
    );

    let summary = r.stop();
    eprintln!("disturbances: {summary}");
    assert_eq!(summary["impulses_armed"], 1);
    assert_eq!(summary["impulses_applied"], 1);
    assert_eq!(summary["impulse_state_seq"], serde_json::json!([first]));
    assert_eq!(summary["impulse_physics_steps"], 50);
    assert_eq!(summary["steps_received"], 7);
    assert_eq!(summary["payload_kg"], 2.0);
    assert_eq!(summary["faults_injected"], 0);
}
