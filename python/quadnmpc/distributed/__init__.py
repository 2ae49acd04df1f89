"""Scale-out on Ray (the ``ray`` extra): NMPC labels over Ray Data, envs in Ray actors.

* :func:`label_dataset` adds the NMPC's label to every row of a ``ray.data.Dataset`` of states
  (``map_batches`` over a pool of actors, each with its own controller); :func:`states_dataset`
  reads states from Parquet, NumPy or a Minari dataset.
* :class:`RayVecEnv` (SB3) and :class:`RayVectorEnv` (Gymnasium): the native vector envs with
  their sub-envs sharded over Ray actors, the same episodes as in process.
"""

from typing import Any

from quadnmpc.distributed._envs import EnvActorError, RayBatchEnv, RayVectorEnv, shard_sizes
from quadnmpc.distributed._label import (
    LABEL_COLUMNS,
    NmpcLabeller,
    label_dataset,
    minari_states,
    state_matrix,
    states_dataset,
)

__all__ = [
    "LABEL_COLUMNS",
    "EnvActorError",
    "NmpcLabeller",
    "RayBatchEnv",
    "RayVecEnv",
    "RayVectorEnv",
    "label_dataset",
    "minari_states",
    "shard_sizes",
    "state_matrix",
    "states_dataset",
]


def __getattr__(name: str) -> Any:
    # RayVecEnv needs stable-baselines3 (the `rl` extra): built on first access.
    if name == "RayVecEnv":
        from quadnmpc.distributed._envs import _vec_env_class

        cls = _vec_env_class()
        globals()["RayVecEnv"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
