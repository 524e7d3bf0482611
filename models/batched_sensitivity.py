"""Rollouts with forward-mode directional derivatives, vectorised across lanes in C.

The tuning needs, besides the outputs ``Y`` of each scenario's rollout, their derivatives
with respect to the handful of tuned gains. Forward mode carries them along the rollout:
with ``S_k = dx_k/dz`` (``S_0 = 0``: the initial state does not depend on the gains) and
``G = dg/dz``::

    x_{k+1} = f(x_k, w_k, p, g),   S_{k+1} = f_x S_k + f_g G
    y_k     = h(x_k, w_k, p, g),   dy_k    = h_x S_k + h_g G

This module writes that *augmented* step as one CasADi SX Function of the same form as the
closed-loop step, ``(x_a, w, p_a, g) -> (x_a_next, y_a)`` with ``x_a = [x; vec(S)]``,
``p_a = [p; vec(G)]`` (the seeds ride with the plant parameters: they are per lane and fixed
over the run) and ``y_a = [y[rows]; vec(dy[rows])]``, built by CasADi's own forward AD
(``jtimes``) of ``loop.step``, and hands it to :mod:`models.batched_rollout`, which
transcribes it into the structure-of-arrays C kernel of the Monte Carlo: every lane is one
(scenario, plant, group of directions), all lanes advance together. Nothing about the
dynamics or their derivatives is written here.

Each lane carries ``n_dir`` directions (its x is computed once for them); the directions of
one column are split over ``ceil(n_z / n_dir)`` lanes. :func:`lane_plan` picks ``n_dir``
from the instruction count (the derivative part costs about 1.1x the step per direction).

Arithmetic: the kernel is compiled with :data:`EXACT_FLAGS` (no fused multiply-add, scalar
glibc ``exp``/``tanh``, divisions kept as divisions), so it performs the operations of
CasADi's own evaluation of the same expressions in the same order: derivatives agree with
CasADi's forward mode through ``mapaccum`` to rounding (tests/test_fast_nlp.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from suspension_study.models.batched_rollout import BatchedRollout, KernelError, kernel_source

#: Compiler flags of the sensitivity kernel: as the Monte Carlo's, but without fused
#: multiply-adds (``-ffp-contract=off``), so every operation rounds as in CasADi's virtual
#: machine (the source also keeps divisions and scalar glibc math, :func:`kernel_source`).
EXACT_FLAGS = ("-O2", "-march=native", "-fno-math-errno", "-fno-trapping-math", "-ffp-contract=off")

#: Statements per generated C function (:func:`models.batched_rollout.kernel_source`).
SEGMENT = 250

#: SIMD width of the sensitivity kernel (one AVX2 register of doubles).
SENS_LANES = 4


def sensitivity_step(step: ca.Function, rows: tuple[int, ...], n_dir: int) -> ca.Function:
    """The augmented step ``(x_a, w, p_a, g) -> (x_a_next, y_a)`` (module docstring).

    Parameters
    ----------
    step : casadi.Function
        SX Function ``(x, w, p, g) -> (x_next, y)`` of :mod:`models.closed_loop`.
    rows : tuple of int
        The outputs kept (and differentiated).
    n_dir : int
        Directions carried per lane (>= 1).
    """
    if not step.is_a("SXFunction"):
        raise KernelError(f"{step.name()}: the sensitivity kernel needs an SX Function")
    nx, nw, npar, ng = (step.nnz_in(i) for i in range(4))
    x = ca.SX.sym("x", nx)
    w = ca.SX.sym("w", nw)
    p = ca.SX.sym("p", npar)
    g = ca.SX.sym("g", ng)
    s = ca.SX.sym("S", nx, n_dir)
    seed = ca.SX.sym("G", ng, n_dir)
    xn, y = step(x, w, p, g)
    y = y[list(rows)]
    arg, dot = ca.vertcat(x, g), ca.vertcat(s, seed)
    dxn = ca.jtimes(xn, arg, dot)
    dy = ca.jtimes(y, arg, dot)
    return ca.Function(
        f"{step.name()}_fwd{n_dir}",
        [ca.vertcat(x, ca.vec(s)), w, ca.vertcat(p, ca.vec(seed)), g],
        [ca.vertcat(xn, ca.vec(dxn)), ca.vertcat(y, ca.vec(dy))],
    )


def lane_plan(n_cols: int, n_z: int, lanes: int = SENS_LANES) -> int:
    """Directions per lane for ``n_cols`` rollouts of ``n_z`` directions.

    Spreads the directions over the lanes a block of ``n_cols`` columns leaves free (all
    directions in one lane when the columns fill the lanes), so that a block of lanes costs
    ``ceil(n_cols * groups / lanes) * (1 + 1.1 n_dir)`` step evaluations, the least of the
    plans with ``groups = ceil(n_z / n_dir)``.
    """
    best, best_cost = n_z, np.inf
    for d in range(1, n_z + 1):
        groups = -(-n_z // d)
        cost = -(-n_cols * groups // lanes) * (1 + 1.1 * d)
        if cost < best_cost - 1e-9:
            best, best_cost = d, cost
    return best


@dataclass(eq=False)
class SensitivityRollout:
    """Compiled rollout of ``step`` with ``n_dir`` forward directions per lane.

    Call with ``x0`` (B, nx), ``W`` (3, B*N) (one road per lane, lane-major columns), ``P``
    (B, n_p), ``g`` (n_g,) and ``seeds`` (B, n_g, n_dir); returns ``Y`` (len(rows), B, N)
    and ``dY`` (len(rows), n_dir, B, N).
    """

    step: ca.Function
    rows: tuple[int, ...]
    n_dir: int
    n_steps: int
    lanes: int = SENS_LANES
    flags: tuple[str, ...] = EXACT_FLAGS
    segment: int | None = SEGMENT

    def __post_init__(self) -> None:
        aug = sensitivity_step(self.step, self.rows, self.n_dir)
        source = kernel_source(
            aug, self.lanes, reciprocals=False, libmvec=False, segment=self.segment
        )
        self.nx = self.step.nnz_in(0)
        self.kernel = BatchedRollout(
            source=source,
            nx=aug.nnz_in(0),
            ny=aug.nnz_out(1),
            n_p=aug.nnz_in(2),
            n_g=aug.nnz_in(3),
            n_steps=int(self.n_steps),
            lanes=self.lanes,
            flags=tuple(self.flags),
        )

    def __call__(
        self, x0: np.ndarray, W: np.ndarray, P: np.ndarray, g: np.ndarray, seeds: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        B = P.shape[0]
        nr, d = len(self.rows), self.n_dir
        xa = np.zeros((B, self.kernel.nx))
        xa[:, : self.nx] = x0
        seeds = np.asarray(seeds, float).reshape(B, -1, d)
        pa = np.hstack([P, seeds.transpose(0, 2, 1).reshape(B, -1)])  # vec(G): column-major
        ya = self.kernel(xa, W, pa, g)
        dy = ya[nr:].reshape(d, nr, B, self.n_steps).transpose(1, 0, 2, 3)
        return ya[:nr], dy


_CACHE: dict[tuple, tuple[ca.Function, SensitivityRollout]] = {}


def sensitivity_rollout(
    step: ca.Function, rows: tuple[int, ...], n_dir: int, n_steps: int, lanes: int = SENS_LANES
) -> SensitivityRollout:
    """:class:`SensitivityRollout` of ``step`` (cached in the process: a tuning that solves
    many problems of one loop, a front, builds its kernels once).

    Raises
    ------
    KernelError
        Unsupported step, or no working C compiler.
    """
    key = (id(step), tuple(rows), int(n_dir), int(n_steps), int(lanes))
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is step:  # the id of a collected Function can be reused
        return hit[1]
    out = SensitivityRollout(step, tuple(rows), int(n_dir), int(n_steps), int(lanes))
    _CACHE[key] = (step, out)
    return out
