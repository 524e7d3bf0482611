"""Disk-margin and damping constraints from the symbolic linearisation of the closed-loop step.

The loop transfers are those of :func:`models.linearize.loop_transfers` (force loop broken
at the valve current, outer loop broken at the force command), built from the same compiled
Jacobian Functions of the step, but called with symbolic plant parameters ``p`` and gains
``g``: the state-space matrices are CasADi expressions of (p, g), and every quantity below
has exact first derivatives with respect to the gains (CasADi AD through the Jacobians).
The operating point is the rest state ``loop.initial_state(0)`` with the learning frozen,
as in :func:`models.linearize.stability_summary`; it is an equilibrium for every gain.

Disk margin (skew 0, balanced sensitivity), the one ``control.disk_margins`` reports::

    alpha = 1/max_w |S(w) - 1/2|,   S = 1/(1 + L),   |S - 1/2| = |1 - L|/(2|1 + L|)

On a fixed log grid of ``n_freq`` frequencies (0.01 Hz to 0.999 Nyquist) the constraint
``alpha >= alpha_min`` is written, normalised to ``<= 1``, as::

    KS_w( a^2 * |1 - L|^2/(4|1 + L|^2) ) <= 1,    a = (1 + GRID_ALLOWANCE)*alpha_min

with the Kreisselmeier-Steinhauser aggregate (``rho`` = :data:`KS_RHO`), a smooth upper
bound of the maximum over the grid, at most ``log(n_freq)/rho`` above it: the constraint
implies ``alpha_grid >= alpha_min``, conservative by at most 1.4 % of alpha_min at the
defaults. Why this form and not min |1 + L|: min |1 + L| is the disk margin of skew 1 (only
gain increases and phase); skew 0 bounds simultaneous gain increases and decreases and phase
changes, and it is the margin the CLI and report already give. A grid can miss a peak
between two points, so the grid value is an upper bound of the true disk margin: the test
compares it with python-control's ``disk_margins`` on a dense grid (relative 2 %).

The disk margin of a loop says nothing unless the loop closes stably, and a frequency grid
cannot see the poles. So the second constraint is on the poles of the linearised closed
loop (the matrix ``A`` of :func:`models.linearize.linearise`): their damping ratio, with
``s = log(z)/Ts``, ``zeta = -Re(s)/|s|`` (zeta < 0 for |z| > 1, 1 for z = 0 and for real
positive poles inside the circle), ``zeta >= zeta_min`` for every pole, written as the
sector ``Re(s) + zeta_min*|s| <= 0`` normalised per pole (:func:`pole_damping`) and
aggregated::

    KS_i( 1 + (Re(u_i) + zeta_min*|u_i|)/(|u_i| + W0*Ts) ) <= 1,    u_i = log(z_i) = s_i*Ts

(exactly ``zeta_i >= zeta_min`` for each pole; the aggregate is conservative by at most
``log(n)/rho``). The damping ratio itself would not do as the constrained quantity: it is
-1 for every real pole outside the unit circle, with zero gradient, and a solver that lands
there is stuck.

CasADi has no eigenvalue decomposition of symbolic matrices, so this aggregate is a
:class:`casadi.Callback` on the numeric ``A``: numpy eigenvalues, and the exact derivative of
each simple eigenvalue from its left and right eigenvectors,
``d lambda/dA_jk = conj(w_j) v_k/(w^H v)`` (w^H A = lambda w^H), chained through
``zeta(log lambda)``; CasADi chains ``dA/dg`` by AD. zeta_min > 0 implies every pole inside
the unit circle, so a design satisfying both constraints is stable and keeps its margins.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.linearize import (
    _compiled,
    learning_states,
    loop_transfers,
    margin_grid,
)
from suspension_study.models.parameters import PARAM_NAMES

#: Sharpness of the KS aggregates over frequencies and over poles (normalised values ~ 1).
KS_RHO = 200.0
#: Default number of grid frequencies of the disk-margin constraint.
N_FREQ = 300
#: The disk-margin constraint asks for ``alpha_grid >= (1 + GRID_ALLOWANCE)*alpha_min``: the
#: grid can miss the top of a sensitivity peak (measured up to 0.19 % at the test points with
#: damping > 0.1), so that the margin refined off the grid still meets alpha_min.
GRID_ALLOWANCE = 0.01
#: Frequency scale of the damping sector term, rad/s (2 pi * 1 Hz): poles much faster than it
#: weigh by their damping ratio alone (module docstring).
W0 = 2 * np.pi
#: Eigenvalues with |z| below this are the delay poles at z = 0 (damping 1, no gradient).
ZERO_POLE = 1e-12


def ks_max(v: ca.MX, rho: float = KS_RHO) -> ca.MX:
    """Kreisselmeier-Steinhauser smooth upper bound of max(v), v a vector (any shape)."""
    v = ca.vec(v)
    m = ca.mmax(v)
    return m + ca.log(ca.sum1(ca.exp(rho * (v - m)))) / rho


def _series(a1, b1, c1, d1, a2, b2, c2, d2):
    """System 2 after system 1 (y = G2 G1 u), CasADi blocks."""
    n1, n2 = a1.shape[0], a2.shape[0]
    a = ca.blockcat([[a1, ca.MX.zeros(n1, n2)], [ca.mtimes(b2, c1), a2]])
    b = ca.vertcat(b1, ca.mtimes(b2, d1))
    c = ca.horzcat(ca.mtimes(d2, c1), c2)
    return a, b, c, ca.mtimes(d2, d1)


@dataclass(frozen=True, eq=False)
class SymbolicLoops:
    """Compiled Functions of the loop transfers and the closed-loop matrix of one loop.

    Attributes
    ----------
    names : tuple of str
        The loops (``force_loop`` and, where there is one, ``outer_loop``).
    matrices : casadi.Function
        ``(p, g) -> (A_cl, A_1, B_1, C_1, D_1, A_2, ...)``: the closed-loop state matrix of
        the linearised states and the state-space matrices of each loop transfer L (in the
        1 + L convention, as :class:`models.linearize.LoopTransfer`).
    dt : float
        Sample time, s.
    """

    names: tuple[str, ...]
    matrices: ca.Function
    dt: float

    def evaluate(self, p, g) -> tuple:
        """``(A_cl, {name: (A, B, C, D)})`` at numbers or symbols ``p``, ``g``."""
        out = self.matrices(p, g)
        loops = {n: tuple(out[1 + 4 * i : 5 + 4 * i]) for i, n in enumerate(self.names)}
        return out[0], loops


_CACHE: dict[int, SymbolicLoops] = {}
_ALIVE: list[ClosedLoop] = []


def symbolic_loops(loop: ClosedLoop) -> SymbolicLoops:
    """The loop transfers of ``loop`` as CasADi Functions of (p, g) (cached per loop).

    Raises
    ------
    ValueError
        For the passive suspension (no loop to break).
    """
    hit = _CACHE.get(id(loop))
    if hit is not None:
        return hit
    comp = _compiled(loop, learning_states(loop))
    if comp.ctrl_jac is None:
        raise ValueError(f"controller: {loop.controller.name} has no feedback loop")
    ctrl = loop.controller
    x = loop.initial_state(0.0)
    # which loops exist (and the structural checks) from the numeric construction
    names = tuple(loop_transfers(loop, np.zeros(len(PARAM_NAMES)) + 1.0, None, x))
    p = ca.MX.sym("p", len(PARAM_NAMES))
    g = ca.MX.sym("g", len(loop.gain_names))  # controller gains, then sensor parameters
    nxp, nxc, ngc = loop.plant.nx, ctrl.nxc, len(ctrl.gains)
    xc = x[nxp : nxp + nxc]
    xps = np.concatenate([x[:nxp], x[nxp + nxc :]])  # plant and sensor states
    meas = comp.plant_jac(xps, 0.0, p, g)[3]
    u_op = ctrl.step(xc, meas, 0.0, g[:ngc])[1]
    ap, bp, cp, _ = comp.plant_jac(xps, u_op, p, g)
    ac, bc, cc, dc, ca_, da = comp.ctrl_jac(xc, meas, g)
    a_cl = comp.jac(x, p, g)[0]
    n_meas = cp.shape[0]
    zero_d = ca.MX.zeros(n_meas, 1)
    outs = [a_cl]
    a, b, c, d = _series(ap, bp, cp, zero_d, ac, bc, cc, dc)
    outs += [a, b, -c, -d]
    if "outer_loop" in names:
        q_index = ctrl.state_names.index("q_pi")
        q = xc[q_index : q_index + 1]
        aq, bqm, bqf, cq, dqm, dqf = comp.pi_jac(q, meas, 0.0, g[comp.pi_index.tolist()])
        a_t = ca.blockcat(
            [[ap + ca.mtimes([bp, dqm, cp]), ca.mtimes(bp, cq)], [ca.mtimes(bqm, cp), aq]]
        )
        b_t = ca.vertcat(ca.mtimes(bp, dqf), bqf)
        c_t = ca.horzcat(cp, ca.MX.zeros(n_meas, 1))
        o = comp.outer_c.tolist()
        a_o, b_o, c_o = ac[o, o], bc[o, :], ca_[:, o]
        a, b, c, d = _series(a_t, b_t, c_t, zero_d, a_o, b_o, c_o, da)
        outs += [a, b, -c, -d]
    fun = ca.Function(f"{ctrl.step.name()}_loops", [p, g], outs)
    out = SymbolicLoops(names, fun, float(loop.sample_time))
    _CACHE[id(loop)] = out
    _ALIVE.append(loop)
    return out


def _response_function(n: int, dt: float, freq_hz: np.ndarray) -> ca.Function:
    """``(A, B, C, D) -> (Re L, Im L)`` on the grid (row vectors), real arithmetic only.

    ``L(z) = C (zI - A)^-1 B + D`` at ``z = c + j s = exp(j w dt)``: the complex system
    ``(zI - A) x = B`` is the real system ``[[cI - A, -sI], [sI, cI - A]] [xr; xi] = [B; 0]``.
    """
    a = ca.MX.sym("A", n, n)
    b = ca.MX.sym("B", n, 1)
    c = ca.MX.sym("C", 1, n)
    d = ca.MX.sym("D", 1, 1)
    cs = ca.MX.sym("cs", 2, 1)
    eye = ca.MX.eye(n)
    m = ca.blockcat([[cs[0] * eye - a, -cs[1] * eye], [cs[1] * eye, cs[0] * eye - a]])
    xri = ca.solve(m, ca.vertcat(b, ca.MX.zeros(n, 1)))
    one = ca.Function(
        "loop_response_1", [a, b, c, d, cs], [ca.mtimes(c, xri[:n]) + d, ca.mtimes(c, xri[n:])]
    )
    wt = 2 * np.pi * np.asarray(freq_hz, float) * dt
    grid = ca.DM(np.vstack([np.cos(wt), np.sin(wt)]))
    mapped = one.map(len(wt), "serial")
    re, im = mapped(a, b, c, d, grid)
    return ca.Function("loop_response", [a, b, c, d], [re, im])


def disk_terms(lt_matrices: tuple, dt: float, freq_hz: np.ndarray) -> ca.MX:
    """``|S - 1/2|^2 = |1 - L|^2/(4|1 + L|^2)`` on the grid (row vector) of one loop."""
    a, b, c, d = lt_matrices
    fr = _response_function(a.shape[0], dt, freq_hz)
    re, im = fr(a, b, c, d)
    return ((1 - re) ** 2 + im**2) / (4 * ((1 + re) ** 2 + im**2))


def disk_margin_constraint(dev2: ca.MX, alpha_min: float) -> ca.MX:
    """Normalised disk-margin constraint ``KS(alpha_min^2 |S - 1/2|^2) <= 1``."""
    return ks_max(alpha_min**2 * dev2)


def grid_disk_margin(dev2: ca.MX) -> ca.MX:
    """Disk margin on the grid, ``1/max|S - 1/2|`` (exact max, for reporting)."""
    return 1 / ca.sqrt(ca.mmax(dev2))


def pole_damping(
    a: np.ndarray, dt: float, zeta_min: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalues of ``a``, their damping ratios and sector terms with derivatives.

    With ``u = log(z) = s*dt`` (``a_u = Re u``, ``th = Im u``, ``r = |u|``) the damping ratio
    is ``zeta = -a_u/r``; ``zeta >= zeta_min`` is the sector ``a_u + zeta_min*r <= 0``, here
    as the normalised term ``c = 1 + (a_u + zeta_min*r)/(r + W0*dt)`` (``<= 1`` exactly in
    the sector). Unlike zeta, which is -1 for every real pole outside the unit circle,
    ``c`` keeps a gradient there: it grows with the pole's distance outside the circle.

    Returns
    -------
    lam, zeta, c : numpy.ndarray
        Eigenvalues (z-plane), damping ratios (1 for z = 0), sector terms (0 for z = 0).
    dzeta, dc : numpy.ndarray
        ``dzeta[i]``, ``dc[i]``: the matrices ``d zeta_i/dA`` and ``d c_i/dA`` (zero at z = 0).
    """
    a = np.asarray(a, float)
    lam, vl, vr = scipy.linalg.eig(a, left=True, right=True)
    zeta = np.ones(lam.size)
    c = np.zeros(lam.size)
    dzeta = np.zeros((lam.size, *a.shape))
    dc = np.zeros((lam.size, *a.shape))
    w0 = W0 * dt
    for i, li in enumerate(lam):
        if abs(li) < ZERO_POLE:
            continue
        u = np.log(li)
        re, th = u.real, u.imag
        r = max(abs(u), 1e-15)
        zeta[i] = -re / r
        c[i] = 1 + (re + zeta_min * r) / (r + w0)
        # d lambda/dA_jk = conj(w_j) v_k/(w^H v); du = d lambda/lambda
        du = np.outer(np.conj(vl[:, i]), vr[:, i]) / (np.vdot(vl[:, i], vr[:, i]) * li)
        z_re, z_th = -(th**2) / r**3, re * th / r**3
        dzeta[i] = np.real((z_re - 1j * z_th) * du)
        num, den = re + zeta_min * r, r + w0
        c_re = ((1 + zeta_min * re / r) * den - num * re / r) / den**2
        c_th = (zeta_min * th / r * den - num * th / r) / den**2
        dc[i] = np.real((c_re - 1j * c_th) * du)
    return lam, zeta, c, dzeta, dc


def _ks_damping(a: np.ndarray, dt: float, zeta_min: float, rho: float):
    """Value and gradient (n x n) of ``KS(c_i)`` (sector terms) and of min zeta."""
    lam, zeta, c, dzeta, dc = pole_damping(a, dt, zeta_min)
    live = np.abs(lam) >= ZERO_POLE
    if not np.any(live):
        return 0.0, np.zeros(a.shape), 1.0, np.zeros(a.shape)
    c, dc = c[live], dc[live]
    m = float(np.max(c))
    w = np.exp(rho * (c - m))
    total = float(np.sum(w))
    ks = m + np.log(total) / rho
    pi = w / total
    active = pi > 1e-16
    grad = np.tensordot(pi[active], dc[active], axes=1)
    k = int(np.argmin(zeta))
    return ks, grad, float(zeta[k]), dzeta[k]


class DampingConstraint(ca.Callback):
    """``A -> (KS of the sector terms, min zeta_i)`` with exact Jacobians.

    Parameters
    ----------
    n : int
        Size of the closed-loop matrix A.
    dt : float
        Sample time, s.
    zeta_min : float
        Smallest allowed damping ratio, ``0 <= zeta_min < 1``.
    """

    def __init__(self, name: str, n: int, dt: float, zeta_min: float, rho: float = KS_RHO):
        ca.Callback.__init__(self)
        if not 0 <= zeta_min < 1:
            raise ValueError(f"min_damping: must be in [0, 1), got {zeta_min}")
        self.n, self.dt, self.zeta_min, self.rho = n, dt, zeta_min, rho
        self._jac = None
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 2

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.n, self.n)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg):
        ks, _, zmin, _ = _ks_damping(np.array(arg[0]), self.dt, self.zeta_min, self.rho)
        return [ks, zmin]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _DampingJacobian(name, self)
        return self._jac


class _DampingJacobian(ca.Callback):
    """Jacobian of :class:`DampingConstraint`: inputs (A, ks, zmin), outputs 1 x n^2 each."""

    def __init__(self, name: str, parent: DampingConstraint):
        ca.Callback.__init__(self)
        self.parent = parent
        # second derivatives (exact-Hessian Ipopt) by finite differences of the exact gradient
        self.construct(name, {"enable_fd": True})

    def get_n_in(self) -> int:
        return 3

    def get_n_out(self) -> int:
        return 2

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        n = self.parent.n
        return ca.Sparsity.dense(n, n) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, self.parent.n**2)

    def eval(self, arg):
        p = self.parent
        _, grad, _, dz = _ks_damping(np.array(arg[0]), p.dt, p.zeta_min, p.rho)
        # CasADi's Jacobian columns follow the column-major vec(A)
        return [grad.ravel(order="F")[None, :], dz.ravel(order="F")[None, :]]


@dataclass(frozen=True, eq=False)
class MarginExpressions:
    """Margin constraints of one loop at one plant parameter set.

    Attributes
    ----------
    constraints : casadi.MX
        Normalised constraints (each ``<= 1``): one disk-margin constraint per loop (if
        ``alpha_min``), then the damping constraint (if ``zeta_min`` is not None).
    values : casadi.MX
        The quantities themselves, same order: grid disk margin of each loop, min damping.
    names : tuple of str
        ``disk_margin[force_loop]``, ``disk_margin[outer_loop]``, ``min_damping``.
    limits : tuple of float
        The lower limit of each value.
    """

    constraints: ca.MX
    values: ca.MX
    names: tuple[str, ...]
    limits: tuple[float, ...]


def margin_expressions(
    loop: ClosedLoop,
    p,
    g,
    alpha_min: float | None,
    zeta_min: float | None,
    n_freq: int = N_FREQ,
) -> MarginExpressions:
    """Disk-margin and damping constraints of ``loop`` at (p, g) (numbers or symbols).

    Parameters
    ----------
    alpha_min : float or None
        Smallest allowed disk margin (skew 0) of each loop; None: no disk-margin constraint.
    zeta_min : float or None
        Smallest allowed damping ratio of the closed-loop poles; None: no constraint.
    n_freq : int
        Grid size (log-spaced, 0.01 Hz to 0.999 of Nyquist).
    """
    sym = symbolic_loops(loop)
    a_cl, loops = sym.evaluate(p, g)
    grid = margin_grid(sym.dt, n_freq)
    cons, vals, names, lims = [], [], [], []
    if alpha_min is not None:
        for name, mats in loops.items():
            dev2 = disk_terms(mats, sym.dt, grid)
            cons.append(disk_margin_constraint(dev2, (1 + GRID_ALLOWANCE) * alpha_min))
            vals.append(grid_disk_margin(dev2))
            names.append(f"disk_margin[{name}]")
            lims.append(float(alpha_min))
    if zeta_min is not None:
        n = int(a_cl.shape[0])
        cb = _damping_callback(n, sym.dt, float(zeta_min))
        ks, zmin = cb(a_cl)
        cons.append(ks)
        vals.append(zmin)
        names.append("min_damping")
        lims.append(float(zeta_min))
    return MarginExpressions(ca.vertcat(*cons), ca.vertcat(*vals), tuple(names), tuple(lims))


_CALLBACKS: dict[tuple, DampingConstraint] = {}


def _damping_callback(n: int, dt: float, zeta_min: float) -> DampingConstraint:
    """One callback per (n, dt, zeta_min), kept alive for the Functions that call it."""
    key = (n, dt, zeta_min)
    if key not in _CALLBACKS:
        _CALLBACKS[key] = DampingConstraint(f"damping_ks_{len(_CALLBACKS)}", n, dt, zeta_min)
    return _CALLBACKS[key]
