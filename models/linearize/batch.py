"""Stability and margins of the linearised loop for many plant samples at once.

The same numbers as :func:`models.linearize.stability_summary`, sample by sample, computed
for a whole block of samples (a Monte Carlo chunk) in a few vectorised calls:

1. One CasADi Function composes every Jacobian the summary needs (the closed-loop step's
   ``A`` and ``x_next`` of :func:`models.linearize.model._compiled`, and for the active
   controllers the plant, controller and PI-loop Jacobians that
   :func:`models.linearize.loop_transfers` evaluates one after the other, the controller's
   operating-point current included), mapped over the samples and called once through
   numpy buffers.
2. ``numpy.linalg.eigvals`` on the ``(B, n, n)`` stack of closed-loop matrices gives the
   spectral radius of every sample.
3. The loop transfers are assembled on stacks (same block formulas as
   :func:`models.linearize.loop_transfers`); their frequency responses on the fixed grid
   are one ``numpy.linalg.solve`` on ``(B, F, n, n)``; the margin crossings of every sample
   are refined together by the regula falsi of :func:`models.linearize.fast_margins`, each
   sample stopping at the iteration where it would stop alone, and the disk-margin peak is
   refined for every sample at once.

No matrix is formed any other way than in the one-sample path, so the results agree with
it to rounding (tests/test_linear.py: spectral radius within 1e-9, stability flags
identical, margins within 1e-9 dB/deg on a fixed sample set).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import casadi as ca
import numpy as np
import pandas as pd

from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.linearize.margins import _SUMMARY_GRID, margin_grid
from suspension_study.models.linearize.model import (
    STABILITY_TOL,
    LinearisationError,
    _Compiled,
    _compiled,
    _x_vector,
    learning_states,
)
from suspension_study.models.simulator import call_numpy


@dataclass(frozen=True, eq=False)
class StabilitySummaries:
    """:func:`models.linearize.stability_summary` of B samples, one array per field.

    Attributes
    ----------
    stable : numpy.ndarray of bool
        All poles of the linearised loop strictly inside the unit circle.
    max_abs_pole : numpy.ndarray
        Largest pole modulus |z| (1).
    residual : numpy.ndarray
        Equilibrium residual ``||step(x_op) - x_op||_inf`` (scaled state units).
    force_gm_db, force_pm_deg, outer_gm_db, outer_pm_deg : numpy.ndarray
        Gain (dB) and phase (deg) margins of the force loop and of the outer loop.
    gain_margin_db, phase_margin_deg : numpy.ndarray
        The margin closest to 0 dB / smallest in magnitude over the loops (dB, deg).
    disk_margin : numpy.ndarray
        Smallest disk margin alpha (skew 0) over the loops (1).

    NaN where :func:`stability_summary` gives ``None`` (no loop, no crossover, or the disk
    margin not asked for).
    """

    stable: np.ndarray
    max_abs_pole: np.ndarray
    residual: np.ndarray
    force_gm_db: np.ndarray
    force_pm_deg: np.ndarray
    outer_gm_db: np.ndarray
    outer_pm_deg: np.ndarray
    gain_margin_db: np.ndarray
    phase_margin_deg: np.ndarray
    disk_margin: np.ndarray

    def __len__(self) -> int:
        return int(self.stable.size)

    def row(self, i: int) -> dict[str, float | bool | None]:
        """Sample ``i`` as the dict of :func:`stability_summary` (``None`` for NaN)."""
        out: dict[str, float | bool | None] = {"stable": bool(self.stable[i])}
        for f in fields(self)[1:]:
            v = float(getattr(self, f.name)[i])
            out[f.name] = v if np.isfinite(v) or f.name in ("max_abs_pole", "residual") else None
        return out

    def to_pandas(self) -> pd.DataFrame:
        """One row per sample, one column per attribute (units as documented above)."""
        return pd.DataFrame({f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True, eq=False)
class _BatchFunction:
    """The composed Jacobian Function of one loop and the layout of its outputs."""

    comp: _Compiled  # the Jacobians it composes (the cache key is its id)
    fn: ca.Function  # (x, p, g) -> dense matrices, see _batch_function
    names: tuple[str, ...]
    mapped: dict  # (B, g_mapped) -> mapped Function


_BATCH: dict[int, _BatchFunction] = {}


def _batch_function(loop: ClosedLoop, comp: _Compiled) -> _BatchFunction:
    """Every Jacobian of the summary of one sample, as one CasADi Function (cached)."""
    hit = _BATCH.get(id(comp))
    if hit is not None and hit.comp is comp:
        return hit
    nx = loop.nx
    x = ca.MX.sym("x", nx)
    p = ca.MX.sym("p", comp.jac.size1_in(1))
    g = ca.MX.sym("g", comp.jac.size1_in(2))
    a, _, _, _, xn, _ = comp.jac(x, p, g)
    outs: dict[str, ca.MX] = {"A": a, "x_next": xn}
    if comp.ctrl_jac is not None:
        ctrl = loop.controller
        nxp, nxc, ngc = loop.plant.nx, ctrl.nxc, len(ctrl.gains)
        xc = x[nxp : nxp + nxc]
        xps = ca.vertcat(x[:nxp], x[nxp + nxc :])
        meas = comp.plant_jac(xps, 0.0, p, g)[3]
        u_op = ctrl.step(xc, meas, 0.0, g[:ngc])[1]
        ap, bp, cp, _ = comp.plant_jac(xps, u_op, p, g)
        outs.update(Ap=ap, Bp=bp, Cp=cp)
        outs.update(
            zip(("Ac", "Bc", "Cc", "Dc", "Ca", "Da"), comp.ctrl_jac(xc, meas, g), strict=True)
        )
        if comp.pi_jac is not None:
            q = xc[ctrl.state_names.index("q_pi")]
            g_pi = ca.vertcat(*[g[int(i)] for i in comp.pi_index])
            names = ("Aq", "Bqm", "Bqf", "Cq", "Dqm", "Dqf")
            outs.update(zip(names, comp.pi_jac(q, meas, 0.0, g_pi), strict=True))
    fn = ca.Function(
        f"{comp.jac.name()}_summary",
        [x, p, g],
        [ca.densify(v) for v in outs.values()],
        ["x", "p", "g"],
        list(outs),
    )
    out = _BatchFunction(comp, fn, tuple(outs), {})
    _BATCH[id(comp)] = out
    return out


def _evaluate_batch(
    bf: _BatchFunction, x: np.ndarray, P: np.ndarray, G: np.ndarray
) -> dict[str, np.ndarray]:
    """The Jacobians of B samples as ``(B, rows, cols)`` stacks (``x`` shared)."""
    B = P.shape[0]
    g_mapped = G.ndim == 2
    key = (B, g_mapped)
    fn = bf.mapped.get(key)
    if fn is None:
        if len(bf.mapped) > 16:
            bf.mapped.clear()
        shared = [0] if g_mapped else [0, 2]
        fn = bf.mapped[key] = bf.fn.map(f"{bf.fn.name()}_map", "serial", B, shared, [])
    res = call_numpy(fn, [x, P.T, G.T if g_mapped else G])
    out = {}
    for i, name in enumerate(bf.names):
        rows, cols = bf.fn.size_out(i)
        # column-major data of the rows x (cols*B) output: sample, column, row
        out[name] = res[i].T.reshape(B, cols, rows).transpose(0, 2, 1)
    return out


def _series(a1, b1, c1, d1, a2, b2, c2, d2):
    """Stacked state space of system 2 after system 1 (:func:`margins._series`)."""
    n1, n2 = a1.shape[-1], a2.shape[-1]
    zero = np.zeros((*a1.shape[:-2], n1, n2))
    a = np.concatenate(
        [np.concatenate([a1, zero], axis=-1), np.concatenate([b2 @ c1, a2], axis=-1)], axis=-2
    )
    b = np.concatenate([b1, b2 @ d1], axis=-2)
    c = np.concatenate([d2 @ c1, c2], axis=-1)
    return a, b, c, d2 @ d1


def _loop_stacks(loop: ClosedLoop, comp: _Compiled, m: dict[str, np.ndarray]) -> dict:
    """Stacks ``(A, B, C, D)`` of the force and outer loop transfers L (negative feedback)."""
    ap, bp, cp = m["Ap"], m["Bp"], m["Cp"]
    ac, bc, cc, dc, ca_, da = (m[k] for k in ("Ac", "Bc", "Cc", "Dc", "Ca", "Da"))
    zero_d = np.zeros((*cp.shape[:-1], 1))
    a, b, c, d = _series(ap, bp, cp, zero_d, ac, bc, cc, dc)
    out = {"force_loop": (a, b, -c, -d)}
    q_index = loop.controller.state_names.index("q_pi") if comp.pi_jac is not None else -1
    if comp.pi_jac is not None and q_index in comp.keep_c:
        kept_q = int(np.flatnonzero(comp.keep_c == q_index)[0])
        o = comp.outer_c
        if np.any(ca_[:, :, kept_q] != 0) or np.any(ac[:, o, kept_q] != 0):
            raise LinearisationError(
                f"controller: the outer law of {loop.controller.name} depends on q_pi; "
                "cannot break the loop at the force command"
            )
        aq, bqm, bqf, cq, dqm, dqf = (m[k] for k in ("Aq", "Bqm", "Bqf", "Cq", "Dqm", "Dqf"))
        top = np.concatenate([ap + bp @ dqm @ cp, bp @ cq], axis=-1)
        a_t = np.concatenate([top, np.concatenate([bqm @ cp, aq], axis=-1)], axis=-2)
        b_t = np.concatenate([bp @ dqf, bqf], axis=-2)
        c_t = np.concatenate([cp, np.zeros((*cp.shape[:-1], 1))], axis=-1)
        a_o, b_o = ac[:, o][:, :, o], bc[:, o, :]
        c_o, d_o = ca_[:, :, o], da
        a, b, c, d = _series(a_t, b_t, c_t, zero_d, a_o, b_o, c_o, d_o)
        out["outer_loop"] = (a, b, -c, -d)
    return out


def _response(lt: tuple, z: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """``L(z)`` of stacked SISO loops: ``z`` is ``(B, K)`` (or ``(K,)`` for ``rows``).

    With ``rows`` (sample index per entry of a flat ``z``), entry ``k`` is the loop of
    sample ``rows[k]`` at ``z[k]``.
    """
    a, b, c, d = lt
    if rows is not None:
        a, b, c, d = a[rows], b[rows], c[rows], d[rows]
        z = z[:, None]
    n = a.shape[-1]
    m = z[:, :, None, None] * np.eye(n) - a[:, None]
    x = np.linalg.solve(m, np.broadcast_to(b[:, None], (*m.shape[:-1], 1)))
    r = (c[:, None] @ x)[..., 0, 0] + d[:, None, 0, 0]
    return r[:, 0] if rows is not None else r


#: Safety factor on the rounding estimate ``eps * cond(V) * sum|r_i / (z - lambda_i)|`` of the
#: modal sweep (measured errors reach 1.4e2 of the estimate on the Monte Carlo's loops).
_MODAL_SAFETY = 1e4


def _sweep(lt: tuple, z: np.ndarray) -> np.ndarray:
    """``L(z)`` of stacked loops on the grid ``z`` (``(F,)``), through the modal form.

    ``A = V diag(lambda) V^-1`` gives ``L(z) = sum_i r_i / (z - lambda_i) + D`` with
    ``r = (C V) * (V^-1 B)``: n operations per frequency instead of a solve. Only the
    signs of ``Im L``, ``Re L`` and ``|L| - 1`` at the grid points are taken from it (to
    bracket the crossings, which are then refined on the exact L); every point where one of
    them is within the rounding bound (``_MODAL_SAFETY`` times the estimate) of zero, and
    every sample whose eigenvectors are singular (a defective A), is evaluated by the exact
    solve instead, so the brackets are those of the solve path.
    """
    a, b, c, d = lt
    B = a.shape[0]
    try:
        lam, v = np.linalg.eig(a)
        wv = np.linalg.solve(v, b.astype(complex))[..., 0]
        cond = np.linalg.cond(v)
    except np.linalg.LinAlgError:
        return _response(lt, np.broadcast_to(z, (B, z.size)))
    terms = ((c @ v)[:, 0, :] * wv)[:, None, :] / (z[None, :, None] - lam[:, None, :])
    r = terms.sum(axis=-1) + d[:, None, 0, 0]
    with np.errstate(invalid="ignore", over="ignore"):
        bound = _MODAL_SAFETY * np.finfo(float).eps * cond[:, None] * np.abs(terms).sum(-1)
        doubt = ~np.isfinite(bound) | ~np.isfinite(r)
        doubt |= (np.abs(r.imag) <= bound) | (np.abs(r.real) <= bound)
        doubt |= np.abs(np.abs(r) - 1) <= bound
    s, k = np.nonzero(doubt)
    if s.size:
        r[s, k] = _response(lt, z[k], s)
    return r


def _refine(lt, rows, lo, hi, fun, dt: float, n_iter: int = 20) -> np.ndarray:
    """Roots of ``fun(L)`` in the brackets ``[lo, hi]`` (rad/s) of the samples ``rows``.

    :func:`models.linearize.margins._refine` for all brackets at once: the Illinois
    iteration stops for a sample at the iteration where all of its brackets have
    ``|fun| < 1e-13`` (as the one-sample call does), the others go on.
    """

    def f(w):
        return fun(_response(lt, np.exp(1j * w * dt), rows))

    f_lo, f_hi = f(lo), f(hi)
    side = np.zeros(lo.shape)
    mid = 0.5 * (lo + hi)
    active = np.ones(lo.shape, dtype=bool)
    n_rows = int(rows.max()) + 1
    for _ in range(n_iter):
        denom = f_hi - f_lo
        new = np.where(denom != 0, (lo * f_hi - hi * f_lo) / np.where(denom != 0, denom, 1), lo)
        new = np.clip(new, np.minimum(lo, hi), np.maximum(lo, hi))
        mid = np.where(active, new, mid)
        f_mid = f(mid)
        left = np.sign(f_mid) == np.sign(f_lo)
        f_hi_new = np.where(left, np.where(side == 1, 0.5 * f_hi, f_hi), f_mid)
        f_lo_new = np.where(left, f_mid, np.where(side == -1, 0.5 * f_lo, f_lo))
        lo_new, hi_new = np.where(left, mid, lo), np.where(left, hi, mid)
        f_hi, f_lo = np.where(active, f_hi_new, f_hi), np.where(active, f_lo_new, f_lo)
        lo, hi = np.where(active, lo_new, lo), np.where(active, hi_new, hi)
        side = np.where(active, np.where(left, 1, -1), side)
        open_ = np.bincount(rows, weights=active & ~(np.abs(f_mid) < 1e-13), minlength=n_rows)
        active &= open_[rows] > 0
        if not active.any():
            break
    return mid


def _pick(rows: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Per sample, the value of smallest magnitude (the first one on ties); NaN if none."""
    out = np.full(n, np.nan)
    if rows.size:
        order = np.lexsort((np.arange(rows.size), np.abs(values), rows))
        first = np.unique(rows[order], return_index=True)[1]
        out[rows[order][first]] = values[order][first]
    return out


def _margins(
    lt: tuple, grid_hz: np.ndarray, dt: float, disk: bool, modal: bool = True
) -> dict[str, np.ndarray]:
    """:func:`models.linearize.fast_margins` of stacked loops (NaN for ``None``).

    With ``modal`` the grid sweep is :func:`_sweep` (and the disk margin's grid peak is
    re-evaluated exactly), else the exact solve at every grid point.
    """
    B = lt[0].shape[0]
    w = 2 * np.pi * np.asarray(grid_hz, dtype=float)
    r = _sweep(lt, np.exp(1j * w * dt)) if modal else _response(lt, np.exp(1j * w * dt)[None])
    im = r.imag
    s, k = np.nonzero((np.sign(im[:, :-1]) != np.sign(im[:, 1:])) & (r.real[:, :-1] <= 0))
    gm = np.full(B, np.nan)
    if s.size:
        w180 = _refine(lt, s, w[k], w[k + 1], np.imag, dt)
        l180 = _response(lt, np.exp(1j * w180 * dt), s)
        keep = l180.real <= 0
        gm = _pick(s[keep], -20 * np.log10(np.abs(l180[keep])), B)
    m1 = np.abs(r) - 1
    s, k = np.nonzero(np.sign(m1[:, :-1]) != np.sign(m1[:, 1:]))
    pm = np.full(B, np.nan)
    if s.size:
        wc = _refine(lt, s, w[k], w[k + 1], lambda v: np.abs(v) - 1, dt)
        angle = np.degrees(np.angle(_response(lt, np.exp(1j * wc * dt), s)))
        pm = _pick(s, np.remainder(angle, 360.0) - 180.0, B)
    out = {"gain_margin_db": gm, "phase_margin_deg": pm, "disk_margin": np.full(B, np.nan)}
    if disk:
        dev = np.abs(1.0 / (1.0 + r) - 0.5)
        kk = np.argmax(dev, axis=1)
        at_peak = _response(lt, np.exp(1j * w[kk] * dt), np.arange(B))
        peak = np.abs(1.0 / (1.0 + at_peak) - 0.5)
        lo, hi = w[np.maximum(kk - 1, 0)], w[np.minimum(kk + 1, w.size - 1)]
        for _ in range(4):  # refine the peak between the neighbouring points, as fast_margins
            wf = np.linspace(lo, hi, 41, axis=1)
            df = np.abs(1.0 / (1.0 + _response(lt, np.exp(1j * wf * dt))) - 0.5)
            j = np.argmax(df, axis=1)
            dev_max = np.maximum(peak, df[np.arange(B), j])
            lo = wf[np.arange(B), np.maximum(j - 1, 0)]
            hi = wf[np.arange(B), np.minimum(j + 1, wf.shape[1] - 1)]
        out["disk_margin"] = 1.0 / dev_max
    return out


def stability_summaries(
    loop: ClosedLoop,
    P: np.ndarray,
    G: np.ndarray,
    x_op: np.ndarray | None = None,
    margins: bool = True,
    disk: bool = True,
) -> StabilitySummaries:
    """:func:`models.linearize.stability_summary` of ``B`` plant samples at once.

    Parameters
    ----------
    loop : ClosedLoop
    P : numpy.ndarray
        ``B x 12`` packed plant parameter vectors (SI units, :data:`PARAM_NAMES` order).
    G : numpy.ndarray
        The packed gain vector shared by every sample, or ``B x ng`` gain vectors.
    x_op : numpy.ndarray, optional
        Operating point shared by the samples (default ``loop.initial_state(0)``).
    margins : bool
        Compute the gain and phase margins (else NaN).
    disk : bool
        Compute the disk margins too (else NaN); the Monte Carlo does not report them.

    Returns
    -------
    StabilitySummaries
        Sample ``i`` equals ``stability_summary(loop, P[i], G[i])`` to rounding.

    Raises
    ------
    LinearisationError
        Bad shapes, or an outer law that depends on the PI state.
    numpy.linalg.LinAlgError
        Non-finite Jacobians (the caller falls back to one sample at a time).
    """
    P = np.atleast_2d(np.asarray(P, dtype=float))
    G = np.asarray(G, dtype=float)
    B = P.shape[0]
    if P.shape[1] != loop.step.size1_in(2):
        raise LinearisationError(f"P: expected B x {loop.step.size1_in(2)} parameter vectors")
    ng = loop.step.size1_in(3)
    if G.shape not in ((ng,), (B, ng)):
        raise LinearisationError(f"G: expected {ng} gains or B x {ng} gain vectors")
    comp = _compiled(loop, learning_states(loop))
    x = _x_vector(loop, x_op)
    m = _evaluate_batch(_batch_function(loop, comp), x, P, G)
    a = m["A"]
    resid = np.abs(m["x_next"][:, :, 0] - x[comp.keep])
    residual = resid.max(axis=1) if resid.shape[1] else np.zeros(B)
    rho = np.abs(np.linalg.eigvals(a)).max(axis=1) if a.shape[-1] else np.zeros(B)
    nan = np.full(B, np.nan)
    res = {
        "stable": rho < 1.0 - STABILITY_TOL,
        "max_abs_pole": rho,
        "residual": residual,
        **{
            k: nan.copy()
            for k in (
                "force_gm_db",
                "force_pm_deg",
                "outer_gm_db",
                "outer_pm_deg",
                "gain_margin_db",
                "phase_margin_deg",
                "disk_margin",
            )
        },
    }
    if margins and comp.ctrl_jac is not None and B:
        ts = loop.sample_time
        grid = _SUMMARY_GRID.setdefault(ts, margin_grid(ts, 600))
        per_loop = {
            key: _margins(lt, grid, ts, disk) for key, lt in _loop_stacks(loop, comp, m).items()
        }
        for key, mm in per_loop.items():
            tag = "force" if key == "force_loop" else "outer"
            res[f"{tag}_gm_db"] = mm["gain_margin_db"]
            res[f"{tag}_pm_deg"] = mm["phase_margin_deg"]
        loops = list(per_loop.values())
        res["gain_margin_db"] = _smallest([mm["gain_margin_db"] for mm in loops])
        res["phase_margin_deg"] = _smallest([mm["phase_margin_deg"] for mm in loops])
        res["disk_margin"] = np.min([mm["disk_margin"] for mm in loops], axis=0)
    return StabilitySummaries(**res)


def _smallest(values: list[np.ndarray]) -> np.ndarray:
    """Elementwise the finite value of smallest magnitude (the first on ties), else NaN."""
    v = np.stack(values)
    mag = np.where(np.isfinite(v), np.abs(v), np.inf)
    j = np.argmin(mag, axis=0)
    out = v[j, np.arange(v.shape[1])]
    return np.where(np.isfinite(mag.min(axis=0)), out, np.nan)
