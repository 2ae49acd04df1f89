//! Free functions: the continuous dynamics, its Jacobians and the discrete step with Jacobians.

use nalgebra::Vector3;
use numpy::PyArray1;
use pyo3::prelude::*;
use quadnmpc_plant::{
    dynamics as plant_dynamics, dynamics_jacobians as plant_jacobians, step_substeps_jacobians,
    Input, Integrator, State, Wrench,
};

use crate::convert::{array1, array2, finite_scalar, row_major, vector, ArrayIn};
use crate::errors::Kind;
use crate::params::{params_or_default, PyQuadParams};

/// Read an optional external force `(3,)` [N] or wrench `(6,)` `[F, τ]`.
pub fn wrench_arg(obj: Option<&Bound<'_, PyAny>>, name: &'static str) -> PyResult<Wrench> {
    let Some(obj) = obj else {
        return Ok(Wrench::ZERO);
    };
    if obj.is_none() {
        return Ok(Wrench::ZERO);
    }
    let a = ArrayIn::new(obj, name)?;
    match a.shape() {
        [3] | [6] => {
            let v = a.finite_values()?;
            let force = Vector3::new(v[0], v[1], v[2]);
            let torque = if v.len() == 6 {
                Vector3::new(v[3], v[4], v[5])
            } else {
                Vector3::zeros()
            };
            Ok(Wrench { force, torque })
        }
        s => Err(crate::convert::shape_err(
            name,
            "(3,) force or (6,) [force, torque]",
            s,
        )),
    }
}

/// Read a state `(12,)`.
pub fn state_arg(obj: &Bound<'_, PyAny>) -> PyResult<State> {
    Ok(State::from(vector::<12>(obj, "state")?))
}

/// Read an input `(4,)`.
pub fn input_arg(obj: &Bound<'_, PyAny>) -> PyResult<Input> {
    Ok(Input::from(vector::<4>(obj, "u")?))
}

/// Continuous dynamics of the seed's model, ``X_dot = f(X, U, w)``.
///
/// Arguments:
///     state: ``(12,)`` state.
///     u: ``(4,)`` input.
///     params: vehicle parameters (default: the seed's).
///     force: external force ``(3,)`` [N] in the inertial frame, or wrench ``(6,)``
///         ``[Fx, Fy, Fz, tau_x, tau_y, tau_z]`` (torque [N m] about the body axes); None = 0.
///
/// Returns:
///     ``(12,)`` state derivative.
///
/// Raises:
///     ShapeError: an argument has the wrong shape or is not numeric.
///     NonFiniteError: an argument contains NaN or infinity.
#[pyfunction]
#[pyo3(signature = (state, u, params = None, force = None))]
pub fn dynamics<'py>(
    py: Python<'py>,
    state: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyQuadParams>>,
    force: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let x = state_arg(state)?;
    let u = input_arg(u)?;
    let w = wrench_arg(force, "force")?;
    let p = params_or_default(params);
    Ok(array1(
        py,
        plant_dynamics(&p, &x, &u, &w).as_slice().to_vec(),
    ))
}

/// Analytic Jacobians of :func:`dynamics` (independent of the external wrench).
///
/// Arguments:
///     state: ``(12,)`` state.
///     u: ``(4,)`` input.
///     params: vehicle parameters (default: the seed's).
///
/// Returns:
///     ``(A, B)``: ``A = df/dX`` ``(12, 12)`` and ``B = df/dU`` ``(12, 4)``.
///
/// Raises:
///     ShapeError: wrong shape.
///     NonFiniteError: NaN or infinity.
#[pyfunction]
#[pyo3(signature = (state, u, params = None))]
pub fn dynamics_jacobians<'py>(
    py: Python<'py>,
    state: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyQuadParams>>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let x = state_arg(state)?;
    let u = input_arg(u)?;
    let p = params_or_default(params);
    let (a, b) = plant_jacobians(&p, &x, &u);
    Ok((
        array2(py, 12, 12, row_major(&a))?.into_any(),
        array2(py, 12, 4, row_major(&b))?.into_any(),
    ))
}

/// Parse an integrator name.
pub fn integrator_arg(method: &str) -> PyResult<Integrator> {
    Integrator::parse(method).ok_or_else(|| {
        Kind::InvalidParameter.err(format!(
            "unknown integration method `{method}`; expected \"rk4\" or \"euler\""
        ))
    })
}

/// Read a time step: finite and `> 0`.
pub fn dt_arg(dt: f64) -> PyResult<f64> {
    let dt = finite_scalar(dt, "dt")?;
    if dt <= 0.0 {
        return Err(Kind::InvalidParameter.err(format!("`dt` must be > 0, got {dt}")));
    }
    Ok(dt)
}

/// Read a substep count in `1..=10000`.
pub fn substeps_arg(substeps: i64) -> PyResult<usize> {
    match usize::try_from(substeps) {
        Ok(n) if (1..=10_000).contains(&n) => Ok(n),
        _ => {
            Err(Kind::InvalidParameter
                .err(format!("`substeps` must be in 1..=10000, got {substeps}")))
        }
    }
}

/// One discrete step (zero-order hold on ``u`` and ``force``) with its Jacobians.
///
/// Arguments:
///     state: ``(12,)`` state.
///     u: ``(4,)`` input.
///     dt: step length [s], > 0.
///     params: vehicle parameters (default: the seed's).
///     method: ``"rk4"`` or ``"euler"`` (the seed's discretisation).
///     force: ``(3,)`` force [N] or ``(6,)`` wrench, held over the step; None = 0.
///     substeps: equal substeps of ``dt / substeps``, in 1..=10000.
///
/// Returns:
///     ``(X_next (12,), dX_next/dX (12, 12), dX_next/dU (12, 4))``.
///
/// Raises:
///     ShapeError: wrong shape.
///     NonFiniteError: NaN or infinity.
///     InvalidParameterError: ``dt <= 0``, unknown ``method``, ``substeps`` out of range.
#[pyfunction]
#[pyo3(signature = (state, u, dt, params = None, method = "rk4", force = None, substeps = 1))]
#[allow(clippy::too_many_arguments)]
pub fn step_jacobians<'py>(
    py: Python<'py>,
    state: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
    dt: f64,
    params: Option<&Bound<'py, PyQuadParams>>,
    method: &str,
    force: Option<&Bound<'py, PyAny>>,
    substeps: i64,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let x = state_arg(state)?;
    let u = input_arg(u)?;
    let dt = dt_arg(dt)?;
    let method = integrator_arg(method)?;
    let w = wrench_arg(force, "force")?;
    let substeps = substeps_arg(substeps)?;
    let p = params_or_default(params);
    let (xn, a, b) = step_substeps_jacobians(method, &p, &x, &u, &w, dt, substeps);
    Ok((
        array1(py, xn.as_slice().to_vec()).into_any(),
        array2(py, 12, 12, row_major(&a))?.into_any(),
        array2(py, 12, 4, row_major(&b))?.into_any(),
    ))
}
