"""Running one controller on one road: the shared path of simulate, compare and the study."""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from suspension_study.models.catalog import make_loop
from suspension_study.models.closed_loop import DEFAULT_SUBSTEPS
from suspension_study.models.controllers import ControllerError
from suspension_study.models.metrics import (
    actuator_metrics,
    hydraulic_power_metrics,
    mechanical_power_metrics,
    ride_metrics,
)
from suspension_study.models.parameters import PlantParams
from suspension_study.models.roads import Road, RoadError, make_road
from suspension_study.models.sensors import IDEAL, SensorSet
from suspension_study.models.simulator import SimResult, SimulationError, simulate
from suspension_study.study.errors import RunFailed, UserError


@dataclass(frozen=True)
class RunSettings:
    """Numerical settings shared by every run of a command.

    Attributes
    ----------
    params : PlantParams
        Plant and actuator parameters.
    dt : float
        Control period and output sample spacing, s.
    n_sub : int
        RK4 sub-steps per control period.
    smooth : bool
        Smooth valve terms (default) or exact ones.
    jit : bool
        Compile rollouts with the system C compiler.
    gains : dict
        Gains per controller name (from a gains file); missing ones use the defaults.
    sensors : SensorSet
        Measurement model between plant and controller (``--sensors``, :mod:`models.sensors`).
    noise_seed : int
        Seed of the sensor noise (the same for every controller: paired comparisons).
    """

    params: PlantParams
    dt: float = 1e-3
    n_sub: int = DEFAULT_SUBSTEPS
    smooth: bool = True
    jit: bool = True
    gains: dict[str, dict[str, float]] = field(default_factory=dict)
    sensors: SensorSet = IDEAL
    noise_seed: int = 0

    def describe(self) -> dict[str, Any]:
        """JSON-able summary for manifests."""
        return {
            "params": {
                "name": self.params.name,
                **self.params.as_dict(),
                **self.params.limits(),
                "tyre": self.params.tyre,
            },
            "provenance": dict(self.params.provenance),
            "dt": self.dt,
            "substeps": self.n_sub,
            "smooth": self.smooth,
            "jit": self.jit,
            "sensors": self.sensors.describe(),
            "noise_seed": self.noise_seed,
        }


def build_road(name: str, duration: float, dt: float, settings: dict[str, Any]) -> Road:
    """A road from the CLI settings, turning road errors into user errors."""
    try:
        return make_road(name, duration, dt, **settings)
    except RoadError as exc:
        raise UserError(str(exc)) from None


def road_speed(road: Road) -> float:
    """Vehicle speed of ``road`` in m/s (NaN for roads without one: step, sine)."""
    return float(road.settings.get("speed", float("nan")))


def run_controller(
    name: str, road: Road, settings: RunSettings, ref: float | np.ndarray = 0.0
) -> tuple[SimResult, dict[str, float]]:
    """Simulate controller ``name`` on ``road`` and compute its ride metrics.

    Raises
    ------
    UserError
        Unknown controller or bad gains.
    RunFailed
        The simulation diverged (message with time and state).
    """
    try:
        loop = make_loop(
            name,
            settings.params,
            settings.dt,
            settings.n_sub,
            settings.smooth,
            sensors=settings.sensors,
        )
        gains = settings.gains.get(name)
        loop.controller.gain_vector(gains)
    except (ControllerError, ValueError) as exc:
        raise UserError(str(exc)) from None
    check_gain_ranges(loop.controller, gains, settings.params)
    check_integration(loop, settings, gains)
    try:
        res = simulate(
            loop,
            road,
            settings.params,
            gains,
            ref=ref,
            jit=settings.jit,
            noise_seed=settings.noise_seed,
        )
    except SimulationError as exc:
        raise RunFailed(f"{name} on {road.name}: {exc}") from None
    metrics = metrics_of(res, settings.params, road_speed(road))
    if name != IDLE_CONTROLLER:
        # the supply power the control itself costs; the passive suspension has no supply
        idle = 0.0 if loop.controller.step is None else idle_hydraulic_power(road, settings)
        metrics["mean_hydraulic_power_above_idle"] = metrics["mean_hydraulic_power"] - idle
    return res, metrics


#: The zero-command hardware: the designed force loop alone with its force command at zero.
IDLE_CONTROLLER = "force-tracking"
_IDLE: dict[tuple, float] = {}


def idle_hydraulic_power(road: Road, settings: RunSettings) -> float:
    """Mean hydraulic power (W) of the zero-command hardware on ``road``: the actuator and
    its designed force loop with the force command held at zero (cached per road and
    settings). A controller's ``mean_hydraulic_power_above_idle`` subtracts it: the supply
    pays P_s |Q_L| for the flow the piston's passive motion forces through the valve too."""
    key = (
        road.z_r.tobytes(),
        road.dt,
        settings.params,
        settings.params.tyre,
        settings.dt,
        settings.n_sub,
        settings.smooth,
        settings.sensors,
        settings.noise_seed,
    )
    if key not in _IDLE:
        if len(_IDLE) > 64:
            _IDLE.clear()
        idle_settings = dataclasses.replace(settings, gains={})
        _, metrics = run_controller(IDLE_CONTROLLER, road, idle_settings, ref=0.0)
        _IDLE[key] = metrics["mean_hydraulic_power"]
    return _IDLE[key]


#: Largest RK4 sub-step count (``--substeps``, and the stable step search): every sub-step
#: is unrolled into the compiled step function, so its size (memory, compile time) grows
#: linearly with it.
MAX_SUBSTEPS = 256
#: A gain this many times beyond its tuning range (in decades for log-scaled gains, in
#: range widths for linear ones) is warned about: no tuning would have produced it.
FAR_FACTOR = 100.0
_warned: set[tuple[str, str]] = set()


def check_gain_ranges(controller, gains: dict[str, float] | None, params: PlantParams) -> None:
    """Refuse a current limit above the valve's; warn (one line) about gains far outside
    their tuning range.

    ``i_max`` (the controller's valve current limit, A) may not exceed the parameter set's
    actuator limit ``i_max`` (raise that with ``i_max = ...`` in a --params TOML).
    """
    spec = {g.name: g for g in controller.gains}
    for k, v in (gains or {}).items():
        if k == "i_max" and v > params.i_max * (1 + 1e-9):
            raise UserError(
                f"gains.{controller.name}.i_max: {v:g} A is above the valve's current limit "
                f"i_max = {params.i_max:g} A of the '{params.name}' parameters (raise it with "
                "i_max = ... in a --params file if the valve allows it)"
            )
        g = spec.get(k)
        if g is None or not np.isfinite(v):
            continue
        if g.scale == "log" and g.lower > 0:
            far = v > g.upper * FAR_FACTOR or (v > 0 and v < g.lower / FAR_FACTOR)
        else:
            width = g.upper - g.lower
            far = v > g.upper + FAR_FACTOR * width or v < g.lower - FAR_FACTOR * width
        if far and (controller.name, k) not in _warned:
            _warned.add((controller.name, k))
            unit = "" if g.unit == "1" else f" {g.unit}"
            sys.stderr.write(
                f"warning: gains.{controller.name}.{k} = {v:g}{unit} is far outside its tuning "
                f"range [{g.lower:g}, {g.upper:g}]{unit}; check the gains file\n"
            )


def check_integration(loop, settings: RunSettings, gains: dict[str, float] | None) -> None:
    """Refuse sub-steps that RK4 cannot integrate stably, naming what to change.

    When more sub-steps (up to the command line's limit) would do, the message names
    ``--substeps`` and the number needed; when none would, the plant itself is the
    problem (parameter values), and the message says so.
    """
    amp = loop.rk4_amplification(settings.params, gains)
    if np.isfinite(amp) and amp <= 1.0 + 1e-9:
        return
    if not np.isfinite(amp):
        raise UserError(
            f"params: the linearised plant of the '{settings.params.name}' parameters is not "
            "finite (a parameter value far outside its physical range)"
        )
    needed = None
    n = settings.n_sub
    while n < MAX_SUBSTEPS:
        n = min(2 * n, MAX_SUBSTEPS)
        a = dataclasses.replace(loop, n_sub=n).rk4_amplification(settings.params, gains)
        if np.isfinite(a) and a <= 1.0 + 1e-9:
            needed = n
            break
    if needed is not None:
        raise UserError(
            f"substeps: {settings.n_sub} RK4 sub-steps per {settings.dt:g} s are unstable for "
            f"this plant (|R(h*lambda)| = {amp:.3f} > 1); use --substeps {needed} or more"
        )
    raise UserError(
        f"params: the '{settings.params.name}' plant has a mode too fast for RK4 at "
        f"--dt {settings.dt:g} s even with {MAX_SUBSTEPS} sub-steps (|R(h*lambda)| = "
        f"{amp:.3g}); check the parameter values (and gains such as i_max)"
    )


def metrics_of(
    res: SimResult, params: PlantParams, speed: float = float("nan")
) -> dict[str, float]:
    """Ride metrics (models.metrics.ride_metrics) of a simulation result, plus actuator use.

    Adds the actuator use of :func:`models.metrics.actuator_metrics`: ``max_valve_current``
    (A) and ``max_pressure_ratio`` = max |p_L| / P_s, the hydraulic power of
    :func:`models.metrics.hydraulic_power_metrics` (``energy_per_km`` only for a road with a
    speed: iso8608, bump) and the mechanical power of
    :func:`models.metrics.mechanical_power_metrics`.
    """
    out = ride_metrics(
        res.t,
        res["zs"],
        res["zu"],
        res["zr"],
        res["zs_ddot"],
        res["force"],
        params.m_s,
        params.m_u,
        params.k_t,
        dyn_tyre_load=res["dyn_tyre_load"],
        rattle_space=params.rattle_space,
    )
    act = actuator_metrics(res["i_v"], res["p_L"], params.P_s)
    power = hydraulic_power_metrics(res["q_valve"], params.P_s, speed)
    mech = mechanical_power_metrics(res["force"], res["zs_dot"] - res["zu_dot"])
    if not np.isfinite(speed):
        del power["energy_per_km"]  # no speed, no distance (and no NaN in metrics.json)
    return {**out, **{k: float(v) for k, v in {**act, **power, **mech}.items()}}
