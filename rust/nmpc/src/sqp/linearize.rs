//! The prediction model along the plan: one model step, and its linearisation at the iterate,
//! written into the QP's defect rows.

use quadnmpc_plant::{step_substeps, step_substeps_jacobians, Input, State, NU, NX};

use super::Nmpc;

impl Nmpc {
    /// `X_k` of the decision vector `z` (`X_0` is the measured state).
    #[inline]
    pub(super) fn xk(&self, z: &[f64], k: usize) -> State {
        if k == 0 {
            self.it.x0
        } else {
            let o = self.st.lay.x(k);
            State::from_column_slice(&z[o..o + NX])
        }
    }

    /// `U_k` of the decision vector `z`.
    #[inline]
    pub(super) fn uk(&self, z: &[f64], k: usize) -> Input {
        let o = self.st.lay.u(k);
        Input::from_column_slice(&z[o..o + NU])
    }

    /// One step of length T of the prediction model, with the current disturbance estimate.
    pub(super) fn model_step(&self, x: &State, u: &Input) -> State {
        step_substeps(
            self.settings.integrator,
            &self.it.model,
            x,
            u,
            &self.it.wrench,
            self.settings.dt,
            self.settings.substeps,
        )
    }

    /// Linearise at `self.it.z`: fills the Jacobians `ja`, `jb`, the dynamic values of `A` and
    /// `b` (defect rows; the first stage's rate rows around the input applied last), and the
    /// defects' ℓ1 norm `defect_lin`.
    pub(super) fn linearize(&mut self) {
        let n = self.st.lay.n;
        let mut defect = 0.0;
        for k in 0..n {
            let x = self.xk(&self.it.z, k);
            let u = self.uk(&self.it.z, k);
            let (f, a, b) = step_substeps_jacobians(
                self.settings.integrator,
                &self.it.model,
                &x,
                &u,
                &self.it.wrench,
                self.settings.dt,
                self.settings.substeps,
            );
            defect += (f - self.xk(&self.it.z, k + 1)).abs().sum();
            self.ws.ja[k] = a;
            self.ws.jb[k] = b;
            let mut rhs = f - b * u;
            if k >= 1 {
                rhs -= a * x;
                let t0 = self.st.trip_a[k];
                for (t, &(i, j)) in self.st.pat_a.iter().enumerate() {
                    self.qp.a.trip[t0 + t] = -a[(i, j)];
                }
            }
            let t0 = self.st.trip_b[k];
            for (t, &(i, j)) in self.st.pat_b.iter().enumerate() {
                self.qp.a.trip[t0 + t] = -b[(i, j)];
            }
            self.qp.b[k * NX..(k + 1) * NX].copy_from_slice(rhs.as_slice());
        }
        self.ws.defect_lin = defect;
        self.qp.a.scatter();
        if let Some(rate) = self.settings.soft.input_rate_max {
            let r = self.st.lay.row_rate;
            let d = rate * self.settings.dt;
            let u_prev = self.mem.u_prev_applied;
            for j in 0..NU {
                self.qp.b[r + j] = d + u_prev[j];
                self.qp.b[r + NU + j] = d - u_prev[j];
            }
        }
    }
}
