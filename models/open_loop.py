"""The hydraulic plant driven open loop by a recorded valve current: identification's model.

:func:`build_open_loop` returns the step Function

    step(x, w, p) -> (x_next, y)

with the scaled plant state ``x`` (:func:`models.plant.hydraulic_quarter_car`),
``w = [z_r(t_k), z_r(t_k+1), i_v(t_k)]`` and the plant parameter vector ``p``. It is the
closed loop of :mod:`models.closed_loop` with the controller replaced by the record: the
same plant Function, the same RK4 sub-stepping (``closed_loop._rk4``, road linearly
interpolated between samples), the valve current held over [t_k, t_k+1) (zero-order hold).
``y`` holds :data:`OPEN_LOOP_OUTPUTS` at t_k, computed like the closed loop's outputs of the
same names.

:func:`open_loop_rollout` repeats the step with ``mapaccum``: ``(x0, W, p) -> (X, Y)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from suspension_study.models.closed_loop import DEFAULT_SUBSTEPS, OUTPUT_NAMES, _rk4
from suspension_study.models.parameters import PARAM_NAMES, G, PlantParams
from suspension_study.models.plant import (
    DEFAULT_TYRE,
    Plant,
    check_tyre,
    hydraulic_quarter_car,
    tyre_contact_force,
    unpack_params,
)

#: Signals of the open-loop step at each sample (names and units as the closed loop's).
OPEN_LOOP_OUTPUTS: tuple[str, ...] = tuple(
    n for n in OUTPUT_NAMES if n not in ("force_cmd", "q_valve")
)  # no controller command; the valve flow is not fitted


@dataclass(frozen=True, eq=False)
class OpenLoop:
    """A compiled open-loop step (module docstring).

    Attributes
    ----------
    plant : Plant
    step : casadi.Function
        ``step(x, w, p) -> (x_next, y)``.
    sample_time : float
        Sample spacing of the record, s.
    n_sub : int
        RK4 sub-steps per sample.
    output_names : tuple of str
    """

    plant: Plant
    step: ca.Function
    sample_time: float
    n_sub: int
    output_names: tuple[str, ...] = OPEN_LOOP_OUTPUTS

    @property
    def nx(self) -> int:
        """Number of (scaled) plant states."""
        return self.plant.nx

    def initial_state(self, z_r0: float = 0.0) -> np.ndarray:
        """Plant at rest at the static equilibrium over road height ``z_r0`` (m)."""
        x = np.zeros(self.plant.nx)
        x[0] = x[2] = z_r0
        return x

    def state_jacobian_at_rest(self, params: PlantParams) -> np.ndarray:
        """Continuous-time state matrix of the plant at rest (zero current, flat road)."""
        x = ca.SX.sym("x", self.plant.nx)
        jac = ca.Function(
            "open_loop_state_jacobian",
            [x],
            [ca.jacobian(self.plant.rhs(x, 0, 0, params.to_vector()), x)],
        )
        return np.array(jac(np.zeros(self.plant.nx)))


_CACHE: dict[tuple, OpenLoop] = {}


def build_open_loop(
    ts: float = 1e-3,
    n_sub: int = DEFAULT_SUBSTEPS,
    smooth: bool = True,
    tyre: str = DEFAULT_TYRE,
) -> OpenLoop:
    """The open-loop step of the hydraulic quarter car at sample spacing ``ts`` (s), cached.

    Parameters
    ----------
    ts : float
        Sample spacing of the record (valve current held, road interpolated over it), s.
    n_sub : int
        RK4 sub-steps per sample.
    smooth : bool
        Smooth (default) or exact valve and tyre terms, see :mod:`models.plant`.
    tyre : {'unilateral', 'linear'}
        Tyre contact law (:data:`models.parameters.TYRES`).
    """
    if not isinstance(n_sub, int) or n_sub < 1:
        raise ValueError(f"substeps: must be an integer >= 1, got {n_sub!r}")
    if not np.isfinite(ts) or ts <= 0:
        raise ValueError(f"dt: sample spacing must be > 0 s, got {ts}")
    key = (float(ts), n_sub, bool(smooth), check_tyre(tyre))
    if key in _CACHE:
        return _CACHE[key]
    plant = hydraulic_quarter_car(smooth, tyre)
    x = ca.SX.sym("x", plant.nx)
    w = ca.SX.sym("w", 3)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    zr0, zr1, i_v = w[0], w[1], w[2]
    yp = plant.outputs(x, i_v, zr0, p)
    x_next = _rk4(plant, x, i_v, zr0, zr1, p, ts, n_sub)
    zs, zs_dot, zu, zu_dot, zs_ddot, zu_ddot, force, p_l, x_v = (yp[i] for i in range(9))
    q = unpack_params(p)
    dyn = tyre_contact_force(zu, zr0, q, plant.tyre, plant.smooth) - (q["m_s"] + q["m_u"]) * G
    y = ca.vertcat(
        zs,
        zu,
        zr0,
        zs_dot,
        zu_dot,
        zs_ddot,
        zu_ddot,
        zs - zu,
        zu - zr0,
        force,
        p_l,
        x_v,
        i_v,
        dyn,
    )
    x_next, y = ca.cse([x_next, y])
    step = ca.Function("open_loop_step", [x, w, p], [x_next, y], ["x", "w", "p"], ["x_next", "y"])
    _CACHE[key] = OpenLoop(plant, step, float(ts), n_sub)
    return _CACHE[key]


def record_inputs(z_r: np.ndarray, i_v: np.ndarray) -> np.ndarray:
    """The 3 x (N-1) input matrix ``W`` of an open-loop rollout over N recorded samples.

    Column k is ``[z_r(t_k), z_r(t_k+1), i_v(t_k)]``: the rollout predicts the outputs at
    t_0..t_{N-2} (the last sample has no following road sample).
    """
    z_r = np.asarray(z_r, float).ravel()
    i_v = np.asarray(i_v, float).ravel()
    if z_r.shape != i_v.shape:
        raise ValueError(f"i_v: {i_v.size} samples but z_r has {z_r.size}")
    return np.vstack([z_r[:-1], z_r[1:], i_v[:-1]])


def open_loop_rollout(loop: OpenLoop, n_steps: int) -> ca.Function:
    """``(x0, W[3 x n_steps], p) -> (X[nx x n_steps], Y[ny x n_steps])`` via ``mapaccum``."""
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps: must be an integer >= 1, got {n_steps!r}")
    return loop.step.mapaccum("open_loop_rollout", int(n_steps))


def simulate_open_loop(
    loop: OpenLoop,
    z_r: np.ndarray,
    i_v: np.ndarray,
    params: PlantParams,
    x0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Drive the plant with a recorded road ``z_r`` (m) and valve current ``i_v`` (A).

    Returns
    -------
    states : numpy.ndarray
        nx x (N-1) scaled states x_0..x_{N-2}.
    outputs : numpy.ndarray
        ny x (N-1) signals :data:`OPEN_LOOP_OUTPUTS` at t_0..t_{N-2}.
    """
    w = record_inputs(z_r, i_v)
    x0 = loop.initial_state(float(np.asarray(z_r).ravel()[0])) if x0 is None else x0
    xs, ys = open_loop_rollout(loop, w.shape[1])(np.asarray(x0, float), w, params.to_vector())
    return np.hstack([np.asarray(x0, float)[:, None], xs.full()[:, :-1]]), ys.full()
