"""A controller added from outside the package runs through every study command.

The controller is written here with the public API only (``Controller``, ``GainSpec``,
``MEAS_NAMES``, ``force_loop_specs``, ``force_loop`` and
``suspension_study.register_controller``): a skyhook law with the package's force loop, the
same law as the built-in ``skyhook``. So besides running simulate, tune, linearise, Monte
Carlo and the report on it, its numbers must equal the built-in skyhook's.
"""

from __future__ import annotations

import contextlib
import io
import json

import casadi as ca
import numpy as np
import pandas as pd
import pytest

import suspension_study as ss
from suspension_study.models import registry
from suspension_study.models.catalog import make_loop
from suspension_study.models.controllers import (
    MEAS_NAMES,
    Controller,
    ControllerError,
    GainSpec,
    force_loop,
    force_loop_specs,
)
from suspension_study.models.force_loop import design_force_loop
from suspension_study.models.parameters import PARAMETER_SETS
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import simulate
from suspension_study.study.cli import main

NAME = "outside-skyhook"
LABEL = "outside skyhook"


def outside_skyhook(params, ts: float) -> Controller:
    """Skyhook written outside the package: force_cmd = -c_sky*zs_dot, the package's force loop."""
    specs = (
        GainSpec("c_sky", 2500.0, "N s/m", "skyhook damping", 10.0, 2e4, positive=True),
        *force_loop_specs(design_force_loop(params, ts)),
    )
    xc = ca.SX.sym("xc", 1)
    y = ca.SX.sym("y", len(MEAS_NAMES))
    ref = ca.SX.sym("ref")
    g = ca.SX.sym("g", len(specs))
    gn = {s.name: g[i] for i, s in enumerate(specs)}
    yn = {n: y[i] for i, n in enumerate(MEAS_NAMES)}
    i_v, q_next, f_cmd = force_loop(-gn["c_sky"] * yn["zs_dot"], yn, xc[0], gn, ts)
    step = ca.Function("outside_step", [xc, y, ref, g], [q_next, i_v, f_cmd])
    return Controller(NAME, specs, ("q_pi",), np.zeros(1), (), step, ts)


@pytest.fixture
def outside():
    entry = ss.register_controller(
        NAME, outside_skyhook, label=LABEL, colour="#8c564b", mc_references=("passive",)
    )
    yield entry
    ss.unregister_controller(NAME)


def run_main(argv: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        code = main(argv)
    return int(code), out.getvalue()


def test_registration_is_checked_and_undone(outside):
    assert registry.entry(NAME).summary.startswith("Skyhook written outside the package")
    assert NAME in registry.compared_names() and NAME in registry.tunable_names()
    assert (NAME, "passive") in registry.monte_carlo_pairs()
    with pytest.raises(ControllerError, match="already registered"):
        ss.register_controller(NAME, outside_skyhook, label="x", colour="k")
    with pytest.raises(ControllerError, match="built-in"):
        ss.unregister_controller("lqr")
    with pytest.raises(ControllerError, match="mc_references: unknown controller 'nope'"):
        ss.register_controller("y", outside_skyhook, label="y", colour="k", mc_references=("nope",))


def test_builtin_tables_read_from_the_registry():
    """The tables that used to be written per module, unchanged in content and order."""
    assert registry.compared_names() == (
        "passive",
        "skyhook",
        "lqr",
        "hinf",
        "lqg",
        "af",
        "af-afc",
    )
    assert registry.headline_order() == (
        "af-afc",
        "lqr",
        "hinf",
        "lqg",
        "af",
        "skyhook",
        "passive",
    )
    assert registry.export_compared_names() == ("skyhook", "lqr", "hinf", "lqg", "af", "af-afc")
    assert registry.monte_carlo_pairs() == (
        ("hinf", "lqr"),
        ("hinf", "passive"),
        ("lqg", "lqr"),
        ("lqg", "passive"),
        ("af-afc", "lqr"),
        ("af-afc", "af"),
        ("af-afc", "passive"),
    )
    assert registry.tunable_names() == ("skyhook", "lqr", "hinf", "lqg", "af", "af-afc")
    assert not registry.entry("hinf").full_state and not registry.entry("lqg").full_state
    assert registry.entry("lqr").full_state
    assert registry.realisations() == (("lqr", "lqg"),)
    assert registry.label_of("force-tracking") == "the PI force loop"


def test_outside_controller_simulates_like_the_builtin_skyhook(outside):
    """Same law, same machinery: identical response (tolerance 1e-12 relative, rounding)."""
    params = PARAMETER_SETS["paper"]
    road = make_road("step", 1.0, 1e-3)
    mine = simulate(make_loop(NAME, params), road, params, {"c_sky": 1800.0})
    ref = simulate(make_loop("skyhook", params), road, params, {"c_sky": 1800.0})
    a, b = mine.to_pandas(), ref.to_pandas()
    for col in ("zs", "zs_ddot", "force", "susp_defl"):
        scale = np.max(np.abs(b[col]))
        assert np.max(np.abs(a[col] - b[col])) <= 1e-12 * scale, col


def test_outside_controller_through_every_command_and_the_report(outside, tmp_path):
    root = tmp_path / "study"
    dur = ["--duration", "1"]
    code, out = run_main(
        [
            "compare",
            "--controllers",
            f"passive,skyhook,{NAME}",
            "--road",
            "step",
            *dur,
            "--out",
            str(root / "compare-nominal-step"),
        ]
    )
    assert code == 0, out
    metrics = json.loads((root / "compare-nominal-step" / "metrics.json").read_text())
    assert metrics[NAME]["rms_body_acc"] == pytest.approx(
        metrics["skyhook"]["rms_body_acc"], rel=1e-12
    )
    code, out = run_main(
        [
            "optimize",
            "--nominal-margins",
            "--controller",
            NAME,
            *dur,
            "--max-iter",
            "2",
            "--quiet",
            "--out",
            str(root / "optimize"),
        ]
    )
    assert code in (0, 1), out  # two iterations need not converge; it must run and report
    result = json.loads((root / "optimize" / "result.json").read_text())
    assert NAME in json.dumps(result)
    code, out = run_main(
        ["linear", "--controller", NAME, "--points", "20", "--out", str(root / "linear")]
    )
    assert code == 0, out
    poles = pd.read_csv(root / "linear" / "poles.csv")
    assert set(poles["controller"]) == {NAME}
    code, out = run_main(
        [
            "montecarlo",
            "--n",
            "2",
            "--controllers",
            f"passive,{NAME}",
            "--scenarios",
            "step",
            *dur,
            "--workers",
            "1",
            "--no-progress",
            "--out",
            str(root / "montecarlo"),
        ]
    )
    assert code == 0, out
    summary = json.loads((root / "montecarlo" / "summary.json").read_text())
    assert any(p["controller"] == NAME and p["reference"] == "passive" for p in summary["pairwise"])
    code, out = run_main(["report", "--from", str(root), "--no-pdf"])
    assert code == 0, out
    html = (root / "report" / "report.html").read_text()
    assert LABEL in html
