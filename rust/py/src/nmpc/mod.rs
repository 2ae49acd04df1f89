//! The NMPC expert: `Nmpc`, its per-solve `NmpcResult` and batch `NmpcBatchResult`.
//!
//! Settings are the `quadnmpc_nmpc::NmpcSettings` struct: a preset's values, deep-merged with the
//! keyword overrides (nested dicts for `qp`, `estimator`, `soft`), deserialized by serde — so the
//! field names, defaults and validation live only in the Rust crate.
//!
//! Every error raised here is a `quadnmpc.QuadnmpcError` subclass (or pyo3's own argument
//! parsing error, or `KeyboardInterrupt` from a solve interrupted by Ctrl-C). An `Nmpc` is one
//! control loop's state: concurrent calls on one object raise `ControllerError` (see [`lock`]).
//! `pickle` and `copy.deepcopy` carry the configuration and the full state (`NmpcState`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::time::Duration;

use nalgebra::Vector3;
use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyString, PyTuple, PyType};
use quadnmpc_nmpc::{
    label_trajectories_interruptible, solve_batch_interruptible, BatchItem, BatchReference, Nmpc,
    NmpcSettings, NmpcSolution, NmpcState, ReferenceWindow,
};
use quadnmpc_plant::sim::Controller;
use quadnmpc_plant::{QuadParams, Reference, State, Wrench, NU, NX};
use serde::{Deserialize, Serialize};

use crate::convert::{array1, shape_err, ArrayIn, Times};
use crate::disturbance::wrench_vec;
use crate::dynamics::state_arg;
use crate::errors::{nmpc_err, plant_err, Kind};
use crate::json::{numpy_item, serialize, typed, with_overrides};
use crate::params::{params_or_default, PyQuadParams};
use crate::reference::PyReference;

/// The settings of `preset` with `overrides` applied, validated.
fn settings_from(preset: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<NmpcSettings> {
    let mut base = match preset {
        "paper" => NmpcSettings::paper(),
        "tuned" => NmpcSettings::tuned(),
        other => {
            return Err(Kind::InvalidParameter.err(format!(
                "unknown preset `{other}`; expected \"paper\" or \"tuned\""
            )))
        }
    };
    // `mode="rti"` starts from the preset's RTI variant (`NmpcSettings::rti`); the other
    // overrides still apply on top of it.
    let bad = |e: PyErr| typed(e, Kind::InvalidParameter, "invalid NMPC setting");
    if let Some(d) = overrides {
        if let Some(mode) = d.get_item("mode").map_err(bad)? {
            let mode = numpy_item(&mode).unwrap_or(mode);
            if mode.extract::<String>().is_ok_and(|m| m == "rti") {
                base = base.rti();
            }
        }
    }
    let s = with_overrides(&base, overrides, "NMPC setting", Kind::NonFinite)?;
    s.validate().map_err(nmpc_err)?;
    Ok(s)
}

/// A reference argument of `solve`, owned so the GIL can be released during the solve.
enum RefArg {
    Trajectory(Reference),
    States(Vec<State>),
    Positions(Vec<Vector3<f64>>),
}

impl RefArg {
    fn window(&self) -> ReferenceWindow<'_> {
        match self {
            RefArg::Trajectory(r) => ReferenceWindow::Trajectory(r),
            RefArg::States(s) => ReferenceWindow::States(s),
            RefArg::Positions(p) => ReferenceWindow::Positions(p),
        }
    }
}

/// The horizon's reference from a `Reference`, a task name, an `(N, 3)` or `(N, 12)` array.
fn reference_arg(obj: &Bound<'_, PyAny>, horizon: usize) -> PyResult<RefArg> {
    if let Ok(r) = obj.cast::<PyReference>() {
        return Ok(RefArg::Trajectory(r.get().inner.clone()));
    }
    if let Ok(name) = obj.cast::<PyString>() {
        let name = name
            .to_str()
            .map_err(|e| typed(e, Kind::InvalidReference, "invalid task name"))?;
        return Reference::by_name(name)
            .map(RefArg::Trajectory)
            .map_err(plant_err);
    }
    let a = ArrayIn::new(obj, "reference")?;
    let v = a.finite_values()?;
    match a.shape() {
        [n, NX] if *n == horizon => Ok(RefArg::States(
            v.chunks_exact(NX).map(State::from_column_slice).collect(),
        )),
        [n, 3] if *n == horizon => Ok(RefArg::Positions(
            v.chunks_exact(3).map(Vector3::from_column_slice).collect(),
        )),
        s => Err(shape_err(
            "reference",
            &format!("a Reference, a task name, ({horizon}, 3) or ({horizon}, 12)"),
            s,
        )),
    }
}

mod result;

pub use result::{PyNmpcBatchResult, PyNmpcResult};

/// The NMPC expert: SQP (exact or Gauss-Newton Hessian, multiple shooting) whose QPs are
/// solved with a verified bound working set (a Riccati recursion, ``qp.shortcut_solver``), else
/// by Clarabel.
///
/// Arguments:
///     preset: ``"paper"`` (the seed's OCP exactly: N = 18, T = 0.1 s, Euler model,
///         Q = diag(5,5,5,1,1,1,0..), R = 0.1 I on absolute U, 0 <= U <= 100, zero attitude
///         reference) or ``"tuned"`` (see ``rust/nmpc/ABLATION.md``).
///     params: the vehicle model the controller assumes (default: the seed's table).
///     reference: default reference (a :class:`Reference` or task name) for :meth:`solve`
///         calls without one.
///     scene: obstacles the plans keep out of (a :class:`Scene`): every predicted position
///         keeps a clearance of ``soft.obstacles.margin`` (0.1 m) from the surfaces in reach
///         (``soft.obstacles.reach``, 1.5 m; at most ``soft.obstacles.slots``, 4, per stage),
///         as soft constraints linearised at each SQP iteration (one slack per stage, weights
///         ``soft.obstacles.l1_weight`` and ``l2_weight``, 1e5 and 1e4), tightened for the
///         path between the stages (``soft.obstacles.between_samples``). The reference may run
///         through the obstacles: the controller leaves it and comes back. Default None (no
///         obstacle rows at all).
///     **overrides: any field of ``quadnmpc_nmpc::NmpcSettings`` (see :attr:`settings`), e.g.
///         ``mode="rti"``, ``horizon=20``, ``q_diag=[...]``; nested settings as dicts, merged
///         into the preset's: ``qp={"max_iter": 30}``, ``estimator={"enabled": True}``.
///         NumPy scalars and 0-d arrays are read as the Python values they hold.
///         ``mode="rti"`` (see ``_NmpcMode``) starts from the preset's real-time-iteration
///         variant (``NmpcSettings::rti``: Gauss-Newton Hessian, no input trust region, QP
///         tolerances 1e-5); the other overrides apply on top of it. Solves are bounded:
///         ``max_sqp_iterations`` and ``qp.max_iter`` at most 1000, tolerances at least 1e-12
///         (``tol_step`` 1e-14). ``qp={"fail_at_iteration": k}`` is a testing hook: the QP of SQP
///         iteration ``k`` (0-based) of every solve fails as a Clarabel failure would.
///
/// Thread safety: an ``Nmpc`` is one control loop's state (warm start, plan, disturbance
/// estimate). It must not be shared between threads: any call made while :meth:`solve` or
/// :meth:`control` runs on the same object (with the GIL released) raises
/// :class:`StateError`, as does a solve started while another call holds the object.
/// Give each thread its own copy (``copy.deepcopy``). :meth:`solve_batch` reads only the
/// settings and holds the object just long enough to copy them.
///
/// Pickling: ``pickle`` and ``copy.deepcopy`` keep the configuration and the full state (plan,
/// multipliers, estimator, working set, Hessian memory, last solution), so a copy solves bit for
/// bit as the original would on the same calls.
///
/// Raises:
///     InvalidParameterError: unknown preset or setting, or a value out of its domain.
#[pyclass(name = "Nmpc", module = "quadnmpc._core")]
pub struct PyNmpc {
    pub(crate) inner: Nmpc,
    default_reference: Option<Reference>,
}

/// Message of the error raised when an `Nmpc` is used by two calls at once.
const SHARED: &str = "this Nmpc is in use by another call: an Nmpc must not be shared between \
    threads (it holds one control loop's warm start, plan and disturbance estimate); give each \
    thread its own, e.g. copy.deepcopy(nmpc)";

/// Exclusive access to the controller, or `StateError` if another call holds it.
pub(crate) fn lock<'py>(slf: &Bound<'py, PyNmpc>) -> PyResult<PyRefMut<'py, PyNmpc>> {
    slf.try_borrow_mut().map_err(|_| Kind::State.err(SHARED))
}

/// Shared access to the controller, or `StateError` if a call is running on it.
pub(crate) fn read<'py>(slf: &Bound<'py, PyNmpc>) -> PyResult<PyRef<'py, PyNmpc>> {
    slf.try_borrow().map_err(|_| Kind::State.err(SHARED))
}

/// A solve that checks for signals (Ctrl-C) between SQP iterations: the GIL is taken back
/// briefly for `check_signals`, and a raised exception (`KeyboardInterrupt`) stops the solve and
/// is returned next to its (interrupted) solution.
fn solve_checking_signals(
    nmpc: &mut Nmpc,
    x: &State,
    t: f64,
    window: ReferenceWindow<'_>,
) -> (NmpcSolution, Option<PyErr>) {
    let mut pending = None;
    let sol =
        nmpc.solve_interruptible(
            x,
            t,
            window,
            &mut || match Python::attach(|py| py.check_signals()) {
                Ok(()) => false,
                Err(e) => {
                    pending = Some(e);
                    true
                }
            },
        );
    (sol, pending)
}

/// The reference of a batch call, owned so the solve can run without the GIL.
enum OwnedBatchReference {
    Trajectory(Reference),
    Flat(Vec<f64>, bool),
}

/// The parsed arguments of a batch call (`solve_batch`, `label_trajectory*`) and the settings
/// copied out of the controller, which is released before the solve.
struct BatchArgs {
    n: usize,
    xs: Vec<f64>,
    times: Vec<f64>,
    reference: OwnedBatchReference,
    settings: NmpcSettings,
    params: QuadParams,
}

impl BatchArgs {
    fn new(
        slf: &Bound<'_, PyNmpc>,
        states: &Bound<'_, PyAny>,
        t: &Bound<'_, PyAny>,
        reference: Option<&Bound<'_, PyAny>>,
        what: &str,
    ) -> PyResult<Self> {
        let this = read(slf)?;
        let a = ArrayIn::new(states, "states")?;
        let n = match a.shape() {
            [n, NX] => *n,
            s => return Err(shape_err("states", "(n, 12)", s)),
        };
        let xs = a.values().into_owned();
        let times = match Times::new(t)? {
            Times::Scalar(t) => vec![t; n],
            Times::Many(v) if v.len() == n => v,
            Times::Many(v) => {
                return Err(shape_err("t", &format!("a float or ({n},)"), &[v.len()]))
            }
        };
        let h = this.inner.horizon();
        let owned = match reference {
            Some(r)
                if !r.is_none()
                    && r.cast::<PyReference>().is_err()
                    && r.cast::<PyString>().is_err() =>
            {
                let ra = ArrayIn::new(r, "reference")?;
                let v = ra.finite_values()?.into_owned();
                match ra.shape() {
                    [m, hh, NX] if *m == n && *hh == h => OwnedBatchReference::Flat(v, true),
                    [m, hh, 3] if *m == n && *hh == h => OwnedBatchReference::Flat(v, false),
                    s => {
                        return Err(shape_err(
                            "reference",
                            &format!("a Reference, a task name, ({n}, {h}, 3) or ({n}, {h}, 12)"),
                            s,
                        ))
                    }
                }
            }
            other => match this.resolve_reference(other)? {
                RefArg::Trajectory(r) => OwnedBatchReference::Trajectory(r),
                RefArg::States(_) | RefArg::Positions(_) => {
                    return Err(Kind::InvalidReference.err(format!(
                        "{what} takes a Reference, a task name or an (n, N, 3|12) array"
                    )))
                }
            },
        };
        Ok(Self {
            n,
            xs,
            times,
            reference: owned,
            settings: this.inner.settings().clone(),
            params: *this.inner.params(),
        })
    }

    /// Run `solve(settings, params, states, t, reference, out_u, interrupt)` with the GIL
    /// released, Ctrl-C checked every 50 ms.
    fn run<F>(self, py: Python<'_>, solve: F) -> PyResult<PyNmpcBatchResult>
    where
        F: FnOnce(
                &NmpcSettings,
                &QuadParams,
                &[f64],
                &[f64],
                BatchReference<'_>,
                &mut [f64],
                &(dyn Fn() -> bool + Sync),
            ) -> quadnmpc_nmpc::Result<Vec<BatchItem>>
            + Send,
    {
        let mut u = vec![0.0; self.n * NU];
        let (items, interrupted) = py.detach(|| {
            let br = match &self.reference {
                OwnedBatchReference::Trajectory(r) => BatchReference::Trajectory(r),
                OwnedBatchReference::Flat(v, true) => BatchReference::States(v),
                OwnedBatchReference::Flat(v, false) => BatchReference::Positions(v),
            };
            batch_checking_signals(|stop| {
                solve(
                    &self.settings,
                    &self.params,
                    &self.xs,
                    &self.times,
                    br,
                    &mut u,
                    stop,
                )
            })
        });
        if let Some(e) = interrupted {
            return Err(e);
        }
        Ok(PyNmpcBatchResult {
            u,
            items: items.map_err(nmpc_err)?,
        })
    }
}

/// `lengths`: non-negative ints summing to `n` (the rows of each trajectory).
fn trajectory_lengths(lengths: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<usize>> {
    let a = ArrayIn::new(lengths, "lengths")?;
    let [_] = a.shape() else {
        return Err(shape_err("lengths", "(k,)", a.shape()));
    };
    let mut out = Vec::with_capacity(a.shape()[0]);
    for v in a.values().iter() {
        if !(v.is_finite() && *v >= 0.0 && v.fract() == 0.0) {
            return Err(Kind::InvalidParameter
                .err(format!("lengths must be non-negative integers, got {v}")));
        }
        out.push(*v as usize);
    }
    let total: usize = out.iter().sum();
    if total != n {
        return Err(Kind::Shape.err(format!("lengths sum to {total}, but there are {n} states")));
    }
    Ok(out)
}

/// Run `batch` (given the stop flag to poll) on a helper thread while this thread checks for
/// signals every 50 ms: a raised exception (`KeyboardInterrupt`) sets the flag, and is returned
/// next to the batch's result. (Signals are only delivered to the main thread, and rayon's
/// workers never run on it, so the check cannot happen inside the solves.)
pub(crate) fn batch_checking_signals<R: Send>(
    batch: impl FnOnce(&(dyn Fn() -> bool + Sync)) -> R + Send,
) -> (R, Option<PyErr>) {
    let stop = AtomicBool::new(false);
    let mut pending = None;
    let result = std::thread::scope(|scope| {
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let flag = &stop;
        let worker = scope.spawn(move || {
            let r = batch(&|| flag.load(Ordering::Relaxed));
            let _ = done_tx.send(());
            r
        });
        loop {
            match done_rx.recv_timeout(Duration::from_millis(50)) {
                Err(RecvTimeoutError::Timeout) if pending.is_none() => {
                    if let Err(e) = Python::attach(|py| py.check_signals()) {
                        pending = Some(e);
                        stop.store(true, Ordering::Relaxed);
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Ok(()) | Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        worker.join()
    });
    match result {
        Ok(r) => (r, pending),
        // The batch core never panics on user input; if it did, re-raise it here as Rust would.
        Err(panic) => std::panic::resume_unwind(panic),
    }
}

impl PyNmpc {
    fn resolve_reference(&self, reference: Option<&Bound<'_, PyAny>>) -> PyResult<RefArg> {
        match reference {
            Some(r) if !r.is_none() => reference_arg(r, self.inner.horizon()),
            _ => self
                .default_reference
                .clone()
                .map(RefArg::Trajectory)
                .ok_or_else(|| {
                    Kind::InvalidReference
                        .err("no reference: pass one to solve() or give Nmpc(reference=...)")
                }),
        }
    }
}

/// A reference that pickles (the plant crate's `Reference` has no serde).
#[derive(Serialize, Deserialize)]
enum SavedReference {
    Spiral,
    Figure8,
    Hover {
        position: [f64; 3],
        yaw: f64,
    },
    Samples {
        times: Vec<f64>,
        positions: Vec<[f64; 3]>,
        yaw: Vec<f64>,
    },
    Offset {
        base: Box<SavedReference>,
        offset: [f64; 3],
    },
}

impl SavedReference {
    fn save(r: &Reference) -> Self {
        match r {
            Reference::Spiral => Self::Spiral,
            Reference::Figure8 => Self::Figure8,
            Reference::Hover { position, yaw } => Self::Hover {
                position: (*position).into(),
                yaw: *yaw,
            },
            Reference::Samples(s) => Self::Samples {
                times: s.times().to_vec(),
                positions: s.positions().iter().map(|p| (*p).into()).collect(),
                yaw: s.yaws().to_vec(),
            },
            Reference::Offset { base, offset } => Self::Offset {
                base: Box::new(Self::save(base)),
                offset: (*offset).into(),
            },
        }
    }

    fn load(self) -> PyResult<Reference> {
        Ok(match self {
            Self::Spiral => Reference::Spiral,
            Self::Figure8 => Reference::Figure8,
            Self::Hover { position, yaw } => Reference::hover(position.into(), yaw),
            Self::Samples {
                times,
                positions,
                yaw,
            } => Reference::from_samples(
                times,
                positions.into_iter().map(Vector3::from).collect(),
                Some(yaw),
            )
            .map_err(plant_err)?,
            Self::Offset { base, offset } => base.load()?.offset(offset.into()),
        })
    }
}

/// What `pickle` stores of an `Nmpc` (as JSON bytes).
#[derive(Serialize, Deserialize)]
struct Pickled {
    nmpc: NmpcState,
    default_reference: Option<SavedReference>,
}

#[pymethods]
impl PyNmpc {
    #[new]
    #[pyo3(signature = (preset = "paper", params = None, reference = None, scene = None, **overrides))]
    fn new(
        preset: &str,
        params: Option<&Bound<'_, PyQuadParams>>,
        reference: Option<&Bound<'_, PyAny>>,
        scene: Option<&crate::scene::PyScene>,
        overrides: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let settings = settings_from(preset, overrides)?;
        let params: QuadParams = params_or_default(params);
        let default_reference = match reference {
            Some(r) if !r.is_none() => match reference_arg(r, settings.horizon)? {
                RefArg::Trajectory(r) => Some(r),
                _ => {
                    return Err(Kind::InvalidReference
                        .err("Nmpc(reference=...) takes a Reference or a task name"))
                }
            },
            _ => None,
        };
        let inner = match scene {
            Some(s) => Nmpc::with_scene(settings, params, s.inner.clone()),
            None => Nmpc::new(settings, params),
        };
        Ok(Self {
            inner: inner.map_err(nmpc_err)?,
            default_reference,
        })
    }

    /// The scene the plans keep out of (None: built without one).
    #[getter]
    fn scene(slf: &Bound<'_, Self>) -> PyResult<Option<crate::scene::PyScene>> {
        let this = read(slf)?;
        Ok(this
            .inner
            .scene()
            .cloned()
            .map(crate::scene::PyScene::from_inner))
    }

    /// Replace the scene (e.g. for a new episode); the warm start is kept.
    ///
    /// Raises:
    ///     InvalidParameterError: the controller was built without a scene (it has no
    ///         obstacle rows; build it with ``scene=``).
    ///     StateError: another call holds the object.
    fn set_scene(slf: &Bound<'_, Self>, scene: &crate::scene::PyScene) -> PyResult<()> {
        lock(slf)?
            .inner
            .set_scene(scene.inner.clone())
            .map_err(nmpc_err)
    }

    /// Keep the plans on one side of moving planes too (vehicle–vehicle separation: the planes
    /// between this vehicle's and its neighbours' plans): ``points`` and ``normals``
    /// ``(K, N, 3)`` (or ``(K·N, 3)``), plane ``j`` at stage ``k = 1..N`` through
    /// ``points[j, k − 1]`` with that normal; a predicted position ``p`` has the clearance
    /// ``n̂·(p − a)`` from it, constrained softly like an obstacle surface's (margin, slots,
    /// reach and weights of ``soft.obstacles``). They apply to every later solve until replaced;
    /// ``K = 0`` (empty arrays) removes them. They are not pickled.
    ///
    /// Raises:
    ///     InvalidParameterError: the controller was built without a scene (build it with
    ///         ``scene=Scene()`` for planes only), or a zero normal.
    ///     ShapeError: arrays of other shapes.
    ///     NonFiniteError: NaN or infinity.
    ///     StateError: another call holds the object.
    fn set_moving_planes(
        slf: &Bound<'_, Self>,
        points: &Bound<'_, PyAny>,
        normals: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let mut this = lock(slf)?;
        let n = this.inner.horizon();
        let read = |obj: &Bound<'_, PyAny>, name: &'static str| -> PyResult<Vec<Vector3<f64>>> {
            let a = crate::convert::ArrayIn::new(obj, name)?;
            let ok = match a.shape() {
                [k, m, 3] => *m == n || *k == 0,
                [r, 3] => r % n == 0,
                [0] => true,
                _ => false,
            };
            if !ok {
                return Err(crate::convert::shape_err(
                    name,
                    &format!("(K, {n}, 3)"),
                    a.shape(),
                ));
            }
            let v = a.finite_values()?;
            Ok(v.chunks_exact(3).map(Vector3::from_column_slice).collect())
        };
        let (p, g) = (read(points, "points")?, read(normals, "normals")?);
        if p.len() != g.len() {
            return Err(Kind::Shape.err(format!(
                "points and normals must have the same shape ({} and {} rows)",
                p.len(),
                g.len()
            )));
        }
        this.inner.set_moving_planes(&p, &g).map_err(nmpc_err)
    }

    /// Solve the OCP from ``state`` ``(12,)`` at time ``t`` [s] (GIL released), warm-started
    /// from the previous solve. Ctrl-C is checked between SQP iterations.
    ///
    /// Arguments:
    ///     state: the measured state. NaN or infinity is not an error: the result is a flagged
    ///         fallback (status ``"non_finite_data"``).
    ///     t: current time [s].
    ///     reference: a :class:`Reference` or task name (sampled at ``t + T .. t + N T``), an
    ///         ``(N, 3)`` array of positions or an ``(N, 12)`` array of states; default the
    ///         constructor's ``reference``.
    ///
    /// Raises:
    ///     ShapeError: a state or reference array of the wrong shape.
    ///     NonFiniteError: a reference array with NaN or infinity.
    ///     InvalidReferenceError: no reference given and none set at construction.
    ///     StateError: another call on this object is running (see the class docs).
    ///     KeyboardInterrupt: Ctrl-C during the solve (the controller keeps the last iterate
    ///         as its plan and stays usable).
    #[pyo3(signature = (state, t, reference = None))]
    fn solve(
        slf: &Bound<'_, Self>,
        state: &Bound<'_, PyAny>,
        t: f64,
        reference: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyNmpcResult> {
        let py = slf.py();
        let mut this = lock(slf)?;
        // Non-finite states and times are the solver's to flag (status non_finite_data, fallback
        // input), never an exception: the expert must always answer.
        let a = ArrayIn::new(state, "state")?;
        a.expect_shape(&[NX])?;
        let x = State::from_column_slice(&a.values());
        let r = this.resolve_reference(reference)?;
        let inner = &mut this.inner;
        let (sol, interrupted) = py.detach(|| solve_checking_signals(inner, &x, t, r.window()));
        match interrupted {
            Some(e) => Err(e),
            None => Ok(PyNmpcResult { inner: sol }),
        }
    }

    /// Solve ``n`` independent OCPs in parallel on all cores (GIL released; Ctrl-C checked
    /// every 50 ms, raising ``KeyboardInterrupt``). Each item starts cold (no warm start, no
    /// disturbance estimate); this object's own state is untouched.
    ///
    /// Arguments:
    ///     states: ``(n, 12)``.
    ///     t: one time for all, or ``(n,)``.
    ///     reference: a :class:`Reference` or task name, or ``(n, N, 3)`` / ``(n, N, 12)``.
    ///
    /// Raises:
    ///     ShapeError: wrong shapes.
    ///     NonFiniteError: NaN or infinity in ``t`` or a reference array.
    ///     StateError: a solve on this object is running (see the class docs).
    ///     KeyboardInterrupt: Ctrl-C during the batch.
    #[pyo3(signature = (states, t, reference = None))]
    fn solve_batch(
        slf: &Bound<'_, Self>,
        states: &Bound<'_, PyAny>,
        t: &Bound<'_, PyAny>,
        reference: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyNmpcBatchResult> {
        let batch = BatchArgs::new(slf, states, t, reference, "solve_batch")?;
        batch.run(slf.py(), |settings, params, xs, times, br, u, stop| {
            solve_batch_interruptible(settings, params, xs, times, br, u, stop)
        })
    }

    /// Label the states ``(n, 12)`` of one trajectory at times ``t`` ``(n,)`` (a rollout, a
    /// stored episode), each solve warm-started from the previous state's solution shifted in
    /// time (GIL released; Ctrl-C checked every 50 ms). The labels are those of
    /// :meth:`solve_batch` to the solver's tolerance, not bit for bit: the disturbance estimate
    /// stays zero and the applied input is forgotten between states, as in a cold solve; only
    /// the initial guess carries over (``tests/test_label_trajectory.py``: first inputs within
    /// 1e-4 relative at ``tol_kkt=1e-6``). A time that does not follow the previous one (back
    /// in time, or a horizon or more ahead) starts cold. This object's own state is untouched.
    ///
    /// Arguments and errors as :meth:`solve_batch`.
    #[pyo3(signature = (states, t, reference = None))]
    fn label_trajectory(
        slf: &Bound<'_, Self>,
        states: &Bound<'_, PyAny>,
        t: &Bound<'_, PyAny>,
        reference: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyNmpcBatchResult> {
        let batch = BatchArgs::new(slf, states, t, reference, "label_trajectory")?;
        let lengths = vec![batch.n];
        batch.run(slf.py(), |settings, params, xs, times, br, u, stop| {
            label_trajectories_interruptible(settings, params, xs, times, &lengths, br, u, stop)
        })
    }

    /// :meth:`label_trajectory` for consecutive trajectories of ``lengths`` rows each (summing
    /// to ``n``; zeros allowed), in parallel across trajectories on all cores. Equal, bit for
    /// bit, to labelling each trajectory alone.
    ///
    /// Raises:
    ///     ShapeError: wrong shapes, or ``lengths`` not summing to ``n``.
    ///     InvalidParameterError: a length that is not a non-negative integer.
    ///     (and as :meth:`solve_batch`)
    #[pyo3(signature = (states, t, lengths, reference = None))]
    fn label_trajectories(
        slf: &Bound<'_, Self>,
        states: &Bound<'_, PyAny>,
        t: &Bound<'_, PyAny>,
        lengths: &Bound<'_, PyAny>,
        reference: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyNmpcBatchResult> {
        let batch = BatchArgs::new(slf, states, t, reference, "label_trajectories")?;
        let lengths = trajectory_lengths(lengths, batch.n)?;
        batch.run(slf.py(), |settings, params, xs, times, br, u, stop| {
            label_trajectories_interruptible(settings, params, xs, times, &lengths, br, u, stop)
        })
    }

    /// Forget the warm start, the previous plan and the disturbance estimate.
    fn reset(slf: &Bound<'_, Self>) -> PyResult<()> {
        lock(slf)?.inner.reset();
        Ok(())
    }

    /// The input ``(4,)`` for ``state`` at ``t`` (the policy interface of :func:`simulate`;
    /// Ctrl-C checked between SQP iterations, as :meth:`solve`).
    fn control<'py>(
        slf: &Bound<'py, Self>,
        t: f64,
        state: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyReference>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let py = slf.py();
        let mut this = lock(slf)?;
        let x = state_arg(state)?;
        let r = reference.get().inner.clone();
        let inner = &mut this.inner;
        let window = ReferenceWindow::Trajectory(&r);
        let (sol, interrupted) = py.detach(|| solve_checking_signals(inner, &x, t, window));
        match interrupted {
            Some(e) => Err(e),
            None => Ok(array1(py, sol.u.as_slice().to_vec())),
        }
    }

    /// Same as :meth:`control`.
    fn __call__<'py>(
        slf: &Bound<'py, Self>,
        t: f64,
        state: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyReference>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Self::control(slf, t, state, reference)
    }

    /// ``"nmpc-paper"``, ``"nmpc-tuned"``, ``"nmpc-paper-rti"``, ``"nmpc-tuned-rti"`` or
    /// ``"nmpc-custom"``.
    #[getter]
    fn name(slf: &Bound<'_, Self>) -> PyResult<String> {
        Ok(Controller::name(&read(slf)?.inner))
    }

    /// Prediction horizon N.
    #[getter]
    fn horizon(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(read(slf)?.inner.horizon())
    }

    /// Sampling time T [s].
    #[getter]
    fn dt(slf: &Bound<'_, Self>) -> PyResult<f64> {
        Ok(read(slf)?.inner.settings().dt)
    }

    /// Every setting (the preset with the overrides applied).
    #[getter]
    fn settings<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        serialize(slf.py(), read(slf)?.inner.settings())
    }

    /// The model parameters the controller assumes.
    #[getter]
    fn params(slf: &Bound<'_, Self>) -> PyResult<PyQuadParams> {
        Ok(PyQuadParams {
            inner: *read(slf)?.inner.params(),
        })
    }

    /// The wrench ``[F, tau]`` ``(6,)`` the prediction model uses.
    #[getter]
    fn disturbance_estimate<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let w = read(slf)?.inner.disturbance_estimate();
        Ok(array1(slf.py(), wrench_vec(&w)))
    }

    /// The estimator's input-gain factors ``[k_T, k_x, k_y, k_z]`` ``(4,)`` (thrust over mass,
    /// moments over inertia, relative to the model; all 1 unless the estimator estimates them).
    // Estimated only with `estimator.estimate_input_gains` (on in the tuned preset).
    #[getter]
    fn input_gains<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let k = read(slf)?.inner.input_gains();
        Ok(array1(slf.py(), k.to_vec()))
    }

    /// Whether the peak-aware transient weights (setting ``transient``) were on in the last
    /// solve.
    #[getter]
    fn transient_weights_on(slf: &Bound<'_, Self>) -> PyResult<bool> {
        Ok(read(slf)?.inner.transient_weights_on())
    }

    /// First stage of the last solve's OCP weighed with the transient deadline's weights
    /// (``transient.deadline_q_diag``), or None: set for ``transient.hold`` s after a confirmed
    /// jump of the force estimate, while the deadline is inside the horizon.
    #[getter]
    fn transient_deadline_stage(slf: &Bound<'_, Self>) -> PyResult<Option<usize>> {
        Ok(read(slf)?.inner.transient_deadline_stage())
    }

    /// The parameters the prediction model uses now: ``params`` with mass and inertias
    /// divided by the input-gain factors.
    #[getter]
    fn model_params(slf: &Bound<'_, Self>) -> PyResult<PyQuadParams> {
        Ok(PyQuadParams {
            inner: read(slf)?.inner.model_params(),
        })
    }

    /// Set the wrench ``(6,)`` the prediction model uses (overwritten by the estimator when
    /// offset-free tracking is on).
    ///
    /// Raises:
    ///     ShapeError: not ``(6,)``.
    ///     NonFiniteError: NaN or infinity.
    fn set_disturbance_estimate(slf: &Bound<'_, Self>, wrench: &Bound<'_, PyAny>) -> PyResult<()> {
        let w = crate::convert::vector::<6>(wrench, "wrench")?;
        lock(slf)?.inner.set_disturbance_estimate(Wrench {
            force: Vector3::new(w[0], w[1], w[2]),
            torque: Vector3::new(w[3], w[4], w[5]),
        });
        Ok(())
    }

    /// Pickle support: ``(Nmpc, (), state)``, the state being the configuration and the full
    /// solver state as bytes (used by ``copy.deepcopy`` too).
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyType>, Bound<'py, PyTuple>, Bound<'py, PyBytes>)> {
        let py = slf.py();
        let this = read(slf)?;
        let pickled = Pickled {
            nmpc: this.inner.state(),
            default_reference: this.default_reference.as_ref().map(SavedReference::save),
        };
        let bytes = serde_json::to_vec(&pickled)
            .map_err(|e| Kind::Controller.err(format!("cannot save the Nmpc's state: {e}")))?;
        Ok((slf.get_type(), PyTuple::empty(py), PyBytes::new(py, &bytes)))
    }

    /// Restore a state from :meth:`__reduce__`.
    ///
    /// Raises:
    ///     InvalidParameterError: not a state saved by ``__reduce__``, or its settings are
    ///         invalid.
    fn __setstate__(slf: &Bound<'_, Self>, state: &Bound<'_, PyAny>) -> PyResult<()> {
        let bytes = state
            .cast::<PyBytes>()
            .map_err(|_| Kind::InvalidParameter.err("Nmpc state must be bytes"))?;
        let pickled: Pickled = serde_json::from_slice(bytes.as_bytes())
            .map_err(|e| Kind::InvalidParameter.err(format!("invalid Nmpc state: {e}")))?;
        let inner = Nmpc::from_state(pickled.nmpc).map_err(nmpc_err)?;
        let default_reference = pickled
            .default_reference
            .map(SavedReference::load)
            .transpose()?;
        let mut this = lock(slf)?;
        this.inner = inner;
        this.default_reference = default_reference;
        Ok(())
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        let this = read(slf)?;
        Ok(format!(
            "Nmpc(name={:?}, horizon={}, dt={})",
            Controller::name(&this.inner),
            this.inner.horizon(),
            this.inner.settings().dt
        ))
    }
}
