//! The seed's Newton–Euler model: continuous dynamics `Ẋ = f(X, U, w)` and its analytic Jacobians.
//!
//! # Frames and conventions
//!
//! * State `X = [x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]` (indices [`X`] … [`PSI_DOT`]): position [m]
//!   in the inertial frame, Z–Y–X Euler angles roll φ, pitch θ, yaw ψ [rad], inertial velocity
//!   [m/s] and Euler-angle rates [rad/s].
//! * Input `U = [w₁², w₂², w₃², w₄²]` (squared rotor speeds, [rad²/s²]).
//! * **z points up.** The seed's prose says the body z axis points down, but its equations
//!   (`z̈ = cosφ cosθ F_z/m − g`) are those of a z-up frame with thrust along +z. We follow the
//!   equations: gravity acts along −z and hover thrust is positive.
//! * An external wrench `w` (force [N] in the inertial frame, torque [N·m] about the body axes)
//!   is added to the seed's right-hand side: `ẍ += F_x/m`, `φ̈ += τ_x/I_x`, and so on.
//!
//! Thrust and moments (seed):
//! `F_z = α ΣU`, `M_x = Lα(U₄ − U₂)`, `M_y = Lα(U₁ − U₃)`, `M_z = β(U₁ − U₂ + U₃ − U₄)`.
//!
//! # One kernel
//!
//! The right-hand side is written once, generic over [`Real`]: [`dynamics`] runs it on `f64`
//! with `std`'s `sin`/`cos`, and the lane-parallel integrator of [`crate::simd`] (behind
//! [`Plant::step`](crate::Plant::step) and [`Plant::step_batch`](crate::Plant::step_batch)) runs
//! the same operations, in the same order, on `wide::f64x4` / `f64x2` lanes with the sines and
//! cosines it maintains itself. The thrust and moments, the thrust direction and the six
//! second-order equations exist nowhere else in the crate.

use std::ops::{Add, Div, Mul, Sub};

use nalgebra::{SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

use crate::params::QuadParams;

/// Number of states.
pub const NX: usize = 12;
/// Number of inputs.
pub const NU: usize = 4;

/// State vector `[x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]`.
pub type State = SVector<f64, NX>;
/// Input vector `[w₁², w₂², w₃², w₄²]`.
pub type Input = SVector<f64, NU>;
/// `∂f/∂X`, 12 × 12.
pub type StateJacobian = SMatrix<f64, NX, NX>;
/// `∂f/∂U`, 12 × 4.
pub type InputJacobian = SMatrix<f64, NX, NU>;
/// `∂f/∂w` for a wrench `[F_x, F_y, F_z, τ_x, τ_y, τ_z]`, 12 × 6.
pub type WrenchJacobian = SMatrix<f64, NX, 6>;

/// Index of x [m].
pub const X: usize = 0;
/// Index of y [m].
pub const Y: usize = 1;
/// Index of z [m] (up).
pub const Z: usize = 2;
/// Index of roll φ [rad].
pub const PHI: usize = 3;
/// Index of pitch θ [rad].
pub const THETA: usize = 4;
/// Index of yaw ψ [rad].
pub const PSI: usize = 5;
/// Index of ẋ [m/s].
pub const X_DOT: usize = 6;
/// Index of ẏ [m/s].
pub const Y_DOT: usize = 7;
/// Index of ż [m/s].
pub const Z_DOT: usize = 8;
/// Index of φ̇ [rad/s].
pub const PHI_DOT: usize = 9;
/// Index of θ̇ [rad/s].
pub const THETA_DOT: usize = 10;
/// Index of ψ̇ [rad/s].
pub const PSI_DOT: usize = 11;

/// Names of the state entries, in order.
pub const STATE_NAMES: [&str; NX] = [
    "x",
    "y",
    "z",
    "phi",
    "theta",
    "psi",
    "x_dot",
    "y_dot",
    "z_dot",
    "phi_dot",
    "theta_dot",
    "psi_dot",
];

/// An external force and torque acting on the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Wrench {
    /// Force in the inertial frame (z up) [N].
    pub force: Vector3<f64>,
    /// Torque about the body axes [N·m], added to `M_x, M_y, M_z`.
    pub torque: Vector3<f64>,
}

impl Wrench {
    /// No force and no torque.
    pub const ZERO: Wrench = Wrench {
        force: Vector3::new(0.0, 0.0, 0.0),
        torque: Vector3::new(0.0, 0.0, 0.0),
    };

    /// A pure force [N] in the inertial frame.
    pub fn from_force(force: Vector3<f64>) -> Self {
        Self {
            force,
            torque: Vector3::zeros(),
        }
    }

    /// Sum of two wrenches.
    pub fn add(&self, other: &Wrench) -> Wrench {
        Wrench {
            force: self.force + other.force,
            torque: self.torque + other.torque,
        }
    }

    /// True if every component is finite.
    pub fn is_finite(&self) -> bool {
        self.force
            .iter()
            .chain(self.torque.iter())
            .all(|v| v.is_finite())
    }
}

/// Total thrust `F_z` [N] and body moments `M_x, M_y, M_z` [N·m] of an input (the seed's
/// equations).
///
/// ```
/// use quadnmpc_plant::{thrust_and_moments, Input, QuadParams};
/// let p = QuadParams::default();
/// let [f, mx, my, mz] = thrust_and_moments(&p, &Input::new(1.0, 2.0, 3.0, 4.0));
/// approx::assert_abs_diff_eq!(f, 10.0, epsilon = 1e-15); // α ΣU
/// approx::assert_abs_diff_eq!(mx, 0.25 * 2.0, epsilon = 1e-15); // Lα(U₄ − U₂)
/// approx::assert_abs_diff_eq!(my, 0.25 * -2.0, epsilon = 1e-15); // Lα(U₁ − U₃)
/// approx::assert_abs_diff_eq!(mz, 0.2 * -2.0, epsilon = 1e-15); // β(U₁ − U₂ + U₃ − U₄)
/// ```
#[inline]
pub fn thrust_and_moments(p: &QuadParams, u: &Input) -> [f64; 4] {
    Coeffs::new(p).thrust_and_moments(&[u[0], u[1], u[2], u[3]])
}

/// Inverse of [`thrust_and_moments`]: the input that produces thrust `F_z` [N] and body moments
/// `M_x, M_y, M_z` [N·m] (no bounds applied).
///
/// With `drag_coeff = 0` the yaw moment cannot be produced and `mz` is ignored.
///
/// ```
/// use quadnmpc_plant::{mix, thrust_and_moments, QuadParams};
/// let p = QuadParams::default();
/// let u = mix(&p, 20.0, 0.5, -0.3, 0.2);
/// let [f, mx, my, mz] = thrust_and_moments(&p, &u);
/// approx::assert_abs_diff_eq!(f, 20.0, epsilon = 1e-12);
/// approx::assert_abs_diff_eq!(mx, 0.5, epsilon = 1e-12);
/// approx::assert_abs_diff_eq!(my, -0.3, epsilon = 1e-12);
/// approx::assert_abs_diff_eq!(mz, 0.2, epsilon = 1e-12);
/// ```
#[inline]
pub fn mix(p: &QuadParams, thrust: f64, mx: f64, my: f64, mz: f64) -> Input {
    let t = thrust / (4.0 * p.thrust_coeff);
    let r = mx / (2.0 * p.arm_length * p.thrust_coeff);
    let q = my / (2.0 * p.arm_length * p.thrust_coeff);
    // Previously `mz / (4 · max(β, MIN_POSITIVE))`, which is infinite for β = 0.
    let y = if p.drag_coeff > 0.0 {
        mz / (4.0 * p.drag_coeff)
    } else {
        0.0
    };
    Input::new(t + q + y, t - r - y, t - q + y, t + r - y)
}

/// The arithmetic the right-hand side needs: `+ − × ÷`, constants and `sin`/`cos`.
///
/// Implemented by `f64` (this module's [`dynamics`], `std`'s `sin_cos`) and by `wide::f64x4`
/// and `wide::f64x2` (the lane kernel of [`crate::simd`], lane-wise IEEE arithmetic and `wide`'s
/// vectorised `sin_cos`). No fused multiply-add: every implementation rounds each operation, so
/// lane `j` of a vector evaluation equals the `f64` evaluation on lane `j`'s values bit for bit
/// whenever the sines and cosines agree.
pub trait Real:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self>
{
    /// Zero (all lanes).
    const ZERO: Self;
    /// `v` (in all lanes).
    fn splat(v: f64) -> Self;
    /// `(sin v, cos v)` [rad → 1] (per lane).
    fn sin_cos(self) -> (Self, Self);
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        f64::sin_cos(self)
    }
}

/// Model constants derived from [`QuadParams`] once per call (in every lane).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Coeffs<T> {
    /// `α` [N·s²/rad²].
    pub thrust: T,
    /// `Lα` [N·m·s²/rad²].
    pub arm_thrust: T,
    /// `β` [N·m·s²/rad²].
    pub drag: T,
    /// `1/m` [1/kg].
    pub inv_m: T,
    /// `g` [m/s²].
    pub gravity: T,
    /// `I_x, I_y, I_z` [kg·m²].
    pub ixx: T,
    pub iyy: T,
    pub izz: T,
    /// `I_y − I_z, I_z − I_x, I_x − I_y` [kg·m²].
    pub iyy_izz: T,
    pub izz_ixx: T,
    pub ixx_iyy: T,
}

impl<T: Real> Coeffs<T> {
    /// The constants of `p`.
    #[inline(always)]
    pub fn new(p: &QuadParams) -> Self {
        let s = T::splat;
        Self {
            thrust: s(p.thrust_coeff),
            arm_thrust: s(p.arm_length * p.thrust_coeff),
            drag: s(p.drag_coeff),
            inv_m: s(1.0 / p.mass),
            gravity: s(p.gravity),
            ixx: s(p.ixx),
            iyy: s(p.iyy),
            izz: s(p.izz),
            iyy_izz: s(p.iyy - p.izz),
            izz_ixx: s(p.izz - p.ixx),
            ixx_iyy: s(p.ixx - p.iyy),
        }
    }

    /// The constants of `p`, computed as [`Coeffs::new`] does for each lane's parameters.
    #[inline(always)]
    pub fn from_lanes<const N: usize>(p: [&QuadParams; N]) -> Self
    where
        T: From<[f64; N]>,
    {
        let each = p.map(Coeffs::<f64>::new);
        let lane = |f: fn(&Coeffs<f64>) -> f64| T::from(each.each_ref().map(f));
        Self {
            thrust: lane(|c| c.thrust),
            arm_thrust: lane(|c| c.arm_thrust),
            drag: lane(|c| c.drag),
            inv_m: lane(|c| c.inv_m),
            gravity: lane(|c| c.gravity),
            ixx: lane(|c| c.ixx),
            iyy: lane(|c| c.iyy),
            izz: lane(|c| c.izz),
            iyy_izz: lane(|c| c.iyy_izz),
            izz_ixx: lane(|c| c.izz_ixx),
            ixx_iyy: lane(|c| c.ixx_iyy),
        }
    }

    /// The seed's `[F_z, M_x, M_y, M_z]` [N, N·m] of the input `u` [rad²/s²].
    #[inline(always)]
    pub fn thrust_and_moments(&self, u: &[T; NU]) -> [T; 4] {
        [
            self.thrust * (u[0] + u[1] + u[2] + u[3]),
            self.arm_thrust * (u[3] - u[1]),
            self.arm_thrust * (u[0] - u[2]),
            self.drag * (u[0] - u[1] + u[2] - u[3]),
        ]
    }
}

/// The right-hand-side terms that do not change while the input and the wrench are held:
/// thrust `F_z` [N], moments `M_x, M_y, M_z` [N·m], external force (inertial frame) [N] and
/// torque (body axes) [N·m].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Held<T> {
    pub fz: T,
    pub mx: T,
    pub my: T,
    pub mz: T,
    pub force: [T; 3],
    pub torque: [T; 3],
}

impl<T: Real> Held<T> {
    /// The held terms of input `u` [rad²/s²] and the wrench `(force [N], torque [N·m])`.
    #[inline(always)]
    pub fn new(c: &Coeffs<T>, u: &[T; NU], force: [T; 3], torque: [T; 3]) -> Self {
        let [fz, mx, my, mz] = c.thrust_and_moments(u);
        Self {
            fz,
            mx,
            my,
            mz,
            force,
            torque,
        }
    }
}

/// Sines and cosines of the Euler angles `φ, θ, ψ` of a state.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Trig<T> {
    pub sin: [T; 3],
    pub cos: [T; 3],
}

impl<T: Real> Trig<T> {
    /// [`Real::sin_cos`] of the angles of `x`.
    #[inline(always)]
    pub fn of(x: &[T; NX]) -> Self {
        let (s0, c0) = x[PHI].sin_cos();
        let (s1, c1) = x[THETA].sin_cos();
        let (s2, c2) = x[PSI].sin_cos();
        Self {
            sin: [s0, s1, s2],
            cos: [c0, c1, c2],
        }
    }

    /// Thrust direction in the inertial frame per unit thrust: the third column of the Z–Y–X
    /// rotation that the seed's translational equations use.
    #[inline(always)]
    pub fn thrust_direction(&self) -> [T; 3] {
        let [sphi, sth, spsi] = self.sin;
        let [cphi, cth, cpsi] = self.cos;
        let cs = cphi * sth;
        [cs * cpsi + sphi * spsi, cs * spsi - sphi * cpsi, cphi * cth]
    }
}

/// `Ẋ = f(X, U, w)` of the seed's model at state `x`, with the sines and cosines `t` of its
/// angles and the held terms `h` given: **the** right-hand side, for [`dynamics`] (`f64`) and the
/// lane kernel of [`crate::simd`] (`f64x4`, `f64x2`).
#[inline(always)]
pub(crate) fn rhs<T: Real>(c: &Coeffs<T>, x: &[T; NX], t: &Trig<T>, h: &Held<T>) -> [T; NX] {
    let d = t.thrust_direction();
    let (pd, qd, rd) = (x[PHI_DOT], x[THETA_DOT], x[PSI_DOT]);
    let mut out = [T::ZERO; NX];
    out[X] = x[X_DOT];
    out[Y] = x[Y_DOT];
    out[Z] = x[Z_DOT];
    out[PHI] = pd;
    out[THETA] = qd;
    out[PSI] = rd;
    out[X_DOT] = (d[0] * h.fz + h.force[0]) * c.inv_m;
    out[Y_DOT] = (d[1] * h.fz + h.force[1]) * c.inv_m;
    out[Z_DOT] = (d[2] * h.fz + h.force[2]) * c.inv_m - c.gravity;
    out[PHI_DOT] = (qd * rd * c.iyy_izz + h.mx + h.torque[0]) / c.ixx;
    out[THETA_DOT] = (pd * rd * c.izz_ixx + h.my + h.torque[1]) / c.iyy;
    out[PSI_DOT] = (pd * qd * c.ixx_iyy + h.mz + h.torque[2]) / c.izz;
    out
}

/// Continuous dynamics `Ẋ = f(X, U, w)` of the seed's model.
///
/// ```
/// use quadnmpc_plant::{dynamics, Input, QuadParams, State, Wrench};
/// let p = QuadParams::default();
/// let u = Input::repeat(p.hover_input());
/// let xdot = dynamics(&p, &State::zeros(), &u, &Wrench::ZERO);
/// approx::assert_abs_diff_eq!(xdot.norm(), 0.0, epsilon = 1e-12);
/// ```
#[inline]
pub fn dynamics(p: &QuadParams, x: &State, u: &Input, w: &Wrench) -> State {
    let c = Coeffs::new(p);
    let held = Held::new(&c, &(*u).into(), w.force.into(), w.torque.into());
    let x: [f64; NX] = (*x).into();
    State::from(rhs(&c, &x, &Trig::of(&x), &held))
}

/// Analytic Jacobians `(∂f/∂X, ∂f/∂U)` of [`dynamics`] at `(x, u)` (independent of `w`).
///
/// ```
/// use quadnmpc_plant::{dynamics_jacobians, Input, QuadParams, State};
/// let p = QuadParams::default();
/// let (a, b) = dynamics_jacobians(&p, &State::zeros(), &Input::repeat(p.hover_input()));
/// assert_eq!(a[(0, 6)], 1.0); // ∂ẋ/∂(ẋ) in the position row
/// approx::assert_abs_diff_eq!(b[(8, 0)], p.thrust_coeff / p.mass, epsilon = 1e-15);
/// ```
pub fn dynamics_jacobians(p: &QuadParams, x: &State, u: &Input) -> (StateJacobian, InputJacobian) {
    let t = Trig::<f64>::of(&(*x).into());
    let (a, b) = jacobian_blocks(p, x, u, &t);
    (a.dense(), b)
}

/// Columns of an RK4 stage's tangent ([`StateJacobianBlocks::tangent`]): the state after the
/// position, then the inputs.
pub(crate) const TANGENT: usize = NX - PHI + NU;

/// `∂f/∂X` of [`dynamics`] as the two blocks it has beyond the kinematic identities
/// `∂(position, angles)˙/∂(velocity, rates) = I`: every other entry is zero by construction of
/// the seed's model (no state enters the translational equations but the angles, none enters
/// the rotational ones but the rates). [`Self::mul`] is the product with it at a ninth of the
/// dense cost.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StateJacobianBlocks {
    /// `∂(ẍ, ÿ, z̈)/∂(φ, θ, ψ)`.
    pub accel_angles: nalgebra::Matrix3<f64>,
    /// `∂(φ̈, θ̈, ψ̈)/∂(φ̇, θ̇, ψ̇)` (gyroscopic coupling).
    pub gyro: nalgebra::Matrix3<f64>,
}

impl StateJacobianBlocks {
    /// The dense 12 × 12 matrix.
    #[inline]
    pub fn dense(&self) -> StateJacobian {
        let mut a = StateJacobian::zeros();
        for i in 0..6 {
            a[(i, i + 6)] = 1.0;
        }
        a.fixed_view_mut::<3, 3>(X_DOT, PHI)
            .copy_from(&self.accel_angles);
        a.fixed_view_mut::<3, 3>(PHI_DOT, PHI_DOT)
            .copy_from(&self.gyro);
        a
    }

    /// `[self · E, b]` with `E` the columns of the state after the position (`∂f/∂X` without
    /// its position columns, which are zero: the forces do not depend on where the vehicle is)
    /// and `b = ∂f/∂U`: the tangent of one RK4 stage with respect to `(φ … ψ̇, U)`.
    #[inline]
    pub fn tangent(&self, b: &InputJacobian) -> SMatrix<f64, NX, TANGENT> {
        let mut t = SMatrix::<f64, NX, TANGENT>::zeros();
        // ∂(x, y, z, φ, θ, ψ)/∂(ẋ … ψ̇) = I (state columns 6..12 are tangent columns 3..9).
        for i in 0..6 {
            t[(i, i + 3)] = 1.0;
        }
        t.fixed_view_mut::<3, 3>(X_DOT, 0)
            .copy_from(&self.accel_angles);
        t.fixed_view_mut::<3, 3>(PHI_DOT, PHI_DOT - PHI)
            .copy_from(&self.gyro);
        t.fixed_columns_mut::<NU>(NX - PHI).copy_from(b);
        t
    }

    /// `selfᵀ · v` for a vector `v` (a vector–Jacobian product).
    #[inline]
    pub fn tr_mul_vec(&self, v: &State) -> State {
        let mut out = State::zeros();
        out.fixed_rows_mut::<3>(PHI)
            .copy_from(&self.accel_angles.tr_mul(&v.fixed_rows::<3>(X_DOT)));
        out.fixed_rows_mut::<3>(X_DOT)
            .copy_from(&v.fixed_rows::<3>(X));
        out.fixed_rows_mut::<3>(PHI_DOT)
            .copy_from(&(v.fixed_rows::<3>(PHI) + self.gyro.tr_mul(&v.fixed_rows::<3>(PHI_DOT))));
        out
    }

    /// `self · m` for any `12 × C` matrix `m`.
    #[inline]
    pub fn mul<const C: usize>(&self, m: &SMatrix<f64, NX, C>) -> SMatrix<f64, NX, C> {
        let mut out = SMatrix::<f64, NX, C>::zeros();
        out.fixed_rows_mut::<6>(0)
            .copy_from(&m.fixed_rows::<6>(X_DOT));
        out.fixed_rows_mut::<3>(X_DOT)
            .copy_from(&(self.accel_angles * m.fixed_rows::<3>(PHI)));
        out.fixed_rows_mut::<3>(PHI_DOT)
            .copy_from(&(self.gyro * m.fixed_rows::<3>(PHI_DOT)));
        out
    }
}

/// [`dynamics`] and its Jacobians at one point, sharing the sines and cosines.
#[inline]
pub(crate) fn dynamics_with_jacobians(
    p: &QuadParams,
    x: &State,
    u: &Input,
    w: &Wrench,
) -> (State, StateJacobianBlocks, InputJacobian) {
    let c = Coeffs::new(p);
    let held = Held::new(&c, &(*u).into(), w.force.into(), w.torque.into());
    let xa: [f64; NX] = (*x).into();
    let t = Trig::of(&xa);
    let f = State::from(rhs(&c, &xa, &t, &held));
    let (a, b) = jacobian_blocks(p, x, u, &t);
    (f, a, b)
}

/// The Jacobians of [`dynamics`] at `(x, u)` from the sines and cosines `t` of `x`'s angles.
#[inline(always)]
fn jacobian_blocks(
    p: &QuadParams,
    x: &State,
    u: &Input,
    t: &Trig<f64>,
) -> (StateJacobianBlocks, InputJacobian) {
    let [fz, _, _, _] = thrust_and_moments(p, u);
    let d = t.thrust_direction();
    let [sphi, sth, spsi] = t.sin;
    let [cphi, cth, cpsi] = t.cos;
    let inv_m = 1.0 / p.mass;
    let (pd, qd, rd) = (x[PHI_DOT], x[THETA_DOT], x[PSI_DOT]);

    let k = fz * inv_m;
    #[rustfmt::skip]
    let accel_angles = nalgebra::Matrix3::new(
        // ẍ row: d0 = cφ sθ cψ + sφ sψ
        k * (-sphi * sth * cpsi + cphi * spsi),
        k * (cphi * cth * cpsi),
        k * (-cphi * sth * spsi + sphi * cpsi),
        // ÿ row: d1 = cφ sθ sψ − sφ cψ
        k * (-sphi * sth * spsi - cphi * cpsi),
        k * (cphi * cth * spsi),
        k * (cphi * sth * cpsi + sphi * spsi),
        // z̈ row: d2 = cφ cθ
        k * (-sphi * cth),
        k * (-cphi * sth),
        0.0,
    );
    let (gx, gy, gz) = (
        (p.iyy - p.izz) / p.ixx,
        (p.izz - p.ixx) / p.iyy,
        (p.ixx - p.iyy) / p.izz,
    );
    #[rustfmt::skip]
    let gyro = nalgebra::Matrix3::new(
        0.0, rd * gx, qd * gx,
        rd * gy, 0.0, pd * gy,
        qd * gz, pd * gz, 0.0,
    );

    let mut b = InputJacobian::zeros();
    let la = p.arm_length * p.thrust_coeff;
    for j in 0..NU {
        b[(X_DOT, j)] = d[0] * p.thrust_coeff * inv_m;
        b[(Y_DOT, j)] = d[1] * p.thrust_coeff * inv_m;
        b[(Z_DOT, j)] = d[2] * p.thrust_coeff * inv_m;
    }
    b[(PHI_DOT, 1)] = -la / p.ixx;
    b[(PHI_DOT, 3)] = la / p.ixx;
    b[(THETA_DOT, 0)] = la / p.iyy;
    b[(THETA_DOT, 2)] = -la / p.iyy;
    let bz = p.drag_coeff / p.izz;
    b[(PSI_DOT, 0)] = bz;
    b[(PSI_DOT, 1)] = -bz;
    b[(PSI_DOT, 2)] = bz;
    b[(PSI_DOT, 3)] = -bz;
    (StateJacobianBlocks { accel_angles, gyro }, b)
}

/// `∂f/∂w` for the wrench `[F_x, F_y, F_z, τ_x, τ_y, τ_z]` (constant: `1/m` and `1/I`).
///
/// ```
/// use quadnmpc_plant::{wrench_jacobian, QuadParams};
/// let p = QuadParams::default();
/// let e = wrench_jacobian(&p);
/// approx::assert_abs_diff_eq!(e[(6, 0)], 1.0 / p.mass, epsilon = 1e-15);
/// approx::assert_abs_diff_eq!(e[(11, 5)], 1.0 / p.izz, epsilon = 1e-15);
/// ```
pub fn wrench_jacobian(p: &QuadParams) -> WrenchJacobian {
    let mut e = WrenchJacobian::zeros();
    e[(X_DOT, 0)] = 1.0 / p.mass;
    e[(Y_DOT, 1)] = 1.0 / p.mass;
    e[(Z_DOT, 2)] = 1.0 / p.mass;
    e[(PHI_DOT, 3)] = 1.0 / p.ixx;
    e[(THETA_DOT, 4)] = 1.0 / p.iyy;
    e[(PSI_DOT, 5)] = 1.0 / p.izz;
    e
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_block_product_is_the_dense_product() {
        // Unequal inertias, so that every gyroscopic entry is nonzero.
        let p = QuadParams {
            ixx: 1.3,
            iyy: 0.9,
            izz: 2.1,
            ..QuadParams::default()
        };
        let x = State::from_fn(|i, _| 0.3 + 0.17 * i as f64 - 0.05 * (i * i) as f64);
        let u = Input::new(20.0, 31.0, 27.0, 44.0);
        let (_, a, b) = dynamics_with_jacobians(&p, &x, &u, &Wrench::ZERO);
        assert_eq!((a.dense(), b), dynamics_jacobians(&p, &x, &u));
        assert!(a.gyro.iter().filter(|v| **v != 0.0).count() == 6);
        let m = StateJacobian::from_fn(|i, j| ((3 * i + 7 * j) % 11) as f64 - 5.0);
        assert!((a.mul(&m) - a.dense() * m).abs().max() <= 1e-12);
        let mb = InputJacobian::from_fn(|i, j| ((5 * i + 3 * j) % 7) as f64 - 3.0);
        assert!((a.mul(&mb) - a.dense() * mb).abs().max() <= 1e-12);
        let v = State::from_fn(|i, _| ((7 * i) % 5) as f64 - 2.5);
        assert!((a.tr_mul_vec(&v) - a.dense().tr_mul(&v)).abs().max() <= 1e-12);
    }
}
