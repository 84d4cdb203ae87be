//! A second process on the actuator link, for the cross-process tests and the latency benchmark.
//!
//! `link-peer --prefix P --role echo --count N`: acts as the plant in lockstep: publishes state `i`,
//! waits for the command that answers it, checks its sequence numbers, N times; exits 0 when all
//! arrived in order, 3 on a time-out, 4 on a sequence error.
//!
//! `link-peer --prefix P --role stream --period-us U`: publishes stamped states every U µs until
//! killed (for the one-way latency benchmark).
//!
//! `link-peer --prefix P --role forge --count N --marker M [--dx 4 --du 2 --horizon 100]`: a stray
//! process on the learner link (the soak's forged records): waits for a status of the running
//! controller, then publishes N clean-looking episode records of its current request and policy
//! (episode ids M, M+1, …, so the soak can find them in the dataset) and N statuses, none with the
//! run's token (the payloads are zero-filled, so a token field is 0); exits 0, 3 when no
//! controller or learner is there within 10 s.

use std::time::{Duration, Instant};

use shared_types::link::{Link, monotonic_ns};
use shared_types::{Command, EpisodeEnd, EpisodeRecord, PlantState, StatusMsg};

/// What the peer does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Role {
    /// The plant in lockstep: a state, then the command that answers it, `--count` times.
    Echo,
    /// Stamped states every `--period-us` until killed.
    Stream,
    /// Forged episode records and statuses without the run's token (`--count` of each).
    Forge,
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
    /// First episode id of the forged records (forge).
    #[arg(long, default_value_t = 1 << 62)]
    marker: u64,
    /// State dimension of the forged records (forge).
    #[arg(long, default_value_t = 4)]
    dx: u32,
    /// Action dimension of the forged records (forge).
    #[arg(long, default_value_t = 2)]
    du: u32,
    /// Horizon of the forged records [steps] (forge).
    #[arg(long, default_value_t = 100)]
    horizon: u32,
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
        Role::Forge => forge(args, &link),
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

/// Publishes `--count` forged episode records and statuses (see the module doc).
fn forge(args: &Args, link: &Link) -> Result<(), (i32, String)> {
    let fail = |e: shared_types::link::LinkError| (1, e.to_string());
    let status = link.subscriber::<StatusMsg>().map_err(fail)?;
    let records = link.publisher::<EpisodeRecord>().map_err(fail)?;
    let statuses = link.publisher::<StatusMsg>().map_err(fail)?;
    let t0 = Instant::now();
    let mut real: Option<StatusMsg> = None;
    while real.is_none() || records.subscribers() == 0 || statuses.subscribers() < 2 {
        let _ = status.drain(|s| real = Some(*s)).map_err(fail)?;
        if t0.elapsed() > Duration::from_secs(10) {
            return Err((
                3,
                format!(
                    "no controller status or no learner within 10 s (status seen: {}, record subscribers {}, status subscribers {})",
                    real.is_some(),
                    records.subscribers(),
                    statuses.subscribers()
                ),
            ));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let Some(real) = real else {
        return Err((3, "no controller status".into()));
    };
    let steps = args.horizon.min(shared_types::MAX_T as u32);
    for i in 0..args.count {
        let id = args.marker + i;
        records
            .send_with(|r| {
                r.episode_id = id;
                r.policy_id = real.active_policy_id;
                r.request_id = real.request_id;
                r.start_ns = monotonic_ns();
                r.noise_seed = id;
                r.horizon = steps;
                r.steps = steps;
                r.dx = args.dx;
                r.du = args.du;
                r.end = EpisodeEnd::Complete as u32;
                for (t, s) in r.stamp_ns.iter_mut().take(steps as usize).enumerate() {
                    *s = r.start_ns + t as u64 * 50_000_000;
                }
            })
            .map_err(fail)?;
        // A heartbeat of another controller: the running one's request, counters that jump.
        statuses
            .send_with(|s| {
                s.seq = real.seq + 1_000_000 + i;
                s.stamp_ns = monotonic_ns();
                s.ticks = real.ticks;
                s.request_id = real.request_id;
                s.active_policy_id = real.active_policy_id;
                s.episodes_total = real.episodes_total + 1_000;
                s.mode = real.mode;
                s.episodes_done = real.episodes_requested;
                s.episodes_requested = real.episodes_requested;
            })
            .map_err(fail)?;
        std::thread::sleep(Duration::from_millis(20));
    }
    println!(
        "forged {} records (ids {}..) and {} statuses for request {}",
        args.count, args.marker, args.count, real.request_id
    );
    Ok(())
}
