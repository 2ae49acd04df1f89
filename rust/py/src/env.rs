//! `quadnmpc._core.BatchEnv`: the Rust batch environment (`quadnmpc_env::BatchEnv`) for Python.
//!
//! The Gymnasium classes in `python/quadnmpc/envs`, `vector.py` and `sb3.py` are thin layers over
//! this class. It converts and delegates: every array it returns is fresh (callers may keep
//! them), batch steps and expert solves release the GIL, and every Rust error becomes a typed
//! exception (see [`env_err`]).

use std::borrow::Cow;
use std::collections::HashMap;

use numpy::ndarray::ArrayView2;
use numpy::{
    PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyUntypedArray,
    PyUntypedArrayMethods, ToPyArray,
};
use pyo3::exceptions::{PyIndexError, PyRuntimeError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use pyo3::{intern, IntoPyObjectExt};
use quadnmpc_env::{
    AutoresetMode, BatchEnv as RustBatchEnv, EnvConfig, EnvError, Expert, ExpertKind, NA, NCOST,
};
use quadnmpc_nmpc::NmpcSettings;
use quadnmpc_plant::pid::PidGains;
use quadnmpc_plant::NX;

use crate::convert::fmt_shape;
use crate::errors::{plant_err, Kind};

/// Batch size from which `step` releases the GIL (below it the release costs more than it frees).
const DETACH_THRESHOLD: usize = 8;

/// Map an env error onto its typed Python exception.
pub fn env_err(e: EnvError) -> PyErr {
    match e {
        EnvError::InvalidConfig { .. } => Kind::InvalidParameter.err(e.to_string()),
        EnvError::Shape { .. } => Kind::Shape.err(e.to_string()),
        EnvError::NonFiniteAction { .. } => Kind::NonFinite.err(e.to_string()),
        EnvError::Index { .. } => PyIndexError::new_err(e.to_string()),
        EnvError::State(_) => PyRuntimeError::new_err(e.to_string()),
        EnvError::Expert { .. } => Kind::Controller.err(e.to_string()),
        EnvError::Plant(p) => plant_err(p),
    }
}

trait EnvResult<T> {
    fn py(self) -> PyResult<T>;
}

impl<T> EnvResult<T> for Result<T, EnvError> {
    fn py(self) -> PyResult<T> {
        self.map_err(env_err)
    }
}

fn closed_err() -> PyErr {
    PyRuntimeError::new_err("the environment is closed")
}

/// `n` quadcopter environments stepped together in Rust (see `_core.pyi`).
#[pyclass(name = "BatchEnv", module = "quadnmpc._core")]
pub struct PyBatchEnv {
    inner: Option<RustBatchEnv>,
    experts: HashMap<String, Expert>,
    scratch: Vec<f32>,
}

/// Read actions into `scratch` (or borrow them) after checking type, dtype and shape.
fn read_actions<'a>(
    obj: &'a Bound<'_, PyAny>,
    expected: &[usize],
    scratch: &'a mut Vec<f32>,
) -> PyResult<Cow<'a, [f32]>> {
    let shape_msg = |got: &[usize]| {
        Kind::Shape.err(format!(
            "action has shape {}, expected {} (float32, one value per rotor)",
            fmt_shape(got),
            fmt_shape(expected)
        ))
    };
    if let Ok(a) = obj.cast::<PyArrayDyn<f32>>() {
        if a.shape() != expected {
            return Err(shape_msg(a.shape()));
        }
        let ro = a.readonly();
        scratch.clear();
        match ro.as_slice() {
            Ok(s) => scratch.extend_from_slice(s),
            Err(_) => scratch.extend(ro.as_array().iter().copied()),
        }
        return Ok(Cow::Borrowed(scratch.as_slice()));
    }
    if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        if a.shape() != expected {
            return Err(shape_msg(a.shape()));
        }
        let ro = a.readonly();
        scratch.clear();
        scratch.extend(ro.as_array().iter().map(|&v| {
            if v.is_finite() {
                v.clamp(-(f32::MAX as f64), f32::MAX as f64) as f32
            } else {
                v as f32
            }
        }));
        return Ok(Cow::Borrowed(scratch.as_slice()));
    }
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        let dtype = a.dtype();
        return Err(Kind::Shape.err(format!(
            "action dtype must be float32 (or float64), got {}",
            dtype.str()?
        )));
    }
    // Lists, tuples, scalars: through numpy.asarray, then the checks above.
    let np = obj.py().import(intern!(obj.py(), "numpy"))?;
    let arr = np.call_method1(intern!(obj.py(), "asarray"), (obj,))?;
    if arr.cast::<PyUntypedArray>().is_err() {
        return Err(Kind::Shape.err("action must be an array of floats"));
    }
    let owned = {
        let mut tmp = Vec::with_capacity(expected.iter().product());
        let v = read_actions(&arr, expected, &mut tmp)?.into_owned();
        v
    };
    Ok(Cow::Owned(owned))
}

fn rows_f32<'py>(py: Python<'py>, v: &[f32], cols: usize) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let a = ArrayView2::from_shape((v.len() / cols.max(1), cols), v)
        .map_err(|e| Kind::Shape.err(format!("internal shape error: {e}")))?;
    Ok(a.to_pyarray(py))
}

fn rows_f64<'py>(py: Python<'py>, v: &[f64], cols: usize) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let a = ArrayView2::from_shape((v.len() / cols.max(1), cols), v)
        .map_err(|e| Kind::Shape.err(format!("internal shape error: {e}")))?;
    Ok(a.to_pyarray(py))
}

fn expert_kind(name: &str) -> PyResult<ExpertKind> {
    match name {
        "paper" | "nmpc-paper" | "nmpc" => Ok(ExpertKind::Nmpc(Box::new(NmpcSettings::paper()))),
        "tuned" | "nmpc-tuned" => Ok(ExpertKind::Nmpc(Box::new(NmpcSettings::tuned()))),
        "pid" => Ok(ExpertKind::Pid(PidGains::default())),
        other => Err(Kind::InvalidParameter.err(format!(
            "unknown expert `{other}`; expected paper, tuned or pid"
        ))),
    }
}

impl PyBatchEnv {
    fn env(&self) -> PyResult<&RustBatchEnv> {
        self.inner.as_ref().ok_or_else(closed_err)
    }

    fn env_mut(&mut self) -> PyResult<&mut RustBatchEnv> {
        self.inner.as_mut().ok_or_else(closed_err)
    }

    /// The info dict of env `i` (time, step, state, reference, input, cost terms, done reason).
    fn info_of<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        let env = self.env()?;
        let d = PyDict::new(py);
        d.set_item(intern!(py, "time"), env.times()[i])?;
        d.set_item(intern!(py, "step"), env.step_counts()[i])?;
        d.set_item(
            intern!(py, "state"),
            PyArray1::from_slice(py, &env.states()[i * NX..(i + 1) * NX]),
        )?;
        let r = env.reference_state(i).py()?;
        d.set_item(
            intern!(py, "reference"),
            PyArray1::from_slice(py, r.as_slice()),
        )?;
        d.set_item(
            intern!(py, "u"),
            PyArray1::from_slice(py, &env.inputs()[i * NA..(i + 1) * NA]),
        )?;
        let c = &env.costs()[i * NCOST..(i + 1) * NCOST];
        d.set_item(intern!(py, "cost_position"), c[0])?;
        d.set_item(intern!(py, "cost_attitude"), c[1])?;
        d.set_item(intern!(py, "cost_input"), c[2])?;
        d.set_item(intern!(py, "done_reason"), env.done_reason(i).py()?.name())?;
        Ok(d)
    }
}

#[pymethods]
impl PyBatchEnv {
    /// A batch of `num_envs` envs configured by `config_json` (an `EnvConfig` as JSON; missing
    /// fields take their defaults).
    #[new]
    #[pyo3(signature = (config_json, num_envs = 1))]
    fn new(config_json: &str, num_envs: usize) -> PyResult<Self> {
        let cfg: EnvConfig = serde_json::from_str(config_json)
            .map_err(|e| Kind::InvalidParameter.err(format!("invalid env config: {e}")))?;
        let inner = RustBatchEnv::new(cfg, num_envs).py()?;
        Ok(Self {
            inner: Some(inner),
            experts: HashMap::new(),
            scratch: Vec::with_capacity(num_envs * NA),
        })
    }

    /// Number of environments.
    #[getter]
    fn num_envs(&self) -> PyResult<usize> {
        Ok(self.env()?.num_envs())
    }

    /// Length of one observation row.
    #[getter]
    fn obs_dim(&self) -> PyResult<usize> {
        Ok(self.env()?.obs_dim())
    }

    /// Nominal hover input [rad²/s²] (action 0 in normalized mode).
    #[getter]
    fn hover_input(&self) -> PyResult<f64> {
        Ok(self.env()?.config().hover_input())
    }

    /// True after `close()`.
    #[getter]
    fn closed(&self) -> bool {
        self.inner.is_none()
    }

    /// The full configuration as JSON (defaults filled in).
    fn config_json(&self) -> PyResult<String> {
        serde_json::to_string(self.env()?.config())
            .map_err(|e| Kind::InvalidParameter.err(e.to_string()))
    }

    /// Seed every env's generator (`len(seeds) == num_envs`); used by the next reset.
    fn seed(&mut self, seeds: Vec<u64>) -> PyResult<()> {
        self.env_mut()?.seed(&seeds).py()
    }

    /// Seed env `i`'s generator; used by its next reset.
    fn seed_env(&mut self, i: usize, seed: u64) -> PyResult<()> {
        self.env_mut()?.seed_env(i, seed).py()
    }

    /// Reset the envs where `mask` is true (all if `None`); returns all observations.
    #[pyo3(signature = (mask = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let m = mask.as_ref().map(|m| m.as_array().to_vec());
        let env = self.env_mut()?;
        env.reset(m.as_deref()).py()?;
        rows_f32(py, env.observations(), env.obs_dim())
    }

    /// Reset a batch of one; returns `(obs, info)`.
    fn reset1<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let env = self.env_mut()?;
        env.reset(None).py()?;
        let obs = PyArray1::from_slice(py, &env.observations()[..env.obs_dim()]);
        let info = self.info_of(py, 0)?;
        PyTuple::new(py, [obs.into_any(), info.into_any()])
    }

    /// Step every env with `actions` `[n, 4]`; returns `(obs, rewards, terminated, truncated)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let n = self.env()?.num_envs();
        let mut scratch = std::mem::take(&mut self.scratch);
        let result = (|| {
            let a = read_actions(actions, &[n, NA], &mut scratch)?;
            let env = self.inner.as_mut().ok_or_else(closed_err)?;
            if n >= DETACH_THRESHOLD {
                py.detach(|| env.step(&a)).py()?;
            } else {
                env.step(&a).py()?;
            }
            let obs = rows_f32(py, env.observations(), env.obs_dim())?;
            let rew = PyArray1::from_slice(py, env.rewards());
            let term = PyArray1::from_slice(py, env.terminated());
            let trunc = PyArray1::from_slice(py, env.truncated());
            PyTuple::new(
                py,
                [
                    obs.into_any(),
                    rew.into_any(),
                    term.into_any(),
                    trunc.into_any(),
                ],
            )
        })();
        self.scratch = scratch;
        result
    }

    /// Step a batch of one with `action` `(4,)`; returns Gymnasium's
    /// `(obs, reward: float, terminated: bool, truncated: bool, info: dict)`.
    fn step1<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let mut scratch = std::mem::take(&mut self.scratch);
        let stepped = (|| {
            let a = read_actions(action, &[NA], &mut scratch)?;
            let env = self.inner.as_mut().ok_or_else(closed_err)?;
            if env.num_envs() != 1 {
                return Err(Kind::Shape.err("step1() needs a batch of one env"));
            }
            env.step(&a).py()
        })();
        self.scratch = scratch;
        stepped?;
        let env = self.env()?;
        let obs = PyArray1::from_slice(py, env.observations());
        let reward = env.rewards()[0].into_bound_py_any(py)?;
        let term = env.terminated()[0].into_bound_py_any(py)?;
        let trunc = env.truncated()[0].into_bound_py_any(py)?;
        let info = self.info_of(py, 0)?;
        PyTuple::new(py, [obs.into_any(), reward, term, trunc, info.into_any()])
    }

    /// Info dict of env `i` (see `_core.pyi`).
    fn info<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        let n = self.env()?.num_envs();
        if i >= n {
            return Err(env_err(EnvError::Index { index: i, n }));
        }
        self.info_of(py, i)
    }

    /// Observations `[n, obs_dim]` float32.
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let env = self.env()?;
        rows_f32(py, env.observations(), env.obs_dim())
    }

    /// Terminal observations `[n, obs_dim]` of the last SAME_STEP step (stale rows elsewhere).
    fn final_observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let env = self.env()?;
        rows_f32(py, env.final_observations(), env.obs_dim())
    }

    /// Terminal states `[n, 12]` of the last SAME_STEP step (stale rows elsewhere).
    fn final_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        rows_f64(py, self.env()?.final_states(), NX)
    }

    /// States `[n, 12]` float64.
    fn states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        rows_f64(py, self.env()?.states(), NX)
    }

    /// Rewards `[n]` of the last step.
    fn rewards<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(PyArray1::from_slice(py, self.env()?.rewards()))
    }

    /// Terminated flags `[n]` of the last step.
    fn terminated<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        Ok(PyArray1::from_slice(py, self.env()?.terminated()))
    }

    /// Truncated flags `[n]` of the last step.
    fn truncated<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        Ok(PyArray1::from_slice(py, self.env()?.truncated()))
    }

    /// Episode times `[n]` [s].
    fn times<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(PyArray1::from_slice(py, self.env()?.times()))
    }

    /// Steps in the current episode `[n]`.
    fn step_counts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<u32>>> {
        Ok(PyArray1::from_slice(py, self.env()?.step_counts()))
    }

    /// Unscaled cost terms `[n, 3]` (position, attitude, input) of the last step.
    fn costs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        rows_f64(py, self.env()?.costs(), NCOST)
    }

    /// Applied rotor inputs `[n, 4]` [rad²/s²] of the last step.
    fn inputs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        rows_f64(py, self.env()?.inputs(), NA)
    }

    /// 12-state references `[n, 12]` at each env's current time.
    fn reference_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        rows_f64(py, self.env()?.reference_states(), NX)
    }

    /// Reference positions `[m, 3]` of env `i` at episode times `times` [s].
    fn reference_positions<'py>(
        &self,
        py: Python<'py>,
        i: usize,
        times: Vec<f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let env = self.env()?;
        let mut v = Vec::with_capacity(times.len() * 3);
        for t in times {
            v.extend_from_slice(&env.reference_state_at(i, t).py()?.as_slice()[..3]);
        }
        rows_f64(py, &v, 3)
    }

    /// Why each env terminated in its last step (`"none"`, `"non_finite"`, `"tilt"`,
    /// `"position_error"`).
    fn done_reasons(&self) -> PyResult<Vec<&'static str>> {
        let env = self.env()?;
        (0..env.num_envs())
            .map(|i| env.done_reason(i).map(|r| r.name()).py())
            .collect()
    }

    /// Parameters of env `i`'s current episode as a dict.
    fn params<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyAny>> {
        let p = self.env()?.params(i).py()?;
        crate::json::serialize(py, &p)
    }

    /// Trajectory phase of env `i` [s].
    fn phase(&self, i: usize) -> PyResult<f64> {
        self.env()?.phase(i).py()
    }

    /// External forces `[n, 3]` [N] acting during each env's next step.
    fn disturbance_forces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let env = self.env()?;
        let mut v = Vec::with_capacity(env.num_envs() * 3);
        for i in 0..env.num_envs() {
            v.extend_from_slice(&env.disturbance_force(i).py()?);
        }
        rows_f64(py, &v, 3)
    }

    /// Overwrite env `i`'s state (12 finite floats) and recompute its observation.
    fn set_state(&mut self, i: usize, state: Vec<f64>) -> PyResult<()> {
        self.env_mut()?.set_state(i, &state).py()
    }

    /// Set the autoreset mode: `"disabled"`, `"next_step"` or `"same_step"`.
    fn set_autoreset(&mut self, mode: &str) -> PyResult<()> {
        let m = AutoresetMode::parse(mode).py()?;
        self.env_mut()?.set_autoreset(m);
        Ok(())
    }

    /// Rotor inputs [rad²/s²] of one action `(4,)` (clipped as in `step`).
    fn action_to_input(&self, action: [f32; 4]) -> PyResult<[f64; 4]> {
        if action.iter().any(|a| !a.is_finite()) {
            return Err(Kind::NonFinite.err("action_to_input: non-finite action"));
        }
        Ok(self.env()?.action_to_input(&action))
    }

    /// The action `(4,)` that maps onto rotor inputs `u` [rad²/s²] (clipped to the bounds).
    fn input_to_action(&self, u: [f64; 4]) -> PyResult<[f32; 4]> {
        if u.iter().any(|v| !v.is_finite()) {
            return Err(Kind::NonFinite.err("input_to_action: non-finite input"));
        }
        Ok(self.env()?.input_to_action(&u))
    }

    /// Actions `[n, 4]` of the expert `kind` (`"paper"`, `"tuned"` NMPC or `"pid"`) for every
    /// env's current state, solved in parallel with the GIL released. Each kind keeps one
    /// controller per env (warm starts persist within an episode).
    #[pyo3(signature = (kind = "paper"))]
    fn expert_actions<'py>(
        &mut self,
        py: Python<'py>,
        kind: &str,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let env = self.inner.as_ref().ok_or_else(closed_err)?;
        if !self.experts.contains_key(kind) {
            let k = expert_kind(kind)?;
            let expert = py.detach(|| Expert::new(k, env)).py()?;
            self.experts.insert(kind.to_string(), expert);
        }
        let expert = self
            .experts
            .get_mut(kind)
            .ok_or_else(|| PyRuntimeError::new_err("expert cache"))?;
        let a = py.detach(|| expert.actions(env).map(|a| a.to_vec())).py()?;
        rows_f32(py, &a, NA)
    }

    /// Rotor inputs `[n, 4]` [rad²/s²] of the last `expert_actions(kind)` call.
    #[pyo3(signature = (kind = "paper"))]
    fn expert_inputs<'py>(
        &self,
        py: Python<'py>,
        kind: &str,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        match self.experts.get(kind) {
            Some(e) => rows_f64(py, e.inputs(), NA),
            None => Err(PyRuntimeError::new_err(format!(
                "expert `{kind}` has not been queried yet"
            ))),
        }
    }

    /// Release the batch; later calls raise `RuntimeError`.
    fn close(&mut self) {
        self.inner = None;
        self.experts.clear();
    }

    fn __repr__(&self) -> String {
        match &self.inner {
            Some(e) => format!(
                "BatchEnv(task={}, num_envs={}, obs_dim={})",
                e.config().task.name(),
                e.num_envs(),
                e.obs_dim()
            ),
            None => "BatchEnv(closed)".to_string(),
        }
    }
}

/// Add the env classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyBatchEnv>()
}
