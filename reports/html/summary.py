"""Report section 1: the summary (headline table and generated findings)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pandas as pd

from suspension_study.models import registry
from suspension_study.optimizers.result import outcome_word
from suspension_study.reports import conclusions as cc
from suspension_study.reports import phrases as ph
from suspension_study.reports.figures import headline_figure
from suspension_study.reports.html import summary_conclusions as hc
from suspension_study.reports.html.common import (
    SECTIONS,
    SHORT_LABELS,
    Figures,
    Raw,
    ReportContext,
    _short_road,
    esc,
    fmt,
    fmt_pct,
    name_of,
    pct_change,
    road_label,
    table,
)
from suspension_study.reports.loader import Comparison, Study, finite


def _headline_comparisons(study: Study) -> tuple[list[Comparison], bool]:
    """The comparisons of the headline: tuned ones where present, else nominal."""
    tuned = [c for c in study.comparisons if c.tuned]
    if tuned:
        return tuned, True
    return [c for c in study.comparisons if not c.tuned], False


def _gains_kind(study: Study, controller: str, tuned_run: bool) -> tuple[str, str]:
    """('tuned' | 'nominal', reason) of a controller's numbers in a tuned/nominal run."""
    if controller == "passive":
        return "-", ""
    if not tuned_run:
        return "nominal", "comparison run without tuned gains"
    opt = study.optimize
    if opt is None:
        return "gains file", "no optimisation result to tell whether it was tuned"
    if opt.tuned_gains(controller) is not None:
        return "tuned", ""
    res = opt.controllers.get(controller)
    if res is None:
        return "nominal", "not tuned"
    why = res.get("message") or res.get("status") or "tuning failed"
    return "nominal", f"tuning failed: {res.get('status')}, {why}"


def _summary(study: Study, ctx: ReportContext, figs: Figures) -> str:
    out: list[str] = [hc.headline_answer(study)]
    findings: list[str] = []
    comps, tuned_run = _headline_comparisons(study)
    if comps:
        parts, findings = _headline(study, comps, tuned_run, figs)
        out += parts
    else:
        out.append("<p>No comparison results were found, so there is no headline table.</p>")
    findings += _other_findings(study, bool(comps) and tuned_run)
    out.append(hc.best_table(study))
    out.append(hc.full_state_table(study))
    out.append(hc.margins_table(study))
    cav = hc.caveats(study, ctx)
    if cav:
        out.append(
            '<h3>Caveats</h3><ul class="findings caveats">'
            + "".join(f"<li>{c}</li>" for c in cav)
            + "</ul>"
        )
    claims = hc.paper_claims_table(study)
    if claims:
        out.append("<h3>The paper's claims</h3>" + claims + hc.mass_paragraph(study))
        out.append(hc.mass_figure_html(study, figs))
    if findings:
        position = 2 if len(out) > 2 else len(out)
        out.insert(
            position,
            '<ul class="findings">' + "".join(f"<li>{f}</li>" for f in findings) + "</ul>",
        )
    missing = sorted({m.section for m in ctx.missing})
    if missing:
        titles = [t for sid, _, t in SECTIONS if sid in missing]
        out.append(
            "<p>Sections with missing results: "
            + esc(", ".join(titles))
            + " (see the notes in those sections).</p>"
        )
    return "".join(out)


def _headline(
    study: Study, comps: list[Comparison], tuned_run: bool, figs: Figures
) -> tuple[list[str], list[str]]:
    """The headline table (RMS a and a_w per road, % against passive) and its figure, and
    the summary's sentences about them."""
    out: list[str] = []
    controllers = [c for c in registry.headline_order() if any(c in cm.metrics for cm in comps)]
    header = ["controller", "gains"]
    for cm in comps:
        header.append(f"{_short_road(cm.road)}: RMS a / a_w [m/s²]")
    rows = []
    for c in controllers:
        kind, _ = _gains_kind(study, c, tuned_run)
        row: list[Any] = [name_of(c), kind]
        for cm in comps:
            ref = cm.metrics.get("passive", {})
            lines = []
            for metric in ("rms_body_acc", "iso2631_awk"):
                v = cm.metrics.get(c, {}).get(metric)
                if v is None:
                    lines.append("-")
                    continue
                p = pct_change(v, ref.get(metric)) if c != "passive" else float("nan")
                lines.append(f"{fmt(v)}" + (f" ({fmt_pct(p)})" if finite(p) else ""))
            row.append(
                Raw('<span class="numcell">' + "<br>".join(esc(x) for x in lines) + "</span>")
            )
        rows.append(row)
    which = "tuned gains where tuning succeeded" if tuned_run else "nominal gains"
    out.append(
        table(
            header,
            rows,
            caption=f"Headline comparison ({which}): RMS body acceleration (RMS a, upper "
            "line) and ISO 2631-1 Wk-weighted RMS a_w (lower line) in m/s², with % change "
            "against passive.",
            cls="headline",
        )
    )
    findings = _summary_sentences(study, comps, tuned_run)
    change = {
        _short_road(cm.road): {
            c: pct_change(cm.metrics[c]["rms_body_acc"], cm.metrics["passive"]["rms_body_acc"])
            for c in controllers
            if c in cm.metrics and c != "passive" and "passive" in cm.metrics
        }
        for cm in comps
    }
    if any(change.values()):
        out.append(
            figs.safe(
                lambda: headline_figure(change, "RMS body acceleration"),
                f"Change of the RMS body acceleration against passive ({which}).",
            )
        )
    return out, findings


def _other_findings(study: Study, tuned: bool) -> list[str]:
    """The summary's findings beyond the headline: tuning, linear margins, Monte Carlo,
    trade-off fronts, AFC, sensors, power and how much of a full-state result survives."""
    findings: list[str] = []
    tuning = _tuning_sentences(study, tuned)
    if tuning:
        findings.append(" ".join(tuning))
    lin = _linear_sentences(study)
    if lin:
        findings.append(" ".join(lin))
    mc = _mc_html(study)
    if mc:
        findings.append(mc)
    for text in (
        cc.tradeoff_default_finding(study),
        cc.tradeoff_front_finding(study, "rattle") if study.tradeoff is not None else "",
        cc.tradeoff_front_finding(study, "road_holding") if study.tradeoff is not None else "",
        cc.afc_finding(study),
        cc.sensor_finding(study),
        cc.power_finding(study),
    ):
        if text:
            findings.append(esc(text))
    gap = hc.full_state_finding(study)
    if gap:
        findings.append(gap)
    return findings


def subject_of(names: Iterable[str]) -> str | None:
    """The controller the summary's sentences are about: the first of the registry's
    headline order (the study's subject, AF-AFC) among ``names``, passive excepted."""
    present = set(names)
    return next((c for c in registry.headline_order() if c in present and c != "passive"), None)


def road_sentence(cm: Comparison) -> str:
    """One paragraph on one road (plain text): the subject's RMS body acceleration against
    passive and the best other controller, who is lowest (ties as ties), its travel and its
    tyre unloading; '' when the comparison has no RMS body acceleration."""
    m = cm.metrics
    compared = set(registry.compared_names())
    vals = {
        c: v["rms_body_acc"]
        for c, v in m.items()
        if c in compared and ph.is_number(v.get("rms_body_acc"))
    }
    rank = ph.lowest(vals)
    if rank is None:
        return ""
    unit = "m/s^2"
    road = road_label(cm.road)
    subject = subject_of(vals)
    passive = vals.get("passive")
    out = []
    if subject is not None:
        v = vals[subject]
        rel = []
        if passive is not None:
            rel.append(ph.relation(v, passive, "passive"))
        others = ph.lowest({c: x for c, x in vals.items() if c not in (subject, "passive")})
        if others is not None:
            rival = others.best[0]
            rel.append(ph.relation(v, vals[rival], f"the best other controller, {ph.label(rival)}"))
        out.append(
            f"On the {road}, {ph.label(subject)}'s RMS body acceleration is "
            f"{ph.quantity(v, unit)}" + (", " + " and ".join(rel) if rel else "") + "."
        )
        if subject in rank.best and not rank.tie:
            out.append("That is the lowest of the controllers compared.")
        elif subject in rank.best:
            mates = [c for c in rank.best if c != subject]
            out.append(
                f"That ties for the lowest with {ph.names(mates)} (within {100 * ph.TIE:g} %)."
            )
    if subject is None or subject not in rank.best:
        if "passive" in rank.best and not rank.tie:
            out.append(
                f"The lowest is passive's ({ph.quantity(rank.low, unit)}): no active controller "
                "improves on it here."
            )
        else:
            out.append(f"The lowest: {ph.tie_phrase(rank, unit)}.")
    if subject is not None:
        sm, pm = m.get(subject, {}), m.get("passive", {})
        if ph.is_number(sm.get("peak_susp_defl")):
            txt = (
                f"{ph.label(subject)}'s peak suspension travel is "
                f"{ph.quantity(1000 * sm['peak_susp_defl'], 'mm')}"
            )
            if ph.is_number(sm.get("rattle_space_use")):
                txt += f" ({ph.num(100 * sm['rattle_space_use'])} % of the rattle space)"
            if ph.is_number(pm.get("peak_susp_defl")):
                txt += f" against passive's {ph.quantity(1000 * pm['peak_susp_defl'], 'mm')}"
            lift = sm.get("lift_off_ratio")
            if ph.is_number(lift):
                txt += f"; its largest tyre unloading is {ph.num(100 * lift)} % of the static load"
                if lift >= 1:
                    t_off = sm.get("lift_off_time")
                    txt += " (the tyre leaves the road" + (
                        f", for {ph.quantity(t_off, 's')})" if ph.is_number(t_off) else ")"
                    )
                if ph.is_number(pm.get("lift_off_ratio")):
                    txt += f" against passive's {ph.num(100 * pm['lift_off_ratio'])} %"
            out.append(txt + ".")
    return " ".join(out)


def _summary_sentences(study: Study, comps: list[Comparison], tuned_run: bool) -> list[str]:
    out = [esc(t) for t in (road_sentence(cm) for cm in comps) if t]
    for s in cc.settling(study):
        if s.tuned == tuned_run:
            out.append(esc(cc.settling_finding(s)))
    untuned = []
    for c in registry.headline_order():
        kind, why = _gains_kind(study, c, tuned_run)
        if kind == "nominal" and why and tuned_run and any(c in cm.metrics for cm in comps):
            untuned.append(f"{esc(name_of(c))} ({esc(why)})")
    if untuned and study.optimize is None:
        out.append(
            "The numbers of these controllers are for their nominal (untuned) gains: "
            + "; ".join(untuned)
            + "."
        )
    if not tuned_run:
        out.append(
            "These numbers are for the nominal gains: no comparison with tuned gains was found."
        )
    return out


def _tuning_sentences(study: Study, tuned_run: bool = False) -> list[str]:
    """How each tuning ended, in the words of the console (:func:`cc.tuning_brief`)."""
    opt = study.optimize
    if opt is None:
        return []
    cost = opt.result.get("config", {}).get("cost", "the cost")
    parts = [f"{esc(name_of(c))} {esc(cc.tuning_brief(r))}" for c, r in opt.controllers.items()]
    out = [f"Tuning of {esc(cost)} (relative to passive, 1 = passive): " + "; ".join(parts) + "."]
    failed = [c for c, r in opt.controllers.items() if outcome_word(r) != "succeeded"]
    if failed and tuned_run:
        out.append(
            f"The numbers above of {esc(ph.names(failed))} are for their nominal (untuned) gains."
        )
    return out


def _linear_sentences(study: Study) -> list[str]:
    lin = study.linear
    if lin is None:
        return []
    stable, unstable = [], []
    for c, v in lin.margins.items():
        if c == "meta" or not isinstance(v, dict) or "stable" not in v:
            continue
        if v["stable"]:
            stable.append(esc(name_of(c)))
        else:
            unstable.append(f"{esc(name_of(c))} (largest |z| = {fmt(v.get('max_abs_pole'), 7)})")
    at = lin.margins.get("meta", {}).get("at", "the operating point")
    at = "rest (the initial state)" if at == "initial" else at
    out = []
    if stable:
        out.append(f"Linearised at {esc(at)}, the closed loop is stable for {', '.join(stable)}.")
    if unstable:
        out.append(f"It is unstable for {', '.join(unstable)}.")
    return out


def _pair(
    summary: Mapping[str, Any], scenario: str, a: str, b: str, metric: str
) -> dict[str, Any] | None:
    for p in summary.get("pairwise", []) or []:
        if (
            p.get("scenario") == scenario
            and p.get("controller") == a
            and p.get("reference") == b
            and p.get("metric") == metric
        ):
            return p
    return None


def _paired_from_samples(
    samples: pd.DataFrame, scenario: str, a: str, b: str, metric: str
) -> dict[str, Any] | None:
    """Win rate and mean difference of ``a`` against ``b`` on the same samples."""
    s = samples[samples["scenario"] == scenario]
    va = s[s["controller"] == a].set_index("sample")[metric]
    vb = s[s["controller"] == b].set_index("sample")[metric].reindex(va.index)
    ok = np.isfinite(va.to_numpy(dtype=float)) & np.isfinite(vb.to_numpy(dtype=float))
    if not ok.any():
        return None
    d = va.to_numpy(dtype=float)[ok] - vb.to_numpy(dtype=float)[ok]
    return {
        "n": int(d.size),
        "win_rate": float(np.mean(d < 0)),
        "mean_diff": float(np.mean(d)),
        "diff_ci_low": float("nan"),
        "diff_ci_high": float("nan"),
    }


def _mc_scenarios(study: Study) -> list[str]:
    mc = study.montecarlo
    if mc is None:
        return []
    if mc.samples is not None and "scenario" in mc.samples:
        return list(dict.fromkeys(mc.samples["scenario"]))
    groups = mc.summary.get("groups", {})
    first = next(iter(groups.values()), {})
    return list(first)


def _mc_findings(study: Study) -> tuple[str, list[str], list[str]] | None:
    """(intro, one item per scenario, closing sentences) of the Monte Carlo verdict."""
    mc = study.montecarlo
    if mc is None:
        return None
    summ = mc.summary
    run = summ.get("run", {})
    n = summ.get("n_points") or (mc.samples["sample"].nunique() if mc.samples is not None else None)
    subject = subject_of(summ.get("groups", {}))
    if subject is None or not ph.is_number(n):
        return None
    who = esc(name_of(subject))
    intro = f"Monte Carlo over {ph.plural(int(n), 'sampled plant')}" + (
        f" ({esc(run.get('sampler'))} sampling, seed {esc(run.get('seed'))})" if run else ""
    )
    intro += f": {who}'s RMS body acceleration against the other controllers on the same samples"
    refs = [r for r in registry.entry(subject).mc_references if r in summ.get("groups", {})]
    items = []
    better = worse = counted = 0
    for s in _mc_scenarios(study):
        parts = []
        for ref in refs:
            p = _pair(summ, s, subject, ref, "rms_body_acc")
            if p is None and mc.samples is not None:
                p = _paired_from_samples(mc.samples, s, subject, ref, "rms_body_acc")
            if p is None or not ph.is_number(p.get("win_rate")):
                continue
            txt = f"lower than {esc(name_of(ref))}'s in {100 * p['win_rate']:.0f} % of the samples"
            lo, hi = p.get("diff_ci_low"), p.get("diff_ci_high")
            if ph.is_number(p.get("mean_diff")):
                txt += f" (mean difference {ph.num(p['mean_diff'])} m/s²"
                txt += (
                    f", 95 % CI {ph.num(lo)} to {ph.quantity(hi, 'm/s^2')})"
                    if ph.is_number(lo) and ph.is_number(hi)
                    else ")"
                )
            parts.append(txt)
            if ref == "passive" and finite(hi) and finite(lo):
                counted += 1
                better += hi < 0
                worse += lo > 0
        if parts:
            items.append(f"{esc(s)}: " + "; ".join(parts) + ".")
    if not items:
        return None
    closing = []
    if counted and "passive" in refs:
        verdict = (
            f"With 95 % confidence {who} lowers the mean RMS body acceleration against passive "
            f"on {better} of the {ph.plural(counted, 'scenario')}"
        )
        verdict += f" and raises it on {worse}." if worse else "."
        closing.append(verdict)
    worst = _worst_exceedance(summ, subject)
    if worst is not None:
        s, name, e = worst
        ref = summ["groups"].get("passive", {}).get(s, {}).get("exceedance", {}).get(name, {})
        txt = (
            f"{who}'s highest probability of exceeding a limit is {ph.num(e['p'], 2)}, "
            f"for {esc(condition_text(e, name))} on the {esc(s)} scenario"
        )
        txt += f" (passive: {ph.num(ref['p'], 2)})." if ph.is_number(ref.get("p")) else "."
        closing.append(txt)
    unstable = _divergences(summ, ("unstable",))
    if unstable:
        closing.append(
            "Runs whose linearised loop was unstable (status 'unstable'): "
            + ", ".join(f"{esc(name_of(c))} {k} of {n}" for c, k, n in unstable)
            + "."
        )
    bad = _divergences(summ)
    if bad:
        closing.append(
            "Runs that diverged or failed: "
            + ", ".join(f"{esc(name_of(c))} {k} of {n}" for c, k, n in bad)
            + "."
        )
    elif summ.get("groups"):
        closing.append("No run diverged or failed.")
    return intro, items, closing


def _mc_html(study: Study) -> str:
    """The Monte Carlo verdict as a paragraph with a list (empty without results)."""
    found = _mc_findings(study)
    if found is None:
        return ""
    intro, items, closing = found
    return f"{intro}:<ul>" + "".join(f"<li>{i}</li>" for i in items) + "</ul>" + " ".join(closing)


def condition_text(e: Mapping[str, Any], name: str = "") -> str:
    """'peak susp. defl. > 0.08 m' from an exceedance record of summary.json."""
    metric = str(e.get("metric", ""))
    cond = str(e.get("condition", name))
    op = ">=" if ">=" in cond else ">"
    if not metric or not finite(e.get("limit")):
        return cond
    unit = str(e.get("unit", ""))
    unit = "" if unit in ("", "1") else " " + unit.replace("^2", "²")
    return f"{SHORT_LABELS.get(metric, metric)} {op} {fmt(e['limit'])}{unit}"


def _worst_exceedance(
    summary: Mapping[str, Any], controller: str
) -> tuple[str, str, dict[str, Any]] | None:
    best = None
    for s, g in summary.get("groups", {}).get(controller, {}).items():
        for name, e in (g.get("exceedance") or {}).items():
            if finite(e.get("p")) and (best is None or e["p"] > best[2]["p"]):
                best = (s, name, e)
    return best


def _divergences(
    summary: Mapping[str, Any], statuses: tuple[str, ...] = ("diverged", "failed")
) -> list[tuple[str, int, int]]:
    """(controller, runs with one of ``statuses``, runs) for controllers that have any."""
    out = []
    for c, per in summary.get("groups", {}).items():
        k = sum(int(g.get("status", {}).get(st, 0)) for g in per.values() for st in statuses)
        n = sum(int(g.get("n", 0)) for g in per.values())
        if k:
            out.append((c, k, n))
    return out
