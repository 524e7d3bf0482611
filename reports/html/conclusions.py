"""The summary's conclusions and caveats: sentences and tables from :mod:`reports.conclusions`.

The first lines answer "which is best, and how robust is it"; then how each tuned
controller got there, the unconverged tunings, where the model leaves its range, which
conclusions rest on assumptions, and the paper's claims against the corrected designs.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

from suspension_study.reports import conclusions as cc
from suspension_study.reports.html.common import (
    Figures,
    Raw,
    ReportContext,
    esc,
    fmt,
    fmt_pct,
    name_of,
    pct_change,
    table,
)
from suspension_study.reports.labels import axis_label, label, unit_of
from suspension_study.reports.loader import Study, finite


def gain_specs(ctx: ReportContext) -> dict[str, list[dict[str, Any]]]:
    """Controller -> its gain specifications (name, unit, lower, upper, description)."""
    return {c: list(info.get("gains", [])) for c, info in ctx.controllers.items()}


def _value(v: float, metric: str) -> str:
    u = unit_of(metric)
    return f"{fmt(v, 3)} {u}".strip()


def _ci(b: cc.Best) -> str:
    if not finite(b.mc_mean):
        return ""
    ci = ""
    if finite(b.mc_ci_low) and finite(b.mc_ci_high):
        ci = f", 95 % CI {fmt(b.mc_ci_low, 3)} to {fmt(b.mc_ci_high, 3)}"
    return f"Monte Carlo mean {fmt(b.mc_mean, 3)}{ci} over {b.mc_n} plants"


def _margin_text(ms: list[cc.LoopMargin]) -> str:
    parts = []
    for m in ms:
        loop = m.loop.replace("_", " ")
        txt = f"{loop} disk margin {fmt(m.disk_margin, 2)}"
        if m.fragile:
            txt += f" (<b>fragile</b>: {esc(m.reason)})"
        parts.append(txt)
    return ", ".join(parts)


def _robust_text(r: cc.Robustness | None, pressure: tuple[int, int] | None) -> str:
    if r is None:
        return ""
    txt = f"in the Monte Carlo {r.unstable} of {r.n} runs had an unstable linearised loop"
    txt += f" and {r.diverged} diverged" if r.diverged else ", none diverged"
    if finite(r.worst_p):
        lo, hi = r.worst_ci
        txt += (
            f"; its highest limit exceedance is P({esc(cc.exceedance_text(r))}) = "
            f"{fmt(r.worst_p, 2)} [{fmt(lo, 2)}, {fmt(hi, 2)}] on {esc(r.worst_scenario)}"
        )
    if pressure:
        txt += f"; |p_L| > P_s in {pressure[0]} of {pressure[1]} runs"
    return txt


def headline_answer(study: Study) -> str:
    """The first lines of the summary: the best controller and how robust it is (HTML)."""
    bests = cc.best_per_road(study)
    if not bests:
        return ""
    margins = defaultdict(list)
    for m in cc.loop_margins(study):
        margins[m.controller].append(m)
    robust = {r.controller: r for r in cc.robustness(study)}
    pressure = cc.mc_pressure_exceedance(study)
    by_metric: dict[str, list[cc.Best]] = defaultdict(list)
    for b in bests:
        by_metric[b.metric].append(b)
    items = []
    for metric in ("rms_body_acc", "iso2631_awk"):
        bs = by_metric.get(metric, [])
        if not bs:
            continue
        winners = list(dict.fromkeys(b.controller for b in bs))
        roads = "; ".join(
            f"{esc(b.road)} {_value(b.value, metric)} ({fmt_pct(b.change_pct)} against passive"
            + (f"; {_ci(b)}" if _ci(b) else "")
            + ")"
            for b in bs
        )
        who = " / ".join(name_of(w) for w in winners)
        items.append(f"<b>Lowest {esc(label(metric))}: {esc(who)}</b> ({roads}).")
    best = by_metric.get("rms_body_acc", bests)[0].controller
    how = []
    mt = _margin_text(margins.get(best, []))
    if mt:
        how.append(f"linearised at rest, its {mt}")
    rt = _robust_text(robust.get(best), pressure.get(best))
    if rt:
        how.append(rt)
    if how:
        fragile = any(m.fragile for m in margins.get(best, []))
        r = robust.get(best)
        shaky = fragile or (r is not None and r.n and (r.unstable + r.diverged) > 0)
        verdict = "not robust" if shaky else "robust on these checks"
        items.append(
            f"<b>How robust is {esc(name_of(best))}: {verdict}</b>: " + "; ".join(how) + "."
        )
    kind = "tuned gains where the tuning wrote them" if bests[0].tuned else "nominal gains"
    return (
        '<div class="verdict answer"><p><b>Which is best, and how robust is it</b> '
        f"({esc(kind)}; best = lowest among the compared controllers):</p><ul>"
        + "".join(f"<li>{i}</li>" for i in items)
        + "</ul></div>"
    )


def best_table(study: Study) -> str:
    """Best controller per road and metric with the Monte Carlo interval."""
    bests = cc.best_per_road(study)
    if not bests:
        return ""
    rows = []
    for b in bests:
        rows.append(
            [
                b.road,
                axis_label(b.metric),
                name_of(b.controller),
                b.value,
                fmt_pct(b.change_pct) or "-",
                Raw(
                    f'<span class="numcell">{esc(fmt(b.mc_mean, 3))} '
                    f"[{esc(fmt(b.mc_ci_low, 3))}, {esc(fmt(b.mc_ci_high, 3))}]</span>"
                )
                if finite(b.mc_mean)
                else "-",
                name_of(b.runner_up) if b.runner_up else "-",
            ]
        )
    return table(
        ["road", "metric", "best", "value", "vs passive", "MC mean [95 % CI]", "runner-up"],
        rows,
        caption="Best (lowest) controller per road and metric, with the Monte Carlo mean of "
        "the same controller on the same scenario and its 95 % bootstrap interval.",
        cls="small wrap",
    )


def margins_table(study: Study) -> str:
    """Every loop's margins with the fragile flag."""
    ms = cc.loop_margins(study)
    if not ms:
        return ""
    th = cc.margin_thresholds(study)
    rows = [
        [
            name_of(m.controller),
            m.loop.replace("_", " "),
            m.disk_margin,
            m.gain_margin_db if m.gain_margin_db is not None else "inf",
            m.phase_margin_deg if m.phase_margin_deg is not None else "inf",
            "yes" if m.stable else "NO",
            Raw(f'<span class="err">FRAGILE: {esc(m.reason)}</span>') if m.fragile else "no",
        ]
        for m in ms
    ]
    rule = ", ".join(f"{k.replace('_', ' ')} < {v:g}" for k, v in th.items())
    return table(
        [
            "controller",
            "loop",
            "disk margin",
            "gain margin [dB]",
            "phase margin [deg]",
            "closed loop stable",
            "fragile",
        ],
        rows,
        caption=f"Loop margins (linearised at rest, learning frozen); fragile when {rule}.",
        cls="small wrap",
    )


def full_state_finding(study: Study) -> str:
    """One sentence per road: is an implementable controller as good as a full-state one."""
    gaps = [g for g in cc.full_state_gap(study) if g.metric == "rms_body_acc"]
    if not gaps:
        return ""
    parts = []
    for g in gaps:
        word = {
            "as good": "as good as",
            "better": "better than",
            "worse": "worse than",
        }[g.verdict]
        parts.append(
            f"on the {esc(g.road)} the best implementable controller, "
            f"{esc(name_of(g.implementable))} ({fmt(g.implementable_value, 3)} m/s²), is "
            f"<b>{word}</b> the best full-state one, {esc(name_of(g.full_state))} "
            f"({fmt(g.full_value, 3)} m/s², {fmt_pct(g.gap_pct)})"
        )
    surv = [s for s in cc.estimator_survival(study) if s.realised_by and finite(s.survives_pct)]
    text = (
        "Full-state against implementable (RMS body acceleration; as good = within "
        f"{fmt(100 * cc.AS_GOOD_TOL)} %): " + "; ".join(parts) + "."
    )
    if surv:
        text += " Of the full-state controllers' gains over passive, the realisations keep " + (
            "; ".join(
                f"{esc(name_of(s.realised_by))} {fmt(s.survives_pct, 3)} % of "
                f"{esc(name_of(s.full_state))}'s on the {esc(s.road)}"
                for s in surv
            )
            + "."
        )
    return text


def full_state_table(study: Study) -> str:
    """Each full-state controller, its realisation with an estimator, the best implementable."""
    rows = []
    gaps = {(g.road, g.metric): g for g in cc.full_state_gap(study)}
    for s in cc.estimator_survival(study):
        g = gaps.get((s.road, s.metric))
        rows.append(
            [
                s.road,
                Raw(f"{esc(name_of(s.full_state))}*"),
                fmt(s.full_gain_pct, 3),
                name_of(s.realised_by) if s.realised_by else "none built",
                fmt(s.realised_gain_pct, 3) if s.realised_by else "-",
                fmt(s.survives_pct, 3) if finite(s.survives_pct) else "-",
                f"{name_of(g.implementable)} ({fmt(g.gap_pct, 3)})" if g else "-",
            ]
        )
    if not rows:
        return ""
    return table(
        [
            "road",
            "full-state controller",
            "its gain over passive [%]",
            "realised with an estimator by",
            "realisation's gain [%]",
            "gain kept [%]",
            "best implementable (vs best full-state) [%]",
        ],
        rows,
        caption="How much of each full-state controller's RMS body acceleration gain over "
        "passive survives with a realisable estimator (the LQG is the LQR's gains behind a "
        "Kalman filter on suspension deflection and body acceleration; AF and AF-AFC read the "
        "absolute body displacement, which no estimator recovers from the car's sensors "
        "without the road height), and the best implementable controller against the best "
        "full-state one. * full-state: reads a signal no sensor gives, taken exact.",
        cls="small wrap",
    )


def caveats(study: Study, ctx: ReportContext) -> list[str]:
    """Caveats generated from the numbers (HTML list items)."""
    out = []
    for a in cc.achievements(study, gain_specs(ctx)):
        parts = []
        if a.at_bounds:
            parts.append(
                "at its bound: "
                + ", ".join(f"{esc(g)} = {fmt(v, 3)} ({w})" for g, v, w in a.at_bounds)
            )
        if a.off:
            parts.append(
                "effectively off: "
                + ", ".join(
                    f"{esc(g)} = {fmt(v, 3)}, {fmt(100 * v / nom, 2)} % of nominal"
                    + (f" ({esc(d)})" if d else "")
                    for g, v, nom, d in a.off
                )
            )
        if not a.converged:
            parts.append(f"did not converge ({esc(a.status)})")
        if not a.success:
            parts.append("its gains were not written (not a success)")
        if a.verdict:
            parts.append(f"tuning verdict: {esc(a.verdict)}")
        if parts:
            costs = (
                f"cost {fmt(a.cost_initial, 3)} → {fmt(a.cost_final, 3)}"
                if finite(a.cost_final)
                else ""
            )
            out.append(f"Tuned {esc(name_of(a.controller))} ({costs}): " + "; ".join(parts) + ".")
    val = cc.validity(study)
    if val:
        runs = ", ".join(
            f"{esc(name_of(v.controller))} on {esc(v.road)} ({'tuned' if v.tuned else 'nominal'}, "
            f"{fmt(v.value, 3)})"
            for v in val
        )
        out.append(
            "<b>Outside the model's range</b>: the load pressure exceeds the supply pressure "
            f"(max |p_L| / P_s > 1), where the valve flow law no longer holds, in: {runs}. "
            "Their numbers are not physical."
        )
    mcp = cc.mc_pressure_exceedance(study)
    if mcp:
        out.append(
            "Monte Carlo runs with |p_L| > P_s: "
            + ", ".join(f"{esc(name_of(c))} {k} of {n}" for c, (k, n) in mcp.items())
            + "."
        )
    out += _assumptions(study, ctx)
    return out


def _assumptions(study: Study, ctx: ReportContext) -> list[str]:
    names = sorted({f.params_name for f in study.folders if f.params_name})
    out = []
    for name in names:
        prov = ctx.parameter_sets.get(name, {}).get("provenance", {})
        vals = ctx.parameter_sets.get(name, {}).get("values", {})
        txt = f"All numbers are for the <b>{esc(name)}</b> parameter set"
        if "i_max" in prov or "i_max" in vals:
            txt += (
                f"; the valve current limit i_max = {fmt(vals.get('i_max'))} A sets the spool "
                f"travel and valve capacity, and its value is: {esc(prov.get('i_max', '?'))}"
            )
        out.append(txt + ". Another set or i_max can change the ranking.")
    mc = study.montecarlo
    if mc is not None:
        scatter = (mc.folder.manifest.get("identity") or {}).get("scatter") or {}
        params = scatter.get("params") if isinstance(scatter, dict) else None
        if isinstance(params, dict):
            fixed = [p for p in ctx.param_units if p not in params]
            if fixed:
                out.append(
                    "The Monte Carlo scatters "
                    + esc(", ".join(params))
                    + "; "
                    + esc(", ".join(fixed))
                    + " and i_max stay at their nominal values."
                )
    full = cc.full_state_present(study)
    if full:
        out.append(
            "Full-state controllers ("
            + esc(", ".join(name_of(c) for c in full))
            + ") read a signal no sensor of a car gives (the tyre deflection, the absolute "
            "body displacement) and get it exactly, which favours them; the H∞ controller "
            "and the LQG read only the suspension deflection and the body acceleration "
            "through the sensor model."
        )
    if study.linear is not None:
        out.append(
            "The margins are of the loops linearised at rest with the adaptive (learning) "
            "states frozen; they say nothing about the loop while the fuzzy systems learn."
        )
    return out


def paper_claims_table(study: Study) -> str:
    """The paper's designs as printed against the corrected designs (nominal gains)."""
    claims = cc.paper_claims(study)
    if not claims:
        return ""
    rows = []
    for c in claims:
        rows.append(
            [
                c.road,
                axis_label(c.metric),
                c.passive,
                Raw(
                    f'<span class="numcell">{esc(fmt(c.paper_value, 3))} '
                    f"({esc(fmt_pct(pct_change(c.paper_value, c.passive)))})</span>"
                ),
                Raw(
                    f'<span class="numcell">{esc(fmt(c.corrected_value, 3))} '
                    f"({esc(fmt_pct(pct_change(c.corrected_value, c.passive)))})</span>"
                ),
                f"{name_of(c.paper_controller)} → {name_of(c.corrected_controller)}",
            ]
        )
    return table(
        ["road", "metric", "passive", "paper's design", "corrected design", "pair"],
        rows,
        caption="The paper's claims: its designs as printed (paper force loop, AF2 range "
        "5-105 kg) against the corrected designs of this toolkit, nominal gains, % against "
        "passive.",
        cls="small wrap",
    )


def mass_paragraph(study: Study) -> str:
    """m' of both AF2 variants on the sine against the paper's ~50 kg (Fig. 9)."""
    ms = cc.mass_estimates(study)
    if not ms:
        return ""
    parts = []
    for m in ms:
        parts.append(
            f"{esc(name_of(m.controller))}: m' {fmt(m.mean, 3)} kg (range {fmt(m.low, 3)} to "
            f"{fmt(m.high, 3)} kg over the second half)"
        )
    true = ms[0].true_mass
    tail = f"; the plant's sprung mass is {fmt(true)} kg" if finite(true) else ""
    return (
        "<p>Mass estimate on the sine road (nominal gains): "
        + "; ".join(parts)
        + f"{tail}. The paper reports m' fluctuating about "
        f"{fmt(cc.PAPER_MASS_ESTIMATE_KG)} kg (its Fig. 9).</p>"
    )


def mass_figure_html(study: Study, figs: Figures) -> str:
    """m' against time for both AF2 variants, with the paper's 50 kg and the true mass."""
    cm = study.comparison("sine", False)
    if cm is None:
        return ""
    frames = {c: df for c, df in cm.frames.items() if "m_est" in df}
    if not frames:
        return ""
    from suspension_study.reports.study_figures import mass_estimate_figure

    true = cm.folder.params.get("m_s", math.nan)
    return figs.safe(
        lambda: mass_estimate_figure(
            frames, cc.PAPER_MASS_ESTIMATE_KG, true, "sine road, nominal gains"
        ),
        "Mass estimate m' of AF2 against time on the sine road (nominal gains), both AF2 "
        "variants, beside the paper's Fig. 9 (m' about 50 kg) and the true sprung mass.",
    )
