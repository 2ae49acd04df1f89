//! Closed-loop simulation: `Pid`, Python callables as controllers, `simulate` and `SimResult`.

use std::time::{Duration, Instant};

use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use quadnmpc_plant::pid::{Pid, PidGains};
use quadnmpc_plant::sim::{
    simulate as plant_simulate, ControlInfo, Controller, SimConfig, SimResult,
};
use quadnmpc_plant::{Input, MetricsConfig, Plant, PlantError, Reference, State, NU, NX};

use crate::convert::{array1, array2, vector};
use crate::disturbance::PyDisturbance;
use crate::dynamics::state_arg;
use crate::errors::{IntoPyResult, Kind};
use crate::json::{serialize, with_overrides};
use crate::nmpc::PyNmpc;
use crate::params::{params_or_default, PyQuadParams};
use crate::plant::PyPlant;
use crate::reference::PyReference;

/// The cascaded PID baseline (position PID -> flat attitude -> attitude PD -> mixer).
///
/// Arguments:
///     params: the vehicle model the controller assumes (default: the seed's).
///     **gains: overrides of the default gains (``kp_xy``, ``ki_xy``, ``kd_xy``, ``kp_z``,
///         ``ki_z``, ``kd_z``, ``integral_limit``, ``max_tilt``, ``kp_att``, ``kd_att``,
///         ``kp_yaw``, ``kd_yaw``, ``lead_s``, ``attitude_feedforward``, ``u_min``, ``u_max``);
///         see ``Pid().gains``.
///
/// Raises:
///     InvalidParameterError: unknown gain or value out of its domain.
#[pyclass(name = "Pid", module = "quadnmpc._core")]
#[derive(Debug, Clone)]
pub struct PyPid {
    inner: Pid,
}

#[pymethods]
impl PyPid {
    #[new]
    #[pyo3(signature = (params = None, **gains))]
    fn new(
        params: Option<&Bound<'_, PyQuadParams>>,
        gains: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let gains: PidGains =
            with_overrides(&PidGains::default(), gains, "PID gain", Kind::NonFinite)?;
        Ok(Self {
            inner: Pid::new(params_or_default(params), gains).py()?,
        })
    }

    /// ``"pid"``.
    #[getter]
    fn name(&self) -> String {
        self.inner.name()
    }

    /// Every gain by name.
    #[getter]
    fn gains<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        serialize(py, self.inner.gains())
    }

    /// The model parameters the controller assumes.
    #[getter]
    fn params(&self) -> PyQuadParams {
        PyQuadParams {
            inner: *self.inner.params(),
        }
    }

    /// Clear the integrator and timing state.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// The input ``(4,)`` for ``state`` ``(12,)`` at ``t`` [s] along ``reference``.
    ///
    /// Raises:
    ///     ShapeError: wrong shape.
    ///     NonFiniteError: NaN or infinity.
    fn control<'py>(
        &mut self,
        py: Python<'py>,
        t: f64,
        state: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyReference>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = state_arg(state)?;
        let u = self.inner.control(t, &x, &reference.get().inner).py()?;
        Ok(array1(py, u.as_slice().to_vec()))
    }

    /// Same as :meth:`control`.
    fn __call__<'py>(
        &mut self,
        py: Python<'py>,
        t: f64,
        state: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyReference>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.control(py, t, state, reference)
    }

    fn __repr__(&self) -> String {
        format!("Pid(gains={:?})", self.inner.gains())
    }
}

/// A Python callable `policy(t, state, reference) -> u` as a [`Controller`].
///
/// The GIL is taken for each call. A Python exception is kept and re-raised unchanged by
/// [`simulate`] once the Rust loop has stopped.
struct PyCallableController {
    policy: Py<PyAny>,
    reference: Py<PyReference>,
    name: String,
    error: Option<PyErr>,
}

impl PyCallableController {
    fn fail(&mut self, e: PyErr) -> PlantError {
        let msg = Python::attach(|py| e.value(py).to_string());
        self.error = Some(e);
        PlantError::Controller(format!("Python policy raised: {msg}"))
    }
}

impl Controller for PyCallableController {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn reset(&mut self) {
        let outcome = Python::attach(|py| {
            let policy = self.policy.bind(py);
            if policy.hasattr("reset")? {
                policy.call_method0("reset")?;
            }
            Ok::<(), PyErr>(())
        });
        if let Err(e) = outcome {
            self.error = Some(e);
        }
    }

    fn control(
        &mut self,
        t: f64,
        state: &State,
        _reference: &Reference,
    ) -> quadnmpc_plant::Result<Input> {
        if self.error.is_some() {
            return Err(PlantError::Controller(
                "reset() of the Python policy raised".into(),
            ));
        }
        let outcome = Python::attach(|py| -> PyResult<Input> {
            let x = array1(py, state.as_slice().to_vec());
            let u = self
                .policy
                .bind(py)
                .call1((t, x, self.reference.bind(py)))?;
            Ok(Input::from(vector::<NU>(&u, "u")?))
        });
        outcome.map_err(|e| self.fail(e))
    }
}

fn policy_name(policy: &Bound<'_, PyAny>) -> String {
    for attr in ["name", "__name__"] {
        if let Ok(v) = policy.getattr(attr) {
            if let Ok(s) = v.cast::<PyString>() {
                if let Ok(s) = s.to_str() {
                    return s.to_string();
                }
            }
        }
    }
    "python".to_string()
}

/// The recorded run of :func:`simulate` (``K`` control periods). Arrays are fresh copies.
#[pyclass(name = "SimResult", module = "quadnmpc._core", frozen)]
pub struct PySimResult {
    inner: SimResult,
}

fn states_array<'py>(py: Python<'py>, s: &[State]) -> PyResult<Bound<'py, PyAny>> {
    let v: Vec<f64> = s.iter().flat_map(|x| x.iter().copied()).collect();
    Ok(array2(py, s.len(), NX, v)?.into_any())
}

#[pymethods]
impl PySimResult {
    /// Sample times ``k dt`` [s], ``(K + 1,)``.
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, self.inner.t.clone())
    }

    /// States at the samples, ``(K + 1, 12)``.
    #[getter]
    fn states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        states_array(py, &self.inner.states)
    }

    /// Inputs held over each period, ``(K, 4)``.
    #[getter]
    fn inputs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<f64> = self
            .inner
            .inputs
            .iter()
            .flat_map(|u| u.iter().copied())
            .collect();
        Ok(array2(py, self.inner.inputs.len(), NU, v)?.into_any())
    }

    /// 12-state reference at the samples (zero attitude), ``(K + 1, 12)``.
    #[getter]
    fn reference<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        states_array(py, &self.inner.reference)
    }

    /// External wrench held over each period, ``(K, 6)``.
    #[getter]
    fn wrench<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<f64> = self
            .inner
            .wrench
            .iter()
            .flat_map(|w| {
                w.force
                    .iter()
                    .chain(w.torque.iter())
                    .copied()
                    .collect::<Vec<_>>()
            })
            .collect();
        Ok(array2(py, self.inner.wrench.len(), 6, v)?.into_any())
    }

    /// Wall time of each control call [s], ``(K,)``.
    #[getter]
    fn control_time<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, self.inner.control_time_s.clone())
    }

    /// Position error [m] at each sample, ``(K + 1,)``.
    #[getter]
    fn position_errors<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, self.inner.position_errors())
    }

    /// The largest position error [m] at the samples from ``t0`` [s] on (a grid time within
    /// 1e-9 s counts): the one definition of "max error from t₀ on" (``metrics.rs``) that the
    /// leaderboard and the benchmarks use. NaN if the run ended before ``t0`` or one of those
    /// errors is NaN.
    fn max_error_from(&self, t0: f64) -> f64 {
        self.inner.max_error_from(t0)
    }

    /// Controller diagnostics per call: ``iterations``, ``qp_iterations``, ``fallback``,
    /// ``converged``, each ``(K,)``.
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let col = |f: &dyn Fn(&ControlInfo) -> f64| -> Vec<f64> {
            self.inner.info.iter().map(f).collect()
        };
        d.set_item("iterations", array1(py, col(&|i| f64::from(i.iterations))))?;
        d.set_item(
            "qp_iterations",
            array1(py, col(&|i| f64::from(i.qp_iterations))),
        )?;
        d.set_item(
            "fallback",
            array1(py, col(&|i| f64::from(u8::from(i.fallback)))),
        )?;
        d.set_item(
            "converged",
            array1(py, col(&|i| f64::from(u8::from(i.converged)))),
        )?;
        Ok(d)
    }

    /// Controller name.
    #[getter]
    fn controller(&self) -> &str {
        &self.inner.controller
    }

    /// Reference name.
    #[getter]
    fn reference_name(&self) -> &str {
        &self.inner.reference_name
    }

    /// True if the run stopped early because the state became non-finite.
    #[getter]
    fn diverged(&self) -> bool {
        self.inner.diverged
    }

    /// Control period [s].
    #[getter]
    fn dt(&self) -> f64 {
        self.inner.config.dt
    }

    /// Requested duration [s].
    #[getter]
    fn duration(&self) -> f64 {
        self.inner.config.duration
    }

    /// The run's metrics (definitions in ``quadnmpc_plant::metrics``).
    ///
    /// Arguments:
    ///     **settings: overrides of ``threshold`` (0.05 m), ``recovery_threshold`` (0.03 m),
    ///         ``transient_s`` (3.0 s), ``u_lo`` (0), ``u_hi`` (100), ``box_m`` (5.0 m),
    ///         ``disturbance_onset``.
    ///
    /// Returns:
    ///     ``max_error_after_settling_m``, ``settled``, ``settling_time_s`` (before the
    ///     disturbance), ``rms_error_m``, ``max_error_m``, ``final_error_m``,
    ///     ``final_settling_time_s``, ``settled_at_end``, ``max_error_after_final_settling_m``
    ///     (the whole flight: settled from its last entry into the band on, or not at all),
    ///     ``left_box_time_s`` (the first time the error reached ``box_m``, or the last sample
    ///     of a diverged run), ``peak_error_after_disturbance_m``,
    ///     ``recovery_time_s``, ``effort_mean_norm``, ``effort_frobenius``, ``effort_integral``,
    ///     ``u_min``, ``u_max``, ``bound_violations``, ``steps``, ``diverged`` (absent values are
    ///     None).
    ///
    /// Raises:
    ///     InvalidParameterError: unknown or invalid setting.
    #[pyo3(signature = (**settings))]
    fn metrics<'py>(
        &self,
        py: Python<'py>,
        settings: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        if settings.is_none_or(|d| d.is_empty()) {
            return serialize(py, &self.inner.metrics());
        }
        let cfg: MetricsConfig = with_overrides(
            &self.inner.config.metrics,
            settings,
            "metric setting",
            Kind::NonFinite,
        )?;
        cfg.validate().py()?;
        let mut r = self.inner.clone();
        r.config.metrics = cfg;
        serialize(py, &r.metrics())
    }

    fn __len__(&self) -> usize {
        self.inner.inputs.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "SimResult(controller={:?}, reference={:?}, steps={}, diverged={})",
            self.inner.controller,
            self.inner.reference_name,
            self.inner.inputs.len(),
            self.inner.diverged
        )
    }
}

/// How often a closed loop run with the GIL released looks for signals (Ctrl-C).
const SIGNAL_CHECK_PERIOD: Duration = Duration::from_millis(50);

/// A Rust controller that checks for signals before a control period when
/// [`SIGNAL_CHECK_PERIOD`] has passed since the last check: the GIL is taken back briefly for
/// `check_signals`, and a raised exception (`KeyboardInterrupt`) ends the run as a controller
/// error, the exception kept in `pending` for the caller to raise instead.
struct CheckingSignals<'a> {
    inner: &'a mut (dyn Controller + Send),
    last_check: Instant,
    pending: Option<PyErr>,
}

impl<'a> CheckingSignals<'a> {
    fn new(inner: &'a mut (dyn Controller + Send)) -> Self {
        Self {
            inner,
            last_check: Instant::now(),
            pending: None,
        }
    }
}

impl Controller for CheckingSignals<'_> {
    fn name(&self) -> String {
        self.inner.name()
    }

    fn reset(&mut self) {
        self.inner.reset();
    }

    fn control(
        &mut self,
        t: f64,
        state: &State,
        reference: &Reference,
    ) -> quadnmpc_plant::Result<Input> {
        if self.last_check.elapsed() >= SIGNAL_CHECK_PERIOD {
            self.last_check = Instant::now();
            if let Err(e) = Python::attach(|py| py.check_signals()) {
                self.pending = Some(e);
                return Err(PlantError::Controller("interrupted".into()));
            }
        }
        self.inner.control(t, state, reference)
    }

    fn last_info(&self) -> ControlInfo {
        self.inner.last_info()
    }
}

/// σ of the measurement noise: one float for every component, or 12 floats.
fn noise_arg(noise: &Bound<'_, PyAny>) -> PyResult<[f64; NX]> {
    if let Ok(sigma) = noise.extract::<f64>() {
        return Ok([sigma; NX]);
    }
    vector::<NX>(noise, "measurement_noise")
}

/// Fly ``controller`` along ``task`` in closed loop (zero-order hold, GIL released for Rust
/// controllers).
///
/// Arguments:
///     controller: a :class:`Pid`, an :class:`Nmpc`, or any callable
///         ``policy(t, state (12,), reference) -> u (4,)`` (called with the GIL held; a
///         ``reset()`` method, if present, is called first).
///     task: ``"spiral"``, ``"figure8"``, ``"hover"`` or a :class:`Reference`.
///     disturbance: external wrench schedule (default none).
///     duration: simulated time [s] (default 30, the seed's).
///     dt: control period [s] (default 0.1, the seed's).
///     initial_state: ``(12,)`` (default zeros, the seed's).
///     plant: the simulated plant (default ``Plant()``).
///     metrics: metric settings (as :meth:`SimResult.metrics`).
///     measurement_noise: σ of zero-mean Gaussian noise added at every period to the state the
///         controller measures: one float for all 12 components or 12 floats, in each
///         component's unit (m, rad, m/s, rad/s). The plant's true state (and ``states``) is
///         unaffected. Default none.
///     noise_seed: seed of the noise generator (same seed, same noise).
///
/// Returns:
///     the recorded :class:`SimResult`.
///
/// Raises:
///     InvalidReferenceError: unknown task name.
///     InvalidParameterError: bad duration, dt or metric setting.
///     ControllerError: the controller failed or is not a controller.
///     NonFiniteError: the controller returned NaN or infinity.
///     Exception: whatever a Python policy raised, unchanged.
#[pyfunction]
#[pyo3(signature = (controller, task, disturbance = None, duration = 30.0, dt = 0.1, initial_state = None, plant = None, metrics = None, measurement_noise = None, noise_seed = 0))]
#[allow(clippy::too_many_arguments)]
pub fn simulate<'py>(
    py: Python<'py>,
    controller: &Bound<'py, PyAny>,
    task: &Bound<'py, PyAny>,
    disturbance: Option<&Bound<'py, PyDisturbance>>,
    duration: f64,
    dt: f64,
    initial_state: Option<&Bound<'py, PyAny>>,
    plant: Option<&Bound<'py, PyPlant>>,
    metrics: Option<&Bound<'py, PyDict>>,
    measurement_noise: Option<&Bound<'py, PyAny>>,
    noise_seed: u64,
) -> PyResult<PySimResult> {
    let reference: Bound<'py, PyReference> = if let Ok(r) = task.cast::<PyReference>() {
        r.clone()
    } else if let Ok(name) = task.extract::<String>() {
        Bound::new(py, PyReference::from_inner(Reference::by_name(&name).py()?))?
    } else {
        return Err(Kind::InvalidReference
            .err("`task` must be \"spiral\", \"figure8\", \"hover\" or a quadnmpc.Reference"));
    };
    let mut config = SimConfig {
        duration,
        dt,
        ..SimConfig::default()
    };
    if let Some(d) = disturbance {
        config.disturbance = d.get().inner.clone();
    }
    if let Some(x0) = initial_state {
        if !x0.is_none() {
            config.initial_state = state_arg(x0)?;
        }
    }
    if let Some(noise) = measurement_noise.filter(|n| !n.is_none()) {
        config.measurement_noise = noise_arg(noise)?;
    }
    config.noise_seed = noise_seed;
    if metrics.is_some() {
        config.metrics =
            with_overrides(&config.metrics, metrics, "metric setting", Kind::NonFinite)?;
    }
    config.validate().py()?;
    let plant: Plant = plant.map(|p| p.get().inner.clone()).unwrap_or_default();
    let r_inner = reference.get().inner.clone();

    // Rust controllers run with the GIL released, checking for Ctrl-C between control periods.
    let native = |ctrl: &mut (dyn Controller + Send)| -> PyResult<PySimResult> {
        let mut checked = CheckingSignals::new(ctrl);
        let outcome = py.detach(|| plant_simulate(&plant, &mut checked, &r_inner, &config));
        if let Some(e) = checked.pending.take() {
            return Err(e);
        }
        Ok(PySimResult {
            inner: outcome.py()?,
        })
    };
    if let Ok(pid) = controller.cast::<PyPid>() {
        return native(
            &mut pid
                .try_borrow_mut()
                .map_err(|_| crate::errors::busy_err("Pid"))?
                .inner,
        );
    }
    if let Ok(nmpc) = controller.cast::<PyNmpc>() {
        return native(&mut crate::nmpc::lock(nmpc)?.inner);
    }
    if !controller.is_callable() {
        return Err(Kind::Controller.err(
            "`controller` must be a quadnmpc.Pid, a quadnmpc.Nmpc or a callable policy(t, state, reference) -> u",
        ));
    }
    let mut ctrl = PyCallableController {
        policy: controller.clone().unbind(),
        reference: reference.unbind(),
        name: policy_name(controller),
        error: None,
    };
    let outcome = py.detach(|| plant_simulate(&plant, &mut ctrl, &r_inner, &config));
    if let Some(e) = ctrl.error.take() {
        return Err(e);
    }
    Ok(PySimResult {
        inner: outcome.py()?,
    })
}
