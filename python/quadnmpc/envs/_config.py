"""Constructor arguments of the quadnmpc environments -> the Rust ``EnvConfig`` (a mapping).

Only the arguments a caller gives are sent; every other setting keeps its default, which lives in
the Rust crate (``rust/env/src/config.rs``), is exported as ``quadnmpc._core.ENV_DEFAULTS`` and
reported by ``QuadEnv.config``. The mapping crosses into Rust through serde (``pythonize``).
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from quadnmpc._core import (
    DEFAULT_WIND_RANGE,
    MAX_EPISODE_STEPS_LIMIT,
    SEED_STEP,
    InvalidParameterError,
    Nmpc,
    Reference,
    ShapeError,
)

__all__ = [
    "DEFAULT_WIND_RANGE",
    "OBSTACLE_SOURCES",
    "SEED_STEP",
    "build_config",
    "count",
    "episode_limit",
    "estimator_config",
    "line_reference",
    "obstacle_config",
    "swarm_config",
    "track_spec",
]

_DISTURBANCES = ("step", "wind", "gusts")
_DR_KEYS = ("mass", "inertia", "thrust_coeff", "drag_coeff")
_INIT_KEYS = ("position", "attitude", "velocity", "rates")
_REWARD_KINDS = ("cost", "tracking")
_TRACK_LIMITS = ("duration", "max_speed", "max_accel", "max_jerk", "vertical_scale")
#: ``tracking_weights`` keys -> the Rust ``RewardConfig`` fields of the tracking reward.
_TRACKING_KEYS = {
    "alive": "alive",
    "position": "w_position",
    "position_scale": "position_scale",
    "velocity": "w_velocity",
    "attitude": "w_attitude",
    "input": "w_input",
}


def count(name: str, value: Any, *, minimum: int = 0, maximum: int | None = None) -> int:
    """``value`` as an ``int`` in ``[minimum, maximum]`` (any integral type: ``int``, NumPy
    integers and 0-d integer arrays; ``bool`` is refused).

    Raises:
        InvalidParameterError: for a non-integral value (``inf``, ``2.5``, ``"4"``) or one out of
            range (``2**64``).
    """
    if isinstance(value, bool | np.bool_):
        raise InvalidParameterError(f"`{name}` must be an integer, got {value!r}")
    try:
        n = operator.index(value)
    except TypeError:
        raise InvalidParameterError(f"`{name}` must be an integer, got {value!r}") from None
    if n < minimum or (maximum is not None and n > maximum):
        top = "" if maximum is None else f" and <= {maximum}"
        raise InvalidParameterError(f"`{name}` must be >= {minimum}{top}, got {n}")
    return n


def episode_limit(value: Any) -> int | None:
    """Gymnasium's episode-length convention -> the Rust setting: ``-1`` means no limit
    (``None``); otherwise an integer in ``1 ..= 1e8``.

    Raises:
        InvalidParameterError: for any other value.
    """
    if value is None:
        return None
    n = count("max_episode_steps", value, minimum=-1, maximum=MAX_EPISODE_STEPS_LIMIT)
    if n == 0:
        raise InvalidParameterError(
            "`max_episode_steps` must be >= 1, or -1 for no limit (Gymnasium's convention), got 0"
        )
    return None if n == -1 else n


def _floats(name: str, value: Any, n: int) -> list[float]:
    try:
        arr = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ShapeError(f"`{name}` must be {n} numbers, got {value!r}") from None
    if arr.shape != (n,):
        raise ShapeError(f"`{name}` must be {n} numbers, got {value!r}")
    return [float(v) for v in arr]


def _pair(name: str, value: Any) -> list[float]:
    return _floats(name, value, 2)


def _triple(name: str, value: Any) -> list[float]:
    return _floats(name, value, 3)


def _number(name: str, value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"`{name}` must be a number, got {value!r}") from None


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
                raise InvalidParameterError(
                    f"unknown disturbance {part!r}; expected any of {', '.join(_DISTURBANCES)}"
                )
            out.add(part)
    return out


def _noise(value: Any) -> list[float]:
    """``measurement_noise``: one σ for all 12 state components, or 12."""
    if isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool):
        return [_number("measurement_noise", value)] * 12
    try:
        sigma = [float(v) for v in value]
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"measurement_noise must be a float or 12 floats, got {value!r}"
        ) from None
    if len(sigma) != 12:
        raise ShapeError(f"measurement_noise must hold 12 values, got {len(sigma)}")
    return sigma


#: The task names ``task=`` takes (besides a ``Reference`` and ``{"track": {...}}``), spelled
#: without ``-`` and ``_``.
TASK_NAMES = ("spiral", "figure8", "hover", "track", "line")


def line_reference() -> Reference:
    """The task ``"line"`` (the obstacle tasks' reference): a straight line from (0, 0, 1) along
    x at 1 m/s for 20 s, held at its end afterwards (``Reference.line``)."""
    return Reference.line([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 20.0)


#: ``obstacles=`` names -> the Rust ``SceneSource`` of each episode's scene.
OBSTACLE_SOURCES: dict[str, dict[str, Any]] = {
    "forest": {"forest": {}},
    "pillars": {"pillars_on_path": {}},
    "gates": {"gates": {}},
}


def track_spec(spec: Any) -> dict[str, Any]:
    """The Rust ``TrackSpec`` of a track task's options: ``seed_tasks`` (the share of episodes
    flying the spiral, the figure-8 or hover) and the :meth:`quadnmpc.Reference.random` limits
    (``duration``, ``max_speed``, ``max_accel``, ``max_jerk``, ``start``, ``vertical_scale``),
    flat or under ``limits`` (as ``QuadEnv.config`` reports them).

    Raises:
        InvalidParameterError: for an unknown key or a value of the wrong form (the Rust side
            checks the values).
    """
    if spec is None:
        return {}
    if not isinstance(spec, Mapping):
        raise InvalidParameterError(f"track options must be a mapping, got {spec!r}")
    out: dict[str, Any] = {}
    limits: dict[str, Any] = {}
    for key, value in spec.items():
        if key == "seed_tasks":
            out[key] = _number("track seed_tasks", value)
        elif key == "limits":
            for k, v in track_spec(value).get("limits", {}).items():
                limits[k] = v
        elif key == "start":
            limits[key] = _triple("track start", value)
        elif key in _TRACK_LIMITS:
            limits[key] = _number(f"track {key}", value)
        else:
            raise InvalidParameterError(
                f"unknown track option {key!r}; expected seed_tasks, start, "
                + ", ".join(_TRACK_LIMITS)
            )
    if limits:
        out["limits"] = limits
    return out


def obstacle_config(obstacles: Any) -> dict[str, Any]:
    """``obstacles=`` -> the Rust ``ObstacleConfig`` mapping: a source name (``"forest"``,
    ``"pillars"``, ``"gates"``: a new random scene per episode), a :class:`Scene` (the same in
    every episode), or the mapping itself (``{"scene": …, "observe": 4, "range": 3.0,
    "terminate_on_collision": True, "start_clearance": 0.3, "expert_margin": 0.1}``, a
    ``"scene"`` given by name or as a ``Scene`` too).

    Raises:
        InvalidParameterError: an unknown name or a value of another type.
    """
    from quadnmpc._core import Scene

    def source(value: Any) -> Any:
        if isinstance(value, Scene):
            return {"fixed": {"scene": value}}
        if isinstance(value, str):
            key = value.lower().replace("-", "_")
            if key in OBSTACLE_SOURCES:  # (a copy: the table stays as it is)
                return {k: dict(v) for k, v in OBSTACLE_SOURCES[key].items()}
            if key == "none":
                return "none"
            raise InvalidParameterError(
                f"unknown obstacles {value!r}; expected one of "
                f"{', '.join(OBSTACLE_SOURCES)}, a Scene or a mapping"
            )
        return value

    if isinstance(obstacles, Mapping):
        out = dict(obstacles)
        if "scene" in out:
            out["scene"] = source(out["scene"])
        return out
    if isinstance(obstacles, str | Scene):
        return {"scene": source(obstacles)}
    raise InvalidParameterError(
        f"`obstacles` must be a name, a Scene or a mapping, got {obstacles!r}"
    )


_SWARM_KEYS = ("vehicles", "layout", "radius", "terminate_on_collision", "end", "neighbours",
               "neighbour_range")  # fmt: skip
_LAYOUTS = ("formation", "swap")


@functools.cache
def _tuned_estimator() -> dict[str, Any]:
    return dict(Nmpc("tuned").settings["estimator"])


def estimator_config(estimator: Any) -> dict[str, Any] | None:
    """``estimator=`` -> the Rust ``EstimatorSettings`` mapping (or ``None``: no observer):
    ``True`` is the tuned NMPC's observer (force and input gains), a mapping overrides its
    fields (``gain``, ``estimate_torque``, ``estimate_input_gains``, ``max_force``, ...).

    Raises:
        InvalidParameterError: for a value that is neither a bool nor a mapping (the Rust side
            checks the fields).
    """
    if estimator is None or estimator is False:
        return None
    if estimator is True:
        return dict(_tuned_estimator())  # a copy: the cached one stays the preset's
    if not isinstance(estimator, Mapping):
        raise InvalidParameterError(
            f"`estimator` must be True, False, None or a mapping of observer settings, got "
            f"{estimator!r}"
        )
    return {**_tuned_estimator(), **{str(k): v for k, v in estimator.items()}}


def swarm_config(swarm: Any) -> dict[str, Any]:
    """``swarm=`` -> the Rust ``SwarmConfig`` mapping: ``vehicles`` per world, ``layout``
    (``"formation"``, ``"swap"``, or ``{"formation": {"offsets": [...], "delays": [...]}}`` /
    ``{"swap": {"radius", "height", "duration"}}``), ``radius``, ``terminate_on_collision``,
    ``end`` (``"world"`` or ``"vehicle"``), ``neighbours`` and ``neighbour_range`` (metres, or
    ``None``: others farther than it are absent from the neighbour block).

    Raises:
        InvalidParameterError: for an unknown key or layout, or a non-mapping.
    """
    if not isinstance(swarm, Mapping):
        raise InvalidParameterError(f"`swarm` must be a mapping, got {swarm!r}")
    out: dict[str, Any] = {}
    for key, value in swarm.items():
        if key not in _SWARM_KEYS:
            raise InvalidParameterError(
                f"unknown swarm key {key!r}; expected {', '.join(_SWARM_KEYS)}"
            )
        if key in ("vehicles", "neighbours"):
            value = count(f"swarm[{key!r}]", value, maximum=2**32)
        elif key == "radius":
            value = _number("swarm['radius']", value)
        elif key == "neighbour_range":
            value = None if value is None else _number("swarm['neighbour_range']", value)
        elif key == "terminate_on_collision":
            value = bool(value)
        elif key == "layout":
            if isinstance(value, str):
                if value not in _LAYOUTS:
                    raise InvalidParameterError(
                        f"unknown swarm layout {value!r}; expected {' or '.join(_LAYOUTS)}"
                    )
                value = {value: {}}
            elif not (
                isinstance(value, Mapping) and len(value) == 1 and next(iter(value)) in _LAYOUTS
            ):
                raise InvalidParameterError(
                    f"`swarm['layout']` must be {' or '.join(_LAYOUTS)} or a one-key mapping of "
                    f"one, got {value!r}"
                )
            else:
                (name, spec), = value.items()
                try:
                    spec = {str(k): np.asarray(v, dtype=float).tolist() for k, v in spec.items()}
                except (AttributeError, TypeError, ValueError):
                    raise InvalidParameterError(
                        f"`swarm['layout'][{name!r}]` must map names to numbers, got {spec!r}"
                    ) from None
                value = {name: spec}
        out[key] = value
    return out


def build_config(
    *,
    task: str | Reference | Mapping[str, Any] = "figure8",
    lookahead: int | None = None,
    lookahead_stride: int | None = None,
    action_mode: str = "normalized",
    action_scale: float | None = None,
    action_gain: float | None = None,
    randomize_init: bool = False,
    init_noise: Mapping[str, float] | None = None,
    random_phase: bool | None = None,
    seed_start_probability: float | None = None,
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
    reward: str | None = None,
    tracking_weights: Mapping[str, float] | None = None,
    max_tilt: float | None = None,
    max_position_error: float | None = None,
    u_min: float | None = None,
    u_max: float | None = None,
    params: Mapping[str, float] | None = None,
    measurement_noise: float | Sequence[float] | None = None,
    autoreset: str | None = None,
    parallel_threshold: int | None = None,
    obstacles: Any = None,
    history: int | None = None,
    estimator: bool | Mapping[str, Any] | None = None,
    swarm: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Translate the environment arguments into the Rust ``EnvConfig`` mapping.

    ``max_episode_steps``: ``None`` keeps the Rust default (300), ``-1`` means no limit
    (Gymnasium's convention), an integer ``n >= 1`` truncates after ``n`` steps.

    Raises:
        InvalidParameterError, ShapeError: for an argument of the wrong form (the Rust side
            validates the values).
    """
    if isinstance(task, Reference):
        cfg: dict[str, Any] = {"task": task}  # the Rust side reads it as its task
    elif isinstance(task, str):
        name = task.lower().replace("-", "").replace("_", "")
        if name not in TASK_NAMES:
            raise InvalidParameterError(
                f"unknown task {task!r}; expected one of {', '.join(TASK_NAMES)}, a Reference "
                "or {'track': {...}}"
            )
        if name == "line":
            cfg = {"task": line_reference()}
        else:
            cfg = {"task": {"track": {}} if name == "track" else name}
    elif isinstance(task, Mapping) and list(task) == ["track"]:
        cfg = {"task": {"track": track_spec(task["track"])}}
    else:
        raise InvalidParameterError(
            "`task` must be a task name, a Reference or {'track': {...}}, got " f"{task!r}"
        )
    if action_mode not in ("normalized", "normalised", "raw", "relative"):
        raise InvalidParameterError(
            f"action_mode must be 'normalized', 'raw' or 'relative', got {action_mode!r}"
        )
    cfg["action_mode"] = "normalized" if action_mode == "normalised" else action_mode
    if action_scale is not None:
        cfg["action_scale"] = _number("action_scale", action_scale)
    if action_gain is not None:
        cfg["action_gain"] = _number("action_gain", action_gain)
    for key, value in (
        ("lookahead", lookahead),
        ("lookahead_stride", lookahead_stride),
        ("substeps", substeps),
        ("parallel_threshold", parallel_threshold),
        ("history", history),
    ):
        if value is not None:
            cfg[key] = count(key, value, maximum=2**32)
    if max_episode_steps is not None:
        cfg["max_episode_steps"] = episode_limit(max_episode_steps)
    for key, number in (("dt", dt), ("u_min", u_min), ("u_max", u_max)):
        if number is not None:
            cfg[key] = _number(key, number)
    if measurement_noise is not None:
        cfg["measurement_noise"] = _noise(measurement_noise)
    if obstacles is not None:
        cfg["obstacles"] = obstacle_config(obstacles)
    if swarm is not None:
        cfg["swarm"] = swarm_config(swarm)
    if (observer := estimator_config(estimator)) is not None:
        cfg["estimator"] = observer
    if integrator is not None:
        cfg["integrator"] = str(integrator).lower()
    if autoreset is not None:
        cfg["autoreset"] = autoreset

    init: dict[str, Any] = {"randomize": bool(randomize_init)}
    if random_phase is not None:
        init["random_phase"] = bool(random_phase)
    if seed_start_probability is not None:
        init["seed_start_probability"] = _number("seed_start_probability", seed_start_probability)
    for key, width in (init_noise or {}).items():
        if key not in _INIT_KEYS:
            raise InvalidParameterError(
                f"unknown init_noise key {key!r}; expected {', '.join(_INIT_KEYS)}"
            )
        init[key] = _number(f"init_noise[{key!r}]", width)
    cfg["init"] = init

    active = _disturbance_set(disturbance)
    dist: dict[str, Any] = {}
    if "step" in active or step_disturbance is not None:
        t0, force = step_disturbance if step_disturbance is not None else SEED_STEP
        dist["step"] = [
            _number("step_disturbance time", t0),
            _triple("step_disturbance force", force),
        ]
    if "wind" in active or wind_range is not None:
        dist["wind"] = _pair(
            "wind_range", wind_range if wind_range is not None else DEFAULT_WIND_RANGE
        )
    if "gusts" in active or gusts is not None:
        dist["gusts"] = {str(k): _number(f"gusts[{k!r}]", v) for k, v in (gusts or {}).items()}
    cfg["disturbance"] = dist

    if domain_randomization:
        dr = {}
        for key, factors in domain_randomization.items():
            if key not in _DR_KEYS:
                raise InvalidParameterError(
                    f"unknown domain_randomization key {key!r}; expected {', '.join(_DR_KEYS)}"
                )
            dr[key] = _pair(f"domain_randomization[{key!r}]", factors)
        cfg["randomization"] = dr

    reward_cfg: dict[str, Any] = {}
    if q_position is not None:
        reward_cfg["q_position"] = _triple("q_position", q_position)
    if q_attitude is not None:
        reward_cfg["q_attitude"] = _triple("q_attitude", q_attitude)
    for key, weight in (
        ("r_input", r_input),
        ("scale", reward_scale),
        ("termination_penalty", termination_penalty),
    ):
        if weight is not None:
            reward_cfg[key] = _number(key, weight)
    if reward is not None:
        if reward not in _REWARD_KINDS:
            raise InvalidParameterError(
                f"reward must be one of {', '.join(map(repr, _REWARD_KINDS))}, got {reward!r}"
            )
        reward_cfg["kind"] = reward
    for key, weight in (tracking_weights or {}).items():
        if key not in _TRACKING_KEYS:
            raise InvalidParameterError(
                f"unknown tracking_weights key {key!r}; expected {', '.join(_TRACKING_KEYS)}"
            )
        reward_cfg[_TRACKING_KEYS[key]] = _number(f"tracking_weights[{key!r}]", weight)
    cfg["reward"] = reward_cfg

    term: dict[str, Any] = {}
    if max_tilt is not None:
        term["max_tilt"] = _number("max_tilt", max_tilt)
    if max_position_error is not None:
        term["max_position_error"] = _number("max_position_error", max_position_error)
    cfg["termination"] = term

    if params is not None:
        if hasattr(params, "to_dict"):
            params = params.to_dict()
        if not isinstance(params, Mapping):
            raise InvalidParameterError(f"`params` must be a dict or QuadParams, got {params!r}")
        cfg["params"] = {str(k): _number(f"params[{k!r}]", v) for k, v in params.items()}
    return cfg
