//! `controller-rt --config FILE.toml [--prefix NAME] [--duration SECONDS] [--summary FILE.json]
//! [--time-scale X] [--clock sim|wall] [--lockstep-timeout SECONDS] [-q|-v]`
//!
//! Runs the executor against the iceoryx2 links under `--prefix` until SIGINT/SIGTERM or the
//! duration ends, then commands the plant's hold and writes the summary. With `--clock sim` the
//! clock is the simulated plant's (`sim-plant serve --clock sim`, [`controller_rt::lockstep`]).
//! Exit codes (`cli_common::exit`): 0 done (the duration ended, or SIGTERM), 1 link failure (a
//! silent plant in lockstep included), 2 bad configuration or arguments (a plant ticking at
//! another rate included), 130 interrupted (SIGINT).

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use controller_rt::summary::{Allocations, RunReport, summary_json};
use controller_rt::{
    Clock, ClockKind, Executor, Io, LinkIo, LockstepClock, LockstepStats, MonotonicClock, Runner,
    Settings, plan_exchange, policy_exchange, spawn_intake_with_plans,
};
use shared_types::alloc_count::{CountingAlloc, counted};
use shared_types::link::lockstep::LockstepError;
use shared_types::link::shutdown_requested;
use shared_types::{Command, CommandMode};

// Counts allocations after start-up: on the tick thread (this one) and on every thread.
#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// `--clock`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ClockArg {
    /// Real time (`CLOCK_MONOTONIC`).
    Wall,
    /// The simulated plant's time, in lockstep with `sim-plant serve --clock sim`.
    Sim,
}

/// The fixed-rate controller of the arm.
#[derive(Debug, Parser)]
#[command(version, about, after_help = cli_common::SERVICE_EXIT_CODES_HELP)]
struct Cli {
    /// The configuration (TOML; see config/jaco2.toml for every field and its unit).
    #[arg(long)]
    config: PathBuf,
    /// Namespace of every iceoryx2 service (`<prefix>/state`, ...).
    #[arg(long, default_value = shared_types::link::DEFAULT_PREFIX)]
    prefix: String,
    /// Stop after this many seconds of wall time (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
    /// Write the timing and counter summary here on exit (JSON).
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Plant seconds per wall second, 1 to 100 (overrides the file's timing.time_scale; for a
    /// simulated plant run as fast, e.g. `sim-plant serve --time-scale 2`). The stale-state limit
    /// (plant.stale_ticks) grows with it, as the plant's scheduling jitter does not shrink.
    /// With --clock wall only.
    #[arg(long, allow_hyphen_values = true)]
    time_scale: Option<f64>,
    /// Whose time to tick on: `wall` (real time) or `sim` (the simulated plant's, in lockstep
    /// with `sim-plant serve --clock sim`; the learner's compute time then does not move the
    /// arm). Overrides the file's timing.clock (default wall).
    #[arg(long, value_enum)]
    clock: Option<ClockArg>,
    /// With --clock sim: wall time [s] to wait for the plant's next tick before giving up,
    /// naming sim-plant (exit 1).
    #[arg(long, default_value_t = 10.0, allow_hyphen_values = true)]
    lockstep_timeout: f64,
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
    let t = cli.lockstep_timeout;
    if !(t.is_finite() && t > 0.0 && t <= 3600.0) {
        eprintln!(
            "controller-rt: --lockstep-timeout must be a number of seconds, 0 < s <= 3600, got {t}"
        );
        return ExitCode::from(exit::BAD_INPUT);
    }
    match cli.clock {
        Some(ClockArg::Wall) => settings.clock = ClockKind::Wall,
        Some(ClockArg::Sim) => settings.clock = ClockKind::Sim,
        None => {}
    }
    if settings.clock == ClockKind::Sim {
        if cli.time_scale.is_some() {
            eprintln!("controller-rt: --time-scale applies to --clock wall only");
            return ExitCode::from(exit::BAD_INPUT);
        }
        // The plant's time: a tick per plant tick, the stale-state limit unscaled.
        settings.wall_period_ns = settings.period_ns;
    } else if let Some(x) = cli.time_scale {
        if !(1.0..=100.0).contains(&x) {
            eprintln!(
                "controller-rt: --time-scale {x}: expected 1 to 100 (plant seconds per wall second)"
            );
            return ExitCode::from(exit::BAD_INPUT);
        }
        set_time_scale(&mut settings, x);
    }
    cli_common::install_signal_handlers();
    match run(&cli, settings) {
        Ok(Ended::Clean) => {}
        Ok(Ended::Lockstep(LockstepError::Interrupted)) => {}
        Ok(Ended::Lockstep(e)) => {
            eprintln!("controller-rt: {e}");
            return ExitCode::from(match e {
                LockstepError::PeriodMismatch { .. } => exit::BAD_INPUT,
                _ => exit::FAILURE,
            });
        }
        Err(e) => {
            eprintln!("controller-rt: {e:#}");
            // A plant that is not the configured robot is bad input, not a failure; a stop
            // during the check is an interrupt.
            use controller_rt::robot_check::RobotCheckError;
            return ExitCode::from(match e.downcast_ref::<RobotCheckError>() {
                Some(RobotCheckError::Interrupted) => cli_common::service_exit_code(),
                Some(r) if r.is_bad_input() => exit::BAD_INPUT,
                _ => exit::FAILURE,
            });
        }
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

/// How a run ended, for the exit code.
enum Ended {
    /// The duration ended, or a shutdown was requested.
    Clean,
    /// The lockstep failed (the plant went silent, a link failed, or bad input).
    Lockstep(LockstepError),
}

fn run(cli: &Cli, settings: Settings) -> anyhow::Result<Ended> {
    let (slots, intake) = policy_exchange(settings.policy_limits());
    // Plans (MPC) meet the policies' limits, and are for the episode running.
    let (plans, plan_intake) = plan_exchange(settings.policy_limits());
    // The tick thread (this one) keeps the plant's ports; the learner's are on the intake thread.
    let (io, learner_side) = LinkIo::open(&cli.prefix).context("opening the links")?;
    if let Some(robot) = &settings.robot {
        let wait = std::time::Duration::from_secs_f64(robot.wait_for_description_s);
        let ours = robot.description();
        controller_rt::robot_check::check_plant_robot(&io.link, &ours, wait, shutdown_requested)?;
        tracing::info!(model = %robot.model, "the plant's robot description matches");
    }
    let intake = spawn_intake_with_plans(
        &cli.prefix,
        learner_side,
        intake,
        plan_intake,
        |id, r| match r {
            Ok(_) => tracing::info!(policy_id = id, "policy accepted"),
            Err(e) => tracing::warn!(policy_id = id, "policy rejected: {e}"),
        },
        |id, r| match r {
            Ok(_) => tracing::debug!(plan_id = id, "plan accepted"),
            Err(e) => tracing::warn!(plan_id = id, "plan rejected: {e}"),
        },
    )
    .context("starting the intake thread")?;
    tracing::info!(
        prefix = %cli.prefix,
        rate_hz = settings.rate_hz,
        ticks_per_step = settings.ticks_per_step,
        dx = settings.layout.dx,
        du = settings.du(),
        clock = settings.clock.name(),
        "controller-rt started"
    );
    for w in controller_rt::realtime::apply(&settings.realtime) {
        tracing::warn!("{w}");
    }
    // --duration is wall time (skipped periods do not stretch the run).
    let end_ns = cli
        .duration
        .map(|d| shared_types::link::monotonic_ns().saturating_add((d * 1e9) as u64));
    let stop = move || {
        shutdown_requested() || end_ns.is_some_and(|e| shared_types::link::monotonic_ns() >= e)
    };
    let exec_settings = settings.clone();
    match settings.clock {
        ClockKind::Wall => {
            let clock = MonotonicClock::new(settings.spin_ns);
            let exec = Executor::with_plans(exec_settings, slots, plans);
            let runner = Runner::new(clock, io, exec);
            let d = drive(runner, stop, |_| None, false);
            finish(cli, d, intake, None)?;
            Ok(Ended::Clean)
        }
        ClockKind::Sim => {
            let timeout = std::time::Duration::from_secs_f64(cli.lockstep_timeout);
            let mut clock = LockstepClock::open(&io.link, settings.period_ns, timeout, stop)
                .context("opening the lockstep")?;
            // The plant's first tick (it gets no command from us: the runner's first tick is
            // the next one).
            let first = match clock.join() {
                Ok(t) => t,
                Err(e) => {
                    // The plant counts us in once it heard us: tell it we are not staying (a
                    // period mismatch, a link failure), so it does not wait its timeout for us.
                    if !matches!(e, LockstepError::PlantSilent { .. }) {
                        clock.leave();
                    }
                    return Ok(Ended::Lockstep(e));
                }
            };
            tracing::info!(
                seq = first.seq,
                sim_ns = first.sim_ns,
                "joined the lockstep"
            );
            let exec = Executor::with_plans(exec_settings, slots, plans);
            let runner = Runner::new(clock, io, exec);
            let mut d = drive(runner, stop, LockstepClock::error, true);
            let failed = d
                .runner
                .clock
                .error()
                .filter(|e| *e != LockstepError::Interrupted);
            // The plant's hold command first, then (a clean exit) leave the lockstep.
            send_hold(&mut d);
            if failed.is_none() {
                d.runner.clock.leave();
            }
            let stats = d.runner.clock.stats();
            finish(cli, d, intake, Some(stats))?;
            Ok(failed.map_or(Ended::Clean, Ended::Lockstep))
        }
    }
}

/// What the counted loop produced.
struct Driven<C: Clock> {
    runner: Runner<C, LinkIo>,
    alloc: Allocations,
    elapsed: f64,
    held: bool,
}

/// Warm-up and the counted loop, until `stop()` or the clock's error (`failed`); with `gate`, the
/// learner gate is on from the first tick.
fn drive<C: Clock>(
    mut runner: Runner<C, LinkIo>,
    stop: impl Fn() -> bool,
    failed: impl Fn(&C) -> Option<LockstepError>,
    gate: bool,
) -> Driven<C> {
    let t0 = std::time::Instant::now();
    let done = |r: &Runner<C, LinkIo>| stop() || failed(&r.clock).is_some();
    // Warm-up, not counted: until the first plant state and one heartbeat later, so the plant's
    // state and command connections are set up (iceoryx2's first send or receive on a new
    // connection allocates; the learner's connections are the intake thread's).
    let warmup = runner.exec.settings().status_every_ticks + 1;
    let mut since_state = 0;
    // On from the first tick: a learner that asks during the warm-up must not find the request
    // taken on whatever tick it happened to arrive (the gate lets the first state in first).
    runner.set_learner_gate(gate);
    while since_state < warmup && !done(&runner) {
        runner.tick();
        if runner.exec.mode() != shared_types::ControllerMode::Starting {
            since_state += 1;
        }
    }
    let ((), counts) = counted(|| {
        while !done(&runner) {
            runner.tick();
        }
    });
    Driven {
        alloc: Allocations {
            tick_thread: counts.this_thread,
            all_threads: counts.all_threads,
        },
        elapsed: t0.elapsed().as_secs_f64(),
        runner,
        held: false,
    }
}

/// Leaves the plant in its own hold (once).
fn send_hold<C: Clock>(d: &mut Driven<C>) {
    if d.held {
        return;
    }
    d.held = true;
    let r = &mut d.runner;
    let mut hold = Command::ZERO;
    hold.mode = CommandMode::Hold as u32;
    hold.n_joints = r.exec.settings().n_joints as u32;
    hold.seq = r.exec.command().seq.wrapping_add(1);
    hold.token = r.exec.settings().token;
    let _ = r.io.send_command(&hold);
}

/// The hold command, the intake thread's last publishes, the log line and the summary.
fn finish<C: Clock>(
    cli: &Cli,
    mut d: Driven<C>,
    intake: controller_rt::io::IntakeThread,
    lockstep: Option<LockstepStats>,
) -> anyhow::Result<()> {
    send_hold(&mut d);
    let (runner, alloc) = (&d.runner, d.alloc);
    let c = *runner.exec.counters();
    // Publishes what the tick handed over last, then stops.
    let intake = intake.stop();
    let summary = summary_json(&RunReport {
        rate_hz: runner.exec.settings().rate_hz,
        duration_s: d.elapsed,
        timing: &runner.timing,
        counters: &c,
        policies_accepted: runner.exec.slots().accepted(),
        policies_rejected: runner.exec.slots().rejected(),
        plans_accepted: runner.exec.plans().map_or(0, |p| p.accepted()),
        plans_rejected: runner.exec.plans().map_or(0, |p| p.rejected()),
        link: &runner.link_errors,
        intake,
        alloc,
        clock: runner.exec.settings().clock,
        lockstep,
        plan_waits: runner.plan_waits(),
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
