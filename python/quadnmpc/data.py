"""Deprecated alias of :mod:`quadnmpc.learn.data` (moved in 0.2; this alias goes in 0.3)."""

import sys
import warnings

from quadnmpc.learn import data as _moved

warnings.warn(
    "quadnmpc.data moved to quadnmpc.learn.data; the old path goes in 0.3",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _moved
