"""Build any registered controller by name, and its closed loop, with a small cache."""

from __future__ import annotations

from suspension_study.models import controllers as c
from suspension_study.models import registry
from suspension_study.models.closed_loop import DEFAULT_SUBSTEPS, ClosedLoop, build_closed_loop
from suspension_study.models.parameters import PlantParams
from suspension_study.models.sensors import IDEAL, SensorSet


def all_names() -> tuple[str, ...]:
    """Every name :func:`make_controller` accepts (the registry, in registration order)."""
    return registry.all_names()


def make_controller(
    name: str, params: PlantParams, ts: float = 1e-3, lqr_weights: dict | None = None
) -> c.Controller:
    """The controller ``name`` at control period ``ts`` (s), from the controller registry.

    Everything a built-in controller is designed on comes from ``params`` (the nominal plant
    the designer knows): the force loop (PI gains, load-flow compensation, current limit), the
    LQR gain and AF2's mass range and force balance. The plant of a run may differ.

    Raises
    ------
    ControllerError
        For an unknown name.
    """
    e = registry.entry(name)
    options = {"lqr_weights": lqr_weights}
    return e.factory(params, ts, **{k: v for k, v in options.items() if k in e.options})


_LOOPS: dict[tuple, ClosedLoop] = {}


def make_loop(
    name: str,
    params: PlantParams,
    ts: float = 1e-3,
    n_sub: int = DEFAULT_SUBSTEPS,
    smooth: bool = True,
    lqr_weights: dict | None = None,
    sensors: SensorSet = IDEAL,
) -> ClosedLoop:
    """The closed loop of controller ``name``.

    Its plant has the tyre contact law of ``params.tyre``. Cached per settings, nominal
    parameters, tyre law and sensor set (:mod:`models.sensors`).
    """
    e = registry.entry(name)
    key = (
        name,
        e.factory,
        params.to_vector().tobytes() + repr(params.limits()).encode()
        if e.depends_on_plant
        else b"",
        ts,
        n_sub,
        smooth,
        tuple(sorted((lqr_weights or {}).items())),
        sensors,
        params.tyre,
    )
    if key not in _LOOPS:
        _LOOPS[key] = build_closed_loop(
            make_controller(name, params, ts, lqr_weights), smooth, n_sub, sensors, params.tyre
        )
    return _LOOPS[key]
