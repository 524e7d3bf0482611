"""Hydraulic power: the valve's load flow by hand and from the orifice equations, and the
power metrics of a known flow."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize

from suspension_study.models.catalog import make_loop
from suspension_study.models.metrics import POWER_METRIC_UNITS, hydraulic_power_metrics
from suspension_study.models.parameters import get_params
from suspension_study.models.plant import P_SCALE, X_SCALE
from suspension_study.optimizers.problem import Limits, TuningError, TuningProblem

PARAMS = get_params("paper")


def _q_valve(x_v, p_l, name="skyhook"):
    loop = make_loop(name, PARAMS)
    x = loop.initial_state()
    if loop.plant.nx == 6:
        x[4], x[5] = p_l / P_SCALE, x_v / X_SCALE
    w = np.zeros(loop.nw)
    _, y = loop.step(x, w, PARAMS.to_vector(), loop.gain_vector())
    return float(np.array(y).ravel()[loop.output_names.index("q_valve")])


@pytest.mark.parametrize(("x_v", "p_l"), [(1e-4, 2e6), (-2e-4, 3e6), (5e-4, -4e6)])
def test_load_flow_by_hand_and_from_orifice_equations(x_v, p_l):
    """Q_L by hand, and from the four-way valve's two orifice equations solved numerically:
    supply orifice Q = k x_v sqrt(2 (P_s - p_1)), return orifice Q = k x_v sqrt(2 p_2) (x_v > 0;
    mirrored for x_v < 0), p_1 - p_2 = p_L, with k = C_d w / sqrt(rho) = gamma / alpha."""
    k = PARAMS.gamma / PARAMS.alpha
    p_s = PARAMS.P_s
    hand = k * x_v * math.sqrt(p_s - math.copysign(1.0, x_v) * p_l)
    sgn = math.copysign(1.0, x_v)

    def mismatch(p1):  # supply flow into the side x_v opens minus the flow out of the other
        p2 = p1 - p_l
        hi, lo = (p1, p2) if sgn > 0 else (p2, p1)
        return math.sqrt(2 * (p_s - hi)) - math.sqrt(2 * lo)

    p1 = optimize.brentq(mismatch, max(p_l, 0.0) + 1e-9, min(p_s, p_s + p_l) - 1e-9, xtol=1e-6)
    p2 = p1 - p_l
    supply = k * abs(x_v) * math.sqrt(2 * (p_s - (p1 if sgn > 0 else p2)))
    assert abs(hand) == pytest.approx(supply, rel=1e-9)
    # the loop's output uses the smooth square root: relative (EPS_P/(P_s -+ p_L))^2/8 < 2e-5
    assert _q_valve(x_v, p_l) == pytest.approx(hand, rel=1e-4)


def test_passive_draws_no_power():
    assert _q_valve(0.0, 0.0, "passive") == 0.0


def test_power_metrics_of_known_flow():
    q = np.array([1e-4, -2e-4, 0.0, 3e-4])  # m^3/s
    out = hydraulic_power_metrics(q, 1e7, speed=20.0)
    assert set(out) == set(POWER_METRIC_UNITS)
    assert out["mean_hydraulic_power"] == pytest.approx(1e7 * 6e-4 / 4)  # 1500 W
    assert out["peak_hydraulic_power"] == pytest.approx(3000.0)
    assert out["energy_per_km"] == pytest.approx(1500.0 * 1000.0 / 20.0)  # 75 kJ/km
    batch = hydraulic_power_metrics(np.vstack([q, 2 * q]), np.array([1e7, 1e7]), np.nan)
    np.testing.assert_allclose(batch["mean_hydraulic_power"], [1500.0, 3000.0])
    assert np.all(np.isnan(batch["energy_per_km"]))


def _problem(limit):
    from suspension_study.models.catalog import make_controller
    from suspension_study.models.roads import make_road
    from suspension_study.optimizers.problem import Decision, TuningScenario

    ctrl = make_controller("skyhook", PARAMS)
    road = make_road("iso8608", 1.0, 1e-3)
    d = Decision("c_sky", 100.0, 1e4, start=2500.0, scale="log")
    fixed = {k: v for k, v in ctrl.default_gains().items() if k != "c_sky"}
    lim = Limits(mean_power=limit)
    return TuningProblem(
        ctrl, (d,), fixed, (TuningScenario("iso", road),), (PARAMS,), limits=lim
    ), road


def test_mean_power_limit_must_be_positive():
    with pytest.raises(TuningError, match=r"limits\.mean_power"):
        _problem(-5.0)


def test_mean_power_constraint_is_the_metric_over_the_limit():
    import casadi as ca

    from suspension_study.models.simulator import simulate
    from suspension_study.optimizers.problem import build_nlp

    problem, road = _problem(500.0)
    loop, passive = make_loop("skyhook", PARAMS), make_loop("passive", PARAMS)
    nlp = build_nlp(problem, loop, passive)
    i = [k for k, n in enumerate(nlp.constraint_names) if n.startswith("power")]
    value = float(ca.Function("c", [nlp.z], [nlp.constraints])(problem.start_z())[i[0]])
    res = simulate(loop, road, PARAMS)
    metric = hydraulic_power_metrics(res["q_valve"], PARAMS.P_s)["mean_hydraulic_power"]
    # smoothing |Q| by sqrt(Q^2 + 1e-14) adds at most P_s*1e-7 = 1 W to the mean
    assert value * 500.0 == pytest.approx(float(metric), abs=1.1)


def test_run_metrics_have_power_and_energy_only_with_a_speed():
    from suspension_study.study.runs import RunSettings, build_road, run_controller

    settings = RunSettings(params=PARAMS, jit=False)
    iso = build_road("iso8608", 1.0, 1e-3, {"speed": 25.0})
    res, m = run_controller("skyhook", iso, settings)
    power = PARAMS.P_s * np.abs(res["q_valve"])
    assert m["mean_hydraulic_power"] == pytest.approx(power.mean(), rel=1e-12)
    assert m["energy_per_km"] == pytest.approx(power.mean() * 1000.0 / 25.0, rel=1e-12)
    _, m_sine = run_controller("skyhook", build_road("sine", 1.0, 1e-3, {}), settings)
    assert "energy_per_km" not in m_sine and m_sine["mean_hydraulic_power"] > 0


def test_tuning_under_sensor_noise_uses_the_same_rollout():
    """With a measurement model the tuning's rollout carries the loop's sensor parameters and
    the noise of seed 0: its power constraint equals the metric of ``simulate`` (seed 0)."""
    import casadi as ca

    from suspension_study.models.sensors import DEFAULT
    from suspension_study.models.simulator import simulate
    from suspension_study.optimizers.problem import build_nlp

    problem, road = _problem(500.0)
    loop = make_loop("skyhook", PARAMS, sensors=DEFAULT)
    nlp = build_nlp(problem, loop, make_loop("passive", PARAMS))
    i = next(k for k, n in enumerate(nlp.constraint_names) if n.startswith("power"))
    value = float(ca.Function("c", [nlp.z], [nlp.constraints])(problem.start_z())[i])
    res = simulate(loop, road, PARAMS, noise_seed=0)
    metric = hydraulic_power_metrics(res["q_valve"], PARAMS.P_s)["mean_hydraulic_power"]
    assert value * 500.0 == pytest.approx(float(metric), abs=1.1)  # smoothing <= 1 W
    ideal = simulate(make_loop("skyhook", PARAMS), road, PARAMS)
    assert float(metric) != pytest.approx(float(np.mean(PARAMS.P_s * np.abs(ideal["q_valve"]))))
