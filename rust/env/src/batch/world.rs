//! Worlds of several vehicles ([`crate::SwarmConfig`]): a world's reset, the coupling of its
//! vehicles after each step (separation, contact, neighbour observations) and its end.

use super::ctx::{Ctx, WorldStart, START_REDRAWS};
use super::*;
use crate::swarm::{EndScope, MAX_VEHICLES, NEIGHBOUR_BLOCK};

impl<'a> StepRowsMut<'a> {
    /// Rows `start..start + count` (each `d` observation entries wide).
    pub(super) fn into_range(self, start: usize, count: usize, d: usize) -> StepRowsMut<'a> {
        let r = |w: usize| start * w..(start + count) * w;
        StepRowsMut {
            states: &mut self.states[r(NX)],
            obs: &mut self.obs[r(d)],
            refs: &mut self.refs[r(NX)],
            rewards: &mut self.rewards[r(1)],
            reward_terms: &mut self.reward_terms[r(NREWARD)],
            terminated: &mut self.terminated[r(1)],
            truncated: &mut self.truncated[r(1)],
            times: &mut self.times[r(1)],
            steps: &mut self.steps[r(1)],
            costs: &mut self.costs[r(NCOST)],
            inputs: &mut self.inputs[r(NA)],
            reasons: &mut self.reasons[r(1)],
        }
    }

    /// Consecutive blocks of `m` rows, in parallel.
    pub(super) fn into_par_blocks(
        self,
        m: usize,
        d: usize,
    ) -> impl IndexedParallelIterator<Item = StepRowsMut<'a>> {
        (
            (
                self.states.par_chunks_mut(m * NX),
                self.obs.par_chunks_mut(m * d),
                self.refs.par_chunks_mut(m * NX),
                self.rewards.par_chunks_mut(m),
            ),
            (
                self.reward_terms.par_chunks_mut(m * NREWARD),
                self.terminated.par_chunks_mut(m),
                self.truncated.par_chunks_mut(m),
                self.times.par_chunks_mut(m),
            ),
            (
                self.steps.par_chunks_mut(m),
                self.costs.par_chunks_mut(m * NCOST),
                self.inputs.par_chunks_mut(m * NA),
                self.reasons.par_chunks_mut(m),
            ),
        )
            .into_par_iter()
            .map(
                |(
                    (states, obs, refs, rewards),
                    (reward_terms, terminated, truncated, times),
                    (steps, costs, inputs, reasons),
                )| StepRowsMut {
                    states,
                    obs,
                    refs,
                    rewards,
                    reward_terms,
                    terminated,
                    truncated,
                    times,
                    steps,
                    costs,
                    inputs,
                    reasons,
                },
            )
    }
}

/// Position (or, at offset 6, velocity) of row `j` of `states`.
#[inline]
fn vec3(states: &[f64], j: usize, at: usize) -> [f64; 3] {
    let o = j * NX + at;
    [states[o], states[o + 1], states[o + 2]]
}

#[inline]
fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

impl Ctx {
    /// Reset one world (`slots` and `rows` of its `M` vehicles): vehicle 0 draws the world's
    /// phase, start kind and scene, the others take them and draw their own start (redrawn,
    /// up to [`START_REDRAWS`] times, while it overlaps an earlier vehicle's sphere or is
    /// closer to the scene than [`crate::ObstacleConfig::start_clearance`]).
    pub(super) fn reset_world(&self, slots: &mut [Slot], rows: &mut StepRowsMut<'_>) {
        let d = self.obs_dim;
        let (first, rest) = slots.split_first_mut().expect("a world has a vehicle");
        let seed_start = self.reset_one(first, &mut rows.reborrow().into_row(0, d), None);
        let start = WorldStart {
            phase: first.phase - self.cfg.swarm.delay(0),
            seed_start,
            scene: first.scene.as_ref(),
        };
        let random = self.cfg.init.randomize && !seed_start;
        let contact = 2.0 * self.cfg.swarm.radius;
        for (k, slot) in rest.iter_mut().enumerate() {
            let m = k + 1;
            self.reset_one(slot, &mut rows.reborrow().into_row(m, d), Some(&start));
            for _ in 0..START_REDRAWS {
                let p = vec3(rows.states, m, 0);
                let overlaps = (0..m).any(|j| dist(p, vec3(rows.states, j, 0)) < contact);
                let blocked = slot.scene.as_ref().is_some_and(|s| {
                    s.obstacle_clearance(&nalgebra::Vector3::from(p))
                        < self.cfg.obstacles.start_clearance
                });
                if !(random && (overlaps || blocked)) {
                    break;
                }
                let mut row = rows.reborrow().into_row(m, d);
                let reference = ctx::episode_reference(self, &slot.reference, slot.vehicle);
                self.draw_start(reference, &mut slot.rng, slot.phase, row.x);
                self.observe_start(slot, &mut row);
            }
        }
        self.couple(slots, rows);
    }

    /// The coupling of a world's vehicles at their current states: each present vehicle's
    /// neighbour entries and its clearance (the nearest of its obstacle surface and another
    /// vehicle's sphere). Returns the vehicles in contact with another (a bit each).
    pub(super) fn couple(&self, slots: &[Slot], rows: &mut StepRowsMut<'_>) -> u64 {
        let (m, d) = (slots.len(), self.obs_dim);
        let sw = &self.cfg.swarm;
        let (k, at) = (sw.neighbours, self.neighbours_at);
        let range = sw.neighbour_range.unwrap_or(f64::INFINITY);
        let contact = 2.0 * sw.radius;
        let mut touching = 0u64;
        for i in 0..m {
            if slots[i].departed {
                continue;
            }
            let (pi, vi) = (vec3(rows.states, i, 0), vec3(rows.states, i, 6));
            // The k nearest present others, nearest first (ties keep the lower index).
            let mut near = [(f64::INFINITY, 0usize); MAX_VEHICLES];
            let (mut count, mut nearest) = (0usize, f64::INFINITY);
            for j in (0..m).filter(|&j| j != i && !slots[j].departed) {
                let dj = dist(pi, vec3(rows.states, j, 0));
                nearest = nearest.min(dj);
                if k == 0 || dj > range {
                    continue;
                }
                let pos = near[..count].partition_point(|(c, _)| *c <= dj);
                if pos < k {
                    let end = count.min(k - 1);
                    near.copy_within(pos..end, pos + 1);
                    near[pos] = (dj, j);
                    count = (count + 1).min(k);
                }
            }
            let cells = &mut rows.obs[i * d + at..i * d + at + NEIGHBOUR_BLOCK * k];
            for (c, cell) in cells.chunks_exact_mut(NEIGHBOUR_BLOCK).enumerate() {
                if c < count {
                    let j = near[c].1;
                    let (pj, vj) = (vec3(rows.states, j, 0), vec3(rows.states, j, 6));
                    let f = |a: f64, b: f64| (a - b).clamp(-F32_CAP, F32_CAP) as f32;
                    for e in 0..3 {
                        cell[e] = f(pj[e], pi[e]);
                        cell[3 + e] = f(vj[e], vi[e]);
                    }
                    cell[6] = 1.0;
                } else {
                    cell.fill(0.0);
                }
            }
            let costs = &mut rows.costs[i * NCOST..(i + 1) * NCOST];
            let clearance = nearest - contact;
            if clearance < costs[COST_CLEARANCE] {
                costs[COST_CLEARANCE] = clearance;
            }
            if clearance < 0.0 {
                touching |= 1 << i;
                costs[COST_SAFETY] = 1.0;
            }
        }
        touching
    }

    /// Step one world: its vehicles, their coupling, the collisions' terminations, the world's
    /// end and its autoreset. `fin`: the world's terminal rows (SAME_STEP only).
    pub(super) fn step_world(
        &self,
        slots: &mut [Slot],
        actions: &[f32],
        mut rows: StepRowsMut<'_>,
        mut fin: Option<StepRowsMut<'_>>,
    ) {
        let (m, d) = (slots.len(), self.obs_dim);
        let cfg = &self.cfg;
        if cfg.autoreset == AutoresetMode::NextStep && slots[0].needs_reset {
            self.reset_world(slots, &mut rows);
            return;
        }
        // The vehicles' physics in groups of lanes, then each vehicle's step from it.
        let mut next = [0.0; MAX_VEHICLES * NX];
        let next = &mut next[..m * NX];
        let lanes = simd::LANES;
        for ((group, a), (t, (x, nx))) in
            slots.chunks_mut(lanes).zip(actions.chunks(lanes * NA)).zip(
                rows.times.chunks(lanes).zip(
                    rows.states
                        .chunks(lanes * NX)
                        .zip(next.chunks_mut(lanes * NX)),
                ),
            )
        {
            self.physics_group(group, a, t, x, nx);
        }
        for (j, slot) in slots.iter_mut().enumerate() {
            let mut row = rows.reborrow().into_row(j, d);
            if slot.departed {
                // Held where it left: no reward, no flags.
                *row.reward = 0.0;
                row.terms.fill(0.0);
                (*row.term, *row.trunc, *row.reason) = (false, false, DoneReason::None);
                row.costs[..=COST_SAFETY].fill(0.0);
                continue;
            }
            let a = &actions[j * NA..(j + 1) * NA];
            self.advance(slot, a, &mut row, Some(&next[j * NX..(j + 1) * NX]));
        }
        let touching = self.couple(slots, &mut rows);
        if cfg.swarm.terminate_on_collision && touching != 0 {
            for j in (0..m).filter(|j| touching & (1 << j) != 0) {
                let mut row = rows.reborrow().into_row(j, d);
                if !row.reason.terminates() {
                    self.terminate(DoneReason::Collision, &mut row);
                }
            }
        }
        let present = |j: &usize| !slots[*j].departed;
        let any_term = (0..m).filter(present).any(|j| rows.terminated[j]);
        let any_trunc = (0..m).filter(present).any(|j| rows.truncated[j]);
        let ends = match cfg.swarm.end {
            EndScope::World => {
                if any_term {
                    for j in (0..m).filter(present) {
                        if !rows.terminated[j] {
                            rows.truncated[j] = true;
                            if rows.reasons[j] == DoneReason::None {
                                rows.reasons[j] = DoneReason::Partner;
                            }
                        }
                    }
                }
                any_term || any_trunc
            }
            EndScope::Vehicle => {
                for (j, slot) in slots.iter_mut().enumerate() {
                    if !slot.departed && rows.terminated[j] {
                        slot.departed = true;
                    }
                }
                any_trunc || slots.iter().all(|s| s.departed)
            }
        };
        if !ends {
            return;
        }
        match cfg.autoreset {
            AutoresetMode::Disabled => {}
            AutoresetMode::NextStep => slots.iter_mut().for_each(|s| s.needs_reset = true),
            AutoresetMode::SameStep => {
                let mut flags = [(0.0, false, false); MAX_VEHICLES];
                for (j, f) in flags.iter_mut().enumerate().take(m) {
                    *f = (rows.rewards[j], rows.terminated[j], rows.truncated[j]);
                    if let Some(fin) = fin.as_mut() {
                        let src = rows.reborrow().into_row(j, d);
                        fin.reborrow().into_row(j, d).copy_from(&src);
                    }
                }
                self.reset_world(slots, &mut rows);
                for (j, f) in flags.iter().enumerate().take(m) {
                    (rows.rewards[j], rows.terminated[j], rows.truncated[j]) = *f;
                }
            }
        }
    }
}
