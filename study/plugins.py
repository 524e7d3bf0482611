"""Plugins: code outside the package that registers controllers, roads, scenarios and costs.

A plugin is a Python module whose import registers entries in the package's tables
(``register_controller``, ``register_road``, ``register_scenario``, ``register_cost``), or a
callable that does so when called. Every ``study`` command loads the plugins before it builds
its parser, so that the names they register are in its choices and its help, and the steps of
``study run`` (run in the same process) and the worker processes of the tuning and the Monte
Carlo see them too. They come from three places, in this order:

1. entry points of installed packages in the group :data:`GROUP`, the packaging convention
   pytest and others use::

       [project.entry-points."suspension_study.plugins"]
       groundhook = "my_package.plugin"            # a module: importing it registers
       roads = "my_package.roads:register_all"     # a callable: called with no arguments

2. the modules of the environment variable :data:`ENV` (comma-separated), which child
   processes inherit;
3. the modules of ``study --plugin MODULE`` (repeatable); the command line adds them to
   :data:`ENV` for the processes it starts.

A plugin that cannot be imported or fails while it registers stops the command with one line
naming it (:class:`PluginError`, exit code 2). Loading is idempotent: a plugin loads once per
process. The loaded plugins and a digest of their code are part of the cache key of the
steps of ``study run`` (:func:`cache_key`) and recorded in every manifest.
"""

from __future__ import annotations

import hashlib
import importlib
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from types import ModuleType

from suspension_study.study.errors import UserError

#: Entry-point group of the plugins of installed packages.
GROUP = "suspension_study.plugins"
#: Environment variable: comma-separated plugin modules (inherited by child processes).
ENV = "SUSPENSION_STUDY_PLUGINS"

__all__ = ["ENV", "GROUP", "Plugin", "PluginError", "cache_key", "load_plugins", "loaded"]


class PluginError(UserError):
    """A plugin that cannot be imported or failed while it registered (one line, exit 2)."""


@dataclass(frozen=True)
class Plugin:
    """One loaded plugin.

    Attributes
    ----------
    name : str
        The module name (``--plugin``, :data:`ENV`) or the entry point's name.
    source : {'entry point', 'environment', 'option'}
        Where it came from.
    target : str
        What was loaded: the module, or ``module:attribute`` of an entry point.
    distribution : str
        ``name version`` of the installed package of an entry point; empty otherwise.
    digest : str
        SHA-256 (16 hex digits) of the plugin's source files: a changed plugin changes the
        cache key of ``study run``'s steps.
    """

    name: str
    source: str
    target: str
    distribution: str
    digest: str

    def to_dict(self) -> dict[str, str]:
        """The record of the manifests and of the cache key."""
        return {
            "name": self.name,
            "source": self.source,
            "target": self.target,
            "distribution": self.distribution,
            "digest": self.digest,
        }


_LOADED: dict[str, Plugin] = {}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _digest(module: ModuleType | None) -> str:
    """Hash of a module's source file, or of every ``.py`` file of a package."""
    h = hashlib.sha256()
    if module is not None:
        files: list[Path] = []
        for root in getattr(module, "__path__", ()) or ():
            files += sorted(Path(root).rglob("*.py"))
        source = getattr(module, "__file__", None)
        if not files and source:
            files = [Path(source)]
        for f in files:
            try:
                h.update(f.name.encode())
                h.update(f.read_bytes())
            except OSError:  # a zipped or frozen module: its name stands for it
                h.update(str(f).encode())
    return h.hexdigest()[:16]


def _import(name: str) -> ModuleType:
    if not isinstance(name, str) or not name.strip():
        raise PluginError(f"plugin: must be a module name, got {name!r}")
    name = name.strip()
    try:
        return importlib.import_module(name)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # SystemExit of a plugin too: one line, never a traceback
        raise PluginError(f"plugin: cannot import {name!r}: {_one_line(exc)}") from None


def _load_module(name: str, source: str) -> None:
    name = name.strip()
    if name in _LOADED:
        return
    module = _import(name)
    _LOADED[name] = Plugin(name, source, name, "", _digest(module))


def _load_entry_point(ep: metadata.EntryPoint) -> None:
    dist = ep.dist
    distribution = f"{dist.metadata['Name']} {dist.version}" if dist is not None else ""
    key = f"{ep.name} = {ep.value}"
    if key in _LOADED:
        return
    where = f"entry point {ep.name!r} ({ep.value}{', ' + distribution if distribution else ''})"
    try:
        obj = ep.load()
    except KeyboardInterrupt:
        raise
    except BaseException as exc:
        raise PluginError(f"plugin: cannot import {where}: {_one_line(exc)}") from None
    if not isinstance(obj, ModuleType):
        if not callable(obj):
            raise PluginError(
                f"plugin: {where} is neither a module nor a callable (got {type(obj).__name__})"
            )
        _call(obj, where)
    module = obj if isinstance(obj, ModuleType) else importlib.import_module(ep.module)
    _LOADED[key] = Plugin(ep.name, "entry point", ep.value, distribution, _digest(module))


def _call(register: Callable[[], object], where: str) -> None:
    try:
        register()
    except KeyboardInterrupt:
        raise
    except BaseException as exc:
        raise PluginError(f"plugin: {where} failed: {_one_line(exc)}") from None


def environment_modules() -> list[str]:
    """The plugin modules named by :data:`ENV` (empty entries ignored)."""
    return [m.strip() for m in os.environ.get(ENV, "").split(",") if m.strip()]


def load_plugins(
    modules: Iterable[str] = (), *, environment: bool = True, entry_points: bool = True
) -> tuple[Plugin, ...]:
    """Load the plugins: entry points, then :data:`ENV`'s modules, then ``modules``.

    Parameters
    ----------
    modules : iterable of str
        Importable module names (``study --plugin``); importing one registers its entries.
    environment : bool
        Also load the modules of the environment variable :data:`ENV`.
    entry_points : bool
        Also load the entry points of installed packages in the group :data:`GROUP`.

    Returns
    -------
    tuple of Plugin
        Every plugin loaded in this process so far (a plugin loads once).

    Raises
    ------
    PluginError
        For a module that cannot be imported (``plugin: cannot import 'x': ...``), an entry
        point that cannot be loaded or whose callable raises, or one that is neither a module
        nor a callable.
    """
    if entry_points:
        for ep in sorted(metadata.entry_points(group=GROUP), key=lambda e: e.name):
            _load_entry_point(ep)
    if environment:
        for name in environment_modules():
            _load_module(name, "environment")
    for name in modules:
        _load_module(name, "option")
    return loaded()


def loaded() -> tuple[Plugin, ...]:
    """The plugins loaded in this process, in loading order."""
    return tuple(_LOADED.values())


def export_to_environment(modules: Iterable[str]) -> None:
    """Add ``modules`` to :data:`ENV`, so that the processes this one starts load them."""
    names = environment_modules()
    names += [m.strip() for m in modules if m.strip() and m.strip() not in names]
    if names:
        os.environ[ENV] = ",".join(names)


def cache_key() -> list[dict[str, str]]:
    """The loaded plugins as the cache key of a step records them.

    Name, target, distribution and digest: the same plugin from ``--plugin`` or from
    :data:`ENV` gives the same key, a changed one another.
    """
    return [{k: v for k, v in p.to_dict().items() if k != "source"} for p in loaded()]
