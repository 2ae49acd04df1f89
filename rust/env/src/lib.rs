//! # quadnmpc-env
//!
//! Batched environment core (work in progress).
