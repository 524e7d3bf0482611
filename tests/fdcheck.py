"""Central differences with their own error, for tests that judge a derivative by them.

A central difference ``D(h) = (f(x + h) - f(x - h)) / 2h`` has a truncation error ``c h^2``
and a rounding error of order ``eps |f| / h``. Both are measured at the point instead of
guessed: ``D(h) - D(2h) = -3 c h^2`` (three times the truncation error of ``D(h)``), and
``D(h) - D(h/2)`` is of the order of the rounding error (which doubles when h halves). So
the error of ``D(h)`` is below ``err = max(|D(h) - D(2h)|, |D(h) - D(h/2)|)``, entry by
entry. The three differences can agree to the last digit by chance while each is off by
its rounding, so ``err`` is at least the rounding bound ``ULPS eps max|f(x +- h)| / h``
(each evaluation of ``f`` correct to :data:`ULPS` units in the last place). A derivative is
judged right when it is within ``3 err`` of ``D(h)`` (the factor for the rounding error's
randomness) plus a floor of 1e-12 of the row's largest entry. The differences must also be
fine enough to tell a right derivative from a wrong one: ``err`` below 1e-3 of the row's
largest entry (a wrong sign, transpose or factor gives errors of O(1) of that entry).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: Safety factor on the measured error of the central difference.
FACTOR = 3.0
#: Floor of the bound, relative to the row's largest entry.
FLOOR = 1e-12
#: The measured error must stay below this fraction of the row's largest entry.
COARSE = 1e-3
#: Units in the last place an evaluation of ``f`` is assumed correct to (a sum of some dozen
#: rounded terms).
ULPS = 16.0


def central(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian of ``f`` (R^n -> R^m, or a scalar) at ``x`` by central differences with the
    steps ``h`` (one per coordinate), shape (m, n), and the rounding bound of each entry."""
    x = np.asarray(x, float)
    cols, rounding = [], []
    for i in range(x.size):
        up, dn = x.copy(), x.copy()
        up[i] += h[i]
        dn[i] -= h[i]
        fu, fd = np.atleast_1d(f(up)).ravel(), np.atleast_1d(f(dn)).ravel()
        cols.append((fu - fd) / (2 * h[i]))
        rounding.append(ULPS * np.finfo(float).eps * np.maximum(np.abs(fu), np.abs(fd)) / h[i])
    return np.column_stack(cols), np.column_stack(rounding)


def with_error(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(D(h), err)``: the central differences and their error (module docstring)."""
    h = np.asarray(h, float)
    (d_h, rounding), (d_2h, _), (d_half, _) = (central(f, x, s) for s in (h, 2 * h, h / 2))
    measured = np.maximum(np.abs(d_h - d_2h), np.abs(d_h - d_half))
    return d_h, np.maximum(measured, rounding)


def assert_matches(exact: np.ndarray, d_h: np.ndarray, err: np.ndarray) -> float:
    """Assert ``exact`` (the derivative under test, shape of ``d_h``) is within the measured
    error of the central differences; returns the largest ratio |exact - D| / bound."""
    exact, d_h, err = (np.atleast_2d(np.asarray(a, float)) for a in (exact, d_h, err))
    scale = np.max(np.abs(d_h), axis=1, keepdims=True)
    scale = np.where(scale > 0, scale, 1.0)
    coarse = float(np.max(err / scale))
    assert coarse < COARSE, f"the central differences are too coarse to judge by ({coarse:.2g})"
    bound = FACTOR * err + FLOOR * scale
    ratio = float(np.max(np.abs(exact - d_h) / bound))
    assert ratio <= 1.0, f"derivative off by {ratio:.3g} times the differences' own error"
    return ratio
