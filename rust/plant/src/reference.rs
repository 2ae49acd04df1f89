//! Reference trajectories: the seed's spiral and figure-8, hover at a point, and user samples.
//!
//! Every reference gives position, velocity and acceleration at any time `t` [s] (analytic for
//! the seed's curves, a natural cubic spline through user samples), a yaw reference, and a full
//! 12-state reference in one of two attitude forms (see [`AttitudeRef`]).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::dynamics::State;
use crate::error::{PlantError, Result};
use crate::params::QuadParams;

/// Position, velocity, acceleration and yaw of a reference at one time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefSample {
    /// Position, inertial frame, z up [m].
    pub position: Vector3<f64>,
    /// Velocity [m/s].
    pub velocity: Vector3<f64>,
    /// Acceleration [m/s²].
    pub acceleration: Vector3<f64>,
    /// Yaw ψ [rad].
    pub yaw: f64,
}

/// How the attitude part of the 12-state reference is formed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AttitudeRef {
    /// The seed's reference: φ = θ = 0, ψ = yaw reference, all rates zero.
    #[default]
    Zero,
    /// Differential flatness: the roll and pitch whose thrust direction produces the reference
    /// acceleration (plus gravity) at the reference yaw; rates by central differences in time.
    Flat,
}

impl AttitudeRef {
    /// Parse `"zero"` or `"flat"`.
    pub fn parse(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "zero" => Some(Self::Zero),
            "flat" | "flatness" => Some(Self::Flat),
            _ => None,
        }
    }
}

/// A reference trajectory.
///
/// ```
/// use quadnmpc_plant::Reference;
/// let r = Reference::Figure8;
/// let s = r.sample(0.5);
/// approx::assert_abs_diff_eq!(s.position.y, 0.5f64.sin() * 0.5f64.cos(), epsilon = 1e-15);
/// approx::assert_abs_diff_eq!(s.velocity.x, 0.5f64.cos(), epsilon = 1e-15);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// The seed's spiral: `x = sin t, y = cos t, z = t` (z up, so it climbs at 1 m/s).
    Spiral,
    /// The seed's horizontal figure-8: `x = sin t, y = sin t·cos t, z = 1`.
    Figure8,
    /// Hold a point with a fixed yaw.
    Hover {
        /// Target position [m].
        position: Vector3<f64>,
        /// Target yaw [rad].
        yaw: f64,
    },
    /// A natural cubic spline through user samples (held constant outside the sampled span).
    Samples(SampledReference),
    /// Another reference translated by a constant `offset` [m] (same velocity, acceleration and
    /// yaw): one vehicle's place in a formation ([`Reference::offset`]).
    Offset {
        /// The reference translated.
        base: Box<Reference>,
        /// Translation [m].
        offset: Vector3<f64>,
    },
}

impl Reference {
    /// Look up a built-in task by name: `"spiral"`, `"figure8"` (also `"figure-8"`), `"hover"`
    /// (hover at (0, 0, 1)).
    pub fn by_name(name: &str) -> Result<Self> {
        match name.to_ascii_lowercase().as_str() {
            "spiral" => Ok(Self::Spiral),
            "figure8" | "figure-8" | "figure_8" => Ok(Self::Figure8),
            "hover" => Ok(Self::hover(Vector3::new(0.0, 0.0, 1.0), 0.0)),
            other => Err(PlantError::InvalidReference(format!(
                "unknown task `{other}`; expected spiral, figure8 or hover"
            ))),
        }
    }

    /// A straight line from `start` [m] at constant `velocity` [m/s] for `duration` [s] (zero
    /// yaw), held at its end afterwards: a sampled reference, so it pickles and flies as any.
    ///
    /// ```
    /// use quadnmpc_plant::Reference;
    /// let line = Reference::line([0.0, 0.0, 1.0], [1.0, 0.5, 0.0], 10.0)?;
    /// let s = line.sample(4.0);
    /// approx::assert_abs_diff_eq!(s.position.y, 2.0, epsilon = 1e-12);
    /// approx::assert_abs_diff_eq!(s.velocity.x, 1.0, epsilon = 1e-12);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn line(start: [f64; 3], velocity: [f64; 3], duration: f64) -> Result<Self> {
        if !(duration.is_finite() && duration > 0.0 && duration <= 86_400.0) {
            return Err(PlantError::InvalidParameter {
                name: "duration",
                value: duration,
                reason: "must be finite, > 0 and at most 86400 s",
            });
        }
        crate::error::ensure_finite("start", &start)?;
        crate::error::ensure_finite("velocity", &velocity)?;
        let n = (duration.ceil() as usize).max(1);
        let times: Vec<f64> = (0..=n).map(|i| duration * i as f64 / n as f64).collect();
        let (p0, v) = (Vector3::from(start), Vector3::from(velocity));
        let positions = times.iter().map(|&t| p0 + v * t).collect();
        Self::from_samples(times, positions, None)
    }

    /// This reference translated by `offset` [m]: a hover moves its target, any other is wrapped
    /// in [`Reference::Offset`] (a zero offset returns the reference unchanged, so that a
    /// formation of one flies exactly its task).
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_plant::Reference;
    /// let r = Reference::Figure8.offset(Vector3::new(0.0, 0.5, 0.2));
    /// let (a, b) = (r.sample(0.3), Reference::Figure8.sample(0.3));
    /// approx::assert_abs_diff_eq!(a.position - b.position, Vector3::new(0.0, 0.5, 0.2),
    ///     epsilon = 1e-15);
    /// assert_eq!(a.velocity, b.velocity);
    /// assert_eq!(Reference::Spiral.offset(Vector3::zeros()), Reference::Spiral);
    /// ```
    pub fn offset(self, offset: Vector3<f64>) -> Self {
        if offset == Vector3::zeros() {
            return self;
        }
        match self {
            Self::Hover { position, yaw } => Self::Hover {
                position: position + offset,
                yaw,
            },
            Self::Offset { base, offset: o } => Self::Offset {
                base,
                offset: o + offset,
            },
            base => Self::Offset {
                base: Box::new(base),
                offset,
            },
        }
    }

    /// Hover at `position` [m] with `yaw` [rad].
    pub fn hover(position: Vector3<f64>, yaw: f64) -> Self {
        Self::Hover { position, yaw }
    }

    /// A spline reference through `times` [s] (strictly increasing, at least 2) and `positions`
    /// [m], with an optional yaw per sample [rad] (linearly interpolated).
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_plant::Reference;
    /// let p = vec![Vector3::zeros(), Vector3::new(1.0, 0.0, 1.0), Vector3::new(2.0, 1.0, 1.0)];
    /// let r = Reference::from_samples(vec![0.0, 1.0, 2.0], p, None)?;
    /// approx::assert_abs_diff_eq!(r.sample(1.0).position, Vector3::new(1.0, 0.0, 1.0),
    ///     epsilon = 1e-12);
    /// assert!(Reference::from_samples(vec![0.0, 0.0], vec![Vector3::zeros(); 2], None).is_err());
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn from_samples(
        times: Vec<f64>,
        positions: Vec<Vector3<f64>>,
        yaw: Option<Vec<f64>>,
    ) -> Result<Self> {
        SampledReference::new(times, positions, yaw).map(Self::Samples)
    }

    /// A smooth random reference from `seed` (the same seed gives the same reference, on every
    /// platform): from `limits.start`, on each axis a sum of three sinusoids
    /// `Σ a (sin(ω t + φ) − sin φ)` with `ω ∈ [0.2, 1.0)` rad/s, `φ ∈ [0, 2π)` and
    /// `a ∈ [0.3, 1.0)` m (× `vertical_scale` on z), all amplitudes scaled by one factor so that
    /// the worst case of each derivative's norm, `‖Σ a ω^k‖`, meets the tightest of
    /// `max_speed` (k = 1), `max_accel` (k = 2) and `max_jerk` (k = 3). The actual peaks are at
    /// most those limits. Sampled every 0.02 s from −2 s to `limits.duration` + 2 s into a
    /// spline ([`Reference::from_samples`]; held at its ends outside that).
    ///
    /// ```
    /// use quadnmpc_plant::reference::{RandomLimits, Reference};
    /// let a = Reference::random(7, &RandomLimits::default())?;
    /// assert_eq!(a, Reference::random(7, &RandomLimits::default())?);
    /// assert_ne!(a, Reference::random(8, &RandomLimits::default())?);
    /// approx::assert_abs_diff_eq!(a.sample(0.0).position.z, 1.0, epsilon = 1e-12);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn random(seed: u64, limits: &RandomLimits) -> Result<Self> {
        use rand_xoshiro::rand_core::{Rng, SeedableRng};
        limits.validate()?;
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut unit = || (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        // [axis][component] = (amplitude, ω, φ)
        let mut waves = [[(0.0, 0.0, 0.0); 3]; 3];
        for (axis, row) in waves.iter_mut().enumerate() {
            for w in row.iter_mut() {
                let scale = if axis == 2 {
                    limits.vertical_scale
                } else {
                    1.0
                };
                *w = (
                    (0.3 + 0.7 * unit()) * scale,
                    0.2 + 0.8 * unit(),
                    std::f64::consts::TAU * unit(),
                );
            }
        }
        let bound = |k: i32| {
            waves
                .iter()
                .map(|row| {
                    row.iter()
                        .map(|(a, w, _)| a * w.powi(k))
                        .sum::<f64>()
                        .powi(2)
                })
                .sum::<f64>()
                .sqrt()
        };
        let gain = (limits.max_speed / bound(1))
            .min(limits.max_accel / bound(2))
            .min(limits.max_jerk / bound(3));
        // Knots from 2 s before 0 to 2 s after the end, so that the natural spline's end
        // conditions (zero acceleration) fall outside [0, duration].
        let lead = (RANDOM_LEAD_S / RANDOM_SAMPLE_DT).round() as i64;
        let n = (limits.duration / RANDOM_SAMPLE_DT).ceil() as i64 + 1 + 2 * lead;
        let times: Vec<f64> = (0..n)
            .map(|k| (k - lead) as f64 * RANDOM_SAMPLE_DT)
            .collect();
        let positions = times
            .iter()
            .map(|&t| {
                let mut p = Vector3::from(limits.start);
                for (axis, row) in waves.iter().enumerate() {
                    p[axis] += gain
                        * row
                            .iter()
                            .map(|(a, w, ph)| a * ((w * t + ph).sin() - ph.sin()))
                            .sum::<f64>();
                }
                p
            })
            .collect();
        Self::from_samples(times, positions, None)
    }

    /// Short name: `spiral`, `figure8`, `hover`, `samples` or `offset`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Spiral => "spiral",
            Self::Figure8 => "figure8",
            Self::Hover { .. } => "hover",
            Self::Samples(_) => "samples",
            Self::Offset { .. } => "offset",
        }
    }

    /// True if the reference is 2π-periodic in the horizontal plane (the seed's curves and their
    /// translations: a phase means something).
    pub fn is_periodic(&self) -> bool {
        match self {
            Self::Spiral | Self::Figure8 => true,
            Self::Offset { base, .. } => base.is_periodic(),
            Self::Hover { .. } | Self::Samples(_) => false,
        }
    }

    /// Position, velocity, acceleration and yaw at `t` [s].
    pub fn sample(&self, t: f64) -> RefSample {
        match self {
            Self::Spiral => {
                let (s, c) = t.sin_cos();
                RefSample {
                    position: Vector3::new(s, c, t),
                    velocity: Vector3::new(c, -s, 1.0),
                    acceleration: Vector3::new(-s, -c, 0.0),
                    yaw: 0.0,
                }
            }
            Self::Figure8 => {
                // y = sin t cos t = sin(2t)/2
                let (s, c) = t.sin_cos();
                let (s2, c2) = (2.0 * t).sin_cos();
                RefSample {
                    position: Vector3::new(s, 0.5 * s2, 1.0),
                    velocity: Vector3::new(c, c2, 0.0),
                    acceleration: Vector3::new(-s, -2.0 * s2, 0.0),
                    yaw: 0.0,
                }
            }
            Self::Hover { position, yaw } => RefSample {
                position: *position,
                yaw: *yaw,
                ..RefSample::default()
            },
            Self::Samples(s) => s.sample(t),
            Self::Offset { base, offset } => {
                let mut s = base.sample(t);
                s.position += offset;
                s
            }
        }
    }

    /// Position [m] at `t` [s], given `s = sin t` and `c = cos t`: the fast path for callers that
    /// walk a time grid and rotate `(s, c)` by the grid spacing (`sin(t + h) = s cos h + c sin h`,
    /// `cos(t + h) = c cos h − s sin h`) instead of calling `sin`/`cos` per point, as the batch
    /// environment's look-ahead does.
    ///
    /// The seed's curves are polynomials in `(sin t, cos t, t)`: spiral `(s, c, t)`, figure-8
    /// `(s, s·c, 1)`. [`Reference::sample`] writes the figure-8's `y` as `½ sin 2t`, so the two
    /// agree to rounding, not bit for bit (largest difference 2.2e-16 m over −10³ ≤ t ≤ 10⁴ s,
    /// `tests/plant_reference.rs`); for the spiral they agree bit for bit. Hover returns its target and a sampled reference its spline at `t`
    /// (`s` and `c` unused).
    ///
    /// ```
    /// use quadnmpc_plant::Reference;
    /// let t = 0.7f64;
    /// let (s, c) = t.sin_cos();
    /// let p = Reference::Figure8.position_sc(s, c, t);
    /// approx::assert_abs_diff_eq!(p, Reference::Figure8.sample(t).position, epsilon = 1e-15);
    /// assert_eq!(Reference::Spiral.position_sc(s, c, t), Reference::Spiral.sample(t).position);
    /// ```
    #[inline]
    pub fn position_sc(&self, s: f64, c: f64, t: f64) -> Vector3<f64> {
        match self {
            Self::Spiral => Vector3::new(s, c, t),
            Self::Figure8 => Vector3::new(s, s * c, 1.0),
            Self::Hover { position, .. } => *position,
            Self::Samples(r) => r.sample(t).position,
            Self::Offset { base, offset } => base.position_sc(s, c, t) + offset,
        }
    }

    /// Velocity [m/s] at `t` [s], given `s = sin t` and `c = cos t` (see
    /// [`Reference::position_sc`]): spiral `(c, −s, 1)`, figure-8 `(c, c² − s², 0)` (`cos 2t`
    /// in [`Reference::sample`], equal to rounding), zero for hover, the spline's for samples.
    ///
    /// ```
    /// use quadnmpc_plant::Reference;
    /// let t = 0.7f64;
    /// let (s, c) = t.sin_cos();
    /// let v = Reference::Figure8.velocity_sc(s, c, t);
    /// approx::assert_abs_diff_eq!(v, Reference::Figure8.sample(t).velocity, epsilon = 1e-15);
    /// assert_eq!(Reference::Spiral.velocity_sc(s, c, t), Reference::Spiral.sample(t).velocity);
    /// ```
    #[inline]
    pub fn velocity_sc(&self, s: f64, c: f64, t: f64) -> Vector3<f64> {
        match self {
            Self::Spiral => Vector3::new(c, -s, 1.0),
            Self::Figure8 => Vector3::new(c, c * c - s * s, 0.0),
            Self::Hover { .. } => Vector3::zeros(),
            Self::Samples(r) => r.sample(t).velocity,
            Self::Offset { base, .. } => base.velocity_sc(s, c, t),
        }
    }

    /// Full 12-state reference `[p, (φ, θ, ψ), v, (φ̇, θ̇, ψ̇)]` at `t` [s].
    ///
    /// With [`AttitudeRef::Flat`], roll and pitch are those whose thrust direction is parallel to
    /// `a + g·ẑ` at the reference yaw (solving the seed's translational equations), and the rates
    /// are central differences of those angles with step 1e-4 s.
    ///
    /// ```
    /// use quadnmpc_plant::{AttitudeRef, QuadParams, Reference};
    /// let p = QuadParams::default();
    /// let x = Reference::Figure8.state(0.0, AttitudeRef::Zero, &p);
    /// approx::assert_abs_diff_eq!(x[2], 1.0, epsilon = 1e-15); // z = 1
    /// approx::assert_abs_diff_eq!(x[6], 1.0, epsilon = 1e-15); // ẋ = cos 0
    /// assert_eq!((x[3], x[4]), (0.0, 0.0));
    /// // At t = π/2 the figure-8 accelerates along −x: pitch forward-negative.
    /// let x = Reference::Figure8.state(std::f64::consts::FRAC_PI_2, AttitudeRef::Flat, &p);
    /// approx::assert_abs_diff_eq!(x[4], (-1.0f64).atan2(p.gravity), epsilon = 1e-9);
    /// ```
    pub fn state(&self, t: f64, attitude: AttitudeRef, params: &QuadParams) -> State {
        let s = self.sample(t);
        let mut x = State::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&s.position);
        x.fixed_rows_mut::<3>(6).copy_from(&s.velocity);
        x[5] = s.yaw;
        match attitude {
            AttitudeRef::Zero => {}
            AttitudeRef::Flat => {
                let (phi, theta) = flat_roll_pitch(&s.acceleration, s.yaw, params.gravity);
                x[3] = phi;
                x[4] = theta;
                let h = 1e-4;
                let a = self.sample(t + h);
                let b = self.sample(t - h);
                let (pa, ta) = flat_roll_pitch(&a.acceleration, a.yaw, params.gravity);
                let (pb, tb) = flat_roll_pitch(&b.acceleration, b.yaw, params.gravity);
                x[9] = (pa - pb) / (2.0 * h);
                x[10] = (ta - tb) / (2.0 * h);
                x[11] = (a.yaw - b.yaw) / (2.0 * h);
            }
        }
        x
    }
}

/// Roll and pitch [rad] whose thrust direction (the seed's Z–Y–X convention) is parallel to
/// `acc + g·ẑ` at yaw `yaw`.
///
/// ```
/// use nalgebra::Vector3;
/// use quadnmpc_plant::reference::flat_roll_pitch;
/// let (phi, theta) = flat_roll_pitch(&Vector3::new(9.81, 0.0, 0.0), 0.0, 9.81);
/// approx::assert_abs_diff_eq!(phi, 0.0, epsilon = 1e-15);
/// approx::assert_abs_diff_eq!(theta, std::f64::consts::FRAC_PI_4, epsilon = 1e-12);
/// ```
pub fn flat_roll_pitch(acc: &Vector3<f64>, yaw: f64, gravity: f64) -> (f64, f64) {
    let t = acc + Vector3::new(0.0, 0.0, gravity);
    let (s, c) = yaw.sin_cos();
    // Thrust direction rotated into the yaw frame: (cφ sθ, −sφ, cφ cθ) ∝ (tx', ty', tz).
    let tx = c * t.x + s * t.y;
    let ty = -s * t.x + c * t.y;
    let theta = tx.atan2(t.z);
    let phi = (-ty).atan2((tx * tx + t.z * t.z).sqrt());
    (phi, theta)
}

/// Sample spacing of [`Reference::random`] [s].
pub const RANDOM_SAMPLE_DT: f64 = 0.02;
/// Time [`Reference::random`] samples before 0 and after its duration [s].
pub const RANDOM_LEAD_S: f64 = 2.0;

/// The limits of [`Reference::random`]. The defaults cover the seed's references (the spiral
/// and the figure-8 peak near 1.4 m/s, 2.2 m/s² and 4.1 m/s³).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomLimits {
    /// Length of the reference [s] (it holds its last position after). Default 40.
    pub duration: f64,
    /// Largest speed [m/s]. Default 1.5.
    pub max_speed: f64,
    /// Largest acceleration [m/s²]. Default 2.5.
    pub max_accel: f64,
    /// Largest jerk [m/s³]. Default 5.
    pub max_jerk: f64,
    /// Where it starts [m]. Default (0, 0, 1).
    pub start: [f64; 3],
    /// Amplitude factor of the vertical sinusoids. Default 0.4.
    pub vertical_scale: f64,
}

impl Default for RandomLimits {
    fn default() -> Self {
        Self {
            duration: 40.0,
            max_speed: 1.5,
            max_accel: 2.5,
            max_jerk: 5.0,
            start: [0.0, 0.0, 1.0],
            vertical_scale: 0.4,
        }
    }
}

impl RandomLimits {
    /// Every limit finite and `> 0` (`vertical_scale` `>= 0`), the duration at most a day, the
    /// start finite.
    pub fn validate(&self) -> Result<()> {
        let bad = |name, value| {
            Err(PlantError::InvalidParameter {
                name,
                value,
                reason: "must be finite and > 0",
            })
        };
        for (name, v) in [
            ("duration", self.duration),
            ("max_speed", self.max_speed),
            ("max_accel", self.max_accel),
            ("max_jerk", self.max_jerk),
        ] {
            if !v.is_finite() || v <= 0.0 {
                return bad(name, v);
            }
        }
        if self.duration > 86_400.0 {
            return Err(PlantError::InvalidParameter {
                name: "duration",
                value: self.duration,
                reason: "must be at most 86400 s",
            });
        }
        if !self.vertical_scale.is_finite() || self.vertical_scale < 0.0 {
            return Err(PlantError::InvalidParameter {
                name: "vertical_scale",
                value: self.vertical_scale,
                reason: "must be finite and >= 0",
            });
        }
        if let Some(v) = self.start.iter().find(|v| !v.is_finite()) {
            return Err(PlantError::InvalidParameter {
                name: "start",
                value: *v,
                reason: "must be finite",
            });
        }
        Ok(())
    }
}

/// A natural cubic spline through sampled positions, with linearly interpolated yaw.
///
/// Serializes as its samples, `{"times": [...], "positions": [[x, y, z], ...], "yaw": [...]}`;
/// deserializing builds the spline again ([`SampledReference::new`], with its checks).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "Samples", into = "Samples")]
pub struct SampledReference {
    times: Vec<f64>,
    positions: Vec<Vector3<f64>>,
    /// Second derivatives at the knots (natural spline: zero at both ends).
    second: Vec<Vector3<f64>>,
    yaw: Vec<f64>,
}

/// The serialized form of a [`SampledReference`].
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Samples {
    times: Vec<f64>,
    positions: Vec<[f64; 3]>,
    #[serde(default)]
    yaw: Option<Vec<f64>>,
}

impl From<SampledReference> for Samples {
    fn from(s: SampledReference) -> Self {
        Self {
            times: s.times,
            positions: s.positions.iter().map(|p| [p.x, p.y, p.z]).collect(),
            yaw: Some(s.yaw),
        }
    }
}

impl TryFrom<Samples> for SampledReference {
    type Error = PlantError;

    fn try_from(s: Samples) -> Result<Self> {
        let positions = s.positions.iter().map(|p| Vector3::from(*p)).collect();
        Self::new(s.times, positions, s.yaw)
    }
}

impl SampledReference {
    /// Build the spline; see [`Reference::from_samples`].
    pub fn new(
        times: Vec<f64>,
        positions: Vec<Vector3<f64>>,
        yaw: Option<Vec<f64>>,
    ) -> Result<Self> {
        let n = times.len();
        if n < 2 {
            return Err(PlantError::InvalidReference(format!(
                "need at least 2 samples, got {n}"
            )));
        }
        if positions.len() != n {
            return Err(PlantError::InvalidReference(format!(
                "{n} times but {} positions",
                positions.len()
            )));
        }
        let yaw = yaw.unwrap_or_else(|| vec![0.0; n]);
        if yaw.len() != n {
            return Err(PlantError::InvalidReference(format!(
                "{n} times but {} yaw values",
                yaw.len()
            )));
        }
        let finite = times.iter().chain(yaw.iter()).all(|v| v.is_finite())
            && positions.iter().all(|p| p.iter().all(|v| v.is_finite()));
        if !finite {
            return Err(PlantError::InvalidReference("non-finite sample".into()));
        }
        if times.windows(2).any(|w| w[1] <= w[0]) {
            return Err(PlantError::InvalidReference(
                "times must be strictly increasing".into(),
            ));
        }
        let second = natural_spline_second_derivatives(&times, &positions);
        Ok(Self {
            times,
            positions,
            second,
            yaw,
        })
    }

    /// Sample times [s].
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Sampled positions [m].
    pub fn positions(&self) -> &[Vector3<f64>] {
        &self.positions
    }

    /// Sampled yaw [rad].
    pub fn yaws(&self) -> &[f64] {
        &self.yaw
    }

    fn sample(&self, t: f64) -> RefSample {
        let n = self.times.len();
        if t <= self.times[0] || t >= self.times[n - 1] {
            let i = if t <= self.times[0] { 0 } else { n - 1 };
            return RefSample {
                position: self.positions[i],
                yaw: self.yaw[i],
                ..RefSample::default()
            };
        }
        // Interval [t_i, t_{i+1}] containing t.
        let i = self.times.partition_point(|&ti| ti <= t) - 1;
        let (t0, t1) = (self.times[i], self.times[i + 1]);
        let h = t1 - t0;
        let a = (t1 - t) / h;
        let b = (t - t0) / h;
        let (p0, p1) = (self.positions[i], self.positions[i + 1]);
        let (m0, m1) = (self.second[i], self.second[i + 1]);
        let position =
            p0 * a + p1 * b + (m0 * (a * a * a - a) + m1 * (b * b * b - b)) * (h * h / 6.0);
        let velocity =
            (p1 - p0) / h + (m1 * (3.0 * b * b - 1.0) - m0 * (3.0 * a * a - 1.0)) * (h / 6.0);
        let acceleration = m0 * a + m1 * b;
        let yaw = self.yaw[i] * a + self.yaw[i + 1] * b;
        RefSample {
            position,
            velocity,
            acceleration,
            yaw,
        }
    }
}

/// Second derivatives of the natural cubic spline (Thomas algorithm on the tridiagonal system).
fn natural_spline_second_derivatives(t: &[f64], p: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    let n = t.len();
    let mut m = vec![Vector3::zeros(); n];
    if n < 3 {
        return m;
    }
    let mut c_prime = vec![0.0; n];
    let mut d_prime = vec![Vector3::zeros(); n];
    for i in 1..n - 1 {
        let h0 = t[i] - t[i - 1];
        let h1 = t[i + 1] - t[i];
        let a = h0 / 6.0;
        let b = (h0 + h1) / 3.0;
        let c = h1 / 6.0;
        let d = (p[i + 1] - p[i]) / h1 - (p[i] - p[i - 1]) / h0;
        let denom = b - a * c_prime[i - 1];
        c_prime[i] = c / denom;
        d_prime[i] = (d - d_prime[i - 1] * a) / denom;
    }
    for i in (1..n - 1).rev() {
        m[i] = d_prime[i] - m[i + 1] * c_prime[i];
    }
    m
}

#[cfg(test)]
mod serde_samples {
    use super::*;

    #[test]
    fn samples_round_trip_through_serde_and_are_checked_on_the_way_in() {
        let p = vec![
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(1.0, 0.5, 1.0),
            Vector3::new(2.0, 0.0, 1.5),
        ];
        let s = SampledReference::new(vec![0.0, 1.0, 2.0], p, Some(vec![0.0, 0.1, 0.2])).unwrap();
        let json = serde_json::to_string(&s).unwrap();
        let back: SampledReference = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s);
        let bad = r#"{"times": [0.0, 0.0], "positions": [[0,0,0],[1,1,1]]}"#;
        let e = serde_json::from_str::<SampledReference>(bad).unwrap_err();
        assert!(e.to_string().contains("strictly increasing"), "{e}");
    }
}

#[cfg(test)]
mod random {
    use super::*;

    #[test]
    fn random_references_keep_their_limits_and_start_where_asked() {
        let limits = RandomLimits {
            start: [1.0, -2.0, 1.5],
            ..RandomLimits::default()
        };
        for seed in 0..20 {
            let r = Reference::random(seed, &limits).unwrap();
            let s0 = r.sample(0.0);
            assert!((s0.position - Vector3::new(1.0, -2.0, 1.5)).norm() < 1e-12);
            let (mut v, mut a, mut j) = (0.0f64, 0.0f64, 0.0f64);
            let dt = 0.01;
            let mut prev = r.sample(0.0).acceleration;
            for k in 1..=4000 {
                let s = r.sample(k as f64 * dt);
                v = v.max(s.velocity.norm());
                a = a.max(s.acceleration.norm());
                j = j.max(((s.acceleration - prev) / dt).norm());
                prev = s.acceleration;
            }
            // The spline through 0.02 s samples differs from the sinusoids by far below 1 %.
            assert!(v <= limits.max_speed * 1.01, "seed {seed}: speed {v}");
            assert!(a <= limits.max_accel * 1.01, "seed {seed}: accel {a}");
            assert!(j <= limits.max_jerk * 1.05, "seed {seed}: jerk {j}");
            // Scaled to the tightest limit: one of them is reached to within the worst case.
            assert!(
                v > 0.3 || a > 0.5,
                "seed {seed}: a reference that barely moves"
            );
        }
    }

    #[test]
    fn bad_limits_are_refused() {
        for l in [
            RandomLimits {
                max_speed: 0.0,
                ..Default::default()
            },
            RandomLimits {
                duration: f64::NAN,
                ..Default::default()
            },
            RandomLimits {
                vertical_scale: -1.0,
                ..Default::default()
            },
            RandomLimits {
                start: [0.0, f64::INFINITY, 0.0],
                ..Default::default()
            },
            RandomLimits {
                duration: 1e9,
                ..Default::default()
            },
        ] {
            assert!(Reference::random(0, &l).is_err(), "{l:?}");
        }
    }
}
