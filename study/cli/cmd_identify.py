"""``study identify``: fit plant parameters to a measured record (open loop, Ipopt).

A thin shell over :func:`suspension_study.api.identify` (:mod:`study.identification`).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
import tomli_w

from suspension_study import api
from suspension_study.models.parameters import PARAM_NAMES, PARAM_UNITS
from suspension_study.optimizers.identify import (
    FIT_SIGNALS,
    IdentifyProblem,
    IdentifyResult,
    ParameterEstimate,
)
from suspension_study.reports.figures import save
from suspension_study.reports.identify_figures import fit_figure, residual_figure
from suspension_study.study.cli.common import (
    out_options,
    positive_float,
    positive_int,
    settings_from_args,
)
from suspension_study.study.errors import UserError
from suspension_study.study.identification import IdentifySpec, check_fit
from suspension_study.study.infra.output import OutputDir, write_json
from suspension_study.study.infra.tables import format_table

OUTPUT_FILES = (
    "params.toml",
    "identify.json",
    "fit.parquet",
    "fit.png",
    "residuals.png",
    "manifest.json",
)


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (0 <= v < 1):
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return v


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "identify",
        parents=parents,
        help="fit plant parameters to a measured record (valve current and road drive the "
        "plant open loop)",
        description="Fit plant parameters to a record (CSV or Parquet with the columns of "
        "'study simulate's timeseries, SI units, uniformly spaced time t). The recorded road "
        "zr and valve current i_v drive the plant open loop (--dt must equal the record's "
        "spacing); the chosen signals, each over "
        "its RMS, are fitted by Ipopt with multiple shooting and a Gauss-Newton Hessian. "
        "Writes params.toml (usable as --params by every command), identify.json (estimates, "
        "95 %% intervals, correlations, errors on the fitted and held-out parts), fit.parquet, "
        "fit.png, residuals.png and manifest.json into --out. See docs/IDENTIFY.md.",
    )
    p.add_argument("--data", required=True, metavar="FILE", help="record, .csv or .parquet")
    p.add_argument(
        "--fit",
        required=True,
        metavar="NAMES",
        help=f"comma-separated parameters to fit, from: {', '.join(PARAM_NAMES)}; the others "
        "keep their --params values, which are also the start",
    )
    p.add_argument(
        "--signals",
        metavar="NAMES",
        help=f"comma-separated signals to fit (default: every column among "
        f"{', '.join(FIT_SIGNALS)} in the record)",
    )
    p.add_argument(
        "--weight",
        action="append",
        default=[],
        metavar="SIGNAL=W",
        help="weight of a signal's normalised squared error (default 1; repeatable)",
    )
    p.add_argument(
        "--validation",
        type=_fraction,
        default=0.2,
        metavar="FRACTION",
        help="fraction of the record at its end held out for validation (default 0.2)",
    )
    p.add_argument(
        "--segment",
        type=positive_float,
        default=0.1,
        metavar="S",
        help="multiple-shooting segment length, s (default 0.1)",
    )
    p.add_argument(
        "--max-iter", type=positive_int, default=100, metavar="N", help="Ipopt iterations (100)"
    )
    p.add_argument("--max-time", type=positive_float, metavar="S", help="Ipopt wall-time limit, s")
    out_options(p)
    p.set_defaults(func=run)


def _names(text: str, option: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise UserError(f"{option}: give at least one name")
    return names


def _weights(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            w = float(value)
        except ValueError:
            w = math.nan
        if not sep or not name.strip() or not (math.isfinite(w) and w > 0):
            raise UserError(f"weight: expected SIGNAL=W with W > 0, got {item!r}")
        out[name.strip()] = w
    return out


def run(args: argparse.Namespace) -> int:
    fit = _names(args.fit, "fit")
    check_fit(fit)
    out_dir = OutputDir(args.out, command="identify", force=args.force)
    spec = IdentifySpec(
        data=args.data,
        fit=fit,
        signals=_names(args.signals, "signals") if args.signals else None,
        weights=_weights(args.weight),
        validation=args.validation,
        segment=args.segment,
        max_iter=args.max_iter,
        max_time=args.max_time,
    )
    settings = settings_from_args(args)
    posed = api.identification_problem(spec, settings=settings)
    problem, record = posed.problem, posed.problem.record
    for w in posed.flat:
        print(f"study identify: warning: {w}", file=sys.stderr, flush=True)
    with out_dir as out:
        print(
            f"identify {', '.join(fit)} from {args.data} ({record.t.size} samples, "
            f"{record.duration:g} s; signals {', '.join(problem.signals)})",
            flush=True,
        )
        res = api.identify(posed, spec, settings=settings, print_level=1).fitted
        out.path("params.toml").write_text(_params_toml(res, args))
        write_json(out.path("identify.json"), _summary(res, problem, args))
        res.timeseries.to_parquet(out.path("fit.parquet"), index=False)
        title = f"identify {', '.join(fit)} from {record.name}"
        save(fit_figure(res.timeseries, problem.signals, title), out.path("fit.png"))
        save(residual_figure(res.timeseries, problem.signals, title), out.path("residuals.png"))
        write_json(
            out.path("manifest.json"),
            out.manifest("identify", vars(args), settings=settings.describe()),
        )
    print(_table(res))
    for s in problem.signals:
        print(
            f"  {s:9s} NRMSE fit {res.nrmse_fit[s]:.4f}  validation "
            f"{res.nrmse_validation[s]:.4f}  (start {res.nrmse_start[s]:.4f})"
        )
    stages = " then ".join(res.stages)
    print(
        f"Ipopt {res.status}, {res.iterations} iterations ({stages} tyre), {res.wall_s:.1f} s; "
        f"min tyre contact force {res.min_contact_ratio:.3f} of static"
    )
    for w in res.warnings:
        print(f"study identify: warning: {w}", file=sys.stderr)
    print(f"wrote {args.out}/ ({', '.join(OUTPUT_FILES)})")
    return 0


def _table(res: IdentifyResult) -> str:
    rows = [
        [
            e.name,
            e.unit,
            f"{e.start:.5g}",
            f"{e.estimate:.5g}",
            f"[{e.ci95_low:.5g}, {e.ci95_high:.5g}]",
            _bound_note(e),
        ]
        for e in res.estimates
    ]
    header = ["parameter", "unit", "start", "estimate", "95 % interval", "search bound"]
    return format_table(header, rows)


def _bound_note(e: ParameterEstimate) -> str:
    """What a search bound does to a parameter's result, in a few words ('' when nothing)."""
    if e.at_bound:
        return "value is the bound"
    if e.ci95_truncated:
        return f"interval cut ({e.ci95_truncated})"
    return ""


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _summary(res: IdentifyResult, prob: IdentifyProblem, args: argparse.Namespace) -> dict:
    """identify.json (docs/IDENTIFY.md lists every key)."""
    rec = prob.record
    rms = {s: float(np.sqrt(np.mean(np.asarray(rec.signals[s]) ** 2))) for s in prob.signals}
    corr = [[_finite(v) for v in row] for row in res.correlation]
    n_val = rec.t.size - prob.n_fit
    return {
        "parameters": {
            e.name: {
                "unit": e.unit,
                "estimate": e.estimate,
                "ci95_low": _finite(e.ci95_low),
                "ci95_high": _finite(e.ci95_high),
                "std_log": _finite(e.std_log),
                "start": e.start,
                "lower": e.lower,
                "upper": e.upper,
                "at_bound": e.at_bound,
                "reported_as": e.reported_as,
                "ci95_truncated": e.ci95_truncated or None,
                "identifiable": e.identifiable,
            }
            for e in res.estimates
        },
        "correlation": {"names": [e.name for e in res.estimates], "matrix": corr},
        "signals": {
            s: {
                "weight": float(prob.weights.get(s, 1.0)),
                "rms": rms[s],
                "nrmse_fit": res.nrmse_fit[s],
                "nrmse_validation": _finite(res.nrmse_validation[s]),
                "nrmse_start": res.nrmse_start[s],
                "residual_lag1": res.residual_lag1[s],
            }
            for s in prob.signals
        },
        "solver": {
            "status": res.status,
            "success": res.success,
            "iterations": res.iterations,
            "wall_s": res.wall_s,
            "cost_initial": res.cost_initial,
            "cost_final": res.cost_final,
            "segments": res.segments,
            "segment_s": prob.segment,
            "hessian": "gauss-newton",
            "tyre": res.tyre,
            "stages": list(res.stages),
            "min_contact_ratio": _finite(res.min_contact_ratio),
        },
        "record": {
            "file": str(args.data),
            "samples": int(rec.t.size),
            "dt": rec.dt,
            "duration": rec.duration,
            "fit_samples": prob.n_fit,
            "validation_samples": int(n_val),
        },
        "initial_state": res.x0.tolist(),
        "warnings": list(res.warnings),
        "params": res.params.as_dict(),
    }


def _params_toml(res: IdentifyResult, args: argparse.Namespace) -> str:
    """A complete parameter file for ``--params`` (every value, fitted ones marked)."""
    values = res.params.as_dict()
    provenance = {k: str(v) for k, v in res.params.provenance.items() if k in PARAM_NAMES}
    for e in res.estimates:
        interval = f"[{e.ci95_low:.6g}, {e.ci95_high:.6g}] {PARAM_UNITS[e.name]}"
        if e.at_bound:
            what = (
                f"at the search bound {e.estimate:.6g} {PARAM_UNITS[e.name]}, a bound and not "
                f"an estimate (the record asks for a value past it); 95 % interval {interval} "
                "cut at the search bounds"
            )
        elif e.ci95_truncated:
            what = f"95 % interval {interval}, cut at the search bound ({e.ci95_truncated})"
        else:
            what = f"95 % interval {interval}"
        provenance[e.name] = f"study identify from {args.data}: {what}"
    head = (
        f"# Plant parameters identified by 'study identify' on "
        f"{time.strftime('%Y-%m-%d %H:%M:%S')} from {args.data}\n"
        f"# fitted: {', '.join(e.name for e in res.estimates)}; the others are the start "
        f"values ({args.params}). SI units. Use as: study run --params params.toml\n"
    )
    body = tomli_w.dumps({"base": "paper", "params": values, "provenance": provenance})
    return head + body
