//! The tuned preset on plants whose parameters differ from the controller's model (see
//! `rust/nmpc/ABLATION.md`, "Model mismatch"). Run in release: `cargo test --release`.

mod common;

use common::{assert_inputs_ok, describe};
use quadnmpc_nmpc::estimator::DisturbanceEstimator;
use quadnmpc_nmpc::{EstimatorSettings, Nmpc, NmpcSettings};
use quadnmpc_plant::sim::{simulate, SimConfig, SimResult};
use quadnmpc_plant::{Disturbance, Input, Integrator, Plant, QuadParams, Reference, State, Wrench};

/// 30 s of the tuned preset (nominal model) on a plant with `plant_params`.
fn fly(plant_params: QuadParams, r: &Reference, d: Disturbance) -> SimResult {
    let mut c = Nmpc::new(NmpcSettings::tuned(), QuadParams::default()).expect("valid settings");
    let cfg = SimConfig {
        disturbance: d,
        ..SimConfig::default()
    };
    let plant = Plant::new(plant_params, 8).expect("valid plant");
    simulate(&plant, &mut c, r, &cfg).expect("simulation runs")
}

/// Max position error over t ≥ `from` [m].
fn max_error_from(r: &SimResult, from: f64) -> f64 {
    r.t.iter()
        .zip(r.position_errors())
        .filter(|(t, _)| **t >= from - 1e-9)
        .map(|(_, e)| e)
        .fold(0.0, f64::max)
}

/// Before the input-gain estimate, I_x = I_y 30 % above the model made the figure-8 diverge
/// (301 m) and mass −30 % ended 7.5 m off: the wrench observer turned the input-proportional
/// model error into a wrench that followed the last input.
#[test]
fn tuned_figure8_survives_heavier_roll_pitch_inertia_and_lighter_mass() {
    let nominal = QuadParams::default();
    let plants = [
        (
            "I_x = I_y × 1.3",
            QuadParams {
                ixx: 1.3 * nominal.ixx,
                iyy: 1.3 * nominal.iyy,
                ..nominal
            },
        ),
        (
            "mass × 0.7",
            QuadParams {
                mass: 0.7 * nominal.mass,
                ..nominal
            },
        ),
    ];
    for (name, p) in plants {
        let res = fly(p, &Reference::Figure8, Disturbance::none());
        assert_inputs_ok(&res);
        let m = res.metrics();
        eprintln!("{}", describe(name, &m));
        assert!(
            m.settled && m.max_error_after_settling_m <= 0.05,
            "{name}: {m:?}"
        );
        assert!(max_error_from(&res, 10.0) <= 0.01, "{name}: {m:?}");
    }
}

/// After the 5 N step a vehicle 20 % heavier or lighter than the model is back under 0.03 m
/// within 2 s (the lighter one thanks to the transient weights' recovery deadline: 2.3 s
/// without it, `ABLATION.md`).
#[test]
fn tuned_recovers_from_the_step_with_a_heavier_or_lighter_vehicle() {
    for factor in [1.2, 0.8] {
        let p = QuadParams {
            mass: factor * QuadParams::default().mass,
            ..QuadParams::default()
        };
        let res = fly(p, &Reference::Figure8, Disturbance::seed_step());
        let m = res.metrics();
        eprintln!("{}", describe(&format!("mass × {factor}, step"), &m));
        assert!(
            m.recovery_time_s.is_some_and(|t| t <= 2.0),
            "{factor}: {m:?}"
        );
    }
}

/// The observer's input-gain factors converge to the ratios of the plant to the model.
#[test]
fn input_gains_converge_to_the_plant_over_model_ratios() {
    let model = QuadParams::default();
    let truth = QuadParams {
        mass: 1.25 * model.mass,
        ixx: 0.8 * model.ixx,
        ..model
    };
    let plant = Plant::new(truth, 8).expect("valid plant");
    let mut est = DisturbanceEstimator::new(EstimatorSettings {
        enabled: true,
        estimate_input_gains: true,
        ..EstimatorSettings::default()
    });
    let mut x = State::zeros();
    for k in 0..100 {
        // Varying thrust and roll moment so that the gains are distinguishable from a wrench.
        let s = (0.7 * k as f64).sin();
        let base = model.hover_input() * (1.0 + 0.3 * s);
        let u = Input::new(base, base - 3.0 * s, base, base + 3.0 * s);
        let x1 = plant.step(&x, &u, 0.1, &Wrench::ZERO);
        est.update(&model, Integrator::Rk4, 1, &x, &u, &x1, 0.1);
        x = x1;
    }
    let [kt, kx, ky, kz] = est.input_gains();
    eprintln!("gains {:?} force {:?}", est.input_gains(), est.estimate());
    assert!((kt - 0.8).abs() < 0.02, "k_T = {kt}");
    assert!((kx - 1.25).abs() < 0.05, "k_x = {kx}");
    assert!(
        (ky - 1.0).abs() < 0.05 && (kz - 1.0).abs() < 0.05,
        "{ky} {kz}"
    );
    assert!(est.estimate().force.norm() < 0.5, "{:?}", est.estimate());
}
