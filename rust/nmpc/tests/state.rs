//! Saving and restoring a controller ([`Nmpc::state`], [`Nmpc::from_state`], through JSON):
//! after a closed-loop history, the copy solves bit for bit as the original.

use nalgebra::Vector3;
use quadnmpc_nmpc::{Nmpc, NmpcError, NmpcSettings, NmpcSolution, ReferenceWindow};
use quadnmpc_plant::{Plant, QuadParams, Reference, State, Wrench};

/// Everything of a solution but its wall time.
fn same(a: &NmpcSolution, b: &NmpcSolution) {
    let strip = |s: &NmpcSolution| NmpcSolution {
        solve_time_s: 0.0,
        ..s.clone()
    };
    let (a, b) = (strip(a), strip(b));
    // (NaN != NaN: compare the bits of the two float fields that can be NaN.)
    assert_eq!(a.kkt_residual.to_bits(), b.kkt_residual.to_bits());
    assert_eq!(a.cost.to_bits(), b.cost.to_bits());
    let clean = |s: NmpcSolution| NmpcSolution {
        kkt_residual: 0.0,
        cost: 0.0,
        ..s
    };
    assert_eq!(clean(a), clean(b));
}

fn history_then_compare(s: NmpcSettings, reference: Reference, n_before: usize, n_after: usize) {
    flown_then_compare(
        Nmpc::new(s, QuadParams::default()).unwrap(),
        State::zeros(),
        reference,
        n_before,
        n_after,
    );
}

fn flown_then_compare(
    mut a: Nmpc,
    x0: State,
    reference: Reference,
    n_before: usize,
    n_after: usize,
) {
    let plant = Plant::default();
    let push = Wrench::from_force(Vector3::new(3.0, -1.0, 0.0));
    let mut x = x0;
    for k in 0..n_before {
        let t = 0.1 * k as f64;
        let sol = a.solve(&x, t, ReferenceWindow::Trajectory(&reference));
        x = plant.step(&x, &sol.u, 0.1, &push);
    }
    let json = serde_json::to_string(&a.state()).unwrap();
    let mut b = Nmpc::from_state(serde_json::from_str(&json).unwrap()).unwrap();
    // Everything saved is restored (the shortcut's working sets too: a solve from another
    // working set may end bit for bit the same).
    assert_eq!(serde_json::to_string(&b.state()).unwrap(), json);
    assert_eq!(a.last_solution(), b.last_solution());
    assert_eq!(a.disturbance_estimate(), b.disturbance_estimate());
    for k in n_before..n_before + n_after {
        let t = 0.1 * k as f64;
        let sa = a.solve(&x, t, ReferenceWindow::Trajectory(&reference));
        let sb = b.solve(&x, t, ReferenceWindow::Trajectory(&reference));
        same(&sa, &sb);
        x = plant.step(&x, &sa.u, 0.1, &push);
    }
    // A non-finite state (fallback from the stored plan) after the restore, then good data.
    let json = serde_json::to_string(&a.state()).unwrap();
    let mut b = Nmpc::from_state(serde_json::from_str(&json).unwrap()).unwrap();
    let t = 0.1 * (n_before + n_after) as f64;
    let bad = State::repeat(f64::NAN);
    same(
        &a.solve(&bad, t, ReferenceWindow::Trajectory(&reference)),
        &b.solve(&bad, t, ReferenceWindow::Trajectory(&reference)),
    );
    let json = serde_json::to_string(&a.state()).unwrap();
    let mut b = Nmpc::from_state(serde_json::from_str(&json).unwrap()).unwrap();
    same(
        &a.solve(&x, t + 0.1, ReferenceWindow::Trajectory(&reference)),
        &b.solve(&x, t + 0.1, ReferenceWindow::Trajectory(&reference)),
    );
}

#[test]
fn paper_exact_hessian_restores_bit_for_bit() {
    history_then_compare(NmpcSettings::paper(), Reference::Figure8, 15, 10);
}

#[test]
fn tuned_with_estimator_restores_bit_for_bit() {
    // The estimator's estimate and the last applied (t, x, u) carry over.
    history_then_compare(NmpcSettings::tuned(), Reference::Spiral, 20, 10);
}

#[test]
fn active_bounds_and_soft_constraints_restore_bit_for_bit() {
    // Saturated rotors: the shortcut's working set carries over; rate limits read the last
    // applied input.
    let mut s = NmpcSettings::tuned();
    s.u_max = [15.0; 4];
    s.soft.input_rate_max = Some(80.0);
    history_then_compare(s.clone(), Reference::Figure8, 12, 8);
    let mut s = NmpcSettings::paper().rti();
    s.u_max = [12.0; 4];
    history_then_compare(s, Reference::Spiral, 12, 8);
}

#[test]
fn obstacle_rows_of_the_working_set_restore_bit_for_bit() {
    // Pillars across the line: the Riccati shortcut holds obstacle rows (and free slacks)
    // in its working set when the state is saved, and they carry over with the scene.
    use quadnmpc_plant::scene::{Obstacle, Scene};
    let pillar = |x: f64, y: f64| Obstacle::Cylinder {
        center: [x, y],
        radius: 0.2,
        height: None,
    };
    let scene = Scene::new(vec![pillar(1.0, 0.05), pillar(1.8, -0.1)], None, 0.1).unwrap();
    let line = Reference::line([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 10.0).unwrap();
    let mut x0 = State::zeros();
    x0[2] = 1.0;
    for (s, before) in [(NmpcSettings::tuned(), 8), (NmpcSettings::paper(), 9)] {
        let a = Nmpc::with_scene(s, QuadParams::default(), scene.clone()).unwrap();
        flown_then_compare(a, x0, line.clone(), before, 10);
    }
}

#[test]
fn a_restored_state_that_does_not_fit_is_an_error() {
    let a = Nmpc::new(NmpcSettings::paper(), QuadParams::default()).unwrap();
    let mut v = serde_json::to_value(a.state()).unwrap();
    v["plan_z"] = serde_json::json!([1.0, 2.0]);
    let s = serde_json::from_value(v).unwrap();
    assert!(matches!(
        Nmpc::from_state(s),
        Err(NmpcError::Shape {
            name: "state.plan_z",
            ..
        })
    ));
    let mut v = serde_json::to_value(a.state()).unwrap();
    v["settings"]["horizon"] = serde_json::json!(0);
    let s = serde_json::from_value(v).unwrap();
    assert!(matches!(
        Nmpc::from_state(s),
        Err(NmpcError::InvalidSetting { .. })
    ));
}
