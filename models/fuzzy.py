"""Adaptive zero-order Takagi-Sugeno fuzzy system of paper eq. (6) with online learning.

Product inference, singleton fuzzifier, centre-average defuzzifier and Gaussian
membership functions (Wang 1997, ch. 13)::

    z_l = prod_i exp(-((x_i - xbar_il)/sigma_il)^2),  b = sum_l z_l,
    f   = sum_l ybar_l*z_l / b

Learning (eq. 8) minimises ``e = 0.5*(f - d)^2`` by steepest descent with rate ``a``. The
paper's eq. (10)-(11) print ``xbar`` where ``sigma`` belongs in the denominators; the
correct gradient (MODEL_NOTES sec. 3) is used here::

    ybar_l   -= a*(f-d)/b*z_l
    xbar_il  -= a*(f-d)/b*(ybar_l - f)*z_l*2*(x_i - xbar_il)/sigma_il^2
    sigma_il -= a*(f-d)/b*(ybar_l - f)*z_l*2*(x_i - xbar_il)^2/sigma_il^3

All three are updated from the old values (simultaneous update). Afterwards ``ybar`` is
projected onto [-1, 1] (the normalised output universe) and ``sigma`` onto
``[SIGMA_MIN, inf)`` so that every width stays positive.

The parameters are packed in one vector ``theta = [ybar (M), xbar (M*n), sigma (M*n)]``
(row-major rule by input) so that they can be part of the simulated state.
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

SIGMA_MIN = 0.05  #: smallest membership width allowed after an update (normalised units)


def n_theta(n_rules: int, n_inputs: int) -> int:
    """Length of the packed parameter vector."""
    return n_rules * (1 + 2 * n_inputs)


def unpack(theta, n_rules: int, n_inputs: int):
    """Split a packed parameter vector into ``ybar (M,)``, ``xbar (M, n)``, ``sigma (M, n)``.

    Works on numpy arrays and CasADi symbols (returns lists of rows for the latter).
    """
    m, n = n_rules, n_inputs
    ybar = [theta[i] for i in range(m)]
    xbar = [[theta[m + l * n + i] for i in range(n)] for l in range(m)]
    sigma = [[theta[m + m * n + l * n + i] for i in range(n)] for l in range(m)]
    return ybar, xbar, sigma


def pack(ybar, xbar, sigma) -> np.ndarray:
    """Pack numeric ``ybar (M,)``, ``xbar (M, n)``, ``sigma (M, n)`` into ``theta``."""
    return np.concatenate(
        [np.ravel(ybar), np.ravel(np.asarray(xbar)), np.ravel(np.asarray(sigma))]
    ).astype(float)


def grid_rule_base(
    n_inputs: int = 2,
    centres: tuple[float, ...] = (-1.0, 0.0, 1.0),
    width: float = 0.5,
    consequent: str = "sum",
) -> np.ndarray:
    """Initial parameters of a grid rule base (N, Z, P per input, ``3**n`` rules).

    Parameters
    ----------
    n_inputs : int
        Number of inputs.
    centres : tuple of float
        Centres of the antecedent sets in normalised units (N, Z, P).
    width : float
        Initial width sigma of every Gaussian, normalised units.
    consequent : {'sum', 'zero'}
        ``'sum'``: ybar_l = clip(sum of the rule's antecedent centres, -1, 1), the classic
        PD-like table (NN->N, NZ->N, NP->Z, ZN->N, ZZ->Z, ZP->P, PN->Z, PZ->P, PP->P).
        ``'zero'``: all consequents 0 (output mid-range until learned).

    Returns
    -------
    numpy.ndarray
        Packed ``theta``.
    """
    if width <= 0:
        raise ValueError(f"width: must be > 0, got {width}")
    rules = list(itertools.product(centres, repeat=n_inputs))
    xbar = np.array(rules, dtype=float)
    sigma = np.full_like(xbar, width)
    if consequent == "sum":
        ybar = np.clip(xbar.sum(axis=1), -1.0, 1.0)
    elif consequent == "zero":
        ybar = np.zeros(len(rules))
    else:
        raise ValueError(f"consequent: must be 'sum' or 'zero', got {consequent!r}")
    return pack(ybar, xbar, sigma)


def evaluate(x, theta, n_rules: int, n_inputs: int):
    """Output ``f``, firing strengths ``z`` (list) and their sum ``b`` of eq. (6).

    ``z`` and ``b`` are scaled by the common factor ``exp(min_l s_l)`` (s_l the rule's
    exponent) so that the strongest rule has z = 1; f = sum(ybar*z)/b is unchanged.

    ``x`` and ``theta`` may be numeric or CasADi symbols.
    """
    ybar, xbar, sigma = unpack(theta, n_rules, n_inputs)
    expo = []
    for l in range(n_rules):
        s = 0
        for i in range(n_inputs):
            s = s + ((x[i] - xbar[l][i]) / sigma[l][i]) ** 2
        expo.append(s)
    # Every use of z is through z_l/b, so a common factor cancels: shifting the exponents by
    # their minimum keeps f and the gradient unchanged and b >= 1 (no 0/0 when all rules
    # fire weakly).
    s_min = expo[0]
    for s in expo[1:]:
        s_min = ca.fmin(s_min, s)
    z = [ca.exp(-(s - s_min)) for s in expo]
    b = sum(z[1:], z[0])
    f = sum((ybar[l] * z[l] for l in range(1, n_rules)), ybar[0] * z[0]) / b
    return f, z, b


def update(x, theta, f_minus_d, rate, n_rules: int, n_inputs: int, fzb=None):
    """One simultaneous steepest-descent step of all parameters (module docstring).

    Parameters
    ----------
    x : array-like or casadi.SX
        Inputs (normalised) at which the error was made.
    theta : array-like or casadi.SX
        Packed parameters before the step.
    f_minus_d : scalar or casadi.SX
        The learning signal ``f - d`` (output minus desired output).
    rate : scalar or casadi.SX
        Learning rate ``a`` (>= 0).
    fzb : tuple, optional
        ``(f, z, b)`` of :func:`evaluate` at the same ``x`` and ``theta`` when the caller
        already has them (saves evaluating the rule base twice).

    Returns
    -------
    casadi.SX or casadi.DM
        Packed parameters after the step and the projections.
    """
    ybar, xbar, sigma = unpack(theta, n_rules, n_inputs)
    f, z, b = fzb if fzb is not None else evaluate(x, theta, n_rules, n_inputs)
    common = rate * f_minus_d / b
    new_y, new_x, new_s = [], [], []
    for l in range(n_rules):
        new_y.append(ca.fmin(ca.fmax(ybar[l] - common * z[l], -1.0), 1.0))
        g = common * (ybar[l] - f) * z[l]
        for i in range(n_inputs):
            dx = x[i] - xbar[l][i]
            s = sigma[l][i]
            new_x.append(xbar[l][i] - g * 2 * dx / s**2)
            new_s.append(ca.fmax(s - g * 2 * dx**2 / s**3, SIGMA_MIN))
    return ca.vertcat(*new_y, *new_x, *new_s)
