"""Constructor arguments of the quadnmpc environments -> the Rust ``EnvConfig`` (as JSON).

Only the arguments a caller gives are sent; every other setting keeps its default, which lives in
the Rust crate (``rust/env/src/config.rs``) and is reported by ``QuadEnv.config``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: The seed's disturbance: a 5 N force along +x from t = 15 s.
SEED_STEP: tuple[float, tuple[float, float, float]] = (15.0, (5.0, 0.0, 0.0))
#: Wind magnitude range [N] used when ``disturbance`` contains ``"wind"`` and no range is given.
DEFAULT_WIND_RANGE: tuple[float, float] = (0.0, 2.0)

_DISTURBANCES = ("step", "wind", "gusts")
_DR_KEYS = ("mass", "inertia", "thrust_coeff", "drag_coeff")
_INIT_KEYS = ("position", "attitude", "velocity", "rates")


def _pair(name: str, value: Any) -> list[float]:
    arr = np.asarray(value, dtype=np.float64).ravel()
    if arr.shape != (2,):
        raise ValueError(f"`{name}` must be a (low, high) pair, got {value!r}")
    return [float(arr[0]), float(arr[1])]


def _triple(name: str, value: Any) -> list[float]:
    arr = np.asarray(value, dtype=np.float64).ravel()
    if arr.shape != (3,):
        raise ValueError(f"`{name}` must have 3 values, got {value!r}")
    return [float(v) for v in arr]


def _disturbance_set(disturbance: None | str | Sequence[str]) -> set[str]:
    if disturbance is None:
        return set()
    names = [disturbance] if isinstance(disturbance, str) else list(disturbance)
    out: set[str] = set()
    for name in names:
        for part in str(name).replace("+", ",").split(","):
            part = part.strip().lower()
            if part in ("", "none"):
                continue
            if part == "seed":
                part = "step"
            if part not in _DISTURBANCES:
                raise ValueError(
                    f"unknown disturbance {part!r}; expected any of {', '.join(_DISTURBANCES)}"
                )
            out.add(part)
    return out


def build_config(
    *,
    task: str = "figure8",
    lookahead: int | None = None,
    lookahead_stride: int | None = None,
    action_mode: str = "normalized",
    randomize_init: bool = False,
    init_noise: Mapping[str, float] | None = None,
    random_phase: bool | None = None,
    disturbance: None | str | Sequence[str] = None,
    step_disturbance: tuple[float, Sequence[float]] | None = None,
    wind_range: Sequence[float] | None = None,
    gusts: Mapping[str, float] | None = None,
    domain_randomization: Mapping[str, Sequence[float]] | None = None,
    substeps: int | None = None,
    integrator: str | None = None,
    dt: float | None = None,
    max_episode_steps: int | None = None,
    q_position: Sequence[float] | None = None,
    q_attitude: Sequence[float] | None = None,
    r_input: float | None = None,
    reward_scale: float | None = None,
    termination_penalty: float | None = None,
    max_tilt: float | None = None,
    max_position_error: float | None = None,
    u_min: float | None = None,
    u_max: float | None = None,
    params: Mapping[str, float] | None = None,
    autoreset: str | None = None,
    parallel_threshold: int | None = None,
) -> str:
    """Translate the environment arguments into the Rust ``EnvConfig`` JSON.

    Raises:
        ValueError: for an argument of the wrong form (the Rust side validates the values).
    """
    cfg: dict[str, Any] = {"task": str(task).lower().replace("-", "").replace("_", "")}
    if action_mode not in ("normalized", "normalised", "raw"):
        raise ValueError(f"action_mode must be 'normalized' or 'raw', got {action_mode!r}")
    cfg["action_mode"] = "raw" if action_mode == "raw" else "normalized"
    for key, count in (
        ("lookahead", lookahead),
        ("lookahead_stride", lookahead_stride),
        ("substeps", substeps),
        ("max_episode_steps", max_episode_steps),
        ("parallel_threshold", parallel_threshold),
    ):
        if count is not None:
            if int(count) != count or count < 0:
                raise ValueError(f"`{key}` must be a non-negative integer, got {count!r}")
            cfg[key] = int(count)
    for key, number in (("dt", dt), ("u_min", u_min), ("u_max", u_max)):
        if number is not None:
            cfg[key] = float(number)
    if integrator is not None:
        cfg["integrator"] = str(integrator).lower()
    if autoreset is not None:
        cfg["autoreset"] = autoreset

    init: dict[str, Any] = {"randomize": bool(randomize_init)}
    if random_phase is not None:
        init["random_phase"] = bool(random_phase)
    for key, width in (init_noise or {}).items():
        if key not in _INIT_KEYS:
            raise ValueError(f"unknown init_noise key {key!r}; expected {', '.join(_INIT_KEYS)}")
        init[key] = float(width)
    cfg["init"] = init

    active = _disturbance_set(disturbance)
    dist: dict[str, Any] = {}
    if "step" in active or step_disturbance is not None:
        t0, force = step_disturbance if step_disturbance is not None else SEED_STEP
        dist["step"] = [float(t0), _triple("step_disturbance force", force)]
    if "wind" in active or wind_range is not None:
        dist["wind"] = _pair(
            "wind_range", wind_range if wind_range is not None else DEFAULT_WIND_RANGE
        )
    if "gusts" in active or gusts is not None:
        dist["gusts"] = {str(k): float(v) for k, v in (gusts or {}).items()}
    cfg["disturbance"] = dist

    if domain_randomization:
        dr = {}
        for key, factors in domain_randomization.items():
            if key not in _DR_KEYS:
                raise ValueError(
                    f"unknown domain_randomization key {key!r}; expected {', '.join(_DR_KEYS)}"
                )
            dr[key] = _pair(f"domain_randomization[{key!r}]", factors)
        cfg["randomization"] = dr

    reward: dict[str, Any] = {}
    if q_position is not None:
        reward["q_position"] = _triple("q_position", q_position)
    if q_attitude is not None:
        reward["q_attitude"] = _triple("q_attitude", q_attitude)
    for key, weight in (
        ("r_input", r_input),
        ("scale", reward_scale),
        ("termination_penalty", termination_penalty),
    ):
        if weight is not None:
            reward[key] = float(weight)
    cfg["reward"] = reward

    term: dict[str, Any] = {}
    if max_tilt is not None:
        term["max_tilt"] = float(max_tilt)
    if max_position_error is not None:
        # JSON has no infinity: "no limit" is sent as a huge finite distance.
        term["max_position_error"] = min(float(max_position_error), 1e300)
    cfg["termination"] = term

    if params is not None:
        if hasattr(params, "to_dict"):
            params = params.to_dict()
        cfg["params"] = {str(k): float(v) for k, v in dict(params).items()}
    return json.dumps(cfg)
