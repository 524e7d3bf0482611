"""Gain-tuning problems on the symbolic closed loop: what to optimize, not how.

A :class:`TuningProblem` names the decision variables (a subset of a controller's gains with
bounds and scaling), the scenarios (roads with weights) and the limits. :func:`build_nlp`
turns it into CasADi expressions by calling the *same* rollout Function the simulator uses,
with the gains as symbols.

Cost: the weighted mean over scenarios of RMS body acceleration (or ISO 2631 Wk-weighted
RMS, ``cost="iso2631_awk"``, or the smooth form of a quantity of
:mod:`optimizers.constraints`, the tight end of a trade-off front) *relative to the passive
suspension on the same scenario*, so
1.0 means "as good as passive" and each scenario counts by its weight whatever its level. A
scenario of weight 0 is a check only: its constraints hold, it does not enter the cost.

Constraints: upper bounds on the quantities of :mod:`optimizers.constraints` (named as the
metrics of :mod:`models.metrics`), per scenario and plant, each ``<= 1`` after
normalisation. :class:`Limits` poses them; two kinds (:data:`LIMIT_KINDS`):

- ``physical`` (default): the vehicle's data. Peak |zs - zu| <= the plant's rattle space
  (``PlantParams.rattle_space``, or ``Limits.travel`` in m) on every scenario (on the step
  and the bump these are bump-stop checks); on random roads the RMS dynamic tyre load <=
  ``road_holding`` (1/3) of the static load (the 3-sigma rule: the dynamic load is nearly
  Gaussian there, so lift-off is a 3-sigma event, one-sided probability 0.13 %) and no
  lift-off (peak k_t (zu - zr) <= the static load); peak |f_a| <= ``force`` (2000 N); peak
  |p_L| <= P_s.
- ``passive-relative`` (the earlier default, kept to reproduce it): peak travel and, where
  passive lifts off, peak unloading within ``peak_allowance`` of the passive suspension's own
  peaks on the same scenario, lift-off ratio <= 1 elsewhere, and the force.

``Limits.bounds`` adds bounds of any quantity on named scenarios (the epsilon of a trade-off
front), and ``Limits.mean_power`` the mean hydraulic supply power P_s |Q_L| (|Q_L| smoothed as
sqrt(Q_L^2 + Q_EPS^2)).

With a measurement model (a loop built with non-ideal sensors) the rollout gets the sensor
noise of seed 0 and the loop's sensor parameters: the gains are tuned under that noise.

- disk margin (skew 0) of the force loop and of the outer loop >= ``Limits.disk_margin``
  (default 0.3), and damping ratio of every pole of the linearised closed loop >=
  ``Limits.min_damping`` (default 0.1; > 0 also means stable), at every plant parameter set
  of the problem and at ``TuningProblem.margin_params``: from the symbolic linearisation of
  the same step, :mod:`models.margins_symbolic` (KS over a frequency grid and over the poles,
  exact gradients).

The valve current needs no constraint: the controller saturates it at i_max.

Every constraint also carries its *real* value (the true peak in SI units, the grid disk
margin, the smallest damping ratio) and its limit, :attr:`NlpParts.values`, so that a failed
tuning names the violated constraint with numbers a user can check, not only the KS aggregate.

Structure (for fast evaluators): each scenario and plant is one :class:`RolloutBlock`, the
rollout of the loop and a Function ``post(Y)`` of the output rows it needs to that block's
raw cost, normalised constraints and real values; the NLP is the blocks' ``post`` of their
rollouts plus the margin constraints.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.controllers import Controller
from suspension_study.models.margins_symbolic import N_FREQ, margin_expressions
from suspension_study.models.parameters import PlantParams
from suspension_study.models.roads import Road, road_kind
from suspension_study.models.simulator import loop_inputs, road_inputs, rollout_function
from suspension_study.optimizers.constraints import QUANTITIES, quantity
from suspension_study.optimizers.costs import COSTS

Q_EPS = 1e-7  #: m^3/s, smoothing of |Q_L| in the power constraint (0.006 L/min)

#: The kinds of :class:`Limits` (module docstring).
LIMIT_KINDS: dict[str, str] = {
    "physical": (
        "vehicle data: the rattle space on every scenario, road holding on random roads, the "
        "actuator's force and pressure"
    ),
    "passive-relative": (
        "the passive suspension's own peaks on each scenario, plus an allowance (the earlier "
        "default)"
    ),
}

#: Default road-holding limit: RMS dynamic tyre load over the static load on random roads.
ROAD_HOLDING = 1.0 / 3.0


class TuningError(ValueError):
    """A tuning problem that cannot be posed (one-line message naming the field)."""


@dataclass(frozen=True)
class TuningScenario:
    """One road the tuning runs on.

    Attributes
    ----------
    name : str
    road : Road
    weight : float
        Weight in the cost (>= 0; 0: the scenario's constraints hold, it is not in the cost).
    """

    name: str
    road: Road
    weight: float = 1.0


@dataclass(frozen=True)
class Bound:
    """An upper bound on one quantity (:data:`optimizers.constraints.QUANTITIES`).

    Attributes
    ----------
    quantity : str
        A name of the quantity table (``rattle_space_use``, ``rms_dyn_tyre_load_ratio``,
        ``lift_off_ratio``, ``peak_susp_defl``, ``peak_force``, ``max_pressure_ratio``).
    upper : float
        The bound, in the quantity's unit (> 0).
    scenario : str or None
        The scenario it holds on (None: every scenario).
    """

    quantity: str
    upper: float
    scenario: str | None = None


@dataclass(frozen=True)
class Limits:
    """Constraint settings (module docstring).

    Attributes
    ----------
    kind : {'physical', 'passive-relative'}
        How the peak limits are posed (:data:`LIMIT_KINDS`).
    travel : float or None
        Peak suspension deflection limit in m (None: the plant's rattle space with
        ``physical``, passive's peak times ``1 + peak_allowance`` with ``passive-relative``).
    road_holding : float or None
        ``physical``: limit of the RMS dynamic tyre load over the static load on random
        roads (default 1/3, the 3-sigma rule; None: none).
    lift_off : bool
        No tyre lift-off: ``physical``, peak k_t (zu - zr) <= static load on random roads;
        ``passive-relative``, on every scenario (or no worse than passive where passive lifts
        off).
    force : float or None
        Peak actuator force limit, N (None: no force constraint).
    pressure : bool
        Peak |p_L| <= P_s on every scenario (``physical``).
    travel_factor : float
        Multiplier of the travel limit (for Pareto sweeps; 1 = the limit itself).
    peak_allowance : float
        ``passive-relative`` only: fraction by which the peaks referenced to the passive
        suspension may exceed passive's, >= 0 (default 0.05: the active hardware with its
        controller switched off already exceeds passive's peaks on the 6 cm step).
    mean_power : float or None
        Limit of the mean hydraulic supply power P_s |Q_L| on every scenario, W (None: none).
    bounds : tuple of Bound
        Further bounds (the epsilon constraints of a trade-off front).
    disk_margin : float or None
        Smallest disk margin (skew 0) of the force loop and of the outer loop, in (0, 2)
        (None: no disk-margin constraint).
    min_damping : float or None
        Smallest damping ratio of the linearised closed-loop poles, in [0, 1) (None: none).
    margin_freqs : int
        Frequencies of the disk-margin grid (log-spaced, 0.01 Hz to Nyquist).
    """

    kind: str = "physical"
    travel: float | None = None
    road_holding: float | None = ROAD_HOLDING
    lift_off: bool = True
    force: float | None = 2000.0
    pressure: bool = True
    travel_factor: float = 1.0
    peak_allowance: float = 0.05
    mean_power: float | None = None
    bounds: tuple[Bound, ...] = ()
    disk_margin: float | None = 0.3
    min_damping: float | None = 0.1
    margin_freqs: int = N_FREQ

    def describe(self) -> dict:
        """JSON-able summary: kind, every limit by name with its value (SI units)."""
        return {
            "kind": self.kind,
            "travel_m": self.travel,
            "road_holding": self.road_holding if self.kind == "physical" else None,
            "lift_off": self.lift_off,
            "force_N": self.force,
            "pressure": self.pressure if self.kind == "physical" else False,
            "travel_factor": self.travel_factor,
            "peak_allowance": self.peak_allowance if self.kind == "passive-relative" else None,
            "mean_power_W": self.mean_power,
            "bounds": [
                {"quantity": b.quantity, "upper": b.upper, "scenario": b.scenario}
                for b in self.bounds
            ],
            "disk_margin": self.disk_margin,
            "min_damping": self.min_damping,
            "margin_freqs": self.margin_freqs,
        }


@dataclass(frozen=True)
class Decision:
    """One decision variable: a gain with bounds and scaling.

    ``scale='log'``: z = log(gain); ``'linear'``: z = (gain - lower)/(upper - lower).
    """

    name: str
    lower: float
    upper: float
    start: float
    scale: str = "log"

    def to_z(self, value: float) -> float:
        """Scaled value of a physical gain."""
        if self.scale == "log":
            return float(np.log(value))
        return float((value - self.lower) / (self.upper - self.lower))

    def from_z(self, z):
        """Physical gain of a scaled value (numbers or CasADi symbols)."""
        if self.scale == "log":
            return np.exp(z) if isinstance(z, (float, np.floating)) else ca.exp(z)
        return self.lower + (self.upper - self.lower) * z

    @property
    def z_bounds(self) -> tuple[float, float]:
        """Bounds of the scaled variable."""
        return (self.to_z(self.lower), self.to_z(self.upper))


@dataclass(frozen=True)
class TuningProblem:
    """What to tune: controller, decision variables, scenarios, cost and limits.

    Attributes
    ----------
    controller : Controller
    decisions : tuple of Decision
    fixed_gains : dict
        Values of the gains that are not tuned.
    scenarios : tuple of TuningScenario
    params : tuple of PlantParams
        One parameter set (nominal tuning) or several (robust tuning: the cost is the mean
        over them, the constraints hold for each).
    cost : {'rms_body_acc', 'iso2631_awk'}
    limits : Limits
    margin_params : tuple of PlantParams
        Further parameter sets at which the margin and damping constraints must hold (robust
        tuning adds the nominal plant here); they always hold at each of ``params``.
    """

    controller: Controller
    decisions: tuple[Decision, ...]
    fixed_gains: dict[str, float]
    scenarios: tuple[TuningScenario, ...]
    params: tuple[PlantParams, ...]
    cost: str = "rms_body_acc"
    limits: Limits = field(default_factory=Limits)
    margin_params: tuple[PlantParams, ...] = ()

    def __post_init__(self) -> None:
        if not self.decisions:
            raise TuningError(f"tune: controller {self.controller.name!r} has nothing to tune")
        user = tuple(s.name for s in self.controller.user_gains)  # derived entries follow
        for d in self.decisions:
            if d.name not in user:
                raise TuningError(
                    f"{d.name}: unknown gain for {self.controller.name!r} "
                    f"(allowed: {', '.join(user)})"
                )
            if not (np.isfinite(d.lower) and np.isfinite(d.upper)) or d.lower >= d.upper:
                raise TuningError(
                    f"{d.name}: lower bound {d.lower} must be below upper bound {d.upper}"
                )
            if d.scale == "log" and d.lower <= 0:
                raise TuningError(f"{d.name}: log-scaled bounds must be > 0, got {d.lower}")
            if not d.lower <= d.start <= d.upper:
                raise TuningError(
                    f"{d.name}: start {d.start} outside its bounds [{d.lower}, {d.upper}]"
                )
        if self.cost not in COSTS and self.cost not in QUANTITIES:
            allowed = " or ".join(repr(c) for c in COSTS)
            raise TuningError(
                f"cost: must be {allowed} (or a quantity of optimizers.constraints), "
                f"got {self.cost!r}"
            )
        if not self.scenarios:
            raise TuningError("scenarios: at least one scenario is needed")
        for s in self.scenarios:
            if not np.isfinite(s.weight) or s.weight < 0:
                raise TuningError(f"scenarios.{s.name}.weight: must be >= 0, got {s.weight}")
        if not sum(s.weight for s in self.scenarios) > 0:
            raise TuningError("scenarios: at least one scenario needs a weight > 0 (the cost)")
        check_limits(self.limits, {s.name for s in self.scenarios})

    def start_z(self) -> np.ndarray:
        """Scaled start point."""
        return np.array([d.to_z(d.start) for d in self.decisions])

    def gains_of(self, z: np.ndarray) -> dict[str, float]:
        """Full gain dict (fixed + decoded decision variables) of a scaled point.

        Each gain is clipped to its bounds: Ipopt may end a hair outside them (its bounds are
        relaxed by ``bound_relax_factor``, 1e-8), which would give e.g. H = -1e-8.
        """
        out = dict(self.fixed_gains)
        for d, zi in zip(self.decisions, np.asarray(z, float), strict=True):
            out[d.name] = float(np.clip(d.from_z(float(zi)), d.lower, d.upper))
        return out


def check_limits(lim: Limits, scenarios: set[str] | None = None) -> None:
    """Raise :class:`TuningError` naming the field of a limit that cannot be posed
    (``scenarios``: the names a bound may refer to; None: not checked)."""
    if lim.kind not in LIMIT_KINDS:
        raise TuningError(f"limits.kind: must be one of {', '.join(LIMIT_KINDS)}, got {lim.kind!r}")
    if not np.isfinite(lim.travel_factor) or lim.travel_factor <= 0:
        raise TuningError(f"limits.travel_factor: must be > 0, got {lim.travel_factor}")
    if not np.isfinite(lim.peak_allowance) or not 0 <= lim.peak_allowance < 1:
        raise TuningError(f"limits.peak_allowance: must be in [0, 1), got {lim.peak_allowance}")
    for key in ("travel", "force", "mean_power", "road_holding"):
        v = getattr(lim, key)
        if v is not None and (isinstance(v, (bool, str)) or not np.isfinite(v) or v <= 0):
            unit = {"travel": " m", "force": " N", "mean_power": " W"}.get(key, "")
            raise TuningError(f"limits.{key}: must be > 0{unit}, got {v!r}")
    if lim.disk_margin is not None and not (0 < lim.disk_margin < 2):
        raise TuningError(f"limits.disk_margin: must be in (0, 2), got {lim.disk_margin}")
    if lim.min_damping is not None and not (0 <= lim.min_damping < 1):
        raise TuningError(f"limits.min_damping: must be in [0, 1), got {lim.min_damping}")
    if isinstance(lim.margin_freqs, bool) or not isinstance(lim.margin_freqs, int):
        raise TuningError(f"limits.margin_freqs: must be an integer, got {lim.margin_freqs!r}")
    if lim.margin_freqs < 10:
        raise TuningError(f"limits.margin_freqs: must be >= 10, got {lim.margin_freqs}")
    for b in lim.bounds:
        if b.quantity not in QUANTITIES:
            raise TuningError(
                f"limits.bounds: cannot bound {b.quantity!r} (allowed: {', '.join(QUANTITIES)})"
            )
        if not np.isfinite(b.upper) or b.upper <= 0:
            raise TuningError(f"limits.bounds.{b.quantity}: must be > 0, got {b.upper}")
        if b.scenario is not None and scenarios is not None and b.scenario not in scenarios:
            raise TuningError(
                f"limits.bounds.{b.quantity}: unknown scenario {b.scenario!r} "
                f"(allowed: {', '.join(sorted(scenarios))})"
            )


@dataclass(frozen=True, eq=False)
class RolloutBlock:
    """One scenario at one plant (or several, mapped): its rollout and what the NLP reads.

    ``post(Y) -> (raw_costs, constraints, values)`` takes the output rows :attr:`rows` of
    the rollout (``len(rows) x (N * n_params)``, the plants side by side) and returns the
    raw cost of each plant (m/s^2), the normalised constraints (each ``<= 1``) and their
    real values, in the order of the block's slice of :attr:`NlpParts.constraint_names`.

    Attributes
    ----------
    scenario : TuningScenario
    params : tuple of PlantParams
        The plants the rollout is mapped over (one column each).
    rollout : casadi.Function
        ``(x0, W, p, g) -> (X, Y)`` over the scenario's N periods (mapped over the plants
        when there are several).
    x0, w : numpy.ndarray
        Initial state and input rows of the rollout.
    p : numpy.ndarray
        Plant parameter vector(s), ``n_p x n_params``.
    rows : tuple of int
        Indices of the rollout's outputs ``post`` reads.
    post : casadi.Function
    cost_weights : numpy.ndarray
        Weight of each plant's raw cost in the NLP cost (weight / total weight / passive's
        value / number of plants).
    """

    scenario: TuningScenario
    params: tuple[PlantParams, ...]
    rollout: ca.Function
    x0: np.ndarray
    w: np.ndarray
    p: np.ndarray
    rows: tuple[int, ...]
    post: ca.Function
    cost_weights: np.ndarray


@dataclass(frozen=True, eq=False)
class NlpParts:
    """Symbolic NLP of a tuning problem.

    Attributes
    ----------
    z : casadi.MX
        Scaled decision variables.
    cost : casadi.MX
        Objective.
    constraints : casadi.MX
        Normalised constraints, each ``<= 1``.
    constraint_names : tuple of str
    scenario_costs : casadi.MX
        The per-scenario, per-parameter-set raw cost values (m/s^2), for reporting.
    reference : dict
        Passive reference values per scenario (rms, peak travel, lift-off ratio).
    values : casadi.MX
        The real value behind each constraint: true peak (m, 1, N) of the signal, grid disk
        margin, smallest damping ratio.
    limits : tuple of float
        The limit of each value.
    senses : tuple of str
        ``'<='`` (peaks) or ``'>='`` (margins, damping) for each constraint.
    margin_constraints : casadi.MX
        The margin and damping constraints alone (the last entries of ``constraints``), an
        expression without rollouts: cheap to evaluate (the margin-feasible start of
        :func:`optimizers.ipopt.solve`).
    margin_names : tuple of str
        ``disk_margin[...]`` / ``min_damping`` for each entry of ``margin_constraints``.
    blocks : tuple of RolloutBlock
        The rollouts behind the cost and the peak constraints (module docstring); their
        constraints come first, in block order, then the margin constraints.
    gains : casadi.MX
        The loop's gain vector ``g`` as a function of ``z``.
    quantities : tuple of str
        For each constraint, the quantity it bounds (:mod:`optimizers.constraints`, or
        ``disk_margin`` / ``min_damping`` / ``mean_hydraulic_power``).
    """

    z: ca.MX
    cost: ca.MX
    constraints: ca.MX
    constraint_names: tuple[str, ...]
    scenario_costs: ca.MX
    reference: dict
    values: ca.MX = field(default_factory=lambda: ca.MX(0, 1))
    limits: tuple[float, ...] = ()
    senses: tuple[str, ...] = ()
    margin_constraints: ca.MX = field(default_factory=lambda: ca.MX(0, 1))
    margin_names: tuple[str, ...] = ()
    blocks: tuple[RolloutBlock, ...] = ()
    gains: ca.MX = field(default_factory=lambda: ca.MX(0, 1))
    quantities: tuple[str, ...] = ()


def passive_reference(
    passive_loop: ClosedLoop, scenario: TuningScenario, params: PlantParams, cost: str
) -> dict[str, float]:
    """Cost value and peaks of the passive suspension on a scenario (numbers)."""
    w = road_inputs(scenario.road)
    roll = rollout_function(passive_loop, w.shape[1])
    _, y = roll(passive_loop.initial_state(), w, params.to_vector(), np.zeros(0))
    y = np.array(y)
    names = passive_loop.output_names
    acc = y[names.index("zs_ddot")]
    if cost in COSTS:
        value = COSTS[cost].numeric(acc, scenario.road.dt)
    else:  # a quantity as the cost: its smooth form, evaluated on passive's outputs
        q = QUANTITIES[cost]
        syms = {s: ca.MX.sym(s, 1, y.shape[1]) for s in q.signals}
        fn = ca.Function("passive_quantity", list(syms.values()), [q.normalised(syms, params, 1.0)])
        value = float(fn(*[y[names.index(s)] for s in q.signals]))
    lift = params.k_t * y[names.index("tyre_defl")] / params.static_tyre_load
    return {
        "cost": value,
        "peak_susp_defl": float(np.max(np.abs(y[names.index("susp_defl")]))),
        "lift_off_ratio": float(np.max(lift)),
    }


@dataclass(frozen=True)
class _Posed:
    """One bound as posed on one scenario and plant: quantity, limit, constraint name."""

    quantity: str
    limit: float
    name: str


def _fmt_limit(q: str, limit: float, params: PlantParams) -> str:
    unit = quantity(q).unit
    text = f"{limit:.4g}" + ("" if unit == "1" else f" {unit}")
    if q == "rattle_space_use":
        return f"peak |zs-zu| <= {limit * params.rattle_space:.4g} m ({text} x rattle space)"
    if q == "peak_susp_defl":
        return f"peak |zs-zu| <= {text}"
    if q == "lift_off_ratio":
        return f"k_t(zu-zr)/static load <= {text}"
    if q == "rms_dyn_tyre_load_ratio":
        return f"RMS dyn. tyre load/static <= {text}"
    if q == "peak_force":
        return f"peak |f_a| <= {text}"
    if q == "max_pressure_ratio":
        return f"peak |p_L| <= {text} P_s"
    return f"{q} <= {text}"


def posed_bounds(
    lim: Limits, scenario: TuningScenario, params: PlantParams, ref: dict[str, float], tag: str
) -> list[_Posed]:
    """The bounds ``lim`` puts on one scenario and plant (``ref``: passive's values there)."""
    out: list[tuple[str, str, float]] = []  # (constraint head, quantity, limit)
    random_road = road_kind(scenario.road.name) == "random"
    if lim.kind == "physical":
        if lim.travel is None:
            out.append(("travel", "rattle_space_use", lim.travel_factor))
        else:
            out.append(("travel", "peak_susp_defl", lim.travel * lim.travel_factor))
        if random_road and lim.road_holding is not None:
            out.append(("road_holding", "rms_dyn_tyre_load_ratio", float(lim.road_holding)))
        if random_road and lim.lift_off:
            out.append(("lift_off", "lift_off_ratio", 1.0))
        if lim.force is not None:
            out.append(("force", "peak_force", float(lim.force)))
        if lim.pressure:
            out.append(("pressure", "max_pressure_ratio", 1.0))
    else:
        allow = 1.0 + lim.peak_allowance
        travel = allow * ref["peak_susp_defl"] if lim.travel is None else float(lim.travel)
        out.append(("travel", "peak_susp_defl", travel * lim.travel_factor))
        if lim.lift_off:
            lift_ref = ref["lift_off_ratio"]
            out.append(("lift_off", "lift_off_ratio", allow * lift_ref if lift_ref > 1 else 1.0))
        if lim.force is not None:
            out.append(("force", "peak_force", float(lim.force)))
    for b in lim.bounds:
        if b.scenario is None or b.scenario == scenario.name:
            out.append((f"bound.{b.quantity}", b.quantity, float(b.upper)))
    return [
        _Posed(q, limit, f"{head}[{tag}] ({_fmt_limit(q, limit, params)})")
        for head, q, limit in out
    ]


def _post_function(
    loop: ClosedLoop,
    problem: TuningProblem,
    scenario: TuningScenario,
    posed: list[list[_Posed]],
    n: int,
) -> tuple[ca.Function, tuple[int, ...]]:
    """``post(Y) -> (raw costs, constraints, values)`` of one block and the rows it reads."""
    names = loop.output_names
    signals = {"zs_ddot"}
    if problem.cost in QUANTITIES:
        signals.update(QUANTITIES[problem.cost].signals)
    for plant in posed:
        for b in plant:
            signals.update(QUANTITIES[b.quantity].signals)
    if problem.limits.mean_power is not None:
        signals.add("q_valve")
    rows = tuple(sorted(names.index(sg) for sg in signals))
    y = ca.MX.sym("Y", len(rows), n * len(problem.params))
    raw, cons, vals = [], [], []
    for k, params in enumerate(problem.params):
        r = {names[i]: y[j, k * n : (k + 1) * n] for j, i in enumerate(rows)}
        if problem.cost in COSTS:
            raw.append(COSTS[problem.cost].symbolic(r["zs_ddot"], scenario.road.dt))
        else:  # minimise a quantity itself (the tight end of a trade-off front)
            raw.append(QUANTITIES[problem.cost].normalised(r, params, 1.0))
        for b in posed[k]:
            q = QUANTITIES[b.quantity]
            cons.append(q.normalised(r, params, b.limit))
            vals.append(q.value(r, params))
        if problem.limits.mean_power is not None:
            q_abs = ca.sqrt(r["q_valve"] ** 2 + Q_EPS**2)
            mean_p = params.P_s * ca.sum2(q_abs) / n
            cons.append(mean_p / problem.limits.mean_power)
            vals.append(mean_p)
    post = ca.Function(
        f"post_{scenario.name.replace('-', '_')}",
        [y],
        [ca.vertcat(*raw), ca.vertcat(*cons), ca.vertcat(*vals)],
        ["Y"],
        ["raw_costs", "constraints", "values"],
    )
    return post, rows


def build_nlp(
    problem: TuningProblem, loop: ClosedLoop, passive_loop: ClosedLoop, jit: bool = False
) -> NlpParts:
    """Symbolic cost and constraints of ``problem`` through ``loop``'s rollout.

    With ``jit`` the rollout Functions are compiled with the system C compiler
    (:func:`models.simulator.rollout_function`; their derivatives run compiled as well), so
    the NLP itself need not be compiled and may hold the damping callback.

    Raises
    ------
    TuningError
        If the limits are infeasible before solving (e.g. non-positive reference values).
    """
    z = ca.MX.sym("z", len(problem.decisions))
    g_values = dict(problem.fixed_gains)
    for i, d in enumerate(problem.decisions):
        g_values[d.name] = d.from_z(z[i])
    # derived entries (a designed realisation) follow the decisions through the controller's
    # Derivation: a Function with a finite-difference Jacobian (models.controllers)
    g = ca.vertcat(loop.controller.symbolic_gain_vector(g_values), loop.sensors.vector())
    n_par = len(problem.params)
    cost = 0
    rows_of = _ConstraintRows()
    raw, reference, blocks = [], {}, []
    for s in problem.scenarios:
        w = loop_inputs(loop, s.road)
        n = w.shape[1]
        roll = rollout_function(loop, n, jit)
        x0 = loop.initial_state(float(s.road.z_r[0]))
        p_cols = np.column_stack([q.to_vector() for q in problem.params])
        if n_par > 1:  # robust tuning: all parameter sets in one mapped call
            roll = roll.map(n_par)
        posed, weights = _scenario_bounds(problem, passive_loop, s, reference)
        post, rows = _post_function(loop, problem, s, posed, n)
        block = RolloutBlock(
            s, tuple(problem.params), roll, x0, w, p_cols, rows, post, np.array(weights)
        )
        blocks.append(block)
        # the rollout maps over p period by period: plant k's vector on each of its N columns
        # (a matrix of n_par columns would be repeated cyclically, one plant per period)
        _, y_all = roll(x0, w, np.repeat(p_cols, n, axis=1) if n_par > 1 else p_cols[:, 0], g)
        b_raw, b_cons, b_vals = post(y_all[list(rows), :])
        raw.append(b_raw)
        cost = cost + ca.dot(ca.DM(block.cost_weights), b_raw)
        rows_of.cons.append(b_cons)
        rows_of.values.append(b_vals)
        for k in range(n_par):
            for bound in posed[k]:
                rows_of.name(bound.name, bound.limit, "<=", bound.quantity)
            if problem.limits.mean_power is not None:
                tag = f"{s.name}#{k}" if n_par > 1 else s.name
                mp = problem.limits.mean_power
                rows_of.name(
                    f"power[{tag}] (mean P_s|Q_L| <= {mp:g} W)",
                    float(mp),
                    "<=",
                    "mean_hydraulic_power",
                )
    margin_cons, margin_names = _margin_rows(problem, loop, g, rows_of)
    return NlpParts(
        z=z,
        cost=cost,
        constraints=ca.vertcat(*rows_of.cons),
        constraint_names=tuple(rows_of.names),
        scenario_costs=ca.vertcat(*raw),
        reference=reference,
        values=ca.vertcat(*rows_of.values),
        limits=tuple(rows_of.limits),
        senses=tuple(rows_of.senses),
        margin_constraints=ca.vertcat(*margin_cons),
        margin_names=tuple(margin_names),
        blocks=tuple(blocks),
        gains=g,
        quantities=tuple(rows_of.quantities),
    )


@dataclass
class _ConstraintRows:
    """The constraint expressions of an NLP as they are built, and per row its name,
    limit, sense and quantity."""

    cons: list[ca.MX] = field(default_factory=list)
    values: list[ca.MX] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    limits: list[float] = field(default_factory=list)
    senses: list[str] = field(default_factory=list)
    quantities: list[str] = field(default_factory=list)

    def name(self, name: str, limit: float, sense: str, quantity: str) -> None:
        """Describe the next constraint row."""
        self.names.append(name)
        self.limits.append(limit)
        self.senses.append(sense)
        self.quantities.append(quantity)


def _scenario_bounds(
    problem: TuningProblem,
    passive_loop: ClosedLoop,
    s: TuningScenario,
    reference: dict[str, dict[str, float]],
) -> tuple[list[list[_Posed]], list[float]]:
    """The posed bounds and the cost weight of each plant on scenario ``s`` (the passive
    reference of each goes into ``reference``).

    Raises
    ------
    TuningError
        If the passive cost is not positive, or a passive-relative travel limit is 0.
    """
    total_w = sum(sc.weight for sc in problem.scenarios)
    n_par = len(problem.params)
    posed, weights = [], []
    for k, params in enumerate(problem.params):
        ref = passive_reference(passive_loop, s, params, problem.cost)
        reference[f"{s.name}#{k}"] = ref
        if not ref["cost"] > 0:
            raise TuningError(
                f"scenarios.{s.name}: the passive suspension's cost is {ref['cost']:.3g} on "
                "this road (a flat road?); the relative cost is undefined"
            )
        if problem.limits.kind == "passive-relative" and not ref["peak_susp_defl"] > 0:
            raise TuningError(
                f"limits.travel: the passive travel on {s.name} is 0, a limit relative to "
                "it is infeasible"
            )
        tag = f"{s.name}#{k}" if n_par > 1 else s.name
        posed.append(posed_bounds(problem.limits, s, params, ref, tag))
        weights.append(s.weight / total_w / n_par / ref["cost"])
    return posed, weights


def _margin_rows(
    problem: TuningProblem, loop: ClosedLoop, g: ca.MX, rows_of: _ConstraintRows
) -> tuple[list[ca.MX], list[str]]:
    """The disk-margin and damping constraints at the tuning's plants and the margin plants
    (appended to ``rows_of``); returns them again with their names, for the margin-feasible
    start."""
    lim = problem.limits
    margin_sets = tuple(problem.params) + tuple(problem.margin_params)
    margin_cons: list[ca.MX] = []
    margin_names: list[str] = []
    if loop.controller.step is None or (lim.disk_margin is None and lim.min_damping is None):
        return margin_cons, margin_names
    for k, params in enumerate(margin_sets):
        me = margin_expressions(
            loop, params.to_vector(), g, lim.disk_margin, lim.min_damping, lim.margin_freqs
        )
        tag = "" if len(margin_sets) == 1 else f"#{k}"
        if k >= len(problem.params):
            tag = f"#{params.name}"
        margin_cons.append(me.constraints)
        margin_names.extend(me.names)
        rows_of.cons.append(me.constraints)
        rows_of.values.append(me.values)
        for j, name in enumerate(me.names):
            rows_of.name(
                f"{name}{tag} (>= {me.limits[j]:g})", me.limits[j], ">=", name.split("[")[0]
            )
    return margin_cons, margin_names


def violations(
    parts: NlpParts, g: np.ndarray, values: np.ndarray, tol: float
) -> list[dict[str, float | str]]:
    """The constraints a point violates (normalised ``g > 1 + tol``), with real values.

    Returns
    -------
    list of dict
        ``name``, ``value`` (the real peak / margin / damping), ``limit``, ``sense``,
        ``normalised`` (the KS aggregate, <= 1 is feasible) and ``real_violated`` (whether
        the real value itself is beyond the limit, not only its smooth aggregate).
    """
    out = []
    for name, gi, v, lim, sense in zip(
        parts.constraint_names, g, values, parts.limits, parts.senses, strict=True
    ):
        if np.isfinite(gi) and gi <= 1 + tol:
            continue
        real = (v > lim) if sense == "<=" else (v < lim)
        out.append(
            {
                "name": name,
                "value": float(v),
                "limit": float(lim),
                "sense": sense,
                "normalised": float(gi),
                "real_violated": bool(real or not np.isfinite(v)),
            }
        )
    return out


def describe_violations(viol: list[dict]) -> str:
    """One line naming each violated constraint with its real value and limit."""
    parts = []
    for v in viol:
        rel = ">" if v["sense"] == "<=" else "<"
        head = v["name"].split(" (")[0]
        if v["real_violated"]:
            parts.append(f"{head}: {v['value']:.4g} {rel} limit {v['limit']:.4g}")
        else:
            parts.append(
                f"{head}: {v['value']:.4g} within limit {v['limit']:.4g} but its smooth "
                f"aggregate is {v['normalised']:.4f} > 1"
            )
    return "; ".join(parts)
