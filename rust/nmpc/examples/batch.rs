//! Cold-start batch label throughput of `solve_batch` (the Rust side of `bench_nmpc.py`'s batch
//! row, without Python).
//!
//! `cargo run --release -p quadnmpc-nmpc --example batch [n]`
//!
//! `n` (default 1024) states near the figure-8 (positions and velocities perturbed uniformly by
//! ±0.2), at random times in [0, 25) s, each solved from a cold start on all cores; prints the best
//! of three runs in labels/s, the SQP iterations per label and the converged count, for each
//! preset with and without [`NmpcSettings::jacobian_reuse`]. Never asserts.

use std::time::Instant;

use quadnmpc_nmpc::{solve_batch, BatchReference, NmpcSettings, SolveStatus};
use quadnmpc_plant::{AttitudeRef, QuadParams, Reference, NU, NX};

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1024);
    let params = QuadParams::default();
    let mut seed = 1u64;
    let mut uniform = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut states = vec![0.0; n * NX];
    let mut t = vec![0.0; n];
    for i in 0..n {
        t[i] = 25.0 * uniform();
        let x = Reference::Figure8.state(t[i], AttitudeRef::Zero, &params);
        states[i * NX..(i + 1) * NX].copy_from_slice(x.as_slice());
        for j in [0, 1, 2, 6, 7, 8] {
            states[i * NX + j] += 0.4 * uniform() - 0.2;
        }
    }
    let mut u = vec![0.0; n * NU];
    let configs = [
        ("paper", NmpcSettings::paper()),
        ("tuned", NmpcSettings::tuned()),
        (
            "paper, jacobian_reuse 0",
            NmpcSettings {
                jacobian_reuse: 0,
                ..NmpcSettings::paper()
            },
        ),
        (
            "tuned, jacobian_reuse 0",
            NmpcSettings {
                jacobian_reuse: 0,
                ..NmpcSettings::tuned()
            },
        ),
    ];
    // Best of three, the repeats interleaved across the settings.
    let mut best = [f64::INFINITY; 4];
    let mut counts = [(0.0, 0); 4];
    for _ in 0..3 {
        for (i, (_, s)) in configs.iter().enumerate() {
            let start = Instant::now();
            let reference = BatchReference::Trajectory(&Reference::Figure8);
            let items =
                solve_batch(s, &params, &states, &t, reference, &mut u).expect("valid batch");
            best[i] = best[i].min(start.elapsed().as_secs_f64());
            let iterations: u32 = items.iter().map(|i| i.sqp_iterations).sum();
            let converged = items
                .iter()
                .filter(|i| i.status == SolveStatus::Converged)
                .count();
            counts[i] = (f64::from(iterations) / n as f64, converged);
        }
    }
    println!("| settings | labels/s | SQP iterations per label | converged |\n|---|---|---|---|");
    for (i, (name, _)) in configs.iter().enumerate() {
        let (iterations, converged) = counts[i];
        println!(
            "| {name} | {:.0} | {iterations:.2} | {converged} of {n} |",
            n as f64 / best[i]
        );
    }
}
