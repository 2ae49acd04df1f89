//! The QP of one SQP iteration: its data (values rewritten on the fixed patterns of
//! [`super::structure`]) and the dispatch to the solvers — the condensed shortcut, else Clarabel
//! on the condensed or the sparse QP.

use quadnmpc_plant::{InputJacobian, StateJacobian, NU};

use crate::condense::{CondensedQp, OnShortcutMiss};
pub(super) use crate::qp::HessianValues;
use crate::qp::{Layout, PatternMatrix, QpBackend, QpOutcome, QpStatus};
use crate::riccati::RiccatiQp;
use crate::settings::NmpcSettings;

/// The QP's data: `min ½zᵀPz + q_·ᵀz s.t. Az + s = b_·` (see [`crate::qp`]).
pub(super) struct QpData {
    /// QP Hessian (upper triangle): the diagonal cost Hessian, plus the convexified stage blocks
    /// of the constraint curvature with [`crate::HessianApprox::Exact`].
    pub p: PatternMatrix,
    /// Constraint matrix (defect rows rewritten by each linearisation).
    pub a: PatternMatrix,
    /// Right-hand side with the true input bounds.
    pub b: Vec<f64>,
    /// Linear cost term of the OCP.
    pub q: Vec<f64>,
    /// Linear term with the exact Hessian's curvature correction (`q − (P − diag) z`).
    pub q_qp: Vec<f64>,
    /// Right-hand side with the input bounds tightened to the trust region.
    pub b_qp: Vec<f64>,
    /// Constant term of the OCP cost (so that `½zᵀPz + qᵀz + cost_const = J`).
    pub cost_const: f64,
    /// `‖q‖∞`, the scale of the KKT residual.
    pub q_norm: f64,
}

impl QpData {
    /// `b_qp` = `b` with the input bound rows tightened to `|U − Ū| ≤ r` around the inputs `Ū`
    /// of `z` (a box trust region; the KKT test and the merit keep the true bounds in `b`).
    pub fn input_trust_region(&mut self, lay: &Layout, z: &[f64], r: f64) {
        self.b_qp.copy_from_slice(&self.b);
        let rb = lay.meq;
        for k in 0..lay.n {
            let ou = lay.u(k);
            for j in 0..NU {
                let (upper, lower) = (rb + 2 * NU * k + j, rb + 2 * NU * k + NU + j);
                let u = z[ou + j];
                self.b_qp[upper] = self.b[upper].min(u + r);
                self.b_qp[lower] = self.b[lower].min(r - u);
            }
        }
    }
}

/// Which linear term the QP uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum LinearTerm {
    /// The OCP's `q` (Gauss–Newton).
    Cost,
    /// `q_qp`, corrected for the exact Hessian's curvature.
    CurvatureCorrected,
}

/// Which input bounds the QP uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum InputBounds {
    /// The true bounds `b`.
    True,
    /// The trust region `b_qp`.
    TrustRegion,
}

/// Which solvers may answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Route {
    /// The shortcut if enabled and applicable, else Clarabel.
    ShortcutFirst,
    /// Clarabel only (used once at setup, so that its setup happens there).
    ClarabelOnly,
}

/// One QP to solve.
#[derive(Debug, Clone, Copy)]
pub(super) struct QpRequest {
    pub linear: LinearTerm,
    pub bounds: InputBounds,
    pub hessian: HessianValues,
    pub route: Route,
    /// SQP iteration of the solve this QP belongs to (0-based), for
    /// [`crate::QpSettings::fail_at_iteration`].
    pub iteration: u32,
}

/// Where the last successful QP's primal–dual solution is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum SolutionAt {
    Sparse,
    Condensed,
    Riccati,
}

/// The QP solvers and what they remember between QPs.
pub(super) struct QpSolvers {
    /// Clarabel on the sparse multiple-shooting QP.
    pub backend: QpBackend,
    /// The condensed QP, for [`crate::QpSettings::condensing`] and
    /// [`crate::QpSettings::unconstrained_shortcut`] on [`crate::ShortcutSolver::Condensed`].
    pub condensed: Option<CondensedQp>,
    /// The shortcut by the Riccati recursion ([`crate::ShortcutSolver::Riccati`]).
    pub riccati: Option<RiccatiQp>,
    /// Where the last QP's solution is.
    pub at: SolutionAt,
    /// `P` changed since `backend` last saw it (QPs answered by `condensed` in between).
    pub p_stale: bool,
    /// The last [`Self::solve`] went through the shortcut's solver (whether or not the shortcut
    /// settled it): that solver holds that QP's Hessian (and, condensed, its Jacobians), so
    /// [`Self::solve_same_hessian`] may follow.
    pub shortcut_fresh: bool,
    /// Testing hook: [`crate::QpSettings::fail_at_iteration`].
    fail_at: Option<u32>,
    /// Give Clarabel the condensed QP when the shortcut misses
    /// ([`crate::QpSettings::condensing`]).
    on_miss: OnShortcutMiss,
}

impl QpSolvers {
    pub fn new(settings: &NmpcSettings, lay: &Layout, a: &PatternMatrix) -> Self {
        let qp = &settings.qp;
        let riccati = qp.unconstrained_shortcut && qp.shortcut_solver.riccati(settings.horizon);
        // (Condensing stores O(N²) sensitivity blocks and a dense 4N × 4N Hessian: long
        // horizons keep the sparse QP only.)
        let condensed = (qp.condensing
            || (qp.unconstrained_shortcut
                && !riccati
                && settings.horizon <= crate::MAX_CONDENSED_HORIZON))
            .then(|| {
                let mut c = CondensedQp::new(qp, lay, &a.csc);
                c.shortcut &= !riccati;
                c
            });
        Self {
            backend: QpBackend::new(qp, lay.meq, lay.mineq, lay.nz),
            condensed,
            riccati: riccati.then(|| RiccatiQp::new(lay, &a.csc)),
            at: SolutionAt::Sparse,
            p_stale: false,
            shortcut_fresh: false,
            fail_at: qp.fail_at_iteration,
            on_miss: if qp.condensing {
                OnShortcutMiss::Clarabel
            } else {
                OnShortcutMiss::GiveUp
            },
        }
    }

    /// Solve the QP `data` describes with the model Jacobians `ja`, `jb` (for condensing).
    pub fn solve(
        &mut self,
        data: &QpData,
        ja: &[StateJacobian],
        jb: &[InputJacobian],
        req: QpRequest,
    ) -> QpOutcome {
        self.shortcut_fresh = false;
        if self.fail_at == Some(req.iteration) && req.route == Route::ShortcutFirst {
            return QpOutcome {
                status: QpStatus::Injected,
                iterations: 0,
            };
        }
        let q = match req.linear {
            LinearTerm::Cost => &data.q,
            LinearTerm::CurvatureCorrected => &data.q_qp,
        };
        let b = match req.bounds {
            InputBounds::True => &data.b,
            InputBounds::TrustRegion => &data.b_qp,
        };
        let p_changed = req.hessian == HessianValues::Changed;
        if let (Some(r), Route::ShortcutFirst) = (self.riccati.as_mut(), req.route) {
            let out = r.solve(&data.p.csc, q, &data.a.csc, b, ja, jb);
            self.shortcut_fresh = true;
            if let Some(out) = out {
                self.at = SolutionAt::Riccati;
                self.p_stale |= p_changed;
                return out;
            }
        }
        if let Some(c) = self.condensed.as_mut() {
            let shortcut = c.shortcut;
            if req.route == Route::ClarabelOnly {
                c.shortcut = false;
            }
            let out = c.solve(&data.p.csc, q, &data.a.csc, b, ja, jb, self.on_miss);
            c.shortcut = shortcut;
            self.shortcut_fresh = true;
            if let Some(out) = out {
                self.at = SolutionAt::Condensed;
                // The sparse solver did not see this QP's P.
                self.p_stale |= p_changed;
                return out;
            }
        }
        self.at = SolutionAt::Sparse;
        let hessian = if p_changed || std::mem::take(&mut self.p_stale) {
            HessianValues::Changed
        } else {
            HessianValues::Unchanged
        };
        let out = self.backend.solve(&data.p.csc, q, &data.a.csc, b, hessian);
        // The shortcut missed (or was not asked): its next QPs start from this one's general
        // rows and free slacks.
        if let (Some(r), true) = (self.riccati.as_mut(), out.ok()) {
            r.seed(&data.a.csc, &self.backend.x, &self.backend.y);
        }
        out
    }

    /// The QP with linear term `q` and right-hand side `b` (true input bounds) on the `P`,
    /// inequality rows and Jacobians `ja`, `jb` of the last QP the condensed solver built, by
    /// the shortcut alone ([`CondensedQp::solve_same_hessian`], [`RiccatiQp::solve_same_hessian`]);
    /// `None` if it cannot answer.
    pub fn solve_same_hessian(
        &mut self,
        q: &[f64],
        a: &PatternMatrix,
        b: &[f64],
        ja: &[StateJacobian],
        jb: &[InputJacobian],
    ) -> Option<QpOutcome> {
        if let Some(r) = self.riccati.as_mut() {
            let out = r.solve_same_hessian(q, &a.csc, b, ja, jb)?;
            self.at = SolutionAt::Riccati;
            return Some(out);
        }
        let out = self
            .condensed
            .as_mut()?
            .solve_same_hessian(q, &a.csc, b, ja, jb)?;
        self.at = SolutionAt::Condensed;
        Some(out)
    }

    /// Primal and dual solution of the last successful QP.
    pub fn solution(&self) -> (&[f64], &[f64]) {
        match (&self.condensed, &self.riccati, self.at) {
            (Some(c), _, SolutionAt::Condensed) => (&c.x, &c.y),
            (_, Some(r), SolutionAt::Riccati) => (&r.x, &r.y),
            _ => (&self.backend.x, &self.backend.y),
        }
    }

    /// The shortcut's working set (the Riccati one's, else the condensed one's), if there is a
    /// shortcut solver.
    pub fn working_set(&self) -> Option<&[Option<(usize, f64)>]> {
        match (&self.riccati, &self.condensed) {
            (Some(r), _) => Some(r.working_set()),
            (None, Some(c)) => Some(c.working_set()),
            (None, None) => None,
        }
    }

    /// Restore the working set [`Self::working_set`] gave: `None` if there is no shortcut
    /// solver, else whether it fits (nothing changed if not).
    pub fn set_working_set(&mut self, ws: &[Option<(usize, f64)>]) -> Option<bool> {
        match (&mut self.riccati, &mut self.condensed) {
            (Some(r), _) => Some(r.set_working_set(ws)),
            (None, Some(c)) => Some(c.set_working_set(ws)),
            (None, None) => None,
        }
    }

    /// The Riccati shortcut's general rows and free slacks ([`RiccatiQp::general_working_set`]).
    pub fn general_working_set(&self) -> Option<(&[usize], &[bool])> {
        self.riccati.as_ref().map(RiccatiQp::general_working_set)
    }

    /// Restore [`Self::general_working_set`]: `None` without the Riccati shortcut, else whether
    /// it fits (nothing changed if not).
    pub fn set_general_working_set(&mut self, rows: &[usize], free: &[bool]) -> Option<bool> {
        self.riccati
            .as_mut()
            .map(|r| r.set_general_working_set(rows, free))
    }

    /// Forget the shortcut's working set.
    pub fn reset(&mut self) {
        self.shortcut_fresh = false;
        if let Some(c) = self.condensed.as_mut() {
            c.reset();
        }
        if let Some(r) = self.riccati.as_mut() {
            r.reset();
        }
    }
}
