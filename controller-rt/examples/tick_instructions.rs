//! The tick thread's whole work per tick on the real iceoryx2 ports, for instruction counts that
//! do not depend on the machine's load: the Jaco 2 configuration (`config/jaco2.toml`), an
//! in-process plant publishing a state before every tick, and a learner side that publishes one
//! policy, asks for episodes and reads every record and status; 10 000 ticks on a manual clock,
//! 200 µs of wall time apart so that the intake thread keeps up.
//!
//! ```text
//! cargo build --release -p controller-rt --example tick_instructions
//! valgrind --tool=callgrind --toggle-collect='*one_tick*' \
//!     target/release/examples/tick_instructions
//! ```
//! Callgrind then counts only inside `one_tick` (`Runner::tick`, on the tick thread); divide by
//! the ticks printed.

#[path = "../benches/fixture/mod.rs"]
mod fixture;

use std::time::{Duration, Instant};

use controller_rt::{
    Executor, LinkIo, ManualClock, Runner, Settings, policy_exchange, spawn_intake,
};
use shared_types::link::{Link, unique_prefix};
use shared_types::{Command, ControlRequest, EpisodeRecord, PlantState, PolicyMsg, StatusMsg};

const TICKS: u64 = 10_000;
const HOME: [f64; 6] = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];

/// One tick, kept out of line so that callgrind can count exactly it.
#[inline(never)]
fn one_tick(r: &mut Runner<ManualClock, LinkIo>) {
    r.tick();
}

fn main() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/jaco2.toml");
    let s = Settings::load(&path).expect("config/jaco2.toml");
    let (token, horizon, dx) = (s.token, s.horizon, s.layout.dx as u32);
    let dt = s.policy_dt_ns() as f64 * 1e-9;
    let prefix = unique_prefix("tick_instructions");
    let (slots, intake) = policy_exchange(s.policy_limits());
    let (io, learner_side) = LinkIo::open(&prefix).expect("links");
    let intake = spawn_intake(&prefix, learner_side, intake, |_, _| {}).expect("intake");
    let link = Link::open(&prefix, "world").expect("link");
    let state_pub = link.publisher::<PlantState>().expect("state");
    let cmd_sub = link.subscriber::<Command>().expect("command");
    let policy_pub = link.publisher::<PolicyMsg>().expect("policy");
    let control_pub = link.publisher::<ControlRequest>().expect("control");
    let episode_sub = link.subscriber::<EpisodeRecord>().expect("episode");
    let status_sub = link.subscriber::<StatusMsg>().expect("status");
    let mut r = Runner::new(ManualClock::new(1_000_000_000), io, Executor::new(s, slots));

    let p = fixture::policy(dx, 6, horizon, dt, token);
    // SAFETY: both are valid PolicyMsg; copied in place.
    policy_pub
        .send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(&*p, dst, 1) })
        .expect("publish the policy");
    let t0 = Instant::now();
    while r.exec.slots().ready_id() != Some(1) {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the policy never arrived"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut st = PlantState::ZERO;
    st.n_joints = 6;
    st.q[..6].copy_from_slice(&HOME);
    let (mut episodes, mut statuses, mut requested) = (0u64, 0u64, false);
    for _ in 0..TICKS {
        st.seq += 1;
        st.stamp_ns = r.next_release();
        state_pub.send(&st).expect("state");
        one_tick(&mut r);
        std::thread::sleep(Duration::from_micros(200));
        while cmd_sub.receive().expect("command").is_some() {}
        episodes += episode_sub.drain(|_| {}).expect("episodes") as u64;
        statuses += status_sub.drain(|_| {}).expect("statuses") as u64;
        if !requested && statuses > 0 {
            requested = true;
            let req = fixture::endless_episodes(token, &HOME);
            control_pub.send(&req).expect("request");
        }
    }
    intake.stop();
    println!(
        "{TICKS} ticks, {} episodes made, {episodes} received, {statuses} statuses",
        r.exec.counters().episodes
    );
}
