"""The distributed multi-vehicle NMPC against the centralised reference (CasADi + IPOPT, all
vehicles in one NLP with hard separation constraints) on a two-vehicle antipodal swap: both
fly it without contact, and distributing the solve costs little."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import multi_central  # noqa: E402


@pytest.mark.parametrize("randomize", [False, True])
def test_the_distributed_swap_costs_little_more_than_the_centralised(randomize):
    steps = 100
    runs = {}
    for name, act in (
        ("distributed", lambda e: e.expert_actions("paper")),
        ("centralised", multi_central.central_actor(2)),
    ):
        env = multi_central.make_env(2, 6.0, 10.0, seed=7, randomize=randomize)
        runs[name] = multi_central.fly(env, steps, act)
    d, c = runs["distributed"], runs["centralised"]
    for r in (d, c):
        assert not r["terminated"] and r["closest_m"] > 0.6
    # Both settle on the goals (the paper preset's hover sag, 0.21 m, is the same for both).
    assert abs(d["final_error_m"] - c["final_error_m"]) < 0.02
    assert c["cost"] <= d["cost"] * 1.01  # the centralised plan is the better-informed one
    assert d["cost"] <= 1.15 * c["cost"], (d["cost"], c["cost"])
    assert np.isfinite(d["cost"])
