"""Scale-out on Ray (the ``ray`` extra): NMPC labels over Ray Data, envs in Ray actors.

* :func:`label_dataset` adds the NMPC's label to every row of a ``ray.data.Dataset`` of states
  (``map_batches`` over a pool of actors, each with its own controller, sized to leave Ray Data's
  read tasks a CPU); :func:`states_dataset` reads states from Parquet, NumPy or a Minari dataset;
  :func:`write_labels` runs the job to Parquet, a :class:`LabelResourceError` if it stalls.
* :class:`RayVecEnv` (SB3) and :class:`RayVectorEnv` (Gymnasium): the native vector envs with
  their sub-envs sharded over Ray actors, the same episodes as in process.
"""

from typing import Any

from quadnmpc.distributed._envs import EnvActorError, RayBatchEnv, RayVectorEnv, shard_sizes
from quadnmpc.distributed._label import (
    LABEL_COLUMNS,
    TASK_CPUS,
    LabelResourceError,
    NmpcLabeller,
    label_dataset,
    minari_states,
    pool_size,
    state_matrix,
    states_dataset,
    write_labels,
)

__all__ = [
    "LABEL_COLUMNS",
    "TASK_CPUS",
    "EnvActorError",
    "LabelResourceError",
    "NmpcLabeller",
    "RayBatchEnv",
    "RayVecEnv",
    "RayVectorEnv",
    "label_dataset",
    "minari_states",
    "pool_size",
    "shard_sizes",
    "state_matrix",
    "states_dataset",
    "write_labels",
]


def __getattr__(name: str) -> Any:
    # RayVecEnv needs stable-baselines3 (the `rl` extra): built on first access.
    if name == "RayVecEnv":
        from quadnmpc.distributed._envs import _vec_env_class

        cls = _vec_env_class()
        globals()["RayVecEnv"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
