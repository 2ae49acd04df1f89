//! A deterministic multilayer-perceptron policy: what a trained SB3 `ActorCriticPolicy` computes
//! for `predict(obs, deterministic=True)`, without torch.
//!
//! The forward pass is the one of SB3's Gaussian actor with its `VecNormalize` front end:
//!
//! 1. observation normalisation (optional): `z = clip((o − μ) / √(σ² + ε), −c, c)`, computed in
//!    float64 as NumPy does for `VecNormalize`'s float64 statistics, then rounded to float32;
//! 2. hidden layers `h ← act(W h + b)` (tanh or ReLU, SB3's `net_arch` with its
//!    `activation_fn`), then the output layer `a = W h + b` without activation (the Gaussian's
//!    mean);
//! 3. the action clipped to the action space's bounds (optional), as SB3's `predict` does for a
//!    `Box` space.
//!
//! A batch is one matrix product per layer (columns are samples; nalgebra's GEMM), split across
//! the rayon pool when it is large. Non-finite observations give non-finite actions (as in
//! torch), never a panic.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use crate::error::{EnvError, Result};

/// Activation of the hidden layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `tanh` (SB3's default for PPO's `MlpPolicy`).
    Tanh,
    /// `max(0, x)`.
    Relu,
}

impl Activation {
    /// `"tanh"` or `"relu"` (case-insensitive, as torch's `Tanh` / `ReLU` class names).
    pub fn from_name(name: &str) -> Result<Self> {
        match name.to_ascii_lowercase().as_str() {
            "tanh" => Ok(Self::Tanh),
            "relu" => Ok(Self::Relu),
            _ => Err(EnvError::InvalidConfig {
                name: "activation",
                value: name.to_string(),
                reason: "must be \"tanh\" or \"relu\"",
            }),
        }
    }

    fn apply(self, values: &mut [f32]) {
        match self {
            Self::Tanh => values.iter_mut().for_each(|v| *v = tanh(*v)),
            Self::Relu => values.iter_mut().for_each(|v| *v = v.max(0.0)),
        }
    }
}

/// `tanh` as the rational function `x·P(x²)/Q(x²)` of degree 4/4 on |x| ≤ 9 (±1 beyond), fitted
/// by iteratively reweighted least squares on the absolute error: at most 3.5e-7 from the exact
/// value over the f32 range (test `tanh_is_within_four_tenths_of_a_micro_of_exact`), i.e. a few
/// ulp near ±1, and branch-free so that a layer's activations vectorise (libm's `tanhf` is
/// scalar: it took half of a 256-256 policy's forward pass). NaN stays NaN.
#[inline]
fn tanh(x: f32) -> f32 {
    const P: [f32; 5] = [
        0.999_999_9,
        0.133_726_73,
        0.003_485_960_7,
        2.046_173_5e-5,
        1.317_062_3e-8,
    ];
    const Q: [f32; 5] = [1.0, 0.467_059_7, 0.025_839_611, 3.270_374e-4, 7.697_006e-7];
    let x = x.clamp(-9.0, 9.0);
    let s = x * x;
    let p = (((P[4] * s + P[3]) * s + P[2]) * s + P[1]) * s + P[0];
    let q = (((Q[4] * s + Q[3]) * s + Q[2]) * s + Q[1]) * s + Q[0];
    (x * p / q).clamp(-1.0, 1.0)
}

/// `VecNormalize`'s frozen observation statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalizer {
    /// Running mean μ per observation component.
    pub mean: Vec<f64>,
    /// Running variance σ² per component (≥ 0).
    pub var: Vec<f64>,
    /// ε under the square root (> 0 or 0 with every σ² > 0). SB3's default 1e-8.
    pub epsilon: f64,
    /// Clip bound c of the normalised observation (> 0). SB3's default 10.
    pub clip: f64,
}

/// A deterministic MLP policy (see the [module docs](self)).
///
/// ```
/// use nalgebra::{DMatrix, DVector};
/// use quadnmpc_env::policy::{Activation, MlpPolicy};
/// // 2 → 3 → 1: the hidden layer sums and doubles, the output takes the first unit.
/// let layers = vec![
///     (DMatrix::from_row_slice(3, 2, &[1.0, 1.0, 2.0, 0.0, 0.0, 2.0]), DVector::zeros(3)),
///     (DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]), DVector::from_element(1, 0.5)),
/// ];
/// let p = MlpPolicy::new(layers, Activation::Relu, None, None)?;
/// let a = p.forward(&DMatrix::from_column_slice(2, 2, &[1.0, 2.0, -3.0, 1.0]))?;
/// assert_eq!(a.as_slice(), &[3.5, 0.5]); // relu(1 + 2) + 0.5, relu(−3 + 1) + 0.5
/// # Ok::<(), quadnmpc_env::EnvError>(())
/// ```
#[derive(Debug, Clone)]
pub struct MlpPolicy {
    layers: Vec<(DMatrix<f32>, DVector<f32>)>,
    /// Each layer's `W` in row-major order, for the single-sample path (contiguous dot
    /// products instead of a one-column GEMM, which packs its operands first).
    rows: Vec<Vec<f32>>,
    activation: Activation,
    normalizer: Option<Normalizer>,
    /// `1 / √(σ² + ε)` per component (when normalising).
    inv_std: Vec<f64>,
    bounds: Option<(DVector<f32>, DVector<f32>)>,
}

/// Batches at least this large are split across the rayon pool.
const PARALLEL_BATCH: usize = 512;

fn invalid(name: &'static str, value: String, reason: &'static str) -> EnvError {
    EnvError::InvalidConfig {
        name,
        value,
        reason,
    }
}

impl MlpPolicy {
    /// A policy from its layers `(W, b)` (the first takes the observation; each `W` has as many
    /// columns as the previous layer has rows; the last is the output layer), the hidden
    /// activation, optional observation statistics and optional action bounds `(low, high)`.
    ///
    /// Errors ([`EnvError::Shape`] / [`EnvError::InvalidConfig`]): no layer, sizes that do not
    /// chain, non-finite weights, statistics of the wrong length or with a negative variance,
    /// bounds of the wrong length or with `low > high`.
    pub fn new(
        layers: Vec<(DMatrix<f32>, DVector<f32>)>,
        activation: Activation,
        normalizer: Option<Normalizer>,
        bounds: Option<(Vec<f32>, Vec<f32>)>,
    ) -> Result<Self> {
        let shape = |name: &'static str, expected: usize, got: usize| EnvError::Shape {
            name,
            expected: format!("{expected}"),
            got: format!("{got}"),
        };
        let Some(first) = layers.first() else {
            return Err(invalid("layers", "[]".into(), "needs at least one layer"));
        };
        let obs_dim = first.0.ncols();
        let mut width = obs_dim;
        for (w, b) in &layers {
            if w.ncols() != width {
                return Err(shape("layers.weight columns", width, w.ncols()));
            }
            if b.len() != w.nrows() {
                return Err(shape("layers.bias", w.nrows(), b.len()));
            }
            if w.nrows() == 0 {
                return Err(invalid(
                    "layers",
                    "0 rows".into(),
                    "every layer needs an output",
                ));
            }
            if !(w.iter().chain(b.iter()).all(|v| v.is_finite())) {
                return Err(invalid(
                    "layers",
                    "non-finite".into(),
                    "weights must be finite",
                ));
            }
            width = w.nrows();
        }
        let mut inv_std = Vec::new();
        if let Some(n) = &normalizer {
            if n.mean.len() != obs_dim {
                return Err(shape("obs_mean", obs_dim, n.mean.len()));
            }
            if n.var.len() != obs_dim {
                return Err(shape("obs_var", obs_dim, n.var.len()));
            }
            if !(n.epsilon.is_finite() && n.epsilon >= 0.0) {
                return Err(invalid(
                    "epsilon",
                    n.epsilon.to_string(),
                    "must be finite and >= 0",
                ));
            }
            if !(n.clip.is_finite() && n.clip > 0.0) {
                return Err(invalid(
                    "clip_obs",
                    n.clip.to_string(),
                    "must be finite and > 0",
                ));
            }
            for (m, v) in n.mean.iter().zip(&n.var) {
                if !(m.is_finite() && v.is_finite() && *v >= 0.0 && v + n.epsilon > 0.0) {
                    return Err(invalid(
                        "obs_var",
                        format!("mean {m}, var {v}"),
                        "statistics must be finite with var + epsilon > 0",
                    ));
                }
            }
            inv_std = n.var.iter().map(|v| 1.0 / (v + n.epsilon).sqrt()).collect();
        }
        let bounds = match bounds {
            None => None,
            Some((low, high)) => {
                if low.len() != width {
                    return Err(shape("low", width, low.len()));
                }
                if high.len() != width {
                    return Err(shape("high", width, high.len()));
                }
                if low
                    .iter()
                    .zip(&high)
                    .any(|(l, h)| l.is_nan() || h.is_nan() || l > h)
                {
                    return Err(invalid("low", format!("{low:?}"), "needs low <= high"));
                }
                Some((DVector::from_vec(low), DVector::from_vec(high)))
            }
        };
        let rows = layers
            .iter()
            .map(|(w, _)| w.transpose().as_slice().to_vec())
            .collect();
        Ok(Self {
            layers,
            rows,
            activation,
            normalizer,
            inv_std,
            bounds,
        })
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.layers[0].0.ncols()
    }

    /// Action size.
    pub fn action_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].0.nrows()
    }

    /// Actions `(action_dim, n)` for observations `(obs_dim, n)` (one column per sample).
    ///
    /// Errors: [`EnvError::Shape`] when `obs` has not `obs_dim` rows.
    pub fn forward(&self, obs: &DMatrix<f32>) -> Result<DMatrix<f32>> {
        if obs.nrows() != self.obs_dim() {
            return Err(EnvError::Shape {
                name: "obs",
                expected: format!("[{}, n]", self.obs_dim()),
                got: format!("[{}, {}]", obs.nrows(), obs.ncols()),
            });
        }
        let n = obs.ncols();
        if n == 1 {
            let mut out = DMatrix::zeros(self.action_dim(), 1);
            out.as_mut_slice()
                .copy_from_slice(&self.forward_one(obs.as_slice()));
            return Ok(out);
        }
        if n < PARALLEL_BATCH {
            return Ok(self.forward_block(obs.clone()));
        }
        let chunk = n.div_ceil(rayon::current_num_threads().max(1));
        let blocks: Vec<DMatrix<f32>> = (0..n)
            .step_by(chunk)
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|start| {
                let cols = chunk.min(n - start);
                self.forward_block(obs.columns(start, cols).into_owned())
            })
            .collect();
        let mut out = DMatrix::zeros(self.action_dim(), n);
        let mut start = 0;
        for b in blocks {
            out.columns_mut(start, b.ncols()).copy_from(&b);
            start += b.ncols();
        }
        Ok(out)
    }

    /// Normalise one observation in place (NaN stays NaN, like NumPy's clip).
    fn normalize(&self, o: &mut [f32]) {
        if let Some(norm) = &self.normalizer {
            for (i, v) in o.iter_mut().enumerate() {
                let z = (f64::from(*v) - norm.mean[i]) * self.inv_std[i];
                *v = z.clamp(-norm.clip, norm.clip) as f32;
            }
        }
    }

    /// Clip one action to the bounds in place (NaN stays NaN).
    fn clip_action(&self, a: &mut [f32]) {
        if let Some((low, high)) = &self.bounds {
            for (i, v) in a.iter_mut().enumerate() {
                if !v.is_nan() {
                    *v = v.clamp(low[i], high[i]);
                }
            }
        }
    }

    /// One sample: row-major dot products, eight partial sums each (they vectorise).
    fn forward_one(&self, obs: &[f32]) -> Vec<f32> {
        let mut h = obs.to_vec();
        self.normalize(&mut h);
        let last = self.layers.len() - 1;
        for (k, ((w, b), rows)) in self.layers.iter().zip(&self.rows).enumerate() {
            let cols = w.ncols();
            let mut next: Vec<f32> = rows
                .chunks_exact(cols)
                .zip(b.iter())
                .map(|(row, bias)| dot(row, &h) + bias)
                .collect();
            if k < last {
                self.activation.apply(&mut next);
            }
            h = next;
        }
        self.clip_action(&mut h);
        h
    }

    fn forward_block(&self, mut h: DMatrix<f32>) -> DMatrix<f32> {
        for mut col in h.column_iter_mut() {
            self.normalize(col.as_mut_slice());
        }
        let last = self.layers.len() - 1;
        for (k, (w, b)) in self.layers.iter().enumerate() {
            let mut next = w * &h;
            for mut col in next.column_iter_mut() {
                col += b;
            }
            if k < last {
                self.activation.apply(next.as_mut_slice());
            }
            h = next;
        }
        for mut col in h.column_iter_mut() {
            self.clip_action(col.as_mut_slice());
        }
        h
    }
}

/// `a · b` with eight partial sums (equal lengths).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy(normalize: bool, bounds: bool) -> MlpPolicy {
        let w1 = DMatrix::from_fn(5, 3, |i, j| 0.3 * i as f32 - 0.2 * j as f32 + 0.1);
        let w2 = DMatrix::from_fn(2, 5, |i, j| if (i + j) % 2 == 0 { 0.5 } else { -0.25 });
        let layers = vec![
            (w1, DVector::from_element(5, 0.05)),
            (w2, DVector::from_vec(vec![0.1, -0.1])),
        ];
        let norm = normalize.then(|| Normalizer {
            mean: vec![1.0, -1.0, 0.5],
            var: vec![4.0, 0.25, 1.0],
            epsilon: 1e-8,
            clip: 2.0,
        });
        let b = bounds.then(|| (vec![-0.2, -0.2], vec![0.2, 0.2]));
        MlpPolicy::new(layers, Activation::Tanh, norm, b).unwrap()
    }

    /// The forward pass written out by hand for one sample.
    fn by_hand(p: &MlpPolicy, o: &[f32]) -> Vec<f32> {
        let mut h: Vec<f32> = o.to_vec();
        if let Some(n) = &p.normalizer {
            for (i, v) in h.iter_mut().enumerate() {
                let z = (f64::from(*v) - n.mean[i]) / (n.var[i] + n.epsilon).sqrt();
                *v = z.clamp(-n.clip, n.clip) as f32;
            }
        }
        for (k, (w, b)) in p.layers.iter().enumerate() {
            let mut next = vec![0.0f32; w.nrows()];
            for (r, out) in next.iter_mut().enumerate() {
                let s: f32 = (0..w.ncols()).map(|c| w[(r, c)] * h[c]).sum();
                *out = s + b[r];
                if k + 1 < p.layers.len() {
                    *out = f64::from(*out).tanh() as f32;
                }
            }
            h = next;
        }
        if let Some((lo, hi)) = &p.bounds {
            for (i, v) in h.iter_mut().enumerate() {
                *v = v.clamp(lo[i], hi[i]);
            }
        }
        h
    }

    #[test]
    fn tanh_is_within_four_tenths_of_a_micro_of_exact() {
        let mut worst = 0.0f64;
        for k in -2_000_000..=2_000_000 {
            let x = k as f32 * 1e-5; // [-20, 20]
            let e = (f64::from(tanh(x)) - f64::from(x).tanh()).abs();
            worst = worst.max(e);
        }
        assert!(worst <= 4e-7, "max error {worst:e}");
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!((tanh(50.0), tanh(-50.0)), (1.0, -1.0));
        assert_eq!(tanh(f32::INFINITY), 1.0);
        assert!(tanh(f32::NAN).is_nan());
        assert_eq!(tanh(0.3), -tanh(-0.3));
    }

    #[test]
    fn forward_matches_the_written_out_pass_with_and_without_normalisation_and_bounds() {
        let obs = [[0.3f32, -2.0, 7.0], [100.0, 0.0, -0.5], [-1.0, -1.0, 0.5]];
        for (normalize, bounds) in [(false, false), (true, false), (false, true), (true, true)] {
            let p = policy(normalize, bounds);
            let x = DMatrix::from_fn(3, obs.len(), |i, j| obs[j][i]);
            let a = p.forward(&x).unwrap();
            for (j, o) in obs.iter().enumerate() {
                let want = by_hand(&p, o);
                for i in 0..2 {
                    approx::assert_relative_eq!(a[(i, j)], want[i], max_relative = 1e-5);
                }
            }
        }
        // the clip of the normalised observation and of the action both bind somewhere above
        let p = policy(true, true);
        let a = p
            .forward(&DMatrix::from_column_slice(3, 1, &[100.0, 0.0, -0.5]))
            .unwrap();
        assert!(a.iter().any(|v| v.abs() == 0.2), "{a}");
    }

    #[test]
    fn a_large_batch_split_across_threads_equals_one_sample_at_a_time() {
        let p = policy(true, false);
        let n = 3 * PARALLEL_BATCH + 7;
        let x = DMatrix::from_fn(3, n, |i, j| ((i * 31 + j * 17) % 23) as f32 / 5.0 - 2.0);
        let a = p.forward(&x).unwrap();
        for j in (0..n).step_by(97) {
            let one = p.forward(&x.columns(j, 1).into_owned()).unwrap();
            // the same sums, possibly in another order (GEMM kernels): equal to rounding
            approx::assert_relative_eq!(one.column(0), a.column(j), max_relative = 1e-6);
        }
    }

    #[test]
    fn bad_layers_statistics_bounds_and_observations_are_typed_errors() {
        let ok = || vec![(DMatrix::<f32>::zeros(2, 3), DVector::<f32>::zeros(2))];
        assert!(MlpPolicy::new(vec![], Activation::Tanh, None, None).is_err());
        let bad_chain = vec![
            (DMatrix::<f32>::zeros(2, 3), DVector::<f32>::zeros(2)),
            (DMatrix::<f32>::zeros(1, 3), DVector::<f32>::zeros(1)),
        ];
        assert!(matches!(
            MlpPolicy::new(bad_chain, Activation::Tanh, None, None),
            Err(EnvError::Shape { .. })
        ));
        let bad_bias = vec![(DMatrix::<f32>::zeros(2, 3), DVector::<f32>::zeros(3))];
        assert!(MlpPolicy::new(bad_bias, Activation::Tanh, None, None).is_err());
        let nan = vec![(
            DMatrix::<f32>::from_element(2, 3, f32::NAN),
            DVector::zeros(2),
        )];
        assert!(MlpPolicy::new(nan, Activation::Tanh, None, None).is_err());
        let norm = |var: f64| Normalizer {
            mean: vec![0.0; 3],
            var: vec![var; 3],
            epsilon: 0.0,
            clip: 10.0,
        };
        assert!(MlpPolicy::new(ok(), Activation::Tanh, Some(norm(0.0)), None).is_err());
        assert!(MlpPolicy::new(ok(), Activation::Tanh, Some(norm(-1.0)), None).is_err());
        assert!(MlpPolicy::new(ok(), Activation::Tanh, Some(norm(1.0)), None).is_ok());
        let flipped = Some((vec![1.0, 1.0], vec![0.0, 0.0]));
        assert!(MlpPolicy::new(ok(), Activation::Tanh, None, flipped).is_err());
        assert!(
            MlpPolicy::new(ok(), Activation::Tanh, None, Some((vec![0.0], vec![1.0]))).is_err()
        );
        let p = MlpPolicy::new(ok(), Activation::Tanh, None, None).unwrap();
        assert!(matches!(
            p.forward(&DMatrix::zeros(4, 1)),
            Err(EnvError::Shape { .. })
        ));
        let a = p.forward(&DMatrix::from_element(3, 1, f32::NAN)).unwrap();
        assert!(a.iter().all(|v| v.is_nan()));
        assert!(Activation::from_name("ReLU").is_ok() && Activation::from_name("gelu").is_err());
    }
}
