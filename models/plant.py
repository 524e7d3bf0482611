"""Symbolic quarter-car plants (paper eq. 1) with and without the hydraulic actuator (eqs 2-5).

Every plant is a set of CasADi Functions with a fixed argument order
``(x, u, z_r, p)``: state, input, road displacement (m) and the plant parameter vector
``p`` (order :data:`models.parameters.PARAM_NAMES`). Parameters are symbolic inputs, never
constants baked into the expressions.

Hydraulic actuator (alpha-beta-gamma form, MODEL_NOTES sec. 1)::

    dp_L/dt = -beta*p_L - alpha*A*(zs_dot - zu_dot) + gamma*x_v*sqrt(P_s - sgn(x_v)*p_L)
    f_a     = A*p_L
    dx_v/dt = (-x_v + k_v*i_v)/tau

States are scaled for conditioning: the load pressure is stored as ``p_L / P_SCALE``
(P_SCALE = 1e7 Pa) and the spool position as ``x_v / X_SCALE`` (X_SCALE = 1e-3 m), so
all states are of order 1e-2..1.

Smooth variant (default, used everywhere derivatives are taken):
``sgn(x_v) -> tanh(x_v/EPS_XV)`` with EPS_XV = 1e-6 m (0.06 % of the spool travel at
the default 0.1 A current limit) and ``sqrt(d) -> sqrt(0.5*(d + sqrt(d^2 + EPS_P^2)))``
with EPS_P = 1e5 Pa (1 % of the supply pressure; a sharper corner makes the pressure
equation stiff where |p_L| nears P_s, beyond what RK4 at h = 0.25 ms can integrate). The
exact variant uses ``sign`` and ``sqrt(fmax(d, 0))``; it is for checking, its derivatives
are not defined at x_v = 0.

Tyre contact (the parameter set's ``tyre``, :data:`models.parameters.TYRES`). The tyre is a
spring of stiffness k_t that can push on the road but not pull on it. With positions from
the static equilibrium, the contact force on the wheel is ``F_c = max(0, F_0 - k_t (zu -
z_r))``, ``F_0 = (m_s + m_u) G`` the static tyre load, and the wheel feels the dynamic part
``F_c - F_0``. ``'unilateral'`` (default) is this
law; its smooth variant (used everywhere derivatives are taken) rounds the corner at
``F_c = 0`` with the C1 ramp of :func:`models.smooth.smooth_ramp` of half-width
:data:`CONTACT_BLEND` F_0: exactly the linear tyre while the contact force is above 5 % of
the static load, so the linearisation at rest and every run in which the tyre keeps a firm
contact are those of the linear tyre. ``'linear'`` is the paper's tyre, ``F_c = F_0 - k_t
(zu - z_r)`` for any deflection: it pulls the wheel down onto the road after the wheel
would have left it (``F_c < 0``), which is outside the model's validity; it stays available
to reproduce the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from suspension_study.models.parameters import PARAM_NAMES, TYRES, G
from suspension_study.models.smooth import smooth_ramp

P_SCALE = 1.0e7  #: Pa per unit of the scaled load-pressure state
X_SCALE = 1.0e-3  #: m per unit of the scaled spool-position state
EPS_XV = 1.0e-6  #: m, sharpness of the smooth sign of x_v
EPS_P = 1.0e5  #: Pa, sharpness of the smooth square root of the valve pressure drop
#: Half-width of the smooth corner of the unilateral tyre at zero contact force, as a fraction
#: of the static tyre load (the contact is exactly linear above 5 % of the static load).
CONTACT_BLEND = 0.05

DEFAULT_TYRE = "unilateral"


class PlantError(ValueError):
    """A plant option a user gave is not allowed (one-line message naming the field)."""


def check_tyre(tyre: str) -> str:
    """``tyre`` if it is a name of :data:`TYRES`, else :class:`PlantError`."""
    if tyre not in TYRES:
        raise PlantError(f"tyre: unknown tyre model {tyre!r} (allowed: {', '.join(TYRES)})")
    return tyre


def tyre_contact_force(zu, z_r, q: dict, tyre: str = DEFAULT_TYRE, smooth: bool = True):
    """Contact force of the road on the tyre ``F_c`` (N, upward; module docstring).

    Parameters
    ----------
    zu, z_r : casadi.SX or float
        Wheel and road displacement from the static equilibrium, m.
    q : dict
        Named plant parameters (:func:`unpack_params`).
    tyre : {'unilateral', 'linear'}
    smooth : bool
        The C1 corner of the unilateral tyre (else the exact ``max(0, .)``).
    """
    f_0 = (q["m_s"] + q["m_u"]) * G
    linear = f_0 - q["k_t"] * (zu - z_r)
    if check_tyre(tyre) == "linear":
        return linear
    if smooth:
        return smooth_ramp(linear, CONTACT_BLEND * f_0)
    return ca.fmax(linear, 0)


#: Names of the physical outputs every plant provides, in order.
PLANT_OUTPUTS: tuple[str, ...] = (
    "zs",
    "zs_dot",
    "zu",
    "zu_dot",
    "zs_ddot",
    "zu_ddot",
    "force",
    "p_L",
    "x_v",
)


def unpack_params(p: ca.SX | ca.MX) -> dict[str, ca.SX | ca.MX]:
    """Name the entries of a symbolic plant parameter vector."""
    return {name: p[i] for i, name in enumerate(PARAM_NAMES)}


@dataclass(frozen=True, eq=False)
class Plant:
    """A compiled symbolic plant.

    Attributes
    ----------
    name : str
        ``quarter_car`` (ideal force input, no actuator) or ``hydraulic``.
    state_names, input_names : tuple of str
        Names of the entries of ``x`` and ``u``.
    state_scales : tuple of float
        Physical value of one unit of each state (m, m/s, Pa, m).
    rhs : casadi.Function
        ``rhs(x, u, z_r, p) -> xdot`` continuous right-hand side.
    outputs : casadi.Function
        ``outputs(x, u, z_r, p) -> y`` with the physical signals :data:`PLANT_OUTPUTS`.
    smooth : bool
        Whether the smooth variants of the non-smooth valve and tyre terms are used.
    tyre : str
        Tyre contact law (:data:`TYRES`).
    """

    name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    state_scales: tuple[float, ...]
    rhs: ca.Function
    outputs: ca.Function
    smooth: bool
    tyre: str = DEFAULT_TYRE

    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return len(self.input_names)


def _body_forces(zs, zs_dot, zu, zu_dot, z_r, f_a, q, tyre, smooth):
    """Accelerations of sprung and unsprung mass, eq. (1), with the tyre contact law."""
    f_susp = -q["k_s"] * (zs - zu) - q["b_s"] * (zs_dot - zu_dot)
    zs_ddot = (f_susp + f_a) / q["m_s"]
    if check_tyre(tyre) == "linear":
        f_tyre = -q["k_t"] * (zu - z_r)  # F_c - F_0, written as eq. (1)
    else:
        f_tyre = tyre_contact_force(zu, z_r, q, tyre, smooth) - (q["m_s"] + q["m_u"]) * G
    zu_ddot = (-f_susp + f_tyre - f_a) / q["m_u"]
    return zs_ddot, zu_ddot


def quarter_car(tyre: str = DEFAULT_TYRE, smooth: bool = True) -> Plant:
    """Quarter car of eq. (1) driven by an ideal actuator force ``f_a`` (N).

    States ``[zs, zs_dot, zu, zu_dot]`` (m, m/s); the passive suspension is this plant with
    ``f_a = 0``. ``tyre`` and ``smooth`` choose the tyre contact law (module docstring); with
    ``tyre='linear'`` it is the linear plant of eq. (1).
    """
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    z_r = ca.SX.sym("z_r")
    p = ca.SX.sym("p", len(PARAM_NAMES))
    q = unpack_params(p)
    zs, zs_dot, zu, zu_dot = x[0], x[1], x[2], x[3]
    zs_ddot, zu_ddot = _body_forces(zs, zs_dot, zu, zu_dot, z_r, u[0], q, tyre, smooth)
    xdot = ca.vertcat(zs_dot, zs_ddot, zu_dot, zu_ddot)
    y = ca.vertcat(zs, zs_dot, zu, zu_dot, zs_ddot, zu_ddot, u[0], 0, 0)
    args = [x, u, z_r, p]
    names = ["x", "u", "z_r", "p"]
    tag = _tag(tyre, smooth)
    return Plant(
        name="quarter_car",
        state_names=("zs", "zs_dot", "zu", "zu_dot"),
        input_names=("f_a",),
        state_scales=(1.0, 1.0, 1.0, 1.0),
        rhs=ca.Function(f"quarter_car_rhs_{tag}", args, [xdot], names, ["xdot"]),
        outputs=ca.Function(f"quarter_car_outputs_{tag}", args, [y], names, ["y"]),
        smooth=smooth,
        tyre=tyre,
    )


def _tag(tyre: str, smooth: bool) -> str:
    return f"{check_tyre(tyre)}_{'smooth' if smooth else 'exact'}"


def valve_flow_term(x_v, p_L, P_s, smooth: bool = True):
    """``x_v*sqrt(P_s - sgn(x_v)*p_L)`` (m Pa^0.5), smooth or exact (module docstring)."""
    if smooth:
        sgn = ca.tanh(x_v / EPS_XV)
        d = P_s - sgn * p_L
        root = ca.sqrt(0.5 * (d + ca.sqrt(d * d + EPS_P * EPS_P)))
    else:
        sgn = ca.sign(x_v)
        root = ca.sqrt(ca.fmax(P_s - sgn * p_L, 0))
    return x_v * root


def valve_load_flow(x_v, p_L, p, smooth: bool = True):
    """Load flow through the four-way valve ``Q_L = (gamma/alpha) x_v sqrt(P_s - sgn(x_v) p_L)``
    (m^3/s) with the plant parameter vector ``p``; the term ``gamma*x_v*sqrt(...)`` of the
    pressure equation is ``alpha*Q_L`` (docs/MODEL.md sec. 10)."""
    q = unpack_params(p)
    return q["gamma"] / q["alpha"] * valve_flow_term(x_v, p_L, q["P_s"], smooth)


def hydraulic_quarter_car(smooth: bool = True, tyre: str = DEFAULT_TYRE) -> Plant:
    """Quarter car with the nonlinear hydraulic actuator, input valve current ``i_v`` (A).

    States ``[zs, zs_dot, zu, zu_dot, p_L/P_SCALE, x_v/X_SCALE]``.

    Parameters
    ----------
    smooth : bool
        Use the smooth sign and square root and the smooth tyre corner (module docstring)
        instead of the exact ones.
    tyre : {'unilateral', 'linear'}
        Tyre contact law (:data:`TYRES`).
    """
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 1)
    z_r = ca.SX.sym("z_r")
    p = ca.SX.sym("p", len(PARAM_NAMES))
    q = unpack_params(p)
    zs, zs_dot, zu, zu_dot = x[0], x[1], x[2], x[3]
    p_L = x[4] * P_SCALE
    x_v = x[5] * X_SCALE
    f_a = q["A"] * p_L
    zs_ddot, zu_ddot = _body_forces(zs, zs_dot, zu, zu_dot, z_r, f_a, q, tyre, smooth)
    p_L_dot = (
        -q["beta"] * p_L
        - q["alpha"] * q["A"] * (zs_dot - zu_dot)
        + q["gamma"] * valve_flow_term(x_v, p_L, q["P_s"], smooth)
    )
    x_v_dot = (-x_v + q["k_v"] * u[0]) / q["tau"]
    xdot = ca.vertcat(zs_dot, zs_ddot, zu_dot, zu_ddot, p_L_dot / P_SCALE, x_v_dot / X_SCALE)
    y = ca.vertcat(zs, zs_dot, zu, zu_dot, zs_ddot, zu_ddot, f_a, p_L, x_v)
    args = [x, u, z_r, p]
    names = ["x", "u", "z_r", "p"]
    tag = _tag(tyre, smooth)
    return Plant(
        name="hydraulic",
        state_names=("zs", "zs_dot", "zu", "zu_dot", "p_L_scaled", "x_v_scaled"),
        input_names=("i_v",),
        state_scales=(1.0, 1.0, 1.0, 1.0, P_SCALE, X_SCALE),
        rhs=ca.Function(f"hydraulic_rhs_{tag}", args, [xdot], names, ["xdot"]),
        outputs=ca.Function(f"hydraulic_outputs_{tag}", args, [y], names, ["y"]),
        smooth=smooth,
        tyre=tyre,
    )
