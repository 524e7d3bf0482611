"""Habits on the public API: type-checked with mypy, numpy docstrings checked.

The API modules are the ``suspension_study`` package files and the registries
(:data:`API_FILES`). mypy runs on the repository itself, through the symbolic links
``suspension_study/models -> ../models`` and so on that lay the folders out the way the
package installs (docs/ARCHITECTURE.md, "One import name"). Imported modules are analysed
for their types but not reported (``follow_imports = silent``); third-party packages without
stubs (casadi, control, SALib) are ``Any``.
"""

from __future__ import annotations

import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import suspension_study as ss
from suspension_study import api

REPO = Path(__file__).resolve().parents[1]

#: The public API: the package front, the extension-point tables and the modules of the
#: plain-data specs and results the API functions take and return.
API_FILES = (
    "suspension_study/__init__.py",
    "suspension_study/api.py",
    "models/registry.py",
    "models/roads.py",
    "models/metrics.py",
    "optimizers/costs.py",
    "optimizers/result.py",
    "study/scenarios.py",
    "study/plugins.py",
    "study/linear_analysis.py",
    "study/export/run.py",
    "study/optimize_run.py",
    "study/sweep.py",
    "study/force_tracking.py",
    "study/identification.py",
    "study/tradeoff.py",
    "optimizers/constraints.py",
)


def _as_installed(path: str) -> str:
    return path if path.startswith("suspension_study/") else f"suspension_study/{path}"


def test_mypy_on_the_public_api():
    files = [_as_installed(f) for f in API_FILES]
    res = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(REPO / "pyproject.toml"),
         "--python-executable", sys.executable, "--no-incremental", *files],
        cwd=REPO, capture_output=True, text=True, env={**os.environ, "MYPYPATH": ""},
    )  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Success" in res.stdout


def test_mypy_catches_a_misuse(tmp_path):
    """The check is live: a wrong argument type to ss.simulate is an error."""
    (tmp_path / "probe.py").write_text("import suspension_study as ss\nss.simulate(1)\n")
    res = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(REPO / "pyproject.toml"),
         "--python-executable", sys.executable, "--no-incremental", str(tmp_path / "probe.py")],
        cwd=REPO, capture_output=True, text=True,
    )  # fmt: skip
    assert res.returncode == 1 and 'Argument 1 to "simulate"' in res.stdout, res.stdout


def test_numpy_docstrings_on_the_public_api():
    """pydocstyle rules (ruff D, numpy convention) on the API files.

    Left out: D401 (imperative first line; the house style starts with what a function gives,
    "The closed loop of ...") and D105/D107 (dunder methods, documented by their class).
    """
    res = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--select", "D", "--ignore", "D401,D105,D107",
         "--config", 'lint.pydocstyle.convention="numpy"', *API_FILES],
        cwd=REPO, capture_output=True, text=True,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr


def test_api_functions_document_parameters_and_returns():
    for name in api.__all__:
        obj = getattr(ss, name)
        if not inspect.isfunction(obj):
            continue
        doc = inspect.getdoc(obj) or ""
        sections = set(re.findall(r"^(\w[\w ]*)\n-{3,}$", doc, flags=re.M))
        if inspect.signature(obj).parameters:
            assert "Parameters" in sections, name
        assert "Returns" in sections, name


def test_pre_commit_hooks_run_the_projects_checks():
    """The pre-commit hooks are the checks of CI: ruff check and format, and this file on
    every API file (the hook's pattern must match each of :data:`API_FILES`, so a new API
    module cannot be left out of the commit-time check). pyyaml comes with dask."""
    import yaml

    config = yaml.safe_load((REPO / ".pre-commit-config.yaml").read_text())
    hooks = {h["id"]: h for repo in config["repos"] for h in repo["hooks"]}
    assert hooks["ruff-check"]["entry"].startswith("ruff check")
    assert hooks["ruff-format"]["entry"].startswith("ruff format")
    api = hooks["api-quality"]
    assert api["entry"].split()[-1] == "tests/test_api_quality.py"
    for f in API_FILES:
        assert re.search(api["files"], f), f"the api-quality hook misses {f}"
    assert not re.search(api["files"], "study/cli/cmd_simulate.py")


def test_ci_runs_exactly_the_readmes_test_command_with_both_tiers():
    """.ci/run's last line is the README's test command, and it selects the slow tier too
    (``pyproject.toml``'s addopts deselect it; a later ``-m`` replaces that selection)."""
    ci = (REPO / ".ci" / "run").read_text().strip().splitlines()[-1]
    readme = (REPO / "README.md").read_text()
    assert ci.startswith("python3 -m venv .venv") and f"\n{ci}\n" in readme
    assert ci.endswith('-m pytest -m "slow or not slow"')
