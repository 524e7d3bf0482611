"""``study montecarlo``: robustness of every controller to plant scatter (issue 6).

A thin shell over :func:`suspension_study.api.montecarlo` (:mod:`study.montecarlo`).
"""

from __future__ import annotations

import argparse
import os
import sys

from suspension_study import api
from suspension_study.models import registry
from suspension_study.study.cli.common import (
    check_samples,
    out_options,
    positive_float,
    seed_int,
    settings_from_args,
)
from suspension_study.study.errors import UserError
from suspension_study.study.montecarlo import summary_text
from suspension_study.study.montecarlo.backends import SCHEDULER_TIMEOUT
from suspension_study.study.montecarlo.sampling import SAMPLERS
from suspension_study.study.scenarios import DEFAULT_SCENARIOS, SCENARIOS

DESCRIPTION = """\
Sample plant parameters (and optionally the ISO 8608 road class and speed), run every
controller on every scenario for every sample with the compiled rollout (plant parameters
are inputs; batches of samples in one mapped call), and summarise.

Scatter: --scatter FILE (TOML, see study/montecarlo/sampling.py) or the passenger-car default: m_s
250-350 kg, m_u, k_s, k_t +-10 %, b_s +-15 %, alpha, beta, gamma, tau +-20 %, k_v +-10 %,
uniform. Samplers: random (default), lhs (Latin hypercube), sobol (scrambled Sobol'; n must
be a power of two), saltelli (SALib's Sobol'-index design: n is the base sample, a power of
two, and n*(D+2) points are run). Sensitivity: Spearman rank correlations for every sampler;
with saltelli also first-order and total Sobol indices (SALib).

Outputs in --out: samples.parquet (one row per sample, controller and scenario: sample,
controller, scenario, the sampled values by name, every metric of 'study simulate' plus
max_valve_current and max_pressure_ratio, status ok|unstable|diverged|failed, status_detail,
t_diverged, lin_stable, lin_max_abs_pole, lin_gain_margin_db, lin_phase_margin_deg,
lin_status; units in columns.json), summary.json and summary.csv (mean with 95 % CI, std,
P5/P50/P95, max, exceedance probabilities with Wilson CIs, AF-AFC against LQR, AF and passive
on the same samples: win rate and paired difference with a bootstrap CI), convergence.csv
(mean and P95 against n), sensitivity.csv, box_rms_body_acc.png, ecdf_rms_body_acc.png,
manifest.json; run.json and chunks/ hold the run for --resume.

Execution: all local cores by default (--workers); --scheduler tcp://HOST:PORT runs the chunks
on a Dask cluster (workers need this package installed; one thread per worker process is
best). Same seed, same numbers, on any number of workers. --resume finishes an interrupted
run with the same arguments.
"""


def _csv(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip())


def register(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "montecarlo",
        parents=parents,
        help="robustness of every controller to plant scatter (Monte Carlo)",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    g = p.add_argument_group("sampling")
    g.add_argument(
        "--n",
        type=int,
        required=True,
        metavar="N",
        help="number of samples (saltelli: base sample, a power of two)",
    )
    g.add_argument(
        "--sampler",
        choices=SAMPLERS,
        default="random",
        help="random (default), lhs, sobol (n a power of two), saltelli (Sobol indices)",
    )
    g.add_argument(
        "--seed", type=seed_int, default=0, metavar="S", help="sampling seed (>= 0, default 0)"
    )
    g.add_argument(
        "--scatter",
        default=None,
        metavar="FILE",
        help="scatter TOML file (parameters, optional road class/speed, limits); "
        "default: the passenger-car scatter",
    )
    r = p.add_argument_group("runs")
    r.add_argument(
        "--controllers",
        default=",".join(registry.compared_names()),
        metavar="LIST",
        help=f"comma-separated controllers (default {','.join(registry.compared_names())})",
    )
    r.add_argument(
        "--scenarios",
        default=",".join(DEFAULT_SCENARIOS),
        metavar="LIST",
        help="comma-separated scenarios (default "
        + ", ".join(f"{k}: {v.description}" for k, v in SCENARIOS.items())
        + ")",
    )
    r.add_argument(
        "--duration",
        type=positive_float,
        default=5.0,
        metavar="S",
        help="simulated time per run, s (default 5)",
    )
    x = p.add_argument_group("execution")
    x.add_argument(
        "--chunk-size",
        type=int,
        default=None,
        metavar="K",
        help="samples per chunk (default clip(n/64, 4, 64)); each chunk is one file",
    )
    x.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="W",
        help=f"local worker processes (default: all cores, {os.cpu_count()}; 1: this process)",
    )
    x.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler address (tcp://host:8786) to run the chunks on",
    )
    x.add_argument(
        "--scheduler-timeout",
        type=positive_float,
        default=SCHEDULER_TIMEOUT,
        metavar="S",
        help="longest wait on the Dask scheduler: connecting, its handshake, a worker to join, "
        f"shutting the client down (default {SCHEDULER_TIMEOUT:g} s)",
    )
    x.add_argument(
        "--resume",
        action="store_true",
        help="finish the interrupted run in --out (the arguments must be the same)",
    )
    x.add_argument("--no-progress", action="store_true", help="do not show the progress bar")
    out_options(p)
    p.set_defaults(func=run)


#: Largest samples table (rows x ~60 float64 columns) a run may build in memory, bytes.
MAX_TABLE_BYTES = 4 * 2**30


def _check_result_size(args: argparse.Namespace) -> None:
    """Refuse --n whose samples table would not fit, before anything is drawn."""
    rows = args.n * max(1, len(_csv(args.controllers))) * max(1, len(_csv(args.scenarios)))
    if args.sampler == "saltelli":
        rows *= 2 + 20  # n*(D+2) points, D up to ~20 scattered parameters
    size = rows * 60 * 8
    if size > MAX_TABLE_BYTES:
        raise UserError(
            f"n: {args.n} samples give {rows:.3g} result rows, about {size / 2**30:.3g} GiB "
            f"in memory; at most {MAX_TABLE_BYTES / 2**30:g} GiB (lower --n or split the study)"
        )


def check_args(args: argparse.Namespace) -> None:
    """Refuse bad sizes, seeds and worker counts before anything is drawn.

    Raises
    ------
    UserError
        For any bad value (one line naming the field).
    """
    if args.n < 1:
        raise UserError(f"n: must be an integer >= 1, got {args.n}")
    if args.seed < 0:
        raise UserError(f"seed: must be an integer >= 0, got {args.seed}")
    if args.chunk_size is not None and args.chunk_size < 1:
        raise UserError(f"chunk-size: must be an integer >= 1, got {args.chunk_size}")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"workers: must be an integer >= 1, got {args.workers}")
    check_samples(args.duration, args.dt)
    _check_result_size(args)


def run(args: argparse.Namespace) -> int:
    check_args(args)
    result = api.montecarlo(
        args.n,
        args.out,
        controllers=_csv(args.controllers),
        scenarios=_csv(args.scenarios),
        duration=args.duration,
        scatter=args.scatter,
        sampler=args.sampler,
        seed=args.seed,
        chunk_size=args.chunk_size,
        workers=args.workers,
        scheduler=args.scheduler,
        scheduler_timeout=args.scheduler_timeout,
        resume=args.resume,
        progress=not args.no_progress,
        force=args.force,
        arguments=vars(args),
        settings=settings_from_args(args),
    )
    print(summary_text(result))
    t = result.timings
    print(
        f"\n{result.n_points} samples in {t['total']:.1f} s (evaluation {t['evaluation']:.1f} s); "
        f"wrote {args.out}/ (samples.parquet, summary.json, summary.csv, sensitivity.csv, "
        "convergence.csv, columns.json, box/ecdf figures, manifest.json)"
    )
    sys.stdout.flush()
    return 0
