"""Garbage in, typed (or argument-parsing) exceptions out: nothing may panic across the FFI.

pyo3 turns a Rust panic into ``pyo3_runtime.PanicException``, a ``BaseException`` that is not an
``Exception``. Every call below catches ``BaseException`` and checks the type: a panic always
fails; any other error must be one of :data:`ALLOWED` (a ``quadnmpc.QuadnmpcError``, or what
pyo3's argument parsing raises: ``TypeError``, ``OverflowError`` for an int out of the target
range); ``BatchEnv``'s out-of-order calls and bad indices are typed too (``StateError``,
``IndexOutOfRangeError``).

:data:`SITES` lists every public function, constructor and method of every class of
``quadnmpc._core``; :func:`test_every_public_name_is_fuzzed` fails when one is added without a
site here. Each site is called with each argument replaced in turn by every value of
:data:`GARBAGE` (or of the site's own list for that argument).

The shared-memory classes talk to one ``quadnmpc serve`` child of this module
(:func:`_shm_server`, started by the first site that needs it and stopped at exit); a site of
theirs may reuse one client across its garbage calls (:data:`_SHM_HELD`), as connecting costs
about 0.1 s. A valid :func:`quadnmpc._core.serve` never returns, so its site only ever passes an
invalid name. :func:`test_raw_requests_get_a_status` sends malformed raw requests to both services
of the server: each must be answered with a status.
"""

from __future__ import annotations

import itertools
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fuzzing import (
    ALLOWED,
    BAD,
    BATCH_ENV_ALLOWED,
    ENV_CONFIG,
    GARBAGE,
    GARBAGE_CONFIG,
    GARBAGE_COUNT,
    N,
    Site,
    _call,
    _cases,
    _env_accessors,
    _outcome,
    fresh_env,
    nmpc_result,
)
from shm_sites import (
    LABEL_PAYLOADS,
    RAW_PAYLOADS,
    SHM_SITES,
    _shm_server,
    fresh_shm,
    fresh_stream,
    held_expert,
    held_shm,
    release_held,
)

import quadnmpc as q
from quadnmpc import _core


@pytest.fixture(autouse=True)
def _release_shm():
    yield
    release_held()


Z12, Z4, Z3 = np.zeros(12), np.full(4, 4.905), np.zeros(3)
REF = q.Reference.figure8()
SCENE = q.Scene([{"kind": "box", "min": [1.0, 1.0, 0.0], "max": [2.0, 2.0, 1.0]}], ground=0.0)

SITES: dict[str, Site] = {
    # -- module functions
    "dynamics": Site(lambda: q.dynamics, (Z12, Z4), {"params": None, "force": Z3}),
    "dynamics_jacobians": Site(lambda: q.dynamics_jacobians, (Z12, Z4), {"params": None}),
    "step_jacobians": Site(
        lambda: q.step_jacobians,
        (Z12, Z4, 0.1),
        {"params": None, "method": "rk4", "force": Z3, "substeps": 1},
    ),
    "_params_from_dict": Site(lambda: _core._params_from_dict, ({"mass": 2.0},)),
    "_params_from_dict.value": Site(lambda: lambda v: _core._params_from_dict({"mass": v}), (2.0,)),
    "_bench_step_batch": Site(
        lambda: _core._bench_step_batch,
        (2, 1),
        {"states": np.zeros((2, 12)), "u": np.full((2, 4), 4.9), "dt": 0.01, "plant": None},
        garbage={1: GARBAGE_COUNT},
    ),
    "simulate": Site(
        lambda: q.simulate,
        (q.Pid(), "hover"),
        {
            "disturbance": None,
            "duration": 0.3,
            "dt": 0.1,
            "initial_state": Z12,
            "plant": None,
            "metrics": None,
            "measurement_noise": np.full(12, 0.01),
            "noise_seed": 1,
        },  # fmt: skip
        garbage={"duration": [v for v in GARBAGE if not (isinstance(v, int) and v > 100)]},
    ),
    "simulate.nmpc": Site(
        lambda: q.simulate,
        (q.Nmpc("tuned"), "figure8"),
        {"duration": 0.3, "initial_state": Z12},
        garbage={"duration": [v for v in GARBAGE if not (isinstance(v, int) and v > 100)]},
    ),
    "simulate.metrics": Site(
        lambda: lambda v: q.simulate(q.Pid(), "hover", duration=0.3, metrics={"threshold": v}),
        (0.05,),
    ),
    "simulate.policy_output": Site(
        lambda: lambda v: q.simulate(lambda t, x, r: v, "hover", duration=0.3), (Z4,)
    ),
    # -- QuadParams
    "QuadParams": Site(lambda: lambda v: q.QuadParams(mass=v), (2.0,)),
    "QuadParams.replace": Site(lambda: lambda v: q.QuadParams().replace(gravity=v), (9.81,)),
    "QuadParams.to_dict": Site(lambda: q.QuadParams().to_dict),
    "QuadParams.eq": Site(lambda: q.QuadParams().__eq__, (q.QuadParams(),)),
    # -- Plant
    "Plant": Site(
        lambda: q.Plant,
        (),
        {"params": None, "substeps": 8, "integrator": "rk4", "parallel_threshold": 64},
        garbage={"substeps": GARBAGE_COUNT, "parallel_threshold": GARBAGE},
    ),
    "Plant.step": Site(
        lambda: q.Plant().step,
        (np.zeros((2, 12)), np.full((2, 4), 4.9), 0.1),
        {"force": np.zeros((2, 3))},
    ),  # fmt: skip
    "Plant.step.single": Site(lambda: q.Plant().step, (Z12, Z4, 0.1), {"force": Z3}),
    "Plant.step_inplace": Site(
        lambda: q.Plant().step_inplace,
        (np.zeros((2, 12)), np.full((2, 4), 4.9), 0.1),
        {"force": np.zeros((2, 3))},
    ),
    # -- Reference
    "Reference.hover": Site(lambda: q.Reference.hover, (), {"position": Z3, "yaw": 0.0}),
    "Reference.from_samples": Site(
        lambda: q.Reference.from_samples,
        (np.array([0.0, 1.0, 2.0]), np.zeros((3, 3))),
        {"yaw": np.zeros(3)},
    ),
    "Reference.by_name": Site(lambda: q.Reference.by_name, ("spiral",)),
    "Reference.random": Site(
        lambda: q.Reference.random,
        (3,),
        {"duration": 5.0, "max_speed": 1.0, "start": [0.0, 0.0, 1.0]},
    ),
    "Reference.shifted": Site(lambda: REF.shifted, ([0.0, 0.5, 0.2],)),
    "Reference.spiral": Site(lambda: q.Reference.spiral),
    "Reference.figure8": Site(lambda: q.Reference.figure8),
    "Reference.position": Site(lambda: REF.position, (1.0,)),
    "Reference.velocity": Site(lambda: REF.velocity, (1.0,)),
    "Reference.acceleration": Site(lambda: REF.acceleration, (1.0,)),
    "Reference.yaw": Site(lambda: REF.yaw, (1.0,)),
    "Reference.state": Site(lambda: REF.state, (1.0,), {"attitude": "flat", "params": None}),
    "Reference.samples.position": Site(
        lambda: q.Reference.from_samples([0.0, 1.0], np.zeros((2, 3))).position, (0.5,)
    ),
    "Reference.line": Site(lambda: q.Reference.line, (Z3, [1.0, 0.0, 0.0], 5.0)),
    # -- Scene
    "Scene": Site(
        lambda: q.Scene,
        ([{"kind": "sphere", "center": [1.0, 0.0, 1.0], "radius": 0.2}],),
        {"ground": 0.0, "vehicle_radius": 0.3},
    ),
    "Scene.obstacle": Site(
        lambda: lambda c, r: q.Scene([{"kind": "cylinder", "center": c, "radius": r}]),
        ([0.0, 0.0], 0.2),
    ),
    "Scene.from_dict": Site(lambda: q.Scene.from_dict, ({"obstacles": [], "ground": 0.0},)),
    "Scene.forest": Site(lambda: q.Scene.forest, (REF, 3), {"count": 4, "gap": 0.5}),
    "Scene.pillars_on": Site(
        lambda: q.Scene.pillars_on, (REF, [1.0, 2.0]), {"radius": 0.1, "ground": 0.0}
    ),
    "Scene.random_pillars_on": Site(
        lambda: q.Scene.random_pillars_on, (REF, 3), {"count": 2, "span": (0.5, 6.0)}
    ),
    "Scene.gates": Site(lambda: q.Scene.gates, (REF, [1.0]), {"width": 1.0, "frame": 0.1}),
    "Scene.clearance": Site(lambda: SCENE.clearance, (np.zeros((2, 3)),)),
    "Scene.gradient": Site(lambda: SCENE.gradient, (Z3,)),
    "Scene.nearest": Site(lambda: SCENE.nearest, (Z3,), {"k": 2, "reach": 1.0}),
    "Scene.safety": Site(lambda: SCENE.safety, (np.zeros((3, 3)),), {"margin": 0.1}),
    "Scene.check_free": Site(lambda: SCENE.check_free, ([0.0, 0.0, 1.0],)),
    "Scene.merged": Site(lambda: SCENE.merged, (SCENE,)),
    "Scene.to_dict": Site(lambda: SCENE.to_dict),
    # -- Disturbance
    "Disturbance.none": Site(lambda: q.Disturbance.none),
    "Disturbance.seed_step": Site(
        lambda: q.Disturbance.seed_step, (), {"axis": [1, 0, 0], "amplitude": 5.0, "t_start": 15.0}
    ),
    "Disturbance.constant": Site(lambda: q.Disturbance.constant, (Z3,), {"torque": Z3}),
    "Disturbance.piecewise": Site(lambda: q.Disturbance.piecewise, ([(1.0, Z3)],)),
    "Disturbance.piecewise.segment": Site(
        lambda: lambda t, w: q.Disturbance.piecewise([(t, w), (2.0, np.zeros(6))]), (1.0, Z3)
    ),
    "Disturbance.wrench_at": Site(lambda: q.Disturbance.seed_step().wrench_at, (1.0,)),
    "Disturbance.force_at": Site(lambda: q.Disturbance.seed_step().force_at, (1.0,)),
    "Disturbance.is_none": Site(lambda: q.Disturbance.seed_step().is_none),
    "Disturbance.properties": Site(
        lambda: lambda t: (lambda d: (d.segments, d.onset))(q.Disturbance.seed_step(t_start=t)),
        (15.0,),
    ),
    # -- Pid
    "Pid": Site(lambda: lambda v: q.Pid(kp_xy=v), (1.0,)),
    "Pid.params": Site(lambda: lambda v: q.Pid(params=v), (q.QuadParams(),)),
    "Pid.control": Site(lambda: q.Pid().control, (0.0, Z12, REF)),
    "Pid.call": Site(lambda: q.Pid(), (0.0, Z12, REF)),
    "Pid.reset": Site(lambda: q.Pid().reset),
    # -- Nmpc
    "Nmpc": Site(lambda: q.Nmpc, ("paper",), {"params": None, "reference": "figure8"}),
    "Nmpc.overrides": Site(
        lambda: lambda name, v: q.Nmpc("tuned", **{name: v}),
        ("horizon", 10),
        garbage={
            0: GARBAGE_COUNT,
            1: [v for v in GARBAGE if not (isinstance(v, int) and 100 < v < 2**64)],
        },
    ),
    "Nmpc.scene": Site(lambda: lambda s: q.Nmpc("tuned", scene=s), (SCENE,)),
    "Nmpc.set_scene": Site(lambda: q.Nmpc("tuned", scene=SCENE).set_scene, (SCENE,)),
    "Nmpc.set_moving_planes": Site(
        lambda: q.Nmpc("tuned", scene=SCENE).set_moving_planes,
        (np.zeros((1, 18, 3)), np.tile([1.0, 0.0, 0.0], (1, 18, 1))),
    ),
    "Nmpc.solve.scene": Site(
        lambda: q.Nmpc("tuned", scene=SCENE).solve, (np.r_[0.0, 0.0, 1.0, np.zeros(9)], 0.0, REF)
    ),
    "Nmpc.solve": Site(lambda: q.Nmpc("tuned").solve, (Z12, 0.0, "figure8")),
    "Nmpc.solve.no_reference": Site(lambda: q.Nmpc("paper").solve, (Z12, 0.0), base_raises=True),
    "Nmpc.solve_batch": Site(lambda: q.Nmpc("paper").solve_batch, (np.zeros((2, 12)), 0.0, REF)),
    "Nmpc.solve_batch.arrays": Site(
        lambda: q.Nmpc("paper", mode="rti").solve_batch,
        (np.zeros((2, 12)), np.zeros(2), np.zeros((2, N, 3))),
    ),
    "Nmpc.label_trajectory": Site(
        lambda: q.Nmpc("tuned").label_trajectory, (np.zeros((3, 12)), np.arange(3) * 0.1, REF)
    ),
    "Nmpc.label_trajectories": Site(
        lambda: q.Nmpc("tuned").label_trajectories,
        (np.zeros((3, 12)), np.arange(3) * 0.1, [2, 1], REF),
    ),
    "Nmpc.control": Site(lambda: q.Nmpc("paper").control, (0.0, Z12, REF)),
    "Nmpc.call": Site(lambda: q.Nmpc("paper"), (0.0, Z12, REF)),
    "Nmpc.set_disturbance_estimate": Site(
        lambda: q.Nmpc("tuned").set_disturbance_estimate, (np.zeros(6),)
    ),
    "Nmpc.reset": Site(lambda: q.Nmpc("tuned").reset),
    # -- the Rust forward pass of a trained MLP policy (obs_dim, action_dim read below)
    "MlpPolicy.new": Site(
        lambda: q.MlpPolicy,
        ([np.ones((5, 3)), np.ones((2, 5))], [np.zeros(5), np.zeros(2)]),
        {
            "activation": "relu",
            "obs_mean": np.zeros(3),
            "obs_var": np.ones(3),
            "epsilon": 1e-8,
            "clip_obs": 10.0,
            "low": -np.ones(2),
            "high": np.ones(2),
        },
    ),  # fmt: skip
    "MlpPolicy.call": Site(
        lambda: q.MlpPolicy([np.ones((5, 3)), np.ones((2, 5))], [np.zeros(5), np.zeros(2)]),
        (np.zeros((4, 3)),),
    ),
    # -- results: not constructible from Python; their accessors on real and fallback results
    "NmpcResult.new": Site(lambda: _core.NmpcResult, base_raises=True),
    "NmpcResult.fields": Site(
        lambda: (
            lambda state: [
                getattr(q.Nmpc("paper").solve(state, 0.0, "figure8"), name)
                for name in (
                    "u",
                    "status",
                    "cost",
                    "iterations",
                    "qp_iterations",
                    "solve_time",
                    "kkt_residual",
                    "fallback",
                    "x_pred",
                    "u_pred",
                    "disturbance",
                )
            ]
        ),  # fmt: skip
        (Z12,),
    ),
    "NmpcBatchResult.new": Site(lambda: _core.NmpcBatchResult, base_raises=True),
    "NmpcBatchResult.fields": Site(
        lambda: (
            lambda states: (lambda r: (r.u, r.status, r.fallback, len(r)))(
                q.Nmpc("paper").solve_batch(states, 0.0, "figure8")
            )
        ),
        (np.zeros((2, 12)),),
    ),
    "SimResult.new": Site(lambda: _core.SimResult, base_raises=True),
    "SimResult.fields": Site(
        lambda: (
            lambda x0: (
                lambda r: (
                    r.t,
                    r.states,
                    r.inputs,
                    r.reference,
                    r.wrench,
                    r.control_time,
                    r.position_errors,
                    r.info,
                    r.controller,
                    r.reference_name,
                    r.diverged,
                    r.dt,
                    r.duration,
                    len(r),
                    r.metrics(),
                )
            )(q.simulate(q.Pid(), "hover", duration=0.5, initial_state=x0))
        ),  # fmt: skip
        (Z12,),
    ),
    # -- BatchEnv
    "BatchEnv": Site(lambda: _core.BatchEnv, (ENV_CONFIG, 2), garbage={0: GARBAGE_CONFIG, 1: BAD}),
    "BatchEnv.seed": Site(lambda: fresh_env(False).seed, ([1, 2],)),
    "BatchEnv.seed_env": Site(lambda: fresh_env(False).seed_env, (0, 1), allowed=BATCH_ENV_ALLOWED),
    "BatchEnv.reset": Site(lambda: fresh_env().reset, (np.array([True, False]),)),
    "BatchEnv.reset1": Site(lambda: _core.BatchEnv(ENV_CONFIG, 1).reset1),
    "BatchEnv.reset1.batch": Site(lambda: fresh_env().reset1, allowed=BATCH_ENV_ALLOWED),
    "BatchEnv.step": Site(lambda: fresh_env().step, (np.zeros((2, 4), dtype=np.float32),)),
    "BatchEnv.step.before_reset": Site(
        lambda: fresh_env(False).step,
        (np.zeros((2, 4)),),
        allowed=BATCH_ENV_ALLOWED,
        base_raises=True,
    ),
    "BatchEnv.step1": Site(
        lambda: (lambda e: (e.reset1(), e.step1)[1])(_core.BatchEnv(ENV_CONFIG, 1)), (np.zeros(4),)
    ),
    "BatchEnv.info": Site(lambda: fresh_env().info, (0,), allowed=BATCH_ENV_ALLOWED),
    "BatchEnv.reference_positions": Site(
        lambda: fresh_env().reference_positions, (0, [0.0, 1.0]), allowed=BATCH_ENV_ALLOWED
    ),
    "BatchEnv.params": Site(lambda: fresh_env().params, (0,), allowed=BATCH_ENV_ALLOWED),
    "BatchEnv.phase": Site(lambda: fresh_env().phase, (0,), allowed=BATCH_ENV_ALLOWED),
    "BatchEnv.episode_reference": Site(
        lambda: fresh_env().episode_reference, (0,), allowed=BATCH_ENV_ALLOWED
    ),
    "BatchEnv.track": Site(
        lambda: lambda spec: _core.BatchEnv({"task": {"track": spec}}, 1), ({"seed_tasks": 0.5},)
    ),
    "BatchEnv.set_state": Site(
        lambda: fresh_env().set_state, (0, [0.0] * 12), allowed=BATCH_ENV_ALLOWED
    ),
    "BatchEnv.set_autoreset": Site(lambda: fresh_env().set_autoreset, ("same_step",)),
    "BatchEnv.action_to_input": Site(lambda: fresh_env().action_to_input, ([0.0] * 4,)),
    "BatchEnv.input_to_action": Site(lambda: fresh_env().input_to_action, ([4.9] * 4,)),
    "BatchEnv.expert_actions": Site(lambda: fresh_env().expert_actions, ("tuned",)),
    "BatchEnv.expert_inputs": Site(
        lambda: (lambda e: (e.expert_actions("pid"), e.expert_inputs)[1])(fresh_env()),
        ("pid",),
    ),  # fmt: skip
    "BatchEnv.expert_solve_times": Site(
        lambda: (lambda e: (e.expert_actions("pid"), e.expert_solve_times)[1])(fresh_env()),
        ("pid",),
    ),  # fmt: skip
    "BatchEnv.accessors": Site(lambda: lambda: _env_accessors(fresh_env())),
    "BatchEnv.accessors.same_step": Site(
        lambda: lambda: _env_accessors(fresh_env(autoreset="same_step"))
    ),
    "BatchEnv.accessors.before_reset": Site(
        lambda: lambda: _env_accessors(fresh_env(False)), allowed=BATCH_ENV_ALLOWED
    ),
    "BatchEnv.after_close": Site(
        lambda: lambda v: (lambda e: (e.close(), e.step(v)))(fresh_env()),
        (np.zeros((2, 4)),),
        allowed=BATCH_ENV_ALLOWED,
        base_raises=True,
    ),
    "BatchEnv.infos": Site(lambda: fresh_env().infos, (False, np.array([True, False]))),
    "BatchEnv.infos.terminal": Site(lambda: fresh_env().infos, (True,), base_raises=True),
    "BatchEnv.info_list": Site(lambda: fresh_env().info_list, (False,)),
    "BatchEnv.info_snapshot": Site(
        lambda: fresh_env().info_snapshot, (False, np.array([True, False]), ["state"])
    ),
    "InfoSnapshot.value": Site(lambda: fresh_env().info_snapshot().value, ("done_reason",)),
    "InfoSnapshot.mask": Site(lambda: fresh_env().info_snapshot(mask=[True, False]).mask),
    "InfoSnapshot.keys": Site(lambda: lambda: (lambda s: (s.keys, s.num_envs))(
        fresh_env().info_snapshot(keys=["u"]))),  # fmt: skip
    "BatchEnv.set_max_episode_steps": Site(lambda: fresh_env().set_max_episode_steps, (50,)),
    "BatchEnv.from_bytes": Site(lambda: _core.BatchEnv.from_bytes, (fresh_env().to_bytes(),)),
    "BatchEnv.to_bytes": Site(lambda: fresh_env().to_bytes),
    "BatchEnv.reward_terms": Site(lambda: fresh_env().reward_terms),
    "BatchEnv.close_twice": Site(lambda: (lambda e: (e.close(), e.close))(fresh_env())[1]),
}


SITES.update(SHM_SITES)


def _config_garbage() -> list[Any]:
    """Garbage values for one key of the environment's configuration mapping."""
    return [None, "abc", "", 3, -1, 0, 2**64, 2**80, 1e308, -1e308, True, [], {}, [[1, 2], [3]],
            [1e308] * 3, [-1.0] * 3, [-1.0, 2.0], [2.0, -1.0], [0.0, 0.0], {"a": 1}]  # fmt: skip


def _set_path(cfg: dict[str, Any], path: tuple[str, ...], value: Any) -> dict[str, Any]:
    node = cfg
    for key in path[:-1]:
        node = node.setdefault(key, {})
    node[path[-1]] = value
    return cfg


def _env_with(path: tuple[str, ...]) -> Callable[[Any], Any]:
    def run(value: Any) -> Any:
        env = _core.BatchEnv(_set_path({}, path, value), 2)
        env.seed([1, 2])
        env.reset()
        env.step(np.zeros((2, 4), dtype=np.float32))
        env.expert_actions("pid")
        return env.observations()

    return run


def _leaves(d: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for key, value in d.items():
        if isinstance(value, dict) and value:
            out += _leaves(value, (*prefix, key))
        out.append((*prefix, key))
    return out


def _generated_sites() -> dict[str, Site]:
    """One site per named setting: every field, gain, NMPC setting, metric and env config key."""
    sites: dict[str, Site] = {}
    for name, value in q.QuadParams().to_dict().items():
        sites[f"QuadParams.{name}"] = Site(
            lambda n=name: lambda v: q.QuadParams(**{n: v}), (value,)
        )
    sites["QuadParams.unknown"] = Site(
        lambda: lambda v: q.QuadParams(unknown=v), (1.0,), base_raises=True
    )
    for name, value in q.Pid().gains.items():
        sites[f"Pid.gain.{name}"] = Site(
            lambda n=name: lambda v: q.Pid(**{n: v}).control(0.0, Z12, REF), (value,)
        )
    settings = q.Nmpc("tuned").settings
    for path in _leaves(settings):
        value = settings
        for key in path:
            value = value[key]

        def solve_with(v: Any, path: tuple[str, ...] = path) -> Any:
            nmpc = q.Nmpc("tuned", **_set_path({}, path, v))
            nmpc.solve(Z12, 0.0, "figure8")
            return nmpc.solve(Z12, 0.1, "figure8").u

        sites["Nmpc.setting." + ".".join(path)] = Site(
            lambda f=solve_with: f, (value,), garbage={0: GARBAGE_COUNT}
        )
    result = q.simulate(q.Pid(), "figure8", duration=1.0)
    for name in ("threshold", "recovery_threshold", "transient_s", "u_lo", "u_hi",
                 "disturbance_onset", "unknown"):  # fmt: skip
        sites[f"SimResult.metrics.{name}"] = Site(
            lambda n=name: lambda v: result.metrics(**{n: v}),
            (0.05,),
            base_raises=name == "unknown",
        )
    sites["SimResult.max_error_from"] = Site(lambda: result.max_error_from, (0.5,))
    config = _core.BatchEnv({}, 1).config()
    for path in _leaves(config):
        default = config
        for key in path:
            default = default[key]
        sites["BatchEnv.config." + ".".join(path)] = Site(
            lambda p=path: _env_with(p),
            (default,),
            garbage={0: _config_garbage() + [float("nan"), float("inf"), object()]},
        )
    return sites


SITES.update(_generated_sites())


#: Pickling every class (``__reduce__``): works, or a TypeError for the unpicklable ones.
PICKLED = {
    "QuadParams": q.QuadParams,
    "Plant": q.Plant,
    "Reference": q.Reference.spiral,
    "Disturbance": q.Disturbance.seed_step,
    "Pid": q.Pid,
    "Nmpc": q.Nmpc,
    "NmpcResult": nmpc_result,
    "NmpcBatchResult": lambda: q.Nmpc().solve_batch(np.zeros((1, 12)), 0.0, REF),
    "SimResult": lambda: q.simulate(q.Pid(), "hover", duration=0.3),
    "BatchEnv": fresh_env,
    "InfoSnapshot": lambda: fresh_env().info_snapshot(),
    "ShmBatchEnv": fresh_shm,
    "ShmReply": lambda: held_shm("pickle").reset().base,
    "ShmExpert": lambda: held_expert("pickle"),
    "ShmStream": fresh_stream,
}


def _problems(name: str, allowed: tuple[type[BaseException], ...]) -> list[str]:
    site = SITES[name]
    calls: list[tuple[int | str | None, Any]] = [(None, None), *_cases(site)]
    bad = []
    if not site.base_raises:
        try:
            site.make()(*site.args, **site.kwargs)
        except Exception as e:  # a miswired site: its garbage would never get past this error
            bad.append(f"{name}: the valid call raised {type(e).__name__}: {e}")
    for slot, value in calls:
        if slot is None:
            fn = lambda: site.make()(*site.args, **site.kwargs)  # noqa: E731
        else:
            fn = lambda slot=slot, value=value: _call(site, slot, value)  # noqa: E731
        problem = _outcome(fn, allowed)
        if problem:
            bad.append(f"{name}[{slot}={value!r:.40}]: {problem[:200]}")
    return bad


@pytest.mark.filterwarnings("ignore::numpy.exceptions.ComplexWarning")
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("name", list(SITES))
def test_no_panic_and_typed_errors(name):
    site = SITES[name]
    allowed = site.allowed
    bad = _problems(name, allowed)
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("name", list(PICKLED))
def test_pickling_does_not_panic(name):
    obj = PICKLED[name]()
    problem = _outcome(lambda: pickle.loads(pickle.dumps(obj)), ALLOWED)
    assert problem is None, problem


@pytest.mark.parametrize("label", [False, True], ids=["step", "label"])
def test_raw_requests_get_a_status(label):
    """Every malformed request to either service of the server is answered with a status (no
    answer within the timeout would be a request the server dropped or choked on), and the
    server lives on."""
    server = _shm_server()
    unanswered = []
    for k, payload in enumerate(LABEL_PAYLOADS if label else RAW_PAYLOADS):
        try:
            status, body = _core._shm_request(server.name, payload, label, timeout=5.0)
        except q.ServerError as e:
            unanswered.append(f"payload {k} ({payload[:24]!r}): {e}")
            continue
        assert isinstance(status, int) and isinstance(body, bytes)
    assert not unanswered, "\n".join(unanswered)
    assert server.process.poll() is None, server.stderr()
    assert _core.ShmExpert(server=server.name, timeout=5.0).server_info()["pid"] == server.pid


def test_every_public_name_is_fuzzed():
    """Each public function and class of ``quadnmpc._core`` has a site, and each of its public
    methods and properties is called or read somewhere in this file."""
    here = Path(__file__).parent
    covered = " ".join(SITES) + " ".join(
        (here / f).read_text() for f in (Path(__file__).name, "shm_sites.py", "fuzzing.py")
    )
    missing = []
    for name in dir(_core):
        obj = getattr(_core, name)
        if name.startswith("__") or not callable(obj):
            continue
        if isinstance(obj, type) and issubclass(obj, BaseException):
            continue
        if not isinstance(obj, type):
            if name not in SITES:
                missing.append(name)
            continue
        if not any(s == name or s.startswith(name + ".") for s in SITES):
            missing.append(name)
        for member in dir(obj):
            if member.startswith("_") and member not in ("__call__", "__len__"):
                continue
            if member in ("__call__", "__len__") and member not in vars(obj):
                continue
            token = {"__call__": "call", "__len__": "len("}.get(member, member)
            if token not in covered:
                missing.append(f"{name}.{member}")
    assert not missing, missing


def test_outcome_helper():
    """The checker itself: a PanicException (BaseException) and an untyped error are reported."""

    class PanicException(BaseException):
        pass

    def panic():
        raise PanicException("boom")

    def untyped():
        raise ValueError("plain")

    assert _outcome(panic, ALLOWED).startswith("PANIC")
    assert _outcome(untyped, ALLOWED).startswith("untyped")
    assert _outcome(lambda: q.dynamics([1], [2]), ALLOWED) is None  # ShapeError: allowed
    assert _outcome(lambda: q.QuadParams(mass="x"), ALLOWED) is None


# The original table of calls (kept: a few of them are not covered above).
PLANT = q.Plant()
DIST = q.Disturbance.seed_step()

CALLS = {
    "dynamics.state": lambda v: q.dynamics(v, np.zeros(4)),
    "dynamics.u": lambda v: q.dynamics(np.zeros(12), v),
    "dynamics.force": lambda v: q.dynamics(np.zeros(12), np.zeros(4), force=v),
    "jacobians": lambda v: q.dynamics_jacobians(v, v),
    "step_jacobians": lambda v: q.step_jacobians(np.zeros(12), np.zeros(4), v),
    "plant.step.state": lambda v: PLANT.step(v, np.zeros(4), 0.1),
    "plant.step.u": lambda v: PLANT.step(np.zeros((2, 12)), v, 0.1),
    "plant.step.force": lambda v: PLANT.step(np.zeros((2, 12)), np.zeros((2, 4)), 0.1, v),
    "plant.step_inplace": lambda v: PLANT.step_inplace(v, np.zeros(4), 0.1),
    "plant.step_inplace.u": lambda v: PLANT.step_inplace(np.zeros((2, 12)), v, 0.1),
    "plant.new": lambda v: q.Plant(substeps=v),
    "params": lambda v: q.QuadParams(mass=v),
    "ref.position": lambda v: REF.position(v),
    "ref.state": lambda v: REF.state(v),
    "ref.hover": lambda v: q.Reference.hover(position=v),
    "ref.samples": lambda v: q.Reference.from_samples(v, v),
    "ref.by_name": lambda v: q.Reference.by_name(v),
    "dist.wrench_at": lambda v: DIST.wrench_at(v),
    "dist.constant": lambda v: q.Disturbance.constant(v),
    "dist.piecewise": lambda v: q.Disturbance.piecewise([(1.0, v)]),
    "dist.seed_step": lambda v: q.Disturbance.seed_step(axis=v),
    "pid.gain": lambda v: q.Pid(kp_xy=v),
    "pid.control": lambda v: q.Pid().control(0.0, v, REF),
    "simulate.task": lambda v: q.simulate(q.Pid(), v, duration=0.2),
    "simulate.x0": lambda v: q.simulate(q.Pid(), "hover", duration=0.2, initial_state=v),
    "simulate.duration": lambda v: q.simulate(q.Pid(), "hover", duration=v),
    "simulate.policy_output": lambda v: q.simulate(lambda t, x, r: v, "hover", duration=0.2),
    "bench": lambda v: q._core._bench_step_batch(v, 1),
}


@pytest.mark.filterwarnings("ignore::numpy.exceptions.ComplexWarning")
@pytest.mark.parametrize("name,value", list(itertools.product(CALLS, range(len(BAD)))))
def test_no_panic(name, value):
    problem = _outcome(lambda: CALLS[name](BAD[value]), ALLOWED)
    assert problem is None, problem


def test_mlp_policy_sizes_and_non_finite_observations():
    p = q.MlpPolicy([np.ones((5, 3)), np.ones((2, 5))], [np.zeros(5), np.zeros(2)])
    assert (p.obs_dim, p.action_dim) == (3, 2)
    assert np.isnan(p(np.array([np.nan, 0.0, 0.0]))).all()
    assert p(np.full((2, 3), np.inf)).shape == (2, 2)


def test_estimator_readouts_stay_finite_after_bad_input():
    """``Nmpc.input_gains``, ``Nmpc.model_params`` and ``Nmpc.transient_weights_on`` after
    non-finite states and wrenches: the rejected data change none, and the first two stay
    finite and valid."""
    nmpc = q.Nmpc("tuned")
    nmpc.solve(Z12, 0.0, "figure8")
    nmpc.solve(Z12 + 0.01, 0.1, "figure8")
    gains, mass = nmpc.input_gains.copy(), nmpc.model_params.mass
    for bad in (np.full(12, np.nan), np.full(12, np.inf)):
        assert nmpc.solve(bad, 0.2, "figure8").fallback
    with pytest.raises(q.QuadnmpcError):
        nmpc.set_disturbance_estimate([np.nan] * 5)
    np.testing.assert_array_equal(nmpc.input_gains, gains)
    assert nmpc.model_params.mass == mass
    assert np.isfinite(nmpc.input_gains).all() and mass > 0
    # Nor do they switch the transient weights on; a finite but absurd velocity jump saturates
    # the force estimate, which does (after the estimator's first updates), with a valid input.
    assert nmpc.transient_weights_on is False
    for k in range(3, 6):
        nmpc.solve(Z12 + 0.01, 0.1 * k, "figure8")
    wild = Z12.copy()
    wild[6:9] = 1e6
    sol = nmpc.solve(wild, 0.6, "figure8")
    assert nmpc.transient_weights_on is True
    assert nmpc.transient_deadline_stage is None  # a trigger is confirmed one update later
    assert np.isfinite(sol.u).all() and ((sol.u >= 0) & (sol.u <= 100)).all()
