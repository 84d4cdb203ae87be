//! A second process on the actuator link, for the cross-process tests and the latency benchmark.
//!
//! `link-peer --prefix P --role echo --count N`: acts as the plant in lockstep: publishes state `i`,
//! waits for the command that answers it, checks its sequence numbers, N times; exits 0 when all
//! arrived in order, 3 on a time-out, 4 on a sequence error.
//!
//! `link-peer --prefix P --role stream --period-us U`: publishes stamped states every U µs until
//! killed (for the one-way latency benchmark).

use std::time::{Duration, Instant};

use shared_types::link::{Link, monotonic_ns};
use shared_types::{Command, PlantState};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (Some(prefix), Some(role)) = (arg(&args, "--prefix"), arg(&args, "--role")) else {
        eprintln!("usage: link-peer --prefix P --role echo|stream [--count N] [--period-us U]");
        std::process::exit(2);
    };
    let code = match run(&prefix, &role, &args) {
        Ok(()) => 0,
        Err((code, msg)) => {
            eprintln!("link-peer: {msg}");
            code
        }
    };
    std::process::exit(code);
}

fn run(prefix: &str, role: &str, args: &[String]) -> Result<(), (i32, String)> {
    let fail = |e: shared_types::link::LinkError| (1, e.to_string());
    let link = Link::open(prefix, "peer").map_err(fail)?;
    let states = link.publisher::<PlantState>().map_err(fail)?;
    let mut st = PlantState::ZERO;
    st.n_joints = 6;
    match role {
        "echo" => {
            let count: u64 = arg(args, "--count")
                .and_then(|c| c.parse().ok())
                .unwrap_or(10_000);
            let commands = link.subscriber::<Command>().map_err(fail)?;
            // Wait for the other side's ports, or early samples are lost (iceoryx2 pitfall I5).
            let t0 = Instant::now();
            while states.subscribers() == 0 || commands.publishers() == 0 {
                if t0.elapsed() > Duration::from_secs(20) {
                    return Err((3, "the controller side never connected".into()));
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let mut next_cmd_seq = None;
            for seq in 0..count {
                st.seq = seq;
                st.stamp_ns = monotonic_ns();
                st.q[0] = seq as f64;
                states.send(&st).map_err(fail)?;
                let t = Instant::now();
                loop {
                    if let Some(c) = commands.receive().map_err(fail)? {
                        if c.state_seq != seq {
                            return Err((
                                4,
                                format!(
                                    "command answers state {} while {seq} was sent",
                                    c.state_seq
                                ),
                            ));
                        }
                        if let Some(want) = next_cmd_seq
                            && c.seq != want
                        {
                            return Err((4, format!("command seq {} after {}", c.seq, want - 1)));
                        }
                        if c.u[0] != -(seq as f64) {
                            return Err((4, format!("command payload {} for state {seq}", c.u[0])));
                        }
                        next_cmd_seq = Some(c.seq + 1);
                        break;
                    }
                    if t.elapsed() > Duration::from_secs(5) {
                        return Err((3, format!("no command for state {seq} within 5 s")));
                    }
                    std::thread::yield_now();
                }
            }
            println!("peer ok {count}");
            Ok(())
        }
        "stream" => {
            let period = Duration::from_micros(
                arg(args, "--period-us")
                    .and_then(|c| c.parse().ok())
                    .unwrap_or(500),
            );
            let mut seq = 0;
            loop {
                st.seq = seq;
                st.stamp_ns = monotonic_ns();
                states.send(&st).map_err(fail)?;
                seq += 1;
                std::thread::sleep(period);
            }
        }
        other => Err((2, format!("unknown role {other}"))),
    }
}
