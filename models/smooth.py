"""Smooth (C1) counterparts of the hard clips of the controllers.

The hard clips ``min(max(v, lo), hi)`` make the tuning cost only piecewise smooth: where a
clip switches between active and inactive as a gain varies, the gradient jumps, and a
gradient-based optimizer cannot converge to a kink. Each function here replaces a corner
of the clip by a quadratic blend of half-width ``h``; it is continuously differentiable
(second derivative piecewise constant), branch-free (``fmin``/``fmax`` only, so CasADi's C
code generation and the exported controller use the same expressions), and works on numbers
and on CasADi symbols alike.

The blend is the smooth ramp ``ramp_h(x) = (clip(x, -h, h) + h)^2/(4h) + max(x - h, 0)``:
0 for ``x <= -h``, ``x`` for ``x >= h``, and at most ``h/4`` above ``max(x, 0)`` (at x = 0).

:func:`smooth_clip` keeps the hard bounds exactly (the blend is centred on each bound): the
output equals ``v`` at least ``h`` inside the bounds, equals the bound at least ``h`` outside,
and differs from the hard clip by at most ``h/4`` (at ``v`` on a bound). The half-width is
relative, ``h = width*(hi - lo)/2`` with :data:`CLIP_WIDTH` = 0.05: 5 % of the half-range
(0.05 on the normalised [-1, 1] signals), largest deviation 1.25 % of the half-range.

It replaces the saturations applied once per sample (valve current, force command, the fuzzy
inputs and the AF1 sliding variable). The clamps on *states* (PI integrator anti-windup,
projections of the learned fuzzy parameters) stay hard: applied to the state every sample, a
blend would pull a state sitting on a bound inside it step after step (the initial rule base
has consequents on +-1, a zero learning rate would no longer leave it unchanged, and the
integrator would no longer reach its clamp).
"""

from __future__ import annotations

import casadi as ca

#: Default relative half-width of :func:`smooth_clip` (fraction of the half-range).
CLIP_WIDTH = 0.05


def smooth_ramp(x, h):
    """C1 ramp: 0 for x <= -h, x for x >= h, ``(x + h)^2/(4h)`` in between (h > 0)."""
    return (ca.fmin(ca.fmax(x, -h), h) + h) ** 2 / (4 * h) + ca.fmax(x - h, 0)


def smooth_max(a, b, h):
    """C1 maximum of a and b (exact where ``|a - b| >= h``, at most h/4 above max)."""
    return b + smooth_ramp(a - b, h)


def smooth_min(a, b, h):
    """C1 minimum of a and b (exact where ``|a - b| >= h``, at most h/4 below min)."""
    return a - smooth_ramp(a - b, h)


def smooth_clip(v, lo, hi, width: float = CLIP_WIDTH):
    """C1 saturation of v to [lo, hi] (module docstring; ``h = width*(hi - lo)/2``).

    Parameters
    ----------
    v, lo, hi : float or casadi.SX/MX
        Signal and bounds (``hi - lo > 0``; any unit, the result has the unit of ``v``).
    width : float
        Half-width of the blend as a fraction of the half-range, ``0 < width <= 0.5``.
    """
    h = width * (hi - lo) / 2
    return smooth_min(smooth_max(v, lo, h), hi, h)
