"""Report section 7: linear analysis (poles, margins, Bode magnitudes)."""

from __future__ import annotations

from suspension_study.reports import conclusions as cc
from suspension_study.reports.html.common import Figures, ReportContext, esc, fmt, name_of, table
from suspension_study.reports.html.summary_conclusions import margins_table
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
    out.append(designs_html(study))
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
        loop_sensitivity_figure,
        nyquist_figure,
        scatter_bode_figure,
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
                lambda: loop_sensitivity_figure(loops, f"Sensitivity S and T ({where})"),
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


def _pct(v) -> str:
    return fmt(100 * v, 3) if finite(v) else "-"


#: Header of the H∞ design table (the report's and docs/RESULTS.md's).
HINF_HEADER = (
    "H∞ design",
    "ρ [1]",
    "order",
    "smallest / largest HSV [1]",
    "γ_opt [1]",
    "γ design [1]",
    "γ achieved [1]",
    "γ of the discrete loop [1] at [Hz]",
    "γ check [%]",
    "response error fit / Tustin [%]",
    "disk margin force / outer [1]",
    "design time [s]",
    "MC plants: stable / DM >= 0.3 [count]",
)


def hinf_rows(rows: list) -> list[list[str]]:
    """Cells of :data:`HINF_HEADER` from :func:`reports.conclusions.hinf_designs`."""
    out = []
    for r in rows:
        sc = r.scatter
        out.append(
            [
                f"{r.label} ({name_of(r.controller)})",
                fmt(r.rho, 3),
                str(r.order),
                fmt(r.hsv_ratio, 2),
                fmt(r.gamma_opt, 4),
                fmt(r.gamma, 4),
                fmt(r.gamma_achieved, 4),
                f"{fmt(r.gamma_discrete, 4)} at {fmt(r.gamma_peak_hz, 3)}",
                _pct(r.gamma_check),
                f"{_pct(r.response_error_fit)} / {_pct(r.response_error_tustin)}",
                f"{fmt(r.disk_margin.get('force_loop'), 3)} / "
                f"{fmt(r.disk_margin.get('outer_loop'), 3)}",
                fmt(r.design_s, 2),
                f"{sc['stable']} / {sc['disk_margin_ok']} of {sc['n']}" if sc else "-",
            ]
        )
    return out


def hinf_caption(w: dict) -> str:
    """Caption of the H∞ design table with the weights of the analysed design."""
    return (
        "H∞ designs (hinfsyn, SLICOT SB10AD, on the linearised plant with the force loop; "
        "weights in docs/MODEL.md sec. 5b; the named designs have the defaults but for ρ, the "
        "analysed one: acceleration reference "
        f"{fmt(w.get('acc_ref'))} m/s², travel reference {fmt(w.get('travel_ref'))} m (the "
        "weight on the suspension travel, a design knob the tuning moves, not the rattle "
        f"space), tyre "
        f"deflection {fmt(w.get('tyre_ref'))} m, force-loop uncertainty {fmt(w.get('unc_low'))} "
        f"rising to {fmt(w.get('unc_high'))} through {fmt(w.get('unc_hz'))} Hz). γ achieved: "
        "the continuous design's closed-loop norm; γ of the discrete loop: the weighted norm "
        "swept on the toolkit's linearisation of the implemented discrete loop (its peak "
        "frequency); γ check: their relative difference (bound 2 %); response error: the "
        "largest relative error of the discrete controller's frequency response below a tenth "
        "of the sampling rate (bound 1 %), of the realisation used and of Tustin's method; MC "
        "plants: the Monte Carlo's plants (default scatter, random, seed 0) linearised at rest "
        "with the analysed gains; HSV: Hankel singular values of the continuous controller "
        "(how much a reduced order would lose)."
    )


def lqg_sentence(rec: dict) -> str:
    """The LQG's filter in one sentence (plain text)."""
    n = rec.get("noise", {})
    sc = rec.get("scatter") or {}
    text = (
        "LQG: the LQR's gains behind a steady-state Kalman filter on suspension deflection and "
        f"body acceleration ({rec.get('order')} estimated states); noise assumed: road "
        f"velocity {fmt(n.get('kf_road'), 3)} m/s and force-command error "
        f"{fmt(n.get('kf_force'), 3)} N per sample, sensors {fmt(n.get('kf_noise_sd'), 3)} m "
        f"and {fmt(n.get('kf_noise_acc'), 3)} m/s²; estimator poles from "
        f"{fmt(rec.get('estimator_slowest_hz'), 3)} to {fmt(rec.get('estimator_fastest_hz'), 3)}"
        f" Hz (largest |z| {fmt(rec.get('estimator_max_abs_pole'), 6)})"
    )
    if sc:
        text += (
            f"; at the Monte Carlo's {sc['n']} plants stable in {sc['stable']}, with both disk "
            f"margins >= 0.3 in {sc['disk_margin_ok']}"
        )
    return text + "."


def designs_html(study: Study) -> str:
    """The H∞ designs (gammas, order, the checks) and the LQG's filter (empty without)."""
    out = []
    rows = cc.hinf_designs(study)
    if rows:
        out.append(
            table(
                list(HINF_HEADER),
                hinf_rows(rows),
                caption=hinf_caption(cc.hinf_weights(study)),
                cls="small wrap",
            )
        )
    rec = cc.lqg_filter(study)
    if rec:
        out.append(f"<p>{esc(lqg_sentence(rec))}</p>")
    return "".join(out)
