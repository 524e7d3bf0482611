"""Figures of the study report that reports.figures, linear_figures and mc_figures lack.

All functions take plain tables (pandas DataFrames, dicts) and return matplotlib figures;
no model code here.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from suspension_study.models.registry import colour_of, label_of
from suspension_study.reports.layout import layout

#: Line styles for overlaying several runs of one controller.
LINE_STYLES: tuple[str, ...] = ("-", "--", ":", "-.")


def decimate(df: pd.DataFrame, max_points: int = 1200, x: str = "t") -> pd.DataFrame:
    """Fewer rows for plotting, keeping each bucket's extremes (peaks stay visible).

    The rows are split into ``max_points // 2`` buckets of consecutive samples; of each
    bucket the rows holding the minimum and the maximum of every numeric column are kept
    (in time order), so a spike of one sample is still drawn.

    Parameters
    ----------
    df : pandas.DataFrame
        Time series, sorted by ``x``.
    max_points : int
        Rough upper bound of the rows returned per column's extremes.
    x : str
        Abscissa column (kept, never used for the extremes).

    Returns
    -------
    pandas.DataFrame
        ``df`` itself when it is short enough, else a subset of its rows.
    """
    n = len(df)
    buckets = max(1, max_points // 2)
    if n <= max_points:
        return df
    cols = [c for c in df.columns if c != x and pd.api.types.is_numeric_dtype(df[c])]
    edges = np.linspace(0, n, buckets + 1).astype(int)
    keep = {0, n - 1}
    values = df[cols].to_numpy(dtype=float) if cols else np.zeros((n, 0))
    for lo, hi in itertools.pairwise(edges):
        if hi <= lo:
            continue
        block = values[lo:hi]
        if block.shape[1] == 0:
            keep.add(lo)
            continue
        with np.errstate(invalid="ignore"):
            filled = np.where(np.isfinite(block), block, 0.0)
        keep.update((lo + np.argmin(filled, axis=0)).tolist())
        keep.update((lo + np.argmax(filled, axis=0)).tolist())
    return df.iloc[sorted(keep)].reset_index(drop=True)


def mass_comparison_figure(
    frames: Mapping[str, pd.DataFrame], title: str = "", colour_key: str = "af-afc"
) -> plt.Figure:
    """Estimated mass m' of the AFC loop for several runs (paper Fig. 9), one style each.

    Parameters
    ----------
    frames : mapping of label -> DataFrame with columns ``t`` and ``m_est`` (kg)
    title : str
    colour_key : str
        Controller whose colour the lines get.
    """
    fig, ax = plt.subplots(figsize=(9, 3.2))
    for k, (label, df) in enumerate(frames.items()):
        ax.plot(
            df["t"],
            df["m_est"],
            LINE_STYLES[k % len(LINE_STYLES)],
            color=colour_of(colour_key, "k"),
            lw=1.3,
            label=label,
        )
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("estimated mass m' [kg]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    layout(fig)
    return fig


def mass_estimate_figure(
    frames: Mapping[str, pd.DataFrame],
    paper_kg: float,
    true_kg: float,
    title: str = "",
) -> plt.Figure:
    """m' against time for every AF2 variant, with the paper's value and the true mass.

    Parameters
    ----------
    frames : mapping controller -> DataFrame with ``t`` [s] and ``m_est`` [kg]
    paper_kg : float
        The mass estimate the paper reports (its Fig. 9), kg; drawn as a dashed line.
    true_kg : float
        The plant's sprung mass, kg (dotted line; NaN: not drawn).
    title : str
    """
    fig, ax = plt.subplots(figsize=(8, 3.4))
    for c, df in frames.items():
        ax.plot(df["t"], df["m_est"], color=colour_of(c, "k"), lw=1.4, label=label_of(c))
    ax.axhline(
        paper_kg, color="0.3", ls="--", lw=1, label=f"paper's Fig. 9 (about {paper_kg:g} kg)"
    )
    if np.isfinite(true_kg):
        ax.axhline(true_kg, color="0.3", ls=":", lw=1, label=f"true sprung mass ({true_kg:g} kg)")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("estimated mass m' [kg]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    if title:
        ax.set_title(title, fontsize=10)
    layout(fig)
    return fig


def headline_figure(
    change: Mapping[str, Mapping[str, float]], metric_label: str, title: str = ""
) -> plt.Figure:
    """Grouped bars of the % change of a metric against passive, per road and controller.

    Parameters
    ----------
    change : mapping road label -> mapping controller -> % change (NaN: not run)
    metric_label : str
        What the bars are the change of (axis label).
    title : str
    """
    roads = list(change)
    controllers: list[str] = []
    for per in change.values():
        controllers += [c for c in per if c not in controllers]
    fig, ax = plt.subplots(figsize=(9, 3.6))
    width = 0.8 / max(1, len(controllers))
    x = np.arange(len(roads))
    for k, c in enumerate(controllers):
        vals = np.array([change[r].get(c, np.nan) for r in roads], dtype=float)
        pos = x - 0.4 + width * (k + 0.5)
        bars = ax.bar(pos, np.nan_to_num(vals), width, color=colour_of(c, "0.5"), label=label_of(c))
        for b, v in zip(bars, vals, strict=True):
            if np.isfinite(v):
                ax.annotate(
                    f"{v:+.0f}%",
                    (b.get_x() + b.get_width() / 2, v),
                    xytext=(0, 2 if v >= 0 else -2),
                    textcoords="offset points",
                    ha="center",
                    va="bottom" if v >= 0 else "top",
                    fontsize=7,
                )
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(x, roads)
    ax.set_ylabel(f"{metric_label}\nchange against passive [%]")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(
        fontsize=8,
        ncol=len(controllers),
        loc="lower center",
        bbox_to_anchor=(0.5, 1.0),
        frameon=False,
    )
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo - 0.08 * (hi - lo), hi + 0.08 * (hi - lo))
    if title:
        ax.set_title(title, fontsize=10)
    layout(fig)
    return fig


def mc_convergence_figure(conv: pd.DataFrame, title: str = "") -> plt.Figure:
    """Running mean (with its 95 % interval) and P95 of the Monte Carlo metrics against n.

    Parameters
    ----------
    conv : pandas.DataFrame
        ``convergence.csv``: columns ``controller, scenario, metric, unit, n, mean,
        mean_ci_half, p95``.
    title : str
    """
    metrics = list(dict.fromkeys(conv["metric"]))
    scenarios = list(dict.fromkeys(conv["scenario"]))
    fig, axes = plt.subplots(
        len(metrics),
        len(scenarios),
        figsize=(3.6 * len(scenarios) + 1, 2.9 * len(metrics) + 0.4),
        squeeze=False,
        sharex=True,
    )
    for i, m in enumerate(metrics):
        for j, s in enumerate(scenarios):
            ax = axes[i, j]
            part = conv[(conv["metric"] == m) & (conv["scenario"] == s)]
            for c, g in part.groupby("controller", sort=False):
                g = g.sort_values("n")
                col = colour_of(str(c))
                ax.plot(g["n"], g["mean"], "-o", ms=3, color=col, lw=1.2, label=str(c))
                if "mean_ci_half" in g:
                    half = g["mean_ci_half"].to_numpy(dtype=float)
                    ax.fill_between(
                        g["n"], g["mean"] - half, g["mean"] + half, color=col, alpha=0.15, lw=0
                    )
                if "p95" in g:
                    ax.plot(g["n"], g["p95"], ":", color=col, lw=1.0)
            ax.set_xscale("log")
            ax.grid(True, which="both", alpha=0.3)
            if i == 0:
                ax.set_title(s, fontsize=10)
            if j == 0:
                unit = part["unit"].iloc[0] if "unit" in part and len(part) else ""
                ax.set_ylabel(f"{m} [{unit}]" if unit else m)
            if i == len(metrics) - 1:
                ax.set_xlabel("samples n")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(title or "Mean (solid, 95 % interval shaded) and P95 (dotted) against n")
    layout(fig)
    return fig


def sensitivity_figure(
    sens: pd.DataFrame, metric: str = "rms_body_acc", value: str = "spearman_rho"
) -> plt.Figure:
    """Heat map of a sensitivity measure: rows controller/scenario, columns parameters.

    Parameters
    ----------
    sens : pandas.DataFrame
        ``sensitivity.csv``: columns ``controller, scenario, metric, parameter`` and
        ``value``.
    metric : str
        Which metric's sensitivities to show.
    value : str
        Column to show (Spearman rank correlation by default, in [-1, 1]).
    """
    part = sens[sens["metric"] == metric]
    params = list(dict.fromkeys(part["parameter"]))
    rows = list(dict.fromkeys(zip(part["controller"], part["scenario"], strict=True)))
    grid = np.full((len(rows), len(params)), np.nan)
    index = {r: i for i, r in enumerate(rows)}
    pindex = {p: j for j, p in enumerate(params)}
    for r in part.itertuples(index=False):
        grid[index[(r.controller, r.scenario)], pindex[r.parameter]] = getattr(r, value)
    fig, ax = plt.subplots(figsize=(1.0 + 0.62 * max(len(params), 4), 0.9 + 0.3 * len(rows)))
    im = ax.imshow(grid, cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
    ax.set_xticks(range(len(params)), params, rotation=45, ha="right")
    ax.set_yticks(range(len(rows)), [f"{c} / {s}" for c, s in rows], fontsize=8)
    for i in range(grid.shape[0]):
        for j in range(grid.shape[1]):
            v = grid[i, j]
            if np.isfinite(v):
                ax.text(
                    j,
                    i,
                    f"{v:+.2f}",
                    ha="center",
                    va="center",
                    fontsize=6.5,
                    color="white" if abs(v) > 0.6 else "black",
                )
    fig.colorbar(im, ax=ax, fraction=0.03, pad=0.02, label=value.replace("_", " "))
    ax.set_title(f"Sensitivity of {metric} to the sampled quantities", fontsize=10)
    layout(fig)
    return fig


def pareto_figure(front: pd.DataFrame, columns: Sequence[str] | None = None) -> plt.Figure:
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
