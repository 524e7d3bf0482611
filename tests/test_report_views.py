"""The report's control views and figure fitting, checked against independent references.

- The loop responses the report stores (reports.view_data) must agree with the margins
  python-control computed in ``study linear`` (margins.json): |L| = 0 dB at the recorded
  gain crossover and phase -180 deg at the recorded phase crossover.
- The exclusion disk drawn on the Nyquist plot must be the image of the disk margin: every
  point x on its boundary gives a gain f = -1/x whose skew-0 perturbation
  delta = 2 (f - 1)/(f + 1) has |delta| = alpha (closed form).
- A figure wider than the PDF's text column is made smaller so that its smallest text
  prints at >= 7 pt.
"""

from __future__ import annotations

import contextlib
import io
import os
import re

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from suspension_study.reports.control_figures import exclusion_disk
from suspension_study.reports.html.drawing import MIN_TEXT_PT, PAGE_WIDTH_PT, fit_to_page
from suspension_study.reports.loader import load_study
from suspension_study.reports.view_data import CACHE, control_views
from suspension_study.study.cli import main


@pytest.fixture(scope="module")
def linear_study(tmp_path_factory):
    root = tmp_path_factory.mktemp("views")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(
            [
                "linear",
                "--controller",
                "lqr",
                "--points",
                "20",
                "--no-jit",
                "--out",
                str(root / "linear"),
            ]
        )
    assert code == 0, out.getvalue()
    return root


def test_loop_responses_agree_with_python_control_margins(linear_study):
    study = load_study(linear_study)
    loops, bode = control_views(study)
    margins = study.linear.margins["lqr"]["loops"]
    assert set(loops["loop"]) == set(margins) == {"force_loop", "outer_loop"}
    for name, m in margins.items():
        part = loops[(loops["controller"] == "lqr") & (loops["loop"] == name)]
        f = part["freq_hz"].to_numpy()
        L = part["re"].to_numpy() + 1j * part["im"].to_numpy()
        lf = np.log(f)
        if m.get("gain_crossover_hz"):
            mag_db = np.interp(np.log(m["gain_crossover_hz"]), lf, 20 * np.log10(np.abs(L)))
            # measured < 0.01 dB on the quick study; 0.5 dB still catches a wrong loop,
            # sign or frequency scaling (a 2 % frequency error moves |L| by ~1 dB here)
            assert abs(mag_db) < 0.5, (name, mag_db)
        if m.get("phase_crossover_hz"):
            k = int(np.argmin(np.abs(f - m["phase_crossover_hz"])))
            # next to the phase crossover L is close to the negative real axis
            ang = np.degrees(np.angle(L[max(k - 1, 0) : k + 2]))
            assert np.min(np.abs(np.abs(ang) - 180.0)) < 5.0, (name, ang)
    # the nominal plant (sample -1) is there; no Monte Carlo here, so no scattered plants
    assert set(bode["sample"]) == {-1}
    # second call reads the cache
    assert any((linear_study / CACHE).glob("views-*/loops.parquet"))
    again, _ = control_views(study)
    assert np.array_equal(again["re"].to_numpy(), loops["re"].to_numpy())


@pytest.mark.parametrize("alpha", [0.05, 0.3, 0.75, 1.5])
def test_exclusion_disk_is_the_image_of_the_disk_margin(alpha):
    cx, r = exclusion_disk(alpha)
    theta = np.linspace(0, 2 * np.pi, 181)
    x = cx + r * np.exp(1j * theta)
    f = -1.0 / x
    delta = 2 * (f - 1) / (f + 1)
    np.testing.assert_allclose(np.abs(delta), alpha, rtol=1e-9)  # closed form: exact to rounding


def test_wide_figure_is_fitted_to_print_at_7_pt():
    fig, axes = plt.subplots(1, 3, figsize=(17, 5))
    for ax in axes:
        ax.plot([0, 1], [0, 1], label="a line")
        ax.set_title("a title", fontsize=10)
        ax.annotate("small", (0.5, 0.5), fontsize=6)
    axes[0].legend(fontsize=7)
    printed = fit_to_page(fig)
    renderer = fig.canvas.get_renderer()
    width_pt = (fig.get_tightbbox(renderer).width + 0.2) * 72  # savefig pads 0.1 in
    texts = [t for t in fig.findobj(matplotlib.text.Text) if t.get_visible() and t.get_text()]
    smallest = min(t.get_fontsize() for t in texts)
    assert printed >= MIN_TEXT_PT - 0.01
    assert smallest * min(1.0, PAGE_WIDTH_PT / width_pt) >= MIN_TEXT_PT - 0.05
    plt.close(fig)


def _line_figure(k: int, width: float = 10.0):
    from suspension_study.reports.layout import layout

    fig, ax = plt.subplots(figsize=(width, 3))
    ax.plot(np.arange(50), np.sin(np.arange(50) / (k + 1)), label=f"line {k}")
    ax.set_xlabel("sample [1]")
    ax.legend()
    layout(fig)
    return fig


def _broken_figure():
    raise ValueError("no data")


def test_figures_drawn_in_workers_equal_the_ones_drawn_here(tmp_path):
    """Two forked workers give byte-identical figures to drawing in this process.

    A figure that cannot be drawn becomes a note with its error; the others are kept and
    numbered in document order; the cache then holds the drawn ones only.
    """
    from suspension_study.reports.html.common import Figures

    out = {}
    for workers in (1, 2):
        figs = Figures(tmp_path / f"cache{workers}", "base", workers=workers)
        figs.start_section("s")
        parts = [figs.safe(lambda: _line_figure(0), "figure 0")]
        parts.append(figs.safe(_broken_figure, "broken"))
        parts += [figs.safe(lambda k=k: _line_figure(k), f"figure {k}") for k in (1, 2)]
        doc = figs.resolve("<main>" + "".join(parts) + "</main>")
        out[workers] = doc
        assert doc.count("<svg") == 3 and "Figure not drawn (broken): ValueError: no data" in doc
        assert [int(n) for n in re.findall(r"<b>Figure (\d+)\.</b>", doc)] == [1, 3, 4]
        assert len(list((tmp_path / f"cache{workers}").glob("*.svg"))) == 3
    assert out[1] == out[2]
    # a second build reads every drawn figure from the cache, in the same places
    figs = Figures(tmp_path / "cache2", "base", workers=2)
    figs.start_section("s")
    parts = [figs.safe(lambda: _line_figure(0), "figure 0")]
    parts.append(figs.safe(_broken_figure, "broken"))
    parts += [figs.safe(lambda k=k: _line_figure(k), f"figure {k}") for k in (1, 2)]
    assert figs.hits == 3
    assert figs.resolve("<main>" + "".join(parts) + "</main>") == out[2]


def test_deferred_layout_lays_a_narrowed_figure_out_once():
    """Inside reports.layout.deferred the fitting does the only tight_layout, at the final size."""
    from suspension_study.reports import layout

    calls = []
    with layout.deferred():
        fig = _line_figure(0, width=14.0)  # 10 pt text would print at 5 pt
    assert layout.pending(fig)
    original = fig.tight_layout
    fig.tight_layout = lambda *a, **k: (calls.append(fig.get_size_inches()[0]), original())[1]
    printed = fit_to_page(fig)
    assert printed >= MIN_TEXT_PT - 0.01
    assert not layout.pending(fig)
    assert len(calls) == 1 and calls[0] < 10.5  # laid out once, after narrowing from 14 in
    plt.close(fig)


def _dying_figure():
    os._exit(3)  # a worker killed in the middle of a figure (segfault, OOM killer)


@pytest.mark.parametrize("workers", [1, 2])
def test_every_png_is_handed_over_before_the_svgs(workers):
    """draw_all calls on_pngs once, with every PNG in and no SVG yet (the PDF can start),
    and returns both for every figure; a figure that raises has its error instead."""
    from suspension_study.reports.html.drawing import draw_all

    seen = []

    def on_pngs(drawn):
        seen.append([(bool(d.png), bool(d.svg), d.error) for d in drawn])

    makes = [lambda: _line_figure(0), _broken_figure, lambda: _line_figure(1)]
    drawn = draw_all(makes, workers=workers, on_pngs=on_pngs)
    assert seen == [[(True, False, ""), (False, False, "ValueError: no data"), (True, False, "")]]
    assert [(bool(d.png), d.svg.startswith("<svg"), d.error) for d in drawn] == [
        (True, True, ""),
        (False, False, "ValueError: no data"),
        (True, True, ""),
    ]


def test_a_worker_that_dies_costs_its_figures_not_the_report():
    """A figure worker that dies is reported as its figures' error; no hang, PDF still told."""
    from suspension_study.reports.html.drawing import draw_all

    told = []
    makes = [lambda: _line_figure(0), _dying_figure, lambda: _line_figure(1)]
    drawn = draw_all(makes, workers=2, on_pngs=lambda d: told.append(len(d)))
    assert told == [3]
    errors = [d.error for d in drawn]
    assert any("exit code 3" in e for e in errors), errors
    assert all(d.error or d.svg.startswith("<svg") for d in drawn)


def test_png_prints_at_png_dpi_across_the_column():
    """A figure's PNG has PNG_DPI x the column width in pixels, whatever its own width."""
    from PIL import Image

    from suspension_study.reports.html.drawing import PNG_DPI, _prepare, render_png

    for width in (6.0, 11.0):
        fig, box = _prepare(lambda w=width: _line_figure(0, width=w))
        png = render_png(fig, box)
        plt.close(fig)
        px = Image.open(io.BytesIO(png)).size[0]
        assert abs(px - PNG_DPI * PAGE_WIDTH_PT / 72.0) <= 1.0, (width, px)


def test_views_computed_in_the_background_equal_the_ones_computed_here(linear_study, tmp_path):
    """build_report computes the views in a forked process while it builds the first
    sections; what the linear section reads is what control_views gives here."""
    import shutil

    from suspension_study.reports.builder import _ViewsInBackground

    root = tmp_path / "s"
    shutil.copytree(linear_study, root, ignore=shutil.ignore_patterns(CACHE))
    study = load_study(root)
    views = _ViewsInBackground(study)
    assert views._proc is not None  # not in the cache yet: computed in the background
    loops, bode = control_views(load_study(linear_study))
    pd.testing.assert_frame_equal(views.get("loops"), loops)
    pd.testing.assert_frame_equal(views.get("scatter_bode"), bode)
    assert _ViewsInBackground(load_study(root))._proc is None  # cached by the child


def test_views_that_fail_in_the_background_become_a_note(linear_study, tmp_path, monkeypatch):
    import shutil

    from suspension_study.reports import view_data as report_data
    from suspension_study.reports.builder import _ViewsInBackground

    def broken(study):
        raise ValueError("no loop here")

    monkeypatch.setattr(report_data, "compute_views", broken)
    root = tmp_path / "s"
    shutil.copytree(linear_study, root, ignore=shutil.ignore_patterns(CACHE))
    study = load_study(root)
    views = _ViewsInBackground(study)
    assert views.get("loops") is None
    assert study.notes[-1] == "control views not computed: ValueError: no loop here"
