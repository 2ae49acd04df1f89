"""NMPC labels for a Ray Data dataset of states (a stateful labeller per actor)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from quadnmpc._core import InvalidParameterError, Nmpc, QuadParams, Reference, ShapeError

#: Columns :func:`label_dataset` adds to every row.
LABEL_COLUMNS = ("u", "status", "fallback", "cost", "iterations")


def _ray() -> Any:
    try:
        import ray
        import ray.data  # noqa: F401 - the submodule is what the functions below use
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError("quadnmpc.distributed needs Ray Data: pip install 'quadnmpc[ray]'") from e
    return ray


def _reference(task: str | Reference) -> Reference:
    if isinstance(task, Reference):
        return task
    if isinstance(task, str):
        return Reference.by_name(task)
    raise InvalidParameterError(f"task must be a task name or a Reference, got {task!r}")


def state_matrix(column: Any, name: str = "state") -> np.ndarray:
    """A batch's state column as a C-contiguous ``(n, 12)`` float64 array.

    Ray hands a fixed-shape tensor column over as a 2-D array and a Parquet list column as an
    object array of 1-D arrays; both are accepted.

    Raises:
        ShapeError: a row that is not 12 numbers.
    """
    a = np.asarray(column)
    if a.dtype == object:
        rows = list(a)
        if any(np.shape(r) != (12,) for r in rows):
            bad = next(np.shape(r) for r in rows if np.shape(r) != (12,))
            raise ShapeError(f"column {name!r}: every row must hold 12 numbers, got shape {bad}")
        a = np.array(rows, dtype=np.float64).reshape(len(rows), 12)
    if a.ndim != 2 or a.shape[1] != 12:
        raise ShapeError(f"column {name!r} must be (n, 12), got {a.shape}")
    return np.ascontiguousarray(a, dtype=np.float64)


class NmpcLabeller:
    """The callable class :func:`label_dataset` maps over batches: one per Ray actor, holding its
    own :class:`~quadnmpc.Nmpc` and labelling a whole batch with the GIL-free
    :meth:`~quadnmpc.Nmpc.solve_batch` (each state solved cold, so a label does not depend on
    the batch it falls in).

    Arguments:
        preset, params, settings: the controller (``Nmpc(preset, params, **settings)``).
        task: task name or :class:`~quadnmpc.Reference`.
        state_column, time_column: where the states ``(12,)`` and times [s] are.
        threads: rayon threads for the batch solve (0: every core of the node); set before the
            actor's first solve, as ``RAYON_NUM_THREADS``.
    """

    def __init__(
        self,
        preset: str,
        task: str | Reference,
        params: QuadParams | None = None,
        settings: Mapping[str, Any] | None = None,
        state_column: str = "state",
        time_column: str = "time",
        threads: int = 0,
    ) -> None:
        if threads > 0:
            os.environ["RAYON_NUM_THREADS"] = str(threads)
        self.nmpc = Nmpc(preset, params, **dict(settings or {}))
        self.reference = _reference(task)
        self.state_column = state_column
        self.time_column = time_column

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        taken = [c for c in LABEL_COLUMNS if c in batch]
        if taken:
            raise InvalidParameterError(
                f"the dataset already has column(s) {taken}, which labelling would overwrite"
            )
        for c in (self.state_column, self.time_column):
            if c not in batch:
                raise InvalidParameterError(f"no column {c!r} in the dataset ({sorted(batch)})")
        states = state_matrix(batch[self.state_column], self.state_column)
        times = np.ascontiguousarray(batch[self.time_column], dtype=np.float64)
        if times.shape != (len(states),):
            raise ShapeError(f"column {self.time_column!r} must be (n,), got {times.shape}")
        result = self.nmpc.solve_batch(states, times, self.reference)
        out = dict(batch)
        out["u"] = result.u
        out["status"] = np.asarray(result.status, dtype=str)
        out["fallback"] = result.fallback
        out["cost"] = result.cost
        out["iterations"] = result.iterations
        return out


def label_dataset(
    dataset: Any,
    *,
    task: str | Reference,
    preset: str = "tuned",
    mode: str = "full",
    params: QuadParams | None = None,
    settings: Mapping[str, Any] | None = None,
    concurrency: int = 2,
    batch_size: int = 512,
    num_cpus: float = 1.0,
    state_column: str = "state",
    time_column: str = "time",
) -> Any:
    """Add the NMPC's label to every row of a Ray Data ``dataset``.

    ``dataset`` has a column ``state`` (12 floats per row: a tensor or list column) and a column
    ``time`` [s]; every other column passes through untouched. The result is a lazy
    ``ray.data.Dataset`` with the columns ``u`` (4 floats: the input to apply, finite and within
    the bounds), ``status`` (str), ``fallback`` (bool), ``cost`` (float64, NaN for a fallback)
    and ``iterations`` (int64) added: each row's label is bit for bit what
    ``Nmpc(preset, params, mode=mode, **settings).solve_batch`` gives in process.

    Labelling runs in ``map_batches`` on a pool of ``concurrency`` actors, each reserving
    ``num_cpus`` CPUs and solving with that many rayon threads; ``batch_size`` rows per call.
    A failed or killed actor is restarted and its batches retried by Ray Data, so no row is lost
    or labelled twice (``tests/test_distributed.py``).

    Raises:
        InvalidParameterError: a bad preset, mode, setting, task or pool size (checked here,
            before any actor starts).
    """
    ray = _ray()
    overrides = {**dict(settings or {}), "mode": mode}
    # Build the controller once here: a bad preset, setting or task raises now, in the caller.
    Nmpc(preset, params, **overrides)
    _reference(task)
    concurrency = _positive_int("concurrency", concurrency)
    batch_size = _positive_int("batch_size", batch_size)
    if not (isinstance(num_cpus, int | float) and num_cpus > 0):
        raise InvalidParameterError(f"num_cpus must be > 0, got {num_cpus!r}")
    threads = max(1, int(num_cpus))
    return dataset.map_batches(
        NmpcLabeller,
        fn_constructor_kwargs={
            "preset": preset,
            "task": task,
            "params": params,
            "settings": overrides,
            "state_column": state_column,
            "time_column": time_column,
            "threads": threads,
        },
        batch_size=batch_size,
        batch_format="numpy",
        compute=ray.data.ActorPoolStrategy(size=concurrency),
        num_cpus=num_cpus,
        # Ray Data's actor pools restart a dead actor and retry its batches by default; the new
        # actor builds a new controller (labels are cold solves: nothing is lost with the old).
        udf_modifying_row_count=False,
    )


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise InvalidParameterError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def states_dataset(source: Any, *, block_rows: int = 4096) -> Any:
    """A Ray Data dataset of states to label, from:

    * a ``ray.data.Dataset`` (returned as is);
    * a path to Parquet (a file or a directory; read with ``ray.data.read_parquet``);
    * a path to ``.npz``, or a mapping of arrays: columns ``state`` ``(n, 12)``, ``time``
      ``(n,)`` and any others of length ``n`` (kept), split into blocks of ``block_rows`` rows;
    * a Minari dataset (a ``MinariDataset`` or its id) written by :func:`quadnmpc.data.collect`:
      one row per recorded state, with columns ``episode_id``, ``step``, ``state``, ``time``.

    Raises:
        InvalidParameterError: a source of none of these kinds, or arrays of unequal lengths.
    """
    ray = _ray()
    if isinstance(source, ray.data.Dataset):
        return source
    if isinstance(source, str | Path) and str(source).endswith(".npz"):
        with np.load(source) as f:
            return _from_arrays({k: f[k] for k in f.files}, block_rows)
    if isinstance(source, Mapping):
        return _from_arrays(source, block_rows)
    if isinstance(source, str | Path) and (
        str(source).endswith(".parquet") or Path(source).is_dir()
    ):
        return ray.data.read_parquet(str(source))
    if _is_minari(source):
        return _from_arrays(minari_states(source), block_rows)
    raise InvalidParameterError(
        f"cannot read states from {source!r}: expected a ray Dataset, a Parquet path, an .npz "
        "path, a mapping of arrays or a Minari dataset"
    )


def _is_minari(source: Any) -> bool:
    if type(source).__name__ == "MinariDataset":
        return True
    return isinstance(source, str) and "/" in source and not Path(source).exists()


def minari_states(dataset: Any) -> dict[str, np.ndarray]:
    """Columns ``episode_id``, ``step``, ``state`` ``(n, 12)`` and ``time`` of every recorded
    state of a Minari dataset from :func:`quadnmpc.data.collect` (its ``infos`` hold ``state``
    and ``time``).

    Raises:
        InvalidParameterError: the episodes' infos have no ``state`` / ``time``.
    """
    import minari

    if isinstance(dataset, str):
        dataset = minari.load_dataset(dataset)
    ids, steps, states, times = [], [], [], []
    for episode in dataset.iterate_episodes():
        infos = episode.infos
        if "state" not in infos or "time" not in infos:
            raise InvalidParameterError(
                f"episode {episode.id} has no 'state'/'time' infos: not a quadnmpc dataset"
            )
        n = len(infos["time"])
        ids.append(np.full(n, episode.id, dtype=np.int64))
        steps.append(np.arange(n, dtype=np.int64))
        states.append(np.asarray(infos["state"], dtype=np.float64))
        times.append(np.asarray(infos["time"], dtype=np.float64))
    return {
        "episode_id": np.concatenate(ids),
        "step": np.concatenate(steps),
        "state": np.concatenate(states).reshape(-1, 12),
        "time": np.concatenate(times),
    }


def _from_arrays(columns: Mapping[str, Any], block_rows: int) -> Any:
    import pyarrow as pa
    from ray.data.extensions import ArrowTensorArray

    ray = _ray()
    arrays = {k: np.asarray(v) for k, v in columns.items()}
    lengths = {len(v) for v in arrays.values()}
    if len(lengths) != 1:
        raise InvalidParameterError(
            f"columns of unequal lengths: { {k: len(v) for k, v in arrays.items()} }"
        )
    (n,) = lengths
    table = pa.table(
        {k: ArrowTensorArray.from_numpy(v) if v.ndim > 1 else v for k, v in arrays.items()}
    )
    block_rows = _positive_int("block_rows", block_rows)
    blocks = [table.slice(i, block_rows) for i in range(0, max(n, 1), block_rows)]
    return ray.data.from_arrow(blocks)
