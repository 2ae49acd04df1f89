//! `EnvConfig::history`: the last k actions and observation changes at the end of each row.

use quadnmpc_env::{
    ActionMode, AutoresetMode, BatchEnv, EnvConfig, InitConfig, ObstacleConfig, SceneSource, Task,
    HISTORY_BLOCK,
};
use quadnmpc_plant::{Reference, Scene};

fn cfg(history: usize) -> EnvConfig {
    EnvConfig {
        task: Task::Figure8,
        history,
        action_mode: ActionMode::Relative,
        action_scale: 0.5,
        init: InitConfig {
            randomize: true,
            ..InitConfig::default()
        },
        ..EnvConfig::default()
    }
}

/// A few actions, some beyond [-1, 1] (clipped by the action map).
fn action(k: usize) -> [f32; 4] {
    let a = 0.3 * ((k as f32) * 0.7).sin();
    [a, -a, 1.7, -0.1 * k as f32]
}

#[test]
fn the_history_holds_the_last_actions_and_observation_changes_newest_first() {
    let k = 3;
    let (mut with, mut without) = (
        BatchEnv::new(cfg(k), 1).unwrap(),
        BatchEnv::new(cfg(0), 1).unwrap(),
    );
    with.seed(&[4]).unwrap();
    without.seed(&[4]).unwrap();
    with.reset(None).unwrap();
    without.reset(None).unwrap();
    let base = without.obs_dim();
    assert_eq!(with.obs_dim(), base + HISTORY_BLOCK * k);
    assert!(with.observations()[base..].iter().all(|v| *v == 0.0));
    let mut seen = vec![without.observations().to_vec()];
    let mut executed = Vec::new();
    for step in 0..6 {
        let a = action(step);
        with.step(&a).unwrap();
        without.step(&a).unwrap();
        // The rest of the row is unchanged by the history.
        assert_eq!(&with.observations()[..base], without.observations());
        seen.push(without.observations().to_vec());
        executed.push(a.map(|v| v.clamp(-1.0, 1.0)));
        let hist = &with.observations()[base..];
        for j in 0..k {
            let block = &hist[j * HISTORY_BLOCK..(j + 1) * HISTORY_BLOCK];
            if j > step {
                assert!(block.iter().all(|v| *v == 0.0), "step {step} block {j}");
                continue;
            }
            let (now, was) = (&seen[step + 1 - j], &seen[step - j]);
            for c in 0..4 {
                assert!((block[c] - executed[step - j][c]).abs() < 1e-6);
            }
            for e in 0..12 {
                assert_eq!(
                    block[4 + e],
                    now[e] - was[e],
                    "step {step} block {j} entry {e}"
                );
            }
        }
    }
}

#[test]
fn a_reset_clears_the_history() {
    let mut c = cfg(2);
    c.autoreset = AutoresetMode::SameStep;
    c.max_episode_steps = Some(3);
    let mut env = BatchEnv::new(c, 1).unwrap();
    env.reset(None).unwrap();
    let base = env.obs_dim() - 2 * HISTORY_BLOCK;
    env.step(&action(0)).unwrap();
    env.step(&action(1)).unwrap();
    assert!(env.observations()[base..].iter().any(|v| *v != 0.0));
    env.step(&action(2)).unwrap(); // truncated: the row is the next episode's first
    assert!(env.truncated()[0]);
    assert!(env.observations()[base..].iter().all(|v| *v == 0.0));
}

#[test]
fn set_state_retakes_the_newest_change_and_keeps_the_rest() {
    let mut env = BatchEnv::new(cfg(2), 1).unwrap();
    env.reset(None).unwrap();
    let base = env.obs_dim() - 2 * HISTORY_BLOCK;
    // Before any step there is no change to re-take.
    let x0 = env.states().to_vec();
    env.set_state(0, &x0).unwrap();
    assert!(env.observations()[base..].iter().all(|v| *v == 0.0));
    env.step(&action(0)).unwrap();
    env.step(&action(1)).unwrap();
    let older = env.observations()[base + HISTORY_BLOCK..].to_vec();
    let o1 = env.observations()[..12].to_vec();
    let was: Vec<f32> = (0..12)
        .map(|e| o1[e] - env.observations()[base + 4 + e])
        .collect();
    let mut x = env.states().to_vec();
    x[0] += 0.2; // e.g. the true plant was pushed
    x[7] -= 0.3;
    env.set_state(0, &x).unwrap();
    let o = env.observations();
    assert!((o[0] - o1[0] - 0.2).abs() < 1e-6);
    for e in 0..12 {
        let want = o[e] - was[e];
        assert!((o[base + 4 + e] - want).abs() < 1e-5, "entry {e}");
    }
    assert_eq!(
        &o[base + HISTORY_BLOCK..],
        &older[..],
        "older blocks are kept"
    );
}

#[test]
fn set_state_keeps_the_obstacle_entries_and_remeasures_them() {
    let scene = Scene::new(
        vec![quadnmpc_plant::scene::Obstacle::Sphere {
            center: [1.0, 0.0, 1.0],
            radius: 0.3,
        }],
        None,
        0.3,
    )
    .unwrap();
    let c = EnvConfig {
        task: Task::of_reference(&Reference::hover(
            nalgebra::Vector3::new(0.0, 0.0, 1.0),
            0.0,
        ))
        .unwrap(),
        history: 1,
        obstacles: ObstacleConfig {
            scene: SceneSource::Fixed { scene },
            observe: 2,
            ..ObstacleConfig::default()
        },
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(c, 1).unwrap();
    env.reset(None).unwrap();
    let at = 12 + 3 * 5;
    let first = env.observations()[at..at + 8].to_vec();
    assert!((first[3] - 0.4).abs() < 1e-6, "clearance {}", first[3]);
    let mut x = env.states().to_vec();
    x[0] = 0.2;
    env.set_state(0, &x).unwrap();
    let o = env.observations();
    assert!(
        (o[at + 3] - 0.2).abs() < 1e-6,
        "re-measured clearance {}",
        o[at + 3]
    );
    assert!((env.costs()[4] - 0.2).abs() < 1e-9);
}

#[test]
fn history_beyond_its_limit_is_refused() {
    assert!(BatchEnv::new(cfg(65), 1).is_err());
    assert!(BatchEnv::new(cfg(64), 1).is_ok());
}
