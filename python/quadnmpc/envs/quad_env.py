"""The quadcopter tracking environment: a Gymnasium ``Env`` over the Rust batch with one env."""

# The Gymnasium-style tables of the class docstring are wider than the line limit.
# ruff: noqa: E501

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from quadnmpc._core import BatchEnv, InvalidParameterError, Reference
from quadnmpc.envs._common import (
    action_space,
    check_expert,
    enclosing_time_limit,
    make_core,
    observation_space,
    reset_state_option,
    rust_seed,
    state_row,
)
from quadnmpc.envs._config import episode_limit

__all__ = ["QuadEnv", "observation_names", "rust_seed"]


def observation_names(
    lookahead: int,
    obstacles: int = 0,
    history: int = 0,
    neighbours: int = 0,
    estimate: bool = False,
) -> list[str]:
    """Names of the observation entries, in order (see the observation table of :class:`QuadEnv`),
    with ``obstacles`` observed surfaces (``obstacles.observe`` of an obstacle env), then
    ``neighbours`` nearest other vehicles of the world (``nb{i}_dx … nb{i}_dvz``, ``nb{i}_present``;
    ``swarm.neighbours`` of a multi-vehicle env), then ``history`` past steps (``h{j}_a1 …
    h{j}_a4``, ``h{j}_d_x_err …``, newest first), then with ``estimate`` the observer's estimate
    (``est_fx … est_k_yaw``, an env with ``estimator=``)."""
    names = [
        "x_err", "y_err", "z_err", "roll", "pitch", "yaw",
        "vx_err", "vy_err", "vz_err", "roll_rate", "pitch_rate", "yaw_rate",
    ]  # fmt: skip
    for j in range(1, lookahead + 1):
        names += [f"ref{j}_dx", f"ref{j}_dy", f"ref{j}_dz"]
    for i in range(1, obstacles + 1):
        names += [f"obs{i}_dx", f"obs{i}_dy", f"obs{i}_dz", f"obs{i}_clearance"]
    for i in range(1, neighbours + 1):
        names += [f"nb{i}_{e}" for e in ("dx", "dy", "dz", "dvx", "dvy", "dvz", "present")]
    for j in range(1, history + 1):
        names += [f"h{j}_a{r}" for r in range(1, 5)] + [f"h{j}_d_{n}" for n in names[:12]]
    if estimate:
        names += ["est_fx", "est_fy", "est_fz", "est_tx", "est_ty", "est_tz",
                  "est_k_thrust", "est_k_roll", "est_k_pitch", "est_k_yaw"]  # fmt: skip
    return names


class QuadEnv(gym.Env):
    r"""
    ## Description

    The quadcopter of the seed paper (Newton–Euler model, ``m = 2 kg``, ``I = diag(1.2, 1.2,
    2.3) kg·m²``, ``L = 0.25 m``, ``α = 1``, ``β = 0.2``; z up) must track a reference
    trajectory: the seed's climbing spiral ``(sin t, cos t, t)``, its horizontal figure-8
    ``(sin t, sin t·cos t, 1)`` or hover at ``(0, 0, 1)``. The plant is integrated in Rust
    (RK4, ``substeps`` per control period ``T = 0.1 s``, input and disturbance held over the
    period). Ids: ``quadnmpc/Spiral-v0``, ``quadnmpc/Figure8-v0``, ``quadnmpc/Hover-v0``.

    This class is a batch of one of ``quadnmpc._core.BatchEnv``; the vector envs
    (:class:`quadnmpc.vector.QuadVectorEnv`, :class:`quadnmpc.sb3.QuadVecEnv`) step many of the
    same environments in one Rust call and produce identical episodes for identical seeds.

    ## Action Space

    ``Box(-1, 1, (4,), float32)``: one value per rotor, mapped piecewise linearly onto the rotor
    input ``U = w²`` [rad²/s²]: ``-1 → U_min``, ``0 → m·g/(4α)`` (hover of the nominal vehicle,
    4.905), ``+1 → U_max``. Values outside [-1, 1] are clipped. With ``action_mode="raw"`` the
    space is ``Box(U_min, U_max, (4,), float32)`` and the action is ``U`` itself (clipped).

    | Num | Action            | Min | Max | Name | Unit (after the map) |
    |-----|-------------------|-----|-----|------|----------------------|
    | 0   | rotor 1 input U₁  | -1  | 1   | `u1` | rad²/s²              |
    | 1   | rotor 2 input U₂  | -1  | 1   | `u2` | rad²/s²              |
    | 2   | rotor 3 input U₃  | -1  | 1   | `u3` | rad²/s²              |
    | 3   | rotor 4 input U₄  | -1  | 1   | `u4` | rad²/s²              |

    The rotors act through the seed's mixer: ``F_z = α ΣU``, ``M_x = Lα(U₄ − U₂)``,
    ``M_y = Lα(U₁ − U₃)``, ``M_z = β(U₁ − U₂ + U₃ − U₄)``.

    Actions must have shape ``(4,)`` and a float dtype (float32, or float64 which is converted);
    a wrong shape or dtype raises ``quadnmpc.ShapeError`` and NaN/∞ raises
    ``quadnmpc.NonFiniteError`` (both ``ValueError``), leaving the env unchanged.

    ## Observation Space

    ``Box(-inf, inf, (12 + 3K,), float32)`` with ``K = lookahead`` (default 5, so 27 values).
    ``p_r``, ``v_r`` are the reference position and velocity at the current time ``t``; the
    look-ahead points are ``T_l = lookahead_stride · T`` apart.

    | Num          | Observation                     | Min  | Max | Name         | Unit  |
    |--------------|---------------------------------|------|-----|--------------|-------|
    | 0            | x − x_r(t)                      | -Inf | Inf | `x_err`      | m     |
    | 1            | y − y_r(t)                      | -Inf | Inf | `y_err`      | m     |
    | 2            | z − z_r(t)                      | -Inf | Inf | `z_err`      | m     |
    | 3            | roll φ                          | -Inf | Inf | `roll`       | rad   |
    | 4            | pitch θ                         | -Inf | Inf | `pitch`      | rad   |
    | 5            | yaw ψ                           | -Inf | Inf | `yaw`        | rad   |
    | 6            | ẋ − ẋ_r(t)                      | -Inf | Inf | `vx_err`     | m/s   |
    | 7            | ẏ − ẏ_r(t)                      | -Inf | Inf | `vy_err`     | m/s   |
    | 8            | ż − ż_r(t)                      | -Inf | Inf | `vz_err`     | m/s   |
    | 9            | roll rate φ̇                    | -Inf | Inf | `roll_rate`  | rad/s |
    | 10           | pitch rate θ̇                   | -Inf | Inf | `pitch_rate` | rad/s |
    | 11           | yaw rate ψ̇                     | -Inf | Inf | `yaw_rate`   | rad/s |
    | 12 + 3(j−1)  | x_r(t + j·T_l) − x, j = 1 … K   | -Inf | Inf | `ref{j}_dx`  | m     |
    | 13 + 3(j−1)  | y_r(t + j·T_l) − y              | -Inf | Inf | `ref{j}_dy`  | m     |
    | 14 + 3(j−1)  | z_r(t + j·T_l) − z              | -Inf | Inf | `ref{j}_dz`  | m     |

    ``observation_names(K)`` lists the names. The full 12-state is in ``info["state"]``.

    With obstacles (``obstacles=``; ids ``quadnmpc/Forest-v1``, ``quadnmpc/Figure8Pillars-v1``,
    ``quadnmpc/Gates-v1``) the observation ends with ``4·M`` more entries (``M`` =
    ``observe``, default 4): for each of the ``M`` surfaces nearest to the vehicle within
    ``range`` (3 m), nearest first, the vector from the vehicle to the surface's nearest point
    ``obs{i}_dx, obs{i}_dy, obs{i}_dz`` [m] and the clearance ``obs{i}_clearance`` [m] (signed
    distance minus the vehicle radius 0.3 m); absent surfaces read ``(0, 0, 0, range)``. The
    ground plane (z = 0) is a surface. Every step's ``info`` has ``cost`` (1 on a step that ends
    in collision, else 0: Safety-Gymnasium's convention) and ``clearance`` (to the nearest
    surface, +inf without obstacles).

    With ``history=k`` the observation ends with ``16·k`` more entries: for each of the last
    ``k`` steps, newest first, the action executed in it (after the map's clipping, in action
    units: ``h{j}_a1 … h{j}_a4``) and the change it made to entries 0–11 (``h{j}_d_x_err …
    h{j}_d_yaw_rate``); zeros before an episode's first steps. A policy sees from them what the
    state alone does not show: a push (the velocity changes more than the thrust explains), a
    heavier vehicle, a weaker rotor. ``observation_names(K, obstacles=M, history=k)`` names them.

    With ``estimator=True`` the observation ends with 10 more entries: the estimate of the tuned
    NMPC's disturbance observer, run in the env on the measured states (noise included) with
    the nominal model, as the NMPC expert runs it — the external force over the nominal mass
    ``est_fx, est_fy, est_fz`` [m/s²], the torque over the nominal inertias ``est_tx … est_tz``
    [rad/s²] (zero unless ``estimate_torque``) and the input-gain factors minus 1
    ``est_k_thrust … est_k_yaw`` (thrust over mass and the moments over inertia relative to the
    model: a lighter vehicle or stronger rotors read > 0). Zeros at an episode's start. A
    policy then sees the push and the mismatched plant the expert reacts to, where ``history``
    leaves it to infer them. A mapping sets the observer (e.g. ``{"gain": 0.5}``).

    ## Rewards

    The negative NMPC stage cost of the seed (``Q = diag(5,5,5,1,1,1)`` on position and attitude
    error, ``R = 0.1·I`` on the absolute input), scaled:

    ``reward = −reward_scale · (e_pᵀ Q_p e_p + e_aᵀ Q_a e_a + r_input · UᵀU)``

    and on the step ``k`` that terminates (not on truncation) additionally
    ``− termination_penalty · max(max_episode_steps − k, 1)``

    with ``e_p = p − p_r(t+T)`` and ``e_a = (φ, θ, ψ − ψ_r)`` of the state after the step and
    ``U`` the applied input. ``reward_scale`` defaults to 0.01: hovering on the reference earns
    about −0.096 per step (the input term alone is 9.62), 1 m of position error costs another
    −0.05. So, for an episode that does not terminate, ``−return / reward_scale`` is the seed's
    cost ``J`` of the flown episode, on the same scale as the NMPC's objective. The termination
    penalty (default 1 per remaining step, about the reward of flying on 4.5 m off the
    reference at hover input) makes crashing worse than flying on anywhere inside the limits at
    moderate inputs, so a policy is not paid for ending an episode early. The unscaled terms are
    in ``info``: ``cost_position``, ``cost_attitude``, ``cost_input``.

    ``reward="tracking"`` (the ``-v1`` ids) pays for tracking and for staying in the air:

    ``reward = alive − w_p·σ(|e_p|/s_p) − w_v·σ(|e_v|) − w_a·σ(|e_a|) − w_u·mean((U/U_hover − 1)²)``

    with ``σ(e) = e / (1 + e)`` (linear near 0, below 1; errors in m, m/s, rad), ``e_v`` the
    velocity error and the weights of ``tracking_weights`` (``alive`` 1, ``position`` 0.6,
    ``velocity`` 0.15, ``attitude`` 0.15, ``input`` 0.1; ``position_scale`` ``s_p`` 1 m, the
    error that costs half of ``w_p``): every step flown earns more than 0, so
    ending an episode early never pays, and the ``-v1`` ids need no termination penalty (they set
    it to 0). The
    seed's cost terms stay in ``info`` under either reward, so ``J`` is always reported.

    ## A new reference every episode: ``task="track"``

    ``task="track"`` (the ``quadnmpc/Track-v1`` id) draws each episode's reference at its reset,
    first of all from the env's generator: with probability ``seed_tasks`` (default 0.25) the
    spiral, the figure-8 or hover at (0, 0, 1), equally likely; otherwise
    ``Reference.random(s)`` of a drawn seed ``s`` (a smooth sum of sinusoids from (0, 0, 1)
    within 1.5 m/s, 2.5 m/s² and 5 m/s³). ``task={"track": {"seed_tasks": 0.5, "max_speed":
    1.0}}`` changes the share and the ``Reference.random`` limits. The observation is the same
    as for any task (the errors and the look-ahead against the episode's reference), so one
    policy can learn to fly any reference; ``BatchEnv.episode_reference(i)`` returns the
    episode's reference.

    ## Starting State

    ``randomize_init=False`` (default, for evaluation): the seed's ``X(0) = 0`` at trajectory
    phase 0 (the spiral and figure-8 references start 1 m away). ``randomize_init=True`` (for
    training): the phase is uniform in [0, 2π) s (periodic tasks, if ``random_phase``) and the
    state is the reference state at that phase plus uniform offsets of half-width ``init_noise``
    (position 0.5 m, attitude 0.2 rad, velocity 0.5 m/s, rates 0.2 rad/s); with
    ``seed_start_probability`` ``p > 0``, a reset starts from the seed's ``X(0) = 0`` at phase 0
    instead with probability ``p`` (the evaluation start, 1 m off the reference, lies outside the
    random starts). Parameters (domain
    randomisation), wind and the gust schedule are drawn at the same reset. All randomness comes
    from a xoshiro256++ generator in Rust seeded from ``self.np_random`` when ``reset`` is given
    a seed (and on the first reset); unseeded resets continue that generator.

    ## Episode End

    Termination: a non-finite state (the state stays at its last finite value; reason
    ``"non_finite"``), a finite state whose observation or cost does not fit in float32
    (``"overflow"``; observation and reward stay finite), tilt ``acos(cos φ cos θ)`` above
    ``max_tilt`` (default 1.4 rad ≈ 80°; ``"tilt"``) or position error above
    ``max_position_error`` (default 5 m; ``"position_error"``), or a collision with an obstacle
    (clearance < 0, ``"collision"``; unless ``terminate_on_collision`` is False).
    Truncation: after the episode length (``"time_limit"``). ``info["done_reason"]`` names the
    reason (``"none"`` while the episode goes on).

    The episode length has one owner. Under ``gymnasium.make`` it is the ``TimeLimit`` wrapper's
    (the registry's 300 = 30 s, the seed's simulation, or ``make(..., max_episode_steps=n)``;
    ``-1`` means no limit and no wrapper); the env reads it from the wrapper at every reset, so
    its own truncation, reason, termination penalty and gust horizon agree with it. Constructed
    directly, the env's ``max_episode_steps`` argument sets it (default 300, ``-1``: no limit).

    ## Arguments

    ``gymnasium.make("quadnmpc/Figure8-v0", **kwargs)``; every argument is keyword-only. ``None``
    means the Rust default (shown; ``QuadEnv.config`` lists all values in force).

    | Parameter              | Type                    | Default        | Description |
    |------------------------|-------------------------|----------------|-------------|
    | `task`                 | str, Reference or dict  | `"figure8"`    | `"spiral"`, `"figure8"`, `"hover"`, `"line"` (the obstacle tasks' 20 s line along x at 1 m/s), a `Reference` (e.g. `Reference.from_samples`), or `"track"` / `{"track": {...}}`: a new reference every episode (see below) |
    | `render_mode`          | str \| None             | `None`         | `"rgb_array"` (image of vehicle, path, reference) or `"human"` |
    | `lookahead`            | int                     | 5              | number K of future reference points in the observation |
    | `lookahead_stride`     | int                     | 1              | spacing of those points in control periods |
    | `action_mode`          | str                     | `"normalized"` | `"normalized"` ([-1, 1] map), `"raw"` (U itself) or `"relative"` (U = U_hover·(1 + action_scale·a); the `-v1` ids) |
    | `action_scale`         | float                   | 0.5            | with `"relative"`: input change per unit of action, relative to hover |
    | `action_gain`          | float                   | 1.0            | with `"relative"`: slope at hover, as a share of `action_scale`: U = U_hover·(1 + action_scale·(g·a + (1 − g)·a³)), g in (0, 1] |
    | `randomize_init`       | bool                    | `False`        | seed's X(0) = 0 (False) or a random state and phase (True) |
    | `init_noise`           | dict                    | see above      | half-widths: `position`, `attitude`, `velocity`, `rates` |
    | `random_phase`         | bool                    | `True`         | with `randomize_init`, draw the trajectory phase |
    | `seed_start_probability` | float                 | 0              | with `randomize_init`, probability that a reset starts from the seed's `X(0) = 0` at phase 0 instead |
    | `disturbance`          | str \| list[str] \| None | `None`        | any of `"step"` (the seed's), `"wind"`, `"gusts"` |
    | `step_disturbance`     | (float, 3 floats)       | `(15, (5,0,0))`| start [s] and force [N] of the step |
    | `wind_range`           | (float, float)          | `(0, 2)`       | constant wind force magnitude range [N], random horizontal direction |
    | `gusts`                | dict                    | `{}`           | `max_force` 3 N, `min_duration` 0.5 s, `max_duration` 2 s, `calm_probability` 0.5 |
    | `domain_randomization` | dict                    | `None`         | factor ranges on the nominal values: `mass`, `inertia` (per axis), `thrust_coeff`, `drag_coeff`, e.g. `{"mass": (0.8, 1.2)}` |
    | `substeps`             | int                     | 4              | RK4 substeps per control period |
    | `integrator`           | str                     | `"rk4"`        | `"rk4"` or `"euler"` |
    | `dt`                   | float                   | 0.1            | control period T [s] |
    | `max_episode_steps`    | int                     | 300            | episode length when constructed directly (`-1`: no limit; under `gym.make`, `TimeLimit`'s) |
    | `q_position`           | 3 floats                | `(5, 5, 5)`    | position weights [1/m²] |
    | `q_attitude`           | 3 floats                | `(1, 1, 1)`    | attitude weights [1/rad²] |
    | `r_input`              | float                   | 0.1            | input weight |
    | `reward_scale`         | float                   | 0.01           | cost → reward multiplier |
    | `termination_penalty`  | float                   | 1              | per remaining step, subtracted on the terminating step |
    | `reward`               | str                     | `"cost"`       | `"cost"` (the seed's stage cost, the `-v0` ids) or `"tracking"` (the `-v1` ids, see Rewards) |
    | `tracking_weights`     | dict                    | see Rewards    | tracking reward: `alive` 1, `position` 0.6, `velocity` 0.15, `attitude` 0.15, `input` 0.1, `position_scale` 1 |
    | `max_tilt`             | float                   | 1.4            | tilt limit [rad] |
    | `max_position_error`   | float                   | 5              | position error limit [m] |
    | `u_min`, `u_max`       | float                   | 0, 100         | input bounds [rad²/s²] |
    | `params`               | dict \| QuadParams      | seed's table   | nominal parameters |
    | `measurement_noise`    | float \| 12 floats      | 0              | σ of Gaussian noise on the state the observation is built from (m, rad, m/s, rad/s); info `state`, rewards and experts see the true state |
    | `history`              | int                     | 0              | `k` past steps at the end of the observation: each the action executed (clipped, in action units) and the change it made to entries 0–11, newest first (see History below) |
    | `estimator`            | bool \| mapping         | None           | end the observation with the tuned NMPC's disturbance estimate (10 entries: force/mass, torque/inertia, input gains − 1), run on the measured states; a mapping overrides the observer's settings |
    | `obstacles`            | str, Scene or mapping   | None           | `"forest"`, `"pillars"`, `"gates"` (a new scene per episode from the env's RNG), a `Scene` (every episode), or the `ObstacleConfig` mapping (`scene`, `observe` = 4 nearest surfaces in the observation, `range` = 3 m, `terminate_on_collision` = True, `start_clearance` = 0.3 m: random starts redrawn until that clear of every obstacle, `expert_margin` = 0.1 m: the clearance the env's NMPC expert keeps); see Obstacles below |
    | `expert_in_info`       | bool                    | `False`        | add `info["expert_action"]`: the expert's action for the new state |
    | `expert`               | str                     | `"tuned"`      | `"tuned"` / `"paper"` NMPC preset, `"tuned-steady"` (no transient weights) or `"pid"`, each also `-privileged` (`"paper"` until 0.1: see CHANGELOG.md) |

    ## Info

    ``time`` [s], ``step``, ``state`` (12,), ``reference`` (12-state reference at ``time``),
    ``u`` (applied input, 4), the unscaled ``cost_position``, ``cost_attitude``, ``cost_input``,
    the signed reward terms ``reward_position``, ``reward_attitude``, ``reward_input``,
    ``reward_termination``, ``reward_velocity``, ``reward_alive`` (their sum, in this order, is
    the reward, exactly; the last two are 0 with ``reward="cost"``), ``done_reason``,
    and with ``expert_in_info`` ``expert_action`` (4,). The reset info has the same keys (zero
    costs, rewards and input).

    ## Copies

    ``pickle`` and ``copy.deepcopy`` copy the complete state (configuration, Rust generator,
    episode, ``np_random``): a copy steps exactly as the original would. Objects are not shared
    between threads: a call while another thread is inside one raises ``quadnmpc.StateError``.

    ## Version History

    * v0: initial version (the reward terms, the ``"time_limit"`` / ``"overflow"`` reasons and the
      episode length read from ``TimeLimit`` were added without changing any episode).
    * v1: learning settings (see ``V1_KWARGS``); the obstacle ids are v1 from the start.
      ``info["cost"]`` and ``info["clearance"]`` were added to every id without changing any
      episode.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        *,
        task: str | Reference | Mapping[str, Any] = "figure8",
        render_mode: str | None = None,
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
        params: Any = None,
        measurement_noise: float | Sequence[float] | None = None,
        obstacles: Any = None,
        history: int | None = None,
        estimator: bool | Mapping[str, Any] | None = None,
        expert_in_info: bool = False,
        expert: str = "tuned",
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidParameterError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.expert = check_expert(expert)
        #: The episode length given to the constructor (``"default"``: the Rust default).
        self._own_limit: int | None | str = (
            "default" if max_episode_steps is None else episode_limit(max_episode_steps)
        )
        self._core = make_core(
            1,
            task=task,
            lookahead=lookahead,
            lookahead_stride=lookahead_stride,
            action_mode=action_mode,
            action_scale=action_scale,
            action_gain=action_gain,
            randomize_init=randomize_init,
            init_noise=init_noise,
            random_phase=random_phase,
            seed_start_probability=seed_start_probability,
            disturbance=disturbance,
            step_disturbance=step_disturbance,
            wind_range=wind_range,
            gusts=gusts,
            domain_randomization=domain_randomization,
            substeps=substeps,
            integrator=integrator,
            dt=dt,
            max_episode_steps=max_episode_steps,
            q_position=q_position,
            q_attitude=q_attitude,
            r_input=r_input,
            reward_scale=reward_scale,
            termination_penalty=termination_penalty,
            reward=reward,
            tracking_weights=tracking_weights,
            max_tilt=max_tilt,
            max_position_error=max_position_error,
            u_min=u_min,
            u_max=u_max,
            params=params,
            measurement_noise=measurement_noise,
            obstacles=obstacles,
            history=history,
            estimator=estimator,
        )
        self._config: dict[str, Any] | None = None
        task_cfg = self.config["task"]
        #: The task's name (``"samples"`` for a reference given by its samples).
        self.task: str = task_cfg if isinstance(task_cfg, str) else next(iter(task_cfg))
        self.render_mode = render_mode
        self.expert_in_info = bool(expert_in_info)
        self.observation_space = observation_space(self._core)
        self.action_space = action_space(self.config)
        #: The episode length last read from an enclosing ``TimeLimit`` (see ``reset``).
        self._wrapper_limit: int | None = None
        self._seeded = False
        self._renderer: Any = None
        self._path: list[np.ndarray] = []

    # -- Gymnasium API -------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode.

        Args:
            seed: seeds ``self.np_random`` and, from it, the Rust generator; ``None`` continues
                the generator (seeded from entropy on the first reset).
            options: ``{"state": 12 floats}`` starts from that state instead of the drawn one.

        Returns:
            ``(observation, info)``.
        """
        state = reset_state_option(options, {"state"})
        x0 = None if state is None else state_row(state)
        super().reset(seed=seed)
        self._sync_episode_limit(enclosing_time_limit(self))
        if seed is not None or not self._seeded:
            self._core.seed([rust_seed(self.np_random)])
            self._seeded = True
        obs, info = self._core.reset1()
        if x0 is not None:
            self._core.set_state(0, x0)
            obs = self._core.observations()[0]
            info = self._core.info(0)
        if self.expert_in_info:
            info["expert_action"] = self._core.expert_actions(self.expert)[0]
        if self.render_mode is not None:
            self._path = [info["state"][:3].copy()]
            if self.render_mode == "human":
                self.render()
        return obs, info

    def _sync_episode_limit(self, wrapper: gym.wrappers.TimeLimit | None) -> None:
        """Make the core's episode length the one owner's: an enclosing ``TimeLimit``'s, else
        (under ``gym.make``, which gives the length to ``TimeLimit`` only) no limit, else the
        constructor's."""
        if wrapper is not None:
            self._wrapper_limit = int(wrapper._max_episode_steps)
            limit: int | None | str = self._wrapper_limit
        elif self._wrapper_limit is not None:
            limit = self._wrapper_limit  # reset directly, wrapped before: keep its length
        elif self.spec is not None:
            limit = None  # gym.make(..., max_episode_steps=-1): no TimeLimit, no limit
        else:
            limit = self._own_limit
        if limit == "default":
            return
        if limit != self.config["max_episode_steps"]:
            self._core.set_max_episode_steps(limit)
            self.config["max_episode_steps"] = limit

    @property
    def config(self) -> dict[str, Any]:
        """Every setting in force (a copy of the Rust ``EnvConfig``)."""
        if self._config is None:
            self._config = self._core.config()
        return self._config

    @property
    def max_episode_steps(self) -> int | None:
        """The episode length in force (``None``: no limit)."""
        return self.config["max_episode_steps"]

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` for one control period (see the class docstring).

        Raises:
            ShapeError, NonFiniteError: (``ValueError`` subclasses) for a bad action.
            StateError: (a ``RuntimeError``) before the first ``reset`` or after ``close``.
        """
        out = self._core.step1(action)
        if self.expert_in_info:
            out[4]["expert_action"] = self._core.expert_actions(self.expert)[0]
        if self.render_mode is not None:
            self._path.append(out[4]["state"][:3].copy())
            if self.render_mode == "human":
                self.render()
        return out

    def render(self) -> np.ndarray | None:
        """``rgb_array``: an (H, W, 3) uint8 image of the vehicle, its path, the reference and
        the episode's obstacles in view (wireframes); ``human``: draws it in a matplotlib window. ``None`` without a render mode."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode=...")
            return None
        from quadnmpc.envs._render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(human=self.render_mode == "human")
        info = self._core.info(0)
        # The reference 5 s back and ahead of now, the path of the last 10 s.
        now = float(info["time"])
        times = np.linspace(max(now - 5.0, 0.0), now + 5.0, 201)
        ref = self._core.reference_positions(0, [float(t) for t in times])
        path = np.asarray(self._path) if self._path else info["state"][None, :3]
        image = self._renderer.draw(
            state=info["state"], path=path, reference=ref, ref_now=info["reference"][:3],
            time=info["time"], title=self.task,
            obstacles=None if (scene := self._core.scene(0)) is None else scene.obstacles,
        )  # fmt: skip
        return image if self.render_mode == "rgb_array" else None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # a figure is not copied; the copy draws its own
        return state

    def close(self) -> None:
        """Release the Rust env and any figure; later ``step``/``reset`` raise ``StateError``."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._core.close()

    # -- Extras ---------------------------------------------------------------------------------

    @property
    def state(self) -> np.ndarray:
        """The true 12-state ``[x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]`` (a copy)."""
        return self._core.states()[0]

    @property
    def time(self) -> float:
        """Episode time [s]."""
        return float(self._core.times()[0])

    @property
    def core(self) -> BatchEnv:
        """The underlying ``quadnmpc._core.BatchEnv`` (a batch of one)."""
        return self._core

    def expert_action(self, kind: str | None = None) -> np.ndarray:
        """The action (in this env's action space) that the expert ``kind`` (``"tuned"``,
        ``"paper"`` or ``"pid"``; default: the ``expert`` argument, ``"tuned"`` unless given)
        applies in the current state.
        The expert keeps its warm start within an episode."""
        return self._core.expert_actions(kind or self.expert)[0]

    def action_to_input(self, action: Any) -> np.ndarray:
        """Rotor inputs ``U`` [rad²/s²] of an action (as ``step`` maps it)."""
        return np.asarray(self._core.action_to_input(action))

    def input_to_action(self, u: Any) -> np.ndarray:
        """The action that maps onto rotor inputs ``u`` [rad²/s²] (clipped to the bounds)."""
        return np.asarray(self._core.input_to_action(u), dtype=np.float32)
