"""Plant parameters fitted to a measured record: the orchestration of ``study identify``.

:class:`IdentifySpec` (plain data) -> :func:`identification_problem` (the record loaded and
checked, the problem posed, its flat directions) -> :func:`run_identification` (Ipopt; a
failed fit raises). The fit itself is :mod:`optimizers.identify`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

from suspension_study.models.parameters import PARAM_NAMES
from suspension_study.optimizers.identify import (
    IdentifyError,
    IdentifyProblem,
    IdentifyResult,
    flat_directions,
    identify,
)
from suspension_study.study.errors import RunFailed, UserError
from suspension_study.study.infra.records import load_record
from suspension_study.study.runs import RunSettings


def check_fit(names: tuple[str, ...]) -> None:
    """Refuse a name that is not a plant parameter (UserError naming ``fit``)."""
    for name in names:
        if name not in PARAM_NAMES:
            raise UserError(
                f"fit: unknown plant parameter {name!r} (allowed: {', '.join(PARAM_NAMES)})"
            )


@dataclass(frozen=True)
class IdentifySpec:
    """What to fit to which record.

    Attributes
    ----------
    data : str
        The record, .csv or .parquet (columns of ``study simulate``'s timeseries, SI units).
    fit : tuple of str
        Plant parameters to fit (:data:`models.parameters.PARAM_NAMES`); the others keep the
        settings' values, which are also the start.
    signals : tuple of str or None
        Signals to fit (default: every fittable column of the record).
    weights : dict
        Signal -> weight of its normalised squared error (default 1).
    validation : float
        Fraction of the record at its end held out for validation.
    segment : float
        Multiple-shooting segment length, s.
    max_iter : int
        Ipopt iterations.
    max_time : float or None
        Ipopt wall-time limit, s.

    Raises
    ------
    UserError
        An unknown parameter name.
    """

    data: str
    fit: tuple[str, ...]
    signals: tuple[str, ...] | None = None
    weights: dict[str, float] = field(default_factory=dict)
    validation: float = 0.2
    segment: float = 0.1
    max_iter: int = 100
    max_time: float | None = None

    def __post_init__(self) -> None:
        check_fit(self.fit)


@dataclass(frozen=True, eq=False)
class Identification:
    """A posed identification problem and, once solved, its result.

    Attributes
    ----------
    problem : IdentifyProblem
    flat : list of str
        Warnings: combinations of the fitted parameters the signals cannot see.
    result : IdentifyResult or None
    """

    problem: IdentifyProblem
    flat: list[str]
    result: IdentifyResult | None = None

    @property
    def fitted(self) -> IdentifyResult:
        """The solver's result (``RunFailed`` was raised if it did not converge).

        Raises
        ------
        UserError
            The problem has only been posed, not solved (:func:`run_identification`).
        """
        if self.result is None:
            raise UserError("identification: posed but not solved (run_identification)")
        return self.result

    def to_pandas(self) -> pd.DataFrame:
        """The fitted parameters: start, estimate, 95 % interval (SI units)."""
        return pd.DataFrame(
            [
                {
                    "parameter": e.name,
                    "unit": e.unit,
                    "start": e.start,
                    "estimate": e.estimate,
                    "ci95_low": e.ci95_low,
                    "ci95_high": e.ci95_high,
                    "at_bound": e.at_bound,
                    "ci95_truncated": e.ci95_truncated,
                }
                for e in self.fitted.estimates
            ]
        )


def identification_problem(spec: IdentifySpec, settings: RunSettings) -> Identification:
    """Load and check the record, pose the problem and find its flat directions.

    Raises
    ------
    UserError
        A record that cannot be read, a ``dt`` that is not the record's spacing, a problem
        that cannot be posed.
    """
    record = load_record(spec.data, spec.signals)
    if abs(settings.dt - record.dt) > 1e-6 * record.dt:
        raise UserError(
            f"dt: the record is sampled every {record.dt:.9g} s, but --dt is "
            f"{settings.dt:g} s (give the record's spacing)"
        )
    problem = IdentifyProblem(
        record=record,
        fit=spec.fit,
        start=settings.params,
        signals=tuple(record.signals),
        weights=dict(spec.weights),
        validation=spec.validation,
        segment=spec.segment,
        n_sub=settings.n_sub,
        smooth=settings.smooth,
    )
    try:
        flat = flat_directions(problem)
    except IdentifyError as exc:
        raise UserError(str(exc)) from None
    return Identification(problem, flat)


def run_identification(
    posed: Identification, spec: IdentifySpec, settings: RunSettings, print_level: int = 0
) -> Identification:
    """Solve the posed problem with Ipopt.

    Raises
    ------
    UserError
        The problem cannot be posed.
    RunFailed
        Ipopt did not converge (nothing is a result).
    """
    try:
        res = identify(
            posed.problem,
            max_iter=spec.max_iter,
            max_time=spec.max_time,
            jit=settings.jit,
            print_level=print_level,
        )
    except IdentifyError as exc:
        raise UserError(str(exc)) from None
    if not res.success:
        why = f"; {posed.flat[0]}" if posed.flat else ""
        raise RunFailed(
            f"{res.message} after {res.iterations} iterations (cost {res.cost_final:.4g}, "
            f"start {res.cost_initial:.4g}){why}; nothing written"
        )
    return Identification(posed.problem, posed.flat, res)
