//! Condensing: the multiple-shooting QP of [`crate::qp`] with the states eliminated.
//!
//! The sparse QP has the variables `z = [U₀, X₁, U₁, …, X_N, slacks]` and the defect rows
//! `X_{k+1} = A_k X_k + B_k U_k + c_k` (`X_0` fixed, so `X_1 = B_0 U_0 + c_0`). Substituting
//! `X_k = Σ_{j<k} Γ_{k,j} U_j + x̄_k` (`Γ_{k+1,j} = A_k Γ_{k,j}`, `Γ_{k+1,k} = B_k`,
//! `x̄_{k+1} = A_k x̄_k + c_k`) leaves a QP in `w = [U₀ … U_{N−1}, slacks]` with a dense
//! `4N × 4N` Hessian, no equality rows, and the same inequality rows (those on states become
//! dense rows on the earlier inputs). Its main use is the shortcut
//! ([`crate::QpSettings::unconstrained_shortcut`]): dense Cholesky solves of the `4N × 4N`
//! Hessian with a working set of input bounds held as equalities, until a point satisfies every
//! row with non-negative multipliers — then it is the QP's exact optimum and Clarabel is not
//! called (see [`CondensedQp::solve`]). Clarabel can also be given the condensed QP itself ([`crate::QpSettings::condensing`]); its
//! KKT system is a third the size of the sparse one (216 instead of 660 rows on the paper preset)
//! but dense, and measured no faster (`rust/nmpc/ABLATION.md`).
//!
//! The condensed Hessian is built in `O(N²)` block operations: with the backward recursion
//! `P_l = Q_l + A_lᵀ P_{l+1} A_l` (`P_N = Q_N`), `H_{ij} = (B_iᵀ P_{i+1} A_i + S_i) Γ_{i,j}` for
//! `i > j` and `H_{jj} = R_j + B_jᵀ P_{j+1} B_j` (`[Q_k S_kᵀ; S_k R_k]` the QP Hessian's stage
//! block on `[X_k, U_k]`). After the solve
//! the states follow by forward simulation of the linear model and the defect multipliers by the
//! backward recursion of the stationarity condition in `X_k`,
//! `λ_{k−1} = A_kᵀ λ_k − (Q_k X_k + S_kᵀ U_k + q_{X_k} + (A_ineqᵀ μ)_{X_k})`,
//! so the caller receives the full primal–dual solution of the sparse QP, as from
//! [`QpBackend`] on the uncondensed problem.

use clarabel::algebra::CscMatrix;
use quadnmpc_plant::{
    has_step_jacobian_structure, step_jacobian_mul, step_jacobian_tr_mul, InputJacobian, State,
    StateJacobian, NU, NX,
};

use crate::qp::{HessianValues, Layout, PatternMatrix, QpBackend, QpOutcome, QpStatus, STAGE};
use crate::settings::QpSettings;
use crate::stages::{
    bound_rows, classify, expand, IneqEntries, InputVec, StageBlocks, StageQ, StageR, Var,
};

mod shortcut;

/// Index of `Γ_{k,j}` (k = 1..N, j < k) in the packed lower-triangular block list.
#[inline]
fn tri(k: usize, j: usize) -> usize {
    (k - 1) * k / 2 + j
}

/// Sentinel of [`CondensedQp::a_lookup`]: the condensed row has no entry in this column.
const NONE: u32 = u32::MAX;

/// What [`CondensedQp::solve`] does when the shortcut does not settle the QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum OnShortcutMiss {
    /// Solve the condensed QP by Clarabel ([`crate::QpSettings::condensing`]).
    Clarabel,
    /// Return `None` (the caller solves the sparse QP).
    GiveUp,
}

/// The condensed QP and its own Clarabel solver.
pub(crate) struct CondensedQp {
    lay: Layout,
    /// Input columns of `w` (4N).
    nuw: usize,
    /// Stage blocks of the sparse QP Hessian.
    blocks: StageBlocks,
    gamma: Vec<InputJacobian>,
    xbar: Vec<State>,
    /// `P_l` of the Hessian recursion (l = 1..N).
    pmat: Vec<StageQ>,
    v: Vec<State>,
    /// Condensed Hessian (dense upper triangle of the input block, then the slack diagonal), for
    /// Clarabel: filled from `hdense` only before a Clarabel solve.
    p: PatternMatrix,
    q: Vec<f64>,
    /// Condensed inequality rows and right-hand side.
    a: PatternMatrix,
    b: Vec<f64>,
    /// `a_lookup[r·nw + c]`: triplet of `a` at (inequality row r, column c of `w`).
    a_lookup: Vec<u32>,
    /// Per inequality row: `Some((column, ±1))` if it is a bound row `±w_col ≤ b`.
    bound_row: Vec<Option<(usize, f64)>>,
    /// The sparse QP's inequality entries (for [`expand`]).
    ineq: IneqEntries,
    /// Active-set work: the bound row (and its sign) each input column is fixed by, and the
    /// free columns.
    fixed: Vec<Option<(usize, f64)>>,
    fixed_cols: Vec<usize>,
    free: Vec<usize>,
    nw: usize,
    backend: QpBackend,
    /// Try [`Self::shortcut_optimum`] before Clarabel.
    pub shortcut: bool,
    /// The input block of the condensed Hessian, both triangles.
    hdense: nalgebra::DMatrix<f64>,
    /// The Cholesky factor of the free block the last settled shortcut ended with, and its free
    /// columns (`factor_cols`): reused by the next shortcut on the same Hessian
    /// ([`Self::solve_same_hessian`]) if it starts from the same working set. Cleared whenever
    /// the Hessian is rebuilt.
    factor: Option<nalgebra::Cholesky<f64, nalgebra::Dyn>>,
    factor_cols: Vec<usize>,
    /// The Hessian, `Γ` and the condensed inequality coefficients are those of a completed
    /// [`Self::solve`] (what [`Self::solve_same_hessian`] needs).
    built: bool,
    /// Work vector over the input columns.
    grad: Vec<f64>,
    /// Condensed primal and dual solution.
    w: Vec<f64>,
    wy: Vec<f64>,
    /// Full primal–dual solution of the sparse QP (valid after a successful solve).
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    work: Vec<f64>,
}

impl CondensedQp {
    /// Set up for the sparse QP with layout `lay` and inequality pattern `a_sparse` (rows
    /// `lay.meq..` are condensed; the defect rows are rebuilt from the Jacobians at each solve).
    pub fn new(qp: &QpSettings, lay: &Layout, a_sparse: &CscMatrix<f64>) -> Self {
        let n = lay.n;
        let nuw = NU * n;
        let nw = nuw + lay.ns * n;
        let (meq, mineq) = (lay.meq, lay.mineq);

        // Pattern of the condensed inequality rows: a state entry of stage k fills the columns
        // of U_0 … U_{k−1}.
        let mut used = vec![false; mineq * nw];
        for c in 0..a_sparse.n {
            for p in a_sparse.colptr[c]..a_sparse.colptr[c + 1] {
                let r = a_sparse.rowval[p];
                if r < meq {
                    continue;
                }
                let row = &mut used[(r - meq) * nw..(r - meq + 1) * nw];
                match classify(lay, c) {
                    Var::U(k, j) => row[NU * k + j] = true,
                    Var::S(s) => row[nuw + s] = true,
                    Var::X(k, _) => row[..NU * k].iter_mut().for_each(|u| *u = true),
                }
            }
        }
        let (mut rows, mut cols) = (Vec::new(), Vec::new());
        let mut a_lookup = vec![NONE; mineq * nw];
        for (idx, _) in used.iter().enumerate().filter(|(_, u)| **u) {
            a_lookup[idx] = rows.len() as u32;
            rows.push(idx / nw);
            cols.push(idx % nw);
        }
        let vals = vec![0.0; rows.len()];
        let a = PatternMatrix::new(mineq, nw, &rows, &cols, &vals);

        let bound_row = bound_rows(lay, a_sparse);
        let ineq = IneqEntries::new(lay, a_sparse);

        // Hessian pattern: dense upper triangle of the inputs, diagonal of the slacks; triplet
        // (r, c) of the input block is at c(c+1)/2 + r, the order PatternMatrix sorts into.
        let (mut prow, mut pcol) = (Vec::new(), Vec::new());
        for c in 0..nuw {
            for r in 0..=c {
                prow.push(r);
                pcol.push(c);
            }
        }
        for s in nuw..nw {
            prow.push(s);
            pcol.push(s);
        }
        let pval = vec![1.0; prow.len()];
        let p = PatternMatrix::new(nw, nw, &prow, &pcol, &pval);

        Self {
            lay: lay.clone(),
            nuw,
            blocks: StageBlocks::new(lay),
            gamma: vec![InputJacobian::zeros(); n * (n + 1) / 2],
            xbar: vec![State::zeros(); n + 1],
            pmat: vec![StageQ::zeros(); n + 1],
            v: vec![State::zeros(); n + 2],
            p,
            q: vec![0.0; nw],
            a,
            b: vec![0.0; mineq],
            a_lookup,
            bound_row,
            ineq,
            fixed: vec![None; nuw],
            fixed_cols: Vec::with_capacity(nuw),
            free: Vec::with_capacity(nuw),
            nw,
            backend: QpBackend::new(qp, 0, mineq, nw),
            shortcut: qp.unconstrained_shortcut,
            hdense: nalgebra::DMatrix::zeros(nuw, nuw),
            factor: None,
            factor_cols: Vec::with_capacity(nuw),
            built: false,
            grad: vec![0.0; nuw],
            w: vec![0.0; nw],
            wy: vec![0.0; mineq],
            x: vec![0.0; lay.nz],
            y: vec![0.0; lay.m()],
            work: vec![0.0; lay.nz],
        }
    }

    /// Solve the sparse QP `min ½zᵀPz + qᵀz s.t. Az + s = b` (as assembled by [`crate::Nmpc`],
    /// defect rows `X_{k+1} − ja[k] X_k − jb[k] U_k = b[12k..]`) by condensing: first by the
    /// shortcut (if enabled), then — with [`OnShortcutMiss::Clarabel`] — by Clarabel on the
    /// condensed QP. Returns `None` if the shortcut did not apply and `miss` is
    /// [`OnShortcutMiss::GiveUp`]; on success the
    /// full solution is in `self.x`, `self.y`.
    #[allow(clippy::too_many_arguments)]
    pub fn solve(
        &mut self,
        p: &CscMatrix<f64>,
        q: &[f64],
        a: &CscMatrix<f64>,
        b: &[f64],
        ja: &[StateJacobian],
        jb: &[InputJacobian],
        miss: OnShortcutMiss,
    ) -> Option<QpOutcome> {
        // (A non-finite Jacobian fails the QP whatever the products do.)
        debug_assert!(ja
            .iter()
            .all(|a| has_step_jacobian_structure(a) || a.iter().any(|v| !v.is_finite())));
        self.build(p, a, ja, jb);
        self.linear_terms(q, a, b, ja);
        if self.shortcut && self.shortcut_optimum() {
            self.expand(q, a, b, ja, jb);
            return Some(QpOutcome {
                status: QpStatus::Shortcut,
                iterations: 0,
            });
        }
        if miss == OnShortcutMiss::GiveUp {
            return None;
        }
        self.hessian_triplets();
        let out = self.backend.solve(
            &self.p.csc,
            &self.q,
            &self.a.csc,
            &self.b,
            HessianValues::Changed,
        );
        if out.ok() {
            self.w.copy_from_slice(&self.backend.x);
            self.wy.copy_from_slice(&self.backend.y);
            self.expand(q, a, b, ja, jb);
        }
        Some(out)
    }

    /// [`Self::solve`] by the shortcut alone, for a QP that differs from the last one solved
    /// only in `q` and `b`: the same `P`, the same Jacobians `ja`, `jb` and the same inequality
    /// coefficients (the caller guarantees it). The condensed Hessian, `Γ` and the inequality
    /// rows are kept, and so is the last shortcut's Cholesky factor when the working set it
    /// starts from is the one that factor was left with. `None` if nothing was built yet or the
    /// shortcut does not settle (the caller then solves a full QP).
    pub fn solve_same_hessian(
        &mut self,
        q: &[f64],
        a: &CscMatrix<f64>,
        b: &[f64],
        ja: &[StateJacobian],
        jb: &[InputJacobian],
    ) -> Option<QpOutcome> {
        if !(self.built && self.shortcut) {
            return None;
        }
        self.linear_terms(q, a, b, ja);
        if !self.shortcut_optimum() {
            return None;
        }
        self.expand(q, a, b, ja, jb);
        Some(QpOutcome {
            status: QpStatus::Shortcut,
            iterations: 0,
        })
    }

    /// The parts of the condensed QP that depend on `P` and the Jacobians only: the stage
    /// blocks, `Γ`, the Hessian (the dense copy) and the inequality coefficients.
    fn build(
        &mut self,
        p: &CscMatrix<f64>,
        a: &CscMatrix<f64>,
        ja: &[StateJacobian],
        jb: &[InputJacobian],
    ) {
        let n = self.lay.n;
        let meq = self.lay.meq;
        self.factor = None;
        self.blocks.extract(&self.lay, p);

        // Sensitivities Γ_{k,j}.
        for k in 0..n {
            for j in 0..k {
                self.gamma[tri(k + 1, j)] = step_jacobian_mul(&ja[k], &self.gamma[tri(k, j)]);
            }
            self.gamma[tri(k + 1, k)] = jb[k];
        }

        // Hessian. With P_l = Q_l + A_lᵀ P_{l+1} A_l (P_N = Q_N), Λ_{l,j} = P_l Γ_{l,j}, so
        // H_ij = K_i Γ_{i,j} (i > j) with K_i = B_iᵀ P_{i+1} A_i + S_i, H_jj = R_j + B_jᵀ P_{j+1} B_j.
        self.pmat[n] = self.blocks.hq[n];
        for l in (1..n).rev() {
            // A_lᵀ P A_l = A_lᵀ (A_lᵀ P)ᵀ (P symmetric).
            let ap = step_jacobian_tr_mul(&ja[l], &self.pmat[l + 1]);
            self.pmat[l] = self.blocks.hq[l] + step_jacobian_tr_mul(&ja[l], &ap.transpose());
        }
        // Block (i, j), i ≥ j, into both triangles of the dense copy the shortcut factors (the
        // triplets for Clarabel follow from it only when Clarabel is called, `hessian_triplets`).
        let nuw = self.nuw;
        let put = |dense: &mut [f64], i: usize, j: usize, h: &StageR| {
            for a_ in 0..NU {
                let col = NU * i + a_;
                let rmax = if i == j { a_ + 1 } else { NU };
                for b_ in 0..rmax {
                    let (row, v) = (NU * j + b_, h[(a_, b_)]);
                    dense[col * nuw + row] = v;
                    dense[row * nuw + col] = v;
                }
            }
        };
        let dense = self.hdense.as_mut_slice();
        for i in 0..n {
            let bp = jb[i].tr_mul(&self.pmat[i + 1]);
            let hii = self.blocks.hr[i] + bp * jb[i];
            put(dense, i, i, &hii);
            if i > 0 {
                let k = bp * ja[i] + self.blocks.hs[i];
                for j in 0..i {
                    let hij = k * self.gamma[tri(i, j)];
                    put(dense, i, j, &hij);
                }
            }
        }

        // Inequality coefficients.
        self.a.trip.iter_mut().for_each(|v| *v = 0.0);
        let nw = self.nw;
        let lay = &self.lay;
        for col in 0..a.n {
            for idx in a.colptr[col]..a.colptr[col + 1] {
                let r = a.rowval[idx];
                if r < meq {
                    continue;
                }
                let (rl, v) = (r - meq, a.nzval[idx]);
                let look = &self.a_lookup[rl * nw..(rl + 1) * nw];
                match classify(lay, col) {
                    Var::U(k, j) => self.a.trip[look[NU * k + j] as usize] += v,
                    Var::S(s) => self.a.trip[look[self.nuw + s] as usize] += v,
                    Var::X(k, i) => {
                        for j in 0..k {
                            let g = &self.gamma[tri(k, j)];
                            for b_ in 0..NU {
                                self.a.trip[look[NU * j + b_] as usize] += v * g[(i, b_)];
                            }
                        }
                    }
                }
            }
        }
        self.a.scatter();
        self.built = true;
    }

    /// The condensed Hessian for Clarabel, from the dense copy [`Self::build`] filled: its upper
    /// triangle (triplet `(r, c)` of the input block at `c(c+1)/2 + r`), then the slacks'
    /// diagonal.
    fn hessian_triplets(&mut self) {
        let nuw = self.nuw;
        let dense = self.hdense.as_slice();
        for c in 0..nuw {
            let t0 = c * (c + 1) / 2;
            self.p.trip[t0..=t0 + c].copy_from_slice(&dense[c * nuw..=c * nuw + c]);
        }
        for (s, &h) in self.blocks.hslack.iter().enumerate() {
            self.p.trip[nuw * (nuw + 1) / 2 + s] = h;
        }
        self.p.scatter();
    }

    /// The parts of the condensed QP that depend on `q` and `b`: the free trajectory `x̄`, the
    /// condensed linear term and the inequality right-hand side (after [`Self::build`] with the
    /// same Jacobians `ja`).
    fn linear_terms(&mut self, q: &[f64], a: &CscMatrix<f64>, b: &[f64], ja: &[StateJacobian]) {
        let n = self.lay.n;
        let meq = self.lay.meq;
        let c = |k: usize| State::from_column_slice(&b[k * NX..(k + 1) * NX]);
        // Free trajectory x̄_{k+1} = A_k x̄_k + c_k (x̄_0 = 0).
        self.xbar[0] = State::zeros();
        for (k, a) in ja.iter().enumerate().take(n) {
            self.xbar[k + 1] = if k == 0 {
                c(0)
            } else {
                a * self.xbar[k] + c(k)
            };
        }

        // Linear term: v_l = Q_l x̄_l + q_{X_l} + A_lᵀ v_{l+1}; g_i = q_{U_i} + S_i x̄_i + B_iᵀ v_{i+1}.
        let lay = &self.lay;
        let xq = |k: usize| State::from_column_slice(&q[lay.x(k)..lay.x(k) + NX]);
        self.v[n + 1] = State::zeros();
        for l in (1..=n).rev() {
            let mut v = self.blocks.hq[l] * self.xbar[l] + xq(l);
            if l < n {
                v += ja[l].tr_mul(&self.v[l + 1]);
            }
            self.v[l] = v;
        }
        for i in 0..n {
            let mut g = InputVec::from_column_slice(&q[lay.u(i)..lay.u(i) + NU])
                + self.gamma[tri(i + 1, i)].tr_mul(&self.v[i + 1]);
            if i > 0 {
                g += self.blocks.hs[i] * self.xbar[i];
            }
            self.q[NU * i..NU * (i + 1)].copy_from_slice(g.as_slice());
        }
        let body = STAGE * n;
        self.q[self.nuw..].copy_from_slice(&q[body..]);

        // Inequality right-hand side: the state entries' free trajectory moves to `b`.
        self.b.copy_from_slice(&b[meq..]);
        for col in 0..a.n {
            if let Var::X(k, i) = classify(lay, col) {
                for idx in a.colptr[col]..a.colptr[col + 1] {
                    let r = a.rowval[idx];
                    if r >= meq {
                        self.b[r - meq] -= a.nzval[idx] * self.xbar[k][i];
                    }
                }
            }
        }
    }

    /// Fill `x`, `y` (the sparse QP's solution) from the condensed solution.
    fn expand(
        &mut self,
        q: &[f64],
        a: &CscMatrix<f64>,
        b: &[f64],
        ja: &[StateJacobian],
        jb: &[InputJacobian],
    ) {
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
    }
}
