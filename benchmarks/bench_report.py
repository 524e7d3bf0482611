"""Cost of the report step: cold and warm figure cache, against drawing and printing in turn.

On one study folder, side by side in one process (CPU seconds of this process and of the
processes it forked, ``os.times``, so a busy machine inflates the wall time but not these;
the load average is printed). Each row is run ``--repeat`` times; the best and the median
wall time are printed (the machine is shared: the best is the nearest to a quiet one):

1. the obvious alternative: every figure drawn in this process (SVG and PNG), then the PDF
   printed by WeasyPrint in this process;
2. ``build_report`` with an empty cache (figures and control views) and ``workers=1``:
   figures drawn here, PNGs first; the PDF printed in its own process while the SVGs are
   drawn;
3. the same with the figures drawn in 2 forked workers (the default on 2 CPUs);
4. ``build_report`` again (every figure from the cache; the views from their cache);
5. WeasyPrint on the report's PDF variant (PNG figures) against the same document with
   the inline SVG figures (what the PDF held before).

    .venv/bin/python benchmarks/bench_report.py --from OUT/study [--repeat 3] [--markdown FILE]

``--markdown`` also writes the table, with the commit, machine and load, as Markdown
(docs/report_timing.md is written so).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path


def _cpu_now() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _cpu(fn) -> tuple[float, float, object]:
    c0, w0 = _cpu_now(), time.time()
    out = fn()
    return _cpu_now() - c0, time.time() - w0, out


def main(argv: list[str] | None = None) -> int:
    """Print the timing table; returns 0."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="source", required=True, help="study folder (study run)")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each build (default 1)")
    ap.add_argument("--markdown", metavar="FILE", help="also write the table as Markdown")
    args = ap.parse_args(argv)
    from suspension_study.reports.builder import (
        _attach_views,
        _figure_key_base,
        build_report,
        git_commit,
        machine_description,
        report_context,
        section_keys,
    )
    from suspension_study.reports.html.document import build_documents
    from suspension_study.reports.loader import load_study
    from suspension_study.reports.pdf import render_pdf
    from suspension_study.reports.view_data import CACHE

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "study"
        shutil.copytree(args.source, root, ignore=shutil.ignore_patterns("report", CACHE))
        load0 = ", ".join(f"{v:.2f}" for v in os.getloadavg())
        print(f"load average at the start: {load0}")

        def documents(workers: int):
            study = load_study(root, exclude=(root / "report",))
            _attach_views(study)
            return build_documents(
                study,
                report_context(study, root),
                cache=root / CACHE / "figures",
                key_base=_figure_key_base(),
                section_keys=section_keys(study),
                workers=workers,
            )

        def in_turn() -> None:
            render_pdf(documents(1).pdf)

        builds = (
            ("figures here, then the PDF here", True, in_turn),
            ("build_report, cold, workers=1", True, lambda: build_report(root, workers=1)),
            ("build_report, cold, workers=2", True, lambda: build_report(root, workers=2)),
            ("build_report, warm cache", False, lambda: build_report(root, workers=2)),
        )
        rows = []
        quiet = io.StringIO()
        with contextlib.redirect_stdout(quiet):
            build_report(root, workers=2)  # imports done, fonts found: as in study run's step
        for label, cold, fn in builds:
            cpus, walls = [], []
            for _ in range(max(1, args.repeat)):
                if cold:  # the figures and the control views computed again
                    shutil.rmtree(root / CACHE, ignore_errors=True)
                with contextlib.redirect_stdout(quiet):
                    cpu, wall, _ = _cpu(fn)
                cpus.append(cpu)
                walls.append(wall)
            rows.append((label, min(cpus), min(walls), statistics.median(walls)))
        docs = documents(2)
        cpu_png, wall_png, _ = _cpu(lambda: render_pdf(docs.pdf))
        cpu_svg, wall_svg, _ = _cpu(lambda: render_pdf(docs.html))
    table = [
        *rows,
        ("WeasyPrint, PNG figures", cpu_png, wall_png, None),
        ("WeasyPrint, SVG figures", cpu_svg, wall_svg, None),
    ]
    print(f"{'':34s} {'CPU [s]':>8s} {'best wall [s]':>14s} {'median [s]':>11s}")
    for name, cpu, wall, med in table:
        tail = f" {med:11.2f}" if med is not None else ""
        print(f"{name:34s} {cpu:8.2f} {wall:14.2f}{tail}")
    ratios = (
        f"best cold wall, in turn / default: {rows[0][2] / rows[2][2]:.2f}; "
        f"workers=1 / workers=2: {rows[1][2] / rows[2][2]:.2f}; "
        f"cold / warm: {rows[2][2] / rows[3][2]:.2f}; "
        f"SVG / PNG PDF CPU: {cpu_svg / cpu_png:.2f}"
    )
    print(ratios)
    load1 = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"load average at the end: {load1}")
    if args.markdown:
        lines = [
            "# Report step timing",
            "",
            f"Generated by `benchmarks/bench_report.py --from {args.source} --repeat "
            f"{args.repeat}` at commit `{git_commit()}` on {machine_description()}; load "
            f"average {load0} at the start, {load1} at the end. CPU: this process and the "
            "processes it forked; wall: best (and median) of the repeats.",
            "",
            "| build | CPU [s] | best wall [s] | median wall [s] |",
            "| --- | ---: | ---: | ---: |",
            *(
                f"| {name} | {cpu:.2f} | {wall:.2f} | {'' if med is None else f'{med:.2f}'} |"
                for name, cpu, wall, med in table
            ),
            "",
            ratios + ".",
        ]
        out = Path(args.markdown)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text("\n".join(lines) + "\n")
        os.replace(tmp, out)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
