//! The Riccati shortcut with general rows ([`crate::riccati`]: obstacle rows held as equalities
//! by a Schur complement on the recursion, their slacks at zero or free) answers QPs in which
//! obstacle rows bind, with Clarabel's solution of the same QP: from no working set (the rows
//! join by the rounds) and from the working set of Clarabel's solution
//! ([`crate::riccati::RiccatiQp::seed`]).

use quadnmpc_plant::scene::{Obstacle, Scene};

use super::subproblem::{HessianValues, InputBounds, LinearTerm, QpRequest, Route};
use super::*;
use crate::qp::QpStatus;

fn request(route: Route) -> QpRequest {
    QpRequest {
        linear: LinearTerm::Cost,
        bounds: InputBounds::True,
        hessian: HessianValues::Unchanged,
        route,
        iteration: 1,
    }
}

/// A controller with `scene`, one Gauss–Newton QP step away from its cold start at `x0`,
/// linearised at the new iterate (obstacle rows included), Clarabel at tight tolerances.
fn after_one_step(mut s: NmpcSettings, scene: &Scene, x0: &State, r: &Reference) -> Nmpc {
    s.mode = SqpMode::Rti;
    s.hessian = HessianApprox::GaussNewton;
    s.rti_converge_cold_start = false;
    s.qp.tol_gap_abs = 1e-10;
    s.qp.tol_gap_rel = 1e-10;
    s.qp.tol_feas = 1e-10;
    s.qp.max_iter = 200;
    let mut c = Nmpc::with_scene(s, QuadParams::default(), scene.clone()).unwrap();
    let sol = c.solve(x0, 0.0, ReferenceWindow::Trajectory(r));
    assert_eq!(sol.status, SolveStatus::RtiStep);
    c.linearize();
    c
}

/// Largest difference of the plans' inputs and states, relative to 1 + the largest entry.
fn plan_gap(lay: &crate::qp::Layout, a: &[f64], b: &[f64]) -> f64 {
    let body = crate::qp::STAGE * lay.n;
    let scale = 1.0 + b[..body].iter().fold(0.0, |m: f64, v| m.max(v.abs()));
    a[..body]
        .iter()
        .zip(&b[..body])
        .fold(0.0, |m: f64, (x, y)| m.max((x - y).abs()))
        / scale
}

#[test]
fn obstacle_rows_held_by_the_recursion_give_clarabels_qp_solution() {
    let line = Reference::line([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 20.0).unwrap();
    // Two pillars across the line (one slightly off it, so that the way round is unique) and
    // a third behind them.
    let scene = Scene::new(
        vec![
            Obstacle::Cylinder {
                center: [1.2, 0.05],
                radius: 0.2,
                height: None,
            },
            Obstacle::Cylinder {
                center: [2.2, -0.6],
                radius: 0.25,
                height: None,
            },
            Obstacle::Cylinder {
                center: [2.4, 0.7],
                radius: 0.2,
                height: None,
            },
        ],
        None,
        0.1,
    )
    .unwrap();
    let (mut answered, mut with_rows, mut with_slacks, mut cases) = (0, 0, 0, 0);
    // (The paper preset's QP is flat to 1e-9 along some input directions, where Clarabel's
    // plan is the optimum's to its tolerance only: see the module `tests`. The tuned QPs are
    // the ones measured before `between_samples`, which moves the rows' right-hand sides only:
    // with it one of them is flat enough for Clarabel's plan to sit 5.9e-6 from the optimum
    // the recursion finds, at the same cost to 4e-11.)
    let mut tuned = NmpcSettings::tuned();
    tuned.soft.obstacles.between_samples = false;
    for (preset, s, plan_tol) in [
        ("tuned", tuned, 1e-6),
        ("paper", NmpcSettings::paper(), 1e-4),
    ] {
        for (px, py, vx) in [
            (0.0, 0.0, 1.0),
            (0.3, 0.1, 1.5),
            (0.5, -0.1, 1.0),
            (0.6, 0.0, 2.0),
            (1.4, -0.3, 1.0),
            // Too close and too fast to keep the margin: the slacks leave zero.
            (0.85, 0.05, 2.5),
        ] {
            let mut x0 = State::zeros();
            x0[0] = px;
            x0[1] = py;
            x0[2] = 1.0;
            x0[6] = vx;
            let what = format!("{preset} at ({px}, {py}), {vx} m/s");
            let mut c = after_one_step(s.clone(), &scene, &x0, &line);
            let lay = c.st.lay.clone();
            let obs = lay.row_obs..lay.row_obs + lay.obs_slots * lay.n;

            let out = c
                .solvers
                .solve(&c.qp, &c.ws.ja, &c.ws.jb, request(Route::ClarabelOnly));
            assert!(out.ok(), "{what}: {out:?}");
            let (x_ipm, y_ipm) = {
                let (x, y) = c.solvers.solution();
                (x.to_vec(), y.to_vec())
            };
            let cost = |c: &Nmpc, z: &[f64]| -> f64 {
                (0..lay.nz)
                    .map(|i| (0.5 * c.st.pdiag[i] * z[i] + c.qp.q[i]) * z[i])
                    .sum()
            };
            let cost_ipm = cost(&c, &x_ipm);
            let y_scale = 1.0
                + y_ipm[obs.clone()]
                    .iter()
                    .fold(0.0, |m: f64, v| m.max(v.abs()));
            let binding = y_ipm[obs.clone()]
                .iter()
                .filter(|&&v| v > 1e-3 * y_scale)
                .count();
            let body = crate::qp::STAGE * lay.n;
            let slacked = x_ipm[body..].iter().filter(|&&v| v > 1e-4).count();
            with_slacks += usize::from(slacked > 0 && binding > 0);
            cases += 1;
            with_rows += usize::from(binding > 0);

            // From Clarabel's working set (seeded by that solve), then from none.
            for seeded in [true, false] {
                if !seeded {
                    c.solvers.reset();
                }
                let out = c
                    .solvers
                    .solve(&c.qp, &c.ws.ja, &c.ws.jb, request(Route::ShortcutFirst));
                assert!(out.ok(), "{what}: {out:?}");
                if out.status != QpStatus::Shortcut {
                    continue;
                }
                answered += usize::from(binding > 0 && seeded);
                let (x, y) = c.solvers.solution();
                let (x, y) = (x.to_vec(), y.to_vec());
                let gap = plan_gap(&lay, &x, &x_ipm);
                // The exact optimum: Clarabel's cost to its tolerance, never above it.
                let dcost = (cost(&c, &x) - cost_ipm) / (1.0 + cost_ipm.abs());
                // Its multipliers are a KKT point's (they need not be Clarabel's: with rows
                // sharing a stage's slack they are not unique): stationarity
                // `P z + q + Aᵀy = 0`, `y ≥ 0` on the inequality rows, complementarity.
                let mut grad: Vec<f64> = (0..lay.nz)
                    .map(|i| c.st.pdiag[i] * x[i] + c.qp.q[i])
                    .collect();
                c.qp.a.add_at_y(&y, &mut grad);
                let ygap = grad.iter().fold(0.0, |m: f64, v| m.max(v.abs())) / y_scale;
                let mut ax = vec![0.0; lay.m()];
                c.qp.a.mul(&x, &mut ax);
                let infeasible = (0..lay.m())
                    .map(|r| match r < lay.meq {
                        true => (ax[r] - c.qp.b[r]).abs(),
                        false => ax[r] - c.qp.b[r],
                    })
                    .fold(0.0, f64::max);
                let slackness = (lay.meq..lay.m())
                    .map(|r| (y[r] * (c.qp.b[r] - ax[r])).abs())
                    .fold(0.0, f64::max)
                    / y_scale;
                eprintln!(
                    "{what}, seeded {seeded}: {binding} rows bind, {slacked} slacks > 0, plan gap {gap:.1e}, \
                     cost {dcost:.1e}, stationarity {ygap:.1e}, complementarity {slackness:.1e}"
                );
                assert!(gap < plan_tol, "{what}, seeded {seeded}: plan {gap:e}");
                assert!(
                    dcost.abs() < 1e-9 && dcost < 1e-12,
                    "{what}: cost {dcost:e}"
                );
                assert!(
                    ygap < 1e-9,
                    "{what}, seeded {seeded}: stationarity {ygap:e}"
                );
                assert!(slackness < 1e-9, "{what}, seeded {seeded}: {slackness:e}");
                assert!(
                    infeasible < 1e-8,
                    "{what}, seeded {seeded}: infeasible {infeasible:e}"
                );
                assert!(y[lay.meq..].iter().all(|&v| v >= -1e-9), "{what}");
            }
        }
    }
    eprintln!("{with_rows} of {cases} QPs with binding obstacle rows, {answered} answered by the shortcut from the seed");
    assert!(with_rows >= 6, "{with_rows} of {cases}");
    assert!(with_slacks >= 1, "{with_slacks} of {cases}");
    assert!(answered >= with_rows - 1, "{answered} of {with_rows}");
}
