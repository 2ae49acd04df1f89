//! Model mismatch sweep: the controllers keep the nominal parameters, the plant does not.
//!
//! `cargo run --release -p quadnmpc-nmpc --example mismatch`
//!
//! Plants: each parameter alone at 0.7, 0.8, 1.2, 1.3 × nominal (mass; I_x = I_y together; I_z;
//! thrust coefficient α; drag coefficient β also at 0.5 and 2), then 50 random combinations with
//! every parameter (mass, I_x, I_y, I_z, α, β independently) drawn uniformly in ±20 % (fixed
//! seed). Each plant flies the spiral, the figure-8 and the figure-8 with the seed's 5 N step at
//! 15 s: 30 s, T = 0.1 s, X(0) = 0, `Plant::new(params, 8)` (RK4, 8 substeps). Metrics are those
//! of `quadnmpc_plant::metrics` (settling band 0.05 m, recovery band 0.03 m). Controllers: the
//! tuned preset, the tuned preset as it was before the input-gain estimate (wrench observer
//! only), the paper preset and the PID, all with `QuadParams::default()`; on the random
//! combinations also the tuned preset with the (additive) torque estimate switched back on.
//! Prints Markdown tables; never asserts.

mod common;

use common::without_deadline;
use quadnmpc_nmpc::{Nmpc, NmpcSettings};
use quadnmpc_plant::sim::{simulate, Controller, SimConfig};
use quadnmpc_plant::{Disturbance, Pid, Plant, QuadParams, Reference};

/// A constructor of fresh controllers (one per run).
type Make<'a> = &'a dyn Fn() -> Box<dyn Controller>;

/// What one controller did on one plant.
struct Outcome {
    /// Max error after settling [m] on the spiral and the figure-8 (as the metrics define it),
    /// `None` where the run never settled.
    spiral: Option<f64>,
    figure8: Option<f64>,
    /// The same runs' max error over t ≥ 3 s [m] (after the transient, whatever the settling).
    spiral_post: f64,
    figure8_post: f64,
    /// Peak error after the step [m] and recovery time into 0.03 m [s] (`None`: not recovered).
    step_peak: f64,
    recovery: Option<f64>,
}

fn fly(
    plant: &Plant,
    ctrl: &mut dyn Controller,
    r: &Reference,
    d: Disturbance,
) -> (Option<f64>, f64, f64, Option<f64>) {
    let cfg = SimConfig {
        disturbance: d,
        ..SimConfig::default()
    };
    let res = simulate(plant, ctrl, r, &cfg).expect("simulation");
    let m = res.metrics();
    let post = res
        .t
        .iter()
        .zip(res.position_errors())
        .filter(|(t, _)| **t >= 3.0 - 1e-9)
        .map(|(_, e)| e)
        .fold(0.0, f64::max);
    let post = if res.diverged { f64::INFINITY } else { post };
    let settled = (m.settled && !res.diverged).then_some(m.max_error_after_settling_m);
    (
        settled,
        post,
        m.peak_error_after_disturbance_m.unwrap_or(f64::NAN),
        m.recovery_time_s,
    )
}

fn run(plant_params: &QuadParams, make: Make<'_>) -> Outcome {
    let plant = Plant::new(*plant_params, 8).expect("valid plant parameters");
    let (spiral, spiral_post, _, _) = fly(
        &plant,
        make().as_mut(),
        &Reference::Spiral,
        Disturbance::none(),
    );
    let (figure8, figure8_post, _, _) = fly(
        &plant,
        make().as_mut(),
        &Reference::Figure8,
        Disturbance::none(),
    );
    let (_, _, step_peak, recovery) = fly(
        &plant,
        make().as_mut(),
        &Reference::Figure8,
        Disturbance::seed_step(),
    );
    Outcome {
        spiral,
        figure8,
        spiral_post,
        figure8_post,
        step_peak,
        recovery,
    }
}

fn settled(v: Option<f64>, post: f64) -> String {
    match v {
        Some(e) => format!("{e:.4}"),
        None if post.is_finite() => format!("**{post:.3}** (not settled)"),
        None => "**diverged**".to_string(),
    }
}

fn recovery(v: Option<f64>) -> String {
    v.map_or("—".to_string(), |r| format!("{r:.1}"))
}

/// xorshift64*: a fixed, dependency-free stream of uniform numbers in [0, 1).
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn main() {
    let nominal = QuadParams::default();
    let tuned = NmpcSettings::tuned();
    let mut before = tuned.clone();
    before.estimator.estimate_input_gains = false;
    before.estimator.estimate_torque = true;
    // (the preset of that time had no transient weights either)
    before.transient = None;
    let nmpc = |s: NmpcSettings| {
        move || -> Box<dyn Controller> {
            Box::new(Nmpc::new(s.clone(), QuadParams::default()).expect("valid settings"))
        }
    };
    let mut no_deadline = tuned.clone();
    no_deadline.transient = no_deadline.transient.map(without_deadline);
    let make_no_deadline = nmpc(no_deadline);
    let make_tuned = nmpc(tuned);
    let make_before = nmpc(before);
    let mut with_torque = NmpcSettings::tuned();
    with_torque.estimator.estimate_torque = true;
    let make_with_torque = nmpc(with_torque);
    let make_paper = nmpc(NmpcSettings::paper());
    let make_pid = || -> Box<dyn Controller> { Box::new(Pid::default()) };

    let mut plants: Vec<(String, QuadParams)> = vec![("nominal".into(), nominal)];
    let fields: [(&str, &[&str], &[f64]); 5] = [
        ("mass", &["mass"], &[0.7, 0.8, 1.2, 1.3]),
        ("I_x = I_y", &["ixx", "iyy"], &[0.7, 0.8, 1.2, 1.3]),
        ("I_z", &["izz"], &[0.7, 0.8, 1.2, 1.3]),
        ("α (thrust)", &["thrust_coeff"], &[0.7, 0.8, 1.2, 1.3]),
        ("β (drag)", &["drag_coeff"], &[0.5, 0.7, 0.8, 1.2, 1.3, 2.0]),
    ];
    for (label, names, factors) in fields {
        for f in factors {
            let mut p = nominal;
            for n in names {
                p.set(n, nominal.get(n).expect("field") * f);
            }
            plants.push((format!("{label} × {f}"), p));
        }
    }

    println!("### One parameter at a time\n");
    println!(
        "| plant | tuned: spiral [m] | tuned: figure-8 [m] | tuned: max err t ≥ 3 s, spiral / figure-8 [m] | tuned: step peak [m] | tuned: recovery [s] | without the deadline: step peak [m] / recovery [s] | before the fix: spiral / figure-8 [m] | before the fix: recovery [s] | paper: figure-8 [m] | PID: figure-8 [m] |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (name, p) in &plants {
        let a = run(p, &make_tuned);
        let e = run(p, &make_no_deadline);
        let b = run(p, &make_before);
        let c = run(p, &make_paper);
        let d = run(p, &make_pid);
        println!(
            "| {name} | {} | {} | {:.4} / {:.4} | {:.3} | {} | {:.3} / {} | {} / {} | {} | {} | {} |",
            settled(a.spiral, a.spiral_post),
            settled(a.figure8, a.figure8_post),
            a.spiral_post,
            a.figure8_post,
            a.step_peak,
            recovery(a.recovery),
            e.step_peak,
            recovery(e.recovery),
            settled(b.spiral, b.spiral_post),
            settled(b.figure8, b.figure8_post),
            recovery(b.recovery),
            settled(c.figure8, c.figure8_post),
            settled(d.figure8, d.figure8_post),
        );
    }

    println!("\n### 50 random combinations within ±20 % (seed 11)\n");
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ 11);
    let combos: Vec<QuadParams> = (0..50)
        .map(|_| {
            let mut p = nominal;
            for n in ["mass", "ixx", "iyy", "izz", "thrust_coeff", "drag_coeff"] {
                let f = 0.8 + 0.4 * rng.uniform();
                p.set(n, nominal.get(n).expect("field") * f);
            }
            p
        })
        .collect();
    println!(
        "| controller | runs not settled (of 100) | worst spiral [m] | worst figure-8 [m] | worst max err t ≥ 3 s [m] | median figure-8 [m] | step: worst peak [m] | step: worst recovery [s] | not recovered (of 50) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let rows: [(&str, Make<'_>); 4] = [
        ("tuned", &make_tuned),
        (
            "tuned, transient weights without the deadline",
            &make_no_deadline,
        ),
        ("tuned + torque estimate", &make_with_torque),
        ("tuned before the fix", &make_before),
    ];
    for (label, make) in rows {
        let outs: Vec<Outcome> = combos.iter().map(|p| run(p, make)).collect();
        let unsettled = outs
            .iter()
            .map(|o| usize::from(o.spiral.is_none()) + usize::from(o.figure8.is_none()))
            .sum::<usize>();
        let worst = |f: &dyn Fn(&Outcome) -> Option<f64>| {
            outs.iter()
                .map(|o| f(o).unwrap_or(f64::INFINITY))
                .fold(0.0, f64::max)
        };
        let mut f8: Vec<f64> = outs
            .iter()
            .map(|o| o.figure8.unwrap_or(f64::INFINITY))
            .collect();
        f8.sort_by(|a, b| a.total_cmp(b));
        let not_rec = outs.iter().filter(|o| o.recovery.is_none()).count();
        let fmt = |v: f64| {
            if v.is_finite() {
                format!("{v:.4}")
            } else {
                "∞ (not settled)".to_string()
            }
        };
        println!(
            "| {label} | {unsettled} | {} | {} | {} | {:.4} | {:.3} | {} | {not_rec} |",
            fmt(worst(&|o| o.spiral)),
            fmt(worst(&|o| o.figure8)),
            fmt(worst(&|o| Some(o.spiral_post.max(o.figure8_post)))),
            f8[f8.len() / 2],
            worst(&|o| Some(o.step_peak)),
            recovery(Some(worst(&|o| o.recovery)).filter(|v| v.is_finite())),
        );
    }
}
