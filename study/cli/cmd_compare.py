"""``study compare``: every controller on the same road and parameters (paper Figs 9-11).

A thin shell over :func:`suspension_study.api.compare`.
"""

from __future__ import annotations

import argparse

from suspension_study import api
from suspension_study.models import registry
from suspension_study.reports.figures import mass_figure, response_figure, save
from suspension_study.study.cli.common import (
    out_options,
    road_from_args,
    road_options,
    run_title,
    settings_from_args,
)
from suspension_study.study.errors import UserError
from suspension_study.study.infra.output import OutputDir, write_json
from suspension_study.study.infra.tables import format_table, with_unit

#: What ``--sensor-parts`` writes: part -> controller -> comfort metrics (m/s^2).
SENSOR_PARTS_FILE = "sensor_parts.json"

#: Metrics shown in the terminal table (all are in metrics.json).
SHOWN = (
    "rms_body_acc",
    "iso2631_awk",
    "peak_body_disp",
    "rattle_space_use",
    "rms_dyn_tyre_load_ratio",
    "lift_off_ratio",
    "peak_force",
    "mean_hydraulic_power",
)


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "compare",
        parents=parents,
        help=f"run the {len(registry.comparison_names())} controllers "
        f"({', '.join(registry.comparison_names())}) on one road and compare",
        description="Run the controllers on the same road and parameters; print the metrics "
        "with % change against passive; write metrics.json ({controller: {metric: value}}), "
        "<controller>/timeseries.parquet, response.png (Figs 10-11), mass.png (Fig. 9), "
        "manifest.json.",
    )
    road_options(p)
    p.add_argument(
        "--controllers",
        default=",".join(registry.comparison_names()),
        metavar="LIST",
        help=f"comma-separated controllers (default {','.join(registry.comparison_names())}); "
        "also accepted: "
        + ", ".join(n for n in registry.all_names() if n not in registry.comparison_names()),
    )
    p.add_argument(
        "--sensor-parts",
        action="store_true",
        help="with --sensors other than ideal: also run the comparison with each kind of "
        "sensor error alone (noise; scale and offset; filters; delays) and write "
        "sensor_parts.json (what each does to the comfort)",
    )
    out_options(p)
    p.set_defaults(func=run)


def pct_change(value: float, ref: float) -> float:
    """Change of ``value`` against ``ref`` in %, NaN when ``ref`` is 0."""
    return 100.0 * (value - ref) / ref if ref != 0 else float("nan")


def run(args: argparse.Namespace) -> int:
    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    unknown = [n for n in names if n not in registry.all_names()]
    if unknown or not names:
        raise UserError(
            f"controllers: unknown controller {unknown[0] if unknown else '(none)'!r} "
            f"(allowed: {', '.join(registry.all_names())})"
        )
    settings = settings_from_args(args)
    road = road_from_args(args)
    with OutputDir(args.out, command="compare", force=args.force) as out:
        result = api.compare(names, road, settings=settings)
        metrics = result.metrics
        gains = {n: r.result.gains for n, r in result.runs.items()}
        frames = {}
        for name, r in result.runs.items():
            df = r.to_pandas()
            df.to_parquet(out.path(f"{name}/timeseries.parquet"), index=False)
            frames[name] = df
        write_json(out.path("metrics.json"), metrics)
        if args.sensor_parts and not settings.sensors.ideal:
            parts = api.sensor_parts(names, road, settings=settings)
            write_json(out.path(SENSOR_PARTS_FILE), parts)
        label = run_title(road, args, settings.params.name)
        save(response_figure(frames, f"Responses: {label}"), out.path("response.png"))
        afc = {n: f for n, f in frames.items() if "m_est" in f.columns}
        if afc:
            save(mass_figure(afc, f"AF2 estimated mass, {label}"), out.path("mass.png"))
        write_json(
            out.path("manifest.json"),
            out.manifest(
                "compare",
                vars(args),
                controllers=names,
                gains=gains,
                road={"name": road.name, **road.settings},
                seed=road.settings.get("seed"),
                settings=settings.describe(),
                full_state={n: registry.entry(n).full_state for n in names},
            ),
        )
    print(
        f"{args.road} road, {settings.params.name} parameters, {args.duration:g} s, "
        f"{settings.sensors.name} sensors"
    )
    print(comparison_table(metrics))
    if "passive" in metrics:
        print("(in brackets: change against passive, %)")
    full = [n for n in names if registry.entry(n).full_state]
    if full:
        print(
            "* full-state: reads a signal no sensor gives (body displacement or tyre "
            "deflection), taken exact"
        )
    print(f"wrote {args.out}/")
    return 0


def comparison_table(metrics: dict[str, dict[str, float]]) -> str:
    """Metrics per controller with % change against passive (when passive was run)."""
    ref = metrics.get("passive")
    rows = []
    for name, m in metrics.items():
        e = registry.entry(name) if name in registry.all_names() else None
        row: list[object] = [name + ("*" if e is not None and e.full_state else "")]
        for k in SHOWN:
            cell = f"{m[k]:.4g}"
            if ref is not None and name != "passive" and ref[k] != 0:
                cell += f" ({pct_change(m[k], ref[k]):+.0f}%)"
            row.append(cell)
        rows.append(row)
    return format_table(("controller", *(with_unit(k) for k in SHOWN)), rows)
