//! Offset-free tracking: a disturbance observer for a constant external wrench.
//!
//! The prediction model is augmented with a constant wrench `d = [F (inertial) [N], τ (body)
//! [N·m]]`, `ḋ = 0`. After the input `U` was held over `h` seconds from `X_prev`, the observer
//! predicts `X̂ = f_h(X_prev, U, d̂)` and compares it with the measured `X`. In the seed's model
//! the force enters the velocity rates additively (`v̇ += F/m`) and the torque the Euler-angle
//! accelerations (`ω̇ += τ/I`), so the velocity and rate parts of the prediction error are exactly
//! `h·ΔF/m` and `h·Δτ/I` (up to the tiny gyroscopic coupling). The update is
//!
//! `F̂ ← F̂ + L·m·(v − v̂)/h`,  `τ̂ ← τ̂ + L·I·(ω − ω̂)/h`,
//!
//! a steady-state Kalman filter on the augmented state with gain `L` ∈ (0, 1] (1 = deadbeat),
//! saturated per component. Model errors that act like a constant wrench (e.g. Euler vs RK4, a
//! wrong mass) are absorbed too, which is what makes the tracking offset-free.

use nalgebra::Vector3;
use quadnmpc_plant::dynamics::{PHI_DOT, X_DOT};
use quadnmpc_plant::{step_substeps, Input, Integrator, QuadParams, State, Wrench};

use crate::settings::EstimatorSettings;

/// Constant-wrench disturbance observer (see the [module docs](self)).
///
/// ```
/// use quadnmpc_nmpc::estimator::DisturbanceEstimator;
/// use quadnmpc_nmpc::EstimatorSettings;
/// use quadnmpc_plant::{Input, Integrator, Plant, QuadParams, State, Wrench};
/// use nalgebra::Vector3;
/// let p = QuadParams::default();
/// let mut est = DisturbanceEstimator::new(EstimatorSettings { enabled: true, gain: 1.0,
///     ..Default::default() });
/// let u = Input::repeat(p.hover_input());
/// let w = Wrench::from_force(Vector3::new(5.0, 0.0, 0.0));
/// let x1 = Plant::default().step(&State::zeros(), &u, 0.1, &w);
/// let d = est.update(&p, Integrator::Rk4, 4, &State::zeros(), &u, &x1, 0.1);
/// approx::assert_abs_diff_eq!(d.force.x, 5.0, epsilon = 1e-9);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct DisturbanceEstimator {
    settings: EstimatorSettings,
    estimate: Wrench,
}

impl DisturbanceEstimator {
    /// A new observer with a zero estimate.
    pub fn new(settings: EstimatorSettings) -> Self {
        Self {
            settings,
            estimate: Wrench::ZERO,
        }
    }

    /// Current estimate: force [N] (inertial frame, z up) and torque [N·m] (body axes).
    pub fn estimate(&self) -> Wrench {
        self.estimate
    }

    /// Overwrite the estimate (e.g. from an external observer); non-finite values reset it to 0.
    pub fn set_estimate(&mut self, w: Wrench) {
        self.estimate = if w.is_finite() { w } else { Wrench::ZERO };
    }

    /// Reset the estimate to zero.
    pub fn reset(&mut self) {
        self.estimate = Wrench::ZERO;
    }

    /// One observer update after `u` was held for `h` [s] from `x_prev`, reaching `x_now`; the
    /// prediction uses `integrator` with `substeps` substeps. Returns the new estimate. Invalid
    /// data (non-finite, `h ≤ 0`) leaves the estimate unchanged.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        params: &QuadParams,
        integrator: Integrator,
        substeps: usize,
        x_prev: &State,
        u: &Input,
        x_now: &State,
        h: f64,
    ) -> Wrench {
        let finite = x_prev
            .iter()
            .chain(u.iter())
            .chain(x_now.iter())
            .all(|v| v.is_finite());
        if !(finite && h > 0.0 && h.is_finite()) {
            return self.estimate;
        }
        let pred = step_substeps(integrator, params, x_prev, u, &self.estimate, h, substeps);
        let e = x_now - pred;
        let l = self.settings.gain;
        let fmax = self.settings.max_force;
        let mut force = self.estimate.force;
        for i in 0..3 {
            let innov = params.mass * e[X_DOT + i] / h;
            force[i] = (force[i] + l * innov).clamp(-fmax, fmax);
        }
        let mut torque = self.estimate.torque;
        if self.settings.estimate_torque {
            let inertia = [params.ixx, params.iyy, params.izz];
            let tmax = self.settings.max_torque;
            for i in 0..3 {
                let innov = inertia[i] * e[PHI_DOT + i] / h;
                torque[i] = (torque[i] + l * innov).clamp(-tmax, tmax);
            }
        } else {
            torque = Vector3::zeros();
        }
        let next = Wrench { force, torque };
        if next.is_finite() {
            self.estimate = next;
        }
        self.estimate
    }
}
