//! `sim-plant`: simulated arms that stand in for the hardware.
//!
//! `sim-plant inspect` prints the kinematics and dynamics of a plant at one state as JSON;
//! `sim-plant serve` runs the plant on the iceoryx2 actuator link and prints a one-line JSON
//! summary on exit (see `sim_plant::serve`). Exit codes (`cli_common::exit`): 0 done (serve: the
//! duration ended, or SIGTERM), 1 failure, 2 bad input, 130 interrupted (SIGINT).

use std::process::ExitCode;

use anyhow::Context;
use clap::builder::{PossibleValue, TypedValueParser};
use clap::{Args, Parser, Subcommand};
use cli_common::exit;
use sim_plant::{ActuatorMode, AnyPlant, Plant, SimError};

#[derive(Parser, Debug)]
#[command(
    name = "sim-plant",
    version,
    about = "Simulated arms that stand in for the hardware",
    after_help = cli_common::EXIT_CODES_HELP
)]
struct Cli {
    #[command(flatten)]
    verbosity: cli_common::Verbosity,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print end-effector position, gravity torque, mass matrix and forward dynamics as JSON.
    #[command(after_help = cli_common::EXIT_CODES_HELP)]
    Inspect(InspectArgs),
    /// Serve the plant on the iceoryx2 actuator link; one JSON summary line on exit.
    #[command(after_help = cli_common::SERVICE_EXIT_CODES_HELP)]
    Serve(ServeArgs),
}

/// The built-in plants, with what they are.
const NAMED_PLANTS: [(&str, &str); 4] = [
    ("arm2d", "the published Box2D two-link arm (motor speeds)"),
    ("pointmass", "the published Box2D point mass (velocity set)"),
    ("jaco2", "the Kinova Jaco 2, 6 joints (j2n6s300)"),
    ("jaco2_7dof", "the Kinova Jaco 2, 7 joints (j2s7s300)"),
];

/// `--plant`: a built-in plant's name or a URDF file (a serial chain); help lists both.
#[derive(Debug, Clone, Copy)]
struct PlantParser;

impl TypedValueParser for PlantParser {
    type Value = String;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<String, clap::Error> {
        let s = clap::builder::StringValueParser::new().parse_ref(cmd, arg, value)?;
        if NAMED_PLANTS.iter().any(|(n, _)| *n == s) || s.to_ascii_lowercase().ends_with(".urdf") {
            return Ok(s);
        }
        let mut err = clap::Error::new(clap::error::ErrorKind::InvalidValue).with_cmd(cmd);
        use clap::error::{ContextKind, ContextValue};
        if let Some(a) = arg {
            err.insert(ContextKind::InvalidArg, ContextValue::String(a.to_string()));
        }
        err.insert(ContextKind::InvalidValue, ContextValue::String(s));
        let mut valid: Vec<String> = NAMED_PLANTS.iter().map(|(n, _)| n.to_string()).collect();
        valid.push("FILE.urdf".into());
        err.insert(ContextKind::ValidValue, ContextValue::Strings(valid));
        Err(err)
    }

    fn possible_values(&self) -> Option<Box<dyn Iterator<Item = PossibleValue> + '_>> {
        Some(Box::new(
            NAMED_PLANTS
                .iter()
                .map(|(n, h)| PossibleValue::new(*n).help(*h))
                .chain(std::iter::once(
                    PossibleValue::new("FILE.urdf").help("a URDF file of a serial chain"),
                )),
        ))
    }
}

/// `--mode`: how the plant reads its command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
#[value(rename_all = "snake_case")]
enum ModeArg {
    /// Joint torques [N·m] (forces [N] on prismatic joints).
    Torque,
    /// The real Jaco 2's torque mode: the base adds its gravity compensation.
    GravityCompensatedTorque,
    /// Joint motor target speeds [rad/s] (the Box2D arm).
    MotorSpeed,
    /// Body linear velocity [m/s] (the Box2D point mass).
    VelocitySet,
}

impl ModeArg {
    fn mode(self) -> ActuatorMode {
        match self {
            Self::Torque => ActuatorMode::Torque,
            Self::GravityCompensatedTorque => ActuatorMode::GravityCompensatedTorque,
            Self::MotorSpeed => ActuatorMode::MotorSpeed,
            Self::VelocitySet => ActuatorMode::VelocitySet,
        }
    }
}

#[derive(Args, Debug)]
struct InspectArgs {
    /// The plant: a built-in one or a URDF file.
    #[arg(long, value_parser = PlantParser)]
    plant: String,
    /// Frame whose position is reported as ee_pos (default: the plant's end effector).
    #[arg(long)]
    frame: Option<String>,
    /// Joint positions, comma-separated [rad or m].
    #[arg(long, value_parser = parse_list, allow_hyphen_values = true)]
    q: List,
    /// Joint velocities, comma-separated [rad/s or m/s] (default: zeros).
    #[arg(long, value_parser = parse_list, allow_hyphen_values = true)]
    qd: Option<List>,
    /// Applied joint torques, comma-separated [N·m or N] (default: zeros).
    #[arg(long, value_parser = parse_list, allow_hyphen_values = true)]
    tau: Option<List>,
}

#[derive(Args, Debug)]
struct ServeArgs {
    /// The plant: a built-in one or a URDF file.
    #[arg(long, value_parser = PlantParser)]
    plant: String,
    /// Configuration (TOML): a `[plant]` table (sim_plant::PlantConfig) and a `[serve]` table
    /// (token, watchdog_ms, time_scale, command_delay); flags override it.
    #[arg(long)]
    config: Option<String>,
    /// Namespace of the iceoryx2 services (default: armlearn).
    #[arg(long)]
    prefix: Option<String>,
    /// The run's trust token (controller-rt's `run.token`; or `[serve] token` in --config):
    /// commands carrying another token are refused. Required.
    #[arg(long)]
    token: Option<u64>,
    /// Link rate \[Hz\] (default: the plant's; 100 Hz for the Jaco 2).
    #[arg(long, allow_hyphen_values = true)]
    rate: Option<f64>,
    /// Wall time to run \[s\] (default: until SIGINT/SIGTERM).
    #[arg(long, allow_hyphen_values = true)]
    duration: Option<f64>,
    /// Seed of the sensor noise.
    #[arg(long)]
    seed: Option<u64>,
    /// Actuator mode (default: the plant's own).
    #[arg(long, value_enum)]
    mode: Option<ModeArg>,
    /// Command watchdog timeout \[ms\] of wall time (default: 250, the Jaco 2's).
    #[arg(long, allow_hyphen_values = true)]
    watchdog_ms: Option<f64>,
    /// Simulated seconds per wall second (default: 1, real time).
    #[arg(long, allow_hyphen_values = true)]
    time_scale: Option<f64>,
    /// Run under SCHED_FIFO at this priority (1-99), memory locked (default: normal scheduling).
    #[arg(long, allow_hyphen_values = true)]
    rt_priority: Option<i32>,
    /// `wall`: real time (times --time-scale); `sim`: simulated time, in lockstep with
    /// controller-rt (`controller-rt --clock sim`), as fast as the CPU allows.
    #[arg(long, value_enum, default_value_t = ClockArg::Wall)]
    clock: ClockArg,
    /// Lockstep tick rate [Hz]: the executor's rate (default: the plant's own rate; the plant's
    /// period must be a whole number of ticks, e.g. 100 for the 20 Hz Box2D worlds under a 100 Hz
    /// controller).
    #[arg(long, allow_hyphen_values = true)]
    tick_hz: Option<f64>,
    /// Plant periods a command waits before the plant applies it: 1 is the real arm's one-cycle
    /// delay (default for the Jaco 2 and URDF chains), 0 applies it over the next period (default
    /// for the Box2D worlds, stepped with their state's action as in the published code).
    #[arg(long)]
    command_delay: Option<u32>,
    /// Lockstep: seconds of wall time after which a silent controller counts as gone (default 10).
    #[arg(long, allow_hyphen_values = true)]
    lockstep_timeout: Option<f64>,
}

/// `--clock`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ClockArg {
    /// Real time (times --time-scale).
    Wall,
    /// Simulated time, in lockstep.
    Sim,
}

/// The `--config` file of `serve`.
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ServeFile {
    #[serde(default)]
    plant: Option<sim_plant::PlantConfig>,
    #[serde(default)]
    serve: ServeTable,
}

/// The `[serve]` table.
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ServeTable {
    /// The run's trust token (controller-rt's `run.token`).
    token: Option<u64>,
    /// Command watchdog timeout [ms].
    watchdog_ms: Option<f64>,
    /// Simulated seconds per wall second.
    time_scale: Option<f64>,
    /// Plant periods a command waits before it is applied.
    command_delay: Option<u32>,
}

/// A comma-separated list of numbers on the command line.
#[derive(Debug, Clone)]
struct List(Vec<f64>);

/// Parses "1,2,3" into finite floats (clap names the flag in its error message).
fn parse_list(s: &str) -> Result<List, String> {
    s.split(',')
        .map(|t| {
            let t = t.trim();
            let v: f64 = t
                .parse()
                .map_err(|_| format!("{t:?} is not a number (expected comma-separated numbers)"))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(format!("{t:?} is not finite"))
            }
        })
        .collect::<Result<Vec<f64>, String>>()
        .map(List)
}

/// A usage error: reported with exit code 2, like clap's own.
struct Usage(String);

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli_common::init_logging(cli.verbosity);
    match cli.command {
        Command::Inspect(args) => match inspect(&args) {
            Ok(Ok(json)) => {
                println!("{json}");
                ExitCode::SUCCESS
            }
            Ok(Err(Usage(msg))) => {
                eprintln!("error: {msg}");
                ExitCode::from(exit::BAD_INPUT)
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(exit::FAILURE)
            }
        },
        Command::Serve(args) => match serve(&args) {
            Ok(Ok(summary)) => {
                println!("{summary}");
                ExitCode::from(cli_common::service_exit_code())
            }
            Ok(Err(Usage(msg))) => {
                eprintln!("error: {msg}");
                ExitCode::from(exit::BAD_INPUT)
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(exit::FAILURE)
            }
        },
    }
}

/// Maps a settings error to the flag (or file field) that caused it.
fn settings_usage(e: &SimError, file: Option<&str>) -> Usage {
    let flag = match e {
        SimError::InvalidSettings { field, .. } => match *field {
            "rate_hz" => "--rate",
            "mode" => "--mode",
            "watchdog_ms" => "--watchdog-ms",
            "time_scale" => "--time-scale",
            "duration" => "--duration",
            "prefix" => "--prefix",
            "rt_priority" => "--rt-priority",
            "tick_hz" => "--tick-hz",
            "command_delay" => "--command-delay",
            "lockstep_timeout" => "--lockstep-timeout",
            _ => "--plant",
        },
        SimError::UnsupportedMode { .. } => "--mode",
        _ => "--plant",
    };
    match file {
        Some(f) => Usage(format!("{flag} (or {f}): {e}")),
        None => Usage(format!("{flag}: {e}")),
    }
}

fn serve(args: &ServeArgs) -> anyhow::Result<Result<String, Usage>> {
    let file = match &args.config {
        Some(path) => {
            let text = match std::fs::read_to_string(path) {
                Ok(t) => t,
                Err(e) => return Ok(Err(Usage(format!("--config {path}: {e}")))),
            };
            match toml::from_str::<ServeFile>(&text) {
                Ok(f) => f,
                Err(e) => return Ok(Err(Usage(format!("--config {path}: {e}")))),
            }
        }
        None => ServeFile::default(),
    };
    let mut config = file.plant.unwrap_or_default();
    config.plant = args.plant.clone();
    if let Some(r) = args.rate {
        config.rate_hz = Some(r);
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    if let Some(m) = args.mode {
        config.mode = Some(m.mode().as_str().to_string());
    }
    let mut settings = sim_plant::ServeSettings::default();
    if let Some(p) = &args.prefix {
        settings.prefix = p.clone();
    }
    if let Some(w) = args.watchdog_ms.or(file.serve.watchdog_ms) {
        settings.watchdog_ms = w;
    }
    if let Some(t) = args.time_scale.or(file.serve.time_scale) {
        settings.time_scale = t;
    }
    settings.duration_s = args.duration;
    settings.rt_priority = args.rt_priority;
    settings.clock = match args.clock {
        ClockArg::Wall => sim_plant::ClockMode::Wall,
        ClockArg::Sim => sim_plant::ClockMode::Sim,
    };
    settings.tick_hz = args.tick_hz;
    // The real arm's one-cycle delay for arms; none for the Box2D worlds (discrete-time plants
    // stepped with the action of their state, as the published code steps them).
    let box2d = matches!(args.plant.as_str(), "arm2d" | "pointmass");
    settings.command_delay_periods = args
        .command_delay
        .or(file.serve.command_delay)
        .unwrap_or(u32::from(!box2d));
    if let Some(t) = args.lockstep_timeout {
        settings.lockstep_timeout_s = t;
    }
    let cfg_name = args.config.as_deref();
    if let Err(e) = settings.validate() {
        return Ok(Err(settings_usage(&e, cfg_name)));
    }
    let runner = match sim_plant::PlantRunner::new(&config) {
        Ok(r) => r,
        Err(e) => return Ok(Err(settings_usage(&e, cfg_name))),
    };
    // Checked last, so a bad flag is named first.
    match args.token.or(file.serve.token) {
        Some(0) => {
            return Ok(Err(Usage(
                "sim-plant serve: token 0 is refused (--token or [serve] token): it is the default of an unset field, which a zero-initialised command carries; use controller-rt's non-zero run.token"
                    .into(),
            )));
        }
        Some(t) => settings.token = t,
        None => {
            return Ok(Err(Usage(
                "sim-plant serve needs the run's trust token: --token (controller-rt's run.token)"
                    .into(),
            )));
        }
    }
    let plant_name = runner.simulator().plant().name().to_string();
    let mode = runner.simulator().plant().mode().as_str();
    let rate_hz = 1.0 / runner.period();
    let core = match sim_plant::ServeCore::new(runner, settings.watchdog_ms, settings.token) {
        Ok(c) => c,
        Err(e) => return Ok(Err(settings_usage(&e, cfg_name))),
    };
    cli_common::install_signal_handlers();
    tracing::info!(
        plant = %plant_name,
        mode,
        rate_hz,
        prefix = %settings.prefix,
        clock = settings.clock.as_str(),
        time_scale = settings.time_scale,
        command_delay_periods = settings.command_delay_periods,
        "sim-plant serving"
    );
    let report = match sim_plant::serve(core, &settings) {
        Ok(r) => r,
        Err(e @ SimError::InvalidSettings { .. }) => return Ok(Err(settings_usage(&e, cfg_name))),
        Err(e) => return Err(e).context("serve"),
    };
    Ok(Ok(report.to_json(&plant_name, mode, rate_hz, &settings)))
}

fn check_len(flag: &str, plant: &AnyPlant, v: &[f64]) -> Result<(), Usage> {
    let n = plant.nq();
    if v.len() == n {
        Ok(())
    } else {
        Err(Usage(format!(
            "{flag}: expected {n} comma-separated values for plant {} (joints: {}), got {}",
            plant.name(),
            plant
                .chain()
                .joints
                .iter()
                .map(|j| j.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            v.len()
        )))
    }
}

fn inspect(args: &InspectArgs) -> anyhow::Result<Result<String, Usage>> {
    // Torque mode everywhere: inspect reports rigid-body quantities, not a servo's response.
    let plant = match AnyPlant::from_name(&args.plant, Some(ActuatorMode::Torque)) {
        Ok(p) => p,
        Err(e) => return Ok(Err(Usage(format!("--plant {}: {e}", args.plant)))),
    };
    let n = plant.nq();
    let zeros = vec![0.0; n];
    let q = args.q.0.clone();
    let qd = args.qd.clone().map_or_else(|| zeros.clone(), |l| l.0);
    let tau = args.tau.clone().map_or_else(|| zeros.clone(), |l| l.0);
    for (flag, v) in [("--q", &q), ("--qd", &qd), ("--tau", &tau)] {
        if let Err(u) = check_len(flag, &plant, v) {
            return Ok(Err(u));
        }
    }
    let mut data = plant.create_data();
    let ee = match plant.frame_position(&mut data, args.frame.as_deref(), &q) {
        Ok(p) => p,
        Err(e @ SimError::UnknownFrame { .. }) => return Ok(Err(Usage(format!("--frame: {e}")))),
        Err(e) => return Err(e).context("forward kinematics"),
    };
    let mut gravity = vec![0.0; n];
    plant
        .gravity(&mut data, &q, &mut gravity)
        .context("gravity torque")?;
    let mut m = vec![0.0; n * n];
    plant
        .mass_matrix(&mut data, &q, &mut m)
        .context("mass matrix")?;
    let mut qdd = vec![0.0; n];
    plant
        .forward_dynamics(&mut data, &q, &qd, &tau, &mut qdd)
        .context("forward dynamics")?;
    let rows: Vec<&[f64]> = m.chunks(n).collect();
    let json = serde_json::json!({
        "ee_pos": ee,
        "gravity": gravity,
        "mass_matrix": rows,
        "qdd": qdd,
    });
    Ok(Ok(json.to_string()))
}
