"""Plain-text tables for the terminal."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from suspension_study.models.metrics import (
    ACTUATOR_METRIC_UNITS,
    IDLE_POWER_METRIC_UNITS,
    MECH_POWER_METRIC_UNITS,
    METRIC_UNITS,
    POWER_METRIC_UNITS,
)

#: Unit of every metric a command can print (SI; "1" for a ratio).
UNITS = {
    **METRIC_UNITS,
    **ACTUATOR_METRIC_UNITS,
    **POWER_METRIC_UNITS,
    **MECH_POWER_METRIC_UNITS,
    **IDLE_POWER_METRIC_UNITS,
}


def with_unit(name: str, unit: str | None = None) -> str:
    """A column header ``name [unit]``: ``unit`` or the metric's own (``[1]`` for a ratio).

    Raises
    ------
    KeyError
        For a metric without a known unit when no ``unit`` is given (a header without a
        unit is a bug, not a blank).
    """
    return f"{name} [{UNITS[name] if unit is None else unit}]"


def format_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """Left-aligned first column, right-aligned others, numbers in 4 significant digits."""

    def cell(v: object) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    cells = [[cell(v) for v in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) for i, h in enumerate(header)]
    lines = [
        "  ".join(
            h.ljust(w) if i == 0 else h.rjust(w)
            for i, (h, w) in enumerate(zip(header, widths, strict=True))
        )
    ]
    lines.append("  ".join("-" * w for w in widths))
    for r in cells:
        lines.append(
            "  ".join(
                c.ljust(w) if i == 0 else c.rjust(w)
                for i, (c, w) in enumerate(zip(r, widths, strict=True))
            )
        )
    return "\n".join(lines)


def metrics_table(metrics: Mapping[str, float]) -> str:
    """A metric / value / unit table."""
    rows = [(k, float(v), UNITS[k]) for k, v in metrics.items()]
    return format_table(("metric", "value", "unit"), rows)
