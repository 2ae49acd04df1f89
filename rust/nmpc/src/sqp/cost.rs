//! The OCP's cost for this call: the reference window (states and input references) and the
//! linear cost term it gives, and the evaluation of `J`.

use quadnmpc_plant::{AttitudeRef, Input, State, NU, NX};

use super::{Nmpc, ReferenceWindow, SolveStatus};
use crate::flat::{flat_reference, static_feedforward};
use crate::settings::InputCostRef;

impl Nmpc {
    /// Fill `xref` and `urefs` from the window (after the disturbance estimate is known).
    ///
    /// Errors: [`SolveStatus::InvalidReference`] for a window that does not hold `N` entries,
    /// [`SolveStatus::NonFiniteData`] for one (or a trajectory sample) with NaN/∞.
    pub(super) fn set_reference(
        &mut self,
        t: f64,
        reference: &ReferenceWindow<'_>,
    ) -> Result<(), SolveStatus> {
        let n = self.st.lay.n;
        let dt = self.settings.dt;
        let wrench = self.it.wrench;
        let hover = Input::repeat(self.it.model.hover_input());
        let still = static_feedforward(&self.it.model, &wrench);
        let mode = self.settings.input_cost_ref;
        let (xref, urefs) = (&mut self.ws.xref, &mut self.ws.urefs);
        for u in urefs.iter_mut() {
            *u = match mode {
                InputCostRef::Zero => Input::zeros(),
                InputCostRef::Hover => hover,
                InputCostRef::Feedforward => still,
            };
        }
        match reference {
            ReferenceWindow::Trajectory(r) => {
                let flat = self.settings.attitude_ref == AttitudeRef::Flat;
                for i in 0..n {
                    let ti = t + (i + 1) as f64 * dt;
                    xref[i] = if flat {
                        flat_reference(r, ti, &self.it.model, &wrench).0
                    } else {
                        r.state(ti, AttitudeRef::Zero, &self.it.model)
                    };
                    if mode == InputCostRef::Feedforward {
                        let tu = t + (i as f64 + 0.5) * dt;
                        urefs[i] = flat_reference(r, tu, &self.it.model, &wrench).1;
                    }
                }
            }
            ReferenceWindow::States(s) => {
                if s.len() != n {
                    return Err(SolveStatus::InvalidReference);
                }
                xref.copy_from_slice(s);
            }
            ReferenceWindow::Positions(p) => {
                if p.len() != n {
                    return Err(SolveStatus::InvalidReference);
                }
                for i in 0..n {
                    xref[i] = State::zeros();
                    xref[i].fixed_rows_mut::<3>(0).copy_from(&p[i]);
                    // Velocity reference by finite differences of the window (one-sided at the
                    // ends; zero for N = 1).
                    if n > 1 {
                        let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
                        let v = (p[b] - p[a]) / ((b - a) as f64 * dt);
                        xref[i].fixed_rows_mut::<3>(6).copy_from(&v);
                    }
                }
            }
        }
        let (lo, hi) = (&self.settings.u_min, &self.settings.u_max);
        for u in urefs.iter_mut() {
            let v = *u;
            *u = Input::from_fn(|j, _| v[j].clamp(lo[j], hi[j]));
        }
        let finite = xref.iter().all(|x| x.iter().all(|v| v.is_finite()))
            && urefs.iter().all(|u| u.iter().all(|v| v.is_finite()));
        if finite {
            Ok(())
        } else {
            Err(SolveStatus::NonFiniteData)
        }
    }

    /// Fill `q` and the cost constant from `xref` and `urefs`.
    pub(super) fn set_linear_cost(&mut self) {
        let lay = &self.st.lay;
        let s = &self.settings;
        let tr = &self.mem.transient;
        let w = super::structure::weights(s, tr.on, tr.late_from);
        let q = &mut self.qp.q;
        let mut c0 = 0.0;
        for k in 0..lay.n {
            let (q_diag, scale) = w.stage(k, lay.n);
            let ur = &self.ws.urefs[k];
            for j in 0..NU {
                q[lay.u(k) + j] = -2.0 * w.r[j] * ur[j];
                c0 += w.r[j] * ur[j] * ur[j];
            }
            let xr = &self.ws.xref[k];
            for i in 0..NX {
                let w = q_diag[i] * scale;
                q[lay.x(k + 1) + i] = -2.0 * w * xr[i];
                c0 += w * xr[i] * xr[i];
            }
            for j in 0..lay.ns {
                q[lay.slack(k, j)] = super::structure::slack_weights(s, lay, j).0;
            }
        }
        self.qp.cost_const = c0;
        self.qp.q_norm = q.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    }

    /// The OCP cost `J(z) = ½zᵀ diag(P_cost) z + qᵀz + const`.
    pub(super) fn cost(&self, z: &[f64]) -> f64 {
        let pd = &self.st.pdiag;
        let mut j = self.qp.cost_const;
        for i in 0..z.len() {
            j += (0.5 * pd[i] * z[i] + self.qp.q[i]) * z[i];
        }
        j
    }
}
