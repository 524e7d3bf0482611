"""The tuning-cost table: what ``study optimize`` minimises, relative to passive.

A cost reduces one output of the closed loop (the body acceleration ``zs_ddot`` in m/s^2) to
one number per scenario. Each entry holds the numeric form (numpy, for the passive reference)
and the symbolic form (CasADi, inside the NLP); both come from the definitions in
:mod:`models.metrics`, so passive scores exactly 1.0. :func:`register_cost` adds one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from suspension_study.models import metrics
from suspension_study.models.names import name_problem


@dataclass(frozen=True)
class TuningCost:
    """One tuning cost.

    Attributes
    ----------
    name : str
        The name of ``--cost`` and ``cost = ...`` in a tuning config.
    description : str
        One line for help texts.
    numeric : callable
        ``numeric(acc, dt) -> float``: the value of a body acceleration record (m/s^2,
        spacing ``dt`` in s).
    symbolic : callable
        ``symbolic(acc, dt) -> casadi.MX``: the same value of a ``1 x N`` MX row.
    """

    name: str
    description: str
    numeric: Callable[[np.ndarray, float], float]
    symbolic: Callable[[ca.MX, float], ca.MX]


#: The cost table: name -> :class:`TuningCost`.
COSTS: dict[str, TuningCost] = {}


def register_cost(
    name: str,
    numeric: Callable[[np.ndarray, float], float],
    symbolic: Callable[[ca.MX, float], ca.MX],
    description: str = "",
) -> TuningCost:
    """Add a tuning cost to :data:`COSTS`.

    Raises
    ------
    ValueError
        For a name that cannot work (:func:`models.names.name_problem`), or forms that do
        not work on a test record (:func:`check_forms`). A refused registration leaves
        :data:`COSTS` as it was.
    """
    problem = name_problem(name, COSTS, "cost")
    if problem:
        raise ValueError(problem)
    if not isinstance(description, str):
        raise ValueError(f"description: must be a string, got {type(description).__name__}")
    check_forms(numeric, symbolic)
    cost = TuningCost(name, description, numeric, symbolic)
    COSTS[name] = cost
    return cost


#: Test record of :func:`check_forms`: 0.4 s of a body acceleration at 1 kHz (m/s^2).
_TEST_DT = 1e-3
_TEST_ACC = 2.0 * np.sin(0.07 * np.arange(400)) + 0.3 * np.cos(0.9 * np.arange(400))
#: Relative agreement required of the two forms on the test record: both are the same cost,
#: up to their discretisation (the built-in costs' forms agree to rounding there).
FORMS_RTOL = 1e-3


def check_forms(numeric: object, symbolic: object) -> None:
    """Refuse a cost whose forms do not work: each is called on a test record.

    ``numeric(acc, dt)`` must give a finite number, ``symbolic(MX row, dt)`` a scalar CasADi
    expression, and the two must agree within :data:`FORMS_RTOL` (the tuning minimises the
    symbolic form; the numeric one scores passive and the report).

    Raises
    ------
    ValueError
        ``numeric: ...`` or ``symbolic: ...`` saying what went wrong.
    """
    for what, f in (("numeric", numeric), ("symbolic", symbolic)):
        if not callable(f):
            raise ValueError(f"{what}: must be callable, got {type(f).__name__}")
    try:
        value = float(numeric(_TEST_ACC.copy(), _TEST_DT))  # type: ignore[operator]
    except Exception as exc:  # the user's function: any failure is the message
        raise ValueError(f"numeric: fails on a test record ({_line(exc)})") from None
    if not np.isfinite(value):
        raise ValueError(f"numeric: gives {value} on a test record; it must be finite")
    acc = ca.MX.sym("acc", 1, _TEST_ACC.size)
    try:
        expr = symbolic(acc, _TEST_DT)  # type: ignore[operator]
        f = ca.Function("cost_check", [acc], [expr])
        if f.size_out(0) != (1, 1):
            raise ValueError(f"gives a {f.size_out(0)[0]}x{f.size_out(0)[1]} expression, not 1x1")
        sym = float(f(_TEST_ACC.reshape(1, -1)))
    except Exception as exc:  # the user's function, and CasADi's errors
        raise ValueError(f"symbolic: fails on a 1 x N MX row ({_line(exc)})") from None
    if not abs(sym - value) <= FORMS_RTOL * max(abs(value), 1e-300):
        raise ValueError(
            f"symbolic: gives {sym:.6g} on the test record where numeric gives {value:.6g}: "
            "the two forms must be the same cost"
        )


def _line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:160]}" if text else type(exc).__name__


def cost_names() -> tuple[str, ...]:
    """Every registered cost, in registration order."""
    return tuple(COSTS)


register_cost(
    "rms_body_acc",
    lambda acc, dt: float(metrics.rms(acc)),
    lambda acc, dt: metrics.rms(acc),
    "RMS body acceleration",
)
register_cost(
    "iso2631_awk",
    metrics.iso2631_awk,
    lambda acc, dt: metrics.rms(metrics.wk_filter_symbolic(acc, dt)),
    "ISO 2631-1 Wk-weighted RMS body acceleration",
)
