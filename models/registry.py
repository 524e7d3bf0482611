"""The controller registry: one table that every layer reads.

Each entry holds what the package needs to know about a controller beyond its CasADi
``step`` Function: how to build it (``factory(params, ts, **options) -> Controller``), how it
is written in sentences and figures (label, colour), the file stem of its exported C code,
whether it takes part in the comparisons (compare, Monte Carlo, optimize, the report's tables)
and which references the Monte Carlo pairwise statistics hold it against.

The built-in controllers are registered below; :func:`register_controller` adds one from
outside the package::

    import suspension_study as ss

    ss.register_controller("my-pd", my_factory, label="PD", colour="#8c564b")

Everything that lists controllers (``make_controller``, compare, Monte Carlo, export, figures,
the report) reads this table when it runs, so a registered controller is available everywhere
without an edit of the package.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable
from dataclasses import dataclass, replace

from suspension_study.models import controllers as c
from suspension_study.models.force_loop import design_force_loop
from suspension_study.models.lqr import lqr_design
from suspension_study.models.names import name_problem
from suspension_study.models.parameters import PlantParams
from suspension_study.models.sensors import check_signals, full_state

#: ``factory(params, ts, **options) -> Controller``; ``params`` is the nominal plant (SI
#: units) the designer knows, ``ts`` the control period in s.
Factory = Callable[..., c.Controller]


@dataclass(frozen=True)
class ControllerEntry:
    """One registered controller.

    Attributes
    ----------
    name : str
        The name users give (``--controller``, ``controllers = [...]``).
    factory : callable
        ``factory(params, ts, **options) -> Controller``.
    label : str
        How the controller is written in sentences and table headers.
    colour : str
        Matplotlib colour of every figure.
    summary : str
        One line describing the structure (the report's controller table).
    export_stem : str or None
        File stem of the exported C code; ``None``: nothing to export (passive).
    compared : bool
        Part of the comparisons (compare, Monte Carlo, optimize, the report's tables).
    tunable : bool
        Has gains ``study optimize`` tunes.
    headline_rank : int
        Order of the report's headline comparison (smaller first; ties in registration order).
    mc_references : tuple of str
        Controllers the Monte Carlo pairwise statistics compare this one against.
    options : tuple of str
        Keyword options of :func:`models.catalog.make_controller` the factory accepts
        (``lqr_weights`` for the LQR).
    depends_on_plant : bool
        Whether the factory's result depends on ``params`` (every built-in active controller's
        force loop is designed on it); the closed-loop cache keys on the parameters only then.
    reproduction : bool
        A design kept as the paper prints it (``af-paper``, ``af-afc-paper``): shown by
        ``study compare`` and in the paper-claims tables, not tuned nor in the Monte Carlo.
    measures : tuple of str or None
        The physical signals (:data:`models.sensors.SENSOR_SIGNALS`) the controller reads;
        ``None``: not declared (taken as full-state).
    realises : str or None
        The full-state controller whose law this one implements from measured signals with
        an estimator (the LQG realises the LQR): the report shows how much of that
        controller's result survives.
    """

    name: str
    factory: Factory
    label: str
    colour: str
    summary: str = ""
    export_stem: str | None = None
    compared: bool = True
    tunable: bool = True
    headline_rank: int = 100
    mc_references: tuple[str, ...] = ()
    options: tuple[str, ...] = ()
    depends_on_plant: bool = False
    reproduction: bool = False
    measures: tuple[str, ...] | None = None
    realises: str | None = None

    @property
    def full_state(self) -> bool:
        """Whether the controller reads a signal no sensor of a car gives.

        Such a signal (:data:`models.sensors.UNMEASURABLE`) is passed exactly: its results
        assume an exact state.
        """
        return full_state(self.measures)


_REGISTRY: dict[str, ControllerEntry] = {}


def _first_line(doc: str | None) -> str:
    lines = (doc or "").strip().splitlines()
    return lines[0].replace("``", "") if lines else ""


def register_controller(
    name: str,
    factory: Factory,
    *,
    label: str,
    colour: str,
    summary: str | None = None,
    export_stem: str | None = None,
    compared: bool = True,
    tunable: bool = True,
    headline_rank: int = 100,
    mc_references: tuple[str, ...] = (),
    options: tuple[str, ...] = (),
    depends_on_plant: bool = False,
    reproduction: bool = False,
    measures: tuple[str, ...] | None = None,
    realises: str | None = None,
) -> ControllerEntry:
    """Add a controller to the registry.

    Parameters
    ----------
    name : str
        Non-empty, not yet registered.
    factory : callable
        ``factory(params, ts, **options) -> Controller`` with ``params`` the nominal
        :class:`PlantParams` and ``ts`` the control period (s).
    label, colour : str
        Display name and figure colour.
    summary : str, optional
        One-line description (default: the first line of the factory's docstring).
    export_stem, compared, tunable, headline_rank, mc_references, options, depends_on_plant
    reproduction, measures, realises
        See :class:`ControllerEntry`.

    Returns
    -------
    ControllerEntry

    Raises
    ------
    ControllerError
        For a name that cannot work (:func:`models.names.name_problem`: already taken, or
        not usable on the command line, as a folder or a gains-file table) or is ``all``; a
        factory that is not callable as ``factory(params, ts, **options)``; an empty label;
        a colour Matplotlib does not know; an export stem that is not a C identifier or is
        taken; a headline rank that is not an integer; an unknown Monte Carlo reference or an
        unknown ``realises``.
        A refused registration leaves the registry as it was.
    """
    problem = name_problem(name, _REGISTRY, "controller", reserved=("all",))
    if problem:
        raise c.ControllerError(problem)
    _check_factory(factory, options)
    if not isinstance(label, str) or not label.strip():
        raise c.ControllerError(f"label: must be a non-empty string, got {label!r}")
    if not _is_colour(colour):
        raise c.ControllerError(
            f"colour: {colour!r} is not a Matplotlib colour (e.g. '#8c564b', 'C3', 'tab:red')"
        )
    if export_stem is not None:
        if not isinstance(export_stem, str) or not _C_NAME.fullmatch(export_stem):
            raise c.ControllerError(
                f"export_stem: must be a C identifier (letters, digits, '_'), got {export_stem!r}"
            )
        if export_stem in {e.export_stem for e in _REGISTRY.values()}:
            raise c.ControllerError(f"export_stem: {export_stem!r} is another controller's")
    if isinstance(headline_rank, bool) or not isinstance(headline_rank, int):
        raise c.ControllerError(f"headline_rank: must be an integer, got {headline_rank!r}")
    if summary is not None and not isinstance(summary, str):
        raise c.ControllerError(f"summary: must be a string, got {type(summary).__name__}")
    for ref in mc_references:
        if ref not in _REGISTRY:
            raise c.ControllerError(
                f"mc_references: unknown controller {ref!r} (allowed: {', '.join(_REGISTRY)})"
            )
    if realises is not None and realises not in _REGISTRY:
        raise c.ControllerError(
            f"realises: unknown controller {realises!r} (allowed: {', '.join(_REGISTRY)})"
        )
    if measures is not None:
        measures = check_signals(tuple(measures))
    entry = ControllerEntry(
        name=name,
        factory=factory,
        label=label,
        colour=colour,
        summary=_first_line(factory.__doc__) if summary is None else summary,
        export_stem=export_stem,
        compared=compared,
        tunable=tunable,
        headline_rank=headline_rank,
        mc_references=tuple(mc_references),
        options=tuple(options),
        depends_on_plant=depends_on_plant,
        reproduction=reproduction,
        measures=measures,
        realises=realises,
    )
    _REGISTRY[name] = entry
    return entry


_C_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _check_factory(factory: object, options: tuple[str, ...]) -> None:
    """Refuse a factory that cannot be called as ``factory(params, ts, **options)``."""
    if not callable(factory):
        raise c.ControllerError(f"factory: must be callable, got {type(factory).__name__}")
    if isinstance(options, str) or not all(
        isinstance(o, str) and o.isidentifier() for o in options
    ):
        raise c.ControllerError(f"options: must be a tuple of keyword names, got {options!r}")
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):  # a builtin without a signature: it is called as is
        return
    try:
        sig.bind(None, 1e-3, **dict.fromkeys(options))
    except TypeError as exc:
        raise c.ControllerError(
            f"factory: cannot be called as factory(params, ts{', **options' if options else ''})"
            f" ({exc})"
        ) from None


_HEX_COLOUR = re.compile(r"#(?:[0-9a-fA-F]{3,4}|[0-9a-fA-F]{6}|[0-9a-fA-F]{8})")


def _is_colour(colour: object) -> bool:
    if not isinstance(colour, str) or not colour:
        return False
    if _HEX_COLOUR.fullmatch(colour):
        return True
    from matplotlib.colors import is_color_like  # named colours: Matplotlib's own table

    return bool(is_color_like(colour))


def unregister_controller(name: str) -> None:
    """Remove a controller added by :func:`register_controller` (built-ins stay).

    Raises
    ------
    ControllerError
        For an unknown or built-in name.
    """
    if name in _BUILTIN:
        raise c.ControllerError(f"name: {name!r} is a built-in controller and stays registered")
    if name not in _REGISTRY:
        raise c.ControllerError(f"name: controller {name!r} is not registered")
    del _REGISTRY[name]
    for other in list(_REGISTRY.values()):
        if name in other.mc_references:
            refs = tuple(r for r in other.mc_references if r != name)
            _REGISTRY[other.name] = replace(other, mc_references=refs)


def entry(name: str) -> ControllerEntry:
    """The registry entry of ``name``.

    Raises
    ------
    ControllerError
        For an unknown name (the message lists the registered ones).
    """
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise c.ControllerError(
            f"controller: unknown controller {name!r} (allowed: {', '.join(_REGISTRY)})"
        ) from None


def all_names() -> tuple[str, ...]:
    """Every registered controller, in registration order."""
    return tuple(_REGISTRY)


def compared_names() -> tuple[str, ...]:
    """The controllers of the comparisons, in report order."""
    return tuple(n for n, e in _REGISTRY.items() if e.compared)


def comparison_names() -> tuple[str, ...]:
    """What ``study compare`` runs by default: the compared controllers, then reproductions."""
    return (*compared_names(), *(n for n, e in _REGISTRY.items() if e.reproduction))


def tunable_names() -> tuple[str, ...]:
    """The compared controllers that have gains to tune."""
    return tuple(n for n, e in _REGISTRY.items() if e.compared and e.tunable)


def exportable_names() -> tuple[str, ...]:
    """Every controller with exported C code."""
    return tuple(n for n, e in _REGISTRY.items() if e.export_stem is not None)


def export_compared_names() -> tuple[str, ...]:
    """Compared controllers with exported C code (the export's cost table)."""
    return tuple(n for n, e in _REGISTRY.items() if e.compared and e.export_stem is not None)


def export_stems() -> dict[str, str]:
    """Controller name -> file stem of its exported C code."""
    return {n: e.export_stem for n, e in _REGISTRY.items() if e.export_stem is not None}


def headline_order() -> tuple[str, ...]:
    """Compared controllers in the order of the report's headline comparison."""
    names = compared_names()
    return tuple(sorted(names, key=lambda n: (_REGISTRY[n].headline_rank, names.index(n))))


def realisations() -> tuple[tuple[str, str], ...]:
    """(full-state controller, the controller that realises it with an estimator) pairs."""
    return tuple((e.realises, n) for n, e in _REGISTRY.items() if e.realises is not None)


def monte_carlo_pairs() -> tuple[tuple[str, str], ...]:
    """(controller, reference) pairs of the Monte Carlo pairwise statistics."""
    return tuple((n, r) for n, e in _REGISTRY.items() for r in e.mc_references)


def label_of(name: str) -> str:
    """How ``name`` is written in sentences (the name itself when not registered)."""
    e = _REGISTRY.get(name)
    return e.label if e is not None else name


def colour_of(name: str, default: str | None = None) -> str | None:
    """Figure colour of ``name`` (``default`` when not registered)."""
    e = _REGISTRY.get(name)
    return e.colour if e is not None else default


def _hinf(params: PlantParams, ts: float, design: str = "balanced") -> c.Controller:
    from suspension_study.models.hinf import NAMED_DESIGNS, hinf

    name = "hinf" if design == "balanced" else f"hinf-{design}"
    return hinf(params, ts, NAMED_DESIGNS[design], name)


def _lqr(params: PlantParams, ts: float, lqr_weights: dict | None = None) -> c.Controller:
    design = lqr_design(params, lqr_weights)
    info = {"weights": design.weights, "designed_on": params.name}
    return c.lqr(design.K, ts, info=info, design=design_force_loop(params, ts))


def _lqg(params: PlantParams, ts: float, lqr_weights: dict | None = None) -> c.Controller:
    from suspension_study.models.lqg import lqg

    design = lqr_design(params, lqr_weights)
    info = {"weights": design.weights, "designed_on": params.name}
    return lqg(design.K, params, ts, design_force_loop(params, ts), info)


#: Signals the force loop reads (PI on the force, load-flow compensation on the relative
#: velocity, relative acceleration and load pressure).
FORCE_LOOP_MEASURES = ("force", "susp_vel", "body_acc", "wheel_acc", "p_L")
_AF1 = ("body_disp",)  # AF1's error is r - zs: the absolute body displacement
_AF2 = ("body_acc", "susp_defl", "susp_vel", "force")
_LQR = ("susp_defl", "body_vel", "tyre_defl", "susp_vel")  # zu_dot = body_vel - susp_vel
_OUTPUT_FEEDBACK = ("susp_defl", "body_acc")  # what the H-infinity controller and the LQG read


def _m(*groups: tuple[str, ...]) -> tuple[str, ...]:
    out: list[str] = []
    for g in groups:
        out += [s for s in g if s not in out]
    return tuple(out)


def _builtin() -> None:
    register_controller(
        "passive",
        lambda params, ts: c.passive(ts),
        label="passive",
        colour="#444444",
        summary=_first_line(c.passive.__doc__),
        tunable=False,
        headline_rank=4,
        measures=(),
    )
    register_controller(
        "skyhook",
        lambda params, ts: c.skyhook(ts, design_force_loop(params, ts)),
        label="skyhook",
        colour="#1f77b4",
        summary=_first_line(c.skyhook.__doc__),
        export_stem="skyhook_controller",
        headline_rank=3,
        depends_on_plant=True,
        measures=_m(("body_vel",), FORCE_LOOP_MEASURES),
    )
    register_controller(
        "lqr",
        _lqr,
        label="LQR",
        colour="#2ca02c",
        summary=_first_line(c.lqr.__doc__),
        export_stem="lqr_controller",
        headline_rank=1,
        options=("lqr_weights",),
        depends_on_plant=True,
        measures=_m(_LQR, FORCE_LOOP_MEASURES),
    )
    register_controller(
        "hinf",
        _hinf,
        label="H∞",
        colour="#8c564b",
        summary="H-infinity output feedback from suspension deflection and body acceleration "
        "(hinfsyn, balanced comfort-handling weights)",
        export_stem="hinf_controller",
        headline_rank=1,
        mc_references=("lqr", "passive"),
        depends_on_plant=True,
        measures=_m(_OUTPUT_FEEDBACK, FORCE_LOOP_MEASURES),
    )
    for design in ("comfort", "handling"):
        register_controller(
            f"hinf-{design}",
            lambda params, ts, design=design: _hinf(params, ts, design),
            label=f"H∞ ({design})",
            colour="#c49c94" if design == "comfort" else "#5c3a33",
            summary=f"The H-infinity controller with the {design} weighting (rho fixed)",
            export_stem=f"hinf_{design}_controller",
            compared=False,
            tunable=False,
            depends_on_plant=True,
            measures=_m(_OUTPUT_FEEDBACK, FORCE_LOOP_MEASURES),
        )
    register_controller(
        "lqg",
        _lqg,
        label="LQG",
        colour="#17becf",
        summary="The LQR's gains behind a Kalman filter on suspension deflection and body "
        "acceleration",
        export_stem="lqg_controller",
        headline_rank=1,
        mc_references=("lqr", "passive"),
        options=("lqr_weights",),
        depends_on_plant=True,
        measures=_m(_OUTPUT_FEEDBACK, FORCE_LOOP_MEASURES),
        realises="lqr",
    )
    register_controller(
        "af",
        lambda params, ts: c.af(ts, design_force_loop(params, ts)),
        label="AF",
        colour="#ff7f0e",
        summary=_first_line(c.af.__doc__),
        export_stem="af_controller",
        headline_rank=2,
        depends_on_plant=True,
        measures=_m(_AF1, FORCE_LOOP_MEASURES),
    )
    register_controller(
        "af-afc",
        lambda params, ts: c.af_afc(ts, design_force_loop(params, ts), params=params),
        label="AF-AFC",
        colour="#d62728",
        summary=_first_line(c.af_afc.__doc__),
        export_stem="afafc_controller",
        headline_rank=0,
        mc_references=("lqr", "af", "passive"),
        depends_on_plant=True,
        measures=_m(_AF1, _AF2, FORCE_LOOP_MEASURES),
    )
    register_controller(
        "af-paper",
        lambda params, ts: c.af(ts, design_force_loop(params, ts), paper=True),
        label="AF (paper's loop)",
        colour="#f5b041",
        summary="AF1 with the paper's force loop as printed (no compensation, Kp = 1, Ki = 0.5)",
        export_stem="af_paper_controller",
        compared=False,
        tunable=False,
        depends_on_plant=True,
        reproduction=True,
        measures=_m(_AF1, FORCE_LOOP_MEASURES),
    )
    register_controller(
        "af-afc-paper",
        lambda params, ts: c.af_afc(ts, design_force_loop(params, ts), paper=True, params=params),
        label="AF-AFC (paper)",
        colour="#e6a0a0",
        summary="AF-AFC as printed: the paper's AF2 (5-105 kg) and force loop",
        export_stem="afafc_paper_controller",
        compared=False,
        tunable=False,
        depends_on_plant=True,
        reproduction=True,
        measures=_m(_AF1, ("body_acc", "susp_defl"), FORCE_LOOP_MEASURES),
    )
    register_controller(
        "force-tracking",
        lambda params, ts: c.force_tracking(ts, design_force_loop(params, ts)),
        label="the PI force loop",
        colour="#9467bd",
        summary=_first_line(c.force_tracking.__doc__),
        export_stem="force_tracking_controller",
        compared=False,
        tunable=False,
        depends_on_plant=True,
        measures=FORCE_LOOP_MEASURES,
    )
    register_controller(
        "force-tracking-paper",
        lambda params, ts: c.force_tracking(ts, design_force_loop(params, ts), paper=True),
        label="the paper's force loop",
        colour="#c5b0d5",
        summary="The paper's PI force loop alone (no compensation, Kp = 1, Ki = 0.5)",
        compared=False,
        tunable=False,
        depends_on_plant=True,
        measures=FORCE_LOOP_MEASURES,
    )


_builtin()
_BUILTIN: frozenset[str] = frozenset(_REGISTRY)
