"""Atomic output folders, the one atomic file writer, and run manifests.

Files are written into a hidden staging folder next to the target and moved into place
only when the whole command succeeded, so a failed run leaves nothing half-written and
never replaces a file a user already has with a partial one. Single files (JSON records,
Monte Carlo chunks, the report) go through :func:`atomic_paths`: a temporary name in the
same folder, renamed into place when complete.
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import json
import os
import platform
import re
import shutil
import sys
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from suspension_study.study import plugins
from suspension_study.study.errors import UserError
from suspension_study.study.infra import signals

_PACKAGES = (
    "suspension-study",
    "casadi",
    "numpy",
    "scipy",
    "pandas",
    "matplotlib",
    "control",
    "pyarrow",
)


def versions(packages: tuple[str, ...] = _PACKAGES) -> dict[str, str]:
    """Versions of Python and the packages that shape the numbers."""
    out = {"python": platform.python_version()}
    for pkg in packages:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


@contextlib.contextmanager
def atomic_paths(paths: Sequence[Path]) -> Iterator[list[Path]]:
    """Temporary paths to write ``paths`` under; renamed into place together on success.

    Each temporary file is ``.<name>.<pid>-<8 hex>.tmp`` in the target's folder (same file
    system, so the rename is atomic; the process id lets a later run tell a leftover of a
    killed run from a live one, see :func:`clean_leftovers`). If the block raises (a full
    disk, Ctrl-C), the temporary files are removed and no target is touched.
    """
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmps = [p.with_name(f".{p.name}.{tag}.tmp") for p in paths]
    try:
        yield tmps
        signals.check()  # an interrupt swallowed while writing: publish nothing
        for path, tmp in zip(paths, tmps, strict=True):
            move_into_place(tmp, path)
    finally:
        for tmp in tmps:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)


def move_into_place(src: Path, dst: Path) -> None:
    """Rename ``src`` to ``dst``; across file systems, copy next to ``dst`` and rename there.

    ``os.replace`` cannot cross a mount point (EXDEV: a Docker volume, a symbolic link to
    another disk); the copy goes to a temporary name in ``dst``'s folder first, so ``dst``
    is still replaced in one atomic step.
    """
    try:
        os.replace(src, dst)
        return
    except OSError as exc:
        if exc.errno != errno.EXDEV:
            raise
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")
    try:
        shutil.copy2(src, tmp)
        os.replace(tmp, dst)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        src.unlink()


#: Names of what an unfinished run leaves behind: staging folders beside or inside the
#: target, and temporary files of the atomic writer. ``pid`` is absent in the names of
#: older versions.
_STAGING = re.compile(r"^\.(?:.+\.)?staging-(?:(?P<pid>\d+)-)?[0-9a-f]{8}$")
_TMP = re.compile(r"^\..+\.(?:(?P<pid>\d+)-)?[0-9a-f]{8}\.tmp$")
#: A leftover without a process id is removed once it is this old (s).
_LEGACY_AGE = 600.0


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_leftovers(folder: Path, name: str | None = None) -> list[Path]:
    """Remove what killed runs left in ``folder``; return what was removed.

    Staging folders (``.<name>.staging-<pid>-<hex>`` beside a target, ``.staging-...`` inside
    it) and atomic-writer temporary files (``.<file>.<pid>-<hex>.tmp``) whose process no
    longer runs are removed, with one line on stderr each; those of a live process (a run
    going on at the same time) are left alone, and a leftover of an older version (no
    process id) is removed once it is ten minutes old, reported before that.
    """
    removed: list[Path] = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    now = time.time()
    for entry in entries:
        m = _STAGING.match(entry.name) or _TMP.match(entry.name)
        if m is None:
            continue
        if _STAGING.match(entry.name) and name is not None:
            if not (
                entry.name.startswith(f".{name}.staging-") or entry.name.startswith(".staging-")
            ):
                continue
        pid = m.group("pid")
        if pid is not None:
            if _alive(int(pid)):
                continue
        else:
            try:
                age = now - entry.lstat().st_mtime
            except OSError:
                continue
            if age < _LEGACY_AGE:
                sys.stderr.write(
                    f"note: {entry} looks like the leftover of an interrupted run; remove it "
                    "if no other run is writing there\n"
                )
                continue
        with contextlib.suppress(OSError):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
            removed.append(entry)
            sys.stderr.write(f"note: removed {entry}, left by an interrupted run\n")
    return removed


def write_atomically(files: dict[Path, bytes]) -> None:
    """Write every file to a temporary name first, then rename them all into place."""
    paths = list(files)
    with atomic_paths(paths) as tmps:
        for path, tmp in zip(paths, tmps, strict=True):
            tmp.write_bytes(files[path])


def write_json(path: Path, data: Any) -> None:
    """Write JSON atomically (temporary file, then rename)."""
    text = json.dumps(data, indent=2, sort_keys=False, default=_json_default) + "\n"
    write_atomically({path: text.encode()})


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _short(exc: BaseException) -> str:
    return str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__


# ------------------------------------------------------------------ whose folder is it

#: The marker this tool writes into every output folder when it creates or first writes
#: it: the command and every file the tool wrote there. Only the files it lists are ever
#: replaced or removed; a folder without it is not this tool's (whatever else it holds).
MARKER = ".suspension-study.json"
MARKER_FORMAT = "suspension-study output folder 1"
#: How many names a message lists before "and N more".
_LIST = 5
#: Top-level folders of the source tree (besides the packages) that are never an output.
_TREE_FOLDERS = ("tests", "benchmarks", "docs", "examples", ".git")


def _names(items: Sequence[str]) -> str:
    items = sorted(items)
    head = ", ".join(items[:_LIST])
    return head + (f" and {len(items) - _LIST} more" if len(items) > _LIST else "")


def _ignorable(name: str) -> bool:
    """The marker, or what an unfinished run of this tool leaves (staging, temporary files)."""
    return name == MARKER or bool(_STAGING.match(name) or _TMP.match(name))


def source_folders() -> tuple[tuple[Path, ...], tuple[Path, ...]]:
    """(package folders, other folders of the source tree) of this installation, resolved.

    The package folders (``suspension_study`` and its sub-packages, wherever they are
    installed) and, in a source checkout, its top-level folder and ``tests``,
    ``benchmarks``, ``docs``, ``examples``, ``.git``: no run writes its folder there.
    """
    import importlib.util

    packages = []
    for name in ("suspension_study", *(f"suspension_study.{s}" for s in _SUBPACKAGES)):
        spec = importlib.util.find_spec(name)
        for loc in (spec.submodule_search_locations or []) if spec else []:
            packages.append(Path(loc).resolve())
    tree: list[Path] = []
    for parent in {p.parent for p in packages}:
        if (parent / "pyproject.toml").is_file() and (parent / "study").is_dir():
            tree += [parent, *(parent / f for f in _TREE_FOLDERS)]
    return tuple(packages), tuple(tree)


_SUBPACKAGES = ("models", "optimizers", "study", "reports")


def read_marker(folder: Path) -> dict[str, Any] | None:
    """The marker of ``folder`` (None when it has none); a damaged one is a UserError."""
    path = folder / MARKER
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        data = None
        why = _short(exc)
    else:
        why = "not an output-folder marker"
    if (
        not isinstance(data, dict)
        or data.get("format") != MARKER_FORMAT
        or not all(_inside(f) for f in data.get("files", ()))
        or not all(_inside(f) for f in data.get("patterns", ()))
    ):
        raise UserError(
            f"out: {path} is damaged ({why}): this tool cannot tell the files it wrote there "
            "from yours; choose another folder"
        )
    return data


def _inside(entry: object) -> bool:
    """Whether a marker entry names a path inside its folder (never '..' or absolute)."""
    if not isinstance(entry, str) or not entry:
        return False
    p = Path(entry)
    return not p.is_absolute() and ".." not in p.parts


@dataclass
class Claim:
    """The verdict of :func:`claim_out` on an output folder.

    Attributes
    ----------
    path : Path
    command : str
        The command about to write there.
    state : str
        ``new`` (does not exist), ``empty`` (exists, holds nothing), ``own`` (this tool's
        marker) or ``foreign`` (holds files this tool did not write; only with ``force``).
    marker : dict or None
        The folder's marker (``own``).
    force : bool
    """

    path: Path
    command: str
    state: str
    marker: dict[str, Any] | None = None
    force: bool = False

    @property
    def previous(self) -> str | None:
        """The command of the run the folder holds (``own``)."""
        return self.marker.get("command") if self.marker else None

    def owns(self, rel: str) -> bool:
        """Whether this tool wrote ``rel`` (a path relative to the folder) there."""
        if not self.marker:
            return False
        if rel in self.marker.get("files", ()):
            return True
        return any(fnmatch.fnmatchcase(rel, pat) for pat in self.marker.get("patterns", ()))

    def owned_files(self) -> list[str]:
        """Files of the folder that this tool wrote (and that still exist)."""
        if not self.marker or not self.path.is_dir():
            return []
        out = [f for f in self.marker.get("files", ()) if (self.path / f).is_file()]
        for pat in self.marker.get("patterns", ()):
            out += [
                str(p.relative_to(self.path))
                for p in self.path.glob(pat)
                if p.is_file() and str(p.relative_to(self.path)) not in out
            ]
        return sorted(out)

    def adopt(self, files: Sequence[str] = (), patterns: Sequence[str] = ()) -> None:
        """Create the folder if needed and record ``files`` and ``patterns`` as this tool's.

        For what a command writes into the folder itself rather than through
        :class:`OutputDir` (Monte Carlo's run.json and chunks, the report, ``.step.json``).
        """
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"out: cannot create {self.path} ({exc.strerror})") from None
        marker = _updated_marker(self.marker, self.command, files, patterns)
        write_marker(self.path, marker)
        self.marker, self.state = marker, "own"

    def check_replaceable(self, rels: Sequence[str]) -> None:
        """Refuse (UserError) to replace a file there that this tool did not write."""
        clash = [r for r in rels if (self.path / r).exists() and not self.owns(r)]
        if clash:
            raise UserError(
                f"out: this run would replace {_names(clash)} in {self.path}, which this tool "
                "did not write; nothing was written (move them away or choose another folder)"
            )

    def write(self, files: dict[str, bytes]) -> list[Path]:
        """Write ``files`` (relative path -> bytes) atomically and record them as this tool's."""
        self.check_replaceable(list(files))
        self.adopt(files=list(files))
        paths = {self.path / rel: data for rel, data in files.items()}
        for p in paths:
            p.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(paths)
        return list(paths)

    def remove_owned(self, keep: Sequence[str] = ()) -> list[str]:
        """Remove every file this tool wrote there (``keep`` excepted, by top-level name);
        return their names. Files it did not write stay; emptied sub-folders go."""
        removed = []
        for rel in self.owned_files():
            if Path(rel).parts[0] in keep:
                continue
            with contextlib.suppress(OSError):
                (self.path / rel).unlink()
                removed.append(rel)
            _prune(self.path, self.path / rel)
        if self.marker is not None:
            gone = set(removed)
            self.marker = {
                **self.marker,
                "files": [f for f in self.marker.get("files", ()) if f not in gone],
                "patterns": [p for p in self.marker.get("patterns", ()) if p.split("/")[0] in keep],
            }
            write_marker(self.path, self.marker)
        return removed


def discard_folder(path: Path) -> list[str]:
    """Remove a folder this tool made, file by file; return the names of what stayed.

    Only the files its marker names go (then the marker, then the emptied folders); a
    folder without a readable marker is left as it is. What stays is what the tool did not
    write (a user's file put there).
    """
    try:
        marker = read_marker(path)
    except UserError:
        marker = None
    if marker is None:
        return sorted(e.name for e in path.iterdir()) if path.is_dir() else []
    Claim(path, str(marker.get("command")), "own", marker).remove_owned()
    clean_leftovers(path)
    (path / MARKER).unlink(missing_ok=True)
    stayed = sorted(
        str(p.relative_to(path)) for p in path.rglob("*") if p.is_symlink() or not p.is_dir()
    )
    if not stayed:
        shutil.rmtree(path, ignore_errors=True)  # empty folders only
    return stayed


def _prune(root: Path, path: Path) -> None:
    """Remove the empty folders between ``path`` and ``root`` (stops at one still in use)."""
    for parent in path.parents:
        if parent == root or root not in parent.parents:
            break
        try:
            parent.rmdir()
        except OSError:
            break


def _updated_marker(
    marker: dict[str, Any] | None,
    command: str,
    files: Sequence[str] = (),
    patterns: Sequence[str] = (),
) -> dict[str, Any]:
    old = marker or {}
    return {
        "format": MARKER_FORMAT,
        "command": command,
        "created_at": old.get("created_at") or time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "files": sorted({*old.get("files", ()), *files}),
        "patterns": sorted({*old.get("patterns", ()), *patterns}),
    }


def write_marker(folder: Path, marker: dict[str, Any]) -> None:
    """Write ``folder``'s marker atomically."""
    text = json.dumps(marker, indent=1) + "\n"
    write_atomically({folder / MARKER: text.encode()})


def claim_out(
    target: str | Path,
    command: str,
    force: bool = False,
    *,
    notes: bool = True,
) -> Claim:
    """Check the ``--out`` folder of ``command``: THE check of every command's output folder.

    A run writes only into a new folder, an empty one, or one this tool made (its marker,
    :data:`MARKER`, names the files it wrote there); every other folder is refused before
    anything runs, with one line starting ``out:``. Refused always: an empty path, the
    current folder (or one holding it), the package's own folders and the source tree's,
    a file, a dangling symbolic link, a damaged marker. Refused unless ``force``: a folder
    holding another command's run (``force`` replaces that run's files, named on stderr),
    and a non-empty folder this tool did not make (``force`` writes into it and deletes or
    replaces nothing there). Whatever ``force`` says, a file the tool did not write is
    never removed or replaced (:meth:`Claim.check_replaceable` at commit).

    Parameters
    ----------
    target : str or Path
    command : str
        The command about to write (``simulate``, ``compare``, ...).
    force : bool
    notes : bool
        Print what ``force`` will remove (stderr).

    Returns
    -------
    Claim

    Raises
    ------
    UserError
        For every refusal above.
    """
    if not str(target).strip():
        raise UserError(
            "out: an empty path is not a folder; give the folder to write into (a new one, "
            "or one this tool made)"
        )
    path = Path(target)
    resolved = path.resolve()
    try:
        cwd = Path.cwd().resolve()
    except OSError:  # the current folder was removed: no folder can hold it
        cwd = Path("/nonexistent-current-folder")
    if resolved == cwd or resolved in cwd.parents:
        what = "is the current folder" if resolved == cwd else "holds the current folder"
        raise UserError(
            f"out: {target} {what}, which this tool did not make for this run; give a new "
            "folder (e.g. --out results)"
        )
    packages, tree = source_folders()
    for root in packages + tree[1:]:
        if resolved == root or root in resolved.parents:
            raise UserError(
                f"out: {target} is inside the project's source folder {root}; choose a folder "
                "outside it"
            )
    if tree and resolved == tree[0]:
        raise UserError(
            f"out: {target} is the project's source tree; give a new folder (e.g. --out out/study)"
        )
    check_out_folder(path)
    if not path.exists():
        return Claim(path, command, "new", force=force)
    marker = read_marker(path)
    if marker is not None:
        claim = Claim(path, command, "own", marker, force)
        if claim.previous != command:
            files = claim.owned_files()
            if not force:
                raise UserError(
                    f"out: {path} holds a 'study {claim.previous}' run; choose another folder, "
                    f"or add --force to replace that run ({len(files)} files it wrote; files "
                    "this tool did not write are kept)"
                )
            if notes:
                sys.stderr.write(
                    f"note: --force: the 'study {claim.previous}' run in {path} is replaced; "
                    f"removing the {len(files)} files it wrote"
                    + (f" ({_names(files)})" if files else "")
                    + "; files this tool did not write are kept\n"
                )
        return claim
    try:
        held = [e.name for e in path.iterdir() if not _ignorable(e.name)]
    except OSError as exc:
        raise UserError(f"out: cannot read {path} ({exc.strerror})") from None
    if not held:
        return Claim(path, command, "empty", force=force)
    if not force:
        raise UserError(
            f"out: {path} is not empty and was not made by this tool (it holds "
            f"{_names(held)}); choose a new or empty folder, or add --force to write into it "
            "(nothing in it is then deleted or replaced)"
        )
    if notes:
        sys.stderr.write(
            f"note: --force: writing into {path}, which this tool did not make; nothing in it "
            "is deleted or replaced\n"
        )
    return Claim(path, command, "foreign", force=force)


def claim_out_file(target: str | Path, generated_by: str) -> Path:
    """Check an output *file* (``study results --out FILE``): new, or one this tool wrote.

    A file is this tool's when its first 1000 characters hold ``generated_by`` (the line
    the command writes at its top); any other file is refused, as is a path in the
    package's folders, a folder, or a file in a missing folder.

    Raises
    ------
    UserError
    """
    if not str(target).strip():
        raise UserError("out: an empty path is not a file name; give one such as RESULTS.md")
    path = Path(target)
    if path.is_dir():
        raise UserError(f"out: {path} is a folder; give a file name such as RESULTS.md")
    if not path.parent.is_dir():
        raise UserError(f"out: folder {path.parent} does not exist")
    resolved = path.resolve()
    for root in source_folders()[0]:
        if root in resolved.parents:
            raise UserError(f"out: {target} is inside the package folder {root}")
    if path.exists():
        try:
            head = path.read_text(encoding="utf-8", errors="replace")[:1000]
        except OSError as exc:
            raise UserError(f"out: cannot read {path} ({exc.strerror})") from None
        if generated_by not in head:
            raise UserError(
                f"out: {path} exists and was not written by this tool (no '{generated_by}' at "
                "its top); choose another file name"
            )
    return path


def check_out_folder(target: Path) -> None:
    """Refuse an ``--out`` that cannot be a folder: a file, or a dangling symbolic link."""
    if target.is_symlink() and not target.exists():
        raise UserError(
            f"out: {target} is a symbolic link to {os.readlink(target)}, which does not exist"
        )
    if target.exists() and not target.is_dir():
        raise UserError(f"out: {target} exists and is not a folder")


class OutputDir:
    """Stage the files of one command and move them into ``target`` on success.

    Use as a context manager; :meth:`path` gives where to write a file. Sub-folders are
    allowed (``path("lqr/timeseries.parquet")``).

    The folder is checked by :func:`claim_out` when the object is made (before the run) and
    again at commit (another run may have written there meanwhile). Staging happens on the
    target's file system: in a hidden folder inside ``target`` when it exists (it may be a
    mount point or a symbolic link to another disk), else beside it (where it will be
    created); a new target is created by renaming the staging folder, with its marker in it.
    Leftovers of killed runs are cleaned on entry (:func:`clean_leftovers`).

    Parameters
    ----------
    target : path
    command : str
        The command writing the run. A run of the same command replaces the files the
        earlier one wrote there (``keep`` excepted), so a folder never mixes two runs;
        another command's run is refused unless ``force`` (then its files are removed).
        Files this tool did not write are never removed or replaced.
    force : bool
    keep : tuple of str
        Top-level names in ``target`` that belong to the run being written and are never
        removed (Monte Carlo's ``run.json`` and ``chunks``).
    """

    def __init__(
        self,
        target: str | Path,
        command: str,
        force: bool = False,
        keep: tuple[str, ...] = (),
    ):
        self.claim = claim_out(target, command, force)
        self.target = self.claim.path
        self.command = command
        self.keep = set(keep)
        self.subfolder: str | None = None
        self.force = force
        self.started = time.time()
        self.staging = Path()

    def __enter__(self) -> OutputDir:
        tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
            clean_leftovers(self.target.parent, self.target.name)
            if self.target.is_dir():
                clean_leftovers(self.target)
                self.staging = self.target / f".staging-{tag}"
            else:
                self.staging = self.target.parent / f".{self.target.name}.staging-{tag}"
            self.staging.mkdir()
            signals.register_staging(self.staging)
        except OSError as exc:
            raise UserError(f"out: cannot create {self.target} ({exc.strerror})") from None
        return self

    def path(self, name: str) -> Path:
        p = self.staging / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def publish_under(self, subfolder: str) -> None:
        """Move this run into ``target/subfolder`` (replacing the files an earlier run of
        this tool wrote there), leaving the rest alone.

        For a run that must not replace an earlier good one (a failed optimization).
        """
        self.subfolder = subfolder

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                with signals.committing():
                    signals.check()  # an interrupt swallowed during the run: publish nothing
                    self._commit()
                    signals.published()
        finally:
            shutil.rmtree(self.staging, ignore_errors=True)
            signals.unregister_staging(self.staging)

    def _commit(self) -> None:
        # checked again: a run may have created or written the folder meanwhile
        claim = claim_out(self.target, self.command, self.force, notes=False)
        prefix = f"{self.subfolder}/" if self.subfolder else ""
        staged = {
            prefix + str(p.relative_to(self.staging)): p
            for p in sorted(self.staging.rglob("*"))
            if p.is_file()
        }
        if claim.state == "new" and not self.subfolder:
            write_marker(self.staging, _updated_marker(None, self.command, list(staged)))
            try:
                os.replace(self.staging, self.target)  # same folder: one atomic rename
                return
            except OSError as exc:  # created meanwhile by a concurrent run
                if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
            (self.staging / MARKER).unlink(missing_ok=True)
            claim = claim_out(self.target, self.command, self.force, notes=False)
        claim.check_replaceable(list(staged))
        if self.subfolder is not None:  # the earlier record of this tool there
            previous = {f for f in claim.owned_files() if f.startswith(prefix)}
        elif claim.state == "own":  # the earlier run's files (another command's: --force)
            previous = {f for f in claim.owned_files() if Path(f).parts[0] not in self.keep}
        else:
            previous = set()
        # recorded before anything moves: a process killed half-way leaves no file of its
        # own that the marker does not name
        earlier = claim.previous
        claim.adopt(files=list(staged))
        for rel, src in staged.items():
            dst = self.target / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            move_into_place(src, dst)
        # the earlier run's files that this run did not rewrite: removed, so that the
        # folder holds one run (moved in first, so a failure here loses nothing new)
        gone = set()
        for rel in sorted(previous - set(staged), reverse=True):
            with contextlib.suppress(OSError):
                (self.target / rel).unlink()
                gone.add(rel)
            _prune(self.target, self.target / rel)
        replaced = earlier is not None and earlier != self.command
        if gone or replaced:
            marker = dict(claim.marker or {})
            marker["files"] = [f for f in marker.get("files", ()) if f not in gone]
            if replaced:  # another command's run (--force): its patterns went with it
                marker["patterns"] = []
            write_marker(self.target, marker)

    def manifest(self, command: str, args: dict[str, Any], **extra: Any) -> dict[str, Any]:
        """A manifest dict: command, arguments, versions, wall time so far, extras.

        ``args`` is the parsed namespace as a dict; its ``_argv`` entry (set by the CLI) is
        recorded as the command line and dropped from the arguments, as are ``func`` and
        the other private entries (``_...``). The plugins loaded in this process
        (:mod:`study.plugins`), when there are any, are recorded under ``plugins``.
        """
        argv = extra.pop("argv", None) or args.get("_argv") or sys.argv
        args = {k: v for k, v in args.items() if k != "func" and not k.startswith("_")}
        loaded = plugins.loaded()
        return {
            "command": command,
            "argv": argv,
            "arguments": args,
            **({"plugins": [p.to_dict() for p in loaded]} if loaded else {}),
            **extra,
            "versions": versions(),
            "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(self.started)),
            "wall_s": round(time.time() - self.started, 3),
        }
