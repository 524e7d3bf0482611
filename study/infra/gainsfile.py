"""Writing gains.toml: merge with what is there, never lose a section, under a lock.

``study optimize --out D`` replaces the sections of the controllers it tuned successfully and
keeps every other section of ``D/gains.toml``. Sections of another parameter set or control
period are never mixed into one file (its ``[meta]`` names one of each): such a run is
refused before tuning, unless ``--force`` (then the file is replaced and the message says
which sections went). Reading, merging and moving the new file into place happen under an
exclusive ``fcntl`` lock on the folder's parent, so two optimizations finishing at the same
time cannot lose each other's section.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tomllib
from pathlib import Path
from typing import Any

from suspension_study.study.errors import UserError

GAINS_NAME = "gains.toml"
#: The record of every section of gains.toml: the run that wrote it (merged the same way).
SECTIONS_NAME = "sections.json"


def read_gains_doc(path: Path) -> dict[str, Any]:
    """The gains file as a dict ({} when absent); a damaged one is a UserError naming it."""
    if not path.is_file():
        return {}
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UserError(
            f"out: {path} is not a readable gains file ({str(exc).splitlines()[0]}); move it "
            "away or use --force to replace it"
        ) from None
    except OSError as exc:
        raise UserError(f"out: cannot read {path} ({exc.strerror})") from None
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise UserError(f"out: {path}: [meta] must be a table; use --force to replace it")
    return doc


def sections(doc: dict[str, Any]) -> list[str]:
    """Controller sections of a gains document."""
    return [k for k, v in doc.items() if k != "meta" and isinstance(v, dict)]


def identity(params_name: str, params_values: dict[str, float], dt: float) -> dict[str, Any]:
    """What one gains file is tuned for: parameter set (name and values) and period."""
    return {"params": params_name, "params_values": dict(params_values), "dt": float(dt)}


def mismatch(doc: dict[str, Any], ident: dict[str, Any]) -> str | None:
    """Why ``doc`` cannot take sections tuned for ``ident`` (None when it can)."""
    meta = doc.get("meta", {})
    if not sections(doc):
        return None
    if meta.get("params") is not None and meta.get("params") != ident["params"]:
        return f"parameter set '{meta.get('params')}', this run '{ident['params']}'"
    stored = meta.get("params_values")
    if isinstance(stored, dict) and stored != ident["params_values"]:
        changed = sorted(
            k for k in set(stored) | set(ident["params_values"])
            if stored.get(k) != ident["params_values"].get(k)
        )  # fmt: skip
        return f"other values of {', '.join(changed)} under the same set name '{meta['params']}'"
    if meta.get("dt") is not None and float(meta["dt"]) != ident["dt"]:
        return f"dt = {meta['dt']:g} s, this run {ident['dt']:g} s"
    return None


def check_compatible(path: Path, ident: dict[str, Any], force: bool) -> None:
    """Refuse (before any tuning) a gains file of another parameter set or period."""
    if force:
        return
    why = mismatch(read_gains_doc(path), ident)
    if why is not None:
        raise UserError(
            f"out: {path} holds gains tuned for {why}; one gains file holds one parameter set: "
            "choose another --out, or add --force to replace the file"
        )


def merge(
    existing: dict[str, Any],
    new_sections: dict[str, dict[str, Any]],
    meta: dict[str, Any],
    ident: dict[str, Any],
    force: bool,
) -> tuple[dict[str, Any], list[str], list[str]]:
    """The merged document, the sections kept from ``existing`` and those dropped.

    Raises
    ------
    UserError
        ``existing`` is of another parameter set or period and not ``force`` (checked again
        here, under the lock: another run may have written it meanwhile).
    """
    why = mismatch(existing, ident)
    if why is not None and not force:
        raise UserError(
            f"out: gains.toml was meanwhile written with gains tuned for {why}; nothing of this "
            "run was written (use another --out)"
        )
    old = sections(existing)
    if why is not None:  # --force: the other set's sections go, and the message says so
        doc: dict[str, Any] = {}
        dropped = [s for s in old if s not in new_sections]
    else:
        doc = {k: v for k, v in existing.items() if k != "meta"}
        dropped = []
    kept = [s for s in sections(doc) if s not in new_sections]
    doc.update(new_sections)
    return {"meta": meta, **{k: doc[k] for k in doc}}, kept, dropped


def read_records(path: Path) -> dict[str, Any]:
    """The section records of ``sections.json`` ({} when absent or unreadable)."""
    import json

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def merge_records(
    existing: dict[str, Any], doc: dict[str, Any], new: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """A record for every section of the merged gains document ``doc``.

    The sections written now get ``new``'s records; kept ones keep theirs; a kept section
    that has none (written by a version that kept no record) is marked so, never left out.
    """
    out: dict[str, Any] = {}
    for s in sections(doc):
        if s in new:
            out[s] = new[s]
        elif isinstance(existing.get(s), dict):
            out[s] = existing[s]
        else:
            out[s] = {"run": None, "note": "no record of the run that wrote this section"}
    return out


class FolderLock:
    """An exclusive ``fcntl.flock`` on a folder, taken late and released on exit.

    Enter it before the :class:`OutputDir` whose commit it must cover, call
    :meth:`acquire` just before reading what is to be merged; the lock is released only
    after the output folder was moved into place.
    """

    def __init__(self, folder: Path):
        self.folder = folder
        self.fd: int | None = None

    def __enter__(self) -> FolderLock:
        return self

    def acquire(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(self.folder, os.O_RDONLY)
        fcntl.flock(self.fd, fcntl.LOCK_EX)

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None
