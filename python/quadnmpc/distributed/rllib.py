"""RLlib PPO (new API stack) on the quadnmpc envs: a shipped config and a short example.

The env is given to RLlib by its Gymnasium id, prefixed with the module that registers it
(``"quadnmpc:quadnmpc/Hover-v1"``: Gymnasium imports ``quadnmpc`` in each env runner before the
lookup, since it has no plugin discovery). With ``vectorize="native"`` (default) each
``SingleAgentEnvRunner`` builds its ``num_envs_per_env_runner`` envs through the id's
``vector_entry_point``, one :class:`~quadnmpc.vector.QuadVectorEnv` (one Rust batch);
``vectorize="sync"`` / ``"async"`` make RLlib wrap single ``QuadEnv`` s in Gymnasium's
``SyncVectorEnv`` / ``AsyncVectorEnv`` instead (``benchmarks/bench_ray.py`` measures both).

Example (needs the ``ray`` and ``rl`` extras plus ``ray[rllib]``)::

    python -m quadnmpc.distributed.rllib --task hover --iterations 100
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping, Sequence
from typing import Any

from quadnmpc._core import InvalidParameterError

__all__ = ["VECTORIZE", "env_id", "ppo_config"]

#: ``vectorize`` argument -> Gymnasium ``VectorizeMode`` value.
VECTORIZE = {"native": "vector_entry_point", "sync": "sync", "async": "async"}
_NAMES = {"hover": "Hover", "figure8": "Figure8", "spiral": "Spiral"}


def env_id(task: str, version: str = "v1") -> str:
    """The id RLlib is given: ``"quadnmpc:quadnmpc/<Task>-<version>"``."""
    if task not in _NAMES:
        raise InvalidParameterError(f"unknown task {task!r}; expected one of {tuple(_NAMES)}")
    if version not in ("v0", "v1"):
        raise InvalidParameterError(f"unknown env version {version!r}; expected 'v0' or 'v1'")
    return f"quadnmpc:quadnmpc/{_NAMES[task]}-{version}"


def ppo_config(
    task: str = "hover",
    *,
    vectorize: str = "native",
    num_env_runners: int = 1,
    num_envs_per_env_runner: int = 16,
    env_config: Mapping[str, Any] | None = None,
    version: str = "v1",
    seed: int | None = 0,
) -> Any:
    """RLlib ``PPOConfig`` for ``task`` on the ``-v1`` env (new API stack).

    Hyperparameters follow SB3's PPO defaults, the recipe measured in ``docs/learning.md``
    (learning rate 3e-4, γ 0.99, λ 0.95, clip 0.2, 10 epochs, 64-64 tanh MLP), with
    observations normalised by RLlib's ``MeanStdFilter`` connector (SB3: ``VecNormalize``), a
    4096-step batch in minibatches of 256, and no value-function clipping (episode returns
    reach ~300, RLlib's default clip of 10 would stall the critic).

    Arguments:
        task: ``"hover"``, ``"figure8"`` or ``"spiral"``.
        vectorize: ``"native"`` (one Rust batch per env runner), ``"sync"`` or ``"async"``.
        num_env_runners: remote env runners (Ray actors; 0 samples in the driver).
        num_envs_per_env_runner: envs each runner steps.
        env_config: env arguments (as ``gym.make``'s), e.g. ``{"disturbance": "wind"}``.
        version: ``"v1"`` (default) or ``"v0"``.
        seed: RLlib's seed (``None``: unseeded).

    Raises:
        InvalidParameterError: an unknown task, version or vectorize mode.
    """
    from ray.rllib.algorithms.ppo import PPOConfig

    if vectorize not in VECTORIZE:
        raise InvalidParameterError(
            f"unknown vectorize {vectorize!r}; expected one of {tuple(VECTORIZE)}"
        )
    config = (
        PPOConfig()
        .environment(env_id(task, version), env_config=dict(env_config or {}))
        .env_runners(
            num_env_runners=num_env_runners,
            num_envs_per_env_runner=num_envs_per_env_runner,
            gym_env_vectorize_mode=VECTORIZE[vectorize],
            env_to_module_connector=_mean_std_filter,
        )
        .training(
            lr=3e-4,
            gamma=0.99,
            lambda_=0.95,
            clip_param=0.2,
            num_epochs=10,
            train_batch_size_per_learner=4096,
            minibatch_size=256,
            entropy_coeff=0.0,
            vf_loss_coeff=0.5,
            vf_clip_param=float("inf"),
            grad_clip=0.5,
        )
        .rl_module(
            model_config={
                "fcnet_hiddens": [64, 64],
                "fcnet_activation": "tanh",
                "vf_share_layers": False,
            }
        )  # fmt: skip
        .debugging(seed=seed)
    )
    return config


def _mean_std_filter(env: Any = None, spaces: Any = None, device: Any = None) -> Any:
    from ray.rllib.connectors.env_to_module import MeanStdFilter

    return MeanStdFilter()


def main(argv: Sequence[str] | None = None) -> int:
    import ray

    ap = argparse.ArgumentParser(description="RLlib PPO on a quadnmpc env (the shipped config)")
    ap.add_argument("--task", default="hover", choices=list(_NAMES))
    ap.add_argument("--vectorize", default="native", choices=list(VECTORIZE))
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--env-runners", type=int, default=1)
    ap.add_argument("--envs-per-runner", type=int, default=16)
    ap.add_argument("--address", default=None, help="Ray cluster (default: local)")
    args = ap.parse_args(argv)
    ray.init(address=args.address, log_to_driver=False)
    algo = ppo_config(args.task, vectorize=args.vectorize, num_env_runners=args.env_runners,
                      num_envs_per_env_runner=args.envs_per_runner).build_algo()  # fmt: skip
    start = time.perf_counter()
    for i in range(args.iterations):
        runners = algo.train()["env_runners"]
        print(f"iter {i + 1:4d}  env steps {runners['num_env_steps_sampled_lifetime']:>9.0f}  "
              f"return {runners.get('episode_return_mean', float('nan')):8.2f}  "
              f"length {runners.get('episode_len_mean', float('nan')):6.1f}  "
              f"{time.perf_counter() - start:7.1f} s", flush=True)  # fmt: skip
    algo.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
