"""Road excitation profiles for quarter-car studies.

A road is data: the vertical road displacement ``z_r`` (m) at uniformly spaced sample times
``t`` (s), starting at ``t[0] = 0`` with ``z_r[0] = 0`` so that a plant started at its static
equilibrium is at rest. :func:`make_road` builds one of four road types:

``step``
    ``z_r = height`` for ``t >= t_step``, else 0; with a contact ``patch`` (m) driven at
    ``speed`` (m/s), the step as the tyre sees it: averaged over the patch, a linear ramp
    from 0 at ``t_step`` to ``height`` at ``t_step + patch/speed`` (a tyre envelops a kerb over
    its contact patch, 0.1-0.2 m for a car, rather than following its edge).
``sine``
    ``z_r = amplitude * sin(2 pi frequency (t - t_start))`` for ``t >= t_start``, else 0.
``bump``
    One "1 - cos" bump of a given height and length driven over at a given speed:
    ``z_r = height/2 * (1 - cos(2 pi (t - t_start) speed/length))`` for
    ``0 <= t - t_start <= length/speed``, else 0.
``iso8608``
    A random road of an ISO 8608 class, synthesised as a sum of cosines with random phases
    whose one-sided temporal PSD follows the class's displacement PSD
    ``Gd(n) = Gd(n0) (n/n0)^-2`` (``n0 = 0.1`` cycles/m) seen at a constant speed ``v``:
    ``G(f) = Gd(f/v)/v``.

The module does no I/O. Bad settings raise :class:`RoadError` (a :class:`ValueError`) whose
message is one line that starts with the name of the offending field.
"""

from __future__ import annotations

import inspect
import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from suspension_study.models.names import name_problem

__all__ = [
    "ISO8608_CLASSES",
    "ISO8608_N0",
    "ISO8608_WAVINESS",
    "ROADS",
    "ROAD_KINDS",
    "ROAD_NAMES",
    "SETTING_UNITS",
    "Road",
    "RoadError",
    "RoadType",
    "make_road",
    "register_road",
    "road_kind",
    "road_label",
    "road_names",
    "road_short",
    "road_title",
    "settings_label",
]

#: ISO 8608 class values Gd(n0) in m^3 (displacement PSD at n0 = 0.1 cycles/m). These are the
#: geometric means of the class ranges; the upper bound of each class is twice its value.
ISO8608_CLASSES: dict[str, float] = {
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
    "F": 16384e-6,
    "G": 65536e-6,
    "H": 262144e-6,
}

#: Reference spatial frequency of ISO 8608, cycles/m.
ISO8608_N0: float = 0.1
#: Waviness exponent w of the ISO 8608 displacement PSD (dimensionless).
ISO8608_WAVINESS: float = 2.0

# Largest number of sample intervals make_road accepts (guards against dt typos).
_MAX_SAMPLES = 50_000_000
# Relative tolerance on t_step, so that a step time equal to a sample time (up to the
# rounding of arange(N + 1) * dt) counts as reached at that sample.
_STEP_RTOL = 1e-9


class RoadError(ValueError):
    """Invalid road settings; the message is one line naming the field and what is allowed."""


@dataclass(frozen=True, eq=False)
class Road:
    """A sampled road displacement profile.

    Parameters
    ----------
    name : str
        Road type, a name in :data:`ROADS`.
    t : numpy.ndarray
        Sample times in s, shape ``(N + 1,)``, ``t[0] = 0``, uniform spacing ``dt``.
    z_r : numpy.ndarray
        Road displacement at ``t`` in m, shape ``(N + 1,)``.
    settings : dict
        The settings used, with defaults filled in, as plain JSON-able values (for manifests).
        For ``iso8608`` it also holds derived values: ``gd_n0_m3`` (class value, m^3),
        ``f_min_hz`` and ``f_max_hz`` (temporal band actually synthesised, Hz), ``df_hz``
        (line spacing, Hz), ``n_lines`` (number of cosines) and ``nyquist_clipped`` (True when the
        upper end ``n_max * speed`` was cut back below the Nyquist frequency).

    Notes
    -----
    The arrays are stored as read-only float copies. Equality is identity (``eq=False``):
    compare the arrays explicitly when needed.
    """

    name: str
    t: np.ndarray
    z_r: np.ndarray
    settings: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise RoadError(f"name: must be a non-empty string, got {self.name!r}")
        t = np.array(self.t, dtype=float)
        z_r = np.array(self.z_r, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise RoadError(f"t: must be a 1-D array of at least 2 samples, got shape {t.shape}")
        if z_r.shape != t.shape:
            raise RoadError(f"z_r: shape {z_r.shape} must equal the shape of t {t.shape}")
        if not np.all(np.isfinite(t)):
            raise RoadError("t: must be finite")
        if not np.all(np.isfinite(z_r)):
            raise RoadError("z_r: must be finite")
        if t[0] != 0.0:
            raise RoadError(f"t: must start at 0 s, got t[0] = {t[0]}")
        steps = np.diff(t)
        dt = steps[0]
        if dt <= 0.0 or np.max(np.abs(steps - dt)) > 1e-6 * dt:
            raise RoadError("t: must be strictly increasing with uniform spacing")
        if not isinstance(self.settings, dict):
            raise RoadError(f"settings: must be a dict, got {type(self.settings).__name__}")
        t.setflags(write=False)
        z_r.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "z_r", z_r)
        object.__setattr__(self, "settings", dict(self.settings))

    @property
    def dt(self) -> float:
        """Sample spacing in s."""
        return float(self.t[1] - self.t[0])

    @property
    def duration(self) -> float:
        """Time of the last sample in s (``N * dt``)."""
        return float(self.t[-1])

    def z_r_dot(self) -> np.ndarray:
        """Road vertical velocity in m/s by finite differences.

        Returns
        -------
        numpy.ndarray
            ``numpy.gradient(z_r, dt)``: second-order central differences inside the record,
            first-order one-sided differences at the two ends; shape ``(N + 1,)``, m/s.
        """
        return np.gradient(self.z_r, self.dt)


def _fmt(value: Any) -> str:
    """Format a user value for a one-line error message."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return f"{value}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _real(key: str, value: Any) -> float:
    """Return ``value`` as a finite float or raise RoadError naming ``key``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise RoadError(f"{key}: must be a real number, got {_fmt(value)}")
    out = float(value)
    if not math.isfinite(out):
        raise RoadError(f"{key}: must be finite, got {_fmt(value)}")
    return out


def _positive(key: str, value: Any, unit: str) -> float:
    out = _real(key, value)
    if out <= 0.0:
        raise RoadError(f"{key}: must be > 0 {unit}, got {_fmt(value)}")
    return out


def _non_negative(key: str, value: Any, unit: str) -> float:
    out = _real(key, value)
    if out < 0.0:
        raise RoadError(f"{key}: must be >= 0 {unit}, got {_fmt(value)}")
    return out


def _time_grid(duration: Any, dt: Any) -> tuple[float, float, int]:
    """Validate duration and dt; return (duration, dt, N)."""
    if isinstance(duration, bool) or not isinstance(duration, numbers.Real):
        raise RoadError(f"duration: must be a finite number > 0, got {_fmt(duration)}")
    dur = float(duration)
    if not math.isfinite(dur) or dur <= 0.0:
        raise RoadError(f"duration: must be a finite number > 0, got {_fmt(duration)}")
    if isinstance(dt, bool) or not isinstance(dt, numbers.Real):
        raise RoadError(f"dt: must be a finite number > 0 and < duration, got {_fmt(dt)}")
    step = float(dt)
    if not math.isfinite(step) or step <= 0.0 or step >= dur:
        raise RoadError(
            f"dt: must be a finite number > 0 and < duration ({dur:g} s), got {_fmt(dt)}"
        )
    n = round(dur / step)
    if n > _MAX_SAMPLES:
        raise RoadError(
            f"dt: duration/dt gives {n} sample intervals, at most {_MAX_SAMPLES} allowed"
        )
    return dur, step, max(int(n), 1)


def _resolve(name: str, settings: dict[str, Any]) -> dict[str, Any]:
    """Check setting keys against the road's defaults and fill in the missing ones."""
    defaults = ROADS[name].defaults
    for key in settings:
        if key not in defaults:
            allowed = ", ".join(defaults)
            raise RoadError(f"{key}: unknown setting for road '{name}' (allowed: {allowed})")
    merged = dict(defaults)
    merged.update(settings)
    return merged


def _before_end(key: str, time: float, t: np.ndarray) -> None:
    """Refuse a road event after the last sample (the run would never see it)."""
    if time > t[-1] * (1.0 + _STEP_RTOL):
        raise RoadError(
            f"{key}: must not be after the end of the record ({t[-1]:g} s), got {_fmt(time)} s"
        )


def _step(t: np.ndarray, s: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
    height = _real("height", s["height"])
    t_step = _real("t_step", s["t_step"])
    patch = _non_negative("patch", s["patch"], "m")
    speed = _positive("speed", s["speed"], "m/s")
    if t_step <= 0.0:
        raise RoadError(f"t_step: must be > 0 s so that the road starts at 0, got {_fmt(t_step)}")
    _before_end("t_step", t_step, t)
    reached = t >= t_step * (1.0 - _STEP_RTOL)
    z_r = np.where(reached, height, 0.0)
    rise = patch / speed
    if rise > 0.0:
        z_r = height * np.clip((t - t_step) / rise, 0.0, 1.0)
    return z_r, {
        "height": height,
        "t_step": t_step,
        "patch": patch,
        "speed": speed,
        "rise_time": rise,
    }


def _sine(t: np.ndarray, s: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
    amplitude = _real("amplitude", s["amplitude"])
    frequency = _positive("frequency", s["frequency"], "Hz")
    t_start = _non_negative("t_start", s["t_start"], "s")
    _before_end("t_start", t_start, t)
    f_nyquist = 0.5 / (t[1] - t[0])
    if frequency >= f_nyquist:
        raise RoadError(
            f"frequency: must be below the Nyquist frequency 0.5/dt = {f_nyquist:g} Hz, "
            f"got {_fmt(frequency)} Hz (it would alias to a lower frequency)"
        )
    tau = t - t_start
    z_r = np.where(tau >= 0.0, amplitude * np.sin(2.0 * np.pi * frequency * tau), 0.0)
    return z_r, {"amplitude": amplitude, "frequency": frequency, "t_start": t_start}


def _bump(t: np.ndarray, s: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
    height = _real("height", s["height"])
    length = _positive("length", s["length"], "m")
    speed = _positive("speed", s["speed"], "m/s")
    t_start = _non_negative("t_start", s["t_start"], "s")
    _before_end("t_start", t_start, t)
    if length / speed < t[1] - t[0]:
        raise RoadError(
            f"speed: the bump lasts length/speed = {length / speed:.3g} s, less than one "
            f"sample {t[1] - t[0]:g} s, got {_fmt(speed)} m/s"
        )
    tau = t - t_start
    inside = (tau >= 0.0) & (tau <= length / speed)
    shape = 0.5 * height * (1.0 - np.cos(2.0 * np.pi * tau * speed / length))
    z_r = np.where(inside, shape, 0.0)
    used = {"height": height, "length": length, "speed": speed, "t_start": t_start}
    return z_r, used


def _iso8608(
    t: np.ndarray, n: int, dt: float, s: dict[str, Any]
) -> tuple[np.ndarray, dict[str, Any]]:
    road_class = s["road_class"]
    if not isinstance(road_class, str) or road_class.upper() not in ISO8608_CLASSES:
        raise RoadError(f"road_class: must be one of A-H, got {_fmt(road_class)}")
    road_class = road_class.upper()
    speed = _positive("speed", s["speed"], "m/s")
    seed = s["seed"]
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or int(seed) < 0:
        raise RoadError(f"seed: must be an integer >= 0, got {_fmt(seed)}")
    seed = int(seed)
    n_min = _positive("n_min", s["n_min"], "cycles/m")
    n_max = _positive("n_max", s["n_max"], "cycles/m")
    if n_min >= n_max:
        raise RoadError(f"n_min: must be < n_max ({n_max:g} cycles/m), got {_fmt(n_min)}")
    fade = _non_negative("fade", s["fade"], "s")
    record = n * dt
    if fade > record:
        raise RoadError(f"fade: must be <= the record length {record:g} s, got {_fmt(fade)}")

    # Frequency lines k*df, df = 1/(N dt), inside [n_min v, n_max v] and strictly below the
    # Nyquist frequency (k < N/2), so the cosine sum is an inverse real FFT of length N.
    df = 1.0 / record
    f_nyquist = 0.5 / dt
    f_lo = n_min * speed
    clipped = n_max * speed >= f_nyquist
    f_hi = f_nyquist if clipped else n_max * speed
    k_lo = max(1, math.ceil(f_lo / df - 1e-9))
    k_hi = math.floor(f_hi / df + 1e-9)
    if 2 * k_hi >= n:  # the line at (or above) Nyquist is excluded
        k_hi = (n - 1) // 2
    if k_hi < k_lo:
        raise RoadError(
            f"n_max: band [{f_lo:g}, {n_max * speed:g}] Hz holds no line of spacing "
            f"{df:g} Hz below the Nyquist frequency {f_nyquist:g} Hz "
            "(lower dt, raise duration or widen n_min..n_max)"
        )
    k = np.arange(k_lo, k_hi + 1)
    f_k = k * df
    gd_n0 = ISO8608_CLASSES[road_class]
    # One-sided temporal PSD G(f) = Gd(f/v)/v in m^2/Hz.
    psd = gd_n0 * (f_k / (speed * ISO8608_N0)) ** (-ISO8608_WAVINESS) / speed
    amplitude = np.sqrt(2.0 * psd * df)
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0.0, 2.0 * np.pi, size=k.size)

    spectrum = np.zeros(n // 2 + 1, dtype=complex)
    spectrum[k] = 0.5 * n * amplitude * np.exp(1j * phase)
    periodic = np.fft.irfft(spectrum, n=n)  # sum_k A_k cos(2 pi f_k t_j + phi_k), j < N
    z_r = np.append(periodic, periodic[0])  # t_N = N dt closes the period
    z_r = z_r - z_r[0]
    if fade > 0.0:
        ramp = np.where(t < fade, 0.5 * (1.0 - np.cos(np.pi * np.minimum(t, fade) / fade)), 1.0)
        z_r = z_r * ramp

    used = {
        "road_class": road_class,
        "speed": speed,
        "seed": seed,
        "n_min": n_min,
        "n_max": n_max,
        "fade": fade,
        "gd_n0_m3": gd_n0,
        "f_min_hz": float(f_lo),
        "f_max_hz": float(k_hi * df) if clipped else float(f_hi),
        "nyquist_clipped": bool(clipped),
        "df_hz": float(df),
        "n_lines": int(k.size),
    }
    return z_r, used


def make_road(name: str, duration: float, dt: float, **settings: Any) -> Road:
    """Build a sampled road profile.

    Parameters
    ----------
    name : str
        Road type: a name in :data:`ROADS` (built in: ``'step'``, ``'sine'``, ``'bump'``,
        ``'iso8608'``; more through :func:`register_road`).
    duration : float
        Record length in s, finite and > 0. The record has ``N = round(duration/dt)``
        intervals and ``t = arange(N + 1) * dt``.
    dt : float
        Sample spacing in s, finite, > 0 and < ``duration``.
    **settings
        Settings of the chosen road (defaults in ``ROADS[name].defaults``):

        - ``step``: ``height`` (m, 0.06), ``t_step`` (s, 0.5, must be > 0), ``patch`` (m, 0:
          the bare step, >= 0) and ``speed`` (m/s, 10.0, > 0): the step averaged over a
          contact patch of that length, a ramp of ``patch/speed`` s. A step time equal to a
          sample time up to a relative 1e-9 counts as reached at that sample.
        - ``sine``: ``amplitude`` (m, 0.05), ``frequency`` (Hz, 3.0, > 0 and below the
          Nyquist frequency 0.5/dt), ``t_start`` (s, 0.0, >= 0).
        - ``bump``: ``height`` (m, 0.05), ``length`` (m, 2.0, > 0), ``speed`` (m/s, 10.0,
          > 0, the bump lasting at least one sample), ``t_start`` (s, 0.5, >= 0).

        ``t_step`` and ``t_start`` must not be after the end of the record.
        - ``iso8608``: ``road_class`` ('A'..'H', case-insensitive, 'C'), ``speed`` (m/s, 20.0,
          > 0), ``seed`` (int >= 0, 0), ``n_min`` (cycles/m, 0.011), ``n_max`` (cycles/m,
          2.83, > n_min), ``fade`` (s, 0.5, 0 <= fade <= record length).

    Returns
    -------
    Road
        The sampled road; ``road.settings`` holds the settings used.

    Raises
    ------
    RoadError
        For an unknown road or setting, a non-finite or out-of-range value, or an
        ``iso8608`` band that holds no frequency line below the Nyquist frequency.

    Notes
    -----
    ``iso8608`` synthesis: cosines at ``f_k = k df`` with ``df = 1/(N dt)`` (that is
    ``1/duration`` whenever ``duration`` is a multiple of ``dt``) for every ``k >= 1`` with
    ``n_min v <= f_k <= n_max v`` and ``f_k < 0.5/dt``, amplitudes ``sqrt(2 G(f_k) df)`` with
    ``G(f) = Gd(n0) (f/(v n0))^-2 / v`` and phases uniform on [0, 2 pi) from
    ``numpy.random.default_rng(seed)``. The sum is evaluated exactly by an inverse real FFT.
    The result is shifted so that ``z_r[0] = 0`` and multiplied by the raised cosine
    ``(1 - cos(pi t/fade))/2`` over ``0 <= t < fade``. ``settings['f_min_hz']`` and
    ``settings['f_max_hz']`` give the band used (the upper end is clipped to the highest line
    below Nyquist when ``n_max v`` exceeds it). The same seed at another speed or duration
    gives a different profile.
    """
    if not isinstance(name, str) or name not in ROADS:
        allowed = ", ".join(ROADS)
        raise RoadError(f"road: unknown road {_fmt(name)} (allowed: {allowed})")
    _, step, n = _time_grid(duration, dt)
    merged = _resolve(name, settings)
    t = np.arange(n + 1) * step
    z_r, used = ROADS[name].generate(t, step, merged)
    return Road(name=name, t=t, z_r=z_r, settings=used)


#: A road's words from its settings: ``describe(settings) -> str``. ``settings`` are the
#: settings a built road records (:attr:`Road.settings`) or a result's manifest holds (they
#: may carry other keys, ``name`` among them, and may lack some).
RoadText = Callable[[Mapping[str, Any]], str]

#: Unit of each setting of the built-in roads ('' for a dimensionless one). A registered
#: road's setting of one of these names has this unit (the command line gives it the same
#: flag), unless ``register_road(..., units=...)`` says otherwise.
SETTING_UNITS: dict[str, str] = {
    "height": "m",
    "t_step": "s",
    "patch": "m",
    "speed": "m/s",
    "amplitude": "m",
    "frequency": "Hz",
    "t_start": "s",
    "length": "m",
    "road_class": "",
    "seed": "",
    "n_min": "cycles/m",
    "n_max": "cycles/m",
    "fade": "s",
}


@dataclass(frozen=True)
class RoadType:
    """One registered road type.

    Attributes
    ----------
    name : str
    generate : callable
        ``generate(t, dt, settings) -> (z_r, used)``: ``t`` the sample times (s, from 0,
        spacing ``dt``), ``settings`` the checked keys of ``defaults`` with the user's values;
        returns ``z_r`` (m) at ``t`` and the settings used as JSON-able values. Raise
        :class:`RoadError` for a bad value.
    defaults : dict
        Every setting the road accepts with its default (SI units).
    description : str
        One line for help texts.
    kind : {'event', 'periodic', 'random'}
        What the road stands for: a single obstacle (peaks are what matter: bump-stop
        checks), a steady periodic input, or a random road (RMS values and their 3-sigma
        levels are what matter: the tuning's road-holding limits apply there).
    settings_help : dict
        Setting name -> one line with its unit (``"gap between the bumps, m"``): the help of
        the command-line flag made for a setting no built-in road has (``--road-<name>``).
    label : callable
        ``label(settings) -> str``: the road with its settings in a sentence of the report
        (``"step road (6 cm at 0.5 s)"``). It accepts settings with keys missing (an older
        result's manifest).
    title : callable
        ``title(settings) -> str``: the road with its settings in a figure title
        (``"step 60 mm at 0.5 s"``).
    short : callable
        ``short(settings) -> str``: the road in a table header, as short as tells two such
        roads apart (``"ISO 8608 C"``).
    units : dict
        Setting name -> its unit ('' for none), for every setting in ``defaults``.

    Notes
    -----
    Made by :func:`register_road`, which gives the words and units a road leaves out.
    """

    name: str
    generate: Callable[[np.ndarray, float, dict[str, Any]], tuple[np.ndarray, dict[str, Any]]]
    defaults: dict[str, Any]
    description: str = ""
    kind: str = "event"
    settings_help: dict[str, str] = field(default_factory=dict)
    label: RoadText = field(kw_only=True)
    title: RoadText = field(kw_only=True)
    short: RoadText = field(kw_only=True)
    units: dict[str, str] = field(kw_only=True)


def _unit_of(key: str, units: Mapping[str, str], settings_help: Mapping[str, str]) -> str:
    """The unit of setting ``key`` (:attr:`RoadType.units`)."""
    if key in units:
        return units[key]
    if key in SETTING_UNITS:
        return SETTING_UNITS[key]
    _, comma, unit = settings_help.get(key, "").rpartition(",")
    return unit.strip() if comma else ""


def _num(value: Any, sig: int = 4) -> str:
    """``value`` in ``sig`` significant digits, as the report writes numbers.

    '-' for a missing or NaN value, ``yes``/``no`` for a boolean, an integer in full, text as
    is (the rules of ``reports.html.common.fmt``, which models may not import).
    """
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    if not math.isfinite(x):
        return "-" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return f"{x:.{sig}g}"


def _finite(value: Any) -> bool:
    """Whether ``value`` is a finite Python int or float (not a boolean)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def settings_label(
    name: str,
    settings_units: tuple[tuple[str, str], ...],
    description: str,
    settings: Mapping[str, Any],
) -> str:
    """The default words of a registered road: ``"<name> road (<description>: <settings>)"``.

    Parameters
    ----------
    name : str
        The road's name.
    settings_units : tuple of (str, str)
        The road's settings in their order, each with its unit ('' for none).
    description : str
        Written before the settings ('' for none).
    settings : mapping
        The values; a setting missing from it is left out, keys that are not settings of
        the road are ignored.

    Returns
    -------
    str
        For example ``"double-bump road (two 1-cos bumps a gap apart: height 0.04 m, gap 3
        m)"``; numbers in 4 significant digits, in SI units.
    """
    values = ", ".join(
        f"{key} {_num(settings[key])}{' ' + unit if unit else ''}"
        for key, unit in settings_units
        if key in settings
    )
    inside = ": ".join(part for part in (description, values) if part)
    return f"{name} road ({inside})" if inside else f"{name} road"


def _name_only(name: str, settings: Mapping[str, Any]) -> str:
    """The road's name alone (the default :attr:`RoadType.short`)."""
    return name


def _step_label(s: Mapping[str, Any]) -> str:
    h: Any = s.get("height")
    t = s.get("t_step")
    return f"step road ({_num(100 * h, 3)} cm at {_num(t, 3)} s)" if _finite(h) else "step road"


def _step_title(s: Mapping[str, Any]) -> str:
    what = f"step {1e3 * s.get('height', 0):g} mm at {s.get('t_step'):g} s"
    if s.get("patch"):
        what += f" (over a {1e3 * s['patch']:g} mm patch at {s['speed']:g} m/s)"
    return what


def _sine_label(s: Mapping[str, Any]) -> str:
    a: Any = s.get("amplitude")
    f: Any = s.get("frequency")
    if _finite(a) and _finite(f):
        return f"sine road ({_num(100 * a, 3)} cm, {_num(f, 3)} Hz)"
    return "sine road"


def _sine_title(s: Mapping[str, Any]) -> str:
    return f"sine {1e3 * s.get('amplitude', 0):g} mm at {s.get('frequency'):g} Hz"


def _bump_label(s: Mapping[str, Any]) -> str:
    h = s.get("height", math.nan)
    real = isinstance(h, numbers.Real) and not isinstance(h, bool)
    return f"bump road ({_num(100 * h, 3) if real else '-'} cm)"


def _bump_title(s: Mapping[str, Any]) -> str:
    return f"bump {1e3 * s.get('height', 0):g} mm"


def _iso8608_label(s: Mapping[str, Any]) -> str:
    cls, v, seed = s.get("road_class"), s.get("speed"), s.get("seed")
    return f"ISO 8608 class {cls} road at {_num(v, 3)} m/s (seed {seed})"


def _iso8608_title(s: Mapping[str, Any]) -> str:
    return f"ISO 8608 class {s.get('road_class')} at {s.get('speed'):g} m/s"


def _iso8608_short(s: Mapping[str, Any]) -> str:
    return f"ISO 8608 {s.get('road_class', '')}"


#: The road table: name -> :class:`RoadType` (:func:`make_road` and the CLI read it).
ROADS: dict[str, RoadType] = {}

#: What a road type can stand for (:attr:`RoadType.kind`).
ROAD_KINDS: tuple[str, ...] = ("event", "periodic", "random")


def road_kind(name: str) -> str:
    """The :attr:`RoadType.kind` of road type ``name`` (``'event'`` if not registered)."""
    entry = ROADS.get(name)
    return entry.kind if entry is not None else "event"


def road_label(name: str, settings: Mapping[str, Any]) -> str:
    """Road ``name`` with its settings in a sentence (:attr:`RoadType.label`).

    Parameters
    ----------
    name : str
        The road type; one not registered (a plugin not loaded) is ``"<name> road"``.
    settings : mapping
        Its settings (:attr:`Road.settings` or a manifest's road table); keys may be missing.

    Returns
    -------
    str
    """
    entry = ROADS.get(name)
    return entry.label(settings) if entry is not None else f"{name} road"


def road_title(name: str, settings: Mapping[str, Any]) -> str:
    """Road ``name`` with its settings in a figure title (:attr:`RoadType.title`).

    Parameters
    ----------
    name : str
        The road type; one not registered is ``"<name> road"``.
    settings : mapping
        The settings the built road records (:attr:`Road.settings`).

    Returns
    -------
    str
    """
    entry = ROADS.get(name)
    return entry.title(settings) if entry is not None else f"{name} road"


def road_short(name: str, settings: Mapping[str, Any]) -> str:
    """Road ``name`` in a table header (:attr:`RoadType.short`).

    Parameters
    ----------
    name : str
        The road type; one not registered is its name.
    settings : mapping
        Its settings; keys may be missing.

    Returns
    -------
    str
    """
    entry = ROADS.get(name)
    return entry.short(settings) if entry is not None else name


def register_road(
    name: str,
    generate: Callable[[np.ndarray, float, dict[str, Any]], tuple[np.ndarray, dict[str, Any]]],
    defaults: dict[str, Any],
    description: str = "",
    kind: str = "event",
    settings_help: dict[str, str] | None = None,
    label: RoadText | None = None,
    title: RoadText | None = None,
    short: RoadText | None = None,
    units: dict[str, str] | None = None,
) -> RoadType:
    """Add a road type to :data:`ROADS`.

    Parameters
    ----------
    name : str
        The road's name (``--road``, scenario tables).
    generate : callable
        ``generate(t, dt, settings) -> (z_r, used)`` (:class:`RoadType`).
    defaults : dict
        Every setting the road accepts with its default (SI units). The command line makes
        a flag for each: the built-in roads' flags where one has the setting (``--height``,
        ``--length``, ``--speed``, ``--road-start`` for ``t_start``, ...), else
        ``--road-<name>`` (``_`` written ``-``).
    description : str
        One line for help texts.
    kind : str
        One of :data:`ROAD_KINDS`.
    settings_help : dict, optional
        Setting name -> one line with its unit, the help of the flag it gets.
    label : callable, optional
        ``label(settings) -> str``, the road in a sentence of the report; it must accept
        settings with keys missing. Default: ``"<name> road (<description>: <setting> <value>
        <unit>, ...)"`` (:func:`settings_label`).
    title : callable, optional
        ``title(settings) -> str``, the road in a figure title. Default: as ``label`` without
        the description.
    short : callable, optional
        ``short(settings) -> str``, the road in a table header. Default: the name.
    units : dict, optional
        Setting name -> its unit ('' for none), for the default words. Default for a setting
        not given: the unit of a built-in setting of that name (:data:`SETTING_UNITS`), else
        the text after the last comma of its ``settings_help`` line
        (``"distance between the bumps, m"``: ``m``), else none.

    Returns
    -------
    RoadType

    Raises
    ------
    RoadError
        For a name that cannot work (:func:`models.names.name_problem`), a generator that
        cannot be called as ``generate(t, dt, settings)``, defaults that are not a table of
        setting name -> number, string or boolean (``name``, ``duration`` and ``dt`` are
        make_road's own arguments), a description that is not a string, help or a unit for
        a setting the road does not have, a label, title or short that cannot be called as
        ``label(settings)``. A refused registration leaves :data:`ROADS` as it was.
    """
    problem = name_problem(name, ROADS, "road")
    if problem:
        raise RoadError(problem)
    if not callable(generate):
        raise RoadError(f"generate: must be callable, got {type(generate).__name__}")
    try:
        inspect.signature(generate).bind(np.zeros(2), 1e-3, {})
    except TypeError as exc:
        raise RoadError(
            f"generate: cannot be called as generate(t, dt, settings) ({exc})"
        ) from None
    except ValueError:  # a builtin without a signature: called as is
        pass
    if not isinstance(defaults, dict):
        raise RoadError(f"defaults: must be a table of settings, got {type(defaults).__name__}")
    for key, value in defaults.items():
        if not isinstance(key, str) or not key.isidentifier():
            raise RoadError(f"defaults: setting names must be identifiers, got {_fmt(key)}")
        if key in ("name", "duration", "dt"):
            raise RoadError(f"defaults.{key}: reserved (an argument of make_road itself)")
        if not isinstance(value, (bool, str)) and not (
            isinstance(value, numbers.Real) and math.isfinite(value)
        ):
            raise RoadError(
                f"defaults.{key}: must be a finite number, a string or a boolean, got {_fmt(value)}"
            )
    if not isinstance(description, str):
        raise RoadError(f"description: must be a string, got {type(description).__name__}")
    if kind not in ROAD_KINDS:
        raise RoadError(f"kind: must be one of {', '.join(ROAD_KINDS)}, got {_fmt(kind)}")
    settings_help = dict(settings_help or {})
    for key, text in settings_help.items():
        if key not in defaults:
            raise RoadError(
                f"settings_help.{key}: not a setting of the road (allowed: {', '.join(defaults)})"
            )
        if not isinstance(text, str):
            raise RoadError(f"settings_help.{key}: must be a string, got {_fmt(text)}")
    units = dict(units or {})
    for key, unit in units.items():
        if key not in defaults:
            raise RoadError(
                f"units.{key}: not a setting of the road (allowed: {', '.join(defaults)})"
            )
        if not isinstance(unit, str):
            raise RoadError(f"units.{key}: must be a string, got {_fmt(unit)}")
    for what, words in (("label", label), ("title", title), ("short", short)):
        _check_text(what, words)
    units = {key: _unit_of(key, units, settings_help) for key in defaults}
    # the default words hold data, not the entry (whose repr would then never end)
    named = tuple(units.items())
    road = RoadType(
        name,
        generate,
        dict(defaults),
        description,
        kind,
        settings_help,
        label=label or partial(settings_label, name, named, description),
        title=title or partial(settings_label, name, named, ""),
        short=short or partial(_name_only, name),
        units=units,
    )
    ROADS[name] = road
    return road


def _check_text(what: str, text: RoadText | None) -> None:
    """Refuse a road's words that cannot be called as ``text(settings)`` (None: default)."""
    if text is None:
        return
    if not callable(text):
        raise RoadError(f"{what}: must be callable, got {type(text).__name__}")
    try:
        inspect.signature(text).bind({})
    except TypeError as exc:
        raise RoadError(f"{what}: cannot be called as {what}(settings) ({exc})") from None
    except ValueError:  # a builtin without a signature: called as is
        pass


def road_names() -> tuple[str, ...]:
    """Every registered road type, in registration order."""
    return tuple(ROADS)


register_road(
    "step",
    lambda t, dt, s: _step(t, s),
    {"height": 0.06, "t_step": 0.5, "patch": 0.0, "speed": 10.0},
    "step of a height at a time, optionally as a tyre of a contact patch sees it",
    label=_step_label,
    title=_step_title,
)
register_road(
    "sine",
    lambda t, dt, s: _sine(t, s),
    {"amplitude": 0.05, "frequency": 3.0, "t_start": 0.0},
    "sine of an amplitude and frequency from a start time",
    kind="periodic",
    label=_sine_label,
    title=_sine_title,
)
register_road(
    "bump",
    lambda t, dt, s: _bump(t, s),
    {"height": 0.05, "length": 2.0, "speed": 10.0, "t_start": 0.5},
    "one 1 - cos bump driven over at a speed",
    label=_bump_label,
    title=_bump_title,
)
register_road(
    "iso8608",
    lambda t, dt, s: _iso8608(t, t.size - 1, dt, s),
    {"road_class": "C", "speed": 20.0, "seed": 0, "n_min": 0.011, "n_max": 2.83, "fade": 0.5},
    "random road of an ISO 8608 class at a speed",
    kind="random",
    label=_iso8608_label,
    title=_iso8608_title,
    short=_iso8608_short,
)

#: The built-in road types (:func:`road_names` includes the registered ones).
ROAD_NAMES: tuple[str, ...] = road_names()
