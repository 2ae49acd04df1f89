//! Conversions between Python objects (NumPy arrays, sequences, floats) and plain Rust buffers.
//!
//! Every reader checks shape and finiteness and reports failures as the typed exceptions of
//! [`crate::errors`]; nothing here can panic on user input.

use std::borrow::Cow;

use numpy::ndarray::{Array1, Array2};
use numpy::{
    AllowTypeChange, IntoPyArray, PyArray1, PyArray2, PyArrayLikeDyn, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use quadnmpc_plant::error::ensure_finite;

use crate::errors::{IntoPyResult, Kind};

/// A float64 view of any array-like: NumPy arrays of float64 are borrowed without a copy, anything
/// else goes through `numpy.asarray(obj, dtype=float64)`.
pub struct ArrayIn<'py> {
    arr: PyArrayLikeDyn<'py, f64, AllowTypeChange>,
    name: &'static str,
}

impl<'py> ArrayIn<'py> {
    /// Read `obj` as a float64 array; `name` is used in error messages.
    pub fn new(obj: &Bound<'py, PyAny>, name: &'static str) -> PyResult<Self> {
        let arr = obj
            .extract::<PyArrayLikeDyn<'py, f64, AllowTypeChange>>()
            .map_err(|e| {
                Kind::Shape.err(format!(
                    "`{name}` must be an array-like of floats ({})",
                    e.value(obj.py())
                ))
            })?;
        Ok(Self { arr, name })
    }

    /// The array's shape.
    pub fn shape(&self) -> &[usize] {
        self.arr.shape()
    }

    /// The values in row-major order, borrowed when the array is C-contiguous.
    pub fn values(&self) -> Cow<'_, [f64]> {
        // `as_slice` also accepts Fortran-ordered arrays (memory order); only C order is row-major.
        if self.arr.is_c_contiguous() {
            if let Ok(s) = self.arr.as_slice() {
                return Cow::Borrowed(s);
            }
        }
        Cow::Owned(self.arr.as_array().iter().copied().collect())
    }

    /// The values, checked to be finite.
    pub fn finite_values(&self) -> PyResult<Cow<'_, [f64]>> {
        let v = self.values();
        ensure_finite(self.name, &v).py()?;
        Ok(v)
    }

    /// Fail unless the shape is exactly `expected`.
    pub fn expect_shape(&self, expected: &[usize]) -> PyResult<()> {
        if self.shape() == expected {
            Ok(())
        } else {
            Err(shape_err(self.name, &fmt_shape(expected), self.shape()))
        }
    }
}

/// A `ShapeError` for argument `name`.
pub fn shape_err(name: &str, expected: &str, got: &[usize]) -> PyErr {
    Kind::Shape.err(format!(
        "shape mismatch for `{name}`: expected {expected}, got {}",
        fmt_shape(got)
    ))
}

/// `(12,)`-style rendering of a shape.
pub fn fmt_shape(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Read a finite vector of exactly `N` entries.
pub fn vector<const N: usize>(obj: &Bound<'_, PyAny>, name: &'static str) -> PyResult<[f64; N]> {
    let a = ArrayIn::new(obj, name)?;
    a.expect_shape(&[N])?;
    let v = a.finite_values()?;
    let mut out = [0.0; N];
    out.copy_from_slice(&v);
    Ok(out)
}

/// Read a finite scalar.
pub fn finite_scalar(value: f64, name: &'static str) -> PyResult<f64> {
    ensure_finite(name, &[value]).py()?;
    Ok(value)
}

/// A fresh 1-D array.
pub fn array1<'py>(py: Python<'py>, v: Vec<f64>) -> Bound<'py, PyArray1<f64>> {
    Array1::from_vec(v).into_pyarray(py)
}

/// A fresh `[rows, cols]` array from row-major values (`v.len() == rows * cols`).
pub fn array2<'py>(
    py: Python<'py>,
    rows: usize,
    cols: usize,
    v: Vec<f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let a = Array2::from_shape_vec((rows, cols), v)
        .map_err(|e| Kind::Shape.err(format!("internal shape error: {e}")))?;
    Ok(a.into_pyarray(py))
}

/// A fresh array of the given shape (1-D or 2-D) from row-major values.
pub fn array_nd<'py>(py: Python<'py>, shape: &[usize], v: Vec<f64>) -> PyResult<Bound<'py, PyAny>> {
    match shape {
        [_] => Ok(array1(py, v).into_any()),
        [r, c] => Ok(array2(py, *r, *c, v)?.into_any()),
        _ => Err(Kind::Shape.err(format!("unsupported output shape {}", fmt_shape(shape)))),
    }
}

/// Row-major values of a nalgebra matrix.
pub fn row_major<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Vec<f64> {
    let mut v = Vec::with_capacity(R * C);
    for i in 0..R {
        for j in 0..C {
            v.push(m[(i, j)]);
        }
    }
    v
}

/// Times: a Python float, or a 1-D array-like of floats.
pub enum Times {
    /// One time [s].
    Scalar(f64),
    /// Many times [s].
    Many(Vec<f64>),
}

impl Times {
    /// Read `obj` as a scalar or a 1-D array of finite times.
    pub fn new(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        if obj.cast::<numpy::PyUntypedArray>().is_err() {
            if let Ok(t) = obj.extract::<f64>() {
                return Ok(Times::Scalar(finite_scalar(t, "t")?));
            }
        }
        let a = ArrayIn::new(obj, "t")?;
        match a.shape() {
            [] => Ok(Times::Scalar(finite_scalar(a.values()[0], "t")?)),
            [_] => Ok(Times::Many(a.finite_values()?.into_owned())),
            s => Err(shape_err("t", "a float or (n,)", s)),
        }
    }

    /// Evaluate `f` (with `k` outputs per time) at each time: `(k,)` for a scalar (or a float if
    /// `k == 0`), `(n, k)` (or `(n,)` if `k == 0`) for many.
    pub fn map<'py, F>(&self, py: Python<'py>, k: usize, f: F) -> PyResult<Bound<'py, PyAny>>
    where
        F: Fn(f64, &mut Vec<f64>),
    {
        match self {
            Times::Scalar(t) => {
                let mut v = Vec::with_capacity(k.max(1));
                f(*t, &mut v);
                if k == 0 {
                    Ok(v.first()
                        .copied()
                        .unwrap_or(f64::NAN)
                        .into_pyobject(py)?
                        .into_any())
                } else {
                    Ok(array1(py, v).into_any())
                }
            }
            Times::Many(ts) => {
                let mut v = Vec::with_capacity(ts.len() * k.max(1));
                for &t in ts {
                    f(t, &mut v);
                }
                if k == 0 {
                    Ok(array1(py, v).into_any())
                } else {
                    Ok(array2(py, ts.len(), k, v)?.into_any())
                }
            }
        }
    }
}
