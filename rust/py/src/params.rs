//! `QuadParams`: the physical parameters, validated on construction.

use pyo3::prelude::*;
use pyo3::types::PyDict;
use quadnmpc_plant::QuadParams;

use crate::errors::{IntoPyResult, Kind};

/// Physical parameters of the quadcopter, immutable; defaults are the seed's table.
///
/// Arguments:
///     **overrides: any of ``mass`` [kg] (2.0), ``gravity`` [m/s^2] (9.81), ``ixx``, ``iyy``,
///         ``izz`` [kg m^2] (1.2, 1.2, 2.3), ``arm_length`` [m] (0.25), ``thrust_coeff``
///         [N s^2] (1.0), ``drag_coeff`` [N m s^2] (0.2).
///
/// Raises:
///     InvalidParameterError: unknown keyword, non-float value, or a value out of its domain
///         (mass, inertias, arm length, thrust coefficient must be finite and > 0; gravity and
///         drag coefficient finite and >= 0).
#[pyclass(name = "QuadParams", module = "quadnmpc._core", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct PyQuadParams {
    pub(crate) inner: QuadParams,
}

/// Apply keyword overrides `kwargs` to `base`, then validate.
pub fn with_overrides(
    base: QuadParams,
    kwargs: Option<&Bound<'_, PyDict>>,
) -> PyResult<QuadParams> {
    let p = crate::json::with_overrides(&base, kwargs, "parameter", Kind::InvalidParameter)?;
    p.validate().py()?;
    Ok(p)
}

/// The params of an optional `QuadParams` argument (defaults when `None`).
pub fn params_or_default(p: Option<&Bound<'_, PyQuadParams>>) -> QuadParams {
    p.map(|p| p.get().inner).unwrap_or_default()
}

#[pymethods]
impl PyQuadParams {
    #[new]
    #[pyo3(signature = (**overrides))]
    fn new(overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        Ok(Self {
            inner: with_overrides(QuadParams::default(), overrides)?,
        })
    }

    /// A copy with some fields replaced (validated as in the constructor).
    ///
    /// Raises:
    ///     InvalidParameterError: as for the constructor.
    #[pyo3(signature = (**overrides))]
    fn replace(&self, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        Ok(Self {
            inner: with_overrides(self.inner, overrides)?,
        })
    }

    /// Mass m [kg].
    #[getter]
    fn mass(&self) -> f64 {
        self.inner.mass
    }
    /// Gravitational acceleration g [m/s^2] (acts along -z).
    #[getter]
    fn gravity(&self) -> f64 {
        self.inner.gravity
    }
    /// Moment of inertia about body x [kg m^2].
    #[getter]
    fn ixx(&self) -> f64 {
        self.inner.ixx
    }
    /// Moment of inertia about body y [kg m^2].
    #[getter]
    fn iyy(&self) -> f64 {
        self.inner.iyy
    }
    /// Moment of inertia about body z [kg m^2].
    #[getter]
    fn izz(&self) -> f64 {
        self.inner.izz
    }
    /// Rotor-to-centre distance L [m].
    #[getter]
    fn arm_length(&self) -> f64 {
        self.inner.arm_length
    }
    /// Thrust coefficient alpha [N s^2].
    #[getter]
    fn thrust_coeff(&self) -> f64 {
        self.inner.thrust_coeff
    }
    /// Drag coefficient beta [N m s^2].
    #[getter]
    fn drag_coeff(&self) -> f64 {
        self.inner.drag_coeff
    }
    /// Per-rotor input that holds hover, m g / (4 alpha) [rad^2/s^2].
    #[getter]
    fn hover_input(&self) -> f64 {
        self.inner.hover_input()
    }

    /// Field names, in order.
    #[classattr]
    fn fields() -> Vec<&'static str> {
        QuadParams::FIELDS.to_vec()
    }

    /// Returns:
    /// every field by name, in ``QuadParams.fields`` order.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for name in QuadParams::FIELDS {
            d.set_item(name, self.inner.get(name))?;
        }
        Ok(d)
    }

    fn __repr__(&self) -> String {
        self.repr()
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        let rebuild = py.import("quadnmpc._core")?.getattr("_params_from_dict")?;
        Ok((rebuild, (slf.get().to_dict(py)?,)))
    }
}

impl PyQuadParams {
    /// `QuadParams(mass=2.0, ...)`.
    pub(crate) fn repr(&self) -> String {
        let fields: Vec<String> = QuadParams::FIELDS
            .iter()
            .map(|n| format!("{n}={}", fmt_float(self.inner.get(n).unwrap_or(f64::NAN))))
            .collect();
        format!("QuadParams({})", fields.join(", "))
    }
}

/// Rebuild ``QuadParams`` from ``to_dict()`` (pickle support).
#[pyfunction]
pub fn _params_from_dict(d: &Bound<'_, PyDict>) -> PyResult<PyQuadParams> {
    Ok(PyQuadParams {
        inner: with_overrides(QuadParams::default(), Some(d))?,
    })
}

/// Python-like float rendering (`2.0`, not `2`).
pub fn fmt_float(v: f64) -> String {
    if v.is_finite() && v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{v:.1}")
    } else {
        format!("{v}")
    }
}
