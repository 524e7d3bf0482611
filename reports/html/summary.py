"""Report section 1: the summary (headline table and generated findings)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
from suspension_study.models import registry
from suspension_study.reports import conclusions as cc
from suspension_study.reports.html import conclusions as hc
from suspension_study.reports.html.common import (
    SECTIONS,
    SHORT_LABELS,
    Figures,
    Raw,
    ReportContext,
    _rel,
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
from suspension_study.reports.study_figures import (
    headline_figure,
)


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
        findings += _summary_sentences(study, comps, tuned_run)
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
    else:
        out.append("<p>No comparison results were found, so there is no headline table.</p>")
    tuning = _tuning_sentences(study, bool(comps) and tuned_run)
    if tuning:
        findings.append(" ".join(tuning))
    lin = _linear_sentences(study)
    if lin:
        findings.append(" ".join(lin))
    mc = _mc_html(study)
    if mc:
        findings.append(mc)
    for text in (cc.sensor_finding(study), cc.power_finding(study)):
        if text:
            findings.append(esc(text))
    gap = hc.full_state_finding(study)
    if gap:
        findings.append(gap)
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


def _summary_sentences(study: Study, comps: list[Comparison], tuned_run: bool) -> list[str]:
    out = []
    for cm in comps:
        m = cm.metrics
        vals = {c: v["rms_body_acc"] for c, v in m.items() if finite(v.get("rms_body_acc"))}
        if not vals:
            continue
        road = road_label(cm.road)
        passive = vals.get("passive")
        s = ""
        if "af-afc" in vals:
            rel = [
                r
                for r in (
                    _rel(vals["af-afc"], passive, "passive") if passive else "",
                    _rel(vals["af-afc"], vals["lqr"], "LQR") if "lqr" in vals else "",
                )
                if r
            ]
            s = (
                f"On the {esc(road)}, AF-AFC's RMS body acceleration is "
                f"{fmt(vals['af-afc'], 3)} m/s²"
            )
            s += (", " + " and ".join(rel)) if rel else ""
            s += "."
        best = min(vals, key=lambda c: vals[c])
        if best == "passive":
            s += (
                f" The lowest is passive's ({fmt(vals[best], 3)} m/s²): no active controller "
                "improves on it here."
            )
        elif passive and best != "af-afc":
            s += (
                f" The lowest is {esc(name_of(best))}'s, {fmt(vals[best], 3)} m/s² "
                f"({fmt_pct(pct_change(vals[best], passive))} against passive)."
            )
        elif best == "af-afc":
            s += " That is the lowest of the controllers compared."
        defl = {c: v.get("peak_susp_defl") for c, v in m.items()}
        if finite(defl.get("af-afc")) and finite(defl.get("passive")):
            s += (
                f" AF-AFC's peak suspension deflection is {fmt(1000 * defl['af-afc'], 3)} mm "
                f"against passive's {fmt(1000 * defl['passive'], 3)} mm"
            )
            lift = m.get("af-afc", {}).get("max_dyn_tyre_load_ratio")
            lift_p = m.get("passive", {}).get("max_dyn_tyre_load_ratio")
            if finite(lift):
                s += f"; its largest dynamic tyre load is {fmt(100 * lift, 3)} % of the static load"
                s += " (the tyre lifts off)" if lift >= 1 else ""
                s += f" against passive's {fmt(100 * lift_p, 3)} %" if finite(lift_p) else ""
            s += "."
        out.append(s.strip())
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
    opt = study.optimize
    if opt is None:
        return []
    ok, failed = [], []
    for c, r in opt.controllers.items():
        a, b = r.get("cost_initial"), r.get("cost_final")
        costs = f"{a:.3f} to {b:.3f}" if finite(a) and finite(b) else "costs not recorded"
        if r.get("success"):
            ok.append(f"{esc(name_of(c))} ({costs})")
        else:
            why = r.get("message") or "no reason recorded"
            failed.append(f"{esc(name_of(c))} ({esc(r.get('status'))}: {esc(why)})")
    out = []
    cost = opt.result.get("config", {}).get("cost", "the cost")
    if ok:
        out.append(
            f"Tuning of {esc(cost)} (relative to passive, 1 = passive) succeeded for "
            + ", ".join(ok)
            + "."
        )
    if failed:
        tail = ", so their numbers above are for the nominal (untuned) gains" if tuned_run else ""
        out.append("Tuning did not succeed for " + "; ".join(failed) + tail + ".")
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
    intro = f"Monte Carlo over {fmt(n)} sampled plants" + (
        f" ({esc(run.get('sampler'))} sampling, seed {esc(run.get('seed'))})" if run else ""
    )
    intro += ": AF-AFC's RMS body acceleration against the other controllers on the same samples"
    items = []
    better = worse = counted = 0
    for s in _mc_scenarios(study):
        parts = []
        for ref in ("passive", "lqr"):
            p = _pair(summ, s, "af-afc", ref, "rms_body_acc")
            if p is None and mc.samples is not None:
                p = _paired_from_samples(mc.samples, s, "af-afc", ref, "rms_body_acc")
            if p is None or not finite(p.get("win_rate")):
                continue
            txt = f"lower than {esc(name_of(ref))}'s in {100 * p['win_rate']:.0f} % of the samples"
            lo, hi = p.get("diff_ci_low"), p.get("diff_ci_high")
            if finite(p.get("mean_diff")):
                txt += f" (mean difference {float(p['mean_diff']):+.3g} m/s²"
                txt += f", 95 % CI {fmt(lo, 3)} to {fmt(hi, 3)})" if finite(lo) else ")"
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
    if counted:
        verdict = (
            "With 95 % confidence AF-AFC lowers the mean RMS body acceleration against passive "
            f"on {better} of the {counted} scenarios"
        )
        verdict += f" and raises it on {worse}." if worse else "."
        closing.append(verdict)
    worst = _worst_exceedance(summ, "af-afc")
    if worst is not None:
        s, name, e = worst
        ref = summ["groups"].get("passive", {}).get(s, {}).get("exceedance", {}).get(name, {})
        txt = (
            f"AF-AFC's highest probability of exceeding a limit is {fmt(e['p'], 2)}, "
            f"for {esc(condition_text(e, name))} on the {esc(s)} scenario"
        )
        txt += f" (passive: {fmt(ref['p'], 2)})." if finite(ref.get("p")) else "."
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
