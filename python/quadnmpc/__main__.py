"""``python -m quadnmpc``: the command line (see :mod:`quadnmpc.cli`)."""

import sys

from quadnmpc.cli import main

sys.exit(main())
