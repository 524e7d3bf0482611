"""``study export``: one tuned controller step as standalone C code, checked and timed."""

from __future__ import annotations

import argparse

from suspension_study import api
from suspension_study.models import registry
from suspension_study.study.cli.common import (
    MAX_RUN_SAMPLES,
    bounded_int,
    nonneg_float,
    out_options,
    settings_from_args,
)
from suspension_study.study.export import codegen as ex
from suspension_study.study.export.run import DEFAULT_STEPS, ExportSpec


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "export",
        parents=parents,
        help="export a tuned controller step as standalone C code and measure its cost",
        description="Write <stem>.c/.h (CasADi code generation, gains baked in, no dynamic "
        "allocation, C standard library and math only), a C test program, a recorded input "
        "sequence with the Python controller's outputs, README, cost.json and manifest.json "
        "into --out. If a C compiler is found, compile and run the test program: the C "
        "outputs must equal the Python/CasADi controller's to 1e-12 relative over the whole "
        "run, and one step is timed (median ns).",
    )
    p.add_argument(
        "--controller",
        required=True,
        metavar="NAME",
        help=f"controller to export: {', '.join(registry.export_stems())}",
    )
    out_options(p)
    p.add_argument(
        "--steps",
        type=bounded_int(1, MAX_RUN_SAMPLES, "samples of one run"),
        default=DEFAULT_STEPS,
        metavar="N",
        help=f"control periods of the recorded run on the sine road (default {DEFAULT_STEPS})",
    )
    p.add_argument(
        "--no-compile",
        action="store_true",
        help="only write the files; do not compile, check or time",
    )
    p.add_argument(
        "--no-compare",
        action="store_true",
        help="do not time the other controllers for the README's cost table "
        "(their operation counts are still given)",
    )
    p.add_argument(
        "--min-time",
        type=nonneg_float,
        default=0.5,
        metavar="S",
        help="time spent timing each controller's step, s (default 0.5)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    spec = ExportSpec(
        controller=args.controller,
        steps=args.steps,
        compile=not args.no_compile,
        compare=not args.no_compare,
        min_time=args.min_time,
        gains_file=args.gains,
    )
    res = api.export(spec, args.out, settings=settings, force=args.force, arguments=vars(args))
    print(
        f"{args.controller} exported as {res.stem}.c/.h ({settings.params.name} parameters, "
        f"{spec.gains_source})"
    )
    print(ex.cost_table(res.rows).rstrip())
    check = res.check
    if check is not None:
        print(
            f"check: C == Python/CasADi over {check['steps']} steps, largest relative deviation "
            f"{check['max_rel_err']:.3g} ({check['worst_signal']}) <= {ex.TOLERANCE:g}; "
            f"{check['bitwise_equal']} of {check['signals']} signals bitwise equal"
        )
    elif args.no_compile:
        print("not compiled (--no-compile): no check, no timing")
    else:
        print("no C compiler found (gcc, cc, clang, $CC): no check, no timing")
    print(f"wrote {args.out}/ ({res.stem}.c, {res.stem}.h, test_{res.stem}.c, README.md, ...)")
    return 0
