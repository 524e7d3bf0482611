"""``study run``: the whole study (every step into its own subfolder), then the report.

A thin shell over :func:`study.pipeline.run_study` (the steps, their folders and the step
cache are described there).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from suspension_study.reports.builder import STUDY_REPORT
from suspension_study.study.cli.common import positive_float, positive_int
from suspension_study.study.pipeline import Executor, StudySpec, run_study


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "run",
        help="the whole study with defaults (every step), then the report",
        description="Run the complete study with defaults: force tracking; tuning of every "
        "controller; comparisons with nominal and tuned gains on the paper's step and sine "
        "and an ISO 8608 class C road at 20 m/s (seed 1), and the tuned gains on a bump road "
        "(not in the tuning set); linear analysis; Monte Carlo; the ISO-road comparison and "
        "the margins again with default sensors; coarse trade-off fronts (comfort against "
        "rattle space and road holding, every tunable controller) and the AFC-weight "
        "ablation; then "
        "build report.html and report.pdf in OUT/report. Each step writes into its own "
        "subfolder of OUT and is reused when its inputs have not changed (keyed by a hash "
        "of its inputs in OUT/<step>/.step.json). Exit code 1 if any step failed.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="study folder")
    p.add_argument(
        "--params",
        default="paper",
        metavar="NAME|FILE",
        help="plant parameter set: 'paper' (default), 'alleyne1995' or a TOML file of "
        "overrides (SI units)",
    )
    p.add_argument(
        "--n",
        type=positive_int,
        default=None,
        metavar="N",
        help="Monte Carlo samples (default 500; 8 with --quick)",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        default=None,
        metavar="S",
        help="length of each comparison, tuning and Monte Carlo scenario, s "
        "(default 5; 1 with --quick)",
    )
    p.add_argument(
        "--max-iter",
        type=positive_int,
        default=None,
        metavar="N",
        help="Ipopt iterations per controller (default: the optimize command's, 60; "
        "2 with --quick)",
    )
    p.add_argument(
        "--skip",
        default="",
        metavar="STEP[,STEP]",
        help="steps not to run: force, optimize, compare, compare-nominal, compare-tuned, "
        "a single compare-<kind>-<road>, linear, montecarlo, sensors (sensors-compare and "
        "sensors-linear), tradeoff, report",
    )
    p.add_argument(
        "--front-points",
        type=positive_int,
        default=None,
        metavar="N",
        help="points per trade-off front (default 6, the coarse fronts; study tradeoff alone "
        "defaults to 8)",
    )
    p.add_argument(
        "--rerun",
        nargs="?",
        const=True,
        default=False,
        metavar="STEP[,STEP]",
        help="run steps again even if their inputs have not changed: every step, or the "
        "steps named (as for --skip, and report); a step whose result files are missing or "
        "damaged is run again without it",
    )
    p.add_argument(
        "--no-jit",
        action="store_true",
        help="do not compile with the C compiler (CasADi's virtual machine)",
    )
    p.add_argument(
        "--no-pdf", action="store_true", help="write report.html only (no WeasyPrint needed)"
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a small study for tests: 1 s scenarios, 2 Ipopt iterations, 8 Monte Carlo "
        "samples in this process, no JIT",
    )
    p.set_defaults(func=run)


def spec_from_args(args: argparse.Namespace) -> StudySpec:
    """The plain-data study of the parsed options."""
    return StudySpec(
        out=Path(args.out),
        params=args.params,
        n=args.n,
        duration=args.duration,
        max_iter=args.max_iter,
        skip=args.skip,
        rerun=args.rerun,
        no_jit=args.no_jit,
        no_pdf=args.no_pdf,
        quick=args.quick,
        front_points=args.front_points,
    )


def run(args: argparse.Namespace, execute: Executor, parse: Any = None) -> int:
    """Run the study; ``execute`` runs one ``study`` command line and ``parse`` parses one
    (both from :mod:`study.cli`)."""
    return run_study(spec_from_args(args), execute, parse, report=STUDY_REPORT)
