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
//!    differences of the analytic Jacobians, on the entries where the model is nonlinear),
//!    convexified by clipping negative eigenvalues, and `q` the matching correction;
//!    With [`NmpcSettings::qp_input_step_max`] the QP's input bounds are intersected with a box
//!    `|U − Ū| ≤ r` around the iterate when the solve starts from the shifted previous plan
//!    (Clarabel's iteration count grows with the distance to far-away bounds); the KKT test uses
//!    the true bounds. The QP is first tried by the shortcut of
//!    [`crate::QpSettings::unconstrained_shortcut`] (condensed, Cholesky solves with a verified
//!    working set of input bounds — the exact optimum whenever it settles), else solved by
//!    Clarabel;
//! 4. backtracking line search on the ℓ1 merit `φ(z) = J(z) + μ‖c(z)‖₁` (`c` = shooting
//!    defects, `μ = max(μ, 1.1‖λ‖∞)`), Armijo condition with the directional derivative
//!    `∇Jᵀ Δz − μ‖c‖₁`; full step in RTI mode;
//! 5. stop if `‖α Δz‖∞ ≤ tol_step`.

use std::time::Instant;

use nalgebra::Vector3;
use quadnmpc_plant::dynamics::{PHI, THETA, Z};
use quadnmpc_plant::{
    step_substeps, step_substeps_jacobians, AttitudeRef, Input, InputJacobian, QuadParams,
    Reference, State, StateJacobian, Wrench, NU, NX,
};
use serde::{Deserialize, Serialize};

use crate::condense::CondensedQp;
use crate::error::{NmpcError, Result};
use crate::estimator::DisturbanceEstimator;
use crate::flat::{flat_reference, static_feedforward};
use crate::qp::{Layout, PatternMatrix, QpBackend};
use crate::settings::{HessianApprox, InputCostRef, NmpcSettings, SqpMode};

/// Width of one stage block `[X_k, U_k]` of the Lagrangian Hessian.
const W: usize = NX + NU;

/// Outcome of one NMPC solve. Whatever the status, the returned input is finite and inside
/// `[U_min, U_max]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// KKT or step tolerance met.
    Converged,
    /// RTI mode: the one QP of this step was solved and its full step taken.
    RtiStep,
    /// `max_sqp_iterations` reached without meeting the tolerances (the last iterate is used).
    MaxIterations,
    /// A QP failed. If it was the first of the solve, the input is a fallback (`fallback = true`);
    /// otherwise the last accepted iterate is used.
    QpFailure,
    /// The state, time or reference contained NaN/∞: fallback input.
    NonFiniteData,
}

impl SolveStatus {
    /// Lower-case name (as in JSON).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::RtiStep => "rti_step",
            Self::MaxIterations => "max_iterations",
            Self::QpFailure => "qp_failure",
            Self::NonFiniteData => "non_finite_data",
        }
    }
}

/// Result of [`Nmpc::solve`].
#[derive(Debug, Clone, PartialEq)]
pub struct NmpcSolution {
    /// Input to apply now, `U(k)` [rad²/s²]: always finite and within `[U_min, U_max]`.
    pub u: Input,
    /// How the solve ended.
    pub status: SolveStatus,
    /// SQP iterations (QPs solved) in this call.
    pub sqp_iterations: u32,
    /// Total Clarabel interior-point iterations in this call (QPs solved by the shortcut of
    /// [`crate::QpSettings::unconstrained_shortcut`] add 0).
    pub qp_iterations: u32,
    /// Wall time of the call [s].
    pub solve_time_s: f64,
    /// Scaled KKT residual (see [`crate::NmpcSettings::tol_kkt`]) of the returned iterate in
    /// `Full` mode; in `Rti` mode of the warm start before the step; `NaN` for a fallback.
    pub kkt_residual: f64,
    /// OCP cost `J` of the returned plan (seed's units; constant terms included).
    pub cost: f64,
    /// Predicted states `X(k) … X(k+N)` (N + 1; `X(k)` is the measured state).
    pub x_pred: Vec<State>,
    /// Planned inputs `U(k) … U(k+N−1)` (N): the plan as solved (or the shifted plan of a
    /// fallback); `u` is its first entry after the finite/bounds safeguard, so the two can differ
    /// when that safeguard acted.
    pub u_pred: Vec<Input>,
    /// `true` if `u` is a fallback (shifted previous plan, else hover thrust).
    pub fallback: bool,
    /// Wrench fed to the prediction model (the disturbance estimate; zero if offset-free is off).
    pub disturbance: Wrench,
}

/// The reference given to [`Nmpc::solve`] for the stages `k+1 … k+N`.
#[derive(Debug, Clone, Copy)]
pub enum ReferenceWindow<'a> {
    /// A trajectory sampled at `t + i·T`, `i = 1..N`, with the settings' attitude reference.
    Trajectory(&'a Reference),
    /// Explicit 12-state references `X_r(k+1) … X_r(k+N)` (exactly N).
    States(&'a [State]),
    /// Positions only `p_r(k+1) … p_r(k+N)` [m] (exactly N); velocity references by finite
    /// differences of the window, attitude and rate references zero.
    Positions(&'a [Vector3<f64>]),
}

impl<'a> From<&'a Reference> for ReferenceWindow<'a> {
    fn from(r: &'a Reference) -> Self {
        Self::Trajectory(r)
    }
}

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
    lay: Layout,
    /// QP Hessian (upper triangle): the diagonal cost Hessian, plus the convexified stage blocks
    /// of the constraint curvature with [`HessianApprox::Exact`].
    p: PatternMatrix,
    /// Diagonal of the cost Hessian (constant).
    pdiag: Vec<f64>,
    /// Linear cost term of the OCP.
    q: Vec<f64>,
    /// Linear term passed to the QP (`q` minus the curvature term with the exact Hessian).
    q_qp: Vec<f64>,
    b_qp: Vec<f64>,
    /// Exact Hessian: indices (into `[X_k, U_k]`) on which the dynamics are nonlinear, the first
    /// of them that is an input index, and the first off-diagonal `P` triplet of each stage.
    nl: Vec<usize>,
    nl_u: usize,
    trip_p: Vec<usize>,
    /// `P` in the Clarabel solver is the plain cost Hessian.
    p_is_diag: bool,
    a: PatternMatrix,
    b: Vec<f64>,
    /// Triplet index of the first `A_k` entry of stage k (k ≥ 1) and of the `B_k` entries.
    trip_a: Vec<usize>,
    trip_b: Vec<usize>,
    pat_a: Vec<(usize, usize)>,
    pat_b: Vec<(usize, usize)>,
    backend: QpBackend,
    /// The condensed QP, for [`crate::QpSettings::condensing`] and
    /// [`crate::QpSettings::unconstrained_shortcut`].
    condensed: Option<CondensedQp>,
    /// The last QP's solution is in `condensed` (else in `backend`).
    qp_condensed: bool,
    /// `P` changed since `backend` last saw it (QPs answered by `condensed` in between).
    p_stale: bool,
    /// Current iterate and multipliers.
    z: Vec<f64>,
    y: Vec<f64>,
    dz: Vec<f64>,
    ztrial: Vec<f64>,
    work: Vec<f64>,
    work2: Vec<f64>,
    x0: State,
    fk: Vec<State>,
    ja: Vec<StateJacobian>,
    jb: Vec<InputJacobian>,
    xref: Vec<State>,
    urefs: Vec<Input>,
    cost_const: f64,
    q_norm: f64,
    wrench: Wrench,
    u_prev_applied: Input,
    /// Previous accepted plan (z and duals) and its time.
    plan_z: Vec<f64>,
    plan_y: Vec<f64>,
    plan_t: Option<f64>,
    /// Last (t, x, u) returned, for the estimator.
    last_applied: Option<(f64, State, Input)>,
    estimator: DisturbanceEstimator,
    last: Option<NmpcSolution>,
}

impl std::fmt::Debug for Nmpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Nmpc")
            .field("settings", &self.settings)
            .field("params", &self.params)
            .finish_non_exhaustive()
    }
}

/// Deterministic pseudo-random numbers in [-1, 1) for the sparsity probe.
fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

impl Nmpc {
    /// Build the controller: validates `settings` and `params`, fixes the QP sparsity pattern
    /// (structural nonzeros of the integrator's Jacobians, probed at random points) and sets up
    /// the Clarabel solver.
    pub fn new(settings: NmpcSettings, params: QuadParams) -> Result<Self> {
        settings.validate()?;
        params.validate()?;
        let lay = Layout::new(&settings);
        let n = lay.n;

        // Structural sparsity of ∂f/∂X and ∂f/∂U: union of nonzeros at random points.
        let mut ma = [[false; NX]; NX];
        let mut mb = [[false; NU]; NX];
        let mut seed = 0x5eed_u64;
        for _ in 0..4 {
            let x = State::from_fn(|_, _| lcg(&mut seed));
            let u = Input::from_fn(|_, _| 10.0 + 5.0 * lcg(&mut seed));
            let (_, a, b) = step_substeps_jacobians(
                settings.integrator,
                &params,
                &x,
                &u,
                &Wrench::ZERO,
                settings.dt,
                settings.substeps,
            );
            for i in 0..NX {
                for j in 0..NX {
                    ma[i][j] |= a[(i, j)] != 0.0;
                }
                for j in 0..NU {
                    mb[i][j] |= b[(i, j)] != 0.0;
                }
            }
        }
        let pat_a: Vec<(usize, usize)> = (0..NX)
            .flat_map(|i| (0..NX).map(move |j| (i, j)))
            .filter(|&(i, j)| ma[i][j] || i == j)
            .collect();
        let pat_b: Vec<(usize, usize)> = (0..NX)
            .flat_map(|i| (0..NU).map(move |j| (i, j)))
            .filter(|&(i, j)| mb[i][j])
            .collect();

        // Constraint matrix triplets.
        let mut rows = Vec::new();
        let mut cols = Vec::new();
        let mut vals = Vec::new();
        let mut push = |r: usize, c: usize, v: f64| {
            rows.push(r);
            cols.push(c);
            vals.push(v);
        };
        let mut trip_a = vec![0; n];
        let mut trip_b = vec![0; n];
        let mut count = 0usize;
        for k in 0..n {
            let r0 = k * NX;
            if k >= 1 {
                trip_a[k] = count;
                for &(i, j) in &pat_a {
                    push(r0 + i, lay.x(k) + j, 0.0);
                    count += 1;
                }
            }
            trip_b[k] = count;
            for &(i, j) in &pat_b {
                push(r0 + i, lay.u(k) + j, 0.0);
                count += 1;
            }
            for i in 0..NX {
                push(r0 + i, lay.x(k + 1) + i, 1.0);
                count += 1;
            }
        }
        let rb = lay.meq;
        for k in 0..n {
            for j in 0..NU {
                push(rb + 2 * NU * k + j, lay.u(k) + j, 1.0);
                push(rb + 2 * NU * k + NU + j, lay.u(k) + j, -1.0);
            }
            if let Some(sj) = lay.s_tilt {
                let r = lay.row_tilt + 4 * k;
                let s = lay.slack(k, sj);
                for (o, (idx, sign)) in [(PHI, 1.0), (PHI, -1.0), (THETA, 1.0), (THETA, -1.0)]
                    .into_iter()
                    .enumerate()
                {
                    push(r + o, lay.x(k + 1) + idx, sign);
                    push(r + o, s, -1.0);
                }
            }
            if let Some(sj) = lay.s_alt {
                push(lay.row_alt + k, lay.x(k + 1) + Z, -1.0);
                push(lay.row_alt + k, lay.slack(k, sj), -1.0);
            }
            if let Some(sj) = lay.s_rate {
                let r = lay.row_rate + 2 * NU * k;
                let s = lay.slack(k, sj);
                for j in 0..NU {
                    push(r + j, lay.u(k) + j, 1.0);
                    push(r + NU + j, lay.u(k) + j, -1.0);
                    if k >= 1 {
                        push(r + j, lay.u(k - 1) + j, -1.0);
                        push(r + NU + j, lay.u(k - 1) + j, 1.0);
                    }
                    push(r + j, s, -1.0);
                    push(r + NU + j, s, -1.0);
                }
            }
            for j in 0..lay.ns {
                push(lay.row_slack + k * lay.ns + j, lay.slack(k, j), -1.0);
            }
        }
        let a = PatternMatrix::new(lay.m(), lay.nz, &rows, &cols, &vals);

        // Constant right-hand sides of the inequality rows.
        let mut b = vec![0.0; lay.m()];
        for k in 0..n {
            for j in 0..NU {
                b[rb + 2 * NU * k + j] = settings.u_max[j];
                b[rb + 2 * NU * k + NU + j] = -settings.u_min[j];
            }
            if let Some(tmax) = settings.soft.tilt_max {
                for o in 0..4 {
                    b[lay.row_tilt + 4 * k + o] = tmax;
                }
            }
            if let Some(zmin) = settings.soft.altitude_min {
                b[lay.row_alt + k] = -zmin;
            }
            if let Some(rate) = settings.soft.input_rate_max {
                for o in 0..2 * NU {
                    b[lay.row_rate + 2 * NU * k + o] = rate * settings.dt;
                }
            }
        }

        // Cost: P = 2·diag(weights), so that ½zᵀPz + qᵀz + const = J.
        let mut pdiag = vec![0.0; lay.nz];
        for k in 0..n {
            for j in 0..NU {
                pdiag[lay.u(k) + j] = 2.0 * settings.r_diag[j];
            }
            let scale = if k + 1 == n {
                settings.terminal_scale
            } else {
                1.0
            };
            for i in 0..NX {
                pdiag[lay.x(k + 1) + i] = 2.0 * settings.q_diag[i] * scale;
            }
            for j in 0..lay.ns {
                pdiag[lay.slack(k, j)] = 2.0 * settings.soft.l2_weight;
            }
        }
        let exact = settings.hessian == HessianApprox::Exact;
        let nl = if exact {
            Self::nonlinear_indices(&settings, &params)
        } else {
            Vec::new()
        };
        let nl_u = nl.iter().position(|&j| j >= NX).unwrap_or(nl.len());
        let mut prow: Vec<usize> = (0..lay.nz).collect();
        let mut pcol = prow.clone();
        let mut pval = pdiag.clone();
        let mut trip_p = vec![0; n];
        for (k, tp) in trip_p.iter_mut().enumerate() {
            *tp = prow.len();
            let act = if k == 0 { &nl[nl_u..] } else { &nl[..] };
            for a in 0..act.len() {
                for b in a + 1..act.len() {
                    prow.push(Self::stage_index(&lay, k, act[a]));
                    pcol.push(Self::stage_index(&lay, k, act[b]));
                    pval.push(0.0);
                }
            }
        }
        let p = PatternMatrix::new(lay.nz, lay.nz, &prow, &pcol, &pval);

        let backend = QpBackend::new(&settings.qp, lay.meq, lay.mineq, lay.nz);
        // (Condensing stores O(N²) sensitivity blocks and a dense 4N × 4N Hessian: long
        // horizons keep the sparse QP only.)
        let condensed = (settings.qp.condensing
            || (settings.qp.unconstrained_shortcut
                && settings.horizon <= crate::MAX_CONDENSED_HORIZON))
            .then(|| CondensedQp::new(&settings.qp, &lay, &a.csc));
        let hover = Self::hover_of(&settings, &params);
        let mut nmpc = Self {
            estimator: DisturbanceEstimator::new(settings.estimator.clone()),
            p,
            pdiag,
            q: vec![0.0; lay.nz],
            q_qp: vec![0.0; lay.nz],
            b_qp: vec![0.0; lay.m()],
            nl,
            nl_u,
            trip_p,
            p_is_diag: true,
            a,
            b,
            trip_a,
            trip_b,
            pat_a,
            pat_b,
            backend,
            condensed,
            qp_condensed: false,
            p_stale: false,
            z: vec![0.0; lay.nz],
            y: vec![0.0; lay.m()],
            dz: vec![0.0; lay.nz],
            ztrial: vec![0.0; lay.nz],
            work: vec![0.0; lay.m().max(lay.nz)],
            work2: vec![0.0; lay.m().max(lay.nz)],
            x0: State::zeros(),
            fk: vec![State::zeros(); n],
            ja: vec![StateJacobian::zeros(); n],
            jb: vec![InputJacobian::zeros(); n],
            xref: vec![State::zeros(); n],
            urefs: vec![Input::zeros(); n],
            cost_const: 0.0,
            q_norm: 0.0,
            wrench: Wrench::ZERO,
            u_prev_applied: hover,
            plan_z: vec![0.0; lay.nz],
            plan_y: vec![0.0; lay.m()],
            plan_t: None,
            last_applied: None,
            last: None,
            settings,
            params,
            lay,
        };
        // Set up the solver once on hover data so that construction errors surface here.
        nmpc.cold_start();
        nmpc.linearize();
        // (Through Clarabel, so that its setup happens here and not in the first solve.)
        let shortcut = nmpc.condensed.as_ref().is_some_and(|c| c.shortcut);
        if let Some(c) = nmpc.condensed.as_mut() {
            c.shortcut = false;
        }
        let out = nmpc.qp_solve(false, false, false);
        if let Some(c) = nmpc.condensed.as_mut() {
            c.shortcut = shortcut;
        }
        if !out.ok && out.iterations == 0 {
            return Err(NmpcError::QpSetup(
                "Clarabel rejected the initial QP".to_string(),
            ));
        }
        nmpc.reset();
        Ok(nmpc)
    }

    fn hover_of(settings: &NmpcSettings, params: &QuadParams) -> Input {
        let h = params.hover_input();
        Input::from_fn(|j, _| h.clamp(settings.u_min[j], settings.u_max[j]))
    }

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
        self.lay.n
    }

    /// Number of QP variables and constraint rows `(n, m)`.
    pub fn qp_dimensions(&self) -> (usize, usize) {
        (self.lay.nz, self.lay.m())
    }

    /// Forget the warm start, the previous plan, the disturbance estimate and the last solution.
    pub fn reset(&mut self) {
        self.plan_t = None;
        self.last_applied = None;
        self.last = None;
        self.estimator.reset();
        self.wrench = Wrench::ZERO;
        self.u_prev_applied = Self::hover_of(&self.settings, &self.params);
        self.y.iter_mut().for_each(|v| *v = 0.0);
        if let Some(c) = self.condensed.as_mut() {
            c.reset();
        }
    }

    /// Current disturbance estimate fed to the prediction model (zero if offset-free is off).
    pub fn disturbance_estimate(&self) -> Wrench {
        self.estimator.estimate()
    }

    /// Overwrite the disturbance estimate fed to the prediction model (e.g. from an external
    /// observer). With the estimator disabled this wrench is used as given until changed or
    /// [`Nmpc::reset`]; with it enabled it is the starting point of the next update.
    pub fn set_disturbance_estimate(&mut self, w: Wrench) {
        self.estimator.set_estimate(w);
    }

    /// Declare the input that was actually applied after the last solve (if it differs from the
    /// returned one, e.g. after external saturation); used by the estimator and the rate limit.
    pub fn set_applied_input(&mut self, u: &Input) {
        if let Some((_, _, ua)) = self.last_applied.as_mut() {
            *ua = *u;
        }
        self.u_prev_applied = *u;
    }

    /// The last solution, if any.
    pub fn last_solution(&self) -> Option<&NmpcSolution> {
        self.last.as_ref()
    }

    #[inline]
    fn xk(&self, z: &[f64], k: usize) -> State {
        if k == 0 {
            self.x0
        } else {
            let o = self.lay.x(k);
            State::from_column_slice(&z[o..o + NX])
        }
    }

    #[inline]
    fn uk(&self, z: &[f64], k: usize) -> Input {
        let o = self.lay.u(k);
        Input::from_column_slice(&z[o..o + NU])
    }

    fn model_step(&self, x: &State, u: &Input) -> State {
        step_substeps(
            self.settings.integrator,
            &self.params,
            x,
            u,
            &self.wrench,
            self.settings.dt,
            self.settings.substeps,
        )
    }

    /// Cold initial guess: hover input, states by forward simulation from `x0`.
    fn cold_start(&mut self) {
        let hover = Self::hover_of(&self.settings, &self.params);
        let mut x = self.x0;
        for k in 0..self.lay.n {
            let ou = self.lay.u(k);
            self.z[ou..ou + NU].copy_from_slice(hover.as_slice());
            x = self.model_step(&x, &hover);
            if !x.iter().all(|v| v.is_finite()) {
                x = self.x0;
            }
            let ox = self.lay.x(k + 1);
            self.z[ox..ox + NX].copy_from_slice(x.as_slice());
        }
        let s0 = self.lay.slack(0, 0);
        self.z[s0..].iter_mut().for_each(|v| *v = 0.0);
        self.y.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Warm start: the stored plan shifted by `s ≥ 0` stages (last stage repeated / propagated).
    fn shifted_start(&mut self, s: usize) {
        let n = self.lay.n;
        let lay = &self.lay;
        for k in 0..n {
            let src = (k + s).min(n - 1);
            let (ou, os) = (lay.u(k), lay.u(src));
            self.z[ou..ou + NU].copy_from_slice(&self.plan_z[os..os + NU]);
            for j in 0..lay.ns {
                self.z[lay.slack(k, j)] = self.plan_z[lay.slack(src, j)];
            }
        }
        for k in 1..=n {
            let ox = lay.x(k);
            if k + s <= n {
                let os = lay.x(k + s);
                self.z[ox..ox + NX].copy_from_slice(&self.plan_z[os..os + NX]);
            } else {
                let xp = self.xk(&self.z, k - 1);
                let up = self.uk(&self.z, k - 1);
                let mut xn = self.model_step(&xp, &up);
                if !xn.iter().all(|v| v.is_finite()) {
                    xn = xp;
                }
                self.z[ox..ox + NX].copy_from_slice(xn.as_slice());
            }
        }
        // Multipliers: shift each per-stage row block.
        let blocks: [(usize, usize, bool); 6] = [
            (0, NX, true),
            (lay.meq, 2 * NU, true),
            (lay.row_tilt, 4, lay.s_tilt.is_some()),
            (lay.row_alt, 1, lay.s_alt.is_some()),
            (lay.row_rate, 2 * NU, lay.s_rate.is_some()),
            (lay.row_slack, lay.ns, lay.ns > 0),
        ];
        for (start, w, on) in blocks {
            if !on {
                continue;
            }
            for k in 0..n {
                let src = (k + s).min(n - 1);
                for i in 0..w {
                    self.y[start + k * w + i] = self.plan_y[start + src * w + i];
                }
            }
        }
    }

    /// Linearise at `self.z`: fills `fk`, `ja`, `jb`, the dynamic values of `A` and `b`.
    fn linearize(&mut self) {
        let n = self.lay.n;
        for k in 0..n {
            let x = self.xk(&self.z, k);
            let u = self.uk(&self.z, k);
            let (f, a, b) = step_substeps_jacobians(
                self.settings.integrator,
                &self.params,
                &x,
                &u,
                &self.wrench,
                self.settings.dt,
                self.settings.substeps,
            );
            self.fk[k] = f;
            self.ja[k] = a;
            self.jb[k] = b;
            let mut rhs = f - b * u;
            if k >= 1 {
                rhs -= a * x;
                let t0 = self.trip_a[k];
                for (t, &(i, j)) in self.pat_a.iter().enumerate() {
                    self.a.trip[t0 + t] = -a[(i, j)];
                }
            }
            let t0 = self.trip_b[k];
            for (t, &(i, j)) in self.pat_b.iter().enumerate() {
                self.a.trip[t0 + t] = -b[(i, j)];
            }
            self.b[k * NX..(k + 1) * NX].copy_from_slice(rhs.as_slice());
        }
        self.a.scatter();
        if let Some(rate) = self.settings.soft.input_rate_max {
            let r = self.lay.row_rate;
            let d = rate * self.settings.dt;
            for j in 0..NU {
                self.b[r + j] = d + self.u_prev_applied[j];
                self.b[r + NU + j] = d - self.u_prev_applied[j];
            }
        }
    }

    /// Index in `z` of entry `j` of the stage block `[X_k, U_k]` (`j ≥ NX` for k = 0).
    fn stage_index(lay: &Layout, k: usize, j: usize) -> usize {
        if j < NX {
            lay.x(k) + j
        } else {
            lay.u(k) + (j - NX)
        }
    }

    /// `[∂fᵀλ/∂X; ∂fᵀλ/∂U]` at `(x, u)` with entry `j` of `[x, u]` moved by `h`.
    fn lagrangian_gradient(&self, x: &State, u: &Input, j: usize, h: f64, lam: &State) -> [f64; W] {
        let (mut x, mut u) = (*x, *u);
        if j < NX {
            x[j] += h;
        } else {
            u[j - NX] += h;
        }
        let (_, a, b) = step_substeps_jacobians(
            self.settings.integrator,
            &self.params,
            &x,
            &u,
            &self.wrench,
            self.settings.dt,
            self.settings.substeps,
        );
        let ga = a.tr_mul(lam);
        let gb = b.tr_mul(lam);
        let mut g = [0.0; W];
        g[..NX].copy_from_slice(ga.as_slice());
        g[NX..].copy_from_slice(gb.as_slice());
        g
    }

    /// Indices of `[X, U]` on which the Jacobians of the model depend (structural, probed at
    /// random points), i.e. the rows/columns where `∇²(λᵀf)` can be nonzero.
    fn nonlinear_indices(settings: &NmpcSettings, params: &QuadParams) -> Vec<usize> {
        let mut used = [false; W];
        let mut seed = 0x0e55_u64;
        for _ in 0..4 {
            let x = State::from_fn(|_, _| lcg(&mut seed));
            let u = Input::from_fn(|_, _| 10.0 + 5.0 * lcg(&mut seed));
            let jac = |x: &State, u: &Input| {
                let (_, a, b) = step_substeps_jacobians(
                    settings.integrator,
                    params,
                    x,
                    u,
                    &Wrench::ZERO,
                    settings.dt,
                    settings.substeps,
                );
                (a, b)
            };
            let (a0, b0) = jac(&x, &u);
            for (j, flag) in used.iter_mut().enumerate() {
                let (mut x1, mut u1) = (x, u);
                if j < NX {
                    x1[j] += 1e-3;
                } else {
                    u1[j - NX] += 1e-3;
                }
                let (a1, b1) = jac(&x1, &u1);
                *flag |= a1 != a0 || b1 != b0;
            }
        }
        (0..W).filter(|&j| used[j]).collect()
    }

    /// Exact Hessian: write `P = diag(cost) − Σ_k ∇²(λ_kᵀ f_k)` (stage blocks convexified by
    /// clipping negative eigenvalues to 0) and `q_qp = q − (P − diag(cost)) z` so that the QP in
    /// the absolute variables has the SQP step's model. `λ_k` = current multipliers of stage k's
    /// defect rows (`X_{k+1} − f(X_k, U_k) = 0`); second derivatives by forward differences of
    /// the analytic Jacobians (step √ε·(1 + |w_j|); the Hessian only shapes the step, the
    /// converged point is fixed by the exact gradients).
    fn exact_hessian(&mut self) {
        let nz = self.lay.nz;
        self.q_qp.copy_from_slice(&self.q);
        self.p.trip[..nz].copy_from_slice(&self.pdiag);
        for k in 0..self.lay.n {
            let act: Vec<usize> = if k == 0 {
                self.nl[self.nl_u..].to_vec()
            } else {
                self.nl.clone()
            };
            let m = act.len();
            let t0 = self.trip_p[k];
            let lam = State::from_column_slice(&self.y[k * NX..(k + 1) * NX]);
            if m == 0 {
                continue;
            }
            let x = self.xk(&self.z, k);
            let u = self.uk(&self.z, k);
            let mut h = nalgebra::DMatrix::<f64>::zeros(m, m);
            if lam.iter().any(|v| *v != 0.0) {
                // Forward differences from the Jacobians of `linearize` at this iterate.
                let mut g0 = [0.0; W];
                g0[..NX].copy_from_slice(self.ja[k].tr_mul(&lam).as_slice());
                g0[NX..].copy_from_slice(self.jb[k].tr_mul(&lam).as_slice());
                for (c, &j) in act.iter().enumerate() {
                    let wj = if j < NX { x[j] } else { u[j - NX] };
                    let step = 1.5e-8 * (1.0 + wj.abs());
                    let gp = self.lagrangian_gradient(&x, &u, j, step, &lam);
                    for (r, &i) in act.iter().enumerate() {
                        h[(r, c)] = -(gp[i] - g0[i]) / step;
                    }
                }
                h = (&h + h.transpose()) * 0.5;
            }
            let idx: Vec<usize> = act
                .iter()
                .map(|&j| Self::stage_index(&self.lay, k, j))
                .collect();
            for (r, &i) in idx.iter().enumerate() {
                h[(r, r)] += self.pdiag[i];
            }
            let mut eig = h.clone().symmetric_eigen();
            if eig.eigenvalues.iter().any(|v| *v < 0.0) {
                eig.eigenvalues.iter_mut().for_each(|v| *v = v.max(0.0));
                h = eig.recompose();
            }
            let mut t = t0;
            for a in 0..m {
                self.p.trip[idx[a]] = h[(a, a)];
                for b in a + 1..m {
                    self.p.trip[t] = h[(a, b)];
                    t += 1;
                }
                let mut corr = 0.0;
                for b in 0..m {
                    let hab = h[(a, b)] - if a == b { self.pdiag[idx[a]] } else { 0.0 };
                    corr += hab * self.z[idx[b]];
                }
                self.q_qp[idx[a]] -= corr;
            }
        }
        self.p.scatter();
    }

    /// `b_qp` = `b` with the input bound rows tightened to `|U − Ū| ≤ r` around the iterate `Ū`
    /// (a box trust region; the KKT test and the merit keep the true bounds in `b`).
    fn input_trust_region(&mut self, r: f64) {
        self.b_qp.copy_from_slice(&self.b);
        let rb = self.lay.meq;
        for k in 0..self.lay.n {
            let ou = self.lay.u(k);
            for j in 0..NU {
                let (upper, lower) = (rb + 2 * NU * k + j, rb + 2 * NU * k + NU + j);
                let u = self.z[ou + j];
                self.b_qp[upper] = self.b[upper].min(u + r);
                self.b_qp[lower] = self.b[lower].min(r - u);
            }
        }
    }

    /// Reset `P` to the cost Hessian (off-diagonal stage entries zero).
    fn gauss_newton_hessian(&mut self) {
        let nz = self.lay.nz;
        self.p.trip[..nz].copy_from_slice(&self.pdiag);
        self.p.trip[nz..].iter_mut().for_each(|v| *v = 0.0);
        self.p.scatter();
    }

    /// Cost gradient-free evaluation: `J(z) = ½zᵀPz + qᵀz + const`.
    fn cost(&self, z: &[f64]) -> f64 {
        let pd = &self.pdiag;
        let mut j = self.cost_const;
        for i in 0..z.len() {
            j += (0.5 * pd[i] * z[i] + self.q[i]) * z[i];
        }
        j
    }

    /// `‖c(z)‖₁` of the shooting defects `f(X_k, U_k) − X_{k+1}` (forward simulation).
    fn defect_l1(&self, z: &[f64]) -> f64 {
        let mut sum = 0.0;
        for k in 0..self.lay.n {
            let f = self.model_step(&self.xk(z, k), &self.uk(z, k));
            let xn = self.xk(z, k + 1);
            sum += (f - xn).abs().sum();
        }
        sum
    }

    /// Scaled KKT residual at `self.z` with multipliers `self.y` (after [`Self::linearize`]).
    fn kkt(&mut self) -> f64 {
        let nz = self.lay.nz;
        let m = self.lay.m();
        let meq = self.lay.meq;
        // Stationarity: P z + q + Aᵀ y.
        let stat = &mut self.work[..nz];
        for (i, st) in stat.iter_mut().enumerate() {
            *st = self.pdiag[i] * self.z[i] + self.q[i];
        }
        self.a.add_at_y(&self.y, stat);
        let stat_norm = stat.iter().fold(0.0f64, |acc, v| acc.max(v.abs()));
        let az = &mut self.work2[..m];
        self.a.mul(&self.z, az);
        let mut prim = 0.0f64;
        let mut comp = 0.0f64;
        let mut dual = 0.0f64;
        for (r, azr) in az.iter().enumerate() {
            let slack = self.b[r] - azr;
            if r < meq {
                prim = prim.max(slack.abs());
            } else {
                prim = prim.max(-slack);
                comp = comp.max((self.y[r] * slack).abs());
                dual = dual.max(-self.y[r]);
            }
        }
        let scale = 1.0 + self.q_norm;
        (stat_norm / scale)
            .max(prim)
            .max(comp / scale)
            .max(dual / scale)
    }

    /// Fill `xref` and `urefs` from the window (after the disturbance estimate is known);
    /// returns false if the window is malformed or non-finite.
    fn set_reference(&mut self, t: f64, reference: &ReferenceWindow<'_>) -> bool {
        let n = self.lay.n;
        let dt = self.settings.dt;
        let hover = Input::repeat(self.params.hover_input());
        let still = static_feedforward(&self.params, &self.wrench);
        let mode = self.settings.input_cost_ref;
        for k in 0..n {
            self.urefs[k] = match mode {
                InputCostRef::Zero => Input::zeros(),
                InputCostRef::Hover => hover,
                InputCostRef::Feedforward => still,
            };
        }
        match reference {
            ReferenceWindow::Trajectory(r) => {
                let flat = self.settings.attitude_ref == AttitudeRef::Flat;
                for i in 0..n {
                    let ti = t + (i + 1) as f64 * dt;
                    self.xref[i] = if flat {
                        flat_reference(r, ti, &self.params, &self.wrench).0
                    } else {
                        r.state(ti, AttitudeRef::Zero, &self.params)
                    };
                    if mode == InputCostRef::Feedforward {
                        let tu = t + (i as f64 + 0.5) * dt;
                        self.urefs[i] = flat_reference(r, tu, &self.params, &self.wrench).1;
                    }
                }
            }
            ReferenceWindow::States(s) => {
                if s.len() != n {
                    return false;
                }
                self.xref.copy_from_slice(s);
            }
            ReferenceWindow::Positions(p) => {
                if p.len() != n {
                    return false;
                }
                for i in 0..n {
                    self.xref[i] = State::zeros();
                    self.xref[i].fixed_rows_mut::<3>(0).copy_from(&p[i]);
                    // Velocity reference by finite differences of the window (one-sided at the
                    // ends; zero for N = 1).
                    if n > 1 {
                        let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
                        let v = (p[b] - p[a]) / ((b - a) as f64 * dt);
                        self.xref[i].fixed_rows_mut::<3>(6).copy_from(&v);
                    }
                }
            }
        }
        for k in 0..n {
            let u = self.urefs[k];
            self.urefs[k] =
                Input::from_fn(|j, _| u[j].clamp(self.settings.u_min[j], self.settings.u_max[j]));
        }
        self.xref.iter().all(|x| x.iter().all(|v| v.is_finite()))
            && self.urefs.iter().all(|u| u.iter().all(|v| v.is_finite()))
    }

    /// Fill `q` and the cost constant from `xref` and `uref`.
    fn set_linear_cost(&mut self) {
        let lay = &self.lay;
        let s = &self.settings;
        let mut c0 = 0.0;
        for k in 0..lay.n {
            let scale = if k + 1 == lay.n {
                s.terminal_scale
            } else {
                1.0
            };
            let ur = &self.urefs[k];
            for j in 0..NU {
                self.q[lay.u(k) + j] = -2.0 * s.r_diag[j] * ur[j];
                c0 += s.r_diag[j] * ur[j] * ur[j];
            }
            let xr = &self.xref[k];
            for i in 0..NX {
                let w = s.q_diag[i] * scale;
                self.q[lay.x(k + 1) + i] = -2.0 * w * xr[i];
                c0 += w * xr[i] * xr[i];
            }
            for j in 0..lay.ns {
                self.q[lay.slack(k, j)] = s.soft.l1_weight;
            }
        }
        self.cost_const = c0;
        self.q_norm = self.q.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    }

    /// The fallback: the stored plan shifted to `t`, else hover thrust.
    fn fallback(
        &mut self,
        t: f64,
        status: SolveStatus,
        start: Instant,
        qp_iters: u32,
    ) -> NmpcSolution {
        let n = self.lay.n;
        let hover = Self::hover_of(&self.settings, &self.params);
        let shift = self.plan_shift(t);
        let (u_pred, x_pred): (Vec<Input>, Vec<State>) = match shift {
            Some(s) if s < n => {
                let u_pred = (0..n)
                    .map(|k| self.uk(&self.plan_z, (k + s).min(n - 1)))
                    .collect();
                let mut x_pred = vec![if self.x0.iter().all(|v| v.is_finite()) {
                    self.x0
                } else {
                    self.xk(&self.plan_z, s.max(1))
                }];
                for k in 1..=n {
                    x_pred.push(self.xk(&self.plan_z, (k + s).clamp(1, n)));
                }
                (u_pred, x_pred)
            }
            _ => {
                let x0 = if self.x0.iter().all(|v| v.is_finite()) {
                    self.x0
                } else {
                    State::zeros()
                };
                (vec![hover; n], vec![x0; n + 1])
            }
        };
        let u = self.safe_input(&u_pred[0]);
        NmpcSolution {
            u,
            status,
            sqp_iterations: 0,
            qp_iterations: qp_iters,
            solve_time_s: start.elapsed().as_secs_f64(),
            kkt_residual: f64::NAN,
            cost: f64::NAN,
            x_pred,
            u_pred,
            fallback: true,
            disturbance: self.wrench,
        }
    }

    /// Clamp into the bounds; hover thrust if not finite.
    fn safe_input(&self, u: &Input) -> Input {
        let hover = Self::hover_of(&self.settings, &self.params);
        Input::from_fn(|j, _| {
            let v = if u[j].is_finite() { u[j] } else { hover[j] };
            v.clamp(self.settings.u_min[j], self.settings.u_max[j])
        })
    }

    /// Number of whole steps between the stored plan and `t`, if a plan is stored.
    fn plan_shift(&self, t: f64) -> Option<usize> {
        let tp = self.plan_t?;
        let s = ((t - tp) / self.settings.dt).round();
        (0.0..1e9).contains(&s).then_some(s as usize)
    }

    /// Solve the OCP for the measured `state` at time `t` [s] and return the input to apply.
    ///
    /// Never panics and never returns a non-finite or out-of-bounds input: on any failure the
    /// solution is a flagged fallback (see [`SolveStatus`]). If offset-free tracking is enabled,
    /// the estimator is first updated assuming the input returned by the previous call was held
    /// since then (override with [`Nmpc::set_applied_input`]).
    pub fn solve(&mut self, state: &State, t: f64, reference: ReferenceWindow<'_>) -> NmpcSolution {
        let start = Instant::now();
        let finite_state = state.iter().all(|v| v.is_finite()) && t.is_finite();
        self.x0 = *state;
        if !finite_state {
            self.last_applied = None;
            let sol = self.fallback(t, SolveStatus::NonFiniteData, start, 0);
            self.u_prev_applied = sol.u;
            self.last = Some(sol.clone());
            return sol;
        }

        // Offset-free: update the disturbance estimate from the last step's prediction error.
        if self.settings.estimator.enabled {
            if let Some((tp, xp, up)) = self.last_applied {
                let h = t - tp;
                if h > 0.0 && h <= 5.0 * self.settings.dt {
                    let sub = ((self.settings.substeps as f64) * h / self.settings.dt)
                        .ceil()
                        .max(1.0) as usize;
                    self.estimator.update(
                        &self.params,
                        self.settings.integrator,
                        sub,
                        &xp,
                        &up,
                        state,
                        h,
                    );
                }
            }
        }
        // With the estimator off this is the externally set wrench (zero unless
        // `set_disturbance_estimate` was called).
        self.wrench = self.estimator.estimate();

        if !self.set_reference(t, &reference) {
            self.last_applied = None;
            let sol = self.fallback(t, SolveStatus::NonFiniteData, start, 0);
            self.u_prev_applied = sol.u;
            self.last = Some(sol.clone());
            return sol;
        }

        self.set_linear_cost();
        let warm = match (self.settings.warm_start, self.plan_shift(t)) {
            (true, Some(s)) if s < self.lay.n => {
                self.shifted_start(s);
                true
            }
            _ => {
                self.cold_start();
                false
            }
        };

        let rti =
            self.settings.mode == SqpMode::Rti && (warm || !self.settings.rti_converge_cold_start);
        let max_it = if rti {
            1
        } else {
            self.settings.max_sqp_iterations
        };
        let mut status = SolveStatus::MaxIterations;
        let mut sqp_iters = 0u32;
        let mut qp_iters = 0u32;
        let mut mu = 0.0f64;
        let mut kkt = f64::NAN;
        let mut linearized = false;
        // Exact Hessian only from a warm start, and only until the KKT residual stops
        // contracting (ratio > 1/2 from the third iteration on): far from a solution the
        // convexified model is poor (cold starts with it: 1820 instead of 2330 paper labels/s in
        // `solve_batch`, ABLATION.md), so Gauss–Newton is used there.
        let mut exact = !self.nl.is_empty() && warm;
        if !exact && !self.nl.is_empty() {
            // `P` may still hold the previous solve's exact-Hessian blocks.
            self.gauss_newton_hessian();
        }
        let mut prev_kkt = f64::INFINITY;
        for it in 0..max_it {
            self.linearize();
            linearized = true;
            kkt = self.kkt();
            if exact && it >= 2 && kkt > 0.5 * prev_kkt {
                exact = false;
                self.gauss_newton_hessian();
            }
            prev_kkt = kkt;
            if !rti && kkt <= self.settings.tol_kkt {
                status = SolveStatus::Converged;
                break;
            }
            if exact {
                self.exact_hessian();
            }
            // Only around a warm start: from hover the first steps are large.
            let trust = self.settings.qp_input_step_max.filter(|_| warm);
            if let Some(r) = trust {
                self.input_trust_region(r);
            }
            let out = self.qp_solve(exact, trust.is_some(), exact || !self.p_is_diag);
            self.p_is_diag = !exact;
            qp_iters += out.iterations;
            if !out.ok {
                if it == 0 {
                    let sol = self.fallback(t, SolveStatus::QpFailure, start, qp_iters);
                    self.finish_fallback(t, &sol);
                    return sol;
                }
                status = SolveStatus::QpFailure;
                linearized = true;
                break;
            }
            sqp_iters += 1;
            let (qx, qy) = match (&self.condensed, self.qp_condensed) {
                (Some(c), true) => (&c.x, &c.y),
                _ => (&self.backend.x, &self.backend.y),
            };
            for ((d, x), z) in self.dz.iter_mut().zip(qx).zip(&self.z) {
                *d = x - z;
            }
            let ymax = qy[..self.lay.meq]
                .iter()
                .fold(0.0f64, |a, v| a.max(v.abs()));
            mu = mu.max(1.1 * ymax + 1e-6);
            let alpha = if rti || !self.settings.line_search {
                1.0
            } else {
                self.line_search(mu)
            };
            let mut step = 0.0f64;
            for i in 0..self.lay.nz {
                let d = alpha * self.dz[i];
                self.z[i] += d;
                step = step.max(d.abs());
            }
            let qy = match (&self.condensed, self.qp_condensed) {
                (Some(c), true) => &c.y,
                _ => &self.backend.y,
            };
            for (y, qy) in self.y.iter_mut().zip(qy) {
                *y += alpha * (qy - *y);
            }
            linearized = false;
            if rti {
                status = SolveStatus::RtiStep;
                break;
            }
            if step <= self.settings.tol_step {
                status = SolveStatus::Converged;
                break;
            }
        }
        if !linearized && !rti && status != SolveStatus::Converged {
            // Evaluate the KKT residual of the final iterate (max-iterations case).
            self.linearize();
            kkt = self.kkt();
        }

        let x_pred: Vec<State> = (0..=self.lay.n).map(|k| self.xk(&self.z, k)).collect();
        let u_pred: Vec<Input> = (0..self.lay.n).map(|k| self.uk(&self.z, k)).collect();
        let finite_plan = self.z.iter().all(|v| v.is_finite());
        if !finite_plan {
            let sol = self.fallback(t, SolveStatus::QpFailure, start, qp_iters);
            self.finish_fallback(t, &sol);
            return sol;
        }
        let u = self.safe_input(&u_pred[0]);
        let sol = NmpcSolution {
            u,
            status,
            sqp_iterations: sqp_iters,
            qp_iterations: qp_iters,
            solve_time_s: start.elapsed().as_secs_f64(),
            kkt_residual: kkt,
            cost: self.cost(&self.z),
            x_pred,
            u_pred,
            fallback: false,
            disturbance: self.wrench,
        };
        self.plan_z.copy_from_slice(&self.z);
        self.plan_y.copy_from_slice(&self.y);
        self.plan_t = Some(t);
        self.last_applied = Some((t, *state, u));
        self.u_prev_applied = u;
        self.last = Some(sol.clone());
        sol
    }

    /// Solve the QP of the current linearisation (`exact`: with `q_qp`; `trust`: with `b_qp`;
    /// `p_changed`: `P`'s values changed since the last solve): the shortcut if
    /// enabled and applicable, else Clarabel on the condensed or the sparse QP. Sets
    /// `qp_condensed` to where the solution is.
    fn qp_solve(&mut self, exact: bool, trust: bool, p_changed: bool) -> crate::qp::QpOutcome {
        let q = if exact { &self.q_qp } else { &self.q };
        let b = if trust { &self.b_qp } else { &self.b };
        if let Some(c) = self.condensed.as_mut() {
            let clarabel = self.settings.qp.condensing;
            if let Some(out) = c.solve(&self.p.csc, q, &self.a.csc, b, &self.ja, &self.jb, clarabel)
            {
                self.qp_condensed = true;
                // The sparse solver did not see this QP's P.
                self.p_stale |= p_changed;
                return out;
            }
        }
        self.qp_condensed = false;
        let p_changed = p_changed || std::mem::take(&mut self.p_stale);
        self.backend
            .solve(&self.p.csc, q, &self.a.csc, b, p_changed)
    }

    fn finish_fallback(&mut self, t: f64, sol: &NmpcSolution) {
        self.last_applied = Some((t, self.x0, sol.u));
        self.u_prev_applied = sol.u;
        self.last = Some(sol.clone());
    }

    /// Backtracking on the ℓ1 merit; returns the accepted step length.
    fn line_search(&mut self, mu: f64) -> f64 {
        let c0 = self.defect_l1(&self.z);
        let phi0 = self.cost(&self.z) + mu * c0;
        let mut dir = -mu * c0;
        for i in 0..self.lay.nz {
            dir += (self.pdiag[i] * self.z[i] + self.q[i]) * self.dz[i];
        }
        if dir >= 0.0 {
            return 1.0;
        }
        let mut alpha = 1.0;
        loop {
            for i in 0..self.lay.nz {
                self.ztrial[i] = self.z[i] + alpha * self.dz[i];
            }
            let phi = self.cost(&self.ztrial) + mu * self.defect_l1(&self.ztrial);
            if phi <= phi0 + self.settings.armijo * alpha * dir {
                return alpha;
            }
            if alpha * self.settings.backtrack < self.settings.min_step {
                return alpha;
            }
            alpha *= self.settings.backtrack;
        }
    }
}

#[cfg(test)]
mod tests {
    //! The three QP paths (sparse Clarabel, condensed Clarabel, condensed with the
    //! shortcut) solve the same QP: one SQP step from the same iterate gives the
    //! same QP cost, primal and dual solution (to Clarabel's accuracy on this ill-conditioned
    //! QP: the rates carry no weight, so the cost is flat to 1e-9 along some input directions).

    use super::*;

    struct QpRun {
        z: Vec<f64>,
        y: Vec<f64>,
        /// `½zᵀPz + qᵀz` of the QP (Gauss–Newton: P is the cost Hessian).
        cost: f64,
        ipm_iterations: u32,
    }

    /// One QP from the cold start (RTI, no cold-start convergence) with tight Clarabel
    /// tolerances.
    fn one_qp(
        mut s: NmpcSettings,
        condensing: bool,
        shortcut: bool,
        x0: &State,
        r: &Reference,
    ) -> QpRun {
        s.mode = SqpMode::Rti;
        s.hessian = HessianApprox::GaussNewton;
        s.rti_converge_cold_start = false;
        s.qp.condensing = condensing;
        s.qp.unconstrained_shortcut = shortcut;
        s.qp.tol_gap_abs = 1e-11;
        s.qp.tol_gap_rel = 1e-11;
        s.qp.tol_feas = 1e-11;
        s.qp.max_iter = 200;
        s.qp.iterative_refinement = true;
        let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
        let sol = c.solve(x0, 0.3, ReferenceWindow::Trajectory(r));
        assert_eq!(sol.status, SolveStatus::RtiStep, "{sol:?}");
        let cost = (0..c.lay.nz)
            .map(|i| (0.5 * c.pdiag[i] * c.z[i] + c.q[i]) * c.z[i])
            .sum();
        QpRun {
            z: c.z.clone(),
            y: c.y.clone(),
            cost,
            ipm_iterations: sol.qp_iterations,
        }
    }

    /// The exact-Hessian QP (nonzero multipliers, stage blocks coupling X_k and U_k): a full
    /// solve at `x0`, then one RTI step from that plan for a perturbed state.
    fn exact_hessian_qp(condensing: bool, shortcut: bool, x0: &State, x1: &State) -> QpRun {
        let mut s = NmpcSettings::paper();
        s.qp.condensing = condensing;
        s.qp.unconstrained_shortcut = shortcut;
        s.qp.tol_gap_abs = 1e-11;
        s.qp.tol_gap_rel = 1e-11;
        s.qp.tol_feas = 1e-11;
        s.qp.max_iter = 200;
        s.qp.iterative_refinement = true;
        s.tol_kkt = 1e-6;
        s.max_sqp_iterations = 30;
        let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
        let r = Reference::Figure8;
        let first = c.solve(x0, 0.0, ReferenceWindow::Trajectory(&r));
        assert_eq!(first.status, SolveStatus::Converged);
        assert!(c.y[..c.lay.meq].iter().any(|v| v.abs() > 1e-3));
        c.settings.mode = SqpMode::Rti;
        let sol = c.solve(x1, 0.1, ReferenceWindow::Trajectory(&r));
        assert_eq!(sol.status, SolveStatus::RtiStep, "{sol:?}");
        // The step's QP had coupled stage blocks.
        assert!(c.p.trip[c.lay.nz..].iter().any(|v| v.abs() > 1e-6));
        QpRun {
            z: c.z.clone(),
            y: c.y.clone(),
            cost: sol.cost,
            ipm_iterations: sol.qp_iterations,
        }
    }

    fn max_diff(a: &[f64], b: &[f64]) -> (f64, f64) {
        let scale = 1.0 + a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let err = a
            .iter()
            .zip(b)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        (err, scale)
    }

    fn assert_same(a: &QpRun, b: &QpRun, tol: f64, what: &str) {
        let (ez, sz) = max_diff(&a.z, &b.z);
        let (ey, sy) = max_diff(&a.y, &b.y);
        let ec = (a.cost - b.cost).abs() / (1.0 + a.cost.abs());
        assert!(ez <= tol * sz, "{what} primal: {ez:e} (scale {sz})");
        assert!(ey <= tol * sy, "{what} dual: {ey:e} (scale {sy})");
        assert!(ec <= 1e-8, "{what} cost: {} vs {}", a.cost, b.cost);
    }

    /// Number of defect rows (12N) of a run's multiplier vector (N = 18 in these tests).
    fn s_meq(_run: &QpRun) -> usize {
        NX * 18
    }

    fn check_paths(s: NmpcSettings, x0: State, r: &Reference, expect_shortcut: bool) {
        let sparse = one_qp(s.clone(), false, false, &x0, r);
        let condensed = one_qp(s.clone(), true, false, &x0, r);
        let shortcut = one_qp(s.clone(), true, true, &x0, r);
        // The default: the shortcut, else Clarabel on the sparse QP.
        let default = one_qp(s, false, true, &x0, r);
        assert!(sparse.ipm_iterations > 0 && condensed.ipm_iterations > 0);
        assert_eq!(shortcut.ipm_iterations == 0, expect_shortcut);
        assert_eq!(default.ipm_iterations == 0, expect_shortcut);
        assert_same(&sparse, &condensed, 3e-5, "condensed");
        // The shortcut's Cholesky solve is exact: without active bounds it matches the sparse IPM
        // more closely.
        let any_active = sparse.y[s_meq(&sparse)..].iter().any(|v| v.abs() > 1e-3);
        let tol = if expect_shortcut && !any_active {
            1e-6
        } else {
            3e-5
        };
        assert_same(&sparse, &shortcut, tol, "shortcut");
        if !expect_shortcut {
            assert_eq!(default.ipm_iterations, sparse.ipm_iterations);
            assert_same(&sparse, &default, 1e-12, "default");
        }
    }

    #[test]
    fn paths_agree_on_the_exact_hessian_qp() {
        let mut x0 = State::zeros();
        x0[2] = 1.0;
        let mut x1 = x0;
        x1[0] = 0.05;
        x1[7] = 0.3;
        let sparse = exact_hessian_qp(false, false, &x0, &x1);
        let condensed = exact_hessian_qp(true, false, &x0, &x1);
        let shortcut = exact_hessian_qp(true, true, &x0, &x1);
        let default = exact_hessian_qp(false, true, &x0, &x1);
        assert_eq!(shortcut.ipm_iterations, 0);
        assert_eq!(default.ipm_iterations, 0);
        assert_same(&shortcut, &default, 1e-9, "default");
        // (A 1 % error in the condensed cross terms S_k Γ shows as 1e-2 here.)
        assert_same(&sparse, &condensed, 3e-5, "condensed");
        assert_same(&sparse, &shortcut, 3e-5, "shortcut");
    }

    #[test]
    fn paths_agree_without_active_constraints() {
        let mut x0 = State::zeros();
        x0[0] = 0.1;
        x0[2] = 1.0;
        check_paths(NmpcSettings::paper(), x0, &Reference::Figure8, true);
    }

    #[test]
    fn paths_agree_with_active_input_bounds() {
        // 2 m below the reference and falling, with a lowered upper bound: the rotors saturate,
        // and the shortcut's working set finds the active bounds.
        let mut x0 = State::zeros();
        x0[2] = -1.0;
        x0[8] = -3.0;
        let r = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
        let mut s = NmpcSettings::paper();
        s.u_max = [15.0; NU];
        let sparse = one_qp(s.clone(), false, false, &x0, &r);
        let active = sparse.y[s_meq(&sparse)..]
            .iter()
            .filter(|v| v.abs() > 1e-3)
            .count();
        assert!(active >= 4, "{active} active bounds");
        check_paths(s, x0, &r, true);
    }

    #[test]
    fn paths_agree_with_upper_and_lower_bounds_active() {
        // Rolling fast with a tight box: some rotors at the lower, some at the upper bound.
        let mut x0 = State::zeros();
        x0[2] = 1.0;
        x0[3] = 0.4;
        x0[9] = 3.0;
        let r = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
        let mut s = NmpcSettings::paper();
        s.u_min = [3.0; NU];
        s.u_max = [7.0; NU];
        let sparse = one_qp(s.clone(), false, false, &x0, &r);
        let (u, meq) = (&sparse.z, s_meq(&sparse));
        let lay = Layout::new(&s);
        let at = |v: f64| (0..18).any(|k| (0..NU).any(|j| (u[lay.u(k) + j] - v).abs() < 1e-6));
        assert!(at(3.0) && at(7.0), "both bounds active");
        assert!(sparse.y[meq..].iter().any(|v| *v > 1e-3));
        check_paths(s, x0, &r, true);
    }

    #[test]
    fn paths_agree_with_active_soft_constraints() {
        // A tilt limit the 1 m step violates, an altitude floor above the start, rate limits.
        let mut s = NmpcSettings::tuned();
        s.soft.tilt_max = Some(0.05);
        s.soft.altitude_min = Some(0.2);
        s.soft.input_rate_max = Some(50.0);
        check_paths(s, State::zeros(), &Reference::Spiral, false);
    }

    #[test]
    fn long_horizons_skip_the_shortcut_and_reject_condensing() {
        let mut s = NmpcSettings::paper();
        s.horizon = crate::MAX_CONDENSED_HORIZON + 1;
        let mut c = Nmpc::new(s.clone(), QuadParams::default()).unwrap();
        assert!(c.condensed.is_none());
        let mut x0 = State::zeros();
        x0[2] = 1.0;
        let sol = c.solve(&x0, 0.0, ReferenceWindow::Trajectory(&Reference::Figure8));
        assert!(!sol.fallback && sol.qp_iterations > 0, "{:?}", sol.status);
        s.qp.condensing = true;
        assert!(matches!(
            Nmpc::new(s, QuadParams::default()),
            Err(NmpcError::InvalidSetting {
                name: "horizon",
                ..
            })
        ));
    }

    #[test]
    fn inactive_soft_constraints_keep_the_shortcut() {
        let mut s = NmpcSettings::tuned();
        s.soft.tilt_max = Some(1.2);
        s.soft.altitude_min = Some(-10.0);
        let mut x0 = State::zeros();
        x0[2] = 1.0;
        let r = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
        check_paths(s, x0, &r, true);
    }
}
