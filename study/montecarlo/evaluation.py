"""Evaluation of Monte Carlo chunks: worker payloads, batched rollouts, metrics, stability."""

from __future__ import annotations

import contextlib
import math
import os
import signal
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import pandas as pd

from suspension_study.models import metrics as model_metrics
from suspension_study.models.batched_rollout import (
    DEFAULT_LANES,
    BatchedRollout,
    KernelError,
    batched_rollout,
)
from suspension_study.models.catalog import make_loop
from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.controllers import ControllerError
from suspension_study.models.linearize import stability_summary
from suspension_study.models.linearize.batch import stability_summaries
from suspension_study.models.parameters import PARAM_NAMES
from suspension_study.models.roads import ROADS, RoadError, make_road, road_kind
from suspension_study.models.sensors import noise_rows
from suspension_study.models.simulator import (
    call_numpy,
    find_divergence,
    road_inputs,
    rollout_function,
)
from suspension_study.study.errors import UserError
from suspension_study.study.montecarlo.sampling import (
    SampleSet,
)
from suspension_study.study.montecarlo.spec import (
    METRIC_NAMES,
    STABILITY_COLUMNS,
    MonteCarloSpec,
    _jsonable,
)
from suspension_study.study.scenarios import SCENARIOS


@dataclass(frozen=True, eq=False)
class ControllerJob:
    """What a worker needs to run one controller: compiled Functions and arrays only.

    Attributes
    ----------
    name : str
    rollout : casadi.Function or None
        ``(x0, W, p, g) -> Y``, the outputs of :func:`models.simulator.rollout_function`;
        ``None`` when the batched kernel does the work: the CasADi rollout (virtual machine)
        then only isolates a failing sample and is built on first use, in the worker
        (:func:`casadi_rollout`).
    output_names : tuple of str
    x0 : numpy.ndarray
        Initial closed-loop state (at rest over z_r = 0).
    g : numpy.ndarray
        Gain vector.
    loop : ClosedLoop
        The compiled closed loop (CasADi Functions), for the linearised stability.
    batched : BatchedRollout or None
        The same rollout vectorised across samples in C
        (:mod:`models.batched_rollout`), used when JIT is on and a compiler works.
    """

    name: str
    rollout: ca.Function | None
    output_names: tuple[str, ...]
    x0: np.ndarray
    g: np.ndarray
    loop: ClosedLoop
    batched: BatchedRollout | None = None


@dataclass(frozen=True, eq=False)
class ScenarioJob:
    """A scenario in a worker: shared road inputs ``W`` (3 x N), or per-sample roads.

    ``speed`` is the vehicle speed in m/s (NaN for roads without one).
    """

    name: str
    road: str
    settings: dict[str, Any]
    W: np.ndarray | None
    speed: float = math.nan


@dataclass(frozen=True, eq=False)
class WorkerPayload:
    """Everything a worker needs, sent once per worker (picklable)."""

    key: str
    controllers: tuple[ControllerJob, ...]
    scenarios: tuple[ScenarioJob, ...]
    dt: float
    duration: float
    n_steps: int
    noise: np.ndarray | None = None  # sensor noise rows (one realisation for every sample)
    rattle_space: float = math.nan  # m, the nominal plant's (metric rattle_space_use)


@dataclass(frozen=True, eq=False)
class ChunkTask:
    """One chunk: samples ``start..stop-1`` with their plant vectors and road settings."""

    index: int
    start: int
    stop: int
    P: np.ndarray
    road_class: tuple[str, ...] | None = None
    road_speed: np.ndarray | None = None
    S: np.ndarray | None = None  # sensor parameters per sample (scattered), B x n_sensor

    @property
    def size(self) -> int:
        """Number of samples in the chunk."""
        return self.stop - self.start


_LIN_MISSING: dict[str, Any] = {
    "lin_stable": None,
    "lin_max_abs_pole": math.nan,
    "lin_gain_margin_db": math.nan,
    "lin_phase_margin_deg": math.nan,
    "lin_status": "unknown",
}


def _without_bias(loop: ClosedLoop, g: np.ndarray) -> np.ndarray:
    """Gain vector(s) with the sensor biases set to 0 (they move the operating point only)."""
    g = np.array(g, dtype=float)
    names = loop.gain_names
    g[..., [i for i, n in enumerate(names) if n.startswith("sensor.") and n.endswith(".bias")]] = 0
    return g


def _lin_row(stable: bool | None, rho: float | None, gm: float | None, pm: float | None):
    return {
        "lin_stable": None if stable is None else bool(stable),
        "lin_max_abs_pole": math.nan if rho is None else float(rho),
        "lin_gain_margin_db": math.nan if gm is None else float(gm),
        "lin_phase_margin_deg": math.nan if pm is None else float(pm),
        "lin_status": "ok" if stable is not None else "unknown",
    }


def linearised_stability(loop: ClosedLoop, p: np.ndarray, g: np.ndarray) -> dict[str, Any]:
    """Linearised-loop stability and margins of ``loop`` on plant ``p`` with gains ``g``.

    Adapter around ``models.linearize.stability_summary(loop, p, g)``: when it raises,
    every value is missing and ``lin_status`` is ``failed``. Sensor biases are set to 0 (they
    move the operating point, not the linear laws; docs/MODEL.md sec. 9).

    Returns
    -------
    dict
        ``lin_stable`` (bool or None), ``lin_max_abs_pole`` (largest pole modulus of the
        discrete loop, 1), ``lin_gain_margin_db`` (dB), ``lin_phase_margin_deg`` (deg),
        ``lin_status`` (``ok``, ``unknown``, ``failed``).
    """
    try:
        res = stability_summary(loop, np.asarray(p, dtype=float), _without_bias(loop, g))
        return _lin_row(
            res.get("stable"),
            res.get("max_abs_pole"),
            res.get("gain_margin_db"),
            res.get("phase_margin_deg"),
        )
    except Exception:  # recorded per sample, must not stop the run
        return {**_LIN_MISSING, "lin_status": "failed"}


def linearised_stability_batch(
    loop: ClosedLoop, P: np.ndarray, g: np.ndarray, G: np.ndarray | None = None
) -> list[dict[str, Any]]:
    """:func:`linearised_stability` of every row of ``P`` (``B x 12``) in one batched call.

    ``models.linearize.batch.stability_summaries`` (the same numbers, vectorised over the
    samples; disk margins are not reported, so not computed); ``G`` (``B x ng``) gives
    per-sample gains, else ``g`` is shared. When the batched call raises (a sample with
    non-finite Jacobians, for example) every sample is done one at a time, so a failure
    stays with its sample.
    """
    P = np.asarray(P, dtype=float)
    gains = _without_bias(loop, g if G is None else G)
    try:
        res = stability_summaries(loop, P, gains, disk=False)
        return [
            _lin_row(
                bool(res.stable[i]),
                res.max_abs_pole[i],
                _finite(res.gain_margin_db[i]),
                _finite(res.phase_margin_deg[i]),
            )
            for i in range(P.shape[0])
        ]
    except Exception:  # isolate the failing sample(s)
        return [
            linearised_stability(loop, P[i], g if G is None else G[i]) for i in range(P.shape[0])
        ]


def _finite(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def batch_metrics(
    Y: np.ndarray,
    output_names: Sequence[str],
    dt: float,
    P: np.ndarray,
    speed: float | np.ndarray = math.nan,
    rattle_space: float = math.nan,
) -> dict[str, np.ndarray]:
    """Every metric of ``study simulate`` for a batch of runs.

    :func:`models.metrics.ride_metrics_batch`, :func:`models.metrics.actuator_metrics` and
    :func:`models.metrics.hydraulic_power_metrics` (the definitions ``study simulate`` uses)
    along the time axis of all rows; ``speed`` (m/s, per sample or one) gives the energy
    per km.

    Parameters
    ----------
    Y : numpy.ndarray
        ``ny x B x N`` outputs named ``output_names`` (SI units) at t_0..t_{N-1}.
    output_names : sequence of str
    dt : float
        Sample spacing, s.
    P : numpy.ndarray
        ``B x 12`` plant parameter vectors.
    speed : float or numpy.ndarray
        Vehicle speed, m/s (energy per km).
    rattle_space : float
        Suspension working space, m (``rattle_space_use``).

    Returns
    -------
    dict of str to numpy.ndarray
        :data:`METRIC_NAMES` -> ``(B,)`` values in the units of :data:`UNITS`.
    """
    idx = {n: i for i, n in enumerate(output_names)}

    def sig(name: str) -> np.ndarray:
        return Y[idx[name]]

    def par(name: str) -> np.ndarray:
        return P[:, PARAM_NAMES.index(name)]

    with np.errstate(all="ignore"):
        ride = model_metrics.ride_metrics_batch(
            sig("zs"),
            sig("zu"),
            sig("zr"),
            sig("zs_ddot"),
            sig("force"),
            dt,
            par("m_s"),
            par("m_u"),
            par("k_t"),
            sig("dyn_tyre_load") if "dyn_tyre_load" in idx else None,
            rattle_space,
        )
        act = model_metrics.actuator_metrics(sig("i_v"), sig("p_L"), par("P_s"))
        power = model_metrics.hydraulic_power_metrics(sig("q_valve"), par("P_s"), speed)
        mech = model_metrics.mechanical_power_metrics(sig("force"), sig("zs_dot") - sig("zu_dot"))
        return {**ride, **act, **power, **mech}


_MAPPED: dict[tuple[str, str, int, bool, bool], ca.Function] = {}
_ROLLOUTS: dict[tuple[str, str], ca.Function] = {}


def casadi_rollout(payload: WorkerPayload, job: ControllerJob) -> ca.Function:
    """``job.rollout``, or the CasADi rollout (virtual machine) built now (cached per worker)."""
    if job.rollout is not None:
        return job.rollout
    key = (payload.key, job.name)
    if key not in _ROLLOUTS:
        if len(_ROLLOUTS) > 16:
            _ROLLOUTS.clear()
        roll = rollout_function(job.loop, payload.n_steps, False)
        _ROLLOUTS[key] = _outputs_only(roll, job.loop, payload.n_steps)
    return _ROLLOUTS[key]


def _mapped(
    payload: WorkerPayload, job: ControllerJob, batch: int, w_mapped: bool, g_mapped: bool = False
) -> ca.Function:
    """:func:`casadi_rollout` mapped over ``batch`` parameter columns (cached per worker).

    ``x0`` (and ``g`` unless ``g_mapped``, ``W`` unless ``w_mapped``) are not mapped: one
    column for all.
    """
    key = (payload.key, job.name, batch, w_mapped, g_mapped)
    if key not in _MAPPED:
        if len(_MAPPED) > 64:
            _MAPPED.clear()
        shared = [0] + ([] if w_mapped else [1]) + ([] if g_mapped else [3])
        roll = casadi_rollout(payload, job)
        _MAPPED[key] = roll.map(f"{roll.name()}_map", "serial", batch, shared, [])
    return _MAPPED[key]


def call_buffered(fn: ca.Function, args: Sequence[np.ndarray]) -> np.ndarray:
    """The first output of ``fn`` on numpy arrays (:func:`models.simulator.call_numpy`).

    Parameters
    ----------
    fn : casadi.Function
    args : sequence of numpy.ndarray
        Matrices (or vectors) of the input shapes of ``fn``.

    Returns
    -------
    numpy.ndarray
        The output, shape ``fn.size_out(0)``.
    """
    return call_numpy(fn, args)[0]


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _scenario_inputs(
    payload: WorkerPayload, scen: ScenarioJob, task: ChunkTask
) -> tuple[np.ndarray, list[str | None]]:
    """Road inputs (shared 3 x N, or 3 x (N*B) with one road per sample) and per-sample
    errors (a road that cannot be built gets zeros and its message)."""
    errors: list[str | None] = [None] * task.size
    if scen.W is not None:
        return scen.W, errors
    blocks = []
    n = payload.n_steps
    for i in range(task.size):
        settings = dict(scen.settings)
        if task.road_class is not None:
            settings["road_class"] = task.road_class[i]
        if task.road_speed is not None:
            settings["speed"] = float(task.road_speed[i])
        try:
            road = make_road(scen.road, payload.duration, payload.dt, **settings)
            blocks.append(road_inputs(road))
        except Exception as exc:
            errors[i] = f"road: {_one_line(exc)}"
            blocks.append(np.zeros((3, n)))
    return np.hstack(blocks), errors


def sample_gains(job: ControllerJob, S: np.ndarray | None, B: int) -> np.ndarray | None:
    """``B x ng`` gain vectors with the sampled sensor parameters, or ``None`` (shared g)."""
    n_s = len(job.loop.sensors.param_names)
    if S is None or n_s == 0:
        return None
    G = np.tile(job.g, (B, 1))
    G[:, len(job.g) - n_s :] = S
    return G


def _simulate_batch(
    payload: WorkerPayload,
    job: ControllerJob,
    W: np.ndarray,
    P: np.ndarray,
    G: np.ndarray | None = None,
) -> tuple[np.ndarray, list[str | None]]:
    """Outputs ``ny x B x N`` of a batch; samples whose evaluation raised are NaN.

    ``G``: ``B x ng`` gain vectors (sampled sensor parameters), else ``job.g`` for all.
    """
    B, N = P.shape[0], payload.n_steps
    ny = len(job.output_names)
    w_mapped = W.shape[1] != N
    if job.loop.nw > W.shape[0]:  # measurement model: the same noise for every sample
        W = np.vstack([W, np.tile(payload.noise, (1, W.shape[1] // N))])
    errors: list[str | None] = [None] * B
    if job.batched is not None:
        try:
            return job.batched(job.x0, W, P, job.g), errors
        except Exception:  # the CasADi path below says which sample fails, and why
            pass
    try:
        fn = _mapped(payload, job, B, w_mapped, G is not None)
        g_arg = job.g if G is None else G.T
        Y = call_buffered(fn, [job.x0, W, P.T, g_arg])  # ny x (B*N), sample-major columns
        return Y.reshape(ny, B, N), errors
    except Exception:  # isolate the failing sample(s)
        pass
    Y = np.full((ny, B, N), np.nan)
    for i in range(B):
        Wi = W[:, i * N : (i + 1) * N] if w_mapped else W
        try:
            gi = job.g if G is None else G[i]
            Y[:, i, :] = call_buffered(casadi_rollout(payload, job), [job.x0, Wi, P[i], gi])
        except Exception as exc:
            errors[i] = _one_line(exc)
    return Y, errors


def evaluate_chunk(payload: WorkerPayload, task: ChunkTask) -> pd.DataFrame:
    """Run every controller on every scenario for the samples of one chunk.

    Parameters
    ----------
    payload : WorkerPayload
    task : ChunkTask

    Returns
    -------
    pandas.DataFrame
        One row per (sample, controller, scenario), sample-major, with ``sample``,
        ``controller``, ``scenario``, :data:`METRIC_NAMES`, ``status``, ``status_detail``,
        ``t_diverged`` (s) and :data:`STABILITY_COLUMNS` (the sampled values are added by
        the parent).
    """
    B = task.size
    samples = np.arange(task.start, task.stop, dtype=np.int64)
    p_s = task.P[:, PARAM_NAMES.index("P_s")]
    frames = []
    inputs = {}
    for scen in payload.scenarios:
        try:
            inputs[scen.name] = _scenario_inputs(payload, scen, task)
        except Exception as exc:
            inputs[scen.name] = (None, [f"road: {_one_line(exc)}"] * B)
    for job in payload.controllers:
        G = sample_gains(job, task.S, B)
        stab = linearised_stability_batch(job.loop, task.P, job.g, G)
        for scen in payload.scenarios:
            status = ["ok"] * B
            detail = [""] * B
            t_div = np.full(B, np.nan)
            W, road_errors = inputs[scen.name]
            try:
                if W is None:
                    raise RuntimeError("no road inputs")
                Y, errors = _simulate_batch(payload, job, W, task.P, G)
            except Exception as exc:
                Y = np.full((len(job.output_names), B, payload.n_steps), np.nan)
                errors = [_one_line(exc)] * B
            errors = [r if r is not None else e for r, e in zip(road_errors, errors, strict=True)]
            speed = scen.speed
            if task.road_speed is not None and scen.W is None:
                speed = np.asarray(task.road_speed, dtype=float)
            values = batch_metrics(
                Y, job.output_names, payload.dt, task.P, speed, payload.rattle_space
            )
            bad = np.zeros(B, dtype=bool)
            for i in range(B):
                if errors[i] is not None:
                    status[i], detail[i], bad[i] = "failed", errors[i], True
                    continue
                try:
                    found = find_divergence(Y[:, i, :], job.output_names, float(p_s[i]))
                except Exception as exc:
                    status[i], detail[i], bad[i] = "failed", _one_line(exc), True
                    continue
                if found is not None:
                    k, why = found
                    t_div[i] = k * payload.dt
                    status[i], bad[i] = "diverged", True
                    detail[i] = f"diverged at t = {k * payload.dt:.4f} s: {why}"
                elif stab[i]["lin_stable"] is False:
                    status[i] = "unstable"
                    detail[i] = "linearised loop unstable"
            data: dict[str, Any] = {
                "sample": samples,
                "controller": [job.name] * B,
                "scenario": [scen.name] * B,
            }
            for m in METRIC_NAMES:
                v = np.array(values[m], dtype=float)
                v[bad | ~np.isfinite(v)] = np.nan
                data[m] = v
            data["status"] = status
            data["status_detail"] = detail
            data["t_diverged"] = t_div
            data["lin_stable"] = pd.array([s["lin_stable"] for s in stab], dtype="boolean")
            for col in STABILITY_COLUMNS[1:4]:
                data[col] = np.array([s[col] for s in stab], dtype=float)
            data["lin_status"] = [s["lin_status"] for s in stab]
            frames.append(pd.DataFrame(data))
    df = pd.concat(frames, ignore_index=True)
    order = np.argsort(df["sample"].to_numpy(), kind="stable")
    return df.iloc[order].reset_index(drop=True)


# worker-process state (local process pool)
_WORKER_PAYLOAD: WorkerPayload | None = None


def _exit_with_parent(parent: int, period: float = 1.0) -> None:
    """Exit this worker once its parent process is gone (a killed run leaves no workers)."""
    while True:
        time.sleep(period)
        if os.getppid() != parent:
            os._exit(1)


def _init_worker(payload: WorkerPayload) -> None:
    global _WORKER_PAYLOAD
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler (forked)
    signal.set_wakeup_fd(-1)  # the parent's watchdog socket is the parent's
    _WORKER_PAYLOAD = payload
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()


def _worker_evaluate(task: ChunkTask) -> pd.DataFrame:
    if _WORKER_PAYLOAD is None:
        raise RuntimeError("worker payload not initialised")
    return evaluate_chunk(_WORKER_PAYLOAD, task)


def _dask_evaluate(payload: WorkerPayload, task: ChunkTask) -> pd.DataFrame:
    """Dask task: the scattered payload and one chunk."""
    return evaluate_chunk(payload, task)


def build_jobs(spec: MonteCarloSpec) -> dict[str, tuple[ClosedLoop, np.ndarray]]:
    """Closed loops (LQR designed on the nominal plant) and gain vectors per controller.

    Raises
    ------
    UserError
        Bad gains in the gains file.
    """
    s = spec.settings
    out = {}
    for name in spec.controllers:
        try:
            loop = make_loop(name, s.params, s.dt, s.n_sub, s.smooth, sensors=s.sensors)
        except (ControllerError, ValueError) as exc:
            raise UserError(str(exc)) from None
        try:
            g = loop.gain_vector(s.gains.get(name))
        except ControllerError as exc:
            raise UserError(f"gains.{name}.{exc}") from None
        out[name] = (loop, g)
    return out


def _outputs_only(roll: ca.Function, loop: ClosedLoop, n_steps: int) -> ca.Function:
    """``(x0, W, p, g) -> Y`` around a rollout (a mapped call then allocates no states)."""
    x0 = ca.MX.sym("x0", loop.nx)
    w = ca.MX.sym("W", loop.nw, n_steps)
    p = ca.MX.sym("p", roll.size1_in(2))
    g = ca.MX.sym("g", roll.size1_in(3))
    _, ys = roll(x0, w, p, g)
    return ca.Function("rollout_outputs", [x0, w, p, g], [ys], ["x0", "W", "p", "g"], ["Y"])


#: SIMD lanes of the batched kernel for chunks of at least 8 samples: 8 doubles (one AVX-512
#: register, two AVX2 ones) measured 10-20 % faster per period than 4 on every controller
#: (benchmarks/bench_speed.py, ``periods``); smaller chunks would leave lanes empty.
WIDE_LANES = 8


def kernel_lanes(chunk_size: int | None) -> int:
    """Lanes of the batched kernel for chunks of ``chunk_size`` samples (default 4)."""
    if chunk_size is not None and chunk_size >= WIDE_LANES:
        return WIDE_LANES
    return DEFAULT_LANES


def build_payload(
    spec: MonteCarloSpec,
    jobs: dict[str, tuple[ClosedLoop, np.ndarray]],
    key: str,
    chunk_size: int | None = None,
) -> WorkerPayload:
    """Compile the rollouts (JIT if enabled) and the shared road inputs.

    ``chunk_size`` (samples per chunk) chooses the kernel's SIMD width
    (:func:`kernel_lanes`); the numbers do not depend on it beyond rounding
    (tests/test_speed_paths.py).
    """
    s = spec.settings
    n_steps = spec.n_steps
    scattered = spec.scatter.road.settings
    scenarios = []
    for name in spec.scenarios:
        sc = SCENARIOS[name]
        try:
            road = make_road(sc.road, spec.duration, s.dt, **sc.settings)
        except RoadError as exc:
            raise UserError(f"scenarios.{name}: {exc}") from None
        # a random road with every scattered setting is drawn per sample (ISO 8608 class
        # and speed); any other road is shared by the samples
        per_sample = (
            bool(scattered)
            and road_kind(sc.road) == "random"
            and all(key in ROADS[sc.road].defaults for key in scattered)
        )
        W = None if per_sample else road_inputs(road)
        if W is not None:
            W.setflags(write=False)
        speed = float(road.settings.get("speed", math.nan))
        scenarios.append(ScenarioJob(name, sc.road, dict(sc.settings), W, speed))
    controllers = []
    for name, (loop, g) in jobs.items():
        batched = None
        if s.jit:
            try:
                batched = batched_rollout(loop.step, n_steps, kernel_lanes(chunk_size))
            except KernelError:
                batched = None  # the CasADi rollout (JIT or virtual machine) does the work
        # with the kernel, the CasADi rollout only isolates a failing sample: the virtual
        # machine does, built in the worker that needs it (casadi_rollout)
        rollout = None
        if batched is None:
            rollout = _outputs_only(rollout_function(loop, n_steps, s.jit), loop, n_steps)
        controllers.append(
            ControllerJob(
                name=name,
                rollout=rollout,
                output_names=tuple(loop.output_names),
                x0=loop.initial_state(0.0),
                g=np.asarray(g, dtype=float),
                loop=loop,
                batched=batched,
            )
        )
    noise = None
    if any(job.loop.nw > 3 for job in controllers):
        noise = noise_rows(n_steps, s.noise_seed)
        noise.setflags(write=False)
    payload = WorkerPayload(
        key,
        tuple(controllers),
        tuple(scenarios),
        s.dt,
        spec.duration,
        n_steps,
        noise,
        s.params.rattle_space,
    )
    _warm_up(payload, s.params.to_vector(), chunk_size or 4)
    return payload


def _warm_up(payload: WorkerPayload, p: np.ndarray, chunk_size: int) -> None:
    """Build here, once, what every process builds at its first chunk (forked workers
    inherit it; it used to be most of a second per worker): the ISO 2631 Wk filter
    (``scipy.signal``, whose import alone is most of that) and each controller's mapped
    linearisation Functions at the chunk's size (shared gains)."""
    model_metrics._wk_sos(payload.dt)
    for job in payload.controllers:
        with contextlib.suppress(Exception):  # a failure belongs to the chunks, not here
            linearised_stability_batch(job.loop, np.tile(p, (chunk_size, 1)), job.g)


def run_identity(
    spec: MonteCarloSpec, samples: SampleSet, jobs: dict[str, tuple[ClosedLoop, np.ndarray]]
) -> dict[str, Any]:
    """Everything that changes the numbers of a run (stored in ``run.json``)."""
    s = spec.settings
    gains = {
        name: dict(zip(loop.gain_names, map(float, g), strict=True))
        for name, (loop, g) in jobs.items()
    }
    return _jsonable(
        {
            "n": spec.n,
            "n_points": samples.n_points,
            "sampler": spec.sampler,
            "seed": spec.seed,
            "scatter": spec.scatter.describe(),
            "params": {"name": s.params.name, **s.params.as_dict()},
            "controllers": list(spec.controllers),
            "scenarios": {
                n: {"road": SCENARIOS[n].road, **SCENARIOS[n].settings} for n in spec.scenarios
            },
            "duration": spec.duration,
            "dt": s.dt,
            "substeps": s.n_sub,
            "smooth": s.smooth,
            "jit": s.jit,
            "sensors": s.sensors.describe(),
            "noise_seed": s.noise_seed,
            "gains": gains,
            "chunk_size": spec.resolved_chunk_size(samples.n_points),
        }
    )


def make_tasks(samples: SampleSet, chunk_size: int) -> list[ChunkTask]:
    """Contiguous chunks of the sample index."""
    tasks = []
    for index, start in enumerate(range(0, samples.n_points, chunk_size)):
        stop = min(start + chunk_size, samples.n_points)
        tasks.append(
            ChunkTask(
                index=index,
                start=start,
                stop=stop,
                P=np.array(samples.P[start:stop]),
                road_class=None
                if samples.road_class is None
                else tuple(str(c) for c in samples.road_class[start:stop]),
                road_speed=None
                if samples.road_speed is None
                else np.array(samples.road_speed[start:stop]),
                S=None if samples.S is None else np.array(samples.S[start:stop]),
            )
        )
    return tasks
