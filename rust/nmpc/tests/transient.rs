//! Peak-aware weights ([`TransientWeights`]): when they switch on and off, that the OCP then has
//! their weights, that a wrench present from the start does not trigger them, that a saved
//! controller continues them bit for bit, and their validation.

use nalgebra::Vector3;
use quadnmpc_nmpc::{
    Nmpc, NmpcError, NmpcSettings, ReferenceWindow, SolveStatus, TransientWeights,
};
use quadnmpc_plant::sim::{simulate, ControlInfo, Controller, SimConfig};
use quadnmpc_plant::{Disturbance, Input, Plant, QuadParams, Reference, State, Wrench};

const DT: f64 = 0.1;
const STEP_AT: f64 = 2.0;

fn hover() -> Reference {
    Reference::hover(Vector3::new(0.0, 0.0, 1.0), 0.0)
}

fn start() -> State {
    let mut x = State::zeros();
    x[2] = 1.0;
    x
}

/// The tuned preset with the transient weights on or off.
fn tuned(transient: Option<TransientWeights>) -> NmpcSettings {
    NmpcSettings {
        transient,
        ..NmpcSettings::tuned()
    }
}

/// Fly `c` at hover for `steps` samples with `disturbance`; per sample: time, whether the
/// transient weights were on in that solve, the input, and the position error after the step.
fn fly(c: &mut Nmpc, disturbance: &Disturbance, steps: usize) -> Vec<(f64, bool, Input, f64)> {
    let (plant, r) = (Plant::default(), hover());
    let mut x = start();
    let mut out = Vec::new();
    for k in 0..steps {
        let t = k as f64 * DT;
        let sol = c.solve(&x, t, ReferenceWindow::Trajectory(&r));
        assert!(!sol.fallback, "fallback at {t}");
        let on = c.transient_weights_on();
        x = plant.step(&x, &sol.u, DT, &disturbance.wrench_at(t));
        let e = (x.fixed_rows::<3>(0) - Vector3::new(0.0, 0.0, 1.0)).norm();
        out.push((t, on, sol.u, e));
    }
    out
}

fn step_at_two_seconds() -> Disturbance {
    Disturbance::force_step(STEP_AT, Vector3::x(), 5.0).unwrap()
}

#[test]
fn the_weights_are_on_for_hold_seconds_after_each_jump_of_the_estimate() {
    let hold = 1.5;
    let tw = TransientWeights {
        hold,
        ..TransientWeights::default()
    };
    let mut c = Nmpc::new(tuned(Some(tw)), QuadParams::default()).unwrap();
    let (plant, r, d) = (Plant::default(), hover(), step_at_two_seconds());
    let mut x = start();
    let (mut prev_force, mut last_trigger) = (Vector3::zeros(), f64::NEG_INFINITY);
    let mut triggers = Vec::new();
    for k in 0..50 {
        let t = k as f64 * DT;
        let sol = c.solve(&x, t, ReferenceWindow::Trajectory(&r));
        let force = c.disturbance_estimate().force;
        // The first update is at k = 1 (the first call has no previous input); the first three
        // updates do not count.
        if k > 3 && (force - prev_force).norm() > TransientWeights::default().trigger_force {
            last_trigger = t;
            triggers.push(t);
        }
        prev_force = force;
        let expected = t >= last_trigger && t < last_trigger + hold - 1e-9;
        assert_eq!(
            c.transient_weights_on(),
            expected,
            "t = {t}, triggers {triggers:?}"
        );
        x = plant.step(&x, &sol.u, DT, &d.wrench_at(t));
    }
    // The step at 2.0 s first shows in the state measured at 2.1 s.
    assert!((triggers[0] - (STEP_AT + DT)).abs() < 1e-9, "{triggers:?}");
    // Without a disturbance they never switch on.
    let mut c = Nmpc::new(
        tuned(Some(TransientWeights::default())),
        QuadParams::default(),
    )
    .unwrap();
    assert!(fly(&mut c, &Disturbance::none(), 30).iter().all(|r| !r.1));
    // A reset switches them off.
    let mut c = Nmpc::new(
        tuned(Some(TransientWeights::default())),
        QuadParams::default(),
    )
    .unwrap();
    fly(&mut c, &step_at_two_seconds(), 25);
    assert!(c.transient_weights_on());
    c.reset();
    assert!(!c.transient_weights_on());
}

#[test]
fn the_deadline_weighs_the_stages_from_it_after_a_confirmed_trigger() {
    let tw = TransientWeights::default();
    let (deadline, hold) = (tw.deadline.unwrap(), tw.hold);
    let mut c = Nmpc::new(tuned(Some(tw)), QuadParams::default()).unwrap();
    let (plant, r, d) = (Plant::default(), hover(), step_at_two_seconds());
    let n = NmpcSettings::tuned().horizon as f64;
    // The step at 2.0 s triggers at 2.1 s and is confirmed at the update after it (2.2 s).
    let trigger = STEP_AT + DT;
    let mut x = start();
    let mut seen = 0;
    for k in 0..60 {
        let t = k as f64 * DT;
        let sol = c.solve(&x, t, ReferenceWindow::Trajectory(&r));
        // X_{k+1} is predicted at t + (k+1)·T.
        let expected = if t > trigger + 1e-9 && t < trigger + hold - 1e-9 {
            let k = ((trigger + deadline - t) / DT).round() - 1.0;
            Some(k.max(0.0)).filter(|k| *k < n).map(|k| k as usize)
        } else {
            None
        };
        assert_eq!(c.transient_deadline_stage(), expected, "t = {t}");
        seen += usize::from(expected.is_some());
        x = plant.step(&x, &sol.u, DT, &d.wrench_at(t));
    }
    assert!(seen >= 20, "{seen}");
}

#[test]
fn a_noise_spike_switches_them_on_but_never_the_deadline() {
    // One measurement with a velocity spike (the estimate jumps by ≈ 4 N), then true states
    // again: the estimate comes back, so the trigger is not confirmed.
    let mut c = Nmpc::new(
        tuned(Some(TransientWeights::default())),
        QuadParams::default(),
    )
    .unwrap();
    let (plant, r) = (Plant::default(), hover());
    let mut x = start();
    let mut on = 0;
    for k in 0..40 {
        let t = k as f64 * DT;
        let mut measured = x;
        if k == 20 {
            measured[6] += 0.3;
        }
        let sol = c.solve(&measured, t, ReferenceWindow::Trajectory(&r));
        on += usize::from(c.transient_weights_on());
        assert_eq!(c.transient_deadline_stage(), None, "t = {t}");
        x = plant.step(&x, &sol.u, DT, &Wrench::ZERO);
    }
    assert!(on > 0, "the spike did not trigger");
    // The same spike held for good (a step in the measurement) is confirmed.
    let mut c = Nmpc::new(
        tuned(Some(TransientWeights::default())),
        QuadParams::default(),
    )
    .unwrap();
    let d = step_at_two_seconds();
    let run = fly(&mut c, &d, 23);
    assert!(run.last().unwrap().1);
    assert!(c.transient_deadline_stage().is_some());
}

#[test]
fn the_deadline_ends_hold_seconds_after_its_trigger_though_a_spike_keeps_the_weights_on() {
    // The step at 2.0 s is confirmed; a measurement spike at 3.5 s triggers again (weights on
    // until 6.0 s) but is not confirmed, so the deadline still ends at 2.1 + hold = 4.6 s.
    let tw = TransientWeights::default();
    let hold = tw.hold;
    let mut c = Nmpc::new(tuned(Some(tw)), QuadParams::default()).unwrap();
    let (plant, r, d) = (Plant::default(), hover(), step_at_two_seconds());
    let mut x = start();
    let (mut late_on, mut deadline_seen) = (0, 0);
    for k in 0..62 {
        let t = k as f64 * DT;
        let mut measured = x;
        if k == 35 {
            measured[6] += 0.3;
        }
        let sol = c.solve(&measured, t, ReferenceWindow::Trajectory(&r));
        let stage = c.transient_deadline_stage();
        if t > STEP_AT + DT + hold - 1e-9 {
            assert_eq!(stage, None, "t = {t}");
            late_on += usize::from(c.transient_weights_on());
        } else {
            deadline_seen += usize::from(stage.is_some());
        }
        x = plant.step(&x, &sol.u, DT, &d.wrench_at(t));
    }
    assert!(
        late_on >= 10,
        "the spike did not keep the weights on: {late_on}"
    );
    assert!(deadline_seen >= 20, "{deadline_seen}");
}

#[test]
fn with_the_deadline_a_lighter_plant_recovers_sooner() {
    // The 5 N step at hover on a plant 0.8× the model's mass; last sample above 0.03 m.
    let last_above = |deadline| {
        let tw = TransientWeights {
            deadline,
            ..TransientWeights::default()
        };
        let mut c = Nmpc::new(tuned(Some(tw)), QuadParams::default()).unwrap();
        let mut p = QuadParams::default();
        p.mass *= 0.8;
        let plant = Plant::new(p, 8).unwrap();
        let (r, d) = (hover(), step_at_two_seconds());
        let mut x = start();
        let mut last = 0.0;
        for k in 0..60 {
            let t = k as f64 * DT;
            let sol = c.solve(&x, t, ReferenceWindow::Trajectory(&r));
            x = plant.step(&x, &sol.u, DT, &d.wrench_at(t));
            if (x.fixed_rows::<3>(0) - Vector3::new(0.0, 0.0, 1.0)).norm() > 0.03 {
                last = t + DT;
            }
        }
        last - STEP_AT
    };
    let (with, without) = (last_above(Some(1.4)), last_above(None));
    assert!(with < without - 0.15, "{with} vs {without}");
}

#[test]
fn they_lower_the_peak_or_with_the_deadline_the_recovery_after_the_step() {
    let peak_and_last_above = |transient| {
        let mut c = Nmpc::new(tuned(transient), QuadParams::default()).unwrap();
        let run = fly(&mut c, &step_at_two_seconds(), 60);
        let peak = run.iter().map(|r| r.3).fold(0.0, f64::max);
        let last_above = run
            .iter()
            .filter(|r| r.3 > 0.03)
            .map(|r| r.0)
            .fold(0.0, f64::max);
        (peak, last_above)
    };
    let (peak_off, recovery_off) = peak_and_last_above(None);
    let (peak_on, _) = peak_and_last_above(Some(TransientWeights {
        deadline: None,
        ..TransientWeights::default()
    }));
    // The deadline gives the peak's gain back for the recovery: about as high as without them.
    let (_, recovery_on) = peak_and_last_above(Some(TransientWeights::default()));
    assert!(peak_on < peak_off - 0.005, "{peak_on} vs {peak_off}");
    assert!(
        recovery_on < recovery_off,
        "{recovery_on} vs {recovery_off}"
    );
}

#[test]
fn while_on_the_ocp_has_the_transient_weights_and_before_it_is_the_presets() {
    // Without the deadline, whose stage weights no fixed weight set has (they are checked
    // against the cost Hessian in `src/sqp/tests.rs`).
    let tw = TransientWeights {
        deadline: None,
        ..TransientWeights::default()
    };
    // `b` has the transient weights as its own, `plain` the preset's; both are told the input
    // `a` applies, so all three estimate the same wrench and input gains.
    let mut fixed = tuned(None);
    fixed.q_diag = tw.q_diag;
    fixed.r_diag = tw.r_diag;
    fixed.terminal_scale = tw.terminal_scale;
    let p = QuadParams::default();
    let mut a = Nmpc::new(tuned(Some(tw)), p).unwrap();
    let mut b = Nmpc::new(fixed, p).unwrap();
    let mut plain = Nmpc::new(tuned(None), p).unwrap();
    let (plant, r, d) = (Plant::default(), hover(), step_at_two_seconds());
    let mut x = start();
    let mut compared = 0;
    for k in 0..40 {
        let t = k as f64 * DT;
        let sa = a.solve(&x, t, ReferenceWindow::Trajectory(&r));
        let sb = b.solve(&x, t, ReferenceWindow::Trajectory(&r));
        let sp = plain.solve(&x, t, ReferenceWindow::Trajectory(&r));
        if !a.transient_weights_on() && t < STEP_AT {
            assert_eq!(sa.u, sp.u, "t = {t}: off, the preset's solve bit for bit");
        }
        if a.transient_weights_on()
            && sa.status == SolveStatus::Converged
            && sb.status == SolveStatus::Converged
        {
            // Two converged solves of one OCP from different warm starts.
            let du = (sa.u - sb.u).amax();
            assert!(du <= 1e-3 * sb.u.amax().max(1.0), "t = {t}: {du}");
            assert!((sa.u - sp.u).amax() > 10.0 * du.max(1e-6), "t = {t}");
            compared += 1;
        }
        b.set_applied_input(&sa.u);
        plain.set_applied_input(&sa.u);
        x = plant.step(&x, &sa.u, DT, &d.wrench_at(t));
    }
    assert!(
        compared >= 5,
        "only {compared} converged solves with the weights on"
    );
}

#[test]
fn while_on_the_shortcut_answers_without_the_input_trust_region() {
    // Right after the seed's step the shifted plan is far from the transient weights' optimum:
    // with the trust region the box binds on most inputs and Clarabel takes the QPs (measured:
    // 60, 50, 35, … interior-point iterations per solve from 15.2 s); without it the shortcut
    // answers from the second solve on.
    let cfg = SimConfig {
        disturbance: Disturbance::seed_step(),
        ..SimConfig::default()
    };
    // Without the deadline: its heavier late stages send one QP (15.3 s) to Clarabel when
    // the shortcut's working set does not verify, which is not the trust region's doing.
    let tw = TransientWeights {
        deadline: None,
        ..TransientWeights::default()
    };
    let mut c = Nmpc::new(tuned(Some(tw)), QuadParams::default()).unwrap();
    let res = simulate(&Plant::default(), &mut c, &Reference::Figure8, &cfg).unwrap();
    let clarabel: Vec<(f64, u32)> = res
        .t
        .iter()
        .zip(&res.info)
        .filter(|(t, i)| **t > 15.15 && **t < 17.0 && i.qp_iterations > 0)
        .map(|(t, i)| (*t, i.qp_iterations))
        .collect();
    assert_eq!(clarabel, vec![]);
}

#[test]
fn a_wrench_present_from_the_start_does_not_trigger_them() {
    let wind = Disturbance::constant(Wrench::from_force(Vector3::new(6.0, -3.0, 0.0)));
    let mut c = Nmpc::new(
        tuned(Some(TransientWeights::default())),
        QuadParams::default(),
    )
    .unwrap();
    assert!(fly(&mut c, &wind, 30).iter().all(|r| !r.1));
    // The estimate's first move (0.7 of the 6.7 N) exceeds the trigger, the second (0.21 of it)
    // does not: counted, the first switches the weights on; ignoring only it is enough.
    for (ignored, expected) in [(0, true), (1, false)] {
        let eager = TransientWeights {
            ignore_first_updates: ignored,
            ..TransientWeights::default()
        };
        let mut c = Nmpc::new(tuned(Some(eager)), QuadParams::default()).unwrap();
        assert_eq!(
            fly(&mut c, &wind, 30).iter().any(|r| r.1),
            expected,
            "{ignored}"
        );
    }
}

/// Counts the samples in which the transient weights are on.
struct Counting {
    nmpc: Nmpc,
    on: usize,
    deadline: usize,
}

impl Controller for Counting {
    fn name(&self) -> String {
        "counting".into()
    }
    fn reset(&mut self) {
        Controller::reset(&mut self.nmpc);
    }
    fn control(&mut self, t: f64, x: &State, r: &Reference) -> quadnmpc_plant::Result<Input> {
        let u = self.nmpc.control(t, x, r)?;
        self.on += usize::from(self.nmpc.transient_weights_on());
        self.deadline += usize::from(self.nmpc.transient_deadline_stage().is_some());
        Ok(u)
    }
    fn last_info(&self) -> ControlInfo {
        self.nmpc.last_info()
    }
}

#[test]
fn state_noise_rarely_switches_them_on() {
    // The noise: σ = 1 cm / 0.01 rad / 2 cm/s / 0.02 rad/s (measured: on in 1.3 % of the
    // samples with the default trigger of 2.5 N, 97 % with 1 N).
    let mut noise = [0.01; 12];
    noise[6..].iter_mut().for_each(|v| *v = 0.02);
    let (mut on, mut deadline) = (0, 0);
    for seed in 0..5 {
        let cfg = SimConfig {
            measurement_noise: noise,
            noise_seed: seed,
            ..SimConfig::default()
        };
        let nmpc = Nmpc::new(
            tuned(Some(TransientWeights::default())),
            QuadParams::default(),
        );
        let mut c = Counting {
            nmpc: nmpc.unwrap(),
            on: 0,
            deadline: 0,
        };
        simulate(&Plant::default(), &mut c, &Reference::Figure8, &cfg).unwrap();
        on += c.on;
        deadline += c.deadline;
    }
    assert!(on * 20 < 5 * 300, "on in {on} of 1500 samples");
    // A noise spike comes back at the next update: it is never confirmed as a step.
    assert_eq!(deadline, 0, "on in {on} samples");
}

#[test]
fn without_the_estimator_they_are_inert() {
    let mut s = tuned(Some(TransientWeights::default()));
    s.estimator.enabled = false;
    let mut c = Nmpc::new(s, QuadParams::default()).unwrap();
    assert!(fly(&mut c, &step_at_two_seconds(), 40).iter().all(|r| !r.1));
}

#[test]
fn a_restored_controller_continues_them_bit_for_bit() {
    // With the shortcut off every QP goes to Clarabel, whose `P` the restored controller must
    // update although it was set up with the preset's weights.
    for shortcut in [true, false] {
        let mut s = tuned(Some(TransientWeights::default()));
        s.qp.unconstrained_shortcut = shortcut;
        restore_during_the_transient(s);
    }
}

fn restore_during_the_transient(settings: NmpcSettings) {
    let mut a = Nmpc::new(settings, QuadParams::default()).unwrap();
    let (plant, r, d) = (Plant::default(), hover(), step_at_two_seconds());
    let mut x = start();
    let mut b = None;
    for k in 0..50 {
        let t = k as f64 * DT;
        if k == 25 {
            assert!(a.transient_weights_on());
            let json = serde_json::to_string(&a.state()).unwrap();
            b = Some(Nmpc::from_state(serde_json::from_str(&json).unwrap()).unwrap());
        }
        let sa = a.solve(&x, t, ReferenceWindow::Trajectory(&r));
        if let Some(b) = b.as_mut() {
            let sb = b.solve(&x, t, ReferenceWindow::Trajectory(&r));
            assert_eq!(sa.u, sb.u, "t = {t}");
            assert_eq!(
                a.transient_weights_on(),
                b.transient_weights_on(),
                "t = {t}"
            );
        }
        x = plant.step(&x, &sa.u, DT, &d.wrench_at(t));
    }
    assert!(!a.transient_weights_on(), "off again after the hold");
}

#[test]
fn invalid_transient_weights_are_rejected_by_name() {
    let name_of = |s: NmpcSettings| match Nmpc::new(s, QuadParams::default()) {
        Err(NmpcError::InvalidSetting { name, .. }) => name,
        other => panic!("expected an invalid setting, got {other:?}"),
    };
    let with = |tw: TransientWeights| tuned(Some(tw));
    let d = TransientWeights::default;
    let cases = [
        (
            TransientWeights {
                trigger_force: f64::NAN,
                ..d()
            },
            "transient.trigger_force",
        ),
        (
            TransientWeights {
                trigger_force: 0.0,
                ..d()
            },
            "transient.trigger_force",
        ),
        (TransientWeights { hold: -1.0, ..d() }, "transient.hold"),
        (
            TransientWeights {
                hold: f64::INFINITY,
                ..d()
            },
            "transient.hold",
        ),
        (
            TransientWeights {
                terminal_scale: -1.0,
                ..d()
            },
            "transient.terminal_scale",
        ),
        (
            TransientWeights {
                r_diag: [0.0; 4],
                ..d()
            },
            "transient.r_diag",
        ),
    ];
    for (tw, name) in cases {
        assert_eq!(name_of(with(tw)), name);
    }
    let mut q = d();
    q.q_diag[7] = -1.0;
    assert_eq!(name_of(with(q)), "transient.q_diag");
    for v in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let tw = TransientWeights {
            deadline: Some(v),
            ..d()
        };
        assert_eq!(name_of(with(tw)), "transient.deadline");
    }
    let mut q = d();
    q.deadline_q_diag[0] = f64::NAN;
    assert_eq!(name_of(with(q)), "transient.deadline_q_diag");
}
