//! The `learner` subcommands, as library functions so tests can call them in-process.

pub mod demo;
pub mod export;
pub mod fit;
pub mod report;
pub mod run;
pub mod solve;

/// Exit code for bad input (a missing key, a wrong shape, a non-finite value, a bad flag).
pub const EXIT_BAD_INPUT: i32 = 2;

/// A flag whose value cannot be used (out of range, or naming something that is not there):
/// exits with [`EXIT_BAD_INPUT`], like clap's own usage errors.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);
