"""Test-suite policy: with ``QUADNMPC_NO_SKIP=1`` (set by ``make test``, which installs every
extra) a skipped test or a skipped module is a failure, so a missing optional dependency
(``pytest.importorskip``, ``skipif``, ``pytest.skip``) cannot pass unnoticed. ``xfail`` is not a
skip and is left alone.

Kept free of project imports: ``tests/test_no_skip.py`` runs it on a throw-away test file.
"""

from __future__ import annotations

import os

import pytest

NO_SKIP_ENV = "QUADNMPC_NO_SKIP"


def _no_skip() -> bool:
    return os.environ.get(NO_SKIP_ENV, "").strip().lower() not in ("", "0", "false", "no")


def _reason(report) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:  # (path, line, "Skipped: why")
        return f"{longrepr[0]}:{longrepr[1]}: {longrepr[2]}"
    return str(longrepr)


def _fail(report) -> None:
    report.outcome = "failed"
    report.longrepr = (
        f"skipped under {NO_SKIP_ENV}=1 (every optional dependency must be installed): "
        f"{_reason(report)}"
    )


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if _no_skip() and report.skipped and not hasattr(report, "wasxfail"):
        _fail(report)


class SkippedModule(pytest.Item):
    """Stands in for a module whose collection was skipped; fails with the skip's reason (so the
    rest of the session still runs, as it would after a skip)."""

    def __init__(self, *, reason: str, **kwargs) -> None:
        super().__init__(**kwargs)
        self.reason = reason

    def runtest(self) -> None:
        pytest.fail(self.reason, pytrace=False)

    def reportinfo(self):
        return self.path, None, f"{self.name} (module skipped)"


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    report = outcome.get_result()
    if _no_skip() and report.skipped:
        reason = (
            f"module skipped under {NO_SKIP_ENV}=1 (every optional dependency must be "
            f"installed): {_reason(report)}"
        )
        report.outcome = "passed"
        report.longrepr = None
        report.result = [SkippedModule.from_parent(collector, name="module_skipped", reason=reason)]
