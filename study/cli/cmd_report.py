"""``study report``: report.html and report.pdf from the results in a study folder.

A thin shell over :func:`reports.builder.build_report`: exit 2 for a folder without
results or one whose results come from different parameter sets.
"""

from __future__ import annotations

import argparse

from suspension_study.reports.builder import build_report


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "report",
        help="build report.html and report.pdf from the results in a study folder",
        description="Build the study report from whatever results exist in --from (the "
        "folder of 'study run', or any folder whose subfolders hold results of force-tracking, "
        "optimize, compare, linear and montecarlo): one self-contained report.html (figures "
        "inline as SVG, no network needed) and report.pdf (the same content, A4). Sections "
        "without results are listed with the command that would produce them. Nothing is "
        "simulated.",
    )
    p.add_argument("--from", dest="source", required=True, metavar="DIR", help="study folder")
    p.add_argument(
        "--out", default=None, metavar="DIR", help="report folder (default: <from>/report)"
    )
    p.add_argument(
        "--no-pdf", action="store_true", help="write report.html only (no WeasyPrint needed)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    written = build_report(args.source, args.out, pdf=not args.no_pdf)
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0
