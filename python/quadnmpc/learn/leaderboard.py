"""Learned policies against the NMPC expert on the seed's scenarios: ``quadnmpc eval``.

``quadnmpc eval runs/dagger-figure8-tuned-0 nmpc-tuned pid --json results/eval.json`` flies every
policy with :func:`quadnmpc.simulate` on the plant the benchmark uses — the seed's spiral,
figure-8 and figure-8 with the 5 N step, from ``X(0) = 0`` — and reports the same metrics as
``quadnmpc bench`` with a verdict per row (:func:`verdict`: over the *whole* flight, so a policy
that leaves after the step can never show as settled), then over ``starts`` random initial
states (the same ones for every policy)
the success rate, and the compute per action: the single-sample latency (p50 of the per-step
control time in the figure-8 run), the batched cost (one batched call over many states, divided
by their number; for the NMPC cold solves) and, for the NMPC, the warm cost along a trajectory
(:meth:`~quadnmpc.Nmpc.label_trajectory` over the run's consecutive states). Every row is
measured in the same run.

A policy is ``nmpc-paper``, ``nmpc-tuned``, ``pid`` or a folder saved by ``quadnmpc train`` /
``quadnmpc imitate``. A learned policy sees the observation its env would give for the plant's
state and time (a one-env ``BatchEnv`` with the policy's settings computes it), and its action
goes through that env's action map.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from quadnmpc._core import Nmpc, Plant, Reference, SimResult, simulate
from quadnmpc._progress import Progress
from quadnmpc.benchmark import CONTROLLERS, record
from quadnmpc.envs._common import make_core
from quadnmpc.learn.suite import cases as suite_cases

__all__ = [
    "LearnedController",
    "controller",
    "evaluate_policies",
    "heatmap",
    "random_starts",
    "summary",
    "verdict",
]

#: The env's default start noise (``init_noise``): half-widths per block of the state.
START_NOISE = {"position": 0.5, "attitude": 0.2, "velocity": 0.5, "rates": 0.2}
#: A random start succeeds if the run stays within 5 m of the reference (the env's limit) and
#: its position error over the last 10 s stays below this [m].
SUCCESS_ERROR_M = 0.1


def verdict(rec: dict[str, Any]) -> dict[str, Any]:
    """Whether a run's record passes its scenario, and why not: it must stay in the 5 m box
    (``left_box_time_s`` none, not ``diverged``) and end settled (``settled_at_end``: below the
    0.05 m band from some time on until the end, so after a disturbance it must have come back
    into the band and stayed). Returns ``{"passed": bool, "why": str}``."""
    if rec.get("left_box_time_s") is not None or rec.get("diverged"):
        t = rec.get("left_box_time_s")
        why = "left the 5 m box" + ("" if t is None else f" at {t:.1f} s")
    elif not rec.get("settled_at_end"):
        after = rec.get("peak_error_after_disturbance_m") is not None
        why = "not back in the 0.05 m band at the end" if after else "not settled at the end"
    else:
        why = ""
    return {"passed": not why, "why": why}


class LearnedController:
    """A saved policy as a :func:`quadnmpc.simulate` controller ``(t, state, reference) -> U``.

    It flies the reference it is given: ``task`` (a name or a :class:`~quadnmpc.Reference`)
    until the first call, then the reference ``simulate`` passes (its env's observation is
    rebuilt for it), so a policy can be flown on a reference it never trained on."""

    def __init__(self, policy: Any, task: str | Reference) -> None:
        self.policy = policy
        self.settings = {**policy.settings, "randomize_init": False, "max_episode_steps": -1,
                         "disturbance": None}  # fmt: skip
        # What the policy trained under stays out of its observation model: the scenario's
        # plant, forces and measurement noise are `simulate`'s.
        for key in ("domain_randomization", "gusts", "wind_range", "step_disturbance",
                    "measurement_noise"):  # fmt: skip
            self.settings.pop(key, None)
        self._flying: Any = None
        self._last_t = float("inf")
        self._build(task)
        # SB3's predict costs ~0.2 ms per call; the Rust forward of the same MLP ~5 µs.
        self.act = policy.to_mlp() or policy.predict

    def _build(self, task: str | Reference) -> None:
        self.core = make_core(1, **{**self.settings, "task": task})
        self.core.reset()

    def reset(self) -> None:
        self.core.reset()

    def observation(self, state: np.ndarray) -> np.ndarray:
        """The env's observation of ``state`` at the env's current time."""
        self.core.set_state(0, state)
        return np.array(self.core.observations()[0])

    def __call__(self, t: float, state: np.ndarray, reference: Any) -> list[float]:
        # A new run: another reference, or the clock went back (the same Reference flown again).
        if reference is not self._flying or t <= self._last_t:
            self._flying = reference
            self._build(reference)
        self._last_t = t
        action = self.act(self.observation(state))
        u = self.core.action_to_input(action)
        self.core.step(action[None, :])  # advances the env's clock to the next call's time
        return u


def controller(name: str, task: str | Reference) -> Any:
    """A fresh controller for ``name`` flying ``task``."""
    if name in CONTROLLERS:
        return CONTROLLERS[name]()
    from quadnmpc.learn.train import load

    return LearnedController(load(name), task)


def label(name: str) -> str:
    return name if name in CONTROLLERS else Path(name).name


def random_starts(task: str, n: int, seed: int = 0) -> np.ndarray:
    """``n`` initial states: the reference state at t = 0 plus uniform offsets of the env's
    default start noise (the same for every policy)."""
    core = make_core(1, task=task)
    core.reset()
    ref = np.array(core.reference_states()[0])
    rng = np.random.default_rng(seed)
    half = np.repeat([START_NOISE[k] for k in ("position", "attitude", "velocity", "rates")], 3)
    return ref + rng.uniform(-1.0, 1.0, (n, 12)) * half


def _success(result: SimResult) -> tuple[bool, float]:
    e = np.asarray(result.position_errors)
    t = np.asarray(result.t)
    # The last 10 s: the samples of its last int(10 / dt) control periods.
    last = result.max_error_from(float(t[-min(len(t), int(round(10.0 / result.dt)))]))
    last = last if np.isfinite(last) else float("inf")
    ok = bool(np.all(np.isfinite(e)) and e.max() < 5.0 and last <= SUCCESS_ERROR_M)
    return ok, last


def batched_cost(name: str, states: np.ndarray, times: np.ndarray, task: str) -> float | None:
    """Seconds per action of one batched call over ``states``: for the NMPC a cold
    :meth:`~quadnmpc.Nmpc.solve_batch` (every state solved from scratch, in parallel on all
    cores), for the PID 4096 envs' ``expert_actions("pid")``, for a learned policy one forward
    pass over the states' observations (repeated to 4096 rows); ``None`` for another registered
    controller (a plain callable has no batched form)."""
    if name.startswith("nmpc-"):
        nmpc = Nmpc(name.removeprefix("nmpc-"))
        start = time.perf_counter()
        nmpc.solve_batch(states, times, task)
        return (time.perf_counter() - start) / len(states)
    if name == "pid":
        core = make_core(4096, task=task)
        core.reset()
        start = time.perf_counter()
        core.expert_actions("pid")
        return (time.perf_counter() - start) / 4096
    if name in CONTROLLERS:
        return None
    ctrl = controller(name, task)
    obs = np.stack([ctrl.observation(s) for s in states])
    obs = np.repeat(obs, max(1, 4096 // len(obs)), axis=0)
    ctrl.act(obs)
    start = time.perf_counter()
    ctrl.act(obs)
    return (time.perf_counter() - start) / len(obs)


def trajectory_cost(name: str, states: np.ndarray, times: np.ndarray, task: str) -> float | None:
    """Seconds per action of the NMPC labelling the consecutive ``states`` of one flight,
    each solve warm-started from the previous one (:meth:`~quadnmpc.Nmpc.label_trajectory`,
    the path DAgger's relabelling takes); ``None`` for a policy that is not an NMPC (its
    batched cost does not depend on the order of the states)."""
    if not name.startswith("nmpc-"):
        return None
    nmpc = Nmpc(name.removeprefix("nmpc-"))
    start = time.perf_counter()
    nmpc.label_trajectory(states, times, task)
    return (time.perf_counter() - start) / len(states)


def evaluate_policies(
    names: Sequence[str],
    *,
    starts: int = 50,
    duration: float = 30.0,
    seed: int = 0,
    suite: str = "seed",
    progress: bool | None = None,
) -> dict[str, Any]:
    """Every row of the leaderboard (see the module docstring) over the scenarios of ``suite``
    (:func:`quadnmpc.learn.suite.cases`: ``"seed"`` or ``"full"``). ``progress``: closed
    loops flown so far, as a bar or plain lines (see :mod:`quadnmpc._progress`; ``False``:
    none)."""
    cases = suite_cases(suite)
    records, runs = [], {}
    total = len(names) * (len(cases) + 2 * starts)
    bar = Progress(total, "quadnmpc eval", "flight", enabled=progress)
    for s, case in cases.items():
        for name in names:
            bar.update(1, f"{label(name)} on {s}")
            flown = case.flown()
            result = simulate(controller(name, flown), flown, duration=duration,
                              **case.simulate_kwargs())  # fmt: skip
            runs.setdefault(s, {})[label(name)] = result
            rec = record(label(name), s, result,
                         task=case.task if case.reference is None else "samples")  # fmt: skip
            rec.pop("solve_times_ms")
            rec.update(verdict(rec))
            records.append(rec)
    success = []
    for task in ("figure8", "spiral") if starts > 0 else ():
        x0 = random_starts(task, starts, seed)
        for name in names:
            outcomes = []
            for x in x0:
                outcomes.append(_success(simulate(controller(name, task), task,
                                                  duration=duration, initial_state=x,
                                                  plant=Plant())))  # fmt: skip
                bar.update(1, f"{label(name)} from random starts on {task}")
            ok = [o for o, _ in outcomes]
            errs = np.array([e for _, e in outcomes])
            success.append({
                "policy": label(name), "task": task, "starts": starts,
                "success_rate": float(np.mean(ok)),
                "median_max_error_last_10s_m": float(np.median(errs)),
                "worst_max_error_last_10s_m": float(errs.max()),
            })  # fmt: skip
    bar.close()
    compute = []
    f8 = runs["figure8"]
    for name in names:
        r = f8[label(name)]
        states, t = np.asarray(r.states)[:-1], np.asarray(r.t)[:-1]
        idx = np.linspace(0, len(states) - 1, 256).astype(int)
        warm = trajectory_cost(name, states, t, "figure8")
        batched = batched_cost(name, states[idx], t[idx], "figure8")
        compute.append({
            "policy": label(name),
            "latency_p50_ms": float(np.percentile(np.asarray(r.control_time) * 1e3, 50)),
            "batched_us_per_action": None if batched is None else batched * 1e6,
            "trajectory_us_per_action": None if warm is None else warm * 1e6,
        })  # fmt: skip
    out = {"suite": suite, "records": records, "success": success, "compute": compute,
           "runs": runs}  # fmt: skip
    out["summary"] = summary(out)
    return out


def summary(result: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per policy: the share of the suite's scenarios passed (of those it flew), the
    median over scenarios of its rms error relative to the tuned NMPC's on the same scenario
    (``None`` without ``nmpc-tuned`` in the run) and its compute per action."""
    by = {(r["controller"], r["scenario"]): r for r in result["records"]}
    compute = {c["policy"]: c for c in result["compute"]}
    out = []
    for policy in dict.fromkeys(r["controller"] for r in result["records"]):
        rows = [r for (p, _), r in by.items() if p == policy and r.get("passed") is not None]
        ratios = [r["rms_error_m"] / t["rms_error_m"] for r in rows
                  if (t := by.get(("nmpc-tuned", r["scenario"]))) and t.get("rms_error_m")
                  and r.get("rms_error_m") is not None]  # fmt: skip
        c = compute.get(policy, {})
        out.append({
            "policy": policy,
            "passed": sum(bool(r["passed"]) for r in rows),
            "flown": len(rows),
            "share_passed": sum(bool(r["passed"]) for r in rows) / len(rows) if rows else None,
            "median_rms_vs_tuned_nmpc": float(np.median(ratios)) if ratios else None,
            "latency_p50_ms": c.get("latency_p50_ms"),
            "batched_us_per_action": c.get("batched_us_per_action"),
        })  # fmt: skip
    return out


def heatmap(result: dict[str, Any], path: Path) -> None:
    """Save the policy × scenario picture: colour the whole-flight max error after settling (log
    scale, capped at 5 m), a cross on every failed row, grey where a policy was not flown."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    policies = list(dict.fromkeys(r["controller"] for r in result["records"]))
    scenarios = list(dict.fromkeys(r["scenario"] for r in result["records"]))
    err = np.full((len(policies), len(scenarios)), np.nan)
    by = {(r["controller"], r["scenario"]): r for r in result["records"]}
    fig = Figure(figsize=(1.0 + 0.55 * len(scenarios), 1.6 + 0.45 * len(policies)))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for i, p in enumerate(policies):
        for j, s in enumerate(scenarios):
            r = by.get((p, s), {})
            v = r.get("max_error_after_final_settling_m")
            if r.get("passed") is not None:
                err[i, j] = 5.0 if v is None else min(max(v, 1e-3), 5.0)
    im = ax.imshow(err, cmap="viridis", norm=LogNorm(1e-2, 5.0), aspect="auto")
    for i, p in enumerate(policies):
        for j, s in enumerate(scenarios):
            passed = by.get((p, s), {}).get("passed")
            mark = "n/a" if passed is None else ("" if passed else "x")
            ax.text(j, i, mark, ha="center", va="center", color="red" if mark == "x" else "k",
                    fontsize=10 if mark == "x" else 7, fontweight="bold")  # fmt: skip
    ax.set_xticks(range(len(scenarios)), scenarios, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(len(policies)), policies, fontsize=9)
    fig.colorbar(im, ax=ax, label="max err after settling [m]")
    ax.set_title(f"quadnmpc eval, suite {result.get('suite', 'seed')}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def tables(result: dict[str, Any]) -> str:
    """The leaderboard as Markdown."""
    out = ["| policy | scenario | pass | max err after settling [m] | settled at the end "
           "| peak after the step [m] | recovery [s] | rms [m] | left the 5 m box at [s] |",
           "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    f = lambda v, d=3: "-" if v is None else f"{v:.{d}f}"  # noqa: E731
    for r in result["records"]:
        v = r.get("passed")
        if v is None:
            out.append(f"| {r['controller']} | {r['scenario']} | - ({r['why']}) "
                       "| - | - | - | - | - | - |")  # fmt: skip
            continue
        ok = "yes" if v else f"**no** ({r['why']})"
        out.append(f"| {r['controller']} | {r['scenario']} | {ok} "
                   f"| {f(r['max_error_after_final_settling_m'])} "
                   f"| {'yes' if r['settled_at_end'] else 'no'} "
                   f"| {f(r['peak_error_after_disturbance_m'])} | {f(r['recovery_time_s'], 2)} "
                   f"| {f(r['rms_error_m'])} | {f(r['left_box_time_s'], 1)} |")  # fmt: skip
    out += [
        "",
        "Over the whole flight: \"max err after settling\" is the largest error from the "
        "flight's last entry into the 0.05 m band on (a flight that leaves after the step and "
        "returns is measured after it returns), or, for one not settled at the end, from 3 s on. "
        "pass: in the 5 m box throughout and settled at the end (after a step: back in the band "
        "and staying there). recovery: from the step until the error stays below 0.03 m.",
    ]
    out += ["", "| policy | scenarios passed | median rms / tuned NMPC's | latency p50 [ms] |",
            "|---|---|---|---|"]  # fmt: skip
    for r in result.get("summary", []):
        ratio = r["median_rms_vs_tuned_nmpc"]
        lat = r["latency_p50_ms"]
        out.append(f"| {r['policy']} | {r['passed']} of {r['flown']} "
                   f"| {'-' if ratio is None else f'{ratio:.2f}'} "
                   f"| {'-' if lat is None else f'{lat:.3f}'} |")  # fmt: skip
    out += [
        "",
        "| policy | task | random starts | success | median / worst max error, last 10 s [m] |",
        "|---|---|---|---|---|",
    ]
    for r in result["success"]:
        out.append(f"| {r['policy']} | {r['task']} | {r['starts']} | {r['success_rate']:.0%} "
                   f"| {r['median_max_error_last_10s_m']:.3f} / "
                   f"{r['worst_max_error_last_10s_m']:.3f} |")  # fmt: skip
    out += ["", "| policy | latency p50 [ms] | batched, cold [µs/action] "
            "| along a trajectory, warm [µs/action] |", "|---|---|---|---|"]  # fmt: skip
    for r in result["compute"]:
        warm, batched = r.get("trajectory_us_per_action"), r["batched_us_per_action"]
        out.append(f"| {r['policy']} | {r['latency_p50_ms']:.3f} "
                   f"| {'-' if batched is None else f'{batched:.1f}'} "
                   f"| {'-' if warm is None else f'{warm:.1f}'} |")  # fmt: skip
    out += [
        "",
        "latency: p50 of the per-step control time in the figure-8 run (one call per step, "
        "warm-started, with the closed loop's estimator). batched, cold: one call over 256 "
        "states of that run, each solved from scratch, in parallel on every core (NMPC "
        "`solve_batch`; PID: 4096 envs; learned: one forward pass). along a trajectory, warm: "
        "the NMPC labelling the run's consecutive states with `label_trajectory`, each solve "
        "warm-started from the previous one (one trajectory: one core).",
    ]
    return "\n".join(out)
