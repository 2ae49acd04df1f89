//! # quadnmpc-env
//!
//! The reinforcement-learning environment of quadnmpc in pure Rust: `n` quadcopters of the seed
//! paper tracking the seed's references, stepped together on contiguous `[n, …]` buffers
//! ([`BatchEnv`]). The Python Gymnasium environments (`quadnmpc.envs.QuadEnv`, the vector env and
//! the Stable-Baselines3 `VecEnv`) are thin layers over it; a single environment is a batch of one.
//!
//! * [`config`] — every setting with its default ([`EnvConfig`]);
//! * [`batch`] — the batch itself: reset, step, autoreset, per-env RNG;
//! * [`expert`] — the NMPC expert's action for every env's current state, solved in parallel.
//!
//! Observation row (f32, `12 + 3K` values, `t` the episode time, `p_r`/`v_r` the reference):
//! `[p − p_r(t), φ, θ, ψ, v − v_r(t), φ̇, θ̇, ψ̇, p_r(t + T_l) − p, …, p_r(t + K·T_l) − p]`
//! with `T_l = lookahead_stride · dt`.

pub mod batch;
pub mod config;
pub mod error;
pub mod expert;
pub mod policy;
pub mod swarm;

pub use batch::{
    BatchEnv, DoneReason, StepBuffers, StepRowsMut, StepView, COST_CLEARANCE, COST_SAFETY,
    MAX_ENVS, NA, NCOST, NREWARD,
};
pub use config::{
    ActionMode, AutoresetMode, DisturbanceConfig, DomainRandomization, EnvConfig, GustConfig,
    InitConfig, ObstacleConfig, RewardConfig, RewardKind, SceneSource, Task, TerminationConfig,
    TrackSpec, DEFAULT_ENV_SUBSTEPS, DEFAULT_MAX_EPISODE_STEPS, ESTIMATE_BLOCK, HISTORY_BLOCK,
    MAX_EPISODE_STEPS_LIMIT, MAX_HISTORY,
};
pub use error::{EnvError, Result};
pub use expert::{Expert, ExpertKind};
pub use swarm::{EndScope, Layout, SwarmConfig, MAX_VEHICLES, NEIGHBOUR_BLOCK};
