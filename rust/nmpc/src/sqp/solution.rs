//! What a solve returns: [`SolveStatus`], [`NmpcSolution`], and what it is given:
//! [`ReferenceWindow`].

use nalgebra::Vector3;
use quadnmpc_plant::{Input, Reference, State, Wrench};
use serde::{Deserialize, Serialize};

use crate::qp::QpStatus;

/// Outcome of one NMPC solve. Whatever the status, the returned input is finite and inside
/// `[U_min, U_max]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// KKT or step tolerance met.
    Converged,
    /// RTI mode: the one QP of this step was solved and its full step taken.
    RtiStep,
    /// `max_sqp_iterations` reached without meeting the tolerances (the last iterate is used).
    MaxIterations,
    /// The solve ended (iteration limit or step tolerance) right after a step that the line
    /// search accepted at [`crate::NmpcSettings::min_step`] without the Armijo sufficient
    /// decrease of the merit function: the last iterate is used, but it is not known to improve
    /// on the previous one. A KKT test passed afterwards reports [`SolveStatus::Converged`].
    InsufficientDecrease,
    /// A QP failed. If it was the first of the solve, the input is a fallback (`fallback = true`);
    /// otherwise the last accepted iterate is used (`fallback = false`).
    QpFailure,
    /// The state, time or reference contained NaN/∞: fallback input.
    NonFiniteData,
    /// The reference window does not hold `N` entries (explicit states or positions): fallback
    /// input.
    InvalidReference,
    /// The interrupt callback of [`crate::Nmpc::solve_interruptible`] asked to stop between two
    /// SQP iterations: the last accepted iterate is used (as for `MaxIterations`). In
    /// [`crate::solve_batch_interruptible`], also an item that was never started (a fallback).
    Interrupted,
}

impl SolveStatus {
    /// Every status, in declaration order.
    pub const ALL: [SolveStatus; 8] = [
        Self::Converged,
        Self::RtiStep,
        Self::MaxIterations,
        Self::InsufficientDecrease,
        Self::QpFailure,
        Self::NonFiniteData,
        Self::InvalidReference,
        Self::Interrupted,
    ];

    /// Lower-case name (as in JSON).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::RtiStep => "rti_step",
            Self::MaxIterations => "max_iterations",
            Self::InsufficientDecrease => "insufficient_decrease",
            Self::QpFailure => "qp_failure",
            Self::NonFiniteData => "non_finite_data",
            Self::InvalidReference => "invalid_reference",
            Self::Interrupted => "interrupted",
        }
    }
}

/// Result of [`crate::Nmpc::solve`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NmpcSolution {
    /// Input to apply now, `U(k)` [rad²/s²]: always finite and within `[U_min, U_max]`.
    pub u: Input,
    /// How the solve ended.
    pub status: SolveStatus,
    /// SQP iterations (QPs solved) in this call.
    pub sqp_iterations: u32,
    /// Total Clarabel interior-point iterations in this call (QPs solved by the shortcut of
    /// [`crate::QpSettings::unconstrained_shortcut`] add 0).
    pub qp_iterations: u32,
    /// How the last QP of this call ended (`None` if no QP was attempted).
    pub qp_status: Option<QpStatus>,
    /// Wall time of the call [s].
    pub solve_time_s: f64,
    /// Scaled KKT residual (see [`crate::NmpcSettings::tol_kkt`]) of the returned iterate in
    /// `Full` mode; in `Rti` mode of the warm start before the step; `NaN` for a fallback.
    #[serde(with = "non_finite")]
    pub kkt_residual: f64,
    /// OCP cost `J` of the returned plan (seed's units; constant terms included); `NaN` for a
    /// fallback.
    #[serde(with = "non_finite")]
    pub cost: f64,
    /// Predicted states `X(k) … X(k+N)` (N + 1; `X(k)` is the measured state).
    pub x_pred: Vec<State>,
    /// Planned inputs `U(k) … U(k+N−1)` (N): the plan as solved (or the shifted plan of a
    /// fallback); `u` is its first entry after the finite/bounds safeguard, so the two can differ
    /// when that safeguard acted.
    pub u_pred: Vec<Input>,
    /// `true` if `u` is a fallback (shifted previous plan, else hover thrust).
    pub fallback: bool,
    /// Wrench fed to the prediction model (the disturbance estimate; zero if offset-free is off).
    pub disturbance: Wrench,
}

/// Serde for an `f64` that may be NaN or ±∞ (JSON has no such numbers): finite values as
/// numbers, the others as the strings `"nan"`, `"inf"`, `"-inf"`.
mod non_finite {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Finite(f64),
        Special(String),
    }

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        match *v {
            v if v.is_finite() => Repr::Finite(v),
            v if v.is_nan() => Repr::Special("nan".into()),
            v if v > 0.0 => Repr::Special("inf".into()),
            _ => Repr::Special("-inf".into()),
        }
        .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        match Repr::deserialize(d)? {
            Repr::Finite(v) => Ok(v),
            Repr::Special(s) => match s.as_str() {
                "nan" => Ok(f64::NAN),
                "inf" => Ok(f64::INFINITY),
                "-inf" => Ok(f64::NEG_INFINITY),
                other => Err(serde::de::Error::custom(format!(
                    "expected a number, \"nan\", \"inf\" or \"-inf\", got {other:?}"
                ))),
            },
        }
    }
}

/// The reference given to [`crate::Nmpc::solve`] for the stages `k+1 … k+N`.
#[derive(Debug, Clone, Copy)]
pub enum ReferenceWindow<'a> {
    /// A trajectory sampled at `t + i·T`, `i = 1..N`, with the settings' attitude reference.
    Trajectory(&'a Reference),
    /// Explicit 12-state references `X_r(k+1) … X_r(k+N)` (exactly N).
    States(&'a [State]),
    /// Positions only `p_r(k+1) … p_r(k+N)` [m] (exactly N); velocity references by finite
    /// differences of the window, attitude and rate references zero.
    Positions(&'a [Vector3<f64>]),
}

impl<'a> From<&'a Reference> for ReferenceWindow<'a> {
    fn from(r: &'a Reference) -> Self {
        Self::Trajectory(r)
    }
}
