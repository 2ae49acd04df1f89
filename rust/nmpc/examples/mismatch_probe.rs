//! Diagnostic runs behind the "Model mismatch" experiments of `rust/nmpc/ABLATION.md`.
//!
//! `cargo run --release -p quadnmpc-nmpc --example mismatch_probe -- EDITS PLANT [TRACE]`
//!
//! * `EDITS`: comma-separated edits of the tuned preset, e.g. `kg=0,torque=1` (the tuned preset
//!   before the input-gain estimate), `kg=0,torque=1,gain=0.1`. Keys: `est`, `torque`, `kg`
//!   (estimator on, torque estimate, input gains: 0/1), `gain`, `ks` (input-gain step std),
//!   `tmax`, `fmax`, `r` (all of R), `qpos`, `qang`, `qvel`, `qrate`, `qz`, `qyaw`, `qyawrate`,
//!   `term` (terminal scale), `n` (horizon), `sub` (substeps), `euler=1`, `ff=hover|zero`,
//!   `att=0` (zero attitude reference), `tr=R` (input trust region, 0: none), `rti=1`,
//!   `rate=V`, `tilt=V` (soft constraints), `sqpit` (SQP iteration cap); of the transient
//!   weights: `tqpos`, `tqang`, `tqyaw`, `tqvel`, `tqrate`, `tqyawrate`, `tr_r`, `tterm`,
//!   `thold`, `ttrig`, `deadline` (0: none), `dpos`, `dyaw` (deadline weights). Empty string:
//!   the tuned preset.
//! * `PLANT`: comma-separated multipliers of the nominal parameters, e.g. `ixx=1.3,iyy=1.3`,
//!   `mass=0.7`; or `sweep` for the single-parameter sweep (one line per plant:
//!   `spiral, figure-8` as `max err after settling/max err t ≥ 3 s@settling time`, then the step's
//!   `r<recovery>/p<peak>`; 99 = none), with env `RANDOM=50` for the random ±20 % combinations of
//!   `examples/mismatch.rs` instead.
//! * `TRACE`: `spiral`, `figure8` or `fig8+step`: print the state, the estimate, the input gains,
//!   the moments and the inputs every `STRIDE` (env, default 5) samples, up to sample `KMAX`.
//! * env `MATCH=1`: the controller is given the plant's parameters (a perfect model); env
//!   `NOISE=seed`: the issue's measurement noise (σ = 1 cm / 0.01 rad / 2 cm/s / 0.02 rad/s)
//!   with that seed; env `SHOWON=1`: print, per solve, whether the transient weights are on
//!   and their deadline stage (stderr).
//!
//! Prints plain text; never asserts.

use quadnmpc_nmpc::{InputCostRef, Nmpc, NmpcSettings};
use quadnmpc_plant::sim::{simulate, ControlInfo, Controller, SimConfig};
use quadnmpc_plant::{
    AttitudeRef, Disturbance, Input, Integrator, Plant, QuadParams, Reference, State, Wrench,
};

/// The NMPC, recording its disturbance estimate and input gains after every call.
struct Rec {
    inner: Nmpc,
    est: Vec<Wrench>,
    gains: Vec<[f64; 4]>,
}
impl Controller for Rec {
    fn name(&self) -> String {
        "rec".into()
    }
    fn reset(&mut self) {
        Controller::reset(&mut self.inner);
        self.est.clear();
        self.gains.clear();
    }
    fn control(&mut self, t: f64, x: &State, r: &Reference) -> quadnmpc_plant::Result<Input> {
        let u = self.inner.control(t, x, r)?;
        self.est.push(self.inner.disturbance_estimate());
        self.gains.push(self.inner.input_gains());
        if std::env::var("SHOWON").is_ok() {
            eprintln!(
                "t {t:.1} on {} deadline stage {:?}",
                self.inner.transient_weights_on(),
                self.inner.transient_deadline_stage()
            );
        }
        Ok(u)
    }
    fn last_info(&self) -> ControlInfo {
        self.inner.last_info()
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut s = NmpcSettings::tuned();
    for tok in args.get(1).map(|a| a.as_str()).unwrap_or("").split(',') {
        let Some((k, v)) = tok.split_once('=') else {
            continue;
        };
        let f: f64 = v.parse().unwrap_or(f64::NAN);
        match k {
            "torque" => s.estimator.estimate_torque = f > 0.5,
            "est" => s.estimator.enabled = f > 0.5,
            "gain" => s.estimator.gain = f,
            "euler" => s.integrator = Integrator::Euler,
            "ff" => {
                s.input_cost_ref = match v {
                    "hover" => InputCostRef::Hover,
                    "zero" => InputCostRef::Zero,
                    _ => InputCostRef::Feedforward,
                }
            }
            "att" => s.attitude_ref = AttitudeRef::Zero,
            "tr" => s.qp_input_step_max = if f > 0.0 { Some(f) } else { None },
            "r" => s.r_diag = [f; 4],
            "qang" => s.q_diag[3..6].iter_mut().for_each(|w| *w = f),
            "qrate" => s.q_diag[9..12].iter_mut().for_each(|w| *w = f),
            "qpos" => s.q_diag[0..3].iter_mut().for_each(|w| *w = f),
            "qvel" => s.q_diag[6..9].iter_mut().for_each(|w| *w = f),
            "term" => s.terminal_scale = f,
            "qyaw" => s.q_diag[5] = f,
            "qyawrate" => s.q_diag[11] = f,
            "qz" => s.q_diag[2] = f,
            "sub" => s.substeps = f as usize,
            "rti" => s = s.rti(),
            "n" => s.horizon = f as usize,
            "tmax" => s.estimator.max_torque = f,
            "kg" => s.estimator.estimate_input_gains = f > 0.5,
            "ks" => s.estimator.input_gain_step_std = f,
            "fmax" => s.estimator.max_force = f,
            "rate" => s.soft.input_rate_max = Some(f),
            "tilt" => s.soft.tilt_max = Some(f),
            "sqpit" => s.max_sqp_iterations = f as u32,
            "tqpos" | "tqang" | "tqyaw" | "tqvel" | "tqrate" | "tqyawrate" | "tr_r" | "tterm"
            | "thold" | "ttrig" | "deadline" | "dpos" | "dyaw" => {
                let t = s.transient.get_or_insert_with(Default::default);
                match k {
                    "tqpos" => t.q_diag[0..3].iter_mut().for_each(|w| *w = f),
                    "tqang" => t.q_diag[3..5].iter_mut().for_each(|w| *w = f),
                    "tqyaw" => t.q_diag[5] = f,
                    "tqvel" => t.q_diag[6..9].iter_mut().for_each(|w| *w = f),
                    "tqrate" => t.q_diag[9..11].iter_mut().for_each(|w| *w = f),
                    "tqyawrate" => t.q_diag[11] = f,
                    "tr_r" => t.r_diag = [f; 4],
                    "tterm" => t.terminal_scale = f,
                    "thold" => t.hold = f,
                    "deadline" => t.deadline = Some(f).filter(|d| *d > 0.0),
                    "dpos" => t.deadline_q_diag[0..3].iter_mut().for_each(|w| *w = f),
                    "dyaw" => t.deadline_q_diag[5] = f,
                    _ => t.trigger_force = f,
                }
            }
            _ => {
                eprintln!("unknown edit {k:?} (see the header of mismatch_probe.rs)");
                std::process::exit(2);
            }
        }
    }
    if args.get(2).map(|a| a.as_str()) == Some("sweep") {
        sweep(&s);
        return;
    }
    let mut p = QuadParams::default();
    for tok in args.get(2).map(|a| a.as_str()).unwrap_or("").split(',') {
        if let Some((k, v)) = tok.split_once('=') {
            let nominal = p.get(k).expect("param");
            p.set(k, nominal * v.parse::<f64>().expect("number"));
        }
    }
    let trace = args.get(3).cloned();
    let model = if std::env::var("MATCH").is_ok() {
        p
    } else {
        QuadParams::default()
    };
    let plant = Plant::new(p, 8).expect("plant");
    let scen = [
        ("spiral", Reference::Spiral, Disturbance::none()),
        ("figure8", Reference::Figure8, Disturbance::none()),
        ("fig8+step", Reference::Figure8, Disturbance::seed_step()),
    ];
    for (name, r, d) in &scen {
        let mut c = Rec {
            inner: Nmpc::new(s.clone(), model).expect("settings"),
            est: vec![],
            gains: vec![],
        };
        let noise_seed: Option<u64> = std::env::var("NOISE").ok().and_then(|v| v.parse().ok());
        let cfg = SimConfig {
            disturbance: d.clone(),
            measurement_noise: if noise_seed.is_some() {
                [
                    0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02,
                ]
            } else {
                [0.0; 12]
            },
            noise_seed: noise_seed.unwrap_or(0),
            ..SimConfig::default()
        };
        let res = simulate(&plant, &mut c, r, &cfg).expect("sim");
        let m = res.metrics();
        let e = res.position_errors();
        let fb = res.info.iter().filter(|i| i.fallback).count();
        let it: u32 = res.info.iter().map(|i| i.iterations).sum();
        println!(
            "{name:10} maxerr_settled {:.4}{} final {:.4} max {:.3} peak {} rec {} div {} fb {fb} it {:.2} u [{:.1},{:.1}]",
            m.max_error_after_settling_m,
            if m.settled { "" } else { "(ns)" },
            m.final_error_m,
            m.max_error_m,
            m.peak_error_after_disturbance_m.map_or("-".into(), |v| format!("{v:.3}")),
            m.recovery_time_s.map_or("-".into(), |v| format!("{v:.1}")),
            res.diverged,
            it as f64 / res.info.len() as f64,
            m.u_min,
            m.u_max,
        );
        if trace.as_deref() == Some(*name) {
            let stride: usize = std::env::var("STRIDE")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(5);
            let kmax: usize = std::env::var("KMAX")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(1000);
            for k in (0..res.inputs.len().min(kmax)).step_by(stride) {
                let x = &res.states[k];
                let w = &c.est[k];
                let tm = quadnmpc_plant::thrust_and_moments(&QuadParams::default(), &res.inputs[k]);
                let g = c.gains[k];
                println!("  gains {:.3} {:.3} {:.3} {:.3}", g[0], g[1], g[2], g[3]);
                println!(
                    "  t {:5.1} e {:.4} phi {:+.3} th {:+.3} psi {:+.3} rates {:+.3} {:+.3} {:+.3} F {:+.2} {:+.2} {:+.2} tau {:+.3} {:+.3} {:+.3} M {:+.2} {:+.2} {:+.2} T {:.1} u {:.1} {:.1} {:.1} {:.1}",
                    res.t[k], e[k], x[3], x[4], x[5], x[9], x[10], x[11],
                    w.force[0], w.force[1], w.force[2], w.torque[0], w.torque[1], w.torque[2], tm[1], tm[2], tm[3], tm[0],
                    res.inputs[k][0], res.inputs[k][1], res.inputs[k][2], res.inputs[k][3]
                );
            }
        }
    }
}

fn sweep(s: &NmpcSettings) {
    let mut plants: Vec<(String, QuadParams)> = vec![("nominal".into(), QuadParams::default())];
    if let Ok(n) = std::env::var("RANDOM") {
        let mut st: u64 = 0x9E37_79B9_7F4A_7C15 ^ 11;
        let mut uni = || {
            st ^= st >> 12;
            st ^= st << 25;
            st ^= st >> 27;
            (st.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
        };
        plants.clear();
        for i in 0..n.parse::<usize>().unwrap() {
            let mut p = QuadParams::default();
            for k in ["mass", "ixx", "iyy", "izz", "thrust_coeff", "drag_coeff"] {
                let f = 0.8 + 0.4 * uni();
                p.set(k, p.get(k).unwrap() * f);
            }
            plants.push((format!("c{i}"), p));
        }
    } else {
        for (k, fs) in [
            ("mass", &[0.7, 0.8, 1.2, 1.3][..]),
            ("ixx", &[0.7, 1.3][..]),
            ("izz", &[0.7, 1.3][..]),
            ("thrust_coeff", &[0.7, 1.3][..]),
            ("drag_coeff", &[0.5, 0.7, 1.3, 2.0][..]),
        ] {
            for f in fs {
                let mut p = QuadParams::default();
                p.set(k, p.get(k).unwrap() * f);
                if k == "ixx" {
                    p.iyy *= f;
                }
                plants.push((format!("{k}x{f}"), p));
            }
        }
    }
    let mut worst: f64 = 0.0;
    let mut worst_rec: f64 = 0.0;
    let mut worst_post: f64 = 0.0;
    let mut line = String::new();
    for (name, p) in &plants {
        let plant = Plant::new(*p, 8).expect("plant");
        let mut cells = vec![];
        for (r, d) in [
            (Reference::Spiral, Disturbance::none()),
            (Reference::Figure8, Disturbance::none()),
            (Reference::Figure8, Disturbance::seed_step()),
        ] {
            let mut c = Nmpc::new(s.clone(), QuadParams::default()).expect("settings");
            let cfg = SimConfig {
                disturbance: d.clone(),
                ..SimConfig::default()
            };
            let res = simulate(&plant, &mut c, &r, &cfg).expect("sim");
            let m = res.metrics();
            if d.is_none() {
                let v = if m.settled {
                    m.max_error_after_settling_m
                } else {
                    m.max_error_after_settling_m.max(1.0)
                };
                worst = worst.max(v);
                let post = res
                    .t
                    .iter()
                    .zip(res.position_errors())
                    .filter(|(t, _)| **t >= 3.0 - 1e-9)
                    .map(|(_, e)| e)
                    .fold(0.0, f64::max);
                worst_post = worst_post.max(post);
                cells.push(format!(
                    "{:.4}{}/{:.3}@{:.1}",
                    m.max_error_after_settling_m,
                    if m.settled { "" } else { "!" },
                    post,
                    m.settling_time_s.unwrap_or(99.0)
                ));
            } else {
                let rec = m.recovery_time_s.unwrap_or(99.0);
                if name.starts_with("mass") && (name.ends_with("0.8") || name.ends_with("1.2"))
                    || name == "nominal"
                {
                    worst_rec = worst_rec.max(rec);
                }
                cells.push(format!(
                    "r{:.1}/p{:.3}",
                    rec,
                    m.peak_error_after_disturbance_m.unwrap_or(f64::NAN)
                ));
            }
        }
        line.push_str(&format!("{name}: {} | ", cells.join(" ")));
    }
    println!("{line}");
    println!("WORST err {worst:.4} post {worst_post:.3} rec(mass+-20) {worst_rec:.1}");
}
