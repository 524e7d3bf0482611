"""``study identify``: the open-loop model, fits with known truth, intervals, bad input.

Known truth: records made by :func:`models.simulator.simulate` (skyhook on an ISO 8608 class
C road at 20 m/s, which gives a rich valve current) with the ``paper`` set changed to
alpha x1.3, tau x0.7, k_v x0.9; the fit starts from ``paper``. Measurement noise, where
added, is white Gaussian with an RMS of 2 % of each signal's RMS (:data:`NOISE`).
"""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from suspension_study.models.catalog import make_loop
from suspension_study.models.open_loop import (
    OPEN_LOOP_OUTPUTS,
    build_open_loop,
    simulate_open_loop,
)
from suspension_study.models.parameters import PARAM_BOUNDS, PARAM_NAMES, get_params
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import simulate
from suspension_study.optimizers.identify import (
    FIT_SIGNALS,
    IdentifyProblem,
    Record,
    flat_directions,
    identify,
)
from suspension_study.study.cli import main
from suspension_study.study.config import load_params

PAPER = get_params("paper")
TRUTH = PAPER.with_values(
    name="truth", alpha=PAPER.alpha * 1.3, tau=PAPER.tau * 0.7, k_v=PAPER.k_v * 0.9
)
FIT = ("alpha", "tau", "k_v")
NOISE = 0.02  #: measurement noise RMS as a fraction of each signal's RMS
DURATION = 3.0  #: s; 10 periods of the slowest mode (3.3 Hz), fits in ~5 s


def run_main(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def truth_frame() -> pd.DataFrame:
    loop = make_loop("skyhook", TRUTH)
    return simulate(loop, make_road("iso8608", DURATION, 1e-3), TRUTH).to_pandas()


def noisy_record(df: pd.DataFrame, seed: int) -> Record:
    rng = np.random.default_rng(seed)
    signals = {}
    for s in FIT_SIGNALS:
        v = df[s].to_numpy()
        signals[s] = v + NOISE * np.sqrt(np.mean(v**2)) * rng.standard_normal(v.size)
    return Record(df["t"].to_numpy(), df["zr"].to_numpy(), df["i_v"].to_numpy(), signals)


@pytest.fixture(scope="module")
def record_files(tmp_path_factory, truth_frame) -> dict[str, Path]:
    """The noise-free truth record as Parquet and CSV, and the truth as a params file."""
    d = tmp_path_factory.mktemp("records")
    truth_frame.to_parquet(d / "truth.parquet", index=False)
    truth_frame.to_csv(d / "truth.csv", index=False)
    (d / "truth.toml").write_text("".join(f"{k} = {getattr(TRUTH, k)!r}\n" for k in FIT))
    return {"parquet": d / "truth.parquet", "csv": d / "truth.csv", "toml": d / "truth.toml"}


# ----------------------------------------------------------------------------- the model


def test_open_loop_replays_the_closed_loop():
    """Driven by the closed loop's own valve current, the open-loop step reproduces every
    signal of the closed-loop run bit for bit: same plant, RK4, road interpolation and
    zero-order hold (a half-sample shift of i_v or the road would show at 1e-3)."""
    for ctrl in ("skyhook", "af-afc"):
        loop = make_loop(ctrl, PAPER)
        df = simulate(loop, make_road("iso8608", 1.0, 1e-3), PAPER).to_pandas()
        ol = build_open_loop(1e-3)
        _, y = simulate_open_loop(ol, df["zr"], df["i_v"], PAPER)
        for i, name in enumerate(OPEN_LOOP_OUTPUTS):
            np.testing.assert_allclose(y[i], df[name].to_numpy()[:-1], rtol=1e-12, atol=0)


def test_bounds_cover_both_named_sets():
    """Every value of 'paper' and 'alleyne1995' is at least a factor 3 inside its
    identification box (the documented promise)."""
    for name in ("paper", "alleyne1995"):
        p = get_params(name)
        for k in PARAM_NAMES:
            lo, hi = PARAM_BOUNDS[k]
            assert 3 * lo <= getattr(p, k) <= hi / 3, (name, k)


# ----------------------------------------------------------------------------- known truth


def test_noisy_fit_recovers_truth_within_intervals(truth_frame):
    """2 % noise: every fitted value's 95 % interval holds the truth, the intervals are
    narrow (a few 0.1 % here), and the residual is the noise: the NRMSE of each part equals
    noise RMS / measured RMS of that part within 5 % on the fitted part (the sampling
    scatter of an RMS over 2400 samples is ~1.5 %) and 10 % on the 600 held-out samples
    (~3 %; a parameter 1 % off would add more than that)."""
    rec = noisy_record(truth_frame, 1)
    res = identify(IdentifyProblem(rec, FIT, PAPER, FIT_SIGNALS))
    assert res.success, res.status
    for e in res.estimates:
        truth = getattr(TRUTH, e.name)
        assert e.ci95_low < truth < e.ci95_high, (e.name, e.ci95_low, truth, e.ci95_high)
        assert e.ci95_high / e.ci95_low < 1.05, e.name
        assert abs(e.estimate / e.start - 1) > 0.05  # it moved from the start
        assert e.identifiable and not e.at_bound
    ts = res.timeseries
    for s in FIT_SIGNALS:
        sigma = NOISE * np.sqrt(np.mean(truth_frame[s] ** 2))
        for part, got, rel in (
            ("fit", res.nrmse_fit[s], 0.05),
            ("validation", res.nrmse_validation[s], 0.10),
        ):
            meas = ts[s][ts["part"] == part]
            assert got == pytest.approx(sigma / np.sqrt(np.mean(meas**2)), rel=rel), (s, part)
        assert res.nrmse_start[s] > 0.3, s
        # white residual: lag-1 autocorrelation within 4/sqrt(2400) = 0.08 of 0
        assert abs(res.residual_lag1[s]) < 0.08, s
    c = res.correlation
    np.testing.assert_allclose(c, c.T, atol=1e-12)
    np.testing.assert_allclose(np.diag(c), 1.0)
    assert np.all(np.abs(c) <= 1 + 1e-9)
    assert not res.warnings


def test_flat_direction_warning(truth_frame):
    """gamma and k_v enter the pressure equation only as gamma*x_v (but for the smooth
    sign), and x_v is not a fitted signal: the flat direction is log(gamma) - log(k_v).
    alpha, tau and k_v have none."""
    rec = noisy_record(truth_frame, 2)
    warns = flat_directions(IdentifyProblem(rec, ("gamma", "k_v"), PAPER, FIT_SIGNALS))
    assert len(warns) == 1
    assert "gamma, k_v are not identifiable together" in warns[0]
    assert "-0.71*log(gamma) +0.71*log(k_v)" in warns[0] or "+0.71*log(gamma) -0.71" in warns[0]
    assert flat_directions(IdentifyProblem(rec, FIT, PAPER, FIT_SIGNALS)) == []


def test_model_error_gives_residual_warning(truth_frame):
    """Fitting alpha alone while tau and k_v are wrong leaves model error in the residual:
    it is far from white (lag-1 autocorrelation above 0.5; measured 0.82-0.99), and the fit
    says so. (The right model's residual is white: see the test above.)"""
    rec = noisy_record(truth_frame, 3)
    res = identify(IdentifyProblem(rec, ("alpha",), PAPER, FIT_SIGNALS))
    assert res.success, res.status
    assert min(res.residual_lag1.values()) > 0.5, res.residual_lag1
    assert any(w.startswith("residuals of p_L are not white") for w in res.warnings)


# ----------------------------------------------------------------------------- the command


def test_cli_fit_writes_params_usable_by_every_command(tmp_path, record_files):
    """Noise-free record: the fit recovers the truth to 1e-6; params.toml loads as --params
    and gives exactly the fitted set; identify.json has the documented keys."""
    out = tmp_path / "fit"
    code, _stdout, stderr = run_main(
        [
            "identify",
            "--data",
            str(record_files["parquet"]),
            "--fit",
            ",".join(FIT),
            "--out",
            str(out),
            "--no-jit",
        ]
    )
    assert code == 0, stderr
    for f in ("params.toml", "identify.json", "fit.parquet", "fit.png", "residuals.png"):
        assert (out / f).is_file(), f
    summary = json.loads((out / "identify.json").read_text())
    for name in FIT:
        e = summary["parameters"][name]
        assert e["estimate"] == pytest.approx(getattr(TRUTH, name), rel=1e-6)
        assert set(e) >= {"estimate", "ci95_low", "ci95_high", "start", "at_bound"}
        assert e["start"] == getattr(PAPER, name)
    for s in FIT_SIGNALS:
        assert summary["signals"][s]["nrmse_fit"] < 1e-5
        assert summary["signals"][s]["nrmse_validation"] < 1e-5
    assert summary["solver"]["status"] == "Solve_Succeeded"
    assert summary["solver"]["tyre"] == "unilateral"
    assert summary["solver"]["stages"][0] == "linear"
    assert 0 < summary["solver"]["min_contact_ratio"] < 1  # a road moves the tyre load
    assert summary["record"]["validation_samples"] == 600
    loaded = load_params(str(out / "params.toml"))
    assert loaded.as_dict() == pytest.approx(
        {**PAPER.as_dict(), **{k: summary["parameters"][k]["estimate"] for k in FIT}}, rel=1e-15
    )
    assert "study identify" in loaded.provenance["alpha"]
    ts = pd.read_parquet(out / "fit.parquet")
    assert {"t", "part", "p_L", "p_L_model", "p_L_start"} <= set(ts.columns)
    code, _, stderr = run_main(
        [
            "simulate",
            "--params",
            str(out / "params.toml"),
            "--duration",
            "0.2",
            "--road-start",
            "0.05",
            "--out",
            str(tmp_path / "sim"),
            "--no-jit",
        ]
    )
    assert code == 0, stderr


def test_cli_not_identifiable_warns_and_failed_fit_writes_nothing(tmp_path, record_files):
    """Fitting gamma with k_v prints the flat-direction warning before solving; an Ipopt
    run stopped by --max-iter is a failure (exit 1) that writes nothing."""
    out = tmp_path / "fit"
    code, _, stderr = run_main(
        [
            "identify",
            "--data",
            str(record_files["csv"]),
            "--fit",
            "gamma,k_v",
            "--max-iter",
            "2",
            "--out",
            str(out),
            "--no-jit",
        ]
    )
    assert code == 1
    assert "warning: gamma, k_v are not identifiable together" in stderr
    assert "failed: Ipopt did not converge (Maximum_Iterations_Exceeded)" in stderr
    assert not out.exists()


# ----------------------------------------------------------------------------- bad input


def _edit(df: pd.DataFrame, how: str) -> pd.DataFrame:
    df = df.copy()
    if how == "no_i_v":
        return df.drop(columns="i_v")
    if how == "text":
        df["p_L"] = df["p_L"].astype(str)
        df.loc[5, "p_L"] = "high"
    elif how == "nan":
        df.loc[100, "zr"] = np.nan
    elif how == "backwards":
        df.loc[50, "t"] = df.loc[48, "t"]
    elif how == "uneven":
        df.loc[50:, "t"] = df.loc[50:, "t"] + 0.0004
    elif how == "short":
        return df.iloc[:1000]
    return df


@pytest.mark.parametrize(
    ("edit", "extra", "message"),
    [
        ("no_i_v", [], "data: missing column i_v"),
        ("text", [], "data: column p_L is not numeric"),
        ("nan", [], "data: column zr has a NaN or infinite value at row 100"),
        ("backwards", [], "data: column t is not increasing at row 50"),
        ("uneven", [], "data: column t is not uniformly spaced"),
        ("short", [], "data: the fitted part of the record is 0.799 s, shorter than 5 periods"),
        ("", ["--fit", "alpha,mass"], "fit: unknown plant parameter 'mass'"),
        ("", ["--fit", "alpha,alpha"], "fit: a parameter is named twice"),
        ("", ["--signals", "p_L,zs"], "signals: unknown signal 'zs'"),
        ("", ["--weight", "p_L=-1"], "weight: expected SIGNAL=W with W > 0"),
        ("", ["--weight", "zu_ddot=2", "--signals", "p_L"], "weights: zu_ddot is not a fitted"),
        ("", ["--dt", "0.002"], "dt: the record is sampled every 0.001 s, but --dt is 0.002"),
        ("", ["--segment", "5"], "segment: 5 s is longer than the fitted part"),
    ],
)
def test_bad_input_one_line_exit_2(tmp_path, truth_frame, edit, extra, message):
    path = tmp_path / "rec.csv"
    _edit(truth_frame, edit).to_csv(path, index=False)
    fit = [] if "--fit" in extra else ["--fit", "alpha"]
    out = tmp_path / "out"
    code, _stdout, stderr = run_main(
        ["identify", "--data", str(path), *fit, *extra, "--out", str(out), "--no-jit"]
    )
    assert code == 2, stderr
    assert message in stderr, stderr
    assert stderr.count("\n") == 1 and "Traceback" not in stderr
    assert not out.exists()


def test_bad_files_and_start_values(tmp_path, record_files, truth_frame):
    cases = [
        (["--data", str(tmp_path / "none.csv")], "data: file not found"),
        (["--data", str(tmp_path / "rec.txt")], "must be a .csv or .parquet file"),
    ]
    (tmp_path / "big.toml").write_text("alpha = 1e16\n")
    cases.append(
        (
            ["--data", str(record_files["csv"]), "--params", str(tmp_path / "big.toml")],
            "params.alpha: start value 1e+16 N/m^5 is outside the identification bounds",
        )
    )
    truth_frame[["t", "zr", "i_v", "zs"]].to_csv(tmp_path / "nosig.csv", index=False)
    cases.append((["--data", str(tmp_path / "nosig.csv")], "has none of the fittable columns"))
    for args, message in cases:
        code, _, stderr = run_main(
            ["identify", *args, "--fit", "alpha", "--out", str(tmp_path / "o"), "--no-jit"]
        )
        assert code == 2 and message in stderr, stderr
        assert stderr.count("\n") == 1


def test_bad_input_as_a_user_sees_it(tmp_path, truth_frame):
    """A real subprocess: exit code 2, one line on stderr, no traceback."""
    path = tmp_path / "rec.csv"
    _edit(truth_frame, "nan").to_csv(path, index=False)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "suspension_study",
            "identify",
            "--data",
            str(path),
            "--fit",
            "alpha",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr
    assert "data: column zr has a NaN" in proc.stderr


# ----------------------------------------------------------------------------- slow tier


@pytest.mark.slow
def test_interval_coverage_over_20_noisy_replicates(truth_frame):
    """Over 20 noise replicates the 95 % intervals hold the truth in at least 17 for every
    parameter (if the intervals were right, P(fewer than 17 of 20) = 1.6 %; intervals half
    as wide as they should be cover ~68 % and would fail with probability ~0.9)."""
    hits = dict.fromkeys(FIT, 0)
    for seed in range(100, 120):
        res = identify(IdentifyProblem(noisy_record(truth_frame, seed), FIT, PAPER, FIT_SIGNALS))
        assert res.success, (seed, res.status)
        for e in res.estimates:
            hits[e.name] += e.ci95_low < getattr(TRUTH, e.name) < e.ci95_high
    assert all(v >= 17 for v in hits.values()), hits


@pytest.mark.slow
def test_poor_start_converges_on_a_10_s_record():
    """Start alpha x10/1.3, tau x5/0.7, k_v x0.3/0.9 away from the truth on a 10 s record
    with 2 % noise: multiple shooting reaches the truth (within its intervals)."""
    loop = make_loop("skyhook", TRUTH)
    df = simulate(loop, make_road("iso8608", 10.0, 1e-3), TRUTH).to_pandas()
    start = PAPER.with_values(alpha=PAPER.alpha * 10, tau=PAPER.tau * 5, k_v=PAPER.k_v * 0.3)
    res = identify(IdentifyProblem(noisy_record(df, 7), FIT, start, FIT_SIGNALS), max_iter=200)
    assert res.success, res.status
    for e in res.estimates:
        assert e.ci95_low < getattr(TRUTH, e.name) < e.ci95_high, e


@pytest.mark.slow
def test_a_record_with_lift_off_is_fitted_with_the_unilateral_tyre():
    """A 0.08 m, 0.5 m bump at 10 m/s throws the wheel off the road for 0.1 s (noise-free
    record). The fit with the default unilateral tyre takes its second stage (the linear
    stage's trajectory leaves firm contact) and reaches the truth to 1e-4 (Ipopt's tol 1e-10
    on a noise-free cost; measured better than 1e-5). The same fit with the linear tyre alone
    cannot explain the record: the model error, not noise, is at least 10 % of every signal's
    RMS (measured 0.94-1.69), so the linear-tyre stage alone would not be a result."""
    road = make_road("bump", 3.0, 1e-3, height=0.08, length=0.5, speed=10.0)
    df = simulate(make_loop("skyhook", TRUTH), road, TRUTH).to_pandas()
    assert (df["dyn_tyre_load"] <= -TRUTH.static_tyre_load * (1 - 1e-12)).sum() >= 50
    rec = Record(
        df["t"].to_numpy(),
        df["zr"].to_numpy(),
        df["i_v"].to_numpy(),
        {s: df[s].to_numpy() for s in FIT_SIGNALS},
    )
    res = identify(IdentifyProblem(rec, FIT, PAPER, FIT_SIGNALS))
    assert res.success, res.status
    assert res.tyre == "unilateral" and res.stages == ("linear", "unilateral")
    assert abs(res.min_contact_ratio) < 1e-9
    for e in res.estimates:
        assert e.estimate == pytest.approx(getattr(TRUTH, e.name), rel=1e-4), e
    lin = identify(IdentifyProblem(rec, FIT, PAPER.with_values(tyre="linear"), FIT_SIGNALS))
    assert lin.stages == ("linear",) and lin.tyre == "linear"
    assert lin.min_contact_ratio < 0  # the linear tyre pulled the wheel down onto the road
    assert min(lin.nrmse_fit.values()) > 0.1, lin.nrmse_fit
