"""Ipopt against scipy's Powell and Nelder-Mead multi-start on the same tuning problem.

The problem is exactly the one ``study optimize`` solves at its defaults (paper parameters,
step + sine + ISO 8608 class C scenarios, 5 s each, passive-relative RMS body acceleration,
travel / lift-off / force peaks and the margin and damping constraints), built once per
controller by the same code (:func:`study.tuning.make_problem`, :func:`build_nlp`).

- Ipopt: :func:`optimizers.ipopt.solve` at its defaults (exact first derivatives, L-BFGS),
  one start from the nominal gains, as the CLI runs it (rollouts JIT-compiled unless
  ``--no-jit``; the scipy methods evaluate the same compiled Functions).
- Powell and Nelder-Mead (scipy): the same cost and constraints as the exact L1 penalty of
  :func:`optimizers.powell.exact_penalty`, box bounds, ``--starts`` starts each (the nominal
  gains, then points drawn uniformly in the scaled box with ``--seed``, as Ipopt's
  multi-start draws them). Every start has a wall-time budget of ``--budget`` s that really
  stops it: the objective checks the clock at each evaluation and raises.

Every result is judged on the true cost and constraints (feasible: every normalised
constraint <= 1 + FEAS_TOL). The table gives, per method, the wall time of all its starts,
the best feasible cost, and the gap of Ipopt's cost to the best of the scipy methods
(acceptance of issue 12: Ipopt within 1 % of, or below, the best). ``--robust K1,K2`` also
times the robust tuning (warm-started from the nominal result, as the CLI does) over K
scattered plants, to show how it scales with K. All methods run side by side in one
process, so the ratios are meaningful on a busy machine; absolute times are not.

Run: ``.venv/bin/python benchmarks/bench_optimize.py [--controller all] [--starts 3]
[--budget 120] [--robust 2,4] [--cli] [--markdown FILE]``. ``--cli`` also times the command
line itself, ``study optimize --controller all`` at its defaults with one and two worker
processes, back to back.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
from scipy import optimize

from suspension_study.models import registry
from suspension_study.models.parameters import get_params
from suspension_study.optimizers.ipopt import FEAS_TOL, solve
from suspension_study.optimizers.powell import exact_penalty
from suspension_study.optimizers.problem import build_nlp
from suspension_study.study.runs import RunSettings
from suspension_study.study.tuning import (
    TuningConfig,
    loops_for,
    make_problem,
    make_scenarios,
    robust_params,
)


class _Budget(Exception):
    """Raised by the objective when a start's wall-time budget is spent."""


class Tracker:
    """The penalised objective of one start: counts evaluations, keeps the best feasible."""

    def __init__(self, fg: ca.Function, budget: float):
        self.fg, self.budget = fg, budget
        self.t0 = time.perf_counter()
        self.evals = 0
        self.best_cost, self.best_t = np.inf, np.nan

    def __call__(self, z: np.ndarray) -> float:
        if time.perf_counter() - self.t0 > self.budget:
            raise _Budget
        f, g = (np.array(v).ravel() for v in self.fg(z))
        self.evals += 1
        f = float(f[0])
        feasible = np.all(np.isfinite(g)) and np.max(g, initial=-np.inf) <= 1 + FEAS_TOL
        if feasible and np.isfinite(f) and f < self.best_cost:
            self.best_cost, self.best_t = f, time.perf_counter() - self.t0
        return exact_penalty(f, g)


def scipy_multistart(method, fg, z_starts, bounds, budget):
    """Run ``method`` from each start; returns (best feasible cost, wall s, evals, notes)."""
    best, evals, notes = np.inf, 0, []
    t0 = time.perf_counter()
    for z0 in z_starts:
        tr = Tracker(fg, budget)
        opts = {"maxiter": 100000, "maxfev": 100000}
        if method == "Powell":
            opts.update(xtol=1e-4, ftol=1e-6)
        else:
            opts.update(xatol=1e-4, fatol=1e-6)
        try:
            res = optimize.minimize(tr, z0, method=method, bounds=bounds, options=opts)
            notes.append("converged" if res.success else "stopped")
        except _Budget:
            notes.append("budget")
        best = min(best, tr.best_cost)
        evals += tr.evals
    return best, time.perf_counter() - t0, evals, notes


def bench_controller(name: str, args, settings: RunSettings, cfg: TuningConfig) -> list[dict]:
    loop, passive = loops_for(name, settings)
    scenarios = make_scenarios(cfg, settings.dt)
    prob = make_problem(loop.controller, cfg, scenarios, (settings.params,))
    parts = build_nlp(prob, loop, passive, jit=args.jit)
    fg = ca.Function("fg", [parts.z], [parts.cost, parts.constraints])
    rows = []
    t = time.perf_counter()
    res = solve(prob, loop, passive, max_iter=args.max_iter, print_level=0, parts=parts)
    t_ip = time.perf_counter() - t
    ip_cost = res.cost_final if res.feasible_final else np.inf
    rows.append(
        {
            "controller": name,
            "method": "Ipopt",
            "starts": 1,
            "wall_s": t_ip,
            "evals": res.iterations,
            "cost": ip_cost,
            "status": res.status,
        }
    )
    lb = np.array([d.z_bounds[0] for d in prob.decisions])
    ub = np.array([d.z_bounds[1] for d in prob.decisions])
    rng = np.random.default_rng(args.seed)
    starts = [prob.start_z()] + [
        lb + (ub - lb) * rng.random(lb.size) for _ in range(args.starts - 1)
    ]
    bounds = list(zip(lb, ub, strict=True))
    for method in ("Powell", "Nelder-Mead"):
        best, wall, evals, notes = scipy_multistart(method, fg, starts, bounds, args.budget)
        rows.append(
            {
                "controller": name,
                "method": method,
                "starts": len(starts),
                "wall_s": wall,
                "evals": evals,
                "cost": best,
                "status": ", ".join(notes),
            }
        )
    best_scipy = min(r["cost"] for r in rows[1:])
    for r in rows:
        r["gap_pct"] = 100 * (r["cost"] / best_scipy - 1) if np.isfinite(best_scipy) else np.nan
    # within 1 % of, or below, the best scipy result (trivially when scipy found none)
    rows[0]["ok"] = bool(ip_cost <= 1.01 * best_scipy) if np.isfinite(ip_cost) else False
    for k in args.robust:
        sets = robust_params(settings.params, k, args.seed)
        rprob = replace(
            make_problem(loop.controller, cfg, scenarios, sets), margin_params=(settings.params,)
        )
        t = time.perf_counter()
        rr = solve(
            rprob,
            loop,
            passive,
            max_iter=args.max_iter,
            print_level=0,
            z_start=np.array(res.z),
            jit=args.jit,
        )
        rows.append(
            {
                "controller": name,
                "method": f"Ipopt robust K={k}",
                "starts": 1,
                "wall_s": time.perf_counter() - t,
                "evals": rr.iterations,
                "cost": rr.cost_final if rr.feasible_final else np.inf,
                "status": rr.status,
                "gap_pct": np.nan,
            }
        )
    return rows


def _fmt(r: dict) -> list[str]:
    cost = f"{r['cost']:.5f}" if np.isfinite(r["cost"]) else "no feasible point"
    gap = f"{r['gap_pct']:+.2f}" if np.isfinite(r.get("gap_pct", np.nan)) else ""
    ok = r.get("ok")
    ok_s = "" if ok is None else ("yes" if ok else "NO")
    return [
        r["controller"],
        r["method"],
        str(r["starts"]),
        f"{r['wall_s']:.1f}",
        str(r["evals"]),
        cost,
        gap,
        ok_s,
        r["status"],
    ]


HEAD = [
    "controller",
    "method",
    "starts",
    "wall s",
    "iter/evals",
    "best feasible cost",
    "gap to best scipy %",
    "Ipopt within 1 %",
    "status",
]


def cli_workers_line() -> str:
    """Wall time of ``study optimize --controller all`` (defaults) with 1 and 2 workers."""
    import os
    import subprocess
    import sys
    import tempfile

    study = str(Path(sys.executable).with_name("study"))
    walls = {}
    for w in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [study, "optimize", "--controller", "all", "--quiet", "--workers", str(w)]
            t0 = time.perf_counter()
            subprocess.run([*cmd, "--out", str(Path(tmp) / "o")], check=True, capture_output=True)
            walls[w] = time.perf_counter() - t0
    load = os.getloadavg()[0]
    return (
        f"`study optimize --controller all` (defaults): {walls[1]:.1f} s with --workers 1, "
        f"{walls[2]:.1f} s with --workers 2 ({walls[1] / walls[2]:.2f}x), 1-min load {load:.1f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="af", choices=(*registry.tunable_names(), "all"))
    ap.add_argument("--starts", type=int, default=3, help="starts per scipy method")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=float, default=120.0, help="seconds per scipy start")
    ap.add_argument("--duration", type=float, default=5.0, help="scenario length, s")
    ap.add_argument("--max-iter", type=int, default=60, help="Ipopt iteration limit")
    ap.add_argument(
        "--robust", default="", help="comma-separated K values to time the robust tuning"
    )
    ap.add_argument(
        "--cli",
        action="store_true",
        help="also time `study optimize --controller all` at its defaults with --workers 1 "
        "and --workers 2, back to back, and print the ratio",
    )
    ap.add_argument("--markdown", metavar="FILE", help="also write the table as markdown")
    ap.add_argument(
        "--no-jit", dest="jit", action="store_false", help="rollouts in CasADi's virtual machine"
    )
    args = ap.parse_args()
    args.robust = [int(k) for k in args.robust.split(",") if k.strip()]
    settings = RunSettings(get_params("paper"))
    cfg = TuningConfig(duration=args.duration)
    names = list(registry.tunable_names()) if args.controller == "all" else [args.controller]
    rows = []
    for n in names:
        rows += bench_controller(n, args, settings, cfg)
        print(f"  done {n}", flush=True)
    table = [_fmt(r) for r in rows]
    widths = [max(len(h), *(len(t[i]) for t in table)) for i, h in enumerate(HEAD)]
    print("  ".join(h.ljust(w) for h, w in zip(HEAD, widths, strict=True)))
    for t in table:
        print("  ".join(c.ljust(w) for c, w in zip(t, widths, strict=True)))
    totals = {
        m: sum(r["wall_s"] for r in rows if r["method"] == m)
        for m in ("Ipopt", "Powell", "Nelder-Mead")
    }
    total_line = (
        f"total wall s over {', '.join(names)}: Ipopt {totals['Ipopt']:.1f}, Powell "
        f"{totals['Powell']:.1f} ({args.starts} starts), Nelder-Mead {totals['Nelder-Mead']:.1f}"
        f" ({args.starts} starts); budget {args.budget:g} s per scipy start"
    )
    print(total_line)
    if args.cli:
        total_line += "\n\n" + cli_workers_line()
        print(total_line.splitlines()[-1])
    if args.markdown:
        lines = ["| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
        lines += ["| " + " | ".join(t) + " |" for t in table]
        Path(args.markdown).write_text("\n".join(lines) + f"\n\n{total_line}\n")
        print(f"wrote {args.markdown}")


if __name__ == "__main__":
    main()
