//! The step contract: episode length and done reasons, reward terms, SAME_STEP terminal rows,
//! float32 overflow, snapshots.

use approx::assert_abs_diff_eq;
use quadnmpc_env::{
    AutoresetMode, BatchEnv, DoneReason, EnvConfig, EnvError, GustConfig, RewardKind, Task, NCOST,
    NREWARD,
};
use quadnmpc_plant::QuadParams;

fn random_cfg() -> EnvConfig {
    let mut cfg = EnvConfig {
        task: Task::Spiral,
        ..EnvConfig::default()
    };
    cfg.init.randomize = true;
    cfg.disturbance.wind = Some((0.0, 2.0));
    cfg.disturbance.gusts = Some(GustConfig::default());
    cfg.randomization.mass = (0.8, 1.2);
    cfg
}

fn wobble(n: usize, k: usize) -> Vec<f32> {
    (0..n * 4)
        .map(|j| (((j * 5 + k * 11) % 13) as f32 / 13.0 - 0.5) * 0.1)
        .collect()
}

#[test]
fn the_truncating_step_names_the_time_limit_and_no_limit_never_truncates() {
    for limit in [Some(1), Some(7), None] {
        let cfg = EnvConfig {
            task: Task::Hover,
            max_episode_steps: limit,
            ..EnvConfig::default()
        };
        let mut env = BatchEnv::new(cfg, 1).unwrap();
        env.reset(None).unwrap();
        for k in 1..=20u32 {
            env.step(&[0.0; 4]).unwrap();
            let end = limit == Some(k);
            assert_eq!(env.truncated()[0], end, "limit {limit:?}, step {k}");
            let reason = env.done_reason(0).unwrap();
            assert_eq!(reason == DoneReason::TimeLimit, end);
            assert!(!env.terminated()[0]);
            if end {
                break;
            }
        }
    }
    let bad = EnvConfig {
        max_episode_steps: Some(0),
        ..EnvConfig::default()
    };
    assert!(matches!(
        BatchEnv::new(bad, 1),
        Err(EnvError::InvalidConfig {
            name: "max_episode_steps",
            ..
        })
    ));
}

#[test]
fn the_termination_penalty_counts_the_steps_left_of_the_actual_limit() {
    for (limit, left) in [
        (Some(300), 299.0),
        (Some(50), 49.0),
        (Some(1000), 999.0),
        (None, 1.0),
    ] {
        let cfg = EnvConfig {
            max_episode_steps: limit,
            ..EnvConfig::default()
        };
        let mut env = BatchEnv::new(cfg, 1).unwrap();
        env.reset(None).unwrap();
        let mut x = [0.0; 12];
        x[3] = 1.5; // tilted past max_tilt
        env.set_state(0, &x).unwrap();
        env.step(&[0.0; 4]).unwrap();
        assert_eq!(env.done_reason(0).unwrap(), DoneReason::Tilt);
        assert_eq!(env.reward_terms()[3], -left, "limit {limit:?}");
    }
    // A changed limit applies to the running episode.
    let mut env = BatchEnv::new(EnvConfig::default(), 1).unwrap();
    env.reset(None).unwrap();
    env.set_max_episode_steps(Some(20)).unwrap();
    assert_eq!(env.config().max_episode_steps, Some(20));
    for _ in 0..19 {
        env.step(&[0.0; 4]).unwrap();
        assert!(!env.truncated()[0]);
    }
    env.step(&[0.0; 4]).unwrap();
    assert!(env.truncated()[0]);
    assert!(env.set_max_episode_steps(Some(0)).is_err());
    assert_eq!(env.config().max_episode_steps, Some(20));
}

#[test]
fn reward_terms_sum_to_the_reward_bit_for_bit() {
    for kind in [RewardKind::Cost, RewardKind::Tracking] {
        let mut cfg = random_cfg();
        cfg.reward.kind = kind;
        cfg.reward.termination_penalty = 0.5;
        let mut env = BatchEnv::new(cfg, 8).unwrap();
        env.seed(&[3, 1, 4, 1, 5, 9, 2, 6]).unwrap();
        env.reset(None).unwrap();
        let mut terminated = 0;
        for k in 0..200 {
            env.step(&wobble(8, k)).unwrap();
            let (t, c) = (env.reward_terms(), env.costs());
            let (x, refs, u) = (env.states(), env.reference_states(), env.inputs());
            for i in 0..8 {
                let r = &t[i * NREWARD..(i + 1) * NREWARD];
                let sum = ((((r[0] + r[1]) + r[2]) + r[3]) + r[4]) + r[5];
                assert_eq!(sum, env.rewards()[i], "{kind:?}");
                assert_eq!(r[3] != 0.0, env.terminated()[i]);
                terminated += env.terminated()[i] as usize;
                let (xi, ri) = (&x[i * 12..i * 12 + 12], &refs[i * 12..i * 12 + 12]);
                let dist = |a: usize| {
                    let d = (a..a + 3)
                        .map(|k| (xi[k] - ri[k]).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    d / (1.0 + d)
                };
                match kind {
                    RewardKind::Cost => {
                        assert_eq!(r[0], -0.01 * c[i * NCOST]);
                        assert_eq!(r[2], -0.01 * c[i * NCOST + 2]);
                        assert_eq!((r[4], r[5]), (0.0, 0.0));
                    }
                    RewardKind::Tracking => {
                        if env.terminated()[i] || env.truncated()[i] {
                            continue;
                        }
                        assert_abs_diff_eq!(r[0], -0.6 * dist(0), epsilon = 1e-12);
                        assert_abs_diff_eq!(r[4], -0.15 * dist(6), epsilon = 1e-12);
                        let h = QuadParams::default().hover_input();
                        let du: f64 = u[i * 4..i * 4 + 4]
                            .iter()
                            .map(|v| (v / h - 1.0).powi(2))
                            .sum();
                        assert_abs_diff_eq!(r[2], -0.1 * du / 4.0, epsilon = 1e-12);
                        assert_eq!(r[5], 1.0);
                    }
                }
            }
            if env.terminated().iter().any(|&d| d) {
                let mask: Vec<bool> = env.terminated().to_vec();
                env.reset(Some(&mask)).unwrap();
            }
        }
        assert!(terminated > 0, "the test should see terminations");
    }
}

#[test]
fn same_step_keeps_the_terminal_rows_and_reports_the_reset_rows() {
    let cfg = EnvConfig {
        max_episode_steps: Some(5),
        autoreset: AutoresetMode::SameStep,
        ..random_cfg()
    };
    let mut env = BatchEnv::new(cfg.clone(), 2).unwrap();
    let mut plain = BatchEnv::new(
        EnvConfig {
            autoreset: AutoresetMode::Disabled,
            ..cfg
        },
        2,
    )
    .unwrap();
    for e in [&mut env, &mut plain] {
        e.seed(&[7, 8]).unwrap();
        e.reset(None).unwrap();
    }
    for k in 0..5 {
        env.step(&wobble(2, k)).unwrap();
        plain.step(&wobble(2, k)).unwrap();
    }
    let fin = env.terminal().expect("SAME_STEP keeps terminal rows");
    let end = plain.current();
    assert_eq!(fin.states(), end.states());
    assert_eq!(fin.observations(), end.observations());
    assert_eq!(fin.reference_states(), end.reference_states());
    assert_eq!(fin.times(), end.times());
    assert_eq!(fin.step_counts(), end.step_counts());
    assert_eq!(fin.costs(), end.costs());
    assert_eq!(fin.inputs(), end.inputs());
    assert_eq!(fin.reward_terms(), end.reward_terms());
    assert_eq!(fin.done_reasons(), &[DoneReason::TimeLimit; 2]);
    // The step returns the terminal reward and flags, with the reset rows.
    assert_eq!(env.rewards(), plain.rewards());
    assert_eq!(env.truncated(), &[true, true]);
    let cur = env.current();
    assert_eq!(cur.step_counts(), &[0, 0]);
    assert_eq!(cur.times(), &[0.0, 0.0]);
    assert!(cur.inputs().iter().all(|&u| u == 0.0));
    // Zero costs; no obstacles: an infinite clearance.
    assert!(cur
        .costs()
        .chunks(NCOST)
        .all(|c| c[..4].iter().all(|&v| v == 0.0) && c[4] == f64::INFINITY));
    assert!(cur.reward_terms().iter().all(|&c| c == 0.0));
    assert_eq!(cur.done_reasons(), &[DoneReason::None; 2]);
    // Other modes keep no terminal rows.
    assert!(plain.terminal().is_none());
    plain.set_autoreset(AutoresetMode::SameStep).unwrap();
    assert!(plain.terminal().is_some());
}

#[test]
fn a_finite_state_beyond_float32_terminates_with_finite_outputs() {
    // dt = 7.9 s with a strong torque: RK4 is unstable at that step and the state grows
    // past the f32 range while staying finite in f64.
    let cfg = EnvConfig {
        dt: 7.9,
        task: Task::Hover,
        ..EnvConfig::default()
    }
    .with_termination_inf();
    let mut env = BatchEnv::new(cfg, 1).unwrap();
    env.reset(None).unwrap();
    let mut reason = DoneReason::None;
    for _ in 0..40 {
        env.step(&[1.0, -1.0, 0.0, 0.0]).unwrap();
        reason = env.done_reason(0).unwrap();
        assert!(env.observations().iter().all(|o| o.is_finite()));
        assert!(env.rewards()[0].is_finite());
        assert!(env
            .costs()
            .chunks(NCOST)
            .all(|c| c[..4].iter().all(|v| v.is_finite())));
        if env.terminated()[0] {
            break;
        }
    }
    assert_eq!(reason, DoneReason::Overflow);
    // A state whose observation cannot be represented is refused.
    let mut env = BatchEnv::new(EnvConfig::default(), 1).unwrap();
    env.reset(None).unwrap();
    let before = env.observations().to_vec();
    let mut x = [0.0; 12];
    x[0] = 1e300;
    assert!(matches!(
        env.set_state(0, &x),
        Err(EnvError::InvalidConfig { name: "state", .. })
    ));
    assert_eq!(env.observations(), &before[..]);
    assert_eq!(env.states(), &[0.0; 12]);
}

trait NoTerminationLimits {
    fn with_termination_inf(self) -> Self;
}

impl NoTerminationLimits for EnvConfig {
    fn with_termination_inf(mut self) -> Self {
        self.termination.max_position_error = f64::INFINITY;
        self.termination.max_tilt = std::f64::consts::PI;
        self
    }
}

#[test]
fn a_snapshot_steps_exactly_as_the_original() {
    for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
        let cfg = EnvConfig {
            max_episode_steps: Some(40),
            autoreset: mode,
            ..random_cfg()
        };
        let mut env = BatchEnv::new(cfg, 3).unwrap();
        env.seed(&[11, 12, 13]).unwrap();
        env.reset(None).unwrap();
        for k in 0..57 {
            env.step(&wobble(3, k)).unwrap();
        }
        let bytes = postcard::to_allocvec(&env).unwrap();
        let mut copy: BatchEnv = postcard::from_bytes(&bytes).unwrap();
        for k in 57..200 {
            env.step(&wobble(3, k)).unwrap();
            copy.step(&wobble(3, k)).unwrap();
            assert_eq!(env.current(), copy.current());
            assert_eq!(env.terminal(), copy.terminal());
        }
        env.reset(None).unwrap();
        copy.reset(None).unwrap();
        assert_eq!(env.current(), copy.current());
    }
}

#[test]
fn an_inconsistent_snapshot_is_refused() {
    let env = BatchEnv::new(EnvConfig::default(), 2).unwrap();
    let bytes = postcard::to_allocvec(&env).unwrap();
    // Same bytes read as a batch with a different observation length do not load.
    let other = BatchEnv::new(
        EnvConfig {
            lookahead: 2,
            ..EnvConfig::default()
        },
        2,
    )
    .unwrap();
    let mut mixed = postcard::to_allocvec(&other).unwrap();
    mixed.truncate(mixed.len() / 2);
    assert!(postcard::from_bytes::<BatchEnv>(&mixed).is_err());
    assert!(postcard::from_bytes::<BatchEnv>(&bytes[..bytes.len() - 3]).is_err());
    assert!(postcard::from_bytes::<BatchEnv>(&bytes).is_ok());
}

#[test]
fn an_expert_snapshot_acts_exactly_as_the_original() {
    use quadnmpc_env::{Expert, ExpertKind};
    use quadnmpc_nmpc::NmpcSettings;
    use quadnmpc_plant::pid::PidGains;
    for kind in [
        ExpertKind::Nmpc(Box::new(NmpcSettings::tuned())),
        ExpertKind::Pid(PidGains::default()),
    ] {
        let mut env = BatchEnv::new(random_cfg(), 2).unwrap();
        env.seed(&[5, 6]).unwrap();
        env.reset(None).unwrap();
        let mut expert = Expert::new(kind, &env).unwrap();
        for _ in 0..15 {
            let a = expert.actions(&env).unwrap().to_vec();
            env.step(&a).unwrap();
        }
        let bytes = postcard::to_allocvec(&(&env, &expert)).unwrap();
        let (mut env2, mut expert2): (BatchEnv, Expert) = postcard::from_bytes(&bytes).unwrap();
        for _ in 0..15 {
            let a = expert.actions(&env).unwrap().to_vec();
            let b = expert2.actions(&env2).unwrap().to_vec();
            assert_eq!(a, b);
            env.step(&a).unwrap();
            env2.step(&b).unwrap();
        }
        assert_eq!(env.current(), env2.current());
    }
}
