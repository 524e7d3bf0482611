"""Discrete state-space outer laws: a designed controller with its own states in the loop.

A law designed numerically (the H-infinity controller of :mod:`models.hinf`) is the discrete
system, from the measured signals to the force command::

    xk_k+1 = Ak xk_k + Bk y_k,      f_cmd,k = Ck xk_k + Dk y_k

``y`` the measured signals (:data:`SIGNALS`, SI units, through the sensor model like every
measurement), ``f_cmd`` in N, sent to the PI force loop of :mod:`models.controllers` as every
outer law does. The run's reference signal (0 on every road) is added to ``f_cmd`` as a force
offset in N: the input-disturbance channel the H-infinity checks inject through. The
entries of Ak, Bk, Ck, Dk are entries of the gain vector ``g`` (derived
gains, :class:`models.controllers.Derivation`): the step stays a Function of a symbolic
``g``, so the same loop is simulated, linearised, mapped over Monte Carlo samples, tuned and
exported to C. The law's states are controller states (``<prefix>_x<i>``) before ``q_pi``;
at rest (y = 0) xk = 0 is the equilibrium.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from suspension_study.models import controllers as c
from suspension_study.models.force_loop import ForceLoopDesign

#: Measured signals an outer law may read, as functions of the named measurements.
SIGNALS: dict[str, Callable] = {
    "susp_defl": lambda y: y["zs"] - y["zu"],
    "body_acc": lambda y: y["zs_ddot"],
}

SIGNAL_UNITS: dict[str, str] = {"susp_defl": "m", "body_acc": "m/s^2"}


def matrix_names(prefix: str, n: int, inputs: tuple[str, ...]) -> tuple[str, ...]:
    """Gain names of the entries of Ak (row-major), Bk, Ck and Dk."""
    ni = len(inputs)
    names = [f"{prefix}.A_{i}_{j}" for i in range(n) for j in range(n)]
    names += [f"{prefix}.B_{i}_{j}" for i in range(n) for j in range(ni)]
    names += [f"{prefix}.C_{j}" for j in range(n)]
    names += [f"{prefix}.D_{j}" for j in range(ni)]
    return tuple(names)


def pack(a: np.ndarray, b: np.ndarray, c_: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Ak, Bk, Ck, Dk as one vector in the order of :func:`matrix_names`."""
    return np.concatenate([np.ravel(a), np.ravel(b), np.ravel(c_), np.ravel(d)])


def unpack(v: np.ndarray, n: int, ni: int) -> tuple[np.ndarray, ...]:
    """Inverse of :func:`pack` (numbers)."""
    v = np.asarray(v, float)
    i = 0
    a = v[i : i + n * n].reshape(n, n)
    i += n * n
    b = v[i : i + n * ni].reshape(n, ni)
    i += n * ni
    c_ = v[i : i + n].reshape(1, n)
    i += n
    d = v[i : i + ni].reshape(1, ni)
    return a, b, c_, d


def matrix_specs(
    prefix: str, values: np.ndarray, n: int, inputs: tuple[str, ...]
) -> list[c.GainSpec]:
    """Derived GainSpecs of the realisation, defaults ``values`` (order :func:`matrix_names`)."""
    specs = []
    for name, v in zip(matrix_names(prefix, n, inputs), values, strict=True):
        kind = name.split(".")[1][0]
        col = int(name.rsplit("_", 1)[1])
        unit = {
            "A": "1",
            "B": f"1/({SIGNAL_UNITS[inputs[col]]})" if kind == "B" else "",
            "C": "N",
            "D": f"N/({SIGNAL_UNITS[inputs[col]]})" if kind == "D" else "",
        }[kind]
        specs.append(
            c.GainSpec(
                name,
                float(v),
                unit,
                f"{prefix} realisation entry {name.split('.')[1]} (states normalised)",
                -np.inf,
                np.inf,
                tunable=False,
                nonnegative=False,
                scale="linear",
                derived=True,
            )
        )
    return specs


def state_space_controller(
    name: str,
    prefix: str,
    n: int,
    inputs: tuple[str, ...],
    specs: list[c.GainSpec],
    derivation: c.Derivation,
    ts: float,
    design: ForceLoopDesign,
    info: dict | None = None,
) -> c.Controller:
    """A controller whose outer law is the state-space system of the module docstring.

    Parameters
    ----------
    name : str
        Controller name.
    prefix : str
        Prefix of the realisation's gain and state names.
    n : int
        Number of states of the law.
    inputs : tuple of str
        Measured signals (keys of :data:`SIGNALS`), in the order of the columns of Bk, Dk.
    specs : list of GainSpec
        The design gains, then the force-loop gains, then the realisation
        (:func:`matrix_specs`), in the order of the gain vector.
    derivation : Derivation
        Computes the realisation from the design and force-loop gains.
    ts : float
        Control period, s.
    design : ForceLoopDesign
        The force loop the law commands (for the record).
    """
    names = matrix_names(prefix, n, inputs)
    ni = len(inputs)

    def outer(xc, y, ref, g):
        a = ca.reshape(ca.vertcat(*[g[k] for k in names[: n * n]]), n, n).T
        b = ca.reshape(ca.vertcat(*[g[k] for k in names[n * n : n * n + n * ni]]), ni, n).T
        cc = ca.horzcat(*[g[k] for k in names[n * n + n * ni : n * n + n * ni + n]])
        dd = ca.horzcat(*[g[k] for k in names[n * n + n * ni + n :]])
        yv = ca.vertcat(*[SIGNALS[s](y) for s in inputs])
        xk = xc[0:n]
        f_cmd = ca.mtimes(cc, xk) + ca.mtimes(dd, yv) + ref
        return f_cmd, ca.mtimes(a, xk) + ca.mtimes(b, yv), []

    state_names = (*(f"{prefix}_x{i}" for i in range(n)), "q_pi")
    info = {**(info or {}), "force_loop": design.gains()}
    return c._build(
        name, specs, state_names, np.zeros(n + 1), (), outer, ts, info, derivation=derivation
    )
