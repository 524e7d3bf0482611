"""The cost of one trade-off front point per controller, against the rollouts it is made of.

Runs, in this process (one worker), a small rattle-space front of each tunable controller
at the defaults of ``study tradeoff`` (ISO 2631 a_w on the ISO 8608 road, the kerb and the
bump as bump-stop checks, margins at 16 scattered plants, 60 Ipopt iterations per point):
the anchor (the default limits alone), the front's tight end and ``--points`` grid points,
each warm-started from its neighbour. Per controller it prints the points solved, the wall
time per point and per Ipopt iteration, and, measured side by side in the same run, the
reference: one plain batched rollout of the point's scenarios (the Monte Carlo's kernel, no
derivatives). The ratio says how many rollouts one iteration costs (cost, constraints,
margins at 17 plants, their derivatives, the line search, Python).

    .venv/bin/python benchmarks/bench_tradeoff.py [--controllers LIST] [--points N]
        [--markdown FILE]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from suspension_study.models import registry
from suspension_study.models.batched_rollout import batched_rollout
from suspension_study.models.parameters import get_params
from suspension_study.optimizers.problem import build_nlp
from suspension_study.study import tradeoff
from suspension_study.study.runs import RunSettings
from suspension_study.study.tradeoff import TradeoffSpec, run_tradeoff
from suspension_study.study.tuning import loops_for, make_problem, make_scenarios


def plain_rollout_time(spec: TradeoffSpec, name: str, repeats: int = 5) -> tuple[float, int]:
    """Median wall time of one batched rollout (no derivatives) of the anchor problem's
    scenarios at its start (padded to the kernel's power-of-two lanes), and the number of
    scenarios."""
    cfg = tradeoff._config(spec, None)  # the anchor's problem, as solve_point poses it
    loop, passive = loops_for(name, spec.settings)
    scen = make_scenarios(cfg, spec.settings.dt)
    prob = make_problem(loop.controller, cfg, scen, (spec.settings.params,))
    parts = build_nlp(prob, loop, passive, jit=False)
    n = parts.blocks[0].w.shape[1]
    lanes = 1 << (len(parts.blocks) - 1).bit_length()  # the kernel's lanes: a power of two
    blocks = [*parts.blocks, *[parts.blocks[-1]] * (lanes - len(parts.blocks))]
    kernel = batched_rollout(loop.step, n, lanes)
    x0 = np.array([b.x0 for b in blocks])
    w = np.hstack([b.w for b in blocks])
    p = np.array([b.p[:, 0] for b in blocks])
    g = loop.gain_vector()
    kernel(x0, w, p, g)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        kernel(x0, w, p, g)
        times.append(time.perf_counter() - t)
    return statistics.median(times), len(parts.blocks)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default=",".join(registry.tunable_names()))
    ap.add_argument("--points", type=int, default=2, help="grid points of the front (>= 2)")
    ap.add_argument("--markdown", metavar="FILE")
    args = ap.parse_args()
    settings = RunSettings(get_params("paper"))
    load0 = os.getloadavg()[0]
    rows = []
    for name in args.controllers.split(","):
        spec = TradeoffSpec(
            settings=settings,
            controllers=(name,),
            fronts=("rattle",),
            points=args.points,
            ablation=(),
            mc_samples=0,
        )
        t_roll, n_roll = plain_rollout_time(spec, name)
        with tempfile.TemporaryDirectory() as tmp:
            res = run_tradeoff(spec, tmp, workers=1)
        solved = [p for p in res.points if p.get("iterations", 0) > 0]
        wall = sum(float(p["wall_s"]) for p in solved)
        its = sum(int(p["iterations"]) for p in solved)
        per_it = wall / its if its else float("nan")
        rows.append(
            f"| {registry.label_of(name)} | {len(solved)} | {wall / max(len(solved), 1):.3g} | "
            f"{its / max(len(solved), 1):.3g} | {1e3 * per_it:.4g} | {n_roll} rollouts, "
            f"{1e3 * t_roll:.3g} ms | x{per_it / t_roll:.3g} |"
        )
        print(rows[-1], flush=True)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    head = (
        f"bench_tradeoff.py at {commit or '?'}: {platform.platform()}, Python "
        f"{platform.python_version()}; a rattle front of {args.points} grid points per "
        f"controller, one worker; 1-min load average {load0:.2f} at the start, "
        f"{os.getloadavg()[0]:.2f} at the end, {os.cpu_count()} CPUs"
    )
    table = [
        "| controller | points solved | wall per point [s] | Ipopt iterations per point | "
        "wall per iteration [ms] | reference: one plain batched rollout of the scenarios | "
        "iteration / rollout |",
        "|---|---:|---:|---:|---:|---|---:|",
        *rows,
    ]
    text = "\n".join([head, "", *table]) + "\n"
    print(text)
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(text)


if __name__ == "__main__":
    main()
