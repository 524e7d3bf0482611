"""The ``study`` command line: the top layer, above the API.

- :mod:`.root`: the composition root (the parser, :func:`main`, the in-process executor
  handed to ``study run``, the ``COMMANDS`` table);
- :mod:`.entry`: the console script (signal handlers first, then the imports);
- :mod:`.common`: options and checks the commands share;
- ``cmd_<name>.py``: one thin shell per subcommand.

This package is light: importing it (as the console script does, before its signal
handlers are installed) loads nothing; the names of :mod:`.root` (``main``, ``execute``,
``build_parser``, ...) are read from it on first use.
"""

from __future__ import annotations

import importlib as _importlib
import importlib.util as _util


def __getattr__(name: str):
    if name.startswith("__"):
        raise AttributeError(name)
    if _util.find_spec(f"{__name__}.{name}") is not None:  # a submodule (cmd_*, common, ...)
        return _importlib.import_module(f"{__name__}.{name}")
    return getattr(_importlib.import_module(f"{__name__}.root"), name)
