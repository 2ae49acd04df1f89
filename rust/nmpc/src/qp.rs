//! The sparse QP of one SQP iteration and its Clarabel backend.
//!
//! Multiple shooting with `X(0)` fixed: the decision vector is
//! `z = [U₀, X₁, U₁, X₂, …, U_{N−1}, X_N, slacks]`. Clarabel's standard form is
//! `min ½zᵀPz + qᵀz  s.t.  Az + s = b, s ∈ {0}^{12N} × ℝ₊^m`. The sparsity pattern of `P` and `A`
//! is fixed at construction (every structural nonzero is stored, also when its value is zero), so
//! each iteration only overwrites values and Clarabel's `update_A/q/b` can be used.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use quadnmpc_plant::{NU, NX};

use serde::{Deserialize, Serialize};

use crate::error::{NmpcError, Result};
use crate::settings::{NmpcSettings, QpSettings};

/// Stage width of the decision vector: one input and the following state.
pub(crate) const STAGE: usize = NU + NX;

/// Offsets of the blocks of `z` and of the constraint rows.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    /// Horizon N.
    pub n: usize,
    /// Slacks per stage.
    pub ns: usize,
    /// Slack indices inside a stage's slack block (None if the constraint is off).
    pub s_tilt: Option<usize>,
    pub s_alt: Option<usize>,
    pub s_rate: Option<usize>,
    /// Obstacle slack index, with `obs_slots` rows per stage (None: no scene).
    pub s_obs: Option<usize>,
    pub obs_slots: usize,
    /// Number of variables.
    pub nz: usize,
    /// Number of equality rows (12N).
    pub meq: usize,
    /// Number of inequality rows.
    pub mineq: usize,
    /// First row of the tilt rows (4 per stage), altitude rows (1), rate rows (8), obstacle
    /// rows (`obs_slots`), slack rows.
    pub row_tilt: usize,
    pub row_alt: usize,
    pub row_rate: usize,
    pub row_obs: usize,
    pub row_slack: usize,
}

impl Layout {
    /// The layout of `s`'s OCP, with obstacle rows iff `obstacles` (the controller has a scene).
    pub fn new(s: &NmpcSettings, obstacles: bool) -> Self {
        let n = s.horizon;
        let mut ns = 0;
        let mut next = || {
            ns += 1;
            Some(ns - 1)
        };
        let s_tilt = s.soft.tilt_max.and_then(|_| next());
        let s_alt = s.soft.altitude_min.and_then(|_| next());
        let s_rate = s.soft.input_rate_max.and_then(|_| next());
        let s_obs = obstacles.then(&mut next).flatten();
        let obs_slots = if obstacles { s.soft.obstacles.slots } else { 0 };
        let meq = NX * n;
        let row_tilt = meq + 2 * NU * n;
        let row_alt = row_tilt + if s_tilt.is_some() { 4 * n } else { 0 };
        let row_rate = row_alt + if s_alt.is_some() { n } else { 0 };
        let row_obs = row_rate + if s_rate.is_some() { 2 * NU * n } else { 0 };
        let row_slack = row_obs + obs_slots * n;
        let m = row_slack + ns * n;
        Self {
            n,
            ns,
            s_tilt,
            s_alt,
            s_rate,
            s_obs,
            obs_slots,
            nz: STAGE * n + ns * n,
            meq,
            mineq: m - meq,
            row_tilt,
            row_alt,
            row_rate,
            row_obs,
            row_slack,
        }
    }

    /// Index of `U_k` (k = 0..N−1).
    #[inline]
    pub fn u(&self, k: usize) -> usize {
        k * STAGE
    }

    /// Index of `X_k` (k = 1..N).
    #[inline]
    pub fn x(&self, k: usize) -> usize {
        (k - 1) * STAGE + NU
    }

    /// Index of slack `j` of stage k (k = 0..N−1).
    #[inline]
    pub fn slack(&self, k: usize, j: usize) -> usize {
        STAGE * self.n + k * self.ns + j
    }

    /// Total rows.
    pub fn m(&self) -> usize {
        self.meq + self.mineq
    }
}

/// Fixed-pattern sparse matrix assembled from a triplet list.
///
/// Values are written into `trip` (in the order the pattern was declared) and scattered into
/// `csc.nzval` through `perm`; nothing is allocated after construction.
#[derive(Debug, Clone)]
pub(crate) struct PatternMatrix {
    pub csc: CscMatrix<f64>,
    /// `perm[t]` = position in `csc.nzval` of triplet `t`.
    perm: Vec<usize>,
    pub trip: Vec<f64>,
}

impl PatternMatrix {
    /// Build from `(row, col)` pairs (must be unique) and initial values.
    pub fn new(m: usize, n: usize, rows: &[usize], cols: &[usize], vals: &[f64]) -> Self {
        let nnz = rows.len();
        let mut order: Vec<usize> = (0..nnz).collect();
        order.sort_unstable_by_key(|&t| (cols[t], rows[t]));
        let mut colptr = vec![0usize; n + 1];
        let mut rowval = Vec::with_capacity(nnz);
        let mut nzval = Vec::with_capacity(nnz);
        let mut perm = vec![0usize; nnz];
        for (pos, &t) in order.iter().enumerate() {
            colptr[cols[t] + 1] += 1;
            rowval.push(rows[t]);
            nzval.push(vals[t]);
            perm[t] = pos;
        }
        for j in 0..n {
            colptr[j + 1] += colptr[j];
        }
        debug_assert!(order
            .windows(2)
            .all(|w| (cols[w[0]], rows[w[0]]) != (cols[w[1]], rows[w[1]])));
        Self {
            csc: CscMatrix::new(m, n, colptr, rowval, nzval),
            perm,
            trip: vals.to_vec(),
        }
    }

    /// Scatter `trip` into the CSC values.
    pub fn scatter(&mut self) {
        for (t, &p) in self.perm.iter().enumerate() {
            self.csc.nzval[p] = self.trip[t];
        }
    }

    /// `out += Aᵀ y`.
    pub fn add_at_y(&self, y: &[f64], out: &mut [f64]) {
        let c = &self.csc;
        for (j, o) in out.iter_mut().enumerate().take(c.n) {
            let mut acc = 0.0;
            for p in c.colptr[j]..c.colptr[j + 1] {
                acc += c.nzval[p] * y[c.rowval[p]];
            }
            *o += acc;
        }
    }

    /// `out = A z`.
    pub fn mul(&self, z: &[f64], out: &mut [f64]) {
        out.iter_mut().for_each(|v| *v = 0.0);
        let c = &self.csc;
        for (j, zj) in z.iter().enumerate().take(c.n) {
            for p in c.colptr[j]..c.colptr[j + 1] {
                out[c.rowval[p]] += c.nzval[p] * zj;
            }
        }
    }
}

/// How one QP of an SQP iteration ended: Clarabel's own [`SolverStatus`] when Clarabel ran,
/// else which other path answered or why none could. Names (as shown in Python) come from
/// [`QpStatus::name`] only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// Answered by the condensed shortcut ([`crate::QpSettings::unconstrained_shortcut`]): the
    /// QP's exact optimum, without Clarabel.
    Shortcut,
    /// Clarabel ran and ended with this status.
    Clarabel(SolverStatus),
    /// Clarabel reported a solution that is not finite (with this status).
    NonFiniteSolution(SolverStatus),
    /// Clarabel rejected the QP data at setup.
    SetupFailed,
    /// Failure injected by [`crate::QpSettings::fail_at_iteration`] (testing hook).
    Injected,
}

impl QpStatus {
    /// The QP produced a usable (finite) solution.
    pub fn is_ok(&self) -> bool {
        matches!(
            self,
            Self::Shortcut | Self::Clarabel(SolverStatus::Solved | SolverStatus::AlmostSolved)
        )
    }

    /// Lower-case name: `"shortcut"`, Clarabel's status in snake case (`"solved"`,
    /// `"almost_solved"`, `"max_iterations"`, …), `"non_finite_solution"`, `"setup_failed"`
    /// or `"injected_failure"`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Shortcut => "shortcut",
            Self::Clarabel(s) => clarabel_name(*s),
            Self::NonFiniteSolution(_) => "non_finite_solution",
            Self::SetupFailed => "setup_failed",
            Self::Injected => "injected_failure",
        }
    }

    /// Every name [`QpStatus::name`] can return.
    pub const NAMES: [&'static str; 16] = [
        "shortcut",
        "unsolved",
        "solved",
        "primal_infeasible",
        "dual_infeasible",
        "almost_solved",
        "almost_primal_infeasible",
        "almost_dual_infeasible",
        "max_iterations",
        "max_time",
        "numerical_error",
        "insufficient_progress",
        "callback_terminated",
        "non_finite_solution",
        "setup_failed",
        "injected_failure",
    ];
}

fn clarabel_name(s: SolverStatus) -> &'static str {
    match s {
        SolverStatus::Unsolved => "unsolved",
        SolverStatus::Solved => "solved",
        SolverStatus::PrimalInfeasible => "primal_infeasible",
        SolverStatus::DualInfeasible => "dual_infeasible",
        SolverStatus::AlmostSolved => "almost_solved",
        SolverStatus::AlmostPrimalInfeasible => "almost_primal_infeasible",
        SolverStatus::AlmostDualInfeasible => "almost_dual_infeasible",
        SolverStatus::MaxIterations => "max_iterations",
        SolverStatus::MaxTime => "max_time",
        SolverStatus::NumericalError => "numerical_error",
        SolverStatus::InsufficientProgress => "insufficient_progress",
        SolverStatus::CallbackTerminated => "callback_terminated",
    }
}

impl Serialize for QpStatus {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for QpStatus {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        let clarabel = [
            SolverStatus::Unsolved,
            SolverStatus::Solved,
            SolverStatus::PrimalInfeasible,
            SolverStatus::DualInfeasible,
            SolverStatus::AlmostSolved,
            SolverStatus::AlmostPrimalInfeasible,
            SolverStatus::AlmostDualInfeasible,
            SolverStatus::MaxIterations,
            SolverStatus::MaxTime,
            SolverStatus::NumericalError,
            SolverStatus::InsufficientProgress,
            SolverStatus::CallbackTerminated,
        ];
        match name.as_str() {
            "shortcut" => Ok(Self::Shortcut),
            // (The status behind a non-finite solution is not kept in the name.)
            "non_finite_solution" => Ok(Self::NonFiniteSolution(SolverStatus::Solved)),
            "setup_failed" => Ok(Self::SetupFailed),
            "injected_failure" => Ok(Self::Injected),
            other => clarabel
                .into_iter()
                .find(|s| clarabel_name(*s) == other)
                .map(Self::Clarabel)
                .ok_or_else(|| serde::de::Error::custom(format!("unknown QP status `{other}`"))),
        }
    }
}

/// Outcome of one QP solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct QpOutcome {
    pub status: QpStatus,
    pub iterations: u32,
}

impl QpOutcome {
    /// The QP produced a usable solution.
    pub fn ok(&self) -> bool {
        self.status.is_ok()
    }
}

/// Whether the values of `P` changed since the previous QP (same pattern).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum HessianValues {
    /// The solver's `P` is still right.
    Unchanged,
    /// Overwrite the solver's `P`.
    Changed,
}

/// Clarabel wrapper that keeps one solver alive across QPs when allowed.
pub(crate) struct QpBackend {
    settings: DefaultSettings<f64>,
    reuse: bool,
    solver: Option<DefaultSolver<f64>>,
    cones: Vec<SupportedConeT<f64>>,
    /// Solution (primal, dual) of the last successful solve.
    pub x: Vec<f64>,
    pub y: Vec<f64>,
}

impl QpBackend {
    pub fn new(qp: &QpSettings, meq: usize, mineq: usize, nz: usize) -> Self {
        let settings = DefaultSettings::<f64> {
            max_iter: qp.max_iter,
            verbose: false,
            tol_gap_abs: qp.tol_gap_abs,
            tol_gap_rel: qp.tol_gap_rel,
            tol_feas: qp.tol_feas,
            equilibrate_enable: qp.equilibrate,
            iterative_refinement_enable: qp.iterative_refinement,
            presolve_enable: false,
            input_sparse_dropzeros: false,
            direct_solve_method: "qdldl".to_string(),
            ..DefaultSettings::default()
        };
        Self {
            settings,
            reuse: qp.reuse_solver,
            solver: None,
            cones: [
                (meq > 0).then_some(SupportedConeT::ZeroConeT(meq)),
                (mineq > 0).then_some(SupportedConeT::NonnegativeConeT(mineq)),
            ]
            .into_iter()
            .flatten()
            .collect(),
            x: vec![0.0; nz],
            y: vec![0.0; meq + mineq],
        }
    }

    fn build(
        &self,
        p: &CscMatrix<f64>,
        q: &[f64],
        a: &CscMatrix<f64>,
        b: &[f64],
    ) -> Result<DefaultSolver<f64>> {
        DefaultSolver::new(p, q, a, b, &self.cones, self.settings.clone())
            .map_err(|e| NmpcError::QpSetup(e.to_string()))
    }

    /// Solve the QP; on success the solution is in `self.x`, `self.y`. With
    /// [`HessianValues::Changed`] the values of `P` are overwritten too (same pattern).
    pub fn solve(
        &mut self,
        p: &CscMatrix<f64>,
        q: &Vec<f64>,
        a: &CscMatrix<f64>,
        b: &Vec<f64>,
        hessian: HessianValues,
    ) -> QpOutcome {
        let p_changed = hessian == HessianValues::Changed;
        let updated = match (self.reuse, self.solver.as_mut()) {
            (true, Some(s)) => {
                (!p_changed || s.update_P(&p.nzval).is_ok())
                    && s.update_A(&a.nzval).is_ok()
                    && s.update_q(q).is_ok()
                    && s.update_b(b).is_ok()
            }
            _ => false,
        };
        if !updated {
            match self.build(p, q, a, b) {
                Ok(s) => self.solver = Some(s),
                Err(_) => {
                    self.solver = None;
                    return QpOutcome {
                        status: QpStatus::SetupFailed,
                        iterations: 0,
                    };
                }
            }
        }
        let Some(solver) = self.solver.as_mut() else {
            return QpOutcome {
                status: QpStatus::SetupFailed,
                iterations: 0,
            };
        };
        solver.solve();
        let sol = &solver.solution;
        let finite = sol.x.iter().all(|v| v.is_finite()) && sol.z.iter().all(|v| v.is_finite());
        let status = match QpStatus::Clarabel(sol.status) {
            s if s.is_ok() && !finite => QpStatus::NonFiniteSolution(sol.status),
            s => s,
        };
        if status.is_ok() {
            self.x.copy_from_slice(&sol.x);
            self.y.copy_from_slice(&sol.z);
        }
        QpOutcome {
            status,
            iterations: sol.iterations,
        }
    }
}
