"""The size model of ``study run``'s ETA (``study.eta.MODEL``) fitted to this machine's history.

Reads the step history (``study.eta.history_path()``, or ``--history FILE``): the wall time
and size of the last runs of each step. Each command's coefficients ``(overhead s, s per
work unit)`` are the non-negative least-squares line through the latest run of each size of
its steps (a quick and a default ``study run`` give two sizes per step; a command of one
size, the report, gets the mean of its runs as its overhead). Prints the fitted
table beside the one in the code, and each step's measured time against both models.

    .venv/bin/python benchmarks/fit_eta_model.py [--history FILE]

The table it prints is what ``MODEL`` holds (with the commit and machine of the runs noted
there); the fit is not run by the tool itself, so that the ETA does not change under a user.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.optimize import nnls

from suspension_study.study import eta, pipeline


def step_commands() -> dict[str, str]:
    """Step name -> subcommand, over the quick and the default plan."""
    names: dict[str, str] = {"report": "report"}
    for quick in (True, False):
        for step in pipeline.plan_steps(None, None, 8 if quick else 500, quick, quick):
            names[step.name] = step.command
    return names


def points(history: dict[str, list[dict]], commands: dict[str, str]) -> dict[str, list]:
    """Command -> (step, size, wall s) of the latest run of each size of its steps."""
    out: dict[str, list] = {}
    for name, runs in history.items():
        command = commands.get(name)
        if command is None:
            continue
        latest = {}
        for r in runs:
            latest[float(r["size"])] = float(r["wall_s"])
        out.setdefault(command, []).extend((name, s, w) for s, w in latest.items())
    return out


def fit(rows: list) -> tuple[float, float]:
    """Non-negative least squares ``wall = a + b * size``; relative errors weigh each
    point alike (a default step's seconds would otherwise drown a quick one's)."""
    size = np.array([r[1] for r in rows])
    wall = np.array([r[2] for r in rows])
    weight = 1.0 / np.maximum(wall, 0.1)
    a = np.column_stack([np.ones_like(size), size]) * weight[:, None]
    (c0, c1), _ = nnls(a, wall * weight)
    return float(c0), float(c1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--history", type=Path, default=None, help="history file (default: this machine's)"
    )
    args = ap.parse_args(argv)
    path = args.history or eta.history_path()
    history = eta.read_history(path)
    if not history:
        print(f"no history in {path}")
        return 1
    by_command = points(history, step_commands())
    fitted = {}
    for command in eta.MODEL:
        rows = by_command.get(command, [])
        if not rows:
            print(f"{command}: no run recorded, kept {eta.MODEL[command]}")
            fitted[command] = eta.MODEL[command]
            continue
        if len({r[1] for r in rows}) < 2:  # one size (the report's is always 1): its mean
            fitted[command] = (float(np.mean([r[2] for r in rows])), 0.0)
        else:
            fitted[command] = fit(rows)
        for name, size, wall in sorted(rows):
            old = eta.model_seconds(command, size)
            a, b = fitted[command]
            print(
                f"  {name:28s} size {size:10.4g}  measured {wall:8.1f} s  "
                f"code's model {old:8.1f} s  fitted {a + b * size:8.1f} s"
            )
    print("MODEL = {")
    for command, (a, b) in fitted.items():
        print(f'    "{command}": ({a:.3g}, {b:.3g}),')
    print("}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
