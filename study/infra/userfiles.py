"""The TOML files the commands read and write, written from plain data (the API's side).

The commands read four kinds of TOML file and write two of them; each reader lives beside
what it reads (:func:`study.config.load_gains_file`, :func:`study.config.load_params`,
:func:`study.config.load_sensors`, :func:`study.tuning.load_tuning_config`). This module
holds the writers, so that a notebook writes exactly the file a command reads (and reads
exactly the file a command wrote): a value written and read back is the value given
(tests/test_userfiles.py). Formats by example: docs/API.md, "Files".

Every writer refuses a file that exists unless ``overwrite=True`` (nothing a user has is
replaced silently) and writes atomically (a temporary file, then a rename).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

import tomli_w

from suspension_study.models import registry
from suspension_study.models.parameters import LIMIT_NAMES, PARAM_NAMES, PlantParams
from suspension_study.models.sensors import SensorSet
from suspension_study.optimizers.problem import Limits
from suspension_study.study.config import gains_file_meta, load_gains_file
from suspension_study.study.errors import UserError
from suspension_study.study.infra.output import versions, write_atomically
from suspension_study.study.tuning import FILE_LIMITS, TuningConfig


def _target(path: str | Path, what: str, overwrite: bool) -> Path:
    p = Path(path)
    if p.suffix.lower() != ".toml":
        raise UserError(f"{what}: {p} must end in .toml")
    if p.exists() and not overwrite:
        raise UserError(f"{what}: {p} exists; pass overwrite=True to replace it")
    if p.exists() and not p.is_file():
        raise UserError(f"{what}: {p} exists and is not a file")
    if not p.parent.is_dir():
        raise UserError(f"{what}: folder {p.parent} does not exist")
    return p


def _write(path: Path, doc: Mapping[str, Any], header: str = "") -> None:
    text = header + tomli_w.dumps(dict(doc))
    write_atomically({path: text.encode()})


# ------------------------------------------------------------------------------ gains


def load_gains(path: str | Path) -> dict[str, dict[str, float]]:
    """The gains of a gains file (``study optimize``'s gains.toml): controller -> gain -> value.

    Raises
    ------
    UserError
        Missing or broken file, an unknown controller section, a value that is not a number.
    """
    return load_gains_file(path)


def gains_period(path: str | Path) -> float | None:
    """The control period a gains file was tuned at (its ``[meta] dt``), s, or None."""
    meta = gains_file_meta(path)
    return float(meta["dt"]) if "dt" in meta else None


def save_gains(
    path: str | Path,
    gains: Mapping[str, Mapping[str, float]],
    *,
    params: PlantParams | None = None,
    dt: float | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``gains`` (controller -> gain -> value) as a gains file every command reads.

    ``params`` and ``dt`` go into ``[meta]`` (``study optimize`` merges only sections of one
    parameter set and period; ``--gains`` refuses a file of another ``--dt``).

    Raises
    ------
    UserError
        Unknown controller, a value that is not a finite number, an existing file without
        ``overwrite``.
    """
    p = _target(path, "gains", overwrite)
    allowed = registry.all_names()
    doc: dict[str, Any] = {"meta": {"written": time.strftime("%Y-%m-%dT%H:%M:%S")}}
    if params is not None:
        doc["meta"]["params"] = params.name
        doc["meta"]["params_values"] = params.as_dict()
    if dt is not None:
        if not dt > 0:
            raise UserError(f"dt: must be > 0 s, got {dt!r}")
        doc["meta"]["dt"] = float(dt)
    doc["meta"]["versions"] = versions()
    for name, table in gains.items():
        if name not in allowed:
            raise UserError(f"gains.{name}: unknown controller (allowed: {', '.join(allowed)})")
        values = {}
        for k, v in table.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise UserError(f"gains.{name}.{k}: must be a finite number, got {v!r}")
            values[str(k)] = float(v)
        doc[name] = {"gains": values}
    _write(p, doc)
    return p


# ------------------------------------------------------------------------------ params


def save_params(params: PlantParams, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write a parameter set as a ``--params`` file (as ``study identify``'s params.toml).

    Every value of :data:`models.parameters.PARAM_NAMES` and ``LIMIT_NAMES`` (``i_max``,
    ``rattle_space``) is written, with the tyre law and the provenance of each value;
    reading it back (:func:`study.config.load_params`) gives the same values (the set is
    then named after the file).
    """
    p = _target(path, "params", overwrite)
    values = {k: float(getattr(params, k)) for k in (*PARAM_NAMES, *LIMIT_NAMES)}
    allowed = {*PARAM_NAMES, *LIMIT_NAMES, "tyre"}
    prov = {k: str(v) for k, v in params.provenance.items() if k in allowed}
    doc: dict[str, Any] = {"base": "paper", "tyre": params.tyre, "params": values}
    if prov:
        doc["provenance"] = prov
    _write(p, doc, f"# parameter set {params.name!r}, SI units (a --params file)\n")
    return p


# ------------------------------------------------------------------------------ sensors


def save_sensors(sensors: SensorSet, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write a sensor set as a ``--sensors`` file: one table per non-ideal signal."""
    p = _target(path, "sensors", overwrite)
    doc: dict[str, Any] = {"base": "ideal"}
    for s in sensors.specs:
        table: dict[str, Any] = {
            "gain_error": float(s.gain_error),
            "bias": float(s.bias),
            "noise_rms": float(s.noise_rms),
            "delay": int(s.delay),
        }
        if s.cutoff_hz is not None:
            table["cutoff_hz"] = float(s.cutoff_hz)
        doc[s.signal] = table
    _write(p, doc, f"# sensor set {sensors.name!r} (SI units of each signal; delay in periods)\n")
    return p


# ------------------------------------------------------------------------------ tuning config


def _limits_table(lim: Limits) -> dict[str, Any]:
    default = Limits()
    out: dict[str, Any] = {}
    for f in fields(Limits):
        v = getattr(lim, f.name)
        if f.name in FILE_LIMITS or f.name == "bounds":
            continue
        if v != getattr(default, f.name):
            raise UserError(
                f"config.limits.{f.name}: not a config-file setting (it is an option of "
                "study optimize); leave it at its default to write the file"
            )
    for name in FILE_LIMITS:
        v = getattr(lim, name)
        if v is None and name == "travel":
            continue  # the plant's rattle space (physical) or passive's peak
        out[name] = False if v is None else v
    if lim.bounds:
        out["bounds"] = [
            {"quantity": b.quantity, "upper": float(b.upper)}
            | ({"scenario": b.scenario} if b.scenario else {})
            for b in lim.bounds
        ]
    return out


def save_tuning_config(cfg: TuningConfig, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write a tuning configuration as a ``study optimize --config`` file."""
    p = _target(path, "config", overwrite)
    doc: dict[str, Any] = {"duration": float(cfg.duration), "cost": cfg.cost}
    doc["limits"] = _limits_table(cfg.limits)
    if cfg.tune:
        doc["tune"] = {c: list(names) for c, names in cfg.tune.items()}
    if cfg.bounds:
        doc["bounds"] = {
            c: {g: [float(lo), float(hi)] for g, (lo, hi) in t.items()}
            for c, t in cfg.bounds.items()
        }
    if cfg.start:
        doc["start"] = {c: {g: float(v) for g, v in t.items()} for c, t in cfg.start.items()}
    doc["scenarios"] = [
        {
            "name": s.get("name", s["road"]),
            "road": s["road"],
            "weight": float(s.get("weight", 1.0)),
            "settings": dict(s.get("settings", {})),
        }
        for s in cfg.scenarios
    ]
    _write(p, doc, "# study optimize --config file (SI units)\n")
    return p
