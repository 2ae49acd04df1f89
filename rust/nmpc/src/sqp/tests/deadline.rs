use quadnmpc_plant::{Disturbance, Plant};

use super::*;
use crate::settings::TransientWeights;

/// After a confirmed step the OCP weighs the states from the deadline's stage on with the
/// deadline weights, on both sides of the cost: the Hessian's diagonal and its linear term
/// (`q = −P·x_ref`, so each stage tracks its reference whatever its weight); before the
/// step and after the hold, with the preset's weights.
#[test]
fn the_cost_has_the_deadline_weights_from_its_stage_on() {
    let s = NmpcSettings::tuned();
    let tw = TransientWeights::default();
    let mut c = Nmpc::new(s.clone(), QuadParams::default()).unwrap();
    let plant = Plant::default();
    let d = Disturbance::force_step(2.0, Vector3::x(), 5.0).unwrap();
    let r = Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
    let mut x = State::zeros();
    x[2] = 1.0;
    let (mut inside, mut off) = (0, 0);
    for k in 0..50 {
        let t = k as f64 * 0.1;
        let sol = c.solve(&x, t, ReferenceWindow::Trajectory(&r));
        let (on, from) = (c.transient_weights_on(), c.transient_deadline_stage());
        let lay = &c.st.lay;
        for j in 0..lay.n {
            let (q_diag, terminal) = match (on, from) {
                (false, _) => (&s.q_diag, s.terminal_scale),
                (true, Some(f)) if j >= f => (&tw.deadline_q_diag, tw.terminal_scale),
                (true, _) => (&tw.q_diag, tw.terminal_scale),
            };
            let scale = if j + 1 == lay.n { terminal } else { 1.0 };
            for (i, w) in q_diag.iter().enumerate() {
                let at = lay.x(j + 1) + i;
                let p = c.st.pdiag[at];
                assert_eq!(p, 2.0 * w * scale, "t = {t}, stage {j}, {i}");
                let want = -p * c.ws.xref[j][i];
                assert!(
                    (c.qp.q[at] - want).abs() <= 1e-9 * want.abs().max(1.0),
                    "t = {t}, stage {j}, {i}: {} vs {want}",
                    c.qp.q[at]
                );
            }
        }
        inside += usize::from(from.is_some_and(|f| f > 0 && f + 1 < lay.n));
        off += usize::from(!on);
        x = plant.step(&x, &sol.u, 0.1, &d.wrench_at(t));
    }
    assert!(inside >= 10 && off >= 20, "{inside} {off}");
}
