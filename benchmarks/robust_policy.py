"""The robust-policy targets of issue 24, measured on saved runs beside the tuned NMPC (a
harness: it measures and prints, it asserts nothing).

Every flight is :func:`quadnmpc.simulate` on the benchmark's plant (8 RK4 substeps), the learned
policy flown by the leaderboard's :class:`~quadnmpc.learn.leaderboard.LearnedController` (the
observation its env would give, ``history`` and ``estimator`` included; nothing of its training
noise, forces or plants). Rows:

- **steps**: a 5 N step along each of ±x, ±y, ±z at each of ``--step-times`` on the figure-8
  from the seed's ``X(0) = 0``, flown for 30 s and at least 8 s after the step: whether it
  stayed in the 5 m box (``crashed`` otherwise), its peak error after the step and that peak
  over the tuned NMPC's on the same case (target ≤ 1.5), and its recovery: from the step until
  the error stays below 0.05 m to the end (target ≤ 3 s);
- **plants**: mass, inertia (all three) and thrust coefficient ×0.8 and ×1.2, ``--starts``
  random figure-8 starts each (the leaderboard's starts and success: the whole 30 s in the
  box and the last 10 s within 0.1 m; target ≥ 95 % on every plant);
- **noise**: the figure-8 from ``X(0) = 0`` with the NMPC robustness study's measurement noise
  (1 cm, 0.01 rad, 2 cm/s, 0.02 rad/s): the max error after settling (target ≤ 0.08 m), and the
  nominal figure-8's (target ≤ 0.05 m).

Run: ``.venv/bin/python benchmarks/robust_policy.py RUN [RUN ...] --json OUT.json``
(``--quick``: two step cases, one plant, three starts). Besides run folders, ``nmpc-tuned@S`` and
``nmpc-tuned-steady@S`` fly the tuned NMPC (without its transient weights) with its inputs
bounded to what a policy's relative action map of scale ``S`` reaches: what such a policy can
reach at best (the ``-v1`` ids' map: ``S = 1``, ``U ≤ 2 U_hover``; the NMPC uses up to 7×).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from quadnmpc import Disturbance, Nmpc, Plant, QuadParams, simulate
from quadnmpc.cli import _json_safe_deep
from quadnmpc.learn.leaderboard import LearnedController, _success, random_starts
from quadnmpc.learn.suite import NOISE_SIGMA
from quadnmpc.learn.train import load

#: Targets of issue 24's robust policy.
PEAK_RATIO_MAX, RECOVERY_MAX_S, BAND_M = 1.5, 3.0, 0.05
PLANT_SUCCESS_MIN, NOISE_MAX_M, NOMINAL_MAX_M = 0.95, 0.08, 0.05
AXES = [(axis, sign) for axis in range(3) for sign in (1.0, -1.0)]
PLANTS = [(key, f) for key in ("mass", "inertia", "thrust_coeff") for f in (0.8, 1.2)]


def _controller(name: str) -> Any:
    """``nmpc-tuned``, an NMPC spec (:func:`_nmpc`) or a run folder."""
    if name.startswith("nmpc-"):
        return _nmpc(name)
    return LearnedController(load(name), "figure8")


def _nmpc(spec: str) -> Nmpc:
    """``nmpc-tuned`` or ``nmpc-tuned-steady`` (no transient weights), optionally ``@S``: its
    inputs bounded to what the relative action map of scale ``S`` reaches (``U_hover·(1 ± S)``,
    the env's ``input_bounds``; the ``-v1`` ids: ``S = 1``) — the bar a policy acting through
    that map can reach at best."""
    from quadnmpc.envs._common import make_core

    base, _, scale = spec.partition("@")
    if base not in ("nmpc-tuned", "nmpc-tuned-steady"):
        raise SystemExit(f"unknown controller {spec!r}: nmpc-tuned or nmpc-tuned-steady[@S]")
    kw: dict[str, Any] = {"transient": None} if base == "nmpc-tuned-steady" else {}
    if scale:
        lo, hi = make_core(1, action_mode="relative", action_scale=float(scale)).input_bounds
        kw.update(u_min=[lo] * 4, u_max=[hi] * 4)
    return Nmpc("tuned", **kw)


def _plant(key: str, factor: float) -> Plant:
    base = QuadParams()
    keys = ("ixx", "iyy", "izz") if key == "inertia" else (key,)
    return Plant(QuadParams(**{k: getattr(base, k) * factor for k in keys}))


def step_case(name: str, axis: int, sign: float, t_step: float) -> dict[str, Any]:
    """One step flight: crashed, peak after the step, recovery into the 0.05 m band."""
    force = [0.0, 0.0, 0.0]
    force[axis] = 5.0 * sign
    r = simulate(_controller(name), "figure8", duration=max(30.0, t_step + 8.0),
                 disturbance=Disturbance.piecewise([(t_step, force)]))  # fmt: skip
    e, t = np.asarray(r.position_errors), np.asarray(r.t)
    after = t >= t_step - 1e-9
    crashed = bool(not np.all(np.isfinite(e)) or e.max() >= 5.0)
    peak = float(np.nanmax(e[after])) if not crashed else float("inf")
    outside = np.nonzero(after & ~(e < BAND_M))[0]
    if crashed:
        recovery = float("inf")
    elif len(outside) == 0:
        recovery = 0.0
    elif outside[-1] == len(e) - 1:
        recovery = float("inf")  # not back in the band at the end
    else:
        recovery = float(t[outside[-1] + 1] - t_step)
    return {"crashed": crashed, "peak_m": peak, "recovery_s": recovery}


def evaluate(names: list[str], step_times: list[float], starts: int, quick: bool) -> dict:
    axes = AXES[:2] if quick else AXES
    times = step_times[:1] if quick else step_times
    plants = PLANTS[:1] if quick else PLANTS
    out: dict[str, Any] = {"step_times_s": times, "starts": starts, "policies": {}}
    reference: dict[tuple[int, float, float], dict[str, Any]] = {}
    for axis, sign in axes:
        for ts in times:
            reference[(axis, sign, ts)] = step_case("nmpc-tuned", axis, sign, ts)
    x0 = random_starts("figure8", starts, seed=0)
    for name in ["nmpc-tuned", *names]:
        started = time.perf_counter()
        steps = []
        for (axis, sign, ts), ref in reference.items():
            rec = ref if name == "nmpc-tuned" else step_case(name, axis, sign, ts)
            ratio = rec["peak_m"] / ref["peak_m"] if np.isfinite(rec["peak_m"]) else float("inf")
            steps.append({"axis": f"{'+' if sign > 0 else '-'}{'xyz'[axis]}", "t_step_s": ts,
                          **rec, "peak_ratio": ratio,
                          "passed": bool(not rec["crashed"] and ratio <= PEAK_RATIO_MAX
                                         and rec["recovery_s"] <= RECOVERY_MAX_S)})  # fmt: skip
        plant_rows = []
        for key, f in plants:
            ok = [_success(simulate(_controller(name), "figure8", initial_state=x,
                                    plant=_plant(key, f)))[0] for x in x0]  # fmt: skip
            plant_rows.append({"plant": f"{key} x{f}", "success_rate": float(np.mean(ok))})
        noisy = simulate(_controller(name), "figure8", measurement_noise=list(NOISE_SIGMA))
        nominal = simulate(_controller(name), "figure8")
        m_noisy, m_nominal = noisy.metrics(), nominal.metrics()
        out["policies"][name] = {
            "steps": steps,
            "plants": plant_rows,
            "noise_max_error_after_settling_m": m_noisy["max_error_after_final_settling_m"],
            "nominal_max_error_after_settling_m": m_nominal["max_error_after_final_settling_m"],
            "targets": {
                "steps_passed": f"{sum(s['passed'] for s in steps)}/{len(steps)}",
                "never_crashed": not any(s["crashed"] for s in steps),
                "worst_peak_ratio": max(s["peak_ratio"] for s in steps),
                "worst_recovery_s": max(s["recovery_s"] for s in steps),
                "worst_plant_success": min(p["success_rate"] for p in plant_rows),
            },
            "wall_s": time.perf_counter() - started,
        }
    return out


def _f(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    return f"{v:.{digits}f}" if np.isfinite(v) else "inf"


def table(result: dict) -> str:
    lines = ["| policy | steps passed | crashed | worst peak / NMPC | worst recovery [s] | "
             "worst plant success | noise: max err after settling [m] | nominal [m] |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, p in result["policies"].items():
        t = p["targets"]
        lines.append(
            f"| {Path(name).name} | {t['steps_passed']} | {'no' if t['never_crashed'] else 'yes'} "
            f"| {_f(t['worst_peak_ratio'], 2)} | {_f(t['worst_recovery_s'], 1)} "
            f"| {t['worst_plant_success']:.0%} | {_f(p['noise_max_error_after_settling_m'])} "
            f"| {_f(p['nominal_max_error_after_settling_m'])} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--step-times", type=float, nargs="+", default=[5.0, 11.3, 17.7, 24.1])
    ap.add_argument("--starts", type=int, default=50)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    starts = 3 if args.quick else args.starts
    result = evaluate(args.runs, args.step_times, starts, args.quick)
    print(table(result))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_json_safe_deep(result), indent=2))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
