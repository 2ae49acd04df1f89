//! The obstacle-free twin of a controller with a scene: the same settings and parameters built
//! without obstacle rows, which answers every solve whose previous plan and own answer stay out
//! of the obstacles' reach ([`crate::ObstacleConstraints::reach`]) at every stage.
//!
//! There the obstacle rows are all unused (`−s_k ≤ 1`) and the twin's converged point, with the
//! obstacle slacks and multipliers at zero, is a KKT point of the controller's own QP sequence;
//! but Clarabel's iterates depend on inactive rows, so the controller's own solve would end a
//! little elsewhere (by ~1e-3 m over 10 s of the figure-8). The twin makes a flight that never
//! comes within reach of a surface *bit for bit* the flight of a controller built without a
//! scene: before each of its solves it is given the controller's memory (plan, multipliers,
//! estimator, transient weights, applied input), and after a solve it answers its memory is the
//! controller's; its QP solvers keep their own working sets, as a scene-less controller's do.
//! Where the twin's answer comes within reach, it is dropped and the controller solves as before
//! from its own memory, which the twin's attempt did not touch.

use nalgebra::Vector3;
use quadnmpc_plant::dynamics::{X, Y, Z};
use quadnmpc_plant::State;

use super::{Nmpc, NmpcSolution, ReferenceWindow, TransientMemory};
use crate::qp::Layout;

/// Copy the plan `z` and multipliers `y` of layout `from` into `to` (the same OCP with or
/// without obstacle rows): inputs, states, the rows before the obstacle rows and the slacks and
/// slack rows of the soft constraints both have; the obstacle slacks, rows and their
/// multipliers of `to` are zero.
fn transfer(from: &Layout, to: &Layout, z: (&[f64], &mut [f64]), y: (&[f64], &mut [f64])) {
    debug_assert_eq!((from.n, from.row_obs), (to.n, to.row_obs));
    let (z_from, z_to) = z;
    let (y_from, y_to) = y;
    let stages = to.slack(0, 0);
    z_to[..stages].copy_from_slice(&z_from[..stages]);
    y_to[..to.row_obs].copy_from_slice(&y_from[..to.row_obs]);
    y_to[to.row_obs..to.row_slack].fill(0.0);
    // The obstacle slack is the last of a stage's slacks, so the others share their index.
    let shared = |j: usize| j < from.ns && Some(j) != from.s_obs && Some(j) != to.s_obs;
    for k in 0..to.n {
        for j in 0..to.ns {
            let (zv, yv) = if shared(j) {
                (
                    z_from[from.slack(k, j)],
                    y_from[from.row_slack + k * from.ns + j],
                )
            } else {
                (0.0, 0.0)
            };
            z_to[to.slack(k, j)] = zv;
            y_to[to.row_slack + k * to.ns + j] = yv;
        }
    }
}

/// Give `dst` the memory of `src` (one of them a controller with a scene, the other its twin).
fn copy_memory(src: &Nmpc, dst: &mut Nmpc) {
    transfer(
        &src.st.lay,
        &dst.st.lay,
        (&src.mem.plan_z, &mut dst.mem.plan_z),
        (&src.mem.plan_y, &mut dst.mem.plan_y),
    );
    let m = &src.mem;
    dst.mem.plan_t = m.plan_t;
    dst.mem.last_applied = m.last_applied;
    dst.mem.u_prev_applied = m.u_prev_applied;
    dst.mem.estimator.clone_from(&m.estimator);
    dst.mem.known = m.known;
    dst.mem.last.clone_from(&m.last);
    dst.it.wrench = src.it.wrench;
    dst.it.model = src.it.model;
    dst.reuse_in_warm_solves = src.reuse_in_warm_solves;
    // The weights in the cost Hessian follow `on` and `late_from` (`load_weights` compares them).
    let (on, late_from) = (m.transient.on, m.transient.late_from);
    dst.mem.transient = TransientMemory {
        on: dst.mem.transient.on,
        late_from: dst.mem.transient.late_from,
        ..m.transient
    };
    dst.load_weights(on, late_from);
}

impl Nmpc {
    /// The twin's answer to this solve, if the measured position, the previous plan (if any)
    /// and the answer stay out of reach of every surface and moving plane; `None`: the
    /// controller solves itself (its memory untouched by an attempt).
    pub(super) fn solve_free(
        &mut self,
        state: &State,
        t: f64,
        reference: ReferenceWindow<'_>,
        interrupt: &mut dyn FnMut() -> bool,
    ) -> Option<NmpcSolution> {
        // (Where the measured position, or the plan a warm start shifts, is in reach, the twin's
        // answer would be dropped: not tried.)
        let here = Vector3::new(state[X], state[Y], state[Z]);
        let plan = |k| self.position(&self.mem.plan_z, k);
        if !self.out_of_reach(|_| here) || (self.mem.plan_t.is_some() && !self.out_of_reach(plan)) {
            return None;
        }
        let mut twin = self.free.take()?;
        copy_memory(self, &mut twin);
        let sol = twin.solve_interruptible(state, t, reference, interrupt);
        let taken = !sol.fallback
            && self.out_of_reach(|k| {
                let x = &sol.x_pred[k];
                Vector3::new(x[X], x[Y], x[Z])
            });
        if taken {
            copy_memory(&twin, self);
        }
        self.free = Some(twin);
        taken.then_some(sol)
    }

    /// Every stage's position `p(k)` (k = 1..N) is at least the obstacles' reach from every
    /// surface of the scene and every moving plane of its stage (true without a scene).
    fn out_of_reach(&self, p: impl Fn(usize) -> Vector3<f64>) -> bool {
        let Some(scene) = self.scene.as_ref() else {
            return true;
        };
        let (n, reach) = (self.st.lay.n, self.settings.soft.obstacles.reach);
        (1..=n).all(|k| {
            let p = p(k);
            !scene.in_reach(&p, reach) && self.planes.clearance(n, k, &p) >= reach
        })
    }
}
