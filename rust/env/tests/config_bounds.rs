//! `EnvConfig::validate` at the edges of every range it checks: the bound itself is accepted
//! where the documented range is closed and refused where it is open, and the value just past it
//! is refused with the name of the setting (found by `make mutants`: the tests elsewhere use
//! values well inside or well outside the ranges, so `<` and `<=` were interchangeable there).

use quadnmpc_env::{EnvConfig, EnvError, GustConfig, MAX_EPISODE_STEPS_LIMIT};

fn check(what: &str, edit: impl FnOnce(&mut EnvConfig)) -> Result<(), &'static str> {
    let mut cfg = EnvConfig::default();
    edit(&mut cfg);
    match cfg.validate() {
        Ok(()) => Ok(()),
        Err(EnvError::InvalidConfig { name, .. }) => Err(name),
        Err(e) => panic!("{what}: unexpected error {e:?}"),
    }
}

fn accepted(what: &str, edit: impl FnOnce(&mut EnvConfig)) {
    assert_eq!(check(what, edit), Ok(()), "{what} should be accepted");
}

fn refused(what: &str, name: &str, edit: impl FnOnce(&mut EnvConfig)) {
    assert_eq!(
        check(what, edit),
        Err(name),
        "{what} should be refused as `{name}`"
    );
}

/// The next representable value above `x`.
fn up(x: f64) -> f64 {
    f64::from_bits(x.to_bits() + 1)
}

#[test]
fn default_is_valid() {
    accepted("default", |_| {});
}

#[test]
fn dt_is_in_zero_to_ten_seconds() {
    accepted("dt = 10", |c| c.dt = 10.0);
    refused("dt just above 10", "dt", |c| c.dt = up(10.0));
    refused("dt = 0", "dt", |c| c.dt = 0.0);
}

#[test]
fn max_episode_steps_is_in_one_to_1e8() {
    accepted("1 step", |c| c.max_episode_steps = Some(1));
    accepted("1e8 steps", |c| {
        c.max_episode_steps = Some(MAX_EPISODE_STEPS_LIMIT)
    });
    refused("1e8 + 1 steps", "max_episode_steps", |c| {
        c.max_episode_steps = Some(MAX_EPISODE_STEPS_LIMIT + 1)
    });
    refused("0 steps", "max_episode_steps", |c| {
        c.max_episode_steps = Some(0)
    });
}

#[test]
fn substeps_are_in_one_to_10000() {
    accepted("1 substep", |c| c.substeps = 1);
    accepted("10000 substeps", |c| c.substeps = 10_000);
    refused("10001 substeps", "substeps", |c| c.substeps = 10_001);
    refused("0 substeps", "substeps", |c| c.substeps = 0);
}

#[test]
fn lookahead_is_at_most_100_with_a_positive_stride() {
    accepted("lookahead 100", |c| c.lookahead = 100);
    refused("lookahead 101", "lookahead", |c| c.lookahead = 101);
    accepted("stride 1", |c| c.lookahead_stride = 1);
    refused("stride 0", "lookahead", |c| c.lookahead_stride = 0);
}

#[test]
fn input_bounds_must_bracket_hover_strictly() {
    let hover = EnvConfig::default().hover_input();
    refused("u_min = hover", "u_min/u_max", |c| c.u_min = hover);
    refused("u_max = hover", "u_min/u_max", |c| c.u_max = hover);
    accepted("u_min just below hover", |c| {
        c.u_min = hover * (1.0 - 1e-12)
    });
    accepted("u_max just above hover", |c| {
        c.u_max = hover * (1.0 + 1e-12)
    });
}

#[test]
fn reward_weights_may_be_zero_but_not_negative() {
    accepted("zero weights", |c| {
        c.reward.q_position = [0.0; 3];
        c.reward.q_attitude = [0.0; 3];
        c.reward.r_input = 0.0;
        c.reward.scale = 0.0;
    });
    refused("negative r_input", "reward", |c| c.reward.r_input = -1e-300);
    refused("negative scale", "reward", |c| c.reward.scale = -1e-300);
    refused("infinite q_attitude", "reward", |c| {
        c.reward.q_attitude[2] = f64::INFINITY
    });
    accepted("negative termination penalty", |c| {
        c.reward.termination_penalty = -1.0
    });
    refused("NaN penalty", "reward.termination_penalty", |c| {
        c.reward.termination_penalty = f64::NAN
    });
}

#[test]
fn max_tilt_is_in_zero_to_pi() {
    accepted("max_tilt = π", |c| {
        c.termination.max_tilt = std::f64::consts::PI
    });
    refused("max_tilt just above π", "termination.max_tilt", |c| {
        c.termination.max_tilt = up(std::f64::consts::PI)
    });
    refused("max_tilt = 0", "termination.max_tilt", |c| {
        c.termination.max_tilt = 0.0
    });
    accepted("max_tilt tiny", |c| {
        c.termination.max_tilt = f64::MIN_POSITIVE
    });
}

#[test]
fn max_position_error_is_positive_and_may_be_infinite() {
    accepted("infinite", |c| {
        c.termination.max_position_error = f64::INFINITY
    });
    accepted("tiny", |c| {
        c.termination.max_position_error = f64::MIN_POSITIVE
    });
    refused("zero", "termination.max_position_error", |c| {
        c.termination.max_position_error = 0.0
    });
    refused("NaN", "termination.max_position_error", |c| {
        c.termination.max_position_error = f64::NAN
    });
}

#[test]
fn init_half_widths_may_be_zero_but_not_negative() {
    accepted("zero widths", |c| {
        c.init.position = 0.0;
        c.init.attitude = 0.0;
        c.init.velocity = 0.0;
        c.init.rates = 0.0;
    });
    refused("negative rates width", "init", |c| c.init.rates = -1e-300);
    refused("infinite velocity width", "init", |c| {
        c.init.velocity = f64::INFINITY
    });
}

#[test]
fn seed_start_probability_is_in_zero_to_one() {
    accepted("p = 0", |c| c.init.seed_start_probability = 0.0);
    accepted("p = 1", |c| c.init.seed_start_probability = 1.0);
    let name = "init.seed_start_probability";
    refused("p just above 1", name, |c| {
        c.init.seed_start_probability = up(1.0)
    });
    refused("p below 0", name, |c| {
        c.init.seed_start_probability = -1e-300
    });
    refused("NaN", name, |c| c.init.seed_start_probability = f64::NAN);
}

#[test]
fn step_disturbance_must_be_finite() {
    accepted("finite step", |c| {
        c.disturbance.step = Some((0.0, [1.0, -1.0, 0.0]))
    });
    refused("infinite time", "disturbance.step", |c| {
        c.disturbance.step = Some((f64::INFINITY, [0.0; 3]))
    });
    refused("NaN force", "disturbance.step", |c| {
        c.disturbance.step = Some((1.0, [0.0, f64::NAN, 0.0]))
    });
}

#[test]
fn wind_range_is_a_closed_range_from_zero() {
    accepted("[0, 0]", |c| c.disturbance.wind = Some((0.0, 0.0)));
    accepted("[1, 1]", |c| c.disturbance.wind = Some((1.0, 1.0)));
    refused("lo > hi", "disturbance.wind", |c| {
        c.disturbance.wind = Some((up(1.0), 1.0))
    });
    refused("lo < 0", "disturbance.wind", |c| {
        c.disturbance.wind = Some((-1e-300, 1.0))
    });
    refused("hi infinite", "disturbance.wind", |c| {
        c.disturbance.wind = Some((0.0, f64::INFINITY))
    });
}

#[test]
fn gusts_edges() {
    let g = GustConfig::default();
    let with = |g: GustConfig| move |c: &mut EnvConfig| c.disturbance.gusts = Some(g);
    accepted("defaults", with(g));
    accepted(
        "max_force 0",
        with(GustConfig {
            max_force: 0.0,
            ..g
        }),
    );
    refused(
        "max_force < 0",
        "disturbance.gusts",
        with(GustConfig {
            max_force: -1e-300,
            ..g
        }),
    );
    // min_duration >= min(dt, 0.05): dt = 0.1 by default, so the floor is 0.05.
    accepted(
        "min_duration = 0.05",
        with(GustConfig {
            min_duration: 0.05,
            ..g
        }),
    );
    refused(
        "min_duration below 0.05",
        "disturbance.gusts",
        with(GustConfig {
            min_duration: 0.049_999_999,
            ..g
        }),
    );
    accepted(
        "max_duration = min_duration",
        with(GustConfig {
            min_duration: 0.7,
            max_duration: 0.7,
            ..g
        }),
    );
    refused(
        "max_duration < min_duration",
        "disturbance.gusts",
        with(GustConfig {
            min_duration: up(0.7),
            max_duration: 0.7,
            ..g
        }),
    );
    accepted(
        "calm 0",
        with(GustConfig {
            calm_probability: 0.0,
            ..g
        }),
    );
    accepted(
        "calm 1",
        with(GustConfig {
            calm_probability: 1.0,
            ..g
        }),
    );
    refused(
        "calm > 1",
        "disturbance.gusts",
        with(GustConfig {
            calm_probability: up(1.0),
            ..g
        }),
    );
}

#[test]
fn domain_randomization_ranges() {
    accepted("mass [0.5, 0.5]", |c| c.randomization.mass = (0.5, 0.5));
    refused("mass from 0", "randomization.mass", |c| {
        c.randomization.mass = (0.0, 1.0)
    });
    refused("inertia from 0", "randomization.inertia", |c| {
        c.randomization.inertia = (0.0, 1.0)
    });
    refused("thrust from 0", "randomization.thrust_coeff", |c| {
        c.randomization.thrust_coeff = (0.0, 1.0)
    });
    accepted("drag from 0", |c| c.randomization.drag_coeff = (0.0, 1.0));
    refused("drag below 0", "randomization.drag_coeff", |c| {
        c.randomization.drag_coeff = (-1e-300, 1.0)
    });
    refused("mass lo > hi", "randomization.mass", |c| {
        c.randomization.mass = (1.1, 1.0)
    });
}

#[test]
fn parallel_threshold_is_positive() {
    accepted("1", |c| c.parallel_threshold = 1);
    refused("0", "parallel_threshold", |c| c.parallel_threshold = 0);
}

#[test]
fn gust_schedule_capacity_is_bounded() {
    // Without a limit the horizon is 300 control periods (30 s at dt = 0.1).
    let mut c = EnvConfig {
        max_episode_steps: None,
        ..EnvConfig::default()
    };
    assert_eq!(c.gust_horizon(), 300.0 * 0.1);
    assert_eq!(c.gust_capacity(), 0);
    c.disturbance.gusts = Some(GustConfig {
        min_duration: 0.5,
        ..GustConfig::default()
    });
    assert_eq!(c.gust_capacity(), 60 + 2);
    c.max_episode_steps = Some(MAX_EPISODE_STEPS_LIMIT);
    c.dt = 1.0;
    c.disturbance.gusts = Some(GustConfig {
        min_duration: 0.05,
        max_duration: 0.05,
        ..GustConfig::default()
    });
    assert_eq!(
        c.validate(),
        Err(EnvError::InvalidConfig {
            name: "disturbance.gusts.min_duration",
            value: format!("{:?}", c.gust_capacity()),
            reason: "the episode would need more than 1e6 gust segments per env",
        })
    );
}

#[test]
fn remaining_steps_for_the_termination_penalty() {
    let mut c = EnvConfig {
        max_episode_steps: Some(10),
        ..EnvConfig::default()
    };
    assert_eq!(c.remaining_steps(3), 7);
    assert_eq!(c.remaining_steps(10), 1);
    assert_eq!(c.remaining_steps(12), 1);
    c.max_episode_steps = None;
    assert_eq!(c.remaining_steps(3), 1);
}

#[test]
fn exactly_1e6_gust_segments_are_allowed() {
    // capacity = ceil(horizon / min_duration) + 2, horizon = steps · dt.
    let at = |steps: u32| {
        move |c: &mut EnvConfig| {
            c.dt = 1.0;
            c.max_episode_steps = Some(steps);
            c.disturbance.gusts = Some(GustConfig {
                min_duration: 1.0,
                max_duration: 1.0,
                ..GustConfig::default()
            });
        }
    };
    let mut c = EnvConfig::default();
    at(999_998)(&mut c);
    assert_eq!(c.gust_capacity(), 1_000_000);
    accepted("1e6 segments", at(999_998));
    refused(
        "1e6 + 1 segments",
        "disturbance.gusts.min_duration",
        at(999_999),
    );
}
