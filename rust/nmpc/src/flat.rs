//! Differential-flatness references that account for the disturbance estimate.
//!
//! For the seed's model the thrust vector must satisfy `F_z·n(φ, θ, ψ) = m(a + g ẑ) − F̂`, so the
//! reference roll/pitch are those of `a + g ẑ − F̂/m` ([`flat_roll_pitch`]), the reference
//! thrust its norm times `m`, the Euler rates and accelerations follow by central differences
//! (step 1e-3 s), and the body moments from the rotational equations minus the torque estimate:
//! `M_x = I_x φ̈ − θ̇ψ̇(I_y − I_z) − τ̂_x` (likewise for y, z). Mixed into rotor inputs they give
//! the feed-forward `U_ff` ([`mix`]). With `F̂ = 0` the state equals the plant crate's
//! `Reference::state(t, AttitudeRef::Flat, ·)` up to the difference step.

use nalgebra::Vector3;
use quadnmpc_plant::reference::flat_roll_pitch;
use quadnmpc_plant::{mix, Input, QuadParams, RefSample, Reference, State, Wrench};

/// Central-difference step of the attitude derivatives [s].
const H: f64 = 1e-3;

fn angles(s: &RefSample, p: &QuadParams, w: &Wrench) -> Vector3<f64> {
    let acc = s.acceleration - w.force / p.mass;
    let (phi, theta) = flat_roll_pitch(&acc, s.yaw, p.gravity);
    Vector3::new(phi, theta, s.yaw)
}

/// Flat 12-state reference and feed-forward input at time `t` [s] under the wrench `w`.
///
/// ```
/// use quadnmpc_nmpc::flat::flat_reference;
/// use quadnmpc_plant::{AttitudeRef, QuadParams, Reference, Wrench};
/// let p = QuadParams::default();
/// let (x, u) = flat_reference(&Reference::Figure8, 0.7, &p, &Wrench::ZERO);
/// let x_plant = Reference::Figure8.state(0.7, AttitudeRef::Flat, &p);
/// approx::assert_abs_diff_eq!(x, x_plant, epsilon = 1e-5);
/// // Hover-like thrust: the four inputs sum to about m·g/α.
/// assert!((u.sum() - p.mass * p.gravity).abs() < 3.0);
/// ```
pub fn flat_reference(r: &Reference, t: f64, p: &QuadParams, w: &Wrench) -> (State, Input) {
    let s0 = r.sample(t);
    let sp = r.sample(t + H);
    let sm = r.sample(t - H);
    let a0 = angles(&s0, p, w);
    let ap = angles(&sp, p, w);
    let am = angles(&sm, p, w);
    let rates = (ap - am) / (2.0 * H);
    let acc = (ap - a0 * 2.0 + am) / (H * H);
    let mut x = State::zeros();
    x.fixed_rows_mut::<3>(0).copy_from(&s0.position);
    x.fixed_rows_mut::<3>(3).copy_from(&a0);
    x.fixed_rows_mut::<3>(6).copy_from(&s0.velocity);
    x.fixed_rows_mut::<3>(9).copy_from(&rates);
    let thrust_vec = (s0.acceleration + Vector3::new(0.0, 0.0, p.gravity)) * p.mass - w.force;
    let (pd, qd, rd) = (rates[0], rates[1], rates[2]);
    let mx = p.ixx * acc[0] - qd * rd * (p.iyy - p.izz) - w.torque[0];
    let my = p.iyy * acc[1] - pd * rd * (p.izz - p.ixx) - w.torque[1];
    let mz = p.izz * acc[2] - pd * qd * (p.ixx - p.iyy) - w.torque[2];
    (x, mix(p, thrust_vec.norm(), mx, my, mz))
}

/// Feed-forward input that holds a state still under the wrench `w` (thrust `‖m g ẑ − F̂‖`,
/// moments `−τ̂`): the input reference used with explicit state/position windows.
pub fn static_feedforward(p: &QuadParams, w: &Wrench) -> Input {
    let thrust = (Vector3::new(0.0, 0.0, p.mass * p.gravity) - w.force).norm();
    mix(p, thrust, -w.torque[0], -w.torque[1], -w.torque[2])
}
