//! `quadnmpc._core.MlpPolicy`: the deterministic forward pass of a trained MLP policy
//! ([`quadnmpc_env::policy::MlpPolicy`]) without torch.

use nalgebra::{DMatrix, DVector};
use numpy::ndarray::{Array1, Array2};
use numpy::IntoPyArray;
use pyo3::prelude::*;
use quadnmpc_env::policy::{Activation, MlpPolicy, Normalizer};

use crate::convert::{fmt_shape, shape_err, ArrayIn};
use crate::errors::{IntoPyResult, Kind};

/// The deterministic forward pass of a trained MLP policy, in Rust (no torch): optional
/// ``VecNormalize`` statistics (``z = clip((o - mean) / sqrt(var + epsilon), -clip_obs,
/// clip_obs)``, in float64), hidden layers ``h = act(W h + b)``, a linear output layer, and
/// optional clipping to ``[low, high]`` — what SB3's ``predict(obs, deterministic=True)`` computes
/// for an MLP ``ActorCriticPolicy`` (see ``quadnmpc.train.mlp_from_sb3``). Non-finite
/// observations give non-finite actions.
///
/// Args:
///     weights: one ``(out, in)`` array per layer, the first taking the observation.
///     biases: one ``(out,)`` array per layer.
///     activation: ``"tanh"`` or ``"relu"`` (hidden layers only).
///     obs_mean, obs_var: ``(obs_dim,)`` statistics, both or neither.
///     epsilon, clip_obs: ``VecNormalize``'s.
///     low, high: ``(action_dim,)`` action bounds, both or neither.
///
/// Raises:
///     ShapeError: layer sizes that do not chain, statistics or bounds of the wrong length.
///     InvalidParameterError: non-finite weights, a negative variance, ``low > high``, an
///         unknown activation, or only one of a pair given.
#[pyclass(module = "quadnmpc._core", name = "MlpPolicy", frozen)]
pub struct PyMlpPolicy {
    inner: MlpPolicy,
}

/// Row-major `(rows, cols)` values of an array-like as a float32 matrix.
fn matrix(obj: &Bound<'_, PyAny>, name: &'static str) -> PyResult<DMatrix<f32>> {
    let a = ArrayIn::new(obj, name)?;
    let [rows, cols] = a.shape() else {
        return Err(shape_err(name, "(out, in)", a.shape()));
    };
    let (rows, cols) = (*rows, *cols);
    let v = a.values();
    Ok(DMatrix::from_fn(rows, cols, |i, j| v[i * cols + j] as f32))
}

/// A 1-D array-like of `name` as float64 values.
fn vector(obj: &Bound<'_, PyAny>, name: &'static str) -> PyResult<Vec<f64>> {
    let a = ArrayIn::new(obj, name)?;
    if a.shape().len() != 1 {
        return Err(shape_err(name, "(n,)", a.shape()));
    }
    Ok(a.values().into_owned())
}

#[pymethods]
impl PyMlpPolicy {
    #[new]
    #[pyo3(signature = (weights, biases, activation = "tanh", obs_mean = None, obs_var = None,
                        epsilon = 1e-8, clip_obs = 10.0, low = None, high = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        weights: Vec<Bound<'_, PyAny>>,
        biases: Vec<Bound<'_, PyAny>>,
        activation: &str,
        obs_mean: Option<Bound<'_, PyAny>>,
        obs_var: Option<Bound<'_, PyAny>>,
        epsilon: f64,
        clip_obs: f64,
        low: Option<Bound<'_, PyAny>>,
        high: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        if weights.len() != biases.len() {
            return Err(Kind::Shape.err(format!(
                "shape mismatch for `biases`: expected {} arrays (one per weight), got {}",
                weights.len(),
                biases.len()
            )));
        }
        let mut layers = Vec::with_capacity(weights.len());
        for (w, b) in weights.iter().zip(&biases) {
            let b = vector(b, "biases")?;
            layers.push((
                matrix(w, "weights")?,
                DVector::from_iterator(b.len(), b.iter().map(|v| *v as f32)),
            ));
        }
        let activation = Activation::from_name(activation).py()?;
        let normalizer = match (obs_mean, obs_var) {
            (None, None) => None,
            (Some(m), Some(v)) => Some(Normalizer {
                mean: vector(&m, "obs_mean")?,
                var: vector(&v, "obs_var")?,
                epsilon,
                clip: clip_obs,
            }),
            _ => {
                return Err(
                    Kind::InvalidParameter.err("`obs_mean` and `obs_var` must be given together")
                )
            }
        };
        let bounds = match (low, high) {
            (None, None) => None,
            (Some(l), Some(h)) => {
                let f32s = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<_>>();
                Some((f32s(vector(&l, "low")?), f32s(vector(&h, "high")?)))
            }
            _ => return Err(Kind::InvalidParameter.err("`low` and `high` must be given together")),
        };
        Ok(Self {
            inner: MlpPolicy::new(layers, activation, normalizer, bounds).py()?,
        })
    }

    /// Observation size.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }

    /// Action size.
    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }

    /// Float32 actions: ``(obs_dim,)`` → ``(action_dim,)``, ``(n, obs_dim)`` →
    /// ``(n, action_dim)`` (large batches on all cores, without the GIL).
    ///
    /// Raises:
    ///     ShapeError: ``obs`` is not ``(obs_dim,)`` or ``(n, obs_dim)``.
    fn __call__<'py>(
        &self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let a = ArrayIn::new(obs, "obs")?;
        let d = self.inner.obs_dim();
        let (n, single) = match a.shape() {
            [k] if *k == d => (1, true),
            [n, k] if *k == d => (*n, false),
            got => return Err(shape_err("obs", &format!("({d},) or (n, {d})"), got)),
        };
        let v = a.values();
        // Row-major (n, d) is column-major (d, n): one column per sample.
        let x = DMatrix::from_iterator(d, n, v.iter().map(|x| *x as f32));
        drop(v);
        let inner = &self.inner;
        let out = py.detach(|| inner.forward(&x)).py()?;
        let m = out.nrows();
        // Column-major (m, n) is row-major (n, m).
        let flat: Vec<f32> = out.as_slice().to_vec();
        if single {
            Ok(Array1::from_vec(flat).into_pyarray(py).into_any())
        } else {
            let arr = Array2::from_shape_vec((n, m), flat).map_err(|e| {
                Kind::Shape.err(format!("internal shape error {}: {e}", fmt_shape(&[n, m])))
            })?;
            Ok(arr.into_pyarray(py).into_any())
        }
    }

    fn __repr__(&self) -> String {
        format!(
            "MlpPolicy(obs_dim={}, action_dim={})",
            self.inner.obs_dim(),
            self.inner.action_dim()
        )
    }
}
