//! `Disturbance`: a piecewise-constant external wrench schedule.

use nalgebra::Vector3;
use pyo3::prelude::*;
use quadnmpc_plant::{Disturbance, Wrench};

use crate::convert::{array1, finite_scalar, vector, Times};
use crate::dynamics::wrench_arg;
use crate::errors::{IntoPyResult, Kind};

/// A piecewise-constant external wrench: force [N] (inertial frame) and torque [N m] (body).
#[pyclass(name = "Disturbance", module = "quadnmpc._core", frozen)]
#[derive(Debug, Clone)]
pub struct PyDisturbance {
    pub(crate) inner: Disturbance,
}

/// A wrench as `[fx, fy, fz, tx, ty, tz]`.
pub(crate) fn wrench_vec(w: &Wrench) -> Vec<f64> {
    w.force.iter().chain(w.torque.iter()).copied().collect()
}

#[pymethods]
impl PyDisturbance {
    /// No disturbance.
    #[staticmethod]
    fn none() -> Self {
        Self {
            inner: Disturbance::none(),
        }
    }

    /// A force step of ``amplitude`` [N] along the unit ``axis`` (default +x) from
    /// ``t_start`` [s]: the seed's "step of amplitude 5 at 15 s".
    ///
    /// Raises:
    ///     InvalidParameterError: zero or non-finite axis, non-finite amplitude.
    ///     NonFiniteError: non-finite ``t_start``.
    #[staticmethod]
    #[pyo3(signature = (axis = None, amplitude = 5.0, t_start = 15.0))]
    fn seed_step(axis: Option<&Bound<'_, PyAny>>, amplitude: f64, t_start: f64) -> PyResult<Self> {
        let axis = match axis {
            Some(a) => vector::<3>(a, "axis")?,
            None => [1.0, 0.0, 0.0],
        };
        let t_start = finite_scalar(t_start, "t_start")?;
        Ok(Self {
            inner: Disturbance::force_step(t_start, Vector3::from(axis), amplitude).py()?,
        })
    }

    /// A constant force ``(3,)`` [N] and optional torque ``(3,)`` [N m] for all time.
    ///
    /// Raises:
    ///     ShapeError: wrong shape.
    ///     NonFiniteError: NaN or infinity.
    #[staticmethod]
    #[pyo3(signature = (force, torque = None))]
    fn constant(force: &Bound<'_, PyAny>, torque: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let f = vector::<3>(force, "force")?;
        let tq = match torque {
            Some(t) if !t.is_none() => vector::<3>(t, "torque")?,
            _ => [0.0; 3],
        };
        Ok(Self {
            inner: Disturbance::constant(Wrench {
                force: Vector3::from(f),
                torque: Vector3::from(tq),
            }),
        })
    }

    /// From ``[(t_start, force (3,) or wrench (6,)), ...]``; each applies until the next start.
    ///
    /// Raises:
    ///     InvalidParameterError: empty list or non-increasing times.
    ///     ShapeError: wrong shape.
    ///     NonFiniteError: NaN or infinity.
    #[staticmethod]
    fn piecewise(segments: Vec<(f64, Bound<'_, PyAny>)>) -> PyResult<Self> {
        let mut out = Vec::with_capacity(segments.len());
        for (t, w) in &segments {
            let t = finite_scalar(*t, "t_start")?;
            out.push((t, wrench_arg(Some(w), "wrench")?));
        }
        if out.is_empty() {
            return Err(Kind::InvalidParameter
                .err("`segments` is empty; use Disturbance.none() for no disturbance"));
        }
        Ok(Self {
            inner: Disturbance::piecewise(out).py()?,
        })
    }

    /// ``[Fx, Fy, Fz, tau_x, tau_y, tau_z]`` at ``t``: ``(6,)`` or ``(len(t), 6)``.
    fn wrench_at<'py>(
        &self,
        py: Python<'py>,
        t: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        Times::new(t)?.map(py, 6, |t, out| {
            out.extend(wrench_vec(&self.inner.wrench_at(t)))
        })
    }

    /// Force [N] at ``t``: ``(3,)`` or ``(len(t), 3)``.
    fn force_at<'py>(&self, py: Python<'py>, t: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        Times::new(t)?.map(py, 3, |t, out| {
            out.extend_from_slice(self.inner.wrench_at(t).force.as_slice())
        })
    }

    /// First time [s] at which the wrench becomes non-zero.
    #[getter]
    fn onset(&self) -> Option<f64> {
        self.inner.onset()
    }

    /// True if the schedule never applies a wrench.
    fn is_none(&self) -> bool {
        self.inner.is_none()
    }

    /// ``[(t_start, wrench (6,)), ...]``.
    #[getter]
    fn segments<'py>(&self, py: Python<'py>) -> Vec<(f64, Bound<'py, PyAny>)> {
        self.inner
            .segments()
            .iter()
            .map(|(t, w)| (*t, array1(py, wrench_vec(w)).into_any()))
            .collect()
    }

    fn __repr__(&self) -> String {
        if self.inner.is_none() {
            return "Disturbance.none()".into();
        }
        let segs: Vec<String> = self
            .inner
            .segments()
            .iter()
            .map(|(t, w)| format!("({t}, {:?})", wrench_vec(w)))
            .collect();
        format!("Disturbance.piecewise([{}])", segs.join(", "))
    }
}
