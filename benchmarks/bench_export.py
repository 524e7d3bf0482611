"""Cost of one control step of every controller: exported C vs CasADi, with and without Python.

For each of skyhook, lqr, af and af-afc (nominal gains, or a gains file): record a run on the
sine road, export the step as C (``study.export.codegen``), compile it with the system C compiler,
check it against the Python controller (1e-12 relative, learning included) and time it
(median ns per step over repeated passes of the compiled test program). Compared, side by
side in one run:

- ``VM ns/step``: the same exported CasADi Function evaluated by CasADi's virtual machine
  *without* Python call overhead: ``Function.mapaccum`` over the whole recorded sequence
  (the controller state carried from step to step as in the C program), one call, median
  over ``--repeats`` calls, divided by the number of steps. ``VM / C`` is the cost of the
  step in CasADi's interpreter against the compiled C: what exporting buys for the
  arithmetic itself.
- ``Python ns/call``: one Python-level call ``f(xc, y, ref)`` of the same Function, median
  over 2000 calls; it is dominated by the call overhead (argument conversion, output
  allocation), shown on its own in ``overhead ns``: the median Python call of a CasADi
  Function that only returns its input. ``Python / C`` is what a Python caller pays per step
  against the C code, not the cost of the arithmetic.

    .venv/bin/python benchmarks/bench_export.py [--steps 2000] [--min-time 0.5] [--gains F]
        [--repeats 21] [--markdown FILE] [--json FILE]

``--markdown`` writes the README's table (ratios from this run), ``--json`` every number.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from suspension_study.models import registry
from suspension_study.models.catalog import make_loop
from suspension_study.study.config import load_gains_file, load_params
from suspension_study.study.export import codegen as ex


def vm_ns_per_step(fun: ca.Function, x0: np.ndarray, y: np.ndarray, ref: np.ndarray, repeats: int):
    """Median ns per step of ``fun`` rolled over the sequence by ``mapaccum`` (one call)."""
    n = y.shape[0]
    roll = fun.mapaccum("roll", n)
    ys, refs = ca.DM(y.T), ca.DM(ref.reshape(1, -1))
    roll(x0, ys, refs)  # first call not timed
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        roll(x0, ys, refs)
        times.append(time.perf_counter_ns() - t0)
    return statistics.median(times) / n


def overhead_ns(n: int = 2000) -> float:
    """Median Python-level call of a CasADi Function that returns its input, ns."""
    x = ca.SX.sym("x")
    ident = ca.Function("ident", [x], [x])
    samples = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter_ns()
        ident(1.0)
        samples[k] = time.perf_counter_ns() - t0
    return float(np.median(samples))


def num(v: float) -> str:
    """A measured number for a table: integers from 10 up, else two significant digits."""
    return f"{v:.0f}" if abs(v) >= 10 else f"{v:.2g}"


def write_file(path: str, text: str) -> None:
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(text)
    print(f"wrote {target}")


def main(argv: list[str] | None = None) -> int:
    """Print the cost table; returns the exit code (1 if no compiler or a check fails)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="recorded control periods")
    ap.add_argument("--min-time", type=float, default=0.5, help="C timing per controller, s")
    ap.add_argument("--repeats", type=int, default=21, help="timed VM roll-outs (median)")
    ap.add_argument("--params", default="paper", help="parameter set or TOML file")
    ap.add_argument("--gains", default=None, help="gains TOML file (default nominal gains)")
    ap.add_argument("--markdown", metavar="FILE", help="write the cost table as markdown")
    ap.add_argument("--json", metavar="FILE", help="write every number as JSON")
    args = ap.parse_args(argv)
    if args.steps < 2 or args.repeats < 1:
        ap.error("--steps must be >= 2 and --repeats >= 1")
    compiler = ex.find_compiler()
    if compiler is None:
        print("no C compiler found (gcc, cc, clang, $CC)", file=sys.stderr)
        return 1
    params = load_params(args.params)
    gains_all = load_gains_file(args.gains)
    call_overhead = overhead_ns()
    flags = f"{Path(compiler).name} {' '.join(ex.CFLAGS)}"
    print(f"{flags}; {args.steps} steps on the sine road")
    print(f"Python call overhead of a CasADi Function (identity): {call_overhead:.0f} ns")
    head = (
        f"{'controller':<10} {'+-*/':>6} {'minmax':>6} {'exp':>4} {'total':>6} "
        f"{'C ns/step':>10} {'VM ns/step':>11} {'VM / C':>7} {'Python ns/call':>15} "
        f"{'Python / C':>11} {'max rel err':>12}"
    )
    print(head)
    print("-" * len(head))
    status = 0
    rows = []
    for name in registry.export_compared_names():
        loop = make_loop(name, params)
        gains = gains_all.get(name)
        exp = ex.bake(loop.controller, gains)
        rec = ex.record(loop, params, gains, args.steps)
        with tempfile.TemporaryDirectory(prefix="bench-export-") as tmp:
            folder = Path(tmp)
            ex.write_table(folder / "reference.csv", exp.output_names, rec.outputs)
            row = ex.time_exported(exp, rec.y, rec.ref, compiler, args.min_time, folder)
            exe = folder / f"test_{exp.stem}"
            res = ex.run_test(exe, folder / "inputs.csv", None, folder / "reference.csv", 0.0)
        x0 = np.asarray(loop.controller.x0, dtype=float)
        vm_ns = vm_ns_per_step(exp.function, x0, rec.y, rec.ref, args.repeats)
        py_ns = ex.python_call_ns(exp.function, x0, rec.y[0], 0.0)
        err = float(res.get("max_rel_err", np.nan))
        status |= int(not err <= ex.TOLERANCE)
        c_ns = row.ns_median or float("nan")
        rows.append(
            {
                "controller": name,
                "flops": row.ops.flops,
                "minmax": row.ops.minmax,
                "exp": row.ops.transcendental.get("exp", 0),
                "total_ops": row.ops.total,
                "c_ns_per_step": c_ns,
                "vm_ns_per_step": vm_ns,
                "vm_over_c": vm_ns / c_ns,
                "python_ns_per_call": py_ns,
                "python_over_c": py_ns / c_ns,
                "max_rel_err": err,
            }
        )
        print(
            f"{name:<10} {row.ops.flops:>6} {row.ops.minmax:>6} "
            f"{row.ops.transcendental.get('exp', 0):>4} {row.ops.total:>6} "
            f"{c_ns:>10.4g} {vm_ns:>11.4g} {vm_ns / c_ns:>7.1f} {py_ns:>15.4g} "
            f"{py_ns / c_ns:>11.0f} {err:>12.3g}"
        )
    setup = {
        "compiler": flags,
        "steps": args.steps,
        "cores": os.cpu_count(),
        "python_call_overhead_ns": call_overhead,
    }
    if args.json:
        write_file(args.json, json.dumps({"setup": setup, "rows": rows}, indent=2) + "\n")
    if args.markdown:
        lines = [
            f"<!-- generated by benchmarks/bench_export.py: {flags}, {args.steps} steps on the "
            f"sine road, {setup['cores']} cores; Python call overhead {call_overhead:.0f} ns -->",
            "",
            "| controller | operations (exp) | C ns/step | CasADi VM ns/step | VM / C "
            "| Python call ns | Python call / C |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            ops = f"{r['total_ops']}" + (f" ({r['exp']} exp)" if r["exp"] else "")
            lines.append(
                f"| {r['controller']} | {ops} | {num(r['c_ns_per_step'])} | "
                f"{num(r['vm_ns_per_step'])} | {num(r['vm_over_c'])} | "
                f"{num(r['python_ns_per_call'])} | {num(r['python_over_c'])} |"
            )
        write_file(args.markdown, "\n".join(lines) + "\n")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
