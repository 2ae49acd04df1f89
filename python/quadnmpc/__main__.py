"""``python -m quadnmpc``: the command line (see :mod:`quadnmpc.cli`)."""

from quadnmpc.cli import run

run()
