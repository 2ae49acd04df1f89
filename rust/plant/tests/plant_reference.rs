//! Batched stepping, parameter validation, disturbance schedules and reference trajectories.

use nalgebra::Vector3;
use proptest::prelude::*;
use quadnmpc_plant::reference::flat_roll_pitch;
use quadnmpc_plant::{
    dynamics, AttitudeRef, Disturbance, Input, Integrator, Plant, PlantError, QuadParams,
    Reference, State, Wrench, NU, NX,
};

/// `n` plants with pseudo-random states, inputs and forces (deterministic).
fn batch(n: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut rnd = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let states = (0..n * NX).map(|_| rnd()).collect();
    let inputs = (0..n * NU).map(|_| 5.0 + 3.0 * rnd()).collect();
    let forces = (0..n * 3).map(|_| rnd()).collect();
    (states, inputs, forces)
}

fn check_batch_matches_single(plant: &Plant, n: usize) {
    let (mut states, inputs, forces) = batch(n);
    let before = states.clone();
    plant
        .step_batch(&mut states, &inputs, Some(&forces), 0.1)
        .expect("valid batch");
    for i in 0..n {
        let x = State::from_column_slice(&before[i * NX..(i + 1) * NX]);
        let u = Input::from_column_slice(&inputs[i * NU..(i + 1) * NU]);
        let w = Wrench::from_force(Vector3::from_column_slice(&forces[i * 3..i * 3 + 3]));
        let single = plant.step(&x, &u, 0.1, &w);
        // Bit-for-bit: the batch runs exactly the same arithmetic.
        assert_eq!(
            &states[i * NX..(i + 1) * NX],
            single.as_slice(),
            "plant {i} of {n}"
        );
    }
}

#[test]
fn batch_step_equals_single_step_bit_for_bit() {
    let serial = Plant::default().with_parallel_threshold(usize::MAX);
    let parallel = Plant::default().with_parallel_threshold(1);
    for n in [0, 1, 7, 64, 65, 1000] {
        check_batch_matches_single(&serial, n);
        check_batch_matches_single(&parallel, n);
    }
    // Default threshold, below and above it.
    let default = Plant::default();
    check_batch_matches_single(&default, 3);
    check_batch_matches_single(&default, 5000);
}

#[test]
fn batch_without_forces_is_force_free() {
    let plant = Plant::default();
    let (mut a, inputs, _) = batch(10);
    let mut b = a.clone();
    plant.step_batch(&mut a, &inputs, None, 0.1).unwrap();
    plant
        .step_batch(&mut b, &inputs, Some(&[0.0; 30]), 0.1)
        .unwrap();
    assert_eq!(a, b);
}

/// `(states, inputs, forces, dt)` of one batch call.
type BatchCase = (Vec<f64>, Vec<f64>, Option<Vec<f64>>, f64);

#[test]
fn batch_errors_leave_the_buffer_unchanged() {
    let plant = Plant::default().with_parallel_threshold(1);
    let (states, inputs, forces) = batch(4);
    let cases: Vec<BatchCase> = vec![
        (states[..47].to_vec(), inputs.clone(), None, 0.1), // states not [n, 12]
        (states.clone(), inputs[..12].to_vec(), None, 0.1), // inputs not [n, 4]
        (
            states.clone(),
            inputs.clone(),
            Some(forces[..9].to_vec()),
            0.1,
        ), // forces not [n, 3]
        (states.clone(), inputs.clone(), None, f64::NAN),   // dt
        (states.clone(), inputs.clone(), None, -0.1),       // dt < 0
        (
            states.clone(),
            {
                let mut u = inputs.clone();
                u[5] = f64::NAN;
                u
            },
            None,
            0.1,
        ),
        (
            states.clone(),
            inputs.clone(),
            Some({
                let mut f = forces.clone();
                f[2] = f64::INFINITY;
                f
            }),
            0.1,
        ),
        (
            {
                let mut s = states.clone();
                s[30] = f64::NAN;
                s
            },
            inputs.clone(),
            None,
            0.1,
        ),
    ];
    for (i, (mut s, u, f, dt)) in cases.into_iter().enumerate() {
        let before = s.clone();
        let r = plant.step_batch(&mut s, &u, f.as_deref(), dt);
        assert!(r.is_err(), "case {i} accepted");
        // NaN-aware comparison of the untouched buffer.
        assert!(
            s.iter()
                .zip(&before)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "case {i} modified the buffer"
        );
    }
    let mut s = states.clone();
    match plant.step_batch(&mut s, &inputs[..4], None, 0.1) {
        Err(PlantError::Shape { name, .. }) => assert_eq!(name, "u"),
        other => panic!("expected a shape error, got {other:?}"),
    }
}

#[test]
fn parameter_validation() {
    assert!(QuadParams::default().validate().is_ok());
    for (name, value) in [
        ("mass", 0.0),
        ("mass", f64::NAN),
        ("ixx", -1.0),
        ("iyy", 0.0),
        ("izz", f64::INFINITY),
        ("arm_length", 0.0),
        ("thrust_coeff", -1.0),
        ("gravity", -9.81),
        ("drag_coeff", -0.1),
    ] {
        let mut p = QuadParams::default();
        assert!(p.set(name, value));
        match p.validate() {
            Err(PlantError::InvalidParameter { name: n, .. }) => assert_eq!(n, name),
            other => panic!("{name} = {value}: {other:?}"),
        }
        assert!(Plant::new(p, 4).is_err());
    }
    // Zero gravity and zero drag are allowed.
    let p = QuadParams {
        gravity: 0.0,
        drag_coeff: 0.0,
        ..QuadParams::default()
    };
    assert!(p.validate().is_ok());
    // With β = 0 the mixer ignores the yaw moment instead of returning infinities.
    assert!(quadnmpc_plant::mix(&p, 10.0, 0.1, 0.1, 1.0)
        .iter()
        .all(|v| v.is_finite()));
    assert!(Plant::new(QuadParams::default(), 0).is_err());
    assert!(Plant::new(QuadParams::default(), 10_001).is_err());
    let plant = Plant::new(QuadParams::default(), 8).unwrap();
    assert_eq!(plant.substeps(), 8);
    assert_eq!(
        plant.with_integrator(Integrator::Euler).integrator(),
        Integrator::Euler
    );
    assert!(!QuadParams::default().set("nope", 1.0));
    assert_eq!(QuadParams::default().get("ixx"), Some(1.2));
    // JSON round trip with defaults for missing fields, unknown fields rejected.
    let p: QuadParams = serde_json::from_str(r#"{"mass": 1.5}"#).unwrap();
    assert_eq!(p.mass, 1.5);
    assert_eq!(p.ixx, 1.2);
    assert!(serde_json::from_str::<QuadParams>(r#"{"masss": 1.5}"#).is_err());
}

#[test]
fn disturbance_schedule() {
    let w1 = Wrench::from_force(Vector3::new(1.0, 0.0, 0.0));
    let w2 = Wrench::from_force(Vector3::new(0.0, 2.0, 0.0));
    let d = Disturbance::piecewise(vec![(1.0, w1), (2.0, w2), (3.0, Wrench::ZERO)]).unwrap();
    assert_eq!(d.wrench_at(0.999), Wrench::ZERO);
    assert_eq!(d.wrench_at(1.0), w1);
    assert_eq!(d.wrench_at(1.999), w1);
    assert_eq!(d.wrench_at(2.0), w2);
    assert_eq!(d.wrench_at(10.0), Wrench::ZERO);
    assert_eq!(d.onset(), Some(1.0));
    assert!(!d.is_none());
    assert!(Disturbance::none().is_none());
    assert_eq!(Disturbance::none().onset(), None);
    assert!(Disturbance::piecewise(vec![(2.0, w1), (1.0, w2)]).is_err());
    assert!(Disturbance::piecewise(vec![(1.0, w1), (1.0, w2)]).is_err());
    assert!(Disturbance::piecewise(vec![(f64::NAN, w1)]).is_err());
    assert!(Disturbance::force_step(1.0, Vector3::zeros(), 5.0).is_err());
    assert!(Disturbance::force_step(1.0, Vector3::x(), f64::NAN).is_err());
    // The axis is normalised.
    let d = Disturbance::force_step(1.0, Vector3::new(0.0, 3.0, 4.0), 10.0).unwrap();
    assert!((d.wrench_at(1.5).force - Vector3::new(0.0, 6.0, 8.0)).norm() < 1e-12);
    // The seed's step: 5 N along +x from 15 s.
    let s = Disturbance::seed_step();
    assert_eq!(s.wrench_at(14.99).force, Vector3::zeros());
    assert_eq!(s.wrench_at(15.0).force, Vector3::new(5.0, 0.0, 0.0));
    assert_eq!(s.onset(), Some(15.0));
    // A constant wrench applies at every time and survives JSON.
    let c = Disturbance::constant(w2);
    assert_eq!(c.wrench_at(-1e9), w2);
    assert_eq!(c.wrench_at(0.0), w2);
    let json = serde_json::to_string(&c).unwrap();
    let back: Disturbance = serde_json::from_str(&json).unwrap();
    assert_eq!(back, c);
}

#[test]
fn analytic_derivatives_of_the_seed_references() {
    let h = 1e-5;
    for r in [Reference::Spiral, Reference::Figure8] {
        for i in 0..50 {
            let t = 0.37 * i as f64;
            let s = r.sample(t);
            let (a, b) = (r.sample(t + h), r.sample(t - h));
            let v_fd = (a.position - b.position) / (2.0 * h);
            let a_fd = (a.velocity - b.velocity) / (2.0 * h);
            assert!((v_fd - s.velocity).norm() < 1e-8, "{} v at {t}", r.name());
            assert!(
                (a_fd - s.acceleration).norm() < 1e-8,
                "{} a at {t}",
                r.name()
            );
        }
    }
    // The seed's formulas.
    let t = 1.3f64;
    let s = Reference::Spiral.sample(t);
    assert!((s.position - Vector3::new(t.sin(), t.cos(), t)).norm() < 1e-15);
    let s = Reference::Figure8.sample(t);
    assert!((s.position - Vector3::new(t.sin(), t.sin() * t.cos(), 1.0)).norm() < 1e-15);
}

/// `Reference::position_sc` / `velocity_sc` (the fast path given `sin t`, `cos t`) against
/// `Reference::sample`: bit for bit for the spiral, hover and samples, to rounding for the
/// figure-8 (whose `sample` writes `½ sin 2t`, `cos 2t`); the batch env's formulas exactly; and
/// the env's use, `(sin, cos)` rotated along a look-ahead grid. Prints the measured deviations.
#[test]
fn sin_cos_fast_path_matches_sample() {
    let grid = (-2000..=20_000).map(|i| 0.5 * i as f64 + 0.013 * (i % 7) as f64);
    let mut worst_fig8 = 0.0f64;
    for t in grid {
        let (s, c) = t.sin_cos();
        for r in [Reference::Spiral, Reference::Figure8] {
            let (p, v) = (r.position_sc(s, c, t), r.velocity_sc(s, c, t));
            let want = r.sample(t);
            match r {
                Reference::Spiral => {
                    assert_eq!((p, v), (want.position, want.velocity), "spiral at {t}");
                    assert_eq!((p, v), (Vector3::new(s, c, t), Vector3::new(c, -s, 1.0)));
                }
                _ => {
                    let d = (p - want.position).amax().max((v - want.velocity).amax());
                    assert!(d <= 1e-15, "figure-8 at {t}: {d:e}");
                    worst_fig8 = worst_fig8.max(d);
                    // The batch env's formulas (`rust/env/src/batch.rs`), bit for bit.
                    assert_eq!(p, Vector3::new(s, s * c, 1.0));
                    assert_eq!(v, Vector3::new(c, c * c - s * s, 0.0));
                }
            }
        }
        let hover = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
        assert_eq!(hover.position_sc(s, c, t), hover.sample(t).position);
        assert_eq!(hover.velocity_sc(s, c, t), Vector3::zeros());
    }
    let r = spline();
    for i in -10..80 {
        let t = 0.05 * i as f64;
        let (s, c) = t.sin_cos();
        assert_eq!(r.position_sc(s, c, t), r.sample(t).position);
        assert_eq!(r.velocity_sc(s, c, t), r.sample(t).velocity);
    }
    // The look-ahead: (sin, cos) rotated by h = 0.1 s for 50 points from t0 = 37.3 s.
    let (h, t0) = (0.1f64, 37.3f64);
    let (sh, ch) = h.sin_cos();
    let (mut s, mut c) = t0.sin_cos();
    let mut worst_rot = 0.0f64;
    for k in 1..=50 {
        (s, c) = (s * ch + c * sh, c * ch - s * sh);
        let t = t0 + k as f64 * h;
        for r in [Reference::Spiral, Reference::Figure8] {
            let d = (r.position_sc(s, c, t) - r.sample(t).position).amax();
            worst_rot = worst_rot.max(d);
        }
    }
    assert!(worst_rot <= 1e-13, "rotated look-ahead: {worst_rot:e}");
    println!(
        "figure-8 fast path vs sample: {worst_fig8:.2e} m (|t| <= 1e4 s); \
         50 rotated look-ahead points: {worst_rot:.2e} m"
    );
}

fn spline() -> Reference {
    let times: Vec<f64> = vec![0.0, 0.5, 1.2, 2.0, 2.4, 3.5];
    let positions = times
        .iter()
        .map(|&t: &f64| Vector3::new(t.sin(), (2.0 * t).cos(), 0.3 * t * t))
        .collect();
    Reference::from_samples(times, positions, Some(vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5])).unwrap()
}

#[test]
fn spline_reference_interpolates_and_is_c2() {
    let r = spline();
    let Reference::Samples(s) = &r else {
        unreachable!()
    };
    for (t, p) in s.times().iter().zip(s.positions()) {
        assert!(
            (r.sample(*t).position - p).norm() < 1e-12,
            "through sample at {t}"
        );
    }
    let eps = 1e-7;
    for &t in &s.times()[1..s.times().len() - 1] {
        let (l, rr) = (r.sample(t - eps), r.sample(t + eps));
        assert!((l.position - rr.position).norm() < 1e-6);
        assert!((l.velocity - rr.velocity).norm() < 1e-5, "C1 at {t}");
        assert!(
            (l.acceleration - rr.acceleration).norm() < 1e-5,
            "C2 at {t}"
        );
    }
    // Derivatives consistent with the position inside an interval.
    let (t, h) = (1.6, 1e-5);
    let v_fd = (r.sample(t + h).position - r.sample(t - h).position) / (2.0 * h);
    let a_fd = (r.sample(t + h).velocity - r.sample(t - h).velocity) / (2.0 * h);
    assert!((v_fd - r.sample(t).velocity).norm() < 1e-8);
    assert!((a_fd - r.sample(t).acceleration).norm() < 1e-6);
    // Natural spline: zero acceleration at the ends; held outside the span.
    assert!(r.sample(1e-9).acceleration.norm() < 1e-6);
    assert_eq!(r.sample(10.0).position, *s.positions().last().unwrap());
    assert_eq!(r.sample(10.0).velocity, Vector3::zeros());
    // Yaw is interpolated linearly.
    assert!((r.sample(0.25).yaw - 0.05).abs() < 1e-12);
}

#[test]
fn invalid_samples_are_rejected() {
    let p = vec![Vector3::zeros(); 3];
    assert!(Reference::from_samples(vec![0.0], vec![Vector3::zeros()], None).is_err());
    assert!(Reference::from_samples(vec![0.0, 1.0], p.clone(), None).is_err());
    assert!(Reference::from_samples(vec![0.0, 1.0, 1.0], p.clone(), None).is_err());
    assert!(Reference::from_samples(vec![0.0, f64::NAN, 2.0], p.clone(), None).is_err());
    assert!(Reference::from_samples(vec![0.0, 1.0, 2.0], p.clone(), Some(vec![0.0])).is_err());
    assert!(Reference::by_name("circle").is_err());
    assert_eq!(Reference::by_name("figure-8").unwrap(), Reference::Figure8);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// The flat attitude with thrust `m‖a + g ẑ‖` reproduces the reference acceleration through
    /// the seed's translational equations (to 1e-9 m/s²).
    #[test]
    fn flat_attitude_reproduces_reference_acceleration(t in 0.0..30.0f64, which in 0usize..3) {
        let p = QuadParams::default();
        let r = [Reference::Spiral, Reference::Figure8, spline()][which].clone();
        let x = r.state(t, AttitudeRef::Flat, &p);
        let s = r.sample(t);
        let thrust = p.mass * (s.acceleration + Vector3::new(0.0, 0.0, p.gravity)).norm();
        // Rotor inputs giving that thrust and no moments, at the flat attitude.
        let u = Input::repeat(thrust / (4.0 * p.thrust_coeff));
        let f = dynamics(&p, &x, &u, &Wrench::ZERO);
        let acc = Vector3::new(f[6], f[7], f[8]);
        prop_assert!((acc - s.acceleration).norm() < 1e-9, "{} at {t}: {acc} vs {}", r.name(), s.acceleration);
        // The zero-attitude form keeps φ = θ = 0 and the same position / velocity.
        let z = r.state(t, AttitudeRef::Zero, &p);
        prop_assert_eq!(z[3], 0.0);
        prop_assert_eq!(z[4], 0.0);
        prop_assert_eq!(z.fixed_rows::<3>(0), x.fixed_rows::<3>(0));
    }

    #[test]
    fn flat_roll_pitch_inverts_thrust_direction(
        ax in -8.0..8.0f64, ay in -8.0..8.0f64, az in -5.0..8.0f64, yaw in -3.0..3.0f64,
    ) {
        let g = 9.81;
        let (phi, theta) = flat_roll_pitch(&Vector3::new(ax, ay, az), yaw, g);
        let d = Vector3::new(
            phi.cos() * theta.sin() * yaw.cos() + phi.sin() * yaw.sin(),
            phi.cos() * theta.sin() * yaw.sin() - phi.sin() * yaw.cos(),
            phi.cos() * theta.cos(),
        );
        let target = Vector3::new(ax, ay, az + g).normalize();
        prop_assert!((d - target).norm() < 1e-12);
    }
}
