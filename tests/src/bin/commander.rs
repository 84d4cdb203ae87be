//! A stand-in controller for the `sim-plant serve` tests: answers every plant state with one
//! command, until killed (the watchdog test SIGKILLs it) or stopped (SIGTERM: exit 0; SIGINT: 130).
//!
//! `commander --prefix P --token T [--mode torque|velocity] [--u0 V]`: command `u = [V, 0, …]`
//! (default 0) for the state's `n_joints`, `state_seq` = the state's `seq`, `stamp_ns` = now,
//! `token` = T (the run's trust token the plant was started with).

use std::time::Duration;

use shared_types::link::{Link, monotonic_ns};
use shared_types::{Command, CommandMode, PlantState};

/// The command mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Mode {
    /// Joint torques.
    Torque,
    /// Joint velocities.
    Velocity,
}

/// A stand-in controller: one command per plant state (see the module doc).
#[derive(Debug, clap::Parser)]
#[command(version, after_help = cli_common::SERVICE_EXIT_CODES_HELP)]
struct Args {
    /// Namespace of the iceoryx2 services.
    #[arg(long)]
    prefix: String,
    /// The trust token every command carries (`sim-plant serve --token`).
    #[arg(long)]
    token: u64,
    /// The command mode.
    #[arg(long, value_enum, default_value_t = Mode::Torque)]
    mode: Mode,
    /// The first joint's command (the others 0).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    u0: f64,
    #[command(flatten)]
    verbosity: cli_common::Verbosity,
}

fn main() -> std::process::ExitCode {
    let args = <Args as clap::Parser>::parse();
    cli_common::init_logging(args.verbosity);
    cli_common::install_signal_handlers();
    let prefix = args.prefix;
    let u0 = args.u0;
    let mode = match args.mode {
        Mode::Torque => CommandMode::Torque,
        Mode::Velocity => CommandMode::Velocity,
    };
    let fail = |e: shared_types::link::LinkError| -> ! {
        eprintln!("commander: {e}");
        std::process::exit(1);
    };
    let link = Link::open(&prefix, "commander").unwrap_or_else(|e| fail(e));
    let states = link.subscriber::<PlantState>().unwrap_or_else(|e| fail(e));
    let commands = link.publisher::<Command>().unwrap_or_else(|e| fail(e));
    let mut cmd = Command::ZERO;
    cmd.mode = mode as u32;
    cmd.token = args.token;
    while !shared_types::link::shutdown_requested() {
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
    std::process::ExitCode::from(cli_common::service_exit_code())
}
