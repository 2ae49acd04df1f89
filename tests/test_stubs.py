import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

import quadnmpc


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy not installed")
def test_stubs_match_the_native_module():
    out = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "quadnmpc._core"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_package_ships_stub_and_marker():
    root = Path(quadnmpc.__file__).parent
    assert (root / "_core.pyi").is_file() and (root / "py.typed").is_file()
