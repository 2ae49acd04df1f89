//! Discretisation of the continuous dynamics: explicit Euler (the seed's) and classic RK4, with a
//! zero-order hold on the input and the wrench over the step, and the Jacobians of both maps.

use nalgebra::{SMatrix, Vector3};
use serde::{Deserialize, Serialize};

use crate::dynamics::{
    dynamics, dynamics_with_jacobians, Input, InputJacobian, State, StateJacobian, Wrench, NU, NX,
    PHI,
};
use crate::params::QuadParams;

/// One-step integration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    /// Explicit Euler `X⁺ = X + h·f(X, U)`: the seed's discretisation (first order).
    Euler,
    /// Classic fourth-order Runge–Kutta.
    #[default]
    Rk4,
}

impl Integrator {
    /// Parse `"euler"` or `"rk4"` (case-insensitive).
    pub fn parse(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "euler" => Some(Self::Euler),
            "rk4" => Some(Self::Rk4),
            _ => None,
        }
    }

    /// Lower-case name, the inverse of [`Integrator::parse`].
    pub fn name(&self) -> &'static str {
        match self {
            Self::Euler => "euler",
            Self::Rk4 => "rk4",
        }
    }
}

/// One step of length `h` [s] with `u` and `w` held constant.
///
/// ```
/// use quadnmpc_plant::{step, Input, Integrator, QuadParams, State, Wrench};
/// let p = QuadParams::default();
/// // One newton of extra thrust: z̈ = 4/m, exact for both methods in one step from rest.
/// let u = Input::repeat(p.hover_input() + 1.0);
/// let x = step(Integrator::Rk4, &p, &State::zeros(), &u, &Wrench::ZERO, 0.1);
/// approx::assert_abs_diff_eq!(x[2], 0.5 * (4.0 / p.mass) * 0.01, epsilon = 1e-12);
/// approx::assert_abs_diff_eq!(x[8], (4.0 / p.mass) * 0.1, epsilon = 1e-12);
/// ```
#[inline]
pub fn step(method: Integrator, p: &QuadParams, x: &State, u: &Input, w: &Wrench, h: f64) -> State {
    match method {
        Integrator::Euler => x + dynamics(p, x, u, w) * h,
        Integrator::Rk4 => {
            let k1 = dynamics(p, x, u, w);
            let k2 = dynamics(p, &(x + k1 * (0.5 * h)), u, w);
            let k3 = dynamics(p, &(x + k2 * (0.5 * h)), u, w);
            let k4 = dynamics(p, &(x + k3 * h), u, w);
            x + (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0)
        }
    }
}

/// `substeps` steps of length `dt / substeps` (zero-order hold on `u`, `w` over `dt`);
/// `substeps = 0` is treated as 1.
///
/// ```
/// use quadnmpc_plant::{step, step_substeps, Input, Integrator, QuadParams, State, Wrench};
/// let p = QuadParams::default();
/// let u = Input::new(6.0, 4.0, 5.0, 5.5);
/// let w = Wrench::ZERO;
/// let x0 = State::zeros();
/// let two = step_substeps(Integrator::Rk4, &p, &x0, &u, &w, 0.1, 2);
/// let by_hand = step(Integrator::Rk4, &p, &step(Integrator::Rk4, &p, &x0, &u, &w, 0.05), &u, &w, 0.05);
/// approx::assert_abs_diff_eq!(two, by_hand, epsilon = 1e-15);
/// ```
#[inline]
pub fn step_substeps(
    method: Integrator,
    p: &QuadParams,
    x: &State,
    u: &Input,
    w: &Wrench,
    dt: f64,
    substeps: usize,
) -> State {
    let n = substeps.max(1);
    let h = dt / n as f64;
    let mut s = *x;
    for _ in 0..n {
        s = step(method, p, &s, u, w, h);
    }
    s
}

/// One step together with its Jacobians `(X⁺, ∂X⁺/∂X, ∂X⁺/∂U)`.
///
/// ```
/// use quadnmpc_plant::{step_jacobians, Input, Integrator, QuadParams, State, Wrench};
/// let p = QuadParams::default();
/// let (xn, a, b) = step_jacobians(Integrator::Euler, &p, &State::zeros(),
///     &Input::repeat(p.hover_input() + 1.0), &Wrench::ZERO, 0.1);
/// approx::assert_abs_diff_eq!(xn[8], 0.1 * 4.0 / p.mass, epsilon = 1e-12);
/// approx::assert_abs_diff_eq!(a[(0, 6)], 0.1, epsilon = 1e-15);
/// approx::assert_abs_diff_eq!(b[(8, 0)], 0.1 / p.mass, epsilon = 1e-15);
/// ```
pub fn step_jacobians(
    method: Integrator,
    p: &QuadParams,
    x: &State,
    u: &Input,
    w: &Wrench,
    h: f64,
) -> (State, StateJacobian, InputJacobian) {
    let eye = StateJacobian::identity();
    match method {
        Integrator::Euler => {
            let (f, a, b) = dynamics_with_jacobians(p, x, u, w);
            (x + f * h, eye + a.dense() * h, b * h)
        }
        Integrator::Rk4 => {
            let (k1, a1, b1) = dynamics_with_jacobians(p, x, u, w);
            let x2 = x + k1 * (0.5 * h);
            let (k2, a2, b2) = dynamics_with_jacobians(p, &x2, u, w);
            let x3 = x + k2 * (0.5 * h);
            let (k3, a3, b3) = dynamics_with_jacobians(p, &x3, u, w);
            let x4 = x + k3 * h;
            let (k4, a4, b4) = dynamics_with_jacobians(p, &x4, u, w);

            // dk_i/dX and dk_i/dU by the chain rule through the stage points
            // (dk_{i+1}/dX = a_{i+1} (I + c_i dk_i/dX), with a_i's block structure), as one
            // tangent `[dk_i/dX without the position columns, dk_i/dU]`: no force depends on
            // the position, so those columns of every dk_i/dX are zero.
            let dk1 = a1.tangent(&b1);
            let dk2 = a2.tangent(&b2) + a2.mul(&dk1) * (0.5 * h);
            let dk3 = a3.tangent(&b3) + a3.mul(&dk2) * (0.5 * h);
            let dk4 = a4.tangent(&b4) + a4.mul(&dk3) * h;

            let c = h / 6.0;
            let xn = x + (k1 + (k2 + k3) * 2.0 + k4) * c;
            let sum = (dk1 + (dk2 + dk3) * 2.0 + dk4) * c;
            let mut ax = eye;
            let mut moving = ax.fixed_columns_mut::<{ NX - PHI }>(PHI);
            moving += sum.fixed_columns::<{ NX - PHI }>(0);
            let bu = sum.fixed_columns::<NU>(NX - PHI).into_owned();
            (xn, ax, bu)
        }
    }
}

/// [`step_substeps`] together with its Jacobians `(X⁺, ∂X⁺/∂X, ∂X⁺/∂U)`, chained over the
/// substeps.
///
/// ```
/// use quadnmpc_plant::{step_substeps, step_substeps_jacobians, Input, Integrator, QuadParams,
///     State, Wrench};
/// let p = QuadParams::default();
/// let (x, u, w) = (State::zeros(), Input::new(6.0, 4.0, 5.0, 5.5), Wrench::ZERO);
/// let (xn, _a, b) = step_substeps_jacobians(Integrator::Rk4, &p, &x, &u, &w, 0.1, 4);
/// approx::assert_abs_diff_eq!(xn, step_substeps(Integrator::Rk4, &p, &x, &u, &w, 0.1, 4),
///     epsilon = 1e-14);
/// // ∂ż⁺/∂U₁ at zero attitude is α·dt/m (thrust acts along +z for the whole step).
/// approx::assert_abs_diff_eq!(b[(8, 0)], 0.1 / p.mass, epsilon = 1e-3);
/// ```
pub fn step_substeps_jacobians(
    method: Integrator,
    p: &QuadParams,
    x: &State,
    u: &Input,
    w: &Wrench,
    dt: f64,
    substeps: usize,
) -> (State, StateJacobian, InputJacobian) {
    let n = substeps.max(1);
    let h = dt / n as f64;
    let (mut s, mut ax, mut bu) = step_jacobians(method, p, x, u, w, h);
    for _ in 1..n {
        let (s2, a2, b2) = step_jacobians(method, p, &s, u, w, h);
        bu = a2 * bu + b2;
        ax = a2 * ax;
        s = s2;
    }
    (s, ax, bu)
}

/// One step together with the vector–Jacobian products of its Jacobians with `ybar`:
/// `(X⁺, (∂X⁺/∂X)ᵀ ȳ, (∂X⁺/∂U)ᵀ ȳ)`, by reverse accumulation through the stages — the products
/// without the Jacobians (a fraction of [`step_jacobians`]' work: no matrix–matrix products).
/// `X⁺` is [`step`]'s, bit for bit.
///
/// ```
/// use quadnmpc_plant::{step, step_jacobians, step_vjp, Input, Integrator, QuadParams, State,
///     Wrench};
/// let p = QuadParams::default();
/// let (x, u, w) = (State::from_fn(|i, _| 0.1 * i as f64), Input::repeat(30.0), Wrench::ZERO);
/// let ybar = State::from_fn(|i, _| 1.0 - 0.2 * i as f64);
/// let (xn, gx, gu) = step_vjp(Integrator::Rk4, &p, &x, &u, &w, 0.1, &ybar);
/// let (_, a, b) = step_jacobians(Integrator::Rk4, &p, &x, &u, &w, 0.1);
/// assert_eq!(xn, step(Integrator::Rk4, &p, &x, &u, &w, 0.1));
/// approx::assert_relative_eq!(gx, a.tr_mul(&ybar), epsilon = 1e-12);
/// approx::assert_relative_eq!(gu, b.tr_mul(&ybar), epsilon = 1e-12);
/// ```
pub fn step_vjp(
    method: Integrator,
    p: &QuadParams,
    x: &State,
    u: &Input,
    w: &Wrench,
    h: f64,
    ybar: &State,
) -> (State, State, Input) {
    match method {
        Integrator::Euler => {
            let (f, a, b) = dynamics_with_jacobians(p, x, u, w);
            let xbar = ybar + a.tr_mul_vec(ybar) * h;
            (x + f * h, xbar, b.tr_mul(ybar) * h)
        }
        Integrator::Rk4 => {
            let (k1, a1, b1) = dynamics_with_jacobians(p, x, u, w);
            let (k2, a2, b2) = dynamics_with_jacobians(p, &(x + k1 * (0.5 * h)), u, w);
            let (k3, a3, b3) = dynamics_with_jacobians(p, &(x + k2 * (0.5 * h)), u, w);
            let (k4, a4, b4) = dynamics_with_jacobians(p, &(x + k3 * h), u, w);
            let c = h / 6.0;
            let xn = x + (k1 + (k2 + k3) * 2.0 + k4) * c;
            // Adjoints of the stage derivatives k̄_i, from the last stage back: each stage point
            // `x + c_i k_{i−1}` passes its adjoint `a_iᵀ k̄_i` to X and, scaled by `c_i`, to
            // `k̄_{i−1}`.
            let kbar4 = ybar * c;
            let s4 = a4.tr_mul_vec(&kbar4);
            let kbar3 = ybar * (2.0 * c) + s4 * h;
            let s3 = a3.tr_mul_vec(&kbar3);
            let kbar2 = ybar * (2.0 * c) + s3 * (0.5 * h);
            let s2 = a2.tr_mul_vec(&kbar2);
            let kbar1 = ybar * c + s2 * (0.5 * h);
            let s1 = a1.tr_mul_vec(&kbar1);
            let xbar = ybar + s1 + s2 + s3 + s4;
            let ubar =
                b1.tr_mul(&kbar1) + b2.tr_mul(&kbar2) + b3.tr_mul(&kbar3) + b4.tr_mul(&kbar4);
            (xn, xbar, ubar)
        }
    }
}

/// [`step_substeps`] together with the vector–Jacobian products of its Jacobians with `ybar`
/// (see [`step_vjp`]), accumulated backwards over the substeps: `(X⁺, (∂X⁺/∂X)ᵀ ȳ,
/// (∂X⁺/∂U)ᵀ ȳ)`. `X⁺` is [`step_substeps`]' bit for bit.
///
/// ```
/// use quadnmpc_plant::{step_substeps, step_substeps_jacobians, step_substeps_vjp, Input,
///     Integrator, QuadParams, State, Wrench};
/// let p = QuadParams::default();
/// let (x, u, w) = (State::from_fn(|i, _| 0.1 * i as f64), Input::repeat(30.0), Wrench::ZERO);
/// let ybar = State::from_fn(|i, _| 1.0 - 0.2 * i as f64);
/// let (xn, gx, gu) = step_substeps_vjp(Integrator::Rk4, &p, &x, &u, &w, 0.1, 3, &ybar);
/// let (_, a, b) = step_substeps_jacobians(Integrator::Rk4, &p, &x, &u, &w, 0.1, 3);
/// assert_eq!(xn, step_substeps(Integrator::Rk4, &p, &x, &u, &w, 0.1, 3));
/// approx::assert_relative_eq!(gx, a.tr_mul(&ybar), epsilon = 1e-12);
/// approx::assert_relative_eq!(gu, b.tr_mul(&ybar), epsilon = 1e-12);
/// ```
#[allow(clippy::too_many_arguments)]
pub fn step_substeps_vjp(
    method: Integrator,
    p: &QuadParams,
    x: &State,
    u: &Input,
    w: &Wrench,
    dt: f64,
    substeps: usize,
    ybar: &State,
) -> (State, State, Input) {
    let n = substeps.max(1);
    let h = dt / n as f64;
    if n == 1 {
        return step_vjp(method, p, x, u, w, h, ybar);
    }
    // The substeps' start points forward, then the products backwards through them.
    let mut starts = Vec::with_capacity(n);
    let mut s = *x;
    for _ in 0..n {
        starts.push(s);
        s = step(method, p, &s, u, w, h);
    }
    let (mut xbar, mut ubar) = (*ybar, Input::zeros());
    for start in starts.iter().rev() {
        let (_, gx, gu) = step_vjp(method, p, start, u, w, h, &xbar);
        xbar = gx;
        ubar += gu;
    }
    (s, xbar, ubar)
}

/// Whether `a` has the structure every step Jacobian `∂X⁺/∂X` of the seed's model has, for any
/// integrator, substeps, parameters, state, input and wrench: in 3 × 3 blocks over
/// (position, angles, velocity, rates),
///
/// ```text
/// [ I  ·  D  · ]      I: identity, D: diagonal, 0: zero,
/// [ 0  I  0  · ]      ·: any
/// [ 0  ·  I  · ]
/// [ 0  0  0  · ]
/// ```
///
/// (nothing depends on the position; the angles only on themselves and the rates; the velocity
/// not on itself beyond the identity; the rates only on the rates). [`step_jacobian_mul`] and
/// [`step_jacobian_tr_mul`] use it.
///
/// ```
/// use quadnmpc_plant::{has_step_jacobian_structure, step_jacobians, Input, Integrator,
///     QuadParams, State, StateJacobian, Wrench};
/// let p = QuadParams::default();
/// let x = State::from_fn(|i, _| 0.1 * i as f64);
/// let (_, a, _) = step_jacobians(Integrator::Rk4, &p, &x, &Input::repeat(30.0), &Wrench::ZERO, 0.1);
/// assert!(has_step_jacobian_structure(&a));
/// assert!(!has_step_jacobian_structure(&StateJacobian::from_element(1.0)));
/// ```
pub fn has_step_jacobian_structure(a: &StateJacobian) -> bool {
    let block = |i: usize, j: usize| a.fixed_view::<3, 3>(3 * i, 3 * j).into_owned();
    let eye = nalgebra::Matrix3::<f64>::identity();
    let zero = nalgebra::Matrix3::<f64>::zeros();
    let d = block(0, 2);
    block(0, 0) == eye
        && d == nalgebra::Matrix3::from_diagonal(&d.diagonal())
        && block(1, 1) == eye
        && block(2, 2) == eye
        && [(1, 0), (1, 2), (2, 0), (3, 0), (3, 1), (3, 2)]
            .iter()
            .all(|&(i, j)| block(i, j) == zero)
}

/// `a · m` for a step Jacobian `a` (see [`has_step_jacobian_structure`], which `a` must
/// satisfy: the known blocks are not read), at about half the dense cost.
///
/// ```
/// use nalgebra::SMatrix;
/// use quadnmpc_plant::{step_jacobian_mul, step_jacobians, Input, Integrator, QuadParams,
///     State, Wrench};
/// let p = QuadParams::default();
/// let x = State::from_fn(|i, _| 0.1 * i as f64);
/// let (_, a, _) = step_jacobians(Integrator::Rk4, &p, &x, &Input::repeat(30.0), &Wrench::ZERO, 0.1);
/// let m = SMatrix::<f64, 12, 4>::from_fn(|i, j| (i + 2 * j) as f64);
/// approx::assert_relative_eq!(step_jacobian_mul(&a, &m), a * m, epsilon = 1e-12);
/// ```
#[inline]
pub fn step_jacobian_mul<const C: usize>(
    a: &StateJacobian,
    m: &SMatrix<f64, NX, C>,
) -> SMatrix<f64, NX, C> {
    let b = |i: usize, j: usize| a.fixed_view::<3, 3>(3 * i, 3 * j);
    let mr = |i: usize| m.fixed_rows::<3>(3 * i);
    let mut out = SMatrix::<f64, NX, C>::zeros();
    let d = Vector3::new(a[(0, 6)], a[(1, 7)], a[(2, 8)]);
    let dm = SMatrix::<f64, 3, C>::from_fn(|r, c| d[r] * m[(6 + r, c)]);
    out.fixed_rows_mut::<3>(0)
        .copy_from(&(mr(0) + b(0, 1) * mr(1) + dm + b(0, 3) * mr(3)));
    out.fixed_rows_mut::<3>(3)
        .copy_from(&(mr(1) + b(1, 3) * mr(3)));
    out.fixed_rows_mut::<3>(6)
        .copy_from(&(b(2, 1) * mr(1) + mr(2) + b(2, 3) * mr(3)));
    out.fixed_rows_mut::<3>(9).copy_from(&(b(3, 3) * mr(3)));
    out
}

/// `aᵀ · m` for a step Jacobian `a` (see [`step_jacobian_mul`]).
///
/// ```
/// use nalgebra::SMatrix;
/// use quadnmpc_plant::{step_jacobian_tr_mul, step_jacobians, Input, Integrator, QuadParams,
///     State, Wrench};
/// let p = QuadParams::default();
/// let x = State::from_fn(|i, _| 0.1 * i as f64);
/// let (_, a, _) = step_jacobians(Integrator::Rk4, &p, &x, &Input::repeat(30.0), &Wrench::ZERO, 0.1);
/// let m = SMatrix::<f64, 12, 12>::from_fn(|i, j| (i + 2 * j) as f64);
/// approx::assert_relative_eq!(step_jacobian_tr_mul(&a, &m), a.transpose() * m, epsilon = 1e-12);
/// ```
#[inline]
pub fn step_jacobian_tr_mul<const C: usize>(
    a: &StateJacobian,
    m: &SMatrix<f64, NX, C>,
) -> SMatrix<f64, NX, C> {
    let b = |i: usize, j: usize| a.fixed_view::<3, 3>(3 * i, 3 * j);
    let mr = |i: usize| m.fixed_rows::<3>(3 * i);
    let mut out = SMatrix::<f64, NX, C>::zeros();
    let d = Vector3::new(a[(0, 6)], a[(1, 7)], a[(2, 8)]);
    let dm = SMatrix::<f64, 3, C>::from_fn(|r, c| d[r] * m[(r, c)]);
    out.fixed_rows_mut::<3>(0).copy_from(&mr(0));
    out.fixed_rows_mut::<3>(3)
        .copy_from(&(b(0, 1).tr_mul(&mr(0)) + mr(1) + b(2, 1).tr_mul(&mr(2))));
    out.fixed_rows_mut::<3>(6).copy_from(&(dm + mr(2)));
    out.fixed_rows_mut::<3>(9).copy_from(
        &(b(0, 3).tr_mul(&mr(0))
            + b(1, 3).tr_mul(&mr(1))
            + b(2, 3).tr_mul(&mr(2))
            + b(3, 3).tr_mul(&mr(3))),
    );
    out
}
