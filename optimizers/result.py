"""The result of tuning one controller, shared by every optimizer (Ipopt, Powell)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Tolerance on the normalised constraints (each <= 1): 1e-4 of the limit, on top of the KS
#: aggregate's own conservatism.
FEAS_TOL = 1e-4


def is_feasible(g: np.ndarray) -> bool:
    """Whether normalised constraint values are all finite and ``<= 1`` within FEAS_TOL."""
    g = np.asarray(g, float)
    return bool(np.all(np.isfinite(g)) and np.max(g, initial=-np.inf) <= 1 + FEAS_TOL)


@dataclass(frozen=True)
class TuningResult:
    """Outcome of tuning one controller.

    Attributes
    ----------
    controller : str
    status : str
        Ipopt's return status of the best start.
    success : bool
        Usable: feasible, no worse than the start (when the start was feasible), and Ipopt
        either converged or stopped at an iteration/time limit.
    converged : bool
        Ipopt reported convergence (``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``).
    cost_initial, cost_final : float
        Objective at the nominal start and at the result (1.0 = passive).
    iterations : int
        Ipopt iterations of the best start.
    wall_s : float
        Wall time of all starts, s.
    gains, start_gains : dict
        Full gain sets (physical units) after and before tuning.
    decisions : list of str
        Names of the tuned gains.
    z : list of float
        Scaled decision variables at the result.
    constraints_initial, constraints_final : dict
        Normalised constraint values (<= 1 is feasible) by name.
    scenario_costs_initial, scenario_costs_final : list of float
        Raw cost per scenario (m/s^2), in scenario order.
    history : list of dict
        Ipopt iteration log of every start (start, iter, objective, inf_pr and inf_du as
        Ipopt reports them, wall_s: seconds since that start began, violation: the largest
        normalised constraint minus 1, which judges feasibility at <= FEAS_TOL).
    starts : list of dict
        Status, cost and feasibility of each start.
    values_final : dict
        The real value behind each constraint at the result (true peak in SI units, grid disk
        margin, smallest damping ratio), by constraint name; ``limits`` holds the limits.
    violated : list of dict
        The constraints the result violates, with real value and limit
        (:func:`optimizers.problem.violations`).
    violated_initial : list of dict
        The same at the nominal start (empty: the start was feasible).
    binding : list of str
        The constraints within 1 % of their limits at the result (what limits it).
    """

    controller: str
    status: str
    success: bool
    converged: bool
    cost_initial: float
    cost_final: float
    iterations: int
    wall_s: float
    gains: dict[str, float]
    start_gains: dict[str, float]
    decisions: list[str]
    z: list[float]
    feasible_initial: bool
    feasible_final: bool
    constraints_initial: dict[str, float]
    constraints_final: dict[str, float]
    scenario_costs_initial: list[float]
    scenario_costs_final: list[float]
    history: list[dict] = field(default_factory=list)
    starts: list[dict] = field(default_factory=list)
    message: str = ""
    values_final: dict[str, float] = field(default_factory=dict)
    limits: dict[str, float] = field(default_factory=dict)
    violated: list[dict] = field(default_factory=list)
    violated_initial: list[dict] = field(default_factory=list)
    binding: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def outcome(self) -> str:
        """One line in words (:func:`outcome_text`)."""
        return outcome_text(self.to_dict())


def violation_text(v: dict) -> str:
    """How one entry of ``violated``/``violated_initial`` breaks its limit, in words.

    ``travel[step] (peak |zs-zu| <= 0.1 m (1 x rattle space)) at 1.026 x its limit, 2.6 %
    over`` for a limit stated as a ratio (limit 1), ``min_damping 0.07393 < limit 0.1, 26.1 %
    under`` otherwise.
    """
    upper = v.get("sense", "<=") == "<="
    name = str(v.get("name", "?"))
    head, _, cond = name.partition(" (")
    cond = cond.removesuffix(")")
    value, limit = float(v.get("value", float("nan"))), float(v.get("limit", float("nan")))
    if not v.get("real_violated", True):
        # the value itself meets the limit; only the smooth aggregate the tuning bounds (a
        # soft maximum over time or plants, normalised so that 1 is the limit) is beyond it
        return (
            f"{head} {value:.4g} (limit {limit:.4g}: met, but its smooth aggregate is "
            f"{v.get('normalised', 0):.4f}, where 1 is the limit)"
        )
    if limit == 1.0 and cond and not cond.startswith((">", "<")):
        text = f"{head} ({cond}) at {value:.4g} x its limit"
    else:
        text = f"{head} {value:.4g} {'>' if upper else '<'} limit {limit:.4g}"
    if np.isfinite(value) and np.isfinite(limit) and limit != 0:
        text += f", {100 * abs(value - limit) / abs(limit):.1f} % {'over' if upper else 'under'}"
    return text


def _start_text(r: dict) -> str:
    c0 = r.get("cost_initial", float("nan"))
    bad = r.get("violated_initial") or []
    if r.get("feasible_initial"):
        return f"the nominal start (cost {c0:.4f}) meets every limit"
    if not bad:
        return f"the nominal start (cost {c0:.4f}) breaks a limit"
    more = f" and {len(bad) - 3} more" if len(bad) > 3 else ""
    return (
        f"the nominal start (cost {c0:.4f}) breaks "
        + "; ".join(violation_text(v) for v in bad[:3])
        + more
    )


def outcome_word(r: dict) -> str:
    """``succeeded`` or ``failed`` (the one word both the console and the report use).

    "succeeded" is said only of a result that is feasible and, where the start was
    feasible, no worse than the start (``success`` of :class:`TuningResult`, checked here
    again so that a record of another version cannot say more than its numbers).
    """
    c0, c1 = r.get("cost_initial", float("nan")), r.get("cost_final", float("nan"))
    feasible = r.get("feasible_final", r.get("success"))
    no_worse = not r.get("feasible_initial") or (np.isfinite(c1) and c1 <= c0 + 1e-12)
    return "succeeded" if r.get("success") and feasible and no_worse else "failed"


def outcome_text(r: dict) -> str:
    """What a tuning did, in words.

    Whether its start was feasible (and which limit it broke, by how much), whether the
    result is feasible, and how the costs compare.

    "succeeded" is said only of a result that is feasible and, where the start was
    feasible, no worse than the start (:func:`outcome_word`). Used by the console of
    ``study optimize`` and by the report, so that both say the same.
    """
    c0, c1 = r.get("cost_initial", float("nan")), r.get("cost_final", float("nan"))
    start = _start_text(r)
    if outcome_word(r) != "succeeded":
        why = r.get("message") or r.get("status", "")
        return f"failed ({r.get('status')}): {start}; {why}"
    if r.get("feasible_initial"):
        if c1 < c0 - 1e-12:
            tail = f"tuned to {c1:.4f}, {100 * (1 - c1 / c0):.1f} % lower"
        else:
            tail = f"no feasible point below it was found: the result is the start ({c1:.4f})"
    else:
        tail = f"the best feasible design found costs {c1:.4f}"
        if c1 > c0:
            tail += " (above the infeasible start's cost: meeting the limits costs comfort)"
    conv = "" if r.get("converged") else f" (not converged: {r.get('status')})"
    binding = r.get("binding") or []
    limited = f"; limited by {', '.join(binding[:4])}" if binding else ""
    return f"succeeded{conv}: {start}; {tail}{limited}"
