"""Fixed-step rollout of a closed loop over a road: the same Function for every caller.

:func:`rollout_function` repeats the closed-loop step N times with ``mapaccum``:

    rollout(x0, W, p, g) -> (X, Y)

``W`` is 3 x N (road at t_k, road at t_k+1, reference at t_k), ``X`` holds the states
x_1..x_N and ``Y`` the outputs at t_0..t_{N-1}. ``p`` and ``g`` are single columns that are
broadcast over the horizon, or symbols: Ipopt differentiates through this very Function.

JIT: with ``jit=True`` the rollout is compiled with the system C compiler (CasADi's
``shell`` compiler); if no compiler works, the CasADi virtual machine is used instead
(same numbers, slower).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pandas as pd

from suspension_study.models.batched_rollout import KernelError, batched_rollout
from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.parameters import PlantParams
from suspension_study.models.roads import Road
from suspension_study.models.sensors import noise_rows

#: Limits beyond which a run is declared diverged (the model is meaningless there): body and
#: wheel displacement in m, and the load pressure as a multiple of the supply pressure P_s
#: (the alpha-beta-gamma model lets a locked piston build pressure above P_s; a real actuator's
#: relief valves would open first, so the metric ``max_pressure_ratio`` reports how far a run
#: went, and beyond 10*P_s the run is declared diverged).
DIVERGENCE_LIMITS = {"zs": 1.0, "zu": 1.0, "p_L_over_P_s": 10.0}


class SimulationError(RuntimeError):
    """A simulation diverged or could not be run (message says when and where)."""

    def __init__(self, message: str, time: float | None = None, state: dict | None = None):
        super().__init__(message)
        self.time = time
        self.state = state or {}


_CACHE: dict[tuple, ca.Function] = {}


def compiler_available() -> bool:
    """Whether a C compiler for CasADi's JIT is on the PATH."""
    return any(shutil.which(c) for c in ("gcc", "cc", "clang"))


def rollout_function(loop: ClosedLoop, n_steps: int, jit: bool = False) -> ca.Function:
    """The rollout ``(x0, W, p, g) -> (X, Y)`` over ``n_steps`` control periods (cached).

    Parameters
    ----------
    loop : ClosedLoop
    n_steps : int
        Number of control periods N.
    jit : bool
        Compile with the system C compiler (falls back to the virtual machine).

    Raises
    ------
    SensorError
        A sensor delay of at least ``n_steps`` periods (the controller would never see
        that signal).
    """
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps: must be an integer >= 1, got {n_steps!r}")
    loop.sensors.check_run(int(n_steps), loop.sample_time)
    key = (loop, int(n_steps), bool(jit and compiler_available()))  # loops hash by identity
    if key in _CACHE:
        return _CACHE[key]
    roll = loop.step.mapaccum("rollout", int(n_steps))
    if key[2]:
        try:
            x0 = ca.MX.sym("x0", loop.nx)
            w = ca.MX.sym("W", loop.nw, int(n_steps))
            p = ca.MX.sym("p", loop.step.size1_in(2))
            g = ca.MX.sym("g", loop.step.size1_in(3))
            xs, ys = roll(x0, w, p, g)
            # CasADi writes the generated source into the working directory: build there in
            # the temporary directory instead, so no jit_tmp*.c is left in the user's folder
            with contextlib.chdir(tempfile.gettempdir()):
                roll = _jit_function(x0, w, p, g, xs, ys)
        except RuntimeError:
            roll = loop.step.mapaccum("rollout", int(n_steps))
    _CACHE[key] = roll
    return roll


def jit_options(opt_level: str = "-O2", name: str | None = None) -> dict:
    """CasADi options to JIT-compile a Function with the system C compiler (quietly, in the
    temporary directory)."""
    opts = {
        "jit": True,
        "compiler": "shell",
        "jit_temp_suffix": True,
        "jit_options": {
            "flags": [opt_level, "-w"],
            "directory": tempfile.gettempdir() + os.sep,
            "verbose": False,
        },
    }
    if name:
        opts["jit_name"] = name
    return opts


def _jit_function(x0, w, p, g, xs, ys) -> ca.Function:
    return ca.Function(
        "rollout_jit",
        [x0, w, p, g],
        [xs, ys],
        ["x0", "W", "p", "g"],
        ["X", "Y"],
        jit_options("-O2", "suspension_rollout"),
    )


_BUFFERS = threading.local()


def _buffer(fn: ca.Function):
    """A reusable evaluation buffer of ``fn`` (creating one costs milliseconds), per thread."""
    cache = getattr(_BUFFERS, "cache", None)
    if cache is None:
        cache = _BUFFERS.cache = {}
    hit = cache.get(id(fn))
    if hit is None or hit[0] is not fn:
        if len(cache) > 64:
            cache.clear()
        hit = cache[id(fn)] = (fn, *fn.buffer())
    return hit[1], hit[2]


def call_numpy(
    fn: ca.Function, args: Sequence[np.ndarray], out: Sequence[np.ndarray | None] = ()
) -> list[np.ndarray]:
    """Evaluate a dense Function on numpy arrays, straight into numpy outputs.

    Uses CasADi's ``Function.buffer()`` interface: each argument is passed as the
    column-major data of its matrix (a vector given for a matrix input is repeated over its
    columns) and every output is written into a numpy array, so no ``DM`` is built
    (``DM.full()`` of a 23 x 5000 output alone costs more than the rollout).

    Parameters
    ----------
    fn : casadi.Function
    args : sequence of numpy.ndarray
        Matrices (or vectors) of the input shapes of ``fn``.
    out : sequence of numpy.ndarray or None, optional
        Where to write output ``i``: a C-contiguous ``(cols, rows)`` float array (the
        transpose of the output), or None to allocate one.

    Returns
    -------
    list of numpy.ndarray
        The outputs, shapes ``fn.size_out(i)`` (transposed views of column-major data).

    Raises
    ------
    ValueError
        An argument of the wrong size.
    RuntimeError
        The evaluation failed.
    """
    buf, trigger = _buffer(fn)
    keep = []
    for i, a in enumerate(args):
        a = np.asarray(a, dtype=float)
        rows, cols = fn.size1_in(i), fn.size2_in(i)
        if a.ndim < 2 and a.size == rows and cols > 1:  # one column for all, as CasADi does
            a = np.broadcast_to(a.reshape(rows, 1), (rows, cols))
        data = np.ascontiguousarray(a.T if a.ndim == 2 else a.ravel())
        if data.size != fn.nnz_in(i):
            raise ValueError(
                f"{fn.name()}: argument {i} has {data.size} values, expected {fn.nnz_in(i)}"
            )
        keep.append(data)
        buf.set_arg(i, memoryview(data))
    outs = []
    for i in range(fn.n_out()):
        rows, cols = fn.size_out(i)
        res = out[i] if i < len(out) else None
        if res is None:
            res = np.empty((cols, rows))
        elif res.shape != (cols, rows) or not res.flags.c_contiguous or res.dtype != float:
            raise ValueError(f"{fn.name()}: out[{i}] must be a C-contiguous {cols} x {rows} array")
        buf.set_res(i, memoryview(res))
        outs.append(res)
    trigger()
    if buf.ret() != 0:
        raise RuntimeError(f"{fn.name()}: evaluation failed (return code {buf.ret()})")
    return [r.T for r in outs]


def road_inputs(road: Road, ref: np.ndarray | float = 0.0) -> np.ndarray:
    """The 3 x N input matrix ``W`` of a rollout from a road and a reference signal.

    Parameters
    ----------
    road : Road
        N+1 road samples.
    ref : float or array of N+1
        Reference at the sample instants (m for body displacement, N for force tracking).
    """
    zr = np.asarray(road.z_r, dtype=float)
    ref_arr = np.broadcast_to(np.asarray(ref, dtype=float), zr.shape)
    return np.vstack([zr[:-1], zr[1:], ref_arr[:-1]])


def loop_inputs(
    loop: ClosedLoop, road: Road, ref: np.ndarray | float = 0.0, noise_seed: int = 0
) -> np.ndarray:
    """The ``loop.nw x N`` input matrix of ``loop``.

    :func:`road_inputs`, then (with a measurement model) the unit sensor noise of
    :func:`models.sensors.noise_rows` from ``noise_seed`` (the same for every controller:
    paired runs).
    """
    w = road_inputs(road, ref)
    if loop.nw == w.shape[0]:
        return w
    return np.vstack([w, noise_rows(w.shape[1], noise_seed)])


@dataclass(frozen=True)
class SimResult:
    """A finished simulation.

    Attributes
    ----------
    controller, params_name : str
    t : numpy.ndarray
        Sample instants, s (N,).
    outputs : numpy.ndarray
        ny x N signals named ``output_names`` (SI units, see ``OUTPUT_UNITS``).
    states : numpy.ndarray
        nx x (N+1) closed-loop states x_0..x_N (scaled plant states, controller states).
    """

    controller: str
    params_name: str
    t: np.ndarray
    outputs: np.ndarray
    output_names: tuple[str, ...]
    states: np.ndarray
    state_names: tuple[str, ...]
    gains: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.outputs[self.output_names.index(name)]

    def to_pandas(self, include_states: bool = False) -> pd.DataFrame:
        """One row per sample: ``t`` and every output (and optionally every state)."""
        data = {"t": self.t}
        for i, n in enumerate(self.output_names):
            data[n] = self.outputs[i]
        if include_states:
            for i, n in enumerate(self.state_names):
                data[f"state.{n}"] = self.states[i, :-1]
        return pd.DataFrame(data)


def find_divergence(
    outputs: np.ndarray, output_names: tuple[str, ...], p_s: float
) -> tuple[int, str] | None:
    """First sample that is non-finite or beyond :data:`DIVERGENCE_LIMITS`, and why.

    Parameters
    ----------
    outputs : ny x N array named ``output_names``.
    p_s : float
        Supply pressure, Pa.
    """
    checks = [(~np.all(np.isfinite(outputs), axis=0), "a signal became non-finite")]
    for name in ("zs", "zu"):
        lim = DIVERGENCE_LIMITS[name]
        checks.append((np.abs(outputs[output_names.index(name)]) > lim, f"|{name}| > {lim} m"))
    ratio = DIVERGENCE_LIMITS["p_L_over_P_s"]
    p_l = np.abs(outputs[output_names.index("p_L")])
    checks.append((p_l > ratio * p_s, f"|p_L| > {ratio:g}*P_s (hydraulic lock)"))
    first = None
    for mask, why in checks:
        idx = np.flatnonzero(mask)
        if idx.size and (first is None or idx[0] < first[0]):
            first = (int(idx[0]), why)
    return first


def _rollout_one(loop, n, jit, x0, w, p, g) -> tuple[np.ndarray, np.ndarray]:
    """States x_0..x_N (nx x N+1) and outputs (ny x N) of one run.

    With ``jit`` the structure-of-arrays kernel of :mod:`models.batched_rollout` at one lane
    (gcc -O3 -march=native, cached on disk across processes; measured 1.7x faster than
    CasADi's -O2 JIT, see benchmarks/bench_speed.py), else (or where it cannot be built)
    the CasADi rollout.
    """
    if jit and compiler_available():
        try:
            kernel = batched_rollout(loop.step, n, lanes=1)
        except KernelError:
            kernel = None
        if kernel is not None:
            ys, xs = kernel(x0, w, p[None, :], g, states=True)
            states = np.empty((x0.size, n + 1))
            states[:, 0] = x0
            states[:, 1:] = xs[:, 0, :]
            return states, ys[:, 0, :]
    roll = rollout_function(loop, n, jit)
    # the states x_0..x_N as (N+1) x nx rows: the rollout writes x_1..x_N in place
    states_t = np.empty((n + 1, x0.size))
    states_t[0] = x0
    _, ys = call_numpy(roll, [x0, w, p, g], out=[states_t[1:], None])
    return states_t.T, ys  # views (Fortran order)


def simulate(
    loop: ClosedLoop,
    road: Road,
    params: PlantParams,
    gains: dict[str, float] | None = None,
    ref: np.ndarray | float = 0.0,
    jit: bool = False,
    x0: np.ndarray | None = None,
    noise_seed: int = 0,
) -> SimResult:
    """Simulate ``loop`` on ``road`` with plant ``params`` and controller ``gains``.

    ``noise_seed`` seeds the sensor noise of a loop with a measurement model
    (:func:`loop_inputs`).

    With ``jit`` the run is compiled C (the one-lane kernel of
    :mod:`models.batched_rollout`, or CasADi's JIT rollout where that cannot be built);
    without, CasADi's virtual machine. Both evaluate the same step Function: the numbers
    agree to about 1e-12 of each signal's peak (tests/test_speed_paths.py).

    Raises
    ------
    SimulationError
        If the run diverges (message gives the time and the state there) or the sub-step is
        too long for the plant's fastest mode.
    """
    dt = loop.sample_time
    if abs(road.dt - dt) > 1e-12 * max(dt, 1.0):
        raise ValueError(f"dt: road sampled at {road.dt} s but the controller runs at {dt} s")
    amp = loop.rk4_amplification(params, gains)
    if amp > 1.0 + 1e-9:
        raise SimulationError(
            f"substeps: RK4 sub-step {dt / loop.n_sub:.3g} s is unstable for this plant "
            f"(|R(h*lambda)| = {amp:.3f} > 1); use more sub-steps"
        )
    g = loop.gain_vector(gains)
    w = loop_inputs(loop, road, ref, noise_seed)
    n = w.shape[1]
    x0 = loop.initial_state(float(road.z_r[0])) if x0 is None else np.asarray(x0, float)
    states, ys = _rollout_one(loop, n, jit, x0, w, params.to_vector(), g)
    t = road.t[:-1]
    names = loop.output_names
    found = find_divergence(ys, names, params.P_s)
    if found is not None:
        k, why = found
        state = {n_: float(ys[names.index(n_), k]) for n_ in ("zs", "zu", "zs_dot", "zu_dot")}
        state["p_L"] = float(ys[names.index("p_L"), k])
        raise SimulationError(
            f"simulation diverged at t = {t[k]:.4f} s, {why} (state: "
            + ", ".join(f"{a}={b:.4g}" for a, b in state.items())
            + ")",
            time=float(t[k]),
            state=state,
        )
    return SimResult(
        controller=loop.controller.name,
        params_name=params.name,
        t=t,
        outputs=ys,
        output_names=names,
        states=states,
        state_names=loop.state_names,
        gains=dict(zip(loop.gain_names, map(float, g), strict=True)),
    )
