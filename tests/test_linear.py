"""Tests of the linearisation (models.linearize) and of ``study linear``.

References the code did not produce: the closed-form quarter-car transmissibility and a
hand-derived passive state-space model (written out below from eq. 1), and the nonlinear
simulation of the same loops.
"""

from __future__ import annotations

import json

import casadi as ca
import control
import numpy as np
import pandas as pd
import pytest
import scipy.linalg

from suspension_study.models import linearize as lin
from suspension_study.models import registry
from suspension_study.models.catalog import make_loop
from suspension_study.models.force_loop import PAPER_FORCE_LOOP
from suspension_study.models.parameters import get_params
from suspension_study.models.plant import EPS_P, P_SCALE, X_SCALE, hydraulic_quarter_car
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import simulate
from suspension_study.study import cli
from suspension_study.study.errors import UserError
from suspension_study.study.linear_analysis import analyse_controller
from suspension_study.study.runs import RunSettings

PAPER = get_params("paper")
TS = 1e-3


def closed_form(params, f_hz):
    """Closed-form passive quarter-car responses to road displacement, s = j 2 pi f.

    With D(s) = m_s m_u s^4 + (m_s + m_u) b_s s^3 + (m_s k_t + (m_s + m_u) k_s) s^2
    + b_s k_t s + k_s k_t:
    zs/zr = k_t (b_s s + k_s)/D, (zs - zu)/zr = -k_t m_s s^2/D,
    (zu - zr)/zr = -s^2 (m_s m_u s^2 + (m_s + m_u)(b_s s + k_s))/D.
    """
    ms, mu, ks, bs, kt = params.m_s, params.m_u, params.k_s, params.b_s, params.k_t
    s = 2j * np.pi * np.asarray(f_hz)
    den = ms * mu * s**4 + (ms + mu) * bs * s**3 + (ms * kt + (ms + mu) * ks) * s**2
    den = den + bs * kt * s + ks * kt
    return {
        "zs_ddot": s**2 * kt * (bs * s + ks) / den,
        "susp_defl": -kt * ms * s**2 / den,
        "tyre_defl": -(s**2) * (ms * mu * s**2 + (ms + mu) * (bs * s + ks)) / den,
    }


# --------------------------------------------------------------------------------------------
# passive: closed form, hand-derived matrices, discrete vs continuous


def test_passive_matrices_equal_hand_derived_model_exactly():
    ms, mu, ks, bs, kt = PAPER.m_s, PAPER.m_u, PAPER.k_s, PAPER.b_s, PAPER.k_t
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-ks / ms, -bs / ms, ks / ms, bs / ms],
            [0.0, 0.0, 0.0, 1.0],
            [ks / mu, bs / mu, -(ks + kt) / mu, -bs / mu],
        ]
    )
    b = np.array([[0.0], [0.0], [0.0], [kt / mu]])
    c = np.array(
        [
            [1.0, 0, 0, 0],  # zs
            [0, 0, 1.0, 0],  # zu
            [0, 1.0, 0, 0],  # zs_dot
            [0, 0, 0, 1.0],  # zu_dot
            a[1],  # zs_ddot
            a[3],  # zu_ddot
            [1.0, 0, -1.0, 0],  # susp_defl
            [0, 0, 1.0, 0],  # tyre_defl
        ]
    )
    d = np.array([[0.0], [0], [0], [0], [0], [kt / mu], [0], [-1.0]])
    model = lin.continuous_passive(PAPER)
    np.testing.assert_array_equal(model.A, a)
    np.testing.assert_array_equal(model.B, b)
    np.testing.assert_array_equal(model.C, c)
    np.testing.assert_array_equal(model.D, d)
    assert model.dt == 0.0 and model.state_names == ("zs", "zs_dot", "zu", "zu_dot")


@pytest.mark.parametrize("params_name", ["paper", "alleyne1995"])
def test_passive_transmissibility_equals_closed_form(params_name):
    params = get_params(params_name)
    f = np.logspace(-1, 2, 61)
    model = lin.continuous_passive(params)
    h = lin.complex_response(model, f)
    ref = closed_form(params, f)
    for out, expected in ref.items():
        rel = np.abs(h[model.output_index(out)] - expected) / np.abs(expected)
        assert np.max(rel) < 1e-8, (out, np.max(rel))  # measured 7.6e-13
    bode = lin.frequency_response(model, f, ["road_to_body_acc"])
    np.testing.assert_allclose(bode["mag"], np.abs(ref["zs_ddot"]), rtol=1e-8)


def test_discrete_passive_loop_agrees_with_continuous_model():
    """The discrete passive loop is RK4 (h = 0.25 ms) with the road linearly interpolated.

    A_d vs expm(A Ts): the RK4 error per period is about n_sub*(h*w_max)^5/120 = 2.5e-11
    (w_max = 59 rad/s, wheel hop); 1e-8 allows for its growth. Frequency responses: linear
    interpolation of a sampled sine scales its fundamental by sinc(f Ts)^2 (triangle
    kernel), which is taken out before comparing; what remains is RK4 error and the images
    at k/Ts +- f aliased back (measured below 1e-6 up to 20 Hz), checked to 1e-5.
    The tyre deflection zu - z_r(t_k) uses the sampled road directly, so only zu goes
    through the interpolation: (H_tyre + 1) is compared.
    """
    loop = make_loop("passive", PAPER)
    disc = lin.linearise(loop, PAPER)
    cont = lin.continuous_passive(PAPER)
    assert np.max(np.abs(disc.A - scipy.linalg.expm(cont.A * TS))) < 1e-8
    f = np.logspace(-1, np.log10(20.0), 40)
    hd = lin.complex_response(disc, f)
    hc = lin.complex_response(cont, f)
    foh = np.sinc(f * TS) ** 2
    for out in ("zs_ddot", "susp_defl"):
        r = hd[disc.output_index(out)] / (hc[cont.output_index(out)] * foh)
        assert np.max(np.abs(r - 1)) < 1e-5, out
    r = (hd[disc.output_index("tyre_defl")] + 1) / ((hc[cont.output_index("tyre_defl")] + 1) * foh)
    assert np.max(np.abs(r - 1)) < 1e-5


def test_valve_linearisation_at_rest_is_flow_gain_times_sqrt_ps():
    """d(p_L_dot)/d(x_v) at x_v = 0, p_L = 0 is gamma*sqrt(P_s) (module docstring)."""
    p = PAPER.to_vector()
    ps = PAPER.P_s
    smooth_root = np.sqrt(0.5 * (ps + np.sqrt(ps**2 + EPS_P**2)))  # the smooth sqrt at P_s
    assert smooth_root / np.sqrt(ps) - 1 < 0.2 * (EPS_P / ps) ** 2
    for smooth, root in ((True, smooth_root), (False, np.sqrt(ps))):
        plant = hydraulic_quarter_car(smooth)
        x = ca.SX.sym("x", plant.nx)
        jac = ca.Function("j", [x], [ca.jacobian(plant.rhs(x, 0, 0, p), x)])
        a = np.array(jac(np.zeros(plant.nx)))
        expected = PAPER.gamma * root * X_SCALE / P_SCALE
        assert a[4, 5] == pytest.approx(expected, rel=1e-14, abs=0)
        assert a[4, 4] == pytest.approx(-PAPER.beta, rel=1e-14)  # only leakage acts on p_L


# --------------------------------------------------------------------------------------------
# linear vs nonlinear simulation

FREQS = (0.5, 1.5, 4.0, 10.0, 20.0)
AMPLITUDE = 1e-3  # m
FROZEN = {"af": {"alpha_1": 0.0}, "af-afc": {"alpha_1": 0.0, "alpha_2": 0.0}}


def steady_phasor(res, f, out, n_periods):
    """Least-squares complex amplitude of ``out`` at ``f`` over the last ``n_periods`` periods.

    ``out(t) ~ Re(c) sin(w t) + Im(c) cos(w t) + constant + linear trend`` (the last two
    absorb the slowest transient); ``c`` is returned, so ``|c|`` is the amplitude and the
    ratio of two phasors their relative phase.
    """
    t = res.t
    sel = t >= t[-1] - n_periods / f
    ts = t[sel] - t[sel].mean()
    x = np.column_stack(
        [np.sin(2 * np.pi * f * t[sel]), np.cos(2 * np.pi * f * t[sel]), np.ones(ts.size), ts]
    )
    c = np.linalg.lstsq(x, res[out][sel], rcond=None)[0]
    return complex(c[0], c[1])


def sine_errors(name, gains, freqs=FREQS, settle=8.0):
    """{(f, output): (amplitude error dB, phase error deg)} of the linear model against the
    nonlinear simulation; the simulated response is taken relative to the simulated road's
    own phasor, so the road's phase convention does not matter."""
    loop = make_loop(name, PAPER)
    model = lin.linearise(loop, PAPER, gains)
    h = lin.complex_response(model, np.array(freqs))
    errors = {}
    for k, f in enumerate(freqs):
        n_per = max(4, int(np.ceil(2.0 * f)))
        road = make_road("sine", settle + n_per / f, TS, amplitude=AMPLITUDE, frequency=f)
        res = simulate(loop, road, PAPER, gains, jit=False)
        road_phasor = steady_phasor(res, f, "zr", n_per)
        assert abs(road_phasor) == pytest.approx(AMPLITUDE, rel=1e-6)
        for out in ("zs_ddot", "susp_defl", "tyre_defl"):
            ratio = steady_phasor(res, f, out, n_per) / road_phasor
            rel = ratio / h[model.output_index(out), k]
            errors[(f, out)] = (20 * np.log10(abs(rel)), float(np.degrees(np.angle(rel))))
    return errors


def sine_errors_db(name, gains, freqs=FREQS, settle=8.0):
    return {k: v[0] for k, v in sine_errors(name, gains, freqs, settle).items()}


@pytest.mark.parametrize("name", registry.compared_names())
def test_linear_response_matches_nonlinear_simulation_in_amplitude_and_phase(name):
    """1 mm road sines at 0.5-20 Hz; learning frozen in the simulation as in the model.

    Measured: amplitude within 0.002 dB (passive), 0.014 dB (skyhook, LQR, AF), 0.09 dB
    (AF-AFC); phase within 1e-4 deg (passive), 0.06 deg (skyhook, LQR, AF), 0.18 deg
    (AF-AFC). Bounds 0.3 dB and 1 deg. Every margin the study reports depends on phase: a
    one-sample delay missing or added in the linear model is 7.2 deg at 20 Hz (1.8 deg at
    5 Hz), a road input term dropped (B_k1) is of the same order.
    """
    errors = sine_errors(name, FROZEN.get(name))
    worst_db = max(errors.items(), key=lambda kv: abs(kv[1][0]))
    worst_deg = max(errors.items(), key=lambda kv: abs(kv[1][1]))
    assert abs(worst_db[1][0]) < 0.3, worst_db
    assert abs(worst_deg[1][1]) < 1.0, worst_deg


def hand_force_loop(params, gains, c_sky=None):
    """Force loop broken at the valve current, derived by hand (MODEL_NOTES sec. 1-2).

    The actuator linearised at rest, written out from the equations (not from the code):
    ``p_L' = -beta p_L - alpha A (zs' - zu') + gamma sqrt(P_s) x_v``, ``x_v' = (k_v i_v -
    x_v)/tau``, ``f_a = A p_L`` acting on both masses of eq. (1). Discretised exactly with a
    zero-order hold (python-control ``c2d``). The PI of models/controllers.py at q = 0
    (clamps inactive): ``i_v = i_max (Kp + Ki Ts/(z - 1)) (f_cmd - f_a)/f_max`` with
    ``f_cmd = 0`` (force tracking) or ``-c_sky zs'`` (skyhook). Negative-feedback loop
    ``L = i_max/f_max (Kp + Ki Ts/(z - 1)) (f_a + c_sky zs')/i_v``.
    """
    ms, mu, ks, bs, kt = params.m_s, params.m_u, params.k_s, params.b_s, params.k_t
    area = params.A
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
            [-ks / ms, -bs / ms, ks / ms, bs / ms, area / ms, 0.0],
            [0.0, 0.0, 0.0, 1.0, 0.0, 0.0],
            [ks / mu, bs / mu, -(ks + kt) / mu, -bs / mu, -area / mu, 0.0],
            [0.0, -params.alpha * area, 0.0, params.alpha * area, -params.beta,
             params.gamma * np.sqrt(params.P_s)],
            [0.0, 0.0, 0.0, 0.0, 0.0, -1.0 / params.tau],
        ]
    )  # fmt: skip
    b = np.array([[0.0], [0.0], [0.0], [0.0], [0.0], [params.k_v / params.tau]])
    c = np.array([[0.0, 0.0, 0.0, 0.0, area, 0.0]])  # f_a
    if c_sky is not None:
        c = c + c_sky * np.array([[0.0, 1.0, 0.0, 0.0, 0.0, 0.0]])  # + c_sky zs'
    plant = control.c2d(control.ss(a, b, c, 0.0), TS, method="zoh")
    pi = control.tf([gains["Kp"], gains["Ki"] * TS - gains["Kp"]], [1.0, -1.0], TS)
    # state space throughout: ``tf * ss`` converts the stiff plant to a transfer function
    # (SLICOT's TB04AD when slycot is installed), whose coefficients lose the loop's
    # response (gain margin 13.05 instead of 1.557)
    return gains["i_max"] / gains["f_max"] * control.ss(pi) * plant


@pytest.mark.parametrize("name", ["force-tracking", "skyhook"])
def test_force_loop_margins_equal_a_hand_derived_linear_model(name):
    """Gain and phase margins of the force loop: models.linearize vs :func:`hand_force_loop`.

    The reference is python-control's ``stability_margins`` of the hand-built loop on the
    same frequency grid. Differences come only from RK4 (4 sub-steps) against the exact ZOH
    discretisation. Measured (force-tracking, nominal gains when written): gain margin
    1.557204 vs 1.557222, phase margin 8.0208 vs 8.0210 deg at 103 / 83 Hz. Bounds: 1e-3
    relative on the gain margin and its crossover, 0.05 deg on the phase margin. Catches a
    sign, gain or one-sample-delay error in the linearised PI, valve or piston coupling
    (one extra sample costs 30 deg of phase at the 83 Hz crossover).
    """
    loop = make_loop(name, PAPER)
    # the hand model is the paper's loop: PI without load-flow compensation
    gains = {**loop.controller.default_gains(), **PAPER_FORCE_LOOP}
    ref_sys = hand_force_loop(PAPER, gains, gains.get("c_sky"))
    grid = lin.margin_grid(TS, 4000)
    w = 2 * np.pi * grid
    resp = np.asarray(ref_sys(np.exp(1j * w * TS))).ravel()
    gm, pm, _, wpc, wgc, _ = control.stability_margins(
        (np.abs(resp), np.degrees(np.unwrap(np.angle(resp))), w)
    )
    got = lin.loop_margins(loop, PAPER, gains, freq_hz=grid, disk=False)["force_loop"]
    assert got["gain_margin"] == pytest.approx(gm, rel=1e-3)
    assert got["phase_crossover_hz"] == pytest.approx(wpc / (2 * np.pi), rel=1e-3)
    assert got["phase_margin_deg"] == pytest.approx(pm, abs=0.05)
    assert got["gain_crossover_hz"] == pytest.approx(wgc / (2 * np.pi), rel=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["af", "af-afc"])
def test_learning_on_agrees_above_4hz_only(name):
    """With the nominal learning rates the rule bases keep adapting during the run.

    The linear model (learning frozen) then still agrees within 1 dB from 4 Hz up, while at
    0.5-1.5 Hz the adapted loop differs by several dB (measured up to 7 dB): a frozen-learning
    linearisation describes the adaptive loop only on time scales shorter than its learning.
    """
    errors = sine_errors_db(name, None, freqs=(4.0, 10.0, 20.0))
    assert max(abs(v) for v in errors.values()) < 1.0, errors


# --------------------------------------------------------------------------------------------
# loops, margins, stability summary


@pytest.mark.parametrize("name", ["skyhook", "lqr", "af", "af-afc"])
def test_closing_each_broken_loop_gives_the_closed_loop_poles(name):
    loop = make_loop(name, PAPER)
    model = lin.linearise(loop, PAPER)
    expected = np.sort_complex(model.poles())
    transfers = lin.loop_transfers(loop, PAPER)
    assert set(transfers) == {"force_loop", "outer_loop"}
    for lt in transfers.values():
        got = np.sort_complex(lt.closed_loop_poles())
        np.testing.assert_allclose(got, expected, atol=1e-10)


@pytest.mark.parametrize("name", ["skyhook", "af-afc"])
def test_fast_margins_agree_with_python_control(name):
    loop = make_loop(name, PAPER)
    full = lin.loop_margins(loop, PAPER)
    summary = lin.stability_summary(loop, PAPER.to_vector(), loop.controller.gain_vector())
    for key, tag in (("force_loop", "force"), ("outer_loop", "outer")):
        for a, b in (("gain_margin_db", "gm_db"), ("phase_margin_deg", "pm_deg")):
            ref, got = full[key][a], summary[f"{tag}_{b}"]
            if ref is None:
                assert got is None
            else:
                assert got == pytest.approx(ref, rel=1e-4, abs=1e-6)
        # disk margin: control.disk_margins on the same loop, on a dense grid, made denser
        # around its worst frequency (AF-AFC's outer loop has a peak of |S - 1/2| ~ 160 that
        # a uniform 20000-point grid misses by 1 %)
        lt_ss = lin.loop_transfers(loop, PAPER)[key].to_ss()
        omega = 2 * np.pi * lin.margin_grid(TS, 20000)
        s_dev = np.abs(1 / (1 + lt_ss(np.exp(1j * omega * TS))) - 0.5)
        w_peak = omega[int(np.argmax(s_dev))]
        omega = np.sort(np.concatenate([omega, np.linspace(0.98 * w_peak, 1.02 * w_peak, 20001)]))
        dm, _, _ = control.disk_margins(lt_ss, omega)
        fast = lin.fast_margins(lin.loop_transfers(loop, PAPER)[key], lin.margin_grid(TS, 600))
        assert fast["disk_margin"] == pytest.approx(float(dm), rel=1e-3)


def test_stability_summary_fields_and_cache():
    loop = make_loop("af-afc", PAPER)
    g = loop.controller.gain_vector()
    s1 = lin.stability_summary(loop, PAPER.to_vector(), g)
    n_cached = len(lin._COMPILED)
    s2 = lin.stability_summary(loop, PAPER.with_values(m_s=350.0).to_vector(), g)
    assert len(lin._COMPILED) == n_cached  # compiled once per loop
    for s in (s1, s2):
        assert set(s) >= {"stable", "max_abs_pole", "gain_margin_db", "phase_margin_deg"}
        assert isinstance(s["stable"], bool) and 0 < s["max_abs_pole"] < 1
    assert s1["max_abs_pole"] != s2["max_abs_pole"]
    passive = make_loop("passive", PAPER)
    s = lin.stability_summary(passive, PAPER.to_vector(), np.zeros(0))
    assert s["stable"] and s["gain_margin_db"] is None


def test_learning_states_are_frozen_and_no_unit_poles():
    loop = make_loop("af-afc", PAPER)
    model = lin.linearise(loop, PAPER)
    assert set(model.frozen) == set(lin.learning_states(loop))
    assert model.state_names[-3:] == ("e_prev", "a_prev_n", "q_pi")
    assert len(model.state_names) == 9
    assert np.all(np.abs(model.poles()) < 1 - 1e-6)
    poles = lin.eigen_table(model)
    assert {"z_abs", "f_n_hz", "zeta", "stable"} <= set(poles.columns)


@pytest.mark.parametrize("name", ["af", "af-afc"])
def test_equilibrium_with_learned_state(name):
    """Learning frozen at the end of a step run; plant and PI moved to the equilibrium."""
    loop = make_loop(name, PAPER)
    road = make_road("step", 1.0, TS)
    res = simulate(loop, road, PAPER, jit=False)
    x = loop.initial_state(0.0)
    idx = [loop.state_names.index(n) for n in lin.learning_states(loop)]
    x[idx] = res.states[idx, -1]
    with pytest.raises(lin.LinearisationError, match="residual"):
        lin.linearise(loop, PAPER, None, x)  # rest is no equilibrium of the learned loop
    x_op = lin.equilibrium(loop, PAPER, None, x)
    np.testing.assert_array_equal(x_op[idx], x[idx])
    model = lin.linearise(loop, PAPER, None, x_op)
    assert model.residual < lin.EQUILIBRIUM_TOL
    assert abs(model.operating_point()["outputs"]["force"]) > 1.0  # a static force is held
    expected = np.sort_complex(model.poles())
    for lt in lin.loop_transfers(loop, PAPER, None, x_op).values():
        np.testing.assert_allclose(np.sort_complex(lt.closed_loop_poles()), expected, atol=1e-9)


# --------------------------------------------------------------------------------------------
# bad input


def test_non_equilibrium_operating_point_is_rejected_with_residual():
    loop = make_loop("skyhook", PAPER)
    x = loop.initial_state(0.0)
    x[0] = 0.01  # body 1 cm up, everything else at rest: springs push it back
    with pytest.raises(lin.LinearisationError, match=r"^x_op: not an equilibrium.*residual"):
        lin.linearise(loop, PAPER, x_op=x)
    settings = RunSettings(params=PAPER, jit=False)
    with pytest.raises(UserError, match=r"^x_op: .*residual \|\|step\(x_op\) - x_op\|\|_inf"):
        analyse_controller("skyhook", settings, np.array([1.0, 10.0]), x_op=x)


def test_unknown_path_is_rejected():
    model = lin.linearise(make_loop("passive", PAPER), PAPER)
    with pytest.raises(lin.LinearisationError, match=r"^paths: unknown transfer path 'foo'"):
        lin.frequency_response(model, np.array([1.0]), ["foo"])
    with pytest.raises(lin.LinearisationError, match=r"^freq_hz: .*Nyquist"):
        lin.frequency_response(model, np.array([600.0]))


@pytest.mark.parametrize(
    "extra, field",
    [
        (["--paths", "road_to_body_acc,road_to_nowhere"], "paths"),
        (["--freq-max", "600"], "freq-max"),
        (["--at", "end-of:moon"], "at"),
        (["--controller", "pid"], "controller"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys, extra, field):
    rc = cli.main(["linear", "--controller", "passive", "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and f"error: {field}:" in err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------------------------
# command line


def test_cli_linear_all_writes_files(tmp_path, capsys):
    out = tmp_path / "lin"
    assert cli.main(["linear", "--controller", "all", "--points", "60", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for name in registry.compared_names():
        assert f"{name}: linearised at rest (the initial state: static equilibrium" in text
    assert text.count("verdict:") == len(registry.compared_names())
    for f in ("poles.csv", "margins.json", "bode.csv", "bode.png", "poles.png", "manifest.json"):
        assert (out / f).is_file(), f
    bode = pd.read_csv(out / "bode.csv")
    assert list(bode.columns) == ["controller", "path", "freq_hz", "mag", "mag_db", "phase_deg"]
    assert set(bode["path"]) == set(lin.PATHS)
    assert set(bode["controller"]) == set(registry.compared_names())
    assert len(bode) == len(registry.compared_names()) * 4 * 60
    poles = pd.read_csv(out / "poles.csv")
    assert set(poles["controller"]) == set(registry.compared_names())
    margins = json.loads((out / "margins.json").read_text())
    assert margins["passive"]["loops"] == {}
    for name in registry.compared_names()[1:]:
        assert set(margins[name]["loops"]) == {"force_loop", "outer_loop"}
        assert isinstance(margins[name]["stable"], bool)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"] == "linear"


def test_cli_linear_at_end_of_road(tmp_path, capsys):
    out = tmp_path / "lin2"
    argv = ["linear", "--controller", "af", "--at", "end-of:step", "--duration", "1"]
    assert cli.main([*argv, "--points", "20", "--out", str(out)]) == 0
    margins = json.loads((out / "margins.json").read_text())
    op = margins["af"]["operating_point"]
    assert op["at"] == "end-of:step" and op["residual"] < lin.EQUILIBRIUM_TOL
    text = capsys.readouterr().out
    assert "af: linearised at the learning states reached at the end of the step road" in text


# --------------------------------------------------------------------------- batched summaries


def _batch_samples(loop, n: int = 12):
    """A fixed sample set: scattered plants (seed 0), and the PI gain Kp scaled by 1, 5, 20
    and 100 on the first four (x20 and x100 make every active loop unstable, |z| ~ 1.18 and
    1.94), as per-sample gain rows."""
    from suspension_study.study.montecarlo.sampling import default_scatter, draw_samples

    P = np.array(draw_samples(default_scatter(PAPER), n, "random", 0).P)
    G = np.tile(loop.gain_vector(None), (n, 1))
    if "Kp" in loop.gain_names:
        G[:4, loop.gain_names.index("Kp")] *= np.array([1.0, 5.0, 20.0, 100.0])
    return P, G


@pytest.mark.parametrize("name", registry.compared_names())
def test_batched_stability_summaries_equal_the_per_sample_path(name):
    """stability_summaries of a fixed sample set == stability_summary sample by sample.

    Same Jacobians (one mapped Function instead of four calls), same eigenvalue routine, the
    same margin search on the same brackets: spectral radius within 1e-9 (measured 0), the
    stable flags identical (the set has stable and unstable samples), gain/phase margins
    within 1e-9 dB/deg (measured <= 1.1e-12: the batched solve sums in another order), the
    same ``None`` (no crossover), disk margins within 1e-9 relative (measured 7e-16).
    Catches a sample/row mix-up in the mapped call, a wrong block in the stacked loop
    transfers, or a sample stopping its crossing refinement at another iteration.
    """
    loop = make_loop(name, PAPER)
    P, G = _batch_samples(loop)
    got = lin.stability_summaries(loop, P, G)
    flags = []
    for i in range(P.shape[0]):
        ref, row = lin.stability_summary(loop, P[i], G[i]), got.row(i)
        assert set(row) == set(ref)
        assert row["stable"] == ref["stable"], i
        flags.append(ref["stable"])
        assert row["max_abs_pole"] == pytest.approx(ref["max_abs_pole"], abs=1e-9)
        for key, v in ref.items():
            if key in ("stable", "max_abs_pole"):
                continue
            if v is None:
                assert row[key] is None, (i, key)
            elif key == "disk_margin":
                assert row[key] == pytest.approx(v, rel=1e-9), (i, key)
            else:
                assert row[key] == pytest.approx(v, abs=1e-9), (i, key)
    if name != "passive":
        assert True in flags and False in flags  # the set exercises both verdicts
    shared = lin.stability_summaries(loop, P[4:], G[4])  # one gain vector for all
    np.testing.assert_array_equal(shared.max_abs_pole, got.max_abs_pole[4:])
    df = got.to_pandas()
    assert len(df) == P.shape[0] and "phase_margin_deg" in df.columns


@pytest.mark.parametrize("name", ["skyhook", "af-afc"])
def test_batched_disk_margin_agrees_with_python_control(name):
    """Disk margins of the batched summary at the paper plant vs control.disk_margins on a
    dense grid made denser around its worst frequency (the tolerance 1e-3 of
    test_fast_margins_agree_with_python_control, for the same reason)."""
    loop = make_loop(name, PAPER)
    got = lin.stability_summaries(loop, PAPER.to_vector()[None], loop.gain_vector(None))
    dms = []
    for lt in lin.loop_transfers(loop, PAPER).values():
        lt_ss = lt.to_ss()
        omega = 2 * np.pi * lin.margin_grid(TS, 20000)
        s_dev = np.abs(1 / (1 + lt_ss(np.exp(1j * omega * TS))) - 0.5)
        w_peak = omega[int(np.argmax(s_dev))]
        omega = np.sort(np.concatenate([omega, np.linspace(0.98 * w_peak, 1.02 * w_peak, 20001)]))
        dms.append(float(control.disk_margins(lt_ss, omega)[0]))
    assert got.disk_margin[0] == pytest.approx(min(dms), rel=1e-3)


def test_modal_sweep_keeps_the_signs_of_the_exact_response():
    """The modal grid sweep (L from eigenvalues and residues) against the exact solve on the
    Monte Carlo loops: Im L, Re L and |L| - 1 have the same sign at every one of the 600
    grid points (the brackets of the margin search), values within 1e-6 relative (measured
    6e-9 at worst). A defective A (a Jordan block, eigenvectors singular) is evaluated by
    the exact solve everywhere: equal to 1e-14. Catches a wrong residue formula or a missing
    fallback."""
    from suspension_study.models.linearize import batch

    w = 2 * np.pi * lin.margin_grid(TS, 600)
    z = np.exp(1j * w * TS)
    for name in ("skyhook", "lqr", "af", "af-afc"):
        loop = make_loop(name, PAPER)
        P, G = _batch_samples(loop, 8)
        comp = lin._compiled(loop, lin.learning_states(loop))
        m = batch._evaluate_batch(
            batch._batch_function(loop, comp), lin._x_vector(loop, None), P, G
        )
        for lt in batch._loop_stacks(loop, comp, m).values():
            exact = batch._response(lt, z[None])
            fast = batch._sweep(lt, z)
            for f in (np.imag, np.real, lambda v: np.abs(v) - 1):
                np.testing.assert_array_equal(np.sign(f(fast)), np.sign(f(exact)))
            np.testing.assert_allclose(fast, exact, rtol=1e-6)
    a = np.array([[[0.5, 1.0, 0.0], [0.0, 0.5, 1.0], [0.0, 0.0, 0.5]]])
    lt = (a, np.array([[[0.0], [0.0], [1.0]]]), np.array([[[1.0, 0.0, 0.0]]]), np.zeros((1, 1, 1)))
    np.testing.assert_allclose(batch._sweep(lt, z), batch._response(lt, z[None]), rtol=1e-14)


def test_batched_summaries_reject_bad_shapes():
    loop = make_loop("skyhook", PAPER)
    with pytest.raises(lin.LinearisationError, match=r"^P: "):
        lin.stability_summaries(loop, np.zeros((2, 3)), loop.gain_vector(None))
    with pytest.raises(lin.LinearisationError, match=r"^G: "):
        lin.stability_summaries(loop, np.tile(PAPER.to_vector(), (2, 1)), np.zeros(2))


@pytest.mark.parametrize("name", ["passive", "skyhook", "af-afc"])
def test_complex_response_equals_python_control(name):
    """The numpy response C (zI - A)^-1 B + D equals python-control's on the same model.

    Both evaluate the same rational function at the same points with different
    algorithms (batched LU solve here, Horner/Hessenberg there); 1e-9 relative leaves room
    for the conditioning of zI - A near the lightly damped poles.
    """
    loop = make_loop(name, PAPER)
    model = lin.linearise(loop, PAPER)
    f = np.logspace(-1, np.log10(0.99 * 0.5 / TS), 200)
    ours = lin.complex_response(model, f)
    ref = np.asarray(model.to_ss().frequency_response(2 * np.pi * f, squeeze=False).complex)
    ref = ref[:, 0, :]
    # relative per point, with a floor of 1e-12 of each output's peak (outputs that are
    # identically zero, such as a passive car's actuator force, must come out zero)
    row_peak = np.max(np.abs(ref), axis=1, keepdims=True)
    bound = 1e-9 * np.abs(ref) + 1e-12 * row_peak + 1e-300
    assert np.all(np.abs(ours - ref) <= bound), np.max(np.abs(ours - ref) / bound)
    cont = lin.continuous_passive(PAPER)
    ours = lin.complex_response(cont, f)
    ref = np.asarray(cont.to_ss().frequency_response(2 * np.pi * f, squeeze=False).complex)
    np.testing.assert_allclose(ours, ref[:, 0, :], rtol=1e-9, atol=0)
