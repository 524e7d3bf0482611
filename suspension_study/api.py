"""The Python API: every study step as a function of plain data, results with ``.to_pandas()``.

``import suspension_study as ss`` gives these functions. They take names and dataclasses
(never an ``argparse.Namespace``), compute in this process, write nothing unless an output
folder is given (:func:`montecarlo`, :func:`report`) and return result objects whose
``to_pandas()`` gives the main table. All values are SI units (m, s, N, A, Pa).

Example::

    import suspension_study as ss

    s = ss.settings("paper")
    run = ss.simulate("af-afc", ss.RoadSpec("sine", duration=2.0), settings=s)
    run.metrics["rms_body_acc"]          # m/s^2
    table = ss.compare(["passive", "lqr", "af-afc"], ss.RoadSpec("step", duration=2.0))
    table.to_pandas()                    # one row per controller

See ``docs/API.md`` for a worked example.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pandas as pd

from suspension_study import API_NAMES
from suspension_study.models import registry
from suspension_study.models.catalog import make_loop
from suspension_study.models.closed_loop import DEFAULT_SUBSTEPS
from suspension_study.models.linearize import LinearModel, eigen_table
from suspension_study.models.linearize import linearise as _linearise_loop
from suspension_study.models.linearize import stability_summary as _stability_summary
from suspension_study.models.parameters import PlantParams
from suspension_study.models.roads import Road
from suspension_study.models.sensors import SensorSet
from suspension_study.models.simulator import SimResult
from suspension_study.optimizers.result import TuningResult
from suspension_study.reports.builder import build_report
from suspension_study.study import force_tracking as _force_tracking
from suspension_study.study import identification as _identification
from suspension_study.study.config import load_params as _load_params
from suspension_study.study.config import load_sensors as _load_sensors
from suspension_study.study.errors import UserError
from suspension_study.study.export.run import ExportResult, ExportSpec, export_controller
from suspension_study.study.force_tracking import ForceTracking, ForceTrackingSpec
from suspension_study.study.identification import Identification, IdentifySpec
from suspension_study.study.infra import userfiles as _files
from suspension_study.study.linear_analysis import LinearSpec, LinearStudy, run_linear
from suspension_study.study.montecarlo import MonteCarloResult, MonteCarloSpec, run_montecarlo
from suspension_study.study.montecarlo.backends import SCHEDULER_TIMEOUT
from suspension_study.study.montecarlo.sampling import Scatter, check_sample_size, load_scatter
from suspension_study.study.optimize_run import OptimizeRun, OptimizeSpec, run_optimize
from suspension_study.study.runs import RunSettings, build_road, run_controller
from suspension_study.study.scenarios import DEFAULT_SCENARIOS, tuning_scenarios
from suspension_study.study.sweep import SweepResult, SweepSpec, run_sweep
from suspension_study.study.tradeoff import TradeoffResult, TradeoffSpec, run_tradeoff
from suspension_study.study.tradeoff import write_results as _write_tradeoff
from suspension_study.study.tuning import SolverOptions, TuningConfig, tune_one
from suspension_study.study.tuning import load_tuning_config as _load_tuning_config

__all__ = list(API_NAMES)


@dataclass(frozen=True)
class RoadSpec:
    """A road to drive: type, settings and length.

    Attributes
    ----------
    name : str
        Road type of :data:`models.roads.ROADS` (``step``, ``sine``, ``bump``, ``iso8608``).
    duration : float
        Record length, s.
    settings : dict
        Road settings (SI units); missing ones take the road's defaults.
    """

    name: str = "step"
    duration: float = 5.0
    settings: dict[str, Any] = field(default_factory=dict)

    def build(self, dt: float) -> Road:
        """The sampled road at spacing ``dt`` (s)."""
        return build_road(self.name, self.duration, dt, dict(self.settings))


def settings(
    params: str | PlantParams = "paper",
    *,
    dt: float = 1e-3,
    n_sub: int = DEFAULT_SUBSTEPS,
    smooth: bool = True,
    jit: bool = False,
    gains: dict[str, dict[str, float]] | str | Path | None = None,
    sensors: str | Path | SensorSet = "ideal",
    noise_seed: int = 0,
) -> RunSettings:
    """Numerical settings of the runs.

    Parameters
    ----------
    params : str or PlantParams
        ``'paper'``, ``'alleyne1995'``, a TOML file of overrides, or parameters.
    dt : float
        Control period and output spacing, s.
    n_sub : int
        RK4 sub-steps per control period.
    smooth : bool
        Smooth valve terms (default) or exact ones.
    jit : bool
        Compile with the C compiler (worth it for long runs; default: CasADi's VM).
    gains : dict or path, optional
        Controller name -> gain name -> value, or a gains file (``study optimize``'s
        gains.toml, :func:`save_gains`); missing gains take the nominal values. A file tuned
        at another control period than ``dt`` is refused, as by ``--gains``.
    sensors : str, path or SensorSet
        Measurement model: ``'ideal'``, ``'default'``, a TOML file or a set
        (:mod:`models.sensors`, docs/MODEL.md sec. 9).
    noise_seed : int
        Seed of the sensor noise (the same for every controller).

    Returns
    -------
    RunSettings
    """
    p = params if isinstance(params, PlantParams) else _load_params(str(params))
    sens = _load_sensors(sensors)  # SensorError (a ValueError, one line) for bad input
    if isinstance(gains, (str, Path)):
        tuned_at = _files.gains_period(gains)
        if tuned_at is not None and abs(tuned_at - dt) > 1e-12:
            raise UserError(f"gains: {gains} was tuned at dt = {tuned_at:g} s, but dt is {dt:g} s")
        gains = _files.load_gains(gains)
    elif gains is not None and not isinstance(gains, dict):
        raise UserError(
            f"gains: must be a dict of controller -> gain -> value or a gains file path, got "
            f"{type(gains).__name__}"
        )
    return RunSettings(
        p,
        dt=dt,
        n_sub=n_sub,
        smooth=smooth,
        jit=jit,
        gains=dict(gains or {}),
        sensors=sens,
        noise_seed=int(noise_seed),
    )


# ------------------------------------------------------------------------------ files


def load_gains(path: str | Path) -> dict[str, dict[str, float]]:
    """The gains of a gains file, as ``study optimize`` writes it (``gains.toml``).

    Parameters
    ----------
    path : str or Path
        A gains TOML file: ``[meta]`` and one ``[<controller>.gains]`` table per controller.

    Returns
    -------
    dict
        Controller -> gain name -> value (controller units); ``settings(gains=...)`` takes it.

    Raises
    ------
    UserError
        Missing or broken file, a section that is not a registered controller, a value that
        is not a finite number.
    """
    return _files.load_gains(path)


def save_gains(
    path: str | Path,
    gains: dict[str, dict[str, float]],
    *,
    settings: RunSettings | None = None,
    overwrite: bool = False,
) -> Path:
    """Write gains as a gains file: every command reads it (``--gains``).

    ``study optimize --out`` of the same folder merges its sections into it.

    Parameters
    ----------
    path : str or Path
        The ``.toml`` file to write (refused when it exists, unless ``overwrite``).
    gains : dict
        Controller -> gain name -> value, e.g. ``ss.tune(...).gains`` under its name.
    settings : RunSettings, optional
        Its parameter set and ``dt`` go into ``[meta]`` (default: :func:`settings`'s).
    overwrite : bool
        Replace an existing file.

    Returns
    -------
    Path
        The file written.
    """
    s = _settings(settings)
    return _files.save_gains(path, gains, params=s.params, dt=s.dt, overwrite=overwrite)


def load_params(spec: str | Path) -> PlantParams:
    """A parameter set by name (``paper``, ``alleyne1995``) or from a ``--params`` TOML file.

    Parameters
    ----------
    spec : str or Path
        A set name or a file as ``study identify`` writes it (``base``, ``tyre``,
        ``[params]`` with ``i_max`` and ``rattle_space``, ``[provenance]``).

    Returns
    -------
    PlantParams
    """
    return _load_params(str(spec))


def save_params(params: PlantParams, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write a parameter set as a ``--params`` file (every value, the tyre law, provenance).

    Parameters
    ----------
    params : PlantParams
    path : str or Path
        The ``.toml`` file to write (refused when it exists, unless ``overwrite``).
    overwrite : bool

    Returns
    -------
    Path
        The file written; ``load_params`` of it gives the same values.
    """
    return _files.save_params(params, path, overwrite=overwrite)


def load_sensors(spec: str | Path) -> SensorSet:
    """A sensor set: ``ideal``, ``default`` or a ``--sensors`` TOML file.

    Parameters
    ----------
    spec : str or Path

    Returns
    -------
    SensorSet
    """
    return _load_sensors(spec)


def save_sensors(sensors: SensorSet, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write a sensor set as a ``--sensors`` file (one table per non-ideal signal).

    Parameters
    ----------
    sensors : SensorSet
    path : str or Path
        The ``.toml`` file to write (refused when it exists, unless ``overwrite``).
    overwrite : bool

    Returns
    -------
    Path
        The file written.
    """
    return _files.save_sensors(sensors, path, overwrite=overwrite)


def load_tuning_config(path: str | Path) -> TuningConfig:
    """A ``study optimize --config`` file (bounds, starts, tuned gains, scenarios, limits).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    TuningConfig
        What :func:`tune` takes as ``config``.
    """
    return _load_tuning_config(str(path))


def save_tuning_config(cfg: TuningConfig, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write a tuning configuration as a ``study optimize --config`` file.

    Parameters
    ----------
    cfg : TuningConfig
    path : str or Path
        The ``.toml`` file to write (refused when it exists, unless ``overwrite``).
    overwrite : bool

    Returns
    -------
    Path
        The file written.
    """
    return _files.save_tuning_config(cfg, path, overwrite=overwrite)


def _road(road: RoadSpec | Road | str, dt: float) -> Road:
    """The sampled road; a built :class:`Road` must be sampled at ``dt``."""
    if isinstance(road, Road):
        step = float(road.t[1] - road.t[0]) if road.t.size > 1 else dt
        if abs(step - dt) > 1e-9 * dt:
            raise UserError(f"road: sampled every {step:g} s, but the settings' dt is {dt:g} s")
        return road
    return (RoadSpec(road) if isinstance(road, str) else road).build(dt)


def _settings(s: RunSettings | None) -> RunSettings:
    return settings() if s is None else s


@dataclass(frozen=True, eq=False)
class Simulation:
    """One controller on one road.

    Attributes
    ----------
    controller : str
    road : Road
    result : SimResult
        Time series of every signal.
    metrics : dict
        Ride metrics and actuator use (units in :data:`models.metrics.METRIC_UNITS` and
        :data:`models.metrics.ACTUATOR_METRIC_UNITS`).
    """

    controller: str
    road: Road
    result: SimResult
    metrics: dict[str, float]

    def to_pandas(self) -> pd.DataFrame:
        """The time series: ``t`` (s) and every output signal (SI units)."""
        return self.result.to_pandas()


def simulate(
    controller: str = "passive",
    road: RoadSpec | Road | str = "step",
    *,
    settings: RunSettings | None = None,
) -> Simulation:
    """Simulate ``controller`` on ``road``.

    Parameters
    ----------
    controller : str
        A name of the controller registry (:func:`register_controller` adds one).
    road : RoadSpec, Road or str
        The road (a bare name: its defaults, 5 s; a built :class:`models.roads.Road` must
        be sampled at the settings' ``dt``).
    settings : RunSettings, optional
        From :func:`settings` (default: the paper's parameters, 1 ms, nominal gains).

    Returns
    -------
    Simulation

    Raises
    ------
    UserError
        Unknown controller, road or setting, bad gains.
    RunFailed
        The simulation diverged.
    """
    s = _settings(settings)
    r = _road(road, s.dt)
    res, metrics = run_controller(controller, r, s)
    return Simulation(controller, r, res, metrics)


@dataclass(frozen=True, eq=False)
class CompareResult:
    """Several controllers on the same road and plant.

    Attributes
    ----------
    runs : dict
        Controller name -> :class:`Simulation`.
    """

    runs: dict[str, Simulation]

    @property
    def metrics(self) -> dict[str, dict[str, float]]:
        """Controller -> metric -> value."""
        return {n: r.metrics for n, r in self.runs.items()}

    def to_pandas(self) -> pd.DataFrame:
        """One row per controller (index ``controller``), one column per metric."""
        return pd.DataFrame.from_dict(self.metrics, orient="index").rename_axis("controller")


def compare(
    controllers: Sequence[str] | None = None,
    road: RoadSpec | Road | str = "step",
    *,
    settings: RunSettings | None = None,
) -> CompareResult:
    """Run ``controllers`` on the same road and plant.

    Parameters
    ----------
    controllers : sequence of str, optional
        Names of the controller registry (default: every compared controller).
    road : RoadSpec, Road or str
        The road (as :func:`simulate`); built once, the same for every controller.
    settings : RunSettings, optional
        From :func:`settings`.

    Returns
    -------
    CompareResult
        ``to_pandas()``: one row per controller, metrics in SI units.

    Raises
    ------
    UserError, RunFailed
        As :func:`simulate`.
    """
    s = _settings(settings)
    r = _road(road, s.dt)
    names = list(registry.comparison_names() if controllers is None else controllers)
    return CompareResult({n: simulate(n, r, settings=s) for n in names})


#: The metrics :func:`sensor_parts` keeps of each run (comfort).
SENSOR_PART_METRICS: tuple[str, ...] = ("rms_body_acc", "iso2631_awk")


def sensor_parts(
    controllers: Sequence[str],
    road: RoadSpec | Road | str = "iso8608",
    *,
    settings: RunSettings | None = None,
) -> dict[str, dict[str, dict[str, float]]]:
    """What each kind of sensor error alone does to the comparison.

    The comparison runs once per part of the settings' sensor model (noise; scale and
    offset; filters; delays), with the same road, plant, gains and noise seed.

    Parameters
    ----------
    controllers : sequence of str
    road : RoadSpec, Road or str
    settings : RunSettings, optional
        Its ``sensors`` is the model taken apart (``ideal`` has no parts: empty result).

    Returns
    -------
    dict
        Part (:data:`models.sensors.SENSOR_PARTS`) -> controller -> the metrics of
        :data:`SENSOR_PART_METRICS` (SI units); parts the model does not have are left out.
    """
    from suspension_study.models.sensors import SENSOR_PARTS

    s = _settings(settings)
    r = _road(road, s.dt)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for part in SENSOR_PARTS:
        sens = s.sensors.part(part)
        if sens.ideal:
            continue
        only = replace(s, sensors=sens)
        res = compare(controllers, r, settings=only).metrics
        out[part] = {c: {k: float(m[k]) for k in SENSOR_PART_METRICS} for c, m in res.items()}
    return out


@dataclass(frozen=True, eq=False)
class TuneResult:
    """A tuned controller.

    Attributes
    ----------
    result : TuningResult
        Status, costs (1.0 = passive), gains before and after, constraints, history.
    per_scenario : dict
        Scenario -> metrics of passive, before and after tuning.
    stability : dict
        Linearised-loop stability and margins of the tuned loop.
    """

    result: TuningResult
    per_scenario: dict[str, Any]
    stability: dict[str, Any]

    @property
    def gains(self) -> dict[str, float]:
        """The tuned gains (controller units)."""
        return dict(self.result.gains)

    def to_pandas(self) -> pd.DataFrame:
        """The optimizer's iteration history (``start``, ``iter``, ``objective``, ...)."""
        return pd.DataFrame(self.result.history)


def tune(
    controller: str,
    *,
    scenarios: Sequence[str] | None = None,
    duration: float | None = None,
    cost: str | None = None,
    config: str | Path | TuningConfig | None = None,
    options: SolverOptions | None = None,
    settings: RunSettings | None = None,
) -> TuneResult:
    """Tune the gains of ``controller`` (prints a line per controller; Ipopt's unless quiet).

    Parameters
    ----------
    controller : str
        A tunable controller of the registry.
    scenarios : sequence of str, optional
        Names of :data:`study.scenarios.SCENARIOS` (equal weights; default: the config's,
        else ``study run``'s scenarios).
    duration : float, optional
        Length of each scenario, s (default: the config's, else 5 s).
    cost : str, optional
        A name of :data:`optimizers.costs.COSTS` (default: the config's, else
        ``rms_body_acc``).
    config : path or TuningConfig, optional
        A ``study optimize --config`` file (bounds, starts, tuned gains, scenarios,
        ``[limits]``) or its :class:`TuningConfig`; the arguments above override it, as
        the options of ``study optimize`` do.
    options : SolverOptions, optional
        Method, iterations, starts, robust and Pareto options (default: Ipopt, 60
        iterations, quiet).
    settings : RunSettings, optional

    Returns
    -------
    TuneResult
        ``gains``, the optimizer's result (cost 1.0 = passive) and the tuned loop's stability.

    Raises
    ------
    UserError
        A problem that cannot be posed.
    """
    s = _settings(settings)
    if config is None:
        cfg = TuningConfig()
    elif isinstance(config, TuningConfig):
        cfg = config
    else:
        cfg = _load_tuning_config(str(config))
    changes: dict[str, Any] = {}
    if scenarios is not None:
        changes["scenarios"] = tuning_scenarios(tuple(scenarios))
    if duration is not None:
        changes["duration"] = duration
    if cost is not None:
        changes["cost"] = cost
    cfg = replace(cfg, **changes)
    res, per_scenario, stability = tune_one(
        controller, s, cfg, options or SolverOptions(quiet=True)
    )
    stability.pop("_extra", None)
    return TuneResult(res, per_scenario, stability)


def optimize(
    spec: OptimizeSpec,
    out: str | Path,
    *,
    on_start: Callable[[], None] | None = None,
    on_result: Callable[[str, TuningResult, dict[str, Any]], None] | None = None,
) -> OptimizeRun:
    """Tune several controllers and write ``study optimize``'s folder into ``out``.

    The folder holds ``gains.toml`` (merged with its earlier sections), ``sections.json``,
    ``result.json``, ``history.csv``, ``convergence.png``, with ``--pareto`` ``pareto.csv`` and
    ``pareto.png``, and ``manifest.json``; a run in which a controller failed leaves an
    earlier run's files as they were and writes its record to ``out/failed/``.

    Parameters
    ----------
    spec : OptimizeSpec
        Controllers, settings, tuning config, solver options, workers.
    out : path
        Output folder: new, or one of ``study optimize``'s.
    on_start : callable, optional
        Called once the folder is claimed, before the first tuning.
    on_result : callable, optional
        ``on_result(name, result, stability)`` as each controller's tuning ends.

    Returns
    -------
    OptimizeRun
        Results, per-scenario metrics, stability; ``failed``; ``to_pandas()`` gives one row
        per controller.

    Raises
    ------
    UserError
        The folder is not the tool's or holds gains of another parameter set (without
        ``spec.force``), or a problem that cannot be posed.
    """
    return run_optimize(spec, out, on_start=on_start, on_result=on_result, draw=_tuning_figures)


def _tuning_figures(run: OptimizeRun, out: Any) -> None:
    """pareto.png (with a Pareto sweep) and convergence.png of an optimize run."""
    from suspension_study.reports.figures import save
    from suspension_study.reports.tuning_figures import convergence_figure, travel_front_figure

    pareto = run.pareto()
    if not pareto.empty:
        save(travel_front_figure(pareto), out.path("pareto.png"))
    history = run.history()
    if not history.empty:
        save(convergence_figure(history, run.reported_iterations()), out.path("convergence.png"))


@dataclass(frozen=True, eq=False)
class Linearisation:
    """The closed loop linearised at rest.

    Attributes
    ----------
    model : LinearModel
        Discrete state space from the road displacement to the outputs.
    stability : dict
        ``stable``, ``max_abs_pole``, gain/phase/disk margins of the force and outer loops.
    """

    model: LinearModel
    stability: dict[str, Any]

    def to_pandas(self) -> pd.DataFrame:
        """The poles with natural frequency (Hz) and damping ratio."""
        return eigen_table(self.model)


def linearise(controller: str, *, settings: RunSettings | None = None) -> Linearisation:
    """Linearise the closed loop of ``controller`` at rest (learning states frozen).

    Parameters
    ----------
    controller : str
        A name of the controller registry.
    settings : RunSettings, optional
        Plant, control period and gains (from :func:`settings`).

    Returns
    -------
    Linearisation
        The discrete model (road displacement in m to the outputs) and its stability.

    Raises
    ------
    ControllerError
        Unknown controller or bad gains.
    """
    s = _settings(settings)
    loop = make_loop(controller, s.params, s.dt, s.n_sub, s.smooth, sensors=s.sensors)
    gains = s.gains.get(controller)
    model = _linearise_loop(loop, s.params, gains)
    no_bias = {n: 0.0 for n in loop.sensors.param_names if n.endswith(".bias")}
    stability = _stability_summary(loop, s.params.to_vector(), loop.gain_vector(gains, no_bias))
    return Linearisation(model, stability)


def montecarlo(
    n: int,
    out: str | Path,
    *,
    controllers: Sequence[str] | None = None,
    scenarios: Sequence[str] = DEFAULT_SCENARIOS,
    duration: float = 5.0,
    scatter: Scatter | str | None = None,
    sampler: str = "random",
    seed: int = 0,
    chunk_size: int | None = None,
    workers: int | None = 1,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = False,
    force: bool = False,
    arguments: dict[str, Any] | None = None,
    settings: RunSettings | None = None,
    scheduler_timeout: float = SCHEDULER_TIMEOUT,
) -> MonteCarloResult:
    """A Monte Carlo robustness run into the folder ``out``.

    Parameters
    ----------
    n : int
        Samples (saltelli: the base sample, a power of two).
    out : path
        Output folder (samples.parquet, summary.json, ...; see ``study montecarlo --help``).
    controllers : sequence of str, optional
        Default: every compared controller.
    scenarios : sequence of str
        Names of :data:`study.scenarios.SCENARIOS`.
    duration : float
        Length of each run, s.
    scatter : Scatter or str, optional
        A scatter, a scatter TOML file, or None for the passenger-car default.
    sampler : {'random', 'lhs', 'sobol', 'saltelli'}
    seed : int
    chunk_size : int, optional
        Samples per chunk (default clip(n/64, 4, 64)).
    workers : int or None
        Local processes (1: this process; None: every core).
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://host:8786``) to run the chunks on.
    resume : bool
        Finish an interrupted run in ``out``.
    progress : bool
        Show the progress bar on stderr.
    force : bool
        ``out`` may hold another command's run (the files that run wrote are replaced) or
        files this tool did not write (kept).
    arguments : dict, optional
        The command-line arguments recorded in the manifest.
    settings : RunSettings, optional
    scheduler_timeout : float
        Longest wait on the scheduler, s: connecting, its handshake, a worker to join, the
        client's shutdown.

    Returns
    -------
    MonteCarloResult
        ``to_pandas()`` gives the samples (one row per sample, controller and scenario).

    Raises
    ------
    UserError
        A bad scatter, sampler, sample size or seed.
    RunFailed
        A chunk could not be evaluated at all.
    """
    s = _settings(settings)
    sc = scatter if isinstance(scatter, Scatter) else load_scatter(scatter, s.params, s.sensors)
    spec = MonteCarloSpec(
        n=n,
        scatter=sc,
        settings=s,
        sampler=sampler,
        seed=seed,
        controllers=tuple(registry.compared_names() if controllers is None else controllers),
        scenarios=tuple(scenarios),
        duration=duration,
        chunk_size=chunk_size,
    )
    check_sample_size(spec.n, spec.sampler)
    from suspension_study.reports.mc_figures import save_run_figures

    return run_montecarlo(
        spec,
        out,
        workers=workers,
        scheduler=scheduler,
        scheduler_timeout=scheduler_timeout,
        resume=resume,
        progress=progress,
        arguments=arguments,
        force=force,
        draw=save_run_figures,
    )


def linear_analysis(spec: LinearSpec, *, settings: RunSettings | None = None) -> LinearStudy:
    """Poles, margins and frequency responses of the controllers of ``spec``.

    What ``study linear`` writes: each loop linearised at its operating point (rest, or the
    learning state at the end of a road), its poles, the gain/phase/disk margins of the
    force loop (broken at the valve current) and the outer loop (broken at the force
    command), and the road-to-output responses on ``spec.freq_hz``.

    Parameters
    ----------
    spec : LinearSpec
        Controllers, operating point, paths and frequencies (Hz; build them with
        :func:`study.linear_analysis.frequency_grid`, which checks Nyquist).
    settings : RunSettings, optional

    Returns
    -------
    LinearStudy
        ``.analyses`` per controller, ``.poles``, ``.bode``, ``.margins_document()``;
        ``to_pandas()`` gives the poles.

    Raises
    ------
    UserError
        Unknown controller or gain, an operating point that is not an equilibrium.
    RunFailed
        The simulation to an end-of-road operating point diverged.
    """
    return run_linear(spec, _settings(settings))


def export(
    spec: ExportSpec,
    out: str | Path,
    *,
    settings: RunSettings | None = None,
    force: bool = False,
    arguments: dict[str, Any] | None = None,
) -> ExportResult:
    """Export one controller step as standalone C code into ``out``, checked and timed.

    Parameters
    ----------
    spec : ExportSpec
        Controller, recorded run length, compile/compare/timing options.
    out : path
        Output folder, new or empty (``force``: write into a non-empty one).
    settings : RunSettings, optional
        Plant, period and gains baked into the code.
    force : bool
        Write into a non-empty folder.
    arguments : dict, optional
        The command-line arguments recorded in the manifest.

    Returns
    -------
    ExportResult
        ``.stem``, ``.check`` (C against CasADi), ``.cost``; ``to_pandas()`` gives the cost
        table (operations, ns per step).

    Raises
    ------
    UserError
        Unknown controller, gains file without its table, ``out`` not empty.
    RunFailed
        The recorded run diverged, the C did not compile or run, or its outputs differ.
    """
    return export_controller(spec, out, _settings(settings), force=force, arguments=arguments)


def sweep(spec: SweepSpec, *, settings: RunSettings | None = None) -> SweepResult:
    """Vary one plant parameter (or ``i_max``) and run the controllers at each value.

    Parameters
    ----------
    spec : SweepSpec
        Parameter, values (SI units), controllers and road.
    settings : RunSettings, optional
        The base parameters (one of them replaced by each value) and numerics.

    Returns
    -------
    SweepResult
        ``to_pandas()``: long table (param, value, controller, status, metric, result,
        pct_vs_passive); diverged runs have status ``diverged`` and NaN results.

    Raises
    ------
    UserError
        A bad road or a value the parameter cannot take.
    """
    return run_sweep(spec, _settings(settings))


def force_tracking(
    spec: ForceTrackingSpec | None = None, *, settings: RunSettings | None = None
) -> ForceTracking:
    """The PI force loop on sine, square and sawtooth force commands (paper Fig. 8).

    Parameters
    ----------
    spec : ForceTrackingSpec, optional
        Amplitude (N), frequency (Hz), duration and settling time (s); default 1 kN, 1 Hz,
        3 s, 1 s.
    settings : RunSettings, optional

    Returns
    -------
    ForceTracking
        ``.runs`` per signal, ``.metrics``, ``.gains``; ``to_pandas()``: one row per signal
        (rms_error N, rms_error_rel, peak_error N, lag s, max_valve_current A).

    Raises
    ------
    UserError, RunFailed
        As :func:`simulate`.
    """
    return _force_tracking.force_tracking(spec or ForceTrackingSpec(), _settings(settings))


def identification_problem(
    spec: IdentifySpec, *, settings: RunSettings | None = None
) -> Identification:
    """Load the record of ``spec``, pose the fit and find its flat directions (no solve).

    Parameters
    ----------
    spec : IdentifySpec
        Record file, fitted parameters, signals, weights, validation share, segments.
    settings : RunSettings, optional
        Start parameters (and the fixed ones), ``dt`` (must be the record's spacing),
        sub-steps.

    Returns
    -------
    Identification
        ``.problem`` and ``.flat`` (warnings); pass it to :func:`identify`.

    Raises
    ------
    UserError
        A record that cannot be read, a ``dt`` that is not its spacing, a bad problem.
    """
    return _identification.identification_problem(spec, _settings(settings))


def identify(
    posed: Identification | IdentifySpec,
    spec: IdentifySpec | None = None,
    *,
    settings: RunSettings | None = None,
    print_level: int = 0,
) -> Identification:
    """Fit plant parameters to a measured record (open loop, Ipopt, multiple shooting).

    Parameters
    ----------
    posed : Identification or IdentifySpec
        A problem from :func:`identification_problem`, or a spec to pose first.
    spec : IdentifySpec, optional
        The solver options (iterations, time limit) when ``posed`` is a posed problem.
    settings : RunSettings, optional
    print_level : int
        Ipopt's print level (0: quiet).

    Returns
    -------
    Identification
        ``.fitted`` (estimates with 95 % intervals, NRMSE on the fitted and held-out
        parts, the fitted time series); ``to_pandas()`` gives the estimates.

    Raises
    ------
    UserError
        A problem that cannot be posed.
    RunFailed
        Ipopt did not converge.
    """
    s = _settings(settings)
    if isinstance(posed, IdentifySpec):
        spec, posed = posed, _identification.identification_problem(posed, s)
    if spec is None:
        raise UserError("spec: identify(posed, spec) needs the IdentifySpec of the posed problem")
    return _identification.run_identification(posed, spec, s, print_level=print_level)


def report(source: str | Path, out: str | Path | None = None, pdf: bool = False) -> list[Path]:
    """Build report.html (and report.pdf with ``pdf``) from the results in ``source``.

    Parameters
    ----------
    source : path
        The folder of ``study run``, or any folder whose subfolders hold results.
    out : path, optional
        Report folder (default ``<source>/report``).
    pdf : bool
        Also write report.pdf (needs WeasyPrint and Pango).

    Returns
    -------
    list of Path
        The files written (default folder ``<source>/report``).

    Raises
    ------
    UserError
        ``source`` has no results or mixes parameter sets.
    RunFailed
        ``pdf`` without WeasyPrint/Pango.
    """
    return build_report(source, out, pdf=pdf)


def tradeoff(
    spec: TradeoffSpec,
    out: str | Path,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    log: Any = None,
    force: bool = False,
) -> TradeoffResult:
    """Trace the comfort fronts of ``spec`` (:mod:`study.tradeoff`) in the folder ``out``.

    Parameters
    ----------
    spec : TradeoffSpec
        Controllers, fronts, points per front, cost, limits, settings.
    out : path
        Working folder (``run.json``, ``points/``); :func:`write_tradeoff` adds the results.
    workers : int
        Local worker processes (1: this process).
    scheduler : str, optional
        Dask scheduler address to run the points on.
    resume : bool
        Finish the run stored in ``out``.
    log : callable, optional
        Receives one line per finished point.
    force : bool
        ``out`` may hold another run of this tool (its files are replaced).

    Returns
    -------
    TradeoffResult
        Every point; ``.to_pandas()`` is the table of ``fronts.parquet``.
    """
    return run_tradeoff(
        spec, out, workers=workers, scheduler=scheduler, resume=resume, log=log, force=force
    )


def write_tradeoff(result: TradeoffResult, out: str | Path) -> pd.DataFrame:
    """Write the files of a trade-off run into ``out``.

    Parameters
    ----------
    result : TradeoffResult
        From :func:`tradeoff`.
    out : path
        The run's folder.

    Returns
    -------
    pandas.DataFrame
        The table of ``fronts.parquet`` (:data:`study.tradeoff.COLUMNS`); ``ablation.csv``,
        ``intervals.csv`` and ``fronts.json`` are written beside it.
    """
    return _write_tradeoff(result, out)
