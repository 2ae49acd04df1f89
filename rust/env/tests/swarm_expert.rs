//! The multi-vehicle NMPC expert: each vehicle keeps to its side of the planes between its and
//! its neighbours' previous plans. The 8-vehicle antipodal swap (whose references all cross
//! the centre at once) is flown without contact and every vehicle settles on its goal; a copy
//! of the expert continues with the same actions.

use quadnmpc_env::{
    AutoresetMode, BatchEnv, EnvConfig, Expert, ExpertKind, Layout, SwarmConfig, Task, COST_SAFETY,
    NCOST,
};
use quadnmpc_nmpc::NmpcSettings;

fn swap_env(m: usize) -> BatchEnv {
    let cfg = EnvConfig {
        task: Task::Hover,
        autoreset: AutoresetMode::Disabled,
        max_episode_steps: None,
        swarm: SwarmConfig {
            vehicles: m,
            layout: Layout::swap(),
            ..SwarmConfig::default()
        },
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, m).unwrap();
    env.reset(None).unwrap();
    env
}

fn min_distance(env: &BatchEnv) -> f64 {
    let x = env.states();
    let m = env.num_envs();
    let mut best = f64::INFINITY;
    for i in 0..m {
        for j in i + 1..m {
            let d: f64 = (0..3)
                .map(|e| (x[i * 12 + e] - x[j * 12 + e]).powi(2))
                .sum();
            best = best.min(d.sqrt());
        }
    }
    best
}

#[test]
fn the_eight_vehicle_swap_is_flown_without_contact() {
    let m = 8;
    let mut env = swap_env(m);
    let kind = ExpertKind::Nmpc(Box::new(NmpcSettings::tuned()));
    let mut expert = Expert::new(kind, &env).unwrap();
    let mut closest = f64::INFINITY;
    for _ in 0..160 {
        let a = expert.actions(&env).unwrap().to_vec();
        env.step(&a).unwrap();
        closest = closest.min(min_distance(&env));
        assert!(env.costs().chunks(NCOST).all(|c| c[COST_SAFETY] == 0.0));
        assert!(env.terminated().iter().all(|t| !t));
    }
    assert!(closest >= 0.6, "closest approach {closest}");
    for i in 0..m {
        let x = &env.states()[i * 12..i * 12 + 3];
        let goal = env.reference_state(i).unwrap();
        let err: f64 = (0..3).map(|e| (x[e] - goal[e]).powi(2)).sum::<f64>().sqrt();
        assert!(err < 0.05, "vehicle {i} is {err} m from its goal");
    }
}

#[test]
fn a_copy_of_the_swarm_expert_acts_alike() {
    let mut env = swap_env(4);
    let kind = ExpertKind::Nmpc(Box::new(NmpcSettings::tuned()));
    let mut expert = Expert::new(kind, &env).unwrap();
    for _ in 0..30 {
        let a = expert.actions(&env).unwrap().to_vec();
        env.step(&a).unwrap();
    }
    let mut copy: Expert = serde_json::from_str(&serde_json::to_string(&expert).unwrap()).unwrap();
    let mut twin = env.clone();
    for _ in 0..20 {
        let a = expert.actions(&env).unwrap().to_vec();
        let b = copy.actions(&twin).unwrap().to_vec();
        assert_eq!(a, b);
        env.step(&a).unwrap();
        twin.step(&b).unwrap();
    }
}
