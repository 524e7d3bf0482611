"""Figures drawn from result tables (pandas DataFrames); no model code here."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

#: Panels of the response figure: (column, axis label), paper Figs 10-11 order.
RESPONSE_PANELS: tuple[tuple[str, str], ...] = (
    ("zs", "body displacement z_s [m]"),
    ("susp_defl", "suspension deflection z_s - z_u [m]"),
    ("zs_ddot", "body acceleration [m/s²]"),
    ("tyre_defl", "tyre deflection z_u - z_r [m]"),
)

#: A fixed colour per controller so that every figure uses the same one.
COLOURS: dict[str, str] = {
    "passive": "#444444",
    "skyhook": "#1f77b4",
    "lqr": "#2ca02c",
    "af": "#ff7f0e",
    "af-afc": "#d62728",
    "force-tracking": "#9467bd",
}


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
            ax.plot(df["t"], df[col], label=name, color=COLOURS.get(name), lw=1.1)
        if col == "zs":
            first = next(iter(frames.values()))
            ax.plot(first["t"], first[road_column], ":", color="0.6", lw=1, label="road z_r")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time t [s]")
    axes[0, 0].legend(fontsize=8, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
