//! The `learner` subcommands, as library functions so tests can call them in-process.

pub mod demo;
pub mod export;
pub mod fit;
pub mod report;
pub mod run;
pub mod solve;

/// Exit code for bad input (a missing key, a wrong shape, a non-finite value).
pub const EXIT_BAD_INPUT: i32 = 2;
