//! State-to-command turnaround through the real iceoryx2 link (in one process, shared memory):
//! the plant side publishes a state, the controller side receives the newest state, steps the
//! executor (Jaco 2 configuration, an episode running) and publishes the command, and the plant
//! side receives it. Target: median < 20 µs. Also prints p50/p99 over 100 000 round trips.

mod fixture;

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use controller_rt::{Executor, Io, LinkIo, Settings, policy_exchange};
use shared_types::link::{Link, monotonic_ns, unique_prefix};
use shared_types::{Command, PlantState};

struct Setup {
    io: LinkIo,
    exec: Executor,
    state_pub: shared_types::link::Pub<PlantState>,
    cmd_sub: shared_types::link::Sub<Command>,
    st: PlantState,
    buf: PlantState,
    _link: Link,
}

fn setup() -> Setup {
    let prefix = unique_prefix("bench_turnaround");
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/jaco2.toml");
    let s = Settings::load(&path).unwrap();
    let (slots, mut intake) = policy_exchange(s.policy_limits());
    let p = fixture::policy(
        s.layout.dx as u32,
        6,
        s.horizon,
        s.policy_dt_ns() as f64 * 1e-9,
        s.token,
    );
    intake.offer(&p).unwrap();
    let token = s.token;
    let mut exec = Executor::new(s, slots);
    // The intake thread is not needed: no requests, no records (its mailbox ends are dropped).
    let (io, _) = LinkIo::open(&prefix).unwrap();
    let link = Link::open(&prefix, "plant").unwrap();
    let state_pub = link.publisher::<PlantState>().unwrap();
    let cmd_sub = link.subscriber::<Command>().unwrap();
    let mut st = PlantState::ZERO;
    st.n_joints = 6;
    st.q = [3.0; 8];
    exec.step(1, Some(&st));
    exec.handle_request(&fixture::endless_episodes(token, &st.q[..6]));
    Setup {
        io,
        exec,
        state_pub,
        cmd_sub,
        st,
        buf: PlantState::ZERO,
        _link: link,
    }
}

impl Setup {
    /// One round trip; returns the command's state_seq.
    fn round_trip(&mut self) -> u64 {
        self.st.seq += 1;
        self.st.stamp_ns = monotonic_ns();
        self.state_pub.send(&self.st).unwrap();
        let fresh = self.io.latest_state(&mut self.buf).unwrap();
        self.exec.step(self.st.stamp_ns, fresh.then_some(&self.buf));
        self.exec.record_published();
        self.io.send_command(self.exec.command()).unwrap();
        loop {
            if let Some(c) = self.cmd_sub.receive().unwrap() {
                return c.state_seq;
            }
        }
    }
}

fn turnaround(c: &mut Criterion) {
    let mut s = setup();
    for _ in 0..1000 {
        s.round_trip();
    }
    let mut v = Vec::with_capacity(100_000);
    for _ in 0..100_000 {
        let t0 = monotonic_ns();
        let seq = s.round_trip();
        v.push(monotonic_ns() - t0);
        assert_eq!(seq, s.st.seq);
    }
    v.sort_unstable();
    let q = |f: f64| v[((v.len() as f64 * f) as usize).min(v.len() - 1)] as f64 / 1000.0;
    println!(
        "turnaround over 100000 round trips: p50 {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.1} µs",
        q(0.5),
        q(0.99),
        q(0.999),
        q(1.0)
    );
    c.bench_function("state_to_command_turnaround", |b| {
        b.iter(|| black_box(s.round_trip()))
    });
}

criterion_group!(benches, turnaround);
criterion_main!(benches);
