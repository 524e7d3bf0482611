"""The run of ``study optimize`` as a library: tune several controllers and write the record.

:func:`run_optimize` takes a plain-data :class:`OptimizeSpec`, tunes its controllers
(:func:`study.tuning.tune_many`) and writes the folder the report reads: ``result.json``,
``history.csv``, ``pareto.csv``, ``manifest.json``, ``gains.toml`` merged with the folder's
earlier sections and ``sections.json`` (the run and result of every section). A run in which
a controller failed never replaces an earlier run's files: its record goes to ``failed/``.
The command-line shell (:mod:`study.cli.cmd_optimize`) parses, calls this and prints.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import tomli_w

from suspension_study.optimizers.result import TuningResult
from suspension_study.study.infra import gainsfile
from suspension_study.study.infra.output import OutputDir, versions, write_json
from suspension_study.study.runs import RunSettings
from suspension_study.study.tuning import SolverOptions, TuningConfig, tune_many

#: Where a failed run's record goes, so that it never replaces the folder's earlier files.
FAILED_FOLDER = "failed"

#: Files of an earlier run that a failed run must not replace.
EARLIER_RESULTS = ("gains.toml", "result.json", "history.csv", "manifest.json", "convergence.png")

#: Columns of ``history.csv`` (one row per Ipopt iteration of every start of every controller).
HISTORY_COLUMNS = (
    "controller",
    "start",
    "iter",
    "objective",
    "inf_pr",
    "inf_du",
    "wall_s",
    "violation",
)


@dataclass(frozen=True)
class OptimizeSpec:
    """What a ``study optimize`` run tunes and how.

    Attributes
    ----------
    names : tuple of str
        Tunable controllers of the registry, in the order of the report.
    settings : RunSettings
        Plant parameters, dt, sensors.
    config : TuningConfig
        Cost, scenarios, duration, limits, bounds and starts.
    options : SolverOptions
        Method, iterations, starts, robust and Pareto options.
    workers : int
        Tunings run side by side in separate processes.
    command : str, optional
        The command line, recorded in ``sections.json``.
    force : bool
        Replace another command's run or a ``gains.toml`` of another parameter set or dt.
    arguments : dict
        The command's arguments as recorded in ``manifest.json``.
    """

    names: tuple[str, ...]
    settings: RunSettings
    config: TuningConfig
    options: SolverOptions
    workers: int = 1
    command: str | None = None
    force: bool = False
    arguments: dict[str, Any] = field(default_factory=dict)


@dataclass
class OptimizeRun:
    """The outcome of :func:`run_optimize`.

    Attributes
    ----------
    results : dict
        Controller -> :class:`TuningResult`, in the spec's order.
    metrics : dict
        Controller -> scenario -> metrics of passive, before and after tuning (or ``error``).
    stability : dict
        Controller -> linearised-loop stability and margins of the tuned loop.
    extras : dict
        Controller -> robust and Pareto records of its tuning.
    sections : dict
        The ``gains.toml`` sections this run wrote (its successful controllers).
    kept, dropped : list of str
        Earlier sections of ``gains.toml`` kept beside this run's, and those ``force``
        dropped (tuned for another parameter set or dt).
    set_aside : bool
        A controller failed and the folder held an earlier run: this run's record is in
        ``failed/`` and the folder's files are unchanged.
    """

    results: dict[str, TuningResult]
    metrics: dict[str, Any]
    stability: dict[str, Any]
    extras: dict[str, Any]
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)
    kept: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    set_aside: bool = False

    @property
    def failed(self) -> list[str]:
        """The controllers whose tuning failed."""
        return [n for n, r in self.results.items() if not r.success]

    def history(self) -> pd.DataFrame:
        """Every Ipopt iteration (``history.csv``'s columns)."""
        rows = [{"controller": n, **h} for n, r in self.results.items() for h in r.history]
        return pd.DataFrame(rows, columns=list(HISTORY_COLUMNS))

    def pareto(self) -> pd.DataFrame:
        """The ``--pareto`` sweep's points (``pareto.csv``; empty without the option)."""
        points = [p for n in self.results for p in self.extras[n].get("pareto", [])]
        return pd.DataFrame([{k: v for k, v in p.items() if k != "gains"} for p in points])

    def reported_iterations(self) -> dict[str, tuple[int, int]]:
        """Controller -> (start, iteration) of the reported design, for the convergence plot."""
        return {
            n: (run["start"], run["picked_iter"])
            for n, r in self.results.items()
            for run in r.starts
            if "picked_iter" in run and r.z == run["z"]
        }

    def to_pandas(self) -> pd.DataFrame:
        """One row per controller.

        Columns: status, iterations, wall_s (s), cost_initial and cost_final (1 = passive),
        feasible_initial (the start met the limits), success and margins (the verdict).
        """
        return pd.DataFrame(
            [
                {
                    "controller": n,
                    "status": r.status,
                    "iterations": r.iterations,
                    "wall_s": r.wall_s,
                    "cost_initial": r.cost_initial,
                    "cost_final": r.cost_final,
                    "feasible_initial": r.feasible_initial,
                    "success": r.success,
                    "margins": self.stability[n].get("verdict"),
                }
                for n, r in self.results.items()
            ]
        )


def gains_sections(results: dict[str, TuningResult], extra: dict) -> dict[str, dict[str, Any]]:
    """The gains.toml sections of the successful results."""
    out = {}
    for name, r in results.items():
        if not r.success:
            continue
        out[name] = {
            "status": r.status,
            "success": r.success,
            "converged": r.converged,
            "cost_initial": r.cost_initial,
            "cost_final": r.cost_final,
            "iterations": r.iterations,
            "wall_s": round(r.wall_s, 3),
            "tuned": list(r.decisions),
            "gains": r.gains,
            "normalised": dict(zip(r.decisions, r.z, strict=True)),
            **extra.get(name, {}),
        }
    return out


def gains_meta(settings: RunSettings, cfg: TuningConfig) -> dict[str, Any]:
    """The ``[meta]`` table of gains.toml: what the gains were tuned for, and when."""
    return {
        "params": settings.params.name,
        "params_values": settings.params.as_dict(),
        "dt": settings.dt,
        "written": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "cost": cfg.cost,
        "scenarios": [s["name"] for s in cfg.scenarios],
        "duration_s": cfg.duration,
        "versions": versions(),
    }


def dump_toml(doc: dict[str, Any], path: Path) -> None:
    """Write ``doc`` as TOML."""
    with path.open("wb") as fh:
        tomli_w.dump(doc, fh)


def _section_records(
    sections: dict[str, dict[str, Any]], meta: dict[str, Any], spec: OptimizeSpec
) -> dict[str, dict[str, Any]]:
    """sections.json entries of the sections this run writes: the run and its result."""
    cfg = spec.config
    run = {
        "command": spec.command,
        "written": meta["written"],
        "params": meta["params"],
        "dt": meta["dt"],
        "cost": cfg.cost,
        "scenarios": meta["scenarios"],
        "duration_s": cfg.duration,
        "limits": dict(cfg.limits.__dict__),
        "method": spec.options.method,
        "max_iter": spec.options.max_iter,
        "versions": meta["versions"],
    }
    keys = ("status", "success", "converged", "cost_initial", "cost_final", "iterations")
    return {
        name: {"run": run, "result": {k: sec.get(k) for k in keys}}
        for name, sec in sections.items()
    }


def _gains_extra(run: OptimizeRun) -> dict[str, dict[str, Any]]:
    """What gains.toml records beside each section's gains: stability and robust design."""
    extra = {
        n: {"linear_stable": st.get("stable")}
        for n, st in run.stability.items()
        if st.get("stable") is not None
    }
    for n, ex in run.extras.items():
        if "robust" in ex:
            extra.setdefault(n, {})["design"] = f"robust over {ex['robust']['k']} sets"
    return extra


def _result_doc(run: OptimizeRun, settings: RunSettings, cfg: TuningConfig) -> dict[str, Any]:
    """``result.json``: the parameter set, the tuning set-up and every controller's record."""
    return {
        "params": settings.params.name,
        "params_values": {
            **settings.params.as_dict(),
            **settings.params.limits(),
            "tyre": settings.params.tyre,
        },
        "rattle_space_source": settings.params.provenance.get("rattle_space", ""),
        "config": {
            "cost": cfg.cost,
            "duration": cfg.duration,
            "scenarios": list(cfg.scenarios),
            "limits": cfg.limits.describe(),
        },
        "controllers": {
            n: {
                **r.to_dict(),
                "history": None,
                "metrics": run.metrics[n],
                "stability": run.stability[n],
                **run.extras[n],
            }
            for n, r in run.results.items()
        },
    }


def _tune(spec: OptimizeSpec, out: OutputDir, on_result: Callable | None) -> OptimizeRun:
    """Tune every controller of ``spec`` (Ipopt's logs in ``out``), in the spec's order."""
    found: dict[str, tuple] = {}
    for name, r, m, st in tune_many(
        list(spec.names), spec.settings, spec.config, spec.options, out.path("."), spec.workers
    ):
        found[name] = (r, m, st)
        if on_result is not None:
            on_result(name, r, st)
    # the report order is the spec's, whatever order the workers finished in
    stability = {n: found[n][2] for n in spec.names}
    return OptimizeRun(
        results={n: found[n][0] for n in spec.names},
        metrics={n: found[n][1] for n in spec.names},
        stability=stability,
        extras={n: stability[n].pop("_extra", {}) for n in spec.names},
    )


def _write_gains(
    run: OptimizeRun,
    spec: OptimizeSpec,
    target: Path,
    out: OutputDir,
    lock: gainsfile.FolderLock,
    ident: dict[str, Any],
) -> None:
    """gains.toml and sections.json: merged with the folder's, or in failed/ beside its."""
    run.sections = gains_sections(run.results, _gains_extra(run))
    meta = gains_meta(spec.settings, spec.config)
    run.set_aside = bool(run.failed) and any((target / f).exists() for f in EARLIER_RESULTS)
    if run.set_aside:
        # the folder's earlier files stay as they were; this run's record, with the
        # gains of the controllers that did succeed, goes to failed/
        out.publish_under(FAILED_FOLDER)
        if run.sections:
            dump_toml({"meta": meta, **run.sections}, out.path(gainsfile.GAINS_NAME))
            write_json(
                out.path(gainsfile.SECTIONS_NAME), _section_records(run.sections, meta, spec)
            )
    elif run.sections:
        lock.acquire()  # held until the folder is in place (released after the with)
        existing = gainsfile.read_gains_doc(target / gainsfile.GAINS_NAME)
        doc, run.kept, run.dropped = gainsfile.merge(
            existing, run.sections, meta, ident, spec.force
        )
        dump_toml(doc, out.path(gainsfile.GAINS_NAME))
        records = gainsfile.merge_records(
            gainsfile.read_records(target / gainsfile.SECTIONS_NAME),
            doc,
            _section_records(run.sections, meta, spec),
        )
        write_json(out.path(gainsfile.SECTIONS_NAME), records)


def run_optimize(
    spec: OptimizeSpec,
    target: str | Path,
    *,
    on_start: Callable[[], None] | None = None,
    on_result: Callable[[str, TuningResult, dict[str, Any]], None] | None = None,
    draw: Callable[[OptimizeRun, OutputDir], None] | None = None,
) -> OptimizeRun:
    """Tune the controllers of ``spec`` and write the run's record into ``target``.

    Parameters
    ----------
    spec : OptimizeSpec
        What to tune and how.
    target : path
        The output folder (checked by :class:`study.infra.output.OutputDir` before any tuning).
    on_start : callable, optional
        Called once the folder is claimed, before the first tuning.
    on_result : callable, optional
        ``on_result(name, result, stability)`` as each controller's tuning ends.
    draw : callable, optional
        ``draw(run, out)`` writes the run's figures into the staged folder before it is
        published (the shell draws ``pareto.png`` and ``convergence.png``).

    Returns
    -------
    OptimizeRun
        Results, metrics, stability, the gains sections written and where.

    Raises
    ------
    UserError
        The folder cannot be written (another run's, or gains of another parameter set).
    """
    target = Path(target)
    settings = spec.settings
    ident = gainsfile.identity(settings.params.name, settings.params.as_dict(), settings.dt)
    out_dir = OutputDir(target, command="optimize", force=spec.force)
    gainsfile.check_compatible(target / gainsfile.GAINS_NAME, ident, spec.force)
    with gainsfile.FolderLock(target.parent.resolve()) as lock, out_dir as out:
        if on_start is not None:
            on_start()
        run = _tune(spec, out, on_result)
        pareto = run.pareto()
        if not pareto.empty:
            pareto.to_csv(out.path("pareto.csv"), index=False)
        run.history().to_csv(out.path("history.csv"), index=False)
        if draw is not None:
            draw(run, out)
        write_json(out.path("result.json"), _result_doc(run, settings, spec.config))
        write_json(
            out.path("manifest.json"),
            out.manifest("optimize", spec.arguments, settings=settings.describe()),
        )
        _write_gains(run, spec, target, out, lock, ident)
    return run
