//! A cascaded PID baseline controller.
//!
//! ```text
//! reference ──► position PID + feed-forward ──► a_des ──► thrust F, (φ_d, θ_d) ──►
//!     attitude PD (+ flat feed-forward) ──► (M_x, M_y, M_z) ──► mixer ──► U ∈ [u_min, u_max]⁴
//! ```
//!
//! 1. **Position loop** (inertial frame, z up): with `e = p_ref(t) − p`, `ė = v_ref(t) − v`,
//!    `a_des = a_ref(t + lead_s) + K_d∘(sat(K_p/K_d∘e) + ė) + K_i∘∫e dt`, where `sat` bounds the
//!    correction velocity per axis to `±max_correction_speed` — a plain PID
//!    `K_p∘e + K_d∘ė + K_i∘∫e` for small errors. The integral term `K_i∘∫e dt` is
//!    clamped per axis to `±integral_limit` and the integral is frozen while the previous output
//!    saturated (tilt limit, or collective thrust outside the rotor bounds; anti-windup).
//! 2. **Thrust and tilt**: the roll and pitch whose thrust direction is parallel to `a_des + g·ẑ`
//!    at the **measured** yaw ([`flat_roll_pitch`], the inversion of the seed's translational
//!    equations; the measured rather than the reference yaw, so that a yaw error does not tilt the
//!    thrust the wrong way), clamped to `±max_tilt`; thrust `F = m (a_des + g·ẑ)·d(φ, θ, ψ)`,
//!    the projection on the current thrust direction `d`.
//! 3. **Attitude loop** on the Euler angles (the seed's rotational equations are double
//!    integrators in them plus gyroscopic terms, which are cancelled):
//!    `φ̈_des = φ̈_ff + k_d (w_set + φ̇_ff − φ̇)` with the rate set-point
//!    `w_set = sqrt_law(φ_d − φ; k_p/k_d, A)` clamped to `±max_rate` (likewise θ, and ψ with the
//!    yaw gains and a wrapped error). The square-root law is linear, `(k_p/k_d)·err`, for small
//!    errors (so the loop is a plain PD `k_p (φ_d − φ) + k_d (φ̇_ff − φ̇)` there) and beyond
//!    `|err| > A/(k_p/k_d)²` is the speed from which the deceleration `A` stops exactly on target,
//!    where `A = authority_fraction ×` the angular acceleration the rotors can still produce
//!    around the current collective thrust. The feed-forward `(φ̇_ff, φ̈_ff)` are the time
//!    derivatives of the flat attitude of the reference itself (central differences of
//!    `flat_roll_pitch(a_ref(t))`), enabled by `attitude_feedforward`.
//! 4. **Mixer** ([`mix`]) with priorities: the collective thrust is kept, the roll/pitch moments
//!    are scaled down uniformly if needed to keep every rotor in `[u_min, u_max]`, then the yaw
//!    moment; a final clamp guarantees the bounds.
//!
//! # Tuning
//!
//! The attitude authority of the seed's vehicle is small: with `L = 0.25 m`, `I = 1.2 kg·m²` and
//! `U ≥ 0`, hover thrust leaves only about 2 rad/s² of roll or pitch acceleration. A linear
//! cascade therefore saturates its moments on large errors and falls into limit cycles, which is
//! why both loops bound their set-points (correction speed, square-root attitude law). The
//! defaults come from a grid search at the seed's `dt = 0.1 s` scoring settling time, the peak
//! and residual error after the 5 N step, and the worst tracking error when the plant's mass
//! (±20 %) or inertia (±30 %) differ from the controller's model. The attitude gains place the
//! discrete-time poles of the zero-order-hold double integrator at `|z| ≈ 0.47` per period.
//!
//! Measured (`cargo run --release -p quadnmpc-plant --example integrator_accuracy`, nominal
//! model, 30 s from `X(0) = 0`): spiral and figure-8 settle below 0.05 m at 7.8 s with about
//! 0.02 m steady tracking error; after the seed's 5 N step the peak error is 1.24 m.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::dynamics::{mix, Input, State, PHI, PHI_DOT, PSI, PSI_DOT, THETA, THETA_DOT};
use crate::error::{PlantError, Result};
use crate::params::QuadParams;
use crate::reference::{flat_roll_pitch, Reference};
use crate::sim::Controller;

/// Gains and limits of [`Pid`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PidGains {
    /// Horizontal (x, y) position proportional gain [1/s²]. Default 2.0.
    pub kp_xy: f64,
    /// Horizontal position integral gain [1/s³]. Default 0.6.
    pub ki_xy: f64,
    /// Horizontal velocity (derivative) gain [1/s]. Default 2.55.
    pub kd_xy: f64,
    /// Vertical (z) position proportional gain [1/s²]. Default 4.0.
    pub kp_z: f64,
    /// Vertical position integral gain [1/s³]. Default 1.0.
    pub ki_z: f64,
    /// Vertical velocity (derivative) gain [1/s]. Default 4.0.
    pub kd_z: f64,
    /// Bound on the position-correction velocity `(K_p/K_d)·e` added to the reference velocity,
    /// per axis [m/s]. Default 1.0. Large position errors are then closed at a bounded speed
    /// instead of building up velocities the tilt limit cannot brake (overshoot limit cycles).
    pub max_correction_speed: f64,
    /// Per-axis bound on the integral term `K_i∘∫e dt` of the commanded acceleration [m/s²].
    /// Default 4.0 (enough to cancel the seed's 5 N step on 2 kg, 2.5 m/s²).
    pub integral_limit: f64,
    /// Bound on the commanded roll and pitch [rad]. Default 0.5.
    pub max_tilt: f64,
    /// Roll/pitch attitude proportional gain [1/s²]. Default 36.0.
    pub kp_att: f64,
    /// Roll/pitch attitude rate gain [1/s]. Default 9.6.
    pub kd_att: f64,
    /// Bound on the attitude-rate set-point `(k_p/k_d)·(angle error)` of the attitude loop
    /// [rad/s]. Default 1.0. Keeps large attitude errors from saturating the small moment
    /// authority and overshooting (limit cycles).
    pub max_rate: f64,
    /// Share of the angular-acceleration authority left by the collective thrust that the
    /// attitude loop plans to decelerate with (square-root law beyond the linear zone) [-].
    /// Default 0.3; 0 disables the square-root law (plain PD).
    pub authority_fraction: f64,
    /// Yaw proportional gain [1/s²]. Default 36.0.
    pub kp_yaw: f64,
    /// Yaw rate gain [1/s]. Default 9.6.
    pub kd_yaw: f64,
    /// Look-ahead of the reference acceleration and attitude feed-forward [s]. Default 0.0
    /// (a gain sweep on the seed's tasks found no benefit from a look-ahead).
    pub lead_s: f64,
    /// Feed-forward of the reference's flat attitude rates and accelerations. Default true.
    pub attitude_feedforward: bool,
    /// Lower rotor input bound [rad²/s²]. Default 0.0 (the seed's `U_min`).
    pub u_min: f64,
    /// Upper rotor input bound [rad²/s²]. Default 100.0 (the seed's `U_max`).
    pub u_max: f64,
}

impl Default for PidGains {
    fn default() -> Self {
        Self {
            kp_xy: 2.0,
            ki_xy: 0.6,
            kd_xy: 2.55,
            kp_z: 4.0,
            ki_z: 1.0,
            kd_z: 4.0,
            max_correction_speed: 1.0,
            integral_limit: 4.0,
            max_tilt: 0.5,
            kp_att: 36.0,
            kd_att: 9.6,
            max_rate: 1.0,
            authority_fraction: 0.3,
            kp_yaw: 36.0,
            kd_yaw: 9.6,
            lead_s: 0.0,
            attitude_feedforward: true,
            u_min: 0.0,
            u_max: 100.0,
        }
    }
}

impl PidGains {
    /// Check the gains: all finite and `≥ 0`; `max_tilt ∈ (0, π/2)`; `u_min < u_max`.
    ///
    /// ```
    /// use quadnmpc_plant::pid::PidGains;
    /// assert!(PidGains::default().validate().is_ok());
    /// assert!(PidGains { max_tilt: 2.0, ..Default::default() }.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<()> {
        let non_negative = [
            ("kp_xy", self.kp_xy),
            ("ki_xy", self.ki_xy),
            ("kd_xy", self.kd_xy),
            ("kp_z", self.kp_z),
            ("ki_z", self.ki_z),
            ("kd_z", self.kd_z),
            ("max_correction_speed", self.max_correction_speed),
            ("integral_limit", self.integral_limit),
            ("kp_att", self.kp_att),
            ("kd_att", self.kd_att),
            ("kp_yaw", self.kp_yaw),
            ("kd_yaw", self.kd_yaw),
            ("lead_s", self.lead_s),
            ("max_rate", self.max_rate),
            ("authority_fraction", self.authority_fraction),
        ];
        for (name, value) in non_negative {
            if !value.is_finite() || value < 0.0 {
                return Err(PlantError::InvalidParameter {
                    name,
                    value,
                    reason: "must be finite and >= 0",
                });
            }
        }
        if !(self.max_tilt > 0.0 && self.max_tilt < std::f64::consts::FRAC_PI_2) {
            return Err(PlantError::InvalidParameter {
                name: "max_tilt",
                value: self.max_tilt,
                reason: "must be in (0, pi/2)",
            });
        }
        if !self.u_min.is_finite() {
            return Err(PlantError::InvalidParameter {
                name: "u_min",
                value: self.u_min,
                reason: "must be finite",
            });
        }
        if !self.u_max.is_finite() || self.u_max <= self.u_min {
            return Err(PlantError::InvalidParameter {
                name: "u_max",
                value: self.u_max,
                reason: "must be finite and > u_min",
            });
        }
        Ok(())
    }
}

/// Cascaded PID controller (see the [module docs](self)); implements [`Controller`] as `"pid"`.
///
/// ```
/// use nalgebra::Vector3;
/// use quadnmpc_plant::pid::Pid;
/// use quadnmpc_plant::sim::Controller;
/// use quadnmpc_plant::{Reference, State};
/// let mut pid = Pid::default();
/// let hover = Reference::hover(Vector3::zeros(), 0.0);
/// let u = pid.control(0.0, &State::zeros(), &hover)?;
/// // At the hover reference the PID commands the hover input on every rotor.
/// approx::assert_abs_diff_eq!(u, quadnmpc_plant::Input::repeat(4.905), epsilon = 1e-9);
/// # Ok::<(), quadnmpc_plant::PlantError>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pid {
    params: QuadParams,
    gains: PidGains,
    /// Position integral `∫e dt` [m·s].
    integral: Vector3<f64>,
    /// Time of the previous call [s].
    last_t: Option<f64>,
    /// Whether the previous output saturated (freezes the integral).
    saturated: bool,
}

impl Default for Pid {
    fn default() -> Self {
        Self {
            params: QuadParams::default(),
            gains: PidGains::default(),
            integral: Vector3::zeros(),
            last_t: None,
            saturated: false,
        }
    }
}

/// Step of the central differences behind the attitude feed-forward [s].
const FF_STEP: f64 = 1e-3;

impl Pid {
    /// A PID for a vehicle with `params` (its model: mass, inertias, mixer) and `gains`, both
    /// validated.
    ///
    /// ```
    /// use quadnmpc_plant::{Pid, PidGains, QuadParams};
    /// let pid = Pid::new(QuadParams::default(), PidGains { kp_xy: 1.5, ..PidGains::default() })?;
    /// approx::assert_abs_diff_eq!(pid.gains().kp_xy, 1.5, epsilon = 0.0);
    /// assert!(Pid::new(QuadParams::default(), PidGains { u_max: -1.0, ..PidGains::default() })
    ///     .is_err());
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn new(params: QuadParams, gains: PidGains) -> Result<Self> {
        params.validate()?;
        gains.validate()?;
        Ok(Self {
            params,
            gains,
            ..Self::default()
        })
    }

    /// The model parameters the controller assumes.
    pub fn params(&self) -> &QuadParams {
        &self.params
    }

    /// The gains.
    pub fn gains(&self) -> &PidGains {
        &self.gains
    }

    /// The current position integral `∫e dt` [m·s].
    pub fn integral(&self) -> Vector3<f64> {
        self.integral
    }

    /// Flat roll and pitch of the reference alone at `t` [rad].
    fn flat_attitude(&self, reference: &Reference, t: f64) -> (f64, f64) {
        let s = reference.sample(t);
        flat_roll_pitch(&s.acceleration, s.yaw, self.params.gravity)
    }

    /// Feed-forward `(rates, accelerations)` of `(φ, θ, ψ)` of the reference at `t`.
    fn attitude_feedforward(&self, reference: &Reference, t: f64) -> ([f64; 3], [f64; 3]) {
        let h = FF_STEP;
        let (pm, tm) = self.flat_attitude(reference, t - h);
        let (p0, t0) = self.flat_attitude(reference, t);
        let (pp, tp) = self.flat_attitude(reference, t + h);
        let (ym, y0, yp) = (
            reference.sample(t - h).yaw,
            reference.sample(t).yaw,
            reference.sample(t + h).yaw,
        );
        let rate = |m: f64, p: f64| (p - m) / (2.0 * h);
        let acc = |m: f64, c: f64, p: f64| (p - 2.0 * c + m) / (h * h);
        (
            [rate(pm, pp), rate(tm, tp), rate(ym, yp)],
            [acc(pm, p0, pp), acc(tm, t0, tp), acc(ym, y0, yp)],
        )
    }

    /// Distribute thrust and moments to the rotors with priorities (thrust, roll/pitch, yaw);
    /// returns the input and whether the collective thrust had to be clamped.
    fn mix_bounded(&self, thrust: f64, mx: f64, my: f64, mz: f64) -> (Input, bool) {
        let (lo, hi) = (self.gains.u_min, self.gains.u_max);
        let base_raw = mix(&self.params, thrust, 0.0, 0.0, 0.0);
        let base = base_raw.map(|v| v.clamp(lo, hi));
        let saturated = base != base_raw;
        let rp = mix(&self.params, 0.0, mx, my, 0.0);
        let yaw = mix(&self.params, 0.0, 0.0, 0.0, mz);
        // Largest λ ∈ [0, 1] with lo ≤ b + λ d ≤ hi for every rotor.
        let scale = |b: &Input, d: &Input| {
            let mut lambda: f64 = 1.0;
            for i in 0..4 {
                if d[i] > 0.0 {
                    lambda = lambda.min((hi - b[i]) / d[i]);
                } else if d[i] < 0.0 {
                    lambda = lambda.min((lo - b[i]) / d[i]);
                }
            }
            lambda.clamp(0.0, 1.0)
        };
        let l_rp = scale(&base, &rp);
        let with_rp = base + rp * l_rp;
        let l_yaw = scale(&with_rp, &yaw);
        let u = (with_rp + yaw * l_yaw).map(|v| v.clamp(lo, hi));
        (u, saturated)
    }
}

/// Rate set-point [1/s·unit] that closes `err` with gain `k` [1/s] near zero and, beyond the
/// linear zone `|err| > a/k²`, at the speed from which a constant deceleration `a` stops exactly
/// at zero: `sign(err)·sqrt(2a(|err| − a/(2k²)))` (continuous in value and slope). With `a ≤ 0`
/// the law is linear.
fn sqrt_controller(err: f64, k: f64, a: f64) -> f64 {
    if a <= 0.0 || k <= 0.0 {
        return k * err;
    }
    let linear = a / (k * k);
    if err.abs() <= linear {
        k * err
    } else {
        err.signum() * (2.0 * a * (err.abs() - 0.5 * linear)).sqrt()
    }
}

/// Wrap an angle to `(−π, π]` [rad].
fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let r = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    if r <= -std::f64::consts::PI {
        r + two_pi
    } else {
        r
    }
}

impl Controller for Pid {
    fn name(&self) -> String {
        "pid".to_string()
    }

    fn reset(&mut self) {
        self.integral = Vector3::zeros();
        self.last_t = None;
        self.saturated = false;
    }

    fn control(&mut self, t: f64, state: &State, reference: &Reference) -> Result<Input> {
        if !t.is_finite() {
            return Err(PlantError::NonFinite {
                name: "t",
                index: 0,
            });
        }
        crate::error::ensure_finite("state", state.as_slice())?;
        let g = &self.gains;
        let p = &self.params;

        // 1. Position loop.
        let s = reference.sample(t);
        let a_ff = reference.sample(t + g.lead_s).acceleration;
        let pos = state.fixed_rows::<3>(0).into_owned();
        let vel = state.fixed_rows::<3>(6).into_owned();
        let e = s.position - pos;
        let ev = s.velocity - vel;
        let dt = self.last_t.map_or(0.0, |t0| (t - t0).max(0.0));
        self.last_t = Some(t);
        let kp = Vector3::new(g.kp_xy, g.kp_xy, g.kp_z);
        let ki = Vector3::new(g.ki_xy, g.ki_xy, g.ki_z);
        let kd = Vector3::new(g.kd_xy, g.kd_xy, g.kd_z);
        if !self.saturated {
            // Integrate, then clamp the integral's contribution ki·I to ±integral_limit.
            let next = self.integral + e * dt;
            for i in 0..3 {
                self.integral[i] = if ki[i] > 0.0 {
                    let lim = g.integral_limit / ki[i];
                    next[i].clamp(-lim, lim)
                } else {
                    0.0
                };
            }
        }
        // PD as P-position → bounded velocity correction → P-velocity; identical to
        // `kp·e + kd·ė` while |kp/kd · e| ≤ max_correction_speed on every axis.
        let mut a_des = a_ff + ki.component_mul(&self.integral);
        for i in 0..3 {
            a_des[i] += if kd[i] > 0.0 {
                let v_corr =
                    (kp[i] / kd[i] * e[i]).clamp(-g.max_correction_speed, g.max_correction_speed);
                kd[i] * (v_corr + ev[i])
            } else {
                kp[i] * e[i]
            };
        }

        // 2. Thrust and tilt.
        let (phi_raw, theta_raw) = flat_roll_pitch(&a_des, state[PSI], p.gravity);
        let phi_d = phi_raw.clamp(-g.max_tilt, g.max_tilt);
        let theta_d = theta_raw.clamp(-g.max_tilt, g.max_tilt);
        let mut saturated = phi_d != phi_raw || theta_d != theta_raw;
        let (sphi, cphi) = state[PHI].sin_cos();
        let (sth, cth) = state[THETA].sin_cos();
        let (spsi, cpsi) = state[PSI].sin_cos();
        let d = Vector3::new(
            cphi * sth * cpsi + sphi * spsi,
            cphi * sth * spsi - sphi * cpsi,
            cphi * cth,
        );
        let thrust_vec = (a_des + Vector3::new(0.0, 0.0, p.gravity)) * p.mass;
        let thrust = thrust_vec.dot(&d).max(0.0);

        // 3. Attitude loop.
        let (rate_ff, acc_ff) = if g.attitude_feedforward {
            self.attitude_feedforward(reference, t + g.lead_s)
        } else {
            ([0.0; 3], [0.0; 3])
        };
        let (pd, qd, rd) = (state[PHI_DOT], state[THETA_DOT], state[PSI_DOT]);
        // Angular-acceleration authority left by the collective thrust (rotors at base ± margin).
        let base = (thrust / (4.0 * p.thrust_coeff)).clamp(g.u_min, g.u_max);
        let margin = (base - g.u_min).min(g.u_max - base).max(0.0);
        let share = g.authority_fraction;
        let auth_roll = share * 2.0 * p.arm_length * p.thrust_coeff * margin / p.ixx;
        let auth_pitch = share * 2.0 * p.arm_length * p.thrust_coeff * margin / p.iyy;
        let auth_yaw = share * 4.0 * p.drag_coeff * margin / p.izz;
        // PD written as P-angle → rate set-point → P-rate; the set-point follows the square-root
        // law (bounded deceleration `auth`) beyond the linear zone and is clamped to ±max_rate,
        // so it is exactly `kp·e + kd·(ω_ff − ω)` for small errors.
        let pd_law = |kp: f64, kd: f64, err: f64, w_ff: f64, a_ff: f64, w: f64, auth: f64| {
            if kd > 0.0 {
                let w_set = sqrt_controller(err, kp / kd, auth).clamp(-g.max_rate, g.max_rate);
                a_ff + kd * (w_set + w_ff - w)
            } else {
                a_ff + kp * err
            }
        };
        let acc_phi = pd_law(
            g.kp_att,
            g.kd_att,
            phi_d - state[PHI],
            rate_ff[0],
            acc_ff[0],
            pd,
            auth_roll,
        );
        let acc_theta = pd_law(
            g.kp_att,
            g.kd_att,
            theta_d - state[THETA],
            rate_ff[1],
            acc_ff[1],
            qd,
            auth_pitch,
        );
        let yaw_err = wrap_angle(s.yaw - state[PSI]);
        let acc_psi = pd_law(
            g.kp_yaw, g.kd_yaw, yaw_err, rate_ff[2], acc_ff[2], rd, auth_yaw,
        );
        let mx = p.ixx * acc_phi - qd * rd * (p.iyy - p.izz);
        let my = p.iyy * acc_theta - pd * rd * (p.izz - p.ixx);
        let mz = p.izz * acc_psi - pd * qd * (p.ixx - p.iyy);

        // 4. Mixer.
        let (u, mix_saturated) = self.mix_bounded(thrust, mx, my, mz);
        saturated |= mix_saturated;
        self.saturated = saturated;
        Ok(u)
    }
}
