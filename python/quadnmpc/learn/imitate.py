"""Behaviour cloning and DAgger on torch, into SB3 policies (``quadnmpc imitate bc|dagger``).

The ``imitation`` package pins Gymnasium 0.29 and cannot live beside Gymnasium 1.x, so these two
loops are written here, small: the learner is the ``ActorCriticPolicy`` of an SB3 ``PPO`` model
(so ``model.predict`` works and ``quadnmpc train ppo --init RUN`` fine-tunes it), trained by
regressing its mean action on the expert's labels, with observations normalised by statistics
that are saved like ``VecNormalize``'s. Both write the run format of
:mod:`quadnmpc.learn.train` (``model.zip``, ``vecnormalize.pkl``, ``run.json``), so
:func:`quadnmpc.learn.train.load` reads them.

- :func:`bc` — from a Minari dataset written by :func:`quadnmpc.learn.data.collect`
  (observations and the expert's clean action of each step).
- :func:`dagger` — online: the first iteration flies the expert (β = 1), later ones fly the
  learner, executing the expert's action with probability β (β-mixing, ``beta`` decaying
  geometrically); every visited state is labelled by the expert in one batched Rust call per
  step, the data aggregated and the learner retrained.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from quadnmpc._core import InvalidParameterError
from quadnmpc._progress import Progress
from quadnmpc.envs import task_settings
from quadnmpc.envs._common import check_expert, make_core
from quadnmpc.learn.data import dataset_settings
from quadnmpc.learn.train import TrainedPolicy, evaluate, judge, make_vec_env, save

__all__ = ["bc", "dagger", "fit", "new_policy"]

#: The learner's network (actor and critic): wider than SB3's default 64-64, to hold an NMPC.
NET_ARCH = {"pi": [256, 256], "vf": [256, 256]}


#: What ``quadnmpc imitate dagger --robust`` trains under (on top of the task's ``-v1``
#: settings): random force steps (piecewise-constant forces up to 5.5 N in any direction, each
#: held 4–15 s, calm with probability 0.5: a few steps per episode, at any time along any axis),
#: mass, inertia and thrust coefficient drawn in ±20 % every episode, the measurement noise of
#: the NMPC's robustness study (1 cm, 0.01 rad, 2 cm/s, 0.02 rad/s) and the last 3 steps in the
#: observation (``history=3``), from which the policy can infer the force and the plant it
#: cannot see.
ROBUST_KWARGS: dict[str, Any] = {
    "gusts": {"max_force": 5.5, "min_duration": 4.0, "max_duration": 15.0,
              "calm_probability": 0.5},
    "domain_randomization": {"mass": (0.8, 1.2), "inertia": (0.8, 1.2),
                             "thrust_coeff": (0.8, 1.2)},
    "measurement_noise": [0.01] * 3 + [0.01] * 3 + [0.02] * 3 + [0.02] * 3,
    "history": 3,
}  # fmt: skip


def new_policy(task: str, settings: Mapping[str, Any], seed: int = 0) -> Any:
    """An untrained SB3 ``PPO`` model for ``task`` with :data:`NET_ARCH` (its policy is the
    learner; one world of a multi-vehicle ``swarm`` setting: its vehicles share it)."""
    from stable_baselines3 import PPO

    vehicles = int(dict(settings.get("swarm") or {}).get("vehicles", 1))
    venv = make_vec_env(settings, vehicles, seed)
    return PPO("MlpPolicy", venv, seed=seed, device="cpu", policy_kwargs={"net_arch": NET_ARCH})


class _Normalizer:
    """Observation statistics in ``VecNormalize``'s form (``RunningMeanStd``)."""

    def __init__(self, obs: np.ndarray) -> None:
        from stable_baselines3.common.running_mean_std import RunningMeanStd

        self.rms = RunningMeanStd(shape=obs.shape[1:])
        self.rms.update(obs.astype(np.float64))


def fit(
    model: Any,
    obs_rms: Any,
    obs: np.ndarray,
    labels: np.ndarray,
    *,
    epochs: int = 20,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    clip_obs: float = 10.0,
    epsilon: float = 1e-8,
) -> list[float]:
    """Regress the policy's mean action on ``labels`` (MSE, Adam) for ``epochs`` passes over
    ``(obs, labels)``; returns the mean loss of each epoch."""
    import torch

    policy = model.policy
    z = np.clip((obs - obs_rms.mean) / np.sqrt(obs_rms.var + epsilon), -clip_obs, clip_obs)
    x = torch.as_tensor(z, dtype=torch.float32)
    y = torch.as_tensor(labels, dtype=torch.float32)
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    losses = []
    policy.set_training_mode(True)
    for _ in range(epochs):
        perm = torch.randperm(len(x), generator=gen)
        total = 0.0
        for k in range(0, len(x), batch_size):
            idx = perm[k : k + batch_size]
            mean = policy.get_distribution(x[idx]).distribution.mean
            loss = torch.mean((mean - y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / len(x))
    policy.set_training_mode(False)
    return losses


def _wrap(model: Any, rms: Any, settings: dict[str, Any], info: dict[str, Any]) -> TrainedPolicy:
    return TrainedPolicy(model, copy.deepcopy(rms), 10.0, 1e-8, settings, info)


def _set_std(model: Any, log_std: float) -> None:
    import torch

    with torch.no_grad():
        model.policy.log_std.fill_(log_std)


def bc(
    dataset: str | Any,
    *,
    epochs: int = 30,
    seed: int = 0,
    out: str | Path | None = None,
    log_std: float = -1.6,
    max_episodes: int | None = None,
) -> TrainedPolicy:
    """Behaviour cloning from a Minari dataset (an id or a ``MinariDataset``) written by
    :func:`quadnmpc.learn.data.collect`: pairs (observation, the expert's clean action) of every
    step.

    ``log_std`` sets the policy's action noise afterwards (std ≈ 0.2: PPO can fine-tune it
    without first shaking the vehicle off its course).
    """
    import minari

    data = minari.load_dataset(dataset) if isinstance(dataset, str) else dataset
    obs, labels = [], []
    for k, ep in enumerate(data.iterate_episodes()):
        if max_episodes is not None and k >= max_episodes:
            break
        obs.append(ep.observations)
        labels.append(ep.infos["expert_action"])
    x, y = np.concatenate(obs), np.concatenate(labels)
    settings = dataset_settings(data)
    task = settings["task"]
    model = new_policy(task, settings, seed)
    rms = _Normalizer(x).rms
    started = time.perf_counter()
    losses = fit(model, rms, x, y, epochs=epochs, seed=seed)
    _set_std(model, log_std)
    info: dict[str, Any] = {
        "algo": "ppo",
        "task": task,
        "seed": seed,
        "method": "bc",
        "dataset": data.spec.dataset_id,
        "pairs": int(len(x)),
        "epochs": epochs,
        "losses": losses,
        "evaluations": [],
        "wall_s": time.perf_counter() - started,
    }
    policy = _wrap(model, rms, settings, info)
    # from the seed's start, or over held-out worlds for a multi-vehicle dataset
    info["final"] = judge(settings)(policy)
    if out is not None:
        save(policy, out)
    return policy


def dagger(
    task: str,
    expert: str = "tuned",
    *,
    iterations: int = 10,
    episodes: int = 256,
    epochs: int = 15,
    beta: float = 0.5,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    out: str | Path | None = None,
    log_std: float = -1.6,
    max_steps: int | None = 100,
    lr: float = 5e-4,
    seed_start: float = 0.25,
    phase_zero: float = 0.5,
    validation: int = 1000,
    start_scale: float = 1.3,
    progress: bool | None = None,
    keep_rounds: bool = False,
) -> TrainedPolicy:
    """DAgger: ``iterations`` rounds of ``episodes`` batched episodes (random starts) on
    ``task`` (a task name, an obstacle task such as ``"forest"`` or a ``-v1`` id:
    :func:`quadnmpc.envs.task_settings`; with obstacles the expert avoids each episode's scene,
    a collision ends the episode, and the validation is the safety leaderboard's success:
    :func:`quadnmpc.learn.obstacles.evaluate`).

    Round 0 flies the expert; round ``k ≥ 1`` flies the learner and executes the expert's action
    with probability ``beta ** k`` per env and step. A ``seed_start`` fraction of each round's
    episodes starts from the seed's ``X(0) = 0`` (the evaluation start, 1 m from the reference:
    outside the random starts), the others from random starts — a ``phase_zero`` fraction of them
    at the reference's phase 0 (``random_phase=False``: the start of the task, as the
    leaderboard's random starts are), the rest at a random phase. Every visited state's expert
    action (one batched call per step) is added to the data set, then the learner is trained
    for ``epochs`` passes over all data so far. ``info["evaluations"]`` has the learner's
    evaluation from the seed's start after every round (and, with ``validation > 0``, its
    success rate over that many held-out random starts at phase 0, see :func:`validate`); the
    returned learner is the best round's (highest validation success, then longest flight from
    the seed's start, then smallest error over its last 10 s; ``info["best_iteration"]``).
    ``info["relabels"]`` counts the labels per round. ``start_scale`` widens (> 1) or narrows
    the training random starts: the env's ``init_noise`` half-widths times ``start_scale``
    (validation and evaluation keep the env's own); ``max_steps`` cuts every training episode
    after that many steps (more starts, and so more recoveries from them, per label).

    The defaults are the measured recipe of ``docs/learning.md`` (about 9 minutes on two
    cores with the tuned expert).

    With ``out``, every round that is the best so far is saved there as it ends (``run.json``
    has ``"complete": false`` until the run finishes), so an interrupted run keeps its best
    round; with ``keep_rounds`` every round is also saved to ``out/rounds/<k>`` (a run each, for
    choosing a round by another criterion than the validation's). ``progress``: a bar in a
    terminal, a plain line every 10 s in a log (``None``: on, see :mod:`quadnmpc._progress`;
    ``False``: off).

    Raises:
        InvalidParameterError: bad counts, ``beta``, ``seed_start`` or ``phase_zero`` outside
            [0, 1], ``start_scale`` not > 0, or an unknown expert.
    """
    check_expert(expert)
    if iterations < 1 or episodes < 1 or epochs < 1:
        raise InvalidParameterError("iterations, episodes and epochs must be >= 1")
    if not 0.0 <= beta <= 1.0:
        raise InvalidParameterError(f"beta must be in [0, 1], got {beta!r}")
    if not 0.0 <= seed_start <= 1.0:
        raise InvalidParameterError(f"seed_start must be in [0, 1], got {seed_start!r}")
    if not 0.0 <= phase_zero <= 1.0:
        raise InvalidParameterError(f"phase_zero must be in [0, 1], got {phase_zero!r}")
    if validation < 0:
        raise InvalidParameterError(f"validation must be >= 0, got {validation!r}")
    if not (np.isfinite(start_scale) and start_scale > 0.0):
        raise InvalidParameterError(f"start_scale must be > 0, got {start_scale!r}")
    if max_steps is not None and max_steps < 1:
        raise InvalidParameterError(f"max_steps must be >= 1, got {max_steps!r}")
    settings = {**task_settings(task), **dict(env_kwargs or {})}
    train_settings = settings
    if start_scale != 1.0:
        widths = make_core(1, **settings).config()["init"]
        train_settings = {**settings, "init_noise": {
            key: widths[key] * start_scale for key in ("position", "attitude", "velocity", "rates")
        }}  # fmt: skip
    model = new_policy(task, settings, seed)
    rng = np.random.default_rng(seed)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    rms = None
    best: tuple[Any, int, Any, Any] | None = None
    evaluations: list[dict[str, Any]] = []
    relabels: list[int] = []
    info: dict[str, Any] = {"algo": "ppo", "task": task, "seed": seed, "method": "dagger",
                            "expert": expert, "iterations": iterations, "episodes": episodes,
                            "epochs": epochs, "beta": beta, "seed_start": seed_start,
                            "phase_zero": phase_zero, "validation": validation,
                            "start_scale": start_scale, "max_steps": max_steps,
                            "evaluations": evaluations,
                            "relabels": relabels}  # fmt: skip
    started = time.perf_counter()
    rounds = Progress(iterations, f"quadnmpc dagger {task}", "round", enabled=progress)
    for k in range(iterations):
        p_expert = 1.0 if k == 0 else beta**k
        learner = None if k == 0 else _wrap(model, rms, settings, info)
        seeds = [seed + k * episodes + i for i in range(episodes)]
        n_seed = int(round(seed_start * episodes))
        n_zero = n_seed + int(round(phase_zero * (episodes - n_seed)))
        x, y = [], []
        for part, s in (
            (train_settings, seeds[n_zero:]),
            ({**train_settings, "random_phase": False}, seeds[n_seed:n_zero]),
            ({**settings, "randomize_init": False}, seeds[:n_seed]),
        ):
            if s:
                px, py, _ = rollout(part, expert, s, learner, p_expert, rng, max_steps)
                x.append(px)
                y.append(py)
        xs.append(np.concatenate(x))
        ys.append(np.concatenate(y))
        relabels.append(int(len(xs[-1])))
        allx, ally = np.concatenate(xs), np.concatenate(ys)
        rms = _Normalizer(allx).rms
        fit(model, rms, allx, ally, epochs=epochs, seed=seed + k, lr=lr)
        current = _wrap(model, rms, settings, info)
        record = {"iteration": k, "p_expert": p_expert, "pairs": int(len(allx)),
                  "wall_s": time.perf_counter() - started, **evaluate(current)}  # fmt: skip
        if validation:
            # held out: seeds no training round uses
            first = seed + iterations * episodes
            if settings.get("obstacles") is None:
                held_out = list(range(first, first + validation))
                record["validation_success"] = validate(current, held_out)
            else:
                # The safety leaderboard's success: a detour round an obstacle is not a
                # failure (the expert's own errors there exceed validate's 0.1 m).
                from quadnmpc.learn.obstacles import evaluate as fly_scenes

                record["validation_success"] = fly_scenes(current, settings, validation,
                                                          seed=first)["success"]  # fmt: skip
        evaluations.append(record)
        if keep_rounds and out is not None:
            _checkpoint(model, rms, settings, info, record, log_std, Path(out) / "rounds" / str(k))
        # Keep the best round's learner (DAgger's guarantee is for the best of the sequence):
        # the most held-out starts flown, the longest flight from the seed's start, then the
        # smallest late error.
        score = (record.get("validation_success", 0.0), record["steps"],
                 -record["max_error_last_10s_m"])  # fmt: skip
        if best is None or score > best[0]:
            best = (score, k, copy.deepcopy(model.policy.state_dict()), copy.deepcopy(rms))
            if out is not None:
                _checkpoint(model, rms, settings, info, record, log_std, out)
        rounds.update(
            1,
            f"round {k}: flew {record['steps']} steps, final error "
            f"{record['final_error_m']:.3f} m"
            + (
                f", held-out starts flown {record['validation_success']:.0%}"
                if "validation_success" in record
                else ""
            ),
        )
    rounds.close()
    assert best is not None
    _, info["best_iteration"], weights, rms = best
    model.policy.load_state_dict(weights)
    _set_std(model, log_std)
    info["wall_s"] = time.perf_counter() - started
    policy = _wrap(model, rms, settings, info)
    info["final"] = evaluate(policy)
    info["complete"] = True
    if out is not None:
        save(policy, out)
    return policy


def _checkpoint(
    model: Any,
    rms: Any,
    settings: dict[str, Any],
    info: dict[str, Any],
    record: dict[str, Any],
    log_std: float,
    out: str | Path,
) -> None:
    """Save the round just trained (the best so far) to ``out`` as the finished run would be
    saved (the final action noise; ``final``: the round's evaluation from the seed's start),
    with ``"complete": false``: a killed run keeps its best round."""
    import torch

    kept = model.policy.log_std.detach().clone()
    _set_std(model, log_std)
    try:
        snapshot = {**info, "best_iteration": record["iteration"]}
        save(_wrap(model, rms, settings, snapshot), out, final=record, complete=False)
    finally:
        with torch.no_grad():
            model.policy.log_std.copy_(kept)


def validate(
    policy: TrainedPolicy,
    seeds: list[int],
    *,
    within_m: float = 0.1,
    task: str | Mapping[str, Any] | None = None,
) -> float:
    """Success rate of ``policy`` alone over one episode per seed from random starts at the
    reference's phase 0 (the leaderboard's kind of start), flown in one batch: success is a
    full episode (no termination, no step in collision) whose position error stays ≤
    ``within_m`` over its last 10 s. ``task`` flies it on another task than its own (e.g.
    ``{"track": {"seed_tasks": 0.0}}``: a new random reference per seed)."""
    from quadnmpc.learn.data import seeded_core

    # Random starts only, whatever share of seed starts the policy was trained with.
    settings = {**policy.settings, "random_phase": False, "randomize_init": True,
                "seed_start_probability": 0.0}  # fmt: skip
    if task is not None:
        settings["task"] = task
    core = seeded_core(settings, seeds)
    obs = np.array(core.reset())
    act = policy.to_mlp() or policy.predict
    n, dt = len(seeds), float(core.config()["dt"])
    window = int(round(10.0 / dt))
    errors: list[np.ndarray] = []
    alive = np.ones(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    while not done.all():
        o, _, te, tr = core.step(np.clip(act(obs), -1.0, 1.0).astype(np.float32))
        obs = np.array(o)
        te, tr = np.asarray(te) & ~done, np.asarray(tr) & ~done
        info = core.infos()
        err = np.linalg.norm(np.asarray(info["state"])[:, :3]
                             - np.asarray(info["reference"])[:, :3], axis=1)  # fmt: skip
        errors.append(np.where(done, 0.0, err))
        # A contact fails the flight also where it does not end the episode
        # (``terminate_on_collision=False``): ``cost`` is 1 on a step in collision.
        alive &= ~(te | ((np.asarray(info["cost"]) > 0) & ~done))
        done |= te | tr
    late = np.stack(errors)[-window:].max(axis=0)
    return float(np.mean(alive & (late <= within_m)))


def rollout(
    settings: Mapping[str, Any],
    expert: str,
    seeds: list[int],
    learner: TrainedPolicy | None,
    p_expert: float,
    rng: Any,
    max_steps: int | None = None,
    noise: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fly ``len(seeds)`` envs (seeded as ``QuadEnv.reset(seed=s)``) until each episode ends,
    executing per env and step the expert's action with probability ``p_expert`` and the
    learner's otherwise, plus zero-mean Gaussian noise of σ ``noise`` per action component
    (DART's perturbed demonstrations; the labels stay the expert's clean actions); returns every
    visited observation, the expert's action there (one batched call per step) and the
    executed actions ``[steps, n, 4]``."""
    from quadnmpc.learn.data import seeded_core

    core = seeded_core(settings, seeds)
    obs = np.array(core.reset())
    act = None if learner is None else (learner.to_mlp() or learner.predict)
    alive = np.ones(len(seeds), dtype=bool)
    xs, ys, executed = [], [], []
    steps = 0
    while alive.any() and (max_steps is None or steps < max_steps):
        label = np.array(core.expert_actions(expert))
        xs.append(obs[alive])
        ys.append(label[alive])
        action = label
        if learner is not None and p_expert < 1.0:
            mine = act(obs)
            use_expert = rng.random(len(seeds)) < p_expert
            action = np.where(use_expert[:, None], label, mine)
        if noise > 0.0:
            action = action + noise * rng.standard_normal(action.shape)
        action = np.clip(action, -1.0, 1.0).astype(np.float32)
        executed.append(action)
        o, _, te, tr = core.step(action)
        obs = np.array(o)
        alive &= ~(np.asarray(te) | np.asarray(tr))
        steps += 1
    return np.concatenate(xs), np.concatenate(ys), np.stack(executed)
