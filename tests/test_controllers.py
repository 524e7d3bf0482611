"""Tests of the controllers: adaptive fuzzy system, AFC, LQR, PI force loop, gains and CLI.

Every reference is computed here independently of the code under test:

- eq. (6) of the paper (Gaussian memberships, product inference, centre-average
  defuzzifier) written out with numpy, and again as a separate CasADi expression whose
  gradient comes from CasADi's AD (``ca.gradient``), checked in turn by central finite
  differences;
- the quarter car of eq. (1) and the ride-comfort cost of MODEL_NOTES sec. 6 written out by
  hand, with python-control's ``lqr`` as the Riccati solver;
- the AFC relations of MODEL_NOTES sec. 4 (Q' = f_a' - m'a', one-sample-delay pole
  1 - m'/m_s) evaluated on measurements built by hand from eq. (1), and a numpy simulation of
  the quarter car (ZOH discretisation with ``scipy.linalg.expm``).

Measured values quoted in comments were measured on this machine (casadi 3.8, numpy 2.4,
python-control 0.10) when the tests were written.
"""

from __future__ import annotations

import json
import math

import casadi as ca
import control
import numpy as np
import pandas as pd
import pytest
import scipy.linalg
from scipy.integrate import cumulative_trapezoid

from suspension_study.models import fuzzy, registry
from suspension_study.models.catalog import make_controller, make_loop
from suspension_study.models.controllers import (
    MEAS_NAMES,
    ControllerError,
    af,
    af_afc,
)
from suspension_study.models.lqr import DEFAULT_WEIGHTS, lqr_design
from suspension_study.models.parameters import PARAMETER_SETS, get_params
from suspension_study.models.roads import ROAD_NAMES, Road, make_road
from suspension_study.models.simulator import simulate
from suspension_study.study import cli
from suspension_study.study.force_tracking import run_force_tracking
from suspension_study.study.runs import RunSettings, run_controller
from tests import fdcheck

PAPER = get_params("paper")
PARAM_SET_NAMES = tuple(PARAMETER_SETS)  # ('paper', 'alleyne1995')
TS = 1e-3
N_RULES, N_INPUTS = 9, 2  # the controllers' rule base (3 sets per input, 2 inputs)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# ----------------------------------------------------------------------------- references


def ts_numpy(x, ybar, xbar, sigma):
    """Eq. (6) by hand: f = sum_l ybar_l prod_i exp(-((x_i - xbar_il)/sigma_il)^2) / sum_l z_l.

    Written as a literal product of one-dimensional memberships (the implementation sums the
    exponents instead), so agreement is not a copy of the same expression.
    """
    x = np.asarray(x, dtype=float)
    mu = np.exp(-(((x[None, :] - xbar) / sigma) ** 2))  # (M, n) memberships
    z = np.prod(mu, axis=1)  # product inference
    return float(np.dot(ybar, z) / np.sum(z)), z


def split_theta(theta, m, n):
    """Unpack theta = [ybar (M), xbar (M*n, row-major by rule), sigma (M*n)] by hand."""
    theta = np.asarray(theta, dtype=float).ravel()
    return theta[:m], theta[m : m + m * n].reshape(m, n), theta[m + m * n :].reshape(m, n)


def ts_casadi_expression(x, theta, m, n):
    """Eq. (6) as a CasADi expression written here (independent of models.fuzzy)."""
    num = 0
    den = 0
    for l in range(m):
        z = 1
        for i in range(n):
            xb = theta[m + l * n + i]
            sg = theta[m + m * n + l * n + i]
            z = z * ca.exp(-(((x[i] - xb) / sg) ** 2))
        num = num + theta[l] * z
        den = den + z
    return num / den


def random_theta(rng, m, n, y_lim=0.8, s_lo=0.3, s_hi=1.0):
    """Random parameters: ybar in +-y_lim, xbar in [-1, 1], sigma in [s_lo, s_hi] (> 0)."""
    ybar = rng.uniform(-y_lim, y_lim, m)
    xbar = rng.uniform(-1.0, 1.0, (m, n))
    sigma = rng.uniform(s_lo, s_hi, (m, n))
    return np.concatenate([ybar, xbar.ravel(), sigma.ravel()])


def fuzzy_functions(m, n):
    """models.fuzzy evaluate/update wrapped as numeric CasADi Functions (code under test)."""
    x = ca.SX.sym("x", n)
    th = ca.SX.sym("th", fuzzy.n_theta(m, n))
    fmd = ca.SX.sym("fmd")
    rate = ca.SX.sym("rate")
    f, _, _ = fuzzy.evaluate([x[i] for i in range(n)], th, m, n)
    new = fuzzy.update([x[i] for i in range(n)], th, fmd, rate, m, n)
    f_fun = ca.Function("f", [x, th], [f])
    u_fun = ca.Function("u", [x, th, fmd, rate], [new])
    return f_fun, u_fun


def reference_gradient_functions(m, n):
    """AD gradient of e = 0.5*(f - d)^2 w.r.t. theta, with f from ts_casadi_expression."""
    x = ca.SX.sym("x", n)
    th = ca.SX.sym("th", fuzzy.n_theta(m, n))
    d = ca.SX.sym("d")
    f = ts_casadi_expression(x, th, m, n)
    e = 0.5 * (f - d) ** 2
    f_fun = ca.Function("f_ref", [x, th], [f])
    return f_fun, ca.Function("grad_e", [x, th, d], [ca.gradient(e, th)])


def meas_vector(**values):
    """A measurement vector in MEAS_NAMES order (missing entries 0)."""
    unknown = set(values) - set(MEAS_NAMES)
    assert not unknown, unknown
    return np.array([float(values.get(k, 0.0)) for k in MEAS_NAMES])


def suspension_force(p, zs, zs_dot, zu, zu_dot):
    """Passive suspension force on the body, eq. (1), N."""
    return -p.k_s * (zs - zu) - p.b_s * (zs_dot - zu_dot)


def quarter_car_matrices(p):
    """Continuous quarter car of eq. (1), x = [zs, zs_dot, zu, zu_dot], input f_a, road z_r."""
    ms, mu, ks, bs, kt = p.m_s, p.m_u, p.k_s, p.b_s, p.k_t
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-ks / ms, -bs / ms, ks / ms, bs / ms],
            [0.0, 0.0, 0.0, 1.0],
            [ks / mu, bs / mu, -(ks + kt) / mu, -bs / mu],
        ]
    )
    b = np.array([0.0, 1.0 / ms, 0.0, -1.0 / mu])
    return a, b


def flat_road(duration, dt=TS):
    t = np.arange(round(duration / dt) + 1) * dt
    return Road("flat", t, np.zeros_like(t), {"name": "flat"})


# -------------------------------------------------------------------- AF output, eq. (6)


@pytest.mark.parametrize(("m", "n", "seed"), [(9, 2, 0), (9, 2, 1), (5, 3, 2), (4, 1, 3)])
def test_fuzzy_output_equals_eq6_by_hand(m, n, seed):
    """models.fuzzy.evaluate == eq. (6) by numpy, random theta (sigma > 0), 20 input points.

    Tolerance 1e-14 relative to the magnitude sum_l |ybar_l| z_l / b of the weighted sum (the
    condition scale of the centre average: f itself can be near 0 by cancellation). Both
    sides differ only by rounding (product of exps vs exp of a sum, summation order), a few
    ulps; measured max 3.3e-16 (the plain |f_impl - f_ref|/|f_ref| reaches 1.1e-14 where f
    nearly cancels, which is why the scale above is used).
    """
    rng = np.random.default_rng(seed)
    f_fun, _ = fuzzy_functions(m, n)
    worst = 0.0
    for _ in range(4):
        theta = random_theta(rng, m, n, y_lim=1.0, s_lo=0.2, s_hi=1.5)
        ybar, xbar, sigma = split_theta(theta, m, n)
        for x in rng.uniform(-1.0, 1.0, (5, n)):
            f_ref, z = ts_numpy(x, ybar, xbar, sigma)
            scale = np.dot(np.abs(ybar), z) / np.sum(z)
            err = abs(float(f_fun(x, theta)) - f_ref) / scale
            worst = max(worst, err)
    assert worst <= 1e-14, worst


def test_af_controller_output_is_scaled_eq6():
    """The AF controller's f_outer = K_o1 * eq.(6)(clip(K_e e), clip(K_de de)) on its state.

    Same tolerance and reason as above (1e-14 relative to K_o1 * sum|ybar| z / b).
    """
    ctrl = af()
    rng = np.random.default_rng(7)
    gains = {"K_e": 12.0, "K_de": 0.8, "K_o1": 1500.0, "alpha_1": 0.0}
    g = ctrl.gain_vector(gains)
    for _ in range(10):
        theta = random_theta(rng, N_RULES, N_INPUTS, y_lim=1.0, s_lo=0.2, s_hi=1.0)
        ref = rng.uniform(-0.05, 0.05)
        zs = rng.uniform(-0.05, 0.05)
        e = ref - zs
        e_prev = e - rng.uniform(-1e-3, 1e-3)  # |de| <= 1 m/s -> |K_de de| < 1, unclipped
        xc = np.concatenate([theta, [e_prev, 0.0]])
        y = meas_vector(zs=zs)
        _, _, aux = ctrl.step(xc, y, ref, g)
        x = np.clip([gains["K_e"] * e, gains["K_de"] * (e - e_prev) / TS], -1.0, 1.0)
        ybar, xbar, sigma = split_theta(theta, N_RULES, N_INPUTS)
        f_ref, z = ts_numpy(x, ybar, xbar, sigma)
        scale = gains["K_o1"] * np.dot(np.abs(ybar), z) / np.sum(z)
        f_outer = float(aux[ctrl.extra_names.index("f_outer") + 1])
        assert abs(f_outer - gains["K_o1"] * f_ref) <= 1e-14 * scale


# ------------------------------------------------------------------- online update, eq. (8)


def _inactive_point(rng, m, n, u_fun, rate, fmd):
    """Random (x, theta) for which neither projection of the update is active."""
    for _ in range(100):
        theta = random_theta(rng, m, n, y_lim=0.8, s_lo=0.3, s_hi=1.0)
        x = rng.uniform(-1.0, 1.0, n)
        new = np.array(u_fun(x, theta, fmd, rate)).ravel()
        ybar_new, _, sigma_new = split_theta(new, m, n)
        if np.all(np.abs(ybar_new) < 0.95) and np.all(sigma_new > 1.5 * fuzzy.SIGMA_MIN):
            return x, theta, new
    raise AssertionError("no point with inactive projections found")


@pytest.mark.parametrize(("m", "n", "seed"), [(9, 2, 10), (9, 2, 11), (5, 3, 12)])
def test_update_is_steepest_descent_step(m, n, seed):
    """fuzzy.update == theta - a * grad e(theta), e = 0.5*(f - d)^2, d = f_old - (f - d).

    The gradient is taken (i) by CasADi AD of eq. (6) written in this file and (ii) by
    central finite differences of the numpy eq. (6). Tolerances, on the step relative to
    its largest entry:

    - AD: 1e-12. The two are the same mathematical quantity evaluated in different
      operation orders, so they differ by rounding only (measured 1.05e-14).
    - FD: the central differences' own error, measured at each point from the steps h,
      2h and h/2 (h = 1e-6; tests/fdcheck.py), times 3.
    """
    rng = np.random.default_rng(seed)
    _, u_fun = fuzzy_functions(m, n)
    f_ref_fun, grad_fun = reference_gradient_functions(m, n)
    rate, fmd = 0.05, 0.3
    for _ in range(5):
        x, theta, new = _inactive_point(rng, m, n, u_fun, rate, fmd)
        step = new - theta
        d = float(f_ref_fun(x, theta)) - fmd
        grad_ad = np.array(grad_fun(x, theta, d)).ravel()
        step_ad = -rate * grad_ad
        scale = np.max(np.abs(step_ad))
        assert scale > 1e-4  # the step is not trivially small
        ybar_ref, _, sigma_ref = split_theta(theta + step_ad, m, n)  # projections inactive
        assert np.all(np.abs(ybar_ref) < 1.0) and np.all(sigma_ref > fuzzy.SIGMA_MIN)
        assert np.max(np.abs(step - step_ad)) <= 1e-12 * scale

        def e_num(th, x=x, d=d):
            f, _ = ts_numpy(x, *split_theta(th, m, n))
            return 0.5 * (f - d) ** 2

        grad_fd, err = fdcheck.with_error(e_num, theta, np.full(theta.size, 1e-6))
        fdcheck.assert_matches(-step / rate, grad_fd.ravel(), err.ravel())


def test_update_projections_hold_for_a_big_step():
    """A forced huge step: sigma never below SIGMA_MIN, ybar within [-1, 1] (exactly).

    Also checks the projections were really active (some entries sit on the bounds).
    """
    rng = np.random.default_rng(20)
    _, u_fun = fuzzy_functions(N_RULES, N_INPUTS)
    hit_sigma = hit_y = False
    for _ in range(20):
        theta = random_theta(rng, N_RULES, N_INPUTS, y_lim=1.0, s_lo=0.1, s_hi=1.0)
        x = rng.uniform(-1.0, 1.0, N_INPUTS)
        for fmd in (-1.0, 1.0):
            new = np.array(u_fun(x, theta, fmd, 1e4)).ravel()
            ybar, _, sigma = split_theta(new, N_RULES, N_INPUTS)
            assert np.all(np.isfinite(new))
            assert np.all(sigma >= fuzzy.SIGMA_MIN)
            assert np.all((ybar >= -1.0) & (ybar <= 1.0))
            hit_sigma |= bool(np.any(sigma == fuzzy.SIGMA_MIN))
            hit_y |= bool(np.any(np.abs(ybar) == 1.0))
    assert hit_sigma and hit_y


def test_zero_learning_rate_leaves_parameters_bitwise_unchanged():
    """alpha = 0: theta_next is bit-for-bit theta (fuzzy.update and both AF controllers)."""
    rng = np.random.default_rng(30)
    _, u_fun = fuzzy_functions(N_RULES, N_INPUTS)
    for _ in range(10):
        theta = random_theta(rng, N_RULES, N_INPUTS, y_lim=1.0, s_lo=fuzzy.SIGMA_MIN, s_hi=1.0)
        x = rng.uniform(-1.0, 1.0, N_INPUTS)
        new = np.array(u_fun(x, theta, rng.uniform(-1, 1), 0.0)).ravel()
        assert new.tobytes() == theta.tobytes()

    nt = fuzzy.n_theta(N_RULES, N_INPUTS)
    y = meas_vector(zs=0.01, zs_dot=0.2, zu=-0.004, zu_dot=-0.3, zs_ddot=3.0, force=400.0)
    ctrl = af()
    xc = ctrl.x0.copy()
    xc[:nt] = random_theta(rng, N_RULES, N_INPUTS)
    xc_next, _, _ = ctrl.step(xc, y, 0.0, ctrl.gain_vector({"alpha_1": 0.0}))
    assert np.array(xc_next).ravel()[:nt].tobytes() == xc[:nt].tobytes()
    # ...and a positive rate does change it (the test above is not vacuous)
    xc_next, _, _ = ctrl.step(xc, y, 0.0, ctrl.gain_vector({"alpha_1": 0.1}))
    assert not np.array_equal(np.array(xc_next).ravel()[:nt], xc[:nt])

    ctrl = af_afc()
    xc = ctrl.x0.copy()
    xc[:nt] = random_theta(rng, N_RULES, N_INPUTS)
    xc[nt + 1 : 2 * nt + 1] = random_theta(rng, N_RULES, N_INPUTS)
    xc[2 * nt + 1] = 0.4  # previous normalised acceleration, so AF2's learning signal != 0
    g = ctrl.gain_vector({"alpha_1": 0.0, "alpha_2": 0.0})
    xc_next = np.array(ctrl.step(xc, y, 0.0, g)[0]).ravel()
    assert xc_next[:nt].tobytes() == xc[:nt].tobytes()
    assert xc_next[nt + 1 : 2 * nt + 1].tobytes() == xc[nt + 1 : 2 * nt + 1].tobytes()


def test_paper_printed_gradient_is_wrong_and_implementation_is_corrected():
    """Eq. (10)-(11) as printed (xbar in the denominators) differs from the AD gradient.

    The printed step is off by a large factor (difference > 10 % of the largest AD step
    entry; measured at least 400 %), while the implemented step matches AD to 1e-12 (see
    the descent test for the reason; measured 1.9e-14).
    """
    m, n = N_RULES, N_INPUTS
    rng = np.random.default_rng(40)
    _, u_fun = fuzzy_functions(m, n)
    _, grad_fun = reference_gradient_functions(m, n)
    rate, fmd = 0.05, 0.3
    for _ in range(5):
        x, theta, new = _inactive_point(rng, m, n, u_fun, rate, fmd)
        ybar, xbar, sigma = split_theta(theta, m, n)
        f, z = ts_numpy(x, ybar, xbar, sigma)
        b = np.sum(z)
        d = f - fmd
        g = (rate * fmd / b * (ybar - f) * z)[:, None]
        dx = x[None, :] - xbar
        printed_xbar_step = -g * 2 * dx / xbar**2  # eq. (10) as printed
        printed_sigma_step = -g * 2 * dx**2 / xbar**3  # eq. (11) as printed
        step_ad = -rate * np.array(grad_fun(x, theta, d)).ravel()
        _, ad_xbar_step, ad_sigma_step = split_theta(step_ad, m, n)
        _, impl_xbar, impl_sigma = split_theta(new, m, n)
        for printed, ad, impl, old in (
            (printed_xbar_step, ad_xbar_step, impl_xbar, xbar),
            (printed_sigma_step, ad_sigma_step, impl_sigma, sigma),
        ):
            scale = np.max(np.abs(ad))
            assert np.max(np.abs(printed - ad)) > 0.1 * scale
            assert np.max(np.abs((impl - old) - ad)) <= 1e-12 * scale


# ----------------------------------------------------------------------- AFC, eq. (12)


AFC_IDEAL_GAINS = {"m_min": PAPER.m_s, "K_o2": 1e-9, "alpha_2": 0.0, "H": 1.0, "f_max": 1e9}


def test_afc_cancels_suspension_force_with_ideal_actuator():
    """m' = m_s, H = 1, ideal actuator: applying f_a = force_cmd gives m_s zs_ddot = f_outer.

    The measurement is built from eq. (1) with an arbitrary current actuator force. m' is
    m_min + K_o2*(f2 + 1)/2 = m_s + 5e-10 kg (AF2 consequents start at 0, alpha_2 = 0).
    Tolerance 1e-9 relative to the largest force involved: the residual is rounding in a
    sum of terms of a few kN (~1e-13 relative) plus the 5e-10 kg mass offset times
    |zs_ddot| < 50 m/s^2 (< 3e-8 N, ~1e-11 relative); measured 3.2e-12.
    """
    p = PAPER
    ctrl = af_afc()
    g = ctrl.gain_vector(AFC_IDEAL_GAINS)
    rng = np.random.default_rng(50)
    i_cmd = 0
    i_outer = 1 + ctrl.extra_names.index("f_outer")
    i_m = 1 + ctrl.extra_names.index("m_est")
    worst = 0.0
    for _ in range(20):
        zs, zu, zr = rng.uniform(-0.05, 0.05, 3)
        zs_dot, zu_dot = rng.uniform(-0.5, 0.5, 2)
        f_a = rng.uniform(-2000.0, 2000.0)
        f_s = suspension_force(p, zs, zs_dot, zu, zu_dot)
        zs_ddot = (f_s + f_a) / p.m_s  # eq. (1)
        zu_ddot = (-f_s - p.k_t * (zu - zr) - f_a) / p.m_u
        y = meas_vector(
            zs=zs, zs_dot=zs_dot, zu=zu, zu_dot=zu_dot, zs_ddot=zs_ddot, zu_ddot=zu_ddot,
            force=f_a, p_L=f_a / p.A, z_r=zr,
        )  # fmt: skip
        xc = ctrl.x0.copy()
        xc[fuzzy.n_theta(N_RULES, N_INPUTS)] = rng.uniform(-0.01, 0.01)  # e_prev
        _, _, aux = ctrl.step(xc, y, rng.uniform(-0.02, 0.02), g)
        aux = np.array(aux).ravel()
        assert abs(aux[i_m] - p.m_s) <= 1e-9
        f_new = aux[i_cmd]  # ideal actuator: the applied force is the command
        zs_ddot_new = (f_s + f_new) / p.m_s  # same body state, eq. (1)
        scale = max(abs(f_s), abs(f_a), abs(aux[i_outer]), abs(f_new))
        err = abs(p.m_s * zs_ddot_new - aux[i_outer]) / scale
        worst = max(worst, err)
        assert abs(f_new) < AFC_IDEAL_GAINS["f_max"]  # the command limit was not active
    assert worst <= 1e-9, worst


@pytest.mark.parametrize("ratio", [0.05, 0.5, 1.0, 1.5, 1.9, 2.1, 2.5])
def test_afc_delay_recursion_pole_closed_form(ratio):
    """Body frozen, force_cmd is affine in the measured f_a with slope 1 - m'/m_s.

    With a one-sample delay f_a,k+1 = force_cmd_k, so that slope is the pole of the AFC
    recursion (MODEL_NOTES sec. 4): stable iff 0 < m' < 2 m_s. The slope is measured from
    two evaluations of the controller step; tolerance 1e-9 absolute (rounding of kN-sized
    terms over a 1000 N difference, ~1e-12, plus the 5e-10 kg offset of m', 1.7e-12;
    measured 1.7e-12).
    """
    p = PAPER
    ctrl = af_afc()
    gains = dict(AFC_IDEAL_GAINS, m_min=ratio * p.m_s)
    g = ctrl.gain_vector(gains)
    zs, zs_dot, zu, zu_dot = 0.01, 0.1, -0.005, -0.2
    f_s = suspension_force(p, zs, zs_dot, zu, zu_dot)

    def cmd(f_a):
        y = meas_vector(
            zs=zs, zs_dot=zs_dot, zu=zu, zu_dot=zu_dot, zs_ddot=(f_s + f_a) / p.m_s, force=f_a
        )
        return float(ctrl.step(ctrl.x0, y, 0.0, g)[2][0])

    slope = (cmd(500.0) - cmd(-500.0)) / 1000.0
    assert abs(slope - (1.0 - ratio)) <= 1e-9
    assert (abs(slope) < 1.0) == (0.0 < ratio < 2.0)


def simulate_afc_one_sample_delay(p, ratio, n=300):
    """The AF-AFC step on the linear quarter car with an ideal one-sample-delay actuator.

    The controller samples at t_k and sees the force acting then (f_a,k = force_cmd_k-1);
    the quarter car is integrated exactly (ZOH) over [t_k, t_k+1) with f_a,k, and at t_k+1
    the actuator takes the value force_cmd_k. Body starts 1 cm above equilibrium.
    """
    ctrl = af_afc()
    g = ctrl.gain_vector(dict(AFC_IDEAL_GAINS, m_min=ratio * p.m_s, alpha_1=0.0, f_max=1e12))
    a, b = quarter_car_matrices(p)
    aug = np.zeros((5, 5))
    aug[:4, :4], aug[:4, 4] = a, b
    phi = scipy.linalg.expm(aug * TS)
    ad, bd = phi[:4, :4], phi[:4, 4]
    x = np.array([0.01, 0.0, 0.0, 0.0])
    xc = ctrl.x0.copy()
    f_a = 0.0
    forces = []
    for _ in range(n):
        xdot = a @ x + b * f_a
        y = meas_vector(
            zs=x[0], zs_dot=x[1], zu=x[2], zu_dot=x[3], zs_ddot=xdot[1], zu_ddot=xdot[3],
            force=f_a, p_L=f_a / p.A,
        )  # fmt: skip
        xc_next, _, aux = ctrl.step(xc, y, 0.0, g)
        xc = np.array(xc_next).ravel()
        x = ad @ x + bd * f_a
        f_a = float(aux[0])
        forces.append(f_a)
    return np.array(forces)


@pytest.mark.parametrize("ratio", [0.5, 1.0, 1.5, 1.9, 2.1, 2.5])
def test_afc_delay_loop_stability_on_quarter_car(ratio):
    """300 samples (0.3 s): bounded for m'/m_s in (0, 2), geometric blow-up above 2.

    Stable: |f_a| stays below 5 kN (measured max 1.9 kN) and the alternating fast mode has
    died out (last 50 sample-to-sample changes < 50 N; measured < 5 N). Unstable: |f_a|
    exceeds 1e6 N (measured: reaches the 1e12 N command limit). Where the pole is not 0
    the observed ratio of successive changes over the first samples matches |1 - m'/m_s|
    to 0.05 (the body and wheel move during the sample; measured deviation <= 0.026).
    """
    f = simulate_afc_one_sample_delay(PAPER, ratio)
    d = np.diff(f)
    if ratio < 2.0:
        assert np.all(np.isfinite(f))
        assert np.max(np.abs(f)) < 5e3
        assert np.max(np.abs(d[-50:])) < 50.0
    else:
        assert np.max(np.abs(f)) > 1e6
    if ratio != 1.0:
        observed = np.abs(d[1:5] / d[0:4])
        assert np.all(np.abs(observed - abs(1.0 - ratio)) <= 0.05), observed


# --------------------------------------------------------------------------------- LQR


def hand_lqr_matrices(p, w):
    """xi = [zs - zu, zs_dot, zu - z_r, zu_dot] from eq. (1); cost of MODEL_NOTES sec. 6."""
    ms, mu, ks, bs, kt = p.m_s, p.m_u, p.k_s, p.b_s, p.k_t
    a = np.array(
        [
            [0.0, 1.0, 0.0, -1.0],
            [-ks / ms, -bs / ms, 0.0, bs / ms],
            [0.0, 0.0, 0.0, 1.0],
            [ks / mu, bs / mu, -kt / mu, -bs / mu],
        ]
    )
    b = np.array([[0.0], [1.0 / ms], [0.0], [-1.0 / mu]])
    # zs_ddot = c xi + d u
    c = np.array([[-ks / ms, -bs / ms, 0.0, bs / ms]])
    d = np.array([[1.0 / ms]])
    q = c.T @ c + np.diag([w["r2"], 0.0, w["r1"], 0.0])
    r = d.T @ d + w["r3"]
    n = c.T @ d
    return a, b, q, r, n


@pytest.mark.parametrize("pname", PARAM_SET_NAMES)
def test_lqr_gain_matches_python_control_on_hand_built_matrices(pname):
    """K == control.lqr(A, B, Q, R, N) built by hand, to 1e-9 relative; A - BK is stable.

    The design builds A from CasADi Jacobians and a coordinate change and solves the Riccati
    equation with scipy (python-control's is the reference here), so the two may differ by
    rounding (~1e-16 relative) amplified by the equation's condition number; 1e-9 leaves a
    wide margin (measured: 4e-15; the design's A, B, Q, R, N equal the hand-built ones
    exactly). The controller's default gains K_1..K_4 are the same row.
    """
    p = get_params(pname)
    a, b, q, r, n = hand_lqr_matrices(p, DEFAULT_WEIGHTS)
    k_ref, _, _ = control.lqr(a, b, q, r, n)
    k_ref = np.asarray(k_ref).ravel()
    design = lqr_design(p)
    np.testing.assert_allclose(design.A, a, rtol=1e-12, atol=1e-12 * np.max(np.abs(a)))
    np.testing.assert_allclose(design.B, b, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(design.K, k_ref, rtol=1e-9, atol=0)
    gains = make_controller("lqr", p).default_gains()
    np.testing.assert_allclose([gains[f"K_{i}"] for i in range(1, 5)], k_ref, rtol=1e-9, atol=0)
    eig = np.linalg.eigvals(a - b @ k_ref[None, :])
    assert np.max(eig.real) < 0, eig


# --------------------------------------------------------------- every controller, every road


def _matrix_cases():
    return [
        pytest.param(c, r, p, id=f"{c}-{r}-{p}")
        for p in PARAM_SET_NAMES
        for c in registry.compared_names()
        for r in ROAD_NAMES
    ]


@pytest.mark.parametrize(("controller", "road", "pname"), _matrix_cases())
def test_every_controller_obeys_newton_and_kinematics_on_every_road(controller, road, pname):
    """2 s run through study.runs.run_controller: physical invariants of the outputs.

    - Newton on the whole car (suspension and actuator forces are internal):
      m_s zs'' + m_u zu'' = the dynamic tyre load (output ``dyn_tyre_load``) at every
      sample, relative to its peak. Measured <= 3.1e-16; bound 1e-12. Catches an actuator
      force applied with the wrong sign (or not at all) to one of the two masses (an O(1)
      residual). Where the tyre is in firm contact (contact force above 5 % of the static
      load, where the unilateral tyre is exactly linear) the dynamic load is -k_t (zu - z_r)
      (same bound); off the road it is -static load.
    - Kinematics: zs is the integral of zs_dot and zs_dot that of zs'' (trapezoid rule,
      h = 1 ms, on the 1 kHz outputs). Measured: displacement <= 5.8e-5, velocity <= 6.9e-4
      of the signal's peak (trapezoid error on the step road's jump); bounds 2e-4 and 2e-3.
      A one-sample shift between a signal and its derivative gives ~2 pi f Ts ~ 7e-3 at
      the 1.16 Hz body mode, a swapped or mis-scaled output column O(1).
    - The valve current never exceeds the current limit i_max (|i_v| <= 0.1 A).
    - The returned RMS body acceleration is the RMS of the returned zs'' (to 1e-12).
    """
    params = get_params(pname)
    settings = RunSettings(params=params, jit=False)
    res, metrics = run_controller(controller, make_road(road, 2.0, TS), settings)
    assert res.outputs.shape[1] == 2000
    assert np.all(np.isfinite(res.outputs)) and np.all(np.isfinite(res.states))
    assert all(math.isfinite(v) for v in metrics.values())

    tyre = res["zu"] - res["zr"]
    dyn = res["dyn_tyre_load"]
    scale = np.max(np.abs(dyn))
    newton = params.m_s * res["zs_ddot"] + params.m_u * res["zu_ddot"] - dyn
    assert np.max(np.abs(newton)) <= 1e-12 * scale
    static = params.static_tyre_load
    firm = dyn > -0.95 * static
    assert np.max(np.abs(dyn + params.k_t * tyre)[firm]) <= 1e-12 * scale
    assert np.all(dyn >= -static * (1 + 1e-12))

    for sig, der, tol in (("zs", "zs_dot", 2e-4), ("zs_dot", "zs_ddot", 2e-3)):
        integral = res[sig][0] + cumulative_trapezoid(res[der], res.t, initial=0.0)
        err = np.max(np.abs(integral - res[sig])) / np.max(np.abs(res[sig]))
        assert err < tol, f"{sig} vs integral of {der}: {err:.3g}"

    i_max = make_controller(controller, params).default_gains().get("i_max", 0.0)
    assert np.max(np.abs(res["i_v"])) <= i_max * (1 + 1e-12)
    rms = math.sqrt(float(np.mean(res["zs_ddot"] ** 2)))
    assert metrics["rms_body_acc"] == pytest.approx(rms, rel=1e-12)


# --------------------------------------------------------------------------- PI force loop


@pytest.fixture(scope="module")
def force_tracking_runs():
    out = {}
    for ki in (0.5, 50.0):
        settings = RunSettings(
            params=PAPER,
            jit=False,
            gains={"force-tracking": {"Kp": 1.0, "Ki": ki, "K_ff": 0.0}},
        )
        out[ki] = run_force_tracking(settings, duration=3.0, amplitude=1000.0, frequency=1.0)
    return out


@pytest.mark.regression
def test_pi_tracks_1hz_sine_nominal_gains(force_tracking_runs):
    """The paper's loop (no compensation, Kp = 1, Ki = 0.5), paper set, 1000 N at 1 Hz.

    Regression test: the 20-27 % band pins the code's own measured RMS error (26.4 % of the
    command RMS, as models/controllers.py documents), not an independent reference; a
    deliberate change of the PI force loop must re-measure it. The independent part is the
    RMS recomputed here from the time series and the command rebuilt from its definition.
    """
    res, m = force_tracking_runs[0.5]["sine"]
    assert res.gains["Kp"] == 1.0 and res.gains["Ki"] == 0.5
    keep = res.t >= 1.0
    cmd = 1000.0 * np.sin(2 * np.pi * res.t[keep])
    np.testing.assert_allclose(res["force_cmd"][keep], cmd, rtol=0, atol=1e-9)
    rel = np.sqrt(np.mean((res["force"][keep] - cmd) ** 2)) / np.sqrt(np.mean(cmd**2))
    assert rel == pytest.approx(m["rms_error_rel"], rel=1e-9)
    assert rel < 0.27, rel
    assert rel > 0.20, rel  # the loop is as weak as documented, not better


def test_designed_force_loop_tracks_1hz_sine():
    """The default (designed, compensated) force loop: 1000 N at 1 Hz, RMS error <= 5 %.

    Issue 11's acceptance figure. Measured 0.64 % (paper set, after 1 s); the paper's loop
    gives 26 % on the same run (test above). The error is recomputed from the time series.
    """
    settings = RunSettings(params=PAPER, jit=False)
    runs = run_force_tracking(settings, duration=3.0, amplitude=1000.0, frequency=1.0)
    res, m = runs["sine"]
    assert res.gains["K_ff"] == 1.0
    keep = res.t >= 1.0
    cmd = 1000.0 * np.sin(2 * np.pi * res.t[keep])
    rel = np.sqrt(np.mean((res["force"][keep] - cmd) ** 2)) / np.sqrt(np.mean(cmd**2))
    assert rel == pytest.approx(m["rms_error_rel"], rel=1e-9)
    assert rel <= 0.05, rel


@pytest.mark.regression
def test_pi_higher_integral_gain_reduces_error(force_tracking_runs):
    """Ki = 50: measured 4.6 % of the command RMS; bound 5 %, and below the Ki = 0.5 run.

    Regression test: the 5 % bound pins the code's own measured value (documented in
    models/controllers.py); only the ordering (more integral gain, less error at 1 Hz) is
    expected on physical grounds.
    """
    rel50 = force_tracking_runs[50.0]["sine"][1]["rms_error_rel"]
    rel05 = force_tracking_runs[0.5]["sine"][1]["rms_error_rel"]
    assert rel50 < 0.05, rel50
    assert rel50 < 0.5 * rel05


@pytest.mark.parametrize("pname", PARAM_SET_NAMES)
def test_pi_anti_windup(pname):
    """A +-1e6 N square command (valve can give about A*P_s = 3.5 kN): q_pi stays in [-1, 1],
    |i_v| <= i_max, both clamps are reached, and after each command reversal the valve
    current changes sign within 5 ms (an unclamped integrator would need ~0.5 s to unwind).
    """
    p = get_params(pname)
    loop = make_loop("force-tracking", p, TS)
    road = flat_road(2.0)
    amp = 1e6
    ref = amp * np.where(np.sin(2 * np.pi * 1.0 * road.t + 1e-9) >= 0, 1.0, -1.0)
    # the integrator clamp in isolation: without the load-flow feed-forward, whose current
    # follows the piston's motion and not the force error
    gains = {"f_max": amp, "Kp": 1.0, "Ki": 50.0, "i_max": 0.1, "K_ff": 0.0}
    res = simulate(loop, road, p, gains, ref=ref)
    q = res.states[res.state_names.index("q_pi")]
    i_v = res["i_v"]
    assert np.all(np.abs(q) <= 1.0)
    assert q.max() == 1.0 and q.min() == -1.0
    assert np.all(np.abs(i_v) <= gains["i_max"])
    # the command was unreachable: measured max |f_a| 6.0 kN (paper), 2.7 kN (alleyne1995)
    assert np.max(np.abs(res["force"])) < 0.01 * amp
    for t_flip, sign in ((0.5, -1.0), (1.0, 1.0), (1.5, -1.0)):
        k = round(t_flip / TS)
        assert np.sign(ref[k]) == sign
        window = i_v[k : k + 5]
        assert np.any(np.sign(window) == sign), window


# ------------------------------------------------------------------------ gains validation


@pytest.mark.parametrize(
    ("controller", "gains", "field"),
    [
        ("af-afc", {"K_x": 1.0}, "K_x"),
        ("af-afc", {"K_e": 0.0}, "K_e"),
        ("af-afc", {"K_e": -1.0}, "K_e"),
        ("af-afc", {"K_o2": -5.0}, "K_o2"),
        ("af-afc", {"alpha_1": -1.0}, "alpha_1"),
        ("af-afc", {"alpha_2": -1e-6}, "alpha_2"),
        ("af-afc", {"K_de": float("nan")}, "K_de"),
        ("af-afc", {"H": float("inf")}, "H"),
        ("af", {"K_sa": 0.1}, "K_sa"),
        ("skyhook", {"c_sky": 0.0}, "c_sky"),
        ("lqr", {"K_1": float("-inf")}, "K_1"),
        ("force-tracking", {"Kp": -1.0}, "Kp"),
        ("force-tracking", {"Ki": -0.5}, "Ki"),
        ("force-tracking", {"f_max": 0.0}, "f_max"),
        ("passive", {"Kp": 1.0}, "Kp"),
    ],
)
def test_gain_vector_rejects_bad_gains(controller, gains, field):
    """ControllerError with a one-line message that starts with the gain's name."""
    ctrl = make_controller(controller, PAPER)
    with pytest.raises(ControllerError) as info:
        ctrl.gain_vector(gains)
    msg = str(info.value)
    assert msg.startswith(f"{field}:"), msg
    assert "\n" not in msg


def test_gain_vector_accepts_valid_gains():
    """Allowed edge values pass: alpha = 0, H = 0, negative LQR gains."""
    g = make_controller("af-afc", PAPER).gain_vector({"alpha_1": 0.0, "H": 0, "K_e": 3})
    assert np.all(np.isfinite(g))
    make_controller("lqr", PAPER).gain_vector({"K_1": -1e4})


@pytest.mark.parametrize(
    ("line", "field"),
    [
        ("alpha_1 = -1", "alpha_1"),
        ("K_e = 0", "K_e"),
        ("K_e = -2.5", "K_e"),
        ("K_nonsense = 1.0", "K_nonsense"),
        ("K_e = nan", "K_e"),
    ],
)
def test_cli_bad_gains_file_exits_2(tmp_path, capsys, line, field):
    """`study simulate --controller af-afc --gains FILE`: exit 2, one line naming the field,
    and no output folder left behind."""
    gains = tmp_path / "gains.toml"
    gains.write_text(f'[meta]\nnote = "test"\n\n[af-afc.gains]\n{line}\n')
    out = tmp_path / "out"
    rc = cli.main(
        ["simulate", "--controller", "af-afc", "--gains", str(gains), "--road", "step",
         "--duration", "0.1", "--road-start", "0.05", "--no-jit", "--out", str(out)]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("study simulate: error: ")
    assert field in lines[0]
    assert not out.exists()


# --------------------------------------------------------------------------------- CLI runs


def _png(path):
    assert path.is_file(), path
    assert path.read_bytes()[:8] == PNG_MAGIC


def test_cli_compare(tmp_path, capsys):
    out = tmp_path / "cmp"
    rc = cli.main(["compare", "--road", "step", "--duration", "1", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == set(registry.comparison_names())
    keys = set(metrics["passive"])
    assert {"rms_body_acc", "iso2631_awk", "peak_susp_defl"} <= keys
    for name in registry.compared_names():
        assert set(metrics[name]) == keys
        assert all(isinstance(v, float) and math.isfinite(v) for v in metrics[name].values())
        df = pd.read_parquet(out / name / "timeseries.parquet")
        assert len(df) == 1000
        assert {"t", "zs", "zs_ddot", "force"} <= set(df.columns)
        assert ("m_est" in df.columns) == (name == "af-afc")
    # AF-AFC's written columns obey eq. (12) as the paper states it, recomputed here from the
    # file: Q' = f_a' - m' a' and force_cmd = sat(f_outer + H Q', +-f_max) with the nominal
    # H and f_max = 2000 N. Measured: both hold exactly (difference 0.0 N, the same
    # float operations); bound 1e-9 of the force scale. Catches an AFC term with the wrong
    # sign or the wrong acceleration (zu'' instead of zs''), and output columns mislabelled.
    df = pd.read_parquet(out / "af-afc" / "timeseries.parquet")
    assert np.all(np.isfinite(df["m_est"]))
    gains = make_controller("af-afc", PAPER).default_gains()
    np.testing.assert_allclose(
        df["q_est"], df["force"] - df["m_est"] * df["zs_ddot"], rtol=0, atol=1e-9 * 2000.0
    )
    # the command's saturation is the documented C1 blend (models/smooth.py), written out
    h = 0.05 * gains["f_max"]

    def ramp(x):
        return (np.clip(x, -h, h) + h) ** 2 / (4 * h) + np.maximum(x - h, 0)

    raw = df["f_outer"] + gains["H"] * df["q_est"]
    cmd = gains["f_max"] - ramp(gains["f_max"] - (-gains["f_max"] + ramp(raw + gains["f_max"])))
    np.testing.assert_allclose(df["force_cmd"], cmd, rtol=0, atol=1e-9 * 2000.0)
    _png(out / "response.png")
    _png(out / "mass.png")


def test_cli_force_tracking(tmp_path, capsys):
    out = tmp_path / "ft"
    rc = cli.main(["force-tracking", "--duration", "2", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"sine", "square", "sawtooth"}
    for m in metrics.values():
        assert math.isfinite(m["rms_error"]) and m["rms_error"] > 0
    # The sine's lag against an independent estimate: the phase of the force's 1 Hz
    # fundamental (least squares on sin, cos, constant over the settled second), lag =
    # -phase / (2 pi f). The metric (cross-correlation peak, searched within +-0.25 s) is
    # quantised to the 1 ms sample: bound 1.5 ms. Measured: 0.025 s (metric) and 0.0255 s (fit)
    # (written when Kp = 1, Ki = 0.5). Catches a lag with the wrong sign, in samples
    # instead of seconds, or pinned at the edge of its search window.
    df = pd.read_parquet(out / "sine" / "timeseries.parquet")
    keep = df["t"].to_numpy() >= 1.0
    t = df["t"].to_numpy()[keep]
    w = 2 * np.pi * 1.0
    x = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones(t.size)])
    c = np.linalg.lstsq(x, df["force"].to_numpy()[keep], rcond=None)[0]
    lag_fit = -math.atan2(c[1], c[0]) / w
    assert 0.0 < lag_fit < 0.25, lag_fit  # the force follows the command, within the window
    assert metrics["sine"]["lag"] == pytest.approx(lag_fit, abs=1.5e-3)
    _png(out / "force_tracking.png")


@pytest.mark.parametrize("delay_ms", [0, 37, -12, 240])
def test_tracking_lag_recovers_a_known_delay(delay_ms):
    """tracking_metrics on a synthetic run whose force is the command delayed by a known time.

    Band-limited random command (so the cross-correlation has one sharp peak): the lag
    must be the delay exactly (integer samples), including near the +-0.25 s window edge.
    """
    from suspension_study.models.simulator import SimResult
    from suspension_study.study.force_tracking import tracking_metrics

    rng = np.random.default_rng(7)
    n, d = 4000, delay_ms
    t = np.arange(n) * TS
    raw = np.convolve(rng.normal(size=n + 600), np.ones(25) / 25, mode="same")
    cmd = 1000.0 * raw[300 : 300 + n]
    force = 1000.0 * raw[300 - d : 300 - d + n]  # force(t) = cmd(t - delay)
    names = ("force_cmd", "force", "i_v")
    res = SimResult(
        controller="force-tracking", params_name="synthetic", t=t,
        outputs=np.vstack([cmd, force, np.zeros(n)]), output_names=names,
        states=np.zeros((0, n + 1)), state_names=(),
    )  # fmt: skip
    assert tracking_metrics(res)["lag"] == pytest.approx(d * 1e-3, abs=1e-12)


def test_cli_simulate_af_afc(tmp_path, capsys):
    out = tmp_path / "sim"
    rc = cli.main(
        ["simulate", "--controller", "af-afc", "--road", "sine", "--duration", "1",
         "--out", str(out)]
    )  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    df = pd.read_parquet(out / "timeseries.parquet")
    assert len(df) == 1000 and "m_est" in df.columns
    assert np.all(np.isfinite(df.select_dtypes("number").to_numpy()))
    metrics = json.loads((out / "metrics.json").read_text())
    assert all(math.isfinite(v) for v in metrics.values())
    _png(out / "response.png")
    assert (out / "manifest.json").is_file()
