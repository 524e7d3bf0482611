"""LQG: the ride-comfort LQR's gains behind a Kalman filter on the signals a car measures.

The full-state LQR (:func:`models.controllers.lqr`) reads the tyre deflection, which no sensor
of a car gives. The LQG keeps its gains ``K_1..K_4`` and feeds them the state estimated by a
steady-state Kalman filter from the suspension deflection and the body acceleration (through
the sensor model, like every measurement): the LQR one can build.

Estimator model: the discrete plant with the force loop (:mod:`models.outer_plant`) in
road-relative coordinates ``xi = [zs - zu, zs_dot, zu - z_r, zu_dot, p_L, x_v, q_pi]``, driven
by the command and by the road velocity as white process noise::

    xi_k+1 = A xi_k + B_f f_k + G v_k,      y_k = C xi_k + n_k,   y = [susp_defl, zs_ddot]

with ``E v^2 = kf_road^2`` and ``E n n' = diag(kf_noise_sd^2, kf_noise_acc^2)``. The filter is
the current-estimate form (the command at t_k uses y_k)::

    xh_k = xp_k + L (y_k - C xp_k),    f_k = -K xh_k[0:4],    xp_k+1 = A xh_k + B_f sat(f_k)

``L = P C' (C P C' + R)^-1`` with P the prior covariance from the discrete Riccati equation
(scipy's ``solve_discrete_are``); ``sat`` is the force loop's own command saturation, so the
estimator is fed the command the loop receives. The first four states of ``xi`` are the LQR's
``[zs - zu, zs_dot, zu - z_r, zu_dot]``, so ``K`` acts on them as on the measured state.

Noise levels (defaults): ``kf_road`` = 0.5 m/s per sample, the road velocity of ISO 8608 class
C (64e-6 m^3 at 0.1 cycle/m) at 20 m/s, white over the 500 Hz Nyquist band,
``sqrt((2 pi 0.1)^2 64e-6 20 * 500)``; ``kf_noise_sd`` and ``kf_noise_acc`` the noise of the
default sensors (:data:`models.sensors.DEFAULT`: 0.1 mm and 430 ug/sqrt(Hz) over 500 Hz).

The estimator's matrices are derived gains (:class:`models.controllers.Derivation`) of the
force-loop gains and the noise levels; the LQR gains stay symbolic in the step, so tuning them
has exact derivatives, and tuning the force loop redesigns the filter (central differences:
the Riccati solution is smooth, step 1e-6 relative).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import scipy.linalg

from suspension_study.models import controllers as c
from suspension_study.models import outer_plant
from suspension_study.models.force_loop import ForceLoopDesign
from suspension_study.models.hinf import FORCE_LOOP_NAMES, one_blas_thread
from suspension_study.models.parameters import PlantParams
from suspension_study.models.sensors import DEFAULT
from suspension_study.models.smooth import smooth_clip
from suspension_study.models.state_space import SIGNALS

#: Measured signals of the filter.
INPUTS: tuple[str, ...] = ("susp_defl", "body_acc")

#: Number of estimated states.
N_STATES = len(outer_plant.OUTER_STATES)

#: Road velocity per sample of ISO 8608 class C at 20 m/s, white over 0..fs/2 (fs = 1 kHz).
KF_ROAD = math.sqrt((2 * math.pi * 0.1) ** 2 * 64e-6 * 20.0 * 500.0)

#: Process noise at the force command, N per sample (module docstring).
KF_FORCE = 300.0


def filter_specs() -> list[c.GainSpec]:
    """The Kalman filter's noise levels (non-tunable design gains)."""
    return [
        c.GainSpec(
            "kf_road",
            KF_ROAD,
            "m/s",
            "LQG: road velocity noise per sample",
            1e-3,
            100.0,
            tunable=False,
            positive=True,
        ),
        c.GainSpec(
            "kf_force",
            KF_FORCE,
            "N",
            "LQG: force-command error per sample (loop transfer recovery)",
            0.0,
            1e5,
            tunable=False,
        ),
        c.GainSpec(
            "kf_noise_sd",
            DEFAULT.spec("susp_defl").noise_rms,
            "m",
            "LQG: suspension deflection noise",
            1e-7,
            0.01,
            tunable=False,
            positive=True,
        ),
        c.GainSpec(
            "kf_noise_acc",
            DEFAULT.spec("body_acc").noise_rms,
            "m/s^2",
            "LQG: body acceleration noise",
            1e-5,
            10.0,
            tunable=False,
            positive=True,
        ),
    ]


FILTER_GAINS: tuple[str, ...] = tuple(s.name for s in filter_specs())


def estimator_names() -> tuple[str, ...]:
    """Names of the derived entries: A (row-major), B_f, C (row-major), L (row-major)."""
    n, m = N_STATES, len(INPUTS)
    names = [f"kf.A_{i}_{j}" for i in range(n) for j in range(n)]
    names += [f"kf.B_{i}" for i in range(n)]
    names += [f"kf.C_{i}_{j}" for i in range(m) for j in range(n)]
    names += [f"kf.L_{i}_{j}" for i in range(n) for j in range(m)]
    return tuple(names)


def kalman_filter(
    params: PlantParams, ts: float, force_gains: dict[str, float], noise: dict[str, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``A, B_f, C, L`` of the steady-state filter (module docstring).

    Parameters
    ----------
    params : PlantParams
        The nominal plant.
    ts : float
        Control period, s.
    force_gains : dict
        The force loop's gains.
    noise : dict
        ``kf_road`` (m/s), ``kf_noise_sd`` (m), ``kf_noise_acc`` (m/s^2).
    """
    plant = outer_plant.discrete(params, ts, force_gains)
    a, b_f, g_v, c_all = outer_plant.relative(plant)
    rows = [plant.output(outer_plant.MEASURED[s][0]) for s in INPUTS]
    cm = c_all[rows]
    q = g_v @ g_v.T * noise["kf_road"] ** 2 + b_f @ b_f.T * noise["kf_force"] ** 2
    r = np.diag([noise["kf_noise_sd"] ** 2, noise["kf_noise_acc"] ** 2])
    with one_blas_thread():  # a 7-state Riccati equation: threads only cost here
        p = scipy.linalg.solve_discrete_are(a.T, cm.T, q, r)
        gain = p @ cm.T @ np.linalg.inv(cm @ p @ cm.T + r)
    return a, b_f[:, 0], cm, gain


class LqgDerivation(c.Derivation):
    """The filter's matrices from the force-loop gains and the noise levels.

    Step 1e-6 relative: the Riccati solution is smooth and exact to rounding (about 1e-14
    relative), so central differences have a truncation error near 1e-12 and a rounding error
    near 1e-8.
    """

    fd_step = 1e-6

    def __init__(self, params: PlantParams, ts: float) -> None:
        super().__init__((*FORCE_LOOP_NAMES, *FILTER_GAINS), estimator_names())
        self.params = params
        self.ts = float(ts)

    def values(self, design: np.ndarray) -> np.ndarray:
        v = dict(zip(self.inputs, map(float, design), strict=True))
        a, b, cm, gain = kalman_filter(
            self.params,
            self.ts,
            {k: v[k] for k in FORCE_LOOP_NAMES},
            {k: v[k] for k in FILTER_GAINS},
        )
        return np.concatenate([a.ravel(), b.ravel(), cm.ravel(), gain.ravel()])

    def describe(self, design: np.ndarray) -> dict:
        """Noise levels and the estimator's poles (``|z|`` slowest and fastest, Hz)."""
        v = dict(zip(self.inputs, map(float, design), strict=True))
        a, _, cm, gain = kalman_filter(
            self.params,
            self.ts,
            {k: v[k] for k in FORCE_LOOP_NAMES},
            {k: v[k] for k in FILTER_GAINS},
        )
        z = np.linalg.eigvals(a - a @ gain @ cm)
        s = np.log(z.astype(complex)) / self.ts
        return {
            "kind": "lqg",
            "noise": {k: v[k] for k in FILTER_GAINS},
            "order": N_STATES,
            "estimator_max_abs_pole": float(np.max(np.abs(z))),
            "estimator_slowest_hz": float(np.min(np.abs(s)) / (2 * math.pi)),
            "estimator_fastest_hz": float(np.max(np.abs(s)) / (2 * math.pi)),
        }


def lqg(
    k_gain: np.ndarray,
    params: PlantParams,
    ts: float,
    design: ForceLoopDesign,
    info: dict | None = None,
) -> c.Controller:
    """The LQR gains ``k_gain`` behind a Kalman filter on suspension deflection and body
    acceleration (module docstring), with the force loop ``design``."""
    lqr_specs = [s for s in c.lqr(k_gain, ts, design=design).gains if s.name.startswith("K_")]
    derivation = LqgDerivation(params, ts)
    fspecs = filter_specs()
    nominal = {**design.gains(), **{s.name: s.default for s in fspecs}}
    values = derivation.values(np.array([nominal[k] for k in derivation.inputs]))
    derived = [
        c.GainSpec(
            name,
            float(v),
            "1",
            "LQG: Kalman filter entry (road-relative states, scaled as the closed loop's)",
            -np.inf,
            np.inf,
            tunable=False,
            nonnegative=False,
            scale="linear",
            derived=True,
        )
        for name, v in zip(derivation.outputs, values, strict=True)
    ]
    specs = [*lqr_specs, *c.force_loop_specs(design), *fspecs, *derived]
    n, m = N_STATES, len(INPUTS)
    names = estimator_names()

    def outer(xc, y, ref, g):
        i = 0
        a = ca.reshape(ca.vertcat(*[g[k] for k in names[i : i + n * n]]), n, n).T
        i += n * n
        b = ca.vertcat(*[g[k] for k in names[i : i + n]])
        i += n
        cm = ca.reshape(ca.vertcat(*[g[k] for k in names[i : i + m * n]]), n, m).T
        i += m * n
        gain = ca.reshape(ca.vertcat(*[g[k] for k in names[i : i + n * m]]), m, n).T
        yv = ca.vertcat(*[SIGNALS[s](y) for s in INPUTS])
        xp = xc[0:n]
        xh = xp + ca.mtimes(gain, yv - ca.mtimes(cm, xp))
        kv = ca.vertcat(*(g[f"K_{j + 1}"] for j in range(4)))
        f = -ca.dot(kv, xh[0:4])
        f_sat = smooth_clip(f, -g["f_max"], g["f_max"])
        return f, ca.mtimes(a, xh) + b * f_sat, []

    state_names = (*(f"kf_{s}" for s in outer_plant.RELATIVE_STATES), "q_pi")
    info = {**(info or {}), "force_loop": design.gains()}
    return c._build(
        "lqg", specs, state_names, np.zeros(n + 1), (), outer, ts, info, derivation=derivation
    )
