"""The H-infinity controller and the LQG against independent computations.

References: python-control (``ss``, ``c2d``, ``feedback``, ``linfnorm``, ``disk_margins``,
``dlqe``) and SLICOT through slycot, the toolkit's own linearisation of the discrete closed
loop (the Jacobians of the step the simulator runs), and the physics of the comfort-handling
trade-off.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from suspension_study.models import hinf, lqg, outer_plant, registry
from suspension_study.models.catalog import make_controller, make_loop
from suspension_study.models.force_loop import design_force_loop
from suspension_study.models.linearize import linearise, loop_margins
from suspension_study.models.parameters import get_params
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import simulate

PARAMS = get_params("paper")
TS = 1e-3
NAMED = ("hinf-comfort", "hinf", "hinf-handling")


def _design(name: str) -> hinf.HinfDesign:
    c = make_controller(name, PARAMS, TS)
    v = c.default_gains()
    return hinf.design(
        PARAMS,
        TS,
        {k: v[k] for k in hinf.DESIGN_GAINS},
        {k: v[k] for k in hinf.FORCE_LOOP_NAMES},
    )


def test_output_feedback_controllers_read_only_measurable_signals():
    """hinf and the LQG declare suspension deflection and body acceleration (plus the force
    loop's signals) and are not full-state; the LQR keeps its star."""
    for name in (*NAMED, "lqg"):
        e = registry.entry(name)
        assert not e.full_state, name
        assert {"susp_defl", "body_acc"} <= set(e.measures)
        assert "tyre_defl" not in e.measures and "body_disp" not in e.measures
    assert registry.entry("lqr").full_state
    # the step itself never reads the road or the absolute body displacement
    import casadi as ca

    from suspension_study.models.controllers import MEAS_NAMES

    for name in ("hinf", "lqg"):
        c = make_controller(name, PARAMS, TS)
        y = ca.SX.sym("y", len(MEAS_NAMES))
        xc = ca.SX.sym("xc", c.nxc)
        out = ca.vertcat(*c.step(xc, y, 0.0, c.gain_vector()))
        for signal in ("z_r",):
            assert not ca.depends_on(out, y[MEAS_NAMES.index(signal)]), (name, signal)


def test_continuous_plant_is_the_zoh_inverse_of_the_toolkit_linearisation():
    """python-control's ZOH discretisation of :func:`outer_plant.continuous` gives back the
    discrete plant (1e-9 relative: the matrix logarithm and exponential are accurate to
    about 1e-12 of the largest entry here)."""
    fl = design_force_loop(PARAMS, TS).gains()
    pd = outer_plant.discrete(PARAMS, TS, fl)
    pc = outer_plant.continuous(pd)
    back = control.c2d(control.ss(pc.A, pc.B, pc.C, pc.D), TS, "zoh")
    for m, ref in ((back.A, pd.A), (back.B, pd.B)):
        assert np.max(np.abs(m - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_relative_coordinates_have_the_absolute_plant_response():
    """The road-relative model (the LQG's) has the absolute discrete model's response from
    the force command to the measured signals (frequency responses, python-control; 1e-8
    relative: the two realisations differ only by a similarity with a rank-one projection)."""
    fl = design_force_loop(PARAMS, TS).gains()
    pd = outer_plant.discrete(PARAMS, TS, fl)
    a, b_f, _, c_rel = outer_plant.relative(pd)
    rows = [pd.output("zs_ddot"), pd.output("susp_defl"), pd.output("tyre_defl")]
    absolute = control.ss(pd.A, pd.B[:, [1]], pd.C[rows], pd.D[rows][:, [1]], TS)
    rel = control.ss(a, b_f, c_rel[rows], np.zeros((3, 1)), TS)
    w = 2 * np.pi * np.logspace(-1, math.log10(400), 200)
    h_abs = absolute.frequency_response(w).complex
    h_rel = rel.frequency_response(w).complex
    assert np.max(np.abs(h_abs - h_rel)) <= 1e-8 * np.max(np.abs(h_abs))


def test_gamma_bisection_is_verified_and_tight():
    """gamma_opt: SLICOT SB10AD's central controller exists, stabilises and achieves its gamma
    (closed-loop norm by python-control's linfnorm, SLICOT AB13DD) just above gamma_opt and
    fails just below (0.1 % either side: the bisection's tolerance is 1e-10)."""
    d = _design("hinf")
    p = hinf._scaled(d.generalised)
    above = hinf.suboptimal(p, d.gamma_opt * 1.001)
    assert above is not None
    assert control.linfnorm(control.ss(*above[1]))[0] <= d.gamma_opt * 1.001
    assert hinf.suboptimal(p, d.gamma_opt * 0.999) is None
    assert d.gamma_achieved <= d.gamma * (1 + 1e-6)
    assert d.gamma == pytest.approx(1.1 * d.gamma_opt)


@pytest.mark.slow
def test_python_control_hinfsyn_reports_a_gamma_its_controller_misses():
    """Why the toolkit iterates gamma itself: python-control's ``hinfsyn`` (SB10AD's own
    bisection, job 3) on this generalised plant returns a gamma below the verified optimum,
    and the closed loop of the controller it returns has a larger norm than that gamma."""
    d = _design("hinf-comfort")
    p = hinf._scaled(d.generalised)
    _, cl, gam, _ = control.hinfsyn(control.ss(*p), 2, 1)
    assert gam < d.gamma_opt
    assert control.linfnorm(cl)[0] > 1.01 * gam


#: A force loop 2.5 times as stiff as designed: the study's tuning of hinf moved Kp there.
STIFF_FORCE_LOOP = {"Kp": 0.612, "Ki": 0.796}


@pytest.mark.parametrize(
    ("name", "extra"),
    [(n, {}) for n in NAMED] + [("hinf", STIFF_FORCE_LOOP)],
    ids=[*NAMED, "hinf-stiff-force-loop"],
)
def test_gamma_equals_the_swept_norm_of_the_discrete_closed_loop(name, extra):
    """The issue's gamma check: gamma achieved by the continuous design (SLICOT AB13DD on its
    closed loop) equals the H-infinity norm of the implemented loop, swept densely from the
    toolkit's linearisation of the discrete closed loop (hold, RK4 plant, interpolated road,
    the discretised controller) and weighted with the design's weights, within 2 %.

    The 2 % is the issue's: it bounds what the hold (which the design models by a Pade
    approximation of its half-period delay) and the discretisation (< 1 %, next test) may
    change. Measured: below 0.05 %, also with a force loop 2.5 times as stiff (the study's
    tuned Kp), whose peak sits near 70 Hz, where without the hold model it was 3 %.
    """
    c = make_controller(name, PARAMS, TS)
    gamma, f_peak, d = hinf.closed_loop_gamma(PARAMS, TS, {**c.default_gains(), **extra})
    assert abs(gamma / d.gamma_achieved - 1) <= 0.02, (gamma, d.gamma_achieved, f_peak)
    # the continuous design's closed loop formed here (not SB10AD's), normed by AB13DD
    a, b, cc, dd = d.generalised
    ak, bk, ck, dk = d.continuous
    b1, b2, c1, c2 = b[:, :4], b[:, 4:], cc[:4], cc[4:]
    d11, d12, d21, d22 = dd[:4, :4], dd[:4, 4:], dd[4:, :4], dd[4:, 4:]
    assert not np.any(d22)
    cl = control.ss(
        np.block([[a + b2 @ dk @ c2, b2 @ ck], [bk @ c2, ak]]),
        np.vstack([b1 + b2 @ dk @ d21, bk @ d21]),
        np.hstack([c1 + d12 @ dk @ c2, d12 @ ck]),
        d11 + d12 @ dk @ d21,
    )
    assert control.linfnorm(cl)[0] == pytest.approx(d.gamma_achieved, rel=1e-6)


@pytest.mark.parametrize("name", NAMED)
def test_discrete_realisation_has_the_continuous_response_below_fs_over_10(name):
    """The discretised controller's frequency response (python-control, z = exp(j w Ts))
    equals the continuous design's within 1 % per channel and frequency up to 0.1/Ts
    (5000 log-spaced points from 1e-3 Hz), the issue's bound; Tustin's method, for
    comparison, is off by more than 3 % there (its frequency warping)."""
    d = _design(name)
    kc = control.ss(*d.continuous)
    kd = control.ss(*d.discrete, TS)
    w = 2 * np.pi * np.logspace(-3, math.log10(0.1 / TS), 5000)
    hc = kc.frequency_response(w).complex
    hd = kd.frequency_response(w).complex
    err = np.max(np.abs(hd - hc) / np.abs(hc))
    assert err <= 0.01, err
    ht = control.c2d(kc, TS, "tustin").frequency_response(w).complex
    assert np.max(np.abs(ht - hc) / np.abs(hc)) > 0.03
    assert d.order == 12 and kd.nstates == 12


@pytest.mark.parametrize("name", (*NAMED, "lqg"))
def test_nominal_closed_loop_stable_with_disk_margins_above_0_3(name):
    """Both loops (broken at the valve current and at the force command) have a disk margin
    >= 0.3 at the nominal plant (python-control's disk_margins on 2000 frequencies), and
    the linearised closed loop is stable (every |z| < 1)."""
    loop = make_loop(name, PARAMS, TS)
    m = loop_margins(loop, PARAMS)
    assert set(m) == {"force_loop", "outer_loop"}
    for key, v in m.items():
        assert v["disk_margin"] >= 0.3, (name, key, v["disk_margin"])
        assert v["closed_loop_stable"]
    assert linearise(loop, PARAMS).is_stable


@pytest.mark.slow
def test_monte_carlo_stability_of_hinf_and_lqg():
    """Stable, with both disk margins >= 0.3, on >= 99 % of the 500 plants of the study's
    Monte Carlo (its default scatter, ``n = 500``, random sampling, seed 0: the same plants):
    the linearised loop at each sampled plant with the nominal design (designed on the
    nominal plant). The batched stability summaries equal the per-sample ones to rounding
    (their own test). Slow tier: the default tier checks the same count for the study's
    tuned hinf and lqg from the linear step's record (tests/test_report.py)."""
    from suspension_study.models.linearize import stability_summaries
    from suspension_study.study.montecarlo.sampling import draw_samples, load_scatter

    samples = draw_samples(load_scatter(None, PARAMS), 500, "random", 0)
    for name in (*NAMED, "lqg"):
        loop = make_loop(name, PARAMS, TS)
        res = stability_summaries(loop, samples.P, loop.gain_vector())
        ok = res.stable & (res.disk_margin >= 0.3)
        assert np.sum(ok) >= 0.99 * len(samples.P), (name, int(np.sum(ok)))


def test_comfort_and_handling_designs_move_in_opposite_directions():
    """Along rho, the ISO 8608 road (class C, 20 m/s, 4 s): the comfort design has lower RMS
    body acceleration and higher RMS tyre deflection than the handling design (the physical
    trade-off the weights express); the balanced one lies between them on both."""
    road = make_road("iso8608", 4.0, TS)
    out = {}
    for name in NAMED:
        res = simulate(make_loop(name, PARAMS, TS), road, PARAMS)
        acc = np.sqrt(np.mean(res["zs_ddot"] ** 2))
        tyre = np.sqrt(np.mean(res["tyre_defl"] ** 2))
        out[name] = (acc, tyre)
    c, b, h = (out[n] for n in NAMED)
    assert c[0] < b[0] < h[0]
    assert c[1] > b[1] > h[1]


@pytest.mark.parametrize("gain", ["rho", "travel_ref", "Kp", "Ki"])
def test_hinf_derivation_derivative_is_consistent_across_steps(gain):
    """The tuning's derivative of the realisation with respect to each tuned design gain,
    against four-point differences of whole designs at the documented step h = 3e-3
    relative. The reference's error is judged by its spread against the same differences at
    h/2 and 2h (measured 2.5e-5, 2.6e-5, 7.5e-6 and 2.4e-4 of the derivative's size for
    rho, travel_ref, Kp, Ki; truncation O(h^4), noise of the gamma bisection over h); for
    rho, as documented, it is within 2e-4. The derivative the tuning uses (split at the
    design's gamma, :class:`HinfDerivation`) agrees with the reference within 2e-4 of its
    size or three times the reference's spread, the larger (measured 1.4e-6 to 3.6e-5)."""
    c = make_controller("hinf", PARAMS, TS)
    der = c.derivation
    x = np.array([c.default_gains()[n] for n in der.inputs])
    j = der.inputs.index(gain)

    def four_point(h):
        def at(step):
            y = x.copy()
            y[j] += step
            return der.values(y)

        d1 = (at(h) - at(-h)) / (2 * h)
        d2 = (at(2 * h) - at(-2 * h)) / (4 * h)
        return (4 * d1 - d2) / 3

    base = der.fd_step * abs(x[j])
    estimates = [four_point(scale * base) for scale in (0.5, 1.0, 2.0)]
    size = np.linalg.norm(estimates[1])
    assert size > 0
    spread = max(np.linalg.norm(e - estimates[1]) for e in (estimates[0], estimates[2]))
    split = der.jacobian(x, (j,))[:, 0]
    if gain == "rho":
        assert spread <= 2e-4 * size
    assert np.linalg.norm(split - estimates[1]) <= max(2e-4 * size, 3 * spread)


def test_lqg_filter_gain_equals_python_control_dlqe():
    """The LQG's current-estimate gain L and python-control's ``dlqe`` predictor gain
    L_p = A L on the same model and noise (1e-8 relative: two Riccati solvers)."""
    c = make_controller("lqg", PARAMS, TS)
    v = c.default_gains()
    fl = {k: v[k] for k in lqg.FORCE_LOOP_NAMES}
    noise = {k: v[k] for k in lqg.FILTER_GAINS}
    a, b_f, cm, gain = lqg.kalman_filter(PARAMS, TS, fl, noise)
    _, _, g_v, _ = outer_plant.relative(outer_plant.discrete(PARAMS, TS, fl))
    g = np.hstack([g_v, b_f[:, None]])
    qn = np.diag([noise["kf_road"] ** 2, noise["kf_force"] ** 2])
    rn = np.diag([noise["kf_noise_sd"] ** 2, noise["kf_noise_acc"] ** 2])
    lp, _, _ = control.dlqe(a, g, cm, qn, rn)
    assert np.max(np.abs(lp - a @ gain)) <= 1e-8 * np.max(np.abs(lp))


def test_lqg_keeps_the_lqr_gains():
    """The LQG's K_1..K_4 are the LQR's (the same design, one built with an estimator)."""
    lq = make_controller("lqr", PARAMS, TS).default_gains()
    lg = make_controller("lqg", PARAMS, TS).default_gains()
    for k in ("K_1", "K_2", "K_3", "K_4"):
        assert lg[k] == lq[k]


def test_derived_gains_cannot_be_set_by_hand():
    """A derived entry in a gains dict must equal the value it follows from (a gain vector
    turned into a dict and back); an edited one is refused naming the design gains."""
    from suspension_study.models.controllers import ControllerError

    c = make_controller("hinf", PARAMS, TS)
    g = c.gain_vector()
    full = dict(zip(c.gain_names, g, strict=True))
    assert np.array_equal(c.gain_vector(full), g)
    full["hinf.A_0_0"] += 1.0
    with pytest.raises(ControllerError, match=r"derived entry .* computed from rho"):
        c.gain_vector(full)


def test_lqg_force_noise_is_the_smallest_that_recovers_the_lqr_margin():
    """The rule behind kf_force = 300 N (docs/MODEL.md sec. 5b): of 10, 30, 100, 300 and
    1000 N of force-command noise in the filter, 300 is the smallest whose outer-loop disk
    margin (python-control's disk_margins, 600 frequencies) is within 10 % of the full-state
    LQR's at the nominal plant; without it (0 N) the outer loop is fragile (disk margin
    < 0.3)."""
    from suspension_study.models.linearize import margin_grid

    assert lqg.KF_FORCE == 300.0
    grid = margin_grid(TS, 600)
    lqr = loop_margins(make_loop("lqr", PARAMS, TS), PARAMS, freq_hz=grid)
    lqr_dm = lqr["outer_loop"]["disk_margin"]
    loop = make_loop("lqg", PARAMS, TS)

    def outer(kf):
        m = loop_margins(loop, PARAMS, {"kf_force": kf}, freq_hz=grid)
        return m["outer_loop"]["disk_margin"]

    assert outer(0.0) < 0.3
    within = [kf for kf in (10.0, 30.0, 100.0, 300.0, 1000.0) if outer(kf) >= 0.9 * lqr_dm]
    assert within and within[0] == 300.0, within


def test_tuning_derivative_through_the_design_matches_central_differences():
    """The tuning problem's Jacobian in rho (cost and every constraint, through the
    finite-difference Callback of the realisation) against central differences of the whole
    problem, judged by the differences' own error (as tests/test_margins.py does): each row
    at the steps h, 2h and h/2 in rho (h = 3e-3), ``err = max(|D(h) - D(2h)|, |D(h) -
    D(h/2)|)``; the Callback's own step error adds 1e-3 of the row (measured 1e-5 to 2e-4 at
    its step; 5 % on the outer-loop disk margin with two-point differences at 1e-2, where the
    realisation's truncation error reaches the slow controller poles). Catches a Jacobian that
    is not chained through the design (zero, the wrong sign, a wrong step) or mixes
    entries."""
    import casadi as ca

    from suspension_study.optimizers.problem import (
        Decision,
        TuningProblem,
        TuningScenario,
        build_nlp,
    )

    loop = make_loop("hinf", PARAMS, TS)
    c = loop.controller
    spec = {s.name: s for s in c.gains}["rho"]
    dec = (Decision("rho", spec.lower, spec.upper, spec.default, spec.scale),)
    fixed = {k: v for k, v in c.default_gains().items() if k != "rho"}
    scen = (TuningScenario("iso", make_road("iso8608", 0.5, TS, seed=1, fade=0.1)),)
    prob = TuningProblem(c, dec, fixed, scen, (PARAMS,))
    parts = build_nlp(prob, loop, make_loop("passive", PARAMS, TS))
    out = ca.vertcat(parts.cost, parts.constraints)
    f = ca.Function("f", [parts.z], [out])
    j_ad = np.array(ca.Function("j", [parts.z], [ca.jacobian(out, parts.z)])(prob.start_z()))
    z0 = prob.start_z()
    h_z = 3e-3 / (spec.upper - spec.lower)  # linear scaling: z = (rho - lower)/(upper - lower)

    def central(h):
        return (np.array(f(z0 + h)).ravel() - np.array(f(z0 - h)).ravel()) / (2 * h)

    d_h, d_2h, d_half = central(h_z), central(2 * h_z), central(h_z / 2)
    err = np.maximum(np.abs(d_h - d_2h), np.abs(d_h - d_half))
    scale = np.abs(d_h)
    assert np.max(np.abs(j_ad[:, 0])) > 0
    bound = 3 * err + 1e-3 * scale + 1e-12 * np.max(scale)
    assert np.all(np.abs(j_ad[:, 0] - d_h) <= bound), np.max(np.abs(j_ad[:, 0] - d_h) / bound)


def test_ride_weight_follows_iso2631_wk():
    """The ride-band weight of the design (second order) is within 25 % of the ISO 2631-1 Wk
    magnitude of models.metrics (the standard's weighting, itself tested against the
    standard's table) from 0.5 to 40 Hz, the band of the design's body acceleration."""
    from suspension_study.models.metrics import wk_magnitude

    f = np.logspace(math.log10(0.5), math.log10(40.0), 400)
    w = np.abs(hinf._weight_response(hinf._ride_weight(), 2j * np.pi * f))
    assert np.max(np.abs(w / wk_magnitude(f) - 1)) <= 0.25
