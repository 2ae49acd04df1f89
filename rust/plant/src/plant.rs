//! The simulated plant: RK4 with substeps under a zero-order hold, single and batched.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::dynamics::{Input, State, Wrench, NU, NX};
use crate::error::{ensure_finite, PlantError, Result};
use crate::integrate::Integrator;
use crate::params::QuadParams;
use crate::simd::{Stepper, LANES};

/// Default number of RK4 substeps per control period.
///
/// Chosen by the accuracy study in `benchmarks/integrator_accuracy.md`
/// (`cargo run --release -p quadnmpc-plant --example integrator_accuracy`): replaying the PID's
/// 30 s figure-8 inputs open-loop at dt = 0.1 s, 8 substeps (h = 12.5 ms) is the smallest count
/// whose max position error against an RK4 reference with h = 1e-4 s is below 1e-6 m
/// (3.9e-7 m; 4 substeps give 6.2e-6 m), at about 0.6–1.3 µs per control period on the shared
/// 2-core development machine (twice the cost of 4 substeps).
pub const DEFAULT_SUBSTEPS: usize = 8;

/// Batches of at least this many plants are stepped in parallel with rayon; smaller ones on the
/// calling thread.
///
/// Chosen from `cargo bench -p quadnmpc-plant --bench plant` (`benchmarks/plant_threshold.md`):
/// on the shared 2-core machine, with the second core free, parallel stepping loses below 64
/// plants and wins by 1.2–1.3× at 64–128, 1.5× at 256 and up to 1.9× at 16384; with the second
/// core busy it still loses at 64–128 (0.9×) but not from 256 on. 256 is the smallest size that
/// won in every run. Kept with the lane kernel of [`crate::simd`] (each plant ≈ 2.7× cheaper, so
/// the crossover can only move up; with the second core busy parallel stepping loses ≤ 9 % from
/// 256 on).
pub const DEFAULT_PARALLEL_THRESHOLD: usize = 256;

/// Smallest number of plants per rayon task in [`Plant::step_batch`].
const MIN_CHUNK: usize = 16;

/// A simulated quadcopter: parameters plus integration settings.
///
/// ```
/// use quadnmpc_plant::{Plant, Input, State, Wrench};
/// let plant = Plant::default();
/// let u = Input::repeat(plant.params().hover_input());
/// let x = plant.step(&State::zeros(), &u, 0.1, &Wrench::ZERO);
/// approx::assert_abs_diff_eq!(x.norm(), 0.0, epsilon = 1e-12);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plant {
    params: QuadParams,
    /// RK4 substeps per call of [`Plant::step`].
    substeps: usize,
    /// Integration method of each substep.
    integrator: Integrator,
    /// Batch size from which [`Plant::step_batch`] runs in parallel.
    parallel_threshold: usize,
}

impl Default for Plant {
    fn default() -> Self {
        Self {
            params: QuadParams::default(),
            substeps: DEFAULT_SUBSTEPS,
            integrator: Integrator::Rk4,
            parallel_threshold: DEFAULT_PARALLEL_THRESHOLD,
        }
    }
}

impl Plant {
    /// A plant with validated parameters and `1 ≤ substeps ≤ 10000` RK4 substeps per call of
    /// [`Plant::step`].
    ///
    /// ```
    /// use quadnmpc_plant::{Plant, QuadParams};
    /// let plant = Plant::new(QuadParams { mass: 1.5, ..QuadParams::default() }, 16)?;
    /// assert_eq!(plant.substeps(), 16);
    /// approx::assert_abs_diff_eq!(plant.params().mass, 1.5, epsilon = 0.0);
    /// assert!(Plant::new(QuadParams { mass: -1.0, ..QuadParams::default() }, 16).is_err());
    /// assert!(Plant::new(QuadParams::default(), 0).is_err());
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn new(params: QuadParams, substeps: usize) -> Result<Self> {
        params.validate()?;
        if substeps == 0 || substeps > 10_000 {
            return Err(PlantError::InvalidParameter {
                name: "substeps",
                value: substeps as f64,
                reason: "must be in 1..=10000",
            });
        }
        Ok(Self {
            params,
            substeps,
            ..Self::default()
        })
    }

    /// Use `integrator` for each substep (RK4 by default).
    pub fn with_integrator(mut self, integrator: Integrator) -> Self {
        self.integrator = integrator;
        self
    }

    /// Run batches of at least `threshold` plants in parallel.
    pub fn with_parallel_threshold(mut self, threshold: usize) -> Self {
        self.parallel_threshold = threshold.max(1);
        self
    }

    /// The physical parameters.
    pub fn params(&self) -> &QuadParams {
        &self.params
    }

    /// Substeps per control period.
    pub fn substeps(&self) -> usize {
        self.substeps
    }

    /// Integration method.
    pub fn integrator(&self) -> Integrator {
        self.integrator
    }

    /// The lane kernel's settings for a call of period `dt` [s].
    fn stepper(&self, dt: f64) -> Stepper<'_> {
        Stepper {
            method: self.integrator,
            params: &self.params,
            substeps: self.substeps,
            dt,
        }
    }

    /// Advance one state by `dt` [s] with `u` and `w` held (no validation: the hot path).
    ///
    /// Runs the lane kernel of [`crate::simd`] with one used lane, so it agrees bit for bit with
    /// [`Plant::step_batch`]; it agrees with the scalar [`crate::integrate::step_substeps`] to
    /// about 1e-15 relative (`tests/simd_kernel.rs`).
    #[inline]
    pub fn step(&self, x: &State, u: &Input, dt: f64, w: &Wrench) -> State {
        let mut s: [f64; NX] = (*x).into();
        let u: [f64; NU] = (*u).into();
        self.stepper(dt).one(&mut s, &u, w);
        State::from(s)
    }

    /// Advance `n` plants in place by `dt` [s].
    ///
    /// `states` is a row-major `[n, 12]` buffer, `inputs` `[n, 4]`, `forces` an optional `[n, 3]`
    /// inertial force per plant [N]. Nothing is allocated; batches of at least the parallel
    /// threshold are split across rayon's threads. Inputs are validated first (shapes, finite
    /// `dt ≥ 0`, finite states, inputs and forces) and on error nothing is changed.
    ///
    /// Each plant gives bit-for-bit the same result as [`Plant::step`], serial or parallel.
    ///
    /// ```
    /// use quadnmpc_plant::{Input, Plant, State, Wrench};
    /// let plant = Plant::default();
    /// let hover = plant.params().hover_input();
    /// let mut states = vec![0.0; 2 * 12];
    /// states[12 + 2] = 1.0; // second plant at z = 1 m
    /// let inputs = vec![hover + 1.0; 2 * 4];
    /// plant.step_batch(&mut states, &inputs, None, 0.1)?;
    /// let single = plant.step(&State::zeros(), &Input::repeat(hover + 1.0), 0.1, &Wrench::ZERO);
    /// assert_eq!(&states[..12], single.as_slice());
    /// approx::assert_abs_diff_eq!(states[12 + 2] - 1.0, states[2], epsilon = 1e-12);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn step_batch(
        &self,
        states: &mut [f64],
        inputs: &[f64],
        forces: Option<&[f64]>,
        dt: f64,
    ) -> Result<()> {
        let n = check_batch(states, inputs, forces)?;
        if !dt.is_finite() || dt < 0.0 {
            return Err(PlantError::InvalidParameter {
                name: "dt",
                value: dt,
                reason: "must be finite and >= 0",
            });
        }
        ensure_finite("state", states)?;
        ensure_finite("u", inputs)?;
        if let Some(f) = forces {
            ensure_finite("force", f)?;
        }
        let stepper = self.stepper(dt);
        if n >= self.parallel_threshold {
            // About four chunks per thread (load balance on a shared machine), at least
            // `MIN_CHUNK` plants each (rayon's per-task overhead is ~1 µs), a whole number of
            // lane groups so that only the last chunk has padded lanes.
            let chunk = n
                .div_ceil(4 * rayon::current_num_threads().max(1))
                .max(MIN_CHUNK)
                .next_multiple_of(LANES);
            states
                .par_chunks_mut(NX * chunk)
                .enumerate()
                .for_each(|(c, block)| {
                    let (i0, m) = (c * chunk, block.len() / NX);
                    let u = &inputs[i0 * NU..(i0 + m) * NU];
                    let f = forces.map(|f| &f[i0 * 3..(i0 + m) * 3]);
                    stepper.rows(block, u, f);
                });
        } else {
            stepper.rows(states, inputs, forces);
        }
        Ok(())
    }
}

/// Validate batch buffer shapes; returns `n`.
fn check_batch(states: &[f64], inputs: &[f64], forces: Option<&[f64]>) -> Result<usize> {
    if !states.len().is_multiple_of(NX) {
        return Err(PlantError::Shape {
            name: "state",
            expected: "[n, 12]".into(),
            got: format!("{} values", states.len()),
        });
    }
    let n = states.len() / NX;
    if inputs.len() != n * NU {
        return Err(PlantError::Shape {
            name: "u",
            expected: format!("[{n}, 4]"),
            got: format!("{} values", inputs.len()),
        });
    }
    if let Some(f) = forces {
        if f.len() != n * 3 {
            return Err(PlantError::Shape {
                name: "force",
                expected: format!("[{n}, 3]"),
                got: format!("{} values", f.len()),
            });
        }
    }
    Ok(n)
}
