//! The obstacle rows of the QP (see [`crate::ObstacleConstraints`]): at each linearisation, the
//! surfaces in reach of each stage's predicted position `p̄ = p(X_{k+1})`, nearest first, fill
//! the stage's slots (ordered by surface index, so that a set that does not change keeps its
//! rows and multipliers), each as the linearised constraint
//! `c(p̄) + g·(p − p̄) + s_k ≥ margin + δ_k`, i.e. the row
//! `−g·p − s_k ≤ c(p̄) − g·p̄ − margin − δ_k`, with `c` the clearance, `g` its gradient and
//! `δ_k` the chord tightening of [`crate::ObstacleConstraints::between_samples`] (0 for the
//! ground plane and moving planes). A slot without a surface is `−s_k ≤ 1` (never active).
//! The ℓ1 merit counts `Σ_k max(0, margin − c_min(p_k) − s_k)`, `c_min` the smallest of the
//! nearest obstacle's clearance less `δ_k`, the ground's and the planes'. Moving planes
//! ([`Nmpc::set_moving_planes`]) are surfaces of their stage (indexed after the scene's
//! surfaces, so that a plane keeps its slot).

use nalgebra::Vector3;
use quadnmpc_plant::dynamics::{X, Y, Z};
use quadnmpc_plant::scene::Surface;

use super::structure::UNUSED_OBSTACLE_ROW;
use super::{MovingPlanes, Nmpc};

impl MovingPlanes {
    /// Plane `j` at stage `k` (1..=N) as a surface seen from `p`, indexed `base + j`.
    #[inline]
    fn surface(&self, n: usize, j: usize, k: usize, p: &Vector3<f64>, base: usize) -> Surface {
        let i = j * n + k - 1;
        let g = self.normals[i];
        Surface {
            index: base + j,
            clearance: g.dot(&(p - self.points[i])),
            gradient: g,
        }
    }

    /// The clearance from the nearest plane at stage `k` (+∞ without planes).
    pub(super) fn clearance(&self, n: usize, k: usize, p: &Vector3<f64>) -> f64 {
        (0..self.count)
            .map(|j| self.surface(n, j, k, p, 0).clearance)
            .fold(f64::INFINITY, f64::min)
    }
}

impl Nmpc {
    /// Predicted position of stage k (k = 1..N) in `z`.
    pub(super) fn position(&self, z: &[f64], k: usize) -> Vector3<f64> {
        let o = self.st.lay.x(k);
        Vector3::new(z[o + X], z[o + Y], z[o + Z])
    }

    /// How much more than the margin stage `k`'s (0-based: position `X_{k+1}`) rows for the
    /// scene's obstacles ask at `z` ([`crate::ObstacleConstraints::between_samples`]).
    fn chord_tightening(&self, z: &[f64], k: usize) -> f64 {
        let o = &self.settings.soft.obstacles;
        let Some(scene) = self.scene.as_ref().filter(|_| o.between_samples) else {
            return 0.0;
        };
        let n = self.st.lay.n;
        // Positions P_0 (measured) … P_N; this stage is P_{k+1}.
        let at = |j: usize| {
            if j == 0 {
                Vector3::new(self.it.x0[X], self.it.x0[Y], self.it.x0[Z])
            } else {
                self.position(z, j)
            }
        };
        let j = k + 1;
        let (lo, hi) = (j - 1, (j + 1).min(n));
        // The longer chord, and the largest second difference of the positions around it
        // (a path of acceleration a leaves its chord by a·T²/8 ≈ |P_{i+1} − 2P_i + P_{i−1}|/8).
        let l2 = (lo..hi)
            .map(|i| (at(i + 1) - at(i)).norm_squared())
            .fold(0.0, f64::max);
        let bend = (lo.max(1)..hi.min(n - 1) + 1)
            .map(|i| (at(i + 1) - 2.0 * at(i) + at(i - 1)).norm())
            .fold(0.0, f64::max);
        l2 / (8.0 * (scene.vehicle_radius() + o.margin)) + bend / 8.0
    }

    /// Write the obstacle rows linearised at `it.z` into `A`'s triplets and `b` (before
    /// `A` is scattered); returns [`Self::obstacle_violation`] at `it.z`. Nothing without a
    /// scene.
    pub(super) fn linearize_obstacles(&mut self) -> f64 {
        let (Some(scene), Some(sj)) = (self.scene.as_ref(), self.st.lay.s_obs) else {
            return 0.0;
        };
        let lay = &self.st.lay;
        let o = &self.settings.soft.obstacles;
        let sp = &self.planes;
        let obstacles = scene.obstacles().len();
        let base = obstacles + 1;
        let mut violation = 0.0;
        for k in 0..lay.n {
            let p = self.position(&self.it.z, k + 1);
            let extra = self.chord_tightening(&self.it.z, k);
            // (The ground plane and the moving planes are not tightened.)
            let tighten = |s: &Surface| if s.index < obstacles { extra } else { 0.0 };
            let near = &mut self.ws.near;
            scene.near(&p, o.slots, o.reach, near);
            if sp.count > 0 {
                near.extend(
                    (0..sp.count)
                        .map(|j| sp.surface(lay.n, j, k + 1, &p, base))
                        .filter(|s| s.clearance < o.reach),
                );
                near.sort_unstable_by(|a, b| {
                    a.clearance
                        .total_cmp(&b.clearance)
                        .then(a.index.cmp(&b.index))
                });
                near.truncate(o.slots);
            }
            if !near.is_empty() {
                let slack = self.it.z[lay.slack(k, sj)];
                let worst = near
                    .iter()
                    .map(|s| s.clearance - tighten(s))
                    .fold(f64::INFINITY, f64::min);
                violation += (o.margin - worst - slack).max(0.0);
            }
            near.sort_unstable_by_key(|s| s.index);
            let t0 = self.st.trip_obs[k];
            for j in 0..lay.obs_slots {
                let row = lay.row_obs + lay.obs_slots * k + j;
                let t = &mut self.qp.a.trip[t0 + 3 * j..t0 + 3 * j + 3];
                match near.get(j) {
                    Some(s) => {
                        let g = s.gradient;
                        t.copy_from_slice(&[-g.x, -g.y, -g.z]);
                        self.qp.b[row] = s.clearance - g.dot(&p) - o.margin - tighten(s);
                    }
                    None => {
                        t.fill(0.0);
                        self.qp.b[row] = UNUSED_OBSTACLE_ROW;
                    }
                }
            }
        }
        violation
    }

    /// `Σ_k max(0, margin − c_min(p_k) − s_k)` at `z` (0 without a scene): how far the plan's
    /// positions are inside the margin beyond what their slacks pay for.
    pub(super) fn obstacle_violation(&self, z: &[f64]) -> f64 {
        let (Some(scene), Some(sj)) = (self.scene.as_ref(), self.st.lay.s_obs) else {
            return 0.0;
        };
        let lay = &self.st.lay;
        let o = &self.settings.soft.obstacles;
        let ground = |p: &Vector3<f64>| {
            scene
                .ground()
                .map_or(f64::INFINITY, |g| p.z - g - scene.vehicle_radius())
        };
        (0..lay.n)
            .map(|k| {
                let p = self.position(z, k + 1);
                let c = (scene.obstacle_clearance(&p) - self.chord_tightening(z, k))
                    .min(ground(&p))
                    .min(self.planes.clearance(lay.n, k + 1, &p));
                (o.margin - c - z[lay.slack(k, sj)]).max(0.0)
            })
            .sum()
    }
}
