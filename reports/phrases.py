"""The small templates every generated sentence of the report and docs/RESULTS.md is made of.

A sentence of the report states numbers, names and comparisons read from the result
tables; these functions are the only way they enter the text, so the rules hold
everywhere (tests/test_phrases.py checks each, tests/test_report_sentences.py checks the
sentences of a rendered report against its tables):

- a number is written with its unit and a fixed count of significant digits, trailing zeros
  kept (``1.00 m/s²``, never ``1 m/s²`` for 1.001);
- a missing or non-finite value never reaches a sentence: :func:`num` raises
  :class:`Placeholder`, and a sentence that would need one is left out by its caller;
- values within :data:`TIE` (relative) of the lowest are a tie and are named together as
  one (:func:`lowest`): "best" is said of one controller only when no other is that close;
- names are the registry's labels, joined as "A, B and C".
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from suspension_study.models import registry

#: Relative difference below which two values are a tie in a sentence (0.5 %). The same rule
#: as the trade-off fronts' (:data:`study.tradeoff.TIE`).
TIE: float = 0.005

#: Significant digits of a number in a sentence.
SIG: int = 3


class Placeholder(ValueError):
    """A sentence was about to hold a missing or non-finite value."""


#: What a negative phase margin of a stable loop means (python-control's sign convention).
NEGATIVE_PHASE_MARGIN: str = (
    "python-control's sign for a stable loop whose nearest |L| = 1 crossing lies past "
    "-180°: phase lead of that size, not lag, would destabilise it; its size is the margin"
)


def is_number(v: Any) -> bool:
    """Whether ``v`` is a finite real number (not a bool)."""
    if isinstance(v, bool) or v is None:
        return False
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def num(v: Any, sig: int = SIG) -> str:
    """``v`` in ``sig`` significant digits, trailing zeros kept; integers of more digits whole.

    Raises
    ------
    Placeholder
        ``v`` is None, NaN, infinite or not a number.
    """
    if not is_number(v):
        raise Placeholder(f"not a finite number: {v!r}")
    x = float(v)
    if x == 0:
        return "0"
    if abs(x) >= 10 ** (sig - 1) and abs(x) < 1e6:
        return f"{x:.0f}"
    text = f"{x:#.{sig}g}"
    if "e" in text:
        mant, exp = text.split("e")
        return f"{mant.rstrip('.')}e{int(exp)}"
    return text.rstrip(".")


#: How units are written in sentences (the tables' ASCII forms as typeset).
_UNIT_TEXT = {"m/s^2": "m/s²", "m^2": "m²", "m^3": "m³", "1": ""}


def unit_text(unit: str) -> str:
    """A unit as written in a sentence ('' for a ratio)."""
    return _UNIT_TEXT.get(unit, unit)


def quantity(v: Any, unit: str, sig: int = SIG) -> str:
    """``1.00 m/s²``: a number and its unit (a ratio has none)."""
    u = unit_text(unit)
    return f"{num(v, sig)} {u}" if u else num(v, sig)


def pct(p: Any) -> str:
    """A signed percentage: ``-10 %``, ``+0.5 %`` (two significant digits below 10 %)."""
    if not is_number(p):
        raise Placeholder(f"not a finite percentage: {p!r}")
    x = float(p)
    digits = 1 if abs(x) < 10 else 0
    text = f"{x:+.{digits}f} %"
    return text.replace("-0.0 %", "+0.0 %")


def change(v: Any, ref: Any) -> float:
    """Change of ``v`` against ``ref`` in % (NaN when either is missing or ``ref`` is 0)."""
    if not (is_number(v) and is_number(ref)) or float(ref) == 0:
        return math.nan
    return 100.0 * (float(v) - float(ref)) / float(ref)


def label(name: str) -> str:
    """A controller's label (the registry's), or the name itself when it is not registered."""
    return registry.label_of(name) if name in registry.all_names() else name


def names(items: Iterable[str], labelled: bool = True) -> str:
    """``A``, ``A and B``, ``A, B and C`` (controller labels unless ``labelled`` is False)."""
    words = [label(n) if labelled else n for n in items]
    if len(words) <= 1:
        return "".join(words)
    return ", ".join(words[:-1]) + " and " + words[-1]


def solver_stop(status: Any, iterations: Any) -> str:
    """How a tuning stopped: ``Solve_Succeeded, 10 iterations`` ('-' without a status, as in
    a table written before the columns existed)."""
    if not isinstance(status, str) or not status:
        return "-"
    return f"{status}, {int(iterations)} iterations" if is_number(iterations) else status


def plural(n: int, word: str, words: str | None = None) -> str:
    """``1 point``, ``2 points``."""
    return f"{n} {word if n == 1 else (words or word + 's')}"


@dataclass(frozen=True)
class Ranking:
    """The lowest values of a table column: the tie at the top and the rest, in order.

    Attributes
    ----------
    best : list of str
        Every key within :data:`TIE` of the lowest value (lowest first); one key: a clear best.
    rest : list of str
        The others, in increasing order.
    values : dict
        Key -> value (finite values only).
    tol : float
        The relative tolerance of the tie.
    """

    best: list[str]
    rest: list[str]
    values: dict[str, float]
    tol: float = TIE

    @property
    def tie(self) -> bool:
        """Whether two or more keys share the top."""
        return len(self.best) > 1

    @property
    def low(self) -> float:
        """The lowest value."""
        return self.values[self.best[0]]


def within(a: float, b: float, tol: float = TIE) -> bool:
    """Whether ``a`` and ``b`` are within ``tol`` of each other (relative to the larger)."""
    return abs(a - b) <= tol * max(abs(a), abs(b))


def lowest(values: Mapping[str, Any], tol: float = TIE) -> Ranking | None:
    """The ranking of ``values`` (lower is better); None when none is a finite number."""
    vals = {k: float(v) for k, v in values.items() if is_number(v)}
    if not vals:
        return None
    order = sorted(vals, key=lambda k: vals[k])
    low = vals[order[0]]
    best = [k for k in order if within(vals[k], low, tol)]
    return Ranking(best, [k for k in order if k not in best], vals, tol)


def tie_phrase(r: Ranking, unit: str) -> str:
    """``AF-AFC, 1.89 m/s²`` or ``a tie of AF and AF-AFC within 0.5 %, 1.00 and 1.00 m/s²``."""
    if not r.tie:
        return f"{label(r.best[0])}, {quantity(r.low, unit)}"
    vals = [num(r.values[k], SIG + 1) for k in r.best]  # one digit more: a tie is not equality
    u = unit_text(unit)
    span = names(vals, labelled=False) + (f" {u}" if u else "")
    return f"a tie of {names(r.best)} within {100 * r.tol:g} %, {span}"


def relation(v: float, ref: float, ref_name: str, tol: float = TIE) -> str:
    """``4.5 % below LQR``, ``level with LQR (within 0.5 %)``: ``v`` against ``ref``."""
    d = change(v, ref)
    if not is_number(d):
        raise Placeholder(f"no comparison of {v!r} with {ref!r}")
    if within(v, ref, tol):
        return f"level with {ref_name} (within {100 * tol:g} %)"
    digits = 1 if abs(d) < 10 else 0
    return f"{abs(d):.{digits}f} % {'below' if d < 0 else 'above'} {ref_name}"


def operating_point_text(at: str) -> str:
    """Where a loop was linearised, in words (``initial``, ``end-of:ROAD`` as ``study
    linear --at`` and margins.json write it)."""
    if at.startswith("initial"):
        note = at.removeprefix("initial").strip()
        return "at rest (the initial state: static equilibrium, learning states frozen)" + (
            f" {note}" if note else ""
        )
    if at.startswith("end-of:"):
        return f"at the learning states reached at the end of the {at[7:]} road"
    return f"at the operating point {at!r}"
