"""The ETA of ``study run`` (issue 28, item 3): measured step costs, a size model, a
calibration, cached steps at zero.

``run_study`` runs with a fake clock and a fake executor that writes each step's result
files and advances the clock by the step's "true" time, so every ETA it prints can be
compared with the time that really remained. The claim checked: once the first step has
run (earlier than the first quarter of a run), no ETA is more than 2x off on a quiet
machine. "Quiet" is stated as what the
estimates can know: the machine's speed is uniform over the run (any factor, here 2.5x the
model's) and each step differs from its estimate by at most 4/3 either way (history of this
machine, or the size model's relative error); the bound follows: the calibration removes
the uniform factor, and the residual ratio is at most (4/3) / (3/4) = 1.78 < 2.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from suspension_study.study import eta, pipeline
from suspension_study.study.cli import main, parse_step
from suspension_study.study.infra.output import OutputDir


def test_history_round_trip_scales_by_size(tmp_path):
    path = tmp_path / "h.json"
    eta.record_history(path, "optimize", 100.0, 50.0)
    eta.record_history(path, "optimize", 200.0, 90.0)
    runs = eta.read_history(path)["optimize"]
    assert eta.history_seconds(runs, 200.0) == 90.0  # the same size: its time
    assert eta.history_seconds(runs, 400.0) == pytest.approx(180.0)  # scaled from the latest
    # a fixed cost is not scaled: 10 s of it, then 80 s of work for 200 units
    assert eta.history_seconds(runs, 50.0, overhead=10.0) == pytest.approx(30.0)
    assert eta.history_seconds(runs, 50.0, overhead=500.0) == pytest.approx(90.0)
    # a size beyond a factor HISTORY_SCALE of every recorded run: no estimate (the model's)
    assert eta.history_seconds(runs, 200.0 * eta.HISTORY_SCALE * 1.01) is None
    assert eta.history_seconds(runs, 100.0 / eta.HISTORY_SCALE / 1.01) is None
    assert eta.history_seconds(runs, 100.0 / eta.HISTORY_SCALE) == pytest.approx(50 / 4)
    for k in range(10):
        eta.record_history(path, "force", 1.0, float(k))
    assert len(eta.read_history(path)["force"]) == eta.HISTORY_KEEP
    path.write_text("not json")
    assert eta.read_history(path) == {}


def test_calibration_is_the_measured_ratio_of_the_run_steps_only():
    a = eta.StepEstimate("a", 1.0, 10.0, "model")
    b = eta.StepEstimate("b", 1.0, 0.0, "cached")
    c = eta.StepEstimate("c", 1.0, 30.0, "history")
    assert eta.calibration([]) == 1.0
    assert eta.calibration([(a, 25.0), (b, 0.0)]) == 2.5
    assert eta.remaining_seconds([c], [(a, 25.0)]) == 75.0
    assert eta.calibration([(a, 1e6)]) == eta.CALIBRATION[1]
    assert eta.describe_sources([a, b, c]) == (
        "1 from this machine's history, 1 from the size model, 1 cached"
    )


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _write_outputs(command: str, out: Path) -> None:
    with OutputDir(out, command=command) as o:
        for name in pipeline.OUTPUTS.get(command, ("manifest.json",)):
            path = Path(o.path(name))
            if name.endswith(".json"):
                path.write_text("{}")
            elif name.endswith(".csv"):
                path.write_text("a\n1\n")
            elif name.endswith(".parquet"):
                pd.DataFrame({"a": [1.0]}).to_parquet(path)
        if command == "optimize":  # the tuned steps run with it
            Path(o.path("gains.toml")).write_text("[meta]\ndt = 0.001\n")


def _run(
    tmp_path: Path, clock: FakeClock, true_s: dict[str, float], quick: bool, *extra: str
) -> str:
    ran = []

    def execute(argv: list[str]) -> tuple[int, str]:
        out = Path(argv[argv.index("--out") + 1])
        _write_outputs(argv[0], out)
        clock.t += true_s[out.name]
        ran.append(out.name)
        return 0, ""

    spec = pipeline.StudySpec(
        out=tmp_path / "study", quick=quick, skip="report", rerun="--rerun" in extra
    )
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = pipeline.run_study(spec, execute, parse_step)
    assert code == 0, buf.getvalue()
    assert extra or set(ran) in (set(true_s), set()), ran  # every step ran, or none
    return buf.getvalue()


_CLOCK = r"((?:\d+:)?\d+:\d\d)"
_LINE = re.compile(rf"study run: step (\d+)/\d+, {_CLOCK} elapsed, ETA {_CLOCK} \((.*)\)")


def _seconds(clock: str) -> int:
    total = 0
    for part in clock.split(":"):
        total = 60 * total + int(part)
    return total


def _etas(text: str) -> list[tuple[int, float, float, str]]:
    return [(int(k), _seconds(e), _seconds(left), why) for k, e, left, why in _LINE.findall(text)]


def _check_within_2x(text: str, total: float) -> int:
    """Every ETA printed once a step has run (from step 2 on: stronger than "after the
    first quarter of the run", which one long step can leave without any line) is within 2x
    of what remained (remaining over 10 s: below that the clock's 1 s resolution rules)."""
    checked = 0
    for k, elapsed, shown, _why in _etas(text):
        remaining = total - elapsed
        if k < 2 or remaining < 10:
            continue
        assert remaining / 2 <= shown <= 2 * remaining, (elapsed, shown, remaining)
        checked += 1
    return checked


@pytest.fixture
def history(tmp_path, monkeypatch) -> Path:
    path = tmp_path / "history.json"
    monkeypatch.setenv(eta.HISTORY_ENV, str(path))
    return path


@pytest.mark.parametrize("quick", [True, False], ids=["quick", "default"])
def test_eta_within_2x_after_the_first_quarter_first_run_second_run_and_cached(
    tmp_path, monkeypatch, history, quick
):
    clock = FakeClock()
    monkeypatch.setattr(pipeline, "_now", clock)
    rng = np.random.default_rng(3)
    spec = pipeline.StudySpec(out=tmp_path / "study", quick=quick)
    steps = pipeline.plan_steps(None, None, 8 if quick else 500, quick, quick)
    plan = pipeline.plan_estimates(
        steps, spec, tmp_path / "study", {}, {"report"}, set(), parse_step
    )
    assert {e.source for e in plan.values()} == {"model", "skipped"}
    # first run: no history; the machine 2.5x slower than the model, each step off by 4/3
    true_s = {s.name: 2.5 * plan[s.name].seconds * float(rng.uniform(0.75, 4 / 3)) for s in steps}
    text = _run(tmp_path, clock, true_s, quick)
    assert "from the size model" in text and "as measured so far" in text
    assert _check_within_2x(text, sum(true_s.values())) >= 10
    assert set(eta.read_history(history)) == {s.name for s in steps}
    # second run, every step again: this machine's history, each step within 4/3 of it
    again = {n: v * float(rng.uniform(0.75, 4 / 3)) for n, v in true_s.items()}
    text = _run(tmp_path, clock, again, quick, "--rerun")
    assert "from this machine's history" in text and "from the size model" not in text
    assert _check_within_2x(text, sum(again.values())) >= 10
    # third run, nothing changed: every step is reused, the ETA is zero from the start
    text = _run(tmp_path, clock, again, quick)
    first = _etas(text)[0]
    assert first[2] == 0 and f"{len(steps)} cached" in first[3], text.splitlines()[:3]


def test_a_study_run_prints_where_its_eta_comes_from(tmp_path, history):
    """The real command line (parser and sizes): the first line names the size model."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["run", "--quick", "--out", str(tmp_path / "s"), "--skip",
                     ",".join(s.name for s in pipeline.plan_steps(None, None, 8, True, True))
                     + ",report"])  # fmt: skip
    assert code == 0
    assert re.search(r"step 1/\d+, 0:00 elapsed, ETA 0:00 \(nothing left to run\)", out.getvalue())
    assert not history.exists()
    assert json.loads((tmp_path / "s" / "run.json").read_text())["steps"][0]["status"] == "skipped"


def test_a_quick_run_does_not_predict_a_default_one(tmp_path, history):
    """After only a ``--quick`` run, the default run's tuning, Monte Carlo and fronts (100 to
    500 times the work) are estimated by the size model, not scaled from the quick run (a
    quick optimize of 19 s made a default one of 89 s look like 19 s, and the ETA 4 h)."""
    out = tmp_path / "study"
    quick = pipeline.plan_steps(None, None, 8, True, True)
    spec_q = pipeline.StudySpec(out=out, quick=True)
    plan_q = pipeline.plan_estimates(quick, spec_q, out, {}, {"report"}, set(), parse_step)
    for name, e in plan_q.items():
        if name != "report":
            eta.record_history(history, name, e.size, 1.0)
    default = pipeline.plan_steps(None, None, 500, False, False)
    spec_d = pipeline.StudySpec(out=out)
    plan_d = pipeline.plan_estimates(default, spec_d, out, {}, {"report"}, set(), parse_step)
    for name in ("optimize", "montecarlo", "tradeoff"):
        assert plan_q[name].source == "model" and plan_d[name].source == "model", name
        assert plan_d[name].size / plan_q[name].size > eta.HISTORY_SCALE, name
    # the quick plan again: every step from its own history
    again = pipeline.plan_estimates(quick, spec_q, out, {}, {"report"}, set(), parse_step)
    assert {e.source for n, e in again.items() if n != "report"} == {"history"}
