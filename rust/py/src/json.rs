//! Configuration across the FFI, both ways, in one place.
//!
//! In: every constructor that takes settings (`QuadParams(**kw)`, `Nmpc(preset, **kw)`, the PID
//! gains and metric settings of `simulate`, the `EnvConfig` mapping of `BatchEnv` and the shm
//! classes) reads its Python values with [`to_json`] and builds the Rust struct with
//! [`with_overrides`] (a base struct with keyword overrides merged in) or [`from_mapping`] (a
//! whole mapping, missing keys at their serde defaults). The field names, defaults and checks
//! live only in the Rust crates; an error names the setting by its path (`qp.max_iter`).
//!
//! Out: [`serialize`] turns a serde value into Python objects through JSON (arrays become
//! lists).

use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyMapping, PyString, PyTuple};
use serde::de::DeserializeOwned;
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

/// Serialize `value` into Python objects (dicts for structs, lists for arrays).
pub fn serialize<'py, T: Serialize>(py: Python<'py>, value: &T) -> PyResult<Bound<'py, PyAny>> {
    let v = serde_json::to_value(value)
        .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))?;
    to_py(py, &v)
}

/// `e` as a quadnmpc error: kept if it already is one (or is not an `Exception`, e.g.
/// `KeyboardInterrupt`), else re-raised as `kind` with the original as `__cause__`.
pub fn typed(e: PyErr, kind: Kind, context: &str) -> PyErr {
    Python::attach(|py| {
        let keep = !e.is_instance_of::<PyException>(py)
            || Kind::Base
                .class(py)
                .is_ok_and(|base| e.is_instance(py, base.as_any()));
        if keep {
            return e;
        }
        let new = kind.err(format!("{context}: {}", e.value(py)));
        new.set_cause(py, Some(e));
        new
    })
}

/// `value.item()` for a NumPy scalar (`np.int64`, `np.bool_`, `np.float32`, …) or 0-d array,
/// so that it is read as the Python value it holds; `None` for anything else.
pub fn numpy_item<'py>(v: &Bound<'py, PyAny>) -> Option<Bound<'py, PyAny>> {
    let zero_d = v
        .cast::<numpy::PyUntypedArray>()
        .is_ok_and(|a| numpy::PyUntypedArrayMethods::ndim(a) == 0);
    let scalar = v
        .get_type()
        .module()
        .is_ok_and(|m| m.to_str().is_ok_and(|m| m == "numpy"))
        && v.cast::<numpy::PyUntypedArray>().is_err();
    if zero_d || scalar {
        v.call_method0("item").ok()
    } else {
        None
    }
}

/// A Python value as plain Python data for serde (`pythonize`): NumPy scalars and 0-d arrays
/// become the Python scalars they hold, arrays and tuples lists, dicts are copied (string keys);
/// `key` names the value in errors. With `non_finite`, a NaN or infinite float raises that
/// kind; without, it is kept (settings where infinity means "no limit").
fn plain<'py>(
    key: &str,
    v: &Bound<'py, PyAny>,
    non_finite: Option<Kind>,
) -> PyResult<Bound<'py, PyAny>> {
    plain_at(key, v, non_finite, 0)
}

/// The serde value of an instance of one of the module's classes where a setting reads it
/// (`None` if `v` is not one): a `Reference` where a task goes, a `Scene` where a scene goes.
/// `key` names the setting in errors.
pub type Special = for<'py> fn(&str, &Bound<'py, PyAny>) -> Option<PyResult<Bound<'py, PyAny>>>;

/// The [`Special`] conversions, registered once by the module's init (so that this module
/// names none of the classes it converts).
static SPECIALS: std::sync::OnceLock<Vec<Special>> = std::sync::OnceLock::new();

/// Register the [`Special`] conversions (the first call wins).
pub fn register_specials(specials: Vec<Special>) {
    let _ = SPECIALS.set(specials);
}

/// `value` through pythonize, as a [`Special`] returns it.
pub fn special_value<'py, T: Serialize>(py: Python<'py>, value: &T) -> PyResult<Bound<'py, PyAny>> {
    pythonize::pythonize(py, value)
        .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))
}

/// Nesting beyond which a setting is refused (a mapping that contains itself, for one).
const MAX_DEPTH: usize = 32;

fn plain_at<'py>(
    key: &str,
    v: &Bound<'py, PyAny>,
    non_finite: Option<Kind>,
    depth: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let py = v.py();
    if depth > MAX_DEPTH {
        return Err(Kind::InvalidParameter.err(format!(
            "`{key}` is nested more than {MAX_DEPTH} levels deep"
        )));
    }
    let bad = |e: PyErr| {
        typed(
            e,
            Kind::InvalidParameter,
            &format!("invalid value for `{key}`"),
        )
    };
    if v.is_none() || v.cast::<PyBool>().is_ok() || v.cast::<PyString>().is_ok() {
        return Ok(v.clone());
    }
    for special in SPECIALS.get().into_iter().flatten() {
        if let Some(value) = special(key, v) {
            return value;
        }
    }
    let long;
    let v = match numpy_item(v) {
        Some(item) if numpy_item(&item).is_none() => {
            return plain_at(key, &item, non_finite, depth + 1)
        }
        // `.item()` of a long double is a long double again: read it as a float below.
        Some(item) => {
            long = item;
            &long
        }
        None => v,
    };
    if v.cast::<PyInt>().is_ok() {
        return Ok(v.clone());
    }
    let dict = match v.cast::<PyDict>() {
        Ok(d) => Some(d.clone()),
        // Any other mapping (e.g. `types.MappingProxyType`), as a dict.
        Err(_) if v.cast::<PyMapping>().is_ok() => {
            Some(PyDict::from_sequence(&v.call_method0("items")?).map_err(bad)?)
        }
        Err(_) => None,
    };
    if let Some(d) = dict {
        let out = PyDict::new(py);
        for (k, x) in d.iter() {
            let k: String = k.extract().map_err(bad)?;
            let path = if key.is_empty() {
                k.clone()
            } else {
                format!("{key}.{k}")
            };
            out.set_item(&k, plain_at(&path, &x, non_finite, depth + 1)?)?;
        }
        return Ok(out.into_any());
    }
    if v.cast::<PyList>().is_ok()
        || v.cast::<PyTuple>().is_ok()
        || v.cast::<numpy::PyUntypedArray>().is_ok()
    {
        let items = v
            .try_iter()
            .and_then(|it| it.collect::<PyResult<Vec<_>>>())
            .map_err(bad)?
            .iter()
            .map(|x| plain_at(key, x, non_finite, depth + 1))
            .collect::<PyResult<Vec<_>>>()?;
        return Ok(PyList::new(py, items)?.into_any());
    }
    if v.cast::<PyFloat>().is_ok() || v.extract::<f64>().is_ok() {
        let f: f64 = v.extract().map_err(bad)?;
        if let (Some(kind), false) = (non_finite, f.is_finite()) {
            return Err(kind.err(format!("non-finite value in `{key}`")));
        }
        return Ok(PyFloat::new(py, f).into_any());
    }
    Err(Kind::InvalidParameter.err(format!(
        "`{key}` must be a number, bool, string, None, list or dict"
    )))
}

/// Merge `over` into `base` recursively; an unknown key raises `InvalidParameterError` naming
/// the known ones. A value that is not a dict replaces the base's value whole.
fn merge(
    base: &Bound<'_, PyDict>,
    over: &Bound<'_, PyDict>,
    path: &str,
    what: &str,
) -> PyResult<()> {
    for (k, v) in over.iter() {
        let k: String = k.extract()?;
        let sub = if path.is_empty() {
            k.clone()
        } else {
            format!("{path}.{k}")
        };
        let Some(slot) = base.get_item(&k)? else {
            let mut known: Vec<String> = base.keys().extract()?;
            known.sort_unstable();
            return Err(Kind::InvalidParameter.err(format!(
                "unknown {what} `{sub}`; expected one of {}",
                known.join(", ")
            )));
        };
        match (slot.cast::<PyDict>(), v.cast::<PyDict>()) {
            (Ok(b), Ok(o)) => merge(b, o, &sub, what)?,
            _ => base.set_item(&k, v)?,
        }
    }
    Ok(())
}

/// `T` from plain Python data, an error naming the setting's path.
fn deserialize<T: DeserializeOwned>(v: &Bound<'_, PyAny>, what: &str) -> PyResult<T> {
    let mut de = pythonize::Depythonizer::from_object(v);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        if path == "." {
            Kind::InvalidParameter.err(format!("invalid {what}: {inner}"))
        } else {
            Kind::InvalidParameter.err(format!("invalid {what} `{path}`: {inner}"))
        }
    })
}

/// `base` with the keyword `overrides` merged in (nested dicts into nested settings), unknown
/// keys refused; `what` names a setting in errors (`"NMPC setting"`), and a non-finite value
/// raises `non_finite` (`Kind::NonFinite`, or `InvalidParameter` where finiteness is part of
/// the value's domain). The result is not validated beyond its types: the caller runs the
/// struct's own checks.
pub fn with_overrides<T>(
    base: &T,
    overrides: Option<&Bound<'_, PyDict>>,
    what: &str,
    non_finite: Kind,
) -> PyResult<T>
where
    T: Serialize + DeserializeOwned + Clone,
{
    let Some(d) = overrides.filter(|d| !d.is_empty()) else {
        return Ok(base.clone());
    };
    let py = d.py();
    let merged = pythonize::pythonize(py, base)
        .map_err(|e| Kind::Base.err(format!("internal serialization error: {e}")))?;
    let over = plain("", d.as_any(), Some(non_finite))?;
    if let (Ok(b), Ok(o)) = (merged.cast::<PyDict>(), over.cast::<PyDict>()) {
        merge(b, o, "", what)?;
    }
    deserialize(&merged, what)
}

/// `T` from a whole mapping (`None`: `T::default()`); missing keys take the struct's serde
/// defaults, and non-finite floats are kept for the struct's own checks.
pub fn from_mapping<T>(obj: Option<&Bound<'_, PyAny>>, what: &str) -> PyResult<T>
where
    T: DeserializeOwned + Default,
{
    match obj {
        None => Ok(T::default()),
        Some(o) if o.is_none() => Ok(T::default()),
        Some(o) => deserialize(&plain("", o, None)?, what),
    }
}
