"""Progress of the long jobs (``bench``, ``eval``, ``collect``, ``imitate``, ``train``, ``label``).

In a terminal a :class:`Progress` is a ``tqdm`` bar (when ``tqdm`` is installed); elsewhere (a log
file, a pipe, CI) it writes a plain line to standard error at most every ``every`` seconds and
once at the end::

    quadnmpc dagger figure8: 3/10 rounds, elapsed 2m41s, ETA 6m16s (round 2: flew 300 steps)

``QUADNMPC_PROGRESS=plain`` forces the plain lines (``bar`` forces the bar, ``off`` silences
both); ``QUADNMPC_PROGRESS_EVERY`` sets ``every`` [s].
"""

from __future__ import annotations

import importlib.util
import os
import sys
import time
from typing import Any, TextIO

#: Default seconds between two plain progress lines.
EVERY_S = 10.0


def _duration(seconds: float) -> str:
    """``42s``, ``2m05s`` or ``1h02m``."""
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


class Progress:
    """Progress over ``total`` units of work (``None``: unknown), as a bar or as plain lines.

    Arguments:
        total: units of work expected (rounds, episodes, runs).
        desc: what is running, at the start of every line.
        unit: the unit's name (plural is ``unit + "s"``).
        enabled: ``False`` for no output at all; ``None`` follows ``QUADNMPC_PROGRESS``.
        stream: where lines go (standard error).
        every: seconds between plain lines.
    """

    def __init__(
        self,
        total: int | None,
        desc: str,
        unit: str = "step",
        *,
        enabled: bool | None = None,
        stream: TextIO | None = None,
        every: float | None = None,
    ) -> None:
        self.total = total
        self.desc = desc
        self.unit = unit
        self.done = 0
        self.note = ""
        self.stream = stream if stream is not None else sys.stderr
        env_every = os.environ.get("QUADNMPC_PROGRESS_EVERY")
        self.every = every if every is not None else float(env_every or EVERY_S)
        mode = os.environ.get("QUADNMPC_PROGRESS", "auto")
        if enabled is False or mode == "off":
            self.mode = "off"
        elif mode in ("plain", "bar"):
            self.mode = mode
        else:
            tty = hasattr(self.stream, "isatty") and self.stream.isatty()
            self.mode = "bar" if tty else "plain"
        if self.mode == "bar" and importlib.util.find_spec("tqdm") is None:
            self.mode = "plain"
        self.started = time.perf_counter()
        self._last_line = self.started
        self._bar: Any = None
        if self.mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=desc, unit=unit, file=self.stream)

    def update(self, n: int = 1, note: str = "") -> None:
        """``n`` more units done; ``note`` (e.g. the last round's result) ends the next line."""
        self.done += n
        if note:
            self.note = note
        if self._bar is not None:
            self._bar.update(n)
            if note:
                self._bar.set_postfix_str(note, refresh=False)
        elif self.mode == "plain":
            now = time.perf_counter()
            if now - self._last_line >= self.every:
                self._last_line = now
                self._write()

    def line(self) -> str:
        """The plain progress line as of now."""
        elapsed = time.perf_counter() - self.started
        units = self.unit if self.total == 1 else self.unit + "s"
        count = f"{self.done}/{self.total}" if self.total is not None else f"{self.done}"
        text = f"{self.desc}: {count} {units}, elapsed {_duration(elapsed)}"
        if self.total and 0 < self.done < self.total:
            text += f", ETA {_duration(elapsed / self.done * (self.total - self.done))}"
        if self.note:
            text += f" ({self.note})"
        return text

    def _write(self) -> None:
        print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar, or write the final plain line."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.mode == "plain":
            if self.done:  # (a job that failed before its first unit says nothing here)
                self._write()
            self.mode = "off"

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
