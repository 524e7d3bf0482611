"""The margin and damping constraints of :mod:`models.margins_symbolic` with their gradients,
for many plants at once, in numpy.

:func:`models.margins_symbolic.margin_expressions` writes the constraints as CasADi
expressions; their Jacobian through CasADi's virtual machine costs about as much as the
tuning's rollouts (one real ``2n x 2n`` solve per frequency, plant and loop, differentiated
node by node). Here the same quantities are computed from the same matrices:

- the closed-loop matrix and the state-space matrices of each loop transfer, and their
  directional derivatives ``d/dz`` (``jtimes`` of :attr:`SymbolicLoops.matrices`, the
  function the expressions are built from), mapped over the plants in one CasADi call;
- ``L(z) = C x + D`` with ``x = (zI - A)^-1 B`` on the grid, one stacked complex
  ``numpy.linalg.solve`` for all plants and frequencies, and its derivative from the left
  solution ``y = (zI - A)^-T C^T``: ``dL = dC x + y^T (dA x + dB) + dD``;
- ``|S - 1/2|^2 = |1 - L|^2/(4|1 + L|^2)``, its KS aggregate and the aggregate's gradient
  (the softmax weights times the derivative of each term);
- the damping aggregate and its gradient by :func:`models.margins_symbolic._ks_damping`, the
  function the symbolic constraint's callback calls, chained with ``dA_cl/dz``.

Same formulas, same constants (:data:`KS_RHO`, :data:`GRID_ALLOWANCE`), same grid: the values
agree with the expressions' to rounding and the gradients with CasADi's AD of them
(tests/test_fast_nlp.py).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.linearize import margin_grid
from suspension_study.models.margins_symbolic import (
    GRID_ALLOWANCE,
    KS_RHO,
    _ks_damping,
    symbolic_loops,
)
from suspension_study.models.simulator import call_numpy


class BatchedMargins:
    """Margin constraints of ``loop`` at the plants ``P`` (rows) and their Jacobians.

    Parameters
    ----------
    loop : ClosedLoop
    P : numpy.ndarray
        Plant parameter vectors, one row per plant (the order of the constraints).
    alpha_min, zeta_min : float or None
        As :func:`models.margins_symbolic.margin_expressions`.
    n_freq : int
        Grid size.
    n_z : int
        Number of directions (decision variables) of the Jacobian.
    """

    def __init__(
        self,
        loop: ClosedLoop,
        P: np.ndarray,
        alpha_min: float | None,
        zeta_min: float | None,
        n_freq: int,
        n_z: int,
    ):
        sym = symbolic_loops(loop)
        self.P = np.atleast_2d(np.asarray(P, float))
        self.M = self.P.shape[0]
        self.dt = sym.dt
        self.alpha_min, self.zeta_min, self.n_z = alpha_min, zeta_min, int(n_z)
        self.loop_names = sym.names
        fn = sym.matrices
        p = ca.MX.sym("p", fn.size1_in(0))
        g = ca.MX.sym("g", fn.size1_in(1))
        seeds = ca.MX.sym("G", fn.size1_in(1), self.n_z)
        mats = [ca.densify(m) for m in fn(p, g)]
        self.shapes = [m.shape for m in mats]
        outs = mats + [ca.densify(ca.jtimes(ca.vec(m), g, seeds)) for m in mats]
        one = ca.Function("margin_matrices_fwd", [p, g, seeds], outs).expand()
        self.fn = one.map("margin_matrices_fwd_map", "serial", self.M, [1, 2], [])
        bare = ca.Function("margin_matrices", [p, g], mats).expand()
        self.fn0 = bare.map("margin_matrices_map", "serial", self.M, [1], [])
        wt = 2 * np.pi * margin_grid(self.dt, n_freq) * self.dt
        self.z = np.cos(wt) + 1j * np.sin(wt)
        names = [f"disk_margin[{n}]" for n in self.loop_names] if alpha_min is not None else []
        if zeta_min is not None:
            names.append("min_damping")
        self.names = tuple(names)

    def _stacks(self, g: np.ndarray, G: np.ndarray | None) -> tuple[list, list | None]:
        if G is None:
            res = call_numpy(self.fn0, [self.P.T, g])
        else:
            res = call_numpy(self.fn, [self.P.T, g, G])
        k = len(self.shapes)
        # mapped output: r x (c*M), column-major per plant
        vals = [
            v.T.reshape(self.M, c, r).transpose(0, 2, 1)
            for (r, c), v in zip(self.shapes, res[:k], strict=True)
        ]
        if G is None:
            return vals, None
        # derivative: (r*c) x (n_z*M), vec(m) column-major -> (M, n_z, r, c)
        ders = [
            d.T.reshape(self.M, self.n_z, c, r).transpose(0, 1, 3, 2)
            for (r, c), d in zip(self.shapes, res[k:], strict=True)
        ]
        return vals, ders

    def values(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Constraints and values alone (no derivatives), as :meth:`evaluate`."""
        cons, values, _ = self._evaluate(np.asarray(g, float).ravel(), None)
        return cons, values

    def evaluate(self, g: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Constraints, values and the constraints' Jacobian at gains ``g``, ``G = dg/dz``.

        Returns
        -------
        cons, values : numpy.ndarray
            Per plant (in row order of ``P``), the normalised constraints of
            :func:`models.margins_symbolic.margin_expressions` and their real values.
        jac : numpy.ndarray
            ``d cons/dz``, ``len(cons) x n_z``.
        """
        return self._evaluate(np.asarray(g, float).ravel(), np.asarray(G, float))

    def _evaluate(self, g: np.ndarray, G: np.ndarray | None):
        vals, ders = self._stacks(g, G)
        jac_too = ders is not None
        per_cons, per_vals, per_jac = [], [], []
        if self.alpha_min is not None:
            a2 = ((1 + GRID_ALLOWANCE) * self.alpha_min) ** 2
            for i in range(len(self.loop_names)):
                mats = vals[1 + 4 * i : 5 + 4 * i]
                dmats = ders[1 + 4 * i : 5 + 4 * i] if jac_too else None
                c, v, j = self._disk(a2, mats, dmats)
                per_cons.append(c)
                per_vals.append(v)
                per_jac.append(j)
        if self.zeta_min is not None:
            c = np.empty(self.M)
            v = np.empty(self.M)
            j = np.empty((self.M, self.n_z))
            for m in range(self.M):
                ks, grad, zmin, _ = _ks_damping(vals[0][m], self.dt, self.zeta_min, KS_RHO)
                c[m], v[m] = ks, zmin
                if jac_too:
                    j[m] = np.einsum("ik,jik->j", grad, ders[0][m])
            per_cons.append(c)
            per_vals.append(v)
            per_jac.append(j)
        cons = np.stack(per_cons, axis=1).ravel()  # plant-major, as the expressions
        values = np.stack(per_vals, axis=1).ravel()
        jac = np.stack(per_jac, axis=1).reshape(-1, self.n_z) if jac_too else None
        return cons, values, jac

    def _disk(self, a2: float, mats: list, dmats: list | None):
        a, b, c, d = mats
        n = a.shape[1]
        zi = self.z[None, :, None, None] * np.eye(n) - a[:, None]  # (M, F, n, n)
        x = np.linalg.solve(zi, np.broadcast_to(b[:, None], (*zi.shape[:2], n, 1)))[..., 0]
        lz = np.einsum("mi,mfi->mf", c[:, 0, :], x) + d[:, 0, 0, None]
        num = np.abs(1 - lz) ** 2
        den = np.abs(1 + lz) ** 2
        dev2 = num / (4 * den)
        h = a2 * dev2
        top = np.max(h, axis=1, keepdims=True)
        w = np.exp(KS_RHO * (h - top))
        total = np.sum(w, axis=1)
        ks = top[:, 0] + np.log(total) / KS_RHO
        value = 1 / np.sqrt(np.max(dev2, axis=1))
        if dmats is None:
            return ks, value, None
        da, db, dc, dd = dmats
        ct = np.broadcast_to(np.swapaxes(c, -1, -2)[:, None], (*x.shape, 1))
        y = np.linalg.solve(np.swapaxes(zi, -1, -2), ct)[..., 0]
        dl = (
            np.einsum("mfi,mjik,mfk->mfj", y, da, x)
            + np.einsum("mfi,mji->mfj", y, db[..., 0])
            + np.einsum("mjk,mfk->mfj", dc[:, :, 0, :], x)
            + dd[:, None, :, 0, 0]
        )
        dnum = -2 * np.real(np.conj(1 - lz)[..., None] * dl)
        dden = 2 * np.real(np.conj(1 + lz)[..., None] * dl)
        dh = a2 * (dnum * den[..., None] - num[..., None] * dden) / (4 * den[..., None] ** 2)
        jac = np.einsum("mf,mfj->mj", w / total[:, None], dh)
        return ks, value, jac
