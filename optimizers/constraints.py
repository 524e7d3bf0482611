"""The quantities a tuning can bound: one table, each a true value and its smooth aggregate.

Every constraint of a tuning problem is an upper bound ``value <= limit`` on one of the
quantities of :data:`QUANTITIES`, evaluated on the closed loop's outputs of one scenario and
one plant. Each entry gives two CasADi expressions of the ``1 x N`` output rows:

- ``value``: the quantity itself, as :mod:`models.metrics` defines it (``mmax`` for a peak),
  what a result reports and what judges feasibility;
- ``normalised``: a smooth form of ``value / limit`` that Ipopt can differentiate, ``<= 1``
  when feasible. Peaks are Kreisselmeier-Steinhauser aggregates ``KS(v) = max(v) +
  log(sum(exp(rho (v - max v))))/rho`` of the signal normalised by its limit (squared for
  ``|.|``), an upper bound of the true peak at most ``log(N)/rho`` above it (4 % of the limit
  at N = 5000, rho = 200); RMS values are exact.

The names are those of the metrics (:data:`models.metrics.METRIC_UNITS`), so the quantity a
tuning bounds is the metric a report shows, under the same name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca

from suspension_study.models.margins_symbolic import KS_RHO, ks_max
from suspension_study.models.metrics import (
    ACTUATOR_METRIC_UNITS,
    METRIC_DESCRIPTIONS,
    METRIC_UNITS,
)
from suspension_study.models.parameters import G, PlantParams


def ks_peak(v: ca.MX) -> ca.MX:
    """Kreisselmeier-Steinhauser smooth upper bound of max(v), v normalised.

    ``rho`` = :data:`models.margins_symbolic.KS_RHO`, the margins' aggregate.
    """
    return ks_max(v, KS_RHO)


#: Rows of the closed loop's outputs a quantity is computed from -> ``ca.MX`` rows.
Rows = dict[str, ca.MX]


@dataclass(frozen=True)
class Quantity:
    """One quantity a tuning can bound (module docstring).

    Attributes
    ----------
    name : str
        The metric's name (:data:`models.metrics.METRIC_UNITS`).
    signals : tuple of str
        Closed-loop outputs it reads.
    value : callable
        ``value(rows, params) -> MX``: the quantity, in the metric's unit.
    normalised : callable
        ``normalised(rows, params, limit) -> MX``: smooth, ``<= 1`` iff (up to the KS
        allowance) ``value <= limit``.
    """

    name: str
    signals: tuple[str, ...]
    value: Callable[[Rows, PlantParams], ca.MX]
    normalised: Callable[[Rows, PlantParams, float], ca.MX]

    @property
    def unit(self) -> str:
        """SI unit (of the metric)."""
        return {**METRIC_UNITS, **ACTUATOR_METRIC_UNITS}[self.name]

    @property
    def description(self) -> str:
        """One line (of the metric)."""
        return METRIC_DESCRIPTIONS.get(self.name) or _EXTRA_DESCRIPTIONS[self.name]


def _static(params: PlantParams) -> float:
    return (params.m_s + params.m_u) * G


def _unload(r: Rows, params: PlantParams) -> ca.MX:
    return params.k_t * r["tyre_defl"] / _static(params)


def _dyn_load(r: Rows, params: PlantParams) -> ca.MX:
    return r["dyn_tyre_load"] / _static(params)


def _rms(x: ca.MX) -> ca.MX:
    return ca.sqrt(ca.sum2(x**2) / x.shape[1])


_EXTRA_DESCRIPTIONS = {"max_pressure_ratio": "maximum of |p_L| / P_s"}

#: The table: name -> :class:`Quantity`.
QUANTITIES: dict[str, Quantity] = {
    q.name: q
    for q in (
        Quantity(
            "peak_susp_defl",
            ("susp_defl",),
            lambda r, p: ca.mmax(ca.fabs(r["susp_defl"])),
            lambda r, p, lim: ks_peak((r["susp_defl"] / lim) ** 2),
        ),
        Quantity(
            "rattle_space_use",
            ("susp_defl",),
            lambda r, p: ca.mmax(ca.fabs(r["susp_defl"])) / p.rattle_space,
            lambda r, p, lim: ks_peak((r["susp_defl"] / (lim * p.rattle_space)) ** 2),
        ),
        Quantity(
            "lift_off_ratio",
            ("tyre_defl",),
            lambda r, p: ca.mmax(_unload(r, p)),
            lambda r, p, lim: ks_peak(_unload(r, p) / lim),
        ),
        Quantity(
            "rms_dyn_tyre_load_ratio",
            ("dyn_tyre_load",),
            lambda r, p: _rms(_dyn_load(r, p)),
            lambda r, p, lim: _rms(_dyn_load(r, p)) / lim,
        ),
        Quantity(
            "peak_force",
            ("force",),
            lambda r, p: ca.mmax(ca.fabs(r["force"])),
            lambda r, p, lim: ks_peak((r["force"] / lim) ** 2),
        ),
        Quantity(
            "max_pressure_ratio",
            ("p_L",),
            lambda r, p: ca.mmax(ca.fabs(r["p_L"])) / p.P_s,
            lambda r, p, lim: ks_peak((r["p_L"] / (lim * p.P_s)) ** 2),
        ),
    )
}


def quantity(name: str) -> Quantity:
    """The quantity ``name`` of :data:`QUANTITIES`.

    Raises
    ------
    ValueError
        For a name that is not in the table (the message lists the allowed ones).
    """
    if name not in QUANTITIES:
        raise ValueError(
            f"bound: cannot bound {name!r} in a tuning (allowed: {', '.join(QUANTITIES)})"
        )
    return QUANTITIES[name]
