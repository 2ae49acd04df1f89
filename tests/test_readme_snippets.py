"""Every command and Python snippet of the README runs as written, on this machine (2 CPUs),
in a fresh folder: the Python blocks unchanged, the shell commands with the small sizes the
README gives for a first try (and a small ``states.parquet`` where the README reads one)."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BIN = Path(sys.executable).parent

#: The README's "for a first try, each takes small sizes" (and one RLlib iteration).
SMALL: dict[str, dict[str, str]] = {
    "train": {"--timesteps": "2048"},
    "collect": {"--episodes": "8"},
    "imitate": {"--iterations": "1", "--episodes": "8", "--validation": "0"},
    "eval": {"--starts": "2"},
    "quadnmpc.distributed.rllib": {"--iterations": "1"},
}


def blocks(lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def commands() -> list[list[str]]:
    """The ``.venv/bin/...`` lines of the README's sh blocks, as argument lists (comments and
    ``[optional]`` parts dropped, the small sizes applied)."""
    out = []
    for block in blocks("sh"):
        for line in block.splitlines():
            line = re.sub(r"\s+#.*$", "", line)
            line = re.sub(r"\s*\[[^\]]*\]", "", line).strip()
            if not line.startswith(".venv/bin/"):
                continue
            argv = shlex.split(line)
            argv[0] = str(BIN / Path(argv[0]).name)
            key = argv[1] if Path(argv[0]).name == "quadnmpc" else argv[2]
            for flag, value in SMALL.get(key, {}).items():
                if flag in argv:
                    argv[argv.index(flag) + 1] = value
                else:
                    argv += [flag, value]
            out.append(argv)
    return out


def _env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["MINARI_DATASETS_PATH"] = str(tmp_path / "minari")
    env["QUADNMPC_PROGRESS"] = "off"
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


def _states(folder: Path) -> None:
    """The ``states.parquet`` the README labels: 64 states near the figure-8's start."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(0)
    states = rng.normal(0.0, 0.2, (64, 12))
    pq.write_table(pa.table({"state": list(states), "time": rng.uniform(0, 30, 64)}),
                   folder / "states.parquet")  # fmt: skip


def test_the_readme_has_the_snippets_this_test_runs():
    names = [Path(c[0]).name + " " + c[1] for c in commands()]
    assert len(blocks("python")) >= 3, blocks("python")
    for expected in ("quadnmpc train", "quadnmpc collect", "quadnmpc imitate", "quadnmpc eval",
                     "quadnmpc label", "python -m"):  # fmt: skip
        assert any(n.startswith(expected) for n in names), names


@pytest.mark.parametrize("index", range(len(blocks("python"))))
def test_each_python_snippet_runs_as_written(index, tmp_path):
    pytest.importorskip("ray")
    pytest.importorskip("pyarrow")
    code = blocks("python")[index]
    if "states.parquet" in code:
        _states(tmp_path)
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=_env(tmp_path),
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, f"snippet {index}:\n{code}\n{proc.stdout}\n{proc.stderr}"


def test_every_readme_command_runs_with_small_sizes(tmp_path):
    """In the README's order (``eval`` reads the run ``imitate`` wrote)."""
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("minari")
    pytest.importorskip("ray")
    _states(tmp_path)
    for argv in commands():
        proc = subprocess.run(argv, cwd=tmp_path, env=_env(tmp_path), capture_output=True,
                              text=True, timeout=900)  # fmt: skip
        shown = " ".join(Path(a).name if i == 0 else a for i, a in enumerate(argv))
        assert proc.returncode == 0, f"{shown}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert (tmp_path / "runs" / "dagger-figure8" / "run.json").exists()
    assert (tmp_path / "labels.parquet").is_dir()
