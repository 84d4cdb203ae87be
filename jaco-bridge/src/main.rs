//! `jaco-bridge`: the plant side of the actuator link for a real Kinova Jaco 2.
//!
//! - `check`: load the SDK, find the arm, print its identity, versions, angles and the measured
//!   torques beside the model's gravity torques. Never moves the arm.
//! - `serve`: the arm on the link (`<prefix>/state`, `<prefix>/robot`, `<prefix>/command`), with
//!   the bridge's safety rules; one JSON summary line on stdout at exit (and `--summary FILE`).
//! - `stop`: tells the running `serve` to leave torque mode and exit.
//!
//! Exit codes (`cli_common::exit`): 0 done (serve: the duration ended, SIGTERM, `stop`), 1 a
//! failure while running (a vendor error mid-run, the device gone), 2 bad input or a start-up
//! failure (library, symbol, vendor code at start-up, no arm, wrong model, bad profile), 130
//! SIGINT.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use cli_common::exit;
use jaco_bridge::config::BridgeConfig;
use jaco_bridge::safety::{Safety, SafetyLimits};
use jaco_bridge::serve::{BridgeCore, ClockMode, Engage, ServeSettings};
use jaco_bridge::stop::StopError;
use jaco_bridge::vendor::{DEFAULT_LIBRARY, Vendor};

#[derive(Parser, Debug)]
#[command(
    name = "jaco-bridge",
    version,
    about = "The plant side of the actuator link for a real Kinova Jaco 2 (Gen2), and the last line of safety",
    after_help = cli_common::EXIT_CODES_HELP
)]
struct Cli {
    #[command(flatten)]
    verbosity: cli_common::Verbosity,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Find the arm and print its identity, versions, joint angles (URDF radians) and measured
    /// torques beside the model's gravity torques. Never moves the arm.
    #[command(after_help = cli_common::EXIT_CODES_HELP)]
    Check(CheckArgs),
    /// Serve the arm on the iceoryx2 actuator link under the bridge's safety rules; one JSON
    /// summary line on exit.
    #[command(after_help = cli_common::SERVICE_EXIT_CODES_HELP)]
    Serve(ServeArgs),
    /// Tell the running `jaco-bridge serve` to leave torque mode and exit (waits until it has
    /// left torque mode and written its summary).
    #[command(after_help = cli_common::EXIT_CODES_HELP)]
    Stop(StopArgs),
}

#[derive(Args, Debug)]
struct SdkArgs {
    /// The Kinova SDK folder holding the command layer (default: $KINOVA_SDK_DIR).
    #[arg(long)]
    sdk: Option<PathBuf>,
    /// The command layer's file name in the SDK folder (default: the profile's [arm] library,
    /// else USBCommandLayerUbuntu.so).
    #[arg(long)]
    library: Option<String>,
    /// The serial number of the arm to use (default: the profile's, else the first arm found).
    #[arg(long)]
    serial: Option<String>,
}

#[derive(Args, Debug)]
struct CheckArgs {
    #[command(flatten)]
    sdk: SdkArgs,
    /// The bridge's profile (e.g. config/jaco2_real.toml); default: the model from the arm's
    /// DeviceType, no offsets, no sign changes.
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct ServeArgs {
    #[command(flatten)]
    sdk: SdkArgs,
    /// The bridge's profile (e.g. config/jaco2_real.toml): the arm, the safety limits, the
    /// firmware limits.
    #[arg(long)]
    config: PathBuf,
    /// The run's trust token (controller-rt's run.token): commands carrying another are refused.
    #[arg(long)]
    token: Option<u64>,
    /// Namespace of the iceoryx2 services (default: armlearn).
    #[arg(long, default_value = "armlearn")]
    prefix: String,
    /// Publish states, receive and check commands, log what would be sent, but never leave
    /// position mode.
    #[arg(long)]
    dry_run: bool,
    /// `wall`: real time at the arm's 100 Hz; `sim`: simulated time in lockstep with
    /// controller-rt (the stand-in library's stepped clock only).
    #[arg(long, value_enum, default_value_t = ClockArg::Wall)]
    clock: ClockArg,
    /// Lockstep: seconds of wall time after which a silent controller counts as gone (default 10).
    #[arg(long, allow_hyphen_values = true)]
    lockstep_timeout: Option<f64>,
    /// Wall time to run [s] (default: until SIGINT/SIGTERM or `jaco-bridge stop`).
    #[arg(long, allow_hyphen_values = true)]
    duration: Option<f64>,
    /// Also write the summary (the JSON line) to this file (atomically).
    #[arg(long)]
    summary: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct StopArgs {
    /// Namespace of the running bridge (default: armlearn).
    #[arg(long, default_value = "armlearn")]
    prefix: String,
    /// Seconds to wait for the bridge to exit.
    #[arg(long, default_value_t = 10.0)]
    timeout: f64,
}

/// `--clock`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ClockArg {
    /// Real time.
    Wall,
    /// Simulated time, in lockstep.
    Sim,
}

/// A failure with its exit code and one-line message.
struct Failure(u8, String);

impl Failure {
    fn bad_input(msg: impl Into<String>) -> Self {
        Self(exit::BAD_INPUT, msg.into())
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli_common::init_logging(cli.verbosity);
    let result = match cli.command {
        Cmd::Check(a) => check(&a),
        Cmd::Serve(a) => serve(&a),
        Cmd::Stop(a) => stop(&a),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(Failure(code, msg)) => {
            eprintln!("error: {msg}");
            ExitCode::from(code)
        }
    }
}

fn sdk_dir(a: &SdkArgs) -> Result<PathBuf, Failure> {
    a.sdk
        .clone()
        .or_else(|| std::env::var_os("KINOVA_SDK_DIR").filter(|v| !v.is_empty()).map(PathBuf::from))
        .ok_or_else(|| {
        Failure::bad_input(
            "no Kinova SDK folder: give --sdk DIR or set KINOVA_SDK_DIR (the folder holding USBCommandLayerUbuntu.so)",
        )
    })
}

fn library(a: &SdkArgs, cfg: Option<&BridgeConfig>) -> String {
    a.library
        .clone()
        .or_else(|| cfg.and_then(|c| c.arm.library.clone()))
        .unwrap_or_else(|| DEFAULT_LIBRARY.to_string())
}

fn load_config(path: &Path) -> Result<BridgeConfig, Failure> {
    BridgeConfig::load(path).map_err(|e| Failure::bad_input(e.to_string()))
}

fn check(a: &CheckArgs) -> Result<u8, Failure> {
    let cfg = a.config.as_deref().map(load_config).transpose()?;
    let sdk = sdk_dir(&a.sdk)?;
    let lib = library(&a.sdk, cfg.as_ref());
    let report = jaco_bridge::check::run(&sdk, &lib, cfg.as_ref(), a.sdk.serial.as_deref())
        .map_err(|e| Failure(e.exit_code(), e.to_string()))?;
    print!("{report}");
    Ok(exit::DONE)
}

/// The run's trust token from `--token`: required, and never 0 (the default of an unset field,
/// which a zero-initialised command carries: the stranger the token exists to refuse).
fn run_token(token: Option<u64>) -> Result<u64, Failure> {
    match token {
        None => Err(Failure::bad_input(
            "jaco-bridge serve needs the run's trust token: --token (controller-rt's run.token)",
        )),
        Some(0) => Err(Failure::bad_input(
            "--token: token 0 is refused: it is the default of an unset field, which a zero-initialised command carries; use controller-rt's non-zero run.token",
        )),
        Some(t) => Ok(t),
    }
}

fn serve(a: &ServeArgs) -> Result<u8, Failure> {
    let token = run_token(a.token)?;
    let cfg = load_config(&a.config)?;
    let file = a.config.display().to_string();
    let model = cfg
        .model()
        .map_err(|e| Failure::bad_input(format!("{file}: {e}")))?;
    let description = model
        .description()
        .map_err(|e| Failure::bad_input(format!("{file}: arm.model: {e}")))?;
    let chain = model
        .fixed_chain()
        .map_err(|e| Failure::bad_input(format!("{file}: arm.model: {e}")))?;
    let limits = SafetyLimits::new(&cfg.limits, chain)
        .map_err(|e| Failure::bad_input(format!("{file}: {e}")))?;
    let clock = match a.clock {
        ClockArg::Wall => ClockMode::Wall,
        ClockArg::Sim => ClockMode::Sim,
    };
    let settings = ServeSettings {
        prefix: a.prefix.clone(),
        dry_run: a.dry_run,
        clock,
        duration_s: a.duration,
        lockstep_timeout_s: a.lockstep_timeout.unwrap_or(10.0),
    };
    settings
        .validate()
        .map_err(|e| Failure(e.exit_code(), e.to_string()))?;
    let sdk = sdk_dir(&a.sdk)?;
    let lib = library(&a.sdk, Some(&cfg));
    let vendor = Vendor::load(&sdk, &lib).map_err(|e| Failure(e.exit_code(), e.to_string()))?;
    if clock == ClockMode::Sim {
        vendor
            .require_stepped_clock()
            .map_err(|e| Failure(e.exit_code(), e.to_string()))?;
    }
    let mut arm_cfg = cfg.arm.clone();
    if let Some(s) = &a.sdk.serial {
        arm_cfg.serial = Some(s.clone());
    }
    cli_common::install_signal_handlers();
    let mut arm = vendor
        .connect(&arm_cfg, cfg.joints())
        .map_err(|e| Failure(e.exit_code(), e.to_string()))?;
    let ps = arm.position_switch();
    let engage: Engage = Arc::new(move || ps.engage());
    arm.apply_firmware_limits(&cfg.firmware).map_err(|e| {
        Failure::bad_input(format!("{e} (setting the firmware's limits of {file})"))
    })?;
    let id = arm.identity().clone();
    tracing::info!(
        serial = %id.serial,
        model = %id.model,
        firmware = ?id.firmware,
        prefix = %settings.prefix,
        clock = settings.clock.as_str(),
        dry_run = settings.dry_run,
        "jaco-bridge serving"
    );
    let core = BridgeCore::new(
        arm,
        Safety::new(limits, token),
        a.dry_run,
        clock == ClockMode::Sim,
    );
    let mut core = jaco_bridge::serve::serve(core, &description, &settings, engage)
        .map_err(|e| Failure(e.exit_code(), e.to_string()))?;
    let mut summary = core.summary(&settings);
    if let Some(o) = summary.as_object_mut() {
        o.insert("serial".into(), id.serial.clone().into());
        o.insert("model".into(), id.model.clone().into());
    }
    let line = summary.to_string();
    println!("{line}");
    if let Some(path) = &a.summary
        && let Err(e) = jaco_bridge::serve::write_atomically(path, &format!("{line}\n"))
    {
        return Err(Failure(
            exit::FAILURE,
            format!("--summary {}: {e}", path.display()),
        ));
    }
    // The summary is out: a waiting `jaco-bridge stop` may return now.
    core.close();
    if let Some(f) = &core.counts().failure {
        eprintln!("error: {f}");
        return Ok(exit::FAILURE);
    }
    Ok(cli_common::service_exit_code())
}

fn stop(a: &StopArgs) -> Result<u8, Failure> {
    if !(a.timeout.is_finite() && a.timeout > 0.0 && a.timeout <= 3600.0) {
        return Err(Failure::bad_input(format!(
            "--timeout: {} (expected 0 < s <= 3600)",
            a.timeout
        )));
    }
    match jaco_bridge::stop::request_stop(&a.prefix, Duration::from_secs_f64(a.timeout)) {
        Ok(()) => {
            eprintln!(
                "jaco-bridge under prefix `{}` left torque mode and wrote its summary",
                a.prefix
            );
            Ok(exit::DONE)
        }
        Err(
            e @ StopError::Link {
                op: "use prefix", ..
            },
        ) => Err(Failure::bad_input(format!("--prefix: {e}"))),
        Err(e) => Err(Failure(exit::FAILURE, e.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_token_is_required_and_0_is_refused() {
        let Err(Failure(code, msg)) = run_token(None) else {
            panic!("no token accepted")
        };
        assert_eq!(code, exit::BAD_INPUT);
        assert!(msg.contains("--token"), "{msg}");
        let Err(Failure(code, msg)) = run_token(Some(0)) else {
            panic!("token 0 accepted")
        };
        assert_eq!(code, exit::BAD_INPUT);
        assert!(msg.contains("token 0 is refused"), "{msg}");
        assert!(matches!(run_token(Some(7)), Ok(7)));
    }
}
