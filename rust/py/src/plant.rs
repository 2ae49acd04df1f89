//! `Plant`: the simulated quadcopter, stepped one at a time or in `[n, 12]` batches.

use std::time::Instant;

use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use quadnmpc_plant::error::ensure_finite;
use quadnmpc_plant::plant::DEFAULT_SUBSTEPS;
use quadnmpc_plant::{Plant, NU, NX};

use crate::convert::{array_nd, shape_err, ArrayIn};
use crate::dynamics::{dt_arg, integrator_arg, substeps_arg};
use crate::errors::{IntoPyResult, Kind};
use crate::params::{params_or_default, PyQuadParams};

/// The simulated quadcopter: RK4 substeps per step under a zero-order hold.
///
/// Arguments:
///     params: vehicle parameters (default: the seed's).
///     substeps: integration substeps per step, 1..=10000 (default ``DEFAULT_SUBSTEPS``).
///     integrator: ``"rk4"`` (default) or ``"euler"`` per substep.
///     parallel_threshold: batches of at least this many plants are stepped on all cores
///         (default ``DEFAULT_PARALLEL_THRESHOLD``).
///
/// Raises:
///     InvalidParameterError: bad ``substeps``, ``integrator`` or ``parallel_threshold``.
#[pyclass(name = "Plant", module = "quadnmpc._core", frozen)]
#[derive(Debug, Clone)]
pub struct PyPlant {
    pub(crate) inner: Plant,
}

/// Batches of at least this many plants are stepped with the GIL released; below it releasing
/// and re-taking the GIL costs more than the step itself (a few hundred ns vs ~0.6 µs per plant).
const DETACH_MIN_PLANTS: usize = 8;

/// Shapes of a step call: `n` plants, and whether the call was 1-D.
struct Batch {
    n: usize,
    single: bool,
}

/// Check `u` and `force` against a state of shape `shape`; returns the batch layout.
fn batch_layout(shape: &[usize], u: &ArrayIn<'_>, force: Option<&ArrayIn<'_>>) -> PyResult<Batch> {
    let (n, single) = match shape {
        [NX] => (1, true),
        [n, NX] => (*n, false),
        s => return Err(shape_err("state", "(12,) or (n, 12)", s)),
    };
    let (u_shape, f_shape): (Vec<usize>, Vec<usize>) = if single {
        (vec![NU], vec![3])
    } else {
        (vec![n, NU], vec![n, 3])
    };
    u.expect_shape(&u_shape)?;
    if let Some(f) = force {
        f.expect_shape(&f_shape)?;
    }
    Ok(Batch { n, single })
}

fn optional_array<'py>(
    obj: Option<&Bound<'py, PyAny>>,
    name: &'static str,
) -> PyResult<Option<ArrayIn<'py>>> {
    match obj {
        Some(o) if !o.is_none() => Ok(Some(ArrayIn::new(o, name)?)),
        _ => Ok(None),
    }
}

#[pymethods]
impl PyPlant {
    #[new]
    #[pyo3(signature = (params = None, substeps = None, integrator = "rk4", parallel_threshold = None))]
    fn new(
        params: Option<&Bound<'_, PyQuadParams>>,
        substeps: Option<i64>,
        integrator: &str,
        parallel_threshold: Option<i64>,
    ) -> PyResult<Self> {
        let substeps = match substeps {
            Some(s) => substeps_arg(s)?,
            None => DEFAULT_SUBSTEPS,
        };
        let mut plant = Plant::new(params_or_default(params), substeps)
            .py()?
            .with_integrator(integrator_arg(integrator)?);
        if let Some(t) = parallel_threshold {
            let t = usize::try_from(t).ok().filter(|&t| t >= 1).ok_or_else(|| {
                Kind::InvalidParameter.err(format!("`parallel_threshold` must be >= 1, got {t}"))
            })?;
            plant = plant.with_parallel_threshold(t);
        }
        Ok(Self { inner: plant })
    }

    /// The vehicle parameters.
    #[getter]
    fn params(&self) -> PyQuadParams {
        PyQuadParams {
            inner: *self.inner.params(),
        }
    }

    /// Integration substeps per step.
    #[getter]
    fn substeps(&self) -> usize {
        self.inner.substeps()
    }

    /// ``"rk4"`` or ``"euler"``.
    #[getter]
    fn integrator(&self) -> &'static str {
        self.inner.integrator().name()
    }

    /// Advance by ``dt`` with ``u`` and ``force`` held; returns a fresh array.
    ///
    /// Arguments:
    ///     state: ``(12,)`` for one plant or ``(n, 12)`` for a batch (not modified).
    ///     u: ``(4,)`` or ``(n, 4)``.
    ///     dt: step length [s], > 0.
    ///     force: None, or ``(3,)`` / ``(n, 3)`` inertial force [N].
    ///
    /// Returns:
    ///     the next state(s), same shape as ``state``. Batched and single calls give identical
    ///     results bit for bit. The GIL is released during batched steps of at least 8
    ///     plants.
    ///
    /// Raises:
    ///     ShapeError: shapes disagree.
    ///     NonFiniteError: NaN or infinity in any argument (``dt`` included).
    ///     InvalidParameterError: ``dt <= 0``.
    ///     OutOfMemoryError: the output batch cannot be allocated.
    #[pyo3(signature = (state, u, dt, force = None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
        dt: f64,
        force: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let x = ArrayIn::new(state, "state")?;
        let u = ArrayIn::new(u, "u")?;
        let f = optional_array(force, "force")?;
        let batch = batch_layout(x.shape(), &u, f.as_ref())?;
        let dt = dt_arg(dt)?;
        let x0 = x.finite_values()?;
        let mut out = Vec::new();
        out.try_reserve_exact(x0.len()).map_err(|_| {
            Kind::Memory.err(format!(
                "cannot allocate the output of {} plants ({} bytes)",
                batch.n,
                std::mem::size_of_val(&*x0)
            ))
        })?;
        out.extend_from_slice(&x0);
        drop(x0);
        let u_vals = u.values();
        let f_vals = f.as_ref().map(|f| f.values());
        let plant = &self.inner;
        let u_ref: &[f64] = &u_vals;
        let f_ref: Option<&[f64]> = f_vals.as_deref();
        if batch.n >= DETACH_MIN_PLANTS {
            py.detach(|| plant.step_batch(&mut out, u_ref, f_ref, dt))
                .py()?;
        } else {
            plant.step_batch(&mut out, u_ref, f_ref, dt).py()?;
        }
        let shape: Vec<usize> = if batch.single {
            vec![NX]
        } else {
            vec![batch.n, NX]
        };
        array_nd(py, &shape, out)
    }

    /// Advance ``states`` in place (no copy); the GIL is released for batches of at least 8.
    ///
    /// Arguments:
    ///     states: writeable, C-contiguous ``numpy.float64`` array, ``(n, 12)`` or ``(12,)``.
    ///     u: ``(n, 4)`` (or ``(4,)``).
    ///     dt: step length [s], > 0.
    ///     force: None, or ``(n, 3)`` (or ``(3,)``) inertial force [N].
    ///
    /// Raises:
    ///     ShapeError: ``states`` not a float64 ndarray, not C-contiguous, read-only, or shapes
    ///         disagree.
    ///     NonFiniteError: NaN or infinity in any argument (``dt`` included).
    ///     InvalidParameterError: ``dt <= 0``. On any error ``states`` is left unchanged.
    #[pyo3(signature = (states, u, dt, force = None))]
    fn step_inplace<'py>(
        &self,
        py: Python<'py>,
        states: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
        dt: f64,
        force: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<()> {
        let arr = states.cast::<PyArrayDyn<f64>>().map_err(|_| {
            Kind::Shape.err(
                "`states` must be a numpy.ndarray of dtype float64 (step_inplace writes into it; \
                 use step() for other array-likes)",
            )
        })?;
        if !arr.is_c_contiguous() {
            return Err(Kind::Shape
                .err("`states` must be C-contiguous (use numpy.ascontiguousarray, or step())"));
        }
        let u = ArrayIn::new(u, "u")?;
        let f = optional_array(force, "force")?;
        let batch = batch_layout(arr.shape(), &u, f.as_ref())?;
        let dt = dt_arg(dt)?;
        let mut rw = arr.try_readwrite().map_err(|e| {
            Kind::Shape.err(format!(
                "`states` must be writeable and not borrowed elsewhere ({e})"
            ))
        })?;
        let slice = rw
            .as_slice_mut()
            .map_err(|e| Kind::Shape.err(format!("`states` must be C-contiguous ({e})")))?;
        ensure_finite("state", slice).py()?;
        let u_vals = u.values();
        let f_vals = f.as_ref().map(|f| f.values());
        let plant = &self.inner;
        let u_ref: &[f64] = &u_vals;
        let f_ref: Option<&[f64]> = f_vals.as_deref();
        if batch.n >= DETACH_MIN_PLANTS {
            py.detach(|| plant.step_batch(slice, u_ref, f_ref, dt)).py()
        } else {
            plant.step_batch(slice, u_ref, f_ref, dt).py()
        }
    }

    fn __repr__(&self) -> String {
        format!(
            "Plant(substeps={}, integrator={:?}, params={})",
            self.inner.substeps(),
            self.inner.integrator().name(),
            PyQuadParams {
                inner: *self.inner.params()
            }
            .repr()
        )
    }
}

/// Time ``iters`` calls of the Rust ``Plant::step_batch`` on ``n`` plants inside Rust (no
/// Python per iteration, GIL released); for ``benchmarks/bench_plant.py``.
///
/// Arguments:
///     n: number of plants.
///     iters: number of batch steps.
///     states: ``(n, 12)`` initial states (copied; default zeros).
///     u: ``(n, 4)`` inputs (default hover).
///     dt: step length [s].
///     plant: the plant (default ``Plant()``).
///
/// Returns:
///     elapsed wall time [s].
///
/// Raises:
///     ShapeError: wrong shapes.
///     NonFiniteError: NaN or infinity.
///     InvalidParameterError: bad ``dt``.
#[pyfunction]
#[pyo3(signature = (n, iters, states = None, u = None, dt = 0.01, plant = None))]
pub fn _bench_step_batch(
    py: Python<'_>,
    n: usize,
    iters: usize,
    states: Option<&Bound<'_, PyAny>>,
    u: Option<&Bound<'_, PyAny>>,
    dt: f64,
    plant: Option<&Bound<'_, PyPlant>>,
) -> PyResult<f64> {
    if n > 10_000_000 {
        return Err(Kind::InvalidParameter.err(format!("`n` must be <= 10000000, got {n}")));
    }
    let plant: Plant = plant.map(|p| p.get().inner.clone()).unwrap_or_default();
    let dt = dt_arg(dt)?;
    let mut states = match states {
        Some(s) => {
            let a = ArrayIn::new(s, "states")?;
            a.expect_shape(&[n, NX])?;
            a.finite_values()?.into_owned()
        }
        None => vec![0.0; n * NX],
    };
    let u = match u {
        Some(u) => {
            let a = ArrayIn::new(u, "u")?;
            a.expect_shape(&[n, NU])?;
            a.finite_values()?.into_owned()
        }
        None => vec![plant.params().hover_input(); n * NU],
    };
    py.detach(|| {
        let start = Instant::now();
        for _ in 0..iters {
            plant.step_batch(&mut states, &u, None, dt)?;
        }
        Ok::<_, quadnmpc_plant::PlantError>(start.elapsed().as_secs_f64())
    })
    .py()
}
