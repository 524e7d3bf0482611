"""Report section 9: sensors and power (ideal against default sensors; hydraulic power).

Reads the records of :mod:`reports.conclusions` (:func:`power_rows`, :func:`sensor_effects`);
every number is from the comparison and linear-analysis files of the run.
"""

from __future__ import annotations

import pandas as pd

from suspension_study.reports import conclusions as cc
from suspension_study.reports.html.common import (
    Figures,
    Raw,
    ReportContext,
    esc,
    fmt,
    road_label,
    table,
)
from suspension_study.reports.loader import Study, finite
from suspension_study.reports.power_sensor_tables import (
    FULL_STATE_NOTE,
    POWER_HEADER,
    SENSOR_HEADER,
    power_table_rows,
    sensor_table_rows,
)


def power_figure_table(study: Study) -> pd.DataFrame:
    """The points of the comfort-power figure: ideal and (when run) default sensors."""
    from suspension_study.reports.power_figures import comfort_power_table

    cm = cc.power_comparison(study)
    if cm is None or "passive" not in cm.metrics:
        return pd.DataFrame()
    names = [c for c in cm.metrics if c in cc._compared(cm.metrics)]
    full = {c: cc._full_state(cm, c) for c in names}
    parts = [
        comfort_power_table({c: cm.metrics[c] for c in names}, cc.POWER_COMFORT, full_state=full)
    ]
    parts[0]["variant"] = "ideal"
    pair = cc.sensor_pair(study)
    if pair is not None and pair[0] is cm:
        other = pair[1]
        keep = {c: other.metrics[c] for c in names if c in other.metrics}
        if "passive" in keep:
            t = comfort_power_table(keep, cc.POWER_COMFORT, full_state=full)
            t["variant"] = f"{other.sensors} sensors"
            parts.append(t)
    table_ = pd.concat(parts, ignore_index=True)
    order = {c: i for i, c in enumerate(names)}
    table_["_order"] = table_["controller"].map(order)
    table_ = table_.sort_values(["_order"], kind="stable").drop(columns="_order")
    return table_[table_["mean_hydraulic_power"].map(lambda v: finite(v) and v > 0)]


def _sensors_power(study: Study, ctx: ReportContext, figs: Figures) -> str:
    return _power_part(study, figs) + _sensor_part(study)


def _power_part(study: Study, figs: Figures) -> str:
    """Hydraulic power: the table of the power comparison, its finding and its figure."""
    out: list[str] = []
    cm = cc.power_comparison(study)
    if cm is not None:
        kind = "tuned" if cm.tuned else "nominal"
        out.append("<h3>Hydraulic power</h3>")
        out.append(
            "<p>The supply power of the four-way valve is P_s |Q_L| (the pump delivers the "
            "load flow Q_L at the supply pressure P_s whichever way the piston moves), "
            "averaged and maximised over the run; energy per km is its integral divided by "
            "the distance driven.</p>"
        )
        rows = power_table_rows(study)
        if rows:
            out.append(
                table(
                    list(POWER_HEADER),
                    rows,
                    caption=f"Hydraulic power on the {road_label(cm.road)}, {kind} gains, "
                    f"{fmt(cm.duration)} s, ideal sensors (last column: the same run with "
                    "default sensors).",
                )
            )
            finding = cc.power_finding(study)
            if finding:
                out.append(f'<p class="finding">{esc(finding)}</p>')
        points = power_figure_table(study)
        if not points.empty:
            title = (
                f"{road_label(cm.road)[:1].upper() + road_label(cm.road)[1:]}, "
                f"{cm.folder.params_name or '?'} parameters, {kind} gains"
            )
            from suspension_study.reports.power_figures import comfort_power_figure

            out.append(
                figs.safe(
                    lambda: comfort_power_figure(points, title, cc.POWER_COMFORT),
                    f"Comfort gain over passive (ISO 2631 weighted RMS acceleration a_w) against "
                    f"mean hydraulic power on the {road_label(cm.road)}, {kind} gains; "
                    "filled circles: ideal sensors, open diamonds joined to them: default "
                    "sensors; dashed: full-state controllers.",
                )
            )
    return "".join(out)


def _sensor_part(study: Study) -> str:
    """Ideal against default sensors: the same runs with the sensor model, and the margins."""
    out: list[str] = []
    pair = cc.sensor_pair(study)
    out.append("<h3>Ideal against default sensors</h3>")
    if pair is None:
        out.append(
            "<p>No comparison with other sensors that repeats an ideal-sensor run (same road, "
            "gains and plant) was found.</p>"
        )
        return "".join(out)
    ideal, other = pair
    sens_lin = study.sensor_linear
    lin_note = (
        "the disk margins of both loops with the sensors' low-pass filters and delays in the "
        "loop (linearised at rest)"
        if sens_lin is not None
        else "no linear analysis with these sensors, so no margins"
    )
    out.append(
        f"<p>The same controllers, gains, plant and road ({esc(road_label(ideal.road))}, "
        f"{fmt(ideal.duration)} s) with ideal sensors and with "
        f"<code>--sensors {esc(other.sensors)}</code> (noise seed "
        f"{esc(other.folder.arguments.get('noise_seed', 0))}, the same noise for every "
        f"controller); {lin_note}. Changes in brackets are against passive in the same "
        "run.</p>"
    )
    rows = sensor_table_rows(study)
    out.append(
        table(
            list(SENSOR_HEADER),
            [
                [r[0], *(Raw(f'<span class="numcell">{esc(c)}</span>') for c in r[1:3]), *r[3:]]
                for r in rows
            ],
            caption=f"Ideal against {other.sensors} sensors, {road_label(ideal.road)}; "
            f"fragile when a disk margin is below {cc.margin_thresholds(study)['disk_margin']:g}.",
        )
    )
    if any(r[0].endswith("*") for r in rows):
        out.append(f'<p class="small">{esc(FULL_STATE_NOTE)}</p>')
    finding = cc.sensor_finding(study)
    if finding:
        out.append(f'<p class="finding">{esc(finding)}</p>')
    return "".join(out)
