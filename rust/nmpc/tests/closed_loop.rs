//! Closed-loop scenario tests of both presets (run in release: `cargo test --release`).

mod common;

use common::{assert_inputs_ok, describe, run, scenarios};
use quadnmpc_nmpc::NmpcSettings;
use quadnmpc_plant::Disturbance;
use quadnmpc_plant::Reference;

#[test]
fn paper_preset_stays_in_bounds_and_tracks_coarsely() {
    for (name, r, d) in scenarios() {
        let res = run(&NmpcSettings::paper(), &r, &d);
        assert_inputs_ok(&res);
        assert!(
            res.info.iter().all(|i| !i.fallback),
            "{name}: fallback used"
        );
        let m = res.metrics();
        eprintln!("paper {}", describe(name, &m));
        // The seed's formulation cannot reach its printed 0.05 m (see ABLATION.md); it does
        // stay within a few decimetres of the reference.
        assert!(m.max_error_after_settling_m < 0.5, "{name}: {m:?}");
    }
}

#[test]
fn tuned_preset_meets_tracking_targets() {
    for (name, r, d) in scenarios() {
        let res = run(&NmpcSettings::tuned(), &r, &d);
        assert_inputs_ok(&res);
        assert!(
            res.info.iter().all(|i| !i.fallback),
            "{name}: fallback used"
        );
        let m = res.metrics();
        eprintln!("tuned {}", describe(name, &m));
        let bound = if name == "spiral" { 0.02 } else { 0.03 };
        assert!(m.max_error_after_settling_m <= bound, "{name}: {m:?}");
        assert!(m.settling_time_s.is_some_and(|t| t <= 3.0), "{name}: {m:?}");
        if d.onset().is_some() {
            // Offset-free: back under 3 cm within 2.5 s and no steady-state error.
            assert!(m.recovery_time_s.is_some_and(|t| t <= 2.5), "{name}: {m:?}");
            assert!(m.final_error_m < 0.01, "{name}: {m:?}");
        }
    }
}

#[test]
fn offset_free_rejects_steady_wind() {
    use nalgebra::Vector3;
    use quadnmpc_plant::Wrench;
    let wind = Disturbance::constant(Wrench::from_force(Vector3::new(2.0, -1.5, 1.0)));
    let res = run(&NmpcSettings::tuned(), &Reference::Figure8, &wind);
    assert_inputs_ok(&res);
    let m = res.metrics();
    eprintln!("tuned wind {}", describe("figure8+wind", &m));
    // After the initial transient the error is that of the nominal run: no offset.
    let late = |r: &quadnmpc_plant::sim::SimResult| {
        r.position_errors()
            .iter()
            .zip(&r.t)
            .filter(|(_, t)| **t >= 5.0)
            .fold(0.0f64, |a, (e, _)| a.max(*e))
    };
    assert!(late(&res) < 0.005, "late error {}", late(&res));
    assert!(m.final_error_m < 1e-3, "{m:?}");

    let mut no_est = NmpcSettings::tuned();
    no_est.estimator.enabled = false;
    let res2 = run(&no_est, &Reference::Figure8, &wind);
    assert!(
        late(&res2) > 5.0 * late(&res),
        "{} vs {}",
        late(&res2),
        late(&res)
    );
}

#[test]
fn rti_within_5mm_of_full_sqp_on_figure8() {
    let d = Disturbance::none();
    let full = run(&NmpcSettings::tuned(), &Reference::Figure8, &d).metrics();
    let rti = run(&NmpcSettings::tuned().rti(), &Reference::Figure8, &d).metrics();
    eprintln!("{}\n{}", describe("full", &full), describe("rti", &rti));
    let diff = (full.max_error_after_settling_m - rti.max_error_after_settling_m).abs();
    assert!(diff <= 0.005, "full {full:?} rti {rti:?}");
    let diff_rms = (full.rms_error_m - rti.rms_error_m).abs();
    assert!(diff_rms <= 0.005, "full {full:?} rti {rti:?}");
}

#[test]
fn warm_start_reduces_iterations() {
    let d = Disturbance::none();
    let warm = run(&NmpcSettings::tuned(), &Reference::Figure8, &d);
    let mut cold_s = NmpcSettings::tuned();
    cold_s.warm_start = false;
    let cold = run(&cold_s, &Reference::Figure8, &d);
    let it = |r: &quadnmpc_plant::sim::SimResult| r.info.iter().map(|i| i.iterations).sum::<u32>();
    eprintln!("sqp iterations: warm {} cold {}", it(&warm), it(&cold));
    assert!(
        it(&warm) * 10 < it(&cold) * 8,
        "warm {} cold {}",
        it(&warm),
        it(&cold)
    );
}

#[test]
fn soft_constraints_bind_without_infeasibility() {
    let mut s = NmpcSettings::tuned();
    s.soft.tilt_max = Some(0.1);
    s.soft.input_rate_max = Some(50.0); // |ΔU| ≤ 5 per step
    s.soft.altitude_min = Some(0.5);
    let res = run(&s, &Reference::Figure8, &Disturbance::none());
    assert_inputs_ok(&res);
    assert!(res.info.iter().all(|i| !i.fallback));
    // Tilt: the figure-8 alone would need ≈0.2 rad; the exact ℓ1 penalty keeps it near 0.1.
    let tilt = res.states[30..]
        .iter()
        .fold(0.0f64, |a, x| a.max(x[3].abs()).max(x[4].abs()));
    assert!(tilt <= 0.1 + 0.02, "max tilt {tilt}");
    // Input rate after the first step (U(−1) is hover at the start).
    let rate = res.inputs[1..]
        .iter()
        .zip(&res.inputs[..res.inputs.len() - 1])
        .fold(0.0f64, |a, (u1, u0)| a.max((u1 - u0).amax()));
    assert!(rate <= 5.0 + 0.5, "max input step {rate}");
    // Altitude floor from t = 3 s (the vehicle starts at z = 0 below the floor).
    let zmin = res.states[30..]
        .iter()
        .fold(f64::INFINITY, |a, x| a.min(x[2]));
    assert!(zmin >= 0.5 - 0.02, "min altitude {zmin}");
}
