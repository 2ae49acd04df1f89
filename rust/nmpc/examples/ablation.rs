//! Ablation of the NMPC presets on the seed's three scenarios.
//!
//! `cargo run --release -p quadnmpc-nmpc --example ablation`
//!
//! Rows: the paper preset (exact Hessian) and its Gauss–Newton variant, the tuned preset, the tuned preset minus each of its options (a)–(e) and (g),
//! the tuned preset plus the soft constraints (f), both presets in RTI mode, Clarabel option
//! variants, and an "oracle" that is told the true disturbance at the sample it starts (a lower
//! bound for any causal disturbance estimate). Each run: 30 s, T = 0.1 s, X(0) = 0,
//! `Plant::default()` (RK4, 8 substeps), true parameters. Metrics are those of
//! `quadnmpc_plant::metrics`; solve times are wall-clock `control` times on this machine
//! (p50/p99 over the 300 steps). Prints a Markdown table; never asserts.

mod common;

use common::without_deadline;
use quadnmpc_nmpc::{HessianApprox, InputCostRef, Nmpc, NmpcSettings};
use quadnmpc_plant::sim::{simulate, ControlInfo, Controller, SimConfig};
use quadnmpc_plant::{
    AttitudeRef, Disturbance, Input, Integrator, Plant, QuadParams, Reference, State,
};

/// Tuned NMPC that is handed the true external wrench before every step (no estimator).
struct Oracle {
    inner: Nmpc,
    disturbance: Disturbance,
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
        self.inner
            .set_disturbance_estimate(self.disturbance.wrench_at(t + 1e-9));
        self.inner.control(t, state, reference)
    }
    fn last_info(&self) -> ControlInfo {
        self.inner.last_info()
    }
}

fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[((s.len() as f64 - 1.0) * q).round() as usize]
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("—".to_string(), |x| format!("{x:.digits$}"))
}

fn main() {
    let tuned = NmpcSettings::tuned();
    let mut paper_gn = NmpcSettings::paper();
    paper_gn.hessian = HessianApprox::GaussNewton;
    let mut rows: Vec<(String, NmpcSettings)> = vec![
        ("paper".into(), NmpcSettings::paper()),
        ("paper, Gauss–Newton Hessian".into(), paper_gn),
        ("tuned".into(), tuned.clone()),
    ];
    let mut s = tuned.clone();
    s.integrator = Integrator::Euler;
    s.substeps = 1;
    rows.push(("tuned − a (Euler model)".into(), s));
    let mut s = tuned.clone();
    s.input_cost_ref = InputCostRef::Zero;
    rows.push(("tuned − b (absolute-U cost)".into(), s));
    let mut s = tuned.clone();
    s.input_cost_ref = InputCostRef::Hover;
    rows.push(("tuned, b = hover instead of feed-forward".into(), s));
    let mut s = tuned.clone();
    s.attitude_ref = AttitudeRef::Zero;
    rows.push(("tuned − c (zero attitude ref)".into(), s));
    let mut s = tuned.clone();
    s.q_diag[6..].iter_mut().for_each(|w| *w = 0.0);
    rows.push(("tuned − d (no velocity/rate weights)".into(), s));
    let mut s = tuned.clone();
    s.estimator.enabled = false;
    rows.push(("tuned − e (no offset-free)".into(), s));
    let mut s = tuned.clone();
    s.transient = None;
    rows.push(("tuned − g (no transient weights)".into(), s));
    let mut s = tuned.clone();
    s.transient = s.transient.map(without_deadline);
    rows.push(("tuned, g without its deadline (hold 2 s)".into(), s));
    let mut s = tuned.clone();
    s.soft.tilt_max = Some(0.6);
    s.soft.altitude_min = Some(-1.0);
    s.soft.input_rate_max = Some(500.0);
    rows.push(("tuned + f (soft tilt/floor/rate)".into(), s));
    rows.push(("tuned RTI".into(), tuned.clone().rti()));
    rows.push(("paper RTI".into(), NmpcSettings::paper().rti()));
    let mut s = tuned.clone();
    s.qp.reuse_solver = false;
    rows.push(("tuned, new Clarabel solver per QP".into(), s));
    let mut s = tuned.clone();
    s.qp.equilibrate = false;
    rows.push(("tuned, no equilibration".into(), s));
    let mut s = tuned.clone();
    s.qp.iterative_refinement = true;
    rows.push(("tuned, iterative refinement".into(), s));
    let mut s = tuned.clone();
    s.qp.tol_gap_abs = 1e-8;
    s.qp.tol_gap_rel = 1e-8;
    s.qp.tol_feas = 1e-8;
    s.tol_kkt = 1e-7;
    rows.push(("tuned, QP tol 1e-8 (KKT 1e-7)".into(), s));

    let scenarios = [
        ("spiral", Reference::Spiral, Disturbance::none()),
        ("figure8", Reference::Figure8, Disturbance::none()),
        ("figure8+step", Reference::Figure8, Disturbance::seed_step()),
    ];
    let plant = Plant::default();
    let params = QuadParams::default();

    println!(
        "| configuration | scenario | max err after settling [m] | settling [s] | peak after 15 s [m] | recovery [s] | SQP it/step | fallbacks | u range | solve p50 [ms] | solve p99 [ms] |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let run = |label: &str, ctrl: &mut dyn Controller, scen: &(&str, Reference, Disturbance)| {
        let cfg = SimConfig {
            disturbance: scen.2.clone(),
            ..SimConfig::default()
        };
        let res = simulate(&plant, ctrl, &scen.1, &cfg).expect("simulation");
        let m = res.metrics();
        let it: u32 = res.info.iter().map(|i| i.iterations).sum();
        let fb = res.info.iter().filter(|i| i.fallback).count();
        println!(
            "| {label} | {} | {:.4}{} | {} | {} | {} | {:.2} | {fb} | [{:.1}, {:.1}] | {:.3} | {:.3} |",
            scen.0,
            m.max_error_after_settling_m,
            if m.settled { "" } else { " (not settled)" },
            fmt_opt(m.settling_time_s, 1),
            fmt_opt(m.peak_error_after_disturbance_m, 3),
            fmt_opt(m.recovery_time_s, 1),
            it as f64 / res.info.len() as f64,
            m.u_min,
            m.u_max,
            percentile(&res.control_time_s, 0.5) * 1e3,
            percentile(&res.control_time_s, 0.99) * 1e3,
        );
    };
    for (label, settings) in &rows {
        for scen in &scenarios {
            let mut c = Nmpc::new(settings.clone(), params).expect("valid settings");
            run(label, &mut c, scen);
        }
    }
    let mut oracle_settings = tuned.clone();
    oracle_settings.estimator.enabled = false;
    let scen = &scenarios[2];
    let mut oracle = Oracle {
        inner: Nmpc::new(oracle_settings, params).expect("valid settings"),
        disturbance: scen.2.clone(),
    };
    run("oracle: tuned told the true wrench", &mut oracle, scen);
}
