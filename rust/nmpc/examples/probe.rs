use quadnmpc_nmpc::{Nmpc, NmpcSettings};
use quadnmpc_plant::sim::{simulate, SimConfig};
use quadnmpc_plant::{Disturbance, Plant, QuadParams, Reference};

fn main() {
    let which = std::env::args().nth(1).unwrap_or("tuned".into());
    let s = match which.as_str() {
        "paper" => NmpcSettings::paper(),
        "paper-rti" => NmpcSettings::paper().rti(),
        "tuned-rti" => NmpcSettings::tuned().rti(),
        "json" => {
            let mut base = serde_json::to_value(NmpcSettings::tuned()).unwrap();
            let patch: serde_json::Value = serde_json::from_str(&std::env::args().nth(2).unwrap()).unwrap();
            for (k, v) in patch.as_object().unwrap() { base[k] = v.clone(); }
            serde_json::from_value(base).unwrap()
        }
        _ => NmpcSettings::tuned(),
    };
    let plant = Plant::default();
    for (name, r, d) in [
        ("spiral", Reference::Spiral, Disturbance::none()),
        ("figure8", Reference::Figure8, Disturbance::none()),
        ("figure8+step", Reference::Figure8, Disturbance::seed_step()),
    ]
    .into_iter()
    .take(std::env::var("SCEN").ok().and_then(|v| v.parse().ok()).unwrap_or(3))
    {
        let mut c = Nmpc::new(s.clone(), QuadParams::default()).unwrap();
        let cfg = SimConfig { disturbance: d, ..SimConfig::default() };
        let res = simulate(&plant, &mut c, &r, &cfg).unwrap();
        let m = res.metrics();
        let mut ts = res.control_time_s.clone();
        ts.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let it: u32 = res.info.iter().map(|i| i.iterations).sum();
        let fb = res.info.iter().filter(|i| i.fallback).count();
        let conv = res.info.iter().filter(|i| i.converged).count();
        println!(
            "{name:14} maxerr {:.4} settle {:?} peak {:?} rec {:?} umin {:.2} umax {:.2} p50 {:.3}ms p99 {:.3}ms it/step {:.2} fb {fb} conv {conv}",
            m.max_error_after_settling_m, m.settling_time_s, m.peak_error_after_disturbance_m,
            m.recovery_time_s, m.u_min, m.u_max, ts[ts.len() / 2] * 1e3, ts[ts.len() * 99 / 100] * 1e3,
            it as f64 / res.info.len() as f64
        );
    }
}
