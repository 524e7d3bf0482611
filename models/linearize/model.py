"""The linearised closed loop: Jacobians of the simulated step at an equilibrium, poles."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import pandas as pd

from suspension_study.models.closed_loop import ClosedLoop, _rk4
from suspension_study.models.controllers import MEAS_NAMES, Controller, force_tracking
from suspension_study.models.parameters import PARAM_NAMES, PlantParams
from suspension_study.models.plant import quarter_car
from suspension_study.models.sensors import measure

if TYPE_CHECKING:
    import control  # imported where used: it takes over a second

#: Default bound on ||step(x_op) - x_op||_inf (scaled state units) for an equilibrium.
EQUILIBRIUM_TOL = 1e-9

#: Poles with |z| >= 1 - STABILITY_TOL count as not asymptotically stable.
STABILITY_TOL = 1e-9

#: Substrings that mark the learning (fuzzy parameter) states of a controller.
LEARNING_MARKERS: tuple[str, ...] = ("_ybar_", "_xbar_", "_sigma_")

#: Transfer paths from the road displacement: path -> closed-loop output.
PATHS: dict[str, str] = {
    "road_to_body_acc": "zs_ddot",
    "road_to_susp_defl": "susp_defl",
    "road_to_tyre_defl": "tyre_defl",
    "road_to_body_acc_wk": "zs_ddot",
}

#: SI unit of ``mag`` per path (per metre of road displacement).
PATH_UNITS: dict[str, str] = {
    "road_to_body_acc": "(m/s^2)/m",
    "road_to_susp_defl": "m/m",
    "road_to_tyre_defl": "m/m",
    "road_to_body_acc_wk": "(m/s^2)/m",
}

#: The PI gains shared by every active controller (names in the gain vector).
PI_GAINS: tuple[str, ...] = ("Kp", "Ki", "f_max", "i_max")


class LinearisationError(ValueError):
    """Bad input to a linearisation (one-line message starting with the field name)."""


@dataclass(frozen=True, eq=False)
class LinearModel:
    """A linearised closed loop (or plant), input road displacement z_r (m).

    Attributes
    ----------
    name : str
        Controller name (``passive`` ...), or a label.
    A, B, C, D : numpy.ndarray
        Proper state-space matrices (module docstring); states are the shifted states
        ``xi = x - B_k1*z_r`` of the discrete model, SI outputs per metre of road.
    state_names, output_names : tuple of str
        Names of the linearised states (scaled units as in the closed loop) and outputs.
    dt : float
        Sample time Ts in s; 0 for a continuous-time model.
    x_op : numpy.ndarray
        The full closed-loop operating point (all states, learning states included).
    frozen : tuple of str
        States held constant (not linearised).
    residual : float
        ``||step(x_op) - x_op||_inf`` over the linearised states (0 for continuous models).
    B_k, B_k1, D_k : numpy.ndarray
        Raw Jacobians with respect to z_r(t_k) and z_r(t_k+1) (``B_k1`` is zero for
        continuous models).
    input_names : tuple of str
        ``('z_r',)``.
    state_index : tuple of int
        Index of each linearised state in the full closed-loop state.
    y_op : numpy.ndarray
        Outputs at the operating point (SI units).
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    dt: float
    x_op: np.ndarray
    frozen: tuple[str, ...] = ()
    residual: float = 0.0
    B_k: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))
    B_k1: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))
    D_k: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))
    input_names: tuple[str, ...] = ("z_r",)
    state_index: tuple[int, ...] = ()
    y_op: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def operating_point(self) -> dict[str, dict[str, float]]:
        """Linearised states (scaled units) and outputs (SI) at the operating point."""
        pairs = zip(self.state_names, self.state_index, strict=True)
        states = {n: float(self.x_op[i]) for n, i in pairs}
        outputs = {n: float(v) for n, v in zip(self.output_names, self.y_op, strict=True)}
        return {"states": states, "outputs": outputs}

    @property
    def is_discrete(self) -> bool:
        """Whether this is a discrete-time model (dt > 0)."""
        return self.dt > 0

    def to_ss(self) -> control.StateSpace:
        """The python-control state-space system (``dt = Ts`` or continuous)."""
        import control

        return control.ss(
            self.A,
            self.B,
            self.C,
            self.D,
            dt=self.dt if self.is_discrete else 0,
            inputs=list(self.input_names),
            outputs=list(self.output_names),
            states=list(self.state_names),
            name=self.name,
        )

    def poles(self) -> np.ndarray:
        """Eigenvalues of A (z-plane if discrete, s-plane if continuous)."""
        return np.linalg.eigvals(self.A) if self.A.size else np.zeros(0, complex)

    @property
    def max_abs_pole(self) -> float:
        """Largest |z| (discrete) or largest real part (continuous) of the poles."""
        lam = self.poles()
        if lam.size == 0:
            return 0.0
        return float(np.max(np.abs(lam)) if self.is_discrete else np.max(lam.real))

    @property
    def is_stable(self) -> bool:
        """All poles strictly inside the unit circle (left half plane if continuous)."""
        if self.is_discrete:
            return self.max_abs_pole < 1.0 - STABILITY_TOL
        return self.max_abs_pole < 0.0

    def output_index(self, name: str) -> int:
        """Row of output ``name`` in C and D."""
        try:
            return self.output_names.index(name)
        except ValueError:
            raise LinearisationError(
                f"output: unknown output {name!r} (allowed: {', '.join(self.output_names)})"
            ) from None


# ---------------------------------------------------------------------------------------------
# compiled Jacobian Functions (once per loop and frozen set)


def learning_states(loop: ClosedLoop) -> tuple[str, ...]:
    """Names of the controller learning states of ``loop`` (frozen by default)."""
    return tuple(n for n in loop.state_names if any(m in n for m in LEARNING_MARKERS))


def _frozen_names(loop: ClosedLoop, frozen: str | Sequence[str]) -> tuple[str, ...]:
    if isinstance(frozen, str):
        if frozen != "learning":
            raise LinearisationError(
                f"frozen: must be 'learning' or a sequence of state names, got {frozen!r}"
            )
        return learning_states(loop)
    names = tuple(frozen)
    for n in names:
        if n not in loop.state_names:
            raise LinearisationError(f"frozen: unknown state {n!r} of the {loop.controller.name}")
    return names


@dataclass(frozen=True, eq=False)
class _Compiled:
    """Jacobian Functions of one loop for one set of frozen states."""

    keep: np.ndarray  # indices of the linearised states in the full state
    jac: ca.Function  # (x, p, g) -> (A, Bw, C, Dw, x_next, y) at w = 0
    plant_jac: ca.Function | None  # (xps, u, p, g) -> (Ap, Bp, Cp, meas) one period, i_v held
    ctrl_jac: ca.Function | None  # (xc, meas, g) -> (Ac, Bc, Cc, Dc, Ca, Da)
    pi_jac: ca.Function | None  # (q, meas, f, g_pi) -> (Aq, Bqm, Bqf, Cq, Dqm, Dqf)
    keep_c: np.ndarray  # kept controller-state indices (within xc)
    outer_c: np.ndarray  # kept controller states of the outer law (within keep_c)
    pi_index: np.ndarray  # indices of PI_GAINS in the gain vector


_COMPILED: dict[tuple, _Compiled] = {}
_ALIVE: list[ClosedLoop] = []


def _compiled(loop: ClosedLoop, frozen: tuple[str, ...]) -> _Compiled:
    key = (id(loop), frozen)
    hit = _COMPILED.get(key)
    if hit is not None:
        return hit
    names = loop.state_names
    keep = np.array([i for i, n in enumerate(names) if n not in frozen], dtype=int)
    jac = _loop_jacobians(loop, keep)
    plant_jac = ctrl_jac = pi_jac = None
    nxp = loop.plant.nx
    keep_c = np.array([i - nxp for i in keep if nxp <= i < nxp + loop.controller.nxc], dtype=int)
    outer_c = np.zeros(0, dtype=int)
    pi_index = np.zeros(0, dtype=int)
    ctrl = loop.controller
    if ctrl.step is not None:
        plant_jac = _plant_period_jacobians(loop)
        ctrl_jac = _controller_jacobians(loop, keep_c)
        if ctrl.name != "force-tracking" and all(n in ctrl.gain_names for n in PI_GAINS):
            pi_jac, pi_index, outer_c = _pi_jacobians(ctrl, keep_c, loop.sample_time)
    comp = _Compiled(keep, jac, plant_jac, ctrl_jac, pi_jac, keep_c, outer_c, pi_index)
    _COMPILED[key] = comp
    _ALIVE.append(loop)  # keep the loop alive while its id is a cache key
    return comp


def _loop_jacobians(loop: ClosedLoop, keep: np.ndarray) -> ca.Function:
    """(x, p, g) -> A, Bw, C, Dw, x_next, y of the closed loop's period over the kept
    states, at road, reference and sensor noise 0."""
    x = ca.SX.sym("x", loop.nx)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    g = ca.SX.sym("g", loop.step.size1_in(3))
    w = ca.SX.sym("w", loop.nw)
    x_next, y = loop.step(x, w, p, g)
    xk = ca.vertcat(*[x[int(i)] for i in keep]) if keep.size else ca.SX(0, 1)
    xn_k = x_next[keep.tolist()] if keep.size else ca.SX(0, 1)
    outs = [
        ca.jacobian(xn_k, xk),
        ca.jacobian(xn_k, w),
        ca.jacobian(y, xk),
        ca.jacobian(y, w),
        xn_k,
        y,
    ]
    # road, reference and sensor noise 0
    outs = [ca.substitute(e, w, ca.SX.zeros(loop.nw)) for e in outs]
    return ca.Function(
        f"{loop.step.name()}_lin",
        [x, p, g],
        outs,
        ["x", "p", "g"],
        ["A", "Bw", "C", "Dw", "x_next", "y"],
    )


def _plant_period_jacobians(loop: ClosedLoop) -> ca.Function:
    """The "plant" the controller sees over one period, plant and sensors, i_v -> measured
    signals: (xps, u, p, g) -> Ap, Bp, Cp, meas."""
    plant = loop.plant
    nxp = plant.nx
    p = ca.SX.sym("p", len(PARAM_NAMES))
    g = ca.SX.sym("g", loop.step.size1_in(3))
    nxs = len(loop.sensors.state_names)
    ngc = len(loop.controller.gains)
    xps = ca.SX.sym("xps", nxp + nxs)
    xp, xs = xps[:nxp], xps[nxp:]
    u = ca.SX.sym("u", plant.nu)
    xp_next = _rk4(plant, xp, u, 0, 0, p, loop.sample_time, loop.n_sub)
    meas = ca.vertcat(plant.outputs(xp, ca.SX.zeros(plant.nu), 0, p), 0)
    xs_next = ca.SX(0, 1)
    if not loop.sensors.ideal:
        meas, xs_next = measure(
            meas, xs, ca.SX.zeros(loop.nw - 3), g[ngc:], loop.sensors, loop.sample_time
        )
    xps_next = ca.vertcat(xp_next, xs_next)
    return ca.Function(
        "plant_period_lin",
        [xps, u, p, g],
        [
            ca.jacobian(xps_next, xps),
            ca.jacobian(xps_next, u),
            ca.jacobian(meas, xps),
            meas,
        ],
        ["xps", "u", "p", "g"],
        ["Ap", "Bp", "Cp", "meas"],
    )


def _controller_jacobians(loop: ClosedLoop, keep_c: np.ndarray) -> ca.Function:
    """(xc, meas, g) -> Ac, Bc, Cc, Dc, Ca, Da of the controller's step over its kept
    states (valve current and force command outputs); ``g`` is the loop's gain vector."""
    ctrl = loop.controller
    g = ca.SX.sym("g", loop.step.size1_in(3))
    xc = ca.SX.sym("xc", ctrl.nxc)
    ym = ca.SX.sym("meas", len(MEAS_NAMES))
    xc_next, i_v, aux = ctrl.step(xc, ym, 0, g[: len(ctrl.gains)])
    xck = ca.vertcat(*[xc[int(i)] for i in keep_c]) if keep_c.size else ca.SX(0, 1)
    xcn = xc_next[keep_c.tolist()] if keep_c.size else ca.SX(0, 1)
    return ca.Function(
        f"{ctrl.step.name()}_lin",
        [xc, ym, g],
        [
            ca.jacobian(xcn, xck),
            ca.jacobian(xcn, ym),
            ca.jacobian(i_v, xck),
            ca.jacobian(i_v, ym),
            ca.jacobian(aux[0], xck),
            ca.jacobian(aux[0], ym),
        ],
        ["xc", "meas", "g"],
        ["Ac", "Bc", "Cc", "Dc", "Ca", "Da"],
    )


def _pi_jacobians(
    ctrl: Controller, keep_c: np.ndarray, dt: float
) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """The force loop's PI alone (for breaking the loop at the force command): its
    Jacobians, the indices of its gains in the controller's gain vector, and the kept
    controller states of the outer law."""
    pi = force_tracking(dt)
    ym = ca.SX.sym("meas", len(MEAS_NAMES))
    q = ca.SX.sym("q", 1)
    gp = ca.SX.sym("g_pi", len(pi.gains))
    f_ref = ca.SX.sym("f_ref")
    q_next, i_pi, _ = pi.step(q, ym, f_ref, gp)
    pi_jac = ca.Function(
        "pi_lin",
        [q, ym, f_ref, gp],
        [
            ca.jacobian(q_next, q),
            ca.jacobian(q_next, ym),
            ca.jacobian(q_next, f_ref),
            ca.jacobian(i_pi, q),
            ca.jacobian(i_pi, ym),
            ca.jacobian(i_pi, f_ref),
        ],
    )
    pi_index = np.array([ctrl.gain_names.index(n) for n in pi.gain_names], dtype=int)
    q_pi = ctrl.state_names.index("q_pi")
    outer_c = np.array([j for j, i in enumerate(keep_c) if i != q_pi], dtype=int)
    return pi_jac, pi_index, outer_c


# ---------------------------------------------------------------------------------------------
# operating point and linear model


def _p_vector(params: PlantParams | np.ndarray) -> np.ndarray:
    if isinstance(params, PlantParams):
        return params.to_vector()
    p = np.asarray(params, dtype=float).ravel()
    if p.size != len(PARAM_NAMES):
        raise LinearisationError(f"params: expected {len(PARAM_NAMES)} values, got {p.size}")
    return p


def _g_vector(loop: ClosedLoop, gains: dict[str, float] | np.ndarray | None) -> np.ndarray:
    if gains is None or isinstance(gains, dict):
        # sensor biases shift the operating point, not the dynamics: linearise without them
        no_bias = {n: 0.0 for n in loop.sensors.param_names if n.endswith(".bias")}
        return loop.gain_vector(gains, no_bias)
    g = np.asarray(gains, dtype=float).ravel()
    n = len(loop.gain_names)
    if g.size != n:
        raise LinearisationError(f"gains: expected {n} values for {loop.controller.name}")
    return g


def _x_vector(loop: ClosedLoop, x_op: np.ndarray | None) -> np.ndarray:
    if x_op is None:
        x = loop.initial_state(0.0)
        x[loop.plant.nx + loop.controller.nxc :] = 0.0  # sensors at rest without bias
        return x
    x = np.asarray(x_op, dtype=float).ravel()
    if x.size != loop.nx:
        raise LinearisationError(f"x_op: expected {loop.nx} states, got {x.size}")
    if not np.all(np.isfinite(x)):
        raise LinearisationError("x_op: must be finite")
    return x


def _evaluate(comp: _Compiled, x: np.ndarray, p: np.ndarray, g: np.ndarray):
    a, bw, c, dw, xn, y = (np.array(m, dtype=float) for m in comp.jac(x, p, g))
    return a, bw, c, dw, xn.ravel(), y.ravel()


def _residual(comp: _Compiled, x: np.ndarray, x_next_kept: np.ndarray) -> tuple[float, int]:
    r = np.abs(x_next_kept - x[comp.keep])
    if r.size == 0:
        return 0.0, -1
    j = int(np.argmax(r))
    return float(r[j]), int(comp.keep[j])


def equilibrium(
    loop: ClosedLoop,
    params: PlantParams | np.ndarray,
    gains: dict[str, float] | np.ndarray | None = None,
    x_guess: np.ndarray | None = None,
    frozen: str | Sequence[str] = "learning",
    tol: float = EQUILIBRIUM_TOL,
    max_iter: int = 30,
) -> np.ndarray:
    """Equilibrium of the loop over a flat road (z_r = 0) with the frozen states held.

    Newton's method on ``step(x) - x = 0`` over the linearised states, from ``x_guess``
    (default ``loop.initial_state(0)``); the frozen states keep their values in ``x_guess``.

    Returns
    -------
    numpy.ndarray
        The full closed-loop state at the equilibrium.

    Raises
    ------
    LinearisationError
        If Newton's method does not reach a residual below ``tol``.
    """
    comp = _compiled(loop, _frozen_names(loop, frozen))
    p, g = _p_vector(params), _g_vector(loop, gains)
    x = _x_vector(loop, x_guess).copy()
    r = np.inf
    for _ in range(max_iter):
        a, _, _, _, xn, _ = _evaluate(comp, x, p, g)
        r, _ = _residual(comp, x, xn)
        if r < tol:
            return x
        step = np.linalg.lstsq(a - np.eye(a.shape[0]), -(xn - x[comp.keep]), rcond=None)[0]
        x[comp.keep] = x[comp.keep] + step
    raise LinearisationError(
        f"x_op: no equilibrium of the {loop.controller.name} loop found "
        f"(residual {r:.3g} after {max_iter} Newton steps)"
    )


def linearise(
    loop: ClosedLoop,
    params: PlantParams | np.ndarray,
    gains: dict[str, float] | np.ndarray | None = None,
    x_op: np.ndarray | None = None,
    frozen: str | Sequence[str] = "learning",
    tol: float = EQUILIBRIUM_TOL,
) -> LinearModel:
    """Linearise the discrete closed loop at an equilibrium (module docstring).

    Parameters
    ----------
    loop : ClosedLoop
        From :func:`models.catalog.make_loop`.
    params : PlantParams or numpy.ndarray
        Plant parameters (or the packed vector ``p``).
    gains : dict, numpy.ndarray or None
        Controller gains by name (defaults fill in) or the packed gain vector.
    x_op : numpy.ndarray, optional
        Full closed-loop operating point; default ``loop.initial_state(0)``.
    frozen : 'learning' or sequence of str
        States held constant: the learning states (default) or the names given.
    tol : float
        Largest allowed ``||step(x_op, 0) - x_op||_inf`` over the linearised states.

    Returns
    -------
    LinearModel
        Discrete model with ``dt = Ts``, input z_r (m), outputs ``loop.output_names``.

    Raises
    ------
    LinearisationError
        If ``x_op`` is not an equilibrium (message gives the residual and the state).
    """
    names = _frozen_names(loop, frozen)
    comp = _compiled(loop, names)
    p, g, x = _p_vector(params), _g_vector(loop, gains), _x_vector(loop, x_op)
    a, bw, c, dw, xn, y = _evaluate(comp, x, p, g)
    r, worst = _residual(comp, x, xn)
    if not r < tol:
        raise LinearisationError(
            f"x_op: not an equilibrium of the {loop.controller.name} loop (residual "
            f"||step(x_op) - x_op||_inf = {r:.3g} > {tol:g}, largest in state "
            f"{loop.state_names[worst]!r})"
        )
    b_k, b_k1, d_k = bw[:, 0:1], bw[:, 1:2], dw[:, 0:1]
    return LinearModel(
        name=loop.controller.name,
        A=a,
        B=b_k + a @ b_k1,
        C=c,
        D=d_k + c @ b_k1,
        state_names=tuple(loop.state_names[i] for i in comp.keep),
        output_names=tuple(loop.output_names),
        dt=float(loop.sample_time),
        x_op=x,
        frozen=names,
        residual=r,
        B_k=b_k,
        B_k1=b_k1,
        D_k=d_k,
        state_index=tuple(int(i) for i in comp.keep),
        y_op=y,
    )


#: Outputs of :func:`continuous_passive`.
PASSIVE_OUTPUTS: tuple[str, ...] = (
    "zs",
    "zu",
    "zs_dot",
    "zu_dot",
    "zs_ddot",
    "zu_ddot",
    "susp_defl",
    "tyre_defl",
)


def continuous_passive(params: PlantParams | np.ndarray) -> LinearModel:
    """Continuous-time passive quarter car from CasADi Jacobians of ``quarter_car().rhs``.

    States ``[zs, zs_dot, zu, zu_dot]`` (m, m/s), input z_r (m) with f_a = 0, outputs
    :data:`PASSIVE_OUTPUTS` (SI units). The model is linear, so the operating point (rest)
    does not matter.
    """
    plant = quarter_car()
    p = _p_vector(params)
    x = ca.SX.sym("x", plant.nx)
    zr = ca.SX.sym("z_r")
    u0 = ca.DM.zeros(plant.nu)
    xdot = plant.rhs(x, u0, zr, p)
    yp = plant.outputs(x, u0, zr, p)
    sel = {n: yp[i] for i, n in enumerate(("zs", "zs_dot", "zu", "zu_dot", "zs_ddot", "zu_ddot"))}
    y = ca.vertcat(
        sel["zs"],
        sel["zu"],
        sel["zs_dot"],
        sel["zu_dot"],
        sel["zs_ddot"],
        sel["zu_ddot"],
        sel["zs"] - sel["zu"],
        sel["zu"] - zr,
    )
    f = ca.Function(
        "passive_ct_lin",
        [x, zr],
        [ca.jacobian(xdot, x), ca.jacobian(xdot, zr), ca.jacobian(y, x), ca.jacobian(y, zr)],
    )
    a, b, c, d = (np.array(m, dtype=float) for m in f(np.zeros(plant.nx), 0.0))
    return LinearModel(
        name="passive (continuous)",
        A=a,
        B=b,
        C=c,
        D=d,
        state_names=plant.state_names,
        output_names=PASSIVE_OUTPUTS,
        dt=0.0,
        x_op=np.zeros(plant.nx),
        B_k=b,
        B_k1=np.zeros_like(b),
        D_k=d,
        state_index=tuple(range(plant.nx)),
        y_op=np.zeros(len(PASSIVE_OUTPUTS)),
    )


# ---------------------------------------------------------------------------------------------
# eigenvalues


def s_plane(z: np.ndarray, dt: float) -> np.ndarray:
    """Equivalent s-plane poles ``log(z)/dt`` (1/s); z = 0 maps to -inf."""
    z = np.asarray(z, dtype=complex)
    with np.errstate(divide="ignore"):
        return np.where(np.abs(z) > 0, np.log(np.where(z == 0, 1, z)) / dt, -np.inf + 0j)


def eigen_table(model: LinearModel) -> pd.DataFrame:
    """Poles of ``model`` with natural frequency and damping ratio.

    Returns
    -------
    pandas.DataFrame
        One row per eigenvalue, sorted by natural frequency: ``controller``, ``z_real``,
        ``z_imag``, ``z_abs`` (z-plane; NaN for continuous models), ``s_real``, ``s_imag``
        (1/s; ``s = log(z)/Ts`` for discrete models, ``-inf`` for z = 0), ``f_n_hz``
        (|s|/2pi, Hz; inf for z = 0), ``zeta`` (-Re s/|s|; 1 for z = 0) and ``stable``
        (|z| < 1 - STABILITY_TOL, or Re s < 0).
    """
    lam = model.poles()
    if model.is_discrete:
        z = lam
        s = s_plane(z, model.dt)
        stable = np.abs(z) < 1.0 - STABILITY_TOL
    else:
        z = np.full(lam.shape, np.nan + 0j)
        s = lam
        stable = lam.real < 0
    mag = np.abs(s)
    finite = np.isfinite(s.real)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = np.where(finite & (mag > 0), -s.real / np.where(mag > 0, mag, 1), 1.0)
    df = pd.DataFrame(
        {
            "controller": model.name,
            "z_real": z.real,
            "z_imag": z.imag,
            "z_abs": np.abs(z),
            "s_real": s.real,
            "s_imag": np.where(finite, s.imag, 0.0),
            "f_n_hz": np.where(finite, mag / (2 * np.pi), np.inf),
            "zeta": zeta,
            "stable": stable,
        }
    )
    return df.sort_values(["f_n_hz", "s_imag"], kind="stable").reset_index(drop=True)


# ---------------------------------------------------------------------------------------------
# frequency responses
