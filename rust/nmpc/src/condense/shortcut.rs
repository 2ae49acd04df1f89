//! The shortcut of [`super::CondensedQp`]: the condensed QP solved by dense Cholesky solves
//! with a working set of input bounds held as equalities, verified against every row — when it
//! settles, the QP's exact optimum without Clarabel. The working set is kept between QPs (and
//! saved with the controller's state).

use super::CondensedQp;

/// Rounds of working-set changes the shortcut may take before leaving the QP to Clarabel.
const MAX_ACTIVE_SET_ROUNDS: usize = 16;

impl CondensedQp {
    /// Forget the working set carried from the previous QP, so that a solve after
    /// [`crate::Nmpc::reset`] does not depend on the history (results are reproducible bit for
    /// bit).
    pub fn reset(&mut self) {
        self.fixed.iter_mut().for_each(|f| *f = None);
        self.factor = None;
        self.built = false;
    }

    /// The shortcut's working set: per input column of `w`, the bound row (index among the
    /// inequality rows) and sign it is fixed by.
    pub fn working_set(&self) -> &[Option<(usize, f64)>] {
        &self.fixed
    }

    /// Restore a working set from [`Self::working_set`]; false (and nothing changed) if it does
    /// not fit this QP (wrong length, or an entry that is not the bound row of its column).
    pub fn set_working_set(&mut self, ws: &[Option<(usize, f64)>]) -> bool {
        let fits = crate::stages::working_set_fits(&self.bound_row, self.fixed.len(), ws);
        if fits {
            self.fixed.copy_from_slice(ws);
        }
        fits
    }

    /// The shortcut: minimise over the inputs with every slack at zero and the inequality rows
    /// replaced by a working set of bound rows held as equalities (empty at first), by a dense
    /// Cholesky solve of the reduced system. Violated bound rows join the working set, then
    /// working-set rows whose multiplier is negative leave it (at most [`MAX_ACTIVE_SET_ROUNDS`]
    /// rounds). When the point satisfies every row with non-negative
    /// multipliers it satisfies the KKT conditions of the convex QP, so it is its optimum: the
    /// multipliers are those of the working set, those of the slacks' sign rows (equal to the
    /// slacks' linear weights) and zero elsewhere. Returns false (Clarabel decides) if a row other
    /// than a bound row is violated, the rounds run out, or a factorisation fails.
    pub(super) fn shortcut_optimum(&mut self) -> bool {
        let ok = self.working_set_solve();
        if !ok {
            self.fixed.iter_mut().for_each(|f| *f = None);
        }
        ok
    }

    /// The rounds of [`Self::shortcut_optimum`]. The Cholesky factor of the free block is kept
    /// across rounds and updated by removing / inserting a row and column per working-set change
    /// (O(n²) each, nalgebra's `remove_column` / `insert_column`), so only the first round pays
    /// a full factorisation.
    fn working_set_solve(&mut self) -> bool {
        let nuw = self.nuw;
        if !self.q[nuw..].iter().all(|v| *v >= 0.0) {
            return false;
        }
        let h = &self.hdense;
        // Start from the working set of the previous shortcut (the active bounds rarely change
        // between consecutive QPs); any start is valid since the result is verified.
        self.free.clear();
        self.free
            .extend((0..nuw).filter(|&c| self.fixed[c].is_none()));
        let free = &self.free;
        let nf = free.len();
        let kept = self.factor.take().filter(|_| self.factor_cols == *free);
        let mut chol = if kept.is_some() {
            kept
        } else if nf > 0 {
            match nalgebra::DMatrix::from_fn(nf, nf, |i, j| h[(free[i], free[j])]).cholesky() {
                Some(c) => Some(c),
                None => return false,
            }
        } else {
            None
        };
        let tol = |b: f64| 1e-9 * (1.0 + b.abs());
        for _round in 0..MAX_ACTIVE_SET_ROUNDS {
            // Reduced system on the free columns (sorted, as factored), the fixed ones at their
            // bounds.
            self.fixed_cols.clear();
            for c in 0..nuw {
                if let Some((r, sign)) = self.fixed[c] {
                    self.w[c] = self.b[r] / sign;
                    self.fixed_cols.push(c);
                }
            }
            self.w[nuw..].iter_mut().for_each(|v| *v = 0.0);
            // g + H_{·,fixed} w_fixed, column by column (H is column-major).
            self.grad.copy_from_slice(&self.q[..nuw]);
            for &j in &self.fixed_cols {
                let (wj, col) = (self.w[j], &h.as_slice()[j * nuw..(j + 1) * nuw]);
                self.grad
                    .iter_mut()
                    .zip(col)
                    .for_each(|(g, hc)| *g += hc * wj);
            }
            let (free, grad) = (&self.free, &self.grad);
            let mut rhs = nalgebra::DVector::from_fn(free.len(), |i, _| -grad[free[i]]);
            if let Some(f) = &chol {
                f.solve_mut(&mut rhs);
            }
            if !rhs.iter().all(|v| v.is_finite()) {
                return false;
            }
            for (i, &c) in self.free.iter().enumerate() {
                self.w[c] = rhs[i];
            }

            // Primal feasibility: every violated bound row joins the working set.
            self.a.mul(&self.w, &mut self.wy);
            let mut added = false;
            for r in 0..self.wy.len() {
                if self.wy[r] <= self.b[r] + tol(self.b[r]) {
                    continue;
                }
                match self.bound_row[r] {
                    Some((c, sign)) if self.fixed[c].is_none() => {
                        self.fixed[c] = Some((r, sign));
                        added = true;
                    }
                    // A non-bound row, or a fixed column violating its other bound.
                    _ => return false,
                }
            }
            if added {
                // Drop the newly fixed columns from the factor, last position first.
                for pos in (0..self.free.len()).rev() {
                    let c = self.free[pos];
                    if self.fixed[c].is_some() {
                        self.free.remove(pos);
                        chol = chol
                            .and_then(|f| (f.l_dirty().nrows() > 1).then(|| f.remove_column(pos)));
                    }
                }
                continue;
            }

            // Dual feasibility: stationarity in a fixed column c, `(Hw + g)_c + sign·μ = 0`;
            // every column with a negative multiplier leaves the working set. The multipliers
            // are written to `wy` (zero elsewhere), which is the answer if none leaves.
            self.wy.iter_mut().for_each(|v| *v = 0.0);
            let mut released = false;
            for c in 0..nuw {
                let Some((r, sign)) = self.fixed[c] else {
                    continue;
                };
                // Row c of H is its column c.
                let col = &h.as_slice()[c * nuw..(c + 1) * nuw];
                let grad: f64 = self.q[c]
                    + col
                        .iter()
                        .zip(&self.w[..nuw])
                        .map(|(a, b)| a * b)
                        .sum::<f64>();
                let mu = -grad / sign;
                self.wy[r] = mu;
                if mu >= -1e-9 * (1.0 + grad.abs()) {
                    continue;
                }
                self.fixed[c] = None;
                released = true;
                // Insert c into the factor at its sorted position.
                let pos = self.free.partition_point(|&f| f < c);
                self.free.insert(pos, c);
                let col = nalgebra::DVector::from_fn(self.free.len(), |i, _| h[(self.free[i], c)]);
                chol = match chol {
                    // (`insert_column` panics on a zero pivot; NaN ones are caught below.)
                    Some(f) if f.l_dirty().diagonal().iter().any(|d| *d == 0.0) => return false,
                    Some(f) => Some(f.insert_column(pos, col)),
                    None => nalgebra::DMatrix::from_element(1, 1, h[(c, c)]).cholesky(),
                };
                if !chol
                    .as_ref()
                    .is_some_and(|f| f.l_dirty().iter().all(|v| v.is_finite()))
                {
                    return false;
                }
            }
            if released {
                continue;
            }

            // Optimal: the working set's multipliers (above), the slacks' sign rows.
            let row0 = self.lay.row_slack - self.lay.meq;
            for s in 0..self.nw - nuw {
                self.wy[row0 + s] = self.q[nuw + s];
            }
            self.factor_cols.clone_from(&self.free);
            self.factor = chol;
            return true;
        }
        false
    }
}
