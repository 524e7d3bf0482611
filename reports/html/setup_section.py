"""Report section 2: the set-up (plant, parameters, controllers, scenarios, cost)."""

from __future__ import annotations

from typing import Any

from suspension_study.models import registry
from suspension_study.models.roads import road_kind
from suspension_study.reports import phrases as ph
from suspension_study.reports.html.common import (
    Figures,
    ReportContext,
    esc,
    fmt,
    name_of,
    road_label,
    table,
)
from suspension_study.reports.html.summary import _mc_scenarios
from suspension_study.reports.loader import Optimization, Study


def _used_params(study: Study) -> dict[str, Any]:
    for f in study.folders:
        if f.params:
            return {
                "name": f.params.get("name"),
                "values": {k: v for k, v in f.params.items() if k != "name"},
                "provenance": dict(f.manifest.get("settings", {}).get("provenance", {}) or {}),
                "settings": f.manifest.get("settings", {}),
            }
    return {}


def _setup(study: Study, ctx: ReportContext, figs: Figures) -> str:
    out = []
    used = _used_params(study)
    sets = ctx.parameter_sets
    names = list(ctx.param_units) or list(used.get("values", {}))
    if used or sets:
        sources: dict[str, int] = {}

        def ref(text: str) -> str:
            if not text:
                return ""
            if text not in sources:
                sources[text] = len(sources) + 1
            return f"[{sources[text]}]"

        header = ["parameter", "meaning", "unit"]
        if used:
            header.append(f"used ({used['name']})")
        header += [f"set '{s}'" for s in sets]
        header.append("source of used value")
        rows = []
        for k in names:
            row: list[Any] = [k, ctx.param_descriptions.get(k, ""), ctx.param_units.get(k, "")]
            if used:
                row.append(used["values"].get(k))
            row += [sets[s]["values"].get(k) for s in sets]
            prov = used.get("provenance", {}).get(k) if used else None
            if prov is None and sets:
                prov = next(iter(sets.values())).get("provenance", {}).get(k, "")
            row.append(ref(prov or ""))
            rows.append(row)
        out.append(
            table(
                header,
                rows,
                caption="Plant and actuator parameters (SI units); the named sets for comparison.",
                cls="params",
            )
        )
        if sources:
            out.append(
                '<ol class="sources">' + "".join(f"<li>{esc(s)}</li>" for s in sources) + "</ol>"
            )
        st = used.get("settings", {}) if used else {}
        if st:
            out.append(
                f"<p>Numerics: control period Ts = {fmt(st.get('dt'))} s (zero-order hold on the "
                f"valve current), RK4 with {fmt(st.get('substeps'))} sub-steps per period, "
                f"{'smooth' if st.get('smooth') else 'exact'} valve-flow terms, "
                f"{'JIT-compiled' if st.get('jit') else 'CasADi virtual machine'}.</p>"
            )
    out.append("<h3>Controller structure</h3>")
    out.append(_structure_text(ctx))
    if ctx.controllers:
        rows = []
        for c, info in ctx.controllers.items():
            own = [g for g in info.get("gains", []) if not g.get("derived")]
            gains = ", ".join(
                f"{g['name']} = {fmt(g['default'])} {g.get('unit', '')}".rstrip()
                + ("" if g.get("tunable", True) else " (fixed)")
                for g in own
            )
            gains += _derived_text(info.get("gains", []))
            rows.append([name_of(c), info.get("summary", ""), gains or "-"])
        out.append(
            table(
                ["controller", "structure", "nominal gains (tuned gains in section 5)"],
                rows,
                cls="wrap",
            )
        )
    out.append("<h3>Scenarios</h3>")
    out.append(_scenario_table(study))
    out.append("<h3>Cost and constraints of the tuning</h3>")
    out.append(_cost_text(study))
    return "".join(out)


def _structure_text(ctx: ReportContext) -> str:
    pi = {g["name"]: g for g in ctx.controllers.get("af-afc", {}).get("gains", [])}
    f_max = fmt(pi.get("f_max", {}).get("default"))
    i_max = fmt(pi.get("i_max", {}).get("default"))
    return (
        "<p>The AF-AFC controller has three nested loops (paper section 6):</p><ol>"
        "<li><b>Inner: PI force loop.</b> The valve current i_v follows from the error between "
        "the commanded and the measured actuator force, e_n = (f_cmd - f_a)/f_max, "
        f"u_n = Kp e_n + Ki &int;e_n dt, i_v = i_max clip(u_n, -1, 1) (f_max = {f_max} N, "
        f"i_max = {i_max} A).</li>"
        "<li><b>Intermediate: active force control (AFC).</b> The disturbance estimate "
        "Q' = f_a' - m' a' (eq. 12, measured force and body acceleration) is weighted by H and "
        "added to the force command; the estimated mass m' comes from the adaptive fuzzy "
        "system AF2.</li>"
        "<li><b>Outer: adaptive fuzzy control AF1.</b> A Takagi-Sugeno system of the body "
        "displacement error and its rate gives the target force and adapts its rules "
        "on-line.</li></ol>"
        "<p>AF is AF-AFC without the AFC loop; skyhook and LQR compute the force command from "
        "measured states; all active controllers share the PI force loop and the hydraulic "
        "actuator. Passive has no actuator.</p>"
    )


def _scenario_table(study: Study) -> str:
    rows = []
    seen = set()
    for cm in study.comparisons:
        key = road_label(cm.road)
        if key in seen:
            continue
        seen.add(key)
        rows.append(["comparison", key, fmt(cm.duration), ", ".join(cm.metrics)])
    opt = study.optimize
    if opt is not None:
        cfg = opt.result.get("config", {})
        for s in cfg.get("scenarios", []):
            road = {"name": s.get("road"), **(s.get("settings") or {})}
            rows.append(
                [
                    f"tuning '{s.get('name')}' (weight {fmt(s.get('weight', 1))})",
                    road_label(road) + (" (default settings)" if not s.get("settings") else ""),
                    fmt(cfg.get("duration")),
                    "all tuned",
                ]
            )
    if study.force is not None:
        a = study.force.folder.arguments
        rows.append(
            [
                "force tracking",
                f"sine, square and sawtooth force commands, {fmt(a.get('amplitude'))} N at "
                f"{fmt(a.get('frequency'))} Hz, flat road (metrics after {fmt(a.get('settle'))} s)",
                fmt(a.get("duration")),
                "PI force loop",
            ]
        )
    mc = study.montecarlo
    if mc is not None:
        run = mc.summary.get("run", {})
        for s in _mc_scenarios(study):
            rows.append(
                [
                    "Monte Carlo",
                    s,
                    fmt(run.get("duration_s")),
                    ", ".join(mc.summary.get("groups", {}).keys()),
                ]
            )
    if not rows:
        return "<p>No scenario results found.</p>"
    return table(["use", "road / input", "duration [s]", "controllers"], rows, cls="wrap")


def lift_off_elsewhere(study: Study) -> str:
    """Where the tyre leaves the road although the limits say "no lift-off": the limit holds
    on the random road only; on the step and the bump the tyre may leave it (plain text;
    '' when no compared run lifts off outside the random road)."""
    found = []
    for cm in study.comparisons:
        if road_kind(cm.road_name) == "random":
            continue
        off = {
            c: m["lift_off_ratio"]
            for c, m in cm.metrics.items()
            if c in registry.compared_names() and ph.is_number(m.get("lift_off_ratio"))
        }
        lifted = [c for c, v in off.items() if v >= 1]
        if lifted:
            kind = "tuned" if cm.tuned else "nominal"
            found.append(f"{ph.names(lifted)} on the {cm.road_name} ({kind} gains)")
    if not found:
        return ""
    return (
        "Lift-off is limited on the random road only (road holding); on the kerb and the bump "
        "the tuning does not limit it, and the tyre leaves the road there (tyre unloading >= "
        "the static load) for " + "; ".join(found) + "."
    )


def _derived_text(gains: list[dict[str, Any]]) -> str:
    """``; and the 182 entries of hinf.A, ...: the realisation ...`` for a controller whose
    gain vector holds a designed realisation ("" without one): the design computes its
    matrices from the gains listed, one entry at a time is of no use to a reader."""
    derived = [g["name"] for g in gains if g.get("derived")]
    if not derived:
        return ""
    groups = list(dict.fromkeys(n.split("_")[0] if "_" in n else n for n in derived))
    return (
        f"; and the {len(derived)} entries of {', '.join(groups)}: the realisation its design "
        "computes from these gains (not listed)"
    )


def _cost_text(study: Study) -> str:
    opt = study.optimize
    if opt is None:
        return "<p>No optimisation result found (see section 5).</p>"
    cfg = opt.result.get("config", {})
    lim = cfg.get("limits", {})
    kind = lim.get("kind", "passive-relative" if lim.get("travel") == "passive" else "physical")
    items = [
        f"<li>Cost: <code>{esc(cfg.get('cost'))}</code>, the weighted mean over the scenarios "
        "relative to passive (1 = passive); a scenario of weight 0 is a check only.</li>",
        f"<li>Limits: <b>{esc(kind)}</b>"
        + (
            " (vehicle data, not another controller's result).</li>"
            if kind == "physical"
            else " (the passive suspension's own peaks: kept to reproduce earlier results; "
            "not vehicle data).</li>"
        ),
    ]
    if kind == "physical":
        items += _physical_limit_items(study, lim)
    else:
        items += _relative_limit_items(lim)
    force = lim.get("force_N", lim.get("force"))
    if force is not None:
        items.append(f"<li>Peak actuator force |f_a| &le; {fmt(force)} N.</li>")
    robust = _robustness_item(opt, lim)
    if robust:
        items.append(robust)
    return "<ul>" + "".join(items) + "</ul>"


def _physical_limit_items(study: Study, lim: dict[str, Any]) -> list[str]:
    """The vehicle-data limits: rattle space, road holding, lift-off, pressure."""
    opt = study.optimize
    travel = lim.get("travel_m", lim.get("travel"))
    params = (opt.result.get("params_values") or {}) if isinstance(opt.result, dict) else {}
    rattle = params.get("rattle_space")
    space = (
        f"at most {fmt(travel)} m"
        if travel is not None
        else "within the parameter set's rattle space"
        + (
            f" ({fmt(rattle)} m, {esc(opt.result.get('rattle_space_source', ''))})"
            if rattle is not None
            else ""
        )
    )
    items = [
        f"<li>Peak suspension travel |z_s - z_u| {space} on every scenario: on the kerb and "
        "the bump a bump-stop check.</li>"
    ]
    rh = lim.get("road_holding")
    if rh:
        items.append(
            f"<li>Road holding on the random road: RMS dynamic tyre load &le; {fmt(rh, 3)} of "
            "the static load (the 3-sigma rule: the dynamic load is nearly Gaussian there, "
            "so lift-off is a 3-sigma event)"
            + (
                ", and no lift-off (peak k_t (z_u - z_r) &le; static load)"
                if lim.get("lift_off")
                else ""
            )
            + ".</li>"
        )
    lifted = lift_off_elsewhere(study)
    if lifted:
        items.append(f"<li>{esc(lifted)}</li>")
    if lim.get("pressure"):
        items.append("<li>Peak load pressure |p_L| &le; P_s.</li>")
    return items


def _relative_limit_items(lim: dict[str, Any]) -> list[str]:
    """The limits relative to passive's own peaks (travel, lift-off, the allowance)."""
    travel = lim.get("travel_m", lim.get("travel"))
    allow = lim.get("peak_allowance") or 0.0
    more = f" by more than {100 * allow:g} %" if allow else ""
    travel_txt = (
        f"no larger than passive's on each scenario{more}"
        if travel in (None, "passive")
        else f"at most {fmt(travel)} m"
    )
    items = [f"<li>Peak suspension travel {travel_txt}.</li>"]
    if lim.get("lift_off", lim.get("tyre_lift_off")):
        items.append(
            "<li>No tyre lift-off (the one-sided unloading k_t (z_u - z_r) below the static "
            f"load, or no worse than passive{more} where passive lifts off).</li>"
        )
    if allow:
        items.append(
            f"<li>The {100 * allow:g} % allowance on the peaks referenced to passive: the "
            "active hardware with its controller switched off already exceeds passive's "
            "peaks slightly, so without it no skyhook design is feasible (docs/MODEL.md "
            "sec. 11).</li>"
        )
    return items


def _robustness_item(opt: Optimization, lim: dict[str, Any]) -> str:
    """The margin and damping constraints and the plants they hold at ("" without them)."""
    dm, zeta = lim.get("disk_margin"), lim.get("min_damping")
    if not (dm or zeta):
        return ""
    where = "at the nominal plant"
    plants = [(r.get("stability") or {}).get("margin_plants") for r in opt.controllers.values()]
    mp = next((m for m in plants if m), None)
    if mp:
        where += (
            f" and at {mp['m']} plants drawn from the scatter ({esc(mp['sampler'])}, seed "
            f"{mp['seed']}, {esc(mp['scatter'])}; not the Monte Carlo's samples)"
        )
    parts = []
    if dm:
        parts.append(f"disk margin (skew 0) of the force and outer loops &ge; {fmt(dm)}")
    if zeta:
        parts.append(f"damping ratio of every closed-loop pole &ge; {fmt(zeta)}")
    return f"<li>Robustness: {' and '.join(parts)}, {where}.</li>"
