"""The tyre contact laws (models.plant) and the tyre-load metrics that tell them apart.

References the implementation did not produce: scipy's Radau with the contact changes
located as events (an independently written right-hand side), python-control's linear
response of eq. (1), the closed form of the tyre's compression at the instant of a step,
and the RK4 integrator's own convergence.
"""

from __future__ import annotations

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from suspension_study.models.catalog import make_loop
from suspension_study.models.metrics import ride_metrics
from suspension_study.models.parameters import G, get_params
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import simulate

PARAMS = get_params("paper")
LINEAR = PARAMS.with_values(tyre="linear")
DT = 1e-3
STATIC = (PARAMS.m_s + PARAMS.m_u) * G


def _rel_rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))


def _reference_unilateral(road) -> np.ndarray:
    """Passive quarter car with F_c = max(0, F_0 - k_t (zu - zr)), written again here and
    integrated by Radau (rtol 1e-11) in pieces between the road's corners and the instants
    the tyre leaves or meets the road (events), so the integrator never steps over a kink.
    Returns [zs, zs_dot, zu, zu_dot] at the output times t_0 .. t_{N-1}."""
    p = PARAMS

    def zr(t):
        return np.interp(t, road.t, road.z_r)

    def rhs(t, x):
        zs, vs, zu, vu = x
        f_susp = -p.k_s * (zs - zu) - p.b_s * (vs - vu)
        f_c = max(0.0, STATIC - p.k_t * (zu - zr(t)))
        return [vs, f_susp / p.m_s, vu, (-f_susp + f_c - STATIC) / p.m_u]

    def contact(t, x):
        return STATIC - p.k_t * (x[2] - zr(t))

    contact.terminal = True
    t_out = road.t[:-1]
    corners = sorted({0.0, *road.t[np.flatnonzero(np.diff(road.z_r, 2)) + 1], t_out[-1]})
    pieces, x, t0 = [], np.zeros(4), 0.0
    while t0 < t_out[-1] - 1e-12:
        t1 = min(c for c in corners if c > t0 + 1e-12)
        sol = solve_ivp(
            rhs,
            (t0, t1),
            x,
            method="Radau",
            rtol=1e-11,
            atol=1e-13,
            events=contact,
            dense_output=True,
            max_step=DT,
        )
        pieces.append((t0, sol.t[-1], sol.sol))
        x, t0 = sol.y[:, -1], sol.t[-1]
        if sol.status == 1:  # at a contact change: leave it by 1 us, then watch again
            hop = solve_ivp(
                rhs, (t0, t0 + 1e-6), x, method="Radau", rtol=1e-11, atol=1e-13, dense_output=True
            )
            pieces.append((t0, hop.t[-1], hop.sol))
            x, t0 = hop.y[:, -1], hop.t[-1]
    out = np.empty((4, t_out.size))
    for k, t in enumerate(t_out):
        a, b, f = next(piece for piece in pieces if piece[0] - 1e-12 <= t <= piece[1] + 1e-12)
        out[:, k] = f(min(max(t, a), b))
    return out


def test_unilateral_tyre_matches_an_event_located_reference():
    """The exact unilateral tyre (``--exact``) on the paper's bare 6 cm step, where the wheel
    leaves the road for about 44 ms, against the Radau reference.

    The loop's RK4 (4 sub-steps of 0.25 ms) is only first-order accurate across the kinks of
    the contact force, so its error is not the smooth-case 1e-11. Its own estimate is the
    difference from 16 sub-steps (Richardson: the error of 4 sub-steps is about that
    difference, since 16 sub-steps are more accurate); the bound is twice that plus the
    reference's error (rtol 1e-11, below 1e-9 relative). Measured: 2.1e-7 (zs) against a
    self-estimate of 1.8e-7.
    """
    road = make_road("step", 2.0, DT)
    ref = _reference_unilateral(road)
    exact = PARAMS
    coarse = simulate(make_loop("passive", exact, n_sub=4, smooth=False), road, exact)
    fine = simulate(make_loop("passive", exact, n_sub=16, smooth=False), road, exact)
    assert np.any(coarse["dyn_tyre_load"] <= -STATIC)  # the case tests lift-off at all
    for name, row in (("zs", 0), ("zu", 2)):
        own = _rel_rms(coarse[name], fine[name])
        err = _rel_rms(coarse[name], ref[row])
        assert err <= 2 * own + 1e-9, (name, err, own)


def test_smooth_corner_is_close_to_the_exact_contact_and_never_pulls():
    """The smooth corner (C1 ramp over 5 % of the static load) changes the contact force by
    at most 1.25 % of the static load, and only while the contact force is within 5 % of
    zero: on the bare step it moves zs by 1.5e-5 relative RMS (measured); a missing corner
    (linear tyre) moves it by 1.3e-2. Bound 1e-3. The contact force is never a pull: the
    dynamic load never goes below -static (off the road), by more than 1e-9 N of rounding."""
    road = make_road("step", 2.0, DT)
    smooth = simulate(make_loop("passive", PARAMS), road, PARAMS)
    exact = simulate(make_loop("passive", PARAMS, smooth=False), road, PARAMS)
    linear = simulate(make_loop("passive", LINEAR), road, LINEAR)
    assert _rel_rms(smooth["zs"], exact["zs"]) < 1e-3
    assert _rel_rms(linear["zs"], exact["zs"]) > 1e-2
    assert np.min(smooth["dyn_tyre_load"]) >= -STATIC - 1e-9
    assert np.min(linear["dyn_tyre_load"]) < -1.5 * STATIC  # the linear tyre pulls


def test_linear_tyre_step_tells_compression_from_lift_off():
    """With the paper's linear tyre, the bare 6 cm step (a 1 ms ramp) compresses the tyre by
    almost the whole step before the wheel moves: k_t 0.06 / static load = 3.331 (closed
    form), less the wheel's motion during the ramp (its acceleration k_t 0.06 / m_u for 1 ms
    moves it by ~1e-4 m: 0.2 %). The largest *unloading*, the one-sided lift-off ratio, is
    that of python-control's linear response of eq. (1), 1.78: two different numbers, the
    old two-sided metric reported the first as lift-off."""
    road = make_road("step", 5.0, DT)
    res = simulate(make_loop("passive", LINEAR), road, LINEAR)
    m = ride_metrics(
        res.t,
        res["zs"],
        res["zu"],
        res["zr"],
        res["zs_ddot"],
        res["force"],
        LINEAR.m_s,
        LINEAR.m_u,
        LINEAR.k_t,
        dyn_tyre_load=res["dyn_tyre_load"],
    )
    closed_form = LINEAR.k_t * 0.06 / STATIC
    assert m["peak_tyre_compression_ratio"] == pytest.approx(closed_form, rel=2e-3)
    p = LINEAR
    a = np.array(
        [
            [0, 1, 0, 0],
            [-p.k_s / p.m_s, -p.b_s / p.m_s, p.k_s / p.m_s, p.b_s / p.m_s],
            [0, 0, 0, 1],
            [p.k_s / p.m_u, p.b_s / p.m_u, -(p.k_s + p.k_t) / p.m_u, -p.b_s / p.m_u],
        ]
    )
    b = np.array([[0.0], [0.0], [0.0], [p.k_t / p.m_u]])
    c = np.array([[0.0, 0.0, 1.0, 0.0]])
    zu = np.asarray(control.forced_response(control.ss(a, b, c, 0), road.t, road.z_r).outputs)
    lift_ref = float(np.max(p.k_t * (zu - road.z_r))) / STATIC
    # the same linear response as tests/test_plant.py (1e-9 relative): the ratios agree to 1e-6
    assert m["lift_off_ratio"] == pytest.approx(lift_ref, rel=1e-6)
    assert m["lift_off_ratio"] == pytest.approx(1.78, abs=0.01)
    assert m["peak_tyre_compression_ratio"] == pytest.approx(3.33, abs=0.01)


def test_lift_off_time_counts_the_time_off_the_road():
    """Unilateral tyre: on the bare step the wheel is off the road for tens of ms (lift-off
    ratio > 1 at those samples), on the 1 - cos bump it never leaves (ratio < 1, time 0)."""
    for name, off in (("step", True), ("bump", False)):
        road = make_road(name, 2.0, DT)
        res = simulate(make_loop("passive", PARAMS), road, PARAMS)
        m = ride_metrics(
            res.t,
            res["zs"],
            res["zu"],
            res["zr"],
            res["zs_ddot"],
            res["force"],
            PARAMS.m_s,
            PARAMS.m_u,
            PARAMS.k_t,
            dyn_tyre_load=res["dyn_tyre_load"],
        )
        airborne = np.sum(PARAMS.k_t * (res["zu"] - res["zr"]) >= STATIC) * DT
        assert m["lift_off_time"] == pytest.approx(airborne, abs=1e-12)
        assert (m["lift_off_time"] > 0.02) == off
        assert (m["lift_off_ratio"] > 1) == off
