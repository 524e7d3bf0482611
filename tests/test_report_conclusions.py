"""Conclusions, caveats and the RESULTS.md tables, on small synthetic studies.

Each test builds a :class:`reports.loader.Study` by hand with numbers chosen so that the
expected verdict is known without the code under test (the lowest value, a disk margin on
either side of 0.3, a gain 0.5 % from its bound, a pressure ratio above 1, a mass signal
with a known mean), so a wrong rule or a swapped comparison fails.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from suspension_study.reports import conclusions as cc
from suspension_study.reports.loader import (
    Comparison,
    LinearAnalysisStep,
    MonteCarlo,
    Optimization,
    StepFolder,
    Study,
)
from suspension_study.reports.results_md import md_table, results_markdown


def _folder(name: str, command: str, gains: bool = False, road: str = "sine") -> StepFolder:
    manifest = {
        "command": command,
        "arguments": {"gains": "g.toml" if gains else None, "duration": 2.0},
        "road": {"name": road},
        "settings": {"params": {"name": "paper", "m_s": 290.0}},
    }
    return StepFolder(name, Path("/nonexistent") / name, manifest)


def _comparison(road: str, tuned: bool, metrics: dict, frames: dict | None = None) -> Comparison:
    kind = "tuned" if tuned else "nominal"
    return Comparison(
        _folder(f"compare-{kind}-{road}", "compare", tuned, road), metrics, frames or {}
    )


def _metrics(rms: float, awk: float | None = None, pressure: float = 0.5) -> dict:
    return {
        "rms_body_acc": rms,
        "iso2631_awk": awk if awk is not None else rms,
        "peak_susp_defl": 0.05,
        "rms_dyn_tyre_load_ratio": 0.25,
        "max_pressure_ratio": pressure,
    }


def _study(**kw) -> Study:
    s = Study(root=Path("/nonexistent"))
    for k, v in kw.items():
        setattr(s, k, v)
    return s


def test_best_is_the_lowest_compared_controller_with_its_mc_interval():
    comps = [
        _comparison(
            "sine",
            True,
            {
                "passive": _metrics(4.0),
                "lqr": _metrics(3.0),
                "af-afc": _metrics(2.0, awk=3.5),
                "af-afc-paper": _metrics(1.0),  # a reproduction: never "best"
            },
        )
    ]
    summary = {
        "groups": {
            "af-afc": {
                "sine": {
                    "metrics": {
                        "rms_body_acc": {
                            "mean": 2.1,
                            "mean_ci_low": 1.9,
                            "mean_ci_high": 2.3,
                            "n": 50,
                        }
                    }
                }
            }
        }
    }
    mc = MonteCarlo(_folder("montecarlo", "montecarlo"), summary, None)
    bests = {b.metric: b for b in cc.best_per_road(_study(comparisons=comps, montecarlo=mc))}
    b = bests["rms_body_acc"]
    assert (b.controller, b.runner_up, b.tuned) == ("af-afc", "lqr", True)
    assert b.change_pct == pytest.approx(-50.0)  # (2 - 4) / 4
    assert (b.mc_mean, b.mc_ci_low, b.mc_ci_high, b.mc_n) == (2.1, 1.9, 2.3, 50)
    assert bests["iso2631_awk"].controller == "lqr"  # af-afc's a_w 3.5 > LQR's 3.0
    assert math.isnan(bests["iso2631_awk"].mc_mean)  # no MC record for LQR


def _linear(disk: dict[str, float]) -> LinearAnalysisStep:
    margins = {
        c: {
            "stable": True,
            "loops": {
                "force_loop": {
                    "disk_margin": d,
                    "gain_margin_db": 6.0,
                    "phase_margin_deg": 40.0,
                    "closed_loop_stable": True,
                }
            },
        }
        for c, d in disk.items()
    }
    margins["meta"] = {"at": "initial"}
    return LinearAnalysisStep(_folder("linear", "linear"), None, margins, None)


def test_fragile_below_disk_margin_0_3_or_below_the_tunings_thresholds():
    lin = _linear({"lqr": 0.31, "af-afc": 0.29})
    flags = {m.controller: m.fragile for m in cc.loop_margins(_study(linear=lin))}
    assert flags == {"lqr": False, "af-afc": True}
    opt = Optimization(
        _folder("optimize", "optimize"),
        {"controllers": {}, "margin_thresholds": {"disk_margin": 0.5, "phase_margin_deg": 45}},
        {},
        pd.DataFrame(),
    )
    ms = cc.loop_margins(_study(linear=lin, optimize=opt))
    assert all(m.fragile for m in ms)
    assert "phase margin 40 deg < 45 deg" in ms[0].reason


def test_gains_at_bounds_loops_off_and_unconverged_tunings():
    result = {
        "controllers": {
            "af-afc": {
                "status": "Maximum_Iterations_Exceeded",
                "success": True,
                "cost_initial": 0.5,
                "cost_final": 0.4,
                "decisions": ["K_e", "K_o1", "H"],
                "start_gains": {"K_e": 10.0, "K_o1": 2000.0, "H": 1.0},
                "gains": {"K_e": 99.6, "K_o1": 20.0, "H": 0.7},
                "verdict": {"text": "feasible, not converged"},
            },
            "lqr": {
                "status": "Solve_Succeeded",
                "success": True,
                "decisions": ["K_1"],
                "start_gains": {"K_1": 1.0},
                "gains": {"K_1": 1.5},
            },
        }
    }
    specs = {
        "af-afc": [
            {"name": "K_e", "lower": 0.1, "upper": 100.0},  # 99.6 is 0.4 % from the upper bound
            {"name": "K_o1", "lower": 10.0, "upper": 2000.0, "description": "AF1 output scale"},
            {"name": "H", "lower": 0.0, "upper": 1.5},
        ],
        "lqr": [{"name": "K_1", "lower": 0.01, "upper": 100.0}],
    }
    opt = Optimization(_folder("optimize", "optimize"), result, {}, pd.DataFrame())
    got = {a.controller: a for a in cc.achievements(_study(optimize=opt), specs)}
    a = got["af-afc"]
    assert a.at_bounds == [("K_e", 99.6, "upper")]
    assert a.off == [("K_o1", 20.0, 2000.0, "AF1 output scale")]  # 1 % of nominal < 5 %
    assert not a.converged and a.verdict == "feasible, not converged"
    b = got["lqr"]
    assert b.converged and not b.at_bounds and not b.off


def test_pressure_beyond_supply_is_outside_the_models_range():
    comps = [
        _comparison(
            "step", False, {"passive": _metrics(2.0), "af-afc": _metrics(1.0, pressure=1.2)}
        ),
        _comparison(
            "step", True, {"passive": _metrics(2.0), "af-afc": _metrics(1.0, pressure=1.0)}
        ),
    ]
    v = cc.validity(_study(comparisons=comps))
    assert [(x.controller, x.road, x.tuned, x.value) for x in v] == [("af-afc", "step", False, 1.2)]


def test_mass_estimate_over_the_second_half():
    t = np.linspace(0.0, 4.0, 4001)
    # 200 kg in the first half (transient), then 50 + 10 sin(2 pi t): mean 50, range 40..60
    m = np.where(t < 2.0, 200.0, 50.0 + 10.0 * np.sin(2 * np.pi * t))
    frames = {"af-afc-paper": pd.DataFrame({"t": t, "m_est": m}), "lqr": pd.DataFrame({"t": t})}
    comps = [_comparison("sine", False, {"passive": _metrics(1.0)}, frames)]
    (est,) = cc.mass_estimates(_study(comparisons=comps))
    assert est.controller == "af-afc-paper"
    assert est.mean == pytest.approx(50.0, abs=0.02)  # 2 full periods, sampling error ~1e-3
    assert (est.low, est.high) == (pytest.approx(40.0, abs=1e-3), pytest.approx(60.0, abs=1e-3))
    assert est.true_mass == 290.0


def test_results_markdown_tables_hold_the_numbers_of_the_files():
    comps = [
        _comparison(
            "sine",
            False,
            {"passive": _metrics(4.0), "af": _metrics(3.0), "af-paper": _metrics(5.0)},
        )
    ]
    study = _study(
        comparisons=comps,
        linear=_linear({"af": 0.2}),
        run_record={"steps": [{"name": "force", "status": "ran", "wall_s": 2.5}], "wall_s": 9.0},
    )
    text = results_markdown(study, {}, {"commit": "abc123", "machine": "m, 2 CPUs"})
    assert "commit: `abc123`" in text and "m, 2 CPUs" in text
    assert "| sine | RMS body acc. [m/s²] | af | 3 | -25.0 % | - |".replace("af", "AF") in text
    assert "5 (+25 %)" in text and "3 (-25 %)" in text  # paper's AF against corrected AF
    assert "FRAGILE (disk margin 0.2 < 0.3)" in text
    assert "| force | ran | 2.5 |" in text and "| total |  | 9 |" in text


def test_md_table_escapes_pipes():
    assert md_table(["a|b"], [["|x|"]]).splitlines() == ["| a\\|b |", "|---|", "| \\|x\\| |"]
