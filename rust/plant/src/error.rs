//! The one error type of the plant crate.

use thiserror::Error;

/// Everything that can go wrong in the plant crate.
///
/// Every public fallible function returns `Result<_, PlantError>`; the Python bindings map each
/// variant onto a typed exception.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlantError {
    /// A parameter is out of its domain (non-finite, or non-positive where it must be positive).
    #[error("invalid parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        /// Field name, as in the struct.
        name: &'static str,
        /// The offending value.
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
    /// An input contains NaN or infinity.
    #[error("non-finite value in `{name}` at index {index}")]
    NonFinite {
        /// Argument name.
        name: &'static str,
        /// Flat index of the first non-finite entry.
        index: usize,
    },
    /// A scene or scene-generator field is out of its domain (`value` non-finite: a NaN or
    /// infinity where a finite number is needed).
    #[error("invalid scene field `{field}` = {value}: {reason}")]
    Obstacle {
        /// Field path, e.g. `obstacles[2].radius`.
        field: String,
        /// The offending value.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// A reference trajectory could not be built from the given samples.
    #[error("invalid reference: {0}")]
    InvalidReference(String),
    /// A controller failed to produce an input.
    #[error("controller failed: {0}")]
    Controller(String),
}

/// Result alias of the plant crate.
pub type Result<T> = std::result::Result<T, PlantError>;

/// Check that every entry of `values` is finite.
pub fn ensure_finite(name: &'static str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(PlantError::NonFinite { name, index }),
        None => Ok(()),
    }
}
