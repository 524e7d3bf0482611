"""Symbolic margin and damping constraints (models.margins_symbolic) and smooth clips.

Checked against what the module did not produce: the numeric loop transfers of
models.linearize, python-control's disk_margins on a dense grid, numpy eigenvalues of the
linearised closed loop, central finite differences, and np.clip.
"""

from __future__ import annotations

import casadi as ca
import control
import numpy as np
import pytest

from suspension_study.models.catalog import make_loop
from suspension_study.models.linearize import eigen_table, linearise, loop_transfers
from suspension_study.models.margins_symbolic import (
    GRID_ALLOWANCE,
    KS_RHO,
    N_FREQ,
    margin_expressions,
    symbolic_loops,
)
from suspension_study.models.parameters import get_params
from suspension_study.models.smooth import CLIP_WIDTH, smooth_clip
from tests import fdcheck

PARAMS = get_params("paper")

#: Gain points (changes from the nominal gains) with well-damped closed loops (zeta > 0.1),
#: the region the constraints keep the tuning in.
POINTS = [
    ("skyhook", {"Kp": 0.2, "Ki": 1.0}),
    ("skyhook", {"Kp": 0.1, "Ki": 0.1, "c_sky": 1000.0}),
    ("lqr", {"Kp": 0.2, "Ki": 0.1}),
    ("af", {"Kp": 0.2, "Ki": 1.0}),
    ("af-afc", {"Kp": 1.0, "Ki": 0.5}),
    ("af-afc", {"Kp": 0.5, "Ki": 1.0, "H": 0.5}),
]


def _functions(name: str):
    loop = make_loop(name, PARAMS)
    g = ca.MX.sym("g", len(loop.controller.gains))
    me = margin_expressions(loop, PARAMS.to_vector(), g, 0.3, 0.1)
    return loop, g, me, ca.Function("m", [g], [me.constraints, me.values])


@pytest.mark.parametrize(("name", "gains"), POINTS)
def test_symbolic_loops_equal_numeric_loop_transfers(name, gains):
    """Same matrices as models.linearize.loop_transfers (which python-control margins use).

    Tolerance 1e-12 absolute: both are the same Jacobians evaluated in floating point.
    """
    loop = make_loop(name, PARAMS)
    gv = loop.controller.gain_vector(gains)
    a_cl, loops = symbolic_loops(loop).evaluate(PARAMS.to_vector(), gv)
    numeric = loop_transfers(loop, PARAMS, gv)
    assert set(loops) == set(numeric) == {"force_loop", "outer_loop"}
    for key, mats in loops.items():
        lt = numeric[key]
        for m_sym, m_num in zip(mats, (lt.A, lt.B, lt.C, lt.D), strict=True):
            np.testing.assert_allclose(np.array(m_sym), m_num, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array(a_cl), linearise(loop, PARAMS, gv).A, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("name", "gains"), POINTS)
def test_grid_disk_margin_and_damping_match_python_control_and_numpy(name, gains):
    """Disk margins within 2 % of control.disk_margins on a 20000-point grid.

    The grid of N_FREQ = 300 points can miss the top of a sensitivity peak, so the grid
    value is never below the dense one (minus 1e-9) and is within 2 % of it (measured at most
    0.19 % at these points; a wrong sign in 1 - L or a wrong loop gives tens of %). The KS
    constraint lies between ((1 + GRID_ALLOWANCE) alpha_min/alpha_grid)^2 and that +
    log(N)/rho (its definition).
    The smallest damping ratio equals that of eigen_table's poles to 1e-9.
    """
    loop, _, me, fun = _functions(name)
    gv = loop.controller.gain_vector(gains)
    cons, vals = (np.array(v).ravel() for v in fun(gv))
    names = list(me.names)
    dense = 2 * np.pi * np.logspace(-2, np.log10(0.999 * 500.0), 20000)
    for key, lt in loop_transfers(loop, PARAMS, gv).items():
        dm_pc = float(control.disk_margins(lt.to_ss(), dense, skew=0.0)[0])
        j = names.index(f"disk_margin[{key}]")
        assert vals[j] >= dm_pc - 1e-9, (key, vals[j], dm_pc)
        assert vals[j] <= 1.02 * dm_pc, (key, vals[j], dm_pc)
        lower = ((1 + GRID_ALLOWANCE) * 0.3 / vals[j]) ** 2
        assert lower - 1e-12 <= cons[j] <= lower + np.log(N_FREQ) / KS_RHO + 1e-12
    zeta = eigen_table(linearise(loop, PARAMS, gv)).zeta.min()
    assert zeta > 0.0  # the points are stable (the damping value itself is checked next)
    assert vals[names.index("min_damping")] == pytest.approx(zeta, abs=1e-9)


@pytest.mark.parametrize(("name", "gains"), POINTS[::2])
def test_margin_gradients_match_central_differences(name, gains):
    """Exact Jacobian (AD through the loop matrices, eigenvector formula for the poles)
    against central differences, with a bound taken from the differences' own error.

    Each entry is differenced at the relative steps h, 2h and h/2 (h = 1e-5) and judged by
    the measured truncation and rounding error of D(h) (tests/fdcheck.py; the damping row,
    from eigenvalues, is rounding-limited: its error grows as h shrinks). The measured
    error itself must stay below 1e-3 of the row's largest entry, so that the bound still
    tells a right Jacobian from a wrong one (a missing transpose or conjugate gives errors
    of O(1) of that entry).
    """
    loop, g, me, fun = _functions(name)
    jac = ca.Function("j", [g], [ca.jacobian(me.constraints, g)])
    gv = loop.controller.gain_vector(gains)
    j_ad = np.array(jac(gv))
    # relative steps: the compensation's leakage gain is 6.6e-10 m/(s Pa), where an absolute
    # step would change the loop by orders of magnitude
    h = 1e-5 * np.where(gv != 0, np.abs(gv), 1.0)
    d_h, err = fdcheck.with_error(lambda x: np.array(fun(x)[0]).ravel(), gv, h)
    # the tuning differentiates with respect to the tunable gains only; the designed,
    # non-tunable compensation constants (ff_leak = 6.6e-10 with a derivative ~1e14 times
    # larger than the others) are left out
    cols = [i for i, s in enumerate(loop.controller.gains) if s.tunable]
    assert np.all(np.max(np.abs(d_h[:, cols]), axis=1) > 0)
    fdcheck.assert_matches(j_ad[:, cols], d_h[:, cols], err[:, cols])


def test_unstable_loop_violates_damping():
    """Kp = 10 destabilises the skyhook force loop (numpy poles outside the unit circle):
    the damping value is negative and its constraint > 1, whatever the grid disk margin."""
    loop, _, me, fun = _functions("skyhook")
    gv = loop.controller.gain_vector({"Kp": 10.0})
    assert not linearise(loop, PARAMS, gv).is_stable
    cons, vals = (np.array(v).ravel() for v in fun(gv))
    k = list(me.names).index("min_damping")
    assert vals[k] < 0 and cons[k] > 1


def test_smooth_clip_bounds_identity_and_c1():
    """Exact bounds, identity h inside, at most h/4 from np.clip, and a continuous slope.

    h = CLIP_WIDTH*(hi - lo)/2. The slope (CasADi AD) on either side of each corner of the
    blend differs by less than 1e-6 (a kink would jump by 1/2 or 1).
    """
    lo, hi = -2.0, 3.0
    h = CLIP_WIDTH * (hi - lo) / 2
    v = ca.SX.sym("v")
    f = ca.Function("f", [v], [smooth_clip(v, lo, hi), ca.jacobian(smooth_clip(v, lo, hi), v)])
    xs = np.linspace(-5, 6, 20001)
    y = np.array(f(xs)[0]).ravel()
    assert np.all((y >= lo) & (y <= hi))
    inside = (xs >= lo + h) & (xs <= hi - h)
    np.testing.assert_array_equal(y[inside], xs[inside])
    outside = (xs <= lo - h) | (xs >= hi + h)
    np.testing.assert_array_equal(y[outside], np.clip(xs[outside], lo, hi))
    assert np.max(np.abs(y - np.clip(xs, lo, hi))) <= h / 4 + 1e-15
    assert np.abs(float(f(hi)[0]) - (hi - h / 4)) < 1e-15
    for corner in (lo - h, lo + h, hi - h, hi + h):
        left, right = float(f(corner - 1e-9)[1]), float(f(corner + 1e-9)[1])
        assert abs(left - right) < 1e-6
