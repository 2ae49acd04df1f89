//! # quadnmpc-plant
//!
//! The quadcopter of the seed paper (`shared/seed/nmpc-quadcopter-paper.md`) in pure Rust:
//!
//! * [`params`] — the parameter table ([`QuadParams`], validated, serde-able);
//! * [`dynamics`] — the 12-state Newton–Euler model and its analytic Jacobians;
//! * [`integrate`] — explicit Euler and RK4 maps with their Jacobians;
//! * [`plant`] — the simulated plant (RK4 substeps, zero-order hold), single and batched;
//! * [`disturbance`] — time-scheduled external wrenches, including the seed's 5 N step;
//! * [`reference`] — spiral, figure-8, hover and sampled references with attitude references;
//! * [`scene`] — obstacles (spheres, pillars, boxes, ground), clearance and its gradient,
//!   seeded forests, pillars on a path and gates;
//! * [`metrics`] — **the** definitions of the tracking and effort metrics;
//! * [`sim`] — the closed loop ([`Controller`] trait, [`simulate`], [`SimResult`]);
//! * [`pid`] — the cascaded PID baseline ([`Pid`], [`PidGains`]).
//!
//! State order everywhere: `X = [x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]`, z up (see [`dynamics`]).

pub mod disturbance;
pub mod dynamics;
pub mod error;
pub mod integrate;
pub mod metrics;
pub mod params;
pub mod pid;
pub mod plant;
pub mod reference;
pub mod scene;
pub mod sim;
pub mod simd;

pub use disturbance::Disturbance;
pub use dynamics::{
    dynamics, dynamics_jacobians, mix, thrust_and_moments, wrench_jacobian, Input, InputJacobian,
    State, StateJacobian, Wrench, NU, NX,
};
pub use error::{PlantError, Result};
pub use integrate::{
    has_step_jacobian_structure, step, step_jacobian_mul, step_jacobian_tr_mul, step_jacobians,
    step_substeps, step_substeps_jacobians, step_substeps_vjp, step_vjp, Integrator,
};
pub use metrics::{Metrics, MetricsConfig};
pub use params::QuadParams;
pub use pid::{Pid, PidGains};
pub use plant::Plant;
pub use reference::{AttitudeRef, RefSample, Reference};
pub use scene::{Obstacle, Scene};
pub use sim::{simulate, ControlInfo, Controller, SimConfig, SimResult};
