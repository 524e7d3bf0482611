"""Derivative-free alternative: scipy's Powell on an exact-penalty form of the same problem.

The closed loop is full of clips, so the tuning cost is only piecewise smooth; on such costs
Powell's line searches often do better than gradient methods (see
``benchmarks/bench_optimize.py``). The constraints ``g <= 1`` enter as an exact L1 penalty
``cost + PENALTY*sum(max(0, g - 1))``; the result is judged on the true cost and constraints,
exactly as the Ipopt result is.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
from scipy import optimize

from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.optimizers.ipopt import judged
from suspension_study.optimizers.problem import (
    NlpParts,
    TuningProblem,
    build_nlp,
    describe_violations,
)
from suspension_study.optimizers.result import TuningResult, is_feasible

PENALTY = 100.0  #: weight of the L1 constraint penalty (cost is O(1), so violations dominate)
#: Value of the penalised objective where the cost or a constraint is not finite.
NON_FINITE = 1e6


def exact_penalty(cost: float, g: np.ndarray) -> float:
    """The exact L1 penalty form ``cost + PENALTY*sum(max(0, g - 1))`` of the problem.

    Non-finite values (a diverged rollout) give :data:`NON_FINITE`.
    """
    g = np.asarray(g, float)
    if not (np.isfinite(cost) and np.all(np.isfinite(g))):
        return NON_FINITE
    return float(cost) + PENALTY * float(np.sum(np.maximum(g - 1.0, 0.0)))


class _Stop(Exception):
    """The wall-time budget ran out inside a Powell iteration."""


class _Penalised:
    """The objective Powell minimises (:func:`exact_penalty` of the true cost and
    constraints), with the best point seen, the wall-time budget checked at every
    evaluation, and the iteration history and console line of the callback."""

    def __init__(
        self,
        fg: ca.Function,
        z0: np.ndarray,
        name: str,
        t0: float,
        max_time: float | None,
        print_level: int,
    ) -> None:
        self.fg, self.name, self.t0 = fg, name, t0
        self.max_time, self.print_level = max_time, print_level
        self.best_z, self.best_v = z0, np.inf
        self.history: list[dict] = []

    def evaluate(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(cost, constraints, scenario costs) at ``z``."""
        f, g, sc = (np.array(v).ravel() for v in self.fg(z))
        return float(f[0]), g, sc

    def __call__(self, z: np.ndarray) -> float:
        # a Powell iteration is a sweep of line searches and can take far longer than the
        # budget, so the time limit is checked at every evaluation
        if self.max_time is not None and time.perf_counter() - self.t0 > self.max_time:
            raise _Stop
        f, g, _ = self.evaluate(z)
        v = exact_penalty(f, g)
        if v < self.best_v:
            self.best_z, self.best_v = np.array(z, float), v
        return v

    def callback(self, zk: np.ndarray) -> None:
        """One history row (and console line) per Powell iteration."""
        f, g, _ = self.evaluate(zk)
        viol = float(max(0.0, np.max(g, initial=-np.inf) - 1.0))
        k = len(self.history)
        self.history.append(
            {
                "start": 0,
                "iter": k,
                "objective": f,
                "inf_pr": viol,
                "inf_du": float("nan"),
                "wall_s": time.perf_counter() - self.t0,
                "violation": viol,
            }
        )
        if self.print_level > 0:
            print(
                f"   {self.name} powell iter {k:3d}  cost {f:.6f}  constraint violation {viol:.3e}",
                flush=True,
            )


def _verdict(
    success: bool, feasible: bool, feasible0: bool, converged: bool, violated: list
) -> str:
    """The result's message: what it violates, that it is worse than the start, or that it
    is feasible but not converged ("" for a converged success)."""
    if success:
        if converged:
            return ""
        than = "no worse than the start" if feasible0 else "the start was infeasible"
        return f"feasible ({than}), but not converged"
    if not feasible:
        return "result violates " + describe_violations(violated)
    return "result is worse than the start"


def solve_powell(
    problem: TuningProblem,
    loop: ClosedLoop,
    passive_loop: ClosedLoop,
    max_iter: int = 60,
    max_time: float | None = None,
    print_level: int = 3,
    parts: NlpParts | None = None,
) -> TuningResult:
    """Tune ``problem`` with scipy's Powell method (bounds as box, constraints as penalty).

    Parameters mirror :func:`optimizers.ipopt.solve`; ``max_iter`` counts Powell iterations
    (one sweep of line searches over all directions each).
    """
    t0 = time.perf_counter()
    parts = parts or build_nlp(problem, loop, passive_loop)
    fg = ca.Function(
        "cost_constraints", [parts.z], [parts.cost, parts.constraints, parts.scenario_costs]
    )
    z0 = problem.start_z()
    objective = _Penalised(fg, z0, problem.controller.name, t0, max_time, print_level)
    history = objective.history
    f0, g0, s0 = objective.evaluate(z0)
    status = "Powell: "
    try:
        res = optimize.minimize(
            objective,
            z0,
            method="Powell",
            bounds=[d.z_bounds for d in problem.decisions],
            callback=objective.callback,
            options={"maxiter": int(max_iter), "xtol": 1e-4, "ftol": 1e-6},
        )
        z = np.asarray(res.x, float)
        status += res.message if isinstance(res.message, str) else str(res.message)
        converged = bool(res.success) and len(history) < max_iter
        n_it = int(res.nit)
    except _Stop:
        z = objective.best_z
        status += "maximum wall time exceeded"
        converged, n_it = False, len(history)
    f, g, sc = objective.evaluate(z)
    feasible0 = is_feasible(g0)
    feasible = is_feasible(g)
    improved = (not feasible0) or f <= f0 + 1e-12
    success = feasible and improved and np.isfinite(f)
    values, limits, violated = judged(parts, z)
    msg = _verdict(success, feasible, feasible0, converged, violated)
    return TuningResult(
        controller=problem.controller.name,
        status=status,
        success=bool(success),
        converged=converged,
        cost_initial=f0,
        cost_final=f,
        iterations=n_it,
        wall_s=time.perf_counter() - t0,
        gains=problem.gains_of(z),
        start_gains=problem.gains_of(z0),
        decisions=[d.name for d in problem.decisions],
        z=z.tolist(),
        feasible_initial=feasible0,
        feasible_final=feasible,
        constraints_initial=dict(zip(parts.constraint_names, g0.tolist(), strict=True)),
        constraints_final=dict(zip(parts.constraint_names, g.tolist(), strict=True)),
        scenario_costs_initial=s0.tolist(),
        scenario_costs_final=sc.tolist(),
        history=history,
        starts=[
            {
                "start": 0,
                "status": status,
                "iterations": n_it,
                "cost": f,
                "feasible": feasible,
                "z": z.tolist(),
                "picked": "powell result",
            }
        ],
        message=msg,
        values_final=values,
        limits=limits,
        violated=violated,
    )
