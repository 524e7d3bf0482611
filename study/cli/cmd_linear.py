"""``study linear``: linearise the closed loops; poles, margins and frequency responses.

A thin shell over :func:`suspension_study.api.linear_analysis` (the operating points and
the linear models are described in :mod:`study.linear_analysis`): options -> a
:class:`~study.linear_analysis.LinearSpec` -> the analysis -> poles.csv, bode.csv,
margins.json, the figures and the terminal table.
"""

from __future__ import annotations

import argparse

import pandas as pd

from suspension_study import api
from suspension_study.models import registry
from suspension_study.models.linearize import PATHS, LinearisationError, check_paths
from suspension_study.models.roads import road_names
from suspension_study.reports.figures import save
from suspension_study.reports.linear_figures import bode_figure, pole_figure
from suspension_study.reports.phrases import NEGATIVE_PHASE_MARGIN, operating_point_text
from suspension_study.study.cli.common import (
    bounded_int,
    check_samples,
    out_options,
    positive_float,
    settings_from_args,
)
from suspension_study.study.errors import UserError
from suspension_study.study.infra.output import OutputDir, write_json
from suspension_study.study.infra.tables import format_table
from suspension_study.study.linear_analysis import LinearSpec, frequency_grid


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "linear",
        parents=parents,
        help="linearise the closed loops: poles, stability, margins, Bode plots",
        description="Linearise the discrete closed loops (CasADi Jacobians of the simulated "
        "step, zero-order hold, learning frozen) at an equilibrium; print poles with natural "
        "frequency and damping, a stability verdict and the margins of the force loop "
        "(broken at the valve current) and the outer loop (broken at the force command); "
        "write poles.csv, margins.json, bode.csv, bode.png, poles.png and manifest.json.",
    )
    p.add_argument(
        "--controller",
        default="all",
        metavar="NAME|all",
        help=f"controller or 'all' ({', '.join(registry.compared_names())}; default all); "
        f"also {', '.join(n for n in registry.all_names() if n not in registry.compared_names())}",
    )
    p.add_argument(
        "--freq-min",
        type=positive_float,
        default=0.1,
        metavar="HZ",
        help="lowest frequency of the responses, Hz (default 0.1)",
    )
    p.add_argument(
        "--freq-max",
        type=positive_float,
        default=100.0,
        metavar="HZ",
        help="highest frequency, Hz, below the Nyquist frequency 0.5/dt (default 100)",
    )
    p.add_argument(
        "--points",
        type=bounded_int(2, 1_000_000, "frequencies of the response"),
        default=400,
        metavar="N",
        help="number of log-spaced frequencies (default 400)",
    )
    p.add_argument(
        "--paths",
        default=",".join(PATHS),
        metavar="LIST",
        help=f"comma-separated transfer paths (default {','.join(PATHS)})",
    )
    p.add_argument(
        "--at",
        default="initial",
        metavar="initial|end-of:ROAD",
        help="operating point: 'initial' (rest, initial learning state; default) or "
        f"'end-of:ROAD' (learning state at the end of a simulation on ROAD, one of "
        f"{', '.join(road_names())}, with its default settings)",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        default=5.0,
        metavar="S",
        help="length of the simulation for --at end-of:ROAD, s (default 5)",
    )
    out_options(p)
    p.set_defaults(func=run)


def parse_controllers(text: str) -> list[str]:
    """``all`` or one controller name."""
    if text == "all":
        return list(registry.compared_names())
    if text not in registry.all_names():
        allowed = ", ".join(registry.all_names())
        raise UserError(f"controller: unknown controller {text!r} (allowed: all, {allowed})")
    return [text]


def parse_at(text: str) -> str | None:
    """The road name of ``end-of:ROAD``, or ``None`` for ``initial``."""
    if text == "initial":
        return None
    prefix = "end-of:"
    if text.startswith(prefix) and text[len(prefix) :] in road_names():
        return text[len(prefix) :]
    raise UserError(
        f"at: must be 'initial' or 'end-of:ROAD' with ROAD one of {', '.join(road_names())}, "
        f"got {text!r}"
    )


def parse_paths(text: str) -> tuple[str, ...]:
    """Comma-separated transfer paths, checked."""
    try:
        return check_paths([s.strip() for s in text.split(",") if s.strip()])
    except LinearisationError as exc:
        raise UserError(str(exc)) from None


def _fmt(v: float | None, spec: str, unit: str = "") -> str:
    if v is None:
        return "inf"
    return f"{v:{spec}}{unit}"


def margin_lines(margins: dict) -> list[str]:
    """One line per loop: gain, phase and disk margins with their frequencies."""
    lines = []
    for key, m in margins.items():
        label = key.replace("_", " ")
        gm = _fmt(m["gain_margin_db"], ".2f", " dB")
        if m["phase_crossover_hz"] is not None:
            gm += f" at {m['phase_crossover_hz']:.3g} Hz"
        pm = _fmt(m["phase_margin_deg"], ".1f", " deg")
        if m["gain_crossover_hz"] is not None:
            pm += f" at {m['gain_crossover_hz']:.3g} Hz"
        disk = ""
        if "disk_margin" in m:
            disk = (
                f", disk margin {m['disk_margin']:.3f} "
                f"(+-{_fmt(m['disk_gain_margin_db'], '.2f', ' dB')}, "
                f"+-{_fmt(m['disk_phase_margin_deg'], '.1f', ' deg')})"
            )
        cl = "" if m["closed_loop_stable"] else " [closed loop UNSTABLE]"
        lines.append(f"  {label} (broken at {m['broken_at']}): GM {gm}, PM {pm}{disk}{cl}")
        pm_deg = m["phase_margin_deg"]
        if pm_deg is not None and pm_deg < 0 and m["closed_loop_stable"]:
            lines.append(f"    (a negative PM is {NEGATIVE_PHASE_MARGIN})")
    return lines


def eigen_lines(poles: pd.DataFrame) -> str:
    """Terminal table of the poles (complex pairs listed once)."""
    shown = poles[poles["z_imag"] >= 0] if "z_imag" in poles else poles
    rows = [
        (
            f"{r.z_real:+.6f}{r.z_imag:+.6f}j",
            float(r.z_abs),
            float(r.f_n_hz),
            float(r.zeta),
            "pair" if r.z_imag > 0 else "real",
        )
        for r in shown.itertuples()
    ]
    return format_table(("z [1]", "|z| [1]", "f_n [Hz]", "zeta [1]", "kind"), rows)


def run(args: argparse.Namespace) -> int:
    check_samples(args.duration, args.dt)
    settings = settings_from_args(args)
    spec = LinearSpec(
        controllers=tuple(parse_controllers(args.controller)),
        at=parse_at(args.at),
        paths=parse_paths(args.paths),
        freq_hz=tuple(frequency_grid(args.freq_min, args.freq_max, args.points, args.dt)),
        duration=args.duration,
    )
    with OutputDir(args.out, command="linear", force=args.force) as out:
        study = api.linear_analysis(spec, settings=settings)
        poles, bode = study.poles, study.bode
        poles.to_csv(out.path("poles.csv"), index=False)
        bode.to_csv(out.path("bode.csv"), index=False)
        write_json(out.path("margins.json"), study.margins_document())
        label = f"{settings.params.name} parameters, linearised at {args.at}, Ts = {args.dt:g} s"
        save(bode_figure(bode, f"Road transmissibility ({label})"), out.path("bode.png"))
        save(pole_figure(poles, f"Closed-loop poles ({label})", args.dt), out.path("poles.png"))
        write_json(
            out.path("manifest.json"),
            out.manifest(
                "linear",
                vars(args),
                controllers=list(spec.controllers),
                gains={n: settings.gains.get(n, {}) for n in spec.controllers},
                settings=settings.describe(),
            ),
        )
    for name, r in study.analyses.items():
        n = len(r.model.state_names)
        print(
            f"{name}: linearised {operating_point_text(r.operating_point['at'])}, "
            f"{settings.params.name} parameter set; {n} states; discrete poles z (|z| < 1: "
            "stable), with the natural frequency and damping of the equivalent continuous pole"
        )
        print(eigen_lines(r.poles))
        print(f"  verdict: {r.verdict}")
        for line in margin_lines(r.margins) or ["  margins: no feedback loop"]:
            print(line)
        print()
    files = "poles.csv, margins.json, bode.csv, bode.png, poles.png, manifest.json"
    print(f"wrote {args.out}/ ({files})")
    return 0
