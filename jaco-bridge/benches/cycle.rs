//! The bridge's own work per 100 Hz cycle, everything but the vendor's calls (the arm is
//! `jaco_bridge::fake::FakeArm`): target ≤ 20 µs.
//!
//! - `bridge_cycle/core`: read → state → one command into the rules → decide (joint limits,
//!   speeds, the workspace box by forward kinematics on the Jaco 2's `FixedChain`) → torques to
//!   the arm, in torque mode.
//! - `bridge_cycle/link`: the same through `serve::link_cycle` on real iceoryx2 ports (in one
//!   process): the state published, the command received. The controller's send of that command
//!   and its receive of the state (another process in real life) are outside the timing.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::{Duration, Instant};

use jaco_bridge::fake::FakeArm;
use jaco_bridge::safety::{Decision, ExternalFlags};
use jaco_bridge::serve::{BridgeCore, PERIOD_NS, link_cycle};
use shared_types::link::{Link, Pub, Sub, unique_prefix};
use shared_types::{Command, PlantState};

const TOKEN: u64 = 1;

fn core() -> BridgeCore<FakeArm> {
    // A stale time long enough that the benchmark's fake clock never makes the command stale.
    let mut c = jaco_bridge::fake::fake_core(60_000.0, TOKEN, false);
    // Hardly any motion: the arm stays inside its limits however long the benchmark runs.
    c.arm_mut().dt = 1e-9;
    c
}

fn command(k: u64) -> Command {
    let mut c = Command::ZERO;
    c.seq = k;
    c.stamp_ns = k * PERIOD_NS;
    c.token = TOKEN;
    c.n_joints = 6;
    c.u[..6].fill(0.01 * ((k % 5) as f64 - 2.0));
    c
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("bridge_cycle");

    let mut b = core();
    b.start().expect("position mode");
    let mut k = 0u64;
    g.bench_function("core", |bench| {
        bench.iter(|| {
            let now = k * PERIOD_NS;
            let st = b.read(now);
            b.on_command(black_box(&command(k)), now);
            let d = b.act(now, ExternalFlags::default());
            k += 1;
            black_box((st, d))
        })
    });
    assert_eq!(
        b.last_decision(),
        Decision::Torque,
        "the benchmark ran in torque mode"
    );
    assert_eq!(b.safety().counts().events_total(), 0);

    let prefix = unique_prefix("bridge_bench");
    let bridge = Link::open(&prefix, "jaco-bridge").expect("link");
    let states: Pub<PlantState> = bridge.publisher().expect("state publisher");
    let commands: Sub<Command> = bridge.subscriber().expect("command subscriber");
    let controller = Link::open(&prefix, "controller").expect("link");
    let ctl_states: Sub<PlantState> = controller.subscriber().expect("state subscriber");
    let ctl_commands: Pub<Command> = controller.publisher().expect("command publisher");
    let mut b = core();
    b.start().expect("position mode");
    let mut k = 0u64;
    g.bench_function("link", |bench| {
        bench.iter_custom(|iters| {
            let mut spent = Duration::ZERO;
            for _ in 0..iters {
                ctl_commands.send(&command(k)).expect("send");
                let t0 = Instant::now();
                let (d, linked) = link_cycle(
                    &mut b,
                    &states,
                    &commands,
                    k * PERIOD_NS,
                    ExternalFlags::default(),
                );
                spent += t0.elapsed();
                black_box((d, linked.is_ok()));
                while let Ok(Some(_)) = ctl_states.receive_quiet() {}
                k += 1;
            }
            spent
        })
    });
    assert_eq!(
        b.last_decision(),
        Decision::Torque,
        "the benchmark ran in torque mode"
    );
    assert_eq!(b.safety().counts().events_total(), 0);
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
