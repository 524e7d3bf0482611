"""Loop transfers broken at the valve current and at the force command; their margins."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.linearize.frequency import _check_freq
from suspension_study.models.linearize.model import (
    STABILITY_TOL,
    LinearisationError,
    _compiled,
    _evaluate,
    _frozen_names,
    _g_vector,
    _p_vector,
    _residual,
    _x_vector,
    learning_states,
)
from suspension_study.models.parameters import PlantParams

if TYPE_CHECKING:
    import control  # imported where used: it takes over a second


@dataclass(frozen=True, eq=False)
class LoopTransfer:
    """A SISO loop transfer ``L`` (discrete, negative-feedback convention 1 + L).

    Attributes
    ----------
    name : str
        ``force_loop`` or ``outer_loop``.
    broken_at : str
        Signal at which the loop is opened.
    A, B, C, D : numpy.ndarray
        State-space matrices of L.
    dt : float
        Sample time, s.
    """

    name: str
    broken_at: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float

    def to_ss(self) -> control.StateSpace:
        """python-control system of L."""
        import control

        return control.ss(self.A, self.B, self.C, self.D, dt=self.dt, name=self.name)

    def response(self, omega: np.ndarray) -> np.ndarray:
        """``L(exp(j w dt))`` at angular frequencies ``omega`` (rad/s), numpy only."""
        z = np.exp(1j * np.asarray(omega) * self.dt)
        n = self.A.shape[0]
        m = z[:, None, None] * np.eye(n) - self.A
        x = np.linalg.solve(m, np.broadcast_to(self.B, (z.size, n, 1)))
        return (self.C @ x)[:, 0, 0] + self.D[0, 0]

    def closed_loop_poles(self) -> np.ndarray:
        """Poles of the loop closed with unit negative feedback, A - B C / (1 + D)."""
        return np.linalg.eigvals(self.A - self.B @ self.C / (1.0 + self.D[0, 0]))


def _series(a1, b1, c1, d1, a2, b2, c2, d2):
    """State space of system 2 after system 1 (y = G2 G1 u)."""
    n1, n2 = a1.shape[0], a2.shape[0]
    a = np.block([[a1, np.zeros((n1, n2))], [b2 @ c1, a2]])
    b = np.vstack([b1, b2 @ d1])
    c = np.hstack([d2 @ c1, c2])
    d = d2 @ d1
    return a, b, c, d


def loop_transfers(
    loop: ClosedLoop,
    params: PlantParams | np.ndarray,
    gains: dict[str, float] | np.ndarray | None = None,
    x_op: np.ndarray | None = None,
    frozen: str | Sequence[str] = "learning",
) -> dict[str, LoopTransfer]:
    """The force loop and (where there is one) the outer loop of ``loop`` (module docstring).

    ``x_op`` is not checked to be an equilibrium here (:func:`linearise` does that).

    Returns
    -------
    dict
        ``{'force_loop': LoopTransfer, 'outer_loop': LoopTransfer}``; empty for the passive
        suspension, without ``outer_loop`` for the bare force loop.
    """
    comp = _compiled(loop, _frozen_names(loop, frozen))
    if comp.ctrl_jac is None:
        return {}
    p, g, x = _p_vector(params), _g_vector(loop, gains), _x_vector(loop, x_op)
    nxp, nxc, ngc = loop.plant.nx, loop.controller.nxc, len(loop.controller.gains)
    xc = x[nxp : nxp + nxc]
    xps = np.concatenate([x[:nxp], x[nxp + nxc :]])  # plant and sensor states
    meas = np.array(comp.plant_jac(xps, 0.0, p, g)[3], dtype=float).ravel()
    u_op = np.array(loop.controller.step(xc, meas, 0.0, g[:ngc])[1], dtype=float).ravel()
    ap, bp, cp, _ = (np.array(m, dtype=float) for m in comp.plant_jac(xps, u_op, p, g))
    ac, bc, cc, dc, ca_, da = (np.array(m, dtype=float) for m in comp.ctrl_jac(xc, meas, g))
    ts = loop.sample_time
    zero_d = np.zeros((cp.shape[0], 1))
    # force loop: P (i_v -> meas), K (meas -> i_v), L = -K P
    a, b, c, d = _series(ap, bp, cp, zero_d, ac, bc, cc, dc)
    out = {"force_loop": LoopTransfer("force_loop", "valve current i_v", a, b, -c, -d, ts)}
    q_index = loop.controller.state_names.index("q_pi") if comp.pi_jac is not None else -1
    if comp.pi_jac is not None and q_index in comp.keep_c:
        kept_q = int(np.flatnonzero(comp.keep_c == q_index)[0])
        o = comp.outer_c
        if np.any(ca_[:, kept_q] != 0) or np.any(ac[np.ix_(o, [kept_q])] != 0):
            raise LinearisationError(
                f"controller: the outer law of {loop.controller.name} depends on q_pi; "
                "cannot break the loop at the force command"
            )
        q = np.array([xc[q_index]])
        aq, bqm, bqf, cq, dqm, dqf = (
            np.array(m, dtype=float) for m in comp.pi_jac(q, meas, 0.0, g[comp.pi_index])
        )
        # inner system T: force command -> meas (plant closed by the PI force loop)
        a_t = np.block([[ap + bp @ dqm @ cp, bp @ cq], [bqm @ cp, aq]])
        b_t = np.vstack([bp @ dqf, bqf])
        c_t = np.hstack([cp, np.zeros((cp.shape[0], 1))])
        # outer law O: meas -> force command
        a_o, b_o = ac[np.ix_(o, o)], bc[o, :]
        c_o, d_o = ca_[:, o], da
        a, b, c, d = _series(a_t, b_t, c_t, np.zeros((cp.shape[0], 1)), a_o, b_o, c_o, d_o)
        out["outer_loop"] = LoopTransfer("outer_loop", "force command", a, b, -c, -d, ts)
    return out


def margin_grid(dt: float, n: int = 2000, f_min: float = 1e-2) -> np.ndarray:
    """Log-spaced frequency grid (Hz) from ``f_min`` to 0.999 of Nyquist for margins."""
    return np.logspace(np.log10(f_min), np.log10(0.999 * 0.5 / dt), n)


def _none_if_inf(v: float) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def _pole_counts(a: np.ndarray) -> tuple[int, int]:
    """Numbers of poles outside the unit circle and on it (within STABILITY_TOL)."""
    r = np.abs(np.linalg.eigvals(a)) if a.size else np.zeros(0)
    return int(np.sum(r > 1.0 + STABILITY_TOL)), int(np.sum(np.abs(r - 1.0) <= STABILITY_TOL))


def margins_of(lt: LoopTransfer, freq_hz: np.ndarray, disk: bool = True) -> dict:
    """Classical (and disk) margins of one loop transfer on the grid ``freq_hz`` (Hz).

    python-control's ``stability_margins`` on the frequency response of L at ``freq_hz``
    (its FRD method: crossings refined on an interpolation of the data), and
    ``disk_margins`` (skew 0, balanced sensitivity) on the same grid.

    Returns
    -------
    dict
        ``broken_at``; ``gain_margin`` (ratio) and ``gain_margin_db`` at
        ``phase_crossover_hz`` (the crossing of the negative real axis whose margin is
        closest to 0 dB); ``phase_margin_deg`` at ``gain_crossover_hz`` (the |L| = 1
        crossing with the smallest |margin|); ``stability_margin`` (min |1 + L|) at
        ``stability_margin_hz``; ``open_loop_unstable_poles`` and
        ``open_loop_integrators`` (poles of L outside / on the unit circle);
        ``closed_loop_stable`` (poles of the loop closed with 1 + L); with ``disk``:
        ``disk_margin`` (alpha), ``disk_gain_margin_db``, ``disk_phase_margin_deg``.
        ``None`` means no such crossover on the grid (infinite margin).
    """
    import control

    omega = 2 * np.pi * np.asarray(freq_hz, dtype=float)
    resp = lt.response(omega)
    mag = np.abs(resp)
    phase = np.degrees(np.unwrap(np.angle(resp)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, sm, wpc, wgc, wms = control.stability_margins((mag, phase, omega))
    gm, pm = float(gm), float(pm)
    n_unstable, n_int = _pole_counts(lt.A)
    cl = np.abs(lt.closed_loop_poles())
    out = {
        "broken_at": lt.broken_at,
        "gain_margin": _none_if_inf(gm),
        "gain_margin_db": _none_if_inf(20 * np.log10(gm)) if gm > 0 else None,
        "phase_crossover_hz": _none_if_inf(wpc / (2 * np.pi)) if np.isfinite(gm) else None,
        "phase_margin_deg": _none_if_inf(pm),
        "gain_crossover_hz": _none_if_inf(wgc / (2 * np.pi)) if np.isfinite(pm) else None,
        "stability_margin": _none_if_inf(sm),
        "stability_margin_hz": _none_if_inf(wms / (2 * np.pi)) if np.isfinite(sm) else None,
        "open_loop_unstable_poles": n_unstable,
        "open_loop_integrators": n_int,
        "closed_loop_stable": bool(np.all(cl < 1.0 - STABILITY_TOL)),
    }
    if disk:
        dm, dgm, dpm = control.disk_margins(lt.to_ss(), omega, skew=0.0)
        out["disk_margin"] = float(dm)
        out["disk_gain_margin_db"] = _none_if_inf(dgm)
        out["disk_phase_margin_deg"] = _none_if_inf(dpm)
    return out


def _refine(lt: LoopTransfer, lo: np.ndarray, hi: np.ndarray, fun, n_iter: int = 20):
    """Roots of ``fun(L(w))`` in the brackets [lo, hi] (rad/s), vectorised Illinois method."""
    f_lo, f_hi = fun(lt.response(lo)), fun(lt.response(hi))
    side = np.zeros(lo.shape)
    mid = 0.5 * (lo + hi)
    for _ in range(n_iter):
        denom = f_hi - f_lo
        mid = np.where(denom != 0, (lo * f_hi - hi * f_lo) / np.where(denom != 0, denom, 1), lo)
        mid = np.clip(mid, np.minimum(lo, hi), np.maximum(lo, hi))
        f_mid = fun(lt.response(mid))
        left = np.sign(f_mid) == np.sign(f_lo)
        # Illinois: halve the retained end's value when the same end is kept twice
        f_hi = np.where(left, np.where(side == 1, 0.5 * f_hi, f_hi), f_mid)
        f_lo = np.where(left, f_mid, np.where(side == -1, 0.5 * f_lo, f_lo))
        lo, hi = np.where(left, mid, lo), np.where(left, hi, mid)
        side = np.where(left, 1, -1)
        if np.all(np.abs(f_mid) < 1e-13):
            break
    return mid


def fast_margins(lt: LoopTransfer, freq_hz: np.ndarray) -> dict[str, float | None]:
    """Gain and phase margin and disk margin of L, numpy only (for many calls).

    Same definitions and selection as python-control's ``stability_margins`` (the gain
    margin closest to 0 dB, the phase margin smallest in magnitude), with the crossings
    bracketed on ``freq_hz`` and refined by regula falsi on the exact L; the disk margin
    (skew 0) is ``1/max|S - 1/2|`` as in ``control.disk_margins``, with the peak refined
    between the neighbouring grid points.

    Returns
    -------
    dict
        ``gain_margin_db``, ``phase_margin_deg``, ``disk_margin``; ``None`` for no crossover.
    """
    w = 2 * np.pi * np.asarray(freq_hz, dtype=float)
    r = lt.response(w)
    out: dict[str, float | None] = {"gain_margin_db": None, "phase_margin_deg": None}
    im = r.imag
    idx = np.flatnonzero((np.sign(im[:-1]) != np.sign(im[1:])) & (r.real[:-1] <= 0))
    if idx.size:
        w180 = _refine(lt, w[idx], w[idx + 1], np.imag)
        l180 = lt.response(w180)
        l180 = l180[l180.real <= 0]
        if l180.size:
            gm_db = -20 * np.log10(np.abs(l180))
            out["gain_margin_db"] = float(gm_db[np.argmin(np.abs(gm_db))])
    m1 = np.abs(r) - 1
    idx = np.flatnonzero(np.sign(m1[:-1]) != np.sign(m1[1:]))
    if idx.size:
        wc = _refine(lt, w[idx], w[idx + 1], lambda v: np.abs(v) - 1)
        pm = np.remainder(np.degrees(np.angle(lt.response(wc))), 360.0) - 180.0
        out["phase_margin_deg"] = float(pm[np.argmin(np.abs(pm))])
    dev = np.abs(1.0 / (1.0 + r) - 0.5)
    k = int(np.argmax(dev))
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, w.size - 1)]
    for _ in range(4):  # refine the peak of |S - 1/2| between the neighbouring grid points
        wf = np.linspace(lo, hi, 41)
        df = np.abs(1.0 / (1.0 + lt.response(wf)) - 0.5)
        j = int(np.argmax(df))
        lo, hi = wf[max(j - 1, 0)], wf[min(j + 1, wf.size - 1)]
        dev_max = max(float(dev[k]), float(df[j]))
    out["disk_margin"] = float(1.0 / dev_max)
    return out


def loop_margins(
    loop: ClosedLoop,
    params: PlantParams | np.ndarray,
    gains: dict[str, float] | np.ndarray | None = None,
    x_op: np.ndarray | None = None,
    frozen: str | Sequence[str] = "learning",
    freq_hz: np.ndarray | None = None,
    disk: bool = True,
) -> dict[str, dict]:
    """Margins of the force loop and of the outer loop (see :func:`margins_of`).

    Parameters
    ----------
    freq_hz : numpy.ndarray, optional
        Grid the margins are searched on (default :func:`margin_grid`, 0.01 Hz to Nyquist).

    Returns
    -------
    dict
        ``{'force_loop': {...}, 'outer_loop': {...}}`` (empty for the passive suspension).
    """
    grid = margin_grid(loop.sample_time) if freq_hz is None else np.asarray(freq_hz, float)
    _check_freq(grid, loop.sample_time)
    transfers = loop_transfers(loop, params, gains, x_op, frozen)
    return {k: margins_of(v, grid, disk) for k, v in transfers.items()}


_SUMMARY_GRID: dict[float, np.ndarray] = {}


def stability_summary(
    loop: ClosedLoop,
    p_vector: np.ndarray,
    g_vector: np.ndarray,
    x_op: np.ndarray | None = None,
    margins: bool = True,
) -> dict[str, float | bool | None]:
    """Stability and margins of the linearised loop, cheap enough to call per sample.

    The Jacobian Functions are compiled once per loop (cached); a call evaluates them and
    computes eigenvalues, and with ``margins`` the loop frequency responses on a fixed grid
    of 600 frequencies (0.01 Hz to Nyquist).

    Parameters
    ----------
    loop : ClosedLoop
    p_vector, g_vector : numpy.ndarray
        Packed plant parameters and gains.
    x_op : numpy.ndarray, optional
        Operating point (default ``loop.initial_state(0)``); not checked here, see
        ``residual``.

    Returns
    -------
    dict
        ``stable`` (bool), ``max_abs_pole`` (largest |z|), ``residual`` (equilibrium
        residual), ``force_gm_db``, ``force_pm_deg``, ``outer_gm_db``, ``outer_pm_deg``, and
        ``gain_margin_db``, ``phase_margin_deg``, ``disk_margin``: the smallest over the
        loops. Margins are ``None`` where there is no loop or no crossover (infinite).
    """
    comp = _compiled(loop, learning_states(loop))
    x = _x_vector(loop, x_op)
    a, _, _, _, xn, _ = _evaluate(comp, x, np.asarray(p_vector, float), np.asarray(g_vector))
    r, _ = _residual(comp, x, xn)
    lam = np.abs(np.linalg.eigvals(a)) if a.size else np.zeros(1)
    out: dict[str, float | bool | None] = {
        "stable": bool(np.max(lam) < 1.0 - STABILITY_TOL),
        "max_abs_pole": float(np.max(lam)),
        "residual": r,
        "force_gm_db": None,
        "force_pm_deg": None,
        "outer_gm_db": None,
        "outer_pm_deg": None,
        "gain_margin_db": None,
        "phase_margin_deg": None,
        "disk_margin": None,
    }
    if not margins or comp.ctrl_jac is None:
        return out
    ts = loop.sample_time
    grid = _SUMMARY_GRID.setdefault(ts, margin_grid(ts, 600))
    transfers = loop_transfers(loop, p_vector, g_vector, x)
    gms, pms, dms = [], [], []
    for key, lt in transfers.items():
        tag = "force" if key == "force_loop" else "outer"
        m = fast_margins(lt, grid)
        out[f"{tag}_gm_db"] = m["gain_margin_db"]
        out[f"{tag}_pm_deg"] = m["phase_margin_deg"]
        gms.append(m["gain_margin_db"])
        pms.append(m["phase_margin_deg"])
        dms.append(m["disk_margin"])
    finite_gm = [v for v in gms if v is not None]
    finite_pm = [v for v in pms if v is not None]
    out["gain_margin_db"] = min(finite_gm, key=abs) if finite_gm else None
    out["phase_margin_deg"] = min(finite_pm, key=abs) if finite_pm else None
    out["disk_margin"] = min(dms)
    return out
