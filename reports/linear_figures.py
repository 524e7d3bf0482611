"""Figures of ``study linear``: Bode magnitudes and pole maps, drawn from result tables."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from suspension_study.models.registry import colour_of, label_of
from suspension_study.reports.layout import layout

#: Bode panels: (path, axis label), in a 2 x 2 layout.
BODE_PANELS: tuple[tuple[str, str], ...] = (
    ("road_to_body_acc", "body acceleration / road [(m/s²)/m]"),
    ("road_to_body_acc_wk", "Wk-weighted body acceleration / road [(m/s²)/m]"),
    ("road_to_susp_defl", "suspension deflection / road [m/m]"),
    ("road_to_tyre_defl", "tyre deflection / road [m/m]"),
)


def bode_figure(bode: pd.DataFrame, title: str = "") -> plt.Figure:
    """Bode magnitudes from road displacement, all controllers overlaid (log-log).

    Parameters
    ----------
    bode : pandas.DataFrame
        Long format with columns ``controller, path, freq_hz, mag`` (``mag`` per metre of
        road, SI units). Paths missing from the table leave their panel empty.
    title : str
        Figure title.
    """
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True)
    for ax, (path, label) in zip(axes.ravel(), BODE_PANELS, strict=True):
        part = bode[bode["path"] == path]
        for name, df in part.groupby("controller", sort=False):
            ax.loglog(
                df["freq_hz"], df["mag"], label=label_of(str(name)), color=colour_of(name), lw=1.3
            )
        ax.set_title(label.replace(" [", "\n["), fontsize=10)  # two lines: no overlap
        ax.grid(True, which="major", alpha=0.4)
        ax.grid(True, which="minor", alpha=0.12)
        if part.empty:
            ax.text(0.5, 0.5, "not computed", transform=ax.transAxes, ha="center", color="0.5")
    for ax in axes[1]:
        ax.set_xlabel("frequency [Hz]")
    for ax in axes[:, 0]:
        ax.set_ylabel("magnitude")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if not handles:
        for ax in axes.ravel():
            handles, labels = ax.get_legend_handles_labels()
            if handles:
                break
    if handles:
        fig.legend(
            handles,
            labels,
            fontsize=8,
            loc="center left",
            bbox_to_anchor=(1.0, 0.5),
            frameon=False,
        )
    if title:
        fig.suptitle(title)
    layout(fig)
    return fig


def pole_figure(poles: pd.DataFrame, title: str = "", dt: float | None = None) -> plt.Figure:
    """Pole map: z-plane with the unit circle, a zoom near z = 1, and a modal map.

    Parameters
    ----------
    poles : pandas.DataFrame
        Columns ``controller, z_real, z_imag, f_n_hz, zeta`` (as written to ``poles.csv``);
        poles at z = 0 (f_n = inf) appear in the z-plane only.
    title : str
        Figure title.
    dt : float, optional
        Sample time, s; marks the Nyquist frequency 0.5/dt in the modal map.
    """
    fig = plt.figure(figsize=(8, 7.6))
    grid = fig.add_gridspec(2, 2, height_ratios=[1, 0.9])
    axz, inset = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])
    axm = fig.add_subplot(grid[1, :])
    theta = np.linspace(0, 2 * np.pi, 2000)
    for ax in (axz, inset):
        ax.plot(np.cos(theta), np.sin(theta), color="0.6", lw=0.8)
        ax.axhline(0, color="0.85", lw=0.6)
    axz.axvline(0, color="0.85", lw=0.6)
    markers = ("o", "s", "^", "D", "v", "P", "X")
    for k, (name, df) in enumerate(poles.groupby("controller", sort=False)):
        style = dict(
            marker=markers[k % len(markers)],
            linestyle="none",
            markerfacecolor="none",
            markeredgecolor=colour_of(name, "k"),
            markersize=7,
            markeredgewidth=1.3,
            label=label_of(str(name)),
        )
        axz.plot(df["z_real"], df["z_imag"], **style)
        inset.plot(df["z_real"], df["z_imag"], **style)
        finite = np.isfinite(df["f_n_hz"])
        axm.plot(df["f_n_hz"][finite], df["zeta"][finite], **style)
    axz.set_aspect("equal")
    axz.set_xlim(-1.1, 1.1)
    axz.set_ylim(-1.1, 1.1)
    axz.set_xlabel("Re z")
    axz.set_ylabel("Im z")
    axz.set_title("z-plane (unit circle: stability limit)", fontsize=10)
    inset.set_xlim(0.95, 1.005)
    inset.set_ylim(-0.07, 0.07)
    inset.set_xlabel("Re z")
    inset.set_title("zoom near z = 1 (ride modes)", fontsize=10)
    inset.grid(True, alpha=0.3)
    axm.set_xscale("log")
    axm.axhline(0, color="crimson", lw=0.9, ls="--")
    axm.text(
        0.99,
        0.01,
        "below: unstable",
        color="crimson",
        fontsize=8,
        ha="right",
        transform=axm.transAxes,
    )
    axm.set_xlabel("natural frequency f_n = |s|/2π [Hz],  s = ln(z)/Ts")
    axm.set_ylabel("damping ratio ζ = -Re s/|s|")
    axm.set_title("modal map (real poles at ζ = 1; poles at z = 0 left out)", fontsize=10)
    axm.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    axm.grid(True, which="both", alpha=0.3)
    lo = min(-0.05, float(np.nanmin(poles["zeta"])) - 0.05) if len(poles) else -0.05
    axm.set_ylim(lo, 1.08)
    if dt:
        axm.axvline(0.5 / dt, color="0.6", ls=":", lw=0.9)
        axm.text(0.5 / dt, 1.0, " Nyquist", color="0.45", fontsize=8, va="bottom")
    if title:
        fig.suptitle(title)
    layout(fig)
    return fig
