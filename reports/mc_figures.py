"""Figures of Monte Carlo results: spreads, convergence with n, parameter sensitivity.

From the run's tables (``samples.parquet``, ``convergence.csv``, ``sensitivity.csv``); no
model code here.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.ticker import MaxNLocator

from suspension_study.models.registry import colour_of, label_of
from suspension_study.reports.figures import save
from suspension_study.reports.labels import axis_label, label
from suspension_study.reports.layout import layout, legend_below
from suspension_study.study.montecarlo.spec import UNITS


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


def parameter_sensitivity_figure(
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


def tornado_figure(
    sens: pd.DataFrame,
    controller: str,
    metric: str = "rms_body_acc",
    value: str = "spearman_rho",
    title: str = "",
) -> plt.Figure:
    """Sensitivity indices of one controller's metric, sorted by size, one bar per scenario."""
    part = sens[(sens["controller"] == controller) & (sens["metric"] == metric)]
    order = (
        part.assign(a=part[value].abs())
        .groupby("parameter")["a"]
        .mean()
        .sort_values(ascending=True)
    )
    scenarios = list(dict.fromkeys(part["scenario"]))
    fig, ax = plt.subplots(figsize=(7.5, 0.42 * len(order) + 1.4))
    h = 0.8 / max(1, len(scenarios))
    cmap = plt.get_cmap("tab10")
    for k, s in enumerate(scenarios):
        g = part[part["scenario"] == s].set_index("parameter")[value].reindex(order.index)
        y = np.arange(len(order)) - 0.4 + h * (k + 0.5)
        ax.barh(y, g.to_numpy(dtype=float), h, color=cmap(k), label=f"{s} scenario")
    ax.set_yticks(range(len(order)), [label(p) for p in order.index], fontsize=8)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlim(-1.05, 1.05)
    ax.set_xlabel(
        f"Spearman rank correlation with {label(metric)}" if value == "spearman_rho" else value
    )
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.set_title(title or f"{label_of(controller)}: sensitivity of {label(metric)}", fontsize=10)
    layout(fig)
    return fig


def mc_scatter_figure(
    samples: pd.DataFrame,
    controller: str,
    parameters: list[str],
    metric: str = "rms_body_acc",
    title: str = "",
) -> plt.Figure:
    """The most sensitive parameters against the cost (metric / passive's on the same plant).

    One panel per parameter, one marker colour per scenario; the cost is the tuning's
    measure: the controller's metric divided by passive's on the same sample and scenario.
    """
    own = samples[samples["controller"] == controller]
    ref = samples[samples["controller"] == "passive"].set_index(["sample", "scenario"])[metric]
    cost = own[metric].to_numpy(dtype=float) / ref.reindex(
        pd.MultiIndex.from_frame(own[["sample", "scenario"]])
    ).to_numpy(dtype=float)
    own = own.assign(cost=cost)
    fig, axes = plt.subplots(
        1, len(parameters), figsize=(3.8 * len(parameters) + 1.2, 3.4), sharey=True, squeeze=False
    )
    cmap = plt.get_cmap("tab10")
    for ax, p in zip(axes[0], parameters, strict=True):
        for k, (s, g) in enumerate(own.groupby("scenario", sort=False)):
            ax.scatter(g[p], g["cost"], s=10, color=cmap(k), alpha=0.7, label=f"{s} scenario")
        ax.set_xlabel(axis_label(p))
        ax.xaxis.set_major_locator(MaxNLocator(nbins=4))
        ax.grid(True, alpha=0.3)
        ax.axhline(1.0, color="0.4", lw=0.8, ls=":")
    axes[0, 0].set_ylabel(f"{label(metric)} / passive's")
    legend_below(fig, axes)
    fig.suptitle(
        title or f"{label_of(controller)}: cost against the most sensitive parameters", fontsize=10
    )
    layout(fig)
    return fig


def save_run_figures(samples: pd.DataFrame, path_of: Callable[[str], Path]) -> None:
    """The Monte Carlo run's own figures, each saved at ``path_of(name)``.

    ``box_rms_body_acc.png`` and ``ecdf_rms_body_acc.png``: the RMS body acceleration per
    controller and scenario, as boxes and as empirical distribution functions.
    """
    unit = UNITS["rms_body_acc"]
    save(box_figure(samples, "rms_body_acc", unit), path_of("box_rms_body_acc.png"))
    save(ecdf_figure(samples, "rms_body_acc", unit), path_of("ecdf_rms_body_acc.png"))
