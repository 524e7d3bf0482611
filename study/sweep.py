"""One plant parameter or actuator limit varied, every controller compared at each value.

The controllers are designed on the swept set (they know the plant they are built for); the
run with each value is the same run as a comparison. Runs that diverge are listed with their
status, never as results.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from suspension_study.models import registry
from suspension_study.models.parameters import LIMIT_NAMES, PARAM_NAMES, ParameterError
from suspension_study.models.roads import Road
from suspension_study.study.errors import RunFailed, UserError
from suspension_study.study.runs import RunSettings, build_road, run_controller

#: Columns of the sweep table (sweep.csv, long format).
COLUMNS = {
    "param": "swept parameter name",
    "value": "its value, SI units",
    "controller": "controller name",
    "status": "'ok', 'diverged' (the run failed; no metrics) or 'refused' (bad settings)",
    "metric": "metric name (models.metrics)",
    "result": "metric value, SI units (NaN unless status is ok)",
    "pct_vs_passive": "change against passive at the same value, % (NaN for passive)",
    "detail": "why the run is not ok: the refusal or failure in one line (empty, NaN, when ok)",
}


def check_param(name: str) -> None:
    """Refuse a name that is neither a plant parameter nor an actuator limit (UserError)."""
    if name not in PARAM_NAMES and name not in LIMIT_NAMES:
        allowed = ", ".join((*PARAM_NAMES, *LIMIT_NAMES))
        raise UserError(f"param: unknown parameter {name!r} (allowed: {allowed})")


@dataclass(frozen=True)
class SweepSpec:
    """The swept parameter, its values, the controllers and the road.

    Attributes
    ----------
    param : str
        A name of :data:`models.parameters.PARAM_NAMES` or ``LIMIT_NAMES`` (``i_max``).
    values : tuple of float
        Its values, SI units.
    controllers : tuple of str
        Controller names (passive is added first when missing: the reference).
    road : str
        Road type of :data:`models.roads.ROADS`.
    duration : float
        Record length, s.
    road_settings : dict
        Road settings (SI units); missing ones take the road's defaults.

    Raises
    ------
    UserError
        Unknown parameter or controller, no value, a value given twice, no controller.
    """

    param: str
    values: tuple[float, ...]
    controllers: tuple[str, ...]
    road: str = "step"
    duration: float = 5.0
    road_settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_param(self.param)
        if not self.values:
            raise UserError("values: give at least one value")
        twice = sorted({v for v in self.values if list(self.values).count(v) > 1})
        if twice:
            raise UserError(
                f"values: {', '.join(f'{v:g}' for v in twice)} given more than once (each "
                "value is run once; remove the repeat)"
            )
        unknown = [n for n in self.controllers if n not in registry.all_names()]
        if unknown or not self.controllers:
            allowed = ", ".join(registry.all_names())
            bad = unknown[0] if unknown else "(none)"
            raise UserError(f"controllers: unknown controller {bad!r} (allowed: {allowed})")

    @property
    def names(self) -> list[str]:
        """The controllers run, passive first when it was not given."""
        names = list(self.controllers)
        return names if "passive" in names else ["passive", *names]


@dataclass(frozen=True, eq=False)
class SweepResult:
    """Every controller's metrics at every value.

    Attributes
    ----------
    spec : SweepSpec
    table : pandas.DataFrame
        Long format, columns :data:`COLUMNS`.
    road : Road
        The road driven (the same for every value).
    """

    spec: SweepSpec
    table: pd.DataFrame
    road: Road

    def to_pandas(self) -> pd.DataFrame:
        """The sweep table (columns :data:`COLUMNS`, SI units)."""
        return self.table


def _runs(names: list[str], road: Road, settings: RunSettings):
    metrics: dict[str, dict[str, float] | None] = {}
    status: dict[str, tuple[str, str | float]] = {}
    for name in names:
        try:
            metrics[name] = run_controller(name, road, settings)[1]
            status[name] = ("ok", math.nan)
        except RunFailed as exc:
            metrics[name], status[name] = None, ("diverged", _line(exc))
        except UserError as exc:
            metrics[name], status[name] = None, ("refused", _line(exc))
    return metrics, status


def _line(exc: BaseException) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def run_sweep(spec: SweepSpec, settings: RunSettings) -> SweepResult:
    """Run the controllers of ``spec`` at each value of its parameter.

    A run that diverges has status ``diverged``, one the settings refuse ``refused``; both
    have NaN results and say why in ``detail``, with a row for every metric, so every
    value appears in the table.

    Raises
    ------
    UserError
        A bad road, a value the parameter cannot take, or settings that every run refuses
        (the message is the refusal, e.g. an unstable step size).
    RunFailed
        No run gave a result (the first failure is named).
    """
    names = spec.names
    road = build_road(spec.road, spec.duration, settings.dt, dict(spec.road_settings))
    params = []
    for v in spec.values:
        try:
            params.append(settings.params.with_values(None, **{spec.param: v}))
        except ParameterError as exc:
            raise UserError(f"values: {exc}") from None
    runs = [_runs(names, road, dataclasses.replace(settings, params=p)) for p in params]
    # the metric names of every run that gave a result: a failed run has a row for each
    keys = list(dict.fromkeys(k for metrics, _ in runs for m in metrics.values() for k in m or {}))
    if not keys:
        failures = [
            (v, n, st) for v, (_, s) in zip(spec.values, runs, strict=True) for n, st in s.items()
        ]
        v, name, (status, detail) = next(
            (f for f in failures if f[2][0] == "diverged"), failures[0]
        )
        if status == "refused" and all(st[0] == "refused" for _, _, st in failures):
            raise UserError(f"{detail} (every run of the sweep was refused)")
        raise RunFailed(f"no run gave a result; {name} at {spec.param} = {v:g}: {detail}")
    rows = []
    for v, (metrics, status) in zip(spec.values, runs, strict=True):
        ref = metrics.get("passive")
        for name in names:
            m, (state, detail) = metrics[name], status[name]
            for k in keys:
                val = float("nan") if m is None else float(m.get(k, float("nan")))
                pct = float("nan")
                if m is not None and ref is not None and name != "passive" and ref.get(k):
                    pct = 100.0 * (val - ref[k]) / ref[k]
                rows.append((spec.param, v, name, state, k, val, pct, detail))
    return SweepResult(spec, pd.DataFrame(rows, columns=list(COLUMNS)), road)
