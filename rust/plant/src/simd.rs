//! Lane-parallel integrator behind [`Plant::step`](crate::Plant::step),
//! [`Plant::step_batch`](crate::Plant::step_batch) and the envs' physics ([`step_rows_each`]:
//! each lane with its own parameters): [`LANES`] = 4 plants stepped at once with `wide::f64x4`.
//!
//! # How lanes work
//!
//! A [`Block`] holds [`LANES`] plants in structure-of-arrays form: entry `i` of the state is one
//! `f64x4` whose lane `j` is state `i` of plant `j` (likewise the held input, force and torque).
//! The batch stepper gathers up to [`LANES`] rows of a row-major `[n, 12]` batch into a block,
//! runs [`Block::step`] (the RK4/Euler arithmetic of [`crate::integrate::step_substeps`], lane by
//! lane, on the one right-hand side of [`mod@crate::dynamics`], generic over [`Real`]) and
//! scatters the lanes back. A last group of three plants is padded by repeating its last plant
//! (finite, and discarded); a last group of one or two plants, and a single
//! [`Plant::step`](crate::Plant::step), run the same kernel on `f64x2` lanes (see [`Lane`]), at
//! half the work of a padded `f64x4`.
//!
//! # Sines and cosines
//!
//! Each dynamics evaluation needs `sin`/`cos` of `φ, θ, ψ`, which dominated the scalar kernel.
//! Here they are computed in full (`wide`'s vectorised `sin_cos`) only once per call; every later
//! stage point and substep gets them by angle addition from the substep's start,
//! `sin(a + δ) = sin a cos δ + cos a sin δ`, with `sin δ`, `cos δ` from short Taylor series of the
//! (small) increment `δ` [rad]. Lanes whose increment exceeds [`SMALL_ANGLE`] take a full
//! `sin_cos` instead.
//!
//! Every operation is lane-wise IEEE arithmetic, so a plant's result does not depend on its lane,
//! its neighbours, the lane width or how a batch is split: batch and single stepping, serial and
//! parallel, agree bit for bit. They do **not** agree bit for bit with the scalar
//! [`crate::integrate::step_substeps`] (`std`'s `sin`/`cos` at every stage); `tests/simd_kernel.rs`
//! bounds the difference: over one 0.1 s step (8 substeps) the largest deviation per entry,
//! relative to `max(|x|, 1)`, measured 1.0e-15 (RK4 and Euler, angles up to ±50 rad, rates up
//! to ±60 rad/s), asserted ≤ 1e-12.
//!
//! # Speed
//!
//! `cargo bench -p quadnmpc-plant --bench plant -- --noplot` prints the lane kernel against the
//! scalar per-plant loop it replaced, windows interleaved (`benchmarks/plant_threshold.md`). On
//! the shared 2-core development machine (baseline x86-64 build: SSE2, no FMA, so an `f64x4` is
//! two 128-bit halves), serial, median paired ratio: 2.8× at 64 plants (3.3e6 vs 1.2e6
//! plant-steps/s, one step = 8 RK4 substeps), 2.7× at 1024 and 16384, 1.2× for a single plant
//! (`f64x2`, 635 ns per `Plant::step`).
//!
//! What did not help (same table, 64 plants): `wide`'s `sin_cos` at every stage point, 1.0× (on
//! SSE2 its range reduction needs 64-bit integer compares and conversions that `wide` emulates
//! lane by lane), and 0.3× for a single plant padded into an `f64x4`; `std`'s scalar `sin`/`cos`
//! per lane at every stage with everything else vectorised, 1.24×. Without any trigonometry the
//! kernel would run at ≈ 6e6 plant-steps/s, the bound for this layout.
//!
//! Sharing the right-hand side with the scalar [`crate::dynamics::dynamics`] (generic over
//! [`Real`], replacing this module's own copy) cost nothing measurable and changed no result
//! bit: a one-off harness linking the crate before and after into one binary, windows
//! interleaved, 61 rounds, gave median after/before ratios of 1.00 for a single `Plant::step`,
//! 0.99–1.01 for `step_batch` at 3, 64, 1024 and 16384 plants and 0.98–1.00 for the scalar
//! `dynamics`, `step_substeps` and `step_jacobians` (interquartile ranges ±5–10 % around 1 on
//! the shared machine); the figures above, measured before, stand.

use std::ops::BitOr;

use wide::{f64x2, f64x4};

use crate::dynamics::{rhs, Coeffs, Held, Input, Real, State, Trig, Wrench, NU, NX, PHI};
use crate::integrate::Integrator;
use crate::params::QuadParams;

/// Plants per block (lanes of `f64x4`).
pub const LANES: usize = 4;

/// A vector of `f64` lanes, lane-wise IEEE arithmetic: [`Real`] plus the masks of the
/// angle-addition update. Implemented by `wide::f64x4` (batches) and `wide::f64x2` (a single
/// [`Plant::step`](crate::Plant::step): half the work of a padded `f64x4`). Both run the same
/// operations per lane, `sin_cos` included (`wide` uses one algorithm for both widths), so a
/// plant's result does not depend on the width.
pub trait Lane: Real + BitOr<Output = Self> {
    /// `|v|` per lane.
    fn abs(self) -> Self;
    /// Mask (all bits set) where `self > other`.
    fn gt(self, other: Self) -> Self;
    /// `t` where the mask `self` is set, else `f`.
    fn select(self, t: Self, f: Self) -> Self;
    /// True if any lane of the mask is set.
    fn any(self) -> bool;
}

macro_rules! impl_lane {
    ($t:ty) => {
        impl Real for $t {
            const ZERO: Self = <$t>::ZERO;
            #[inline(always)]
            fn splat(v: f64) -> Self {
                <$t>::splat(v)
            }
            #[inline(always)]
            fn sin_cos(self) -> (Self, Self) {
                <$t>::sin_cos(self)
            }
        }
        impl Lane for $t {
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline(always)]
            fn gt(self, other: Self) -> Self {
                <$t>::simd_gt(self, other)
            }
            #[inline(always)]
            fn select(self, t: Self, f: Self) -> Self {
                <$t>::select(self, t, f)
            }
            #[inline(always)]
            fn any(self) -> bool {
                <$t>::any(self)
            }
        }
    };
}
impl_lane!(f64x4);
impl_lane!(f64x2);

/// [`LANES`] plants in structure-of-arrays form (see the [module docs](self)).
#[derive(Debug, Clone, Copy)]
pub struct Block {
    /// State `[x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]` per lane ([m], [rad], [m/s], [rad/s]).
    pub x: [f64x4; NX],
    /// Held input `[w₁², w₂², w₃², w₄²]` per lane [rad²/s²].
    pub u: [f64x4; NU],
    /// Held external force per lane, inertial frame, z up [N].
    pub force: [f64x4; 3],
    /// Held external torque per lane, body axes [N·m].
    pub torque: [f64x4; 3],
}

impl Default for Block {
    fn default() -> Self {
        let z = f64x4::ZERO;
        Self {
            x: [z; NX],
            u: [z; NU],
            force: [z; 3],
            torque: [z; 3],
        }
    }
}

/// `sin δ`, `cos δ` by their Taylor series to `δ⁷` and `δ⁸`: the truncation error is below
/// `|δ|⁹/9! ≈ 2e-17` for `|δ| ≤` [`SMALL_ANGLE`].
#[inline(always)]
fn small_sin_cos<L: Lane>(d: L) -> (L, L) {
    let s = L::splat;
    let d2 = d * d;
    let sp = s(-1.0 / 5040.0);
    let sp = d2 * sp + s(1.0 / 120.0);
    let sp = d2 * sp + s(-1.0 / 6.0);
    let sin = d + d * (d2 * sp);
    let cp = s(1.0 / 40_320.0);
    let cp = d2 * cp + s(-1.0 / 720.0);
    let cp = d2 * cp + s(1.0 / 24.0);
    let cp = d2 * cp + s(-0.5);
    let cos = s(1.0) + d2 * cp;
    (sin, cos)
}

/// Largest angle increment [rad] handled by the angle-addition update of the sines and cosines
/// (body rates up to 10 rad/s within a stage, 5 rad/s over a substep at the default 12.5 ms);
/// larger ones take a full `sin_cos`.
pub const SMALL_ANGLE: f64 = 0.0625;

impl<L: Lane> Trig<L> {
    /// The sines and cosines at the angles of `to`, given these at the angles of `from`, by
    /// angle addition with the increments `δ = to − from`. Lanes with `|δ| >` [`SMALL_ANGLE`]
    /// (only those, so a lane never depends on its neighbours) get a full `sin_cos` instead.
    #[inline(always)]
    fn advance(&self, from: &[L; NX], to: &[L; NX]) -> Self {
        let mut out = *self;
        let mut big = L::ZERO;
        for k in 0..3 {
            let d = to[PHI + k] - from[PHI + k];
            let (sd, cd) = small_sin_cos(d);
            out.sin[k] = self.sin[k] * cd + self.cos[k] * sd;
            out.cos[k] = self.cos[k] * cd - self.sin[k] * sd;
            big = big | d.abs().gt(L::splat(SMALL_ANGLE));
        }
        if big.any() {
            let full = Self::of(to);
            for k in 0..3 {
                out.sin[k] = big.select(full.sin[k], out.sin[k]);
                out.cos[k] = big.select(full.cos[k], out.cos[k]);
            }
        }
        out
    }
}

/// `x + k·s`, entry by entry.
#[inline(always)]
fn axpy<L: Lane>(x: &[L; NX], k: &[L; NX], s: L) -> [L; NX] {
    std::array::from_fn(|i| x[i] + k[i] * s)
}

impl Block {
    /// Advance every lane by `dt` [s] in `substeps` steps of `method` (`substeps = 0` is treated
    /// as 1), input and wrench held: lane-wise the arithmetic of
    /// [`crate::integrate::step_substeps`].
    ///
    /// ```
    /// use quadnmpc_plant::simd::Block;
    /// use quadnmpc_plant::{step_substeps, Input, Integrator, QuadParams, State, Wrench};
    /// let p = QuadParams::default();
    /// let mut b = Block::default();
    /// b.x[3] = wide::f64x4::new([0.1, 0.2, -0.3, 0.4]); // roll φ [rad] of lanes 0..4
    /// b.u = [wide::f64x4::splat(p.hover_input() + 0.5); 4];
    /// b.step(Integrator::Rk4, &p, 0.1, 8);
    /// let mut x0 = State::zeros();
    /// x0[3] = 0.2;
    /// let u = Input::repeat(p.hover_input() + 0.5);
    /// let scalar = step_substeps(Integrator::Rk4, &p, &x0, &u, &Wrench::ZERO, 0.1, 8);
    /// for i in 0..12 {
    ///     approx::assert_relative_eq!(b.x[i].to_array()[1], scalar[i], max_relative = 1e-12,
    ///         epsilon = 1e-15);
    /// }
    /// ```
    pub fn step(&mut self, method: Integrator, p: &QuadParams, dt: f64, substeps: usize) {
        let w = (self.force, self.torque);
        integrate(
            method,
            &Coeffs::new(p),
            dt,
            substeps,
            &mut self.x,
            &self.u,
            &w,
        );
    }

    /// [`Block::step`] with each lane's own parameters (lane `j` of the result equals a
    /// [`Block::step`] with `params[j]` in every lane, bit for bit).
    pub fn step_each(
        &mut self,
        method: Integrator,
        params: [&QuadParams; LANES],
        dt: f64,
        substeps: usize,
    ) {
        let w = (self.force, self.torque);
        let c = Coeffs::from_lanes(params);
        integrate(method, &c, dt, substeps, &mut self.x, &self.u, &w);
    }
}

/// The lane kernel behind [`Block::step`], for any [`Lane`] width: advance `x` by `dt` [s] in
/// `substeps` steps (0 is treated as 1) with the input `u` and the wrench `w = (force [N],
/// torque [N·m])` held.
#[inline(always)]
fn integrate<L: Lane>(
    method: Integrator,
    c: &Coeffs<L>,
    dt: f64,
    substeps: usize,
    x: &mut [L; NX],
    u: &[L; NU],
    w: &([L; 3], [L; 3]),
) {
    // Thrust and moments once per call (they do not change within the step).
    let held = Held::new(c, u, w.0, w.1);
    let n = substeps.max(1);
    let h = dt / n as f64;
    let hv = L::splat(h);
    let half = L::splat(0.5 * h);
    let sixth = L::splat(h / 6.0);
    let two = L::splat(2.0);
    let mut t = Trig::of(x);
    for sub in 0..n {
        let s = &*x;
        let next = match method {
            Integrator::Euler => axpy(s, &rhs(c, s, &t, &held), hv),
            Integrator::Rk4 => {
                let k1 = rhs(c, s, &t, &held);
                let x2 = axpy(s, &k1, half);
                let k2 = rhs(c, &x2, &t.advance(s, &x2), &held);
                let x3 = axpy(s, &k2, half);
                let k3 = rhs(c, &x3, &t.advance(s, &x3), &held);
                let x4 = axpy(s, &k3, hv);
                let k4 = rhs(c, &x4, &t.advance(s, &x4), &held);
                std::array::from_fn(|i| s[i] + (k1[i] + (k2[i] + k3[i]) * two + k4[i]) * sixth)
            }
        };
        if sub + 1 < n {
            t = t.advance(s, &next);
        }
        *x = next;
    }
}

/// The integration settings of one call: method, parameters, substeps and period `dt` [s].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Stepper<'a> {
    /// Integration method of each substep.
    pub method: Integrator,
    /// Physical parameters.
    pub params: &'a QuadParams,
    /// Substeps per call (0 is treated as 1).
    pub substeps: usize,
    /// Control period [s].
    pub dt: f64,
}

impl Stepper<'_> {
    /// Step up to [`LANES`] plants stored as rows: `states` `[m, 12]`, `inputs` `[m, 4]`,
    /// `forces` `[m, 3]` inertial force [N] (or none), `m ≤ LANES`, no torque.
    fn group(&self, states: &mut [f64], inputs: &[f64], forces: Option<&[f64]>) {
        let m = states.len() / NX;
        debug_assert!((1..=LANES).contains(&m) && inputs.len() == m * NU);
        if m <= 2 {
            self.group_narrow(states, inputs, forces);
            return;
        }
        // Unused lanes repeat the last plant (finite, and discarded).
        let gather = |src: &[f64], width: usize, i: usize| {
            f64x4::new(std::array::from_fn(|j| src[j.min(m - 1) * width + i]))
        };
        let mut b = Block {
            x: std::array::from_fn(|i| gather(states, NX, i)),
            u: std::array::from_fn(|i| gather(inputs, NU, i)),
            force: match forces {
                Some(f) => std::array::from_fn(|i| gather(f, 3, i)),
                None => [f64x4::ZERO; 3],
            },
            torque: [f64x4::ZERO; 3],
        };
        b.step(self.method, self.params, self.dt, self.substeps);
        for (i, v) in b.x.iter().enumerate() {
            let a = v.to_array();
            for (j, row) in states.chunks_exact_mut(NX).enumerate() {
                row[i] = a[j];
            }
        }
    }

    /// [`Stepper::group`] for one or two plants in `f64x2` lanes (half the work of a padded
    /// `f64x4`, the same per-lane arithmetic).
    fn group_narrow(&self, states: &mut [f64], inputs: &[f64], forces: Option<&[f64]>) {
        let m = states.len() / NX;
        let gather = |src: &[f64], width: usize, i: usize| {
            f64x2::new(std::array::from_fn(|j| src[j.min(m - 1) * width + i]))
        };
        let mut x: [f64x2; NX] = std::array::from_fn(|i| gather(states, NX, i));
        let u: [f64x2; NU] = std::array::from_fn(|i| gather(inputs, NU, i));
        let force = match forces {
            Some(f) => std::array::from_fn(|i| gather(f, 3, i)),
            None => [f64x2::ZERO; 3],
        };
        let w = (force, [f64x2::ZERO; 3]);
        integrate(
            self.method,
            &Coeffs::new(self.params),
            self.dt,
            self.substeps,
            &mut x,
            &u,
            &w,
        );
        for (i, v) in x.iter().enumerate() {
            let a = v.to_array();
            for (j, row) in states.chunks_exact_mut(NX).enumerate() {
                row[i] = a[j];
            }
        }
    }

    /// Step `n` plants stored as rows (`states` `[n, 12]`, `inputs` `[n, 4]`, `forces` `[n, 3]`
    /// [N] or none) in groups of [`LANES`], on the calling thread.
    pub(crate) fn rows(&self, states: &mut [f64], inputs: &[f64], forces: Option<&[f64]>) {
        for (g, rows) in states.chunks_mut(NX * LANES).enumerate() {
            let m = rows.len() / NX;
            let i0 = g * LANES;
            let u = &inputs[i0 * NU..(i0 + m) * NU];
            let f = forces.map(|f| &f[i0 * 3..(i0 + m) * 3]);
            self.group(rows, u, f);
        }
    }

    /// A single plant as one used lane of an `f64x2` (the same per-lane arithmetic as a
    /// [`Block`], at half the work of a padded `f64x4`).
    pub(crate) fn one(&self, x: &mut [f64; NX], u: &[f64; NU], w: &Wrench) {
        let s = f64x2::splat;
        let mut xl: [f64x2; NX] = x.map(s);
        let ul: [f64x2; NU] = u.map(s);
        let wl = (
            [w.force[0], w.force[1], w.force[2]].map(s),
            [w.torque[0], w.torque[1], w.torque[2]].map(s),
        );
        integrate(
            self.method,
            &Coeffs::new(self.params),
            self.dt,
            self.substeps,
            &mut xl,
            &ul,
            &wl,
        );
        for (v, l) in x.iter_mut().zip(&xl) {
            *v = l.to_array()[0];
        }
    }
}

/// Advance `m ≤` [`LANES`] plants stored as rows in one group of lanes, each with its own
/// parameters: `states` `[m, 12]`, `inputs` `[m, 4]` [rad²/s²], `forces` `[m, 3]` inertial force
/// [N] (no torque), `params` `m` entries; `substeps = 0` is treated as 1. Each row ends bit for
/// bit as [`step_one`] with its own parameters would leave it (lanes do not interact).
///
/// ```
/// use quadnmpc_plant::{simd, Input, Integrator, QuadParams, State, Wrench};
/// let (a, b) = (QuadParams::default(), QuadParams { mass: 0.6, ..QuadParams::default() });
/// let mut rows = vec![0.0; 2 * 12];
/// let inputs = vec![a.hover_input() + 1.0; 2 * 4];
/// simd::step_rows_each(Integrator::Rk4, &[&a, &b], &mut rows, &inputs, &[0.0; 6], 0.1, 4);
/// let u = Input::repeat(a.hover_input() + 1.0);
/// let one = simd::step_one(Integrator::Rk4, &b, &State::zeros(), &u, &Wrench::ZERO, 0.1, 4);
/// assert_eq!(&rows[12..], one.as_slice());
/// ```
///
/// # Panics
///
/// If `m` is 0 or above [`LANES`], or a buffer's length is not `m` rows.
pub fn step_rows_each(
    method: Integrator,
    params: &[&QuadParams],
    states: &mut [f64],
    inputs: &[f64],
    forces: &[f64],
    dt: f64,
    substeps: usize,
) {
    let m = params.len();
    assert!(
        (1..=LANES).contains(&m)
            && states.len() == m * NX
            && inputs.len() == m * NU
            && forces.len() == m * 3,
        "step_rows_each: {m} plants with {} / {} / {} entries",
        states.len(),
        inputs.len(),
        forces.len()
    );
    // Unused lanes repeat the last plant (finite, and discarded).
    let gather = |src: &[f64], width: usize, i: usize| {
        f64x4::new(std::array::from_fn(|j| src[j.min(m - 1) * width + i]))
    };
    let mut b = Block {
        x: std::array::from_fn(|i| gather(states, NX, i)),
        u: std::array::from_fn(|i| gather(inputs, NU, i)),
        force: std::array::from_fn(|i| gather(forces, 3, i)),
        torque: [f64x4::ZERO; 3],
    };
    b.step_each(
        method,
        std::array::from_fn(|j| params[j.min(m - 1)]),
        dt,
        substeps,
    );
    for (i, v) in b.x.iter().enumerate() {
        let a = v.to_array();
        for (j, row) in states.chunks_exact_mut(NX).enumerate() {
            row[i] = a[j];
        }
    }
}

/// Advance one state `x` by `dt` [s] in `substeps` steps of `method` (0 is treated as 1), input
/// `u` and wrench `w` held, on the lane kernel with one used lane: bit for bit
/// [`Plant::step`](crate::Plant::step) with the same settings, without a [`Plant`](crate::Plant)
/// (per-call parameters, e.g. each env's randomized ones).
///
/// ```
/// use quadnmpc_plant::{simd, Input, Integrator, Plant, QuadParams, State, Wrench};
/// let p = QuadParams { mass: 0.6, ..QuadParams::default() };
/// let u = Input::repeat(p.hover_input() + 2.0);
/// let x = simd::step_one(Integrator::Rk4, &p, &State::zeros(), &u, &Wrench::ZERO, 0.1, 4);
/// let plant = Plant::new(p, 4)?.with_integrator(Integrator::Rk4);
/// assert_eq!(x, plant.step(&State::zeros(), &u, 0.1, &Wrench::ZERO));
/// # Ok::<(), quadnmpc_plant::PlantError>(())
/// ```
#[inline]
pub fn step_one(
    method: Integrator,
    p: &QuadParams,
    x: &State,
    u: &Input,
    w: &Wrench,
    dt: f64,
    substeps: usize,
) -> State {
    let mut s: [f64; NX] = (*x).into();
    let u: [f64; NU] = (*u).into();
    Stepper {
        method,
        params: p,
        substeps,
        dt,
    }
    .one(&mut s, &u, w);
    State::from(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{dynamics, Input, State};

    /// The shared right-hand side on `f64x4` lanes equals, lane by lane and bit for bit, the
    /// `f64` evaluation of [`dynamics`] when both are given `std`'s sines and cosines (no
    /// contraction or reordering differs between the two instantiations).
    #[test]
    fn lane_rhs_equals_scalar_rhs_bit_for_bit() {
        let p = QuadParams {
            mass: 1.7,
            ixx: 0.9,
            ..QuadParams::default()
        };
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 6.0 - 3.0
        };
        for _ in 0..200 {
            let xs: [State; LANES] = std::array::from_fn(|_| State::from_fn(|_, _| rnd()));
            let us: [Input; LANES] = std::array::from_fn(|_| Input::from_fn(|_, _| 5.0 + rnd()));
            let ws: [Wrench; LANES] = std::array::from_fn(|_| Wrench {
                force: std::array::from_fn(|_| rnd()).into(),
                torque: std::array::from_fn(|_| rnd()).into(),
            });
            let lanes = |f: &dyn Fn(usize) -> f64| f64x4::new(std::array::from_fn(f));
            let x: [f64x4; NX] = std::array::from_fn(|i| lanes(&|j| xs[j][i]));
            let u: [f64x4; NU] = std::array::from_fn(|i| lanes(&|j| us[j][i]));
            let force = std::array::from_fn(|i| lanes(&|j| ws[j].force[i]));
            let torque = std::array::from_fn(|i| lanes(&|j| ws[j].torque[i]));
            let sc: [[(f64, f64); 3]; LANES] =
                std::array::from_fn(|j| std::array::from_fn(|k| xs[j][PHI + k].sin_cos()));
            let trig = Trig {
                sin: std::array::from_fn(|k| lanes(&|j| sc[j][k].0)),
                cos: std::array::from_fn(|k| lanes(&|j| sc[j][k].1)),
            };
            let c = Coeffs::new(&p);
            let out = rhs(&c, &x, &trig, &Held::new(&c, &u, force, torque));
            for j in 0..LANES {
                let want = dynamics(&p, &xs[j], &us[j], &ws[j]);
                for i in 0..NX {
                    assert_eq!(out[i].to_array()[j].to_bits(), want[i].to_bits(), "{i} {j}");
                }
            }
        }
    }
}
