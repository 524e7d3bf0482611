"""Tests of ``study montecarlo``: scatter, sampling, batched evaluation, execution, resume.

The runs here are short (1 s of simulated time, a handful of samples, CasADi's virtual
machine instead of the JIT) so that the whole file stays within a few tens of seconds; the
full-size timings are in ``benchmarks/bench_montecarlo.py``.
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from suspension_study.models import registry
from suspension_study.models.catalog import make_loop
from suspension_study.models.metrics import ride_metrics
from suspension_study.models.parameters import PARAM_NAMES, get_params, params_from_vector
from suspension_study.models.roads import ROADS, make_road, register_road
from suspension_study.models.simulator import simulate
from suspension_study.reports.mc_figures import save_run_figures
from suspension_study.study import montecarlo as mc
from suspension_study.study.cli import main
from suspension_study.study.config import load_sensors
from suspension_study.study.errors import UserError
from suspension_study.study.montecarlo import evaluation as mc_evaluation
from suspension_study.study.montecarlo.sampling import (
    DEFAULT_SCATTER,
    check_sample_size,
    default_scatter,
    draw_samples,
    load_scatter,
    scatter_from_dict,
)
from suspension_study.study.runs import RunSettings
from suspension_study.study.scenarios import DEFAULT_SCENARIOS, SCENARIOS, register_scenario

NOMINAL = get_params("paper")
FAST = ["--no-jit", "--duration", "1", "--no-progress"]


def make_spec(**kw) -> mc.MonteCarloSpec:
    """A small, fast run specification (1 s runs, no JIT)."""
    jit = kw.pop("jit", False)
    scatter = kw.pop("scatter", None) or default_scatter(NOMINAL)
    defaults = dict(n=6, sampler="random", seed=3, duration=1.0, chunk_size=2)
    defaults.update(kw)
    return mc.MonteCarloSpec(
        scatter=scatter, settings=RunSettings(params=NOMINAL, jit=jit), **defaults
    )


def run(spec: mc.MonteCarloSpec, out: Path, **kw) -> mc.MonteCarloResult:
    kw.setdefault("workers", 1)
    kw.setdefault("progress", False)
    kw.setdefault("draw", save_run_figures)
    return mc.run_montecarlo(spec, out, log=open(os.devnull, "w"), **kw)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> mc.MonteCarloResult:
    """Every compared controller, three scenarios, six samples, in this process."""
    return run(make_spec(), tmp_path_factory.mktemp("mc") / "ref")


def cli(argv: list[str], capsys) -> tuple[int, str, str]:
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


# --------------------------------------------------------------------------- scatter


def test_default_scatter_is_the_passenger_car_one() -> None:
    s = default_scatter(NOMINAL)
    by = {p.name: p for p in s.params}
    assert set(by) == set(DEFAULT_SCATTER)
    assert (by["m_s"].lower, by["m_s"].upper) == (250.0, 350.0)
    assert by["k_s"].lower == pytest.approx(0.9 * NOMINAL.k_s)
    assert by["alpha"].upper == pytest.approx(1.2 * NOMINAL.alpha)
    assert "A" not in by and "P_s" not in by
    for p in s.params:
        assert p.lower <= p.nominal <= p.upper


@pytest.mark.parametrize("sampler", ["random", "lhs", "sobol"])
def test_same_seed_same_samples_other_seed_other_samples(sampler: str) -> None:
    s = default_scatter(NOMINAL)
    a = draw_samples(s, 16, sampler, 7)
    b = draw_samples(s, 16, sampler, 7)
    c = draw_samples(s, 16, sampler, 8)
    np.testing.assert_array_equal(a.P, b.P)
    assert not np.allclose(a.P, c.P)
    for p in s.params:
        col = a.P[:, PARAM_NAMES.index(p.name)]
        assert np.all((col >= p.lower) & (col <= p.upper)), p.name
    # unscattered parameters keep their nominal values
    np.testing.assert_array_equal(a.P[:, PARAM_NAMES.index("A")], NOMINAL.A)


def test_lhs_has_one_point_per_stratum() -> None:
    s = default_scatter(NOMINAL)
    smp = draw_samples(s, 10, "lhs", 1)
    strata = np.floor(smp.unit * 10).astype(int)
    for j in range(smp.unit.shape[1]):
        assert sorted(strata[:, j]) == list(range(10))


def test_truncated_normal_and_lognormal_stay_in_bounds_and_centre() -> None:
    s = scatter_from_dict(
        {
            "base": "none",
            "params": {
                "k_s": {"dist": "normal", "rel_std": 0.05, "rel": 0.1},
                "tau": {"dist": "lognormal", "sigma": 0.1, "rel": 0.3},
            },
        },
        NOMINAL,
    )
    smp = draw_samples(s, 4000, "random", 0)
    k_s = smp.P[:, PARAM_NAMES.index("k_s")]
    tau = smp.P[:, PARAM_NAMES.index("tau")]
    assert k_s.min() >= 0.9 * NOMINAL.k_s and k_s.max() <= 1.1 * NOMINAL.k_s
    assert np.mean(k_s) == pytest.approx(NOMINAL.k_s, rel=0.005)
    # truncation at +-2 std shrinks the std to 0.88 of the untruncated one
    assert np.std(k_s) == pytest.approx(0.88 * 0.05 * NOMINAL.k_s, rel=0.05)
    assert np.median(tau) == pytest.approx(NOMINAL.tau, rel=0.01)
    assert tau.min() >= 0.7 * NOMINAL.tau and tau.max() <= 1.3 * NOMINAL.tau


def test_road_scatter_draws_classes_and_speeds(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text(
        'base = "none"\n[road]\nclasses = ["B", "D"]\nweights = [1.0, 3.0]\n'
        '[road.speed]\ndist = "uniform"\nlower = 10.0\nupper = 30.0\n'
    )
    s = load_scatter(f, NOMINAL)
    assert s.variable_names == ("road_class", "road_speed")
    smp = draw_samples(s, 2000, "random", 0)
    assert set(smp.road_class) == {"B", "D"}
    assert np.mean(smp.road_class == "D") == pytest.approx(0.75, abs=0.03)
    assert smp.road_speed.min() >= 10 and smp.road_speed.max() <= 30


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"params": {"m_x": {"rel": 0.1}}}, "scatter.params.m_x: unknown plant parameter"),
        ({"params": {"k_s": {"lower": 1.0, "upper": 2.0}}}, "exclude the nominal value"),
        ({"params": {"k_s": {"lower": 2e4, "upper": 1e4}}}, "scatter.params.k_s.upper: width"),
        ({"params": {"k_s": {"dist": "normal", "std": -1.0}}}, "scatter.params.k_s.std: width"),
        ({"params": {"tau": {"dist": "lognormal", "sigma": 0.0}}}, "tau.sigma: width must be"),
        ({"params": {"k_s": {"dist": "beta"}}}, "k_s.dist: unknown distribution"),
        ({"params": {"k_s": {"rel": 0.1, "foo": 1}}}, "k_s.foo: unknown key"),
        ({"params": {"k_s": {"rel": 1.5}}}, "k_s.rel: must be in (0, 1)"),
        ({"params": {"m_u": {"lower": -5.0, "upper": 100.0}}}, "m_u.lower: must be > 0"),
        ({"limits": {"travel": 0.0}}, "scatter.limits.travel: must be > 0"),
        ({"road": {"classes": ["Z"]}}, "scatter.road.classes: unknown class"),
        ({"bogus": 1}, "scatter.bogus: unknown key"),
    ],
)
def test_bad_scatter_is_a_one_line_user_error(data: dict, field: str) -> None:
    with pytest.raises(UserError) as err:
        scatter_from_dict(data, NOMINAL)
    msg = str(err.value)
    assert field in msg and "\n" not in msg


def test_everything_fixed_is_refused() -> None:
    data = {"base": "none", "params": {"k_s": {"dist": "fixed"}}}
    with pytest.raises(UserError, match="nothing is scattered"):
        scatter_from_dict(data, NOMINAL)


def test_sobol_needs_a_power_of_two_and_says_which() -> None:
    with pytest.raises(UserError) as err:
        check_sample_size(500, "sobol")
    assert "power of two" in str(err.value) and "256" in str(err.value)
    assert "512" in str(err.value)
    assert check_sample_size(512, "sobol") == 512
    assert check_sample_size(500, "lhs") == 500
    with pytest.raises(UserError, match="n: must be an integer >= 1"):
        check_sample_size(0, "random")


def test_saltelli_design_has_n_times_d_plus_2_points() -> None:
    s = default_scatter(NOMINAL)
    smp = draw_samples(s, 8, "saltelli", 1)
    assert smp.n_points == 8 * (s.dimension + 2)


# --------------------------------------------------------------------------- evaluation


@pytest.mark.parametrize("controller", ["passive", "lqr", "af-afc"])
def test_batched_metrics_equal_study_simulate(controller: str) -> None:
    """A sample at the nominal plant gives exactly the metrics of ``study simulate``."""
    spec = make_spec(controllers=(controller,), scenarios=("step",))
    jobs = mc.build_jobs(spec)
    payload = mc.build_payload(spec, jobs, "test")
    P = np.vstack([NOMINAL.to_vector(), NOMINAL.to_vector()])
    df = mc.evaluate_chunk(payload, mc.ChunkTask(0, 0, 2, P))
    loop = make_loop(controller, NOMINAL)
    res = simulate(loop, make_road("step", 1.0, 1e-3, **SCENARIOS["step"].settings), NOMINAL)
    ref = ride_metrics(
        res.t, res["zs"], res["zu"], res["zr"], res["zs_ddot"], res["force"],
        NOMINAL.m_s, NOMINAL.m_u, NOMINAL.k_t, dyn_tyre_load=res["dyn_tyre_load"],
        rattle_space=NOMINAL.rattle_space,
    )  # fmt: skip
    for i in range(2):
        for k, v in ref.items():
            assert df[k].iloc[i] == pytest.approx(v, rel=1e-12, abs=1e-15), k
    assert df["max_pressure_ratio"].iloc[0] == pytest.approx(
        np.max(np.abs(res["p_L"])) / NOMINAL.P_s, rel=1e-12
    )
    assert (df["status"] == "ok").all()


def test_payload_pickles_and_gives_the_same_numbers() -> None:
    spec = make_spec(controllers=("skyhook", "af"), scenarios=("sine",))
    payload = mc.build_payload(spec, mc.build_jobs(spec), "a")
    copy = pickle.loads(pickle.dumps(payload))
    copy = mc.WorkerPayload("b", copy.controllers, copy.scenarios, copy.dt, copy.duration,
                            copy.n_steps, copy.noise, copy.rattle_space)  # fmt: skip
    smp = draw_samples(spec.scatter, 3, "random", 0)
    task = mc.make_tasks(smp, 3)[0]
    pd.testing.assert_frame_equal(
        mc.evaluate_chunk(payload, task), mc.evaluate_chunk(copy, task), check_exact=True
    )


def test_casadi_fallback_is_built_in_the_worker_and_gives_the_kernel_numbers(monkeypatch):
    """With the batched kernel, the payload carries no CasADi rollout (built on first use in
    the worker, once). When the kernel raises, the chunk is run by that virtual-machine
    rollout: metrics within 1e-9 relative of the kernel's (measured ~1e-13: same step
    Function, other evaluator), statuses equal. Catches the fallback built for the wrong
    controller or with the wrong number of periods."""
    spec = make_spec(controllers=("skyhook",), scenarios=("sine",), jit=True)
    payload = mc.build_payload(spec, mc.build_jobs(spec), "lazy")
    job = payload.controllers[0]
    if job.batched is None:
        pytest.skip("no C compiler: the kernel is not built")
    assert job.rollout is None
    task = mc.make_tasks(draw_samples(spec.scatter, 3, "random", 0), 3)[0]
    ref = mc.evaluate_chunk(payload, task)

    def broken(*_, **__):
        raise RuntimeError("kernel down")

    monkeypatch.setattr(job.batched, "_fn", broken)
    got = mc.evaluate_chunk(payload, task)
    assert mc_evaluation.casadi_rollout(payload, job) is mc_evaluation.casadi_rollout(payload, job)
    assert list(got["status"]) == list(ref["status"]) == ["ok"] * 3
    for m in ("rms_body_acc", "peak_susp_defl", "peak_force"):
        np.testing.assert_allclose(got[m], ref[m], rtol=1e-9)


def test_stability_adapter_records_failures(monkeypatch) -> None:
    def boom(*_):
        raise RuntimeError("no")

    monkeypatch.setattr(mc_evaluation, "stability_summary", boom)
    loop = make_loop("passive", NOMINAL)
    assert mc.linearised_stability(loop, NOMINAL.to_vector(), np.zeros(0))["lin_status"] == (
        "failed"
    )


def test_batched_stability_adapter_equals_per_sample_and_isolates_failures() -> None:
    """linearised_stability_batch (what evaluate_chunk uses) == linearised_stability sample by
    sample on a fixed chunk with sampled sensor gains (biases zeroed in both), within 1e-9 on
    the pole modulus and margins (same Jacobians and brackets; measured <= 1e-12), the flag
    and status identical. A sample with a NaN parameter fails alone (the batched call raises
    and the chunk is redone one sample at a time), as in the per-sample path."""
    loop = make_loop("af-afc", NOMINAL, sensors=load_sensors("default"))
    smp = draw_samples(default_scatter(NOMINAL), 5, "random", 1)
    P = np.array(smp.P)
    n_s = len(loop.sensors.param_names)
    G = np.tile(loop.gain_vector(None), (5, 1))
    G[:, G.shape[1] - n_s :] += np.linspace(0.0, 0.01, 5)[:, None]  # distinct sensor rows
    P[3, PARAM_NAMES.index("m_s")] = np.nan
    got = mc_evaluation.linearised_stability_batch(loop, P, G[0], G)
    for i in range(5):
        ref = mc.linearised_stability(loop, P[i], G[i])
        assert got[i]["lin_status"] == ref["lin_status"] == ("failed" if i == 3 else "ok")
        assert got[i]["lin_stable"] == ref["lin_stable"]
        for col in ("lin_max_abs_pole", "lin_gain_margin_db", "lin_phase_margin_deg"):
            if np.isnan(ref[col]):
                assert np.isnan(got[i][col]), (i, col)
            else:
                assert got[i][col] == pytest.approx(ref[col], abs=1e-9), (i, col)


def test_batched_stability_adapter_records_failures(monkeypatch) -> None:
    def boom(*_, **__):
        raise RuntimeError("no")

    monkeypatch.setattr(mc_evaluation, "stability_summaries", boom)
    monkeypatch.setattr(mc_evaluation, "stability_summary", boom)
    loop = make_loop("skyhook", NOMINAL)
    rows = mc_evaluation.linearised_stability_batch(
        loop, np.tile(NOMINAL.to_vector(), (2, 1)), loop.gain_vector(None)
    )
    assert [r["lin_status"] for r in rows] == ["failed", "failed"]


# --------------------------------------------------------------------------- a whole run


def test_reference_run_outputs(reference: mc.MonteCarloResult) -> None:
    out = reference.out
    for name in (
        "samples.parquet", "summary.json", "summary.csv", "sensitivity.csv", "convergence.csv",
        "columns.json", "manifest.json", "run.json", "box_rms_body_acc.png",
        "ecdf_rms_body_acc.png",
    ):  # fmt: skip
        assert (out / name).is_file(), name
    df = pd.read_parquet(out / "samples.parquet")
    assert len(df) == 6 * len(registry.compared_names()) * 3
    assert not df.duplicated(["sample", "controller", "scenario"]).any()
    for col in (
        "m_s",
        "k_v",
        "rms_body_acc",
        "vdv",
        "status",
        "lin_stable",
        "lin_phase_margin_deg",
    ):
        assert col in df.columns
    assert set(df["status"]) <= set(mc.STATUSES)
    # the sampled values are those of the design, by sample index
    smp = draw_samples(default_scatter(NOMINAL), 6, "random", 3)
    got = df.drop_duplicates("sample").set_index("sample")["m_s"].to_numpy()
    np.testing.assert_array_equal(got, smp.P[:, 0])
    summ = reference.summary
    g = summ["groups"]["af-afc"]["step"]
    assert set(g["exceedance"]) == {"travel", "tyre_lift_off", "road_holding", "force"}
    m = g["metrics"]["rms_body_acc"]
    assert m["mean_ci_low"] <= m["mean"] <= m["mean_ci_high"]
    assert m["p5"] <= m["p50"] <= m["p95"] <= m["max"]
    refs = {(p["reference"], p["scenario"]) for p in summ["pairwise"]}
    assert ("lqr", "step") in refs and ("passive", "iso8608") in refs
    csv = pd.read_csv(out / "summary.csv")
    assert set(csv["kind"]) == {"status", "metric", "exceedance", "pairwise"}
    conv = pd.read_csv(out / "convergence.csv")
    assert conv["n"].max() == 6
    sens = pd.read_csv(out / "sensitivity.csv")
    assert set(sens["parameter"]) == set(DEFAULT_SCATTER)


def test_sensitivity_rank_correlations_equal_scipy_spearmanr(reference) -> None:
    """Every spearman_rho / spearman_p of the reference run == scipy.stats.spearmanr of that
    group's metric against that parameter (finite rows), within 1e-12 (measured 3e-16: the
    vectorised correlation of the ranks sums in another order); NaN exactly where a column or
    the metric has no spread. Catches ranks taken along the wrong axis or a row mismatch."""
    from scipy import stats

    data, sens = reference.samples, reference.sensitivity
    checked = 0
    for r in sens.itertuples():
        g = data[(data["controller"] == r.controller) & (data["scenario"] == r.scenario)]
        g = g.sort_values("sample")
        y = g[r.metric].to_numpy(dtype=float)
        ok = np.isfinite(y)
        x = g[r.parameter].to_numpy(dtype=float)[ok]
        if ok.sum() < 3 or np.ptp(y[ok]) == 0 or np.ptp(x) == 0:
            assert np.isnan(r.spearman_rho)
            continue
        ref = stats.spearmanr(x, y[ok])
        assert r.spearman_rho == pytest.approx(ref.statistic, abs=1e-12)
        assert r.spearman_p == pytest.approx(ref.pvalue, abs=1e-12)
        checked += 1
    assert checked > 100


def test_same_results_on_one_and_two_workers(reference, tmp_path: Path) -> None:
    two = run(make_spec(), tmp_path / "two", workers=2)
    pd.testing.assert_frame_equal(reference.samples, two.samples, check_exact=True)
    assert two.summary == reference.summary


def test_chunk_size_does_not_change_the_numbers(reference, tmp_path: Path) -> None:
    other = run(make_spec(chunk_size=5), tmp_path / "c5")
    pd.testing.assert_frame_equal(reference.samples, other.samples, check_exact=True)


def test_diverging_samples_are_recorded_and_the_run_goes_on(tmp_path: Path) -> None:
    # a stiff tyre beyond what RK4 at h = 0.25 ms can integrate (k_t > ~7e9 N/m) diverges
    scatter = scatter_from_dict(
        {"base": "none", "params": {"k_t": {"lower": 1.9e5, "upper": 2e10}}}, NOMINAL
    )
    spec = make_spec(
        n=8, scatter=scatter, controllers=("passive", "af-afc"), scenarios=("step",),
        chunk_size=3,
    )  # fmt: skip
    res = run(spec, tmp_path / "div")
    df = res.samples
    assert len(df) == 16
    div = df[df["status"] == "diverged"]
    assert 0 < len(div) < len(df)
    assert div["rms_body_acc"].isna().all() and div["t_diverged"].notna().all()
    assert div["status_detail"].str.startswith("diverged at t =").all()
    assert (df.loc[df["status"] == "ok", "rms_body_acc"].notna()).all()
    g = res.summary["groups"]["passive"]["step"]
    assert g["status"]["diverged"] == len(div[div["controller"] == "passive"])
    # diverged rows count as exceeding every limit
    assert g["exceedance"]["travel"]["k"] >= g["status"]["diverged"]


def test_saltelli_gives_sobol_indices(tmp_path: Path) -> None:
    """A real Saltelli run gives finite indices (plumbing); their values are checked below."""
    scatter = scatter_from_dict(
        {"base": "none", "params": {"m_s": {"lower": 250.0, "upper": 350.0},
                                     "k_s": {"rel": 0.1}}},
        NOMINAL,
    )  # fmt: skip
    spec = make_spec(
        n=8, sampler="saltelli", scatter=scatter, controllers=("passive",), scenarios=("step",),
        chunk_size=8,
    )  # fmt: skip
    res = run(spec, tmp_path / "sal")
    assert res.n_points == 8 * 4
    s = res.sensitivity
    row = s[(s["metric"] == "rms_body_acc") & (s["parameter"] == "m_s")].iloc[0]
    assert np.isfinite(row["S1"]) and np.isfinite(row["ST"])
    assert np.isfinite(row["spearman_rho"])


#: Ishigami function (a = 7, b = 0.1) on x_i ~ U(-pi, pi): analytic Sobol indices
#: (Ishigami & Homma 1990; Saltelli et al. 2008, sec. 4.8).
ISHIGAMI_S1 = (0.3139, 0.4424, 0.0)
ISHIGAMI_ST = (0.5576, 0.4424, 0.2437)


def test_sobol_indices_of_the_ishigami_function_match_the_analytic_values() -> None:
    """The sensitivity code path (Saltelli design of study.scatter, the sample-index ordering
    and SALib call of montecarlo.sensitivity_table) on the Ishigami function.

    Three plant parameters are scattered uniformly; their sampled values are mapped
    linearly onto [-pi, pi] and the metric column is the Ishigami function of them. N = 1024
    base samples (5120 points). Measured: |S1 - analytic| <= 0.007, |ST - analytic| <=
    0.002; bound 0.05 (SALib's own 95 % bootstrap half-widths here are 0.03-0.08). Catches
    rows fed to SALib out of design order (measured with the sample ids shuffled: S1 off by
    0.42, ST by 0.69), a swapped parameter column (S1 of m_s and k_s are 0.13 apart) or S1
    and ST swapped (0.24 apart on x1).
    """
    names = ("m_s", "k_s", "b_s")
    bounds = {"m_s": (250.0, 350.0), "k_s": (1.5e4, 2.5e4), "b_s": (800.0, 1200.0)}
    scatter = scatter_from_dict(
        {"base": "none",
         "params": {k: {"lower": lo, "upper": hi} for k, (lo, hi) in bounds.items()}},
        NOMINAL,
    )  # fmt: skip
    spec = make_spec(n=1024, sampler="saltelli", scatter=scatter, seed=5)
    smp = draw_samples(scatter, 1024, "saltelli", 5)
    assert smp.names == names
    cols = {k: smp.P[:, PARAM_NAMES.index(k)] for k in names}
    x = [
        -np.pi + 2 * np.pi * (cols[k] - bounds[k][0]) / (bounds[k][1] - bounds[k][0]) for k in names
    ]
    y = np.sin(x[0]) + 7.0 * np.sin(x[1]) ** 2 + 0.1 * x[2] ** 4 * np.sin(x[0])
    rng = np.random.default_rng(0)
    order = rng.permutation(y.size)  # rows arrive in any order; the code sorts by sample
    data = pd.DataFrame({"controller": "passive", "scenario": "step",
                         "sample": np.arange(y.size), **cols})  # fmt: skip
    for m in mc.METRIC_NAMES:
        data[m] = y
    sens = mc.sensitivity_table(data.iloc[order], smp, spec)
    got = sens[sens["metric"] == "rms_body_acc"].set_index("parameter")
    for j, name in enumerate(names):
        assert got.loc[name, "S1"] == pytest.approx(ISHIGAMI_S1[j], abs=0.05), name
        assert got.loc[name, "ST"] == pytest.approx(ISHIGAMI_ST[j], abs=0.05), name


def test_summary_is_recomputed_from_samples_parquet(reference: mc.MonteCarloResult) -> None:
    """summary.json against statistics recomputed here from samples.parquet (numpy, scipy).

    For every controller and scenario: mean, Student-t 95 % interval (scipy.stats.t),
    std, percentiles 5/50/95 and max of every metric; exceedance counts with their Wilson
    interval (scipy.stats.binomtest); for every pair, the win rate (fraction of samples with
    the lower value) with its Wilson interval, mean and median difference. Tolerance 1e-9
    relative (the same floating-point operations in another order). Catches a statistic
    over the wrong rows, a win rate counted the wrong way round, or a limit compared with
    >= where > is documented.
    """
    import json

    from scipy import stats

    df = pd.read_parquet(reference.out / "samples.parquet")
    summ = json.loads((reference.out / "summary.json").read_text())
    close = dict(rel=1e-9, abs=1e-12)
    for c, per in summ["groups"].items():
        for s, g in per.items():
            rows = df[(df["controller"] == c) & (df["scenario"] == s)]
            assert g["n"] == len(rows)
            for m, st in g["metrics"].items():
                v = rows[m].to_numpy(dtype=float)
                v = v[np.isfinite(v)]
                assert st["n"] == v.size
                if v.size < 2:
                    continue
                if np.ptp(v) > 0:
                    lo, hi = stats.t.interval(0.95, v.size - 1, loc=v.mean(), scale=stats.sem(v))
                else:  # a constant column (passive's force): the interval is the point
                    lo = hi = v.mean()
                assert st["mean"] == pytest.approx(v.mean(), **close), (c, s, m)
                assert st["mean_ci_low"] == pytest.approx(lo, **close), (c, s, m)
                assert st["mean_ci_high"] == pytest.approx(hi, **close), (c, s, m)
                assert st["std"] == pytest.approx(np.std(v, ddof=1), **close)
                for q in (5, 50, 95):
                    assert st[f"p{q}"] == pytest.approx(np.percentile(v, q), **close)
                assert st["max"] == pytest.approx(v.max(), **close)
            for e in g["exceedance"].values():
                v = rows[e["metric"]].to_numpy(dtype=float)
                strict = ">=" not in e["condition"]
                hit = ~np.isfinite(v) | ((v > e["limit"]) if strict else (v >= e["limit"]))
                k = int(hit.sum())
                assert (e["k"], e["n"]) == (k, v.size)
                ci = stats.binomtest(k, v.size).proportion_ci(0.95, method="wilson")
                assert e["ci_low"] == pytest.approx(ci.low, abs=1e-9)
                assert e["ci_high"] == pytest.approx(ci.high, abs=1e-9)
    assert summ["pairwise"]
    for p in summ["pairwise"]:
        a = df[(df["controller"] == p["controller"]) & (df["scenario"] == p["scenario"])]
        b = df[(df["controller"] == p["reference"]) & (df["scenario"] == p["scenario"])]
        va = a.set_index("sample")[p["metric"]]
        vb = b.set_index("sample")[p["metric"]].reindex(va.index)
        ok = np.isfinite(va.to_numpy(float)) & np.isfinite(vb.to_numpy(float))
        xa, xb = va.to_numpy(float)[ok], vb.to_numpy(float)[ok]
        wins = int(np.sum(xa < xb))
        assert p["n"] == xa.size
        assert p["win_rate"] == pytest.approx(wins / xa.size, abs=1e-15)
        ci = stats.binomtest(wins, xa.size).proportion_ci(0.95, method="wilson")
        assert p["win_ci_low"] == pytest.approx(ci.low, abs=1e-9)
        assert p["win_ci_high"] == pytest.approx(ci.high, abs=1e-9)
        assert p["mean_diff"] == pytest.approx(np.mean(xa - xb), **close)
        assert p["median_diff"] == pytest.approx(np.median(xa - xb), **close)


def test_lin_stable_column_equals_models_linearise(reference: mc.MonteCarloResult) -> None:
    """lin_stable / lin_max_abs_pole of every row == models.linearize of that sample's loop.

    The loop is built as the run builds it (LQR designed on the nominal plant) and
    linearised at rest with the sample's parameter vector. Tolerance 1e-9 relative on the
    largest pole modulus (same Jacobians, evaluated by another entry point). Catches a
    column written for the wrong sample or controller, or the stability verdict inverted.
    """
    from suspension_study.models import linearize as lin

    df = reference.samples
    smp = draw_samples(default_scatter(NOMINAL), 6, "random", 3)
    checked = 0
    for c in registry.compared_names():
        loop = make_loop(c, NOMINAL)
        for i in range(smp.P.shape[0]):
            model = lin.linearise(loop, smp.P[i])
            rows = df[(df["controller"] == c) & (df["sample"] == i)]
            assert len(rows) == 3
            for _, r in rows.iterrows():
                assert bool(r["lin_stable"]) == model.is_stable, (c, i)
                assert r["lin_max_abs_pole"] == pytest.approx(model.max_abs_pole, rel=1e-9)
                checked += 1
    assert checked == 6 * len(registry.compared_names()) * 3


def test_scattered_road_is_synthesised_per_sample(tmp_path: Path) -> None:
    scatter = scatter_from_dict(
        {"base": "none", "road": {"classes": ["B", "D"],
                                  "speed": {"lower": 10.0, "upper": 30.0}}},
        NOMINAL,
    )  # fmt: skip
    spec = make_spec(n=4, scatter=scatter, controllers=("passive",), scenarios=("iso8608",))
    res = run(spec, tmp_path / "road")
    df = res.samples
    loop = make_loop("passive", NOMINAL)
    for i in (0, 3):
        row = df[df["sample"] == i].iloc[0]
        road = make_road(
            "iso8608", 1.0, 1e-3, road_class=row["road_class"], speed=float(row["road_speed"]),
            seed=1,
        )  # fmt: skip
        r = simulate(loop, road, NOMINAL, jit=False)
        ref = ride_metrics(r.t, r["zs"], r["zu"], r["zr"], r["zs_ddot"], r["force"],
                           NOMINAL.m_s, NOMINAL.m_u, NOMINAL.k_t)  # fmt: skip
        assert row["rms_body_acc"] == pytest.approx(ref["rms_body_acc"], rel=1e-12)


def test_a_registered_random_road_is_synthesised_per_sample(tmp_path: Path) -> None:
    """The road scatter draws every random road (``kind="random"``) that has the scattered
    settings per sample, not only the one named iso8608: a registered road with the
    ISO 8608 generator under another name gives, sample by sample, the metrics of the
    ISO 8608 road of the sample's class and speed (the same closed loop on the same
    profile: equal to rounding, rel 1e-12)."""
    iso = ROADS["iso8608"]
    before_roads, before_scenarios = dict(ROADS), dict(SCENARIOS)
    try:
        register_road("iso-twin", iso.generate, iso.defaults, "ISO 8608 twin", kind="random")
        register_scenario("iso-twin", "iso-twin", {"road_class": "C", "speed": 20.0, "seed": 1})
        scatter = scatter_from_dict(
            {"base": "none", "road": {"classes": ["B", "D"],
                                      "speed": {"lower": 10.0, "upper": 30.0}}},
            NOMINAL,
        )  # fmt: skip
        spec = make_spec(n=4, scatter=scatter, controllers=("passive",), scenarios=("iso-twin",))
        df = run(spec, tmp_path / "twin").samples
    finally:
        ROADS.clear()
        ROADS.update(before_roads)
        SCENARIOS.clear()
        SCENARIOS.update(before_scenarios)
    loop = make_loop("passive", NOMINAL)
    assert df["road_class"].nunique() == 2  # both classes drawn: the roads differ
    for i in (0, 3):
        row = df[df["sample"] == i].iloc[0]
        road = make_road(
            "iso8608", 1.0, 1e-3, road_class=row["road_class"], speed=float(row["road_speed"]),
            seed=1,
        )  # fmt: skip
        r = simulate(loop, road, NOMINAL, jit=False)
        ref = ride_metrics(r.t, r["zs"], r["zu"], r["zr"], r["zs_ddot"], r["force"],
                           NOMINAL.m_s, NOMINAL.m_u, NOMINAL.k_t)  # fmt: skip
        assert row["rms_body_acc"] == pytest.approx(ref["rms_body_acc"], rel=1e-12)


def test_statistics_helpers() -> None:
    p, lo, hi = mc.wilson(0, 10)
    assert p == 0 and lo == 0 and 0.2 < hi < 0.35  # Wilson 95 %: [0, 0.278]
    assert mc.wilson(5, 10)[1] == pytest.approx(0.2366, abs=1e-4)
    m, lo, hi = mc.mean_ci(np.array([1.0, 2.0, 3.0, 4.0]))
    assert m == 2.5 and hi - m == pytest.approx(3.182446 * np.std([1, 2, 3, 4], ddof=1) / 2)
    d = np.random.default_rng(0).normal(1.0, 1.0, 400)
    a = mc.bootstrap_mean_ci(d, np.random.default_rng(5))
    b = mc.bootstrap_mean_ci(d, np.random.default_rng(5))
    assert a == b and a[0] < np.mean(d) < a[1]
    assert mc.convergence_steps(500) == [10, 20, 50, 100, 200, 500]
    assert mc.convergence_steps(7) == [7]


def test_progress_line() -> None:
    import io

    buf = io.StringIO()
    bar = mc.Progress(100, 20, stream=buf)
    bar.update(30)
    text = buf.getvalue()
    assert "50/100 samples" in text and "samples/s" in text and "left" in text


# --------------------------------------------------------------------------- resume


def test_existing_run_needs_resume(reference, capsys) -> None:
    argv = ["montecarlo", "--n", "6", "--seed", "3", "--chunk-size", "2", "--workers", "1",
            "--out", str(reference.out), *FAST]  # fmt: skip
    code, _, err = cli(argv, capsys)
    assert code == 2 and "--resume" in err and err.count("\n") == 1


def test_resume_refuses_different_arguments(reference, capsys) -> None:
    argv = ["montecarlo", "--n", "6", "--seed", "4", "--chunk-size", "2", "--workers", "1",
            "--out", str(reference.out), "--resume", "--controllers", "passive,lqr",
            *FAST]  # fmt: skip
    code, _, err = cli(argv, capsys)
    assert code == 2 and err.count("\n") == 1
    assert "seed (stored 3, given 4)" in err and "controllers" in err


def test_resume_of_a_finished_run_recomputes_nothing(reference, tmp_path: Path) -> None:
    res = run(make_spec(), reference.out, resume=True)
    assert res.chunks_resumed == res.chunks_total
    pd.testing.assert_frame_equal(reference.samples, res.samples, check_exact=True)


def test_kill_mid_way_then_resume_gives_the_uninterrupted_run(tmp_path: Path, capsys) -> None:
    out = tmp_path / "killed"
    args = ["montecarlo", "--n", "64", "--seed", "11", "--chunk-size", "4", "--workers", "1",
            "--controllers", "passive,skyhook,af-afc", *FAST]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "suspension_study", *args, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    chunks = out / "chunks"
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:
            if chunks.is_dir() and len(list(chunks.glob("chunk-*.parquet"))) >= 3:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    done = len(list(chunks.glob("chunk-*.parquet")))
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    assert 3 <= done < 16
    assert not (out / "samples.parquet").exists()

    code, _, _ = cli([*args, "--out", str(out), "--resume"], capsys)
    assert code == 0
    code, _, _ = cli([*args, "--out", str(tmp_path / "whole")], capsys)
    assert code == 0
    resumed = pd.read_parquet(out / "samples.parquet")
    whole = pd.read_parquet(tmp_path / "whole" / "samples.parquet")
    assert len(resumed) == 64 * 3 * 3
    assert resumed["sample"].nunique() == 64
    assert not resumed.duplicated(["sample", "controller", "scenario"]).any()
    pd.testing.assert_frame_equal(resumed, whole, check_exact=True)
    import json

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["chunks"]["resumed"] == done


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["--n", "0"], "n: must be an integer >= 1"),
        (["--n", "-3"], "n: must be an integer >= 1"),
        (["--n", "6", "--sampler", "sobol"], "power of two"),
        (["--n", "4", "--controllers", "passive,foo"], "controllers: unknown controller 'foo'"),
        (["--n", "4", "--scenarios", "kerb"], "scenarios: unknown scenario 'kerb'"),
        (["--n", "4", "--scheduler", "tcp://127.0.0.1:1"], "scheduler: cannot reach tcp://127"),
        (["--n", "4", "--scheduler", "nohost.invalid:8786"], "scheduler: cannot reach tcp://"),
        (["--n", "4", "--scatter", "missing.toml"], "scatter: file not found"),
        (["--n", "4", "--resume"], "resume: no run to resume"),
    ],
)
def test_bad_input_exits_2_with_one_line(extra, expected, tmp_path: Path, capsys) -> None:
    argv = ["montecarlo", *extra, "--out", str(tmp_path / "o"), *FAST]
    t0 = time.monotonic()
    code, _, err = cli(argv, capsys)
    assert code == 2
    assert expected in err, err
    assert err.count("\n") == 1, err
    assert time.monotonic() - t0 < 15  # fails fast (no evaluation, no long connect timeout)


@pytest.mark.parametrize(
    ("toml", "expected"),
    [
        ("[params.m_x]\nrel = 0.1\n", "scatter.params.m_x: unknown plant parameter"),
        ("[params.k_s]\nlower = 1.0\nupper = 2.0\n", "exclude the nominal value 16812"),
        ('[params.k_s]\ndist = "normal"\nstd = 0.0\n', "k_s.std: width must be > 0"),
        ("[params.k_s]\nlower = 17000.0\nupper = 16000.0\n", "k_s.upper: width must be > 0"),
    ],
)
def test_bad_scatter_file_exits_2(toml: str, expected: str, tmp_path: Path, capsys) -> None:
    f = tmp_path / "scatter.toml"
    f.write_text(toml)
    argv = ["montecarlo", "--n", "4", "--scatter", str(f), "--out", str(tmp_path / "o"), *FAST]
    code, _, err = cli(argv, capsys)
    assert code == 2 and expected in err and err.count("\n") == 1, err


def test_cli_run_prints_the_summary_table(tmp_path: Path, capsys) -> None:
    argv = ["montecarlo", "--n", "4", "--controllers", "lqr,af-afc", "--scenarios", "step",
            "--workers", "1", "--out", str(tmp_path / "o"), *FAST]  # fmt: skip
    code, out, _ = cli(argv, capsys)
    assert code == 0
    assert "scenario step" in out and "af-afc vs lqr" in out and "P(lift-off)" in out


# --------------------------------------------------------------------------- Dask


def test_local_cluster_equals_local_run(reference, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        res = run(make_spec(), tmp_path / "dask", scheduler=cluster.scheduler_address)
    pd.testing.assert_frame_equal(reference.samples, res.samples, check_exact=True)
    assert res.summary == reference.summary


# --------------------------------------------------------------------------- slow tier


@pytest.mark.slow
def test_ctrl_c_then_resume(tmp_path: Path, capsys) -> None:
    out = tmp_path / "int"
    args = ["montecarlo", "--n", "200", "--seed", "2", "--chunk-size", "4", "--workers", "2",
            "--controllers", "passive,af-afc", *FAST]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "suspension_study", *args, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    chunks = out / "chunks"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if chunks.is_dir() and len(list(chunks.glob("chunk-*.parquet"))) >= 4:
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"--resume" in err
    code, _, _ = cli([*args, "--out", str(out), "--resume"], capsys)
    assert code == 0
    df = pd.read_parquet(out / "samples.parquet")
    assert df["sample"].nunique() == 200 and len(df) == 200 * 2 * 3


@pytest.mark.slow
def test_jit_run_equals_simulate(tmp_path: Path) -> None:
    """A JIT-compiled Monte Carlo run == study simulate (virtual machine) per sample.

    Four samples, every compared controller, three scenarios, 2 s: every metric of every row against
    models.simulator.simulate of the same loop, road and sampled parameter vector, with
    CasADi's virtual machine. Tolerance 1e-9 relative (C compiler -O vs the VM: rounding
    only). Catches a JIT rollout fed the wrong sample, gains or road: the scatter moves the
    parameters by 10-20 %, hence the metrics by far more than 1e-9.
    """
    from suspension_study.study.runs import metrics_of

    spec = make_spec(n=4, jit=True, controllers=registry.compared_names(), duration=2.0)
    res = run(spec, tmp_path / "j")
    df = res.samples
    assert len(df) == 4 * len(registry.compared_names()) * 3
    assert (df["status"] != "failed").all()
    smp = draw_samples(spec.scatter, 4, "random", spec.seed)
    for s in DEFAULT_SCENARIOS:
        sc = SCENARIOS[s]
        road = make_road(sc.road, 2.0, 1e-3, **sc.settings)
        for c in registry.compared_names():
            loop = make_loop(c, NOMINAL)
            for i in range(4):
                params = params_from_vector(smp.P[i])
                sim = simulate(loop, road, params, jit=False)
                want = metrics_of(sim, params)
                row = df[(df["controller"] == c) & (df["scenario"] == s) & (df["sample"] == i)]
                for k, v in want.items():
                    assert row[k].iloc[0] == pytest.approx(v, rel=1e-9, abs=1e-15), (c, s, i, k)
