"""Wall time of ``study montecarlo`` against n, and a plain solve_ivp loop doing the same work.

The work: five controllers (passive, skyhook, lqr, af, af-afc) on the default three scenarios
(step, sine, ISO 8608 class C), 5 s each at a 1 kHz control rate, on the default passenger-car
scatter (random sampler, seed 0); every metric and the linearised stability per sample.

1. ``study montecarlo --n N`` for N = 100, 500, 2000 (``--sizes``), each ``--repeats`` times
   as a fresh process (the user's path: import, LQR design, JIT compilation, evaluation,
   summaries, figures), ``--workers`` local workers (default: all cores). Reported: median
   wall time, the median of the evaluation phase from the run's manifest, the cost per
   sample, and a least-squares fit ``wall = a + b*N`` (fixed overhead ``a``, marginal cost
   ``b`` per sample) with the marginal costs between consecutive sizes as the linearity check.
2. A plain Python loop over ``scipy.integrate.solve_ivp`` for ``--ivp-n`` samples of the
   same design (default: one per worker), on the *same number of worker processes* as step 1
   (a ``multiprocessing`` pool, one sample per task) and repeated ``--repeats`` times
   (median): for every sample, controller and scenario, one ``solve_ivp`` (RK45, max_step =
   1 ms, rtol 1e-6, atol 1e-9) per control period with the valve current held and the road
   interpolated linearly. The plant right-hand side is plain Python/numpy written from the
   equations (as in ``bench_simulator.py``: about 1.5 us a call, where calling the CasADi
   plant Function from Python costs about 40 us); the controller step is the CasADi Function
   called once per control period (the fuzzy learning laws are not rewritten in Python), then
   ``models.metrics.ride_metrics``. Its wall time per sample is extrapolated linearly to each
   N and divided by the measured ``study montecarlo`` wall time; the asymptotic ratio divides
   it by the fitted marginal cost ``b`` instead. Its metrics are compared with the rollout's
   for the same samples (RK45 against RK4 with 4 sub-steps).

Run: ``.venv/bin/python benchmarks/bench_montecarlo.py [--sizes 100,500,2000] [--repeats 3]
[--ivp-n W] [--workers W] [--before] [--json out/bench_montecarlo.json] [--markdown FILE]``.
``--before`` runs every size also with the linearised stability one sample at a time (the
path before ``models.linearize.batch``), interleaved with the batched runs, and prints both
with the 1-minute load average at the start of each run.
``--markdown`` writes the README's table (ratios from this run). The default takes about 20
minutes on the 2-core reference machine.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.integrate import solve_ivp

from suspension_study.models import registry
from suspension_study.models.catalog import make_loop
from suspension_study.models.metrics import ride_metrics
from suspension_study.models.parameters import PlantParams, get_params, params_from_vector
from suspension_study.models.plant import EPS_P, EPS_XV
from suspension_study.models.roads import make_road
from suspension_study.study.montecarlo.sampling import default_scatter, draw_samples
from suspension_study.study.scenarios import DEFAULT_SCENARIOS, SCENARIOS

DURATION = 5.0
DT = 1e-3


#: ``python -c`` program: ``study`` with the linearised stability one sample at a time (the
#: path before the batched summary), for the ``--before`` comparison. The forked workers
#: inherit the replaced adapter.
PER_SAMPLE_STABILITY = """
import sys
from suspension_study.study.montecarlo import evaluation as ev

def per_sample(loop, P, g, G=None):
    return [ev.linearised_stability(loop, P[i], g if G is None else G[i]) for i in range(len(P))]

ev.linearised_stability_batch = per_sample
from suspension_study.study.cli.entry import main
sys.exit(main(sys.argv[1:]))
"""


def run_cli(n: int, out: Path, workers: int | None, per_sample: bool = False) -> tuple[float, dict]:
    """One ``study montecarlo`` process; returns its wall time (s) and manifest.

    ``per_sample``: the stability summary one sample at a time (:data:`PER_SAMPLE_STABILITY`).
    """
    entry = ["-c", PER_SAMPLE_STABILITY] if per_sample else ["-m", "suspension_study"]
    cmd = [sys.executable, *entry, "montecarlo", "--n", str(n), "--out", str(out)]
    cmd += ["--no-progress", "--duration", str(DURATION)]
    if workers:
        cmd += ["--workers", str(workers)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    return wall, json.loads((out / "manifest.json").read_text())


def plant_rhs(params: PlantParams, hydraulic: bool):
    """Plain-Python right-hand side ``f(x, i_v, z_r)`` of the plant (unscaled states).

    Quarter car of eq. (1) (states zs, zs', zu, zu'), with the hydraulic actuator
    (MODEL_NOTES sec. 1, smooth sign and root of models.plant) for the active controllers
    (states + p_L in Pa, x_v in m). Returns the derivative and the outputs the controllers
    measure (:data:`models.controllers.MEAS_NAMES` without z_r).
    """
    ms, mu, ks, bs, kt = params.m_s, params.m_u, params.k_s, params.b_s, params.k_t
    area, p_s, alpha, beta = params.A, params.P_s, params.alpha, params.beta
    gamma, tau, k_v = params.gamma, params.tau, params.k_v
    eps_p2 = EPS_P * EPS_P
    tanh, sqrt = math.tanh, math.sqrt

    def f(x, i_v: float, z_r: float):
        zs, vs, zu, vu = x[0], x[1], x[2], x[3]
        f_a = area * x[4] if hydraulic else 0.0
        f_susp = ks * (zs - zu) + bs * (vs - vu)
        acc_s = (f_a - f_susp) / ms
        acc_u = (f_susp - f_a - kt * (zu - z_r)) / mu
        if not hydraulic:
            return [vs, acc_s, vu, acc_u], (zs, vs, zu, vu, acc_s, acc_u, 0.0, 0.0, 0.0)
        p_l, x_v = x[4], x[5]
        drop = p_s - tanh(x_v / EPS_XV) * p_l
        root = sqrt(0.5 * (drop + sqrt(drop * drop + eps_p2)))
        dp = -beta * p_l - alpha * area * (vs - vu) + gamma * x_v * root
        dxv = (k_v * i_v - x_v) / tau
        return [vs, acc_s, vu, acc_u, dp, dxv], (zs, vs, zu, vu, acc_s, acc_u, f_a, p_l, x_v)

    return f


def ivp_run(name: str, road, p_vec: np.ndarray) -> dict[str, float]:
    """One run with solve_ivp per control period (see the module docstring)."""
    params = params_from_vector(p_vec)
    loop = make_loop(name, get_params("paper"))  # LQR designed on the nominal plant
    ctrl = loop.controller
    hydraulic = ctrl.step is not None
    f = plant_rhs(params, hydraulic)
    g = ctrl.gain_vector()
    n = len(road.t) - 1
    x = np.zeros(6 if hydraulic else 4)
    xc = np.array(ctrl.x0, dtype=float)
    rec = {k: np.empty(n) for k in ("zs", "zu", "zs_ddot", "force")}
    i_v = 0.0
    for k in range(n):
        zr0, zr1, tk = road.z_r[k], road.z_r[k + 1], k * DT
        _, y = f(x, i_v, zr0)
        rec["zs"][k], rec["zu"][k], rec["zs_ddot"][k], rec["force"][k] = y[0], y[2], y[4], y[6]
        if hydraulic:
            xc_next, u_k, _ = ctrl.step(xc, [*y, zr0], 0.0, g)
            xc = np.array(xc_next).ravel()
            i_v = float(u_k)

        def rhs(t, s, i_v=i_v, zr0=zr0, zr1=zr1, tk=tk):
            return f(s, i_v, zr0 + (zr1 - zr0) * (t - tk) / DT)[0]

        sol = solve_ivp(rhs, (tk, tk + DT), x, method="RK45", max_step=DT, rtol=1e-6, atol=1e-9)
        x = sol.y[:, -1]
    return ride_metrics(
        road.t[:-1], rec["zs"], rec["zu"], road.z_r[:-1], rec["zs_ddot"], rec["force"],
        params.m_s, params.m_u, params.k_t,
    )  # fmt: skip


def _roads() -> dict:
    return {
        s: make_road(SCENARIOS[s].road, DURATION, DT, **SCENARIOS[s].settings)
        for s in DEFAULT_SCENARIOS
    }


def ivp_sample(task: tuple[int, np.ndarray]) -> list[dict]:
    """Every controller and scenario of one sample (one pool task)."""
    i, p_vec = task
    rows = []
    for c in registry.compared_names():
        for s, road in _roads().items():
            rows.append({"sample": i, "controller": c, "scenario": s, **ivp_run(c, road, p_vec)})
    return rows


def ivp_baseline(n_samples: int, workers: int) -> tuple[float, pd.DataFrame]:
    """Wall seconds per sample of the solve_ivp loop on ``workers`` processes, and its rows."""
    smp = draw_samples(default_scatter(get_params("paper")), max(n_samples, 1), "random", 0)
    tasks = [(i, smp.P[i]) for i in range(n_samples)]
    ctx = multiprocessing.get_context("spawn")  # fresh interpreters, like dask's workers
    with ctx.Pool(workers) as pool:
        pool.map(abs, range(workers))  # start-up not timed
        t0 = time.perf_counter()
        parts = pool.map(ivp_sample, tasks, chunksize=1)
        wall = time.perf_counter() - t0
    return wall / n_samples, pd.DataFrame([r for part in parts for r in part])


def num(v: float) -> str:
    """A measured number for a table: integers from 10 up, else two significant digits."""
    return f"{v:.0f}" if abs(v) >= 10 else f"{v:.2g}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,500,2000", help="comma-separated n")
    ap.add_argument("--repeats", type=int, default=3, help="runs per size and of the baseline")
    ap.add_argument("--ivp-n", type=int, default=None, help="solve_ivp samples (one per worker)")
    ap.add_argument("--workers", type=int, default=None, help="local workers (default all)")
    ap.add_argument("--json", default="out/bench_montecarlo.json", help="results file")
    ap.add_argument("--markdown", metavar="FILE", help="write the ratio table as markdown")
    ap.add_argument(
        "--before",
        action="store_true",
        help="also run every size with the stability one sample at a time (interleaved)",
    )
    args = ap.parse_args(argv)
    sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
    if not sizes or min(sizes) < 1 or args.repeats < 1:
        ap.error("--sizes must be positive integers and --repeats >= 1")
    print(f"machine: {os.cpu_count()} cores; study montecarlo, 5 controllers x 3 scenarios x 5 s")
    results: dict = {"sizes": {}, "cores": os.cpu_count(), "repeats": args.repeats}
    first_run: Path | None = None
    workers_used = args.workers
    keep = tempfile.TemporaryDirectory(prefix="bench_mc_")
    variants = {"batched": False, **({"per-sample stability": True} if args.before else {})}
    for n in sizes:
        runs: dict[str, list[tuple[float, float, float]]] = {v: [] for v in variants}
        for r in range(args.repeats):
            for label, per_sample in variants.items():  # interleaved: the load drifts
                out = Path(keep.name) / f"n{n}_r{r}_{int(per_sample)}"
                load = os.getloadavg()[0]
                wall, man = run_cli(n, out, args.workers, per_sample)
                runs[label].append((wall, man["timings_s"]["evaluation"], load))
                workers_used = man["execution"]["workers"]
                if first_run is None:
                    first_run = out
        for label, rs in runs.items():
            walls = [w for w, _, _ in rs]
            med, med_eval = statistics.median(walls), statistics.median(e for _, e, _ in rs)
            loads = [ld for _, _, ld in rs]
            entry = {"walls_s": walls, "median_s": med, "median_eval_s": med_eval}
            entry["evals_s"] = [e for _, e, _ in rs]
            entry["load_1min"] = loads
            if label == "batched":
                results["sizes"][n] = entry
            else:
                results["sizes"][n][label] = entry
            print(
                f"n = {n:5d} {label:>21s}: median wall {med:7.2f} s (runs "
                f"{', '.join(f'{w:.1f}' for w in walls)}), evaluation {med_eval:7.2f} s (runs "
                f"{', '.join(f'{e:.1f}' for _, e, _ in rs)}), "
                f"{1e3 * med / n:6.1f} ms/sample wall, {1e3 * med_eval / n:6.1f} ms/sample "
                f"evaluation, {workers_used} workers, 1-min load "
                + ", ".join(f"{ld:.1f}" for ld in loads)
            )
    results["workers"] = workers_used
    ns = np.array(sizes, dtype=float)
    ts = np.array([results["sizes"][n]["median_s"] for n in sizes])
    b = None
    if len(sizes) >= 2:
        b, a = np.polyfit(ns, ts, 1)
        fit = a + b * ns
        r2 = 1 - np.sum((ts - fit) ** 2) / np.sum((ts - ts.mean()) ** 2)
        marg = [(ts[i + 1] - ts[i]) / (ns[i + 1] - ns[i]) for i in range(len(ns) - 1)]
        results["fit"] = {"a_s": a, "b_s_per_sample": b, "r2": r2, "marginal_s": marg}
        print(
            f"fit wall = {a:.2f} s + {1e3 * b:.1f} ms * n (R^2 = {r2:.5f}); marginal cost "
            + ", ".join(
                f"{sizes[i]}->{sizes[i + 1]}: {1e3 * m:.1f} ms/sample" for i, m in enumerate(marg)
            )
        )
        te = np.array([results["sizes"][n]["median_eval_s"] for n in sizes])
        be, ae = np.polyfit(ns, te, 1)
        marg_e = [(te[i + 1] - te[i]) / (ns[i + 1] - ns[i]) for i in range(len(ns) - 1)]
        results["fit_evaluation"] = {"a_s": ae, "b_s_per_sample": be, "marginal_s": marg_e}
        print(
            f"fit evaluation = {ae:.2f} s + {1e3 * be:.1f} ms * n; marginal cost "
            + ", ".join(
                f"{sizes[i]}->{sizes[i + 1]}: {1e3 * m:.1f} ms/sample" for i, m in enumerate(marg_e)
            )
        )
    workers = int(workers_used or os.cpu_count() or 1)
    ivp_n = workers if args.ivp_n is None else args.ivp_n
    if ivp_n > 0:
        pers, ivp = [], None
        for _ in range(args.repeats):
            per, ivp = ivp_baseline(ivp_n, workers)
            pers.append(per)
        per = statistics.median(pers)
        results["solve_ivp"] = {
            "samples": ivp_n,
            "workers": workers,
            "s_per_sample_runs": pers,
            "s_per_sample": per,
        }
        print(
            f"solve_ivp loop: median {per:.2f} s wall per sample ({ivp_n} sample(s) x 15 runs "
            f"on {workers} worker processes, {args.repeats} repeats: "
            + ", ".join(f"{v:.2f}" for v in pers)
            + "), extrapolated:"
        )
        for n in sizes:
            t = results["sizes"][n]["median_s"]
            print(f"  n = {n:5d}: {per * n:9.0f} s  = {per * n / t:6.0f} x study montecarlo")
            results["sizes"][n]["solve_ivp_extrapolated_s"] = per * n
            results["sizes"][n]["ratio"] = per * n / t
        if b is not None and b > 0:
            results["solve_ivp"]["ratio_to_marginal_cost"] = per / b
            print(f"  per sample against the fitted marginal cost b: {per / b:.0f} x")
        if first_run is not None and ivp is not None:
            mc = pd.read_parquet(first_run / "samples.parquet")
            merged = ivp.merge(mc, on=["sample", "controller", "scenario"], suffixes=("_ivp", ""))
            rel = np.abs(merged["rms_body_acc_ivp"] / merged["rms_body_acc"] - 1)
            results["solve_ivp"]["max_rel_diff_rms_body_acc"] = float(rel.max())
            print(
                f"  rms_body_acc, solve_ivp (RK45) vs rollout (RK4): max rel. diff {rel.max():.2e}"
            )
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2, default=float) + "\n")
    print(f"wrote {path}")
    if args.markdown:
        write_markdown(args.markdown, results, sizes)
    keep.cleanup()
    return 0


def write_markdown(path: str, results: dict, sizes: list[int]) -> None:
    """The README table: wall time per n and the baseline ratio, from this run."""
    ivp = results.get("solve_ivp", {})
    lines = [
        f"<!-- generated by benchmarks/bench_montecarlo.py: {results['cores']} cores, "
        f"{results.get('workers')} workers for both, medians of {results['repeats']} runs; "
        "5 controllers x 3 scenarios x 5 s per sample -->",
        "",
        "| n | study montecarlo median wall [s] | evaluation [s] | ms per sample "
        "| solve_ivp loop, extrapolated [s] | ratio |",
        "|---|---|---|---|---|---|",
    ]
    for n in sizes:
        r = results["sizes"][n]
        ext = r.get("solve_ivp_extrapolated_s")
        lines.append(
            f"| {n} | {num(r['median_s'])} | {num(r['median_eval_s'])} | "
            f"{num(1e3 * r['median_s'] / n)} | {num(ext) if ext else '-'} | "
            f"{num(r['ratio']) if 'ratio' in r else '-'} |"
        )
    if "fit" in results:
        f = results["fit"]
        lines += [
            "",
            f"Fit: wall = {num(f['a_s'])} s + {num(1e3 * f['b_s_per_sample'])} ms x n "
            f"(R^2 = {f['r2']:.4f}).",
        ]
    if ivp:
        lines.append(
            f"solve_ivp loop (plain numpy plant, CasADi controller step): "
            f"{ivp['s_per_sample']:.2f} s per sample on {ivp['workers']} workers"
            + (
                f", {num(ivp['ratio_to_marginal_cost'])} x the marginal cost per sample"
                if "ratio_to_marginal_cost" in ivp
                else ""
            )
            + (
                f"; rms_body_acc within {ivp['max_rel_diff_rms_body_acc']:.1e} of the rollout."
                if "max_rel_diff_rms_body_acc" in ivp
                else "."
            )
        )
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text("\n".join(lines) + "\n")
    print(f"wrote {target}")


if __name__ == "__main__":
    raise SystemExit(main())
