//! `EnvConfig::estimator`: a disturbance observer per env whose estimate ends each row.
#![allow(clippy::needless_range_loop)] // component loops over several arrays at once

use nalgebra::Vector3;
use quadnmpc_env::{
    ActionMode, AutoresetMode, BatchEnv, DisturbanceConfig, EnvConfig, EnvError, InitConfig,
    ESTIMATE_BLOCK, HISTORY_BLOCK,
};
use quadnmpc_nmpc::estimator::DisturbanceEstimator;
use quadnmpc_nmpc::{EstimatorSettings, NmpcSettings};
use quadnmpc_plant::{Input, State, NX};

const FORCE: [f64; 3] = [3.0, -2.0, 1.5];

fn cfg(estimator: Option<EstimatorSettings>, history: usize) -> EnvConfig {
    EnvConfig {
        history,
        estimator,
        action_mode: ActionMode::Relative,
        action_scale: 0.5,
        init: InitConfig {
            randomize: true,
            ..InitConfig::default()
        },
        disturbance: DisturbanceConfig {
            step: Some((0.5, FORCE)),
            ..DisturbanceConfig::default()
        },
        ..EnvConfig::default()
    }
}

/// A few small actions (the vehicle stays near its start).
fn action(k: usize) -> [f32; 4] {
    let a = 0.05 * ((k as f32) * 0.7).sin();
    [a, -a, 0.02, -0.01]
}

fn tuned() -> EstimatorSettings {
    NmpcSettings::tuned().estimator
}

/// The block equals a standalone observer fed the env's states and inputs with the env's
/// nominal model, the rest of the row (history included) is the row without the observer, and
/// without input gains the force estimate converges to the step's force over the mass.
#[test]
fn the_estimate_is_the_observer_run_on_the_measured_states() {
    for settings in [
        tuned(),
        EstimatorSettings {
            estimate_input_gains: false,
            estimate_torque: true,
            ..tuned()
        },
    ] {
        let (mut with, mut without) = (
            BatchEnv::new(cfg(Some(settings.clone()), 2), 1).unwrap(),
            BatchEnv::new(cfg(None, 2), 1).unwrap(),
        );
        for env in [&mut with, &mut without] {
            env.seed(&[7]).unwrap();
            env.reset(None).unwrap();
        }
        let base = without.obs_dim();
        assert_eq!(with.obs_dim(), base + ESTIMATE_BLOCK);
        assert_eq!(with.config().estimate_offset(), base);
        assert_eq!(base, 12 + 3 * 5 + 2 * HISTORY_BLOCK);
        assert!(with.observations()[base..].iter().all(|v| *v == 0.0));
        let c = with.config().clone();
        let p = c.params;
        let mut own = DisturbanceEstimator::new(settings.clone());
        let mut prev = State::from_column_slice(with.states());
        for k in 0..30 {
            with.step(&action(k)).unwrap();
            without.step(&action(k)).unwrap();
            assert_eq!(&with.observations()[..base], without.observations());
            let now = State::from_column_slice(with.states());
            let u = Input::from_column_slice(with.inputs());
            let w = own.update(&p, c.integrator, c.substeps, &prev, &u, &now, c.dt);
            prev = now;
            let gains = own.input_gains();
            let block = &with.observations()[base..];
            let inertia = [p.ixx, p.iyy, p.izz];
            for j in 0..3 {
                assert_eq!(block[j], (w.force[j] / p.mass) as f32, "step {k}");
                assert_eq!(block[3 + j], (w.torque[j] / inertia[j]) as f32);
            }
            for j in 0..4 {
                assert_eq!(block[6 + j], (gains[j] - 1.0) as f32);
            }
            if k < 4 {
                // Before the step at 0.5 s: nothing to see.
                let f = Vector3::new(block[0], block[1], block[2]);
                assert!(f.norm() < 0.05, "step {k}: {f}");
            }
        }
        if !settings.estimate_input_gains {
            let block = &with.observations()[base..];
            for j in 0..3 {
                let want = FORCE[j] / p.mass;
                assert!(
                    (block[j] as f64 - want).abs() < 1e-4,
                    "{j}: {} vs {want}",
                    block[j]
                );
            }
        }
    }
}

/// With measurement noise the observer sees what the policy sees: it is the observer run on
/// the states the observation was built from (reconstructed from the rows), not on the true
/// states.
#[test]
fn with_noise_the_observer_sees_the_measured_state() {
    let mut c = cfg(
        Some(EstimatorSettings {
            estimate_input_gains: false,
            ..tuned()
        }),
        0,
    );
    c.measurement_noise = [
        0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02,
    ];
    let mut env = BatchEnv::new(c.clone(), 1).unwrap();
    env.seed(&[3]).unwrap();
    env.reset(None).unwrap();
    let d = env.obs_dim();
    let at = c.estimate_offset();
    let measured = |env: &BatchEnv| {
        let (o, r) = (env.observations(), env.reference_states());
        let mut x = [0.0; NX];
        for k in 0..3 {
            x[k] = o[k] as f64 + r[k];
            x[3 + k] = o[3 + k] as f64;
            x[6 + k] = o[6 + k] as f64 + r[6 + k];
            x[9 + k] = o[9 + k] as f64;
        }
        State::from(x)
    };
    let p = c.params;
    let (mut on_measured, mut on_true) = (
        DisturbanceEstimator::new(c.estimator.clone().unwrap()),
        DisturbanceEstimator::new(c.estimator.clone().unwrap()),
    );
    let (mut prev_m, mut prev_t) = (measured(&env), State::from_column_slice(env.states()));
    let (mut gap_measured, mut gap_true) = (0.0f64, 0.0f64);
    for k in 0..20 {
        env.step(&action(k)).unwrap();
        let u = Input::from_column_slice(env.inputs());
        let (now_m, now_t) = (measured(&env), State::from_column_slice(env.states()));
        let wm = on_measured.update(&p, c.integrator, c.substeps, &prev_m, &u, &now_m, c.dt);
        let wt = on_true.update(&p, c.integrator, c.substeps, &prev_t, &u, &now_t, c.dt);
        (prev_m, prev_t) = (now_m, now_t);
        let got = &env.observations()[at..d];
        for j in 0..3 {
            gap_measured = gap_measured.max((got[j] as f64 - wm.force[j] / p.mass).abs());
            gap_true = gap_true.max((got[j] as f64 - wt.force[j] / p.mass).abs());
        }
    }
    // (The rows hold float32: the reconstruction is off by ~1e-7 m, i.e. ~1e-4 m/s² here.)
    assert!(gap_measured < 5e-3, "{gap_measured}");
    assert!(gap_true > 0.05, "{gap_true}");
}

/// A reset starts a fresh estimate (zeros in the row), also at a SAME_STEP autoreset; a saved
/// batch restores its observers (the next steps agree bit for bit); a state set by hand keeps
/// the estimate.
#[test]
fn resets_restore_and_set_state() {
    let mut c = cfg(Some(tuned()), 0);
    c.disturbance.step = Some((0.0, FORCE));
    c.autoreset = AutoresetMode::SameStep;
    c.max_episode_steps = Some(6);
    let mut env = BatchEnv::new(c.clone(), 2).unwrap();
    env.seed(&[1, 2]).unwrap();
    env.reset(None).unwrap();
    let (d, at) = (env.obs_dim(), c.estimate_offset());
    for k in 0..3 {
        env.step(&[action(k), action(k + 1)].concat()).unwrap();
    }
    assert!(env.observations()[at..d].iter().any(|v| *v != 0.0));
    let saved = postcard::to_allocvec(&env).unwrap();
    let mut back: BatchEnv = postcard::from_bytes(&saved).unwrap();
    for k in 3..5 {
        let a = [action(k), action(k + 1)].concat();
        env.step(&a).unwrap();
        back.step(&a).unwrap();
        assert_eq!(env.observations(), back.observations());
    }
    let kept = env.observations()[at..d].to_vec();
    let x = env.states()[..NX].to_vec();
    env.set_state(0, &x).unwrap();
    assert_eq!(&env.observations()[at..d], &kept[..]);
    // The sixth step ends both episodes: the rows are the new episodes' starts.
    env.step(&[action(5), action(6)].concat()).unwrap();
    assert!(env.truncated().iter().all(|t| *t));
    for i in 0..2 {
        let row = &env.observations()[i * d..(i + 1) * d];
        assert!(row[at..].iter().all(|v| *v == 0.0), "env {i}");
    }
    // A mask reset of env 1 only clears env 1's estimate.
    env.step(&[action(0), action(1)].concat()).unwrap();
    env.step(&[action(0), action(1)].concat()).unwrap();
    let before = env.observations()[at..d].to_vec();
    env.reset(Some(&[false, true])).unwrap();
    assert_eq!(&env.observations()[at..d], &before[..]);
    assert!(env.observations()[d + at..].iter().all(|v| *v == 0.0));
}

/// A controller flown on another plant steps the env's own (undisturbed) model and then sets
/// the true state: its estimate is the one of an env flying the true plant, bit for bit.
#[test]
fn set_state_after_a_step_retakes_the_update() {
    let (mut plant, mut model) = (
        BatchEnv::new(cfg(Some(tuned()), 1), 1).unwrap(),
        BatchEnv::new(
            EnvConfig {
                disturbance: DisturbanceConfig::default(),
                ..cfg(Some(tuned()), 1)
            },
            1,
        )
        .unwrap(),
    );
    // The same seed: the same phase and start (the model's draw no force).
    plant.seed(&[5]).unwrap();
    model.seed(&[5]).unwrap();
    plant.reset(None).unwrap();
    model.reset(None).unwrap();
    let at = plant.config().estimate_offset();
    model.set_state(0, plant.states()).unwrap();
    assert_eq!(&model.observations()[..at], &plant.observations()[..at]);
    for k in 0..25 {
        plant.step(&action(k)).unwrap();
        model.step(&action(k)).unwrap();
        model.set_state(0, plant.states()).unwrap();
        assert_eq!(model.observations(), plant.observations(), "step {k}");
    }
    assert!(plant.observations()[at] > 1.0);
}

#[test]
fn bad_settings_are_refused_by_name() {
    for (settings, name) in [
        (
            EstimatorSettings {
                gain: 0.0,
                ..tuned()
            },
            "estimator.gain",
        ),
        (
            EstimatorSettings {
                max_force: f64::NAN,
                ..tuned()
            },
            "estimator.max_force",
        ),
        (
            EstimatorSettings {
                input_gain_max: 1.0,
                ..tuned()
            },
            "estimator.input_gain_max",
        ),
    ] {
        match BatchEnv::new(cfg(Some(settings), 0), 1) {
            Err(EnvError::InvalidConfig { name: got, .. }) => assert_eq!(got, name),
            other => panic!("{name}: {other:?}"),
        }
    }
}
