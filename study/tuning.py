"""Orchestration of gain tuning: problems from configuration, results to files."""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from suspension_study.models import registry
from suspension_study.models.catalog import make_loop
from suspension_study.models.controllers import Controller
from suspension_study.models.linearize import stability_summary
from suspension_study.models.parameters import PlantParams
from suspension_study.optimizers.ipopt import solve
from suspension_study.optimizers.margins import margin_verdict, verdict_at_plants
from suspension_study.optimizers.powell import solve_powell
from suspension_study.optimizers.problem import (
    LIMIT_KINDS,
    Bound,
    Decision,
    Limits,
    TuningError,
    TuningProblem,
    TuningScenario,
    check_limits,
)
from suspension_study.optimizers.result import TuningResult
from suspension_study.study import plugins
from suspension_study.study.config import _read_toml
from suspension_study.study.errors import RunFailed, UserError
from suspension_study.study.infra import forking, signals
from suspension_study.study.runs import RunSettings, build_road, run_controller
from suspension_study.study.scenarios import tuning_scenarios

#: Default scenarios: the study's default scenarios (:mod:`study.scenarios`), equal weights.
DEFAULT_SCENARIOS: tuple[dict[str, Any], ...] = tuning_scenarios()


@dataclass(frozen=True)
class TuningConfig:
    """Settings of ``study optimize`` from its config file and options.

    Attributes
    ----------
    bounds : dict
        controller -> gain -> (lower, upper).
    start : dict
        controller -> gain -> start value.
    tune : dict
        controller -> tuple of gain names to tune (default: the tunable ones).
    scenarios : tuple of dict
        name, road, weight, settings.
    duration : float
        Scenario length, s.
    cost : str
    limits : Limits
    """

    bounds: dict[str, dict[str, tuple[float, float]]] = field(default_factory=dict)
    start: dict[str, dict[str, float]] = field(default_factory=dict)
    tune: dict[str, tuple[str, ...]] = field(default_factory=dict)
    scenarios: tuple[dict[str, Any], ...] = DEFAULT_SCENARIOS
    duration: float = 5.0
    cost: str = "rms_body_acc"
    limits: Limits = field(default_factory=Limits)


#: Limits fields a config file's ``[limits]`` holds; the others are set by options
#: (``--pareto``, ``--max-mean-power``) or are numerical settings.
FILE_LIMITS = (
    "kind",
    "travel",
    "road_holding",
    "lift_off",
    "force",
    "pressure",
    "peak_allowance",
    "disk_margin",
    "min_damping",
)
_LIMIT_KEYS = (*FILE_LIMITS, "bounds")
#: Limit keys of earlier versions: key -> what to write instead (a clear error, no guess).
_RENAMED_LIMIT_KEYS = {
    "tyre_lift_off": "lift_off = true|false",
}
_CONFIG_KEYS = ("bounds", "start", "tune", "scenarios", "duration", "cost", "limits")


def _num(field_name: str, v: Any) -> float:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise UserError(f"{field_name}: must be a finite number, got {v!r}")
    return float(v)


def load_tuning_config(path: str | None) -> TuningConfig:
    """Read a tuning config TOML (all tables optional).

    Example::

        duration = 5.0
        cost = "rms_body_acc"          # or "iso2631_awk"
        [limits]
        kind = "physical"              # or "passive-relative" (the earlier default)
        travel = 0.07                  # m; default: the plant's rattle space (physical) or
                                       # passive's peak + peak_allowance (passive-relative)
        road_holding = 0.3333          # RMS dyn. tyre load / static on random roads; false
        lift_off = true                # no lift-off on random roads (passive-relative: all)
        force = 2000.0                 # N, or false for none
        pressure = true                # peak |p_L| <= P_s
        peak_allowance = 0.05          # passive-relative: peaks may exceed passive's by 5 %
        disk_margin = 0.3              # force and outer loop, skew 0; false for none
        min_damping = 0.1              # closed-loop poles; false for none
        bounds = [{quantity = "rattle_space_use", upper = 0.5, scenario = "iso8608"}]
        [tune]
        af-afc = ["K_e", "K_de", "K_o1", "K_o2", "Kp", "Ki"]
        [bounds.af-afc]
        K_e = [0.5, 200.0]
        [start.af-afc]
        K_e = 10.0
        [[scenarios]]
        name = "sine"
        road = "sine"
        weight = 1.0
        settings = { amplitude = 0.05, frequency = 3.0 }
    """
    if path is None:
        return TuningConfig()
    data = _read_toml(Path(path), "config")
    for k in data:
        if k not in _CONFIG_KEYS:
            raise UserError(f"config.{k}: unknown setting (allowed: {', '.join(_CONFIG_KEYS)})")
    for k in ("bounds", "start", "tune", "limits"):
        _table(f"config.{k}", data.get(k, {}))
    for k in ("bounds", "start"):
        for ctrl, table in data.get(k, {}).items():
            _table(f"config.{k}.{ctrl}", table)
    bounds: dict[str, dict[str, tuple[float, float]]] = {}
    for ctrl, table in data.get("bounds", {}).items():
        _check_controller(f"config.bounds.{ctrl}", ctrl)
        bounds[ctrl] = {}
        for g, pair in table.items():
            if not isinstance(pair, list) or len(pair) != 2:
                raise UserError(f"config.bounds.{ctrl}.{g}: must be [lower, upper]")
            lo = _num(f"config.bounds.{ctrl}.{g}", pair[0])
            hi = _num(f"config.bounds.{ctrl}.{g}", pair[1])
            if lo >= hi:
                raise UserError(f"config.bounds.{ctrl}.{g}: lower {lo} must be below upper {hi}")
            bounds[ctrl][g] = (lo, hi)
    start = {
        ctrl: {g: _num(f"config.start.{ctrl}.{g}", v) for g, v in table.items()}
        for ctrl, table in data.get("start", {}).items()
        if _check_controller(f"config.start.{ctrl}", ctrl)
    }
    tune = {}
    for ctrl, names in data.get("tune", {}).items():
        _check_controller(f"config.tune.{ctrl}", ctrl)
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or not names:
            raise UserError(f"config.tune.{ctrl}: must be a non-empty list of gain names")
        tune[ctrl] = tuple(names)
    scenarios = tuple(data.get("scenarios", DEFAULT_SCENARIOS))
    for i, s in enumerate(scenarios):
        if not isinstance(s, dict) or "road" not in s:
            raise UserError(f"config.scenarios[{i}]: needs at least road = '<name>'")
        s.setdefault("name", s["road"])
        _table(f"config.scenarios[{i}].settings", s.get("settings", {}))
        _num(f"config.scenarios[{i}].weight", s.get("weight", 1.0))
    limits = parse_limits(data.get("limits", {}), "config.limits")
    duration = _num("config.duration", data.get("duration", 5.0))
    if duration <= 0:
        raise UserError(f"config.duration: must be > 0 s, got {duration}")
    return TuningConfig(
        bounds=bounds,
        start=start,
        tune=tune,
        scenarios=scenarios,
        duration=duration,
        cost=str(data.get("cost", "rms_body_acc")),
        limits=limits,
    )


def parse_limits(lim: dict[str, Any], where: str) -> Limits:
    """:class:`Limits` from a ``[limits]`` table (:func:`load_tuning_config`); errors name
    ``where.<key>``."""
    for k in lim:
        if k in _RENAMED_LIMIT_KEYS:
            raise UserError(f"{where}.{k}: was renamed; write {_RENAMED_LIMIT_KEYS[k]}")
        if k not in _LIMIT_KEYS:
            raise UserError(f"{where}.{k}: unknown limit (allowed: {', '.join(_LIMIT_KEYS)})")
    out: dict[str, Any] = {}
    if "kind" in lim:
        if lim["kind"] not in LIMIT_KINDS:
            raise UserError(
                f"{where}.kind: must be one of {', '.join(LIMIT_KINDS)}, got {lim['kind']!r}"
            )
        out["kind"] = lim["kind"]
    if "travel" in lim:
        if lim["travel"] == "passive":
            raise UserError(
                f"{where}.travel: 'passive' is now kind = \"passive-relative\" (travel = a "
                "number in m fixes the limit)"
            )
        out["travel"] = _num(f"{where}.travel", lim["travel"])
    for k in ("road_holding", "force", "disk_margin", "min_damping"):
        if k in lim:
            out[k] = None if lim[k] is False else _num(f"{where}.{k}", lim[k])
    for k in ("lift_off", "pressure"):
        if k in lim:
            if not isinstance(lim[k], bool):
                raise UserError(f"{where}.{k}: must be true or false, got {lim[k]!r}")
            out[k] = lim[k]
    if "peak_allowance" in lim:
        allowance = _num(f"{where}.peak_allowance", lim["peak_allowance"])
        if not 0 <= allowance < 1:
            raise UserError(f"{where}.peak_allowance: must be in [0, 1), got {allowance}")
        out["peak_allowance"] = allowance
    if "bounds" in lim:
        rows = lim["bounds"]
        if not isinstance(rows, list):
            raise UserError(f"{where}.bounds: must be a list of tables")
        bounds = []
        for i, b in enumerate(rows):
            if not isinstance(b, dict) or "quantity" not in b or "upper" not in b:
                raise UserError(f"{where}.bounds[{i}]: needs quantity = '...' and upper = ...")
            extra = set(b) - {"quantity", "upper", "scenario"}
            if extra:
                raise UserError(f"{where}.bounds[{i}].{sorted(extra)[0]}: unknown key")
            bounds.append(
                Bound(
                    str(b["quantity"]),
                    _num(f"{where}.bounds[{i}].upper", b["upper"]),
                    b.get("scenario"),
                )
            )
        out["bounds"] = tuple(bounds)
    try:
        limits = Limits(**out)
        check_limits(limits)
    except TuningError as exc:
        raise UserError(str(exc).replace("limits.", f"{where}.", 1)) from None
    return limits


def _table(field_name: str, v: Any) -> dict:
    if not isinstance(v, dict):
        raise UserError(f"{field_name}: must be a table, got {v!r}")
    return v


def _check_controller(field_name: str, name: str) -> bool:
    tunable = registry.tunable_names()
    if name not in tunable:
        raise UserError(
            f"{field_name}: unknown or untunable controller (allowed: {', '.join(tunable)})"
        )
    return True


def describe_limits(cfg: TuningConfig, params: PlantParams, margin_plants: int | None) -> str:
    """The limits of a tuning by name, in one paragraph (what ``study optimize`` prints)."""
    from suspension_study.models.roads import road_kind

    lim = cfg.limits
    names = [str(s["name"]) for s in cfg.scenarios]
    random_roads = [str(s["name"]) for s in cfg.scenarios if road_kind(str(s["road"])) == "random"]
    checks = [str(s["name"]) for s in cfg.scenarios if float(s.get("weight", 1.0)) == 0]
    parts = [
        f"limits ({lim.kind}) on {', '.join(names)}"
        + (f" ({', '.join(checks)}: a check, not in the cost)" if checks else "")
        + ":"
    ]
    if lim.kind == "physical":
        if lim.travel is None:
            src = params.provenance.get("rattle_space", "")
            if "assumption" in src:
                src = "the parameter set's, this toolkit's assumption"
            parts.append(
                f"rattle space: peak |zs-zu| <= {params.rattle_space:g} m"
                + (f" ({src})" if src else "")
            )
        else:
            parts.append(f"travel: peak |zs-zu| <= {lim.travel:g} m")
        if random_roads and (lim.road_holding or lim.lift_off):
            what = []
            if lim.road_holding:
                what.append(f"RMS dynamic tyre load <= {lim.road_holding:.3g} of static")
            if lim.lift_off:
                what.append("no lift-off")
            parts.append(f"tyre load on {', '.join(random_roads)}: {' and '.join(what)}")
        if lim.force is not None:
            parts.append(f"force: peak |f_a| <= {lim.force:g} N")
        if lim.pressure:
            parts.append("pressure: peak |p_L| <= P_s")
    else:
        parts.append(
            f"travel and lift-off within {100 * lim.peak_allowance:g} % of passive's own peaks "
            "(not vehicle data)"
        )
        if lim.force is not None:
            parts.append(f"force: peak |f_a| <= {lim.force:g} N")
    for b in lim.bounds:
        parts.append(
            f"bound: {b.quantity} <= {b.upper:g}" + (f" on {b.scenario}" if b.scenario else "")
        )
    if lim.disk_margin or lim.min_damping:
        where = "the nominal plant" + (
            f" and {margin_plants} scattered plants" if margin_plants else " only"
        )
        parts.append(
            f"margins: disk margin >= {lim.disk_margin:g}, pole damping >= {lim.min_damping:g} "
            f"at {where}"
        )
    return parts[0] + " " + "; ".join(parts[1:])


def make_scenarios(config: TuningConfig, dt: float) -> tuple[TuningScenario, ...]:
    """Roads of the configured scenarios."""
    return tuple(
        TuningScenario(
            str(s["name"]),
            build_road(str(s["road"]), config.duration, dt, dict(s.get("settings", {}))),
            float(s.get("weight", 1.0)),
        )
        for s in config.scenarios
    )


def make_problem(
    controller: Controller,
    config: TuningConfig,
    scenarios: tuple[TuningScenario, ...],
    params: tuple[PlantParams, ...],
    start_gains: dict[str, float] | None = None,
    tune: tuple[str, ...] | None = None,
) -> TuningProblem:
    """The tuning problem of one controller.

    The start point is, in order of precedence: the config's ``[start]``, ``start_gains``
    (for example a gains file), the controller's nominal gains.
    """
    name = controller.name
    specs = {s.name: s for s in controller.gains}
    names = tune or config.tune.get(name) or tuple(s.name for s in controller.gains if s.tunable)
    for g in names:
        if g not in specs:
            raise UserError(f"tune: unknown gain {g!r} for {name} (allowed: {', '.join(specs)})")
    for g in config.bounds.get(name, {}):
        if g not in specs:
            raise UserError(f"config.bounds.{name}.{g}: unknown gain (allowed: {', '.join(specs)})")
    for g in config.start.get(name, {}):
        if g not in specs:
            raise UserError(f"config.start.{name}.{g}: unknown gain (allowed: {', '.join(specs)})")
    values = controller.default_gains()
    values.update(start_gains or {})
    values.update(config.start.get(name, {}))
    decisions = []
    for g in names:
        lo, hi = config.bounds.get(name, {}).get(g, (specs[g].lower, specs[g].upper))
        scale = specs[g].scale
        if scale == "log" and lo <= 0:
            scale = "linear"
        v = values[g]
        if not lo <= v <= hi:
            raise UserError(f"start.{name}.{g}: start {v:g} outside its bounds [{lo:g}, {hi:g}]")
        decisions.append(Decision(g, float(lo), float(hi), float(v), scale))
    fixed = {k: v for k, v in values.items() if k not in names}
    try:
        return TuningProblem(
            controller, tuple(decisions), fixed, scenarios, params, config.cost, config.limits
        )
    except TuningError as exc:
        raise UserError(str(exc)) from None


def loops_for(name: str, settings: RunSettings):
    """The controller's closed loop and the passive one."""
    return (
        make_loop(
            name,
            settings.params,
            settings.dt,
            settings.n_sub,
            settings.smooth,
            sensors=settings.sensors,
        ),
        make_loop("passive", settings.params, settings.dt, settings.n_sub, settings.smooth),
    )


def stability_of(loop, params: PlantParams, gains: dict[str, float]) -> dict[str, Any]:
    """Linearised closed-loop stability at the static equilibrium (models.linearize)."""
    try:
        g = loop.gain_vector(gains, {n: 0.0 for n in loop.sensors.param_names if "bias" in n})
        out = stability_summary(loop, params.to_vector(), g)
    except Exception as exc:  # report, never hide
        return {"stable": None, "note": f"linearisation failed: {exc}"}
    return {
        k: (
            bool(v)
            if isinstance(v, (bool, np.bool_))
            else float(v)
            if isinstance(v, (int, float, np.floating))
            else v
        )
        for k, v in out.items()
    }


def robust_params(
    nominal: PlantParams,
    k: int,
    seed: int,
    scatter_path: str | None = None,
    tag: str = "scatter",
) -> tuple[PlantParams, ...]:
    """``k`` plant parameter sets drawn (Latin hypercube) from the Monte Carlo scatter, named
    ``<nominal>-<tag>-<i>``."""
    from suspension_study.models.parameters import params_from_vector
    from suspension_study.study.montecarlo.sampling import draw_samples, load_scatter

    scatter = load_scatter(scatter_path, nominal)
    samples = draw_samples(scatter, k, "lhs", seed)
    return tuple(
        params_from_vector(row, name=f"{nominal.name}-{tag}-{i}") for i, row in enumerate(samples.P)
    )


def problem_cost(problem: TuningProblem, loop, passive_loop, gains: dict[str, float]) -> float:
    """Cost of ``problem`` at a full gain set (used to compare designs side by side)."""
    import casadi as ca

    from suspension_study.optimizers.problem import build_nlp

    parts = build_nlp(problem, loop, passive_loop)
    z = np.array([d.to_z(min(max(gains[d.name], d.lower), d.upper)) for d in problem.decisions])
    fixed = {k: v for k, v in gains.items() if k not in {d.name for d in problem.decisions}}
    if any(abs(fixed[k] - problem.fixed_gains[k]) > 0 for k in fixed if k in problem.fixed_gains):
        raise UserError("gains: designs to compare must share the fixed gains")
    return float(ca.Function("cost", [parts.z], [parts.cost])(z))


#: Scattered plants at which the margin and damping constraints also hold by default (``study
#: optimize`` and ``study run``): the loops tuned so stay robust in the Monte Carlo that
#: follows (another sampler, other samples; docs/MODEL.md sec. 11).
DEFAULT_MARGIN_PLANTS = 16


@dataclass(frozen=True)
class SolverOptions:
    """How ``study optimize`` solves (plain data; the options of the command).

    Attributes
    ----------
    method : {'ipopt', 'powell'}
    max_iter : int
        Iterations per start.
    max_time : float or None
        Wall-time limit per start, s.
    seed : int
        Seed of the random starts and of the robust parameter sets.
    starts : int
        Nominal start plus ``starts - 1`` random ones (Ipopt).
    hessian : {'limited-memory', 'exact'}
    quiet : bool
        No Ipopt iteration lines.
    tune : tuple of str or None
        Gains to tune (None: the config's or the controller's tunable ones).
    robust : int or None
        Robust tuning over this many scattered parameter sets.
    scatter : str or None
        Scatter TOML of the robust sets (None: the Monte Carlo defaults).
    pareto : int or None
        Steps of the travel-limit sweep after tuning.
    margin_plants : int or None
        The margin and damping constraints also hold at this many plants drawn (Latin
        hypercube, ``seed``) from the scatter; cost and peaks stay at the nominal plant.
        Cheap (no rollouts at those plants), unlike ``robust``. 0 or None: the nominal
        plant only.
    """

    method: str = "ipopt"
    max_iter: int = 60
    max_time: float | None = None
    seed: int = 0
    starts: int = 1
    hessian: str = "limited-memory"
    quiet: bool = False
    tune: tuple[str, ...] | None = None
    robust: int | None = None
    scatter: str | None = None
    pareto: int | None = None
    margin_plants: int | None = DEFAULT_MARGIN_PLANTS


def tune_one(
    name: str,
    settings: RunSettings,
    cfg: TuningConfig,
    args: SolverOptions,
    log_dir: Path | None = None,
    extra_starts: dict[str, dict[str, float]] | None = None,
) -> tuple[TuningResult, dict[str, Any], dict[str, Any]]:
    """Tune controller ``name``; returns the result, per-scenario metrics and stability.

    With ``log_dir`` Ipopt's raw iteration log goes to ``ipopt-<name>.log`` there (and
    ``ipopt-<name>-robust.log`` for the robust solve). ``extra_starts`` (label -> gains)
    are further starts after the nominal one (:func:`equivalent_starts`).

    Raises
    ------
    UserError
        A problem that cannot be posed (e.g. an unknown gain in ``args.tune``).
    """
    loop, passive = loops_for(name, settings)
    scenarios = make_scenarios(cfg, settings.dt)
    tune = args.tune
    problem = make_problem(
        loop.controller, cfg, scenarios, (settings.params,), settings.gains.get(name), tune
    )
    margin_sets: tuple[PlantParams, ...] = ()
    if args.margin_plants:
        margin_sets = robust_params(
            settings.params, args.margin_plants, args.seed, args.scatter, tag="margin"
        )
        problem = replace(problem, margin_params=margin_sets)
    at = f"; margins also at {len(margin_sets)} scattered plants" if margin_sets else ""
    print(
        f"\n== {name}: tuning {', '.join(d.name for d in problem.decisions)} over "
        f"{', '.join(s.name for s in scenarios)} ({cfg.duration:g} s each, cost {cfg.cost}"
        f"{at})",
        flush=True,
    )
    named_starts = [
        (label, np.array([d.to_z(_clip(gains.get(d.name, d.start), d)) for d in problem.decisions]))
        for label, gains in (extra_starts or {}).items()
    ]
    solve_kw = dict(
        max_iter=args.max_iter,
        max_time=args.max_time,
        seed=args.seed,
        print_level=0 if args.quiet else 3,
        hessian=args.hessian,
        jit=settings.jit,
        should_stop=signals.requested,
    )
    res = _solve_nominal(problem, loop, passive, args, solve_kw, named_starts, _log(log_dir, name))
    extra: dict[str, Any] = {}
    sets: tuple[PlantParams, ...] = ()
    if args.robust:
        sets = robust_params(settings.params, args.robust, args.seed, args.scatter)
        robust_problem = replace(
            make_problem(loop.controller, cfg, scenarios, sets, settings.gains.get(name), tune),
            margin_params=(settings.params,),
        )
        print(f"   {name}: robust tuning over {len(sets)} scattered parameter sets", flush=True)
        with signals.deferred():
            robust = solve(
                robust_problem,
                loop,
                passive,
                starts=1,
                z_start=np.array(res.z),
                log_file=_log(log_dir, f"{name}-robust"),
                **solve_kw,
            )
        extra["robust"] = _robust_record(
            name, (problem, robust_problem), loop, passive, (res, robust), sets, args
        )
        res = robust
    if args.pareto:
        extra["pareto"] = pareto_sweep(problem, loop, passive, res, args.pareto, solve_kw)
    per_scenario = _scenario_metrics(name, scenarios, settings, res)
    stability = _tuned_stability(loop, settings.params, res, cfg.limits, sets, margin_sets, args)
    if extra:
        stability = {**stability, "_extra": extra}
    return res, per_scenario, stability


def _solve_nominal(
    problem: TuningProblem,
    loop,
    passive,
    args: SolverOptions,
    solve_kw: dict[str, Any],
    named_starts: list,
    log_file: Path | None,
) -> TuningResult:
    """The tuning at the nominal plant, by Ipopt (stopped by a signal) or Powell."""
    try:
        if args.method == "powell":
            return solve_powell(
                problem,
                loop,
                passive,
                max_iter=args.max_iter,
                max_time=args.max_time,
                print_level=solve_kw["print_level"],
            )
        with signals.deferred():  # Ipopt polls the flag: stops, then Interrupted is raised
            return solve(
                problem,
                loop,
                passive,
                starts=args.starts,
                log_file=log_file,
                extra_starts=named_starts,
                **solve_kw,
            )
    except TuningError as exc:
        raise UserError(str(exc)) from None


def _robust_record(
    name: str,
    problems: tuple[TuningProblem, TuningProblem],
    loop,
    passive,
    results: tuple[TuningResult, TuningResult],
    sets: tuple[PlantParams, ...],
    args: SolverOptions,
) -> dict[str, Any]:
    """The robust tuning's record: its plants, both designs and each one's cost on the
    nominal plant and over the scatter (printed side by side)."""
    problem, robust_problem = problems
    res, robust = results
    designs = {"nominal": res.gains, "robust": robust.gains}
    record = {
        "k": len(sets),
        "seed": args.seed,
        "scatter": args.scatter or "Monte Carlo defaults",
        "sampler": "lhs",
        "plants": [q.as_dict() for q in sets],
        "nominal_design": {"status": res.status, "success": res.success, "gains": res.gains},
        "robust_design": {**robust.to_dict(), "history": None},
        "side_by_side": {
            d: {
                "cost_on_nominal": problem_cost(problem, loop, passive, gv),
                "cost_on_scatter_mean": problem_cost(robust_problem, loop, passive, gv),
            }
            for d, gv in designs.items()
        },
    }
    for d, v in record["side_by_side"].items():
        print(
            f"   {name} {d} design: cost on nominal {v['cost_on_nominal']:.4f}, "
            f"mean over the scatter {v['cost_on_scatter_mean']:.4f}"
        )
    return record


def _scenario_metrics(
    name: str, scenarios: tuple[TuningScenario, ...], settings: RunSettings, res: TuningResult
) -> dict[str, Any]:
    """Per scenario: the metrics of passive and of the controller before and after tuning
    (or the error of a run that failed)."""
    per_scenario: dict[str, Any] = {}
    for s in scenarios:
        before = RunSettings(**{**settings.__dict__, "gains": {name: res.start_gains}})
        after = RunSettings(**{**settings.__dict__, "gains": {name: res.gains}})
        try:
            _, m0 = run_controller(name, s.road, before)
            _, m1 = run_controller(name, s.road, after)
        except RunFailed as exc:
            per_scenario[s.name] = {"error": str(exc)}
            continue
        _, mp = run_controller("passive", s.road, settings)
        per_scenario[s.name] = {"passive": mp, "before": m0, "after": m1}
    return per_scenario


def _tuned_stability(
    loop,
    params: PlantParams,
    res: TuningResult,
    lim: Limits,
    robust_sets: tuple[PlantParams, ...],
    margin_sets: tuple[PlantParams, ...],
    args: SolverOptions,
) -> dict[str, Any]:
    """The tuned loop's stability and margin verdict at the nominal plant, at the robust
    tuning's plants and at the margin plants."""
    stability = stability_of(loop, params, res.gains)
    verdict = margin_verdict(loop, params, res.gains, lim.disk_margin, lim.min_damping)
    stability["margins"] = verdict.to_dict()
    stability["verdict"] = verdict.verdict
    stability["verdict_text"] = verdict.summary()
    if args.robust:
        stability["at_robust_plants"] = verdict_at_plants(
            loop, robust_sets, res.gains, lim.disk_margin, lim.min_damping
        )
    if margin_sets:
        stability["margin_plants"] = {
            "m": len(margin_sets),
            "seed": args.seed,
            "sampler": "lhs",
            "scatter": args.scatter or "Monte Carlo defaults",
            "plants": [q.as_dict() for q in margin_sets],
            "verdicts": verdict_at_plants(
                loop, margin_sets, res.gains, lim.disk_margin, lim.min_damping
            ),
        }
    return stability


def _quiet_worker() -> None:
    """Worker start-up: the signals end the process at once and silently (the parent reports
    the interrupt and cleans up), and never reach the parent's signal watchdog.

    The worker leads a process group of its own, so that the parent ends it together with
    the C compiler a CasADi JIT build may be running (:func:`study.infra.forking.end_pool`;
    a compiler left behind kept the terminal's pipes open for ten seconds after Ctrl-C),
    and it ends when the parent dies (Linux).
    """
    import signal as _signal

    from suspension_study.study.infra.forking import end_with_parent

    _signal.set_wakeup_fd(-1)
    for sig in (_signal.SIGINT, _signal.SIGTERM):
        _signal.signal(sig, _signal.SIG_DFL)
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
    end_with_parent()


def _clip(value: float, d: Decision) -> float:
    return float(min(max(value, d.lower), d.upper))


def _lqr_from_skyhook(g: dict[str, float]) -> dict[str, float]:
    """LQR gains equal to a skyhook law: force = -K [zs - zu, zs_dot, zu - zr, zu_dot] with
    K = [0, c_sky, 0, 0] is -c_sky zs_dot; the same force loop."""
    return {"K_1": 0.0, "K_2": g["c_sky"], "K_3": 0.0, "K_4": 0.0, "Kp": g["Kp"], "Ki": g["Ki"]}


#: Further starts from another controller's design, so that where a tuning ends does not
#: depend on its nominal start alone: controller -> (the other controller, its gains -> this
#: controller's gains). The tuned design of the other is used when it is tuned in the same
#: run or found in the gains file, else its nominal design.
EQUIVALENT_STARTS: dict[str, tuple[str, Callable[[dict[str, float]], dict[str, float]]]] = {
    "lqr": ("skyhook", _lqr_from_skyhook),
}


def equivalent_starts(
    name: str, settings: RunSettings, tuned: dict[str, TuningResult] | None = None
) -> dict[str, dict[str, float]]:
    """The starts of :data:`EQUIVALENT_STARTS` for ``name`` (label -> gains)."""
    if name not in EQUIVALENT_STARTS:
        return {}
    source, convert = EQUIVALENT_STARTS[name]
    gains = loops_for(source, settings)[0].controller.default_gains()
    how = "nominal"
    if tuned and source in tuned and tuned[source].success:
        gains, how = {**gains, **tuned[source].gains}, "tuned"
    elif source in settings.gains:
        gains, how = {**gains, **settings.gains[source]}, "gains-file"
    return {f"{source} ({how}) equivalent": convert(gains)}


def _tune_in_worker(job: tuple) -> tuple:
    # a spawned worker (where fork is not available) starts with the built-in registry
    # only: the plugins of $SUSPENSION_STUDY_PLUGINS and the entry points register the rest
    # (a forked one inherited them: a no-op)
    plugins.load_plugins()
    name, settings, cfg, args, log_dir, extra = job
    return (name, *tune_one(name, settings, cfg, args, log_dir=log_dir, extra_starts=extra))


def tune_many(
    names: list[str],
    settings: RunSettings,
    cfg: TuningConfig,
    args: SolverOptions,
    log_dir: Path | None = None,
    workers: int = 1,
) -> Iterator[tuple[str, TuningResult, dict[str, Any], dict[str, Any]]]:
    """Tune several controllers, ``workers`` at a time in separate processes.

    Each controller's tuning is one single-threaded CasADi/Ipopt job, so on a machine with
    two cores two of them side by side take about half the wall time. Yields ``(name,
    result, metrics, stability)`` as each finishes (in process order with one worker). The
    numbers do not depend on ``workers``: each job is the same :func:`tune_one` call.
    """
    waits = {n: EQUIVALENT_STARTS[n][0] for n in names if n in EQUIVALENT_STARTS}
    waits = {n: src for n, src in waits.items() if src in names and src != n}
    tuned: dict[str, TuningResult] = {}
    if workers <= 1 or len(names) <= 1:
        # a controller that starts from another's tuned design comes after it
        order = [n for n in names if n not in waits] + [n for n in names if n in waits]
        for name in order:
            extra = equivalent_starts(name, settings, tuned)
            item = (name, *tune_one(name, settings, cfg, args, log_dir=log_dir, extra_starts=extra))
            tuned[name] = item[1]
            yield item
            signals.check()  # an interrupt CasADi swallowed: stop before the next controller
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    ex = ProcessPoolExecutor(
        max_workers=min(workers, len(names)),
        mp_context=multiprocessing.get_context(method),
        initializer=_quiet_worker,
    )
    try:
        # the registry lists the simplest controllers first; the ones with most gains take
        # longest, so they start first and the short ones fill the other worker
        def submit(n: str):
            extra = equivalent_starts(n, settings, tuned)
            return ex.submit(_tune_in_worker, (n, settings, cfg, args, log_dir, extra))

        pending = {submit(n) for n in names[::-1] if n not in waits}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                try:
                    item = fut.result()
                except BrokenProcessPool:
                    signals.check()  # a Ctrl-C ended the workers first: report it as such
                    raise RunFailed("optimize: a tuning worker process died") from None
                tuned[item[0]] = item[1]
                # the controllers that start from this one's tuned design can go now
                pending |= {submit(n) for n, src in waits.items() if src == item[0]}
                yield item
                signals.check()
    except BaseException:
        forking.end_pool(ex)  # a tuning in flight would otherwise run to its end
        raise
    ex.shutdown(wait=True)


def _log(log_dir: Path | None, stem: str) -> Path | None:
    return None if log_dir is None else Path(log_dir) / f"ipopt-{stem}.log"


def pareto_sweep(problem, loop, passive, start: TuningResult, n: int, solve_kw: dict) -> list:
    """Trace cost against the travel limit (factor 1 .. 0.5 of the limit), warm-started."""
    points = []
    z = np.array(start.z)
    for factor in np.linspace(1.0, 0.5, n):
        lim = replace(problem.limits, travel_factor=float(factor))
        prob = replace(problem, limits=lim)
        with signals.deferred():
            r = solve(prob, loop, passive, starts=1, z_start=z, **{**solve_kw, "print_level": 0})
        points.append(
            {
                "controller": problem.controller.name,
                "travel_factor": float(factor),
                "cost": r.cost_final,
                "feasible": r.feasible_final,
                "status": r.status,
                "iterations": r.iterations,
                "gains": r.gains,
            }
        )
        print(
            f"   {problem.controller.name} pareto: travel x{factor:.3f}: cost {r.cost_final:.4f} "
            f"({'feasible' if r.feasible_final else 'infeasible'}, {r.status})",
            flush=True,
        )
        if r.feasible_final:
            z = np.array(r.z)
    return points
