"""The tuning's fast path: the same values and derivatives as CasADi's expressions."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from suspension_study.models import registry
from suspension_study.models.batched_rollout import BatchedRollout, kernel_source
from suspension_study.models.batched_sensitivity import EXACT_FLAGS, lane_plan
from suspension_study.models.parameters import get_params
from suspension_study.optimizers import ipopt
from suspension_study.optimizers.fast_nlp import FastNlp, FastPathUnavailable
from suspension_study.optimizers.problem import build_nlp
from suspension_study.study.runs import RunSettings
from suspension_study.study.tuning import (
    TuningConfig,
    loops_for,
    make_problem,
    make_scenarios,
    robust_params,
)

SETTINGS = RunSettings(get_params("paper"))

#: Held to the issue's 1e-9, relative to the largest entry of each Jacobian row (a
#: constraint's derivative with respect to every gain). The rollouts' derivatives are the
#: same operations in the same order as CasADi's forward mode (the kernel is compiled without
#: fused multiply-adds, reciprocals or libmvec) and agree bitwise; the margins' gradients
#: come from an exact but differently ordered formulation (modal responses with
#: cond(V) <= 1e6, reverse sweeps), whose rounding is about cond(V) * eps <= 2e-10.
REL = 1e-9


def _problem(name: str, duration: float = 1.0, margin_plants: int = 2, cost: str | None = None):
    loop, passive = loops_for(name, SETTINGS)
    cfg = TuningConfig(duration=duration)
    if cost is not None:
        cfg = replace(cfg, cost=cost)
    prob = make_problem(loop.controller, cfg, make_scenarios(cfg, SETTINGS.dt), (SETTINGS.params,))
    if margin_plants:
        plants = robust_params(SETTINGS.params, margin_plants, 0, None, tag="margin")
        prob = replace(prob, margin_params=plants)
    return prob, loop, passive


def _casadi(parts, z):
    full = ca.vertcat(parts.cost, parts.constraints)
    fn = ca.Function("ref", [parts.z], [full, ca.jacobian(full, parts.z), parts.values])
    f, j, v = (np.array(m) for m in fn(z))
    return f.ravel(), j, v.ravel()


def _row_rel(a: np.ndarray, ref: np.ndarray) -> float:
    scale = np.max(np.abs(ref), axis=1, keepdims=True)
    return float(np.max(np.abs(a - ref) / np.where(scale > 0, scale, 1.0)))


@pytest.mark.parametrize(
    ("name", "cost"),
    [(n, None) for n in registry.tunable_names()] + [("skyhook", "iso2631_awk")],
)
def test_derivatives_equal_casadi(name, cost):
    """Cost, constraints, values and the Jacobian of every tunable controller's default
    problem (1 s scenarios, the nominal plant and 2 scattered margin plants) against
    CasADi's AD of the expressions, at the start and at a point off it; and of one with the
    ISO 2631 cost (the Wk filter's derivative, skipped where a check scenario's weight is
    zero)."""
    prob, loop, passive = _problem(name, cost=cost)
    parts = build_nlp(prob, loop, passive)
    fast = FastNlp(parts, prob, loop)
    rng = np.random.default_rng(1)
    lo = np.array([d.z_bounds[0] for d in prob.decisions])
    hi = np.array([d.z_bounds[1] for d in prob.decisions])
    z1 = np.clip(prob.start_z() + 0.05 * (hi - lo) * rng.uniform(-1, 1, lo.size), lo, hi)
    for z in (prob.start_z(), z1):
        ev = fast.evaluate(z)
        ref, jac, vals = _casadi(parts, z)
        fg = np.concatenate([[ev.cost], ev.constraints])
        assert np.max(np.abs(fg - ref) / np.abs(ref)) <= REL
        assert np.max(np.abs(ev.values - vals) / np.abs(vals)) <= REL
        mine = np.vstack([ev.cost_grad[None, :], ev.constraints_jac])
        assert _row_rel(mine, jac) <= REL, name
        # the values alone (Ipopt's trial points) are the same numbers as with derivatives
        fast._last = None
        alone = fast.evaluate(z, jacobian=False)
        assert alone.cost == ev.cost
        assert np.array_equal(alone.constraints, ev.constraints)


def test_robust_blocks_and_power_constraint():
    """Several plants per block (robust tuning) and the mean-power constraint, whose post
    reads another output row: same values and Jacobian as CasADi's, and each plant's
    constraints those of the tuning on that plant alone (this caught the mapped rollout
    reading one plant per period)."""
    prob, loop, passive = _problem("skyhook", margin_plants=0)
    plants = robust_params(SETTINGS.params, 2, 3, None)
    lim = replace(prob.limits, mean_power=2000.0)
    prob = replace(prob, params=plants, limits=lim, margin_params=(SETTINGS.params,))
    parts = build_nlp(prob, loop, passive)
    fast = FastNlp(parts, prob, loop)
    z = prob.start_z()
    ev = fast.evaluate(z)
    ref, jac, _ = _casadi(parts, z)
    assert np.max(np.abs(np.concatenate([[ev.cost], ev.constraints]) - ref) / np.abs(ref)) <= REL
    assert _row_rel(np.vstack([ev.cost_grad[None, :], ev.constraints_jac]), jac) <= REL
    alone = replace(prob, params=(plants[1],))
    parts1 = build_nlp(alone, loop, passive)
    ref1 = dict(zip(parts1.constraint_names, _casadi(parts1, z)[0][1:], strict=True))
    second = [
        (i, n.replace("#1]", "]")) for i, n in enumerate(parts.constraint_names) if "#1]" in n
    ]
    assert second
    for i, name in second:
        assert ev.constraints[i] == pytest.approx(ref1[name], rel=1e-12), name


def test_gradient_against_central_differences():
    """The fast path's cost gradient against central differences of its own values (an
    independent check of the chain rule; tolerance: the differences' own error, estimated
    from steps h and 2h, times 10, plus 1e-9 of the gradient's norm)."""
    prob, loop, passive = _problem("lqr", margin_plants=0)
    fast = FastNlp(build_nlp(prob, loop, passive), prob, loop)
    z = prob.start_z()
    grad = fast.evaluate(z).cost_grad

    def cd(h):
        out = np.empty(z.size)
        for i in range(z.size):
            e = np.zeros(z.size)
            e[i] = h
            out[i] = (
                fast.evaluate(z + e, jacobian=False).cost
                - fast.evaluate(z - e, jacobian=False).cost
            ) / (2 * h)
        return out

    d1, d2 = cd(1e-4), cd(2e-4)
    err = np.abs(d1 - d2)  # truncation ~h^2: the h-estimate's error is about |d1 - d2| / 3
    assert np.all(np.abs(grad - d1) <= 10 * err + 1e-9 * np.linalg.norm(grad) + 1e-12)


@pytest.mark.slow
def test_tuning_results_equal_casadi_path():
    """A short default tuning (skyhook, 1 s scenarios, the nominal margin plant) gives the
    same status and the same cost to the printed 4 digits through the fast path as through
    CasADi's expressions (about 40 s: CasADi's path)."""
    prob, loop, passive = _problem("skyhook", margin_plants=0)
    fast = ipopt.solve(prob, loop, passive, print_level=0)
    slow = ipopt.solve(prob, loop, passive, print_level=0, fast=False)
    assert fast.status == slow.status
    assert f"{fast.cost_final:.4f}" == f"{slow.cost_final:.4f}"


def test_fallback_when_the_fast_path_is_unavailable(monkeypatch):
    """With the fast path unavailable, solve takes CasADi's expressions: the same iterates
    as ``fast=False``; the fast path's first iterates agree with them to Ipopt's rounding."""
    prob, loop, passive = _problem("skyhook", margin_plants=0)
    fast = ipopt.solve(prob, loop, passive, print_level=0, max_iter=2)

    def unavailable(*a, **k):
        raise FastPathUnavailable("test")

    monkeypatch.setattr(ipopt, "FastNlp", unavailable)
    fallback = ipopt.solve(prob, loop, passive, print_level=0, max_iter=2)
    capped = ipopt.solve(prob, loop, passive, print_level=0, max_iter=2, fast=False)
    assert fallback.z == capped.z
    assert np.allclose(fast.z, capped.z, rtol=1e-6, atol=1e-9)


def test_lane_plan():
    """Directions fill the lanes a block leaves free; all in one lane when the columns do."""
    assert lane_plan(4, 7, 4) == 7
    assert lane_plan(1, 4, 4) == 1
    assert lane_plan(2, 6, 4) == 3
    assert lane_plan(1, 1, 4) == 1


def test_segmented_kernel_equals_one_function():
    """Splitting the per-period instructions into functions changes nothing (bitwise)."""
    loop, _ = loops_for("skyhook", SETTINGS)
    step = loop.step
    kw = dict(nx=step.nnz_in(0), ny=step.nnz_out(1), n_p=step.nnz_in(2), n_g=step.nnz_in(3))
    rng = np.random.default_rng(0)
    n = 400
    W = np.zeros((3, 2 * n))
    W[0] = 0.02 * np.sin(np.arange(2 * n) * 0.02)
    P = np.tile(SETTINGS.params.to_vector(), (2, 1)) * (1 + 0.05 * rng.uniform(-1, 1, (2, 12)))
    x0 = loop.initial_state(0.0)
    g = loop.gain_vector()
    outs = []
    for segment in (None, 150):
        src = kernel_source(step, 4, reciprocals=False, libmvec=False, segment=segment)
        k = BatchedRollout(source=src, n_steps=n, lanes=4, flags=EXACT_FLAGS, **kw)
        outs.append(k(x0, W, P, g))
    assert "seg0" in kernel_source(step, 4, segment=150)
    assert np.array_equal(outs[0], outs[1])
