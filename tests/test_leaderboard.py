"""``quadnmpc eval``: a learned policy is flown on the benchmark's plant with the observation its
env would give, and the leaderboard has every row."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from quadnmpc import Plant, QuadParams, Reference, simulate  # noqa: E402
from quadnmpc.cli import main  # noqa: E402
from quadnmpc.envs import V1_KWARGS, QuadEnv  # noqa: E402
from quadnmpc.learn.imitate import _Normalizer, new_policy  # noqa: E402
from quadnmpc.learn.leaderboard import LearnedController, random_starts  # noqa: E402
from quadnmpc.learn.train import TrainedPolicy, save  # noqa: E402

SETTINGS = {"task": "figure8", **V1_KWARGS, "action_scale": 1.0}


@pytest.fixture(scope="module")
def policy():
    model = new_policy("figure8", SETTINGS, seed=2)
    obs = np.random.default_rng(0).normal(0, 1, (100, 27))
    return TrainedPolicy(model, _Normalizer(obs).rms, 10.0, 1e-8, SETTINGS,
                         {"algo": "ppo", "task": "figure8"})  # fmt: skip


def _env_states(policy, env, steps=20):
    """The true states of up to ``steps`` steps of ``env`` flown by ``policy`` (the Rust
    forward the controller flies: SB3's predict to float32 rounding)."""
    obs, info = env.reset(seed=0)
    states = [info["state"]]
    act = policy.to_mlp()
    for _ in range(steps):
        obs, _, term, _, info = env.step(act(obs))
        states.append(info["state"])
        if term:
            break
    return np.array(states)


def test_simulate_flies_a_learned_policy_as_its_env_does(policy):
    # The env's plant integrates with 4 RK4 substeps: give simulate the same plant.
    result = simulate(LearnedController(policy, "figure8"), "figure8", duration=2.0,
                      plant=Plant(substeps=4))  # fmt: skip
    env = QuadEnv(**{**SETTINGS, "randomize_init": False})
    states = _env_states(policy, env)
    n = len(states)
    np.testing.assert_allclose(np.asarray(result.states)[:n], states, atol=1e-9)


def test_a_robust_policy_is_flown_with_its_history_and_without_its_training_noise():
    """A policy trained with ``history``, noise, gusts and randomised plants: ``simulate`` flies
    it as its env without those would (the scenario's plant, forces and noise are
    ``simulate``'s), with the history of the states ``simulate`` gives it."""
    settings = {**SETTINGS, "history": 2, "measurement_noise": 0.05,
                "gusts": {"max_force": 3.0}, "domain_randomization": {"mass": (0.8, 1.2)}}
    model = new_policy("figure8", settings, seed=4)
    obs = np.random.default_rng(1).normal(0, 1, (100, 27 + 32))
    robust = TrainedPolicy(model, _Normalizer(obs).rms, 10.0, 1e-8, settings,
                           {"algo": "ppo", "task": "figure8"})  # fmt: skip
    result = simulate(LearnedController(robust, "figure8"), "figure8", duration=2.0,
                      plant=Plant(substeps=4))  # fmt: skip
    env = QuadEnv(**{**SETTINGS, "history": 2, "randomize_init": False})
    states = _env_states(robust, env)
    n = len(states)
    np.testing.assert_allclose(np.asarray(result.states)[:n], states, atol=1e-9)


def test_a_policy_that_observes_the_estimate_sees_the_force_simulate_applies():
    """A policy with ``estimator=True`` flown by ``simulate`` under a force step: its controller
    steps its own (undisturbed) env model and then sets the true state, and its estimate is the
    one its env under the same step computes, so the flights agree."""
    from quadnmpc import Disturbance

    settings = {**SETTINGS, "estimator": True}
    model = new_policy("figure8", settings, seed=5)
    obs = np.random.default_rng(2).normal(0, 1, (100, 27 + 10))
    observing = TrainedPolicy(model, _Normalizer(obs).rms, 10.0, 1e-8, settings,
                              {"algo": "ppo", "task": "figure8"})  # fmt: skip
    result = simulate(LearnedController(observing, "figure8"), "figure8",
                      disturbance=Disturbance.seed_step(t_start=0.5), duration=2.0,
                      plant=Plant(substeps=4))  # fmt: skip
    env = QuadEnv(**{**settings, "randomize_init": False,
                     "step_disturbance": (0.5, [5.0, 0.0, 0.0])})  # fmt: skip
    states = _env_states(observing, env)
    n = len(states)
    assert n > 10
    np.testing.assert_allclose(np.asarray(result.states)[:n], states, atol=1e-9)


def test_a_learned_policy_flies_the_reference_simulate_gives_it(policy):
    from quadnmpc.learn.suite import helix

    ref = helix()
    # Built for the figure-8, flown on the helix: it sees the helix, as its env would.
    result = simulate(LearnedController(policy, "figure8"), ref, duration=2.0,
                      plant=Plant(substeps=4))  # fmt: skip
    env = QuadEnv(**{**SETTINGS, "task": ref, "randomize_init": False})
    states = _env_states(policy, env)
    n = len(states)
    np.testing.assert_allclose(np.asarray(result.states)[:n], states, atol=1e-9)
    on_f8 = simulate(LearnedController(policy, "figure8"), "figure8", duration=2.0,
                     plant=Plant(substeps=4))  # fmt: skip
    assert not np.allclose(np.asarray(on_f8.states)[:n], states)
    # One controller flown twice on the same Reference object: the second run starts afresh.
    ctrl = LearnedController(policy, "figure8")
    first = simulate(ctrl, ref, duration=2.0, plant=Plant(substeps=4))
    again = simulate(ctrl, ref, duration=2.0, plant=Plant(substeps=4))
    np.testing.assert_array_equal(np.asarray(first.states), np.asarray(again.states))


def test_a_learned_controller_starts_a_new_run_on_a_new_reference_or_when_the_clock_goes_back(
    policy,
):
    from quadnmpc.learn.suite import helix

    ctrl = LearnedController(policy, "figure8")
    assert ctrl.policy is policy
    a, b = Reference.figure8(), helix()
    s = np.zeros(12)
    s[:3] = (0.2, -0.1, 0.9)
    u0 = ctrl(0.0, s, a)
    assert ctrl(0.0, s, a) == u0  # the same time again: a new run, from the env's start
    ctrl(0.1, s, a)
    later = ctrl(0.2, s, a)  # the env's clock went on: the reference 0.2 s later
    assert later != u0
    fresh = LearnedController(policy, "figure8")
    assert ctrl(0.3, s, b) == fresh(0.0, s, b)  # another reference: a new run on it


def test_batched_costs_are_seconds_per_action(policy, tmp_path):
    """Units, not speed: one batched call divided by its actions (generous bounds: a busy
    host is slow, but not 100x; a cost that is a total, or a clock reading, is far outside)."""
    from quadnmpc.learn.leaderboard import batched_cost, trajectory_cost

    run = tmp_path / "learned"
    save(policy, run)
    states = random_starts("figure8", 16, seed=3)
    times = np.zeros(16)
    nmpc = batched_cost("nmpc-tuned", states, times, "figure8")
    assert 1e-6 < nmpc < 0.05
    pid = batched_cost("pid", states, times, "figure8")
    assert 1e-9 < pid < 1e-4
    learned = batched_cost(str(run), states, times, "figure8")
    assert 1e-9 < learned < 1e-3
    warm = trajectory_cost("nmpc-tuned", states, 0.1 * np.arange(16), "figure8")
    assert 1e-6 < warm < 0.05
    assert trajectory_cost("pid", states, times, "figure8") is None


def test_every_flight_of_the_leaderboard_is_the_one_it_reports(monkeypatch):
    """The suite's flights last ``duration`` on the scenario's reference (a held-out one is
    recorded as flown on samples); the random-start flights start from ``random_starts``
    of the given seed, on the nominal plant."""
    import quadnmpc.learn.leaderboard as lb
    from quadnmpc.learn.suite import cases

    calls = []
    real = lb.simulate

    def spy(ctrl, ref, **kwargs):
        calls.append((ref, kwargs))
        return real(ctrl, ref, **kwargs)

    monkeypatch.setattr(lb, "simulate", spy)
    out = lb.evaluate_policies(["pid"], starts=2, duration=3.0, seed=7, suite="full",
                               progress=False)  # fmt: skip
    full = cases("full")
    suite_calls, start_calls = calls[: len(full)], calls[len(full):]
    assert all(kw["duration"] == 3.0 for _, kw in calls)
    for (name, case), rec in zip(full.items(), out["records"], strict=True):
        assert rec["scenario"] == name
        assert rec["task"] == (case.task if case.reference is None else "samples")
    for (ref, _), name in zip(suite_calls, full, strict=True):
        if full[name].reference is None:
            assert ref == full[name].task
    assert [ref for ref, _ in start_calls] == ["figure8"] * 2 + ["spiral"] * 2
    for i, (ref, kw) in enumerate(start_calls):
        want = lb.random_starts(ref, 2, 7)[i % 2]
        np.testing.assert_array_equal(kw["initial_state"], want)
        assert isinstance(kw["plant"], Plant) and kw["plant"].params == QuadParams()
    assert [r["starts"] for r in out["success"]] == [2, 2]
    assert out["suite"] == "full"
    (compute,) = out["compute"]
    control = np.asarray(out["runs"]["figure8"]["pid"].control_time)
    assert compute["latency_p50_ms"] == pytest.approx(np.percentile(control * 1e3, 50))
    assert 1e-3 < compute["batched_us_per_action"] < 100.0  # µs per action of a batched PID
    assert compute["trajectory_us_per_action"] is None
    # One random start per task is a random-start row too; none is none.
    one = lb.evaluate_policies(["pid"], starts=1, duration=2.0, progress=False)
    assert [(r["task"], r["starts"]) for r in one["success"]] == [("figure8", 1), ("spiral", 1)]
    assert lb.evaluate_policies(["pid"], starts=0, duration=2.0, progress=False)["success"] == []


def test_the_summary_counts_each_policys_own_rows_against_the_tuned_nmpc():
    from quadnmpc.learn.leaderboard import summary

    def rec(ctrl, scenario, passed, rms):
        return {"controller": ctrl, "scenario": scenario, "passed": passed, "rms_error_m": rms}

    result = {
        "records": [
            rec("nmpc-tuned", "a", True, 0.1), rec("nmpc-tuned", "b", True, 0.2),
            rec("nmpc-tuned", "c", True, 0.4),
            rec("learned", "a", True, 0.2), rec("learned", "b", False, 0.8),
            rec("learned", "c", None, None),  # not flown
        ],
        "compute": [{"policy": "learned", "latency_p50_ms": 0.02, "batched_us_per_action": 7.0}],
    }  # fmt: skip
    rows = {r["policy"]: r for r in summary(result)}
    assert list(rows) == ["nmpc-tuned", "learned"]
    assert (rows["learned"]["passed"], rows["learned"]["flown"]) == (1, 2)
    assert rows["learned"]["share_passed"] == 0.5
    assert rows["learned"]["median_rms_vs_tuned_nmpc"] == pytest.approx(3.0)  # median(2, 4)
    assert (rows["learned"]["latency_p50_ms"], rows["learned"]["batched_us_per_action"]) == (
        0.02, 7.0)  # fmt: skip
    assert rows["nmpc-tuned"]["share_passed"] == 1.0
    assert rows["nmpc-tuned"]["median_rms_vs_tuned_nmpc"] == 1.0
    assert rows["nmpc-tuned"]["latency_p50_ms"] is None


def test_the_held_out_helix_is_sampled_every_50_ms_for_40_s():
    from quadnmpc.learn.suite import helix

    ts = np.arange(0.0, 40.0 + 1e-9, 0.05)
    want = np.c_[1.5 * np.sin(0.5 * ts), 1.5 * np.cos(0.5 * ts), 1 + 0.1 * ts]
    np.testing.assert_allclose(helix().position(ts), want, atol=1e-12)
    # Held after its last sample (40 s).
    np.testing.assert_allclose(helix().position(45.0), want[-1], atol=1e-12)


def test_random_starts_lie_around_the_reference_and_repeat():
    a, b = random_starts("spiral", 20, seed=1), random_starts("spiral", 20, seed=1)
    np.testing.assert_array_equal(a, b)
    ref = np.array([0.0, 1.0, 0.0, 0, 0, 0, 1.0, 0.0, 1.0, 0, 0, 0])
    assert np.abs(a[:, :3] - ref[:3]).max() <= 0.5 and np.abs(a[:, 3:6]).max() <= 0.2
    assert np.abs(a[:, 6:9] - ref[6:9]).max() <= 0.5
    assert np.abs(a - ref).max() > 0.3  # random, not the reference itself
    # Offsets of both signs on every component, each start its own; the default seed is 0.
    off = random_starts("spiral", 200) - ref
    assert np.all(off.min(axis=0) < 0.0) and np.all(off.max(axis=0) > 0.0)
    np.testing.assert_array_equal(random_starts("spiral", 200), random_starts("spiral", 200, 0))
    assert not np.array_equal(random_starts("spiral", 20, 0), a)


class _Flight:
    """What ``_success`` reads of a ``SimResult``: 300 samples at T = 0.1 s."""

    def __init__(self, errors: np.ndarray) -> None:
        self.dt = 0.1
        self.t = np.arange(300) * 0.1
        self.position_errors = errors

    def max_error_from(self, t0: float) -> float:
        return float(np.max(self.position_errors[self.t >= t0 - 1e-9]))


@pytest.mark.parametrize(
    ("changes", "ok", "last"),
    [
        ({}, True, 0.1),  # on the threshold: within it
        ({30: 4.99}, True, 0.1),  # far off early, inside the 5 m box
        ({30: 5.0}, False, 0.1),  # at the box's edge: left it
        ({30: 5.5}, False, 0.1),
        ({199: 0.5}, True, 0.1),  # just before the last 10 s
        ({195: 0.5}, True, 0.1),
        ({200: 0.5}, False, 0.5),  # the first sample of the last 10 s
        ({250: 0.5}, False, 0.5),
        ({120: 0.5}, True, 0.1),
        ({299: 0.10001}, False, 0.10001),
        ({40: np.nan}, False, 0.1),  # a non-finite error early
        ({260: np.nan}, False, float("inf")),
    ],
)
def test_success_is_the_whole_flight_in_the_box_and_the_last_10_s_within_0_1_m(changes, ok, last):
    from quadnmpc.learn.leaderboard import SUCCESS_ERROR_M, _success

    assert SUCCESS_ERROR_M == 0.1
    e = np.full(300, 0.1)
    e[:20] = 1.0  # the start, 1 m off
    for k, v in changes.items():
        e[k] = v
    got_ok, got_last = _success(_Flight(e))
    assert got_ok is ok and got_last == pytest.approx(last)


def test_the_leaderboard_has_every_row(policy, tmp_path, capsys):
    run = tmp_path / "learned"
    save(policy, run)
    out = tmp_path / "eval.json"
    args = ["eval", str(run), "pid", "--starts", "2", "--duration", "12", "--json", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "| learned | figure8-disturbed |" in text and "| pid | spiral |" in text
    data = json.loads(out.read_text())
    assert {(r["controller"], r["scenario"]) for r in data["records"]} == {
        (p, s) for p in ("learned", "pid") for s in ("spiral", "figure8", "figure8-disturbed")
    }
    assert {(r["policy"], r["task"]) for r in data["success"]} == {
        (p, t) for p in ("learned", "pid") for t in ("figure8", "spiral")
    }
    pid = {r["policy"]: r for r in data["compute"]}["pid"]
    assert pid["batched_us_per_action"] > 0 and pid["latency_p50_ms"] >= 0
    assert pid["trajectory_us_per_action"] is None


def test_the_compute_table_measures_the_nmpc_cold_and_warm_and_says_which(tmp_path, capsys):
    """Without random starts (``--starts 0``) the leaderboard still has its flights and its
    compute rows: the NMPC's batched cost (cold ``solve_batch``) and, beside it, its cost along
    the figure-8 flight (warm ``label_trajectory``), each row saying what it measures."""
    from quadnmpc.learn.leaderboard import evaluate_policies, tables

    result = evaluate_policies(["nmpc-tuned"], starts=0, duration=6.0, progress=False)
    assert result["success"] == []
    (row,) = result["compute"]
    assert row["batched_us_per_action"] > 0 and row["trajectory_us_per_action"] > 0
    text = tables(result)
    assert "batched, cold [µs/action]" in text and "along a trajectory, warm" in text
    assert "label_trajectory" in text and "solve_batch" in text


class _LeavesAfterTheStep:
    """A planted policy: the PID, until its error passes 0.2 m after 10 s (which only the 5 N
    step does), then zero thrust: it settles, then falls out of the box after the step."""

    def __init__(self):
        from quadnmpc import Pid

        self.pid, self.gone = Pid(), False

    def __call__(self, t, x, ref):
        u = self.pid(t, x, ref)
        e = np.linalg.norm(np.asarray(x)[:3] - np.asarray(ref.position(t)))
        self.gone = self.gone or (t > 10.0 and e > 0.2)
        return [0.0] * 4 if self.gone else u


def test_a_policy_that_leaves_after_the_step_fails_the_disturbed_row(monkeypatch):
    from quadnmpc.benchmark import CONTROLLERS
    from quadnmpc.learn.leaderboard import evaluate_policies, tables

    monkeypatch.setitem(CONTROLLERS, "planted", _LeavesAfterTheStep)
    result = evaluate_policies(["planted", "pid"], starts=0, duration=25.0, progress=False)
    rows = {(r["controller"], r["scenario"]): r for r in result["records"]}
    gone = rows["planted", "figure8-disturbed"]
    # The seed's window (before the step) says settled; the whole flight says otherwise.
    assert gone["settled"] and gone["max_error_after_settling_m"] < 0.05
    assert not gone["passed"] and not gone["settled_at_end"]
    assert gone["left_box_time_s"] > 15.0 and "left the 5 m box" in gone["why"]
    assert gone["max_error_after_final_settling_m"] > 5.0
    assert rows["planted", "figure8"]["passed"], rows["planted", "figure8"]["why"]
    assert rows["pid", "figure8-disturbed"]["passed"]
    assert rows["pid", "figure8-disturbed"]["recovery_time_s"] is not None
    md = tables(result)
    line = next(x for x in md.splitlines() if x.startswith("| planted | figure8-disturbed"))
    assert "**no** (left the 5 m box at" in line and "| no |" in line


def test_the_suite_references_are_smooth_flyable_and_reproducible():
    from quadnmpc.learn.suite import NOISE_SIGMA, SUITES, cases, helix, random_reference

    t = np.linspace(0.0, 30.0, 601)
    a, b = random_reference(7), random_reference(7)
    np.testing.assert_array_equal(a.position(t), b.position(t))
    assert not np.allclose(a.position(t), random_reference(8).position(t))
    for ref, vmax in ((a, 1.5), (helix(), 0.8)):
        assert np.linalg.norm(ref.velocity(t), axis=1).max() <= vmax * 1.01
    np.testing.assert_allclose(a.position(0.0), [0.0, 0.0, 1.0], atol=1e-12)
    full = cases("full")  # built now (SUITES is built at import)
    assert set(SUITES["seed"]) <= set(full) and len(full) >= 20
    mass = full["figure8-massx1.2"].plant().params.mass
    assert mass == pytest.approx(1.2 * 2.0)
    steps = [c.disturbance().segments for n, c in full.items() if "step" in n]
    forces = {tuple(np.sign(f).astype(int)) for seg in steps for _, f in seg if np.any(f)}
    assert len(forces) == 6  # +-x, +-y, +-z
    # The plants: the named parameters scaled (the inertia: all three), the others nominal.
    base = QuadParams()
    for name, keys in (("mass", ("mass",)), ("inertia", ("ixx", "iyy", "izz")),
                       ("thrust", ("thrust_coeff",))):  # fmt: skip
        for f in (0.8, 1.2):
            got = full[f"figure8-{name}x{f}"].plant().params
            for k in ("mass", "ixx", "iyy", "izz", "thrust_coeff", "arm_length", "drag_coeff"):
                want = getattr(base, k) * (f if k in keys else 1.0)
                assert getattr(got, k) == pytest.approx(want), (name, f, k)
    assert full["hover"].task == "hover"
    assert {c.task for c in full.values()} == {"hover", "spiral", "figure8"}
    held_out = {n for n, c in full.items() if c.reference is not None}
    assert held_out == {"helix", "lemniscate-1.5x-slow", "lemniscate-fast", "random-reference"}
    np.testing.assert_array_equal(full["random-reference"].flown().position(t),
                                  random_reference().position(t))  # fmt: skip
    np.testing.assert_array_equal(full["helix"].flown().position(t), helix().position(t))
    assert full["figure8-noise"].noise == tuple(NOISE_SIGMA)
    assert all(c.task == "figure8" for n, c in full.items() if n.startswith("figure8-"))
    # The held-out lemniscates are the seed's figure-8 shape, scaled in size and in time.
    ts = np.arange(0.0, 40.0, 0.05)  # the samples the references are built from
    for name, size, rate in (("lemniscate-1.5x-slow", 1.5, 0.6), ("lemniscate-fast", 1.0, 1.3)):
        got = full[name].flown().position(ts)
        want = size * Reference.figure8().position(rate * ts)
        np.testing.assert_allclose(got[:, :2], want[:, :2], atol=1e-9)
    # Each step is the seed's 5 N along one axis, nothing on the others.
    for seg in steps:
        pushes = [np.asarray(f) for _, f in seg if np.any(f)]
        assert len(pushes) == 1 and np.count_nonzero(pushes[0]) == 1
        assert np.abs(pushes[0]).max() == 5.0
    assert {t for seg in steps for t, f in seg if np.any(f)} == {10.0, 20.0}


def test_suite_cases_are_built_afresh_and_unknown_suites_are_refused():
    from quadnmpc.learn.suite import SUITES, cases

    for name in ("seed", "full"):
        got = cases(name)
        assert list(got) == list(SUITES[name]) and got is not SUITES[name]
        assert [c.label for c in got.values()] == [c.label for c in SUITES[name].values()]
    with pytest.raises(KeyError, match="unknown suite 'bogus'"):
        cases("bogus")


def test_the_full_suite_has_a_row_per_scenario_a_summary_and_a_heatmap(policy, tmp_path):
    from quadnmpc.learn.leaderboard import evaluate_policies, heatmap, tables
    from quadnmpc.learn.suite import SUITES

    run = tmp_path / "learned"
    save(policy, run)
    result = evaluate_policies([str(run), "pid"], starts=0, duration=4.0, suite="full",
                               progress=False)  # fmt: skip
    rows = {(r["controller"], r["scenario"]): r for r in result["records"]}
    assert len(rows) == 2 * len(SUITES["full"])
    held_out = [s for s, c in SUITES["full"].items() if c.reference is not None]
    # Every policy flies every scenario, the held-out references too.
    assert held_out and all(r["passed"] is not None for r in rows.values())
    summary = {r["policy"]: r for r in result["summary"]}
    assert summary["learned"]["flown"] == len(SUITES["full"])
    assert summary["pid"]["median_rms_vs_tuned_nmpc"] is None  # no nmpc-tuned in this run
    assert "| pid |" in tables(result)
    heatmap(result, tmp_path / "hm.png")
    assert (tmp_path / "hm.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "rec,passed,why",
    [
        ({"settled_at_end": True, "left_box_time_s": None}, True, ""),
        ({"settled_at_end": False, "left_box_time_s": None}, False, "not settled at the end"),
        ({"settled_at_end": False, "left_box_time_s": None, "peak_error_after_disturbance_m": 0.4},
         False, "not back in the 0.05 m band at the end"),
        ({"settled_at_end": True, "left_box_time_s": 16.25}, False, "left the 5 m box at 16.2 s"),
        ({"settled_at_end": True, "left_box_time_s": None, "diverged": True}, False,
         "left the 5 m box"),
    ],
)  # fmt: skip
def test_the_verdict_of_a_row(rec, passed, why):
    from quadnmpc.learn.leaderboard import verdict

    assert verdict(rec) == {"passed": passed, "why": why}
