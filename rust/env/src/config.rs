//! Settings of a batch of environments: task, observation, action map, reward, termination,
//! initial-state distribution, disturbances, domain randomisation and autoreset.
//!
//! Every default lives in the [`Default`] impls of this module (and nowhere else); the Python
//! environment passes its constructor arguments through unchanged.

use quadnmpc_nmpc::{EstimatorSettings, NmpcError, ObstacleConstraints};
use quadnmpc_plant::reference::RandomLimits;
use quadnmpc_plant::scene::{ForestSpec, GateSpec, Scene};
use quadnmpc_plant::{Integrator, QuadParams, Reference, NX};
use serde::{Deserialize, Serialize};

use crate::error::{EnvError, Result};

/// Observation entries per past step of [`EnvConfig::history`]: the 4 action components, then
/// the change of the 12 state-error entries.
pub const HISTORY_BLOCK: usize = 16;
/// Observation entries of [`EnvConfig::estimator`]'s estimate: the force over the nominal mass
/// (3, inertial frame) [m/s²], the torque over the nominal inertias (3, body axes) [rad/s²] and
/// the four input-gain factors minus 1 (thrust/mass, roll, pitch, yaw moment over inertia) [-].
pub const ESTIMATE_BLOCK: usize = 10;
/// Longest [`EnvConfig::history`].
pub const MAX_HISTORY: usize = 64;
/// Most gust segments one env's schedule may hold (see [`EnvConfig::gust_capacity`]).
pub const MAX_GUST_SEGMENTS: usize = 1_000_000;
/// Default episode length: 300 control periods, 30 s at the seed's T = 0.1 s (the seed's
/// simulation).
pub const DEFAULT_MAX_EPISODE_STEPS: u32 = 300;
/// Longest episode [`EnvConfig::max_episode_steps`] accepts.
pub const MAX_EPISODE_STEPS_LIMIT: u32 = 100_000_000;
/// Default RK4 substeps per control period of the env's plant: 4. The plant crate's own default
/// (`quadnmpc_plant::plant::DEFAULT_SUBSTEPS`, 8, used by `Plant` and the controller benchmark)
/// is the accurate one (3.9e-7 m open-loop error over the 30 s figure-8); 4 substeps keep that
/// error at 6.2e-6 m — far below anything a policy can resolve — at twice the env throughput
/// (`benchmarks/integrator_accuracy.md`).
pub const DEFAULT_ENV_SUBSTEPS: usize = 4;

/// The reference trajectory of a task: one of the seed's, or a user's own samples.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Task {
    /// The seed's climbing spiral `x = sin t, y = cos t, z = t`.
    Spiral,
    /// The seed's horizontal figure-8 `x = sin t, y = sin t cos t, z = 1`.
    #[default]
    Figure8,
    /// Hover at `(0, 0, 1)` m with zero yaw.
    Hover,
    /// A natural cubic spline through a user's samples (`Reference.from_samples`), held
    /// constant outside their span; serialized as `{"samples": {"times", "positions", "yaw"}}`.
    /// Its yaw may change with time: the observation's yaw entry is then the yaw error (for the
    /// seed's tasks, whose yaw is 0, the two are the same).
    Samples(quadnmpc_plant::reference::SampledReference),
    /// A new reference every episode ([`TrackSpec`]): a smooth random one
    /// ([`Reference::random`]) or one of the seed's tasks and hover. Serialized as
    /// `{"track": {...}}`.
    Track(TrackSpec),
}

/// The distribution of [`Task::Track`]'s references.
///
/// Each reset draws (from the env's generator, before anything else): with probability
/// `seed_tasks` one of the spiral, the figure-8 and hover at (0, 0, 1) (equally likely; the
/// spiral and the figure-8 at a random phase if [`InitConfig::random_phase`]), otherwise
/// [`Reference::random`] of a drawn seed with `limits`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackSpec {
    /// Limits of the random references (the defaults cover the seed's spiral and figure-8).
    pub limits: RandomLimits,
    /// Share of episodes that fly one of the seed's tasks or hover. Default 0.25.
    pub seed_tasks: f64,
}

impl Default for TrackSpec {
    fn default() -> Self {
        Self {
            limits: RandomLimits::default(),
            seed_tasks: 0.25,
        }
    }
}

impl TrackSpec {
    /// The seed's tasks a track episode may fly, in the order of the draw.
    pub const SEED_TASKS: [Task; 3] = [Task::Spiral, Task::Figure8, Task::Hover];

    /// Check the limits and the share.
    pub fn validate(&self) -> Result<()> {
        self.limits.validate()?;
        if !(0.0..=1.0).contains(&self.seed_tasks) {
            return Err(bad(
                "track.seed_tasks",
                self.seed_tasks,
                "must be in [0, 1]",
            ));
        }
        Ok(())
    }
}

impl Task {
    /// Parse `"spiral"`, `"figure8"` (also `"figure-8"`, `"figure_8"`), `"hover"` or `"track"`
    /// (with the default [`TrackSpec`]).
    pub fn parse(name: &str) -> Result<Self> {
        match name.to_ascii_lowercase().as_str() {
            "spiral" => Ok(Self::Spiral),
            "figure8" | "figure-8" | "figure_8" => Ok(Self::Figure8),
            "hover" => Ok(Self::Hover),
            "track" => Ok(Self::Track(TrackSpec::default())),
            _ => Err(EnvError::InvalidConfig {
                name: "task",
                value: name.to_string(),
                reason: "expected spiral, figure8, hover or track",
            }),
        }
    }

    /// Lower-case name.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Spiral => "spiral",
            Self::Figure8 => "figure8",
            Self::Hover => "hover",
            Self::Samples(_) => "samples",
            Self::Track(_) => "track",
        }
    }

    /// The plant crate's reference of this task; for [`Task::Track`] the figure-8 (a member
    /// of its distribution: the reference of an env before its first reset).
    pub fn reference(&self) -> Reference {
        match self {
            Self::Spiral => Reference::Spiral,
            Self::Figure8 | Self::Track(_) => Reference::Figure8,
            Self::Hover => Reference::hover(nalgebra::Vector3::new(0.0, 0.0, 1.0), 0.0),
            Self::Samples(s) => Reference::Samples(s.clone()),
        }
    }

    /// The task of a reference: the seed's by name, a hover at (0, 0, 1) with zero yaw as
    /// `Hover`, a sampled one as `Samples`; `None` for a hover elsewhere (no task names it).
    pub fn of_reference(r: &Reference) -> Option<Self> {
        match r {
            Reference::Spiral => Some(Self::Spiral),
            Reference::Figure8 => Some(Self::Figure8),
            Reference::Samples(s) => Some(Self::Samples(s.clone())),
            hover if *hover == Self::Hover.reference() => Some(Self::Hover),
            Reference::Hover { .. } | Reference::Offset { .. } => None,
        }
    }

    /// True if the reference is 2π-periodic in the horizontal plane (a phase means something).
    pub fn is_periodic(&self) -> bool {
        matches!(self, Self::Spiral | Self::Figure8)
    }
}

/// How an action is mapped onto the rotor inputs `U = w²`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionMode {
    /// `a ∈ [−1, 1]⁴`, per rotor piecewise linear: −1 → `u_min`, 0 → nominal hover input,
    /// +1 → `u_max`; values outside [−1, 1] are clipped.
    #[default]
    Normalized,
    /// `a = U` itself, clipped to `[u_min, u_max]`.
    Raw,
    /// Symmetric around hover: `U = U_hover · (1 + action_scale · a)` per rotor, `a` clipped to
    /// [−1, 1] and `U` to `[u_min, u_max]` (one unit up or down changes the input by the same
    /// amount; the `-v1` envs use it).
    Relative,
}

impl ActionMode {
    /// Parse `"normalized"` (also `"normalised"`) or `"raw"`.
    pub fn parse(name: &str) -> Result<Self> {
        match name.to_ascii_lowercase().as_str() {
            "normalized" | "normalised" => Ok(Self::Normalized),
            "raw" => Ok(Self::Raw),
            "relative" => Ok(Self::Relative),
            _ => Err(EnvError::InvalidConfig {
                name: "action_mode",
                value: name.to_string(),
                reason: "expected normalized, raw or relative",
            }),
        }
    }
}

/// What happens to a sub-environment that terminated or was truncated (Gymnasium's
/// `AutoresetMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AutoresetMode {
    /// Nothing: the caller resets (the single environment).
    #[default]
    Disabled,
    /// The next `step` resets the sub-environment, ignores its action and returns the reset
    /// observation with reward 0 and both flags false.
    NextStep,
    /// The same `step` resets it: the terminal observation goes to the final-observation buffer
    /// and the observation buffer holds the reset observation.
    SameStep,
}

impl AutoresetMode {
    /// Parse `"disabled"`, `"next_step"` or `"same_step"` (also Gymnasium's `"NextStep"`, ...).
    pub fn parse(name: &str) -> Result<Self> {
        match name.to_ascii_lowercase().replace('_', "").as_str() {
            "disabled" => Ok(Self::Disabled),
            "nextstep" => Ok(Self::NextStep),
            "samestep" => Ok(Self::SameStep),
            _ => Err(EnvError::InvalidConfig {
                name: "autoreset_mode",
                value: name.to_string(),
                reason: "expected disabled, next_step or same_step",
            }),
        }
    }
}

/// What the reward pays for (every kind reports the seed's cost terms in `costs` alike).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardKind {
    /// The seed's stage cost, scaled and negated (the `-v0` envs):
    /// `−scale·(e_pᵀ Q_p e_p + e_aᵀ Q_a e_a + r·UᵀU)`.
    #[default]
    Cost,
    /// Tracking with a survival bonus (the `-v1` envs):
    /// `alive − w_position·σ(|e_p| / position_scale) − w_velocity·σ(|e_v|) −
    /// w_attitude·σ(|e_a|) − w_input·mean((U/U_hover − 1)²)` with `σ(e) = e / (1 + e)` (linear
    /// near 0, below 1).
    Tracking,
}

/// Reward settings. [`RewardKind::Cost`]:
/// `reward = −scale·(e_pᵀ Q_p e_p + e_aᵀ Q_a e_a + r·UᵀU)`; [`RewardKind::Tracking`]:
/// `alive − w_position·σ(|e_p| / position_scale) − w_velocity·σ(|e_v|) − w_attitude·σ(|e_a|) −
/// w_input·mean((U/U_hover − 1)²)`, `σ(e) = e / (1 + e)`. Both subtract `termination_penalty · max(max_episode_steps − k, 1)` on the step `k` that
/// terminates. The signed terms are reported in the order position, attitude, input,
/// termination, velocity, alive, and sum to the reward in that order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// What the reward pays for. Default [`RewardKind::Cost`].
    pub kind: RewardKind,
    /// Diagonal of `Q_p` on the position error [1/m²]. Default the seed's `[5, 5, 5]`.
    pub q_position: [f64; 3],
    /// Diagonal of `Q_a` on the attitude error `(φ, θ, ψ − ψ_ref)` [1/rad²]. Default the seed's
    /// `[1, 1, 1]`.
    pub q_attitude: [f64; 3],
    /// Weight `r` of `R = r·I` on the absolute input `U` [(s²/rad²)²]. Default the seed's 0.1.
    pub r_input: f64,
    /// Multiplier from stage cost to reward. Default 0.01, which keeps the per-step reward of a
    /// hovering vehicle near −0.1 and of a good tracker within [−1, 0].
    pub scale: f64,
    /// Penalty per remaining step of the episode, subtracted once on the step that terminates
    /// (not on truncation; without an episode limit it counts one step). Default 1.0: about
    /// the reward of flying on 4.5 m from the reference at hover input, so crashing is worse than
    /// flying on inside the limits at moderate inputs.
    pub termination_penalty: f64,
    /// Tracking: bonus per step flown. Default 1.
    pub alive: f64,
    /// Tracking: weight on `σ(|e_p| / position_scale)`, `e_p` in m (an error of
    /// `position_scale` costs half the weight). Default 0.6.
    pub w_position: f64,
    /// Tracking: the position error [m] that costs half of `w_position`; smaller makes the
    /// position term steeper near 0. Default 1.
    pub position_scale: f64,
    /// Tracking: weight on `σ(|e_v|)`, `e_v` in m/s. Default 0.15.
    pub w_velocity: f64,
    /// Tracking: weight on `σ(|(φ, θ, ψ − ψ_ref)|)`, in rad. Default 0.15.
    pub w_attitude: f64,
    /// Tracking: weight on the mean squared relative deviation of the inputs from hover [1].
    /// Default 0.1.
    pub w_input: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            kind: RewardKind::Cost,
            q_position: [5.0, 5.0, 5.0],
            q_attitude: [1.0, 1.0, 1.0],
            r_input: 0.1,
            scale: 0.01,
            termination_penalty: 1.0,
            alive: 1.0,
            w_position: 0.6,
            position_scale: 1.0,
            w_velocity: 0.15,
            w_attitude: 0.15,
            w_input: 0.1,
        }
    }
}

/// Termination limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TerminationConfig {
    /// Largest tilt `acos(cos φ cos θ)` [rad] before the episode terminates. Default 1.4
    /// (about 80°).
    pub max_tilt: f64,
    /// Largest distance to the reference position [m] before the episode terminates. Default 5.
    pub max_position_error: f64,
}

impl Default for TerminationConfig {
    fn default() -> Self {
        Self {
            max_tilt: 1.4,
            max_position_error: 5.0,
        }
    }
}

/// Initial-state distribution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitConfig {
    /// `false`: the seed's `X(0) = 0` at phase 0 (evaluation). `true`: the state is drawn
    /// uniformly around the reference state at a random phase (training). Default `false`.
    pub randomize: bool,
    /// Half-width of the uniform position offset per axis [m]. Default 0.5.
    pub position: f64,
    /// Half-width of the uniform roll/pitch/yaw offset [rad]. Default 0.2.
    pub attitude: f64,
    /// Half-width of the uniform velocity offset per axis [m/s]. Default 0.5.
    pub velocity: f64,
    /// Half-width of the uniform Euler-rate offset per axis [rad/s]. Default 0.2.
    pub rates: f64,
    /// With `randomize`, draw the trajectory phase uniformly in [0, 2π) s (periodic tasks only).
    /// Default `true`.
    pub random_phase: bool,
    /// With `randomize`, the probability that a reset starts from the seed's `X(0) = 0` at phase
    /// 0 instead (the evaluation start, outside the random starts: the references start 1 m
    /// away), in `[0, 1]` [-]. Default 0 (no draw is made, so the random starts of every seed
    /// stay those of earlier versions).
    pub seed_start_probability: f64,
}

impl Default for InitConfig {
    fn default() -> Self {
        Self {
            randomize: false,
            position: 0.5,
            attitude: 0.2,
            velocity: 0.5,
            rates: 0.2,
            random_phase: true,
            seed_start_probability: 0.0,
        }
    }
}

/// External forces. All are forces in the inertial frame [N]; any combination may be active.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// The seed's step: `Some((t_start [s], force [N]))`. The seed's is `(15, [5, 0, 0])`
    /// ([`DisturbanceConfig::SEED_STEP`]). Default `None`.
    pub step: Option<(f64, [f64; 3])>,
    /// Constant wind: magnitude drawn uniformly in `[lo, hi]` [N] at reset, horizontal direction
    /// uniform. Default `None`.
    pub wind: Option<(f64, f64)>,
    /// Random gusts: a piecewise-constant schedule drawn at reset.
    pub gusts: Option<GustConfig>,
}

impl DisturbanceConfig {
    /// The seed's disturbance: 5 N along +x from t = 15 s.
    pub const SEED_STEP: (f64, [f64; 3]) = (15.0, [5.0, 0.0, 0.0]);
    /// Wind magnitude range [N] used when wind is switched on without a range: 0 to 2 N.
    pub const DEFAULT_WIND_RANGE: (f64, f64) = (0.0, 2.0);
}

/// Gust schedule: segments of uniform random duration; each is calm with probability
/// `calm_probability`, otherwise a force of uniform magnitude in `[0, max_force]` [N] in a uniform
/// random direction (3-D).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GustConfig {
    /// Largest gust force [N]. Default 3.
    pub max_force: f64,
    /// Shortest segment [s]. Default 0.5.
    pub min_duration: f64,
    /// Longest segment [s]. Default 2.
    pub max_duration: f64,
    /// Probability that a segment is calm. Default 0.5.
    pub calm_probability: f64,
}

impl Default for GustConfig {
    fn default() -> Self {
        Self {
            max_force: 3.0,
            min_duration: 0.5,
            max_duration: 2.0,
            calm_probability: 0.5,
        }
    }
}

/// Domain randomisation: multiplicative factors on the nominal parameters, each drawn uniformly
/// in `[lo, hi]` at every reset. `(1, 1)` (the default for each) switches a factor off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DomainRandomization {
    /// Factor on the mass `m`. Default `(1, 1)`.
    pub mass: (f64, f64),
    /// Factor on each of `Ix`, `Iy`, `Iz`, drawn independently. Default `(1, 1)`.
    pub inertia: (f64, f64),
    /// Factor on the thrust coefficient `α`. Default `(1, 1)`.
    pub thrust_coeff: (f64, f64),
    /// Factor on the drag coefficient `β`. Default `(1, 1)`.
    pub drag_coeff: (f64, f64),
}

impl Default for DomainRandomization {
    fn default() -> Self {
        Self {
            mass: (1.0, 1.0),
            inertia: (1.0, 1.0),
            thrust_coeff: (1.0, 1.0),
            drag_coeff: (1.0, 1.0),
        }
    }
}

impl DomainRandomization {
    /// True if every factor is fixed at 1 (no draw changes the parameters).
    pub fn is_off(&self) -> bool {
        [self.mass, self.inertia, self.thrust_coeff, self.drag_coeff]
            .iter()
            .all(|&(lo, hi)| lo == 1.0 && hi == 1.0)
    }
}

/// Where each episode's obstacles come from ([`ObstacleConfig::scene`]). The random sources draw
/// their generator's seed from the env's RNG at every reset (after the disturbances), so the
/// same env seed gives the same scenes. Serialised externally tagged (`"none"`,
/// `{"forest": {"spec": {…}}}`), as [`Task`], for the env snapshots' binary format.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum SceneSource {
    /// No obstacles (and no obstacle observation).
    #[default]
    None,
    /// The same scene in every episode.
    Fixed {
        /// The scene.
        scene: Scene,
    },
    /// A new [`Scene::forest`] across the task's path per episode.
    Forest {
        /// The forest's settings.
        #[serde(default)]
        spec: ForestSpec,
    },
    /// New [`Scene::random_pillars_on`] the task's path per episode.
    PillarsOnPath {
        /// Pillars wanted. Default 2.
        #[serde(default = "default_pillars")]
        count: usize,
        /// Reference times the pillars stand at `[t_first, t_last]` [s]. Default [0.5, 6].
        #[serde(default = "default_pillar_span")]
        span: [f64; 2],
        /// Pillar radius [m]. Default 0.1.
        #[serde(default = "default_pillar_radius")]
        radius: f64,
        /// Smallest gap between pillars [m]. Default 0.5.
        #[serde(default = "default_pillar_gap")]
        gap: f64,
        /// Free distance around the start [m]. Default 0.5.
        #[serde(default = "default_pillar_gap")]
        keep_out: f64,
    },
    /// A gate at each of `count` evenly spaced times of `span` on the task's path per episode
    /// ([`Scene::gates`]), each gate shifted along the path by up to `jitter` s.
    Gates {
        /// Gates. Default 3.
        #[serde(default = "default_gates")]
        count: usize,
        /// Reference times of the first and last gate [s]. Default [2, 8].
        #[serde(default = "default_gate_span")]
        span: [f64; 2],
        /// Largest random shift of each gate's time [s]. Default 0.5.
        #[serde(default = "default_gate_jitter")]
        jitter: f64,
        /// The frames.
        #[serde(default)]
        spec: GateSpec,
    },
}

fn default_pillars() -> usize {
    2
}
fn default_pillar_span() -> [f64; 2] {
    [0.5, 6.0]
}
fn default_pillar_radius() -> f64 {
    0.1
}
fn default_pillar_gap() -> f64 {
    0.5
}
fn default_gates() -> usize {
    3
}
fn default_gate_span() -> [f64; 2] {
    [2.0, 8.0]
}
fn default_gate_jitter() -> f64 {
    0.5
}

impl SceneSource {
    /// The scene of one episode: `seed` feeds the random sources.
    pub fn scene(&self, reference: &quadnmpc_plant::Reference, seed: u64) -> Result<Option<Scene>> {
        let scene = match self {
            Self::None => return Ok(None),
            Self::Fixed { scene } => scene.clone(),
            Self::Forest { spec } => Scene::forest(reference, spec, seed)?,
            Self::PillarsOnPath {
                count,
                span,
                radius,
                gap,
                keep_out,
            } => Scene::random_pillars_on(
                reference,
                *count,
                *span,
                *radius,
                *gap,
                *keep_out,
                Some(0.0),
                quadnmpc_plant::scene::DEFAULT_VEHICLE_RADIUS,
                seed,
            )?,
            Self::Gates {
                count,
                span,
                jitter,
                spec,
            } => {
                use rand_core::{Rng, SeedableRng};
                let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
                let times: Vec<f64> = (0..*count)
                    .map(|i| {
                        let f = if *count > 1 {
                            i as f64 / (*count - 1) as f64
                        } else {
                            0.5
                        };
                        let u = (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
                        span[0] + f * (span[1] - span[0]) + jitter * (2.0 * u - 1.0)
                    })
                    .collect();
                Scene::gates(reference, &times, spec)?
            }
        };
        Ok(Some(scene))
    }
}

/// Obstacles in the env: where they come from, what the policy sees of them, and what touching
/// one does. With a scene, an episode without `init.randomize` (or a seed start) begins at the
/// reference's start at rest, not at the origin (which is on the ground plane).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObstacleConfig {
    /// Where each episode's scene comes from. Default [`SceneSource::None`].
    pub scene: SceneSource,
    /// Surfaces in the observation: the `observe` nearest, each as the vector from the vehicle
    /// to its nearest point [m] and the clearance [m] (4 entries), nearest first; absent ones
    /// read `(0, 0, 0, range)`. Only with a scene. Default 4.
    pub observe: usize,
    /// Surfaces whose clearance is at least this are not observed [m]. Default 3.
    pub range: f64,
    /// A step that ends in collision (clearance < 0) terminates the episode
    /// ([`crate::DoneReason::Collision`]). Default true.
    pub terminate_on_collision: bool,
    /// A random start is redrawn (up to 100 times) while its clearance to an obstacle (the
    /// ground plane aside) is below this [m], so that no episode starts in, or right at, an
    /// obstacle. Default 0.3.
    pub start_clearance: f64,
    /// Clearance the env's NMPC expert keeps from every surface, on top of the vehicle radius
    /// (its `soft.obstacles.margin`) [m], in [0, 1.5): the labels of DAgger and `collect` on
    /// an obstacle task keep this much room. A wide one can leave the expert no way through
    /// (the default gates' 1 m opening leaves 0.2 m at its centre). Default 0.1 (the NMPC's).
    pub expert_margin: f64,
}

impl Default for ObstacleConfig {
    fn default() -> Self {
        Self {
            scene: SceneSource::None,
            observe: 4,
            range: 3.0,
            terminate_on_collision: true,
            start_clearance: 0.3,
            expert_margin: ObstacleConstraints::default().margin,
        }
    }
}

impl ObstacleConfig {
    /// Observation entries of the obstacles (0 without a scene).
    pub fn obs_dim(&self) -> usize {
        if self.scene == SceneSource::None {
            0
        } else {
            4 * self.observe
        }
    }
}

/// All settings of a [`crate::BatchEnv`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Reference trajectory. Default [`Task::Figure8`].
    pub task: Task,
    /// Control period `T` [s]. Default the seed's 0.1.
    pub dt: f64,
    /// Plant integration substeps per control period. Default [`DEFAULT_ENV_SUBSTEPS`] (4; the
    /// plant crate's `Plant` uses 8, see that constant for why the env differs).
    pub substeps: usize,
    /// Integration method of each substep. Default RK4.
    pub integrator: Integrator,
    /// Truncate after this many steps (`None`: never). Default
    /// `Some(`[`DEFAULT_MAX_EPISODE_STEPS`]`)` (30 s at T = 0.1 s). It also sets the termination
    /// penalty's remaining steps and the horizon of the gust schedule.
    pub max_episode_steps: Option<u32>,
    /// Number `K` of future reference positions in the observation. Default 5.
    pub lookahead: usize,
    /// Spacing of the look-ahead points in control periods. Default 1.
    pub lookahead_stride: usize,
    /// Number `k` of past steps in the observation (the last block of each row, newest
    /// first; [`HISTORY_BLOCK`] entries per step): the action executed in that step (after the
    /// action map's clipping, in action units) and the change it made to the first 12
    /// observation entries (errors, attitude, rates), so that a policy can infer what it cannot
    /// see (a force, a mismatched mass). Zeros before an episode's first steps. Default 0.
    pub history: usize,
    /// A disturbance observer per env (the NMPC's, [`quadnmpc_nmpc::estimator`]) whose
    /// estimate ends each observation row ([`ESTIMATE_BLOCK`] entries): after every step it
    /// compares the measured state (with [`EnvConfig::measurement_noise`]) with the nominal
    /// model's prediction from the previous measurement under the input applied, as the tuned
    /// NMPC does, so that a policy sees the force and the mismatched plant the NMPC expert
    /// sees. Zeros at an episode's start. `enabled` of the settings is ignored. Default none.
    pub estimator: Option<EstimatorSettings>,
    /// Action map. Default [`ActionMode::Normalized`].
    pub action_mode: ActionMode,
    /// Relative change of a rotor's input per unit of action with [`ActionMode::Relative`]
    /// (`U = U_hover · (1 + action_scale · a)`). Default 0.5: `a ∈ [−1, 1]` spans half to one and
    /// a half times the hover input.
    pub action_scale: f64,
    /// Slope at `a = 0` of the relative map's curve, as a share of `action_scale`: with
    /// [`ActionMode::Relative`], `U = U_hover · (1 + action_scale · (g·a + (1 − g)·a³))`, `g` in
    /// (0, 1]. The ends stay at `U_hover · (1 ± action_scale)`; a smaller `g` gives finer control
    /// near hover and keeps an action's noise there small (the `-v2` ids: 0.25). Default 1 (linear).
    pub action_gain: f64,
    /// Lower input bound `U_min` per rotor [rad²/s²]. Default the seed's 0.
    pub u_min: f64,
    /// Upper input bound `U_max` per rotor [rad²/s²]. Default the seed's 100.
    pub u_max: f64,
    /// Nominal physical parameters (before domain randomisation). Default the seed's table.
    pub params: QuadParams,
    /// σ of the zero-mean Gaussian noise on the state each observation is built from, per state
    /// component in its unit (m, rad, m/s, rad/s), drawn from the env's RNG at every reset and
    /// step. The true state (info `state`, rewards, termination, the experts) is unaffected.
    /// Default zeros: observations of the true state.
    pub measurement_noise: [f64; NX],
    /// Reward weights.
    pub reward: RewardConfig,
    /// Termination limits.
    pub termination: TerminationConfig,
    /// Initial-state distribution.
    pub init: InitConfig,
    /// External forces.
    pub disturbance: DisturbanceConfig,
    /// Parameter randomisation.
    pub randomization: DomainRandomization,
    /// Autoreset behaviour. Default [`AutoresetMode::Disabled`].
    pub autoreset: AutoresetMode,
    /// Batches of at least this many envs are stepped in parallel with rayon. Default 256.
    pub parallel_threshold: usize,
    /// Obstacles. Default none.
    pub obstacles: ObstacleConfig,
    /// Vehicles per world, their layout, separation and neighbour observations. Default one
    /// vehicle per world.
    pub swarm: crate::swarm::SwarmConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            task: Task::default(),
            dt: 0.1,
            substeps: DEFAULT_ENV_SUBSTEPS,
            integrator: Integrator::Rk4,
            max_episode_steps: Some(DEFAULT_MAX_EPISODE_STEPS),
            lookahead: 5,
            lookahead_stride: 1,
            history: 0,
            estimator: None,
            action_mode: ActionMode::default(),
            action_scale: 0.5,
            action_gain: 1.0,
            u_min: 0.0,
            u_max: 100.0,
            params: QuadParams::default(),
            measurement_noise: [0.0; NX],
            reward: RewardConfig::default(),
            termination: TerminationConfig::default(),
            init: InitConfig::default(),
            disturbance: DisturbanceConfig::default(),
            randomization: DomainRandomization::default(),
            autoreset: AutoresetMode::default(),
            parallel_threshold: 256,
            obstacles: ObstacleConfig::default(),
            swarm: crate::swarm::SwarmConfig::default(),
        }
    }
}

fn bad(name: &'static str, value: impl std::fmt::Debug, reason: &'static str) -> EnvError {
    EnvError::InvalidConfig {
        name,
        value: format!("{value:?}"),
        reason,
    }
}

fn check_range(name: &'static str, (lo, hi): (f64, f64), min: f64) -> Result<()> {
    if !(lo.is_finite() && hi.is_finite() && lo >= min && lo <= hi) {
        return Err(bad(
            name,
            (lo, hi),
            "must be a finite range lo <= hi within the domain",
        ));
    }
    Ok(())
}

impl EnvConfig {
    /// Length of one observation row: `12 + 3·lookahead`, then the obstacles'
    /// ([`ObstacleConfig::obs_dim`]), the neighbours' ([`crate::swarm::SwarmConfig::obs_dim`]),
    /// then `HISTORY_BLOCK · history`, then the estimate's [`ESTIMATE_BLOCK`] (with
    /// [`EnvConfig::estimator`]).
    pub fn obs_dim(&self) -> usize {
        self.estimate_offset() + self.estimator.as_ref().map_or(0, |_| ESTIMATE_BLOCK)
    }

    /// Offset of the estimate block ([`EnvConfig::estimator`]) in an observation row: the end
    /// of the history block.
    pub fn estimate_offset(&self) -> usize {
        self.history_offset() + HISTORY_BLOCK * self.history
    }

    /// Offset of the neighbour block ([`crate::swarm::SwarmConfig::neighbours`]) in an
    /// observation row.
    pub fn neighbours_offset(&self) -> usize {
        12 + 3 * self.lookahead + self.obstacles.obs_dim()
    }

    /// Offset of the history block in an observation row.
    pub fn history_offset(&self) -> usize {
        self.neighbours_offset() + self.swarm.obs_dim()
    }

    /// Nominal hover input `m·g/(4α)` [rad²/s²] that action 0 maps onto.
    pub fn hover_input(&self) -> f64 {
        self.params.hover_input()
    }

    /// The rotor inputs an action can reach `(lo, hi)` [rad²/s²]: `[u_min, u_max]`, narrowed with
    /// [`ActionMode::Relative`] to `U_hover · (1 ± action_scale)`. The env's experts plan within
    /// these bounds, so their actions are never clipped by the action map.
    pub fn input_bounds(&self) -> (f64, f64) {
        match self.action_mode {
            ActionMode::Relative => {
                let h = self.hover_input();
                (
                    self.u_min.max(h * (1.0 - self.action_scale)),
                    self.u_max.min(h * (1.0 + self.action_scale)),
                )
            }
            ActionMode::Normalized | ActionMode::Raw => (self.u_min, self.u_max),
        }
    }

    /// Check every setting; returns the first problem found.
    pub fn validate(&self) -> Result<()> {
        self.params.validate()?;
        if let Task::Track(spec) = &self.task {
            spec.validate()?;
        }
        if !(self.dt.is_finite() && self.dt > 0.0 && self.dt <= 10.0) {
            return Err(bad("dt", self.dt, "must be in (0, 10] s"));
        }
        if let Some(steps) = self.max_episode_steps {
            if steps == 0 || steps > MAX_EPISODE_STEPS_LIMIT {
                return Err(bad(
                    "max_episode_steps",
                    steps,
                    "must be in 1..=1e8 (None: never truncate)",
                ));
            }
        }
        if self.substeps == 0 || self.substeps > 10_000 {
            return Err(bad("substeps", self.substeps, "must be in 1..=10000"));
        }
        let o = &self.obstacles;
        if o.observe > 64 {
            return Err(bad("obstacles.observe", o.observe, "must be <= 64"));
        }
        if !(o.range.is_finite() && o.range > 0.0) {
            return Err(bad("obstacles.range", o.range, "must be finite and > 0"));
        }
        if !(o.start_clearance.is_finite() && o.start_clearance >= 0.0) {
            return Err(bad(
                "obstacles.start_clearance",
                o.start_clearance,
                "must be finite and >= 0",
            ));
        }
        let reach = ObstacleConstraints::default().reach;
        if !(o.expert_margin.is_finite() && (0.0..reach).contains(&o.expert_margin)) {
            return Err(bad(
                "obstacles.expert_margin",
                o.expert_margin,
                "must be finite, >= 0 and < 1.5 (the expert's reach)",
            ));
        }
        // Every source must build (a bad spec is an error here, not at a reset), and the
        // nominal start must be free.
        if let Some(scene) = o.scene.scene(&self.task.reference(), 0)? {
            let start = self.task.reference().sample(0.0).position;
            scene.check_free(&start, "task start")?;
        }
        if self.history > MAX_HISTORY {
            return Err(bad("history", self.history, "must be <= 64"));
        }
        if let Some(e) = &self.estimator {
            e.validate().map_err(|err| match err {
                NmpcError::InvalidSetting {
                    name,
                    value,
                    reason,
                } => bad(name, value, reason),
                _ => bad("estimator", e, "invalid observer settings"),
            })?;
        }
        if self.lookahead > 100 || self.lookahead_stride == 0 {
            return Err(bad(
                "lookahead",
                (self.lookahead, self.lookahead_stride),
                "lookahead must be <= 100 and lookahead_stride >= 1",
            ));
        }
        if let Some(sigma) = self
            .measurement_noise
            .iter()
            .find(|s| !(s.is_finite() && **s >= 0.0))
        {
            return Err(bad(
                "measurement_noise",
                sigma,
                "each σ must be finite and >= 0",
            ));
        }
        let hover = self.hover_input();
        if !(self.u_min.is_finite()
            && self.u_max.is_finite()
            && self.u_min < hover
            && hover < self.u_max)
        {
            return Err(bad(
                "u_min/u_max",
                (self.u_min, self.u_max),
                "must be finite with u_min < nominal hover input < u_max",
            ));
        }
        if !(self.action_scale.is_finite() && self.action_scale > 0.0 && self.action_scale <= 100.0)
        {
            return Err(bad(
                "action_scale",
                self.action_scale,
                "must be in (0, 100]",
            ));
        }
        if !(self.action_gain.is_finite() && self.action_gain > 0.0 && self.action_gain <= 1.0) {
            return Err(bad("action_gain", self.action_gain, "must be in (0, 1]"));
        }
        let r = &self.reward;
        let weights = r
            .q_position
            .iter()
            .chain(r.q_attitude.iter())
            .chain([&r.r_input, &r.scale])
            .chain([
                &r.alive,
                &r.w_position,
                &r.w_velocity,
                &r.w_attitude,
                &r.w_input,
            ]);
        if weights.clone().any(|w| !w.is_finite() || *w < 0.0) {
            return Err(bad(
                "reward",
                r,
                "weights and scale must be finite and >= 0",
            ));
        }
        if !(r.position_scale.is_finite() && r.position_scale > 0.0) {
            return Err(bad(
                "reward.position_scale",
                r.position_scale,
                "must be finite and > 0",
            ));
        }
        if !r.termination_penalty.is_finite() {
            return Err(bad(
                "reward.termination_penalty",
                r.termination_penalty,
                "must be finite",
            ));
        }
        let t = &self.termination;
        if !(t.max_tilt > 0.0 && t.max_tilt <= std::f64::consts::PI) {
            return Err(bad("termination.max_tilt", t.max_tilt, "must be in (0, π]"));
        }
        if t.max_position_error.is_nan() || t.max_position_error <= 0.0 {
            return Err(bad(
                "termination.max_position_error",
                t.max_position_error,
                "must be > 0 (may be infinite)",
            ));
        }
        let i = &self.init;
        if [i.position, i.attitude, i.velocity, i.rates]
            .iter()
            .any(|v| !v.is_finite() || *v < 0.0)
        {
            return Err(bad("init", i, "half-widths must be finite and >= 0"));
        }
        if !(0.0..=1.0).contains(&i.seed_start_probability) {
            return Err(bad(
                "init.seed_start_probability",
                i.seed_start_probability,
                "must be in [0, 1]",
            ));
        }
        let d = &self.disturbance;
        if let Some((t0, f)) = d.step {
            if !t0.is_finite() || f.iter().any(|v| !v.is_finite()) {
                return Err(bad(
                    "disturbance.step",
                    (t0, f),
                    "time and force must be finite",
                ));
            }
        }
        if let Some(w) = d.wind {
            check_range("disturbance.wind", w, 0.0)?;
        }
        if let Some(g) = d.gusts {
            if !(g.max_force.is_finite()
                && g.max_force >= 0.0
                && g.min_duration.is_finite()
                && g.min_duration >= self.dt.min(0.05)
                && g.max_duration.is_finite()
                && g.max_duration >= g.min_duration
                && (0.0..=1.0).contains(&g.calm_probability))
            {
                return Err(bad(
                    "disturbance.gusts",
                    g,
                    "need max_force >= 0, min(dt, 0.05) <= min_duration <= max_duration, \
                     calm_probability in [0, 1]",
                ));
            }
        }
        let dr = &self.randomization;
        check_range("randomization.mass", dr.mass, f64::MIN_POSITIVE)?;
        check_range("randomization.inertia", dr.inertia, f64::MIN_POSITIVE)?;
        check_range(
            "randomization.thrust_coeff",
            dr.thrust_coeff,
            f64::MIN_POSITIVE,
        )?;
        check_range("randomization.drag_coeff", dr.drag_coeff, 0.0)?;
        if self.parallel_threshold == 0 {
            return Err(bad("parallel_threshold", 0, "must be >= 1"));
        }
        self.swarm.validate(matches!(self.task, Task::Track(_)))?;
        // Checked last: the capacity is only meaningful once the gust settings are valid.
        if self.gust_capacity() > MAX_GUST_SEGMENTS {
            return Err(bad(
                "disturbance.gusts.min_duration",
                self.gust_capacity(),
                "the episode would need more than 1e6 gust segments per env",
            ));
        }
        Ok(())
    }

    /// Episode horizon [s] that the gust schedule covers (the truncation time, or
    /// [`DEFAULT_MAX_EPISODE_STEPS`] control periods when episodes are never truncated); the last
    /// segment holds after it.
    pub fn gust_horizon(&self) -> f64 {
        let steps = self.max_episode_steps.unwrap_or(DEFAULT_MAX_EPISODE_STEPS);
        steps as f64 * self.dt
    }

    /// Steps left after step `k` for the termination penalty: `max(max_episode_steps − k, 1)`,
    /// and 1 without a limit.
    pub fn remaining_steps(&self, k: u32) -> u32 {
        self.max_episode_steps
            .map_or(1, |limit| limit.saturating_sub(k).max(1))
    }

    /// Capacity of one env's gust schedule (bounded by [`MAX_GUST_SEGMENTS`] in `validate`).
    pub fn gust_capacity(&self) -> usize {
        match self.disturbance.gusts {
            Some(g) => ((self.gust_horizon() / g.min_duration).ceil() as usize).saturating_add(2),
            None => 0,
        }
    }
}
