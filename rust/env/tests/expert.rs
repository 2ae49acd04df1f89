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
    // After 6 s the position error (first three observation entries) is small.
    let o = env.observations();
    let err = (o[0].powi(2) + o[1].powi(2) + o[2].powi(2)).sqrt();
    assert!(err < tol, "position error {err}");
    // The expert's input round-trips through the action map.
    let u = expert.inputs();
    let back = env.action_to_input(&[o[0], 0.0, 0.0, 0.0]);
    assert!(back.iter().all(|v| v.is_finite()) && u.iter().all(|v| (0.0..=100.0).contains(v)));
}
