"""A whole Monte Carlo run: spec to chunks to samples.parquet, summaries and figures."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import pandas as pd

from suspension_study.models.metrics import METRIC_DESCRIPTIONS, POWER_METRIC_DESCRIPTIONS
from suspension_study.models.parameters import PARAM_UNITS
from suspension_study.models.sensors import SensorError, param_unit
from suspension_study.study.errors import UserError
from suspension_study.study.infra.output import OutputDir, write_json
from suspension_study.study.infra.tables import format_table
from suspension_study.study.montecarlo.backends import (
    SCHEDULER_TIMEOUT,
    Progress,
    _run_dask,
    _run_processes,
    _run_serial,
    close_client,
    connect_scheduler,
)
from suspension_study.study.montecarlo.evaluation import (
    ChunkTask,
    build_jobs,
    build_payload,
    make_tasks,
    run_identity,
)
from suspension_study.study.montecarlo.sampling import (
    draw_samples,
)
from suspension_study.study.montecarlo.spec import (
    METRIC_NAMES,
    UNITS,
    MonteCarloSpec,
    identity_hash,
)
from suspension_study.study.montecarlo.statistics import (
    convergence_table,
    sensitivity_table,
    summarise,
    summary_rows,
)
from suspension_study.study.montecarlo.storage import (
    _check_complete,
    combine_chunks,
    pending_chunks,
    prepare_out,
    write_chunk,
)


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """A finished Monte Carlo run.

    Attributes
    ----------
    out : Path
    samples : pandas.DataFrame
        The rows of ``samples.parquet``.
    summary : dict
        The content of ``summary.json``.
    sensitivity : pandas.DataFrame
    convergence : pandas.DataFrame
    n_points : int
    chunks_total, chunks_resumed : int
    timings : dict
        Wall times in s: ``setup``, ``evaluation``, ``summary``, ``total``.
    """

    out: Path
    samples: pd.DataFrame
    summary: dict[str, Any]
    sensitivity: pd.DataFrame
    convergence: pd.DataFrame
    n_points: int
    chunks_total: int
    chunks_resumed: int
    timings: dict[str, float] = field(default_factory=dict)

    def to_pandas(self) -> pd.DataFrame:
        """The samples: one row per sample, controller and scenario (``columns.json``)."""
        return self.samples


def run_montecarlo(
    spec: MonteCarloSpec,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    scheduler_timeout: float = SCHEDULER_TIMEOUT,
    resume: bool = False,
    progress: bool = True,
    log: TextIO | None = None,
    arguments: dict[str, Any] | None = None,
    force: bool = False,
    draw: Callable[[pd.DataFrame, Callable[[str], Path]], None] | None = None,
) -> MonteCarloResult:
    """Run (or finish) a Monte Carlo study and write its outputs into ``out``.

    Parameters
    ----------
    spec : MonteCarloSpec
    out : path
        Output folder (``run.json``, ``chunks/``, then the results).
    workers : int or None
        Local worker processes (default ``os.cpu_count()``; 1 runs in this process).
        Ignored with ``scheduler``.
    scheduler : str or None
        Address of a Dask scheduler (``tcp://host:8786``) to run the chunks on.
    scheduler_timeout : float
        Longest wait on the scheduler, s (connecting, its handshake, a worker to join, the
        client's shutdown); a wait that runs out is one line naming the address.
    resume : bool
        Finish the run stored in ``out`` (same arguments required).
    progress : bool
        Show the progress bar on stderr.
    log : text stream or None
        Where the header line goes (default stdout).
    arguments : dict or None
        Command-line arguments for the manifest.
    force : bool
        ``out`` may hold another command's run: it is replaced (by default refused).
    draw : callable, optional
        ``draw(samples, path_of)`` writes the run's figures (the API passes
        :func:`reports.mc_figures.save_run_figures`); ``path_of(name)`` is where file
        ``name`` goes in the staged folder.

    Raises
    ------
    UserError
        Bad input (exit 2). ``RunFailed`` when a chunk cannot be evaluated at all.
    """
    t_start = time.monotonic()
    log = log or sys.stdout
    out = Path(out)
    _check_inputs(spec, workers, scheduler, scheduler_timeout)
    samples = draw_samples(spec.scatter, spec.n, spec.sampler, spec.seed)
    jobs = build_jobs(spec)
    identity = run_identity(spec, samples, jobs)
    key = identity_hash(identity)
    prepare_out(out, identity, resume, force=force)
    chunk_size = identity["chunk_size"]
    tasks = make_tasks(samples, chunk_size)
    n_c, n_s = len(spec.controllers), len(spec.scenarios)
    pending = pending_chunks(out, tasks, n_c * n_s)
    resumed = len(tasks) - len(pending)
    n_workers = workers or os.cpu_count() or 1
    where = (
        f"Dask scheduler {scheduler}"
        if scheduler
        else f"{min(n_workers, max(len(pending), 1))} local worker process(es)"
    )
    log.write(
        f"montecarlo: {samples.n_points} samples ({spec.sampler}, seed {spec.seed}, "
        f"{spec.scatter.dimension} scattered) x {n_c} controllers x {n_s} scenarios of "
        f"{spec.duration:g} s = {samples.n_points * n_c * n_s} runs; chunks of {chunk_size}"
        + (f", {resumed} of {len(tasks)} chunks already done" if resume else "")
        + f"; {where}\n"
    )
    log.flush()
    bar = Progress(
        samples.n_points,
        sum(t.size for t in tasks) - sum(t.size for t in pending),
        enabled=progress,
    )
    execution = (scheduler, scheduler_timeout, n_workers)
    t_setup = _evaluate(spec, out, samples, jobs, key, chunk_size, pending, execution, bar)
    t_eval = time.monotonic()
    data = combine_chunks(out, tasks, n_c * n_s)
    _check_complete(data, samples.n_points, spec)
    summary = summarise(data, spec.scatter.limits, spec.seed, spec)
    convergence = convergence_table(data)
    summary["convergence"] = convergence.to_dict(orient="records")
    sensitivity = sensitivity_table(data, samples, spec)
    timings = {
        "setup": round(t_setup - t_start, 3),
        "evaluation": round(t_eval - t_setup, 3),
        "summary": round(time.monotonic() - t_eval, 3),
    }
    evaluated = sum(t.size for t in pending)
    manifest = {
        "run_hash": key,
        "identity": identity,
        "n_points": samples.n_points,
        "chunks": {"total": len(tasks), "resumed": resumed, "computed": len(pending)},
        "execution": {
            "scheduler": scheduler,
            "workers": None if scheduler else min(n_workers, max(len(pending), 1)),
            "samples_evaluated": evaluated,
            "samples_per_s": round(evaluated / timings["evaluation"], 3)
            if evaluated and timings["evaluation"] > 0
            else None,
        },
    }
    tables = (data, summary, sensitivity, convergence)
    _write_results(out, spec, samples, tables, manifest, timings, t_start, arguments, draw)
    return MonteCarloResult(
        out=out,
        samples=data,
        summary=summary,
        sensitivity=sensitivity,
        convergence=convergence,
        n_points=samples.n_points,
        chunks_total=len(tasks),
        chunks_resumed=resumed,
        timings=timings,
    )


def _check_inputs(
    spec: MonteCarloSpec, workers: int | None, scheduler: str | None, timeout: float
) -> None:
    """Refuse what cannot run before anything is built or written: the worker count, a
    sensor model the run cannot use, a scheduler that does not answer."""
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise UserError(f"workers: must be an integer >= 1, got {workers!r}")
    try:  # before anything is written (the rollouts check it again when they are built)
        spec.settings.sensors.check_run(spec.n_steps, spec.settings.dt)
    except SensorError as exc:
        raise UserError(str(exc)) from None
    if scheduler is not None:
        # fail fast, before anything is built or written
        close_client(connect_scheduler(scheduler, timeout), timeout)


def _evaluate(
    spec: MonteCarloSpec,
    out: Path,
    samples: Any,
    jobs: Any,
    key: str,
    chunk_size: int,
    pending: list[ChunkTask],
    execution: tuple[str | None, float, int],
    bar: Progress,
) -> float:
    """Evaluate the pending chunks (Dask, this process or local workers), each written as it
    arrives; returns when the set-up ended (the evaluation's start)."""
    scheduler, scheduler_timeout, n_workers = execution
    sample_values = samples.to_pandas()

    def on_result(task: ChunkTask, df: pd.DataFrame) -> None:
        df = _with_sampled_values(df, sample_values, samples.names)
        write_chunk(out, task.index, df)
        bar.update(task.size)

    t_setup = time.monotonic()
    try:
        if pending:
            payload = build_payload(spec, jobs, key, chunk_size)
            t_setup = time.monotonic()
            bar.restart()
            if scheduler is not None:
                _run_dask(payload, pending, scheduler, on_result, scheduler_timeout)
            elif min(n_workers, len(pending)) <= 1:
                _run_serial(payload, pending, on_result)
            else:
                _run_processes(payload, pending, min(n_workers, len(pending)), on_result)
    except KeyboardInterrupt as exc:
        bar.close()
        # the command line prints this with its one interrupt line (API users see the note)
        exc.add_note(
            f"{bar.done}/{samples.n_points} samples are stored in {out}/chunks: run the same "
            "command with --resume to finish"
        )
        raise
    bar.close()
    return t_setup


def _write_results(
    out: Path,
    spec: MonteCarloSpec,
    samples: Any,
    tables: tuple,
    manifest: dict[str, Any],
    timings: dict[str, float],
    t_start: float,
    arguments: dict[str, Any] | None,
    draw: Callable | None,
) -> None:
    """The run's results beside run.json and chunks/: samples.parquet, the summary, the
    sensitivity and convergence tables, the figures (``draw``) and the manifest."""
    data, summary, sensitivity, convergence = tables
    with OutputDir(out, command="montecarlo", keep=("run.json", "chunks")) as od:
        data.to_parquet(od.path("samples.parquet"), index=False)
        write_json(od.path("columns.json"), column_descriptions(samples.names))
        write_json(od.path("summary.json"), summary)
        summary_rows(summary).to_csv(od.path("summary.csv"), index=False)
        sensitivity.to_csv(od.path("sensitivity.csv"), index=False)
        convergence.to_csv(od.path("convergence.csv"), index=False)
        if draw is not None:
            draw(data, od.path)
        timings["total"] = round(time.monotonic() - t_start, 3)
        write_json(
            od.path("manifest.json"),
            od.manifest(
                "montecarlo",
                arguments or {},
                **manifest,
                timings_s=timings,
                stability="models.linearize.stability_summaries (batched over each chunk)",
                settings=spec.settings.describe(),
                scatter_source=spec.scatter.source,
                limits=spec.scatter.limits.describe(),
                extra_versions=_extra_versions(),
            ),
        )


def _extra_versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for pkg in ("dask", "distributed", "SALib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _with_sampled_values(
    df: pd.DataFrame, sample_values: pd.DataFrame, names: tuple[str, ...]
) -> pd.DataFrame:
    vals = sample_values.iloc[df["sample"].to_numpy()]
    df = df.copy()
    for j, name in enumerate(names):
        df.insert(3 + j, name, vals[name].to_numpy())
    return df


def column_descriptions(names: tuple[str, ...]) -> dict[str, dict[str, str]]:
    """Unit and meaning of every column of ``samples.parquet``."""
    cols: dict[str, dict[str, str]] = {
        "sample": {"unit": "", "description": "sample index 0..n_points-1 (order of the design)"},
        "controller": {"unit": "", "description": "controller name"},
        "scenario": {"unit": "", "description": "scenario (road) name"},
    }
    for name in names:
        if name == "road_class":
            cols[name] = {"unit": "", "description": "ISO 8608 road class of the iso8608 scenario"}
        elif name == "road_speed":
            cols[name] = {"unit": "m/s", "description": "vehicle speed of the iso8608 scenario"}
        elif name.startswith("sensor."):
            cols[name] = {
                "unit": param_unit(name),
                "description": f"sampled sensor parameter {name} (models.sensors)",
            }
        else:
            cols[name] = {
                "unit": PARAM_UNITS[name],
                "description": f"sampled plant parameter {name}",
            }
    for m in METRIC_NAMES:
        desc = METRIC_DESCRIPTIONS.get(
            m,
            {
                "max_valve_current": "maximum of |valve current i_v|",
                "max_pressure_ratio": "maximum of |p_L| / P_s",
                **POWER_METRIC_DESCRIPTIONS,
            }.get(m, m),
        )
        cols[m] = {"unit": UNITS[m], "description": desc}
    cols.update(
        {
            "status": {"unit": "", "description": "ok | unstable | diverged | failed"},
            "status_detail": {"unit": "", "description": "why a row is not ok (one line)"},
            "t_diverged": {"unit": "s", "description": "time the run diverged (NaN otherwise)"},
            "lin_stable": {
                "unit": "",
                "description": "loop linearised at rest is stable (null: unknown)",
            },
            "lin_max_abs_pole": {
                "unit": "1",
                "description": "largest |pole| of the linearised discrete loop",
            },
            "lin_gain_margin_db": {
                "unit": "dB",
                "description": "gain margin of the linearised loop",
            },
            "lin_phase_margin_deg": {
                "unit": "deg",
                "description": "phase margin of the linearised loop",
            },
            "lin_status": {
                "unit": "",
                "description": "ok | unknown (no linearisation available) | failed",
            },
        }
    )
    return cols


def summary_text(result: MonteCarloResult) -> str:
    """The end-of-run tables: per scenario and controller, then pairwise and sensitivity."""
    summ = result.summary
    lines = []
    scenarios = list(dict.fromkeys(result.samples["scenario"]))
    for s in scenarios:
        rows = []
        for c, per in summ["groups"].items():
            g = per[s]
            m = g["metrics"]["rms_body_acc"]
            a = g["metrics"]["iso2631_awk"]
            e = g["exceedance"]
            st = g["status"]
            rows.append(
                [
                    c,
                    st["ok"],
                    st["unstable"],
                    st["diverged"] + st["failed"],
                    f"{m['mean']:.4g} [{m['mean_ci_low']:.4g}, {m['mean_ci_high']:.4g}]",
                    f"{m['p95']:.4g}",
                    f"{a['mean']:.4g}",
                    f"{e['travel']['p']:.3f}",
                    f"{e['tyre_lift_off']['p']:.3f}",
                    f"{e['force']['p']:.3f}",
                ]
            )
        lim = summ["limits"]
        lines.append(
            f"\nscenario {s} ({summ['n_points']} samples; travel > {lim['travel']:g} m, "
            f"lift-off: load ratio >= {lim['tyre_load_ratio']:g}, force > {lim['force']:g} N)"
        )
        lines.append(
            format_table(
                (
                    "controller",
                    "ok [runs]",
                    "unstable [runs]",
                    "diverged/failed [runs]",
                    "rms_body_acc mean (95 % CI) [m/s^2]",
                    "rms_body_acc 95th pct. [m/s^2]",
                    "iso2631_awk mean [m/s^2]",
                    "P(travel) [1]",
                    "P(lift-off) [1]",
                    "P(force) [1]",
                ),
                rows,
            )
        )
    pw = [p for p in summ["pairwise"] if p["metric"] in ("rms_body_acc", "iso2631_awk")]
    if pw:
        lines.append("\npairwise on the same samples (lower is better):")
        for p in pw:
            lines.append(
                f"  {p['scenario']:8s} {p['controller']} vs {p['reference']:7s} {p['metric']:12s} "
                f"wins {100 * p['win_rate']:5.1f}% [{100 * p['win_ci_low']:.1f}, "
                f"{100 * p['win_ci_high']:.1f}]  mean diff {p['mean_diff']:+.4g} "
                f"[{p['diff_ci_low']:+.4g}, {p['diff_ci_high']:+.4g}] {p['unit']}"
            )
    sens = result.sensitivity
    if len(sens):
        focus = "af-afc" if "af-afc" in set(sens["controller"]) else sens["controller"].iloc[0]
        lines.append(f"\nstrongest rank correlations with rms_body_acc ({focus}):")
        for s in scenarios:
            g = sens[(sens["controller"] == focus) & (sens["scenario"] == s)]
            g = g[g["metric"] == "rms_body_acc"].dropna(subset=["spearman_rho"])
            top = g.reindex(g["spearman_rho"].abs().sort_values(ascending=False).index).head(3)
            text = ", ".join(f"{r.parameter} {r.spearman_rho:+.2f}" for r in top.itertuples())
            lines.append(f"  {s:8s} {text or '(none)'}")
    return "\n".join(lines)
