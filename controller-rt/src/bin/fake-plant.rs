//! A plant stand-in for the cross-process tests and the timing runs, until `sim-plant serve`
//! exists: unit-mass joints with viscous damping (`q̈ = u − c q̇` in torque mode, `q̇ = u` in
//! velocity mode), publishing `PlantState` at a fixed rate and applying the newest `Command`.
//! Like the Jaco's torque mode, it holds (zero velocity, flag HOLD) when no command came for
//! 250 ms or the command says Hold.
//!
//! `fake-plant --prefix P [--rate HZ] [--joints N] [--damping C] [--duration S] [--q0 A,B,..]`
//! Runs until SIGINT/SIGTERM or the duration; prints `fake-plant published N states` on exit.

use std::time::Duration;

use shared_types::link::{Link, install_shutdown_handler, monotonic_ns, shutdown_requested};
use shared_types::{Command, CommandMode, MAX_JOINTS, PlantState, StateFlags};

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let prefix: String = arg(&args, "--prefix", String::new());
    if prefix.is_empty() {
        eprintln!(
            "usage: fake-plant --prefix P [--rate HZ] [--joints N] [--damping C] [--duration S] [--q0 A,B,..]"
        );
        std::process::exit(2);
    }
    let rate: f64 = arg(&args, "--rate", 100.0);
    let n: usize = arg::<usize>(&args, "--joints", 2).clamp(1, MAX_JOINTS);
    let damping: f64 = arg(&args, "--damping", 5.0);
    let duration: f64 = arg(&args, "--duration", f64::INFINITY);
    let q0: String = arg(&args, "--q0", String::new());
    install_shutdown_handler();
    let fail = |e: shared_types::link::LinkError| -> ! {
        eprintln!("fake-plant: {e}");
        std::process::exit(1);
    };
    let link = Link::open(&prefix, "plant").unwrap_or_else(|e| fail(e));
    let states = link.publisher::<PlantState>().unwrap_or_else(|e| fail(e));
    let commands = link.subscriber::<Command>().unwrap_or_else(|e| fail(e));

    let mut st = PlantState::ZERO;
    st.n_joints = n as u32;
    st.flags = StateFlags::SIMULATED | StateFlags::HOLD;
    for (q, v) in
        st.q.iter_mut()
            .zip(q0.split(',').filter_map(|v| v.parse().ok()))
    {
        *q = v;
    }
    let period_ns = (1e9 / rate) as u64;
    let dt = period_ns as f64 * 1e-9;
    let mut cmd = Command::ZERO;
    cmd.mode = CommandMode::Hold as u32;
    let mut last_cmd_ns = 0u64;
    let start = monotonic_ns();
    let mut next = start;
    let end = start.saturating_add((duration * 1e9).min(u64::MAX as f64 / 2.0) as u64);
    while !shutdown_requested() && next < end {
        // The newest command.
        while let Ok(Some(c)) = commands.receive() {
            cmd = *c;
            last_cmd_ns = monotonic_ns();
        }
        let now = monotonic_ns();
        let timed_out = now.saturating_sub(last_cmd_ns) > 250_000_000;
        let mode = if timed_out {
            CommandMode::Hold
        } else {
            CommandMode::from_u32(cmd.mode).unwrap_or(CommandMode::Hold)
        };
        st.flags = StateFlags::SIMULATED
            | if mode == CommandMode::Hold {
                StateFlags::HOLD
            } else {
                0
            };
        for j in 0..n {
            let u = if cmd.u[j].is_finite() { cmd.u[j] } else { 0.0 };
            match mode {
                CommandMode::Torque => st.qd[j] += (u - damping * st.qd[j]) * dt,
                CommandMode::Velocity => st.qd[j] = u,
                CommandMode::Hold => st.qd[j] = 0.0,
            }
            st.q[j] += st.qd[j] * dt;
        }
        st.stamp_ns = monotonic_ns();
        if states.send(&st).is_ok() {
            st.seq += 1;
        }
        next += period_ns;
        let now = monotonic_ns();
        if next > now {
            std::thread::sleep(Duration::from_nanos(next - now));
        } else {
            next = now; // late: do not burst
        }
    }
    println!("fake-plant published {} states", st.seq);
}
