//! `NmpcResult` (one solve) and `NmpcBatchResult` (a batch of solves): the records `Nmpc`
//! returns, with NumPy views of their arrays.

use numpy::PyArray1;
use pyo3::prelude::*;
use quadnmpc_nmpc::{BatchItem, NmpcSolution};
use quadnmpc_plant::NU;

use crate::convert::{array1, array2};
use crate::disturbance::wrench_vec;

/// One NMPC solve. Whatever the status, ``u`` is finite and within ``[u_min, u_max]``.
#[pyclass(name = "NmpcResult", module = "quadnmpc._core", frozen)]
pub struct PyNmpcResult {
    pub(super) inner: NmpcSolution,
}

fn rows<'py, const C: usize>(
    py: Python<'py>,
    v: &[nalgebra::SVector<f64, C>],
) -> PyResult<Bound<'py, PyAny>> {
    let flat: Vec<f64> = v.iter().flat_map(|x| x.iter().copied()).collect();
    Ok(array2(py, v.len(), C, flat)?.into_any())
}

#[pymethods]
impl PyNmpcResult {
    /// The input to apply now, ``(4,)``.
    #[getter]
    fn u<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, self.inner.u.as_slice().to_vec())
    }

    /// How the solve ended (see ``_NmpcStatus``).
    #[getter]
    fn status(&self) -> &'static str {
        self.inner.status.name()
    }

    /// OCP cost ``J`` of the returned plan (NaN for a fallback).
    #[getter]
    fn cost(&self) -> f64 {
        self.inner.cost
    }

    /// SQP iterations (QPs solved) in this call.
    #[getter]
    fn iterations(&self) -> u32 {
        self.inner.sqp_iterations
    }

    /// Clarabel interior-point iterations, summed over the QPs (0 for a QP solved by the
    /// shortcut, see ``qp.unconstrained_shortcut``).
    #[getter]
    fn qp_iterations(&self) -> u32 {
        self.inner.qp_iterations
    }

    /// Wall time of the solve [s], measured in Rust.
    #[getter]
    fn solve_time(&self) -> f64 {
        self.inner.solve_time_s
    }

    /// Scaled KKT residual of the returned iterate (NaN for a fallback).
    #[getter]
    fn kkt_residual(&self) -> f64 {
        self.inner.kkt_residual
    }

    /// True if ``u`` is a fallback (the shifted previous plan, else hover thrust).
    #[getter]
    fn fallback(&self) -> bool {
        self.inner.fallback
    }

    /// Predicted states ``X(k) .. X(k+N)``, ``(N + 1, 12)``.
    #[getter]
    fn x_pred<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        rows(py, &self.inner.x_pred)
    }

    /// Planned inputs ``U(k) .. U(k+N-1)``, ``(N, 4)``.
    #[getter]
    fn u_pred<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        rows(py, &self.inner.u_pred)
    }

    /// Wrench ``[F, tau]`` fed to the prediction model (the disturbance estimate), ``(6,)``.
    #[getter]
    fn disturbance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, wrench_vec(&self.inner.disturbance))
    }

    fn __repr__(&self) -> String {
        format!(
            "NmpcResult(status={:?}, u={:?}, cost={:.6}, iterations={}, solve_time={:.3e}, fallback={})",
            self.inner.status.name(),
            self.inner.u.as_slice(),
            self.inner.cost,
            self.inner.sqp_iterations,
            self.inner.solve_time_s,
            self.inner.fallback
        )
    }
}

/// A batch solve of ``n`` independent OCPs.
#[pyclass(name = "NmpcBatchResult", module = "quadnmpc._core", frozen)]
pub struct PyNmpcBatchResult {
    pub(super) u: Vec<f64>,
    pub(super) items: Vec<BatchItem>,
}

#[pymethods]
impl PyNmpcBatchResult {
    /// Inputs ``(n, 4)``, finite and within the bounds.
    #[getter]
    fn u<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(array2(py, self.items.len(), NU, self.u.clone())?.into_any())
    }

    /// Status of each item (as :attr:`NmpcResult.status`).
    #[getter]
    fn status(&self) -> Vec<&'static str> {
        self.items.iter().map(|i| i.status.name()).collect()
    }

    /// ``(n,)``: the item's input is a fallback — the solver's own flag, as
    /// :attr:`NmpcResult.fallback` of the same solve (a QP failure after the first SQP iteration
    /// keeps the iterate: status ``"qp_failure"``, no fallback).
    // The flag is `NmpcSolution::fallback` of each item.
    #[getter]
    fn fallback<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<bool> = self.items.iter().map(|i| i.fallback).collect();
        Ok(numpy::PyArray1::from_vec(py, v).into_any())
    }

    /// ``(n,)`` float64: each item's OCP cost ``J`` (``NaN`` for a fallback).
    #[getter]
    fn cost<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<f64> = self.items.iter().map(|i| i.cost).collect();
        Ok(numpy::PyArray1::from_vec(py, v).into_any())
    }

    /// ``(n,)`` int64: each item's SQP iterations.
    #[getter]
    fn iterations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<i64> = self
            .items
            .iter()
            .map(|i| i64::from(i.sqp_iterations))
            .collect();
        Ok(numpy::PyArray1::from_vec(py, v).into_any())
    }

    fn __len__(&self) -> usize {
        self.items.len()
    }
}
