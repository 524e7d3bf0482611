"""Plugins reach the command line: a package written outside suspension_study registers a
groundhook controller, a double-bump road, its scenario and a cost, and the ``study``
commands use them without a file of the package edited.

The plugin (the example of docs/API.md, :func:`documented_plugin`) is written into
``tmp_path`` and reaches the commands in the two ways a user has: ``study --plugin MODULE``
(or ``$SUSPENSION_STUDY_PLUGINS``) with the module on ``PYTHONPATH``, and an entry point of an
installed package (pip installs it into a target folder; skipped when pip cannot build it
offline). Every command runs in its own process, as a user's does. The checks are on what
the plugin's entries compute, not only that they run: the double-bump road's peaks are where
its settings put them (the ``--road-gap`` flag reached the road), the groundhook damper
lowers the dynamic tyre load against passive (what a damper on the wheel is for), the tuning
wrote the groundhook's gains under the plugin's cost, and the Monte Carlo holds the
groundhook's samples.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import suspension_study as ss
from suspension_study.models import controllers as c
from suspension_study.models.parameters import get_params
from suspension_study.study import pipeline, plugins

REPO = Path(__file__).resolve().parents[1]


def documented_plugin() -> str:
    """The plugin of docs/API.md ("Plugins"): a groundhook law (the actuator pushes the wheel
    with -c_gh*zu_dot, so the body's force command is +c_gh*zu_dot), a road of two 1 - cos
    bumps a gap apart and a scenario on it; public API only. The test runs the documented
    example itself, with a mean-square tuning cost added (:data:`COST`)."""
    text = (REPO / "docs" / "API.md").read_text()
    (body,) = re.findall(r"```python\n# groundhook_plugin/__init__.py\n(.*?)```", text, re.S)
    return body


#: A tuning cost the plugin adds to the documented example.
COST = """
import casadi as ca

ss.register_cost(
    "ms_body_acc",
    lambda acc, dt: float(np.mean(np.asarray(acc) ** 2)),
    lambda acc, dt: ca.sumsqr(acc) / acc.numel(),
    "mean-square body acceleration",
)
"""

PYPROJECT = """
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "groundhook-plugin"
version = "0.1.0"

[project.entry-points."suspension_study.plugins"]
groundhook = "groundhook_plugin"

[tool.setuptools]
packages = ["groundhook_plugin"]
"""


#: The global option that loads the plugin.
PLUG = ("--plugin", "groundhook_plugin")


def write_plugin(root: Path) -> Path:
    pkg = root / "groundhook_plugin"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(documented_plugin() + COST)
    return root


def study(args: list[str], path: Path | None, env: dict | None = None, cwd: Path | None = None):
    """``study ARGS`` in its own process with ``path`` on PYTHONPATH."""
    environ = {k: v for k, v in os.environ.items() if k != plugins.ENV}
    if path is not None:
        environ["PYTHONPATH"] = os.pathsep.join([str(path), environ.get("PYTHONPATH", "")])
    environ.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "suspension_study", *args],
        capture_output=True,
        text=True,
        env=environ,
        cwd=cwd,
        timeout=600,
    )


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory) -> Path:
    return write_plugin(tmp_path_factory.mktemp("plugin"))


def check_compare(out: Path) -> None:
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"passive", "groundhook"}
    # the damper on the wheel: a lower dynamic tyre load than passive on the same road
    tyre = {k: v["rms_dyn_tyre_load_ratio"] for k, v in metrics.items()}
    assert tyre["groundhook"] < tyre["passive"], tyre
    # the road of --road-gap 4: 1 m bumps at 10 m/s from 0.3 s, peaks 0.05 s into each,
    # the second starting (1 + 4)/10 s after the first; at the 1 ms samples exactly
    ts = pd.read_parquet(out / "groundhook" / "timeseries.parquet")
    t, z = ts["t"].to_numpy(), ts["zr"].to_numpy()
    first, second = t < 0.6, t >= 0.6
    assert t[first][np.argmax(z[first])] == pytest.approx(0.35, abs=1e-9)
    assert t[second][np.argmax(z[second])] == pytest.approx(0.85, abs=1e-9)
    assert z.max() == pytest.approx(0.04, rel=1e-12)
    manifest = json.loads((out / "manifest.json").read_text())
    assert [p["target"] for p in manifest["plugins"]] == ["groundhook_plugin"]


def test_build_controller_is_the_builtin_skyhook():
    """The helper gives the built-in skyhook from its law alone: same gains, states and step.

    Both are the same CasADi expressions of the same inputs (the helper calls the force loop
    the built-ins use), so the outputs are equal to the last bit, not within a tolerance.
    """
    params, ts = get_params("paper"), 1e-3
    builtin = c.skyhook(ts, c.design_force_loop(params, ts))
    gain = ss.GainSpec("c_sky", 2500.0, "N s/m", "skyhook damping", 10.0, 2e4, positive=True)
    law = lambda y, g, xc: -g["c_sky"] * y["zs_dot"]  # noqa: E731
    mine = ss.build_controller("skyhook", law, [gain], ts=ts, params=params)
    assert mine.gain_names == builtin.gain_names
    assert mine.state_names == builtin.state_names
    assert mine.extra_names == builtin.extra_names
    rng = np.random.default_rng(0)
    g = builtin.gain_vector()
    for _ in range(5):
        y, xc, ref = rng.normal(size=len(c.MEAS_NAMES)), rng.normal(size=1), rng.normal()
        for a, b in zip(builtin.step(xc, y, ref, g), mine.step(xc, y, ref, g), strict=True):
            np.testing.assert_array_equal(np.array(a), np.array(b))


def test_build_controller_with_states_and_refusals():
    """A law with a state of its own (a first-order filter of the wheel velocity) and an
    extra output; wrong declarations are refused with the field named."""
    gains = [
        ss.GainSpec("c_gh", 1500.0, "N s/m", "groundhook damping", 10.0, 2e4),
        ss.GainSpec("a", 0.5, "1", "filter pole", 0.0, 1.0, tunable=False),
    ]

    def law(y, g, xc):
        v = g["a"] * xc[0] + (1 - g["a"]) * y["zu_dot"]
        return g["c_gh"] * v, v, [v]

    ctl = ss.build_controller("filtered", law, gains, states=("v_f",), outputs=("v_f",))
    assert ctl.state_names == ("v_f", "q_pi") and ctl.extra_names == ("v_f",)
    y = np.zeros(len(c.MEAS_NAMES))
    y[c.MEAS_NAMES.index("zu_dot")] = 1.0
    xc_next, _, aux = ctl.step(np.zeros(2), y, 0.0, ctl.gain_vector())
    assert float(xc_next[0]) == pytest.approx(0.5, rel=1e-15)  # (1 - a)*1
    assert float(aux[1]) == pytest.approx(0.5, rel=1e-15)
    with pytest.raises(c.ControllerError, match=r"^gains: Kp"):
        ss.build_controller("x", law, [ss.GainSpec("Kp", 1.0, "1", "clash", 0.1, 10.0)])
    with pytest.raises(c.ControllerError, match=r"^law: "):
        ss.build_controller("x", lambda y, g, xc: g["c_gh"], gains[:1], states=("s",))
    with pytest.raises(c.ControllerError, match=r"^x0: "):
        ss.build_controller("x", law, gains, states=("s",), x0=(0.0, 1.0))


def test_a_plugin_that_fails_is_one_line(plugin_path, tmp_path):
    (tmp_path / "broken_plugin.py").write_text("raise RuntimeError('no road today')\n")
    for args, expected in (
        (["--plugin", "no_such_plugin"], "study: error: plugin: cannot import 'no_such_plugin': "),
        (["--plugin", "broken_plugin"], "study: error: plugin: cannot import 'broken_plugin': "),
    ):
        res = study([*args, "compare", "--help"], tmp_path)
        assert res.returncode == 2, res.stderr
        assert res.stderr.startswith(expected) and res.stderr.count("\n") == 1, res.stderr
        assert "Traceback" not in res.stderr and res.stdout == ""
    res = study(["compare", "--help"], tmp_path, env={plugins.ENV: "broken_plugin"})
    assert res.returncode == 2 and "RuntimeError: no road today" in res.stderr


def test_plugin_reaches_compare_optimize_and_montecarlo(plugin_path, tmp_path):
    """``--plugin`` for compare and optimize, the environment variable for the Monte Carlo."""
    res = study([*PLUG, "compare", "--help"], plugin_path)
    assert res.returncode == 0, res.stderr
    assert "double-bump" in res.stdout and "--road-gap" in res.stdout
    assert "distance between the two bumps, m" in res.stdout

    fast = ["--no-jit", "--duration", "1"]
    compare = "compare --controllers passive,groundhook --road double-bump --road-gap 4"
    res = study([*PLUG, *compare.split(), "--out", str(tmp_path / "cmp"), *fast], plugin_path)
    assert res.returncode == 0, res.stderr
    check_compare(tmp_path / "cmp")

    config = tmp_path / "tune.toml"
    config.write_text(
        'duration = 1.0\n[[scenarios]]\nname = "double-bump"\nroad = "double-bump"\n'
        "settings = { gap = 4.0 }\n"
    )
    optimize = "optimize --controller groundhook --cost ms_body_acc --max-iter 3 --quiet --no-jit"
    paths = ["--config", str(config), "--out", str(tmp_path / "opt")]
    res = study([*PLUG, *optimize.split(), *paths], plugin_path)
    assert res.returncode == 0, res.stderr
    # read as TOML: this process has not loaded the plugin, so ss.load_gains refuses it
    gains = tomllib.loads((tmp_path / "opt" / "gains.toml").read_text())
    assert gains["meta"]["cost"] == "ms_body_acc" and gains["groundhook"]["gains"]["c_gh"] > 0
    result = json.loads((tmp_path / "opt" / "result.json").read_text())
    assert result["config"]["cost"] == "ms_body_acc"
    assert result["controllers"]["groundhook"]["iterations"] <= 3

    montecarlo = "montecarlo --n 10 --controllers passive,groundhook --scenarios double-bump"
    res = study(
        [*montecarlo.split(), "--out", str(tmp_path / "mc"), *fast],
        plugin_path,
        env={plugins.ENV: "groundhook_plugin"},
    )
    assert res.returncode == 0, res.stderr
    samples = pd.read_parquet(tmp_path / "mc" / "samples.parquet")
    runs = samples.groupby(["controller", "scenario"]).size().to_dict()
    assert runs == {("groundhook", "double-bump"): 10, ("passive", "double-bump"): 10}
    assert (samples["status"] == "ok").all()


def test_plugin_from_an_installed_package_entry_point(plugin_path, tmp_path):
    """pip installs the plugin package (its entry point in the group) into a target folder;
    ``study`` then finds it with no option. Skipped when pip cannot build it offline."""
    src = tmp_path / "src"
    write_plugin(src)
    (src / "pyproject.toml").write_text(PYPROJECT)
    site = tmp_path / "site"
    # the build backend comes from the index pip is configured with (a local one here); the
    # environment's own setuptools is tried first, where it can build wheels
    for isolation in (["--no-build-isolation"], []):
        install = [*"-m pip install --no-deps --quiet".split(), *isolation, "--target"]
        pip = subprocess.run(
            [sys.executable, *install, str(site), str(src)],
            capture_output=True,
            text=True,
            timeout=300,
        )
        if pip.returncode == 0:
            break
    else:
        pytest.skip(f"pip cannot install the plugin package offline: {pip.stderr[-300:]}")
    assert (site / "groundhook_plugin").is_dir()
    compare = "compare --controllers passive,groundhook --road double-bump --road-gap 4"
    fast = ["--no-jit", "--duration", "1"]
    res = study([*compare.split(), "--out", str(tmp_path / "cmp"), *fast], site, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    check_compare(tmp_path / "cmp")
    (plugin,) = json.loads((tmp_path / "cmp" / "manifest.json").read_text())["plugins"]
    assert plugin["source"] == "entry point" and plugin["distribution"].startswith("groundhook")


@pytest.mark.slow
def test_plugin_reaches_study_run(plugin_path, tmp_path):
    """``study run --quick`` with the plugin: every step sees the groundhook (in the tuning,
    the comparisons and the Monte Carlo) and the report names it."""
    out = tmp_path / "run"
    res = study([*PLUG, "run", "--quick", "--out", str(out)], plugin_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "groundhook" in tomllib.loads((out / "optimize" / "gains.toml").read_text())
    assert "groundhook" in json.loads((out / "compare-tuned-step" / "metrics.json").read_text())
    assert "groundhook" in set(pd.read_parquet(out / "montecarlo" / "samples.parquet").controller)
    assert "groundhook" in (out / "report" / "report.html").read_text()
    record = json.loads((out / "run.json").read_text())
    assert record["command"].startswith("study --plugin groundhook_plugin run ")
    assert [p["target"] for p in record["plugins"]] == ["groundhook_plugin"]


def test_the_plugins_are_in_the_step_cache_key(monkeypatch, tmp_path):
    """A step's key changes with the plugins loaded and with their code, not with how they
    were named (``--plugin`` or the environment)."""
    argv = ["compare", "--out", str(tmp_path / "x")]
    monkeypatch.setattr(plugins, "_LOADED", {})
    bare = pipeline.step_hash(argv, tmp_path, {})
    one = plugins.Plugin("p", "option", "p", "", "0" * 16)
    monkeypatch.setattr(plugins, "_LOADED", {"p": one})
    with_p = pipeline.step_hash(argv, tmp_path, {})
    monkeypatch.setattr(
        plugins, "_LOADED", {"p": plugins.Plugin("p", "environment", "p", "", "0" * 16)}
    )
    assert pipeline.step_hash(argv, tmp_path, {}) == with_p != bare
    monkeypatch.setattr(plugins, "_LOADED", {"p": plugins.Plugin("p", "option", "p", "", "1" * 16)})
    assert pipeline.step_hash(argv, tmp_path, {}) not in (with_p, bare)


def test_entry_points_may_be_callables_and_load_once(monkeypatch, tmp_path):
    """An entry point ``module:callable`` is called (once per process); one that is neither
    a module nor a callable, or whose callable raises, is one line naming it."""
    (tmp_path / "ep_probe.py").write_text(
        "calls = []\n"
        "def register():\n    calls.append(1)\n"
        "def broken():\n    raise ValueError('bad table')\n"
        "NOT_CALLABLE = 3\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(plugins, "_LOADED", {})
    monkeypatch.delenv(plugins.ENV, raising=False)

    def group(*eps: str):
        points = [metadata.EntryPoint(f"p{i}", v, plugins.GROUP) for i, v in enumerate(eps)]
        monkeypatch.setattr(plugins.metadata, "entry_points", lambda group: points)

    group("ep_probe:register")
    plugins.load_plugins()
    (loaded,) = plugins.load_plugins()
    import ep_probe

    assert ep_probe.calls == [1] and loaded.source == "entry point"
    assert loaded.target == "ep_probe:register" and len(loaded.digest) == 16
    for value, message in (
        ("ep_probe:broken", "plugin: entry point 'p0' (ep_probe:broken) failed: ValueError: bad"),
        ("ep_probe:NOT_CALLABLE", "plugin: entry point 'p0' (ep_probe:NOT_CALLABLE) is neither"),
        ("ep_nowhere:f", "plugin: cannot import entry point 'p0' (ep_nowhere:f): Module"),
    ):
        group(value)
        with pytest.raises(plugins.PluginError) as info:
            plugins.load_plugins()
        assert str(info.value).startswith(message), str(info.value)
