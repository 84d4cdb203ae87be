//! The offline learner: dynamics fitting, trajectory optimisation and the learning loop.
//!
//! Everything here is a library function on plain data; the binary (`learner`) and the process
//! links are thin shells around it.

pub mod baseline;
pub mod cli;
pub mod client;
pub mod clock;
pub mod config;
pub mod cost;
pub mod dataset;
pub mod dynamics;
pub mod gps;
pub mod json_io;
pub mod npz;
pub mod observer;
pub mod plot;
pub mod progress;
pub mod run;
pub mod rundir;
pub mod traj_opt;
