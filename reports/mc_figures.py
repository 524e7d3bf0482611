"""Figures of Monte Carlo results (from the ``samples.parquet`` table; no model code here)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.ticker import MaxNLocator
from suspension_study.models.registry import colour_of, label_of
from suspension_study.reports.labels import axis_label, label
from suspension_study.reports.layout import layout


def _groups(samples: pd.DataFrame) -> tuple[list[str], list[str]]:
    controllers = list(dict.fromkeys(samples["controller"]))
    scenarios = list(dict.fromkeys(samples["scenario"]))
    return controllers, scenarios


def _values(samples: pd.DataFrame, controller: str, scenario: str, metric: str) -> np.ndarray:
    g = samples[(samples["controller"] == controller) & (samples["scenario"] == scenario)]
    v = g[metric].to_numpy(dtype=float)
    return v[np.isfinite(v)]


def box_figure(samples: pd.DataFrame, metric: str = "rms_body_acc", unit: str = "") -> plt.Figure:
    """Box plot of a metric per controller, one panel per scenario.

    Parameters
    ----------
    samples : pandas.DataFrame
        Columns ``controller``, ``scenario`` and ``metric`` (one row per sample, controller
        and scenario); non-finite values (diverged runs) are left out.
    metric : str
        Column to plot.
    unit : str
        Unit for the axis label (SI).

    Returns
    -------
    matplotlib.figure.Figure
        Boxes span P25-P75, whiskers P5-P95, dots beyond.
    """
    controllers, scenarios = _groups(samples)
    fig, axes = plt.subplots(
        1, len(scenarios), figsize=(3.6 * len(scenarios) + 1, 4), squeeze=False
    )
    for ax, scen in zip(axes[0], scenarios, strict=True):
        data = [_values(samples, c, scen, metric) for c in controllers]
        keep = [i for i, d in enumerate(data) if d.size]
        if keep:
            bp = ax.boxplot(
                [data[i] for i in keep],
                whis=(5, 95),
                patch_artist=True,
                flierprops={"markersize": 2, "alpha": 0.5},
                medianprops={"color": "k"},
            )
            ax.set_xticks(
                range(1, len(keep) + 1), [label_of(controllers[i]) for i in keep], rotation=30
            )
            for patch, i in zip(bp["boxes"], keep, strict=True):
                patch.set_facecolor(colour_of(controllers[i], "#888888"))
                patch.set_alpha(0.7)
        ax.set_title(scen)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0, 0].set_ylabel(axis_label(metric, unit))
    fig.suptitle(f"{label(metric)} over the Monte Carlo samples (whiskers P5-P95)", fontsize=11)
    layout(fig)
    return fig


def ecdf_figure(samples: pd.DataFrame, metric: str = "rms_body_acc", unit: str = "") -> plt.Figure:
    """Empirical CDF of a metric per controller, one panel per scenario.

    Parameters
    ----------
    samples : pandas.DataFrame
        As for :func:`box_figure`.
    metric : str
    unit : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    controllers, scenarios = _groups(samples)
    fig, axes = plt.subplots(
        1, len(scenarios), figsize=(3.6 * len(scenarios) + 1, 3.8), squeeze=False
    )
    styles = ("-", "--", ":", "-.")
    for ax, scen in zip(axes[0], scenarios, strict=True):
        drawn: list[tuple[np.ndarray, list[str]]] = []
        for c in controllers:
            v = np.sort(_values(samples, c, scen, metric))
            if not v.size:
                continue
            for vals, names in drawn:  # identical distributions are drawn once, named together
                if vals.shape == v.shape and np.allclose(vals, v, rtol=1e-9, atol=0):
                    names.append(c)
                    break
            else:
                drawn.append((v, [c]))
        for v, names in drawn:
            p = np.arange(1, v.size + 1) / v.size
            lab = " = ".join(label_of(n) for n in names)
            ax.step(
                v,
                p,
                where="post",
                color=colour_of(names[0]),
                label=lab,
                lw=1.4,
                ls=styles[controllers.index(names[0]) % len(styles)],
            )
        if any(len(n) > 1 for _, n in drawn):
            ax.text(
                0.02,
                0.97,
                "identical: "
                + "; ".join(" = ".join(label_of(x) for x in n) for _, n in drawn if len(n) > 1),
                transform=ax.transAxes,
                fontsize=7,
                va="top",
                wrap=True,
            )
        ax.set_title(scen)
        ax.set_xlabel(axis_label(metric, unit))
        ax.xaxis.set_major_locator(MaxNLocator(nbins=4))
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("fraction of samples <= value")
    handles, labels = [], []
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(
        handles,
        labels,
        loc="upper center",
        bbox_to_anchor=(0.5, 0.0),
        fontsize=8,
        frameon=False,
        ncol=min(4, len(handles)),
    )
    layout(fig)
    return fig
