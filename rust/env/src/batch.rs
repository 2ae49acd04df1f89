//! [`BatchEnv`]: `n` independent quadcopter environments stepped together on contiguous buffers.

use nalgebra::Vector3;
use quadnmpc_plant::{step_substeps, Input, QuadParams, State, Wrench, NX};
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;

use crate::config::{ActionMode, AutoresetMode, EnvConfig, Task};
use crate::error::{EnvError, Result};

/// Number of action components (one per rotor).
pub const NA: usize = 4;
/// Number of per-step cost terms in [`BatchEnv::costs`]: position, attitude, input.
pub const NCOST: usize = 3;
/// Time tolerance [s] when comparing the episode time with disturbance switching times.
const TIME_EPS: f64 = 1e-9;

/// Why a sub-environment terminated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum DoneReason {
    /// Not terminated.
    #[default]
    None = 0,
    /// The integrated state was NaN or infinite (the state is left at its last finite value).
    NonFinite = 1,
    /// Tilt `acos(cos φ cos θ)` above [`crate::TerminationConfig::max_tilt`].
    Tilt = 2,
    /// Distance to the reference above [`crate::TerminationConfig::max_position_error`].
    PositionError = 3,
}

impl DoneReason {
    /// Short name (`"none"`, `"non_finite"`, `"tilt"`, `"position_error"`).
    pub fn name(&self) -> &'static str {
        match self {
            Self::None => "none",
            Self::NonFinite => "non_finite",
            Self::Tilt => "tilt",
            Self::PositionError => "position_error",
        }
    }
}

/// One segment of a gust schedule: from `t_start` [s] the force [N] applies.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Gust {
    t_start: f64,
    force: [f64; 3],
}

/// Per-env data that is not part of the exchanged buffers.
#[derive(Debug, Clone)]
struct Slot {
    rng: Xoshiro256PlusPlus,
    params: QuadParams,
    /// Reference time at episode time 0 [s].
    phase: f64,
    wind: [f64; 3],
    gusts: Vec<Gust>,
    gust_cursor: usize,
    reason: DoneReason,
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
}

/// An env's observation row and 12-state reference row.
type ObsOut<'a> = (&'a mut [f32], &'a mut [f64]);

/// Position and velocity of the reference at `t` given `(sin t, cos t)`.
#[inline]
fn ref_pos(task: Task, s: f64, c: f64, t: f64) -> [f64; 3] {
    match task {
        Task::Spiral => [s, c, t],
        Task::Figure8 => [s, s * c, 1.0],
        Task::Hover => [0.0, 0.0, 1.0],
    }
}

#[inline]
fn ref_vel(task: Task, s: f64, c: f64) -> [f64; 3] {
    match task {
        Task::Spiral => [c, -s, 1.0],
        Task::Figure8 => [c, c * c - s * s, 0.0],
        Task::Hover => [0.0, 0.0, 0.0],
    }
}

impl Ctx {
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

    /// Observation row (and 12-state reference row) of state `x` at episode time `t` of an env
    /// with `phase`.
    #[inline]
    fn write_obs(&self, x: &[f64], phase: f64, t: f64, (obs, refx): ObsOut<'_>) {
        let task = self.cfg.task;
        let tr = phase + t;
        let (mut s, mut c) = tr.sin_cos();
        let p = ref_pos(task, s, c, tr);
        let v = ref_vel(task, s, c);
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
            let pk = ref_pos(task, s, c, tk);
            for k in 0..3 {
                obs[12 + 3 * j + k] = (pk[k] - x[k]) as f32;
            }
        }
    }

    /// Reset one env: draw its episode from its RNG and write its buffers.
    #[allow(clippy::too_many_arguments)]
    fn reset_one(
        &self,
        slot: &mut Slot,
        x: &mut [f64],
        obs: ObsOut<'_>,
        time: &mut f64,
        steps: &mut u32,
        costs: &mut [f64],
        input: &mut [f64],
    ) {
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
        x.fill(0.0);
        if init.randomize {
            if init.random_phase && cfg.task.is_periodic() {
                slot.phase = uniform(rng, 0.0, std::f64::consts::TAU);
            }
            let (s, c) = slot.phase.sin_cos();
            let pr = ref_pos(cfg.task, s, c, slot.phase);
            let vr = ref_vel(cfg.task, s, c);
            let widths = [init.position, init.attitude, init.velocity, init.rates];
            for (i, xi) in x.iter_mut().enumerate() {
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
            while t < horizon && slot.gusts.len() < slot.gusts.capacity() {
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
        slot.reason = DoneReason::None;
        slot.needs_reset = false;
        slot.ready = true;
        slot.episode += 1;
        *time = 0.0;
        *steps = 0;
        costs.fill(0.0);
        input.fill(0.0);
        self.write_obs(x, slot.phase, 0.0, obs);
    }

    /// Step one env (see [`BatchEnv::step`]).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn step_one(
        &self,
        slot: &mut Slot,
        action: &[f32],
        x: &mut [f64],
        (obs, refx): ObsOut<'_>,
        (final_obs, final_x): (&mut [f32], &mut [f64]),
        reward: &mut f64,
        term: &mut bool,
        trunc: &mut bool,
        time: &mut f64,
        steps: &mut u32,
        costs: &mut [f64],
        input: &mut [f64],
    ) {
        let cfg = &self.cfg;
        if cfg.autoreset == AutoresetMode::NextStep && slot.needs_reset {
            self.reset_one(slot, x, (obs, refx), time, steps, costs, input);
            *reward = 0.0;
            *term = false;
            *trunc = false;
            return;
        }
        let u = self.input_of(action);
        let w = Wrench::from_force(self.force_at(slot, *time));
        let s0 = State::from_column_slice(x);
        let s1 = step_substeps(
            cfg.integrator,
            &slot.params,
            &s0,
            &u,
            &w,
            cfg.dt,
            cfg.substeps,
        );
        *steps += 1;
        *time = *steps as f64 * cfg.dt;
        let mut reason = DoneReason::None;
        if s1.iter().all(|v| v.is_finite()) {
            x.copy_from_slice(s1.as_slice());
        } else {
            reason = DoneReason::NonFinite;
        }
        input.copy_from_slice(u.as_slice());
        // Stage cost of the new state against the reference at the new time.
        let tr = slot.phase + *time;
        let (s, c) = tr.sin_cos();
        let p = ref_pos(cfg.task, s, c, tr);
        let rw = &cfg.reward;
        let mut cp = 0.0;
        let mut err2 = 0.0;
        let mut ca = 0.0;
        for k in 0..3 {
            let e = x[k] - p[k];
            err2 += e * e;
            cp += rw.q_position[k] * e * e;
            ca += rw.q_attitude[k] * x[3 + k] * x[3 + k];
        }
        let cu = rw.r_input * u.norm_squared();
        costs[0] = cp;
        costs[1] = ca;
        costs[2] = cu;
        if reason == DoneReason::None {
            if x[3].cos() * x[4].cos() < self.cos_max_tilt {
                reason = DoneReason::Tilt;
            } else if err2 > self.max_err2 {
                reason = DoneReason::PositionError;
            }
        }
        slot.reason = reason;
        *term = reason != DoneReason::None;
        *trunc = cfg.max_episode_steps > 0 && *steps >= cfg.max_episode_steps;
        *reward = -rw.scale * (cp + ca + cu);
        if *term {
            let remaining = cfg.max_episode_steps.saturating_sub(*steps).max(1);
            *reward -= rw.termination_penalty * remaining as f64;
        }
        self.write_obs(x, slot.phase, *time, (&mut *obs, &mut *refx));
        if *term || *trunc {
            match cfg.autoreset {
                AutoresetMode::Disabled => {}
                AutoresetMode::NextStep => slot.needs_reset = true,
                AutoresetMode::SameStep => {
                    final_obs.copy_from_slice(obs);
                    final_x.copy_from_slice(x);
                    self.reset_one(slot, x, (obs, refx), time, steps, costs, input);
                    // Keep the terminal step's costs and input for the caller's info.
                    costs[0] = cp;
                    costs[1] = ca;
                    costs[2] = cu;
                    input.copy_from_slice(u.as_slice());
                }
            }
        }
    }
}

/// `n` quadcopter environments on contiguous row-major buffers.
///
/// Buffers (all `[n, …]`, row `i` belongs to env `i`): states, final states and references
/// `[n, 12]` f64,
/// observations and final observations `[n, 12 + 3K]` f32, rewards `[n]` f64, terminated / truncated `[n]` bool,
/// episode time `[n]` f64 [s], step count `[n]` u32, cost terms `[n, 3]` f64 (unscaled position,
/// attitude and input costs of the last step) and applied inputs `[n, 4]` f64 [rad²/s²].
/// [`BatchEnv::step`] writes them in place and allocates nothing.
///
/// Randomness: each env owns a xoshiro256++ generator, seeded by [`BatchEnv::seed`]; every reset
/// draws, in order, the parameter factors (if domain randomisation is on), the phase and the
/// initial-state offsets (if `init.randomize`), the wind and the gust schedule. So env `i` of a
/// batch and a single env seeded alike produce identical episodes.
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
#[derive(Debug, Clone)]
pub struct BatchEnv {
    ctx: Ctx,
    n: usize,
    slots: Vec<Slot>,
    states: Vec<f64>,
    obs: Vec<f32>,
    refs: Vec<f64>,
    final_obs: Vec<f32>,
    final_states: Vec<f64>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    times: Vec<f64>,
    steps: Vec<u32>,
    costs: Vec<f64>,
    inputs: Vec<f64>,
}

/// Largest batch [`BatchEnv::new`] accepts (2²⁴ envs, ≈ 3 GiB of state and observation buffers):
/// a larger request is an error, never an allocation failure.
pub const MAX_ENVS: usize = 1 << 24;

impl BatchEnv {
    /// A batch of `n ≥ 1` environments with a validated configuration. Every env's RNG starts
    /// from seed `i`; call [`BatchEnv::seed`] and then [`BatchEnv::reset`] before stepping.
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
        let cap = ctx.cfg.gust_capacity();
        let slots = (0..n)
            .map(|i| Slot {
                rng: Xoshiro256PlusPlus::seed_from_u64(i as u64),
                params: ctx.cfg.params,
                phase: 0.0,
                wind: [0.0; 3],
                gusts: Vec::with_capacity(cap),
                gust_cursor: 0,
                reason: DoneReason::None,
                needs_reset: false,
                ready: false,
                episode: 0,
            })
            .collect();
        Ok(Self {
            n,
            slots,
            states: vec![0.0; n * NX],
            obs: vec![0.0; n * d],
            refs: vec![0.0; n * NX],
            final_obs: vec![0.0; n * d],
            final_states: vec![0.0; n * NX],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            times: vec![0.0; n],
            steps: vec![0; n],
            costs: vec![0.0; n * NCOST],
            inputs: vec![0.0; n * NA],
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
    pub fn set_autoreset(&mut self, mode: AutoresetMode) {
        self.ctx.cfg.autoreset = mode;
        self.slots.iter_mut().for_each(|s| s.needs_reset = false);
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
            self.ctx.reset_one(
                &mut self.slots[i],
                &mut self.states[i * NX..(i + 1) * NX],
                (
                    &mut self.obs[i * d..(i + 1) * d],
                    &mut self.refs[i * NX..(i + 1) * NX],
                ),
                &mut self.times[i],
                &mut self.steps[i],
                &mut self.costs[i * NCOST..(i + 1) * NCOST],
                &mut self.inputs[i * NA..(i + 1) * NA],
            );
            self.rewards[i] = 0.0;
            self.terminated[i] = false;
            self.truncated[i] = false;
        }
        Ok(())
    }

    /// Step every env with `actions` (`[n, 4]`, row-major).
    ///
    /// Actions are checked first (length, finiteness); on error nothing changes. In
    /// [`ActionMode::Normalized`] each component is clipped to [−1, 1] and mapped per rotor,
    /// piecewise linearly, onto `[u_min, hover, u_max]`; in [`ActionMode::Raw`] it is clipped to
    /// `[u_min, u_max]`. The plant advances by `dt` with the input and the disturbance force held,
    /// then reward, termination, truncation, the observation and, per the autoreset mode, a reset
    /// are computed. Batches of at least `parallel_threshold` envs run on rayon's threads.
    pub fn step(&mut self, actions: &[f32]) -> Result<()> {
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
        let ctx = &self.ctx;
        let d = ctx.obs_dim;
        if self.n >= ctx.cfg.parallel_threshold {
            (
                (self.slots.par_iter_mut(), actions.par_chunks(NA)),
                self.states.par_chunks_mut(NX),
                (self.obs.par_chunks_mut(d), self.refs.par_chunks_mut(NX)),
                (
                    self.final_obs.par_chunks_mut(d),
                    self.final_states.par_chunks_mut(NX),
                ),
                self.rewards.par_iter_mut(),
                self.terminated.par_iter_mut(),
                self.truncated.par_iter_mut(),
                self.times.par_iter_mut(),
                self.steps.par_iter_mut(),
                self.costs.par_chunks_mut(NCOST),
                self.inputs.par_chunks_mut(NA),
            )
                .into_par_iter()
                .with_min_len(64)
                .for_each(|((slot, a), x, o, fo, r, te, tr, t, st, c, u)| {
                    ctx.step_one(slot, a, x, o, fo, r, te, tr, t, st, c, u)
                });
        } else {
            for i in 0..self.n {
                ctx.step_one(
                    &mut self.slots[i],
                    &actions[i * NA..(i + 1) * NA],
                    &mut self.states[i * NX..(i + 1) * NX],
                    (
                        &mut self.obs[i * d..(i + 1) * d],
                        &mut self.refs[i * NX..(i + 1) * NX],
                    ),
                    (
                        &mut self.final_obs[i * d..(i + 1) * d],
                        &mut self.final_states[i * NX..(i + 1) * NX],
                    ),
                    &mut self.rewards[i],
                    &mut self.terminated[i],
                    &mut self.truncated[i],
                    &mut self.times[i],
                    &mut self.steps[i],
                    &mut self.costs[i * NCOST..(i + 1) * NCOST],
                    &mut self.inputs[i * NA..(i + 1) * NA],
                );
            }
        }
        Ok(())
    }

    /// States `[n, 12]`: `[x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]` (m, rad, m/s, rad/s; z up).
    pub fn states(&self) -> &[f64] {
        &self.states
    }

    /// Observations `[n, obs_dim]` (after a SAME_STEP autoreset: the reset observation).
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// Terminal observations `[n, obs_dim]` of the envs that ended in the last SAME_STEP step
    /// (rows of other envs are stale).
    pub fn final_observations(&self) -> &[f32] {
        &self.final_obs
    }

    /// Terminal states `[n, 12]` of the envs that ended in the last SAME_STEP step (rows of other
    /// envs are stale).
    pub fn final_states(&self) -> &[f64] {
        &self.final_states
    }

    /// Rewards `[n]` of the last step.
    pub fn rewards(&self) -> &[f64] {
        &self.rewards
    }

    /// Termination flags `[n]` of the last step.
    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }

    /// Truncation flags `[n]` of the last step.
    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    /// Episode time `[n]` [s] (after a SAME_STEP autoreset: 0).
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Steps taken in the current episode `[n]`.
    pub fn step_counts(&self) -> &[u32] {
        &self.steps
    }

    /// Unscaled cost terms `[n, 3]` of the last step: `e_pᵀQ_p e_p`, `e_aᵀQ_a e_a`, `r·UᵀU`.
    pub fn costs(&self) -> &[f64] {
        &self.costs
    }

    /// Rotor inputs `[n, 4]` [rad²/s²] applied in the last step (after clipping).
    pub fn inputs(&self) -> &[f64] {
        &self.inputs
    }

    /// Why env `i` terminated in its last step.
    pub fn done_reason(&self, i: usize) -> Result<DoneReason> {
        self.check_index(i)?;
        Ok(self.slots[i].reason)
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
        self.reference_state_at(i, self.times[i])
    }

    /// 12-state references `[n, 12]` of every env at its current time (position, yaw and
    /// velocity of the task; zero roll, pitch and rates: the seed's attitude reference), written
    /// with the observations.
    pub fn reference_states(&self) -> &[f64] {
        &self.refs
    }

    /// External force [N] (inertial frame) acting on env `i` during its next step.
    pub fn disturbance_force(&self, i: usize) -> Result<[f64; 3]> {
        self.check_index(i)?;
        let mut slot = self.slots[i].clone();
        let f = self.ctx.force_at(&mut slot, self.times[i]);
        Ok([f.x, f.y, f.z])
    }

    /// Overwrite env `i`'s state (12 finite values) and recompute its observation.
    pub fn set_state(&mut self, i: usize, x: &[f64]) -> Result<()> {
        self.check_index(i)?;
        if x.len() != NX {
            return Err(shape("state", "[12]".into(), x.len()));
        }
        quadnmpc_plant::error::ensure_finite("state", x)?;
        self.states[i * NX..(i + 1) * NX].copy_from_slice(x);
        let d = self.ctx.obs_dim;
        self.ctx.write_obs(
            x,
            self.slots[i].phase,
            self.times[i],
            (
                &mut self.obs[i * d..(i + 1) * d],
                &mut self.refs[i * NX..(i + 1) * NX],
            ),
        );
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
