"""Figures drawn from result tables (pandas DataFrames); no model code here."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd
from suspension_study.models.registry import colour_of, label_of
from suspension_study.optimizers.result import FEAS_TOL
from suspension_study.reports.layout import layout

#: Panels of the response figure: (column, axis label), paper Figs 10-11 order.
RESPONSE_PANELS: tuple[tuple[str, str], ...] = (
    ("zs", "body displacement z_s [m]"),
    ("susp_defl", "suspension deflection z_s - z_u [m]"),
    ("zs_ddot", "body acceleration [m/s²]"),
    ("tyre_defl", "tyre deflection z_u - z_r [m]"),
)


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


def pareto_figure(points: pd.DataFrame) -> plt.Figure:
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
