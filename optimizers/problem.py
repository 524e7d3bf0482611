"""Gain-tuning problems on the symbolic closed loop: what to optimise, not how.

A :class:`TuningProblem` names the decision variables (a subset of a controller's gains with
bounds and scaling), the scenarios (roads with weights) and the limits. :func:`build_nlp`
turns it into CasADi expressions by calling the *same* rollout Function the simulator uses,
with the gains as symbols.

Cost: the weighted mean over scenarios of RMS body acceleration (or ISO 2631 Wk-weighted
RMS, ``cost="iso2631_awk"``) *relative to the passive suspension on the same scenario*, so
1.0 means "as good as passive" and each scenario counts by its weight whatever its level.

Constraints (per scenario, each ``<= 1`` after normalisation), peaks aggregated with the
Kreisselmeier-Steinhauser function ``KS(v) = max(v) + log(sum(exp(rho*(v - max v))))/rho``
of the normalised signal (``rho = KS_RHO``), an upper bound of the true peak that is at most
``log(N)/rho`` (4 % of the limit at N = 5000) above it:

- travel: peak |zs - zu| <= the passive suspension's peak on that scenario (or a fixed
  travel limit in m);
- tyre lift-off: peak of k_t*(zu - zr)/static load <= 1, or the passive value where the
  passive suspension itself already lifts off (the paper's 6 cm step does);
- force: peak |f_a| <= f_limit (default 2000 N);
- hydraulic power (optional, ``Limits.mean_power``): mean of P_s |Q_L| <= the limit in W,
  |Q_L| smoothed as sqrt(Q_L^2 + Q_EPS^2).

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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.controllers import Controller
from suspension_study.models.margins_symbolic import N_FREQ, margin_expressions
from suspension_study.models.parameters import PlantParams
from suspension_study.models.roads import Road
from suspension_study.models.simulator import loop_inputs, road_inputs, rollout_function
from suspension_study.optimizers.costs import COSTS

KS_RHO = 200.0  #: sharpness of the KS peak aggregate on signals normalised by their limit
Q_EPS = 1e-7  #: m^3/s, smoothing of |Q_L| in the power constraint (0.006 L/min)


class TuningError(ValueError):
    """A tuning problem that cannot be posed (one-line message naming the field)."""


@dataclass(frozen=True)
class Scenario:
    """One road the cost is evaluated on.

    Attributes
    ----------
    name : str
    road : Road
    weight : float
        Weight in the cost (> 0).
    """

    name: str
    road: Road
    weight: float = 1.0


@dataclass(frozen=True)
class Limits:
    """Constraint settings.

    Attributes
    ----------
    travel : 'passive' or float
        Peak suspension deflection limit: the passive suspension's peak on each scenario, or a
        fixed value in m.
    tyre_lift_off : bool
        Constrain the tyre's dynamic load (no lift-off, or no worse than passive).
    force : float or None
        Peak actuator force limit, N (None: no force constraint).
    travel_factor : float
        Multiplier of the travel limit (for Pareto sweeps; 1 = the limit itself).
    peak_allowance : float
        Fraction by which the peaks referenced to the passive suspension (travel with
        ``travel='passive'``, lift-off where passive lifts off) may exceed passive's, >= 0.
        Default 0.05: the active hardware with its controller switched off already exceeds
        passive's peaks on the 6 cm step (docs/MODEL.md), so 0 poses a problem no design of
        some controllers can meet.
    mean_power : float or None
        Limit of the mean hydraulic supply power P_s |Q_L| on every scenario, W (None: none).
    disk_margin : float or None
        Smallest disk margin (skew 0) of the force loop and of the outer loop, in (0, 2)
        (None: no disk-margin constraint).
    min_damping : float or None
        Smallest damping ratio of the linearised closed-loop poles, in [0, 1) (None: none).
    margin_freqs : int
        Frequencies of the disk-margin grid (log-spaced, 0.01 Hz to Nyquist).
    """

    travel: str | float = "passive"
    tyre_lift_off: bool = True
    force: float | None = 2000.0
    travel_factor: float = 1.0
    peak_allowance: float = 0.05
    mean_power: float | None = None
    disk_margin: float | None = 0.3
    min_damping: float | None = 0.1
    margin_freqs: int = N_FREQ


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
    scenarios : tuple of Scenario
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
    scenarios: tuple[Scenario, ...]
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
        if self.cost not in COSTS:
            allowed = " or ".join(repr(c) for c in COSTS)
            raise TuningError(f"cost: must be {allowed}, got {self.cost!r}")
        if not self.scenarios:
            raise TuningError("scenarios: at least one scenario is needed")
        for s in self.scenarios:
            if not np.isfinite(s.weight) or s.weight <= 0:
                raise TuningError(f"scenarios.{s.name}.weight: must be > 0, got {s.weight}")
        lim = self.limits
        if not np.isfinite(lim.travel_factor) or lim.travel_factor <= 0:
            raise TuningError(f"limits.travel_factor: must be > 0, got {lim.travel_factor}")
        if not np.isfinite(lim.peak_allowance) or not 0 <= lim.peak_allowance < 1:
            raise TuningError(f"limits.peak_allowance: must be in [0, 1), got {lim.peak_allowance}")
        if lim.force is not None and (not np.isfinite(lim.force) or lim.force <= 0):
            raise TuningError(f"limits.force: must be > 0 N, got {lim.force}")
        if lim.mean_power is not None and not lim.mean_power > 0:
            raise TuningError(f"limits.mean_power: must be > 0 W, got {lim.mean_power}")
        if lim.travel != "passive" and (
            isinstance(lim.travel, str) or not np.isfinite(lim.travel) or lim.travel <= 0
        ):
            raise TuningError(f"limits.travel: must be 'passive' or > 0 m, got {lim.travel!r}")
        if lim.disk_margin is not None and not (0 < lim.disk_margin < 2):
            raise TuningError(f"limits.disk_margin: must be in (0, 2), got {lim.disk_margin}")
        if lim.min_damping is not None and not (0 <= lim.min_damping < 1):
            raise TuningError(f"limits.min_damping: must be in [0, 1), got {lim.min_damping}")
        if isinstance(lim.margin_freqs, bool) or not isinstance(lim.margin_freqs, int):
            raise TuningError(f"limits.margin_freqs: must be an integer, got {lim.margin_freqs!r}")
        if lim.margin_freqs < 10:
            raise TuningError(f"limits.margin_freqs: must be >= 10, got {lim.margin_freqs}")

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


def ks_peak(v: ca.MX) -> ca.MX:
    """Kreisselmeier-Steinhauser smooth upper bound of max(v) (v normalised, row vector)."""
    m = ca.mmax(v)
    return m + ca.log(ca.sum2(ca.exp(KS_RHO * (v - m)))) / KS_RHO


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


def passive_reference(
    passive_loop: ClosedLoop, scenario: Scenario, params: PlantParams, cost: str
) -> dict[str, float]:
    """Cost value and peaks of the passive suspension on a scenario (numbers)."""
    w = road_inputs(scenario.road)
    roll = rollout_function(passive_loop, w.shape[1])
    _, y = roll(passive_loop.initial_state(), w, params.to_vector(), np.zeros(0))
    y = np.array(y)
    names = passive_loop.output_names
    acc = y[names.index("zs_ddot")]
    value = COSTS[cost].numeric(acc, scenario.road.dt)
    lift = params.k_t * y[names.index("tyre_defl")] / params.static_tyre_load
    return {
        "cost": value,
        "peak_susp_defl": float(np.max(np.abs(y[names.index("susp_defl")]))),
        "lift_off_ratio": float(np.max(lift)),
    }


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
        If the limits are infeasible before solving (e.g. a fixed travel limit below what the
        road itself imposes at t = 0, or non-positive reference values).
    """
    z = ca.MX.sym("z", len(problem.decisions))
    g_values = dict(problem.fixed_gains)
    for i, d in enumerate(problem.decisions):
        g_values[d.name] = d.from_z(z[i])
    # derived entries (a designed realisation) follow the decisions through the controller's
    # Derivation: a Function with a finite-difference Jacobian (models.controllers)
    g = ca.vertcat(loop.controller.symbolic_gain_vector(g_values), loop.sensors.vector())
    names = loop.output_names
    i_acc, i_susp = names.index("zs_ddot"), names.index("susp_defl")
    i_tyre, i_force = names.index("tyre_defl"), names.index("force")
    total_w = sum(s.weight for s in problem.scenarios)
    cost = 0
    cons, cons_names, raw, reference = [], [], [], {}
    values, limits, senses = [], [], []
    for s in problem.scenarios:
        w = loop_inputs(loop, s.road)
        n = w.shape[1]
        roll = rollout_function(loop, n, jit)
        x0 = loop.initial_state(float(s.road.z_r[0]))
        n_par = len(problem.params)
        if n_par == 1:
            _, y_all = roll(x0, w, problem.params[0].to_vector(), g)
        else:
            # robust tuning: all parameter sets in one mapped call
            p_cols = np.column_stack([q.to_vector() for q in problem.params])
            _, y_all = roll.map(n_par)(x0, w, p_cols, g)
        for k, params in enumerate(problem.params):
            ref = passive_reference(passive_loop, s, params, problem.cost)
            reference[f"{s.name}#{k}"] = ref
            if not ref["cost"] > 0:
                raise TuningError(
                    f"scenarios.{s.name}: the passive suspension's cost is {ref['cost']:.3g} on "
                    "this road (a flat road?); the relative cost and the travel limit are undefined"
                )
            if problem.limits.travel == "passive" and not ref["peak_susp_defl"] > 0:
                raise TuningError(
                    f"limits.travel: the passive travel on {s.name} is 0, 'passive' is infeasible"
                )
            y = y_all if n_par == 1 else y_all[:, k * n : (k + 1) * n]
            value = COSTS[problem.cost].symbolic(y[i_acc, :], s.road.dt)
            raw.append(value)
            cost = cost + s.weight / total_w / len(problem.params) * value / ref["cost"]
            tag = f"{s.name}#{k}" if len(problem.params) > 1 else s.name
            lim = problem.limits
            allow = 1.0 + lim.peak_allowance
            travel = allow * ref["peak_susp_defl"] if lim.travel == "passive" else float(lim.travel)
            travel *= lim.travel_factor
            cons.append(ks_peak((y[i_susp, :] / travel) ** 2))
            cons_names.append(f"travel[{tag}] (peak |zs-zu| <= {travel:.4g} m)")
            values.append(ca.mmax(ca.fabs(y[i_susp, :])))
            limits.append(travel)
            senses.append("<=")
            if lim.tyre_lift_off:
                lift_ref = ref["lift_off_ratio"]
                lift_lim = allow * lift_ref if lift_ref > 1 else 1.0
                lift = params.k_t * y[i_tyre, :] / params.static_tyre_load / lift_lim
                cons.append(ks_peak(lift))
                cons_names.append(f"lift_off[{tag}] (k_t(zu-zr)/static load <= {lift_lim:.3g})")
                values.append(ca.mmax(lift) * lift_lim)
                limits.append(lift_lim)
                senses.append("<=")
            if lim.force is not None:
                cons.append(ks_peak((y[i_force, :] / lim.force) ** 2))
                cons_names.append(f"force[{tag}] (peak |f_a| <= {lim.force:g} N)")
                values.append(ca.mmax(ca.fabs(y[i_force, :])))
                limits.append(float(lim.force))
                senses.append("<=")
            if lim.mean_power is not None:
                q_abs = ca.sqrt(y[names.index("q_valve"), :] ** 2 + Q_EPS**2)
                mean_p = params.P_s * ca.sum2(q_abs) / n
                cons.append(mean_p / lim.mean_power)
                cons_names.append(f"power[{tag}] (mean P_s|Q_L| <= {lim.mean_power:g} W)")
                values.append(mean_p)
                limits.append(float(lim.mean_power))
                senses.append("<=")
    lim = problem.limits
    margin_sets = tuple(problem.params) + tuple(problem.margin_params)
    margin_cons: list[ca.MX] = []
    margin_names: list[str] = []
    if loop.controller.step is not None and (
        lim.disk_margin is not None or lim.min_damping is not None
    ):
        for k, params in enumerate(margin_sets):
            me = margin_expressions(
                loop, params.to_vector(), g, lim.disk_margin, lim.min_damping, lim.margin_freqs
            )
            tag = "" if len(margin_sets) == 1 else f"#{k}"
            if k >= len(problem.params):
                tag = f"#{params.name}"
            margin_cons.append(me.constraints)
            margin_names.extend(me.names)
            for j, name in enumerate(me.names):
                cons.append(me.constraints[j])
                cons_names.append(f"{name}{tag} (>= {me.limits[j]:g})")
                values.append(me.values[j])
                limits.append(me.limits[j])
                senses.append(">=")
    return NlpParts(
        z=z,
        cost=cost,
        constraints=ca.vertcat(*cons),
        constraint_names=tuple(cons_names),
        scenario_costs=ca.vertcat(*raw),
        reference=reference,
        values=ca.vertcat(*values),
        limits=tuple(limits),
        senses=tuple(senses),
        margin_constraints=ca.vertcat(*margin_cons),
        margin_names=tuple(margin_names),
    )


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


def _filter_mx(u: ca.MX, a, b, c, d) -> ca.MX:
    """Apply a discrete state-space filter to a 1 x N MX signal (via mapaccum)."""
    nx = a.shape[0]
    xs = ca.MX.sym("xs", nx)
    us = ca.MX.sym("us")
    step = ca.Function(
        "wk_step",
        [xs, us],
        [ca.mtimes(ca.DM(a), xs) + ca.DM(b) * us, ca.mtimes(ca.DM(c), xs) + ca.DM(d) * us],
    )
    roll = step.mapaccum("wk_roll", u.shape[1])
    _, yw = roll(ca.DM.zeros(nx), u)
    return yw
