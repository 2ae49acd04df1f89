//! The info dicts of the envs, built from a batch's step buffers: per env (``QuadEnv``, SB3's
//! list form) and batched with Gymnasium's ``_key`` masks (``QuadVectorEnv``), at once
//! ([`info_batch`]) or key by key from a copy ([`PyInfoSnapshot`]).

use std::sync::{Arc, Mutex};

use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyList, PyString, PyTuple};
use quadnmpc_env::{DoneReason, StepView, NA, NCOST, NREWARD};
use quadnmpc_plant::NX;

use crate::convert::{fresh_rows, fresh_vec};
use crate::errors::Kind;

/// Names of the unscaled cost terms, in [`quadnmpc_env::StepBuffers::costs`] column order.
const COST_KEYS: [&str; NCOST] = [
    "cost_position",
    "cost_attitude",
    "cost_input",
    "cost",
    "clearance",
];
/// Names of the signed, scaled reward terms, in [`quadnmpc_env::StepBuffers::reward_terms`] column order.
const REWARD_KEYS: [&str; NREWARD] = [
    "reward_position",
    "reward_attitude",
    "reward_input",
    "reward_termination",
    "reward_velocity",
    "reward_alive",
];

/// The info keys and done-reason names as Python strings, made once per interpreter (an info
/// dict is built on every step: no key is re-created or re-hashed).
struct Names {
    time: Py<PyString>,
    step: Py<PyString>,
    state: Py<PyString>,
    reference: Py<PyString>,
    u: Py<PyString>,
    costs: [Py<PyString>; NCOST],
    rewards: [Py<PyString>; NREWARD],
    done_reason: Py<PyString>,
    reasons: Vec<Py<PyString>>,
    /// Every key and its Gymnasium mask key (`_key`), in [`info_batch`]'s order.
    batched: Vec<(Py<PyString>, Py<PyString>)>,
}

fn names(py: Python<'_>) -> &'static Names {
    static NAMES: PyOnceLock<Names> = PyOnceLock::new();
    NAMES.get_or_init(py, || {
        let s = |k: &str| PyString::intern(py, k).unbind();
        Names {
            time: s("time"),
            step: s("step"),
            state: s("state"),
            reference: s("reference"),
            u: s("u"),
            costs: COST_KEYS.map(s),
            rewards: REWARD_KEYS.map(s),
            done_reason: s("done_reason"),
            reasons: DoneReason::ALL.iter().map(|r| s(r.name())).collect(),
            batched: ["time", "step", "state", "reference", "u"]
                .iter()
                .chain(COST_KEYS.iter())
                .chain(REWARD_KEYS.iter())
                .chain(["done_reason"].iter())
                .map(|k| (s(k), s(&format!("_{k}"))))
                .collect(),
        }
    })
}

/// Per-env info values of row `i` (Python scalars and fresh arrays).
pub(crate) fn info_row<'py>(
    py: Python<'py>,
    b: &StepView<'_>,
    i: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let k = names(py);
    let d = PyDict::new(py);
    d.set_item(k.time.bind(py), b.times[i])?;
    d.set_item(k.step.bind(py), b.steps[i])?;
    d.set_item(
        k.state.bind(py),
        PyArray1::from_slice(py, &b.states[i * NX..(i + 1) * NX]),
    )?;
    d.set_item(
        k.reference.bind(py),
        PyArray1::from_slice(py, &b.refs[i * NX..(i + 1) * NX]),
    )?;
    d.set_item(
        k.u.bind(py),
        PyArray1::from_slice(py, &b.inputs[i * NA..(i + 1) * NA]),
    )?;
    for (j, key) in k.costs.iter().enumerate() {
        d.set_item(key.bind(py), b.costs[i * NCOST + j])?;
    }
    for (j, key) in k.rewards.iter().enumerate() {
        d.set_item(key.bind(py), b.reward_terms[i * NREWARD + j])?;
    }
    d.set_item(
        k.done_reason.bind(py),
        k.reasons[b.reasons[i] as usize].bind(py),
    )?;
    Ok(d)
}

/// Every row's info dict, as a list (the single env's infos, e.g. for SB3).
pub(crate) fn info_rows<'py>(py: Python<'py>, b: &StepView<'_>) -> PyResult<Bound<'py, PyList>> {
    let rows = (0..b.len())
        .map(|i| info_row(py, b, i))
        .collect::<PyResult<Vec<_>>>()?;
    PyList::new(py, rows)
}

/// Column `k` of a `[n, width]` buffer, with the rows outside `mask` zeroed.
fn column(v: &[f64], width: usize, k: usize, mask: Option<&[bool]>) -> Vec<f64> {
    v.chunks_exact(width)
        .enumerate()
        .map(|(i, row)| match mask {
            Some(m) if !m[i] => 0.0,
            _ => row[k],
        })
        .collect()
}

/// `v` with the rows outside `mask` zeroed (a copy).
fn masked<T: Copy + Default>(v: &[T], width: usize, mask: Option<&[bool]>) -> Vec<T> {
    let mut out = v.to_vec();
    if let Some(m) = mask {
        for (row, keep) in out.chunks_exact_mut(width).zip(m) {
            if !keep {
                row.fill(T::default());
            }
        }
    }
    out
}

/// The array of key `j` of [`info_keys`] for every row (fresh): rows outside `mask` are zero
/// (`None` for `done_reason`).
fn info_value<'py>(
    py: Python<'py>,
    b: &StepView<'_>,
    j: usize,
    mask: Option<&[bool]>,
) -> PyResult<Bound<'py, PyAny>> {
    Ok(match j {
        0 => fresh_vec(py, &masked(b.times, 1, mask))?,
        1 => {
            let steps: Vec<i64> = masked(b.steps, 1, mask)
                .into_iter()
                .map(i64::from)
                .collect();
            fresh_vec(py, &steps)?
        }
        2 => fresh_rows(py, &masked(b.states, NX, mask), NX)?.into_any(),
        3 => fresh_rows(py, &masked(b.refs, NX, mask), NX)?.into_any(),
        4 => fresh_rows(py, &masked(b.inputs, NA, mask), NA)?.into_any(),
        j if j < 5 + NCOST => fresh_vec(py, &column(b.costs, NCOST, j - 5, mask))?,
        j if j < 5 + NCOST + NREWARD => {
            fresh_vec(py, &column(b.reward_terms, NREWARD, j - 5 - NCOST, mask))?
        }
        _ => {
            let k = names(py);
            let reasons: Vec<Py<PyAny>> = b
                .reasons
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    if mask.is_none_or(|m| m[i]) {
                        k.reasons[*r as usize].clone_ref(py).into_any()
                    } else {
                        py.None()
                    }
                })
                .collect();
            PyArray1::from_vec(py, reasons).into_any()
        }
    })
}

/// The `_key` mask array of an info built over `mask` (every row without one).
fn mask_array<'py>(py: Python<'py>, n: usize, mask: Option<&[bool]>) -> Bound<'py, PyArray1<bool>> {
    match mask {
        Some(m) => PyArray1::from_slice(py, m),
        None => PyArray1::from_vec(py, vec![true; n]),
    }
}

/// Batched info arrays with Gymnasium's `_key` masks, as `SyncVectorEnv` assembles them from the
/// single envs' infos: `time` (n,) float64, `step` (n,) int64, `state` / `reference` (n, 12),
/// `u` (n, 4), the cost and reward terms (n,) float64 and `done_reason` (n,) object. Rows outside
/// `mask` are zero (`None` for `done_reason`) and masked out.
pub(crate) fn info_batch<'py>(
    py: Python<'py>,
    b: &StepView<'_>,
    mask: Option<&[bool]>,
    keys: Option<&[bool]>,
) -> PyResult<Bound<'py, PyDict>> {
    let n = b.times.len();
    let d = PyDict::new(py);
    for (j, (key, mask_key)) in names(py).batched.iter().enumerate() {
        if keys.is_some_and(|wanted| !wanted[j]) {
            continue;
        }
        d.set_item(key.bind(py), info_value(py, b, j, mask)?)?;
        d.set_item(mask_key.bind(py), mask_array(py, n, mask))?;
    }
    Ok(d)
}

/// The info fields of one step, copied out of a batch's buffers (fields no selected key reads
/// stay empty).
#[derive(Default)]
struct OwnedStep {
    times: Vec<f64>,
    steps: Vec<u32>,
    states: Vec<f64>,
    refs: Vec<f64>,
    inputs: Vec<f64>,
    costs: Vec<f64>,
    reward_terms: Vec<f64>,
    reasons: Vec<DoneReason>,
}

/// `to` holding `from` if `keep`, else empty (its allocation kept either way).
fn refill<T: Copy>(to: &mut Vec<T>, from: &[T], keep: bool) {
    to.clear();
    if keep {
        to.extend_from_slice(from);
    }
}

impl OwnedStep {
    /// Hold the fields of `b` that the keys `wanted` (all: `None`) read, in the allocations
    /// it has.
    fn fill(&mut self, b: &StepView<'_>, wanted: Option<&[bool]>) {
        let want = |j: std::ops::Range<usize>| wanted.is_none_or(|w| w[j].iter().any(|&x| x));
        // `time` is always kept: its length is the batch size.
        refill(&mut self.times, b.times, true);
        refill(&mut self.steps, b.steps, want(1..2));
        refill(&mut self.states, b.states, want(2..3));
        refill(&mut self.refs, b.refs, want(3..4));
        refill(&mut self.inputs, b.inputs, want(4..5));
        refill(&mut self.costs, b.costs, want(5..5 + NCOST));
        let rewards = 5 + NCOST..5 + NCOST + NREWARD;
        refill(&mut self.reward_terms, b.reward_terms, want(rewards));
        let reasons = 5 + NCOST + NREWARD..6 + NCOST + NREWARD;
        refill(&mut self.reasons, b.reasons, want(reasons));
    }

    fn view(&self) -> StepView<'_> {
        StepView {
            states: &self.states,
            obs: &[],
            refs: &self.refs,
            rewards: &[],
            reward_terms: &self.reward_terms,
            terminated: &[],
            truncated: &[],
            times: &self.times,
            steps: &self.steps,
            costs: &self.costs,
            inputs: &self.inputs,
            reasons: &self.reasons,
        }
    }
}

/// The copies that dropped snapshots leave for the next ones of the same batch: a step's copy
/// then lands in memory already mapped (fresh large allocations each step page-fault, by an
/// amount that depended on the heap's history in the loops we timed).
#[derive(Clone, Default)]
pub(crate) struct InfoPool(Arc<Mutex<Vec<OwnedStep>>>);

/// Copies a pool keeps: a loop holds one or two infos at a time.
const POOL_SIZE: usize = 4;

impl InfoPool {
    /// A snapshot of `b`'s rows (`mask`: the rows it covers; `wanted`: the keys it holds).
    pub(crate) fn snapshot(
        &self,
        b: &StepView<'_>,
        mask: Option<Vec<bool>>,
        wanted: Option<Vec<bool>>,
    ) -> PyInfoSnapshot {
        let mut step = self
            .0
            .lock()
            .ok()
            .and_then(|mut p| p.pop())
            .unwrap_or_default();
        step.fill(b, wanted.as_deref());
        PyInfoSnapshot {
            step,
            mask,
            wanted,
            pool: self.clone(),
        }
    }
}

/// One step's info, copied out of a batch's buffers: each key's batched array (and its
/// ``_key`` mask) is built from the copy when asked for, equal to what ``BatchEnv.infos``
/// builds at once. What ``quadnmpc.vector``'s lazy info dicts read; a copy costs a few percent
/// of building every key.
#[pyclass(name = "InfoSnapshot", module = "quadnmpc._core", frozen)]
pub struct PyInfoSnapshot {
    step: OwnedStep,
    mask: Option<Vec<bool>>,
    wanted: Option<Vec<bool>>,
    pool: InfoPool,
}

impl PyInfoSnapshot {
    fn held(&self, j: usize) -> bool {
        self.wanted.as_ref().is_none_or(|w| w[j])
    }
}

impl Drop for PyInfoSnapshot {
    fn drop(&mut self) {
        if let Ok(mut pool) = self.pool.0.lock() {
            if pool.len() < POOL_SIZE {
                pool.push(std::mem::take(&mut self.step));
            }
        }
    }
}

#[pymethods]
impl PyInfoSnapshot {
    /// The keys it holds, in ``BatchEnv.infos``' order (without their ``_key`` masks).
    #[getter]
    fn keys<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let held = names(py)
            .batched
            .iter()
            .enumerate()
            .filter(|(j, _)| self.held(*j))
            .map(|(_, (key, _))| key.bind(py).clone())
            .collect::<Vec<_>>();
        PyTuple::new(py, held)
    }

    /// Number of rows (envs).
    #[getter]
    fn num_envs(&self) -> usize {
        self.step.times.len()
    }

    /// The batched array of ``key`` (fresh on every call).
    ///
    /// Raises:
    ///     InvalidParameterError: an unknown key, or one it does not hold.
    fn value<'py>(&self, py: Python<'py>, key: &str) -> PyResult<Bound<'py, PyAny>> {
        match info_keys().iter().position(|k| *k == key) {
            Some(j) if self.held(j) => info_value(py, &self.step.view(), j, self.mask.as_deref()),
            Some(_) => Err(Kind::InvalidParameter.err(format!(
                "info key `{key}` is not held (the env's info_keys leave it out)"
            ))),
            None => Err(Kind::InvalidParameter.err(format!(
                "unknown info key `{key}`; expected some of {}",
                info_keys().join(", ")
            ))),
        }
    }

    /// The ``_key`` mask: the rows it covers (a fresh bool array).
    fn mask<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        mask_array(py, self.num_envs(), self.mask.as_deref())
    }

    fn __repr__(&self) -> String {
        format!("InfoSnapshot(num_envs={})", self.num_envs())
    }
}

/// Every key [`info_batch`] can build, in its order.
pub(crate) fn info_keys() -> Vec<&'static str> {
    ["time", "step", "state", "reference", "u"]
        .into_iter()
        .chain(COST_KEYS)
        .chain(REWARD_KEYS)
        .chain(["done_reason"])
        .collect()
}

/// The selection over [`info_keys`] of a ``keys`` argument (``None``: every key).
pub(crate) fn key_selection(keys: Option<Vec<String>>) -> PyResult<Option<Vec<bool>>> {
    let Some(keys) = keys else {
        return Ok(None);
    };
    let all = info_keys();
    let mut wanted = vec![false; all.len()];
    for key in &keys {
        match all.iter().position(|k| k == key) {
            Some(j) => wanted[j] = true,
            None => {
                return Err(Kind::InvalidParameter.err(format!(
                    "unknown info key `{key}`; expected some of {}",
                    all.join(", ")
                )))
            }
        }
    }
    Ok(Some(wanted))
}
