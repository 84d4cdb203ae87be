//! What a learning run tells whoever watches it (a progress bar, a log, a test), apart from how
//! it computes.
//!
//! The run loop calls these hooks at its stage boundaries; every hook has an empty default, so an
//! observer implements only what it shows. [`NoObserver`] ignores everything.

use crate::rundir::IterationMetrics;

/// Hooks a run calls as it goes; all default to doing nothing.
pub trait RunObserver {
    /// The run starts at iteration `first` (non-zero after a resume) of `total` iterations, with
    /// `conditions` conditions each.
    fn run_started(&mut self, _first: usize, _total: usize, _conditions: usize) {}
    /// One condition of one iteration is done: its episodes collected, its update computed.
    fn iteration_done(&mut self, _metrics: &IterationMetrics, _total: usize) {}
    /// The noise-free evaluation episodes after the last iteration start.
    fn evaluation_started(&mut self) {}
    /// The known-model baseline (box-DDP on the simulator's model; it can take tens of seconds)
    /// starts, for `conditions` conditions.
    fn baseline_started(&mut self, _conditions: usize) {}
    /// The known-model baseline is done (or was skipped).
    fn baseline_done(&mut self) {}
    /// The run is over and its summary written.
    fn run_finished(&mut self) {}
}

/// An observer that shows nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoObserver;

impl RunObserver for NoObserver {}
