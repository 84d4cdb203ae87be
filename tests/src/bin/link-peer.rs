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

/// What the peer does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Role {
    /// The plant in lockstep: a state, then the command that answers it, `--count` times.
    Echo,
    /// Stamped states every `--period-us` until killed.
    Stream,
}

/// A second process on the actuator link (see the module doc).
#[derive(Debug, clap::Parser)]
#[command(
    version,
    after_help = "Exit codes: 0 all commands in order, 1 link failure, 2 bad flag, 3 time-out, 4 sequence error."
)]
struct Args {
    /// Namespace of the iceoryx2 services.
    #[arg(long)]
    prefix: String,
    /// What to do.
    #[arg(long, value_enum)]
    role: Role,
    /// States to exchange (echo).
    #[arg(long, default_value_t = 10_000)]
    count: u64,
    /// Period between states [µs] (stream).
    #[arg(long, default_value_t = 500)]
    period_us: u64,
    #[command(flatten)]
    verbosity: cli_common::Verbosity,
}

fn main() {
    let args = <Args as clap::Parser>::parse();
    cli_common::init_logging(args.verbosity);
    let code = match run(&args) {
        Ok(()) => 0,
        Err((code, msg)) => {
            eprintln!("link-peer: {msg}");
            code
        }
    };
    std::process::exit(code);
}

fn run(args: &Args) -> Result<(), (i32, String)> {
    let prefix = args.prefix.as_str();
    let fail = |e: shared_types::link::LinkError| (1, e.to_string());
    let link = Link::open(prefix, "peer").map_err(fail)?;
    let states = link.publisher::<PlantState>().map_err(fail)?;
    let mut st = PlantState::ZERO;
    st.n_joints = 6;
    match args.role {
        Role::Echo => {
            let count = args.count;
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
        Role::Stream => {
            let period = Duration::from_micros(args.period_us);
            let mut seq = 0;
            loop {
                st.seq = seq;
                st.stamp_ns = monotonic_ns();
                states.send(&st).map_err(fail)?;
                seq += 1;
                std::thread::sleep(period);
            }
        }
    }
}
