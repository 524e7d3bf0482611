"""Solving a tuning problem with Ipopt (exact first derivatives from CasADi, L-BFGS Hessian)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.optimizers.callback import IterationCallback
from suspension_study.optimizers.fast_nlp import FastNlp, FastPathUnavailable, fast_functions
from suspension_study.optimizers.problem import (
    NlpParts,
    TuningProblem,
    build_nlp,
    describe_violations,
    violations,
)
from suspension_study.optimizers.result import FEAS_TOL, TuningResult, is_feasible

#: Acceptable-level stop of Ipopt (see :func:`solve`): scaled optimality error, relative cost
#: change per iteration, consecutive iterations.
ACCEPTABLE_TOL = 1e-2
ACCEPTABLE_OBJ_CHANGE = 1e-4
ACCEPTABLE_ITER = 5

#: Ipopt return statuses counted as converged.
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: Statuses after which a feasible point better than the start is still a usable result
#: (``success`` true, ``converged`` false).
LIMIT_STATUSES = (
    "Maximum_Iterations_Exceeded",
    "Maximum_WallTime_Exceeded",
    "Maximum_CpuTime_Exceeded",
)


class _Progress(IterationCallback):
    """Ipopt iteration callback: prints one line per iteration (cost, constraint violation)."""

    def __init__(
        self,
        nz: int,
        ng: int,
        label: str,
        verbose: bool = True,
        stream=None,
        should_stop: Callable[[], object] | None = None,
    ):
        IterationCallback.__init__(self)
        self.should_stop = should_stop
        self.nz, self.ng, self.label, self.k = nz, ng, label, 0
        self.verbose = verbose
        self.stream = stream or sys.stdout
        self.reset()
        self.construct(f"progress_{abs(hash(label)) % 10**8}", {})

    def reset(self) -> None:
        """Forget the iterates of the previous start."""
        self.interrupt: BaseException | None = None
        self.k = 0
        self.best_f, self.best_z, self.best_k = np.inf, None, -1
        self.t0 = time.perf_counter()
        self.times: list[float] = []
        self.violations: list[float] = []

    def eval(self, arg):
        if self.should_stop is not None and self.should_stop():
            self.interrupt = KeyboardInterrupt("stop requested")
            return [1]  # Ipopt stops (User_Requested_Stop); solve() raises after it
        try:
            return self._record(arg)
        except KeyboardInterrupt as exc:
            # Ctrl-C or SIGTERM (raised here by the signal handler): CasADi would turn the
            # exception into a failed solve and the caller would go on; instead ask Ipopt to
            # stop (return 1) and re-raise it after the solve
            self.interrupt = exc
            return [1]

    def line(self, k: int, f: float, viol: float) -> str:
        """One interpreted line of an iteration: cost against passive, violation, feasible."""
        state = "feasible" if viol <= FEAS_TOL else "infeasible"
        if not np.isfinite(f):
            gain = "no cost"
        else:
            gain = f"{abs(1.0 - f) * 100:.1f} % {'better' if f <= 1 else 'worse'} than passive"
        best = f", best feasible {self.best_f:.4f}" if np.isfinite(self.best_f) else ""
        return (
            f"   {self.label} iter {k:3d}  cost {f:.4f} ({gain})  "
            f"max constraint violation {viol:.1e} ({state}{best})"
        )

    def _record(self, arg):
        f = float(arg[1])
        g = np.array(arg[2]).ravel()
        viol = float(max(0.0, np.max(g, initial=-np.inf) - 1.0)) if g.size else 0.0
        self.times.append(time.perf_counter() - self.t0)
        self.violations.append(viol)
        if np.isfinite(f) and viol <= FEAS_TOL and f < self.best_f:
            self.best_f, self.best_z, self.best_k = f, np.array(arg[0]).ravel(), self.k
        if self.verbose:
            print(self.line(self.k, f, viol), file=self.stream, flush=True)
        self.k += 1
        return [0]


def _evaluator(parts: NlpParts, fast: FastNlp | None = None) -> Callable:
    """``z -> (cost, constraints, scenario costs)`` as flat arrays."""
    if fast is not None:

        def evaluate(z):
            ev = fast.evaluate(np.asarray(z, float), jacobian=False)
            return np.array([ev.cost]), ev.constraints, ev.scenario_costs

        return evaluate
    fn = ca.Function("evaluate", [parts.z], [parts.cost, parts.constraints, parts.scenario_costs])
    return lambda z: tuple(np.array(v).ravel() for v in fn(z))


def judged(
    parts: NlpParts, z: np.ndarray, fast: FastNlp | None = None
) -> tuple[dict, dict, list[dict]]:
    """Real constraint values, limits and violations at a scaled point (for the result)."""
    if fast is not None:
        ev = fast.evaluate(np.asarray(z, float), jacobian=False)
        g, v = ev.constraints, ev.values
    else:
        g, v = (
            np.array(m).ravel()
            for m in ca.Function("judge", [parts.z], [parts.constraints, parts.values])(z)
        )
    names = parts.constraint_names
    values = dict(zip(names, v.tolist(), strict=True))
    limits = dict(zip(names, list(parts.limits), strict=True))
    return values, limits, violations(parts, g, v, FEAS_TOL)


#: A constraint whose normalised value is at least this is binding at the result.
BINDING = 0.99


def binding_constraints(parts: NlpParts, g: np.ndarray) -> list[str]:
    """Names (heads) of the constraints within 1 % of their limits at a point."""
    return [
        name.split(" (")[0]
        for name, gi in zip(parts.constraint_names, np.asarray(g, float).ravel(), strict=True)
        if np.isfinite(gi) and gi >= BINDING
    ]


#: Gains of the force loop: the margin-feasible start moves them first.
FORCE_LOOP_GAINS = ("Kp", "Ki")


def _margin_solver(
    parts: NlpParts, lbz: np.ndarray, ubz: np.ndarray, margin_fn: ca.Function | None = None
):
    """Phase-1 solvers (None without margin constraints): ``min |z - z_0|^2`` subject to the
    damping constraints alone, then to all margin constraints (``margin_fn``: a Function of
    z giving them, in place of the expressions)."""
    if parts.margin_constraints.numel() == 0:
        return None
    z0 = ca.MX.sym("z0", parts.z.numel())
    expr = parts.margin_constraints if margin_fn is None else margin_fn(parts.z)
    check = ca.Function("margins", [parts.z], [expr])
    opts = {
        "ipopt.hessian_approximation": "limited-memory",
        "ipopt.max_iter": 200,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.tol": 1e-8,
        "ipopt.constr_viol_tol": FEAS_TOL / 10,
        "print_time": False,
    }
    damping = [i for i, n in enumerate(parts.margin_names) if n == "min_damping"]
    stages = []
    if damping and len(damping) < len(parts.margin_names):
        stages.append(damping)
    stages.append(list(range(len(parts.margin_names))))
    solvers = [
        (
            idx,
            ca.nlpsol(
                f"margin_start_{i}",
                "ipopt",
                {
                    "x": parts.z,
                    "p": z0,
                    "f": ca.sumsqr(parts.z - z0),
                    "g": expr[idx],
                },
                opts,
            ),
        )
        for i, idx in enumerate(stages)
    ]
    return solvers, check


def margin_feasible_start(
    phase1,
    parts: NlpParts,
    z: np.ndarray,
    lbz: np.ndarray,
    ubz: np.ndarray,
    first: np.ndarray | None = None,
) -> tuple[np.ndarray, str]:
    """The nearest margin-feasible point to ``z`` (or ``z`` itself if it already is one).

    Stages, each as close to ``z`` as possible and skipped when already met: the damping
    constraints alone, then all margin constraints; each first moving only the variables
    ``first`` (the force-loop gains: a lightly damped force loop is what usually breaks the
    margins, and with every gain free the solver can wander off through unstable designs),
    then every variable.

    Returns
    -------
    z : numpy.ndarray
    note : str
        What was done (for the result's ``starts``).
    """
    solvers, check = phase1
    if is_feasible(np.array(check(z)).ravel()):
        return z, "not needed"
    masks = [np.ones(z.size, bool)]
    if first is not None and np.any(first) and not np.all(first):
        masks.insert(0, np.asarray(first, bool))
    plan = [(s, m) for s in solvers for m in masks]
    z1 = np.array(z, float)
    status = "not run"
    for (idx, solver), free in plan:
        if is_feasible(np.array(check(z1)).ravel()[idx]):
            continue
        lb, ub = np.where(free, lbz, z1), np.where(free, ubz, z1)
        z1 = np.array(solver(x0=z1, p=z, lbx=lb, ubx=ub, lbg=-np.inf, ubg=1.0)["x"]).ravel()
        status = solver.stats()["return_status"]
    if is_feasible(np.array(check(z1)).ravel()):
        return (
            z1,
            f"moved to the nearest margin-feasible point (|dz| = {np.linalg.norm(z1 - z):.3g})",
        )
    return z, f"no margin-feasible point found ({status}); kept the start"


def solve(
    problem: TuningProblem,
    loop: ClosedLoop,
    passive_loop: ClosedLoop,
    max_iter: int = 60,
    max_time: float | None = None,
    starts: int = 1,
    seed: int = 0,
    print_level: int = 3,
    hessian: str = "limited-memory",
    parts: NlpParts | None = None,
    z_start: np.ndarray | None = None,
    jit: bool = False,
    margin_start: bool = True,
    should_stop: Callable[[], object] | None = None,
    log_file: str | Path | None = None,
    extra_starts: list[tuple[str, np.ndarray]] | None = None,
    fast: bool = True,
) -> TuningResult:
    """Tune ``problem`` with Ipopt.

    Parameters
    ----------
    problem : TuningProblem
    loop, passive_loop : ClosedLoop
        The controller's closed loop and the passive one (for the reference values).
    max_iter : int
        Ipopt iteration limit per start.
    max_time : float, optional
        Wall-time limit per start, s.
    starts : int
        Number of starts: the nominal gains first, then points drawn uniformly in the scaled
        box with ``numpy.random.default_rng(seed)``. The result is the best feasible point
        of all starts, and never worse than a feasible nominal start: when no start found a
        feasible point below the nominal cost, the nominal start itself is the result.
    print_level : int
        0 silent; > 0 one line per Ipopt iteration (cost, constraint violation).
    hessian : {'limited-memory', 'exact'}
    parts : NlpParts, optional
        A prebuilt NLP (warm starts reuse it).
    z_start : array, optional
        Scaled start replacing the nominal one (warm start).
    margin_start : bool
        Where a start violates the margin or damping constraints, first move it to the
        nearest point (in scaled variables) that satisfies them, a small Ipopt problem
        without rollouts (:func:`margin_feasible_start`); the full problem then starts
        inside the stable, robust region instead of wandering through unstable designs
        whose rollouts diverge. The cost and status reported are those of the full solve;
        ``starts[k]['margin_start']`` says what phase 1 did.
    should_stop : callable, optional
        Polled at every Ipopt iteration; when it returns true Ipopt is stopped and
        ``KeyboardInterrupt`` is raised (the command line passes its signal flag). A
        ``KeyboardInterrupt`` raised inside the iteration callback (Ctrl-C) does the same.
    log_file : path, optional
        Ipopt's own iteration log (print level 5) goes to this file; the console gets one
        interpreted line per iteration (``print_level > 0``).
    extra_starts : list of (str, array), optional
        Further named scaled starts, tried after the nominal one (e.g. the gains equivalent
        to another controller's tuned design); clipped to the box.
    fast : bool
        Evaluate the NLP and its first derivatives through the batched kernel
        (:class:`optimizers.fast_nlp.FastNlp`: the same numbers to rounding) where it can be
        built and ``hessian`` is ``'limited-memory'``; otherwise, or with False, through
        CasADi's expressions (rollouts compiled with ``jit``).
    """
    t0 = time.perf_counter()
    parts, fast_nlp = _nlp_parts(problem, loop, passive_loop, parts, fast, hessian, jit)
    evaluate = _evaluator(parts, fast_nlp)
    fast_fg, fast_margins = fast_functions(fast_nlp) if fast_nlp is not None else (None, None)
    lbz = np.array([d.z_bounds[0] for d in problem.decisions])
    ubz = np.array([d.z_bounds[1] for d in problem.decisions])
    opts = _ipopt_options(hessian, max_iter, max_time, print_level, log_file)
    # The callback prints progress and remembers the best feasible iterate: Ipopt returns
    # its last iterate, which after an iteration or time limit can be worse than an earlier one.
    progress = _Progress(
        parts.z.numel(),
        parts.constraints.numel(),
        problem.controller.name,
        print_level > 0,
        should_stop=should_stop,
    )
    opts["iteration_callback"] = progress
    opts["ipopt.print_level"] = 0
    solver = _nlp_solver(problem.controller.name, parts, fast_fg, opts)
    z_nominal = problem.start_z() if z_start is None else np.asarray(z_start, float)
    named = _named_starts(z_nominal, z_start is None, extra_starts, starts, seed, lbz, ubz)
    f0, g0, s0 = evaluate(z_nominal)
    phase1 = _margin_solver(parts, lbz, ubz, fast_margins) if margin_start else None
    first = np.array([d.name in FORCE_LOOP_GAINS for d in problem.decisions])
    history, runs, best = _solve_starts(
        solver, named, problem.controller.name, phase1, parts, (lbz, ubz, first), evaluate, progress
    )
    start = (z_nominal, f0, g0, s0)
    return _result(problem, parts, fast_nlp, history, runs, best, start, time.perf_counter() - t0)


def _result(
    problem: TuningProblem,
    parts: NlpParts,
    fast_nlp: FastNlp | None,
    history: list[dict[str, Any]],
    runs: list[dict[str, Any]],
    best: tuple | None,
    start: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    wall: float,
) -> TuningResult:
    """The tuning's result from the best start (``best``, None when every start ended at a
    non-finite cost): never worse than a feasible nominal ``start`` (z, cost, constraints,
    scenario costs), judged on the true cost and constraints."""
    z_nominal, f0, g0, s0 = start
    feasible0 = is_feasible(g0)
    if best is None and feasible0:
        best = ((False, True, float(f0[0])), {**runs[0], "feasible": False}, z_nominal, f0, g0, s0)
    common = {
        "controller": problem.controller.name,
        "cost_initial": float(f0[0]),
        "wall_s": wall,
        "start_gains": problem.gains_of(z_nominal),
        "decisions": [d.name for d in problem.decisions],
        "feasible_initial": feasible0,
        "constraints_initial": dict(zip(parts.constraint_names, g0.tolist(), strict=True)),
        "scenario_costs_initial": s0.tolist(),
        "history": history,
        "starts": runs,
    }
    if best is None:
        return TuningResult(
            status=runs[0]["status"],
            success=False,
            converged=False,
            cost_final=float("nan"),
            iterations=runs[0]["iterations"],
            gains=problem.gains_of(z_nominal),
            z=z_nominal.tolist(),
            feasible_final=False,
            constraints_final={},
            scenario_costs_final=[],
            message="every start ended at a non-finite cost",
            **common,
        )
    _, run, z, f, g, sc = best
    _, _, violated0 = judged(parts, z_nominal)
    if feasible0 and (not run["feasible"] or float(f[0]) > float(f0[0])):
        # a tuned result is never worse than a feasible start: no start found a feasible
        # point below the nominal cost, so the nominal start is the result
        run = {
            **run,
            "feasible": True,
            "cost": float(f0[0]),
            "picked": "nominal start (no feasible iterate of any start was better)",
            "picked_iter": -1,
        }
        z, f, g, sc = z_nominal, f0, g0, s0
    values, limits, violated = judged(parts, z, fast_nlp)
    success, converged, msg = _verdict(
        run, feasible0, float(f[0]) <= float(f0[0]) + 1e-12, violated
    )
    return TuningResult(
        status=run["status"],
        success=success,
        converged=converged,
        cost_final=float(f[0]),
        iterations=run["iterations"],
        gains=problem.gains_of(z),
        z=z.tolist(),
        feasible_final=run["feasible"],
        constraints_final=dict(zip(parts.constraint_names, g.tolist(), strict=True)),
        scenario_costs_final=sc.tolist(),
        message=msg,
        values_final=values,
        limits=limits,
        violated=violated,
        violated_initial=violated0,
        binding=binding_constraints(parts, g),
        **common,
    )


def _nlp_solver(
    name: str, parts: NlpParts, fast_fg: Callable | None, opts: dict[str, Any]
) -> ca.Function:
    """Ipopt on the NLP: the fast path's Callbacks where given, else CasADi's expressions."""
    nlp = {"x": parts.z, "f": parts.cost, "g": parts.constraints}
    if fast_fg is not None:
        f_fast, g_fast = fast_fg(parts.z)
        nlp = {"x": parts.z, "f": f_fast, "g": g_fast}
    # with jit the rollouts inside the NLP are compiled (build_nlp, derivatives included);
    # the NLP around them is not (it holds the damping callback, which cannot be compiled)
    return ca.nlpsol(f"tune_{name.replace('-', '_')}", "ipopt", nlp, opts)


def _solve_starts(
    solver: ca.Function,
    named: list[tuple[str, np.ndarray]],
    name: str,
    phase1: Any,
    parts: NlpParts,
    box: tuple[np.ndarray, np.ndarray, np.ndarray],
    evaluate: Callable,
    progress: _Progress,
) -> tuple[list[dict], list[dict], tuple | None]:
    """Ipopt from each start in turn (moved into the margin-feasible region first when
    ``phase1`` is given): the history rows, each start's record and the best start's
    ``(key, run, z, f, g, scenario costs)`` (feasible first, then converged, then cost)."""
    lbz, ubz, first = box
    history: list[dict] = []
    runs: list[dict] = []
    best = None
    for k, (_, zs) in enumerate(named):
        moved = "not needed"
        if phase1 is not None:
            zs, moved = margin_feasible_start(phase1, parts, zs, lbz, ubz, first)
        progress.reset()
        progress.label = name + (f" start {k}" if len(named) > 1 else "")
        sol = solver(x0=zs, lbx=lbz, ubx=ubz, lbg=-np.inf, ubg=1.0)
        if progress.interrupt is not None:
            raise progress.interrupt
        st = solver.stats()
        history += _history_rows(k, st.get("iterations", {}), progress)
        z = np.array(sol["x"]).ravel()
        run, z, f, g, sc = _picked(k, named[k][0], st, z, evaluate, progress)
        run["margin_start"] = moved
        runs.append(run)
        key = (not run["feasible"], st["return_status"] not in SUCCESS_STATUSES, float(f[0]))
        if np.isfinite(f[0]) and (best is None or key < best[0]):
            best = (key, run, z, f, g, sc)
    return history, runs, best


def _nlp_parts(
    problem: TuningProblem,
    loop: ClosedLoop,
    passive_loop: ClosedLoop,
    parts: NlpParts | None,
    fast: bool,
    hessian: str,
    jit: bool,
) -> tuple[NlpParts, FastNlp | None]:
    """The NLP's expressions and, where it can be built, its fast evaluation."""
    fast_nlp = None
    if fast and hessian == "limited-memory":
        # the expressions are then only the fast path's source: no CasADi JIT build
        parts = parts or build_nlp(problem, loop, passive_loop, jit=False)
        try:
            fast_nlp = FastNlp(parts, problem, loop)
        except FastPathUnavailable:
            if jit:
                parts = build_nlp(problem, loop, passive_loop, jit=True)
    return parts or build_nlp(problem, loop, passive_loop, jit=jit), fast_nlp


def _ipopt_options(
    hessian: str,
    max_iter: int,
    max_time: float | None,
    print_level: int,
    log_file: str | Path | None,
) -> dict[str, Any]:
    """Ipopt's options: tolerances, the acceptable-level rule, limits and the log file."""
    opts: dict[str, Any] = {
        "ipopt.hessian_approximation": hessian,
        "ipopt.max_iter": int(max_iter),
        "ipopt.print_level": int(print_level),
        "ipopt.sb": "yes",
        "ipopt.tol": 1e-6,
        # Solved_To_Acceptable_Level: for ACCEPTABLE_ITER consecutive iterations the cost
        # changes by less than ACCEPTABLE_OBJ_CHANGE (relative), the constraints hold and the
        # scaled optimality error is below ACCEPTABLE_TOL (the cost of a simulated, smoothed
        # loop is not resolved to Ipopt's default 1e-6 optimality)
        "ipopt.acceptable_tol": ACCEPTABLE_TOL,
        "ipopt.acceptable_iter": ACCEPTABLE_ITER,
        "ipopt.acceptable_obj_change_tol": ACCEPTABLE_OBJ_CHANGE,
        "ipopt.acceptable_constr_viol_tol": FEAS_TOL,
        "ipopt.constr_viol_tol": FEAS_TOL,
        "ipopt.nlp_scaling_method": "gradient-based",
        "print_time": False,
    }
    if max_time is not None:
        opts["ipopt.max_wall_time"] = float(max_time)
    if log_file is not None:
        opts["ipopt.output_file"] = str(log_file)
        opts["ipopt.file_print_level"] = 5
    return opts


def _named_starts(
    z_nominal: np.ndarray,
    nominal: bool,
    extra_starts: list[tuple[str, np.ndarray]] | None,
    starts: int,
    seed: int,
    lbz: np.ndarray,
    ubz: np.ndarray,
) -> list[tuple[str, np.ndarray]]:
    """The starts in order: nominal (or given), the extra ones clipped to the box, random."""
    rng = np.random.default_rng(seed)
    named = [("nominal" if nominal else "given", z_nominal)]
    named += [(label, np.clip(np.asarray(zx, float), lbz, ubz)) for label, zx in extra_starts or ()]
    named += [
        (f"random {k + 1} (seed {seed})", lbz + (ubz - lbz) * rng.random(lbz.size))
        for k in range(starts - 1)
    ]
    return named


def _history_rows(k: int, it: dict[str, list], progress: _Progress) -> list[dict[str, Any]]:
    """history.csv rows of start ``k``: Ipopt's objective and residuals per iteration."""
    rows = []
    for i, (obj, pr, du) in enumerate(
        zip(it.get("obj", []), it.get("inf_pr", []), it.get("inf_du", []), strict=False)
    ):
        rows.append(
            {
                "start": k,
                "iter": i,
                "objective": float(obj),
                "inf_pr": float(pr),
                "inf_du": float(du),
                "wall_s": progress.times[i] if i < len(progress.times) else float("nan"),
                # the violation that judges feasibility (largest normalised constraint
                # minus 1): inf_pr is Ipopt's slack residual, not the same thing
                "violation": (
                    progress.violations[i] if i < len(progress.violations) else float("nan")
                ),
            }
        )
    return rows


def _picked(
    k: int,
    label: str,
    st: dict[str, Any],
    z: np.ndarray,
    evaluate: Callable,
    progress: _Progress,
) -> tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The design start ``k`` gives: Ipopt's last iterate, or its best feasible one when
    that is better (or the last is infeasible); the run's record and its values."""
    f, g, sc = evaluate(z)
    feasible = is_feasible(g)
    picked, picked_iter = "last iterate", len(st.get("iterations", {}).get("obj", [])) - 1
    if progress.best_z is not None and (not feasible or progress.best_f < float(f[0])):
        z = progress.best_z
        f, g, sc = evaluate(z)
        feasible = is_feasible(g)
        picked = f"best feasible iterate ({progress.best_k})"
        picked_iter = progress.best_k
    run = {
        "start": k,
        "start_from": label,
        "status": st["return_status"],
        "iterations": int(st["iter_count"]),
        "cost": float(f[0]),
        "feasible": feasible,
        "z": z.tolist(),
        "picked": picked,
        "picked_iter": int(picked_iter),
    }
    return run, z, f, g, sc


def _verdict(
    run: dict[str, Any], feasible0: bool, no_worse: bool, violated: list
) -> tuple[bool, bool, str]:
    """(success, converged, message) of the picked run: success needs a usable status, a
    feasible result and, from a feasible start, no worse a cost."""
    improved = (not feasible0) or no_worse
    kept_start = run["picked"].startswith("nominal start")
    converged = run["status"] in SUCCESS_STATUSES
    usable_status = converged or run["status"] in LIMIT_STATUSES or kept_start
    success = usable_status and run["feasible"] and improved
    msg = ""
    if not run["feasible"]:
        msg = "result violates " + describe_violations(violated)
    elif not improved:
        msg = "result is worse than the start"
    elif kept_start:
        msg = (
            "no start reached a feasible point below the nominal design's cost "
            f"(Ipopt: {run['status']}): the result is the nominal design"
        )
    elif not usable_status:
        msg = f"Ipopt failed ({run['status']})"
    elif not converged:
        than = "no worse than the start" if feasible0 else "the start was infeasible"
        msg = f"feasible ({than}), but not converged ({run['status']})"
    if run["picked"] != "last iterate" and not kept_start:
        msg = (msg + "; " if msg else "") + f"result is Ipopt's {run['picked']}"
    return bool(success), bool(converged), msg
