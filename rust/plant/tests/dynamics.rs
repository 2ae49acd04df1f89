//! Model tests: hover equilibrium, moment signs, integrator convergence order and the analytic
//! Jacobians of the dynamics and of the discrete Euler / RK4 maps against central differences.

use proptest::prelude::*;
use quadnmpc_plant::dynamics::{PHI_DOT, PSI_DOT, THETA_DOT, X_DOT, Y_DOT, Z_DOT};
use quadnmpc_plant::{
    dynamics, dynamics_jacobians, has_step_jacobian_structure, step_jacobian_mul,
    step_jacobian_tr_mul, step_jacobians, step_substeps, step_substeps_jacobians,
    step_substeps_vjp, Input, Integrator, QuadParams, State, Wrench, NU, NX,
};

#[test]
fn hover_equilibrium_is_zero_acceleration() {
    let p = QuadParams::default();
    let u = Input::repeat(p.mass * p.gravity / (4.0 * p.thrust_coeff));
    let mut x = State::zeros();
    x[0] = 3.0;
    x[1] = -2.0;
    x[2] = 7.0; // position does not matter
    let f = dynamics(&p, &x, &u, &Wrench::ZERO);
    assert!(f.norm() < 1e-12, "hover derivative {f}");
    // One input less than hover: the vehicle accelerates downwards by α/m.
    let f = dynamics(&p, &x, &(u - Input::new(1.0, 0.0, 0.0, 0.0)), &Wrench::ZERO);
    assert!((f[Z_DOT] + p.thrust_coeff / p.mass).abs() < 1e-12);
}

#[test]
fn moment_signs_follow_the_seed() {
    let p = QuadParams::default();
    let h = p.hover_input();
    let x = State::zeros();
    let acc = |u: Input| dynamics(&p, &x, &u, &Wrench::ZERO);
    // U4 > U2 → positive roll acceleration (M_x = Lα(U4 − U2)).
    let f = acc(Input::new(h, h - 1.0, h, h + 1.0));
    assert!(f[PHI_DOT] > 0.0 && f[THETA_DOT].abs() < 1e-12);
    assert!((f[PHI_DOT] - 2.0 * p.arm_length * p.thrust_coeff / p.ixx).abs() < 1e-12);
    // U1 > U3 → positive pitch acceleration (M_y = Lα(U1 − U3)).
    let f = acc(Input::new(h + 1.0, h, h - 1.0, h));
    assert!(f[THETA_DOT] > 0.0 && f[PHI_DOT].abs() < 1e-12);
    assert!((f[THETA_DOT] - 2.0 * p.arm_length * p.thrust_coeff / p.iyy).abs() < 1e-12);
    // U1 + U3 > U2 + U4 → positive yaw acceleration (M_z = β(U1 − U2 + U3 − U4)).
    let f = acc(Input::new(h + 1.0, h - 1.0, h + 1.0, h - 1.0));
    assert!(f[PSI_DOT] > 0.0 && f[PHI_DOT].abs() < 1e-12 && f[THETA_DOT].abs() < 1e-12);
    assert!((f[PSI_DOT] - 4.0 * p.drag_coeff / p.izz).abs() < 1e-12);
    // Positive pitch tilts thrust towards +x, positive roll towards −y (at zero yaw).
    let mut x = State::zeros();
    x[4] = 0.1;
    assert!(dynamics(&p, &x, &Input::repeat(h), &Wrench::ZERO)[X_DOT] > 0.0);
    let mut x = State::zeros();
    x[3] = 0.1;
    assert!(dynamics(&p, &x, &Input::repeat(h), &Wrench::ZERO)[Y_DOT] < 0.0);
}

#[test]
fn wrench_enters_as_force_over_mass_and_torque_over_inertia() {
    let p = QuadParams::default();
    let u = Input::repeat(p.hover_input());
    let w = Wrench {
        force: nalgebra::Vector3::new(5.0, -1.0, 2.0),
        torque: nalgebra::Vector3::new(0.3, 0.2, -0.1),
    };
    let f = dynamics(&p, &State::zeros(), &u, &w);
    assert!((f[X_DOT] - 5.0 / p.mass).abs() < 1e-12);
    assert!((f[Y_DOT] + 1.0 / p.mass).abs() < 1e-12);
    assert!((f[Z_DOT] - 2.0 / p.mass).abs() < 1e-12);
    assert!((f[PHI_DOT] - 0.3 / p.ixx).abs() < 1e-12);
    assert!((f[THETA_DOT] - 0.2 / p.iyy).abs() < 1e-12);
    assert!((f[PSI_DOT] + 0.1 / p.izz).abs() < 1e-12);
}

/// Global position+attitude error at T = 1 s of `method` with step `h` against RK4 at h = 1e-4.
fn global_error(method: Integrator, h: f64) -> f64 {
    let p = QuadParams::default();
    let mut x0 = State::zeros();
    x0[3] = 0.2;
    x0[4] = -0.1;
    x0[6] = 1.0;
    x0[9] = 0.5;
    x0[10] = -0.3;
    x0[11] = 0.4;
    let u = Input::new(6.0, 4.0, 5.0, 5.5);
    let w = Wrench::ZERO;
    let reference = step_substeps(Integrator::Rk4, &p, &x0, &u, &w, 1.0, 10_000);
    let n = (1.0 / h).round() as usize;
    let x = step_substeps(method, &p, &x0, &u, &w, 1.0, n);
    (x - reference).norm()
}

#[test]
fn rk4_is_fourth_order() {
    let e1 = global_error(Integrator::Rk4, 0.1);
    let e2 = global_error(Integrator::Rk4, 0.05);
    let e3 = global_error(Integrator::Rk4, 0.025);
    for (a, b) in [(e1, e2), (e2, e3)] {
        let ratio = a / b;
        assert!(
            (14.0..18.0).contains(&ratio),
            "RK4 ratio {ratio} ({a:e}/{b:e})"
        );
    }
}

#[test]
fn euler_is_first_order() {
    let e1 = global_error(Integrator::Euler, 0.01);
    let e2 = global_error(Integrator::Euler, 0.005);
    let e3 = global_error(Integrator::Euler, 0.0025);
    for (a, b) in [(e1, e2), (e2, e3)] {
        let ratio = a / b;
        assert!((1.8..2.2).contains(&ratio), "Euler ratio {ratio}");
    }
}

/// Central-difference Jacobians of `g` at `(x, u)` with step `h`.
fn fd_jacobians(
    g: impl Fn(&State, &Input) -> State,
    x: &State,
    u: &Input,
    h: f64,
) -> (
    nalgebra::SMatrix<f64, NX, NX>,
    nalgebra::SMatrix<f64, NX, NU>,
) {
    let mut a = nalgebra::SMatrix::<f64, NX, NX>::zeros();
    let mut b = nalgebra::SMatrix::<f64, NX, NU>::zeros();
    for j in 0..NX {
        let mut xp = *x;
        let mut xm = *x;
        xp[j] += h;
        xm[j] -= h;
        a.set_column(j, &((g(&xp, u) - g(&xm, u)) / (2.0 * h)));
    }
    for j in 0..NU {
        let mut up = *u;
        let mut um = *u;
        up[j] += h;
        um[j] -= h;
        b.set_column(j, &((g(x, &up) - g(x, &um)) / (2.0 * h)));
    }
    (a, b)
}

/// `|analytic − fd| ≤ abs + rel·|fd|` entry-wise.
fn assert_close<const C: usize>(
    what: &str,
    analytic: &nalgebra::SMatrix<f64, NX, C>,
    fd: &nalgebra::SMatrix<f64, NX, C>,
    abs: f64,
    rel: f64,
) -> Result<(), TestCaseError> {
    for i in 0..NX {
        for j in 0..C {
            let (a, f) = (analytic[(i, j)], fd[(i, j)]);
            prop_assert!(
                (a - f).abs() <= abs + rel * f.abs(),
                "{what}[{i},{j}]: analytic {a} vs fd {f}"
            );
        }
    }
    Ok(())
}

fn arb_state() -> impl Strategy<Value = State> {
    (
        prop::array::uniform3(-5.0..5.0f64),
        prop::array::uniform3(-1.2..1.2f64),
        prop::array::uniform3(-3.0..3.0f64),
        prop::array::uniform3(-2.0..2.0f64),
    )
        .prop_map(|(p, a, v, w)| {
            let mut x = State::zeros();
            for i in 0..3 {
                x[i] = p[i];
                x[3 + i] = a[i];
                x[6 + i] = v[i];
                x[9 + i] = w[i];
            }
            x
        })
}

fn arb_input() -> impl Strategy<Value = Input> {
    prop::array::uniform4(0.0..100.0f64).prop_map(|u| Input::from_column_slice(&u))
}

/// Finite-difference step and tolerances of the Jacobian checks: the central-difference
/// truncation error is O(h²·|f'''|) ≈ 1e-10 here and the rounding error O(ε·|f|/h) ≈ 1e-8.
const FD_STEP: f64 = 1e-6;
const FD_ABS: f64 = 1e-6;
const FD_REL: f64 = 1e-6;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn dynamics_jacobians_match_finite_differences(x in arb_state(), u in arb_input()) {
        let p = QuadParams::default();
        let (a, b) = dynamics_jacobians(&p, &x, &u);
        let (fa, fb) = fd_jacobians(|x, u| dynamics(&p, x, u, &Wrench::ZERO), &x, &u, FD_STEP);
        assert_close("df/dx", &a, &fa, FD_ABS, FD_REL)?;
        assert_close("df/du", &b, &fb, FD_ABS, FD_REL)?;
    }

    #[test]
    fn discrete_jacobians_match_finite_differences(
        x in arb_state(),
        u in arb_input(),
        substeps in 1usize..5,
        euler in any::<bool>(),
    ) {
        let p = QuadParams::default();
        let method = if euler { Integrator::Euler } else { Integrator::Rk4 };
        let w = Wrench::from_force(nalgebra::Vector3::new(1.0, -2.0, 0.5));
        let dt = 0.1;
        // One step.
        let (xn, a, b) = step_jacobians(method, &p, &x, &u, &w, dt);
        let g1 = |x: &State, u: &Input| quadnmpc_plant::step(method, &p, x, u, &w, dt);
        prop_assert!((xn - g1(&x, &u)).norm() == 0.0);
        let (fa, fb) = fd_jacobians(g1, &x, &u, FD_STEP);
        assert_close("dF/dx", &a, &fa, FD_ABS, FD_REL)?;
        assert_close("dF/du", &b, &fb, FD_ABS, FD_REL)?;
        // Chained substeps.
        let (xn, a, b) = step_substeps_jacobians(method, &p, &x, &u, &w, dt, substeps);
        let gn = |x: &State, u: &Input| step_substeps(method, &p, x, u, &w, dt, substeps);
        prop_assert!((xn - gn(&x, &u)).norm() <= 1e-12 * (1.0 + xn.norm()));
        let (fa, fb) = fd_jacobians(gn, &x, &u, FD_STEP);
        assert_close("dFn/dx", &a, &fa, FD_ABS, FD_REL)?;
        assert_close("dFn/du", &b, &fb, FD_ABS, FD_REL)?;
    }
}

proptest! {
    /// The vector–Jacobian products by reverse accumulation are the transposed Jacobians times
    /// the vector, and the step they come with is the plain step, bit for bit.
    #[test]
    fn vector_jacobian_products_are_the_transposed_jacobians(
        x in arb_state(),
        u in arb_input(),
        ybar in prop::array::uniform12(-3.0f64..3.0),
        inertia in prop::array::uniform3(0.5f64..2.0),
        substeps in 1usize..5,
        euler in any::<bool>(),
    ) {
        let p = QuadParams { ixx: inertia[0], iyy: inertia[1], izz: inertia[2], ..QuadParams::default() };
        let method = if euler { Integrator::Euler } else { Integrator::Rk4 };
        let w = Wrench::from_force(nalgebra::Vector3::new(1.0, -2.0, 0.5));
        let ybar = State::from(ybar);
        let (xn, gx, gu) = step_substeps_vjp(method, &p, &x, &u, &w, 0.1, substeps, &ybar);
        prop_assert_eq!(xn, step_substeps(method, &p, &x, &u, &w, 0.1, substeps));
        let (_, a, b) = step_substeps_jacobians(method, &p, &x, &u, &w, 0.1, substeps);
        let (ex, eu) = (a.tr_mul(&ybar), b.tr_mul(&ybar));
        let tol = |m: f64| 1e-12 * (1.0 + m * ybar.amax());
        prop_assert!((gx - ex).amax() <= tol(a.amax()), "{gx} vs {ex}");
        prop_assert!((gu - eu).amax() <= tol(b.amax()), "{gu} vs {eu}");
    }
}

proptest! {
    /// Every step Jacobian has the block structure the structured products rely on (for any
    /// state, input, wrench, inertia, integrator and substeps), and the products equal the
    /// dense ones.
    #[test]
    fn step_jacobians_have_the_structure_the_structured_products_use(
        x in arb_state(),
        u in arb_input(),
        inertia in prop::array::uniform3(0.5f64..2.0),
        force in prop::array::uniform3(-5.0f64..5.0),
        substeps in 1usize..4,
        euler in any::<bool>(),
    ) {
        let p = QuadParams { ixx: inertia[0], iyy: inertia[1], izz: inertia[2], ..QuadParams::default() };
        let method = if euler { Integrator::Euler } else { Integrator::Rk4 };
        let w = Wrench::from_force(nalgebra::Vector3::from(force));
        let (_, a, _) = step_substeps_jacobians(method, &p, &x, &u, &w, 0.1, substeps);
        prop_assert!(has_step_jacobian_structure(&a), "{a}");
        let m = nalgebra::SMatrix::<f64, NX, 12>::from_fn(|i, j| x[(i + j) % NX] - 0.3 * j as f64);
        let tol = 1e-12 * (1.0 + a.abs().max() * m.abs().max());
        prop_assert!((step_jacobian_mul(&a, &m) - a * m).abs().max() <= tol);
        prop_assert!((step_jacobian_tr_mul(&a, &m) - a.transpose() * m).abs().max() <= tol);
        let mb = m.fixed_columns::<NU>(0).into_owned();
        prop_assert!((step_jacobian_mul(&a, &mb) - a * mb).abs().max() <= tol);
    }
}
