//! `Task::Track`: a new reference every episode, observed, rewarded and flown by the expert.

use quadnmpc_env::{BatchEnv, EnvConfig, Expert, ExpertKind, InitConfig, Task, TrackSpec};
use quadnmpc_nmpc::NmpcSettings;
use quadnmpc_plant::reference::RandomLimits;
use quadnmpc_plant::{AttitudeRef, Reference, NX};

fn track(seed_tasks: f64) -> EnvConfig {
    EnvConfig {
        task: Task::Track(TrackSpec {
            seed_tasks,
            ..TrackSpec::default()
        }),
        init: InitConfig {
            randomize: true,
            ..InitConfig::default()
        },
        ..EnvConfig::default()
    }
}

/// The references of `resets` episodes of env 0 of a one-env batch seeded with `seed`.
fn episodes(cfg: &EnvConfig, seed: u64, resets: usize) -> Vec<Reference> {
    let mut env = BatchEnv::new(cfg.clone(), 1).unwrap();
    env.seed(&[seed]).unwrap();
    (0..resets)
        .map(|_| {
            env.reset(None).unwrap();
            env.episode_reference(0).unwrap().clone()
        })
        .collect()
}

#[test]
fn every_episode_draws_its_own_smooth_reference() {
    let refs = episodes(&track(0.0), 3, 6);
    for (k, r) in refs.iter().enumerate() {
        assert!(
            matches!(r, Reference::Samples(_)),
            "episode {k}: {}",
            r.name()
        );
        // From the documented start, within the documented speed limit.
        let limits = RandomLimits::default();
        assert!((r.sample(0.0).position - nalgebra::Vector3::from(limits.start)).norm() < 1e-9);
        let top = (0..300)
            .map(|j| r.sample(j as f64 * 0.1).velocity.norm())
            .fold(0.0, f64::max);
        assert!(
            top <= limits.max_speed + 1e-6 && top > 0.2,
            "episode {k}: {top} m/s"
        );
        for other in &refs[..k] {
            assert_ne!(r, other, "episode {k} repeats an earlier reference");
        }
    }
    // The same seed draws the same sequence.
    assert_eq!(refs, episodes(&track(0.0), 3, 6));
}

#[test]
fn seed_tasks_are_members_of_the_distribution() {
    let only_seed = episodes(&track(1.0), 11, 60);
    for task in TrackSpec::SEED_TASKS {
        let n = only_seed.iter().filter(|r| **r == task.reference()).count();
        assert!(n >= 10, "{} drawn {n} times of 60", task.name());
    }
    assert!(only_seed
        .iter()
        .all(|r| TrackSpec::SEED_TASKS.iter().any(|t| t.reference() == *r)));
    // The default share: about a quarter.
    let mixed = episodes(&track(0.25), 5, 200);
    let seeded = mixed
        .iter()
        .filter(|r| !matches!(r, Reference::Samples(_)))
        .count();
    assert!((30..=70).contains(&seeded), "{seeded} of 200 seed tasks");
}

#[test]
fn observation_and_reward_use_the_episode_reference() {
    let mut env = BatchEnv::new(track(0.0), 3).unwrap();
    env.seed(&[1, 2, 3]).unwrap();
    env.reset(None).unwrap();
    for _ in 0..20 {
        env.step(&[0.05; 12]).unwrap();
    }
    let d = env.obs_dim();
    let (obs, x, refs) = (env.observations(), env.states(), env.reference_states());
    for i in 0..3 {
        let r = env.episode_reference(i).unwrap();
        let t = env.phase(i).unwrap() + env.times()[i];
        let want = r.state(t, AttitudeRef::Zero, &env.config().params);
        for k in 0..3 {
            let e = x[i * NX + k] - want[k];
            assert!((obs[i * d + k] as f64 - e).abs() < 1e-5, "env {i} axis {k}");
            assert!((refs[i * NX + k] - want[k]).abs() < 1e-12);
        }
        // The first look-ahead point is the reference one stride later.
        let ahead = r.sample(t + env.config().dt).position;
        for k in 0..3 {
            let e = ahead[k] - x[i * NX + k];
            assert!((obs[i * d + 12 + k] as f64 - e).abs() < 1e-5);
        }
        assert_eq!(env.reference_state(i).unwrap(), want);
    }
    // Three envs, three references.
    assert_ne!(
        env.episode_reference(0).unwrap(),
        env.episode_reference(1).unwrap()
    );
}

#[test]
fn a_batch_env_equals_single_envs_seeded_alike_and_survives_serialization() {
    let cfg = track(0.25);
    let mut batch = BatchEnv::new(cfg.clone(), 4).unwrap();
    batch.seed(&[7, 8, 9, 10]).unwrap();
    batch.reset(None).unwrap();
    let mut single = BatchEnv::new(cfg, 1).unwrap();
    single.seed(&[9]).unwrap();
    single.reset(None).unwrap();
    assert_eq!(
        batch.episode_reference(2).unwrap(),
        single.episode_reference(0).unwrap()
    );
    for _ in 0..5 {
        batch.step(&[0.1; 16]).unwrap();
        single.step(&[0.1; 4]).unwrap();
    }
    let d = batch.obs_dim();
    assert_eq!(&batch.observations()[2 * d..3 * d], single.observations());
    // (Snapshots travel as postcard, as the Python pickle sends them.)
    let bytes = postcard::to_allocvec(&batch).unwrap();
    let mut copy: BatchEnv = postcard::from_bytes(&bytes).unwrap();
    for i in 0..4 {
        assert_eq!(
            batch.episode_reference(i).unwrap(),
            copy.episode_reference(i).unwrap()
        );
    }
    for _ in 0..5 {
        batch.step(&[-0.1; 16]).unwrap();
        copy.step(&[-0.1; 16]).unwrap();
    }
    assert_eq!(batch.observations(), copy.observations());
}

#[test]
fn the_expert_flies_each_episodes_reference() {
    // Random references only: the figure-8 (the task's stand-in reference) is not among them,
    // so an expert tracking it would end far from the envs' references.
    let mut cfg = track(0.0);
    cfg.init.randomize = false;
    let mut env = BatchEnv::new(cfg, 2).unwrap();
    env.seed(&[21, 22]).unwrap();
    env.reset(None).unwrap();
    let mut expert = Expert::new(ExpertKind::Nmpc(Box::new(NmpcSettings::tuned())), &env).unwrap();
    let mut worst_late = 0.0f32;
    for k in 0..150 {
        let a = expert.actions(&env).unwrap().to_vec();
        env.step(&a).unwrap();
        assert!(env.terminated().iter().all(|t| !t), "step {k}");
        if k >= 100 {
            let o = env.observations();
            let d = env.obs_dim();
            for i in 0..2 {
                let e = &o[i * d..i * d + 3];
                worst_late = worst_late.max((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
            }
        }
    }
    assert!(worst_late < 0.1, "error from 10 s on: {worst_late} m");
}

#[test]
fn bad_track_settings_are_refused() {
    let mut cfg = track(1.5);
    assert!(BatchEnv::new(cfg.clone(), 1).is_err());
    cfg.task = Task::Track(TrackSpec {
        limits: RandomLimits {
            max_speed: -1.0,
            ..RandomLimits::default()
        },
        ..TrackSpec::default()
    });
    let err = BatchEnv::new(cfg, 1).unwrap_err().to_string();
    assert!(err.contains("max_speed"), "{err}");
    assert_eq!(
        Task::parse("track").unwrap(),
        Task::Track(TrackSpec::default())
    );
}
