"""The non-editable install: a wheel holds every sub-package under the one import name.

Builds the wheel with ``pip wheel`` (build isolation: setuptools from the configured index),
installs it without dependencies into a fresh virtual environment whose only other path is
this interpreter's site-packages (for casadi, numpy, ...; a path added by a ``.pth`` line does
not run the editable install's own ``.pth``), and runs it from a folder outside the
repository, so nothing can come from the source tree.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

import suspension_study

REPO = Path(__file__).resolve().parents[1]
TOP = ("models", "optimizers", "study", "reports")
DATA = ("*.c", "*.h", "*.css", "*.toml")


def _modules() -> list[str]:
    """Every module of the source tree, as its installed import name."""
    out = []
    for top in TOP:
        for f in sorted((REPO / top).rglob("*.py")):
            parts = f.relative_to(REPO).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out.append(".".join(("suspension_study", *parts)))
    return out


def test_every_folder_of_python_files_is_a_package() -> None:
    """setup.py finds sub-packages by their ``__init__.py``: a folder of modules without one
    would be left out of a non-editable install (the slow test below builds the wheel)."""
    for top in TOP:
        for folder in {f.parent for f in (REPO / top).rglob("*.py")}:
            assert (folder / "__init__.py").is_file(), (
                f"{folder.relative_to(REPO)} has no __init__.py"
            )


@pytest.mark.slow
def test_wheel_installs_every_subpackage_and_the_command(tmp_path: Path) -> None:
    src = tmp_path / "src"  # a copy: setuptools writes build/ and *.egg-info into the tree
    shutil.copytree(
        REPO, src, ignore=shutil.ignore_patterns(".*", "build", "*.egg-info", "__pycache__", "out")
    )
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(src)],
        check=True,
        capture_output=True,
    )
    (wheel,) = wheels.glob("suspension_study-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(py),
            "install",
            "-q",
            "--no-deps",
            "--no-index",
            str(wheel),
        ],
        check=True,
        capture_output=True,
    )
    site = Path(
        subprocess.run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
    )
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    work = tmp_path / "elsewhere"
    work.mkdir()

    def run(*argv: str) -> str:
        res = subprocess.run(argv, cwd=work, capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        return res.stdout + res.stderr

    version = suspension_study.__version__
    assert version in run(str(venv / "bin" / "study"), "--version")
    assert version in run(str(py), "-m", "suspension_study", "--version")
    script = (
        "import importlib, sys, suspension_study\n"
        f"mods = {_modules()!r}\n"
        "for m in mods: importlib.import_module(m)\n"
        "print(suspension_study.__file__)\n"
        "for generic in ('models', 'study', 'optimizers', 'reports'):\n"
        "    try:\n"
        "        importlib.import_module(generic)\n"
        "    except ModuleNotFoundError:\n"
        "        continue\n"
        "    sys.exit(f'generic top-level name {generic!r} is importable')\n"
    )
    location = run(str(py), "-c", script).strip().splitlines()[-1]
    assert Path(location).is_relative_to(venv), location
    for top in TOP:
        for pattern in DATA:
            for f in (REPO / top).rglob(pattern):
                assert (site / "suspension_study" / f.relative_to(REPO)).is_file(), f
