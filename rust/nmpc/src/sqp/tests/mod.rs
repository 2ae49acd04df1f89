//! The QP paths (sparse Clarabel, condensed Clarabel, the shortcut on the condensed Hessian and
//! by the Riccati recursion) solve the same QP: one SQP step from the same iterate gives the
//! same QP cost, primal and dual solution (to Clarabel's accuracy on this ill-conditioned
//! QP: the rates carry no weight, so the cost is flat to 1e-9 along some input directions; the
//! two shortcuts agree to rounding).

use nalgebra::Vector3;
use quadnmpc_plant::{QuadParams, Reference, State, NU, NX};

use super::*;
use crate::error::NmpcError;
use crate::qp::Layout;
use crate::settings::{HessianApprox, NmpcSettings, ShortcutSolver, SqpMode};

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
fn exact_hessian_qp(
    condensing: bool,
    shortcut: bool,
    solver: ShortcutSolver,
    x0: &State,
    x1: &State,
) -> QpRun {
    let mut s = NmpcSettings::paper();
    s.qp.shortcut_solver = solver;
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

/// `s` with the shortcut's linear algebra `solver`.
fn with_solver(s: &NmpcSettings, solver: ShortcutSolver) -> NmpcSettings {
    let mut s = s.clone();
    s.qp.shortcut_solver = solver;
    s
}

fn check_paths(s: NmpcSettings, x0: State, r: &Reference, expect_shortcut: bool) {
    let sparse = one_qp(s.clone(), false, false, &x0, r);
    let condensed = one_qp(s.clone(), true, false, &x0, r);
    let shortcut = one_qp(
        with_solver(&s, ShortcutSolver::Condensed),
        true,
        true,
        &x0,
        r,
    );
    let riccati = one_qp(
        with_solver(&s, ShortcutSolver::Riccati),
        false,
        true,
        &x0,
        r,
    );
    // The default: the shortcut, else Clarabel on the sparse QP.
    let default = one_qp(s, false, true, &x0, r);
    assert!(sparse.ipm_iterations > 0 && condensed.ipm_iterations > 0);
    assert_eq!(shortcut.ipm_iterations == 0, expect_shortcut);
    assert_eq!(riccati.ipm_iterations == 0, expect_shortcut);
    assert_eq!(default.ipm_iterations == 0, expect_shortcut);
    if expect_shortcut {
        // Both shortcuts solve the same equality-constrained QPs exactly.
        assert_same(&shortcut, &riccati, 1e-9, "riccati vs condensed shortcut");
    }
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
    assert_same(&sparse, &riccati, tol, "riccati");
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
    let auto = ShortcutSolver::Auto;
    let sparse = exact_hessian_qp(false, false, auto, &x0, &x1);
    let condensed = exact_hessian_qp(true, false, auto, &x0, &x1);
    let shortcut = exact_hessian_qp(true, true, ShortcutSolver::Condensed, &x0, &x1);
    let riccati = exact_hessian_qp(false, true, ShortcutSolver::Riccati, &x0, &x1);
    let default = exact_hessian_qp(false, true, auto, &x0, &x1);
    assert_eq!(shortcut.ipm_iterations, 0);
    assert_eq!(riccati.ipm_iterations, 0);
    assert_eq!(default.ipm_iterations, 0);
    // (Rounding on this ill-conditioned QP differs between the dense Cholesky solve and the
    // recursion: 1.6e-9 relative measured.)
    assert_same(&riccati, &default, 1e-12, "default");
    assert_same(&shortcut, &riccati, 1e-8, "riccati");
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
    let lay = Layout::new(&s, false);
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
fn long_horizons_skip_the_condensed_shortcut_and_reject_condensing() {
    let mut s = NmpcSettings::paper();
    s.horizon = crate::MAX_CONDENSED_HORIZON + 1;
    let mut x0 = State::zeros();
    x0[2] = 1.0;
    let r = Reference::Figure8;
    let mut c = Nmpc::new(
        with_solver(&s, ShortcutSolver::Condensed),
        QuadParams::default(),
    )
    .unwrap();
    assert!(c.solvers.condensed.is_none() && c.solvers.riccati.is_none());
    let sol = c.solve(&x0, 0.0, ReferenceWindow::Trajectory(&r));
    assert!(!sol.fallback && sol.qp_iterations > 0, "{:?}", sol.status);
    // The default takes the Riccati shortcut, at any horizon.
    let mut c = Nmpc::new(s.clone(), QuadParams::default()).unwrap();
    assert!(c.solvers.condensed.is_none() && c.solvers.riccati.is_some());
    let sol = c.solve(&x0, 0.0, ReferenceWindow::Trajectory(&r));
    assert!(!sol.fallback && sol.qp_iterations == 0, "{:?}", sol.status);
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

/// The line search on the ℓ1 merit `φ = J + μ‖c‖₁`, checked on a controller whose iterate and
/// step are set by hand.
mod line_search {
    use approx::assert_relative_eq;

    use super::merit::Decrease;
    use super::*;

    /// A controller at the cold start from hover at the origin (zero defects), with a zero
    /// linear cost term so that `J(z) = const + ½ Σ pᵢ zᵢ²`.
    fn at_cold_start() -> Nmpc {
        let mut c = Nmpc::new(NmpcSettings::tuned(), QuadParams::default()).unwrap();
        c.it.x0 = State::zeros();
        c.cold_start();
        c.qp.q.iter_mut().for_each(|v| *v = 0.0);
        c.ws.dz.iter_mut().for_each(|v| *v = 0.0);
        c
    }

    /// The line search at `it.z` as a solve runs it: after the linearisation that leaves
    /// `‖c(it.z)‖₁` in `defect_lin`.
    fn search(c: &mut Nmpc, mu: f64) -> merit::Step {
        c.ws.defect_lin = c.defect_l1(&c.it.z);
        c.line_search(mu, false)
    }

    fn merit(c: &Nmpc, mu: f64, z: &[f64]) -> f64 {
        c.cost(z) + mu * c.defect_l1(z)
    }

    /// The linearisation leaves `‖c(z)‖₁` of its iterate in `defect_lin` (the line search's
    /// `c0`): at a point with defects at two stages, both integrators.
    #[test]
    fn the_linearisation_records_the_defect_norm_of_its_iterate() {
        for settings in [NmpcSettings::tuned(), NmpcSettings::paper()] {
            let mut c = Nmpc::new(settings, QuadParams::default()).unwrap();
            c.it.x0 = State::zeros();
            c.cold_start();
            let (o1, o5) = (c.st.lay.x(1), c.st.lay.x(5));
            c.it.z[o1] += 0.1;
            c.it.z[o5 + 7] -= 0.3;
            c.linearize();
            let want = c.defect_l1(&c.it.z);
            assert!(want > 0.4, "‖c‖₁ = {want}");
            assert_relative_eq!(c.ws.defect_lin, want, max_relative = 1e-12);
        }
    }

    /// Along a step that closes the shooting defects, the slope the Armijo test uses is the
    /// merit's one-sided derivative `∇J·Δz − μ‖c‖₁` (central finite difference, h = 1e-7).
    #[test]
    fn slope_is_the_merit_derivative_along_a_defect_closing_step() {
        let mut c = at_cold_start();
        let o = c.st.lay.x(1);
        c.it.z[o] += 0.1; // X₁'s x position off the simulated trajectory: ‖c‖₁ = 0.2
        c.ws.dz[o] = -0.1; // the step back onto it
        let mu = 50.0;
        let c0 = c.defect_l1(&c.it.z);
        assert!((c0 - 0.2).abs() < 1e-9, "‖c‖₁ = {c0}");
        let h = 1e-7;
        let trial = |a: f64| -> Vec<f64> {
            c.it.z
                .iter()
                .zip(&c.ws.dz)
                .map(|(z, d)| z + a * d)
                .collect()
        };
        let fd = (merit(&c, mu, &trial(h)) - merit(&c, mu, &c.it.z)) / h;
        let slope = c.merit_slope(mu, c0);
        assert!(slope < -0.9 * mu * c0, "slope {slope}");
        assert_relative_eq!(slope, fd, max_relative = 1e-4);
    }

    /// A step four times the minimiser of the cost along one input: φ(α) − φ(0) ∝ 8α² − 4α, so
    /// α = 1 and α = ½ fail the Armijo test and α = ¼ (the third trial) passes it.
    #[test]
    fn backtracks_to_the_first_step_that_decreases_the_merit_enough() {
        let mut c = at_cold_start();
        let i = c.st.lay.u(0);
        let p = c.st.pdiag[i];
        assert!(p > 0.0);
        c.ws.dz[i] = -4.0 * c.it.z[i]; // gradient p·zᵢ, Newton step −zᵢ
        let step = search(&mut c, 0.0);
        assert_eq!(step.decrease, Decrease::Accepted);
        assert_eq!(step.alpha, 0.25);
        // The accepted trial point is z + αΔz, with the merit below φ(0).
        let want: Vec<f64> =
            c.it.z
                .iter()
                .zip(&c.ws.dz)
                .map(|(z, d)| z + 0.25 * d)
                .collect();
        assert_eq!(c.ws.ztrial, want);
        assert!(merit(&c, 0.0, &want) < merit(&c, 0.0, &c.it.z));
    }

    /// The Armijo test itself: along `Δz = −t·zᵢ` on one input, `φ(α) − φ(0) = p zᵢ² (½t²α² − tα)`
    /// and `φ'(0) = −t p zᵢ²`, so α passes `φ(α) ≤ φ(0) + armijo·α·φ'` iff
    /// `tα ≤ 2(1 − armijo)`: `t = 2 − 3·armijo` takes the full step, `t = 2 − armijo` and
    /// `t = 4 − 8·armijo` (which the test at α = ½ takes, but not with `armijo/α` for
    /// `armijo·α`) take α = ½.
    #[test]
    fn a_step_passes_iff_it_gives_armijo_times_the_predicted_decrease() {
        for (t_of, want) in [((2.0, 3.0), 1.0), ((2.0, 1.0), 0.5), ((4.0, 8.0), 0.5)] {
            let mut c = at_cold_start();
            let i = c.st.lay.u(0);
            let t = t_of.0 - t_of.1 * c.settings.armijo;
            c.ws.dz[i] = -t * c.it.z[i];
            let step = search(&mut c, 0.0);
            assert_eq!(step.decrease, Decrease::Accepted);
            assert_eq!(step.alpha, want, "t = {t}");
        }
    }

    /// A direction along which the merit does not decrease at all (the null step at an
    /// infeasible iterate: model slope `−μ‖c‖₁ < 0`, yet φ(α) = φ(0)) is backtracked down to
    /// `min_step` = 1/64, which is taken and reported as insufficient decrease.
    #[test]
    fn a_step_without_decrease_ends_at_min_step_with_insufficient_decrease() {
        let mut c = at_cold_start();
        let o = c.st.lay.x(1);
        c.it.z[o] += 0.1;
        let step = search(&mut c, 10.0);
        assert_eq!(step.decrease, Decrease::Insufficient);
        assert_eq!(step.alpha, c.settings.min_step);
        assert_eq!(step.alpha, 1.0 / 64.0);
    }

    /// A controller at the cold start from hover at the origin with a ball 0.5 m away along x
    /// (radius 0.3; the vehicle's 0.3: clearance −0.1 at every predicted position, 0.2 inside
    /// the 0.1 m margin).
    fn inside_the_margin() -> (Nmpc, quadnmpc_plant::scene::Scene) {
        use quadnmpc_plant::scene::{Obstacle, Scene};
        let ball = Obstacle::Sphere {
            center: [0.5, 0.0, 0.0],
            radius: 0.3,
        };
        let scene = Scene::new(vec![ball], None, 0.3).unwrap();
        let mut c =
            Nmpc::with_scene(NmpcSettings::tuned(), QuadParams::default(), scene.clone()).unwrap();
        c.it.x0 = State::zeros();
        c.cold_start();
        c.ws.dz.iter_mut().for_each(|v| *v = 0.0);
        (c, scene)
    }

    /// The ℓ1 merit's constraint term counts how far each predicted position is inside the
    /// margin beyond its stage's slack, `Σ_k max(0, margin − c(p_k) − s_k)`: at the cold start
    /// (no shooting defects) it is that sum from the scene's clearance, and a slack pays for
    /// its stage's share (up to all of it, not beyond).
    #[test]
    fn the_merit_counts_the_plan_inside_the_obstacle_margin() {
        let (mut c, scene) = inside_the_margin();
        let lay = &c.st.lay;
        let (n, sj) = (lay.n, lay.s_obs.expect("obstacle slacks"));
        let margin = c.settings.soft.obstacles.margin;
        let inside = |c: &Nmpc, k: usize| {
            let o = c.st.lay.x(k + 1);
            let p = nalgebra::Vector3::new(c.it.z[o], c.it.z[o + 1], c.it.z[o + 2]);
            margin - scene.clearance(&p)
        };
        let want: f64 = (0..n).map(|k| inside(&c, k)).sum();
        assert!((want - 0.2 * n as f64).abs() < 1e-3, "Σ inside = {want}");
        assert_relative_eq!(c.defect_l1(&c.it.z), want, max_relative = 1e-12);
        let (s3, s5) = (lay.slack(3, sj), lay.slack(5, sj));
        c.it.z[s3] = 0.05;
        c.it.z[s5] = 1.0; // more than stage 5 needs: its term is 0, not negative
        let paid = want - 0.05 - inside(&c, 5);
        assert_relative_eq!(c.defect_l1(&c.it.z), paid, max_relative = 1e-12);
    }

    /// A step that drops the slacks paying for a plan inside the margin lowers the cost (the
    /// slacks' penalty) but not the merit: the line search backtracks to `min_step` and reports
    /// insufficient decrease (a merit blind to the obstacle rows would take the full step).
    #[test]
    fn the_line_search_rejects_dropping_the_slacks_inside_the_margin() {
        let (mut c, scene) = inside_the_margin();
        let lay = &c.st.lay;
        let sj = lay.s_obs.expect("obstacle slacks");
        let margin = c.settings.soft.obstacles.margin;
        for k in 0..lay.n {
            let (o, i) = (lay.x(k + 1), lay.slack(k, sj));
            let p = nalgebra::Vector3::new(c.it.z[o], c.it.z[o + 1], c.it.z[o + 2]);
            // exactly what the stage is inside the margin: no violation, and any shorter slack
            // is one
            c.it.z[i] = margin - scene.clearance(&p);
            c.ws.dz[i] = -c.it.z[i];
        }
        assert!(c.defect_l1(&c.it.z) < 1e-12);
        let full: Vec<f64> = c.it.z.iter().zip(&c.ws.dz).map(|(z, d)| z + d).collect();
        assert!(c.cost(&full) < c.cost(&c.it.z), "the step lowers the cost");
        let mu = 1e6;
        assert!(merit(&c, mu, &full) > merit(&c, mu, &c.it.z));
        let step = search(&mut c, mu);
        assert_eq!(step.decrease, Decrease::Insufficient);
        assert_eq!(step.alpha, c.settings.min_step);
    }

    /// An ascent direction of the merit (positive model slope) is taken whole, unexamined.
    #[test]
    fn an_ascent_direction_is_taken_whole() {
        let mut c = at_cold_start();
        let i = c.st.lay.u(0);
        c.ws.dz[i] = c.it.z[i];
        let step = search(&mut c, 0.0);
        assert_eq!(step.decrease, Decrease::Accepted);
        assert_eq!(step.alpha, 1.0);
    }
}

/// Which start a solve takes: the stored plan shifted by `s` whole steps while `s < N`, the cold
/// start once the plan is N or more steps old.
mod warm_start {
    use super::warm::Start;
    use super::*;

    #[test]
    fn a_plan_is_reused_for_fewer_than_n_steps_then_dropped() {
        let mut c = Nmpc::new(NmpcSettings::tuned(), QuadParams::default()).unwrap();
        let r = Reference::Figure8;
        let sol = c.solve(&State::zeros(), 0.0, ReferenceWindow::Trajectory(&r));
        assert!(!sol.fallback, "{sol:?}");
        let (n, dt) = (c.st.lay.n, c.settings.dt);
        assert_eq!(c.plan_shift((n - 1) as f64 * dt), Some(n - 1));
        assert_eq!(c.initial_guess(0.0), Start::Warm);
        assert_eq!(c.initial_guess((n - 1) as f64 * dt), Start::Warm);
        assert_eq!(c.initial_guess(n as f64 * dt), Start::Cold);
        assert_eq!(c.initial_guess(3.0 * n as f64 * dt), Start::Cold);
        // A plan from the future is never shifted backwards.
        assert_eq!(c.plan_shift(-dt), None);
        assert_eq!(c.initial_guess(-dt), Start::Cold);
    }

    /// The cold start simulates hover thrust forward from `x0`: from a moving state the planned
    /// states drift with the velocity instead of repeating `x0`.
    #[test]
    fn the_cold_start_is_the_forward_simulation_of_hover_thrust() {
        let mut c = Nmpc::new(NmpcSettings::tuned(), QuadParams::default()).unwrap();
        let mut x0 = State::zeros();
        x0[2] = 1.0;
        x0[6] = 1.0; // 1 m/s along x
        c.it.x0 = x0;
        c.cold_start();
        let hover = c.st.hover;
        let mut x = x0;
        for k in 0..c.st.lay.n {
            assert_eq!(c.uk(&c.it.z, k), hover);
            x = c.model_step(&x, &hover);
            assert_eq!(c.xk(&c.it.z, k + 1), x, "stage {}", k + 1);
        }
        assert!(
            x[0] > 0.5 * c.st.lay.n as f64 * c.settings.dt,
            "x position {}",
            x[0]
        );
    }

    /// The warm start shifts the stored plan by `s` stages: inputs, slacks and every per-stage
    /// multiplier block (dynamics, input bounds, tilt, altitude, input rate, slack bounds) come
    /// from `s` stages later (the last stage repeated), states too, and the states past the
    /// plan's end are the model's prediction from the stage before.
    #[test]
    fn the_warm_start_shifts_every_stage_block_of_the_plan() {
        let mut s = NmpcSettings::paper();
        s.soft.tilt_max = Some(0.5);
        s.soft.altitude_min = Some(-10.0);
        s.soft.input_rate_max = Some(1e4);
        let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
        let r = Reference::Figure8;
        let mut x0 = State::zeros();
        x0[6] = 0.5;
        let sol = c.solve(&x0, 0.0, ReferenceWindow::Trajectory(&r));
        assert!(!sol.fallback, "{sol:?}");
        // Distinct multipliers, so that any mix-up of rows shows.
        for (j, y) in c.mem.plan_y.iter_mut().enumerate() {
            *y = 1.0 + j as f64;
        }
        let (n, dt) = (c.st.lay.n, c.settings.dt);
        let lay = c.st.lay.clone();
        assert!(lay.ns > 0 && lay.s_tilt.is_some() && lay.s_alt.is_some() && lay.s_rate.is_some());
        let shift = 3;
        assert_eq!(c.initial_guess(shift as f64 * dt), Start::Warm);
        let (plan_z, plan_y) = (c.mem.plan_z.clone(), c.mem.plan_y.clone());
        for k in 0..n {
            let src = (k + shift).min(n - 1);
            assert_eq!(c.uk(&c.it.z, k), c.uk(&plan_z, src), "input {k}");
            for j in 0..lay.ns {
                assert_eq!(
                    c.it.z[lay.slack(k, j)],
                    plan_z[lay.slack(src, j)],
                    "slack {k},{j}"
                );
            }
        }
        for k in 1..=n {
            if k + shift <= n {
                assert_eq!(c.xk(&c.it.z, k), c.xk(&plan_z, k + shift), "state {k}");
            } else {
                let xp = c.xk(&c.it.z, k - 1);
                let up = c.uk(&c.it.z, k - 1);
                assert_eq!(c.xk(&c.it.z, k), c.model_step(&xp, &up), "state {k}");
            }
        }
        let blocks = [
            (0, NX),
            (lay.meq, 2 * NU),
            (lay.row_tilt, 4),
            (lay.row_alt, 1),
            (lay.row_rate, 2 * NU),
            (lay.row_slack, lay.ns),
        ];
        let mut rows = 0;
        for (start, w) in blocks {
            for k in 0..n {
                let src = (k + shift).min(n - 1);
                for i in 0..w {
                    assert_eq!(c.it.y[start + k * w + i], plan_y[start + src * w + i]);
                }
            }
            rows += n * w;
        }
        assert_eq!(rows, c.it.y.len(), "the blocks cover every row");
    }

    /// The fallback input follows the same rule: the plan shifted by `s < N` stages, else hover.
    #[test]
    fn the_fallback_uses_the_plan_for_fewer_than_n_steps_then_hover() {
        let mut c = Nmpc::new(NmpcSettings::tuned(), QuadParams::default()).unwrap();
        let r = Reference::Figure8;
        let sol = c.solve(&State::zeros(), 0.0, ReferenceWindow::Trajectory(&r));
        assert!(!sol.fallback, "{sol:?}");
        let (n, dt) = (c.st.lay.n, c.settings.dt);
        let info = warm::FallbackInfo {
            status: SolveStatus::QpFailure,
            qp_iterations: 0,
            qp_status: None,
        };
        let plan_z = c.mem.plan_z.clone();
        let late = c.fallback((n - 1) as f64 * dt, info, std::time::Instant::now());
        assert!(late.fallback);
        assert_eq!(late.u_pred, vec![c.uk(&plan_z, n - 1); n]);
        assert_ne!(late.u_pred[0], c.st.hover);
        let mid = c.fallback(2.0 * dt, info, std::time::Instant::now());
        assert_eq!(mid.x_pred[0], State::zeros());
        for k in 0..n {
            assert_eq!(
                mid.u_pred[k],
                c.uk(&plan_z, (k + 2).min(n - 1)),
                "input {k}"
            );
            assert_eq!(
                mid.x_pred[k + 1],
                c.xk(&plan_z, (k + 3).min(n)),
                "state {}",
                k + 1
            );
        }
        let stale = c.fallback(n as f64 * dt, info, std::time::Instant::now());
        assert_eq!(stale.u_pred, vec![c.st.hover; n]);
        assert_eq!(stale.u, c.st.hover);
    }
}

/// The scaled KKT residual and what a rejected call leaves behind.
mod residual {
    use approx::assert_relative_eq;

    use super::*;

    fn converged() -> Nmpc {
        let mut s = NmpcSettings::paper();
        s.tol_kkt = 1e-6;
        s.max_sqp_iterations = 30;
        let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
        let r = Reference::Figure8;
        let sol = c.solve(&State::zeros(), 0.0, ReferenceWindow::Trajectory(&r));
        assert_eq!(sol.status, SolveStatus::Converged, "{sol:?}");
        c
    }

    /// A multiplier λ on an inactive input bound (slack > 1) makes complementarity the largest
    /// term: the residual is `|y·slack| / (1 + ‖q‖∞)`.
    #[test]
    fn complementarity_of_an_inactive_bound_is_scaled_by_one_plus_q_norm() {
        let mut c = converged();
        c.linearize();
        assert!(c.kkt() < 1e-3, "{}", c.kkt());
        let row = c.st.lay.meq; // first input-bound row (stage 0)
        let mut az = vec![0.0; c.st.lay.m()];
        c.qp.a.mul(&c.it.z, &mut az);
        let slack = c.qp.b[row] - az[row];
        assert!(slack > 1.0, "slack {slack}");
        c.it.y[row] += 1e3;
        let scale = 1.0 + c.qp.q_norm;
        assert!(c.qp.q_norm > 1.0, "‖q‖∞ = {}", c.qp.q_norm);
        assert_relative_eq!(c.kkt(), c.it.y[row] * slack / scale, max_relative = 1e-12);
    }

    /// A negative multiplier −λ on an input-bound row breaks the dual sign by λ: the residual is
    /// the largest of `|y·slack|`, `λ` (dual sign) and `|λ + y_old|·‖A_r‖∞ = λ + y_old`
    /// (stationarity, a bound row has one ±1), each over `1 + ‖q‖∞`. On the bound row with the
    /// smallest slack and λ = ½(1 + ‖q‖∞) the dual-sign term is the one that matters.
    #[test]
    fn a_negative_multiplier_is_a_dual_sign_violation_scaled_by_one_plus_q_norm() {
        let mut c = converged();
        c.linearize();
        let lay = &c.st.lay;
        let mut az = vec![0.0; lay.m()];
        c.qp.a.mul(&c.it.z, &mut az);
        let rows = lay.meq..lay.meq + 2 * NU * lay.n;
        let slack_of = |r: usize| c.qp.b[r] - az[r];
        let row = rows
            .min_by(|&a, &b| slack_of(a).total_cmp(&slack_of(b)))
            .unwrap();
        let slack = slack_of(row);
        let scale = 1.0 + c.qp.q_norm;
        let lambda = 0.5 * scale;
        let y_old = c.it.y[row];
        assert!(
            (0.0..1.0).contains(&slack) && y_old.abs() < 0.1 * lambda,
            "{slack} {y_old}"
        );
        c.it.y[row] = -lambda;
        let want = (lambda + y_old).abs().max(lambda * slack).max(lambda) / scale;
        assert_relative_eq!(c.kkt(), want, max_relative = 1e-3);
    }

    /// A call with a non-finite state answers with the fallback, which becomes the last
    /// solution; no input counts as applied.
    #[test]
    fn a_rejected_state_leaves_its_fallback_as_the_last_solution() {
        let mut c = converged();
        let r = Reference::Figure8;
        let mut bad = State::zeros();
        bad[3] = f64::NAN;
        let sol = c.solve(&bad, 0.1, ReferenceWindow::Trajectory(&r));
        assert!(sol.fallback);
        assert_eq!(sol.status, SolveStatus::NonFiniteData);
        let last = c.last_solution().unwrap(); // (NaN cost and residual: compare fields)
        assert_eq!(
            (last.status, last.fallback, last.u),
            (sol.status, true, sol.u)
        );
        assert_eq!(last.u_pred, sol.u_pred);
        assert!(c.mem.last_applied.is_none());
        assert_eq!(c.mem.u_prev_applied, sol.u);
    }
}

mod jacobian_reuse;

mod obstacle_shortcut;

mod deadline;

/// The exact Hessian convexified block by block of its structure is the one convexified
/// whole: on both presets' models (Euler and RK4 with substeps), at a random iterate with
/// random multipliers.
mod curvature_blocks {
    use super::*;

    fn exact_p(s: &NmpcSettings, one_block: bool) -> (Vec<f64>, Vec<f64>, usize) {
        let mut c = Nmpc::new(s.clone(), QuadParams::default()).unwrap();
        if one_block {
            let (m, m0) = (c.st.nl.len(), c.st.nl.len() - c.st.nl_u);
            c.st.blocks = vec![(0..m).collect()];
            c.st.blocks0 = vec![(0..m0).collect()];
        }
        let mut seed = 0xb10c_u64;
        for v in c.it.z.iter_mut() {
            *v = structure::lcg(&mut seed);
        }
        for k in 0..c.st.lay.n {
            // Inputs near hover, so that the thrust terms dominate as in flight.
            for j in 0..NU {
                c.it.z[c.st.lay.u(k) + j] = 20.0 + 5.0 * structure::lcg(&mut seed);
            }
        }
        for v in c.it.y.iter_mut() {
            *v = 3.0 * structure::lcg(&mut seed);
        }
        c.linearize();
        c.exact_hessian();
        (c.qp.p.trip.clone(), c.qp.q_qp.clone(), c.st.blocks.len())
    }

    #[test]
    fn blockwise_convexification_is_the_whole_one() {
        for (name, s) in [
            ("paper", NmpcSettings::paper()),
            (
                "tuned",
                NmpcSettings {
                    hessian: HessianApprox::Exact,
                    ..NmpcSettings::tuned()
                },
            ),
        ] {
            let (p_blocks, q_blocks, nblocks) = exact_p(&s, false);
            let (p_whole, q_whole, _) = exact_p(&s, true);
            let (ep, sp) = max_diff(&p_whole, &p_blocks);
            let (eq, sq) = max_diff(&q_whole, &q_blocks);
            assert!(ep <= 1e-9 * sp, "{name}: P {ep:e} (scale {sp})");
            assert!(eq <= 1e-9 * sq, "{name}: q {eq:e} (scale {sq})");
            // The curvature has off-diagonal structure (not a trivially blockwise test).
            assert!(p_whole[c_nz(&s)..].iter().any(|v| v.abs() > 1e-6), "{name}");
            if name == "paper" {
                // Euler: attitude and inputs apart from the rates.
                assert!(nblocks >= 2, "{name}: {nblocks} blocks");
            }
        }
    }

    fn c_nz(s: &NmpcSettings) -> usize {
        Layout::new(s, false).nz
    }
}
