//! What every armlearn binary does the same way: its exit codes, `-q` / `-v`, its log, and how it
//! tells a user's interrupt from a supervisor's stop.
//!
//! - **Exit codes** ([`exit`]): 0 done, 1 failure, 2 bad input, 130 interrupted; each binary's
//!   `--help` ends with [`EXIT_CODES_HELP`] (or [`SERVICE_EXIT_CODES_HELP`]).
//! - **Log**: `tracing` on stderr at the level [`Verbosity`] sets (`RUST_LOG`, when set, wins);
//!   iceoryx2's own log goes through it too (its logger is replaced with `iceoryx2_log::set_logger`,
//!   target `iceoryx2`), so one filter and one format cover both.
//! - **Signals** ([`install_signal_handlers`]): SIGINT and SIGTERM both set the shutdown flag the
//!   process loops poll (`shared_types::link::shutdown_requested`); which one came is kept, so a
//!   service stopped by SIGTERM (the demo's and the tests' way to end it) exits 0, and one stopped
//!   by Ctrl-C exits 130.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicPtr, Ordering};

use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::MakeWriter;

/// The exit codes, the same for every binary.
pub mod exit {
    /// The work is done (a service: also when stopped by SIGTERM).
    pub const DONE: u8 = 0;
    /// Something failed (a link, a file that could not be written, a run that went wrong).
    pub const FAILURE: u8 = 1;
    /// Bad input: a flag, a configuration or input file, named in the message.
    pub const BAD_INPUT: u8 = 2;
    /// Interrupted by SIGINT (Ctrl-C) before the work was done (128 + SIGINT, as shells report).
    pub const INTERRUPTED: u8 = 130;
}

/// The exit-code table for `--help` (`#[command(after_help = ...)]`) of a program that ends by
/// itself (a run, a command).
pub const EXIT_CODES_HELP: &str = "Exit codes:
  0    done
  1    failure
  2    bad input (a flag, a configuration or input file; the message names it)
  130  interrupted (SIGINT / Ctrl-C, or a stop signal before the work was done)

-q shows only warnings and errors, -v adds debug and -vv trace detail; RUST_LOG (e.g.
RUST_LOG=debug,iceoryx2=info) overrides both. iceoryx2's own log is part of it (target iceoryx2).";

/// The exit-code table for `--help` of a service that runs until it is stopped.
pub const SERVICE_EXIT_CODES_HELP: &str = "Exit codes:
  0    done (the duration ended, or stopped by SIGTERM)
  1    failure
  2    bad input (a flag, a configuration or input file; the message names it)
  130  interrupted (SIGINT / Ctrl-C)

-q shows only warnings and errors, -v adds debug and -vv trace detail; RUST_LOG (e.g.
RUST_LOG=debug,iceoryx2=info) overrides both. iceoryx2's own log is part of it (target iceoryx2).";

/// `-q` / `-v`: the log level, as flags every binary takes (`#[command(flatten)]`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::Args)]
pub struct Verbosity {
    /// Log only warnings and errors.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    pub quiet: bool,
    /// Log more: -v debug, -vv trace.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
}

impl Verbosity {
    /// The level these flags ask for: warn (`-q`), info (neither), debug (`-v`), trace (`-vv`).
    pub fn level(&self) -> tracing::Level {
        match (self.quiet, self.verbose) {
            (true, _) => tracing::Level::WARN,
            (false, 0) => tracing::Level::INFO,
            (false, 1) => tracing::Level::DEBUG,
            (false, _) => tracing::Level::TRACE,
        }
    }

    /// iceoryx2's own threshold: one step quieter than ours at the default level (its info
    /// messages are about its internals), the same otherwise.
    fn iceoryx2_level(&self) -> iceoryx2_log::LogLevel {
        use iceoryx2_log::LogLevel;
        match self.level() {
            tracing::Level::TRACE => LogLevel::Trace,
            tracing::Level::DEBUG => LogLevel::Debug,
            tracing::Level::INFO | tracing::Level::WARN => LogLevel::Warn,
            tracing::Level::ERROR => LogLevel::Error,
        }
    }

    /// The filter: `RUST_LOG` when set, else the flags' level (iceoryx2 one step quieter at the
    /// default level).
    pub fn filter(&self) -> EnvFilter {
        if let Ok(f) = EnvFilter::try_from_default_env() {
            return f;
        }
        let level = self.level();
        let iox = match self.iceoryx2_level() {
            iceoryx2_log::LogLevel::Warn => "warn".to_string(),
            _ => level.to_string().to_lowercase(),
        };
        EnvFilter::new(format!(
            "{},iceoryx2={iox}",
            level.to_string().to_lowercase()
        ))
    }
}

/// iceoryx2's log, as `tracing` events of target `iceoryx2` (`origin` names the iceoryx2 object).
struct IceoryxToTracing;

impl iceoryx2_log::Log for IceoryxToTracing {
    fn log(
        &self,
        level: iceoryx2_log::LogLevel,
        origin: core::fmt::Arguments,
        message: core::fmt::Arguments,
    ) {
        use iceoryx2_log::LogLevel;
        match level {
            LogLevel::Trace => tracing::trace!(target: "iceoryx2", origin = %origin, "{message}"),
            LogLevel::Debug => tracing::debug!(target: "iceoryx2", origin = %origin, "{message}"),
            LogLevel::Info => tracing::info!(target: "iceoryx2", origin = %origin, "{message}"),
            LogLevel::Warn => tracing::warn!(target: "iceoryx2", origin = %origin, "{message}"),
            LogLevel::Error | LogLevel::Fatal => {
                tracing::error!(target: "iceoryx2", origin = %origin, "{message}")
            }
        }
    }
}

static ICEORYX_TO_TRACING: IceoryxToTracing = IceoryxToTracing;

/// Logs to stderr at `v`'s level (see [`init_logging_to`]).
pub fn init_logging(v: Verbosity) {
    init_logging_to(v, std::io::stderr);
}

/// Logs through `writer` at `v`'s level (or `RUST_LOG`'s), in colour when stderr is a terminal,
/// and routes iceoryx2's log into the same subscriber. Call it first thing in `main`, before any
/// iceoryx2 node exists (iceoryx2 takes its logger once, at its first message). A second call
/// (tests that run several commands in one process) changes nothing.
pub fn init_logging_to<W>(v: Verbosity, writer: W)
where
    W: for<'a> MakeWriter<'a> + Send + Sync + 'static,
{
    let rust_log = std::env::var_os("RUST_LOG").is_some();
    // With RUST_LOG the filter decides, so iceoryx2 hands over everything.
    iceoryx2_log::set_log_level(if rust_log {
        iceoryx2_log::LogLevel::Trace
    } else {
        v.iceoryx2_level()
    });
    let _ = iceoryx2_log::set_logger(&ICEORYX_TO_TRACING);
    let _ = tracing_subscriber::fmt()
        .with_env_filter(v.filter())
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(writer)
        .try_init();
}

static LAST_SIGNAL: AtomicI32 = AtomicI32::new(0);
static SHUTDOWN_FLAG: AtomicPtr<AtomicBool> = AtomicPtr::new(std::ptr::null_mut());

extern "C" fn on_signal(sig: i32) {
    // Only atomic stores: async-signal-safe.
    LAST_SIGNAL.store(sig, Ordering::SeqCst);
    let flag = SHUTDOWN_FLAG.load(Ordering::SeqCst);
    if !flag.is_null() {
        // SAFETY: the pointer is the `&'static AtomicBool` of `install_shutdown_handler`.
        unsafe { (*flag).store(true, Ordering::SeqCst) };
    }
}

/// Installs the SIGINT and SIGTERM handlers: both request the shutdown that the process loops
/// poll (`shared_types::link::shutdown_requested`), and the signal is kept for
/// [`interrupted`] / [`stop_signal`]. Use it instead of `install_shutdown_handler`.
pub fn install_signal_handlers() {
    let flag = shared_types::link::install_shutdown_handler();
    SHUTDOWN_FLAG.store(std::ptr::from_ref(flag).cast_mut(), Ordering::SeqCst);
    let handler = on_signal as extern "C" fn(i32) as libc::sighandler_t;
    // SAFETY: the handler only stores to atomics, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

/// The stop signal received since [`install_signal_handlers`] (the last one), if any.
pub fn stop_signal() -> Option<i32> {
    match LAST_SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// Whether SIGINT (Ctrl-C) stopped the process.
pub fn interrupted() -> bool {
    stop_signal() == Some(libc::SIGINT)
}

/// The exit code of a service that ran until stopped: [`exit::INTERRUPTED`] after SIGINT,
/// [`exit::DONE`] otherwise (the duration ended, or SIGTERM).
pub fn service_exit_code() -> u8 {
    if interrupted() {
        exit::INTERRUPTED
    } else {
        exit::DONE
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        v: Verbosity,
    }

    #[test]
    fn the_flags_set_the_level() {
        let level = |args: &[&str]| {
            Cli::try_parse_from(std::iter::once("x").chain(args.iter().copied()))
                .unwrap()
                .v
                .level()
        };
        assert_eq!(level(&[]), tracing::Level::INFO);
        assert_eq!(level(&["-q"]), tracing::Level::WARN);
        assert_eq!(level(&["-v"]), tracing::Level::DEBUG);
        assert_eq!(level(&["-vv"]), tracing::Level::TRACE);
        assert!(
            Cli::try_parse_from(["x", "-q", "-v"]).is_err(),
            "-q and -v conflict"
        );
    }

    #[test]
    fn the_default_filter_quiets_iceoryx2_by_one_step() {
        if std::env::var_os("RUST_LOG").is_some() {
            return;
        }
        let f = Verbosity::default().filter().to_string();
        assert!(f.contains("iceoryx2=warn") && f.contains("info"), "{f}");
        let v = Verbosity {
            quiet: false,
            verbose: 1,
        };
        assert!(v.filter().to_string().contains("iceoryx2=debug"));
    }
}
