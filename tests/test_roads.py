"""Tests of models.roads against closed forms and the ISO 8608 class definition.

References used here are written out independently of the implementation: the ISO 8608
class table (geometric means and class bounds, in 1e-6 m^3), the power law
Gd(n) = Gd(n0) (n/n0)^-2 with n0 = 0.1 cycles/m, its temporal form G(f) = Gd(f/v)/v, and
the closed-form step, sine and bump profiles.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal

from suspension_study.models.roads import ISO8608_CLASSES, ROAD_NAMES, Road, RoadError, make_road

N0 = 0.1  # cycles/m, ISO 8608 reference spatial frequency


def iso_temporal_band_power(gd_n0: float, speed: float, f1: float, f2: float) -> float:
    """Integral of G(f) = Gd(n0) (f/(v n0))^-2 / v from f1 to f2 Hz, m^2 (by hand)."""
    return gd_n0 * N0**2 * speed * (1.0 / f1 - 1.0 / f2)


# --------------------------------------------------------------------------- ISO 8608 classes


def test_class_values_are_geometric_means_of_the_iso8608_bounds() -> None:
    """Class value = sqrt(lower * upper) of the ISO 8608 class range (exact up to rounding).

    Bounds in 1e-6 m^3 from ISO 8608 (table of road classes): B 32-128, C 128-512,
    D 512-2048, E 2048-8192, F 8192-32768, G 32768-131072. A (< 32) and H (> 131072) are
    open-ended; their means are 16 and 262144 (a factor 4 per class). Tolerance 1e-12
    relative: only float rounding of the products is allowed.
    """
    assert ISO8608_CLASSES["B"] == 64e-6  # exactly the mean, not the upper bound 128e-6
    bounds = {
        "B": (32, 128),
        "C": (128, 512),
        "D": (512, 2048),
        "E": (2048, 8192),
        "F": (8192, 32768),
        "G": (32768, 131072),
    }
    for name, (lower, upper) in bounds.items():
        expected = math.sqrt(lower * upper) * 1e-6
        assert ISO8608_CLASSES[name] == pytest.approx(expected, rel=1e-12)
        assert upper * 1e-6 == pytest.approx(2.0 * ISO8608_CLASSES[name], rel=1e-12)
    assert ISO8608_CLASSES["A"] == pytest.approx(16e-6, rel=1e-12)
    assert ISO8608_CLASSES["H"] == pytest.approx(262144e-6, rel=1e-12)
    assert list(ISO8608_CLASSES) == list("ABCDEFGH")


# --------------------------------------------------------------------------- ISO 8608 spectrum


@pytest.fixture(scope="module")
def long_class_c_roads() -> list[Road]:
    """Three 200 s class-C roads at 20 m/s, dt = 5 ms (Nyquist 100 Hz, no clipping)."""
    return [
        make_road("iso8608", 200.0, 0.005, road_class="C", speed=20.0, seed=seed)
        for seed in range(3)
    ]


@pytest.mark.parametrize(
    "band", [(0.5, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, 8.0), (8.0, 16.0), (16.0, 32.0)]
)
def test_iso8608_band_power_matches_class_psd(long_class_c_roads: list[Road], band) -> None:
    """Welch PSD integrated over an octave band equals the class PSD's integral within 15 %.

    Welch: Hann window, 4096-sample segments (20.48 s, 0.049 Hz resolution), averaged over
    three seeds. The lines have deterministic amplitudes, so the scatter is small; the 15 %
    allows for window leakage at the band edges and the fade-in.
    """
    f1, f2 = band
    road = long_class_c_roads[0]
    assert road.settings["f_min_hz"] <= f1 and f2 <= road.settings["f_max_hz"]
    psd_sum = None
    for r in long_class_c_roads:
        freq, pxx = signal.welch(r.z_r, fs=1.0 / r.dt, nperseg=4096)
        psd_sum = pxx if psd_sum is None else psd_sum + pxx
    pxx = psd_sum / len(long_class_c_roads)
    df = freq[1] - freq[0]
    inside = (freq >= f1) & (freq < f2)
    measured = float(np.sum(pxx[inside]) * df)
    expected = iso_temporal_band_power(256e-6, 20.0, f1, f2)
    assert measured == pytest.approx(expected, rel=0.15)


def test_iso8608_variance_matches_class_psd_integral(long_class_c_roads: list[Road]) -> None:
    """Variance of z_r equals the class PSD integrated over the claimed band within 5 %.

    Parseval: each cosine carries G(f_k) df of power, so the variance approximates the
    integral over [f_min_hz, f_max_hz]; 5 % covers the discrete-line sum and the fade-in.
    """
    for road in long_class_c_roads:
        s = road.settings
        expected = iso_temporal_band_power(256e-6, 20.0, s["f_min_hz"], s["f_max_hz"])
        assert float(np.var(road.z_r)) == pytest.approx(expected, rel=0.05)


def test_iso8608_class_scaling_and_speed() -> None:
    """Class E has 16 times the variance of class C (factor 4 per class, two classes).

    Same seed, speed and grid, so the profiles are identical up to the amplitude factor
    sqrt(16) = 4: tolerance 1e-9 relative.
    """
    kw = {"speed": 15.0, "seed": 4, "fade": 0.0}
    c = make_road("iso8608", 20.0, 0.005, road_class="C", **kw)
    e = make_road("iso8608", 20.0, 0.005, road_class="E", **kw)
    np.testing.assert_allclose(e.z_r, 4.0 * c.z_r, rtol=1e-9, atol=1e-15)


def test_iso8608_nyquist_clipping_is_reported() -> None:
    """n_max v = 56.6 Hz above Nyquist (50 Hz at dt = 10 ms): band clipped below Nyquist."""
    road = make_road("iso8608", 100.0, 0.01, speed=20.0)
    s = road.settings
    assert s["nyquist_clipped"] is True
    assert s["f_max_hz"] < 50.0
    assert s["f_max_hz"] >= 50.0 - s["df_hz"] - 1e-12
    assert s["f_min_hz"] == pytest.approx(0.011 * 20.0, rel=1e-12)
    unclipped = make_road("iso8608", 100.0, 0.005, speed=20.0).settings
    assert unclipped["nyquist_clipped"] is False
    assert unclipped["f_max_hz"] == pytest.approx(2.83 * 20.0, rel=1e-12)


def test_iso8608_seed_reproducibility_and_fade() -> None:
    """Same seed -> identical arrays; other seed -> different road; z_r[0] == 0 exactly."""
    a = make_road("iso8608", 10.0, 0.005, seed=7)
    b = make_road("iso8608", 10.0, 0.005, seed=7)
    c = make_road("iso8608", 10.0, 0.005, seed=8)
    np.testing.assert_array_equal(a.z_r, b.z_r)
    assert np.max(np.abs(a.z_r - c.z_r)) > 1e-3  # class C at 20 m/s: std ~ 1.5 cm
    assert a.z_r[0] == 0.0
    # The raised-cosine fade starts with zero slope, so the first samples are tiny.
    assert abs(a.z_r[1]) < 1e-4 * np.std(a.z_r)
    no_fade = make_road("iso8608", 10.0, 0.005, seed=7, fade=0.0)
    assert no_fade.z_r[0] == 0.0
    # After the fade both records are the same signal (fade only multiplies by 1 there).
    after = a.t >= 0.5
    np.testing.assert_allclose(a.z_r[after], no_fade.z_r[after], rtol=0, atol=1e-15)


# --------------------------------------------------------------------------- deterministic roads


def test_step_closed_form() -> None:
    """z_r = height for t >= t_step else 0; exact (no arithmetic on the values)."""
    road = make_road("step", 2.0, 0.01, height=0.08, t_step=0.7)
    assert road.z_r[0] == 0.0
    assert road.z_r[69] == 0.0  # t = 0.69 s
    assert road.z_r[70] == 0.08  # t = 0.70 s (70 * 0.01 may round below 0.7: still reached)
    assert road.z_r[-1] == 0.08
    bare = {"patch": 0.0, "speed": 10.0, "rise_time": 0.0}
    assert road.settings == {"height": 0.08, "t_step": 0.7, **bare}
    default = make_road("step", 1.0, 0.01)
    assert default.settings == {"height": 0.06, "t_step": 0.5, **bare}
    assert default.z_r[50] == 0.06 and default.z_r[49] == 0.0


def test_step_over_a_contact_patch_is_the_step_averaged_over_it() -> None:
    """A 0.15 m patch at 10 m/s: the mean of the bare step over a window of 15 ms moving with
    the tyre, i.e. a linear ramp from t_step to t_step + 15 ms (tolerance 1e-15 m: one
    multiplication and division each)."""
    road = make_road("step", 1.0, 0.001, height=0.06, t_step=0.5, patch=0.15, speed=10.0)
    t = road.t
    window = 0.015
    expected = np.array([0.06 * np.clip((x - 0.5) / window, 0.0, 1.0) for x in t])
    np.testing.assert_allclose(road.z_r, expected, rtol=0, atol=1e-15)
    assert road.settings["rise_time"] == pytest.approx(0.015, rel=1e-15)
    # the same ramp as a moving average of the bare step over the patch (numerically)
    fine = np.arange(0, 1.0, 1e-6)
    bare = np.where(fine >= 0.5, 0.06, 0.0)
    k = round(window / 1e-6)
    csum = np.concatenate([[0.0], np.cumsum(bare)])
    avg = (csum[k:] - csum[:-k]) / k  # mean over the trailing window [t - 15 ms, t]
    idx = np.searchsorted(fine, t[:-1]) - (k - 1)
    inside = idx >= 0
    np.testing.assert_allclose(road.z_r[:-1][inside], avg[idx[inside]], rtol=0, atol=2 * 0.06 / k)
    with pytest.raises(RoadError, match="patch"):
        make_road("step", 1.0, 0.001, patch=-0.1)


def test_sine_closed_form() -> None:
    """z_r = A sin(2 pi f (t - t0)) after t0, 0 before; tolerance 1e-12 m (float rounding)."""
    road = make_road("sine", 2.0, 0.001, amplitude=0.02, frequency=2.0, t_start=0.25)
    for time, expected in [
        (0.0, 0.0),
        (0.2, 0.0),
        (0.25, 0.0),
        (0.375, 0.02),
        (0.5, 0.0),
        (0.625, -0.02),
        (1.0, 0.0),
        (0.3, 0.02 * math.sin(0.2 * math.pi)),
    ]:
        i = round(time / 0.001)
        assert road.z_r[i] == pytest.approx(expected, abs=1e-12)
    d = make_road("sine", 1.0, 0.001)
    assert d.settings == {"amplitude": 0.05, "frequency": 3.0, "t_start": 0.0}
    assert d.z_r[round(1 / 12 / 0.001)] == pytest.approx(0.05 * math.sin(math.pi / 2), abs=1e-3)


def test_bump_closed_form() -> None:
    """1 - cos bump: h at mid-bump, h/2 at quarter points, 0 outside; tolerance 1e-12 m."""
    # length 2 m at 10 m/s lasts 0.2 s, from 0.5 s to 0.7 s.
    road = make_road("bump", 1.5, 0.001, height=0.05, length=2.0, speed=10.0, t_start=0.5)
    for time, expected in [
        (0.0, 0.0),
        (0.49, 0.0),
        (0.5, 0.0),
        (0.55, 0.025),
        (0.6, 0.05),
        (0.65, 0.025),
        (0.7, 0.0),
        (0.75, 0.0),
        (1.5, 0.0),
    ]:
        assert road.z_r[round(time / 0.001)] == pytest.approx(expected, abs=1e-12)
    assert np.max(road.z_r) == pytest.approx(0.05, abs=1e-12)
    assert make_road("bump", 1.0, 0.01).settings == {
        "height": 0.05,
        "length": 2.0,
        "speed": 10.0,
        "t_start": 0.5,
    }


@pytest.mark.parametrize("name", ROAD_NAMES)
def test_every_road_starts_at_rest_and_has_json_settings(name: str) -> None:
    """All roads: z_r[0] == 0 exactly, t[0] == 0, uniform grid, settings JSON-serialisable."""
    road = make_road(name, 3.0, 0.002)
    assert road.name == name
    assert road.t[0] == 0.0 and road.z_r[0] == 0.0
    assert road.t.shape == road.z_r.shape == (1501,)
    np.testing.assert_allclose(np.diff(road.t), 0.002, rtol=1e-9)
    json.dumps(road.settings)
    assert road.dt == pytest.approx(0.002, rel=1e-12)
    assert road.duration == pytest.approx(3.0, rel=1e-12)


def test_sample_count_is_rounded() -> None:
    """N = round(duration/dt): 1.0 s at 0.3 s gives t = 0, 0.3, 0.6, 0.9."""
    road = make_road("step", 1.0, 0.3)
    np.testing.assert_allclose(road.t, [0.0, 0.3, 0.6, 0.9], rtol=0, atol=1e-15)


def test_z_r_dot_matches_sine_derivative() -> None:
    """np.gradient of a 1 Hz sine at 1 ms: central-difference error ~ (w dt)^2/6 = 7e-6
    relative, so 1e-4 of the peak velocity inside the record."""
    road = make_road("sine", 2.0, 0.001, amplitude=0.01, frequency=1.0)
    v = road.z_r_dot()
    exact = 0.01 * 2 * math.pi * np.cos(2 * math.pi * road.t)
    peak = 0.01 * 2 * math.pi
    np.testing.assert_allclose(v[1:-1], exact[1:-1], rtol=0, atol=1e-4 * peak)


def test_road_arrays_are_read_only() -> None:
    road = make_road("step", 1.0, 0.01)
    with pytest.raises(ValueError):
        road.z_r[0] = 1.0


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("name", "duration", "dt", "settings", "field"),
    [
        ("foo", 1.0, 0.01, {}, "road"),
        (3, 1.0, 0.01, {}, "road"),
        ("step", -1, 0.01, {}, "duration"),
        ("step", 0.0, 0.01, {}, "duration"),
        ("step", float("nan"), 0.01, {}, "duration"),
        ("step", "1", 0.01, {}, "duration"),
        ("step", 1.0, 0.0, {}, "dt"),
        ("step", 1.0, -0.01, {}, "dt"),
        ("step", 1.0, 1.0, {}, "dt"),
        ("step", 1.0, 2.0, {}, "dt"),
        ("step", 1.0, float("inf"), {}, "dt"),
        ("step", 1.0, 0.01, {"amplitude": 0.1}, "amplitude"),
        ("step", 1.0, 0.01, {"height": float("nan")}, "height"),
        ("step", 1.0, 0.01, {"height": "tall"}, "height"),
        ("step", 1.0, 0.01, {"t_step": 0.0}, "t_step"),
        ("sine", 1.0, 0.01, {"amplitude": float("nan")}, "amplitude"),
        ("sine", 1.0, 0.01, {"frequency": 0.0}, "frequency"),
        ("sine", 1.0, 0.01, {"frequency": -2.0}, "frequency"),
        ("sine", 1.0, 0.01, {"t_start": -0.1}, "t_start"),
        ("sine", 1.0, 0.01, {"speed": 3.0}, "speed"),
        ("bump", 1.0, 0.01, {"speed": 0}, "speed"),
        ("bump", 1.0, 0.01, {"length": 0.0}, "length"),
        ("bump", 1.0, 0.01, {"height": float("inf")}, "height"),
        ("iso8608", 1.0, 0.01, {"road_class": "Z"}, "road_class"),
        ("iso8608", 1.0, 0.01, {"road_class": 3}, "road_class"),
        ("iso8608", 1.0, 0.01, {"speed": 0}, "speed"),
        ("iso8608", 1.0, 0.01, {"speed": -5.0}, "speed"),
        ("iso8608", 1.0, 0.01, {"seed": 1.5}, "seed"),
        ("iso8608", 1.0, 0.01, {"seed": -1}, "seed"),
        ("iso8608", 1.0, 0.01, {"n_min": 3.0}, "n_min"),
        ("iso8608", 1.0, 0.01, {"n_min": 0.0}, "n_min"),
        ("iso8608", 1.0, 0.01, {"n_max": float("nan")}, "n_max"),
        ("iso8608", 1.0, 0.01, {"fade": -0.1}, "fade"),
        ("iso8608", 1.0, 0.01, {"fade": 5.0}, "fade"),
        ("iso8608", 1.0, 0.01, {"height": 0.1}, "height"),
        # 0.011*20 = 0.22 Hz lower edge above Nyquist (0.1 Hz at dt = 5 s): empty band
        ("iso8608", 100.0, 5.0, {}, "n_max"),
        # band [0.2, 0.21] Hz narrower than the 1 Hz line spacing of a 1 s record: empty
        ("iso8608", 1.0, 0.01, {"speed": 1.0, "n_min": 0.2, "n_max": 0.21}, "n_max"),
    ],
)
def test_road_errors_are_one_line_and_name_the_field(name, duration, dt, settings, field) -> None:
    """Every bad setting raises RoadError (a ValueError) with one line starting 'field:'."""
    with pytest.raises(RoadError) as info:
        make_road(name, duration, dt, **settings)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert "\n" not in message
    assert message.split(":")[0] == field, message


def test_error_messages_read_as_documented() -> None:
    """Spot-check message texts (exact strings)."""
    cases = [
        (("foo", 1.0, 0.01), {}, "road: unknown road 'foo' (allowed: step, sine, bump, iso8608)"),
        (("step", -1, 0.01), {}, "duration: must be a finite number > 0, got -1"),
        (("iso8608", 1.0, 0.01), {"road_class": "Z"}, "road_class: must be one of A-H, got 'Z'"),
        (("iso8608", 1.0, 0.01), {"speed": 0}, "speed: must be > 0 m/s, got 0"),
        (("sine", 1.0, 0.01), {"amplitude": float("nan")}, "amplitude: must be finite, got nan"),
    ]
    for args, kw, expected in cases:
        with pytest.raises(RoadError) as info:
            make_road(*args, **kw)
        assert str(info.value) == expected
    with pytest.raises(RoadError) as info:
        make_road("step", 1.0, 0.01, amplitude=0.1)
    assert "height, t_step" in str(info.value) and "'amplitude'" not in str(info.value)


def test_road_constructor_validates_arrays() -> None:
    with pytest.raises(RoadError):
        Road(name="custom", t=np.array([0.0, 0.1]), z_r=np.zeros(3), settings={})
    with pytest.raises(RoadError):
        Road(name="custom", t=np.array([0.1, 0.2]), z_r=np.zeros(2), settings={})
    with pytest.raises(RoadError):
        Road(name="custom", t=np.array([0.0, 0.1, 0.3]), z_r=np.zeros(3), settings={})
    ok = Road(name="custom", t=[0.0, 0.5, 1.0], z_r=[0.0, 1.0, 0.0], settings={"a": 1})
    assert ok.dt == 0.5 and ok.duration == 1.0
