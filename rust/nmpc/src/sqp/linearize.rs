//! The prediction model along the plan: one model step, and its linearisation at the iterate,
//! written into the QP's defect rows (or, for an iteration on kept Jacobians, only the products
//! of the Jacobians with the multipliers).

use quadnmpc_plant::{
    step_substeps, step_substeps_jacobians, step_substeps_vjp, Input, State, NU, NX,
};

use super::Nmpc;

/// Model steps along a plan `z` with the vector–Jacobian products of their Jacobians with the
/// defect multipliers `λ` ([`quadnmpc_plant::step_substeps_vjp`]), recorded with the point they
/// were taken at: [`Nmpc::linearize_kept`] uses them when that point is its iterate (the
/// Armijo test of a reused step and the line search before a reuse attempt compute them at
/// their trial points with the multipliers the step gives, so an accepted step does not
/// evaluate the model twice).
#[derive(Debug, Clone, Default)]
pub(super) struct AdjointSteps {
    /// `f(X_k, U_k)`, `A_kᵀλ_k`, `B_kᵀλ_k` per stage.
    f: Vec<State>,
    gx: Vec<State>,
    gu: Vec<Input>,
    /// `Σ_k ‖f(X_k, U_k) − X_{k+1}‖₁`.
    pub defect: f64,
    /// The plan and the defect multipliers (the first `12N` entries of `y`) they were taken at.
    z: Vec<f64>,
    y: Vec<f64>,
    /// Taken in the current solve (the state `X_0`, the model and the wrench are the solve's).
    pub valid: bool,
}

impl AdjointSteps {
    /// Storage for `n` stages.
    pub fn new(n: usize) -> Self {
        Self {
            f: vec![State::zeros(); n],
            gx: vec![State::zeros(); n],
            gu: vec![Input::zeros(); n],
            defect: f64::NAN,
            z: Vec::new(),
            y: Vec::new(),
            valid: false,
        }
    }

    /// Whether these are the steps at plan `z` with multipliers `y` (of the current solve).
    fn at(&self, z: &[f64], y: &[f64]) -> bool {
        self.valid && self.z == z && self.y == y[..self.y.len()]
    }
}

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

    /// [`Self::model_step`] with the products `(∂X⁺/∂X)ᵀ ȳ`, `(∂X⁺/∂U)ᵀ ȳ` of its Jacobians
    /// with `ybar` ([`step_substeps_vjp`]).
    fn model_step_vjp(&self, x: &State, u: &Input, ybar: &State) -> (State, State, Input) {
        step_substeps_vjp(
            self.settings.integrator,
            &self.it.model,
            x,
            u,
            &self.it.wrench,
            self.settings.dt,
            self.settings.substeps,
            ybar,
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
        self.ws.defect_lin = defect + self.linearize_obstacles();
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

    /// The data of the QP on the kept Jacobians `Ã = ja_kept`, `B̃ = jb_kept`
    /// ([`NmpcSettings::jacobian_reuse`](crate::NmpcSettings::jacobian_reuse)) at `self.it.z`,
    /// without the Jacobians at the iterate: one model step per stage with the vector–Jacobian
    /// products `A_kᵀλ_k`, `B_kᵀλ_k` of its Jacobians with the stage's defect multiplier. Fills
    /// the defects' ℓ1 norm `defect_lin`, `b_kept` (the defect rows' right-hand side
    /// `f − Ã_k X_k − B̃_k U_k`: the kept linearisation is exact at the iterate) and `q_kept`
    /// (`q − (A − Ã)ᵀλ` over the defect rows: its Lagrangian gradient at the iterate is the true
    /// one). The QP's `A` is left as it is, holding `Ã` (written by the [`Self::linearize`]
    /// the Jacobians were kept from), so [`Self::kkt_kept`] is the true KKT residual. The model
    /// steps come from `ws.adj` when they were taken at the iterate (by the Armijo test or the
    /// line search of the step that led here), else they are computed.
    pub(super) fn linearize_kept(&mut self) {
        if !self.ws.adj.at(&self.it.z, &self.it.y) {
            let mut adj = std::mem::take(&mut self.ws.adj);
            self.adjoint_steps(&self.it.z, &self.it.y, &mut adj);
            self.ws.adj = adj;
        }
        let lay = &self.st.lay;
        let ws = &mut self.ws;
        ws.q_kept.copy_from_slice(&self.qp.q);
        ws.b_kept.copy_from_slice(&self.qp.b);
        // `dst[i] += v[i]`.
        let add = |dst: &mut [f64], v: &[f64]| dst.iter_mut().zip(v).for_each(|(d, x)| *d += x);
        let z = &self.it.z;
        for k in 0..lay.n {
            let y = State::from_column_slice(&self.it.y[k * NX..(k + 1) * NX]);
            let (ak, bk) = (&ws.ja_kept[k], &ws.jb_kept[k]);
            let ou = lay.u(k);
            let u = Input::from_column_slice(&z[ou..ou + NU]);
            add(
                &mut ws.q_kept[ou..ou + NU],
                (bk.tr_mul(&y) - ws.adj.gu[k]).as_slice(),
            );
            let mut rhs = ws.adj.f[k] - bk * u;
            if k >= 1 {
                let ox = lay.x(k);
                let x = State::from_column_slice(&z[ox..ox + NX]);
                add(
                    &mut ws.q_kept[ox..ox + NX],
                    (ak.tr_mul(&y) - ws.adj.gx[k]).as_slice(),
                );
                rhs -= ak * x;
            }
            ws.b_kept[k * NX..(k + 1) * NX].copy_from_slice(rhs.as_slice());
        }
        ws.defect_lin = ws.adj.defect;
    }

    /// [`AdjointSteps`] at plan `z` with the defect multipliers of `y` (rows `12k..12k+12` for
    /// stage `k`), into `out`.
    pub(super) fn adjoint_steps(&self, z: &[f64], y: &[f64], out: &mut AdjointSteps) {
        let n = self.st.lay.n;
        let mut defect = 0.0;
        for k in 0..n {
            let x = self.xk(z, k);
            let u = self.uk(z, k);
            let yk = State::from_column_slice(&y[k * NX..(k + 1) * NX]);
            let (f, gx, gu) = self.model_step_vjp(&x, &u, &yk);
            defect += (f - self.xk(z, k + 1)).abs().sum();
            (out.f[k], out.gx[k], out.gu[k]) = (f, gx, gu);
        }
        out.defect = defect;
        out.z.clear();
        out.z.extend_from_slice(z);
        out.y.clear();
        out.y.extend_from_slice(&y[..n * NX]);
        out.valid = true;
    }
}
