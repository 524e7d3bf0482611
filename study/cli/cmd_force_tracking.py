"""``study force-tracking``: the PI force loop on sine, square and sawtooth commands (Fig. 8)."""

from __future__ import annotations

import argparse

from suspension_study import api
from suspension_study.reports.figures import force_tracking_figure, save
from suspension_study.study.cli.common import (
    check_samples,
    out_options,
    positive_float,
    settings_from_args,
)
from suspension_study.study.force_tracking import ForceTrackingSpec
from suspension_study.study.infra.output import OutputDir, write_json
from suspension_study.study.infra.tables import format_table


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "force-tracking",
        parents=parents,
        help="force tracking of the hydraulic actuator under the PI loop (paper Fig. 8)",
        description="Drive the actuator on the quarter car (flat road) with sine, square and "
        "sawtooth force commands through the PI force loop; report RMS tracking error and lag. "
        "Writes metrics.json, <signal>/timeseries.parquet, force_tracking.png, manifest.json.",
    )
    p.add_argument(
        "--amplitude",
        type=positive_float,
        default=1000.0,
        metavar="N",
        help="command amplitude, N (default 1000)",
    )
    p.add_argument(
        "--frequency",
        type=positive_float,
        default=1.0,
        metavar="HZ",
        help="command frequency, Hz (default 1)",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        default=3.0,
        metavar="S",
        help="simulated time, s (default 3)",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=1.0,
        metavar="S",
        help="metrics ignore the first SETTLE seconds (default 1)",
    )
    out_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_samples(args.duration, args.dt)
    settings = settings_from_args(args)
    spec = ForceTrackingSpec(args.amplitude, args.frequency, args.duration, args.settle)
    with OutputDir(args.out, command="force-tracking", force=args.force) as out:
        result = api.force_tracking(spec, settings=settings)
        metrics = result.metrics
        frames = {}
        for kind, (res, _) in result.runs.items():
            df = res.to_pandas()
            df.to_parquet(out.path(f"{kind}/timeseries.parquet"), index=False)
            frames[kind] = df
        write_json(out.path("metrics.json"), metrics)
        title = (
            f"PI force tracking, {args.amplitude:g} N at {args.frequency:g} Hz "
            f"({settings.params.name} parameters, Kp/Ki "
            f"{result.gains['Kp']:g}/{result.gains['Ki']:g})"
        )
        save(force_tracking_figure(frames, title), out.path("force_tracking.png"))
        write_json(
            out.path("manifest.json"),
            out.manifest(
                "force-tracking", vars(args), gains=result.gains, settings=settings.describe()
            ),
        )
    rows = [
        (
            k,
            m["rms_error"],
            100 * m["rms_error_rel"],
            m["peak_error"],
            1000 * m["lag"],
            1000 * m["max_valve_current"],
        )
        for k, m in metrics.items()
    ]
    print(
        f"force tracking, {args.amplitude:g} N at {args.frequency:g} Hz, "
        f"{settings.params.name} parameters (after {args.settle:g} s)"
    )
    print(
        format_table(
            ("signal", "rms_err [N]", "rms_err [%]", "peak_err [N]", "lag [ms]", "max i_v [mA]"),
            rows,
        )
    )
    print(f"wrote {args.out}/")
    return 0
