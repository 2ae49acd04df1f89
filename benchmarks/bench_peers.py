"""Vector-env throughput against a peer: quadnmpc's figure-8 vector env beside crazyflow's (JAX).

A harness: it measures and prints, it asserts nothing. Sides, at n = 16, 1024, 4096, 16384 envs:

* ``gym.make_vec("quadnmpc/Figure8-v1", num_envs=n)`` as users call it (full info dict);
* the same with ``info_keys=()`` (no info dict built);
* the bare Rust core ``quadnmpc._core.BatchEnv(config, n).step(a)``, twice: with the Figure8-v1
  config (``env.config`` of the env above: the same workload, randomized starts) and with
  ``{"autoreset": "next_step"}`` as in ``bench_env.py``'s ``bench_core`` (the core's defaults: the
  figure-8 from the seed's start, normalized actions);
* crazyflow's Gymnasium vector env for the figure-8 task, ``crazyflow.envs.FigureEightEnv(
  num_envs=n)`` (registered as ``DroneFigureEightTrajectory-v0``), with its defaults (so_rpy
  dynamics, attitude control, cf2x_L250, env freq = sim freq = 500 Hz), JAX pinned to the CPU.

Actions: hover on every side — zeros for quadnmpc (relative actions: 0 is the hover input; in the
core's normalized default 0 is hover too) and ``[0, 0, 0, hover thrust]`` for crazyflow (roll,
pitch, yaw, collective thrust; the thrust from its so_rpy parameters, as a JAX array made once).
Crazyflow's zero action would clip to the minimum thrust and crash every drone. Autoreset on both
sides (next step). One env step is not the same flight time on both sides: quadnmpc steps 0.1 s
(4 RK4 substeps), crazyflow 1/freq s (sim_freq/freq Euler substeps); the table also gives the
simulated seconds per step and the rates in simulated seconds per second.

The two sides live in two venvs: this script is a driver (run it with the project's venv, where
quadnmpc is installed; it imports neither quadnmpc nor crazyflow) that starts one worker process
per side — itself, ``--worker quadnmpc`` under ``sys.executable`` and ``--worker crazyflow`` under
the python of ``benchmarks/.venv-peers`` (created with ``python3.11 -m venv`` and the pinned
``PEER_REQUIREMENTS`` when missing or not matching, or always with ``--setup``; it is not a
project dependency). Workers read JSON lines on stdin (``build`` n, ``run`` k steps of a variant,
``probe``, ``quit``) and answer JSON lines on stdout. Per n each worker builds its envs once, times
the first reset + first step apart (for crazyflow: JAX compile time, excluded from the rates),
warms up, and picks a chunk length of about ``--chunk-time`` s. The driver then interleaves
chunks — one per variant per round, the order rotated each round — until every variant has stepped
at least ``--min-time`` s (20) at that n; a chunk's rate is its env-steps over its wall time
(crazyflow's outputs blocked on with ``jax.block_until_ready``, not copied to NumPy). Reported:
the best and the median chunk rate, their ratio to crazyflow's, and after timing one untimed probe
chunk each, the episode ends (terminated or truncated) per 1000 env-steps.

Prints a Markdown table and writes JSON (default ``benchmarks/results/bench_peers.json``) with the
machine, the versions, the settings and the rows. The workers run in a temporary directory (their
logs and MuJoCo's MUJOCO_LOG.TXT land there). A full run takes about 10 minutes on 2 cores.

    .venv/bin/python benchmarks/bench_peers.py [--setup] [--quick] [--min-time S] [--sizes N ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
DEFAULT_VENV = HERE / ".venv-peers"
#: What the peers' venv gets (crazyflow 0.4 and the JAX pip resolved for it; checked to work).
PEER_REQUIREMENTS = ("crazyflow==0.4.0", "jax==0.10.1", "jaxlib==0.10.1")
PEER_PYTHON = "python3.11"
SIZES = (16, 1024, 4096, 16384)
QUAD_VARIANTS = {
    "make_vec": 'quadnmpc gym.make_vec("quadnmpc/Figure8-v1"), full info',
    "make_vec_noinfo": "quadnmpc gym.make_vec(..., info_keys=())",
    "core_figure8": "quadnmpc _core.BatchEnv(Figure8-v1 config).step",
    "core_default": 'quadnmpc _core.BatchEnv({"autoreset": "next_step"}).step',
    "kernel": "quadnmpc lane kernel alone: Plant(substeps=4).step_inplace (the bound)",
}
#: Right-hand-side evaluations per RK4 substep.
RK4_STAGES = 4
CF_VARIANT = "crazyflow"
ENV_VARS = ("JAX_PLATFORMS", "XLA_FLAGS", "OMP_NUM_THREADS", "RAYON_NUM_THREADS",
            "OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "SCIPY_ARRAY_API")  # fmt: skip


# -- Workers (run in their own venvs; every import of a side's packages is in here) -------------


def _calibrate(step, chunk_time: float) -> tuple[int, float]:
    """Steps per chunk for about ``chunk_time`` s, from at least 0.2 s of untimed stepping."""
    k, start = 0, time.perf_counter()
    while True:
        step()
        k += 1
        elapsed = time.perf_counter() - start
        if elapsed >= 0.2 and k >= 3:
            per_step = elapsed / k
            return max(1, round(chunk_time / per_step)), per_step


class QuadWorker:
    side = "quadnmpc"

    def __init__(self) -> None:
        import gymnasium as gym
        import numpy as np

        import quadnmpc
        from quadnmpc._core import BatchEnv

        self.gym, self.np, self.quadnmpc, self.BatchEnv = gym, np, quadnmpc, BatchEnv
        self.envs: dict[str, Any] = {}

    def hello(self) -> dict:
        import gymnasium as gym
        import numpy as np

        core = Path(sys.modules["quadnmpc._core"].__file__)
        return {"python": platform.python_version(), "executable": sys.executable,
                "quadnmpc": self.quadnmpc.__version__, "gymnasium": gym.__version__,
                "numpy": np.__version__, "core_module": str(core),
                "core_module_mtime": time.strftime(
                    "%Y-%m-%dT%H:%M:%S", time.localtime(core.stat().st_mtime))}  # fmt: skip

    def _close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()

    def build(self, n: int, chunk_time: float) -> dict:
        gym, np = self.gym, self.np
        self._close()
        out: dict[str, Any] = {}
        a = np.zeros((n, 4), np.float32)
        self.action = a
        for name in QUAD_VARIANTS:
            t0 = time.perf_counter()
            if name == "make_vec":
                env = gym.make_vec("quadnmpc/Figure8-v1", num_envs=n)
            elif name == "make_vec_noinfo":
                env = gym.make_vec("quadnmpc/Figure8-v1", num_envs=n, info_keys=())
            elif name == "core_figure8":
                env = self.BatchEnv(dict(self.envs["make_vec"].config), n)
            elif name == "kernel":
                env = _Kernel(self.quadnmpc, n, dict(self.envs["make_vec"].config))
            else:
                env = self.BatchEnv({"autoreset": "next_step"}, n)
            t1 = time.perf_counter()
            if name.startswith("core") or name == "kernel":
                env.reset()
                config = env.config()
            else:
                env.reset(seed=0)
                config = dict(env.config)
            t2 = time.perf_counter()
            env.step(a)
            t3 = time.perf_counter()
            self.envs[name] = env
            chunk, per_step = _calibrate(lambda env=env: env.step(a), chunk_time)
            out[name] = {
                "build_s": t1 - t0, "first_reset_s": t2 - t1, "first_step_s": t3 - t2,
                "chunk_steps": chunk, "calibration_step_s": per_step,
                "sim_seconds_per_step": float(config["dt"]),
                "step_semantics": {k: config[k] for k in (
                    "task", "dt", "substeps", "integrator", "max_episode_steps", "action_mode",
                    "action_scale", "autoreset", "parallel_threshold")},
                "init_randomize": config["init"]["randomize"],
                "reward_kind": config["reward"]["kind"],
            }  # fmt: skip
        return {"variants": out}

    def run(self, variant: str, steps: int) -> dict:
        step, a = self.envs[variant].step, self.action
        start = time.perf_counter()
        for _ in range(steps):
            step(a)
        return {"elapsed_s": time.perf_counter() - start}

    def probe(self, variant: str, steps: int) -> dict:
        np, step, a = self.np, self.envs[variant].step, self.action
        ends = 0
        for _ in range(steps):
            out = step(a)
            ends += int(np.count_nonzero(np.logical_or(out[2], out[3])))
        return {"episode_ends": ends}


class _Kernel:
    """The env's physics alone — ``n`` hover states stepped in place by the plant's lane kernel
    with the env's period and substeps — in the env variants' interface (``step`` returns no
    episode ends): the rate the bare core's physics could reach without anything else of a
    step, reported as right-hand-side evaluations per second per core."""

    def __init__(self, quadnmpc: Any, n: int, config: dict) -> None:
        import numpy as np

        self.cfg = {k: config[k] for k in ("dt", "substeps", "integrator")}
        self.plant = quadnmpc.Plant(substeps=config["substeps"], integrator=config["integrator"])
        self.states = np.zeros((n, 12))
        self.states[:, 2] = 1.0
        self.u = np.full((n, 4), self.plant.params.hover_input)
        self.flags = np.zeros(n, dtype=bool)

    def reset(self) -> None:
        self.states[:, :] = 0.0
        self.states[:, 2] = 1.0

    def config(self) -> dict:
        return {**self.cfg, "task": "hover (plant only)", "max_episode_steps": None,
                "action_mode": None, "action_scale": None, "autoreset": None,
                "parallel_threshold": None, "init": {"randomize": False},
                "reward": {"kind": None}}  # fmt: skip

    def step(self, _a: Any) -> tuple:
        self.plant.step_inplace(self.states, self.u, self.cfg["dt"])
        return None, None, self.flags, self.flags

    def close(self) -> None:
        pass


class CrazyflowWorker:
    side = "crazyflow"

    def __init__(self, freq: int | None) -> None:
        os.environ.setdefault("JAX_PLATFORMS", "cpu")
        import crazyflow  # first: it sets SCIPY_ARRAY_API before scipy is imported
        import jax
        import jax.numpy as jnp
        import numpy as np
        from crazyflow.dynamics import load_params
        from crazyflow.envs import FigureEightEnv

        self.crazyflow, self.jax, self.jnp, self.np = crazyflow, jax, jnp, np
        self.load_params, self.FigureEightEnv = load_params, FigureEightEnv
        self.freq = freq
        self.env: Any = None

    def hello(self) -> dict:
        import importlib.metadata as md

        import gymnasium as gym

        jax = self.jax
        versions = {}
        for dist in ("crazyflow", "jax", "jaxlib", "mujoco", "mujoco-mjx", "gymnasium", "numpy",
                     "scipy"):  # fmt: skip
            try:
                versions[dist] = md.version(dist)
            except md.PackageNotFoundError:
                versions[dist] = None
        return {"python": platform.python_version(), "executable": sys.executable,
                "crazyflow": self.crazyflow.__version__, "jax": jax.__version__,
                "versions": versions, "gymnasium": gym.__version__,
                "jax_devices": [str(d) for d in jax.devices()],
                "jax_default_backend": jax.default_backend(),
                "jax_enable_x64": bool(jax.config.jax_enable_x64),
                "jax_compilation_cache_dir": jax.config.jax_compilation_cache_dir}  # fmt: skip

    def build(self, n: int, chunk_time: float) -> dict:
        jax, jnp, np = self.jax, self.jnp, self.np
        if self.env is not None:
            self.env.close()
            self.env = None
        kwargs: dict[str, Any] = {"num_envs": n}
        if self.freq is not None:
            kwargs["freq"] = self.freq
        t0 = time.perf_counter()
        env = self.FigureEightEnv(**kwargs)
        t1 = time.perf_counter()
        jax.block_until_ready(env.reset(seed=0))
        t2 = time.perf_counter()
        sim = env.sim
        params = self.load_params(sim.dynamics, sim.drone)
        mass = float(np.ravel(params["mass"])[0])
        g = -float(np.ravel(params["gravity_vec"])[2])
        acc = float(np.ravel(params.get("acc_coef", 0.0))[0])
        coef = float(np.ravel(params.get("cmd_f_coef", 1.0))[0])
        hover = (mass * g - acc) / coef
        a = np.zeros((n, 4), np.float32)
        a[:, 3] = hover
        self.action = jnp.asarray(a)
        t3 = time.perf_counter()
        jax.block_until_ready(env.step(self.action))
        t4 = time.perf_counter()
        jax.block_until_ready(env.step(self.action))
        t5 = time.perf_counter()
        self.env = env

        def step() -> None:
            jax.block_until_ready(env.step(self.action))

        chunk, per_step = _calibrate(step, chunk_time)
        semantics = {
            "env_class": f"{type(env).__module__}.{type(env).__qualname__}",
            "gym_id": "DroneFigureEightTrajectory-v0",
            "freq": int(env.freq), "sim_freq": int(sim.freq), "n_substeps": int(env.n_substeps),
            "integrator": str(sim.integrator), "dynamics": str(sim.dynamics),
            "control": str(sim.control), "drone": str(sim.drone),
            "max_episode_time_s": float(env.max_episode_time),
            "step_pipeline": list(sim.step_pipeline.keys()),
            "action": "[roll, pitch, yaw, thrust] = [0, 0, 0, hover]", "hover_thrust_N": hover,
            "autoreset": str(env.metadata.get("autoreset_mode")),
        }  # fmt: skip
        return {"variants": {CF_VARIANT: {
            "build_s": t1 - t0, "first_reset_s": t2 - t1, "first_step_s": t4 - t3,
            "second_step_s": t5 - t4, "compile_s": (t2 - t1) + (t4 - t3),
            "chunk_steps": chunk, "calibration_step_s": per_step,
            "sim_seconds_per_step": 1.0 / env.freq, "step_semantics": semantics,
        }}}  # fmt: skip

    def run(self, variant: str, steps: int) -> dict:
        step, a, block = self.env.step, self.action, self.jax.block_until_ready
        start = time.perf_counter()
        out = None
        for _ in range(steps):
            out = step(a)
        block(out)
        return {"elapsed_s": time.perf_counter() - start}

    def probe(self, variant: str, steps: int) -> dict:
        np, step, a = self.np, self.env.step, self.action
        done = []
        for _ in range(steps):
            out = step(a)
            done.append(out[2] | out[3])
        return {"episode_ends": int(sum(int(np.count_nonzero(np.asarray(d))) for d in done))}


def worker_main(side: str, freq: int | None) -> None:
    """Serve JSON-line commands on stdin; answer on the original stdout, library noise to stderr."""
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr

    def reply(obj: dict) -> None:
        proto.write(json.dumps(obj) + "\n")
        proto.flush()

    try:
        worker = QuadWorker() if side == "quadnmpc" else CrazyflowWorker(freq)
        reply({"ok": True, **worker.hello()})
    except Exception:
        reply({"ok": False, "error": traceback.format_exc()})
        return
    for line in sys.stdin:
        msg = json.loads(line)
        try:
            cmd = msg["cmd"]
            if cmd == "quit":
                reply({"ok": True})
                return
            if cmd == "build":
                result = worker.build(msg["n"], msg["chunk_time"])
            elif cmd == "run":
                result = worker.run(msg["variant"], msg["steps"])
            elif cmd == "probe":
                result = worker.probe(msg["variant"], msg["steps"])
            else:
                raise ValueError(f"unknown command {cmd!r}")
            reply({"ok": True, **result})
        except Exception:
            reply({"ok": False, "error": traceback.format_exc()})


# -- Driver -------------------------------------------------------------------------------------


class WorkerError(RuntimeError):
    pass


class Worker:
    """A worker process and its JSON-line pipe; it runs in ``workdir`` (MuJoCo writes its
    MUJOCO_LOG.TXT into the working directory), its stderr goes to a log file there."""

    def __init__(
        self, side: str, python: str, env: dict[str, str], freq: int | None, workdir: str
    ) -> None:
        self.side = side
        self.log = open(Path(workdir) / f"{side}.log", "w+")  # open while the worker runs
        cmd = [python, str(Path(__file__).resolve()), "--worker", side]
        if freq is not None:
            cmd += ["--crazyflow-freq", str(freq)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.log, env=env, text=True, bufsize=1,
                                     cwd=workdir)  # fmt: skip
        self.hello = self._read()

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise WorkerError(f"{self.side} worker died; see {self.log.name}:\n{self.tail()}")
        msg = json.loads(line)
        if not msg.get("ok"):
            raise WorkerError(f"{self.side} worker: {msg.get('error')}")
        return msg

    def tail(self, chars: int = 3000) -> str:
        self.log.flush()
        return Path(self.log.name).read_text(errors="replace")[-chars:]

    def ask(self, **msg: Any) -> dict:
        self.proc.stdin.write(json.dumps(msg) + "\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.ask(cmd="quit")
            except (WorkerError, BrokenPipeError, OSError):
                pass
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def peer_python(venv: Path) -> Path:
    return venv / "bin" / "python"


def installed_peer_versions(venv: Path) -> dict[str, str | None] | None:
    py = peer_python(venv)
    if not py.exists():
        return None
    names = [req.split("==")[0] for req in PEER_REQUIREMENTS]
    code = ("import importlib.metadata as m, json, sys\nout = {}\nfor d in sys.argv[1:]:\n"
            "    try:\n        out[d] = m.version(d)\n    except m.PackageNotFoundError:\n"
            "        out[d] = None\nprint(json.dumps(out))")  # fmt: skip
    res = subprocess.run([str(py), "-c", code, *names], capture_output=True, text=True)
    return json.loads(res.stdout) if res.returncode == 0 else None


def setup_peers(venv: Path, force: bool) -> dict:
    """Create or refresh the peers' venv (crazyflow is no project dependency)."""
    wanted = {req.split("==")[0]: req.split("==")[1] for req in PEER_REQUIREMENTS}
    have = installed_peer_versions(venv)
    if not force and have == wanted:
        return {"created": False, "installed": have}
    if force or not peer_python(venv).exists():
        print(f"creating {venv} ({PEER_PYTHON} -m venv) ...", flush=True)
        subprocess.run([PEER_PYTHON, "-m", "venv", "--clear", str(venv)], check=True)
        subprocess.run([str(peer_python(venv)), "-m", "pip", "install", "-q", "--upgrade", "pip"],
                       check=True)  # fmt: skip
    print(f"installing {' '.join(PEER_REQUIREMENTS)} into {venv} ...", flush=True)
    subprocess.run([str(peer_python(venv)), "-m", "pip", "install", "-q", *PEER_REQUIREMENTS],
                   check=True)  # fmt: skip
    return {"created": True, "installed": installed_peer_versions(venv)}


def git_state() -> dict:
    """The repository's HEAD and how many files differ from it (the built module may not match)."""

    def git(*cmd: str) -> str:
        res = subprocess.run(["git", "-C", str(HERE.parent), *cmd], capture_output=True,
                             text=True)  # fmt: skip
        return res.stdout.strip() if res.returncode == 0 else ""

    status = git("status", "--porcelain", "--untracked-files=no")
    return {"head": git("rev-parse", "HEAD"), "modified_tracked_files": len(status.splitlines())}


def machine_info() -> dict:
    info: dict[str, Any] = {
        "platform": platform.platform(), "machine": platform.machine(),
        "cpus": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
        "python_driver": platform.python_version(),
    }  # fmt: skip
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                info["mem_total"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return info


def measure_n(n: int, workers: dict[str, Worker], args) -> tuple[list[dict], dict]:
    """Build at ``n`` on every side, then interleave chunks until each side had ``min_time`` s."""
    meta: dict[str, dict] = {}
    owner: dict[str, Worker] = {}
    errors: dict[str, str] = {}
    for side, worker in workers.items():
        try:
            built = worker.ask(cmd="build", n=n, chunk_time=args.chunk_time)
        except WorkerError as err:
            errors[side] = str(err)
            print(f"  n={n}: {side} build failed: {err}", flush=True)
            continue
        for variant, info in built["variants"].items():
            meta[variant], owner[variant] = info, worker
    variants = list(meta)
    rates: dict[str, list[float]] = {v: [] for v in variants}
    spent = dict.fromkeys(variants, 0.0)
    rounds, start = 0, time.perf_counter()
    while variants and (
        min(spent[v] for v in variants) < args.min_time
        or min(len(rates[v]) for v in variants) < args.min_chunks
    ):
        k = rounds % len(variants)
        for variant in variants[k:] + variants[:k]:
            steps = meta[variant]["chunk_steps"]
            try:
                elapsed = owner[variant].ask(cmd="run", variant=variant, steps=steps)["elapsed_s"]
            except WorkerError as err:
                errors[variant] = str(err)
                variants.remove(variant)
                print(f"  n={n}: {variant} failed: {err}", flush=True)
                continue
            spent[variant] += elapsed
            rates[variant].append(steps * n / elapsed)
        rounds += 1
    wall = time.perf_counter() - start
    rows = []
    for variant in variants:
        info = meta[variant]
        steps = info["chunk_steps"]
        ends = owner[variant].ask(cmd="probe", variant=variant, steps=steps)["episode_ends"]
        chunk_rates = rates[variant]
        row = {
            "n": n, "side": owner[variant].side, "variant": variant,
            "label": QUAD_VARIANTS.get(variant, "crazyflow FigureEightEnv (JAX, CPU)"),
            "best_env_steps_per_s": max(chunk_rates),
            "median_env_steps_per_s": statistics.median(chunk_rates),
            "chunks": len(chunk_rates), "chunk_steps": steps, "timed_s": spent[variant],
            "sim_seconds_per_step": info["sim_seconds_per_step"],
            "episode_ends_per_1000_env_steps": 1000.0 * ends / (steps * n),
            "chunk_rates": chunk_rates,
            **{k: v for k, v in info.items() if k not in ("chunk_steps", "sim_seconds_per_step")},
        }  # fmt: skip
        rows.append(row)
    for row in rows:
        sem = row.get("step_semantics") or {}
        if row["side"] == "quadnmpc" and sem.get("integrator") == "rk4":
            per_step = RK4_STAGES * sem["substeps"]
            row["rhs_per_env_step"] = per_step
            row["median_rhs_per_s_per_core"] = (
                row["median_env_steps_per_s"] * per_step / (os.cpu_count() or 1))  # fmt: skip
    kernel = next((r for r in rows if r["variant"] == "kernel"), None)
    if kernel is not None:
        for row in rows:
            if "median_rhs_per_s_per_core" in row:
                bound = kernel["median_rhs_per_s_per_core"]
                row["median_rhs_rate_over_kernel"] = row["median_rhs_per_s_per_core"] / bound
    cf = next((r for r in rows if r["variant"] == CF_VARIANT), None)
    for row in rows:
        for stat in ("best", "median"):
            rate = row[f"{stat}_env_steps_per_s"]
            row[f"{stat}_sim_s_per_s"] = rate * row["sim_seconds_per_step"]
    for row in rows:
        for stat in ("best", "median"):
            rate = row[f"{stat}_env_steps_per_s"]
            if cf is not None:
                row[f"{stat}_ratio_to_crazyflow"] = rate / cf[f"{stat}_env_steps_per_s"]
                row[f"{stat}_ratio_to_crazyflow_per_sim_s"] = (
                    row[f"{stat}_sim_s_per_s"] / cf[f"{stat}_sim_s_per_s"])  # fmt: skip
    return rows, {"n": n, "rounds": rounds, "wall_s": wall, "errors": errors}


def fmt_ratio(row: dict, key: str) -> str:
    value = row.get(key)
    return "—" if value is None else f"{value:.2f}×"


def table(rows: list[dict]) -> str:
    head = ("| n | side / variant | env-steps/s best | env-steps/s median | × crazyflow (median) "
            "| sim s per step | sim-s/s (median) | × crazyflow per sim-s | episode ends / 1k steps "
            "| chunks × steps | compile s (crazyflow) | RHS evals/s per core (median) "
            "| × kernel's |")  # fmt: skip
    lines = [head, "|" + "---:|---|" + "---:|" * 11]
    for r in rows:
        compile_s = f"{r['compile_s']:.2f}" if "compile_s" in r else ""
        rhs = f"{r['median_rhs_per_s_per_core']:.3g}" if "median_rhs_per_s_per_core" in r else ""
        lines.append(
            f"| {r['n']} | {r['label']} | {r['best_env_steps_per_s']:,.0f} "
            f"| {r['median_env_steps_per_s']:,.0f} | {fmt_ratio(r, 'median_ratio_to_crazyflow')} "
            f"| {r['sim_seconds_per_step']:g} | {r['median_sim_s_per_s']:,.0f} "
            f"| {fmt_ratio(r, 'median_ratio_to_crazyflow_per_sim_s')} "
            f"| {r['episode_ends_per_1000_env_steps']:.2f} | {r['chunks']} × {r['chunk_steps']} "
            f"| {compile_s} | {rhs} | {fmt_ratio(r, 'median_rhs_rate_over_kernel')} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--worker", choices=("quadnmpc", "crazyflow"), help=argparse.SUPPRESS)
    parser.add_argument(
        "--setup",
        action="store_true",
        help="recreate the peers' venv and reinstall crazyflow, then run",
    )
    parser.add_argument("--setup-only", action="store_true", help="set up the venv, do not run")
    parser.add_argument("--peers-venv", type=Path, default=DEFAULT_VENV)
    parser.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=None,
        help=f"numbers of envs (default {' '.join(map(str, SIZES))})",
    )
    parser.add_argument(
        "--min-time", type=float, default=None, help="timed seconds per variant and n (default 20)"
    )
    parser.add_argument("--min-chunks", type=int, default=None, help="(default 5)")
    parser.add_argument("--chunk-time", type=float, default=0.5, help="seconds per chunk (0.5)")
    parser.add_argument(
        "--crazyflow-freq",
        type=int,
        default=None,
        help="crazyflow env freq in Hz (default: the env's own, 500)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="defaults --min-time 2, --min-chunks 3, --sizes 16 1024",
    )
    parser.add_argument(
        "--no-peers",
        action="store_true",
        help="quadnmpc's side only: no peers' venv, no crazyflow worker (a smoke run)",
    )
    parser.add_argument("--json", type=Path, default=HERE / "results" / "bench_peers.json")
    args = parser.parse_args()
    if args.worker:
        worker_main(args.worker, args.crazyflow_freq)
        return
    quick = {"sizes": [16, 1024], "min_time": 2.0, "min_chunks": 3}
    full = {"sizes": list(SIZES), "min_time": 20.0, "min_chunks": 5}
    for key, value in (quick if args.quick else full).items():
        if getattr(args, key) is None:
            setattr(args, key, value)

    t_start = time.perf_counter()
    setup = (
        {"installed": "skipped (--no-peers)"}
        if args.no_peers
        else setup_peers(args.peers_venv, force=args.setup)
    )
    print(f"peers venv {args.peers_venv}: {setup['installed']}", flush=True)
    if args.setup_only:
        return
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONUNBUFFERED"] = "1"
    settings = {
        "sizes": args.sizes, "min_time_s": args.min_time, "min_chunks": args.min_chunks,
        "chunk_time_s": args.chunk_time, "crazyflow_freq": args.crazyflow_freq,
        "env_vars": {k: env.get(k) for k in ENV_VARS},
        "actions": "hover: quadnmpc zeros (n, 4) float32; crazyflow [0, 0, 0, hover thrust] "
                   "as a jax array",
        "timing": "per chunk: k steps back to back, perf_counter; crazyflow's last step output "
                  "blocked on (jax.block_until_ready); first reset + first step excluded",
        "interleaving": "one chunk per variant per round, order rotated each round",
        "peer_requirements": list(PEER_REQUIREMENTS),
    }  # fmt: skip
    workers: dict[str, Worker] = {}
    rows: list[dict] = []
    runs: list[dict] = []
    hello: dict[str, dict] = {}
    load_before = os.getloadavg()
    workdir = tempfile.mkdtemp(prefix="bench_peers_")
    print(f"workers' logs in {workdir}")
    try:
        workers["quadnmpc"] = Worker("quadnmpc", sys.executable, env, None, workdir)
        if not args.no_peers:
            workers["crazyflow"] = Worker("crazyflow", str(peer_python(args.peers_venv)), env,
                                          args.crazyflow_freq, workdir)  # fmt: skip
        hello = {side: w.hello for side, w in workers.items()}
        for side, h in hello.items():
            print(f"{side} worker: {json.dumps({k: v for k, v in h.items() if k != 'ok'})}")
        for n in args.sizes:
            print(f"n={n}: building and interleaving ...", flush=True)
            n_rows, run = measure_n(n, workers, args)
            rows += n_rows
            runs.append(run)
            for r in n_rows:
                extra = f", compile {r['compile_s']:.2f} s" if "compile_s" in r else ""
                print(
                    f"  {r['label']:<58} best {r['best_env_steps_per_s']:>12,.0f}  median "
                    f"{r['median_env_steps_per_s']:>12,.0f} env-steps/s{extra}",
                    flush=True,
                )
    finally:
        for w in workers.values():
            w.close()
    text = table(rows)
    print()
    print(text)
    semantics = {r["variant"]: r.get("step_semantics") for r in rows if r["n"] == args.sizes[0]}
    out = {
        "machine": {
            **machine_info(),
            "loadavg_before": load_before,
            "loadavg_after": os.getloadavg(),
        },
        "versions": {
            "quadnmpc": hello.get("quadnmpc", {}).get("quadnmpc"),
            "crazyflow": hello.get("crazyflow", {}).get("crazyflow"),
            "jax": hello.get("crazyflow", {}).get("jax"),
            "workers": {
                side: {k: v for k, v in h.items() if k != "ok"} for side, h in hello.items()
            },
        },  # fmt: skip
        "settings": settings,
        "git": git_state(),
        "peers_venv": {"path": str(args.peers_venv), **setup},
        "step_semantics": semantics,
        "rows": rows,
        "runs": runs,
        "table_markdown": text,
        "command": " ".join(["python", "benchmarks/bench_peers.py", *sys.argv[1:]]),
        "total_wall_s": time.perf_counter() - t_start,
        "unix_time": time.time(),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2))
    print(f"\ntotal {out['total_wall_s']:.0f} s; wrote {args.json}")


if __name__ == "__main__":
    main()
