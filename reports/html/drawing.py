"""Drawing the report's figures: fitted to the PDF's text column, then PNG and SVG, in workers.

Every figure is made inside :func:`reports.layout.deferred`, fitted once at the size it
prints at (:func:`fit_to_page_box`), rendered to PNG (the PDF's image) and then to SVG (the
HTML's). :func:`draw_all` does this in worker processes forked from the caller (the figure
functions and their data are inherited; only the PNG and SVG come back) in two phases:
every PNG first, handed to ``on_pngs`` as soon as the last one is in, so that the PDF can
be rendered while the workers write the SVGs.
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt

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

    def printed_at(smallest: float, box_width: float) -> float:
        return smallest * min(1.0, PAGE_WIDTH_PT / ((box_width + 2 * SAVE_PAD_IN) * 72.0))

    def narrow(smallest: float, overhang: float) -> None:
        # the width at which the smallest text prints at MIN_TEXT_PT, 3 % to spare, when the
        # part of the box beyond the figure (a legend outside) keeps its size; the height
        # follows the width, but never below 85 % of the original height
        box = PAGE_WIDTH_PT * smallest / MIN_TEXT_PT / 72.0 - 2 * SAVE_PAD_IN
        w = max(0.97 * box - overhang, 0.25 * w0)
        fig.set_size_inches(w, h0 * max(w / w0, 0.85))

    if layout.pending(fig):
        # not laid out yet (reports.layout.deferred): estimate the box a layout will give (the
        # figure's width plus what figure legends stick out) and the smallest text (with the
        # tick labels the formatters will write), narrow the figure to fit, then lay it out
        # once at that size; the loop below checks and corrects with the measured box
        smallest = min((_smallest_glyph(t) for t in _enlarge_small_texts(fig)), default=MIN_FONT_PT)
        smallest = min(smallest, _smallest_tick_glyph(fig))
        overhang = _legend_overhang(fig, renderer)
        if printed_at(smallest, w0 + overhang) < MIN_TEXT_PT - 0.01:
            narrow(smallest, overhang)
        layout.done(fig)
    printed = 0.0
    for _ in range(4):
        texts = _enlarge_small_texts(fig)
        bbox = fig.get_tightbbox(renderer)  # after the fonts: the box of the figure as saved
        smallest = min((_smallest_glyph(t) for t in texts), default=MIN_FONT_PT)
        printed = printed_at(smallest, bbox.width)
        if printed >= MIN_TEXT_PT - 0.01:
            return printed, bbox
        narrow(smallest, max(0.0, bbox.width - fig.get_size_inches()[0]))
        with contextlib.suppress(Exception):  # a layout that cannot be redone stays as is
            fig.tight_layout()
    return printed, fig.get_tightbbox(renderer)


def _smallest_tick_glyph(fig: plt.Figure) -> float:
    """Smallest glyph of the tick labels the formatters will write, pt (before any layout).

    Before the first layout the tick labels hold no text, so a log axis's ``10^{2}``
    superscripts would only be seen after it; the formatters give the texts now.
    """
    smallest = float("inf")
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            if not axis.get_visible():
                continue
            for ticks, locate, formatter in (
                (axis.majorTicks, axis.get_majorticklocs, axis.get_major_formatter()),
                (axis.minorTicks, axis.get_minorticklocs, axis.get_minor_formatter()),
            ):
                label = ticks[0].label1
                if not label.get_visible():
                    continue
                with contextlib.suppress(Exception):  # a formatter that needs a draw
                    texts = [t for t in formatter.format_ticks(list(locate())) if t.strip()]
                    if texts:
                        sup = any("$" in t and "^" in t for t in texts)
                        size = label.get_fontsize() * (SUPERSCRIPT if sup else 1.0)
                        smallest = min(smallest, size)
    return smallest


def _legend_overhang(fig: plt.Figure, renderer: Any) -> float:
    """How far the figure legends reach beyond the figure's left and right edges, in."""
    width = fig.bbox.width
    out = 0.0
    for legend in fig.legends:
        with contextlib.suppress(Exception):
            box = legend.get_window_extent(renderer)
            out = max(out, max(0.0, box.x1 - width) + max(0.0, -box.x0))
    return out / fig.dpi


def _visible_texts(fig: plt.Figure) -> list[Any]:
    """The visible, non-empty texts of ``fig``, without making or updating ticks.

    ``fig.findobj(Text)`` reaches the tick labels through ``Axis.get_children``, which makes
    a tick for every tick location and costs a third of the fitting; here an axis gives its
    label, its offset text and the labels of the ticks it already holds (made by the last
    layout or draw).
    """
    from matplotlib.axis import Axis
    from matplotlib.text import Text

    out = []
    stack: list[Any] = [fig]
    while stack:
        artist = stack.pop()
        if isinstance(artist, Axis):
            stack += [artist.label, artist.offsetText]
            for ticks in (artist.majorTicks, artist.minorTicks):
                for tick in ticks:
                    stack += [tick.label1, tick.label2]
            continue
        if isinstance(artist, Text):
            if artist.get_visible() and artist.get_text().strip():
                out.append(artist)
            continue
        stack.extend(artist.get_children())
    return out


def _enlarge_small_texts(fig: plt.Figure) -> list[Any]:
    """Set every visible text below :data:`MIN_FONT_PT` to it; returns the visible texts.

    Tick labels are enlarged through the axis (``set_tick_params``), so the ticks a later
    layout makes get the size too.
    """
    texts = _visible_texts(fig)
    for t in texts:
        if t.get_fontsize() < MIN_FONT_PT:
            t.set_fontsize(MIN_FONT_PT)
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            sizes = [tick.label1.get_fontsize() for tick in (*axis.majorTicks, *axis.minorTicks)]
            if min(sizes, default=MIN_FONT_PT) < MIN_FONT_PT:
                axis.set_tick_params(which="both", labelsize=MIN_FONT_PT)
    return texts


#: Resolution of the PNG twins of the figures (the PDF's images) as printed, dots per inch.
PNG_DPI = 150
#: zlib level of the PNG twins: 1 encodes much faster than the default 6 for a few more
#: bytes in the cache; WeasyPrint decodes and re-encodes them for the PDF anyway.
PNG_COMPRESSION = 1


@dataclass
class Drawn:
    """One figure as drawn: PNG bytes, SVG text (from ``<svg``), and why not ('' if drawn)."""

    png: bytes = b""
    svg: str = ""
    error: str = ""


def _prepare(make: Callable[[], plt.Figure]) -> tuple[plt.Figure, Any]:
    """Make a figure, lay it out once at its printed size; (figure, padded bounding box).

    The layout engine that ``tight_layout`` leaves behind is removed (the layout is done):
    otherwise each ``savefig`` would lay the figure out and measure it again.
    """
    from suspension_study.reports.layout import deferred

    with deferred():  # laid out once, by fit_to_page_box, at the size it prints at
        fig = make()
    try:
        _, box = fit_to_page_box(fig)
        with contextlib.suppress(RuntimeError):  # (an incompatible colorbar layout)
            fig.set_layout_engine(None)
    except BaseException:
        plt.close(fig)
        raise
    return fig, box.padded(SAVE_PAD_IN)


def png_dpi(box_width_in: float) -> float:
    """Rendering resolution of a figure ``box_width_in`` wide: :data:`PNG_DPI` as printed.

    The PDF prints every figure across the text column, so a figure laid out wider than
    the column is rendered at proportionally fewer dots per inch of its own size (and a
    narrower one at more): each prints at :data:`PNG_DPI`.
    """
    return PNG_DPI * (PAGE_WIDTH_PT / 72.0) / max(box_width_in, 1e-3)


def render_png(fig: plt.Figure, box: Any) -> bytes:
    """PNG of ``fig`` cropped to ``box`` (inches), :data:`PNG_DPI` across the text column."""
    buf = io.BytesIO()
    fig.savefig(
        buf,
        format="png",
        dpi=png_dpi(box.width),
        bbox_inches=box,
        pil_kwargs={"compress_level": PNG_COMPRESSION},
    )
    return buf.getvalue()


def render_svg(fig: plt.Figure, box: Any) -> str:
    """SVG of ``fig`` cropped to ``box`` (inches), from ``<svg`` on; texts stay text."""
    buf = io.StringIO()
    with plt.rc_context({"svg.fonttype": "none", "svg.hashsalt": "fig"}):
        fig.savefig(buf, format="svg", bbox_inches=box, metadata={"Date": None})
    text = buf.getvalue()
    return text[text.index("<svg") :]


def _error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


#: Niceness a worker adds for its SVG phase: the PDF process, which starts when the PNGs are
#: in, then gets the CPU it competes for with the workers' SVGs (3 processes on 2 cores).
SVG_NICENESS = 10

#: The figure functions of the :func:`draw_all` in progress (inherited by forked workers).
_MAKES: list[Callable[[], plt.Figure]] = []


def draw_all(
    makes: Sequence[Callable[[], plt.Figure]],
    workers: int = 1,
    on_pngs: Callable[[list[Drawn]], None] | None = None,
) -> list[Drawn]:
    """Draw every figure of ``makes``: PNGs first (then ``on_pngs``), SVGs after.

    Parameters
    ----------
    makes : sequence of callables
        Figure functions (each returns a matplotlib figure).
    workers : int
        Processes forked to draw them; 1 (or a platform without fork) draws them here.
    on_pngs : callable, optional
        Called once with the results when every PNG is in (the SVGs still empty), while
        the workers go on with the SVGs.

    Returns
    -------
    list of Drawn
        In the order of ``makes``. A figure that cannot be drawn has its ``error`` set
        (and no PNG or SVG); it never stops the others.
    """
    import multiprocessing as mp

    out = [Drawn() for _ in makes]
    n = min(max(1, int(workers)), len(makes))
    # the figures stay open between their PNG and their SVG: more than matplotlib's 20
    _MAKES[:] = makes
    try:
        with plt.rc_context({"figure.max_open_warning": 0}):
            if n <= 1 or "fork" not in mp.get_all_start_methods():
                _draw_here(out, on_pngs)
            else:
                _draw_in_workers(n, out, on_pngs)
    finally:
        _MAKES.clear()
    return out


#: (index, kind "png" or "svg", data, error) of one drawn image, as a phase reports it.
_Emit = Callable[[int, str, Any, str], None]


def _png_phase(indices: Iterable[int], emit: _Emit) -> list[tuple[int, plt.Figure, Any]]:
    """Make, fit and render the PNG of each figure; the open figures, to draw as SVG next."""
    kept = []
    for i in indices:
        try:
            fig, box = _prepare(_MAKES[i])
            emit(i, "png", render_png(fig, box), "")
        except Exception as exc:  # a figure that cannot be drawn must not stop the report
            plt.close("all")
            emit(i, "png", b"", _error(exc))
            continue
        kept.append((i, fig, box))
    return kept


def _svg_phase(kept: list[tuple[int, plt.Figure, Any]], emit: _Emit) -> None:
    """Render the SVG of each figure kept by :func:`_png_phase`, closing it."""
    for i, fig, box in kept:
        try:
            emit(i, "svg", render_svg(fig, box), "")
        except Exception as exc:
            emit(i, "svg", "", _error(exc))
        finally:
            plt.close(fig)


def _draw_here(out: list[Drawn], on_pngs: Callable[[list[Drawn]], None] | None) -> None:
    def emit(i: int, kind: str, data: Any, error: str) -> None:
        if error:
            out[i].error = error
        else:
            setattr(out[i], kind, data)

    kept = []
    try:
        kept = _png_phase(range(len(out)), emit)
        if on_pngs is not None:
            on_pngs(out)
        _svg_phase(kept, emit)
    finally:
        for _, fig, _ in kept:
            plt.close(fig)  # (after an interrupt; closing twice is harmless)


def _worker(tasks: Any, results: Any) -> None:
    """Draw the figures named on ``tasks`` (PNG), then the SVGs of the ones it drew."""
    from suspension_study.study.infra.forking import child_signals

    child_signals()

    def emit(i: int, kind: str, data: Any, error: str) -> None:
        results.put((kind, i, data, error))

    kept = _png_phase(iter(tasks.get, None), emit)
    with contextlib.suppress(OSError):  # the PDF, rendered from the PNGs now, goes first
        os.nice(SVG_NICENESS)
    _svg_phase(kept, emit)
    results.put(("end", -1, b"", ""))


def _draw_in_workers(
    n: int, out: list[Drawn], on_pngs: Callable[[list[Drawn]], None] | None
) -> None:
    import multiprocessing as mp
    import queue

    from suspension_study.study.infra import forking

    ctx = mp.get_context("fork")
    tasks, results = ctx.Queue(), ctx.Queue()
    for i in range(len(out)):
        tasks.put(i)
    for _ in range(n):
        tasks.put(None)
    procs = [ctx.Process(target=_worker, args=(tasks, results), daemon=True) for _ in range(n)]
    pngs = ended = 0
    told = False
    started: list = []
    early: list[tuple[int, str]] = []
    try:
        for p in procs:
            forking.start(p)
            started.append(p)
        while ended < n:
            try:
                kind, i, data, error = results.get(timeout=1.0)
            except queue.Empty:
                dead = [p for p in procs if p.exitcode not in (None, 0)]
                if dead:
                    code = dead[0].exitcode
                    raise RuntimeError(f"a figure worker ended with exit code {code}") from None
                continue
            if kind == "end":
                ended += 1
                continue
            if error:
                out[i].error = error
            if kind == "png":
                pngs += 1
                if not error:
                    out[i].png = data
                if pngs == len(out):
                    told = True
                    if on_pngs is not None:
                        on_pngs(out)
                    for j, svg in early:
                        out[j].svg = svg
            elif not error:
                if told:
                    out[i].svg = data
                else:  # a worker done with its PNGs while another is not: held back
                    early.append((i, data))
    except RuntimeError as exc:  # a worker died: what it had not sent is not drawn
        for j, svg in early if not told else ():
            out[j].svg = svg
        for d in out:
            if not d.svg and not d.error:
                d.png, d.error = b"", str(exc)
        if not told and on_pngs is not None:
            on_pngs(out)
    finally:
        for p in started:
            if p.is_alive():
                p.terminate()  # at once on Ctrl-C or an error; the workers are done otherwise
            p.join()
