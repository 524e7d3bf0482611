"""Verdict on a tuned design: stability is never said alone, margins and damping go with it.

The numbers here are computed independently of the tuning constraints' frequency grid:
disk margins by :func:`models.linearize.fast_margins` (dense grid, peak refined), poles by
numpy (:func:`models.linearize.eigen_table`). A design is

- ``unstable`` if a pole of the linearised closed loop is on or outside the unit circle;
- ``fragile`` if a loop's disk margin is below the threshold or a pole is damped less than
  the threshold (the reasons are listed);
- ``robust`` otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.linearize import (
    eigen_table,
    fast_margins,
    linearise,
    loop_transfers,
    margin_grid,
)
from suspension_study.models.parameters import PlantParams

#: Thresholds used when the tuning did not constrain a quantity (the defaults of Limits).
DEFAULT_DISK_MARGIN = 0.3
DEFAULT_MIN_DAMPING = 0.1


@dataclass(frozen=True)
class MarginVerdict:
    """Margins, damping and the verdict of one design at one plant.

    Attributes
    ----------
    verdict : {'robust', 'fragile', 'unstable'}
    reasons : list of str
        Why fragile or unstable (empty when robust).
    disk_margin : dict
        Loop name -> disk margin (skew 0).
    gain_margin_db, phase_margin_deg : dict
        Loop name -> classical margins (None: no crossover).
    min_damping : float
        Smallest damping ratio of the closed-loop poles.
    max_abs_pole : float
        Largest |z| of the closed-loop poles.
    thresholds : dict
        ``disk_margin`` and ``min_damping`` thresholds used.
    """

    verdict: str
    reasons: list[str]
    disk_margin: dict[str, float]
    gain_margin_db: dict[str, float | None]
    phase_margin_deg: dict[str, float | None]
    min_damping: float
    max_abs_pole: float
    thresholds: dict[str, float]

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def summary(self) -> str:
        """One line: verdict, disk margins, damping, reasons."""
        dm = ", ".join(f"{k.replace('_loop', '')} {v:.4f}" for k, v in self.disk_margin.items())
        text = f"{self.verdict} (disk margin {dm or 'n/a'}; min damping {self.min_damping:.3f})"
        return text + (f": {'; '.join(self.reasons)}" if self.reasons else "")


def margin_verdict(
    loop: ClosedLoop,
    params: PlantParams,
    gains: dict[str, float],
    disk_margin: float | None = None,
    min_damping: float | None = None,
) -> MarginVerdict:
    """Margins and verdict of ``gains`` at ``params`` (module docstring).

    Parameters
    ----------
    disk_margin, min_damping : float, optional
        Thresholds (default :data:`DEFAULT_DISK_MARGIN`, :data:`DEFAULT_MIN_DAMPING`).
    """
    dm_min = DEFAULT_DISK_MARGIN if disk_margin is None else float(disk_margin)
    z_min = DEFAULT_MIN_DAMPING if min_damping is None else float(min_damping)
    gv = loop.controller.gain_vector(gains)
    model = linearise(loop, params, gv)
    table = eigen_table(model)
    zeta = float(table.zeta.min()) if len(table) else 1.0
    grid = margin_grid(loop.sample_time, 3000)
    dms, gms, pms = {}, {}, {}
    for name, lt in loop_transfers(loop, params, gv).items():
        m = fast_margins(lt, grid)
        dms[name], gms[name], pms[name] = (
            m["disk_margin"],
            m["gain_margin_db"],
            m["phase_margin_deg"],
        )
    reasons = []
    if not model.is_stable:
        reasons.append(f"pole at |z| = {model.max_abs_pole:.6f} >= 1")
    for name, v in dms.items():
        if v < dm_min:
            reasons.append(f"{name} disk margin {v:.4f} < {dm_min:g}")
    if zeta < z_min:
        reasons.append(f"min damping {zeta:.4f} < {z_min:g}")
    verdict = "unstable" if not model.is_stable else ("fragile" if reasons else "robust")
    return MarginVerdict(
        verdict=verdict,
        reasons=reasons,
        disk_margin={k: float(v) for k, v in dms.items()},
        gain_margin_db=gms,
        phase_margin_deg=pms,
        min_damping=zeta,
        max_abs_pole=float(model.max_abs_pole),
        thresholds={"disk_margin": dm_min, "min_damping": z_min},
    )


def verdict_at_plants(
    loop: ClosedLoop,
    plants: tuple[PlantParams, ...],
    gains: dict[str, float],
    disk_margin: float | None = None,
    min_damping: float | None = None,
) -> dict:
    """Counts of robust / fragile / unstable over several plants and the worst margins."""
    verdicts = [margin_verdict(loop, p, gains, disk_margin, min_damping) for p in plants]
    counts = {v: sum(x.verdict == v for x in verdicts) for v in ("robust", "fragile", "unstable")}
    worst_dm = min((min(x.disk_margin.values(), default=np.inf) for x in verdicts), default=np.inf)
    return {
        "plants": len(plants),
        **counts,
        "worst_disk_margin": float(worst_dm),
        "worst_min_damping": float(min(x.min_damping for x in verdicts)),
    }
