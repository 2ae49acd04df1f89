//! [`NmpcSettings::jacobian_reuse`]: cold solves that reuse the last condensed QP's Jacobians
//! (with the adjoint correction) converge to the labels of solves that relinearise every
//! iteration, and the option really changes the iterations it may change.

use nalgebra::Vector3;
use quadnmpc_nmpc::{solve_batch, BatchReference, NmpcSettings, SolveStatus};
use quadnmpc_plant::{AttitudeRef, QuadParams, Reference, NU, NX};

/// `n` states near the figure-8 (positions and velocities perturbed by up to ±0.3) at times in
/// [0, 25) s, from a fixed linear congruential sequence.
fn states_near_figure8(n: usize) -> (Vec<f64>, Vec<f64>) {
    let p = QuadParams::default();
    let mut seed = 11u64;
    let mut uniform = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut x, mut t) = (vec![0.0; n * NX], vec![0.0; n]);
    for i in 0..n {
        t[i] = 25.0 * uniform();
        let s = Reference::Figure8.state(t[i], AttitudeRef::Zero, &p);
        x[i * NX..(i + 1) * NX].copy_from_slice(s.as_slice());
        for j in [0, 1, 2, 6, 7, 8] {
            x[i * NX + j] += 0.6 * uniform() - 0.3;
        }
    }
    (x, t)
}

fn labels(s: &NmpcSettings, x: &[f64], t: &[f64], r: BatchReference<'_>) -> (Vec<f64>, Vec<bool>) {
    let mut u = vec![0.0; t.len() * NU];
    let items = solve_batch(s, &QuadParams::default(), x, t, r, &mut u).unwrap();
    let converged = items
        .iter()
        .map(|i| i.status == SolveStatus::Converged && !i.fallback)
        .collect();
    (u, converged)
}

/// Largest first-input gap relative to the larger rotor input of the label.
fn max_relative_gap(a: &[f64], b: &[f64]) -> f64 {
    a.chunks(NU)
        .zip(b.chunks(NU))
        .map(|(a, b)| {
            let d = a
                .iter()
                .zip(b)
                .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
            d / a.iter().fold(1e-9f64, |m, x| m.max(x.abs()))
        })
        .fold(0.0, f64::max)
}

/// Converged tightly (`tol_kkt = 1e-7`), the labels with and without reuse are the same point
/// (first inputs within 1e-5 relative; measured ≤ 1.5e-6), for both presets, on the figure-8, on
/// a hover reference, and with an upper bound of 8 that saturates rotors; reuse converges about
/// as many of the solves within the cap.
#[test]
fn reuse_converges_to_the_labels_of_fresh_linearisations() {
    let (x, t) = states_near_figure8(48);
    let hover = Reference::hover(Vector3::new(0.5, -0.5, 1.5), 0.0);
    let saturating = NmpcSettings {
        u_max: [8.0; NU],
        ..NmpcSettings::tuned()
    };
    for (name, base, r) in [
        ("tuned", NmpcSettings::tuned(), &Reference::Figure8),
        ("tuned", NmpcSettings::tuned(), &hover),
        ("paper", NmpcSettings::paper(), &Reference::Figure8),
        ("paper", NmpcSettings::paper(), &hover),
        ("tuned, u_max 8", saturating, &Reference::Figure8),
    ] {
        let tight = NmpcSettings {
            tol_kkt: 1e-7,
            max_sqp_iterations: 60,
            ..base
        };
        assert!(tight.jacobian_reuse > 0, "{name}: on by default");
        let fresh = NmpcSettings {
            jacobian_reuse: 0,
            ..tight.clone()
        };
        let (u_reuse, c_reuse) = labels(&tight, &x, &t, BatchReference::Trajectory(r));
        let (u_fresh, c_fresh) = labels(&fresh, &x, &t, BatchReference::Trajectory(r));
        // (Some solves of either kind end in `InsufficientDecrease` or at the cap: measured
        // 23 and 24 of 48 converged with the low bound, 41 and 42 on the hover reference.)
        let count = |c: &[bool]| c.iter().filter(|c| **c).count();
        let both: Vec<usize> = (0..t.len()).filter(|&i| c_reuse[i] && c_fresh[i]).collect();
        assert!(
            both.len() >= 16,
            "{name} {}: {} converged",
            r.name(),
            both.len()
        );
        assert!(
            count(&c_reuse) + 3 >= count(&c_fresh),
            "{name} {}",
            r.name()
        );
        let pick = |u: &[f64]| -> Vec<f64> {
            both.iter()
                .flat_map(|&i| u[i * NU..(i + 1) * NU].to_vec())
                .collect()
        };
        let gap = max_relative_gap(&pick(&u_fresh), &pick(&u_reuse));
        assert!(gap < 1e-5, "{name} {}: gap {gap:e}", r.name());
    }
}

/// The option is taken: two SQP iterations from a cold start differ with and without it (the
/// second QP is the reused one), and a `jacobian_reuse` of 0 is the solver without it.
#[test]
fn the_second_cold_iteration_reuses_the_first_jacobians() {
    let (x, t) = states_near_figure8(16);
    let r = BatchReference::Trajectory(&Reference::Figure8);
    let two = |reuse| NmpcSettings {
        max_sqp_iterations: 2,
        jacobian_reuse: reuse,
        ..NmpcSettings::tuned()
    };
    let (u0, _) = labels(&two(0), &x, &t, r);
    let (u1, _) = labels(&two(1), &x, &t, r);
    let (u10, _) = labels(&two(10), &x, &t, r);
    let differ = u0
        .chunks(NU)
        .zip(u1.chunks(NU))
        .filter(|(a, b)| a != b)
        .count();
    assert!(differ >= 12, "{differ} of 16 differ");
    // One reused iteration in a row is all two iterations can hold.
    assert_eq!(u1, u10);
}
