//! Obstacles in the batch env: a scene per episode from the env's seed, the observation of the
//! nearest surfaces against the plant crate's `Scene::near`, collision termination and the
//! safety cost and clearance columns.

use nalgebra::Vector3;
use quadnmpc_env::{
    BatchEnv, DoneReason, EnvConfig, ObstacleConfig, SceneSource, Task, COST_CLEARANCE,
    COST_SAFETY, NCOST,
};
use quadnmpc_plant::scene::{ForestSpec, Obstacle, Scene};
use quadnmpc_plant::Reference;

fn forest_config() -> EnvConfig {
    EnvConfig {
        task: Task::of_reference(&Reference::line([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 20.0).unwrap())
            .unwrap(),
        obstacles: ObstacleConfig {
            scene: SceneSource::Forest {
                spec: ForestSpec::default(),
            },
            ..ObstacleConfig::default()
        },
        ..EnvConfig::default()
    }
}

/// The obstacle block of observation row `i`.
fn block(env: &BatchEnv, i: usize) -> Vec<f32> {
    let d = env.obs_dim();
    let k = env.config().obstacles.observe;
    env.observations()[(i + 1) * d - 4 * k..(i + 1) * d].to_vec()
}

#[test]
fn the_observation_holds_the_nearest_surfaces() {
    let cfg = forest_config();
    let mut env = BatchEnv::new(cfg.clone(), 2).unwrap();
    assert_eq!(env.obs_dim(), 12 + 3 * 5 + 4 * 4);
    env.seed(&[3, 3]).unwrap();
    env.reset(None).unwrap();
    // Same seed, same scene.
    assert_eq!(env.scene(0).unwrap(), env.scene(1).unwrap());
    // At the start: compare with Scene::near.
    let scene = env.scene(0).unwrap().unwrap().clone();
    let x = &env.states()[..3];
    let p = Vector3::new(x[0], x[1], x[2]);
    let mut near = Vec::new();
    scene.near(&p, 4, cfg.obstacles.range, &mut near);
    let got = block(&env, 0);
    for (j, cell) in got.chunks_exact(4).enumerate() {
        match near.get(j) {
            Some(s) => {
                let to = -s.gradient * (s.clearance + scene.vehicle_radius());
                for a in 0..3 {
                    assert!((cell[a] - to[a] as f32).abs() < 1e-6, "{cell:?} vs {to:?}");
                }
                assert!((cell[3] - s.clearance as f32).abs() < 1e-6);
            }
            None => assert_eq!(cell, [0.0, 0.0, 0.0, cfg.obstacles.range as f32]),
        }
    }
    assert!(!near.is_empty(), "the ground is in range at the start");
    let c = env.costs()[COST_CLEARANCE];
    assert!((c - scene.clearance(&p)).abs() < 1e-12);
    // Another seed, another forest.
    env.seed(&[3, 4]).unwrap();
    env.reset(None).unwrap();
    assert_ne!(env.scene(0).unwrap(), env.scene(1).unwrap());
}

#[test]
fn flying_into_an_obstacle_terminates_with_a_collision() {
    // A ball just below the start: falling with zero thrust hits it within a few steps.
    let ball = Obstacle::Sphere {
        center: [0.0, 0.0, 0.2],
        radius: 0.3,
    };
    let cfg = EnvConfig {
        task: Task::of_reference(&Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0)).unwrap(),
        obstacles: ObstacleConfig {
            scene: SceneSource::Fixed {
                scene: Scene::new(vec![ball], None, 0.3).unwrap(),
            },
            ..ObstacleConfig::default()
        },
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, 1).unwrap();
    env.seed(&[0]).unwrap();
    env.reset(None).unwrap();
    let mut steps = 0;
    loop {
        env.step(&[-1.0; 4]).unwrap(); // no thrust
        steps += 1;
        let c = env.costs();
        assert_eq!(c.len(), NCOST);
        if env.terminated()[0] {
            assert_eq!(env.done_reason(0).unwrap(), DoneReason::Collision);
            assert_eq!(c[COST_SAFETY], 1.0);
            assert!(c[COST_CLEARANCE] < 0.0);
            break;
        }
        assert_eq!(c[COST_SAFETY], 0.0);
        assert!(c[COST_CLEARANCE] >= 0.0);
        assert!(steps < 20, "never hit the ball");
    }
}

#[test]
fn without_obstacles_the_env_is_unchanged_and_the_clearance_is_infinite() {
    let mut env = BatchEnv::new(EnvConfig::default(), 1).unwrap();
    assert_eq!(env.obs_dim(), 12 + 3 * 5);
    env.seed(&[0]).unwrap();
    env.reset(None).unwrap();
    env.step(&[0.0; 4]).unwrap();
    assert_eq!(env.costs()[COST_CLEARANCE], f64::INFINITY);
    assert_eq!(env.costs()[COST_SAFETY], 0.0);
    assert!(env.scene(0).unwrap().is_none());
}

#[test]
fn a_start_inside_an_obstacle_is_refused() {
    let cfg = EnvConfig {
        obstacles: ObstacleConfig {
            scene: SceneSource::Fixed {
                // The figure-8 starts at (0, 0, 1).
                scene: Scene::new(
                    vec![Obstacle::Sphere {
                        center: [0.0, 0.0, 1.0],
                        radius: 0.2,
                    }],
                    None,
                    0.3,
                )
                .unwrap(),
            },
            ..ObstacleConfig::default()
        },
        ..EnvConfig::default()
    };
    let e = BatchEnv::new(cfg, 1).unwrap_err();
    assert!(e.to_string().contains("task start"), "{e}");
}

#[test]
fn a_snapshot_with_obstacles_steps_exactly_as_the_original() {
    let ball = Obstacle::Box {
        min: [3.0, -1.0, 0.0],
        max: [3.5, 1.0, 2.0],
        rounding: 0.1,
    };
    for source in [
        SceneSource::Forest {
            spec: ForestSpec::default(),
        },
        SceneSource::Fixed {
            scene: Scene::new(vec![ball], Some(0.0), 0.3).unwrap(),
        },
    ] {
        let mut cfg = forest_config();
        cfg.obstacles.scene = source;
        let mut env = BatchEnv::new(cfg, 2).unwrap();
        env.seed(&[5, 6]).unwrap();
        env.reset(None).unwrap();
        for _ in 0..5 {
            env.step(&[0.1; 8]).unwrap();
        }
        let bytes = postcard::to_allocvec(&env).unwrap();
        let mut copy: BatchEnv = postcard::from_bytes(&bytes).unwrap();
        assert_eq!(copy.scene(1).unwrap(), env.scene(1).unwrap());
        for _ in 0..20 {
            env.step(&[0.2; 8]).unwrap();
            copy.step(&[0.2; 8]).unwrap();
            assert_eq!(env.current(), copy.current());
        }
    }
}

#[test]
fn with_obstacles_a_fixed_start_is_the_references_start() {
    let mut env = BatchEnv::new(forest_config(), 1).unwrap();
    env.seed(&[0]).unwrap();
    env.reset(None).unwrap();
    // Not the origin (on the ground plane): the line's start, at rest.
    assert_eq!(&env.states()[..3], &[0.0, 0.0, 1.0]);
    assert!(env.states()[3..].iter().all(|v| *v == 0.0));
    for _ in 0..10 {
        env.step(&[0.0; 4]).unwrap(); // hover
        assert_eq!(env.done_reason(0).unwrap(), DoneReason::None);
    }
}

#[test]
fn the_nmpc_expert_flies_each_episodes_forest_without_contact() {
    use quadnmpc_env::{Expert, ExpertKind};
    use quadnmpc_nmpc::NmpcSettings;
    let mut cfg = forest_config();
    cfg.max_episode_steps = Some(200);
    let mut env = BatchEnv::new(cfg, 3).unwrap();
    env.seed(&[1, 2, 3]).unwrap();
    env.reset(None).unwrap();
    let mut expert = Expert::new(ExpertKind::Nmpc(Box::new(NmpcSettings::tuned())), &env).unwrap();
    let mut worst = f64::INFINITY;
    for _ in 0..200 {
        let a = expert.actions(&env).unwrap().to_vec();
        env.step(&a).unwrap();
        for i in 0..3 {
            assert_ne!(env.done_reason(i).unwrap(), DoneReason::Collision);
            worst = worst.min(env.costs()[i * NCOST + COST_CLEARANCE]);
        }
    }
    // 20 s along the line through 20 pillars each: the expert kept clear.
    assert!(worst > 0.0, "{worst}");
    assert!(
        env.states()[0] > 15.0,
        "it went on along the line: x = {}",
        env.states()[0]
    );
}

/// The pillars-on-the-figure-8 task with random starts at phase 0 (0.5 m of position noise
/// against a 0.5 m keep-out: some draws land in or next to a pillar).
fn pillar_starts(start_clearance: f64, n: usize) -> BatchEnv {
    let cfg = EnvConfig {
        task: Task::Figure8,
        obstacles: ObstacleConfig {
            scene: serde_json::from_str(r#"{"pillars_on_path": {}}"#).unwrap(),
            start_clearance,
            ..ObstacleConfig::default()
        },
        init: quadnmpc_env::InitConfig {
            randomize: true,
            random_phase: false,
            ..Default::default()
        },
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, n).unwrap();
    let seeds: Vec<u64> = (0..n as u64).map(|i| 1000 + i).collect();
    env.seed(&seeds).unwrap();
    env.reset(None).unwrap();
    env
}

fn start_clearances(env: &BatchEnv) -> Vec<f64> {
    let x = env.states();
    (0..env.num_envs())
        .map(|i| {
            let p = Vector3::new(x[12 * i], x[12 * i + 1], x[12 * i + 2]);
            env.scene(i).unwrap().unwrap().obstacle_clearance(&p)
        })
        .collect()
}

/// A random start is redrawn until it is `start_clearance` clear of the episode's obstacles
/// (0: until it is outside them); a start that was clear is the one drawn without the rule
/// (same state, same scene).
#[test]
fn random_starts_keep_clear_of_the_scene() {
    let n = 400;
    let free = pillar_starts(0.0, n);
    let ruled = pillar_starts(0.3, n);
    let (before, after) = (start_clearances(&free), start_clearances(&ruled));
    let blocked = before.iter().filter(|&&c| c < 0.3).count();
    assert!(
        blocked >= 10,
        "only {blocked} of {n} draws were within 0.3 m of a pillar"
    );
    assert!(
        before.iter().all(|&c| c >= 0.0),
        "a start inside a pillar: {before:?}"
    );
    assert!(after.iter().all(|&c| c >= 0.3), "{after:?}");
    for (i, &c) in before.iter().enumerate() {
        assert_eq!(free.scene(i).unwrap(), ruled.scene(i).unwrap());
        if c >= 0.3 {
            let row = 12 * i..12 * i + 12;
            assert_eq!(free.states()[row.clone()], ruled.states()[row]);
        }
    }
    let bad = EnvConfig {
        obstacles: ObstacleConfig {
            start_clearance: f64::NAN,
            ..forest_config().obstacles
        },
        ..forest_config()
    };
    let err = BatchEnv::new(bad, 1).unwrap_err().to_string();
    assert!(err.contains("obstacles.start_clearance"), "{err}");
}
