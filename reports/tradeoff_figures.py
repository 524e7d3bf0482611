"""The trade-off fronts (``study tradeoff``): comfort against rattle-space use and road holding.

Drawn from the table of ``fronts.parquet`` (:data:`study.tradeoff.COLUMNS`); no model code.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.lines import Line2D

from suspension_study.models.registry import colour_of, label_of

#: The panels: front -> (x column, x label).
PANELS: dict[str, tuple[str, str]] = {
    "rattle": ("rattle_space_use", "rattle-space use: peak |zs - zu| / rattle space [1]"),
    "road_holding": ("rms_dyn_tyre_load_ratio", "RMS dynamic tyre load / static load [1]"),
}

#: Marker of the reference points (passive and the untuned designs) by their ``front`` value.
REFERENCE_MARKERS: dict[str, str] = {"passive": "*", "nominal": "D", "paper": "P"}


def fronts_figure(df: pd.DataFrame, comfort_label: str, title: str = "") -> plt.Figure:
    """One panel per front of ``df``, shared comfort axis.

    Each controller's ok, non-dominated points are joined loose to tight; dominated points
    are hollow, infeasible and failed points are grey crosses at the values their tuning
    reached, the anchor (default limits alone) is the larger marker, and the reference
    points (passive, nominal designs) are drawn on every panel.

    Parameters
    ----------
    df : pandas.DataFrame
        Rows of ``fronts.parquet``.
    comfort_label : str
        Label of the comfort axis (column ``comfort``), with unit.
    """
    fronts = [f for f in PANELS if (df["front"] == f).any()]
    fig, axes = plt.subplots(
        1, max(1, len(fronts)), figsize=(5.2 * max(1, len(fronts)), 4.2), sharey=True, squeeze=False
    )
    refs = df[df["front"].isin(tuple(REFERENCE_MARKERS))]
    anchors = df[(df["front"] == "anchor") & (df["status"] == "ok")]
    bottom, top = _comfort_range(df, fronts, anchors, refs)
    for ax, front in zip(axes[0], fronts, strict=False):
        xcol, xlabel = PANELS[front]
        _draw_front(ax, df[df["front"] == front], anchors, xcol, top)
        _draw_references(ax, refs, xcol, top)
        if top is not None:
            ax.set_ylim(bottom, top * 1.02)
        ax.set_xlabel(xlabel)
        ax.grid(True, alpha=0.3)
        ax.set_title(
            {
                "rattle": "comfort against rattle space",
                "road_holding": "comfort against road holding",
            }[front],
            fontsize=10,
        )
    axes[0, 0].set_ylabel(comfort_label)
    _legend(fig, axes, df[df["front"].isin(fronts)], len(anchors) > 0)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _comfort_range(
    df: pd.DataFrame, fronts: list[str], anchors: pd.DataFrame, refs: pd.DataFrame
) -> tuple[float | None, float | None]:
    """(bottom, top) of the comfort axis: the ok points of the fronts, the anchors and
    passive set the top; a reference point below them widens the axis (the untuned AF-AFC
    can be more comfortable than every tuned design), one above is drawn at the top edge."""
    shown = pd.concat(
        [
            df[df["front"].isin(fronts) & (df["status"] == "ok")],
            anchors,
            df[df["front"] == "passive"],
        ]
    )["comfort"]
    shown = shown[np.isfinite(shown)]
    top = 1.12 * float(shown.max()) if len(shown) else None
    low = pd.concat([shown, refs["comfort"][np.isfinite(refs["comfort"])]])
    bottom = 0.9 * float(low.min()) if len(shown) else None
    return bottom, top


def _draw_front(
    ax: plt.Axes, d: pd.DataFrame, anchors: pd.DataFrame, xcol: str, top: float | None
) -> None:
    """Each controller's points of one front: the non-dominated ones joined from the anchor
    (the loose end), dominated ones hollow, infeasible and failed ones grey crosses."""
    for name, g in d.groupby("controller", sort=False):
        colour = colour_of(name)
        a = anchors[anchors["controller"] == name]
        ok = g[(g["status"] == "ok") & ~g["dominated"].astype(bool)]
        line = pd.concat([ok, a]).sort_values(xcol)
        ax.plot(line[xcol], line["comfort"], "o-", color=colour, ms=4, lw=1.2, label=label_of(name))
        dom = g[(g["status"] == "ok") & g["dominated"].astype(bool)]
        ax.plot(dom[xcol], dom["comfort"], "o", mfc="none", color=colour, ms=5)
        bad = g[g["status"].isin(("infeasible", "failed"))]
        ax.plot(
            bad[xcol],
            bad["comfort"].clip(upper=top) if top else bad["comfort"],
            "x",
            color="0.55",
            ms=5,
        )
        ax.plot(a[xcol], a["comfort"], "o", color=colour, ms=8, mec="k", mew=0.6)


def _draw_references(ax: plt.Axes, refs: pd.DataFrame, xcol: str, top: float | None) -> None:
    """Passive and the untuned designs; one off the scale of the fronts is drawn at the top
    edge with its value."""
    for _, r in refs.iterrows():
        marker = REFERENCE_MARKERS[r["front"]]
        colour = "k" if r["front"] == "passive" else colour_of(r["controller"])
        what = "passive" if r["front"] == "passive" else f"{label_of(r['controller'])}, untuned"
        y = r["comfort"]
        if top is not None and np.isfinite(y) and y > top:
            ax.annotate(
                f"{what}: {y:.3g}",
                (r[xcol], top),
                xytext=(0, -12),
                textcoords="offset points",
                fontsize=7,
                ha="center",
            )
            y = top
        ax.plot(r[xcol], y, marker, color=colour, ms=10, mec="k", mew=0.6, label=what, ls="none")


def _legend(fig: plt.Figure, axes: np.ndarray, on_fronts: pd.DataFrame, anchors: bool) -> None:
    """One legend for the panels: the controllers and references once each, then what the
    marker styles mean (only those the figure has)."""
    handles, labels = [], []
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    keys = [
        (anchors, dict(marker="o", ms=8, mec="k", mew=0.6, color="0.7"),
         "at the default limits (anchor)"),
        (bool((on_fronts["status"].eq("ok") & on_fronts["dominated"].astype(bool)).any()),
         dict(marker="o", mfc="none", ms=5, color="0.4"), "dominated point"),
        (bool(on_fronts["status"].isin(("infeasible", "failed")).any()),
         dict(marker="x", ms=5, color="0.55"), "infeasible or failed (where it stopped)"),
    ]  # fmt: skip
    for present, style, lab in keys:
        if present:
            handles.append(Line2D([], [], ls="none", **style))
            labels.append(lab)
    fig.legend(
        handles, labels, fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5), frameon=False
    )


def ablation_figure(table: pd.DataFrame, comfort_label: str) -> plt.Figure:
    """The AFC-weight ablation: comfort against the fixed H, one line per plant.

    ``table`` has columns ``H``, ``plant``, ``comfort``, ``feasible``; designs that break a
    limit are crosses in their plant's colour.
    """
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    for i, (plant, g) in enumerate(table.groupby("plant", sort=False)):
        g = g.sort_values("H")
        colour = f"C{i}"
        ok = g[g["feasible"].astype(bool)]
        ax.plot(ok["H"], ok["comfort"], "o-", color=colour, label=str(plant))
        bad = g[~g["feasible"].astype(bool)]
        ax.plot(bad["H"], bad["comfort"], "x", color=colour, ms=7)
    ax.set_xlabel("AFC weight H (fixed; the other gains tuned) [1]")
    ax.set_ylabel(comfort_label)
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if not table["feasible"].astype(bool).all():
        handles.append(Line2D([], [], ls="none", marker="x", color="0.3", ms=7))
        labels.append("breaks a limit")
    ax.legend(handles, labels, fontsize=8, title="plant", title_fontsize=8)
    finite = table["comfort"][np.isfinite(table["comfort"])]
    if len(finite):
        ax.set_ylim(0, 1.1 * float(finite.max()))
    fig.tight_layout()
    return fig
