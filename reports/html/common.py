"""Shared pieces of the report: sections, context, escaping, number formats, tables, figures."""

from __future__ import annotations

import base64
import hashlib
import html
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

from suspension_study.models import registry, roads
from suspension_study.reports.loader import finite

#: Report sections: (id, number, title).
SECTIONS: tuple[tuple[str, int, str], ...] = (
    ("summary", 1, "Summary"),
    ("setup", 2, "Setup"),
    ("force-tracking", 3, "Force tracking"),
    ("time-responses", 4, "Time responses"),
    ("optimisation", 5, "Optimisation"),
    ("tradeoff", 6, "Trade-off fronts"),
    ("linear", 7, "Linear analysis"),
    ("monte-carlo", 8, "Monte Carlo"),
    ("sensors-power", 9, "Sensors and power"),
    ("reproducibility", 10, "Reproducibility"),
)


#: Metrics of the comparison tables (all are in metrics.json).
COMPARE_METRICS: tuple[str, ...] = (
    "rms_body_acc",
    "iso2631_awk",
    "peak_body_disp",
    "peak_susp_defl",
    "rattle_space_use",
    "rms_dyn_tyre_load_ratio",
    "lift_off_ratio",
    "peak_force",
)


#: Short column titles of the metrics.
SHORT_LABELS: dict[str, str] = {
    "rms_body_acc": "RMS body acc.",
    "iso2631_awk": "a_w (ISO 2631)",
    "peak_body_disp": "peak body disp.",
    "peak_susp_defl": "peak susp. defl.",
    "rms_tyre_defl": "RMS tyre defl.",
    "rattle_space_use": "rattle-space use",
    "rms_dyn_tyre_load_ratio": "RMS dyn. tyre load / static",
    "lift_off_ratio": "tyre unloading / static",
    "peak_tyre_compression_ratio": "tyre compression / static",
    "peak_force": "peak force",
    "peak_body_acc": "peak body acc.",
    "rms_susp_defl": "RMS susp. defl.",
    "peak_tyre_defl": "peak tyre defl.",
    "rms_force": "RMS force",
    "vdv": "VDV",
    "final_body_offset": "body offset at end",
}


#: Monte Carlo metrics with distributions in the report (body, comfort, travel, tyre load).
MC_METRICS: tuple[str, ...] = (
    "rms_body_acc",
    "iso2631_awk",
    "peak_susp_defl",
    "rms_dyn_tyre_load_ratio",
)


#: Step of ``study run`` -> report section it feeds.
STEP_SECTIONS: dict[str, str] = {
    "force": "force-tracking",
    "optimize": "optimisation",
    "tradeoff": "tradeoff",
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
    """Turns matplotlib figures into numbered figures: inline SVG for the HTML, PNG for the PDF.

    The HTML shows the SVG; the PDF (:attr:`pdf`) shows the PNG at
    :data:`reports.html.drawing.PNG_DPI`, which WeasyPrint lays out with far less CPU than
    an SVG of many ticks (benchmarks/bench_report.py). With a ``cache`` folder, :meth:`safe`
    keys every figure by ``key_base`` (code and builder versions), the current section's
    input digest (:attr:`section_key`, set by the document builder), its caption and its
    place in the section, and reuses the stored SVG and PNG instead of drawing when the key
    is unchanged.

    :meth:`safe` returns a placeholder; :meth:`resolve`, called once every section has been
    written, draws the figures not in the cache (:func:`reports.html.drawing.draw_all`, in
    ``workers`` forked processes or here) and fills the placeholders: first the PDF variant,
    as soon as every PNG is in, then the HTML.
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
        #: The PDF variant of the document (set by :meth:`resolve`).
        self.pdf = ""
        self._figures: list[_Figure] = []

    def start_section(self, key: str) -> None:
        """Begin a section whose figures depend on inputs with digest ``key``."""
        self.section_key = key
        self.section_count = 0

    def _key(self, caption: str) -> str:
        self.section_count += 1
        h = hashlib.sha256()
        for part in (self.key_base, self.section_key, caption, str(self.section_count)):
            h.update(part.encode())
            h.update(b"\0")
        return h.hexdigest()[:24]

    def safe(self, make: Callable[[], plt.Figure], caption: str, wide: bool = True) -> str:
        """A numbered figure (a placeholder until :meth:`resolve`).

        A figure that cannot be drawn becomes a note instead, and keeps its number.
        """
        key = self._key(caption)
        self.count += 1
        self.captions.append(caption)
        figure = _Figure(self.count, key, make, caption, wide)
        if self.cache is not None:
            try:
                figure.svg = (self.cache / f"{key}.svg").read_text()
                figure.png = (self.cache / f"{key}.png").read_bytes()
            except OSError:
                figure.svg, figure.png = "", b""
            else:
                figure.cached = True
                self.used.add(key)
                self.hits += 1
        self._figures.append(figure)
        return figure.token

    @property
    def pending(self) -> int:
        """Number of figures registered so far (waiting for :meth:`resolve`)."""
        return len(self._figures)

    def drop_pending(self, keep: int) -> None:
        """Forget the figures after the first ``keep`` (their section failed)."""
        for figure in self._figures[keep:]:
            if figure.cached:
                self.hits -= 1
                self.used.discard(figure.key)
        del self._figures[keep:]

    def resolve(self, document: str, on_pdf: Callable[[str], None] | None = None) -> str:
        """``document`` with the placeholders of :meth:`safe` replaced by the figures.

        Parameters
        ----------
        document : str
            The HTML with placeholders.
        on_pdf : callable, optional
            Called with the PDF variant (:attr:`pdf`) as soon as it is complete, before
            the HTML's SVGs are in.

        Returns
        -------
        str
            The HTML document.
        """
        from suspension_study.reports.html.drawing import draw_all

        figures, self._figures = self._figures, []
        todo = [f for f in figures if not f.cached]

        def pdf_ready(drawn: list) -> None:
            for f, d in zip(todo, drawn, strict=True):
                f.png, f.error = d.png, d.error
            self.pdf = _fill(document, {f.token: f.markup(pdf=True) for f in figures})
            if on_pdf is not None:
                on_pdf(self.pdf)

        if todo:
            drawn = draw_all([f.make for f in todo], self.workers, on_pngs=pdf_ready)
            for f, d in zip(todo, drawn, strict=True):
                f.png, f.svg, f.error = d.png, d.svg, d.error
                if not f.error:
                    self._store(f.key, f.svg, f.png)
        else:
            pdf_ready([])
        return _fill(document, {f.token: f.markup(pdf=False) for f in figures})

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


_PLACEHOLDER = re.compile(r"\x00figure-[0-9]+\x00")


def _fill(document: str, parts: Mapping[str, str]) -> str:
    return _PLACEHOLDER.sub(lambda m: parts.get(m.group(0), m.group(0)), document)


@dataclass
class _Figure:
    """A figure of the report: number, cache key, function, caption, and what was drawn."""

    number: int
    key: str
    make: Callable[[], plt.Figure]
    caption: str
    wide: bool
    svg: str = ""
    png: bytes = b""
    error: str = ""
    cached: bool = False

    @property
    def token(self) -> str:
        return f"\x00figure-{self.number}\x00"

    def markup(self, pdf: bool) -> str:
        """The ``<figure>`` with the SVG (HTML) or the PNG (PDF), or a note if not drawn."""
        if self.error or not (self.png if pdf else self.svg):
            why = self.error or "no image came back"
            return note(f"Figure not drawn ({esc(self.caption)}): {esc(why)}")
        uid = f"f{self.number}"
        if pdf:
            data = base64.b64encode(self.png).decode("ascii")
            alt = esc(self.caption)
            image = f'<img class="figpng" alt="{alt}" src="data:image/png;base64,{data}">'
        else:
            text = _ID_REFS.sub(lambda m: f"{m.group(1)}{uid}-{m.group(2)}", self.svg)
            head, rest = text.split(">", 1)
            head = re.sub(r'\s(width|height)="[^"]*"', "", head)
            image = f'{head} role="img" aria-label="{esc(self.caption)}" data-uid="{uid}">{rest}'
        klass = "fig wide" if self.wide else "fig"
        return (
            f'<figure class="{klass}" id="figure-{self.number}" data-figure="{self.number}">'
            f"{image}<figcaption><b>Figure {self.number}.</b> {esc(self.caption)}</figcaption>"
            "</figure>"
        )


def road_label(road: Mapping[str, Any]) -> str:
    """A short description of a road from its manifest settings (the road table's label)."""
    return roads.road_label(str(road.get("name", "?")), road)


def _short_road(road: Mapping[str, Any]) -> str:
    """The road in a table header (the road table's short words)."""
    return roads.road_short(str(road.get("name", "?")), road)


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
