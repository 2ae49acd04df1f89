//! Failure injection: every failure yields a flagged, finite, in-bound fallback and no panic.

use nalgebra::Vector3;
use quadnmpc_nmpc::{
    solve_batch, BatchReference, Nmpc, NmpcSettings, ReferenceWindow, SolveStatus,
};
use quadnmpc_plant::{Input, QuadParams, Reference, State};

fn in_bounds(u: &Input) -> bool {
    u.iter().all(|v| v.is_finite() && (0.0..=100.0).contains(v))
}

fn nmpc(s: NmpcSettings) -> Nmpc {
    Nmpc::new(s, QuadParams::default()).unwrap()
}

#[test]
fn nan_state_gives_hover_fallback_without_plan() {
    for s in [NmpcSettings::paper(), NmpcSettings::tuned()] {
        let mut c = nmpc(s);
        let mut x = State::zeros();
        x[3] = f64::NAN;
        let sol = c.solve(&x, 0.0, ReferenceWindow::Trajectory(&Reference::Figure8));
        assert_eq!(sol.status, SolveStatus::NonFiniteData);
        assert!(sol.fallback);
        assert!(in_bounds(&sol.u));
        let hover = QuadParams::default().hover_input();
        assert!(sol.u.iter().all(|v| (v - hover).abs() < 1e-12));
    }
}

#[test]
fn nan_state_after_a_good_solve_uses_the_shifted_plan() {
    let mut c = nmpc(NmpcSettings::tuned());
    let r = Reference::Figure8;
    let good = c.solve(&State::zeros(), 0.0, ReferenceWindow::Trajectory(&r));
    assert!(!good.fallback);
    let bad = c.solve(
        &State::repeat(f64::INFINITY),
        0.1,
        ReferenceWindow::Trajectory(&r),
    );
    assert_eq!(bad.status, SolveStatus::NonFiniteData);
    assert!(bad.fallback);
    approx::assert_abs_diff_eq!(bad.u, good.u_pred[1], epsilon = 1e-12);
    // Two steps on: shifted by two.
    let bad2 = c.solve(
        &State::repeat(f64::NAN),
        0.2,
        ReferenceWindow::Trajectory(&r),
    );
    approx::assert_abs_diff_eq!(bad2.u, good.u_pred[2], epsilon = 1e-12);
    // And the controller recovers on good data.
    let ok = c.solve(&good.x_pred[1], 0.1 * 3.0, ReferenceWindow::Trajectory(&r));
    assert!(!ok.fallback && in_bounds(&ok.u));
}

#[test]
fn non_finite_time_and_reference_windows_are_flagged() {
    let mut c = nmpc(NmpcSettings::paper());
    let sol = c.solve(
        &State::zeros(),
        f64::NAN,
        ReferenceWindow::Trajectory(&Reference::Spiral),
    );
    assert_eq!(sol.status, SolveStatus::NonFiniteData);
    assert!(sol.fallback && in_bounds(&sol.u));

    let mut window = vec![State::zeros(); 18];
    window[7][2] = f64::NAN;
    let sol = c.solve(&State::zeros(), 0.0, ReferenceWindow::States(&window));
    assert_eq!(sol.status, SolveStatus::NonFiniteData);
    assert!(sol.fallback && in_bounds(&sol.u));

    // Wrong window length: its own status, not "non-finite data".
    let short = vec![Vector3::zeros(); 3];
    let sol = c.solve(&State::zeros(), 0.0, ReferenceWindow::Positions(&short));
    assert_eq!(sol.status, SolveStatus::InvalidReference);
    assert!(sol.fallback && in_bounds(&sol.u));
    let long = vec![State::zeros(); 19];
    let sol = c.solve(&State::zeros(), 0.0, ReferenceWindow::States(&long));
    assert_eq!(sol.status, SolveStatus::InvalidReference);
    assert!(sol.fallback && in_bounds(&sol.u));
}

#[test]
fn absurd_reference_keeps_inputs_in_bounds() {
    for s in [
        NmpcSettings::paper(),
        NmpcSettings::tuned(),
        NmpcSettings::tuned().rti(),
    ] {
        let mut c = nmpc(s);
        let far = vec![Vector3::new(1e6, -1e6, 1e6); 18];
        for k in 0..5 {
            let sol = c.solve(
                &State::zeros(),
                0.1 * k as f64,
                ReferenceWindow::Positions(&far),
            );
            assert!(in_bounds(&sol.u), "{sol:?}");
            assert!(sol.x_pred.len() == 19 && sol.u_pred.len() == 18);
        }
    }
}

#[test]
fn forced_qp_failure_falls_back() {
    let mut s = NmpcSettings::tuned();
    // Clarabel allowed one interior-point iteration, and no shortcut around it.
    s.qp.max_iter = 1;
    s.qp.unconstrained_shortcut = false;
    let mut c = nmpc(s);
    let sol = c.solve(
        &State::zeros(),
        0.0,
        ReferenceWindow::Trajectory(&Reference::Figure8),
    );
    assert_eq!(sol.status, SolveStatus::QpFailure);
    assert!(sol.fallback && in_bounds(&sol.u));
    assert!(sol.qp_iterations >= 1);
    use quadnmpc_plant::sim::Controller;
    assert!(c.last_info().fallback);
}

#[test]
fn batch_flags_bad_rows_and_matches_single_solves() {
    let s = NmpcSettings::tuned();
    let p = QuadParams::default();
    let n = 6;
    let mut states = vec![0.0; n * 12];
    for i in 0..n {
        states[i * 12] = 0.1 * i as f64;
    }
    states[3 * 12 + 4] = f64::NAN;
    let t: Vec<f64> = (0..n).map(|i| 0.5 * i as f64).collect();
    let mut u = vec![-1.0; n * 4];
    let st = solve_batch(
        &s,
        &p,
        &states,
        &t,
        BatchReference::Trajectory(&Reference::Figure8),
        &mut u,
    )
    .unwrap();
    assert_eq!(st[3].status, SolveStatus::NonFiniteData);
    assert!(st[3].fallback);
    assert!(u.iter().all(|v| v.is_finite() && (0.0..=100.0).contains(v)));
    for i in [0usize, 5] {
        let mut c = Nmpc::new(s.clone(), p).unwrap();
        let x = State::from_column_slice(&states[i * 12..(i + 1) * 12]);
        let sol = c.solve(&x, t[i], ReferenceWindow::Trajectory(&Reference::Figure8));
        assert_eq!(st[i].status, sol.status);
        assert_eq!(st[i].fallback, sol.fallback);
        for j in 0..4 {
            approx::assert_abs_diff_eq!(u[i * 4 + j], sol.u[j], epsilon = 1e-9);
        }
    }
    // Shape errors are errors, not panics.
    assert!(solve_batch(
        &s,
        &p,
        &states[..5],
        &t,
        BatchReference::Trajectory(&Reference::Spiral),
        &mut u
    )
    .is_err());
    assert!(solve_batch(
        &s,
        &p,
        &states,
        &t,
        BatchReference::States(&[0.0; 3]),
        &mut u
    )
    .is_err());
}

#[test]
fn invalid_settings_are_typed_errors() {
    use quadnmpc_nmpc::NmpcError;
    let mut s = NmpcSettings::paper();
    s.horizon = 0;
    assert!(matches!(
        Nmpc::new(s, QuadParams::default()),
        Err(NmpcError::InvalidSetting {
            name: "horizon",
            ..
        })
    ));
    let mut s = NmpcSettings::paper();
    s.u_min = [50.0; 4];
    s.u_max = [10.0; 4];
    assert!(s.validate().is_err());
    let mut s = NmpcSettings::paper();
    s.dt = f64::NAN;
    assert!(s.validate().is_err());
    let p = QuadParams {
        mass: -1.0,
        ..QuadParams::default()
    };
    assert!(matches!(
        Nmpc::new(NmpcSettings::paper(), p),
        Err(NmpcError::Plant(_))
    ));
    // Bounds that keep a solve short and tolerances reachable in floating point.
    type Edit = fn(&mut NmpcSettings);
    let bounded: [(&str, Edit); 5] = [
        ("max_sqp_iterations", |s| s.max_sqp_iterations = 1001),
        ("qp.max_iter", |s| s.qp.max_iter = 1001),
        ("tol_kkt", |s| s.tol_kkt = 1e-13),
        ("tol_step", |s| s.tol_step = 1e-15),
        ("qp.tol_feas", |s| s.qp.tol_feas = 1e-13),
    ];
    for (field, set) in bounded {
        let mut s = NmpcSettings::paper();
        set(&mut s);
        assert!(
            matches!(s.validate(), Err(NmpcError::InvalidSetting { name, .. }) if name == field),
            "{field}"
        );
    }
    let mut s = NmpcSettings::paper();
    s.max_sqp_iterations = 1000;
    s.qp.max_iter = 1000;
    s.tol_kkt = 1e-12;
    s.tol_step = 1e-14;
    assert!(s.validate().is_ok());
    let bad: Result<NmpcSettings, _> = serde_json::from_str(r#"{"horizon": 10, "nonsense": 1}"#);
    assert!(bad.is_err());
}

#[test]
fn reset_makes_solves_reproducible() {
    // A state where input bounds are active, so the QPs carry a working set between them.
    let mut s = NmpcSettings::paper();
    s.u_max = [15.0; 4];
    let mut x = State::zeros();
    x[2] = -1.0;
    x[8] = -3.0;
    let r = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
    let fresh = nmpc(s.clone()).solve(&x, 0.0, ReferenceWindow::Trajectory(&r));
    assert!(fresh
        .u_pred
        .iter()
        .any(|u| u.iter().any(|v| *v >= 15.0 - 1e-9)));

    // Some history: a warm-started closed loop along the figure-8 (exact-Hessian QPs), then
    // reset.
    let mut c = nmpc(s);
    let plant = quadnmpc_plant::Plant::default();
    let mut y = State::zeros();
    y[2] = 1.0;
    for k in 0..20 {
        let t = 0.1 * k as f64;
        let sol = c.solve(&y, t, ReferenceWindow::Trajectory(&Reference::Figure8));
        y = plant.step(&y, &sol.u, 0.1, &quadnmpc_plant::Wrench::ZERO);
    }
    c.reset();
    let again = c.solve(&x, 0.0, ReferenceWindow::Trajectory(&r));
    assert_eq!(again.u_pred, fresh.u_pred);
    assert_eq!(again.x_pred, fresh.x_pred);
    assert_eq!(again.sqp_iterations, fresh.sqp_iterations);
}
