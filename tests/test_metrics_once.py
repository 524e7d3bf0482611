"""The ride metrics are written once (models.metrics) and every user gets the same numbers.

Exact equality (``==``) where the same floating-point operations run on the same data: one
run through :func:`ride_metrics`, the rows of a batch through :func:`ride_metrics_batch`
and the Monte Carlo's ``batch_metrics``. The symbolic tuning costs are evaluated by CasADi's
virtual machine against numpy/scipy to 1e-12 relative: ``rms_body_acc`` (measured about
1e-16) and ``iso2631_awk``, whose symbolic form runs the Wk sections in the arithmetic of
``scipy.signal.sosfilt`` (direct form II transposed; measured equal to the last bit on
records of 100 to 5003 samples, where the earlier 8-state ``zpk2ss`` form was 1.3e-6 off).
The bound leaves room only for the order of the final sums. A cost whose forms drift apart,
e.g. other filter sections or another dt, is off by > 1e-3.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from suspension_study.models import metrics
from suspension_study.models.parameters import PARAM_NAMES, PARAMETER_SETS
from suspension_study.optimizers.costs import COSTS
from suspension_study.study.montecarlo import batch_metrics

DT = 1e-3
NAMES = (
    "zs",
    "zu",
    "zr",
    "zs_ddot",
    "force",
    "i_v",
    "p_L",
    "q_valve",
    "dyn_tyre_load",
    "zs_dot",
    "zu_dot",
)
SCALES = np.array([0.05, 0.04, 0.03, 3.0, 800.0, 0.05, 2e6, 1e-4, 900.0, 0.3, 0.5])


@pytest.fixture
def batch():
    rng = np.random.default_rng(7)
    Y = rng.standard_normal((len(NAMES), 5, 2000)) * SCALES[:, None, None]
    P = np.tile(PARAMETER_SETS["paper"].to_vector(), (5, 1))
    P *= 1 + 0.1 * rng.standard_normal(P.shape)
    return Y, P


def test_batch_rows_equal_single_runs_exactly(batch):
    Y, P = batch
    col = {n: i for i, n in enumerate(PARAM_NAMES)}
    values = batch_metrics(Y, NAMES, DT, P, rattle_space=0.1)
    t = np.arange(Y.shape[2]) * DT
    for b in range(Y.shape[1]):
        sig = dict(zip(NAMES, Y[:, b], strict=True))
        one = metrics.ride_metrics(
            t,
            sig["zs"],
            sig["zu"],
            sig["zr"],
            sig["zs_ddot"],
            sig["force"],
            P[b, col["m_s"]],
            P[b, col["m_u"]],
            P[b, col["k_t"]],
            dyn_tyre_load=sig["dyn_tyre_load"],
            rattle_space=0.1,
        )
        one.update(metrics.actuator_metrics(sig["i_v"], sig["p_L"], P[b, col["P_s"]]))
        one.update(metrics.hydraulic_power_metrics(sig["q_valve"], P[b, col["P_s"]]))
        one.update(metrics.mechanical_power_metrics(sig["force"], sig["zs_dot"] - sig["zu_dot"]))
        assert set(one) == set(values)
        for k, v in one.items():
            if k == "energy_per_km":  # no speed: NaN in both
                assert np.isnan(values[k][b]) and np.isnan(v)
                continue
            assert values[k][b] == v, k


@pytest.mark.parametrize("name", list(COSTS))
def test_symbolic_cost_equals_numeric(name, batch):
    acc = batch[0][NAMES.index("zs_ddot"), 0]
    sym = ca.MX.sym("a", 1, acc.size)
    value = float(ca.Function("c", [sym], [COSTS[name].symbolic(sym, DT)])(acc.reshape(1, -1)))
    ref = COSTS[name].numeric(acc, DT)
    assert value == pytest.approx(ref, rel=1e-12)
    assert (
        ref
        == metrics.ride_metrics(
            np.arange(acc.size) * DT,
            *(np.zeros(acc.size),) * 3,
            acc,
            np.zeros(acc.size),
            1.0,
            1.0,
            1.0,
        )[name]
    )
