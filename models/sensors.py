"""The measurement model between the plant and the controller (part of the one closed loop).

A controller reads the named measurements :data:`models.controllers.MEAS_NAMES`. The sensors
of a car do not measure those entries one by one: they measure physical signals
(:data:`SENSOR_SIGNALS`), e.g. the suspension deflection ``zs - zu`` with one height sensor.
The measurement vector is mapped to these signals, every signal goes through its sensor,
and the measured signals are mapped back (the map is linear and invertible, so an ideal
sensor set gives back the exact measurements)::

    body_disp = zs        body_vel = zs_dot     susp_defl = zs - zu    susp_vel = zs_dot - zu_dot
    body_acc  = zs_ddot   wheel_acc = zu_ddot   force = f_a            p_L, x_v
    tyre_defl = zu - z_r

Each sensor (:class:`SensorSpec`), in this order::

    s_k   = (1 + gain_error) * true_k + bias + noise_rms * n_k        n_k ~ N(0, 1), white
    f_k   = a f_(k-1) + (1 - a) s_k,    a = exp(-2 pi cutoff Ts)       (optional low-pass)
    m_k   = f_(k - delay)                                             (whole control periods)

The noise sequences ``n`` are extra rows of the step's input ``w`` (drawn in numpy from a seed
by :func:`noise_rows`, one row per entry of :data:`SENSOR_SIGNALS` whatever the sensor set,
so every controller on the same seed sees the same sequence: comparisons stay paired). The
values ``gain_error``, ``bias``, ``noise_rms`` and ``cutoff`` are entries of the gain vector
``g`` of the closed loop (after the controller's gains, names ``sensor.<signal>.<field>``), so
tuning and Monte Carlo can vary them; whether a signal has a low-pass and how long its delay
is are structural (they set the number of states). The low-pass state and the delay registers
are states of the closed loop after the controller's states; the linearisation differentiates
through them like any other state.

Signals a car cannot measure (:data:`UNMEASURABLE`: the absolute body displacement and the
tyre deflection, which need the road height) have no sensor: a controller that reads them is
*full-state* (:func:`full_state`), and the comparison says so.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

#: Physical signals a sensor measures, in the order of the noise rows of ``w``.
SENSOR_SIGNALS: tuple[str, ...] = (
    "body_disp",
    "body_vel",
    "susp_defl",
    "susp_vel",
    "body_acc",
    "wheel_acc",
    "force",
    "p_L",
    "x_v",
    "tyre_defl",
)

SIGNAL_UNITS: dict[str, str] = {
    "body_disp": "m",
    "body_vel": "m/s",
    "susp_defl": "m",
    "susp_vel": "m/s",
    "body_acc": "m/s^2",
    "wheel_acc": "m/s^2",
    "force": "N",
    "p_L": "Pa",
    "x_v": "m",
    "tyre_defl": "m",
}

#: Signals no sensor of a car measures (need an inertial reference or the road height).
UNMEASURABLE: frozenset[str] = frozenset({"body_disp", "tyre_defl"})

#: Longest sensor delay, control periods: every period of delay is one state of the compiled
#: closed loop (a register), so the step's size, its compile time and the memory of a run's
#: state history grow with it.
MAX_DELAY = 1000

#: Fields of one sensor (TOML keys), with their units relative to the signal's unit.
FIELDS: tuple[str, ...] = ("gain_error", "bias", "noise_rms", "cutoff_hz", "delay")

# sig = T @ meas, meas order MEAS_NAMES = zs, zs_dot, zu, zu_dot, zs_ddot, zu_ddot, force, p_L,
# x_v, z_r
_T = np.array(
    [
        [1, 0, 0, 0, 0, 0, 0, 0, 0, 0],
        [0, 1, 0, 0, 0, 0, 0, 0, 0, 0],
        [1, 0, -1, 0, 0, 0, 0, 0, 0, 0],
        [0, 1, 0, -1, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 1, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 1, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 0, 1, 0, 0, 0],
        [0, 0, 0, 0, 0, 0, 0, 1, 0, 0],
        [0, 0, 0, 0, 0, 0, 0, 0, 1, 0],
        [0, 0, 1, 0, 0, 0, 0, 0, 0, -1],
    ],
    dtype=float,
)
_T_INV = np.linalg.inv(_T)


class SensorError(ValueError):
    """A sensor setting a user gave is not allowed (one-line message naming the field)."""


@dataclass(frozen=True)
class SensorSpec:
    """One sensor of :data:`SENSOR_SIGNALS` (module docstring for the model).

    Attributes
    ----------
    signal : str
        Entry of :data:`SENSOR_SIGNALS`.
    gain_error : float
        Relative scale-factor error (0.01 = reads 1 % high), > -1.
    bias : float
        Constant offset, in the signal's unit (:data:`SIGNAL_UNITS`).
    noise_rms : float
        RMS of the additive white noise per sample, in the signal's unit, >= 0.
    cutoff_hz : float or None
        Corner frequency of the first-order low-pass, Hz (> 0); ``None``: no low-pass.
    delay : int
        Delay in whole control periods, >= 0.
    source : str
        Where the values come from (provenance).
    """

    signal: str
    gain_error: float = 0.0
    bias: float = 0.0
    noise_rms: float = 0.0
    cutoff_hz: float | None = None
    delay: int = 0
    source: str = ""

    def __post_init__(self) -> None:
        where = f"sensors.{self.signal}"
        if self.signal not in SENSOR_SIGNALS:
            raise SensorError(
                f"sensors: unknown signal {self.signal!r} (allowed: {', '.join(SENSOR_SIGNALS)})"
            )
        for name in ("gain_error", "bias", "noise_rms"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise SensorError(f"{where}.{name}: must be a finite number, got {v!r}")
        if self.gain_error <= -1:
            raise SensorError(f"{where}.gain_error: must be > -1, got {self.gain_error}")
        if self.noise_rms < 0:
            unit = SIGNAL_UNITS[self.signal]
            raise SensorError(f"{where}.noise_rms: must be >= 0 {unit}, got {self.noise_rms}")
        c = self.cutoff_hz
        if c is not None and (
            isinstance(c, bool) or not isinstance(c, numbers.Real) or not c > 0 or math.isinf(c)
        ):
            raise SensorError(f"{where}.cutoff_hz: must be a finite number > 0 Hz, got {c!r}")
        d = self.delay
        if isinstance(d, numbers.Real) and not isinstance(d, bool) and float(d).is_integer():
            d = int(d)
            object.__setattr__(self, "delay", d)  # 2.0 periods is 2 periods
        if isinstance(d, bool) or not isinstance(d, numbers.Integral) or d < 0:
            raise SensorError(
                f"{where}.delay: must be a whole number of control periods >= 0, got {d!r}"
            )
        if d > MAX_DELAY:
            raise SensorError(
                f"{where}.delay: at most {MAX_DELAY} control periods (each period of delay is "
                f"a state of the compiled loop), got {d}"
            )

    @property
    def ideal(self) -> bool:
        """Whether this sensor passes its signal through exactly."""
        return (
            self.gain_error == 0
            and self.bias == 0
            and self.noise_rms == 0
            and self.cutoff_hz is None
            and self.delay == 0
        )


@dataclass(frozen=True)
class SensorSet:
    """The sensors of a run: one :class:`SensorSpec` per non-ideal signal.

    Attributes
    ----------
    name : str
        ``ideal``, ``default`` or the file it was read from.
    specs : tuple of SensorSpec
        In :data:`SENSOR_SIGNALS` order, each signal at most once.
    """

    name: str
    specs: tuple[SensorSpec, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        seen = [s.signal for s in self.specs]
        for s in set(seen):
            if seen.count(s) > 1:
                raise SensorError(f"sensors.{s}: given more than once")
        for s in self.specs:
            if s.signal in UNMEASURABLE and not s.ideal:
                raise SensorError(
                    f"sensors.{s.signal}: no sensor measures this signal (it needs the road "
                    "or an inertial reference); leave it out"
                )
        order = sorted(self.specs, key=lambda s: SENSOR_SIGNALS.index(s.signal))
        object.__setattr__(self, "specs", tuple(s for s in order if not s.ideal))

    @property
    def ideal(self) -> bool:
        """Whether every sensor is ideal (the loop then has no measurement model)."""
        return not self.specs

    def spec(self, signal: str) -> SensorSpec:
        """The sensor of ``signal`` (an ideal one when not in the set)."""
        for s in self.specs:
            if s.signal == signal:
                return s
        return SensorSpec(signal)

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of the sensor entries of the loop's gain vector, in order."""
        names = []
        for s in self.specs:
            names += [f"sensor.{s.signal}.{f}" for f in ("gain_error", "bias", "noise_rms")]
            if s.cutoff_hz is not None:
                names.append(f"sensor.{s.signal}.cutoff_hz")
        return tuple(names)

    def vector(self, overrides: dict[str, float] | None = None) -> np.ndarray:
        """Values of :attr:`param_names`, updated by ``overrides`` (name -> value, checked)."""
        values = {}
        for s in self.specs:
            for f in ("gain_error", "bias", "noise_rms"):
                values[f"sensor.{s.signal}.{f}"] = float(getattr(s, f))
            if s.cutoff_hz is not None:
                values[f"sensor.{s.signal}.cutoff_hz"] = float(s.cutoff_hz)
        for k, v in (overrides or {}).items():
            if k not in values:
                raise SensorError(
                    f"{k}: not a parameter of sensor set {self.name!r} "
                    f"(allowed: {', '.join(values) or 'none'})"
                )
            values[k] = v
        for k, v in values.items():
            _, signal, f = k.split(".")
            kwargs = {f: v}
            replace(self.spec(signal), **kwargs)  # validates the value
        return np.array([values[n] for n in self.param_names], dtype=float)

    @property
    def state_names(self) -> tuple[str, ...]:
        """Low-pass and delay-register states, after the controller's states."""
        names = []
        for s in self.specs:
            if s.cutoff_hz is not None:
                names.append(f"sensor.{s.signal}.lowpass")
            names += [f"sensor.{s.signal}.delay_{j + 1}" for j in range(s.delay)]
        return tuple(names)

    def check_run(self, n_periods: int, ts: float) -> None:
        """Refuse a delay the run cannot use: one of at least ``n_periods`` control periods
        (``ts`` s each) means the controller never sees that signal.

        Raises
        ------
        SensorError
        """
        for s in self.specs:
            if s.delay >= n_periods:
                raise SensorError(
                    f"sensors.{s.signal}.delay: {s.delay} control periods ({s.delay * ts:g} s) "
                    f"is not shorter than the run ({n_periods} periods, {n_periods * ts:g} s): "
                    "the controller would never see that signal"
                )

    def initial_state(self) -> np.ndarray:
        """Sensor states of a plant at rest.

        Every register holds the value measured at rest (the bias), as if the car had stood
        still long enough.
        """
        x0 = []
        for s in self.specs:
            n = (s.cutoff_hz is not None) + s.delay
            x0 += [s.bias] * n
        return np.array(x0, dtype=float)

    def describe(self) -> dict[str, Any]:
        """JSON-able description (manifests)."""
        return {
            "name": self.name,
            "sensors": {
                s.signal: {
                    "gain_error": s.gain_error,
                    "bias": s.bias,
                    "noise_rms": s.noise_rms,
                    "cutoff_hz": s.cutoff_hz,
                    "delay": s.delay,
                    "unit": SIGNAL_UNITS[s.signal],
                    "source": s.source,
                }
                for s in self.specs
            },
        }

    def without_bias(self) -> SensorSet:
        """The same set with every bias 0 (the linearisation's operating point)."""
        return replace(self, specs=tuple(replace(s, bias=0.0) for s in self.specs))

    def part(self, name: str) -> SensorSet:
        """The same sensors with one kind of error only (:data:`SENSOR_PARTS`): what that
        kind alone does to a run.

        Raises
        ------
        SensorError
            An unknown part.
        """
        if name not in SENSOR_PARTS:
            raise SensorError(
                f"part: unknown sensor part {name!r} (allowed: {', '.join(SENSOR_PARTS)})"
            )
        keep = SENSOR_PARTS[name]
        ideal = {"gain_error": 0.0, "bias": 0.0, "noise_rms": 0.0, "cutoff_hz": None, "delay": 0}
        specs = tuple(
            replace(s, **{f: v for f, v in ideal.items() if f not in keep}) for s in self.specs
        )
        return SensorSet(f"{self.name}, {name} only", specs)


#: The kinds of error of a sensor model, each with the fields it keeps (:meth:`SensorSet.part`):
#: the random one (noise) and the deterministic ones (scale error and offset, low-pass
#: filters, delays).
SENSOR_PARTS: dict[str, tuple[str, ...]] = {
    "noise": ("noise_rms",),
    "scale and offset": ("gain_error", "bias"),
    "filters": ("cutoff_hz",),
    "delays": ("delay",),
}


IDEAL = SensorSet("ideal")

_G = 9.80665
_TS_DEFAULT = 1e-3

# Provenance of the default sensor set (docs/MODEL.md sec. 9 gives the derivations).
_ACC_SRC = (
    "MEMS accelerometer, Analog Devices ADXL345 datasheet: z-axis noise density 430 ug/sqrt(Hz) "
    "(white over the 500 Hz Nyquist band of 1 kHz sampling); offset after calibration 10 mg and "
    "1 % scale error (toolkit assumption); 1 period of digital read-out"
)
_FORCE_SRC = (
    "force = A (p_1 - p_2) from two 250 bar pressure transducers, accuracy 0.25 % FS "
    "(toolkit assumption from typical industrial transducer datasheets): noise 0.05 % FS "
    "= 12.5 kPa each, offset 0.1 % FS = 25 kPa; 1 kHz bandwidth"
)


def _default_set() -> SensorSet:
    acc_rms = 430e-6 * _G * math.sqrt(0.5 / _TS_DEFAULT)  # density * sqrt(Nyquist band)
    p_rms = math.sqrt(2) * 12.5e3  # two transducers, independent noise
    area = 3.35e-4  # m^2, the paper's piston area (the force reading's scale)
    return SensorSet(
        "default",
        (
            SensorSpec("body_acc", 0.01, 0.01 * _G, acc_rms, None, 1, _ACC_SRC),
            SensorSpec("wheel_acc", 0.01, 0.01 * _G, acc_rms, None, 1, _ACC_SRC),
            SensorSpec(
                "body_vel",
                0.01,
                0.0,
                0.005,
                None,
                1,
                "integrated body accelerometer with a drift-removing high-pass (toolkit "
                "assumption: 5 mm/s RMS, no offset)",
            ),
            SensorSpec(
                "susp_defl",
                0.02,
                0.5e-3,
                0.1e-3,
                None,
                0,
                "ride-height (Hall angle) sensor: 0.1 mm RMS, 0.5 mm offset, 2 % scale "
                "(toolkit assumption)",
            ),
            SensorSpec(
                "susp_vel",
                0.02,
                0.0,
                0.01,
                100.0,
                0,
                "differentiated ride-height signal, 100 Hz low-pass: 10 mm/s RMS "
                "(toolkit assumption)",
            ),
            SensorSpec(
                "force", 0.005, area * math.sqrt(2) * 25e3, area * p_rms, 1000.0, 0, _FORCE_SRC
            ),
            SensorSpec("p_L", 0.005, math.sqrt(2) * 25e3, p_rms, 1000.0, 0, _FORCE_SRC),
        ),
    )


DEFAULT = _default_set()

PRESETS: dict[str, SensorSet] = {"ideal": IDEAL, "default": DEFAULT}


def sensors_from_table(data: dict[str, Any], name: str) -> SensorSet:
    """A sensor set from the parsed tables of a sensors file (plain data, no I/O).

    ``data`` has one table per signal with any of the fields :data:`FIELDS`, e.g.
    ``{"body_acc": {"noise_rms": 0.05, "delay": 2}}``, and optionally ``base`` (a preset
    to start from, default ``ideal``); ``name`` names the set and each changed sensor's
    source (``file <name>``).

    Raises
    ------
    SensorError
        Unknown base, unknown signal or field.
    """
    data = dict(data)
    base_name = data.pop("base", "ideal")
    if base_name not in PRESETS:
        raise SensorError(f"sensors.base: must be one of {', '.join(PRESETS)}, got {base_name!r}")
    base = PRESETS[base_name]
    specs = {s.signal: s for s in base.specs}
    for signal, table in data.items():
        if signal not in SENSOR_SIGNALS:
            raise SensorError(
                f"sensors: unknown signal {signal!r} (allowed: {', '.join(SENSOR_SIGNALS)})"
            )
        if not isinstance(table, dict):
            raise SensorError(f"sensors.{signal}: must be a table of {', '.join(FIELDS)}")
        for k in table:
            if k not in FIELDS:
                raise SensorError(
                    f"sensors.{signal}.{k}: unknown field (allowed: {', '.join(FIELDS)})"
                )
        specs[signal] = replace(
            specs.get(signal, SensorSpec(signal)), **table, source=f"file {name}"
        )
    return SensorSet(name, tuple(specs.values()))


def noise_rows(n_steps: int, seed: int = 0) -> np.ndarray:
    """Unit white noise, ``len(SENSOR_SIGNALS) x n_steps``, from ``seed`` (paired runs).

    Row i drives the sensor of ``SENSOR_SIGNALS[i]`` (scaled by its ``noise_rms``); the rows
    do not depend on the sensor set, so every controller on one seed sees the same noise.
    """
    rng = np.random.default_rng([int(seed), 15])
    return rng.standard_normal((len(SENSOR_SIGNALS), int(n_steps)))


N_NOISE = len(SENSOR_SIGNALS)


def measure(meas, xs, noise, s, sensors: SensorSet, ts: float):
    """The measurement model, symbolic (module docstring).

    Parameters
    ----------
    meas : casadi.SX
        True measurements, :data:`models.controllers.MEAS_NAMES` order (SI units).
    xs : casadi.SX
        Sensor states (:attr:`SensorSet.state_names`).
    noise : casadi.SX
        Unit noise of this sample, :data:`SENSOR_SIGNALS` order.
    s : casadi.SX
        Sensor parameters (:attr:`SensorSet.param_names`).
    ts : float
        Control period, s.

    Returns
    -------
    (meas_measured, xs_next)
    """
    sig = ca.mtimes(ca.DM(_T), meas)
    out = [sig[i] for i in range(len(SENSOR_SIGNALS))]
    xs_next = []
    ip = ix = 0
    for spec in sensors.specs:
        i = SENSOR_SIGNALS.index(spec.signal)
        gain_err, bias, rms = s[ip], s[ip + 1], s[ip + 2]
        ip += 3
        v = (1 + gain_err) * sig[i] + bias + rms * noise[i]
        if spec.cutoff_hz is not None:
            a = ca.exp(-2 * math.pi * s[ip] * ts)
            ip += 1
            v = a * xs[ix] + (1 - a) * v
            xs_next.append(v)
            ix += 1
        if spec.delay:
            regs = [xs[ix + j] for j in range(spec.delay)]
            xs_next += [v, *regs[:-1]]
            v = regs[-1]
            ix += spec.delay
        out[i] = v
    meas_m = ca.mtimes(ca.DM(_T_INV), ca.vertcat(*out))
    return meas_m, (ca.vertcat(*xs_next) if xs_next else ca.SX(0, 1))


def param_unit(name: str) -> str:
    """SI unit of a sensor parameter ``sensor.<signal>.<field>``."""
    _, signal, fld = name.split(".")
    return {"gain_error": "1", "cutoff_hz": "Hz"}.get(fld, SIGNAL_UNITS[signal])


def full_state(measures: tuple[str, ...] | None) -> bool:
    """Whether a controller reading ``measures`` needs a signal no sensor gives.

    ``None`` (not declared) is taken as full-state.
    """
    return measures is None or any(m in UNMEASURABLE for m in measures)


def check_signals(names: tuple[str, ...]) -> tuple[str, ...]:
    """``names`` checked against :data:`SENSOR_SIGNALS`.

    Raises
    ------
    SensorError
        For an unknown name.
    """
    for n in names:
        if n not in SENSOR_SIGNALS:
            raise SensorError(
                f"measures: unknown signal {n!r} (allowed: {', '.join(SENSOR_SIGNALS)})"
            )
    return tuple(names)
