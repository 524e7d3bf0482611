"""Report section 7: linear analysis (poles, margins, Bode magnitudes)."""

from __future__ import annotations

from suspension_study.reports.html.common import Figures, ReportContext, esc, fmt, name_of, table
from suspension_study.reports.html.conclusions import margins_table
from suspension_study.reports.loader import Study, finite
from suspension_study.reports.phrases import operating_point_text


def _linear(study: Study, ctx: ReportContext, figs: Figures) -> str:
    lin = study.linear
    if lin is None:
        return ""
    from suspension_study.reports.linear_figures import bode_figure, pole_figure

    out = []
    meta = lin.margins.get("meta", {})
    gains_file = lin.folder.arguments.get("gains")
    gains_src = f"from {esc(gains_file)}" if gains_file else "nominal"
    out.append(
        f"<p>Model: {esc(meta.get('model', 'discrete closed loop'))}; linearised "
        f"{esc(operating_point_text(str(meta.get('at', 'initial'))))}; "
        f"{esc(meta.get('params', ''))} parameters; "
        f"gains {gains_src}"
        ".</p>"
    )
    srows = []
    for c, v in lin.margins.items():
        if c == "meta" or not isinstance(v, dict):
            continue
        srows.append(
            [
                name_of(c),
                "yes" if v.get("stable") else "NO",
                fmt(v.get("max_abs_pole"), 7),
                v.get("n_states"),
                v.get("frozen_states"),
            ]
        )
    if srows:
        out.append(
            table(
                ["controller", "stable", "max |z|", "states", "frozen (learning)"],
                srows,
                caption="Closed-loop stability of the linearised discrete loops.",
            )
        )
    out.append(margins_table(study))
    out.append(_control_views(study, figs))
    if lin.bode is not None and not lin.bode.empty:
        bode = lin.bode
        out.append(
            figs.safe(
                lambda: bode_figure(bode),
                "Bode magnitudes from road displacement (body acceleration, Wk-weighted body "
                "acceleration, suspension deflection, tyre deflection).",
            )
        )
    if lin.poles is not None and not lin.poles.empty:
        poles = lin.poles
        dt = meta.get("dt")
        out.append(
            figs.safe(
                lambda: pole_figure(poles, dt=dt if finite(dt) else None),
                "Closed-loop poles: z-plane, zoom near z = 1, and natural frequency against "
                "damping ratio.",
            )
        )
    return "".join(out)


def _gains_kind(study: Study) -> str:
    return (
        "tuned gains"
        if study.linear and study.linear.folder.arguments.get("gains")
        else ("nominal gains")
    )


def _control_views(study: Study, figs: Figures) -> str:
    """Loop-gain Bode, S and T, Nyquist with the disk, scattered-plant Bode (from views)."""
    from suspension_study.reports.control_figures import (
        loop_bode_figure,
        nyquist_figure,
        scatter_bode_figure,
        sensitivity_figure,
    )

    lin = study.linear
    loops = study.views.get("loops")
    bode = study.views.get("scatter_bode")
    if lin is None or loops is None:
        return ""
    meta = lin.margins.get("meta", {})
    where = f"{meta.get('params', '')} parameters, {_gains_kind(study)}, linearised at rest"
    out = []
    if not loops.empty:
        out.append(
            figs.safe(
                lambda: loop_bode_figure(loops, lin.margins, f"Loop gain L ({where})"),
                "Loop-gain Bode of the force loop and the outer loop (magnitude in dB and "
                "phase against log frequency up to the Nyquist frequency), with the crossovers "
                "where the gain and phase margins are read.",
            )
        )
        out.append(
            figs.safe(
                lambda: sensitivity_figure(loops, f"Sensitivity S and T ({where})"),
                "Sensitivity S = 1/(1 + L) and complementary sensitivity T = L/(1 + L) of both "
                "loops; the peak of |S| is the inverse of the stability margin.",
            )
        )
        out.append(
            figs.safe(
                lambda: nyquist_figure(loops, lin.margins, f"Nyquist ({where})"),
                "Nyquist curves of L near the critical point -1 (dashed: negative frequencies) "
                "with each controller's exclusion disk of its disk margin (skew 0): the curve "
                "touches its disk.",
            )
        )
    if bode is not None and not bode.empty:
        dt = meta.get("dt")
        nyq = 0.5 / dt if finite(dt) else float(bode["freq_hz"].max())
        out.append(
            figs.safe(
                lambda: scatter_bode_figure(
                    bode, nyq, f"Road to body acceleration, scattered plants ({where})"
                ),
                "Road-to-body-acceleration Bode (log axes, up to the Nyquist frequency) of "
                "plants scattered as in the Monte Carlo (its first samples; thin lines) over "
                "the nominal plant (black), same controller design and gains.",
            )
        )
    return "".join(out)
