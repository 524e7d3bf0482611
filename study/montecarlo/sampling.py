"""Parameter scatter for Monte Carlo studies: defaults, TOML loading, validation and sampling.

A scatter is data (SALib style): for each scattered plant parameter a distribution with
bounds, optionally a scatter of the ISO 8608 road class and vehicle speed, and the limits
whose exceedance probabilities are reported. Sampling is a pure function of the scatter, the
number of samples, the sampler and the seed; it happens once, up front, in the parent
process, so that the numbers do not depend on how the samples are later split into chunks or
spread over workers.

Distributions (all bounded; values in SI units of the parameter)
-----------------------------------------------------------------
``uniform``
    Uniform on ``[lower, upper]``.
``normal``
    Normal with ``mean`` (default: the nominal value) and ``std`` (or ``rel_std`` times the
    nominal value), truncated to ``[lower, upper]`` (default ``mean +- 3 std``).
``lognormal``
    ``ln x`` normal with median ``median`` (default: nominal) and log-standard deviation
    ``sigma`` (dimensionless), truncated to ``[lower, upper]`` (default
    ``median * exp(+-3 sigma)``).
``fixed``
    Not scattered (removes an entry of the default scatter).

Bounds are given as ``lower`` and ``upper`` or as ``rel`` (``nominal * (1 -+ rel)``). Every
distribution is drawn by the inverse of its (truncated) CDF from a point of the unit
hypercube, so the same transform serves plain random sampling, Latin hypercube, Sobol and
Saltelli designs.

Scatter file (TOML)::

    base = "default"            # start from DEFAULT_SCATTER ("none": start empty)

    [params.m_s]                # sprung mass: load from 250 to 350 kg
    dist = "uniform"
    lower = 250.0
    upper = 350.0

    [params.k_s]
    dist = "normal"
    rel_std = 0.05              # std = 5 % of nominal
    rel = 0.15                  # truncated to nominal +- 15 %

    [params.A]
    dist = "fixed"

    [road]                      # only used by the iso8608 scenario
    classes = ["B", "C", "D"]   # road class drawn per sample ...
    weights = [0.25, 0.5, 0.25] # ... with these probabilities (default: equal)
    [road.speed]                # vehicle speed, m/s (nominal 20 m/s)
    dist = "uniform"
    lower = 10.0
    upper = 30.0

    [sensors.body_acc.noise_rms]  # a parameter of the run's sensor set (--sensors), SI units
    dist = "uniform"
    lower = 0.0
    upper = 0.3

    [limits]
    travel = 0.1                # m, peak suspension deflection limit (default: the
                                # parameter set's rattle_space)
    tyre_load_ratio = 1.0       # lift_off_ratio (one-sided unloading / static); >= 1: lift-off
    road_holding = 0.3333       # RMS dynamic tyre load / static (the 3-sigma rule)
    force = 2000.0              # N, peak actuator force limit
"""

from __future__ import annotations

import math
import numbers
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from scipy import special

from suspension_study.models.parameters import PARAM_NAMES, PARAM_UNITS, PlantParams
from suspension_study.models.roads import ISO8608_CLASSES, ROADS
from suspension_study.models.sensors import IDEAL, SensorSet, param_unit
from suspension_study.study.errors import UserError

if TYPE_CHECKING:
    from scipy.stats import qmc  # imported where used: scipy.stats takes most of a second

#: Samplers of the unit hypercube. ``saltelli`` is SALib's Sobol'-sequence design for Sobol
#: indices (``n * (D + 2)`` points for a base sample ``n``, first and total order indices).
SAMPLERS: tuple[str, ...] = ("random", "lhs", "sobol", "saltelli")

#: Distributions a scattered quantity may have.
DISTRIBUTIONS: tuple[str, ...] = ("uniform", "normal", "lognormal", "fixed")

#: Nominal vehicle speed of the ISO 8608 scenario, m/s (bounds of a speed scatter must hold it).
NOMINAL_SPEED: float = float(ROADS["iso8608"].defaults["speed"])

#: Default scatter of a passenger car (see the module docstring for the file syntax): the
#: quarter-car load 250-350 kg, wheel mass, spring, tyre +-10 %, damper +-15 %, hydraulic
#: alpha, beta, gamma +-20 %, valve time constant +-20 % and valve gain +-10 %, all uniform;
#: piston area and supply pressure are not scattered.
DEFAULT_SCATTER: dict[str, dict[str, Any]] = {
    "m_s": {"dist": "uniform", "lower": 250.0, "upper": 350.0},
    "m_u": {"dist": "uniform", "rel": 0.10},
    "k_s": {"dist": "uniform", "rel": 0.10},
    "b_s": {"dist": "uniform", "rel": 0.15},
    "k_t": {"dist": "uniform", "rel": 0.10},
    "alpha": {"dist": "uniform", "rel": 0.20},
    "beta": {"dist": "uniform", "rel": 0.20},
    "gamma": {"dist": "uniform", "rel": 0.20},
    "tau": {"dist": "uniform", "rel": 0.20},
    "k_v": {"dist": "uniform", "rel": 0.10},
}

_ENTRY_KEYS = ("dist", "lower", "upper", "rel", "mean", "median", "std", "rel_std", "sigma")
_TOP_KEYS = ("base", "params", "road", "limits", "sensors")
_ROAD_KEYS = ("classes", "weights", "speed")
_LIMIT_KEYS = ("travel", "tyre_load_ratio", "road_holding", "force")


@dataclass(frozen=True)
class ExceedanceLimits:
    """Limits whose exceedance probability the Monte Carlo summary reports.

    Attributes
    ----------
    travel : float
        Peak suspension deflection ``peak_susp_defl`` limit, m (default: the nominal
        parameter set's ``rattle_space``).
    tyre_load_ratio : float
        Limit on ``lift_off_ratio`` (the tyre's one-sided unloading over the static load); a
        sample exceeds it when the ratio is >= the limit (default 1: the tyre leaves the
        road).
    road_holding : float
        Limit on ``rms_dyn_tyre_load_ratio`` (default 1/3, the 3-sigma rule of the tuning;
        meaningful on random roads).
    force : float
        Peak actuator force ``peak_force`` limit, N (default 2000 N, the force scale of the
        PI loop).
    """

    travel: float = 0.1
    tyre_load_ratio: float = 1.0
    road_holding: float = 1.0 / 3.0
    force: float = 2000.0

    def describe(self) -> dict[str, float]:
        """JSON-able values."""
        return {
            "travel": self.travel,
            "tyre_load_ratio": self.tyre_load_ratio,
            "road_holding": self.road_holding,
            "force": self.force,
        }


@dataclass(frozen=True)
class Scattered:
    """One scattered quantity with its bounded distribution.

    Attributes
    ----------
    name : str
        Plant parameter name (:data:`models.parameters.PARAM_NAMES`) or ``road_speed``.
    dist : str
        ``uniform``, ``normal`` or ``lognormal``.
    lower, upper : float
        Bounds, SI units of the quantity.
    loc : float
        Mean (normal), median (lognormal) or the nominal value (uniform).
    width : float
        Standard deviation (normal, SI units), log-standard deviation (lognormal, 1); NaN for
        uniform.
    nominal : float
        Nominal value (inside the bounds).
    unit : str
    """

    name: str
    dist: str
    lower: float
    upper: float
    loc: float
    width: float
    nominal: float
    unit: str

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Values at unit-interval points ``u`` (inverse CDF of the truncated distribution).

        Parameters
        ----------
        u : numpy.ndarray
            Points in [0, 1].

        Returns
        -------
        numpy.ndarray
            Values in ``[lower, upper]``, same shape as ``u``.
        """
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        if self.dist == "uniform":
            x = self.lower + u * (self.upper - self.lower)
        elif self.dist == "normal":
            a = special.ndtr((self.lower - self.loc) / self.width)
            b = special.ndtr((self.upper - self.loc) / self.width)
            x = self.loc + self.width * special.ndtri(a + u * (b - a))
        else:  # lognormal
            mu = math.log(self.loc)
            a = special.ndtr((math.log(self.lower) - mu) / self.width)
            b = special.ndtr((math.log(self.upper) - mu) / self.width)
            x = np.exp(mu + self.width * special.ndtri(a + u * (b - a)))
        return np.clip(x, self.lower, self.upper)

    def describe(self) -> dict[str, Any]:
        """JSON-able description (the resolved numbers)."""
        out: dict[str, Any] = {"dist": self.dist, "lower": self.lower, "upper": self.upper}
        if self.dist == "normal":
            out.update(mean=self.loc, std=self.width)
        elif self.dist == "lognormal":
            out.update(median=self.loc, sigma=self.width)
        out.update(nominal=self.nominal, unit=self.unit)
        return out


@dataclass(frozen=True)
class RoadScatter:
    """Scatter of the ISO 8608 scenario's road class and vehicle speed.

    Attributes
    ----------
    classes : tuple of str
        Road classes drawn per sample (empty: the scenario's class C for every sample).
    weights : tuple of float
        Probabilities of ``classes`` (sum 1).
    speed : Scattered or None
        Vehicle speed distribution, m/s (None: 20 m/s for every sample).
    """

    classes: tuple[str, ...] = ()
    weights: tuple[float, ...] = ()
    speed: Scattered | None = None

    @property
    def active(self) -> bool:
        """Whether anything about the road is scattered."""
        return bool(self.classes) or self.speed is not None

    @property
    def settings(self) -> tuple[str, ...]:
        """The road settings drawn per sample (``road_class``, ``speed``): a random road
        (:func:`models.roads.road_kind`) that has all of them is built once per sample."""
        return (("road_class",) if self.classes else ()) + (
            ("speed",) if self.speed is not None else ()
        )

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        out: dict[str, Any] = {}
        if self.classes:
            out["classes"] = list(self.classes)
            out["weights"] = list(self.weights)
        if self.speed is not None:
            out["speed"] = self.speed.describe()
        return out


@dataclass(frozen=True)
class Scatter:
    """A resolved scatter: absolute bounds around a nominal parameter set.

    Attributes
    ----------
    params : tuple of Scattered
        Scattered plant parameters, in :data:`PARAM_NAMES` order.
    road : RoadScatter
    limits : ExceedanceLimits
    nominal : PlantParams
        The parameter set the scatter is around (unscattered parameters keep its values).
    source : str
        ``default`` or the file it was read from.
    """

    params: tuple[Scattered, ...]
    road: RoadScatter = field(default_factory=RoadScatter)
    limits: ExceedanceLimits = field(default_factory=ExceedanceLimits)
    nominal: PlantParams | None = None
    source: str = "default"
    sensors: tuple[Scattered, ...] = ()
    sensor_set: SensorSet = IDEAL

    @property
    def variable_names(self) -> tuple[str, ...]:
        """Names of the dimensions of the unit hypercube, in order."""
        names = [s.name for s in self.params] + [s.name for s in self.sensors]
        if self.road.classes:
            names.append("road_class")
        if self.road.speed is not None:
            names.append("road_speed")
        return tuple(names)

    @property
    def dimension(self) -> int:
        """Number of scattered quantities D."""
        return len(self.variable_names)

    def describe(self) -> dict[str, Any]:
        """JSON-able description of what is sampled (everything that changes the samples)."""
        out = {
            "params": {s.name: s.describe() for s in self.params},
            "road": self.road.describe(),
        }
        if self.sensors:
            out["sensors"] = {s.name: s.describe() for s in self.sensors}
        return out


@dataclass(frozen=True, eq=False)
class SampleSet:
    """All sample points of a run, drawn up front.

    Attributes
    ----------
    sampler : str
    seed : int
    n : int
        The requested ``--n`` (for ``saltelli`` the base sample; ``n_points = n * (D + 2)``).
    names : tuple of str
        Scattered quantities (columns of ``unit``).
    unit : numpy.ndarray
        ``n_points x D`` points of the unit hypercube.
    P : numpy.ndarray
        ``n_points x 12`` plant parameter vectors (order :data:`PARAM_NAMES`).
    road_class : numpy.ndarray or None
        Road class per point (object array of str) when classes are scattered.
    road_speed : numpy.ndarray or None
        Vehicle speed per point, m/s, when the speed is scattered.
    S : numpy.ndarray or None
        ``n_points x len(sensor_names)`` sensor parameter vectors (every parameter of the
        run's sensor set, the scattered ones sampled) when sensor parameters are scattered.
    sensor_names : tuple of str
        Names of the columns of ``S`` (:attr:`models.sensors.SensorSet.param_names`).
    """

    sampler: str
    seed: int
    n: int
    names: tuple[str, ...]
    unit: np.ndarray
    P: np.ndarray
    road_class: np.ndarray | None = None
    road_speed: np.ndarray | None = None
    S: np.ndarray | None = None
    sensor_names: tuple[str, ...] = ()

    @property
    def n_points(self) -> int:
        """Number of parameter points evaluated."""
        return int(self.P.shape[0])

    def values(self) -> dict[str, np.ndarray]:
        """Sampled values by name (SI units; ``road_class`` as str)."""
        out: dict[str, np.ndarray] = {}
        for name in self.names:
            if name == "road_class":
                out[name] = self.road_class
            elif name == "road_speed":
                out[name] = self.road_speed
            elif name.startswith("sensor."):
                out[name] = self.S[:, self.sensor_names.index(name)]
            else:
                out[name] = self.P[:, PARAM_NAMES.index(name)]
        return out

    def to_pandas(self) -> pd.DataFrame:
        """One row per point: ``sample`` and the sampled values by name."""
        data: dict[str, Any] = {"sample": np.arange(self.n_points, dtype=np.int64)}
        data.update(self.values())
        return pd.DataFrame(data)


# ------------------------------------------------------------------------------- parsing


def _number(field_name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise UserError(f"{field_name}: must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise UserError(f"{field_name}: must be finite, got {value!r}")
    return out


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def _resolve_entry(
    name: str,
    spec: dict[str, Any],
    nominal: float,
    unit: str,
    prefix: str,
    allow_zero: bool,
    allow_negative: bool = False,
) -> Scattered | None:
    """Turn one ``[params.<name>]`` table into absolute numbers and validate it.

    Values must be > 0 (>= 0 where ``allow_zero``, the leakage coefficient beta); the
    returned bounds are absolute, SI units. ``None`` for ``dist = 'fixed'``.
    """
    field_name = f"{prefix}.{name}"
    if not isinstance(spec, dict):
        raise UserError(f"{field_name}: must be a table (dist = ..., lower = ..., upper = ...)")
    for key in spec:
        if key not in _ENTRY_KEYS:
            raise UserError(f"{field_name}.{key}: unknown key (allowed: {', '.join(_ENTRY_KEYS)})")
    dist = spec.get("dist", "uniform")
    if dist not in DISTRIBUTIONS:
        allowed = ", ".join(DISTRIBUTIONS)
        raise UserError(f"{field_name}.dist: unknown distribution {dist!r} (allowed: {allowed})")
    if dist == "fixed":
        extra = sorted(set(spec) - {"dist"})
        if extra:
            raise UserError(f"{field_name}.{extra[0]}: not allowed with dist = 'fixed'")
        return None
    allowed_shape = {
        "uniform": (),
        "normal": ("mean", "std", "rel_std"),
        "lognormal": ("median", "sigma"),
    }[dist]
    for key in ("mean", "median", "std", "rel_std", "sigma"):
        if key in spec and key not in allowed_shape:
            raise UserError(f"{field_name}.{key}: not allowed with dist = {dist!r}")
    vals = {k: _number(f"{field_name}.{k}", v) for k, v in spec.items() if k != "dist"}
    loc, width = _location_width(field_name, dist, vals, nominal)
    lower, upper = _bounds(field_name, dist, vals, nominal, loc, width)
    _check_bounds(field_name, dist, lower, upper, loc, nominal, unit, allow_zero, allow_negative)
    return Scattered(name, dist, lower, upper, loc, width, nominal, unit)


def _location_width(
    field_name: str, dist: str, vals: dict[str, float], nominal: float
) -> tuple[float, float]:
    """The distribution's location (mean, median, or the nominal value) and width (std,
    log-std, NaN for uniform) from a ``[params.<name>]`` table's numbers."""
    if dist == "normal":
        loc = vals.get("mean", nominal)
        if ("std" in vals) == ("rel_std" in vals):
            raise UserError(f"{field_name}.std: give exactly one of std or rel_std for 'normal'")
        width = vals["std"] if "std" in vals else vals["rel_std"] * abs(nominal)
        key = "std" if "std" in vals else "rel_std"
        if width <= 0:
            raise UserError(f"{field_name}.{key}: width must be > 0, got {_fmt(width)}")
    elif dist == "lognormal":
        loc = vals.get("median", nominal)
        if loc <= 0:
            raise UserError(f"{field_name}.median: must be > 0 for 'lognormal', got {_fmt(loc)}")
        if "sigma" not in vals:
            raise UserError(f"{field_name}.sigma: required for 'lognormal' (std of ln x)")
        width = vals["sigma"]
        if width <= 0:
            raise UserError(f"{field_name}.sigma: width must be > 0, got {_fmt(width)}")
    else:
        loc, width = nominal, math.nan
    return loc, width


def _bounds(
    field_name: str, dist: str, vals: dict[str, float], nominal: float, loc: float, width: float
) -> tuple[float, float]:
    """Absolute bounds: ``lower``/``upper``, or ``rel`` about the nominal value, or 3 widths
    about the location (normal, lognormal); uniform needs one of the first two."""
    has_abs = "lower" in vals or "upper" in vals
    if has_abs and "rel" in vals:
        raise UserError(f"{field_name}.rel: give either rel or lower/upper, not both")
    if has_abs:
        if "lower" not in vals or "upper" not in vals:
            missing = "upper" if "lower" in vals else "lower"
            raise UserError(f"{field_name}.{missing}: lower and upper must be given together")
        lower, upper = vals["lower"], vals["upper"]
    elif "rel" in vals:
        rel = vals["rel"]
        if not 0 < rel < 1:
            raise UserError(f"{field_name}.rel: must be in (0, 1), got {_fmt(rel)}")
        lower, upper = nominal * (1 - rel), nominal * (1 + rel)
    elif dist == "normal":
        lower, upper = loc - 3 * width, loc + 3 * width
    elif dist == "lognormal":
        lower, upper = loc * math.exp(-3 * width), loc * math.exp(3 * width)
    else:
        raise UserError(f"{field_name}.lower: 'uniform' needs bounds (lower and upper, or rel)")
    return lower, upper


def _check_bounds(
    field_name: str,
    dist: str,
    lower: float,
    upper: float,
    loc: float,
    nominal: float,
    unit: str,
    allow_zero: bool,
    allow_negative: bool,
) -> None:
    """The bounds are ordered, of the allowed sign, and hold the nominal value and the
    location."""
    if not upper > lower:
        raise UserError(
            f"{field_name}.upper: width must be > 0 (upper > lower), got [{_fmt(lower)}, "
            f"{_fmt(upper)}] {unit}"
        )
    zero_ok = allow_zero and dist != "lognormal"
    negative_ok = allow_negative and dist != "lognormal"
    if not negative_ok and (lower < 0 or (lower == 0 and not zero_ok)):
        op = ">=" if zero_ok else ">"
        raise UserError(f"{field_name}.lower: must be {op} 0 {unit}, got {_fmt(lower)}")
    if not lower <= nominal <= upper:
        raise UserError(
            f"{field_name}: bounds [{_fmt(lower)}, {_fmt(upper)}] {unit} exclude the nominal "
            f"value {_fmt(nominal)} {unit}"
        )
    if not lower <= loc <= upper:
        key = "mean" if dist == "normal" else "median"
        raise UserError(
            f"{field_name}.{key}: {_fmt(loc)} {unit} is outside the bounds "
            f"[{_fmt(lower)}, {_fmt(upper)}]"
        )


def _resolve_road(data: Any) -> RoadScatter:
    if data is None:
        return RoadScatter()
    if not isinstance(data, dict):
        raise UserError("scatter.road: must be a table (classes = [...], [road.speed])")
    for key in data:
        if key not in _ROAD_KEYS:
            raise UserError(f"scatter.road.{key}: unknown key (allowed: {', '.join(_ROAD_KEYS)})")
    classes: tuple[str, ...] = ()
    weights: tuple[float, ...] = ()
    if "classes" in data:
        raw = data["classes"]
        if not isinstance(raw, list) or not raw:
            raise UserError("scatter.road.classes: must be a non-empty list such as ['B', 'C']")
        norm = []
        for c in raw:
            if not isinstance(c, str) or c.upper() not in ISO8608_CLASSES:
                raise UserError(f"scatter.road.classes: unknown class {c!r} (allowed: A-H)")
            norm.append(c.upper())
        if len(set(norm)) != len(norm):
            raise UserError("scatter.road.classes: each class may appear once")
        classes = tuple(norm)
        if "weights" in data:
            w = data["weights"]
            if not isinstance(w, list) or len(w) != len(classes):
                raise UserError(
                    f"scatter.road.weights: must be a list of {len(classes)} numbers, one per class"
                )
            wv = [_number("scatter.road.weights", x) for x in w]
            if any(x < 0 for x in wv) or sum(wv) <= 0:
                raise UserError("scatter.road.weights: must be >= 0 with a positive sum")
            weights = tuple(x / sum(wv) for x in wv)
        else:
            weights = tuple(1.0 / len(classes) for _ in classes)
    elif "weights" in data:
        raise UserError("scatter.road.weights: only allowed with scatter.road.classes")
    speed = None
    if "speed" in data:
        speed = _resolve_entry(
            "speed", data["speed"], NOMINAL_SPEED, "m/s", "scatter.road", allow_zero=False
        )
        if speed is not None:
            speed = replace(speed, name="road_speed")
    return RoadScatter(classes, weights, speed)


def _resolve_limits(data: Any, nominal: PlantParams) -> ExceedanceLimits:
    if data is None:
        return ExceedanceLimits(travel=nominal.rattle_space)
    if not isinstance(data, dict):
        raise UserError(f"scatter.limits: must be a table ({', '.join(_LIMIT_KEYS)})")
    vals = {"travel": nominal.rattle_space}
    for key, v in data.items():
        if key not in _LIMIT_KEYS:
            raise UserError(
                f"scatter.limits.{key}: unknown limit (allowed: {', '.join(_LIMIT_KEYS)})"
            )
        x = _number(f"scatter.limits.{key}", v)
        if x <= 0:
            raise UserError(f"scatter.limits.{key}: must be > 0, got {_fmt(x)}")
        vals[key] = x
    return ExceedanceLimits(**vals)


def _resolve_sensors(data: Any, sensors: SensorSet) -> tuple[Scattered, ...]:
    """The ``[sensors.<signal>.<field>]`` tables: parameters of the run's sensor set."""
    if data is None:
        return ()
    if not isinstance(data, dict):
        raise UserError("scatter.sensors: must be a table of [sensors.<signal>.<field>] tables")
    values = dict(zip(sensors.param_names, sensors.vector(), strict=True))
    out = []
    for signal, fields in data.items():
        if not isinstance(fields, dict):
            raise UserError(f"scatter.sensors.{signal}: must be a table of [.<field>] tables")
        for fld, spec in fields.items():
            name = f"sensor.{signal}.{fld}"
            if name not in values:
                allowed = ", ".join(n.removeprefix("sensor.") for n in values) or "none"
                raise UserError(
                    f"scatter.sensors.{signal}.{fld}: not a parameter of sensor set "
                    f"{sensors.name!r} (--sensors; allowed: {allowed})"
                )
            unit = param_unit(name)
            item = _resolve_entry(
                f"{signal}.{fld}",
                spec,
                values[name],
                unit,
                "scatter.sensors",
                allow_zero=fld == "noise_rms",
                allow_negative=fld in ("gain_error", "bias"),
            )
            if item is None:
                continue
            if fld == "gain_error" and item.lower <= -1:
                raise UserError(f"scatter.sensors.{signal}.{fld}.lower: must be > -1")
            out.append(replace(item, name=name))
    order = list(values)
    return tuple(sorted(out, key=lambda s: order.index(s.name)))


def scatter_from_dict(
    data: dict[str, Any],
    nominal: PlantParams,
    source: str = "default",
    sensors: SensorSet = IDEAL,
) -> Scatter:
    """Resolve and validate a scatter given as a dict (the parsed TOML file).

    Parameters
    ----------
    data : dict
        Keys ``base`` (``default`` or ``none``), ``params``, ``road``, ``limits``; see the
        module docstring.
    nominal : PlantParams
        Nominal plant: relative bounds refer to it and bounds must contain it.
    source : str
        Where the data came from (for messages and the manifest).
    sensors : SensorSet
        The run's sensor set: ``[sensors...]`` tables scatter its parameters.

    Raises
    ------
    UserError
        Unknown key or parameter, bounds excluding the nominal value, a non-positive width,
        an unknown distribution, nothing scattered.
    """
    if not isinstance(data, dict):
        raise UserError("scatter: must be a table")
    for key in data:
        if key not in _TOP_KEYS:
            raise UserError(f"scatter.{key}: unknown key (allowed: {', '.join(_TOP_KEYS)})")
    base = data.get("base", "default")
    if base not in ("default", "none"):
        raise UserError(f"scatter.base: must be 'default' or 'none', got {base!r}")
    entries: dict[str, Any] = dict(DEFAULT_SCATTER) if base == "default" else {}
    table = data.get("params", {})
    if not isinstance(table, dict):
        raise UserError("scatter.params: must be a table of [params.<name>] tables")
    for name, spec in table.items():
        if name not in PARAM_NAMES:
            allowed = ", ".join(PARAM_NAMES)
            raise UserError(f"scatter.params.{name}: unknown plant parameter (allowed: {allowed})")
        entries[name] = spec
    resolved = []
    nominal_values = nominal.as_dict()
    for name in PARAM_NAMES:
        if name not in entries:
            continue
        item = _resolve_entry(
            name,
            entries[name],
            nominal_values[name],
            PARAM_UNITS[name],
            "scatter.params",
            allow_zero=name == "beta",
        )
        if item is not None:
            resolved.append(item)
    scatter = Scatter(
        params=tuple(resolved),
        road=_resolve_road(data.get("road")),
        limits=_resolve_limits(data.get("limits"), nominal),
        nominal=nominal,
        source=source,
        sensors=_resolve_sensors(data.get("sensors"), sensors),
        sensor_set=sensors,
    )
    if scatter.dimension == 0:
        raise UserError("scatter: nothing is scattered (all parameters fixed, no road scatter)")
    return scatter


def default_scatter(nominal: PlantParams) -> Scatter:
    """The passenger-car scatter :data:`DEFAULT_SCATTER` around ``nominal``.

    Raises
    ------
    UserError
        If a default bound excludes a nominal value of ``nominal`` (for example a parameter
        file with m_s outside 250-350 kg): then give a scatter file.
    """
    try:
        return scatter_from_dict({}, nominal, "default")
    except UserError as exc:
        raise UserError(f"{exc} (default scatter; give --scatter FILE)") from None


def load_scatter(
    path: str | Path | None, nominal: PlantParams, sensors: SensorSet = IDEAL
) -> Scatter:
    """The scatter of a TOML file (see the module docstring), or the default for ``None``.

    ``[sensors...]`` tables scatter parameters of ``sensors``.

    Raises
    ------
    UserError
        Missing or broken file, or an invalid scatter.
    """
    if path is None:
        return default_scatter(nominal)
    p = Path(path)
    if not p.is_file():
        raise UserError(f"scatter: file not found: {p}")
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"scatter: {p} is not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise UserError(f"scatter: {p} is not a text (UTF-8) TOML file") from None
    except OSError as exc:
        raise UserError(f"scatter: cannot read {p} ({exc.strerror})") from None
    return scatter_from_dict(data, nominal, str(p), sensors)


# ------------------------------------------------------------------------------ sampling


def _power_of_two(n: int) -> bool:
    return n >= 1 and (n & (n - 1)) == 0


def check_sample_size(n: Any, sampler: str) -> int:
    """Validate ``--n`` for ``sampler``; Sobol designs need a power of two (no rounding).

    Raises
    ------
    UserError
        ``n`` not an integer >= 1, unknown sampler, or not a power of two for ``sobol`` and
        ``saltelli`` (the message names the nearest powers).
    """
    if sampler not in SAMPLERS:
        raise UserError(f"sampler: unknown sampler {sampler!r} (allowed: {', '.join(SAMPLERS)})")
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or int(n) < 1:
        raise UserError(f"n: must be an integer >= 1, got {n!r}")
    n = int(n)
    if sampler in ("sobol", "saltelli") and not _power_of_two(n):
        lo = 1 << (n.bit_length() - 1)
        hi = lo << 1
        raise UserError(
            f"n: the {sampler} sampler needs a power of two, got {n} "
            f"(use --n {lo} or --n {hi}, or --sampler lhs)"
        )
    return n


def unit_design(n: int, d: int, sampler: str, seed: int) -> np.ndarray:
    """Points of the unit hypercube ``[0, 1]^d``.

    Parameters
    ----------
    n : int
        Number of samples (base sample for ``saltelli``).
    d : int
        Dimension.
    sampler : str
        ``random`` (numpy ``default_rng(seed).random``), ``lhs``
        (``scipy.stats.qmc.LatinHypercube``), ``sobol`` (scrambled
        ``scipy.stats.qmc.Sobol.random_base2``) or ``saltelli`` (``SALib.sample.sobol.sample``
        without second-order terms, ``n * (d + 2)`` rows).
    seed : int
        Seed (>= 0); the same seed gives the same points.

    Returns
    -------
    numpy.ndarray
        ``n_points x d`` array.
    """
    n = check_sample_size(n, sampler)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise UserError(f"seed: must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    if sampler == "random":
        return rng.random((n, d))
    from scipy.stats import qmc

    if sampler == "lhs":
        return _qmc(qmc.LatinHypercube, d, rng).random(n)
    if sampler == "sobol":
        return _qmc(qmc.Sobol, d, rng, scramble=True).random_base2(n.bit_length() - 1)
    from SALib.sample import sobol as salib_sobol

    problem = salib_problem(tuple(f"x{i}" for i in range(d)))
    return np.asarray(
        salib_sobol.sample(problem, n, calc_second_order=False, scramble=True, seed=int(seed))
    )


def _qmc(engine: type, d: int, rng: np.random.Generator, **kw: Any) -> qmc.QMCEngine:
    """A scipy QMC engine seeded with ``rng`` (``rng=`` since scipy 1.15, ``seed=`` before)."""
    try:
        return engine(d, rng=rng, **kw)
    except TypeError:
        return engine(d, seed=rng, **kw)


def salib_problem(names: tuple[str, ...]) -> dict[str, Any]:
    """SALib problem on the unit hypercube (the transform to values happens here)."""
    return {"num_vars": len(names), "names": list(names), "bounds": [[0.0, 1.0]] * len(names)}


def draw_samples(scatter: Scatter, n: int, sampler: str = "random", seed: int = 0) -> SampleSet:
    """Draw every sample point of a run.

    Parameters
    ----------
    scatter : Scatter
    n : int
        Number of samples (``saltelli``: base sample, ``n * (D + 2)`` points).
    sampler : str
        One of :data:`SAMPLERS`.
    seed : int

    Returns
    -------
    SampleSet
    """
    if scatter.nominal is None:
        raise UserError("scatter: has no nominal parameter set")
    unit = unit_design(n, scatter.dimension, sampler, seed)
    names = scatter.variable_names
    P = np.tile(scatter.nominal.to_vector(), (unit.shape[0], 1))
    for j, s in enumerate(scatter.params):
        P[:, PARAM_NAMES.index(s.name)] = s.ppf(unit[:, j])
    road_class = road_speed = None
    if scatter.road.classes:
        u = unit[:, names.index("road_class")]
        edges = np.cumsum(scatter.road.weights)[:-1]
        idx = np.searchsorted(edges, u, side="right")
        road_class = np.array(scatter.road.classes, dtype=object)[idx]
    if scatter.road.speed is not None:
        road_speed = scatter.road.speed.ppf(unit[:, names.index("road_speed")])
    S = None
    sensor_names = scatter.sensor_set.param_names
    if scatter.sensors:
        S = np.tile(scatter.sensor_set.vector(), (unit.shape[0], 1))
        for s in scatter.sensors:
            S[:, sensor_names.index(s.name)] = s.ppf(unit[:, names.index(s.name)])
        S.setflags(write=False)
    P.setflags(write=False)
    unit.setflags(write=False)
    return SampleSet(
        sampler, int(seed), int(n), names, unit, P, road_class, road_speed, S, sensor_names
    )
