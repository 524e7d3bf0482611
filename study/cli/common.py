"""Options shared by the subcommands, and turning them into run settings."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from suspension_study.models.parameters import TYRES
from suspension_study.models.roads import (
    ROAD_NAMES,
    ROADS,
    Road,
    RoadError,
    make_road,
    road_names,
    road_title,
)
from suspension_study.models.sensors import SensorError, SensorSet
from suspension_study.study.config import (
    gains_file_meta,
    load_gains_file,
    load_params,
    load_sensors,
)
from suspension_study.study.errors import UserError
from suspension_study.study.runs import MAX_SUBSTEPS, RunSettings
from suspension_study.study.scenarios import ROAD_FLAGS, road_flag


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def nonneg_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    v = finite_float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return v


def bounded_int(low: int, high: int, why: str = ""):
    """argparse type: an integer in ``[low, high]``; ``why`` explains the upper bound."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {text}")
        if v > high:
            raise argparse.ArgumentTypeError(
                f"must be <= {high}{' (' + why + ')' if why else ''}, got {text}"
            )
        return v

    parse.__name__ = "integer"  # argparse names the type in its messages
    return parse


#: Largest seed numpy's generators take here (a 64-bit unsigned integer).
MAX_SEED = 2**63 - 1
#: Largest number of samples of one simulated run (duration/dt): about 2.8 h at 1 kHz;
#: each sample holds some 20 float64 outputs per controller, ~1.6 GB at this limit.
MAX_RUN_SAMPLES = 10_000_000

seed_int = bounded_int(0, MAX_SEED)


def check_samples(
    duration: float, dt: float, limit: int = MAX_RUN_SAMPLES, option: str = "duration"
) -> int:
    """Refuse a run of more than ``limit`` samples before anything is allocated.

    Returns the number of sample intervals ``round(duration/dt)``.
    """
    n = duration / dt
    if not math.isfinite(n) or n > limit:
        raise UserError(
            f"{option}: {duration:g} s at --dt {dt:g} s is {n:.3g} samples per run; at most "
            f"{limit:.3g} (about {limit * 20 * 8 / 2**30:.1f} GiB of outputs per controller)"
        )
    return round(n)


def common_options() -> argparse.ArgumentParser:
    """Parent parser with the numerical options every command takes."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("model and numerics")
    g.add_argument(
        "--params",
        default="paper",
        metavar="NAME|FILE",
        help="plant parameter set: 'paper' (the paper's table, default), 'alleyne1995' "
        "(alpha = 4.515e13 N/m^5, tau = 1/30 s) or a TOML file of overrides (SI units)",
    )
    g.add_argument(
        "--gains",
        default=None,
        metavar="FILE",
        help="gains TOML file (as written by 'study optimize'); controllers not in it use "
        "their nominal gains",
    )
    g.add_argument(
        "--dt",
        type=positive_float,
        default=1e-3,
        metavar="S",
        help="control period and output sample spacing, s (default 0.001 = 1 kHz)",
    )
    g.add_argument(
        "--substeps",
        type=bounded_int(1, MAX_SUBSTEPS, "each sub-step is unrolled into the compiled step"),
        default=4,
        metavar="N",
        help=f"RK4 sub-steps per control period (default 4, at most {MAX_SUBSTEPS})",
    )
    g.add_argument(
        "--exact",
        action="store_true",
        help="use the exact sign/square root in the valve flow and the exact corner of the "
        "unilateral tyre instead of the smooth ones",
    )
    g.add_argument(
        "--tyre",
        choices=tuple(TYRES),
        default=None,
        help="tyre contact law (default: the parameter set's, unilateral): "
        + "; ".join(f"{k}: {v}" for k, v in TYRES.items()),
    )
    g.add_argument(
        "--sensors",
        default="ideal",
        metavar="ideal|default|FILE",
        help="measurement model between plant and controller: 'ideal' (exact signals, "
        "default), 'default' (MEMS accelerometers, pressure-based force; docs/MODEL.md) or a "
        "TOML file of sensors (gain_error, bias, noise_rms, cutoff_hz, delay per signal)",
    )
    g.add_argument(
        "--noise-seed",
        type=int,
        default=0,
        metavar="N",
        help="seed of the sensor noise, the same for every controller (default 0)",
    )
    g.add_argument(
        "--no-jit",
        action="store_true",
        help="do not compile with the C compiler; use CasADi's virtual machine",
    )
    return p


def out_options(p: argparse.ArgumentParser) -> None:
    """``--out DIR`` and ``--force``."""
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="output folder: a new one, an empty one, or one this tool made (a run of the "
        "same command there replaces the files the earlier one wrote)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="--out may hold another command's run (the files that run wrote are replaced) or "
        "files this tool did not write (never deleted nor replaced)",
    )


def road_options(p: argparse.ArgumentParser, default: str | None = "step") -> None:
    """Add the road selection and road settings options."""
    g = p.add_argument_group("road")
    registered = "".join(
        f", {r.name} ({r.description or 'a registered road'})"
        for r in ROADS.values()
        if r.name not in ROAD_NAMES
    )
    g.add_argument(
        "--road",
        choices=road_names(),
        default=default,
        help="road profile: step (6 cm at 0.5 s), sine (5 cm, 3 Hz), bump (1-cos, 5 cm over "
        f"2 m at 10 m/s), iso8608 (random road of a class){registered}",
    )
    g.add_argument(
        "--duration",
        type=positive_float,
        default=5.0,
        metavar="S",
        help="simulated time, s (default 5)",
    )
    g.add_argument(
        "--height",
        type=finite_float,
        metavar="M",
        help="step or bump height, m (default 0.06 step, 0.05 bump)",
    )
    g.add_argument(
        "--amplitude", type=finite_float, metavar="M", help="sine amplitude, m (default 0.05)"
    )
    g.add_argument(
        "--frequency", type=positive_float, metavar="HZ", help="sine frequency, Hz (default 3)"
    )
    g.add_argument("--length", type=positive_float, metavar="M", help="bump length, m (default 2)")
    g.add_argument(
        "--road-start",
        type=nonneg_float,
        metavar="S",
        help="time the step/bump/sine starts, s (step and bump default 0.5, sine 0)",
    )
    g.add_argument("--road-class", metavar="A-H", help="ISO 8608 road class (default C)")
    g.add_argument(
        "--speed",
        type=positive_float,
        metavar="M/S",
        help="vehicle speed over a step, bump or ISO 8608 road, m/s (default 10 step and "
        "bump, 20 iso8608)",
    )
    g.add_argument(
        "--patch",
        type=nonneg_float,
        metavar="M",
        help="step: length of the tyre's contact patch, m; the step is averaged over it (a "
        "ramp of patch/speed s; default 0, the bare step)",
    )
    g.add_argument(
        "--seed",
        type=seed_int,
        metavar="N",
        help="random seed of the ISO 8608 road (integer >= 0, default 0)",
    )
    for key, roads in registered_road_settings().items():
        default = roads[0].defaults[key]
        what = roads[0].settings_help.get(key, key.replace("_", " "))
        defaults = ", ".join(
            f"{r.defaults[key]!r}{' ' + r.name if len(roads) > 1 else ''}" for r in roads
        )
        try:
            g.add_argument(
                road_flag(key),
                dest=f"road_setting_{key}",
                type=_setting_type(default),
                metavar=type(default).__name__.upper(),
                help=f"{'/'.join(r.name for r in roads)} road: {what} (default {defaults})",
            )
        except argparse.ArgumentError:  # the command has an option of that name: no flag
            continue


def registered_road_settings() -> dict[str, list[Any]]:
    """Settings of the registered (not built-in) roads that no built-in option sets, each
    with the roads that have it; each gets the flag :func:`road_flag`."""
    extra: dict[str, list[Any]] = {}
    for road in ROADS.values():
        if road.name in ROAD_NAMES:
            continue
        for key in road.defaults:
            if key not in ROAD_FLAGS:
                extra.setdefault(key, []).append(road)
    return extra


def _boolean(text: str) -> bool:
    """argparse type: true/false, yes/no, on/off, 1/0."""
    value = {"true": True, "yes": True, "on": True, "1": True}.get(text.lower())
    value = {"false": False, "no": False, "off": False, "0": False}.get(text.lower(), value)
    if value is None:
        raise argparse.ArgumentTypeError(f"must be true or false, got {text!r}")
    return value


def _setting_type(default: Any):
    """The argparse type of a road setting, from its default's kind."""
    if isinstance(default, bool):
        return _boolean
    if isinstance(default, int):
        return seed_int if default >= 0 else int
    if isinstance(default, float):
        return finite_float
    return str


def road_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The road settings the user gave (road defaults fill in the rest)."""
    road = ROADS.get(args.road)
    start_key = "t_step" if road is not None and "t_step" in road.defaults else "t_start"
    pairs = {
        "height": args.height,
        "amplitude": args.amplitude,
        "frequency": args.frequency,
        "length": args.length,
        start_key: args.road_start,
        "road_class": args.road_class,
        "speed": args.speed,
        "seed": args.seed,
        "patch": getattr(args, "patch", None),
    }
    for key in registered_road_settings():
        pairs[key] = getattr(args, f"road_setting_{key}", None)
    return {k: v for k, v in pairs.items() if v is not None}


def run_title(road, args: argparse.Namespace, params_name: str) -> str:
    """Figure title: road with its settings, parameter set, nominal or tuned gains, duration.

    ``road`` is the built :class:`models.roads.Road` (its ``settings`` hold every value used).
    """
    what = road_title(road.name, road.settings)
    gains = (
        f"gains from {Path(args.gains).name}" if getattr(args, "gains", None) else "nominal gains"
    )
    return f"{what}, {params_name} parameters, {gains}, {args.duration:g} s"


#: Road setting -> the option that sets it, so that a road error names what the user typed.
#: ``fade`` (the ISO 8608 fade-in) has no option: it only fails when --duration is shorter.
_ROAD_OPTIONS = {
    "height": "height",
    "amplitude": "amplitude",
    "frequency": "frequency",
    "length": "length",
    "t_step": "road-start",
    "t_start": "road-start",
    "road_class": "road-class",
    "speed": "speed",
    "seed": "seed",
    "patch": "patch",
    "duration": "duration",
    "dt": "dt",
    "fade": "duration",
    "n_min": "speed",
    "n_max": "speed",
}


def road_from_args(args: argparse.Namespace) -> Road:
    """The road of the road options; errors name the option (``road-start: ...``)."""
    check_samples(args.duration, args.dt)
    try:
        return make_road(args.road, args.duration, args.dt, **road_settings(args))
    except RoadError as exc:
        options = {k: road_flag(k)[2:] for k in registered_road_settings()}
        raise UserError(option_message(str(exc), {**options, **_ROAD_OPTIONS}, args)) from None


def option_message(message: str, options: dict[str, str], args: argparse.Namespace) -> str:
    """Rewrite ``field: text`` so that it starts with the option the user typed."""
    field, sep, text = message.partition(": ")
    option = options.get(field)
    if not sep or option is None:
        return message
    if field == "fade":
        return (
            f"duration: must be at least the {args.road} road's fade-in of "
            f"{text.rsplit('got ', 1)[-1]} s, got {args.duration:g} s"
        )
    if field in ("n_min", "n_max"):
        # the ISO 8608 band (n_min..n_max cycles/m times the speed) has no line below
        # Nyquist: the speed, the period or the duration the user gave is the cause
        given = "speed" if args.speed is not None else "dt" if args.dt != 1e-3 else "duration"
        return f"{given}: the ISO 8608 road {text}"
    if field in ("t_step", "t_start"):
        text = text.replace("end of the record", "end of the run (--duration)")
    return f"{option}: {text}"


def settings_from_args(args: argparse.Namespace) -> RunSettings:
    """Run settings from the common options.

    A gains file tuned at another control period is refused (the discrete laws depend on
    Ts); one tuned on another parameter set is used (the manifest records both).
    """
    meta = gains_file_meta(args.gains)
    if "dt" in meta and abs(float(meta["dt"]) - args.dt) > 1e-12:
        raise UserError(
            f"gains: {args.gains} was tuned at dt = {meta['dt']:g} s, but --dt is {args.dt:g} s"
        )
    params = load_params(args.params)
    if getattr(args, "tyre", None) and args.tyre != params.tyre:
        params = params.with_values(tyre=args.tyre)
    return RunSettings(
        params=params,
        dt=args.dt,
        n_sub=args.substeps,
        smooth=not args.exact,
        jit=not args.no_jit,
        gains=load_gains_file(args.gains),
        sensors=sensors_from_args(args),
        noise_seed=getattr(args, "noise_seed", 0),
    )


def sensors_from_args(args: argparse.Namespace) -> SensorSet:
    """The sensor set of ``--sensors`` (ideal when the command has no such option)."""
    try:
        return load_sensors(getattr(args, "sensors", "ideal"))
    except SensorError as exc:
        raise UserError(str(exc)) from None
