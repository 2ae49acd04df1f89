//! The extension module `quadnmpc._core` (work in progress).
#![allow(missing_docs)]
use pyo3::prelude::*;

#[pymodule]
fn _core(_m: &Bound<'_, PyModule>) -> PyResult<()> {
    Ok(())
}
