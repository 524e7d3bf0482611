"""``study sweep``: one plant parameter or actuator limit varied, every controller compared.

A thin shell over :func:`suspension_study.api.sweep` (:mod:`study.sweep`).

Answers questions such as "does the alleyne1995 conclusion (nothing beats passive) hold when
the valve may draw more current?": ``study sweep --params alleyne1995 --param i_max --values
0.1,0.2,0.5,1 --substeps 16``. The controllers are designed on the swept set (they know the
plant they are built for); the run with each value is the same ``study compare`` run.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from suspension_study import api
from suspension_study.models import registry
from suspension_study.models.parameters import LIMIT_NAMES, LIMIT_UNITS, PARAM_NAMES, PARAM_UNITS
from suspension_study.reports.figures import save
from suspension_study.study.cli.common import (
    out_options,
    road_options,
    road_settings,
    settings_from_args,
)
from suspension_study.study.errors import UserError
from suspension_study.study.infra.output import OutputDir, write_json
from suspension_study.study.infra.tables import format_table, with_unit
from suspension_study.study.sweep import COLUMNS, SweepSpec, check_param


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "sweep",
        parents=parents,
        help="vary one plant parameter (or i_max) and compare the controllers at each value",
        description="Run the compared controllers on one road for each value of one plant "
        "parameter or actuator limit; write sweep.csv (long format, documented columns), sweep.md, "
        "sweep.png and manifest.json. Runs that diverge are listed with their status, "
        "never as results.",
    )
    road_options(p)
    p.add_argument(
        "--param",
        required=True,
        metavar="NAME",
        help=f"parameter to vary: {', '.join((*PARAM_NAMES, *LIMIT_NAMES))}",
    )
    p.add_argument(
        "--values", required=True, metavar="LIST", help="comma-separated values, SI units"
    )
    p.add_argument(
        "--controllers",
        default=",".join(registry.compared_names()),
        metavar="LIST",
        help=f"comma-separated controllers (default {','.join(registry.compared_names())})",
    )
    p.add_argument(
        "--metric",
        default="rms_body_acc",
        metavar="NAME",
        help="metric of the terminal table and the figure (default rms_body_acc)",
    )
    out_options(p)
    p.set_defaults(func=run)


def _values(text: str) -> list[float]:
    out = []
    for part in text.split(","):
        try:
            v = float(part)
        except ValueError:
            raise UserError(f"values: {part.strip()!r} is not a number") from None
        if not np.isfinite(v):
            raise UserError(f"values: must be finite, got {part.strip()!r}")
        out.append(v)
    if not out:
        raise UserError("values: give at least one value")
    return out


def run(args: argparse.Namespace) -> int:
    check_param(args.param)
    out_dir = OutputDir(args.out, command="sweep", force=args.force)
    values = _values(args.values)
    names = tuple(n.strip() for n in args.controllers.split(",") if n.strip())
    spec = SweepSpec(
        param=args.param,
        values=tuple(values),
        controllers=names,
        road=args.road,
        duration=args.duration,
        road_settings=road_settings(args),
    )
    base = settings_from_args(args)
    result = api.sweep(spec, settings=base)
    df, road = result.table, result.road
    if args.metric not in set(df["metric"]):
        raise UserError(f"metric: unknown metric {args.metric!r}")
    with out_dir as out:
        df.to_csv(out.path("sweep.csv"), index=False)
        out.path("sweep.md").write_text(_markdown(df, args, base.params.name))
        title = f"{args.road} road, {base.params.name} parameters, nominal gains"
        save(_figure(df, args.param, args.metric, title), out.path("sweep.png"))
        write_json(
            out.path("manifest.json"),
            out.manifest(
                "sweep",
                vars(args),
                columns=COLUMNS,
                controllers=spec.names,
                road={"name": road.name, **road.settings},
                settings=base.describe(),
            ),
        )
    print(f"{args.metric} against {args.param}, {args.road} road, {base.params.name} parameters")
    print(_table(df, args.param, args.metric))
    for line in _failures(df, len(spec.names)):
        print(f"study sweep: warning: {line}", file=sys.stderr)
    print(f"wrote {args.out}/")
    return 0


def _failures(df: pd.DataFrame, n_controllers: int) -> list[str]:
    """One line per value whose runs did not all give a result (why, from ``detail``)."""
    bad = df[df["status"] != "ok"].drop_duplicates(["value", "controller"])
    lines = []
    for v, g in bad.groupby("value", sort=False):
        p = g["param"].iloc[0]
        if len(g) == n_controllers and g[["status", "detail"]].drop_duplicates().shape[0] == 1:
            lines.append(
                f"{p} = {v:g}: every controller {g['status'].iloc[0]}: {g['detail'].iloc[0]}"
            )
            continue
        for r in g.itertuples():
            lines.append(f"{p} = {v:g}: {r.controller} {r.status}: {r.detail}")
    return lines


def _commit() -> str:
    try:
        done = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return done.stdout.strip() or "unknown"


def _markdown(df: pd.DataFrame, args: argparse.Namespace, params_name: str) -> str:
    """The sweep as a markdown table (generated; for docs), with the command and commit."""
    d = df[df["metric"] == args.metric]
    names = list(dict.fromkeys(d["controller"]))
    lines = [
        f"Generated by `study sweep --params {params_name} --param {args.param} --values "
        f"{args.values} --road {args.road} --duration {args.duration:g} --substeps "
        f"{args.substeps}` (commit {_commit()}, {platform.machine()}, "
        f"{os.cpu_count()} CPUs). {args.metric}; in brackets the change against passive.",
        "",
        f"| {args.param} | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for v, g in d.groupby("value", sort=False):
        cells = []
        for name in names:
            r = g[g["controller"] == name].iloc[0]
            cell = r["status"] if r["status"] != "ok" else f"{r['result']:.4g}"
            if r["status"] == "ok" and np.isfinite(r["pct_vs_passive"]):
                cell += f" ({r['pct_vs_passive']:+.0f} %)"
            cells.append(cell)
        lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _table(df: pd.DataFrame, param: str, metric: str) -> str:
    d = df[df["metric"] == metric]
    rows = []
    for (v, name), g in d.groupby(["value", "controller"], sort=False):
        r = g.iloc[0]
        cell = r["status"] if r["status"] != "ok" else f"{r['result']:.4g}"
        if r["status"] == "ok" and np.isfinite(r["pct_vs_passive"]):
            cell += f" ({r['pct_vs_passive']:+.0f}%)"
        rows.append((f"{v:g}", name, cell))
    units = {**PARAM_UNITS, **LIMIT_UNITS}
    return format_table((with_unit(param, units[param]), "controller", with_unit(metric)), rows)


def _figure(df: pd.DataFrame, param: str, metric: str, title: str) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    d = df[(df["metric"] == metric) & (df["status"] == "ok")]
    for name, g in d.groupby("controller", sort=False):
        ax.plot(
            g["value"],
            g["result"],
            "o-",
            label=registry.label_of(name),
            color=registry.colour_of(name),
        )
    ax.set_xlabel(param)
    ax.set_ylabel(metric)
    ax.set_xscale("log")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    return fig
