"""The fast paths give the numbers of the reference paths (equality tests; no timings).

References: the CasADi rollout ``rollout_function`` (``mapaccum`` of the step, evaluated by
CasADi's virtual machine, which the batched C kernel does not use) and CasADi's own
evaluation of a step Function for the operation table.

Tolerances: the batched kernel performs the same operations in the same order; it differs
only by fused multiply-adds and glibc's vector exp/tanh (<= 4 ulp). Measured difference over
5000 periods: 5e-15 of each signal's peak (skyhook) and 1e-12 (af-afc: the adaptive laws
integrate the rounding). The tests allow 1e-8 of the peak: a lane mix-up, a wrong stride or a
wrong operation gives differences of order 1. Signals whose peak is below 1e-6 (rounding
noise of a learning state that stays at zero, 1e-17) are compared with 1e-6 as their peak.
"""

from __future__ import annotations

import math
import pickle

import casadi as ca
import numpy as np
import pytest

from suspension_study.models.batched_rollout import (
    BatchedRollout,
    KernelError,
    batched_rollout,
    kernel_source,
)
from suspension_study.models.catalog import make_loop
from suspension_study.models.parameters import PARAM_NAMES, get_params
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import (
    call_numpy,
    compiler_available,
    find_divergence,
    road_inputs,
    rollout_function,
    simulate,
)

pytestmark = pytest.mark.skipif(not compiler_available(), reason="no C compiler")

N = 600  # 0.6 s at 1 kHz: the step of the road and the adaptation are well under way
REL = 1e-8
FLOOR = 1e-6  # m, m/s, Pa, N or a scaled state: below what any run resolves


def _plants(b: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    nominal = get_params("paper").to_vector()
    return nominal * rng.uniform(0.8, 1.2, (b, nominal.size))


def _reference(loop, W_list, P, x0_list, g):
    roll = rollout_function(loop, N, jit=False)
    out = [call_numpy(roll, [x0, W, p, g]) for x0, W, p in zip(x0_list, W_list, P, strict=True)]
    return np.stack([y for _, y in out], axis=1), np.stack([x for x, _ in out], axis=1)


def _close(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference of each row (signal) over its peak; a peak below FLOOR counts as
    FLOOR (some learning states stay at rounding noise, 1e-17, in a run)."""
    scale = np.max(np.abs(b), axis=tuple(range(1, b.ndim)), keepdims=True)
    return float(np.max(np.abs(a - b) / np.maximum(scale, FLOOR)))


@pytest.mark.parametrize("name", ["passive", "skyhook", "lqr", "af", "af-afc"])
def test_batched_equals_scalar_rollout(name):
    """5 scattered plants (not a multiple of the 4 lanes: padding), shared road."""
    params = get_params("paper")
    loop = make_loop(name, params)
    road = make_road("step", N * 1e-3, 1e-3)
    W = road_inputs(road)[:, :N]
    P = _plants(5)
    g = loop.controller.gain_vector()
    x0 = loop.initial_state()
    Y, X = batched_rollout(loop.step, N, lanes=4)(x0, W, P, g, states=True)
    Y_ref, X_ref = _reference(loop, [W] * 5, P, [x0] * 5, g)
    assert Y.shape == (len(loop.output_names), 5, N)
    assert _close(Y, Y_ref) < REL
    assert _close(X, X_ref) < REL


def test_batched_per_sample_roads_and_states():
    """One road and one initial state per sample (the ISO 8608 scatter of the Monte Carlo)."""
    params = get_params("paper")
    loop = make_loop("skyhook", params)
    roads = [road_inputs(make_road("iso8608", N * 1e-3, 1e-3, seed=s))[:, :N] for s in range(3)]
    x0s = [loop.initial_state(0.01 * s) for s in range(3)]
    P = _plants(3, seed=1)
    g = loop.controller.gain_vector()
    Y = batched_rollout(loop.step, N, lanes=8)(np.stack(x0s), np.hstack(roads), P, g)
    Y_ref, _ = _reference(loop, roads, P, x0s, g)
    assert _close(Y, Y_ref) < REL


def test_threads_give_the_same_numbers():
    """Samples split over threads (blocks of lanes, the last one short): identical output."""
    loop = make_loop("lqr", get_params("paper"))
    W = road_inputs(make_road("sine", 0.1, 1e-3))
    P = _plants(11, seed=4)
    g = loop.controller.gain_vector()
    br = batched_rollout(loop.step, W.shape[1], lanes=2)
    one = br(loop.initial_state(), W, P, g)
    np.testing.assert_array_equal(br(loop.initial_state(), W, P, g, threads=3), one)


def test_diverged_run_is_detected_like_the_scalar_path():
    """A plant that blows up gives non-finite outputs in its own lane only, at the sample
    the scalar path finds (the kernel keeps IEEE NaN/inf: no -ffinite-math-only)."""
    params = get_params("paper")
    loop = make_loop("af-afc", params)
    W = road_inputs(make_road("step", N * 1e-3, 1e-3))[:, :N]
    P = _plants(4, seed=2)
    P[1, PARAM_NAMES.index("m_s")] = 1e-9  # the body mass gone: RK4 overflows at once
    P[2, PARAM_NAMES.index("k_s")] = math.nan  # a NaN parameter
    g = loop.controller.gain_vector()
    x0 = loop.initial_state()
    Y = batched_rollout(loop.step, N, lanes=4)(x0, W, P, g)
    Y_ref, _ = _reference(loop, [W] * 4, P, [x0] * 4, g)
    names = tuple(loop.output_names)
    p_s = P[:, PARAM_NAMES.index("P_s")]
    for i in range(4):
        found = find_divergence(Y[:, i, :], names, p_s[i])
        assert found == find_divergence(Y_ref[:, i, :], names, p_s[i])
        assert (found is not None) == (i in (1, 2))
    assert not np.all(np.isfinite(Y[:, 2, :]))
    ok = [0, 3]
    assert _close(Y[:, ok], Y_ref[:, ok]) < REL  # neighbours of the bad lanes unaffected


def _op_step() -> ca.Function:
    """A step Function using every operation of the kernel's table, on ordinary values."""
    x = ca.SX.sym("x", 3)
    w = ca.SX.sym("w", 3)
    p = ca.SX.sym("p", 2)
    g = ca.SX.sym("g", 1)
    a, b, c = x[0], x[1], x[2]
    terms = [
        a + b,
        a - b,
        a * b,
        a / (b + 3),
        ca.fmin(a, b),
        ca.fmax(a, w[0]),
        ca.power(ca.fabs(a) + 1, b),
        ca.constpow(ca.fabs(a) + 1, 2.5),
        ca.atan2(a, b),
        ca.fmod(a + 10, 0.7),
        ca.copysign(a, b),
        a < b,
        a <= b,
        a == b,
        a != b,
        ca.logic_and(a > 0, b > 0),
        ca.logic_or(a > 0, b > 0),
        ca.if_else(a > 0, b, 0),
        ca.logic_not(a > 0),
        -a,
        2 * a,
        a**2,
        1 / (a + 5),
        ca.sqrt(ca.fabs(a)),
        ca.exp(a),
        ca.log(ca.fabs(a) + 1),
        ca.tanh(a),
        ca.sinh(a),
        ca.cosh(a),
        ca.sin(a),
        ca.cos(a),
        ca.tan(a),
        ca.atan(a),
        ca.asin(ca.tanh(a)),
        ca.acos(ca.tanh(a)),
        ca.floor(3 * a),
        ca.ceil(3 * a),
        ca.sign(a),
        p[0] * g[0] + w[1] - w[2] * p[1],
    ]
    x_next = ca.vertcat(
        0.5 * ca.sin(a + b) + 0.1 * w[0], 0.9 * c - 0.2 * a + p[0], ca.tanh(b) * g[0]
    )
    return ca.Function("ops", [x, w, p, g], [x_next, ca.vertcat(*terms)])


def test_every_operation_matches_casadi():
    step = _op_step()
    n = 25
    rng = np.random.default_rng(3)
    W = rng.uniform(-1, 1, (3, n))
    P = rng.uniform(-1, 1, (6, 2))
    g = np.array([0.7])
    x0 = rng.uniform(-1, 1, (6, 3))
    Y = batched_rollout(step, n, lanes=4)(x0, W, P, g)
    roll = step.mapaccum("ops_roll", n)
    Y_ref = np.stack([call_numpy(roll, [x0[i], W, P[i], g])[1] for i in range(6)], axis=1)
    assert np.allclose(Y, Y_ref, rtol=1e-12, atol=1e-12)


def test_fmin_fmax_nan_rules_match_casadi():
    """fmin/fmax return the other operand when one is NaN (C's rule, CasADi's code)."""
    x = ca.SX.sym("x", 2)
    w = ca.SX.sym("w", 3)
    p = ca.SX.sym("p", 1)
    g = ca.SX.sym("g", 1)
    y = ca.vertcat(ca.fmin(x[0], x[1]), ca.fmax(x[0], x[1]), ca.fmin(x[1], x[0]), x[0] + x[1])
    step = ca.Function("nan_rules", [x, w, p, g], [x, y])
    x0 = np.array([[np.nan, 1.0], [1.0, np.nan], [np.nan, np.nan], [2.0, -1.0]])
    Y = batched_rollout(step, 1, lanes=4)(x0, np.zeros((3, 1)), np.zeros((4, 1)), [0.0])
    Y_ref = np.stack(
        [np.asarray(step(x0[i], np.zeros(3), 0.0, 0.0)[1]).ravel() for i in range(4)], axis=1
    )
    np.testing.assert_array_equal(Y[:, :, 0], Y_ref)


def test_pickled_kernel_recompiles_and_agrees():
    loop = make_loop("skyhook", get_params("paper"))
    br = batched_rollout(loop.step, 50, lanes=2)
    clone = pickle.loads(pickle.dumps(br))
    assert isinstance(clone, BatchedRollout)
    W = np.zeros((3, 50))
    W[0, 10:] = W[1, 9:] = 0.05
    P = _plants(3)
    g = loop.controller.gain_vector()
    np.testing.assert_array_equal(
        clone(loop.initial_state(), W, P, g), br(loop.initial_state(), W, P, g)
    )


def test_kernel_rejects_what_it_cannot_do():
    x = ca.MX.sym("x", 2)
    mx_step = ca.Function("mx", [x, ca.MX.sym("w", 3), ca.MX.sym("p"), ca.MX.sym("g")], [x, x])
    with pytest.raises(KernelError, match="SX Function"):
        kernel_source(mx_step)
    with pytest.raises(ValueError, match="lanes"):
        kernel_source(_op_step(), lanes=3)
    br = batched_rollout(_op_step(), 5, lanes=2)
    with pytest.raises(ValueError, match="W: expected"):
        br(np.zeros(3), np.zeros((3, 4)), np.zeros((1, 2)), [0.0])


@pytest.mark.parametrize("jit", [False, True])
def test_simulate_equals_the_rollout(jit):
    """simulate() returns the CasADi rollout's numbers: exactly on the virtual machine
    (numpy buffers, no DM), within REL with jit (the one-lane batched kernel)."""
    params = get_params("paper")
    loop = make_loop("af-afc", params)
    road = make_road("sine", 0.5, 1e-3)
    res = simulate(loop, road, params, jit=jit)
    roll = rollout_function(loop, road.t.size - 1, jit=False)
    x0 = loop.initial_state(float(road.z_r[0]))
    xs, ys = roll(x0, road_inputs(road), params.to_vector(), loop.controller.gain_vector())
    xs, ys = np.asarray(xs), np.asarray(ys)
    if jit:
        assert _close(res.outputs, ys) < REL
        assert _close(res.states[:, 1:], xs) < REL
    else:
        np.testing.assert_array_equal(res.outputs, ys)
        np.testing.assert_array_equal(res.states[:, 1:], xs)
    np.testing.assert_array_equal(res.states[:, 0], x0)


def test_montecarlo_batched_path_equals_the_casadi_path():
    """The Monte Carlo's batch (kernel) against its CasADi mapped rollout, same chunk; with
    chunks of 8 or more the kernel is 8 lanes wide (one padded block here), same tolerance."""
    import dataclasses

    from suspension_study.study.montecarlo import evaluation as ev
    from suspension_study.study.montecarlo.sampling import default_scatter, draw_samples
    from suspension_study.study.montecarlo.spec import MonteCarloSpec
    from suspension_study.study.runs import RunSettings

    nominal = get_params("paper")
    spec = MonteCarloSpec(
        n=6,
        scatter=default_scatter(nominal),
        settings=RunSettings(params=nominal, jit=True),
        controllers=("af-afc",),
        scenarios=("step",),
        duration=0.6,  # the step is at 0.5 s; a road event after the run's end is refused
    )
    payload = ev.build_payload(spec, ev.build_jobs(spec), "test-speed")
    job = payload.controllers[0]
    assert job.batched is not None
    P = np.array(draw_samples(spec.scatter, 6).P)
    W = payload.scenarios[0].W
    fast, errors = ev._simulate_batch(payload, job, W, P)
    slow, _ = ev._simulate_batch(payload, dataclasses.replace(job, batched=None), W, P)
    assert errors == [None] * 6
    assert _close(fast, slow) < REL
    assert job.batched.lanes == 4 and ev.kernel_lanes(8) == 8 and ev.kernel_lanes(7) == 4
    wide = ev.build_payload(spec, ev.build_jobs(spec), "test-speed-8", chunk_size=8)
    assert wide.controllers[0].batched.lanes == 8
    fast8, errors = ev._simulate_batch(wide, wide.controllers[0], W, P)
    assert errors == [None] * 6
    assert _close(fast8, slow) < REL
