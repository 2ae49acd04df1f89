//! `ShmBatchEnv`: a session of envs on a server, with the methods of `BatchEnv`.

use std::sync::{Mutex, MutexGuard, TryLockError};

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use quadnmpc_env::{BatchEnv as RustBatchEnv, EnvConfig, NA};
use quadnmpc_plant::NX;
use quadnmpc_server::client::Sent;
use quadnmpc_server::protocol::{self, Call};
use quadnmpc_server::remote::Session;
use quadnmpc_server::{Client, ClientError, Reply};

use super::{array, expert_id, protocol_err, retry_after_gc, timeout_of, PyReply};
use crate::convert::{fresh_rows, fresh_vec, read_f32_into};
use crate::env::{config_from, optional_mask};
use crate::errors::{busy_err, client_err, IntoPyResult, Kind};
use crate::info::{info_batch, info_row, info_rows, key_selection, InfoPool, PyInfoSnapshot};

struct ShmInner {
    session: Session,
    n: usize,
    d: usize,
    /// A one-world batch of the same config: validates locally and answers the pure functions
    /// (`action_to_input`, `input_to_action`, `config`).
    local: RustBatchEnv,
    latest: Option<Py<PyReply>>,
    sent: Option<Sent>,
    /// `(env, seed)` pairs for the next reset.
    seeds: Vec<[u64; 2]>,
    scratch: Vec<f32>,
    copy: bool,
    closed: bool,
    /// Copies for the info snapshots.
    info_pool: InfoPool,
}

impl ShmInner {
    fn check_open(&self) -> PyResult<()> {
        if self.closed {
            Err(Kind::State.err("the ShmBatchEnv is closed"))
        } else {
            Ok(())
        }
    }

    fn latest<'py>(&self, py: Python<'py>) -> PyResult<&Bound<'py, PyReply>> {
        self.check_open()?;
        match &self.latest {
            Some(r) if r.get().has_block(0) => Ok(r.bind(py)),
            _ => Err(Kind::State.err("call reset() before stepping or reading the envs")),
        }
    }

    fn rows<'py>(&self, py: Python<'py>, terminal: bool) -> PyResult<Bound<'py, PyReply>> {
        let r = self.latest(py)?;
        if terminal && !r.get().has_block(1) {
            return Err(Kind::State.err("terminal rows exist only with autoreset \"same_step\""));
        }
        Ok(r.clone())
    }

    /// One round trip on the session (none may be in flight), retried after a garbage
    /// collection if every response slot is held.
    fn ask(
        &self,
        py: Python<'_>,
        mut request: impl FnMut(&Session) -> Result<Reply, ClientError> + Send,
    ) -> PyResult<Reply> {
        if self.sent.is_some() {
            return Err(Kind::State.err("a step was sent and not received: call recv() first"));
        }
        let session = &self.session;
        retry_after_gc(py, || py.detach(|| request(session)))
    }

    /// Make `reply` the latest (if it holds step rows) and return it.
    fn keep<'py>(&mut self, py: Python<'py>, reply: Reply) -> PyResult<Bound<'py, PyReply>> {
        let rows = self.session.has_rows(&reply).map_err(client_err)?;
        let r = Bound::new(py, PyReply::new(reply))?;
        if rows {
            self.latest = Some(r.clone().unbind());
        }
        Ok(r)
    }

    fn step_tuple<'py>(
        &self,
        py: Python<'py>,
        r: &Bound<'py, PyReply>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let v = r.get().rows(0)?;
        let c = self.copy;
        PyTuple::new(
            py,
            [
                array(py, r, v.obs, Some(self.d), c)?,
                array(py, r, v.rewards, None, c)?,
                array(py, r, v.terminated, None, c)?,
                array(py, r, v.truncated, None, c)?,
            ],
        )
    }

    /// A session method; the reply becomes the latest if it carries rows.
    fn call<T: serde::de::DeserializeOwned + Send>(
        &mut self,
        py: Python<'_>,
        call: Call,
    ) -> PyResult<T> {
        self.check_open()?;
        let mut out = None;
        let reply = self.ask(py, |s| {
            let (reply, value) = s.call::<serde_json::Value>(&call)?;
            out = Some(value);
            Ok(reply)
        });
        let reply = reply?;
        self.keep(py, reply)?;
        serde_json::from_value(out.unwrap_or_default())
            .map_err(|e| Kind::Server.err(format!("bad call reply: {e}")))
    }
}

impl Drop for ShmInner {
    fn drop(&mut self) {
        if !self.closed {
            // Best effort: the server also frees the session when this process's node dies.
            self.session.close_nowait();
        }
    }
}

/// ``num_envs`` environments stepped by a :func:`serve` process (``quadnmpc serve``), with
/// the methods of :class:`BatchEnv` (the core of ``quadnmpc.shm.ShmVectorEnv`` and
/// ``ShmVecEnv``). Same configuration, seeds and actions give the same observations, rewards,
/// flags and infos as :class:`BatchEnv`, bit for bit.
///
/// Arguments:
///     config: an ``EnvConfig`` as a mapping (as for :class:`BatchEnv`); validated here, then
///         sent to the server.
///     num_envs: number of environments, ``1 ..= MAX_ENVS`` (and within the server's
///         ``max_envs_per_session``).
///     server: name of the server to connect to (``"default"``: a plain ``quadnmpc serve``).
///     timeout: seconds to wait for each response, in ``(0, 86400]``.
///     copy: return private arrays instead of shared-memory views (see below).
///
/// Raises:
///     InvalidParameterError: an invalid or unknown setting, ``num_envs`` or ``timeout`` out of
///         range.
///     ServerError: no server of that name runs for this user, or it did not answer in time.
///     ServerLimitError: the server's limits of clients, sessions or envs would be exceeded.
///
/// **Zero copy.** The arrays that :meth:`reset`, :meth:`step`, :meth:`recv` and
/// :meth:`observations` return are read-only NumPy views of the response in shared memory
/// (``flags.writeable`` and ``flags.owndata`` false; ``.base`` is the :class:`ShmReply`). A view
/// keeps its response alive for as long as it exists, so reading the previous step's arrays
/// after the next step is safe; but a client holds at most :data:`SHM_MAX_LIVE` responses at
/// once, and beyond that a request raises :class:`ServerLimitError`. Copy what you store
/// (``np.array(obs)``), or pass ``copy=True``: then every array is a private copy. Every other
/// returned array is fresh.
///
/// **Round trips.** :meth:`reset`, :meth:`step` (:meth:`send` + :meth:`recv`), :meth:`params`,
/// :meth:`phase`, :meth:`disturbance_forces`, the setters, :meth:`expert_actions`,
/// :meth:`expert_inputs` and :meth:`close` ask the server; the other accessors read the latest
/// response, and :meth:`config`, :meth:`action_to_input`, :meth:`input_to_action` and
/// :attr:`hover_input` are answered locally. A request may raise :class:`ServerError` (timeout,
/// the server died) besides the errors of the matching :class:`BatchEnv` method.
///
/// Methods that reach the envs raise :class:`StateError` after :meth:`close`; requests raise
/// it between :meth:`send` and :meth:`recv`; every method raises it when another thread is
/// inside a call on the same object (an ``ShmBatchEnv`` is not shared between threads).
/// Dropping the object closes its session; the server also frees the sessions of a client
/// process that dies. Not picklable.
#[pyclass(name = "ShmBatchEnv", module = "quadnmpc._core", frozen)]
pub struct PyShmBatchEnv {
    inner: Mutex<ShmInner>,
}

impl PyShmBatchEnv {
    fn lock(&self) -> PyResult<MutexGuard<'_, ShmInner>> {
        match self.inner.try_lock() {
            Ok(g) => Ok(g),
            Err(TryLockError::WouldBlock) => Err(busy_err("ShmBatchEnv")),
            Err(TryLockError::Poisoned(p)) => Ok(p.into_inner()),
        }
    }
}

#[pymethods]
impl PyShmBatchEnv {
    #[new]
    #[pyo3(signature = (config = None, num_envs = 1, *, server = "default", timeout = 5.0, copy = false))]
    fn new(
        py: Python<'_>,
        config: Option<&Bound<'_, PyAny>>,
        num_envs: usize,
        server: &str,
        timeout: f64,
        copy: bool,
    ) -> PyResult<Self> {
        let cfg: EnvConfig = config_from(config)?;
        // (One world: a batch of several vehicles per world holds whole worlds.)
        let local = RustBatchEnv::new(cfg.clone(), cfg.swarm.vehicles).py()?;
        if num_envs == 0 || num_envs > quadnmpc_env::MAX_ENVS {
            return Err(Kind::InvalidParameter.err(format!(
                "num_envs must be in 1..={}, got {num_envs}",
                quadnmpc_env::MAX_ENVS
            )));
        }
        let timeout = timeout_of(timeout)?;
        let name = server.to_string();
        let session = py
            .detach(|| Session::open(Client::connect(&name, timeout)?, &cfg, num_envs))
            .map_err(client_err)?;
        Ok(Self {
            inner: Mutex::new(ShmInner {
                n: session.num_envs(),
                d: session.obs_dim(),
                session,
                local,
                latest: None,
                sent: None,
                seeds: Vec::new(),
                scratch: Vec::with_capacity(num_envs * NA),
                copy,
                closed: false,
                info_pool: InfoPool::default(),
            }),
        })
    }

    /// Number of environments.
    #[getter]
    fn num_envs(&self) -> PyResult<usize> {
        Ok(self.lock()?.n)
    }

    /// Length of one observation row, ``12 + 3 * lookahead``.
    #[getter]
    fn obs_dim(&self) -> PyResult<usize> {
        Ok(self.lock()?.d)
    }

    /// Nominal hover input [rad^2/s^2] (action 0 in normalized mode).
    #[getter]
    fn hover_input(&self) -> PyResult<f64> {
        Ok(self.lock()?.local.action_to_input(&[0.0; 4])[0])
    }

    /// True after :meth:`close`.
    #[getter]
    fn closed(&self) -> PyResult<bool> {
        Ok(self.lock()?.closed)
    }

    /// The id of this batch's session on the server.
    #[getter]
    fn session(&self) -> PyResult<u64> {
        Ok(self.lock()?.session.id())
    }

    /// The server's name.
    #[getter]
    fn server(&self) -> PyResult<String> {
        Ok(self.lock()?.session.client().name().to_string())
    }

    /// Seconds to wait for each response; settable, in ``(0, 86400]``
    /// (:class:`InvalidParameterError` otherwise).
    #[getter]
    fn timeout(&self) -> PyResult<f64> {
        Ok(self.lock()?.session.client().timeout().as_secs_f64())
    }

    #[setter]
    fn set_timeout(&self, seconds: f64) -> PyResult<()> {
        let t = timeout_of(seconds)?;
        self.lock()?.session.client_mut().set_timeout(t);
        Ok(())
    }

    /// True if returned arrays are private copies, False if they are read-only views of
    /// shared memory.
    #[getter]
    fn copy(&self) -> PyResult<bool> {
        Ok(self.lock()?.copy)
    }

    /// The configuration in force as a dict (defaults filled in).
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        pythonize::pythonize(py, g.local.config())
            .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))
    }

    /// Seed every env's generator (one ``u64`` per env); sent with the next :meth:`reset`.
    ///
    /// Raises:
    ///     ShapeError: not one seed per env.
    fn seed(&self, seeds: Vec<u64>) -> PyResult<()> {
        let mut g = self.lock()?;
        g.check_open()?;
        if seeds.len() != g.n {
            return Err(Kind::Shape.err(format!("expected {} seeds, got {}", g.n, seeds.len())));
        }
        g.seeds = seeds
            .iter()
            .enumerate()
            .map(|(i, &s)| [i as u64, s])
            .collect();
        Ok(())
    }

    /// Seed env ``i``'s generator; sent with its next :meth:`reset` (no round trip).
    ///
    /// Raises:
    ///     IndexOutOfRangeError: ``i >= num_envs``.
    fn seed_env(&self, i: usize, seed: u64) -> PyResult<()> {
        let mut g = self.lock()?;
        g.check_open()?;
        if i >= g.n {
            return Err(Kind::Index.err(format!("env index {i} out of range for {} envs", g.n)));
        }
        g.seeds.push([i as u64, seed]);
        Ok(())
    }

    /// Reset the envs where ``mask`` (bools, ``(n,)``) is true (all if None), continuing
    /// their generators (as :meth:`BatchEnv.reset`).
    ///
    /// Returns:
    ///     all observations ``(n, obs_dim)`` float32: a read-only view unless ``copy=True``.
    #[pyo3(signature = (mask = None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        mask: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let mut g = self.lock()?;
        g.check_open()?;
        let mask = optional_mask(mask, g.n)?;
        let seeds = std::mem::take(&mut g.seeds);
        let reply = g.ask(py, |s| s.reset(mask.as_deref(), &seeds));
        let reply = match reply {
            Ok(r) => r,
            Err(e) => {
                g.seeds = seeds;
                return Err(e);
            }
        };
        let r = g.keep(py, reply)?;
        let v = r.get().rows(0)?;
        array(py, &r, v.obs, Some(g.d), g.copy)
    }

    /// Step every env: :meth:`send` then :meth:`recv`.
    ///
    /// Arguments:
    ///     actions: ``(n, 4)`` float32 or float64 (integer and bool arrays are converted to
    ///         float64, as lists are), any memory layout, strides or byte order; a nested list
    ///         of numbers (checked here, before anything is sent).
    ///
    /// Returns:
    ///     ``(obs (n, obs_dim) float32, rewards (n,) float64, terminated (n,), truncated (n,))``:
    ///     read-only views unless ``copy=True``.
    ///
    /// Raises:
    ///     ShapeError: wrong shape, a ragged list or a non-float dtype.
    ///     NonFiniteError: NaN or infinity. On any error no env changes.
    ///     StateError: before the first reset, or a step sent and not received.
    ///     ServerLimitError: :data:`SHM_MAX_LIVE` responses are still alive.
    ///     ServerError: no answer within :attr:`timeout`, or the server is gone.
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        self.send(py, actions, None)?;
        self.recv(py)
    }

    /// Send a step with ``actions`` and return at once; :meth:`recv` waits for its result
    /// (so the caller can work while the server steps).
    ///
    /// Arguments:
    ///     actions: as for :meth:`step` (checked here, before anything is sent).
    ///     expert: ``"paper"``, ``"tuned"`` or ``"pid"``: the response also carries that
    ///         expert's actions for the new states, and :meth:`expert_actions` of the same
    ///         ``kind`` then answers without a round trip.
    ///
    /// Raises:
    ///     ShapeError, NonFiniteError: a bad action (nothing is sent).
    ///     InvalidParameterError: unknown ``expert``.
    ///     StateError: before the first reset, or a step already sent and not received.
    ///     ServerLimitError: :data:`SHM_MAX_LIVE` responses are still alive.
    ///     ServerError: the server is gone.
    #[pyo3(signature = (actions, expert = None))]
    fn send(
        &self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        expert: Option<&str>,
    ) -> PyResult<()> {
        let mut g = self.lock()?;
        g.check_open()?;
        if g.sent.is_some() {
            return Err(Kind::State.err("a step was already sent: call recv() first"));
        }
        if g.latest.is_none() {
            return Err(Kind::State.err("call reset() before step()"));
        }
        let n = g.n;
        let inner = &mut *g;
        read_f32_into(actions, "action", &[n, NA], &mut inner.scratch)?;
        if let Some(k) = inner.scratch.iter().position(|v| !v.is_finite()) {
            return Err(Kind::NonFinite.err(format!(
                "non-finite action for env {} (component {}): {}",
                k / NA,
                k % NA,
                inner.scratch[k]
            )));
        }
        let expert = expert.map(expert_id).transpose()?;
        let session = &inner.session;
        let actions = &inner.scratch;
        let sent = retry_after_gc(py, || py.detach(|| session.send_step(actions, expert)))?;
        inner.sent = Some(sent);
        Ok(())
    }

    /// Wait for the step sent by :meth:`send`.
    ///
    /// Returns:
    ///     what :meth:`step` returns.
    ///
    /// Raises:
    ///     StateError: no step was sent.
    ///     ServerError: no answer within :attr:`timeout`, or the server is gone.
    ///     ControllerError: the expert requested by :meth:`send` failed.
    fn recv<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let mut g = self.lock()?;
        g.check_open()?;
        let sent = g
            .sent
            .take()
            .ok_or_else(|| Kind::State.err("recv() without a step sent by send()"))?;
        let session = &g.session;
        let reply = py.detach(|| session.wait(sent)).map_err(client_err)?;
        let r = g.keep(py, reply)?;
        g.step_tuple(py, &r)
    }

    /// The info dict of env ``i`` (as :meth:`BatchEnv.info`), from the latest response.
    ///
    /// Raises:
    ///     IndexOutOfRangeError: ``i >= num_envs``.
    ///     StateError: ``terminal=True`` outside the same-step mode.
    #[pyo3(signature = (i, terminal = false))]
    fn info<'py>(&self, py: Python<'py>, i: usize, terminal: bool) -> PyResult<Bound<'py, PyDict>> {
        let g = self.lock()?;
        if i >= g.n {
            return Err(Kind::Index.err(format!("env index {i} out of range for {} envs", g.n)));
        }
        let r = g.rows(py, terminal)?;
        let v = r.get().rows(usize::from(terminal))?;
        info_row(py, &v, i)
    }

    /// The infos of every env as batched arrays with Gymnasium's ``_key`` masks (as
    /// :meth:`BatchEnv.infos`, ``keys`` too).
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
        let m = optional_mask(mask, g.n)?;
        let r = g.rows(py, terminal)?;
        let v = r.get().rows(usize::from(terminal))?;
        info_batch(py, &v, m.as_deref(), wanted.as_deref())
    }

    /// The infos of every env copied for building later, key by key (as
    /// :meth:`BatchEnv.info_snapshot`).
    ///
    /// Raises:
    ///     InvalidParameterError: an unknown key.
    #[pyo3(signature = (terminal = false, mask = None, keys = None))]
    fn info_snapshot(
        &self,
        py: Python<'_>,
        terminal: bool,
        mask: Option<&Bound<'_, PyAny>>,
        keys: Option<Vec<String>>,
    ) -> PyResult<PyInfoSnapshot> {
        let wanted = key_selection(keys)?;
        let g = self.lock()?;
        let m = optional_mask(mask, g.n)?;
        let r = g.rows(py, terminal)?;
        let v = r.get().rows(usize::from(terminal))?;
        Ok(g.info_pool.snapshot(&v, m, wanted))
    }

    /// The infos of every env as a list of per-env dicts (as :meth:`info`).
    #[pyo3(signature = (terminal = false))]
    fn info_list<'py>(&self, py: Python<'py>, terminal: bool) -> PyResult<Bound<'py, PyList>> {
        let g = self.lock()?;
        let r = g.rows(py, terminal)?;
        info_rows(py, &r.get().rows(usize::from(terminal))?)
    }

    /// Observations ``(n, obs_dim)``: a read-only view unless ``copy=True``.
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        let v = r.get().rows(0)?;
        array(py, &r, v.obs, Some(g.d), g.copy)
    }

    /// Terminal observations ``(n, obs_dim)`` of the last same-step autoreset (stale rows
    /// for envs that did not end).
    ///
    /// Raises:
    ///     StateError: outside the same-step mode.
    fn final_observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, true)?;
        Ok(fresh_rows(py, r.get().rows(1)?.obs, g.d)?.into_any())
    }

    /// Terminal states ``(n, 12)`` of the last same-step autoreset.
    fn final_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, true)?;
        Ok(fresh_rows(py, r.get().rows(1)?.states, NX)?.into_any())
    }

    /// States ``(n, 12)``.
    fn states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        Ok(fresh_rows(py, r.get().rows(0)?.states, NX)?.into_any())
    }

    /// Rewards ``(n,)`` of the last step.
    fn rewards<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        fresh_vec(py, r.get().rows(0)?.rewards)
    }

    /// Signed, scaled reward terms ``(n, 4)``: position, attitude, input, termination.
    fn reward_terms<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        Ok(fresh_rows(py, r.get().rows(0)?.reward_terms, quadnmpc_env::NREWARD)?.into_any())
    }

    /// Terminated flags ``(n,)`` of the last step.
    fn terminated<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        fresh_vec(py, r.get().rows(0)?.terminated)
    }

    /// Truncated flags ``(n,)`` of the last step.
    fn truncated<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        fresh_vec(py, r.get().rows(0)?.truncated)
    }

    /// Episode times ``(n,)`` [s].
    fn times<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        fresh_vec(py, r.get().rows(0)?.times)
    }

    /// Steps in the current episode ``(n,)``.
    fn step_counts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        fresh_vec(py, r.get().rows(0)?.steps)
    }

    /// Cost columns ``(n, 5)`` of the last step: the unscaled position, attitude and input
    /// costs, the safety cost (1 if the step ended in collision, else 0) and the clearance to
    /// the nearest obstacle surface [m] (+inf without obstacles).
    fn costs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        Ok(fresh_rows(py, r.get().rows(0)?.costs, quadnmpc_env::NCOST)?.into_any())
    }

    /// Applied rotor inputs ``(n, 4)`` [rad^2/s^2] of the last step.
    fn inputs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        Ok(fresh_rows(py, r.get().rows(0)?.inputs, NA)?.into_any())
    }

    /// 12-state references ``(n, 12)`` at each env's current time.
    fn reference_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        Ok(fresh_rows(py, r.get().rows(0)?.refs, NX)?.into_any())
    }

    /// Why each env's episode ended in its last step (``"none"`` while it goes on).
    fn done_reasons(&self, py: Python<'_>) -> PyResult<Vec<&'static str>> {
        let g = self.lock()?;
        let r = g.rows(py, false)?;
        Ok(r.get().rows(0)?.reasons.iter().map(|d| d.name()).collect())
    }

    /// Parameters of env ``i``'s episode (after domain randomisation) as a dict.
    fn params<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyAny>> {
        let p: quadnmpc_plant::QuadParams = self.lock()?.call(py, Call::Params { i })?;
        pythonize::pythonize(py, &p).map_err(|e| Kind::Base.err(format!("internal error: {e}")))
    }

    /// Trajectory phase of env ``i`` [s].
    fn phase(&self, py: Python<'_>, i: usize) -> PyResult<f64> {
        self.lock()?.call(py, Call::Phase { i })
    }

    /// External forces ``(n, 3)`` [N] acting during each env's next step.
    fn disturbance_forces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let rows: Vec<[f64; 3]> = self.lock()?.call(py, Call::DisturbanceForces)?;
        let flat: Vec<f64> = rows.into_iter().flatten().collect();
        Ok(fresh_rows(py, &flat, 3)?.into_any())
    }

    /// Overwrite env ``i``'s state (12 finite floats) and recompute its observation.
    ///
    /// Raises:
    ///     ShapeError, NonFiniteError: a bad state.
    ///     InvalidParameterError: a state whose observation does not fit in float32.
    fn set_state(&self, py: Python<'_>, i: usize, state: &Bound<'_, PyAny>) -> PyResult<()> {
        let x = crate::convert::vector::<NX>(state, "state")?;
        self.lock()?.call(
            py,
            Call::SetState {
                i,
                state: x.to_vec(),
            },
        )
    }

    /// Change the autoreset mode (pending next-step resets are dropped).
    fn set_autoreset(&self, py: Python<'_>, mode: &str) -> PyResult<()> {
        let mut g = self.lock()?;
        let m = quadnmpc_env::AutoresetMode::parse(mode).py()?;
        g.call::<()>(py, Call::SetAutoreset { mode: m })?;
        g.local.set_autoreset(m).py()
    }

    /// Change the episode length (``None``: no limit); applies to the running episodes.
    #[pyo3(signature = (steps))]
    fn set_max_episode_steps(&self, py: Python<'_>, steps: Option<u32>) -> PyResult<()> {
        let mut g = self.lock()?;
        g.local.set_max_episode_steps(steps).py()?;
        g.call(py, Call::SetMaxEpisodeSteps { steps })
    }

    /// Rotor inputs [rad^2/s^2] of one action (as :meth:`BatchEnv.action_to_input`).
    fn action_to_input(&self, action: &Bound<'_, PyAny>) -> PyResult<[f64; 4]> {
        let a = crate::env::one_action(action)?;
        Ok(self.lock()?.local.action_to_input(&a))
    }

    /// The action that maps onto rotor inputs ``u`` (as :meth:`BatchEnv.input_to_action`).
    fn input_to_action(&self, u: &Bound<'_, PyAny>) -> PyResult<[f32; 4]> {
        let u = crate::convert::vector::<4>(u, "u")?;
        Ok(self.lock()?.local.input_to_action(&u))
    }

    /// Actions ``(n, 4)`` of the expert ``kind`` (default ``"tuned"``) for every env's
    /// current state, solved on the server; taken from the latest response without a round
    /// trip if its step was sent with ``expert=kind`` (see :meth:`send`).
    ///
    /// Raises:
    ///     InvalidParameterError: unknown ``kind``.
    ///     StateError: before the first reset.
    #[pyo3(signature = (kind = "tuned"))]
    fn expert_actions<'py>(&self, py: Python<'py>, kind: &str) -> PyResult<Bound<'py, PyAny>> {
        let expert = expert_id(kind)?;
        let g = self.lock()?;
        let r = g.latest(py)?.clone();
        let h = &r.get().header;
        if h.expert_id() == Some(expert) {
            let e = protocol::expert_actions(r.get().payload(), h, g.n).map_err(protocol_err)?;
            return Ok(fresh_rows(py, e, NA)?.into_any());
        }
        let reply = g.ask(py, |s| s.expert(expert))?;
        let e =
            protocol::expert_actions(reply.payload(), reply.header(), g.n).map_err(protocol_err)?;
        Ok(fresh_rows(py, e, NA)?.into_any())
    }

    /// Rotor inputs ``(n, 4)`` of the last :meth:`expert_actions` call of ``kind`` (or of the
    /// last step sent with ``expert=kind``), as :meth:`BatchEnv.expert_inputs`: read from the
    /// server's expert without a new solve (one round trip).
    ///
    /// Raises:
    ///     InvalidParameterError: unknown ``kind``.
    ///     StateError: ``kind`` has not been queried yet.
    #[pyo3(signature = (kind = "tuned"))]
    fn expert_inputs<'py>(&self, py: Python<'py>, kind: &str) -> PyResult<Bound<'py, PyAny>> {
        let expert = expert_id(kind)?;
        let g = self.lock()?;
        g.check_open()?;
        let reply = g.ask(py, |s| s.last_expert(expert))?;
        let u =
            protocol::expert_inputs(reply.payload(), reply.header(), g.n).map_err(protocol_err)?;
        Ok(fresh_rows(py, u, NA)?.into_any())
    }

    /// Close the session on the server (idempotent; a server that is gone is not an
    /// error).
    fn close(&self, py: Python<'_>) -> PyResult<()> {
        let mut g = self.lock()?;
        if g.closed {
            return Ok(());
        }
        g.sent = None;
        // A server that is gone is not an error.
        let session = &g.session;
        let _ = retry_after_gc(py, || py.detach(|| session.close()));
        g.closed = true;
        g.latest = None;
        Ok(())
    }

    fn __repr__(&self) -> PyResult<String> {
        let g = self.lock()?;
        Ok(format!(
            "ShmBatchEnv(num_envs={}, server={:?}, session={}{})",
            g.n,
            g.session.client().name(),
            g.session.id(),
            if g.closed { ", closed" } else { "" }
        ))
    }
}
