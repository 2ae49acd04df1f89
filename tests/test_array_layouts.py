"""Every array input of the non-env entries is read by index, whatever its layout: C, Fortran,
strided, negative-stride, read-only and big-endian arrays of float64 and float32, against the
C-order result. (The env entries are covered in ``test_env_contract.py``.)"""

import subprocess
import sys

import numpy as np
import pytest

import quadnmpc as q


def _layouts(rows: np.ndarray) -> dict[str, np.ndarray]:
    out = {}
    for dtype in (np.float64, np.float32):
        a = rows.astype(dtype)
        wide = np.zeros((a.shape[0], 2 * a.shape[1]), dtype)
        wide[:, ::2] = a
        ro = a.copy()
        ro.flags.writeable = False
        name = np.dtype(dtype).name
        out |= {
            f"C {name}": a.copy(),
            f"Fortran {name}": np.asfortranarray(a),
            f"strided {name}": wide[:, ::2],
            f"negative-stride {name}": a[::-1].copy()[::-1],
            f"read-only {name}": ro,
            f"big-endian {name}": a.astype(a.dtype.newbyteorder(">")),
        }
    return out


RNG = np.random.default_rng(0)
STATES = RNG.normal(scale=0.2, size=(3, 12)) + np.r_[0, 0, 1, np.zeros(9)]
INPUTS = 4.9 + RNG.normal(scale=0.5, size=(3, 4))


def test_plant_step_reads_every_layout_by_index():
    plant = q.Plant()
    want = plant.step(STATES, INPUTS, 0.1)
    for (ns, xs), (nu, us) in zip(_layouts(STATES).items(), _layouts(INPUTS).items(), strict=True):
        got = plant.step(xs, us, 0.1)
        tol = 0 if "float64" in ns else 1e-5
        np.testing.assert_allclose(got, want, atol=tol, rtol=tol, err_msg=f"{ns} / {nu}")


def test_dynamics_reads_every_layout_by_index():
    want = np.array([q.dynamics(x, u) for x, u in zip(STATES, INPUTS, strict=True)])
    for name, xs in _layouts(STATES).items():
        got = np.array([q.dynamics(x, INPUTS[i]) for i, x in enumerate(xs)])
        tol = 0 if "float64" in name else 1e-5
        np.testing.assert_allclose(got, want, atol=tol, rtol=tol, err_msg=name)


def test_nmpc_solve_reads_every_reference_layout_by_index():
    t = 0.3 + 0.1 * np.arange(1, 19)[:, None]
    window = np.hstack([np.sin(t), np.sin(t) * np.cos(t), np.ones_like(t)])
    want = q.Nmpc("paper").solve(np.zeros(12), 0.3, window).u
    for name, w in _layouts(window).items():
        got = q.Nmpc("paper").solve(np.zeros(12), 0.3, w).u
        tol = 0 if "float64" in name else 1e-4
        np.testing.assert_allclose(got, want, atol=tol, rtol=tol, err_msg=name)


def test_a_plant_batch_the_machine_cannot_hold_is_a_memory_error():
    code = (
        "import resource, numpy as np\n"
        "import quadnmpc\n"
        "n = 20_000_000\n"
        "x, u = np.zeros((n, 12)), np.full((n, 4), 4.905)\n"
        "resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))\n"
        "try:\n"
        "    quadnmpc.Plant().step(x, u, 0.1)\n"
        "except MemoryError as e:\n"
        "    assert isinstance(e, quadnmpc.OutOfMemoryError), type(e)\n"
        "    print('memory error')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    if out.returncode != 0 and "MemoryError" in out.stderr and "zeros" in out.stderr:
        pytest.fail("the test's own input did not fit under the limit: " + out.stderr[-300:])
    assert out.returncode == 0, out.stderr[-2000:]
    assert "memory error" in out.stdout
