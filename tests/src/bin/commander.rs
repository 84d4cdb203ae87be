//! A stand-in controller for the `sim-plant serve` tests: answers every plant state with one
//! command, until killed (the watchdog test SIGKILLs it).
//!
//! `commander --prefix P [--mode torque|velocity] [--u0 V]`: command `u = [V, 0, …]` (default 0)
//! for the state's `n_joints`, `state_seq` = the state's `seq`, `stamp_ns` = now.

use std::time::Duration;

use shared_types::link::{Link, monotonic_ns};
use shared_types::{Command, CommandMode, PlantState};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let Some(prefix) = arg(&args, "--prefix") else {
        eprintln!("usage: commander --prefix P [--mode torque|velocity] [--u0 V]");
        std::process::exit(2);
    };
    let mode = match arg(&args, "--mode").as_deref() {
        None | Some("torque") => CommandMode::Torque,
        Some("velocity") => CommandMode::Velocity,
        Some(other) => {
            eprintln!("commander: unknown --mode {other}");
            std::process::exit(2);
        }
    };
    let u0: f64 = arg(&args, "--u0")
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    let fail = |e: shared_types::link::LinkError| -> ! {
        eprintln!("commander: {e}");
        std::process::exit(1);
    };
    let link = Link::open(&prefix, "commander").unwrap_or_else(|e| fail(e));
    let states = link.subscriber::<PlantState>().unwrap_or_else(|e| fail(e));
    let commands = link.publisher::<Command>().unwrap_or_else(|e| fail(e));
    let mut cmd = Command::ZERO;
    cmd.mode = mode as u32;
    loop {
        let mut got = false;
        while let Some(s) = states.receive().unwrap_or_else(|e| fail(e)) {
            got = true;
            cmd.state_seq = s.seq;
            cmd.n_joints = s.n_joints;
            cmd.u = [0.0; shared_types::MAX_JOINTS];
            cmd.u[0] = u0;
            cmd.stamp_ns = monotonic_ns();
            commands.send(&cmd).unwrap_or_else(|e| fail(e));
            cmd.seq += 1;
        }
        if !got {
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}
