"""The power and sensor tables of a study as text cells (the report's and docs/RESULTS.md's).

Rows from the records of :mod:`reports.conclusions` (:func:`~reports.conclusions.power_rows`,
:func:`~reports.conclusions.sensor_effects`), formatted once for both renderings; SI units.
Full-state controllers (they read a signal no sensor gives) are starred.
"""

from __future__ import annotations

from suspension_study.models.registry import label_of
from suspension_study.reports import conclusions as cc
from suspension_study.reports.loader import Study, finite


def fmt(v: object, sig: int = 4) -> str:
    """``v`` in ``sig`` significant digits ('-' when missing or not finite)."""
    return f"{float(v):.{sig}g}" if finite(v) else "-"


def fmt_pct(p: float) -> str:
    """A signed percentage ('+7.0 %', '-12 %'), '' when not finite."""
    if not finite(p):
        return ""
    return f"{p:+.{1 if abs(p) < 10 else 0}f} %"


def name_of(controller: str) -> str:
    """Controller name for tables."""
    return label_of(controller)


#: Footnote of the starred (full-state) controllers.
FULL_STATE_NOTE = (
    "* full-state: the controller reads a signal no sensor of a car gives (body displacement "
    "or tyre deflection), which is taken exact with either sensor model."
)


def _name(controller: str, full_state: bool) -> str:
    return name_of(controller) + ("*" if full_state else "")


def _watts(v: float) -> str:
    return f"{v:.0f}" if finite(v) else "-"


def power_table_rows(study: Study) -> list[list[str]]:
    """Rows of the power table (text cells, SI units: W, J/km, %, %/kW)."""
    return [
        [
            _name(r.controller, r.full_state),
            _watts(r.mean_power),
            _watts(r.peak_power),
            _watts(r.energy_per_km),
            fmt_pct(r.comfort_gain_pct) or "-",
            fmt(r.gain_per_kW, 3),
            _watts(r.default_mean_power),
        ]
        for r in cc.power_rows(study)
    ]


#: Columns of the power table (HTML and docs/RESULTS.md).
POWER_HEADER: tuple[str, ...] = (
    "controller",
    "mean hydraulic power [W]",
    "peak hydraulic power [W]",
    "energy per km [J/km]",
    "a_w lower than passive [%]",
    "a_w gain per kW [%/kW]",
    "mean power, default sensors [W]",
)

#: Columns of the sensor table (HTML and docs/RESULTS.md).
SENSOR_HEADER: tuple[str, ...] = (
    "controller",
    "RMS body acc. [m/s²], ideal",
    "default sensors",
    "peak susp. travel [m], ideal",
    "default sensors",
    "disk margin force loop, ideal -> default",
    "disk margin outer loop, ideal -> default",
    "verdict, ideal",
    "verdict, default sensors",
)


def _dm(pair: tuple[float, float] | None) -> str:
    if pair is None:
        return "-"
    a, b = pair
    return f"{fmt(a, 3)} -> {fmt(b, 3)}"


def sensor_table_rows(study: Study) -> list[list[str]]:
    """Rows of the sensor table (text cells, SI units)."""
    rows = []
    for e in cc.sensor_effects(study):
        rows.append(
            [
                _name(e.controller, e.full_state),
                f"{fmt(e.rms_ideal, 4)}"
                + (f" ({fmt_pct(e.rms_change_ideal_pct)})" if e.controller != "passive" else ""),
                f"{fmt(e.rms_default, 4)}"
                + (f" ({fmt_pct(e.rms_change_default_pct)})" if e.controller != "passive" else ""),
                fmt(e.travel_ideal, 4),
                fmt(e.travel_default, 4),
                _dm(e.disk_margins.get("force_loop")),
                _dm(e.disk_margins.get("outer_loop")),
                e.verdict_ideal or "-",
                e.verdict_default or "-",
            ]
        )
    return rows
