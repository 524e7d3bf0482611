"""Monte Carlo statistics as named functions: intervals, summaries, convergence, sensitivity."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from suspension_study.models import registry
from suspension_study.models.roads import ISO8608_CLASSES
from suspension_study.study.montecarlo.sampling import (
    ExceedanceLimits,
    SampleSet,
    salib_problem,
)
from suspension_study.study.montecarlo.spec import (
    CONFIDENCE,
    CONVERGENCE_METRICS,
    CONVERGENCE_STEPS,
    METRIC_NAMES,
    N_BOOTSTRAP,
    PAIRWISE_METRICS,
    STATUSES,
    UNITS,
    MonteCarloSpec,
    _jsonable,
)


def mean_ci(x: np.ndarray, level: float = CONFIDENCE) -> tuple[float, float, float]:
    """Mean and Student-t confidence interval (NaN interval for fewer than 2 values)."""
    from scipy import stats  # here: scipy.stats takes most of a second to import

    x = np.asarray(x, dtype=float)
    n = x.size
    if n == 0:
        return math.nan, math.nan, math.nan
    m = float(np.mean(x))
    if n < 2:
        return m, math.nan, math.nan
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * np.std(x, ddof=1) / math.sqrt(n))
    return m, m - half, m + half


def wilson(k: int, n: int, level: float = CONFIDENCE) -> tuple[float, float, float]:
    """Proportion ``k/n`` with its Wilson score interval (NaN for n = 0)."""
    from scipy import stats  # here: scipy.stats takes most of a second to import

    if n == 0:
        return math.nan, math.nan, math.nan
    z = float(stats.norm.ppf(0.5 + level / 2))
    p = k / n
    den = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return p, lo, hi


def bootstrap_mean_ci(
    d: np.ndarray, rng: np.random.Generator, n_boot: int = N_BOOTSTRAP, level: float = CONFIDENCE
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean of ``d`` (resamples in blocks)."""
    d = np.asarray(d, dtype=float)
    n = d.size
    if n < 2:
        return math.nan, math.nan
    block = max(1, min(n_boot, 20_000_000 // n))
    means = []
    done = 0
    while done < n_boot:
        b = min(block, n_boot - done)
        means.append(d[rng.integers(0, n, size=(b, n))].mean(axis=1))
        done += b
    allm = np.concatenate(means)
    lo, hi = np.quantile(allm, [0.5 - level / 2, 0.5 + level / 2])
    return float(lo), float(hi)


def _describe(x: np.ndarray) -> dict[str, float]:
    x = x[np.isfinite(x)]
    m, lo, hi = mean_ci(x)
    if x.size == 0:
        q = [math.nan] * 3
        mx = sd = math.nan
    else:
        q = [float(v) for v in np.percentile(x, [5, 50, 95])]
        mx = float(np.max(x))
        sd = float(np.std(x, ddof=1)) if x.size > 1 else math.nan
    return {
        "n": int(x.size),
        "mean": m,
        "mean_ci_low": lo,
        "mean_ci_high": hi,
        "std": sd,
        "p5": q[0],
        "p50": q[1],
        "p95": q[2],
        "max": mx,
    }


def _exceedances(g: pd.DataFrame, limits: ExceedanceLimits) -> dict[str, dict[str, Any]]:
    out = {}
    for name, metric, limit, op in (
        ("travel", "peak_susp_defl", limits.travel, ">"),
        ("tyre_lift_off", "lift_off_ratio", limits.tyre_load_ratio, ">="),
        ("road_holding", "rms_dyn_tyre_load_ratio", limits.road_holding, ">"),
        ("force", "peak_force", limits.force, ">"),
    ):
        v = g[metric].to_numpy(dtype=float)
        with np.errstate(invalid="ignore"):
            hit = (v > limit) if op == ">" else (v >= limit)
        hit = hit | ~np.isfinite(v)  # diverged / failed rows count as exceeding
        k, n = int(hit.sum()), int(v.size)
        p, lo, hi = wilson(k, n)
        out[name] = {
            "metric": metric,
            "condition": f"{metric} {op} {limit:g} {UNITS[metric]}".rstrip(),
            "limit": limit,
            "unit": UNITS[metric],
            "k": k,
            "n": n,
            "p": p,
            "ci_low": lo,
            "ci_high": hi,
        }
    return out


def summarise(
    data: pd.DataFrame, limits: ExceedanceLimits, seed: int, spec: MonteCarloSpec | None = None
) -> dict[str, Any]:
    """Statistics per controller and scenario, exceedances and pairwise comparisons.

    See the module docstring for the definitions. Returns the ``summary.json`` content
    (``convergence`` is added by the caller).
    """
    controllers = list(dict.fromkeys(data["controller"]))
    scenarios = list(dict.fromkeys(data["scenario"]))
    groups: dict[str, dict[str, Any]] = {}
    for c in controllers:
        groups[c] = {}
        for s in scenarios:
            g = data[(data["controller"] == c) & (data["scenario"] == s)]
            counts = {st: int((g["status"] == st).sum()) for st in STATUSES}
            p, lo, hi = wilson(counts["diverged"] + counts["failed"], len(g))
            groups[c][s] = {
                "n": len(g),
                "status": counts,
                "p_diverged_or_failed": {"p": p, "ci_low": lo, "ci_high": hi},
                "metrics": {
                    m: {"unit": UNITS[m], **_describe(g[m].to_numpy(dtype=float))}
                    for m in METRIC_NAMES
                },
                "exceedance": _exceedances(g, limits),
            }
    pairwise = []
    for i, (a, b) in enumerate(registry.monte_carlo_pairs()):
        if a not in controllers or b not in controllers:
            continue
        for j, s in enumerate(scenarios):
            ga = data[(data["controller"] == a) & (data["scenario"] == s)].set_index("sample")
            gb = data[(data["controller"] == b) & (data["scenario"] == s)].set_index("sample")
            for k, m in enumerate(PAIRWISE_METRICS):
                va = ga[m]
                vb = gb[m].reindex(va.index)
                ok = np.isfinite(va.to_numpy(dtype=float)) & np.isfinite(vb.to_numpy(dtype=float))
                xa, xb = va.to_numpy(dtype=float)[ok], vb.to_numpy(dtype=float)[ok]
                d = xa - xb
                wins = int(np.sum(xa < xb))
                w, wlo, whi = wilson(wins, int(d.size))
                rng = np.random.default_rng([seed, i, j, k])
                dlo, dhi = bootstrap_mean_ci(d, rng)
                pairwise.append(
                    {
                        "scenario": s,
                        "controller": a,
                        "reference": b,
                        "metric": m,
                        "unit": UNITS[m],
                        "n": int(d.size),
                        "win_rate": w,
                        "win_ci_low": wlo,
                        "win_ci_high": whi,
                        "mean_diff": float(np.mean(d)) if d.size else math.nan,
                        "diff_ci_low": dlo,
                        "diff_ci_high": dhi,
                        "median_diff": float(np.median(d)) if d.size else math.nan,
                    }
                )
    out: dict[str, Any] = {
        "n_points": int(data["sample"].nunique()),
        "confidence": CONFIDENCE,
        "limits": limits.describe(),
        "definitions": {
            "mean_ci": "Student-t interval over rows with finite values",
            "percentiles": "numpy linear interpolation over rows with finite values",
            "exceedance": "Wilson interval over all rows; diverged/failed rows count as exceeding",
            "win_rate": "fraction of samples where controller < reference (Wilson interval)",
            "mean_diff": f"controller - reference, percentile bootstrap ({N_BOOTSTRAP} resamples)",
        },
        "groups": groups,
        "pairwise": pairwise,
    }
    if spec is not None:
        out["run"] = {
            "n": spec.n,
            "sampler": spec.sampler,
            "seed": spec.seed,
            "duration_s": spec.duration,
            "params": spec.settings.params.name,
        }
    return _jsonable(out)


def summary_rows(summary: dict[str, Any]) -> pd.DataFrame:
    """``summary.csv``: one row per statistic group (kind = status, metric, exceedance,
    pairwise), long format."""
    rows = []
    for c, per in summary["groups"].items():
        for s, g in per.items():
            rows.extend(_group_rows(c, s, g))
    for p in summary["pairwise"]:
        rows.extend(_pairwise_rows(p))
    cols = [
        "kind",
        "controller",
        "scenario",
        "reference",
        "quantity",
        "unit",
        "n",
        "mean",
        "ci_low",
        "ci_high",
        "std",
        "p5",
        "p50",
        "p95",
        "max",
        *(f"n_{s}" for s in STATUSES),
    ]
    return pd.DataFrame(rows).reindex(columns=cols)


def _group_rows(c: str, s: str, g: dict[str, Any]) -> list[dict[str, Any]]:
    """The rows of one controller on one scenario: its status, each metric's statistics and
    each exceedance probability."""
    pd_ = g["p_diverged_or_failed"]
    rows = [
        {
            "kind": "status",
            "controller": c,
            "scenario": s,
            "quantity": "diverged_or_failed",
            "n": g["n"],
            "mean": pd_["p"],
            "ci_low": pd_["ci_low"],
            "ci_high": pd_["ci_high"],
            **{f"n_{k}": v for k, v in g["status"].items()},
        }
    ]
    for m, d in g["metrics"].items():
        rows.append(
            {
                "kind": "metric",
                "controller": c,
                "scenario": s,
                "quantity": m,
                "unit": d["unit"],
                "n": d["n"],
                "mean": d["mean"],
                "ci_low": d["mean_ci_low"],
                "ci_high": d["mean_ci_high"],
                "std": d["std"],
                "p5": d["p5"],
                "p50": d["p50"],
                "p95": d["p95"],
                "max": d["max"],
            }
        )
    for name, e in g["exceedance"].items():
        rows.append(
            {
                "kind": "exceedance",
                "controller": c,
                "scenario": s,
                "quantity": f"{name}: {e['condition']}",
                "unit": "1",
                "n": e["n"],
                "mean": e["p"],
                "ci_low": e["ci_low"],
                "ci_high": e["ci_high"],
            }
        )
    return rows


def _pairwise_rows(p: dict[str, Any]) -> list[dict[str, Any]]:
    """The win rate and the paired difference of one pairwise comparison."""
    base = {
        "controller": p["controller"],
        "scenario": p["scenario"],
        "reference": p["reference"],
        "n": p["n"],
    }
    return [
        {
            "kind": "pairwise",
            **base,
            "quantity": f"{p['metric']} win rate",
            "unit": "1",
            "mean": p["win_rate"],
            "ci_low": p["win_ci_low"],
            "ci_high": p["win_ci_high"],
        },
        {
            "kind": "pairwise",
            **base,
            "quantity": f"{p['metric']} paired difference",
            "unit": p["unit"],
            "mean": p["mean_diff"],
            "ci_low": p["diff_ci_low"],
            "ci_high": p["diff_ci_high"],
            "p50": p["median_diff"],
        },
    ]


def convergence_steps(n_points: int) -> list[int]:
    """Sample counts 10, 20, 50, 100, 200, 500, ... below ``n_points``, then ``n_points``."""
    steps: list[int] = []
    scale = 1
    while True:
        for base in CONVERGENCE_STEPS:
            k = base * scale
            if k >= n_points:
                return [*steps, n_points]
            steps.append(k)
        scale *= 10


def convergence_table(data: pd.DataFrame) -> pd.DataFrame:
    """Mean (with CI half-width) and P95 of the first k samples, k = 10, 20, 50, ..., n."""
    n_points = int(data["sample"].max()) + 1
    rows = []
    for (c, s), g in data.groupby(["controller", "scenario"], sort=False):
        g = g.sort_values("sample")
        for m in CONVERGENCE_METRICS:
            v = g[m].to_numpy(dtype=float)
            for k in convergence_steps(n_points):
                x = v[:k]
                x = x[np.isfinite(x)]
                mean, lo, hi = mean_ci(x)
                rows.append(
                    {
                        "controller": c,
                        "scenario": s,
                        "metric": m,
                        "unit": UNITS[m],
                        "n": k,
                        "n_finite": int(x.size),
                        "mean": mean,
                        "mean_ci_half": (hi - lo) / 2 if math.isfinite(lo) else math.nan,
                        "p95": float(np.percentile(x, 95)) if x.size else math.nan,
                    }
                )
    return pd.DataFrame(rows)


def _numeric_design(data: pd.DataFrame, names: tuple[str, ...]) -> np.ndarray:
    cols = []
    for name in names:
        if name == "road_class":
            # ordinal: log2 of the class value Gd(n0) (A -> 4, B -> 6, ...)
            cols.append(np.log2([ISO8608_CLASSES[c] * 1e6 for c in data[name]]))
        else:
            cols.append(data[name].to_numpy(dtype=float))
    return np.column_stack(cols) if cols else np.zeros((len(data), 0))


def _spearman(
    X: np.ndarray, y: np.ndarray, rx: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Spearman rho and two-sided p-value of ``y`` against each column of ``X``.

    ``rx``: the column ranks of ``X`` (``scipy.stats.rankdata(X, axis=0)``) if known. rho is
    the Pearson correlation of the ranks (columns without spread give NaN), all columns at
    once; the p-value is that of ``scipy.stats.spearmanr`` (t distribution, n - 2).
    """
    from scipy import stats  # here: scipy.stats takes most of a second to import

    n, d = X.shape
    if n < 3 or np.ptp(y) == 0:
        return np.full(d, np.nan), np.full(d, np.nan)
    ry = stats.rankdata(y)
    rx = stats.rankdata(X, axis=0) if rx is None else rx
    xc = rx - rx.mean(axis=0)
    yc = ry - ry.mean()
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = (xc * yc[:, None]).sum(axis=0) / np.sqrt((xc**2).sum(axis=0) * (yc**2).sum())
        rho = np.where(np.ptp(X, axis=0) > 0, np.clip(rho, -1.0, 1.0), np.nan)
        t = rho * np.sqrt((n - 2) / np.maximum(1 - rho**2, 1e-300))
    p = 2 * stats.t.sf(np.abs(t), n - 2)
    return rho, p


def sensitivity_table(data: pd.DataFrame, samples: SampleSet, spec: MonteCarloSpec) -> pd.DataFrame:
    """Which sampled quantity drives each metric, per controller and scenario.

    Spearman rank correlations (rho, p-value) over the rows with a finite metric for every
    sampler; with the ``saltelli`` sampler also SALib's first-order and total Sobol indices
    (``S1``, ``ST`` with 95 % bootstrap half-widths), when no row of that group diverged.
    """
    from scipy import stats  # here: scipy.stats takes most of a second to import

    names = samples.names
    rows = []
    problem = salib_problem(names)
    for (c, s), g in data.groupby(["controller", "scenario"], sort=False):
        g = g.sort_values("sample")
        X = _numeric_design(g, names)
        rx = stats.rankdata(X, axis=0) if len(X) else None  # ranks for all-finite metrics
        for m in METRIC_NAMES:
            y = g[m].to_numpy(dtype=float)
            ok = np.isfinite(y)
            rho, pval = _spearman(X[ok], y[ok], rx if ok.all() else None)
            s1 = s1c = st = stc = np.full(len(names), np.nan)
            if spec.sampler == "saltelli" and ok.all() and np.ptp(y) > 0:
                from SALib.analyze import sobol as salib_sobol

                # SALib treats seed 0 as "no seed" (non-reproducible intervals): seed + 1
                res = salib_sobol.analyze(
                    problem,
                    y,
                    calc_second_order=False,
                    num_resamples=100,
                    conf_level=CONFIDENCE,
                    seed=spec.seed + 1,
                )
                s1, s1c, st, stc = res["S1"], res["S1_conf"], res["ST"], res["ST_conf"]
            for j, name in enumerate(names):
                rows.append(
                    {
                        "controller": c,
                        "scenario": s,
                        "metric": m,
                        "parameter": name,
                        "n": int(ok.sum()),
                        "spearman_rho": rho[j],
                        "spearman_p": pval[j],
                        "S1": float(s1[j]),
                        "S1_conf": float(s1c[j]),
                        "ST": float(st[j]),
                        "ST_conf": float(stc[j]),
                    }
                )
    return pd.DataFrame(rows)
