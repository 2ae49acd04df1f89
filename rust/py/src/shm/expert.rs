//! `ShmExpert`: NMPC labels solved by a server's label service.

use std::sync::Mutex;

use pyo3::prelude::*;
use pyo3::types::PyTuple;
use quadnmpc_env::NA;
use quadnmpc_plant::NX;
use quadnmpc_server::protocol::{self, LabelSpec, ReferenceKind};
use quadnmpc_server::{remote, Client};

use super::{f64_rows, protocol_err, timeout_of};
use crate::convert::{fresh_rows, fresh_vec, shape_err};
use crate::errors::{busy_err, client_err, Kind};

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
        let v = py.detach(|| remote::ping(&c)).map_err(client_err)?;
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
            None => (Some("figure8".to_string()), ReferenceKind::Task, Vec::new()),
            Some(r) => match r.extract::<String>() {
                Ok(task) => (Some(task), ReferenceKind::Task, Vec::new()),
                Err(_) => {
                    let (v, shape) = f64_rows(r, "reference")?;
                    let kind = match shape.as_slice() {
                        [m, hh, NX] if *m == n && *hh == horizon => ReferenceKind::States,
                        [m, hh, 3] if *m == n && *hh == horizon => ReferenceKind::Positions,
                        s => {
                            return Err(shape_err(
                                "reference",
                                &format!(
                                    "a task name, ({n}, {horizon}, 3) or ({n}, {horizon}, 12)"
                                ),
                                s,
                            ))
                        }
                    };
                    (None, kind, v)
                }
            },
        };
        if u32::try_from(n).is_err() {
            return Err(Kind::ServerLimit.err("too many items"));
        }
        let spec = LabelSpec {
            settings,
            params: Some(params),
            task,
            reference: kind,
        };
        let reply = py
            .detach(|| remote::label(&c, &spec, &xs.0, &ts.0, &refs))
            .map_err(client_err)?;
        let v = protocol::label_view(reply.payload(), reply.header(), n).map_err(protocol_err)?;
        let (u, fallback, cost) = (v.u, v.fallback, v.cost);
        let names: Vec<&str> = v
            .status
            .iter()
            .map(|&s| {
                quadnmpc_nmpc::SolveStatus::ALL
                    .get(s as usize)
                    .map_or("unknown", |x| x.name())
            })
            .collect();
        let iters: Vec<i64> = v.iterations.iter().map(|&k| i64::from(k)).collect();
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
