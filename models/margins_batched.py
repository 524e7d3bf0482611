"""The margin and damping constraints of :mod:`models.margins_symbolic` with their gradients,
for many plants at once, in numpy.

:func:`models.margins_symbolic.margin_expressions` writes the constraints as CasADi
expressions; their Jacobian through CasADi's virtual machine costs about as much as the
tuning's rollouts (one real ``2n x 2n`` solve per frequency, plant and loop, differentiated
node by node). Here the same quantities are computed from the same matrices:

- the closed-loop matrix and the state-space matrices of each loop transfer
  (:attr:`SymbolicLoops.matrices`, the function the expressions are built from, as SX),
  mapped over the plants in one CasADi call;
- ``L(z) = C x + D`` with ``x = (zI - A)^-1 B`` on the grid, for all plants and frequencies
  at once (modal form where the eigenvectors are well conditioned, else a stacked complex
  solve), and its derivative from the left solution ``y = (zI - A)^-T C^T``:
  ``dL = dC x + y^T (dA x + dB) + dD``;
- ``|S - 1/2|^2 = |1 - L|^2/(4|1 + L|^2)``, its KS aggregate and the aggregate's gradient
  (the softmax weights times the derivative of each term);
- the damping aggregate and its gradient by the formulas of
  :func:`models.margins_symbolic._ks_damping` (the function the symbolic constraint's
  callback calls), on the stack of every plant's closed-loop matrix;
- the gradients with respect to the matrices chained to the gains by one reverse sweep of
  the matrices' Function per constraint (CasADi's reverse mode, mapped over the plants),
  then ``dg/dz``.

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
    W0,
    ZERO_POLE,
    symbolic_loops,
)
from suspension_study.models.simulator import call_numpy

#: Largest condition number of the eigenvector matrix for which the loop responses are
#: computed in modal form (:meth:`BatchedMargins._solves`); its rounding error, about
#: ``cond * eps`` = 2e-10 of the response, is below the 1e-9 the gradients are held to.
MODAL_COND = 1e6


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
        fn = sym.matrices.expand()
        p = ca.SX.sym("p", fn.size1_in(0))
        g = ca.SX.sym("g", fn.size1_in(1))
        mats = [ca.densify(m) for m in fn(p, g)]
        self.shapes = [m.shape for m in mats]
        self.offsets = np.cumsum([0] + [r * c for r, c in self.shapes])
        flat = ca.vertcat(*[ca.vec(m) for m in mats])
        names = [f"disk_margin[{n}]" for n in self.loop_names] if alpha_min is not None else []
        if zeta_min is not None:
            names.append("min_damping")
        self.names = tuple(names)
        bare = ca.Function("margin_matrices", [p, g], mats)
        self.fn0 = bare.map("margin_matrices_map", "serial", self.M, [1], [])
        # reverse mode: the gradient of every constraint with respect to the matrices is
        # formed in numpy (below); one adjoint sweep per constraint gives d/dg (about half
        # the instructions of n_z forward directions)
        seeds = ca.SX.sym("W", flat.numel(), len(self.names))
        rev = ca.Function("margin_matrices_rev", [p, g, seeds], [ca.jtimes(flat, g, seeds, True)])
        self.rev = rev.map("margin_matrices_rev_map", "serial", self.M, [1], [])
        wt = 2 * np.pi * margin_grid(self.dt, n_freq) * self.dt
        self.z = np.cos(wt) + 1j * np.sin(wt)
        self._cache: tuple[bytes, list] | None = None

    def _stacks(self, g: np.ndarray) -> list:
        """The matrices at every plant, ``(M, rows, cols)`` each (the last call's cached)."""
        key = g.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        res = call_numpy(self.fn0, [self.P.T, g])
        # mapped output: r x (c*M), column-major per plant
        vals = [
            v.T.reshape(self.M, c, r).transpose(0, 2, 1)
            for (r, c), v in zip(self.shapes, res, strict=True)
        ]
        self._cache = (key, vals)
        return vals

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

    def _seed(self, out: int, grad: np.ndarray, seeds: np.ndarray, k: int) -> None:
        """Put ``grad`` (M, rows, cols), d constraint k / d matrix ``out``, into the seeds."""
        r, c = self.shapes[out]
        lo = self.offsets[out]
        seeds[:, lo : lo + r * c, k] = np.swapaxes(grad, 1, 2).reshape(self.M, r * c)

    def _evaluate(self, g: np.ndarray, G: np.ndarray | None):
        vals = self._stacks(g)
        jac_too = G is not None
        seeds = np.zeros((self.M, int(self.offsets[-1]), len(self.names))) if jac_too else None
        per_cons, per_vals = [], []
        k = 0
        if self.alpha_min is not None:
            a2 = ((1 + GRID_ALLOWANCE) * self.alpha_min) ** 2
            for i in range(len(self.loop_names)):
                c, v, adj = self._disk(a2, vals[1 + 4 * i : 5 + 4 * i], jac_too)
                per_cons.append(c)
                per_vals.append(v)
                if jac_too:
                    for j, grad in enumerate(adj):
                        self._seed(1 + 4 * i + j, grad, seeds, k)
                k += 1
        if self.zeta_min is not None:
            c, v, grad = self._damping(vals[0], jac_too)
            per_cons.append(c)
            per_vals.append(v)
            if jac_too:
                self._seed(0, grad, seeds, k)
        cons = np.stack(per_cons, axis=1).ravel()  # plant-major, as the expressions
        values = np.stack(per_vals, axis=1).ravel()
        if not jac_too:
            return cons, values, None
        # seeds: per plant (n_flat x n_cons), column-major data of the mapped input
        w_in = np.swapaxes(seeds, 1, 2).reshape(self.M * len(self.names), -1).T
        dg = call_numpy(self.rev, [self.P.T, g, w_in])[0]  # n_g x (n_cons * M)
        jac = dg.T @ G  # rows: plant-major, constraint within
        return cons, values, jac

    def _damping(self, a: np.ndarray, grad_too: bool):
        """:func:`models.margins_symbolic._ks_damping` of every plant at once and its
        gradient with respect to ``A`` (left eigenvectors: the rows of ``V^-1``)."""
        lam, vr = np.linalg.eig(a)
        live = np.abs(lam) >= ZERO_POLE
        u = np.log(np.where(live, lam, 1.0))
        re, th = u.real, u.imag
        r = np.maximum(np.abs(u), 1e-15)
        zm, w0 = self.zeta_min, W0 * self.dt
        zeta = np.where(live, -re / r, 1.0)
        c = np.where(live, 1 + (re + zm * r) / (r + w0), -np.inf)
        top = np.max(c, axis=1, keepdims=True)
        any_live = np.any(live, axis=1)
        top = np.where(any_live[:, None], top, 0.0)
        wts = np.where(live, np.exp(KS_RHO * (c - top)), 0.0)
        total = np.sum(wts, axis=1)
        ks = np.where(any_live, top[:, 0] + np.log(np.where(any_live, total, 1.0)) / KS_RHO, 0.0)
        zmin = np.min(zeta, axis=1)
        if not grad_too:
            return ks, zmin, None
        pi = wts / np.where(any_live, total, 1.0)[:, None]
        pi = np.where(pi > 1e-16, pi, 0.0)
        num, den = re + zm * r, r + w0
        c_re = ((1 + zm * re / r) * den - num * re / r) / den**2
        c_th = (zm * th / r * den - num * th / r) / den**2
        vinv = np.linalg.inv(vr)
        # d lambda_i/dA_ab = vinv[i, a] v[b, i]; du = d lambda/lambda; dc = Re((c_re - j c_th) du)
        coef = pi * (c_re - 1j * c_th) / np.where(live, lam, 1.0)
        grad = np.real(np.einsum("mi,mia,mbi->mab", coef, vinv, vr))
        return ks, zmin, grad

    def _solves(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, grad: bool):
        """``L = c x + d`` on the grid, and (``grad``) ``x = (zI - A)^-1 b`` and
        ``y = (zI - A)^-T c^T``.

        Modal form ``(zI - A)^-1 = V diag(1/(z - lambda)) V^-1`` (``n`` to ``n^2`` operations
        per frequency instead of a factorisation) where the eigenvectors are well
        conditioned, ``cond(V) <= MODAL_COND`` (rounding error about ``cond(V) * eps`` of the
        response); a stacked complex solve for the other plants.
        """
        lam, v = np.linalg.eig(a)
        vinv = np.linalg.inv(v)
        cond = np.linalg.norm(v, axis=(1, 2)) * np.linalg.norm(vinv, axis=(1, 2))
        q = 1.0 / (self.z[None, :, None] - lam[:, None, :])  # (M, F, n)
        bt = np.matmul(vinv, b)[..., 0]  # V^-1 b
        ct = np.matmul(c, v)[:, 0, :]  # c V
        lz = np.matmul(q, (ct * bt)[..., None])[..., 0] + d[:, 0, 0, None]
        x = y = None
        if grad:
            x = np.matmul(q * bt[:, None, :], np.swapaxes(v, 1, 2))
            y = np.matmul(q * ct[:, None, :], vinv)
        bad = np.flatnonzero(~(cond <= MODAL_COND))
        if bad.size:
            n = a.shape[1]
            zi = self.z[None, :, None, None] * np.eye(n) - a[bad, None]
            xb = np.linalg.solve(zi, np.broadcast_to(b[bad, None], (*zi.shape[:2], n, 1)))[..., 0]
            lz[bad] = np.einsum("mi,mfi->mf", c[bad, 0, :], xb) + d[bad, 0, 0, None]
            if grad:
                x[bad] = xb
                cb = np.broadcast_to(np.swapaxes(c[bad], -1, -2)[:, None], (*zi.shape[:3], 1))
                y[bad] = np.linalg.solve(np.swapaxes(zi, -1, -2), cb)[..., 0]
        return lz, x, y

    def _disk(self, a2: float, mats: list, grad_too: bool):
        """KS constraint, grid disk margin and (``grad_too``) the constraint's gradient with
        respect to ``(A, B, C, D)`` of every plant."""
        a, b, c, d = mats
        lz, x, y = self._solves(a, b, c, d, grad_too)
        num = np.abs(1 - lz) ** 2
        den = np.abs(1 + lz) ** 2
        dev2 = num / (4 * den)
        h = a2 * dev2
        top = np.max(h, axis=1, keepdims=True)
        w = np.exp(KS_RHO * (h - top))
        total = np.sum(w, axis=1)
        ks = top[:, 0] + np.log(total) / KS_RHO
        value = 1 / np.sqrt(np.max(dev2, axis=1))
        if not grad_too:
            return ks, value, None
        # dh = Re(kappa dL) (from d|1 -+ L|^2 = -+2 Re(conj(1 -+ L) dL)); the KS gradient is
        # Re(sum_f pi_f kappa_f dL_f) with dL = y^T dA x + y^T dB + dC x + dD: summed over
        # the grid, the gradients with respect to A, B, C, D
        kappa = a2 * (-2 * np.conj(1 - lz) * den - 2 * num * np.conj(1 + lz)) / (4 * den**2)
        om = (w / total[:, None]) * kappa
        wa = np.real(np.matmul(np.swapaxes(om[..., None] * y, 1, 2), x))  # (M, n, n)
        wb = np.real(np.einsum("mf,mfi->mi", om, y))[:, :, None]
        wc = np.real(np.einsum("mf,mfk->mk", om, x))[:, None, :]
        wd = np.real(np.sum(om, axis=1))[:, None, None]
        return ks, value, (wa, wb, wc, wd)
