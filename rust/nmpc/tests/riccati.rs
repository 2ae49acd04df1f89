//! The Riccati shortcut ([`ShortcutSolver::Riccati`]) in closed loop: the same inputs as the
//! condensed shortcut, to 1e-6, on the paper preset at several horizons and on the tuned preset
//! through the seed's 5 N step (soft constraints, the estimator's model, transient weights); and
//! beyond the condensed path's horizon limit, the inputs of Clarabel on the sparse QP to its
//! tolerance.

use quadnmpc_nmpc::{Nmpc, NmpcSettings, ShortcutSolver};
use quadnmpc_plant::sim::{simulate, SimConfig, SimResult};
use quadnmpc_plant::{Disturbance, Plant, QuadParams, Reference};

fn closed_loop(
    s: &NmpcSettings,
    solver: Option<ShortcutSolver>,
    d: &Disturbance,
    t: f64,
) -> SimResult {
    let mut s = s.clone();
    match solver {
        Some(solver) => s.qp.shortcut_solver = solver,
        None => s.qp.unconstrained_shortcut = false,
    }
    let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
    let cfg = SimConfig {
        disturbance: d.clone(),
        duration: t,
        ..SimConfig::default()
    };
    simulate(&Plant::default(), &mut c, &Reference::Figure8, &cfg).unwrap()
}

/// Largest input difference [rad²/s²] over the run.
fn compare(a: &SimResult, b: &SimResult) -> f64 {
    assert_eq!(a.inputs.len(), b.inputs.len());
    a.inputs
        .iter()
        .zip(&b.inputs)
        .map(|(u, v)| (u - v).abs().max())
        .fold(0.0, f64::max)
}

fn shortcut_share(r: &SimResult) -> f64 {
    let answered = r.info.iter().filter(|i| i.qp_iterations == 0).count();
    answered as f64 / r.info.len() as f64
}

#[test]
fn riccati_gives_the_condensed_inputs_on_the_paper_preset() {
    for n in [18, 50, 100] {
        let s = NmpcSettings {
            horizon: n,
            ..NmpcSettings::paper()
        };
        let d = Disturbance::none();
        let ric = closed_loop(&s, Some(ShortcutSolver::Riccati), &d, 10.0);
        let con = closed_loop(&s, Some(ShortcutSolver::Condensed), &d, 10.0);
        let gap = compare(&ric, &con);
        eprintln!("N = {n}: max input gap {gap:e}");
        assert!(gap <= 1e-6, "N = {n}: {gap:e}");
        assert!(shortcut_share(&ric) > 0.9, "N = {n}");
    }
}

#[test]
fn riccati_gives_the_condensed_inputs_through_the_step_on_the_tuned_preset() {
    let s = NmpcSettings::tuned();
    let d = Disturbance::seed_step();
    let ric = closed_loop(&s, Some(ShortcutSolver::Riccati), &d, 20.0);
    let con = closed_loop(&s, Some(ShortcutSolver::Condensed), &d, 20.0);
    let gap = compare(&ric, &con);
    eprintln!("tuned: max input gap {gap:e}");
    assert!(gap <= 1e-6, "{gap:e}");
    assert!(shortcut_share(&ric) > 0.5);
}

#[test]
fn riccati_beyond_the_condensed_limit_gives_the_sparse_qp_inputs() {
    let s = NmpcSettings {
        horizon: 150,
        ..NmpcSettings::paper()
    };
    let d = Disturbance::none();
    let ric = closed_loop(&s, Some(ShortcutSolver::Auto), &d, 5.0);
    let ipm = closed_loop(&s, None, &d, 5.0);
    assert!(shortcut_share(&ric) > 0.9);
    assert_eq!(shortcut_share(&ipm), 0.0);
    let gap = compare(&ric, &ipm);
    eprintln!("N = 150: max input gap to Clarabel {gap:e}");
    // Clarabel's own tolerance (1e-6 on the gap and the residuals) on a ~20 rad²/s² input.
    assert!(gap <= 1e-3, "{gap:e}");
}
