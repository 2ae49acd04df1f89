//! Moving planes (`Nmpc::set_moving_planes`, the vehicle–vehicle separation of the swarm
//! expert): a plane between the vehicle and its hover target holds it on its side in closed
//! loop, per stage; removing the planes frees it; bad input is a typed error that changes
//! nothing.

use nalgebra::Vector3;
use quadnmpc_nmpc::{Nmpc, NmpcSettings, ReferenceWindow};
use quadnmpc_plant::scene::Scene;
use quadnmpc_plant::{Plant, QuadParams, Reference, State, Wrench};

/// Fly `steps` control periods towards hover at (1, 0, 1) from (0, 0, 1), with a plane
/// through `(wall, 0, 1)` facing −x at every stage (or none); the largest x reached.
fn fly(nmpc: &mut Nmpc, wall: Option<f64>, steps: usize) -> (f64, State) {
    let n = nmpc.horizon();
    match wall {
        Some(w) => nmpc
            .set_moving_planes(&vec![Vector3::new(w, 0.0, 1.0); n], &vec![-Vector3::x(); n])
            .unwrap(),
        None => nmpc.set_moving_planes(&[], &[]).unwrap(),
    }
    let reference = Reference::hover(Vector3::new(1.0, 0.0, 1.0), 0.0);
    let plant = Plant::default();
    let mut x = State::zeros();
    x[2] = 1.0;
    let mut max_x = f64::NEG_INFINITY;
    for k in 0..steps {
        let sol = nmpc.solve(&x, k as f64 * 0.1, ReferenceWindow::Trajectory(&reference));
        x = plant.step(&x, &sol.u, 0.1, &Wrench::ZERO);
        max_x = max_x.max(x[0]);
    }
    (max_x, x)
}

#[test]
fn a_plane_holds_the_vehicle_on_its_side_until_removed() {
    for settings in [NmpcSettings::paper(), NmpcSettings::tuned()] {
        let margin = settings.soft.obstacles.margin;
        let mut nmpc = Nmpc::with_scene(settings, QuadParams::default(), Scene::default()).unwrap();
        let (max_x, x) = fly(&mut nmpc, Some(0.5), 80);
        assert_eq!(nmpc.moving_planes(), 1);
        // Kept at least the margin behind the plane (soft: a few mm of slack allowed).
        assert!(max_x < 0.5 - margin + 0.01, "crossed: {max_x}");
        assert!(
            x[0] > 0.5 - margin - 0.05,
            "held far from the plane: {}",
            x[0]
        );
        let (_, x) = fly(&mut nmpc, None, 80);
        assert_eq!(nmpc.moving_planes(), 0);
        assert!((x[0] - 1.0).abs() < 0.1, "not freed: {}", x[0]);
    }
}

#[test]
fn planes_follow_their_stage() {
    // A wall that recedes along the horizon (x = 0.3 + 0.05 k at stage k): every predicted
    // position keeps behind its own stage's plane, and the plan pushes against the later ones.
    let mut nmpc = Nmpc::with_scene(
        NmpcSettings::tuned(),
        QuadParams::default(),
        Scene::default(),
    )
    .unwrap();
    let n = nmpc.horizon();
    let margin = nmpc.settings().soft.obstacles.margin;
    let wall = |k: usize| 0.3 + 0.05 * k as f64;
    let points: Vec<_> = (1..=n).map(|k| Vector3::new(wall(k), 0.0, 1.0)).collect();
    nmpc.set_moving_planes(&points, &vec![-Vector3::x(); n])
        .unwrap();
    let reference = Reference::hover(Vector3::new(3.0, 0.0, 1.0), 0.0);
    let mut x = State::zeros();
    x[2] = 1.0;
    let sol = nmpc.solve(&x, 0.0, ReferenceWindow::Trajectory(&reference));
    for k in 1..=n {
        assert!(
            sol.x_pred[k][0] <= wall(k) - margin + 1e-3,
            "stage {k}: {}",
            sol.x_pred[k][0]
        );
    }
    assert!(
        sol.x_pred[n][0] > wall(n) - margin - 0.05,
        "{}",
        sol.x_pred[n][0]
    );
    assert!(sol.x_pred[n][0] > wall(1), "the later stages go further");
}

#[test]
fn bad_planes_are_typed_errors_and_change_nothing() {
    let mut plain = Nmpc::new(NmpcSettings::tuned(), QuadParams::default()).unwrap();
    let n = plain.horizon();
    let p = vec![Vector3::zeros(); n];
    let g = vec![Vector3::x(); n];
    assert!(plain.set_moving_planes(&p, &g).is_err(), "no obstacle rows");
    let mut nmpc = Nmpc::with_scene(
        NmpcSettings::tuned(),
        QuadParams::default(),
        Scene::default(),
    )
    .unwrap();
    nmpc.set_moving_planes(&p, &g).unwrap();
    assert!(nmpc.set_moving_planes(&p[1..], &g[1..]).is_err());
    assert!(nmpc.set_moving_planes(&p, &g[1..]).is_err());
    let mut nan = p.clone();
    nan[3].x = f64::NAN;
    assert!(nmpc.set_moving_planes(&nan, &g).is_err());
    assert!(nmpc
        .set_moving_planes(&p, &vec![Vector3::zeros(); n])
        .is_err());
    assert_eq!(nmpc.moving_planes(), 1);
}
