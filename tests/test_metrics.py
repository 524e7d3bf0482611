"""Tests of models.metrics against ISO 2631-1 tabulated values and hand calculations.

Reference Wk factors: ISO 2631-1:1997, Table 3 (principal frequency weightings, Wk column,
nominal one-third-octave centre frequencies 0.1-80 Hz, factors x 1000). The standard itself
was not available here; the values are the ones found identically in several independent
public transcriptions of Table 3 (e.g. ISO-2631 analysis scripts on GitHub) and agree with
the values the test author remembered. Only 0.1-80 Hz is used.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from suspension_study.models.metrics import (
    COMFORT_BANDS,
    METRIC_DESCRIPTIONS,
    METRIC_UNITS,
    G,
    MetricError,
    check_metric_name,
    comfort_band,
    iso2631_awk,
    ride_metrics,
    vdv,
    wk_filter,
    wk_magnitude,
    wk_weighting_tf,
)

# ISO 2631-1:1997 Table 3, Wk, factor x 1000 at nominal third-octave frequencies (Hz).
ISO2631_WK_TABLE = {
    0.1: 31.2, 0.125: 48.6, 0.16: 79.0, 0.2: 121.0, 0.25: 182.0, 0.315: 263.0, 0.4: 352.0,
    0.5: 418.0, 0.63: 459.0, 0.8: 477.0, 1.0: 482.0, 1.25: 484.0, 1.6: 494.0, 2.0: 531.0,
    2.5: 631.0, 3.15: 804.0, 4.0: 967.0, 5.0: 1039.0, 6.3: 1054.0, 8.0: 1036.0, 10.0: 988.0,
    12.5: 902.0, 16.0: 768.0, 20.0: 636.0, 25.0: 513.0, 31.5: 405.0, 40.0: 314.0, 50.0: 246.0,
    63.0: 186.0, 80.0: 132.0,
}  # fmt: skip


# --------------------------------------------------------------------------- Wk weighting


@pytest.mark.parametrize(("freq", "factor"), sorted(ISO2631_WK_TABLE.items()))
def test_wk_magnitude_matches_iso2631_table(freq: float, factor: float) -> None:
    """|Wk(j 2 pi f)| within 2 % of Table 3 (the table is rounded to 3 significant figures
    and evaluated at the nominal frequencies, which are used here too)."""
    assert float(wk_magnitude(np.array([freq]))[0]) == pytest.approx(factor / 1000.0, rel=0.02)


def test_wk_transfer_function_polynomials_agree_with_magnitude() -> None:
    """num/den evaluated with polyval equal the sectioned magnitude to 1e-9 relative (both
    are the same rational function; only rounding differs). Degrees: s^5 over s^8."""
    num, den = wk_weighting_tf()
    assert len(num) == 6 and len(den) == 9
    assert den[0] == pytest.approx(1.0)
    f = np.array(sorted(ISO2631_WK_TABLE))
    s = 1j * 2 * np.pi * f
    from_poly = np.abs(np.polyval(num, s) / np.polyval(den, s))
    np.testing.assert_allclose(from_poly, wk_magnitude(f), rtol=1e-9)
    # Shape of the magnitude: 0 at DC, a maximum of about 1.05 near 6 Hz.
    assert float(wk_magnitude(np.array([0.0]))[0]) == 0.0


@pytest.mark.parametrize("freq", [1.0, 4.0, 8.0])
def test_wk_filter_sine_rms(freq: float) -> None:
    """Long sine at dt = 1 ms: steady-state RMS = |Wk(f)| A/sqrt(2) within 1 %.

    20 s record, first 10 s discarded: the slowest mode (0.4 Hz high pass, zeta = 0.707)
    decays as exp(-1.78 t), negligible after 10 s. The last 10 s hold whole periods.
    Also within 2 % of the Table 3 factor (independent of the implementation).
    """
    dt, amp = 1e-3, 2.0
    t = np.arange(20000) * dt
    a = amp * np.sin(2 * np.pi * freq * t)
    a_w = wk_filter(a, dt)
    assert a_w.shape == a.shape
    rms = float(np.sqrt(np.mean(a_w[10000:] ** 2)))
    assert rms == pytest.approx(
        float(wk_magnitude(np.array([freq]))[0]) * amp / math.sqrt(2), rel=0.01
    )
    assert rms == pytest.approx(ISO2631_WK_TABLE[freq] / 1000 * amp / math.sqrt(2), rel=0.02)


@pytest.mark.parametrize(("dt", "freq"), [(1e-3, 62.5), (2e-3, 31.25), (5e-3, 12.5)])
def test_wk_filter_documented_accuracy_at_one_sixteenth_of_fs(dt: float, freq: float) -> None:
    """Documented limit: within 1 % of |Wk| up to f = 1/(16 dt). Sine at exactly that f,
    RMS over the last half of a 20 s record (transient gone, whole periods)."""
    n = round(20.0 / dt)
    t = np.arange(n) * dt
    a_w = wk_filter(np.sin(2 * np.pi * freq * t), dt)
    rms = float(np.sqrt(np.mean(a_w[n // 2 :] ** 2)))
    assert rms == pytest.approx(float(wk_magnitude(np.array([freq]))[0]) / math.sqrt(2), rel=0.01)


def test_awk_and_vdv_of_zero_signal_are_zero() -> None:
    a = np.zeros(1000)
    assert iso2631_awk(a, 1e-3) == 0.0
    assert vdv(a, 1e-3) == 0.0


def test_vdv_of_sine_closed_form() -> None:
    """VDV of A sin(2 pi 8 t) over T = 60 s: a_w ~ |Wk(8)| A sin, integral of a_w^4 is
    3/8 (|Wk| A)^4 T, so VDV = (3/8 T)^(1/4) |Wk| A. |Wk(8 Hz)| = 1.036 from Table 3.
    Tolerance 2 %: table rounding (< 0.1 %) and the ~1 s start-up transient (a 1/60 share
    of the integral enters with power 1/4)."""
    dt, amp, duration = 1e-3, 1.5, 60.0
    t = np.arange(round(duration / dt)) * dt
    a = amp * np.sin(2 * np.pi * 8.0 * t)
    expected = (3.0 / 8.0 * duration) ** 0.25 * 1.036 * amp
    assert vdv(a, dt) == pytest.approx(expected, rel=0.02)
    # a_w of the same record: |Wk| A / sqrt(2), 2 %.
    assert iso2631_awk(a, dt) == pytest.approx(1.036 * amp / math.sqrt(2), rel=0.02)


@pytest.mark.parametrize("bad_dt", [0.0, -1e-3, float("nan"), float("inf")])
def test_wk_filter_rejects_bad_dt(bad_dt: float) -> None:
    with pytest.raises(MetricError):
        wk_filter(np.zeros(10), bad_dt)


def test_wk_filter_rejects_bad_signal() -> None:
    with pytest.raises(ValueError):
        wk_filter(np.array([0.0, np.nan]), 1e-3)
    with pytest.raises(ValueError):
        wk_filter(np.zeros((3, 3)), 1e-3)
    with pytest.raises(ValueError):
        wk_magnitude(np.array([-1.0]))


# --------------------------------------------------------------------------- comfort bands


@pytest.mark.parametrize(
    ("a_w", "label"),
    [
        (0.0, "not uncomfortable"),
        (0.3149, "not uncomfortable"),
        (0.315, "a little uncomfortable"),
        (0.4999, "a little uncomfortable"),
        (0.5, "fairly uncomfortable"),
        (0.63, "fairly uncomfortable"),
        (0.8, "uncomfortable"),
        (1.0, "uncomfortable"),
        (1.25, "very uncomfortable"),
        (1.6, "very uncomfortable"),
        (2.0, "extremely uncomfortable"),
        (2.5, "extremely uncomfortable"),
        (10.0, "extremely uncomfortable"),
    ],
)
def test_comfort_band_highest_reached_lower_limit(a_w: float, label: str) -> None:
    """ISO 2631-1 annex C lower limits 0.315, 0.5, 0.8, 1.25, 2 m/s^2 (bands overlap; the
    highest band whose lower limit is reached wins)."""
    assert comfort_band(a_w) == label


def test_comfort_band_rejects_bad_values() -> None:
    for bad in (-0.1, float("nan"), float("inf"), "0.5"):
        with pytest.raises(ValueError):
            comfort_band(bad)
    assert [lim for lim, _ in COMFORT_BANDS] == [0.0, 0.315, 0.5, 0.8, 1.25, 2.0]


# --------------------------------------------------------------------------- ride_metrics


def _hand_case() -> dict:
    return {
        "t": np.array([0.0, 0.5, 1.0, 1.5]),
        "zs": np.array([0.0, 0.01, -0.02, 0.01]),
        "zu": np.array([0.0, 0.005, -0.01, 0.0]),
        "zr": np.array([0.0, 0.0, 0.01, -0.01]),
        "zs_ddot": np.array([0.0, 1.0, -2.0, 1.0]),
        "force": np.array([0.0, 100.0, -300.0, 200.0]),
        "m_s": 300.0,
        "m_u": 50.0,
        "k_t": 200000.0,
    }


def test_ride_metrics_hand_computed() -> None:
    """Four-sample record computed by hand; tolerance 1e-12 relative (float rounding only).

    susp = zs - zu = [0, 0.005, -0.01, 0.01]; tyre = zu - zr = [0, 0.005, -0.02, 0.01], so
    k_t (zu - zr) = [0, 1000, -4000, 2000] N against the static load 350 G = 3432.3 N: the
    largest unloading is 2000 N (lift-off ratio 0.583), the largest compression 4000 N
    (1.165), and the tyre never leaves the road. Rattle space 0.1 m; the last 10 % of four
    samples is the last one, zs - zr = 0.02 m.
    """
    static = 350.0 * 9.80665
    m = ride_metrics(**_hand_case(), rattle_space=0.1)
    expected = {
        "rms_body_acc": math.sqrt((1 + 4 + 1) / 4),
        "peak_body_acc": 2.0,
        "peak_body_disp": 0.02,
        "rms_susp_defl": math.sqrt((0.005**2 + 0.01**2 + 0.01**2) / 4),
        "peak_susp_defl": 0.01,
        "rms_tyre_defl": math.sqrt((0.005**2 + 0.02**2 + 0.01**2) / 4),
        "peak_tyre_defl": 0.02,
        "lift_off_ratio": 2000.0 / static,
        "lift_off_time": 0.0,
        "peak_tyre_compression_ratio": 4000.0 / static,
        "rms_dyn_tyre_load_ratio": math.sqrt((1000.0**2 + 4000.0**2 + 2000.0**2) / 4) / static,
        "rattle_space_use": 0.01 / 0.1,
        "final_body_offset": 0.02,
        "rms_force": math.sqrt((100.0**2 + 300.0**2 + 200.0**2) / 4),
        "peak_force": 300.0,
    }
    for key, value in expected.items():
        assert m[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
    # Weighted metrics: same definitions as the stand-alone functions at dt = 0.5 s.
    assert m["iso2631_awk"] == pytest.approx(iso2631_awk(_hand_case()["zs_ddot"], 0.5), rel=1e-12)
    assert m["vdv"] == pytest.approx(vdv(_hand_case()["zs_ddot"], 0.5), rel=1e-12)
    assert set(m) == set(expected) | {"iso2631_awk", "vdv"}
    assert all(type(v) is float for v in m.values())


def test_ride_metrics_zero_response() -> None:
    """All-zero response: every metric exactly 0 (and the rattle-space use NaN without a
    rattle space)."""
    z = np.zeros(200)
    t = np.arange(200) * 1e-3
    m = ride_metrics(t, z, z, z, z, z, 290.0, 59.0, 190000.0, rattle_space=0.1)
    assert all(v == 0.0 for v in m.values())
    assert math.isnan(ride_metrics(t, z, z, z, z, z, 290.0, 59.0, 190000.0)["rattle_space_use"])


def test_ride_metrics_tyre_lift_off_ratio() -> None:
    """Static load (m_s + m_u) G equals k_t times the tyre deflection at ratio 1 exactly, and
    the sample at ratio 1 counts as off the road (0.5 s of the record); a compression of the
    same size is compression, not lift-off."""
    case = _hand_case()
    deflection = (case["m_s"] + case["m_u"]) * G / case["k_t"]
    case["zu"] = np.array([0.0, deflection, -deflection, 0.0])
    case["zr"] = np.zeros(4)
    m = ride_metrics(**case)
    assert m["lift_off_ratio"] == pytest.approx(1.0, rel=1e-12)
    assert m["lift_off_time"] == 0.5
    assert m["peak_tyre_compression_ratio"] == pytest.approx(1.0, rel=1e-12)
    case["zu"] = np.array([0.0, 0.0, -2 * deflection, 0.0])
    m = ride_metrics(**case)
    assert m["lift_off_ratio"] == 0.0 and m["lift_off_time"] == 0.0
    assert m["peak_tyre_compression_ratio"] == pytest.approx(2.0, rel=1e-12)


def test_dynamic_tyre_load_uses_the_contact_force_given() -> None:
    """With the contact force of a unilateral tyre, an airborne sample (F_c = 0) is a dynamic
    load of -1 static, not the linear spring's -k_t (zu - zr) beyond it."""
    case = _hand_case()
    static = (case["m_s"] + case["m_u"]) * G
    case["zu"] = np.array([0.0, 0.0, 3 * static / case["k_t"], 0.0])
    case["zr"] = np.zeros(4)
    linear = ride_metrics(**case)
    contact = ride_metrics(**case, dyn_tyre_load=np.array([0.0, 0.0, -static, 0.0]))
    assert linear["rms_dyn_tyre_load_ratio"] == pytest.approx(math.sqrt(9 / 4), rel=1e-12)
    assert contact["rms_dyn_tyre_load_ratio"] == pytest.approx(math.sqrt(1 / 4), rel=1e-12)
    assert contact["lift_off_ratio"] == pytest.approx(3.0, rel=1e-12)


def test_renamed_metric_names_its_replacement() -> None:
    """The old 'max_dyn_tyre_load_ratio' (compression counted as lift-off) is refused with the
    names of what replaced it, never answered with another meaning."""
    with pytest.raises(MetricError, match=r"lift_off_ratio.*peak_tyre_compression_ratio"):
        check_metric_name("metric", "max_dyn_tyre_load_ratio")
    assert check_metric_name("metric", "lift_off_ratio") == "lift_off_ratio"
    with pytest.raises(MetricError, match="metric: unknown metric 'nope'"):
        check_metric_name("metric", "nope")


def test_metric_tables_cover_ride_metrics_keys() -> None:
    keys = set(ride_metrics(**_hand_case()))
    assert set(METRIC_UNITS) == keys
    assert set(METRIC_DESCRIPTIONS) == keys
    assert METRIC_UNITS["vdv"] == "m/s^1.75"
    assert METRIC_UNITS["iso2631_awk"] == "m/s^2"


@pytest.mark.parametrize(
    "change",
    [
        {"zs": np.zeros(3)},
        {"force": np.array([0.0, np.nan, 0.0, 0.0])},
        {"t": np.array([0.0, 0.5, 1.5, 2.0])},
        {"t": np.array([0.0, 0.0, 0.0, 0.0])},
        {"t": np.array([0.0])},
        {"m_s": 0.0},
        {"m_u": -1.0},
        {"k_t": float("nan")},
    ],
)
def test_ride_metrics_rejects_bad_input(change: dict) -> None:
    case = _hand_case()
    case.update(change)
    with pytest.raises(MetricError):
        ride_metrics(**case)
