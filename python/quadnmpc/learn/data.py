"""Imitation data: expert rollouts on the batched envs, written as Minari datasets.

``quadnmpc collect --task figure8 --expert tuned --episodes 1000`` (or :func:`collect`) flies the
expert (``"paper"`` / ``"tuned"`` NMPC or ``"pid"``) on ``n_envs`` envs at a time in one Rust
batch, executes its action plus optional Gaussian noise (DART: the executed action is noisy, the
label is the expert's clean action), and writes the Minari dataset
``quadnmpc/<task>/<expert>-v0``. Per step, ``infos`` holds the expert's action, the true state
and the time (one entry more than actions: the reset's and every step's), so a learner can be
trained on the labels and evaluated on the states.

The envs are the ``-v1`` ones (their action space is the one a learner acts in) with random
starts, the obstacle tasks' too (``--task forest``: a new scene per episode, the expert avoids
it, and ``infos`` add the env's ``clearance`` and Safety-Gymnasium ``cost`` per step);
episode ``k`` is seeded ``seed + k`` the way ``QuadEnv.reset(seed=seed + k)`` seeds, so
``dataset.recover_environment()`` rebuilds the env and reset with an episode's seed replays its
start (and its scene). Needs the ``data`` extra (``minari[hdf5]``).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium.utils.seeding import np_random

from quadnmpc._core import InvalidParameterError
from quadnmpc._progress import Progress
from quadnmpc.envs import OBSTACLE_TASKS, rust_seed, task_settings
from quadnmpc.envs._common import check_expert, make_core

__all__ = [
    "Episode",
    "claim",
    "collect",
    "dataset_id",
    "dataset_settings",
    "env_id",
    "expert_nmpc",
    "relabel",
    "rollouts",
    "seeded_core",
    "write",
]

_NAMES = {"hover": "Hover", "figure8": "Figure8", "spiral": "Spiral"}


def env_id(task: str) -> str:
    """The ``-v1`` Gymnasium id of ``task`` (a task or an obstacle task of
    :data:`quadnmpc.envs.OBSTACLE_TASKS`)."""
    if task in OBSTACLE_TASKS:
        return OBSTACLE_TASKS[task]
    if task not in _NAMES:
        raise InvalidParameterError(
            f"unknown task {task!r}; expected one of {(*_NAMES, *OBSTACLE_TASKS)}"
        )
    return f"quadnmpc/{_NAMES[task]}-v1"


def dataset_id(task: str, expert: str) -> str:
    """``quadnmpc/<task>/<expert>-v0``."""
    return f"quadnmpc/{task}/{expert}-v0"


@dataclass
class Episode:
    """One recorded episode (``T`` steps): ``observations`` ``(T+1, d)``, ``actions`` (executed)
    ``(T, 4)``, ``rewards``, ``terminations``, ``truncations`` ``(T,)`` and ``infos`` with
    ``expert_action`` ``(T+1, 4)``, ``state`` ``(T+1, 12)``, ``time`` ``(T+1,)``."""

    seed: int
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    infos: dict[str, np.ndarray]


def rollouts(
    task: str,
    expert: str,
    episodes: int,
    *,
    noise: float = 0.0,
    n_envs: int = 64,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
) -> Iterator[Episode]:
    """Fly ``episodes`` expert episodes, ``n_envs`` at a time; yields them in seed order.

    Raises:
        InvalidParameterError: a bad task, expert, count or noise.
    """
    check_expert(expert)
    if episodes < 1 or n_envs < 1:
        raise InvalidParameterError("episodes and n_envs must be >= 1")
    if not (np.isfinite(noise) and noise >= 0):
        raise InvalidParameterError(f"noise must be a finite σ >= 0, got {noise!r}")
    env_id(task)
    settings = {**task_settings(task), **dict(env_kwargs or {})}
    rng = np.random.default_rng(seed)
    for start in range(0, episodes, n_envs):
        seeds = list(range(seed + start, seed + min(episodes, start + n_envs)))
        yield from _batch(settings, expert, seeds, noise, rng)


def seeded_core(settings: Mapping[str, Any], seeds: list[int]) -> Any:
    """A ``BatchEnv`` of ``len(seeds)`` envs, env ``i`` seeded as
    ``QuadEnv.reset(seed=seeds[i])`` seeds it."""
    core = make_core(len(seeds), **settings)
    core.seed([rust_seed(np_random(s)[0]) for s in seeds])
    return core


def _batch(
    settings: Mapping[str, Any],
    expert: str,
    seeds: list[int],
    noise: float,
    rng: Any,
    vehicles: int = 1,
) -> Iterator[Episode]:
    """Fly the rows seeded ``seeds`` to their episodes' ends; one :class:`Episode` per row. With
    ``vehicles = M > 1`` the rows are worlds of ``M`` consecutive vehicles: each episode's
    ``infos`` also hold ``agent`` (the vehicle's index in its world, per step) and
    ``world_states`` ``(T+1, M, 12)`` (every vehicle of its world), and its seed is the world's
    (its first row's: ``MultiQuadEnv.reset(seed=...)`` replays the world's start). With
    obstacles the ``infos`` also hold the env's ``clearance`` and ``cost`` per step."""
    m = len(seeds)
    core = seeded_core(settings, seeds)
    obs = [np.array(core.reset())]
    label = [np.array(core.expert_actions(expert))]
    states, times = [np.array(core.states())], [np.array(core.times())]
    safety = settings.get("obstacles") is not None
    clearance, cost = [], []

    def record_safety() -> None:
        if safety:
            info = core.infos()
            clearance.append(np.asarray(info["clearance"], dtype=np.float64))
            cost.append(np.asarray(info["cost"], dtype=np.float64))

    record_safety()
    actions, rewards, terms, truncs = [], [], [], []
    length = np.zeros(m, dtype=np.int64)
    alive = np.ones(m, dtype=bool)
    while alive.any():
        a = label[-1]
        if noise > 0:
            a = a + rng.normal(0.0, noise, a.shape)
        a = np.clip(a, -1.0, 1.0).astype(np.float32)
        o, r, te, tr = core.step(a)
        actions.append(a)
        rewards.append(np.array(r))
        terms.append(np.array(te))
        truncs.append(np.array(tr))
        obs.append(np.array(o))
        states.append(np.array(core.states()))
        times.append(np.array(core.times()))
        record_safety()
        length += alive
        alive &= ~(np.asarray(te) | np.asarray(tr))
        label.append(np.array(core.expert_actions(expert)))
    stack = {k: np.stack(v, axis=1) for k, v in (
        ("obs", obs), ("label", label), ("state", states), ("time", times), ("a", actions),
        ("r", rewards), ("te", terms), ("tr", truncs), ("clearance", clearance),
        ("cost", cost)) if v}  # fmt: skip
    for i, s in enumerate(seeds):
        t = int(length[i])
        infos = {
            "expert_action": stack["label"][i, : t + 1].astype(np.float32),
            "state": stack["state"][i, : t + 1],
            "time": stack["time"][i, : t + 1],
        }
        if safety:  # Safety-Gymnasium's per-step cost and the clearance, as the env's info
            infos["clearance"] = stack["clearance"][i, : t + 1]
            infos["cost"] = stack["cost"][i, : t + 1]
        if vehicles > 1:
            first = i - i % vehicles
            s = seeds[first]
            infos["agent"] = np.full(t + 1, i % vehicles, dtype=np.int64)
            world = stack["state"][first : first + vehicles, : t + 1]
            infos["world_states"] = np.ascontiguousarray(world.transpose(1, 0, 2))
        yield Episode(
            seed=s,
            observations=stack["obs"][i, : t + 1],
            actions=stack["a"][i, :t],
            rewards=stack["r"][i, :t],
            terminations=stack["te"][i, :t],
            truncations=stack["tr"][i, :t],
            infos=infos,
        )


def collect(
    task: str,
    expert: str,
    episodes: int,
    *,
    noise: float = 0.0,
    n_envs: int = 64,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    dataset: str | None = None,
    progress: bool | None = None,
    overwrite: bool = False,
) -> Any:
    """Fly the expert and write a Minari dataset (default id :func:`dataset_id`); returns the
    ``minari.MinariDataset``.

    ``env_kwargs`` changes the env on top of the ``-v1`` settings (e.g.
    ``{"domain_randomization": {"mass": (0.8, 1.2)}, "disturbance": "wind"}``); they are stored
    in the dataset's env spec, so ``recover_environment()`` rebuilds that env. ``eval_env`` is the
    same env from the seed's start (``randomize_init=False``).

    Raises:
        InvalidParameterError: a bad argument, or the dataset exists and not ``overwrite``.
    """
    import gymnasium as gym

    name = dataset or dataset_id(task, expert)
    claim(name, overwrite)
    kwargs = dict(env_kwargs or {})
    with warnings.catch_warnings():
        # The datasets are of the -v1 ids on purpose: Gymnasium's "out of date" (-v2 exists).
        warnings.filterwarnings("ignore", message=r".*is out of date", category=DeprecationWarning)
        env = gym.make(env_id(task), **kwargs)
        eval_env = gym.make(env_id(task), **{**kwargs, "randomize_init": False})
    items = rollouts(task, expert, episodes, noise=noise, n_envs=n_envs, seed=seed,
                     env_kwargs=kwargs)  # fmt: skip
    bar = Progress(episodes, f"quadnmpc collect {expert} on {task}", "episode", enabled=progress)
    kept = ("the true state, the time, the clearance and the cost" if task in OBSTACLE_TASKS
            else "the true state and the time")  # fmt: skip
    description = (
        f"{episodes} episodes of the {expert} expert on {env_id(task)} (random starts"
        f"{', action noise σ=' + str(noise) if noise else ''}); infos: the expert's clean "
        f"action, {kept} per step."
    )
    data = write(name, items, bar, algorithm=_algorithm(expert, noise), description=description,
                 env=env.spec, eval_env=eval_env.spec)  # fmt: skip
    env.close()
    eval_env.close()
    return data


def _algorithm(expert: str, noise: float) -> str:
    return f"{expert} expert" + (f", DART noise σ={noise}" if noise else "")


def claim(name: str, overwrite: bool) -> None:
    """Make room for the Minari dataset ``name``: delete it with ``overwrite``, else refuse.

    Raises:
        InvalidParameterError: the dataset exists and not ``overwrite``.
    """
    import minari

    if name in minari.list_local_datasets():
        if not overwrite:
            from minari.storage import get_dataset_path

            raise InvalidParameterError(
                f"dataset {name!r} exists (in {get_dataset_path(name)}): pass overwrite=True "
                "(--overwrite) to replace it, or another dataset id (--dataset)"
            )
        minari.delete_dataset(name)


def write(
    name: str,
    items: Iterator[Episode],
    bar: Progress,
    *,
    algorithm: str,
    description: str,
    env: Any = None,
    eval_env: Any = None,
    spaces: tuple[Any, Any] | None = None,
    settings: Mapping[str, Any] | None = None,
) -> Any:
    """Write ``items`` as the Minari dataset ``name`` (episode ``k`` has id ``k`` and the
    episode's seed), counting them on ``bar``; ``env`` / ``eval_env`` are Gymnasium specs, or
    ``spaces = (observation, action)`` for data of an env Gymnasium cannot make (the
    multi-vehicle worlds). ``settings`` (the env's arguments, JSON-able) are kept in the
    dataset's metadata as ``quadnmpc_settings`` (:func:`dataset_settings` reads them back)."""
    import json

    import minari
    from minari.data_collector import EpisodeBuffer

    buffers = []
    with bar:
        for k, e in enumerate(items):
            buffers.append(
                EpisodeBuffer(
                    id=k,
                    seed=e.seed,
                    observations=e.observations,
                    actions=e.actions,
                    rewards=e.rewards,
                    terminations=e.terminations,
                    truncations=e.truncations,
                    infos=e.infos,
                )
            )
            bar.update(1)
    observation_space, action_space = spaces or (None, None)
    with warnings.catch_warnings():
        # No permalink or e-mail to give for a locally collected dataset.
        warnings.filterwarnings("ignore", message=r"`(code_permalink|author_email)` is set to None")
        if env is None:
            # spaces instead (documented in the dataset's description and settings)
            warnings.filterwarnings("ignore", message=r"`eval_env` is set to None")
            warnings.filterwarnings("ignore", message=r"env_spec is None")
        data = minari.create_dataset_from_buffers(
            dataset_id=name,
            buffer=buffers,
            env=env,
            eval_env=eval_env,
            algorithm_name=algorithm,
            author="quadnmpc",
            description=description,
            requirements=["quadnmpc"],
            observation_space=observation_space,
            action_space=action_space,
        )
    if settings is not None:
        data.storage.update_metadata({"quadnmpc_settings": json.dumps(dict(settings))})
    return data


def dataset_settings(dataset: Any) -> dict[str, Any]:
    """The env arguments a dataset of :func:`collect` or :func:`quadnmpc.learn.swarm.collect`
    was flown with: its ``quadnmpc_settings`` metadata, else its env spec's arguments."""
    import json

    meta = dataset.storage.metadata
    if "quadnmpc_settings" in meta:
        return dict(json.loads(meta["quadnmpc_settings"]))
    env = dataset.recover_environment()
    settings = dict(env.spec.kwargs)
    env.close()
    return settings


def expert_nmpc(preset: str, env_config: Mapping[str, Any]) -> tuple[Any, Any]:
    """``(Nmpc, BatchEnv)``: the NMPC the env's ``preset`` expert is (the env's ``dt``, nominal
    parameters and the input bounds its action map reaches, ``BatchEnv.input_bounds``) and a
    one-env batch of that configuration (for its action map)."""
    from quadnmpc._core import BatchEnv, Nmpc, QuadParams

    if preset not in ("paper", "tuned"):
        raise InvalidParameterError(f"relabelling needs an NMPC preset, got {preset!r}")
    core = BatchEnv(dict(env_config), 1)
    lo, hi = core.input_bounds
    cfg = core.config()
    return Nmpc(preset, QuadParams(**cfg["params"]), dt=cfg["dt"], u_min=[lo] * 4,
                u_max=[hi] * 4), core  # fmt: skip


def relabel(
    dataset: Any, expert: str = "tuned", *, env_config: Mapping[str, Any] | None = None
) -> list[np.ndarray]:
    """Fresh labels of expert ``expert`` (``"paper"`` / ``"tuned"`` NMPC) for every recorded
    state of every episode: ``(T+1, 4)`` float32 actions per episode, in the env's action space.

    The DAgger-style relabelling of stored rollouts: all states go to
    :meth:`~quadnmpc.Nmpc.label_trajectories` in one call, each episode warm-started state by
    state (the labels of cold solves to the solver's tolerance), episodes in parallel.

    Arguments:
        dataset: a Minari dataset written by :func:`collect` (its env is recovered for the
            configuration), or a sequence of :class:`Episode` with ``env_config``.
        env_config: the env's configuration (``QuadEnv(...).config``); default the dataset's.

    Raises:
        InvalidParameterError: not an NMPC preset, or no configuration for a list of episodes.
    """
    if env_config is None:
        if not hasattr(dataset, "recover_environment"):
            raise InvalidParameterError("relabelling a list of episodes needs env_config")
        env = dataset.recover_environment()
        env_config = env.unwrapped.config
        env.close()
    episodes = list(dataset.iterate_episodes() if hasattr(dataset, "iterate_episodes")
                    else dataset)  # fmt: skip
    nmpc, core = expert_nmpc(expert, env_config)
    states = np.concatenate([np.asarray(e.infos["state"], np.float64) for e in episodes])
    times = np.concatenate([np.asarray(e.infos["time"], np.float64) for e in episodes])
    lengths = [len(e.infos["time"]) for e in episodes]
    u = nmpc.label_trajectories(states.reshape(-1, 12), times, lengths,
                                env_config["task"]).u  # fmt: skip
    actions = np.array([core.input_to_action(row) for row in u], dtype=np.float32)
    return np.split(actions, np.cumsum(lengths)[:-1])
