"""``study results``: the README's measured tables (docs/RESULTS.md) from a study folder.

A thin shell over :func:`reports.builder.build_results`: nothing is simulated, every
number comes from the result files; the header names the commit and machine of the run.
"""

from __future__ import annotations

import argparse

from suspension_study.reports.builder import build_results


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "results",
        help="write the measured tables (docs/RESULTS.md) from a study folder",
        description="Write the measured tables of a 'study run' folder as Markdown: best "
        "controller per road and metric, the force loop, the paper's designs against the "
        "corrected ones, the tuned results, Monte Carlo stability and limit exceedance, "
        "hydraulic power, ideal against default sensors, and the wall time of every step, "
        "with the commit and machine of the run. Nothing is "
        "simulated; re-run it after every study run so the numbers never go stale.",
    )
    p.add_argument("--from", dest="source", required=True, metavar="DIR", help="study folder")
    p.add_argument(
        "--out",
        default="docs/RESULTS.md",
        metavar="FILE",
        help="Markdown file (default: %(default)s)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    path = build_results(args.source, args.out)
    print(f"wrote {path}")
    return 0
