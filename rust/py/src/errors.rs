//! The Python exception hierarchy of `quadnmpc._core` and the mapping from Rust errors onto it.
//!
//! ```text
//! QuadnmpcError(Exception)
//! ├── InvalidParameterError(QuadnmpcError, ValueError)   PlantError::InvalidParameter
//! ├── ShapeError(QuadnmpcError, ValueError)              PlantError::Shape
//! ├── NonFiniteError(QuadnmpcError, ValueError)          PlantError::NonFinite
//! ├── InvalidReferenceError(QuadnmpcError, ValueError)   PlantError::InvalidReference
//! ├── ControllerError(QuadnmpcError, RuntimeError)       PlantError::Controller, EnvError::Expert
//! ├── StateError(QuadnmpcError, RuntimeError)            EnvError::State, closed objects,
//! │                                                      an object used by two threads at once
//! ├── IndexOutOfRangeError(QuadnmpcError, IndexError)    EnvError::Index
//! ├── OutOfMemoryError(QuadnmpcError, MemoryError)       EnvError::OutOfMemory
//! └── ServerError(QuadnmpcError, ConnectionError)        quadnmpc_server::ClientError: no
//!     └── ServerLimitError(ServerError)                  server, timeout, server gone, a
//!                                                        malformed exchange; a server limit
//! ```
//!
//! This file is the one place where Rust errors become Python classes: [`plant_err`],
//! [`env_err`] and [`nmpc_err`].
//!
//! The classes are created once per interpreter with `type(name, bases, ns)`, because
//! `create_exception!` allows a single base only and each class here also derives from the
//! matching builtin so that `except ValueError` keeps working.

use pyo3::exceptions::{
    PyConnectionError, PyException, PyIndexError, PyMemoryError, PyRuntimeError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};
use quadnmpc_env::EnvError;
use quadnmpc_nmpc::NmpcError;
use quadnmpc_plant::PlantError;

/// One exception class of the hierarchy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Base class of every quadnmpc error.
    Base,
    /// A parameter out of its domain.
    InvalidParameter,
    /// An array of the wrong shape, dtype or layout.
    Shape,
    /// NaN or infinity in an input.
    NonFinite,
    /// A reference trajectory that cannot be built or a task name that does not exist.
    InvalidReference,
    /// A controller failed.
    Controller,
    /// A call out of order: before `reset`, after `close`, or while another thread uses the
    /// same object.
    State,
    /// An index out of range.
    Index,
    /// An allocation the machine cannot satisfy.
    Memory,
    /// The shared-memory server is not there, did not answer or answered nonsense.
    Server,
    /// A limit of the shared-memory server would be exceeded.
    ServerLimit,
}

impl Kind {
    /// Every class, base first.
    pub const ALL: [Kind; 11] = [
        Kind::Base,
        Kind::InvalidParameter,
        Kind::Shape,
        Kind::NonFinite,
        Kind::InvalidReference,
        Kind::Controller,
        Kind::State,
        Kind::Index,
        Kind::Memory,
        Kind::Server,
        Kind::ServerLimit,
    ];

    /// Python class name.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Base => "QuadnmpcError",
            Kind::InvalidParameter => "InvalidParameterError",
            Kind::Shape => "ShapeError",
            Kind::NonFinite => "NonFiniteError",
            Kind::InvalidReference => "InvalidReferenceError",
            Kind::Controller => "ControllerError",
            Kind::State => "StateError",
            Kind::Index => "IndexOutOfRangeError",
            Kind::Memory => "OutOfMemoryError",
            Kind::Server => "ServerError",
            Kind::ServerLimit => "ServerLimitError",
        }
    }

    fn doc(self) -> &'static str {
        match self {
            Kind::Base => "Base class of every error raised by quadnmpc.",
            Kind::InvalidParameter => {
                "A parameter is out of its domain (e.g. negative mass, unknown keyword, bad dt)."
            }
            Kind::Shape => "An array has the wrong shape, dtype or memory layout.",
            Kind::NonFinite => "An input contains NaN or infinity.",
            Kind::InvalidReference => {
                "A reference trajectory cannot be built, or a task name is unknown."
            }
            Kind::Controller => "A controller failed to produce an input.",
            Kind::State => {
                "A call out of order: before reset(), after close(), or while another thread uses the\n\
                 same object (quadnmpc objects are not shared between threads)."
            }
            Kind::Index => "An index (e.g. a sub-environment's) is out of range.",
            Kind::Memory => "An allocation the machine cannot satisfy (e.g. a huge batch).",
            Kind::Server => {
                "The shared-memory server is not running, did not answer within the timeout, died, or\n\
                 refused a malformed request."
            }
            Kind::ServerLimit => {
                "A limit of the shared-memory server (clients, sessions, envs, payload size, live\n\
                 responses) would be exceeded."
            }
        }
    }

    fn cell(self) -> &'static PyOnceLock<Py<PyType>> {
        static CELLS: [PyOnceLock<Py<PyType>>; 11] = [
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
        ];
        &CELLS[self as usize]
    }

    /// The class object, created on first use.
    pub fn class(self, py: Python<'_>) -> PyResult<Bound<'_, PyType>> {
        let ty = self
            .cell()
            .get_or_try_init(py, || -> PyResult<Py<PyType>> {
                let builtin = match self {
                    Kind::Base => py.get_type::<PyException>(),
                    Kind::Controller | Kind::State => py.get_type::<PyRuntimeError>(),
                    Kind::Index => py.get_type::<PyIndexError>(),
                    Kind::Memory => py.get_type::<PyMemoryError>(),
                    Kind::Server => py.get_type::<PyConnectionError>(),
                    Kind::ServerLimit => Kind::Server.class(py)?,
                    _ => py.get_type::<PyValueError>(),
                };
                let bases = if self == Kind::Base || self == Kind::ServerLimit {
                    PyTuple::new(py, [builtin])?
                } else {
                    PyTuple::new(py, [Kind::Base.class(py)?, builtin])?
                };
                let ns = PyDict::new(py);
                ns.set_item("__module__", "quadnmpc._core")?;
                ns.set_item("__doc__", self.doc())?;
                let class = py
                    .get_type::<PyType>()
                    .call1((self.name(), bases, ns))?
                    .cast_into::<PyType>()?;
                Ok(class.unbind())
            })?;
        Ok(ty.bind(py).clone())
    }

    /// A `PyErr` of this class with `message`.
    pub fn err(self, message: impl Into<String>) -> PyErr {
        let message = message.into();
        Python::attach(|py| match self.class(py) {
            Ok(class) => PyErr::from_type(class, message),
            Err(e) => e,
        })
    }
}

/// The Python class of a status: the one mapping from statuses to classes, for the errors
/// raised in process ([`plant_err`], [`env_err`], [`nmpc_err`]) as for those a shared-memory
/// server answers with ([`client_err`]), so both raise the same class by construction.
pub fn status_kind(status: quadnmpc_server::protocol::Status) -> Kind {
    use quadnmpc_server::protocol::Status;
    match status {
        Status::InvalidParameter => Kind::InvalidParameter,
        Status::Shape => Kind::Shape,
        Status::NonFinite => Kind::NonFinite,
        Status::State => Kind::State,
        Status::IndexOutOfRange => Kind::Index,
        Status::OutOfMemory => Kind::Memory,
        Status::InvalidReference => Kind::InvalidReference,
        Status::Controller => Kind::Controller,
        Status::Limit => Kind::ServerLimit,
        Status::Ok | Status::BadRequest | Status::UnknownSession | Status::Internal => Kind::Server,
    }
}

/// Convert a plant error into its typed Python exception.
pub fn plant_err(e: PlantError) -> PyErr {
    status_kind(quadnmpc_server::protocol::Status::of_plant(&e)).err(e.to_string())
}

/// Convert an env error into its typed Python exception.
pub fn env_err(e: EnvError) -> PyErr {
    status_kind(quadnmpc_server::protocol::Status::of_env(&e)).err(e.to_string())
}

/// Convert an NMPC error into its typed Python exception.
pub fn nmpc_err(e: NmpcError) -> PyErr {
    status_kind(quadnmpc_server::protocol::Status::of_nmpc(&e)).err(e.to_string())
}

/// Convert a shared-memory client error into its typed Python exception: a request the server
/// refused gets the class of its reason (a bad action is a `ShapeError` or `NonFiniteError`, as
/// in process); the transport's failures are `ServerError`.
pub fn client_err(e: quadnmpc_server::ClientError) -> PyErr {
    use quadnmpc_server::ClientError as E;
    let kind = match &e {
        E::Refused { status, .. } => status_kind(*status),
        E::TooManyLive(_) => Kind::ServerLimit,
        E::InvalidName(_) => Kind::InvalidParameter,
        _ => Kind::Server,
    };
    kind.err(e.to_string())
}

/// The error of a call made while another thread uses the same object.
pub fn busy_err(class: &str) -> PyErr {
    Kind::State.err(format!(
        "this {class} is in use by another thread: quadnmpc objects are not shared between \
         threads (give each thread its own, e.g. one env or Nmpc per worker)"
    ))
}

/// `Result<T, PlantError>` → `PyResult<T>`.
pub trait IntoPyResult<T> {
    /// Map the error with [`plant_err`].
    fn py(self) -> PyResult<T>;
}

impl<T> IntoPyResult<T> for Result<T, PlantError> {
    fn py(self) -> PyResult<T> {
        self.map_err(plant_err)
    }
}

impl<T> IntoPyResult<T> for Result<T, EnvError> {
    fn py(self) -> PyResult<T> {
        self.map_err(env_err)
    }
}

/// Add every exception class to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    for kind in Kind::ALL {
        m.add(kind.name(), kind.class(m.py())?)?;
    }
    Ok(())
}
