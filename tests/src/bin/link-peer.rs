//! A second process on the actuator link, for the cross-process tests and the latency benchmark.
//!
//! `link-peer --prefix P --role echo --count N`: acts as the plant in lockstep: publishes state `i`,
//! waits for the command that answers it, checks its sequence numbers, N times; exits 0 when all
//! arrived in order, 3 on a time-out, 4 on a sequence error.
//!
//! `link-peer --prefix P --role stream --period-us U`: publishes stamped states every U µs until
//! killed (for the one-way latency benchmark).
//!
//! `link-peer --prefix P --role forge --token T --count N`: a forger on the learner link. For each
//! of the first N episode records and N status messages the controller publishes, it publishes a
//! copy with token T (not the run's): the record with `episode_id + FORGED_EPISODE_OFFSET`, the
//! status saying that the requested policy was rejected, and with each status a policy with token
//! T under the learner's next policy id (which the controller refuses as untrusted, naming that
//! id). Exits 0 after N of each (or when killed with SIGTERM), printing
//! `{"records": r, "statuses": s, "policies": p}`, what it published.
//!
//! `link-peer --prefix P --role forge-commands --token T --count N [--u0 V]`: a forger on the
//! actuator link, beside the controller: answers each of the next N plant states with a `Torque`
//! command of V N·m on every joint (default 10), carrying token T (not the run's), the state's
//! `seq` as `state_seq` and its own `seq` counting on from the controller's newest command (so
//! only the token tells them apart). Exits 0 after N (or when killed with SIGTERM), printing
//! `{"commands": c}`, what it published; 3 when no plant state came within 20 s.

use std::time::{Duration, Instant};

use shared_types::link::{Link, monotonic_ns};
use shared_types::{
    Command, CommandMode, EpisodeRecord, MAX_JOINTS, PlantState, PolicyMsg, StatusMsg, Zeroed,
};

/// Added to a forged record's episode id, so that a test can look for it in the dataset.
const FORGED_EPISODE_OFFSET: u64 = 1_000_000;

/// What the peer does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Role {
    /// The plant in lockstep: a state, then the command that answers it, `--count` times.
    Echo,
    /// Stamped states every `--period-us` until killed.
    Stream,
    /// Forged episode records and statuses on the learner link (wrong token).
    Forge,
    /// Forged torque commands on the actuator link (wrong token).
    ForgeCommands,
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
    /// The token the forged messages carry (forge, forge-commands).
    #[arg(long, default_value_t = 0)]
    token: u64,
    /// The torque of every joint in a forged command [N·m] (forge-commands).
    #[arg(long, default_value_t = 10.0, allow_hyphen_values = true)]
    u0: f64,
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
    match args.role {
        Role::Forge => return forge(&link, args),
        Role::ForgeCommands => return forge_commands(&link, args),
        Role::Echo | Role::Stream => {}
    }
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
        Role::Forge | Role::ForgeCommands => Ok(()),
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

/// The command forger (see the module doc): torque commands with the wrong token, one per state.
fn forge_commands(link: &Link, args: &Args) -> Result<(), (i32, String)> {
    let fail = |e: shared_types::link::LinkError| (1, e.to_string());
    shared_types::link::install_shutdown_handler();
    let states = link.subscriber::<PlantState>().map_err(fail)?;
    // Also listens to the controller's commands, to forge plausible sequence numbers.
    let theirs = link.subscriber::<Command>().map_err(fail)?;
    let commands = link.publisher::<Command>().map_err(fail)?;
    let t0 = Instant::now();
    let mut cmd = Command::ZERO;
    cmd.mode = CommandMode::Torque as u32;
    cmd.token = args.token;
    let mut sent = 0u64;
    while sent < args.count && !shared_types::link::shutdown_requested() {
        while let Some(c) = theirs.receive().map_err(fail)? {
            if c.token != args.token {
                cmd.seq = cmd.seq.max(c.seq + 1);
            }
        }
        let mut got = false;
        while let Some(s) = states.receive().map_err(fail)? {
            got = true;
            // A state means the plant is up, its command subscriber with it.
            if sent >= args.count {
                continue;
            }
            let n = (s.n_joints as usize).min(MAX_JOINTS);
            cmd.n_joints = s.n_joints;
            cmd.state_seq = s.seq;
            cmd.stamp_ns = monotonic_ns();
            cmd.u = [0.0; MAX_JOINTS];
            cmd.u[..n].fill(args.u0);
            commands.send(&cmd).map_err(fail)?;
            cmd.seq += 1;
            sent += 1;
        }
        if !got {
            if sent == 0 && t0.elapsed() > Duration::from_secs(20) {
                return Err((3, "no plant state within 20 s".into()));
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    println!("{{\"commands\": {sent}}}");
    Ok(())
}

/// The forger (see the module doc): copies of the controller's messages with the wrong token.
fn forge(link: &Link, args: &Args) -> Result<(), (i32, String)> {
    let fail = |e: shared_types::link::LinkError| (1, e.to_string());
    shared_types::link::install_shutdown_handler();
    let records_in = link.subscriber::<EpisodeRecord>().map_err(fail)?;
    let status_in = link.subscriber::<StatusMsg>().map_err(fail)?;
    let records_out = link.publisher::<EpisodeRecord>().map_err(fail)?;
    let status_out = link.publisher::<StatusMsg>().map_err(fail)?;
    let policy_out = link.publisher::<PolicyMsg>().map_err(fail)?;
    let mut policy = PolicyMsg::new_boxed();
    let (mut records, mut statuses, mut policies) = (0u64, 0u64, 0u64);
    let mut last_status_seq = 0;
    while (records < args.count || statuses < args.count)
        && !shared_types::link::shutdown_requested()
    {
        while let Some(r) = records_in.receive().map_err(fail)? {
            if r.token == args.token || records >= args.count {
                continue; // our own, or enough
            }
            let mut f = EpisodeRecord::new_boxed();
            f.as_mut().clone_from(&r);
            f.token = args.token;
            f.episode_id += FORGED_EPISODE_OFFSET;
            records_out.send(&f).map_err(fail)?;
            records += 1;
        }
        while let Some(s) = status_in.receive().map_err(fail)? {
            // One forgery per tenth status of the controller's, while a request runs.
            if s.token == args.token || statuses >= args.count || s.request_id == 0 {
                continue;
            }
            if s.seq < last_status_seq + 10 {
                continue;
            }
            last_status_seq = s.seq;
            let mut f = *s;
            f.token = args.token;
            f.seq += 1;
            // "Your policy was refused": a learner that believed it would throw its update away.
            let (code, a, b) = shared_types::PolicyRejected::Untrusted.to_wire();
            (f.last_reject_code, f.last_reject_a, f.last_reject_b) = (code, a, b);
            f.last_reject_policy_id = s.last_accepted_policy_id.max(s.active_policy_id);
            status_out.send(&f).map_err(fail)?;
            statuses += 1;
            // A policy with the wrong token under the learner's next id: the controller refuses
            // it as untrusted, and its status names that id, which the learner's own policy takes
            // next. A learner that believed it would throw its update away.
            policy.token = args.token;
            policy.policy_id = s.last_accepted_policy_id.max(s.active_policy_id) + 1;
            policy_out.send(&policy).map_err(fail)?;
            policies += 1;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    println!("{{\"records\": {records}, \"statuses\": {statuses}, \"policies\": {policies}}}");
    Ok(())
}
