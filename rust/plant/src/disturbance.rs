//! External disturbances: a wrench that varies with time through a piecewise-constant schedule.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::dynamics::Wrench;
use crate::error::{PlantError, Result};

/// A piecewise-constant external wrench schedule.
///
/// Each entry `(t_start, wrench)` applies from `t_start` [s] until the next entry's start; before
/// the first entry the wrench is zero. Times must be finite and strictly increasing.
///
/// The seed's robustness scenario ("a step signal with amplitude 5 is introduced at 15 s") names
/// neither the axis nor the unit; [`Disturbance::seed_step`] reads it as a 5 N force along +x from
/// t = 15 s, with axis and amplitude as parameters.
///
/// ```
/// use quadnmpc_plant::Disturbance;
/// let d = Disturbance::seed_step();
/// assert_eq!(d.wrench_at(14.9).force.x, 0.0);
/// assert_eq!(d.wrench_at(15.0).force.x, 5.0);
/// ```
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Disturbance {
    segments: Vec<(f64, Wrench)>,
}

/// Start time of the seed's disturbance step [s].
pub const SEED_STEP_TIME: f64 = 15.0;
/// Amplitude of the seed's disturbance step [N].
pub const SEED_STEP_AMPLITUDE: f64 = 5.0;

impl Disturbance {
    /// No disturbance.
    pub fn none() -> Self {
        Self::default()
    }

    /// A schedule from `(t_start [s], wrench)` pairs with strictly increasing finite times.
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_plant::{Disturbance, Wrench};
    /// let gust = Wrench::from_force(Vector3::new(0.0, 3.0, 0.0));
    /// let d = Disturbance::piecewise(vec![(2.0, gust), (2.5, Wrench::ZERO)])?;
    /// approx::assert_abs_diff_eq!(d.wrench_at(2.2).force.y, 3.0, epsilon = 0.0);
    /// approx::assert_abs_diff_eq!(d.wrench_at(2.5).force.y, 0.0, epsilon = 0.0);
    /// assert!(Disturbance::piecewise(vec![(2.0, gust), (1.0, gust)]).is_err());
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn piecewise(segments: Vec<(f64, Wrench)>) -> Result<Self> {
        for (i, (t, w)) in segments.iter().enumerate() {
            if !t.is_finite() || !w.is_finite() {
                return Err(PlantError::NonFinite {
                    name: "disturbance",
                    index: i,
                });
            }
            if i > 0 && *t <= segments[i - 1].0 {
                return Err(PlantError::InvalidParameter {
                    name: "disturbance.t_start",
                    value: *t,
                    reason: "segment start times must be strictly increasing",
                });
            }
        }
        Ok(Self { segments })
    }

    /// A constant wrench for all time (steady wind).
    ///
    /// The single segment starts at `f64::MIN` (finite, so the schedule survives a JSON round
    /// trip; `-inf` serializes as `null`), hence [`Disturbance::onset`] is `Some(f64::MIN)` and the
    /// metrics treat the run as nominal (no onset inside the run).
    pub fn constant(w: Wrench) -> Self {
        Self {
            segments: vec![(f64::MIN, w)],
        }
    }

    /// A force step: zero before `t_start` [s], `amplitude` [N] along the unit vector `axis`
    /// (inertial frame; normalised here) from then on.
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_plant::Disturbance;
    /// let d = Disturbance::force_step(1.0, Vector3::new(0.0, 0.0, -2.0), 4.0)?;
    /// approx::assert_abs_diff_eq!(d.wrench_at(1.0).force, Vector3::new(0.0, 0.0, -4.0),
    ///     epsilon = 1e-15);
    /// assert_eq!(d.onset(), Some(1.0));
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn force_step(t_start: f64, axis: Vector3<f64>, amplitude: f64) -> Result<Self> {
        let norm = axis.norm();
        if !norm.is_finite() || norm == 0.0 || !amplitude.is_finite() {
            return Err(PlantError::InvalidParameter {
                name: "disturbance.axis",
                value: norm,
                reason: "axis must be a finite non-zero vector and amplitude finite",
            });
        }
        Self::piecewise(vec![(t_start, Wrench::from_force(axis / norm * amplitude))])
    }

    /// The seed's scenario: a 5 N force along +x from t = 15 s.
    pub fn seed_step() -> Self {
        Self::force_step(SEED_STEP_TIME, Vector3::x(), SEED_STEP_AMPLITUDE)
            .expect("constant arguments are valid")
    }

    /// The segments `(t_start, wrench)` of this schedule.
    pub fn segments(&self) -> &[(f64, Wrench)] {
        &self.segments
    }

    /// True if the schedule never applies a wrench.
    pub fn is_none(&self) -> bool {
        self.segments.is_empty()
    }

    /// The wrench in force at time `t` [s].
    pub fn wrench_at(&self, t: f64) -> Wrench {
        match self.segments.iter().rposition(|(ts, _)| *ts <= t) {
            Some(i) => self.segments[i].1,
            None => Wrench::ZERO,
        }
    }

    /// First time [s] at which the wrench changes from zero, if any (used for disturbance metrics).
    pub fn onset(&self) -> Option<f64> {
        self.segments
            .iter()
            .find(|(_, w)| *w != Wrench::ZERO)
            .map(|(t, _)| *t)
    }
}
