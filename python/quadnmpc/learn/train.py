"""Train Stable-Baselines3 agents on the ``-v1`` envs with the recipes shipped here.

``quadnmpc train ppo --task hover --timesteps 1000000 --out runs/ppo-hover`` (or
:func:`train`) builds ``n_envs`` batched envs (:class:`quadnmpc.sb3.QuadVecEnv` with the
``-v1`` settings), wraps them in ``VecMonitor`` and, per recipe, ``VecNormalize``, trains, evaluates
the policy on the seed's start every ``eval_every`` steps, and writes to ``out``:

- ``model.zip`` — the SB3 model;
- ``vecnormalize.pkl`` — the normalisation statistics (when the recipe normalises);
- ``run.json`` — the algorithm, task, env settings, recipe, seed and the evaluation log, so
  :func:`load` rebuilds exactly the training env and its observation pipeline.

Every hyperparameter lives in :data:`RECIPES`. Needs the ``rl`` extra (``stable-baselines3``);
a progress bar when ``tqdm`` and ``rich`` are installed, TensorBoard logs when ``tensorboard``
is.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import os
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadnmpc._core import InvalidParameterError, MlpPolicy
from quadnmpc._progress import Progress
from quadnmpc.envs import V1_KWARGS

__all__ = [
    "ALGOS",
    "RECIPES",
    "SWARM_EVAL_WORLDS",
    "Recipe",
    "TrainedPolicy",
    "evaluate",
    "judge",
    "load",
    "recipe",
    "train",
]

ALGOS = ("ppo", "sac")
TASKS = ("hover", "figure8", "spiral", "track")


@dataclass(frozen=True)
class Recipe:
    """How to train ``algo`` on a task: everything that is not the seed or the budget.

    Attributes:
        n_envs: batched envs (one ``QuadVecEnv``).
        timesteps: default budget [env steps].
        normalize: wrap the envs in ``VecNormalize`` (observations and rewards).
        hyperparameters: keyword arguments of the SB3 algorithm (``{}``: SB3's defaults).
        env_kwargs: env settings on top of the ``-v1`` ones (:data:`quadnmpc.envs.V1_KWARGS`).
    """

    n_envs: int = 16
    timesteps: int = 1_000_000
    normalize: bool = True
    hyperparameters: Mapping[str, Any] = field(default_factory=dict)
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_envs": self.n_envs,
            "timesteps": self.timesteps,
            "normalize": self.normalize,
            "hyperparameters": dict(self.hyperparameters),
            "env_kwargs": dict(self.env_kwargs),
        }


#: The PPO recipe of the figure-8 (``docs/learning.md``, "PPO on the figure-8"): SB3's defaults
#: but minibatches of 256 (about 2.5× the env steps per second of training), a 2 s horizon
#: (``gamma = 0.95``: the tracking reward needs no longer credit assignment, and the value
#: function learns it sooner), and a quarter of the resets at the seed's ``X(0) = 0``, the
#: evaluation start, 1 m off the reference and outside the random starts.
PPO_FIGURE8 = Recipe(
    timesteps=8_000_000,
    hyperparameters={"batch_size": 256, "gamma": 0.95},
    env_kwargs={"seed_start_probability": 0.25},
)

#: ``RECIPES[algo][task]``. PPO: SB3's default hyperparameters on 16 envs with normalised
#: observations and rewards (what "a standard PPO" means here), except on the figure-8 and
#: the track env (:data:`PPO_FIGURE8`). SAC: SB3's defaults with a shorter warm-up; 4 envs, one
#: gradient step per env step.
RECIPES: dict[str, dict[str, Recipe]] = {
    "ppo": {task: PPO_FIGURE8 if task in ("figure8", "track") else Recipe() for task in TASKS},
    "sac": {
        task: Recipe(
            n_envs=4,
            timesteps=300_000,
            hyperparameters={"learning_starts": 5_000, "gradient_steps": 4},
        )
        for task in TASKS
    },
}


def recipe(algo: str, task: str) -> Recipe:
    """The shipped recipe of ``algo`` on ``task``.

    Raises:
        InvalidParameterError: unknown algorithm or task.
    """
    if algo not in RECIPES:
        raise InvalidParameterError(f"unknown algorithm {algo!r}; expected one of {ALGOS}")
    if task not in RECIPES[algo]:
        raise InvalidParameterError(f"unknown task {task!r}; expected one of {TASKS}")
    return RECIPES[algo][task]


def _algo_class(algo: str) -> Any:
    from stable_baselines3 import PPO, SAC

    return {"ppo": PPO, "sac": SAC}[algo]


def env_settings(task: str, rec: Recipe) -> dict[str, Any]:
    """The training env's settings: the ``-v1`` ones, then the recipe's."""
    return {"task": task, **V1_KWARGS, **dict(rec.env_kwargs)}


def make_vec_env(settings: Mapping[str, Any], n_envs: int, seed: int | None) -> Any:
    """``VecMonitor(QuadVecEnv(n_envs, **settings))``, seeded."""
    from stable_baselines3.common.vec_env import VecMonitor

    from quadnmpc.sb3 import QuadVecEnv

    venv = VecMonitor(QuadVecEnv(n_envs, **settings))
    if seed is not None:
        venv.seed(seed)
    return venv


@dataclass
class TrainedPolicy:
    """A trained SB3 model with the observation pipeline it was trained with.

    ``predict(obs)`` takes raw env observations (one ``(obs_dim,)`` or a batch), normalises them
    with the saved ``VecNormalize`` statistics (frozen) and returns the model's actions.
    """

    model: Any
    obs_rms: Any | None
    clip_obs: float
    epsilon: float
    settings: dict[str, Any]
    info: dict[str, Any]

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if self.obs_rms is None:
            return obs
        z = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def predict(self, obs: Any, deterministic: bool = True) -> np.ndarray:
        action, _ = self.model.predict(self.normalize(obs), deterministic=deterministic)
        return np.asarray(action, dtype=np.float32)

    def to_mlp(self) -> MlpPolicy | None:
        """A snapshot of :meth:`predict` as a :class:`quadnmpc.MlpPolicy` (the forward pass in
        Rust: about 30× less time per single observation than SB3's ``predict``), or ``None``
        when the model is not an MLP ``ActorCriticPolicy`` with a Gaussian head (e.g. SAC's
        squashed actor). Later training of ``model`` does not change the snapshot."""
        return mlp_from_sb3(self.model, self.obs_rms, self.clip_obs, self.epsilon)

    def make_env(self, **overrides: Any) -> Any:
        """A single :class:`quadnmpc.envs.QuadEnv` with the training settings (``overrides``
        on top, e.g. ``randomize_init=False`` for the seed's start)."""
        from quadnmpc.envs import QuadEnv

        return QuadEnv(**{**self.settings, **overrides})


def mlp_from_sb3(
    model: Any, obs_rms: Any | None = None, clip_obs: float = 10.0, epsilon: float = 1e-8
) -> MlpPolicy | None:
    """The deterministic action of an SB3 model with an MLP ``ActorCriticPolicy`` (PPO, A2C,
    and the imitation learners), behind ``VecNormalize`` statistics ``obs_rms`` if given, as a
    :class:`quadnmpc.MlpPolicy`; ``None`` for any other policy."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor

    policy = getattr(model, "policy", None)
    if not (
        isinstance(policy, ActorCriticPolicy)
        and isinstance(policy.action_dist, DiagGaussianDistribution)
        and isinstance(policy.pi_features_extractor, FlattenExtractor)
        and isinstance(policy.action_space, spaces.Box)
        and isinstance(policy.observation_space, spaces.Box)
        and len(policy.observation_space.shape) == 1
        and not policy.squash_output
    ):
        return None
    layers = [*policy.mlp_extractor.policy_net, policy.action_net]
    linear = [m for m in layers if isinstance(m, torch.nn.Linear)]
    acts = {type(m) for m in layers if not isinstance(m, torch.nn.Linear)}
    names = {torch.nn.Tanh: "tanh", torch.nn.ReLU: "relu"}
    if len(acts) > 1 or not acts <= set(names):
        return None
    # Linear layers must alternate with the activation, the output layer last and linear.
    expected = len(linear) * 2 - 1
    if len(layers) != expected or any(
        isinstance(m, torch.nn.Linear) != (k % 2 == 0) for k, m in enumerate(layers)
    ):
        return None
    with torch.no_grad():
        weights = [m.weight.detach().cpu().numpy().astype(np.float32) for m in linear]
        biases = [m.bias.detach().cpu().numpy().astype(np.float32) for m in linear]
    space = policy.action_space
    stats = {}
    if obs_rms is not None:
        stats = {"obs_mean": np.asarray(obs_rms.mean, dtype=np.float64),
                 "obs_var": np.asarray(obs_rms.var, dtype=np.float64),
                 "epsilon": float(epsilon), "clip_obs": float(clip_obs)}  # fmt: skip
    return MlpPolicy(
        weights, biases, names[acts.pop()] if acts else "tanh", **stats,
        low=np.asarray(space.low, dtype=np.float64), high=np.asarray(space.high, dtype=np.float64),
    )  # fmt: skip


def _policy_from(model: Any, vecnorm: Any | None, settings: dict[str, Any], info: dict[str, Any]):
    if vecnorm is None:
        return TrainedPolicy(model, None, 10.0, 1e-8, settings, info)
    return TrainedPolicy(
        model, copy.deepcopy(vecnorm.obs_rms), vecnorm.clip_obs, vecnorm.epsilon, settings, info
    )


def evaluate(policy: TrainedPolicy, *, task: str | None = None, **env_overrides: Any) -> dict:
    """Fly ``policy`` deterministically for one episode from the seed's start (``X(0) = 0``);
    returns the steps flown, whether it flew the whole episode, the final, maximum (over the
    last 10 s) and rms position error [m] and the return.

    ``task`` and ``env_overrides`` change the env (default: the training env at the seed's
    start).
    """
    overrides = {"randomize_init": False, **env_overrides}
    if task is not None:
        overrides["task"] = task
    env = policy.make_env(**overrides)
    obs, _ = env.reset(seed=0)
    errors, ret, steps = [], 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy.predict(obs))
        ret += float(reward)
        steps += 1
        errors.append(float(np.linalg.norm(info["state"][:3] - info["reference"][:3])))
        if terminated or truncated:
            break
    env.close()
    e = np.asarray(errors)
    last = e[-min(len(e), int(round(10.0 / env.config["dt"]))) :]
    return {
        "steps": steps,
        "survived": not terminated,
        "final_error_m": float(e[-1]),
        "max_error_last_10s_m": float(last.max()),
        "rms_error_m": float(np.sqrt(np.mean(e**2))),
        "return": ret,
    }


#: Held-out worlds a multi-vehicle training run is flown over at each evaluation.
SWARM_EVAL_WORLDS = 8


def judge(settings: Mapping[str, Any]) -> Any:
    """A run's evaluation: :func:`evaluate` from the seed's start, or for worlds of several
    vehicles (``swarm``) :func:`quadnmpc.learn.worlds.evaluate` over
    :data:`SWARM_EVAL_WORLDS` held-out worlds (the share flown cleanly, rms, closest)."""
    if int(dict(settings.get("swarm") or {}).get("vehicles", 1)) <= 1:
        return evaluate
    from quadnmpc.learn.worlds import evaluate as fly_worlds

    def over_worlds(policy: TrainedPolicy) -> dict[str, Any]:
        row = fly_worlds(policy, settings, SWARM_EVAL_WORLDS)
        return {k: v for k, v in row.items() if k != "clean"}

    return over_worlds


def _note(record: Mapping[str, Any]) -> str:
    if "success" in record:
        return f"held-out worlds flown cleanly {record['success']:.0%}, rms {record['rms_m']:.3f} m"
    return f"flew {record['steps']} steps, final error {record['final_error_m']:.3f} m"


def train(
    algo: str,
    task: str,
    *,
    timesteps: int | None = None,
    seed: int = 0,
    out: str | Path | None = None,
    n_envs: int | None = None,
    init: str | Path | None = None,
    eval_every: int | None = None,
    progress: bool | None = None,
    tensorboard: str | Path | None = None,
    hyperparameters: Mapping[str, Any] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    normalize: bool | None = None,
    verbose: int = 0,
    critic_warmup: int | None = None,
) -> TrainedPolicy:
    """Train ``algo`` (``"ppo"``, ``"sac"``) on ``task`` with its recipe.

    Args:
        timesteps: env steps (default: the recipe's).
        seed: seeds the envs, the model and torch.
        out: folder for ``model.zip``, ``vecnormalize.pkl`` and ``run.json`` (``None``: not
            saved).
        n_envs: batched envs (default: the recipe's).
        init: a saved run (a folder written by ``train``, or by ``quadnmpc imitate``) whose
            policy weights (and normalisation statistics) to start from.
        eval_every: evaluate on the seed's start every this many steps (default: 10 times per
            run); the log is in ``run.json`` and ``TrainedPolicy.info["evaluations"]``.
        progress: progress output (``None``: SB3's bar in a terminal when ``tqdm`` and
            ``rich`` are installed, else a plain line every 10 s on standard error, see
            :mod:`quadnmpc._progress`; ``False``: none). With ``out``, each evaluation also
            saves a checkpoint there (``run.json`` has ``"complete": false`` until the end).
        tensorboard: TensorBoard log folder (used when ``tensorboard`` is installed).
        hyperparameters, env_kwargs, normalize: override the recipe's.
        critic_warmup: PPO only: the updates of the first this many env steps train the value
            function alone (the actor frozen), so that a policy started from ``init`` (whose
            critic is untrained) is not shaken apart by the advantages of a random critic
            (default: two rollouts' worth, ``2 · n_steps · n_envs``, with ``init``; 0 without).

    Raises:
        InvalidParameterError: unknown algorithm or task, or a bad budget.
    """
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.vec_env import VecNormalize

    rec = recipe(algo, task)
    timesteps = int(rec.timesteps if timesteps is None else timesteps)
    if timesteps < 1:
        raise InvalidParameterError(f"timesteps must be >= 1, got {timesteps}")
    on_policy = algo == "ppo"
    if critic_warmup is not None and (critic_warmup < 0 or (critic_warmup and not on_policy)):
        raise InvalidParameterError(
            f"critic_warmup must be >= 0 and is for ppo only, got {critic_warmup} for {algo}"
        )
    n_envs = int(rec.n_envs if n_envs is None else n_envs)
    hp = {**dict(rec.hyperparameters), **dict(hyperparameters or {})}
    settings = {**env_settings(task, rec), **dict(env_kwargs or {})}
    judge_run = judge(settings)
    venv = make_vec_env(settings, n_envs, seed)
    if rec.normalize if normalize is None else normalize:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True)
    start = None if init is None else load(init)
    if start is not None:
        # The saved network's shape (e.g. the imitation learner's wider layers).
        hp.setdefault("policy_kwargs", dict(start.model.policy_kwargs))
    if start is not None and start.obs_rms is not None and isinstance(venv, VecNormalize):
        venv.obs_rms = copy.deepcopy(start.obs_rms)
    if tensorboard is not None and importlib.util.find_spec("tensorboard") is None:
        tensorboard = None
    model = _algo_class(algo)(
        "MlpPolicy",
        venv,
        seed=seed,
        device="cpu",
        verbose=verbose,
        tensorboard_log=None if tensorboard is None else str(tensorboard),
        **hp,
    )
    if start is not None:
        model.policy.load_state_dict(start.model.policy.state_dict())
    if critic_warmup is None:
        critic_warmup = 2 * model.n_steps * model.n_envs if start is not None and on_policy else 0
    every = int(eval_every) if eval_every else max(n_envs, timesteps // 10)
    evaluations: list[dict[str, Any]] = []
    info: dict[str, Any] = {
        "algo": algo,
        "task": task,
        "seed": seed,
        "timesteps": timesteps,
        "n_envs": n_envs,
        "recipe": rec.to_dict(),
        "normalize": isinstance(venv, VecNormalize),
        "hyperparameters": hp,
        "init": None if init is None else str(init),
        "critic_warmup": int(critic_warmup),
        "evaluations": evaluations,
    }
    started = time.perf_counter()

    def snapshot() -> TrainedPolicy:
        vn = venv if isinstance(venv, VecNormalize) else None
        return _policy_from(model, vn, settings, info)

    class _Eval(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self.next_eval += every
                record = {"timesteps": int(self.num_timesteps),
                          "wall_s": time.perf_counter() - started,
                          **judge_run(snapshot())}  # fmt: skip
                evaluations.append(record)
                for k, v in record.items():
                    self.logger.record(f"eval/{k}", v)
                if out is not None:
                    # A checkpoint as the finished run is saved: an interrupted run keeps it.
                    save(snapshot(), out, final=record, complete=False)
                if lines is not None:
                    lines.note = _note(record)
            if lines is not None:
                lines.update(int(self.num_timesteps) - lines.done)
            return True

    class _CriticWarmup(BaseCallback):
        """Freeze the actor (its layers, action head and ``log_std``) for the updates of the
        rollouts that end within the first ``critic_warmup`` env steps: only the critic
        learns."""

        def _set(self, trainable: bool) -> None:
            p = self.model.policy
            for w in (*p.mlp_extractor.policy_net.parameters(), *p.action_net.parameters(),
                      p.log_std):  # fmt: skip
                w.requires_grad_(trainable)

        def _on_training_start(self) -> None:
            self._set(critic_warmup == 0)

        def _on_rollout_end(self) -> None:
            self._set(self.num_timesteps > critic_warmup)

        def _on_training_end(self) -> None:
            self._set(True)

        def _on_step(self) -> bool:
            return True

    # SB3's bar in a terminal (with tqdm and rich); plain progress lines in a log.
    bar = progress is not False and sys.stderr.isatty()
    bar = bar and all(importlib.util.find_spec(m) is not None for m in ("tqdm", "rich"))
    lines = None
    if progress is not False and not bar:
        lines = Progress(timesteps, f"quadnmpc train {algo} {task}", "step", enabled=progress)
    callbacks = CallbackList([_Eval(), *([_CriticWarmup()] if on_policy else [])])
    try:
        model.learn(timesteps, callback=callbacks, progress_bar=bar)
    finally:
        if lines is not None:
            lines.close()
    info["wall_s"] = time.perf_counter() - started
    info["final"] = judge_run(snapshot())
    info["complete"] = True
    policy = snapshot()
    if out is not None:
        save(policy, out)
    venv.close()
    return policy


def save(
    policy: TrainedPolicy,
    out: str | Path,
    *,
    final: Mapping[str, Any] | None = None,
    complete: bool | None = None,
) -> Path:
    """Write ``model.zip``, ``vecnormalize.pkl`` (if any) and ``run.json`` into ``out``;
    ``final`` and ``complete`` replace those entries of ``run.json`` (a checkpoint written
    during a run: ``complete=False`` and the evaluation so far as ``final``)."""
    import pickle

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    # Each file is written beside its place and moved there (an interrupted save leaves the
    # previous checkpoint's file whole).
    policy.model.save(folder / "model.zip.tmp")
    os.replace(folder / "model.zip.tmp", folder / "model.zip")
    if policy.obs_rms is not None:
        with open(folder / "vecnormalize.pkl.tmp", "wb") as f:
            pickle.dump(
                {"obs_rms": policy.obs_rms, "clip_obs": policy.clip_obs, "epsilon": policy.epsilon},
                f,
            )
        os.replace(folder / "vecnormalize.pkl.tmp", folder / "vecnormalize.pkl")
    run = {**policy.info, "settings": policy.settings}
    if final is not None:
        run["final"] = dict(final)
    if complete is not None:
        run["complete"] = complete
    text = json.dumps(run, indent=2, default=_json_default) + "\n"
    (folder / "run.json.tmp").write_text(text)
    os.replace(folder / "run.json.tmp", folder / "run.json")
    return folder


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, tuple):
        return list(v)
    if isinstance(v, type):  # e.g. an activation function class in policy_kwargs
        return f"{v.__module__}.{v.__qualname__}"
    raise TypeError(f"not JSON serialisable: {v!r}")


def load(path: str | Path) -> TrainedPolicy:
    """A policy saved by :func:`train` (a folder with ``model.zip`` and ``run.json``).

    Raises:
        FileNotFoundError: no saved run there.
    """
    import pickle

    folder = Path(path)
    run = json.loads((folder / "run.json").read_text())
    model = _algo_class(run["algo"]).load(folder / "model.zip", device="cpu")
    norm = folder / "vecnormalize.pkl"
    settings = run.pop("settings")
    if norm.exists():
        with open(norm, "rb") as f:
            stats = pickle.load(f)
        return TrainedPolicy(
            model, stats["obs_rms"], stats["clip_obs"], stats["epsilon"], settings, run
        )
    return TrainedPolicy(model, None, 10.0, 1e-8, settings, run)
