//! `quadnmpc._core.BatchEnv`: the Rust batch environment (`quadnmpc_env::BatchEnv`) for Python.
//!
//! The Gymnasium classes in `python/quadnmpc/envs`, `vector.py` and `sb3.py` are thin layers over
//! this class. It converts and delegates: every array it returns is fresh (callers may keep
//! them), batch steps and expert solves release the GIL, the info dicts of every wrapper are
//! built here from the Rust buffers, and every Rust error becomes a typed exception
//! ([`crate::errors`]). A `BatchEnv` is not shared between threads: a call while another thread
//! is inside one raises `StateError` (it is never blocked, never a pyo3 borrow error).

use std::collections::BTreeMap;
use std::sync::{Mutex, MutexGuard, TryLockError};

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList, PyTuple};
use pyo3::{intern, IntoPyObjectExt};
use quadnmpc_env::{
    AutoresetMode, BatchEnv as RustBatchEnv, DoneReason, EnvConfig, EnvError, Expert, ExpertKind,
    StepBuffers, NA, NCOST, NREWARD,
};
use quadnmpc_nmpc::NmpcSettings;
use quadnmpc_plant::pid::PidGains;
use quadnmpc_plant::NX;
use serde::{Deserialize, Serialize};

use crate::convert::{fresh_rows, fresh_vec, read_f32_into};
use crate::errors::{busy_err, env_err, IntoPyResult, Kind};
use crate::info::{
    info_batch, info_keys, info_row, info_rows, key_selection, InfoPool, PyInfoSnapshot,
};

/// Batch size from which `step` releases the GIL (below it the release costs more than it frees).
const DETACH_THRESHOLD: usize = 8;

fn closed_err() -> PyErr {
    Kind::State.err("the environment is closed")
}

/// From this many envs, `expert_actions` solves on a helper thread while the calling thread
/// checks for Ctrl-C (a small batch returns sooner than a check would matter).
const INTERRUPTIBLE_EXPERT_ENVS: usize = 32;

/// The expert kinds `expert_actions` accepts, and their controllers: `"paper"`, `"tuned"`,
/// `"tuned-steady"` (the tuned NMPC without its transient weights: its actions are a function
/// of the state, the estimate and the warm start, not of a timer since the last force step),
/// `"pid"` (nominal parameters), each also with `-privileged` (each env's true parameters).
pub(crate) fn expert_kind(name: &str) -> PyResult<(ExpertKind, bool)> {
    let (base, privileged) = match name.strip_suffix("-privileged") {
        Some(base) => (base, true),
        None => (name, false),
    };
    let kind = match base {
        "paper" => ExpertKind::Nmpc(Box::new(NmpcSettings::paper())),
        "tuned" => ExpertKind::Nmpc(Box::new(NmpcSettings::tuned())),
        "tuned-steady" => ExpertKind::Nmpc(Box::new(NmpcSettings {
            transient: None,
            ..NmpcSettings::tuned()
        })),
        "pid" => ExpertKind::Pid(PidGains::default()),
        _ => {
            return Err(Kind::InvalidParameter.err(format!(
                "unknown expert `{name}`; expected \"paper\", \"tuned\", \"tuned-steady\" or \
                 \"pid\", each optionally with \"-privileged\" (the envs' true parameters)"
            )))
        }
    };
    Ok((kind, privileged))
}

/// The configuration from a Python mapping (missing keys take their Rust defaults).
pub(crate) fn config_from(obj: Option<&Bound<'_, PyAny>>) -> PyResult<EnvConfig> {
    crate::json::from_mapping(obj, "env config")
}

/// The state behind the lock.
struct Inner {
    env: Option<RustBatchEnv>,
    /// One expert per kind, created on first use (sorted, so snapshots are deterministic).
    experts: BTreeMap<String, Expert>,
    scratch: Vec<f32>,
    /// Copies for the info snapshots.
    info_pool: InfoPool,
}

impl Inner {
    fn env(&self) -> PyResult<&RustBatchEnv> {
        self.env.as_ref().ok_or_else(closed_err)
    }

    fn env_mut(&mut self) -> PyResult<&mut RustBatchEnv> {
        self.env.as_mut().ok_or_else(closed_err)
    }

    fn buffers(&self, terminal: bool) -> PyResult<&StepBuffers> {
        let env = self.env()?;
        if terminal {
            env.terminal().ok_or_else(|| {
                Kind::State.err("terminal rows exist only with autoreset \"same_step\"")
            })
        } else {
            Ok(env.current())
        }
    }
}

/// What `pickle` stores of a `BatchEnv`: the batch and its experts (controllers with their warm
/// starts and estimates).
#[derive(Serialize, Deserialize)]
struct Snapshot {
    env: RustBatchEnv,
    experts: BTreeMap<String, Expert>,
}

/// ``num_envs`` quadcopter tracking environments stepped together in Rust (the core of
/// ``quadnmpc.envs.QuadEnv``, ``quadnmpc.vector.QuadVectorEnv`` and ``quadnmpc.sb3.QuadVecEnv``;
/// see ``QuadEnv``'s docstring for the observation, action, reward and termination).
///
/// Arguments:
///     config: an ``EnvConfig`` as a mapping (missing keys take their defaults, see
///         :data:`ENV_DEFAULTS`; ``quadnmpc.envs._config.build_config`` builds it from the env
///         arguments). Crosses into Rust through serde.
///     num_envs: number of environments, ``1 ..= MAX_ENVS``.
///
/// Raises:
///     InvalidParameterError: an invalid or unknown setting.
///     OutOfMemoryError: the machine cannot hold the batch's buffers.
///
/// Every returned array is fresh. Methods raise :class:`StateError` after :meth:`close`, and
/// when another thread is inside a call on the same batch (a ``BatchEnv`` is not shared between
/// threads: give each thread its own). ``pickle`` / ``copy.deepcopy`` copy the complete state
/// (see :meth:`to_bytes`).
#[pyclass(name = "BatchEnv", module = "quadnmpc._core", frozen)]
pub struct PyBatchEnv {
    inner: Mutex<Inner>,
}

impl PyBatchEnv {
    fn wrap(env: RustBatchEnv, experts: BTreeMap<String, Expert>) -> Self {
        let n = env.num_envs();
        Self {
            inner: Mutex::new(Inner {
                env: Some(env),
                experts,
                scratch: Vec::with_capacity(n * NA),
                info_pool: InfoPool::default(),
            }),
        }
    }

    /// The state, or `StateError` if another thread is inside a call on this env.
    fn lock(&self) -> PyResult<MutexGuard<'_, Inner>> {
        match self.inner.try_lock() {
            Ok(g) => Ok(g),
            Err(TryLockError::WouldBlock) => Err(busy_err("BatchEnv")),
            // Only a panic poisons the lock, and none crosses this module; the data are whole.
            Err(TryLockError::Poisoned(p)) => Ok(p.into_inner()),
        }
    }
}

/// One finite action `(4,)` (any float array-like), for `action_to_input`.
pub(crate) fn one_action(action: &Bound<'_, PyAny>) -> PyResult<[f32; 4]> {
    let mut a = Vec::with_capacity(NA);
    read_f32_into(action, "action", &[NA], &mut a)?;
    if a.iter().any(|v| !v.is_finite()) {
        return Err(Kind::NonFinite.err("action_to_input: non-finite action"));
    }
    Ok([a[0], a[1], a[2], a[3]])
}

/// An optional `mask` argument (absent or `None`: no mask) as `n` bools (see [`bool_mask`]).
pub(crate) fn optional_mask(
    obj: Option<&Bound<'_, PyAny>>,
    n: usize,
) -> PyResult<Option<Vec<bool>>> {
    match obj {
        Some(m) if !m.is_none() => Ok(Some(bool_mask(m, n, "mask")?)),
        _ => Ok(None),
    }
}

/// A boolean mask of length `n` from any array-like of bools.
pub(crate) fn bool_mask(obj: &Bound<'_, PyAny>, n: usize, name: &str) -> PyResult<Vec<bool>> {
    let py = obj.py();
    let np = py.import(intern!(py, "numpy"))?;
    let arr = np
        .call_method1(intern!(py, "asarray"), (obj, intern!(py, "bool")))
        .map_err(|e| Kind::Shape.err(format!("`{name}` must be an array of bools: {e}")))?;
    let a = arr
        .cast::<PyArray1<bool>>()
        .map_err(|_| Kind::Shape.err(format!("`{name}` must have shape ({n},)")))?;
    let v = a.readonly().as_array().to_vec();
    if v.len() != n {
        return Err(Kind::Shape.err(format!(
            "`{name}` must have shape ({n},), got ({},)",
            v.len()
        )));
    }
    Ok(v)
}

#[pymethods]
impl PyBatchEnv {
    /// A batch of `num_envs` envs configured by the mapping `config` (an `EnvConfig`; missing
    /// keys take their defaults).
    #[new]
    #[pyo3(signature = (config = None, num_envs = 1))]
    fn new(config: Option<&Bound<'_, PyAny>>, num_envs: usize) -> PyResult<Self> {
        let cfg = config_from(config)?;
        Ok(Self::wrap(
            RustBatchEnv::new(cfg, num_envs).py()?,
            BTreeMap::new(),
        ))
    }

    /// Number of environments.
    #[getter]
    fn num_envs(&self) -> PyResult<usize> {
        Ok(self.lock()?.env()?.num_envs())
    }

    /// Length of one observation row, ``12 + 3 * lookahead``.
    #[getter]
    fn obs_dim(&self) -> PyResult<usize> {
        Ok(self.lock()?.env()?.obs_dim())
    }

    /// Nominal hover input [rad^2/s^2] (action 0 in normalized mode).
    #[getter]
    fn hover_input(&self) -> PyResult<f64> {
        Ok(self.lock()?.env()?.config().hover_input())
    }

    /// The rotor inputs ``(lo, hi)`` [rad²/s²] the action map reaches: ``[u_min, u_max]``, or
    /// ``U_hover·(1 ± action_scale)`` within it in relative mode (the bounds the env's NMPC
    /// experts plan within).
    #[getter]
    fn input_bounds(&self) -> PyResult<(f64, f64)> {
        Ok(self.lock()?.env()?.config().input_bounds())
    }

    /// True after :meth:`close`.
    #[getter]
    fn closed(&self) -> PyResult<bool> {
        Ok(self.lock()?.env.is_none())
    }

    /// The configuration in force as a dict (defaults filled in).
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        pythonize::pythonize(py, g.env()?.config())
            .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))
    }

    /// Seed every env's generator (one ``u64`` per env); used by the next reset.
    fn seed(&self, seeds: Vec<u64>) -> PyResult<()> {
        self.lock()?.env_mut()?.seed(&seeds).py()
    }

    /// Seed env ``i``'s generator; used by its next reset.
    fn seed_env(&self, i: usize, seed: u64) -> PyResult<()> {
        self.lock()?.env_mut()?.seed_env(i, seed).py()
    }

    /// Reset the envs where ``mask`` (bools, ``(n,)``) is true (all if None), continuing
    /// their generators.
    ///
    /// Returns:
    ///     all observations ``(n, obs_dim)`` float32.
    #[pyo3(signature = (mask = None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        mask: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let mut g = self.lock()?;
        let env = g.env_mut()?;
        let m = optional_mask(mask, env.num_envs())?;
        env.reset(m.as_deref()).py()?;
        Ok(fresh_rows(py, env.observations(), env.obs_dim())?.into_any())
    }

    /// Reset a batch of one; returns ``(obs (obs_dim,), info)``.
    fn reset1<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let mut g = self.lock()?;
        let env = g.env_mut()?;
        env.reset(None).py()?;
        let obs = PyArray1::from_slice(py, &env.observations()[..env.obs_dim()]);
        let info = info_row(py, &env.current().view(), 0)?;
        PyTuple::new(py, [obs.into_any(), info.into_any()])
    }

    /// Step every env (GIL released from 8 envs; parallel from ``parallel_threshold``).
    ///
    /// Arguments:
    ///     actions: ``(n, 4)`` float32 or float64 (integer and bool arrays are converted to
    ///         float64, as lists are), any memory layout, strides or byte order (read by
    ///         index); a nested list of numbers.
    ///
    /// Returns:
    ///     ``(obs (n, obs_dim) float32, rewards (n,) float64, terminated (n,), truncated (n,))``.
    ///
    /// Raises:
    ///     ShapeError: wrong shape, a ragged list or a non-float dtype.
    ///     NonFiniteError: NaN or infinity. On any error no env changes.
    ///     StateError: before the first reset.
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let mut g = self.lock()?;
        let inner = &mut *g;
        let env = inner.env.as_mut().ok_or_else(closed_err)?;
        let n = env.num_envs();
        read_f32_into(actions, "action", &[n, NA], &mut inner.scratch)?;
        let a = &inner.scratch;
        if n >= DETACH_THRESHOLD {
            py.detach(|| env.step(a)).py()?;
        } else {
            env.step(a).py()?;
        }
        PyTuple::new(
            py,
            [
                fresh_rows(py, env.observations(), env.obs_dim())?.into_any(),
                fresh_vec(py, env.rewards())?,
                fresh_vec(py, env.terminated())?,
                fresh_vec(py, env.truncated())?,
            ],
        )
    }

    /// Step a batch of one with ``action`` ``(4,)``: Gymnasium's 5-tuple with Python
    /// ``float``/``bool`` and the info dict of :meth:`info`.
    ///
    /// Raises:
    ///     ShapeError, NonFiniteError, StateError: as :meth:`step`.
    fn step1<'py>(
        &self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let mut g = self.lock()?;
        let inner = &mut *g;
        let env = inner.env.as_mut().ok_or_else(closed_err)?;
        if env.num_envs() != 1 {
            return Err(Kind::Shape.err("step1() needs a batch of one env"));
        }
        read_f32_into(action, "action", &[NA], &mut inner.scratch)?;
        env.step(&inner.scratch).py()?;
        let obs = PyArray1::from_slice(py, env.observations());
        let reward = env.rewards()[0].into_bound_py_any(py)?;
        let term = env.terminated()[0].into_bound_py_any(py)?;
        let trunc = env.truncated()[0].into_bound_py_any(py)?;
        let info = info_row(py, &env.current().view(), 0)?;
        PyTuple::new(py, [obs.into_any(), reward, term, trunc, info.into_any()])
    }

    /// The info dict of env ``i``: ``time``, ``step``, ``state``, ``reference``, ``u``,
    /// ``cost_position``, ``cost_attitude``, ``cost_input``, ``reward_position``,
    /// ``reward_attitude``, ``reward_input``, ``reward_termination`` (summing, in this order, to
    /// the reward) and ``done_reason``. ``terminal=True``: the env's terminal info of the last
    /// same-step autoreset.
    ///
    /// Raises:
    ///     IndexOutOfRangeError: ``i >= num_envs``.
    ///     StateError: ``terminal=True`` outside the same-step mode.
    #[pyo3(signature = (i, terminal = false))]
    fn info<'py>(&self, py: Python<'py>, i: usize, terminal: bool) -> PyResult<Bound<'py, PyDict>> {
        let g = self.lock()?;
        let n = g.env()?.num_envs();
        if i >= n {
            return Err(env_err(EnvError::Index { index: i, n }));
        }
        info_row(py, &g.buffers(terminal)?.view(), i)
    }

    /// The infos of every env as batched arrays with Gymnasium's ``_key`` masks, exactly as
    /// ``SyncVectorEnv`` assembles the single envs' infos (``time`` float64, ``step`` int64,
    /// ``done_reason`` object, ...). ``terminal=True``: the terminal infos; rows outside
    /// ``mask`` are zero (``None``) and masked out. ``keys``: build only these keys (and their
    /// masks; see ``INFO_KEYS``); ``None``: all.
    ///
    /// Raises:
    ///     InvalidParameterError: an unknown key.
    #[pyo3(signature = (terminal = false, mask = None, keys = None))]
    fn infos<'py>(
        &self,
        py: Python<'py>,
        terminal: bool,
        mask: Option<&Bound<'py, PyAny>>,
        keys: Option<Vec<String>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let wanted = key_selection(keys)?;
        let g = self.lock()?;
        let n = g.env()?.num_envs();
        let m = optional_mask(mask, n)?;
        info_batch(
            py,
            &g.buffers(terminal)?.view(),
            m.as_deref(),
            wanted.as_deref(),
        )
    }

    /// The infos of every env copied for building later, key by key (an ``InfoSnapshot``;
    /// arguments as :meth:`infos`).
    ///
    /// Raises:
    ///     InvalidParameterError: an unknown key.
    #[pyo3(signature = (terminal = false, mask = None, keys = None))]
    fn info_snapshot(
        &self,
        terminal: bool,
        mask: Option<&Bound<'_, PyAny>>,
        keys: Option<Vec<String>>,
    ) -> PyResult<PyInfoSnapshot> {
        let wanted = key_selection(keys)?;
        let g = self.lock()?;
        let n = g.env()?.num_envs();
        let m = optional_mask(mask, n)?;
        Ok(g.info_pool
            .snapshot(&g.buffers(terminal)?.view(), m, wanted))
    }

    /// The infos of every env as a list of per-env dicts (as :meth:`info`).
    #[pyo3(signature = (terminal = false))]
    fn info_list<'py>(&self, py: Python<'py>, terminal: bool) -> PyResult<Bound<'py, PyList>> {
        let g = self.lock()?;
        info_rows(py, &g.buffers(terminal)?.view())
    }

    /// Observations ``(n, obs_dim)``.
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let env = g.env()?;
        Ok(fresh_rows(py, env.observations(), env.obs_dim())?.into_any())
    }

    /// Terminal observations ``(n, obs_dim)`` of the last same-step autoreset (stale rows
    /// for envs that did not end).
    ///
    /// Raises:
    ///     StateError: outside the same-step mode.
    fn final_observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let d = g.env()?.obs_dim();
        Ok(fresh_rows(py, g.buffers(true)?.observations(), d)?.into_any())
    }

    /// Terminal states ``(n, 12)`` of the last same-step autoreset.
    fn final_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        Ok(fresh_rows(py, g.buffers(true)?.states(), NX)?.into_any())
    }

    /// States ``(n, 12)``.
    fn states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(fresh_rows(py, self.lock()?.env()?.states(), NX)?.into_any())
    }

    /// Rewards ``(n,)`` of the last step.
    fn rewards<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        fresh_vec(py, self.lock()?.env()?.rewards())
    }

    /// Signed, scaled reward terms ``(n, 4)``: position, attitude, input, termination.
    fn reward_terms<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(fresh_rows(py, self.lock()?.env()?.reward_terms(), NREWARD)?.into_any())
    }

    /// Terminated flags ``(n,)`` of the last step.
    fn terminated<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        fresh_vec(py, self.lock()?.env()?.terminated())
    }

    /// Truncated flags ``(n,)`` of the last step.
    fn truncated<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        fresh_vec(py, self.lock()?.env()?.truncated())
    }

    /// Episode times ``(n,)`` [s].
    fn times<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        fresh_vec(py, self.lock()?.env()?.times())
    }

    /// Steps in the current episode ``(n,)``.
    fn step_counts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        fresh_vec(py, self.lock()?.env()?.step_counts())
    }

    /// Cost columns ``(n, 5)`` of the last step: the unscaled position, attitude and input
    /// costs, the safety cost (1 if the step ended in collision, else 0) and the clearance to
    /// the nearest obstacle surface [m] (+inf without obstacles).
    fn costs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(fresh_rows(py, self.lock()?.env()?.costs(), NCOST)?.into_any())
    }

    /// Applied rotor inputs ``(n, 4)`` [rad^2/s^2] of the last step.
    fn inputs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(fresh_rows(py, self.lock()?.env()?.inputs(), NA)?.into_any())
    }

    /// 12-state references ``(n, 12)`` at each env's current time.
    fn reference_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(fresh_rows(py, self.lock()?.env()?.reference_states(), NX)?.into_any())
    }

    /// Reference positions ``(m, 3)`` of env ``i`` at episode times ``times`` [s].
    fn reference_positions<'py>(
        &self,
        py: Python<'py>,
        i: usize,
        times: Vec<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let env = g.env()?;
        let mut v = Vec::with_capacity(times.len() * 3);
        for t in times {
            v.extend_from_slice(&env.reference_state_at(i, t).py()?.as_slice()[..3]);
        }
        Ok(fresh_rows(py, &v, 3)?.into_any())
    }

    /// The obstacles of env ``i``'s episode (None without ``obstacles``).
    ///
    /// Raises:
    ///     IndexOutOfRangeError: ``i >= num_envs``.
    fn scene(&self, i: usize) -> PyResult<Option<crate::scene::PyScene>> {
        let g = self.lock()?;
        let scene = g.env()?.scene(i).map_err(env_err)?;
        Ok(scene.cloned().map(crate::scene::PyScene::from_inner))
    }

    /// The reference env ``i``'s episode flies (in reference time ``phase(i) + t``): the task's,
    /// or the one a ``"track"`` task drew at the env's last reset.
    ///
    /// Raises:
    ///     IndexOutOfRangeError: ``i >= num_envs``.
    fn episode_reference(&self, i: usize) -> PyResult<crate::reference::PyReference> {
        let g = self.lock()?;
        let r = g.env()?.episode_reference(i).map_err(env_err)?;
        Ok(crate::reference::PyReference { inner: r.clone() })
    }

    /// Why each env's episode ended in its last step (``"none"`` while it goes on).
    fn done_reasons(&self) -> PyResult<Vec<&'static str>> {
        let g = self.lock()?;
        Ok(g.env()?
            .current()
            .done_reasons()
            .iter()
            .map(DoneReason::name)
            .collect())
    }

    /// Parameters of env ``i``'s episode (after domain randomisation) as a dict.
    fn params<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyAny>> {
        let p = self.lock()?.env()?.params(i).py()?;
        pythonize::pythonize(py, &p)
            .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))
    }

    /// Trajectory phase of env ``i`` [s].
    fn phase(&self, i: usize) -> PyResult<f64> {
        self.lock()?.env()?.phase(i).py()
    }

    /// External forces ``(n, 3)`` [N] acting during each env's next step.
    fn disturbance_forces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let env = g.env()?;
        let mut v = Vec::with_capacity(env.num_envs() * 3);
        for i in 0..env.num_envs() {
            v.extend_from_slice(&env.disturbance_force(i).py()?);
        }
        Ok(fresh_rows(py, &v, 3)?.into_any())
    }

    /// Overwrite env ``i``'s state (12 finite floats) and recompute its observation.
    ///
    /// Raises:
    ///     ShapeError, NonFiniteError: a bad state.
    ///     InvalidParameterError: a state whose observation does not fit in float32.
    fn set_state(&self, i: usize, state: &Bound<'_, PyAny>) -> PyResult<()> {
        let x = crate::convert::vector::<NX>(state, "state")?;
        self.lock()?.env_mut()?.set_state(i, &x).py()
    }

    /// Change the autoreset mode (pending next-step resets are dropped).
    fn set_autoreset(&self, mode: &str) -> PyResult<()> {
        let m = AutoresetMode::parse(mode).py()?;
        self.lock()?.env_mut()?.set_autoreset(m).py()
    }

    /// Change the episode length (``None``: no limit); applies to the running episodes.
    #[pyo3(signature = (steps))]
    fn set_max_episode_steps(&self, steps: Option<u32>) -> PyResult<()> {
        self.lock()?.env_mut()?.set_max_episode_steps(steps).py()
    }

    /// Rotor inputs [rad^2/s^2] of one action (clipped as in :meth:`step`).
    fn action_to_input(&self, action: &Bound<'_, PyAny>) -> PyResult<[f64; 4]> {
        let a = one_action(action)?;
        Ok(self.lock()?.env()?.action_to_input(&a))
    }

    /// The action that maps onto rotor inputs ``u`` (clipped to the bounds).
    fn input_to_action(&self, u: &Bound<'_, PyAny>) -> PyResult<[f32; 4]> {
        let u = crate::convert::vector::<NA>(u, "u")?;
        Ok(self.lock()?.env()?.input_to_action(&u))
    }

    /// Actions ``(n, 4)`` of the expert ``kind`` (``"tuned"``, the default, / ``"paper"``
    /// NMPC, ``"tuned-steady"``: the tuned NMPC without its transient weights, so its action
    /// holds no timer since the last force step, or ``"pid"``) for every env's current state,
    /// solved in parallel with the GIL released; from 32 envs Ctrl-C is checked every 50 ms
    /// (``KeyboardInterrupt``; the interrupted kind's controllers start afresh at the next
    /// call). Each call advances the kind's controllers (an NMPC is warm-started from its
    /// previous answer): asked twice at the same state, an NMPC expert's second answer comes
    /// from its first's warm start and may differ from it.
    /// With the suffix ``-privileged`` (``"tuned-privileged"`` …) each env's controller uses
    /// that env's true, domain-randomised parameters (rebuilt at every episode start) instead
    /// of the nominal ones: a privileged expert for imitation under domain randomisation.
    ///
    /// Raises:
    ///     InvalidParameterError: unknown ``kind``.
    ///     StateError: before the first reset.
    // Each kind keeps one controller per env, so warm starts persist within an episode.
    #[pyo3(signature = (kind = "tuned"))]
    fn expert_actions<'py>(&self, py: Python<'py>, kind: &str) -> PyResult<Bound<'py, PyAny>> {
        let mut g = self.lock()?;
        let inner = &mut *g;
        let env = inner.env.as_ref().ok_or_else(closed_err)?;
        if !inner.experts.contains_key(kind) {
            let (k, privileged) = expert_kind(kind)?;
            let expert = py
                .detach(|| match privileged {
                    true => Expert::with_true_params(k, env),
                    false => Expert::new(k, env),
                })
                .py()?;
            inner.experts.insert(kind.to_string(), expert);
        }
        let expert = inner
            .experts
            .get_mut(kind)
            .ok_or_else(|| Kind::Base.err("internal: expert cache"))?;
        // A large batch checks for Ctrl-C every 50 ms while it solves (on a helper thread): an
        // interrupted call raises `KeyboardInterrupt` and drops this kind's controllers.
        if env.num_envs() < INTERRUPTIBLE_EXPERT_ENVS {
            let a = py.detach(|| expert.actions(env).map(|a| a.to_vec())).py()?;
            return Ok(fresh_rows(py, &a, NA)?.into_any());
        }
        let (a, interrupted) = py.detach(|| {
            crate::nmpc::batch_checking_signals(|stop| {
                expert
                    .actions_until(env, stop)
                    .map(|a| a.map(<[f32]>::to_vec))
            })
        });
        match (a.py()?, interrupted) {
            (Some(a), None) => Ok(fresh_rows(py, &a, NA)?.into_any()),
            (_, Some(e)) => {
                inner.experts.remove(kind);
                Err(e)
            }
            (None, None) => Err(Kind::Base.err("internal: expert stopped without a signal")),
        }
    }

    /// Rotor inputs ``(n, 4)`` of the last :meth:`expert_actions` call of ``kind``.
    ///
    /// Raises:
    ///     StateError: ``kind`` has not been queried yet.
    #[pyo3(signature = (kind = "tuned"))]
    fn expert_inputs<'py>(&self, py: Python<'py>, kind: &str) -> PyResult<Bound<'py, PyAny>> {
        expert_kind(kind)?;
        let g = self.lock()?;
        match g.experts.get(kind) {
            Some(e) => Ok(fresh_rows(py, e.inputs(), NA)?.into_any()),
            None => Err(Kind::State.err(format!(
                "expert `{kind}` has not been queried yet: call expert_actions(\"{kind}\") first"
            ))),
        }
    }

    /// Wall time [s] of each env's NMPC solve in the last :meth:`expert_actions` call of
    /// ``kind`` ``(n,)`` (NaN for the PID).
    ///
    /// Raises:
    ///     StateError: ``kind`` has not been queried yet.
    #[pyo3(signature = (kind = "tuned"))]
    fn expert_solve_times<'py>(&self, py: Python<'py>, kind: &str) -> PyResult<Bound<'py, PyAny>> {
        expert_kind(kind)?;
        let g = self.lock()?;
        match g.experts.get(kind) {
            Some(e) => Ok(PyArray1::from_vec(py, e.solve_times()).into_any()),
            None => Err(Kind::State.err(format!(
                "expert `{kind}` has not been queried yet: call expert_actions(\"{kind}\") first"
            ))),
        }
    }

    /// Release the batch.
    fn close(&self) -> PyResult<()> {
        let mut g = self.lock()?;
        g.env = None;
        g.experts.clear();
        Ok(())
    }

    /// The complete state (configuration, buffers, generators, schedules, experts with their
    /// warm starts): :meth:`from_bytes` rebuilds a batch that steps exactly as this one.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let g = self.lock()?;
        let snap = SnapshotRef {
            env: g.env()?,
            experts: &g.experts,
        };
        let bytes = postcard::to_allocvec(&snap)
            .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))?;
        Ok(PyBytes::new(py, &bytes))
    }

    /// Rebuild a batch from :meth:`to_bytes`.
    ///
    /// Raises:
    ///     InvalidParameterError: bytes that are not a consistent snapshot of this version.
    #[staticmethod]
    fn from_bytes(data: &[u8]) -> PyResult<Self> {
        let snap: Snapshot = postcard::from_bytes(data).map_err(|e| {
            Kind::InvalidParameter.err(format!("not a BatchEnv snapshot of this version: {e}"))
        })?;
        if let Some((kind, _)) = snap
            .experts
            .iter()
            .find(|(_, e)| e.num_envs() != snap.env.num_envs())
        {
            return Err(Kind::InvalidParameter.err(format!(
                "not a consistent BatchEnv snapshot: expert `{kind}` has the wrong number of envs"
            )));
        }
        Ok(Self::wrap(snap.env, snap.experts))
    }

    /// Pickle support (`pickle`, `copy.deepcopy`): the full state, see `to_bytes`.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let ctor = slf.getattr(intern!(py, "from_bytes"))?;
        let bytes = slf.get().to_bytes(py)?;
        PyTuple::new(py, [ctor, PyTuple::new(py, [bytes.into_any()])?.into_any()])
    }

    fn __repr__(&self) -> PyResult<String> {
        let g = self.lock()?;
        Ok(match &g.env {
            Some(e) => format!(
                "BatchEnv(task={}, num_envs={}, obs_dim={})",
                e.config().task.name(),
                e.num_envs(),
                e.obs_dim()
            ),
            None => "BatchEnv(closed)".to_string(),
        })
    }
}

/// The borrowed form of [`Snapshot`], for writing.
#[derive(Serialize)]
struct SnapshotRef<'a> {
    env: &'a RustBatchEnv,
    experts: &'a BTreeMap<String, Expert>,
}

/// Add the env classes and the env defaults to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<PyBatchEnv>()?;
    m.add_class::<PyInfoSnapshot>()?;
    let defaults = pythonize::pythonize(py, &EnvConfig::default())
        .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))?;
    m.add("ENV_DEFAULTS", defaults)?;
    m.add("INFO_KEYS", PyTuple::new(m.py(), info_keys())?)?;
    let (t0, f) = quadnmpc_env::DisturbanceConfig::SEED_STEP;
    m.add("SEED_STEP", (t0, (f[0], f[1], f[2])))?;
    m.add(
        "DEFAULT_WIND_RANGE",
        quadnmpc_env::DisturbanceConfig::DEFAULT_WIND_RANGE,
    )?;
    m.add(
        "DONE_REASONS",
        DoneReason::ALL
            .iter()
            .map(DoneReason::name)
            .collect::<Vec<_>>(),
    )?;
    m.add("MAX_ENVS", quadnmpc_env::MAX_ENVS)?;
    m.add(
        "MAX_EPISODE_STEPS_LIMIT",
        quadnmpc_env::MAX_EPISODE_STEPS_LIMIT,
    )?;
    Ok(())
}
