"""``study optimize``: tune controller gains with Ipopt through the symbolic closed loop."""

from __future__ import annotations

import argparse
import os
import shlex
from dataclasses import replace
from pathlib import Path
from typing import Any

from suspension_study import api
from suspension_study.models import registry
from suspension_study.optimizers.costs import COSTS, cost_names
from suspension_study.optimizers.problem import LIMIT_KINDS
from suspension_study.optimizers.result import TuningResult
from suspension_study.study.cli.common import (
    bounded_int,
    check_samples,
    out_options,
    positive_float,
    positive_int,
    seed_int,
    settings_from_args,
)
from suspension_study.study.errors import UserError
from suspension_study.study.infra.tables import format_table
from suspension_study.study.optimize_run import FAILED_FOLDER, OptimizeRun, OptimizeSpec
from suspension_study.study.tuning import (
    DEFAULT_MARGIN_PLANTS,
    SolverOptions,
    TuningConfig,
    describe_limits,
    load_tuning_config,
)

#: Largest scenario length (samples) a tuning problem is built for: the rollout is
#: differentiated, so memory grows with the samples times the state size (~17 min at 1 kHz).
MAX_TUNING_SAMPLES = 1_000_000


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "optimize",
        parents=parents,
        help="tune controller gains with Ipopt (exact gradients through the simulation)",
        description="Tune the gains of one or all controllers with Ipopt against the weighted "
        "mean RMS body acceleration relative to passive (1.0 = passive) over the scenarios "
        "(default: a 6 cm kerb, the paper's sine, ISO 8608 class C at 20 m/s; 5 s each; a "
        "1 - cos bump as a check), subject to the vehicle's limits (default --limits "
        "physical): peak suspension travel within the plant's rattle space on every "
        "scenario, RMS dynamic tyre load <= 1/3 of the static load and no tyre lift-off on "
        "the random road, |f_a| <= 2000 N, |p_L| <= P_s, and disk margins >= 0.3 and pole "
        f"damping >= 0.1 at the nominal plant and {DEFAULT_MARGIN_PLANTS} scattered ones. "
        "Writes gains.toml, result.json, history.csv, convergence.png, manifest.json. "
        "gains.toml keeps the sections of controllers not tuned now; a run that fails writes "
        "its record to --out/failed/ and leaves the rest unchanged.",
    )
    _problem_options(p)
    _limit_options(p)
    _run_options(p)
    out_options(p)
    p.set_defaults(func=run)


def _problem_options(p: argparse.ArgumentParser) -> None:
    """What is tuned: the controller, its gains, the config file and the cost."""
    p.add_argument(
        "--controller",
        default="af-afc",
        choices=(*registry.tunable_names(), "all"),
        help="controller to tune, or all (default af-afc; passive has nothing to tune)",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="tuning config TOML (bounds, start, tune, scenarios, duration, cost, "
        "limits); see study/tuning.py",
    )
    p.add_argument(
        "--tune",
        metavar="LIST",
        help="comma-separated gains to tune (default: the controller's tunable ones)",
    )
    p.add_argument(
        "--cost",
        choices=cost_names(),
        help="cost: RMS body acceleration (default) or ISO 2631 Wk-weighted RMS",
    )


def _limit_options(p: argparse.ArgumentParser) -> None:
    """The limits the tuned design must meet."""
    p.add_argument(
        "--limits",
        choices=tuple(LIMIT_KINDS),
        default=None,
        help="how the limits are posed: "
        + "; ".join(f"{k}: {v}" for k, v in LIMIT_KINDS.items())
        + " (default physical)",
    )
    p.add_argument(
        "--travel",
        type=positive_float,
        metavar="M",
        help="peak suspension travel limit in m on every scenario (default: the parameter "
        "set's rattle_space with --limits physical, passive's peak + --peak-allowance with "
        "passive-relative)",
    )
    p.add_argument(
        "--road-holding",
        type=positive_float,
        metavar="R",
        help="limit of the RMS dynamic tyre load over the static load on random roads "
        "(default 1/3: the 3-sigma rule for lift-off)",
    )
    p.add_argument(
        "--force-limit",
        type=positive_float,
        metavar="N",
        help="peak actuator force limit, N (default 2000)",
    )
    p.add_argument(
        "--max-mean-power",
        type=positive_float,
        metavar="W",
        help="limit of the mean hydraulic supply power P_s|Q_L| on every scenario, W "
        "(default: none)",
    )
    p.add_argument(
        "--peak-allowance",
        type=_margin_arg(1.0),
        metavar="F",
        help="--limits passive-relative: fraction by which peak travel and tyre lift-off may "
        "exceed passive's where they are referenced to passive (default 0.05: the active "
        "hardware with its controller off already exceeds passive's peaks, docs/MODEL.md)",
    )
    p.add_argument(
        "--disk-margin",
        type=_margin_arg(2.0),
        metavar="A",
        help="smallest disk margin (skew 0) of the force loop and of the outer loop, at the "
        "nominal plant and at every --robust plant (default 0.3; 0: no constraint)",
    )
    p.add_argument(
        "--min-damping",
        type=_margin_arg(1.0),
        metavar="Z",
        help="smallest damping ratio of the linearised closed-loop poles (default 0.1; "
        "0: no constraint)",
    )


def _run_options(p: argparse.ArgumentParser) -> None:
    """Scenario length, starts, Ipopt, robust and Pareto options, workers."""
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="length of each scenario, s (default 5)",
    )
    p.add_argument(
        "--starts",
        type=bounded_int(1, 10_000),
        default=1,
        metavar="N",
        help="multi-start: nominal gains plus N-1 random starts (default 1)",
    )
    p.add_argument(
        "--seed",
        type=seed_int,
        default=0,
        help="seed of the random starts (integer >= 0, default 0)",
    )
    p.add_argument(
        "--max-iter",
        type=bounded_int(1, 2**31 - 1, "Ipopt's iteration counter is a 32-bit integer"),
        default=60,
        metavar="N",
        help="Ipopt iterations per start (default 60)",
    )
    p.add_argument(
        "--max-time",
        type=positive_float,
        metavar="S",
        help="wall-time limit per start, s (default none)",
    )
    p.add_argument(
        "--method",
        choices=("ipopt", "powell"),
        default="ipopt",
        help="ipopt (default: exact gradients through the simulation) or powell "
        "(scipy, derivative-free, constraints as an exact penalty; often better on "
        "these piecewise-smooth costs, see benchmarks/bench_optimize.py)",
    )
    p.add_argument(
        "--hessian",
        choices=("limited-memory", "exact"),
        default="limited-memory",
        help="Ipopt Hessian: L-BFGS (default) or exact second derivatives",
    )
    p.add_argument(
        "--robust",
        type=positive_int,
        metavar="K",
        help="robust tuning: minimise the mean cost over K plant parameter sets drawn "
        "(Latin hypercube, --seed) from the Monte Carlo scatter, constraints on each; "
        "the nominal design is tuned too and both are reported side by side",
    )
    p.add_argument(
        "--margin-plants",
        type=bounded_int(0, 1000),
        default=DEFAULT_MARGIN_PLANTS,
        metavar="M",
        help="the disk-margin and damping constraints also hold at M plants drawn (Latin "
        "hypercube, --seed) from the scatter; cost and peaks at the nominal plant (cheap: no "
        f"simulation at those plants; default {DEFAULT_MARGIN_PLANTS}, as study run)",
    )
    p.add_argument(
        "--nominal-margins",
        action="store_true",
        help="quick tuning: the margins at the nominal plant only (--margin-plants 0); the "
        "tuned loops may then be fragile on scattered plants",
    )
    p.add_argument(
        "--scatter",
        metavar="FILE",
        help="scatter config TOML for --robust and --margin-plants (default: the Monte Carlo "
        "defaults)",
    )
    p.add_argument(
        "--pareto",
        type=positive_int,
        metavar="N",
        help="after tuning, sweep the travel limit from 1.0 to 0.5 times the limit in "
        "N steps with warm starts; writes pareto.csv and pareto.png",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        metavar="W",
        help="controllers tuned side by side in W processes (default: 2, or 1 on a one-core "
        "machine); the results do not depend on it",
    )
    p.add_argument("--quiet", action="store_true", help="no Ipopt iteration lines")


def _margin_arg(upper: float):
    """argparse type: a number in [0, upper) (0 switches the constraint off)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be a number in [0, {upper:g}), got {text!r}"
            ) from None
        if not 0 <= v < upper:
            raise argparse.ArgumentTypeError(f"must be in [0, {upper:g}), got {text}")
        return v

    return parse


def _config(args: argparse.Namespace) -> TuningConfig:
    cfg = load_tuning_config(args.config)
    changes: dict[str, Any] = {}
    if args.cost:
        changes["cost"] = args.cost
    if args.duration:
        changes["duration"] = args.duration
    lim = cfg.limits
    for opt, key in ((args.disk_margin, "disk_margin"), (args.min_damping, "min_damping")):
        if opt is not None:
            lim = replace(lim, **{key: None if opt == 0 else opt})
    if args.limits is not None:
        lim = replace(lim, kind=args.limits)
    if args.travel is not None:
        lim = replace(lim, travel=args.travel)
    if args.road_holding is not None:
        lim = replace(lim, road_holding=args.road_holding)
    if args.force_limit:
        lim = replace(lim, force=args.force_limit)
    if getattr(args, "peak_allowance", None) is not None:
        lim = replace(lim, peak_allowance=args.peak_allowance)
    if getattr(args, "max_mean_power", None):
        lim = replace(lim, mean_power=args.max_mean_power)
    changes["limits"] = lim
    return TuningConfig(**{**cfg.__dict__, **changes})


def solver_options(args: argparse.Namespace) -> SolverOptions:
    """The plain-data solver options of the parsed command line."""
    return SolverOptions(
        method=args.method,
        max_iter=args.max_iter,
        max_time=args.max_time,
        seed=args.seed,
        starts=args.starts,
        hessian=args.hessian,
        quiet=args.quiet,
        tune=tuple(t.strip() for t in args.tune.split(",")) if args.tune else None,
        robust=args.robust,
        scatter=args.scatter,
        pareto=args.pareto,
        margin_plants=0 if args.nominal_margins else args.margin_plants,
    )


def run(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    cfg = _config(args)
    check_samples(cfg.duration, args.dt, limit=MAX_TUNING_SAMPLES)
    names = list(registry.tunable_names()) if args.controller == "all" else [args.controller]
    if args.tune and len(names) > 1:
        raise UserError("tune: a gain list needs a single --controller")
    if args.method == "powell" and (args.robust or args.pareto or args.starts > 1):
        raise UserError("method: --robust, --pareto and --starts run Ipopt; use --method ipopt")
    argv = getattr(args, "_argv", None)
    spec = OptimizeSpec(
        names=tuple(names),
        settings=settings,
        config=cfg,
        options=solver_options(args),
        workers=args.workers if args.workers is not None else min(2, os.cpu_count() or 1),
        command=shlex.join(argv) if argv else None,
        force=args.force,
        arguments=vars(args),
    )

    def start() -> None:
        print(describe_limits(cfg, settings.params, spec.options.margin_plants), flush=True)

    run = api.optimize(spec, args.out, on_start=start, on_result=_print_result)
    print(f"\nsummary ({cost_sentence(cfg)})")
    print(summary_table(run.results, run.stability))
    for n in names:
        for line in _metric_lines(n, run.metrics[n]):
            print(f"   {line}")
    print("\noutcome (cost 1 = passive)")
    for n, r in run.results.items():
        print(f"   {n}: {r.outcome()}")
    return _final_words(run, args.out)


def _print_result(name: str, r: TuningResult, st: dict[str, Any]) -> None:
    """The line printed as a controller's tuning ends."""
    verdict = (
        ("ok" if r.converged else f"ok ({r.message})") if r.success else f"FAILED: {r.message}"
    )
    print(
        f"   {name}: {r.status}, {r.iterations} iterations, {r.wall_s:.1f} s, cost "
        f"{r.cost_initial:.4f} (start {'feasible' if r.feasible_initial else 'INFEASIBLE'})"
        f" -> {r.cost_final:.4f} (1 = passive"
        f"{'; worse than passive' if r.cost_final > 1 else ''}), {verdict}; "
        f"linearised loop at the nominal plant: {st.get('verdict_text')}",
        flush=True,
    )


def _metric_lines(name: str, metrics: dict[str, Any]) -> list[str]:
    """Per scenario: RMS body acceleration of passive, before and after, and the peaks."""
    lines = []
    for sname, m in metrics.items():
        if "error" in m:
            lines.append(f"{name} / {sname}: {m['error']}")
            continue
        lines.append(
            f"{name} / {sname}: rms_body_acc passive {m['passive']['rms_body_acc']:.3f}, "
            f"before {m['before']['rms_body_acc']:.3f}, after {m['after']['rms_body_acc']:.3f}"
            f" m/s^2; peak_susp_defl after {m['after']['peak_susp_defl']:.4f} m; "
            f"peak_force after {m['after']['peak_force']:.0f} N"
        )
    return lines


def _final_words(run: OptimizeRun, out: str) -> int:
    """What was and was not written to gains.toml; the exit code."""
    written = ", ".join(run.sections)
    if run.failed and not run.set_aside:
        print(
            f"not written to gains.toml (failed): {', '.join(run.failed)}; see result.json"
            + (f"; gains.toml holds {written}" if run.sections else "")
        )
        return 1
    if run.failed:
        print(
            f"not written to gains.toml (failed): {', '.join(run.failed)}; the earlier files of "
            f"{out}/ are unchanged; this run's record is in {Path(out) / FAILED_FOLDER}/"
            + (f" (with the tuned gains of {written} in its gains.toml)" if run.sections else "")
        )
        return 1
    if run.kept:
        print(f"gains.toml: kept the earlier sections {', '.join(run.kept)}")
    if run.dropped:
        print(
            f"gains.toml: --force replaced the file; dropped the sections {', '.join(run.dropped)} "
            "tuned for another parameter set or dt"
        )
    print(f"wrote {out}/ (gains.toml sections {written} written)")
    return 0


def cost_sentence(cfg: TuningConfig) -> str:
    """What the cost of a tuning is, in words (the summary table's heading)."""
    weights = [float(s.get("weight", 1.0)) for s in cfg.scenarios]
    names = [s["name"] for s, w in zip(cfg.scenarios, weights, strict=True) if w > 0]
    mean = "weighted mean" if len(set(w for w in weights if w > 0)) > 1 else "mean"
    return (
        f"cost = {mean} over {', '.join(names)} of the {COSTS[cfg.cost].description or cfg.cost} "
        "divided by passive's; "
        "1 = passive, lower is better"
    )


def summary_table(results: dict[str, TuningResult], stability: dict[str, dict]) -> str:
    """The end-of-run table: status, iterations, wall time, costs, success, margins."""
    rows = [
        (
            n,
            r.status,
            r.iterations,
            f"{r.wall_s:.1f}",
            r.cost_initial,
            r.cost_final,
            "yes" if r.success else "no",
            str(stability[n].get("verdict")),
        )
        for n, r in results.items()
    ]
    header = (
        "controller",
        "status",
        "iterations [1]",
        "wall time [s]",
        "cost at start [1]",
        "cost tuned [1]",
        "success",
        "margins",
    )
    return format_table(header, rows)
