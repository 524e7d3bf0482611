"""Ride metrics for quarter-car studies (numpy/scipy, and CasADi for the tuning cost; no I/O).

The comfort metrics follow ISO 2631-1:1997 for vertical whole-body vibration of a seated
person: the acceleration is weighted with the ``Wk`` filter, ``a_w`` is the RMS of the
weighted acceleration and the vibration dose value is ``VDV = (integral a_w(t)^4 dt)^(1/4)``.

``Wk`` is the cascade ``Hh * Hl * Ht * Hs`` with ``s = j 2 pi f`` and ``w_i = 2 pi f_i``:

- band-limiting high pass ``Hh = s^2 / (s^2 + w1 s/Q1 + w1^2)``, ``f1 = 0.4 Hz``,
  ``Q1 = 1/sqrt(2)``;
- band-limiting low pass ``Hl = w2^2 / (s^2 + w2 s/Q2 + w2^2)``, ``f2 = 100 Hz``,
  ``Q2 = 1/sqrt(2)``;
- acceleration-velocity transition ``Ht = (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2)``,
  ``f3 = f4 = 12.5 Hz``, ``Q4 = 0.63``;
- upward step ``Hs = (1 + s/(Q5 w5) + s^2/w5^2) / (1 + s/(Q6 w6) + s^2/w6^2) (w5/w6)^2``,
  ``f5 = 2.37 Hz``, ``Q5 = 0.91``, ``f6 = 3.35 Hz``, ``Q6 = 0.91``.

Bad input raises :class:`MetricError` (a :class:`ValueError`).
"""

from __future__ import annotations

import functools
import math
import numbers
from typing import Any

import casadi as ca
import numpy as np

from suspension_study.models.parameters import G

__all__ = [
    "ACTUATOR_METRIC_UNITS",
    "COMFORT_BANDS",
    "METRIC_DESCRIPTIONS",
    "METRIC_UNITS",
    "G",
    "MetricError",
    "actuator_metrics",
    "check_metric_name",
    "comfort_band",
    "hydraulic_power_metrics",
    "iso2631_awk",
    "mechanical_power_metrics",
    "peak",
    "ride_metrics",
    "ride_metrics_batch",
    "rms",
    "vdv",
    "wk_filter",
    "wk_filter_symbolic",
    "wk_magnitude",
    "wk_weighting_tf",
]


#: ISO 2631-1 annex C comfort reactions as (lower limit of a_w in m/s^2, label). The standard's
#: bands overlap; :func:`comfort_band` returns the highest band whose lower limit is reached.
COMFORT_BANDS: tuple[tuple[float, str], ...] = (
    (0.0, "not uncomfortable"),
    (0.315, "a little uncomfortable"),
    (0.5, "fairly uncomfortable"),
    (0.8, "uncomfortable"),
    (1.25, "very uncomfortable"),
    (2.0, "extremely uncomfortable"),
)

METRIC_UNITS: dict[str, str] = {
    "rms_body_acc": "m/s^2",
    "peak_body_acc": "m/s^2",
    "peak_body_disp": "m",
    "rms_susp_defl": "m",
    "peak_susp_defl": "m",
    "rms_tyre_defl": "m",
    "peak_tyre_defl": "m",
    "lift_off_ratio": "1",
    "lift_off_time": "s",
    "peak_tyre_compression_ratio": "1",
    "rms_dyn_tyre_load_ratio": "1",
    "rattle_space_use": "1",
    "final_body_offset": "m",
    "rms_force": "N",
    "peak_force": "N",
    "iso2631_awk": "m/s^2",
    "vdv": "m/s^1.75",
}

METRIC_DESCRIPTIONS: dict[str, str] = {
    "rms_body_acc": "RMS of the sprung-mass (body) acceleration zs_ddot",
    "peak_body_acc": "maximum of |zs_ddot|",
    "peak_body_disp": "maximum of |zs|, body displacement from static equilibrium",
    "rms_susp_defl": "RMS of the suspension deflection zs - zu",
    "peak_susp_defl": "maximum of |zs - zu|",
    "rms_tyre_defl": "RMS of the tyre deflection zu - zr",
    "peak_tyre_defl": "maximum of |zu - zr|",
    "lift_off_ratio": (
        "maximum of k_t (zu - zr) / ((m_s + m_u) G), the tyre's unloading over the static load "
        "(one-sided); >= 1 means the tyre leaves the road"
    ),
    "lift_off_time": "time the tyre spends off the road (k_t (zu - zr) >= static load), s",
    "peak_tyre_compression_ratio": (
        "maximum of -k_t (zu - zr) / ((m_s + m_u) G), the tyre's dynamic compression over the "
        "static load"
    ),
    "rms_dyn_tyre_load_ratio": (
        "RMS of the dynamic tyre load F_c - (m_s + m_u) G over the static load (road holding "
        "on random roads; F_c the contact force of the run's tyre law, 0 off the road)"
    ),
    "rattle_space_use": (
        "maximum of |zs - zu| over the parameter set's rattle space (>= 1: the suspension "
        "reaches a bump stop)"
    ),
    "final_body_offset": (
        "mean of zs - zr over the last 10 % of the run: how far the body is from the road's "
        "level at the end (on a road that ends level, e.g. step and bump, 0 once settled)"
    ),
    "rms_force": "RMS of the actuator force",
    "peak_force": "maximum of |actuator force|",
    "iso2631_awk": "ISO 2631-1 Wk-weighted RMS body acceleration a_w",
    "vdv": "ISO 2631-1 vibration dose value (integral of a_w(t)^4 dt)^(1/4)",
}

#: Units of the actuator-use metrics of :func:`actuator_metrics`.
ACTUATOR_METRIC_UNITS: dict[str, str] = {"max_valve_current": "A", "max_pressure_ratio": "1"}

#: Units of the hydraulic power metrics of :func:`hydraulic_power_metrics`.
POWER_METRIC_UNITS: dict[str, str] = {
    "mean_hydraulic_power": "W",
    "peak_hydraulic_power": "W",
    "energy_per_km": "J/km",
}

#: Units of the mechanical power metrics of :func:`mechanical_power_metrics`.
MECH_POWER_METRIC_UNITS: dict[str, str] = {
    "mean_mech_power": "W",
    "mean_positive_mech_power": "W",
}

#: Units of the power of a controller above the zero-command hardware's own (``study``
#: layer: needs a second run of the same road and plant with the force command at zero).
IDLE_POWER_METRIC_UNITS: dict[str, str] = {"mean_hydraulic_power_above_idle": "W"}

POWER_METRIC_DESCRIPTIONS: dict[str, str] = {
    "mean_hydraulic_power": "mean of the supply power P_s |Q_L| drawn by the four-way valve",
    "peak_hydraulic_power": "maximum of P_s |Q_L|",
    "energy_per_km": (
        "mean hydraulic power / vehicle speed * 1000 m (roads with a speed: iso8608, bump; "
        "NaN otherwise)"
    ),
    "mean_mech_power": (
        "mean of f_a (zs_dot - zu_dot), the power the actuator delivers to the masses "
        "(< 0: it dissipates on average)"
    ),
    "mean_positive_mech_power": (
        "mean of max(0, f_a (zs_dot - zu_dot)): what an actuator that cannot recover energy "
        "must deliver"
    ),
    "mean_hydraulic_power_above_idle": (
        "mean hydraulic power minus that of the same hardware with the force command at zero "
        "on the same road and plant: the supply power the control itself costs (< 0: less "
        "than the idle hardware's; 0 for the passive suspension, which has no supply)"
    ),
}

_TWO_PI = 2.0 * math.pi
# Wk parameters (ISO 2631-1 / ISO 8041): corner frequencies in Hz and quality factors.
_F1, _Q1 = 0.4, 1.0 / math.sqrt(2.0)
_F2, _Q2 = 100.0, 1.0 / math.sqrt(2.0)
_F3 = 12.5
_F4, _Q4 = 12.5, 0.63
_F5, _Q5 = 2.37, 0.91
_F6, _Q6 = 3.35, 0.91
# Prewarping frequencies are kept below this fraction of the Nyquist frequency.
_PREWARP_MAX_FRACTION = 0.9


class MetricError(ValueError):
    """Invalid input to a ride metric."""


#: Metric names that no longer exist, with what replaced them: a script that asks for one gets
#: :class:`MetricError` naming the replacement (:func:`check_metric_name`), never a metric of
#: another meaning under the old name.
RENAMED_METRICS: dict[str, str] = {
    "max_dyn_tyre_load_ratio": (
        "it was max |k_t (zu - zr)| / static load, which counted the tyre's compression as "
        "lift-off; use lift_off_ratio (one-sided unloading, >= 1: the tyre leaves the road), "
        "peak_tyre_compression_ratio or rms_dyn_tyre_load_ratio"
    ),
}


def check_metric_name(field_name: str, name: str, allowed: Any = None) -> str:
    """Check a metric name a user gave.

    Returns ``name`` if it is a metric of ``allowed`` (default :data:`METRIC_UNITS`), else
    raises :class:`MetricError` starting with ``field_name`` (naming the replacement of a
    renamed metric, :data:`RENAMED_METRICS`).
    """
    names = tuple(METRIC_UNITS) if allowed is None else tuple(allowed)
    if name in names:
        return name
    if name in RENAMED_METRICS:
        raise MetricError(f"{field_name}: metric {name!r} was removed: {RENAMED_METRICS[name]}")
    raise MetricError(f"{field_name}: unknown metric {name!r} (allowed: {', '.join(names)})")


def _wk_sections() -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Analog second-order sections of Wk.

    Returns
    -------
    list of (b, a, w_p)
        Numerator and denominator coefficients in s (highest power first, length 3, monic
        denominator) and the section's characteristic angular frequency ``w_p`` in rad/s,
        used as its bilinear prewarping frequency.
    """
    w1, w2, w3 = _TWO_PI * _F1, _TWO_PI * _F2, _TWO_PI * _F3
    w4, w5, w6 = _TWO_PI * _F4, _TWO_PI * _F5, _TWO_PI * _F6
    high_pass = (np.array([1.0, 0.0, 0.0]), np.array([1.0, w1 / _Q1, w1**2]), w1)
    low_pass = (np.array([0.0, 0.0, w2**2]), np.array([1.0, w2 / _Q2, w2**2]), w2)
    # (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2) = (w4^2/w3) (s + w3) / (s^2 + w4 s/Q4 + w4^2)
    transition = (
        np.array([0.0, w4**2 / w3, w4**2]),
        np.array([1.0, w4 / _Q4, w4**2]),
        w4,
    )
    # Multiplying by (w5/w6)^2 turns Hs into (s^2 + w5 s/Q5 + w5^2) / (s^2 + w6 s/Q6 + w6^2).
    upward_step = (np.array([1.0, w5 / _Q5, w5**2]), np.array([1.0, w6 / _Q6, w6**2]), w6)
    return [high_pass, low_pass, transition, upward_step]


def wk_weighting_tf() -> tuple[np.ndarray, np.ndarray]:
    """ISO 2631-1 Wk weighting as one rational transfer function in s.

    Returns
    -------
    num : numpy.ndarray
        Numerator coefficients, highest power of s first (degree 5).
    den : numpy.ndarray
        Denominator coefficients, highest power of s first (degree 8, monic).

    Notes
    -----
    The product of the four sections spans many decades of coefficient size; for filtering,
    :func:`wk_filter` works section by section instead of from these polynomials.
    """
    num = np.array([1.0])
    den = np.array([1.0])
    for b, a, _ in _wk_sections():
        num = np.polymul(num, b)
        den = np.polymul(den, a)
    return np.trim_zeros(num, "f"), np.trim_zeros(den, "f")


def wk_magnitude(freq_hz: np.ndarray) -> np.ndarray:
    """Magnitude of the analog Wk weighting.

    Parameters
    ----------
    freq_hz : array_like
        Frequencies in Hz (any shape, finite, >= 0).

    Returns
    -------
    numpy.ndarray
        ``|Wk(j 2 pi f)|`` (dimensionless), same shape as ``freq_hz``.
    """
    f = np.asarray(freq_hz, dtype=float)
    if not np.all(np.isfinite(f)) or np.any(f < 0.0):
        raise MetricError("freq_hz: must be finite and >= 0 Hz")
    s = 1j * _TWO_PI * f
    response = np.ones(f.shape, dtype=complex)
    for b, a, _ in _wk_sections():
        response = response * np.polyval(b, s) / np.polyval(a, s)
    return np.abs(response)


def _check_dt(dt: Any) -> float:
    if isinstance(dt, bool) or not isinstance(dt, numbers.Real):
        raise MetricError(f"dt: must be a finite number > 0 s, got {dt!r}")
    out = float(dt)
    if not math.isfinite(out) or out <= 0.0:
        raise MetricError(f"dt: must be a finite number > 0 s, got {out}")
    return out


def _check_signal(name: str, x: Any, min_len: int = 1) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 1 or arr.size < min_len:
        raise MetricError(
            f"{name}: must be a 1-D array of at least {min_len} samples, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise MetricError(f"{name}: must be finite")
    return arr


@functools.lru_cache(maxsize=16)
def _wk_sos(dt: float) -> np.ndarray:
    """Discrete Wk as second-order sections (bilinear transform, prewarped per section)."""
    from scipy import signal  # here: scipy.signal takes a second to import

    w_max = _PREWARP_MAX_FRACTION * math.pi / dt
    rows = []
    for b, a, w_p in _wk_sections():
        w = min(w_p, w_max)
        # Bilinear substitution s = c (z - 1)/(z + 1); c = w/tan(w dt/2) makes the discrete
        # section exact at w. scipy's bilinear uses s = 2 fs (z - 1)/(z + 1), so fs = c/2.
        c = w / math.tan(0.5 * w * dt)
        bz, az = signal.bilinear(b, a, fs=0.5 * c)
        bz = np.concatenate([np.zeros(3 - bz.size), bz])
        az = np.concatenate([np.zeros(3 - az.size), az])
        rows.append(np.concatenate([bz / az[0], az / az[0]]))
    return np.array(rows)


def wk_filter(a: np.ndarray, dt: float) -> np.ndarray:
    """Wk-weight an acceleration time series.

    Parameters
    ----------
    a : array_like
        Acceleration samples in m/s^2, 1-D, uniformly spaced by ``dt``; the filter starts
        from rest (zero initial state).
    dt : float
        Sample spacing in s.

    Returns
    -------
    numpy.ndarray
        Weighted acceleration ``a_w(t)`` in m/s^2, same length as ``a``.

    Notes
    -----
    Each of the four analog sections is discretised with the bilinear transform prewarped at
    its own characteristic frequency (12.5 Hz, 100 Hz, ...; capped at 0.9 times the Nyquist
    frequency) and the cascade runs as second-order sections (``scipy.signal.sosfilt``).
    The magnitude then stays within 1 % of ``|Wk|`` for ``f <= 1/(16 dt)`` (e.g. up to 62 Hz at
    ``dt = 1 ms``, 12.5 Hz at ``dt = 5 ms``) and falls to 0 at the Nyquist frequency, so use a
    fine ``dt`` (1-2 ms) when content above ~20 Hz matters.
    """
    from scipy import signal

    x = _check_signal("a", a)
    step = _check_dt(dt)
    return signal.sosfilt(_wk_sos(step), x)


#: Samples per call of the symbolic Wk filter's chunk (:func:`wk_filter_symbolic`): long
#: enough that CasADi's virtual machine spends its time in the filter's arithmetic, not in
#: calls of the rolled-out step (one call per sample made the tuning's forward derivative of
#: a 5000-sample a_w cost 32-43 ms; measured).
WK_CHUNK = 250


@functools.lru_cache(maxsize=32)
def _wk_chunk(dt: float, length: int) -> ca.Function:
    """``(state, u) -> (state, y)``: ``length`` samples through the Wk sections.

    The sections of :func:`wk_filter` in scipy's direct form II transposed (the form
    ``sosfilt`` runs), as one SX Function.
    """
    sos = _wk_sos(dt)
    z = ca.SX.sym("z", 2 * sos.shape[0])
    u = ca.SX.sym("u", 1, length)
    state = [z[k] for k in range(z.numel())]
    out = []
    for n in range(length):
        x = u[0, n]
        for k, (b0, b1, b2, _, a1, a2) in enumerate(sos):
            y = b0 * x + state[2 * k]
            state[2 * k] = b1 * x - a1 * y + state[2 * k + 1]
            state[2 * k + 1] = b2 * x - a2 * y
            x = y
        out.append(x)
    return ca.Function("wk_chunk", [z, u], [ca.vertcat(*state), ca.horzcat(*out)])


def wk_filter_symbolic(a: ca.MX, dt: float) -> ca.MX:
    """Wk-weight a symbolic acceleration row: :func:`wk_filter` in CasADi.

    Parameters
    ----------
    a : casadi.MX
        Acceleration in m/s^2, a ``1 x N`` row, spacing ``dt``; the filter starts from rest.
    dt : float
        Sample spacing in s.

    Returns
    -------
    casadi.MX
        Weighted acceleration, ``1 x N`` (m/s^2): the same prewarped second-order sections in
        the same arithmetic as ``scipy.signal.sosfilt``, in chunks of :data:`WK_CHUNK` samples
        rolled out with ``mapaccum``.
    """
    step = _check_dt(dt)
    n = a.shape[1]
    if n == 0:
        return a
    nz = 2 * _wk_sos(step).shape[0]
    length = min(WK_CHUNK, n)
    q, r = divmod(n, length)
    z: Any = ca.DM.zeros(nz)
    parts = []
    if q:
        zs, y = _wk_chunk(step, length).mapaccum("wk_roll", q)(z, a[:, : q * length])
        z = zs[:, -1]
        parts.append(y)
    if r:
        parts.append(_wk_chunk(step, r)(z, a[:, q * length :])[1])
    return ca.horzcat(*parts)


def rms(x: Any) -> Any:
    """Root mean square along the last axis.

    Parameters
    ----------
    x : array_like or casadi.MX
        Samples (any unit) along the last axis of a numpy array of any shape, or a ``1 x N``
        CasADi row.

    Returns
    -------
    numpy.ndarray, numpy.float64 or casadi.MX
        ``sqrt(mean(x**2))`` over the last axis, in the unit of ``x``.
    """
    if isinstance(x, (ca.MX, ca.SX)):
        return ca.sqrt(ca.sum2(x**2) / x.shape[1])
    return np.sqrt(np.mean(np.asarray(x, dtype=float) ** 2, axis=-1))


def peak(x: Any) -> Any:
    """Largest absolute value along the last axis (numpy, any shape), in the unit of ``x``."""
    return np.max(np.abs(np.asarray(x, dtype=float)), axis=-1)


def iso2631_awk(a: np.ndarray, dt: float) -> float:
    """ISO 2631-1 frequency-weighted RMS acceleration ``a_w``.

    Parameters
    ----------
    a : array_like
        Vertical acceleration samples in m/s^2, 1-D, spacing ``dt``.
    dt : float
        Sample spacing in s.

    Returns
    -------
    float
        RMS of :func:`wk_filter` ``(a, dt)`` over the whole record, m/s^2 (the filter's start-up
        transient is included).
    """
    return float(rms(wk_filter(a, dt)))


def vdv(a: np.ndarray, dt: float) -> float:
    """ISO 2631-1 vibration dose value.

    Parameters
    ----------
    a : array_like
        Unweighted vertical acceleration samples in m/s^2, 1-D, spacing ``dt``. The Wk
        weighting is applied here.
    dt : float
        Sample spacing in s.

    Returns
    -------
    float
        ``(sum(a_w^4) dt)^(1/4)`` in m/s^1.75 (rectangle rule for the integral of ``a_w^4``
        over the record).
    """
    step = _check_dt(dt)
    a_w = wk_filter(a, step)
    return float((np.sum(a_w**4) * step) ** 0.25)


def comfort_band(a_w: float) -> str:
    """ISO 2631-1 annex C comfort reaction for a weighted RMS acceleration.

    Parameters
    ----------
    a_w : float
        Weighted RMS acceleration in m/s^2, finite and >= 0.

    Returns
    -------
    str
        One of ``'not uncomfortable'`` (< 0.315), ``'a little uncomfortable'`` (0.315-0.63),
        ``'fairly uncomfortable'`` (0.5-1), ``'uncomfortable'`` (0.8-1.6),
        ``'very uncomfortable'`` (1.25-2.5), ``'extremely uncomfortable'`` (> 2).

    Notes
    -----
    The standard's ranges overlap; the label returned is that of the highest band whose lower
    limit is reached (``a_w >= limit``), so e.g. 0.6 m/s^2 gives ``'fairly uncomfortable'``
    and 2.0 m/s^2 gives ``'extremely uncomfortable'``. See :data:`COMFORT_BANDS`.
    """
    if isinstance(a_w, bool) or not isinstance(a_w, numbers.Real):
        raise MetricError(f"a_w: must be a finite number >= 0 m/s^2, got {a_w!r}")
    value = float(a_w)
    if not math.isfinite(value) or value < 0.0:
        raise MetricError(f"a_w: must be a finite number >= 0 m/s^2, got {value}")
    label = COMFORT_BANDS[0][1]
    for limit, name in COMFORT_BANDS:
        if value >= limit:
            label = name
    return label


def _check_param(name: str, value: Any, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise MetricError(f"{name}: must be a finite number > 0 {unit}, got {value!r}")
    out = float(value)
    if not math.isfinite(out) or out <= 0.0:
        raise MetricError(f"{name}: must be a finite number > 0 {unit}, got {out}")
    return out


def _per_run(v: Any) -> Any:
    """A per-run value (a number, or one per leading index) broadcast along the time axis."""
    arr = np.asarray(v, dtype=float)
    return arr[..., None] if arr.ndim else float(arr)


def ride_metrics_batch(
    zs: np.ndarray,
    zu: np.ndarray,
    zr: np.ndarray,
    zs_ddot: np.ndarray,
    force: np.ndarray,
    dt: float,
    m_s: Any,
    m_u: Any,
    k_t: Any,
    dyn_tyre_load: np.ndarray | None = None,
    rattle_space: Any = math.nan,
) -> dict[str, np.ndarray]:
    """The ride metrics of :func:`ride_metrics` along the last axis of any number of runs.

    The one definition of the metrics: :func:`ride_metrics` (one run, checked input) and the
    Monte Carlo (``B x N`` batches) both call it. Nothing is checked here: a NaN or infinite
    sample gives a NaN or infinite metric of its run.

    Parameters
    ----------
    zs, zu, zr : numpy.ndarray
        Sprung-mass, unsprung-mass and road displacements in m, time along the last axis.
    zs_ddot : numpy.ndarray
        Sprung-mass acceleration in m/s^2, same shape.
    force : numpy.ndarray
        Actuator force in N, same shape.
    dt : float
        Sample spacing in s.
    m_s, m_u : float or numpy.ndarray
        Sprung and unsprung masses in kg (one per run: the leading shape).
    k_t : float or numpy.ndarray
        Tyre stiffness in N/m.
    dyn_tyre_load : numpy.ndarray, optional
        Dynamic tyre load in N: the contact force of the road on the tyre minus the static
        load (closed-loop output ``dyn_tyre_load``), same shape as ``zs``; default: the
        linear tyre's ``-k_t (zu - zr)``.
    rattle_space : float or numpy.ndarray
        Suspension working space in m (NaN: ``rattle_space_use`` is NaN).

    Returns
    -------
    dict of str to numpy.ndarray
        :data:`METRIC_UNITS` keys -> values of the leading shape, units as there.
    """
    from scipy import signal

    acc = zs_ddot
    susp = zs - zu
    tyre = zu - zr
    static = _per_run((m_s + m_u) * G)
    unload = _per_run(k_t) * tyre / static  # k_t (zu - zr) / static load
    dyn = -unload if dyn_tyre_load is None else dyn_tyre_load / static
    a_w = signal.sosfilt(_wk_sos(dt), acc, axis=-1)
    tail = max(1, round(0.1 * acc.shape[-1]))
    return {
        "rms_body_acc": rms(acc),
        "peak_body_acc": peak(acc),
        "peak_body_disp": peak(zs),
        "rms_susp_defl": rms(susp),
        "peak_susp_defl": peak(susp),
        "rms_tyre_defl": rms(tyre),
        "peak_tyre_defl": peak(tyre),
        "lift_off_ratio": np.max(unload, axis=-1),
        "lift_off_time": np.sum(unload >= 1.0, axis=-1) * dt,
        "peak_tyre_compression_ratio": np.max(-unload, axis=-1),
        "rms_dyn_tyre_load_ratio": rms(dyn),
        "rattle_space_use": peak(susp) / np.asarray(rattle_space, dtype=float),
        "final_body_offset": np.mean((zs - zr)[..., -tail:], axis=-1),
        "rms_force": rms(force),
        "peak_force": peak(force),
        "iso2631_awk": rms(a_w),
        "vdv": (np.sum(a_w**4, axis=-1) * dt) ** 0.25,
    }


def actuator_metrics(i_v: np.ndarray, p_L: np.ndarray, P_s: Any) -> dict[str, np.ndarray]:
    """Actuator use along the last axis (keys and units of :data:`ACTUATOR_METRIC_UNITS`).

    Parameters
    ----------
    i_v : numpy.ndarray
        Valve current in A, time along the last axis.
    p_L : numpy.ndarray
        Load pressure in Pa, same shape.
    P_s : float or numpy.ndarray
        Supply pressure in Pa (one per run).

    Returns
    -------
    dict of str to numpy.ndarray
        ``max_valve_current`` = max |i_v| (A) and ``max_pressure_ratio`` = max |p_L| / P_s
        (above 1 the model has built more pressure than the supply: a real actuator's relief
        valve would open).
    """
    return {"max_valve_current": peak(i_v), "max_pressure_ratio": peak(p_L) / P_s}


def hydraulic_power_metrics(
    q_valve: np.ndarray, P_s: Any, speed: Any = math.nan
) -> dict[str, np.ndarray]:
    """Hydraulic supply power along the last axis (keys of :data:`POWER_METRIC_UNITS`).

    A critically centred four-way valve draws from the supply exactly the load flow ``Q_L``
    (docs/MODEL.md sec. 10), so the pump at constant supply pressure delivers
    ``P(t) = P_s |Q_L(t)|``; its mean over the run divided by the speed is the energy per
    distance.

    Parameters
    ----------
    q_valve : numpy.ndarray
        Valve load flow ``Q_L`` in m^3/s (closed-loop output ``q_valve``), time along the last
        axis.
    P_s : float or numpy.ndarray
        Supply pressure in Pa (one per run).
    speed : float or numpy.ndarray
        Vehicle speed in m/s (NaN when the road has none: ``energy_per_km`` is then NaN).

    Returns
    -------
    dict of str to numpy.ndarray
        ``mean_hydraulic_power`` W, ``peak_hydraulic_power`` W, ``energy_per_km`` J/km.
    """
    power = np.asarray(P_s, dtype=float)[..., None] * np.abs(q_valve)
    mean = np.mean(power, axis=-1)
    return {
        "mean_hydraulic_power": mean,
        "peak_hydraulic_power": np.max(power, axis=-1),
        "energy_per_km": mean * 1000.0 / np.asarray(speed, dtype=float),
    }


def mechanical_power_metrics(force: np.ndarray, v_rel: np.ndarray) -> dict[str, np.ndarray]:
    """Mechanical actuator power along the last axis (keys of :data:`MECH_POWER_METRIC_UNITS`).

    Parameters
    ----------
    force : numpy.ndarray
        Actuator force f_a in N (on the body upward, on the wheel downward).
    v_rel : numpy.ndarray
        Suspension deflection rate zs_dot - zu_dot in m/s, same shape.

    Returns
    -------
    dict of str to numpy.ndarray
        ``mean_mech_power`` = mean of f_a v_rel (W) and ``mean_positive_mech_power`` = mean
        of max(0, f_a v_rel) (W).
    """
    power = np.asarray(force, dtype=float) * np.asarray(v_rel, dtype=float)
    return {
        "mean_mech_power": np.mean(power, axis=-1),
        "mean_positive_mech_power": np.mean(np.maximum(power, 0.0), axis=-1),
    }


def ride_metrics(
    t: np.ndarray,
    zs: np.ndarray,
    zu: np.ndarray,
    zr: np.ndarray,
    zs_ddot: np.ndarray,
    force: np.ndarray,
    m_s: float,
    m_u: float,
    k_t: float,
    dyn_tyre_load: np.ndarray | None = None,
    rattle_space: float = math.nan,
) -> dict[str, float]:
    """Standard ride metrics of one quarter-car response.

    Parameters
    ----------
    t : array_like
        Sample times in s, 1-D, at least 2 samples, uniform spacing ``dt = t[1] - t[0]``.
    zs, zu, zr : array_like
        Sprung-mass, unsprung-mass and road displacements in m (from static equilibrium),
        same shape as ``t``.
    zs_ddot : array_like
        Sprung-mass acceleration in m/s^2, same shape as ``t``.
    force : array_like
        Actuator force in N, same shape as ``t``.
    m_s, m_u : float
        Sprung and unsprung masses in kg, > 0.
    k_t : float
        Tyre stiffness in N/m, > 0.
    dyn_tyre_load : array_like, optional
        Contact force of the road on the tyre minus the static load, N, same shape as ``t``
        (default: the linear tyre's, ``-k_t (zu - zr)``).
    rattle_space : float
        Suspension working space in m (default NaN: ``rattle_space_use`` is NaN).

    Returns
    -------
    dict of str to float
        Keys and units as in :data:`METRIC_UNITS` (descriptions in
        :data:`METRIC_DESCRIPTIONS`). RMS values are over the whole record (plain sample
        means).
    """
    t_arr = _check_signal("t", t, min_len=2)
    n = t_arr.size
    arrays = {}
    for name, value in (
        ("zs", zs),
        ("zu", zu),
        ("zr", zr),
        ("zs_ddot", zs_ddot),
        ("force", force),
        *((("dyn_tyre_load", dyn_tyre_load),) if dyn_tyre_load is not None else ()),
    ):
        arr = _check_signal(name, value)
        if arr.size != n:
            raise MetricError(f"{name}: must have the {n} samples of t, got {arr.size}")
        arrays[name] = arr
    steps = np.diff(t_arr)
    dt = float(steps[0])
    if dt <= 0.0 or np.max(np.abs(steps - dt)) > 1e-6 * dt:
        raise MetricError("t: must be strictly increasing with uniform spacing")
    ms = _check_param("m_s", m_s, "kg")
    mu = _check_param("m_u", m_u, "kg")
    kt = _check_param("k_t", k_t, "N/m")

    values = ride_metrics_batch(
        arrays["zs"],
        arrays["zu"],
        arrays["zr"],
        arrays["zs_ddot"],
        arrays["force"],
        dt,
        ms,
        mu,
        kt,
        arrays.get("dyn_tyre_load"),
        _check_space(rattle_space),
    )
    return {k: float(v) for k, v in values.items()}


def _check_space(value: Any) -> float:
    if isinstance(value, float) and math.isnan(value):
        return value
    return _check_param("rattle_space", value, "m")
