//! The constants derived from a configuration ([`Ctx`]) and what one env does in a step:
//! physics, observation, reward and termination.

use nalgebra::Vector3;
use quadnmpc_plant::{simd, Input, State, Wrench, NX};
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

use super::*;
use crate::config::{
    ActionMode, AutoresetMode, EnvConfig, RewardKind, SceneSource, Task, TrackSpec, ESTIMATE_BLOCK,
    HISTORY_BLOCK,
};
use quadnmpc_plant::{Reference, Scene};

/// Most redraws of a random start (clear of the scene, or of a world's earlier vehicles).
pub(super) const START_REDRAWS: usize = 100;

/// Most surfaces an observation can hold ([`crate::ObstacleConfig::observe`]).
pub(super) const MAX_OBSERVED: usize = 64;

/// Constants derived once from the configuration.
#[derive(Debug, Clone)]
pub(super) struct Ctx {
    pub(super) cfg: EnvConfig,
    pub(super) reference: quadnmpc_plant::Reference,
    pub(super) hover: f64,
    pub(super) cos_max_tilt: f64,
    pub(super) max_err2: f64,
    /// Time between look-ahead points [s] and its sine/cosine.
    pub(super) look_dt: f64,
    pub(super) look_sc: (f64, f64),
    pub(super) obs_dim: usize,
    /// Offset of the obstacle entries in an observation row.
    pub(super) obstacles_at: usize,
    /// Offset of the history entries in an observation row.
    pub(super) history_at: usize,
    /// Offset of the estimate entries in an observation row (the end of the history entries).
    pub(super) estimate_at: usize,
    /// Segments reserved for each env's gust schedule ([`EnvConfig::gust_capacity`]).
    pub(super) gust_cap: usize,
    /// Offset of the neighbour entries in an observation row.
    pub(super) neighbours_at: usize,
    /// Each vehicle's reference in its world ([`crate::SwarmConfig::references`]).
    pub(super) vehicle_refs: Vec<Reference>,
}

/// Reference position [m] at reference time `t`, given `(sin t, cos t)` (the plant crate's
/// formula: [`Reference::position_sc`]).
#[inline]
fn ref_pos(r: &Reference, s: f64, c: f64, t: f64) -> [f64; 3] {
    r.position_sc(s, c, t).into()
}

/// Reference velocity [m/s] at reference time `t`, given `(sin t, cos t)`.
#[inline]
fn ref_vel(r: &Reference, s: f64, c: f64, t: f64) -> [f64; 3] {
    r.velocity_sc(s, c, t).into()
}

/// Reference yaw [rad] at reference time `t`, and whether it changes with time (a sampled
/// reference: the observation then holds the yaw error).
#[inline]
fn ref_yaw(r: &Reference, t: f64) -> (f64, bool) {
    match r {
        Reference::Samples(_) => (r.sample(t).yaw, true),
        Reference::Hover { yaw, .. } => (*yaw, false),
        Reference::Spiral | Reference::Figure8 => (0.0, false),
        Reference::Offset { base, .. } => ref_yaw(base, t),
    }
}

/// The reference of the episode in `slot`: its own (a [`Task::Track`] episode), its
/// vehicle's place in the world's layout, or the task's.
#[inline]
pub(super) fn episode_reference<'a>(
    ctx: &'a Ctx,
    own: &'a Option<Reference>,
    vehicle: u32,
) -> &'a Reference {
    match own {
        Some(r) => r,
        None => ctx
            .vehicle_refs
            .get(vehicle as usize)
            .unwrap_or(&ctx.reference),
    }
}

/// What the later vehicles of a world take from its first one at a reset.
#[derive(Debug, Clone, Copy)]
pub(super) struct WorldStart<'a> {
    /// The world's phase [s] (each vehicle adds its delay).
    pub(super) phase: f64,
    /// The first vehicle drew the seed's start.
    pub(super) seed_start: bool,
    /// The world's scene.
    pub(super) scene: Option<&'a Scene>,
}

impl Ctx {
    pub(super) fn new(cfg: EnvConfig) -> Self {
        let look_dt = cfg.dt * cfg.lookahead_stride as f64;
        let reference = cfg.task.reference();
        Self {
            hover: cfg.hover_input(),
            cos_max_tilt: cfg.termination.max_tilt.cos(),
            max_err2: cfg.termination.max_position_error.powi(2),
            look_dt,
            look_sc: look_dt.sin_cos(),
            obs_dim: cfg.obs_dim(),
            obstacles_at: 12 + 3 * cfg.lookahead,
            history_at: cfg.history_offset(),
            estimate_at: cfg.estimate_offset(),
            gust_cap: cfg.gust_capacity(),
            neighbours_at: cfg.neighbours_offset(),
            // (Validated with the configuration: building them cannot fail.)
            vehicle_refs: cfg.swarm.references(&reference).unwrap_or_default(),
            reference,
            cfg,
        }
    }

    /// Rotor input of one (finite) action row.
    #[inline]
    pub(super) fn input_of(&self, a: &[f32]) -> Input {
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
                let v = relative_curve((a[i] as f64).clamp(-1.0, 1.0), self.cfg.action_gain);
                (h * (1.0 + self.cfg.action_scale * v)).clamp(lo, hi)
            }
        })
    }

    /// Inverse of [`Ctx::input_of`] (after clipping `u` to the bounds).
    #[inline]
    pub(super) fn action_of(&self, u: f64) -> f32 {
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
            ActionMode::Relative => {
                let v = ((u / h - 1.0) / self.cfg.action_scale).clamp(-1.0, 1.0);
                relative_curve_inverse(v, self.cfg.action_gain) as f32
            }
        }
    }

    /// External force [N] on env `slot` at episode time `t` (advances the gust cursor).
    #[inline]
    pub(super) fn force_at(&self, slot: &mut Slot, t: f64) -> Vector3<f64> {
        slot.gust_cursor = gust_index(&slot.gusts, slot.gust_cursor, t);
        self.force_of(slot, t)
    }

    /// External force [N] on env `slot` at episode time `t` (at or after its gust cursor's
    /// time; changes nothing).
    #[inline]
    pub(super) fn force_of(&self, slot: &Slot, t: f64) -> Vector3<f64> {
        let mut f = Vector3::from(slot.wind);
        if let Some((t0, fs)) = self.cfg.disturbance.step {
            if t + TIME_EPS >= t0 {
                f += Vector3::from(fs);
            }
        }
        if !slot.gusts.is_empty() {
            let g = slot.gusts[gust_index(&slot.gusts, slot.gust_cursor, t)];
            if g.t_start <= t + TIME_EPS {
                f += Vector3::from(g.force);
            }
        }
        f
    }

    /// [`Self::write_obs`] of the measured state: `x` plus the configured measurement noise
    /// (drawn from `rng`; no draw when every σ is zero, so noise-free episodes are unchanged).
    /// Returns whether every entry fitted in float32, and the measured state.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn observe(
        &self,
        reference: &Reference,
        rng: &mut Xoshiro256PlusPlus,
        x: &[f64],
        phase: f64,
        t: f64,
        obs: &mut [f32],
        refx: &mut [f64],
    ) -> (bool, [f64; NX]) {
        let sigma = &self.cfg.measurement_noise;
        let mut measured = [0.0; NX];
        measured.copy_from_slice(x);
        if sigma.iter().all(|&s| s == 0.0) {
            return (self.write_obs(reference, x, phase, t, obs, refx), measured);
        }
        for (m, &s) in measured.iter_mut().zip(sigma) {
            let z: f64 = StandardNormal.sample(rng);
            *m += s * z;
        }
        (
            self.write_obs(reference, &measured, phase, t, obs, refx),
            measured,
        )
    }

    /// Observation row (and 12-state reference row) of state `x` at episode time `t` of an env
    /// with `phase`. Returns `false` if an entry did not fit in float32 (it is then saturated
    /// at ±`f32::MAX`).
    #[inline]
    pub(super) fn write_obs(
        &self,
        reference: &Reference,
        x: &[f64],
        phase: f64,
        t: f64,
        obs: &mut [f32],
        refx: &mut [f64],
    ) -> bool {
        let tr = phase + t;
        let (mut s, mut c) = tr.sin_cos();
        let p = ref_pos(reference, s, c, tr);
        let v = ref_vel(reference, s, c, tr);
        let (yaw, yaw_varies) = ref_yaw(reference, tr);
        refx.fill(0.0);
        refx[..3].copy_from_slice(&p);
        refx[5] = yaw;
        refx[6..9].copy_from_slice(&v);
        for k in 0..3 {
            obs[k] = (x[k] - p[k]) as f32;
            obs[3 + k] = x[3 + k] as f32;
            obs[6 + k] = (x[6 + k] - v[k]) as f32;
            obs[9 + k] = x[9 + k] as f32;
        }
        if yaw_varies {
            // A sampled reference turns: the policy sees its yaw error, as it is rewarded.
            obs[5] = (x[5] - refx[5]) as f32;
        }
        let (sh, ch) = self.look_sc;
        for j in 0..self.cfg.lookahead {
            // Rotate (sin, cos) by the look-ahead spacing: sin(a + h), cos(a + h).
            let s2 = s * ch + c * sh;
            c = c * ch - s * sh;
            s = s2;
            let tk = tr + (j + 1) as f64 * self.look_dt;
            let pk = ref_pos(reference, s, c, tk);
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

    /// Reset one env: draw its episode from its RNG and write its row. A later vehicle of a
    /// world takes the world's phase, start kind and scene from `world` instead of drawing them.
    /// Returns whether the seed's start was drawn.
    pub(super) fn reset_one(
        &self,
        slot: &mut Slot,
        r: &mut Row<'_>,
        world: Option<&WorldStart<'_>>,
    ) -> bool {
        let cfg = &self.cfg;
        // 0. The episode's reference (a track task draws one; the others draw nothing).
        if let Task::Track(spec) = &cfg.task {
            slot.reference = Some(draw_reference(spec, &mut slot.rng));
        }
        // 1. Parameters (domain randomisation).
        let mut p = cfg.params;
        let dr = &cfg.randomization;
        if !dr.is_off() {
            let rng = &mut slot.rng;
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
        slot.phase = world.map_or(0.0, |w| w.phase);
        r.x.fill(0.0);
        let seed_start = match world {
            Some(w) => w.seed_start,
            None => {
                init.randomize
                    && init.seed_start_probability > 0.0
                    && unit(&mut slot.rng) < init.seed_start_probability
            }
        };
        let delay = cfg.swarm.delay(slot.vehicle as usize);
        if delay != 0.0 {
            slot.phase += delay;
        }
        let reference = episode_reference(self, &slot.reference, slot.vehicle);
        if (!init.randomize || seed_start)
            && (cfg.obstacles.scene != SceneSource::None || cfg.swarm.is_multi())
        {
            // With obstacles or other vehicles a deterministic start is the reference's start
            // at rest (the origin, the seed's X(0), is on the ground plane, and shared).
            let (s, c) = slot.phase.sin_cos();
            r.x[..3].copy_from_slice(&ref_pos(reference, s, c, slot.phase));
        }
        if init.randomize && !seed_start {
            if init.random_phase && reference.is_periodic() && world.is_none() {
                slot.phase = uniform(&mut slot.rng, 0.0, std::f64::consts::TAU);
                if delay != 0.0 {
                    slot.phase += delay;
                }
            }
            self.draw_start(reference, &mut slot.rng, slot.phase, r.x);
        }
        // 3. Disturbances.
        let rng = &mut slot.rng;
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
        // 4. Obstacles (a random source draws its generator's seed; a fixed one draws nothing;
        // a later vehicle of a world takes the world's).
        match &cfg.obstacles.scene {
            SceneSource::None => slot.scene = None,
            _ if world.is_some() => slot.scene = world.and_then(|w| w.scene).cloned(),
            SceneSource::Fixed { scene } => {
                if slot.scene.as_ref() != Some(scene) {
                    slot.scene = Some(scene.clone());
                }
            }
            source => {
                let seed = slot.rng.next_u64();
                // (The source was built at validation; a seed cannot make it fail.)
                let reference = episode_reference(self, &slot.reference, slot.vehicle);
                slot.scene = source.scene(reference, seed).ok().flatten();
            }
        }
        // A random start clear of the scene's surfaces by `start_clearance` (redrawn after the
        // scene, so a start that is clear is the one drawn without the rule).
        if init.randomize && !seed_start {
            if let Some(scene) = slot.scene.as_ref() {
                let reference = episode_reference(self, &slot.reference, slot.vehicle);
                for _ in 0..START_REDRAWS {
                    let p = Vector3::new(r.x[0], r.x[1], r.x[2]);
                    if scene.obstacle_clearance(&p) >= cfg.obstacles.start_clearance {
                        break;
                    }
                    self.draw_start(reference, &mut slot.rng, slot.phase, r.x);
                }
            }
        }
        slot.needs_reset = false;
        slot.departed = false;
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
        r.obs[self.neighbours_at..].fill(0.0);
        self.observe_start(slot, r);
        seed_start
    }

    /// Observation, reference and clearance of a start state (episode time 0).
    pub(super) fn observe_start(&self, slot: &mut Slot, r: &mut Row<'_>) {
        let reference = episode_reference(self, &slot.reference, slot.vehicle);
        let (_, measured) = self.observe(
            reference,
            &mut slot.rng,
            r.x,
            slot.phase,
            0.0,
            r.obs,
            r.refx,
        );
        r.costs[COST_CLEARANCE] = self.sense(slot.scene.as_ref(), r.x, r.obs);
        if let Some(settings) = &self.cfg.estimator {
            // A fresh estimate from the start's measurement (reused in place after the first).
            match slot.observer.as_mut() {
                Some(o) => o.restart(measured),
                None => slot.observer = Some(Box::new(Observer::new(settings, measured))),
            }
            let at = self.estimate_at;
            r.obs[at..at + ESTIMATE_BLOCK].fill(0.0);
        }
    }

    /// Update env `slot`'s disturbance observer ([`EnvConfig::estimator`]) with the step just
    /// taken (input `u`, new measured state `measured`) and write its estimate into `obs`.
    #[inline]
    pub(super) fn estimate(
        &self,
        slot: &mut Slot,
        u: &Input,
        measured: [f64; NX],
        obs: &mut [f32],
    ) {
        let Some(settings) = &self.cfg.estimator else {
            return;
        };
        let o = slot
            .observer
            .get_or_insert_with(|| Box::new(Observer::new(settings, measured)));
        o.before.clone_from(&o.estimator);
        o.measured_before = o.measured;
        o.input.copy_from_slice(u.as_slice());
        self.update_observer(o, measured, obs);
    }

    /// [`BatchEnv::set_state`]'s part: after `steps ≥ 1` steps, redo `slot`'s last observer
    /// update as if `x` had been measured after it; at the start, `x` is the start's
    /// measurement. Writes the estimate into `obs`.
    pub(super) fn remeasure(&self, slot: &mut Slot, steps: u32, x: &[f64], obs: &mut [f32]) {
        let Some(o) = slot.observer.as_mut() else {
            return;
        };
        let mut measured = [0.0; NX];
        measured.copy_from_slice(x);
        if steps == 0 {
            o.measured = measured;
            o.measured_before = measured;
            return;
        }
        o.estimator.clone_from(&o.before);
        self.update_observer(o, measured, obs);
    }

    /// One update of `o` from its `measured_before` under its `input` to `measured`, and its
    /// estimate into `obs`'s block.
    fn update_observer(&self, o: &mut Observer, measured: [f64; NX], obs: &mut [f32]) {
        let cfg = &self.cfg;
        let p = &cfg.params;
        let (prev, now) = (State::from(o.measured_before), State::from(measured));
        let u = Input::from(o.input);
        o.estimator
            .update(p, cfg.integrator, cfg.substeps, &prev, &u, &now, cfg.dt);
        o.measured = measured;
        let w = o.estimator.estimate();
        let gains = o.estimator.input_gains();
        let inertia = [p.ixx, p.iyy, p.izz];
        let block = &mut obs[self.estimate_at..self.estimate_at + ESTIMATE_BLOCK];
        for k in 0..3 {
            block[k] = (w.force[k] / p.mass) as f32;
            block[3 + k] = (w.torque[k] / inertia[k]) as f32;
        }
        for k in 0..4 {
            block[6 + k] = (gains[k] - 1.0) as f32;
        }
    }

    /// Draw a random start around `reference`'s state at `phase` into `x`.
    pub(super) fn draw_start(
        &self,
        reference: &Reference,
        rng: &mut Xoshiro256PlusPlus,
        phase: f64,
        x: &mut [f64],
    ) {
        let init = &self.cfg.init;
        let (s, c) = phase.sin_cos();
        let pr = ref_pos(reference, s, c, phase);
        let vr = ref_vel(reference, s, c, phase);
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

    /// The obstacle part of the observation (its last [`crate::ObstacleConfig::obs_dim`]
    /// entries of `obs`) at the true position of `x`; returns the clearance to the nearest
    /// surface [m] (+∞ without a scene). Allocates nothing.
    #[inline]
    pub(super) fn sense(&self, scene: Option<&Scene>, x: &[f64], obs: &mut [f32]) -> f64 {
        let Some(scene) = scene else {
            return f64::INFINITY;
        };
        let o = &self.cfg.obstacles;
        let p = Vector3::new(x[0], x[1], x[2]);
        // The `observe` nearest surfaces within range, nearest first (insertion into a small
        // sorted array; ties keep the lower index).
        let mut near = [(f64::INFINITY, Vector3::zeros()); MAX_OBSERVED];
        let (k, mut count) = (o.observe.min(MAX_OBSERVED), 0usize);
        let mut nearest = f64::INFINITY;
        for s in scene.surfaces(&p) {
            nearest = nearest.min(s.clearance);
            if k == 0 || s.clearance >= o.range {
                continue;
            }
            let at = near[..count].partition_point(|(c, _)| *c <= s.clearance);
            if at < k {
                let end = count.min(k - 1);
                near.copy_within(at..end, at + 1);
                near[at] = (s.clearance, s.gradient);
                count = (count + 1).min(k);
            }
        }
        let cells = &mut obs[self.obstacles_at..self.obstacles_at + 4 * o.observe];
        for (j, cell) in cells.chunks_exact_mut(4).enumerate() {
            if j < count {
                let (c, g) = near[j];
                // From the vehicle's centre to the surface's nearest point.
                let to = -g * (c + scene.vehicle_radius());
                cell.copy_from_slice(&[to.x as f32, to.y as f32, to.z as f32, c as f32]);
            } else {
                cell.copy_from_slice(&[0.0, 0.0, 0.0, o.range as f32]);
            }
        }
        nearest
    }

    /// Push the step just taken onto the history entries of `obs` (the oldest block drops
    /// out): the action of input `u` and the change of the first 12 entries from `before`.
    #[inline]
    pub(super) fn record(&self, u: &Input, before: &[f32; 12], obs: &mut [f32]) {
        let (at, end) = (self.history_at, self.estimate_at);
        obs.copy_within(at..end - HISTORY_BLOCK, at + HISTORY_BLOCK);
        let (head, block) = obs.split_at_mut(at);
        for (k, b) in block[..4].iter_mut().enumerate() {
            *b = self.action_of(u[k]);
        }
        for ((b, &now), &was) in block[4..HISTORY_BLOCK]
            .iter_mut()
            .zip(&head[..12])
            .zip(before)
        {
            *b = delta(now, was);
        }
    }

    /// Step one env (see [`BatchEnv::step`]); `terminal` is the env's row of the terminal
    /// buffers (SAME_STEP autoreset only).
    #[inline]
    pub(super) fn step_one(
        &self,
        slot: &mut Slot,
        action: &[f32],
        r: &mut Row<'_>,
        terminal: Option<&mut Row<'_>>,
        next: Option<&[f64]>,
    ) {
        let cfg = &self.cfg;
        if self.resets_instead(slot) {
            self.reset_one(slot, r, None);
            return;
        }
        self.advance(slot, action, r, next);
        if *r.term || *r.trunc {
            match cfg.autoreset {
                AutoresetMode::Disabled => {}
                AutoresetMode::NextStep => slot.needs_reset = true,
                AutoresetMode::SameStep => {
                    if let Some(t) = terminal {
                        t.copy_from(r);
                    }
                    let (reward, term, trunc) = (*r.reward, *r.term, *r.trunc);
                    self.reset_one(slot, r, None);
                    // Gymnasium's SAME_STEP: the step returns the terminal reward and flags
                    // with the reset observation; the info (and these rows) are the reset's.
                    (*r.reward, *r.term, *r.trunc) = (reward, term, trunc);
                }
            }
        }
    }

    /// Whether the next step of `slot` is its NEXT_STEP autoreset (no physics).
    #[inline]
    pub(super) fn resets_instead(&self, slot: &Slot) -> bool {
        self.cfg.autoreset == AutoresetMode::NextStep && slot.needs_reset
    }

    /// The physics of the next step of up to [`simd::LANES`] envs in one group of lanes:
    /// `next` `[m, 12]` receives the states after `actions` `[m, 4]` from `states` `[m, 12]` at
    /// episode times `times` `[m]` (each env's own parameters and force; the force's gust cursor
    /// moves as in [`Self::advance`]). Envs about to autoreset and departed vehicles are left
    /// out (their rows of `next` are meaningless). Each row is bit for bit what
    /// [`Self::advance`] computes.
    pub(super) fn physics_group(
        &self,
        slots: &mut [Slot],
        actions: &[f32],
        times: &[f64],
        states: &[f64],
        next: &mut [f64],
    ) {
        let m = slots.len();
        let mut inputs = [0.0; simd::LANES * NA];
        let mut forces = [0.0; simd::LANES * 3];
        next.copy_from_slice(states);
        for (j, slot) in slots.iter_mut().enumerate() {
            let u = if self.resets_instead(slot) || slot.departed {
                Input::repeat(self.hover)
            } else {
                let f = self.force_at(slot, times[j]);
                forces[3 * j..3 * j + 3].copy_from_slice(f.as_slice());
                self.input_of(&actions[j * NA..(j + 1) * NA])
            };
            inputs[j * NA..(j + 1) * NA].copy_from_slice(u.as_slice());
        }
        let params: [&QuadParams; simd::LANES] =
            std::array::from_fn(|j| &slots[j.min(m - 1)].params);
        simd::step_rows_each(
            self.cfg.integrator,
            &params[..m],
            next,
            &inputs[..m * NA],
            &forces[..m * 3],
            self.cfg.dt,
            self.cfg.substeps,
        );
    }

    /// One step of one env without its autoreset: physics (unless given: `next` [12], the
    /// state [`Self::physics_group`] computed), observation, reward, flags.
    #[inline]
    pub(super) fn advance(
        &self,
        slot: &mut Slot,
        action: &[f32],
        r: &mut Row<'_>,
        next: Option<&[f64]>,
    ) {
        let cfg = &self.cfg;
        let u = self.input_of(action);
        let s1 = match next {
            Some(x) => State::from_column_slice(x),
            None => {
                let w = Wrench::from_force(self.force_at(slot, *r.time));
                let s0 = State::from_column_slice(r.x);
                simd::step_one(
                    cfg.integrator,
                    &slot.params,
                    &s0,
                    &u,
                    &w,
                    cfg.dt,
                    cfg.substeps,
                )
            }
        };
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
        let reference = episode_reference(self, &slot.reference, slot.vehicle);
        let p = ref_pos(reference, s, c, tr);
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
        let mut before = [0.0f32; 12];
        before.copy_from_slice(&r.obs[..12]);
        let (obs_fits, measured) = self.observe(
            reference,
            &mut slot.rng,
            r.x,
            slot.phase,
            *r.time,
            r.obs,
            r.refx,
        );
        let clearance = self.sense(slot.scene.as_ref(), r.x, r.obs);
        if cfg.history > 0 {
            self.record(&u, &before, r.obs);
        }
        self.estimate(slot, &u, measured, r.obs);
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
        r.costs[..3].copy_from_slice(&costs);
        let collided = clearance < 0.0;
        r.costs[COST_SAFETY] = if collided { 1.0 } else { 0.0 };
        r.costs[COST_CLEARANCE] = clearance;
        if reason == DoneReason::None {
            if collided && cfg.obstacles.terminate_on_collision {
                reason = DoneReason::Collision;
            } else if tilted(r.x[3], r.x[4], self.cos_max_tilt) {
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
                let e_a = [r.x[3], r.x[4], r.x[5] - r.refx[5]];
                let du = u
                    .iter()
                    .map(|ui| (ui / self.hover - 1.0).powi(2))
                    .sum::<f64>()
                    / 4.0;
                [
                    -rw.w_position * sat(err2 / (rw.position_scale * rw.position_scale)),
                    -rw.w_attitude * norm(e_a),
                    -rw.w_input * du,
                    penalty,
                    -rw.w_velocity * norm(e_v),
                    rw.alive,
                ]
            }
        };
        r.terms.copy_from_slice(&terms);
        *r.reward = sum_terms(r.terms);
    }

    /// Terminate a row's episode for `reason` after its step (a vehicle–vehicle collision):
    /// the flag, the reason and the termination penalty in its reward.
    pub(super) fn terminate(&self, reason: DoneReason, r: &mut Row<'_>) {
        *r.reason = reason;
        *r.term = true;
        r.terms[3] =
            -self.cfg.reward.termination_penalty * self.cfg.remaining_steps(*r.steps) as f64;
        *r.reward = sum_terms(r.terms);
    }
}

/// One draw of [`TrackSpec`]'s distribution from `rng` (see its documentation).
fn draw_reference(spec: &TrackSpec, rng: &mut Xoshiro256PlusPlus) -> Reference {
    if unit(rng) < spec.seed_tasks {
        let k = (unit(rng) * TrackSpec::SEED_TASKS.len() as f64) as usize;
        return TrackSpec::SEED_TASKS[k.min(TrackSpec::SEED_TASKS.len() - 1)].reference();
    }
    // (The limits were validated with the config: a seed cannot make the draw fail.)
    Reference::random(rng.next_u64(), &spec.limits).unwrap_or(Reference::Figure8)
}

/// The relative map's curve `g·a + (1 − g)·a³` on `a ∈ [−1, 1]` (onto [−1, 1], odd, increasing
/// for `g ∈ (0, 1]`; `g = 1` is the identity).
#[inline]
fn relative_curve(a: f64, g: f64) -> f64 {
    if g == 1.0 {
        a
    } else {
        a * (g + (1.0 - g) * a * a)
    }
}

/// The `a ∈ [−1, 1]` with `relative_curve(a, g) = v`, `v ∈ [−1, 1]`: Cardano's root of the
/// depressed cubic `a³ + p·a − v/(1 − g)`, `p = g/(1 − g) > 0` (one real root), polished by two
/// Newton steps (the two cube roots nearly cancel as `g → 1`).
#[inline]
fn relative_curve_inverse(v: f64, g: f64) -> f64 {
    if g == 1.0 {
        return v;
    }
    let (p, q) = (g / (1.0 - g), -v / (1.0 - g));
    let d = (q * q / 4.0 + p * p * p / 27.0).sqrt();
    let mut a = (-q / 2.0 + d).cbrt() + (-q / 2.0 - d).cbrt();
    for _ in 0..2 {
        let slope = g + 3.0 * (1.0 - g) * a * a;
        a -= (relative_curve(a, g) - v) / slope;
    }
    a.clamp(-1.0, 1.0)
}

/// The reward: the terms added in their order.
#[inline]
fn sum_terms(t: &[f64]) -> f64 {
    ((((t[0] + t[1]) + t[2]) + t[3]) + t[4]) + t[5]
}

/// `now − was` in float32, saturated at ±`f32::MAX` (two saturated entries of opposite sign).
#[inline]
pub(super) fn delta(now: f32, was: f32) -> f32 {
    (now as f64 - was as f64).clamp(-F32_CAP, F32_CAP) as f32
}

/// The gust segment in force at `t`, searching on from `cursor` (schedules only move forward).
#[inline]
fn gust_index(gusts: &[Gust], mut cursor: usize, t: f64) -> usize {
    while cursor + 1 < gusts.len() && gusts[cursor + 1].t_start <= t + TIME_EPS {
        cursor += 1;
    }
    cursor
}

/// Whether roll `phi` and pitch `theta` [rad] tilt the body z axis past the tilt limit,
/// `cos φ · cos θ < cos_max`. Small angles skip the cosines: `cos φ cos θ ≥ 1 − (φ² + θ²)/2`
/// (`cos x ≥ 1 − x²/2`, and `(1 − a)(1 − b) ≥ 1 − a − b` for `a, b ≤ 1`), so when that bound
/// is already at or above `cos_max` the answer is no, as the cosines would give.
#[inline]
fn tilted(phi: f64, theta: f64, cos_max: f64) -> bool {
    let a2 = phi * phi + theta * theta;
    if a2 <= 2.0 && 1.0 - 0.5 * a2 >= cos_max {
        return false;
    }
    phi.cos() * theta.cos() < cos_max
}

#[cfg(test)]
mod tests {
    use super::{relative_curve, relative_curve_inverse, tilted};

    /// The inverse undoes the curve on a grid of actions and gains, the curve keeps its ends and
    /// its slope at 0 is `g`.
    #[test]
    fn the_relative_curve_inverts() {
        for g in [1e-3, 0.1, 0.25, 0.5, 0.9, 0.999_999, 1.0] {
            assert_eq!(relative_curve(1.0, g), 1.0);
            assert_eq!(relative_curve(-1.0, g), -1.0);
            let h = 1e-6;
            let slope = (relative_curve(h, g) - relative_curve(-h, g)) / (2.0 * h);
            assert!((slope - g).abs() < 1e-9, "{g}: slope {slope}");
            for i in -100..=100 {
                let a = i as f64 / 100.0;
                let back = relative_curve_inverse(relative_curve(a, g), g);
                assert!((back - a).abs() < 1e-12, "{g} {a} -> {back}");
            }
        }
    }

    /// The small-angle shortcut answers as the cosines do, on a grid through the limits.
    #[test]
    fn tilt_shortcut_agrees_with_the_cosines() {
        for max_tilt in [0.05f64, 0.5, 1.0, 1.4, 3.0] {
            let c = max_tilt.cos();
            for i in -400..=400 {
                for j in -40..=40 {
                    let (phi, theta) = (i as f64 * 0.01, j as f64 * 0.037);
                    let want = phi.cos() * theta.cos() < c;
                    assert_eq!(tilted(phi, theta, c), want, "{phi} {theta} {max_tilt}");
                }
            }
        }
        assert!(!tilted(f64::NAN, 0.0, 0.5) && !tilted(0.0, f64::NAN, 0.5));
    }
}
