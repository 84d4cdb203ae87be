//! The `learner` subcommands, as library functions so tests can call them in-process.
//!
//! Exit codes (the binary maps these errors): 0 done, 1 failure, 2 bad input ([`UsageError`], a
//! bad configuration or input file), 130 interrupted ([`Interrupted`]); see `cli_common::exit`.

pub mod compare;
pub mod demo;
pub mod export;
pub mod fit;
pub mod mpc;
pub mod replay;
pub mod report;
pub mod run;
pub mod solve;

/// A flag whose value cannot be used (out of range, or naming something that is not there):
/// exits 2 (`cli_common::exit::BAD_INPUT`), like clap's own usage errors.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// A run stopped by SIGINT or SIGTERM before it was done: exits 130
/// (`cli_common::exit::INTERRUPTED`). The message says how to go on.
#[derive(Debug, thiserror::Error)]
#[error("interrupted: {0}")]
pub struct Interrupted(pub String);
