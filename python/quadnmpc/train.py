"""Deprecated alias of :mod:`quadnmpc.learn.train` (moved in 0.2; this alias goes in 0.3)."""

import sys
import warnings

from quadnmpc.learn import train as _moved

warnings.warn(
    "quadnmpc.train moved to quadnmpc.learn.train; the old path goes in 0.3",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _moved
