"""The README's measured tables as Markdown, from a study folder's files (``study results``).

:func:`results_markdown` renders the tables of docs/RESULTS.md from a loaded
:class:`reports.loader.Study`: the force loop, the paper's claims against the corrected
designs, the tuned results, the Monte Carlo stability and limit exceedance, and the wall
time of every step. Each number comes from a result file; the header names the study
folder, the commit and the machine of the run, so a stale table shows its age.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from suspension_study.models import registry
from suspension_study.reports import conclusions as cc
from suspension_study.reports import phrases
from suspension_study.reports.labels import axis_label
from suspension_study.reports.loader import Study, finite
from suspension_study.reports.phrases import TIE
from suspension_study.reports.power_sensor_tables import (
    FULL_STATE_NOTE,
    POWER_HEADER,
    SENSOR_HEADER,
    power_table_rows,
    sensor_table_rows,
)


def _fmt(v: Any, sig: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if finite(v):
        return f"{float(v):.{sig}g}"
    return str(v) if isinstance(v, str) else "-"


def _pct(v: float, ref: float) -> str:
    if not (finite(v) and finite(ref)) or ref == 0:
        return ""
    return f" ({100 * (v - ref) / ref:+.0f} %)"


def _cell(v: Any) -> str:
    return str(v).replace("|", "\\|").replace("\n", " ")


def md_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A GitHub Markdown table (cells escaped for '|')."""
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |"]
    lines.append("|" + "|".join("---" for _ in header) + "|")
    lines += ["| " + " | ".join(_cell(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _force_table(study: Study) -> str:
    f = study.force
    rows = []
    for sig, m in (f.metrics if f is not None else {}).items():
        if not isinstance(m, Mapping):
            continue
        rows.append(
            [
                sig,
                _fmt(m.get("rms_error"), 4),
                _fmt(100 * m["rms_error_rel"] if finite(m.get("rms_error_rel")) else None, 3),
                _fmt(m.get("peak_error"), 4),
                _fmt(1000 * m["lag"] if finite(m.get("lag")) else None, 3),
                _fmt(
                    1000 * m["max_valve_current"] if finite(m.get("max_valve_current")) else None,
                    3,
                ),
            ]
        )
    out = (
        md_table(
            [
                "signal",
                "RMS error [N]",
                "RMS error [%]",
                "peak error [N]",
                "lag [ms]",
                "max i_v [mA]",
            ],
            rows,
        )
        if rows
        else "No force-tracking result."
    )
    ms = [m for m in cc.loop_margins(study) if m.loop == "force_loop"]
    if ms:
        out += "\n\nForce-loop margins (linearised at rest, broken at the valve current):\n\n"
        out += md_table(
            ["controller", "disk margin", "gain margin [dB]", "phase margin [deg]", "fragile"],
            [
                [
                    registry.label_of(m.controller),
                    _fmt(m.disk_margin, 3),
                    _fmt(m.gain_margin_db, 3) if m.gain_margin_db is not None else "inf",
                    _fmt(m.phase_margin_deg, 3) if m.phase_margin_deg is not None else "inf",
                    f"FRAGILE ({m.reason})" if m.fragile else "no",
                ]
                for m in ms
            ],
        )
    return out


def _nominal_gains(study: Study, controller: str, names: Sequence[str]) -> str:
    for cm in study.comparisons:
        if not cm.tuned and controller in cm.gains:
            g = cm.gains[controller] or {}
            return ", ".join(f"{n} = {_fmt(g[n], 4)}" for n in names if n in g)
    return "-"


def _paper_table(study: Study) -> str:
    claims = cc.paper_claims(study)
    if not claims:
        return "No nominal comparison with the paper's designs."
    rows = [
        [
            c.road,
            axis_label(c.metric),
            _fmt(c.passive, 4),
            f"{_fmt(c.paper_value, 4)}{_pct(c.paper_value, c.passive)}",
            f"{_fmt(c.corrected_value, 4)}{_pct(c.corrected_value, c.passive)}",
            f"{registry.label_of(c.paper_controller)} / "
            f"{registry.label_of(c.corrected_controller)}",
        ]
        for c in claims
    ]
    out = md_table(
        ["road", "metric", "passive", "paper's design", "toolkit's redesign (untuned)", "pair"],
        rows,
    )
    out += "\n\nNominal force-loop gains: " + "; ".join(
        f"{registry.label_of(c)}: {_nominal_gains(study, c, ('Kp', 'Ki'))}"
        for pair in cc.PAPER_PAIRS
        for c in pair
    )
    ms = cc.mass_estimates(study)
    if ms:
        out += ".\n\nMass estimate m' on the sine road, second half (the paper reports about "
        out += f"{cc.PAPER_MASS_ESTIMATE_KG:g} kg): " + "; ".join(
            f"{registry.label_of(m.controller)} {cc.mass_text(m)}" for m in ms
        )
    return out + "."


def _tuned_table(study: Study, specs: Mapping[str, list]) -> str:
    opt = study.optimize
    if opt is None:
        return "No tuning result."
    ach = {a.controller: a for a in cc.achievements(study, specs)}
    th = cc.margin_thresholds(study)
    rows = []
    for c, r in opt.controllers.items():
        s = r.get("stability") or {}
        a = ach.get(c)
        dm = s.get("disk_margin")
        fragile = finite(dm) and dm < th["disk_margin"]
        notes = []
        if a is not None:
            if a.at_bounds:
                notes.append("at bound: " + ", ".join(f"{g} ({w})" for g, _, w in a.at_bounds))
            if a.off:
                notes.append("off: " + ", ".join(g for g, *_ in a.off))
        rows.append(
            [
                registry.label_of(c),
                r.get("status", "?"),
                cc.tuning_brief(r),
                f"{_fmt(r.get('cost_initial'), 4)} → {_fmt(r.get('cost_final'), 4)}",
                _fmt(r.get("iterations")),
                (_fmt(dm, 3) + (" FRAGILE" if fragile else "")) if finite(dm) else "-",
                (a.verdict if a and a.verdict else "-"),
                "; ".join(notes) or "-",
            ]
        )
    cost = (opt.result.get("config") or {}).get("cost", "?")
    return f"Cost: {cost} relative to passive (1 = passive).\n\n" + md_table(
        [
            "controller",
            "status",
            "outcome (start, costs)",
            "cost [1]",
            "iterations",
            "disk margin",
            "verdict",
            "gains",
        ],
        rows,
    )


def _mc_table(study: Study) -> str:
    rob = cc.robustness(study)
    if not rob:
        return "No Monte Carlo result."
    mc = study.montecarlo
    run = (mc.summary.get("run") or {}) if mc is not None else {}
    pressure = cc.mc_pressure_exceedance(study)
    rows = [
        [
            registry.label_of(r.controller),
            r.n,
            r.unstable,
            r.diverged,
            f"{pressure[r.controller][0]}" if r.controller in pressure else "0",
            (
                f"P({cc.exceedance_text(r)}) = {_fmt(r.worst_p, 2)} "
                f"[{_fmt(r.worst_ci[0], 2)}, {_fmt(r.worst_ci[1], 2)}] on {r.worst_scenario}"
            )
            if finite(r.worst_p)
            else "-",
        ]
        for r in rob
    ]
    head = (
        f"{_fmt(mc.summary.get('n_points') if mc else None)} sampled plants "
        f"({run.get('sampler', '?')} sampling, seed {run.get('seed', '?')}), all scenarios "
        "pooled.\n\n"
    )
    return head + md_table(
        [
            "controller",
            "runs",
            "unstable (linearised)",
            "diverged or failed",
            "|p_L| > P_s",
            "highest limit exceedance [95 % CI]",
        ],
        rows,
    )


def _timing_table(study: Study) -> str:
    rec = study.run_record
    if not rec:
        return "No run.json (the folder was not written by `study run`)."
    rows = [
        [s.get("name"), s.get("status"), _fmt(s.get("wall_s"), 3)] for s in rec.get("steps", [])
    ]
    rows.append(["total", "", _fmt(rec.get("wall_s"), 4)])
    return md_table(["step", "status", "wall time [s]"], rows)


def _best_table(study: Study) -> str:
    bests = cc.best_per_road(study)
    if not bests:
        return "No comparison."
    rows = [
        [
            b.road,
            axis_label(b.metric),
            ", ".join(registry.label_of(c) for c in b.tied) + f" (tie within {100 * TIE:g} %)"
            if b.tie
            else registry.label_of(b.controller),
            _fmt(b.value, 4),
            f"{b.change_pct:+.1f} %" if finite(b.change_pct) else "-",
            f"{_fmt(b.mc_mean, 3)} [{_fmt(b.mc_ci_low, 3)}, {_fmt(b.mc_ci_high, 3)}]"
            if finite(b.mc_mean)
            else "-",
        ]
        for b in bests
    ]
    return (
        f"Best: the lowest value; controllers within {100 * TIE:g} % of it tie and are named "
        "together (value: the lowest; Monte Carlo: the first named).\n\n"
        + md_table(["road", "metric", "best", "value", "vs passive", "MC mean [95 % CI]"], rows)
    )


def _power_table(study: Study) -> str:
    rows = power_table_rows(study)
    cm = cc.power_comparison(study)
    if not rows or cm is None:
        return "No comparison on the ISO 8608 road with hydraulic power metrics."
    kind = "tuned" if cm.tuned else "nominal"
    text = (
        f"ISO 8608 road ({kind} gains, {_fmt(cm.duration)} s), ideal sensors; supply power "
        "P_s |Q_L| of the four-way valve.\n\n" + md_table(POWER_HEADER, rows)
    )
    finding = cc.power_finding(study)
    return text + (f"\n\n{finding}" if finding else "")


def _sensor_table(study: Study) -> str:
    rows = sensor_table_rows(study)
    pair = cc.sensor_pair(study)
    if not rows or pair is None:
        return (
            "No comparison with other sensors that repeats an ideal-sensor run (the "
            "`sensors-compare` step of `study run`)."
        )
    ideal, other = pair
    th = cc.margin_thresholds(study)["disk_margin"]
    text = (
        f"The same run ({ideal.road_name} road, {_fmt(ideal.duration)} s, same gains and plant) "
        f"with ideal and with `--sensors {other.sensors}` sensors (noise seed "
        f"{other.folder.arguments.get('noise_seed', 0)}); changes against passive in the same "
        f"run; disk margins with the sensors' filters and delays in the loop; fragile below "
        f"{th:g}.\n\n" + md_table(SENSOR_HEADER, rows)
    )
    if any(r[0].endswith("*") for r in rows):
        text += "\n\n\\" + FULL_STATE_NOTE  # a leading '*' would start a list
    finding = cc.sensor_finding(study)
    return text + (f"\n\n{finding}" if finding else "")


def _tradeoff_md(study: Study) -> str:
    tr = study.tradeoff
    if tr is None:
        return "No trade-off fronts (the `tradeoff` step of `study run`, or `study tradeoff`)."
    df = tr.table
    ident = tr.meta.get("identity") or {}
    cost = ident.get("cost", "iso2631_awk")
    unit = "m/s²"
    parts = []
    for text in (
        cc.tradeoff_default_finding(study),
        cc.tradeoff_front_finding(study, "rattle"),
        cc.tradeoff_front_finding(study, "road_holding"),
        cc.afc_finding(study),
    ):
        if text:
            parts.append(text)
    rows = []
    for _, r in df[df["front"].isin(("anchor", "passive", "nominal", "paper"))].iterrows():
        label = registry.label_of(r["controller"]) if r["controller"] != "passive" else "passive"
        if r["front"] in ("nominal", "paper"):
            label += " (untuned)"
        rows.append(
            [
                label,
                r["status"],
                _fmt(r["comfort"], 4),
                _fmt(r["rattle_space_use"], 3),
                _fmt(r["rms_dyn_tyre_load_ratio"], 3),
                _fmt(r["lift_off_ratio"], 3),
                r["verdict"] or "-",
            ]
        )
    table_ = md_table(
        [
            "design",
            "status",
            f"{cost} [{unit}]",
            "rattle-space use [1]",
            "RMS dyn. tyre load / static [1]",
            "tyre unloading / static [1]",
            "margins",
        ],
        rows,
    )
    counts = df[df["front"].isin(("rattle", "road_holding"))].groupby("status").size()
    tally = ", ".join(f"{int(v)} {k}" for k, v in counts.items())
    points = ident.get("points", "?")
    head = (
        f"{points} points per front on the {ident.get('scenario', '?')} road; every point: "
        f"{tally}. The designs at the default limits:\n\n"
    )
    ab = tr.ablation
    ab_md = ""
    if ab is not None and not ab.empty:
        ab_md = (
            "\n\nAFC-weight ablation (AF-AFC, H fixed, the other gains tuned at the nominal "
            "plant):\n\n"
            + md_table(
                [
                    "H [1]",
                    "plant",
                    "cost [1]",
                    f"{cost} [{unit}]",
                    "meets the limits",
                    "tuning (Ipopt)",
                    "margins",
                ],
                [
                    [
                        _fmt(r["H"], 3),
                        r["plant"],
                        _fmt(r["cost"], 4),
                        _fmt(r["comfort"], 4),
                        "yes" if r["feasible"] else "no",
                        phrases.solver_stop(r.get("ipopt_status"), r.get("iterations")),
                        r["verdict"],
                    ]
                    for _, r in ab.iterrows()
                ],
            )
        )
    return head + table_ + ab_md + ("\n\n" + " ".join(parts) if parts else "")


#: The words at the top of every file ``study results`` writes: how it knows a file as its own.
GENERATED_BY = "Generated by `study results`"


def _full_state_table(study: Study) -> str:
    rows = []
    gaps = {(g.road, g.metric): g for g in cc.full_state_gap(study)}
    for s in cc.estimator_survival(study):
        g = gaps.get((s.road, s.metric))
        rows.append(
            [
                s.road,
                f"{registry.label_of(s.full_state)}*",
                _fmt(s.full_gain_pct, 3),
                registry.label_of(s.realised_by) if s.realised_by else "none built",
                _fmt(s.realised_gain_pct, 3) if s.realised_by else "-",
                _fmt(s.survives_pct, 3),
                f"{registry.label_of(g.implementable)} ({_fmt(g.gap_pct, 3)}, {g.verdict})"
                if g
                else "-",
            ]
        )
    if not rows:
        return "No comparison with full-state and implementable controllers in this run."
    return (
        md_table(
            [
                "road",
                "full-state controller",
                "its gain over passive [%]",
                "realised with an estimator by",
                "realisation's gain [%]",
                "gain kept [%]",
                "best implementable vs best full-state [%]",
            ],
            rows,
        )
        + f"\n\nRMS body acceleration; as good = within {100 * cc.AS_GOOD_TOL:g} %. "
        + FULL_STATE_NOTE
    )


def _designs_table(study: Study) -> str:
    from suspension_study.reports.html.linear import (
        HINF_HEADER,
        hinf_caption,
        hinf_rows,
        lqg_sentence,
    )

    rows = cc.hinf_designs(study)
    out = []
    if rows:
        out.append(md_table(HINF_HEADER, hinf_rows(rows)))
        out.append(hinf_caption(cc.hinf_weights(study)))
    rec = cc.lqg_filter(study)
    if rec:
        out.append(lqg_sentence(rec))
    return "\n\n".join(out) or "No linear analysis of the H∞ controller or the LQG in this run."


def results_markdown(
    study: Study,
    gain_specs: Mapping[str, list],
    provenance: Mapping[str, Any],
) -> str:
    """docs/RESULTS.md for ``study``.

    Parameters
    ----------
    study : Study
        A loaded study folder.
    gain_specs : dict
        Controller -> gain specifications (name, unit, lower, upper, description).
    provenance : dict
        ``source``, ``command``, ``commit``, ``machine``, ``started_at``, ``generated_at``,
        ``load`` (strings; what the header states).

    Returns
    -------
    str
        The Markdown document.
    """
    p = {k: str(v) for k, v in provenance.items()}
    params = sorted({f.params_name for f in study.folders if f.params_name})
    head = [
        "# Measured results",
        "",
        f"{GENERATED_BY} from the files of one `study run`; do not edit by hand "
        "(re-run the command instead).",
        "",
        f"- run: `{p.get('command', '?')}`, started {p.get('started_at', '?')}",
        f"- commit: `{p.get('commit', 'unknown')}`",
        f"- machine: {p.get('machine', 'unknown')}; load average at the start: "
        f"{p.get('load', 'not recorded')}",
        f"- parameter set: {', '.join(params) or 'unknown'}",
        f"- generated {p.get('generated_at', '?')} from `{p.get('source', '?')}`",
        "",
    ]
    sections = [
        ("Best controller per road and metric", _best_table(study)),
        ("Force loop", _force_table(study)),
        (
            "The paper's claims: design as printed against the toolkit's redesign",
            _paper_table(study),
        ),
        ("Trade-off fronts and the AFC-weight ablation", _tradeoff_md(study)),
        ("Tuned results", _tuned_table(study, gain_specs)),
        ("Full-state against implementable controllers", _full_state_table(study)),
        ("H∞ designs and the LQG's filter", _designs_table(study)),
        ("Monte Carlo stability and limit exceedance", _mc_table(study)),
        ("Hydraulic power", _power_table(study)),
        ("Ideal against default sensors", _sensor_table(study)),
        ("Timings of the run's steps", _timing_table(study)),
    ]
    body = [f"## {t}\n\n{s}\n" for t, s in sections]
    return "\n".join(head) + "\n" + "\n".join(body)
