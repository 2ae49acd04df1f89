//! Where a solve starts and what it falls back to: the cold start (hover), the warm start (the
//! previous plan shifted to the current time), and the fallback input of a failed solve.

use std::time::Instant;

use quadnmpc_plant::{Input, State, NU, NX};

use super::{Nmpc, NmpcSolution, SolveStatus};
use crate::qp::QpStatus;

/// How a solve was initialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Start {
    /// From the stored plan shifted to the current time.
    Warm,
    /// From hover (no usable plan, or warm starts off).
    Cold,
}

/// What a fallback reports about the QPs the solve tried.
#[derive(Debug, Clone, Copy)]
pub(super) struct FallbackInfo {
    pub status: SolveStatus,
    pub qp_iterations: u32,
    pub qp_status: Option<QpStatus>,
}

impl Nmpc {
    /// Initialise the iterate for a solve at `t`: the shifted plan if warm starts are on and a
    /// plan at most N steps old is stored, else the cold start.
    pub(super) fn initial_guess(&mut self, t: f64) -> Start {
        match (self.settings.warm_start, self.plan_shift(t)) {
            (true, Some(s)) if s < self.st.lay.n => {
                self.shifted_start(s);
                Start::Warm
            }
            _ => {
                self.cold_start();
                Start::Cold
            }
        }
    }

    /// Cold initial guess: hover input, states by forward simulation from `x0`, zero multipliers.
    pub(super) fn cold_start(&mut self) {
        let hover = self.st.hover;
        let mut x = self.it.x0;
        for k in 0..self.st.lay.n {
            let ou = self.st.lay.u(k);
            self.it.z[ou..ou + NU].copy_from_slice(hover.as_slice());
            x = self.model_step(&x, &hover);
            if !x.iter().all(|v| v.is_finite()) {
                x = self.it.x0;
            }
            let ox = self.st.lay.x(k + 1);
            self.it.z[ox..ox + NX].copy_from_slice(x.as_slice());
        }
        let s0 = self.st.lay.slack(0, 0);
        self.it.z[s0..].iter_mut().for_each(|v| *v = 0.0);
        self.it.y.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Warm start: the stored plan shifted by `s ≥ 0` stages (last stage repeated / propagated).
    fn shifted_start(&mut self, s: usize) {
        let n = self.st.lay.n;
        let lay = &self.st.lay;
        let plan_z = &self.mem.plan_z;
        for k in 0..n {
            let src = (k + s).min(n - 1);
            let (ou, os) = (lay.u(k), lay.u(src));
            self.it.z[ou..ou + NU].copy_from_slice(&plan_z[os..os + NU]);
            for j in 0..lay.ns {
                self.it.z[lay.slack(k, j)] = plan_z[lay.slack(src, j)];
            }
        }
        for k in 1..=n {
            let ox = self.st.lay.x(k);
            if k + s <= n {
                let os = self.st.lay.x(k + s);
                self.it.z[ox..ox + NX].copy_from_slice(&self.mem.plan_z[os..os + NX]);
            } else {
                let xp = self.xk(&self.it.z, k - 1);
                let up = self.uk(&self.it.z, k - 1);
                let mut xn = self.model_step(&xp, &up);
                if !xn.iter().all(|v| v.is_finite()) {
                    xn = xp;
                }
                self.it.z[ox..ox + NX].copy_from_slice(xn.as_slice());
            }
        }
        // Multipliers: shift each per-stage row block.
        let lay = &self.st.lay;
        let blocks: [(usize, usize, bool); 7] = [
            (0, NX, true),
            (lay.meq, 2 * NU, true),
            (lay.row_tilt, 4, lay.s_tilt.is_some()),
            (lay.row_alt, 1, lay.s_alt.is_some()),
            (lay.row_rate, 2 * NU, lay.s_rate.is_some()),
            (lay.row_obs, lay.obs_slots, lay.s_obs.is_some()),
            (lay.row_slack, lay.ns, lay.ns > 0),
        ];
        for (start, w, on) in blocks {
            if !on {
                continue;
            }
            for k in 0..n {
                let src = (k + s).min(n - 1);
                for i in 0..w {
                    self.it.y[start + k * w + i] = self.mem.plan_y[start + src * w + i];
                }
            }
        }
    }

    /// Number of whole steps between the stored plan and `t`, if a plan is stored.
    pub(super) fn plan_shift(&self, t: f64) -> Option<usize> {
        let tp = self.mem.plan_t?;
        let s = ((t - tp) / self.settings.dt).round();
        (0.0..1e9).contains(&s).then_some(s as usize)
    }

    /// Clamp into the bounds; hover thrust if not finite.
    pub(super) fn safe_input(&self, u: &Input) -> Input {
        let hover = self.st.hover;
        Input::from_fn(|j, _| {
            let v = if u[j].is_finite() { u[j] } else { hover[j] };
            v.clamp(self.settings.u_min[j], self.settings.u_max[j])
        })
    }

    /// The fallback: the stored plan shifted to `t`, else hover thrust.
    pub(super) fn fallback(&self, t: f64, info: FallbackInfo, start: Instant) -> NmpcSolution {
        let n = self.st.lay.n;
        let hover = self.st.hover;
        let x0 = self.it.x0;
        let x0_finite = x0.iter().all(|v| v.is_finite());
        let (u_pred, x_pred): (Vec<Input>, Vec<State>) = match self.plan_shift(t) {
            Some(s) if s < n => {
                let plan = &self.mem.plan_z;
                let u_pred = (0..n).map(|k| self.uk(plan, (k + s).min(n - 1))).collect();
                let mut x_pred = vec![if x0_finite {
                    x0
                } else {
                    self.xk(plan, s.max(1))
                }];
                for k in 1..=n {
                    x_pred.push(self.xk(plan, (k + s).clamp(1, n)));
                }
                (u_pred, x_pred)
            }
            _ => {
                let x0 = if x0_finite { x0 } else { State::zeros() };
                (vec![hover; n], vec![x0; n + 1])
            }
        };
        let u = self.safe_input(&u_pred[0]);
        NmpcSolution {
            u,
            status: info.status,
            sqp_iterations: 0,
            qp_iterations: info.qp_iterations,
            qp_status: info.qp_status,
            solve_time_s: start.elapsed().as_secs_f64(),
            kkt_residual: f64::NAN,
            cost: f64::NAN,
            x_pred,
            u_pred,
            fallback: true,
            disturbance: self.it.wrench,
        }
    }

    /// Record a fallback that was applied after a (numerically) failed solve at `t`.
    pub(super) fn finish_fallback(&mut self, t: f64, sol: &NmpcSolution) {
        self.mem.last_applied = Some((t, self.it.x0, sol.u));
        self.mem.u_prev_applied = sol.u;
        self.mem.last = Some(sol.clone());
    }

    /// Record a fallback for data that could not be used (non-finite state or reference).
    pub(super) fn finish_rejected(&mut self, sol: &NmpcSolution) {
        self.mem.last_applied = None;
        self.mem.u_prev_applied = sol.u;
        self.mem.last = Some(sol.clone());
    }
}
