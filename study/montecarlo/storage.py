"""The Monte Carlo output folder: chunks written atomically, run.json, resume, combining."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd

from suspension_study.study.errors import RunFailed, UserError
from suspension_study.study.infra.output import atomic_paths, claim_out, write_json
from suspension_study.study.montecarlo.evaluation import ChunkTask, _one_line
from suspension_study.study.montecarlo.spec import (
    RUN_FORMAT,
    MonteCarloSpec,
    identity_differences,
    identity_hash,
)

#: The chunk files, relative to the run's folder (recorded in its marker as this tool's).
CHUNK_PATTERN = "chunks/chunk-*.parquet"


def chunk_path(out: Path, index: int) -> Path:
    """Where chunk ``index`` is stored."""
    return out / "chunks" / f"chunk-{index:06d}.parquet"


def chunk_problem(path: Path, task: ChunkTask, per_sample: int) -> str | None:
    """Why the chunk file of ``task`` cannot be used (None: it holds its samples).

    The whole file is read (a chunk damaged inside its data pages has a readable footer).
    """
    if not path.is_file():
        return "missing"
    try:
        df = pd.read_parquet(path)
        s = df["sample"].to_numpy()
    except Exception as exc:  # pyarrow raises many types for damaged files
        return f"cannot be read ({_one_line(exc)})"
    if len(df) != task.size * per_sample or s.min() != task.start or s.max() != task.stop - 1:
        return f"does not hold samples {task.start}-{task.stop - 1}"
    return None


def pending_chunks(out: Path, tasks: list[ChunkTask], per_sample: int) -> list[ChunkTask]:
    """The chunks still to compute: missing ones, and damaged ones (removed, with a note)."""
    pending = []
    for t in tasks:
        path = chunk_path(out, t.index)
        why = chunk_problem(path, t, per_sample)
        if why is None:
            continue
        if why != "missing":
            sys.stderr.write(f"note: chunk {t.index} ({path}) {why}: computing it again\n")
            path.unlink(missing_ok=True)
        pending.append(t)
    return pending


def write_chunk(out: Path, index: int, df: pd.DataFrame) -> Path:
    """Write a chunk atomically (temporary file in the same folder, then rename)."""
    path = chunk_path(out, index)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_paths([path]) as (tmp,):
        df.to_parquet(tmp, index=False)
    return path


def prepare_out(
    out: Path, identity: dict[str, Any], resume: bool, force: bool = False
) -> dict[str, Any]:
    """Create ``out`` and ``run.json``, or check them on ``--resume``.

    Raises
    ------
    UserError
        ``out`` holds a run and ``resume`` is False; ``resume`` without a stored run; the
        stored run's identity differs (the message lists the fields).
    """
    run_file = out / "run.json"
    # on --resume a folder without the marker (an older version's) is this tool's when its
    # run.json is a Monte Carlo run record of these arguments: checked below
    claim = claim_out(out, "montecarlo", force or resume, notes=not resume)
    if resume and claim.state == "own" and claim.previous != "montecarlo":
        raise UserError(
            f"resume: {out} holds a 'study {claim.previous}' run, not a Monte Carlo run"
        )
    if force and not resume and claim.state == "own":
        claim.remove_owned()  # the earlier run's files; files this tool did not write stay
    if resume:
        if not run_file.is_file():
            raise UserError(f"resume: no run to resume in {out} (run.json not found)")
        try:
            stored = json.loads(run_file.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise UserError(f"resume: cannot read {run_file} ({_one_line(exc)})") from None
        if not isinstance(stored, dict) or stored.get("format") != RUN_FORMAT:
            raise UserError(f"resume: {run_file} is not a Monte Carlo run ({RUN_FORMAT})")
        if not isinstance(stored.get("identity"), dict):
            raise UserError(f"resume: {run_file} has no 'identity' table; it cannot be resumed")
        diffs = identity_differences(stored["identity"], identity)
        if diffs:
            raise UserError(
                f"resume: arguments differ from the run stored in {run_file}: " + "; ".join(diffs)
            )
        for tmp in (out / "chunks").glob(".chunk-*.tmp"):
            tmp.unlink(missing_ok=True)
        if claim.state != "own":
            claim.adopt(files=["run.json"], patterns=[CHUNK_PATTERN])
        return stored
    if run_file.exists():
        raise UserError(
            f"out: {out} already holds a Monte Carlo run (run.json); add --resume to finish "
            "it, or choose another folder"
        )
    if (out / "chunks").exists():
        raise UserError(
            f"out: {out}/chunks exists without run.json; remove it or choose another folder"
        )
    claim.check_replaceable(["run.json"])
    claim.adopt(files=["run.json"], patterns=[CHUNK_PATTERN])
    record = {
        "format": RUN_FORMAT,
        "hash": identity_hash(identity),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "identity": identity,
    }
    write_json(run_file, record)
    return record


def combine_chunks(out: Path, tasks: list[ChunkTask], per_sample: int) -> pd.DataFrame:
    """All chunk files in sample order.

    Raises
    ------
    RunFailed
        A chunk file is missing or does not hold its samples.
    """
    frames = []
    for t in tasks:
        path = chunk_path(out, t.index)
        why = chunk_problem(path, t, per_sample)
        if why is not None:
            raise RunFailed(
                f"chunk {t.index}: {path} {why}; run the same command with --resume to compute "
                "it again"
            )
        frames.append(pd.read_parquet(path))
    return pd.concat(frames, ignore_index=True)


def _check_complete(data: pd.DataFrame, n_points: int, spec: MonteCarloSpec) -> None:
    keys = data[["sample", "controller", "scenario"]]
    expected = n_points * len(spec.controllers) * len(spec.scenarios)
    if len(data) != expected or keys.duplicated().any():
        raise RunFailed(f"samples: expected {expected} unique rows, got {len(data)}")
    if set(data["sample"].unique()) != set(range(n_points)):
        raise RunFailed("samples: sample indices are not 0..n-1")
