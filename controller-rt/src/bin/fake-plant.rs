//! A plant stand-in for the cross-process tests and the timing runs, until `sim-plant serve`
//! exists: unit-mass joints with viscous damping (`q̈ = u − c q̇` in torque mode, `q̇ = u` in
//! velocity mode), publishing `PlantState` at a fixed rate and applying the newest `Command`.
//! Like the Jaco's torque mode, it holds (zero velocity, flag HOLD) when no command came for
//! 250 ms or the command says Hold.
//!
//! `fake-plant --prefix P [--rate HZ] [--joints N] [--damping C] [--duration S] [--q0 A,B,..]`
//! Runs until SIGINT/SIGTERM or the duration; prints `fake-plant published N states` on exit
//! (exit 0, 130 after SIGINT; 2 on a bad flag).

use std::time::Duration;

use shared_types::link::{Link, monotonic_ns, shutdown_requested};
use shared_types::{Command, CommandMode, MAX_JOINTS, PlantState, StateFlags};

/// A plant stand-in: unit-mass damped joints on the actuator link.
#[derive(Debug, clap::Parser)]
#[command(version, after_help = cli_common::SERVICE_EXIT_CODES_HELP)]
struct Args {
    /// Namespace of the iceoryx2 services.
    #[arg(long)]
    prefix: String,
    /// State rate [Hz].
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Joints (1 to MAX_JOINTS).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=MAX_JOINTS as u64))]
    joints: u64,
    /// Viscous damping c [1/s].
    #[arg(long, default_value_t = 5.0, allow_hyphen_values = true)]
    damping: f64,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, default_value_t = f64::INFINITY)]
    duration: f64,
    /// Initial joint positions, comma-separated [rad].
    #[arg(long, default_value = "", allow_hyphen_values = true)]
    q0: String,
    #[command(flatten)]
    verbosity: cli_common::Verbosity,
}

fn main() -> std::process::ExitCode {
    let args = <Args as clap::Parser>::parse();
    cli_common::init_logging(args.verbosity);
    let Args {
        prefix,
        rate,
        damping,
        duration,
        q0,
        ..
    } = args;
    let n = args.joints as usize;
    let bad = |msg: String| {
        eprintln!("fake-plant: {msg}");
        std::process::ExitCode::from(cli_common::exit::BAD_INPUT)
    };
    if !(rate.is_finite() && rate > 0.0 && rate <= 1e5) {
        return bad(format!("--rate {rate}: expected 0 < HZ <= 100000"));
    }
    if duration.is_nan() || duration <= 0.0 {
        return bad(format!(
            "--duration {duration}: expected a positive number of seconds"
        ));
    }
    let q0: Vec<f64> = match q0
        .split(',')
        .filter(|v| !v.trim().is_empty())
        .map(|v| v.trim().parse::<f64>().map_err(|_| v.to_string()))
        .collect()
    {
        Ok(q) => q,
        Err(v) => return bad(format!("--q0: {v:?} is not a number [rad]")),
    };
    cli_common::install_signal_handlers();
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
    for (q, v) in st.q.iter_mut().zip(q0) {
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
    std::process::ExitCode::from(cli_common::service_exit_code())
}
