"""One direction of imports: models <- optimizers <- study <- reports <- API <- command line.

Every module of the package is parsed (``ast``, no import is run) and every import it holds
is read: at module level and inside functions, ``import x``, ``from x import y`` (``y`` a
submodule when there is such a file) and relative imports. A module may import its own layer
and the layers below it, never one above. The layers, by folder:

- ``models/`` (0), ``optimizers/`` (1), ``study/`` (2), ``reports/`` (3);
- the API (4): the ``suspension_study/`` package files (``api.py``, the package front);
- the command line (5): ``study/cli/`` (the parser, ``entry.py``, the ``cmd_*.py`` shells)
  and ``suspension_study/__main__.py``.

Importing the bare package (``import suspension_study``, for its version or its path) counts
as no layer: its front is lazy, and every import of a submodule imports it anyway.

No ``cmd_`` module imports another. The imports that break the direction today are listed in
:data:`KNOWN`, each with why it is still there; the list may only shrink: a new violation
fails, and so does an entry that is no longer needed (remove it).
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "suspension_study"
TOP = ("models", "optimizers", "study", "reports")
RANK = {"models": 0, "optimizers": 1, "study": 2, "reports": 3, "api": 4, "cli": 5}

#: (importing module, imported module) -> why the import still goes the wrong way.
KNOWN: dict[tuple[str, str], str] = {}


def module_name(path: Path) -> str:
    """``models/roads.py`` -> ``models.roads``; a package's ``__init__`` is the package."""
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[0] == PACKAGE:
        parts = parts[1:] or ["__init__"]
        parts = ["api", *parts] if parts != ["__init__"] else ["api"]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer(module: str) -> str:
    """The layer of a module name as :func:`module_name` writes it."""
    parts = module.split(".")
    if module == "api.__main__":  # python -m suspension_study: the command line
        return "cli"
    if parts[:2] == ["study", "cli"]:
        return "cli"
    return parts[0] if parts[0] in RANK else "api"


def _exists(module: str) -> bool:
    parts = module.split(".")
    if parts[0] == "api":
        base = REPO / PACKAGE / Path(*parts[1:]) if parts[1:] else REPO / PACKAGE
    else:
        base = REPO / Path(*parts)
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _internal(dotted: str) -> str | None:
    """``suspension_study.models.roads`` -> ``models.roads``; ``None`` outside the package.

    The bare package is ``ROOT``: importing it runs nothing of a layer (its front loads the
    API on first use of a name), and every import of a submodule imports it anyway.
    """
    parts = dotted.split(".")
    if parts[0] != PACKAGE:
        return None
    rest = parts[1:]
    if not rest:
        return ROOT
    return ".".join(rest) if rest[0] in TOP else ".".join(["api", *rest])


ROOT = "<root>"


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported module) for every import of the package in the file, everywhere."""
    return scan(path.read_text(), module_name(path), path.name == "__init__.py")


def scan(source: str, me: str, is_package: bool = False) -> list[tuple[int, str]]:
    """(line, imported module) of the imports of the package in the source of module ``me``."""
    package = me if is_package else me.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = _internal(alias.name)
                if target and target != ROOT:
                    found.append((node.lineno, target))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*base_parts, *([node.module] if node.module else [])])
            else:
                base = _internal(node.module or "") or ""
            if not base:
                continue
            for alias in node.names:
                if base == ROOT:  # from suspension_study import models / api / compare
                    sub = alias.name if alias.name in TOP else f"api.{alias.name}"
                    found.append((node.lineno, sub if _exists(sub) else "api"))
                    continue
                sub = f"{base}.{alias.name}"
                found.append((node.lineno, sub if _exists(sub) else base))
    return found


def package_files() -> list[Path]:
    files = sorted((REPO / PACKAGE).glob("*.py"))
    for top in TOP:
        files += sorted((REPO / top).rglob("*.py"))
    return files


def violations() -> dict[tuple[str, str], list[str]]:
    """(importer, imported) -> ``file:line`` of each import against the direction."""
    bad: dict[tuple[str, str], list[str]] = {}
    for path in package_files():
        me = module_name(path)
        mine = layer(me)
        for line, target in imports(path):
            theirs = layer(target)
            wrong = RANK[theirs] > RANK[mine]
            both_cmd = me.startswith("study.cli.cmd_") and target.startswith("study.cli.cmd_")
            if (wrong or both_cmd) and target != me:
                where = f"{path.relative_to(REPO)}:{line}"
                bad.setdefault((me, target), []).append(where)
    return bad


def test_the_scan_reads_every_kind_of_import():
    """The scan is live: it sees module-level, function-level, from- and relative imports."""
    found = {t for _, t in imports(REPO / "study" / "cli" / "root.py")}
    assert {"models.controllers", "study.infra.signals", "study.plugins"} <= found
    inner = {t for _, t in imports(REPO / "study" / "tuning.py")}
    assert "study.infra.forking" in inner  # imported inside a function
    assert layer("study.cli.cmd_compare") == "cli" and layer("study.pipeline") == "study"
    assert layer("api.api") == "api" and layer(module_name(REPO / "models" / "roads.py")) == (
        "models"
    )
    assert module_name(REPO / "study" / "montecarlo" / "__init__.py") == "study.montecarlo"
    probe = (
        "from . import storage\n"
        "from ..pipeline import run_study\n"
        "def f():\n"
        "    import suspension_study.reports.figures\n"
        "    from suspension_study import models, api\n"
    )
    assert {t for _, t in scan(probe, "study.montecarlo.run")} == {
        "study.montecarlo.storage",
        "study.pipeline",
        "reports.figures",
        "models",
        "api.api",
    }


def test_imports_go_one_way():
    found = violations()
    new = {k: v for k, v in found.items() if k not in KNOWN}
    assert not new, "imports against models <- optimizers <- study <- reports <- API <- CLI:\n" + (
        "\n".join(f"  {a} -> {b} ({', '.join(w)})" for (a, b), w in sorted(new.items()))
    )
    gone = sorted(set(KNOWN) - set(found))
    assert not gone, f"no longer violated, remove from KNOWN: {gone}"


def test_no_command_module_imports_another():
    commands = sorted((REPO / "study" / "cli").glob("cmd_*.py"))
    assert len(commands) >= 12
    for path in commands:
        me = module_name(path)
        others = {t for _, t in imports(path) if t.startswith("study.cli.cmd_") and t != me}
        assert not others, f"{me} imports {sorted(others)}"


def test_the_import_name_lays_the_folders_out_on_disk():
    """``suspension_study/models`` and so on are symbolic links to the top-level folders
    (relative, tracked by git), so ``suspension_study.models.plant`` is the file
    ``suspension_study/models/plant.py`` to an editor, a type checker or a reader."""
    import subprocess

    tracked = subprocess.run(
        ["git", "ls-files", "-s", *(f"{PACKAGE}/{top}" for top in TOP)],
        cwd=REPO, capture_output=True, text=True, check=False,
    ).stdout.split("\n")  # fmt: skip
    modes = {line.split("\t")[-1]: line.split()[0] for line in tracked if line}
    for top in TOP:
        link = REPO / PACKAGE / top
        assert link.is_symlink(), f"{link} is not a symbolic link"
        assert Path(link.readlink()) == Path("..") / top, link.readlink()
        assert link.resolve() == (REPO / top).resolve()
        if modes:  # a git checkout: the link is committed as a link (mode 120000)
            assert modes.get(f"{PACKAGE}/{top}") == "120000", modes


def _dotted_file(dotted: str) -> Path | None:
    base = REPO / Path(*dotted.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def test_every_import_of_the_package_follows_to_its_file():
    """Every ``suspension_study.x.y`` the code, tests, benchmarks and examples import is the
    path ``suspension_study/x/y.py`` (or a package's ``__init__.py``) from the repository's
    root (for ``from suspension_study.x import name``, the module ``suspension_study.x``)."""
    sources = [*package_files()]
    for extra in ("tests", "benchmarks", "examples"):
        sources += sorted((REPO / extra).rglob("*.py"))
    checked = 0
    for path in sources:
        for node in ast.walk(ast.parse(path.read_text())):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names if a.name.split(".")[0] == PACKAGE]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                if node.module.split(".")[0] == PACKAGE:
                    names = [node.module]
            for dotted in names:
                found = _dotted_file(dotted)
                assert found is not None, f"{path.relative_to(REPO)}:{node.lineno}: {dotted}"
                checked += 1
    assert checked > 300, checked
