//! # quadnmpc-server
//!
//! A server process that owns batched quadcopter environments ([`quadnmpc_env::BatchEnv`]) and
//! NMPC experts and serves them to other processes over iceoryx2 shared memory:
//!
//! * the **step service** (request–response): sessions of `n` envs, `reset` / `step` with the
//!   observations, rewards, flags, info rows and expert actions of every env in one payload;
//! * the **label service** (request–response): NMPC inputs for batches of states, solved on the
//!   server's own thread pool so labelling never stalls stepping;
//! * the **rollout stream** (publish–subscribe): envs flown closed loop by an expert, published
//!   as fixed-size chunks of transitions.
//!
//! [`protocol`] is the wire format, [`names`] the service names, limits and tick both sides
//! share, [`sessions`] what the server does with a request (no transport), [`server`] the
//! iceoryx2 side and [`client`] the client the Python bindings use.

pub mod client;
pub mod label;
pub mod names;
pub mod plan;
pub mod protocol;
pub mod remote;
pub mod rollout;
pub mod server;
pub mod sessions;

pub use client::{Client, ClientError, Reply};
pub use names::Limits;
pub use server::{cleanup, serve, ServerConfig};
