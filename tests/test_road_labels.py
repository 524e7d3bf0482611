"""The words that describe a road come from its entry in the road table.

The expected strings below were produced by the code before the road's descriptions moved
into :data:`models.roads.ROADS` (the if/elif chains on the road's name in
``reports/html/common.py`` and ``study/cli_common.py``, commit eb8131a), run on the same
settings; they pin that the move changed no text a report, a figure title or a table header
shows for a built-in road. The comparison is exact: these are strings, nothing is rounded
by the test.
"""

from __future__ import annotations

import argparse

import pytest
from suspension_study.models.roads import make_road
from suspension_study.reports.html.common import _short_road, road_label
from suspension_study.study.cli_common import run_title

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
