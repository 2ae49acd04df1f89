"""Deprecated alias of :mod:`quadnmpc.learn.imitate` (moved in 0.2; this alias goes in 0.3)."""

import sys
import warnings

from quadnmpc.learn import imitate as _moved

warnings.warn(
    "quadnmpc.imitate moved to quadnmpc.learn.imitate; the old path goes in 0.3",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _moved
