"""Figures of simulations: time responses, estimated mass, force tracking, headline change.

All functions take plain tables (pandas DataFrames, dicts) and return matplotlib figures;
no model code here. :func:`save` writes any figure of reports/.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from suspension_study.models.registry import colour_of, label_of
from suspension_study.reports.layout import layout

#: Panels of the response figure: (column, axis label), paper Figs 10-11 order.
RESPONSE_PANELS: tuple[tuple[str, str], ...] = (
    ("zs", "body displacement z_s [m]"),
    ("susp_defl", "suspension deflection z_s - z_u [m]"),
    ("zs_ddot", "body acceleration [m/s²]"),
    ("tyre_defl", "tyre deflection z_u - z_r [m]"),
)

#: Line styles for overlaying several runs of one controller.
LINE_STYLES: tuple[str, ...] = ("-", "--", ":", "-.")


def save(fig: plt.Figure, path: Path) -> None:
    """Save a figure (format from the suffix) and close it."""
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def response_figure(
    frames: Mapping[str, pd.DataFrame], title: str = "", road_column: str = "zr"
) -> plt.Figure:
    """Body displacement, suspension deflection, body acceleration and tyre deflection.

    Parameters
    ----------
    frames : mapping of label -> DataFrame
        Time series with columns ``t`` and the :data:`RESPONSE_PANELS` columns.
    title : str
        Figure title.
    """
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    for ax, (col, label) in zip(axes.ravel(), RESPONSE_PANELS, strict=True):
        for name, df in frames.items():
            ax.plot(df["t"], df[col], label=label_of(name), color=colour_of(name), lw=1.1)
        if col == "zs":
            first = next(iter(frames.values()))
            ax.plot(first["t"], first[road_column], ":", color="0.6", lw=1, label="road z_r")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time t [s]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(
        handles, labels, fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5), frameon=False
    )
    if title:
        fig.suptitle(title, fontsize=11)
    layout(fig)
    return fig


def mass_figure(frames: Mapping[str, pd.DataFrame], title: str = "") -> plt.Figure:
    """Estimated mass m' of the AFC loop against time (paper Fig. 9).

    Parameters
    ----------
    frames : mapping of label -> DataFrame with columns ``t`` and ``m_est`` (kg)
    """
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for name, df in frames.items():
        ax.plot(df["t"], df["m_est"], label=name, color=colour_of(name.split(" ")[0]), lw=1.2)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("estimated mass m' [kg]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    layout(fig)
    return fig


def force_tracking_figure(frames: Mapping[str, pd.DataFrame], title: str = "") -> plt.Figure:
    """Commanded and actual actuator force for each test signal (paper Fig. 8).

    Parameters
    ----------
    frames : mapping of signal name -> DataFrame with ``t``, ``force_cmd`` and ``force`` (N)
    """
    fig, axes = plt.subplots(len(frames), 1, figsize=(9, 2.6 * len(frames)), sharex=True)
    axes = [axes] if len(frames) == 1 else list(axes)
    for ax, (name, df) in zip(axes, frames.items(), strict=True):
        ax.plot(df["t"], df["force_cmd"], color="k", lw=1.2, label="desired force")
        ax.plot(df["t"], df["force"], ":", color=colour_of("af-afc"), lw=1.6, label="actual force")
        ax.set_ylabel(f"{name}\nforce [N]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time t [s]")
    if title:
        fig.suptitle(title)
    layout(fig)
    return fig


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
