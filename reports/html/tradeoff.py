"""Report section 6: trade-off fronts (comfort against rattle space and road holding), the
comparison read off them and the AFC-weight ablation.

Every number is from the ``study tradeoff`` folder (``fronts.parquet``, ``fronts.json``,
``ablation.csv``, ``intervals.csv``); the sentences come from :mod:`reports.conclusions`.
"""

from __future__ import annotations

import pandas as pd

from suspension_study.reports import conclusions as cc
from suspension_study.reports import phrases
from suspension_study.reports.html.common import Figures, ReportContext, esc, fmt, name_of, table
from suspension_study.reports.loader import Study, finite

#: Status words of the points table, in its order.
_STATUSES = ("ok", "infeasible", "failed", "not attempted")


def _limits_text(meta: dict) -> str:
    ident = meta.get("identity") or {}
    lim = ident.get("limits") or {}
    params = ident.get("params") or {}
    rattle = params.get("rattle_space")
    parts = []
    if lim.get("kind") == "physical":
        parts.append(
            "peak |z_s - z_u| within the rattle space"
            + (f" ({fmt(rattle)} m)" if finite(rattle) else "")
            + " on the random road, the kerb and the bump"
        )
        if lim.get("road_holding"):
            parts.append(
                f"RMS dynamic tyre load &le; {fmt(lim['road_holding'], 3)} of the static load and "
                "no lift-off on the random road"
            )
        if lim.get("force_N"):
            parts.append(f"|f_a| &le; {fmt(lim['force_N'])} N")
        if lim.get("pressure"):
            parts.append("|p_L| &le; P_s")
    else:
        parts.append(f"limits of kind {esc(lim.get('kind'))}")
    if lim.get("disk_margin"):
        parts.append(
            f"disk margins &ge; {fmt(lim['disk_margin'])} and pole damping &ge; "
            f"{fmt(lim.get('min_damping'))} at the nominal plant and "
            f"{esc(ident.get('margin_plants', 0))} scattered ones"
        )
    return "; ".join(parts)


def _status_rows(df: pd.DataFrame) -> list[list]:
    rows = []
    fronts = df[df["front"].isin(("rattle", "road_holding"))]
    for (c, f), g in fronts.groupby(["controller", "front"], sort=False):
        counts = [int((g["status"] == s).sum()) for s in _STATUSES]
        dominated = int((g["dominated"].astype(bool) & (g["status"] == "ok")).sum())
        rows.append([name_of(c), f.replace("_", " "), len(g), *counts, dominated])
    return rows


def _equal_rows(df: pd.DataFrame, front: str, grid: list[float]) -> tuple[list[str], list]:
    d = df[(df["front"] == front)]
    names = list(dict.fromkeys(d["controller"]))
    rows = []
    for k, eps in enumerate(grid):
        row: list = [fmt(eps, 3)]
        for n in names:
            p = d[(d["controller"] == n) & (d["index"] == k)]
            if p.empty:
                row.append("-")
            elif p["status"].iloc[0] != "ok":
                row.append(p["status"].iloc[0])
            else:
                row.append(fmt(p["comfort"].iloc[0], 4))
        rows.append(row)
    return [name_of(n) for n in names], rows


def _tradeoff(study: Study, ctx: ReportContext, figs: Figures) -> str:
    tr = study.tradeoff
    if tr is None:
        return "<p>No trade-off fronts found (<code>study tradeoff</code>).</p>"
    df, meta = tr.table, tr.meta
    ident = meta.get("identity") or {}
    cost = ident.get("cost", "iso2631_awk")
    comfort_label = "ISO 2631 a_w [m/s²]" if cost == "iso2631_awk" else "RMS body acc. [m/s²]"
    out = [
        "<p>Suspensions are compared on trade-off curves, not at one point. For every tunable "
        "controller, each point below is a tuning that minimises the comfort "
        f"(<code>{esc(cost)}</code>) on the {esc(ident.get('scenario', 'random'))} road under "
        f"the default limits ({_limits_text(meta)}) plus one bound on the random road: the "
        "rattle-space use (peak |z_s - z_u| over the rattle space) or the RMS dynamic tyre "
        "load over the static load. The bounds are a grid shared by every controller, from "
        "the loosest default-limits design down, each point warm-started from its looser "
        "neighbour and re-solved from its tighter one where that was cheaper; large markers "
        "are the designs at the default limits alone (the anchors). Infeasible points (grey "
        "crosses) and dominated ones (hollow) are shown, not dropped.</p>"
    ]
    out.append(
        figs.safe(
            lambda: _fronts_figure(df, comfort_label),
            f"Comfort ({comfort_label}) against rattle-space use and against RMS dynamic tyre "
            f"load on the {ident.get('scenario', '')} road, {ident.get('points', '?')} points "
            "per front; star: passive; diamond: the untuned AF-AFC; plus: the paper's design "
            "as printed.",
        )
    )
    finding = cc.tradeoff_default_finding(study)
    if finding:
        out.append(f'<p class="finding">{esc(finding)}</p>')
    iv = tr.intervals if tr.intervals is not None else pd.DataFrame()
    out.append(_anchors_table(df, iv, ident, comfort_label))
    out.append(_equal_bound_tables(study, df, meta, comfort_label))
    out.append(_intervals_table(iv))
    out.append(
        table(
            ["controller", "front", "points", *_STATUSES, "dominated"],
            _status_rows(df),
            caption="Every point of every front and its status (nothing is dropped).",
        )
    )
    out.append(_ablation(study, comfort_label, figs))
    return "".join(out)


def _anchors_table(df: pd.DataFrame, iv: pd.DataFrame, ident: dict, comfort_label: str) -> str:
    """The designs at the default limits (with their Monte Carlo interval) and the
    references (passive, the untuned AF-AFC, the paper's design)."""
    rows = []
    for _, r in df[df["front"] == "anchor"].iterrows():
        ci = (
            iv[(iv["controller"] == r["controller"]) & (iv["front"] == "anchor")] if len(iv) else iv
        )
        mc = "-"
        if len(ci) and finite(ci["comfort_mean"].iloc[0]):
            c = ci.iloc[0]
            low, high = fmt(c["comfort_ci_low"], 4), fmt(c["comfort_ci_high"], 4)
            mc = f"{fmt(c['comfort_mean'], 4)} [{low}, {high}]"
        rows.append(
            [
                name_of(r["controller"]),
                r["status"],
                r["comfort"],
                r["rattle_space_use"],
                r["rms_dyn_tyre_load_ratio"],
                r["lift_off_ratio"],
                r["peak_force"],
                mc,
                r["verdict"] or "-",
            ]
        )
    for front in ("passive", "nominal", "paper"):
        for _, r in df[df["front"] == front].iterrows():
            label = "passive" if front == "passive" else f"{name_of(r['controller'])} (untuned)"
            rows.append(
                [
                    label,
                    r["status"],
                    r["comfort"],
                    r["rattle_space_use"],
                    r["rms_dyn_tyre_load_ratio"],
                    r["lift_off_ratio"],
                    r["peak_force"],
                    "-",
                    "-",
                ]
            )
    return table(
        [
            "design",
            "status",
            comfort_label,
            "rattle-space use [1]",
            "RMS dyn. tyre load / static [1]",
            "tyre unloading / static [1]",
            "peak force [N]",
            "Monte Carlo mean [95 % CI] [m/s²]",
            "margins",
        ],
        rows,
        caption="The designs at the default limits (the anchors) and the references, on the "
        "fronts' random road; Monte Carlo over the default scatter "
        f"({esc(ident.get('mc_samples', '?'))} plants, random sampler, seed 0).",
    )


def _equal_bound_tables(study: Study, df: pd.DataFrame, meta: dict, comfort_label: str) -> str:
    """Per front: the comfort of every controller at each shared bound, with the finding."""
    out = []
    for front, what in (("rattle", "rattle-space use"), ("road_holding", "RMS dynamic tyre load")):
        grid = (meta.get("grids") or {}).get(front)
        if not grid:
            continue
        names, erows = _equal_rows(df, front, grid)
        out.append(f"<h3>At equal {what}</h3>")
        text = cc.tradeoff_front_finding(study, front)
        if text:
            out.append(f'<p class="finding">{esc(text)}</p>')
        out.append(
            table(
                [f"bound on {what} [1]", *[f"{n} {comfort_label}" for n in names]],
                erows,
                caption=f"Comfort at each bound of the {what} front (a status where the "
                "point is not ok).",
            )
        )
    return "".join(out)


def _intervals_table(iv: pd.DataFrame) -> str:
    """Monte Carlo intervals of the comfort at three points of each front ('' without)."""
    sub = iv[iv["front"] != "anchor"] if len(iv) else iv
    if not len(sub):
        return ""
    return table(
        [
            "controller",
            "front",
            "point",
            "n",
            "mean [m/s²]",
            "95 % CI low [m/s²]",
            "95 % CI high [m/s²]",
            "unstable",
            "diverged or failed",
        ],
        [
            [
                name_of(r["controller"]),
                r["front"],
                int(r["index"]),
                int(r["n"]),
                r["comfort_mean"],
                r["comfort_ci_low"],
                r["comfort_ci_high"],
                int(r["unstable"]),
                int(r["failed"]),
            ]
            for _, r in sub.iterrows()
        ],
        caption="Monte Carlo of the comfort at three points of each front (loosest, "
        "middle and tightest ok point), the same scattered plants for every design.",
    )


def _fronts_figure(df: pd.DataFrame, comfort_label: str):
    from suspension_study.reports.tradeoff_figures import fronts_figure

    return fronts_figure(df, comfort_label)


def _ablation(study: Study, comfort_label: str, figs: Figures) -> str:
    ab = study.tradeoff.ablation if study.tradeoff is not None else None
    if ab is None or ab.empty:
        return ""
    out = ["<h3>Does the AFC loop help? The AFC-weight ablation</h3>"]
    out.append(
        "<p>AF-AFC with its AFC weight H held at each value while every other gain is tuned "
        "at the default limits (the anchors' problem), at the nominal plant; each design is "
        "then judged, with those gains, on plants of other payloads (active force control "
        "exists to reject such a change).</p>"
    )
    finding = cc.afc_finding(study)
    if finding:
        out.append(f'<p class="finding">{esc(finding)}</p>')
    out.append(
        figs.safe(
            lambda: _ablation_figure(ab, comfort_label),
            f"AF-AFC comfort ({comfort_label}) against the fixed AFC weight H, on the nominal "
            "plant (where it was tuned) and on the other payloads; crosses: the design breaks "
            "a limit there.",
        )
    )
    out.append(
        table(
            [
                "H [1]",
                "plant",
                "cost [1, passive = 1]",
                comfort_label,
                "meets the limits",
                "limits broken",
                "tuning (Ipopt status, the same design on every plant)",
                "margins",
                "disk margin force loop [1]",
                "disk margin outer loop [1]",
            ],
            [
                [
                    r["H"],
                    r["plant"],
                    r["cost"],
                    r["comfort"],
                    bool(r["feasible"]),
                    r["violated"] if isinstance(r["violated"], str) and r["violated"] else "-",
                    phrases.solver_stop(r.get("ipopt_status"), r.get("iterations")),
                    r["verdict"],
                    r["disk_margin_force"],
                    r["disk_margin_outer"],
                ]
                for _, r in ab.iterrows()
            ],
            caption="The AFC-weight ablation.",
        )
    )
    return "".join(out)


def _ablation_figure(ab: pd.DataFrame, comfort_label: str):
    from suspension_study.reports.tradeoff_figures import ablation_figure

    return ablation_figure(ab, comfort_label)
