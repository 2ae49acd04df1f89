//! Scenario tests of the batch environment.

use approx::assert_abs_diff_eq;
use quadnmpc_env::{
    ActionMode, AutoresetMode, BatchEnv, DomainRandomization, DoneReason, EndScope, EnvConfig,
    EnvError, GustConfig, StepRowsMut, StepView, Task, NA, NCOST, NREWARD,
};
use quadnmpc_plant::{simd, AttitudeRef, Input, QuadParams, Reference, State, Wrench};

/// A configuration that draws every random quantity.
fn random_cfg(task: Task) -> EnvConfig {
    let mut cfg = EnvConfig {
        task,
        ..EnvConfig::default()
    };
    cfg.init.randomize = true;
    cfg.disturbance.step = Some((1.0, [5.0, 0.0, 0.0]));
    cfg.disturbance.wind = Some((0.0, 2.0));
    cfg.disturbance.gusts = Some(GustConfig::default());
    cfg.randomization = DomainRandomization {
        mass: (0.8, 1.2),
        inertia: (0.8, 1.2),
        thrust_coeff: (0.9, 1.1),
        drag_coeff: (0.9, 1.1),
    };
    cfg
}

fn actions(n: usize, k: usize) -> Vec<f32> {
    (0..n * 4)
        .map(|j| (((j * 7 + k * 13) % 17) as f32 / 17.0 - 0.5) * 0.2)
        .collect()
}

#[test]
fn hover_action_keeps_the_seed_start_at_rest() {
    let cfg = EnvConfig::default();
    let mut env = BatchEnv::new(cfg.clone(), 2).unwrap();
    env.reset(None).unwrap();
    env.step(&[0.0; 8]).unwrap();
    assert_abs_diff_eq!(
        env.states()[..12].iter().map(|v| v.abs()).sum::<f64>(),
        0.0,
        epsilon = 1e-12
    );
    // Reward: −scale · (position cost against the figure-8 at t = 0.1 + input cost at hover).
    let t: f64 = 0.1;
    let p = [t.sin(), t.sin() * t.cos(), 1.0];
    let cp: f64 = p.iter().map(|e| 5.0 * e * e).sum();
    let h = QuadParams::default().hover_input();
    let cu = 0.1 * 4.0 * h * h;
    assert_abs_diff_eq!(env.costs()[0], cp, epsilon = 1e-12);
    assert_abs_diff_eq!(env.costs()[2], cu, epsilon = 1e-12);
    assert_abs_diff_eq!(env.rewards()[0], -0.01 * (cp + cu), epsilon = 1e-12);
    assert_abs_diff_eq!(env.times()[0], 0.1, epsilon = 1e-15);
}

#[test]
fn observation_matches_the_plant_reference() {
    for task in [Task::Spiral, Task::Figure8, Task::Hover] {
        let cfg = random_cfg(task.clone());
        let reference: Reference = task.reference();
        let mut env = BatchEnv::new(cfg.clone(), 1).unwrap();
        env.seed(&[7]).unwrap();
        env.reset(None).unwrap();
        for k in 0..20 {
            env.step(&actions(1, k)).unwrap();
        }
        let x = env.states();
        let t = env.phase(0).unwrap() + env.times()[0];
        let r = reference.state(t, AttitudeRef::Zero, &cfg.params);
        let o = env.observations();
        assert_eq!(o.len(), 12 + 3 * cfg.lookahead);
        for k in 0..3 {
            assert_abs_diff_eq!(o[k] as f64, x[k] - r[k], epsilon = 1e-5);
            assert_abs_diff_eq!(o[3 + k] as f64, x[3 + k], epsilon = 1e-6);
            assert_abs_diff_eq!(o[6 + k] as f64, x[6 + k] - r[6 + k], epsilon = 1e-5);
            assert_abs_diff_eq!(o[9 + k] as f64, x[9 + k], epsilon = 1e-6);
        }
        for j in 0..cfg.lookahead {
            let pj = reference.sample(t + (j + 1) as f64 * cfg.dt).position;
            for k in 0..3 {
                assert_abs_diff_eq!(o[12 + 3 * j + k] as f64, pj[k] - x[k], epsilon = 1e-5);
            }
        }
    }
}

/// The physics pass steps envs four at a time on the lane kernel: each env with its own
/// parameters, input and force, so every row is bit for bit `simd::step_one` of that env alone —
/// whole groups, a partial last group, a single env, and the parallel path; with randomized
/// parameters, wind, gusts and the step force switching on mid-run.
#[test]
fn each_env_steps_with_its_own_parameters_input_and_force() {
    let cases = [
        (1, 256, 1),
        (3, 256, 1),
        (4, 256, 1),
        (7, 256, 1),
        (7, 1, 1),
        (301, 256, 1),
    ];
    // and worlds of five vehicles (groups of four and one per world), one of them departing
    for (n, threshold, m) in cases.into_iter().chain([(10, 256, 5), (10, 1, 5)]) {
        let mut cfg = random_cfg(Task::Figure8);
        cfg.autoreset = AutoresetMode::Disabled;
        cfg.parallel_threshold = threshold;
        cfg.swarm.vehicles = m;
        cfg.swarm.end = EndScope::Vehicle;
        cfg.swarm.radius = 0.0;
        let mut env = BatchEnv::new(cfg, n).unwrap();
        env.seed(&(0..n as u64).map(|i| 7 + 31 * i).collect::<Vec<_>>())
            .unwrap();
        env.reset(None).unwrap();
        let masses: Vec<f64> = (0..n).map(|i| env.params(i).unwrap().mass).collect();
        assert!(
            n < 3 || masses.windows(2).any(|w| w[0] != w[1]),
            "params not randomized"
        );
        if m > 1 {
            // vehicle 2 far off its reference: it ends in the first step and departs
            let mut x = env.states()[24..36].to_vec();
            x[0] += 50.0;
            env.set_state(2, &x).unwrap();
        }
        for k in 0..20 {
            let a = actions(n, k);
            let want: Vec<State> = (0..n)
                .map(|i| {
                    let x = State::from_column_slice(&env.states()[i * 12..(i + 1) * 12]);
                    let ai: [f32; 4] = a[i * 4..i * 4 + 4].try_into().unwrap();
                    let u = Input::from(env.action_to_input(&ai));
                    let w = Wrench::from_force(env.disturbance_force(i).unwrap().into());
                    let c = env.config();
                    simd::step_one(
                        c.integrator,
                        &env.params(i).unwrap(),
                        &x,
                        &u,
                        &w,
                        c.dt,
                        c.substeps,
                    ) // fmt
                })
                .collect();
            let held: Vec<bool> = (0..n).map(|i| env.departed(i).unwrap()).collect();
            assert!(m == 1 || held[2] == (k > 0), "n {n} step {k}");
            env.step(&a).unwrap();
            for (i, w) in want.iter().enumerate() {
                if !held[i] && env.done_reason(i).unwrap() != DoneReason::NonFinite {
                    assert_eq!(
                        &env.states()[i * 12..(i + 1) * 12],
                        w.as_slice(),
                        "n {n} env {i} step {k}"
                    );
                }
            }
        }
    }
}

#[test]
fn batch_equals_single_envs_bit_for_bit_across_autoresets() {
    let mut cfg = random_cfg(Task::Figure8);
    cfg.max_episode_steps = Some(15);
    cfg.autoreset = AutoresetMode::SameStep;
    let n = 5;
    let seeds: Vec<u64> = (100..100 + n as u64).collect();
    let mut batch = BatchEnv::new(cfg.clone(), n).unwrap();
    batch.seed(&seeds).unwrap();
    batch.reset(None).unwrap();
    let mut singles: Vec<BatchEnv> = seeds
        .iter()
        .map(|&s| {
            let mut e = BatchEnv::new(cfg.clone(), 1).unwrap();
            e.seed(&[s]).unwrap();
            e.reset(None).unwrap();
            e
        })
        .collect();
    for k in 0..40 {
        let a = actions(n, k);
        batch.step(&a).unwrap();
        for (i, e) in singles.iter_mut().enumerate() {
            e.step(&a[i * 4..(i + 1) * 4]).unwrap();
            let d = e.obs_dim();
            assert_eq!(e.observations(), &batch.observations()[i * d..(i + 1) * d]);
            assert_eq!(e.states(), &batch.states()[i * 12..(i + 1) * 12]);
            assert_eq!(e.rewards()[0].to_bits(), batch.rewards()[i].to_bits());
            assert_eq!(e.truncated()[0], batch.truncated()[i]);
        }
    }
}

#[test]
fn parallel_and_sequential_paths_agree() {
    let cfg = random_cfg(Task::Spiral);
    let n = 300;
    let seeds: Vec<u64> = (0..n as u64).collect();
    let mut seq = BatchEnv::new(
        EnvConfig {
            parallel_threshold: 100_000,
            ..cfg.clone()
        },
        n,
    )
    .unwrap();
    let mut par = BatchEnv::new(
        EnvConfig {
            parallel_threshold: 1,
            ..cfg
        },
        n,
    )
    .unwrap();
    for e in [&mut seq, &mut par] {
        e.seed(&seeds).unwrap();
        e.reset(None).unwrap();
    }
    for k in 0..30 {
        let a = actions(n, k);
        seq.step(&a).unwrap();
        par.step(&a).unwrap();
    }
    assert_eq!(seq.states(), par.states());
    assert_eq!(seq.observations(), par.observations());
}

#[test]
fn same_seed_same_episode_and_unseeded_resets_continue_the_stream() {
    let cfg = random_cfg(Task::Hover);
    let mut a = BatchEnv::new(cfg.clone(), 1).unwrap();
    let mut b = BatchEnv::new(cfg, 1).unwrap();
    a.seed(&[42]).unwrap();
    b.seed(&[42]).unwrap();
    a.reset(None).unwrap();
    b.reset(None).unwrap();
    assert_eq!(a.states(), b.states());
    let first = a.states().to_vec();
    a.reset(None).unwrap();
    assert_ne!(a.states(), &first[..]);
    b.reset(None).unwrap();
    assert_eq!(a.states(), b.states());
    assert_eq!(a.params(0).unwrap(), b.params(0).unwrap());
}

#[test]
fn next_step_autoreset_ignores_the_action_and_returns_zero_reward() {
    let cfg = EnvConfig {
        max_episode_steps: Some(3),
        autoreset: AutoresetMode::NextStep,
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, 1).unwrap();
    env.reset(None).unwrap();
    for _ in 0..3 {
        env.step(&[0.1; 4]).unwrap();
    }
    assert!(env.truncated()[0] && !env.terminated()[0]);
    assert!(env.pending_reset(0).unwrap());
    env.step(&[1.0; 4]).unwrap();
    assert_eq!(env.rewards()[0], 0.0);
    assert!(!env.truncated()[0]);
    assert_eq!(env.step_counts()[0], 0);
    assert!(env.states().iter().all(|&v| v == 0.0));
}

#[test]
fn same_step_autoreset_keeps_the_terminal_observation() {
    let cfg = EnvConfig {
        max_episode_steps: Some(2),
        autoreset: AutoresetMode::SameStep,
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, 1).unwrap();
    env.reset(None).unwrap();
    env.step(&[0.5; 4]).unwrap();
    env.step(&[0.5; 4]).unwrap();
    assert!(env.truncated()[0]);
    assert_eq!(env.step_counts()[0], 0);
    assert!(env.final_observations()[2] > 0.0); // full thrust: above the reference z = 1
    assert_eq!(env.observations()[2], -1.0); // reset to X(0) = 0
    assert!(env.final_states()[2] > 0.0 && env.states()[2] == 0.0);
    assert_ne!(env.final_observations(), env.observations());
    assert!(env.rewards()[0] < 0.0);
}

#[test]
fn termination_on_tilt_position_error_and_penalty() {
    let mut env = BatchEnv::new(EnvConfig::default(), 1).unwrap();
    env.reset(None).unwrap();
    let mut x = [0.0; 12];
    x[3] = 1.5;
    env.set_state(0, &x).unwrap();
    env.step(&[0.0; 4]).unwrap();
    assert!(env.terminated()[0]);
    assert_eq!(env.done_reason(0).unwrap(), DoneReason::Tilt);
    let c = env.costs();
    assert_abs_diff_eq!(
        env.rewards()[0],
        -0.01 * (c[0] + c[1] + c[2]) - 299.0, // 1 per remaining step of 300
        epsilon = 1e-12
    );
    env.reset(None).unwrap();
    env.set_state(0, &[9.0, 0., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0.])
        .unwrap();
    env.step(&[0.0; 4]).unwrap();
    assert_eq!(env.done_reason(0).unwrap(), DoneReason::PositionError);
}

#[test]
fn bad_actions_are_rejected_and_change_nothing() {
    let mut env = BatchEnv::new(random_cfg(Task::Figure8), 3).unwrap();
    assert!(matches!(env.step(&[0.0; 12]), Err(EnvError::State(_))));
    env.reset(None).unwrap();
    env.step(&actions(3, 0)).unwrap();
    let before = env.states().to_vec();
    let mut a = actions(3, 1);
    a[6] = f32::NAN;
    match env.step(&a) {
        Err(EnvError::NonFiniteAction {
            env: 1,
            component: 2,
            ..
        }) => {}
        other => panic!("unexpected {other:?}"),
    }
    assert!(matches!(env.step(&[0.0; 8]), Err(EnvError::Shape { .. })));
    assert_eq!(env.states(), &before[..]);
}

#[test]
fn action_map_is_piecewise_linear_and_invertible() {
    let env = BatchEnv::new(EnvConfig::default(), 1).unwrap();
    let h = QuadParams::default().hover_input();
    let u = env.action_to_input(&[-1.0, 0.0, 1.0, 7.0]);
    assert_eq!(u, [0.0, h, 100.0, 100.0]);
    let u = env.action_to_input(&[-0.5, 0.5, 0.25, -0.25]);
    assert_abs_diff_eq!(u[0], 0.5 * h, epsilon = 1e-12);
    assert_abs_diff_eq!(u[1], h + 0.5 * (100.0 - h), epsilon = 1e-12);
    let a = env.input_to_action(&u);
    assert_abs_diff_eq!(a[0], -0.5, epsilon = 1e-6);
    assert_abs_diff_eq!(a[2], 0.25, epsilon = 1e-6);
    let raw = BatchEnv::new(
        EnvConfig {
            action_mode: ActionMode::Raw,
            ..EnvConfig::default()
        },
        1,
    )
    .unwrap();
    assert_eq!(
        raw.action_to_input(&[-3.0, 4.0, 50.0, 300.0]),
        [0.0, 4.0, 50.0, 100.0]
    );
}

#[test]
fn seed_disturbance_step_pushes_along_x_from_15_s() {
    let mut cfg = EnvConfig::default();
    cfg.disturbance.step = Some((15.0, [5.0, 0.0, 0.0]));
    let mut env = BatchEnv::new(cfg, 1).unwrap();
    env.reset(None).unwrap();
    for _ in 0..149 {
        env.step(&[0.0; 4]).unwrap();
    }
    assert_eq!(env.disturbance_force(0).unwrap(), [0.0; 3]);
    env.step(&[0.0; 4]).unwrap();
    assert_eq!(env.disturbance_force(0).unwrap(), [5.0, 0.0, 0.0]);
    env.step(&[0.0; 4]).unwrap();
    assert!(env.states()[6] > 0.0);
}

#[test]
fn invalid_settings_are_typed_errors() {
    let bad = EnvConfig {
        dt: -1.0,
        ..EnvConfig::default()
    };
    assert!(matches!(
        BatchEnv::new(bad, 1),
        Err(EnvError::InvalidConfig { name: "dt", .. })
    ));
    assert!(BatchEnv::new(EnvConfig::default(), 0).is_err());
    let mut cfg = EnvConfig::default();
    cfg.randomization.mass = (1.2, 0.8);
    assert!(BatchEnv::new(cfg, 1).is_err());
}

#[test]
fn batched_reference_states_equal_the_per_env_ones() {
    for task in [Task::Spiral, Task::Figure8, Task::Hover] {
        let mut env = BatchEnv::new(random_cfg(task), 4).unwrap();
        env.seed(&[1, 2, 3, 4]).unwrap();
        env.reset(None).unwrap();
        env.step(&actions(4, 0)).unwrap();
        let out = env.reference_states().to_vec();
        for i in 0..4 {
            let r = env.reference_state(i).unwrap();
            for k in 0..12 {
                assert_abs_diff_eq!(out[i * 12 + k], r[k], epsilon = 1e-12);
            }
        }
    }
}

/// Owned buffers for [`BatchEnv::step_into`]'s mirrors.
struct Mirror {
    states: Vec<f64>,
    obs: Vec<f32>,
    refs: Vec<f64>,
    rewards: Vec<f64>,
    reward_terms: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    times: Vec<f64>,
    steps: Vec<u32>,
    costs: Vec<f64>,
    inputs: Vec<f64>,
    reasons: Vec<DoneReason>,
}

impl Mirror {
    fn new(n: usize, d: usize) -> Self {
        Self {
            states: vec![-1.0; n * 12],
            obs: vec![-1.0; n * d],
            refs: vec![-1.0; n * 12],
            rewards: vec![-1.0; n],
            reward_terms: vec![-1.0; n * NREWARD],
            terminated: vec![true; n],
            truncated: vec![true; n],
            times: vec![-1.0; n],
            steps: vec![7; n],
            costs: vec![-1.0; n * NCOST],
            inputs: vec![-1.0; n * NA],
            reasons: vec![DoneReason::Tilt; n],
        }
    }

    fn rows(&mut self) -> StepRowsMut<'_> {
        StepRowsMut {
            states: &mut self.states,
            obs: &mut self.obs,
            refs: &mut self.refs,
            rewards: &mut self.rewards,
            reward_terms: &mut self.reward_terms,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            times: &mut self.times,
            steps: &mut self.steps,
            costs: &mut self.costs,
            inputs: &mut self.inputs,
            reasons: &mut self.reasons,
        }
    }
}

fn assert_same_rows(a: &StepView<'_>, b: &StepView<'_>, what: &str) {
    assert_eq!(a.states, b.states, "{what}: states");
    assert_eq!(a.obs, b.obs, "{what}: obs");
    assert_eq!(a.refs, b.refs, "{what}: refs");
    assert_eq!(a.rewards, b.rewards, "{what}: rewards");
    assert_eq!(a.reward_terms, b.reward_terms, "{what}: reward terms");
    assert_eq!(a.terminated, b.terminated, "{what}: terminated");
    assert_eq!(a.truncated, b.truncated, "{what}: truncated");
    assert_eq!(a.times, b.times, "{what}: times");
    assert_eq!(a.steps, b.steps, "{what}: steps");
    assert_eq!(a.costs, b.costs, "{what}: costs");
    assert_eq!(a.inputs, b.inputs, "{what}: inputs");
    assert_eq!(a.reasons, b.reasons, "{what}: reasons");
}

#[test]
fn step_into_mirrors_every_row_of_step_bit_for_bit() {
    let n = 70;
    for autoreset in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
        for threshold in [1, 100_000] {
            let mut cfg = random_cfg(Task::Figure8);
            cfg.autoreset = autoreset;
            cfg.parallel_threshold = threshold;
            cfg.max_episode_steps = Some(9);
            let mut plain = BatchEnv::new(cfg.clone(), n).unwrap();
            let mut mirrored = BatchEnv::new(cfg, n).unwrap();
            let d = plain.obs_dim();
            let seeds: Vec<u64> = (0..n as u64).collect();
            for e in [&mut plain, &mut mirrored] {
                e.seed(&seeds).unwrap();
                e.reset(None).unwrap();
            }
            let (mut out, mut fin) = (Mirror::new(n, d), Mirror::new(n, d));
            let mut ended = 0;
            for k in 0..25 {
                // Large actions on some envs: tilts and position errors end episodes early.
                let a: Vec<f32> = actions(n, k).iter().map(|v| v * 12.0).collect();
                plain.step(&a).unwrap();
                let same = autoreset == AutoresetMode::SameStep;
                mirrored
                    .step_into(&a, out.rows(), same.then(|| fin.rows()))
                    .unwrap();
                let what = format!("{autoreset:?}, threshold {threshold}, step {k}");
                assert_same_rows(&out.rows().view(), &mirrored.current().view(), &what);
                assert_same_rows(&plain.current().view(), &mirrored.current().view(), &what);
                if same {
                    let t = mirrored.terminal().unwrap().view();
                    assert_same_rows(&fin.rows().view(), &t, &what);
                    assert_same_rows(&plain.terminal().unwrap().view(), &t, &what);
                }
                ended += plain.terminated().iter().filter(|&&t| t).count();
            }
            assert!(
                ended > 0,
                "no episode ended: the terminal rows were not exercised"
            );
        }
    }
}

#[test]
fn step_into_with_wrong_mirrors_is_an_error_and_changes_nothing() {
    let n = 5;
    let mut env = BatchEnv::new(EnvConfig::default(), n).unwrap();
    env.reset(None).unwrap();
    let d = env.obs_dim();
    let before = env.states().to_vec();
    let mut short = Mirror::new(n - 1, d);
    assert!(env.step_into(&[0.1; 20], short.rows(), None).is_err());
    let (mut out, mut fin) = (Mirror::new(n, d), Mirror::new(n, d));
    // NEXT_STEP has no terminal rows to mirror.
    assert!(matches!(
        env.step_into(&[0.1; 20], out.rows(), Some(fin.rows())),
        Err(EnvError::State(_))
    ));
    assert!(env.step_into(&[f32::NAN; 20], out.rows(), None).is_err());
    assert_eq!(env.states(), &before[..]);
    assert_eq!(out.steps, vec![7; n], "a failed step_into wrote its mirror");
    env.step_into(&[0.1; 20], out.rows(), None).unwrap();
    assert_eq!(out.steps, vec![1; n]);
}
