//! Optional real-time setup of the tick thread: SCHED_FIFO, mlockall, CPU affinity, through the
//! one implementation in [`shared_types::rt_setup`] (the configuration already checked the
//! request against the machine, see [`crate::config`]).

use shared_types::rt_setup::{self, RtRequest};

/// The request `rt` makes.
pub fn request(rt: &RealtimeSettings) -> RtRequest {
    RtRequest {
        fifo_priority: rt.fifo_priority,
        mlockall: rt.mlockall,
        cpu_affinity: rt.cpu_affinity.clone(),
    }
}

/// Applies what `rt` asks for to the calling thread; returns one warning per step that the system
/// refused (the loop still runs, with normal scheduling).
pub fn apply(rt: &RealtimeSettings) -> Vec<String> {
    match rt_setup::apply(&request(rt)) {
        Ok(refused) => refused
            .iter()
            .map(|r| format!("realtime: {r}; the loop runs without it"))
            .collect(),
        Err(e) => vec![format!("realtime: {e}; nothing was set up")],
    }
}

/// The real-time setup the configuration asks for.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RealtimeSettings {
    /// SCHED_FIFO priority (1–99), if asked for.
    pub fifo_priority: Option<i32>,
    /// Lock all memory (`mlockall`).
    pub mlockall: bool,
    /// CPUs to pin the tick thread to (empty: no pinning).
    pub cpu_affinity: Vec<usize>,
}
