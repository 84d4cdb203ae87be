//! The crate's error type (std).

use thiserror::Error;

/// Everything that can go wrong with a robot model: bad model files, bad inputs, failed numerics.
#[derive(Debug, Error)]
pub enum ModelError {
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
    /// A model parsed but describes something this crate cannot model.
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
        /// Which argument (e.g. "q", "tau").
        what: &'static str,
        /// The length the model needs.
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
    /// A model name that is neither a shipped model nor a model file.
    #[error("robot model {name:?}: {message}")]
    UnknownModel {
        /// The name that was asked for.
        name: String,
        /// What was expected.
        message: String,
    },
}

/// Checks that a slice has the expected length and finite entries.
pub(crate) fn check_vec(what: &'static str, v: &[f64], expected: usize) -> Result<(), ModelError> {
    if v.len() != expected {
        return Err(ModelError::DimensionMismatch {
            what,
            expected,
            got: v.len(),
        });
    }
    if let Some(index) = v.iter().position(|x| !x.is_finite()) {
        return Err(ModelError::NonFinite { what, index });
    }
    Ok(())
}

/// Checks that an output slice has the expected length.
pub(crate) fn check_len(what: &'static str, v: &[f64], expected: usize) -> Result<(), ModelError> {
    if v.len() != expected {
        return Err(ModelError::DimensionMismatch {
            what,
            expected,
            got: v.len(),
        });
    }
    Ok(())
}
