"""How long the rest of a ``study run`` will take: measured step costs, a size model, a
calibration.

Each step's cost is estimated before the run, in this order:

1. **cached**: a step whose inputs are unchanged is reused in about no time: 0 s;
2. **history**: the wall time of the same step (name and size) in an earlier run on this
   machine, from the history file (:func:`history_path`; scaled by the size ratio when
   the size changed);
3. **model**: ``overhead + per_unit * size`` with the step's size in work units
   (:func:`step_size`: simulated seconds times controllers, scenarios, iterations, samples)
   and the command's coefficients (:data:`MODEL`).

While the run goes on, the estimates of the steps still to run are multiplied by the ratio of
the measured to the estimated time of the steps that ran (clamped to :data:`CALIBRATION`), so
a loaded or faster machine corrects the estimate as soon as one step has run. The ETA is
the sum of what remains. Every finished step's wall time is added to the history.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: The history file: this environment variable's path ('' switches the history off), else
#: ``$XDG_CACHE_HOME/suspension-study/step-times.json`` (``~/.cache`` by default).
HISTORY_ENV = "SUSPENSION_STUDY_HISTORY"
#: Runs of one step kept in the history.
HISTORY_KEEP = 5
#: A recorded run predicts a step of at most this many times (or a fraction) its size.
HISTORY_SCALE = 4.0
#: The measured/estimated ratio applied to the remaining steps stays within these bounds.
CALIBRATION = (0.2, 5.0)

#: ``command -> (overhead s, s per work unit)``: ``benchmarks/fit_eta_model.py`` on the step
#: history of this project's 2-core development machine: a ``study run --quick`` (no JIT)
#: at 35301dc and the default ``study run`` of commit 0387c23 (JIT, 6 tunable controllers,
#: 858 s, a fresh clone), non-negative least squares per command, the report as its mean.
#: Only the first run on a machine uses them; the calibration then corrects them by what the
#: run measures, the history replaces them.
MODEL: dict[str, tuple[float, float]] = {
    "force-tracking": (0.641, 0.0),
    "optimize": (7.35, 0.00161),
    "compare": (0.98, 0.0028),
    "linear": (12.7, 0.0),
    "montecarlo": (4.37, 0.000391),
    "tradeoff": (15.9, 0.427),
    "report": (23.9, 0.0),
}


#: A run with a sensor model costs this many times an ideal one (filter and delay states,
#: noise inputs; measured on the compare and linear steps of the runs of :data:`MODEL`).
SENSOR_FACTOR = 3.0


def history_path() -> Path | None:
    """Where the step history of this machine is kept (None: switched off)."""
    env = os.environ.get(HISTORY_ENV)
    if env is not None:
        return Path(env) if env.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "suspension-study" / "step-times.json"


# ------------------------------------------------------------------------------ sizes


def _get(args: Any, name: str, default: Any) -> Any:
    v = getattr(args, name, None) if args is not None else None
    return default if v is None else v


def _count(text: Any, default: int) -> int:
    if isinstance(text, str) and text.strip():
        return len([t for t in text.split(",") if t.strip()]) if text != "all" else default
    return default


def step_size(command: str, args: Any, counts: Mapping[str, int]) -> float:
    """The work units of one step: what its cost grows with.

    Parameters
    ----------
    command : str
        The subcommand.
    args : argparse.Namespace or None
        The step's parsed arguments (every default filled in); None: defaults of 5 s runs.
    counts : dict
        ``compared``, ``comparison``, ``tunable``: controllers of each registry list,
        ``scenarios``: tuning scenarios, ``sensor_parts``: kinds of sensor error.

    Returns
    -------
    float
        Units of :data:`MODEL`: simulated seconds times controllers and repetitions.
    """
    duration = float(_get(args, "duration", 5.0) or 5.0)
    if command == "force-tracking":
        return 3 * (duration + float(_get(args, "settle", 1.0)))
    if command == "compare":
        n = _count(_get(args, "controllers", ""), counts.get("comparison", 7))
        sensed = _get(args, "sensors", "ideal") != "ideal"
        parts = counts.get("sensor_parts", 4) if sensed and _get(args, "sensor_parts", False) else 0
        return n * duration * (1 + parts) * (SENSOR_FACTOR if sensed else 1)
    if command == "optimize":
        n = _count(_get(args, "controller", "all"), counts.get("tunable", 4))
        iters = int(_get(args, "max_iter", 60)) * int(_get(args, "starts", 1))
        plants = 0 if _get(args, "nominal_margins", False) else int(_get(args, "margin_plants", 16))
        return n * iters * duration * counts.get("scenarios", 4) * (1 + plants / 8)
    if command == "linear":
        n = _count(_get(args, "controller", "all"), counts.get("compared", 5))
        sensed = _get(args, "sensors", "ideal") != "ideal"
        return n * (1 + int(_get(args, "points", 200)) / 100) * (SENSOR_FACTOR if sensed else 1)
    if command == "montecarlo":
        n = int(_get(args, "n", 500))
        return n * counts.get("compared", 5) * 3 * duration
    if command == "tradeoff":
        n = counts.get("tunable", 4)
        points = int(_get(args, "points", 8))
        iters = int(_get(args, "max_iter", 60))
        weights = _count(_get(args, "afc_weights", "0,0.25,0.5,0.75,1"), 5)
        plants = int(_get(args, "margin_plants", 16))
        solves = n * (1 + 2 * points) + weights
        # a solve compiles its problem (a fixed cost), then iterates; warm-started points
        # stop well before the iteration limit (a third of it assumed)
        return solves * (1 + iters / 3 * duration * 3 * (1 + plants / 8) / 50)
    return 1.0


def model_seconds(command: str, size: float) -> float:
    """The size model's estimate of one step, s."""
    a, b = MODEL.get(command, (10.0, 0.0))
    return a + b * size


# ------------------------------------------------------------------------------ history


def _signature(size: float) -> str:
    return f"{size:.6g}"


def read_history(path: Path | None) -> dict[str, list[dict[str, Any]]]:
    """Step name -> its recorded runs (``size``, ``wall_s``, ``at``); {} when none."""
    if path is None:
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    if not isinstance(data, dict):
        return {}
    return {
        str(k): [r for r in v if isinstance(r, dict) and _valid(r)]
        for k, v in data.items()
        if isinstance(v, list)
    }


def _valid(r: Mapping[str, Any]) -> bool:
    try:
        return float(r["size"]) > 0 and float(r["wall_s"]) >= 0
    except (KeyError, TypeError, ValueError):
        return False


def history_seconds(
    runs: Sequence[Mapping[str, Any]], size: float, overhead: float = 0.0
) -> float | None:
    """The estimate from the recorded runs of a step: the latest run of the same size, else
    the latest run of a size within a factor :data:`HISTORY_SCALE` of it, with its part
    above ``overhead`` (the step's fixed cost: imports, compilation; at most the run's time)
    scaled by the size ratio; None without such a run.

    Scaling the whole time made a quick run's steps (a tenth of the work of a default run,
    the same compilation) look 5 times too cheap after a default run. Further apart, a
    recorded run says little of this one: after only a ``--quick`` run (2 Ipopt iterations,
    2 points per front) a default run's tuning and fronts, 450 and 100 times the work, came
    out 4 and 30 times too short; the size model serves there.
    """
    if not runs:
        return None
    same = [r for r in runs if _signature(float(r["size"])) == _signature(size)]
    if same:
        return float(same[-1]["wall_s"])
    near = [r for r in runs if 1 / HISTORY_SCALE <= size / float(r["size"]) <= HISTORY_SCALE]
    if not near:
        return None
    last = near[-1]
    wall = float(last["wall_s"])
    fixed = min(max(overhead, 0.0), wall)
    return fixed + (wall - fixed) * size / float(last["size"])


def record_history(path: Path | None, name: str, size: float, wall_s: float) -> None:
    """Add one finished step to the history (best effort: a history that cannot be written
    only makes the next ETA a model's)."""
    if path is None or not (math.isfinite(wall_s) and wall_s >= 0):
        return
    data = read_history(path)
    runs = data.setdefault(name, [])
    runs.append({"size": float(size), "wall_s": round(float(wall_s), 3), "at": int(time.time())})
    data[name] = runs[-HISTORY_KEEP:]
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(data, indent=1), encoding="utf-8")
        os.replace(tmp, path)


# ------------------------------------------------------------------------------ the estimate


@dataclass
class StepEstimate:
    """What one step is expected to cost before the run.

    Attributes
    ----------
    name : str
    size : float
        Work units (:func:`step_size`).
    seconds : float
        The estimate, s.
    source : str
        ``cached``, ``history`` or ``model``.
    """

    name: str
    size: float
    seconds: float
    source: str


def estimate(
    name: str,
    command: str,
    size: float,
    cached: bool,
    history: Mapping[str, Sequence[Mapping[str, Any]]],
) -> StepEstimate:
    """The estimate of one step (module docstring: cached, history, model)."""
    if cached:
        return StepEstimate(name, size, 0.0, "cached")
    h = history_seconds(history.get(name, []), size, MODEL.get(command, (0.0, 0.0))[0])
    if h is not None:
        return StepEstimate(name, size, h, "history")
    return StepEstimate(name, size, model_seconds(command, size), "model")


def calibration(done: Sequence[tuple[StepEstimate, float]]) -> float:
    """Measured over estimated time of the steps that ran (cached ones left out), clamped
    to :data:`CALIBRATION`; 1 before any step ran."""
    est = sum(e.seconds for e, _ in done if e.source != "cached")
    wall = sum(w for e, w in done if e.source != "cached")
    if est <= 0 or wall <= 0:
        return 1.0
    lo, hi = CALIBRATION
    return min(hi, max(lo, wall / est))


def remaining_seconds(
    remaining: Sequence[StepEstimate], done: Sequence[tuple[StepEstimate, float]]
) -> float:
    """The ETA: the remaining steps' estimates times the calibration."""
    f = calibration(done)
    return sum(e.seconds for e in remaining) * f


def describe_sources(remaining: Sequence[StepEstimate]) -> str:
    """``3 from this machine's history, 2 from the size model, 6 cached``."""
    words = {"history": "from this machine's history", "model": "from the size model"}
    counts: dict[str, int] = {}
    for e in remaining:
        counts[e.source] = counts.get(e.source, 0) + 1
    parts = [f"{counts[k]} {words[k]}" for k in ("history", "model") if k in counts]
    if "cached" in counts:
        parts.append(f"{counts['cached']} cached")
    return ", ".join(parts) or "nothing left to run"
