//! `DIR/run.json`: how a `learner demo` run was made — plant, clock, seed, iterations, the
//! lockstep's command delay and the CPU kernels — so that `learner replay` can make it again.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::rundir::{RunDirError, write_atomic};

/// The file's name in a run directory.
pub const FILE: &str = "run.json";

/// The format version this learner writes and reads.
pub const RUN_INFO_VERSION: u32 = 1;

/// How a run was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// [`RUN_INFO_VERSION`].
    pub format_version: u32,
    /// The demo scenario's plant (`jaco2`, `arm2d`, `pointmass`).
    pub plant: String,
    /// `sim` (lockstep, simulated time) or `wall` (real time).
    pub clock: String,
    /// The run's seed.
    pub seed: u64,
    /// Learning iterations asked for.
    pub iterations: usize,
    /// The plant's command delay \[plant periods\] (`sim-plant serve --command-delay`; `None`:
    /// the plant's default, with the wall clock).
    #[serde(alias = "command_delay_ticks")]
    pub command_delay_periods: Option<u32>,
    /// Whether `learner run --resume` continued this run (a replay runs straight through, so it
    /// cannot repeat a resumed run).
    #[serde(default)]
    pub resumed: bool,
    /// The time scale (`None` in lockstep).
    pub time_scale: Option<f64>,
    /// The CPU kernels the learner ran on ([`learner_core::cpu::Kernels::name`]).
    pub kernels: String,
    /// The learner's version.
    pub learner_version: String,
}

impl RunInfo {
    /// Writes `DIR/run.json` (atomically).
    pub fn write(&self, dir: &Path) -> Result<(), RunDirError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| RunDirError::Corrupt {
            path: dir.join(FILE),
            reason: e.to_string(),
        })?;
        write_atomic(&dir.join(FILE), (text + "\n").as_bytes())
    }

    /// Reads `DIR/run.json`; `Ok(None)` when the run has none (a `learner run`, or a run of
    /// before simulated time).
    pub fn read(dir: &Path) -> Result<Option<Self>, RunDirError> {
        let p = dir.join(FILE);
        let text = match std::fs::read_to_string(&p) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(RunDirError::Io { path: p, source: e });
            }
        };
        let info: Self = serde_json::from_str(&text).map_err(|e| RunDirError::Corrupt {
            path: p.clone(),
            reason: e.to_string(),
        })?;
        if info.format_version != RUN_INFO_VERSION {
            return Err(RunDirError::Version {
                path: p,
                found: u64::from(info.format_version),
                reads: u64::from(RUN_INFO_VERSION),
            });
        }
        Ok(Some(info))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_and_reads_back_and_refuses_another_version() {
        let d = tempfile::tempdir().unwrap();
        assert_eq!(RunInfo::read(d.path()).unwrap(), None);
        let info = RunInfo {
            format_version: RUN_INFO_VERSION,
            plant: "arm2d".into(),
            clock: "sim".into(),
            seed: 3,
            iterations: 2,
            command_delay_periods: Some(1),
            resumed: false,
            time_scale: None,
            kernels: "avx2".into(),
            learner_version: "0.1.0".into(),
        };
        info.write(d.path()).unwrap();
        assert_eq!(RunInfo::read(d.path()).unwrap(), Some(info.clone()));
        let text = std::fs::read_to_string(d.path().join(FILE)).unwrap();
        std::fs::write(
            d.path().join(FILE),
            text.replace("\"format_version\": 1", "\"format_version\": 9"),
        )
        .unwrap();
        let e = RunInfo::read(d.path()).unwrap_err().to_string();
        assert!(e.contains("format version 9"), "{e}");
    }
}
