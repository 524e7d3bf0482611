"""The study scenarios: one table of the roads that compare, optimize and Monte Carlo share.

``study run`` compares the controllers on each default scenario, ``study optimize`` tunes on
them (equal weights) and ``study montecarlo`` runs every sample on them. A scenario is a road
type of :data:`models.roads.ROADS` with settings in SI units; :func:`register_scenario` adds
one.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

from suspension_study.models.names import name_problem
from suspension_study.models.roads import ROAD_NAMES, ROADS
from suspension_study.study.errors import UserError


@dataclass(frozen=True)
class Scenario:
    """A road every controller runs on.

    Attributes
    ----------
    name : str
        Scenario name (column ``scenario``, folder suffix of ``compare-<kind>-<name>``).
    road : str
        Road type for :func:`models.roads.make_road`.
    settings : dict
        Road settings (SI units); missing ones take the road's defaults.
    description : str
    """

    name: str
    road: str
    settings: dict[str, Any]
    description: str


#: The scenario table: name -> :class:`Scenario`.
SCENARIOS: dict[str, Scenario] = {}

#: The scenarios of ``study run``, ``study optimize`` and ``study montecarlo`` by default.
DEFAULT_SCENARIOS: tuple[str, ...] = ("step", "sine", "iso8608")

#: Scenarios ``study optimize`` checks the limits on without putting them in the cost
#: (weight 0): the bump is a bump-stop check like the step.
CHECK_SCENARIOS: tuple[str, ...] = ("bump",)

#: Option of ``study compare`` for each built-in road setting (the start time has one
#: option); a registered road's other settings have :func:`road_flag`.
ROAD_FLAGS: dict[str, str] = {
    "height": "--height",
    "amplitude": "--amplitude",
    "frequency": "--frequency",
    "length": "--length",
    "t_step": "--road-start",
    "t_start": "--road-start",
    "road_class": "--road-class",
    "speed": "--speed",
    "seed": "--seed",
    "patch": "--patch",
}


def register_scenario(
    name: str, road: str, settings: dict[str, Any] | None = None, description: str = ""
) -> Scenario:
    """Add a scenario to :data:`SCENARIOS`.

    Raises
    ------
    UserError
        For a name that cannot work (:func:`models.names.name_problem`), an unknown road, a
        setting the road does not have or of another type than its default (a number for a
        number, a string for a string; numbers finite). A refused registration leaves
        :data:`SCENARIOS` as it was.
    """
    problem = name_problem(name, SCENARIOS, "scenario")
    if problem:
        raise UserError(problem)
    if not isinstance(road, str) or road not in ROADS:
        raise UserError(f"road: unknown road {road!r} (allowed: {', '.join(ROADS)})")
    if settings is not None and not isinstance(settings, dict):
        raise UserError(f"settings: must be a table of road settings, got {settings!r}")
    settings = dict(settings or {})
    for key, value in settings.items():
        if key not in ROADS[road].defaults:
            allowed = ", ".join(ROADS[road].defaults)
            raise UserError(
                f"settings.{key}: unknown setting of road {road!r} (allowed: {allowed})"
            )
        default = ROADS[road].defaults[key]
        if not _same_kind(value, default):
            raise UserError(
                f"settings.{key}: must be {_kind(default)} like the road's default "
                f"{default!r}, got {value!r}"
            )
    if not isinstance(description, str):
        raise UserError(f"description: must be a string, got {type(description).__name__}")
    scenario = Scenario(name, road, settings, description)
    SCENARIOS[name] = scenario
    return scenario


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    return "a string" if isinstance(value, str) else "a finite number"


def _same_kind(value: Any, default: Any) -> bool:
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, str):
        return isinstance(value, str)
    return isinstance(value, numbers.Real) and math.isfinite(value)


def scenario(name: str) -> Scenario:
    """The scenario ``name``.

    Raises
    ------
    UserError
        For an unknown name.
    """
    if name not in SCENARIOS:
        raise UserError(f"scenarios: unknown scenario {name!r} (allowed: {', '.join(SCENARIOS)})")
    return SCENARIOS[name]


def road_flag(key: str) -> str:
    """The command-line flag of road setting ``key``.

    The built-in one (:data:`ROAD_FLAGS`), else ``--road-<key>`` with ``_`` written ``-``
    (a registered road's own setting).
    """
    return ROAD_FLAGS.get(key, f"--road-{key.replace('_', '-')}")


def compare_args(name: str) -> tuple[str, ...]:
    """The ``study compare`` road options of scenario ``name``.

    Raises
    ------
    UserError
        For a setting ``study compare`` has no option for.
    """
    sc = scenario(name)
    out: list[str] = ["--road", sc.road]
    for key, value in sc.settings.items():
        if key not in ROAD_FLAGS and sc.road in ROAD_NAMES:
            raise UserError(f"scenarios.{name}.{key}: 'study compare' has no option for it")
        out += [road_flag(key), value if isinstance(value, str) else f"{value:g}"]
    return tuple(out)


def tuning_scenarios(
    names: tuple[str, ...] = DEFAULT_SCENARIOS, checks: tuple[str, ...] = CHECK_SCENARIOS
) -> tuple[dict[str, Any], ...]:
    """Scenarios as ``study optimize`` config entries.

    ``names`` get equal weights; the check-only scenarios ``checks`` follow with weight 0
    (their limits hold, they are not in the cost).
    """
    return tuple(
        {
            "name": n,
            "road": scenario(n).road,
            "weight": 0.0 if n in checks and n not in names else 1.0,
            "settings": dict(scenario(n).settings),
        }
        for n in (*names, *(c for c in checks if c not in names))
    )


register_scenario(
    "step",
    "step",
    {"height": 0.06, "t_step": 0.5, "patch": 0.15, "speed": 10.0},
    "6 cm step (a kerb) at 0.5 s, driven onto at 10 m/s by a tyre of a 0.15 m contact patch "
    "(a 15 ms ramp); the paper's bare step is --patch 0",
)
register_scenario(
    "sine", "sine", {"amplitude": 0.05, "frequency": 3.0, "t_start": 0.0}, "5 cm, 3 Hz sine"
)
register_scenario(
    "iso8608",
    "iso8608",
    {"road_class": "C", "speed": 20.0, "seed": 1},
    "ISO 8608 class C road at 20 m/s (road seed 1, as in compare and optimize; class and "
    "speed scatter if configured)",
)
register_scenario(
    "bump",
    "bump",
    {"height": 0.05, "length": 2.0, "speed": 10.0, "t_start": 0.5},
    "1 - cos bump, 5 cm over 2 m at 10 m/s (a bump-stop check of the tuning)",
)
