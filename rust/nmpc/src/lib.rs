//! # quadnmpc-nmpc
//!
//! Nonlinear model predictive control of the seed quadcopter (`shared/seed/nmpc-quadcopter-paper.md`):
//!
//! * [`settings`] — every option in [`NmpcSettings`] (serde-able, validated), the seed's preset
//!   [`NmpcSettings::paper`] and the tuned preset [`NmpcSettings::tuned`];
//! * [`sqp`] — the controller [`Nmpc`]: SQP with exact (convexified) or Gauss–Newton Hessian,
//!   multiple shooting, ℓ1-merit line search, warm start, RTI mode, fallbacks, interrupts, and
//!   its saved state [`NmpcState`] (split by responsibility, see the module's file table);
//! * [`qp`](crate) — the fixed-pattern sparse QP and its Clarabel backend (internal), whose
//!   outcome is the typed [`QpStatus`] (Clarabel's own `SolverStatus` kept);
//! * [`condense`](crate) — the QP with the states eliminated, and the shortcut that
//!   answers most QPs without Clarabel (internal);
//! * [`estimator`] — the constant-wrench disturbance observer behind offset-free tracking;
//! * [`batch`] — many independent OCPs in parallel ([`solve_batch`],
//!   [`solve_batch_interruptible`]).
//!
//! Units follow the plant crate: positions [m], angles [rad], inputs `U = w²` [rad²/s²], z up.

pub mod batch;
pub(crate) mod condense;
mod controller;
pub mod error;
pub mod estimator;
pub mod flat;
mod qp;
mod riccati;
pub mod settings;
pub mod sqp;
mod stages;

pub use batch::{
    label_trajectories, label_trajectories_interruptible, solve_batch, solve_batch_interruptible,
    BatchItem, BatchReference,
};
pub use error::{NmpcError, Result};
pub use estimator::{DisturbanceEstimator, EstimatorMemory};
pub use qp::QpStatus;
pub use settings::{
    EstimatorSettings, HessianApprox, InputCostRef, NmpcSettings, ObstacleConstraints, QpSettings,
    ShortcutSolver, SoftConstraints, SqpMode, TransientWeights, MAX_CONDENSED_HORIZON,
    MAX_QP_ITERATIONS, MAX_SQP_ITERATIONS, MIN_STEP_TOLERANCE, MIN_TOLERANCE, RICCATI_MIN_HORIZON,
};
pub use sqp::{Nmpc, NmpcSolution, NmpcState, ReferenceWindow, SolveStatus};
