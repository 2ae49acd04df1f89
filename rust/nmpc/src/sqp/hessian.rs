//! The QP Hessian: Gauss–Newton (the constant cost Hessian) or exact (the cost Hessian minus the
//! constraint curvature `Σ_k ∇²(λ_kᵀ f_k)`, each stage block convexified).

use quadnmpc_plant::{step_substeps_vjp, Input, State, NX};

use super::structure::stage_index;
use super::{Nmpc, W};

/// What the `P` last given to a QP solver holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub(super) enum SolverHessian {
    /// The diagonal cost Hessian (Gauss–Newton).
    CostOnly,
    /// The cost Hessian with exact-Hessian stage blocks.
    WithCurvature,
    /// A cost Hessian the solvers have not seen (the weights switched since the last QP).
    Stale,
}

impl Nmpc {
    /// `[∂fᵀλ/∂X; ∂fᵀλ/∂U]` at `(x, u)` with entry `j` of `[x, u]` moved by `h` (none if
    /// `j` is `None`), by the vector–Jacobian product of the step (no Jacobian matrices).
    fn lagrangian_gradient(
        &self,
        x: &State,
        u: &Input,
        moved: Option<(usize, f64)>,
        lam: &State,
    ) -> [f64; W] {
        let (mut x, mut u) = (*x, *u);
        match moved {
            Some((j, h)) if j < NX => x[j] += h,
            Some((j, h)) => u[j - NX] += h,
            None => {}
        }
        let (_, ga, gb) = step_substeps_vjp(
            self.settings.integrator,
            &self.it.model,
            &x,
            &u,
            &self.it.wrench,
            self.settings.dt,
            self.settings.substeps,
            lam,
        );
        let mut g = [0.0; W];
        g[..NX].copy_from_slice(ga.as_slice());
        g[NX..].copy_from_slice(gb.as_slice());
        g
    }

    /// Exact Hessian: write `P = diag(cost) − Σ_k ∇²(λ_kᵀ f_k)` (stage blocks convexified by
    /// clipping negative eigenvalues to 0) and `q_qp = q − (P − diag(cost)) z` so that the QP in
    /// the absolute variables has the SQP step's model. `λ_k` = current multipliers of stage k's
    /// defect rows (`X_{k+1} − f(X_k, U_k) = 0`); second derivatives by forward differences of
    /// the analytic vector–Jacobian products `[∂f/∂X, ∂f/∂U]ᵀλ` (step √ε·(1 + |w_j|); the
    /// Hessian only shapes the step, the converged point is fixed by the exact gradients).
    pub(super) fn exact_hessian(&mut self) {
        let nz = self.st.lay.nz;
        self.qp.q_qp.copy_from_slice(&self.qp.q);
        self.qp.p.trip[..nz].copy_from_slice(&self.st.pdiag);
        for k in 0..self.st.lay.n {
            let act = self.st.active(k);
            let m = act.len();
            let t0 = self.st.trip_p[k];
            let lam = State::from_column_slice(&self.it.y[k * NX..(k + 1) * NX]);
            if m == 0 {
                continue;
            }
            let x = self.xk(&self.it.z, k);
            let u = self.uk(&self.it.z, k);
            let mut h = nalgebra::DMatrix::<f64>::zeros(m, m);
            if lam.iter().any(|v| *v != 0.0) {
                // Forward differences of the vector–Jacobian products (both ends computed alike).
                let g0 = self.lagrangian_gradient(&x, &u, None, &lam);
                for (c, &j) in act.iter().enumerate() {
                    let wj = if j < NX { x[j] } else { u[j - NX] };
                    let step = 1.5e-8 * (1.0 + wj.abs());
                    let gp = self.lagrangian_gradient(&x, &u, Some((j, step)), &lam);
                    for (r, &i) in act.iter().enumerate() {
                        h[(r, c)] = -(gp[i] - g0[i]) / step;
                    }
                }
                h = (&h + h.transpose()) * 0.5;
            }
            let idx: Vec<usize> = act
                .iter()
                .map(|&j| stage_index(&self.st.lay, k, j))
                .collect();
            for (r, &i) in idx.iter().enumerate() {
                h[(r, r)] += self.st.pdiag[i];
            }
            // Convexified block by block of the curvature's structure (the eigendecompositions
            // are most of this function's time; entries between blocks are rounding only).
            let mut clipped = nalgebra::DMatrix::<f64>::zeros(m, m);
            for blk in self.st.curvature_blocks(k) {
                let mut sub =
                    nalgebra::DMatrix::from_fn(blk.len(), blk.len(), |r, c| h[(blk[r], blk[c])]);
                let mut eig = sub.clone().symmetric_eigen();
                if eig.eigenvalues.iter().any(|v| *v < 0.0) {
                    eig.eigenvalues.iter_mut().for_each(|v| *v = v.max(0.0));
                    sub = eig.recompose();
                }
                for (r, &i) in blk.iter().enumerate() {
                    for (c, &j) in blk.iter().enumerate() {
                        clipped[(i, j)] = sub[(r, c)];
                    }
                }
            }
            h = clipped;
            let mut t = t0;
            for a in 0..m {
                self.qp.p.trip[idx[a]] = h[(a, a)];
                for b in a + 1..m {
                    self.qp.p.trip[t] = h[(a, b)];
                    t += 1;
                }
                let mut corr = 0.0;
                for b in 0..m {
                    let hab = h[(a, b)] - if a == b { self.st.pdiag[idx[a]] } else { 0.0 };
                    corr += hab * self.it.z[idx[b]];
                }
                self.qp.q_qp[idx[a]] -= corr;
            }
        }
        self.qp.p.scatter();
    }

    /// Reset `P` to the cost Hessian (off-diagonal stage entries zero).
    pub(super) fn gauss_newton_hessian(&mut self) {
        let nz = self.st.lay.nz;
        self.qp.p.trip[..nz].copy_from_slice(&self.st.pdiag);
        self.qp.p.trip[nz..].iter_mut().for_each(|v| *v = 0.0);
        self.qp.p.scatter();
    }
}
