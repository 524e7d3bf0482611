"""``study simulate``: one controller on one road (a thin shell over :func:`api.simulate`)."""

from __future__ import annotations

import argparse

from suspension_study import api
from suspension_study.models import registry
from suspension_study.reports.figures import response_figure, save
from suspension_study.study.cli.common import (
    out_options,
    road_from_args,
    road_options,
    run_title,
    settings_from_args,
)
from suspension_study.study.infra.output import OutputDir, write_json
from suspension_study.study.infra.tables import metrics_table


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "simulate",
        parents=parents,
        help="simulate one controller on one road",
        description="Simulate one controller on one road; write timeseries.parquet, "
        "metrics.json, manifest.json and response.png into --out.",
    )
    p.add_argument(
        "--controller",
        choices=registry.comparison_names(),
        default="passive",
        help=f"controller on the road (default passive): {', '.join(registry.comparison_names())}",
    )
    road_options(p)
    p.add_argument(
        "--states",
        action="store_true",
        help="also write every closed-loop state (controller learning states too) "
        "as columns 'state.<name>'",
    )
    out_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    road = road_from_args(args)
    with OutputDir(args.out, command="simulate", force=args.force) as out:
        sim = api.simulate(args.controller, road, settings=settings)
        res, metrics = sim.result, sim.metrics
        df = res.to_pandas(include_states=args.states)
        df.to_parquet(out.path("timeseries.parquet"), index=False)
        write_json(out.path("metrics.json"), metrics)
        title = f"{args.controller}: {run_title(road, args, settings.params.name)}"
        save(response_figure({args.controller: df}, title), out.path("response.png"))
        write_json(
            out.path("manifest.json"),
            out.manifest(
                "simulate",
                vars(args),
                controller=args.controller,
                gains=res.gains,
                road={"name": road.name, **road.settings},
                seed=road.settings.get("seed"),
                settings=settings.describe(),
            ),
        )
    print(f"{args.controller} on {args.road} ({settings.params.name}), {args.duration:g} s")
    print(metrics_table(metrics))
    print(f"wrote {args.out}/ (timeseries.parquet, metrics.json, manifest.json, response.png)")
    return 0
