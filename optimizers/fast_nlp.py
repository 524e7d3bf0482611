"""The tuning NLP evaluated through the batched kernel: values and exact first derivatives.

:func:`optimizers.problem.build_nlp` poses the NLP as CasADi expressions: each
:class:`RolloutBlock` is a rollout followed by ``post(Y_rows)``, then come the margin and
damping constraints. Ipopt's derivatives through those expressions run CasADi's forward mode
through ``mapaccum`` (a JIT compile of the derivative code, then about 1 s per iteration).
:class:`FastNlp` computes the same numbers from the same Functions:

- every block's rollout and its directional derivatives along ``dg/dz`` in the lanes of the
  Monte Carlo's kernel (:class:`models.batched_sensitivity.SensitivityRollout`, one lane per
  scenario and plant, the directions split over free lanes), all blocks of one length in one
  call;
- the chain rule through each block's ``post`` by CasADi's forward mode of ``post``
  (``post.forward(n_z)``, a cheap Function of the output rows);
- the margin constraints at all margin plants by :class:`models.margins_batched.BatchedMargins`.

:func:`fast_functions` wraps it as CasADi Callbacks with exact Jacobians, which
:func:`optimizers.ipopt.solve` hands to Ipopt in place of the expressions.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from suspension_study.models.batched_rollout import BatchedRollout, KernelError, kernel_source
from suspension_study.models.batched_sensitivity import (
    EXACT_FLAGS,
    SEGMENT,
    SENS_LANES,
    lane_plan,
    sensitivity_rollout,
)
from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.margins_batched import BatchedMargins
from suspension_study.models.simulator import call_numpy, compiler_available
from suspension_study.optimizers.problem import NlpParts, TuningProblem


class FastPathUnavailable(RuntimeError):
    """The fast evaluator cannot be built for this NLP (the caller uses CasADi's path)."""


@dataclass(frozen=True)
class Evaluation:
    """Values (and, with ``jacobian``, first derivatives) of the NLP at one scaled point."""

    cost: float
    constraints: np.ndarray
    scenario_costs: np.ndarray
    values: np.ndarray
    cost_grad: np.ndarray | None = None
    constraints_jac: np.ndarray | None = None


_PRIMAL: dict[tuple, tuple[ca.Function, BatchedRollout]] = {}


def _exact_rollout(step: ca.Function, n: int) -> BatchedRollout:
    """The bare step's kernel with the sensitivity kernel's arithmetic (cached)."""
    key = (id(step), int(n))
    hit = _PRIMAL.get(key)
    if hit is not None and hit[0] is step:
        return hit[1]
    out = BatchedRollout(
        source=kernel_source(step, SENS_LANES, reciprocals=False, libmvec=False, segment=SEGMENT),
        nx=step.nnz_in(0),
        ny=step.nnz_out(1),
        n_p=step.nnz_in(2),
        n_g=step.nnz_in(3),
        n_steps=int(n),
        lanes=SENS_LANES,
        flags=EXACT_FLAGS,
    )
    _PRIMAL[key] = (step, out)
    return out


class _Group:
    """The blocks of one rollout length, as lanes of one sensitivity kernel."""

    def __init__(self, loop: ClosedLoop, blocks: list, idx: list[int], n_z: int):
        self.idx = idx
        self.n = blocks[0].w.shape[1]
        rows = sorted({r for b in blocks for r in b.rows})
        self.rows = tuple(rows)
        cols = [(bi, k) for bi, b in enumerate(blocks) for k in range(b.p.shape[1])]
        self.d = lane_plan(len(cols), n_z, SENS_LANES)
        self.groups = -(-n_z // self.d)
        self.lanes = [(bi, k, q) for bi, k in cols for q in range(self.groups)]
        self.kernel = sensitivity_rollout(loop.step, self.rows, self.d, self.n)
        self.x0 = np.array([blocks[bi].x0 for bi, _, _ in self.lanes], float)
        self.W = np.hstack([blocks[bi].w for bi, _, _ in self.lanes])
        self.P = np.array([blocks[bi].p[:, k] for bi, k, _ in self.lanes], float)
        self.n_z = n_z
        # values alone (Ipopt's trial points): the step without derivatives, same arithmetic
        self.cols = cols
        self.primal = _exact_rollout(loop.step, self.n)
        self.x0_cols = np.array([blocks[bi].x0 for bi, _ in cols], float)
        self.W_cols = np.hstack([blocks[bi].w for bi, _ in cols])
        self.P_cols = np.array([blocks[bi].p[:, k] for bi, k in cols], float)

    def run_primal(self, g: np.ndarray) -> np.ndarray:
        """Outputs (all rows, cols, N) per (block, plant)."""
        return self.primal(self.x0_cols, self.W_cols, self.P_cols, g)

    def run(self, g: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outputs (rows, lanes, N) and derivatives (rows, n_z, cols, N) per (block, plant)."""
        pad = np.zeros((G.shape[0], self.groups * self.d))
        pad[:, : self.n_z] = G
        seeds = np.stack([pad[:, q * self.d : (q + 1) * self.d] for _, _, q in self.lanes])
        y, dy = self.kernel(self.x0, self.W, self.P, g, seeds)
        return y, dy


class FastNlp:
    """Values and Jacobians of ``parts`` (built by :func:`build_nlp` for ``problem``).

    Raises
    ------
    FastPathUnavailable
        No C compiler, a step the kernel cannot transcribe, or an NLP whose structure is not
        the blocks-then-margins form of :func:`build_nlp`.
    """

    def __init__(self, parts: NlpParts, problem: TuningProblem, loop: ClosedLoop):
        if not parts.blocks or parts.gains.numel() == 0:
            raise FastPathUnavailable("the NLP has no rollout blocks")
        if not compiler_available():
            raise FastPathUnavailable("no C compiler")
        self.parts = parts
        self.n_z = int(parts.z.numel())
        self.gz = ca.Function(
            "gains_of_z", [parts.z], [parts.gains, ca.jacobian(parts.gains, parts.z)]
        )
        blocks = list(parts.blocks)
        by_n: dict[int, list[int]] = {}
        for i, b in enumerate(blocks):
            by_n.setdefault(b.w.shape[1], []).append(i)
        try:
            self.groups = [
                _Group(loop, [blocks[i] for i in idx], idx, self.n_z) for idx in by_n.values()
            ]
        except KernelError as exc:
            raise FastPathUnavailable(str(exc)) from None
        self.post = [self._post_function(b) for b in blocks]
        lim = problem.limits
        n_margin = int(parts.margin_constraints.numel())
        self.margins = None
        if n_margin:
            plants = tuple(problem.params) + tuple(problem.margin_params)
            P = np.array([q.to_vector() for q in plants])
            self.margins = BatchedMargins(
                loop, P, lim.disk_margin, lim.min_damping, lim.margin_freqs, self.n_z
            )
            if len(self.margins.names) * len(plants) != n_margin:
                raise FastPathUnavailable("margin constraints do not match the problem's plants")
        n_cons = sum(f.size1_out(1) for f, _ in self.post) + n_margin
        if n_cons != parts.constraints.numel():
            raise FastPathUnavailable("constraints are not the blocks' followed by the margins'")
        self._last: tuple[bytes, bool, Evaluation] | None = None

    def _post_function(self, block) -> tuple[ca.Function, int]:
        """``(Y, dY) -> (raw, cons, vals, d raw, d cons)``; for a block of zero cost weight
        (a check scenario) ``d raw`` is a zero constant, so CasADi never evaluates its
        derivative (for the ISO 2631 cost, the Wk filter's: most of the post-processing)."""
        post = block.post
        y = ca.MX.sym("Y", post.size_in(0))
        dy = ca.MX.sym("dY", post.size1_in(0), post.size2_in(0) * self.n_z)
        raw, cons, vals = post(y)
        if np.any(np.asarray(block.cost_weights, float)):
            fwd = post.forward(self.n_z)(y, raw, cons, vals, dy)
            d_raw, d_cons = fwd[0], fwd[1]
        else:  # differentiate the constraints alone (the inlined graph, cut at its output)
            cons_only = ca.Function("cons", [y], [post.call([y], True)[1]])
            d_cons = cons_only.forward(self.n_z)(y, cons, dy)
            d_raw = ca.MX.zeros(raw.size1(), raw.size2() * self.n_z)
        fn = ca.Function(f"{post.name()}_fwd", [y, dy], [raw, cons, vals, d_raw, d_cons])
        return fn, post.size2_in(0)

    def evaluate(self, z: np.ndarray, jacobian: bool = True) -> Evaluation:
        """The NLP at ``z`` (the last evaluation is cached, with or without derivatives)."""
        z = np.ascontiguousarray(z, dtype=float).ravel()
        key = z.tobytes()
        if self._last is not None and self._last[0] == key and (self._last[1] or not jacobian):
            return self._last[2]
        gv, gj = self.gz(z)
        g = np.array(gv, float).ravel()
        G = np.array(gj, float).reshape(g.size, self.n_z)
        nb = len(self.parts.blocks)
        raws, conss, valss = [None] * nb, [None] * nb, [None] * nb
        draws, dconss = [None] * nb, [None] * nb
        if not jacobian:
            for grp in self.groups:
                y = grp.run_primal(g)
                for bi, i in enumerate(grp.idx):
                    block = self.parts.blocks[i]
                    rows = list(block.rows)
                    cols = [c for c, (b, _) in enumerate(grp.cols) if b == bi]
                    ys = np.hstack([y[rows, c, :] for c in cols])
                    out = call_numpy(block.post, [ys])
                    raws[i], conss[i], valss[i] = (o.ravel() for o in out)
            cons, vals = list(conss), list(valss)
            if self.margins is not None:
                mc, mv = self.margins.values(g)
                cons.append(mc)
                vals.append(mv)
            ev = Evaluation(
                cost=self._cost(raws),
                constraints=np.concatenate(cons),
                scenario_costs=np.concatenate(raws),
                values=np.concatenate(vals),
            )
            self._last = (key, False, ev)
            return ev
        for grp in self.groups:
            y, dy = grp.run(g, G)
            lane0 = {(bi, k): li for li, (bi, k, q) in enumerate(grp.lanes) if q == 0}
            for bi, i in enumerate(grp.idx):
                block = self.parts.blocks[i]
                sel = [grp.rows.index(r) for r in block.rows]
                n_par = block.p.shape[1]
                ys = np.hstack([y[sel, lane0[(bi, k)], :] for k in range(n_par)])
                dys = np.hstack(
                    [
                        self._direction(dy, grp, sel, bi, k, j)
                        for j in range(self.n_z)
                        for k in range(n_par)
                    ]
                )
                fn, _ = self.post[i]
                out = call_numpy(fn, [ys, dys])
                raws[i], conss[i], valss[i] = (o.ravel() for o in out[:3])
                draws[i], dconss[i] = out[3], out[4]
        raw = np.concatenate(raws)
        cost = self._cost(raws)
        grad = sum(b.cost_weights @ d for b, d in zip(self.parts.blocks, draws, strict=True))
        cons = list(conss)
        vals = list(valss)
        jac = list(dconss)
        if self.margins is not None:
            mc, mv, mj = self.margins.evaluate(g, G)
            cons.append(mc)
            vals.append(mv)
            jac.append(mj)
        ev = Evaluation(
            cost=cost,
            constraints=np.concatenate(cons),
            scenario_costs=raw,
            values=np.concatenate(vals),
            cost_grad=np.asarray(grad, float).ravel(),
            constraints_jac=np.vstack(jac),
        )
        self._last = (key, True, ev)
        return ev

    def _cost(self, raws: list) -> float:
        # summed in block order, as the expression is
        return float(
            sum(
                float(np.dot(b.cost_weights, r))
                for b, r in zip(self.parts.blocks, raws, strict=True)
            )
        )

    @staticmethod
    def _direction(dy, grp: _Group, sel, bi: int, k: int, j: int) -> np.ndarray:
        q, local = divmod(j, grp.d)
        lane = grp.lanes.index((bi, k, q))
        return dy[sel, local, lane, :]

    def margin_values(
        self, z: np.ndarray, jacobian: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Margin constraints and (``jacobian``) their Jacobian alone: no rollouts."""
        gv, gj = self.gz(np.asarray(z, float).ravel())
        g = np.array(gv, float).ravel()
        if not jacobian:
            return self.margins.values(g)[0], None
        G = np.array(gj, float).reshape(g.size, self.n_z)
        c, _, j = self.margins.evaluate(g, G)
        return c, j


class _Values(ca.Callback):
    """``z -> (f, g)`` (or ``z -> g`` of the margins alone) with an exact Jacobian."""

    def __init__(self, name: str, fast: FastNlp, margins_only: bool = False):
        ca.Callback.__init__(self)
        self.fast, self.margins_only = fast, margins_only
        self.nz = fast.n_z
        self.ng = (
            int(fast.parts.margin_constraints.numel())
            if margins_only
            else int(fast.parts.constraints.numel())
        )
        self._jac = None
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1 if self.margins_only else 2

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.nz, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        if self.margins_only:
            return ca.Sparsity.dense(self.ng, 1)
        return ca.Sparsity.dense(1, 1) if i == 0 else ca.Sparsity.dense(self.ng, 1)

    def outputs(self, z: np.ndarray, jac: bool) -> list:
        if self.margins_only:
            c, j = self.fast.margin_values(z, jac)
            return [j] if jac else [c]
        ev = self.fast.evaluate(z)
        if jac:
            return [ev.cost_grad[None, :], ev.constraints_jac]
        return [ev.cost, ev.constraints]

    def eval(self, arg):
        return self.outputs(np.array(arg[0]).ravel(), False)

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _Jacobian(name, self)
        return self._jac


class _Jacobian(ca.Callback):
    """Jacobian of :class:`_Values`: inputs (z, outputs...), outputs d(out_i)/dz."""

    def __init__(self, name: str, parent: _Values):
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 1 + self.parent.get_n_out()

    def get_n_out(self) -> int:
        return self.parent.get_n_out()

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        if i == 0:
            return self.parent.get_sparsity_in(0)
        return self.parent.get_sparsity_out(i - 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.parent.get_sparsity_out(i).numel(), self.parent.nz)

    def eval(self, arg):
        return self.parent.outputs(np.array(arg[0]).ravel(), True)


def fast_functions(fast: FastNlp) -> tuple[ca.Callback, ca.Callback | None]:
    """Callbacks ``z -> (f, g)`` and ``z -> margin constraints`` (None without margins).

    Keep them alive as long as a solver built on them is used.
    """
    fg = _Values(f"fast_fg_{id(fast)}", fast)
    margins = _Values(f"fast_margins_{id(fast)}", fast, True) if fast.margins else None
    return fg, margins
