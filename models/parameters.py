"""Plant and actuator parameter sets: plain, frozen data with units and provenance.

The packing of a parameter set into the CasADi parameter vector ``p`` happens here and
nowhere else (:data:`PARAM_NAMES` fixes the order).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace

import numpy as np

#: Standard gravity, m/s^2 (static tyre load (m_s + m_u) G).
G: float = 9.80665


class ParameterError(ValueError):
    """A parameter name or value a user gave is not allowed (one-line message)."""


#: Order of the plant parameter vector ``p`` used by every compiled Function.
PARAM_NAMES: tuple[str, ...] = (
    "m_s",
    "m_u",
    "k_s",
    "b_s",
    "k_t",
    "A",
    "P_s",
    "alpha",
    "beta",
    "gamma",
    "tau",
    "k_v",
)

#: SI unit of every plant parameter.
PARAM_UNITS: dict[str, str] = {
    "m_s": "kg",
    "m_u": "kg",
    "k_s": "N/m",
    "b_s": "N s/m",
    "k_t": "N/m",
    "A": "m^2",
    "P_s": "Pa",
    "alpha": "N/m^5",
    "beta": "1/s",
    "gamma": "N/(m^2.5 kg^0.5)",
    "tau": "s",
    "k_v": "m/A",
}

#: Limits that belong to a parameter set but are not inputs ``p`` of the compiled Functions:
#: the valve current limit (the controllers saturate against it; their designs read it) and
#: the suspension working space to the bump stops (a design limit of the tuning, and the
#: reference of the metric ``rattle_space_use``).
LIMIT_NAMES: tuple[str, ...] = ("i_max", "rattle_space")

LIMIT_UNITS: dict[str, str] = {"i_max": "A", "rattle_space": "m"}

#: Tyre contact laws (:mod:`models.plant` implements them): name -> one line.
TYRES: dict[str, str] = {
    "unilateral": "the tyre pushes on the road and leaves it when unloaded (default)",
    "linear": "the paper's linear tyre spring, which also pulls on the road (reproduction)",
}

PARAM_DESCRIPTIONS: dict[str, str] = {
    "m_s": "sprung mass (quarter body)",
    "m_u": "unsprung mass (wheel, axle)",
    "k_s": "suspension spring stiffness",
    "b_s": "suspension damping coefficient",
    "k_t": "tyre stiffness",
    "A": "actuator piston (ram) area",
    "P_s": "hydraulic supply pressure",
    "alpha": "4*bulk modulus/total actuator volume",
    "beta": "leakage coefficient alpha*C_tm",
    "gamma": "valve flow coefficient alpha*C_d*w/sqrt(rho)",
    "tau": "servo-valve time constant",
    "k_v": "servo-valve gain (spool position per valve current)",
    "i_max": "valve current limit (sets the spool travel k_v*i_max and the valve capacity)",
    "rattle_space": "suspension working space: travel |zs - zu| from static to either bump stop",
}

#: Plausible range of every parameter (SI units): the search box of ``study identify``, which
#: fits log(value) inside it. Each spans the paper's and Alleyne's values by at least a factor
#: 3 either side (car quarter masses and suspensions, valve-controlled hydraulic rams); beta
#: is a leakage rate that may be nearly zero, so its box starts at 1e-3 1/s.
PARAM_BOUNDS: dict[str, tuple[float, float]] = {
    "m_s": (50.0, 2000.0),
    "m_u": (10.0, 300.0),
    "k_s": (2.0e3, 2.0e5),
    "b_s": (50.0, 2.0e4),
    "k_t": (2.0e4, 2.0e6),
    "A": (3.0e-5, 5.0e-3),
    "P_s": (1.0e6, 5.0e7),
    "alpha": (1.0e11, 1.0e15),
    "beta": (1.0e-3, 100.0),
    "gamma": (1.0e8, 1.0e11),
    "tau": (2.0e-4, 0.3),
    "k_v": (1.0e-3, 0.2),
}

_PAPER_SOURCE = "Mailah & Priyandoko, Int. J. Simul. Model. 6(1), 2007, section 7 table"
_ALLEYNE_SOURCE = (
    "Alleyne & Hedrick, IEEE TCST 3(1), 1995; Lin & Kanellakopoulos, IEEE CSM 17(3), 1997"
)


@dataclass(frozen=True)
class PlantParams:
    """Quarter-car and hydraulic-actuator parameters, SI units.

    Attributes
    ----------
    m_s, m_u : float
        Sprung and unsprung mass, kg.
    k_s, b_s, k_t : float
        Suspension stiffness N/m, suspension damping N s/m, tyre stiffness N/m.
    A, P_s : float
        Piston area m^2 and supply pressure Pa.
    alpha, beta, gamma : float
        Hydraulic coefficients of the alpha-beta-gamma actuator form (MODEL_NOTES sec. 1):
        alpha N/m^5, beta (leakage) 1/s, gamma N/(m^2.5 kg^0.5).
    tau, k_v : float
        Servo-valve time constant s and gain m/A.
    i_max : float
        Valve current limit, A (:data:`LIMIT_NAMES`: not part of ``p``).
    rattle_space : float
        Suspension working space, m: the largest |zs - zu| from the static position before
        the suspension reaches a bump stop, either way (:data:`LIMIT_NAMES`: not part of
        ``p``).
    tyre : {'unilateral', 'linear'}
        Tyre contact law (:data:`TYRES`): the tyre leaves the road when unloaded, or the
        paper's linear spring that also pulls on it. Not part of ``p``: it sets the form of
        the plant's equations.
    name : str
        Name of the set (``paper``, ``alleyne1995`` or a file name).
    provenance : Mapping[str, str]
        Where each value comes from.
    """

    m_s: float
    m_u: float
    k_s: float
    b_s: float
    k_t: float
    A: float
    P_s: float
    alpha: float
    beta: float
    gamma: float
    tau: float
    k_v: float
    i_max: float = 0.1
    rattle_space: float = 0.1
    tyre: str = "unilateral"
    name: str = "custom"
    provenance: Mapping[str, str] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        for key in (*PARAM_NAMES, *LIMIT_NAMES):
            value = getattr(self, key)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ParameterError(f"{key}: must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ParameterError(f"{key}: must be finite, got {value}")
            if key == "beta":
                if value < 0:
                    raise ParameterError(f"beta: must be >= 0 1/s, got {value}")
            elif value <= 0:
                unit = PARAM_UNITS.get(key) or LIMIT_UNITS[key]
                raise ParameterError(f"{key}: must be > 0 {unit}, got {value}")
        if self.tyre not in TYRES:
            raise ParameterError(
                f"tyre: unknown tyre model {self.tyre!r} (allowed: {', '.join(TYRES)})"
            )

    def to_vector(self) -> np.ndarray:
        """Pack into the plant parameter vector ``p`` (order :data:`PARAM_NAMES`)."""
        return np.array([float(getattr(self, k)) for k in PARAM_NAMES])

    def as_dict(self) -> dict[str, float]:
        """Parameter values by name (SI units)."""
        return {k: float(getattr(self, k)) for k in PARAM_NAMES}

    def with_values(self, name: str | None = None, **values: float | str) -> PlantParams:
        """Return a copy with some values replaced (validated like the original); ``tyre``
        takes a name of :data:`TYRES`."""
        unknown = sorted(set(values) - set(PARAM_NAMES) - set(LIMIT_NAMES) - {"tyre"})
        if unknown:
            allowed = ", ".join((*PARAM_NAMES, *LIMIT_NAMES, "tyre"))
            raise ParameterError(f"{unknown[0]}: unknown plant parameter (allowed: {allowed})")
        prov = dict(self.provenance)
        for k in values:
            prov[k] = "override"
        return replace(self, name=name or self.name, provenance=prov, **values)

    @property
    def static_tyre_load(self) -> float:
        """Static tyre load (m_s + m_u)*g, N."""
        return (self.m_s + self.m_u) * G

    @property
    def max_force(self) -> float:
        """Largest actuator force at full supply pressure, A*P_s, N."""
        return self.A * self.P_s

    @property
    def spool_travel(self) -> float:
        """Steady spool opening at the current limit, k_v*i_max, m."""
        return self.k_v * self.i_max

    @property
    def valve_capacity(self) -> float:
        """No-load flow of the fully open valve, (gamma/alpha)*k_v*i_max*sqrt(P_s), m^3/s.

        ``gamma/alpha = C_d*w/sqrt(rho)`` is the valve's flow coefficient per unit opening.
        """
        return self.gamma / self.alpha * self.spool_travel * math.sqrt(self.P_s)

    @property
    def max_piston_speed(self) -> float:
        """Piston speed the fully open valve can feed at no load, valve_capacity/A, m/s."""
        return self.valve_capacity / self.A

    def limits(self) -> dict[str, float]:
        """The limits of the set by name (:data:`LIMIT_NAMES`), SI units."""
        return {k: float(getattr(self, k)) for k in LIMIT_NAMES}


def params_from_vector(p: np.ndarray, name: str = "vector") -> PlantParams:
    """Unpack a plant parameter vector (order :data:`PARAM_NAMES`)."""
    p = np.asarray(p, dtype=float).ravel()
    if p.size != len(PARAM_NAMES):
        raise ParameterError(f"p: expected {len(PARAM_NAMES)} values, got {p.size}")
    return PlantParams(**{k: float(v) for k, v in zip(PARAM_NAMES, p, strict=True)}, name=name)


_I_MAX_SOURCE = (
    "not in the paper nor its sources: this toolkit's assumption (0.1 A gives k_v*i_max = "
    "1.57 mm of spool travel); conclusions that depend on it say so (docs/MODEL.md)"
)
_TYRE_SOURCE = (
    "this toolkit's model: the paper's tyre is a linear spring, which pulls the wheel onto the "
    "road after it would have left it; tyre = 'linear' reproduces it (docs/MODEL.md sec. 1)"
)
_RATTLE_SOURCE = (
    "not in the paper nor its sources: this toolkit's assumption, 10 cm from static to either "
    "bump stop, the order of a passenger car's jounce and rebound travel (docs/MODEL.md sec. 11)"
)


def _paper() -> PlantParams:
    values = dict(
        m_s=290.0,
        m_u=59.0,
        k_s=16812.0,
        b_s=1000.0,
        k_t=190000.0,
        A=3.35e-4,
        P_s=10342500.0,
        alpha=4.515e12,
        beta=1.0,
        gamma=1.545e9,
        tau=0.0046,
        k_v=0.0157,
    )
    prov = {k: _PAPER_SOURCE for k in values}
    prov["i_max"] = _I_MAX_SOURCE
    prov["rattle_space"] = _RATTLE_SOURCE
    prov["tyre"] = _TYRE_SOURCE
    prov["alpha"] = _PAPER_SOURCE + " (probably a typo for 4.515e13, see alleyne1995)"
    prov["beta"] = _PAPER_SOURCE + " (printed as 1.00; leakage coefficient in 1/s)"
    return PlantParams(**values, name="paper", provenance=prov)


def _alleyne() -> PlantParams:
    base = _paper()
    prov = {k: _ALLEYNE_SOURCE for k in PARAM_NAMES}
    prov["k_v"] = _PAPER_SOURCE + " (sources drive x_v directly)"
    prov["tau"] = "Lin & Kanellakopoulos, IEEE CSM 17(3), 1997 (1/30 s)"
    prov["i_max"] = _I_MAX_SOURCE
    prov["rattle_space"] = _RATTLE_SOURCE
    prov["tyre"] = _TYRE_SOURCE
    return replace(base, alpha=4.515e13, tau=1.0 / 30.0, name="alleyne1995", provenance=prov)


#: Named parameter sets. ``paper`` is the default.
PARAMETER_SETS: dict[str, PlantParams] = {"paper": _paper(), "alleyne1995": _alleyne()}


def get_params(name: str = "paper") -> PlantParams:
    """Return a named parameter set.

    Raises
    ------
    ParameterError
        If the name is not a known set.
    """
    try:
        return PARAMETER_SETS[name]
    except KeyError:
        raise ParameterError(
            f"params: unknown parameter set {name!r} (allowed: {', '.join(PARAMETER_SETS)} "
            "or a .toml file)"
        ) from None


def params_field_names() -> tuple[str, ...]:
    """Names of the numeric fields of :class:`PlantParams`."""
    return tuple(f.name for f in fields(PlantParams) if f.name in PARAM_NAMES)
