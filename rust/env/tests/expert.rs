//! The NMPC expert flies the env (closed loop through the action map).

use quadnmpc_env::{BatchEnv, EnvConfig, Expert, ExpertKind, Task};
use quadnmpc_nmpc::NmpcSettings;
use quadnmpc_plant::pid::PidGains;

#[test]
fn paper_expert_tracks_the_figure8_through_the_action_space() {
    fly(ExpertKind::Nmpc(Box::new(NmpcSettings::paper())), 0.5);
}

#[test]
fn tuned_expert_tracks_the_figure8_closely() {
    fly(ExpertKind::Nmpc(Box::new(NmpcSettings::tuned())), 0.1);
}

#[test]
fn pid_expert_flies_the_figure8() {
    fly(ExpertKind::Pid(PidGains::default()), 0.5);
}

fn fly(kind: ExpertKind, tol: f32) {
    let cfg = EnvConfig {
        task: Task::Figure8,
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, 2).unwrap();
    env.reset(None).unwrap();
    let mut expert = Expert::new(kind, &env).unwrap();
    for _ in 0..60 {
        let a = expert.actions(&env).unwrap().to_vec();
        assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
        env.step(&a).unwrap();
        assert!(env.terminated().iter().all(|t| !t));
    }
    // After 6 s every env's position error (first three observation entries) is small.
    let o = env.observations();
    let d = o.len() / 2;
    for i in 0..2 {
        let e = &o[i * d..i * d + 3];
        let err = (e[0].powi(2) + e[1].powi(2) + e[2].powi(2)).sqrt();
        assert!(err < tol, "env {i}: position error {err}");
    }
    // The expert's actions map back onto its inputs (to f32 precision of the action).
    let a = expert.actions(&env).unwrap().to_vec();
    let u = expert.inputs().to_vec();
    for i in 0..2 {
        let action: [f32; 4] = a[i * 4..i * 4 + 4].try_into().unwrap();
        let back = env.action_to_input(&action);
        for j in 0..4 {
            assert!(
                (back[j] - u[i * 4 + j]).abs() <= 1e-5 * (1.0 + u[i * 4 + j].abs()),
                "env {i} rotor {j}: {} vs {}",
                back[j],
                u[i * 4 + j]
            );
        }
    }
}

#[test]
fn nmpc_expert_plans_within_the_relative_action_range() {
    use quadnmpc_env::ActionMode;
    let cfg = EnvConfig {
        task: Task::Figure8,
        action_mode: ActionMode::Relative,
        action_scale: 0.5,
        ..EnvConfig::default()
    };
    let h = cfg.hover_input();
    assert_eq!(cfg.input_bounds(), (0.5 * h, 1.5 * h));
    let mut env = BatchEnv::new(cfg, 2).unwrap();
    env.reset(None).unwrap();
    let mut expert = Expert::new(ExpertKind::Nmpc(Box::new(NmpcSettings::tuned())), &env).unwrap();
    let mut saturated = 0;
    for _ in 0..100 {
        let a = expert.actions(&env).unwrap().to_vec();
        // The planned inputs are reachable: mapping the actions back gives the same inputs.
        for (u, ai) in expert.inputs().iter().zip(&a) {
            assert!(
                (0.5 * h - 1e-9..=1.5 * h + 1e-9).contains(u),
                "input {u} outside the range"
            );
            assert!((h * (1.0 + 0.5 * f64::from(*ai)) - u).abs() < 1e-5);
            saturated += usize::from(ai.abs() > 0.999);
        }
        env.step(&a).unwrap();
        assert!(env.terminated().iter().all(|t| !t));
    }
    // From X(0) = 0, 1 m off the reference, the expert uses the whole range at first.
    assert!(saturated > 0);
    let o = env.observations();
    assert!(o[..3].iter().all(|e| e.abs() < 0.1), "{:?}", &o[..3]);
}

/// The privileged NMPC expert knows the force of the coming step: after the 5 N step its plan
/// holds the force from the first step on, where the estimating expert learns it over a few
/// steps (measured: peak 0.51 m against 0.72 m; the nominal parameters are the true ones, so
/// the force is the only difference).
#[test]
fn the_privileged_nmpc_knows_the_force() {
    use quadnmpc_env::DisturbanceConfig;
    let cfg = EnvConfig {
        task: Task::Hover,
        action_mode: quadnmpc_env::ActionMode::Relative,
        action_scale: 1.0,
        disturbance: DisturbanceConfig {
            step: Some((8.0, [5.0, 0.0, 0.0])),
            ..DisturbanceConfig::default()
        },
        ..EnvConfig::default()
    };
    let peak = |privileged: bool| {
        let mut env = BatchEnv::new(cfg.clone(), 1).unwrap();
        env.reset(None).unwrap();
        let kind = ExpertKind::Nmpc(Box::new(NmpcSettings::tuned()));
        let mut expert = if privileged {
            Expert::with_true_params(kind, &env).unwrap()
        } else {
            Expert::new(kind, &env).unwrap()
        };
        let mut worst = 0.0f32;
        for k in 0..130 {
            let a = expert.actions(&env).unwrap().to_vec();
            env.step(&a).unwrap();
            if k >= 80 {
                let e = &env.observations()[..3];
                worst = worst.max((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
            }
        }
        worst
    };
    let (estimating, knowing) = (peak(false), peak(true));
    assert!(
        estimating > 0.05,
        "the estimating expert's peak {estimating} m"
    );
    assert!(
        knowing < 0.85 * estimating,
        "privileged {knowing} m vs {estimating} m"
    );
}
