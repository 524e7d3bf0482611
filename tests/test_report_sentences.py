"""Every generated sentence true (issue 28, item 1): the report's sentences checked against
the tables they summarise, and the issue's list of wrong sentences as a reviewer's checklist.

Two kinds of test:

- on hand-made studies (:mod:`reports.loader` objects with chosen numbers, as in
  tests/test_report_conclusions.py), where the true sentence is known: ties, the tuning's
  word, the mass estimate that starts at the true mass, placeholders;
- on the quick study of the session (tests/conftest.py, ``study run --quick``): the rendered
  report's sentences are parsed and every name and number compared with the result files
  read here directly (metrics.json, result.json, sensor_parts.json, the time series), not
  through the code under test. The reference rules are restated here: the lowest is the
  minimum over the registry's compared controllers, a tie is every value within 0.5 % of
  it, a number is written in 3 significant digits with trailing zeros.
"""

from __future__ import annotations

import html
import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from suspension_study.models import registry
from suspension_study.optimizers.result import outcome_text, outcome_word
from suspension_study.reports import conclusions as cc
from suspension_study.reports import phrases as ph
from suspension_study.reports.html import summary as hs
from suspension_study.reports.html import summary_conclusions as hc
from suspension_study.reports.html.common import road_label
from suspension_study.reports.loader import Comparison, Optimization, StepFolder, Study
from suspension_study.reports.results_md import results_markdown

TIE = 0.005
#: Text a sentence must never hold (a missing value rendered as a word or a dash). Python's
#: ``None`` is matched in its own case: "none diverged" is a sentence, "None" a missing value.
PLACEHOLDERS = re.compile(
    r"(?i:\bnan\b)|\bNone\b|= -(?!\d)|\(-\s|\s-\s(?:A|m|s|N|W|kg|Pa|%|m/s²)(?![\w/])|(?i:\binf\b)"
)


# ------------------------------------------------------------------------------ templates


def test_numbers_keep_their_digits_and_refuse_placeholders():
    assert ph.num(1.001) == "1.00"  # not "1" (the "step 1 m/s²")
    assert ph.num(0.0845) == "0.0845"
    assert ph.num(290.0) == "290"
    assert ph.num(2973.4) == "2973"
    assert ph.num(1.5e-7) == "1.50e-7"
    assert ph.quantity(2.5, "m/s^2") == "2.50 m/s²"
    assert ph.quantity(0.5, "1") == "0.500"
    assert ph.pct(-0.04) == "+0.0 %" and ph.pct(-12.4) == "-12 %" and ph.pct(3.25) == "+3.2 %"
    for bad in (None, math.nan, math.inf, "x", True):
        with pytest.raises(ph.Placeholder):
            ph.num(bad)


def test_ties_within_half_a_percent_are_named_together():
    r = ph.lowest({"af": 1.001, "af-afc": 1.0012, "lqr": 1.011, "skyhook": 1.0065})
    assert r.best == ["af", "af-afc"] and r.tie  # skyhook is 0.55 % above: outside
    assert r.rest == ["skyhook", "lqr"]
    assert ph.tie_phrase(r, "m/s^2") == "a tie of AF and AF-AFC within 0.5 %, 1.001 and 1.001 m/s²"
    one = ph.lowest({"af": 1.0, "lqr": 1.2})
    assert ph.tie_phrase(one, "m/s^2") == "AF, 1.00 m/s²"
    assert ph.lowest({"af": math.nan}) is None
    assert ph.relation(1.0, 1.004, "LQR") == "level with LQR (within 0.5 %)"
    assert ph.relation(0.9, 1.0, "passive") == "10.0 % below passive"
    assert ph.names(["skyhook", "lqr", "af"]) == "skyhook, LQR and AF"


# ------------------------------------------------------------------------------ hand-made


def _folder(name: str, command: str, arguments: dict, params: dict | None = None) -> StepFolder:
    manifest = {
        "command": command,
        "arguments": arguments,
        "road": {"name": arguments.get("road", "step"), "height": 0.06, "t_step": 0.5},
        "settings": {"params": {"name": "paper", "m_s": 290.0, "i_max": 0.1, **(params or {})}},
    }
    return StepFolder(name, Path("/nonexistent") / name, manifest)


def _metrics(rms: float, **kw) -> dict:
    base = {
        "rms_body_acc": rms,
        "iso2631_awk": rms,
        "peak_susp_defl": 0.08,
        "rattle_space_use": 0.8,
        "rms_dyn_tyre_load_ratio": 0.3,
        "lift_off_ratio": 0.9,
        "max_pressure_ratio": 0.5,
    }
    return {**base, **kw}


def _study(**kw) -> Study:
    s = Study(root=Path("/nonexistent"))
    for k, v in kw.items():
        setattr(s, k, v)
    return s


def _text(fragment: str) -> str:
    return html.unescape(re.sub(r"<[^>]+>", "", fragment))


def test_equal_results_are_a_tie_in_the_headline_the_best_table_and_results_md():
    """The issue: AF and AF-AFC equal after tuning, yet one called "best"."""
    m = {
        "passive": _metrics(1.111),
        "lqr": _metrics(1.011),
        "af": _metrics(1.0012),
        "af-afc": _metrics(1.0010),
        "skyhook": _metrics(1.0065),  # 0.55 % above the lowest: outside the tie
    }
    cm = Comparison(_folder("compare-tuned-step", "compare", {"road": "step", "gains": "g"}), m, {})
    study = _study(comparisons=[cm])
    (b,) = [b for b in cc.best_per_road(study) if b.metric == "rms_body_acc"]
    assert b.tied == ["af-afc", "af"] and b.runner_up == "skyhook"
    head = _text(hc.headline_answer(study))
    assert "step: a tie of AF-AFC and AF within 0.5 %, 1.001 and 1.001 m/s²" in head
    assert "How robust is AF" not in head  # no robustness data: nothing said
    assert "AF-AFC, AF (tie within 0.5 %)" in _text(hc.best_table(study))
    md = results_markdown(study, {}, {})
    assert "| AF-AFC, AF (tie within 0.5 %) | 1.001 |" in md
    road = hs.road_sentence(cm)
    assert "That ties for the lowest with AF (within 0.5 %)." in road
    assert not PLACEHOLDERS.search(road)


def test_the_summary_is_about_the_registrys_subject_and_robustness_of_the_named():
    """The issue: "How robust is AF:" in a summary about AF-AFC. The robustness lines are
    about the controllers named lowest, and the road sentences about the registry's subject
    (headline rank 0), whoever is lowest."""
    m = {"passive": _metrics(2.0), "lqr": _metrics(1.5), "af-afc": _metrics(1.7)}
    cm = Comparison(_folder("compare-tuned-sine", "compare", {"road": "sine", "gains": "g"}), m, {})
    text = hs.road_sentence(cm)
    assert (
        text.startswith("On the sine road")
        and "AF-AFC's RMS body acceleration is 1.70 m/s²" in text
    )
    assert "13 % above the best other controller, LQR" in text
    assert "The lowest: LQR, 1.50 m/s²." in text
    assert registry.headline_order()[0] == "af-afc"


def _tuning(feasible0: bool, c0: float, c1: float, success: bool = True) -> dict:
    return {
        "status": "Solve_Succeeded",
        "success": success,
        "converged": True,
        "feasible_initial": feasible0,
        "feasible_final": success,
        "cost_initial": c0,
        "cost_final": c1,
        "violated_initial": []
        if feasible0
        else [
            {
                "name": "travel[step] (peak |zs-zu| <= 0.1 m (1 x rattle space))",
                "value": 1.026,
                "limit": 1.0,
                "sense": "<=",
                "real_violated": True,
            }
        ],
    }


def test_succeeded_only_for_a_feasible_result_no_worse_than_a_feasible_start():
    """The issue: "succeeded ... AF-AFC (0.648 to 0.872)" read as the tuner making it worse.
    The start's feasibility and what it broke are said; "succeeded" never for a result
    worse than a feasible start, even in a record that claims success."""
    ok = _tuning(True, 0.9, 0.8)
    assert outcome_word(ok) == "succeeded"
    assert cc.tuning_brief(ok) == "succeeded: 0.900 → 0.800 from a feasible start (11 % lower)"
    worse = _tuning(True, 0.8, 0.9)  # an inconsistent record: success True, yet worse
    assert outcome_word(worse) == "failed" and outcome_text(worse).startswith("failed")
    inf = _tuning(False, 0.648, 0.872)
    brief = cc.tuning_brief(inf)
    assert brief == (
        "succeeded: its start (0.648) breaks travel[step] (2.6 % over); the best feasible "
        "design found costs 0.872"
    )
    words = outcome_text(inf)
    assert (
        "breaks travel[step] (peak |zs-zu| <= 0.1 m (1 x rattle space)) at 1.026 x its limit, "
        "2.6 % over" in words
    )
    assert "above the infeasible start's cost" in words
    failed = _tuning(True, 0.9, 0.95, success=False)
    failed["message"] = "result is worse than the start"
    assert cc.tuning_brief(failed).startswith("failed (Solve_Succeeded: result is worse")
    opt = Optimization(
        _folder("optimize", "optimize", {}),
        {"controllers": {"lqr": ok, "af-afc": inf}, "config": {"cost": "rms_body_acc"}},
        {},
        pd.DataFrame(),
    )
    (s,) = hs._tuning_sentences(_study(optimize=opt))
    assert "LQR succeeded: 0.900 → 0.800" in s and "AF-AFC succeeded: its start (0.648) breaks" in s


def test_a_mass_estimate_that_starts_at_the_true_mass_says_so():
    """The issue: AF2's m' "290 kg (range 290 to 290)" without saying it starts at the true
    mass on the nominal plant."""
    t = np.linspace(0, 4, 401)
    frames = {
        "af-afc": pd.DataFrame({"t": t, "m_est": np.full_like(t, 290.0)}),
        "af-afc-paper": pd.DataFrame({"t": t, "m_est": 55 + 5 * np.sin(t)}),
    }
    cm = Comparison(_folder("compare-nominal-sine", "compare", {"road": "sine"}), {}, frames)
    ms = {m.controller: m for m in cc.mass_estimates(_study(comparisons=[cm]))}
    assert ms["af-afc"].starts_true and not ms["af-afc-paper"].starts_true
    text = cc.mass_text(ms["af-afc"])
    assert text.startswith(
        "290 kg (range 290 to 290 kg over the second half; it starts at the true"
    )
    assert "nothing to learn" in text
    assert "it starts at 55.0 kg" in cc.mass_text(ms["af-afc-paper"])


def test_missing_values_never_reach_a_sentence():
    """The issue: "the valve current limit i_max = - A" (a missing value as '-')."""
    m = {
        "passive": _metrics(2.0, lift_off_ratio=math.nan),
        "af-afc": _metrics(1.5, peak_susp_defl=None),
    }
    cm = Comparison(
        _folder("compare-tuned-step", "compare", {"road": "step", "gains": "g"}, {"i_max": None}),
        m,
        {},
    )
    study = _study(comparisons=[cm])
    texts = [hs.road_sentence(cm), hc.headline_answer(study), cc.power_finding(study)]
    from suspension_study.reports.html.common import ReportContext

    texts += hc.caveats(study, ReportContext())
    for t in texts:
        assert not PLACEHOLDERS.search(_text(t)), t
    assert not any("i_max =" in t for t in texts)


# ------------------------------------------------------------------------------ quick study


def _read(root: Path, rel: str) -> dict:
    return json.loads((root / rel).read_text())


def _findings(root: Path) -> list[str]:
    """The generated sentences of the report: the summary's findings and caveats, the
    headline answer, the paragraphs marked as findings in the sections."""
    text = (root / "report" / "report.html").read_text()
    items = re.findall(r'<ul class="findings[^"]*">(.*?)</ul></?', text, flags=re.S)
    parts = []
    for block in items:
        parts += re.findall(r"<li>(.*?)</li>", block, flags=re.S)
    parts += re.findall(r'<div class="verdict answer">(.*?)</div>', text, flags=re.S)
    parts += re.findall(r'<p class="finding">(.*?)</p>', text, flags=re.S)
    return [_text(p) for p in parts]


def _lowest(metrics: dict, metric: str) -> tuple[list[str], dict[str, float]]:
    vals = {
        c: float(m[metric])
        for c, m in metrics.items()
        if c in registry.compared_names() and np.isfinite(m.get(metric, np.nan))
    }
    low = min(vals.values())
    tied = [c for c, v in vals.items() if abs(v - low) <= TIE * max(abs(v), abs(low))]
    return sorted(tied, key=lambda c: vals[c]), vals


def _three(v: float) -> str:
    return f"{v:#.3g}".rstrip(".")


@pytest.fixture(scope="module")
def quick(quick_study) -> dict:
    root = quick_study["root"]
    assert (root / "report" / "report.html").is_file(), quick_study["out"][-3000:]
    return {"root": root, "sentences": _findings(root)}


def test_quick_report_holds_no_placeholder(quick):
    assert len(quick["sentences"]) > 10
    for s in quick["sentences"]:
        assert not PLACEHOLDERS.search(s), s


def test_quick_report_lowest_per_road_names_the_tie_and_its_values(quick):
    """Checklist: "Lowest RMS body acc.: AF / AF-AFC / LQR (step 1 m/s² ...": per road, the
    named controllers are exactly the tie at the minimum of metrics.json, each value in 3
    significant digits (4 in a tie) with its unit."""
    root = quick["root"]
    head = next(s for s in quick["sentences"] if s.startswith("Which is best"))
    for metric, label in (("rms_body_acc", "RMS body acc."), ("iso2631_awk", "ISO 2631")):
        line = re.search(rf"Lowest {re.escape(label)}[^:]*: (.*?)\.(?: Lowest| How|$)", head)
        assert line, head
        for road_dir in sorted(root.glob("compare-tuned-*")):
            road = road_dir.name.removeprefix("compare-tuned-")
            tied, vals = _lowest(_read(root, f"{road_dir.name}/metrics.json"), metric)
            part = re.search(rf"{road}: (.*?)(?:; [a-z0-9]+: |$)", line.group(1))
            assert part, (road, line.group(1))
            said = part.group(1)
            if len(tied) == 1:
                c = tied[0]
                assert said.startswith(f"{registry.label_of(c)}, {_three(vals[c])} m/s²"), said
            else:
                assert said.startswith(f"a tie of {ph.names(tied)} within 0.5 %"), said
                for c in tied:
                    assert f"{vals[c]:#.4g}".rstrip(".") in said
        # the controller whose robustness is told is one of those named best
        lowest = re.findall(r"Lowest .*?(?=Lowest |How robust |$)", head)
        for name in re.findall(r"How robust is (.+?): ", head):
            assert any(name in x for x in lowest), (name, lowest)


def test_quick_report_tuning_words_match_result_json(quick):
    res = _read(quick["root"], "optimize/result.json")["controllers"]
    s = next(x for x in quick["sentences"] if x.startswith("Tuning of "))
    for c, r in res.items():
        word = (
            "succeeded"
            if r["feasible_final"]
            and r["success"]
            and (not r["feasible_initial"] or r["cost_final"] <= r["cost_initial"])
            else "failed"
        )
        assert f"{registry.label_of(c)} {word}" in s, (c, s)
        if word == "succeeded" and not r["feasible_initial"]:
            assert re.search(rf"{re.escape(registry.label_of(c))} succeeded[^;]*: its start", s)


def test_quick_report_lift_off_words_match_the_metric(quick):
    """Checklist: "(the tyre lifts off)" for a compression peak, and "No tyre lift-off" in the
    set-up while the designs lift off on the step."""
    root = quick["root"]
    subject = registry.headline_order()[0]
    for road_dir in sorted(root.glob("compare-tuned-*")):
        m = _read(root, f"{road_dir.name}/metrics.json")
        lift = m[subject]["lift_off_ratio"]
        road = road_label(_read(root, f"{road_dir.name}/manifest.json")["road"])
        s = next(
            x
            for x in quick["sentences"]
            if "tyre unloading is" in x and x.startswith(f"On the {road}, ")
        )
        assert f"its largest tyre unloading is {_three(100 * lift)} % of the static load" in s
        assert ("(the tyre leaves the road" in s) == (lift >= 1)
    text = _text((root / "report" / "report.html").read_text())
    step = _read(root, "compare-tuned-step/metrics.json")
    lifted = [c for c in registry.compared_names() if c in step and step[c]["lift_off_ratio"] >= 1]
    if lifted:
        assert "Lift-off is limited on the random road only" in text
        assert f"{ph.names(lifted)} on the step (tuned gains)" in text


def test_quick_report_full_state_caveat_follows_the_registry(quick):
    """Checklist: "Neither has a sensor model here ..." against the starred tables."""
    cav = next(x for x in quick["sentences"] if x.startswith("Full-state controllers"))
    full = [c for c in registry.compared_names() if c != "passive" and registry.entry(c).full_state]
    for c in full:
        assert registry.label_of(c) in cav.split(", which no sensor")[0]
    assert "Neither" not in cav and "ideal sensors" in cav


def test_quick_report_sensor_change_is_taken_apart(quick):
    """Checklist: default sensors "improve" comfort with no explanation: what each kind of
    sensor error alone does is said, from sensor_parts.json, and noise is called harmless
    only when it is."""
    root = quick["root"]
    parts = _read(root, "sensors-compare/sensor_parts.json")
    ideal = _read(root, "compare-tuned-iso8608/metrics.json")
    s = next(x for x in quick["sentences"] if x.startswith("With default sensors"))
    assert "Each kind of sensor error alone" in s
    names = [c for c in registry.compared_names() if c != "passive" and c in ideal]
    noise = max(
        abs(100 * (parts["noise"][c]["rms_body_acc"] / ideal[c]["rms_body_acc"] - 1)) for c in names
    )
    assert ("The noise does nothing here" in s) == (noise <= 100 * TIE and "detuning" in s)


def test_quick_report_settling_matches_the_metric(quick):
    root = quick["root"]
    m = _read(root, "compare-tuned-step/metrics.json")
    s = next(x for x in quick["sentences"] if x.startswith("Settling on the step (tuned"))
    ts = pd.read_parquet(root / "compare-tuned-step" / "passive" / "timeseries.parquet")
    tol = 0.05 * float(np.max(np.abs(ts["zr"])))
    held = [c for c in registry.compared_names() if c in m and abs(m[c]["final_body_offset"]) > tol]
    for c in held:
        assert f"{registry.label_of(c)} {_three(1000 * m[c]['final_body_offset'])} mm" in s
    assert ("is not back" in s) == bool(held)


def test_quick_results_md_holds_no_placeholder(quick):
    from suspension_study.reports.builder import report_context
    from suspension_study.reports.loader import load_study

    study = load_study(quick["root"])
    specs = hc.gain_specs(report_context(study, quick["root"]))
    md = results_markdown(study, specs, {"commit": "x"})
    prose = [line for line in md.splitlines() if line and not line.startswith(("|", "#", "-"))]
    for line in prose:
        assert not PLACEHOLDERS.search(line), line


def test_the_afc_ablation_says_when_neither_design_meets_the_limits_on_a_payload():
    """On a payload where the designs with and without AFC both break a limit, the cost
    comparison is still given, and the sentence says that neither meets the limits there
    (the study run at 98004d0: m_s = 250 kg, both over the road-holding limit)."""
    import types

    from suspension_study.reports.conclusions import afc_finding

    rows = [
        (0.0, "nominal", 0.954, True),
        (0.25, "nominal", 0.838, True),
        (0.0, "m_s = 250 kg", 0.9545, False),
        (0.25, "m_s = 250 kg", 0.8337, False),
        (0.0, "m_s = 350 kg", 0.9503, True),
        (0.25, "m_s = 350 kg", 0.8476, True),
    ]
    ab = pd.DataFrame(rows, columns=["H", "plant", "cost", "feasible"])
    study = types.SimpleNamespace(tradeoff=types.SimpleNamespace(ablation=ab), optimize=None)
    text = afc_finding(study)
    assert (
        "on m_s = 250 kg AFC lowers the cost from 0.955 to 0.834 (neither design meets the "
        "limits there)" in text
    ), text
    assert "on m_s = 350 kg AFC lowers the cost from 0.950 to 0.848." in text, text
    assert "12.2 % lower: AFC adds comfort" in text, text


def test_the_afc_ablation_names_the_weights_whose_tuning_ended_outside_the_limits():
    """The ablation's verdict rests on the fixed H whose tuning met the limits; the H whose
    tuning did not (the study run at 98004d0: H = 0.5, 0.75, 1 stopped at the 60-iteration
    limit outside them) are named with how Ipopt stopped, and the sentence says that no
    feasible design found is not none existing; the tables show each design's Ipopt status."""
    import types

    from suspension_study.reports import phrases
    from suspension_study.reports.conclusions import afc_finding

    rows = [
        (0.0, "nominal", 0.954, True, "Solve_Succeeded", 10),
        (0.25, "nominal", 0.838, True, "Solved_To_Acceptable_Level", 28),
        (0.5, "nominal", 1.493, False, "Maximum_Iterations_Exceeded", 60),
        (0.75, "nominal", 0.579, False, "Maximum_Iterations_Exceeded", 60),
        (1.0, "nominal", 0.588, False, "Maximum_Iterations_Exceeded", 60),
    ]
    cols = ["H", "plant", "cost", "feasible", "ipopt_status", "iterations"]
    ab = pd.DataFrame(rows, columns=cols)
    study = types.SimpleNamespace(tradeoff=types.SimpleNamespace(ablation=ab), optimize=None)
    text = afc_finding(study)
    assert "12.2 % lower: AFC adds comfort." in text, text
    assert (
        "At H = 0.5, 0.75 and 1 the tuning ended outside the limits (Ipopt: "
        "Maximum_Iterations_Exceeded after 60 iterations)" in text
    ), text
    assert "does not show that none exists" in text, text
    # every design met the limits: nothing to add
    text_all = afc_finding(
        types.SimpleNamespace(
            tradeoff=types.SimpleNamespace(ablation=ab[ab["feasible"]]), optimize=None
        )
    )
    assert "ended outside the limits" not in text_all, text_all
    # a table written before the status columns: the sentence names H without a status
    old = ab.drop(columns=["ipopt_status", "iterations"])
    text_old = afc_finding(
        types.SimpleNamespace(tradeoff=types.SimpleNamespace(ablation=old), optimize=None)
    )
    assert "At H = 0.5, 0.75 and 1 the tuning ended outside the limits: " in text_old, text_old
    assert phrases.solver_stop("Maximum_Iterations_Exceeded", 60) == (
        "Maximum_Iterations_Exceeded, 60 iterations"
    )
    assert phrases.solver_stop(None, None) == "-"


def test_a_negative_phase_margin_of_a_stable_loop_is_explained(monkeypatch):
    """python-control gives a stable loop whose nearest crossing lies past -180 degrees a
    negative phase margin (H-infinity's outer loop at 98004d0: -43.7, disk margin 0.53):
    the margins table says what the sign means, and only when there is one. Checked on that
    loop with the conjugate-symmetric phase change exp(j phi sign(w)): 44.7 degrees of lead
    makes the Nyquist curve encircle -1, 44.7 and 90 degrees of lag do not."""
    import types

    from suspension_study.reports import conclusions as cc
    from suspension_study.reports.html import summary_conclusions as sc

    loops = [
        cc.LoopMargin("hinf", "outer_loop", 0.526, 12.8, -43.7, True, False),
        cc.LoopMargin("lqr", "force_loop", 0.539, 19.1, 30.3, True, False),
    ]
    monkeypatch.setattr(cc, "loop_margins", lambda study: loops)
    monkeypatch.setattr(cc, "margin_thresholds", lambda study: {"disk_margin": 0.3})
    text = html.unescape(sc.margins_table(types.SimpleNamespace()))
    assert "A negative phase margin (H∞'s outer loop) is python-control's sign" in text, text
    assert "phase lead of that size, not lag, would destabilise it" in text
    loops.pop(0)
    assert "negative phase margin" not in sc.margins_table(types.SimpleNamespace())


def test_a_designed_realisation_is_summarised_not_listed_in_the_setup():
    """The H-infinity controller's 182 derived matrix entries filled two pages of the set-up
    table (study run at 98004d0); the set-up names the matrices and their count instead."""
    from suspension_study.reports.html.setup_section import _derived_text

    gains = [
        {"name": "rho", "default": 0.3},
        {"name": "hinf.A_0_0", "default": 0.87, "derived": True},
        {"name": "hinf.A_0_1", "default": 0.01, "derived": True},
        {"name": "hinf.B_0_0", "default": 0.09, "derived": True},
    ]
    assert _derived_text(gains) == (
        "; and the 3 entries of hinf.A, hinf.B: the realisation its design computes from "
        "these gains (not listed)"
    )
    assert _derived_text(gains[:1]) == ""


def test_the_hinf_travel_weight_is_not_called_the_rattle_space():
    """The H-infinity weight's travel reference (tuned to 0.4495 m in the study run at
    98004d0) was printed as "rattle space 0.4495 m", beside the vehicle's 0.1 m."""
    from suspension_study.reports.html.linear import hinf_caption

    text = hinf_caption({"acc_ref": 1.0, "travel_ref": 0.4495, "tyre_ref": 0.006})
    assert "travel reference 0.4495 m" in text and "not the rattle space" in text, text
    assert "rattle space 0.4495" not in text
