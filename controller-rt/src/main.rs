//! `controller-rt --config FILE.toml [--prefix NAME] [--duration SECONDS] [--summary FILE.json]
//! [--time-scale X] [-q|-v]`
//!
//! Runs the executor against the iceoryx2 links under `--prefix` until SIGINT/SIGTERM or the
//! duration ends, then commands the plant's hold and writes the summary. Exit codes
//! (`cli_common::exit`): 0 done (the duration ended, or SIGTERM), 1 link failure, 2 bad
//! configuration or arguments, 130 interrupted (SIGINT).

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use controller_rt::summary::{Allocations, RunReport, summary_json};
use controller_rt::{
    Executor, Io, LinkIo, MonotonicClock, Runner, Settings, policy_exchange, spawn_intake,
};
use shared_types::alloc_count::{CountingAlloc, counted};
use shared_types::link::shutdown_requested;
use shared_types::{Command, CommandMode};

// Counts allocations after start-up: on the tick thread (this one) and on every thread.
#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// The fixed-rate controller of the arm.
#[derive(Debug, Parser)]
#[command(version, about, after_help = cli_common::SERVICE_EXIT_CODES_HELP)]
struct Cli {
    /// The configuration (TOML; see config/jaco2.toml for every field and its unit).
    #[arg(long)]
    config: PathBuf,
    /// Namespace of every iceoryx2 service (`<prefix>/state`, ...).
    #[arg(long, default_value = "armlearn")]
    prefix: String,
    /// Stop after this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
    /// Write the timing and counter summary here on exit (JSON).
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Plant seconds per wall second, 1 to 100 (overrides the file's timing.time_scale; for a
    /// simulated plant run as fast, e.g. `sim-plant serve --time-scale 2`). The stale-state limit
    /// (plant.stale_ticks) grows with it, as the plant's scheduling jitter does not shrink.
    #[arg(long, allow_hyphen_values = true)]
    time_scale: Option<f64>,
    #[command(flatten)]
    verbosity: cli_common::Verbosity,
}

fn main() -> std::process::ExitCode {
    use cli_common::exit;
    use std::process::ExitCode;
    let cli = Cli::parse();
    cli_common::init_logging(cli.verbosity);
    let mut settings = match Settings::load(&cli.config) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("controller-rt: bad configuration: {e}");
            return ExitCode::from(exit::BAD_INPUT);
        }
    };
    if let Some(d) = cli.duration
        && !(d.is_finite() && d > 0.0)
    {
        eprintln!("controller-rt: --duration must be a positive number of seconds, got {d}");
        return ExitCode::from(exit::BAD_INPUT);
    }
    if let Some(x) = cli.time_scale {
        if !(1.0..=100.0).contains(&x) {
            eprintln!(
                "controller-rt: --time-scale {x}: expected 1 to 100 (plant seconds per wall second)"
            );
            return ExitCode::from(exit::BAD_INPUT);
        }
        set_time_scale(&mut settings, x);
    }
    cli_common::install_signal_handlers();
    if let Err(e) = run(&cli, settings) {
        eprintln!("controller-rt: {e:#}");
        // A plant that is not the configured robot is bad input, not a failure; a stop during
        // the check is an interrupt.
        use controller_rt::robot_check::RobotCheckError;
        return ExitCode::from(match e.downcast_ref::<RobotCheckError>() {
            Some(RobotCheckError::Interrupted) => cli_common::service_exit_code(),
            Some(r) if r.is_bad_input() => exit::BAD_INPUT,
            _ => exit::FAILURE,
        });
    }
    ExitCode::from(cli_common::service_exit_code())
}

/// `--time-scale x`: the wall tick period `period / x`; the stale-state limit in ticks scaled by
/// how much faster than the file's scale the ticks come.
fn set_time_scale(settings: &mut Settings, x: f64) {
    let file_scale = settings.period_ns as f64 / settings.wall_period_ns.max(1) as f64;
    settings.wall_period_ns = ((settings.period_ns as f64 / x).round() as u64).max(1);
    let ratio = x / file_scale;
    if ratio > 1.0 {
        settings.stale_ticks = (f64::from(settings.stale_ticks) * ratio).ceil() as u32;
    }
}

fn run(cli: &Cli, settings: Settings) -> anyhow::Result<()> {
    let (slots, intake) = policy_exchange(settings.policy_limits());
    // The tick thread (this one) keeps the plant's ports; the learner's are on the intake thread.
    let (io, learner_side) = LinkIo::open(&cli.prefix).context("opening the links")?;
    if let Some(robot) = &settings.robot {
        let wait = std::time::Duration::from_secs_f64(robot.wait_for_description_s);
        let ours = robot.description();
        controller_rt::robot_check::check_plant_robot(&io.link, &ours, wait, shutdown_requested)?;
        tracing::info!(model = %robot.model, "the plant's robot description matches");
    }
    let intake = spawn_intake(&cli.prefix, learner_side, intake, |id, r| match r {
        Ok(_) => tracing::info!(policy_id = id, "policy accepted"),
        Err(e) => tracing::warn!(policy_id = id, "policy rejected: {e}"),
    })
    .context("starting the intake thread")?;
    tracing::info!(
        prefix = %cli.prefix,
        rate_hz = settings.rate_hz,
        ticks_per_step = settings.ticks_per_step,
        dx = settings.layout.dx,
        du = settings.du(),
        "controller-rt started"
    );
    for w in controller_rt::realtime::apply(&settings.realtime) {
        tracing::warn!("{w}");
    }
    let clock = MonotonicClock::new(settings.spin_ns);
    let rate = settings.rate_hz;
    let n_joints = settings.n_joints;
    let exec = Executor::new(settings, slots);
    let mut runner = Runner::new(clock, io, exec);
    // --duration is wall time (skipped periods do not stretch the run).
    let end_ns = cli
        .duration
        .map(|d| shared_types::link::monotonic_ns().saturating_add((d * 1e9) as u64));
    let stop = move || {
        shutdown_requested() || end_ns.is_some_and(|e| shared_types::link::monotonic_ns() >= e)
    };

    let t0 = std::time::Instant::now();
    // Warm-up, not counted: until the first plant state and one heartbeat later, so the plant's
    // state and command connections are set up (iceoryx2's first send or receive on a new
    // connection allocates; the learner's connections are the intake thread's).
    let warmup = runner.exec.settings().status_every_ticks + 1;
    let mut since_state = 0;
    while since_state < warmup && !stop() {
        runner.tick();
        if runner.exec.mode() != shared_types::ControllerMode::Starting {
            since_state += 1;
        }
    }
    let ((), counts) = counted(|| runner.run(None, stop));
    let alloc = Allocations {
        tick_thread: counts.this_thread,
        all_threads: counts.all_threads,
    };
    let elapsed = t0.elapsed().as_secs_f64();

    // Leave the plant in its own hold.
    let mut hold = Command::ZERO;
    hold.mode = CommandMode::Hold as u32;
    hold.n_joints = n_joints as u32;
    hold.seq = runner.exec.command().seq.wrapping_add(1);
    let _ = runner.io.send_command(&hold);

    let c = *runner.exec.counters();
    // Publishes what the tick handed over last, then stops.
    let intake = intake.stop();
    let summary = summary_json(&RunReport {
        rate_hz: rate,
        duration_s: elapsed,
        timing: &runner.timing,
        counters: &c,
        policies_accepted: runner.exec.slots().accepted(),
        policies_rejected: runner.exec.slots().rejected(),
        link: &runner.link_errors,
        intake,
        alloc,
    });
    tracing::info!(
        ticks = runner.timing.ticks,
        deadline_misses = runner.timing.deadline_misses,
        episodes = c.episodes,
        allocations = alloc.tick_thread,
        "controller-rt stopped"
    );
    if let Some(path) = &cli.summary {
        let text = serde_json::to_string_pretty(&summary)?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("writing the summary {}", path.display()))?;
    }
    Ok(())
}
