//! The step buffers ([`StepBuffers`]): one row per env on contiguous row-major buffers, their
//! read-only views and the mutable rows a step is written into.

use quadnmpc_plant::NX;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::*;
use crate::error::{EnvError, Result};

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
    pub(super) states: Vec<f64>,
    pub(super) obs: Vec<f32>,
    pub(super) refs: Vec<f64>,
    pub(super) rewards: Vec<f64>,
    pub(super) reward_terms: Vec<f64>,
    pub(super) terminated: Vec<bool>,
    pub(super) truncated: Vec<bool>,
    pub(super) times: Vec<f64>,
    pub(super) steps: Vec<u32>,
    pub(super) costs: Vec<f64>,
    pub(super) inputs: Vec<f64>,
    pub(super) reasons: Vec<DoneReason>,
}

/// One env's rows of a [`StepBuffers`].
pub(super) struct Row<'a> {
    pub(super) x: &'a mut [f64],
    pub(super) obs: &'a mut [f32],
    pub(super) refx: &'a mut [f64],
    pub(super) reward: &'a mut f64,
    pub(super) terms: &'a mut [f64],
    pub(super) term: &'a mut bool,
    pub(super) trunc: &'a mut bool,
    pub(super) time: &'a mut f64,
    pub(super) steps: &'a mut u32,
    pub(super) costs: &'a mut [f64],
    pub(super) input: &'a mut [f64],
    pub(super) reason: &'a mut DoneReason,
}

impl Row<'_> {
    /// Copy every field of `src` into this row.
    pub(super) fn copy_from(&mut self, src: &Row<'_>) {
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
    pub(super) fn reborrow(&mut self) -> StepRowsMut<'_> {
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
    pub(super) fn into_row(self, i: usize, d: usize) -> Row<'a> {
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
    pub(super) fn into_par_rows(self, d: usize) -> impl IndexedParallelIterator<Item = Row<'a>> {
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
pub(super) fn par_optional_rows(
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

    pub(super) fn new(n: usize, d: usize) -> Result<Self> {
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
    pub(super) fn has_rows(&self, n: usize, d: usize) -> bool {
        self.view().has_rows(n, d)
    }

    /// The rows, writable.
    pub(super) fn rows_mut(&mut self) -> StepRowsMut<'_> {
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
