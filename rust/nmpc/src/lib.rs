//! # quadnmpc-nmpc
//!
//! Nonlinear model predictive control of the seed quadcopter (work in progress).
