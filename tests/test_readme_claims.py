"""One test per README claim, checking exactly what the README says (quoted in each docstring).

"No Rust panic reaches Python" is checked over every class of ``quadnmpc._core`` by
``tests/test_no_panics.py``; the claims below are the others that no other test states exactly.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import quadnmpc as q

SCENARIOS = {
    "spiral": ("spiral", None),
    "figure8": ("figure8", None),
    "figure8-disturbed": ("figure8", q.Disturbance.seed_step),
}
MM = 1e-3


@pytest.fixture(scope="module")
def full_and_rti():
    """Full SQP and RTI of both presets on the seed's three scenarios: 12 closed loops of 30 s
    at T = 0.1 s from X(0) = 0 (about 2 s in all)."""
    runs = {}
    for preset in ("paper", "tuned"):
        for name, (task, dist) in SCENARIOS.items():
            for mode in ("full", "rti"):
                nmpc = q.Nmpc(preset, mode=mode)
                runs[preset, name, mode] = q.simulate(
                    nmpc, task, disturbance=dist() if dist else None, duration=30.0
                )
    return runs


@pytest.mark.parametrize("preset", ["paper", "tuned"])
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_rti_within_5mm_of_full_sqp(full_and_rti, preset, scenario):
    """README, Speed: "RTI's closed-loop error within 5 mm of full SQP — met in rms error
    (≤ 4.9 mm) and in max error after settling (≤ 4.0 mm) on every scenario, the tuned RTI's
    peak after the 5 N step 8.9 mm lower (0.366 m against 0.375 m)"."""
    full = full_and_rti[preset, scenario, "full"]
    rti = full_and_rti[preset, scenario, "rti"]
    assert full.metrics()["steps"] == rti.metrics()["steps"] == 300
    assert q.Nmpc(preset, mode="rti").settings["mode"] == "rti"
    m_full, m_rti = full.metrics(), rti.metrics()
    assert abs(m_rti["rms_error_m"] - m_full["rms_error_m"]) <= 4.9 * MM
    assert abs(m_rti["max_error_after_settling_m"] - m_full["max_error_after_settling_m"]) <= (
        4.0 * MM
    )
    if scenario == "figure8-disturbed" and preset == "tuned":
        # (The paper preset's peaks, 2.445 and 2.432 m, are 13.3 mm apart: not claimed.)
        peak_full = m_full["peak_error_after_disturbance_m"]
        peak_rti = m_rti["peak_error_after_disturbance_m"]
        assert 0.0 < peak_full - peak_rti <= 9.0 * MM
        assert round(peak_rti, 3) == 0.366 and round(peak_full, 3) == 0.375


@pytest.mark.parametrize("preset", ["paper", "tuned"])
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_rti_error_curve_sample_by_sample(full_and_rti, preset, scenario):
    """docs/nmpc.md, RTI: "sample by sample the two error curves stay within 6.4 mm (13.3 mm on
    the paper preset after the step, where both errors exceed 2 m, and 10.0 mm on the tuned one,
    where the RTI's peak is the lower)". The bounds checked after the step are 13.5 and 10.5 mm
    (the text rounds)."""
    full = full_and_rti[preset, scenario, "full"]
    rti = full_and_rti[preset, scenario, "rti"]
    gap = np.abs(rti.position_errors - full.position_errors)
    after_step = full.t >= 15.0
    if scenario == "figure8-disturbed":
        assert gap[~after_step].max() <= 6.4 * MM
        assert gap[after_step].max() <= (13.5 if preset == "paper" else 10.5) * MM
    else:
        assert gap.max() <= 6.4 * MM


def test_gym_make_works_without_the_import():
    """README, RL: "``gym.make("quadnmpc:quadnmpc/Spiral-v0")`` works without the import too" —
    in a fresh interpreter that never imports quadnmpc itself."""
    code = (
        "import sys\n"
        "import gymnasium as gym\n"
        "assert 'quadnmpc' not in sys.modules\n"
        "env = gym.make('quadnmpc:quadnmpc/Spiral-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "obs, *_ = env.step(env.action_space.sample())\n"
        "assert env.spec.id == 'quadnmpc/Spiral-v0', env.spec.id\n"
        "assert env.unwrapped.task == 'spiral', env.unwrapped.task\n"
        "print('ok', obs.shape)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONSTARTUP"}
    out = subprocess.run(
        [sys.executable, "-I", "-c", code], capture_output=True, text=True, timeout=120, env=env
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok (27,)"), out.stdout


def test_nmpc_never_returns_a_bad_input_and_says_so():
    """README, Python: "the NMPC never returns a non-finite or out-of-bounds input (a failed
    solve falls back to the shifted previous plan, then hover thrust, and says so in ``status``
    and ``fallback``)"."""
    hover = q.QuadParams().hover_input
    for preset in ("paper", "tuned"):
        nmpc = q.Nmpc(preset)
        # No previous plan: hover thrust.
        cold = nmpc.solve(np.full(12, np.nan), 0.0, "figure8")
        assert cold.fallback and cold.status == "non_finite_data"
        np.testing.assert_array_equal(cold.u, np.full(4, hover))
        # With a previous plan: its shifted second input.
        nmpc.reset()
        good = nmpc.solve(np.zeros(12), 0.0, "figure8")
        assert not good.fallback and good.status in ("converged", "rti_step", "max_iterations")
        bad = nmpc.solve(np.array([np.inf] + [0.0] * 11), 0.1, "figure8")
        assert bad.fallback and bad.status == "non_finite_data"
        np.testing.assert_allclose(bad.u, good.u_pred[1], rtol=0, atol=1e-12)
        for sol in (cold, good, bad):
            assert np.all(np.isfinite(sol.u)) and np.all((sol.u >= 0) & (sol.u <= 100))


# -- "our converged SQP matches CasADi + IPOPT on it to ≈ 1e-8 relative in the first input" ----

#: "≈ 1e-8": the largest relative first-input difference allowed over the cases (measured with
#: the settings below: largest 1.6e-8, median 7.7e-10 over the seven cases).
CASADI_U_REL = 3e-8


def test_converged_sqp_matches_ipopt_to_1e8_in_the_first_input():
    """README, Results: "our converged SQP matches CasADi + IPOPT on it to ≈ 1e-8 relative in the
    first input: ``tests/test_nmpc_casadi.py``" — that test asserts 1e-3; this one asserts the
    stated figure, on the same seven OCPs with the same solver settings."""
    casadi_ocp = pytest.importorskip("oracles.casadi_ocp")
    from test_nmpc_casadi import cases, converged_paper_nmpc, reference_window

    ipopt = casadi_ocp.CasadiOcp(tol=1e-12)
    rel = []
    for task, t0, x0 in cases():
        window = reference_window(task, t0)
        ref_sol = ipopt.solve(x0, window)
        assert ref_sol.success, ref_sol.status
        sol = converged_paper_nmpc().solve(x0, t0, window)
        assert sol.status == "converged" and not sol.fallback
        rel.append(np.linalg.norm(sol.u - ref_sol.u) / np.linalg.norm(ref_sol.u))
    assert max(rel) <= CASADI_U_REL, rel
    assert float(np.median(rel)) <= 1e-8, rel
