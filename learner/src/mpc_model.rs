//! The model file the MPC process plans on: `<run_dir>/models/policy-<policy_id>.model`.
//!
//! One file per policy the learner sends for `planned` episodes, written before the request
//! ([`write_model`], atomically: a reader sees the old file or the new one, never a part), read
//! by `learner mpc` when a step of that policy's episode arrives ([`read_model`]).
//!
//! # Format (version [`MODEL_FORMAT_VERSION`])
//!
//! A header line, then the body:
//!
//! ```text
//! {"format":"armlearn-mpc-model","version":2,"bytes":<body length>,"crc32":<CRC-32 of the body>}\n
//! <body: MpcModelFile as JSON>
//! ```
//!
//! JSON so that a researcher can open it (the numbers parse back to the same `f64`s:
//! serde_json's `float_roundtrip`); the header's length and CRC-32 refuse a torn or altered
//! file, and its version a file of another format, each with an error naming the file.

use std::path::{Path, PathBuf};

use learner_core::mpc::{BaseStep, LearnedModelData};
use learner_core::traj_opt::lg_update::LinearGaussianController;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::rundir::{RunDirError, write_atomic};

/// The format version this learner writes and reads.
pub const MODEL_FORMAT_VERSION: u64 = 2;

/// The header's format name.
const FORMAT_NAME: &str = "armlearn-mpc-model";

/// What the MPC process needs to plan an episode of one policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MpcModelFile {
    /// The policy (the episode's `policy_id`) this model was fitted for.
    pub policy_id: u64,
    /// The policy's condition.
    pub condition: u32,
    /// The learned dynamics.
    pub model: LearnedModelData,
    /// The base policy's nominal states `x̄_t`, `t < T` (each `dX`): the warm start.
    pub nominal_x: Vec<Vec<f64>>,
    /// The base policy's nominal actions `ū_t`, `t < T` (each `dU`): the warm start.
    pub nominal_u: Vec<Vec<f64>>,
    /// The base policy's noise factors `L_t`, `t < T` (each `dU×dU`, lower-triangular,
    /// column-major): the plans' exploration noise.
    pub noise_chol: Vec<Vec<f64>>,
    /// The base policy's feedback gains `K_t`, `t < T` (each `dU×dX`, column-major): with
    /// `x̄_t`, `ū_t` and `L_t` the controller the plans' trust region measures them against
    /// (format 2).
    pub feedback: Vec<Vec<f64>>,
}

impl MpcModelFile {
    /// The file for a policy made from `controller` about its nominal states `nominal` (`x̄_t`,
    /// one per step): `ū_t = K_t x̄_t + k_t` (the policy message's `û`), `L_t = R_tᵀ` (its noise
    /// factor).
    pub fn from_controller(
        policy_id: u64,
        condition: u32,
        model: LearnedModelData,
        controller: &LinearGaussianController,
        nominal: &[DVector<f64>],
    ) -> Self {
        let t_len = controller.horizon().min(nominal.len());
        let nominal_u = (0..t_len)
            .map(|t| {
                (&controller.feedback[t] * &nominal[t] + &controller.feedforward[t])
                    .as_slice()
                    .to_vec()
            })
            .collect();
        let noise_chol = (0..t_len)
            .map(|t| controller.chol_pol_covar[t].transpose().as_slice().to_vec())
            .collect();
        Self {
            policy_id,
            condition,
            model,
            nominal_x: nominal[..t_len]
                .iter()
                .map(|x| x.as_slice().to_vec())
                .collect(),
            nominal_u,
            noise_chol,
            feedback: (0..t_len)
                .map(|t| controller.feedback[t].as_slice().to_vec())
                .collect(),
        }
    }

    /// Checks that every field fits the model's dimensions and is finite.
    pub fn validate(&self) -> Result<(), String> {
        self.model.validate().map_err(|e| e.to_string())?;
        let (t, dx, du) = (self.model.horizon, self.model.dx, self.model.du);
        let rows = |name: &str, v: &[Vec<f64>], len: usize| -> Result<(), String> {
            if v.len() != t {
                return Err(format!("{name}: {} rows, the horizon is {t}", v.len()));
            }
            for (i, r) in v.iter().enumerate() {
                if r.len() != len {
                    return Err(format!("{name}[{i}]: {} numbers, expected {len}", r.len()));
                }
                if let Some(j) = r.iter().position(|x| !x.is_finite()) {
                    return Err(format!("{name}[{i}]: entry {j} is {}", r[j]));
                }
            }
            Ok(())
        };
        rows("nominal_x", &self.nominal_x, dx)?;
        rows("nominal_u", &self.nominal_u, du)?;
        rows("noise_chol", &self.noise_chol, du * du)?;
        rows("feedback", &self.feedback, du * dx)
    }

    /// The base controller step by step, as the trust region takes it.
    pub fn base_steps(&self) -> Vec<BaseStep> {
        let (dx, du) = (self.model.dx, self.model.du);
        (0..self.nominal_x.len().min(self.nominal_u.len()))
            .filter_map(|t| {
                Some(BaseStep {
                    feedback: DMatrix::from_column_slice(du, dx, self.feedback.get(t)?),
                    x: DVector::from_column_slice(&self.nominal_x[t]),
                    u: DVector::from_column_slice(&self.nominal_u[t]),
                    noise_chol: DMatrix::from_column_slice(du, du, self.noise_chol.get(t)?),
                })
            })
            .collect()
    }
}

#[derive(Serialize, Deserialize)]
struct Header {
    format: String,
    version: u64,
    bytes: u64,
    crc32: u32,
}

/// The model file of policy `policy_id` in `run_dir`.
pub fn model_path(run_dir: &Path, policy_id: u64) -> PathBuf {
    run_dir
        .join("models")
        .join(format!("policy-{policy_id}.model"))
}

/// Writes `m` to [`model_path`]`(run_dir, m.policy_id)` atomically (creating `models/`); returns
/// the path. A model with a malformed or non-finite field is not written (the error names it).
pub fn write_model(run_dir: &Path, m: &MpcModelFile) -> Result<PathBuf, RunDirError> {
    let path = model_path(run_dir, m.policy_id);
    let corrupt = |reason: String| RunDirError::Corrupt {
        path: path.clone(),
        reason: format!("not written: {reason}"),
    };
    m.validate().map_err(corrupt)?;
    let dir = run_dir.join("models");
    std::fs::create_dir_all(&dir).map_err(|source| RunDirError::Io {
        path: dir.clone(),
        source,
    })?;
    let body = serde_json::to_vec(m).map_err(|e| corrupt(e.to_string()))?;
    let header = Header {
        format: FORMAT_NAME.into(),
        version: MODEL_FORMAT_VERSION,
        bytes: body.len() as u64,
        crc32: crc32fast::hash(&body),
    };
    let mut bytes = serde_json::to_vec(&header).map_err(|e| corrupt(e.to_string()))?;
    bytes.push(b'\n');
    bytes.extend_from_slice(&body);
    write_atomic(&path, &bytes)?;
    Ok(path)
}

/// Reads a model file; refuses (naming the file and what is wrong) a file that is not one, of
/// another format version, torn (shorter or longer than its header says), altered (CRC-32), or
/// whose fields do not fit together.
pub fn read_model(path: &Path) -> Result<MpcModelFile, RunDirError> {
    let bytes = std::fs::read(path).map_err(|source| RunDirError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let corrupt = |reason: String| RunDirError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    let nl = bytes
        .iter()
        .position(|&b| b == b'\n')
        .ok_or_else(|| corrupt("no header line (not an MPC model file)".into()))?;
    let header: Header = serde_json::from_slice(&bytes[..nl])
        .map_err(|e| corrupt(format!("header: {e} (not an MPC model file)")))?;
    if header.format != FORMAT_NAME {
        return Err(corrupt(format!(
            "format {:?}, expected {FORMAT_NAME:?}",
            header.format
        )));
    }
    if header.version != MODEL_FORMAT_VERSION {
        return Err(RunDirError::Version {
            path: path.to_path_buf(),
            found: header.version,
            reads: MODEL_FORMAT_VERSION,
        });
    }
    let body = &bytes[nl + 1..];
    if body.len() as u64 != header.bytes {
        return Err(corrupt(format!(
            "torn: the body has {} bytes, the header says {}",
            body.len(),
            header.bytes
        )));
    }
    let crc = crc32fast::hash(body);
    if crc != header.crc32 {
        return Err(corrupt(format!(
            "CRC-32 {crc:#010x} of the body, the header says {:#010x} (altered)",
            header.crc32
        )));
    }
    let m: MpcModelFile =
        serde_json::from_slice(body).map_err(|e| corrupt(format!("body: {e}")))?;
    m.validate().map_err(corrupt)?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use learner_core::dynamics::GmmState;
    use learner_core::mpc::StepFit;

    /// A small but complete model file (dX = 2, dU = 1, T = 4) with awkward numbers.
    pub(crate) fn sample() -> MpcModelFile {
        let d = 5;
        let eye = |n: usize, s: f64| {
            (0..n * n)
                .map(|i| if i % (n + 1) == 0 { s } else { 0.01 })
                .collect::<Vec<f64>>()
        };
        let model = LearnedModelData {
            dx: 2,
            du: 1,
            horizon: 4,
            gmm: GmmState {
                mu: vec![vec![0.1, -0.2, 0.3, 1.0 / 3.0, 1e-300], vec![0.0; d]],
                sigma: vec![eye(d, 1.0), eye(d, 2.0 / 7.0)],
                logmass: vec![(0.25f64).ln(), (0.75f64).ln()],
            },
            steps: (0..3)
                .map(|t| StepFit {
                    fm: (0..6).map(|i| (i + t) as f64 * 0.1 + 1e-17).collect(),
                    fv: vec![std::f64::consts::PI, -0.0],
                    mean: vec![0.5, 0.25, -1.0],
                    cov: eye(3, 0.5),
                    samples: 5,
                })
                .collect(),
        };
        MpcModelFile {
            policy_id: 42,
            condition: 1,
            model,
            nominal_x: vec![vec![0.1, 0.2]; 4],
            nominal_u: vec![vec![-3.0]; 4],
            noise_chol: vec![vec![0.7]; 4],
            feedback: vec![vec![-1.5, 0.25]; 4],
        }
    }

    #[test]
    fn a_model_file_round_trips_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let m = sample();
        let path = write_model(dir.path(), &m).unwrap();
        assert_eq!(path, dir.path().join("models/policy-42.model"));
        assert_eq!(read_model(&path).unwrap(), m);
        // No temporary file is left behind.
        let names: Vec<_> = std::fs::read_dir(dir.path().join("models"))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("policy-42.model")]);
    }

    #[test]
    fn a_torn_or_altered_file_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_model(dir.path(), &sample()).unwrap();
        let good = std::fs::read(&path).unwrap();
        let err = |bytes: &[u8]| {
            std::fs::write(&path, bytes).unwrap();
            let e = read_model(&path).unwrap_err().to_string();
            assert!(e.contains("policy-42.model"), "{e}");
            e
        };
        assert!(err(&good[..good.len() - 10]).contains("torn"));
        let mut flipped = good.clone();
        let i = good.len() - 40;
        flipped[i] = if flipped[i] == b'1' { b'2' } else { b'1' };
        assert!(err(&flipped).contains("CRC-32"));
        assert!(err(b"").contains("no header"));
        assert!(err(b"{\"hello\":1}\n{}").contains("header"));
        // Another version (format 1 had no feedback gains) is refused by its number.
        let mut v1 = String::from_utf8(good.clone()).unwrap();
        v1 = v1.replacen("\"version\":2", "\"version\":1", 1);
        assert!(err(v1.as_bytes()).contains("format version 1"));
    }

    #[test]
    fn a_model_whose_fields_do_not_fit_is_neither_written_nor_read() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = sample();
        m.nominal_u[2].push(1.0);
        let e = write_model(dir.path(), &m).unwrap_err().to_string();
        assert!(
            e.contains("nominal_u[2]") && e.contains("not written"),
            "{e}"
        );
        let mut m = sample();
        m.model.steps[0].fv[1] = f64::INFINITY;
        let e = write_model(dir.path(), &m).unwrap_err().to_string();
        assert!(e.contains("steps[0].fv"), "{e}");
        // A consistent body with a correct header but bad fields (written by hand) is refused too.
        let mut m = sample();
        m.noise_chol.pop();
        let body = serde_json::to_vec(&m).unwrap();
        let header = Header {
            format: FORMAT_NAME.into(),
            version: MODEL_FORMAT_VERSION,
            bytes: body.len() as u64,
            crc32: crc32fast::hash(&body),
        };
        let mut bytes = serde_json::to_vec(&header).unwrap();
        bytes.push(b'\n');
        bytes.extend_from_slice(&body);
        let path = dir.path().join("bad.model");
        std::fs::write(&path, bytes).unwrap();
        let e = read_model(&path).unwrap_err().to_string();
        assert!(e.contains("noise_chol") && e.contains("bad.model"), "{e}");
    }
}
