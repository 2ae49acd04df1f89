"""Environment throughput: env-steps/s of the quadnmpc environments and their peers.

Rows (all in this one run, same machine, same workload: the figure-8 task from the seed's start,
hover actions, autoreset at 300 steps):

* ``QuadEnv`` (single env, Python loop), raw and under ``gym.make``'s wrappers;
* ``QuadVectorEnv`` (Rust batch) at 1, 16, 256, 4096 envs, and the bare ``_core.BatchEnv.step``;
* ``gym.make_vec("quadnmpc/Figure8-v1")`` with the full info and with ``info_keys=()``
  (interleaved) at 16, 1024, 4096 envs;
* Gymnasium ``SyncVectorEnv`` over :class:`oracles.numpy_env.NumpyQuadEnv` (a pure-NumPy
  transcription of the same environment, on :mod:`oracles.numpy_model`) at 1, 16, 256 envs;
* SB3 ``DummyVecEnv`` / ``SubprocVecEnv`` over ``QuadEnv`` and our ``QuadVecEnv`` at 16 envs;
* SB3 PPO training fps on ``QuadVecEnv`` vs ``DummyVecEnv`` (16 envs).

Prints a table and writes JSON (default ``benchmarks/results/bench_env.json``). Never asserts.

    python benchmarks/bench_env.py [--quick] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import _repo_path  # noqa: F401  (the repository root, for oracles/)
import gymnasium as gym
import numpy as np

import quadnmpc
from oracles.numpy_env import NumpyQuadEnv
from quadnmpc._core import BatchEnv
from quadnmpc.envs import QuadEnv
from quadnmpc.vector import QuadVectorEnv

# -- Timing helpers -----------------------------------------------------------------------------


def timed(fn, min_time: float) -> tuple[float, int]:
    """Run ``fn()`` (one batch of work returning its env-steps) until ``min_time`` s elapsed."""
    fn()  # warm-up
    steps, start = 0, time.perf_counter()
    while True:
        steps += fn()
        elapsed = time.perf_counter() - start
        if elapsed >= min_time:
            return steps / elapsed, steps


def bench_single(min_time: float, make) -> float:
    env = make()
    env.reset(seed=0)
    a = np.zeros(4, np.float32)
    step = env.step

    def run() -> int:
        for _ in range(1000):
            _, _, terminated, truncated, _ = step(a)
            if terminated or truncated:
                env.reset()
        return 1000

    rate, _ = timed(run, min_time)
    env.close()
    return rate


def bench_gym_vector(env, n: int, min_time: float, chunk: int) -> float:
    env.reset(seed=0)
    a = np.zeros((n, 4), np.float32)

    def run() -> int:
        for _ in range(chunk):
            env.step(a)
        return chunk * n

    rate, _ = timed(run, min_time)
    env.close()
    return rate


def bench_interleaved(n: int, min_time: float, chunk: int) -> tuple[float, float]:
    """Env-steps/s of ``QuadVectorEnv`` on a straight line without and with a forest per env,
    the two stepped in alternating chunks until each has run ``min_time``."""
    line = quadnmpc.Reference.line([0, 0, 1], [1, 0, 0], 20.0)
    return interleaved(
        [QuadVectorEnv(n, task=line), QuadVectorEnv(n, task=line, obstacles="forest")],
        n,
        min_time,
        chunk,
    )


def interleaved(envs: list, n: int, min_time: float, chunk: int) -> tuple[float, ...]:
    """Env-steps/s of each of ``envs`` (``n`` sub-envs each, zero actions), stepped in
    alternating chunks of ``chunk`` steps until each has run ``min_time``."""
    a = np.zeros((n, 4), np.float32)
    spent = [0.0] * len(envs)
    steps = [0] * len(envs)
    for env in envs:
        env.reset(seed=0)
    while min(spent) < min_time:
        for i, env in enumerate(envs):
            start = time.perf_counter()
            for _ in range(chunk):
                env.step(a)
            spent[i] += time.perf_counter() - start
            steps[i] += chunk * n
    for env in envs:
        env.close()
    return tuple(k / s for k, s in zip(steps, spent, strict=True))


def bench_core(n: int, min_time: float, chunk: int) -> float:
    core = BatchEnv({"autoreset": "next_step"}, n)
    core.reset()
    a = np.zeros((n, 4), np.float32)

    def run() -> int:
        for _ in range(chunk):
            core.step(a)
        return chunk * n

    rate, _ = timed(run, min_time)
    return rate


def bench_sb3(venv, n: int, min_time: float, chunk: int) -> float:
    venv.reset()
    a = np.zeros((n, 4), np.float32)

    def run() -> int:
        for _ in range(chunk):
            venv.step(a)
        return chunk * n

    rate, _ = timed(run, min_time)
    venv.close()
    return rate


def bench_ppo(venvs: dict[str, Any], timesteps: int, rounds: int) -> dict[str, float]:
    """PPO training fps per vec env, the runs interleaved (A B A B …) so that load from other
    jobs on the machine hits both alike; the median of ``rounds`` runs each."""
    from stable_baselines3 import PPO

    models = {
        name: PPO("MlpPolicy", venv, n_steps=128, batch_size=512, n_epochs=1, seed=0, device="cpu")
        for name, venv in venvs.items()
    }
    for model in models.values():
        model.learn(total_timesteps=2048)  # warm-up (torch init)
    fps: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(rounds):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(total_timesteps=timesteps, reset_num_timesteps=False)
            fps[name].append(timesteps / (time.perf_counter() - start))
    return {name: float(np.median(values)) for name, values in fps.items()}


# -- Main ---------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter timings (noisier)")
    parser.add_argument("--json", default=str(Path(__file__).parent / "results" / "bench_env.json"))
    parser.add_argument("--no-sb3", action="store_true", help="skip the SB3 rows")
    args = parser.parse_args()
    t = 0.5 if args.quick else 2.0
    rows: list[dict[str, Any]] = []

    def add(name: str, n: int, rate: float, note: str = "") -> None:
        rows.append({"name": name, "num_envs": n, "env_steps_per_s": rate, "note": note})
        print(f"  {name:<44} n={n:>5}  {rate:>14,.0f} env-steps/s  {note}", flush=True)

    print("single env")
    add("QuadEnv.step (raw env)", 1, bench_single(t, QuadEnv))
    add("gym.make QuadEnv (TimeLimit, OrderEnforcing, checker)", 1,
        bench_single(t, lambda: gym.make("quadnmpc/Figure8-v0")))  # fmt: skip
    add("NumpyQuadEnv.step (pure-NumPy peer)", 1, bench_single(t, NumpyQuadEnv))

    print("vector envs")
    for n in (1, 16, 256, 4096):
        chunk = max(1, 20_000 // n)
        add("QuadVectorEnv (Rust batch)", n, bench_gym_vector(QuadVectorEnv(n), n, t, chunk))
    for n in (256, 4096):
        add("_core.BatchEnv.step (no info dict)", n, bench_core(n, t, max(1, 20_000 // n)))
    # The info a user did not ask for: the full info (default) against `info_keys=()` and the
    # bare core, interleaved chunk by chunk.
    for n in (16, 1024, 4096):
        full, none = interleaved(
            [gym.make_vec("quadnmpc/Figure8-v1", num_envs=n),
             gym.make_vec("quadnmpc/Figure8-v1", num_envs=n, info_keys=())],
            n, t, max(1, 20_000 // n))  # fmt: skip
        add("gym.make_vec Figure8-v1, full info", n, full, "interleaved with the next row")
        add("gym.make_vec Figure8-v1, info_keys=()", n, none, "no info built")
    # Obstacles: the forest task (20 pillars and the ground per env) against the same line task
    # without them, interleaved chunk by chunk (the machine's load changes within seconds).
    for n in (256, 4096):
        free, forest = bench_interleaved(n, t, max(1, 20_000 // n))
        add("QuadVectorEnv line task, no obstacles", n, free, "interleaved with the next row")
        add("QuadVectorEnv line task, forest of 20", n, forest,
            "obstacle observation, clearance, collision check")  # fmt: skip
    for n in (1, 16, 256):
        envs = gym.vector.SyncVectorEnv([NumpyQuadEnv for _ in range(n)])
        add("SyncVectorEnv(NumpyQuadEnv)", n, bench_gym_vector(envs, n, t, max(1, 2000 // n)))

    if not args.no_sb3:
        try:
            from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

            from quadnmpc.sb3 import QuadVecEnv
        except ImportError:
            print("stable-baselines3 not installed: SB3 rows skipped")
        else:
            print("SB3 vec envs")
            n = 16
            add("sb3 QuadVecEnv (Rust batch, full infos)", n, bench_sb3(QuadVecEnv(n), n, t, 1000))
            add("sb3 QuadVecEnv (Rust batch, full_info=False)", n,
                bench_sb3(QuadVecEnv(n, full_info=False), n, t, 1000))  # fmt: skip
            add("sb3 DummyVecEnv(QuadEnv)", n,
                bench_sb3(DummyVecEnv([QuadEnv for _ in range(n)]), n, t, 200))  # fmt: skip
            add("sb3 SubprocVecEnv(QuadEnv)", n,
                bench_sb3(SubprocVecEnv([QuadEnv for _ in range(n)]), n, t, 50))  # fmt: skip
            print("SB3 PPO training (n_steps=128, batch 512, 1 epoch, MLP, CPU)")
            steps, rounds = (4096, 1) if args.quick else (8192, 5)
            venvs = {
                "PPO fps on sb3 QuadVecEnv": QuadVecEnv(n),
                "PPO fps on DummyVecEnv(QuadEnv)": DummyVecEnv([QuadEnv for _ in range(n)]),
            }
            for name, fps in bench_ppo(venvs, steps, rounds).items():
                add(name, n, fps, f"train fps, median of {rounds}")

    def rate(name: str, n: int) -> float:
        return next(r["env_steps_per_s"] for r in rows if r["name"] == name and r["num_envs"] == n)

    ratio16 = rate("QuadVectorEnv (Rust batch)", 16) / rate("SyncVectorEnv(NumpyQuadEnv)", 16)
    summary = {
        "single_env_steps_per_s": rate("QuadEnv.step (raw env)", 1),
        "vector_4096_env_steps_per_s": rate("QuadVectorEnv (Rust batch)", 4096),
        "vector_16_vs_numpy_sync_16": ratio16,
        "forest_4096_vs_no_obstacles": rate("QuadVectorEnv line task, forest of 20", 4096)
        / rate("QuadVectorEnv line task, no obstacles", 4096),
        "make_vec_4096_no_info_vs_full_info": rate("gym.make_vec Figure8-v1, info_keys=()", 4096)
        / rate("gym.make_vec Figure8-v1, full info", 4096),
    }
    print("\nsummary (targets: single >= 150k/s, 4096 envs >= 2M/s, 16 envs >= 10x NumPy peer, "
          "forest >= 0.5x without obstacles)")  # fmt: skip
    for key, value in summary.items():
        print(f"  {key:<34} {value:,.1f}")
    out = {
        "rows": rows,
        "summary": summary,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "quadnmpc": quadnmpc.__version__,
        },
        "command": "python benchmarks/bench_env.py" + (" --quick" if args.quick else ""),
        "unix_time": time.time(),
    }
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
