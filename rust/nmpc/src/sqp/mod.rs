//! The NMPC controller: the seed's OCP solved by SQP (exact or Gauss–Newton Hessian, multiple
//! shooting, Clarabel).
//!
//! # The OCP
//!
//! `min Σ_{i=1..N} ‖X(i) − X_r(i)‖²_{Q_i} + Σ_{j=0..N−1} ‖U(j) − U_ref‖²_R + slack penalties`
//! s.t. `X(i+1) = f(X(i), U(i), ŵ)`, `X(0) = X_measured`, `U_min ≤ U(i) ≤ U_max`, and the
//! optional soft constraints of [`crate::SoftConstraints`]. `f` is one step of length T of the
//! chosen integrator (with substeps), `ŵ` the disturbance estimate (zero unless offset-free
//! tracking is on), `Q_N = terminal_scale·Q`.
//!
//! # One SQP iteration
//!
//! 1. Linearise `f` at the iterate with the plant crate's analytic Jacobians
//!    ([`quadnmpc_plant::step_substeps_jacobians`]);
//! 2. check the scaled KKT residual with the current multipliers (stop if `≤ tol_kkt`);
//! 3. solve the QP in the absolute variables. With [`HessianApprox::GaussNewton`] its Hessian is
//!    the constant cost Hessian (only `A`, `b` and — once per solve — `q` change); with
//!    [`HessianApprox::Exact`] each stage block `[X_k, U_k]` also gets `−∇²(λ_kᵀ f)` (forward
//!    differences of the analytic vector–Jacobian products, on the entries where the model is
//!    nonlinear),
//!    convexified by clipping negative eigenvalues (block by block of its structural
//!    nonzeros), and `q` the matching correction;
//!    With [`NmpcSettings::qp_input_step_max`] the QP's input bounds are intersected with a box
//!    `|U − Ū| ≤ r` around the iterate when the solve starts from the shifted previous plan
//!    (Clarabel's iteration count grows with the distance to far-away bounds); the KKT test uses
//!    the true bounds. The QP is first tried by the shortcut of
//!    [`crate::QpSettings::unconstrained_shortcut`] (a verified working set of input bounds with
//!    the slacks at zero — the exact optimum whenever it settles — solved by a Riccati recursion
//!    in `O(N)`, which also holds obstacle and soft-constraint rows and frees their slacks, or by
//!    Cholesky solves of the condensed Hessian, see [`crate::QpSettings::shortcut_solver`]),
//!    else solved by Clarabel, whose binding rows the recursion starts from next;
//! 4. backtracking line search on the ℓ1 merit `φ(z) = J(z) + μ‖c(z)‖₁` (`c` = shooting
//!    defects, `μ = max(μ, 1.1‖λ‖∞)`), Armijo condition with the directional derivative
//!    `∇Jᵀ Δz − μ‖c‖₁`; full step in RTI mode;
//! 5. stop if `‖α Δz‖∞ ≤ tol_step`.
//!
//! # Files
//!
//! | file | responsibility |
//! |---|---|
//! | [`solution`] | [`SolveStatus`], [`NmpcSolution`], [`ReferenceWindow`] |
//! | `structure` | layout and sparsity patterns fixed at setup |
//! | `subproblem` | the QP's data and its dispatch to the shortcut / Clarabel |
//! | `linearize` | the model along the plan and its Jacobians in the defect rows |
//! | `hessian` | Gauss–Newton and exact (convexified) Hessians |
//! | `cost` | reference window, linear cost, `J` |
//! | `merit` | ℓ1 merit, line search, KKT residual |
//! | `obstacles` | the obstacle rows at the iterate and their violation |
//! | `free` | the obstacle-free twin that answers while nothing is in reach |
//! | `warm` | cold / warm start, fallback |
//! | `state` | the controller's state across calls, as a serde value ([`NmpcState`]) |
//! | `solve` | construction and the outer SQP loop |

mod cost;
mod free;
mod hessian;
mod linearize;
mod merit;
mod obstacles;
pub mod solution;
mod solve;
mod state;
mod structure;
mod subproblem;
#[cfg(test)]
mod tests;
mod warm;

use nalgebra::Vector3;
use quadnmpc_plant::scene::{Scene, Surface};
use quadnmpc_plant::{Input, InputJacobian, QuadParams, State, StateJacobian, Wrench, NU, NX};

pub use solution::{NmpcSolution, ReferenceWindow, SolveStatus};
pub use state::NmpcState;

use crate::estimator::DisturbanceEstimator;
use crate::settings::NmpcSettings;
use hessian::SolverHessian;
use structure::Structure;
use subproblem::{QpData, QpSolvers};

/// Width of one stage block `[X_k, U_k]` of the Lagrangian Hessian.
const W: usize = NX + NU;

/// The NMPC controller. Holds the preallocated QP, the Clarabel solver, the warm start, the
/// previous plan (fallback) and the disturbance estimator.
///
/// ```
/// use quadnmpc_nmpc::{Nmpc, NmpcSettings, ReferenceWindow, SolveStatus};
/// use quadnmpc_plant::{Plant, QuadParams, Reference, State, Wrench};
/// let plant = Plant::default();
/// let mut nmpc = Nmpc::new(NmpcSettings::tuned(), QuadParams::default())?;
/// let reference = Reference::Figure8;
/// let mut x = State::zeros();
/// for k in 0..30 {
///     let t = k as f64 * 0.1;
///     let sol = nmpc.solve(&x, t, ReferenceWindow::Trajectory(&reference));
///     assert!(!sol.fallback);
///     assert!(sol.u.iter().all(|u| (0.0..=100.0).contains(u)));
///     x = plant.step(&x, &sol.u, 0.1, &Wrench::ZERO);
/// }
/// // After 3 s the vehicle is on the figure-8 to within 5 cm.
/// let p = reference.sample(3.0).position;
/// assert!((x.fixed_rows::<3>(0) - p).norm() < 0.05);
/// # Ok::<(), quadnmpc_nmpc::NmpcError>(())
/// ```
pub struct Nmpc {
    settings: NmpcSettings,
    params: QuadParams,
    /// Layout and patterns, fixed at setup.
    st: Structure,
    /// The QP's data (values rewritten every iteration on the fixed patterns).
    qp: QpData,
    /// The QP solvers and their memory between QPs.
    solvers: QpSolvers,
    /// The obstacles the plans keep out of (with obstacle rows in the QP iff Some).
    scene: Option<Scene>,
    /// Moving planes the plans keep to one side of, one per stage each (vehicle–vehicle
    /// separation: [`Nmpc::set_moving_planes`]).
    planes: MovingPlanes,
    /// With a scene: the same controller without obstacle rows, which answers while the plans
    /// stay out of every surface's reach (`free`: bit for bit the obstacle-free flight there).
    free: Option<Box<Nmpc>>,
    /// What the `P` last given to a QP solver holds.
    p_in_solver: SolverHessian,
    /// The SQP iterate of the current solve.
    it: Iterate,
    /// Per-solve scratch data.
    ws: Workspace,
    /// What carries over from one call to the next.
    mem: Memory,
    /// Apply [`NmpcSettings::jacobian_reuse`] to warm-started solves too (set by
    /// [`crate::label_trajectories`] for its labelling solvers; a controller's closed loop keeps
    /// it to cold starts).
    pub(crate) reuse_in_warm_solves: bool,
}

/// Planes that move with the stages: plane `j` at stage `k` passes through
/// `points[j·N + k − 1]` with the unit normal `normals[j·N + k − 1]`; clearance `n̂·(p − a)`.
#[derive(Debug, Clone, Default)]
pub(crate) struct MovingPlanes {
    pub(crate) points: Vec<Vector3<f64>>,
    pub(crate) normals: Vec<Vector3<f64>>,
    pub(crate) count: usize,
}

/// The SQP iterate and what it was computed for.
#[derive(Debug, Clone)]
struct Iterate {
    /// Primal iterate `z = [U₀, X₁, …, X_N, slacks]`.
    z: Vec<f64>,
    /// Multipliers of the QP rows (defects, then inequalities).
    y: Vec<f64>,
    /// Measured state `X(k)` of this call.
    x0: State,
    /// Wrench fed to the prediction model in this call.
    wrench: Wrench,
    /// Parameters of the prediction model in this call: `params`, or with the estimator's
    /// input-gain factors applied ([`DisturbanceEstimator::model_params`]).
    model: QuadParams,
}

/// Scratch data of one solve (overwritten before being read).
#[derive(Debug, Clone)]
struct Workspace {
    /// QP step `Δz` and the line search's trial point (and its multipliers).
    dz: Vec<f64>,
    ztrial: Vec<f64>,
    ytrial: Vec<f64>,
    work: Vec<f64>,
    work2: Vec<f64>,
    /// Jacobians `∂f/∂X`, `∂f/∂U` of each stage at the iterate.
    ja: Vec<StateJacobian>,
    jb: Vec<InputJacobian>,
    /// The Jacobians the condensed QP was last built with, and the linear term and right-hand
    /// side of a QP that reuses them ([`crate::NmpcSettings::jacobian_reuse`]).
    ja_kept: Vec<StateJacobian>,
    jb_kept: Vec<InputJacobian>,
    q_kept: Vec<f64>,
    b_kept: Vec<f64>,
    /// State and input references of the stages.
    xref: Vec<State>,
    urefs: Vec<Input>,
    /// `‖c(z)‖₁` at the iterate of the last [`Nmpc::linearize`] (its model steps, reused by
    /// the line search).
    defect_lin: f64,
    /// Model steps with the products of their Jacobians with the multipliers, at the point
    /// they were taken at (see [`linearize::AdjointSteps`]).
    adj: linearize::AdjointSteps,
    /// The surfaces in reach of one stage's predicted position.
    near: Vec<Surface>,
}

/// Memory across calls.
#[derive(Debug, Clone)]
struct Memory {
    /// Previous accepted plan (z and duals) and its time [s].
    plan_z: Vec<f64>,
    plan_y: Vec<f64>,
    plan_t: Option<f64>,
    /// Last (t, x, u) returned, for the estimator.
    last_applied: Option<(f64, State, Input)>,
    /// Input applied last (`U(−1)` of the rate limit).
    u_prev_applied: Input,
    estimator: DisturbanceEstimator,
    /// The true disturbance, when known ([`Nmpc::set_known_disturbance`]): it replaces the
    /// estimator's update.
    known: Option<Wrench>,
    last: Option<NmpcSolution>,
    transient: TransientMemory,
}

/// What [`crate::TransientWeights`] remember between calls.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct TransientMemory {
    /// Force estimate of the previous call [N].
    last_force: Option<[f64; 3]>,
    /// Estimator updates since the reset.
    updates: u32,
    /// Time of the last trigger [s].
    since: Option<f64>,
    /// The transient weights are the ones in `pdiag` and `q`.
    on: bool,
    /// A trigger awaiting confirmation: its time [s], the force estimate before it and its
    /// jump (unit vector) [N, -].
    #[serde(default)]
    pending: Option<(f64, [f64; 3], [f64; 3])>,
    /// Time of the last confirmed trigger, which the deadline counts from [s].
    #[serde(default)]
    confirmed: Option<f64>,
    /// First stage that has the deadline weights in `pdiag` and `q` (None: no stage).
    #[serde(default)]
    late_from: Option<usize>,
}

impl std::fmt::Debug for Nmpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Nmpc")
            .field("settings", &self.settings)
            .field("params", &self.params)
            .finish_non_exhaustive()
    }
}

impl Nmpc {
    /// The settings.
    pub fn settings(&self) -> &NmpcSettings {
        &self.settings
    }

    /// The model parameters.
    pub fn params(&self) -> &QuadParams {
        &self.params
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.st.lay.n
    }

    /// The scene the plans keep out of (None: built without one, [`Nmpc::new`]).
    pub fn scene(&self) -> Option<&Scene> {
        self.scene.as_ref()
    }

    /// Replace the scene of a controller built with one ([`Nmpc::with_scene`]); the warm start
    /// is kept (the next solve re-linearises every obstacle row).
    ///
    /// Errors: [`crate::NmpcError::InvalidSetting`] if the controller was built without a
    /// scene (it has no obstacle rows).
    pub fn set_scene(&mut self, scene: Scene) -> crate::Result<()> {
        match self.scene.as_mut() {
            Some(s) => {
                *s = scene;
                Ok(())
            }
            None => Err(crate::NmpcError::InvalidSetting {
                name: "scene",
                value: f64::NAN,
                reason: "needs a controller built with a scene (Nmpc::with_scene)",
            }),
        }
    }

    /// Keep the plans on one side of moving planes as well as out of the scene (a controller
    /// built with one, [`Nmpc::with_scene`]; an empty scene will do): `points` and `normals`
    /// hold `count × N` entries each, plane `j` at stage `k = 1..N` through
    /// `points[j·N + k − 1]` with that normal, and a stage's position `p` has the clearance
    /// `n̂·(p − a)` from it (`n̂` the normalised normal), constrained like a surface's (softly,
    /// with the obstacles' margin, slots, reach and weights: [`crate::ObstacleConstraints`]).
    ///
    /// For vehicle–vehicle separation (buffered Voronoi cells along the horizon): at each stage
    /// the plane halfway between this vehicle's and a neighbour's previous plans, shifted by the
    /// vehicle's radius towards this one; the neighbour keeps to the other side of the same
    /// plane, so two plans that both keep their constraints are two radii apart at every stage.
    /// The planes apply to every later solve until replaced (empty slices remove them); they are
    /// not part of [`Nmpc::state`].
    ///
    /// Errors: [`crate::NmpcError::InvalidSetting`] without obstacle rows, for lengths that
    /// differ or are not a multiple of N, a non-finite entry or a zero normal; nothing changes
    /// then.
    pub fn set_moving_planes(
        &mut self,
        points: &[Vector3<f64>],
        normals: &[Vector3<f64>],
    ) -> crate::Result<()> {
        let n = self.st.lay.n;
        let bad = |name, value, reason| {
            Err(crate::NmpcError::InvalidSetting {
                name,
                value,
                reason,
            })
        };
        if self.scene.is_none() {
            return bad(
                "moving_planes",
                f64::NAN,
                "needs a controller built with a scene (Nmpc::with_scene)",
            );
        }
        if points.len() != normals.len() || !points.len().is_multiple_of(n) {
            return bad(
                "moving_planes",
                points.len() as f64,
                "needs a point and a normal per stage of each plane (a multiple of N)",
            );
        }
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        if let Some(v) = points.iter().chain(normals).find(|v| !finite(v)) {
            return bad(
                "moving_planes",
                v.norm(),
                "points and normals must be finite",
            );
        }
        if let Some(v) = normals.iter().find(|v| v.norm() <= 1e-12) {
            return bad("moving_planes.normals", v.norm(), "must not be zero");
        }
        let mp = &mut self.planes;
        mp.points.clear();
        mp.points.extend_from_slice(points);
        mp.normals.clear();
        mp.normals.extend(normals.iter().map(|v| v.normalize()));
        mp.count = points.len() / n;
        Ok(())
    }

    /// Number of moving planes in force ([`Nmpc::set_moving_planes`]).
    pub fn moving_planes(&self) -> usize {
        self.planes.count
    }

    /// Number of QP variables and constraint rows `(n, m)`.
    pub fn qp_dimensions(&self) -> (usize, usize) {
        (self.st.lay.nz, self.st.lay.m())
    }

    /// Forget the warm start, the previous plan, the disturbance estimate and the last solution.
    pub fn reset(&mut self) {
        self.mem.plan_t = None;
        self.mem.last_applied = None;
        self.mem.last = None;
        self.mem.estimator.reset();
        self.it.wrench = Wrench::ZERO;
        self.it.model = self.params;
        self.mem.u_prev_applied = self.st.hover;
        self.it.y.iter_mut().for_each(|v| *v = 0.0);
        self.solvers.reset();
        self.mem.transient = TransientMemory::default();
        self.load_weights(false, None);
        if let Some(twin) = self.free.as_mut() {
            twin.reset();
        }
    }

    /// Whether [`crate::TransientWeights`] are on (always false without them).
    pub fn transient_weights_on(&self) -> bool {
        self.mem.transient.on
    }

    /// First stage of the OCP that has the transient deadline's weights (None: none, or the
    /// transient weights are off or have no deadline).
    pub fn transient_deadline_stage(&self) -> Option<usize> {
        self.mem.transient.late_from
    }

    /// Put the transient (`on`, with the deadline weights from stage `late_from` on) or the
    /// settings' weights into the cost Hessian, if they are not there already; the QP solvers
    /// get the new `P` with the next QP.
    fn load_weights(&mut self, on: bool, late_from: Option<usize>) {
        let tr = &mut self.mem.transient;
        let late_from = late_from.filter(|_| on);
        if on == tr.on && late_from == tr.late_from {
            return;
        }
        (tr.on, tr.late_from) = (on, late_from);
        let w = structure::weights(&self.settings, on, late_from);
        structure::cost_diagonal(&self.settings, &self.st.lay, w, &mut self.st.pdiag);
        self.gauss_newton_hessian();
        self.p_in_solver = SolverHessian::Stale;
    }

    /// Current disturbance estimate fed to the prediction model (zero if offset-free is off).
    pub fn disturbance_estimate(&self) -> Wrench {
        self.mem.estimator.estimate()
    }

    /// The estimator's input-gain factors `[k_T, k_x, k_y, k_z]` (thrust over mass, roll, pitch
    /// and yaw moment over inertia, relative to the model) [-]; all 1 unless
    /// [`crate::EstimatorSettings::estimate_input_gains`].
    pub fn input_gains(&self) -> [f64; 4] {
        self.mem.estimator.input_gains()
    }

    /// The parameters the prediction model uses: [`Nmpc::params`] with mass and inertias divided
    /// by the [`Nmpc::input_gains`].
    pub fn model_params(&self) -> QuadParams {
        self.mem.estimator.model_params(&self.params)
    }

    /// Overwrite the disturbance estimate fed to the prediction model (e.g. from an external
    /// observer). With the estimator disabled this wrench is used as given until changed or
    /// [`Nmpc::reset`]; with it enabled it is the starting point of the next update.
    pub fn set_disturbance_estimate(&mut self, w: Wrench) {
        self.mem.estimator.set_estimate(w);
    }

    /// Give the true disturbance acting during the coming step (a privileged controller, e.g.
    /// the env's `tuned-privileged` expert): with the estimator enabled, every later update
    /// sets the estimate to it instead of observing (the transient weights still react to its
    /// changes); `None` returns to observing. Non-finite values count as zero. Kept across
    /// [`Nmpc::reset`] (not saved in [`crate::NmpcState`]).
    pub fn set_known_disturbance(&mut self, w: Option<Wrench>) {
        self.mem.known = w.map(|w| if w.is_finite() { w } else { Wrench::ZERO });
        if let Some(w) = self.mem.known {
            self.mem.estimator.set_estimate(w);
        }
    }

    /// Declare the input that was actually applied after the last solve (if it differs from the
    /// returned one, e.g. after external saturation); used by the estimator and the rate limit.
    pub fn set_applied_input(&mut self, u: &Input) {
        if let Some((_, _, ua)) = self.mem.last_applied.as_mut() {
            *ua = *u;
        }
        self.mem.u_prev_applied = *u;
    }

    /// Forget the input applied after the last solve (as [`Nmpc::reset`] does, keeping the plan
    /// and multipliers as the next solve's warm start): the input-rate cost then starts from
    /// hover, as in a cold solve.
    pub fn forget_applied_input(&mut self) {
        self.mem.last_applied = None;
        self.mem.u_prev_applied = self.st.hover;
    }

    /// The last solution, if any.
    pub fn last_solution(&self) -> Option<&NmpcSolution> {
        self.mem.last.as_ref()
    }
}
