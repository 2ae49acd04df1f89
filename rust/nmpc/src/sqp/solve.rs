//! Building the controller and the outer SQP loop that ties the pieces together:
//! linearise → KKT test → Hessian → QP → line search → step.

use std::time::Instant;

use nalgebra::Vector3;

use quadnmpc_plant::scene::Scene;
use quadnmpc_plant::{Input, InputJacobian, QuadParams, State, StateJacobian, Wrench};

use super::hessian::SolverHessian;
use super::linearize::AdjointSteps;
use super::merit::Decrease;
use super::structure::Structure;
use super::subproblem::{
    HessianValues, InputBounds, LinearTerm, QpData, QpRequest, QpSolvers, Route,
};
use super::warm::{FallbackInfo, Start};
use super::{Iterate, Memory, Nmpc, NmpcSolution, ReferenceWindow, SolveStatus, Workspace};
use crate::error::{NmpcError, Result};
use crate::estimator::DisturbanceEstimator;
use crate::qp::{QpOutcome, QpStatus};
use crate::settings::{HessianApprox, NmpcSettings, SqpMode};

/// A solve goes back to new Jacobians after a reused iteration that contracted the KKT residual
/// by less than this factor ([`NmpcSettings::jacobian_reuse`]; measured on the 512 random cold
/// starts of `examples/batch.rs`: 0.25 gives 6.62 SQP iterations per label and 491 converged
/// within the cap, 0.5 gives 7.29 and 485; on closed-loop states 0.5 left 14 of 300 short of the
/// tolerance at the cap, 0.25 one).
const REUSE_CONTRACTION: f64 = 0.25;

/// How many SQP iterations a solve may take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Schedule {
    /// Until the KKT or step tolerance, or `max_sqp_iterations`.
    Full,
    /// One QP and its full step (real-time iteration).
    Rti,
}

/// What a solve counts.
#[derive(Debug, Clone, Copy, Default)]
struct Counts {
    sqp_iterations: u32,
    qp_iterations: u32,
    /// Outcome of the last QP.
    qp_status: Option<QpStatus>,
}

/// A step taken by [`Nmpc::take_step`].
#[derive(Debug, Clone, Copy)]
struct Taken {
    /// `‖α Δz‖∞`.
    length: f64,
    decrease: Decrease,
}

impl Nmpc {
    /// The fallback of a solve whose QP failed before any step was accepted (or whose iterate
    /// is not finite): status `qp_failure`, with what the solve counted.
    fn qp_failure_fallback(&mut self, t: f64, count: Counts, start: Instant) -> NmpcSolution {
        let info = FallbackInfo {
            status: SolveStatus::QpFailure,
            qp_iterations: count.qp_iterations,
            qp_status: count.qp_status,
        };
        let sol = self.fallback(t, info, start);
        self.finish_fallback(t, &sol);
        sol
    }

    /// Build the controller: validates `settings` and `params`, fixes the QP sparsity pattern
    /// (structural nonzeros of the integrator's Jacobians, probed at random points) and sets up
    /// the Clarabel solver.
    pub fn new(settings: NmpcSettings, params: QuadParams) -> Result<Self> {
        Self::build(settings, params, None)
    }

    /// [`Nmpc::new`] for a controller that keeps its plans out of the obstacles of `scene`
    /// (see [`crate::ObstacleConstraints`]): the OCP gets `settings.soft.obstacles.slots`
    /// obstacle rows per stage and one obstacle slack per stage. The scene can be replaced
    /// later with [`Nmpc::set_scene`]. While the measured position and the plans stay at least
    /// [`crate::ObstacleConstraints::reach`] from every surface, an obstacle-free twin (the same
    /// controller built by [`Nmpc::new`], given this one's memory) answers: a flight that never
    /// comes within reach is bit for bit the flight without a scene.
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_nmpc::{Nmpc, NmpcSettings, ReferenceWindow};
    /// use quadnmpc_plant::scene::{Obstacle, Scene};
    /// use quadnmpc_plant::{Plant, QuadParams, Reference, State, Wrench};
    /// // A pillar on the straight line the reference flies.
    /// let pillar = Obstacle::Cylinder { center: [2.0, 0.0], radius: 0.2, height: None };
    /// let scene = Scene::new(vec![pillar], None, 0.3)?;
    /// let line = Reference::line([0.0, 0.0, 1.0], [0.5, 0.0, 0.0], 8.0)?;
    /// let mut nmpc = Nmpc::with_scene(NmpcSettings::tuned(), QuadParams::default(), scene.clone())?;
    /// let (plant, mut x) = (Plant::default(), State::zeros());
    /// x[2] = 1.0;
    /// let mut closest = f64::INFINITY;
    /// for k in 0..100 {
    ///     let sol = nmpc.solve(&x, k as f64 * 0.1, ReferenceWindow::Trajectory(&line));
    ///     x = plant.step(&x, &sol.u, 0.1, &Wrench::ZERO);
    ///     closest = closest.min(scene.clearance(&Vector3::new(x[0], x[1], x[2])));
    /// }
    /// assert!(closest > 0.0, "clearance {closest}"); // it went round
    /// assert!(x[0] > 3.5); // and went on
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn with_scene(settings: NmpcSettings, params: QuadParams, scene: Scene) -> Result<Self> {
        Self::build(settings, params, Some(scene))
    }

    pub(super) fn build(
        settings: NmpcSettings,
        params: QuadParams,
        scene: Option<Scene>,
    ) -> Result<Self> {
        settings.validate()?;
        params.validate()?;
        // (The twin gets the settings' copy before they move into the controller.)
        let free = match scene {
            Some(_) => Some(Box::new(Self::build(settings.clone(), params, None)?)),
            None => None,
        };
        let (st, init) = Structure::new(&settings, &params, scene.is_some());
        let lay = &st.lay;
        let (n, nz, m) = (lay.n, lay.nz, lay.m());
        let solvers = QpSolvers::new(&settings, lay, &init.a);
        let mut nmpc = Self {
            qp: QpData {
                p: init.p,
                a: init.a,
                b: init.b,
                q: vec![0.0; nz],
                q_qp: vec![0.0; nz],
                b_qp: vec![0.0; m],
                cost_const: 0.0,
                q_norm: 0.0,
            },
            solvers,
            scene,
            planes: Default::default(),
            free,
            p_in_solver: SolverHessian::CostOnly,
            reuse_in_warm_solves: false,
            it: Iterate {
                z: vec![0.0; nz],
                y: vec![0.0; m],
                x0: State::zeros(),
                wrench: Wrench::ZERO,
                model: params,
            },
            ws: Workspace {
                dz: vec![0.0; nz],
                ztrial: vec![0.0; nz],
                ytrial: vec![0.0; m],
                work: vec![0.0; m.max(nz)],
                work2: vec![0.0; m.max(nz)],
                ja: vec![StateJacobian::zeros(); n],
                jb: vec![InputJacobian::zeros(); n],
                ja_kept: vec![StateJacobian::zeros(); n],
                jb_kept: vec![InputJacobian::zeros(); n],
                q_kept: vec![0.0; nz],
                b_kept: vec![0.0; m],
                xref: vec![State::zeros(); n],
                urefs: vec![Input::zeros(); n],
                defect_lin: f64::NAN,
                adj: AdjointSteps::new(n),
                near: Vec::new(),
            },
            mem: Memory {
                plan_z: vec![0.0; nz],
                plan_y: vec![0.0; m],
                plan_t: None,
                last_applied: None,
                u_prev_applied: st.hover,
                estimator: DisturbanceEstimator::new(settings.estimator.clone()),
                known: None,
                last: None,
                transient: Default::default(),
            },
            st,
            settings,
            params,
        };
        // Set up the solver once on hover data so that construction errors surface here
        // (through Clarabel, so that its setup happens here and not in the first solve).
        nmpc.cold_start();
        nmpc.linearize();
        let out = nmpc.solvers.solve(
            &nmpc.qp,
            &nmpc.ws.ja,
            &nmpc.ws.jb,
            QpRequest {
                linear: LinearTerm::Cost,
                bounds: InputBounds::True,
                hessian: HessianValues::Unchanged,
                route: Route::ClarabelOnly,
                iteration: 0,
            },
        );
        if !out.ok() && out.iterations == 0 {
            return Err(NmpcError::QpSetup(
                "Clarabel rejected the initial QP".to_string(),
            ));
        }
        nmpc.reset();
        Ok(nmpc)
    }

    /// Solve the OCP for the measured `state` at time `t` [s] and return the input to apply.
    ///
    /// Never panics and never returns a non-finite or out-of-bounds input: on any failure the
    /// solution is a flagged fallback (see [`SolveStatus`]). If offset-free tracking is enabled,
    /// the estimator is first updated assuming the input returned by the previous call was held
    /// since then (override with [`Nmpc::set_applied_input`]).
    pub fn solve(&mut self, state: &State, t: f64, reference: ReferenceWindow<'_>) -> NmpcSolution {
        self.solve_interruptible(state, t, reference, &mut || false)
    }

    /// [`Nmpc::solve`], calling `interrupt` between SQP iterations (before each iteration after
    /// the first): when it returns `true` the solve stops with [`SolveStatus::Interrupted`] and
    /// the last accepted iterate, which is stored as the plan of a normal solve. The callback
    /// does not change the numbers: a solve that is never interrupted is bit for bit the one of
    /// [`Nmpc::solve`].
    ///
    /// ```
    /// use quadnmpc_nmpc::{Nmpc, NmpcSettings, ReferenceWindow, SolveStatus};
    /// use quadnmpc_plant::{QuadParams, Reference, State};
    /// let mut nmpc = Nmpc::new(NmpcSettings::paper(), QuadParams::default())?;
    /// let r = Reference::Figure8;
    /// let sol = nmpc.solve_interruptible(&State::zeros(), 0.0, (&r).into(), &mut || true);
    /// assert_eq!(sol.status, SolveStatus::Interrupted);
    /// assert_eq!(sol.sqp_iterations, 1);
    /// assert!(!sol.fallback);
    /// # Ok::<(), quadnmpc_nmpc::NmpcError>(())
    /// ```
    pub fn solve_interruptible(
        &mut self,
        state: &State,
        t: f64,
        reference: ReferenceWindow<'_>,
        interrupt: &mut dyn FnMut() -> bool,
    ) -> NmpcSolution {
        let start = Instant::now();
        if self.free.is_some() {
            // (A dropped attempt's time counts in this solve's.)
            if let Some(sol) = self.solve_free(state, t, reference, interrupt) {
                return sol;
            }
        }
        // (Model steps of the previous solve are for another state, model and wrench.)
        self.ws.adj.valid = false;
        let rejected = FallbackInfo {
            status: SolveStatus::NonFiniteData,
            qp_iterations: 0,
            qp_status: None,
        };
        self.it.x0 = *state;
        if !(state.iter().all(|v| v.is_finite()) && t.is_finite()) {
            let sol = self.fallback(t, rejected, start);
            self.finish_rejected(&sol);
            return sol;
        }
        let updated = self.update_estimate(state, t);
        self.update_weights(t, updated);
        // With the estimator off this is the externally set wrench (zero unless
        // `set_disturbance_estimate` was called).
        self.it.wrench = self.mem.estimator.estimate();
        self.it.model = self.mem.estimator.model_params(&self.params);
        if let Err(status) = self.set_reference(t, &reference) {
            let info = FallbackInfo { status, ..rejected };
            let sol = self.fallback(t, info, start);
            self.finish_rejected(&sol);
            return sol;
        }
        self.set_linear_cost();
        let start_kind = self.initial_guess(t);
        let schedule = if self.settings.mode == SqpMode::Rti
            && (start_kind == Start::Warm || !self.settings.rti_converge_cold_start)
        {
            Schedule::Rti
        } else {
            Schedule::Full
        };
        let max_it = match schedule {
            Schedule::Rti => 1,
            Schedule::Full => self.settings.max_sqp_iterations,
        };
        let mut status = SolveStatus::MaxIterations;
        let mut count = Counts::default();
        let mut mu = 0.0f64;
        let mut kkt = f64::NAN;
        let mut linearized = false;
        // The last accepted step failed the Armijo test (and nothing verified the iterate since).
        let mut unverified = false;
        // Exact Hessian only from a warm start, and only until the KKT residual stops
        // contracting (ratio > 1/2 from the third iteration on): far from a solution the
        // convexified model is poor (cold starts with it: 1820 instead of 2330 paper labels/s in
        // `solve_batch`, ABLATION.md), so Gauss–Newton is used there.
        let has_curvature = !self.st.nl.is_empty();
        let mut hessian = if has_curvature && start_kind == Start::Warm {
            HessianApprox::Exact
        } else {
            HessianApprox::GaussNewton
        };
        if hessian == HessianApprox::GaussNewton && has_curvature {
            // `P` may still hold the previous solve's exact-Hessian blocks.
            self.gauss_newton_hessian();
        }
        let mut prev_kkt = f64::INFINITY;
        // Jacobian reuse: the condensed QP holds Gauss–Newton data built from `ws.ja_kept`,
        // `ws.jb_kept`; iterations in a row that reused them; the last iteration did.
        let mut kept_ready = false;
        let mut reused_in_a_row = 0u32;
        let mut reused_last = false;
        for it in 0..max_it {
            if it > 0 && interrupt() {
                status = SolveStatus::Interrupted;
                break;
            }
            // An iteration on the kept Jacobians needs only the model steps and the products of
            // their Jacobians with the multipliers; the Jacobians follow if it is not taken.
            let reuse = kept_ready
                && hessian == HessianApprox::GaussNewton
                && reused_in_a_row < self.settings.jacobian_reuse;
            if reuse {
                self.linearize_kept();
                kkt = self.kkt_kept();
            } else {
                self.linearize();
                kkt = self.kkt();
            }
            linearized = true;
            if hessian == HessianApprox::Exact && it >= 2 && kkt > 0.5 * prev_kkt {
                hessian = HessianApprox::GaussNewton;
                self.gauss_newton_hessian();
            }
            let contracting = !reused_last || kkt <= REUSE_CONTRACTION * prev_kkt;
            prev_kkt = kkt;
            if schedule == Schedule::Full && kkt <= self.settings.tol_kkt {
                status = SolveStatus::Converged;
                unverified = false;
                break;
            }
            reused_last = false;
            if reuse {
                if contracting {
                    if let Some(taken) = self.reused_jacobian_step(&mut mu) {
                        count.sqp_iterations += 1;
                        count.qp_status = Some(QpStatus::Shortcut);
                        reused_in_a_row += 1;
                        reused_last = true;
                        unverified = false;
                        linearized = false;
                        if taken.length <= self.settings.tol_step {
                            status = SolveStatus::Converged;
                            break;
                        }
                        continue;
                    }
                }
                self.linearize();
            }
            reused_in_a_row = 0;
            let out = self.solve_qp(it, hessian, start_kind);
            count.qp_iterations += out.iterations;
            count.qp_status = Some(out.status);
            if !out.ok() {
                if it == 0 {
                    return self.qp_failure_fallback(t, count, start);
                }
                status = SolveStatus::QpFailure;
                break;
            }
            count.sqp_iterations += 1;
            kept_ready = hessian == HessianApprox::GaussNewton
                && self.solvers.shortcut_fresh
                && self.settings.jacobian_reuse > 0
                && self.st.lay.s_obs.is_none()
                && schedule == Schedule::Full
                && (start_kind == Start::Cold || self.reuse_in_warm_solves);
            if kept_ready {
                // (A swap: `ja`, `jb` are written afresh by the next `linearize` before they
                // are read.)
                std::mem::swap(&mut self.ws.ja_kept, &mut self.ws.ja);
                std::mem::swap(&mut self.ws.jb_kept, &mut self.ws.jb);
            }
            let taken = self.take_step(&mut mu, schedule, kept_ready);
            unverified = taken.decrease == Decrease::Insufficient;
            linearized = false;
            if schedule == Schedule::Rti {
                status = SolveStatus::RtiStep;
                break;
            }
            if taken.length <= self.settings.tol_step {
                status = SolveStatus::Converged;
                break;
            }
        }
        if !linearized && schedule == Schedule::Full && status != SolveStatus::Converged {
            // Evaluate the KKT residual of the final iterate (max-iterations case): the last
            // step may have reached the tolerance.
            self.linearize();
            kkt = self.kkt();
            if status == SolveStatus::MaxIterations && kkt <= self.settings.tol_kkt {
                status = SolveStatus::Converged;
            }
        }
        if unverified && matches!(status, SolveStatus::Converged | SolveStatus::MaxIterations) {
            status = SolveStatus::InsufficientDecrease;
        }
        self.finish(t, state, start, status, count, kkt)
    }

    /// The QP of SQP iteration `it` at the current linearisation: with the exact Hessian's
    /// curvature if `hessian` is exact, the input trust region around a warm start.
    fn solve_qp(&mut self, it: u32, hessian: HessianApprox, start: Start) -> QpOutcome {
        let exact = hessian == HessianApprox::Exact;
        if exact {
            self.exact_hessian();
        }
        // Only around a warm start: from hover the first steps are large. Nor while the
        // transient weights are on: the shifted plan is then far from their optimum, the box
        // binds on most inputs and sends the shortcut's working set past its round limit
        // (measured after the seed's step: 15.8 instead of 6.8 ms for the solve at 15.1 s, the
        // same closed loop to 0.01 mm).
        let trust = self.trust_radius(start);
        if let Some(r) = trust {
            self.qp.input_trust_region(&self.st.lay, &self.it.z, r);
        }
        let p_changed = exact || self.p_in_solver != SolverHessian::CostOnly;
        let request = QpRequest {
            linear: if exact {
                LinearTerm::CurvatureCorrected
            } else {
                LinearTerm::Cost
            },
            bounds: if trust.is_some() {
                InputBounds::TrustRegion
            } else {
                InputBounds::True
            },
            hessian: if p_changed {
                HessianValues::Changed
            } else {
                HessianValues::Unchanged
            },
            route: Route::ShortcutFirst,
            iteration: it,
        };
        let out = self
            .solvers
            .solve(&self.qp, &self.ws.ja, &self.ws.jb, request);
        self.p_in_solver = if exact {
            SolverHessian::WithCurvature
        } else {
            SolverHessian::CostOnly
        };
        out
    }

    /// The input trust region of this solve's QPs: only around a warm start, and not while the
    /// transient weights are on (see [`Self::solve_qp`]).
    fn trust_radius(&self, start: Start) -> Option<f64> {
        self.settings
            .qp_input_step_max
            .filter(|_| start == Start::Warm && !self.mem.transient.on)
    }

    /// An SQP iteration on the kept Jacobians ([`NmpcSettings::jacobian_reuse`]), after
    /// [`Self::linearize_kept`] at the iterate: the QP with the kept Jacobians, the defects'
    /// right-hand side `f − Ã_k X_k − B̃_k U_k` at the iterate and the linear term corrected by
    /// `−(A − Ã)ᵀλ` on the defect rows, solved by the shortcut on the kept condensed Hessian.
    /// Its full step is applied only if it passes the Armijo test on the ℓ1 merit (with a
    /// descent slope); `None` (and the iterate unchanged) otherwise.
    fn reused_jacobian_step(&mut self, mu: &mut f64) -> Option<Taken> {
        let out = self.solvers.solve_same_hessian(
            &self.ws.q_kept,
            &self.qp.a,
            &self.ws.b_kept,
            &self.ws.ja_kept,
            &self.ws.jb_kept,
        )?;
        debug_assert!(out.ok());
        let (qx, qy) = self.solvers.solution();
        for ((d, x), z) in self.ws.dz.iter_mut().zip(qx).zip(&self.it.z) {
            *d = x - z;
        }
        let lay = &self.st.lay;
        let obstacle_rows = lay.row_obs..lay.row_obs + lay.obs_slots * lay.n;
        let ymax = qy[..lay.meq]
            .iter()
            .chain(&qy[obstacle_rows])
            .fold(0.0f64, |a, v| a.max(v.abs()));
        let mu_trial = mu.max(1.1 * ymax + 1e-6);
        let c0 = self.ws.defect_lin;
        let slope = self.merit_slope(mu_trial, c0);
        if slope.is_nan() || slope >= 0.0 {
            return None;
        }
        for i in 0..self.st.lay.nz {
            self.ws.ztrial[i] = self.it.z[i] + self.ws.dz[i];
        }
        let phi0 = self.cost(&self.it.z) + mu_trial * c0;
        // The trial point's model steps, with the products for the QP's multipliers: if the
        // step is taken, they are the next iteration's `linearize_kept` data.
        let mut adj = std::mem::take(&mut self.ws.adj);
        self.adjoint_steps(&self.ws.ztrial, self.solvers.solution().1, &mut adj);
        let defect = adj.defect;
        self.ws.adj = adj;
        let phi = self.cost(&self.ws.ztrial) + mu_trial * defect;
        let sufficient = phi <= phi0 + self.settings.armijo * slope;
        if !sufficient {
            return None;
        }
        *mu = mu_trial;
        let mut length = 0.0f64;
        for i in 0..self.st.lay.nz {
            length = length.max(self.ws.dz[i].abs());
        }
        self.it.z.copy_from_slice(&self.ws.ztrial);
        let (_, qy) = self.solvers.solution();
        self.it.y.copy_from_slice(qy);
        Some(Taken {
            length,
            decrease: Decrease::Accepted,
        })
    }

    /// Move the iterate towards the QP's solution: `Δz` from the QP, penalty `mu` raised to
    /// `1.1‖λ‖∞`, step length from the line search (full step in RTI mode or without line
    /// search), primal and dual update. With `record`, the line search records the model steps
    /// at the point it accepts for a [`Self::linearize_kept`] there.
    fn take_step(&mut self, mu: &mut f64, schedule: Schedule, record: bool) -> Taken {
        let (qx, qy) = self.solvers.solution();
        for ((d, x), z) in self.ws.dz.iter_mut().zip(qx).zip(&self.it.z) {
            *d = x - z;
        }
        let lay = &self.st.lay;
        let obstacle_rows = lay.row_obs..lay.row_obs + lay.obs_slots * lay.n;
        let ymax = qy[..lay.meq]
            .iter()
            .chain(&qy[obstacle_rows])
            .fold(0.0f64, |a, v| a.max(v.abs()));
        *mu = mu.max(1.1 * ymax + 1e-6);
        let (alpha, decrease) = if schedule == Schedule::Rti || !self.settings.line_search {
            (1.0, Decrease::Accepted)
        } else {
            let s = self.line_search(*mu, record);
            (s.alpha, s.decrease)
        };
        let mut length = 0.0f64;
        for i in 0..self.st.lay.nz {
            let d = alpha * self.ws.dz[i];
            self.it.z[i] += d;
            length = length.max(d.abs());
        }
        let (_, qy) = self.solvers.solution();
        for (y, qy) in self.it.y.iter_mut().zip(qy) {
            *y += alpha * (qy - *y);
        }
        Taken { length, decrease }
    }

    /// Offset-free: update the disturbance estimate from the last step's prediction error.
    fn update_estimate(&mut self, state: &State, t: f64) -> bool {
        if !self.settings.estimator.enabled {
            return false;
        }
        if let Some((tp, xp, up)) = self.mem.last_applied {
            let h = t - tp;
            if let (Some(w), true) = (self.mem.known, h > 0.0) {
                self.mem.estimator.set_estimate(w);
                return true;
            }
            if h > 0.0 && h <= 5.0 * self.settings.dt {
                let sub = ((self.settings.substeps as f64) * h / self.settings.dt)
                    .ceil()
                    .max(1.0) as usize;
                self.mem.estimator.update(
                    &self.params,
                    self.settings.integrator,
                    sub,
                    &xp,
                    &up,
                    state,
                    h,
                );
                return true;
            }
        }
        false
    }

    /// Switch [`crate::TransientWeights`] on for `hold` s after the force estimate moved by more
    /// than `trigger_force` since the previous call (not in the estimator's first
    /// `ignore_first_updates` updates after a reset), and off after that. A trigger is confirmed
    /// when, at the next update, the estimate is still more than `trigger_force` past its value
    /// before the jump, along the jump; for `hold` s after a confirmed trigger, the stages
    /// predicted at or after its `deadline` get the deadline weights.
    fn update_weights(&mut self, t: f64, updated: bool) {
        let Some(tw) = &self.settings.transient else {
            return;
        };
        let (trigger, hold, ignored) = (tw.trigger_force, tw.hold, tw.ignore_first_updates);
        let force = self.mem.estimator.estimate().force;
        let tr = &mut self.mem.transient;
        if updated {
            tr.updates = tr.updates.saturating_add(1);
        }
        if let Some(prev) = tr.last_force {
            let jump = force - Vector3::from(prev);
            if jump.norm() > trigger && tr.updates > ignored {
                tr.since = Some(t);
                tr.pending.get_or_insert((t, prev, jump.normalize().into()));
            } else if let Some((at, before, dir)) = tr.pending.filter(|_| updated) {
                // Along the jump: a spike in the measurement swings the estimate back past
                // where it was, a step keeps it there.
                let along = (force - Vector3::from(before)).dot(&Vector3::from(dir));
                if along > trigger {
                    tr.confirmed = Some(at);
                }
                tr.pending = None;
            }
        }
        tr.last_force = Some(force.into());
        let on = tr.since.is_some_and(|s| t >= s && t < s + hold);
        let n = self.st.lay.n;
        let late_from = match (tw.deadline, tr.confirmed) {
            (Some(deadline), Some(at)) if t < at + hold => {
                // X_{k+1} is predicted at t + (k+1)·T; the tolerance keeps a deadline on the
                // sampling grid on it.
                let k = ((at + deadline - t) / self.settings.dt - 1e-9).ceil() - 1.0;
                Some(k.max(0.0) as usize).filter(|k| *k < n)
            }
            _ => None,
        };
        self.load_weights(on, late_from);
    }

    /// The solution of the final iterate (a fallback if it is not finite), stored as the plan.
    fn finish(
        &mut self,
        t: f64,
        state: &State,
        start: Instant,
        status: SolveStatus,
        count: Counts,
        kkt: f64,
    ) -> NmpcSolution {
        let n = self.st.lay.n;
        if !self.it.z.iter().all(|v| v.is_finite()) {
            return self.qp_failure_fallback(t, count, start);
        }
        let x_pred: Vec<State> = (0..=n).map(|k| self.xk(&self.it.z, k)).collect();
        let u_pred: Vec<Input> = (0..n).map(|k| self.uk(&self.it.z, k)).collect();
        let u = self.safe_input(&u_pred[0]);
        let sol = NmpcSolution {
            u,
            status,
            sqp_iterations: count.sqp_iterations,
            qp_iterations: count.qp_iterations,
            qp_status: count.qp_status,
            solve_time_s: start.elapsed().as_secs_f64(),
            kkt_residual: kkt,
            cost: self.cost(&self.it.z),
            x_pred,
            u_pred,
            fallback: false,
            disturbance: self.it.wrench,
        };
        self.mem.plan_z.copy_from_slice(&self.it.z);
        self.mem.plan_y.copy_from_slice(&self.it.y);
        self.mem.plan_t = Some(t);
        self.mem.last_applied = Some((t, *state, u));
        self.mem.u_prev_applied = u;
        self.mem.last = Some(sol.clone());
        sol
    }
}
