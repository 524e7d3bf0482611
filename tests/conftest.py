"""Shared pytest configuration: the ``regression`` marker.

A test marked ``regression`` pins a number the code itself produced when the test was
written (not an independent reference). It guards against unintended change only: when a
deliberate model or gain change moves the number, re-measure it and update the test and its
docstring, saying why. ``-m "not regression"`` runs only the reference checks.
"""

from __future__ import annotations

import os

import pytest


def pytest_configure(config) -> None:
    config.addinivalue_line(
        "markers",
        "regression: pins the code's own earlier output (not an independent reference)",
    )


@pytest.fixture(scope="session", autouse=True)
def _step_history(tmp_path_factory):
    """``study run``'s step-time history (study/eta.py) goes to a temporary file: the tests
    never write into the user's ``~/.cache``, and a developer's history never changes what
    a test's ETA says."""
    key = "SUSPENSION_STUDY_HISTORY"
    old = os.environ.get(key)
    os.environ[key] = str(tmp_path_factory.mktemp("history") / "step-times.json")
    yield
    if old is None:
        os.environ.pop(key, None)
    else:
        os.environ[key] = old


@pytest.fixture(scope="session")
def quick_study(tmp_path_factory) -> dict:
    """One complete quick study (``study run --quick``) with its report, shared by the
    modules that read it (tests/test_report.py, tests/test_report_sentences.py)."""
    import contextlib
    import io

    from suspension_study.study.cli import main

    root = tmp_path_factory.mktemp("study") / "study"
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(["run", "--quick", "--out", str(root)])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return {"root": root, "code": int(code), "out": out.getvalue(), "err": err.getvalue()}
