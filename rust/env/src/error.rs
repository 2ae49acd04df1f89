//! The one error type of the env crate.

use quadnmpc_plant::PlantError;
use thiserror::Error;

/// Everything that can go wrong in the env crate.
///
/// Every fallible public function returns `Result<_, EnvError>`; on error no environment state is
/// changed. The Python bindings map each variant onto a typed exception (all `ValueError`
/// subclasses except [`EnvError::State`], a `RuntimeError`, and [`EnvError::Expert`]).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EnvError {
    /// A configuration value is out of its domain.
    #[error("invalid env setting `{name}` = {value}: {reason}")]
    InvalidConfig {
        /// Setting name, as in [`crate::EnvConfig`].
        name: &'static str,
        /// Offending value (as text, so that ranges and names fit).
        value: String,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// A buffer has the wrong length.
    #[error("shape mismatch for `{name}`: expected {expected}, got {got}")]
    Shape {
        /// Argument name.
        name: &'static str,
        /// Expected shape, e.g. `[16, 4]`.
        expected: String,
        /// What was given.
        got: String,
    },
    /// An action contains NaN or infinity.
    #[error("non-finite action for env {env} (component {component}): {value}")]
    NonFiniteAction {
        /// Sub-environment index.
        env: usize,
        /// Component 0..4 of the action.
        component: usize,
        /// The offending value.
        value: f32,
    },
    /// An index is out of range.
    #[error("env index {index} out of range for {n} envs")]
    Index {
        /// The index given.
        index: usize,
        /// Number of sub-environments.
        n: usize,
    },
    /// The call is not valid in the current state (e.g. `step` before the first `reset`).
    #[error("{0}")]
    State(&'static str),
    /// The NMPC expert failed.
    #[error("expert failed for env {env}: {message}")]
    Expert {
        /// Sub-environment index.
        env: usize,
        /// The solver's message.
        message: String,
    },
    /// A buffer could not be allocated (the batch, or a gust schedule, is too large for the
    /// machine).
    #[error("out of memory: cannot allocate {bytes} bytes for {what}")]
    OutOfMemory {
        /// What was being allocated.
        what: &'static str,
        /// Its size [bytes] (`usize::MAX` if the size itself overflows).
        bytes: usize,
    },
    /// An error from the plant crate.
    #[error(transparent)]
    Plant(#[from] PlantError),
}

/// Result alias of the env crate.
pub type Result<T> = std::result::Result<T, EnvError>;
