"""NMPC labels for a Ray Data dataset of states (a stateful labeller per actor)."""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from quadnmpc._core import (
    InvalidParameterError,
    Nmpc,
    QuadnmpcError,
    QuadParams,
    Reference,
    ShapeError,
)

#: Columns :func:`label_dataset` adds to every row.
LABEL_COLUMNS = ("u", "status", "fallback", "cost", "iterations")

#: CPUs the labelling actors leave free on some node while the input is still to be read: Ray
#: Data's own tasks (file listing, reads, writes) ask for 1 CPU each by default, and actors
#: holding every CPU would leave them pending forever (ray-project/ray#44687).
TASK_CPUS = 1.0

#: How the pool-size fixes are spelled in a message (the library's and the CLI's arguments).
_FIX = "concurrency=/num_cpus= (CLI: --concurrency/--num-cpus)"


class LabelResourceError(QuadnmpcError, RuntimeError):
    """The cluster cannot run a labelling job as asked: no node can hold one labelling actor, one
    actor would leave no CPU for Ray Data's read tasks, or a running job made no progress for
    ``stall_timeout`` seconds (:func:`write_labels`)."""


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
    concurrency: int | None = None,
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

    The pool is sized to the cluster as it is now (Ray is started here if it is not, at
    ``RAY_ADDRESS`` or locally): Ray Data starts the actors before any other task, so actors
    holding every CPU would leave the tasks reading the input pending forever. Unless
    ``dataset`` is materialized (``ray.data.MaterializedDataset``: ``from_arrow``, ``.npz``,
    arrays, Minari, ``ds.materialize()``), the pool is at most as large as leaves
    :data:`TASK_CPUS` free on some node however Ray places the actors (:func:`pool_size`).
    ``concurrency=None`` takes that many (for a materialized dataset, at most one per block); a
    larger ``concurrency`` is lowered to it with a warning. On a 2-CPU machine with the default
    ``num_cpus=1`` that is one actor for a Parquet input and up to two for arrays.

    Run the job with :func:`write_labels` to have it fail with :class:`LabelResourceError`,
    rather than wait, if it still stalls (other jobs holding the CPUs, a cluster that shrank);
    other consumers (``to_pandas``, ``iter_batches`` …) have Ray Data's own no-progress guard
    (``DataContext.execution_no_progress_timeout_s``, where the Ray version has it).

    Raises:
        InvalidParameterError: a bad preset, mode, setting, task or pool size (checked here,
            before any actor starts).
        LabelResourceError: no node of the cluster has ``num_cpus`` CPUs, or one actor of
            ``num_cpus`` would leave no CPU for the tasks reading a dataset that is not
            materialized (checked here, before any actor starts).
    """
    ray = _ray()
    overrides = {**dict(settings or {}), "mode": mode}
    # Build the controller once here: a bad preset, setting or task raises now, in the caller.
    Nmpc(preset, params, **overrides)
    _reference(task)
    if concurrency is not None:
        concurrency = _positive_int("concurrency", concurrency)
    batch_size = _positive_int("batch_size", batch_size)
    if not (isinstance(num_cpus, int | float) and num_cpus > 0):
        raise InvalidParameterError(f"num_cpus must be > 0, got {num_cpus!r}")
    if not ray.is_initialized():
        ray.init()  # RAY_ADDRESS if set, else a local instance (as ray.data would)
    concurrency = _fit_pool(ray, dataset, concurrency, float(num_cpus))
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


def pool_size(node_cpus: Sequence[float], num_cpus: float, reserve: float = TASK_CPUS) -> int:
    """The most actors of ``num_cpus`` CPUs that nodes of ``node_cpus`` CPUs can hold while,
    however Ray places them, some node keeps ``reserve`` CPUs free (0: the nodes cannot).

    A node of ``c`` CPUs is left with less than ``reserve`` by ``floor((c - reserve) /
    num_cpus) + 1`` actors (by none if ``c < reserve``); when it cannot hold that many it is
    never full. If every node can be filled, one actor fewer than the sum of those counts keeps
    one node free; otherwise every actor that fits is safe. ``reserve=0``: every actor that fits.
    """
    eps = 1e-9  # Ray rounds resources to 1e-4: a float quotient just under an integer is it
    fits = [math.floor(c / num_cpus + eps) for c in node_cpus]
    if reserve <= 0:
        return sum(fits)
    fill = []
    for c, k in zip(node_cpus, fits, strict=True):
        if c < reserve - eps:
            fill.append(0)
            continue
        m = math.floor((c - reserve) / num_cpus + eps) + 1
        if m > k:
            return sum(fits)  # this node always keeps `reserve` free
        fill.append(m)
    return max(0, sum(fill) - 1)


def _node_cpus(ray: Any) -> list[float]:
    return [float(n["Resources"].get("CPU", 0.0)) for n in ray.nodes() if n.get("Alive")]


def _fit_pool(ray: Any, dataset: Any, concurrency: int | None, num_cpus: float) -> int:
    """The actor pool for :func:`label_dataset` on this cluster (see there)."""
    nodes = _node_cpus(ray)
    total, largest = sum(nodes), max(nodes, default=0.0)
    where = f"the cluster has {total:g} CPUs ({len(nodes)} node(s), the largest {largest:g})"
    if pool_size(nodes, num_cpus, reserve=0) == 0:
        raise LabelResourceError(
            f"no labelling actor of num_cpus={num_cpus:g} can start: {where}; pass a smaller "
            f"num_cpus (CLI: --num-cpus) or add CPUs"
        )
    from ray.data.dataset import MaterializedDataset

    materialized = isinstance(dataset, MaterializedDataset)
    reserve = 0.0 if materialized else TASK_CPUS
    fit = pool_size(nodes, num_cpus, reserve)
    if fit == 0:
        raise LabelResourceError(
            f"one labelling actor of num_cpus={num_cpus:g} would leave no node {reserve:g} CPU "
            f"for Ray Data's tasks reading the input, and the job would hang: {where}. Pass a "
            f"smaller num_cpus (CLI: --num-cpus), materialize the dataset first "
            f"(ds.materialize()), or start Ray with more CPUs (ray.init(num_cpus=...))"
        )
    if concurrency is None:
        return max(1, min(fit, dataset.num_blocks())) if materialized else fit
    if concurrency > fit:
        room = f" with {reserve:g} CPU left for Ray Data's read tasks" if reserve else ""
        warnings.warn(
            f"concurrency={concurrency} labelling actors of num_cpus={num_cpus:g} do not fit: "
            f"{where}{room}: using {fit} actor(s) (pass concurrency<={fit}, or a smaller "
            f"num_cpus for more actors; CLI: --concurrency/--num-cpus)",
            UserWarning,
            stacklevel=3,
        )
        return fit
    return concurrency


def write_labels(
    labelled: Any, path: str | Path, *, stall_timeout: float | None = 600.0, **write_args: Any
) -> None:
    """Run a labelling job: ``labelled.write_parquet(path, **write_args)`` (a directory of
    Parquet files), failing instead of waiting forever when the job stops making progress.

    Arguments:
        labelled: what :func:`label_dataset` returns (or any ``ray.data.Dataset``).
        path: the Parquet directory to write.
        stall_timeout: seconds the job may go without any of its operators taking in or
            handing on a block (Ray Data's no-progress guard, ``DataContext.
            execution_no_progress_timeout_s``, set for this write only) before it fails; more
            than one batch takes to label. ``None``: wait for ever. Ignored, with a warning, by
            a Ray Data without that guard.

    Raises:
        InvalidParameterError: a ``stall_timeout`` that is not ``None`` or > 0.
        LabelResourceError: the job made no progress for ``stall_timeout`` seconds (the cluster
            cannot run the actors and Ray Data's tasks at once, say because other jobs hold
            the CPUs); Ray Data's ``ExecutionTimeoutError`` is its cause.
    """
    _ray()
    from ray.data.context import DataContext

    if stall_timeout is not None and (
        isinstance(stall_timeout, bool)
        or not isinstance(stall_timeout, int | float)
        or not stall_timeout > 0
    ):
        raise InvalidParameterError(f"stall_timeout must be > 0 or None, got {stall_timeout!r}")
    context = getattr(labelled, "context", None)
    key = "execution_no_progress_timeout_s"
    if not isinstance(context, DataContext) or not hasattr(context, key):
        if stall_timeout is not None:
            warnings.warn(
                "this Ray Data has no no-progress guard (DataContext."
                "execution_no_progress_timeout_s): stall_timeout is ignored",
                UserWarning,
                stacklevel=2,
            )
        labelled.write_parquet(str(path), **write_args)
        return
    from ray.data.exceptions import ExecutionTimeoutError

    before = getattr(context, key)
    setattr(context, key, -1 if stall_timeout is None else float(stall_timeout))
    try:
        labelled.write_parquet(str(path), **write_args)
    except ExecutionTimeoutError as e:
        ray = _ray()
        cpus = ray.cluster_resources().get("CPU", 0.0)
        free = ray.available_resources().get("CPU", 0.0)
        raise LabelResourceError(
            f"the labelling job made no progress for {getattr(context, key):g} s and was "
            f"stopped: the cluster has {cpus:g} CPUs, {free:g} free now. A job that stalls "
            f"usually cannot run its labelling actors next to Ray Data's read and write tasks, "
            f"or other work holds the CPUs: set {_FIX} lower, free the CPUs, or raise "
            f"stall_timeout if one batch takes longer to label"
        ) from e
    finally:
        setattr(context, key, before)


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
    * a Minari dataset (a ``MinariDataset`` or its id) written by
      :func:`quadnmpc.learn.data.collect`:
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
    state of a Minari dataset from :func:`quadnmpc.learn.data.collect` (its ``infos`` hold ``state``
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
