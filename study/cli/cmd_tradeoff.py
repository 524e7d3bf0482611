"""``study tradeoff``: comfort fronts against rattle-space use and road holding, per controller.

A thin shell over :func:`suspension_study.api.tradeoff` (:mod:`study.tradeoff`): options to a
:class:`study.tradeoff.TradeoffSpec`, the run, then the figure and the terminal table.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import pandas as pd

from suspension_study import api
from suspension_study.models import registry
from suspension_study.reports.figures import save
from suspension_study.reports.tradeoff_figures import ablation_figure, fronts_figure
from suspension_study.study.cli.common import (
    bounded_int,
    out_options,
    positive_float,
    settings_from_args,
)
from suspension_study.study.errors import UserError
from suspension_study.study.infra.output import versions, write_json
from suspension_study.study.infra.tables import format_table
from suspension_study.study.runs import RunSettings
from suspension_study.study.tradeoff import COMFORT_METRICS, FRONTS, TradeoffSpec


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "tradeoff",
        parents=parents,
        help="comfort fronts against rattle-space use and road holding, every controller",
        description="For every tunable controller, trace the best comfort (ISO 2631 a_w on "
        "the ISO 8608 class C road at 20 m/s) against a bound on the rattle-space use and "
        "against a bound on the RMS dynamic tyre load, by epsilon constraints under the "
        "default physical limits (bump stops on the kerb and the bump, road holding, force, "
        "pressure, margins at 16 scattered plants), each point warm-started from its "
        "neighbour. Writes fronts.parquet (documented columns, SI units), fronts.json, "
        "fronts.png, ablation.csv and ablation.png (the AFC-weight ablation), "
        "intervals.csv (Monte Carlo intervals at some points), points/ (one file per "
        "finished point; --resume finishes a run) and manifest.json.",
    )
    p.add_argument(
        "--controllers",
        default=",".join(registry.tunable_names()),
        metavar="LIST",
        help=f"comma-separated tunable controllers (default {','.join(registry.tunable_names())})",
    )
    p.add_argument(
        "--fronts",
        default=",".join(FRONTS),
        metavar="LIST",
        help=f"comma-separated fronts: {', '.join(FRONTS)} (default both)",
    )
    p.add_argument(
        "--points",
        type=bounded_int(2, 100),
        default=8,
        metavar="N",
        help="points per front (default 8)",
    )
    p.add_argument(
        "--cost",
        choices=tuple(COMFORT_METRICS),
        default="iso2631_awk",
        help="comfort on the random road: ISO 2631 a_w (default) or unweighted RMS",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        default=5.0,
        metavar="S",
        help="length of each scenario, s (default 5)",
    )
    p.add_argument(
        "--max-iter",
        type=bounded_int(1, 100_000),
        default=60,
        metavar="N",
        help="Ipopt iterations per point (default 60)",
    )
    p.add_argument(
        "--margin-plants",
        type=bounded_int(0, 1000),
        default=16,
        metavar="M",
        help="scattered plants at which the margins hold at every point (default 16)",
    )
    p.add_argument(
        "--workers",
        type=bounded_int(1, 256),
        default=None,
        metavar="W",
        help="local worker processes (default: the number of CPUs, at most 2)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the points on a Dask cluster (tcp://host:8786) instead of local workers",
    )
    p.add_argument(
        "--afc-weights",
        default="0,0.25,0.5,0.75,1",
        metavar="LIST",
        help="AFC weights H of the ablation: AF-AFC with H fixed at each, the other gains "
        "tuned, judged also on m_s = 250 and 350 kg (default 0,0.25,0.5,0.75,1; '' for none)",
    )
    p.add_argument(
        "--mc-samples",
        type=bounded_int(0, 100_000),
        default=64,
        metavar="N",
        help="scattered plants of the Monte Carlo intervals at the anchors and three points "
        "of each front (default 64; 0: none)",
    )
    p.add_argument(
        "--resume", action="store_true", help="finish the run stored in --out (same arguments)"
    )
    out_options(p)
    p.set_defaults(func=run)


def _names(text: str, option: str) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    if not names:
        raise UserError(f"{option}: give at least one name")
    return names


def _weights(text: str) -> tuple[float, ...]:
    out = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            out.append(float(part))
        except ValueError:
            raise UserError(f"afc-weights: {part!r} is not a number") from None
    if len(set(out)) != len(out):
        raise UserError("afc-weights: give each weight once")
    return tuple(out)


def run(args: argparse.Namespace) -> int:
    started = time.time()
    settings = settings_from_args(args)
    spec = TradeoffSpec(
        settings=settings,
        controllers=_names(args.controllers, "controllers"),
        fronts=_names(args.fronts, "fronts"),
        points=args.points,
        cost=args.cost,
        duration=args.duration,
        margin_plants=args.margin_plants,
        max_iter=args.max_iter,
        ablation=_weights(args.afc_weights),
        mc_samples=args.mc_samples,
    )
    out = Path(args.out)
    workers = args.workers or min(2, os.cpu_count() or 1)
    print(
        f"tradeoff: {len(spec.controllers)} controllers x {len(spec.fronts)} fronts x "
        f"{spec.points} points ({spec.cost} on {spec.scenario}), "
        + (f"on {args.scheduler}" if args.scheduler else f"{workers} worker(s)"),
        flush=True,
    )
    result = api.tradeoff(
        spec,
        out,
        workers=workers,
        scheduler=args.scheduler,
        resume=args.resume,
        log=print,
        force=args.force,
    )
    df = api.write_tradeoff(result, out)
    ablation = result.ablation()
    _figures(df, ablation, spec, out)
    _manifest(args, settings, started, out)
    print(_fronts_table(df, spec))
    if not ablation.empty:
        print("\nAFC-weight ablation (AF-AFC, H fixed, the other gains tuned at the nominal plant)")
        print(_ablation_table(ablation, spec))
    bad = df[df["status"].isin(("failed",))]
    print(f"wrote {args.out}/ ({len(df)} points, {result.wall_s:.0f} s)")
    return 1 if len(bad) else 0


def _figures(df: pd.DataFrame, ablation: pd.DataFrame, spec: TradeoffSpec, out: Path) -> None:
    """fronts.png and, with an ablation, ablation.png."""
    comfort = "ISO 2631 a_w [m/s²]" if spec.cost == "iso2631_awk" else "RMS body acc. [m/s²]"
    title = f"{spec.settings.params.name} parameters, ISO 8608 class C, {spec.duration:g} s"
    save(fronts_figure(df, comfort, title), out / "fronts.png")
    if not ablation.empty:
        save(ablation_figure(ablation, comfort), out / "ablation.png")


def _manifest(args: argparse.Namespace, settings: RunSettings, started: float, out: Path) -> None:
    """manifest.json: the command, its arguments, the settings, the files and versions."""
    arguments = {k: v for k, v in vars(args).items() if k != "func" and not k.startswith("_")}
    write_json(
        out / "manifest.json",
        {
            "command": "tradeoff",
            "argv": vars(args).get("_argv") or sys.argv,
            "arguments": arguments,
            "settings": settings.describe(),
            "files": [
                "fronts.parquet",
                "fronts.json",
                "fronts.png",
                "ablation.csv",
                "ablation.png",
                "intervals.csv",
                "points/",
                "run.json",
            ],
            "versions": versions(),
            "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
            "wall_s": round(time.time() - started, 3),
        },
    )


def _fronts_table(df: pd.DataFrame, spec: TradeoffSpec) -> str:
    """Every front point: status (dominated marked), comfort, rattle-space use, tyre load."""
    rows = []
    for _, r in df.iterrows():
        if r["front"] == "passive":
            continue
        eps = "" if math.isnan(r["epsilon"]) else f"{r['epsilon']:.4g}"
        rows.append(
            (
                r["controller"],
                r["front"],
                int(r["index"]),
                eps,
                r["status"] + (" (dominated)" if r["dominated"] else ""),
                f"{r['comfort']:.4g}",
                f"{r['rattle_space_use']:.4g}",
                f"{r['rms_dyn_tyre_load_ratio']:.4g}",
                r["verdict"],
            )
        )
    header = (
        "controller",
        "front",
        "point (index)",
        "epsilon [1]",
        "status",
        f"{spec.cost} [m/s^2]",
        "rattle-space use [1]",
        "RMS dyn. tyre load / static [1]",
        "margins",
    )
    return format_table(header, rows)


def _ablation_table(ablation: pd.DataFrame, spec: TradeoffSpec) -> str:
    """The AFC-weight ablation: per weight and plant, cost, comfort, limits met, margins."""
    rows = [
        (
            f"{r['H']:g}",
            r["plant"],
            f"{r['cost']:.4f}",
            f"{r['comfort']:.4g}",
            "yes" if r["feasible"] else f"no ({_first_names(r['violated'])})",
            r["verdict"],
        )
        for _, r in ablation.iterrows()
    ]
    header = (
        "H [1]",
        "plant",
        "cost [1, passive = 1]",
        f"{spec.cost} [m/s^2]",
        "meets the limits",
        "margins",
    )
    return format_table(header, rows)


def _first_names(violated: str, n: int = 3) -> str:
    """The first ``n`` of a comma-separated list of broken limits, the rest counted."""
    names = [v.strip() for v in str(violated or "").split(",") if v.strip()]
    if len(names) <= n:
        return ", ".join(names)
    return ", ".join(names[:n]) + f" and {len(names) - n} more"
