"""The summary's conclusions and caveats: sentences and tables from :mod:`reports.conclusions`.

The first lines answer "which is best, and how robust is it"; then how each tuned
controller got there, the unconverged tunings, where the model leaves its range, which
conclusions rest on assumptions, and the paper's claims against the corrected designs.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

from suspension_study.models import registry
from suspension_study.reports import conclusions as cc
from suspension_study.reports import phrases as ph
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
from suspension_study.reports.labels import axis_label, label
from suspension_study.reports.loader import Study, finite


def gain_specs(ctx: ReportContext) -> dict[str, list[dict[str, Any]]]:
    """Controller -> its gain specifications (name, unit, lower, upper, description)."""
    return {c: list(info.get("gains", [])) for c, info in ctx.controllers.items()}


def _mc_text(b: cc.Best) -> str:
    """``Monte Carlo mean of AF-AFC 1.64 m/s² (95 % CI 1.52 to 1.76 m/s², 8 plants)``."""
    if not ph.is_number(b.mc_mean):
        return ""
    u = ph.unit_text(b.unit)
    ci = ""
    if ph.is_number(b.mc_ci_low) and ph.is_number(b.mc_ci_high):
        ci = f"95 % CI {ph.num(b.mc_ci_low)} to {ph.quantity(b.mc_ci_high, b.unit)}, "
    return (
        f"Monte Carlo mean of {ph.label(b.controller)} {ph.num(b.mc_mean)}{' ' + u if u else ''}"
        f" ({ci}{ph.plural(b.mc_n, 'plant')})"
    )


def best_phrase(b: cc.Best) -> str:
    """The lowest of one road: ``step: AF-AFC, 1.89 m/s² (-21 % against passive; ...)`` or
    ``step: a tie of AF and AF-AFC within 0.5 %, 1.00 and 1.00 m/s² (...)`` (plain text)."""
    rank = b.ranking()
    notes = []
    if "passive" in rank.best:
        notes.append(
            "no active controller is lower than passive"
            if not rank.tie
            else "passive is in the tie: no active controller is clearly lower"
        )
    elif ph.is_number(b.passive):
        pcts = list(dict.fromkeys(ph.pct(ph.change(v, b.passive)) for v in rank.values.values()))
        span = pcts[0] if len(pcts) == 1 else f"{pcts[0]} to {pcts[-1]}"
        notes.append(f"{span} against passive")
    mc = _mc_text(b)
    if mc:
        notes.append(mc)
    tail = f" ({'; '.join(notes)})" if notes else ""
    return f"{b.road}: {ph.tie_phrase(rank, b.unit)}{tail}"


def _margin_text(ms: list[cc.LoopMargin]) -> str:
    parts = []
    for m in ms:
        loop = m.loop.replace("_", " ")
        if not ph.is_number(m.disk_margin):
            continue
        txt = f"{loop} disk margin {ph.num(m.disk_margin, 2)}"
        if m.fragile:
            txt += f" (<b>fragile</b>: {esc(m.reason)})"
        parts.append(txt)
    return ", ".join(parts)


def _robust_text(r: cc.Robustness | None, pressure: tuple[int, int] | None) -> str:
    if r is None:
        return ""
    txt = f"in the Monte Carlo {r.unstable} of {r.n} runs had an unstable linearised loop"
    txt += f" and {r.diverged} diverged" if r.diverged else ", none diverged"
    if ph.is_number(r.worst_p):
        lo, hi = r.worst_ci
        ci = f" [{ph.num(lo, 2)}, {ph.num(hi, 2)}]" if ph.is_number(lo) and ph.is_number(hi) else ""
        txt += (
            f"; its highest limit exceedance is P({esc(cc.exceedance_text(r))}) = "
            f"{ph.num(r.worst_p, 2)}{ci} on {esc(r.worst_scenario)}"
        )
    if pressure:
        txt += f"; |p_L| > P_s in {pressure[0]} of {pressure[1]} runs"
    return txt


#: Metrics of the headline answer (comfort: what the tuning minimises).
HEADLINE_METRICS: tuple[str, ...] = ("rms_body_acc", "iso2631_awk")


def headline_answer(study: Study) -> str:
    """The first lines of the summary: the lowest per road (ties named as ties) and how
    robust each of those controllers is (HTML)."""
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
    named: list[str] = []
    for metric in HEADLINE_METRICS:
        bs = by_metric.get(metric, [])
        if not bs:
            continue
        named += [c for b in bs for c in (b.tied or [b.controller]) if c not in named]
        roads = "; ".join(esc(best_phrase(b)) for b in bs)
        items.append(f"<b>Lowest {esc(label(metric))}</b>: {roads}.")
    for c in (n for n in registry.headline_order() if n in named and n != "passive"):
        how = []
        mt = _margin_text(margins.get(c, []))
        if mt:
            how.append(f"linearised at rest, its {mt}")
        rt = _robust_text(robust.get(c), pressure.get(c))
        if rt:
            how.append(rt)
        if not how:
            continue
        fragile = any(m.fragile for m in margins.get(c, []))
        r = robust.get(c)
        shaky = fragile or (r is not None and r.n and (r.unstable + r.diverged) > 0)
        verdict = "not robust" if shaky else "robust on these checks"
        items.append(f"<b>How robust is {esc(name_of(c))}: {verdict}</b>: " + "; ".join(how) + ".")
    kind = "tuned gains where the tuning wrote them" if bests[0].tuned else "nominal gains"
    return (
        '<div class="verdict answer"><p><b>Which is best, and how robust is it</b> '
        f"({esc(kind)}; best = lowest among the compared controllers, and controllers within "
        f"{100 * ph.TIE:g} % of it tie):</p><ul>"
        + "".join(f"<li>{i}</li>" for i in items)
        + "</ul></div>"
    )


def best_names(b: cc.Best) -> str:
    """``AF-AFC`` or ``AF, AF-AFC (tie)`` for the "best" column of a table."""
    if not b.tie:
        return name_of(b.controller)
    return ", ".join(name_of(c) for c in b.tied) + f" (tie within {100 * ph.TIE:g} %)"


def best_table(study: Study) -> str:
    """Best controller per road and metric (ties named as ties) with the Monte Carlo
    interval."""
    bests = cc.best_per_road(study)
    if not bests:
        return ""
    rows = []
    for b in bests:
        rows.append(
            [
                b.road,
                axis_label(b.metric),
                best_names(b),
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
        caption="Best (lowest) controller per road and metric (controllers within "
        f"{100 * ph.TIE:g} % of the lowest tie and are named together; value: the lowest), "
        "with the Monte Carlo mean of the first named on the same scenario and its 95 % "
        "bootstrap interval; runner-up: the lowest outside the tie.",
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
    negative = [
        f"{name_of(m.controller)}'s {m.loop.replace('_', ' ')}"
        for m in ms
        if m.phase_margin_deg is not None and m.phase_margin_deg < 0 and m.stable
    ]
    note = (
        f" A negative phase margin ({', '.join(negative)}) is {ph.NEGATIVE_PHASE_MARGIN}."
        if negative
        else ""
    )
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
        caption=f"Loop margins (linearised at rest, learning frozen); fragile when {rule}.{note}",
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
        if not a.success:
            parts.append("its gains were not written (not a success)")
        if a.verdict:
            parts.append(f"linearised-loop verdict: {esc(a.verdict)}")
        if parts:
            r = (study.optimize.controllers if study.optimize else {}).get(a.controller, {})
            out.append(
                f"Tuned {esc(name_of(a.controller))} ({esc(cc.tuning_brief(r))}): "
                + "; ".join(parts)
                + "."
            )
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


#: What a full-state controller reads that no sensor gives (models.sensors.UNMEASURABLE).
UNMEASURABLE_TEXT: dict[str, str] = {
    "body_disp": "the absolute body displacement",
    "tyre_defl": "the tyre deflection",
}


def full_state_caveat(study: Study) -> str:
    """Which compared controllers read a signal no sensor gives (exactly, with any sensor
    model) and which sensors the comparisons use (HTML; '' without comparisons)."""
    present = [
        c
        for c in registry.compared_names()
        if c != "passive" and any(c in cm.metrics for cm in study.comparisons)
    ]
    if not present:
        return ""
    full = [c for c in present if registry.entry(c).full_state]
    sensors = sorted({cm.sensors for cm in study.comparisons})
    other = sorted({cm.sensors for cm in study.sensor_comparisons})
    runs = (
        f"The comparisons use {ph.names(sensors, labelled=False)} sensors"
        + (" (every measured signal exact)" if sensors == ["ideal"] else "")
        + (
            f"; section 8 repeats the ISO road with {ph.names(other, labelled=False)} sensors"
            if other
            else ""
        )
        + "."
    )
    if not full:
        return f"Every compared controller reads only signals a car's sensors give. {runs}"
    groups: dict[str, list[str]] = {}
    for c in full:
        sig = [
            UNMEASURABLE_TEXT[s]
            for s in (registry.entry(c).measures or UNMEASURABLE_TEXT)
            if s in UNMEASURABLE_TEXT
        ]
        groups.setdefault(ph.names(sig, labelled=False), []).append(c)
    reads = [
        f"{ph.names(cs)} {'reads' if len(cs) == 1 else 'read'} {what}"
        for what, cs in groups.items()
    ]
    rest = [c for c in present if c not in full]
    text = (
        "Full-state controllers (marked * in the tables of section 8): "
        f"{esc(', '.join(reads))}, which no sensor of a car gives; they get it exactly with "
        "any sensor model, which favours them"
    )
    if rest:
        verb = "reads" if len(rest) == 1 else "read"
        text += f"; {esc(ph.names(rest))} {verb} only signals a car's sensors give"
    return text + f". {esc(runs)}"


def _assumptions(study: Study, ctx: ReportContext) -> list[str]:
    names = sorted({f.params_name for f in study.folders if f.params_name})
    out = []
    for name in names:
        folder = next(f for f in study.folders if f.params_name == name)
        vals = folder.params or ctx.parameter_sets.get(name, {}).get("values", {})
        prov = (folder.manifest.get("settings") or {}).get("provenance") or ctx.parameter_sets.get(
            name, {}
        ).get("provenance", {})
        txt = f"All numbers are for the <b>{esc(name)}</b> parameter set"
        if ph.is_number(vals.get("i_max")):
            source = prov.get("i_max") or "not recorded"
            txt += (
                f"; the valve current limit i_max = {ph.quantity(vals['i_max'], 'A')} sets the "
                f"spool travel and valve capacity, and its value is: {esc(source)}"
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
    fs = full_state_caveat(study)
    if fs:
        out.append(fs)
    if study.linear is not None:
        out.append(
            "The margins are of the loops linearised at rest with the adaptive (learning) "
            "states frozen; they say nothing about the loop while the fuzzy systems learn."
        )
    return out


def paper_claims_table(study: Study) -> str:
    """The paper's designs as printed against this toolkit's redesigns (nominal gains)."""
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
        ["road", "metric", "passive", "paper's design", "toolkit's redesign (untuned)", "pair"],
        rows,
        caption="The paper's claims: its designs as printed (paper force loop, AF2 range "
        "5-105 kg) against this toolkit's redesign of them (a compensated force loop, AF2 as "
        "a mass estimator), both with nominal gains, % against passive. The redesign is "
        "compared with tuned rivals only after its own tuning (section 5 and the fronts of "
        "section 6), where it meets the same limits.",
        cls="small wrap",
    )


def mass_paragraph(study: Study) -> str:
    """m' of both AF2 variants on the sine against the paper's ~50 kg (Fig. 9)."""
    ms = cc.mass_estimates(study)
    if not ms:
        return ""
    parts = []
    for m in ms:
        txt = f"{esc(name_of(m.controller))}: m' " + esc(cc.mass_text(m))
        parts.append(txt)
    true = ms[0].true_mass
    tail = f"; the plant's sprung mass is {ph.quantity(true, 'kg')}" if finite(true) else ""
    return (
        "<p>Mass estimate on the sine road (nominal gains): "
        + "; ".join(parts)
        + f"{tail}. The paper reports m' fluctuating about "
        f"{cc.PAPER_MASS_ESTIMATE_KG:g} kg (its Fig. 9).</p>"
    )


def mass_figure_html(study: Study, figs: Figures) -> str:
    """m' against time for both AF2 variants, with the paper's 50 kg and the true mass."""
    cm = study.comparison("sine", False)
    if cm is None:
        return ""
    frames = {c: df for c, df in cm.frames.items() if "m_est" in df}
    if not frames:
        return ""
    from suspension_study.reports.figures import mass_estimate_figure

    true = cm.folder.params.get("m_s", math.nan)
    return figs.safe(
        lambda: mass_estimate_figure(
            frames, cc.PAPER_MASS_ESTIMATE_KG, true, "sine road, nominal gains"
        ),
        "Mass estimate m' of AF2 against time on the sine road (nominal gains), both AF2 "
        "variants, beside the paper's Fig. 9 (m' about 50 kg) and the true sprung mass.",
    )
