"""Report section 4: time responses and metric tables of the comparisons."""

from __future__ import annotations

from typing import Any

from suspension_study.reports import conclusions as cc
from suspension_study.reports.figures import (
    decimate,
    mass_comparison_figure,
    response_figure,
)
from suspension_study.reports.html.common import (
    COMPARE_METRICS,
    MAX_POINTS,
    SHORT_LABELS,
    Figures,
    Raw,
    ReportContext,
    esc,
    fmt,
    fmt_pct,
    name_of,
    pct_change,
    road_label,
    table,
)
from suspension_study.reports.loader import Comparison, Study, finite


def metric_label(metric: str, unit: str = "") -> str:
    """Short column title of a metric with its unit."""
    label = SHORT_LABELS.get(metric, metric)
    unit = unit.replace("^2", "²").replace("^1.75", "^1.75")
    return f"{label} [{unit}]" if unit and unit != "1" else label


#: Shown besides :data:`COMPARE_METRICS` on a road that ends level (the step, the bump).
SETTLING_METRIC = "final_body_offset"


def _metric_header(ctx: ReportContext, metrics: tuple[str, ...] = COMPARE_METRICS) -> list[str]:
    return ["controller", *(metric_label(m, ctx.metric_units.get(m, "")) for m in metrics)]


def _metric_rows(
    cm: Comparison, ctx: ReportContext, metrics: tuple[str, ...] = COMPARE_METRICS
) -> list[list[Any]]:
    ref = cm.metrics.get("passive", {})
    rows = []
    for c, m in cm.metrics.items():
        row: list[Any] = [name_of(c)]
        for k in metrics:
            v = m.get(k)
            if v is None:
                row.append(None)
                continue
            p = (
                pct_change(v, ref.get(k))
                if c != "passive" and k != SETTLING_METRIC
                else float("nan")
            )
            text = fmt(v) + (f" ({fmt_pct(p)})" if finite(p) else "")
            row.append(Raw(f'<span class="numcell">{esc(text)}</span>'))
        rows.append(row)
    return rows


def _responses(study: Study, ctx: ReportContext, figs: Figures) -> str:
    if not study.comparisons:
        return ""
    out = []
    if ctx.metric_descriptions:
        out.append(
            "<details open><summary>Metrics</summary><ul class='small'>"
            + "".join(
                f"<li><code>{esc(m)}</code>: {esc(ctx.metric_descriptions.get(m, ''))}</li>"
                for m in COMPARE_METRICS
            )
            + "</ul></details>"
        )
    settles = {(s.road, s.tuned): s for s in cc.settling(study)}
    roads = list(dict.fromkeys(cm.road_name for cm in study.comparisons))
    for road in roads:
        pair = [study.comparison(road, False), study.comparison(road, True)]
        first = next(c for c in pair if c is not None)
        heading = road_label(first.road)
        out.append(f"<h3>{esc(heading[:1].upper() + heading[1:])}</h3>")
        mass_frames = {}
        for cm, kind in zip(pair, ("nominal", "tuned"), strict=True):
            if cm is None:
                continue
            label = road_label(cm.road)
            settle = settles.get((cm.road_name, cm.tuned))
            shown = (*COMPARE_METRICS, SETTLING_METRIC) if settle else COMPARE_METRICS
            out.append(
                table(
                    _metric_header(ctx, shown),
                    _metric_rows(cm, ctx, shown),
                    caption=f"{kind.capitalize()} gains, {label}, {fmt(cm.duration)} s: metrics "
                    "with % change against passive"
                    + (
                        "; body offset from the road at the end: mean zs - zr over the last 10 % "
                        "of the run (0 once the body is back at the road's level)."
                        if settle
                        else "."
                    ),
                    cls="metrics",
                )
            )
            if settle:
                out.append(f'<p class="finding">{esc(cc.settling_finding(settle))}</p>')
            if cm.frames:
                frames = {k: decimate(v, MAX_POINTS) for k, v in cm.frames.items()}
                title = _title(cm, label, kind)
                out.append(
                    figs.safe(
                        lambda frames=frames, t=title: response_figure(frames, t),
                        f"Responses on the {label} with {kind} gains: body displacement, "
                        "suspension deflection, body acceleration, tyre deflection "
                        "(paper Figs 10-11).",
                    )
                )
                for c, f in frames.items():
                    if "m_est" in f:
                        mass_frames[f"{name_of(c)}, {kind} gains"] = f
        if mass_frames:
            out.append(
                figs.safe(
                    lambda mass_frames=mass_frames: mass_comparison_figure(mass_frames),
                    f"AF2 estimated mass m' on the {road_label(first.road)} (paper Fig. 9).",
                )
            )
    return "".join(out)


def _title(cm: Comparison, label: str, kind: str) -> str:
    """'Step road (6 cm at 0.5 s), paper parameters, tuned gains, 5 s'."""
    params = cm.folder.params_name or "?"
    dur = f", {fmt(cm.duration)} s" if cm.duration else ""
    return f"{label[:1].upper() + label[1:]}, {params} parameters, {kind} gains{dur}"
