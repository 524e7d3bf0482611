"""One layout pass per figure: :func:`layout` instead of ``fig.tight_layout()``.

The figure functions end with ``layout(fig)``, which lays the figure out at once (files
written by the commands, interactive use). The report fits every figure to the PDF's text
column first (:func:`reports.html.drawing.fit_to_page`: larger fonts, a narrower figure),
which needs a layout of its own; inside :func:`deferred` the figure is only marked, and
the fitting lays it out once, at its final size, instead of twice.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

_DEFERRED = {"on": False}
#: Attribute set on a figure whose layout waits for the fitting.
MARK = "_suspension_layout_deferred"


def layout(fig: plt.Figure) -> None:
    """``fig.tight_layout()``, or mark the figure for a later one inside :func:`deferred`."""
    if _DEFERRED["on"]:
        setattr(fig, MARK, True)
    else:
        fig.tight_layout()


def pending(fig: plt.Figure) -> bool:
    """Whether ``fig`` still waits for its layout."""
    return bool(getattr(fig, MARK, False))


def done(fig: plt.Figure) -> None:
    """Lay ``fig`` out now (its final size is set)."""
    with contextlib.suppress(Exception):  # a layout that cannot be done leaves it as is
        fig.tight_layout()
    if hasattr(fig, MARK):
        delattr(fig, MARK)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Figures made inside are marked instead of laid out (see the module docstring)."""
    before = _DEFERRED["on"]
    _DEFERRED["on"] = True
    try:
        yield
    finally:
        _DEFERRED["on"] = before


def legend_below(fig: plt.Figure, axes: Any) -> None:
    """One legend below the figure of the distinct labels of all ``axes`` (at most 3 columns)."""
    handles, labels = [], []
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(
            handles,
            labels,
            loc="upper center",
            bbox_to_anchor=(0.5, 0.0),
            fontsize=8,
            frameon=False,
            ncol=min(3, len(handles)),
        )
