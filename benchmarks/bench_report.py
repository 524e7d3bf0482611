"""Cost of the report step: cold and warm figure cache, and the PDF with SVG or PNG figures.

On one study folder, side by side in one process (CPU seconds of this process and of the
figure workers it forked, ``os.times``, so a busy machine inflates the wall time but not
these; the load average is printed):

1. ``build_report`` with an empty cache (every figure drawn, SVG and PNG twin, and the
   control views computed), figures drawn in this process (``workers=1``);
2. the same with the figures drawn in 2 forked processes (the default on 2 CPUs): the
   CPU time is about the same, the wall time is what parallel drawing saves;
3. ``build_report`` again (every figure from the cache; the views from their cache);
4. WeasyPrint on the report's PDF variant (PNG figures) against the same document with
   the inline SVG figures (what the PDF held before).

    .venv/bin/python benchmarks/bench_report.py --from OUT/study
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import shutil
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
    args = ap.parse_args(argv)
    from suspension_study.reports.html.document import build_documents
    from suspension_study.reports.loader import load_study
    from suspension_study.reports.pdf import render_pdf
    from suspension_study.study.report_builder import (
        _attach_views,
        _figure_key_base,
        build_report,
        report_context,
        section_keys,
    )
    from suspension_study.study.report_data import CACHE

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "study"
        shutil.copytree(args.source, root, ignore=shutil.ignore_patterns("report", CACHE))
        print(f"load average at the start: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
        rows = []
        quiet = io.StringIO()
        for label, workers, cold in (
            ("cold cache, 1 process", 1, True),
            ("cold cache, 2 workers", 2, True),
            ("warm cache", 2, False),
        ):
            if cold:
                shutil.rmtree(root / CACHE, ignore_errors=True)
            with contextlib.redirect_stdout(quiet):
                cpu, wall, _ = _cpu(
                    lambda w=workers: build_report(root, root / "report", pdf=True, workers=w)
                )
            rows.append((f"build_report, {label}", cpu, wall))
        study = load_study(root, exclude=(root / "report",))
        _attach_views(study)
        docs = build_documents(
            study,
            report_context(study, root),
            cache=root / CACHE / "figures",
            key_base=_figure_key_base(),
            section_keys=section_keys(study),
        )
        cpu_png, wall_png, _ = _cpu(lambda: render_pdf(docs.pdf))
        cpu_svg, wall_svg, _ = _cpu(lambda: render_pdf(docs.html))
        rows += [
            ("WeasyPrint, PNG figures", cpu_png, wall_png),
            ("WeasyPrint, SVG figures", cpu_svg, wall_svg),
        ]
    print(f"{'':34s} {'CPU [s]':>8s} {'wall [s]':>9s}")
    for name, cpu, wall in rows:
        print(f"{name:34s} {cpu:8.2f} {wall:9.2f}")
    print(
        f"cold wall, 1 process / 2 workers: {rows[0][2] / rows[1][2]:.2f}; "
        f"cold / warm CPU: {rows[1][1] / rows[2][1]:.2f}; "
        f"SVG / PNG PDF CPU: {cpu_svg / cpu_png:.2f}"
    )
    print(f"load average at the end: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
