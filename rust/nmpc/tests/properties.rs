//! Property tests: for arbitrary (also wild) states, times and references, every solve returns a
//! finite input within the bounds and consistent plan lengths, without panicking.

use nalgebra::Vector3;
use proptest::prelude::*;
use quadnmpc_nmpc::{Nmpc, NmpcSettings, ReferenceWindow};
use quadnmpc_plant::{QuadParams, Reference, State};

fn state_strategy() -> impl Strategy<Value = State> {
    prop::collection::vec(-50.0f64..50.0, 12).prop_map(|v| State::from_column_slice(&v))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn input_always_finite_and_in_bounds(
        x in state_strategy(),
        t in -100.0f64..100.0,
        target in prop::collection::vec(-1e4f64..1e4, 3),
        preset in 0usize..3,
    ) {
        let s = match preset {
            0 => NmpcSettings::paper(),
            1 => NmpcSettings::tuned(),
            _ => NmpcSettings::tuned().rti(),
        };
        let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
        let r = Reference::hover(Vector3::new(target[0], target[1], target[2]), 0.0);
        for (k, window) in [ReferenceWindow::Trajectory(&Reference::Figure8),
                            ReferenceWindow::Trajectory(&r)].into_iter().enumerate() {
            let sol = c.solve(&x, t + 0.1 * k as f64, window);
            prop_assert!(sol.u.iter().all(|v| v.is_finite() && (0.0..=100.0).contains(v)));
            prop_assert_eq!(sol.x_pred.len(), 19);
            prop_assert_eq!(sol.u_pred.len(), 18);
        }
    }
}
