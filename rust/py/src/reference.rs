//! `Reference`: the seed's spiral and figure-8, hover, and sampled references.

use nalgebra::Vector3;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use quadnmpc_plant::reference::RandomLimits;
use quadnmpc_plant::{AttitudeRef, Reference};

use crate::convert::{finite_scalar, shape_err, vector, ArrayIn, Times};
use crate::errors::{IntoPyResult, Kind};
use crate::params::{params_or_default, PyQuadParams};

/// A reference trajectory; build it with one of the static constructors.
///
/// Every evaluation method takes ``t`` as a float (returning ``(k,)`` or a float) or a 1-D array
/// of times (returning ``(len(t), k)`` or ``(len(t),)``).
///
/// Pickling (``pickle``, ``copy``, Ray, multiprocessing) rebuilds it through the constructor
/// that made it, from the same numbers: the copy evaluates bit for bit as the original.
/// Two references compare equal when they are the same trajectory (the same kind and the same
/// numbers).
#[pyclass(name = "Reference", module = "quadnmpc._core", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct PyReference {
    pub(crate) inner: Reference,
}

/// Parse an attitude-reference name.
pub fn attitude_arg(name: &str) -> PyResult<AttitudeRef> {
    AttitudeRef::parse(name).ok_or_else(|| {
        Kind::InvalidParameter.err(format!(
            "unknown attitude reference `{name}`; expected \"zero\" or \"flat\""
        ))
    })
}

/// A `Reference` where a task goes (a [`crate::json::Special`]): the seed's by name, a user's
/// samples whole.
pub fn as_task<'py>(key: &str, v: &Bound<'py, PyAny>) -> Option<PyResult<Bound<'py, PyAny>>> {
    let r = v.cast::<PyReference>().ok()?;
    Some(
        quadnmpc_env::Task::of_reference(&r.get().inner)
            .ok_or_else(|| {
                Kind::InvalidParameter.err(format!(
                    "`{key}`: a hover other than at (0, 0, 1) with zero yaw is not a task; give \
                     Reference.from_samples of its point"
                ))
            })
            .and_then(|task| crate::json::special_value(v.py(), &task)),
    )
}

impl PyReference {
    /// Wrap a core reference.
    pub fn from_inner(inner: Reference) -> Self {
        Self { inner }
    }
}

#[pymethods]
impl PyReference {
    /// The seed's spiral ``x = sin t, y = cos t, z = t`` (climbs at 1 m/s; z up).
    #[staticmethod]
    fn spiral() -> Self {
        Self {
            inner: Reference::Spiral,
        }
    }

    /// The seed's figure-8 ``x = sin t, y = sin t cos t, z = 1``.
    #[staticmethod]
    fn figure8() -> Self {
        Self {
            inner: Reference::Figure8,
        }
    }

    /// Hold ``position`` ``(3,)`` [m] (default ``(0, 0, 1)``) with ``yaw`` [rad].
    ///
    /// Raises:
    ///     ShapeError: ``position`` is not ``(3,)``.
    ///     NonFiniteError: NaN or infinity.
    #[staticmethod]
    #[pyo3(signature = (position = None, yaw = 0.0))]
    fn hover(position: Option<&Bound<'_, PyAny>>, yaw: f64) -> PyResult<Self> {
        let p = match position {
            Some(p) => vector::<3>(p, "position")?,
            None => [0.0, 0.0, 1.0],
        };
        let yaw = finite_scalar(yaw, "yaw")?;
        Ok(Self {
            inner: Reference::hover(Vector3::from(p), yaw),
        })
    }

    /// A smooth random reference from ``seed`` (same seed, same reference): from ``start``,
    /// on each axis a sum of three sinusoids with random frequencies (0.2-1.0 rad/s), phases
    /// and amplitudes, scaled so that its speed, acceleration and jerk stay within the limits;
    /// sampled every 0.02 s from -2 s to ``duration`` + 2 s (a :meth:`from_samples` spline,
    /// held outside that).
    ///
    /// Arguments:
    ///     seed: the generator's seed.
    ///     **limits: ``duration`` (40 s), ``max_speed`` (1.5 m/s), ``max_accel`` (2.5 m/s^2),
    ///         ``max_jerk`` (5 m/s^3), ``start`` ((0, 0, 1) m), ``vertical_scale`` (0.4, the
    ///         z amplitudes' factor). The defaults cover the seed's spiral and figure-8.
    ///
    /// Raises:
    ///     InvalidParameterError: an unknown or invalid limit.
    #[staticmethod]
    #[pyo3(signature = (seed, **limits))]
    fn random(seed: u64, limits: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let l = crate::json::with_overrides(
            &RandomLimits::default(),
            limits,
            "random-reference limit",
            Kind::InvalidParameter,
        )?;
        Ok(Self {
            inner: Reference::random(seed, &l).py()?,
        })
    }

    /// A straight line from ``start`` ``(3,)`` [m] at constant ``velocity`` ``(3,)`` [m/s] for
    /// ``duration`` [s] (zero yaw), held at its end afterwards: a sampled reference (one sample
    /// per second), so it pickles and flies as :meth:`from_samples` does.
    ///
    /// Raises:
    ///     ShapeError: ``start`` or ``velocity`` is not ``(3,)``.
    ///     NonFiniteError: NaN or infinity.
    ///     InvalidParameterError: ``duration`` not in (0, 86400] s.
    #[staticmethod]
    fn line(
        start: &Bound<'_, PyAny>,
        velocity: &Bound<'_, PyAny>,
        duration: f64,
    ) -> PyResult<Self> {
        let start = vector::<3>(start, "start")?;
        let velocity = vector::<3>(velocity, "velocity")?;
        Ok(Self {
            inner: Reference::line(start, velocity, duration).py()?,
        })
    }

    /// A natural cubic spline through samples (held constant outside their span).
    ///
    /// Arguments:
    ///     times: ``(n,)`` strictly increasing times [s], n >= 2.
    ///     positions: ``(n, 3)`` positions [m].
    ///     yaw: optional ``(n,)`` yaw [rad], linearly interpolated (default 0).
    ///
    /// Raises:
    ///     ShapeError: shapes disagree.
    ///     InvalidReferenceError: fewer than 2 samples, non-increasing times, non-finite values.
    #[staticmethod]
    #[pyo3(signature = (times, positions, yaw = None))]
    fn from_samples(
        times: &Bound<'_, PyAny>,
        positions: &Bound<'_, PyAny>,
        yaw: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let t = ArrayIn::new(times, "times")?;
        let [n] = t.shape() else {
            return Err(shape_err("times", "(n,)", t.shape()));
        };
        let n = *n;
        let p = ArrayIn::new(positions, "positions")?;
        p.expect_shape(&[n, 3])?;
        let pv = p.values();
        let positions: Vec<Vector3<f64>> = pv
            .chunks_exact(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect();
        let yaw = match yaw {
            Some(y) if !y.is_none() => {
                let y = ArrayIn::new(y, "yaw")?;
                y.expect_shape(&[n])?;
                Some(y.values().into_owned())
            }
            _ => None,
        };
        Ok(Self {
            inner: Reference::from_samples(t.values().into_owned(), positions, yaw).py()?,
        })
    }

    /// ``"spiral"``, ``"figure8"`` or ``"hover"`` (at (0, 0, 1)).
    ///
    /// Raises:
    ///     InvalidReferenceError: unknown name.
    #[staticmethod]
    fn by_name(name: &str) -> PyResult<Self> {
        Ok(Self {
            inner: Reference::by_name(name).py()?,
        })
    }

    /// ``"spiral"``, ``"figure8"``, ``"hover"``, ``"samples"`` or ``"offset"``.
    #[getter]
    fn name(&self) -> &'static str {
        self.inner.name()
    }

    /// This reference translated by ``offset`` [m] (same velocity, acceleration and yaw): one
    /// vehicle's place in a formation. A hover moves its target; a zero offset returns an equal
    /// reference.
    ///
    /// Raises:
    ///     ShapeError: ``offset`` is not ``(3,)``.
    ///     NonFiniteError: NaN or infinity.
    fn shifted(&self, offset: &Bound<'_, PyAny>) -> PyResult<Self> {
        let offset = vector::<3>(offset, "offset")?;
        Ok(Self {
            inner: self.inner.clone().offset(Vector3::from(offset)),
        })
    }

    /// Position [m]: ``(3,)`` or ``(len(t), 3)``.
    ///
    /// Raises:
    ///     ShapeError: ``t`` is not a float or 1-D.
    ///     NonFiniteError: ``t`` is not finite.
    fn position<'py>(&self, py: Python<'py>, t: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        Times::new(t)?.map(py, 3, |t, out| {
            out.extend_from_slice(self.inner.sample(t).position.as_slice())
        })
    }

    /// Velocity [m/s]: ``(3,)`` or ``(len(t), 3)``.
    fn velocity<'py>(&self, py: Python<'py>, t: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        Times::new(t)?.map(py, 3, |t, out| {
            out.extend_from_slice(self.inner.sample(t).velocity.as_slice())
        })
    }

    /// Acceleration [m/s^2]: ``(3,)`` or ``(len(t), 3)``.
    fn acceleration<'py>(
        &self,
        py: Python<'py>,
        t: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        Times::new(t)?.map(py, 3, |t, out| {
            out.extend_from_slice(self.inner.sample(t).acceleration.as_slice())
        })
    }

    /// Yaw [rad]: a float, or ``(len(t),)`` for an array of times.
    fn yaw<'py>(&self, py: Python<'py>, t: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        Times::new(t)?.map(py, 0, |t, out| out.push(self.inner.sample(t).yaw))
    }

    /// Full 12-state reference: ``(12,)`` or ``(len(t), 12)``.
    ///
    /// Arguments:
    ///     t: time(s) [s].
    ///     attitude: ``"zero"`` (the seed's: roll = pitch = 0, rates 0) or ``"flat"`` (roll and
    ///         pitch whose thrust direction produces the reference acceleration).
    ///     params: vehicle parameters for ``"flat"`` (gravity); default the seed's.
    ///
    /// Raises:
    ///     InvalidParameterError: unknown ``attitude``.
    #[pyo3(signature = (t, attitude = "zero", params = None))]
    fn state<'py>(
        &self,
        py: Python<'py>,
        t: &Bound<'py, PyAny>,
        attitude: &str,
        params: Option<&Bound<'py, PyQuadParams>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let att = attitude_arg(attitude)?;
        let p = params_or_default(params);
        Times::new(t)?.map(py, 12, |t, out| {
            out.extend_from_slice(self.inner.state(t, att, &p).as_slice())
        })
    }

    /// Pickle support (Ray, multiprocessing): rebuilt through the constructor that made it, from
    /// the same numbers, so the copy evaluates bit for bit as the original.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let cls = py.get_type::<Self>();
        match &slf.get().inner {
            Reference::Hover { position, yaw } => Ok((
                cls.getattr("hover")?,
                PyTuple::new(
                    py,
                    [
                        [position.x, position.y, position.z]
                            .into_pyobject(py)?
                            .into_any(),
                        yaw.into_pyobject(py)?.into_any(),
                    ],
                )?,
            )),
            Reference::Samples(s) => {
                let positions: Vec<[f64; 3]> =
                    s.positions().iter().map(|p| [p.x, p.y, p.z]).collect();
                Ok((
                    cls.getattr("from_samples")?,
                    PyTuple::new(
                        py,
                        [
                            s.times().into_pyobject(py)?.into_any(),
                            positions.into_pyobject(py)?.into_any(),
                            s.yaws().into_pyobject(py)?.into_any(),
                        ],
                    )?,
                ))
            }
            Reference::Offset { base, offset } => {
                let base = Bound::new(py, Self::from_inner((**base).clone()))?;
                Ok((
                    base.getattr("shifted")?,
                    PyTuple::new(py, [[offset.x, offset.y, offset.z]])?,
                ))
            }
            other => Ok((cls.getattr("by_name")?, PyTuple::new(py, [other.name()])?)),
        }
    }

    fn __repr__(&self) -> String {
        match &self.inner {
            Reference::Hover { position, yaw } => format!(
                "Reference.hover(position=({}, {}, {}), yaw={})",
                position.x, position.y, position.z, yaw
            ),
            Reference::Samples(s) => {
                format!("Reference.from_samples(<{} samples>)", s.times().len())
            }
            Reference::Offset { base, offset } => format!(
                "{}.shifted(({}, {}, {}))",
                Self::from_inner((**base).clone()).__repr__(),
                offset.x,
                offset.y,
                offset.z
            ),
            other => format!("Reference.{}()", other.name()),
        }
    }
}
