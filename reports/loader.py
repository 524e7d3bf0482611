"""Reading a study folder into plain data (files only: JSON, TOML, CSV, Parquet).

A study folder holds one subfolder per result, each with the ``manifest.json`` its command
wrote (``study run`` names them ``force``, ``optimize``, ``compare-nominal-step``, ...,
but any names work: the kind of a result is the manifest's ``command``). Nothing here
simulates or imports model code; unreadable files become notes, never exceptions.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

#: Commands whose results the report reads.
KNOWN_COMMANDS: tuple[str, ...] = (
    "force-tracking",
    "optimize",
    "compare",
    "linear",
    "montecarlo",
    "tradeoff",
    "simulate",
)


@dataclass
class StepFolder:
    """One result folder.

    Attributes
    ----------
    name : str
        Folder name (relative to the study folder; ``.`` for the study folder itself).
    path : Path
    manifest : dict
        Its ``manifest.json``.
    record : dict or None
        Its ``.step.json`` (written by ``study run``): hash, command line, wall time, exit code.
    """

    name: str
    path: Path
    manifest: dict[str, Any]
    record: dict[str, Any] | None = None

    @property
    def command(self) -> str:
        """The subcommand that wrote the folder."""
        return str(self.manifest.get("command", ""))

    @property
    def params(self) -> dict[str, Any]:
        """``settings.params`` of the manifest (name and values), or empty."""
        return dict(self.manifest.get("settings", {}).get("params", {}) or {})

    @property
    def params_name(self) -> str | None:
        """Name of the plant parameter set the result was computed with."""
        name = self.params.get("name")
        return None if name is None else str(name)

    @property
    def arguments(self) -> dict[str, Any]:
        """The command's arguments as recorded in the manifest."""
        return dict(self.manifest.get("arguments", {}) or {})

    @property
    def command_line(self) -> str:
        """The command line that produced the result (best record available)."""
        if self.record and self.record.get("command"):
            return str(self.record["command"])
        argv = self.manifest.get("argv") or []
        if self.command and self.command in argv:
            i = argv.index(self.command)
            return " ".join(["study", *[str(a) for a in argv[i:]]])
        args = self.arguments
        parts = ["study", self.command]
        for k, v in args.items():
            if k in ("command", "func") or v is None or v is False:
                continue
            opt = "--" + k.replace("_", "-")
            parts += [opt] if v is True else [opt, str(v)]
        return " ".join(parts)

    @property
    def sensors(self) -> str:
        """The measurement model of the run (``--sensors``; 'ideal' when not recorded)."""
        return str(self.arguments.get("sensors") or "ideal")

    @property
    def wall_s(self) -> float | None:
        """Wall time of the command, s (step record first, then manifest)."""
        for src in (self.record or {}, self.manifest):
            v = src.get("wall_s")
            if isinstance(v, (int, float)):
                return float(v)
        return None


@dataclass
class ForceTrackingStep:
    """``study force-tracking``: metrics per test signal and the time series."""

    folder: StepFolder
    metrics: dict[str, dict[str, float]]
    frames: dict[str, pd.DataFrame]


@dataclass
class Optimization:
    """``study optimize``: result.json, gains.toml, history.csv (and pareto.csv if any)."""

    folder: StepFolder
    result: dict[str, Any]
    gains_doc: dict[str, Any]
    history: pd.DataFrame
    pareto: pd.DataFrame | None = None

    @property
    def controllers(self) -> dict[str, dict[str, Any]]:
        """Per-controller results of result.json."""
        return dict(self.result.get("controllers", {}) or {})

    def tuned_gains(self, name: str) -> dict[str, float] | None:
        """The gains of ``name`` in gains.toml (None when tuning did not succeed)."""
        section = self.gains_doc.get(name)
        if isinstance(section, dict) and isinstance(section.get("gains"), dict):
            return {k: float(v) for k, v in section["gains"].items()}
        return None


@dataclass
class Comparison:
    """``study compare`` on one road: metrics and time series per controller."""

    folder: StepFolder
    metrics: dict[str, dict[str, float]]
    frames: dict[str, pd.DataFrame]
    #: ``sensor_parts.json`` (``--sensor-parts``): part -> controller -> comfort metrics.
    sensor_parts: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)

    @property
    def road(self) -> dict[str, Any]:
        """Road name and settings from the manifest."""
        return dict(self.folder.manifest.get("road", {}) or {})

    @property
    def road_name(self) -> str:
        """Road type (step, sine, bump, iso8608)."""
        return str(self.road.get("name", self.folder.arguments.get("road", "?")))

    @property
    def tuned(self) -> bool:
        """Whether the run was given a gains file."""
        return bool(self.folder.arguments.get("gains"))

    @property
    def duration(self) -> float | None:
        """Simulated time, s."""
        v = self.folder.arguments.get("duration")
        return float(v) if isinstance(v, (int, float)) else None

    @property
    def gains(self) -> dict[str, dict[str, float]]:
        """Gains each controller ran with."""
        return dict(self.folder.manifest.get("gains", {}) or {})

    @property
    def sensors(self) -> str:
        """The measurement model of the run (``--sensors``; 'ideal' when not recorded)."""
        return self.folder.sensors

    @property
    def full_state(self) -> dict[str, bool]:
        """Controller -> whether it reads a signal no sensor gives (as the run recorded)."""
        data = self.folder.manifest.get("full_state")
        return {str(k): bool(v) for k, v in data.items()} if isinstance(data, dict) else {}


@dataclass
class LinearAnalysisStep:
    """``study linear``: poles.csv, margins.json, bode.csv."""

    folder: StepFolder
    poles: pd.DataFrame | None
    margins: dict[str, Any]
    bode: pd.DataFrame | None


@dataclass
class MonteCarlo:
    """``study montecarlo``: summary.json, samples.parquet and the CSV tables."""

    folder: StepFolder
    summary: dict[str, Any]
    samples: pd.DataFrame | None
    summary_table: pd.DataFrame | None = None
    sensitivity: pd.DataFrame | None = None
    convergence: pd.DataFrame | None = None
    columns: dict[str, Any] = field(default_factory=dict)


@dataclass
class Tradeoff:
    """A ``study tradeoff`` folder: the fronts, the AFC ablation, the Monte Carlo intervals."""

    folder: StepFolder
    table: pd.DataFrame
    meta: dict[str, Any]
    ablation: pd.DataFrame | None = None
    intervals: pd.DataFrame | None = None


@dataclass
class Study:
    """Everything found in a study folder.

    Attributes
    ----------
    root : Path
    folders : list of StepFolder
        Every result folder with a readable manifest, in name order.
    force, optimize, linear, montecarlo : section data or None
    comparisons : list of Comparison
        Runs with ideal sensors: nominal ones first, then tuned, each in road order step,
        sine, bump, iso8608.
    sensor_comparisons : list of Comparison
        Runs with another measurement model (``--sensors default`` or a file).
    sensor_linear : LinearAnalysisStep or None
        The linear analysis with another measurement model (its margins).
    run_record : dict or None
        ``run.json`` of the last ``study run`` (step outcomes), if any.
    notes : list of str
        Files that could not be read, duplicates that were ignored.
    views : dict of DataFrame
        Control-view tables computed from the results by the study layer (``loops``: loop
        responses L; ``scatter_bode``: Bode of scattered plants), empty when not computed.
    """

    root: Path
    folders: list[StepFolder] = field(default_factory=list)
    force: ForceTrackingStep | None = None
    optimize: Optimization | None = None
    comparisons: list[Comparison] = field(default_factory=list)
    sensor_comparisons: list[Comparison] = field(default_factory=list)
    linear: LinearAnalysisStep | None = None
    sensor_linear: LinearAnalysisStep | None = None
    montecarlo: MonteCarlo | None = None
    tradeoff: Tradeoff | None = None
    run_record: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)
    views: dict[str, pd.DataFrame] = field(default_factory=dict)

    @property
    def empty(self) -> bool:
        """True when no result of any known command was found."""
        return not (
            self.force or self.optimize or self.comparisons or self.linear or self.montecarlo
        )

    def comparison(self, road: str, tuned: bool) -> Comparison | None:
        """The comparison on ``road`` with (``tuned``) or without a gains file."""
        for c in self.comparisons:
            if c.road_name == road and c.tuned == tuned:
                return c
        return None

    def parameter_sets(self) -> dict[str, list[str]]:
        """Parameter-set identity -> folders using it (manifests, result.json, gains meta).

        Two results belong to the same set when the name and every value agree.
        """
        sets: dict[str, list[str]] = {}
        for f in self.folders:
            p = f.params
            if not p:
                continue
            values = {k: v for k, v in p.items() if k != "name"}
            key = _set_key(str(p.get("name")), values)
            sets.setdefault(key, []).append(f.name)
        if self.optimize is not None:
            named = {
                "result.json": self.optimize.result.get("params"),
                "gains.toml": self.optimize.gains_doc.get("meta", {}).get("params"),
            }
            own = self.optimize.folder.params
            for fname, pname in named.items():
                if pname is None:
                    continue
                if own and own.get("name") == pname:
                    continue  # same as the folder's manifest, already counted
                key = _set_key(str(pname), {})
                sets.setdefault(key, []).append(f"{self.optimize.folder.name}/{fname}")
        return sets


def _set_key(name: str, values: dict[str, Any]) -> str:
    if not values:
        return name
    body = ", ".join(f"{k}={_num(v)}" for k, v in sorted(values.items()))
    return f"{name} ({body})"


def _num(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.12g}"
    return str(v)


def read_json(path: Path, notes: list[str]) -> dict[str, Any] | None:
    """A JSON object from ``path``, or None (with a note) if it is missing or broken."""
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        notes.append(f"{path}: cannot read ({exc})")
        return None
    if not isinstance(data, dict):
        notes.append(f"{path}: not a JSON object")
        return None
    return data


#: The manifest entries the report reads, and the JSON type each must have.
MANIFEST_TYPES: dict[str, type | tuple[type, ...]] = {
    "command": str,
    "argv": list,
    "arguments": dict,
    "settings": dict,
    "road": dict,
    "gains": dict,
    "controllers": list,
    "versions": dict,
    "wall_s": (int, float),
}


def checked_manifest(manifest: dict[str, Any], path: Path, notes: list[str]) -> dict[str, Any]:
    """``manifest`` without the entries of a wrong type (each one a note).

    ``settings.params`` and ``settings.provenance`` must be tables too.
    """
    out = dict(manifest)
    for key, kind in MANIFEST_TYPES.items():
        if key in out and out[key] is not None and not isinstance(out[key], kind):
            names = kind.__name__ if isinstance(kind, type) else "number"
            notes.append(
                f"{path}: '{key}' must be a JSON {_JSON_NAMES.get(names, names)}, got "
                f"{type(out[key]).__name__}; ignored"
            )
            del out[key]
    settings = out.get("settings")
    if isinstance(settings, dict):
        for key in ("params", "provenance"):
            if key in settings and not isinstance(settings[key], dict):
                notes.append(f"{path}: 'settings.{key}' must be a JSON object; ignored")
                out["settings"] = {k: v for k, v in settings.items() if k != key}
                settings = out["settings"]
    return out


_JSON_NAMES = {"dict": "object", "list": "array", "str": "string"}


def read_table(path: Path, notes: list[str]) -> pd.DataFrame | None:
    """A CSV or Parquet table, or None (with a note) if it is missing or broken."""
    if not path.is_file():
        return None
    try:
        if path.suffix == ".parquet":
            return pd.read_parquet(path)
        return pd.read_csv(path)
    except Exception as exc:  # pandas raises many types for broken files
        notes.append(f"{path}: cannot read ({type(exc).__name__}: {exc})")
        return None


def read_toml(path: Path, notes: list[str]) -> dict[str, Any]:
    """A TOML document, or an empty one (with a note) if it is missing or broken."""
    if not path.is_file():
        return {}
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        notes.append(f"{path}: cannot read ({exc})")
        return {}


def _frames(folder: Path, names: list[str], notes: list[str]) -> dict[str, pd.DataFrame]:
    """The time series of the controllers ``names`` (metrics.json's); a missing or broken
    one is a note naming the file and what is left out, never a silent gap."""
    out = {}
    for name in names:
        path = folder / name / "timeseries.parquet"
        df = read_table(path, notes)
        if df is not None:
            out[name] = df
        else:
            why = "missing" if not path.exists() else "unreadable"
            notes.append(
                f"{path} is {why}: {name} is left out of the figures of {folder.name} (its "
                "metrics are kept)"
            )
    return out


def result_folders(root: Path, exclude: tuple[Path, ...] = ()) -> list[Path]:
    """Folders under ``root`` (itself and its direct subfolders) with a manifest.json.

    Hidden folders (staging and previous results of ``study run``) and ``exclude`` are
    left out.
    """
    excluded = {p.resolve() for p in exclude}
    found = []
    if (root / "manifest.json").is_file():
        found.append(root)
    for sub in sorted(p for p in root.iterdir() if p.is_dir()):
        if sub.name.startswith(".") or sub.resolve() in excluded:
            continue
        if (sub / "manifest.json").is_file():
            found.append(sub)
    return found


_ROAD_ORDER = {"step": 0, "sine": 1, "bump": 2, "iso8608": 3}


def load_study(root: str | Path, exclude: tuple[Path, ...] = ()) -> Study:
    """Read every result under ``root``.

    Parameters
    ----------
    root : path
        The study folder (``study run --out``), or a single result folder.
    exclude : tuple of Path
        Folders not to read (the report's own output folder).

    Returns
    -------
    Study
        Missing parts are None or empty; problems are listed in ``notes``.
    """
    root = Path(root)
    study = Study(root=root)
    if not root.is_dir():
        return study
    study.run_record = read_json(root / "run.json", study.notes)
    if study.run_record is not None and "steps" not in study.run_record:
        study.run_record = None  # a montecarlo run.json given as --from: not ours
    notes = study.notes
    for path in result_folders(root, exclude):
        manifest = read_json(path / "manifest.json", notes)
        if manifest is None or manifest.get("command") not in KNOWN_COMMANDS:
            continue
        manifest = checked_manifest(manifest, path / "manifest.json", notes)
        name = "." if path == root else path.name
        folder = StepFolder(name, path, manifest, read_json(path / ".step.json", notes))
        study.folders.append(folder)
        cmd = folder.command
        if cmd == "force-tracking":
            _load_force(study, folder)
        elif cmd == "optimize":
            _load_optimize(study, folder)
        elif cmd == "compare":
            _load_compare(study, folder)
        elif cmd == "linear":
            _load_linear(study, folder)
        elif cmd == "montecarlo":
            _load_montecarlo(study, folder)
        elif cmd == "tradeoff":
            _load_tradeoff(study, folder)
    study.comparisons.sort(key=lambda c: (c.tuned, _ROAD_ORDER.get(c.road_name, 9)))
    study.folders.sort(key=_folder_order)
    return study


_COMMAND_ORDER = {c: i for i, c in enumerate(KNOWN_COMMANDS)}


def _folder_order(f: StepFolder) -> tuple:
    """Study order: force tracking, tuning, comparisons (nominal, tuned), linear, MC."""
    road = str((f.manifest.get("road") or {}).get("name", ""))
    tuned = bool(f.arguments.get("gains")) if f.command == "compare" else False
    return (_COMMAND_ORDER.get(f.command, 99), tuned, _ROAD_ORDER.get(road, 9), f.name)


def _duplicate(study: Study, existing: StepFolder, new: StepFolder) -> None:
    study.notes.append(
        f"{new.name}: a second '{new.command}' result; the report uses {existing.name}"
    )


def _load_force(study: Study, folder: StepFolder) -> None:
    if study.force is not None:
        _duplicate(study, study.force.folder, folder)
        return
    metrics = read_json(folder.path / "metrics.json", study.notes)
    if metrics is None:
        study.notes.append(f"{folder.name}: metrics.json missing")
        return
    if not _table_of_tables(metrics):
        study.notes.append(f"{folder.path / 'metrics.json'}: must map names to objects; ignored")
        return
    frames = _frames(folder.path, list(metrics), study.notes)
    study.force = ForceTrackingStep(folder, metrics, frames)


def _load_optimize(study: Study, folder: StepFolder) -> None:
    if study.optimize is not None:
        _duplicate(study, study.optimize.folder, folder)
        return
    result = read_json(folder.path / "result.json", study.notes)
    if result is None:
        study.notes.append(f"{folder.name}: result.json missing")
        return
    if not _table_of_tables(result.get("controllers", {})):
        study.notes.append(
            f"{folder.path / 'result.json'}: 'controllers' must map names to objects; ignored"
        )
        return
    history = read_table(folder.path / "history.csv", study.notes)
    if history is None:
        history = pd.DataFrame(
            columns=["controller", "start", "iter", "objective", "inf_pr", "violation"]
        )
    pareto = read_table(folder.path / "pareto.csv", study.notes)
    gains = read_toml(folder.path / "gains.toml", study.notes)
    study.optimize = Optimization(folder, result, gains, history, pareto)


def _load_compare(study: Study, folder: StepFolder) -> None:
    metrics = read_json(folder.path / "metrics.json", study.notes)
    if metrics is None:
        study.notes.append(f"{folder.name}: metrics.json missing")
        return
    if not _table_of_tables(metrics):
        study.notes.append(f"{folder.path / 'metrics.json'}: must map names to objects; ignored")
        return
    names = list(folder.manifest.get("controllers") or metrics)
    comp = Comparison(folder, metrics, _frames(folder.path, names, study.notes))
    if (folder.path / "sensor_parts.json").is_file():
        parts = read_json(folder.path / "sensor_parts.json", study.notes)
        if isinstance(parts, dict) and all(_table_of_tables(v) for v in parts.values()):
            comp.sensor_parts = parts
        else:
            study.notes.append(f"{folder.path / 'sensor_parts.json'}: not part -> table; ignored")
    if comp.sensors != "ideal":
        for other in study.sensor_comparisons:
            if (other.road_name, other.tuned, other.sensors) == (
                comp.road_name,
                comp.tuned,
                comp.sensors,
            ):
                _duplicate(study, other.folder, folder)
                return
        study.sensor_comparisons.append(comp)
        return
    other = study.comparison(comp.road_name, comp.tuned)
    if other is not None:
        _duplicate(study, other.folder, folder)
        return
    study.comparisons.append(comp)


def _load_linear(study: Study, folder: StepFolder) -> None:
    held = study.linear if folder.sensors == "ideal" else study.sensor_linear
    if held is not None:
        _duplicate(study, held.folder, folder)
        return
    margins = read_json(folder.path / "margins.json", study.notes) or {}
    poles = read_table(folder.path / "poles.csv", study.notes)
    bode = read_table(folder.path / "bode.csv", study.notes)
    if poles is None and bode is None and not margins:
        study.notes.append(f"{folder.name}: no poles.csv, bode.csv or margins.json")
        return
    if folder.sensors == "ideal":
        study.linear = LinearAnalysisStep(folder, poles, margins, bode)
    else:
        study.sensor_linear = LinearAnalysisStep(folder, poles, margins, bode)


def _load_montecarlo(study: Study, folder: StepFolder) -> None:
    if study.montecarlo is not None:
        _duplicate(study, study.montecarlo.folder, folder)
        return
    summary = read_json(folder.path / "summary.json", study.notes)
    samples = read_table(folder.path / "samples.parquet", study.notes)
    if summary is None and samples is None:
        study.notes.append(f"{folder.name}: neither summary.json nor samples.parquet")
        return
    study.montecarlo = MonteCarlo(
        folder,
        summary or {},
        samples,
        read_table(folder.path / "summary.csv", study.notes),
        read_table(folder.path / "sensitivity.csv", study.notes),
        read_table(folder.path / "convergence.csv", study.notes),
        read_json(folder.path / "columns.json", study.notes) or {},
    )


def _load_tradeoff(study: Study, folder: StepFolder) -> None:
    if study.tradeoff is not None:
        _duplicate(study, study.tradeoff.folder, folder)
        return
    table = read_table(folder.path / "fronts.parquet", study.notes)
    meta = read_json(folder.path / "fronts.json", study.notes)
    if table is None or meta is None:
        study.notes.append(f"{folder.name}: fronts.parquet or fronts.json missing or unreadable")
        return
    study.tradeoff = Tradeoff(
        folder,
        table,
        meta,
        read_table(folder.path / "ablation.csv", study.notes),
        read_table(folder.path / "intervals.csv", study.notes),
    )


def _table_of_tables(data: Any) -> bool:
    return isinstance(data, dict) and all(isinstance(v, dict) for v in data.values())


def finite(v: Any) -> bool:
    """Whether ``v`` is a finite real number."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
