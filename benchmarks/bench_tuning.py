"""Where one Ipopt iteration of the tuning goes, CasADi's expressions against the fast path.

The problem is the one ``study optimize`` solves at its defaults for each tunable
controller (paper parameters, the default scenarios, 5 s each, margins at the nominal plant
and 16 scattered plants), built by the same code (:func:`study.tuning.make_problem`,
:func:`build_nlp`). Side by side in one process, per controller:

- the references: a plain batched rollout of the same scenarios (the Monte Carlo's kernel,
  one lane per scenario, no derivatives) and the margin plants' linearisation (the Monte
  Carlo's ``stability_summaries`` of the 17 plants: Jacobians, poles, gain and phase
  margins);
- CasADi's path (``solve(fast=False)``, rollouts JIT-compiled as ``study optimize`` did
  before): the values of cost and constraints, their Jacobian, and the same split into the
  rollout blocks (rollouts, their derivatives and the KS aggregation of ``post``) and the
  margin constraints at the 17 plants; the JIT build of the derivative code is timed apart;
- the fast path (:class:`optimizers.fast_nlp.FastNlp`): values alone, values and Jacobians,
  and their parts (the sensitivity kernel, ``post`` with its forward derivative, the margins
  with their gradients, the rest: Python);
- one Ipopt iteration of each path measured on a real solve (``--iters`` iterations from the
  nominal start, the median time between iteration callbacks), and its ratio to the
  references (target: the fast path's iteration <= 5x plain rollout + linearisation).

``--cli`` also times ``study optimize --controller all`` at its defaults, and with
``--before REV`` the same command on the package at git revision REV (a temporary
worktree), back to back.

Run: ``.venv/bin/python benchmarks/bench_tuning.py [--controllers skyhook,lqr,af,af-afc]
[--repeats 5] [--iters 8] [--no-casadi] [--no-profile] [--cli [--before REV]]
[--markdown FILE]`` (docs/tuning_table.md: the profile; docs/tuning_cli.md: ``--no-profile
--cli --before REV``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np

from suspension_study.models import registry
from suspension_study.models.batched_rollout import batched_rollout
from suspension_study.models.linearize.batch import stability_summaries
from suspension_study.models.parameters import get_params
from suspension_study.models.simulator import call_numpy
from suspension_study.optimizers.fast_nlp import FastNlp
from suspension_study.optimizers.ipopt import solve
from suspension_study.optimizers.problem import build_nlp
from suspension_study.study.runs import RunSettings
from suspension_study.study.tuning import (
    DEFAULT_MARGIN_PLANTS,
    TuningConfig,
    loops_for,
    make_problem,
    make_scenarios,
    robust_params,
)

ROWS: list[tuple[str, str, str, str]] = []


def row(section: str, what: str, value: str, note: str = "") -> None:
    ROWS.append((section, what, value, note))
    print(f"  {section:10s} {what:58s} {value:>12s}  {note}", flush=True)


def median_time(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after one warm-up call."""
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def ms(t: float) -> str:
    return f"{1e3 * t:.1f} ms"


def problem_for(name: str, settings: RunSettings):
    loop, passive = loops_for(name, settings)
    cfg = TuningConfig()
    prob = make_problem(loop.controller, cfg, make_scenarios(cfg, settings.dt), (settings.params,))
    plants = robust_params(settings.params, DEFAULT_MARGIN_PLANTS, 0, None, tag="margin")
    return loop, passive, replace(prob, margin_params=plants)


def per_iteration(prob, loop, passive, parts, fast: bool, iters: int) -> tuple[float, int]:
    """Wall time of one Ipopt iteration on a real solve from the nominal start (no phase 1):
    the median time between consecutive iteration callbacks (function and derivative
    evaluations, line search, Ipopt's own work, Python), after a warm-up solve of one
    iteration (derivative Functions, JIT builds)."""
    solve(prob, loop, passive, max_iter=1, print_level=0, fast=fast, parts=parts)
    res = solve(
        prob,
        loop,
        passive,
        max_iter=iters,
        print_level=0,
        fast=fast,
        parts=parts,
        margin_start=False,
    )
    t = np.array([h["wall_s"] for h in res.history], float)
    return float(np.median(np.diff(t))), len(t) - 1


def bench_controller(name: str, args, settings: RunSettings) -> None:
    loop, passive, prob = problem_for(name, settings)
    sec = name
    z0 = prob.start_z()
    nz = z0.size
    parts = build_nlp(prob, loop, passive, jit=False)
    t = time.perf_counter()
    fast = FastNlp(parts, prob, loop)
    t_build = time.perf_counter() - t
    g = np.array(fast.gz(z0)[0], float).ravel()
    n = parts.blocks[0].w.shape[1]
    n_roll = sum(b.p.shape[1] for b in parts.blocks)
    # references: plain kernel rollout of the same scenarios, Monte Carlo linearisation
    plain = batched_rollout(loop.step, n, 4)
    x0 = np.array([b.x0 for b in parts.blocks])
    W = np.hstack([b.w for b in parts.blocks])
    P = np.array([b.p[:, 0] for b in parts.blocks])
    t_plain = median_time(lambda: plain(x0, W, P, g), args.repeats)
    plants = tuple(prob.params) + tuple(prob.margin_params)
    PM = np.array([q.to_vector() for q in plants])
    t_lin = median_time(lambda: stability_summaries(loop, PM, g, disk=False), args.repeats)
    ref = t_plain + t_lin
    row(sec, f"problem: {nz} gains, {n_roll} rollouts of {n} periods, {len(plants)} plants", "")
    row(sec, "plain batched rollout of the scenarios (Monte Carlo kernel)", ms(t_plain))
    row(sec, f"linearisation of the {len(plants)} margin plants (stability_summaries)", ms(t_lin))
    row(sec, "reference: rollout + linearisation", ms(ref))

    # fast path and its parts (caches cleared: every call computes)
    def fresh(jac: bool):
        fast._last = None
        if fast.margins is not None:
            fast.margins._cache = None
        return fast.evaluate(z0, jacobian=jac)

    t_val = median_time(lambda: fresh(False), args.repeats)
    t_jac = median_time(lambda: fresh(True), args.repeats)
    gj = fast.gz(z0)[1]
    G = np.array(gj, float).reshape(-1, nz)
    grp = fast.groups[0]
    t_sens = sum(median_time(lambda grp=grp: grp.run(g, G), args.repeats) for grp in fast.groups)
    y = grp.run(g, G)[0]
    t_post = 0.0
    for i, block in enumerate(parts.blocks):
        fn, cols = fast.post[i]
        ys = np.zeros(fn.size_in(0))
        ys[:] = y[[grp.rows.index(r) for r in block.rows], 0, :][:, :cols]
        dys = np.tile(ys, (1, nz))
        t_post += median_time(lambda fn=fn, ys=ys, dys=dys: call_numpy(fn, [ys, dys]), args.repeats)
    t_marg = 0.0
    if fast.margins is not None:

        def margins():
            fast.margins._cache = None
            return fast.margins.evaluate(g, G)

        t_marg = median_time(margins, args.repeats)
    row(sec, "fast: build (kernels from the on-disk cache or compiled)", ms(t_build))
    row(sec, "fast: values of cost and constraints", ms(t_val))
    row(sec, "fast: values and Jacobians", ms(t_jac))
    row(
        sec,
        "fast:   rollouts with derivatives (sensitivity kernel)",
        ms(t_sens),
        f"{fast.groups[0].d} directions per lane, {len(fast.groups[0].lanes)} lanes",
    )
    row(sec, "fast:   KS aggregation: post and its forward derivative", ms(t_post))
    row(sec, "fast:   margin constraints and gradients at the plants", ms(t_marg))
    row(sec, "fast:   rest (Python, gains, assembly)", ms(max(t_jac - t_sens - t_post - t_marg, 0)))
    it_fast, its = per_iteration(prob, loop, passive, parts, True, args.iters)
    row(
        sec,
        f"fast: one Ipopt iteration (median of {its} in a solve)",
        ms(it_fast),
        f"{it_fast / ref:.2f}x the reference (target <= 5x)",
    )

    if not args.casadi:
        return
    parts_jit = build_nlp(prob, loop, passive, jit=True)
    zs = parts_jit.z
    fg = ca.Function("fg", [zs], [parts_jit.cost, parts_jit.constraints])
    full = ca.vertcat(parts_jit.cost, parts_jit.constraints)
    jac = ca.Function("fg_jacobian", [zs], [full, ca.jacobian(full, zs)])
    t = time.perf_counter()
    jac(z0)
    t_first = time.perf_counter() - t
    nm = int(parts_jit.margin_constraints.numel())
    blocks_expr = full[: full.numel() - nm]
    jb = ca.Function("jb", [zs], [blocks_expr, ca.jacobian(blocks_expr, zs)])
    vb = ca.Function("vb", [zs], [blocks_expr])
    c_val = median_time(lambda: fg(z0), args.casadi_repeats)
    c_jac = median_time(lambda: jac(z0), args.casadi_repeats)
    c_bv = median_time(lambda: vb(z0), args.casadi_repeats)
    c_bj = median_time(lambda: jb(z0), args.casadi_repeats)
    c_m = 0.0
    if nm:
        me = parts_jit.margin_constraints
        jm = ca.Function("jm", [zs], [me, ca.jacobian(me, zs)])
        c_m = median_time(lambda: jm(z0), args.casadi_repeats)
    row(sec, "CasADi: first Jacobian call (builds the derivative Functions)", ms(t_first))
    row(sec, "CasADi: values of cost and constraints", ms(c_val))
    row(sec, "CasADi: values and Jacobians", ms(c_jac), f"{c_jac / t_jac:.1f}x the fast path")
    row(sec, "CasADi:   rollout blocks: values (rollouts + KS aggregation)", ms(c_bv))
    row(sec, "CasADi:   rollout blocks: values and derivatives", ms(c_bj))
    row(sec, "CasADi:   margin constraints and Jacobian at the plants", ms(c_m))
    it_cas, its = per_iteration(prob, loop, passive, parts_jit, False, min(args.iters, 4))
    row(
        sec,
        f"CasADi: one Ipopt iteration (median of {its} in a solve)",
        ms(it_cas),
        f"{it_cas / ref:.1f}x the reference; {it_cas / it_fast:.1f}x the fast path",
    )


def _cli_time(python: str, env: dict, label: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            python,
            "-c",
            "from suspension_study.study.cli.entry import main; raise SystemExit(main())",
            "optimize",
            "--controller",
            "all",
            "--quiet",
            "--out",
            str(Path(tmp) / "o"),
        ]
        load = os.getloadavg()[0]
        t = time.perf_counter()
        # run from the temporary folder: with -c the working directory comes first on the
        # path, and the repository's own suspension_study/ would shadow PYTHONPATH
        subprocess.run(cmd, check=True, capture_output=True, env=env, cwd=tmp)
        wall = time.perf_counter() - t
    row(
        "cli",
        f"`study optimize --controller all` (defaults), {label}",
        f"{wall:.1f} s",
        f"1-min load {load:.1f} at start (target <= 20 s)",
    )


def bench_cli(args) -> None:
    env = dict(os.environ)
    _cli_time(sys.executable, env, "this version")
    if args.before:
        root = Path(__file__).resolve().parents[1]
        with tempfile.TemporaryDirectory() as tmp:
            wt = Path(tmp) / "before"
            subprocess.run(
                ["git", "-C", str(root), "worktree", "add", "--detach", str(wt), args.before],
                check=True,
                capture_output=True,
            )
            try:
                # the package as installed from REV: suspension_study/ with its subpackages
                # (models, optimizers, reports, study live at the repository's root; a
                # revision with the links of docs/ARCHITECTURE.md brings its own)
                pkg = Path(tmp) / "pkg" / "suspension_study"
                pkg.mkdir(parents=True)
                for f in (wt / "suspension_study").iterdir():
                    (pkg / f.name).symlink_to(f.resolve())
                for sub in ("models", "optimizers", "reports", "study"):
                    if (wt / sub / "__init__.py").exists() and not (pkg / sub).exists():
                        (pkg / sub).symlink_to(wt / sub)
                env_b = {**env, "PYTHONPATH": str(pkg.parent)}
                probe = "import suspension_study.optimizers.ipopt as m; print(m.__file__)"
                where = subprocess.run(
                    [sys.executable, "-c", probe],
                    env=env_b,
                    capture_output=True,
                    text=True,
                    cwd=tmp,
                ).stdout.strip()
                if not where.startswith(str(pkg)):
                    raise RuntimeError(f"--before: the package resolved to {where!r}")
                _cli_time(sys.executable, env_b, f"at {args.before}")
            finally:
                subprocess.run(
                    ["git", "-C", str(root), "worktree", "remove", "--force", str(wt)],
                    capture_output=True,
                )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controllers", default=",".join(registry.tunable_names()))
    ap.add_argument("--repeats", type=int, default=5, help="repeats of the fast timings (5)")
    ap.add_argument("--casadi-repeats", type=int, default=2, help="repeats of CasADi's (2)")
    ap.add_argument("--iters", type=int, default=8, help="Ipopt iterations of the timed solves (8)")
    ap.add_argument(
        "--no-casadi",
        dest="casadi",
        action="store_false",
        help="skip CasADi's path (minutes: its JIT builds)",
    )
    ap.add_argument("--cli", action="store_true", help="time `study optimize --controller all`")
    ap.add_argument(
        "--no-profile",
        dest="profile",
        action="store_false",
        help="skip the per-controller profile (with --cli: the command line alone)",
    )
    ap.add_argument("--before", metavar="REV", help="with --cli: also at git revision REV")
    ap.add_argument("--markdown", metavar="FILE", help="also write the table as markdown")
    args = ap.parse_args(argv)
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in names if c not in registry.tunable_names()]
    if bad:
        ap.error(
            f"--controllers: unknown {', '.join(bad)}; "
            f"allowed: {', '.join(registry.tunable_names())}"
        )
    if min(args.repeats, args.casadi_repeats, args.iters) < 1:
        ap.error("--repeats, --casadi-repeats and --iters must be >= 1")
    settings = RunSettings(get_params("paper"))
    load0 = os.getloadavg()
    print(f"load average at start {load0[0]:.2f} on {os.cpu_count()} cores")
    for name in names if args.profile else ():
        bench_controller(name, args, settings)
    if args.cli:
        bench_cli(args)
    load1 = os.getloadavg()
    load = (
        f"1-min load average {load0[0]:.2f} at start, {load1[0]:.2f} at end, {os.cpu_count()} cores"
    )
    print(load)
    if args.markdown:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
        lines = [
            "| section | measurement | value | note |",
            "| --- | --- | --- | --- |",
            *(f"| {s} | {i} | {v} | {n} |" for s, i, v, n in ROWS),
            "",
            f"Load during the run: {load}. Generated by `benchmarks/bench_tuning.py` at "
            f"{commit or 'an unknown commit'}.",
        ]
        path = Path(args.markdown)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text("\n".join(lines) + "\n")
        os.replace(tmp, path)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
