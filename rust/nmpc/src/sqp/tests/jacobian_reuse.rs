use super::subproblem::{HessianValues, InputBounds, LinearTerm, QpRequest, Route};
use super::*;
use crate::qp::QpStatus;

/// A controller one Gauss–Newton QP step away from its cold start at `x0` (so that the
/// multipliers are nonzero), linearised at the new iterate.
fn after_one_step(s: NmpcSettings, x0: &State, r: &Reference) -> Nmpc {
    let mut s = s;
    s.mode = SqpMode::Rti;
    s.hessian = HessianApprox::GaussNewton;
    s.rti_converge_cold_start = false;
    let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
    let sol = c.solve(x0, 0.3, ReferenceWindow::Trajectory(r));
    assert_eq!(sol.status, SolveStatus::RtiStep);
    c.linearize();
    c
}

fn request() -> QpRequest {
    QpRequest {
        linear: LinearTerm::Cost,
        bounds: InputBounds::True,
        hessian: HessianValues::Unchanged,
        route: Route::ShortcutFirst,
        iteration: 1,
    }
}

/// A QP answered on the kept condensed Hessian (and, when its working set is unchanged,
/// the kept Cholesky factor) with a new linear term and right-hand side is the QP condensed
/// afresh with them: in free space, with saturated rotors (where the new data moves the
/// working set), with both bounds active, and from a working set that is not the kept
/// factor's.
#[test]
fn a_qp_on_the_kept_hessian_is_the_same_qp_condensed_afresh() {
    kept_hessian_qps(crate::ShortcutSolver::Condensed);
}

/// The same on the Riccati shortcut (which keeps the stage blocks of `P` and refactors).
#[test]
fn a_qp_on_the_kept_hessian_is_the_same_qp_by_riccati_afresh() {
    kept_hessian_qps(crate::ShortcutSolver::Riccati);
}

fn kept_hessian_qps(solver: crate::ShortcutSolver) {
    let hover = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
    let mut free = State::zeros();
    free[0] = 0.1;
    free[2] = 1.0;
    let mut falling = State::zeros();
    falling[2] = -1.0;
    falling[8] = -3.0;
    let mut rolling = State::zeros();
    rolling[2] = 1.0;
    rolling[3] = 0.4;
    rolling[9] = 3.0;
    let low_cap = NmpcSettings {
        u_max: [15.0; NU],
        ..NmpcSettings::tuned()
    };
    let hover2 = hover.clone();
    let tight = NmpcSettings {
        u_min: [3.0; NU],
        u_max: [7.0; NU],
        ..NmpcSettings::tuned()
    };
    let cases = [
        (NmpcSettings::tuned(), free, Reference::Figure8, 1e-3, false),
        (low_cap, falling, hover2, 1e-3, false),
        (tight.clone(), rolling, hover.clone(), 1e-3, false),
        // A larger change of the data.
        (tight.clone(), rolling, hover.clone(), 0.5, false),
        (tight, rolling, hover, 1e-3, true),
    ];
    let mut moved = vec![];
    for (case, (mut s, x0, r, size, clear)) in cases.into_iter().enumerate() {
        s.qp.shortcut_solver = solver;
        let mut c = after_one_step(s, &x0, &r);
        let out = c.solvers.solve(&c.qp, &c.ws.ja, &c.ws.jb, request());
        assert_eq!(out.status, QpStatus::Shortcut, "case {case}");
        assert!(c.solvers.shortcut_fresh);
        let held = c.solvers.working_set().unwrap().to_vec();
        // New data: a smooth perturbation of the linear term and the defects.
        let (nz, meq) = (c.st.lay.nz, c.st.lay.meq);
        let qscale = c.qp.q_norm.max(1.0);
        let q2: Vec<f64> = (0..nz)
            .map(|i| c.qp.q[i] + size * qscale * 0.01 * ((i as f64) * 0.7).sin())
            .collect();
        let mut b2 = c.qp.b.clone();
        for (i, v) in b2.iter_mut().enumerate().take(meq) {
            *v += size * 0.01 * ((i as f64) * 1.3).cos();
        }
        let (ja, jb) = (c.ws.ja.clone(), c.ws.jb.clone());
        if clear {
            // A working set other than the kept factor's: the factor must not be used.
            assert_eq!(
                c.solvers.set_working_set(&vec![None; held.len()]),
                Some(true)
            );
        }
        let kept = c
            .solvers
            .solve_same_hessian(&q2, &c.qp.a, &b2, &ja, &jb)
            .unwrap_or_else(|| panic!("case {case}: the shortcut must settle"));
        assert_eq!(kept.status, QpStatus::Shortcut);
        let (xk, yk) = {
            let (x, y) = c.solvers.solution();
            (x.to_vec(), y.to_vec())
        };
        c.qp.q.copy_from_slice(&q2);
        c.qp.b.copy_from_slice(&b2);
        c.solvers.solve(&c.qp, &ja, &jb, request());
        let (xf, yf) = c.solvers.solution();
        let (ex, sx) = max_diff(xf, &xk);
        let (ey, sy) = max_diff(yf, &yk);
        assert!(ex <= 1e-9 * sx, "case {case} primal {ex:e} (scale {sx})");
        assert!(ey <= 1e-9 * sy, "case {case} dual {ey:e} (scale {sy})");
        let now = c.solvers.working_set().unwrap();
        if case >= 1 {
            assert!(
                held.iter().any(|f| f.is_some()),
                "case {case}: bounds active"
            );
        }
        moved.push(held != now);
    }
    // Both kinds occur: a kept factor used as it is, and one updated by working-set rounds.
    assert_eq!(moved, [false, true, false, false, false]);
}

/// The QP on kept Jacobians `Ã`, `B̃` agrees with the true linearisation at the iterate: its
/// defect rows give the true defects (`Ã X + B̃ U + b̃ = A X + B U + b`) and its Lagrangian
/// gradient at `(z, λ)` is the true one (`q̃ − Ãᵀλ = q − Aᵀλ` on each stage).
#[test]
fn the_kept_jacobian_qp_is_exact_at_the_iterate() {
    let mut x0 = State::zeros();
    x0[0] = 0.3;
    x0[2] = 1.0;
    x0[7] = -0.4;
    let mut c = after_one_step(NmpcSettings::tuned(), &x0, &Reference::Figure8);
    assert!(c.it.y[..c.st.lay.meq].iter().any(|v| v.abs() > 1e-3));
    for k in 0..c.st.lay.n {
        c.ws.ja_kept[k] = c.ws.ja[k].map(|v| v * 1.01 + 1e-3 * (k as f64).sin());
        c.ws.jb_kept[k] = c.ws.jb[k].map(|v| v * 0.98 - 1e-3);
    }
    let defect = c.ws.defect_lin;
    c.linearize_kept();
    assert!((c.ws.defect_lin - defect).abs() <= 1e-12 * (1.0 + defect));
    let (lay, z, y) = (&c.st.lay, &c.it.z, &c.it.y);
    for k in 0..lay.n {
        let ou = lay.u(k);
        let u = Input::from_column_slice(&z[ou..ou + NU]);
        let yk = State::from_column_slice(&y[k * NX..(k + 1) * NX]);
        let b = State::from_column_slice(&c.qp.b[k * NX..(k + 1) * NX]);
        let bk = State::from_column_slice(&c.ws.b_kept[k * NX..(k + 1) * NX]);
        let (mut lin, mut kept) = (c.ws.jb[k] * u + b, c.ws.jb_kept[k] * u + bk);
        if k >= 1 {
            let ox = lay.x(k);
            let x = State::from_column_slice(&z[ox..ox + NX]);
            lin += c.ws.ja[k] * x;
            kept += c.ws.ja_kept[k] * x;
            let gx = State::from_column_slice(&c.qp.q[ox..ox + NX]) - c.ws.ja[k].tr_mul(&yk);
            let gx_kept =
                State::from_column_slice(&c.ws.q_kept[ox..ox + NX]) - c.ws.ja_kept[k].tr_mul(&yk);
            assert!(
                (gx - gx_kept).amax() <= 1e-9 * (1.0 + gx.amax()),
                "stage {k}"
            );
        }
        assert!(
            (lin - kept).amax() <= 1e-12 * (1.0 + lin.amax()),
            "stage {k}"
        );
        let gu = Input::from_column_slice(&c.qp.q[ou..ou + NU]) - c.ws.jb[k].tr_mul(&yk);
        let gu_kept =
            Input::from_column_slice(&c.ws.q_kept[ou..ou + NU]) - c.ws.jb_kept[k].tr_mul(&yk);
        assert!(
            (gu - gu_kept).amax() <= 1e-9 * (1.0 + gu.amax()),
            "stage {k}"
        );
    }
}

/// On the QP of the kept Jacobians, away from the point they were taken at, the KKT
/// residual and the Lagrangian gradient are those of the true linearisation at the iterate.
#[test]
fn the_kkt_residual_on_kept_jacobians_is_the_true_one() {
    let mut x0 = State::zeros();
    x0[1] = -0.2;
    x0[2] = 1.0;
    x0[6] = 0.5;
    let mut c = after_one_step(NmpcSettings::tuned(), &x0, &Reference::Figure8);
    c.ws.ja_kept.copy_from_slice(&c.ws.ja);
    c.ws.jb_kept.copy_from_slice(&c.ws.jb);
    // Another iterate: the angles and inputs move, so the Jacobians do.
    let nz = c.st.lay.nz;
    for i in 0..nz {
        c.it.z[i] += 0.05 * ((i as f64) * 0.37).sin();
    }
    for (i, y) in c.it.y.iter_mut().enumerate() {
        *y *= 1.0 + 0.1 * ((i as f64) * 0.91).cos();
    }
    c.linearize_kept();
    let kept = c.kkt_kept();
    // (`kkt` leaves the Lagrangian gradient in `ws.work`.)
    let gradient_kept = c.ws.work[..nz].to_vec();
    c.linearize();
    let moved = (0..c.st.lay.n).fold(0.0f64, |m, k| {
        m.max((c.ws.ja[k] - c.ws.ja_kept[k]).amax())
            .max((c.ws.jb[k] - c.ws.jb_kept[k]).amax())
    });
    assert!(moved > 1e-3, "the Jacobians moved by {moved:e}");
    let exact = c.kkt();
    let (e, scale) = max_diff(&c.ws.work[..nz], &gradient_kept);
    assert!(
        e <= 1e-10 * scale,
        "Lagrangian gradient {e:e} (scale {scale})"
    );
    assert!(exact > 1e-3, "{exact}");
    assert!((kept - exact).abs() <= 1e-10 * exact, "{kept} vs {exact}");
}

/// `linearize_kept` takes recorded model steps only where they were taken: at the iterate
/// they give the numbers computed afresh, bit for bit; at another plan or other
/// multipliers they are not used.
#[test]
fn recorded_model_steps_are_used_only_at_their_own_point() {
    let mut x0 = State::zeros();
    x0[0] = -0.2;
    x0[2] = 1.0;
    x0[8] = 0.6;
    let mut c = after_one_step(NmpcSettings::tuned(), &x0, &Reference::Figure8);
    c.ws.ja_kept.copy_from_slice(&c.ws.ja);
    c.ws.jb_kept.copy_from_slice(&c.ws.jb);
    c.ws.adj.valid = false;
    c.linearize_kept();
    let fresh = (c.ws.q_kept.clone(), c.ws.b_kept.clone(), c.ws.defect_lin);
    let record = |c: &mut Nmpc, z: &[f64], y: &[f64]| {
        let mut adj = std::mem::take(&mut c.ws.adj);
        c.adjoint_steps(z, y, &mut adj);
        c.ws.adj = adj;
    };
    let (z, y) = (c.it.z.clone(), c.it.y.clone());
    let mut z2 = z.clone();
    z2[7] += 0.05;
    let mut y2 = y.clone();
    y2[3] *= 1.5;
    for (case, (zr, yr)) in [(&z, &y), (&z2, &y), (&z, &y2)].into_iter().enumerate() {
        record(&mut c, zr, yr);
        assert!(c.ws.adj.valid);
        c.ws.q_kept.iter_mut().for_each(|v| *v = f64::NAN);
        c.linearize_kept();
        let now = (c.ws.q_kept.clone(), c.ws.b_kept.clone(), c.ws.defect_lin);
        assert_eq!(now, fresh, "case {case}");
    }
}

/// Nothing is answered on a kept Hessian before one is built, nor after a reset.
#[test]
fn no_kept_hessian_before_a_build_or_after_a_reset() {
    let mut free = State::zeros();
    free[2] = 1.0;
    let mut c = after_one_step(NmpcSettings::tuned(), &free, &Reference::Figure8);
    let (q, b) = (c.qp.q.clone(), c.qp.b.clone());
    let (ja, jb) = (c.ws.ja.clone(), c.ws.jb.clone());
    c.reset();
    assert!(!c.solvers.shortcut_fresh);
    assert!(c
        .solvers
        .solve_same_hessian(&q, &c.qp.a, &b, &ja, &jb)
        .is_none());
}
