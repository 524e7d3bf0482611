"""What the commands print (issue 28, item 4): units in every table header, help texts from
the registry, and only what a command accepts offered.

Each table is built by the function the command prints it with, on data of the shape the
command has; a header cell of a numeric column must carry its unit in brackets (``[1]``
for a ratio or a count), the way docs and the report write it.
"""

from __future__ import annotations

import contextlib
import io
import re
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

import suspension_study as ss
from suspension_study.models import registry
from suspension_study.study.cli import main
from suspension_study.study.infra.tables import UNITS, with_unit

#: First-column and text columns that hold no number (no unit expected).
TEXT_COLUMNS = {"controller", "metric", "unit", "status", "success", "margins", "kind", "signal"}


def _header(table: str) -> list[str]:
    first = table.splitlines()[0]
    return [c for c in re.split(r"\s{2,}", first.strip()) if c]


def _assert_units(table: str) -> None:
    for cell in _header(table):
        if cell in TEXT_COLUMNS:
            continue
        assert re.search(r"\[[^\]]+\]", cell), f"no unit in header cell {cell!r}"


def test_every_metric_a_command_prints_has_a_unit():
    """simulate's table has a unit column: the power metrics had none (the issue)."""
    run = ss.simulate("skyhook", ss.RoadSpec("bump", duration=0.6), settings=ss.settings())
    missing = sorted(set(run.metrics) - set(UNITS))
    assert not missing, missing
    from suspension_study.study.infra.tables import metrics_table

    rows = metrics_table(run.metrics).splitlines()[2:]
    for line in rows:
        name, _, unit = re.split(r"\s{2,}", line.strip())
        assert unit, name
    assert re.search(r"mean_hydraulic_power\s+\S+\s+W$", metrics_table(run.metrics), re.M)
    with pytest.raises(KeyError):
        with_unit("not_a_metric")


def test_compare_optimize_linear_sweep_montecarlo_tables_have_units():
    from suspension_study.optimizers.result import TuningResult
    from suspension_study.study.cli import cmd_compare, cmd_linear, cmd_optimize, cmd_sweep
    from suspension_study.study.montecarlo.run import summary_text

    m = {k: 1.0 for k in cmd_compare.SHOWN}
    _assert_units(cmd_compare.comparison_table({"passive": m, "skyhook": m}))
    r = TuningResult(
        "skyhook", "Solve_Succeeded", True, True, 0.9, 0.8, 12, 3.0, {}, {}, [], [], True, True,
        {}, {}, [], [],
    )  # fmt: skip
    _assert_units(cmd_optimize.summary_table({"skyhook": r}, {"skyhook": {"verdict": "robust"}}))
    poles = pd.DataFrame(
        {"z_real": [0.9], "z_imag": [0.1], "z_abs": [0.905], "f_n_hz": [17.0], "zeta": [0.5]}
    )
    _assert_units(cmd_linear.eigen_lines(poles))
    df = pd.DataFrame(
        {"value": [250.0], "controller": ["lqr"], "metric": ["rms_body_acc"], "status": ["ok"],
         "result": [1.2], "pct_vs_passive": [-5.0]}
    )  # fmt: skip
    _assert_units(cmd_sweep._table(df, "m_s", "rms_body_acc"))

    stat = {"mean": 1.0, "mean_ci_low": 0.9, "mean_ci_high": 1.1, "p95": 1.2}
    exc = {"p": 0.1}
    group = {
        "metrics": {"rms_body_acc": stat, "iso2631_awk": stat},
        "exceedance": {"travel": exc, "tyre_lift_off": exc, "force": exc},
        "status": {"ok": 4, "unstable": 0, "diverged": 0, "failed": 0},
    }
    mc = SimpleNamespace(  # the fields summary_text reads
        summary={
            "groups": {"lqr": {"step": group}},
            "limits": {"travel": 0.1, "tyre_load_ratio": 1.0, "force": 2000.0},
            "n_points": 4,
            "pairwise": [],
        },
        samples=pd.DataFrame({"scenario": ["step"]}),
        sensitivity=pd.DataFrame(),
    )
    table = next(b for b in summary_text(mc).split("\n\n") if "controller" in b)
    _assert_units(table[table.index("controller") :])


def test_optimize_summary_names_the_cost_it_used():
    from suspension_study.study.cli.cmd_optimize import cost_sentence
    from suspension_study.study.tuning import TuningConfig

    text = cost_sentence(TuningConfig(cost="iso2631_awk"))
    assert "ISO 2631-1 Wk-weighted RMS body acceleration" in text
    assert "RMS body acceleration / passive's" not in text  # the old fixed heading


def _help(*argv: str) -> str:
    out = io.StringIO()
    # wide enough that argparse never wraps a line inside a hyphenated name ("af-\nafc")
    with (
        pytest.MonkeyPatch.context() as mp,
        contextlib.redirect_stdout(out),
        pytest.raises(SystemExit),
    ):
        mp.setenv("COLUMNS", "1000")
        main([*argv, "--help"])
    return " ".join(out.getvalue().split())


def test_help_texts_come_from_the_registry():
    """The issue: ``compare --help`` said five controllers and ran seven."""
    names = registry.comparison_names()
    top = _help()
    assert f"run the {len(names)} controllers ({', '.join(names)}) on one road" in top
    assert re.search(rf"default {re.escape(','.join(names))}\)", _help("compare"))
    sim = _help("simulate")
    for n in names:
        assert n in sim


def test_commands_offer_only_what_they_accept(capsys):
    """The issue: ``simulate --controller`` offered ``force-tracking`` (no road controller)."""
    not_on_a_road = [n for n in registry.all_names() if n not in registry.comparison_names()]
    assert "force-tracking" in not_on_a_road
    for n in not_on_a_road:
        with pytest.raises(SystemExit) as exc:
            main(["simulate", "--controller", n, "--out", "unused"])
        assert exc.value.code == 2
        assert "invalid choice" in capsys.readouterr().err
    assert np.all([n in registry.comparison_names() for n in registry.tunable_names()])


def test_linear_console_explains_a_negative_phase_margin_of_a_stable_loop():
    """``study linear`` prints what a negative phase margin of a stable loop means (as the
    report's margins table does), and only for such a loop: H-infinity's outer loop at
    98004d0 read -43.7 deg beside a disk margin of 0.53."""
    from suspension_study.reports.phrases import NEGATIVE_PHASE_MARGIN
    from suspension_study.study.cli.cmd_linear import margin_lines

    def loop(pm: float, stable: bool) -> dict:
        return {
            "gain_margin_db": 12.8,
            "phase_crossover_hz": 20.0,
            "phase_margin_deg": pm,
            "gain_crossover_hz": 3.0,
            "closed_loop_stable": stable,
            "broken_at": "the force command",
        }

    lines = margin_lines({"outer_loop": loop(-43.7, True), "force_loop": loop(30.3, True)})
    assert lines[0].endswith("PM -43.7 deg at 3 Hz"), lines
    assert lines[1] == f"    (a negative PM is {NEGATIVE_PHASE_MARGIN})"
    assert len(lines) == 3 and "negative" not in lines[2]
    unstable = margin_lines({"outer_loop": loop(-43.7, False)})
    assert len(unstable) == 1 and "UNSTABLE" in unstable[0]
