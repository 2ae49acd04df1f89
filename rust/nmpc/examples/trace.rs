//! Debug trace.
use quadnmpc_nmpc::{Nmpc, NmpcSettings, ReferenceWindow};
use quadnmpc_plant::{Disturbance, Plant, QuadParams, Reference, State, AttitudeRef};

fn main() {
    let s: NmpcSettings = match std::env::args().nth(1) {
        Some(j) if j.starts_with('{') => serde_json::from_str(&j).unwrap(),
        _ => NmpcSettings::tuned(),
    };
    let r = match std::env::args().nth(2).as_deref() { Some("spiral") => Reference::Spiral, _ => Reference::Figure8 };
    let d = Disturbance::seed_step();
    let plant = Plant::default();
    let p = QuadParams::default();
    let mut c = Nmpc::new(s, p).unwrap();
    let mut x = State::zeros();
    for k in 0..300 {
        let t = k as f64 * 0.1;
        let sol = c.solve(&x, t, ReferenceWindow::Trajectory(&r));
        let xr = r.state(t, AttitudeRef::Zero, &p);
        let e = (x.fixed_rows::<3>(0) - xr.fixed_rows::<3>(0)).norm();
        if k <= 30 || k % 50 == 0 {
            println!("t {t:5.1} ph {:+.3} th {:+.3} thd {:+.3} e {e:.4} ex {:+.4} ey {:+.4} ez {:+.4} d {:+.3} {:+.3} {:+.3} u {:.2} {:.2} {:.2} {:.2} {:?} it {} u1pred {:.2?}",
                x[3], x[4], x[10], x[0]-xr[0], x[1]-xr[1], x[2]-xr[2],
                sol.disturbance.force.x, sol.disturbance.force.y, sol.disturbance.force.z, sol.u[0], sol.u[1], sol.u[2], sol.u[3], sol.status, sol.sqp_iterations, sol.x_pred[1][4]);
        }
        if k == 151 || k == 152 {
            for (i, xp) in sol.x_pred.iter().enumerate() {
                let rr = r.state(t + i as f64 * 0.1, AttitudeRef::Zero, &p);
                println!("   pred {i} ex {:+.4} ez {:+.4} th {:+.3} u {:.2?}", xp[0]-rr[0], xp[2]-rr[2], xp[4], sol.u_pred.get(i).map(|u| u.as_slice().to_vec()));
            }
        }
        let w = d.wrench_at(t + 1e-9);
        x = plant.step(&x, &sol.u, 0.1, &w);
    }
}
