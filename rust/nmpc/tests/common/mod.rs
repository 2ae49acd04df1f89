//! Shared helpers of the integration tests.
#![allow(dead_code)]

use quadnmpc_nmpc::{Nmpc, NmpcSettings};
use quadnmpc_plant::metrics::Metrics;
use quadnmpc_plant::sim::{simulate, SimConfig, SimResult};
use quadnmpc_plant::{Disturbance, Plant, QuadParams, Reference};

/// The three scenarios of the seed: spiral, figure-8, figure-8 with the 5 N step at 15 s.
pub fn scenarios() -> Vec<(&'static str, Reference, Disturbance)> {
    vec![
        ("spiral", Reference::Spiral, Disturbance::none()),
        ("figure8", Reference::Figure8, Disturbance::none()),
        ("figure8+step", Reference::Figure8, Disturbance::seed_step()),
    ]
}

/// 30 s closed loop at T = 0.1 s from X(0) = 0 on `Plant::default()`.
pub fn run(settings: &NmpcSettings, reference: &Reference, d: &Disturbance) -> SimResult {
    let mut c = Nmpc::new(settings.clone(), QuadParams::default()).expect("valid settings");
    let cfg = SimConfig {
        disturbance: d.clone(),
        ..SimConfig::default()
    };
    simulate(&Plant::default(), &mut c, reference, &cfg).expect("simulation runs")
}

/// Every input finite and within [0, 100]; no divergence.
pub fn assert_inputs_ok(r: &SimResult) {
    assert!(!r.diverged);
    for u in &r.inputs {
        for v in u.iter() {
            assert!(
                v.is_finite() && (0.0..=100.0).contains(v),
                "input {v} out of bounds"
            );
        }
    }
}

/// One-line summary of the metrics.
pub fn describe(name: &str, m: &Metrics) -> String {
    format!(
        "{name}: max err after settling {:.4} m, settling {:?} s, peak after dist {:?} m, recovery {:?} s",
        m.max_error_after_settling_m,
        m.settling_time_s,
        m.peak_error_after_disturbance_m,
        m.recovery_time_s
    )
}
