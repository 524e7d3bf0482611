"""suspension-study: optimization and robustness studies of active quarter-car suspensions.

The sub-packages live at the repository's top level and install under this one name:

- :mod:`suspension_study.models`: plant, actuator, controllers, closed loop, roads, metrics;
- :mod:`suspension_study.optimizers`: tuning problems and solvers (Ipopt, Powell);
- :mod:`suspension_study.study`: the study pipeline and the ``study`` command line;
- :mod:`suspension_study.reports`: figures and the HTML/PDF report.

The public Python API is :mod:`suspension_study.api`, re-exported here (see docs/API.md).
"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("suspension-study")
except _metadata.PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"

import importlib as _importlib
from typing import TYPE_CHECKING

# The sub-packages and the API load on first use (PEP 562), so that ``import
# suspension_study`` is light: the ``study`` command installs its signal handlers before
# CasADi, pandas and matplotlib are imported (Ctrl-C during start-up is then one line).
if TYPE_CHECKING:
    from suspension_study import models, optimizers, reports, study
    from suspension_study.api import (
        CompareResult,
        ExportResult,
        ExportSpec,
        ForceTracking,
        ForceTrackingSpec,
        Identification,
        IdentifySpec,
        Linearisation,
        LinearSpec,
        LinearStudy,
        MonteCarloResult,
        OptimizeRun,
        OptimizeSpec,
        RoadSpec,
        RunSettings,
        Simulation,
        SolverOptions,
        SweepResult,
        SweepSpec,
        TradeoffResult,
        TradeoffSpec,
        TuneResult,
        compare,
        export,
        force_tracking,
        identification_problem,
        identify,
        linear_analysis,
        linearise,
        load_gains,
        load_params,
        load_sensors,
        load_tuning_config,
        montecarlo,
        optimize,
        report,
        save_gains,
        save_params,
        save_sensors,
        save_tuning_config,
        sensor_parts,
        settings,
        simulate,
        sweep,
        tradeoff,
        tune,
        write_tradeoff,
    )
    from suspension_study.models.controllers import GainSpec, build_controller
    from suspension_study.models.registry import (
        ControllerEntry,
        register_controller,
        unregister_controller,
    )
    from suspension_study.models.roads import register_road
    from suspension_study.optimizers.costs import register_cost
    from suspension_study.study.plugins import load_plugins
    from suspension_study.study.scenarios import register_scenario

#: The names of :mod:`suspension_study.api` (its ``__all__``), loaded on first use.
API_NAMES: tuple[str, ...] = (
    "CompareResult",
    "ExportResult",
    "ExportSpec",
    "ForceTracking",
    "ForceTrackingSpec",
    "Identification",
    "IdentifySpec",
    "LinearSpec",
    "LinearStudy",
    "Linearisation",
    "MonteCarloResult",
    "OptimizeRun",
    "OptimizeSpec",
    "RoadSpec",
    "RunSettings",
    "Simulation",
    "SolverOptions",
    "SweepResult",
    "SweepSpec",
    "TradeoffResult",
    "TradeoffSpec",
    "TuneResult",
    "compare",
    "export",
    "force_tracking",
    "identification_problem",
    "identify",
    "linear_analysis",
    "linearise",
    "load_gains",
    "load_params",
    "load_sensors",
    "load_tuning_config",
    "montecarlo",
    "optimize",
    "report",
    "save_gains",
    "save_params",
    "save_sensors",
    "save_tuning_config",
    "sensor_parts",
    "settings",
    "simulate",
    "sweep",
    "tradeoff",
    "tune",
    "write_tradeoff",
)

_SUBPACKAGES = ("models", "optimizers", "reports", "study")
_LAZY = {
    **dict.fromkeys(API_NAMES, "suspension_study.api"),
    "GainSpec": "suspension_study.models.controllers",
    "build_controller": "suspension_study.models.controllers",
    "load_plugins": "suspension_study.study.plugins",
    "ControllerEntry": "suspension_study.models.registry",
    "register_controller": "suspension_study.models.registry",
    "unregister_controller": "suspension_study.models.registry",
    "register_road": "suspension_study.models.roads",
    "register_cost": "suspension_study.optimizers.costs",
    "register_scenario": "suspension_study.study.scenarios",
}


def __getattr__(name: str):
    if name in _SUBPACKAGES:
        return _importlib.import_module(f"suspension_study.{name}")
    if name in _LAZY:
        value = getattr(_importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'suspension_study' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = [
    "CompareResult",
    "ControllerEntry",
    "ExportResult",
    "ExportSpec",
    "ForceTracking",
    "ForceTrackingSpec",
    "GainSpec",
    "Identification",
    "IdentifySpec",
    "LinearSpec",
    "LinearStudy",
    "Linearisation",
    "MonteCarloResult",
    "OptimizeRun",
    "OptimizeSpec",
    "RoadSpec",
    "RunSettings",
    "Simulation",
    "SolverOptions",
    "SweepResult",
    "SweepSpec",
    "TradeoffResult",
    "TradeoffSpec",
    "TuneResult",
    "__version__",
    "build_controller",
    "compare",
    "export",
    "force_tracking",
    "identification_problem",
    "identify",
    "linear_analysis",
    "linearise",
    "load_gains",
    "load_params",
    "load_plugins",
    "load_sensors",
    "load_tuning_config",
    "models",
    "montecarlo",
    "optimize",
    "optimizers",
    "register_controller",
    "register_cost",
    "register_road",
    "register_scenario",
    "report",
    "reports",
    "save_gains",
    "save_params",
    "save_sensors",
    "save_tuning_config",
    "sensor_parts",
    "settings",
    "simulate",
    "study",
    "sweep",
    "tradeoff",
    "tune",
    "unregister_controller",
    "write_tradeoff",
]
