//! Property tests: the action map and the step keep their invariants for any input.

use proptest::prelude::*;
use quadnmpc_env::{ActionMode, BatchEnv, EnvConfig, Task};

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Every finite action maps into [u_min, u_max], and back onto its clipped self.
    #[test]
    fn action_map_round_trips(a in prop::array::uniform4(-3.0f32..3.0)) {
        let env = BatchEnv::new(EnvConfig::default(), 1).unwrap();
        let u = env.action_to_input(&a);
        prop_assert!(u.iter().all(|v| (0.0..=100.0).contains(v)));
        let back = env.input_to_action(&u);
        for k in 0..4 {
            prop_assert!((back[k] - a[k].clamp(-1.0, 1.0)).abs() < 1e-5);
        }
    }

    /// Observations stay finite and a terminated env keeps a finite state, whatever the actions.
    #[test]
    fn step_keeps_everything_finite(
        seed in any::<u64>(),
        raw in any::<bool>(),
        actions in prop::collection::vec(prop::array::uniform4(-2.0f32..2.0), 1..40),
    ) {
        let mut cfg = EnvConfig { task: Task::Spiral, ..EnvConfig::default() };
        cfg.init.randomize = true;
        if raw {
            cfg.action_mode = ActionMode::Raw;
        }
        let mut env = BatchEnv::new(cfg, 1).unwrap();
        env.seed(&[seed]).unwrap();
        env.reset(None).unwrap();
        for a in &actions {
            let a = if raw { a.map(|v| (v + 2.0) * 25.0) } else { *a };
            env.step(&a).unwrap();
            prop_assert!(env.observations().iter().all(|v| v.is_finite()));
            prop_assert!(env.states().iter().all(|v| v.is_finite()));
            prop_assert!(env.rewards()[0].is_finite() && env.rewards()[0] <= 0.0);
            if env.terminated()[0] {
                break;
            }
        }
    }
}
