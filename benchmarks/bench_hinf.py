"""The H-infinity design's cost and checks, measured side by side in one run.

Timed (median of ``--repeats``, wall time, on this machine):

- ``design``: one H-infinity design from scratch (plant from the toolkit's linearisation,
  generalised plant, the verified gamma bisection, the central controller, the
  discretisation) against python-control's ``hinfsyn`` on the same generalised plant (SB10AD's
  own bisection from gamma = 1e100, which returns a controller that misses its gamma here:
  its closed-loop norm is printed beside it), with slycot's bundled BLAS as it comes and on
  one thread;
- ``derivative``: the tuning's Jacobian of the realisation with respect to rho, Kp and Ki
  (split at the design's gamma, :class:`models.hinf.HinfDerivation`) against one design and
  against four-point central differences of whole designs (twelve designs near a known
  gamma);
- ``LQG filter``: the Kalman filter design (``solve_discrete_are``) and its Jacobian.

Checked (the issue's numbers, also asserted in tests/test_hinf.py):

- gamma achieved against the H-infinity norm swept on the implemented discrete loop (2 %);
- the discrete controller's response against the continuous one below fs/10 (1 %), and
  Tustin's for comparison;
- stability and both disk margins >= 0.3 at the Monte Carlo's ``--n`` plants (default scatter,
  random sampling, seed 0) for the three named designs and the LQG.

    .venv/bin/python benchmarks/bench_hinf.py [--repeats 5] [--n 500] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import subprocess
import time
from pathlib import Path

import control
import numpy as np

from suspension_study.models import hinf
from suspension_study.models.catalog import make_controller, make_loop
from suspension_study.models.linearize import loop_margins, stability_summaries
from suspension_study.models.parameters import get_params
from suspension_study.study.montecarlo.sampling import draw_samples, load_scatter

PARAMS = get_params("paper")
TS = 1e-3
NAMED = ("hinf-comfort", "hinf", "hinf-handling")


def timed(fun, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fun()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def num(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}g}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--n", type=int, default=500, help="Monte Carlo plants of the check")
    ap.add_argument("--markdown", metavar="FILE")
    args = ap.parse_args()
    lines = []

    c = make_controller("hinf", PARAMS, TS)
    v = c.default_gains()
    w = {k: v[k] for k in hinf.DESIGN_GAINS}
    fg = {k: v[k] for k in hinf.FORCE_LOOP_NAMES}

    def scratch():
        hinf._DESIGNS.clear()
        hinf._GAMMA_GUESS.clear()
        hinf.outer_plant._CACHE.clear()
        hinf.design(PARAMS, TS, w, fg)

    t_design = timed(scratch, args.repeats)
    d = hinf.design(PARAMS, TS, w, fg)
    p = control.ss(*hinf._scaled(d.generalised))
    t_syn = timed(lambda: control.hinfsyn(p, 2, 1), args.repeats)

    def syn_one_thread():
        with hinf.one_blas_thread():
            control.hinfsyn(p, 2, 1)

    t_syn1 = timed(syn_one_thread, args.repeats)
    _, cl, gam, _ = control.hinfsyn(p, 2, 1)
    cl_norm = float(control.linfnorm(cl)[0])
    der = c.derivation
    x = np.array([v[k] for k in der.inputs])
    free = tuple(der.inputs.index(k) for k in ("rho", "Kp", "Ki"))

    def jac():
        der._jacobians.clear()
        hinf._DESIGNS.clear()  # every difference point a new design, as in a tuning
        der.jacobian(x, free)

    def jac_whole():
        der._jacobians.clear()
        hinf._DESIGNS.clear()
        der.differences(x, free)

    t_jac = timed(jac, args.repeats)
    t_jac_whole = timed(jac_whole, args.repeats)
    der.values(x)
    t_val = timed(lambda: der.values(x), args.repeats)
    cq = make_controller("lqg", PARAMS, TS)
    dq = cq.derivation
    xq = np.array([cq.default_gains()[k] for k in dq.inputs])
    t_kf = timed(lambda: dq.values(xq), args.repeats)

    def kf_jac():
        dq._jacobians.clear()
        dq.jacobian(xq, (dq.inputs.index("Kp"), dq.inputs.index("Ki")))

    t_kf_jac = timed(kf_jac, args.repeats)

    lines += [
        "| computation | wall time [s] | against |",
        "|---|---:|---|",
        f"| H∞ design from scratch (verified bisection, one BLAS thread) | {num(t_design)} | "
        f"control.hinfsyn {num(t_syn)} s (x{num(t_syn / t_design, 2)}), on one BLAS thread "
        f"{num(t_syn1)} s (x{num(t_syn1 / t_design, 2)}); its gamma {num(gam, 4)}, its closed "
        f"loop's norm {num(cl_norm, 4)}; verified gamma_opt {num(d.gamma_opt, 4)} |",
        f"| realisation, cached design | {num(t_val)} | |",
        f"| Jacobian in rho, Kp, Ki, split at gamma (2 bisections and 4 fixed-gamma "
        f"controllers per input, 4 for dR/dgamma) | {num(t_jac)} | "
        f"x{num(t_jac / t_design, 2)} one design from scratch; four-point differences of "
        f"whole designs ({der.fd_order * len(free)} designs) {num(t_jac_whole)} s "
        f"(x{num(t_jac_whole / t_jac, 2)} the split) |",
        f"| LQG filter | {num(t_kf)} | Jacobian in Kp, Ki {num(t_kf_jac)} s |",
        "",
    ]

    samples = draw_samples(load_scatter(None, PARAMS), args.n, "random", 0)
    lines += [
        "| design | gamma achieved [1] | swept discrete [1] | check [%] | response error fit / "
        "Tustin [%] | disk margin force / outer [1] | stable / DM >= 0.3 of MC plants |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name in (*NAMED, "lqg"):
        loop = make_loop(name, PARAMS, TS)
        m = loop_margins(loop, PARAMS)
        res = stability_summaries(loop, samples.P, loop.gain_vector())
        ok = int(np.sum(res.stable & (res.disk_margin >= 0.3)))
        dm = f"{num(m['force_loop']['disk_margin'])} / {num(m['outer_loop']['disk_margin'])}"
        mc = f"{int(np.sum(res.stable))} / {ok} of {len(samples.P)}"
        if name == "lqg":
            lines.append(f"| {name} | - | - | - | - | {dm} | {mc} |")
            continue
        gamma, f_peak, dd = hinf.closed_loop_gamma(PARAMS, TS, loop.controller.default_gains())
        err = hinf.response_errors(dd)
        lines.append(
            f"| {name} (rho {num(dd.weights['rho'], 2)}) | {num(dd.gamma_achieved, 5)} | "
            f"{num(gamma, 5)} at {num(f_peak)} Hz | {num(100 * (gamma / dd.gamma_achieved - 1))} "
            f"| {num(100 * err['fit'])} / {num(100 * err['tustin'])} | {dm} | {mc} |"
        )
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    head = (
        f"bench_hinf.py at {commit or '?'}: {platform.platform()}, "
        f"{platform.processor() or platform.machine()}, Python {platform.python_version()}; "
        f"medians of {args.repeats}; MC check on {args.n} plants"
    )
    text = "\n".join([head, "", *lines]) + "\n"
    print(text)
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(text)


if __name__ == "__main__":
    main()
