//! The offline learner as an application: the learning loop over the process links, the run
//! directory, the episode dataset, checkpoints, reports, plots and the command line.
//!
//! The algorithms (dynamics fitting, trajectory optimisation, costs, the GPS iteration) are the
//! `learner-core` crate, on plain data; this crate is the shell around it: it reads the
//! configuration and the dataset, talks to controller-rt, times the core's stages and writes what
//! a run produces. The known-model baseline ([`baseline`]) is the one place that uses the
//! simulator's model of the plant.

pub mod baseline;
pub mod cli;
pub mod client;
pub mod clock;
pub mod compare;
pub mod config;
pub mod dataset;
pub mod gps;
pub mod json_io;
pub mod mbrl;
pub mod mpc;
pub mod mpc_model;
pub mod npz;
pub mod observer;
pub mod plot;
pub mod progress;
pub mod run;
pub mod run_info;
pub mod rundir;
