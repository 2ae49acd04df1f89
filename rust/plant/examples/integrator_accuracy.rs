//! Integrator accuracy study behind `plant::DEFAULT_SUBSTEPS` (see
//! `benchmarks/integrator_accuracy.md`).
//!
//! 1. Fly the default PID on the seed's 30 s figure-8 (dt = 0.1 s) and record its inputs; also
//!    print the PID's metrics on the seed's three scenarios.
//! 2. Replay the inputs open-loop from X(0) = 0 with RK4 at 1, 2, 4, 8, 16 substeps per period and
//!    with Euler, and compare the positions at the 301 sample times with an RK4 reference at
//!    1000 substeps (h = 1e-4 s): max and final position error.
//! 3. Time one `Plant::step` (one control period) for each setting.
//!
//! Run: `cargo run --release -p quadnmpc-plant --example integrator_accuracy`

use std::time::Instant;

use quadnmpc_plant::{
    simulate, step_substeps, Disturbance, Input, Integrator, Pid, Plant, QuadParams, Reference,
    SimConfig, State, Wrench,
};

/// Open-loop replay of `inputs` from zero with `substeps` steps of `method` per period.
fn replay(
    method: Integrator,
    p: &QuadParams,
    inputs: &[Input],
    dt: f64,
    substeps: usize,
) -> Vec<State> {
    let mut x = State::zeros();
    let mut out = Vec::with_capacity(inputs.len() + 1);
    out.push(x);
    for u in inputs {
        x = step_substeps(method, p, &x, u, &Wrench::ZERO, dt, substeps);
        out.push(x);
    }
    out
}

/// Mean wall time [ns] of one control period (`dt`) with the given settings.
fn time_step(method: Integrator, substeps: usize, inputs: &[Input], dt: f64) -> f64 {
    let plant = Plant::new(QuadParams::default(), substeps)
        .expect("valid settings")
        .with_integrator(method);
    let reps = (2_000_000 / substeps).max(2000);
    let mut x = State::zeros();
    let start = Instant::now();
    for i in 0..reps {
        // Re-start from the trajectory's states so the values stay realistic.
        let u = &inputs[i % inputs.len()];
        x = plant.step(&x, u, dt, &Wrench::ZERO);
        if i % inputs.len() == inputs.len() - 1 {
            x = State::zeros();
        }
    }
    std::hint::black_box(x);
    start.elapsed().as_secs_f64() * 1e9 / reps as f64
}

fn main() -> quadnmpc_plant::Result<()> {
    let params = QuadParams::default();
    let config = SimConfig::default();
    let dt = config.dt;

    println!(
        "## PID on the seed's scenarios (30 s, dt = 0.1 s, X(0) = 0, plant RK4 x{} substeps)\n",
        Plant::default().substeps()
    );
    println!("| scenario | max err after settling [m] | settled | settling [s] | RMS [m] | peak after step [m] | recovery [s] | effort mean ‖U‖ | u range |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let scenarios = [
        ("spiral", Reference::Spiral, Disturbance::none()),
        ("figure-8", Reference::Figure8, Disturbance::none()),
        (
            "figure-8 + 5 N step",
            Reference::Figure8,
            Disturbance::seed_step(),
        ),
    ];
    let fmt = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.3}"));
    let mut inputs = Vec::new();
    for (i, (name, reference, disturbance)) in scenarios.into_iter().enumerate() {
        let cfg = SimConfig {
            disturbance,
            ..config.clone()
        };
        let mut pid = Pid::default();
        let r = simulate(&Plant::default(), &mut pid, &reference, &cfg)?;
        let m = r.metrics();
        println!(
            "| {name} | {:.4} | {} | {} | {:.4} | {} | {} | {:.2} | [{:.2}, {:.2}] |",
            m.max_error_after_settling_m,
            m.settled,
            fmt(m.settling_time_s),
            m.rms_error_m,
            fmt(m.peak_error_after_disturbance_m),
            fmt(m.recovery_time_s),
            m.effort_mean_norm,
            m.u_min,
            m.u_max
        );
        if i == 1 {
            inputs = r.inputs;
        }
    }

    let reference = replay(Integrator::Rk4, &params, &inputs, dt, 1000);
    println!("\n## Open-loop replay of the PID's figure-8 inputs ({} periods of {dt} s) vs RK4 x1000 (h = 1e-4 s)\n", inputs.len());
    println!("| method | substeps | h [s] | max position error [m] | final position error [m] | time per period [ns] |");
    println!("|---|---|---|---|---|---|");
    let mut cases: Vec<(Integrator, usize)> = [1, 2, 4, 8, 16]
        .iter()
        .map(|&n| (Integrator::Rk4, n))
        .collect();
    cases.extend([
        (Integrator::Euler, 1),
        (Integrator::Euler, 16),
        (Integrator::Euler, 1000),
    ]);
    for (method, n) in cases {
        let xs = replay(method, &params, &inputs, dt, n);
        let errors: Vec<f64> = xs
            .iter()
            .zip(&reference)
            .map(|(a, b)| (a.fixed_rows::<3>(0) - b.fixed_rows::<3>(0)).norm())
            .collect();
        let max = errors.iter().copied().fold(0.0, f64::max);
        let last = *errors.last().unwrap_or(&f64::NAN);
        let ns = time_step(method, n, &inputs, dt);
        println!(
            "| {} | {n} | {:.5} | {max:.2e} | {last:.2e} | {ns:.0} |",
            method.name(),
            dt / n as f64
        );
    }
    Ok(())
}
