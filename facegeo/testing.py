"""pytest plugin of the test suite (loaded by ``-p facegeo.testing`` in pyproject.toml).

With ``FACEGEO_NO_SKIPS=1`` (CI sets it: CI has GL, dlib and ../shared/data) every skipped test
counts as failed, so a broken GL install or a missing data folder cannot pass silently.
"""

from __future__ import annotations

import os

import pytest


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.skipped and os.environ.get("FACEGEO_NO_SKIPS") == "1":
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"skipped, but FACEGEO_NO_SKIPS=1: {reason}"
