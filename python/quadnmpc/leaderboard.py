"""Deprecated alias of :mod:`quadnmpc.learn.leaderboard` (moved in 0.2; this alias goes in 0.3)."""

import sys
import warnings

from quadnmpc.learn import leaderboard as _moved

warnings.warn(
    "quadnmpc.leaderboard moved to quadnmpc.learn.leaderboard; the old path goes in 0.3",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _moved
