"""Figures of the gain tuning: Ipopt convergence and the fronts of ``pareto.csv``.

All functions take plain tables (pandas DataFrames) and return matplotlib figures; no model
code here.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

from suspension_study.models.registry import colour_of
from suspension_study.optimizers.result import FEAS_TOL
from suspension_study.reports.layout import layout


def convergence_figure(
    history: pd.DataFrame, reported: dict[str, tuple[int, int]] | None = None
) -> plt.Figure:
    """Ipopt objective and constraint violation against iteration, per controller and start.

    Parameters
    ----------
    history : DataFrame with columns controller, start, iter, objective and violation (the
        largest normalised constraint minus 1, what judges feasibility; older files: inf_pr)
    reported : dict, optional
        controller -> (start, iteration) of the iterate the result table reports (the best
        feasible one, which after an iteration limit is not the last): marked with a star.
    """
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.8))
    # the violation that judges feasibility; histories written before it existed: inf_pr
    vcol = "violation" if "violation" in history.columns else "inf_pr"
    for (ctrl, start), df in history.groupby(["controller", "start"]):
        style = "-" if start == 0 else ":"
        label = ctrl if start == 0 else f"{ctrl} (start {start})"
        ax1.plot(df["iter"], df["objective"], style, color=colour_of(ctrl), label=label)
        ax2.semilogy(df["iter"], df[vcol].clip(lower=1e-12), style, color=colour_of(ctrl))
    for ctrl, (start, it) in (reported or {}).items():
        row = history[
            (history["controller"] == ctrl) & (history["start"] == start) & (history["iter"] == it)
        ]
        if row.empty:
            continue
        kw = {"marker": "*", "ms": 13, "color": colour_of(ctrl), "mec": "k", "ls": "none"}
        ax1.plot(row["iter"], row["objective"], **kw)
        ax2.plot(row["iter"], row[vcol].clip(lower=1e-12), **kw)
    if reported:
        ax1.set_title("star: the iterate the result table reports", fontsize=9)
    ax1.axhline(1.0, color="0.5", lw=0.8, ls="--")
    ax1.set_xlabel("Ipopt iteration")
    ax1.set_ylabel("cost (1 = passive)")
    ax2.set_xlabel("Ipopt iteration")
    ax2.set_ylabel("largest constraint violation")
    ax2.axhline(FEAS_TOL, color="0.5", lw=0.8, ls="--")
    ax2.text(
        0.99,
        FEAS_TOL,
        "feasible below",
        transform=ax2.get_yaxis_transform(),
        ha="right",
        va="top",
        fontsize=8,
        color="0.4",
    )
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    ax1.legend(fontsize=8)
    layout(fig)
    return fig


def travel_front_figure(points: pd.DataFrame) -> plt.Figure:
    """Cost against the travel-limit factor (columns controller, travel_factor, cost, feasible)."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for ctrl, df in points.groupby("controller"):
        ok = df[df["feasible"]]
        ax.plot(ok["travel_factor"], ok["cost"], "o-", color=colour_of(ctrl), label=ctrl)
        bad = df[~df["feasible"]]
        if not bad.empty:
            ax.plot(
                bad["travel_factor"],
                bad["cost"],
                "x",
                color=colour_of(ctrl),
                label=f"{ctrl} (infeasible)",
            )
    ax.set_xlabel("travel limit / passive peak travel")
    ax.set_ylabel("cost (RMS body acc. / passive)")
    ax.invert_xaxis()
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    layout(fig)
    return fig


def front_scatter_figure(front: pd.DataFrame, columns: Sequence[str] | None = None) -> plt.Figure:
    """Scatter of a Pareto front: the first two numeric columns (or ``columns``).

    Parameters
    ----------
    front : pandas.DataFrame
        One row per point; an optional ``controller`` column colours the points.
    columns : two column names, optional
    """
    numeric = [c for c in front.columns if pd.api.types.is_numeric_dtype(front[c])]
    cx, cy = columns or numeric[:2]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    groups = front.groupby("controller", sort=False) if "controller" in front else [("", front)]
    for name, g in groups:
        g = g.sort_values(cx)
        ax.plot(g[cx], g[cy], "o-", ms=4, color=colour_of(str(name)), label=str(name) or None)
    ax.set_xlabel(cx)
    ax.set_ylabel(cy)
    ax.grid(True, alpha=0.3)
    if "controller" in front:
        ax.legend(fontsize=8)
    layout(fig)
    return fig
