//! Closed-loop simulation: a [`Controller`] flying a [`Plant`] along a [`Reference`].
//!
//! # Timing (zero-order hold)
//!
//! With `K = round(duration / dt)` control periods and `t_k = k·dt`:
//!
//! 1. `U_k = controller.control(t_k, X_k + v_k, reference)` (wall time measured with
//!    [`std::time::Instant`]), `v_k` the measurement noise (zero unless
//!    [`SimConfig::measurement_noise`] is set);
//! 2. the external wrench is **sampled at the start of the period**, `w_k = disturbance(t_k)`
//!    (with a [`TIME_TOL`] look-ahead, so a step scheduled on a grid time takes effect at that
//!    sample despite rounding of `k·dt`);
//! 3. `X_{k+1} = plant.step(X_k, U_k, dt, w_k)` — `U_k` and `w_k` held over `[t_k, t_{k+1})`.
//!
//! The result holds `K + 1` states (`t_0 … t_K`) and `K` inputs. Inputs are **not** clamped here
//! (a controller's bound violations stay measurable), but a non-finite input is an error. If the
//! state becomes non-finite the run stops early: the result is truncated to the finite states
//! (the input that produced the non-finite state is dropped) and `diverged = true`.
//!
//! # Who implements [`Controller`]
//!
//! [`crate::pid::Pid`] (this crate) and the NMPC of `quadnmpc-nmpc`.

use std::time::Instant;

use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::rand_core::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::disturbance::Disturbance;
use crate::dynamics::{Input, State, Wrench, NU, NX};
use crate::error::{PlantError, Result};
use crate::metrics::{max_error_from, position_errors, Metrics, MetricsConfig, TIME_TOL};
use crate::plant::Plant;
use crate::reference::{AttitudeRef, Reference};

/// Largest number of control periods [`simulate`] accepts (guards against huge allocations).
pub const MAX_SIM_STEPS: usize = 10_000_000;

/// A feedback law `U = κ(t, X, reference)`, called once per control period.
pub trait Controller {
    /// Name used in tables and JSON, e.g. "pid", "nmpc-paper".
    fn name(&self) -> String;
    /// Called once before a simulation starts (clear integrators, warm starts, estimators).
    fn reset(&mut self);
    /// Input for the measured `state` at time `t` [s]. `reference` may be sampled ahead.
    fn control(&mut self, t: f64, state: &State, reference: &Reference) -> Result<Input>;
    /// Diagnostics of the last `control` call (default: none).
    fn last_info(&self) -> ControlInfo {
        ControlInfo::default()
    }
}

/// Diagnostics of one [`Controller::control`] call (all zero / false for a PID).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ControlInfo {
    /// Outer (e.g. SQP) iterations.
    pub iterations: u32,
    /// Total inner (QP solver) iterations.
    pub qp_iterations: u32,
    /// `true` if the controller fell back to a backup input (e.g. the shifted previous plan).
    pub fallback: bool,
    /// `true` if the solver met its convergence criterion.
    pub converged: bool,
}

/// Settings of [`simulate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Simulated time [s]. Default 30.0 (the seed's runs).
    pub duration: f64,
    /// Control period `dt` [s]; the plant integrates each period with its own substeps.
    /// Default 0.1 (the seed's sampling time `T`).
    pub dt: f64,
    /// Initial state `X(0)`. Default zeros (the seed's `X(0) = 0`).
    pub initial_state: State,
    /// External wrench schedule. Default none.
    pub disturbance: Disturbance,
    /// Metrics settings. Default [`MetricsConfig::default`]; its `disturbance_onset` is taken from
    /// `disturbance` by [`SimResult::metrics`] when `None`.
    pub metrics: MetricsConfig,
    /// Standard deviation σ of the zero-mean Gaussian noise added, independently at every
    /// period, to each component of the state the controller measures, in that component's
    /// unit (m, rad, m/s, rad/s); the plant's true state (and [`SimResult::states`]) is
    /// unaffected. Default zeros: the controller measures the true state.
    pub measurement_noise: [f64; NX],
    /// Seed of the measurement-noise generator (xoshiro256++). Default 0.
    pub noise_seed: u64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            duration: 30.0,
            dt: 0.1,
            initial_state: State::zeros(),
            disturbance: Disturbance::none(),
            metrics: MetricsConfig::default(),
            measurement_noise: [0.0; NX],
            noise_seed: 0,
        }
    }
}

impl SimConfig {
    /// Check the fields: `duration`, `dt` finite and `> 0`, `1 ≤ round(duration/dt) ≤`
    /// [`MAX_SIM_STEPS`], finite initial state, finite non-negative measurement noise, valid
    /// metrics settings.
    ///
    /// ```
    /// use quadnmpc_plant::sim::SimConfig;
    /// assert!(SimConfig::default().validate().is_ok());
    /// assert_eq!(SimConfig::default().steps(), 300);
    /// assert!(SimConfig { dt: 0.0, ..Default::default() }.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<()> {
        for (name, value) in [("duration", self.duration), ("dt", self.dt)] {
            if !value.is_finite() || value <= 0.0 {
                return Err(PlantError::InvalidParameter {
                    name,
                    value,
                    reason: "must be finite and > 0",
                });
            }
        }
        let k = (self.duration / self.dt).round();
        if !(1.0..=MAX_SIM_STEPS as f64).contains(&k) {
            return Err(PlantError::InvalidParameter {
                name: "duration",
                value: self.duration,
                reason: "round(duration / dt) must be in 1..=10_000_000",
            });
        }
        crate::error::ensure_finite("initial_state", self.initial_state.as_slice())?;
        if let Some(&value) = self
            .measurement_noise
            .iter()
            .find(|s| !(s.is_finite() && **s >= 0.0))
        {
            return Err(PlantError::InvalidParameter {
                name: "measurement_noise",
                value,
                reason: "each σ must be finite and >= 0",
            });
        }
        self.metrics.validate()
    }

    /// Number of control periods `K = round(duration / dt)` (meaningful after
    /// [`SimConfig::validate`]).
    pub fn steps(&self) -> usize {
        (self.duration / self.dt).round() as usize
    }

    /// The disturbance onset used by the metrics: `metrics.disturbance_onset` if set, else the
    /// first non-zero segment of `disturbance` if it starts at a finite time `> 0`.
    pub fn disturbance_onset(&self) -> Option<f64> {
        self.metrics.disturbance_onset.or_else(|| {
            self.disturbance
                .onset()
                .filter(|t| t.is_finite() && *t > 0.0)
        })
    }
}

/// The recorded trajectory of one closed-loop run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimResult {
    /// Controller name ([`Controller::name`]).
    pub controller: String,
    /// Reference name ([`Reference::name`]).
    pub reference_name: String,
    /// Sample times `t_k = k·dt` [s], `K + 1` of them (fewer if diverged).
    pub t: Vec<f64>,
    /// States `X_k` at `t_k`.
    pub states: Vec<State>,
    /// Inputs `U_k` held over `[t_k, t_{k+1})`, one fewer than the states.
    pub inputs: Vec<Input>,
    /// 12-state reference at `t_k` with [`AttitudeRef::Zero`] (the seed's form).
    pub reference: Vec<State>,
    /// External wrench held over `[t_k, t_{k+1})` (sampled at `t_k`), as many as the inputs.
    pub wrench: Vec<Wrench>,
    /// Wall time of each `control` call [s].
    pub control_time_s: Vec<f64>,
    /// [`Controller::last_info`] after each `control` call.
    pub info: Vec<ControlInfo>,
    /// `true` if the run stopped early because the state became non-finite.
    pub diverged: bool,
    /// The settings of the run.
    pub config: SimConfig,
}

impl SimResult {
    /// Position errors `e_k` [m] at the recorded samples (see [`crate::metrics`]).
    ///
    /// ```
    /// use quadnmpc_plant::{simulate, Pid, Plant, Reference, SimConfig};
    /// let cfg = SimConfig { duration: 1.0, ..SimConfig::default() };
    /// let r = simulate(&Plant::default(), &mut Pid::default(), &Reference::Figure8, &cfg)?;
    /// let e = r.position_errors();
    /// assert_eq!(e.len(), 11);
    /// approx::assert_abs_diff_eq!(e[0], 1.0, epsilon = 1e-12); // X(0) = 0, p_ref(0) = (0, 0, 1)
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn position_errors(&self) -> Vec<f64> {
        position_errors(&self.states, &self.reference)
    }

    /// The largest position error [m] from time `t0` [s] on (see
    /// [`crate::metrics::max_error_from`]): NaN if the run ended before `t0`.
    pub fn max_error_from(&self, t0: f64) -> f64 {
        max_error_from(&self.t, &self.position_errors(), t0)
    }

    /// The metrics of this run (see [`crate::metrics`]), with the disturbance onset of
    /// [`SimConfig::disturbance_onset`].
    ///
    /// ```
    /// use quadnmpc_plant::{simulate, Disturbance, Pid, Plant, Reference, SimConfig};
    /// let cfg = SimConfig { disturbance: Disturbance::seed_step(), ..SimConfig::default() };
    /// let r = simulate(&Plant::default(), &mut Pid::default(), &Reference::Figure8, &cfg)?;
    /// let m = r.metrics();
    /// assert!(m.settled && m.max_error_after_settling_m < 0.05);
    /// assert!(m.peak_error_after_disturbance_m.is_some()); // onset 15 s taken from the schedule
    /// approx::assert_abs_diff_eq!(m.effort_integral, m.effort_mean_norm * 30.0, epsilon = 1e-9);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn metrics(&self) -> Metrics {
        let config = MetricsConfig {
            disturbance_onset: self.config.disturbance_onset(),
            ..self.config.metrics
        };
        let errors = self.position_errors();
        // Everything here was validated by `simulate` and is finite, so evaluation cannot fail;
        // a hand-built inconsistent result still yields a (NaN) record rather than a panic.
        let mut m = Metrics::evaluate(&self.t, &errors, &self.inputs, self.config.dt, &config)
            .unwrap_or_else(|_| nan_metrics());
        m.diverged = self.diverged;
        if self.diverged && m.left_box_time_s.is_none() {
            m.left_box_time_s = self.t.last().copied();
        }
        m
    }

    /// Total wall time spent in `control` [s].
    pub fn total_control_time_s(&self) -> f64 {
        self.control_time_s.iter().sum()
    }
}

fn nan_metrics() -> Metrics {
    Metrics {
        max_error_after_settling_m: f64::NAN,
        settled: false,
        settling_time_s: None,
        rms_error_m: f64::NAN,
        max_error_m: f64::NAN,
        final_error_m: f64::NAN,
        final_settling_time_s: None,
        settled_at_end: false,
        max_error_after_final_settling_m: f64::NAN,
        left_box_time_s: None,
        peak_error_after_disturbance_m: None,
        recovery_time_s: None,
        effort_mean_norm: f64::NAN,
        effort_frobenius: f64::NAN,
        effort_integral: f64::NAN,
        u_min: f64::NAN,
        u_max: f64::NAN,
        bound_violations: 0,
        steps: 0,
        diverged: false,
    }
}

/// Fly `controller` on `plant` along `reference` (see the [module docs](self) for the timing).
///
/// Errors: invalid `config`; a controller error (returned as [`PlantError::Controller`], with
/// the controller name and time prepended); a non-finite controller input
/// ([`PlantError::NonFinite`] named `u`). A non-finite state is not an error (see `diverged`).
///
/// ```
/// use quadnmpc_plant::pid::Pid;
/// use quadnmpc_plant::sim::{simulate, SimConfig};
/// use quadnmpc_plant::{Plant, Reference};
/// let mut pid = Pid::default();
/// let r = simulate(&Plant::default(), &mut pid, &Reference::Figure8, &SimConfig::default())?;
/// assert_eq!(r.states.len(), 301);
/// assert!(!r.diverged);
/// assert!(r.metrics().max_error_after_settling_m < 0.2);
/// # Ok::<(), quadnmpc_plant::PlantError>(())
/// ```
pub fn simulate(
    plant: &Plant,
    controller: &mut dyn Controller,
    reference: &Reference,
    config: &SimConfig,
) -> Result<SimResult> {
    config.validate()?;
    let k_steps = config.steps();
    let dt = config.dt;
    let params = *plant.params();
    let name = controller.name();

    let mut t = Vec::with_capacity(k_steps + 1);
    let mut states = Vec::with_capacity(k_steps + 1);
    let mut refs = Vec::with_capacity(k_steps + 1);
    let mut inputs = Vec::with_capacity(k_steps);
    let mut wrench = Vec::with_capacity(k_steps);
    let mut control_time_s = Vec::with_capacity(k_steps);
    let mut info = Vec::with_capacity(k_steps);
    let mut diverged = false;

    controller.reset();
    let noise = &config.measurement_noise;
    let noisy = noise.iter().any(|&s| s > 0.0);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.noise_seed);
    let mut x = config.initial_state;
    t.push(0.0);
    states.push(x);
    refs.push(reference.state(0.0, AttitudeRef::Zero, &params));

    for k in 0..k_steps {
        let tk = k as f64 * dt;
        let measured = if noisy {
            let mut m = x;
            for (v, &sigma) in m.iter_mut().zip(noise) {
                let z: f64 = StandardNormal.sample(&mut rng);
                *v += sigma * z;
            }
            m
        } else {
            x
        };
        let start = Instant::now();
        let outcome = controller.control(tk, &measured, reference);
        let elapsed = start.elapsed().as_secs_f64();
        let u = outcome.map_err(|e| {
            let msg = match e {
                PlantError::Controller(msg) => msg,
                other => other.to_string(),
            };
            PlantError::Controller(format!("{name} at t = {tk:.3} s: {msg}"))
        })?;
        if let Some(j) = u.iter().position(|v| !v.is_finite()) {
            return Err(PlantError::NonFinite {
                name: "u",
                index: k * NU + j,
            });
        }
        let w = config.disturbance.wrench_at(tk + TIME_TOL);
        let next = plant.step(&x, &u, dt, &w);
        if !next.iter().all(|v| v.is_finite()) {
            diverged = true;
            break;
        }
        x = next;
        let t_next = (k + 1) as f64 * dt;
        inputs.push(u);
        wrench.push(w);
        control_time_s.push(elapsed);
        info.push(controller.last_info());
        t.push(t_next);
        states.push(x);
        refs.push(reference.state(t_next, AttitudeRef::Zero, &params));
    }

    Ok(SimResult {
        controller: name,
        reference_name: reference.name().to_string(),
        t,
        states,
        inputs,
        reference: refs,
        wrench,
        control_time_s,
        info,
        diverged,
        config: config.clone(),
    })
}
