"""Report section 8: Monte Carlo robustness (statistics, pairs, exceedances, sensitivity)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd

from suspension_study.reports.html.common import (
    MC_METRICS,
    Figures,
    Raw,
    ReportContext,
    esc,
    fmt,
    name_of,
    note,
    table,
)
from suspension_study.reports.html.responses import metric_label
from suspension_study.reports.html.summary import _mc_html, condition_text
from suspension_study.reports.labels import label
from suspension_study.reports.loader import Study, finite
from suspension_study.reports.mc_figures import (
    box_figure,
    ecdf_figure,
    mc_convergence_figure,
    mc_scatter_figure,
    parameter_sensitivity_figure,
    tornado_figure,
)


def _mc_unit(ctx: ReportContext, summary: Mapping[str, Any], metric: str) -> str:
    for per in summary.get("groups", {}).values():
        for g in per.values():
            u = g.get("metrics", {}).get(metric, {}).get("unit")
            if u:
                return str(u)
    return ctx.metric_units.get(metric, "")


def _montecarlo(study: Study, ctx: ReportContext, figs: Figures) -> str:
    mc = study.montecarlo
    if mc is None:
        return ""
    summ = mc.summary
    out = [_description(mc, summ)]
    scatter = (mc.folder.manifest.get("identity") or {}).get("scatter") or {}
    params = scatter.get("params") if isinstance(scatter, dict) else None
    if isinstance(params, dict) and params:
        out.append(_scatter_table(params))
    mc_text = _mc_html(study)
    if mc_text:
        out.append(f'<div class="verdict">{mc_text}</div>')
    groups = summ.get("groups", {})
    if groups:
        out.append(_mc_stats_tables(groups, ctx, summ))
        out.append(_mc_exceedance_table(groups))
    pairs = summ.get("pairwise") or []
    if pairs:
        out.append(_paired_table(pairs))
    samples = mc.samples
    if samples is not None and {"controller", "scenario"} <= set(samples.columns):
        out.append(_distribution_figures(samples, ctx, summ, figs))
    elif samples is None:
        out.append(note("samples.parquet is missing: no distributions can be drawn."))
    sens = mc.sensitivity
    if sens is not None and not sens.empty and {"metric", "parameter"} <= set(sens.columns):
        out.append(_sensitivity_figures(sens, figs))
    out.append(_sensitivity_views(study, figs))
    conv = mc.convergence
    if conv is not None and not conv.empty and {"n", "mean", "metric"} <= set(conv.columns):
        out.append(
            figs.safe(
                lambda: mc_convergence_figure(conv),
                "Convergence of the Monte Carlo estimates against the number of samples.",
            )
        )
    return "".join(out)


def _description(mc, summ: Mapping[str, Any]) -> str:
    """The run in words: samples, sampler, seed, run length, gains, scatter and limits."""
    run = summ.get("run", {})
    lim = summ.get("limits", {}) or mc.folder.manifest.get("limits", {})
    desc = (
        f"<p>{fmt(summ.get('n_points'))} sampled plants ({esc(run.get('sampler', '?'))} "
        f"sampling, seed {esc(run.get('seed', '?'))}, {fmt(run.get('duration_s'))} s per run, "
        f"{esc(run.get('params', ''))} parameters as the nominal set"
        f"{', tuned gains' if mc.folder.arguments.get('gains') else ', nominal gains'}). "
        f"Scatter: {esc(mc.folder.manifest.get('scatter_source', 'default'))}."
    )
    if lim:
        desc += (
            f" Limits: suspension travel {fmt(lim.get('travel'))} m, tyre load ratio "
            f"{fmt(lim.get('tyre_load_ratio'))} (lift-off), actuator force "
            f"{fmt(lim.get('force'))} N."
        )
    return desc + "</p>"


def _scatter_table(params: Mapping[str, Any]) -> str:
    """The scattered quantities: distribution, bounds, nominal value, unit."""
    rows = [
        [
            k,
            v.get("dist"),
            v.get("lower"),
            v.get("upper"),
            v.get("nominal"),
            v.get("unit", ""),
        ]
        for k, v in params.items()
        if isinstance(v, dict)
    ]
    return table(
        ["quantity", "distribution", "lower", "upper", "nominal", "unit"],
        rows,
        caption="Scattered quantities.",
        cls="small",
    )


def _distribution_figures(
    samples: pd.DataFrame, ctx: ReportContext, summ: Mapping[str, Any], figs: Figures
) -> str:
    """Boxes and empirical CDFs of each Monte Carlo metric per controller and scenario."""
    out = []
    for m in MC_METRICS:
        if m not in samples:
            continue
        unit = _mc_unit(ctx, summ, m)
        out.append(
            figs.safe(
                lambda m=m, unit=unit: box_figure(samples, m, unit),
                f"Distribution of the {label(m)} per controller and scenario (boxes P25-P75, "
                "whiskers P5-P95).",
            )
        )
        out.append(
            figs.safe(
                lambda m=m, unit=unit: ecdf_figure(samples, m, unit),
                f"Empirical CDF of the {label(m)} per controller and scenario (identical "
                "distributions drawn once and named together).",
            )
        )
    return "".join(out)


def _sensitivity_figures(sens: pd.DataFrame, figs: Figures) -> str:
    """Spearman rank correlations (with the top table) and, for a Saltelli run, Sobol ST."""
    out = []
    value = "spearman_rho" if "spearman_rho" in sens else None
    if value is not None:
        out.append(
            figs.safe(
                lambda: parameter_sensitivity_figure(sens, "rms_body_acc", value),
                "Sensitivity of the RMS body acceleration: Spearman rank correlation with "
                "each sampled quantity.",
            )
        )
        out.append(_top_sensitivity_table(sens, value))
    if "ST" in sens and sens["ST"].notna().any():
        out.append(
            figs.safe(
                lambda: parameter_sensitivity_figure(sens, "rms_body_acc", "ST"),
                "Total-order Sobol indices of the RMS body acceleration.",
            )
        )
    return "".join(out)


def _paired_table(pairs: Sequence[Mapping[str, Any]]) -> str:
    """Paired comparisons: one row per scenario and pair, one column per metric."""
    metrics = list(dict.fromkeys(str(p.get("metric")) for p in pairs))
    units = {str(p.get("metric")): str(p.get("unit", "")) for p in pairs}
    grouped: dict[tuple, dict[str, Mapping[str, Any]]] = {}
    for p in pairs:
        key = (p.get("scenario"), p.get("controller"), p.get("reference"))
        grouped.setdefault(key, {})[str(p.get("metric"))] = p
    rows = []
    for (scen, a, b), per in grouped.items():
        row: list[Any] = [scen, f"{name_of(str(a))} vs {name_of(str(b))}"]
        row.append(next(iter(per.values())).get("n"))
        for m in metrics:
            p = per.get(m)
            if p is None or not finite(p.get("win_rate")):
                row.append(None)
                continue
            diff = f"{float(p['mean_diff']):+.3g}" if finite(p.get("mean_diff")) else "-"
            ci = (
                f" [{fmt(p.get('diff_ci_low'), 3)}, {fmt(p.get('diff_ci_high'), 3)}]"
                if finite(p.get("diff_ci_low"))
                else ""
            )
            row.append(
                Raw(
                    f'<span class="numcell">{100 * float(p["win_rate"]):.0f} %<br>'
                    f'<span class="ci">{esc(diff)}{esc(ci)}</span></span>'
                )
            )
        rows.append(row)
    return table(
        ["scenario", "pair", "n", *(metric_label(m, units[m]) for m in metrics)],
        rows,
        caption="Paired comparisons on the same samples: win rate (the first controller's value "
        "is lower) and, below it, the mean difference first - second with its 95 % bootstrap "
        "interval.",
        cls="small",
    )


def _mc_stats_tables(groups: Mapping[str, Any], ctx: ReportContext, summ: Mapping) -> str:
    scenarios = list(next(iter(groups.values()), {}))
    header = ["controller", "ok / unstable / div."]
    for m in MC_METRICS:
        header.append(f"{metric_label(m, _mc_unit(ctx, summ, m))}: mean (P95)")
    out = []
    for s in scenarios:
        rows = []
        for c, per in groups.items():
            g = per.get(s)
            if g is None:
                continue
            st = g.get("status", {})
            row: list[Any] = [
                name_of(c),
                f"{st.get('ok', 0)} / {st.get('unstable', 0)} / "
                f"{int(st.get('diverged', 0)) + int(st.get('failed', 0))}",
            ]
            for m in MC_METRICS:
                d = g.get("metrics", {}).get(m, {})
                row.append(
                    Raw(
                        f'<span class="numcell">{esc(fmt(d.get("mean")))} '
                        f"({esc(fmt(d.get('p95')))})</span>"
                    )
                )
            rows.append(row)
        out.append(
            table(header, rows, caption=f"Monte Carlo statistics, scenario {s}.", cls="small")
        )
    return "".join(out)


def _mc_exceedance_table(groups: Mapping[str, Any]) -> str:
    rows = []
    names: list[str] = []
    for per in groups.values():
        for g in per.values():
            names += [n for n in (g.get("exceedance") or {}) if n not in names]
    conditions = {}
    for c, per in groups.items():
        for s, g in per.items():
            row: list[Any] = [name_of(c), s]
            for n in names:
                e = (g.get("exceedance") or {}).get(n, {})
                conditions.setdefault(n, condition_text(e, n))
                if finite(e.get("p")):
                    row.append(
                        Raw(
                            f'<span class="numcell">{e["p"]:.3f} '
                            f"[{fmt(e.get('ci_low'), 2)}, {fmt(e.get('ci_high'), 2)}]</span>"
                        )
                    )
                else:
                    row.append(None)
            rows.append(row)
    if not rows or not names:
        return ""
    return table(
        ["controller", "scenario", *[f"P({conditions[n]})" for n in names]],
        rows,
        caption="Probability of exceeding each limit, with 95 % Wilson intervals (diverged or "
        "failed runs count as exceeding).",
        cls="small",
    )


def _top_sensitivity_table(sens: pd.DataFrame, value: str) -> str:
    part = sens[sens["metric"] == "rms_body_acc"].copy()
    part["abs"] = part[value].abs()
    rows = []
    for (c, s), g in part.groupby(["controller", "scenario"], sort=False):
        top = g.sort_values("abs", ascending=False).head(3)
        rows.append(
            [
                name_of(str(c)),
                s,
                ", ".join(
                    f"{r.parameter} {getattr(r, value):+.2f}"
                    for r in top.itertuples()
                    if finite(getattr(r, value))
                )
                or "-",
            ]
        )
    return table(
        ["controller", "scenario", f"strongest {value.replace('_', ' ')} (RMS body acc.)"],
        rows,
        cls="small",
    )


def _sensitivity_views(study: Study, figs: Figures) -> str:
    """Tornado of the sensitivity indices and the cost against the top parameters."""
    from suspension_study.models import registry

    mc = study.montecarlo
    sens = mc.sensitivity if mc is not None else None
    if sens is None or sens.empty or "spearman_rho" not in sens or mc.samples is None:
        return ""
    part = sens[sens["metric"] == "rms_body_acc"]
    present = [c for c in registry.headline_order() if c in set(part["controller"])]
    present = [c for c in present if c != "passive"]
    if not present:
        return ""
    c = present[0]
    mine = part[part["controller"] == c]
    top = (
        mine.assign(a=mine["spearman_rho"].abs())
        .groupby("parameter")["a"]
        .mean()
        .sort_values(ascending=False)
    )
    params = [p for p in top.index[:3] if p in mc.samples]
    gains = "tuned gains" if mc.folder.arguments.get("gains") else "nominal gains"
    out = [
        figs.safe(
            lambda: tornado_figure(sens, c, "rms_body_acc"),
            f"Tornado of the sensitivities of {name_of(c)}'s RMS body acceleration ({gains}): "
            "Spearman rank correlation with each scattered quantity, sorted by mean size, one "
            "bar per scenario.",
        )
    ]
    if params and "passive" in set(mc.samples["controller"]):
        out.append(
            figs.safe(
                lambda: mc_scatter_figure(mc.samples, c, params, "rms_body_acc"),
                f"{name_of(c)}'s cost (RMS body acceleration over passive's on the same plant "
                f"and scenario, {gains}) against its {len(params)} most sensitive parameters.",
            )
        )
    return "".join(out)
