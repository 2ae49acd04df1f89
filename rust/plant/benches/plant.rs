//! Plant throughput: single `Plant::step`, `step_batch` at 1…16384 plants, the lane kernel
//! against the scalar per-plant loop it replaced, and a serial vs parallel sweep behind
//! `plant::DEFAULT_PARALLEL_THRESHOLD`.
//!
//! `cargo bench -p quadnmpc-plant --bench plant -- --noplot` runs the criterion groups (short
//! measurement times), then prints a plant-steps/s table from its own timing loop and writes it to
//! `benchmarks/results/plant_rust.json`. Nothing here asserts on time.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, Throughput};
use quadnmpc_plant::plant::DEFAULT_PARALLEL_THRESHOLD;
use quadnmpc_plant::{step_substeps, Input, Plant, State, Wrench, NU, NX};

const DT: f64 = 0.1;
const BATCH_SIZES: [usize; 4] = [1, 64, 1024, 16384];
const SWEEP_SIZES: [usize; 9] = [16, 32, 64, 128, 256, 512, 1024, 4096, 16384];

/// `n` plants near hover with slightly different states and inputs.
fn buffers(n: usize) -> (Vec<f64>, Vec<f64>) {
    let hover = Plant::default().params().hover_input();
    let states = (0..n * NX)
        .map(|i| 0.01 * ((i % 17) as f64 - 8.0))
        .collect();
    let inputs = (0..n * NU)
        .map(|i| hover + 0.1 * ((i % 5) as f64 - 2.0))
        .collect();
    (states, inputs)
}

fn bench_single(c: &mut Criterion) {
    let plant = Plant::default();
    let x = State::from_element(0.01);
    let u = Input::repeat(plant.params().hover_input() + 0.1);
    let mut g = c.benchmark_group("plant_step");
    g.throughput(Throughput::Elements(1));
    g.bench_function("single", |b| {
        b.iter(|| plant.step(black_box(&x), black_box(&u), DT, &Wrench::ZERO))
    });
    g.finish();
}

fn bench_batch(c: &mut Criterion) {
    let plant = Plant::default();
    let mut g = c.benchmark_group("step_batch");
    for n in BATCH_SIZES {
        let (init, inputs) = buffers(n);
        let mut states = init.clone();
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| reset_and_step(&plant, &mut states, &init, &inputs))
        });
    }
    g.finish();
}

fn bench_threshold(c: &mut Criterion) {
    let serial = Plant::default().with_parallel_threshold(usize::MAX);
    let parallel = Plant::default().with_parallel_threshold(1);
    let mut g = c.benchmark_group("threshold");
    for n in SWEEP_SIZES {
        let (init, inputs) = buffers(n);
        let mut states = init.clone();
        g.throughput(Throughput::Elements(n as u64));
        for (name, plant) in [("serial", &serial), ("parallel", &parallel)] {
            g.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter(|| reset_and_step(plant, &mut states, &init, &inputs))
            });
        }
    }
    g.finish();
}

/// Restore the initial states (so that repeated steps never drift to non-finite values, which
/// `step_batch` would reject at no cost), then step once. The copy is 96 bytes per plant,
/// about 1 % of the RK4 work.
fn reset_and_step(plant: &Plant, states: &mut [f64], init: &[f64], inputs: &[f64]) {
    states.copy_from_slice(init);
    plant
        .step_batch(black_box(states), inputs, None, DT)
        .expect("finite batch");
}

/// A batch stepping function `(states [n, 12], inputs [n, 4])`.
type BatchFn<'a> = &'a dyn Fn(&mut [f64], &[f64]);

/// The scalar loop that `step_batch` ran before the lane kernel (serial): one
/// `integrate::step_substeps` per row, as a paired reference for the speed-up.
fn scalar_loop(plant: &Plant, states: &mut [f64], inputs: &[f64]) {
    for (x, u) in states.chunks_exact_mut(NX).zip(inputs.chunks_exact(NU)) {
        let s = State::from_column_slice(x);
        let u = Input::from_column_slice(u);
        let next = step_substeps(
            plant.integrator(),
            plant.params(),
            &s,
            &u,
            &Wrench::ZERO,
            DT,
            plant.substeps(),
        );
        x.copy_from_slice(next.as_slice());
    }
}

/// Plant-steps/s of one timing window of about `budget` on prepared buffers (each call first
/// restores the initial states, as [`reset_and_step`]).
fn window(f: BatchFn, states: &mut [f64], init: &[f64], inputs: &[f64], budget: Duration) -> f64 {
    let n = init.len() / NX;
    let start = Instant::now();
    let mut reps = 0usize;
    while reps < 3 || start.elapsed() < budget {
        states.copy_from_slice(init);
        f(black_box(&mut *states), inputs);
        reps += 1;
    }
    (n * reps) as f64 / start.elapsed().as_secs_f64()
}

/// Plant-steps/s of each function in `fns` on `n` plants: windows of about `budget` taken in
/// turn (so all see the same background load), `ROUNDS` rounds. Returns, per function, the best
/// window (least disturbed estimate) and the paired ratios to the first function.
fn compare_fns(fns: &[BatchFn], n: usize, budget: Duration) -> (Vec<f64>, Vec<Vec<f64>>) {
    let (init, inputs) = buffers(n);
    let mut states = init.clone();
    for f in fns {
        for _ in 0..3 {
            states.copy_from_slice(&init);
            f(&mut states, &inputs); // warm-up (rayon pool, caches)
        }
    }
    let mut best = vec![0.0f64; fns.len()];
    let mut ratios = vec![Vec::new(); fns.len()];
    for _ in 0..ROUNDS {
        let rates: Vec<f64> = fns
            .iter()
            .map(|f| window(*f, &mut states, &init, &inputs, budget))
            .collect();
        for (i, r) in rates.iter().enumerate() {
            best[i] = best[i].max(*r);
            ratios[i].push(r / rates[0]);
        }
    }
    (best, ratios)
}

/// [`compare_fns`] for `step_batch` of each plant.
fn compare(plants: &[&Plant], n: usize, budget: Duration) -> (Vec<f64>, Vec<Vec<f64>>) {
    let fns: Vec<_> = plants
        .iter()
        .map(|p| {
            move |s: &mut [f64], u: &[f64]| p.step_batch(s, u, None, DT).expect("finite batch")
        })
        .collect();
    let refs: Vec<BatchFn> = fns.iter().map(|f| f as BatchFn).collect();
    compare_fns(&refs, n, budget)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn steps_per_s(plant: &Plant, n: usize, budget: Duration) -> f64 {
    compare(&[plant], n, budget).0[0]
}

/// Timing windows per configuration in the summary.
const ROUNDS: usize = 5;

fn summary() {
    let budget = Duration::from_millis(60);
    let default = Plant::default();
    let serial = Plant::default().with_parallel_threshold(usize::MAX);
    let parallel = Plant::default().with_parallel_threshold(1);
    let threads = rayon::current_num_threads();

    // Single step.
    let x = State::from_element(0.01);
    let u = Input::repeat(default.params().hover_input() + 0.1);
    let mut single_ns = f64::INFINITY;
    for _ in 0..ROUNDS {
        let start = Instant::now();
        let mut reps = 0u64;
        let mut acc = State::zeros();
        while start.elapsed() < budget {
            acc += default.step(black_box(&x), black_box(&u), DT, &Wrench::ZERO);
            reps += 1;
        }
        black_box(acc);
        single_ns = single_ns.min(start.elapsed().as_secs_f64() * 1e9 / reps as f64);
    }

    println!(
        "\nplant: RK4 x{} substeps per dt = {DT} s, rayon threads = {threads}",
        default.substeps()
    );
    println!(
        "single Plant::step: {single_ns:.0} ns ({:.3e} steps/s)\n",
        1e9 / single_ns
    );
    println!("| n | step_batch (default threshold {DEFAULT_PARALLEL_THRESHOLD}) [steps/s] |");
    println!("|---|---|");
    let mut batch = Vec::new();
    for n in BATCH_SIZES {
        let s = steps_per_s(&default, n, budget);
        println!("| {n} | {s:.3e} |");
        batch.push(serde_json::json!({"n": n, "steps_per_s": s}));
    }
    println!("\n| n | scalar loop (before) [steps/s] | lane kernel, serial [steps/s] | best ratio | median paired ratio |");
    println!("|---|---|---|---|---|");
    let mut kernel = Vec::new();
    let lanes = |s: &mut [f64], u: &[f64]| serial.step_batch(s, u, None, DT).expect("finite");
    let scalar = |s: &mut [f64], u: &[f64]| scalar_loop(&serial, s, u);
    for n in BATCH_SIZES {
        let (best, mut ratios) = compare_fns(&[&scalar, &lanes], n, budget);
        let med = median(&mut ratios[1]);
        println!(
            "| {n} | {:.3e} | {:.3e} | {:.2} | {med:.2} |",
            best[0],
            best[1],
            best[1] / best[0]
        );
        kernel.push(serde_json::json!({
            "n": n, "scalar_loop_steps_per_s": best[0], "lane_kernel_steps_per_s": best[1],
            "speedup_best": best[1] / best[0], "speedup_median_paired": med
        }));
    }
    println!("\n| n | serial best [steps/s] | parallel best [steps/s] | best ratio | median paired ratio |");
    println!("|---|---|---|---|---|");
    let mut sweep = Vec::new();
    for n in SWEEP_SIZES {
        let (best, mut ratios) = compare(&[&serial, &parallel], n, budget);
        let (s, p) = (best[0], best[1]);
        let med = median(&mut ratios[1]);
        println!("| {n} | {s:.3e} | {p:.3e} | {:.2} | {med:.2} |", p / s);
        sweep.push(serde_json::json!({
            "n": n, "serial_steps_per_s": s, "parallel_steps_per_s": p,
            "speedup_best": p / s, "speedup_median_paired": med
        }));
    }
    let json = serde_json::json!({
        "benchmark": "plant_rust",
        "command": "cargo bench -p quadnmpc-plant --bench plant -- --noplot",
        "substeps": default.substeps(),
        "dt_s": DT,
        "rayon_threads": threads,
        "default_parallel_threshold": DEFAULT_PARALLEL_THRESHOLD,
        "timing": "5 rounds of 60 ms windows per configuration, serial and parallel in turn; best window and median paired ratio (shared machine)",
        "single_step_ns": single_ns,
        "step_batch": batch,
        "lane_kernel_vs_scalar_loop": kernel,
        "threshold_sweep": sweep,
    });
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../benchmarks/results/plant_rust.json"
    );
    let text = serde_json::to_string_pretty(&json).unwrap_or_default();
    match std::fs::write(path, text + "\n") {
        Ok(()) => println!("\nwrote {path}"),
        Err(e) => eprintln!("could not write {path}: {e}"),
    }
}

fn main() {
    let mut c = Criterion::default()
        .measurement_time(Duration::from_secs(1))
        .warm_up_time(Duration::from_millis(300))
        .sample_size(20)
        .configure_from_args();
    bench_single(&mut c);
    bench_batch(&mut c);
    bench_threshold(&mut c);
    c.final_summary();
    // Only in a real benchmark run (`cargo bench` passes `--bench`), not under `cargo test`.
    if std::env::args().any(|a| a == "--bench") {
        summary();
    }
}
