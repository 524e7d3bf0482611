"""Control views from tables: loop-gain Bode, S and T, Nyquist with the disk, scattered Bode.

Inputs are the long tables of :mod:`reports.view_data` (``loops``: ``controller, loop,
freq_hz, re, im`` of the loop transfer L, negative feedback 1 + L; ``scatter_bode``:
``controller, sample, freq_hz, mag``) and the margins of ``margins.json``. Nothing here
evaluates a model: S = 1/(1 + L) and T = L/(1 + L) are computed from the stored L.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from suspension_study.models.registry import colour_of, label_of
from suspension_study.reports.layout import layout, legend_below

LOOP_TITLES = {
    "force_loop": "force loop (at the valve current)",
    "outer_loop": "outer loop (at the force command)",
}


def _loop_names(loops: pd.DataFrame) -> list[str]:
    return [n for n in ("force_loop", "outer_loop") if n in set(loops["loop"])]


def _L(df: pd.DataFrame) -> np.ndarray:
    return df["re"].to_numpy(dtype=float) + 1j * df["im"].to_numpy(dtype=float)


def loop_bode_figure(
    loops: pd.DataFrame, margins: Mapping[str, Any], title: str = ""
) -> plt.Figure:
    """|L| in dB and phase of L against log frequency, one column per loop, margins marked.

    The gain crossover (|L| = 0 dB, where the phase margin is read) is marked with a
    square on the phase plot, the phase crossover (-180 deg, where the gain margin is read)
    with a circle on the magnitude plot, both from margins.json.
    """
    names = _loop_names(loops)
    fig, axes = plt.subplots(
        2, len(names), figsize=(5.2 * len(names), 6), sharex=True, squeeze=False
    )
    for j, name in enumerate(names):
        am, ap = axes[0, j], axes[1, j]
        for c, df in loops[loops["loop"] == name].groupby("controller", sort=False):
            f = df["freq_hz"].to_numpy()
            L = _L(df)
            col = colour_of(str(c), "k")
            am.semilogx(f, 20 * np.log10(np.abs(L)), color=col, lw=1.3, label=label_of(str(c)))
            ph = np.degrees(np.unwrap(np.angle(L)))
            m = ((margins.get(str(c)) or {}).get("loops") or {}).get(name, {})
            fpc, fgc = m.get("phase_crossover_hz"), m.get("gain_crossover_hz")
            # the phase branch that puts the gain crossover in (-360, 0] deg
            if isinstance(fgc, (int, float)):
                k = int(np.argmin(np.abs(f - fgc)))
            else:
                k = int(np.argmin(np.abs(np.abs(L) - 1)))
            if np.isfinite(ph[k]):
                ph = ph - 360 * np.floor((ph[k] + 360) / 360)
            ap.semilogx(f, ph, color=col, lw=1.3)
            if isinstance(fpc, (int, float)):
                i = int(np.argmin(np.abs(f - fpc)))
                am.plot(f[i], 20 * np.log10(np.abs(L[i])), "o", color=col, ms=6, mfc="none")
            if isinstance(fgc, (int, float)):
                i = int(np.argmin(np.abs(f - fgc)))
                ap.plot(f[i], ph[i], "s", color=col, ms=6, mfc="none")
        am.axhline(0, color="0.4", lw=0.8)
        ap.axhline(-180, color="0.4", lw=0.8)
        am.set_title(LOOP_TITLES.get(name, name), fontsize=10)
        am.set_ylabel("|L| [dB]")
        ap.set_ylabel("phase of L [deg]")
        ap.set_xlabel("frequency [Hz]")
        for ax in (am, ap):
            ax.grid(True, which="both", alpha=0.25)
    am.plot([], [], "o", color="0.3", mfc="none", label="phase crossover (gain margin)")
    ap.plot([], [], "s", color="0.3", mfc="none", label="gain crossover (phase margin)")
    legend_below(fig, axes)
    if title:
        fig.suptitle(title, fontsize=11)
    layout(fig)
    return fig


def loop_sensitivity_figure(loops: pd.DataFrame, title: str = "") -> plt.Figure:
    """|S| = |1/(1 + L)| and |T| = |L/(1 + L)| in dB per loop; the peak of |S| marked."""
    names = _loop_names(loops)
    fig, axes = plt.subplots(
        2, len(names), figsize=(5.2 * len(names), 6), sharex=True, squeeze=False
    )
    for j, name in enumerate(names):
        for c, df in loops[loops["loop"] == name].groupby("controller", sort=False):
            f = df["freq_hz"].to_numpy()
            L = _L(df)
            s, t = 1 / (1 + L), L / (1 + L)
            col = colour_of(str(c), "k")
            s_db = 20 * np.log10(np.abs(s))
            axes[0, j].semilogx(f, s_db, color=col, lw=1.3, label=label_of(str(c)))
            k = int(np.nanargmax(s_db))
            axes[0, j].plot(f[k], s_db[k], "v", color=col, ms=6)
            axes[1, j].semilogx(f, 20 * np.log10(np.abs(t)), color=col, lw=1.3)
        axes[0, j].set_title(LOOP_TITLES.get(name, name), fontsize=10)
        axes[0, j].set_ylabel("sensitivity |S| [dB]")
        axes[1, j].set_ylabel("compl. sensitivity |T| [dB]")
        axes[1, j].set_xlabel("frequency [Hz]")
        for ax in axes[:, j]:
            ax.axhline(0, color="0.4", lw=0.8)
            ax.axhline(6, color="0.6", lw=0.8, ls=":")
            ax.grid(True, which="both", alpha=0.25)
    axes[0, -1].plot([], [], "v", color="0.3", label="peak |S| (1 / stability margin)")
    axes[0, -1].plot([], [], ":", color="0.6", label="6 dB (|S| = 2)")
    legend_below(fig, axes)
    if title:
        fig.suptitle(title, fontsize=11)
    layout(fig)
    return fig


def exclusion_disk(alpha: float) -> tuple[float, float]:
    """Centre and radius (on the real axis) of the points -1/f of the skew-0 disk of size α.

    A loop with disk margin α tolerates every gain f = (1 + δ/2)/(1 - δ/2), |δ| < α; its
    Nyquist curve avoids the images -1/f, a disk symmetric about the real axis between
    -(1 + α/2)/(1 - α/2) and -(1 - α/2)/(1 + α/2) (for α < 2).
    """
    a = min(float(alpha), 1.999)
    x1 = -(1 + a / 2) / (1 - a / 2)
    x2 = -(1 - a / 2) / (1 + a / 2)
    return 0.5 * (x1 + x2), 0.5 * abs(x1 - x2)


def nyquist_figure(loops: pd.DataFrame, margins: Mapping[str, Any], title: str = "") -> plt.Figure:
    """Nyquist curves of L near -1 with each controller's disk-margin exclusion disk."""
    names = _loop_names(loops)
    fig, axes = plt.subplots(1, len(names), figsize=(5.0 * len(names), 4.8), squeeze=False)
    for j, name in enumerate(names):
        ax = axes[0, j]
        for c, df in loops[loops["loop"] == name].groupby("controller", sort=False):
            L = _L(df)
            col = colour_of(str(c), "k")
            ax.plot(L.real, L.imag, color=col, lw=1.3, label=label_of(str(c)))
            ax.plot(L.real, -L.imag, color=col, lw=0.8, ls="--", alpha=0.6)
            m = ((margins.get(str(c)) or {}).get("loops") or {}).get(name, {})
            dm = m.get("disk_margin")
            if isinstance(dm, (int, float)) and np.isfinite(dm) and dm > 0:
                cx, r = exclusion_disk(dm)
                ax.add_patch(plt.Circle((cx, 0), r, fc=col, ec=col, alpha=0.08, lw=0))
                ax.add_patch(plt.Circle((cx, 0), r, fill=False, ec=col, lw=1.2, ls="-."))
        ax.plot(-1, 0, "k+", ms=10, mew=1.5)
        ax.set_xlim(-3, 1)
        ax.set_ylim(-2, 2)
        ax.set_aspect("equal")
        ax.axhline(0, color="0.85", lw=0.6)
        ax.axvline(0, color="0.85", lw=0.6)
        ax.set_xlabel("Re L")
        ax.set_ylabel("Im L")
        ax.set_title(LOOP_TITLES.get(name, name), fontsize=10)
        ax.grid(True, alpha=0.25)
    axes[0, -1].plot([], [], "k+", label="critical point -1")
    axes[0, -1].plot([], [], color="0.4", ls="-.", label="disk-margin exclusion disk")
    legend_below(fig, axes)
    if title:
        fig.suptitle(title, fontsize=11)
    layout(fig)
    return fig


def scatter_bode_figure(bode: pd.DataFrame, nyquist_hz: float, title: str = "") -> plt.Figure:
    """Road -> body acceleration |H| of scattered plants (thin) over the nominal (bold)."""
    controllers = list(dict.fromkeys(bode["controller"]))
    n = len(controllers)
    cols = min(2, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.3 * cols, 3.3 * rows), sharex=True, sharey=True, squeeze=False
    )
    for ax, c in zip(axes.ravel(), controllers, strict=False):
        part = bode[bode["controller"] == c]
        col = colour_of(c, "k")
        n_s = 0
        for k, df in part.groupby("sample", sort=True):
            if k < 0:
                continue
            n_s += 1
            ax.loglog(df["freq_hz"], df["mag"], color=col, lw=0.6, alpha=0.35)
        nom = part[part["sample"] < 0]
        ax.loglog(nom["freq_hz"], nom["mag"], color="k", lw=1.5)
        ax.set_title(f"{label_of(c)} ({n_s} scattered plants)", fontsize=10)
        ax.axvline(nyquist_hz, color="0.5", ls=":", lw=0.8)
        ax.grid(True, which="both", alpha=0.2)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    for j in range(cols):  # the lowest visible panel of each column carries the axis
        i = max(i for i in range(rows) if i * cols + j < n)
        axes[i, j].xaxis.set_tick_params(labelbottom=True)
        axes[i, j].set_xlabel("frequency [Hz]")
    for ax in axes[:, 0]:
        ax.set_ylabel("|body acc. / road| [(m/s²)/m]")
    axes[0, 0].plot([], [], color="k", lw=1.5, label="nominal plant")
    axes[0, 0].plot([], [], color="0.5", lw=0.6, label="scattered plants")
    axes[0, 0].plot([], [], color="0.5", ls=":", lw=0.8, label="Nyquist frequency")
    legend_below(fig, axes)
    if title:
        fig.suptitle(title, fontsize=11)
    layout(fig)
    return fig
