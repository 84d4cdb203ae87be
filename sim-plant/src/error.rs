//! The crate's one error type.

use robot_model::ModelError;
use thiserror::Error;

/// Everything that can go wrong in `sim-plant`: bad model files, bad inputs, failed numerics.
#[derive(Debug, Error)]
pub enum SimError {
    /// A model file could not be read from disk.
    #[error("cannot read model file {path}: {source}")]
    Io {
        /// The file that failed.
        path: String,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// A TOML model file did not parse.
    #[error("model file {path}: {message}")]
    Toml {
        /// The file (or the name of the embedded model).
        path: String,
        /// What the parser said.
        message: String,
    },
    /// A URDF did not parse.
    #[error("URDF {path}: {message}")]
    Urdf {
        /// The file that failed.
        path: String,
        /// What the parser said.
        message: String,
    },
    /// A model parsed but describes something this crate cannot simulate.
    #[error("model {model}: {message}")]
    InvalidModel {
        /// The model's name.
        model: String,
        /// What is wrong and what was expected.
        message: String,
    },
    /// A vector argument has the wrong length.
    #[error("{what}: expected {expected} values, got {got}")]
    DimensionMismatch {
        /// Which argument (e.g. "q", "u", "tau").
        what: &'static str,
        /// The length the plant needs.
        expected: usize,
        /// The length that was passed.
        got: usize,
    },
    /// An input contains NaN or infinity.
    #[error("{what}: value {index} is not finite")]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// Index of the first non-finite value.
        index: usize,
    },
    /// The joint-space mass matrix is not positive definite (bad inertias).
    #[error("mass matrix is not positive definite (pivot {pivot})")]
    NotPositiveDefinite {
        /// Index of the failed Cholesky pivot.
        pivot: usize,
    },
    /// A named frame does not exist in the model.
    #[error("no frame named {name:?}; known frames: {known}")]
    UnknownFrame {
        /// The requested frame.
        name: String,
        /// Comma-separated list of the model's frames.
        known: String,
    },
    /// The plant does not support the requested actuator mode.
    #[error("plant {plant} has no actuator mode {mode}")]
    UnsupportedMode {
        /// The plant's name.
        plant: String,
        /// The requested mode.
        mode: String,
    },
    /// The iceoryx2 link failed (`serve`).
    #[error("{0}")]
    Link(String),
    /// Settings failed validation.
    #[error("invalid setting {field}: {message}")]
    InvalidSettings {
        /// The offending field.
        field: &'static str,
        /// What was expected.
        message: String,
    },
}

impl From<ModelError> for SimError {
    fn from(e: ModelError) -> Self {
        match e {
            ModelError::Io { path, source } => Self::Io { path, source },
            ModelError::Toml { path, message } => Self::Toml { path, message },
            ModelError::Urdf { path, message } => Self::Urdf { path, message },
            ModelError::InvalidModel { model, message } => Self::InvalidModel { model, message },
            ModelError::DimensionMismatch {
                what,
                expected,
                got,
            } => Self::DimensionMismatch {
                what,
                expected,
                got,
            },
            ModelError::NonFinite { what, index } => Self::NonFinite { what, index },
            ModelError::NotPositiveDefinite { pivot } => Self::NotPositiveDefinite { pivot },
            ModelError::UnknownFrame { name, known } => Self::UnknownFrame { name, known },
            ModelError::UnknownModel { name, message } => Self::InvalidSettings {
                field: "plant",
                message: format!("{name:?}: {message}"),
            },
        }
    }
}

/// Checks that a slice has the expected length and finite entries.
pub(crate) fn check_vec(what: &'static str, v: &[f64], expected: usize) -> Result<(), SimError> {
    if v.len() != expected {
        return Err(SimError::DimensionMismatch {
            what,
            expected,
            got: v.len(),
        });
    }
    if let Some(index) = v.iter().position(|x| !x.is_finite()) {
        return Err(SimError::NonFinite { what, index });
    }
    Ok(())
}

/// Checks that an output slice has the expected length.
pub(crate) fn check_len(what: &'static str, v: &[f64], expected: usize) -> Result<(), SimError> {
    if v.len() != expected {
        return Err(SimError::DimensionMismatch {
            what,
            expected,
            got: v.len(),
        });
    }
    Ok(())
}
