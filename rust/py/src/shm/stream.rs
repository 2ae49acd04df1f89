//! `ShmStream`: a rollout stream of a server, read chunk by chunk.

use std::sync::{Mutex, MutexGuard, TryLockError};

use pyo3::prelude::*;
use pyo3::types::PyDict;
use quadnmpc_env::{BatchEnv as RustBatchEnv, EnvConfig, NA};
use quadnmpc_plant::NX;
use quadnmpc_server::client::Subscription;
use quadnmpc_server::protocol::StreamSpec;
use quadnmpc_server::rollout::chunk_view;
use quadnmpc_server::{remote, Client, ClientError};

use super::{array, expert_id, protocol_err, retry_after_gc, timeout_of, PyReply};
use crate::env::config_from;
use crate::errors::{busy_err, client_err, IntoPyResult, Kind};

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
        RustBatchEnv::new(cfg.clone(), cfg.swarm.vehicles).py()?;
        let expert = expert_id(expert)?;
        let timeout = timeout_of(timeout)?;
        if num_envs == 0 || num_envs > u32::MAX as usize {
            return Err(
                Kind::InvalidParameter.err(format!("num_envs must be >= 1, got {num_envs}"))
            );
        }
        let spec = StreamSpec {
            config: cfg,
            chunk_steps,
            noise,
            seed,
            max_chunks,
        };
        let name = server.to_string();
        let inner = py
            .detach(|| -> Result<StreamInner, ClientError> {
                let client = Client::connect(&name, timeout)?;
                let (info, sub) = remote::open_stream(&client, &spec, num_envs, expert)?;
                Ok(StreamInner {
                    n: info.num_envs,
                    d: info.obs_dim,
                    steps: info.chunk_steps,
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
        let v = chunk_view(r.get().payload(), &h).map_err(protocol_err)?;
        let out = PyDict::new(py);
        let copy = inner.copy;
        let put = |key: &str, a: Bound<'py, PyAny>, shape: &[usize]| {
            out.set_item(key, a.call_method1("reshape", (shape.to_vec(),))?)
        };
        let wide = [t, n, d];
        let four = [t, n, NA];
        let flat = [t, n];
        put("obs", array(py, &r, v.obs, Some(d), copy)?, &wide)?;
        put("next_obs", array(py, &r, v.next_obs, Some(d), copy)?, &wide)?;
        put("action", array(py, &r, v.action, Some(NA), copy)?, &four)?;
        put(
            "expert_action",
            array(py, &r, v.expert_action, Some(NA), copy)?,
            &four,
        )?;
        put("reward", array(py, &r, v.reward, None, copy)?, &flat)?;
        put(
            "terminated",
            array(py, &r, v.terminated, None, copy)?,
            &flat,
        )?;
        put("truncated", array(py, &r, v.truncated, None, copy)?, &flat)?;
        put(
            "state",
            array(py, &r, v.state, Some(NX), copy)?,
            &[t, n, NX],
        )?;
        put("time", array(py, &r, v.time, None, copy)?, &flat)?;
        put("episode", array(py, &r, v.episode, None, copy)?, &flat)?;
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
            let client = &g.client;
            let _ = py.detach(|| remote::close_stream(client, sub.id()));
        }
        Ok(())
    }
}
