//! What the two shortcut solvers ([`crate::condense`], [`crate::riccati`]) share: the stage
//! blocks of the sparse QP Hessian, the input bound rows, and the expansion of an input
//! solution into the full primal–dual solution of the sparse QP.

use clarabel::algebra::CscMatrix;
use nalgebra::{SMatrix, SVector};
use quadnmpc_plant::{InputJacobian, State, StateJacobian, NU, NX};

use crate::qp::{Layout, STAGE};

pub(crate) type StageQ = SMatrix<f64, NX, NX>;
pub(crate) type StageS = SMatrix<f64, NU, NX>;
pub(crate) type StageR = SMatrix<f64, NU, NU>;
pub(crate) type InputVec = SVector<f64, NU>;

/// What an index of the sparse `z` refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Var {
    /// Entry `j` of `U_k`.
    U(usize, usize),
    /// Entry `i` of `X_k` (k ≥ 1).
    X(usize, usize),
    /// Slack number `s` (over all stages, `k·ns + j`).
    S(usize),
}

pub(crate) fn classify(lay: &Layout, i: usize) -> Var {
    let body = STAGE * lay.n;
    if i >= body {
        return Var::S(i - body);
    }
    let (k, r) = (i / STAGE, i % STAGE);
    if r < NU {
        Var::U(k, r)
    } else {
        Var::X(k + 1, r - NU)
    }
}

/// The stage blocks of the sparse QP Hessian: `Q_k` (k = 1..N, index 0 unused), `S_k`, `R_k`
/// (k = 0..N−1; `S_0` unused since `X_0` is fixed), and the slacks' diagonal.
pub(crate) struct StageBlocks {
    pub hq: Vec<StageQ>,
    pub hs: Vec<StageS>,
    pub hr: Vec<StageR>,
    pub hslack: Vec<f64>,
}

impl StageBlocks {
    pub fn new(lay: &Layout) -> Self {
        let n = lay.n;
        Self {
            hq: vec![StageQ::zeros(); n + 1],
            hs: vec![StageS::zeros(); n],
            hr: vec![StageR::zeros(); n],
            hslack: vec![0.0; lay.ns * n],
        }
    }

    /// Copy the stage blocks out of the sparse QP Hessian `p` (upper triangle,
    /// stage-block-diagonal by construction of [`crate::Nmpc`]).
    pub fn extract(&mut self, lay: &Layout, p: &CscMatrix<f64>) {
        self.hq.iter_mut().for_each(|m| m.fill(0.0));
        self.hs.iter_mut().for_each(|m| m.fill(0.0));
        self.hr.iter_mut().for_each(|m| m.fill(0.0));
        self.hslack.iter_mut().for_each(|v| *v = 0.0);
        for c in 0..p.n {
            for idx in p.colptr[c]..p.colptr[c + 1] {
                let v = p.nzval[idx];
                match (classify(lay, p.rowval[idx]), classify(lay, c)) {
                    (Var::X(k, a), Var::X(l, b)) if k == l => {
                        self.hq[k][(a, b)] = v;
                        self.hq[k][(b, a)] = v;
                    }
                    (Var::X(k, a), Var::U(l, b)) if k == l => self.hs[k][(b, a)] = v,
                    (Var::U(k, a), Var::X(l, b)) if k == l => self.hs[k][(a, b)] = v,
                    (Var::U(k, a), Var::U(l, b)) if k == l => {
                        self.hr[k][(a, b)] = v;
                        self.hr[k][(b, a)] = v;
                    }
                    (Var::S(s), Var::S(t)) if s == t => self.hslack[s] = v,
                    // Nmpc never couples stages or slacks in P; an entry here is a bug there.
                    _ => debug_assert!(v == 0.0, "P entry outside the stage blocks"),
                }
            }
        }
    }
}

/// Per inequality row of the sparse QP (rows `lay.meq..` of `a`): `Some((4k + j, ±1))` if it is
/// a bound row `±U_{k,j} ≤ b` (a single ±1 entry on an input column), else `None`.
pub(crate) fn bound_rows(lay: &Layout, a: &CscMatrix<f64>) -> Vec<Option<(usize, f64)>> {
    let mut entries: Vec<Vec<(usize, f64)>> = vec![Vec::new(); lay.mineq];
    for c in 0..a.n {
        for p in a.colptr[c]..a.colptr[c + 1] {
            let r = a.rowval[p];
            if r >= lay.meq {
                entries[r - lay.meq].push((c, a.nzval[p]));
            }
        }
    }
    entries
        .iter()
        .map(|e| match e.as_slice() {
            [(c, v)] if v.abs() == 1.0 => match classify(lay, *c) {
                Var::U(k, j) => Some((NU * k + j, *v)),
                _ => None,
            },
            _ => None,
        })
        .collect()
}

/// Where the inequality rows of the sparse QP's constraint matrix `a` (rows `lay.meq..`) have
/// entries, as positions into `a.nzval` (the pattern is fixed at setup; the values may change
/// between QPs): by row, for the rows' values `A_ineq z`, and on the state columns, for the
/// state part of `A_ineqᵀ μ`. With input bounds only (the presets' default), the second is empty.
#[derive(Debug, Clone)]
pub(crate) struct IneqEntries {
    /// Row `r`'s entries are `by_row[row_start[r]..row_start[r + 1]]`, each `(column, position)`.
    row_start: Vec<usize>,
    by_row: Vec<(usize, usize)>,
    /// Entries on state columns: `(column, position)`.
    on_states: Vec<(usize, usize)>,
}

impl IneqEntries {
    pub fn new(lay: &Layout, a: &CscMatrix<f64>) -> Self {
        let mut rows: Vec<Vec<(usize, usize)>> = vec![Vec::new(); lay.mineq];
        let mut on_states = Vec::new();
        for c in 0..a.n {
            for p in a.colptr[c]..a.colptr[c + 1] {
                let r = a.rowval[p];
                if r < lay.meq {
                    continue;
                }
                rows[r - lay.meq].push((c, p));
                if matches!(classify(lay, c), Var::X(..)) {
                    on_states.push((c, p));
                }
            }
        }
        let mut row_start = Vec::with_capacity(lay.mineq + 1);
        row_start.push(0);
        for r in &rows {
            row_start.push(row_start.last().copied().unwrap_or(0) + r.len());
        }
        Self {
            row_start,
            by_row: rows.concat(),
            on_states,
        }
    }

    /// Inequality row `r`'s entries (counted from `lay.meq`): `(column, position in a.nzval)`.
    #[inline]
    pub fn row(&self, r: usize) -> &[(usize, usize)] {
        &self.by_row[self.row_start[r]..self.row_start[r + 1]]
    }

    /// `(A z)` of inequality row `r` (counted from `lay.meq`).
    #[inline]
    pub fn row_value(&self, a: &CscMatrix<f64>, r: usize, z: &[f64]) -> f64 {
        self.row(r).iter().map(|&(c, p)| a.nzval[p] * z[c]).sum()
    }
}

/// A row of another solver's solution joins a shortcut's working set when its multiplier
/// exceeds this share of the largest inequality multiplier (at least 1) [-].
pub(crate) const SEED_MULTIPLIER: f64 = 1e-6;

/// The least multiplier of a working-set row taken from the inequality multipliers `y_ineq` of
/// another solver's solution ([`SEED_MULTIPLIER`] of the largest, at least 1) by
/// [`crate::riccati::RiccatiQp::seed`].
pub(crate) fn seed_threshold(y_ineq: &[f64]) -> f64 {
    SEED_MULTIPLIER * y_ineq.iter().fold(1.0, |m: f64, v| m.max(v.abs()))
}

/// Whether a shortcut's working set `ws` (per input column, the bound row and sign it is fixed
/// by) fits a QP whose bound rows are `bound_row` and which has `columns` input columns.
pub(crate) fn working_set_fits(
    bound_row: &[Option<(usize, f64)>],
    columns: usize,
    ws: &[Option<(usize, f64)>],
) -> bool {
    ws.len() == columns
        && ws.iter().enumerate().all(|(c, f)| match f {
            None => true,
            Some((r, sign)) => bound_row.get(*r) == Some(&Some((c, *sign))),
        })
}

/// The sparse QP's full primal–dual solution `(x, y)` from its inputs and slacks `w`
/// (`[U₀ … U_{N−1}, slacks]`) and inequality multipliers `wy`: the states by forward simulation
/// of the linear model (defect rows `X_{k+1} − A_k X_k − B_k U_k = c_k`, `c_k = b[12k..]`), the
/// defect multipliers by the backward recursion of stationarity in `X_k`,
/// `λ_{k−1} = A_kᵀ λ_k − (Q_k X_k + S_kᵀ U_k + q_{X_k} + (A_ineqᵀ μ)_{X_k})`; `ineq` is
/// [`IneqEntries::new`] of `a`'s pattern. `work` has `lay.nz` entries.
#[allow(clippy::too_many_arguments)]
pub(crate) fn expand(
    lay: &Layout,
    blocks: &StageBlocks,
    q: &[f64],
    a: &CscMatrix<f64>,
    ineq: &IneqEntries,
    b: &[f64],
    ja: &[StateJacobian],
    jb: &[InputJacobian],
    w: &[f64],
    wy: &[f64],
    x: &mut [f64],
    y: &mut [f64],
    work: &mut [f64],
) {
    let (n, meq) = (lay.n, lay.meq);
    let nuw = NU * n;
    let u = |k: usize| InputVec::from_column_slice(&w[NU * k..NU * (k + 1)]);
    let body = STAGE * n;
    x[body..].copy_from_slice(&w[nuw..]);
    let mut xk = State::zeros();
    for k in 0..n {
        let c = State::from_column_slice(&b[k * NX..(k + 1) * NX]);
        let uk = u(k);
        xk = if k == 0 {
            jb[0] * uk + c
        } else {
            ja[k] * xk + jb[k] * uk + c
        };
        x[lay.u(k)..lay.u(k) + NU].copy_from_slice(uk.as_slice());
        x[lay.x(k + 1)..lay.x(k + 1) + NX].copy_from_slice(xk.as_slice());
    }

    // Inequality multipliers as solved; defect multipliers from stationarity in X_k.
    y[..meq].iter_mut().for_each(|v| *v = 0.0);
    y[meq..].copy_from_slice(wy);
    // `(A_ineqᵀ μ)` on the state columns (the only entries read below; the defect rows'
    // multipliers are still zero here).
    for k in 1..=n {
        let ox = lay.x(k);
        work[ox..ox + NX].iter_mut().for_each(|v| *v = 0.0);
    }
    for &(c, p) in &ineq.on_states {
        work[c] += a.nzval[p] * y[a.rowval[p]];
    }
    let mut lam = State::zeros();
    for k in (1..=n).rev() {
        let ox = lay.x(k);
        let xk = State::from_column_slice(&x[ox..ox + NX]);
        let mut g = blocks.hq[k] * xk
            + State::from_column_slice(&q[ox..ox + NX])
            + State::from_column_slice(&work[ox..ox + NX]);
        if k < n {
            let ou = lay.u(k);
            g += blocks.hs[k].tr_mul(&InputVec::from_column_slice(&x[ou..ou + NU]));
            lam = ja[k].tr_mul(&lam) - g;
        } else {
            lam = -g;
        }
        y[(k - 1) * NX..k * NX].copy_from_slice(lam.as_slice());
    }
}
