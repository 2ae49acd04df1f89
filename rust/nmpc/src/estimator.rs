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
//! saturated per component. Model errors that act like a constant wrench (e.g. Euler vs RK4) are
//! absorbed too, which is what makes the tracking offset-free.
//!
//! # Input gains ([`EstimatorSettings::estimate_input_gains`])
//!
//! A wrong mass, inertia or rotor coefficient is not a constant wrench: its wrench equivalent
//! is proportional to the input (`(m/m_true − 1)·F_z·n` for the mass), so the estimate above
//! follows the last input with a one-step delay, and during large input swings it feeds the
//! controller a fictitious wrench of the size of its own last command (measured in
//! `rust/nmpc/ABLATION.md`, "Model mismatch": with I_x = I_y 30 % heavier than the model the
//! torque estimate reaches 1.2 N·m after the first step and the tuned preset diverges). With
//! this option the observer also estimates four input-gain factors
//! `k = [k_T, k_x, k_y, k_z]` — thrust over mass and the three moments over inertia, relative to
//! the model — and predicts with the parameters `m/k_T, I_x/k_x, I_y/k_y, I_z/k_z`
//! ([`DisturbanceEstimator::model_params`]). The parameters `θ = [k, F, τ]` are random walks
//! and are estimated by a Kalman filter on the velocity and rate parts of the one-step
//! prediction error (measurement Jacobian by forward differences of the prediction, unit
//! measurement noise in m/s² and rad/s²); the wrench's process noise is chosen so that a
//! scalar filter on it alone would have the steady-state gain `L`, and the gains' process noise
//! is [`EstimatorSettings::input_gain_step_std`].

use nalgebra::{SMatrix, SVector, Vector3};
use quadnmpc_plant::dynamics::{PHI_DOT, X_DOT};
use quadnmpc_plant::{step_substeps, Input, Integrator, QuadParams, State, Wrench};

use crate::settings::EstimatorSettings;

/// Constant-wrench disturbance observer (see the [module docs](self)).
///
/// ```
/// use quadnmpc_nmpc::estimator::DisturbanceEstimator;
/// use quadnmpc_nmpc::EstimatorSettings;
/// use quadnmpc_plant::{Input, Integrator, Plant, QuadParams, State, Wrench};
/// use nalgebra::{SMatrix, SVector, Vector3};
/// let p = QuadParams::default();
/// let mut est = DisturbanceEstimator::new(EstimatorSettings { enabled: true, gain: 1.0,
///     ..Default::default() });
/// let u = Input::repeat(p.hover_input());
/// let w = Wrench::from_force(Vector3::new(5.0, 0.0, 0.0));
/// let x1 = Plant::default().step(&State::zeros(), &u, 0.1, &w);
/// let d = est.update(&p, Integrator::Rk4, 4, &State::zeros(), &u, &x1, 0.1);
/// approx::assert_abs_diff_eq!(d.force.x, 5.0, epsilon = 1e-9);
/// ```
///
/// It serializes whole (settings, estimate, input gains and covariance), so that an env that
/// observes its estimate (the env crate's `EnvConfig::estimator`) saves and restores it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DisturbanceEstimator {
    settings: EstimatorSettings,
    estimate: Wrench,
    /// Input-gain factors `[k_T, k_x, k_y, k_z]` [-] (all 1 unless `estimate_input_gains`).
    gains: [f64; 4],
    /// Covariance of `θ = [k, F, τ]` of the Kalman filter (input-gain mode only).
    cov: Cov,
}

/// Number of parameters `θ = [k_T, k_x, k_y, k_z, F_x/m, F_y/m, F_z/m, τ_x/I_x, τ_y/I_y, τ_z/I_z]`
/// (nominal mass and inertias).
const NP: usize = 10;
/// Number of measured components (velocity and Euler-rate parts of the prediction error).
const NM: usize = 6;
type Cov = SMatrix<f64, NP, NP>;

/// Serializable memory of a [`DisturbanceEstimator`] (for saved controller states).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EstimatorMemory {
    /// Input-gain factors `[k_T, k_x, k_y, k_z]` [-].
    pub gains: [f64; 4],
    /// Row-major covariance of `θ = [k, F, τ]` (100 values; empty: the initial one).
    pub covariance: Vec<f64>,
}

impl DisturbanceEstimator {
    /// A new observer with a zero estimate.
    pub fn new(settings: EstimatorSettings) -> Self {
        let cov = Self::initial_cov(&settings);
        Self {
            settings,
            estimate: Wrench::ZERO,
            gains: [1.0; 4],
            cov,
        }
    }

    /// Per-update process noise of `θ = [k, F/m, τ/I]` (wrench normalised by the nominal mass and
    /// inertias, so its Jacobian is about 1): the wrench's is that of a scalar random walk whose
    /// filter with unit measurement noise has the steady-state gain `L`.
    fn process_noise(settings: &EstimatorSettings) -> [f64; NP] {
        let l = settings.gain.min(0.99);
        // Scalar random walk, unit measurement noise, steady-state gain l: q·H² = l²/(1 − l).
        let q_w = l * l / (1.0 - l);
        let q_k = settings.input_gain_step_std.powi(2);
        let q_tau = if settings.estimate_torque { q_w } else { 0.0 };
        [q_k, q_k, q_k, q_k, q_w, q_w, q_w, q_tau, q_tau, q_tau]
    }

    /// Initial covariance: the gains' prior (±0.3, one standard deviation) and the wrench's
    /// steady-state posterior (normalised as in [`Self::process_noise`]).
    fn initial_cov(settings: &EstimatorSettings) -> Cov {
        let l = settings.gain.min(0.99);
        let p_w = l; // posterior of the scalar filter: (1 − l)·l/(1 − l)
        let p_tau = if settings.estimate_torque { p_w } else { 0.0 };
        let d = [0.09, 0.09, 0.09, 0.09, p_w, p_w, p_w, p_tau, p_tau, p_tau];
        Cov::from_diagonal(&SVector::<f64, NP>::from(d))
    }

    /// The settings it was built with.
    pub fn settings(&self) -> &EstimatorSettings {
        &self.settings
    }

    /// Current input-gain factors `[k_T, k_x, k_y, k_z]` [-] (all 1 unless
    /// [`EstimatorSettings::estimate_input_gains`]).
    pub fn input_gains(&self) -> [f64; 4] {
        self.gains
    }

    /// The parameters the prediction model uses: `nominal` with mass and inertias divided by the
    /// input-gain factors (`nominal` itself when they are 1).
    ///
    /// ```
    /// use quadnmpc_nmpc::estimator::DisturbanceEstimator;
    /// use quadnmpc_nmpc::EstimatorSettings;
    /// use quadnmpc_plant::{Input, Integrator, Plant, QuadParams, State, Wrench};
    /// let model = QuadParams::default();
    /// let mut est = DisturbanceEstimator::new(EstimatorSettings { enabled: true,
    ///     estimate_input_gains: true, ..Default::default() });
    /// assert_eq!(est.model_params(&model), model);
    /// // A plant 25 % lighter than the model, climbing at twice the hover thrust.
    /// let plant = Plant::new(QuadParams { mass: 1.5, ..model }, 8)?;
    /// let u = Input::repeat(2.0 * model.hover_input());
    /// let x1 = plant.step(&State::zeros(), &u, 0.1, &Wrench::ZERO);
    /// est.update(&model, Integrator::Rk4, 1, &State::zeros(), &u, &x1, 0.1);
    /// // After one step most of the error is in the thrust gain (k_T → 2/1.5), not in a force.
    /// assert!((est.model_params(&model).mass - 1.5).abs() < 0.1);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn model_params(&self, nominal: &QuadParams) -> QuadParams {
        let [kt, kx, ky, kz] = self.gains;
        QuadParams {
            mass: nominal.mass / kt,
            ixx: nominal.ixx / kx,
            iyy: nominal.iyy / ky,
            izz: nominal.izz / kz,
            ..*nominal
        }
    }

    /// Snapshot of the filter's memory beyond the wrench estimate.
    pub fn memory(&self) -> EstimatorMemory {
        EstimatorMemory {
            gains: self.gains,
            covariance: self.cov.transpose().iter().copied().collect(),
        }
    }

    /// Restore a [`Self::memory`] snapshot; invalid values (non-finite, wrong size, gains out of
    /// range) restore the initial gains and covariance instead.
    ///
    /// ```
    /// use quadnmpc_nmpc::estimator::{DisturbanceEstimator, EstimatorMemory};
    /// let mut est = DisturbanceEstimator::new(Default::default());
    /// let mut m = est.memory();
    /// m.gains = [1.2, 0.9, 0.9, 1.0];
    /// est.set_memory(&m);
    /// assert_eq!(est.input_gains(), [1.2, 0.9, 0.9, 1.0]);
    /// est.set_memory(&EstimatorMemory { gains: [f64::NAN; 4], covariance: vec![] });
    /// assert_eq!(est.input_gains(), [1.0; 4]);
    /// ```
    pub fn set_memory(&mut self, m: &EstimatorMemory) {
        let kmax = self.settings.input_gain_max;
        let ok_gains = m
            .gains
            .iter()
            .all(|k| k.is_finite() && (1.0 / kmax..=kmax).contains(k));
        let ok_cov = m.covariance.len() == NP * NP && m.covariance.iter().all(|v| v.is_finite());
        if ok_gains && ok_cov {
            self.gains = m.gains;
            self.cov = Cov::from_row_slice(&m.covariance);
        } else {
            self.gains = [1.0; 4];
            self.cov = Self::initial_cov(&self.settings);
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
        self.gains = [1.0; 4];
        self.cov = Self::initial_cov(&self.settings);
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
        if self.settings.estimate_input_gains {
            self.update_with_gains(params, integrator, substeps, x_prev, u, x_now, h);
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

    /// The Kalman update of `θ = [k, F, τ]` (see the [module docs](self)).
    #[allow(clippy::too_many_arguments)]
    fn update_with_gains(
        &mut self,
        nominal: &QuadParams,
        integrator: Integrator,
        substeps: usize,
        x_prev: &State,
        u: &Input,
        x_now: &State,
        h: f64,
    ) {
        let theta = self.theta(nominal);
        let predict = |th: &SVector<f64, NP>| -> SVector<f64, NM> {
            let (p, w) = Self::split(nominal, th);
            let x = step_substeps(integrator, &p, x_prev, u, &w, h, substeps);
            let mut m = SVector::<f64, NM>::zeros();
            for i in 0..3 {
                m[i] = x[X_DOT + i] / h;
                m[3 + i] = x[PHI_DOT + i] / h;
            }
            m
        };
        let base = predict(&theta);
        let mut meas = SVector::<f64, NM>::zeros();
        for i in 0..3 {
            meas[i] = x_now[X_DOT + i] / h;
            meas[3 + i] = x_now[PHI_DOT + i] / h;
        }
        let y = meas - base;
        // Measurement Jacobian by forward differences (columns with zero variance are skipped:
        // the torque when it is not estimated).
        let q = Self::process_noise(&self.settings);
        let mut jac = SMatrix::<f64, NM, NP>::zeros();
        for j in 0..NP {
            if q[j] == 0.0 && self.cov[(j, j)] == 0.0 {
                continue;
            }
            let step = if j < 4 {
                1e-6
            } else {
                1e-6 * (1.0 + theta[j].abs())
            };
            let mut th = theta;
            th[j] += step;
            let col = (predict(&th) - base) / step;
            jac.set_column(j, &col);
        }
        let mut prior = self.cov;
        for (j, qj) in q.iter().enumerate() {
            prior[(j, j)] += qj;
        }
        let s = jac * prior * jac.transpose() + SMatrix::<f64, NM, NM>::identity();
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let k = prior * jac.transpose() * s_inv;
        let next = theta + k * y;
        let ikh = Cov::identity() - k * jac;
        let cov = ikh * prior * ikh.transpose() + k * k.transpose();
        if !(next.iter().all(|v| v.is_finite()) && cov.iter().all(|v| v.is_finite())) {
            return;
        }
        self.cov = (cov + cov.transpose()) * 0.5;
        let kmax = self.settings.input_gain_max;
        for (g, v) in self.gains.iter_mut().zip(next.iter()) {
            *g = v.clamp(1.0 / kmax, kmax);
        }
        let (fmax, tmax) = (self.settings.max_force, self.settings.max_torque);
        let (_, mut w) = Self::split(nominal, &next);
        w.force = w.force.map(|f| f.clamp(-fmax, fmax));
        w.torque = if self.settings.estimate_torque {
            w.torque.map(|t| t.clamp(-tmax, tmax))
        } else {
            Vector3::zeros()
        };
        self.estimate = w;
    }

    /// `θ` of the current estimate, the wrench normalised by the nominal mass and inertias.
    fn theta(&self, nominal: &QuadParams) -> SVector<f64, NP> {
        let inertia = [nominal.ixx, nominal.iyy, nominal.izz];
        let mut th = SVector::<f64, NP>::zeros();
        for i in 0..4 {
            th[i] = self.gains[i];
        }
        for i in 0..3 {
            th[4 + i] = self.estimate.force[i] / nominal.mass;
            th[7 + i] = self.estimate.torque[i] / inertia[i];
        }
        th
    }

    /// The model parameters and wrench of `θ`.
    fn split(nominal: &QuadParams, th: &SVector<f64, NP>) -> (QuadParams, Wrench) {
        let p = QuadParams {
            mass: nominal.mass / th[0],
            ixx: nominal.ixx / th[1],
            iyy: nominal.iyy / th[2],
            izz: nominal.izz / th[3],
            ..*nominal
        };
        let w = Wrench {
            force: Vector3::new(th[4], th[5], th[6]) * nominal.mass,
            torque: Vector3::new(
                th[7] * nominal.ixx,
                th[8] * nominal.iyy,
                th[9] * nominal.izz,
            ),
        };
        (p, w)
    }
}
