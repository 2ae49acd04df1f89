//! The shortcut by a Riccati recursion: the multiple-shooting QP of [`crate::qp`] with the
//! slacks at zero and a working set of input bounds held as equalities, solved in `O(N)` on its
//! stage structure — the same answer as the condensed shortcut ([`crate::condense`]), whose
//! dense `4N × 4N` factorisation grows as `N³`.
//!
//! With `X_0 = 0` (its value is in `c_0`), the defect rows `X_{k+1} = A_k X_k + B_k U_k + c_k` and
//! the stage cost `½[X;U]ᵀ[Q_k S_kᵀ; S_k R_k][X;U] + q_Xᵀ X + q_Uᵀ U`, the cost to go from stage
//! `k` is `½XᵀP_k X + p_kᵀX + const` under the affine policy `U_k = K_k X_k + κ_k`. Backwards from
//! `P_N = Q_N`, `p_N = q_{X_N}`, with `M = R_k + B_kᵀP_{k+1}B_k`, `G = S_k + B_kᵀP_{k+1}A_k`,
//! `h = P_{k+1}c_k + p_{k+1}`, `g = q_{U_k} + B_kᵀh`:
//!
//! - the inputs fixed by the working set (set `C`) take their bound values `u_C`; the free ones
//!   (`F`) solve `M_FF U_F = −(G_F X + g_F + M_FC u_C)`: with `M'` = `M` with the rows and
//!   columns of `C` replaced by the identity and `G'`, `g'` the right-hand sides (`G'_C = 0`,
//!   `g'_C = −u_C`), `K = −M'⁻¹G'`, `κ = −M'⁻¹g'` by a 4 × 4 Cholesky factorisation;
//! - `P_k = Q_k + A_kᵀP_{k+1}A_k − G'ᵀM'⁻¹G'`, `p_k = q_{X_k} + A_kᵀh + Gᵀκ` (the free part of
//!   `Mκ + g` vanishes and `K_C = 0`).
//!
//! A forward pass gives `U_k`, `X_{k+1}` and the cost-to-go gradients `λ_{k+1} = P_{k+1}X_{k+1} +
//! p_{k+1}`, from which a fixed input's multiplier follows by stationarity,
//! `(M U + G X + g)_c + sign·μ = 0`. The working set changes as the condensed shortcut's does
//! (violated bound rows join, negative multipliers leave, at most [`MAX_ACTIVE_SET_ROUNDS`]
//! rounds); a point that satisfies every row of the QP with non-negative multipliers is its
//! exact optimum. The defect multipliers follow from [`crate::stages::expand`], as on the
//! condensed path, so both paths hand the SQP the same primal–dual solution.
//!
//! Rows other than input bounds (obstacle rows, the soft constraints' rows: each with its
//! slack) join the working set too, held as equalities `C z = d` with their slacks at zero, by
//! the range-space method on the recursion's factor part: the response `z_i` to row `i`'s
//! entries as the linear term (defects and fixed inputs zero: one vector pass and one forward
//! pass) gives column `i` of `S = C [z_1 … z_m]` (`= −C H⁻¹ Cᵀ` on the free inputs), the
//! multipliers solve `−S μ = C z_0 − d` for the solution `z_0` without the rows, and a last pass
//! on `q + Cᵀμ` gives the solution. Such a row leaves the working set when its multiplier is
//! negative; the point is optimal only if every slack's sign row keeps a non-negative
//! multiplier (the slack's linear weight covers the rows' multipliers: else the slack would
//! leave zero: it is freed, and `s = −D⁻¹(q_s + Eᵀμ)` by stationarity adds `E D⁻¹ Eᵀ` to the
//! Schur matrix). The factor part does not depend on these rows, so a change of them costs
//! `m + 1` vector passes (and one more for a step of iterative refinement: rows at neighbouring
//! stages make the Schur matrix ill-conditioned), not a factorisation. Per round the most
//! violated general row of each stage joins, and bound rows join only in rounds without a
//! violated general row (joined together, the bounds fix the inputs the rows need and the
//! working set turns degenerate); a row dependent on the others is dropped. After at most
//! [`MAX_GENERAL_ROUNDS`] rounds of joins the QP goes to Clarabel, and the next QPs start from
//! the rows that bind in Clarabel's solution ([`RiccatiQp::seed`]).

use clarabel::algebra::CscMatrix;
use nalgebra::SMatrix;
use quadnmpc_plant::{
    has_step_jacobian_structure, step_jacobian_mul, step_jacobian_tr_mul, InputJacobian, State,
    StateJacobian, NU, NX,
};

use crate::qp::{Layout, QpOutcome, QpStatus};
use crate::stages::{
    bound_rows, expand, IneqEntries, InputVec, StageBlocks, StageQ, StageR, StageS,
};

/// Rounds of working-set changes before leaving the QP to Clarabel (as the condensed shortcut).
const MAX_ACTIVE_SET_ROUNDS: usize = 16;

/// Most general rows (rows other than input bounds) the working set holds at once.
const MAX_GENERAL_ROWS: usize = 24;

/// Rounds in which general rows join before leaving the QP to Clarabel: the working set that
/// the QP before left ([`RiccatiQp::seed`] after a miss) is mostly right, and a long search
/// costs more than Clarabel.
const MAX_GENERAL_ROUNDS: usize = 3;

/// A slack of another solver's solution is free in [`RiccatiQp::seed`]'s working set above
/// this value [-].
const SEED_SLACK: f64 = 1e-6;

/// A general row whose Cholesky pivot falls below this share of its Schur diagonal is taken as
/// dependent on the rows before it ([`solve_skipping_dependent`]) [-].
const DEPENDENT_PIVOT: f64 = 1e-12;

/// How closely a general row of the working set must hold as an equality (relative to
/// `1 + |b|`) for the point to count as the QP's optimum.
const GENERAL_ROW_TOL: f64 = 1e-7;

type Gain = SMatrix<f64, NU, NX>;

/// The Riccati shortcut's data and work space.
pub(crate) struct RiccatiQp {
    lay: Layout,
    blocks: StageBlocks,
    /// Per inequality row: `Some((4k + j, ±1))` for a bound row `±U_{k,j} ≤ b`.
    bound_row: Vec<Option<(usize, f64)>>,
    /// Where the inequality rows have entries (their values `A_ineq z` each round).
    ineq: IneqEntries,
    /// Per input column `4k + j`: the bound row (index among the inequality rows) and sign it
    /// is fixed by.
    fixed: Vec<Option<(usize, f64)>>,
    /// The factor part, per stage: `M`, `G` (unmodified, for the multipliers), the Cholesky
    /// factor of `M'`, the gain `K`, and `P_k` (k = 1..N; index 0 unused).
    m: Vec<StageR>,
    g_mat: Vec<StageS>,
    chol: Vec<Option<nalgebra::Cholesky<f64, nalgebra::Const<NU>>>>,
    gain: Vec<Gain>,
    pmat: Vec<StageQ>,
    /// The vector part, per stage: `g` (unmodified), `κ_k`, `p_k`.
    g_vec: Vec<InputVec>,
    kff: Vec<InputVec>,
    pvec: Vec<State>,
    /// Stages `0..factored_below` of the factor part are stale (a working-set change there, or
    /// new data: `n` means all); the factor part depends on `P`, the Jacobians and the working
    /// set only.
    factored_below: usize,
    /// Inputs and slacks (`[U₀ … U_{N−1}, slacks]`, slacks zero) and the inequality multipliers.
    w: Vec<f64>,
    wy: Vec<f64>,
    /// The states of the last forward pass (`X_0 = 0` at index 0).
    xs: Vec<State>,
    /// The general rows (inequality rows other than input bounds, e.g. obstacle rows) held as
    /// equalities, their multipliers, and the linear term with the multipliers folded in
    /// (`q + Cᵀμ`); the rows are kept between QPs (and saved with the controller's state), and
    /// taken from Clarabel's solution after a miss ([`Self::seed`]).
    general: Vec<usize>,
    general_mu: Vec<f64>,
    q_mod: Vec<f64>,
    /// Per slack: whether it is free (its sign row `−s ≤ 0` out of the working set; only a
    /// slack of a general row of the working set can be) and its value.
    slack_free: Vec<bool>,
    slack: Vec<f64>,
    /// Violated general rows of a round: (stage, row, violation over the row's norm).
    candidates: Vec<(usize, usize, f64)>,
    /// The stage blocks are those of the last [`Self::solve`]'s `P`.
    built: bool,
    /// Full primal–dual solution of the sparse QP (valid after a successful solve).
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    work: Vec<f64>,
}

impl RiccatiQp {
    /// Set up for the sparse QP with layout `lay` and constraint matrix `a`.
    pub fn new(lay: &Layout, a: &CscMatrix<f64>) -> Self {
        let n = lay.n;
        Self {
            lay: lay.clone(),
            blocks: StageBlocks::new(lay),
            bound_row: bound_rows(lay, a),
            ineq: IneqEntries::new(lay, a),
            fixed: vec![None; NU * n],
            m: vec![StageR::zeros(); n],
            g_mat: vec![StageS::zeros(); n],
            chol: vec![None; n],
            gain: vec![Gain::zeros(); n],
            pmat: vec![StageQ::zeros(); n + 1],
            g_vec: vec![InputVec::zeros(); n],
            kff: vec![InputVec::zeros(); n],
            pvec: vec![State::zeros(); n + 1],
            factored_below: n,
            w: vec![0.0; NU * n + lay.ns * n],
            wy: vec![0.0; lay.mineq],
            xs: vec![State::zeros(); n + 1],
            general: Vec::new(),
            general_mu: Vec::new(),
            q_mod: vec![0.0; lay.nz],
            slack_free: vec![false; lay.ns * n],
            slack: vec![0.0; lay.ns * n],
            candidates: Vec::new(),
            built: false,
            x: vec![0.0; lay.nz],
            y: vec![0.0; lay.m()],
            work: vec![0.0; lay.nz],
        }
    }

    /// Forget the working set and the stage blocks (see [`crate::condense::CondensedQp::reset`]).
    pub fn reset(&mut self) {
        self.forget_working_set();
        self.built = false;
    }

    fn forget_working_set(&mut self) {
        self.fixed.iter_mut().for_each(|f| *f = None);
        self.general.clear();
        self.slack_free.iter_mut().for_each(|f| *f = false);
        self.factored_below = self.lay.n;
    }

    /// Take the general part of the working set from another solver's primal–dual solution
    /// `(x, y)` of a QP of this pattern (Clarabel's, after the shortcut missed): the general
    /// rows whose multiplier exceeds [`crate::stages::seed_threshold`] and the slacks above
    /// [`SEED_SLACK`], and with them the binding bounds; without a binding general row the
    /// working set starts empty, as after any miss (a QP of input bounds alone settles in a
    /// few rounds, and the flights without obstacle rows stay bit for bit as they were). The
    /// next QPs of an SQP solve (and of the next steps) are mostly the same, so the shortcut
    /// answers them from these rows.
    pub fn seed(&mut self, a: &CscMatrix<f64>, x: &[f64], y: &[f64]) {
        let (n, meq) = (self.lay.n, self.lay.meq);
        let body = crate::qp::STAGE * n;
        let signs = self.lay.row_slack - meq..self.lay.row_slack - meq + self.lay.ns * n;
        self.forget_working_set();
        let ineq = &y[meq..meq + self.lay.mineq];
        let least = crate::stages::seed_threshold(ineq);
        for (r, &mu) in ineq.iter().enumerate() {
            if mu > least
                && self.bound_row[r].is_none()
                && !signs.contains(&r)
                && self.general.len() < MAX_GENERAL_ROWS
                && acts_on_the_plan(&self.ineq, a, r, body)
            {
                self.general.push(r);
            }
        }
        for (free, &s) in self.slack_free.iter_mut().zip(&x[body..]) {
            *free = s > SEED_SLACK;
        }
        // With general rows, the bounds that bind beside them too (alone, they would have to
        // join again by the rounds, and the working sets turn degenerate on the way).
        if !self.general.is_empty() {
            for (r, &mu) in ineq.iter().enumerate() {
                if let Some((c, sign)) = self.bound_row[r] {
                    if mu > least && self.fixed[c].is_none() {
                        self.fixed[c] = Some((r, sign));
                    }
                }
            }
        }
    }

    /// The general part of the working set: the general rows held as equalities and, per
    /// slack, whether it is free.
    pub fn general_working_set(&self) -> (&[usize], &[bool]) {
        (&self.general, &self.slack_free)
    }

    /// Restore [`Self::general_working_set`]; false (and nothing changed) if it does not fit
    /// this QP (a row that is an input bound, a sign row or out of range, or another number of
    /// slacks).
    pub fn set_general_working_set(&mut self, rows: &[usize], free: &[bool]) -> bool {
        let signs = self.lay.row_slack - self.lay.meq
            ..self.lay.row_slack - self.lay.meq + self.lay.ns * self.lay.n;
        let fits = free.len() == self.slack_free.len()
            && rows.len() <= MAX_GENERAL_ROWS
            && rows
                .iter()
                .all(|&r| r < self.lay.mineq && self.bound_row[r].is_none() && !signs.contains(&r));
        if fits {
            self.general.clear();
            self.general.extend_from_slice(rows);
            self.slack_free.copy_from_slice(free);
        }
        fits
    }

    /// The working set: per input column, the bound row and sign it is fixed by (the same
    /// format as the condensed shortcut's).
    pub fn working_set(&self) -> &[Option<(usize, f64)>] {
        &self.fixed
    }

    /// Restore a working set; false (and nothing changed) if it does not fit this QP.
    pub fn set_working_set(&mut self, ws: &[Option<(usize, f64)>]) -> bool {
        let fits = crate::stages::working_set_fits(&self.bound_row, self.fixed.len(), ws);
        if fits {
            self.fixed.copy_from_slice(ws);
            self.factored_below = self.lay.n;
        }
        fits
    }

    /// Solve the sparse QP `min ½zᵀPz + qᵀz s.t. Az + s = b` (defect rows
    /// `X_{k+1} − ja[k] X_k − jb[k] U_k = b[12k..]`) by the shortcut; `None` if it does not
    /// settle (a slack's weight is negative, the rounds or the general rows' budget run out, a
    /// row cannot be held, or a factorisation fails). On success the full solution is in
    /// `self.x`, `self.y`.
    #[allow(clippy::too_many_arguments)]
    pub fn solve(
        &mut self,
        p: &CscMatrix<f64>,
        q: &[f64],
        a: &CscMatrix<f64>,
        b: &[f64],
        ja: &[StateJacobian],
        jb: &[InputJacobian],
    ) -> Option<QpOutcome> {
        self.blocks.extract(&self.lay, p);
        self.built = true;
        self.factored_below = self.lay.n;
        self.solve_same_hessian(q, a, b, ja, jb)
    }

    /// [`Self::solve`] on the `P` and the Jacobians `ja`, `jb` of the last [`Self::solve`] (the
    /// caller guarantees they are unchanged): the factor part of the recursion is kept where
    /// the working set did not change; `None` also if nothing was built yet.
    pub fn solve_same_hessian(
        &mut self,
        q: &[f64],
        a: &CscMatrix<f64>,
        b: &[f64],
        ja: &[StateJacobian],
        jb: &[InputJacobian],
    ) -> Option<QpOutcome> {
        if !self.built {
            return None;
        }
        let ok = self.working_set_solve(q, a, b, ja, jb);
        if !ok {
            self.forget_working_set();
            return None;
        }
        expand(
            &self.lay,
            &self.blocks,
            q,
            a,
            &self.ineq,
            b,
            ja,
            jb,
            &self.w,
            &self.wy,
            &mut self.x,
            &mut self.y,
            &mut self.work,
        );
        Some(QpOutcome {
            status: QpStatus::Shortcut,
            iterations: 0,
        })
    }

    /// The rounds of the shortcut; true when settled (`w`, `wy` hold the answer).
    fn working_set_solve(
        &mut self,
        q: &[f64],
        a: &CscMatrix<f64>,
        b: &[f64],
        ja: &[StateJacobian],
        jb: &[InputJacobian],
    ) -> bool {
        let (n, meq) = (self.lay.n, self.lay.meq);
        let body = crate::qp::STAGE * n;
        if !q[body..].iter().all(|v| *v >= 0.0) {
            return false;
        }
        // A non-finite Jacobian fails the QP (the structured products below would skip entries
        // outside the step Jacobian's structure).
        if !(ja.iter().all(|m| m.iter().all(|v| v.is_finite()))
            && jb.iter().all(|m| m.iter().all(|v| v.is_finite())))
        {
            return false;
        }
        debug_assert!(ja.iter().all(has_step_jacobian_structure));
        let tol = |b: f64| 1e-9 * (1.0 + b.abs());
        let signs = self.lay.row_slack - meq..self.lay.row_slack - meq + self.lay.ns * n;
        self.general_mu.clear();
        // A general row kept from the last QP may have lost its entries (an obstacle slot
        // now unused: the pattern is fixed, the values are zero).
        let ineq = &self.ineq;
        self.general.retain(|&r| acts_on_the_plan(ineq, a, r, body));
        let mut general_rounds = 0;
        for _round in 0..MAX_ACTIVE_SET_ROUNDS {
            if !(self.factor(ja, jb) && self.pass(q, a, b, ja, jb)) {
                return false;
            }
            if !self.x.iter().all(|v| v.is_finite()) {
                return false;
            }

            // The general rows of the working set hold as equalities (to the accuracy of the
            // small Schur system that made them so).
            for &r in &self.general {
                let (v, br) = (self.ineq.row_value(a, r, &self.x), b[meq + r]);
                if (v - br).abs() > GENERAL_ROW_TOL * (1.0 + br.abs()) {
                    return false;
                }
            }

            // Primal feasibility. Violated general rows (rows with entries on the inputs or
            // states other than input bounds) join the working set first, the most violated of
            // each stage (measured in the row's norm) in a round; the violated bound rows join
            // when no general row is violated (joined at once, they would fix inputs the rows
            // need, and the working set would turn degenerate). A free slack below zero is
            // fixed at zero again.
            let mut changed = false;
            self.candidates.clear();
            for r in 0..self.lay.mineq {
                let (v, br) = (self.ineq.row_value(a, r, &self.x), b[meq + r]);
                if v <= br + tol(br) || self.general.contains(&r) {
                    continue;
                }
                if signs.contains(&r) {
                    if !self.slack_free[r - signs.start] {
                        return false;
                    }
                    self.slack_free[r - signs.start] = false;
                    changed = true;
                } else if self.bound_row[r].is_none() {
                    let (mut norm, mut stage) = (0.0, None);
                    for &(c, p) in self.ineq.row(r) {
                        if c < body && a.nzval[p] != 0.0 {
                            norm += a.nzval[p] * a.nzval[p];
                            stage = Some(c / crate::qp::STAGE);
                        }
                    }
                    let Some(stage) = stage else {
                        return false;
                    };
                    let excess = (v - br) / norm.sqrt();
                    match self.candidates.iter_mut().find(|(k, _, _)| *k == stage) {
                        Some(best) if best.2 < excess => *best = (stage, r, excess),
                        Some(_) => {}
                        None => self.candidates.push((stage, r, excess)),
                    }
                }
            }
            if !self.candidates.is_empty() {
                general_rounds += 1;
                if self.general.len() + self.candidates.len() > MAX_GENERAL_ROWS
                    || general_rounds > MAX_GENERAL_ROUNDS
                {
                    return false;
                }
                self.general
                    .extend(self.candidates.iter().map(|(_, r, _)| *r));
                continue;
            }
            for r in 0..self.lay.mineq {
                let (v, br) = (self.ineq.row_value(a, r, &self.x), b[meq + r]);
                if v <= br + tol(br) || self.general.contains(&r) || signs.contains(&r) {
                    continue;
                }
                match self.bound_row[r] {
                    Some((c, sign)) if self.fixed[c].is_none() => {
                        self.fixed[c] = Some((r, sign));
                        self.factored_below = self.factored_below.max(c / NU + 1);
                        changed = true;
                    }
                    _ => return false,
                }
            }
            if changed {
                continue;
            }

            // Dual feasibility: a fixed input or a general row whose multiplier is negative
            // leaves the working set, and a slack at zero whose sign row's multiplier is
            // negative (its linear weight does not cover the rows' multipliers) is freed; the
            // multipliers are written to `wy` (zero elsewhere).
            self.wy.iter_mut().for_each(|v| *v = 0.0);
            for k in 0..n {
                let uk = InputVec::from_column_slice(&self.w[NU * k..NU * (k + 1)]);
                let mut grad = self.m[k] * uk + self.g_vec[k];
                if k > 0 {
                    grad += self.g_mat[k] * self.xs[k];
                }
                for j in 0..NU {
                    let c = NU * k + j;
                    let Some((r, sign)) = self.fixed[c] else {
                        continue;
                    };
                    let mu = -grad[j] / sign;
                    self.wy[r] = mu;
                    if mu < -1e-9 * (1.0 + grad[j].abs()) {
                        self.fixed[c] = None;
                        self.factored_below = self.factored_below.max(k + 1);
                        changed = true;
                    }
                }
            }
            // The sign rows: by stationarity in a slack at zero, its linear weight plus the
            // general rows' share.
            self.wy[signs.clone()].copy_from_slice(&q[body..body + signs.len()]);
            for (&r, &mu) in self.general.iter().zip(&self.general_mu) {
                self.wy[r] = mu;
                for &(c, p) in self.ineq.row(r) {
                    if c >= body {
                        self.wy[signs.start + c - body] += a.nzval[p] * mu;
                    }
                }
            }
            for i in 0..signs.len() {
                let y = &mut self.wy[signs.start + i];
                if self.slack_free[i] {
                    *y = 0.0;
                } else if *y < -tol(q[body + i]) {
                    self.slack_free[i] = true;
                    changed = true;
                }
            }
            let before = self.general.len();
            let mut i = 0;
            self.general.retain(|_| {
                i += 1;
                self.general_mu[i - 1] >= -1e-9
            });
            if changed || self.general.len() < before {
                continue;
            }
            return true;
        }
        false
    }

    /// The vector part and the forward pass on the current factor part, with the general rows
    /// of the working set held as equalities `C z + E s = d` (the free slacks `s`; the others
    /// at zero): each row's response (the solution for its entries as the linear term, with
    /// zero defects and fixed inputs at zero) gives a column of `S = −C H⁻¹ Cᵀ`; the free
    /// slacks, with `s = −D⁻¹(q_s + Eᵀμ)` by stationarity (`D` their Hessian diagonal), add
    /// `−E D⁻¹ Eᵀ`, and the rows' multipliers solve `(E D⁻¹ Eᵀ − S) μ = C z₀ − d − E D⁻¹ q_s` for
    /// the solution `z₀` without the rows; the last pass is on `q + Cᵀμ`. A row dependent on
    /// the rows before it leaves the working set. False if a value is not finite or a free
    /// slack has no curvature.
    fn pass(
        &mut self,
        q: &[f64],
        a: &CscMatrix<f64>,
        b: &[f64],
        ja: &[StateJacobian],
        jb: &[InputJacobian],
    ) -> bool {
        let m = self.general.len();
        let (meq, body) = (self.lay.meq, crate::qp::STAGE * self.lay.n);
        self.slack.iter_mut().for_each(|v| *v = 0.0);
        if m == 0 {
            self.general_mu.clear();
            if !self.vector_pass(q, Some(b), ja, jb) {
                return false;
            }
            self.forward(Some(b), ja, jb);
            return self.free_slacks(q);
        }
        let mut q_mod = std::mem::take(&mut self.q_mod);
        let mut schur = nalgebra::DMatrix::<f64>::zeros(m, m);
        let mut ok = true;
        for i in 0..m {
            q_mod.iter_mut().for_each(|v| *v = 0.0);
            for &(c, p) in self.ineq.row(self.general[i]) {
                if c < body {
                    q_mod[c] = a.nzval[p];
                }
            }
            ok = ok && self.vector_pass(&q_mod, None, ja, jb);
            if !ok {
                break;
            }
            self.forward(None, ja, jb);
            for j in 0..m {
                schur[(j, i)] = -self.ineq.row_value(a, self.general[j], &self.x);
            }
        }
        ok = ok && self.vector_pass(q, Some(b), ja, jb);
        if !ok {
            self.q_mod = q_mod;
            return false;
        }
        self.forward(Some(b), ja, jb);
        let mut rhs = nalgebra::DVector::from_fn(m, |j, _| {
            let r = self.general[j];
            self.ineq.row_value(a, r, &self.x) - b[meq + r]
        });
        // The free slacks' part (E's entries are the rows' slack entries).
        for (i, &ri) in self.general.iter().enumerate() {
            for &(ci, pi) in self.ineq.row(ri) {
                if ci < body || !self.slack_free[ci - body] {
                    continue;
                }
                let d = self.blocks.hslack[ci - body];
                if d.is_nan() || d <= 0.0 {
                    self.q_mod = q_mod;
                    return false;
                }
                rhs[i] -= a.nzval[pi] * q[ci] / d;
                for (j, &rj) in self.general.iter().enumerate() {
                    for &(cj, pj) in self.ineq.row(rj) {
                        if cj == ci {
                            schur[(j, i)] += a.nzval[pj] * a.nzval[pi] / d;
                        }
                    }
                }
            }
        }
        // (Symmetric in exact arithmetic; kept so in floating point.)
        let schur = 0.5 * (&schur + schur.transpose());
        let Some((mut mu, keep)) = solve_skipping_dependent(&schur, &rhs) else {
            self.q_mod = q_mod;
            return false;
        };
        // The last pass on `q + Cᵀμ`; then once more after one step of iterative refinement
        // (the rows' residual through the recursion is `rhs − (E D⁻¹ Eᵀ − S) μ`): rows at
        // neighbouring stages make the Schur system ill-conditioned.
        for refine in 0..2 {
            q_mod.copy_from_slice(q);
            self.slack.iter_mut().for_each(|v| *v = 0.0);
            for (i, &r) in self.general.iter().enumerate() {
                for &(c, p) in self.ineq.row(r) {
                    if c < body {
                        q_mod[c] += a.nzval[p] * mu[i];
                    } else if self.slack_free[c - body] {
                        // s = −(q_s + Eᵀμ)/D, accumulated as Eᵀμ first.
                        self.slack[c - body] += a.nzval[p] * mu[i];
                    }
                }
            }
            if !self.vector_pass(&q_mod, Some(b), ja, jb) {
                self.q_mod = q_mod;
                return false;
            }
            self.forward(Some(b), ja, jb);
            if !self.free_slacks(q) {
                self.q_mod = q_mod;
                return false;
            }
            if refine == 1 {
                break;
            }
            let res = nalgebra::DVector::from_fn(m, |j, _| {
                let r = self.general[j];
                if keep[j] {
                    self.ineq.row_value(a, r, &self.x) - b[meq + r]
                } else {
                    0.0
                }
            });
            match solve_skipping_dependent(&schur, &res) {
                Some((step, _)) => mu += step,
                None => break,
            }
        }
        self.q_mod = q_mod;
        // Rows implied by the others leave the working set (their multipliers are zero).
        self.general_mu.clear();
        let mut i = 0;
        self.general.retain(|_| {
            i += 1;
            keep[i - 1]
        });
        self.general_mu
            .extend(mu.iter().zip(&keep).filter(|(_, k)| **k).map(|(v, _)| *v));
        true
    }

    /// The free slacks by stationarity, `s = −(q_s + Eᵀμ)/D` (`self.slack` holds `Eᵀμ`), into
    /// `x` and `w`; false if a free slack has no curvature.
    fn free_slacks(&mut self, q: &[f64]) -> bool {
        let (nuw, body) = (NU * self.lay.n, crate::qp::STAGE * self.lay.n);
        for (i, s) in self.slack.iter_mut().enumerate() {
            if self.slack_free[i] {
                let d = self.blocks.hslack[i];
                if d.is_nan() || d <= 0.0 {
                    return false;
                }
                *s = -(*s + q[body + i]) / d;
                self.x[body + i] = *s;
                self.w[nuw + i] = *s;
            }
        }
        true
    }

    /// The working set's inputs of stage k and their bound values (zero without `b`).
    fn fixed_inputs(&self, k: usize, b: Option<&[f64]>) -> ([bool; NU], InputVec) {
        let mut is_fixed = [false; NU];
        let mut ufix = InputVec::zeros();
        for j in 0..NU {
            if let Some((r, sign)) = self.fixed[NU * k + j] {
                is_fixed[j] = true;
                ufix[j] = b.map_or(0.0, |b| b[self.lay.meq + r] / sign);
            }
        }
        (is_fixed, ufix)
    }

    /// The factor part of the backward recursion for the stale stages `0..factored_below`
    /// (those above keep theirs: `P_{k+1}` of the first stale stage is current); false if a
    /// factorisation fails or a value is not finite.
    fn factor(&mut self, ja: &[StateJacobian], jb: &[InputJacobian]) -> bool {
        let n = self.lay.n;
        let top = std::mem::replace(&mut self.factored_below, 0).min(n);
        if top == n {
            self.pmat[n] = self.blocks.hq[n];
        }
        for k in (0..top).rev() {
            let bl = &self.blocks;
            let (p_here, p_next) = self.pmat.split_at_mut(k + 1);
            let pn = &p_next[0];
            let bk = &jb[k];
            let pb = pn * bk;
            let m = bl.hr[k] + bk.tr_mul(&pb);
            // Gᵀ = A_kᵀ P B + S_kᵀ (no state at stage 0).
            let gm = if k > 0 {
                bl.hs[k] + step_jacobian_tr_mul(&ja[k], &pb).transpose()
            } else {
                StageS::zeros()
            };
            // The working set's rows and columns become the identity.
            let (mut mm, mut gp) = (m, gm);
            for j in 0..NU {
                if self.fixed[NU * k + j].is_some() {
                    mm.row_mut(j).fill(0.0);
                    mm.column_mut(j).fill(0.0);
                    mm[(j, j)] = 1.0;
                    gp.row_mut(j).fill(0.0);
                }
            }
            let Some(chol) = mm.cholesky() else {
                self.factored_below = n;
                return false;
            };
            self.m[k] = m;
            self.g_mat[k] = gm;
            if k > 0 {
                // −G'ᵀM'⁻¹G' = −WᵀW with W = L⁻¹G', and K = −L⁻ᵀW.
                let l = chol.l();
                let solved = l
                    .solve_lower_triangular(&gp)
                    .and_then(|wl| Some((l.tr_solve_lower_triangular(&wl)?, wl)));
                let Some((gain, wl)) = solved else {
                    self.factored_below = n;
                    return false;
                };
                self.gain[k] = -gain;
                let pk = &mut p_here[k];
                sandwich(&ja[k], pn, pk);
                *pk += &bl.hq[k];
                pk.gemm_tr(-1.0, &wl, &wl, 1.0);
                // (Symmetric in exact arithmetic; kept so in floating point.)
                for i in 0..NX {
                    for j in 0..i {
                        let v = 0.5 * (pk[(i, j)] + pk[(j, i)]);
                        pk[(i, j)] = v;
                        pk[(j, i)] = v;
                    }
                }
                if !pk.iter().all(|v| v.is_finite()) {
                    self.factored_below = n;
                    return false;
                }
            } else {
                self.gain[k] = Gain::zeros();
            }
            self.chol[k] = Some(chol);
        }
        true
    }

    /// The vector part of the backward recursion (every stage, on the current factor part);
    /// without `b`, the defects and the fixed inputs are zero. False if a value is not finite.
    fn vector_pass(
        &mut self,
        q: &[f64],
        b: Option<&[f64]>,
        ja: &[StateJacobian],
        jb: &[InputJacobian],
    ) -> bool {
        let lay = &self.lay;
        let n = lay.n;
        self.pvec[n] = State::from_column_slice(&q[lay.x(n)..lay.x(n) + NX]);
        for k in (0..n).rev() {
            let lay = &self.lay;
            let h = match b {
                Some(b) => self.pmat[k + 1] * State::from_column_slice(&b[k * NX..(k + 1) * NX]),
                None => State::zeros(),
            } + self.pvec[k + 1];
            let g = InputVec::from_column_slice(&q[lay.u(k)..lay.u(k) + NU]) + jb[k].tr_mul(&h);
            let (is_fixed, ufix) = self.fixed_inputs(k, b);
            let mut gv = g;
            if is_fixed.iter().any(|f| *f) {
                let m = &self.m[k];
                for j in 0..NU {
                    if is_fixed[j] {
                        gv[j] = -ufix[j];
                    } else {
                        gv[j] += (0..NU)
                            .filter(|&i| is_fixed[i])
                            .map(|i| m[(j, i)] * ufix[i])
                            .sum::<f64>();
                    }
                }
            }
            let Some(chol) = &self.chol[k] else {
                return false;
            };
            let kff = -chol.solve(&gv);
            self.g_vec[k] = g;
            self.kff[k] = kff;
            if k > 0 {
                let pk = State::from_column_slice(&q[lay.x(k)..lay.x(k) + NX])
                    + step_jacobian_tr_mul(&ja[k], &h)
                    + self.g_mat[k].tr_mul(&kff);
                if !pk.iter().all(|v| v.is_finite()) {
                    return false;
                }
                self.pvec[k] = pk;
            }
        }
        true
    }

    /// The forward pass: inputs and states into `w`, `xs` and the sparse `x` (slacks zero);
    /// without `b`, the defects are zero.
    fn forward(&mut self, b: Option<&[f64]>, ja: &[StateJacobian], jb: &[InputJacobian]) {
        let lay = &self.lay;
        let n = lay.n;
        self.xs[0] = State::zeros();
        for k in 0..n {
            let xk = self.xs[k];
            let u = if k == 0 {
                self.kff[0]
            } else {
                self.gain[k] * xk + self.kff[k]
            };
            let c = b.map_or_else(State::zeros, |b| {
                State::from_column_slice(&b[k * NX..(k + 1) * NX])
            });
            let next = if k == 0 {
                jb[0] * u + c
            } else {
                step_jacobian_mul(&ja[k], &xk) + jb[k] * u + c
            };
            self.xs[k + 1] = next;
            self.w[NU * k..NU * (k + 1)].copy_from_slice(u.as_slice());
            self.x[lay.u(k)..lay.u(k) + NU].copy_from_slice(u.as_slice());
            self.x[lay.x(k + 1)..lay.x(k + 1) + NX].copy_from_slice(next.as_slice());
        }
        self.w[NU * n..].iter_mut().for_each(|v| *v = 0.0);
        let body = crate::qp::STAGE * n;
        self.x[body..].iter_mut().for_each(|v| *v = 0.0);
    }
}

/// `s μ = rhs` for a symmetric positive semidefinite `s` by a Cholesky factorisation that skips
/// each row dependent on the rows before it (its pivot below [`DEPENDENT_PIVOT`] of its
/// diagonal): such a row gets `μ = 0` and `false` in the returned mask. `None` if a value is not
/// finite.
fn solve_skipping_dependent(
    s: &nalgebra::DMatrix<f64>,
    rhs: &nalgebra::DVector<f64>,
) -> Option<(nalgebra::DVector<f64>, Vec<bool>)> {
    let m = s.nrows();
    let mut l = nalgebra::DMatrix::<f64>::zeros(m, m);
    let mut keep = vec![false; m];
    for j in 0..m {
        let d = s[(j, j)]
            - (0..j)
                .filter(|&k| keep[k])
                .map(|k| l[(j, k)].powi(2))
                .sum::<f64>();
        if !(s[(j, j)] > 0.0 && d > DEPENDENT_PIVOT * s[(j, j)]) {
            continue;
        }
        let ljj = d.sqrt();
        l[(j, j)] = ljj;
        keep[j] = true;
        for i in j + 1..m {
            let v = s[(i, j)]
                - (0..j)
                    .filter(|&k| keep[k])
                    .map(|k| l[(i, k)] * l[(j, k)])
                    .sum::<f64>();
            l[(i, j)] = v / ljj;
        }
    }
    let mut y = nalgebra::DVector::<f64>::zeros(m);
    for j in (0..m).filter(|&j| keep[j]) {
        let v = rhs[j]
            - (0..j)
                .filter(|&k| keep[k])
                .map(|k| l[(j, k)] * y[k])
                .sum::<f64>();
        y[j] = v / l[(j, j)];
    }
    let mut mu = nalgebra::DVector::<f64>::zeros(m);
    for j in (0..m).rev().filter(|&j| keep[j]) {
        let v = y[j]
            - (j + 1..m)
                .filter(|&k| keep[k])
                .map(|k| l[(k, j)] * mu[k])
                .sum::<f64>();
        mu[j] = v / l[(j, j)];
    }
    mu.iter().all(|v| v.is_finite()).then_some((mu, keep))
}

/// Whether inequality row `r` has a non-zero entry on an input or a state (the plan's columns,
/// below `body`).
fn acts_on_the_plan(ineq: &IneqEntries, a: &CscMatrix<f64>, r: usize, body: usize) -> bool {
    ineq.row(r)
        .iter()
        .any(|&(c, p)| c < body && a.nzval[p] != 0.0)
}

/// `out = aᵀ p a` for a step Jacobian `a` (the structure of [`has_step_jacobian_structure`]:
/// its known blocks are not read) and a symmetric `p`, by 3 × 3 blocks: with the column blocks
/// `a₀ = [I; 0; 0; 0]`, `a₁ = [B₀₁; I; B₂₁; 0]`, `a₂ = [D; 0; I; 0]` (`D` diagonal),
/// `a₃ = [B₀₃; B₁₃; B₂₃; B₃₃]`, first `p aⱼ`, then `aᵢᵀ (p aⱼ)` for `i ≤ j`, mirrored.
fn sandwich(a: &StateJacobian, p: &StageQ, out: &mut StageQ) {
    use nalgebra::{Matrix3, SMatrix};
    type Col3 = SMatrix<f64, NX, 3>;
    let blk = |i: usize, j: usize| a.fixed_view::<3, 3>(3 * i, 3 * j).into_owned();
    let pc = |j: usize| p.fixed_columns::<3>(3 * j).into_owned();
    let d = Matrix3::from_diagonal(&nalgebra::Vector3::new(a[(0, 6)], a[(1, 7)], a[(2, 8)]));
    let (b01, b21) = (blk(0, 1), blk(2, 1));
    let (b03, b13, b23, b33) = (blk(0, 3), blk(1, 3), blk(2, 3), blk(3, 3));
    let (p0, p1, p2, p3) = (pc(0), pc(1), pc(2), pc(3));
    // p aⱼ, j = 0..3.
    let pa: [Col3; 4] = [
        p0,
        p0 * b01 + p1 + p2 * b21,
        p0 * d + p2,
        p0 * b03 + p1 * b13 + p2 * b23 + p3 * b33,
    ];
    // aᵢᵀ m for a 12 × 3 block column m.
    let at = |i: usize, m: &Col3| -> Matrix3<f64> {
        let r = |k: usize| m.fixed_rows::<3>(3 * k).into_owned();
        match i {
            0 => r(0),
            1 => b01.tr_mul(&r(0)) + r(1) + b21.tr_mul(&r(2)),
            2 => d * r(0) + r(2),
            _ => b03.tr_mul(&r(0)) + b13.tr_mul(&r(1)) + b23.tr_mul(&r(2)) + b33.tr_mul(&r(3)),
        }
    };
    for (j, paj) in pa.iter().enumerate() {
        for i in 0..=j {
            let blk_ij = at(i, paj);
            out.fixed_view_mut::<3, 3>(3 * i, 3 * j).copy_from(&blk_ij);
            if i != j {
                out.fixed_view_mut::<3, 3>(3 * j, 3 * i)
                    .copy_from(&blk_ij.transpose());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadnmpc_plant::{step_jacobians, Input, Integrator, QuadParams, Wrench};

    #[test]
    fn a_dependent_row_is_skipped_and_the_rest_solved() {
        use nalgebra::{DMatrix, DVector};
        // Row 1 is row 0 again; rows 0 and 2 are independent.
        let c = DMatrix::from_row_slice(3, 2, &[1.0, 2.0, 1.0, 2.0, 0.5, -1.0]);
        let s = &c * c.transpose();
        let rhs = DVector::from_column_slice(&[3.0, 3.0, -1.0]);
        let (mu, keep) = solve_skipping_dependent(&s, &rhs).unwrap();
        assert_eq!(keep, vec![true, false, true]);
        assert_eq!(mu[1], 0.0);
        let kept = DMatrix::from_row_slice(2, 2, &[s[(0, 0)], s[(0, 2)], s[(2, 0)], s[(2, 2)]]);
        let direct = kept
            .lu()
            .solve(&DVector::from_column_slice(&[3.0, -1.0]))
            .unwrap();
        approx::assert_relative_eq!(mu[0], direct[0], epsilon = 1e-12);
        approx::assert_relative_eq!(mu[2], direct[1], epsilon = 1e-12);
        // Nothing to keep: a zero matrix.
        let (mu, keep) =
            solve_skipping_dependent(&DMatrix::zeros(2, 2), &rhs.rows(0, 2).into()).unwrap();
        assert_eq!((keep, mu.amax()), (vec![false, false], 0.0));
    }

    #[test]
    fn the_sandwich_is_the_dense_product() {
        let x = State::from_fn(|i, _| 0.1 * i as f64 - 0.4);
        let u = Input::new(3.0, 6.0, 4.0, 5.5);
        let (_, a, _) = step_jacobians(
            Integrator::Rk4,
            &QuadParams::default(),
            &x,
            &u,
            &Wrench::ZERO,
            0.1,
        );
        let m = StageQ::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
        let p = m * m.transpose();
        let mut out = StageQ::zeros();
        sandwich(&a, &p, &mut out);
        approx::assert_relative_eq!(out, a.transpose() * p * a, epsilon = 1e-9);
    }
}
