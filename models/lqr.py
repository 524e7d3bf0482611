"""Ride-comfort LQR design on the linear quarter car with an ideal actuator force.

The matrices come from CasADi Jacobians of :func:`models.plant.quarter_car` (the same model
the simulator integrates), rewritten in the road-relative coordinates

    xi = [zs - zu, zs_dot, zu - z_r, zu_dot],   input f_a (N),   disturbance z_r_dot (m/s)

The cost (MODEL_NOTES sec. 6) is

    J = integral(zs_ddot^2 + r1*(zu - z_r)^2 + r2*(zs - zu)^2 + r3*f_a^2) dt

with ``zs_ddot = C xi + D f_a``, giving ``Q = C'C + diag(r2, 0, r1, 0)``, ``R = D^2 + r3``
and the cross term ``N = C' D``. The gain is ``K = R^-1 (B' P + N')`` with P from scipy's
continuous algebraic Riccati solver (tests check it against python-control's ``lqr``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from suspension_study.models.parameters import PlantParams
from suspension_study.models.plant import quarter_car

#: Reference amplitudes of Bryson's rule (SI units): each term of J is weighted by the
#: inverse square of the amplitude at which it becomes as costly as 1 m/s^2 of body
#: acceleration (ISO 2631-1 annex C: "uncomfortable" from 0.8 to 1.6 m/s^2):
#: 6 mm of tyre deflection (a third of the static 18 mm, so the tyre keeps its grip),
#: 15 mm of suspension travel and 300 N of actuator force.
BRYSON_REFERENCES: dict[str, float] = {
    "body_acc": 1.0,
    "tyre_defl": 0.006,
    "susp_defl": 0.015,
    "force": 300.0,
}


def bryson_weights(refs: dict[str, float] | None = None) -> dict[str, float]:
    """``r1, r2, r3`` of J from reference amplitudes (Bryson's rule, :data:`BRYSON_REFERENCES`)."""
    r = {**BRYSON_REFERENCES, **(refs or {})}
    a = r["body_acc"]
    return {
        "r1": (a / r["tyre_defl"]) ** 2,
        "r2": (a / r["susp_defl"]) ** 2,
        "r3": (a / r["force"]) ** 2,
    }


#: Default weights (r1 on tyre deflection 1/s^4, r2 on suspension deflection 1/s^4, r3 on
#: force 1/kg^2): Bryson's rule on :data:`BRYSON_REFERENCES`. With an ideal force actuator this
#: design beats passive on RMS body acceleration on the step, the sine and ISO 8608 class C
#: (tested), but its peak travel on the 6 cm step is about 4 % above passive's: no weights of
#: this form found both (docs/MODEL.md).
DEFAULT_WEIGHTS: dict[str, float] = bryson_weights()

#: The earlier road-holding weights (1 mm of tyre deflection as costly as 1 m/s^2).
ROAD_HOLDING_WEIGHTS: dict[str, float] = {"r1": 1.0e6, "r2": 1.0e4, "r3": 1.0e-5}


@dataclass(frozen=True)
class LqrDesign:
    """Matrices and gain of a ride-comfort LQR design (road-relative coordinates)."""

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    N: np.ndarray
    K: np.ndarray
    weights: dict


def relative_coordinates(params: PlantParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A, B, E`` of ``xi_dot = A xi + B f_a + E z_r_dot`` from CasADi Jacobians.

    Returns
    -------
    A : (4, 4), B : (4, 1), E : (4, 1) numpy arrays, SI units.
    """
    plant = quarter_car()
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    zr = ca.SX.sym("zr")
    xdot = plant.rhs(x, u, zr, params.to_vector())
    jac = ca.Function(
        "quarter_car_jacobians", [x, u, zr], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)]
    )
    a_abs, b_abs = (np.array(m) for m in jac(np.zeros(4), 0.0, 0.0))
    # xi = T x - e3*z_r; the dynamics are translation invariant, so the z_r terms cancel.
    t = np.array([[1.0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    t_inv = np.linalg.inv(t)
    a = t @ a_abs @ t_inv
    b = t @ b_abs
    e = np.array([[0.0], [0.0], [-1.0], [0.0]])
    return a, b, e


def lqr_design(params: PlantParams, weights: dict[str, float] | None = None) -> LqrDesign:
    """Design the ride-comfort LQR for ``params`` with ``weights`` (see module docstring)."""
    w = dict(DEFAULT_WEIGHTS)
    for k, v in (weights or {}).items():
        if k not in w:
            raise ValueError(f"{k}: unknown LQR weight (allowed: {', '.join(w)})")
        if not np.isfinite(v) or v < 0 or (k == "r3" and v <= 0):
            raise ValueError(f"{k}: LQR weight must be finite and > 0, got {v}")
        w[k] = float(v)
    a, b, e = relative_coordinates(params)
    c = a[1:2, :]
    d = b[1:2, :]
    q = c.T @ c + np.diag([w["r2"], 0.0, w["r1"], 0.0])
    r = d.T @ d + w["r3"]
    n = c.T @ d
    from scipy.linalg import solve_continuous_are

    p = solve_continuous_are(a, b, q, r, s=n)
    k = np.linalg.solve(r, b.T @ p + n.T)
    return LqrDesign(a, b, e, q, r, n, np.asarray(k).ravel(), w)
