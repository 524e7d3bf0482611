"""One plant parameter or actuator limit varied, every controller compared at each value.

The controllers are designed on the swept set (they know the plant they are built for); the
run with each value is the same run as a comparison. Runs that diverge are listed with their
status, never as results.
"""

from __future__ import annotations

import dataclasses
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
        Unknown parameter or controller, no value or no controller.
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
    status: dict[str, str] = {}
    for name in names:
        try:
            metrics[name] = run_controller(name, road, settings)[1]
            status[name] = "ok"
        except RunFailed:
            metrics[name], status[name] = None, "diverged"
        except UserError:
            metrics[name], status[name] = None, "refused"
    return metrics, status


def run_sweep(spec: SweepSpec, settings: RunSettings) -> SweepResult:
    """Run the controllers of ``spec`` at each value of its parameter.

    A run that diverges has status ``diverged``, one the settings refuse ``refused``; both
    have NaN results.

    Raises
    ------
    UserError
        A bad road or a value the parameter cannot take.
    """
    names = spec.names
    road = build_road(spec.road, spec.duration, settings.dt, dict(spec.road_settings))
    params = []
    for v in spec.values:
        try:
            params.append(settings.params.with_values(None, **{spec.param: v}))
        except ParameterError as exc:
            raise UserError(f"values: {exc}") from None
    rows = []
    for v, p in zip(spec.values, params, strict=True):
        metrics, status = _runs(names, road, dataclasses.replace(settings, params=p))
        ref = metrics.get("passive")
        for name in names:
            m = metrics[name]
            keys = (ref or {}).keys() if m is None else m.keys()
            for k in keys:
                val = float("nan") if m is None else float(m[k])
                pct = float("nan")
                r = (ref or {}).get(k)
                if m is not None and r is not None and name != "passive" and r != 0:
                    pct = 100.0 * (val - r) / r
                rows.append((spec.param, v, name, status[name], k, val, pct))
    return SweepResult(spec, pd.DataFrame(rows, columns=list(COLUMNS)), road)
