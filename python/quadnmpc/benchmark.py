"""The benchmark's domain: the controllers and scenarios ``quadnmpc bench`` and ``quadnmpc eval``
fly, the seed's table beside them, the JSON record of one run, the tables and the plots.

Controllers and scenarios are registries (:data:`CONTROLLERS`, :data:`SCENARIOS`): adding a row is
adding an entry, e.g. ``CONTROLLERS["nmpc-tuned-rti"] = lambda: Nmpc("tuned", mode="rti")``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from quadnmpc._core import Disturbance, Nmpc, Pid, Plant, SimResult, simulate

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "CONTROLLERS",
    "SCENARIOS",
    "SEED_TABLE",
    "U_BOUNDS",
    "Scenario",
    "at_period",
    "markdown_table",
    "plot_scenario",
    "record",
    "run_one",
    "scenario_figure",
    "table",
]

#: name -> factory of a fresh controller (anything `simulate` accepts).
CONTROLLERS: dict[str, Callable[[], Any]] = {
    "nmpc-paper": lambda: Nmpc("paper"),
    "nmpc-tuned": lambda: Nmpc("tuned"),
    "pid": Pid,
}


@dataclass(frozen=True)
class Scenario:
    """A benchmark scenario: a task and a disturbance."""

    task: str
    disturbance: Callable[[], Disturbance]
    label: str


#: The seed's three scenarios; each label names the reference it flies (z up: the spiral climbs).
SCENARIOS: dict[str, Scenario] = {
    "spiral": Scenario("spiral", Disturbance.none, "climbing spiral (sin t, cos t, t), nominal"),
    "figure8": Scenario(
        "figure8", Disturbance.none, "horizontal figure-8 (sin t, sin t cos t, 1), nominal"
    ),
    "figure8-disturbed": Scenario(
        "figure8",
        Disturbance.seed_step,
        "horizontal figure-8 (sin t, sin t cos t, 1), 5 N step along +x at 15 s",
    ),
}

#: The seed's table: (max position error [m], settling time [s], control effort (norm of U)).
SEED_TABLE: dict[str, tuple[float, float, float]] = {
    "spiral": (0.048, 2.8, 45.2),
    "figure8": (0.042, 2.5, 38.7),
    "figure8-disturbed": (0.055, 3.2, 52.1),
}

U_BOUNDS = (0.0, 100.0)


def at_period(controller: Any, dt: float) -> Any:
    """``controller`` for the control period ``dt``: an :class:`Nmpc` built for another period
    is rebuilt with the same settings at ``dt`` over the same prediction time (``horizon``
    scaled by its ``dt / dt``, rounded); anything else is returned as it is."""
    if not isinstance(controller, Nmpc):
        return controller
    s = controller.settings
    if math.isclose(s["dt"], dt, rel_tol=1e-12):
        return controller
    horizon = max(1, round(s["horizon"] * s["dt"] / dt))
    return Nmpc("paper", **dict(s, dt=dt, horizon=horizon))


def run_one(controller: str, scenario: str, duration: float, dt: float) -> SimResult:
    """Simulate one (controller, scenario) pair on the default plant, at the control period
    ``dt`` (see :func:`at_period`)."""
    sc = SCENARIOS[scenario]
    return simulate(
        at_period(CONTROLLERS[controller](), dt),
        sc.task,
        disturbance=sc.disturbance(),
        duration=duration,
        dt=dt,
        plant=Plant(),
    )


def record(
    controller: str, scenario: str, result: SimResult, task: str | None = None
) -> dict[str, Any]:
    """The JSON record of a run: names, the task flown (``task``, default the scenario's),
    every metric, the control-time percentiles and the per-step control times they come from
    [ms]."""
    ct_ms = result.control_time * 1e3
    rec: dict[str, Any] = {
        "controller": controller,
        "scenario": scenario,
        "task": SCENARIOS[scenario].task if task is None else task,
    }
    rec.update(result.metrics())
    if len(ct_ms):
        rec["solve_time_p50_ms"] = float(np.percentile(ct_ms, 50))
        rec["solve_time_p99_ms"] = float(np.percentile(ct_ms, 99))
        rec["solve_time_max_ms"] = float(ct_ms.max())
    else:
        rec["solve_time_p50_ms"] = rec["solve_time_p99_ms"] = rec["solve_time_max_ms"] = None
    seed = SEED_TABLE.get(scenario)
    rec["seed_max_error_m"], rec["seed_settling_time_s"], rec["seed_effort_norm"] = (
        seed if seed else (None, None, None)
    )
    # Per-step control times, so the percentiles above can be recomputed from the JSON alone.
    rec["solve_times_ms"] = [float(v) for v in ct_ms]
    return _json_safe(rec)


def _json_safe(rec: dict[str, Any]) -> dict[str, Any]:
    """NaN and infinity become None (strict JSON)."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in rec.items()
    }


def _fmt(v: Any, spec: str = ".3f") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return format(v, spec)


def table(records: Sequence[dict[str, Any]]) -> str:
    """A plain-text table of the records with the seed's values beside."""
    head = (
        f"{'controller':<12} {'scenario':<18} | {'max err m':>9} {'seed':>6} | "
        f"{'settle s':>8} {'seed':>5} | {'effort':>7} {'seed':>5} | {'rms m':>6} "
        f"{'peak dist m':>11} {'recov s':>7} {'viol':>4} | {'p50 ms':>7} {'p99 ms':>7}"
    )
    lines = [head, "-" * len(head)]
    for r in records:
        lines.append(
            f"{r['controller']:<12} {r['scenario']:<18} | "
            f"{_fmt(r['max_error_after_settling_m']):>9} {_fmt(r['seed_max_error_m']):>6} | "
            f"{_fmt(r['settling_time_s'], '.1f'):>8} {_fmt(r['seed_settling_time_s'], '.1f'):>5} | "
            f"{_fmt(r['effort_mean_norm'], '.1f'):>7} {_fmt(r['seed_effort_norm'], '.1f'):>5} | "
            f"{_fmt(r['rms_error_m']):>6} {_fmt(r['peak_error_after_disturbance_m']):>11} "
            f"{_fmt(r['recovery_time_s'], '.1f'):>7} {r['bound_violations']:>4} | "
            f"{_fmt(r['solve_time_p50_ms'], '.4f'):>7} {_fmt(r['solve_time_p99_ms'], '.4f'):>7}"
        )
    lines.append(
        "max err = max position error after settling (threshold 0.05 m); effort = mean ||U||; "
        "seed = the paper's NMPC table"
    )
    return "\n".join(lines)


def markdown_table(records: Sequence[dict[str, Any]]) -> str:
    """The same table as :func:`table`, as Markdown (the README's results table)."""
    lines = [
        "| controller | scenario | max err [m] (seed) | settle [s] (seed) | effort ‖U‖ (seed) "
        "| rms [m] | peak dist [m] | recov [s] | viol | p50 [ms] | p99 [ms] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        lines.append(
            f"| {r['controller']} | {r['scenario']} "
            f"| {_fmt(r['max_error_after_settling_m'])} ({_fmt(r['seed_max_error_m'])}) "
            f"| {_fmt(r['settling_time_s'], '.1f')} ({_fmt(r['seed_settling_time_s'], '.1f')}) "
            f"| {_fmt(r['effort_mean_norm'], '.1f')} ({_fmt(r['seed_effort_norm'], '.1f')}) "
            f"| {_fmt(r['rms_error_m'])} | {_fmt(r['peak_error_after_disturbance_m'])} "
            f"| {_fmt(r['recovery_time_s'], '.1f')} | {r['bound_violations']} "
            f"| {_fmt(r['solve_time_p50_ms'], '.3f')} | {_fmt(r['solve_time_p99_ms'], '.3f')} |"
        )
    return "\n".join(lines)


def _input_axis_range(inputs: Sequence[np.ndarray]) -> tuple[float, float]:
    """A y-range fitted to the inputs (5 % margin, at least 0.5 rad^2/s^2 wide)."""
    finite = [u[np.isfinite(u)] for u in inputs if np.size(u)]
    data = np.concatenate(finite) if finite else np.zeros(0)
    if data.size == 0:
        return U_BOUNDS
    lo, hi = float(data.min()), float(data.max())
    pad = max(0.05 * (hi - lo), 0.25)
    return lo - pad, hi + pad


def scenario_figure(scenario: str, results: dict[str, SimResult]) -> Figure:
    """The figure of one scenario: path vs reference (3-D), position error, the four inputs on an
    axis fitted to them (the bounds drawn where they fall inside it), control time per step.

    Built without pyplot (no window, no global state); :func:`plot_scenario` saves it.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    sc = SCENARIOS[scenario]
    fig = Figure(figsize=(13, 9))
    FigureCanvasAgg(fig)
    ax_path = fig.add_subplot(2, 2, 1, projection="3d")
    ax_err = fig.add_subplot(2, 2, 2)
    ax_u = fig.add_subplot(2, 2, 3)
    ax_ct = fig.add_subplot(2, 2, 4)

    first = next(iter(results.values()))
    ref = first.reference
    ax_path.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.0, label="reference")
    styles = ["-", "-.", ":", (0, (5, 1))]
    for i, (name, r) in enumerate(results.items()):
        x = r.states
        ax_path.plot(x[:, 0], x[:, 1], x[:, 2], lw=1.2, label=name)
        ax_err.semilogy(r.t, np.maximum(r.position_errors, 1e-6), lw=1.2, label=name)
        tu = r.t[:-1]
        for j in range(4):
            ax_u.step(tu, r.inputs[:, j], where="post", lw=1.0, ls=styles[i % len(styles)],
                      color=f"C{j}", label=f"{name} U{j + 1}")  # fmt: skip
        ax_ct.semilogy(tu, np.maximum(r.control_time * 1e3, 1e-6), lw=1.0, label=name)
    ax_path.set_xlabel("x [m]")
    ax_path.set_ylabel("y [m]")
    ax_path.set_zlabel("z [m]")
    ax_path.set_title("path vs reference")
    ax_path.legend(fontsize=8)
    ax_err.axhline(0.05, color="grey", ls="--", lw=0.8, label="0.05 m")
    onset = sc.disturbance().onset
    if onset is not None:
        for ax in (ax_err, ax_u):
            ax.axvline(onset, color="red", ls=":", lw=0.8, label=f"step at {onset:g} s")
    ax_err.set_xlabel("t [s]")
    ax_err.set_ylabel("position error [m]")
    ax_err.set_title("tracking error")
    ax_err.legend(fontsize=8)

    lo, hi = _input_axis_range([r.inputs for r in results.values()])
    ax_u.set_ylim(lo, hi)
    shown = [b for b in U_BOUNDS if lo <= b <= hi]
    for b in shown:
        ax_u.axhline(b, color="grey", ls="--", lw=0.8, label=f"bound U = {b:g}", gid="u-bound")
    hidden = [b for b in U_BOUNDS if b not in shown]
    ax_u.set_xlabel("t [s]")
    ax_u.set_ylabel("U = w^2 [rad^2/s^2]")
    notes = []
    if shown:
        notes.append("bound " + ", ".join(f"{b:g}" for b in shown) + " dashed")
    if hidden:
        notes.append("bound " + ", ".join(f"{b:g}" for b in hidden) + " off the axis")
    ax_u.set_title("rotor inputs (" + "; ".join(notes) + ")")
    ax_u.legend(fontsize=7, ncol=2)
    ax_ct.set_xlabel("t [s]")
    ax_ct.set_ylabel("control time [ms]")
    ax_ct.set_title("control computation time per step")
    ax_ct.legend(fontsize=8)
    fig.suptitle(f"{scenario}: {sc.label}")
    fig.tight_layout()
    return fig


def plot_scenario(scenario: str, results: dict[str, SimResult], path: Path) -> None:
    """Write :func:`scenario_figure` as a PNG to ``path``."""
    fig = scenario_figure(scenario, results)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
