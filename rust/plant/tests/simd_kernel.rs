//! The lane kernel (`quadnmpc_plant::simd`) against the scalar `integrate::step_substeps`, and its
//! lane independence.

use nalgebra::Vector3;
use proptest::prelude::*;
use quadnmpc_plant::simd::{Block, LANES};
use quadnmpc_plant::{step_substeps, Input, Integrator, Plant, QuadParams, State, Wrench, NU, NX};
use wide::f64x4;

/// Largest relative deviation allowed over one 0.1 s step, per entry, relative to
/// `max(|scalar entry|, 1)` (entries near zero are compared absolutely).
const TOL: f64 = 1e-12;

/// Largest `|a − b| / max(|b|, 1)` over the entries.
fn deviation(a: &State, b: &State) -> f64 {
    a.iter()
        .zip(b.iter())
        .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
        .fold(0.0, f64::max)
}

fn xorshift(mut seed: u64) -> impl FnMut() -> f64 {
    move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// A random state: positions ±5 m, angles ±`angle` rad, velocities ±3 m/s, rates ±`rate` rad/s.
fn random_state_rates(rnd: &mut impl FnMut() -> f64, angle: f64, rate: f64) -> State {
    State::from_fn(|i, _| match i {
        0..=2 => 5.0 * rnd(),
        3..=5 => angle * rnd(),
        6..=8 => 3.0 * rnd(),
        _ => rate * rnd(),
    })
}

/// Over many random plants (attitudes up to ±π and up to ±50 rad, where `sin_cos` range
/// reduction matters; body rates up to ±2 and ±60 rad/s, the latter beyond the angle-addition
/// limit `SMALL_ANGLE` so that the full `sin_cos` fallback runs), forces and torques, `Plant::step` (lane kernel) stays within [`TOL`] of the
/// scalar kernel for RK4 and Euler. Prints the measured largest deviation.
#[test]
fn lane_kernel_matches_scalar_kernel() {
    let p = QuadParams::default();
    let mut rnd = xorshift(0x9e37_79b9_7f4a_7c15);
    for method in [Integrator::Rk4, Integrator::Euler] {
        let plant = Plant::default().with_integrator(method);
        for (angle, rate) in [
            (0.3, 2.0),
            (std::f64::consts::PI, 2.0),
            (50.0, 2.0),
            (3.0, 60.0),
        ] {
            let mut worst = 0.0f64;
            for _ in 0..2000 {
                let x = random_state_rates(&mut rnd, angle, rate);
                let u = Input::from_fn(|_, _| p.hover_input() + 3.0 * rnd());
                let w = Wrench {
                    force: Vector3::from_fn(|_, _| 2.0 * rnd()),
                    torque: Vector3::from_fn(|_, _| 0.5 * rnd()),
                };
                let lane = plant.step(&x, &u, 0.1, &w);
                let scalar = step_substeps(method, &p, &x, &u, &w, 0.1, plant.substeps());
                let d = deviation(&lane, &scalar);
                assert!(
                    d <= TOL,
                    "{method:?} |angle| ≤ {angle}, rates ≤ {rate}: {d:e}"
                );
                worst = worst.max(d);
            }
            println!(
                "{method:?}, |angles| ≤ {angle} rad, |rates| ≤ {rate} rad/s: \
                 largest relative deviation {worst:.2e}"
            );
        }
    }
}

/// A lane's result does not depend on its position in the block or on its neighbours.
#[test]
fn lanes_are_independent() {
    let p = QuadParams::default();
    let mut rnd = xorshift(7);
    // Lane 1 fast enough (40 rad/s) for the full `sin_cos` fallback, the others not.
    let xs: Vec<State> = (0..LANES)
        .map(|j| random_state_rates(&mut rnd, 1.0, if j == 1 { 40.0 } else { 2.0 }))
        .collect();
    let us: Vec<Input> = (0..LANES)
        .map(|_| Input::from_fn(|_, _| p.hover_input() + rnd()))
        .collect();
    let pack = |order: &[usize]| {
        let mut b = Block {
            x: std::array::from_fn(|i| f64x4::new(std::array::from_fn(|j| xs[order[j]][i]))),
            u: std::array::from_fn(|i| f64x4::new(std::array::from_fn(|j| us[order[j]][i]))),
            ..Block::default()
        };
        b.step(Integrator::Rk4, &p, 0.1, 8);
        b
    };
    let a = pack(&[0, 1, 2, 3]);
    let b = pack(&[3, 2, 1, 0]);
    for i in 0..NX {
        let (ra, rb) = (a.x[i].to_array(), b.x[i].to_array());
        for j in 0..LANES {
            assert_eq!(
                ra[j].to_bits(),
                rb[LANES - 1 - j].to_bits(),
                "entry {i} lane {j}"
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any batch size (padded last group) and any substep count: the batch equals single steps bit
    /// for bit and the scalar kernel to [`TOL`].
    #[test]
    fn batch_equals_single_and_scalar(n in 0usize..11, substeps in 1usize..20, seed in any::<u64>()) {
        let p = QuadParams::default();
        let plant = Plant::new(p, substeps).unwrap();
        let mut rnd = xorshift(seed | 1);
        let mut states: Vec<f64> = (0..n)
            // Some plants fast enough (40 rad/s) for the full `sin_cos` fallback.
            .flat_map(|i| random_state_rates(&mut rnd, 2.0, if (seed >> i) & 1 == 1 { 40.0 } else { 2.0 }).data.0[0]).collect();
        let inputs: Vec<f64> = (0..n * NU).map(|_| p.hover_input() + 2.0 * rnd()).collect();
        let forces: Vec<f64> = (0..n * 3).map(|_| rnd()).collect();
        let before = states.clone();
        plant.step_batch(&mut states, &inputs, Some(&forces), 0.05).unwrap();
        for i in 0..n {
            let x = State::from_column_slice(&before[i * NX..(i + 1) * NX]);
            let u = Input::from_column_slice(&inputs[i * NU..(i + 1) * NU]);
            let w = Wrench::from_force(Vector3::from_column_slice(&forces[i * 3..i * 3 + 3]));
            let single = plant.step(&x, &u, 0.05, &w);
            prop_assert_eq!(&states[i * NX..(i + 1) * NX], single.as_slice());
            let scalar = step_substeps(Integrator::Rk4, &p, &x, &u, &w, 0.05, substeps);
            prop_assert!(deviation(&single, &scalar) <= TOL);
        }
    }
}

/// `simd::step_rows_each`: each row of a group (1 to `LANES` plants, each with its own
/// parameters, input and force, large angles and rates included) ends bit for bit as
/// `simd::step_one` with its parameters leaves it, and within `TOL` of the scalar kernel.
#[test]
fn per_lane_parameters_give_each_plant_its_own_step() {
    use quadnmpc_plant::simd::{step_one, step_rows_each};
    let mut rnd = xorshift(0x9e37_79b9_7f4a_7c15);
    for trial in 0..200 {
        let m = 1 + trial % LANES;
        let method = if trial % 3 == 0 {
            Integrator::Euler
        } else {
            Integrator::Rk4
        };
        let params: Vec<QuadParams> = (0..m)
            .map(|_| QuadParams {
                mass: 0.468 * (1.0 + 0.3 * rnd()),
                ixx: 4.856e-3 * (1.0 + 0.3 * rnd()),
                iyy: 4.856e-3 * (1.0 + 0.3 * rnd()),
                izz: 8.801e-3 * (1.0 + 0.3 * rnd()),
                thrust_coeff: 2.98e-6 * (1.0 + 0.1 * rnd()),
                drag_coeff: 1.14e-7 * (1.0 + 0.1 * rnd()),
                ..QuadParams::default()
            })
            .collect();
        let xs: Vec<State> = (0..m)
            .map(|_| random_state_rates(&mut rnd, 3.0, 20.0))
            .collect();
        let us: Vec<Input> = (0..m)
            .map(|_| Input::from_fn(|_, _| 300.0 + 100.0 * rnd()))
            .collect();
        let fs: Vec<[f64; 3]> = (0..m)
            .map(|_| [rnd(), rnd(), rnd()].map(|v| 3.0 * v))
            .collect();
        let mut rows: Vec<f64> = xs.iter().flat_map(|x| x.iter().copied()).collect();
        let inputs: Vec<f64> = us.iter().flat_map(|u| u.iter().copied()).collect();
        let forces: Vec<f64> = fs.iter().flatten().copied().collect();
        let refs: Vec<&QuadParams> = params.iter().collect();
        step_rows_each(method, &refs, &mut rows, &inputs, &forces, 0.1, 4);
        for j in 0..m {
            let w = Wrench::from_force(Vector3::from(fs[j]));
            let one = step_one(method, &params[j], &xs[j], &us[j], &w, 0.1, 4);
            assert_eq!(
                &rows[j * NX..(j + 1) * NX],
                one.as_slice(),
                "trial {trial} lane {j}"
            );
            let scalar = step_substeps(method, &params[j], &xs[j], &us[j], &w, 0.1, 4);
            assert!(deviation(&one, &scalar) <= TOL, "trial {trial} lane {j}");
        }
    }
}
