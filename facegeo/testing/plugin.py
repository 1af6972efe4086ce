"""pytest plugin of the test suite (loaded by ``-p facegeo.testing.plugin`` in pyproject.toml).

With ``FACEGEO_NO_SKIPS=1`` (CI sets it: CI has GL, dlib and ../shared/data) every skipped test
counts as failed, so a broken GL install or a missing data folder cannot pass silently.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def pytest_addoption(parser):
    parser.addoption("--report-dir", default=None,
                     help="folder for the tables the ground-truth tests write (default: a temporary folder)")


@pytest.fixture(scope="session")
def report_dir(request, tmp_path_factory) -> Path:
    """Where ground-truth tests write their report tables: ``--report-dir`` or a session temp folder."""
    opt = request.config.getoption("--report-dir")
    path = Path(opt) if opt else tmp_path_factory.mktemp("reports")
    path.mkdir(parents=True, exist_ok=True)
    return path


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.skipped and os.environ.get("FACEGEO_NO_SKIPS") == "1":
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"skipped, but FACEGEO_NO_SKIPS=1: {reason}"
