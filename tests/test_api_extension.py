"""The issue's acceptance test, through the Python API alone.

A controller written outside the package (:func:`tests.test_registry.outside_skyhook`: the
skyhook law with the package's force loop, built from public pieces only) is registered with
``ss.register_controller`` and run with ``ss.simulate``, ``ss.tune``, ``ss.linearise``,
``ss.montecarlo`` and ``ss.report``; no edit of the package, no command line. Being the same
law as the built-in ``skyhook``, every number must equal the built-in controller's run with
the same settings: that is the check that the registry carries it through each step (a
step that silently fell back to another controller, dropped its gains or its force loop
would differ by far more than the 1e-9 relative allowed for rounding in a differently
ordered expression graph).
"""

from __future__ import annotations

import numpy as np
import pytest

import suspension_study as ss
from tests.test_registry import LABEL, NAME, outside  # noqa: F401  (outside is a fixture)

REL = 1e-9  #: measured 0 (bitwise equal) here; allows rounding in a differently built graph


def _close(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return bool(np.all(np.abs(a - b) <= REL * np.maximum(np.abs(b), 1e-300)))


def test_outside_controller_through_the_public_api(outside, tmp_path):  # noqa: F811
    s = ss.settings("paper", gains={NAME: {"c_sky": 1800.0}, "skyhook": {"c_sky": 1800.0}})
    road = ss.RoadSpec("step", duration=1.0)

    mine, ref = ss.simulate(NAME, road, settings=s), ss.simulate("skyhook", road, settings=s)
    for col in ("zs", "zs_ddot", "force", "susp_defl", "i_v"):
        assert _close(mine.to_pandas()[col], ref.to_pandas()[col]), col
    assert mine.metrics.keys() == ref.metrics.keys()
    assert _close(list(mine.metrics.values()), list(ref.metrics.values()))

    opts = ss.SolverOptions(max_iter=3, quiet=True, margin_plants=0)
    t_mine = ss.tune(NAME, scenarios=("step",), duration=1.0, options=opts)
    t_ref = ss.tune("skyhook", scenarios=("step",), duration=1.0, options=opts)
    assert t_mine.gains.keys() == t_ref.gains.keys()
    assert _close(list(t_mine.gains.values()), list(t_ref.gains.values()))
    assert t_mine.gains != t_mine.result.start_gains  # the optimizer moved it
    assert t_mine.result.cost_final == pytest.approx(t_ref.result.cost_final, rel=REL)
    assert len(t_mine.to_pandas()) == len(t_ref.to_pandas()) >= 1

    l_mine, l_ref = ss.linearise(NAME, settings=s), ss.linearise("skyhook", settings=s)
    p_mine = l_mine.to_pandas().sort_values(["z_real", "z_imag"])
    p_ref = l_ref.to_pandas().sort_values(["z_real", "z_imag"])
    assert _close(p_mine["z_abs"], p_ref["z_abs"]) and l_mine.stability["stable"]
    assert l_mine.stability["disk_margin"] == pytest.approx(l_ref.stability["disk_margin"])

    mc = ss.montecarlo(
        2,
        tmp_path / "study" / "montecarlo",
        controllers=("passive", "skyhook", NAME),
        scenarios=("step",),
        duration=1.0,
        settings=s,
    )
    rows = mc.to_pandas().set_index(["sample", "controller"])["rms_body_acc"]
    assert _close(rows.xs(NAME, level="controller"), rows.xs("skyhook", level="controller"))
    assert any(
        p["controller"] == NAME and p["reference"] == "passive" for p in mc.summary["pairwise"]
    )

    written = ss.report(tmp_path / "study")
    html = next(p for p in written if p.name == "report.html").read_text()
    assert LABEL in html
