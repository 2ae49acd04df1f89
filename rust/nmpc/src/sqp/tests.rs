//! The three QP paths (sparse Clarabel, condensed Clarabel, condensed with the
//! shortcut) solve the same QP: one SQP step from the same iterate gives the
//! same QP cost, primal and dual solution (to Clarabel's accuracy on this ill-conditioned
//! QP: the rates carry no weight, so the cost is flat to 1e-9 along some input directions).

use nalgebra::Vector3;
use quadnmpc_plant::{QuadParams, Reference, State, NU, NX};

use super::*;
use crate::error::NmpcError;
use crate::qp::Layout;
use crate::settings::{HessianApprox, NmpcSettings, SqpMode};

struct QpRun {
    z: Vec<f64>,
    y: Vec<f64>,
    /// `½zᵀPz + qᵀz` of the QP (Gauss–Newton: P is the cost Hessian).
    cost: f64,
    ipm_iterations: u32,
}

/// One QP from the cold start (RTI, no cold-start convergence) with tight Clarabel
/// tolerances.
fn one_qp(
    mut s: NmpcSettings,
    condensing: bool,
    shortcut: bool,
    x0: &State,
    r: &Reference,
) -> QpRun {
    s.mode = SqpMode::Rti;
    s.hessian = HessianApprox::GaussNewton;
    s.rti_converge_cold_start = false;
    s.qp.condensing = condensing;
    s.qp.unconstrained_shortcut = shortcut;
    s.qp.tol_gap_abs = 1e-11;
    s.qp.tol_gap_rel = 1e-11;
    s.qp.tol_feas = 1e-11;
    s.qp.max_iter = 200;
    s.qp.iterative_refinement = true;
    let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
    let sol = c.solve(x0, 0.3, ReferenceWindow::Trajectory(r));
    assert_eq!(sol.status, SolveStatus::RtiStep, "{sol:?}");
    let cost = (0..c.st.lay.nz)
        .map(|i| (0.5 * c.st.pdiag[i] * c.it.z[i] + c.qp.q[i]) * c.it.z[i])
        .sum();
    QpRun {
        z: c.it.z.clone(),
        y: c.it.y.clone(),
        cost,
        ipm_iterations: sol.qp_iterations,
    }
}

/// The exact-Hessian QP (nonzero multipliers, stage blocks coupling X_k and U_k): a full
/// solve at `x0`, then one RTI step from that plan for a perturbed state.
fn exact_hessian_qp(condensing: bool, shortcut: bool, x0: &State, x1: &State) -> QpRun {
    let mut s = NmpcSettings::paper();
    s.qp.condensing = condensing;
    s.qp.unconstrained_shortcut = shortcut;
    s.qp.tol_gap_abs = 1e-11;
    s.qp.tol_gap_rel = 1e-11;
    s.qp.tol_feas = 1e-11;
    s.qp.max_iter = 200;
    s.qp.iterative_refinement = true;
    s.tol_kkt = 1e-6;
    s.max_sqp_iterations = 30;
    let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
    let r = Reference::Figure8;
    let first = c.solve(x0, 0.0, ReferenceWindow::Trajectory(&r));
    assert_eq!(first.status, SolveStatus::Converged);
    assert!(c.it.y[..c.st.lay.meq].iter().any(|v| v.abs() > 1e-3));
    c.settings.mode = SqpMode::Rti;
    let sol = c.solve(x1, 0.1, ReferenceWindow::Trajectory(&r));
    assert_eq!(sol.status, SolveStatus::RtiStep, "{sol:?}");
    // The step's QP had coupled stage blocks.
    assert!(c.qp.p.trip[c.st.lay.nz..].iter().any(|v| v.abs() > 1e-6));
    QpRun {
        z: c.it.z.clone(),
        y: c.it.y.clone(),
        cost: sol.cost,
        ipm_iterations: sol.qp_iterations,
    }
}

fn max_diff(a: &[f64], b: &[f64]) -> (f64, f64) {
    let scale = 1.0 + a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let err = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    (err, scale)
}

fn assert_same(a: &QpRun, b: &QpRun, tol: f64, what: &str) {
    let (ez, sz) = max_diff(&a.z, &b.z);
    let (ey, sy) = max_diff(&a.y, &b.y);
    let ec = (a.cost - b.cost).abs() / (1.0 + a.cost.abs());
    assert!(ez <= tol * sz, "{what} primal: {ez:e} (scale {sz})");
    assert!(ey <= tol * sy, "{what} dual: {ey:e} (scale {sy})");
    assert!(ec <= 1e-8, "{what} cost: {} vs {}", a.cost, b.cost);
}

/// Number of defect rows (12N) of a run's multiplier vector (N = 18 in these tests).
fn s_meq(_run: &QpRun) -> usize {
    NX * 18
}

fn check_paths(s: NmpcSettings, x0: State, r: &Reference, expect_shortcut: bool) {
    let sparse = one_qp(s.clone(), false, false, &x0, r);
    let condensed = one_qp(s.clone(), true, false, &x0, r);
    let shortcut = one_qp(s.clone(), true, true, &x0, r);
    // The default: the shortcut, else Clarabel on the sparse QP.
    let default = one_qp(s, false, true, &x0, r);
    assert!(sparse.ipm_iterations > 0 && condensed.ipm_iterations > 0);
    assert_eq!(shortcut.ipm_iterations == 0, expect_shortcut);
    assert_eq!(default.ipm_iterations == 0, expect_shortcut);
    assert_same(&sparse, &condensed, 3e-5, "condensed");
    // The shortcut's Cholesky solve is exact: without active bounds it matches the sparse IPM
    // more closely.
    let any_active = sparse.y[s_meq(&sparse)..].iter().any(|v| v.abs() > 1e-3);
    let tol = if expect_shortcut && !any_active {
        1e-6
    } else {
        3e-5
    };
    assert_same(&sparse, &shortcut, tol, "shortcut");
    if !expect_shortcut {
        assert_eq!(default.ipm_iterations, sparse.ipm_iterations);
        assert_same(&sparse, &default, 1e-12, "default");
    }
}

#[test]
fn paths_agree_on_the_exact_hessian_qp() {
    let mut x0 = State::zeros();
    x0[2] = 1.0;
    let mut x1 = x0;
    x1[0] = 0.05;
    x1[7] = 0.3;
    let sparse = exact_hessian_qp(false, false, &x0, &x1);
    let condensed = exact_hessian_qp(true, false, &x0, &x1);
    let shortcut = exact_hessian_qp(true, true, &x0, &x1);
    let default = exact_hessian_qp(false, true, &x0, &x1);
    assert_eq!(shortcut.ipm_iterations, 0);
    assert_eq!(default.ipm_iterations, 0);
    assert_same(&shortcut, &default, 1e-9, "default");
    // (A 1 % error in the condensed cross terms S_k Γ shows as 1e-2 here.)
    assert_same(&sparse, &condensed, 3e-5, "condensed");
    assert_same(&sparse, &shortcut, 3e-5, "shortcut");
}

#[test]
fn paths_agree_without_active_constraints() {
    let mut x0 = State::zeros();
    x0[0] = 0.1;
    x0[2] = 1.0;
    check_paths(NmpcSettings::paper(), x0, &Reference::Figure8, true);
}

#[test]
fn paths_agree_with_active_input_bounds() {
    // 2 m below the reference and falling, with a lowered upper bound: the rotors saturate,
    // and the shortcut's working set finds the active bounds.
    let mut x0 = State::zeros();
    x0[2] = -1.0;
    x0[8] = -3.0;
    let r = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
    let mut s = NmpcSettings::paper();
    s.u_max = [15.0; NU];
    let sparse = one_qp(s.clone(), false, false, &x0, &r);
    let active = sparse.y[s_meq(&sparse)..]
        .iter()
        .filter(|v| v.abs() > 1e-3)
        .count();
    assert!(active >= 4, "{active} active bounds");
    check_paths(s, x0, &r, true);
}

#[test]
fn paths_agree_with_upper_and_lower_bounds_active() {
    // Rolling fast with a tight box: some rotors at the lower, some at the upper bound.
    let mut x0 = State::zeros();
    x0[2] = 1.0;
    x0[3] = 0.4;
    x0[9] = 3.0;
    let r = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
    let mut s = NmpcSettings::paper();
    s.u_min = [3.0; NU];
    s.u_max = [7.0; NU];
    let sparse = one_qp(s.clone(), false, false, &x0, &r);
    let (u, meq) = (&sparse.z, s_meq(&sparse));
    let lay = Layout::new(&s);
    let at = |v: f64| (0..18).any(|k| (0..NU).any(|j| (u[lay.u(k) + j] - v).abs() < 1e-6));
    assert!(at(3.0) && at(7.0), "both bounds active");
    assert!(sparse.y[meq..].iter().any(|v| *v > 1e-3));
    check_paths(s, x0, &r, true);
}

#[test]
fn paths_agree_with_active_soft_constraints() {
    // A tilt limit the 1 m step violates, an altitude floor above the start, rate limits.
    let mut s = NmpcSettings::tuned();
    s.soft.tilt_max = Some(0.05);
    s.soft.altitude_min = Some(0.2);
    s.soft.input_rate_max = Some(50.0);
    check_paths(s, State::zeros(), &Reference::Spiral, false);
}

#[test]
fn long_horizons_skip_the_shortcut_and_reject_condensing() {
    let mut s = NmpcSettings::paper();
    s.horizon = crate::MAX_CONDENSED_HORIZON + 1;
    let mut c = Nmpc::new(s.clone(), QuadParams::default()).unwrap();
    assert!(c.solvers.condensed.is_none());
    let mut x0 = State::zeros();
    x0[2] = 1.0;
    let sol = c.solve(&x0, 0.0, ReferenceWindow::Trajectory(&Reference::Figure8));
    assert!(!sol.fallback && sol.qp_iterations > 0, "{:?}", sol.status);
    s.qp.condensing = true;
    assert!(matches!(
        Nmpc::new(s, QuadParams::default()),
        Err(NmpcError::InvalidSetting {
            name: "horizon",
            ..
        })
    ));
}

#[test]
fn inactive_soft_constraints_keep_the_shortcut() {
    let mut s = NmpcSettings::tuned();
    s.soft.tilt_max = Some(1.2);
    s.soft.altitude_min = Some(-10.0);
    let mut x0 = State::zeros();
    x0[2] = 1.0;
    let r = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
    check_paths(s, x0, &r, true);
}
