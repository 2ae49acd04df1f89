//! Globalisation and convergence tests: the ℓ1 merit `φ(z) = J(z) + μ‖c(z)‖₁` with its
//! backtracking (Armijo) line search, and the scaled KKT residual.

use quadnmpc_plant::NX;

use super::Nmpc;

/// Whether the accepted step passed the Armijo test.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Decrease {
    /// `φ(z + αΔz) ≤ φ(z) + armijo·α·φ'`, or the direction is not a descent direction of the
    /// merit (then the full step is taken, as before the line search existed), or no test was
    /// asked for (RTI, `line_search = false`).
    Accepted,
    /// The line search reached `min_step` without sufficient decrease and took that step
    /// anyway.
    Insufficient,
}

/// An accepted step of the line search.
#[derive(Debug, Clone, Copy)]
pub(super) struct Step {
    /// Step length α in (0, 1].
    pub alpha: f64,
    pub decrease: Decrease,
}

impl Nmpc {
    /// `‖c(z)‖₁` of the shooting defects `f(X_k, U_k) − X_{k+1}` (forward simulation), plus
    /// the obstacle violation [`Self::obstacle_violation`].
    pub(super) fn defect_l1(&self, z: &[f64]) -> f64 {
        let mut sum = self.obstacle_violation(z);
        for k in 0..self.st.lay.n {
            let f = self.model_step(&self.xk(z, k), &self.uk(z, k));
            let xn = self.xk(z, k + 1);
            sum += (f - xn).abs().sum();
        }
        sum
    }

    /// Slope of the merit along `ws.dz` as the Armijo test models it: `∇J·Δz − μ‖c‖₁`, the
    /// one-sided derivative of `φ` along a step that closes the linearised defects (`c0` is
    /// `‖c(z)‖₁` at `it.z`).
    pub(super) fn merit_slope(&self, mu: f64, c0: f64) -> f64 {
        let mut dir = -mu * c0;
        for i in 0..self.st.lay.nz {
            dir += (self.st.pdiag[i] * self.it.z[i] + self.qp.q[i]) * self.ws.dz[i];
        }
        dir
    }

    /// Backtracking on the ℓ1 merit with penalty `mu` along `ws.dz`; returns the accepted step.
    /// Runs after [`Self::linearize`] at `it.z`, whose model steps give `‖c(z)‖₁`. With
    /// `record`, each trial's model steps are taken with the products for the multipliers the
    /// step would give (`y + α(y_QP − y)`, as [`Self::take_step`] forms them) into `ws.adj`,
    /// for a [`Self::linearize_kept`] at the accepted point.
    pub(super) fn line_search(&mut self, mu: f64, record: bool) -> Step {
        let nz = self.st.lay.nz;
        let c0 = self.ws.defect_lin;
        debug_assert!(
            (c0 - self.defect_l1(&self.it.z)).abs() <= 1e-9 * (1.0 + c0),
            "line search away from the linearisation point"
        );
        let phi0 = self.cost(&self.it.z) + mu * c0;
        let dir = self.merit_slope(mu, c0);
        let accepted = |alpha| Step {
            alpha,
            decrease: Decrease::Accepted,
        };
        if dir >= 0.0 {
            return accepted(1.0);
        }
        let mut alpha = 1.0;
        loop {
            for i in 0..nz {
                self.ws.ztrial[i] = self.it.z[i] + alpha * self.ws.dz[i];
            }
            let defect = if record {
                let qy = self.solvers.solution().1;
                let ny = self.st.lay.n * NX;
                let trial = self.ws.ytrial[..ny].iter_mut();
                for ((t, y), q) in trial.zip(&self.it.y).zip(qy) {
                    *t = y + alpha * (q - y);
                }
                let mut adj = std::mem::take(&mut self.ws.adj);
                self.adjoint_steps(&self.ws.ztrial, &self.ws.ytrial, &mut adj);
                let defect = adj.defect;
                self.ws.adj = adj;
                defect
            } else {
                self.defect_l1(&self.ws.ztrial)
            };
            let phi = self.cost(&self.ws.ztrial) + mu * defect;
            if phi <= phi0 + self.settings.armijo * alpha * dir {
                return accepted(alpha);
            }
            if alpha * self.settings.backtrack < self.settings.min_step {
                return Step {
                    alpha,
                    decrease: Decrease::Insufficient,
                };
            }
            alpha *= self.settings.backtrack;
        }
    }

    /// Scaled KKT residual at `it.z` with multipliers `it.y` (after [`Self::linearize`]):
    /// stationarity and complementarity over `1 + ‖q‖∞`, primal feasibility, dual sign.
    pub(super) fn kkt(&mut self) -> f64 {
        self.kkt_of(false)
    }

    /// [`Self::kkt`] after [`Self::linearize_kept`], from the QP on the kept Jacobians (the QP's
    /// `A` with `q_kept`, `b_kept`): the same residual, since that QP's defects and Lagrangian
    /// gradient at the iterate are the true ones.
    pub(super) fn kkt_kept(&mut self) -> f64 {
        self.kkt_of(true)
    }

    /// [`Self::kkt`] (`kept` false) or [`Self::kkt_kept`].
    fn kkt_of(&mut self, kept: bool) -> f64 {
        let nz = self.st.lay.nz;
        let m = self.st.lay.m();
        let meq = self.st.lay.meq;
        let (z, y) = (&self.it.z, &self.it.y);
        let (q, b) = if kept {
            (&self.ws.q_kept, &self.ws.b_kept)
        } else {
            (&self.qp.q, &self.qp.b)
        };
        // Stationarity: P z + q + Aᵀ y.
        let stat = &mut self.ws.work[..nz];
        for (i, st) in stat.iter_mut().enumerate() {
            *st = self.st.pdiag[i] * z[i] + q[i];
        }
        self.qp.a.add_at_y(y, stat);
        let stat_norm = stat.iter().fold(0.0f64, |acc, v| acc.max(v.abs()));
        let az = &mut self.ws.work2[..m];
        self.qp.a.mul(z, az);
        let mut prim = 0.0f64;
        let mut comp = 0.0f64;
        let mut dual = 0.0f64;
        for (r, azr) in az.iter().enumerate() {
            let slack = b[r] - azr;
            if r < meq {
                prim = prim.max(slack.abs());
            } else {
                prim = prim.max(-slack);
                comp = comp.max((y[r] * slack).abs());
                dual = dual.max(-y[r]);
            }
        }
        let scale = 1.0 + self.qp.q_norm;
        (stat_norm / scale)
            .max(prim)
            .max(comp / scale)
            .max(dual / scale)
    }
}
