"""Trade-off fronts: comfort against rattle-space use and against road holding, per controller.

Suspensions are compared on trade-off curves, not at one point: for every tunable controller
:func:`run_tradeoff` traces, on the random road of the study (ISO 8608 class C at 20 m/s),

- the **rattle front**: the best comfort for each bound on the rattle-space use (peak
  |zs - zu| over the rattle space), and
- the **road-holding front**: the best comfort for each bound on the RMS dynamic tyre load
  over the static load,

by the epsilon-constraint method: each point is a tuning (:func:`optimizers.ipopt.solve`)
that minimises the comfort cost (ISO 2631-1 a_w by default, or RMS body acceleration) on the
random road under the default, physical limits of :class:`optimizers.problem.Limits` (the
bump-stop checks on the kerb and the bump, road holding, force, pressure, margins at the
margin plants) plus the front's bound ``quantity <= epsilon`` on the random road.

Points: first the **anchor** of each controller (the default limits alone: the comfort end
of both fronts); then, for each front, a grid of epsilon values shared by every controller
(so that designs are compared at equal rattle-space use or tyre load), from the loosest
anchor down to a fraction of the tightest anchor or passive value. Each front is walked from
loose to tight, every point warm-started from its looser neighbour; a second pass re-solves
a point from its tighter neighbour (which is feasible for it) wherever the tighter one ended
cheaper, so that the cost is monotone in epsilon: a tuned result is never worse than a
feasible start (:func:`optimizers.ipopt.solve`). Points whose two looser neighbours were
infeasible are not attempted, and say so. Every point keeps its status, gains, the true
values of its constrained quantities and its margin verdict; a point that another ok point
of the same front or the controller's anchor dominates (no worse in comfort and in the
front's quantity, better in one of them) is marked dominated. Nothing is dropped.

Execution: the anchors and the fronts run side by side on local worker processes or on a
Dask cluster (``scheduler``), the same back-ends as the Monte Carlo; every finished point is
written to ``<out>/points/`` at once, and ``resume=True`` finishes an interrupted run with the
same arguments.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pandas as pd

from suspension_study.models import registry
from suspension_study.models.parameters import PlantParams
from suspension_study.models.simulator import SimulationError, simulate
from suspension_study.optimizers.ipopt import solve
from suspension_study.optimizers.margins import margin_verdict
from suspension_study.optimizers.problem import Bound, Limits
from suspension_study.optimizers.result import TuningResult
from suspension_study.study.errors import RunFailed, UserError
from suspension_study.study.infra import forking, signals
from suspension_study.study.runs import (
    RunSettings,
    build_road,
    metrics_of,
    road_speed,
    run_controller,
)
from suspension_study.study.scenarios import scenario
from suspension_study.study.tuning import (
    DEFAULT_MARGIN_PLANTS,
    TuningConfig,
    loops_for,
    make_problem,
    make_scenarios,
    robust_params,
)


@dataclass(frozen=True)
class FrontAxis:
    """One kind of front: the quantity bounded on the random road.

    Attributes
    ----------
    name : str
    quantity : str
        A quantity of :data:`optimizers.constraints.QUANTITIES` (and a metric).
    label : str
        Axis label with unit.
    """

    name: str
    quantity: str
    label: str


#: The fronts: name -> :class:`FrontAxis`.
FRONTS: dict[str, FrontAxis] = {
    "rattle": FrontAxis(
        "rattle", "rattle_space_use", "rattle-space use, peak |zs-zu| / rattle space [1]"
    ),
    "road_holding": FrontAxis(
        "road_holding",
        "rms_dyn_tyre_load_ratio",
        "RMS dynamic tyre load / static load [1]",
    ),
}

#: Comfort costs a front can minimise -> the metric that measures them (m/s^2).
COMFORT_METRICS: dict[str, str] = {"iso2631_awk": "iso2631_awk", "rms_body_acc": "rms_body_acc"}

#: The controller of the AFC-weight ablation and its weight gain.
ABLATION_CONTROLLER = "af-afc"
#: The fixed AFC weights of the ablation.
AFC_WEIGHTS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Plants the ablation designs are evaluated on besides the nominal one: a payload change is
#: what active force control exists to reject.
ABLATION_PLANTS: tuple[tuple[str, dict[str, float]], ...] = (
    ("m_s = 250 kg", {"m_s": 250.0}),
    ("m_s = 350 kg", {"m_s": 350.0}),
)

#: Monte Carlo of the front points: samples per point and points per front.
MC_SAMPLES = 64
MC_POINTS_PER_FRONT = 3

#: Statuses of a point.
POINT_STATUSES: tuple[str, ...] = ("ok", "infeasible", "failed", "not attempted")

RUN_FORMAT = "study-tradeoff-run/1"


@dataclass(frozen=True)
class TradeoffSpec:
    """Everything that defines the numbers of a trade-off run (plain data).

    Attributes
    ----------
    settings : RunSettings
        Plant, numerics, sensors, and the gains per controller that start the anchors.
    controllers : tuple of str
        Tunable controllers (default: every tunable one of the registry).
    fronts : tuple of str
        Names of :data:`FRONTS`.
    points : int
        Grid points per front (>= 2).
    cost : str
        Comfort cost on the random road (:data:`COMFORT_METRICS`).
    scenario : str
        The random road of the fronts (a scenario name).
    checks : tuple of str
        Scenarios whose limits hold at every point without entering the cost (bump stops).
    duration : float
        Scenario length, s.
    limits : Limits
        The default limits every point holds (the fronts add their bound).
    margin_plants : int
        Scattered plants at which the margins hold too.
    seed : int
        Seed of the margin plants.
    max_iter : int
        Ipopt iterations per point.
    span : float
        The tightest epsilon is ``span`` times the smallest of the anchors' and passive's
        values, in (0, 1).
    fixed : dict
        Controller -> gains held fixed (not tuned) at every point.
    ablation : tuple of float
        AFC weights H of the ablation (:data:`ABLATION_CONTROLLER` with H fixed at each, the
        other gains tuned under the default limits; empty: none). Runs only when that
        controller is among ``controllers``.
    ablation_plants : tuple of (str, dict)
        Plants (label, values replacing the nominal ones) every ablation design is also
        evaluated on, with its gains tuned at the nominal plant.
    mc_samples : int
        Scattered plants of the Monte Carlo intervals at the anchors and at three points of
        each front (:func:`scatter_intervals`; 0: none).
    """

    settings: RunSettings
    controllers: tuple[str, ...] = field(default_factory=registry.tunable_names)
    fronts: tuple[str, ...] = tuple(FRONTS)
    points: int = 8
    cost: str = "iso2631_awk"
    scenario: str = "iso8608"
    checks: tuple[str, ...] = ("step", "bump")
    duration: float = 5.0
    limits: Limits = field(default_factory=Limits)
    margin_plants: int = DEFAULT_MARGIN_PLANTS
    seed: int = 0
    max_iter: int = 60
    span: float = 0.6
    fixed: dict[str, dict[str, float]] = field(default_factory=dict)
    ablation: tuple[float, ...] = AFC_WEIGHTS
    ablation_plants: tuple[tuple[str, dict[str, float]], ...] = ABLATION_PLANTS
    mc_samples: int = MC_SAMPLES

    def __post_init__(self) -> None:
        tunable = registry.tunable_names()
        if not self.controllers:
            raise UserError("controllers: give at least one tunable controller")
        for c in self.controllers:
            if c not in tunable:
                raise UserError(
                    f"controllers: {c!r} has nothing to tune (allowed: {', '.join(tunable)})"
                )
        if len(set(self.controllers)) != len(self.controllers):
            raise UserError("controllers: each controller may appear once")
        for f in self.fronts:
            if f not in FRONTS:
                raise UserError(f"fronts: unknown front {f!r} (allowed: {', '.join(FRONTS)})")
        if not self.fronts or len(set(self.fronts)) != len(self.fronts):
            raise UserError("fronts: give each front once, at least one")
        if isinstance(self.points, bool) or not isinstance(self.points, int) or self.points < 2:
            raise UserError(f"points: must be an integer >= 2, got {self.points!r}")
        if self.points > 100:
            raise UserError(f"points: at most 100 per front, got {self.points}")
        if self.cost not in COMFORT_METRICS:
            raise UserError(f"cost: must be one of {', '.join(COMFORT_METRICS)}, got {self.cost!r}")
        scenario(self.scenario)  # raises for an unknown name
        for c in self.checks:
            scenario(c)
        if not (math.isfinite(self.span) and 0 < self.span < 1):
            raise UserError(f"span: must be in (0, 1), got {self.span}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise UserError(f"duration: must be > 0 s, got {self.duration}")
        if isinstance(self.mc_samples, bool) or not isinstance(self.mc_samples, int):
            raise UserError(f"mc_samples: must be an integer >= 0, got {self.mc_samples!r}")
        if not 0 <= self.mc_samples <= 100_000:
            raise UserError(f"mc_samples: must be in [0, 100000], got {self.mc_samples}")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int):
            raise UserError(f"max_iter: must be an integer >= 1, got {self.max_iter!r}")
        if self.max_iter < 1:
            raise UserError(f"max_iter: must be an integer >= 1, got {self.max_iter}")
        for h in self.ablation:
            if not (isinstance(h, (int, float)) and math.isfinite(h) and 0 <= h <= 1.5):
                raise UserError(f"ablation: AFC weights must be in [0, 1.5], got {h!r}")
        for label, values in self.ablation_plants:
            try:
                self.settings.params.with_values(**dict[str, Any](values))
            except ValueError as exc:
                raise UserError(f"ablation_plants.{label}: {exc}") from None
        for c, gains in self.fixed.items():
            if c not in self.controllers:
                raise UserError(f"fixed.{c}: not one of the controllers of the run")
            for g in gains:
                if not isinstance(gains[g], (int, float)) or not math.isfinite(gains[g]):
                    raise UserError(f"fixed.{c}.{g}: must be a finite number")

    def identity(self) -> dict[str, Any]:
        """What the numbers depend on (the resume check compares it)."""
        s = self.settings
        return {
            "format": RUN_FORMAT,
            "params": {
                "name": s.params.name,
                **s.params.as_dict(),
                **s.params.limits(),
                "tyre": s.params.tyre,
            },
            "dt": s.dt,
            "substeps": s.n_sub,
            "smooth": s.smooth,
            "sensors": s.sensors.describe(),
            "gains": {c: s.gains.get(c, {}) for c in self.controllers},
            "controllers": list(self.controllers),
            "fronts": list(self.fronts),
            "points": self.points,
            "cost": self.cost,
            "scenario": self.scenario,
            "checks": list(self.checks),
            "duration": self.duration,
            "limits": self.limits.describe(),
            "margin_plants": self.margin_plants,
            "seed": self.seed,
            "max_iter": self.max_iter,
            "span": self.span,
            "fixed": self.fixed,
            "ablation": list(self.ablation),
            "ablation_plants": [list(p) for p in self.ablation_plants],
            "mc_samples": self.mc_samples,
        }

    @property
    def runs_ablation(self) -> bool:
        """Whether the AFC-weight ablation runs (weights given, its controller in the run)."""
        return bool(self.ablation) and ABLATION_CONTROLLER in self.controllers


# ------------------------------------------------------------------ one point


def _config(spec: TradeoffSpec, bound: Bound | None) -> TuningConfig:
    scenarios = [
        {
            "name": spec.scenario,
            "road": scenario(spec.scenario).road,
            "weight": 1.0,
            "settings": dict(scenario(spec.scenario).settings),
        }
    ]
    scenarios += [
        {"name": c, "road": scenario(c).road, "weight": 0.0, "settings": dict(scenario(c).settings)}
        for c in spec.checks
        if c != spec.scenario
    ]
    limits = spec.limits
    if bound is not None:
        limits = replace(limits, bounds=(*limits.bounds, bound))
    return TuningConfig(
        scenarios=tuple(scenarios), duration=spec.duration, cost=spec.cost, limits=limits
    )


def _margin_sets(spec: TradeoffSpec) -> tuple[PlantParams, ...]:
    if not spec.margin_plants:
        return ()
    return robust_params(spec.settings.params, spec.margin_plants, spec.seed, tag="margin")


def solve_point(
    spec: TradeoffSpec,
    controller: str,
    front: str | None,
    index: int,
    epsilon: float | None,
    z_start: list[float] | None,
    quiet: bool = True,
    fixed: dict[str, float] | None = None,
    objective: str | None = None,
    start_gains: dict[str, float] | None = None,
) -> dict[str, Any]:
    """Tune one point and describe it (plain data).

    The anchor when ``front`` is None; an ablation design when ``front`` is
    ``'ablation'``, with the gains ``fixed`` held; the tight end of ``front`` when
    ``objective`` is its quantity (minimised instead of the comfort; ``index`` -1).
    ``start_gains`` replace the settings' gains as the start (the gains held stay held).

    Returns
    -------
    dict
        ``controller``, ``front``, ``index``, ``epsilon``, ``status`` (:data:`POINT_STATUSES`),
        ``ipopt_status``, ``cost`` (relative to passive), the comfort metric and the front
        quantities on the random road (true values from a simulation of the result), the
        constrained quantities' true values and limits, the margin verdict at the nominal
        plant, ``gains``, ``z``, ``iterations``, ``wall_s``, ``message``.
    """
    t0 = time.perf_counter()
    settings = spec.settings
    axis = FRONTS.get(front) if front is not None else None
    bound = None
    if axis is not None and epsilon is not None:
        bound = Bound(axis.quantity, float(epsilon), spec.scenario)
    cfg = _config(spec, bound)
    if objective is not None:
        cfg = replace(cfg, cost=objective)
    loop, passive = loops_for(controller, settings)
    scenarios = make_scenarios(cfg, settings.dt)
    held = {**spec.fixed.get(controller, {}), **(fixed or {})}
    start = {**settings.gains.get(controller, {}), **(start_gains or {}), **held}
    specs = loop.controller.gains
    tune = tuple(s.name for s in specs if s.tunable and s.name not in held)
    problem = make_problem(loop.controller, cfg, scenarios, (settings.params,), start, tune)
    problem = replace(problem, margin_params=_margin_sets(spec))
    with signals.deferred():
        res = solve(
            problem,
            loop,
            passive,
            max_iter=spec.max_iter,
            print_level=0 if quiet else 3,
            jit=settings.jit,
            should_stop=signals.requested,
            z_start=None if z_start is None else np.asarray(z_start, float),
        )
    point = _describe(spec, controller, front, index, epsilon, res, time.perf_counter() - t0)
    if objective is not None:
        # the comfort cost of the tight end, on the scale of the other points
        point["objective"] = {"name": objective, "value": res.cost_final}
        comfort = point["metrics"].get(COMFORT_METRICS[spec.cost], math.nan)
        point["cost"] = comfort / _passive_comfort(spec)
    if front == "ablation":
        point["fixed"] = held
        point["plants"] = _on_plants(spec, controller, cfg, res)
    return point


def _on_plants(
    spec: TradeoffSpec, controller: str, cfg: TuningConfig, res: TuningResult
) -> dict[str, dict[str, Any]]:
    """A design tuned at the nominal plant, judged at each ablation plant.

    Its cost relative to passive there, whether it meets the limits there (and which it
    breaks), comfort and margins.
    """
    from suspension_study.optimizers.ipopt import judged
    from suspension_study.optimizers.problem import build_nlp

    settings = spec.settings
    loop, passive = loops_for(controller, settings)
    scenarios = make_scenarios(cfg, settings.dt)
    held = dict(res.gains)
    out: dict[str, dict[str, Any]] = {}
    for label, values in spec.ablation_plants:
        plant = settings.params.with_values(name=label, **values)
        # the design's own problem posed at this plant, evaluated at the design (the one
        # decision variable only makes it a problem; it sits at the design's value)
        one = (res.decisions[0],)
        problem = make_problem(loop.controller, cfg, scenarios, (plant,), held, one)
        parts = build_nlp(problem, loop, passive)
        z = problem.start_z()
        cost = float(ca.Function("c", [parts.z], [parts.cost])(z))
        _, _, violated = judged(parts, z)
        sc = scenario(spec.scenario)
        road = build_road(sc.road, spec.duration, settings.dt, dict(sc.settings))
        try:
            # the controller as designed and tuned for the nominal plant, on this plant
            sim = simulate(
                loop, road, plant, held, jit=settings.jit, noise_seed=settings.noise_seed
            )
            metrics = metrics_of(sim, plant, road_speed(road))
        except SimulationError:
            metrics = {}
        lim = spec.limits
        verdict = margin_verdict(loop, plant, held, lim.disk_margin, lim.min_damping)
        out[label] = {
            "values": values,
            "cost": cost,
            "feasible": not violated,
            "violated": [v["name"].split(" (")[0] for v in violated],
            "comfort": metrics.get(COMFORT_METRICS[spec.cost], math.nan),
            "verdict": verdict.verdict,
            "disk_margin_force": verdict.disk_margin.get("force_loop"),
            "disk_margin_outer": verdict.disk_margin.get("outer_loop"),
        }
    return out


def _describe(
    spec: TradeoffSpec,
    controller: str,
    front: str | None,
    index: int,
    epsilon: float | None,
    res: TuningResult,
    wall: float,
) -> dict[str, Any]:
    status = "ok" if res.success else ("infeasible" if not res.feasible_final else "failed")
    point: dict[str, Any] = {
        "controller": controller,
        "front": front or "anchor",
        "index": index,
        "epsilon": epsilon,
        "status": status,
        "ipopt_status": res.status,
        "cost": res.cost_final,
        "iterations": res.iterations,
        "wall_s": wall,
        "message": res.message,
        "gains": res.gains,
        "z": list(res.z),
        "violated": [v["name"].split(" (")[0] for v in res.violated],
        "constraints": {
            name: {"value": res.values_final.get(name), "limit": res.limits.get(name)}
            for name in res.values_final
            if not name.startswith(("disk_margin", "min_damping"))
        },
    }
    metrics: dict[str, float] = {}
    if np.isfinite(res.cost_final):
        try:
            sc = scenario(spec.scenario)
            road = build_road(sc.road, spec.duration, spec.settings.dt, dict(sc.settings))
            settings = replace(spec.settings, gains={controller: res.gains})
            _, metrics = run_controller(controller, road, settings)
        except (RunFailed, UserError) as exc:
            point["status"] = "failed"
            point["message"] = f"{point['message']}; simulation of the result: {exc}".strip("; ")
        loop, _ = loops_for(controller, spec.settings)
        lim = spec.limits
        verdict = margin_verdict(
            loop, spec.settings.params, res.gains, lim.disk_margin, lim.min_damping
        )
        point["verdict"] = verdict.verdict
        point["disk_margin_force"] = verdict.disk_margin.get("force_loop")
        point["disk_margin_outer"] = verdict.disk_margin.get("outer_loop")
        point["min_damping"] = verdict.min_damping
    point["metrics"] = metrics
    return point


_PASSIVE: dict[str, float] = {}


def _passive_comfort(spec: TradeoffSpec) -> float:
    key = _hash(spec.identity())
    if key not in _PASSIVE:
        _PASSIVE[key] = passive_point(spec)["metrics"][COMFORT_METRICS[spec.cost]]
    return _PASSIVE[key]


def passive_point(spec: TradeoffSpec) -> dict[str, Any]:
    """The passive suspension on the fronts' random road: one point on the same axes."""
    sc = scenario(spec.scenario)
    road = build_road(sc.road, spec.duration, spec.settings.dt, dict(sc.settings))
    _, metrics = run_controller("passive", road, spec.settings)
    return {
        "controller": "passive",
        "front": "passive",
        "index": 0,
        "epsilon": None,
        "status": "ok",
        "ipopt_status": "",
        "cost": 1.0,
        "metrics": metrics,
        "gains": {},
        "z": [],
        "constraints": {},
        "message": "",
        "iterations": 0,
        "wall_s": 0.0,
    }


#: The untuned designs drawn on the fronts' axes: front label -> controller (nominal gains).
REFERENCE_DESIGNS: dict[str, str] = {"nominal": "af-afc", "paper": "af-afc-paper"}


def reference_points(spec: TradeoffSpec) -> list[dict[str, Any]]:
    """The untuned reference designs on the fronts' random road.

    The paper's nominal AF-AFC (this toolkit's corrected design, untuned) and the paper's
    design as printed, with their nominal gains.
    """
    sc = scenario(spec.scenario)
    road = build_road(sc.road, spec.duration, spec.settings.dt, dict(sc.settings))
    out = []
    for label, name in REFERENCE_DESIGNS.items():
        if name not in registry.all_names():
            continue
        point: dict[str, Any] = {}
        try:
            _, metrics = run_controller(name, road, replace(spec.settings, gains={}))
            status, message = "ok", "untuned (nominal gains)"
        except (RunFailed, UserError) as exc:
            metrics, status, message = {}, "failed", str(exc)
        point.update(
            controller=name,
            front=label,
            index=0,
            epsilon=None,
            status=status,
            ipopt_status="",
            cost=math.nan,
            metrics=metrics,
            gains={},
            z=[],
            constraints={},
            message=message,
            iterations=0,
            wall_s=0.0,
        )
        out.append(point)
    return out


def epsilon_grid(
    spec: TradeoffSpec,
    front: str,
    anchors: dict[str, dict],
    passive: dict,
    ends: dict[tuple[str, str], dict] | None = None,
) -> list[float]:
    """The shared epsilon values of ``front``, loose to tight (module docstring).

    From the loosest anchor's value of the front's quantity down to the tightest value any
    controller met (the tight ends); without a tight end, to ``span`` times the smallest of
    the anchors' and passive's values.
    """
    q = FRONTS[front].quantity
    values = [a["metrics"].get(q) for a in anchors.values() if a["status"] == "ok"]
    values = [v for v in values if v is not None and np.isfinite(v)]
    if not values:
        raise RunFailed(f"tradeoff: no anchor of the {front} front is feasible; nothing to trace")
    hi = max(values)
    reach = [
        e["metrics"].get(q)
        for (c, f), e in (ends or {}).items()
        if f == front and e["status"] == "ok"
    ]
    reach = [v for v in reach if v is not None and np.isfinite(v) and v < hi]
    if reach:
        lo = min(reach)
    else:
        ref = passive["metrics"].get(q, np.nan)
        lo = spec.span * min([*values, ref] if np.isfinite(ref) else values)
    return [float(v) for v in np.linspace(hi, lo, spec.points)]


# ------------------------------------------------------------------ chains of points


@dataclass
class _Chain:
    """The points of one (controller, front), walked loose to tight, then repaired."""

    controller: str
    front: str
    grid: list[float]
    anchor: dict[str, Any]
    end: dict[str, Any] | None = None
    points: dict[int, dict[str, Any]] = field(default_factory=dict)
    repaired: set[int] = field(default_factory=set)
    from_end: set[int] = field(default_factory=set)

    @property
    def reach(self) -> float:
        """The smallest value of the front's quantity this controller met (its tight end).

        NaN when that solve failed.
        """
        if self.end is None or self.end["status"] != "ok":
            return math.nan
        return float(self.end["metrics"].get(FRONTS[self.front].quantity, math.nan))

    def next_task(self) -> tuple[int, float, list[float] | None, str] | None:
        """(index, epsilon, warm start, why) of the next point to solve, or None when done."""
        n = len(self.grid)
        for k in range(n):
            if k in self.points:
                continue
            if np.isfinite(self.reach) and self.grid[k] < self.reach * (1 - 1e-3):
                self.points[k] = _not_attempted(
                    self,
                    k,
                    f"below this controller's tight end ({self.reach:.4g}): the "
                    "smallest value of the quantity it can meet",
                )
                continue
            failures = [self.points.get(j, {}).get("status") for j in (k - 1, k - 2)]
            if k >= 2 and all(f in ("infeasible", "failed", "not attempted") for f in failures):
                if self._end_start(k) is None:
                    self.points[k] = _not_attempted(self, k)
                    continue
                # the tight end meets this bound: its design is a feasible start
                self.from_end.add(k)
                return k, self.grid[k], self._end_start(k), "from the tight end"
            prev = self.points.get(k - 1, self.anchor)
            z = prev.get("z") or self.anchor.get("z") or None
            return k, self.grid[k], z, "forward"
        # the second pass: a tighter neighbour that ended cheaper is a feasible start
        for k in range(n - 2, -1, -1):
            a, b = self.points[k], self.points[k + 1]
            if (
                k not in self.repaired
                and b["status"] == "ok"
                and (a["status"] != "ok" or a["cost"] > b["cost"] + 1e-9)
            ):
                self.repaired.add(k)
                return k, self.grid[k], b["z"], "repair"
        # the third pass: a point whose warm starts all failed (or that was skipped after
        # two such), started from the tight end
        for k in range(n):
            if (
                self.points[k]["status"] in ("infeasible", "failed", "not attempted")
                and k not in self.from_end
                and self._end_start(k) is not None
            ):
                self.from_end.add(k)
                return k, self.grid[k], self._end_start(k), "from the tight end"
        return None

    def _end_start(self, k: int) -> list[float] | None:
        """The tight end's decisions when that design meets point ``k``'s bound."""
        if not np.isfinite(self.reach) or self.grid[k] < self.reach or self.end is None:
            return None
        return self.end.get("z") or None


def _same_bound(stored: Any, eps: float) -> bool:
    """Whether a stored point was solved at this grid point's bound.

    A resumed run whose anchors were solved again (the last step of a finished run) has
    another grid; a point of the old grid is solved again rather than placed at the new bound.
    """
    try:
        return abs(float(stored) - eps) <= 1e-9 * max(1.0, abs(eps))
    except (TypeError, ValueError):
        return False


def _not_attempted(
    chain: _Chain, k: int, why: str = "the two looser points of this front were infeasible"
) -> dict[str, Any]:
    return {
        "controller": chain.controller,
        "front": chain.front,
        "index": k,
        "epsilon": chain.grid[k],
        "status": "not attempted",
        "ipopt_status": "",
        "cost": math.nan,
        "message": why,
        "gains": {},
        "z": [],
        "constraints": {},
        "metrics": {},
        "iterations": 0,
        "wall_s": 0.0,
    }


def _point_file(folder: Path, controller: str, front: str, index: int) -> Path:
    return folder / "points" / f"{controller}__{front}__{index:02d}.json"


# ------------------------------------------------------------------ execution back-ends


def _solve_task(job: tuple) -> dict[str, Any]:
    spec, controller, front, index, epsilon, z, fixed, objective, *start = job
    return solve_point(
        spec,
        controller,
        front,
        index,
        epsilon,
        z,
        fixed=fixed,
        objective=objective,
        start_gains=start[0] if start else None,
    )


class _Executor:
    """Runs point tasks in this process, in local worker processes, or on Dask."""

    def __init__(self, workers: int, scheduler: str | None):
        self.pending: dict[Any, Any] = {}
        self.client = None
        self.pool = None
        if scheduler is not None:
            from suspension_study.study.montecarlo.backends import connect_scheduler

            self.client = connect_scheduler(scheduler)
        elif workers > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            from suspension_study.study.tuning import _quiet_worker

            method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
            self.pool = ProcessPoolExecutor(
                max_workers=workers,
                mp_context=multiprocessing.get_context(method),
                initializer=_quiet_worker,
            )

    def submit(self, key: Any, job: tuple) -> None:
        if self.client is not None:
            fut = self.client.submit(_solve_task, job, pure=False)
        elif self.pool is not None:
            fut = self.pool.submit(_solve_task, job)
        else:
            fut = None
            self.pending[key] = ("done", _solve_task(job))
            return
        self.pending[key] = ("future", fut)

    def finished(self) -> Iterator[tuple[Any, dict[str, Any]]]:
        """Yield (key, point) as tasks finish, until none is pending."""
        while self.pending:
            ready = [k for k, (kind, _) in self.pending.items() if kind == "done"]
            if ready:
                key = ready[0]
                _, value = self.pending.pop(key)
                yield key, value
                continue
            futures = {v: k for k, (_, v) in self.pending.items()}
            if self.client is not None:
                from distributed import wait

                done = wait(list(futures), return_when="FIRST_COMPLETED").done
            else:
                from concurrent.futures import FIRST_COMPLETED, wait

                done = wait(list(futures), return_when=FIRST_COMPLETED).done
            for fut in done:
                key = futures[fut]
                self.pending.pop(key)
                try:
                    value = fut.result()
                except Exception as exc:
                    signals.check()
                    raise RunFailed(
                        f"tradeoff: the point {key} could not be solved ({exc})"
                    ) from None
                yield key, value
                signals.check()

    def close(self, cancel: bool = False) -> None:
        if self.pool is not None:
            if cancel:
                forking.end_pool(self.pool)
            else:
                self.pool.shutdown(wait=True)
        if self.client is not None:
            if cancel:
                self.client.cancel([v for _, v in self.pending.values() if _ == "future"])
            self.client.close()


# ------------------------------------------------------------------ the run


@dataclass(frozen=True)
class TradeoffResult:
    """A finished trade-off run.

    Attributes
    ----------
    spec : TradeoffSpec
    points : list of dict
        Every point (anchors, fronts, passive), as :func:`solve_point` describes them.
    grids : dict
        Front -> its epsilon values, loose to tight.
    wall_s : float
    intervals : pandas.DataFrame
        Monte Carlo intervals of the comfort at some points (:func:`scatter_intervals`).
    """

    spec: TradeoffSpec
    points: list[dict[str, Any]]
    grids: dict[str, list[float]]
    wall_s: float
    intervals: pd.DataFrame = field(default_factory=pd.DataFrame)

    def to_pandas(self) -> pd.DataFrame:
        """One row per point: :data:`COLUMNS` (SI units, documented in ``COLUMNS``)."""
        return points_frame(self.points, self.spec)

    def ablation(self) -> pd.DataFrame:
        """The AFC-weight ablation: one row per fixed H and plant (:data:`ABLATION_COLUMNS`)."""
        return ablation_frame(self.points, self.spec)


#: Columns of ``ablation.csv`` -> (unit, description).
ABLATION_COLUMNS: dict[str, tuple[str, str]] = {
    "H": ("1", "the AFC weight, held fixed while the other gains were tuned"),
    "plant": ("", "nominal, or the plant the nominal-tuned design is judged on"),
    "status": ("", "the tuning's status at the nominal plant (ok, infeasible, failed)"),
    "ipopt_status": ("", "Ipopt's return status of that tuning (the same on every plant)"),
    "iterations": ("1", "Ipopt iterations of that tuning (the same on every plant)"),
    "cost": ("1", "comfort cost relative to passive on that plant (1 = passive)"),
    "comfort": ("m/s^2", "the comfort metric on the random road on that plant"),
    "feasible": ("", "the design meets every limit on that plant"),
    "violated": ("", "the limits it breaks there"),
    "verdict": ("", "margin verdict on that plant"),
    "disk_margin_force": ("1", "disk margin of the force loop on that plant"),
    "disk_margin_outer": ("1", "disk margin of the outer loop on that plant"),
}


def ablation_frame(points: list[dict[str, Any]], spec: TradeoffSpec) -> pd.DataFrame:
    """The ablation points as the table of :data:`ABLATION_COLUMNS`."""
    comfort = COMFORT_METRICS[spec.cost]
    rows = []
    for p in points:
        if p["front"] != "ablation":
            continue
        h = float(p.get("fixed", {}).get("H", math.nan))
        solver = {
            "ipopt_status": p.get("ipopt_status", ""),
            "iterations": int(p.get("iterations", 0)),
        }
        rows.append(
            {
                "H": h,
                "plant": "nominal",
                "status": p["status"],
                **solver,
                "cost": float(p.get("cost", math.nan)),
                "comfort": p.get("metrics", {}).get(comfort, math.nan),
                "feasible": p["status"] == "ok",
                "violated": ", ".join(p.get("violated", [])),
                "verdict": p.get("verdict", ""),
                "disk_margin_force": p.get("disk_margin_force", math.nan),
                "disk_margin_outer": p.get("disk_margin_outer", math.nan),
            }
        )
        for label, q in p.get("plants", {}).items():
            rows.append(
                {
                    "H": h,
                    "plant": label,
                    "status": p["status"],
                    **solver,
                    "cost": q["cost"],
                    "comfort": q["comfort"],
                    "feasible": bool(q["feasible"]),
                    "violated": ", ".join(q["violated"]),
                    "verdict": q["verdict"],
                    "disk_margin_force": q["disk_margin_force"],
                    "disk_margin_outer": q["disk_margin_outer"],
                }
            )
    return pd.DataFrame(rows, columns=list(ABLATION_COLUMNS))


#: Columns of ``fronts.parquet`` -> (unit, description).
COLUMNS: dict[str, tuple[str, str]] = {
    "controller": ("", "controller name (passive: the passive suspension on the same axes)"),
    "front": (
        "",
        "rattle, road_holding, anchor (the default limits alone), ablation (AF-AFC with H "
        "fixed), passive, nominal (the untuned AF-AFC) or paper (the paper's design as "
        "printed)",
    ),
    "index": ("", "position on the front's epsilon grid, 0 = loosest"),
    "epsilon": ("1", "the front's bound on its quantity (NaN for anchor and passive)"),
    "status": ("", "ok, infeasible, failed or not attempted"),
    "dominated": (
        "",
        "another ok point of the same front, or the controller's anchor, is no worse in comfort "
        "and in the front's quantity and better in one",
    ),
    "ipopt_status": ("", "Ipopt's return status"),
    "cost": ("1", "comfort cost relative to passive (1 = passive)"),
    "comfort": ("m/s^2", "the comfort metric of the cost on the random road"),
    "iso2631_awk": ("m/s^2", "ISO 2631-1 Wk-weighted RMS body acceleration"),
    "rms_body_acc": ("m/s^2", "RMS body acceleration"),
    "rattle_space_use": ("1", "peak |zs - zu| / rattle space on the random road"),
    "rms_dyn_tyre_load_ratio": ("1", "RMS dynamic tyre load / static load on the random road"),
    "lift_off_ratio": ("1", "peak k_t (zu - zr) / static load on the random road"),
    "peak_force": ("N", "peak |f_a| on the random road"),
    "mean_hydraulic_power": ("W", "mean P_s |Q_L| on the random road"),
    "mean_hydraulic_power_above_idle": ("W", "the same above the zero-command hardware's"),
    "worst_constraint_margin": ("1", "smallest limit/value - 1 over the point's constraints"),
    "verdict": ("", "margin verdict at the nominal plant: robust, fragile or unstable"),
    "disk_margin_force": ("1", "disk margin of the force loop at the nominal plant"),
    "disk_margin_outer": ("1", "disk margin of the outer loop at the nominal plant"),
    "min_damping": ("1", "smallest damping ratio of the closed-loop poles"),
    "iterations": ("", "Ipopt iterations"),
    "wall_s": ("s", "wall time of the point's tuning"),
    "gains": ("", "the tuned gains, JSON"),
    "message": ("", "what the tuning said"),
}


def points_frame(points: list[dict[str, Any]], spec: TradeoffSpec) -> pd.DataFrame:
    """The points as the table of :data:`COLUMNS`."""
    comfort = COMFORT_METRICS[spec.cost]
    rows = []
    for p in points:
        m = p.get("metrics", {})
        margins = [
            c["limit"] / c["value"] - 1.0
            for c in p.get("constraints", {}).values()
            if c.get("value") and c.get("limit") is not None and c["value"] > 0
        ]
        rows.append(
            {
                "controller": p["controller"],
                "front": p["front"],
                "index": int(p["index"]),
                "epsilon": math.nan if p.get("epsilon") is None else float(p["epsilon"]),
                "status": p["status"],
                "dominated": False,
                "ipopt_status": p.get("ipopt_status", ""),
                "cost": float(p.get("cost", math.nan)),
                "comfort": m.get(comfort, math.nan),
                **{
                    k: m.get(k, math.nan)
                    for k in (
                        "iso2631_awk",
                        "rms_body_acc",
                        "rattle_space_use",
                        "rms_dyn_tyre_load_ratio",
                        "lift_off_ratio",
                        "peak_force",
                        "mean_hydraulic_power",
                        "mean_hydraulic_power_above_idle",
                    )
                },
                "worst_constraint_margin": min(margins) if margins else math.nan,
                "verdict": p.get("verdict", ""),
                "disk_margin_force": p.get("disk_margin_force", math.nan),
                "disk_margin_outer": p.get("disk_margin_outer", math.nan),
                "min_damping": p.get("min_damping", math.nan),
                "iterations": int(p.get("iterations", 0)),
                "wall_s": float(p.get("wall_s", 0.0)),
                "gains": json.dumps(p.get("gains", {}), sort_keys=True),
                "message": p.get("message", ""),
            }
        )
    df = pd.DataFrame(rows, columns=list(COLUMNS))
    anchors = df[(df.front == "anchor") & (df.status == "ok")]
    for (ctrl, front), g in df[df.front.isin(tuple(FRONTS))].groupby(["controller", "front"]):
        q = FRONTS[front].quantity
        ok = g[g.status == "ok"]
        # the anchor is the comfort end of both fronts: it takes part as a competitor
        rivals = pd.concat([ok, anchors[anchors.controller == ctrl]])
        for i, row in ok.iterrows():
            no_worse = (rivals.cost <= row.cost + 1e-9) & (rivals[q] <= row[q] + 1e-9)
            better = (rivals.cost < row.cost - 1e-9) | (rivals[q] < row[q] - 1e-9)
            beaten = rivals[(rivals.index != i) & no_worse & better]
            df.loc[i, "dominated"] = not beaten.empty
    return df


def _hash(identity: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()


def run_tradeoff(
    spec: TradeoffSpec,
    folder: str | Path,
    workers: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    log: Callable[[str], None] | None = None,
    force: bool = False,
) -> TradeoffResult:
    """Trace the fronts of ``spec`` (module docstring).

    Each point is written to ``<folder>/points/`` as it finishes.

    Parameters
    ----------
    spec : TradeoffSpec
    folder : path
        Working folder of the run (``run.json``, ``points/``); the caller writes the
        results (``fronts.parquet``, figures) from the returned :class:`TradeoffResult`.
    workers : int
        Local worker processes (1: this process). Ignored with ``scheduler``.
    scheduler : str or None
        Address of a Dask scheduler to run the points on.
    resume : bool
        Finish the run stored in ``folder`` (same spec required); finished points are kept.
    log : callable, optional
        Receives one line per finished point.
    force : bool
        ``folder`` may hold another run of this tool: its files are replaced (never files
        the tool did not write).

    Raises
    ------
    UserError
        ``folder`` holds another run, or ``resume`` without a matching run.
    RunFailed
        No anchor is feasible, or a point's evaluation raised.
    """
    t0 = time.perf_counter()
    folder = Path(folder)
    log = log or (lambda line: None)
    identity = spec.identity()
    _prepare(folder, identity, resume, force)
    passive = passive_point(spec)
    stored = _load_points(folder) if resume else {}
    ex = _Executor(workers, scheduler)
    points: dict[tuple[str, str, int], dict[str, Any]] = {}
    saved = _Saver(folder, log)
    try:
        anchors = _solve_anchors(ex, spec, stored, saved)
        points.update({(c, "anchor", 0): anchors[c] for c in spec.controllers})
        ends = _solve_ends(ex, spec, stored, saved, anchors)
        points.update({(c, f, -1): p for (c, f), p in ends.items()})
        grids = {f: epsilon_grid(spec, f, anchors, passive, ends) for f in spec.fronts}
        chains = _chains(spec, grids, anchors, ends, stored)
        for chain in chains.values():
            _submit_next(ex, spec, chain)
        if spec.runs_ablation:
            points.update(_submit_ablation(ex, spec, stored, anchors[ABLATION_CONTROLLER]))
        points.update(_walk_fronts(ex, spec, chains, saved))
        _resolve_anchors(ex, spec, chains, anchors, saved)
        points.update({(c, "anchor", 0): anchors[c] for c in spec.controllers})
    except BaseException:
        ex.close(cancel=True)
        raise
    ex.close()
    for chain in chains.values():
        for k, p in chain.points.items():
            if p["status"] == "not attempted":
                _save(folder, p)
            points[(chain.controller, chain.front, k)] = p
    ordered = [points[k] for k in sorted(points, key=_order(spec))]
    ordered += [passive, *reference_points(spec)]
    result = TradeoffResult(spec, ordered, grids, time.perf_counter() - t0)
    if spec.mc_samples:
        result = replace(result, intervals=scatter_intervals(result, spec.mc_samples))
    return replace(result, wall_s=time.perf_counter() - t0)


@dataclass
class _Saver:
    """Writes a finished point to ``<folder>/points/`` and logs its line."""

    folder: Path
    log: Callable[[str], None]

    def __call__(self, point: dict[str, Any]) -> None:
        _save(self.folder, point)
        self.log(_line(point))


def _solve_anchors(ex: _Executor, spec: TradeoffSpec, stored: dict, saved: _Saver) -> dict:
    """Each controller's anchor: the tuning at the default limits (stored ones kept)."""
    anchors = {}
    for c in spec.controllers:
        key = (c, "anchor", 0)
        if key in stored:
            anchors[c] = stored[key]
        else:
            ex.submit(key, (spec, c, None, 0, None, None, None, None))
    for key, point in ex.finished():
        saved(point)
        anchors[key[0]] = point
    return anchors


def _solve_ends(
    ex: _Executor, spec: TradeoffSpec, stored: dict, saved: _Saver, anchors: dict
) -> dict[tuple[str, str], dict[str, Any]]:
    """The tight end of each front: the front's quantity itself minimised, from the anchor."""
    ends: dict[tuple[str, str], dict[str, Any]] = {}
    for c in spec.controllers:
        for f in spec.fronts:
            key = (c, f, -1)
            if key in stored:
                ends[(c, f)] = stored[key]
            else:
                z0 = anchors[c].get("z") or None
                ex.submit(key, (spec, c, f, -1, None, z0, None, FRONTS[f].quantity))
    for key, point in ex.finished():
        saved(point)
        ends[(key[0], key[1])] = point
    return ends


def _chains(
    spec: TradeoffSpec, grids: dict, anchors: dict, ends: dict, stored: dict
) -> dict[tuple[str, str], _Chain]:
    """One warm-started chain per controller and front.

    Each holds the stored points of its grid (a stored point of another grid is solved again).
    """
    chains = {}
    for c in spec.controllers:
        for f in spec.fronts:
            chain = _Chain(c, f, grids[f], anchors[c], ends[(c, f)])
            chain.points = {
                k[2]: v
                for k, v in stored.items()
                if k[0] == c and k[1] == f and 0 <= k[2] < len(grids[f])
                and _same_bound(v.get("epsilon"), grids[f][k[2]])
            }  # fmt: skip
            chains[(c, f)] = chain
    return chains


def _submit_ablation(ex: _Executor, spec: TradeoffSpec, stored: dict, anchor: dict) -> dict:
    """Submit the AFC-weight ablation; returns its stored points.

    Each fixed weight starts from the anchor's design (feasible, tuned with H free).
    """
    points = {}
    warm = dict(anchor["gains"]) if anchor["status"] == "ok" else None
    for i, h in enumerate(spec.ablation):
        key = (ABLATION_CONTROLLER, "ablation", i)
        if key in stored:
            points[key] = stored[key]
        else:
            held = {"H": float(h)}
            ex.submit(key, (spec, ABLATION_CONTROLLER, "ablation", i, None, None, held, None, warm))
    return points


def _walk_fronts(ex: _Executor, spec: TradeoffSpec, chains: dict, saved: _Saver) -> dict:
    """Collect the chains' points and the ablation's; returns the ablation's.

    Each finished point of a chain submits the chain's next; the chains hold their points.
    """
    points = {}
    for key, point in ex.finished():
        c, f, k = key
        if f == "ablation":
            points[key] = point
            saved(point)
            continue
        chain = chains[(c, f)]
        old = chain.points.get(k)
        if old is None or _better(point, old):
            chain.points[k] = point
            _save(saved.folder, point)
        saved.log(_line(point))
        _submit_next(ex, spec, chain)
    return points


def _resolve_anchors(
    ex: _Executor, spec: TradeoffSpec, chains: dict, anchors: dict, saved: _Saver
) -> None:
    """Solve an anchor again from the best point of its fronts when that point beats it.

    That point is feasible for the anchor's problem: the fronts only add a bound.
    """
    for c in spec.controllers:
        best = min(
            (
                p
                for ch in chains.values()
                if ch.controller == c
                for p in ch.points.values()
                if p["status"] == "ok"
            ),
            key=lambda p: p["cost"],
            default=None,
        )
        a = anchors[c]
        if best is not None and (a["status"] != "ok" or best["cost"] < a["cost"] - 1e-9):
            ex.submit((c, "anchor", 0), (spec, c, None, 0, None, best["z"], None, None))
    for key, point in ex.finished():
        if _better(point, anchors[key[0]]):
            point["message"] = (
                f"{point['message']}; re-solved from a better point of its fronts"
            ).strip("; ")
            anchors[key[0]] = point
            saved(point)


def scatter_intervals(
    result: TradeoffResult, n: int = MC_SAMPLES, per_front: int = MC_POINTS_PER_FRONT
) -> pd.DataFrame:
    """Monte Carlo 95 % intervals of the comfort at some points of the fronts.

    At the anchors and at ``per_front`` ok points of each front (the loosest, the tightest
    and the middle one): the same scattered
    plants (the Monte Carlo's default scatter, random sampler, seed 0) for every design, on
    the fronts' random road, through the Monte Carlo's kernel.

    Returns
    -------
    pandas.DataFrame
        ``controller``, ``front``, ``index``, ``n``, ``comfort_mean``, ``comfort_ci_low``,
        ``comfort_ci_high`` (m/s^2, t-interval of the mean), ``unstable`` (linearised
        loops unstable, of ``n``), ``failed`` (diverged or failed runs).
    """
    from suspension_study.study.montecarlo.evaluation import (
        ChunkTask,
        build_payload,
        evaluate_chunk,
    )
    from suspension_study.study.montecarlo.sampling import default_scatter, draw_samples
    from suspension_study.study.montecarlo.spec import MonteCarloSpec
    from suspension_study.study.montecarlo.statistics import mean_ci

    spec = result.spec
    chosen = _interval_points(result, per_front)
    columns = [
        "controller",
        "front",
        "index",
        "n",
        "comfort_mean",
        "comfort_ci_low",
        "comfort_ci_high",
        "unstable",
        "failed",
    ]
    if not chosen:
        return pd.DataFrame(columns=columns)
    settings = spec.settings
    scatter = default_scatter(settings.params)
    samples = draw_samples(scatter, n, "random", 0)
    mc = MonteCarloSpec(
        n=n,
        scatter=scatter,
        settings=settings,
        controllers=(chosen[0]["controller"],),
        scenarios=(spec.scenario,),
        duration=spec.duration,
    )
    jobs = {}
    for k, p in enumerate(chosen):
        loop, _ = loops_for(p["controller"], settings)
        jobs[f"{k}"] = (loop, loop.gain_vector(p["gains"]))
    payload = build_payload(mc, jobs, f"tradeoff-{_hash(spec.identity())[:12]}", n)
    df = evaluate_chunk(payload, ChunkTask(0, 0, n, samples.P))
    comfort = COMFORT_METRICS[spec.cost]
    rows = []
    for k, p in enumerate(chosen):
        g = df[df["controller"] == f"{k}"]
        m, lo, hi = mean_ci(g[comfort].to_numpy(dtype=float)[np.isfinite(g[comfort])])
        rows.append(
            {
                "controller": p["controller"],
                "front": p["front"],
                "index": p["index"],
                "n": n,
                "comfort_mean": m,
                "comfort_ci_low": lo,
                "comfort_ci_high": hi,
                "unstable": int((g["status"] == "unstable").sum()),
                "failed": int(g["status"].isin(("diverged", "failed")).sum()),
            }
        )
    return pd.DataFrame(rows, columns=columns)


def _interval_points(result: TradeoffResult, per_front: int) -> list[dict[str, Any]]:
    """The points :func:`scatter_intervals` evaluates.

    Every ok anchor, then per controller and front the loosest, the middle and the tightest
    ok point (at most ``per_front``).
    """
    chosen = [p for p in result.points if p["front"] == "anchor" and p["status"] == "ok"]
    for c in result.spec.controllers:
        for f in result.spec.fronts:
            ok = sorted(
                (
                    p
                    for p in result.points
                    if p["controller"] == c and p["front"] == f and p["status"] == "ok"
                ),
                key=lambda p: p["index"],
            )
            if ok:
                picks = {0, len(ok) - 1, (len(ok) - 1) // 2}
                chosen += [ok[i] for i in sorted(picks)][:per_front]
    return chosen


def headline(result: TradeoffResult, table: pd.DataFrame | None = None) -> dict[str, Any]:
    """Who gives the best comfort, with ties called ties.

    At the default limits (the anchors) and at equal rattle-space use and tyre load (the
    shared grid points).

    Two designs whose comfort differs by less than :data:`TIE` (relative) tie.

    Returns
    -------
    dict
        ``default``: {``best``: names, ``comfort``: {controller: value}}; per front: a list
        over the grid of {``epsilon``, ``best``: names, ``comfort``: {controller: value}}
        (only ok points; a controller without an ok point there is absent).
    """
    df = result.to_pandas() if table is None else table
    out: dict[str, Any] = {}
    anchors = df[(df["front"] == "anchor") & (df["status"] == "ok")]
    out["default"] = _ranked(dict(zip(anchors["controller"], anchors["comfort"], strict=True)))
    for f in result.spec.fronts:
        rows = []
        d = df[(df["front"] == f) & (df["status"] == "ok")]
        for k, eps in enumerate(result.grids.get(f, [])):
            at = d[d["index"] == k]
            rows.append(
                {"epsilon": eps, **_ranked(dict(zip(at["controller"], at["comfort"], strict=True)))}
            )
        out[f] = rows
    return out


#: Relative difference of comfort below which two designs tie: 0.5 %. A tuning stops when
#: its cost changes by less than 1e-4 relative per iteration at a scaled optimality error of
#: 1e-2 (not at an exact optimum), and the KS aggregates of its peak limits sit up to ~2 %
#: inside the true limits; a difference smaller than this is not one between the controllers.
TIE = 0.005


def _ranked(values: dict[str, float]) -> dict[str, Any]:
    finite = {k: float(v) for k, v in values.items() if np.isfinite(v)}
    if not finite:
        return {"best": [], "comfort": {}}
    low = min(finite.values())
    best = [k for k, v in finite.items() if v <= low * (1 + TIE)]
    return {"best": best, "comfort": finite}


def write_results(result: TradeoffResult, folder: str | Path) -> pd.DataFrame:
    """Write the results of a trade-off run into ``folder``; returns the table.

    ``fronts.parquet`` (the table of :data:`COLUMNS`), ``ablation.csv``, ``intervals.csv``
    and ``fronts.json`` (the spec, the grids, the headline, the column descriptions and
    every point).
    """
    from suspension_study.study.infra.output import atomic_paths, write_json

    folder = Path(folder)
    df = result.to_pandas()
    names = [folder / "fronts.parquet", folder / "ablation.csv", folder / "intervals.csv"]
    with atomic_paths(names) as (tmp, tmp_ab, tmp_iv):
        df.to_parquet(tmp, index=False)
        result.ablation().to_csv(tmp_ab, index=False)
        result.intervals.to_csv(tmp_iv, index=False)
    write_json(
        folder / "fronts.json",
        {
            "format": RUN_FORMAT,
            "identity": result.spec.identity(),
            "grids": result.grids,
            "wall_s": result.wall_s,
            "headline": headline(result, df),
            "tie": TIE,
            "columns": {k: {"unit": u, "description": d} for k, (u, d) in COLUMNS.items()},
            "ablation_columns": {
                k: {"unit": u, "description": d} for k, (u, d) in ABLATION_COLUMNS.items()
            },
            "points": result.points,
        },
    )
    return df


def _order(spec: TradeoffSpec) -> Callable[[tuple[str, str, int]], tuple]:
    fronts = ["anchor", *spec.fronts, "ablation"]

    def key(k: tuple[str, str, int]) -> tuple:
        return (spec.controllers.index(k[0]), fronts.index(k[1]), k[2])

    return key


def _better(new: dict[str, Any], old: dict[str, Any]) -> bool:
    """A repaired point replaces the earlier one only if it is ok and no worse."""
    if new["status"] != "ok":
        return old["status"] != "ok" and new["status"] == "infeasible"
    return old["status"] != "ok" or new["cost"] <= old["cost"]


def _submit_next(ex: _Executor, spec: TradeoffSpec, chain: _Chain) -> None:
    task = chain.next_task()
    if task is None:
        return
    k, eps, z, _why = task
    job = (spec, chain.controller, chain.front, k, eps, z, None, None)
    ex.submit((chain.controller, chain.front, k), job)


def _line(p: dict[str, Any]) -> str:
    what = "anchor" if p["front"] == "anchor" else f"{p['front']} #{p['index']}"
    if p["index"] == -1:
        what = f"{p['front']} tight end"
    if p["front"] == "ablation":
        what = f"AFC ablation, H = {p.get('fixed', {}).get('H', math.nan):g}"
    eps = "" if p.get("epsilon") is None else f" <= {p['epsilon']:.4g}"
    cost = p.get("cost", math.nan)
    return (
        f"   {p['controller']} {what}{eps}: {p['status']} ({p['ipopt_status']}), cost "
        f"{cost:.4f}, {p.get('iterations', 0)} iterations, {p.get('wall_s', 0.0):.1f} s"
    )


#: The files ``study tradeoff`` writes into its folder (points/ by pattern).
FILES: tuple[str, ...] = (
    "run.json",
    "fronts.parquet",
    "fronts.json",
    "fronts.png",
    "ablation.csv",
    "ablation.png",
    "intervals.csv",
    "manifest.json",
)
POINT_PATTERN = "points/*.json"


def _prepare(folder: Path, identity: dict[str, Any], resume: bool, force: bool = False) -> None:
    """Claim ``folder`` (:func:`study.infra.output.claim_out`) and write or check ``run.json``."""
    from suspension_study.study.infra.output import claim_out, write_json

    run_file = folder / "run.json"
    digest = _hash(identity)
    claim = claim_out(folder, "tradeoff", force or resume, notes=not resume)
    if resume and claim.state == "own" and claim.previous != "tradeoff":
        raise UserError(f"resume: {folder} holds a 'study {claim.previous}' run, not fronts")
    if force and not resume and claim.state == "own":
        claim.remove_owned()  # the earlier run's files; files this tool did not write stay
    if resume:
        if not run_file.is_file():
            raise UserError(f"resume: no trade-off run to resume in {folder} (run.json not found)")
        try:
            stored = json.loads(run_file.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise UserError(f"resume: cannot read {run_file} ({exc})") from None
        if not isinstance(stored, dict) or stored.get("hash") != digest:
            diffs = _differences(
                stored.get("identity", {}) if isinstance(stored, dict) else {}, identity
            )
            raise UserError(
                f"resume: arguments differ from the run stored in {run_file}: "
                + ("; ".join(diffs) or "another format")
            )
        claim.adopt(files=FILES, patterns=[POINT_PATTERN])
        return
    if run_file.exists() or (folder / "points").exists():
        raise UserError(
            f"out: {folder} already holds a trade-off run; add --resume to finish it, or "
            "choose another folder"
        )
    claim.check_replaceable(list(FILES))
    claim.adopt(files=FILES, patterns=[POINT_PATTERN])
    (folder / "points").mkdir(parents=True, exist_ok=True)
    write_json(run_file, {"format": RUN_FORMAT, "hash": digest, "identity": identity})


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    return [
        f"{k}: stored {old.get(k)!r}, now {new.get(k)!r}"
        for k in sorted(set(old) | set(new))
        if old.get(k) != new.get(k)
    ]


def _save(folder: Path, point: dict[str, Any]) -> None:
    from suspension_study.study.infra.output import write_json

    write_json(_point_file(folder, point["controller"], point["front"], point["index"]), point)


def _load_points(folder: Path) -> dict[tuple[str, str, int], dict[str, Any]]:
    """Finished points of an interrupted run; a damaged file is left to be solved again."""
    out = {}
    for path in sorted((folder / "points").glob("*.json")):
        try:
            p = json.loads(path.read_text(encoding="utf-8"))
            key = (p["controller"], p["front"], int(p["index"]))
        except (OSError, ValueError, KeyError, TypeError):
            path.unlink(missing_ok=True)
            continue
        out[key] = p
    return out
