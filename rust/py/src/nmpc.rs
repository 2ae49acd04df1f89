//! The NMPC expert: `Nmpc`, its per-solve `NmpcResult` and batch `NmpcBatchResult`.
//!
//! Settings are the `quadnmpc_nmpc::NmpcSettings` struct: a preset's values, deep-merged with the
//! keyword overrides (nested dicts for `qp`, `estimator`, `soft`), deserialized by serde — so the
//! field names, defaults and validation live only in the Rust crate.

use nalgebra::Vector3;
use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use quadnmpc_nmpc::{
    solve_batch, BatchItem, BatchReference, Nmpc, NmpcError, NmpcSettings, NmpcSolution,
    ReferenceWindow,
};
use quadnmpc_plant::sim::Controller;
use quadnmpc_plant::{QuadParams, Reference, State, Wrench, NU, NX};
use serde_json::Value;

use crate::convert::{array1, array2, shape_err, ArrayIn, Times};
use crate::dynamics::state_arg;
use crate::errors::{plant_err, Kind};
use crate::json::serialize;
use crate::params::{params_or_default, PyQuadParams};
use crate::reference::PyReference;

/// Map an NMPC error onto its typed Python exception.
pub fn nmpc_err(e: NmpcError) -> PyErr {
    match e {
        NmpcError::InvalidSetting { .. } => Kind::InvalidParameter.err(e.to_string()),
        NmpcError::Shape { .. } => Kind::Shape.err(e.to_string()),
        NmpcError::QpSetup(_) => Kind::Controller.err(e.to_string()),
        NmpcError::Plant(p) => plant_err(p),
    }
}

/// A Python value (scalars, str, None, dicts, lists/tuples/arrays) as JSON.
fn to_json(key: &str, v: &Bound<'_, PyAny>) -> PyResult<Value> {
    if v.is_none() {
        return Ok(Value::Null);
    }
    if let Ok(b) = v.cast::<PyBool>() {
        return Ok(Value::Bool(b.is_true()));
    }
    if v.cast::<PyInt>().is_ok() {
        let i: i64 = v
            .extract()
            .map_err(|_| Kind::InvalidParameter.err(format!("`{key}` is out of range")))?;
        return Ok(Value::Number(i.into()));
    }
    if let Ok(s) = v.cast::<PyString>() {
        return Ok(Value::String(s.to_str()?.to_string()));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut m = serde_json::Map::new();
        for (k, x) in d.iter() {
            let k: String = k.extract()?;
            let path = format!("{key}.{k}");
            m.insert(k, to_json(&path, &x)?);
        }
        return Ok(Value::Object(m));
    }
    if v.cast::<PyList>().is_ok()
        || v.cast::<PyTuple>().is_ok()
        || v.cast::<numpy::PyUntypedArray>().is_ok()
    {
        let items: Vec<Bound<'_, PyAny>> = v.try_iter()?.collect::<PyResult<_>>()?;
        return items
            .iter()
            .map(|x| to_json(key, x))
            .collect::<PyResult<Vec<_>>>()
            .map(Value::Array);
    }
    if v.cast::<PyFloat>().is_ok() || v.extract::<f64>().is_ok() {
        let f: f64 = v.extract()?;
        return serde_json::Number::from_f64(f)
            .map(Value::Number)
            .ok_or_else(|| Kind::NonFinite.err(format!("non-finite value in `{key}`")));
    }
    Err(Kind::InvalidParameter.err(format!(
        "`{key}` must be a number, bool, string, None, list or dict"
    )))
}

/// Merge `over` into `base` recursively; unknown keys raise `InvalidParameterError`.
fn merge(base: &mut Value, over: Value, path: &str) -> PyResult<()> {
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                let sub = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v, &sub)?,
                    None => {
                        let mut known: Vec<&str> = b.keys().map(String::as_str).collect();
                        known.sort_unstable();
                        return Err(Kind::InvalidParameter.err(format!(
                            "unknown NMPC setting `{sub}`; expected one of {}",
                            known.join(", ")
                        )));
                    }
                }
            }
            Ok(())
        }
        (slot, v) => {
            *slot = v;
            Ok(())
        }
    }
}

/// The settings of `preset` with `overrides` applied, validated.
fn settings_from(preset: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<NmpcSettings> {
    let mut base = match preset {
        "paper" => NmpcSettings::paper(),
        "tuned" => NmpcSettings::tuned(),
        other => {
            return Err(Kind::InvalidParameter.err(format!(
                "unknown preset `{other}`; expected \"paper\" or \"tuned\""
            )))
        }
    };
    // `mode="rti"` starts from the preset's RTI variant (`NmpcSettings::rti`); the other
    // overrides still apply on top of it.
    if let Some(d) = overrides {
        if let Some(mode) = d.get_item("mode")? {
            if mode.extract::<String>().is_ok_and(|m| m == "rti") {
                base = base.rti();
            }
        }
    }
    let mut v = serde_json::to_value(&base)
        .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))?;
    if let Some(d) = overrides {
        for (k, x) in d.iter() {
            let k: String = k.extract()?;
            let value = to_json(&k, &x)?;
            let mut one = serde_json::Map::new();
            one.insert(k, value);
            merge(&mut v, Value::Object(one), "")?;
        }
    }
    let s: NmpcSettings = serde_json::from_value(v)
        .map_err(|e| Kind::InvalidParameter.err(format!("invalid NMPC setting: {e}")))?;
    s.validate().map_err(nmpc_err)?;
    Ok(s)
}

/// A reference argument of `solve`, owned so the GIL can be released during the solve.
enum RefArg {
    Trajectory(Reference),
    States(Vec<State>),
    Positions(Vec<Vector3<f64>>),
}

impl RefArg {
    fn window(&self) -> ReferenceWindow<'_> {
        match self {
            RefArg::Trajectory(r) => ReferenceWindow::Trajectory(r),
            RefArg::States(s) => ReferenceWindow::States(s),
            RefArg::Positions(p) => ReferenceWindow::Positions(p),
        }
    }
}

/// The horizon's reference from a `Reference`, a task name, an `(N, 3)` or `(N, 12)` array.
fn reference_arg(obj: &Bound<'_, PyAny>, horizon: usize) -> PyResult<RefArg> {
    if let Ok(r) = obj.cast::<PyReference>() {
        return Ok(RefArg::Trajectory(r.get().inner.clone()));
    }
    if let Ok(name) = obj.cast::<PyString>() {
        return Reference::by_name(name.to_str()?)
            .map(RefArg::Trajectory)
            .map_err(plant_err);
    }
    let a = ArrayIn::new(obj, "reference")?;
    let v = a.finite_values()?;
    match a.shape() {
        [n, NX] if *n == horizon => Ok(RefArg::States(
            v.chunks_exact(NX).map(State::from_column_slice).collect(),
        )),
        [n, 3] if *n == horizon => Ok(RefArg::Positions(
            v.chunks_exact(3).map(Vector3::from_column_slice).collect(),
        )),
        s => Err(shape_err(
            "reference",
            &format!("a Reference, a task name, ({horizon}, 3) or ({horizon}, 12)"),
            s,
        )),
    }
}

/// One NMPC solve (see `_core.pyi`).
#[pyclass(name = "NmpcResult", module = "quadnmpc._core", frozen)]
pub struct PyNmpcResult {
    inner: NmpcSolution,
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
    /// The input to apply now, `(4,)`: always finite and within the bounds.
    #[getter]
    fn u<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, self.inner.u.as_slice().to_vec())
    }

    /// `"converged"`, `"rti_step"`, `"max_iterations"`, `"qp_failure"` or `"non_finite_data"`.
    #[getter]
    fn status(&self) -> &'static str {
        self.inner.status.name()
    }

    /// OCP cost `J` of the returned plan.
    #[getter]
    fn cost(&self) -> f64 {
        self.inner.cost
    }

    /// SQP iterations (QPs solved).
    #[getter]
    fn iterations(&self) -> u32 {
        self.inner.sqp_iterations
    }

    /// Clarabel interior-point iterations, summed over the QPs (0 for a QP solved by the
    /// condensed shortcut, see `qp.unconstrained_shortcut`).
    #[getter]
    fn qp_iterations(&self) -> u32 {
        self.inner.qp_iterations
    }

    /// Wall time of the solve [s] (measured in Rust).
    #[getter]
    fn solve_time(&self) -> f64 {
        self.inner.solve_time_s
    }

    /// Scaled KKT residual of the returned iterate (NaN for a fallback).
    #[getter]
    fn kkt_residual(&self) -> f64 {
        self.inner.kkt_residual
    }

    /// True if `u` is a fallback (shifted previous plan, else hover thrust).
    #[getter]
    fn fallback(&self) -> bool {
        self.inner.fallback
    }

    /// Predicted states `X(k) … X(k+N)`, `(N + 1, 12)`.
    #[getter]
    fn x_pred<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        rows(py, &self.inner.x_pred)
    }

    /// Planned inputs `U(k) … U(k+N−1)`, `(N, 4)`.
    #[getter]
    fn u_pred<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        rows(py, &self.inner.u_pred)
    }

    /// Wrench `[F, τ]` fed to the prediction model (the disturbance estimate), `(6,)`.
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

fn wrench_vec(w: &Wrench) -> Vec<f64> {
    w.force.iter().chain(w.torque.iter()).copied().collect()
}

/// A batch solve (see `_core.pyi`).
#[pyclass(name = "NmpcBatchResult", module = "quadnmpc._core", frozen)]
pub struct PyNmpcBatchResult {
    u: Vec<f64>,
    items: Vec<BatchItem>,
}

#[pymethods]
impl PyNmpcBatchResult {
    /// Inputs `(n, 4)`: finite and within the bounds.
    #[getter]
    fn u<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(array2(py, self.items.len(), NU, self.u.clone())?.into_any())
    }

    /// Status of each item.
    #[getter]
    fn status(&self) -> Vec<&'static str> {
        self.items.iter().map(|i| i.status.name()).collect()
    }

    /// `(n,)` bool: the item's input is a fallback (the solver's own flag, see
    /// `NmpcSolution::fallback`).
    #[getter]
    fn fallback<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<bool> = self.items.iter().map(|i| i.fallback).collect();
        Ok(numpy::PyArray1::from_vec(py, v).into_any())
    }

    fn __len__(&self) -> usize {
        self.items.len()
    }
}

/// The NMPC expert (see `_core.pyi`).
#[pyclass(name = "Nmpc", module = "quadnmpc._core")]
pub struct PyNmpc {
    pub(crate) inner: Nmpc,
    default_reference: Option<Reference>,
}

impl PyNmpc {
    fn resolve_reference(&self, reference: Option<&Bound<'_, PyAny>>) -> PyResult<RefArg> {
        match reference {
            Some(r) if !r.is_none() => reference_arg(r, self.inner.horizon()),
            _ => self
                .default_reference
                .clone()
                .map(RefArg::Trajectory)
                .ok_or_else(|| {
                    Kind::InvalidReference
                        .err("no reference: pass one to solve() or give Nmpc(reference=...)")
                }),
        }
    }
}

#[pymethods]
impl PyNmpc {
    #[new]
    #[pyo3(signature = (preset = "paper", params = None, reference = None, **overrides))]
    fn new(
        preset: &str,
        params: Option<&Bound<'_, PyQuadParams>>,
        reference: Option<&Bound<'_, PyAny>>,
        overrides: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let settings = settings_from(preset, overrides)?;
        let params: QuadParams = params_or_default(params);
        let default_reference = match reference {
            Some(r) if !r.is_none() => match reference_arg(r, settings.horizon)? {
                RefArg::Trajectory(r) => Some(r),
                _ => {
                    return Err(Kind::InvalidReference
                        .err("Nmpc(reference=...) takes a Reference or a task name"))
                }
            },
            _ => None,
        };
        Ok(Self {
            inner: Nmpc::new(settings, params).map_err(nmpc_err)?,
            default_reference,
        })
    }

    /// Solve the OCP from `state` at time `t` [s] (GIL released).
    #[pyo3(signature = (state, t, reference = None))]
    fn solve(
        &mut self,
        py: Python<'_>,
        state: &Bound<'_, PyAny>,
        t: f64,
        reference: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyNmpcResult> {
        // Non-finite states and times are the solver's to flag (status non_finite_data, fallback
        // input), never an exception: the expert must always answer.
        let a = ArrayIn::new(state, "state")?;
        a.expect_shape(&[NX])?;
        let x = State::from_column_slice(&a.values());
        let r = self.resolve_reference(reference)?;
        let inner = &mut self.inner;
        let sol = py.detach(|| inner.solve(&x, t, r.window()));
        Ok(PyNmpcResult { inner: sol })
    }

    /// Solve `n` independent OCPs in parallel on all cores (cold starts; GIL released).
    #[pyo3(signature = (states, t, reference = None))]
    fn solve_batch(
        &self,
        py: Python<'_>,
        states: &Bound<'_, PyAny>,
        t: &Bound<'_, PyAny>,
        reference: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyNmpcBatchResult> {
        let a = ArrayIn::new(states, "states")?;
        let n = match a.shape() {
            [n, NX] => *n,
            s => return Err(shape_err("states", "(n, 12)", s)),
        };
        let xs = a.values().into_owned();
        let times = match Times::new(t)? {
            Times::Scalar(t) => vec![t; n],
            Times::Many(v) if v.len() == n => v,
            Times::Many(v) => {
                return Err(shape_err("t", &format!("a float or ({n},)"), &[v.len()]))
            }
        };
        let h = self.inner.horizon();
        enum Owned {
            Trajectory(Reference),
            Flat(Vec<f64>, bool),
        }
        let owned = match reference {
            Some(r)
                if !r.is_none()
                    && r.cast::<PyReference>().is_err()
                    && r.cast::<PyString>().is_err() =>
            {
                let ra = ArrayIn::new(r, "reference")?;
                let v = ra.finite_values()?.into_owned();
                match ra.shape() {
                    [m, hh, NX] if *m == n && *hh == h => Owned::Flat(v, true),
                    [m, hh, 3] if *m == n && *hh == h => Owned::Flat(v, false),
                    s => {
                        return Err(shape_err(
                            "reference",
                            &format!("a Reference, a task name, ({n}, {h}, 3) or ({n}, {h}, 12)"),
                            s,
                        ))
                    }
                }
            }
            other => match self.resolve_reference(other)? {
                RefArg::Trajectory(r) => Owned::Trajectory(r),
                RefArg::States(_) | RefArg::Positions(_) => {
                    return Err(Kind::InvalidReference.err(
                        "solve_batch takes a Reference, a task name or an (n, N, 3|12) array",
                    ))
                }
            },
        };
        let settings = self.inner.settings().clone();
        let params = *self.inner.params();
        let mut u = vec![0.0; n * NU];
        let items = py
            .detach(|| {
                let br = match &owned {
                    Owned::Trajectory(r) => BatchReference::Trajectory(r),
                    Owned::Flat(v, true) => BatchReference::States(v),
                    Owned::Flat(v, false) => BatchReference::Positions(v),
                };
                solve_batch(&settings, &params, &xs, &times, br, &mut u)
            })
            .map_err(nmpc_err)?;
        Ok(PyNmpcBatchResult { u, items })
    }

    /// Forget the warm start, the previous plan and the disturbance estimate.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// One control call `(t, state, reference) -> u` (the `simulate` policy interface).
    fn control<'py>(
        &mut self,
        py: Python<'py>,
        t: f64,
        state: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyReference>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = state_arg(state)?;
        let r = reference.get().inner.clone();
        let inner = &mut self.inner;
        let u = py.detach(|| inner.control(t, &x, &r)).map_err(plant_err)?;
        Ok(array1(py, u.as_slice().to_vec()))
    }

    /// Same as `control`.
    fn __call__<'py>(
        &mut self,
        py: Python<'py>,
        t: f64,
        state: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyReference>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.control(py, t, state, reference)
    }

    /// Controller name: `nmpc-paper`, `nmpc-tuned`, `…-rti` or `nmpc-custom`.
    #[getter]
    fn name(&self) -> String {
        Controller::name(&self.inner)
    }

    /// Prediction horizon N.
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.horizon()
    }

    /// Sampling time T [s].
    #[getter]
    fn dt(&self) -> f64 {
        self.inner.settings().dt
    }

    /// Every setting, as a dict (the preset plus the overrides).
    #[getter]
    fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        serialize(py, self.inner.settings())
    }

    /// The model parameters the controller assumes.
    #[getter]
    fn params(&self) -> PyQuadParams {
        PyQuadParams {
            inner: *self.inner.params(),
        }
    }

    /// The disturbance estimate `[F, τ]` fed to the prediction model, `(6,)`.
    #[getter]
    fn disturbance_estimate<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, wrench_vec(&self.inner.disturbance_estimate()))
    }

    /// Set the wrench `[F, τ]` (6,) the prediction model uses (overwritten by the estimator when
    /// offset-free tracking is on).
    fn set_disturbance_estimate(&mut self, wrench: &Bound<'_, PyAny>) -> PyResult<()> {
        let w = crate::convert::vector::<6>(wrench, "wrench")?;
        self.inner.set_disturbance_estimate(Wrench {
            force: Vector3::new(w[0], w[1], w[2]),
            torque: Vector3::new(w[3], w[4], w[5]),
        });
        Ok(())
    }

    fn __repr__(&self) -> String {
        format!(
            "Nmpc(name={:?}, horizon={}, dt={})",
            Controller::name(&self.inner),
            self.inner.horizon(),
            self.inner.settings().dt
        )
    }
}
