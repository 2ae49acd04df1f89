//! # quadnmpc-plant
//!
//! The quadcopter of the seed paper (`shared/seed/nmpc-quadcopter-paper.md`) in pure Rust:
//!
//! * [`params`] — the parameter table ([`QuadParams`], validated, serde-able);
//! * [`dynamics`] — the 12-state Newton–Euler model and its analytic Jacobians;
//! * [`integrate`] — explicit Euler and RK4 maps with their Jacobians;
//! * [`plant`] — the simulated plant (RK4 substeps, zero-order hold), single and batched;
//! * [`disturbance`] — time-scheduled external wrenches, including the seed's 5 N step;
//! * [`reference`] — spiral, figure-8, hover and sampled references with attitude references.
//!
//! State order everywhere: `X = [x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]`, z up (see [`dynamics`]).

pub mod disturbance;
pub mod dynamics;
pub mod error;
pub mod integrate;
pub mod params;
pub mod plant;
pub mod reference;

pub use disturbance::Disturbance;
pub use dynamics::{
    dynamics, dynamics_jacobians, mix, thrust_and_moments, wrench_jacobian, Input, InputJacobian,
    State, StateJacobian, Wrench, NU, NX,
};
pub use error::{PlantError, Result};
pub use integrate::{step, step_jacobians, step_substeps, step_substeps_jacobians, Integrator};
pub use params::QuadParams;
pub use plant::Plant;
pub use reference::{AttitudeRef, RefSample, Reference};
