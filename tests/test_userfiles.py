"""The API reads and writes every file the commands read and write (issue 28, item 5).

Each kind of file (gains, parameters, sensors, tuning config) is written by the API, read
back by the reader the commands use, and compared with what was written: exact equality,
since TOML stores float64 values exactly (``repr`` round trip). The gains file
``study optimize`` writes (its own writer functions) is read by ``ss.settings(gains=...)``
(the ValueError of the issue), and a gains file the API writes drives ``study simulate
--gains``. The examples of docs/API.md's "Files" section are read by their readers.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import tomllib
from dataclasses import fields
from pathlib import Path

import pytest

import suspension_study as ss
from suspension_study.models.parameters import LIMIT_NAMES, PARAM_NAMES, get_params
from suspension_study.models.sensors import DEFAULT, SensorSet, SensorSpec
from suspension_study.optimizers.problem import Bound, Limits
from suspension_study.study.errors import UserError
from suspension_study.study.tuning import TuningConfig

REPO = Path(__file__).resolve().parents[1]


def test_gains_round_trip_and_settings_take_the_file(tmp_path):
    gains = {"skyhook": {"c_sky": 2512.3456789, "Kp": 0.25}, "lqr": {"K_1": -1.5e4}}
    s = ss.settings("paper", dt=1e-3)
    path = ss.save_gains(tmp_path / "g.toml", gains, settings=s)
    assert ss.load_gains(path) == gains
    assert ss.settings(gains=path).gains == gains
    assert ss.settings(gains=str(path)).gains == gains
    meta = tomllib.loads(path.read_text())["meta"]
    assert (meta["params"], meta["dt"]) == ("paper", 1e-3)
    with pytest.raises(UserError, match=r"^gains: .* tuned at dt = 0.001 s, but dt is 0.002 s"):
        ss.settings(gains=path, dt=2e-3)
    with pytest.raises(UserError, match=r"^gains: .* exists; pass overwrite=True"):
        ss.save_gains(path, gains)
    ss.save_gains(path, {"skyhook": {"c_sky": 1.0}}, overwrite=True)
    assert ss.load_gains(path) == {"skyhook": {"c_sky": 1.0}}
    with pytest.raises(UserError, match=r"^gains.nope: unknown controller"):
        ss.save_gains(tmp_path / "h.toml", {"nope": {"a": 1.0}})
    with pytest.raises(UserError, match=r"^gains.skyhook.c_sky: must be a finite number"):
        ss.save_gains(tmp_path / "h.toml", {"skyhook": {"c_sky": float("nan")}})
    assert not (tmp_path / "h.toml").exists()
    with pytest.raises(UserError, match=r"^gains: must be a dict"):
        ss.settings(gains=[("skyhook", {})])  # type: ignore[arg-type]


def test_the_gains_file_study_optimize_writes_is_read_by_the_api(tmp_path):
    """``study optimize``'s own writers (sections with status, costs and normalised values
    beside the gains) produce the file; ``ss.settings(gains=...)`` reads its gains."""
    from suspension_study.optimizers.result import TuningResult
    from suspension_study.study.optimize_run import dump_toml, gains_meta, gains_sections

    r = TuningResult(
        "skyhook", "Solve_Succeeded", True, True, 0.9, 0.8, 12, 3.0,
        {"c_sky": 2222.5, "Kp": 0.3, "Ki": 0.6}, {"c_sky": 2000.0, "Kp": 0.3, "Ki": 0.6},
        ["c_sky"], [0.1], True, True, {}, {}, [], [],
    )  # fmt: skip
    s = ss.settings("paper")
    doc = {"meta": gains_meta(s, TuningConfig()), **gains_sections({"skyhook": r}, {})}
    dump_toml(doc, tmp_path / "gains.toml")
    assert ss.settings(gains=tmp_path / "gains.toml").gains == {"skyhook": r.gains}


def test_a_gains_file_written_by_the_api_drives_the_command_line(tmp_path):
    from suspension_study.study.cli import main

    path = ss.save_gains(tmp_path / "g.toml", {"skyhook": {"c_sky": 1234.5}})
    out = tmp_path / "run"
    argv = ["simulate", "--controller", "skyhook", "--road", "step", "--duration", "0.1"]
    argv += ["--road-start", "0.02"]
    argv += ["--no-jit", "--gains", str(path), "--out", str(out)]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["gains"]["c_sky"] == 1234.5


def test_params_round_trip_with_tyre_rattle_space_and_provenance(tmp_path):
    p = get_params("alleyne1995").with_values(tyre="linear", rattle_space=0.0812, m_s=301.25)
    path = ss.save_params(p, tmp_path / "car.toml")
    q = ss.load_params(path)
    assert q.name == "car"
    for k in (*PARAM_NAMES, *LIMIT_NAMES, "tyre"):
        assert getattr(q, k) == getattr(p, k), k
    assert q.provenance["rattle_space"] == "override"
    assert ss.settings(params=path).params.as_dict() == p.as_dict()
    with pytest.raises(UserError, match=r"^params: .*must end in .toml"):
        ss.save_params(p, tmp_path / "car.txt")


def _spec_fields(s: SensorSpec) -> tuple:
    return tuple(getattr(s, f.name) for f in fields(SensorSpec) if f.name != "source")


def test_sensors_round_trip(tmp_path):
    custom = SensorSet(
        "mine", (SensorSpec("body_acc", 0.02, 0.1, 0.05, 200.0, 3), SensorSpec("force", 0.0))
    )
    for sensors in (DEFAULT, custom):
        path = ss.save_sensors(sensors, tmp_path / f"{sensors.name}.toml")
        back = ss.load_sensors(path)
        assert [_spec_fields(s) for s in back.specs] == [_spec_fields(s) for s in sensors.specs]
        assert ss.settings(sensors=path).sensors.specs == back.specs


def test_tuning_config_round_trip_with_limits(tmp_path):
    cfg = TuningConfig(
        bounds={"af-afc": {"K_e": (0.5, 200.0)}},
        start={"af-afc": {"H": 0.25}},
        tune={"af-afc": ("K_e", "K_de", "H")},
        scenarios=(
            {"name": "sine", "road": "sine", "weight": 1.0, "settings": {"amplitude": 0.04}},
            {"name": "bump", "road": "bump", "weight": 0.0, "settings": {}},
        ),
        duration=2.5,
        cost="iso2631_awk",
        limits=Limits(
            travel=0.08,
            road_holding=None,
            lift_off=False,
            force=1500.0,
            disk_margin=0.35,
            min_damping=None,
            bounds=(Bound("rattle_space_use", 0.5, "iso8608"), Bound("peak_force", 1800.0)),
        ),
    )
    path = ss.save_tuning_config(cfg, tmp_path / "cfg.toml")
    assert ss.load_tuning_config(path) == cfg
    passive_relative = TuningConfig(limits=Limits(kind="passive-relative", peak_allowance=0.1))
    path2 = ss.save_tuning_config(passive_relative, tmp_path / "cfg2.toml")
    assert ss.load_tuning_config(path2) == passive_relative
    with pytest.raises(UserError, match=r"^config.limits.travel_factor: not a config-file"):
        ss.save_tuning_config(TuningConfig(limits=Limits(travel_factor=0.5)), tmp_path / "x.toml")


def _doc_examples() -> dict[str, str]:
    text = (REPO / "docs" / "API.md").read_text()
    blocks = re.findall(r"```toml\n(# ([a-z ]+)\n.*?)```", text, flags=re.S)
    return {kind: body for body, kind in blocks}


def test_the_file_examples_of_the_api_doc_are_read_by_their_readers(tmp_path):
    ex = _doc_examples()
    assert set(ex) == {"gains file", "params file", "sensors file", "tuning config"}
    for kind, body in ex.items():
        (tmp_path / f"{kind.replace(' ', '_')}.toml").write_text(body)
    gains = ss.load_gains(tmp_path / "gains_file.toml")
    assert gains == {"skyhook": {"c_sky": 2500.0}, "lqr": {"K_1": 12000.0}}
    p = ss.load_params(tmp_path / "params_file.toml")
    assert (p.m_s, p.rattle_space, p.tyre) == (320.0, 0.08, "unilateral")
    sens = ss.load_sensors(tmp_path / "sensors_file.toml")
    acc = sens.spec("body_acc")
    assert (acc.noise_rms, acc.delay, acc.gain_error) == (
        0.05,
        2,
        DEFAULT.spec("body_acc").gain_error,
    )
    cfg = ss.load_tuning_config(tmp_path / "tuning_config.toml")
    assert cfg.limits.travel == 0.08 and cfg.limits.bounds == (
        Bound("rattle_space_use", 0.5, "iso8608"),
    )
    assert cfg.tune["af-afc"][-1] == "Ki" and cfg.start == {"af-afc": {"H": 0.25}}
