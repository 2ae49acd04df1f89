//! The Python exception hierarchy of `quadnmpc._core` and the mapping from Rust errors onto it.
//!
//! ```text
//! QuadnmpcError(Exception)
//! ├── InvalidParameterError(QuadnmpcError, ValueError)   PlantError::InvalidParameter
//! ├── ShapeError(QuadnmpcError, ValueError)              PlantError::Shape
//! ├── NonFiniteError(QuadnmpcError, ValueError)          PlantError::NonFinite
//! ├── InvalidReferenceError(QuadnmpcError, ValueError)   PlantError::InvalidReference
//! └── ControllerError(QuadnmpcError, RuntimeError)       PlantError::Controller
//! ```
//!
//! The classes are created once per interpreter with `type(name, bases, ns)`, because
//! `create_exception!` allows a single base only and each class here also derives from the
//! matching builtin so that `except ValueError` keeps working.

use pyo3::exceptions::{PyException, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};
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
}

impl Kind {
    /// Every class, base first.
    pub const ALL: [Kind; 6] = [
        Kind::Base,
        Kind::InvalidParameter,
        Kind::Shape,
        Kind::NonFinite,
        Kind::InvalidReference,
        Kind::Controller,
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
        }
    }

    fn cell(self) -> &'static PyOnceLock<Py<PyType>> {
        static CELLS: [PyOnceLock<Py<PyType>>; 6] = [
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
                    Kind::Controller => py.get_type::<PyRuntimeError>(),
                    _ => py.get_type::<PyValueError>(),
                };
                let bases = if self == Kind::Base {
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

/// Convert a plant error into its typed Python exception.
pub fn plant_err(e: PlantError) -> PyErr {
    let kind = match &e {
        PlantError::InvalidParameter { .. } => Kind::InvalidParameter,
        PlantError::Shape { .. } => Kind::Shape,
        PlantError::NonFinite { .. } => Kind::NonFinite,
        PlantError::InvalidReference(_) => Kind::InvalidReference,
        PlantError::Controller(_) => Kind::Controller,
    };
    kind.err(e.to_string())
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

/// Add every exception class to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    for kind in Kind::ALL {
        m.add(kind.name(), kind.class(m.py())?)?;
    }
    Ok(())
}
