//! Obstacle constraints in closed loop: the NMPC flies the obstacle-blind reference through
//! pillar forests and past pillars standing on the figure-8 without touching them, and far from
//! every obstacle it flies as without a scene.

use nalgebra::Vector3;
use quadnmpc_nmpc::{Nmpc, NmpcSettings};
use quadnmpc_plant::scene::{ForestSpec, Obstacle, Scene};
use quadnmpc_plant::{simulate, Plant, QuadParams, Reference, SimConfig, SimResult, State, Wrench};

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

/// Far from every obstacle the flight is the obstacle-free one bit for bit: while the plans
/// stay out of every surface's reach the controller's obstacle-free twin answers (with the
/// obstacle rows in the QP, Clarabel's iterates moved the flight by 1.08e-3 m over these 10 s).
/// In both modes and both presets, and through a save and restore halfway.
#[test]
fn far_obstacles_leave_the_flight_bit_for_bit_the_obstacle_free_one() {
    let far = Scene::new(
        vec![Obstacle::Sphere {
            center: [50.0, 0.0, 1.0],
            radius: 1.0,
        }],
        None,
        0.3,
    )
    .unwrap();
    let mut soft = NmpcSettings::tuned();
    // (Binding on the figure-8: the slacks of the soft constraints carry over as well.)
    soft.soft.tilt_max = Some(0.05);
    soft.soft.altitude_min = Some(0.5);
    soft.soft.input_rate_max = Some(5.0);
    for settings in [
        NmpcSettings::tuned(),
        NmpcSettings::paper(),
        NmpcSettings::tuned().rti(),
        soft,
    ] {
        let a = fly(&settings, None, &Reference::Figure8, 10.0);
        let b = fly(&settings, Some(&far), &Reference::Figure8, 10.0);
        assert_eq!(a.states, b.states, "{}", settings.preset_name());
        assert_eq!(a.inputs, b.inputs, "{}", settings.preset_name());
    }
    // Saved and restored (JSON) halfway, and reset once: still the scene-less controller's.
    let params = QuadParams::default();
    let plant = Plant::default();
    let r = Reference::Figure8;
    let mut free = Nmpc::new(NmpcSettings::tuned(), params).unwrap();
    let mut with = Nmpc::with_scene(NmpcSettings::tuned(), params, far).unwrap();
    let mut x = State::zeros();
    for k in 0..80 {
        let t = k as f64 * 0.1;
        if k == 20 {
            free.reset();
            with.reset();
        }
        if k == 40 {
            let json = serde_json::to_string(&with.state()).unwrap();
            with = Nmpc::from_state(serde_json::from_str(&json).unwrap()).unwrap();
        }
        let (u, v) = (
            free.solve(&x, t, (&r).into()).u,
            with.solve(&x, t, (&r).into()).u,
        );
        assert_eq!(u, v, "step {k}");
        x = plant.step(&x, &u, 0.1, &Wrench::ZERO);
    }
}

/// A saved twin that is not the controller's own (other settings, a scene of its own, or one
/// given to a controller without a scene) is refused by name; nothing is built.
#[test]
fn a_foreign_twin_in_a_saved_state_is_refused() {
    let params = QuadParams::default();
    let scene = Scene::new(vec![], None, 0.3).unwrap();
    let with = Nmpc::with_scene(NmpcSettings::tuned(), params, scene.clone()).unwrap();
    let good = serde_json::to_value(with.state()).unwrap();
    let restore =
        |v: &serde_json::Value| Nmpc::from_state(serde_json::from_value(v.clone()).unwrap());
    assert!(restore(&good).is_ok());
    let mut other_settings = good.clone();
    other_settings["free"]["settings"]["horizon"] = 10.into();
    let mut scened = good.clone();
    scened["free"] = good.clone();
    let mut sceneless =
        serde_json::to_value(Nmpc::new(NmpcSettings::tuned(), params).unwrap().state()).unwrap();
    sceneless["free"] = good["free"].clone();
    for bad in [other_settings, scened, sceneless] {
        let err = restore(&bad).unwrap_err().to_string();
        assert!(err.contains("state.free"), "{err}");
    }
}

/// Smallest clearance along the flight re-simulated at 10 ms steps under its inputs.
fn dense_min_clearance(scene: &Scene, r: &SimResult) -> f64 {
    let plant = Plant::default();
    let mut c = f64::INFINITY;
    for (x, u) in r.states.iter().zip(&r.inputs) {
        let mut x = *x;
        for _ in 0..10 {
            x = plant.step(&x, u, 0.01, &Wrench::ZERO);
            c = c.min(scene.clearance(&Vector3::new(x[0], x[1], x[2])));
        }
    }
    c
}

/// With `between_samples` (the tuned preset's) the path between the control steps keeps the
/// margin too; without it the same flights cut in between the steps (measured: by 1–1.5 mm).
#[test]
fn the_margin_holds_between_the_stages() {
    let line = Reference::line([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 20.0).unwrap();
    let tuned = NmpcSettings::tuned();
    let margin = tuned.soft.obstacles.margin;
    assert!(tuned.soft.obstacles.between_samples);
    let mut without = tuned.clone();
    without.soft.obstacles.between_samples = false;
    for seed in 0..3 {
        let scene = Scene::forest(&line, &ForestSpec::default(), seed).unwrap();
        let with_it = dense_min_clearance(&scene, &fly(&tuned, Some(&scene), &line, 25.0));
        let not = dense_min_clearance(&scene, &fly(&without, Some(&scene), &line, 25.0));
        println!("forest {seed}: dense clearance {with_it:.5} m with, {not:.5} m without");
        assert!(with_it >= margin, "seed {seed}: {with_it}");
        assert!(not < margin, "seed {seed}: {not}");
    }
    // The figure-8 bends between the stages: the closest flights of `bench_obstacles.py`'s
    // figure-8 pillars (the chord term alone left them up to 0.27 mm inside the margin).
    let fig8 = Reference::Figure8;
    for seed in [0, 12, 16] {
        let scene =
            Scene::random_pillars_on(&fig8, 2, [0.5, 6.0], 0.1, 0.5, 0.5, Some(0.0), 0.3, seed)
                .unwrap();
        let c = dense_min_clearance(&scene, &fly(&tuned, Some(&scene), &fig8, 20.0));
        println!("figure-8 pillars {seed}: dense clearance {c:.5} m");
        assert!(c >= margin, "figure-8 seed {seed}: {c}");
    }
}
