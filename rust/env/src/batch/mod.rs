//! [`BatchEnv`]: `n` independent quadcopter environments stepped together on contiguous buffers.

use quadnmpc_nmpc::estimator::DisturbanceEstimator;
use quadnmpc_plant::{simd, QuadParams, State, NX};
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::{AutoresetMode, EnvConfig};
use crate::error::{EnvError, Result};

/// Number of action components (one per rotor).
pub const NA: usize = 4;
/// Number of per-step cost terms in [`BatchEnv::costs`]: position, attitude, input (unscaled
/// reward costs), then the safety cost (1 on a step that ends in collision, else 0: the
/// Safety-Gymnasium `cost` convention) and the clearance to the nearest obstacle surface [m]
/// (+∞ without obstacles).
pub const NCOST: usize = 5;
/// Index of the safety cost in a row of [`BatchEnv::costs`].
pub const COST_SAFETY: usize = 3;
/// Index of the clearance in a row of [`BatchEnv::costs`].
pub const COST_CLEARANCE: usize = 4;
/// Number of signed, scaled reward terms in [`BatchEnv::reward_terms`]: position, attitude,
/// input, termination, velocity, alive (the last two are zero with `RewardKind::Cost`). They
/// sum to the reward exactly, added in this order.
pub const NREWARD: usize = 6;
/// Largest magnitude of an observation entry [f32] and of a cost term: a finite state beyond it
/// ends the episode with [`DoneReason::Overflow`].
const F32_CAP: f64 = f32::MAX as f64;
/// Time tolerance [s] when comparing the episode time with disturbance switching times.
const TIME_EPS: f64 = 1e-9;

/// Why a sub-environment's episode ended in its last step (or [`DoneReason::None`]).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    bytemuck::NoUninit,
    bytemuck::CheckedBitPattern,
)]
#[repr(u8)]
pub enum DoneReason {
    /// The episode goes on.
    #[default]
    None = 0,
    /// Terminated: the integrated state was NaN or infinite (the state is left at its last
    /// finite value).
    NonFinite = 1,
    /// Terminated: tilt `acos(cos φ cos θ)` above [`crate::TerminationConfig::max_tilt`].
    Tilt = 2,
    /// Terminated: distance to the reference above
    /// [`crate::TerminationConfig::max_position_error`].
    PositionError = 3,
    /// Terminated: the state is finite but its observation or a cost term does not fit in
    /// float32 (e.g. after an oversized `dt`); the observation is saturated at ±`f32::MAX` and
    /// the cost terms at `f32::MAX`, so observation and reward stay finite.
    Overflow = 4,
    /// Truncated: the episode reached [`crate::EnvConfig::max_episode_steps`].
    TimeLimit = 5,
    /// Terminated: the vehicle touched an obstacle (clearance < 0), with
    /// [`crate::ObstacleConfig::terminate_on_collision`], or another vehicle of its world, with
    /// [`crate::SwarmConfig::terminate_on_collision`].
    Collision = 6,
    /// Truncated: another vehicle of the world was terminated in this step and
    /// [`crate::SwarmConfig::end`] is [`crate::EndScope::World`]: the world's episode ends.
    Partner = 7,
}

impl DoneReason {
    /// Every reason, in discriminant order.
    pub const ALL: [DoneReason; 8] = [
        Self::None,
        Self::NonFinite,
        Self::Tilt,
        Self::PositionError,
        Self::Overflow,
        Self::TimeLimit,
        Self::Collision,
        Self::Partner,
    ];

    /// Short name (`"none"`, `"non_finite"`, `"tilt"`, `"position_error"`, `"overflow"`,
    /// `"time_limit"`, `"collision"`, `"partner"`).
    pub fn name(&self) -> &'static str {
        match self {
            Self::None => "none",
            Self::NonFinite => "non_finite",
            Self::Tilt => "tilt",
            Self::PositionError => "position_error",
            Self::Overflow => "overflow",
            Self::TimeLimit => "time_limit",
            Self::Collision => "collision",
            Self::Partner => "partner",
        }
    }

    /// True for the reasons that terminate an episode (not `None`, `TimeLimit` or `Partner`).
    pub fn terminates(&self) -> bool {
        !matches!(self, Self::None | Self::TimeLimit | Self::Partner)
    }
}

/// One segment of a gust schedule: from `t_start` [s] the force [N] applies.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
struct Gust {
    t_start: f64,
    force: [f64; 3],
}

/// Per-env data that is not part of the exchanged buffers.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Slot {
    rng: Xoshiro256PlusPlus,
    params: QuadParams,
    /// Reference time at episode time 0 [s].
    phase: f64,
    wind: [f64; 3],
    gusts: Vec<Gust>,
    gust_cursor: usize,
    /// NEXT_STEP: the next step resets this env.
    needs_reset: bool,
    /// Has been reset at least once.
    ready: bool,
    /// Number of resets so far (tells the expert when to forget its warm start).
    episode: u64,
    /// This episode's obstacles (None without [`crate::ObstacleConfig::scene`]).
    #[serde(default)]
    scene: Option<quadnmpc_plant::Scene>,
    /// This episode's reference (None: the task's; [`crate::Task::Track`] draws one per
    /// episode).
    #[serde(default, with = "episode_reference_serde")]
    reference: Option<quadnmpc_plant::Reference>,
    /// Index of the vehicle in its world ([`crate::SwarmConfig::vehicles`]).
    #[serde(default)]
    vehicle: u32,
    /// The vehicle left its world's episode ([`crate::EndScope::Vehicle`]): it is no longer
    /// stepped until the world resets.
    #[serde(default)]
    departed: bool,
    /// The disturbance observer of [`crate::EnvConfig::estimator`] (None without one, and
    /// before the first reset).
    #[serde(default)]
    observer: Option<Box<Observer>>,
}

/// An env's disturbance observer ([`crate::EnvConfig::estimator`]), the state it last
/// measured, and what its last update started from (so that [`BatchEnv::set_state`] can
/// re-take that update against the state given).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Observer {
    estimator: DisturbanceEstimator,
    /// The last observation's state (measurement noise included).
    measured: [f64; NX],
    /// The observer before its last update, the state measured before that step and the
    /// input applied in it (the start's values before the first step).
    before: DisturbanceEstimator,
    measured_before: [f64; NX],
    input: [f64; NA],
}

impl Observer {
    fn new(settings: &quadnmpc_nmpc::EstimatorSettings, measured: [f64; NX]) -> Self {
        let estimator = DisturbanceEstimator::new(settings.clone());
        Self {
            before: estimator.clone(),
            estimator,
            measured,
            measured_before: measured,
            input: [0.0; NA],
        }
    }

    /// Forget every update: a fresh estimate at the measured start `measured`.
    fn restart(&mut self, measured: [f64; NX]) {
        self.estimator.reset();
        self.before.clone_from(&self.estimator);
        self.measured = measured;
        self.measured_before = measured;
        self.input = [0.0; NA];
    }
}

/// A slot's own reference serialized as its [`crate::Task`] (every reference a track task
/// draws is one).
mod episode_reference_serde {
    use crate::config::Task;
    use quadnmpc_plant::Reference;
    use serde::{de::Error, Deserialize, Deserializer, Serialize, Serializer};

    pub(super) fn serialize<S: Serializer>(r: &Option<Reference>, s: S) -> Result<S::Ok, S::Error> {
        r.as_ref().map(Task::of_reference).serialize(s)
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<Reference>, D::Error> {
        match Option::<Option<Task>>::deserialize(d)? {
            None => Ok(None),
            Some(None) => Err(D::Error::custom("an episode reference no task names")),
            Some(Some(task)) => Ok(Some(task.reference())),
        }
    }
}

/// Uniform draw in `[0, 1)` with 53 random bits.
#[inline]
fn unit(rng: &mut Xoshiro256PlusPlus) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Uniform draw in `[lo, hi)`.
#[inline]
fn uniform(rng: &mut Xoshiro256PlusPlus, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * unit(rng)
}

/// A zero-filled buffer of `len` values, or [`EnvError::OutOfMemory`] if the allocator refuses.
fn try_filled<T: Clone>(what: &'static str, len: usize, value: T) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len)
        .map_err(|_| EnvError::OutOfMemory {
            what,
            bytes: len.saturating_mul(std::mem::size_of::<T>()),
        })?;
    v.resize(len, value);
    Ok(v)
}

/// `gusts` with room for `cap` segments in all (reserved fallibly: reset never allocates).
fn reserve_gusts(mut gusts: Vec<Gust>, cap: usize) -> Result<Vec<Gust>> {
    let more = cap.saturating_sub(gusts.len());
    gusts
        .try_reserve_exact(more)
        .map_err(|_| EnvError::OutOfMemory {
            what: "gust schedules",
            bytes: more.saturating_mul(std::mem::size_of::<Gust>()),
        })?;
    Ok(gusts)
}

mod buffers;
mod ctx;
mod world;

use buffers::{par_optional_rows, Row};
pub use buffers::{StepBuffers, StepRowsMut, StepView};
use ctx::Ctx;

/// One group of envs of the physics pass: slots, actions, times, states, next states.
type PhysicsGroup<'a> = (
    (&'a mut [Slot], &'a [f32]),
    (&'a [f64], (&'a [f64], &'a mut [f64])),
);

/// `n` quadcopter environments on contiguous row-major buffers ([`StepBuffers`]).
///
/// [`BatchEnv::step`] writes the buffers in place and allocates nothing; every buffer is
/// reserved fallibly at construction, so an oversized batch is [`EnvError::OutOfMemory`], never
/// an abort.
///
/// Randomness: each env owns a xoshiro256++ generator, seeded by [`BatchEnv::seed`]; every reset
/// draws, in order, the parameter factors (if domain randomisation is on), the phase and the
/// initial-state offsets (if `init.randomize`), the wind and the gust schedule. So env `i` of a
/// batch and a single env seeded alike produce identical episodes.
///
/// The whole batch (configuration, buffers, generators, schedules) is `Serialize` /
/// `Deserialize`: a deserialized copy steps exactly as the original would.
///
/// ```
/// use quadnmpc_env::{BatchEnv, EnvConfig};
/// let mut env = BatchEnv::new(EnvConfig::default(), 3).unwrap();
/// env.seed(&[1, 2, 3]).unwrap();
/// env.reset(None).unwrap();
/// env.step(&[0.0; 12]).unwrap(); // action 0 = hover input on every rotor
/// // From X(0) = 0 the hover input keeps the vehicle at rest.
/// approx::assert_abs_diff_eq!(env.states()[2], 0.0, epsilon = 1e-12);
/// assert!(env.terminated().iter().all(|t| !t));
/// ```
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(try_from = "Snapshot", into = "Snapshot")]
pub struct BatchEnv {
    ctx: Ctx,
    n: usize,
    slots: Vec<Slot>,
    cur: StepBuffers,
    /// Terminal rows of the last SAME_STEP step (empty in the other autoreset modes).
    fin: StepBuffers,
    /// The states after the physics pass of a step (scratch, `[n, 12]`; not serialized).
    next: Vec<f64>,
}

/// The serialized form of a [`BatchEnv`] (its derived constants are rebuilt on load).
#[derive(Serialize, Deserialize)]
struct Snapshot {
    cfg: EnvConfig,
    n: usize,
    slots: Vec<Slot>,
    cur: StepBuffers,
    fin: StepBuffers,
}

impl From<BatchEnv> for Snapshot {
    fn from(e: BatchEnv) -> Self {
        Self {
            cfg: e.ctx.cfg,
            n: e.n,
            slots: e.slots,
            cur: e.cur,
            fin: e.fin,
        }
    }
}

impl TryFrom<Snapshot> for BatchEnv {
    type Error = EnvError;

    /// Check that a deserialized batch is consistent (so that no later call can index out of
    /// bounds), then rebuild its derived constants.
    fn try_from(s: Snapshot) -> Result<Self> {
        s.cfg.validate()?;
        let d = s.cfg.obs_dim();
        let m = s.cfg.swarm.vehicles;
        let consistent = (1..=MAX_ENVS).contains(&s.n)
            && s.n.is_multiple_of(m)
            && s.slots.len() == s.n
            && s.slots
                .iter()
                .enumerate()
                .all(|(i, sl)| sl.vehicle as usize == i % m)
            && s.cur.has_rows(s.n, d)
            && (s.fin.has_rows(s.n, d) || s.fin.has_rows(0, d))
            && s.slots
                .iter()
                .all(|sl| sl.gusts.is_empty() || sl.gust_cursor < sl.gusts.len())
            // Each observer runs the configuration's settings (a snapshot's own copies are
            // not trusted: an out-of-domain one could not be stepped).
            && s.slots.iter().all(|sl| match (&sl.observer, &s.cfg.estimator) {
                (None, _) => true,
                (Some(o), Some(e)) => o.estimator.settings() == e && o.before.settings() == e,
                (Some(_), None) => false,
            });
        if !consistent {
            return Err(EnvError::InvalidConfig {
                name: "snapshot",
                value: format!("{} envs", s.n),
                reason: "buffers, slots and configuration do not agree",
            });
        }
        let ctx = Ctx::new(s.cfg);
        let mut slots = s.slots;
        for slot in &mut slots {
            let gusts = std::mem::take(&mut slot.gusts);
            slot.gusts = reserve_gusts(gusts, ctx.gust_cap)?;
        }
        Ok(Self {
            ctx,
            n: s.n,
            slots,
            cur: s.cur,
            fin: s.fin,
            next: Vec::new(),
        })
    }
}

/// Largest batch [`BatchEnv::new`] accepts (2²⁴ envs, ≈ 3 GiB of state and observation buffers).
pub const MAX_ENVS: usize = 1 << 24;

impl BatchEnv {
    /// A batch of `n ≥ 1` environments with a validated configuration. Every env's RNG starts
    /// from seed `i`; call [`BatchEnv::seed`] and then [`BatchEnv::reset`] before stepping.
    ///
    /// # Errors
    /// [`EnvError::InvalidConfig`] for a bad setting or `n` outside `1..=`[`MAX_ENVS`],
    /// [`EnvError::OutOfMemory`] if the buffers cannot be allocated.
    pub fn new(cfg: EnvConfig, n: usize) -> Result<Self> {
        cfg.validate()?;
        if n == 0 || n > MAX_ENVS {
            return Err(EnvError::InvalidConfig {
                name: "num_envs",
                value: n.to_string(),
                reason: "must be in 1..=16777216",
            });
        }
        if !n.is_multiple_of(cfg.swarm.vehicles) {
            return Err(EnvError::InvalidConfig {
                name: "num_envs",
                value: n.to_string(),
                reason: "must be a multiple of swarm.vehicles (one row per vehicle)",
            });
        }
        let ctx = Ctx::new(cfg);
        let d = ctx.obs_dim;
        let cap = ctx.gust_cap;
        let mut slots = Vec::new();
        slots
            .try_reserve_exact(n)
            .map_err(|_| EnvError::OutOfMemory {
                what: "env slots",
                bytes: n.saturating_mul(std::mem::size_of::<Slot>()),
            })?;
        for i in 0..n {
            slots.push(Slot {
                rng: Xoshiro256PlusPlus::seed_from_u64(i as u64),
                params: ctx.cfg.params,
                phase: 0.0,
                wind: [0.0; 3],
                gusts: reserve_gusts(Vec::new(), cap)?,
                gust_cursor: 0,
                needs_reset: false,
                ready: false,
                episode: 0,
                scene: None,
                reference: None,
                vehicle: (i % ctx.cfg.swarm.vehicles) as u32,
                departed: false,
                observer: None,
            });
        }
        let cur = StepBuffers::new(n, d)?;
        let fin = if ctx.cfg.autoreset == AutoresetMode::SameStep {
            StepBuffers::new(n, d)?
        } else {
            StepBuffers::default()
        };
        Ok(Self {
            n,
            slots,
            cur,
            fin,
            ctx,
            next: Vec::new(),
        })
    }

    /// Number of environments.
    pub fn num_envs(&self) -> usize {
        self.n
    }

    /// Length of one observation row (`12 + 3K`).
    pub fn obs_dim(&self) -> usize {
        self.ctx.obs_dim
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.ctx.cfg
    }

    /// Change the autoreset mode (pending NEXT_STEP resets are dropped).
    ///
    /// # Errors
    /// [`EnvError::OutOfMemory`] if SAME_STEP's terminal buffers cannot be allocated (nothing
    /// changes then).
    pub fn set_autoreset(&mut self, mode: AutoresetMode) -> Result<()> {
        if mode == AutoresetMode::SameStep && !self.fin.has_rows(self.n, self.ctx.obs_dim) {
            self.fin = StepBuffers::new(self.n, self.ctx.obs_dim)?;
        } else if mode != AutoresetMode::SameStep {
            self.fin = StepBuffers::default();
        }
        self.ctx.cfg.autoreset = mode;
        self.slots.iter_mut().for_each(|s| s.needs_reset = false);
        Ok(())
    }

    /// Change the episode length (`None`: never truncate). It applies to the running episodes
    /// (truncation and termination penalty) and to the gust schedules drawn from the next reset.
    ///
    /// # Errors
    /// [`EnvError::InvalidConfig`] as [`EnvConfig::validate`], [`EnvError::OutOfMemory`] if the
    /// longer gust schedules cannot be reserved; nothing changes then.
    pub fn set_max_episode_steps(&mut self, limit: Option<u32>) -> Result<()> {
        let mut cfg = self.ctx.cfg.clone();
        cfg.max_episode_steps = limit;
        cfg.validate()?;
        let cap = cfg.gust_capacity();
        for slot in &mut self.slots {
            let gusts = std::mem::take(&mut slot.gusts);
            slot.gusts = reserve_gusts(gusts, cap)?;
        }
        self.ctx = Ctx::new(cfg);
        Ok(())
    }

    /// Seed every env's generator: `seeds` has length `n`. Takes effect at the next reset.
    pub fn seed(&mut self, seeds: &[u64]) -> Result<()> {
        if seeds.len() != self.n {
            return Err(shape("seeds", format!("[{}]", self.n), seeds.len()));
        }
        for (slot, &s) in self.slots.iter_mut().zip(seeds) {
            slot.rng = Xoshiro256PlusPlus::seed_from_u64(s);
        }
        Ok(())
    }

    /// Seed env `i`'s generator.
    pub fn seed_env(&mut self, i: usize, seed: u64) -> Result<()> {
        self.check_index(i)?;
        self.slots[i].rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        Ok(())
    }

    /// Reset the envs where `mask` is true (all if `None`), continuing each one's RNG stream.
    pub fn reset(&mut self, mask: Option<&[bool]>) -> Result<()> {
        if let Some(m) = mask {
            if m.len() != self.n {
                return Err(shape("reset_mask", format!("[{}]", self.n), m.len()));
            }
        }
        let d = self.ctx.obs_dim;
        let m = self.ctx.cfg.swarm.vehicles;
        if m > 1 {
            if let Some(w) = mask.and_then(|k| k.chunks(m).position(|w| w.contains(&!w[0]))) {
                return Err(EnvError::InvalidConfig {
                    name: "reset_mask",
                    value: format!("world {w}"),
                    reason: "a world resets as a whole: its vehicles' entries must agree",
                });
            }
            for w in 0..self.n / m {
                if mask.is_some_and(|k| !k[w * m]) {
                    continue;
                }
                let mut rows = self.cur.rows_mut().into_range(w * m, m, d);
                let slots = &mut self.slots[w * m..(w + 1) * m];
                self.ctx.reset_world(slots, &mut rows);
            }
            return Ok(());
        }
        for i in 0..self.n {
            if mask.is_some_and(|m| !m[i]) {
                continue;
            }
            let mut row = self.cur.rows_mut().into_row(i, d);
            self.ctx.reset_one(&mut self.slots[i], &mut row, None);
        }
        Ok(())
    }

    /// Step every env with `actions` (`[n, 4]`, row-major).
    ///
    /// Actions are checked first (length, finiteness); on error nothing changes. In
    /// [`ActionMode::Normalized`] each component is clipped to [−1, 1] and mapped per rotor,
    /// piecewise linearly, onto `[u_min, hover, u_max]`; in [`ActionMode::Raw`] it is clipped to
    /// `[u_min, u_max]`. The plant advances by `dt` with the input and the disturbance force held,
    /// then the observation, reward terms, termination, truncation and, per the autoreset mode, a
    /// reset are computed. Batches of at least `parallel_threshold` envs run on rayon's threads.
    pub fn step(&mut self, actions: &[f32]) -> Result<()> {
        self.check_step(actions)?;
        self.step_rows(actions, None, None);
        Ok(())
    }

    /// [`BatchEnv::step`], then each env's new rows are also copied into `out` and, with
    /// [`AutoresetMode::SameStep`], its terminal rows (stale for envs that did not end, as in
    /// [`BatchEnv::terminal`]) into `terminal_out`, row by row on the thread that stepped it.
    ///
    /// Afterwards `out` holds what `current().view()` holds (and `terminal_out` what
    /// `terminal().view()` holds), without a second pass over the buffers. The shapes of `out` and
    /// `terminal_out` are checked with the actions; on error nothing changes.
    pub fn step_into(
        &mut self,
        actions: &[f32],
        out: StepRowsMut<'_>,
        terminal_out: Option<StepRowsMut<'_>>,
    ) -> Result<()> {
        self.check_step(actions)?;
        let (n, d) = (self.n, self.ctx.obs_dim);
        if !out.view().has_rows(n, d) {
            return Err(shape("out", format!("{n} rows"), out.view().len()));
        }
        match (&terminal_out, self.terminal().is_some()) {
            (Some(t), true) if !t.view().has_rows(n, d) => {
                return Err(shape("terminal_out", format!("{n} rows"), t.view().len()));
            }
            (Some(_), false) => {
                return Err(EnvError::State(
                    "terminal_out is only written with autoreset_mode SAME_STEP",
                ));
            }
            _ => {}
        }
        self.step_rows(actions, Some(out), terminal_out);
        Ok(())
    }

    /// Check `actions` and the batch as [`BatchEnv::step`] does, changing nothing.
    pub fn check_step(&self, actions: &[f32]) -> Result<()> {
        if actions.len() != self.n * NA {
            return Err(shape("action", format!("[{}, 4]", self.n), actions.len()));
        }
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction {
                env: k / NA,
                component: k % NA,
                value: actions[k],
            });
        }
        if self.slots.iter().any(|s| !s.ready) {
            return Err(EnvError::State("step() called before reset()"));
        }
        Ok(())
    }

    /// Step every env (checked inputs), copying rows into the mirrors that are given.
    fn step_rows(
        &mut self,
        actions: &[f32],
        mut out: Option<StepRowsMut<'_>>,
        mut terminal_out: Option<StepRowsMut<'_>>,
    ) {
        let ctx = &self.ctx;
        let (n, d) = (self.n, ctx.obs_dim);
        let same_step = self.fin.has_rows(n, d);
        let fin = same_step.then(|| self.fin.rows_mut());
        let terminal_out = terminal_out.take().filter(|_| same_step);
        let step = |slot: &mut Slot,
                    a: &[f32],
                    next: &[f64],
                    mut row: Row<'_>,
                    mut fin: Option<Row<'_>>,
                    out: Option<Row<'_>>,
                    tout: Option<Row<'_>>| {
            ctx.step_one(slot, a, &mut row, fin.as_mut(), Some(next));
            if let Some(mut o) = out {
                o.copy_from(&row);
            }
            if let (Some(mut t), Some(f)) = (tout, fin) {
                t.copy_from(&f);
            }
        };
        let m = ctx.cfg.swarm.vehicles;
        if m > 1 {
            let rows = self.cur.rows_mut();
            step_worlds(ctx, &mut self.slots, actions, rows, fin, out, terminal_out);
            return;
        }
        // The physics first, `LANES` envs at a time on the lane kernel; then each env's step
        // from its next state.
        let next = &mut self.next;
        next.resize(n * NX, 0.0);
        let lanes = simd::LANES;
        let (states, times) = (&self.cur.states, &self.cur.times);
        let physics = |((slots, a), (t, (x, nx))): PhysicsGroup<'_>| {
            ctx.physics_group(slots, a, t, x, nx);
        };
        if n >= ctx.cfg.parallel_threshold {
            (
                (
                    self.slots.par_chunks_mut(lanes),
                    actions.par_chunks(lanes * NA),
                ),
                (
                    times.par_chunks(lanes),
                    (
                        states.par_chunks(lanes * NX),
                        next.par_chunks_mut(lanes * NX),
                    ),
                ),
            )
                .into_par_iter()
                .with_min_len(16)
                .for_each(physics);
        } else {
            self.slots
                .chunks_mut(lanes)
                .zip(actions.chunks(lanes * NA))
                .zip(
                    times
                        .chunks(lanes)
                        .zip(states.chunks(lanes * NX).zip(next.chunks_mut(lanes * NX))),
                )
                .for_each(physics);
        }
        let next = &self.next;
        if n >= ctx.cfg.parallel_threshold {
            (
                (
                    self.slots.par_iter_mut(),
                    actions.par_chunks(NA),
                    next.par_chunks(NX),
                    self.cur.rows_mut().into_par_rows(d),
                ),
                (
                    par_optional_rows(fin, n, d),
                    par_optional_rows(out.take(), n, d),
                    par_optional_rows(terminal_out, n, d),
                ),
            )
                .into_par_iter()
                .with_min_len(64)
                .for_each(|((slot, a, next, row), (fin, out, tout))| {
                    step(slot, a, next, row, fin, out, tout)
                });
        } else {
            let mut fin = fin;
            let mut terminal_out = terminal_out;
            for i in 0..n {
                step(
                    &mut self.slots[i],
                    &actions[i * NA..(i + 1) * NA],
                    &next[i * NX..(i + 1) * NX],
                    self.cur.rows_mut().into_row(i, d),
                    fin.as_mut().map(|f| f.reborrow().into_row(i, d)),
                    out.as_mut().map(|o| o.reborrow().into_row(i, d)),
                    terminal_out.as_mut().map(|t| t.reborrow().into_row(i, d)),
                );
            }
        }
    }

    /// The last step's rows of every env (after a SAME_STEP autoreset: the reset rows).
    pub fn current(&self) -> &StepBuffers {
        &self.cur
    }

    /// With [`AutoresetMode::SameStep`], the terminal rows of the envs that ended in the last
    /// step (rows of other envs are stale); `None` in the other modes.
    pub fn terminal(&self) -> Option<&StepBuffers> {
        self.fin
            .has_rows(self.n, self.ctx.obs_dim)
            .then_some(&self.fin)
    }

    /// States `[n, 12]` (see [`StepBuffers::states`]).
    pub fn states(&self) -> &[f64] {
        &self.cur.states
    }

    /// Observations `[n, obs_dim]` (after a SAME_STEP autoreset: the reset observation).
    pub fn observations(&self) -> &[f32] {
        &self.cur.obs
    }

    /// Terminal observations `[n, obs_dim]` of the envs that ended in the last SAME_STEP step
    /// (rows of other envs are stale; empty in the other autoreset modes).
    pub fn final_observations(&self) -> &[f32] {
        &self.fin.obs
    }

    /// Terminal states `[n, 12]` of the envs that ended in the last SAME_STEP step (rows of other
    /// envs are stale; empty in the other autoreset modes).
    pub fn final_states(&self) -> &[f64] {
        &self.fin.states
    }

    /// Rewards `[n]` of the last step.
    pub fn rewards(&self) -> &[f64] {
        &self.cur.rewards
    }

    /// Signed, scaled reward terms `[n, 4]` of the last step (see [`StepBuffers::reward_terms`]).
    pub fn reward_terms(&self) -> &[f64] {
        &self.cur.reward_terms
    }

    /// Termination flags `[n]` of the last step.
    pub fn terminated(&self) -> &[bool] {
        &self.cur.terminated
    }

    /// Truncation flags `[n]` of the last step.
    pub fn truncated(&self) -> &[bool] {
        &self.cur.truncated
    }

    /// Episode time `[n]` [s] (after a SAME_STEP autoreset: 0).
    pub fn times(&self) -> &[f64] {
        &self.cur.times
    }

    /// Steps taken in the current episode `[n]`.
    pub fn step_counts(&self) -> &[u32] {
        &self.cur.steps
    }

    /// Unscaled cost terms `[n, 3]` of the last step: `e_pᵀQ_p e_p`, `e_aᵀQ_a e_a`, `r·UᵀU`.
    pub fn costs(&self) -> &[f64] {
        &self.cur.costs
    }

    /// Rotor inputs `[n, 4]` [rad²/s²] applied in the last step (after clipping).
    pub fn inputs(&self) -> &[f64] {
        &self.cur.inputs
    }

    /// The obstacles of env `i`'s episode (None without [`crate::ObstacleConfig::scene`]).
    ///
    /// # Errors
    /// [`EnvError::Index`] for `i >= num_envs`.
    pub fn scene(&self, i: usize) -> Result<Option<&quadnmpc_plant::Scene>> {
        self.slots
            .get(i)
            .map(|s| s.scene.as_ref())
            .ok_or(EnvError::Index {
                index: i,
                n: self.n,
            })
    }

    /// Why env `i`'s episode ended in its last step.
    pub fn done_reason(&self, i: usize) -> Result<DoneReason> {
        self.check_index(i)?;
        Ok(self.cur.reasons[i])
    }

    /// Whether vehicle `i` has left its world's episode ([`crate::EndScope::Vehicle`]; always
    /// false with one vehicle per world).
    pub fn departed(&self, i: usize) -> Result<bool> {
        self.check_index(i)?;
        Ok(self.slots[i].departed)
    }

    /// Whether env `i` will be reset by the next step (NEXT_STEP mode).
    pub fn pending_reset(&self, i: usize) -> Result<bool> {
        self.check_index(i)?;
        Ok(self.slots[i].needs_reset)
    }

    /// Number of resets of env `i` so far (0 before the first).
    pub fn episode(&self, i: usize) -> Result<u64> {
        self.check_index(i)?;
        Ok(self.slots[i].episode)
    }

    /// True once every env has been reset at least once.
    pub fn is_ready(&self) -> bool {
        self.slots.iter().all(|s| s.ready)
    }

    /// The task's reference trajectory (in reference time `phase + t`); for
    /// [`crate::Task::Track`] the reference before any reset (each episode's own is
    /// [`BatchEnv::episode_reference`]).
    pub fn reference(&self) -> &quadnmpc_plant::Reference {
        &self.ctx.reference
    }

    /// The reference env `i`'s current episode flies (in reference time `phase + t`): the
    /// task's, or the one a [`crate::Task::Track`] task drew at its last reset.
    pub fn episode_reference(&self, i: usize) -> Result<&quadnmpc_plant::Reference> {
        self.check_index(i)?;
        Ok(ctx::episode_reference(
            &self.ctx,
            &self.slots[i].reference,
            self.slots[i].vehicle,
        ))
    }

    /// Parameters of env `i`'s current episode (after domain randomisation).
    pub fn params(&self, i: usize) -> Result<QuadParams> {
        self.check_index(i)?;
        Ok(self.slots[i].params)
    }

    /// Trajectory phase of env `i` [s]: the reference time at episode time 0.
    pub fn phase(&self, i: usize) -> Result<f64> {
        self.check_index(i)?;
        Ok(self.slots[i].phase)
    }

    /// The 12-state reference of env `i` at episode time `t` [s] (the seed's attitude reference:
    /// zero roll, pitch and rates, yaw of the task).
    pub fn reference_state_at(&self, i: usize, t: f64) -> Result<State> {
        Ok(self.episode_reference(i)?.state(
            self.slots[i].phase + t,
            quadnmpc_plant::AttitudeRef::Zero,
            &self.ctx.cfg.params,
        ))
    }

    /// The reference of env `i` at its current time.
    pub fn reference_state(&self, i: usize) -> Result<State> {
        self.check_index(i)?;
        self.reference_state_at(i, self.cur.times[i])
    }

    /// 12-state references `[n, 12]` of every env at its current time (see
    /// [`StepBuffers::reference_states`]).
    pub fn reference_states(&self) -> &[f64] {
        &self.cur.refs
    }

    /// External force [N] (inertial frame) acting on env `i` during its next step.
    pub fn disturbance_force(&self, i: usize) -> Result<[f64; 3]> {
        self.check_index(i)?;
        let f = self.ctx.force_of(&self.slots[i], self.cur.times[i]);
        Ok([f.x, f.y, f.z])
    }

    /// Overwrite env `i`'s state (12 finite values) and recompute its observation. As the
    /// history's newest change, the estimate of [`crate::EnvConfig::estimator`] is re-taken:
    /// after a step, the observer's update of that step is redone as if `x` had been measured
    /// after it (so a caller that steps the env's own model and then sets the true state, as a
    /// controller flown on another plant does, gets the true state's estimate); at an
    /// episode's start the estimate stays zero.
    ///
    /// # Errors
    /// [`EnvError::Shape`] / [`EnvError::Plant`] (non-finite) for a bad state, and
    /// [`EnvError::InvalidConfig`] for a state whose observation does not fit in float32; the
    /// env is unchanged then.
    pub fn set_state(&mut self, i: usize, x: &[f64]) -> Result<()> {
        self.check_index(i)?;
        if x.len() != NX {
            return Err(shape("state", "[12]".into(), x.len()));
        }
        quadnmpc_plant::error::ensure_finite("state", x)?;
        let d = self.ctx.obs_dim;
        // The row's own obstacle and history entries are kept, then updated below.
        let mut obs = self.cur.obs[i * d..(i + 1) * d].to_vec();
        let mut refx = [0.0; NX];
        let phase = self.slots[i].phase;
        let reference =
            ctx::episode_reference(&self.ctx, &self.slots[i].reference, self.slots[i].vehicle);
        if !self
            .ctx
            .write_obs(reference, x, phase, self.cur.times[i], &mut obs, &mut refx)
        {
            return Err(EnvError::InvalidConfig {
                name: "state",
                value: format!("{x:?}"),
                reason: "its observation does not fit in float32 (|entries| < 3.4e38)",
            });
        }
        let clearance = self.ctx.sense(self.slots[i].scene.as_ref(), x, &mut obs);
        let at = self.ctx.history_at;
        if self.ctx.cfg.history > 0 && self.cur.steps[i] > 0 {
            // The newest step's change is re-taken against the state given: the change from
            // the observation before that step to this one.
            let old = &self.cur.obs[i * d..i * d + 12];
            for k in 0..12 {
                let moved = ctx::delta(obs[k], old[k]);
                obs[at + 4 + k] = ctx::delta(obs[at + 4 + k] + moved, 0.0);
            }
        }
        // The last step's observer update is re-taken against the state given.
        self.ctx
            .remeasure(&mut self.slots[i], self.cur.steps[i], x, &mut obs);
        let row = self.cur.rows_mut().into_row(i, d);
        row.x.copy_from_slice(x);
        row.obs.copy_from_slice(&obs);
        row.refx.copy_from_slice(&refx);
        row.costs[COST_CLEARANCE] = clearance;
        let m = self.ctx.cfg.swarm.vehicles;
        if m > 1 {
            // The world's clearances and neighbour entries at the new state.
            let w = i / m;
            let mut rows = self.cur.rows_mut().into_range(w * m, m, d);
            let slots = &self.slots[w * m..(w + 1) * m];
            for (j, slot) in slots.iter().enumerate() {
                let row = rows.reborrow().into_row(j, d);
                row.costs[COST_CLEARANCE] = self.ctx.sense(slot.scene.as_ref(), row.x, row.obs);
            }
            self.ctx.couple(slots, &mut rows);
        }
        Ok(())
    }

    /// Map one action row (4 values) onto rotor inputs [rad²/s²], as [`BatchEnv::step`] does.
    pub fn action_to_input(&self, action: &[f32; 4]) -> [f64; 4] {
        let u = self.ctx.input_of(action);
        [u[0], u[1], u[2], u[3]]
    }

    /// Map rotor inputs [rad²/s²] onto the action space (the inverse of
    /// [`BatchEnv::action_to_input`] on `[u_min, u_max]`; inputs outside are clipped first).
    pub fn input_to_action(&self, input: &[f64; 4]) -> [f32; 4] {
        input.map(|u| self.ctx.action_of(u))
    }

    fn check_index(&self, i: usize) -> Result<()> {
        if i >= self.n {
            Err(EnvError::Index {
                index: i,
                n: self.n,
            })
        } else {
            Ok(())
        }
    }
}

/// [`BatchEnv::step_rows`] of worlds of several vehicles: each world on one thread.
fn step_worlds(
    ctx: &Ctx,
    slots: &mut [Slot],
    actions: &[f32],
    cur: StepRowsMut<'_>,
    fin: Option<StepRowsMut<'_>>,
    out: Option<StepRowsMut<'_>>,
    terminal_out: Option<StepRowsMut<'_>>,
) {
    let (n, d, m) = (slots.len(), ctx.obs_dim, ctx.cfg.swarm.vehicles);
    let world = |slots: &mut [Slot],
                 a: &[f32],
                 mut rows: StepRowsMut<'_>,
                 mut fin: Option<StepRowsMut<'_>>,
                 out: Option<StepRowsMut<'_>>,
                 tout: Option<StepRowsMut<'_>>| {
        ctx.step_world(
            slots,
            a,
            rows.reborrow(),
            fin.as_mut().map(|f| f.reborrow()),
        );
        for (mirror, src) in [(out, Some(rows)), (tout, fin)] {
            if let (Some(mut dst), Some(mut src)) = (mirror, src) {
                for j in 0..m {
                    let s = src.reborrow().into_row(j, d);
                    dst.reborrow().into_row(j, d).copy_from(&s);
                }
            }
        }
    };
    if n >= ctx.cfg.parallel_threshold {
        (
            (
                slots.par_chunks_mut(m),
                actions.par_chunks(m * NA),
                cur.into_par_blocks(m, d),
            ),
            (
                par_optional_blocks(fin, n, m, d),
                par_optional_blocks(out, n, m, d),
                par_optional_blocks(terminal_out, n, m, d),
            ),
        )
            .into_par_iter()
            .with_min_len((64 / m).max(1))
            .for_each(|((slots, a, rows), (fin, out, tout))| world(slots, a, rows, fin, out, tout));
    } else {
        let (mut cur, mut fin, mut out, mut tout) = (cur, fin, out, terminal_out);
        for w in 0..n / m {
            world(
                &mut slots[w * m..(w + 1) * m],
                &actions[w * m * NA..(w + 1) * m * NA],
                cur.reborrow().into_range(w * m, m, d),
                fin.as_mut().map(|r| r.reborrow().into_range(w * m, m, d)),
                out.as_mut().map(|r| r.reborrow().into_range(w * m, m, d)),
                tout.as_mut().map(|r| r.reborrow().into_range(w * m, m, d)),
            );
        }
    }
}

/// [`par_optional_rows`] in blocks of `m` rows.
fn par_optional_blocks(
    rows: Option<StepRowsMut<'_>>,
    n: usize,
    m: usize,
    d: usize,
) -> impl IndexedParallelIterator<Item = Option<StepRowsMut<'_>>> {
    match rows {
        Some(r) => rayon::iter::Either::Left(r.into_par_blocks(m, d).map(Some)),
        None => rayon::iter::Either::Right(rayon::iter::repeat_n((), n / m).map(|()| None)),
    }
}

fn shape(name: &'static str, expected: String, got: usize) -> EnvError {
    EnvError::Shape {
        name,
        expected,
        got: format!("{got} values"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadnmpc_nmpc::EstimatorSettings;

    /// A snapshot whose observer runs other settings than its configuration's is refused (an
    /// out-of-domain copy, e.g. a negative force limit, would panic in the observer's clamp).
    #[test]
    fn a_snapshot_with_foreign_observer_settings_is_refused() {
        let cfg = EnvConfig {
            estimator: Some(EstimatorSettings::default()),
            ..EnvConfig::default()
        };
        let mut env = BatchEnv::new(cfg, 2).unwrap();
        env.reset(None).unwrap();
        env.step(&[0.0; 8]).unwrap();
        assert!(BatchEnv::try_from(Snapshot::from(env.clone())).is_ok());
        let foreign = EstimatorSettings {
            max_force: -1.0,
            ..EstimatorSettings::default()
        };
        for before in [false, true] {
            let mut bad = env.clone();
            let o = bad.slots[1].observer.as_mut().unwrap();
            let e = if before {
                &mut o.before
            } else {
                &mut o.estimator
            };
            *e = DisturbanceEstimator::new(foreign.clone());
            assert!(matches!(
                BatchEnv::try_from(Snapshot::from(bad)),
                Err(EnvError::InvalidConfig {
                    name: "snapshot",
                    ..
                })
            ));
        }
        // An observer without one in the configuration.
        let mut plain = BatchEnv::new(EnvConfig::default(), 2).unwrap();
        plain.reset(None).unwrap();
        plain.slots[0].observer = env.slots[0].observer.clone();
        assert!(BatchEnv::try_from(Snapshot::from(plain)).is_err());
    }
}
