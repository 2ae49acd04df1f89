//! serde values → Python objects (for records such as the metrics, whose fields the core crates
//! own: the bindings forward whatever they serialize).

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use serde::Serialize;
use serde_json::Value;

use crate::errors::Kind;

/// Convert a JSON value into the matching Python object (`null` → `None`).
pub fn to_py<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any(),
        Value::Number(n) => {
            if let Some(i) = n.as_i64() {
                i.into_pyobject(py)?.into_any()
            } else if let Some(u) = n.as_u64() {
                u.into_pyobject(py)?.into_any()
            } else {
                n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any()
            }
        }
        Value::String(s) => s.into_pyobject(py)?.into_any(),
        Value::Array(a) => {
            let items = a
                .iter()
                .map(|x| to_py(py, x))
                .collect::<PyResult<Vec<_>>>()?;
            PyList::new(py, items)?.into_any()
        }
        Value::Object(m) => {
            let d = PyDict::new(py);
            for (k, x) in m {
                d.set_item(k, to_py(py, x)?)?;
            }
            d.into_any()
        }
    })
}

/// Serialize `value` into a Python dict (or other object).
pub fn serialize<'py, T: Serialize>(py: Python<'py>, value: &T) -> PyResult<Bound<'py, PyAny>> {
    let v = serde_json::to_value(value)
        .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))?;
    to_py(py, &v)
}

/// Python keyword arguments → a JSON object (floats, ints, bools, None and strings).
pub fn kwargs_to_json(
    kwargs: Option<&Bound<'_, PyDict>>,
) -> PyResult<serde_json::Map<String, Value>> {
    let mut m = serde_json::Map::new();
    let Some(kwargs) = kwargs else {
        return Ok(m);
    };
    for (k, v) in kwargs.iter() {
        let key: String = k.extract()?;
        let value = if v.is_none() {
            Value::Null
        } else if let Ok(b) = v.cast::<pyo3::types::PyBool>() {
            Value::Bool(b.is_true())
        } else if let Ok(i) = v.cast::<pyo3::types::PyInt>().map(|i| i.extract::<i64>()) {
            match i {
                Ok(i) => Value::Number(i.into()),
                Err(_) => {
                    return Err(Kind::InvalidParameter.err(format!("`{key}` is out of range")))
                }
            }
        } else if let Ok(f) = v.extract::<f64>() {
            serde_json::Number::from_f64(f)
                .map(Value::Number)
                .ok_or_else(|| Kind::NonFinite.err(format!("non-finite value in `{key}`")))?
        } else if let Ok(s) = v.extract::<String>() {
            Value::String(s)
        } else {
            return Err(Kind::InvalidParameter
                .err(format!("`{key}` must be a float, bool, string or None")));
        };
        m.insert(key, value);
    }
    Ok(m)
}

/// Build a settings struct from its defaults overridden by `overrides`; unknown keys and wrong
/// types raise `InvalidParameterError`.
pub fn with_overrides<T>(
    base: &T,
    overrides: serde_json::Map<String, Value>,
    what: &str,
) -> PyResult<T>
where
    T: Serialize + serde::de::DeserializeOwned,
{
    let mut v = serde_json::to_value(base)
        .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))?;
    if let Value::Object(m) = &mut v {
        for (k, x) in overrides {
            if !m.contains_key(&k) {
                let mut known: Vec<&String> = m.keys().collect();
                known.sort();
                let known: Vec<&str> = known.iter().map(|s| s.as_str()).collect();
                return Err(Kind::InvalidParameter.err(format!(
                    "unknown {what} `{k}`; expected one of {}",
                    known.join(", ")
                )));
            }
            m.insert(k, x);
        }
    }
    serde_json::from_value(v)
        .map_err(|e| Kind::InvalidParameter.err(format!("invalid {what}: {e}")))
}
