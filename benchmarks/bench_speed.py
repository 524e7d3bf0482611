"""Speed at the limit, side by side in one run: single runs, cost per control period, the
Monte Carlo, a JAX vmap of the same loop, and Dask against local processes.

Sections (``--sections``, default all):

``single``
    One 5 s af-afc run on the ``sine`` scenario road (5 cm, 3 Hz), paper parameters: the bare
    rollouts (CasADi ``mapaccum`` JIT-compiled by gcc -O2, numpy buffers; the one-lane
    batched kernel that ``simulate(jit=True)`` runs), ``simulate()``, the
    study's run (``study.runs.run_controller``: simulate, every metric, plus the
    ``to_pandas()`` table), against ``scipy.integrate.solve_ivp`` RK45 on a plain numpy
    right-hand side of the same hydraulic quarter car (unscaled states, the smooth valve
    terms of ``models.plant``, road interpolated linearly, rtol 1e-6, max_step 1 ms, one call
    per control period with the valve current held) and ``python-control``
    (``input_output_response`` of a ``control.nlsys`` of that plant, one call per control
    period: python-control cannot hold a discrete controller over a continuous plant in
    one system). The controller of both comparators is the project's CasADi step, called once
    per period. Checked: RMS body acceleration of each against the rollout.
``periods``
    ns per control period of every Monte Carlo controller beside its CasADi instruction count:
    the scalar JIT rollout (gcc ``-O2``, what ``rollout_function(jit=True)`` builds) of one
    sample, and the batched structure-of-arrays kernel (``models.batched_rollout``) of 64
    samples, under its default flags and the alternatives (``-O2``, ``-O3 -march=native``,
    ``-ffast-math``), lanes 1, 4, 8. Checked: the kernel's outputs against the scalar rollout.
``montecarlo``
    ``study montecarlo --n N`` (default 500; five controllers, three scenarios, 5 s) as a fresh
    process with ``--workers 2``, and the same with ``--scheduler`` on a Dask LocalCluster of
    2 worker processes (1 thread each) started here, ``--mc-repeats`` pairs interleaved:
    wall time and the evaluation phase from the manifest (medians), the ratio per pair, and
    a breakdown of one chunk in this process. The summaries of the two runs must be equal.
``jax``
    The skyhook loop on the sine road for the same N scattered plants (the Monte Carlo's
    default scatter, random sampler, seed 0): the batched kernel in this process (one core),
    against ``jax.jit(jax.vmap(lax.scan(step)))`` where ``step`` is the project's CasADi
    step transcribed instruction by instruction into ``jax.numpy`` (so the very same
    operations; float64). Compile times are excluded from both. Skipped with a message when
    JAX is not installed (``pip install -e ".[bench]"``). Checked: max difference of every
    output over its peak.
``mc_jax``
    ``study montecarlo --n N --controllers skyhook --scenarios sine`` (fresh process, default
    workers; the evaluation phase of its manifest: rollouts, metrics, stability and the
    chunk files) against the JAX rollout alone of ``jax`` for the same N, run right after
    each command, ``--mc-repeats`` times.

Run: ``.venv/bin/python benchmarks/bench_speed.py [--n 500] [--repeats 5]
[--sections single,periods,montecarlo,jax] [--markdown out/speed.md]``. About 10 minutes on
the 2-core reference machine. Times are medians; the machine load is printed with them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from suspension_study.models.batched_rollout import (
    DEFAULT_FLAGS,
    DEFAULT_LANES,
    batched_rollout,
)
from suspension_study.models.catalog import make_loop
from suspension_study.models.parameters import PARAM_NAMES, PlantParams, get_params
from suspension_study.models.plant import EPS_P, EPS_XV
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import (
    call_numpy,
    compiler_available,
    find_divergence,
    road_inputs,
    rollout_function,
    simulate,
)
from suspension_study.study.montecarlo.evaluation import WIDE_LANES
from suspension_study.study.montecarlo.sampling import default_scatter, draw_samples
from suspension_study.study.runs import RunSettings, run_controller
from suspension_study.study.scenarios import SCENARIOS

DT = 1e-3
DURATION = 5.0
MC_CONTROLLERS = ("passive", "skyhook", "lqr", "af", "af-afc")
ROWS: list[tuple[str, str, str, str]] = []  # section, item, value, note


def row(section: str, item: str, value: str, note: str = "") -> None:
    """Record one line of the result table and print it."""
    ROWS.append((section, item, value, note))
    print(f"  {section:<11s} {item:<46s} {value:>14s}  {note}", flush=True)


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    """Median wall time (s) of ``repeats`` calls, and the last result."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def sine_road(duration: float = DURATION):
    sc = SCENARIOS["sine"]
    return make_road(sc.road, duration, DT, **sc.settings)


# ----------------------------------------------------------------------------- single run
def numpy_plant(params: PlantParams) -> Callable[[np.ndarray, float, float], list[float]]:
    """Plain numpy/math right-hand side of the hydraulic quarter car (models.plant, smooth),
    unscaled states s = [zs, zs', zu, zu', p_L (Pa), x_v (m)]; f(s, i_v, z_r)."""
    ms, mu, ks, bs, kt = params.m_s, params.m_u, params.k_s, params.b_s, params.k_t
    area, p_s, alpha, beta = params.A, params.P_s, params.alpha, params.beta
    gamma, tau, k_v = params.gamma, params.tau, params.k_v
    eps2 = EPS_P * EPS_P
    tanh, sqrt = math.tanh, math.sqrt

    def f(s, i_v: float, z_r: float) -> list[float]:
        zs, vs, zu, vu, p_l, x_v = s[0], s[1], s[2], s[3], s[4], s[5]
        f_a = area * p_l
        f_susp = -ks * (zs - zu) - bs * (vs - vu)
        d = p_s - tanh(x_v / EPS_XV) * p_l
        root = sqrt(0.5 * (d + sqrt(d * d + eps2)))
        return [
            vs,
            (f_susp + f_a) / ms,
            vu,
            (-f_susp - kt * (zu - z_r) - f_a) / mu,
            -beta * p_l - alpha * area * (vs - vu) + gamma * x_v * root,
            (k_v * i_v - x_v) / tau,
        ]

    return f


def _meas(s: np.ndarray, f, area: float, z_r: float) -> np.ndarray:
    """The controller's measurements (models.controllers.MEAS_NAMES) from the numpy plant."""
    d = f(s, 0.0, z_r)  # the accelerations do not depend on the valve current
    return np.array([s[0], s[1], s[2], s[3], d[1], d[3], area * s[4], s[4], s[5], z_r])


def held_loop(params, road, loop, advance: Callable) -> np.ndarray:
    """Body acceleration at t_k of a run whose plant is advanced by ``advance(s, i_v, k)``
    over each period, with the project's controller step held in between."""
    f = numpy_plant(params)
    ctrl = loop.controller
    step = ctrl.step
    g = ctrl.gain_vector()
    xc = np.array(ctrl.x0, dtype=float)
    s = np.zeros(6)
    n = road.t.size - 1
    acc = np.empty(n)
    for k in range(n):
        y = _meas(s, f, params.A, float(road.z_r[k]))
        acc[k] = y[4]
        xc_next, u, _ = step(xc, y, 0.0, g)
        xc = np.asarray(xc_next).ravel()
        s = advance(s, float(u), k)
    return acc


def run_scipy(params, road, loop) -> np.ndarray:
    from scipy.integrate import solve_ivp

    f = numpy_plant(params)
    t, zr = road.t, road.z_r
    atol = np.array([1e-9, 1e-8, 1e-9, 1e-8, 1.0, 1e-10])

    def advance(s, i_v, k):
        t0, z0, slope = t[k], zr[k], (zr[k + 1] - zr[k]) / DT
        sol = solve_ivp(
            lambda tt, x: f(x, i_v, z0 + slope * (tt - t0)),
            (t[k], t[k + 1]),
            s,
            method="RK45",
            rtol=1e-6,
            atol=atol,
            max_step=DT,
        )
        return sol.y[:, -1]

    return held_loop(params, road, loop, advance)


def run_python_control(params, road, loop) -> np.ndarray:
    import control

    f = numpy_plant(params)
    sys_ = control.nlsys(
        lambda tt, x, u, _p: f(x, u[0], u[1]),
        None,
        inputs=2,
        states=6,
        name="hydraulic_quarter_car",
    )
    t, zr = road.t, road.z_r
    atol = np.array([1e-9, 1e-8, 1e-9, 1e-8, 1.0, 1e-10])

    def advance(s, i_v, k):
        resp = control.input_output_response(
            sys_,
            [t[k], t[k + 1]],
            np.array([[i_v, i_v], [zr[k], zr[k + 1]]]),
            s,
            solve_ivp_method="RK45",
            solve_ivp_kwargs={"max_step": DT, "rtol": 1e-6, "atol": atol},
        )
        return np.asarray(resp.states)[:, -1]

    return held_loop(params, road, loop, advance)


def section_single(args) -> None:
    params = get_params("paper")
    loop = make_loop("af-afc", params)
    road = sine_road()
    n = road.t.size - 1
    roll = rollout_function(loop, n, jit=True)
    args_roll = [loop.initial_state(0.0), road_inputs(road), params.to_vector()]
    args_roll.append(loop.controller.gain_vector())
    settings = RunSettings(params=params)
    call_numpy(roll, args_roll)
    simulate(loop, road, params, jit=True)

    def study_run():
        res, metrics = run_controller("af-afc", road, settings)
        return res.to_pandas(), metrics

    study_run()
    kernel = batched_rollout(loop.step, n, lanes=1)  # what simulate(jit=True) runs
    p_row = params.to_vector()[None, :]
    kernel(args_roll[0], args_roll[1], p_row, args_roll[3], states=True)
    reps = args.repeats
    t_casadi, (_, ys) = median_time(lambda: call_numpy(roll, args_roll), reps)
    t_bare, _ = median_time(
        lambda: kernel(args_roll[0], args_roll[1], p_row, args_roll[3], states=True), reps
    )
    t_sim, _ = median_time(lambda: simulate(loop, road, params, jit=True), reps)
    t_run, _ = median_time(study_run, reps)
    acc_ref = ys[loop.output_names.index("zs_ddot")]
    rms_ref = float(np.sqrt(np.mean(acc_ref**2)))
    row(
        "single",
        "af-afc 5 s: bare CasADi JIT rollout (-O2)",
        f"{t_casadi * 1e3:.2f} ms",
        f"numpy buffers; {t_casadi / t_bare:.2f}x the kernel",
    )
    row(
        "single",
        "af-afc 5 s: bare kernel rollout (1 lane)",
        f"{t_bare * 1e3:.2f} ms",
        "outputs and states, what simulate() runs",
    )
    row("single", "af-afc 5 s: simulate()", f"{t_sim * 1e3:.2f} ms", f"{t_sim / t_bare:.2f}x bare")
    row(
        "single",
        "af-afc 5 s: run_controller + to_pandas",
        f"{t_run * 1e3:.2f} ms",
        f"{t_run / t_bare:.2f}x bare (simulate, metrics, table)",
    )
    for label, fn in (("scipy solve_ivp RK45", run_scipy), ("python-control", run_python_control)):
        secs, acc = median_time(lambda fn=fn: fn(params, road, loop), args.slow_repeats)
        rms = float(np.sqrt(np.mean(np.asarray(acc) ** 2)))
        row(
            "single",
            f"af-afc 5 s: {label}",
            f"{secs * 1e3:.0f} ms",
            f"simulate() {secs / t_sim:.0f}x faster; RMS acc {rms:.4f} vs {rms_ref:.4f} m/s^2",
        )


# ----------------------------------------------------------------------------- per period
FAST_MATH = ("-O3", "-march=native", "-ffast-math")


def divergence_detected(flags: tuple[str, ...]) -> bool:
    """Whether a kernel built with ``flags`` still reports a diverging af-afc run (the body
    mass of one sample 1e-9 kg, a NaN stiffness in another) like the scalar path does."""
    loop = make_loop("af-afc", get_params("paper"))
    W = road_inputs(sine_road(0.2))
    P = np.tile(get_params("paper").to_vector(), (4, 1))
    P[1, PARAM_NAMES.index("m_s")] = 1e-9
    P[2, PARAM_NAMES.index("k_s")] = math.nan
    br = batched_rollout(loop.step, W.shape[1], 4, flags)
    Y = br(loop.initial_state(0.0), W, P, loop.controller.gain_vector())
    names = tuple(loop.output_names)
    found = [find_divergence(Y[:, i], names, P[i, PARAM_NAMES.index("P_s")]) for i in range(4)]
    return [f is not None for f in found] == [False, True, True, False]


def _scattered(n: int) -> np.ndarray:
    return np.array(draw_samples(default_scatter(get_params("paper")), n).P)


def section_periods(args) -> None:
    params = get_params("paper")
    road = sine_road()
    W = road_inputs(road)
    n = W.shape[1]
    P = _scattered(64)
    variants = [
        ("kernel -O2 (lanes 4)", ("-O2",), 4),
        ("kernel -O3 -march=native (lanes 4)", ("-O3", "-march=native"), 4),
        (
            "kernel -O3 -march=native -ffast-math (lanes 4)",
            ("-O3", "-march=native", "-ffast-math"),
            4,
        ),
        ("kernel default flags, lanes 1", DEFAULT_FLAGS, 1),
        (f"kernel default flags, lanes {DEFAULT_LANES} (used: chunks < 8)", DEFAULT_FLAGS,
         DEFAULT_LANES),
        (f"kernel default flags, lanes {WIDE_LANES} (used: chunks >= 8)", DEFAULT_FLAGS,
         WIDE_LANES),
    ]  # fmt: skip
    for label, flags in (("default flags", DEFAULT_FLAGS), ("-ffast-math", FAST_MATH)):
        ok = divergence_detected(tuple(flags))
        row("periods", f"divergence detection, {label}", "kept" if ok else "LOST", " ".join(flags))
    for name in MC_CONTROLLERS:
        loop = make_loop(name, params)
        g = loop.controller.gain_vector()
        x0 = loop.initial_state(0.0)
        n_ins = loop.step.n_instructions()
        roll = rollout_function(loop, n, jit=True)
        call_numpy(roll, [x0, W, P[0], g])
        t_scalar, out = median_time(
            lambda roll=roll, x0=x0, g=g: [call_numpy(roll, [x0, W, P[i], g])[1] for i in (0, 1)],
            args.repeats,
        )
        ns_scalar = t_scalar / 2 / n * 1e9
        row(
            "periods",
            f"{name}: CasADi JIT -O2, 1 sample",
            f"{ns_scalar:.0f} ns/period",
            f"{n_ins} instructions, {ns_scalar / n_ins:.2f} ns/instruction",
        )
        ref = np.stack(out, axis=1)
        peak = np.max(np.abs(ref), axis=(1, 2), keepdims=True)
        for label, flags, lanes in variants:
            if name not in ("skyhook", "af-afc") and "(used" not in label:
                continue  # the flag study on the two extremes only
            br = batched_rollout(loop.step, n, lanes, tuple(flags))
            br(x0, W, P[:lanes], g)
            secs, Y = median_time(lambda br=br, x0=x0, g=g: br(x0, W, P, g), args.repeats)
            err = float(np.max(np.abs(Y[:, :2] - ref) / np.where(peak > 0, peak, 1)))
            ns = secs / P.shape[0] / n * 1e9
            row(
                "periods",
                f"{name}: {label}",
                f"{ns:.0f} ns/period",
                f"{ns / n_ins:.3f} ns/instr, {ns_scalar / ns:.1f}x scalar, diff {err:.1e}",
            )


# ----------------------------------------------------------------------------- Monte Carlo
def run_montecarlo(n: int, out: Path, extra: list[str]) -> tuple[float, dict]:
    cmd = [sys.executable, "-m", "suspension_study", "montecarlo", "--n", str(n)]
    cmd += ["--out", str(out), "--no-progress", *extra]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    return wall, json.loads((out / "manifest.json").read_text())


def evaluation_breakdown(chunk: int = 8) -> dict[str, float]:
    """Seconds of one default Monte Carlo chunk in this process, by part: the rollouts, the
    metrics and the linearised stability (``study.montecarlo.evaluation``'s own pieces), the
    stability both batched over the chunk (what the run does) and one sample at a time (the
    previous path, for comparison; not part of the total)."""
    from suspension_study.study.montecarlo import evaluation as ev
    from suspension_study.study.montecarlo.spec import MonteCarloSpec

    nominal = get_params("paper")
    spec = MonteCarloSpec(n=chunk, scatter=default_scatter(nominal), settings=RunSettings(nominal))
    payload = ev.build_payload(spec, ev.build_jobs(spec), "bench-speed")
    task = ev.make_tasks(draw_samples(spec.scatter, chunk), chunk)[0]
    parts = {"rollouts": 0.0, "metrics": 0.0, "stability": 0.0, "stability per sample": 0.0}
    for job in payload.controllers:
        for scen in payload.scenarios:
            W, _ = ev._scenario_inputs(payload, scen, task)
            ev._simulate_batch(payload, job, W, task.P)  # warm-up
            t0 = time.perf_counter()
            Y, _ = ev._simulate_batch(payload, job, W, task.P)
            t1 = time.perf_counter()
            ev.batch_metrics(Y, job.output_names, payload.dt, task.P)
            parts["rollouts"] += t1 - t0
            parts["metrics"] += time.perf_counter() - t1
        ev.linearised_stability_batch(job.loop, task.P, job.g)  # warm-up (mapped Function)
        t0 = time.perf_counter()
        ev.linearised_stability_batch(job.loop, task.P, job.g)
        t1 = time.perf_counter()
        for i in range(task.size):
            ev.linearised_stability(job.loop, task.P[i], job.g)
        parts["stability"] += t1 - t0
        parts["stability per sample"] += time.perf_counter() - t1
    return parts


def section_montecarlo(args) -> None:
    from distributed import LocalCluster

    parts = evaluation_breakdown()
    before = parts.pop("stability per sample")
    total = sum(parts.values())
    row(
        "montecarlo",
        "one chunk of 8 samples in-process: parts",
        f"{total:.2f} s",
        ", ".join(f"{k} {100 * v / total:.0f} %" for k, v in parts.items())
        + f"; stability one sample at a time {before:.2f} s ({before / parts['stability']:.1f}x"
        " the batched)",
    )

    periods = args.n * len(MC_CONTROLLERS) * 3 * round(DURATION / DT)
    runs: dict[str, list[tuple[float, float]]] = {"processes": [], "dask": []}
    same = True
    with (
        tempfile.TemporaryDirectory() as tmp,
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
    ):
        options = {
            "processes": ["--workers", "2"],
            "dask": ["--scheduler", cluster.scheduler_address],
        }
        for r in range(args.mc_repeats):  # interleaved: the load of a shared machine drifts
            for key, extra in options.items():
                out = Path(tmp) / f"{key}{r}"
                wall, man = run_montecarlo(args.n, out, extra)
                runs[key].append((wall, man["timings_s"]["evaluation"]))
            same &= (Path(tmp) / f"processes{r}" / "summary.csv").read_text() == (
                Path(tmp) / f"dask{r}" / "summary.csv"
            ).read_text()
    ev = {k: statistics.median(e for _, e in v) for k, v in runs.items()}
    wall = {k: statistics.median(w for w, _ in v) for k, v in runs.items()}
    ratios = [d[1] / p[1] for p, d in zip(runs["processes"], runs["dask"], strict=True)]
    row(
        "montecarlo",
        f"study montecarlo --n {args.n} --workers 2",
        f"{ev['processes']:.2f} s eval",
        f"wall {wall['processes']:.1f} s; {ev['processes'] * 2 / periods * 1e9:.0f} ns per "
        f"period per core, all included; median of {args.mc_repeats}",
    )
    row(
        "montecarlo",
        f"study montecarlo --n {args.n} --scheduler (LocalCluster 2x1)",
        f"{ev['dask']:.2f} s eval",
        f"wall {wall['dask']:.1f} s; eval / processes per pair: "
        + ", ".join(f"{q:.2f}" for q in ratios)
        + "; summaries "
        + ("equal" if same else "DIFFER"),
    )


# ----------------------------------------------------------------------------- JAX
def jax_step(step: ca.Function):
    """The CasADi step transcribed into jax.numpy, instruction by instruction."""
    import jax.numpy as jnp

    binary = {
        ca.OP_ADD: jnp.add,
        ca.OP_SUB: jnp.subtract,
        ca.OP_MUL: jnp.multiply,
        ca.OP_DIV: jnp.divide,
        ca.OP_FMIN: jnp.fmin,
        ca.OP_FMAX: jnp.fmax,
    }
    unary = {
        ca.OP_NEG: jnp.negative,
        ca.OP_TWICE: lambda a: 2.0 * a,
        ca.OP_SQ: jnp.square,
        ca.OP_SQRT: jnp.sqrt,
        ca.OP_TANH: jnp.tanh,
        ca.OP_EXP: jnp.exp,
        ca.OP_FABS: jnp.abs,
    }
    program = [
        (
            step.instruction_id(k),
            step.instruction_input(k),
            step.instruction_output(k),
            float(step.instruction_constant(k)),
        )
        for k in range(step.n_instructions())
    ]
    nx, ny = step.nnz_out(0), step.nnz_out(1)

    def f(x, w, p, g):
        ins = (x, w, p, g)
        work: dict[int, object] = {}
        outs: list[list] = [[None] * nx, [None] * ny]
        for op, arg, res, const in program:
            if op == ca.OP_INPUT:
                work[res[0]] = ins[arg[0]][arg[1]]
            elif op == ca.OP_OUTPUT:
                outs[res[0]][res[1]] = work[arg[0]]
            elif op == ca.OP_CONST:
                work[res[0]] = const
            elif op in binary:
                work[res[0]] = binary[op](work[arg[0]], work[arg[1]])
            elif op in unary:
                work[res[0]] = unary[op](work[arg[0]])
            else:
                raise NotImplementedError(f"CasADi operation {op}")
        return jnp.stack([jnp.asarray(v, dtype=jnp.float64) for v in outs[0]]), jnp.stack(
            [jnp.asarray(v, dtype=jnp.float64) for v in outs[1]]
        )

    return f


def section_jax(args) -> None:
    try:
        import jax
    except ImportError:
        row("jax", "skipped", "-", 'JAX not installed: pip install -e ".[bench]"')
        return
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    params = get_params("paper")
    loop = make_loop("skyhook", params)
    road = sine_road()
    W = road_inputs(road)
    n = W.shape[1]
    P = _scattered(args.n)
    g = loop.controller.gain_vector()
    x0 = loop.initial_state(0.0)
    br = batched_rollout(loop.step, n)
    br(x0, W, P[:8], g)
    f = jax_step(loop.step)

    def one(p):
        def body(x, w):
            xn, y = f(x, w, p, jnp.asarray(g))
            return xn, y

        _, ys = jax.lax.scan(body, jnp.asarray(x0), jnp.asarray(W.T))
        return ys.T  # ny x N

    batched = jax.jit(jax.vmap(one))
    t0 = time.perf_counter()
    batched(jnp.asarray(P)).block_until_ready()
    compile_s = time.perf_counter() - t0
    # interleaved repeats (the load of a shared machine drifts)
    contenders = {
        "kernel1": lambda: br(x0, W, P, g),
        "kernel2": lambda: br(x0, W, P, g, threads=2),
        "jax": lambda: batched(jnp.asarray(P)).block_until_ready(),
    }
    wall: dict[str, list[float]] = {k: [] for k in contenders}
    out: dict[str, object] = {}
    for _ in range(args.repeats):
        for key, fn in contenders.items():
            t0 = time.perf_counter()
            out[key] = fn()
            wall[key].append(time.perf_counter() - t0)
            if key != "jax":
                out[key] = np.array(out[key][:, :, :: n // 100])  # keep memory low
    t_ours, t_ours2, t_jax = (statistics.median(wall[k]) for k in contenders)
    Y, Y2, Yj = out["kernel1"], out["kernel2"], out["jax"]
    Yj = np.transpose(np.asarray(Yj)[:, :, :: n // 100], (1, 0, 2))  # ny x B x N/100
    peak = np.max(np.abs(Y), axis=(1, 2), keepdims=True)
    err = float(np.max(np.abs(Yj - Y) / np.where(peak > 0, peak, 1)))
    periods = args.n * n
    same = np.array_equal(Y, Y2)
    row(
        "jax",
        f"skyhook, sine, {args.n} plants: batched kernel, 1 thread",
        f"{t_ours:.3f} s",
        f"{t_ours / periods * 1e9:.0f} ns/period; JAX time / this: {t_jax / t_ours:.2f}",
    )
    row(
        "jax",
        f"skyhook, sine, {args.n} plants: batched kernel, 2 threads",
        f"{t_ours2:.3f} s",
        f"{t_ours2 / periods * 1e9:.0f} ns/period; JAX time / this: {t_jax / t_ours2:.2f}; "
        + ("= 1 thread" if same else "DIFFERS"),
    )
    row(
        "jax",
        f"skyhook, sine, {args.n} plants: JAX jit(vmap(scan))",
        f"{t_jax:.3f} s",
        f"{t_jax / periods * 1e9:.0f} ns/period; max diff {err:.1e} of peak; "
        f"JAX compile {compile_s:.1f} s",
    )


def section_mc_jax(args) -> None:
    """``study montecarlo --n N --controllers skyhook --scenarios sine`` (a fresh process,
    default workers: the evaluation phase of its manifest) against the JAX rollout alone of
    the same loop, road and number of plants, interleaved."""
    try:
        import jax
    except ImportError:
        row("mc_jax", "skipped", "-", 'JAX not installed: pip install -e ".[bench]"')
        return
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    loop = make_loop("skyhook", get_params("paper"))
    W = road_inputs(sine_road())
    P = _scattered(args.n)
    g = loop.controller.gain_vector()
    x0 = loop.initial_state(0.0)
    f = jax_step(loop.step)

    def one(p):
        def body(x, w):
            return f(x, w, p, jnp.asarray(g))

        return jax.lax.scan(body, jnp.asarray(x0), jnp.asarray(W.T))[1].T

    batched = jax.jit(jax.vmap(one))
    batched(jnp.asarray(P)).block_until_ready()  # compile
    evals, walls, jaxs = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.mc_repeats):
            extra = ["--controllers", "skyhook", "--scenarios", "sine"]
            wall, man = run_montecarlo(args.n, Path(tmp) / f"mc{r}", extra)
            evals.append(man["timings_s"]["evaluation"])
            walls.append(wall)
            t0 = time.perf_counter()
            batched(jnp.asarray(P)).block_until_ready()
            jaxs.append(time.perf_counter() - t0)
    ev_s, jax_s = statistics.median(evals), statistics.median(jaxs)
    row(
        "mc_jax",
        f"study montecarlo --n {args.n} --controllers skyhook --scenarios sine: evaluation",
        f"{ev_s:.2f} s",
        f"wall {statistics.median(walls):.1f} s; rollouts, metrics, stability, chunk files; "
        f"median of {args.mc_repeats}",
    )
    row(
        "mc_jax",
        f"JAX jit(vmap(scan)) rollout alone, skyhook, sine, {args.n} plants",
        f"{jax_s:.2f} s",
        f"evaluation / JAX rollout: {ev_s / jax_s:.2f} (target <= 1), run right after each",
    )


SECTIONS = {
    "single": section_single,
    "periods": section_periods,
    "montecarlo": section_montecarlo,
    "jax": section_jax,
    "mc_jax": section_mc_jax,
}


def markdown(load: str) -> str:
    lines = [
        "| section | measurement | value | note |",
        "| --- | --- | --- | --- |",
        *(f"| {s} | {i} | {v} | {n} |" for s, i, v, n in ROWS),
        "",
        f"Load during the run: {load}. Generated by `benchmarks/bench_speed.py`.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=500, help="Monte Carlo and JAX samples (500)")
    ap.add_argument("--repeats", type=int, default=5, help="repeats of the fast timings (5)")
    ap.add_argument("--slow-repeats", type=int, default=1, help="repeats of scipy/control (1)")
    ap.add_argument(
        "--mc-repeats", type=int, default=2, help="interleaved Monte Carlo run pairs (2)"
    )
    ap.add_argument("--sections", default=",".join(SECTIONS), help="comma-separated sections")
    ap.add_argument("--markdown", metavar="FILE", help="also write the table as markdown")
    args = ap.parse_args(argv)
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        ap.error(f"--sections: unknown {', '.join(bad)}; allowed: {', '.join(SECTIONS)}")
    if min(args.n, args.repeats, args.slow_repeats, args.mc_repeats) < 1:
        ap.error("--n, --repeats, --slow-repeats and --mc-repeats must be >= 1")
    if not compiler_available():
        print("no C compiler: the JIT paths are the CasADi virtual machine", file=sys.stderr)
    load0 = os.getloadavg()
    print(f"load average at start {load0[0]:.2f} on {os.cpu_count()} cores")
    for s in sections:
        SECTIONS[s](args)
    load1 = os.getloadavg()
    load = (
        f"1-min load average {load0[0]:.2f} at start, {load1[0]:.2f} at end, {os.cpu_count()} cores"
    )
    print(load)
    if args.markdown:
        path = Path(args.markdown)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(markdown(load))
        os.replace(tmp, path)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
