"""Plant and closed-loop numerics against independent references.

References are built here, by hand, from the paper's equation (1) and MODEL_NOTES sec. 1-2:

- the passive quarter car as a linear state space simulated with python-control;
- the undamped two-mass eigenfrequencies in closed form;
- the hydraulic actuator with the discrete PI force loop as a Python right-hand side
  integrated with scipy's Radau between control samples, the PI reimplemented in Python.

Only the public entry points of ``models`` are used (``make_loop``, ``simulate``,
``quarter_car``, ``make_road``, ``get_params``); the smoothing constants ``EPS_XV`` and
``EPS_P`` are imported from :mod:`models.plant` so that the reference integrates the same
(smooth) equations.
"""

from __future__ import annotations

import math

import casadi as ca
import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from suspension_study.models.catalog import make_loop
from suspension_study.models.parameters import PARAM_NAMES, get_params
from suspension_study.models.plant import EPS_P, EPS_XV, P_SCALE, X_SCALE, quarter_car
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import SimulationError, simulate

DT = 1e-3  # s, control period and road sample spacing (1 kHz)
PARAM_SETS = ("paper", "alleyne1995")

#: The paper's nominal PI gains under the documented normalisation (models/controllers.py):
#: Kp = 1, Ki = 0.5 1/s, force scale f_max = 2000 N, valve current limit i_max = 0.1 A.
#: They are passed explicitly so the test does not depend on the defaults.
#: The paper's force loop (no load-flow compensation).
PI_GAINS = {"Kp": 1.0, "Ki": 0.5, "f_max": 2000.0, "i_max": 0.1, "K_ff": 0.0}


def rel_rms(actual: np.ndarray, reference: np.ndarray) -> float:
    """RMS(actual - reference) / RMS(reference)."""
    diff = np.asarray(actual, float) - np.asarray(reference, float)
    return float(np.sqrt(np.mean(diff**2)) / np.sqrt(np.mean(np.asarray(reference) ** 2)))


def hand_state_space(params) -> tuple[np.ndarray, np.ndarray]:
    """A, B of eq. (1) with f_a = 0: states [zs, zs_dot, zu, zu_dot], input z_r (by hand).

    m_s zs'' = -k_s (zs - zu) - b_s (zs' - zu')
    m_u zu'' =  k_s (zs - zu) + b_s (zs' - zu') - k_t (zu - z_r)
    """
    ms, mu = params.m_s, params.m_u
    ks, bs, kt = params.k_s, params.b_s, params.k_t
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-ks / ms, -bs / ms, ks / ms, bs / ms],
            [0.0, 0.0, 0.0, 1.0],
            [ks / mu, bs / mu, -(ks + kt) / mu, -bs / mu],
        ]
    )
    b = np.array([[0.0], [0.0], [0.0], [kt / mu]])
    return a, b


def jacobian_at_rest(p_vec: np.ndarray) -> np.ndarray:
    """d rhs / d x of models.plant.quarter_car() at x = 0, f_a = 0, z_r = 0 (CasADi AD)."""
    plant = quarter_car()
    x = ca.SX.sym("x", plant.nx)
    u = ca.SX.sym("u", plant.nu)
    z_r = ca.SX.sym("z_r")
    p = ca.SX.sym("p", len(PARAM_NAMES))
    dfdx = ca.jacobian(plant.rhs(x, u, z_r, p), x)
    jac = ca.Function("quarter_car_jac_x", [x, u, z_r, p], [dfdx])
    return np.array(jac(np.zeros(plant.nx), np.zeros(plant.nu), 0.0, p_vec))


# ------------------------------------------------------------------ passive vs python-control


@pytest.mark.parametrize("road_name", ["step", "sine"])
def test_passive_matches_python_control_forced_response(road_name: str) -> None:
    """Passive closed loop == hand-built LTI model of eq. (1) under python-control.

    Both sides see the same input between samples: control.forced_response assumes the input
    is linear between the time points (first-order hold, exact discretisation), and the
    closed loop interpolates the road linearly between control samples in every RK4
    sub-step. The 6 cm step thus becomes a 1 ms ramp on both sides.

    Tolerance: relative RMS error < 1e-5 for zs, zu, zs_ddot (the requirement). What is left
    is the RK4 error at h = 0.25 ms, |h*lambda| <= 0.015 for the 9.4 Hz wheel hop, i.e. a
    local error ~ (h lambda)^5/120 ~ 1e-11; measured 1e-11 .. 1.5e-9.

    The reference is eq. (1), the linear tyre: the plant is built with ``tyre = 'linear'``
    (the 6 cm step unloads the wheel beyond its static load, where the default unilateral
    tyre leaves the road; tests/test_tyre.py checks that one).
    """
    params = get_params("paper").with_values(tyre="linear")
    road = make_road(road_name, 5.0, DT)
    a, b = hand_state_space(params)
    c = np.vstack([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], a[1]])  # zs, zu, zs_ddot
    d = np.zeros((3, 1))  # zs_ddot does not feed through z_r
    ref = control.forced_response(control.ss(a, b, c, d), road.t, road.z_r)
    y_ref = np.asarray(ref.outputs)[:, :-1]  # simulator outputs are at t_0 .. t_{N-1}

    res = simulate(make_loop("passive", params), road, params)
    np.testing.assert_array_equal(res.t, road.t[:-1])
    for i, name in enumerate(("zs", "zu", "zs_ddot")):
        err = rel_rms(res[name], y_ref[i])
        assert err < 1e-5, f"{road_name} {name}: relative RMS error {err:.3g}"


# ------------------------------------------------------------------ Jacobian and frequencies


@pytest.mark.parametrize("set_name", PARAM_SETS)
def test_casadi_jacobian_at_rest_equals_hand_built_a(set_name: str) -> None:
    """CasADi Jacobian of quarter_car().rhs at rest == A of eq. (1) written by hand.

    Tolerance 1e-12 relative per entry (atol 0): the model is linear, so the AD Jacobian is
    the same few divisions; only rounding in a different operation order may differ
    (measured: bit-identical).
    """
    params = get_params(set_name)
    a, _ = hand_state_space(params)
    jac = jacobian_at_rest(params.to_vector())
    np.testing.assert_allclose(jac, a, rtol=1e-12, atol=0.0)


def undamped_frequencies_hz(ms: float, mu: float, ks: float, kt: float) -> tuple[float, float]:
    """Two-mass undamped eigenfrequencies from det(K - w^2 M) = 0, in Hz (closed form).

    M = diag(m_s, m_u), K = [[k_s, -k_s], [-k_s, k_s + k_t]] gives the quadratic in w^2
        m_s m_u w^4 - (m_s (k_s + k_t) + m_u k_s) w^2 + k_s k_t = 0.
    The larger root uses the + sign, the smaller one Vieta's formula (no cancellation).
    """
    qa = ms * mu
    qb = ms * (ks + kt) + mu * ks
    qc = ks * kt
    w2_high = (qb + math.sqrt(qb * qb - 4.0 * qa * qc)) / (2.0 * qa)
    w2_low = qc / (qa * w2_high)
    return math.sqrt(w2_low) / (2 * math.pi), math.sqrt(w2_high) / (2 * math.pi)


def test_undamped_eigenfrequencies_closed_form() -> None:
    """Eigenvalues of the CasADi Jacobian with b_s = 0 are +-j w of the closed form.

    Tolerance 1e-9 relative: a 4x4 eigenvalue problem with well separated purely imaginary
    pairs (7.3 and 59 rad/s) is accurate to ~1e-14; measured ~1e-15. The real parts must be
    ~0 (undamped): below 1e-9 * |w|.

    The paper set's closed-form frequencies are 1.1607 Hz (body) and 9.4293 Hz (wheel hop);
    the expected 1.17 Hz and 9.36 Hz are met within 1 % (0.79 % and 0.74 % off).
    """
    params = get_params("paper")
    p_vec = params.to_vector().copy()
    p_vec[PARAM_NAMES.index("b_s")] = 0.0  # PlantParams forbids b_s = 0; the Function does not
    eig = np.linalg.eigvals(jacobian_at_rest(p_vec))
    f_body, f_wheel = undamped_frequencies_hz(params.m_s, params.m_u, params.k_s, params.k_t)

    omega = np.sort(np.abs(eig.imag))
    assert np.max(np.abs(eig.real)) <= 1e-9 * omega.max()
    expected = np.array([f_body, f_body, f_wheel, f_wheel]) * 2 * math.pi
    np.testing.assert_allclose(omega, expected, rtol=1e-9)

    # Textbook values for this car (within 1 %, the brief's rounding).
    assert f_body == pytest.approx(1.17, rel=0.01)
    assert f_wheel == pytest.approx(9.36, rel=0.01)


# ------------------------------------------------------- actuator + PI force loop vs Radau


def hydraulic_rhs(params, i_v: float):
    """Unscaled Python right-hand side (MODEL_NOTES sec. 1), states [zs, zs', zu, zu', p_L, x_v].

    dp_L/dt = -beta p_L - alpha A (zs' - zu') + gamma x_v sqrt(P_s - sgn(x_v) p_L), f_a = A p_L,
    dx_v/dt = (k_v i_v - x_v)/tau, zero road. The smooth sign tanh(x_v/EPS_XV) and smooth root
    sqrt((d + sqrt(d^2 + EPS_P^2))/2), with the EPS values of models.plant.
    """
    ms, mu, ks, bs, kt = params.m_s, params.m_u, params.k_s, params.b_s, params.k_t
    area, p_s, alpha, beta = params.A, params.P_s, params.alpha, params.beta
    gamma, tau, k_v = params.gamma, params.tau, params.k_v

    def rhs(_t: float, s: np.ndarray) -> list[float]:
        zs, vs, zu, vu, p_l, x_v = s
        f_a = area * p_l
        f_susp = ks * (zs - zu) + bs * (vs - vu)
        drop = p_s - math.tanh(x_v / EPS_XV) * p_l
        root = math.sqrt(0.5 * (drop + math.sqrt(drop * drop + EPS_P * EPS_P)))
        return [
            vs,
            (f_a - f_susp) / ms,
            vu,
            (f_susp - f_a - kt * zu) / mu,
            -beta * p_l - alpha * area * (vs - vu) + gamma * x_v * root,
            (k_v * i_v - x_v) / tau,
        ]

    return rhs


def reference_force_loop(
    params, t: np.ndarray, ref: np.ndarray, gains: dict, rtol: float = 1e-10
) -> dict:
    """Hybrid reference: discrete PI (held over each sample) + Radau between samples.

    PI as documented in models/controllers.py: command saturated to +-f_max,
    e_n = (cmd - f_a)/f_max, i_v = i_max sat(Kp e_n + q, -1, 1),
    q <- clip(q + Ki Ts e_n, -1, 1) (hard integrator clamp). ``sat`` is the C1 saturation
    documented in models/smooth.py (quadratic blend of half-width 5 % of the half-range
    centred on each bound), written out here independently. Outputs are sampled at
    t_0 .. t_{N-1}.
    """

    def sat(v: float, lo: float, hi: float) -> float:
        h = 0.05 * (hi - lo) / 2

        def ramp(x: float) -> float:
            return (min(max(x, -h), h) + h) ** 2 / (4 * h) + max(x - h, 0.0)

        up = lo + ramp(v - lo)  # smooth max(v, lo)
        return up - ramp(up - hi)  # smooth min(., hi)

    kp, ki, f_max, i_max = gains["Kp"], gains["Ki"], gains["f_max"], gains["i_max"]
    k_ff = gains["K_ff"]
    ts = t[1] - t[0]
    rhs0 = hydraulic_rhs(params, 0.0)  # accelerations do not depend on the valve current
    # atol per state: 1e-12 m, 1e-11 m/s, 1e-3 Pa, 1e-13 m (about 1e-9 of each signal's size)
    atol = np.array([1e-12, 1e-11, 1e-12, 1e-11, 1e-3, 1e-13]) * (rtol / 1e-10)
    s = np.zeros(6)
    q = 0.0
    rows = []
    for k in range(t.size - 1):
        f_a = params.A * s[4]
        cmd = sat(ref[k], -f_max, f_max)
        e_n = (cmd - f_a) / f_max
        i_ff = 0.0
        if k_ff:
            # load-flow compensation as docs/MODEL.md sec. 4 writes it, from the nominal set
            d = rhs0(0.0, s)
            v, a_rel, p_l = s[1] - s[3], d[1] - d[3], s[4]
            lead = params.tau + ts / 2
            q_dem = v + lead * a_rel + params.beta / (params.alpha * params.A) * p_l
            drop = params.P_s - math.tanh(q_dem / 1e-3) * p_l
            floor = 0.1 * params.P_s
            root = math.sqrt(0.5 * (drop + math.sqrt(drop * drop + floor * floor)))
            i_ff = params.alpha * params.A / (params.gamma * params.k_v) * q_dem / root
        i_v = i_max * sat(kp * e_n + q + k_ff * i_ff / i_max, -1.0, 1.0)
        q = min(max(q + ki * ts * e_n, -1.0), 1.0)
        rows.append((s[0], f_a, i_v))
        sol = solve_ivp(
            hydraulic_rhs(params, i_v), (t[k], t[k + 1]), s, method="Radau", rtol=rtol, atol=atol
        )
        assert sol.success, sol.message
        s = sol.y[:, -1]
    zs, force, i_v = np.array(rows).T
    return {"zs": zs, "force": force, "i_v": i_v}


def force_command(kind: str, t: np.ndarray) -> np.ndarray:
    """Force command in N at the sample instants."""
    if kind == "sine":
        return 1000.0 * np.sin(2 * np.pi * 2.0 * t)  # 1000 N at 2 Hz
    # 2500 N from 0.05 s (clipped to f_max = 2000 N, the valve current saturates at i_max),
    # then a 1000 N, 2 Hz sine from 0.3 s (a -2000 N jump of the command).
    return np.where(
        t < 0.05, 0.0, np.where(t < 0.3, 2500.0, 1000.0 * np.sin(2 * np.pi * 2.0 * (t - 0.3)))
    )


#: The reference's own error, relative RMS: its Radau tolerance rtol = 1e-10 with a factor 10
#: for the accumulation over the run. Measured when written: the reference at rtol = 1e-9
#: differs from the one at 1e-10 by at most 1.0e-9 on the force (the paper's saturating
#: case; 1e-13 to 1.4e-10 in the others), so the 1e-10 reference is within about 1e-10.
REFERENCE_ERROR = 10 * 1e-10


@pytest.mark.parametrize("design", ["paper-loop", "designed"])
@pytest.mark.parametrize("kind", ["sine", "saturating"])
@pytest.mark.parametrize("set_name", PARAM_SETS)
def test_force_loop_matches_radau_reference(set_name: str, kind: str, design: str) -> None:
    """'force-tracking' closed loop (RK4, 4 sub-steps) == Python hybrid reference (Radau).

    0.5 s, zero road, 1 kHz control. The two differ by the simulator's RK4 error and the
    reference's own error; both are bounded here, not pinned: the RK4 error of the 4-sub-step
    run is below ``|y(4) - y(8)|`` times 1 / (1 - 2^-p) for a method of order p, which is at
    most 3 for p >= 0.6 (RK4 is of order 4 on the smooth parts; around the valve's swing
    through x_v = 0 after the paper's -2000 N command jump it converges like order 2:
    2.3e-5, 5.5e-6, 2.0e-6 with 4, 8, 16 sub-steps), and the reference's error is
    :data:`REFERENCE_ERROR`. The test asks the relative RMS error of force and zs to stay
    below ``3 |y(4) - y(8)| + REFERENCE_ERROR`` (measured: the error equals |y(4) - y(8)| to
    within 40 %, from 6.8e-11 to 2.3e-5). The realistic bug this must catch: the PI
    integrator updated before it is used (q <- q + Ki Ts e_n, then u_n = Kp e_n + q)
    changes the force by a relative 5.9e-5 on the paper sine, where the bound is 8e-9; a
    wrong sign or constant in the compensation (a 1 % error of ff_flow changes the force by
    ~1e-3 relative) fails by orders of magnitude.
    """
    params = get_params(set_name)
    road = make_road("step", 0.5, DT, height=0.0)  # zero road
    ref = force_command(kind, road.t)
    loop = make_loop("force-tracking", params)
    if design == "paper-loop":
        gains = PI_GAINS
    else:  # the designed loop with the compensation, gains as the design gives them
        gains = {k: loop.controller.default_gains()[k] for k in ("Kp", "Ki", "f_max", "i_max")}
        gains["K_ff"] = loop.controller.default_gains()["K_ff"]
        assert gains["K_ff"] > 0
    res = simulate(loop, road, params, gains, ref=ref)
    finer = simulate(make_loop("force-tracking", params, n_sub=8), road, params, gains, ref=ref)
    expected = reference_force_loop(params, road.t, ref, gains)

    if kind == "saturating" and design == "paper-loop":  # the PI's saturations are exercised
        # the valve current enters the blend of its C1 saturation (within 5 % of i_max; with
        # Kp = 1 and |e_n| <= 1 it reaches i_max*(1 - 0.05/4), not i_max itself)
        assert np.max(np.abs(expected["i_v"])) >= gains["i_max"] * (1 - 0.05)
        np.testing.assert_allclose(res["force_cmd"].max(), gains["f_max"], rtol=1e-12)
    for name in ("force", "zs"):
        err = rel_rms(res[name], expected[name])
        tol = 3 * rel_rms(res[name], finer[name]) + REFERENCE_ERROR
        assert err < tol, f"{set_name} {kind} {name}: relative RMS error {err:.3g} >= {tol:.3g}"


# ------------------------------------------------------------------ smooth vs exact valve


#: Relative RMS tolerance of smooth vs exact valve terms, per parameter set (see the test).
SMOOTH_TOL = {"paper": 1e-4, "alleyne1995": 5e-2}


@pytest.mark.parametrize("road_name", ["step", "sine"])
@pytest.mark.parametrize("controller", ["force-tracking", "skyhook"])
@pytest.mark.parametrize("set_name", PARAM_SETS)
def test_smooth_and_exact_valve_terms_agree(set_name: str, controller: str, road_name) -> None:
    """Smooth (tanh, smooth root) and exact (sign, sqrt(max(.,0))) valve terms agree.

    Default road scenarios (5 s, 1 kHz, 4 sub-steps), designed force loop, force command 0
    for force-tracking.

    Compared: relative RMS difference of zs and zs_ddot; of the force where it is a signal
    (RMS > 100 N), else its absolute RMS difference (N). With zero command the compensated
    loop is transparent (force RMS 1-5 N with the paper set), so a relative force error is
    meaningless there; the absolute bound 0.1 N is 2 % of that force (measured 5e-3 N on the
    step, 1.5e-2 N on the sine).
    - paper: 1e-4. The pressure drop stays above 0.5 P_s >> EPS_P, so the smooth root differs
      by ~(EPS_P/d)^2/8 < 1e-4 relative; the sign differs only while |x_v| < a few EPS_XV.
      Measured <= 1.5e-5 (zs, zs_ddot), 4.3e-5 (skyhook force): the compensated valve
      crosses x_v = 0 with the piston, more often than the paper's loop did (<= 9.9e-6).
    - alleyne1995: 5e-2. With the 10x stiffer oil column the load pressure exceeds the supply
      pressure (hydraulic lock). There the exact flow is 0 while the smooth root is
      ~EPS_P/(2 sqrt|d|), a small flow the 1/s leakage does not wash out. Measured up to
      2.4e-2 (skyhook sine force; 4.4e-3 with the paper's uncompensated loop, which locks
      less often); the designed loop for this set is flagged fragile (docs/MODEL.md).

    The tyre is the linear one, so that only the valve terms differ (the smooth corner of the
    unilateral tyre is checked in tests/test_tyre.py).
    """
    params = get_params(set_name).with_values(tyre="linear")
    road = make_road(road_name, 5.0, DT)
    smooth = simulate(make_loop(controller, params, smooth=True), road, params)
    exact = simulate(make_loop(controller, params, smooth=False), road, params)
    tol = SMOOTH_TOL[set_name]
    for name in ("zs", "zs_ddot"):
        err = rel_rms(smooth[name], exact[name])
        assert err < tol, f"{name}: relative RMS difference {err:.3g}"
    if np.sqrt(np.mean(exact["force"] ** 2)) > 100.0:
        err = rel_rms(smooth["force"], exact["force"])
        assert err < tol, f"force: relative RMS difference {err:.3g}"
    else:
        diff = np.sqrt(np.mean((smooth["force"] - exact["force"]) ** 2))
        assert diff < 0.1, f"force: RMS difference {diff:.3g} N"


# ------------------------------------------------------------------ zero road keeps rest


@pytest.mark.parametrize("set_name", PARAM_SETS)
@pytest.mark.parametrize("controller", ["passive", "skyhook", "lqr", "af", "af-afc"])
def test_zero_road_keeps_every_loop_at_rest(controller: str, set_name: str) -> None:
    """Zero road, zero reference: every signal stays at 0 and the controller state at x0.

    Tolerance 1e-12 in SI units, with p_L and x_v taken on the state scales P_SCALE = 1e7 Pa
    and X_SCALE = 1e-3 m (a bound of 1e-12 Pa would be 1e-19 of the supply pressure). The
    fuzzy outer loops output ~1e-14 N at the origin (rounding in the rule sums), which gives
    p_L ~ 2e-10 Pa; everything else is ~1e-14 or below, and exactly 0 for passive, skyhook
    and lqr. m_est (AF2's mass estimate, kg) is not a motion signal: it sits at its
    initial value at rest and is only checked to stay constant.
    """
    params = get_params(set_name)
    road = make_road("step", 1.0, DT, height=0.0)
    res = simulate(make_loop(controller, params), road, params)
    scale = {"p_L": P_SCALE, "x_v": X_SCALE}
    for name in res.output_names:
        values = res[name]
        if name == "m_est":
            assert np.ptp(values) == 0.0
            continue
        peak = float(np.max(np.abs(values))) / scale.get(name, 1.0)
        assert peak < 1e-12, f"{controller} {name}: {peak:.3g}"
    drift = np.max(np.abs(res.states - res.states[:, :1]))
    assert drift < 1e-12


# ------------------------------------------------------------------ RK4 sub-step check


def rk4_gain(z: np.ndarray) -> np.ndarray:
    """|R(z)| of the classic RK4 stability polynomial 1 + z + z^2/2 + z^3/6 + z^4/24."""
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def test_rk4_amplification_refuses_a_too_long_substep() -> None:
    """One 20 ms RK4 step is unstable for the valve (tau = 4.6 ms): simulate refuses it."""
    params = get_params("paper")
    loop = make_loop("force-tracking", params, ts=0.02, n_sub=1)
    assert loop.rk4_amplification(params) > 1.0
    road = make_road("step", 1.0, 0.02)
    with pytest.raises(SimulationError, match="substeps"):
        simulate(loop, road, params)


@pytest.mark.parametrize("set_name", PARAM_SETS)
@pytest.mark.parametrize(
    "controller", ["passive", "force-tracking", "skyhook", "lqr", "af", "af-afc"]
)
def test_rk4_amplification_accepts_the_defaults(controller: str, set_name: str) -> None:
    """1 kHz with 4 sub-steps is stable for every loop and both parameter sets."""
    params = get_params(set_name)
    loop = make_loop(controller, params)
    assert loop.rk4_amplification(params) <= 1.0


def test_rk4_amplification_of_the_passive_plant_matches_hand_a() -> None:
    """rk4_amplification of the passive loop == max |R(h lambda)| of the hand-built A.

    Tolerance 1e-12 relative: same polynomial, eigenvalues of the same matrix (see the
    Jacobian test), only rounding differs. Checked at the default h = 0.25 ms and at a
    20 ms single step, where the passive car is still stable (|h lambda| ~ 1.2 < 2.8).
    """
    params = get_params("paper")
    a, _ = hand_state_space(params)
    lam = np.linalg.eigvals(a)
    for ts, n_sub in ((1e-3, 4), (0.02, 1)):
        loop = make_loop("passive", params, ts=ts, n_sub=n_sub)
        expected = float(np.max(rk4_gain(lam * ts / n_sub)))
        assert loop.rk4_amplification(params) == pytest.approx(expected, rel=1e-12)
    road = make_road("step", 1.0, 0.02)
    simulate(make_loop("passive", params, ts=0.02, n_sub=1), road, params)  # accepted
