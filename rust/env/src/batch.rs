//! [`BatchEnv`]: `n` independent quadcopter environments stepped together on contiguous buffers.

use nalgebra::Vector3;
use quadnmpc_plant::{step_substeps, Input, QuadParams, State, Wrench, NX};
use rand_core::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::{ActionMode, AutoresetMode, EnvConfig, RewardKind};
use crate::error::{EnvError, Result};

/// Number of action components (one per rotor).
pub const NA: usize = 4;
/// Number of per-step cost terms in [`BatchEnv::costs`]: position, attitude, input.
pub const NCOST: usize = 3;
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
}

impl DoneReason {
    /// Every reason, in discriminant order.
    pub const ALL: [DoneReason; 6] = [
        Self::None,
        Self::NonFinite,
        Self::Tilt,
        Self::PositionError,
        Self::Overflow,
        Self::TimeLimit,
    ];

    /// Short name (`"none"`, `"non_finite"`, `"tilt"`, `"position_error"`, `"overflow"`,
    /// `"time_limit"`).
    pub fn name(&self) -> &'static str {
        match self {
            Self::None => "none",
            Self::NonFinite => "non_finite",
            Self::Tilt => "tilt",
            Self::PositionError => "position_error",
            Self::Overflow => "overflow",
            Self::TimeLimit => "time_limit",
        }
    }

    /// True for the reasons that terminate an episode (not `None`, not `TimeLimit`).
    pub fn terminates(&self) -> bool {
        !matches!(self, Self::None | Self::TimeLimit)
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

/// The per-env outputs of a step, one row per env, on contiguous row-major buffers: states
/// `[n, 12]` f64, observations `[n, obs_dim]` f32, 12-state references `[n, 12]` f64 (position,
/// yaw and velocity of the task at the env's time; zero roll, pitch and rates: the seed's attitude
/// reference), rewards `[n]`, reward terms `[n, 6]` (see [`NREWARD`]), terminated / truncated
/// `[n]`, episode times `[n]` [s], step counts `[n]`, unscaled cost terms `[n, 3]`, applied inputs
/// `[n, 4]` [rad²/s²] and done reasons `[n]`.
///
/// [`BatchEnv::current`] holds the last step's rows; with [`AutoresetMode::SameStep`],
/// [`BatchEnv::terminal`] holds the terminal rows of the envs that ended in the last step.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StepBuffers {
    states: Vec<f64>,
    obs: Vec<f32>,
    refs: Vec<f64>,
    rewards: Vec<f64>,
    reward_terms: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    times: Vec<f64>,
    steps: Vec<u32>,
    costs: Vec<f64>,
    inputs: Vec<f64>,
    reasons: Vec<DoneReason>,
}

/// One env's rows of a [`StepBuffers`].
struct Row<'a> {
    x: &'a mut [f64],
    obs: &'a mut [f32],
    refx: &'a mut [f64],
    reward: &'a mut f64,
    terms: &'a mut [f64],
    term: &'a mut bool,
    trunc: &'a mut bool,
    time: &'a mut f64,
    steps: &'a mut u32,
    costs: &'a mut [f64],
    input: &'a mut [f64],
    reason: &'a mut DoneReason,
}

impl Row<'_> {
    /// Copy every field of `src` into this row.
    fn copy_from(&mut self, src: &Row<'_>) {
        self.x.copy_from_slice(src.x);
        self.obs.copy_from_slice(src.obs);
        self.refx.copy_from_slice(src.refx);
        *self.reward = *src.reward;
        self.terms.copy_from_slice(src.terms);
        *self.term = *src.term;
        *self.trunc = *src.trunc;
        *self.time = *src.time;
        *self.steps = *src.steps;
        self.costs.copy_from_slice(src.costs);
        self.input.copy_from_slice(src.input);
        *self.reason = *src.reason;
    }
}

/// A borrowed view of the rows of a step: the accessors of [`StepBuffers`] over slices that
/// may live elsewhere (e.g. in a shared-memory response, see `quadnmpc-server`).
#[derive(Debug, Clone, Copy)]
pub struct StepView<'a> {
    /// States `[n, 12]`.
    pub states: &'a [f64],
    /// Observations `[n, obs_dim]`.
    pub obs: &'a [f32],
    /// 12-state references `[n, 12]`.
    pub refs: &'a [f64],
    /// Rewards `[n]`.
    pub rewards: &'a [f64],
    /// Reward terms `[n, 6]` (see [`NREWARD`]).
    pub reward_terms: &'a [f64],
    /// Termination flags `[n]`.
    pub terminated: &'a [bool],
    /// Truncation flags `[n]`.
    pub truncated: &'a [bool],
    /// Episode times `[n]` [s].
    pub times: &'a [f64],
    /// Step counts `[n]`.
    pub steps: &'a [u32],
    /// Unscaled cost terms `[n, 3]`.
    pub costs: &'a [f64],
    /// Applied inputs `[n, 4]`.
    pub inputs: &'a [f64],
    /// Done reasons `[n]`.
    pub reasons: &'a [DoneReason],
}

impl StepView<'_> {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// True if the view has no rows.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// True if every slice has `n` rows of the right width for observations of `obs_dim`.
    pub fn has_rows(&self, n: usize, obs_dim: usize) -> bool {
        self.states.len() == n * NX
            && self.obs.len() == n * obs_dim
            && self.refs.len() == n * NX
            && self.rewards.len() == n
            && self.reward_terms.len() == n * NREWARD
            && self.terminated.len() == n
            && self.truncated.len() == n
            && self.times.len() == n
            && self.steps.len() == n
            && self.costs.len() == n * NCOST
            && self.inputs.len() == n * NA
            && self.reasons.len() == n
    }
}

/// Mutable rows of a step, laid out as [`StepView`]'s: where [`BatchEnv::step_into`] copies each
/// env's new rows while they are still in cache (e.g. the sections of a shared-memory response).
#[derive(Debug)]
pub struct StepRowsMut<'a> {
    /// States `[n, 12]`.
    pub states: &'a mut [f64],
    /// Observations `[n, obs_dim]`.
    pub obs: &'a mut [f32],
    /// 12-state references `[n, 12]`.
    pub refs: &'a mut [f64],
    /// Rewards `[n]`.
    pub rewards: &'a mut [f64],
    /// Reward terms `[n, 6]` (see [`NREWARD`]).
    pub reward_terms: &'a mut [f64],
    /// Termination flags `[n]`.
    pub terminated: &'a mut [bool],
    /// Truncation flags `[n]`.
    pub truncated: &'a mut [bool],
    /// Episode times `[n]` [s].
    pub times: &'a mut [f64],
    /// Step counts `[n]`.
    pub steps: &'a mut [u32],
    /// Unscaled cost terms `[n, 3]`.
    pub costs: &'a mut [f64],
    /// Applied inputs `[n, 4]`.
    pub inputs: &'a mut [f64],
    /// Done reasons `[n]`.
    pub reasons: &'a mut [DoneReason],
}

impl<'a> StepRowsMut<'a> {
    /// The rows, read-only.
    pub fn view(&self) -> StepView<'_> {
        StepView {
            states: self.states,
            obs: self.obs,
            refs: self.refs,
            rewards: self.rewards,
            reward_terms: self.reward_terms,
            terminated: self.terminated,
            truncated: self.truncated,
            times: self.times,
            steps: self.steps,
            costs: self.costs,
            inputs: self.inputs,
            reasons: self.reasons,
        }
    }

    /// The same rows, reborrowed.
    fn reborrow(&mut self) -> StepRowsMut<'_> {
        StepRowsMut {
            states: self.states,
            obs: self.obs,
            refs: self.refs,
            rewards: self.rewards,
            reward_terms: self.reward_terms,
            terminated: self.terminated,
            truncated: self.truncated,
            times: self.times,
            steps: self.steps,
            costs: self.costs,
            inputs: self.inputs,
            reasons: self.reasons,
        }
    }

    /// Row `i` (observations of `d` floats).
    fn into_row(self, i: usize, d: usize) -> Row<'a> {
        Row {
            x: &mut self.states[i * NX..(i + 1) * NX],
            obs: &mut self.obs[i * d..(i + 1) * d],
            refx: &mut self.refs[i * NX..(i + 1) * NX],
            reward: &mut self.rewards[i],
            terms: &mut self.reward_terms[i * NREWARD..(i + 1) * NREWARD],
            term: &mut self.terminated[i],
            trunc: &mut self.truncated[i],
            time: &mut self.times[i],
            steps: &mut self.steps[i],
            costs: &mut self.costs[i * NCOST..(i + 1) * NCOST],
            input: &mut self.inputs[i * NA..(i + 1) * NA],
            reason: &mut self.reasons[i],
        }
    }

    /// Every row, in parallel.
    fn into_par_rows(self, d: usize) -> impl IndexedParallelIterator<Item = Row<'a>> {
        (
            (
                self.states.par_chunks_mut(NX),
                self.obs.par_chunks_mut(d),
                self.refs.par_chunks_mut(NX),
                self.rewards.par_iter_mut(),
            ),
            (
                self.reward_terms.par_chunks_mut(NREWARD),
                self.terminated.par_iter_mut(),
                self.truncated.par_iter_mut(),
                self.times.par_iter_mut(),
            ),
            (
                self.steps.par_iter_mut(),
                self.costs.par_chunks_mut(NCOST),
                self.inputs.par_chunks_mut(NA),
                self.reasons.par_iter_mut(),
            ),
        )
            .into_par_iter()
            .map(
                |(
                    (x, obs, refx, reward),
                    (terms, term, trunc, time),
                    (steps, costs, input, reason),
                )| {
                    Row {
                        x,
                        obs,
                        refx,
                        reward,
                        terms,
                        term,
                        trunc,
                        time,
                        steps,
                        costs,
                        input,
                        reason,
                    }
                },
            )
    }
}

/// `Some(row)` of `rows` for each of `n` envs in parallel, or `None` for each without `rows`.
fn par_optional_rows(
    rows: Option<StepRowsMut<'_>>,
    n: usize,
    d: usize,
) -> impl IndexedParallelIterator<Item = Option<Row<'_>>> {
    match rows {
        Some(r) => rayon::iter::Either::Left(r.into_par_rows(d).map(Some)),
        None => rayon::iter::Either::Right(rayon::iter::repeat_n((), n).map(|()| None)),
    }
}

impl StepBuffers {
    /// The rows as a [`StepView`].
    pub fn view(&self) -> StepView<'_> {
        StepView {
            states: &self.states,
            obs: &self.obs,
            refs: &self.refs,
            rewards: &self.rewards,
            reward_terms: &self.reward_terms,
            terminated: &self.terminated,
            truncated: &self.truncated,
            times: &self.times,
            steps: &self.steps,
            costs: &self.costs,
            inputs: &self.inputs,
            reasons: &self.reasons,
        }
    }

    fn new(n: usize, d: usize) -> Result<Self> {
        let rows = |what, width: usize| {
            n.checked_mul(width).ok_or(EnvError::OutOfMemory {
                what,
                bytes: usize::MAX,
            })
        };
        Ok(Self {
            states: try_filled("states", rows("states", NX)?, 0.0)?,
            obs: try_filled("observations", rows("observations", d)?, 0.0)?,
            refs: try_filled("references", rows("references", NX)?, 0.0)?,
            rewards: try_filled("rewards", n, 0.0)?,
            reward_terms: try_filled("reward terms", rows("reward terms", NREWARD)?, 0.0)?,
            terminated: try_filled("terminated", n, false)?,
            truncated: try_filled("truncated", n, false)?,
            times: try_filled("times", n, 0.0)?,
            steps: try_filled("step counts", n, 0)?,
            costs: try_filled("costs", rows("costs", NCOST)?, 0.0)?,
            inputs: try_filled("inputs", rows("inputs", NA)?, 0.0)?,
            reasons: try_filled("done reasons", n, DoneReason::None)?,
        })
    }

    /// True if every buffer has `n` rows of the right width.
    fn has_rows(&self, n: usize, d: usize) -> bool {
        self.view().has_rows(n, d)
    }

    /// The rows, writable.
    fn rows_mut(&mut self) -> StepRowsMut<'_> {
        StepRowsMut {
            states: &mut self.states,
            obs: &mut self.obs,
            refs: &mut self.refs,
            rewards: &mut self.rewards,
            reward_terms: &mut self.reward_terms,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            times: &mut self.times,
            steps: &mut self.steps,
            costs: &mut self.costs,
            inputs: &mut self.inputs,
            reasons: &mut self.reasons,
        }
    }

    /// States `[n, 12]`: `[x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]` (m, rad, m/s, rad/s; z up).
    pub fn states(&self) -> &[f64] {
        &self.states
    }

    /// Observations `[n, obs_dim]`.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// 12-state references `[n, 12]` at each env's time.
    pub fn reference_states(&self) -> &[f64] {
        &self.refs
    }

    /// Rewards `[n]`.
    pub fn rewards(&self) -> &[f64] {
        &self.rewards
    }

    /// Signed reward terms `[n, 6]`: position, attitude, input, termination, velocity, alive
    /// (`((((r_p + r_a) + r_u) + r_t) + r_v) + r_alive` is the reward, bit for bit).
    pub fn reward_terms(&self) -> &[f64] {
        &self.reward_terms
    }

    /// Termination flags `[n]`.
    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }

    /// Truncation flags `[n]`.
    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    /// Episode times `[n]` [s].
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Steps taken in the episode `[n]`.
    pub fn step_counts(&self) -> &[u32] {
        &self.steps
    }

    /// Unscaled cost terms `[n, 3]`: `e_pᵀQ_p e_p`, `e_aᵀQ_a e_a`, `r·UᵀU`.
    pub fn costs(&self) -> &[f64] {
        &self.costs
    }

    /// Applied rotor inputs `[n, 4]` [rad²/s²] (after clipping).
    pub fn inputs(&self) -> &[f64] {
        &self.inputs
    }

    /// Done reasons `[n]`.
    pub fn done_reasons(&self) -> &[DoneReason] {
        &self.reasons
    }
}

/// Constants derived once from the configuration.
#[derive(Debug, Clone)]
struct Ctx {
    cfg: EnvConfig,
    reference: quadnmpc_plant::Reference,
    hover: f64,
    cos_max_tilt: f64,
    max_err2: f64,
    /// Time between look-ahead points [s] and its sine/cosine.
    look_dt: f64,
    look_sc: (f64, f64),
    obs_dim: usize,
    /// Yaw of the task's reference [rad] (constant for every task).
    ref_yaw: f64,
    /// Segments reserved for each env's gust schedule ([`EnvConfig::gust_capacity`]).
    gust_cap: usize,
}

impl Ctx {
    /// Reference position [m] at reference time `t`, given `(sin t, cos t)` (the plant crate's
    /// formula: [`quadnmpc_plant::Reference::position_sc`]).
    #[inline]
    fn ref_pos(&self, s: f64, c: f64, t: f64) -> [f64; 3] {
        self.reference.position_sc(s, c, t).into()
    }

    /// Reference velocity [m/s] at reference time `t`, given `(sin t, cos t)`.
    #[inline]
    fn ref_vel(&self, s: f64, c: f64, t: f64) -> [f64; 3] {
        self.reference.velocity_sc(s, c, t).into()
    }

    fn new(cfg: EnvConfig) -> Self {
        let look_dt = cfg.dt * cfg.lookahead_stride as f64;
        let reference = cfg.task.reference();
        Self {
            ref_yaw: reference.sample(0.0).yaw,
            reference,
            hover: cfg.hover_input(),
            cos_max_tilt: cfg.termination.max_tilt.cos(),
            max_err2: cfg.termination.max_position_error.powi(2),
            look_dt,
            look_sc: look_dt.sin_cos(),
            obs_dim: cfg.obs_dim(),
            gust_cap: cfg.gust_capacity(),
            cfg,
        }
    }

    /// Rotor input of one (finite) action row.
    #[inline]
    fn input_of(&self, a: &[f32]) -> Input {
        let (lo, hi, h) = (self.cfg.u_min, self.cfg.u_max, self.hover);
        Input::from_fn(|i, _| match self.cfg.action_mode {
            ActionMode::Normalized => {
                let v = (a[i] as f64).clamp(-1.0, 1.0);
                if v >= 0.0 {
                    h + v * (hi - h)
                } else {
                    h + v * (h - lo)
                }
            }
            ActionMode::Raw => (a[i] as f64).clamp(lo, hi),
            ActionMode::Relative => {
                (h * (1.0 + self.cfg.action_scale * (a[i] as f64).clamp(-1.0, 1.0))).clamp(lo, hi)
            }
        })
    }

    /// Inverse of [`Ctx::input_of`] (after clipping `u` to the bounds).
    #[inline]
    fn action_of(&self, u: f64) -> f32 {
        let (lo, hi, h) = (self.cfg.u_min, self.cfg.u_max, self.hover);
        let u = u.clamp(lo, hi);
        match self.cfg.action_mode {
            ActionMode::Normalized => {
                if u >= h {
                    ((u - h) / (hi - h)) as f32
                } else {
                    ((u - h) / (h - lo)) as f32
                }
            }
            ActionMode::Raw => u as f32,
            // Inputs beyond the relative range map onto its ends.
            ActionMode::Relative => ((u / h - 1.0) / self.cfg.action_scale).clamp(-1.0, 1.0) as f32,
        }
    }

    /// External force [N] on env `slot` at episode time `t` (advances the gust cursor).
    #[inline]
    fn force_at(&self, slot: &mut Slot, t: f64) -> Vector3<f64> {
        let mut f = Vector3::from(slot.wind);
        if let Some((t0, fs)) = self.cfg.disturbance.step {
            if t + TIME_EPS >= t0 {
                f += Vector3::from(fs);
            }
        }
        if !slot.gusts.is_empty() {
            while slot.gust_cursor + 1 < slot.gusts.len()
                && slot.gusts[slot.gust_cursor + 1].t_start <= t + TIME_EPS
            {
                slot.gust_cursor += 1;
            }
            let g = slot.gusts[slot.gust_cursor];
            if g.t_start <= t + TIME_EPS {
                f += Vector3::from(g.force);
            }
        }
        f
    }

    /// [`Self::write_obs`] of the measured state: `x` plus the configured measurement noise
    /// (drawn from `rng`; no draw when every σ is zero, so noise-free episodes are unchanged).
    #[inline]
    fn observe(
        &self,
        rng: &mut Xoshiro256PlusPlus,
        x: &[f64],
        phase: f64,
        t: f64,
        obs: &mut [f32],
        refx: &mut [f64],
    ) -> bool {
        let sigma = &self.cfg.measurement_noise;
        if sigma.iter().all(|&s| s == 0.0) {
            return self.write_obs(x, phase, t, obs, refx);
        }
        let mut measured = [0.0; NX];
        for ((m, &v), &s) in measured.iter_mut().zip(x).zip(sigma) {
            let z: f64 = StandardNormal.sample(rng);
            *m = v + s * z;
        }
        self.write_obs(&measured, phase, t, obs, refx)
    }

    /// Observation row (and 12-state reference row) of state `x` at episode time `t` of an env
    /// with `phase`. Returns `false` if an entry did not fit in float32 (it is then saturated
    /// at ±`f32::MAX`).
    #[inline]
    fn write_obs(&self, x: &[f64], phase: f64, t: f64, obs: &mut [f32], refx: &mut [f64]) -> bool {
        let tr = phase + t;
        let (mut s, mut c) = tr.sin_cos();
        let p = self.ref_pos(s, c, tr);
        let v = self.ref_vel(s, c, tr);
        refx.fill(0.0);
        refx[..3].copy_from_slice(&p);
        refx[5] = self.ref_yaw;
        refx[6..9].copy_from_slice(&v);
        for k in 0..3 {
            obs[k] = (x[k] - p[k]) as f32;
            obs[3 + k] = x[3 + k] as f32;
            obs[6 + k] = (x[6 + k] - v[k]) as f32;
            obs[9 + k] = x[9 + k] as f32;
        }
        let (sh, ch) = self.look_sc;
        for j in 0..self.cfg.lookahead {
            // Rotate (sin, cos) by the look-ahead spacing: sin(a + h), cos(a + h).
            let s2 = s * ch + c * sh;
            c = c * ch - s * sh;
            s = s2;
            let tk = tr + (j + 1) as f64 * self.look_dt;
            let pk = self.ref_pos(s, c, tk);
            for k in 0..3 {
                obs[12 + 3 * j + k] = (pk[k] - x[k]) as f32;
            }
        }
        if obs.iter().all(|o| o.is_finite()) {
            return true;
        }
        for o in obs.iter_mut().filter(|o| !o.is_finite()) {
            // A finite f64 beyond the f32 range becomes ±inf; NaN cannot arise from finite data.
            *o = if o.is_nan() {
                0.0
            } else {
                f32::MAX.copysign(*o)
            };
        }
        false
    }

    /// Reset one env: draw its episode from its RNG and write its row.
    fn reset_one(&self, slot: &mut Slot, r: &mut Row<'_>) {
        let cfg = &self.cfg;
        let rng = &mut slot.rng;
        // 1. Parameters (domain randomisation).
        let mut p = cfg.params;
        let dr = &cfg.randomization;
        if !dr.is_off() {
            p.mass *= uniform(rng, dr.mass.0, dr.mass.1);
            p.ixx *= uniform(rng, dr.inertia.0, dr.inertia.1);
            p.iyy *= uniform(rng, dr.inertia.0, dr.inertia.1);
            p.izz *= uniform(rng, dr.inertia.0, dr.inertia.1);
            p.thrust_coeff *= uniform(rng, dr.thrust_coeff.0, dr.thrust_coeff.1);
            p.drag_coeff *= uniform(rng, dr.drag_coeff.0, dr.drag_coeff.1);
        }
        slot.params = p;
        // 2. Phase and initial state.
        let init = &cfg.init;
        slot.phase = 0.0;
        r.x.fill(0.0);
        let seed_start = init.randomize
            && init.seed_start_probability > 0.0
            && unit(rng) < init.seed_start_probability;
        if init.randomize && !seed_start {
            if init.random_phase && cfg.task.is_periodic() {
                slot.phase = uniform(rng, 0.0, std::f64::consts::TAU);
            }
            let (s, c) = slot.phase.sin_cos();
            let pr = self.ref_pos(s, c, slot.phase);
            let vr = self.ref_vel(s, c, slot.phase);
            let widths = [init.position, init.attitude, init.velocity, init.rates];
            for (i, xi) in r.x.iter_mut().enumerate() {
                let base = match i {
                    0..=2 => pr[i],
                    6..=8 => vr[i - 6],
                    _ => 0.0,
                };
                let w = widths[i / 3];
                *xi = base + uniform(rng, -w, w);
            }
        }
        // 3. Disturbances.
        let d = &cfg.disturbance;
        slot.wind = [0.0; 3];
        if let Some((lo, hi)) = d.wind {
            let mag = uniform(rng, lo, hi);
            let (s, c) = uniform(rng, 0.0, std::f64::consts::TAU).sin_cos();
            slot.wind = [mag * c, mag * s, 0.0];
        }
        slot.gusts.clear();
        slot.gust_cursor = 0;
        if let Some(g) = d.gusts {
            let horizon = cfg.gust_horizon();
            let mut t = 0.0;
            while t < horizon && slot.gusts.len() < self.gust_cap {
                let dur = uniform(rng, g.min_duration, g.max_duration);
                let calm = unit(rng) < g.calm_probability;
                let mag = uniform(rng, 0.0, g.max_force);
                let z = uniform(rng, -1.0, 1.0);
                let (s, c) = uniform(rng, 0.0, std::f64::consts::TAU).sin_cos();
                let r = (1.0 - z * z).max(0.0).sqrt();
                let force = if calm {
                    [0.0; 3]
                } else {
                    [mag * r * c, mag * r * s, mag * z]
                };
                slot.gusts.push(Gust { t_start: t, force });
                t += dur;
            }
        }
        slot.needs_reset = false;
        slot.ready = true;
        slot.episode += 1;
        *r.time = 0.0;
        *r.steps = 0;
        *r.reward = 0.0;
        r.terms.fill(0.0);
        *r.term = false;
        *r.trunc = false;
        *r.reason = DoneReason::None;
        r.costs.fill(0.0);
        r.input.fill(0.0);
        self.observe(&mut slot.rng, r.x, slot.phase, 0.0, r.obs, r.refx);
    }

    /// Step one env (see [`BatchEnv::step`]); `terminal` is the env's row of the terminal
    /// buffers (SAME_STEP autoreset only).
    #[inline]
    fn step_one(
        &self,
        slot: &mut Slot,
        action: &[f32],
        r: &mut Row<'_>,
        terminal: Option<&mut Row<'_>>,
    ) {
        let cfg = &self.cfg;
        if cfg.autoreset == AutoresetMode::NextStep && slot.needs_reset {
            self.reset_one(slot, r);
            return;
        }
        let u = self.input_of(action);
        let w = Wrench::from_force(self.force_at(slot, *r.time));
        let s0 = State::from_column_slice(r.x);
        let s1 = step_substeps(
            cfg.integrator,
            &slot.params,
            &s0,
            &u,
            &w,
            cfg.dt,
            cfg.substeps,
        );
        *r.steps = r.steps.saturating_add(1);
        *r.time = *r.steps as f64 * cfg.dt;
        let mut reason = DoneReason::None;
        if s1.iter().all(|v| v.is_finite()) {
            r.x.copy_from_slice(s1.as_slice());
        } else {
            reason = DoneReason::NonFinite;
        }
        r.input.copy_from_slice(u.as_slice());
        // Stage cost of the new state against the reference at the new time.
        let tr = slot.phase + *r.time;
        let (s, c) = tr.sin_cos();
        let p = self.ref_pos(s, c, tr);
        let rw = &cfg.reward;
        let mut cp = 0.0;
        let mut err2 = 0.0;
        let mut ca = 0.0;
        for (k, pk) in p.iter().enumerate() {
            let e = r.x[k] - pk;
            err2 += e * e;
            cp += rw.q_position[k] * e * e;
            ca += rw.q_attitude[k] * r.x[3 + k] * r.x[3 + k];
        }
        let cu = rw.r_input * u.norm_squared();
        let mut costs = [cp, ca, cu];
        let obs_fits = self.observe(&mut slot.rng, r.x, slot.phase, *r.time, r.obs, r.refx);
        // False for NaN too (an infinite error times a zero weight).
        let fits = |c: f64| c <= F32_CAP;
        if !obs_fits || !costs.iter().all(|&c| fits(c)) {
            costs
                .iter_mut()
                .for_each(|c| *c = if fits(*c) { *c } else { F32_CAP });
            if reason == DoneReason::None {
                reason = DoneReason::Overflow;
            }
        }
        r.costs.copy_from_slice(&costs);
        if reason == DoneReason::None {
            if r.x[3].cos() * r.x[4].cos() < self.cos_max_tilt {
                reason = DoneReason::Tilt;
            } else if err2 > self.max_err2 {
                reason = DoneReason::PositionError;
            }
        }
        *r.term = reason.terminates();
        *r.trunc = cfg.max_episode_steps.is_some_and(|limit| *r.steps >= limit);
        if reason == DoneReason::None && *r.trunc {
            reason = DoneReason::TimeLimit;
        }
        *r.reason = reason;
        let penalty = if *r.term {
            -rw.termination_penalty * cfg.remaining_steps(*r.steps) as f64
        } else {
            0.0
        };
        let terms = match rw.kind {
            RewardKind::Cost => [
                -rw.scale * costs[0],
                -rw.scale * costs[1],
                -rw.scale * costs[2],
                penalty,
                0.0,
                0.0,
            ],
            RewardKind::Tracking => {
                // |e| / (1 + |e|): linear near 0, bounded by 1, so every step flown pays
                // `alive − Σ w > 0` at least with the default weights.
                let sat = |n2: f64| n2.sqrt() / (1.0 + n2.sqrt());
                let norm = |v: [f64; 3]| sat(v.iter().map(|e| e * e).sum::<f64>());
                let e_v = [0, 1, 2].map(|k| r.x[6 + k] - r.refx[6 + k]);
                let e_a = [r.x[3], r.x[4], r.x[5] - self.ref_yaw];
                let du = u
                    .iter()
                    .map(|ui| (ui / self.hover - 1.0).powi(2))
                    .sum::<f64>()
                    / 4.0;
                [
                    -rw.w_position * sat(err2),
                    -rw.w_attitude * norm(e_a),
                    -rw.w_input * du,
                    penalty,
                    -rw.w_velocity * norm(e_v),
                    rw.alive,
                ]
            }
        };
        r.terms.copy_from_slice(&terms);
        *r.reward = ((((terms[0] + terms[1]) + terms[2]) + terms[3]) + terms[4]) + terms[5];
        if *r.term || *r.trunc {
            match cfg.autoreset {
                AutoresetMode::Disabled => {}
                AutoresetMode::NextStep => slot.needs_reset = true,
                AutoresetMode::SameStep => {
                    if let Some(t) = terminal {
                        t.copy_from(r);
                    }
                    let (reward, term, trunc) = (*r.reward, *r.term, *r.trunc);
                    self.reset_one(slot, r);
                    // Gymnasium's SAME_STEP: the step returns the terminal reward and flags
                    // with the reset observation; the info (and these rows) are the reset's.
                    (*r.reward, *r.term, *r.trunc) = (reward, term, trunc);
                }
            }
        }
    }
}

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
        let consistent = (1..=MAX_ENVS).contains(&s.n)
            && s.slots.len() == s.n
            && s.cur.has_rows(s.n, d)
            && (s.fin.has_rows(s.n, d) || s.fin.has_rows(0, d))
            && s.slots
                .iter()
                .all(|sl| sl.gusts.is_empty() || sl.gust_cursor < sl.gusts.len());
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
        for i in 0..self.n {
            if mask.is_some_and(|m| !m[i]) {
                continue;
            }
            let mut row = self.cur.rows_mut().into_row(i, d);
            self.ctx.reset_one(&mut self.slots[i], &mut row);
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
                    mut row: Row<'_>,
                    mut fin: Option<Row<'_>>,
                    out: Option<Row<'_>>,
                    tout: Option<Row<'_>>| {
            ctx.step_one(slot, a, &mut row, fin.as_mut());
            if let Some(mut o) = out {
                o.copy_from(&row);
            }
            if let (Some(mut t), Some(f)) = (tout, fin) {
                t.copy_from(&f);
            }
        };
        if n >= ctx.cfg.parallel_threshold {
            (
                (
                    self.slots.par_iter_mut(),
                    actions.par_chunks(NA),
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
                .for_each(|((slot, a, row), (fin, out, tout))| step(slot, a, row, fin, out, tout));
        } else {
            let mut fin = fin;
            let mut terminal_out = terminal_out;
            for i in 0..n {
                step(
                    &mut self.slots[i],
                    &actions[i * NA..(i + 1) * NA],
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

    /// Why env `i`'s episode ended in its last step.
    pub fn done_reason(&self, i: usize) -> Result<DoneReason> {
        self.check_index(i)?;
        Ok(self.cur.reasons[i])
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

    /// The task's reference trajectory (in reference time `phase + t`).
    pub fn reference(&self) -> &quadnmpc_plant::Reference {
        &self.ctx.reference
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
        self.check_index(i)?;
        Ok(self.ctx.reference.state(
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
        let mut slot = self.slots[i].clone();
        let f = self.ctx.force_at(&mut slot, self.cur.times[i]);
        Ok([f.x, f.y, f.z])
    }

    /// Overwrite env `i`'s state (12 finite values) and recompute its observation.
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
        let mut obs = vec![0.0f32; d];
        let mut refx = [0.0; NX];
        let phase = self.slots[i].phase;
        if !self
            .ctx
            .write_obs(x, phase, self.cur.times[i], &mut obs, &mut refx)
        {
            return Err(EnvError::InvalidConfig {
                name: "state",
                value: format!("{x:?}"),
                reason: "its observation does not fit in float32 (|entries| < 3.4e38)",
            });
        }
        let row = self.cur.rows_mut().into_row(i, d);
        row.x.copy_from_slice(x);
        row.obs.copy_from_slice(&obs);
        row.refx.copy_from_slice(&refx);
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

fn shape(name: &'static str, expected: String, got: usize) -> EnvError {
    EnvError::Shape {
        name,
        expected,
        got: format!("{got} values"),
    }
}
