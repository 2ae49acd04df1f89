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
//! Every request is a typed one of `quadnmpc_server::remote` (a `Session`, `label`,
//! `open_stream`): this crate builds no header or body itself, it only turns replies into
//! arrays. The classes live in [`batch`], [`expert`] and [`stream`]; this module holds the
//! reply object, the views and the server functions.
//!
//! This is the one module of the crate with `unsafe` code: building the views.
#![allow(unsafe_code)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use numpy::ndarray::{ArrayView, IxDyn};
use numpy::{PyArray, PyArrayMethods};
use pyo3::prelude::*;
use quadnmpc_env::StepView;
use quadnmpc_server::client::{Chunk, Target};
use quadnmpc_server::protocol::{self, ExpertId};
use quadnmpc_server::server::{ServerConfig, MAX_ACTIVE_REQUESTS};
use quadnmpc_server::{Client, ClientError, Limits, Reply};

use crate::convert::{fresh_rows, fresh_vec};
use crate::errors::{client_err, Kind};

mod batch;
mod expert;
mod stream;

pub use batch::PyShmBatchEnv;
pub use expert::PyShmExpert;
pub use stream::PyShmStream;

/// Responses one client can hold at once (views, the latest step, one in flight).
pub const MAX_LIVE: usize = MAX_ACTIVE_REQUESTS;

pub(crate) fn protocol_err(e: protocol::DecodeError) -> PyErr {
    Kind::Server.err(format!("invalid response from the server: {e}"))
}

pub(crate) fn timeout_of(seconds: f64) -> PyResult<Duration> {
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
    pub(crate) header: protocol::ResponseHeader,
}

/// What a [`PyReply`] keeps alive: a response or a rollout chunk (never read: holding it keeps
/// the sample borrowed, dropping it returns the sample).
#[allow(dead_code)]
enum Held {
    Reply(Reply),
    Chunk(Chunk),
}

impl PyReply {
    pub(crate) fn new(reply: Reply) -> Self {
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

    pub(crate) fn chunk(chunk: Chunk) -> Self {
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
    pub(crate) fn payload(&self) -> &[u8] {
        // SAFETY: `ptr..ptr+len` is the payload of the sample owned by `self._held`, which is
        // neither moved nor written while it is alive (responses are read-only for clients), and
        // `self` outlives the returned borrow.
        unsafe { std::slice::from_raw_parts(self.ptr as *const u8, self.len) }
    }

    pub(crate) fn rows(&self, block: usize) -> PyResult<StepView<'_>> {
        protocol::step_view(self.payload(), &self.header, block).map_err(protocol_err)
    }

    pub(crate) fn has_block(&self, block: usize) -> bool {
        self.header.has_rows(block)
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
pub(crate) fn retry_after_gc<T>(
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
pub(crate) fn array<'py, T: numpy::Element + Copy>(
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

/// The expert called `kind`.
pub(crate) fn expert_id(kind: &str) -> PyResult<ExpertId> {
    ExpertId::parse(kind).ok_or_else(|| {
        Kind::InvalidParameter.err(format!(
            "unknown expert `{kind}`; expected \"paper\", \"tuned\" or \"pid\""
        ))
    })
}

/// Values of a float array (any layout, float32/float64, lists) and its shape.
pub(crate) fn f64_rows(
    obj: &Bound<'_, PyAny>,
    name: &'static str,
) -> PyResult<(Vec<f64>, Vec<usize>)> {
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
