"""Multi-vehicle worlds flown by a policy or the expert (:func:`evaluate`): the measure of
:mod:`quadnmpc.learn.swarm`'s learners and of any run trained on worlds
(:func:`quadnmpc.learn.train.judge`). It imports nothing of the learners, so both can use it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from quadnmpc.learn.data import seeded_core

__all__ = ["evaluate"]


def _vehicles(settings: Mapping[str, Any]) -> int:
    return int(dict(settings.get("swarm") or {}).get("vehicles", 1))


def _row_seeds(base: int, worlds: int, m: int) -> list[int]:
    return [base + i for i in range(worlds * m)]


def evaluate(
    policy: Any,
    settings: Mapping[str, Any],
    worlds: int,
    *,
    seed: int = 10_000,
    expert: str = "tuned",
) -> dict[str, Any]:
    """Fly ``policy`` alone (``None``: the ``expert``) over ``worlds`` held-out worlds of
    ``settings`` (random starts, one whole episode each, in one batch; world ``w``'s vehicle
    ``i`` seeded as ``QuadEnv`` seed ``seed + w·M + i``). Returns ``success`` (the share of
    worlds that finish without a contact or any termination), ``rms_m`` (tracking rms over
    every vehicle and step of the worlds, mean), ``closest_m`` (smallest centre distance),
    ``failed_at_s`` (the flight time at which each failed world first had a contact or a
    termination, sorted) and the per-world flags."""
    m = _vehicles(settings)
    settings = {**settings, "randomize_init": True, "seed_start_probability": 0.0}
    core = seeded_core(settings, _row_seeds(seed, worlds, m))
    obs = np.array(core.reset())
    act = None if policy is None else (policy.to_mlp() or policy.predict)
    alive = np.ones(worlds, dtype=bool)
    clean = np.ones(worlds, dtype=bool)
    touched = np.zeros(worlds, dtype=bool)
    ended = np.zeros(worlds, dtype=bool)
    sq, count = np.zeros(worlds), np.zeros(worlds)
    closest = np.full(worlds, np.inf)
    failed_at = np.full(worlds, np.nan)
    dt, steps = float(core.config()["dt"]), 0
    while alive.any():
        a = core.expert_actions(expert) if act is None else act(obs)
        o, _, te, tr = core.step(np.clip(a, -1.0, 1.0).astype(np.float32))
        obs = np.array(o)
        x = np.asarray(core.states())[:, :3]
        err = np.linalg.norm(x - np.asarray(core.reference_states())[:, :3], axis=1)
        sq += np.where(alive, (err**2).reshape(worlds, m).sum(1), 0.0)
        count += np.where(alive, m, 0)
        if m > 1:
            xw = x.reshape(worlds, m, 3)
            d = np.linalg.norm(xw[:, :, None] - xw[:, None], axis=-1) + np.eye(m) * 1e9
            closest = np.where(alive, np.minimum(closest, d.min(axis=(1, 2))), closest)
        contact = np.asarray(core.costs())[:, 3].reshape(worlds, m).max(1) > 0
        term = np.asarray(te).reshape(worlds, m).any(1)
        steps += 1
        failed = alive & (contact | term) & clean
        failed_at[failed] = steps * dt
        clean &= ~failed
        touched |= alive & contact
        ended |= alive & term
        alive &= ~(term | np.asarray(tr).reshape(worlds, m).any(1))
    rms = np.sqrt(sq / np.maximum(count, 1))
    return {
        "worlds": worlds,
        "success": float(clean.mean()),
        "rms_m": float(rms.mean()),
        "closest_m": float(closest.min()) if m > 1 else None,
        "worlds_with_contact": int(touched.sum()),
        "worlds_ended_early": int(ended.sum()),
        "failed_at_s": sorted(round(float(t), 6) for t in failed_at[~clean]),
        "clean": clean.tolist(),
    }
