//! Tracking and effort metrics of a closed-loop run — **the** definitions.
//!
//! This module is the single place where the metrics are defined; the Python bindings, the
//! benchmark tables and the JSON files use the same names and call this code. A run is a sequence
//! of sampled times `t_k` (`k = 0..=K`, `t_0 = 0`, normally `t_k = k·dt`), positions `p_k`,
//! reference positions `p_ref(t_k)` and the `K` inputs `U_k` (`U_k` held over `[t_k, t_k + dt)`).
//!
//! # Position error
//!
//! `e_k = ‖p_k − p_ref(t_k)‖₂` [m], the Euclidean position error at the samples only (the error
//! between samples is not seen).
//!
//! # Evaluation window and settling (nominal tracking)
//!
//! The **evaluation window** is `W = {k : t_k < t_d}` if a disturbance starts at `t_d`
//! ([`MetricsConfig::disturbance_onset`]), else every sample. Comparisons with `t_d` use a
//! tolerance of [`TIME_TOL`] (so a sample at `t_k = 15.000000000000002` belongs to "after 15 s").
//!
//! * `settling_time_s` [s]: the first `t_k` in `W` such that `e_j < threshold` for **every** later
//!   `j ≥ k` in `W`. `None` (JSON `null`) if the last sample of `W` is not below the threshold.
//!   `settled` is `true` iff it exists.
//! * `max_error_after_settling_m` [m]: `max e_j` over `j ∈ W` with `t_j ≥ settling_time_s`
//!   (necessarily `< threshold`). If the run never settled, the max over `j ∈ W` with
//!   `t_j ≥ transient_s` instead (and `settled = false`) — so a non-settled run reports its
//!   post-transient error, which is `≥ threshold`. If that set is empty too (the window ends
//!   before `transient_s`), the max over all of `W`.
//! * `rms_error_m` [m]: `sqrt(mean_k e_k²)` over **all** samples (the whole run, including the
//!   initial transient and the disturbed part).
//! * `max_error_m` [m]: `max_k e_k` over all samples; `final_error_m` [m]: `e_K`.
//!
//! # The whole flight
//!
//! The window above stops at the disturbance, so it cannot see a flight that leaves after it.
//! These look at every sample:
//!
//! * `final_settling_time_s` [s]: the first `t_k` such that `e_j < threshold` for every later
//!   sample of the run (the last entry into the band); `None` if the last sample is not below
//!   it. `settled_at_end` is `true` iff it exists. A flight that settles, leaves and returns is
//!   settled from its return on; one that never returns is not settled.
//! * `max_error_after_final_settling_m` [m]: `max e_j` over `t_j ≥ final_settling_time_s`; for a
//!   flight not settled at the end, `max e_j` over `t_j ≥ transient_s` (or every sample if none
//!   is that late), which is `≥ threshold`.
//! * `left_box_time_s` [s]: the first `t_k` with `e_k ≥ box_m` (the envs' 5 m limit), `None` if
//!   none; a simulation stopped on a non-finite state (`diverged`) left at its last sample if not
//!   before ([`crate::sim::SimResult::metrics`] fills that in).
//!
//! # Disturbance rejection
//!
//! Both are `None` when there is no disturbance onset, or no sample at or after it.
//!
//! * `peak_error_after_disturbance_m` [m]: `max e_k` over `t_k ≥ t_d`.
//! * `recovery_time_s` [s]: `t_r − t_d`, where `t_r` is the first sample time `≥ t_d` from which
//!   `e_j < recovery_threshold` for every later sample up to the end of the run. `0` if the error
//!   never reaches the recovery threshold after `t_d`; `None` if it is still above it at the last
//!   sample (or no sample lies after `t_d`).
//!
//! # Control effort
//!
//! Over the `K` inputs (each entry is a squared rotor speed [rad²/s²]):
//!
//! * `effort_mean_norm` = `(1/K) Σ_k ‖U_k‖₂` — the seed's "Control Effort (Norm of U)" column;
//! * `effort_frobenius` = `sqrt(Σ_k ‖U_k‖₂²)` (the Frobenius norm of the `K × 4` input matrix);
//! * `effort_integral` = `Σ_k ‖U_k‖₂ · dt` [rad²/s²·s];
//! * `u_min`, `u_max`: min and max over all entries of all `U_k` (`NaN`, JSON `null`, if `K = 0`);
//! * `bound_violations`: number of entries outside `[u_lo − 1e-9, u_hi + 1e-9]`
//!   ([`BOUND_TOL`]).
//!
//! ```
//! use quadnmpc_plant::metrics::{Metrics, MetricsConfig};
//! use quadnmpc_plant::Input;
//! // Error 1 m at t = 0 and 0.1, then 0.01 m: settled at t = 0.2 s.
//! let t = [0.0, 0.1, 0.2, 0.3];
//! let e = [1.0, 1.0, 0.01, 0.01];
//! let u = [Input::repeat(1.0); 3];
//! let m = Metrics::evaluate(&t, &e, &u, 0.1, &MetricsConfig::default()).unwrap();
//! assert!(m.settled);
//! approx::assert_abs_diff_eq!(m.settling_time_s.unwrap(), 0.2, epsilon = 1e-12);
//! approx::assert_abs_diff_eq!(m.max_error_after_settling_m, 0.01, epsilon = 1e-12);
//! approx::assert_abs_diff_eq!(m.effort_mean_norm, 2.0, epsilon = 1e-12);
//! approx::assert_abs_diff_eq!(m.effort_integral, 0.6, epsilon = 1e-12);
//! ```

use serde::{Deserialize, Serialize};

use crate::dynamics::{Input, State, NU};
use crate::error::{PlantError, Result};

/// Tolerance [s] of comparisons between sample times and the disturbance onset.
pub const TIME_TOL: f64 = 1e-9;
/// Tolerance of the input-bound check behind `bound_violations` [rad²/s²].
pub const BOUND_TOL: f64 = 1e-9;

/// Settings of the metrics (see the [module docs](self) for the definitions).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// Settling band on the position error [m]. Default 0.05 (the seed's "below 0.05 m").
    pub threshold: f64,
    /// Band the error must re-enter after the disturbance to count as recovered [m]. Default 0.03.
    pub recovery_threshold: f64,
    /// Transient excluded from `max_error_after_settling_m` when the run never settles [s].
    /// Default 3.0 (the seed's "errors converging within 3 s").
    pub transient_s: f64,
    /// Lower input bound for `bound_violations` [rad²/s²]. Default 0.0 (the seed's `U_min`).
    pub u_lo: f64,
    /// Upper input bound for `bound_violations` [rad²/s²]. Default 100.0 (the seed's `U_max`).
    pub u_hi: f64,
    /// Position error that counts as leaving the flight box [m], `> 0`. Default 5.0 (the envs'
    /// `max_position_error`).
    pub box_m: f64,
    /// Time at which a disturbance starts [s], `> 0`; `None` for a nominal run. Default `None`
    /// ([`crate::sim::SimResult::metrics`] fills it from the simulated disturbance when `None`).
    pub disturbance_onset: Option<f64>,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            threshold: 0.05,
            recovery_threshold: 0.03,
            transient_s: 3.0,
            u_lo: 0.0,
            u_hi: 100.0,
            box_m: 5.0,
            disturbance_onset: None,
        }
    }
}

impl MetricsConfig {
    /// Check every field: thresholds finite and `> 0`, `transient_s` finite and `≥ 0`, bounds
    /// finite with `u_lo ≤ u_hi`, onset (if any) finite and `> 0`.
    ///
    /// ```
    /// use quadnmpc_plant::metrics::MetricsConfig;
    /// assert!(MetricsConfig::default().validate().is_ok());
    /// assert!(MetricsConfig { threshold: -1.0, ..Default::default() }.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<()> {
        let bad = |name, value, reason| {
            Err(PlantError::InvalidParameter {
                name,
                value,
                reason,
            })
        };
        for (name, value) in [
            ("metrics.threshold", self.threshold),
            ("metrics.recovery_threshold", self.recovery_threshold),
            ("metrics.box_m", self.box_m),
        ] {
            if !value.is_finite() || value <= 0.0 {
                return bad(name, value, "must be finite and > 0");
            }
        }
        if !self.transient_s.is_finite() || self.transient_s < 0.0 {
            return bad(
                "metrics.transient_s",
                self.transient_s,
                "must be finite and >= 0",
            );
        }
        if !self.u_lo.is_finite() {
            return bad("metrics.u_lo", self.u_lo, "must be finite");
        }
        if !self.u_hi.is_finite() || self.u_hi < self.u_lo {
            return bad("metrics.u_hi", self.u_hi, "must be finite and >= u_lo");
        }
        if let Some(onset) = self.disturbance_onset {
            if !onset.is_finite() || onset <= 0.0 {
                return bad("metrics.disturbance_onset", onset, "must be finite and > 0");
            }
        }
        Ok(())
    }
}

/// The metrics of one run (definitions in the [module docs](self)). `Option` fields serialize as
/// JSON `null` when absent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// Max position error after settling (or after `transient_s` if never settled) [m].
    pub max_error_after_settling_m: f64,
    /// Whether the error settled below `threshold` within the evaluation window.
    pub settled: bool,
    /// First time after which the error stays below `threshold` in the window [s].
    pub settling_time_s: Option<f64>,
    /// RMS position error over the whole run [m].
    pub rms_error_m: f64,
    /// Max position error over the whole run [m].
    pub max_error_m: f64,
    /// Position error at the last sample [m].
    pub final_error_m: f64,
    /// First time after which the error stays below `threshold` until the end [s].
    pub final_settling_time_s: Option<f64>,
    /// Whether the error is below `threshold` from some time on until the end.
    pub settled_at_end: bool,
    /// Max position error after the final settling (or after `transient_s` if not settled at
    /// the end) [m].
    pub max_error_after_final_settling_m: f64,
    /// First time the error reached `box_m` [s].
    pub left_box_time_s: Option<f64>,
    /// Max position error from the disturbance onset on [m].
    pub peak_error_after_disturbance_m: Option<f64>,
    /// Time from the onset until the error stays below `recovery_threshold` [s].
    pub recovery_time_s: Option<f64>,
    /// Mean Euclidean norm of the inputs [rad²/s²].
    pub effort_mean_norm: f64,
    /// Frobenius norm of the `K × 4` input matrix [rad²/s²].
    pub effort_frobenius: f64,
    /// Time integral of the input norm [rad²/s²·s].
    pub effort_integral: f64,
    /// Smallest input entry [rad²/s²].
    pub u_min: f64,
    /// Largest input entry [rad²/s²].
    pub u_max: f64,
    /// Number of input entries outside `[u_lo, u_hi]` (tolerance [`BOUND_TOL`]).
    pub bound_violations: usize,
    /// Number of input samples `K`.
    pub steps: usize,
    /// `true` if the simulation stopped early on a non-finite state (set by
    /// [`crate::sim::SimResult::metrics`]; [`Metrics::evaluate`] sets `false`).
    pub diverged: bool,
}

/// Position errors `e_k = ‖p_k − p_ref,k‖₂` [m] of 12-state sequences (positions are entries 0..3).
///
/// Pairs up to the shorter of the two sequences.
///
/// ```
/// use quadnmpc_plant::{metrics::position_errors, State};
/// let mut x = State::zeros();
/// x[0] = 3.0;
/// x[1] = 4.0;
/// let e = position_errors(&[x], &[State::zeros()]);
/// approx::assert_abs_diff_eq!(e[0], 5.0, epsilon = 1e-12);
/// ```
pub fn position_errors(states: &[State], reference: &[State]) -> Vec<f64> {
    states
        .iter()
        .zip(reference)
        .map(|(x, r)| (x.fixed_rows::<3>(0) - r.fixed_rows::<3>(0)).norm())
        .collect()
}

/// The largest of `errors` at the samples whose time in `t` is `t0` [s] or later (with
/// [`TIME_TOL`], so a grid time given as `k·dt` counts); NaN if no sample is that late or one
/// of them is NaN (a non-finite error is never hidden). `t` and `errors` have the same length.
///
/// ```
/// use quadnmpc_plant::metrics::max_error_from;
/// let t = [0.0, 0.1, 0.2, 0.30000000000000004];
/// assert_eq!(max_error_from(&t, &[9.0, 0.5, 0.2, 0.1], 0.2), 0.2);
/// assert_eq!(max_error_from(&t, &[9.0, 0.5, 0.2, 0.1], 0.3), 0.1);
/// assert!(max_error_from(&t, &[9.0, 0.5, 0.2, 0.1], 0.5).is_nan());
/// ```
pub fn max_error_from(t: &[f64], errors: &[f64], t0: f64) -> f64 {
    let mut worst = f64::NAN;
    for (&ti, &e) in t.iter().zip(errors) {
        if ti >= t0 - TIME_TOL {
            if e.is_nan() {
                return f64::NAN;
            }
            worst = if worst.is_nan() { e } else { worst.max(e) };
        }
    }
    worst
}

impl Metrics {
    /// Metrics of a run from its sample times `t` [s], position errors `errors` [m] (same length,
    /// at least 1, finite, `t` non-decreasing), the inputs `inputs` and the control period `dt`
    /// [s] (used only by `effort_integral`).
    ///
    /// `inputs` normally has `t.len() − 1` entries but any length is accepted (effort over what
    /// is given). Errors: shape mismatch, non-finite values, invalid `config`.
    ///
    /// ```
    /// use quadnmpc_plant::metrics::{Metrics, MetricsConfig};
    /// use quadnmpc_plant::Input;
    /// // A disturbance at t = 0.2 s lifts the error to 0.1 m; back below 0.03 m from t = 0.4 s.
    /// let t = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5];
    /// let e = [0.01, 0.01, 0.1, 0.05, 0.02, 0.01];
    /// let cfg = MetricsConfig { disturbance_onset: Some(0.2), ..MetricsConfig::default() };
    /// let m = Metrics::evaluate(&t, &e, &[Input::repeat(5.0); 5], 0.1, &cfg)?;
    /// assert_eq!(m.settling_time_s, Some(0.0));
    /// approx::assert_abs_diff_eq!(m.peak_error_after_disturbance_m.unwrap(), 0.1, epsilon = 0.0);
    /// approx::assert_abs_diff_eq!(m.recovery_time_s.unwrap(), 0.2, epsilon = 1e-12);
    /// approx::assert_abs_diff_eq!(m.effort_frobenius, (5.0f64 * 100.0).sqrt(), epsilon = 1e-12);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn evaluate(
        t: &[f64],
        errors: &[f64],
        inputs: &[Input],
        dt: f64,
        config: &MetricsConfig,
    ) -> Result<Metrics> {
        config.validate()?;
        if t.is_empty() || errors.len() != t.len() {
            return Err(PlantError::Shape {
                name: "errors",
                expected: format!("[{}] (as t, at least 1)", t.len()),
                got: format!("[{}]", errors.len()),
            });
        }
        crate::error::ensure_finite("t", t)?;
        crate::error::ensure_finite("errors", errors)?;
        if t.windows(2).any(|w| w[1] < w[0]) {
            return Err(PlantError::InvalidParameter {
                name: "t",
                value: f64::NAN,
                reason: "sample times must be non-decreasing",
            });
        }
        if !dt.is_finite() || dt < 0.0 {
            return Err(PlantError::InvalidParameter {
                name: "dt",
                value: dt,
                reason: "must be finite and >= 0",
            });
        }
        for (k, u) in inputs.iter().enumerate() {
            if let Some(j) = u.iter().position(|v| !v.is_finite()) {
                return Err(PlantError::NonFinite {
                    name: "u",
                    index: k * NU + j,
                });
            }
        }

        let n = t.len();
        let max_of = |range: std::ops::Range<usize>| {
            errors[range]
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max)
        };

        // Evaluation window W = [0, end).
        let end = match config.disturbance_onset {
            Some(td) => t.partition_point(|&tk| tk < td - TIME_TOL),
            None => n,
        };
        let (settling, max_after) = if end == 0 {
            (None, max_of(0..n))
        } else {
            // Last sample of W at or above the threshold.
            let last_bad = errors[..end].iter().rposition(|&e| e >= config.threshold);
            match last_bad {
                None => (Some(0), max_of(0..end)),
                Some(j) if j + 1 < end => (Some(j + 1), max_of(j + 1..end)),
                Some(_) => {
                    let from = t[..end].partition_point(|&tk| tk < config.transient_s);
                    let from = if from < end { from } else { 0 };
                    (None, max_of(from..end))
                }
            }
        };

        let (peak, recovery) = match config.disturbance_onset {
            Some(td) if end < n => {
                let peak = max_of(end..n);
                let last_bad = errors[end..]
                    .iter()
                    .rposition(|&e| e >= config.recovery_threshold)
                    .map(|j| j + end);
                let recovery = match last_bad {
                    None => Some(0.0),
                    Some(j) if j + 1 < n => Some((t[j + 1] - td).max(0.0)),
                    Some(_) => None,
                };
                (Some(peak), recovery)
            }
            _ => (None, None),
        };

        // The whole flight.
        let (final_settling, max_after_final) =
            match errors.iter().rposition(|&e| e >= config.threshold) {
                None => (Some(0), max_of(0..n)),
                Some(j) if j + 1 < n => (Some(j + 1), max_of(j + 1..n)),
                Some(_) => {
                    let from = t.partition_point(|&tk| tk < config.transient_s);
                    (None, max_of(if from < n { from } else { 0 }..n))
                }
            };
        let left_box = errors.iter().position(|&e| e >= config.box_m).map(|k| t[k]);

        let sum_sq: f64 = errors.iter().map(|e| e * e).sum();
        let k = inputs.len();
        let norms = inputs.iter().map(|u| u.norm());
        let norm_sum: f64 = norms.clone().sum();
        let norm_sq: f64 = inputs.iter().map(|u| u.norm_squared()).sum();
        let entries = || inputs.iter().flat_map(|u| u.iter().copied());
        let (u_min, u_max) = if k == 0 {
            (f64::NAN, f64::NAN)
        } else {
            (
                entries().fold(f64::INFINITY, f64::min),
                entries().fold(f64::NEG_INFINITY, f64::max),
            )
        };
        let bound_violations = entries()
            .filter(|&v| v < config.u_lo - BOUND_TOL || v > config.u_hi + BOUND_TOL)
            .count();

        Ok(Metrics {
            max_error_after_settling_m: max_after,
            settled: settling.is_some(),
            settling_time_s: settling.map(|i| t[i]),
            rms_error_m: (sum_sq / n as f64).sqrt(),
            max_error_m: max_of(0..n),
            final_error_m: errors[n - 1],
            final_settling_time_s: final_settling.map(|i| t[i]),
            settled_at_end: final_settling.is_some(),
            max_error_after_final_settling_m: max_after_final,
            left_box_time_s: left_box,
            peak_error_after_disturbance_m: peak,
            recovery_time_s: recovery,
            effort_mean_norm: if k == 0 { 0.0 } else { norm_sum / k as f64 },
            effort_frobenius: norm_sq.sqrt(),
            effort_integral: norm_sum * dt,
            u_min,
            u_max,
            bound_violations,
            steps: k,
            diverged: false,
        })
    }
}

#[cfg(test)]
mod whole_flight {
    use super::*;

    fn metrics(e: &[f64], onset: Option<f64>) -> Metrics {
        let t: Vec<f64> = (0..e.len()).map(|k| k as f64).collect();
        let cfg = MetricsConfig {
            transient_s: 1.0,
            disturbance_onset: onset,
            ..MetricsConfig::default()
        };
        Metrics::evaluate(&t, e, &[], 1.0, &cfg).unwrap()
    }

    #[test]
    fn a_flight_that_leaves_after_the_step_and_never_returns_is_not_settled() {
        // Settled before the onset at t = 3, then gone.
        let m = metrics(&[1.0, 0.01, 0.02, 0.5, 2.0, 6.0, 9.0], Some(3.0));
        assert!(m.settled, "the pre-disturbance window settled");
        assert_eq!(m.max_error_after_settling_m, 0.02);
        assert!(!m.settled_at_end);
        assert_eq!(m.final_settling_time_s, None);
        assert_eq!(m.max_error_after_final_settling_m, 9.0);
        assert_eq!(m.left_box_time_s, Some(5.0));
        assert_eq!(m.recovery_time_s, None);
    }

    #[test]
    fn a_flight_that_leaves_and_returns_is_measured_after_it_returns() {
        let m = metrics(&[1.0, 0.01, 0.3, 0.04, 0.02, 0.03], None);
        assert!(m.settled_at_end);
        assert_eq!(m.final_settling_time_s, Some(3.0));
        assert_eq!(m.max_error_after_final_settling_m, 0.04);
        assert_eq!(m.left_box_time_s, None);
        // The nominal window is the whole run here: the same settling.
        assert_eq!(m.settling_time_s, m.final_settling_time_s);
    }

    #[test]
    fn the_box_is_reached_at_its_bound() {
        let m = metrics(&[0.0, 5.0], None);
        assert_eq!(m.left_box_time_s, Some(1.0));
        let m = metrics(&[0.0, 4.999], None);
        assert_eq!(m.left_box_time_s, None);
    }
}
