//! `quadnmpc._core.ShmBatchEnv`, `ShmExpert` and `serve`: the shared-memory server and its
//! clients (`quadnmpc_server`) for Python.
//!
//! `ShmBatchEnv` has the methods of `BatchEnv` (so `quadnmpc.shm.ShmVectorEnv` and `ShmVecEnv`
//! are the in-process env classes over it), but its envs live in a server process. The arrays
//! `step` and `reset` return are read-only NumPy views of the response in shared memory: their
//! base is the `ShmReply` that holds the sample, so a view stays valid for as long as it exists
//! (SB3 reading the previous step's observation after the next `step` is safe). A client may hold
//! at most `MAX_LIVE` responses at once; with `copy=True` every array is a private copy and
//! responses are returned at once.
//!
//! This is the one module of the crate with `unsafe` code: building the views.
#![allow(unsafe_code)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};
use std::time::Duration;

use numpy::ndarray::{ArrayView, IxDyn};
use numpy::{PyArray, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use quadnmpc_env::{BatchEnv as RustBatchEnv, EnvConfig, StepView, NA};
use quadnmpc_plant::NX;
use quadnmpc_server::client::{Chunk, Subscription};
use quadnmpc_server::client::{Sent, Target};
use quadnmpc_server::protocol::{self, flags, label as lsec, Op, RequestHeader, Section};
use quadnmpc_server::rollout::chunk;
use quadnmpc_server::server::{ServerConfig, MAX_ACTIVE_REQUESTS};
use quadnmpc_server::{Client, ClientError, Limits, Reply};

use crate::convert::{fresh_rows, fresh_vec, read_f32_into};
use crate::env::{bool_mask, config_from, info_batch, info_row, info_rows};
use crate::errors::{busy_err, client_err, IntoPyResult, Kind};

/// Responses one client can hold at once (views, the latest step, one in flight).
pub const MAX_LIVE: usize = MAX_ACTIVE_REQUESTS;

fn protocol_err(e: protocol::DecodeError) -> PyErr {
    Kind::Server.err(format!("invalid response from the server: {e}"))
}

fn timeout_of(seconds: f64) -> PyResult<Duration> {
    if seconds.is_finite() && seconds > 0.0 && seconds <= 86_400.0 {
        Ok(Duration::from_secs_f64(seconds))
    } else {
        Err(Kind::InvalidParameter.err(format!(
            "timeout must be in (0, 86400] seconds, got {seconds}"
        )))
    }
}

/// A response of the server held in shared memory: the ``.base`` of the read-only views
/// that :class:`ShmBatchEnv` returns. It keeps its sample mapped and unchanged for as long as
/// it lives, and counts against the client's :data:`SHM_MAX_LIVE` responses. Not constructible
/// from Python.
#[pyclass(name = "ShmReply", module = "quadnmpc._core", frozen)]
pub struct PyReply {
    /// Holds the sample (in a `Mutex` only to make the class `Sync`; never locked).
    _held: Mutex<Held>,
    /// Start and length of the payload: the sample stays mapped and unchanged while `reply`
    /// lives, so the address is stable.
    ptr: usize,
    len: usize,
    header: protocol::ResponseHeader,
}

/// What a [`PyReply`] keeps alive: a response or a rollout chunk (never read: holding it keeps
/// the sample borrowed, dropping it returns the sample).
#[allow(dead_code)]
enum Held {
    Reply(Reply),
    Chunk(Chunk),
}

impl PyReply {
    fn new(reply: Reply) -> Self {
        let p = reply.payload();
        let (ptr, len) = (p.as_ptr() as usize, p.len());
        let header = *reply.header();
        Self {
            _held: Mutex::new(Held::Reply(reply)),
            ptr,
            len,
            header,
        }
    }

    fn chunk(chunk: Chunk) -> Self {
        let p = chunk.payload();
        let (ptr, len) = (p.as_ptr() as usize, p.len());
        let header = *chunk.header();
        Self {
            _held: Mutex::new(Held::Chunk(chunk)),
            ptr,
            len,
            header,
        }
    }

    /// The payload.
    fn payload(&self) -> &[u8] {
        // SAFETY: `ptr..ptr+len` is the payload of the sample owned by `self._held`, which is
        // neither moved nor written while it is alive (responses are read-only for clients), and
        // `self` outlives the returned borrow.
        unsafe { std::slice::from_raw_parts(self.ptr as *const u8, self.len) }
    }

    fn rows(&self, block: usize) -> PyResult<StepView<'_>> {
        protocol::step_view(self.payload(), &self.header, block).map_err(protocol_err)
    }

    fn has_block(&self, block: usize) -> bool {
        let bit = if block == 0 {
            protocol::response_flags::CURRENT
        } else {
            protocol::response_flags::TERMINAL
        };
        self.header.flags & bit != 0
    }
}

#[pymethods]
impl PyReply {
    /// Size of the payload [bytes].
    #[getter]
    fn nbytes(&self) -> usize {
        self.len
    }

    fn __repr__(&self) -> String {
        format!("ShmReply(op={}, {} bytes)", self.header.op, self.len)
    }
}

/// `call()`, and once more after a full garbage collection if every sample slot is held: views
/// caught in reference cycles (SB3's callbacks keep frames alive, for one) are only freed by the
/// cyclic collector, and that is no reason to fail.
fn retry_after_gc<T>(
    py: Python<'_>,
    mut call: impl FnMut() -> Result<T, ClientError>,
) -> PyResult<T> {
    match call() {
        Err(ClientError::TooManyLive(_)) => {
            py.import("gc")?.call_method0("collect")?;
            call().map_err(client_err)
        }
        other => other.map_err(client_err),
    }
}

/// A read-only view of `values` (inside `owner`'s payload) with `shape`, based on `owner`.
fn view<'py, T: numpy::Element>(
    owner: &Bound<'py, PyReply>,
    values: &[T],
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    debug_assert_eq!(values.len(), shape.iter().product::<usize>());
    // SAFETY: `values` lies in the payload of `owner` (checked and aligned by
    // `protocol::step_view`), has `shape.product()` elements, and is never written while
    // `owner` lives.
    let a = unsafe { ArrayView::from_shape_ptr(IxDyn(shape), values.as_ptr()) };
    // SAFETY: `owner` becomes the array's base object, so the sample outlives the array; the
    // memory is not reallocated while `owner` lives (see `PyReply::payload`).
    let arr = unsafe { PyArray::borrow_from_array(&a, owner.clone().into_any()) };
    arr.readwrite().make_nonwriteable();
    Ok(arr.into_any())
}

/// Returned arrays: views of the reply, or copies with `copy=True`.
fn array<'py, T: numpy::Element + Copy>(
    py: Python<'py>,
    owner: &Bound<'py, PyReply>,
    values: &[T],
    cols: Option<usize>,
    copy: bool,
) -> PyResult<Bound<'py, PyAny>> {
    match (copy, cols) {
        (true, Some(c)) => Ok(fresh_rows(py, values, c)?.into_any()),
        (true, None) => fresh_vec(py, values),
        (false, Some(c)) => view(owner, values, &[values.len() / c.max(1), c]),
        (false, None) => view(owner, values, &[values.len()]),
    }
}

struct ShmInner {
    client: Client,
    session: u64,
    n: usize,
    d: usize,
    /// A one-env batch of the same config: validates locally and answers the pure functions
    /// (`action_to_input`, `input_to_action`, `config`).
    local: RustBatchEnv,
    latest: Option<Py<PyReply>>,
    sent: Option<Sent>,
    seeds: Vec<u64>,
    scratch: Vec<f32>,
    copy: bool,
    closed: bool,
}

impl ShmInner {
    fn check_open(&self) -> PyResult<()> {
        if self.closed {
            Err(Kind::State.err("the ShmBatchEnv is closed"))
        } else {
            Ok(())
        }
    }

    fn header(&self, op: Op) -> RequestHeader {
        let mut h = RequestHeader::new(op);
        h.session = self.session;
        h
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

    fn request(&mut self, py: Python<'_>, h: RequestHeader, body: &[&[u8]]) -> PyResult<Reply> {
        if self.sent.is_some() {
            return Err(Kind::State.err("a step was sent and not received: call recv() first"));
        }
        let client = &self.client;
        retry_after_gc(py, || py.detach(|| client.request(Target::Step, h, body)))
    }

    /// Make `reply` the latest (if it holds step rows) and return it.
    fn keep<'py>(&mut self, py: Python<'py>, reply: Reply) -> PyResult<Bound<'py, PyReply>> {
        let r = Bound::new(py, PyReply::new(reply))?;
        if r.get().has_block(0) {
            if r.get().header.count as usize != self.n || r.get().header.obs_dim as usize != self.d
            {
                return Err(Kind::Server.err("the server answered with rows of another session"));
            }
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

    fn call(
        &mut self,
        py: Python<'_>,
        method: &str,
        args: serde_json::Value,
    ) -> PyResult<serde_json::Value> {
        self.check_open()?;
        let body = serde_json::json!({"method": method, "args": args}).to_string();
        let reply = self.request(py, self.header(Op::Call), &[body.as_bytes()])?;
        let r = self.keep(py, reply)?;
        let [o, l] = r.get().header.sections[Section::BODY];
        let bytes = &r.get().payload()[o as usize..(o + l) as usize];
        serde_json::from_slice(bytes).map_err(|e| Kind::Server.err(format!("bad call reply: {e}")))
    }
}

impl Drop for ShmInner {
    fn drop(&mut self) {
        if !self.closed {
            // Best effort: the server also frees the session when this process's node dies.
            let h = self.header(Op::Close);
            let _ = self.client.send(Target::Step, h, &[]);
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

fn expert_code(kind: &str) -> PyResult<u64> {
    quadnmpc_server::sessions::EXPERTS
        .iter()
        .position(|&k| k == kind)
        .map(|i| i as u64)
        .ok_or_else(|| {
            Kind::InvalidParameter.err(format!(
                "unknown expert `{kind}`; expected \"paper\", \"tuned\" or \"pid\""
            ))
        })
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
        let local = RustBatchEnv::new(cfg.clone(), 1).py()?;
        if num_envs == 0 || num_envs > quadnmpc_env::MAX_ENVS {
            return Err(Kind::InvalidParameter.err(format!(
                "num_envs must be in 1..={}, got {num_envs}",
                quadnmpc_env::MAX_ENVS
            )));
        }
        let timeout = timeout_of(timeout)?;
        let body = serde_json::to_vec(&cfg)
            .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))?;
        let name = server.to_string();
        let (client, reply) = py
            .detach(|| -> Result<(Client, Reply), ClientError> {
                let client = Client::connect(&name, timeout)?;
                let mut h = RequestHeader::new(Op::Open);
                h.count = u32::try_from(num_envs).unwrap_or(u32::MAX);
                let reply = client.request(Target::Step, h, &[&body])?;
                Ok((client, reply))
            })
            .map_err(client_err)?;
        let h = *reply.header();
        drop(reply);
        Ok(Self {
            inner: Mutex::new(ShmInner {
                client,
                session: h.session,
                n: h.count as usize,
                d: h.obs_dim as usize,
                local,
                latest: None,
                sent: None,
                seeds: Vec::new(),
                scratch: Vec::with_capacity(num_envs * NA),
                copy,
                closed: false,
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
        Ok(self.lock()?.session)
    }

    /// The server's name.
    #[getter]
    fn server(&self) -> PyResult<String> {
        Ok(self.lock()?.client.name().to_string())
    }

    /// Seconds to wait for each response; settable, in ``(0, 86400]``
    /// (:class:`InvalidParameterError` otherwise).
    #[getter]
    fn timeout(&self) -> PyResult<f64> {
        Ok(self.lock()?.client.timeout().as_secs_f64())
    }

    #[setter]
    fn set_timeout(&self, seconds: f64) -> PyResult<()> {
        let t = timeout_of(seconds)?;
        self.lock()?.client.set_timeout(t);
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
            .flat_map(|(i, &s)| [i as u64, s])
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
        g.seeds.extend([i as u64, seed]);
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
        let n = g.n;
        let mut h = g.header(Op::Reset);
        let mut mask_bytes = Vec::new();
        if let Some(m) = mask.filter(|m| !m.is_none()) {
            let m = bool_mask(m, n, "mask")?;
            mask_bytes = m.iter().map(|&b| u8::from(b)).collect();
            mask_bytes.resize(protocol::aligned(n), 0);
            h.flags |= flags::MASK;
        }
        let seeds = std::mem::take(&mut g.seeds);
        h.arg = (seeds.len() / 2) as u64;
        let reply = g.request(py, h, &[&mask_bytes, bytemuck::cast_slice(&seeds)]);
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
        let mut h = inner.header(Op::Step);
        if let Some(kind) = expert {
            h.flags |= flags::EXPERT;
            h.arg = expert_code(kind)?;
        }
        let client = &inner.client;
        let body: &[u8] = bytemuck::cast_slice(&inner.scratch);
        let sent = retry_after_gc(py, || py.detach(|| client.send(Target::Step, h, &[body])))?;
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
        let client = &g.client;
        let reply = py.detach(|| client.wait(sent)).map_err(client_err)?;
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
    /// :meth:`BatchEnv.infos`).
    #[pyo3(signature = (terminal = false, mask = None))]
    fn infos<'py>(
        &self,
        py: Python<'py>,
        terminal: bool,
        mask: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let g = self.lock()?;
        let m = match mask.filter(|m| !m.is_none()) {
            Some(m) => Some(bool_mask(m, g.n, "mask")?),
            None => None,
        };
        let r = g.rows(py, terminal)?;
        let v = r.get().rows(usize::from(terminal))?;
        info_batch(py, &v, m.as_deref())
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

    /// Unscaled cost terms ``(n, 3)``: position, attitude, input of the last step.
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
        let v = self
            .lock()?
            .call(py, "params", serde_json::json!({"i": i}))?;
        pythonize::pythonize(py, &v).map_err(|e| Kind::Base.err(format!("internal error: {e}")))
    }

    /// Trajectory phase of env ``i`` [s].
    fn phase(&self, py: Python<'_>, i: usize) -> PyResult<f64> {
        let v = self
            .lock()?
            .call(py, "phase", serde_json::json!({"i": i}))?;
        v.as_f64()
            .ok_or_else(|| Kind::Server.err("bad phase reply"))
    }

    /// External forces ``(n, 3)`` [N] acting during each env's next step.
    fn disturbance_forces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v = self
            .lock()?
            .call(py, "disturbance_forces", serde_json::Value::Null)?;
        let rows: Vec<[f64; 3]> =
            serde_json::from_value(v).map_err(|e| Kind::Server.err(e.to_string()))?;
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
            "set_state",
            serde_json::json!({"i": i, "state": x.to_vec()}),
        )?;
        Ok(())
    }

    /// Change the autoreset mode (pending next-step resets are dropped).
    fn set_autoreset(&self, py: Python<'_>, mode: &str) -> PyResult<()> {
        let mut g = self.lock()?;
        let m = quadnmpc_env::AutoresetMode::parse(mode).py()?;
        g.call(py, "set_autoreset", serde_json::json!({"mode": mode}))?;
        g.local.set_autoreset(m).py()
    }

    /// Change the episode length (``None``: no limit); applies to the running episodes.
    #[pyo3(signature = (steps))]
    fn set_max_episode_steps(&self, py: Python<'_>, steps: Option<u32>) -> PyResult<()> {
        let mut g = self.lock()?;
        g.local.set_max_episode_steps(steps).py()?;
        g.call(
            py,
            "set_max_episode_steps",
            serde_json::json!({"steps": steps}),
        )?;
        Ok(())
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
        let code = expert_code(kind)?;
        let mut g = self.lock()?;
        let r = g.latest(py)?.clone();
        let h = &r.get().header;
        if h.flags & protocol::response_flags::EXPERT != 0 && u64::from(h.expert) == code + 1 {
            let e = protocol::section::<f32>(r.get().payload(), h, Section::EXPERT, g.n * NA)
                .map_err(protocol_err)?;
            return Ok(fresh_rows(py, e, NA)?.into_any());
        }
        let mut req = g.header(Op::Expert);
        req.arg = code;
        let reply = g.request(py, req, &[])?;
        let e =
            protocol::section::<f32>(reply.payload(), reply.header(), Section::EXPERT, g.n * NA)
                .map_err(protocol_err)?;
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
        let code = expert_code(kind)?;
        let mut g = self.lock()?;
        g.check_open()?;
        let mut req = g.header(Op::Expert);
        req.arg = code;
        req.flags = flags::LAST;
        let reply = g.request(py, req, &[])?;
        let u = protocol::section::<f64>(reply.payload(), reply.header(), Section::BODY, g.n * NA)
            .map_err(protocol_err)?;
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
        let h = g.header(Op::Close);
        let result = g.request(py, h, &[]);
        g.closed = true;
        g.latest = None;
        match result {
            Ok(_) | Err(_) => Ok(()),
        }
    }

    fn __repr__(&self) -> PyResult<String> {
        let g = self.lock()?;
        Ok(format!(
            "ShmBatchEnv(num_envs={}, server={:?}, session={}{})",
            g.n,
            g.client.name(),
            g.session,
            if g.closed { ", closed" } else { "" }
        ))
    }
}

/// NMPC labels solved on the cores of a :func:`serve` process (the core of
/// ``quadnmpc.shm.ExpertClient``).
///
/// Arguments:
///     server: name of the server to connect to (``"default"``: a plain ``quadnmpc serve``).
///     timeout: seconds to wait for each response, in ``(0, 86400]``.
///
/// Raises:
///     InvalidParameterError: ``timeout`` out of range.
///     ServerError: no server of that name runs for this user, or it did not answer in time.
///     ServerLimitError: the server's limit of clients would be exceeded.
///
/// Methods raise :class:`StateError` when another thread is inside a call on the same object.
#[pyclass(name = "ShmExpert", module = "quadnmpc._core", frozen)]
pub struct PyShmExpert {
    client: Mutex<Client>,
}

#[pymethods]
impl PyShmExpert {
    #[new]
    #[pyo3(signature = (*, server = "default", timeout = 30.0))]
    fn new(py: Python<'_>, server: &str, timeout: f64) -> PyResult<Self> {
        let timeout = timeout_of(timeout)?;
        let name = server.to_string();
        let client = py
            .detach(|| Client::connect(&name, timeout))
            .map_err(client_err)?;
        Ok(Self {
            client: Mutex::new(client),
        })
    }

    /// A fresh ping of the server's step service: ``protocol``, ``version``, ``name``,
    /// ``limits``, ``node``, ``pid``, ``max_active_requests`` and its current load,
    /// ``sessions`` (open sessions and streams) and ``envs`` (their envs).
    fn server_info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let c = self.client.try_lock().map_err(|_| busy_err("ShmExpert"))?;
        let reply = py
            .detach(|| c.request(Target::Step, RequestHeader::new(Op::Ping), &[]))
            .map_err(client_err)?;
        let v: serde_json::Value = serde_json::from_slice(reply.body())
            .map_err(|e| Kind::Server.err(format!("bad ping reply: {e}")))?;
        pythonize::pythonize(py, &v).map_err(|e| Kind::Base.err(e.to_string()))
    }

    /// Solve ``n`` independent OCPs on the server with the settings and model of ``nmpc``,
    /// each from a cold start: bit for bit what ``nmpc.solve_batch(states, times, reference)``
    /// returns (``nmpc``'s own state is neither used nor changed).
    ///
    /// Arguments:
    ///     states: ``(n, 12)``.
    ///     times: ``(n,)`` [s].
    ///     reference: a task name (``None``: ``"figure8"``, not ``nmpc``'s default reference),
    ///         or windows ``(n, N, 3)`` of positions / ``(n, N, 12)`` of states.
    ///
    /// Returns:
    ///     ``(u (n, 4), status (list of n), fallback (n,) bool, cost (n,) float64,
    ///     iterations (n,) int64)``, as the fields of :class:`NmpcBatchResult`.
    ///
    /// Raises:
    ///     ShapeError: wrong shapes.
    ///     NonFiniteError: NaN or infinity in an array.
    ///     InvalidReferenceError: unknown task name (as ``solve_batch``).
    ///     ServerLimitError: more items (``max_label_items``) or bytes than the server takes.
    ///     ServerError: no answer within the timeout, or the server is gone.
    #[pyo3(signature = (states, times, nmpc, reference = None))]
    fn label<'py>(
        &self,
        py: Python<'py>,
        states: &Bound<'py, PyAny>,
        times: &Bound<'py, PyAny>,
        nmpc: &Bound<'py, crate::nmpc::PyNmpc>,
        reference: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let c = self.client.try_lock().map_err(|_| busy_err("ShmExpert"))?;
        let (settings, params) = {
            let m = crate::nmpc::read(nmpc)?;
            (m.inner.settings().clone(), *m.inner.params())
        };
        let horizon = settings.horizon;
        let xs = f64_rows(states, "states")?;
        if xs.1.len() != 2 || xs.1[1] != NX {
            return Err(Kind::Shape.err(format!("states must have shape (n, 12), got {:?}", xs.1)));
        }
        let n = xs.1[0];
        let ts = f64_rows(times, "times")?;
        if ts.1 != [n] {
            return Err(Kind::Shape.err(format!("times must have shape ({n},), got {:?}", ts.1)));
        }
        let (task, kind, refs) = match reference.filter(|r| !r.is_none()) {
            None => ("figure8".to_string(), "task", Vec::new()),
            Some(r) => match r.extract::<String>() {
                Ok(task) => (task, "task", Vec::new()),
                Err(_) => {
                    let (v, shape) = f64_rows(r, "reference")?;
                    let kind = match shape.as_slice() {
                        [m, hh, NX] if *m == n && *hh == horizon => "states",
                        [m, hh, 3] if *m == n && *hh == horizon => "positions",
                        s => {
                            return Err(Kind::Shape.err(format!(
                                "reference must be a task name, ({n}, {horizon}, 3) or \
                                 ({n}, {horizon}, 12), got {s:?}"
                            )))
                        }
                    };
                    (String::new(), kind, v)
                }
            },
        };
        let spec = serde_json::json!({
            "settings": settings,
            "params": params,
            "task": task,
            "reference": kind,
        })
        .to_string();
        let mut spec_bytes = spec.into_bytes();
        let json_len = spec_bytes.len();
        spec_bytes.resize(protocol::aligned(json_len), b' ');
        let mut h = RequestHeader::new(Op::Label);
        h.count = u32::try_from(n).map_err(|_| Kind::ServerLimit.err("too many items"))?;
        h.arg = json_len as u64;
        let body: [&[u8]; 4] = [
            &spec_bytes,
            bytemuck::cast_slice(&xs.0),
            bytemuck::cast_slice(&ts.0),
            bytemuck::cast_slice(&refs),
        ];
        let reply = py
            .detach(|| c.request(Target::Label, h, &body))
            .map_err(client_err)?;
        let (p, h) = (reply.payload(), reply.header());
        let u = protocol::section::<f64>(p, h, lsec::U, n * NA).map_err(protocol_err)?;
        let status = protocol::section::<u8>(p, h, lsec::STATUS, n).map_err(protocol_err)?;
        let fallback =
            protocol::checked_section::<bool>(p, h, lsec::FALLBACK, n).map_err(protocol_err)?;
        let cost = protocol::section::<f64>(p, h, lsec::COST, n).map_err(protocol_err)?;
        let iters = protocol::section::<u32>(p, h, lsec::ITERATIONS, n).map_err(protocol_err)?;
        let names: Vec<&str> = status
            .iter()
            .map(|&s| {
                quadnmpc_nmpc::SolveStatus::ALL
                    .get(s as usize)
                    .map_or("unknown", |x| x.name())
            })
            .collect();
        let iters: Vec<i64> = iters.iter().map(|&k| i64::from(k)).collect();
        PyTuple::new(
            py,
            [
                fresh_rows(py, u, NA)?.into_any(),
                names.into_pyobject(py)?.into_any(),
                fresh_vec(py, fallback)?,
                fresh_vec(py, cost)?,
                fresh_vec(py, &iters)?,
            ],
        )
    }
}

struct StreamInner {
    client: Client,
    sub: Option<Subscription>,
    owner: bool,
    n: usize,
    d: usize,
    steps: usize,
    copy: bool,
}

/// A rollout stream of a :func:`serve` process (the core of
/// ``quadnmpc.shm.RolloutStream``): the server flies ``num_envs`` envs closed loop with the
/// expert ``expert`` and publishes ``chunk_steps`` steps of every env at a time; :meth:`next`
/// reads them chunk by chunk.
///
/// Arguments:
///     config: an ``EnvConfig`` as a mapping (as for :class:`BatchEnv`; the autoreset mode is
///         forced to ``"same_step"``); validated here, then sent to the server.
///     num_envs: number of environments, >= 1 (and within the server's limits).
///     expert: ``"paper"``, ``"tuned"`` or ``"pid"``.
///     chunk_steps: steps per chunk, ``1 ..= 65536``.
///     noise: std of the Gaussian noise added to the expert's action (action units, clipped
///         to the action space; DART-style), finite and >= 0.
///     seed: env ``i`` is seeded with ``seed + i``; the noise generator with ``seed``.
///     max_chunks: the stream stops after this many chunks (``None``: when closed).
///     server: name of the server to connect to (``"default"``: a plain ``quadnmpc serve``).
///     timeout: seconds to wait for each response and chunk, in ``(0, 86400]``.
///     copy: return private arrays instead of shared-memory views.
///
/// Raises:
///     InvalidParameterError: an invalid or unknown setting, ``expert``, ``num_envs``,
///         ``chunk_steps``, ``noise`` or ``timeout``.
///     ServerError: no server of that name runs for this user, or it did not answer in time.
///     ServerLimitError: the server's limits of clients, sessions, envs or payload bytes (a
///         chunk) would be exceeded.
///
/// The arrays of a chunk are read-only views of shared memory (their ``.base`` is a
/// :class:`ShmReply`) unless ``copy=True``; a reader holds at most 4 chunks at once. Dropping
/// the object stops a stream it opened (the server frees the streams of a client that is
/// gone). Methods raise :class:`StateError` when another thread is inside a call on the same
/// object. Not picklable.
#[pyclass(name = "ShmStream", module = "quadnmpc._core", frozen)]
pub struct PyShmStream {
    inner: Mutex<StreamInner>,
}

impl PyShmStream {
    fn lock(&self) -> PyResult<MutexGuard<'_, StreamInner>> {
        match self.inner.try_lock() {
            Ok(g) => Ok(g),
            Err(TryLockError::WouldBlock) => Err(busy_err("ShmStream")),
            Err(TryLockError::Poisoned(p)) => Ok(p.into_inner()),
        }
    }
}

#[pymethods]
impl PyShmStream {
    #[new]
    #[pyo3(signature = (config = None, num_envs = 1, *, expert = "tuned", chunk_steps = 64, noise = 0.0, seed = 0, max_chunks = None, server = "default", timeout = 30.0, copy = false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        config: Option<&Bound<'_, PyAny>>,
        num_envs: usize,
        expert: &str,
        chunk_steps: usize,
        noise: f64,
        seed: u64,
        max_chunks: Option<u64>,
        server: &str,
        timeout: f64,
        copy: bool,
    ) -> PyResult<Self> {
        let cfg: EnvConfig = config_from(config)?;
        RustBatchEnv::new(cfg.clone(), 1).py()?;
        let code = expert_code(expert)?;
        let timeout = timeout_of(timeout)?;
        if num_envs == 0 || num_envs > u32::MAX as usize {
            return Err(
                Kind::InvalidParameter.err(format!("num_envs must be >= 1, got {num_envs}"))
            );
        }
        let spec = serde_json::json!({
            "config": cfg,
            "chunk_steps": chunk_steps,
            "noise": noise,
            "seed": seed,
            "max_chunks": max_chunks,
        })
        .to_string();
        let name = server.to_string();
        let inner = py
            .detach(|| -> Result<StreamInner, ClientError> {
                let client = Client::connect(&name, timeout)?;
                let mut h = RequestHeader::new(Op::StreamOpen);
                h.count = num_envs as u32;
                h.arg = code;
                let reply = client.request(Target::Step, h, &[spec.as_bytes()])?;
                let info: serde_json::Value = serde_json::from_slice(reply.body())
                    .map_err(|e| ClientError::Protocol(e.to_string()))?;
                drop(reply);
                let id = info["stream"].as_u64().unwrap_or(0);
                let sub = client.subscribe(id)?;
                let mut start = RequestHeader::new(Op::StreamStart);
                start.arg = id;
                client.request(Target::Step, start, &[])?;
                Ok(StreamInner {
                    n: info["num_envs"].as_u64().unwrap_or(0) as usize,
                    d: info["obs_dim"].as_u64().unwrap_or(0) as usize,
                    steps: info["chunk_steps"].as_u64().unwrap_or(0) as usize,
                    client,
                    sub: Some(sub),
                    owner: true,
                    copy,
                })
            })
            .map_err(client_err)?;
        Ok(Self {
            inner: Mutex::new(inner),
        })
    }

    /// Subscribe to the stream of id ``stream`` that another client opened (its chunks from
    /// now on); :meth:`close` then only unsubscribes.
    ///
    /// Raises:
    ///     InvalidParameterError: ``timeout`` out of range.
    ///     ServerError: no server of that name, or no stream of that id on it.
    ///     ServerLimitError: the stream has its maximum of subscribers (8), or the server its
    ///         maximum of clients.
    #[staticmethod]
    #[pyo3(signature = (stream, *, server = "default", timeout = 30.0, copy = false))]
    fn attach(
        py: Python<'_>,
        stream: u64,
        server: &str,
        timeout: f64,
        copy: bool,
    ) -> PyResult<Self> {
        let timeout = timeout_of(timeout)?;
        let name = server.to_string();
        let (client, sub) = py
            .detach(|| -> Result<(Client, Subscription), ClientError> {
                let client = Client::connect(&name, timeout)?;
                let sub = client.subscribe(stream)?;
                Ok((client, sub))
            })
            .map_err(client_err)?;
        Ok(Self {
            inner: Mutex::new(StreamInner {
                client,
                sub: Some(sub),
                owner: false,
                n: 0,
                d: 0,
                steps: 0,
                copy,
            }),
        })
    }

    /// The stream's id on the server (what :meth:`attach` takes).
    ///
    /// Raises:
    ///     StateError: after :meth:`close`.
    #[getter]
    fn stream(&self) -> PyResult<u64> {
        let g = self.lock()?;
        g.sub
            .as_ref()
            .map(Subscription::id)
            .ok_or_else(|| Kind::State.err("the stream is closed"))
    }

    /// True once the last chunk (of ``max_chunks``) was read, or after :meth:`close`.
    #[getter]
    fn finished(&self) -> PyResult<bool> {
        let g = self.lock()?;
        Ok(g.sub.as_ref().is_none_or(Subscription::finished))
    }

    /// The next chunk (waiting at most the timeout), or ``None`` after the last one.
    ///
    /// Returns:
    ///     a dict of ``[T, n, ...]`` arrays (``T = chunk_steps``): ``obs`` (float32, before
    ///     the action), ``next_obs`` (float32, after it; the terminal observation where an
    ///     episode ended), ``action`` (float32, applied), ``expert_action`` (float32),
    ///     ``reward`` (float64), ``terminated``, ``truncated`` (bool), ``state`` (float64
    ///     ``[T, n, 12]``) and ``time`` (float64 [s]; true state and episode time before the
    ///     action), ``episode`` (uint32, per-env episode index), and ``chunk``: the chunk's
    ///     index from 0 (a gap means a chunk this reader missed).
    ///
    /// Raises:
    ///     StateError: after :meth:`close`.
    ///     ServerLimitError: 4 chunks of this reader are still alive.
    ///     ServerError: no chunk within the timeout, or the server is gone.
    fn next<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let mut g = self.lock()?;
        let inner = &mut *g;
        let Some(sub) = inner.sub.as_mut() else {
            return Err(Kind::State.err("the stream is closed"));
        };
        let client = &inner.client;
        let Some(c) = retry_after_gc(py, || py.detach(|| client.next_chunk(&mut *sub)))? else {
            return Ok(None);
        };
        let r = Bound::new(py, PyReply::chunk(c))?;
        let h = r.get().header;
        let (n, d, t) = (h.count as usize, h.obs_dim as usize, h.steps as usize);
        if inner.owner && (n != inner.n || d != inner.d || t != inner.steps) {
            return Err(Kind::Server.err("a chunk of another shape than the stream's"));
        }
        let p = r.get().payload();
        let rows = n * t;
        let bad = protocol_err;
        let out = PyDict::new(py);
        let copy = inner.copy;
        let put = |key: &str, a: Bound<'py, PyAny>| out.set_item(key, a);
        let shaped = |a: Bound<'py, PyAny>, shape: Vec<usize>| a.call_method1("reshape", (shape,));
        let f32s = |k: usize, w: usize| protocol::section::<f32>(p, &h, k, rows * w).map_err(bad);
        let f64s = |k: usize, w: usize| protocol::section::<f64>(p, &h, k, rows * w).map_err(bad);
        let bools = |k: usize| protocol::checked_section::<bool>(p, &h, k, rows).map_err(bad);
        put(
            "obs",
            shaped(
                array(py, &r, f32s(chunk::OBS, d)?, Some(d), copy)?,
                vec![t, n, d],
            )?,
        )?;
        put(
            "next_obs",
            shaped(
                array(py, &r, f32s(chunk::NEXT_OBS, d)?, Some(d), copy)?,
                vec![t, n, d],
            )?,
        )?;
        put(
            "action",
            shaped(
                array(py, &r, f32s(chunk::ACTION, NA)?, Some(NA), copy)?,
                vec![t, n, NA],
            )?,
        )?;
        put(
            "expert_action",
            shaped(
                array(py, &r, f32s(chunk::EXPERT, NA)?, Some(NA), copy)?,
                vec![t, n, NA],
            )?,
        )?;
        put(
            "reward",
            shaped(
                array(py, &r, f64s(chunk::REWARD, 1)?, None, copy)?,
                vec![t, n],
            )?,
        )?;
        put(
            "terminated",
            shaped(
                array(py, &r, bools(chunk::TERMINATED)?, None, copy)?,
                vec![t, n],
            )?,
        )?;
        put(
            "truncated",
            shaped(
                array(py, &r, bools(chunk::TRUNCATED)?, None, copy)?,
                vec![t, n],
            )?,
        )?;
        put(
            "state",
            shaped(
                array(py, &r, f64s(chunk::STATE, NX)?, Some(NX), copy)?,
                vec![t, n, NX],
            )?,
        )?;
        put(
            "time",
            shaped(
                array(py, &r, f64s(chunk::TIME, 1)?, None, copy)?,
                vec![t, n],
            )?,
        )?;
        let ep = protocol::section::<u32>(p, &h, chunk::EPISODE, rows).map_err(bad)?;
        put(
            "episode",
            shaped(array(py, &r, ep, None, copy)?, vec![t, n])?,
        )?;
        out.set_item("chunk", h.seq)?;
        Ok(Some(out))
    }

    /// Stop the stream (if this client opened it) and unsubscribe; idempotent.
    fn close(&self, py: Python<'_>) -> PyResult<()> {
        let mut g = self.lock()?;
        let Some(sub) = g.sub.take() else {
            return Ok(());
        };
        if g.owner {
            let mut h = RequestHeader::new(Op::StreamClose);
            h.arg = sub.id();
            let client = &g.client;
            let _ = py.detach(|| client.request(Target::Step, h, &[]));
        }
        Ok(())
    }
}

/// Values of a float array (any layout, float32/float64, lists) and its shape.
fn f64_rows(obj: &Bound<'_, PyAny>, name: &'static str) -> PyResult<(Vec<f64>, Vec<usize>)> {
    let a = crate::convert::ArrayIn::new(obj, name)?;
    let shape = a.shape().to_vec();
    let v = a.finite_values()?.into_owned();
    Ok((v, shape))
}

/// Run a shared-memory server of envs and NMPC labels (what ``quadnmpc serve`` runs) until
/// the process gets SIGINT or SIGTERM, with the GIL released; then return after a clean
/// shutdown that removes its shared memory.
///
/// Arguments:
///     name: server name, 1-64 of letters, digits, ``-``, ``_``, ``.`` (unique per user).
///     threads: label threads (0: every core).
///     max_clients: client processes at once (default 16), >= 1.
///     max_envs_per_session: envs of one :class:`ShmBatchEnv` (default 65536).
///     max_total_envs: envs of all sessions together (default 262144).
///     max_payload_bytes: largest request or response payload (default 256 MiB).
///     spin_us: how long a service polls after a request before it blocks, in µs (default
///         400, at most 100000).
///     ready: called (with the GIL, its result and exceptions ignored) once the server serves.
///
/// Raises:
///     InvalidParameterError: a bad name or setting.
///     ServerError: a server of that name is already running for this user, or iceoryx2
///         failed.
#[pyfunction]
#[pyo3(signature = (name = "default", threads = 0, *, max_clients = None, max_envs_per_session = None, max_total_envs = None, max_payload_bytes = None, spin_us = None, ready = None))]
#[allow(clippy::too_many_arguments)]
pub fn serve(
    py: Python<'_>,
    name: &str,
    threads: usize,
    max_clients: Option<usize>,
    max_envs_per_session: Option<usize>,
    max_total_envs: Option<usize>,
    max_payload_bytes: Option<usize>,
    spin_us: Option<u64>,
    ready: Option<Py<PyAny>>,
) -> PyResult<()> {
    let d = Limits::default();
    let base = ServerConfig::default();
    let spin = spin_us.map_or(base.spin, Duration::from_micros);
    if spin > Duration::from_millis(100) {
        return Err(Kind::InvalidParameter.err("spin_us must be at most 100000"));
    }
    let cfg = ServerConfig {
        name: name.to_string(),
        threads,
        limits: Limits {
            max_clients: max_clients.unwrap_or(d.max_clients),
            max_envs_per_session: max_envs_per_session.unwrap_or(d.max_envs_per_session),
            max_total_envs: max_total_envs.unwrap_or(d.max_total_envs),
            max_payload_bytes: max_payload_bytes.unwrap_or(d.max_payload_bytes),
            ..d
        },
        spin,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let result = py.detach(|| {
        quadnmpc_server::serve(&cfg, stop.clone(), || {
            if let Some(cb) = &ready {
                Python::attach(|py| {
                    let _ = cb.call0(py);
                });
            }
        })
    });
    stop.store(true, Ordering::Relaxed);
    result.map_err(|e| match e {
        quadnmpc_server::server::ServeError::Invalid(m) => Kind::InvalidParameter.err(m),
        other => Kind::Server.err(other.to_string()),
    })
}

/// Send ``payload`` to the server ``server`` exactly as given (no request header is filled
/// in) and wait for its response: for tests of malformed requests.
///
/// Arguments:
///     label: send to the label service (:class:`ShmExpert`'s) instead of the step service.
///     timeout: seconds to wait for the response, in ``(0, 86400]``.
///
/// Returns:
///     ``(status, body)``: ``0`` and the response body, or the protocol's status code of a
///     refused request (``1`` bad request, ``2`` unknown session, ``3`` invalid parameter,
///     ...) and the server's message.
///
/// Raises:
///     InvalidParameterError: ``timeout`` out of range.
///     ServerError: no server of that name, no answer within the timeout, or a response
///         that is not valid.
#[pyfunction]
#[pyo3(signature = (server, payload, label = false, timeout = 5.0))]
pub fn _shm_request(
    py: Python<'_>,
    server: &str,
    payload: &[u8],
    label: bool,
    timeout: f64,
) -> PyResult<(u16, Vec<u8>)> {
    let timeout = timeout_of(timeout)?;
    let target = if label { Target::Label } else { Target::Step };
    let name = server.to_string();
    let result = py.detach(|| -> Result<Reply, ClientError> {
        let c = Client::connect(&name, timeout)?;
        let sent = c.send_raw(target, payload)?;
        c.wait(sent)
    });
    match result {
        Ok(r) => Ok((0, r.body().to_vec())),
        Err(ClientError::Refused { status, message }) => Ok((status as u16, message.into_bytes())),
        Err(e) => Err(client_err(e)),
    }
}

/// Remove the shared memory and service files that killed iceoryx2 processes (servers and
/// clients) of this user left behind (``quadnmpc serve --cleanup``).
///
/// Returns:
///     ``(cleaned, failed)`` node counts.
#[pyfunction]
pub fn cleanup(py: Python<'_>) -> (u64, u64) {
    py.detach(quadnmpc_server::cleanup)
}

/// Add the classes and functions to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyReply>()?;
    m.add_class::<PyShmBatchEnv>()?;
    m.add_class::<PyShmExpert>()?;
    m.add_class::<PyShmStream>()?;
    m.add_function(wrap_pyfunction!(serve, m)?)?;
    m.add_function(wrap_pyfunction!(cleanup, m)?)?;
    m.add_function(wrap_pyfunction!(_shm_request, m)?)?;
    m.add("SHM_MAX_LIVE", MAX_LIVE)?;
    m.add("SHM_PROTOCOL_VERSION", protocol::PROTOCOL_VERSION)?;
    Ok(())
}
