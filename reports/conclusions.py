"""Conclusions and caveats of a study, computed from its result files (plain data).

Every function takes a :class:`reports.loader.Study` and returns plain records; the report's
summary (:mod:`reports.html.conclusions`) and ``study results`` (:mod:`reports.results_md`)
turn them into sentences and tables. Nothing here is typed by hand: a verdict changes
when the numbers do.

Rules (module constants, stated in the report):

- best: the lowest value of a metric among the compared controllers (registry
  ``compared``; the paper's reproductions are judged separately in :func:`paper_claims`);
- fragile: a loop whose disk margin is below :data:`DISK_FRAGILE` (or below the thresholds
  a tuning wrote into result.json, when present);
- at a bound: a tuned gain within :data:`BOUND_TOL` (relative) of its lower or upper bound;
- effectively off: a tuned gain below :data:`OFF_RATIO` of its nominal value (a loop
  whose output scale was driven to almost zero);
- outside the model's range: ``max_pressure_ratio`` > 1, a load pressure beyond the supply
  pressure, which the valve flow law does not describe;
- as good: an implementable controller (reads only signals a sensor gives, not passive) whose
  value is within :data:`AS_GOOD_TOL` (relative) of the best full-state controller's.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from suspension_study.models import registry
from suspension_study.reports.loader import Study, finite

#: Disk margin below which a loop is called fragile (skew 0: 0.3 is about 2.7 dB and 17 deg).
DISK_FRAGILE: float = 0.3
#: Relative distance to a tuning bound that counts as "at the bound".
BOUND_TOL: float = 0.01
#: A tuned gain below this fraction of its nominal value switches its loop effectively off.
OFF_RATIO: float = 0.05
#: Metrics the "best" verdict is given for (comfort, travel, road holding).
BEST_METRICS: tuple[str, ...] = (
    "rms_body_acc",
    "iso2631_awk",
    "peak_susp_defl",
    "max_dyn_tyre_load_ratio",
)
#: Ipopt statuses that count as converged.
CONVERGED: frozenset[str] = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})
#: An implementable controller within this fraction of the best full-state one is "as good".
AS_GOOD_TOL: float = 0.02
#: Metrics the full-state against implementable comparison is made on.
GAP_METRICS: tuple[str, ...] = ("rms_body_acc", "iso2631_awk")
#: m' the paper reports on the sine road (Fig. 9: fluctuating about 50 kg), kg.
PAPER_MASS_ESTIMATE_KG: float = 50.0


@dataclass
class Best:
    """The best controller on one road for one metric.

    Attributes
    ----------
    road, metric, controller : str
    value, passive : float
        The metric of the best controller and of passive in the comparison run (SI units).
    change_pct : float
        Against passive, %.
    tuned : bool
        Whether the comparison used tuned gains.
    mc_mean, mc_ci_low, mc_ci_high : float
        Mean over the Monte Carlo plants on the same scenario with its 95 % interval (NaN
        without a Monte Carlo result for the road).
    mc_n : int
    runner_up : str
        Second-lowest controller ('' when only one).
    """

    road: str
    metric: str
    controller: str
    value: float
    passive: float
    change_pct: float
    tuned: bool
    mc_mean: float = math.nan
    mc_ci_low: float = math.nan
    mc_ci_high: float = math.nan
    mc_n: int = 0
    runner_up: str = ""


@dataclass
class LoopMargin:
    """Margins of one loop of one controller, with the fragile flag."""

    controller: str
    loop: str
    disk_margin: float
    gain_margin_db: float | None
    phase_margin_deg: float | None
    stable: bool
    fragile: bool
    reason: str = ""


@dataclass
class Robustness:
    """Monte Carlo robustness of one controller (all scenarios pooled)."""

    controller: str
    n: int
    unstable: int
    diverged: int
    worst_exceedance: str = ""
    worst_p: float = math.nan
    worst_ci: tuple[float, float] = (math.nan, math.nan)
    worst_scenario: str = ""
    worst_limit: float = math.nan


@dataclass
class Achievement:
    """How a tuned controller reached its cost: gains at bounds, loops switched off."""

    controller: str
    status: str
    converged: bool
    success: bool
    cost_initial: float
    cost_final: float
    at_bounds: list[tuple[str, float, str]] = field(default_factory=list)  # gain, value, which
    off: list[tuple[str, float, float, str]] = field(default_factory=list)  # gain, value, nom, what
    verdict: str = ""


@dataclass
class Validity:
    """A run outside the model's range of validity."""

    controller: str
    road: str
    tuned: bool
    what: str
    value: float


@dataclass
class PaperClaim:
    """The paper's design as printed against the corrected design, nominal gains."""

    road: str
    metric: str
    paper_controller: str
    paper_value: float
    corrected_controller: str
    corrected_value: float
    passive: float


@dataclass
class MassEstimate:
    """m' of an AF2 variant on a road, over the second half of the run, kg."""

    controller: str
    road: str
    mean: float
    low: float
    high: float
    true_mass: float


# ------------------------------------------------------------------------------ best


def headline_comparisons(study: Study) -> tuple[list, bool]:
    """Tuned comparisons where there are any, else the nominal ones (and which)."""
    tuned = [c for c in study.comparisons if c.tuned]
    if tuned:
        return tuned, True
    return [c for c in study.comparisons if not c.tuned], False


def _compared(names: Iterable[str]) -> list[str]:
    keep = set(registry.compared_names())
    return [n for n in names if n in keep]


def _mc_metric(study: Study, controller: str, scenario: str, metric: str) -> dict[str, Any]:
    mc = study.montecarlo
    if mc is None:
        return {}
    g = mc.summary.get("groups", {}).get(controller, {}).get(scenario, {})
    return dict(g.get("metrics", {}).get(metric, {}) or {})


def best_per_road(study: Study, metrics: tuple[str, ...] = BEST_METRICS) -> list[Best]:
    """The lowest value of each metric on each road of the headline comparisons."""
    comps, tuned = headline_comparisons(study)
    out = []
    for cm in comps:
        for metric in metrics:
            vals = {
                c: float(v[metric])
                for c, v in cm.metrics.items()
                if c in _compared(cm.metrics) and finite(v.get(metric))
            }
            if not vals:
                continue
            order = sorted(vals, key=lambda c: vals[c])
            best = order[0]
            passive = vals.get("passive", math.nan)
            change = (
                100 * (vals[best] - passive) / passive if finite(passive) and passive else math.nan
            )
            mcm = _mc_metric(study, best, cm.road_name, metric)
            out.append(
                Best(
                    cm.road_name,
                    metric,
                    best,
                    vals[best],
                    passive,
                    change,
                    tuned,
                    float(mcm.get("mean", math.nan)),
                    float(mcm.get("mean_ci_low", math.nan)),
                    float(mcm.get("mean_ci_high", math.nan)),
                    int(mcm.get("n", 0) or 0),
                    order[1] if len(order) > 1 else "",
                )
            )
    return out


# ------------------------------------------------------------------------------ margins


def margin_thresholds(study: Study) -> dict[str, float]:
    """Fragility thresholds: result.json's when the tuning wrote them, else disk 0.3."""
    out = {"disk_margin": DISK_FRAGILE}
    opt = study.optimize
    if opt is not None:
        for src in (opt.result, opt.result.get("config", {}) or {}):
            for key in ("margin_thresholds", "thresholds", "margins"):
                th = src.get(key)
                if isinstance(th, Mapping):
                    for k in ("disk_margin", "gain_margin_db", "phase_margin_deg"):
                        if finite(th.get(k)):
                            out[k] = float(th[k])
    return out


def _fragile(m: Mapping[str, Any], th: Mapping[str, float]) -> tuple[bool, str]:
    reasons = []
    dm = m.get("disk_margin")
    if finite(dm) and dm < th["disk_margin"]:
        reasons.append(f"disk margin {dm:.3g} < {th['disk_margin']:g}")
    for key, unit in (("gain_margin_db", "dB"), ("phase_margin_deg", "deg")):
        v = m.get(key)
        if key in th and finite(v) and v < th[key]:
            reasons.append(f"{key.split('_margin')[0]} margin {v:.3g} {unit} < {th[key]:g} {unit}")
    if m.get("closed_loop_stable") is False:
        reasons.insert(0, "closed loop unstable")
    return bool(reasons), "; ".join(reasons)


def loop_margins(study: Study) -> list[LoopMargin]:
    """Margins of every loop in the linear analysis (else result.json's), fragile flagged."""
    th = margin_thresholds(study)
    out = []
    lin = study.linear
    if lin is not None:
        for c, v in lin.margins.items():
            if c == "meta" or not isinstance(v, dict):
                continue
            for loop, m in (v.get("loops") or {}).items():
                fragile, why = _fragile(m, th)
                out.append(
                    LoopMargin(
                        c,
                        loop,
                        float(m.get("disk_margin", math.nan)),
                        m.get("gain_margin_db"),
                        m.get("phase_margin_deg"),
                        bool(m.get("closed_loop_stable", v.get("stable"))),
                        fragile,
                        why,
                    )
                )
        return out
    opt = study.optimize
    for c, r in (opt.controllers if opt else {}).items():
        s = r.get("stability") or {}
        if not finite(s.get("disk_margin")):
            continue
        m = {**s, "closed_loop_stable": s.get("stable")}
        fragile, why = _fragile(m, th)
        out.append(
            LoopMargin(
                c,
                "worst loop",
                float(s["disk_margin"]),
                s.get("gain_margin_db"),
                s.get("phase_margin_deg"),
                bool(s.get("stable")),
                fragile,
                why,
            )
        )
    return out


# ------------------------------------------------------------------------------ Monte Carlo


def robustness(study: Study) -> list[Robustness]:
    """Per controller: Monte Carlo runs, unstable and diverged counts, worst exceedance."""
    mc = study.montecarlo
    if mc is None:
        return []
    out = []
    for c, per in (mc.summary.get("groups", {}) or {}).items():
        n = sum(int(g.get("n", 0)) for g in per.values())
        st = [g.get("status", {}) for g in per.values()]
        r = Robustness(
            c,
            n,
            sum(int(s.get("unstable", 0)) for s in st),
            sum(int(s.get("diverged", 0)) + int(s.get("failed", 0)) for s in st),
        )
        for scen, g in per.items():
            for name, e in (g.get("exceedance") or {}).items():
                if finite(e.get("p")) and not (e["p"] <= r.worst_p):
                    r.worst_p = float(e["p"])
                    r.worst_ci = (
                        float(e.get("ci_low", math.nan)),
                        float(e.get("ci_high", math.nan)),
                    )
                    r.worst_exceedance = str(e.get("metric") or name)
                    r.worst_scenario = str(scen)
                    r.worst_limit = float(e.get("limit", math.nan))
        out.append(r)
    return out


# ------------------------------------------------------------------------------ tuning


def exceedance_text(r: Robustness) -> str:
    """'peak susp. travel > 0.08 m' for the worst exceedance of ``r``."""
    from suspension_study.reports.labels import label, unit_of

    if not finite(r.worst_limit):
        return label(r.worst_exceedance)
    unit = unit_of(r.worst_exceedance)
    return f"{label(r.worst_exceedance)} > {r.worst_limit:.3g} {unit}".strip()


def _bounds(specs: list[Mapping[str, Any]]) -> dict[str, tuple[float, float, str]]:
    return {
        s["name"]: (
            float(s.get("lower", math.nan)),
            float(s.get("upper", math.nan)),
            s.get("description", ""),
        )
        for s in specs
    }


def near_bound(v: Any, bound: Any) -> bool:
    """Whether ``v`` is within :data:`BOUND_TOL` (relative) of ``bound``."""
    if not (finite(v) and finite(bound)):
        return False
    return abs(v - bound) <= BOUND_TOL * max(abs(bound), abs(v), 1e-12)


def achievements(
    study: Study, gain_specs: Mapping[str, list[Mapping[str, Any]]]
) -> list[Achievement]:
    """How each tuning ended: status, gains at their bounds, loops switched off.

    Parameters
    ----------
    gain_specs : dict
        Controller -> list of ``{name, lower, upper, description, ...}`` (the GainSpecs).
    """
    opt = study.optimize
    if opt is None:
        return []
    out = []
    for c, r in opt.controllers.items():
        status = str(r.get("status", "?"))
        conv = r.get("converged")
        a = Achievement(
            c,
            status,
            bool(conv) if conv is not None else status in CONVERGED,
            bool(r.get("success")),
            float(r.get("cost_initial", math.nan)),
            float(r.get("cost_final", math.nan)),
        )
        # optimize writes the verdict under the controller's stability record
        v = r.get("verdict") or (r.get("stability") or {}).get("verdict")
        if isinstance(v, Mapping):
            v = v.get("text") or v.get("verdict") or v.get("summary")
        a.verdict = str(v) if v else ""
        bounds = _bounds(gain_specs.get(c, []))
        final, start = r.get("gains") or {}, r.get("start_gains") or {}
        for g in r.get("decisions") or []:
            val = final.get(g)
            if not finite(val) or g not in bounds:
                continue
            lo, hi, desc = bounds[g]
            if near_bound(val, lo):
                a.at_bounds.append((g, float(val), "lower"))
            elif near_bound(val, hi):
                a.at_bounds.append((g, float(val), "upper"))
            nom = start.get(g)
            if finite(nom) and nom > 0 and 0 <= val < OFF_RATIO * nom:
                a.off.append((g, float(val), float(nom), str(desc)))
        out.append(a)
    return out


# ------------------------------------------------------------------------------ validity


def validity(study: Study) -> list[Validity]:
    """Runs in which the load pressure left the supply-pressure range (|p_L| > P_s)."""
    out = []
    for cm in study.comparisons:
        for c, m in cm.metrics.items():
            v = m.get("max_pressure_ratio")
            if finite(v) and v > 1.0:
                out.append(Validity(c, cm.road_name, cm.tuned, "max |p_L| / P_s", float(v)))
    return out


def mc_pressure_exceedance(study: Study) -> dict[str, tuple[int, int]]:
    """Controller -> (Monte Carlo runs with |p_L| > P_s, runs), where any exceed."""
    mc = study.montecarlo
    if mc is None or mc.samples is None or "max_pressure_ratio" not in mc.samples:
        return {}
    out = {}
    for c, g in mc.samples.groupby("controller", sort=False):
        v = g["max_pressure_ratio"].to_numpy(dtype=float)
        k = int(np.sum(v > 1.0))
        if k:
            out[str(c)] = (k, int(v.size))
    return out


# ------------------------------------------------------------------------------ the paper


#: The paper's designs as printed -> the corrected designs of this toolkit.
PAPER_PAIRS: tuple[tuple[str, str], ...] = (("af-paper", "af"), ("af-afc-paper", "af-afc"))


def paper_claims(
    study: Study, metrics: tuple[str, ...] = ("rms_body_acc", "iso2631_awk")
) -> list[PaperClaim]:
    """The paper's designs against the corrected ones on every nominal comparison."""
    out = []
    for cm in study.comparisons:
        if cm.tuned:
            continue
        for paper, corrected in PAPER_PAIRS:
            a, b = cm.metrics.get(paper), cm.metrics.get(corrected)
            if not a or not b:
                continue
            for metric in metrics:
                out.append(
                    PaperClaim(
                        cm.road_name,
                        metric,
                        paper,
                        float(a.get(metric, math.nan)),
                        corrected,
                        float(b.get(metric, math.nan)),
                        float(cm.metrics.get("passive", {}).get(metric, math.nan)),
                    )
                )
    return out


def mass_estimates(
    study: Study, road: str = "sine", true_mass: float = math.nan
) -> list[MassEstimate]:
    """m' of every controller with a mass estimate (column m_est) on ``road``, nominal gains."""
    cm = study.comparison(road, False)
    if cm is None:
        return []
    if not finite(true_mass):
        params = cm.folder.params
        true_mass = float(params.get("m_s", math.nan)) if finite(params.get("m_s")) else math.nan
    out = []
    for c, df in cm.frames.items():
        if "m_est" not in df or "t" not in df:
            continue
        t = df["t"].to_numpy(dtype=float)
        m = df["m_est"].to_numpy(dtype=float)
        half = m[t >= 0.5 * (t[0] + t[-1])]
        half = half[np.isfinite(half)]
        if half.size == 0:
            continue
        out.append(
            MassEstimate(
                c, road, float(half.mean()), float(half.min()), float(half.max()), true_mass
            )
        )
    return out


# ------------------------------------------------------------------------------ power


#: Road whose power and sensor findings are reported (the one with a speed: J/km).
POWER_ROAD: str = "iso8608"
#: Comfort metric of the power figure and findings.
POWER_COMFORT: str = "iso2631_awk"


@dataclass
class PowerRow:
    """Hydraulic power of one controller on the ISO road (SI units).

    ``comfort_gain_pct`` is how much lower a_w is than passive's in the same run (%);
    ``gain_per_kW`` that gain per kW of mean power (NaN when no power is drawn); the
    ``default_*`` fields are the same run with default sensors (NaN without one).
    """

    controller: str
    full_state: bool
    mean_power: float
    peak_power: float
    energy_per_km: float
    comfort_gain_pct: float
    gain_per_kW: float
    default_mean_power: float = math.nan
    default_comfort_gain_pct: float = math.nan


def _gain_pct(m: Mapping[str, Any], ref: Mapping[str, Any], metric: str) -> float:
    v, r = m.get(metric), ref.get(metric)
    return 100.0 * (1.0 - v / r) if finite(v) and finite(r) and r > 0 else math.nan


def _full_state(cm: Any, name: str) -> bool:
    rec = cm.full_state
    if name in rec:
        return rec[name]
    return name in registry.all_names() and registry.entry(name).full_state


def power_comparison(study: Study) -> Any:
    """The comparison the power findings are read from: tuned ISO road, else nominal."""
    return study.comparison(POWER_ROAD, True) or study.comparison(POWER_ROAD, False)


def power_rows(study: Study) -> list[PowerRow]:
    """Mean and peak hydraulic power and energy per km of every compared controller."""
    cm = power_comparison(study)
    if cm is None or "passive" not in cm.metrics:
        return []
    pair = sensor_pair(study)
    other = pair[1] if pair is not None and pair[0] is cm else None
    ref = cm.metrics["passive"]
    out = []
    for c in _compared(cm.metrics):
        m = cm.metrics[c]
        if c == "passive" or not finite(m.get("mean_hydraulic_power")):
            continue
        p = float(m["mean_hydraulic_power"])
        gain = _gain_pct(m, ref, POWER_COMFORT)
        row = PowerRow(
            c,
            _full_state(cm, c),
            p,
            float(m.get("peak_hydraulic_power", math.nan)),
            float(m.get("energy_per_km", math.nan)),
            gain,
            gain / (p / 1000.0) if p > 0 and finite(gain) else math.nan,
        )
        if other is not None and c in other.metrics:
            om = other.metrics[c]
            row.default_mean_power = float(om.get("mean_hydraulic_power", math.nan))
            row.default_comfort_gain_pct = _gain_pct(
                om, other.metrics.get("passive", {}), POWER_COMFORT
            )
        out.append(row)
    return out


def power_finding(study: Study) -> str:
    """One sentence on what comfort costs in hydraulic power (plain text, '' without data)."""
    rows = [r for r in power_rows(study) if finite(r.comfort_gain_pct)]
    cm = power_comparison(study)
    if not rows or cm is None:
        return ""
    best = max(rows, key=lambda r: r.comfort_gain_pct)
    cheap = [r for r in rows if finite(r.gain_per_kW) and r.comfort_gain_pct > 0]
    kind = "tuned" if cm.tuned else "nominal"
    text = (
        f"Power on the ISO 8608 road ({kind} gains): the most comfortable, "
        f"{registry.label_of(best.controller)}, lowers a_w by {best.comfort_gain_pct:.0f} % "
        f"for a mean hydraulic power of {best.mean_power:.0f} W (peak {best.peak_power:.0f} W, "
        f"{best.energy_per_km / 1000:.3g} kJ/km)"
    )
    if cheap:
        top = max(cheap, key=lambda r: r.gain_per_kW)
        text += (
            f"; the most comfort per kW is {registry.label_of(top.controller)}'s "
            f"({top.gain_per_kW:.3g} %/kW at {top.mean_power:.0f} W)"
        )
    worse = [registry.label_of(r.controller) for r in rows if r.comfort_gain_pct <= 0]
    if worse:
        text += f"; {', '.join(worse)} draw power without improving a_w"
    return text + "."


# ------------------------------------------------------------------------------ sensors


@dataclass
class SensorEffect:
    """One controller with ideal and with default sensors: same road, gains and plant.

    ``*_change_pct`` are against passive in the same run (negative is better);
    ``disk_margins`` maps each loop to (ideal, default) disk margins; ``verdict_*`` is
    'stable', 'fragile (reason)' or 'unstable' ('' without a linear analysis).
    """

    controller: str
    full_state: bool
    rms_ideal: float
    rms_default: float
    rms_change_ideal_pct: float
    rms_change_default_pct: float
    travel_ideal: float
    travel_default: float
    disk_margins: dict[str, tuple[float, float]] = field(default_factory=dict)
    verdict_ideal: str = ""
    verdict_default: str = ""


def _controller_gains(cm: Any) -> dict[str, dict[str, Any]]:
    """The controllers' gains of a run, without the sensor entries (``sensor.*``)."""
    return {
        c: {k: v for k, v in (g or {}).items() if not str(k).startswith("sensor.")}
        for c, g in cm.gains.items()
    }


def _same_run(a: Any, b: Any) -> bool:
    """Whether two comparisons drove the same road for the same time with the same gains."""
    return (
        a.road == b.road
        and a.duration == b.duration
        and _controller_gains(a) == _controller_gains(b)
        and a.folder.params == b.folder.params
    )


def sensor_pair(study: Study) -> tuple[Any, Any] | None:
    """(ideal-sensor comparison, the same run with other sensors), or None."""
    for sc in study.sensor_comparisons:
        for cm in study.comparisons:
            if _same_run(cm, sc):
                return cm, sc
    return None


def _margins_of(study: Study, lin: Any) -> dict[str, dict[str, Any]]:
    th = margin_thresholds(study)
    out: dict[str, dict[str, Any]] = {}
    if lin is None:
        return out
    for c, v in lin.margins.items():
        if c == "meta" or not isinstance(v, dict):
            continue
        loops = {k: m for k, m in (v.get("loops") or {}).items() if isinstance(m, dict)}
        why = []
        for k, m in loops.items():
            fragile, reason = _fragile(m, th)
            if fragile:
                why.append(f"{k.replace('_', ' ')}: {reason}")
        if v.get("stable") is False:
            verdict = "unstable"
        elif why:
            verdict = "fragile (" + "; ".join(why) + ")"
        else:
            verdict = "stable"
        out[c] = {"dm": {k: float(m.get("disk_margin", math.nan)) for k, m in loops.items()}}
        out[c]["verdict"] = verdict
    return out


def sensor_effects(study: Study) -> list[SensorEffect]:
    """Comfort, travel and margins of every compared controller, ideal against default."""
    pair = sensor_pair(study)
    if pair is None:
        return []
    ideal, other = pair
    mi, md = _margins_of(study, study.linear), _margins_of(study, study.sensor_linear)
    out = []
    for c in _compared(ideal.metrics):
        a, b = ideal.metrics[c], other.metrics.get(c)
        if b is None:
            continue
        e = SensorEffect(
            c,
            _full_state(other, c),
            float(a.get("rms_body_acc", math.nan)),
            float(b.get("rms_body_acc", math.nan)),
            -_gain_pct(a, ideal.metrics.get("passive", {}), "rms_body_acc"),
            -_gain_pct(b, other.metrics.get("passive", {}), "rms_body_acc"),
            float(a.get("peak_susp_defl", math.nan)),
            float(b.get("peak_susp_defl", math.nan)),
        )
        loops = dict.fromkeys([*mi.get(c, {}).get("dm", {}), *md.get(c, {}).get("dm", {})])
        e.disk_margins = {
            k: (
                mi.get(c, {}).get("dm", {}).get(k, math.nan),
                md.get(c, {}).get("dm", {}).get(k, math.nan),
            )
            for k in loops
        }
        e.verdict_ideal = mi.get(c, {}).get("verdict", "")
        e.verdict_default = md.get(c, {}).get("verdict", "")
        out.append(e)
    return out


def sensor_finding(study: Study) -> str:
    """One sentence on what default sensors change (plain text, '' without data)."""
    effects = [e for e in sensor_effects(study) if e.controller != "passive"]
    pair = sensor_pair(study)
    if not effects or pair is None:
        return ""
    parts = []
    for e in effects:
        star = "*" if e.full_state else ""
        parts.append(
            f"{registry.label_of(e.controller)}{star} {e.rms_change_ideal_pct:+.0f} % -> "
            f"{e.rms_change_default_pct:+.0f} %"
        )
    text = (
        f"With {pair[1].sensors} sensors instead of ideal ones (ISO 8608 road, same gains and "
        "plant), the RMS body acceleration against passive changes: " + ", ".join(parts)
    )
    drops = [
        (k, e, a, b)
        for e in effects
        for k, (a, b) in e.disk_margins.items()
        if finite(a) and finite(b)
    ]
    if drops:
        k, e, a, b = min(drops, key=lambda d: d[3] - d[2])
        text += (
            f"; the largest disk-margin change is {registry.label_of(e.controller)}'s "
            f"{k.replace('_', ' ')}, {a:.3g} -> {b:.3g}"
        )
    became = [
        registry.label_of(e.controller)
        for e in effects
        if e.verdict_default and e.verdict_default != "stable" and e.verdict_ideal == "stable"
    ]
    if became:
        text += f"; no longer robust with these sensors: {', '.join(became)}"
    elif any(e.verdict_default for e in effects):
        text += "; no controller loses its stability verdict"
    if any(e.full_state for e in effects):
        text += " (* full-state: reads a signal no sensor gives, taken exact)"
    return text + "."


# ------------------------------------------------------------------ full state and estimators


@dataclass
class FullStateGap:
    """The best implementable controller against the best full-state one on one road.

    ``gap_pct`` = 100 (implementable - full-state)/full-state (negative: the implementable one
    is lower); ``verdict`` 'as good' (within :data:`AS_GOOD_TOL`), 'better' or 'worse'.
    """

    road: str
    metric: str
    tuned: bool
    full_state: str
    full_value: float
    implementable: str
    implementable_value: float
    passive: float
    gap_pct: float
    verdict: str


@dataclass
class Survival:
    """How much of a full-state controller's gain over passive its realisation keeps.

    ``realised_by`` is '' when no controller realises it (:attr:`registry.ControllerEntry
    .realises`); gains in % against passive; ``survives_pct`` = 100 realised gain / full-state
    gain (NaN when the full-state controller does not beat passive).
    """

    road: str
    metric: str
    tuned: bool
    full_state: str
    full_gain_pct: float
    realised_by: str = ""
    realised_gain_pct: float = math.nan
    survives_pct: float = math.nan


def _classes(cm: Any) -> tuple[list[str], list[str]]:
    """(full-state, implementable) active controllers of a comparison run."""
    names = [c for c in _compared(cm.metrics) if c != "passive"]
    return [c for c in names if _full_state(cm, c)], [c for c in names if not _full_state(cm, c)]


def full_state_present(study: Study) -> list[str]:
    """The compared full-state controllers that appear in the study's comparisons."""
    present = {c for cm in study.comparisons for c in cm.metrics}
    return [c for c in registry.compared_names() if c in present and registry.entry(c).full_state]


def full_state_gap(study: Study, metrics: tuple[str, ...] = GAP_METRICS) -> list[FullStateGap]:
    """Per road of the headline comparisons and metric: best implementable vs best full-state."""
    comps, tuned = headline_comparisons(study)
    out = []
    for cm in comps:
        full, impl = _classes(cm)
        for metric in metrics:
            fv = {
                c: float(cm.metrics[c][metric]) for c in full if finite(cm.metrics[c].get(metric))
            }
            iv = {
                c: float(cm.metrics[c][metric]) for c in impl if finite(cm.metrics[c].get(metric))
            }
            if not fv or not iv:
                continue
            bf, bi = min(fv, key=fv.get), min(iv, key=iv.get)
            gap = 100 * (iv[bi] - fv[bf]) / fv[bf] if fv[bf] else math.nan
            verdict = (
                "as good" if abs(gap) <= 100 * AS_GOOD_TOL else ("better" if gap < 0 else "worse")
            )
            passive = float(cm.metrics.get("passive", {}).get(metric, math.nan))
            out.append(
                FullStateGap(
                    cm.road_name, metric, tuned, bf, fv[bf], bi, iv[bi], passive, gap, verdict
                )
            )
    return out


def estimator_survival(study: Study, metric: str = "rms_body_acc") -> list[Survival]:
    """Per road and full-state controller: its gain over passive and its realisation's."""
    comps, tuned = headline_comparisons(study)
    realised = dict(registry.realisations())
    out = []
    for cm in comps:
        ref = cm.metrics.get("passive", {})
        full, _ = _classes(cm)
        for c in full:
            g_full = _gain_pct(cm.metrics[c], ref, metric)
            row = Survival(cm.road_name, metric, tuned, c, g_full)
            r = realised.get(c)
            if r is not None and r in cm.metrics:
                row.realised_by = r
                row.realised_gain_pct = _gain_pct(cm.metrics[r], ref, metric)
                if finite(g_full) and g_full > 0 and finite(row.realised_gain_pct):
                    row.survives_pct = 100 * row.realised_gain_pct / g_full
            out.append(row)
    return out


# ------------------------------------------------------------------ designed laws (H∞, LQG)


@dataclass
class HinfRow:
    """One H∞ design of the linear analysis with its checks (margins.json ``design``).

    Gammas are dimensionless; ``gamma_check`` and the response errors are relative (1);
    ``disk_margin`` maps loop -> disk margin (1); ``scatter`` is the record of the Monte
    Carlo's plants (counts) or empty.
    """

    label: str
    controller: str
    rho: float
    order: int
    gamma_opt: float
    gamma: float
    gamma_achieved: float
    gamma_discrete: float
    gamma_peak_hz: float
    gamma_check: float
    response_error_fit: float
    response_error_tustin: float
    hsv_ratio: float
    design_s: float
    disk_margin: dict[str, float] = field(default_factory=dict)
    scatter: dict[str, Any] = field(default_factory=dict)


def _hinf_row(label: str, controller: str, rec: Mapping[str, Any], dm: Mapping) -> HinfRow:
    f = {k: float(rec.get(k, math.nan)) for k in (
        "gamma_opt", "gamma", "gamma_achieved", "gamma_discrete", "gamma_peak_hz",
        "gamma_check", "response_error_fit", "response_error_tustin", "hsv_ratio", "design_s",
    )}  # fmt: skip
    return HinfRow(
        label,
        controller,
        float(rec.get("weights", {}).get("rho", math.nan)),
        int(rec.get("order", 0) or 0),
        **f,
        disk_margin={k: float(v) for k, v in dm.items() if finite(v)},
        scatter=dict(rec.get("scatter") or {}),
    )


def hinf_designs(study: Study) -> list[HinfRow]:
    """The analysed H∞ controller and the named designs, from the linear analysis."""
    lin = study.linear
    entry = lin.margins.get("hinf") if lin is not None else None
    if not isinstance(entry, dict) or not entry.get("design"):
        return []
    rec = entry["design"]
    loops = {k: v.get("disk_margin") for k, v in (entry.get("loops") or {}).items()}
    out = [_hinf_row("as analysed", "hinf", rec, loops)]
    for label, named in (rec.get("named_designs") or {}).items():
        out.append(
            _hinf_row(label, str(named.get("controller", "")), named, named.get("disk_margin", {}))
        )
    return out


def hinf_weights(study: Study) -> dict[str, float]:
    """The weights of the analysed H∞ design (empty without one)."""
    lin = study.linear
    entry = lin.margins.get("hinf") if lin is not None else None
    if not isinstance(entry, dict):
        return {}
    return dict((entry.get("design") or {}).get("weights") or {})


def lqg_filter(study: Study) -> dict[str, Any]:
    """The LQG's filter record of the linear analysis (empty without one)."""
    lin = study.linear
    entry = lin.margins.get("lqg") if lin is not None else None
    if not isinstance(entry, dict):
        return {}
    return dict(entry.get("design") or {})
