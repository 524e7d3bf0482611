"""The ``study`` command line: the parser, the entry point and the in-process executor.

This is the composition root: it imports the ``cmd_*`` modules (no command imports another
command or this module) and hands ``study run`` the executor that runs its steps. A command
line naming one subcommand imports that command's module only (``study report`` does not
load the tuning, the Monte Carlo or the C export); ``study --help`` and anything else
imports them all. The plugins (:mod:`study.plugins`: entry points, ``$SUSPENSION_STUDY_PLUGINS``
and the global ``--plugin`` options before the subcommand) are loaded before the parser is
built, so the names they register are in its choices and help.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import sys
import traceback
from types import ModuleType

import suspension_study
from suspension_study.models.controllers import ControllerError
from suspension_study.models.parameters import ParameterError
from suspension_study.models.roads import RoadError
from suspension_study.models.sensors import SensorError
from suspension_study.study import plugins
from suspension_study.study.cli.common import common_options
from suspension_study.study.errors import RunFailed, UserError, describe_os_error
from suspension_study.study.infra import signals

#: Subcommand -> its module in suspension_study.study.cli (each has ``register(subparsers,
#: parents)``), in the order ``study --help`` lists them.
COMMANDS: dict[str, str] = {
    "simulate": "cmd_simulate",
    "compare": "cmd_compare",
    "force-tracking": "cmd_force_tracking",
    "optimize": "cmd_optimize",
    "export": "cmd_export",
    "linear": "cmd_linear",
    "montecarlo": "cmd_montecarlo",
    "tradeoff": "cmd_tradeoff",
    "run": "cmd_run",
    "report": "cmd_report",
    "sweep": "cmd_sweep",
    "identify": "cmd_identify",
    "results": "cmd_results",
}


def command_module(name: str) -> ModuleType:
    """The module of subcommand ``name`` (imported now)."""
    return importlib.import_module(f"suspension_study.study.cli.{COMMANDS[name]}")


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``study`` parser; with ``only`` (a subcommand), with that subcommand alone."""
    parser = _Parser(
        prog="study",
        description="Optimisation and robustness studies of active quarter-car suspensions: "
        "AF-AFC (Mailah & Priyandoko 2007), LQR, skyhook and passive, on one symbolic "
        "CasADi closed loop. All inputs and outputs in SI units.",
    )
    parser.add_argument(
        "--version", action="version", version=f"%(prog)s {suspension_study.__version__}"
    )
    parser.add_argument(
        "--plugin",
        action="append",
        default=[],
        dest="_plugins",
        metavar="NAME",
        help="import the plugin module NAME first, which registers controllers, roads, "
        f"scenarios or costs (repeatable; also the comma-separated ${plugins.ENV}; the "
        f"installed packages' entry points of the group '{plugins.GROUP}' are always "
        "loaded)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    parents = [common_options()]
    for name in [only] if only in COMMANDS else COMMANDS:
        command_module(name).register(sub, parents)
    if "run" in sub.choices:
        run = command_module("run").run
        sub.choices["run"].set_defaults(
            func=functools.partial(run, execute=execute, parse=parse_step)
        )
    return parser


def _parser_for(argv: list[str]) -> argparse.ArgumentParser:
    """The parser for ``argv``: its subcommand's alone when it names one after the global
    options."""
    command = _global_options(argv)[1]
    return build_parser(command if command in COMMANDS else None)


def _global_options(argv: list[str]) -> tuple[list[str], str | None]:
    """The ``--plugin`` modules before the subcommand, and the subcommand (or ``None``).

    Read before the parser is built, so that what the plugins register is in its choices;
    ``--plugin`` may be abbreviated as argparse allows (``--plug``).
    """
    modules: list[str] = []
    i = 0
    while i < len(argv):
        token = argv[i]
        option, eq, value = token.partition("=")
        if len(option) >= 3 and "--plugin".startswith(option):
            if eq:
                modules.append(value)
            elif i + 1 < len(argv):
                modules.append(argv[i + 1])
                i += 1
            i += 1
        elif token.startswith("-"):
            i += 1
        else:
            return modules, token
    return modules, None


def load_plugins(argv: list[str]) -> int:
    """Load the plugins (entry points, ``$SUSPENSION_STUDY_PLUGINS``, ``--plugin``); 0 or 2.

    The ``--plugin`` modules are added to the environment variable, so that the processes a
    command starts load them too.
    """
    modules = _global_options(argv)[0]
    try:
        plugins.load_plugins(modules)
    except plugins.PluginError as exc:
        sys.stderr.write(f"study: error: {exc}\n")
        return 2
    plugins.export_to_environment(modules)
    return 0


def subcommands() -> dict[str, argparse.ArgumentParser]:
    """The subcommands and their parsers."""
    parser = build_parser()
    (action,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _dispatch(args: argparse.Namespace, argv: list[str]) -> tuple[int, str]:
    """Run the parsed command; map user errors to exit 2 and failed runs to exit 1."""
    args._argv = ["study", *argv]  # the manifest records the command that produced it
    try:
        return int(args.func(args) or 0), ""
    except (UserError, ParameterError, RoadError, ControllerError, SensorError) as exc:
        sys.stderr.write(f"study {args.command}: error: {exc}\n")
        return 2, str(exc)
    except RunFailed as exc:
        sys.stderr.write(f"study {args.command}: failed: {exc}\n")
        return 1, str(exc)
    except OSError as exc:  # full disk, read-only folder, quota: the run is not published
        signals.check()  # a signal came first (see below)
        msg = describe_os_error(exc)
        sys.stderr.write(f"study {args.command}: failed: {msg}\n")
        return 1, msg
    except Exception:
        # a signal that CasADi swallowed can break the computation after it (an empty result
        # where numbers were due: numpy's LinAlgError in a SIGTERM test run): the signal, not
        # that error, is what happened
        signals.check()
        raise


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code.

    0 ok, 1 run failed (or a file could not be written), 2 bad input, 130 Ctrl-C (SIGINT),
    143 SIGTERM. An interrupted command writes nothing new (its staging folder is removed).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    command = "study"
    try:
        code = load_plugins(argv)
        if code:
            return code
        args = _parser_for(argv).parse_args(argv)
        command = f"study {args.command}"
        code = _dispatch(args, argv)[0]
        signals.check()  # a signal swallowed on the way (CasADi) still stops with its code
        return code
    except KeyboardInterrupt as exc:
        signals.handled()
        notes = getattr(exc, "__notes__", None)
        what = notes[-1] if notes else "nothing new written"
        sys.stderr.write(f"{command}: interrupted ({_signal_name(exc)}); {what}\n")
        return signals.exit_code(exc)


def _signal_name(exc: BaseException) -> str:
    return "SIGTERM" if signals.exit_code(exc) == 143 else "SIGINT"


def parse_step(argv: list[str]) -> argparse.Namespace:
    """The parsed command line of a ``study run`` step (every default filled in; for the
    sizes of the ETA)."""
    return _parser_for(list(argv)).parse_args(argv)


def execute(argv: list[str]) -> tuple[int, str]:
    """Run ``study ARGV`` in this process; returns (exit code, one-line message).

    Used by ``study run`` for its steps: the Namespace comes from the real parser, so every
    default is the command's own. Unlike :func:`main`, an unexpected exception is printed
    and returned as exit code 1 (a bug in one step must not stop the others); Ctrl-C still
    propagates.
    """
    try:
        try:
            args = _parser_for(list(argv)).parse_args(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 2
            return code, "invalid arguments (see the message above)"
        try:
            return _dispatch(args, list(argv))
        except (KeyboardInterrupt, SystemExit):
            raise
        except Exception as exc:  # a bug in a step must not stop the other steps
            traceback.print_exc()
            return 1, f"internal error: {type(exc).__name__}: {exc}"
    finally:
        sys.stdout.flush()
        sys.stderr.flush()


if __name__ == "__main__":
    raise SystemExit(main())
