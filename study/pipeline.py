"""The study pipeline: every step into its own subfolder, a step cache, then the report.

Steps and their folders under ``--out``:

==========================  ==============================================================
``force``                   ``study force-tracking`` (paper Fig. 8)
``optimize``                ``study optimize --controller all --margin-plants 16``
``compare-nominal-<road>``  ``study compare`` with nominal gains, road step, sine, iso8608
``compare-tuned-<road>``    the same with ``--gains <out>/optimize/gains.toml``
``compare-tuned-bump``      the tuned gains on the bump road (not in the tuning set)
``linear``                  ``study linear --controller all`` with the tuned gains
``montecarlo``              ``study montecarlo --n N`` with the tuned gains
``sensors-compare``         the tuned gains on the ISO road with ``--sensors default`` (its
                            ideal-sensor twin is ``compare-tuned-iso8608``: same road, gains
                            and seed)
``sensors-linear``          the margins of the tuned loops with ``--sensors default`` (the
                            filters and delays of the sensors in the loop)
``tradeoff``                ``study tradeoff --points 6`` from the tuned gains: coarse comfort
                            fronts of every tunable controller and the AFC-weight ablation
``report``                  ``study report``: report.html and report.pdf
==========================  ==============================================================

Each step is a ``study`` command line run in-process by the executor the CLI passes in
(:func:`study.cli.execute`, the real parser, so the defaults are exactly the commands').
A step is reused when its inputs have not changed: the key is a SHA-256 of its argument
list (with the output folder written as ``<out>``), the package version with a hash of its
code, the plugins loaded (:func:`study.plugins.cache_key`, when there are any) and the
content of the files it reads (parameter file, tuned gains), stored with the
command line, wall time and exit code in ``<out>/<step>/.step.json``. A step that runs
again is written into a fresh folder; the previous one is kept aside and put back if the
step fails, so a failure never destroys an
earlier result. ``<out>/run.json`` records what happened to every step in the last run.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib
import json
import re
import shlex
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from suspension_study.models.parameters import PARAMETER_SETS
from suspension_study.study import eta, plugins
from suspension_study.study.config import load_gains_file, load_params
from suspension_study.study.errors import RunFailed, UserError
from suspension_study.study.infra.output import claim_out, discard_folder, versions, write_json
from suspension_study.study.infra.provenance import git_commit, load_average, machine_description
from suspension_study.study.scenarios import DEFAULT_SCENARIOS, compare_args


def _now() -> float:
    """The clock of the step times and the ETA (wall time, s; a test replaces it)."""
    return time.time()


#: ``execute(argv) -> (exit code, one-line message)``: runs ``study ARGV``.
Executor = Callable[[list[str]], tuple[int, str]]

STEP_RECORD = ".step.json"
RUN_RECORD = "run.json"
GAINS_FILE = "gains.toml"

#: Files whose presence means a step's results are complete, per subcommand.
OUTPUTS: dict[str, tuple[str, ...]] = {
    "force-tracking": ("metrics.json", "manifest.json"),
    "optimize": ("result.json", "history.csv", "manifest.json"),
    "compare": ("metrics.json", "manifest.json"),
    "linear": ("poles.csv", "margins.json", "bode.csv", "manifest.json"),
    "montecarlo": ("summary.json", "samples.parquet", "manifest.json"),
    "tradeoff": ("fronts.parquet", "fronts.json", "manifest.json"),
}

#: Names accepted by ``--skip`` besides the step names themselves.
SKIP_GROUPS: dict[str, str] = {
    "compare": "compare-",
    "compare-nominal": "compare-nominal-",
    "compare-tuned": "compare-tuned-",
    "sensors": "sensors-",
}

#: Settings of ``--quick`` (for tests): short runs, few iterations, few samples.
QUICK = {"duration": 1.0, "max_iter": 2, "n": 8, "force_duration": 1.0, "points": 60}

#: Points per front of ``study run``'s coarse trade-off fronts (``study tradeoff`` alone
#: defaults to 8; ``--front-points`` changes it).
COARSE_FRONT_POINTS = 6

#: Options that change what a step prints, never its results (left out of the cache key).
OUTPUT_ONLY = frozenset({"--no-progress", "--quiet"})

# ------------------------------------------------------------------------------ the steps


@dataclass(frozen=True)
class Step:
    """One step of the study.

    Attributes
    ----------
    name : str
        Step and folder name.
    command : str
        Subcommand (``compare``, ``optimize``, ...).
    argv : tuple of str
        Arguments after the subcommand, without ``--out``, ``--params`` and ``--gains``.
    tuned : bool
        Whether the step takes ``--gains <out>/optimize/gains.toml``.
    needs_gains : bool
        Skip the step when that gains file does not exist (the tuned comparisons).
    """

    name: str
    command: str
    argv: tuple[str, ...]
    tuned: bool = False
    needs_gains: bool = False


@dataclass
class StepOutcome:
    """What happened to one step in this run (``run.json``)."""

    name: str
    status: str  # ran | reused | failed | skipped
    exit_code: int | None = None
    wall_s: float | None = None
    command: str = ""
    hash: str = ""
    message: str = ""
    kept_previous: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return {
            "name": self.name,
            "status": self.status,
            "exit_code": self.exit_code,
            "wall_s": self.wall_s,
            "command": self.command,
            "hash": self.hash,
            "message": self.message,
            "kept_previous": self.kept_previous,
            **self.extra,
        }


#: Scattered plants (Latin hypercube from the Monte Carlo scatter, seed 0) at which ``study
#: run``'s tuning also holds the margin and damping constraints: the Monte Carlo that follows
#: (another sampler and other samples) then finds the tuned loops stable (docs/MODEL.md
#: sec. 11).
MARGIN_PLANTS = 16


def plan_steps(
    duration: float | None,
    max_iter: int | None,
    n: int,
    quick: bool,
    no_jit: bool,
    front_points: int | None = None,
) -> list[Step]:
    """The steps of a study, in order (without the report).

    Parameters
    ----------
    duration : float or None
        Scenario length for compare, optimize and montecarlo, s (None: each command's
        default, or 1 s with ``quick``).
    max_iter : int or None
        Ipopt iterations (None: the optimize default, or 2 with ``quick``).
    n : int
        Monte Carlo samples.
    quick : bool
        Short settings for tests.
    no_jit : bool
        Pass ``--no-jit`` to every step.
    front_points : int or None
        Points per trade-off front (None: :data:`COARSE_FRONT_POINTS`).
    """
    if quick:
        duration = duration or QUICK["duration"]
        max_iter = max_iter or QUICK["max_iter"]
    common: tuple[str, ...] = ("--no-jit",) if no_jit else ()
    dur = ("--duration", f"{duration:g}") if duration else ()
    steps = []
    force: tuple[str, ...] = ()
    if quick:
        force = ("--duration", f"{QUICK['force_duration']:g}", "--settle", "0.5")
    steps.append(Step("force", "force-tracking", (*force, *common)))
    opt: tuple[str, ...] = ("--controller", "all", "--margin-plants", str(MARGIN_PLANTS), *dur)
    if max_iter:
        opt += ("--max-iter", str(max_iter))
    if quick:
        opt = ("--controller", "all", "--nominal-margins", *dur, "--max-iter", str(max_iter))
        opt += ("--quiet",)
    steps.append(Step("optimize", "optimize", (*opt, *common)))
    for kind in ("nominal", "tuned"):
        for road in DEFAULT_SCENARIOS:
            road_args = compare_args(road)
            steps.append(
                Step(
                    f"compare-{kind}-{road}",
                    "compare",
                    (*road_args, *dur, *common),
                    tuned=kind == "tuned",
                    needs_gains=kind == "tuned",
                )
            )
    # the tuned controllers on a road that is not in the tuning set
    steps.append(
        Step(
            "compare-tuned-bump",
            "compare",
            ("--road", "bump", *dur, *common),
            tuned=True,
            needs_gains=True,
        )
    )
    lin: tuple[str, ...] = ("--controller", "all")
    if quick:
        lin += ("--points", str(QUICK["points"]))
    steps.append(Step("linear", "linear", (*lin, *common), tuned=True))
    mc: tuple[str, ...] = ("--n", str(n))
    if dur:
        mc += dur
    if quick:
        mc += ("--workers", "1")
    if not sys.stderr.isatty():
        mc += ("--no-progress",)
    steps.append(Step("montecarlo", "montecarlo", (*mc, *common), tuned=True))
    steps.extend(sensor_steps(dur, common))
    steps.append(tradeoff_step(dur, max_iter, quick, front_points, common))
    return steps


def tradeoff_step(
    dur: tuple[str, ...],
    max_iter: int | None,
    quick: bool,
    front_points: int | None,
    common: tuple[str, ...],
) -> Step:
    """The coarse trade-off fronts and the AFC-weight ablation (``study tradeoff``), started
    from the tuned gains."""
    points = front_points or COARSE_FRONT_POINTS
    argv: tuple[str, ...] = ("--points", str(2 if quick else points), *dur)
    if max_iter:
        argv += ("--max-iter", str(max_iter))
    if quick:
        argv += ("--mc-samples", "4", "--afc-weights", "0,1", "--margin-plants", "0")
    return Step("tradeoff", "tradeoff", (*argv, *common), tuned=True)


#: Measurement model of the sensor steps (the ideal one is every other step's).
SENSORS = "default"
#: The road of the sensor comparison (:data:`study.scenarios.DEFAULT_SCENARIOS`).
SENSOR_ROAD = "iso8608"


def sensor_steps(dur: tuple[str, ...], common: tuple[str, ...]) -> list[Step]:
    """Ideal against default sensors: the ISO-road comparison and the margins again.

    The comparison repeats ``compare-tuned-<SENSOR_ROAD>`` (same road, seed, duration and
    gains; nominal gains when there are no tuned ones, like ``compare-nominal-...``) with
    ``--sensors default`` and noise seed 0, the same noise for every controller, and again
    with each kind of sensor error alone (``--sensor-parts``: noise, scale and offset,
    filters, delays; what the report says the change comes from); the linear step gives
    the disk margins with the sensors' filters and delays in the loops (few frequency
    points: only the margins are read, and they do not depend on them).
    """
    sens = ("--sensors", SENSORS, "--noise-seed", "0")
    return [
        Step(
            "sensors-compare",
            "compare",
            (*compare_args(SENSOR_ROAD), *dur, *sens, "--sensor-parts", *common),
            tuned=True,
        ),
        Step(
            "sensors-linear",
            "linear",
            (
                "--controller",
                "all",
                "--points",
                "50",
                "--paths",
                "road_to_body_acc",
                *sens,
                *common,
            ),
            tuned=True,
        ),
    ]


def parse_skip(text: str, names: list[str], option: str = "skip") -> set[str]:
    """Step names selected by ``--skip`` or ``--rerun`` (``option``): step names or the
    groups of :data:`SKIP_GROUPS`.

    Raises
    ------
    UserError
        For an unknown name.
    """
    out: set[str] = set()
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        if item in names or item == "report":
            out.add(item)
        elif item in SKIP_GROUPS:
            out.update(n for n in names if n.startswith(SKIP_GROUPS[item]))
        else:
            allowed = ", ".join([*names, *SKIP_GROUPS, "report"])
            raise UserError(f"{option}: unknown step {item!r} (allowed: {allowed})")
    return out


# ------------------------------------------------------------------------------ hashing


def file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def gains_digest(path: Path) -> str:
    """SHA-256 of the gains a gains file holds (not of its timestamps and versions).

    The tables ``[<controller>.gains]`` and ``meta.params`` are what a step reads from it.
    """
    import tomllib

    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return file_digest(path)
    gains = load_gains_file(path)
    meta = doc.get("meta") if isinstance(doc.get("meta"), dict) else {}
    data = {"params": meta.get("params"), "gains": gains}
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def package_version() -> str:
    """Installed version of this package plus a hash of the code that computes the results.

    The hash covers every source file of ``models``, ``optimizers`` and ``study``, so that a
    changed model or command invalidates the cached steps even when the version number
    stays the same (as it does in an editable install).
    """
    try:
        version = metadata.version("suspension-study")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a source tree
        version = "unknown"
    return f"{version}+{_code_hash()}"


@functools.lru_cache(maxsize=1)
def _code_hash() -> str:
    """Hash of every source file of the package, sub-packages included (``*.py`` and templates)."""
    import suspension_study

    h = hashlib.sha256()
    roots = [Path(p) for p in suspension_study.__path__]
    for sub in ("models", "optimizers", "study", "reports"):
        mod = importlib.import_module(f"suspension_study.{sub}")
        roots.extend(Path(p) for p in mod.__path__)
    for root in roots:
        for f in sorted(root.rglob("*")):
            if f.suffix in {".py", ".c", ".h", ".toml", ".css"} and "__pycache__" not in f.parts:
                h.update(str(f.relative_to(root)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


def step_hash(argv: list[str], out: Path, inputs: dict[str, str]) -> str:
    """The cache key of a step: its arguments, the package version and its input files.

    Parameters
    ----------
    argv : list of str
        Full argument list (subcommand first).
    out : Path
        The study folder; written as ``<out>`` so that a moved folder keeps its keys.
    inputs : dict
        Input file role -> SHA-256 of its content.
    """
    prefix = str(out)
    norm = [
        a.replace(prefix, "<out>", 1) if a.startswith(prefix) else a
        for a in argv
        if a not in OUTPUT_ONLY
    ]
    key: dict[str, Any] = {"argv": norm, "version": package_version(), "inputs": inputs}
    if plugins.loaded():  # what they register changes what a step computes
        key["plugins"] = plugins.cache_key()
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


def read_record(folder: Path) -> dict[str, Any] | None:
    """The ``.step.json`` of a step folder, or None."""
    try:
        data = json.loads((folder / STEP_RECORD).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def output_problem(folder: Path, command: str) -> str | None:
    """Why a step's results cannot be used, or None: the first file of :data:`OUTPUTS`
    (and, for a comparison, of its controllers' time series) missing or unreadable."""
    names = list(OUTPUTS.get(command, ("manifest.json",)))
    for k, name in enumerate(names):
        why = _file_problem(folder / name)
        if why is not None:
            return f"{name} {why}"
        if command == "compare" and name == "metrics.json" and k == 0:
            metrics = json.loads((folder / name).read_text(encoding="utf-8"))
            names += [f"{c}/timeseries.parquet" for c in metrics]
    return None


def _file_problem(path: Path) -> str | None:
    """``is missing`` or ``cannot be read (why)`` for a result file, None when it reads."""
    if not path.is_file():
        return "is missing"
    try:
        if path.suffix == ".json":
            if not isinstance(json.loads(path.read_text(encoding="utf-8")), dict):
                return "is not a JSON object"
        elif path.suffix == ".parquet":
            import pyarrow.parquet as pq

            pq.read_table(path)
        elif path.suffix == ".csv":
            import pandas as pd

            pd.read_csv(path)
    except Exception as exc:  # every reader has its own errors; any of them is damage
        text = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
        return f"cannot be read ({text})"
    return None


# ------------------------------------------------------------------------------ report reuse


@dataclass(frozen=True)
class ReportBuilder:
    """How ``study run`` builds its report, handed in by the command line (as the step
    executor is): the pipeline knows the report's folder and cache, not its code.

    Attributes
    ----------
    build : callable
        ``build(study_folder, report_folder, pdf) -> written paths``.
    sections : callable
        ``sections(study_folder) -> {section: digest}`` of the results each section reads
        (the report folder left out): the report's cache key.
    """

    build: Callable[[Path, Path, bool], list[Path]]
    sections: Callable[[Path], dict[str, str]]


def _report_key(out: Path, pdf: bool, report: ReportBuilder) -> str:
    """Digest of everything the report reads: result folders, code, versions, PDF or not.

    The run record (run.json) is left out: a reused report shows the step table of the
    run that built it, whose results are the same files.
    """
    data = {
        "sections": report.sections(out),
        "version": package_version(),
        "versions": versions(("matplotlib", "pandas", "weasyprint")),
        "pdf": pdf,
    }
    if plugins.loaded():  # labels and colours of the plugins' entries
        data["plugins"] = plugins.cache_key()
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def _report_reusable(folder: Path, key: str, pdf: bool) -> bool:
    rec = read_record(folder)
    if rec is None or rec.get("hash") != key:
        return False
    return (folder / "report.html").is_file() and (not pdf or (folder / "report.pdf").is_file())


# ------------------------------------------------------------------------------ progress


def _clock(seconds: float) -> str:
    s = round(seconds)
    return (
        f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"
    )


def progress_line(
    k: int,
    total: int,
    elapsed: float,
    remaining: list[eta.StepEstimate],
    done: list[tuple[eta.StepEstimate, float]],
) -> str:
    """``study run: step k/N, m:ss elapsed, ETA m:ss (...)`` before step ``k``.

    The ETA is :func:`study.eta.remaining_seconds`: the remaining steps' estimates (cached:
    0; this machine's history; the size model), calibrated by the steps that ran.
    """
    left = eta.remaining_seconds(remaining, done)
    sources = eta.describe_sources(remaining)
    f = eta.calibration(done)
    cal = f"; x{f:.2g} as measured so far" if done and abs(f - 1) > 0.005 else ""
    return (
        f"study run: step {k}/{total}, {_clock(elapsed)} elapsed, ETA {_clock(left)} "
        f"({sources}{cal})"
    )


def _account(
    plan: dict[str, eta.StepEstimate],
    done: list[tuple[eta.StepEstimate, float]],
    history: Path | None,
    name: str,
    outcome: StepOutcome,
) -> None:
    """Book a finished step: a reused one costs nothing from now on, a run one calibrates
    the remaining estimates and joins this machine's history."""
    est = plan[name]
    if outcome.status == "reused" or outcome.extra.get("reused") or not outcome.wall_s:
        plan[name] = eta.StepEstimate(name, est.size, 0.0, "cached")
        return
    wall = float(outcome.wall_s or 0.0)
    done.append((est, wall))
    if outcome.status == "ran":
        eta.record_history(history, name, est.size, wall)


# ------------------------------------------------------------------------------ execution


def _aside(folder: Path) -> Path | None:
    """Move an existing step folder out of the way; returns where it went."""
    if not folder.exists():
        return None
    prev = folder.with_name(f".{folder.name}.previous-{uuid.uuid4().hex[:8]}")
    folder.rename(prev)
    return prev


_PREVIOUS = re.compile(r"^\.(?P<name>.+)\.previous-[0-9a-f]{8}$")


def recover_previous(out: Path) -> list[str]:
    """Put back step folders that a killed ``study run`` had moved aside; returns notes.

    A step's earlier results are moved to ``.<step>.previous-<hex>`` while it runs and put
    back if it fails; a run killed meanwhile (SIGKILL, or the signal watchdog) leaves them
    there. When the step folder is missing they are renamed back; when a newer one exists
    they are reported (nothing is removed).
    """
    notes = []
    try:
        entries = sorted(out.iterdir())
    except OSError:
        return notes
    for entry in entries:
        m = _PREVIOUS.match(entry.name)
        if m is None or not entry.is_dir():
            continue
        folder = out / m.group("name")
        if not folder.exists():
            entry.rename(folder)
            notes.append(f"restored {folder} (moved aside by an interrupted run)")
        else:
            notes.append(
                f"{entry} holds earlier results of {folder.name} left by an interrupted run; "
                "remove it once you do not need them"
            )
    return notes


def _restore(folder: Path, prev: Path | None) -> None:
    if folder.exists():
        _discard(folder)
    if prev is not None and not folder.exists():
        prev.rename(folder)


def _discard(folder: Path) -> None:
    """Remove a step folder the tool made; what it did not write stays (with a note)."""
    stayed = discard_folder(folder)
    if stayed:
        print(
            f"study run: note: kept {folder}: it holds files this tool did not write "
            f"({', '.join(stayed[:5])}{' ...' if len(stayed) > 5 else ''})",
            flush=True,
        )


def run_step(
    step: Step,
    argv: list[str],
    folder: Path,
    key: str,
    inputs: dict[str, str],
    rerun: bool,
    label: str,
    execute: Executor,
) -> StepOutcome:
    """Reuse or run one step into ``folder`` and record it (``execute`` runs the command).

    Returns
    -------
    StepOutcome
        ``reused`` (inputs unchanged), ``ran`` (exit code 0 or 1 with complete outputs) or
        ``failed``.
    """
    command = shlex.join(["study", *argv])
    try:
        claim_out(folder, step.command)  # a folder holding files this tool did not write
    except UserError as exc:
        print(f"{label} {step.name}: FAILED: {exc}", flush=True)
        return StepOutcome(step.name, "failed", 2, 0.0, command, key, str(exc))
    record = read_record(folder)
    problem = output_problem(folder, step.command) if record is not None else None
    reusable = (
        record is not None and record.get("hash") == key and record.get("exit_code") in (0, 1)
    )
    if reusable and problem is not None and not rerun:
        print(f"{label} {step.name}: {problem}: running the step again", flush=True)
    if reusable and problem is None and not rerun:
        code = int(record["exit_code"])
        note = "" if code == 0 else f"; it had exit code {code} then"
        print(f"{label} reuse {step.name} (inputs unchanged{note})", flush=True)
        return StepOutcome(
            step.name,
            "reused" if code == 0 else "failed",
            code,
            record.get("wall_s"),
            command,
            key,
            record.get("message", ""),
            extra={"reused": True},
        )
    print(f"{label} {step.name}: running ...  ({command})", flush=True)
    prev = _aside(folder)
    t0 = _now()
    try:
        code, message = execute(argv)
    except BaseException:
        _restore(folder, prev)
        raise
    wall = round(_now() - t0, 3)
    problem = output_problem(folder, step.command) if code in (0, 1) else "exit code"
    if problem is not None:
        _restore(folder, prev)
        if not message:
            message = f"exit code {code} without complete results ({problem})"
        kept = " (the earlier results are kept)" if prev is not None else ""
        print(f"{label} {step.name}: FAILED (exit code {code}) after {wall:.1f} s{kept}")
        return StepOutcome(
            step.name, "failed", code, wall, command, key, message, kept_previous=prev is not None
        )
    if prev is not None:
        _discard(prev)
    if code != 0 and not message:
        message = f"the command finished with exit code {code} (see its output)"
    claim_out(folder, step.command).adopt(files=[STEP_RECORD])
    write_json(
        folder / STEP_RECORD,
        {
            "step": step.name,
            "hash": key,
            "command": command,
            "argv": ["study", *argv],
            "inputs": inputs,
            "version": package_version(),
            "exit_code": code,
            "message": message,
            "wall_s": wall,
            "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        },
    )
    verdict = "done" if code == 0 else f"finished with exit code {code}"
    print(f"{label} {step.name}: {verdict} in {wall:.1f} s", flush=True)
    return StepOutcome(
        step.name, "ran" if code == 0 else "failed", code, wall, command, key, message
    )


#: Commit, machine and load of this run (filled at the start of :func:`run_study`).
_PROVENANCE: dict[str, str] = {"commit": "unknown", "machine": "unknown", "load": "unknown"}


def _write_run_record(
    out: Path, started: float, argv: list[str], outcomes: list[StepOutcome]
) -> None:
    loaded = plugins.loaded()
    # the command that reproduces the run names the plugin modules (entry points load anyway)
    given = [a for p in loaded if p.source != "entry point" for a in ("--plugin", p.target)]
    write_json(
        out / RUN_RECORD,
        {
            "command": shlex.join(["study", *given, *argv]),
            **({"plugins": [p.to_dict() for p in loaded]} if loaded else {}),
            "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
            "wall_s": round(_now() - started, 3),
            "versions": versions(),
            "commit": _PROVENANCE["commit"],
            "machine": _PROVENANCE["machine"],
            "load_average": _PROVENANCE["load"],
            "steps": [o.to_dict() for o in outcomes],
        },
    )


def own_command(args: StudySpec) -> list[str]:
    """The ``study run`` arguments that reproduce this run (defaults left out)."""
    argv = ["run", "--out", str(args.out)]
    if args.params != "paper":
        argv += ["--params", args.params]
    for opt, value in (
        ("--n", args.n),
        ("--duration", args.duration),
        ("--max-iter", args.max_iter),
    ):
        if value is not None:
            argv += [opt, f"{value:g}" if isinstance(value, float) else str(value)]
    if args.skip:
        argv += ["--skip", args.skip]
    if isinstance(args.rerun, str) and args.rerun:
        argv += ["--rerun", args.rerun]
    argv += [
        f
        for f, on in (
            ("--rerun", args.rerun is True),
            ("--no-jit", args.no_jit),
            ("--no-pdf", args.no_pdf),
            ("--quick", args.quick),
        )
        if on
    ]
    return argv


@dataclass(frozen=True)
class StudySpec:
    """What ``study run`` runs (plain data; the options of the command).

    Attributes
    ----------
    out : Path
        Study folder.
    params : str
        Parameter set name or TOML file.
    n : int or None
        Monte Carlo samples (None: 500, or 8 with ``quick``).
    duration : float or None
        Scenario length, s (None: each command's default, 1 s with ``quick``).
    max_iter : int or None
        Ipopt iterations (None: the optimize default, 2 with ``quick``).
    skip : str
        Comma-separated steps not to run.
    rerun : bool or str
        True: run every step again even if its inputs have not changed; a string: the
        comma-separated steps (names or groups as ``skip``, and ``report``) to run again.
    no_jit, no_pdf, quick : bool
    front_points : int or None
        Points per trade-off front (None: :data:`COARSE_FRONT_POINTS`).
    """

    out: Path
    params: str = "paper"
    n: int | None = None
    duration: float | None = None
    max_iter: int | None = None
    skip: str = ""
    rerun: bool | str = False
    no_jit: bool = False
    no_pdf: bool = False
    quick: bool = False
    front_points: int | None = None


def _step_argv(
    step: Step, spec: StudySpec, out: Path, params_inputs: dict[str, str]
) -> tuple[list[str] | None, dict[str, str]]:
    """The command line and input digests of a step as it would run now (None: a step that
    needs tuned gains while there are none)."""
    gains_path = out / "optimize" / GAINS_FILE
    argv = [step.command, *step.argv, "--params", spec.params]
    inputs = dict(params_inputs)
    if step.tuned and gains_path.is_file():
        argv += ["--gains", str(gains_path)]
        inputs["gains"] = gains_digest(gains_path)
    elif step.needs_gains:
        return None, inputs
    return [*argv, "--out", str(out / step.name)], inputs


def _reusable(folder: Path, command: str, key: str) -> bool:
    """Whether :func:`run_step` would reuse the step's folder (same key, complete files)."""
    record = read_record(folder)
    return (
        record is not None
        and record.get("hash") == key
        and record.get("exit_code") in (0, 1)
        and output_problem(folder, command) is None
    )


def plan_estimates(
    steps: list[Step],
    spec: StudySpec,
    out: Path,
    params_inputs: dict[str, str],
    skip: set[str],
    again: set[str],
    parse: Callable[[list[str]], Any] | None,
) -> dict[str, eta.StepEstimate]:
    """What each step (and the report) is expected to cost (:mod:`study.eta`).

    A step is expected to be reused when its key matches its record now; a tuned step only
    when the tuning is reused too (a new tuning writes new gains, a new key).
    """
    from suspension_study.models import registry
    from suspension_study.models.sensors import SENSOR_PARTS

    counts = {
        "compared": len(registry.compared_names()),
        "comparison": len(registry.comparison_names()),
        "tunable": len(registry.tunable_names()),
        "scenarios": len(DEFAULT_SCENARIOS) + 1,
        "sensor_parts": len(SENSOR_PARTS),
    }
    history = eta.read_history(eta.history_path())
    plan: dict[str, eta.StepEstimate] = {}
    tuning_reused = True
    for step in steps:
        if step.name in skip:
            plan[step.name] = eta.StepEstimate(step.name, 0.0, 0.0, "skipped")
            continue
        argv, inputs = _step_argv(step, spec, out, params_inputs)
        # a step waiting for the tuned gains is sized by its own options all the same (its
        # history is recorded at this size)
        sizing = argv or [step.command, *step.argv, "--out", str(out / step.name)]
        args = None
        if parse is not None:
            with contextlib.suppress(SystemExit, Exception):
                args = parse(sizing)
        size = eta.step_size(step.command, args, counts)
        cached = (
            argv is not None
            and step.name not in again
            and (tuning_reused or not step.tuned)
            and _reusable(out / step.name, step.command, step_hash(argv, out, inputs))
        )
        if step.name == "optimize":
            tuning_reused = cached
        plan[step.name] = eta.estimate(step.name, step.command, size, cached, history)
    every = all(e.source in ("cached", "skipped") for e in plan.values())
    report_cached = every and "report" not in again and read_record(out / "report") is not None
    if "report" in skip:
        plan["report"] = eta.StepEstimate("report", 0.0, 0.0, "skipped")
    else:
        plan["report"] = eta.estimate("report", "report", 1.0, report_cached, history)
    return plan


def run_study(
    args: StudySpec,
    execute: Executor,
    parse: Callable[[list[str]], Any] | None = None,
    report: ReportBuilder | None = None,
) -> int:
    """Run (or reuse) every step of the study into ``args.out``, then build the report.

    Parameters
    ----------
    args : StudySpec
        What to run.
    execute : callable
        ``execute(argv) -> (exit code, one-line message)`` runs ``study ARGV`` (the command
        line provides it: :func:`study.cli.execute`).
    parse : callable, optional
        ``parse(argv) -> argparse.Namespace`` of a step's command line (the real parser,
        for the sizes of the ETA; without it the sizes assume the commands' defaults).
    report : ReportBuilder, optional
        Builds the report (the command line hands in :data:`reports.builder.STUDY_REPORT`);
        without it the report step is skipped and says so.

    Returns
    -------
    int
        0 when every step succeeded, 1 when one failed.

    Raises
    ------
    UserError
        Bad ``params``, ``skip`` or ``out`` (before anything runs).
    """
    load_params(args.params)  # bad --params: exit 2 before anything runs
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"out: {out} exists and is not a folder")
    n = args.n or (QUICK["n"] if args.quick else 500)
    no_jit = args.no_jit or args.quick
    steps = plan_steps(args.duration, args.max_iter, n, args.quick, no_jit, args.front_points)
    skip = parse_skip(args.skip, [s.name for s in steps])
    again = (
        {s.name for s in steps} | {"report"}
        if args.rerun is True
        else parse_skip(args.rerun or "", [s.name for s in steps], "rerun")
    )
    claim_out(out, "run").adopt(files=[RUN_RECORD])  # refused: a folder it did not make
    for note in recover_previous(out):
        print(f"study run: note: {note}", flush=True)
    params_inputs: dict[str, str] = {}
    if args.params not in PARAMETER_SETS:
        params_inputs["params"] = file_digest(Path(args.params))
    gains_path = out / "optimize" / GAINS_FILE
    total = len(steps) + 1
    started = _now()
    _PROVENANCE.update(commit=git_commit(), machine=machine_description(), load=load_average())
    own_argv = own_command(args)
    outcomes: list[StepOutcome] = []
    print(f"study run: {total} steps into {out}/ ({args.params} parameters)", flush=True)
    plan = plan_estimates(steps, args, out, params_inputs, skip, again, parse)
    done: list[tuple[eta.StepEstimate, float]] = []
    history = eta.history_path()

    def progress(k: int) -> str:
        left = [plan[s.name] for s in steps[k - 1 :]] + [plan["report"]]
        return progress_line(k, total, _now() - started, left, done)

    for k, step in enumerate(steps, start=1):
        label = f"[{k}/{total}]"
        print(progress(k), flush=True)
        gains = gains_path if step.tuned and gains_path.is_file() else None
        if step.name in skip or (gains is None and step.needs_gains):
            msg = "--skip" if step.name in skip else f"no tuned gains ({gains_path} does not exist)"
            print(f"{label} skip {step.name} ({msg})", flush=True)
            outcomes.append(StepOutcome(step.name, "skipped", message=msg))
            continue
        outcome = _run_planned(step, args.params, params_inputs, gains, out, again, label, execute)
        outcomes.append(outcome)
        _account(plan, done, history, step.name, outcome)
        _write_run_record(out, started, own_argv, outcomes)
    label = f"[{total}/{total}]"
    print(progress(len(steps) + 1), flush=True)
    if "report" in skip or report is None:
        why = "--skip" if "report" in skip else "no report builder was handed in"
        print(f"{label} skip report ({why})")
        outcomes.append(StepOutcome("report", "skipped", message=why))
    else:
        _write_run_record(out, started, own_argv, outcomes)
        outcomes.append(_report_step(report, out, not args.no_pdf, "report" in again, label))
        if outcomes[-1].status == "ran":
            _account(plan, done, history, "report", outcomes[-1])
    _write_run_record(out, started, own_argv, outcomes)
    failed = [o for o in outcomes if o.status == "failed"]
    wall = _now() - started
    if failed:
        names = ", ".join(f"{o.name} (exit {o.exit_code})" for o in failed)
        print(f"study run: finished in {wall:.0f} s; failed steps: {names}")
        return 1
    print(f"study run: finished in {wall:.0f} s; all steps ok")
    with contextlib.suppress(OSError):
        sys.stdout.flush()
    return 0


def _run_planned(
    step: Step,
    params: str,
    params_inputs: dict[str, str],
    gains: Path | None,
    out: Path,
    again: set[str],
    label: str,
    execute: Executor,
) -> StepOutcome:
    """Run (or reuse) one planned step: its command line with the study's parameter set,
    the tuned gains where it takes them, and its folder; the cache key over all of it."""
    argv = [step.command, *step.argv, "--params", params]
    inputs = dict(params_inputs)
    if gains is not None:
        argv += ["--gains", str(gains)]
        inputs["gains"] = gains_digest(gains)
    argv += ["--out", str(out / step.name)]
    key = step_hash(argv, out, inputs)
    return run_step(step, argv, out / step.name, key, inputs, step.name in again, label, execute)


def _report_step(
    report: ReportBuilder, out: Path, pdf: bool, rerun: bool, label: str
) -> StepOutcome:
    """Build the report, or reuse it when what it reads is unchanged; a failure is the
    step's outcome (with the way to repair it), never an exception."""
    t0 = _now()
    report_key = _report_key(out, pdf, report)
    try:
        if not rerun and _report_reusable(out / "report", report_key, pdf):
            print(f"{label} reuse report (its result files and code are unchanged)")
            return StepOutcome("report", "reused", 0, 0.0, hash=report_key)
        print(f"{label} report: building ...", flush=True)
        written = report.build(out, out / "report", pdf)
        claim_out(out / "report", "report").adopt(files=[STEP_RECORD])
        write_json(out / "report" / STEP_RECORD, {"step": "report", "hash": report_key})
        outcome = StepOutcome("report", "ran", 0, round(_now() - t0, 3), hash=report_key)
        print(f"{label} report: wrote {', '.join(str(p) for p in written)}", flush=True)
        return outcome
    except (UserError, RunFailed) as exc:
        print(
            f"{label} report: FAILED: {exc} (a step whose result files are damaged runs "
            "again with --rerun STEP)",
            flush=True,
        )
        return StepOutcome("report", "failed", 1, round(_now() - t0, 3), message=str(exc))
