"""Imported first by a benchmark that uses the test oracles: puts the repository root on
``sys.path``, so ``oracles`` (not part of the installed package) imports from a checkout."""

import sys
from pathlib import Path

ROOT = str(Path(__file__).resolve().parents[1])
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
