//! Several vehicles per world (`EnvConfig::swarm`): the world path carries the single-vehicle
//! dynamics exactly, the layouts' references, the neighbour observation against the states,
//! vehicle–vehicle contact (safety cost, clearance, termination in both end scopes), world
//! resets and autoresets, typed errors, serialization and the parallel path.

use quadnmpc_env::{
    AutoresetMode, BatchEnv, DoneReason, EndScope, EnvConfig, InitConfig, Layout, SwarmConfig,
    Task, COST_CLEARANCE, COST_SAFETY, NCOST, NEIGHBOUR_BLOCK,
};

fn swarm(m: usize, layout: Layout) -> SwarmConfig {
    SwarmConfig {
        vehicles: m,
        layout,
        ..SwarmConfig::default()
    }
}

fn zero_offsets(m: usize) -> Layout {
    Layout::Formation {
        offsets: vec![[0.0; 3]; m],
        delays: vec![],
    }
}

fn random_init() -> InitConfig {
    InitConfig {
        randomize: true,
        random_phase: false,
        ..InitConfig::default()
    }
}

/// Deterministic pseudo-random actions in [−1, 1].
fn actions(step: usize, n: usize) -> Vec<f32> {
    (0..4 * n)
        .map(|k| (((step * 31 + k * 17) % 23) as f32 / 11.0 - 1.0) * 0.3)
        .collect()
}

#[test]
fn a_world_without_contact_steps_as_single_vehicles_bit_for_bit() {
    // Radius 0 (no contact), all at the task's reference, no phase draw: each vehicle is a
    // single-vehicle env seeded alike, through truncations and autoresets.
    for mode in [AutoresetMode::SameStep, AutoresetMode::NextStep] {
        let base = EnvConfig {
            init: random_init(),
            termination: quadnmpc_env::TerminationConfig {
                max_tilt: std::f64::consts::PI,
                max_position_error: f64::INFINITY,
            },
            max_episode_steps: Some(40),
            autoreset: mode,
            ..EnvConfig::default()
        };
        let m = 3;
        let cfg = EnvConfig {
            swarm: SwarmConfig {
                radius: 0.0,
                ..swarm(m, zero_offsets(m))
            },
            ..base.clone()
        };
        let mut multi = BatchEnv::new(cfg, 2 * m).unwrap();
        let mut single = BatchEnv::new(base, 2 * m).unwrap();
        let seeds: Vec<u64> = (0..2 * m as u64).map(|s| 100 + s).collect();
        multi.seed(&seeds).unwrap();
        single.seed(&seeds).unwrap();
        multi.reset(None).unwrap();
        single.reset(None).unwrap();
        for k in 0..100 {
            let a = actions(k, 2 * m);
            multi.step(&a).unwrap();
            single.step(&a).unwrap();
            assert_eq!(multi.states(), single.states(), "step {k}");
            assert_eq!(multi.observations(), single.observations(), "step {k}");
            assert_eq!(multi.rewards(), single.rewards(), "step {k}");
            assert_eq!(multi.truncated(), single.truncated(), "step {k}");
            assert_eq!(multi.final_states(), single.final_states(), "step {k}");
        }
    }
}

#[test]
fn the_swap_layout_starts_on_the_circle_and_crosses_the_centre() {
    let m = 8;
    let cfg = EnvConfig {
        task: Task::Hover,
        swarm: swarm(m, Layout::swap()),
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, m).unwrap();
    env.reset(None).unwrap();
    for j in 0..m {
        let a = std::f64::consts::TAU * j as f64 / m as f64;
        let x = &env.states()[j * 12..j * 12 + 3];
        assert!((x[0] - 2.0 * a.cos()).abs() < 1e-9 && (x[1] - 2.0 * a.sin()).abs() < 1e-9);
        assert!((x[2] - 1.0).abs() < 1e-9);
        let r = env.episode_reference(j).unwrap();
        let half = r.sample(4.0).position;
        assert!(
            half.norm() - 1.0 < 1e-6,
            "vehicle {j} at the centre at 4 s: {half:?}"
        );
        let end = r.sample(9.0).position;
        assert!((end.x + 2.0 * a.cos()).abs() < 1e-9 && (end.y + 2.0 * a.sin()).abs() < 1e-9);
        // At the start the reference is at rest where the vehicle is.
        let v0 = r.sample(0.0).velocity.norm();
        assert!(v0 < 1e-3, "{v0}");
    }
    // Neighbours 1.53 m apart: no contact at the start.
    assert!(env.costs().chunks(NCOST).all(|c| c[COST_SAFETY] == 0.0));
    let nearest = 2.0 * 2.0 * (std::f64::consts::PI / 8.0).sin() - 2.0 * 0.3;
    for c in env.costs().chunks(NCOST) {
        assert!(
            (c[COST_CLEARANCE] - nearest).abs() < 1e-9,
            "{}",
            c[COST_CLEARANCE]
        );
    }
}

#[test]
fn the_default_formation_is_a_ring_and_delays_shift_the_phase() {
    let m = 4;
    let cfg = EnvConfig {
        swarm: swarm(
            m,
            Layout::Formation {
                offsets: vec![],
                delays: vec![0.0, 0.5, 1.0, 1.5],
            },
        ),
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, m).unwrap();
    env.reset(None).unwrap();
    let rho = 0.5 / (std::f64::consts::PI / 4.0).sin();
    for j in 0..m {
        assert_eq!(env.phase(j).unwrap(), 0.5 * j as f64);
        let a = std::f64::consts::TAU * j as f64 / m as f64;
        let r = env.episode_reference(j).unwrap();
        let t = 0.3;
        let got = r.sample(t).position - quadnmpc_plant::Reference::Figure8.sample(t).position;
        assert!((got.x - rho * a.cos()).abs() < 1e-12 && (got.y - rho * a.sin()).abs() < 1e-12);
        // The start is the vehicle's own reference at its phase.
        let start = r.sample(env.phase(j).unwrap()).position;
        assert!((env.states()[j * 12] - start.x).abs() < 1e-12);
    }
}

#[test]
fn neighbours_are_the_nearest_others_relative_to_the_vehicle() {
    let m = 5;
    let k = 3;
    let cfg = EnvConfig {
        task: Task::Hover,
        init: random_init(),
        swarm: SwarmConfig {
            neighbours: k,
            ..swarm(m, Layout::default())
        },
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg.clone(), 2 * m).unwrap();
    assert_eq!(env.obs_dim(), 12 + 15 + NEIGHBOUR_BLOCK * k);
    env.seed(&(0..10).collect::<Vec<_>>()).unwrap();
    env.reset(None).unwrap();
    for step in 0..5 {
        if step > 0 {
            env.step(&actions(step, 2 * m)).unwrap();
        }
        let d = env.obs_dim();
        let at = cfg.neighbours_offset();
        for w in 0..2 {
            for i in 0..m {
                let row = w * m + i;
                let xi = &env.states()[row * 12..row * 12 + 12];
                let mut others: Vec<(f64, usize)> = (0..m)
                    .filter(|&j| j != i)
                    .map(|j| {
                        let xj = &env.states()[(w * m + j) * 12..];
                        let d2: f64 = (0..3).map(|e| (xj[e] - xi[e]).powi(2)).sum();
                        (d2.sqrt(), w * m + j)
                    })
                    .collect();
                others.sort_by(|a, b| a.partial_cmp(b).unwrap());
                let block = &env.observations()[row * d + at..row * d + at + 7 * k];
                for (c, cell) in block.chunks(7).enumerate() {
                    let xj = &env.states()[others[c].1 * 12..];
                    for e in 0..3 {
                        assert_eq!(cell[e], (xj[e] - xi[e]) as f32);
                        assert_eq!(cell[3 + e], (xj[6 + e] - xi[6 + e]) as f32);
                    }
                    assert_eq!(cell[6], 1.0);
                }
                // Neighbours come from the own world only; clearance from the nearest.
                let c = env.costs()[row * NCOST + COST_CLEARANCE];
                assert!((c - (others[0].0 - 0.6)).abs() < 1e-12);
            }
        }
    }
}

#[test]
fn a_sensing_range_hides_the_neighbours_beyond_it() {
    let (m, k, range) = (5, 3, 1.1);
    let cfg = |neighbour_range| EnvConfig {
        task: Task::Hover,
        init: random_init(),
        swarm: SwarmConfig {
            neighbours: k,
            neighbour_range,
            ..swarm(m, Layout::default())
        },
        ..EnvConfig::default()
    };
    let (near, all) = (cfg(Some(range)), cfg(None));
    let mut envs = [
        BatchEnv::new(near.clone(), 4 * m).unwrap(),
        BatchEnv::new(all, 4 * m).unwrap(),
    ];
    for env in &mut envs {
        env.seed(&(0..4 * m as u64).collect::<Vec<_>>()).unwrap();
        env.reset(None).unwrap();
    }
    let (d, at) = (envs[0].obs_dim(), near.neighbours_offset());
    let (mut hidden, mut seen) = (0, 0);
    for step in 0..6 {
        if step > 0 {
            for env in &mut envs {
                env.step(&actions(step, 4 * m)).unwrap();
            }
        }
        // The same flight: the range changes the observation only.
        assert_eq!(envs[0].states(), envs[1].states());
        assert_eq!(envs[0].costs(), envs[1].costs());
        for row in 0..4 * m {
            let cells =
                |e: &BatchEnv| e.observations()[row * d + at..row * d + at + 7 * k].to_vec();
            let (a, b) = (cells(&envs[0]), cells(&envs[1]));
            let mut want = vec![0.0f32; 7 * k];
            let mut c = 0;
            // In range: the unlimited block's entries, in its order (nearest first).
            for cell in b.chunks(7) {
                let dist = (cell[0] as f64).hypot(cell[1] as f64).hypot(cell[2] as f64);
                if dist <= range {
                    want[7 * c..7 * c + 7].copy_from_slice(cell);
                    c += 1;
                    seen += 1;
                } else {
                    hidden += 1;
                }
            }
            assert_eq!(a, want, "row {row}, step {step}");
            assert_eq!(
                &envs[0].observations()[row * d..row * d + at],
                &envs[1].observations()[row * d..row * d + at]
            );
        }
    }
    assert!(hidden > 0 && seen > 0, "{hidden} hidden, {seen} seen");
    let bad = |r: f64| {
        EnvConfig {
            task: Task::Hover,
            swarm: SwarmConfig {
                neighbours: 1,
                neighbour_range: Some(r),
                ..swarm(2, Layout::default())
            },
            ..EnvConfig::default()
        }
        .validate()
        .is_err()
    };
    assert!(bad(0.0) && bad(-1.0) && bad(f64::NAN) && bad(f64::INFINITY) && !bad(0.5));
}

fn two_close(end: EndScope, terminate: bool) -> BatchEnv {
    let m = 3;
    let cfg = EnvConfig {
        task: Task::Hover,
        autoreset: AutoresetMode::Disabled,
        swarm: SwarmConfig {
            end,
            terminate_on_collision: terminate,
            neighbours: 2,
            ..swarm(m, Layout::default())
        },
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, 2 * m).unwrap();
    env.reset(None).unwrap();
    // World 0: vehicle 1 onto vehicle 0 (0.4 m apart, radius 0.3).
    let mut x = env.states()[..12].to_vec();
    x[0] += 0.4;
    env.set_state(1, &x).unwrap();
    env
}

#[test]
fn a_contact_terminates_the_pair_and_truncates_the_world() {
    let mut env = two_close(EndScope::World, true);
    // set_state re-couples the world: clearance and neighbours at once.
    assert!((env.costs()[COST_CLEARANCE] - (0.4 - 0.6)).abs() < 1e-9);
    env.step(&[0.0; 24]).unwrap();
    for (i, reason) in [
        DoneReason::Collision,
        DoneReason::Collision,
        DoneReason::Partner,
    ]
    .into_iter()
    .enumerate()
    {
        assert_eq!(env.done_reason(i).unwrap(), reason, "vehicle {i}");
    }
    assert_eq!(&env.terminated()[..3], [true, true, false]);
    assert_eq!(&env.truncated()[..3], [false, false, true]);
    assert_eq!(env.costs()[COST_SAFETY], 1.0);
    assert_eq!(env.costs()[2 * NCOST + COST_SAFETY], 0.0);
    // The penalty is in the colliders' reward only.
    let terms = env.reward_terms();
    assert!(terms[3] < 0.0 && terms[2 * 6 + 3] == 0.0);
    // World 1 goes on.
    assert!(env.terminated()[3..]
        .iter()
        .chain(&env.truncated()[3..])
        .all(|f| !f));
}

#[test]
fn without_termination_a_contact_only_costs() {
    let mut env = two_close(EndScope::World, false);
    env.step(&[0.0; 24]).unwrap();
    assert_eq!(env.costs()[COST_SAFETY], 1.0);
    assert!(env.terminated().iter().all(|t| !t));
}

#[test]
fn with_vehicle_scope_the_pair_leaves_and_the_world_goes_on() {
    let cfg_mode = AutoresetMode::SameStep;
    let mut env = two_close(EndScope::Vehicle, true);
    env.set_autoreset(cfg_mode).unwrap();
    env.step(&[0.0; 24]).unwrap();
    assert_eq!(&env.terminated()[..3], [true, true, false]);
    assert!(!env.truncated()[2]);
    let held = env.states()[..24].to_vec();
    env.step(&[0.5; 24]).unwrap();
    // The departed are held, without reward or flags; the third flies on and sees no one.
    assert_eq!(&env.states()[..24], &held[..]);
    assert_eq!(&env.rewards()[..2], [0.0, 0.0]);
    assert_eq!(&env.terminated()[..2], [false, false]);
    assert_ne!(&env.states()[24..36], &held[..12]);
    let d = env.obs_dim();
    let at = env.config().neighbours_offset();
    assert!(env.observations()[2 * d + at..2 * d + at + 14]
        .iter()
        .all(|v| *v == 0.0));
    // Once the last one leaves, the world resets as a whole (SAME_STEP): everyone back.
    let mut x = env.states()[24..36].to_vec();
    x[3] = 1.5; // tilt beyond 1.4 rad
    env.set_state(2, &x).unwrap();
    env.step(&[0.0; 24]).unwrap();
    assert!(env.terminated()[2]);
    assert_eq!(
        env.done_reason(2).unwrap(),
        DoneReason::None,
        "the reset rows"
    );
    assert_eq!(env.step_counts()[0], 0);
    assert_eq!(env.episode(0).unwrap(), 2);
}

#[test]
fn a_partial_world_reset_and_bad_settings_are_typed_errors() {
    let m = 2;
    let cfg = EnvConfig {
        swarm: swarm(m, Layout::default()),
        ..EnvConfig::default()
    };
    assert!(BatchEnv::new(cfg.clone(), 3).is_err());
    let mut env = BatchEnv::new(cfg.clone(), 4).unwrap();
    env.reset(None).unwrap();
    env.step(&[0.1; 16]).unwrap();
    let before = env.states().to_vec();
    assert!(env.reset(Some(&[true, false, true, true])).is_err());
    assert_eq!(env.states(), &before[..]);
    env.reset(Some(&[false, false, true, true])).unwrap();
    assert_eq!(&env.states()[..24], &before[..24]);
    assert_eq!(env.step_counts(), [1, 1, 0, 0]);
    let bad = |s: SwarmConfig, task: Task| {
        EnvConfig {
            swarm: s,
            task,
            ..EnvConfig::default()
        }
        .validate()
        .is_err()
    };
    assert!(bad(swarm(1, Layout::swap()), Task::Hover));
    assert!(bad(swarm(65, Layout::default()), Task::Hover));
    assert!(bad(swarm(0, Layout::default()), Task::Hover));
    assert!(bad(
        SwarmConfig {
            neighbours: 2,
            ..swarm(2, Layout::default())
        },
        Task::Hover
    ));
    assert!(bad(swarm(2, zero_offsets(3)), Task::Hover));
    assert!(bad(
        swarm(2, Layout::default()),
        Task::parse("track").unwrap()
    ));
    assert!(bad(
        SwarmConfig {
            radius: f64::NAN,
            ..swarm(2, Layout::default())
        },
        Task::Hover
    ));
    assert!(!bad(swarm(2, Layout::swap()), Task::Hover));
}

#[test]
fn random_starts_do_not_overlap() {
    let m = 8;
    let cfg = EnvConfig {
        task: Task::Hover,
        init: InitConfig {
            randomize: true,
            position: 0.6,
            ..InitConfig::default()
        },
        swarm: swarm(m, Layout::swap()),
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, 64 * m).unwrap();
    env.seed(&(0..64 * m as u64).collect::<Vec<_>>()).unwrap();
    env.reset(None).unwrap();
    assert!(env.costs().chunks(NCOST).all(|c| c[COST_CLEARANCE] >= 0.0));
}

#[test]
fn a_copy_and_the_parallel_path_step_alike() {
    let m = 4;
    let cfg = EnvConfig {
        init: random_init(),
        autoreset: AutoresetMode::SameStep,
        max_episode_steps: Some(30),
        swarm: SwarmConfig {
            neighbours: 3,
            ..swarm(m, Layout::default())
        },
        ..EnvConfig::default()
    };
    let n = 8 * m;
    let mut seq = BatchEnv::new(cfg.clone(), n).unwrap();
    let mut par = BatchEnv::new(
        EnvConfig {
            parallel_threshold: 1,
            ..cfg
        },
        n,
    )
    .unwrap();
    seq.seed(&(0..n as u64).collect::<Vec<_>>()).unwrap();
    par.seed(&(0..n as u64).collect::<Vec<_>>()).unwrap();
    seq.reset(None).unwrap();
    par.reset(None).unwrap();
    for k in 0..20 {
        seq.step(&actions(k, n)).unwrap();
        par.step(&actions(k, n)).unwrap();
    }
    let bytes = postcard::to_allocvec(&seq).unwrap();
    let mut copy: BatchEnv = postcard::from_bytes(&bytes).unwrap();
    for k in 20..70 {
        for env in [&mut seq, &mut par, &mut copy] {
            env.step(&actions(k, n)).unwrap();
        }
        assert_eq!(seq.observations(), par.observations(), "step {k}");
        assert_eq!(seq.observations(), copy.observations(), "step {k}");
        assert_eq!(seq.final_observations(), par.final_observations());
        assert_eq!(seq.rewards(), copy.rewards());
    }
}
