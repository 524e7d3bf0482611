"""Report section 5: gain tuning (results, convergence, robust design, Pareto)."""

from __future__ import annotations

from suspension_study.optimizers.result import outcome_text
from suspension_study.reports import conclusions as cc
from suspension_study.reports.html.common import (
    Figures,
    Raw,
    ReportContext,
    esc,
    fmt_pct,
    name_of,
    pct_change,
    table,
)
from suspension_study.reports.html.summary_conclusions import gain_specs
from suspension_study.reports.loader import Study
from suspension_study.reports.tuning_figures import (
    convergence_figure,
    front_scatter_figure,
)


def _optimisation(study: Study, ctx: ReportContext, figs: Figures) -> str:
    opt = study.optimize
    if opt is None:
        return ""
    out = [_outcome_table(opt)]
    words = [
        f"<li><b>{esc(name_of(c))}</b>: {esc(outcome_text(r))}.</li>"
        for c, r in opt.controllers.items()
    ]
    if words:
        out.append('<ul class="findings">' + "".join(words) + "</ul>")
    out.append(_margin_plants_table(opt))
    specs = gain_specs(ctx)
    for c, r in opt.controllers.items():
        out.append(_gains_table(opt, c, r, {g["name"]: g for g in specs.get(c, [])}))
        out.append(_scenario_table(c, r))
    out.append(_figures(opt, figs))
    return "".join(out)


def _outcome_table(opt) -> str:
    """Status, iterations, costs, feasibility and linear stability per controller."""
    rows = []
    for c, r in opt.controllers.items():
        stab = (r.get("stability") or {}).get("stable")
        rows.append(
            [
                name_of(c),
                r.get("status"),
                "yes" if r.get("success") else "no",
                r.get("iterations"),
                r.get("wall_s"),
                r.get("cost_initial"),
                r.get("cost_final"),
                "yes" if r.get("feasible_final") else "no",
                "-" if stab is None else ("yes" if stab else "no"),
                r.get("message", "") or "",
            ]
        )
    return table(
        [
            "controller",
            "Ipopt status",
            "success",
            "iter.",
            "wall [s]",
            "cost before",
            "cost after",
            "feasible",
            "lin. stable",
            "message",
        ],
        rows,
        caption="Tuning outcome per controller (cost 1 = passive). Gains of controllers "
        "whose tuning did not succeed are not written to gains.toml.",
        cls="wrap small",
    )


def _margin_plants_table(opt) -> str:
    """The tuned loops' verdicts at the margin plants ('' when the tuning had none)."""
    mrows = []
    for c, r in opt.controllers.items():
        mp = (r.get("stability") or {}).get("margin_plants")
        if not mp:
            continue
        v = mp.get("verdicts", {})
        mrows.append(
            [
                name_of(c),
                mp.get("m"),
                v.get("robust"),
                v.get("fragile"),
                v.get("unstable"),
                v.get("worst_disk_margin"),
                v.get("worst_min_damping"),
            ]
        )
    if not mrows:
        return ""
    return table(
        [
            "controller",
            "plants",
            "robust",
            "fragile",
            "unstable",
            "worst disk margin",
            "worst damping ratio",
        ],
        mrows,
        caption="The tuned loops at the scattered plants where the tuning held the margin "
        "and damping constraints (python-control margins on a fine grid; fragile: below "
        "the limits). The Monte Carlo (section 8) checks other samples.",
        cls="small",
    )


def _gains_table(opt, c: str, r: dict, spec: dict) -> str:
    """Controller ``c``'s tuned gains: bounds, start, result, change, whether at a bound."""
    tuned = set(r.get("decisions") or [])
    start, final = r.get("start_gains") or {}, r.get("gains") or {}
    written = opt.tuned_gains(c)
    grows = []
    for g in final:
        sp = spec.get(g, {})
        lo, hi = sp.get("lower"), sp.get("upper")
        flag = ""
        if g in tuned:
            if cc.near_bound(final.get(g), lo):
                flag = "lower"
            elif cc.near_bound(final.get(g), hi):
                flag = "upper"
        if g not in tuned:
            continue
        grows.append(
            [
                g,
                sp.get("unit", "") or "",
                lo,
                hi,
                start.get(g),
                final.get(g),
                fmt_pct(pct_change(final.get(g), start.get(g))),
                Raw(f'<span class="err">AT {flag.upper()}</span>') if flag else "no",
            ]
        )
    fixed = [g for g in final if g not in tuned]
    verdict = "written to gains.toml" if written is not None else "not written (not a success)"
    return table(
        [
            "gain",
            "unit",
            "lower",
            "upper",
            "start (nominal)",
            "result",
            "change",
            "at bound",
        ],
        grows,
        caption=f"{name_of(c)} tuned gains ({verdict}); bounds of the tuning; at bound: "
        f"within {100 * cc.BOUND_TOL:g} % of a bound."
        + (f" Fixed (not tuned): {', '.join(fixed)}." if fixed else ""),
        cls="gains small",
    )


def _scenario_table(c: str, r: dict) -> str:
    """Controller ``c``'s RMS body acceleration per tuning scenario ('' without metrics)."""
    srows = []
    for s, m in (r.get("metrics") or {}).items():
        if "error" in m:
            srows.append([s, Raw(f'<span class="err">{esc(m["error"])}</span>'), "", "", ""])
            continue
        srows.append(
            [
                s,
                m.get("passive", {}).get("rms_body_acc"),
                m.get("before", {}).get("rms_body_acc"),
                m.get("after", {}).get("rms_body_acc"),
                m.get("after", {}).get("peak_susp_defl"),
            ]
        )
    if not srows:
        return ""
    return table(
        [
            "scenario",
            "passive RMS a [m/s²]",
            "before [m/s²]",
            "after [m/s²]",
            "peak travel after [m]",
        ],
        srows,
        caption=f"{name_of(c)}: RMS body acceleration per tuning scenario.",
        cls="small",
    )


def _figures(opt, figs: Figures) -> str:
    """The tuning's Pareto front (when computed) and Ipopt's convergence."""
    out = []
    if opt.pareto is not None and not opt.pareto.empty:
        out.append(
            figs.safe(lambda: front_scatter_figure(opt.pareto), "Pareto front of the tuning.")
        )
    else:
        out.append(
            "<p>No Pareto front was computed (no pareto.csv in the optimisation folder).</p>"
        )
    hist = opt.history
    if hist is not None and not hist.empty:
        out.append(
            figs.safe(
                lambda: convergence_figure(hist),
                "Ipopt convergence: cost (1 = passive) and constraint violation per iteration.",
            )
        )
    else:
        out.append("<p>No iteration history was recorded (history.csv is empty).</p>")
    return "".join(out)
