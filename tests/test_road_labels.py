"""The words that describe a road, and what kind of road it is, come from its entry in the
road table (:data:`models.roads.ROADS`).

The expected strings of the built-in roads were produced by the code before the road's
descriptions moved into the table (the if/elif chains on the road's name in
``reports/html/common.py`` and ``study/cli/common.py``, commit eb8131a), run on the same
settings; they pin that the move changed no text a report, a figure title or a table header
shows for a built-in road. The comparison is exact: these are strings, nothing is rounded
by the test. A road registered in the test (as a plugin does) gets its words and its kind
read without a file of the package edited; the table is restored after each such test.
"""

from __future__ import annotations

import argparse
from types import SimpleNamespace

import numpy as np
import pytest

from suspension_study.models import roads
from suspension_study.models.roads import ROADS, RoadError, make_road, register_road
from suspension_study.reports.html.common import _short_road, road_label
from suspension_study.reports.html.setup_section import lift_off_elsewhere
from suspension_study.study.cli.common import road_options, road_settings, run_title

#: (road, settings given) -> (report label, table header, figure title), from the old chains.
BUILT_IN = [
    (
        "step",
        {},
        "step road (6 cm at 0.5 s)",
        "step",
        "step 60 mm at 0.5 s, paper parameters, nominal gains, 3 s",
    ),
    (
        "step",
        {"height": 0.08, "t_step": 0.25, "patch": 0.15, "speed": 12.0},
        "step road (8 cm at 0.25 s)",
        "step",
        "step 80 mm at 0.25 s (over a 150 mm patch at 12 m/s), paper parameters, nominal gains, "
        "3 s",
    ),
    (
        "step",
        {"height": 0.0625, "t_step": 0.3333},
        "step road (6.25 cm at 0.333 s)",
        "step",
        "step 62.5 mm at 0.3333 s, paper parameters, nominal gains, 3 s",
    ),
    (
        "sine",
        {},
        "sine road (5 cm, 3 Hz)",
        "sine",
        "sine 50 mm at 3 Hz, paper parameters, nominal gains, 3 s",
    ),
    (
        "sine",
        {"amplitude": 0.02, "frequency": 1.5, "t_start": 0.1},
        "sine road (2 cm, 1.5 Hz)",
        "sine",
        "sine 20 mm at 1.5 Hz, paper parameters, nominal gains, 3 s",
    ),
    (
        "sine",
        {"amplitude": 0.01234, "frequency": 2.345},
        "sine road (1.23 cm, 2.35 Hz)",
        "sine",
        "sine 12.34 mm at 2.345 Hz, paper parameters, nominal gains, 3 s",
    ),
    (
        "bump",
        {},
        "bump road (5 cm)",
        "bump",
        "bump 50 mm, paper parameters, nominal gains, 3 s",
    ),
    (
        "bump",
        {"height": 0.1, "length": 3.0},
        "bump road (10 cm)",
        "bump",
        "bump 100 mm, paper parameters, nominal gains, 3 s",
    ),
    (
        "bump",
        {"height": -0.0333},
        "bump road (-3.33 cm)",
        "bump",
        "bump -33.3 mm, paper parameters, nominal gains, 3 s",
    ),
    (
        "iso8608",
        {},
        "ISO 8608 class C road at 20 m/s (seed 0)",
        "ISO 8608 C",
        "ISO 8608 class C at 20 m/s, paper parameters, nominal gains, 3 s",
    ),
    (
        "iso8608",
        {"road_class": "a", "speed": 15.0, "seed": 3},
        "ISO 8608 class A road at 15 m/s (seed 3)",
        "ISO 8608 A",
        "ISO 8608 class A at 15 m/s, paper parameters, nominal gains, 3 s",
    ),
]

#: A manifest's road with settings missing (an older or hand-edited result) -> (label, header).
PARTIAL = [
    ({"name": "step"}, "step road", "step"),
    ({"name": "sine", "amplitude": 0.05}, "sine road", "sine"),
    ({"name": "bump"}, "bump road (- cm)", "bump"),
    ({"name": "iso8608"}, "ISO 8608 class None road at - m/s (seed None)", "ISO 8608 "),
    ({"name": "no-such"}, "no-such road", "no-such"),
    ({}, "? road", "?"),
]


@pytest.mark.parametrize(("name", "settings", "label", "header", "title"), BUILT_IN)
def test_built_in_roads_are_described_as_before(name, settings, label, header, title) -> None:
    """A built-in road's report label, table header and figure title are today's strings
    (from the settings a built road records, as a result's manifest holds them)."""
    road = make_road(name, 3.0, 1e-3, **settings)
    manifest = {"name": name, **road.settings}
    assert road_label(manifest) == label
    assert _short_road(manifest) == header
    args = argparse.Namespace(duration=3.0, gains=None)
    assert run_title(road, args, "paper") == title


def test_the_title_names_a_gains_file_by_its_file_name() -> None:
    """The rest of the figure title (parameters, gains, duration) is as before."""
    road = make_road("step", 3.0, 1e-3)
    args = argparse.Namespace(duration=2.5, gains="/x/y/gains.json")
    title = run_title(road, args, "quarter-car")
    assert title == "step 60 mm at 0.5 s, quarter-car parameters, gains from gains.json, 2.5 s"


@pytest.mark.parametrize(("manifest", "label", "header"), PARTIAL)
def test_a_road_with_missing_settings_is_described_as_before(manifest, label, header) -> None:
    """A manifest's road with settings missing, or of a road no longer registered, gets the
    label and header it got before (nothing raises)."""
    assert road_label(manifest) == label
    assert _short_road(manifest) == header


# ------------------------------------------------------------------ a registered road's words

#: The double-bump road of the plugin of docs/API.md, as ``register_road`` gets it there.
DOUBLE_BUMP = {
    "defaults": {"height": 0.04, "length": 1.0, "speed": 10.0, "t_start": 0.3, "gap": 3.0},
    "description": "two 1-cos bumps a gap apart",
    "settings_help": {"gap": "distance between the two bumps, m"},
}


def _double_bump(t: np.ndarray, dt: float, s: dict) -> tuple[np.ndarray, dict]:
    """Two 1 - cos bumps a gap apart (the profile does not matter here, only its words)."""
    lasts = s["length"] / s["speed"]
    z_r = np.zeros_like(t)
    for start in (s["t_start"], s["t_start"] + lasts + s["gap"] / s["speed"]):
        x = (t - start) / lasts
        inside = (x >= 0) & (x <= 1)
        z_r[inside] += 0.5 * s["height"] * (1 - np.cos(2 * np.pi * x[inside]))
    return z_r, dict(s)


@pytest.fixture
def registered():
    """Register roads in this process for one test; the road table is restored after it."""
    before = dict(ROADS)
    try:
        yield register_road
    finally:
        ROADS.clear()
        ROADS.update(before)


def test_a_registered_road_is_described_without_a_code_edit(registered) -> None:
    """A plugin road registered with only its settings (the docs' example) gets a report
    label from its description and its settings with units, a figure title from its
    settings, and its name as table header; the units come from the built-in settings of
    the same name and from the ``, m`` ending of its flag's help."""
    road = registered("double-bump", _double_bump, **DOUBLE_BUMP)
    assert road.units == {"height": "m", "length": "m", "speed": "m/s", "t_start": "s", "gap": "m"}
    built = make_road("double-bump", 2.0, 1e-3, gap=4.0)
    manifest = {"name": "double-bump", **built.settings}
    values = "height 0.04 m, length 1 m, speed 10 m/s, t_start 0.3 s, gap 4 m"
    assert road_label(manifest) == f"double-bump road (two 1-cos bumps a gap apart: {values})"
    assert _short_road(manifest) == "double-bump"
    args = argparse.Namespace(duration=2.0, gains=None)
    title = run_title(built, args, "paper")
    assert title == f"double-bump road ({values}), paper parameters, nominal gains, 2 s"
    # a manifest that lacks settings: the ones it has
    partial = {"name": "double-bump", "gap": 4.0}
    assert road_label(partial) == "double-bump road (two 1-cos bumps a gap apart: gap 4 m)"
    # no description, no settings: the name
    registered("flat", lambda t, dt, s: (np.zeros_like(t), {}), {})
    assert road_label({"name": "flat"}) == "flat road"
    assert roads.road_title("flat", {}) == "flat road"


def test_a_registered_road_may_bring_its_own_words(registered) -> None:
    """The label, title, header and units a plugin gives are the ones used."""
    registered(
        "double-bump",
        _double_bump,
        **DOUBLE_BUMP,
        label=lambda s: f"two {100 * s['height']:g} cm bumps {s['gap']:g} m apart",
        title=lambda s: f"double bump, gap {s['gap']:g} m",
        short=lambda s: f"2 bumps {s['gap']:g} m",
        units={"gap": "metre"},
    )
    built = make_road("double-bump", 2.0, 1e-3, gap=4.0)
    manifest = {"name": "double-bump", **built.settings}
    assert road_label(manifest) == "two 4 cm bumps 4 m apart"
    assert _short_road(manifest) == "2 bumps 4 m"
    args = argparse.Namespace(duration=2.0, gains=None)
    assert run_title(built, args, "paper").startswith("double bump, gap 4 m, paper parameters")
    assert ROADS["double-bump"].units["gap"] == "metre"


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        ({"label": "step road"}, "label: must be callable"),
        ({"title": lambda: "x"}, "title: cannot be called as title(settings)"),
        ({"short": lambda a, b: "x"}, "short: cannot be called as short(settings)"),
        ({"units": {"width": "m"}}, "units.width: not a setting of the road"),
        ({"units": {"gap": 1}}, "units.gap: must be a string"),
    ],
)
def test_words_that_cannot_work_are_refused(registered, extra, field) -> None:
    """A label, title or header that cannot be called with the settings, or a unit of a
    setting the road does not have, is refused with the field, and the table is unchanged."""
    before = dict(ROADS)
    with pytest.raises(RoadError) as info:
        registered("double-bump", _double_bump, **DOUBLE_BUMP, **extra)
    assert str(info.value).startswith(field), str(info.value)
    assert ROADS == before


# ------------------------------------------------------------------------ a road's kind


def test_lift_off_outside_the_random_road_is_asked_of_the_road_kind(registered) -> None:
    """The report's "the tyre leaves the road elsewhere" sentence leaves out every random
    road (its lift-off is what the tuning limits), a registered one too, by its kind."""
    registered("rough", lambda t, dt, s: (np.zeros_like(t), {}), {}, kind="random")
    registered("kerb", lambda t, dt, s: (np.zeros_like(t), {}), {}, kind="event")

    def study(road: str) -> SimpleNamespace:
        lifted = {"metrics": {"passive": {"lift_off_ratio": 1.5}}, "tuned": False}
        return SimpleNamespace(comparisons=[SimpleNamespace(road_name=road, **lifted)])

    assert lift_off_elsewhere(study("iso8608")) == ""
    assert lift_off_elsewhere(study("rough")) == ""
    assert "passive on the kerb (nominal gains)" in lift_off_elsewhere(study("kerb"))
    assert "passive on the bump (nominal gains)" in lift_off_elsewhere(study("bump"))


def test_road_start_sets_the_road_s_own_start_setting(registered) -> None:
    """``--road-start`` sets ``t_step`` on a road that has one (the step, or a registered
    road with a ``t_step``), else ``t_start``: read from the road's settings, not its name."""
    registered("kerb", lambda t, dt, s: (np.zeros_like(t), dict(s)), {"t_step": 0.5})
    parser = argparse.ArgumentParser()
    road_options(parser)
    for road, key in (("step", "t_step"), ("kerb", "t_step"), ("bump", "t_start")):
        args = parser.parse_args(["--road", road, "--road-start", "0.2"])
        assert road_settings(args) == {key: 0.2}
