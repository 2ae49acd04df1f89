//! Metrics on hand-made sequences, `simulate` semantics, and the PID on the seed's scenarios.

use quadnmpc_plant::metrics::{position_errors, Metrics, MetricsConfig};
use quadnmpc_plant::pid::{Pid, PidGains};
use quadnmpc_plant::sim::{simulate, ControlInfo, Controller, SimConfig};
use quadnmpc_plant::{Disturbance, Input, Plant, PlantError, QuadParams, Reference, State};

const DT: f64 = 0.1;

fn times(n: usize) -> Vec<f64> {
    (0..n).map(|k| k as f64 * DT).collect()
}

#[test]
fn metrics_known_settling_time_and_effort() {
    // e = 1.0 for t < 1 s, then 0.04, with a spike of 0.06 at t = 2.0 s, then 0.01.
    let t = times(51);
    let e: Vec<f64> = t
        .iter()
        .map(|&t| {
            if t < 1.0 - 1e-9 {
                1.0
            } else if (t - 2.0).abs() < 1e-9 {
                0.06
            } else if t < 2.0 {
                0.04
            } else {
                0.01
            }
        })
        .collect();
    let u = vec![Input::new(3.0, 4.0, 0.0, 0.0); 50]; // ‖U‖ = 5
    let m = Metrics::evaluate(&t, &e, &u, DT, &MetricsConfig::default()).unwrap();
    assert!(m.settled);
    assert!((m.settling_time_s.unwrap() - 2.1).abs() < 1e-9);
    assert!((m.max_error_after_settling_m - 0.01).abs() < 1e-15);
    assert!((m.max_error_m - 1.0).abs() < 1e-15);
    assert!((m.final_error_m - 0.01).abs() < 1e-15);
    let rms = (e.iter().map(|v| v * v).sum::<f64>() / 51.0).sqrt();
    assert!((m.rms_error_m - rms).abs() < 1e-15);
    assert!((m.effort_mean_norm - 5.0).abs() < 1e-12);
    assert!((m.effort_frobenius - (50.0f64 * 25.0).sqrt()).abs() < 1e-12);
    assert!((m.effort_integral - 50.0 * 5.0 * DT).abs() < 1e-12);
    assert_eq!((m.u_min, m.u_max), (0.0, 4.0));
    assert_eq!(m.bound_violations, 0);
    assert_eq!(m.steps, 50);
    assert_eq!(m.peak_error_after_disturbance_m, None);
    assert_eq!(m.recovery_time_s, None);
    // A tighter band is never met at the end → not settled, error after the 3 s transient.
    let cfg = MetricsConfig {
        threshold: 0.005,
        ..MetricsConfig::default()
    };
    let m = Metrics::evaluate(&t, &e, &u, DT, &cfg).unwrap();
    assert!(!m.settled);
    assert_eq!(m.settling_time_s, None);
    assert!((m.max_error_after_settling_m - 0.01).abs() < 1e-15);
    // Settled from the first sample.
    let m = Metrics::evaluate(&t, &[0.0; 51], &u, DT, &MetricsConfig::default()).unwrap();
    assert_eq!(m.settling_time_s, Some(0.0));
}

#[test]
fn metrics_disturbance_window_peak_and_recovery() {
    // Settles at 1.0 s; disturbance at 3.0 s raises the error to 0.2, back below 0.03 at 4.0 s.
    let t = times(61);
    let e: Vec<f64> = t
        .iter()
        .map(|&t| match t {
            t if t < 1.0 - 1e-9 => 0.5,
            t if t < 3.0 - 1e-9 => 0.02,
            t if t < 3.5 - 1e-9 => 0.2,
            t if t < 4.0 - 1e-9 => 0.04,
            _ => 0.01,
        })
        .collect();
    let u = vec![Input::repeat(5.0); 60];
    let cfg = MetricsConfig {
        disturbance_onset: Some(3.0),
        ..MetricsConfig::default()
    };
    let m = Metrics::evaluate(&t, &e, &u, DT, &cfg).unwrap();
    assert!((m.settling_time_s.unwrap() - 1.0).abs() < 1e-9);
    assert!(
        (m.max_error_after_settling_m - 0.02).abs() < 1e-15,
        "window excludes t >= 3"
    );
    assert!((m.peak_error_after_disturbance_m.unwrap() - 0.2).abs() < 1e-15);
    assert!((m.recovery_time_s.unwrap() - 1.0).abs() < 1e-9);
    // Not recovered: error still above the recovery band at the end.
    let mut e2 = e.clone();
    *e2.last_mut().unwrap() = 0.05;
    let m = Metrics::evaluate(&t, &e2, &u, DT, &cfg).unwrap();
    assert_eq!(m.recovery_time_s, None);
    // JSON: absent values are null, names as documented.
    let v: serde_json::Value = serde_json::to_value(m).unwrap();
    assert!(v["recovery_time_s"].is_null());
    for key in [
        "max_error_after_settling_m",
        "settling_time_s",
        "rms_error_m",
        "peak_error_after_disturbance_m",
        "recovery_time_s",
        "effort_mean_norm",
        "effort_frobenius",
        "effort_integral",
        "u_min",
        "u_max",
        "bound_violations",
        "settled",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
}

#[test]
fn metrics_bound_violations_and_errors() {
    let t = times(4);
    let u = vec![
        Input::new(-0.1, 0.0, 100.0, 100.0 + 1e-12),
        Input::new(50.0, 101.0, -1e-12, 3.0),
        Input::new(1.0, 1.0, 1.0, 1.0),
    ];
    let m = Metrics::evaluate(&t, &[0.0; 4], &u, DT, &MetricsConfig::default()).unwrap();
    assert_eq!(m.bound_violations, 2);
    assert_eq!((m.u_min, m.u_max), (-0.1, 101.0));
    let cfg = MetricsConfig::default();
    assert!(Metrics::evaluate(&t, &[0.0; 3], &u, DT, &cfg).is_err());
    assert!(Metrics::evaluate(&[], &[], &u, DT, &cfg).is_err());
    assert!(Metrics::evaluate(&t, &[0.0, f64::NAN, 0.0, 0.0], &u, DT, &cfg).is_err());
    assert!(Metrics::evaluate(&[0.0, 0.2, 0.1, 0.3], &[0.0; 4], &u, DT, &cfg).is_err());
    let bad = [
        MetricsConfig {
            threshold: 0.0,
            ..cfg
        },
        MetricsConfig {
            recovery_threshold: f64::NAN,
            ..cfg
        },
        MetricsConfig {
            transient_s: -1.0,
            ..cfg
        },
        MetricsConfig {
            u_lo: 1.0,
            u_hi: 0.0,
            ..cfg
        },
        MetricsConfig {
            disturbance_onset: Some(0.0),
            ..cfg
        },
    ];
    for b in bad {
        assert!(b.validate().is_err(), "{b:?}");
        assert!(Metrics::evaluate(&t, &[0.0; 4], &u, DT, &b).is_err());
    }
    let mut x = State::zeros();
    x[2] = 2.0;
    assert_eq!(position_errors(&[x], &[State::zeros()]), vec![2.0]);
}

/// Replays a fixed input; can be made to fail or to return NaN.
struct Constant {
    u: Input,
    fail_at: Option<f64>,
    resets: usize,
}

impl Controller for Constant {
    fn name(&self) -> String {
        "constant".into()
    }
    fn reset(&mut self) {
        self.resets += 1;
    }
    fn control(
        &mut self,
        t: f64,
        _state: &State,
        _reference: &Reference,
    ) -> Result<Input, PlantError> {
        match self.fail_at {
            Some(tf) if t >= tf => Err(PlantError::Controller("solver failed".into())),
            _ => Ok(self.u),
        }
    }
    fn last_info(&self) -> ControlInfo {
        ControlInfo {
            iterations: 3,
            ..ControlInfo::default()
        }
    }
}

fn constant(u: Input) -> Constant {
    Constant {
        u,
        fail_at: None,
        resets: 0,
    }
}

#[test]
fn simulate_records_zero_order_hold_timing() {
    let plant = Plant::default();
    let p = *plant.params();
    let mut c = constant(Input::repeat(p.hover_input()));
    let cfg = SimConfig {
        duration: 2.0,
        disturbance: Disturbance::force_step(1.0, nalgebra::Vector3::x(), 2.0).unwrap(),
        ..SimConfig::default()
    };
    let r = simulate(&plant, &mut c, &Reference::Figure8, &cfg).unwrap();
    assert_eq!(c.resets, 1);
    assert_eq!(r.t.len(), 21);
    assert_eq!(r.states.len(), 21);
    assert_eq!(r.reference.len(), 21);
    assert_eq!(r.inputs.len(), 20);
    assert_eq!(r.wrench.len(), 20);
    assert_eq!(r.control_time_s.len(), 20);
    assert_eq!(r.info.len(), 20);
    assert_eq!(r.info[0].iterations, 3);
    assert!(!r.diverged);
    assert!((r.t[20] - 2.0).abs() < 1e-12);
    // The wrench is sampled at the start of each period: zero over [0.9, 1.0), 2 N from 1.0 on.
    assert_eq!(r.wrench[9].force.x, 0.0);
    assert_eq!(r.wrench[10].force.x, 2.0);
    // Hover input, no force: at rest until 1.0 s; then x accelerates at F/m.
    assert!(r.states[10].norm() < 1e-12);
    let expected_x = 0.5 * (2.0 / p.mass) * 1.0f64.powi(2);
    assert!((r.states[20][0] - expected_x).abs() < 1e-9);
    // States match a hand-rolled loop.
    let mut x = State::zeros();
    for k in 0..20 {
        x = plant.step(&x, &r.inputs[k], 0.1, &r.wrench[k]);
        assert_eq!(x, r.states[k + 1]);
    }
    // Reference is the 12-state zero-attitude reference.
    assert_eq!(r.reference[5][0], (0.5f64).sin());
    // Metrics take the onset from the disturbance.
    let m = r.metrics();
    assert!(m.peak_error_after_disturbance_m.is_some());
    assert_eq!(cfg.disturbance_onset(), Some(1.0));
}

#[test]
fn simulate_errors_and_divergence() {
    let plant = Plant::default();
    let cfg = SimConfig {
        duration: 1.0,
        ..SimConfig::default()
    };
    // Controller error → PlantError::Controller with context.
    let mut c = constant(Input::repeat(5.0));
    c.fail_at = Some(0.5);
    match simulate(&plant, &mut c, &Reference::Spiral, &cfg) {
        Err(PlantError::Controller(msg)) => {
            assert!(
                msg.contains("constant") && msg.contains("solver failed"),
                "{msg}"
            )
        }
        other => panic!("{other:?}"),
    }
    // Non-finite input → NonFinite error.
    let mut c = constant(Input::new(1.0, f64::NAN, 1.0, 1.0));
    assert!(matches!(
        simulate(&plant, &mut c, &Reference::Spiral, &cfg),
        Err(PlantError::NonFinite {
            name: "u",
            index: 1
        })
    ));
    // Inputs are not clamped: violations are recorded.
    let mut c = constant(Input::new(-1.0, 5.0, 5.0, 120.0));
    let r = simulate(&plant, &mut c, &Reference::Spiral, &cfg).unwrap();
    assert_eq!(r.metrics().bound_violations, 20);
    // A huge (finite) input overflows the state: the run stops early, truncated and flagged.
    let mut c = constant(Input::new(f64::MAX, 0.0, 0.0, 0.0));
    let r = simulate(&plant, &mut c, &Reference::Spiral, &cfg).unwrap();
    assert!(r.diverged);
    assert_eq!(r.states.len(), r.inputs.len() + 1);
    assert_eq!(r.t.len(), r.states.len());
    assert!(r.states.iter().all(|x| x.iter().all(|v| v.is_finite())));
    assert!(r.metrics().diverged);
    // Invalid settings.
    for bad in [
        SimConfig {
            dt: 0.0,
            ..SimConfig::default()
        },
        SimConfig {
            duration: f64::NAN,
            ..SimConfig::default()
        },
        SimConfig {
            duration: 0.01,
            ..SimConfig::default()
        },
        SimConfig {
            initial_state: State::repeat(f64::INFINITY),
            ..SimConfig::default()
        },
    ] {
        assert!(bad.validate().is_err());
        assert!(simulate(
            &plant,
            &mut constant(Input::zeros()),
            &Reference::Spiral,
            &bad
        )
        .is_err());
    }
    assert!(PidGains {
        kp_xy: -1.0,
        ..PidGains::default()
    }
    .validate()
    .is_err());
    assert!(PidGains {
        u_max: -1.0,
        ..PidGains::default()
    }
    .validate()
    .is_err());
    assert!(Pid::new(
        QuadParams {
            mass: -1.0,
            ..QuadParams::default()
        },
        PidGains::default()
    )
    .is_err());
}

/// Stated bounds of the PID on the seed's scenarios (30 s, dt = 0.1 s, X(0) = 0). The measured
/// values (printed by `cargo run --release -p quadnmpc-plant --example integrator_accuracy`, listed
/// in `benchmarks/integrator_accuracy.md`) are about 0.05 m, 7.8 s and 1.24 m; the bounds leave
/// margin.
const MAX_ERROR_AFTER_SETTLING: f64 = 0.1;
const MAX_SETTLING_TIME: f64 = 10.0;
const MAX_PEAK_AFTER_STEP: f64 = 1.5;

fn fly(reference: Reference, disturbance: Disturbance) -> quadnmpc_plant::SimResult {
    let mut pid = Pid::default();
    let cfg = SimConfig {
        disturbance,
        ..SimConfig::default()
    };
    simulate(&Plant::default(), &mut pid, &reference, &cfg).unwrap()
}

fn check_common(r: &quadnmpc_plant::SimResult) -> Metrics {
    assert!(!r.diverged);
    assert_eq!(r.states.len(), 301);
    assert!(r.states.iter().all(|x| x.iter().all(|v| v.is_finite())));
    let m = r.metrics();
    assert_eq!(m.bound_violations, 0, "PID clamps to [0, 100]");
    assert!(m.u_min >= 0.0 && m.u_max <= 100.0);
    m
}

#[test]
fn pid_flies_the_spiral() {
    let m = check_common(&fly(Reference::Spiral, Disturbance::none()));
    assert!(m.settled, "{m:?}");
    assert!(
        m.max_error_after_settling_m < MAX_ERROR_AFTER_SETTLING,
        "{m:?}"
    );
    assert!(m.settling_time_s.unwrap() < MAX_SETTLING_TIME, "{m:?}");
}

#[test]
fn pid_flies_the_figure8() {
    let m = check_common(&fly(Reference::Figure8, Disturbance::none()));
    assert!(m.settled, "{m:?}");
    assert!(
        m.max_error_after_settling_m < MAX_ERROR_AFTER_SETTLING,
        "{m:?}"
    );
    assert!(m.settling_time_s.unwrap() < MAX_SETTLING_TIME, "{m:?}");
}

#[test]
fn pid_rejects_the_seed_step() {
    let r = fly(Reference::Figure8, Disturbance::seed_step());
    let m = check_common(&r);
    assert!(m.settled, "{m:?}");
    assert!(
        m.max_error_after_settling_m < MAX_ERROR_AFTER_SETTLING,
        "{m:?}"
    );
    assert!(
        m.peak_error_after_disturbance_m.unwrap() < MAX_PEAK_AFTER_STEP,
        "{m:?}"
    );
    // Integral action removes the 2.5 m/s² offset: small error over the last 5 s.
    let e = r.position_errors();
    let tail = e[250..].iter().copied().fold(0.0, f64::max);
    assert!(tail < 0.05, "tail error {tail}");
}

/// The PID uses the nominal model; the plant's mass (±20 %) or inertia (±30 %) differ.
#[test]
fn pid_tolerates_model_mismatch() {
    for (mass, inertia) in [(0.8, 1.0), (1.2, 1.0), (1.0, 0.7), (1.0, 1.3)] {
        let p = QuadParams {
            mass: 2.0 * mass,
            ixx: 1.2 * inertia,
            iyy: 1.2 * inertia,
            izz: 2.3 * inertia,
            ..QuadParams::default()
        };
        let plant = Plant::new(p, 8).unwrap();
        for reference in [Reference::Spiral, Reference::Figure8] {
            let r = simulate(
                &plant,
                &mut Pid::default(),
                &reference,
                &SimConfig::default(),
            )
            .unwrap();
            let e = r.position_errors();
            let tail = e[100..].iter().copied().fold(0.0, f64::max);
            assert!(!r.diverged && tail < 0.3, "m x{mass}, I x{inertia}: {tail}");
        }
    }
}

#[test]
fn pid_reset_clears_the_integral() {
    let mut pid = Pid::default();
    let r = Reference::hover(nalgebra::Vector3::new(0.05, 0.0, 0.0), 0.0);
    for k in 0..10 {
        pid.control(k as f64 * 0.1, &State::zeros(), &r).unwrap();
    }
    assert!(pid.integral().norm() > 0.0);
    pid.reset();
    assert_eq!(pid.integral().norm(), 0.0);
    assert_eq!(pid.name(), "pid");
    assert!(pid.control(0.0, &State::repeat(f64::NAN), &r).is_err());
}

mod metric_properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        /// Invariants of the definitions on random error and input sequences.
        #[test]
        fn metric_invariants(
            e in prop::collection::vec(0.0..0.2f64, 2..80),
            u in prop::collection::vec(prop::array::uniform4(-10.0..110.0f64), 1..80),
            onset in prop::option::of(0.05..8.0f64),
        ) {
            let t = times(e.len());
            let inputs: Vec<Input> = u.iter().map(|v| Input::from_column_slice(v)).collect();
            let cfg = MetricsConfig { disturbance_onset: onset, ..MetricsConfig::default() };
            let m = Metrics::evaluate(&t, &e, &inputs, DT, &cfg).unwrap();
            let window_end = match onset {
                Some(td) => t.iter().filter(|&&tk| tk < td - 1e-9).count(),
                None => e.len(),
            };
            if let Some(ts) = m.settling_time_s {
                prop_assert!(m.settled);
                let k = t.iter().position(|&tk| tk == ts).unwrap();
                prop_assert!(e[k..window_end].iter().all(|&v| v < cfg.threshold));
                prop_assert!(k == 0 || e[k - 1] >= cfg.threshold);
                prop_assert!(m.max_error_after_settling_m < cfg.threshold);
            } else {
                prop_assert!(!m.settled);
            }
            prop_assert!(m.rms_error_m <= m.max_error_m + 1e-15);
            prop_assert!(m.max_error_after_settling_m <= m.max_error_m);
            let k = inputs.len() as f64;
            prop_assert!(m.effort_mean_norm <= m.effort_frobenius / k.sqrt() + 1e-9);
            prop_assert!((m.effort_integral - m.effort_mean_norm * k * DT).abs() < 1e-9);
            prop_assert!(m.u_min <= m.u_max);
            let outside = u.iter().flatten().filter(|&&v| !(0.0..=100.0).contains(&v)).count();
            prop_assert_eq!(m.bound_violations, outside);
            prop_assert_eq!(m.peak_error_after_disturbance_m.is_some(), onset.is_some() && window_end < e.len());
        }
    }
}
