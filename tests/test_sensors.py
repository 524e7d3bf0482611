"""The measurement model (models/sensors.py) against closed forms and scipy.

References the code did not produce: the sample RMS and Welch spectrum (scipy) of white noise,
an exact integer shift, scipy's lfilter for the low-pass, the steady state of an integrating
loop with a biased sensor (algebra), and, for the linearisation, the exact factor z^-d a
delay multiplies a loop transfer by.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy import signal

from suspension_study.models import registry
from suspension_study.models.catalog import make_controller, make_loop
from suspension_study.models.controllers import MEAS_NAMES
from suspension_study.models.linearize import linearise, loop_transfers
from suspension_study.models.parameters import get_params
from suspension_study.models.roads import make_road
from suspension_study.models.sensors import (
    _T_INV,
    DEFAULT,
    SENSOR_SIGNALS,
    SensorError,
    SensorSet,
    SensorSpec,
    measure,
    noise_rows,
)
from suspension_study.models.simulator import simulate
from suspension_study.study.config import load_sensors
from tests.test_cli import run_main

TS = 1e-3
PARAMS = get_params("paper")


def _sensor_rollout(sensors: SensorSet, n: int):
    """The measurement model alone, rolled out: (true signals 10 x N, noise 10 x N) -> measured."""
    nxs = len(sensors.state_names)
    xs = ca.SX.sym("xs", nxs)
    sig = ca.SX.sym("sig", len(SENSOR_SIGNALS))
    noise = ca.SX.sym("n", len(SENSOR_SIGNALS))
    s = ca.SX.sym("s", len(sensors.param_names))
    meas = ca.mtimes(ca.DM(_T_INV), sig)  # the measurement vector of these true signals
    meas_m, xs_next = measure(meas, xs, noise, s, sensors, TS)
    sig_m = ca.mtimes(ca.DM(np.linalg.inv(_T_INV)), meas_m)
    f = ca.Function("sensor", [xs, ca.vertcat(sig, noise), s], [xs_next, sig_m])
    return f.mapaccum(n), sensors.initial_state(), sensors.vector()


def _run(sensors, true, noise):
    roll, x0, s = _sensor_rollout(sensors, true.shape[1])
    _, out = roll(x0, np.vstack([true, noise]), s)
    return np.array(out)


def test_noise_rms_and_flat_spectrum():
    n, rms = 2**16, 0.3
    sensors = SensorSet("t", (SensorSpec("body_acc", noise_rms=rms),))
    out = _run(sensors, np.zeros((10, n)), noise_rows(n, seed=3))
    e = out[SENSOR_SIGNALS.index("body_acc")]
    # sample RMS of 65536 samples: relative std error 1/sqrt(2N) = 0.3 %; 2 % catches a
    # wrong scaling (e.g. variance for RMS, a factor sqrt(2))
    assert np.sqrt(np.mean(e**2)) == pytest.approx(rms, rel=0.02)
    f, psd = signal.welch(e, fs=1 / TS, nperseg=1024)
    level = 2 * rms**2 * TS  # one-sided density of white noise of variance rms^2
    low, high = psd[(f > 5) & (f < 100)].mean(), psd[(f > 300) & (f < 490)].mean()
    # band means over ~100 Welch bins of 64 averages: ~1.5 % scatter; 10 % catches any
    # colouring (a 100 Hz low-pass would cut the high band 10-fold)
    assert low == pytest.approx(level, rel=0.1)
    assert high == pytest.approx(level, rel=0.1)
    # every other signal untouched, and the noise is paired: same seed, same sequence
    others = [i for i, s in enumerate(SENSOR_SIGNALS) if s != "body_acc"]
    assert np.all(out[others] == 0.0)
    np.testing.assert_array_equal(noise_rows(100, 3), noise_rows(100, 3))


@pytest.mark.parametrize("d", [1, 3])
def test_delay_shifts_exactly(d):
    rng = np.random.default_rng(1)
    n = 200
    true = rng.standard_normal((10, n))
    sensors = SensorSet("t", (SensorSpec("force", delay=d),))
    out = _run(sensors, true, np.zeros((10, n)))
    i = SENSOR_SIGNALS.index("force")
    np.testing.assert_array_equal(out[i, d:], true[i, :-d])
    np.testing.assert_array_equal(out[i, :d], 0.0)


def test_lowpass_matches_lfilter():
    rng = np.random.default_rng(2)
    n, fc = 500, 50.0
    true = rng.standard_normal((10, n))
    sensors = SensorSet("t", (SensorSpec("susp_vel", cutoff_hz=fc, delay=1),))
    out = _run(sensors, true, np.zeros((10, n)))
    i = SENSOR_SIGNALS.index("susp_vel")
    a = np.exp(-2 * np.pi * fc * TS)
    ref = signal.lfilter([1 - a], [1, -a], true[i])
    np.testing.assert_allclose(out[i, 1:], ref[:-1], rtol=0, atol=1e-12)


def test_bias_and_gain_error_give_predicted_steady_force():
    """The PI force loop integrates the measured error to zero, so the true force settles at
    (command - bias) / (1 + gain_error)."""
    bias, gain_err, cmd = 50.0, 0.1, 500.0
    sensors = SensorSet("t", (SensorSpec("force", gain_error=gain_err, bias=bias),))
    loop = make_loop("force-tracking", PARAMS, TS, sensors=sensors)
    road = make_road("step", 8.0, TS, height=0.0)
    res = simulate(loop, road, PARAMS, ref=cmd)
    settled = res["force"][res.t > 7.0]
    predicted = (cmd - bias) / (1 + gain_err)
    # measured settling residue well below 0.1 N; 0.5 N (0.1 %) catches a missing gain error
    # (41 N off) or a bias with the wrong sign (100 N off)
    assert np.abs(settled - predicted).max() < 0.5


def test_ideal_sensors_are_the_loop_without_measurement_model():
    ideal = make_loop("lqr", PARAMS, TS)
    assert ideal.nw == 3 and ideal.nx == 7
    assert SensorSet("x", (SensorSpec("body_acc"),)).ideal


def test_delay_multiplies_outer_loop_by_z_to_minus_d():
    """Skyhook's outer law reads only the body velocity: delaying that sensor by d periods
    multiplies the outer loop transfer (broken at the force command) by exactly z^-d."""
    d = 2
    plain = make_loop("skyhook", PARAMS, TS)
    late = make_loop(
        "skyhook", PARAMS, TS, sensors=SensorSet("t", (SensorSpec("body_vel", delay=d),))
    )
    lt0, lt1 = loop_transfers(plain, PARAMS), loop_transfers(late, PARAMS)
    freq = np.array([0.5, 2.0, 10.0, 80.0])
    z = np.exp(2j * np.pi * freq * TS)

    def resp(lt):
        n = lt.A.shape[0]
        return np.array(
            [(lt.C @ np.linalg.solve(zi * np.eye(n) - lt.A, lt.B) + lt.D)[0, 0] for zi in z]
        )

    np.testing.assert_allclose(resp(lt1["outer_loop"]), resp(lt0["outer_loop"]) * z**-d, rtol=1e-8)
    # the delay registers are states of the linear model: d more poles, at z = 0 here
    m0, m1 = linearise(plain, PARAMS), linearise(late, PARAMS)
    assert m1.A.shape[0] == m0.A.shape[0] + d


def test_closing_the_force_loop_with_sensors_gives_the_loop_poles():
    loop = make_loop("lqr", PARAMS, TS, sensors=DEFAULT)
    model = linearise(loop, PARAMS)
    lt = loop_transfers(loop, PARAMS)["force_loop"]
    # unit negative feedback around L = -K P: A_cl = A - B C / (1 + D)
    a_cl = lt.A - lt.B @ lt.C / (1 + lt.D[0, 0])
    p_cl = np.sort_complex(np.linalg.eigvals(a_cl))
    p_model = np.sort_complex(np.linalg.eigvals(model.A))
    np.testing.assert_allclose(p_cl, p_model, atol=1e-8)


@pytest.mark.parametrize("name", registry.all_names())
def test_declared_measures_cover_what_the_controller_reads(name):
    """Numerical Jacobian of the controller w.r.t. the physical signals at a random point: every
    signal it depends on must be declared (the full-state flag relies on it)."""
    e = registry.entry(name)
    ctrl = make_controller(name, PARAMS, TS)
    if ctrl.step is None:
        assert e.measures == ()
        return
    sig = ca.SX.sym("sig", len(SENSOR_SIGNALS))
    meas = ca.mtimes(ca.DM(_T_INV), sig)
    _, u, aux = ctrl.step(ctrl.x0 + 0.01, meas, 0.0, ctrl.gain_vector())
    jac = ca.Function("j", [sig], [ca.jacobian(ca.vertcat(u, aux[0]), sig)])
    rng = np.random.default_rng(0)
    point = rng.normal(0, 0.01, len(SENSOR_SIGNALS)) * np.array(
        [1, 1, 1, 1, 100, 100, 1e4, 1e6, 1e-3, 1]
    )
    used = {SENSOR_SIGNALS[j] for j in np.flatnonzero(np.abs(np.array(jac(point))).max(axis=0) > 0)}
    assert used <= set(e.measures), f"{name} reads {used - set(e.measures)} undeclared"
    assert len(MEAS_NAMES) == len(SENSOR_SIGNALS)


def test_full_state_flags():
    assert not registry.entry("skyhook").full_state
    assert not registry.entry("passive").full_state
    for name in ("lqr", "af", "af-afc"):
        assert registry.entry(name).full_state


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[body_acc]\nnoise_rms = -0.1\n", "sensors.body_acc.noise_rms"),
        ("[force]\ndelay = 1.5\n", "sensors.force.delay"),
        ("[wheel_speed]\nbias = 1.0\n", "sensors: unknown signal"),
        ("[force]\nlag = 1\n", "sensors.force.lag"),
        ("[tyre_defl]\nnoise_rms = 0.001\n", "sensors.tyre_defl"),
    ],
)
def test_bad_sensor_file_exit_2_one_line(tmp_path, text, field):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(SensorError, match=field.split(":")[0]):
        load_sensors(path)
    code, _, err = run_main(["simulate", "--sensors", str(path), "--out", str(tmp_path / "o")])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_unknown_preset_exit_2(tmp_path):
    code, _, err = run_main(["simulate", "--sensors", "perfect", "--out", str(tmp_path / "o")])
    assert code == 2 and "sensors" in err and len(err.strip().splitlines()) == 1


def test_sensor_file_starting_from_default(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('base = "default"\n[body_acc]\ndelay = 3\n')
    s = load_sensors(path)
    assert s.spec("body_acc").delay == 3
    assert s.spec("force") == DEFAULT.spec("force")


@pytest.mark.parametrize("controller", ["passive", "skyhook"])
def test_monte_carlo_with_sensors_equals_simulate(controller):
    """A Monte Carlo sample at the nominal plant with default sensors gives the metrics (power
    included) of ``simulate`` with the same sensors and noise seed."""
    from suspension_study.study import montecarlo as mc
    from suspension_study.study.montecarlo.sampling import default_scatter
    from suspension_study.study.runs import RunSettings, metrics_of

    settings = RunSettings(params=PARAMS, jit=False, sensors=DEFAULT, noise_seed=4)
    spec = mc.MonteCarloSpec(
        scatter=default_scatter(PARAMS),
        settings=settings,
        n=2,
        sampler="random",
        seed=0,
        duration=1.0,
        chunk_size=2,
        controllers=(controller,),
        scenarios=("step",),
    )
    payload = mc.build_payload(spec, mc.build_jobs(spec), "t")
    df = mc.evaluate_chunk(payload, mc.ChunkTask(0, 0, 1, PARAMS.to_vector()[None, :]))
    loop = make_loop(controller, PARAMS, sensors=DEFAULT)
    from suspension_study.study.scenarios import SCENARIOS

    road = make_road("step", 1.0, TS, **SCENARIOS["step"].settings)
    res = simulate(loop, road, PARAMS, noise_seed=4)
    ref = metrics_of(res, PARAMS)
    for k in ("rms_body_acc", "iso2631_awk", "mean_hydraulic_power", "peak_hydraulic_power"):
        assert df[k].iloc[0] == pytest.approx(ref[k], rel=1e-12, abs=1e-12), k


def test_monte_carlo_scatters_sensor_parameters(tmp_path):
    """``[sensors.<signal>.<field>]`` scatter tables: sampled values become the loop's sensor
    parameters sample by sample (checked against a direct rollout), bad ones exit 2."""
    from suspension_study.models.simulator import loop_inputs, rollout_function
    from suspension_study.study import montecarlo as mc
    from suspension_study.study.errors import UserError
    from suspension_study.study.montecarlo.sampling import draw_samples, scatter_from_dict
    from suspension_study.study.runs import RunSettings

    data = {
        "base": "none",
        "sensors": {"body_vel": {"noise_rms": {"dist": "uniform", "lower": 0.0, "upper": 0.05}}},
    }
    scatter = scatter_from_dict(data, PARAMS, "t", DEFAULT)
    assert scatter.variable_names == ("sensor.body_vel.noise_rms",)
    settings = RunSettings(params=PARAMS, jit=False, sensors=DEFAULT, noise_seed=1)
    spec = mc.MonteCarloSpec(
        scatter=scatter,
        settings=settings,
        n=2,
        sampler="random",
        seed=5,
        duration=0.5,
        chunk_size=2,
        controllers=("skyhook",),
        scenarios=("sine",),
    )
    samples = draw_samples(scatter, 2, "random", 5)
    task = mc.make_tasks(samples, 2)[0]
    df = mc.evaluate_chunk(mc.build_payload(spec, mc.build_jobs(spec), "s"), task)
    loop = make_loop("skyhook", PARAMS, sensors=DEFAULT)
    road = make_road("sine", 0.5, TS)
    w = loop_inputs(loop, road, noise_seed=1)
    roll = rollout_function(loop, w.shape[1])
    i_acc = loop.output_names.index("zs_ddot")
    for i in range(2):
        v = float(samples.values()["sensor.body_vel.noise_rms"][i])
        g = loop.gain_vector(None, {"sensor.body_vel.noise_rms": v})
        y = np.array(roll(loop.initial_state(), w, PARAMS.to_vector(), g)[1])
        assert df["rms_body_acc"].iloc[i] == pytest.approx(
            np.sqrt(np.mean(y[i_acc] ** 2)), rel=1e-12
        )
    assert df["rms_body_acc"].iloc[0] != df["rms_body_acc"].iloc[1]
    bad = {"sensors": {"tyre_defl": {"noise_rms": {"dist": "uniform", "lower": 0, "upper": 1}}}}
    with pytest.raises(UserError, match=r"scatter\.sensors\.tyre_defl\.noise_rms"):
        scatter_from_dict(bad, PARAMS, "t", DEFAULT)
    neg = {"sensors": {"force": {"noise_rms": {"dist": "uniform", "lower": -1, "upper": 1}}}}
    with pytest.raises(UserError, match=r"scatter\.sensors\.force\.noise_rms\.lower"):
        scatter_from_dict(neg, PARAMS, "t", DEFAULT)


def test_compare_marks_full_state_and_records_it(tmp_path):
    import json

    out = tmp_path / "c"
    code, text, _ = run_main(
        ["compare", "--controllers", "passive,skyhook,lqr", "--duration", "0.5", "--no-jit",
         "--sensors", "default", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    rows = {line.split()[0] for line in text.splitlines() if line[:1].isalpha()}
    assert {"skyhook", "lqr*"} <= rows and "skyhook*" not in rows
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["full_state"] == {"passive": False, "skyhook": False, "lqr": True}
    assert manifest["settings"]["sensors"]["name"] == "default"
