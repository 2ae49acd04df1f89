//! Cold-start batch label throughput of `solve_batch` (the Rust side of `bench_nmpc.py`'s batch
//! row, without Python).
//!
//! `cargo run --release -p quadnmpc-nmpc --example batch [n]`
//!
//! `n` (default 1024) states near the figure-8 (positions and velocities perturbed uniformly by
//! ±0.2), at random times in [0, 25) s, each solved from a cold start on all cores; prints the best
//! of three runs in labels/s for each preset. Never asserts.

use std::time::Instant;

use quadnmpc_nmpc::{solve_batch, BatchReference, NmpcSettings};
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
    println!("| preset | labels/s |\n|---|---|");
    for (name, s) in [
        ("paper", NmpcSettings::paper()),
        ("tuned", NmpcSettings::tuned()),
    ] {
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let start = Instant::now();
            let reference = BatchReference::Trajectory(&Reference::Figure8);
            solve_batch(&s, &params, &states, &t, reference, &mut u).expect("valid batch");
            best = best.min(start.elapsed().as_secs_f64());
        }
        println!("| {name} | {:.0} |", n as f64 / best);
    }
}
