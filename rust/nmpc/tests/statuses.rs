//! Statuses that need a provoked situation: a step accepted without sufficient decrease, a QP
//! failure after the first SQP iteration (injected), an interrupted solve.

use nalgebra::Vector3;
use quadnmpc_nmpc::{
    solve_batch, solve_batch_interruptible, BatchReference, Nmpc, NmpcSettings, QpStatus,
    ReferenceWindow, SolveStatus,
};
use quadnmpc_plant::{AttitudeRef, QuadParams, Reference, State};

fn one_step(min_step: f64, line_search: bool, target_x: f64) -> quadnmpc_nmpc::NmpcSolution {
    let mut s = NmpcSettings::paper();
    s.min_step = min_step;
    s.line_search = line_search;
    s.max_sqp_iterations = 1;
    let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
    let mut x = State::zeros();
    x[2] = 1.0;
    let r = Reference::hover(Vector3::new(target_x, 0.0, 1.0), 0.0);
    c.solve(&x, 0.0, ReferenceWindow::Trajectory(&r))
}

#[test]
fn a_step_without_sufficient_decrease_is_reported() {
    // 1 m off the reference from hover: the full Gauss–Newton step increases the ℓ1 merit
    // (shooting defects appear). With min_step = 1 the line search may not backtrack, takes the
    // full step anyway, and the solve ends right after it.
    let unverified = one_step(1.0, true, 1.0);
    assert_eq!(unverified.status, SolveStatus::InsufficientDecrease);
    assert!(!unverified.fallback && unverified.sqp_iterations == 1);
    // The step taken is the full step (the plan of a solve without line search).
    let full = one_step(1.0, false, 1.0);
    assert_eq!(full.status, SolveStatus::MaxIterations);
    assert_eq!(unverified.u_pred, full.u_pred);
    // Allowed to backtrack, the line search finds a decrease: plain iteration limit.
    let backtracked = one_step(1.0 / 64.0, true, 1.0);
    assert_eq!(backtracked.status, SolveStatus::MaxIterations);
    assert_ne!(backtracked.u_pred, full.u_pred);
    // 1 cm off, the full step decreases the merit.
    assert_eq!(one_step(1.0, true, 0.01).status, SolveStatus::MaxIterations);
    assert_eq!(
        SolveStatus::InsufficientDecrease.name(),
        "insufficient_decrease"
    );
}

fn failing_at(iteration: u32) -> NmpcSettings {
    let mut s = NmpcSettings::paper();
    s.qp.fail_at_iteration = Some(iteration);
    s
}

#[test]
fn a_qp_failure_after_the_first_iteration_keeps_the_iterate() {
    let r = Reference::Figure8;
    let mut x = State::zeros();
    x[2] = 0.5;
    let good = Nmpc::new(NmpcSettings::paper(), QuadParams::default())
        .unwrap()
        .solve(&x, 0.0, ReferenceWindow::Trajectory(&r));
    assert!(good.sqp_iterations >= 2, "{good:?}");

    let first = Nmpc::new(failing_at(0), QuadParams::default())
        .unwrap()
        .solve(&x, 0.0, ReferenceWindow::Trajectory(&r));
    assert_eq!(first.status, SolveStatus::QpFailure);
    assert!(first.fallback && first.sqp_iterations == 0);
    assert_eq!(first.qp_status, Some(QpStatus::Injected));

    let later = Nmpc::new(failing_at(1), QuadParams::default())
        .unwrap()
        .solve(&x, 0.0, ReferenceWindow::Trajectory(&r));
    assert_eq!(later.status, SolveStatus::QpFailure);
    assert!(!later.fallback && later.sqp_iterations == 1, "{later:?}");
    assert_eq!(later.qp_status, Some(QpStatus::Injected));
    assert!(later.cost.is_finite() && later.u != first.u);

    // The batch reports each item's own fallback flag, not one inferred from its status.
    let states: Vec<f64> = x.iter().copied().chain(x.iter().copied()).collect();
    let mut u = vec![0.0; 8];
    for (s, single) in [(failing_at(0), &first), (failing_at(1), &later)] {
        let items = solve_batch(
            &s,
            &QuadParams::default(),
            &states,
            &[0.0, 0.0],
            BatchReference::Trajectory(&r),
            &mut u,
        )
        .unwrap();
        for item in &items {
            assert_eq!(item.status, single.status);
            assert_eq!(item.fallback, single.fallback);
        }
        assert_eq!(&u[..4], single.u.as_slice());
    }
}

#[test]
fn clarabel_statuses_are_kept_typed() {
    // Clarabel allowed one interior-point iteration: its own status, not a string.
    let mut s = NmpcSettings::paper();
    s.qp.max_iter = 1;
    s.qp.unconstrained_shortcut = false;
    let sol = Nmpc::new(s, QuadParams::default()).unwrap().solve(
        &State::zeros(),
        0.0,
        ReferenceWindow::Trajectory(&Reference::Spiral),
    );
    assert_eq!(
        sol.qp_status,
        Some(QpStatus::Clarabel(
            clarabel::solver::SolverStatus::MaxIterations
        ))
    );
    assert_eq!(sol.qp_status.unwrap().name(), "max_iterations");
    // Near the reference the shortcut answers.
    let ref_state = State::from_fn(|i, _| if i == 2 { 1.0 } else { 0.0 });
    let r = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
    let sol = Nmpc::new(NmpcSettings::tuned(), QuadParams::default())
        .unwrap()
        .solve(&ref_state, 0.0, ReferenceWindow::Trajectory(&r));
    assert!(
        matches!(sol.qp_status, None | Some(QpStatus::Shortcut)),
        "{sol:?}"
    );
}

#[test]
fn an_interrupt_stops_between_iterations() {
    let mut s = NmpcSettings::paper();
    s.tol_kkt = 1e-12;
    s.tol_step = 1e-14;
    s.max_sqp_iterations = 50;
    let r = Reference::Figure8;
    let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
    let mut calls = 0;
    let sol = c.solve_interruptible(
        &State::zeros(),
        0.0,
        ReferenceWindow::Trajectory(&r),
        &mut || {
            calls += 1;
            calls == 3
        },
    );
    assert_eq!(sol.status, SolveStatus::Interrupted);
    assert_eq!(calls, 3);
    assert_eq!(sol.sqp_iterations, 3);
    assert!(!sol.fallback && sol.kkt_residual.is_finite());
    // The same solve never interrupted is the plain solve, bit for bit.
    let mut a = Nmpc::new(c.settings().clone(), QuadParams::default()).unwrap();
    let mut b = Nmpc::new(c.settings().clone(), QuadParams::default()).unwrap();
    let sa = a.solve(&State::zeros(), 0.0, ReferenceWindow::Trajectory(&r));
    let sb = b.solve_interruptible(
        &State::zeros(),
        0.0,
        ReferenceWindow::Trajectory(&r),
        &mut || false,
    );
    assert_eq!((sa.u_pred, sa.status), (sb.u_pred, sb.status));
}

#[test]
fn an_interrupted_batch_stops_and_an_uninterrupted_one_is_the_plain_batch() {
    use std::sync::atomic::{AtomicU32, Ordering};
    let s = NmpcSettings::tuned();
    let p = QuadParams::default();
    let n = 8;
    let states: Vec<f64> = (0..n * 12).map(|i| 0.01 * (i % 12) as f64).collect();
    let t: Vec<f64> = (0..n).map(|i| 0.3 * i as f64).collect();
    let r = BatchReference::Trajectory(&Reference::Figure8);
    let (mut u1, mut u2) = (vec![0.0; n * 4], vec![0.0; n * 4]);
    let plain = solve_batch(&s, &p, &states, &t, r, &mut u1).unwrap();
    let never = solve_batch_interruptible(&s, &p, &states, &t, r, &mut u2, &|| false).unwrap();
    assert_eq!(plain, never);
    assert_eq!(u1, u2);
    // Stop after a few checks: the remaining items are interrupted, and every input is safe.
    let checks = AtomicU32::new(0);
    let stop = || checks.fetch_add(1, Ordering::Relaxed) >= 3;
    let items = solve_batch_interruptible(&s, &p, &states, &t, r, &mut u2, &stop).unwrap();
    assert!(items.iter().any(|i| i.status == SolveStatus::Interrupted));
    assert!(u2
        .iter()
        .all(|v| v.is_finite() && (0.0..=100.0).contains(v)));
}

#[test]
fn a_solve_whose_last_allowed_step_meets_the_tolerance_is_converged() {
    // Uncapped, the solve converges by the KKT test at the start of iteration n (after n QPs).
    // Capped at n iterations, the same n steps are taken and the final iterate's residual is
    // evaluated after the loop: it meets the tolerance, so the status is Converged, not
    // MaxIterations.
    let r = Reference::Figure8;
    let mut x = r.state(1.0, AttitudeRef::Zero, &QuadParams::default());
    x[0] += 0.05;
    let solve = |cap: u32| {
        let mut s = NmpcSettings::tuned();
        s.max_sqp_iterations = cap;
        let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
        c.solve(&x, 1.0, ReferenceWindow::Trajectory(&r))
    };
    let free = solve(10);
    assert_eq!(free.status, SolveStatus::Converged);
    let n = free.sqp_iterations;
    assert!(n >= 2 && free.kkt_residual <= NmpcSettings::tuned().tol_kkt);
    let capped = solve(n);
    assert_eq!(capped.status, SolveStatus::Converged);
    assert_eq!((capped.sqp_iterations, capped.u), (n, free.u));
    let short = solve(n - 1);
    assert_eq!(short.status, SolveStatus::MaxIterations);
    assert!(short.kkt_residual > NmpcSettings::tuned().tol_kkt);
}
