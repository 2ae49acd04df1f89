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

/// Outputs of at least this many bytes are allocated through `numpy.empty`, which raises
/// `MemoryError` when the machine cannot satisfy them (the direct C-API path aborts instead).
const LARGE_OUTPUT_BYTES: usize = 1 << 20;

/// A fresh `[rows, cols]` array holding the row-major values `v` (any element type NumPy knows).
pub fn fresh_rows<'py, T: numpy::Element + Copy>(
    py: Python<'py>,
    v: &[T],
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<T>>> {
    use numpy::ndarray::ArrayView2;
    use numpy::{PyArrayMethods, ToPyArray};
    let rows = v.len() / cols.max(1);
    let view = ArrayView2::from_shape((rows, cols), v)
        .map_err(|e| Kind::Shape.err(format!("internal shape error: {e}")))?;
    if std::mem::size_of_val(v) < LARGE_OUTPUT_BYTES {
        return Ok(view.to_pyarray(py));
    }
    let np = py.import(pyo3::intern!(py, "numpy"))?;
    let dtype = numpy::dtype::<T>(py);
    let out = np
        .call_method1(pyo3::intern!(py, "empty"), ((rows, cols), dtype))?
        .cast_into::<PyArray2<T>>()?;
    out.readwrite()
        .as_slice_mut()
        .map_err(|e| Kind::Shape.err(format!("internal layout error: {e}")))?
        .copy_from_slice(v);
    Ok(out)
}

/// A fresh 1-D array of `v` (see [`fresh_rows`] for large outputs).
pub fn fresh_vec<'py, T: numpy::Element + Copy>(
    py: Python<'py>,
    v: &[T],
) -> PyResult<Bound<'py, PyAny>> {
    use numpy::PyArrayMethods;
    if std::mem::size_of_val(v) < LARGE_OUTPUT_BYTES {
        return Ok(PyArray1::from_slice(py, v).into_any());
    }
    Ok(fresh_rows(py, v, 1)?.reshape([v.len()])?.into_any())
}

/// Read a real array (float32 or float64, any memory layout, strides or byte order; integer,
/// boolean and float16 arrays are converted to float64 first) of exactly `expected` shape into
/// `out` as float32 values in logical (row-major index) order. Lists and other sequences go
/// through `numpy.asarray(obj, dtype=float64)`; ragged or non-numeric input is a `ShapeError`. Finite float64 values beyond the float32 range saturate at ±`f32::MAX`.
pub fn read_f32_into(
    obj: &Bound<'_, PyAny>,
    name: &str,
    expected: &[usize],
    out: &mut Vec<f32>,
) -> PyResult<()> {
    use numpy::{PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyUntypedArray};
    let py = obj.py();
    let shape_msg = |got: &[usize]| {
        Kind::Shape.err(format!(
            "`{name}` has shape {}, expected {} (float32 or float64)",
            fmt_shape(got),
            fmt_shape(expected)
        ))
    };
    // Fast path: a native-endian float32 array (the common case of every env step).
    if let Ok(a) = obj.cast::<PyArrayDyn<f32>>() {
        if a.shape() != expected {
            return Err(shape_msg(a.shape()));
        }
        let ro = a.readonly();
        out.clear();
        match ro.as_slice() {
            // `as_slice` also accepts Fortran order (memory order): only C order is row-major.
            Ok(s) if a.is_c_contiguous() => out.extend_from_slice(s),
            _ => out.extend(ro.as_array().iter().copied()),
        }
        return Ok(());
    }
    let arr = match obj.cast::<PyUntypedArray>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let np = py.import(pyo3::intern!(py, "numpy"))?;
            let converted = np.call_method1(
                pyo3::intern!(py, "asarray"),
                (obj, pyo3::intern!(py, "float64")),
            );
            match converted {
                Ok(a) => a.cast_into::<PyUntypedArray>().map_err(|_| {
                    Kind::Shape.err(format!("`{name}` must be an array of floats"))
                })?,
                Err(e) => {
                    return Err(Kind::Shape.err(format!(
                        "`{name}` must be a (non-ragged) array of floats (dtype float32 or float64): {}",
                        e.value(py)
                    )))
                }
            }
        }
    };
    let descr = arr.dtype();
    if arr.shape() != expected && matches!(descr.kind(), b'f' | b'i' | b'u' | b'b') {
        return Err(shape_msg(arr.shape()));
    }
    // One rule for arrays and lists: integer, boolean and float16 arrays are converted to
    // float64, as `numpy.asarray(list, dtype=float64)` converts a list of such numbers.
    let arr = if matches!(descr.kind(), b'i' | b'u' | b'b')
        || (descr.kind() == b'f' && descr.itemsize() == 2)
    {
        arr.call_method1(pyo3::intern!(py, "astype"), (pyo3::intern!(py, "float64"),))?
            .cast_into::<PyUntypedArray>()?
    } else {
        arr
    };
    let descr = arr.dtype();
    if descr.kind() != b'f' || !matches!(descr.itemsize(), 4 | 8) {
        return Err(Kind::Shape.err(format!(
            "`{name}` dtype must be a real number type (float, integer or bool), got {}",
            descr.str()?
        )));
    }
    if arr.shape() != expected {
        return Err(shape_msg(arr.shape()));
    }
    let arr = if descr.is_native_byteorder() == Some(false) {
        let native = descr.call_method1(pyo3::intern!(py, "newbyteorder"), ("=",))?;
        arr.call_method1(pyo3::intern!(py, "astype"), (native,))?
            .cast_into::<PyUntypedArray>()?
    } else {
        arr
    };
    out.clear();
    if let Ok(a) = arr.cast::<PyArrayDyn<f32>>() {
        let ro = a.readonly();
        match ro.as_slice() {
            // `as_slice` also accepts Fortran order (memory order): only C order is row-major.
            Ok(s) if a.is_c_contiguous() => out.extend_from_slice(s),
            _ => out.extend(ro.as_array().iter().copied()),
        }
    } else {
        let a = arr.cast::<PyArrayDyn<f64>>()?;
        let ro = a.readonly();
        out.extend(ro.as_array().iter().map(|&v| {
            if v.is_finite() {
                v.clamp(-(f32::MAX as f64), f32::MAX as f64) as f32
            } else {
                v as f32
            }
        }));
    }
    Ok(())
}
