"""Shared pieces of the report: sections, context, escaping, number formats, tables, figures."""

from __future__ import annotations

import base64
import contextlib
import hashlib
import html
import io
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import matplotlib

matplotlib.use("Agg")
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from suspension_study.models import registry
from suspension_study.reports.loader import finite

#: Report sections: (id, number, title).
SECTIONS: tuple[tuple[str, int, str], ...] = (
    ("summary", 1, "Summary"),
    ("setup", 2, "Setup"),
    ("force-tracking", 3, "Force tracking"),
    ("time-responses", 4, "Time responses"),
    ("optimisation", 5, "Optimisation"),
    ("linear", 6, "Linear analysis"),
    ("monte-carlo", 7, "Monte Carlo"),
    ("sensors-power", 8, "Sensors and power"),
    ("reproducibility", 9, "Reproducibility"),
)


#: Metrics of the comparison tables (all are in metrics.json).
COMPARE_METRICS: tuple[str, ...] = (
    "rms_body_acc",
    "iso2631_awk",
    "peak_body_disp",
    "peak_susp_defl",
    "rms_tyre_defl",
    "max_dyn_tyre_load_ratio",
    "peak_force",
)


#: Short column titles of the metrics.
SHORT_LABELS: dict[str, str] = {
    "rms_body_acc": "RMS body acc.",
    "iso2631_awk": "a_w (ISO 2631)",
    "peak_body_disp": "peak body disp.",
    "peak_susp_defl": "peak susp. defl.",
    "rms_tyre_defl": "RMS tyre defl.",
    "max_dyn_tyre_load_ratio": "max tyre load / static",
    "peak_force": "peak force",
    "peak_body_acc": "peak body acc.",
    "rms_susp_defl": "RMS susp. defl.",
    "peak_tyre_defl": "peak tyre defl.",
    "rms_force": "RMS force",
    "vdv": "VDV",
}


#: Monte Carlo metrics with distributions in the report (body, comfort, travel, tyre load).
MC_METRICS: tuple[str, ...] = (
    "rms_body_acc",
    "iso2631_awk",
    "peak_susp_defl",
    "max_dyn_tyre_load_ratio",
)


#: Step of ``study run`` -> report section it feeds.
STEP_SECTIONS: dict[str, str] = {
    "force": "force-tracking",
    "optimize": "optimisation",
    "linear": "linear",
    "montecarlo": "monte-carlo",
    "sensors-compare": "sensors-power",
    "sensors-linear": "sensors-power",
    "report": "reproducibility",
}


#: Most points per line of a time-series figure (extremes of each bucket kept).
MAX_POINTS = 1200


@dataclass(frozen=True)
class Missing:
    """A section (or part of one) without results, and the command that would produce it.

    Attributes
    ----------
    section : str
        Section id (:data:`SECTIONS`).
    what : str
        What is missing.
    command : str
        The command that would produce it (empty if none is available).
    """

    section: str
    what: str
    command: str = ""


@dataclass
class ReportContext:
    """Facts the report needs from the model side, as plain data.

    Attributes
    ----------
    param_units, param_descriptions : dict
        Unit and meaning of every plant parameter.
    parameter_sets : dict
        Named parameter set -> ``{"values": {...}, "provenance": {...}}``.
    metric_units, metric_descriptions : dict
        Unit and meaning of every ride metric.
    controllers : dict
        Controller -> ``{"summary": str, "gains": [{name, default, unit, description,
        tunable}, ...]}``.
    missing : list of Missing
    title : str
    generated_at : str
    builder_versions : dict
        Versions of the packages that built the report.
    """

    param_units: dict[str, str] = field(default_factory=dict)
    param_descriptions: dict[str, str] = field(default_factory=dict)
    parameter_sets: dict[str, dict[str, Any]] = field(default_factory=dict)
    metric_units: dict[str, str] = field(default_factory=dict)
    metric_descriptions: dict[str, str] = field(default_factory=dict)
    controllers: dict[str, dict[str, Any]] = field(default_factory=dict)
    missing: list[Missing] = field(default_factory=list)
    title: str = "Active quarter-car suspension study"
    generated_at: str = ""
    builder_versions: dict[str, str] = field(default_factory=dict)


def esc(text: Any) -> str:
    """HTML-escaped text."""
    return html.escape(str(text), quote=True)


class Raw(str):
    """A string that is already HTML (not escaped again by :func:`table`)."""


def fmt(v: Any, sig: int = 4) -> str:
    """A number in ``sig`` significant digits; '-' for missing or non-finite values."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(x):
        return "-" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return f"{x:.{sig}g}"


def pct_change(value: float, ref: float) -> float:
    """Change of ``value`` against ``ref`` in %, NaN when ``ref`` is 0 or missing."""
    if not (finite(value) and finite(ref)) or ref == 0:
        return float("nan")
    return 100.0 * (value - ref) / ref


def fmt_pct(p: float) -> str:
    """A signed percentage ('+7 %', '-12 %')."""
    if not finite(p):
        return ""
    digits = 1 if abs(p) < 10 else 0
    return f"{p:+.{digits}f} %"


def name_of(controller: str) -> str:
    """Controller name for sentences."""
    return registry.label_of(controller)


def table(
    header: Sequence[str],
    rows: Iterable[Sequence[Any]],
    caption: str = "",
    cls: str = "",
    align_first: bool = True,
) -> str:
    """An HTML table; numbers are formatted with :func:`fmt` and right-aligned.

    Parameters
    ----------
    header : column titles
    rows : rows of cells (str, number, None or :class:`Raw` HTML)
    caption : str
    cls : str
        Extra CSS class.
    align_first : bool
        Left-align the first column.
    """
    out = [f'<div class="table-wrap"><table class="{esc(cls)}">']
    if caption:
        out.append(f"<caption>{esc(caption)}</caption>")
    out.append("<thead><tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr></thead>")
    out.append("<tbody>")
    for row in rows:
        cells = []
        for i, v in enumerate(row):
            if isinstance(v, Raw):
                content, num = str(v), False
            elif isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool):
                content, num = esc(fmt(v)), True
            elif v is None:
                content, num = "-", True
            else:
                content, num = esc(v), False
            klass = ' class="num"' if num and not (i == 0 and align_first) else ""
            cells.append(f"<td{klass}>{content}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table></div>")
    return "".join(out)


def note(text: str, kind: str = "missing") -> str:
    """A highlighted note box (``missing``, ``fail`` or ``info``)."""
    return f'<div class="note {esc(kind)}">{text}</div>'


_ID_REFS = re.compile(r'(\bid="|url\(#|href="#)([^")]+)')


class Figures:
    """Turns matplotlib figures into numbered inline SVG figures, each with a PNG twin.

    The HTML shows the SVG; the PDF (:meth:`pdf_document`) shows the PNG at
    :data:`PNG_DPI`, which WeasyPrint lays out with 2.4x less CPU than an SVG of many
    ticks (benchmarks/bench_report.py). With a ``cache`` folder, :meth:`safe` keys every
    figure by ``key_base`` (code and builder versions), the current section's input
    digest (:attr:`section_key`, set by the document builder), its caption and its place
    in the section, and reuses the stored SVG and PNG instead of drawing when the key is
    unchanged.

    Figures that are not in the cache are drawn by :meth:`resolve`, after every section
    has been written (:meth:`safe` returns a placeholder meanwhile): in ``workers``
    processes forked from this one (the figure functions and their data are inherited,
    nothing is pickled but the SVG and PNG coming back), or here when ``workers`` is 1 or
    the platform cannot fork.
    """

    def __init__(self, cache: Path | None = None, key_base: str = "", workers: int = 1) -> None:
        self.count = 0
        self.captions: list[str] = []
        self.cache = cache
        self.key_base = key_base
        self.workers = max(1, int(workers))
        self.section_key = ""
        self.section_count = 0
        self.used: set[str] = set()
        self.hits = 0
        self._png: dict[str, str] = {}
        self._pending: list[_Job] = []

    def start_section(self, key: str) -> None:
        """Begin a section whose figures depend on inputs with digest ``key``."""
        self.section_key = key
        self.section_count = 0

    @staticmethod
    def render(fig: plt.Figure) -> tuple[str, bytes]:
        """(SVG text from ``<svg``, PNG bytes) of ``fig``, fitted to the page; closes it.

        The tight bounding box is the one the fitting measured last, given to both
        ``savefig`` calls, and the layout engine that ``tight_layout`` leaves behind is
        removed (the layout is done): otherwise each format would draw the figure once more
        to lay it out and measure it.
        """
        try:
            _, box = fit_to_page_box(fig)
            box = box.padded(SAVE_PAD_IN)
            with contextlib.suppress(RuntimeError):  # (an incompatible colorbar layout)
                fig.set_layout_engine(None)
            buf = io.StringIO()
            with plt.rc_context({"svg.fonttype": "none", "svg.hashsalt": "fig"}):
                fig.savefig(buf, format="svg", bbox_inches=box, metadata={"Date": None})
            png = io.BytesIO()
            fig.savefig(png, format="png", dpi=PNG_DPI, bbox_inches=box)
        finally:
            plt.close(fig)
        text = buf.getvalue()
        return text[text.index("<svg") :], png.getvalue()

    def _markup(self, number: int, svg: str, png: bytes, caption: str, wide: bool) -> str:
        uid = f"f{number}"
        text = _ID_REFS.sub(lambda m: f"{m.group(1)}{uid}-{m.group(2)}", svg)
        head, rest = text.split(">", 1)
        head = re.sub(r'\s(width|height)="[^"]*"', "", head)
        text = f'{head} role="img" aria-label="{esc(caption)}" data-uid="{uid}">{rest}'
        self._png[uid] = base64.b64encode(png).decode("ascii")
        klass = "fig wide" if wide else "fig"
        return (
            f'<figure class="{klass}" id="figure-{number}" data-figure="{number}">'
            f"{text}<figcaption><b>Figure {number}.</b> {esc(caption)}</figcaption></figure>"
        )

    def _key(self, caption: str) -> str:
        self.section_count += 1
        h = hashlib.sha256()
        for part in (self.key_base, self.section_key, caption, str(self.section_count)):
            h.update(part.encode())
            h.update(b"\0")
        return h.hexdigest()[:24]

    def safe(self, make: Callable[[], plt.Figure], caption: str, wide: bool = True) -> str:
        """A numbered figure (markup, or a placeholder until :meth:`resolve`).

        A figure that cannot be drawn becomes a note instead, and keeps its number.
        """
        key = self._key(caption)
        self.count += 1
        self.captions.append(caption)
        if self.cache is not None:
            try:
                svg = (self.cache / f"{key}.svg").read_text()
                png = (self.cache / f"{key}.png").read_bytes()
            except OSError:
                pass
            else:
                self.used.add(key)
                self.hits += 1
                return self._markup(self.count, svg, png, caption, wide)
        job = _Job(self.count, key, make, caption, wide)
        self._pending.append(job)
        return job.token

    @property
    def pending(self) -> int:
        """Number of figures waiting for :meth:`resolve`."""
        return len(self._pending)

    def drop_pending(self, keep: int) -> None:
        """Forget the waiting figures after the first ``keep`` (their section failed)."""
        del self._pending[keep:]

    def resolve(self, document: str) -> str:
        """``document`` with the placeholders of :meth:`safe` replaced by the drawn figures."""
        jobs, self._pending = self._pending, []
        if not jobs:
            return document
        drawn = _draw_all(jobs, self.workers)
        parts = {}
        for job, (svg, png, error) in zip(jobs, drawn, strict=True):
            if error:
                parts[job.token] = note(f"Figure not drawn ({esc(job.caption)}): {esc(error)}")
                continue
            self._store(job.key, svg, png)
            parts[job.token] = self._markup(job.number, svg, png, job.caption, job.wide)
        return _PLACEHOLDER.sub(lambda m: parts.get(m.group(0), m.group(0)), document)

    def _store(self, key: str, svg: str, png: bytes) -> None:
        if self.cache is None:
            return
        try:
            self.cache.mkdir(parents=True, exist_ok=True)
            for path, data in (
                (self.cache / f"{key}.svg", svg.encode()),
                (self.cache / f"{key}.png", png),
            ):
                tmp = path.with_suffix(path.suffix + ".tmp")
                tmp.write_bytes(data)
                tmp.replace(path)
            self.used.add(key)
        except OSError:
            pass  # a read-only cache only costs the drawing next time

    def prune(self) -> None:
        """Delete cached figures this build did not use (the cache holds one build)."""
        if self.cache is None or not self.cache.is_dir():
            return
        for f in self.cache.iterdir():
            if f.name.split(".", 1)[0] not in self.used:
                f.unlink(missing_ok=True)

    def pdf_document(self, document: str) -> str:
        """``document`` with every inline SVG replaced by its PNG twin (for the PDF)."""

        def swap(m: re.Match) -> str:
            uid = re.search(r'data-uid="([^"]+)"', m.group(0)[:2000])
            data = self._png.get(uid.group(1)) if uid else None
            if data is None:
                return m.group(0)
            label = re.search(r'aria-label="([^"]*)"', m.group(0)[:4000])
            alt = label.group(1) if label else ""
            return f'<img class="figpng" alt="{alt}" src="data:image/png;base64,{data}">'

        return _SVG_BLOCK.sub(swap, document)


_PLACEHOLDER = re.compile(r"\x00figure-[0-9]+\x00")


@dataclass
class _Job:
    """A figure to draw: its number, cache key, figure function, caption and width."""

    number: int
    key: str
    make: Callable[[], plt.Figure]
    caption: str
    wide: bool

    @property
    def token(self) -> str:
        return f"\x00figure-{self.number}\x00"


#: The jobs of the :func:`_draw_all` in progress (read by the forked workers).
_JOBS: list[_Job] = []


def _draw_one(index: int) -> tuple[str, bytes, str]:
    """(SVG, PNG, '') of job ``index`` of :data:`_JOBS`, or ('', b'', error text)."""
    from suspension_study.reports.layout import deferred

    try:
        with deferred():  # laid out once, by fit_to_page, at the size it prints at
            fig = _JOBS[index].make()
        return (*Figures.render(fig), "")
    except Exception as exc:  # a figure that cannot be drawn must not stop the report
        plt.close("all")
        return "", b"", f"{type(exc).__name__}: {exc}"


def _draw_all(jobs: list[_Job], workers: int) -> list[tuple[str, bytes, str]]:
    """Draw ``jobs`` in ``workers`` forked processes (here when 1 or fork is unavailable)."""
    import multiprocessing as mp

    _JOBS[:] = jobs
    try:
        n = min(workers, len(jobs))
        if n <= 1 or "fork" not in mp.get_all_start_methods():
            return [_draw_one(i) for i in range(len(jobs))]
        pool = mp.get_context("fork").Pool(n, initializer=_worker_signals)
        try:
            drawn = pool.map(_draw_one, range(len(jobs)), chunksize=1)
            pool.close()
        finally:
            pool.terminate()  # at once on Ctrl-C or an error; the workers are done otherwise
            pool.join()
        return drawn
    finally:
        _JOBS.clear()


def _worker_signals() -> None:
    """A drawing worker ends on SIGTERM and leaves Ctrl-C to its parent (which stops it)."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


#: Width of the PDF's text column (A4 less the 13 mm margins), pt.
PAGE_WIDTH_PT: float = (210.0 - 26.0) / 25.4 * 72.0
#: Smallest text size of a figure as printed (after scaling to the text column), pt.
MIN_TEXT_PT: float = 7.0
#: Texts of a figure smaller than this are enlarged to it before fitting, pt.
MIN_FONT_PT: float = 8.0


#: ``savefig(bbox_inches="tight")`` pads the bounding box by this on every side, in.
SAVE_PAD_IN: float = 0.1
#: Size of a mathtext superscript relative to its text (``10^{2}`` tick labels).
SUPERSCRIPT: float = 0.7


def _smallest_glyph(t: Any) -> float:
    """Smallest glyph size of a text, pt (mathtext superscripts are smaller)."""
    text = t.get_text()
    return t.get_fontsize() * (SUPERSCRIPT if "$" in text and "^" in text else 1.0)


def fit_to_page(fig: plt.Figure) -> float:
    """Make every text of ``fig`` at least :data:`MIN_TEXT_PT` when printed.

    See :func:`fit_to_page_box`; returns the smallest text size as printed, pt.
    """
    return fit_to_page_box(fig)[0]


def fit_to_page_box(fig: plt.Figure) -> tuple[float, Any]:
    """Make every text of ``fig`` at least :data:`MIN_TEXT_PT` when printed.

    Texts below :data:`MIN_FONT_PT` are enlarged to it; a figure whose tight bounding box
    is wider than the text column would be scaled down when printed, so it is made
    narrower (its height kept within 15 %, layout redone) until its smallest text prints
    at :data:`MIN_TEXT_PT`.

    Returns
    -------
    tuple
        The smallest text size as printed (pt) and the figure's tight bounding box in
        inches as it is now (what ``savefig`` crops to, before padding).
    """
    from suspension_study.reports import layout

    renderer = fig.canvas.get_renderer()
    titles = [getattr(fig, "_suptitle", None), *(ax.title for ax in fig.axes)]
    for t in titles:
        if t is not None:
            t.set_wrap(True)  # a long title breaks into lines instead of widening the figure
    w0, h0 = fig.get_size_inches()

    def narrow(k: float) -> None:
        # narrower by k; the height follows, but never below 85 % of the original height
        w = fig.get_size_inches()[0] * k
        fig.set_size_inches(w, h0 * max(w / w0, 0.85))

    if layout.pending(fig):
        # not laid out yet (reports.layout.deferred): narrow it as a laid-out figure, which
        # fills its width, would be, then lay it out once at that size; the loop checks
        texts = _enlarge_small_texts(fig)
        smallest = min((_smallest_glyph(t) for t in texts), default=MIN_FONT_PT)
        printed = smallest * min(1.0, PAGE_WIDTH_PT / ((w0 + 2 * SAVE_PAD_IN) * 72.0))
        if printed < MIN_TEXT_PT - 0.01:
            narrow(printed / MIN_TEXT_PT * 0.97)
        layout.done(fig)
    printed = 0.0
    for _ in range(4):
        texts = _enlarge_small_texts(fig)
        bbox = fig.get_tightbbox(renderer)  # after the fonts: the box of the figure as saved
        smallest = min((_smallest_glyph(t) for t in texts), default=MIN_FONT_PT)
        width_pt = (bbox.width + 2 * SAVE_PAD_IN) * 72.0
        printed = smallest * min(1.0, PAGE_WIDTH_PT / width_pt)
        if printed >= MIN_TEXT_PT - 0.01:
            return printed, bbox
        narrow(printed / MIN_TEXT_PT * 0.97)
        with contextlib.suppress(Exception):  # a layout that cannot be redone stays as is
            fig.tight_layout()
    return printed, fig.get_tightbbox(renderer)


def _enlarge_small_texts(fig: plt.Figure) -> list[Any]:
    """Set every visible text below :data:`MIN_FONT_PT` to it; returns the visible texts."""
    from matplotlib.text import Text

    texts = [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]
    for t in texts:
        if t.get_fontsize() < MIN_FONT_PT:
            t.set_fontsize(MIN_FONT_PT)
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            for lab in axis.get_ticklabels(which="both"):
                if lab.get_fontsize() < MIN_FONT_PT:
                    axis.set_tick_params(which="both", labelsize=MIN_FONT_PT)
                    break
    return texts


#: Resolution of the PNG twins of the figures (the PDF's images), dots per inch.
PNG_DPI = 150

_SVG_BLOCK = re.compile(r"<svg\b.*?</svg>", re.S)


def road_label(road: Mapping[str, Any]) -> str:
    """A short description of a road from its manifest settings."""
    name = str(road.get("name", "?"))
    if name == "step":
        h = road.get("height")
        t = road.get("t_step")
        return f"step road ({fmt(100 * h, 3)} cm at {fmt(t, 3)} s)" if finite(h) else "step road"
    if name == "sine":
        a, f = road.get("amplitude"), road.get("frequency")
        if finite(a) and finite(f):
            return f"sine road ({fmt(100 * a, 3)} cm, {fmt(f, 3)} Hz)"
        return "sine road"
    if name == "bump":
        return f"bump road ({fmt(100 * road.get('height', float('nan')), 3)} cm)"
    if name == "iso8608":
        cls, v, seed = road.get("road_class"), road.get("speed"), road.get("seed")
        return f"ISO 8608 class {cls} road at {fmt(v, 3)} m/s (seed {seed})"
    return f"{name} road"


def _short_road(road: Mapping[str, Any]) -> str:
    name = str(road.get("name", "?"))
    if name == "iso8608":
        return f"ISO 8608 {road.get('road_class', '')}"
    return name


def _rel(value: float, ref: float, ref_name: str) -> str:
    d = pct_change(value, ref)
    if not finite(d):
        return ""
    if abs(d) < 0.5:
        return f"within 0.5 % of {ref_name}"
    digits = 1 if abs(d) < 10 else 0
    return f"{abs(d):.{digits}f} % {'below' if d < 0 else 'above'} {ref_name}"


#: The report's style sheet (screen and print rules), from ``report.css``.
CSS: str = (Path(__file__).parent / "report.css").read_text()
