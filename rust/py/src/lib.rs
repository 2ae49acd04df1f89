//! The extension module `quadnmpc._core`: Python bindings of the pure Rust crates.
//!
//! This crate converts and delegates: arrays are read and checked in [`convert`], errors are
//! mapped in [`errors`], and every computation is a call into `quadnmpc_plant`,
//! `quadnmpc_nmpc`, `quadnmpc_env` or, for the shared-memory clients, `quadnmpc_server`.
//!
//! The `///` docs of the Python-facing items (`#[pyclass]` structs, `#[pymethods]` methods and
//! getters, `#[pyfunction]`s, the `#[pymodule]`, and `Kind::doc` of the exceptions) are the
//! docstrings of `python/quadnmpc/_core.pyi`, copied by `tools/sync_docs.py`: pyo3 makes them
//! the `__doc__` that `help()` shows. Edit the stub, then run the script; notes for Rust readers
//! only go in `//` comments. `tests/test_runtime_docs.py` checks that both agree.

use pyo3::prelude::*;

pub mod convert;
pub mod disturbance;
pub mod dynamics;
pub mod env;
pub mod errors;
pub mod info;
pub mod json;
pub mod nmpc;
pub mod params;
pub mod plant;
pub mod policy;
pub mod reference;
pub mod scene;
pub mod shm;
pub mod sim;

/// The native module of quadnmpc: the Rust simulator, controllers and environments, via pyo3.
///
/// Conventions: state ``X = [x, y, z, phi, theta, psi, x_dot, y_dot, z_dot, phi_dot, theta_dot,
/// psi_dot]`` (inertial frame, z up, Z-Y-X Euler angles, SI units); input ``U = [w1^2, w2^2, w3^2,
/// w4^2]`` [rad^2/s^2]. Array arguments accept any array-like of floats (NumPy float64 arrays are read
/// without a copy); returned arrays are fresh float64 arrays owned by the caller.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    json::register_specials(vec![reference::as_task, scene::as_scene]);
    errors::register(m)?;
    env::register(m)?;
    shm::register(m)?;
    m.add_class::<params::PyQuadParams>()?;
    m.add_class::<plant::PyPlant>()?;
    m.add_class::<reference::PyReference>()?;
    m.add_class::<scene::PyScene>()?;
    m.add_class::<disturbance::PyDisturbance>()?;
    m.add_class::<sim::PyPid>()?;
    m.add_class::<nmpc::PyNmpc>()?;
    m.add_class::<nmpc::PyNmpcResult>()?;
    m.add_class::<nmpc::PyNmpcBatchResult>()?;
    m.add_class::<sim::PySimResult>()?;
    m.add_class::<policy::PyMlpPolicy>()?;
    m.add_function(wrap_pyfunction!(sim::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(dynamics::dynamics, m)?)?;
    m.add_function(wrap_pyfunction!(dynamics::dynamics_jacobians, m)?)?;
    m.add_function(wrap_pyfunction!(dynamics::step_jacobians, m)?)?;
    m.add_function(wrap_pyfunction!(params::_params_from_dict, m)?)?;
    m.add_function(wrap_pyfunction!(plant::_bench_step_batch, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("DEFAULT_SUBSTEPS", quadnmpc_plant::plant::DEFAULT_SUBSTEPS)?;
    m.add(
        "DEFAULT_PARALLEL_THRESHOLD",
        quadnmpc_plant::plant::DEFAULT_PARALLEL_THRESHOLD,
    )?;
    Ok(())
}
