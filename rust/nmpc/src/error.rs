//! The one error type of the NMPC crate.

use quadnmpc_plant::PlantError;
use thiserror::Error;

/// Everything that can go wrong when *building* or *calling* the NMPC with malformed arguments.
///
/// A numerical failure inside a solve is never an error: it is reported through
/// [`crate::SolveStatus`] together with a safe fallback input.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum NmpcError {
    /// A setting is out of its domain.
    #[error("invalid setting `{name}` = {value}: {reason}")]
    InvalidSetting {
        /// Field path, e.g. `qp.max_iter`.
        name: &'static str,
        /// The offending value (as a float; `NaN` when not numeric).
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// An array has the wrong length or shape.
    #[error("shape mismatch for `{name}`: expected {expected}, got {got}")]
    Shape {
        /// Argument name.
        name: &'static str,
        /// Expected shape, human readable, e.g. `[n, 12]`.
        expected: String,
        /// Shape that was given.
        got: String,
    },
    /// The QP solver could not be set up (bad data or settings rejected by Clarabel).
    #[error("QP solver setup failed: {0}")]
    QpSetup(String),
    /// An error from the plant crate (e.g. invalid physical parameters).
    #[error(transparent)]
    Plant(#[from] PlantError),
}

/// Result alias of the NMPC crate.
pub type Result<T> = std::result::Result<T, NmpcError>;
