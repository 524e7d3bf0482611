"""The price of comfort: comfort gain over passive against mean hydraulic power, per controller.

Drawn from a metrics table (as ``study compare`` writes to ``metrics.json``: controller ->
metric -> value); no model code here.
"""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

from suspension_study.models.registry import colour_of, label_of
from suspension_study.reports.layout import layout

#: Comfort metrics the figure can use, with their axis wording.
COMFORT_METRICS: dict[str, str] = {
    "iso2631_awk": "ISO 2631-1 a_w",
    "rms_body_acc": "RMS body acceleration",
}


def comfort_power_table(
    metrics: Mapping[str, Mapping[str, float]],
    comfort: str = "iso2631_awk",
    reference: str = "passive",
    full_state: Mapping[str, bool] | None = None,
) -> pd.DataFrame:
    """Comfort gain and hydraulic power per controller.

    Parameters
    ----------
    metrics : mapping
        Controller -> metrics (keys ``comfort`` and ``mean_hydraulic_power``), one road.
    comfort : str
        Key of :data:`COMFORT_METRICS`.
    reference : str
        Controller the gain is measured against (must be in ``metrics``).
    full_state : mapping, optional
        Controller -> whether it reads a signal no sensor gives.

    Returns
    -------
    pandas.DataFrame
        Columns ``controller``, ``comfort_gain_pct`` (% lower than ``reference``, positive is
        better), ``mean_hydraulic_power`` (W), ``energy_per_km`` (J/km, NaN without speed),
        ``gain_per_kW`` (%/kW, NaN where no power is drawn), ``full_state`` (bool).

    Raises
    ------
    ValueError
        If ``comfort`` is unknown or ``reference`` is missing or has no comfort value > 0.
    """
    if comfort not in COMFORT_METRICS:
        raise ValueError(f"comfort: must be one of {', '.join(COMFORT_METRICS)}, got {comfort!r}")
    if reference not in metrics or not metrics[reference].get(comfort, 0) > 0:
        raise ValueError(f"reference: {reference!r} with {comfort} > 0 is needed in the metrics")
    ref = metrics[reference][comfort]
    rows = []
    for name, m in metrics.items():
        if name == reference:
            continue
        gain = 100.0 * (1.0 - m[comfort] / ref)
        power = float(m.get("mean_hydraulic_power", float("nan")))
        rows.append(
            {
                "controller": name,
                "comfort_gain_pct": gain,
                "mean_hydraulic_power": power,
                "energy_per_km": float(m.get("energy_per_km", float("nan"))),
                "gain_per_kW": gain / (power / 1000.0) if power > 0 else float("nan"),
                "full_state": bool((full_state or {}).get(name, False)),
            }
        )
    return pd.DataFrame(rows)


#: Markers of the variants of a controller (row order within a controller).
VARIANT_MARKERS: tuple[str, ...] = ("o", "D", "^", "s")


def comfort_power_figure(table: pd.DataFrame, title: str = "", comfort: str = "iso2631_awk"):
    """Scatter of comfort gain (%) against mean hydraulic power (W), one point per controller.

    Parameters
    ----------
    table : pandas.DataFrame
        From :func:`comfort_power_table`; several rows per controller (e.g. ideal and default
        sensors) are joined by a line in row order, and an optional column ``variant`` names
        them: one marker per variant (filled for the first, open for the others), explained
        in a second legend. Full-state controllers are drawn dashed and named so.
    title : str
    comfort : str
        The comfort metric of the table (axis label).
    """
    fig, ax = plt.subplots(figsize=(7.6, 4.4))
    variants = list(dict.fromkeys(table["variant"])) if "variant" in table else [""]
    for name, rows in table.groupby("controller", sort=False):
        colour = colour_of(str(name), "0.3")
        full = bool(rows["full_state"].iloc[0])
        ax.plot(
            rows["mean_hydraulic_power"],
            rows["comfort_gain_pct"],
            "--" if full else "-",
            color=colour,
            lw=1.2,
            label=label_of(str(name)) + (" (full-state)" if full else ""),
        )
        for k, (_, r) in enumerate(rows.iterrows()):
            v = variants.index(r["variant"]) if "variant" in rows else k
            ax.plot(
                [r["mean_hydraulic_power"]],
                [r["comfort_gain_pct"]],
                VARIANT_MARKERS[v % len(VARIANT_MARKERS)],
                color=colour,
                mfc=colour if v == 0 else "white",
                ms=7,
            )
    ax.axhline(0.0, color="0.5", lw=0.8, ls=":")
    ax.set_xlabel("mean hydraulic supply power P_s |Q_L| [W]")
    ax.set_ylabel(f"a_w lower than passive [%]\n({COMFORT_METRICS[comfort]})")
    ax.grid(True, alpha=0.3)
    first = ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), title="controller")
    if len(variants) > 1 or variants[0]:
        ax.add_artist(first)
        first.set_clip_on(False)  # add_artist clips to the axes; this legend is outside them
        handles = [
            plt.Line2D(
                [],
                [],
                ls="",
                marker=VARIANT_MARKERS[i % len(VARIANT_MARKERS)],
                color="0.25",
                mfc="0.25" if i == 0 else "white",
                ms=7,
            )
            for i in range(len(variants))
        ]
        ax.legend(
            handles,
            [str(v) for v in variants],
            fontsize=8,
            loc="lower left",
            bbox_to_anchor=(1.02, 0.0),
            title="sensors",
        )
    if title:
        ax.set_title(title)
    layout(fig)
    return fig
