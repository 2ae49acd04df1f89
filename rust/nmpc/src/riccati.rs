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
            built: false,
            x: vec![0.0; lay.nz],
            y: vec![0.0; lay.m()],
            work: vec![0.0; lay.nz],
        }
    }

    /// Forget the working set and the stage blocks (see [`crate::condense::CondensedQp::reset`]).
    pub fn reset(&mut self) {
        self.fixed.iter_mut().for_each(|f| *f = None);
        self.built = false;
        self.factored_below = self.lay.n;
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
    /// settle (a row other than an input bound binds, a slack's weight is negative, the rounds
    /// run out, or a factorisation fails). On success the full solution is in `self.x`, `self.y`.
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
            self.fixed.iter_mut().for_each(|f| *f = None);
            self.factored_below = self.lay.n;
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
        for _round in 0..MAX_ACTIVE_SET_ROUNDS {
            if !(self.factor(ja, jb) && self.vector_pass(q, b, ja, jb)) {
                return false;
            }
            self.forward(b, ja, jb);
            if !self.x.iter().all(|v| v.is_finite()) {
                return false;
            }

            // Primal feasibility: every violated bound row joins the working set.
            let mut added = false;
            for r in 0..self.lay.mineq {
                let (v, br) = (self.ineq.row_value(a, r, &self.x), b[meq + r]);
                if v <= br + tol(br) {
                    continue;
                }
                match self.bound_row[r] {
                    Some((c, sign)) if self.fixed[c].is_none() => {
                        self.fixed[c] = Some((r, sign));
                        self.factored_below = self.factored_below.max(c / NU + 1);
                        added = true;
                    }
                    _ => return false,
                }
            }
            if added {
                continue;
            }

            // Dual feasibility: a fixed input whose multiplier is negative leaves the working
            // set; the multipliers are written to `wy` (zero elsewhere).
            self.wy.iter_mut().for_each(|v| *v = 0.0);
            let mut released = false;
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
                        released = true;
                    }
                }
            }
            if released {
                continue;
            }

            // Optimal: the slacks' sign rows carry the slacks' linear weights.
            let (row0, ns) = (self.lay.row_slack - meq, self.lay.ns * n);
            self.wy[row0..row0 + ns].copy_from_slice(&q[body..body + ns]);
            return true;
        }
        false
    }

    /// The working set's inputs of stage k and their bound values.
    fn fixed_inputs(&self, k: usize, b: &[f64]) -> ([bool; NU], InputVec) {
        let mut is_fixed = [false; NU];
        let mut ufix = InputVec::zeros();
        for j in 0..NU {
            if let Some((r, sign)) = self.fixed[NU * k + j] {
                is_fixed[j] = true;
                ufix[j] = b[self.lay.meq + r] / sign;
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
    /// false if a value is not finite.
    fn vector_pass(
        &mut self,
        q: &[f64],
        b: &[f64],
        ja: &[StateJacobian],
        jb: &[InputJacobian],
    ) -> bool {
        let lay = &self.lay;
        let n = lay.n;
        self.pvec[n] = State::from_column_slice(&q[lay.x(n)..lay.x(n) + NX]);
        for k in (0..n).rev() {
            let lay = &self.lay;
            let c = State::from_column_slice(&b[k * NX..(k + 1) * NX]);
            let h = self.pmat[k + 1] * c + self.pvec[k + 1];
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

    /// The forward pass: inputs and states into `w`, `xs` and the sparse `x` (slacks zero).
    fn forward(&mut self, b: &[f64], ja: &[StateJacobian], jb: &[InputJacobian]) {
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
            let c = State::from_column_slice(&b[k * NX..(k + 1) * NX]);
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
