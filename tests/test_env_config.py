"""The Python side of the env arguments: ``build_config``'s translation into the Rust mapping, the
integer and seed checks shared by the wrappers, and the ``state`` reset option. Written against
the mutants ``make mutants`` found alive (docs/testing.md); each test asserts a documented rule.
"""

from __future__ import annotations

import numpy as np
import pytest

import quadnmpc
from quadnmpc.envs import QuadEnv
from quadnmpc.envs._common import state_row

STATE = [0.5, -0.25, 1.0, 0.1, -0.05, 0.2, 0.3, 0.0, -0.1, 0.01, 0.02, -0.03]


def test_state_option_is_read_as_twelve_float64_numbers_whatever_its_nesting():
    row = state_row(np.array(STATE, np.float32).reshape(3, 4))
    assert row.dtype == np.float64 and row.shape == (12,)
    np.testing.assert_array_equal(row, np.array(STATE, np.float32).astype(np.float64))
    ints = state_row([0, 0, 1] + [0] * 9)
    assert ints.dtype == np.float64
    env = QuadEnv()
    _, info = env.reset(seed=0, options={"state": [STATE[:6], STATE[6:]]})
    np.testing.assert_allclose(info["state"], STATE, rtol=0, atol=1e-12)


@pytest.mark.parametrize("bad", [[0.0] * 11, [[0.0] * 12] * 2, "abc", [None, "x"]])
def test_state_option_of_the_wrong_form_names_the_option(bad):
    env = QuadEnv()
    with pytest.raises(quadnmpc.ShapeError, match="reset option `state` must be 12 numbers"):
        env.reset(seed=0, options={"state": bad})
