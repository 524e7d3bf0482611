"""The plant an outer law commands: the quarter car closed by the force loop, linearised.

Every outer law (skyhook, LQR, the H-infinity controller, the LQG) sends a force command to
the PI force loop of :mod:`models.controllers`; what it sees from there to the measurements is
the hydraulic quarter car closed by that loop. This module takes that system from the
toolkit's own linearisation (:mod:`models.linearize`) of the ``force-tracking`` closed loop,
whose reference *is* the force command: the Jacobians of the very step the simulator runs, at
rest, with the force-loop gains given (so a tuned Kp, Ki give the plant they make).

Discrete form (period Ts, the loop's own)::

    x_k+1 = A x_k + B_r z_r,k + B_f f_cmd,k + B_n n_k,      y_k = C x_k + D_r z_r,k

with ``n = [n_sd, n_acc]`` the noise of the suspension-deflection and body-acceleration
sensors (m, m/s^2; the loop is built with a unit-noise sensor set on these two signals, so
the columns are the noise's way into the plant: through the force loop's load-flow
compensation, which reads the body acceleration). The measured signals an outer law reads
are ``susp_defl + n_sd`` and ``zs_ddot + n_acc`` (:data:`MEASURED`).

``x = [zs, zs_dot, zu, zu_dot, p_L/1e7, x_v/1e-3, q_pi]``. The road enters as a held input
(``w = [z_r, z_r, f_cmd]``: the same value at t_k and t_k+1), so that the matrices are the
zero-order-hold equivalent of a continuous system; :func:`continuous` recovers that system
exactly (the matrix logarithm of the augmented ZOH matrix). The force command is held by the
loop itself, so for it the continuous model is exact in the sense of sampling: its ZOH
equivalent at Ts is the toolkit's discrete model again (tests check the round trip).

Road-relative form (:func:`relative`): the dynamics are translation invariant (shifting zs,
zu and z_r by the same amount changes nothing), so with the road as a random walk
``z_r,k+1 = z_r,k + Ts v_k`` the states ``xi = [zs - zu, zs_dot, zu - z_r, zu_dot, p_L, x_v,
q_pi]`` close on themselves, driven by the road velocity v (m/s). The LQG's Kalman filter
(:mod:`models.lqg`) works in these coordinates: the absolute heights are not observable from
the signals a car measures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from suspension_study.models.parameters import PlantParams
from suspension_study.models.sensors import SENSOR_SIGNALS, SensorSet, SensorSpec

#: Outputs of the outer-law plant (rows of ``C``), SI units, names as the closed loop's.
OUTER_OUTPUTS: tuple[str, ...] = ("zs_ddot", "susp_defl", "tyre_defl", "force", "zs_dot", "zu_dot")

#: Inputs of the outer-law plant (columns of ``B`` and ``D``), SI units.
OUTER_INPUTS: tuple[str, ...] = ("z_r", "f_cmd", "n_sd", "n_acc")

#: The measured signals an outer law reads: output row and the noise input on it.
MEASURED: dict[str, tuple[str, str]] = {
    "susp_defl": ("susp_defl", "n_sd"),
    "body_acc": ("zs_ddot", "n_acc"),
}

#: The sensor set that makes the noise columns: unit white noise on the two measured signals.
UNIT_NOISE = SensorSet(
    "unit noise on susp_defl and body_acc",
    (SensorSpec("susp_defl", noise_rms=1.0), SensorSpec("body_acc", noise_rms=1.0)),
)

#: Road-relative states of :func:`relative` (m, m/s, then scaled units as in the loop).
RELATIVE_STATES: tuple[str, ...] = (
    "susp_defl",
    "zs_dot",
    "tyre_defl",
    "zu_dot",
    "p_L_scaled",
    "x_v_scaled",
    "q_pi",
)

#: States of the plant with the force loop (scaled units as in the closed loop).
OUTER_STATES: tuple[str, ...] = (
    "zs",
    "zs_dot",
    "zu",
    "zu_dot",
    "p_L_scaled",
    "x_v_scaled",
    "q_pi",
)


@dataclass(frozen=True, eq=False)
class OuterPlant:
    """The linearised quarter car with the force loop (module docstring).

    Attributes
    ----------
    A : numpy.ndarray
        (7, 7) state matrix (discrete, or continuous when ``dt == 0``).
    B : numpy.ndarray
        (7, 4) inputs :data:`OUTER_INPUTS` (m, N, m, m/s^2).
    C : numpy.ndarray
        (6, 7) outputs :data:`OUTER_OUTPUTS`.
    D : numpy.ndarray
        (6, 4) feedthrough (road only: the force command and the noise act through the
        hold).
    dt : float
        Sample time s; 0 for the continuous model.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float

    def output(self, name: str) -> int:
        """Row of output ``name`` in ``C`` and ``D``."""
        return OUTER_OUTPUTS.index(name)

    def input(self, name: str) -> int:
        """Column of input ``name`` in ``B`` and ``D``."""
        return OUTER_INPUTS.index(name)

    def measured(self, signal: str) -> tuple[np.ndarray, np.ndarray]:
        """Row of ``C`` and of ``D`` of the measured ``signal`` (:data:`MEASURED`)."""
        out, noise = MEASURED[signal]
        d = self.D[self.output(out)].copy()
        d[self.input(noise)] += 1.0
        return self.C[self.output(out)], d


_CACHE: dict[tuple, OuterPlant] = {}


def discrete(params: PlantParams, ts: float, force_gains: dict[str, float]) -> OuterPlant:
    """The discrete outer-law plant at period ``ts`` with the force loop ``force_gains``.

    Parameters
    ----------
    params : PlantParams
        The nominal plant (the designer's).
    ts : float
        Control period, s.
    force_gains : dict
        Gains of the force loop by name (:func:`models.controllers.force_loop_specs`).

    Returns
    -------
    OuterPlant
        ``dt = ts``.
    """
    key = (
        params.to_vector().tobytes(),
        params.i_max,
        float(ts),
        tuple(sorted(force_gains.items())),
    )
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    # imported here: the catalog imports the registry, which imports the designs using this
    from suspension_study.models.catalog import make_loop
    from suspension_study.models.linearize.model import _compiled, _evaluate, _x_vector

    loop = make_loop("force-tracking", params, ts, sensors=UNIT_NOISE)
    comp = _compiled(loop, ())
    g = loop.gain_vector(force_gains)
    a, bw, c, dw, _, _ = _evaluate(comp, _x_vector(loop, None), params.to_vector(), g)
    names = loop.output_names
    rows = [names.index(n) for n in OUTER_OUTPUTS]
    cols = [3 + SENSOR_SIGNALS.index(s) for s in MEASURED]  # unit noise rows of w
    b = np.hstack([bw[:, 0:1] + bw[:, 1:2], bw[:, 2:3], bw[:, cols]])
    d = np.hstack([dw[rows, 0:1], dw[rows, 2:3], dw[np.ix_(rows, cols)]])
    out = OuterPlant(a, b, c[rows], d, float(ts))
    if len(_CACHE) > 64:
        _CACHE.clear()
    _CACHE[key] = out
    return out


def continuous(plant: OuterPlant) -> OuterPlant:
    """The continuous system whose zero-order-hold equivalent at ``plant.dt`` is ``plant``.

    ``expm([[A_c, B_c], [0, 0]] Ts) = [[A_d, B_d], [0, I]]``, so ``[A_c, B_c]`` is the first
    block row of ``logm`` of the augmented matrix over Ts (principal logarithm; real when no
    eigenvalue of A_d lies on the negative real axis, checked).

    Raises
    ------
    ValueError
        If the logarithm is not real (a pole of the discrete loop on the negative real axis).
    """
    n, m = plant.B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = plant.A
    aug[:n, n:] = plant.B
    aug[n:, n:] = np.eye(m)
    log = scipy.linalg.logm(aug) / plant.dt
    if np.max(np.abs(np.imag(log))) > 1e-9 * max(1.0, np.max(np.abs(log))):
        raise ValueError("force loop: a discrete pole lies on the negative real axis")
    log = np.real(log)
    return OuterPlant(log[:n, :n], log[:n, n:], plant.C, plant.D, 0.0)


def relative(plant: OuterPlant) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Road-relative discrete model driven by the road velocity (module docstring).

    Returns
    -------
    A, B_f, G_v, C : numpy.ndarray
        ``xi_k+1 = A xi_k + B_f f_cmd,k + G_v v_k``, ``y_k = C xi_k`` (the road feedthrough
        of ``plant.D`` is a feedthrough of z_r, which ``xi`` absorbs), with
        ``xi = [zs - zu, zs_dot, zu - z_r, zu_dot, p_L, x_v, q_pi]`` and v the road velocity
        (m/s) over the period.
    """
    if plant.dt <= 0:
        raise ValueError("relative: needs the discrete plant")
    n = plant.A.shape[0]
    ts = plant.dt
    # augmented absolute state X = [x; z_r], road a random walk z_r+ = z_r + Ts v
    a_x = np.zeros((n + 1, n + 1))
    a_x[:n, :n] = plant.A
    a_x[:n, n] = plant.B[:, plant.input("z_r")]
    a_x[n, n] = 1.0
    b_x = np.zeros((n + 1, 1))
    b_x[:n, 0] = plant.B[:, plant.input("f_cmd")]
    c_x = np.hstack([plant.C, plant.D[:, plant.input("z_r") : plant.input("z_r") + 1]])
    # the road held over the period enters at t_k; its change over the period (Ts v) acts
    # from t_k+1 on, through the random walk
    g_x = np.zeros((n + 1, 1))
    g_x[n, 0] = ts
    # xi = T X: zs - zu, zs_dot, zu - z_r, zu_dot, the rest
    t = np.zeros((n, n + 1))
    t[0, 0], t[0, 2] = 1.0, -1.0
    t[1, 1] = 1.0
    t[2, 2], t[2, n] = 1.0, -1.0
    t[3, 3] = 1.0
    for i in range(4, n):
        t[i, i] = 1.0
    translation = np.zeros(n + 1)
    translation[[0, 2, n]] = 1.0
    if np.max(np.abs(a_x @ translation - translation)) > 1e-9 or np.max(
        np.abs(c_x @ translation)
    ) > 1e-9 * max(1.0, np.max(np.abs(c_x))):
        raise ValueError("relative: the loop is not translation invariant")
    t_pinv = np.linalg.pinv(t)  # any right inverse: T A_x e_t = 0 makes the result unique
    return t @ a_x @ t_pinv, t @ b_x, t @ g_x, c_x @ t_pinv
