"""The Python API (``import suspension_study as ss``): plain data in, ``.to_pandas()`` out.

The API runs the same code as the command line, so its numbers must equal the CLI's files
exactly (``==``: same operations on the same data). The example script runs as documented.
"""

from __future__ import annotations

import contextlib
import io
import json
import runpy
from pathlib import Path

import pandas as pd
import pytest

import suspension_study as ss
from suspension_study.models import registry
from suspension_study.study.cli import main
from suspension_study.study.errors import UserError

REPO = Path(__file__).resolve().parents[1]


def test_quickstart_example_runs():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        runpy.run_path(str(REPO / "examples" / "quickstart.py"), run_name="__main__")
    text = out.getvalue()
    assert "skyhook on a 5 cm step" in text and "soft skyhook: RMS body acceleration" in text
    assert "soft-skyhook" not in ss.models.registry.all_names()


def test_compare_equals_the_command_line(tmp_path):
    road = ss.RoadSpec("sine", duration=1.0, settings={"amplitude": 0.02, "frequency": 2.0})
    api = ss.compare(["passive", "lqr"], road, settings=ss.settings("paper"))
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(
            ["compare", "--controllers", "passive,lqr", "--road", "sine", "--amplitude", "0.02",
             "--frequency", "2", "--duration", "1", "--no-jit", "--out", str(tmp_path / "c")]
        )  # fmt: skip
    assert code == 0
    cli = json.loads((tmp_path / "c" / "metrics.json").read_text())
    table = api.to_pandas()
    assert list(table.index) == ["passive", "lqr"]
    for name in ("passive", "lqr"):
        assert api.metrics[name] == cli[name]
        assert table.loc[name, "rms_body_acc"] == cli[name]["rms_body_acc"]
    series = api.runs["lqr"].to_pandas()
    assert len(series) == 1000 and series["t"].iloc[1] == pytest.approx(1e-3, rel=1e-12)


def test_linearise_and_bad_input():
    lin = ss.linearise("skyhook")
    poles = lin.to_pandas()
    assert {"f_n_hz", "zeta", "stable"} <= set(poles.columns)
    assert bool(poles["stable"].all()) == lin.stability["stable"]
    with pytest.raises(UserError, match="road: unknown road 'gravel'"):
        ss.simulate("passive", "gravel")


def test_tune_and_montecarlo_tiny(tmp_path):
    tuned = ss.tune(
        "skyhook",
        scenarios=("step",),
        duration=1.0,
        options=ss.SolverOptions(max_iter=2, quiet=True, margin_plants=0),
    )
    assert set(tuned.gains) >= {"c_sky", "Kp", "Ki"}
    assert len(tuned.to_pandas()) >= 1
    mc = ss.montecarlo(
        2, tmp_path / "mc", controllers=("passive", "skyhook"), scenarios=("step",), duration=1.0
    )
    rows = mc.to_pandas()
    assert len(rows) == 2 * 2 * 1 and set(rows["controller"]) == {"passive", "skyhook"}
    assert (tmp_path / "mc" / "summary.json").is_file()


def _cli(argv: list[str]) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0


def test_linear_analysis_equals_the_command_line(tmp_path):
    from suspension_study.study.linear_analysis import frequency_grid

    s = ss.settings("paper")
    spec = ss.LinearSpec(("skyhook",), freq_hz=tuple(frequency_grid(0.5, 50.0, 20, s.dt)))
    api = ss.linear_analysis(spec, settings=s)
    _cli(["linear", "--controller", "skyhook", "--freq-min", "0.5", "--freq-max", "50",
          "--points", "20", "--no-jit", "--out", str(tmp_path / "l")])  # fmt: skip
    cli_poles = pd.read_csv(tmp_path / "l" / "poles.csv")
    pd.testing.assert_frame_equal(api.to_pandas(), cli_poles, check_exact=False, rtol=1e-15)
    margins = json.loads((tmp_path / "l" / "margins.json").read_text())
    assert json.loads(json.dumps(api.margins_document())) == margins
    with pytest.raises(UserError, match=r"^freq-max: must be below the Nyquist frequency 500 Hz"):
        frequency_grid(1.0, 600.0, 10, s.dt)


def test_force_tracking_and_sweep_equal_the_command_line(tmp_path):
    s = ss.settings("paper")
    ft = ss.force_tracking(ss.ForceTrackingSpec(duration=1.5, settle=0.5), settings=s)
    _cli(["force-tracking", "--duration", "1.5", "--settle", "0.5", "--no-jit",
          "--out", str(tmp_path / "f")])  # fmt: skip
    assert ft.metrics == json.loads((tmp_path / "f" / "metrics.json").read_text())
    assert list(ft.to_pandas().index) == ["sine", "square", "sawtooth"]
    with pytest.raises(UserError, match=r"^settle: must be >= 0 s and below the duration"):
        ss.ForceTrackingSpec(duration=1.0, settle=1.0)

    spec = ss.SweepSpec("m_s", (250.0, 350.0), ("lqr",), road="step", duration=0.5)
    sw = ss.sweep(spec, settings=s).to_pandas()
    _cli(["sweep", "--param", "m_s", "--values", "250,350", "--controllers", "lqr",
          "--duration", "0.5", "--no-jit", "--out", str(tmp_path / "s")])  # fmt: skip
    cli = pd.read_csv(tmp_path / "s" / "sweep.csv")
    assert set(sw["controller"]) == {"passive", "lqr"} and (sw["status"] == "ok").all()
    pd.testing.assert_frame_equal(sw, cli, check_exact=False, rtol=1e-15)
    with pytest.raises(UserError, match=r"^param: unknown parameter 'mass'"):
        ss.SweepSpec("mass", (1.0,), ("lqr",))


def test_export_writes_the_command_lines_files(tmp_path):
    spec = ss.ExportSpec("skyhook", steps=50, compile=False)
    res = ss.export(spec, tmp_path / "api", settings=ss.settings("paper"))
    _cli(["export", "--controller", "skyhook", "--steps", "50", "--no-compile", "--no-jit",
          "--out", str(tmp_path / "cli")])  # fmt: skip
    names = sorted(p.name for p in (tmp_path / "api").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "cli").iterdir())
    for f in ("skyhook_controller.c", "skyhook_controller.h", "inputs.csv", "reference.csv"):
        assert (tmp_path / "api" / f).read_bytes() == (tmp_path / "cli" / f).read_bytes(), f
    assert res.check is None and res.stem == "skyhook_controller"
    assert list(res.to_pandas()["controller"]) == list(registry.export_compared_names())
    mine = tmp_path / "mine"  # one rule for every command's folder (issue 29)
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match=r"^out: .* not empty and was not made by this tool"):
        ss.export(spec, mine)


def test_simulate_refuses_a_road_of_another_spacing():
    road = ss.RoadSpec("step", duration=0.5).build(2e-3)
    with pytest.raises(UserError, match=r"^road: sampled every 0.002 s, but the settings' dt"):
        ss.simulate("passive", road)
    assert ss.simulate("passive", road, settings=ss.settings(dt=2e-3)).road is road
