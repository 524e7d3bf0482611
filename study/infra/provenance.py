"""Where and when a result was made: the source tree's commit, the machine and its load."""

from __future__ import annotations

from pathlib import Path


def git_commit(where: Path | None = None) -> str:
    """``git rev-parse HEAD`` of the source tree (with '+dirty' for local changes), or 'unknown'."""
    import subprocess

    cwd = where or Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine_description() -> str:
    """Platform, processor and CPU count of this machine."""
    import os
    import platform

    cpu = platform.processor() or platform.machine()
    return (
        f"{platform.platform()}, {cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
    )


def load_average() -> str:
    """The 1/5/15-minute load averages ('unavailable' where the OS has none)."""
    import os

    try:
        return ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except (OSError, AttributeError):
        return "unavailable"
