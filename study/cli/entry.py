"""The ``study`` console script: signal handlers first, then the (slow) imports.

Importing the command line loads CasADi, pandas and matplotlib (a second or more); a
Ctrl-C or SIGTERM during that start-up ends with one line and exit 130/143, never a
traceback.
"""

from __future__ import annotations

import sys

from suspension_study.study.infra import signals


def main(argv: list[str] | None = None) -> int:
    """Install the signal handlers, import the command line and run it."""
    try:
        signals.install()
        from suspension_study.study.cli.root import main as cli_main
    except KeyboardInterrupt as exc:
        signals.handled()
        sys.stderr.write("study: interrupted during start-up\n")
        return signals.exit_code(exc)
    return cli_main(argv)
