"""Wall time of one closed-loop run: this simulator (CasADi VM and JIT) vs the obvious alternatives.

Scenario: the hydraulic actuator with the PI force loop alone (the 'force-tracking' closed
loop), 1 kHz control, zero road, sine force command 1000 N at 2 Hz, 5 s, paper parameters,
the paper's nominal PI (Kp = 1, Ki = 0.5 1/s, f_max = 2000 N, i_max = 0.1 A; normalisation of
models/controllers.py).

Contenders, all run side by side in one process:

- ``casadi VM``: ``models.simulator.rollout_function(loop, N, jit=False)``, RK4 with 4
  sub-steps per sample, PI held over each sample (zero-order hold);
- ``casadi JIT``: the same rollout compiled with the system C compiler (``jit=True``); the
  one-off compile time is printed separately and not included;
- ``scipy RK45`` / ``scipy LSODA``: ``scipy.integrate.solve_ivp`` on a Python right-hand side
  of the same (smooth) dynamics, one call per control period so that the Python PI is held
  over each sample exactly as in the simulator (RK45 with max_step = 1 ms);
- ``scipy RK45 1 call``: one solve_ivp call over the whole run with a *continuous* PI inside
  the right-hand side, max_step = 1 ms: the fairest plain-scipy peer (no per-sample call
  overhead), part of the table;
- ``python-control``: ``control.input_output_response`` of a ``control.nlsys`` with the
  same plant and a *continuous* PI (integrator clamped at +-1 like the discrete one);
  python-control cannot mix the discrete PI with the continuous plant in one system. It
  integrates with solve_ivp RK45, max_step = 1 ms.

Agreement (exit 1 if violated): the contenders that solve the *same* discrete problem (PI
held per sample: both scipy "held" rows and the JIT) must reproduce the VM's force history
within 1e-4 of its RMS (measured: RK45 1.6e-9, LSODA 4.5e-6, JIT 0); the continuous-PI rows
are a slightly different controller (no sample-and-hold delay) and must agree within 3e-3
(measured 9.5e-4).

Run: ``.venv/bin/python benchmarks/bench_simulator.py [--repeats 7] [--slow-repeats 3]
[--markdown FILE] [--json FILE]``; ``--markdown`` writes the README's performance table
(ratios measured side by side in this run), ``--json`` every number.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import control
import numpy as np
from scipy.integrate import solve_ivp

from suspension_study.models.catalog import make_loop
from suspension_study.models.parameters import PARAMETER_SETS, PlantParams, get_params
from suspension_study.models.plant import EPS_P, EPS_XV, P_SCALE
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import compiler_available, road_inputs, rollout_function

TS = 1e-3  # s, control period
GAINS = {"Kp": 1.0, "Ki": 0.5, "f_max": 2000.0, "i_max": 0.1}
#: Relative RMS force-history difference against the VM allowed per kind of contender.
AGREE_TOL = {"held": 1e-4, "continuous": 3e-3}
#: Row label -> (README label, kind of PI).
LABELS = {
    "casadi JIT": ("this simulator, CasADi JIT", "held"),
    "casadi VM": ("this simulator, CasADi VM", "held"),
    "scipy RK45 (held PI)": ("scipy solve_ivp RK45, Python RHS, PI held per sample", "held"),
    "scipy LSODA (held PI)": ("scipy solve_ivp LSODA, same", "held"),
    "scipy RK45 1 call": ("scipy solve_ivp RK45, one call, continuous PI in the RHS", "continuous"),
    "python-control": ("python-control input_output_response (continuous PI)", "continuous"),
}


def plant_rhs(params: PlantParams) -> Callable[[np.ndarray, float], list[float]]:
    """Unscaled hydraulic quarter car, zero road: f(s, i_v) for s = [zs, zs', zu, zu', p_L, x_v].

    MODEL_NOTES sec. 1 (alpha-beta-gamma form) with the smooth sign and root of models.plant.
    """
    ms, mu, ks, bs, kt = params.m_s, params.m_u, params.k_s, params.b_s, params.k_t
    area, p_s, alpha, beta = params.A, params.P_s, params.alpha, params.beta
    gamma, tau, k_v = params.gamma, params.tau, params.k_v
    eps_p2 = EPS_P * EPS_P
    tanh, sqrt = math.tanh, math.sqrt

    def f(s, i_v: float) -> list[float]:
        zs, vs, zu, vu, p_l, x_v = s[0], s[1], s[2], s[3], s[4], s[5]
        f_a = area * p_l
        f_susp = ks * (zs - zu) + bs * (vs - vu)
        drop = p_s - tanh(x_v / EPS_XV) * p_l
        root = sqrt(0.5 * (drop + sqrt(drop * drop + eps_p2)))
        return [
            vs,
            (f_a - f_susp) / ms,
            vu,
            (f_susp - f_a - kt * zu) / mu,
            -beta * p_l - alpha * area * (vs - vu) + gamma * x_v * root,
            (k_v * i_v - x_v) / tau,
        ]

    return f


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def run_scipy_held(params, t, ref, method, rtol, atol) -> tuple[float, np.ndarray]:
    """Discrete PI held per sample + solve_ivp per control period; (final force, force[t_k])."""
    f = plant_rhs(params)
    kp, ki, f_max, i_max = GAINS["Kp"], GAINS["Ki"], GAINS["f_max"], GAINS["i_max"]
    s = np.zeros(6)
    q = 0.0
    forces = np.empty(t.size - 1)
    extra = {"max_step": TS} if method == "RK45" else {}
    for k in range(t.size - 1):
        f_a = params.A * s[4]
        forces[k] = f_a
        e_n = (_clip(ref[k], -f_max, f_max) - f_a) / f_max
        i_v = i_max * _clip(kp * e_n + q, -1.0, 1.0)
        q = _clip(q + ki * TS * e_n, -1.0, 1.0)
        sol = solve_ivp(
            lambda _t, x, i_v=i_v: f(x, i_v),
            (t[k], t[k + 1]),
            s,
            method=method,
            rtol=rtol,
            atol=atol,
            **extra,
        )
        s = sol.y[:, -1]
    return params.A * s[4], forces


def continuous_pi_rhs(params, t_ref: np.ndarray, ref: np.ndarray):
    """Plant + continuous clamped PI as one ODE in [zs, zs', zu, zu', p_L, x_v, q]."""
    f = plant_rhs(params)
    kp, ki, f_max, i_max = GAINS["Kp"], GAINS["Ki"], GAINS["f_max"], GAINS["i_max"]

    ref_list = [float(v) for v in ref]
    last = len(ref_list) - 2
    dt = float(t_ref[1] - t_ref[0])

    def rhs(t, x, cmd=None):
        if cmd is None:  # command linearly interpolated between samples, as python-control does
            pos = t / dt
            k = min(max(int(pos), 0), last)
            cmd = ref_list[k] + (ref_list[k + 1] - ref_list[k]) * (pos - k)
        q = x[6]
        e_n = (_clip(cmd, -f_max, f_max) - params.A * x[4]) / f_max
        i_v = i_max * _clip(kp * e_n + q, -1.0, 1.0)
        dq = ki * e_n
        if (q >= 1.0 and dq > 0.0) or (q <= -1.0 and dq < 0.0):
            dq = 0.0  # clamped integrator
        return [*f(x, i_v), dq]

    return rhs


def run_scipy_one_call(params, t, ref, rtol, atol) -> tuple[float, np.ndarray]:
    rhs = continuous_pi_rhs(params, t, ref)
    sol = solve_ivp(
        rhs, (t[0], t[-1]), np.zeros(7), "RK45", t_eval=t, max_step=TS, rtol=rtol, atol=atol
    )
    force = params.A * sol.y[4]
    return float(force[-1]), force[:-1]


def run_python_control(params, t, ref, rtol, atol) -> tuple[float, np.ndarray]:
    rhs = continuous_pi_rhs(params, t, ref)
    sys = control.nlsys(
        lambda tt, x, u, _p: rhs(tt, x, float(u[0])),
        lambda tt, x, u, _p: [params.A * x[4]],
        inputs=1,
        outputs=1,
        states=7,
        name="force_loop",
    )
    resp = control.input_output_response(
        sys,
        t,
        ref,
        np.zeros(7),
        solve_ivp_method="RK45",
        solve_ivp_kwargs={"max_step": TS, "rtol": rtol, "atol": atol},
    )
    force = np.asarray(resp.outputs).ravel()
    return float(force[-1]), force[:-1]


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    """Median wall time of ``repeats`` calls (s) and the last result."""
    times = []
    result = None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7, help="repeats of the fast runs (7)")
    ap.add_argument(
        "--slow-repeats", type=int, default=3, help="repeats of the Python-level solvers (3)"
    )
    ap.add_argument("--duration", type=float, default=5.0, help="simulated time, s (5)")
    ap.add_argument("--params", choices=list(PARAMETER_SETS), default="paper")
    ap.add_argument("--rtol", type=float, default=1e-6, help="rtol of the scipy solvers (1e-6)")
    ap.add_argument("--markdown", metavar="FILE", help="write the ratio table as markdown")
    ap.add_argument("--json", metavar="FILE", help="write every number as JSON")
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.slow_repeats < 1:
        ap.error("--repeats and --slow-repeats must be >= 1")

    params = get_params(args.params)
    road = make_road("step", args.duration, TS, height=0.0)  # zero road
    t = road.t
    ref = 1000.0 * np.sin(2 * np.pi * 2.0 * t)  # N
    n = t.size - 1
    # atol per state of the unscaled ODE: m, m/s, m, m/s, Pa, m (and the PI state, 1)
    atol6 = np.array([1e-9, 1e-8, 1e-9, 1e-8, 1.0, 1e-10]) * (args.rtol / 1e-6)
    atol7 = np.append(atol6, 1e-9 * (args.rtol / 1e-6))

    loop = make_loop("force-tracking", params, ts=TS)
    w = road_inputs(road, ref)
    x0 = loop.initial_state()
    p_vec = params.to_vector()
    g = loop.controller.gain_vector(GAINS)
    p_index = loop.state_names.index("p_L_scaled")

    def casadi_run(roll):
        def go():
            xs, ys = roll(x0, w, p_vec, g)
            force_row = np.array(ys)[loop.output_names.index("force")]
            return params.A * float(np.array(xs)[p_index, -1]) * P_SCALE, force_row

        return go

    vm = rollout_function(loop, n, jit=False)
    start = time.perf_counter()
    jit = rollout_function(loop, n, jit=True)
    compile_s = time.perf_counter() - start
    jit_ok = compiler_available() and jit.name() == "rollout_jit"
    casadi_run(jit)()  # first call, not timed (loads the compiled code)
    casadi_run(vm)()

    fast, slow = args.repeats, args.slow_repeats
    rows: list[tuple[str, int, float, float, np.ndarray]] = []

    def bench(label: str, fn, repeats: int) -> None:
        secs, (final, forces) = median_time(fn, repeats)
        rows.append((label, repeats, secs, final, np.asarray(forces)))
        print(f"  done: {label:<22s} {secs * 1e3:9.2f} ms", flush=True)

    print(
        f"force-tracking loop, {args.params} parameters, {args.duration:g} s at 1 kHz "
        f"(N = {n}), sine command 1000 N at 2 Hz, zero road"
    )
    print(
        f"JIT compile (one-off, not in the timings): {compile_s:.3f} s"
        + ("" if jit_ok else "  [no working C compiler: 'JIT' is the virtual machine]")
    )
    bench("casadi VM", casadi_run(vm), fast)
    bench("casadi JIT", casadi_run(jit), fast)
    bench(
        "scipy RK45 (held PI)",
        lambda: run_scipy_held(params, t, ref, "RK45", args.rtol, atol6),
        slow,
    )
    bench(
        "scipy LSODA (held PI)",
        lambda: run_scipy_held(params, t, ref, "LSODA", args.rtol, atol6),
        slow,
    )
    bench("scipy RK45 1 call", lambda: run_scipy_one_call(params, t, ref, args.rtol, atol7), slow)
    bench("python-control", lambda: run_python_control(params, t, ref, args.rtol, atol7), slow)

    t_vm = rows[0][2]
    t_jit = rows[1][2]
    f_vm = rows[0][4]
    rms_vm = float(np.sqrt(np.mean(f_vm**2)))
    print()
    print(
        f"scipy tolerances: rtol {args.rtol:g}, atol (m, m/s, m, m/s, Pa, m) "
        + ", ".join(f"{a:g}" for a in atol6)
    )
    header = (
        f"{'method':<22s} {'runs':>4s} {'median ms':>10s} {'/ JIT':>8s} {'/ VM':>8s} "
        f"{'final force N':>14s} {'RMS force N':>12s} {'rel. RMS diff vs VM':>20s}"
    )
    print(header)
    print("-" * len(header))
    table = []
    failures = []
    for label, reps, secs, final, forces in rows:
        diff = float(np.sqrt(np.mean((forces - f_vm) ** 2))) / rms_vm
        rms = float(np.sqrt(np.mean(forces**2)))
        kind = LABELS[label][1]
        if not diff < AGREE_TOL[kind]:
            failures.append(f"{label}: {diff:.2e} >= {AGREE_TOL[kind]:g} ({kind} PI)")
        table.append(
            {
                "method": label,
                "readme_label": LABELS[label][0],
                "pi": kind,
                "runs": reps,
                "median_ms": secs * 1e3,
                "ratio_to_jit": secs / t_jit,
                "ratio_to_vm": secs / t_vm,
                "final_force_N": final,
                "rms_force_N": rms,
                "rel_rms_diff_vs_vm": diff,
            }
        )
        print(
            f"{label:<22s} {reps:>4d} {secs * 1e3:10.2f} {secs / t_jit:8.1f} {secs / t_vm:8.2f} "
            f"{final:14.3f} {rms:12.3f} {diff:20.2e}"
        )
    verdict = "agree" if not failures else "DISAGREE"
    print(
        f"\nforce histories {verdict} (bounds vs VM: {AGREE_TOL['held']:g} for the held PI, "
        f"{AGREE_TOL['continuous']:g} for the continuous PI)"
        + "".join(f"\n  {f}" for f in failures)
    )
    setup = {
        "scenario": f"force-tracking loop, {args.params} parameters, {args.duration:g} s at 1 kHz, "
        "sine command 1000 N at 2 Hz, zero road",
        "cores": os.cpu_count(),
        "jit_compile_s": compile_s,
        "jit_available": jit_ok,
        "rtol": args.rtol,
    }
    order = sorted(table, key=lambda r: r["median_ms"])
    if args.json:
        write_file(args.json, json.dumps({"setup": setup, "rows": order}, indent=2) + "\n")
    if args.markdown:
        lines = [
            f"<!-- generated by benchmarks/bench_simulator.py: {setup['scenario']}; "
            f"{setup['cores']} cores; medians of {fast} (CasADi) / {slow} (Python-level) runs; "
            f"JIT compile {compile_s:.2f} s, not included -->",
            "",
            "| method | median [ms] | ratio to JIT | ratio to VM | force difference vs VM |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['readme_label']} | {num(r['median_ms'])} | {num(r['ratio_to_jit'])} | "
            f"{num(r['ratio_to_vm'])} | {r['rel_rms_diff_vs_vm']:.1e} |"
            for r in order
        ]
        write_file(args.markdown, "\n".join(lines) + "\n")
    return 0 if not failures else 1


def num(v: float) -> str:
    """A measured number for a table: integers from 10 up, else two significant digits."""
    return f"{v:.0f}" if abs(v) >= 10 else f"{v:.2g}"


def write_file(path: str, text: str) -> None:
    """Write ``text`` to ``path`` (parent folders created) and say so."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(text)
    print(f"wrote {target}")


if __name__ == "__main__":
    raise SystemExit(main())
