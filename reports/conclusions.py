"""Conclusions and caveats of a study, computed from its result files (plain data).

Every function takes a :class:`reports.loader.Study` and returns plain records; the report's
summary (:mod:`reports.html.summary_conclusions`) and ``study results`` (:mod:`reports.results_md`)
turn them into sentences and tables. Nothing here is typed by hand: a verdict changes
when the numbers do.

Rules (module constants, stated in the report):

- best: the lowest value of a metric among the compared controllers (registry
  ``compared``; the paper's reproductions are judged separately in :func:`paper_claims`);
  every controller within :data:`reports.phrases.TIE` (0.5 %) of it ties for best;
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

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from suspension_study.models import registry
from suspension_study.models.metrics import METRIC_UNITS
from suspension_study.reports import phrases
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
    "rms_dyn_tyre_load_ratio",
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
        The lowest controller outside the tie ('' when none).
    tied : list of str
        Every controller within :data:`reports.phrases.TIE` of the lowest, lowest first
        (``controller`` is the first; one entry: a clear best).
    tied_values : list of float
        Their values, in the same order.
    unit : str
        The metric's unit (:data:`models.metrics.METRIC_UNITS`).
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
    tied: list[str] = field(default_factory=list)
    tied_values: list[float] = field(default_factory=list)
    unit: str = ""

    @property
    def tie(self) -> bool:
        """Whether another controller is within the tie tolerance of the best."""
        return len(self.tied) > 1

    def ranking(self) -> phrases.Ranking:
        """The tie at the top as a :class:`reports.phrases.Ranking` (for the sentences)."""
        tied = self.tied or [self.controller]
        values = self.tied_values or [self.value]
        return phrases.Ranking(tied, [], dict(zip(tied, values, strict=True)))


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
    worst_op: str = ">"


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
    start: float = math.nan

    @property
    def starts_true(self) -> bool:
        """Whether m' starts at the true mass and stays within :data:`reports.phrases.TIE`
        of it: on the nominal plant it has nothing to learn."""
        vals = (self.start, self.low, self.high)
        return finite(self.true_mass) and all(
            finite(v) and phrases.within(v, self.true_mass) for v in vals
        )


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
            rank = phrases.lowest(vals)
            if rank is None:
                continue
            best = rank.best[0]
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
                    rank.rest[0] if rank.rest else "",
                    list(rank.best),
                    [rank.values[c] for c in rank.best],
                    METRIC_UNITS.get(metric, ""),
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
                    r.worst_op = ">=" if ">=" in str(e.get("condition", "")) else ">"
        out.append(r)
    return out


# ------------------------------------------------------------------------------ tuning


def exceedance_text(r: Robustness) -> str:
    """'peak susp. travel > 0.08 m' for the worst exceedance of ``r``."""
    from suspension_study.reports.labels import label, unit_of

    name = label(r.worst_exceedance).split(" (")[0]
    if not finite(r.worst_limit):
        return name
    unit = unit_of(r.worst_exceedance)
    return f"{name} {r.worst_op} {phrases.num(r.worst_limit)} {unit}".strip()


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
                c,
                road,
                float(half.mean()),
                float(half.min()),
                float(half.max()),
                true_mass,
                float(m[0]) if m.size and np.isfinite(m[0]) else math.nan,
            )
        )
    return out


def mass_text(m: MassEstimate) -> str:
    """``290 kg (range 290 to 290 kg over the second half; it starts at the true ...)``."""
    txt = (
        f"{phrases.quantity(m.mean, 'kg')} (range {phrases.num(m.low)} to "
        f"{phrases.quantity(m.high, 'kg')} over the second half"
    )
    if m.starts_true:
        txt += (
            "; it starts at the true sprung mass and stays there: on the nominal plant it has "
            "nothing to learn (the Monte Carlo scatters m_s)"
        )
    elif phrases.is_number(m.start):
        txt += f"; it starts at {phrases.quantity(m.start, 'kg')}"
    return txt + ")"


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
    rank = phrases.lowest({r.controller: cm.metrics[r.controller][POWER_COMFORT] for r in rows})
    if rank is None:
        return ""
    by_name = {r.controller: r for r in rows}
    best = by_name[rank.best[0]]
    cheap = [r for r in rows if finite(r.gain_per_kW) and r.comfort_gain_pct > 0]
    kind = "tuned" if cm.tuned else "nominal"
    q = phrases.quantity
    who = (
        f"the most comfortable, {phrases.label(best.controller)},"
        if not rank.tie
        else f"{phrases.label(best.controller)} (tied for the most comfortable with "
        f"{phrases.names(rank.best[1:])}, within {100 * rank.tol:g} %)"
    )
    per_km = (
        f", {q(best.energy_per_km / 1000, 'kJ/km')}"
        if phrases.is_number(best.energy_per_km)
        else ""
    )
    peak = (
        f" (peak {q(best.peak_power, 'W')}{per_km})" if phrases.is_number(best.peak_power) else ""
    )
    text = (
        f"Power on the ISO 8608 road ({kind} gains): {who} lowers a_w by "
        f"{phrases.num(best.comfort_gain_pct, 2)} % for a mean hydraulic power of "
        f"{q(best.mean_power, 'W')}{peak}"
    )
    if cheap:
        top = max(cheap, key=lambda r: r.gain_per_kW)
        text += (
            f"; the most comfort per kW is {registry.label_of(top.controller)}'s "
            f"({phrases.quantity(top.gain_per_kW, '%/kW')} at {q(top.mean_power, 'W')})"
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
    text += "."
    cause = sensor_cause(pair[0], pair[1])
    return text + (f" {cause}" if cause else "")


def sensor_cause(ideal: Any, other: Any) -> str:
    """Where the change with sensors comes from: each kind of sensor error alone
    (``sensor_parts.json`` of the run with sensors), against the ideal run; '' without it."""
    parts = other.sensor_parts
    names = [c for c in _compared(ideal.metrics) if c != "passive" and c in other.metrics]
    if not names:
        return ""
    if not parts:
        return (
            "(The run with sensors has no sensor_parts.json: what each kind of sensor error "
            "does alone was not computed.)"
        )
    effects: dict[str, tuple[float, str]] = {}
    for part, table in parts.items():
        changes = {
            c: phrases.change(table[c]["rms_body_acc"], ideal.metrics[c]["rms_body_acc"])
            for c in names
            if c in table and phrases.is_number(table[c].get("rms_body_acc"))
        }
        changes = {c: v for c, v in changes.items() if phrases.is_number(v)}
        if changes:
            c = max(changes, key=lambda k: abs(changes[k]))
            effects[part] = (changes[c], c)
    if not effects:
        return ""
    listed = "; ".join(
        f"{part} {phrases.pct(d)} ({phrases.label(c)})" for part, (d, c) in effects.items()
    )
    text = (
        "Each kind of sensor error alone (same road, gains, plant and noise seed), the largest "
        f"change of the RMS body acceleration against the ideal run: {listed}."
    )
    tie = 100 * phrases.TIE
    noise = effects.get("noise")
    deterministic = sorted(
        ((abs(d), p) for p, (d, _) in effects.items() if p != "noise" and abs(d) > tie),
        reverse=True,
    )
    if deterministic and (noise is None or abs(noise[0]) <= tie):
        text += (
            f" The noise does nothing here (within {tie:g} %): the change comes from the "
            f"{phrases.names([p for _, p in deterministic], labelled=False)}, a deterministic "
            "detuning of the gains, not robustness to measurement noise."
        )
    elif noise is not None and abs(noise[0]) > tie:
        text += f" The noise alone changes it by up to {phrases.pct(noise[0])}."
    return text


# ------------------------------------------------------------------ trade-off fronts

#: Relative comfort difference below which two designs tie (:data:`study.tradeoff.TIE`: the
#: same value, read from the run where it is stored; the sentences' own rule,
#: :data:`reports.phrases.TIE`).
TRADEOFF_TIE: float = phrases.TIE


def tradeoff_default_finding(study: Study) -> str:
    """One sentence: the best comfort at the default limits, from the fronts' anchors."""
    tr = study.tradeoff
    if tr is None:
        return ""
    head = (tr.meta.get("headline") or {}).get("default") or {}
    comfort = head.get("comfort") or {}
    best = head.get("best") or []
    if not best or not comfort:
        return "No controller met the default limits on the fronts' random road."
    passive = tr.table[tr.table["front"] == "passive"]["comfort"]
    ref = float(passive.iloc[0]) if len(passive) else math.nan
    low = min(comfort.values())
    what = (
        f"{phrases.names(best)} tie for the best comfort"
        if len(best) > 1
        else f"{registry.label_of(best[0])} gives the best comfort"
    )
    q = phrases.quantity
    parts = [
        f"At the default limits (vehicle data: rattle space, road holding, force, pressure, "
        f"margins), {what}, a_w = {q(low, 'm/s^2')}"
        + (
            f" against passive's {q(ref, 'm/s^2')} ({phrases.pct(100 * (low / ref - 1))})"
            if finite(ref)
            else ""
        )
        + "."
    ]
    others = sorted((v, k) for k, v in comfort.items() if k not in best and finite(v))
    if others:
        parts.append(
            "Then " + "; ".join(f"{phrases.label(k)} {q(v, 'm/s^2')}" for v, k in others) + "."
        )
    tie = tr.meta.get("tie", TRADEOFF_TIE)
    if len(best) > 1:
        parts.append(f"(A tie: within {100 * tie:g} % of each other.)")
    parts.append(_implementable_text(best, comfort, tie))
    return " ".join(p for p in parts if p)


def _implementable_text(best: list[str], comfort: Mapping[str, float], tie: float) -> str:
    """Whether the best comfort needs a signal no sensor gives: the best implementable
    design against it ('' when a best one is implementable)."""
    known = [c for c in comfort if c in registry.all_names()]
    full = [c for c in best if c in known and registry.entry(c).full_state]
    if not full or len(full) < len(best):
        return ""
    impl = {c: v for c, v in comfort.items() if c in known and not registry.entry(c).full_state}
    if not impl:
        return f"{phrases.names(full)} {'is' if len(full) == 1 else 'are'} full-state."
    c = min(impl, key=impl.get)
    gap = impl[c] / min(comfort[b] for b in best) - 1
    verdict = "a tie" if gap <= tie else f"{phrases.num(100 * gap, 2)} % behind"
    return (
        f"{phrases.names(full)} {'reads' if len(full) == 1 else 'read'} a signal no sensor "
        f"gives (full-state); the best design a car could build from its sensors is "
        f"{phrases.label(c)}, {phrases.quantity(impl[c], 'm/s^2')}: {verdict}."
    )


def tradeoff_front_finding(study: Study, front: str) -> str:
    """One sentence per front: who is best at equal rattle-space use (or tyre load)."""
    tr = study.tradeoff
    if tr is None:
        return ""
    rows = (tr.meta.get("headline") or {}).get(front)
    if rows is None:
        return ""
    what = {"rattle": "rattle-space use", "road_holding": "RMS dynamic tyre load"}[front]
    wins: dict[str, int] = {}
    shared = 0
    for r in rows:
        comfort = r.get("comfort") or {}
        if len(comfort) < 2:
            continue
        shared += 1
        for n in r.get("best", []):
            wins[n] = wins.get(n, 0) + 1
    if not shared:
        return (
            f"On the {what} front no grid point has two controllers that meet it: no "
            "comparison at equal "
            f"{what} is possible."
        )
    order = sorted(wins.items(), key=lambda kv: -kv[1])
    lead = [n for n, k in order if k == order[0][1]]
    grid = phrases.plural(shared, "grid point")
    text = f"At equal {what} ({grid} where two or more controllers meet the bound), " + (
        f"{phrases.names(lead)} give the best comfort at {order[0][1]} of them"
        if len(lead) > 1
        else f"{registry.label_of(lead[0])} gives the best comfort at {order[0][1]} of them"
    )
    rest = [f"{registry.label_of(n)} at {k}" for n, k in order if n not in lead]
    if rest:
        text += " (" + ", ".join(rest) + ")"
    tie = tr.meta.get("tie", TRADEOFF_TIE)
    return text + f"; designs within {100 * tie:g} % of the best count as best for each."


def _tuned_h_text(study: Study) -> str:
    """What the full tuning of AF-AFC did with H: off (at 0) and what binds, or its value."""
    opt = study.optimize
    r = (opt.controllers.get("af-afc") if opt is not None else None) or {}
    h = (r.get("gains") or {}).get("H")
    if not r.get("success") or not finite(h) or "H" not in (r.get("decisions") or []):
        return ""
    binding = ", ".join((r.get("binding") or [])[:4])
    if h <= 1e-3:
        return (
            "The tuning with every gain free drove H to 0: under these limits AFC adds "
            "nothing" + (f"; what binds there: {binding}" if binding else "") + "."
        )
    return f"The tuning with every gain free set H = {h:.3g}" + (
        f" (binding there: {binding})." if binding else "."
    )


def _anchor_h(row: Any) -> float:
    try:
        return float(json.loads(row["gains"] or "{}").get("H", math.nan))
    except (TypeError, ValueError, AttributeError):
        return math.nan


def _anchor_afc_text(df: Any) -> str:
    """What the fronts' designs at the default limits say of the AFC loop: AF-AFC's H and
    its comfort against AF's ('' without both anchors)."""
    a = df[(df["front"] == "anchor") & (df["status"] == "ok")]
    rows = {c: a[a["controller"] == c] for c in ("af", "af-afc")}
    if any(r.empty for r in rows.values()):
        return ""
    afc, af = rows["af-afc"].iloc[0], rows["af"].iloc[0]
    h = _anchor_h(afc)
    if not finite(h):
        return ""
    y1, y0 = float(afc["comfort"]), float(af["comfort"])
    q = phrases.quantity
    head = (
        f"The fronts' AF-AFC at the default limits has H = {phrases.num(h)} and "
        f"a_w = {q(y1, 'm/s²')} against AF's {q(y0, 'm/s²')}"
    )
    if h <= 1e-3:
        return head + ": there the tuning itself switched the AFC loop off."
    if y1 < y0 * (1 - TRADEOFF_TIE):
        return (
            head + f" ({phrases.num(100 * (y1 / y0 - 1), 2)} %): on the fronts the AFC loop adds "
            "comfort."
        )
    if y0 < y1 * (1 - TRADEOFF_TIE):
        return head + ": on the fronts AF without AFC is the more comfortable."
    return head + ": a tie."


def _ablation_misses(nom: Any) -> str:
    """Which fixed H > 0 of the ablation ended outside the limits at the nominal plant and
    how Ipopt stopped there ('' when none did): the best H is the best of the rest only."""
    miss = nom[(nom["H"] > 0) & ~nom["feasible"].astype(bool)]
    if miss.empty:
        return ""
    hs = phrases.names([f"{float(h):g}" for h in miss["H"]], labelled=False)
    how = ""
    if "ipopt_status" in miss.columns:
        stops = []
        for status, g in miss.groupby("ipopt_status", sort=False):
            if not status:
                continue
            its = sorted({int(i) for i in g.get("iterations", [])})
            after = (
                f" after {phrases.names([str(i) for i in its], labelled=False)} iterations"
                if its
                else ""
            )
            stops.append(f"{status}{after}")
        how = f" (Ipopt: {'; '.join(stops)})" if stops else ""
    return (
        f"At H = {hs} the tuning ended outside the limits{how}: the comparison rests on the "
        "H that did meet them, and that no feasible design was found at the others does not "
        "show that none exists."
    )


def afc_finding(study: Study) -> str:
    """What the AFC loop adds, from the AFC-weight ablation: comfort, robustness or nothing."""
    tr = study.tradeoff
    if tr is None or tr.ablation is None or tr.ablation.empty:
        return _tuned_h_text(study)
    ab = tr.ablation
    nom = ab[ab["plant"] == "nominal"]
    base = nom[nom["H"] == 0]
    if base.empty or not bool(base["feasible"].iloc[0]):
        return "The AFC ablation has no feasible design with the AFC loop off (H = 0)."
    c0 = float(base["cost"].iloc[0])
    on = nom[(nom["H"] > 0) & nom["feasible"].astype(bool)]
    if on.empty:
        tried = int((nom["H"] > 0).sum())
        return (
            f"No ablation tuning with H fixed above 0 ended within the default limits at the "
            f"nominal plant ({tried} tried, not warm-started from the fronts' designs): that "
            "the tuning with H fixed found no feasible design does not show that none exists. "
            + _anchor_afc_text(tr.table)
        )
    best = on.loc[on["cost"].idxmin()]
    gain = 1 - float(best["cost"]) / c0
    comfort = gain > TRADEOFF_TIE
    parts = [
        f"With H fixed and the other gains tuned at the default limits, AF-AFC's comfort cost "
        f"is {c0:.3f} at H = 0 (AFC off) and {float(best['cost']):.3f} at its best H = "
        f"{float(best['H']):g}"
        + (
            f", {100 * gain:.1f} % lower: AFC adds comfort"
            if comfort
            else ": a tie, AFC adds no comfort under these limits"
        )
        + "."
    ]
    misses = _ablation_misses(nom)
    if misses:
        parts.append(misses)
    off = ab[ab["plant"] != "nominal"]
    robust_notes = []
    for plant, g in off.groupby("plant", sort=False):
        g0 = g[g["H"] == 0]
        gb = g[g["H"] == best["H"]]
        if g0.empty or gb.empty:
            continue
        f0, fb = bool(g0["feasible"].iloc[0]), bool(gb["feasible"].iloc[0])
        k0, kb = float(g0["cost"].iloc[0]), float(gb["cost"].iloc[0])
        # two designs that both break a limit there are compared all the same, and said so
        both = "" if f0 or fb else " (neither design meets the limits there)"
        if fb and not f0:
            robust_notes.append(f"on {plant} only the AFC design meets the limits")
        elif f0 and not fb:
            robust_notes.append(f"on {plant} only the design without AFC meets the limits")
        elif kb < k0 * (1 - TRADEOFF_TIE):
            robust_notes.append(f"on {plant} AFC lowers the cost from {k0:.3f} to {kb:.3f}{both}")
        elif k0 < kb * (1 - TRADEOFF_TIE):
            robust_notes.append(f"on {plant} AFC raises the cost from {k0:.3f} to {kb:.3f}{both}")
        else:
            robust_notes.append(f"on {plant} the two tie ({k0:.3f} and {kb:.3f}){both}")
    if robust_notes:
        parts.append(
            "Judged, with the gains tuned at the nominal plant, on other payloads: "
            + "; ".join(robust_notes)
            + "."
        )
    tuned = _tuned_h_text(study)
    if tuned:
        parts.append(tuned)
    return " ".join(parts)


# ------------------------------------------------------------------------------ settling

#: A body within this fraction of the road's largest height from the road's final level at
#: the end of the run has returned to it (5 %: 3 mm after the 6 cm step).
SETTLE_FRACTION: float = 0.05
#: The part of the run ``final_body_offset`` averages over (:mod:`models.metrics`).
SETTLE_TAIL: float = 0.1


@dataclass
class Settling:
    """Whether each controller's body returns to the road's level by the end of a run.

    Attributes
    ----------
    road : str
    tuned : bool
    offsets : dict
        Controller -> ``final_body_offset`` (mean zs - zr over the last 10 % of the run), m.
    tolerance : float
        :data:`SETTLE_FRACTION` of the road's largest height, m.
    window : tuple of float
        The times the offset is averaged over, s (start, end).
    since : float
        Time from the road's last change (the step, the end of the bump) to the window's
        start, s (NaN when unknown).
    held : list of str
        Controllers whose body is farther than ``tolerance`` from the road's level.
    absolute : list of str
        Of those, the ones that read the absolute body displacement zs (registry
        ``measures``: a reference height fixed to the body's static height, not the road's)
        and stay on the side of the old level, on a road whose final level differs from its
        initial one (the step); empty when no controller that does not read zs has settled
        (the run is then too short to tell).
    rise : float
        The road's final level minus its initial one, m.
    """

    road: str
    tuned: bool
    offsets: dict[str, float]
    tolerance: float
    window: tuple[float, float]
    since: float
    held: list[str]
    absolute: list[str]
    rise: float = 0.0


def _ends_level(zr: np.ndarray, t: np.ndarray) -> tuple[bool, float]:
    """Whether the road is level over the last :data:`SETTLE_TAIL` of the run, and when it
    last changed (s)."""
    tail = t >= t[-1] - SETTLE_TAIL * (t[-1] - t[0])
    level = zr[tail]
    height = float(np.max(np.abs(zr))) if zr.size else 0.0
    if height == 0 or np.ptp(level) > 1e-6 * height:
        return False, math.nan
    moving = np.flatnonzero(np.abs(zr - level[-1]) > 1e-6 * height)
    return True, float(t[moving[-1]]) if moving.size else float(t[0])


def settling(study: Study) -> list[Settling]:
    """Settling on every compared road that ends level (the step, the bump)."""
    out = []
    for cm in study.comparisons:
        offsets = {
            c: float(m["final_body_offset"])
            for c, m in cm.metrics.items()
            if c in _compared(cm.metrics) and finite(m.get("final_body_offset"))
        }
        frame = next((f for f in cm.frames.values() if "zr" in f and "t" in f), None)
        if not offsets or frame is None:
            continue
        t, zr = frame["t"].to_numpy(dtype=float), frame["zr"].to_numpy(dtype=float)
        level, changed = _ends_level(zr, t)
        if not level:
            continue
        tol = SETTLE_FRACTION * float(np.max(np.abs(zr)))
        start = float(t[-1] - SETTLE_TAIL * (t[-1] - t[0]))
        held = [c for c, v in offsets.items() if abs(v) > tol]
        rise = float(zr[-1] - zr[0])

        def reads_zs(c: str) -> bool:
            return c in registry.all_names() and "body_disp" in (registry.entry(c).measures or ())

        settled_others = [c for c in offsets if c not in held and not reads_zs(c)]
        absolute = [
            c
            for c in held
            if reads_zs(c) and abs(rise) > tol and offsets[c] * rise < 0 and settled_others
        ]
        out.append(
            Settling(
                cm.road_name,
                cm.tuned,
                offsets,
                tol,
                (start, float(t[-1])),
                start - changed,
                held,
                absolute,
                rise,
            )
        )
    return out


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


def settling_finding(s: Settling) -> str:
    """One sentence: who returns to the road's level by the end of the run, who does not."""
    q = phrases.quantity
    head = (
        f"Settling on the {s.road} ({'tuned' if s.tuned else 'nominal'} gains): over the last "
        f"{100 * SETTLE_TAIL:g} % of the run ({phrases.num(s.window[0])} to "
        f"{q(s.window[1], 's')}"
        + (f", {q(s.since, 's')} after the road's last change" if finite(s.since) else "")
        + ") "
    )
    back = [c for c in s.offsets if c not in s.held]
    parts = []
    if back:
        worst = max(back, key=lambda c: abs(s.offsets[c]))
        parts.append(
            f"the body of {phrases.names(back)} is within {q(1000 * s.tolerance, 'mm')} "
            f"({100 * SETTLE_FRACTION:g} % of the road's height) of the road's level "
            f"(largest offset {q(1000 * s.offsets[worst], 'mm')}, {phrases.label(worst)})"
        )
    if s.held:
        offs = ", ".join(f"{phrases.label(c)} {q(1000 * s.offsets[c], 'mm')}" for c in s.held)
        parts.append(f"the body of {phrases.names(s.held)} is not back ({offs}, mean zs - zr)")
    text = head + "; ".join(parts) + "."
    if s.absolute:
        text += (
            f" {phrases.names(s.absolute)} read the absolute body displacement zs with the "
            "body's static height before the road moved as their reference: their position term "
            f"holds the body below the road's new level ({q(1000 * s.rise, 'mm')} higher) "
            "instead of following the road."
        )
    elif not back:
        text += " The run ends too soon after the road's change for any body to settle."
    return text


# ------------------------------------------------------------------------------ tuning words


def _broken(v: Mapping[str, Any]) -> str:
    """``travel[step] (2.6 % over)`` for a violated-constraint record."""
    head = str(v.get("name", "?")).split(" (")[0]
    value, limit = v.get("value"), v.get("limit")
    if phrases.is_number(value) and phrases.is_number(limit) and float(limit) != 0:
        d = 100 * abs(float(value) - float(limit)) / abs(float(limit))
        side = "over" if v.get("sense", "<=") == "<=" else "under"
        return f"{head} ({phrases.num(d, 2)} % {side})"
    return head


#: A start's broken limits named in the tuning's sentence; the others are counted.
MAX_BROKEN_NAMED: int = 4


def tuning_brief(r: Mapping[str, Any]) -> str:
    """How one tuning ended, short (the summary): the word of
    :func:`optimizers.result.outcome_word`, the start's feasibility and what it broke, the
    costs."""
    from suspension_study.optimizers.result import outcome_word

    c0, c1 = r.get("cost_initial"), r.get("cost_final")
    word = outcome_word(dict(r))
    if word != "succeeded":
        why = r.get("message") or "no reason recorded"
        return f"failed ({r.get('status')}: {why})"
    conv = "" if r.get("converged") else f", not converged ({r.get('status')})"
    if not (phrases.is_number(c0) and phrases.is_number(c1)):
        return f"succeeded{conv} (costs not recorded)"
    if r.get("feasible_initial"):
        if c1 < c0:
            return (
                f"succeeded{conv}: {phrases.num(c0)} → {phrases.num(c1)} from a feasible start "
                f"({phrases.num(100 * (1 - c1 / c0), 2)} % lower)"
            )
        return f"succeeded{conv}: nothing feasible below its feasible start ({phrases.num(c0)})"
    bad = [_broken(v) for v in (r.get("violated_initial") or [])]
    if len(bad) > MAX_BROKEN_NAMED:  # the first ones by name, the rest counted
        bad = [*bad[:MAX_BROKEN_NAMED], f"{len(bad) - MAX_BROKEN_NAMED} more limits"]
    broke = f" breaks {phrases.names(bad, labelled=False)}" if bad else " breaks a limit"
    return (
        f"succeeded{conv}: its start ({phrases.num(c0)}){broke}; the best feasible design found "
        f"costs {phrases.num(c1)}"
    )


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
