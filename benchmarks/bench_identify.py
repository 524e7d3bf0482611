"""Time of ``study identify`` on a 10 s record, and multiple against single shooting.

The record: skyhook on an ISO 8608 class C road at 20 m/s, 10 s at 1 kHz, plant ``paper``
with alpha x1.3, tau x0.7, k_v x0.9 (the truth), 2 % white noise on each of p_L, force,
zs_ddot, susp_defl, zu_ddot; the fit of alpha, tau, k_v holds out the last 20 %.

Side by side in one run:

1. the command line end to end (``study identify`` in a subprocess: imports, checks, fit,
   plots, files), with the default JIT and with ``--no-jit``, starting from ``paper``;
2. in-process fits (CasADi virtual machine) from a poor start (alpha x10, tau x5, k_v x0.3
   of ``paper``) with multiple shooting (``--segments``, default 0.1 s as the command) and
   with single shooting (one segment over the whole fitted part), same Gauss-Newton
   Hessian, same Ipopt settings.

Each line gives Ipopt's status and iterations, the tyre laws solved (linear, then unilateral
when the fit left firm contact: optimizers/identify.py), the wall time, the worst relative
error of the three estimates against the truth and whether every 95 % interval holds the
truth.

Run: ``.venv/bin/python benchmarks/bench_identify.py [--duration 10] [--repeats 1]
[--skip-cli] [--segments 0.1,1,single] [--markdown FILE]`` (docs/identify_benchmark.md).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from suspension_study.models.catalog import make_loop
from suspension_study.models.parameters import get_params
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import simulate
from suspension_study.optimizers.identify import FIT_SIGNALS, IdentifyProblem, Record, identify

FIT = ("alpha", "tau", "k_v")
NOISE = 0.02


def make_record(duration: float, folder: Path):
    paper = get_params("paper")
    truth = paper.with_values(alpha=paper.alpha * 1.3, tau=paper.tau * 0.7, k_v=paper.k_v * 0.9)
    loop = make_loop("skyhook", truth)
    df = simulate(loop, make_road("iso8608", duration, 1e-3), truth).to_pandas()
    rng = np.random.default_rng(0)
    for s in FIT_SIGNALS:
        df[s] = df[s] + NOISE * np.sqrt(np.mean(df[s] ** 2)) * rng.standard_normal(len(df))
    path = folder / "record.parquet"
    df.to_parquet(path, index=False)
    rec = Record(
        df["t"].to_numpy(),
        df["zr"].to_numpy(),
        df["i_v"].to_numpy(),
        {s: df[s].to_numpy() for s in FIT_SIGNALS},
        "record",
    )
    return truth, rec, path


def score(estimates: dict, truth) -> tuple[float, bool]:
    err = max(abs(e["estimate"] / getattr(truth, n) - 1) for n, e in estimates.items())
    inside = all(
        e["ci95_low"] < getattr(truth, n) < (e["ci95_high"] or np.inf) for n, e in estimates.items()
    )
    return err, inside


def run_cli(path: Path, out: Path, jit: int) -> dict:
    cmd = [sys.executable, "-m", "suspension_study", "identify", "--data", str(path)]
    cmd += ["--fit", ",".join(FIT), "--out", str(out)] + ([] if jit else ["--no-jit"])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"status": f"exit {proc.returncode}: {proc.stderr.strip()}", "wall": wall}
    summary = json.loads((out / "identify.json").read_text())
    return {
        "status": summary["solver"]["status"],
        "iterations": summary["solver"]["iterations"],
        "stages": summary["solver"]["stages"],
        "wall": wall,
        "estimates": summary["parameters"],
    }


def run_inprocess(rec: Record, segment: float) -> dict:
    paper = get_params("paper")
    start = paper.with_values(alpha=paper.alpha * 10, tau=paper.tau * 5, k_v=paper.k_v * 0.3)
    t0 = time.perf_counter()
    res = identify(IdentifyProblem(rec, FIT, start, FIT_SIGNALS, segment=segment), max_iter=300)
    wall = time.perf_counter() - t0
    return {
        "status": res.status,
        "iterations": res.iterations,
        "stages": list(res.stages),
        "wall": wall,
        "estimates": {e.name: e.__dict__ for e in res.estimates},
        "segments": res.segments,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="record length, s (10)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each case (1)")
    ap.add_argument("--skip-cli", action="store_true", help="only the in-process fits")
    ap.add_argument(
        "--segments",
        default="0.1,single",
        help="shooting segments of the poor-start fits, s, or 'single' (default 0.1,single)",
    )
    ap.add_argument("--markdown", metavar="FILE", help="also write the table as markdown")
    args = ap.parse_args()
    load0 = os.getloadavg()
    lines = [
        f"record: {args.duration:g} s at 1 kHz, fit alpha, tau, k_v, 2 % noise",
        "",
        "| case | status | iterations | tyre laws solved | median wall [s] | worst rel. error | "
        "truth in CIs |",
        "|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        truth, rec, path = make_record(args.duration, folder)
        fit_s = (rec.t.size - int(0.2 * rec.t.size) - 1) * rec.dt
        cases = []
        if not args.skip_cli:
            cases += [
                ("CLI, JIT, start paper", lambda k: run_cli(path, folder / f"j{k}", 1)),
                ("CLI, --no-jit, start paper", lambda k: run_cli(path, folder / f"v{k}", 0)),
            ]
        for seg in args.segments.split(","):
            if seg == "single":
                cases.append(("single shooting, poor start", lambda k: run_inprocess(rec, fit_s)))
            else:
                label = f"multiple shooting {float(seg):g} s, poor start"
                cases.append((label, lambda k, v=float(seg): run_inprocess(rec, v)))
        for label, fn in cases:
            runs = [fn(k) for k in range(args.repeats)]
            last = runs[-1]
            wall = float(np.median([r["wall"] for r in runs]))
            if "estimates" in last:
                err, inside = score(last["estimates"], truth)
                ok = "yes" if inside else "no"
                stages = " then ".join(last["stages"])
                cells = f"{last['iterations']} | {stages} | {wall:.1f} | {err:.2e} | {ok}"
            else:
                cells = f"- | - | {wall:.1f} | - | -"
            lines.append(f"| {label} | {last['status']} | {cells} |")
            print(lines[-1], flush=True)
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
        lines += [
            "",
            f"Load during the run: {load}. Generated by `benchmarks/bench_identify.py"
            f"{' ' + ' '.join(sys.argv[1:]) if sys.argv[1:] else ''}` at "
            f"{commit or 'an unknown commit'}.",
        ]
        out = Path(args.markdown)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp_md = out.with_suffix(out.suffix + ".tmp")
        tmp_md.write_text("\n".join(lines) + "\n")
        os.replace(tmp_md, out)
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
