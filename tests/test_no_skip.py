"""The ``QUADNMPC_NO_SKIP`` hook of ``tests/conftest.py``, run on throw-away test files.

A copy of the conftest and a few tiny tests (a module-level ``importorskip`` of a module that does
not exist, a ``pytest.skip``, a ``skipif``, an ``xfail``, a pass) run in a pytest subprocess, with
and without the flag.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

CONFTEST = Path(__file__).with_name("conftest.py")

FILES = {
    "test_missing_dep.py": (
        "import pytest\n"
        "pytest.importorskip('quadnmpc_no_such_module_xyz')\n"
        "def test_never_collected():\n"
        "    pass\n"
    ),
    "test_kinds.py": (
        "import pytest\n"
        "def test_skip_call():\n"
        "    pytest.skip('optional thing missing')\n"
        "@pytest.mark.skipif(True, reason='not installed')\n"
        "def test_skipif():\n"
        "    pass\n"
        "@pytest.mark.xfail(strict=True, reason='known')\n"
        "def test_xfail():\n"
        "    assert False\n"
        "def test_pass():\n"
        "    pass\n"
    ),
}


def run(tmp_path: Path, flag: str | None) -> tuple[int, dict[str, str]]:
    for name, text in FILES.items():
        (tmp_path / name).write_text(text)
    shutil.copy(CONFTEST, tmp_path / "conftest.py")
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    env = {k: v for k, v in os.environ.items() if k != "QUADNMPC_NO_SKIP"}
    if flag is not None:
        env["QUADNMPC_NO_SKIP"] = flag
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-rA", "-p", "no:cacheprovider", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=120,
    )
    # Short test summary lines: "PASSED test_kinds.py::test_pass", "SKIPPED [1] test_...: why",
    # "ERROR test_missing_dep.py - ...", "FAILED test_kinds.py::test_skipif - ...".
    outcomes: dict[str, str] = {}
    for line in out.stdout.splitlines():
        m = re.match(
            r"(PASSED|FAILED|ERROR|XFAIL|SKIPPED) (?:\[\d+\] )?(\S+?)(?::\d+)?(?: |$)", line
        )
        if m:
            outcomes[m.group(2).removesuffix(":")] = m.group(1)
    return out.returncode, outcomes | {"_stdout": out.stdout}


def test_without_the_flag_skips_are_skips(tmp_path):
    rc, outcomes = run(tmp_path, None)
    assert rc == 0, outcomes["_stdout"]
    assert outcomes["test_kinds.py::test_pass"] == "PASSED"
    assert outcomes["test_kinds.py::test_xfail"] == "XFAIL"
    assert list(outcomes.values()).count("SKIPPED") == 3, outcomes["_stdout"]


@pytest.mark.parametrize("flag", ["1", "yes"])
def test_with_the_flag_every_skip_fails(tmp_path, flag):
    rc, outcomes = run(tmp_path, flag)
    stdout = outcomes["_stdout"]
    assert rc == 1, stdout
    assert "SKIPPED" not in outcomes.values(), stdout
    assert outcomes["test_kinds.py::test_skip_call"] == "FAILED"
    assert outcomes["test_kinds.py::test_skipif"] == "ERROR"  # a skipif skips in setup
    # The module that skipped at import stands as one failing item; the session ran on.
    assert outcomes["test_missing_dep.py::module_skipped"] == "FAILED"
    assert outcomes["test_kinds.py::test_pass"] == "PASSED"
    assert outcomes["test_kinds.py::test_xfail"] == "XFAIL"  # an xfail is not a skip
    assert "quadnmpc_no_such_module_xyz" in stdout and "optional thing missing" in stdout
    assert "QUADNMPC_NO_SKIP=1" in stdout


def test_flag_zero_means_off(tmp_path):
    rc, outcomes = run(tmp_path, "0")
    assert rc == 0, outcomes["_stdout"]
