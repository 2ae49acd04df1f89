//! Disturbance estimation: the tuned preset's observer against faster ones and against oracles,
//! on the 5 N step, steady wind, gusts and measurement noise (`rust/nmpc/ABLATION.md`,
//! "Disturbance estimation").
//!
//! `cargo run --release -p quadnmpc-nmpc --example disturbance`
//!
//! Rows: the tuned preset (Kalman filter on wrench and input gains, wrench gain 0.7, peak-aware
//! [`TransientWeights`]: for 2.5 s after its force estimate jumps by more than 2.5 N in one
//! sample, position weight 400, R = 0.01·I, terminal ×10, and from 1.4 s after a confirmed jump
//! the recovery deadline), the same without the deadline and without the transient weights, and
//! — all without them, to compare estimators alone — the filter with steady-state wrench gains
//! 0.9 and 0.99 (faster), the additive wrench observer without input gains at gains 0.7 and
//! 0.99, and two oracles that are told the true wrench instead of estimating it: at the sample
//! it starts (not causal: it knows the step before its effect can be measured) and one sample
//! later (what a perfect estimator can know: the step at 15.0 s first shows in the state
//! measured at 15.1 s). Scenarios, all on the figure-8, 30 s, `Plant::default()`, true
//! parameters:
//!
//! * step: the seed's 5 N +x step at 15 s; peak error after it and recovery (back under 0.03 m);
//! * wind: a steady 3 N force along (1, 1, 0)/√2 from t = 0; max error after settling;
//! * gusts: piecewise-constant horizontal forces of 0–2 N, each held 0.5–2 s (seeded);
//!   max error after 3 s;
//! * noise: no disturbance, Gaussian measurement noise σ = 1 cm / 0.01 rad / 2 cm/s /
//!   0.02 rad/s on the state the controller measures; worst max error after settling over 5
//!   noise seeds (the error is the true state's);
//! * step + noise: both; worst peak over the same 5 seeds.
//!
//! A second table flies the tuned preset with and without the transient weights against 5 N
//! steps along other axes on the figure-8, the spiral and hover at (0, 0, 1) m, and against the
//! seed's step on the figure-8 with the plant's mass 0.8× and 1.2× the model's. With
//! `-- --sweep`, a third table: the tuned preset without transient weights but with other fixed
//! weights (position, attitude, velocity, R, terminal scale) — those that recover from the
//! seed's step within 1.5 s, with their nominal figure-8 and spiral errors. With
//! `-- --sweep-transient`, a fourth: other transient weight sets (terminal ×10) on the seed's
//! step, nominal and at 0.8× the mass. Prints
//! Markdown tables; never asserts.

mod common;

use common::without_deadline;
use nalgebra::Vector3;
use quadnmpc_nmpc::{Nmpc, NmpcSettings, TransientWeights};
use quadnmpc_plant::sim::{simulate, ControlInfo, Controller, SimConfig};
use quadnmpc_plant::{Disturbance, Input, Plant, QuadParams, Reference, State, Wrench};

/// The tuned NMPC without an estimator, told the true wrench `lag` seconds late.
struct Oracle {
    inner: Nmpc,
    disturbance: Disturbance,
    lag: f64,
}

impl Controller for Oracle {
    fn name(&self) -> String {
        "nmpc-oracle".into()
    }
    fn reset(&mut self) {
        Controller::reset(&mut self.inner);
    }
    fn control(
        &mut self,
        t: f64,
        state: &State,
        reference: &Reference,
    ) -> quadnmpc_plant::Result<Input> {
        let w = self.disturbance.wrench_at(t - self.lag + 1e-9);
        self.inner.set_disturbance_estimate(w);
        self.inner.control(t, state, reference)
    }
    fn last_info(&self) -> ControlInfo {
        self.inner.last_info()
    }
}

/// The tuned preset with other transient weights: position, attitude, velocity, R, terminal
/// scale (the rest as the preset's before the recovery deadline: no deadline, hold 2 s).
fn with_transient(
    tuned: &NmpcSettings,
    [q_pos, q_att, q_vel, r, terminal]: [f64; 5],
) -> NmpcSettings {
    let mut tw = without_deadline(TransientWeights::default());
    tw.q_diag[..3].iter_mut().for_each(|w| *w = q_pos);
    tw.q_diag[3..6].iter_mut().for_each(|w| *w = q_att);
    tw.q_diag[6..9].iter_mut().for_each(|w| *w = q_vel);
    tw.r_diag.iter_mut().for_each(|w| *w = r);
    tw.terminal_scale = terminal;
    NmpcSettings {
        transient: Some(tw),
        ..tuned.clone()
    }
}

/// The tuned preset without its transient weights.
fn without_transient(tuned: &NmpcSettings) -> NmpcSettings {
    NmpcSettings {
        transient: None,
        ..tuned.clone()
    }
}

/// A seeded schedule of horizontal gusts: 0–2 N in a random direction, each held 0.5–2 s.
fn gusts(seed: u64) -> Disturbance {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut uniform = move || {
        // xorshift64*: enough for a reproducible schedule
        s ^= s >> 12;
        s ^= s << 25;
        s ^= s >> 27;
        (s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut t, mut segments) = (3.0, Vec::new());
    while t < 30.0 {
        let (amp, dir) = (2.0 * uniform(), std::f64::consts::TAU * uniform());
        let force = Vector3::new(amp * dir.cos(), amp * dir.sin(), 0.0);
        segments.push((t, Wrench::from_force(force)));
        t += 0.5 + 1.5 * uniform();
    }
    Disturbance::piecewise(segments).expect("increasing times")
}

const NOISE: [f64; 12] = [
    0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02,
];
const NOISE_SEEDS: u64 = 5;

fn main() {
    let tuned = NmpcSettings::tuned();
    let fixed = without_transient(&tuned);
    let mut no_deadline = tuned.clone();
    no_deadline.transient = no_deadline.transient.map(without_deadline);
    let mut rows: Vec<(String, NmpcSettings)> = vec![
        (
            "tuned (KF gain 0.7, transient weights)".into(),
            tuned.clone(),
        ),
        (
            "tuned, transient weights without the deadline".into(),
            no_deadline.clone(),
        ),
        ("tuned without transient weights".into(), fixed.clone()),
    ];
    for g in [0.9, 0.99] {
        let mut s = fixed.clone();
        s.estimator.gain = g;
        rows.push((format!("tuned, KF gain {g}"), s));
    }
    for g in [0.7, 0.99] {
        let mut s = fixed.clone();
        s.estimator.estimate_input_gains = false;
        s.estimator.gain = g;
        rows.push((format!("tuned, additive observer gain {g}"), s));
    }
    let params = QuadParams::default();
    let plant = Plant::default();
    let wind = Disturbance::constant(Wrench::from_force(Vector3::new(
        2.0_f64.sqrt() * 1.5,
        2.0_f64.sqrt() * 1.5,
        0.0,
    )));
    let scenarios: Vec<(&str, Disturbance, bool)> = vec![
        ("step", Disturbance::seed_step(), false),
        ("wind", wind, false),
        ("gusts", gusts(7), false),
        ("noise", Disturbance::none(), true),
        ("step+noise", Disturbance::seed_step(), true),
    ];

    println!(
        "| estimator | step peak [m] | step recovery [s] | wind max err [m] | gusts max err [m] | noise max err [m] | step+noise peak [m] | fallbacks |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let run = |label: &str, make: &dyn Fn(&Disturbance) -> Box<dyn Controller>| {
        let mut cells = Vec::new();
        let mut fallbacks = 0;
        for (name, disturbance, noisy) in &scenarios {
            let seeds = if *noisy { 0..NOISE_SEEDS } else { 0..1 };
            let mut worst = (0.0_f64, Some(0.0_f64));
            for seed in seeds {
                let cfg = SimConfig {
                    disturbance: disturbance.clone(),
                    measurement_noise: if *noisy { NOISE } else { [0.0; 12] },
                    noise_seed: seed,
                    ..SimConfig::default()
                };
                let mut c = make(disturbance);
                let res =
                    simulate(&plant, c.as_mut(), &Reference::Figure8, &cfg).expect("simulation");
                fallbacks += res.info.iter().filter(|i| i.fallback).count();
                let m = res.metrics();
                let value = if name.starts_with("step") {
                    m.peak_error_after_disturbance_m.unwrap_or(f64::NAN)
                } else if *name == "gusts" {
                    // gusts start at 3 s: every error after the initial transient counts
                    res.position_errors()
                        .iter()
                        .zip(&res.t)
                        .filter(|(_, t)| **t >= 3.0)
                        .map(|(e, _)| *e)
                        .fold(0.0, f64::max)
                } else {
                    m.max_error_after_settling_m
                };
                worst.0 = worst.0.max(value);
                worst.1 = match (worst.1, m.recovery_time_s) {
                    (Some(a), Some(b)) => Some(a.max(b)),
                    _ => None,
                };
            }
            cells.push(format!("{:.4}", worst.0));
            if *name == "step" {
                cells.push(worst.1.map_or("—".into(), |r| format!("{r:.1}")));
            }
        }
        println!("| {label} | {} | {fallbacks} |", cells.join(" | "));
    };
    for (label, settings) in &rows {
        run(label, &|_| {
            Box::new(Nmpc::new(settings.clone(), params).expect("valid settings"))
        });
    }
    for (label, lag) in [
        ("oracle: true wrench at its onset (not causal)", 0.0),
        ("oracle: true wrench one sample late", 0.1),
    ] {
        let mut s = fixed.clone();
        s.estimator.enabled = false;
        run(label, &|d| {
            Box::new(Oracle {
                inner: Nmpc::new(s.clone(), params).expect("valid settings"),
                disturbance: d.clone(),
                lag,
            })
        });
    }

    println!();
    println!("| controller | reference | step axis | peak [m] | recovery [s] |");
    println!("|---|---|---|---|---|");
    let hover = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
    for (label, settings) in [
        ("tuned", &tuned),
        ("tuned without the deadline", &no_deadline),
        ("tuned without transient weights", &fixed),
    ] {
        for reference in [Reference::Figure8, Reference::Spiral, hover.clone()] {
            for axis in [
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [-1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 0.0, -1.0],
            ] {
                let d =
                    Disturbance::force_step(15.0, Vector3::from(axis), 5.0).expect("valid step");
                let cfg = SimConfig {
                    disturbance: d,
                    ..SimConfig::default()
                };
                let mut c = Nmpc::new(settings.clone(), params).expect("valid settings");
                let m = simulate(&plant, &mut c, &reference, &cfg)
                    .expect("simulation")
                    .metrics();
                println!(
                    "| {label} | {} | {axis:?} | {:.3} | {} |",
                    reference.name(),
                    m.peak_error_after_disturbance_m.unwrap_or(f64::NAN),
                    m.recovery_time_s.map_or("—".into(), |r| format!("{r:.1}")),
                );
            }
        }
    }
    println!();
    println!("| controller | plant mass / model mass | peak [m] | recovery [s] |");
    println!("|---|---|---|---|");
    for (label, settings) in [
        ("tuned", &tuned),
        ("tuned without the deadline", &no_deadline),
        ("tuned without transient weights", &fixed),
    ] {
        for factor in [0.8, 1.2] {
            let other = QuadParams {
                mass: params.mass * factor,
                ..params
            };
            let plant = Plant::new(other, plant.substeps()).expect("valid plant parameters");
            let cfg = SimConfig {
                disturbance: Disturbance::seed_step(),
                ..SimConfig::default()
            };
            let mut c = Nmpc::new(settings.clone(), params).expect("valid settings");
            let m = simulate(&plant, &mut c, &Reference::Figure8, &cfg)
                .expect("simulation")
                .metrics();
            println!(
                "| {label} | {factor} | {:.3} | {} |",
                m.peak_error_after_disturbance_m.unwrap_or(f64::NAN),
                m.recovery_time_s.map_or("—".into(), |r| format!("{r:.1}")),
            );
        }
    }
    if std::env::args().any(|a| a == "--sweep") {
        sweep(&fixed, params, &plant);
    }
    if std::env::args().any(|a| a == "--sweep-transient") {
        sweep_transient(&tuned, params, &plant);
    }
}

/// Transient weight sets: the seed's step on the nominal plant and on one with 0.8× the model's
/// mass.
fn sweep_transient(tuned: &NmpcSettings, params: QuadParams, plant: &Plant) {
    println!();
    println!("| q_pos | q_att | q_vel | R | step peak [m] | recovery [s] | mass 0.8×: peak [m] | recovery [s] |");
    println!("|---|---|---|---|---|---|---|---|");
    let lighter = Plant::new(
        QuadParams {
            mass: 0.8 * params.mass,
            ..params
        },
        plant.substeps(),
    )
    .expect("valid plant parameters");
    let cfg = SimConfig {
        disturbance: Disturbance::seed_step(),
        ..SimConfig::default()
    };
    let fmt = |r: Option<f64>| r.map_or("—".into(), |r| format!("{r:.1}"));
    for q_pos in [250.0, 400.0, 800.0] {
        for q_att in [0.0, 2.0, 10.0] {
            for q_vel in [25.0, 50.0, 100.0] {
                for r in [0.002, 0.01] {
                    let fly = |plant: &Plant| {
                        let s = with_transient(tuned, [q_pos, q_att, q_vel, r, 10.0]);
                        let mut c = Nmpc::new(s, params).expect("valid settings");
                        simulate(plant, &mut c, &Reference::Figure8, &cfg)
                            .expect("simulation")
                            .metrics()
                    };
                    let (m, l) = (fly(plant), fly(&lighter));
                    println!(
                        "| {q_pos} | {q_att} | {q_vel} | {r} | {:.3} | {} | {:.3} | {} |",
                        m.peak_error_after_disturbance_m.unwrap_or(f64::NAN),
                        fmt(m.recovery_time_s),
                        l.peak_error_after_disturbance_m.unwrap_or(f64::NAN),
                        fmt(l.recovery_time_s),
                    );
                }
            }
        }
    }
}

/// Fixed-weight variants of the tuned preset (without transient weights) that recover from the seed's step within 1.5 s.
fn sweep(tuned: &NmpcSettings, params: QuadParams, plant: &Plant) {
    println!();
    println!("| q_pos | q_att | q_vel | R | terminal | step peak [m] | recovery [s] | figure-8 [m] | spiral [m] |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let (mut tried, mut fast) = (0, 0);
    let step = SimConfig {
        disturbance: Disturbance::seed_step(),
        ..SimConfig::default()
    };
    let nominal = SimConfig::default();
    for q_pos in [150.0, 250.0, 400.0, 500.0] {
        for q_att in [0.0, 2.0, 8.0] {
            for q_vel in [15.0, 25.0, 50.0] {
                for r in [0.01, 0.05] {
                    for terminal in [5.0, 10.0] {
                        let mut s = tuned.clone();
                        s.q_diag[..3].iter_mut().for_each(|w| *w = q_pos);
                        s.q_diag[3..6].iter_mut().for_each(|w| *w = q_att);
                        s.q_diag[6..9].iter_mut().for_each(|w| *w = q_vel);
                        s.r_diag.iter_mut().for_each(|w| *w = r);
                        s.terminal_scale = terminal;
                        let fly = |reference: Reference, cfg: &SimConfig| {
                            let mut c = Nmpc::new(s.clone(), params).expect("valid settings");
                            simulate(plant, &mut c, &reference, cfg)
                                .expect("simulation")
                                .metrics()
                        };
                        tried += 1;
                        let m = fly(Reference::Figure8, &step);
                        if m.recovery_time_s.is_none_or(|r| r > 1.5 + 1e-9) {
                            continue;
                        }
                        fast += 1;
                        let spiral = fly(Reference::Spiral, &nominal);
                        println!(
                            "| {q_pos} | {q_att} | {q_vel} | {r} | {terminal} | {:.3} | {:.1} | {:.4} | {:.4} |",
                            m.peak_error_after_disturbance_m.unwrap_or(f64::NAN),
                            m.recovery_time_s.unwrap_or(f64::NAN),
                            m.max_error_after_settling_m,
                            spiral.max_error_after_settling_m,
                        );
                    }
                }
            }
        }
    }
    println!("\n{fast} of {tried} weight sets recover within 1.5 s.");
}
