//! `DIR/run.json`: how a `learner demo` run was made — plant, clock, seed, iterations, the
//! lockstep's command delay and the CPU kernels — so that `learner replay` can make it again.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::rundir::{RunDirError, write_atomic};

/// The file's name in a run directory.
pub const FILE: &str = "run.json";

/// The format version of `run.json` this learner writes, and the only one it reads (a file
/// without `format_version` counts as version 0). Bump it when a field changes meaning or is
/// added without a default.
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
    /// The algorithm (`learner demo --algorithm`; absent in runs of before 2026-12-25: `gps`).
    #[serde(default = "gps")]
    pub algorithm: String,
    /// The evaluation's disturbance (`learner demo --disturbance`; absent: `none`).
    #[serde(default = "none")]
    pub disturbance: String,
    /// The model MPC planned on (`learner demo --mpc-model`; absent: `learned`).
    #[serde(default = "learned")]
    pub mpc_model: String,
    /// The known-model baseline was skipped (`learner demo --no-baseline`; absent: `false`).
    #[serde(default)]
    pub no_baseline: bool,
}

fn gps() -> String {
    "gps".into()
}
fn none() -> String {
    "none".into()
}

fn learned() -> String {
    "learned".into()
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
        // The version first, alone: a file of another version may not have this one's fields.
        #[derive(Deserialize)]
        struct Version {
            format_version: Option<u32>,
        }
        let corrupt = |e: serde_json::Error| RunDirError::Corrupt {
            path: p.clone(),
            reason: e.to_string(),
        };
        let found = serde_json::from_str::<Version>(&text)
            .map_err(corrupt)?
            .format_version
            .unwrap_or(0);
        if found != RUN_INFO_VERSION {
            return Err(RunDirError::Version {
                path: p,
                found: u64::from(found),
                reads: u64::from(RUN_INFO_VERSION),
            });
        }
        let info: Self = serde_json::from_str(&text).map_err(corrupt)?;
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
            algorithm: "gps".into(),
            disturbance: "none".into(),
            mpc_model: "true".into(),
            no_baseline: true,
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

    /// Older (no `format_version`: 0), newer (and with fields this version lacks): refused with
    /// a version error naming the file and both versions, not a "missing field".
    #[test]
    fn an_older_or_newer_run_json_is_refused_naming_both_versions() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join(FILE);
        for (text, found) in [
            (r#"{"plant": "arm2d", "clock": "sim", "seed": 3}"#, 0),
            (
                r#"{"format_version": 2, "plant": "arm2d", "scenario": {"x": 1}}"#,
                2,
            ),
        ] {
            std::fs::write(&p, text).unwrap();
            let e = RunInfo::read(d.path()).unwrap_err();
            assert!(
                matches!(e, RunDirError::Version { found: f, reads: 1, .. } if f == found),
                "{e}"
            );
            let e = e.to_string();
            assert!(
                e.contains(&format!(
                    "{}: format version {found}, this learner reads version 1",
                    p.display()
                )),
                "{e}"
            );
            assert_eq!(std::fs::read_to_string(&p).unwrap(), text);
        }
    }
}
