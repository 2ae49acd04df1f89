//! Optimality of the SQP solution, checked independently of the solver: a converged solution has
//! (near) zero shooting defects, respects the bounds, and its single-shooting cost has a zero
//! projected gradient (central finite differences over every input).

use nalgebra::Vector3;
use quadnmpc_nmpc::{Nmpc, NmpcSettings, ReferenceWindow, SolveStatus};
use quadnmpc_plant::{step_substeps, Input, QuadParams, Reference, State, Wrench};

/// Single-shooting cost of the seed's OCP for the inputs `u` from `x0`.
fn shooting_cost(s: &NmpcSettings, p: &QuadParams, x0: &State, xr: &[State], u: &[Input]) -> f64 {
    let mut x = *x0;
    let mut j = 0.0;
    for k in 0..s.horizon {
        x = step_substeps(s.integrator, p, &x, &u[k], &Wrench::ZERO, s.dt, s.substeps);
        let scale = if k + 1 == s.horizon {
            s.terminal_scale
        } else {
            1.0
        };
        let e = x - xr[k];
        for (w, ei) in s.q_diag.iter().zip(e.iter()) {
            j += scale * w * ei * ei;
        }
        for (w, ui) in s.r_diag.iter().zip(u[k].iter()) {
            j += w * ui * ui;
        }
    }
    j
}

fn check(settings: NmpcSettings, x0: State, t: f64, r: &Reference) -> quadnmpc_nmpc::NmpcSolution {
    let p = QuadParams::default();
    let mut s = settings;
    s.tol_kkt = 1e-7;
    s.tol_step = 1e-9;
    s.max_sqp_iterations = 50;
    s.qp.tol_gap_abs = 1e-10;
    s.qp.tol_gap_rel = 1e-10;
    s.qp.tol_feas = 1e-10;
    let mut c = Nmpc::new(s.clone(), p).unwrap();
    let sol = c.solve(&x0, t, ReferenceWindow::Trajectory(r));
    assert_eq!(sol.status, SolveStatus::Converged, "{sol:?}");
    assert!(sol.kkt_residual <= 1e-6, "kkt {}", sol.kkt_residual);

    // Defects.
    for k in 0..s.horizon {
        let f = step_substeps(
            s.integrator,
            &p,
            &sol.x_pred[k],
            &sol.u_pred[k],
            &Wrench::ZERO,
            s.dt,
            s.substeps,
        );
        assert!((f - sol.x_pred[k + 1]).amax() < 1e-6, "defect at {k}");
    }
    let xr: Vec<State> = (1..=s.horizon)
        .map(|i| r.state(t + i as f64 * s.dt, s.attitude_ref, &p))
        .collect();
    let j0 = shooting_cost(&s, &p, &x0, &xr, &sol.u_pred);
    approx::assert_relative_eq!(j0, sol.cost, max_relative = 1e-6);
    // Projected gradient by central differences.
    let h = 1e-5;
    let scale = 1.0 + j0.abs();
    let mut u = sol.u_pred.clone();
    for k in 0..s.horizon {
        for j in 0..4 {
            let v = u[k][j];
            assert!((s.u_min[j] - 1e-7..=s.u_max[j] + 1e-7).contains(&v));
            u[k][j] = v + h;
            let jp = shooting_cost(&s, &p, &x0, &xr, &u);
            u[k][j] = v - h;
            let jm = shooting_cost(&s, &p, &x0, &xr, &u);
            u[k][j] = v;
            let g = (jp - jm) / (2.0 * h);
            let at_lower = v <= s.u_min[j] + 1e-6;
            let at_upper = v >= s.u_max[j] - 1e-6;
            let proj = if at_lower {
                g.min(0.0)
            } else if at_upper {
                g.max(0.0)
            } else {
                g
            };
            assert!(
                proj.abs() / scale < 1e-5,
                "stage {k} input {j}: gradient {g} (u = {v})"
            );
        }
    }
    sol
}

#[test]
fn paper_solution_is_a_kkt_point() {
    check(
        NmpcSettings::paper(),
        State::zeros(),
        0.0,
        &Reference::Figure8,
    );
    let mut x = State::zeros();
    x[0] = 0.3;
    x[4] = 0.1;
    x[7] = -0.5;
    check(NmpcSettings::paper(), x, 2.0, &Reference::Spiral);
}

#[test]
fn rk4_hover_cost_solution_is_a_kkt_point() {
    // Tuned model/weights without the options that change the cost's form.
    let mut s = NmpcSettings::tuned();
    s.estimator.enabled = false;
    s.soft.tilt_max = None;
    s.input_cost_ref = quadnmpc_nmpc::InputCostRef::Zero;
    s.attitude_ref = quadnmpc_plant::AttitudeRef::Zero;
    check(
        s,
        State::zeros(),
        1.0,
        &Reference::hover(Vector3::new(0.5, -0.2, 1.0), 0.0),
    );
}

#[test]
fn exact_and_gauss_newton_hessians_reach_the_same_kkt_point() {
    use quadnmpc_nmpc::HessianApprox;
    let mut x = State::zeros();
    x[0] = -0.2;
    x[3] = 0.1;
    x[8] = 0.4;
    x[10] = -0.1;
    for (x0, t, r) in [
        (State::zeros(), 0.0, Reference::Spiral),
        (x, 4.0, Reference::Figure8),
    ] {
        let mut sols = Vec::new();
        for h in [HessianApprox::GaussNewton, HessianApprox::Exact] {
            let mut s = NmpcSettings::paper();
            s.hessian = h;
            sols.push(check(s, x0, t, &r));
        }
        let (gn, ex) = (&sols[0], &sols[1]);
        approx::assert_relative_eq!(gn.cost, ex.cost, max_relative = 1e-8);
        for (a, b) in gn.u_pred.iter().zip(&ex.u_pred) {
            assert!((a - b).amax() < 1e-4, "{a} vs {b}");
        }
        // From a cold start the convexified exact Hessian is a poor model and the solve falls
        // back to Gauss–Newton after a few iterations.
        assert!(
            ex.sqp_iterations <= gn.sqp_iterations + 3,
            "exact {} vs Gauss-Newton {}",
            ex.sqp_iterations,
            gn.sqp_iterations
        );
    }
}

#[test]
fn exact_hessian_needs_fewer_sqp_iterations_in_closed_loop() {
    use quadnmpc_nmpc::HessianApprox;
    use quadnmpc_plant::sim::{simulate, SimConfig};
    use quadnmpc_plant::Plant;
    let cfg = SimConfig {
        duration: 5.0,
        ..SimConfig::default()
    };
    let mut its = Vec::new();
    for h in [HessianApprox::GaussNewton, HessianApprox::Exact] {
        let mut s = NmpcSettings::paper();
        s.hessian = h;
        let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
        let res = simulate(&Plant::default(), &mut c, &Reference::Figure8, &cfg).unwrap();
        assert!(res.info.iter().all(|i| !i.fallback));
        its.push(res.info.iter().map(|i| i.iterations).sum::<u32>());
    }
    assert!(
        its[1] * 3 < its[0] * 2,
        "exact {} vs Gauss-Newton {}",
        its[1],
        its[0]
    );
}

#[test]
fn input_trust_region_does_not_change_converged_closed_loop() {
    use quadnmpc_plant::sim::{simulate, SimConfig};
    use quadnmpc_plant::Plant;
    let cfg = SimConfig {
        duration: 3.0,
        ..SimConfig::default()
    };
    let mut inputs = Vec::new();
    for trust in [None, Some(10.0)] {
        let mut s = NmpcSettings::paper();
        s.qp_input_step_max = trust;
        s.tol_kkt = 1e-8;
        s.max_sqp_iterations = 40;
        s.qp.tol_gap_abs = 1e-10;
        s.qp.tol_gap_rel = 1e-10;
        s.qp.tol_feas = 1e-10;
        let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
        let res = simulate(&Plant::default(), &mut c, &Reference::Figure8, &cfg).unwrap();
        assert!(res.info.iter().all(|i| !i.fallback));
        inputs.push(res.inputs);
    }
    for (a, b) in inputs[0].iter().zip(&inputs[1]) {
        assert!((a - b).amax() < 1e-5, "{a} vs {b}");
    }
}
