//! Obstacle constraints in closed loop: the NMPC flies the obstacle-blind reference through
//! pillar forests and past pillars standing on the figure-8 without touching them, and far from
//! every obstacle it flies as without a scene.

use nalgebra::Vector3;
use quadnmpc_nmpc::{Nmpc, NmpcSettings};
use quadnmpc_plant::scene::{ForestSpec, Obstacle, Scene};
use quadnmpc_plant::{simulate, Plant, QuadParams, Reference, SimConfig, SimResult, State};

/// Closed loop of `settings` with `scene` on `reference` for `duration` s from `start`.
fn fly(
    settings: &NmpcSettings,
    scene: Option<&Scene>,
    reference: &Reference,
    duration: f64,
) -> SimResult {
    let params = QuadParams::default();
    let mut nmpc = match scene {
        Some(s) => Nmpc::with_scene(settings.clone(), params, s.clone()).unwrap(),
        None => Nmpc::new(settings.clone(), params).unwrap(),
    };
    let s0 = reference.sample(0.0).position;
    let mut x0 = State::zeros();
    x0.fixed_rows_mut::<3>(0).copy_from(&s0);
    let config = SimConfig {
        duration,
        initial_state: x0,
        ..SimConfig::default()
    };
    simulate(&Plant::default(), &mut nmpc, reference, &config).unwrap()
}

/// Smallest clearance along the flight (at the control steps).
fn min_clearance(scene: &Scene, r: &SimResult) -> f64 {
    r.states
        .iter()
        .map(|x| scene.clearance(&Vector3::new(x[0], x[1], x[2])))
        .fold(f64::INFINITY, f64::min)
}

/// Final distance to the reference's end [m].
fn final_error(reference: &Reference, r: &SimResult) -> f64 {
    let x = r.states.last().unwrap();
    let t = *r.t.last().unwrap();
    (Vector3::new(x[0], x[1], x[2]) - reference.sample(t).position).norm()
}

#[test]
fn forests_are_crossed_without_contact() {
    let line = Reference::line([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 20.0).unwrap();
    for (name, settings) in [
        ("tuned", NmpcSettings::tuned()),
        ("paper", NmpcSettings::paper()),
        ("tuned-rti", NmpcSettings::tuned().rti()),
    ] {
        // The end error of the flight without obstacles (the paper preset's offset is ~0.16 m).
        let blind = final_error(&line, &fly(&settings, None, &line, 25.0));
        let mut worst = f64::INFINITY;
        for seed in 0..6 {
            let scene = Scene::forest(&line, &ForestSpec::default(), seed).unwrap();
            let r = fly(&settings, Some(&scene), &line, 25.0);
            let c = min_clearance(&scene, &r);
            let e = final_error(&line, &r);
            println!("{name} forest {seed}: min clearance {c:.3} m, final error {e:.3} m");
            assert!(!r.diverged);
            assert!(c > 0.0, "{name} seed {seed}: collision (clearance {c})");
            assert!(
                e < blind + 0.02,
                "{name} seed {seed}: did not reach the end ({e} m, {blind} m without obstacles)"
            );
            worst = worst.min(c);
        }
        println!("{name}: worst clearance {worst:.3} m");
    }
}

#[test]
fn pillars_on_the_figure8_are_flown_around() {
    let fig8 = Reference::Figure8;
    let scene =
        Scene::random_pillars_on(&fig8, 2, [0.5, 6.0], 0.1, 0.5, 0.5, Some(0.0), 0.3, 1).unwrap();
    let free = Scene::new(vec![], Some(0.0), 0.3).unwrap();
    assert!(
        min_clearance(
            &scene,
            &fly(&NmpcSettings::tuned(), Some(&free), &fig8, 20.0)
        ) < 0.0,
        "the obstacle-blind flight hits the pillars"
    );
    for (name, settings) in [
        ("tuned", NmpcSettings::tuned()),
        ("paper", NmpcSettings::paper()),
    ] {
        let r = fly(&settings, Some(&scene), &fig8, 20.0);
        let c = min_clearance(&scene, &r);
        println!("{name} figure-8 with pillars: min clearance {c:.3} m");
        assert!(c > 0.0, "{name}: collision ({c})");
    }
}

/// Far from every obstacle the flight is the obstacle-free one to the QP solver's tolerance
/// (not bit for bit: the QP still has its obstacle rows and slacks, and Clarabel's iterates
/// depend on them; the closed loop carries those differences on). Measured: 1.08e-3 m (tuned)
/// at the slack weight 1e5, below 1e-3 at 1e4; an obstacle row acting where none is in reach
/// moves the plan by centimetres.
#[test]
fn far_obstacles_change_the_flight_only_within_solver_tolerance() {
    let far = Scene::new(
        vec![Obstacle::Sphere {
            center: [50.0, 0.0, 1.0],
            radius: 1.0,
        }],
        None,
        0.3,
    )
    .unwrap();
    for settings in [NmpcSettings::tuned(), NmpcSettings::paper()] {
        let a = fly(&settings, None, &Reference::Figure8, 10.0);
        let b = fly(&settings, Some(&far), &Reference::Figure8, 10.0);
        let gap = a
            .states
            .iter()
            .zip(&b.states)
            .map(|(x, y)| (x - y).abs().max())
            .fold(0.0, f64::max);
        println!(
            "{}: largest state difference {gap:e}",
            settings.preset_name()
        );
        assert!(gap < 2e-3, "{gap}");
    }
}
