//! Per-step solve time of the presets in closed loop (the numbers of ABLATION.md's speed section).
//!
//! `cargo run --release -p quadnmpc-nmpc --example speed [repeats]`
//!
//! Rows: paper / tuned × full SQP / RTI × spiral / figure-8, plus each preset without each of
//! this crate's speed options — the shortcut off ("no shortcut": every QP through
//! Clarabel, the algorithm before the shortcut), Clarabel on the condensed instead of the sparse
//! QP ("condensed QP"; with the shortcut on it only matters when the shortcut fails), Gauss–Newton instead of the exact Hessian, no input
//! trust region, and RTI without the converged cold start. Each is a 30 s closed loop from
//! X(0) = 0 on `Plant::default()`. Every run is repeated `repeats` times (default 3), the
//! configurations interleaved so that all see the same machine load; per-step times are pooled
//! over the repeats. Prints a Markdown table with p50/p99 per-step wall time, SQP iterations and
//! Clarabel iterations per step, and the max error after settling (to show the solution did not
//! change). Never asserts.

use quadnmpc_nmpc::{HessianApprox, Nmpc, NmpcSettings};
use quadnmpc_plant::sim::{simulate, SimConfig};
use quadnmpc_plant::{Disturbance, Plant, QuadParams, Reference};

fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[((s.len() as f64 - 1.0) * q).round() as usize]
}

fn main() {
    let repeats: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(3);
    type Edit = fn(&mut NmpcSettings);
    let condensed: Edit = |s| s.qp.condensing = true;
    let no_shortcut: Edit = |s| s.qp.unconstrained_shortcut = false;
    let gauss_newton: Edit = |s| s.hessian = HessianApprox::GaussNewton;
    let no_trust: Edit = |s| s.qp_input_step_max = None;
    let rti_cold: Edit = |s| s.rti_converge_cold_start = false;
    // Per preset and mode: the defaults, then one row per option turned the other way.
    let mut configs: Vec<(&str, String, NmpcSettings)> = Vec::new();
    for (preset, base) in [
        ("paper", NmpcSettings::paper()),
        ("tuned", NmpcSettings::tuned()),
    ] {
        let full: Vec<(&str, Edit)> = match preset {
            "paper" => vec![
                ("condensed QP", condensed),
                ("no shortcut", no_shortcut),
                ("Gauss–Newton", gauss_newton),
                ("no trust region", no_trust),
            ],
            _ => vec![("condensed QP", condensed), ("no shortcut", no_shortcut)],
        };
        let rti = vec![
            ("condensed QP", condensed),
            ("no shortcut", no_shortcut),
            ("cold start not converged", rti_cold),
        ];
        for (mode, settings, edits) in [("full", base.clone(), full), ("RTI", base.rti(), rti)] {
            configs.push((preset, mode.to_string(), settings.clone()));
            for (what, edit) in edits {
                let mut s = settings.clone();
                edit(&mut s);
                configs.push((preset, format!("{mode}, {what}"), s));
            }
        }
    }
    let scenarios = [
        ("spiral", Reference::Spiral),
        ("figure8", Reference::Figure8),
    ];
    let plant = Plant::default();
    let params = QuadParams::default();
    let cfg = SimConfig {
        disturbance: Disturbance::none(),
        ..SimConfig::default()
    };
    let n = configs.len() * scenarios.len();
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); n];
    let mut stats = vec![(0.0, 0.0, 0.0, 0.0); n];
    for _ in 0..repeats {
        for (ci, (_, _, s)) in configs.iter().enumerate() {
            for (si, (_, r)) in scenarios.iter().enumerate() {
                let i = ci * scenarios.len() + si;
                let mut c = Nmpc::new(s.clone(), params).expect("valid settings");
                let res = simulate(&plant, &mut c, r, &cfg).expect("simulation");
                let steps = res.info.len() as f64;
                let it: u32 = res.info.iter().map(|i| i.iterations).sum();
                let qp: u32 = res.info.iter().map(|i| i.qp_iterations).sum();
                let m = res.metrics();
                times[i].extend_from_slice(&res.control_time_s);
                stats[i] = (
                    it as f64 / steps,
                    qp as f64 / steps,
                    m.max_error_after_settling_m,
                    m.rms_error_m,
                );
            }
        }
    }
    println!("| preset | mode | scenario | p50 [ms] | p99 [ms] | SQP it/step | IPM it/step | max err after settling [m] | rms err [m] |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for (ci, (p, mode, _)) in configs.iter().enumerate() {
        for (si, (sn, _)) in scenarios.iter().enumerate() {
            let i = ci * scenarios.len() + si;
            let (it, qp, e, rms) = stats[i];
            println!(
                "| {p} | {mode} | {sn} | {:.3} | {:.3} | {it:.2} | {qp:.1} | {e:.5} | {rms:.5} |",
                percentile(&times[i], 0.5) * 1e3,
                percentile(&times[i], 0.99) * 1e3,
            );
        }
    }
}
