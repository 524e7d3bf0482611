"""The Monte Carlo run specification: what defines the numbers of a run, and its identity."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

from suspension_study.models import registry
from suspension_study.models.metrics import (
    ACTUATOR_METRIC_UNITS,
    MECH_POWER_METRIC_UNITS,
    METRIC_UNITS,
    POWER_METRIC_UNITS,
)
from suspension_study.study.errors import UserError
from suspension_study.study.montecarlo.sampling import (
    SAMPLERS,
    Scatter,
)
from suspension_study.study.runs import RunSettings
from suspension_study.study.scenarios import DEFAULT_SCENARIOS, SCENARIOS

#: Every metric of ``study simulate`` plus the actuator-use metrics of :mod:`study.runs`.
METRIC_NAMES: tuple[str, ...] = (
    *METRIC_UNITS,
    *ACTUATOR_METRIC_UNITS,
    *POWER_METRIC_UNITS,
    *MECH_POWER_METRIC_UNITS,
)


UNITS: dict[str, str] = {
    **METRIC_UNITS,
    **ACTUATOR_METRIC_UNITS,
    **POWER_METRIC_UNITS,
    **MECH_POWER_METRIC_UNITS,
}


STATUSES: tuple[str, ...] = ("ok", "unstable", "diverged", "failed")


#: Columns of the linearised-loop stability (from :func:`linearised_stability`).
STABILITY_COLUMNS: tuple[str, ...] = (
    "lin_stable",
    "lin_max_abs_pole",
    "lin_gain_margin_db",
    "lin_phase_margin_deg",
    "lin_status",
)


#: Pairwise comparisons, (controller, reference) on the same samples and scenario, are the
#: registry's :func:`models.registry.monte_carlo_pairs`.
PAIRWISE_METRICS: tuple[str, ...] = (
    "rms_body_acc",
    "iso2631_awk",
    "peak_susp_defl",
    "rms_tyre_defl",
)


CONVERGENCE_METRICS: tuple[str, ...] = ("rms_body_acc", "iso2631_awk")


CONVERGENCE_STEPS: tuple[int, ...] = (10, 20, 50)


CONFIDENCE = 0.95


N_BOOTSTRAP = 1000


RUN_FORMAT = "study-montecarlo-run/1"


@dataclass(frozen=True)
class MonteCarloSpec:
    """Everything that defines the numbers of a Monte Carlo run.

    Attributes
    ----------
    n : int
        Number of samples (``saltelli``: base sample; ``n * (D + 2)`` points are run).
    scatter : Scatter
    settings : RunSettings
        Nominal plant, dt, sub-steps, smooth/exact, JIT and gains per controller.
    sampler : str
        One of :data:`study.montecarlo.sampling.SAMPLERS`.
    seed : int
    controllers : tuple of str
    scenarios : tuple of str
        Names in :data:`SCENARIOS`.
    duration : float
        Simulated time per run, s.
    chunk_size : int or None
        Samples per chunk; ``None`` chooses ``clip(ceil(n_points / 64), 4, 64)``.
    """

    n: int
    scatter: Scatter
    settings: RunSettings
    sampler: str = "random"
    seed: int = 0
    controllers: tuple[str, ...] = field(default_factory=registry.compared_names)
    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS
    duration: float = 5.0
    chunk_size: int | None = None

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise UserError(
                f"sampler: unknown sampler {self.sampler!r} (allowed: {', '.join(SAMPLERS)})"
            )
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise UserError(f"n: must be an integer >= 1, got {self.n!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise UserError(f"seed: must be an integer >= 0, got {self.seed!r}")
        if not self.controllers:
            raise UserError("controllers: give at least one controller")
        for c in self.controllers:
            if c not in registry.compared_names():
                allowed = ", ".join(registry.compared_names())
                raise UserError(f"controllers: unknown controller {c!r} (allowed: {allowed})")
        if len(set(self.controllers)) != len(self.controllers):
            raise UserError("controllers: each controller may appear once")
        if not self.scenarios:
            raise UserError("scenarios: give at least one scenario")
        for s in self.scenarios:
            if s not in SCENARIOS:
                raise UserError(
                    f"scenarios: unknown scenario {s!r} (allowed: {', '.join(SCENARIOS)})"
                )
        if len(set(self.scenarios)) != len(self.scenarios):
            raise UserError("scenarios: each scenario may appear once")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise UserError(f"duration: must be > 0 s, got {self.duration!r}")
        if self.chunk_size is not None and (
            not isinstance(self.chunk_size, int) or self.chunk_size < 1
        ):
            raise UserError(f"chunk_size: must be an integer >= 1, got {self.chunk_size!r}")

    @property
    def n_steps(self) -> int:
        """Control periods per run, ``round(duration / dt)``."""
        return max(1, round(self.duration / self.settings.dt))

    def resolved_chunk_size(self, n_points: int) -> int:
        """Samples per chunk (the default depends on ``n_points`` only, not on workers)."""
        if self.chunk_size is not None:
            return self.chunk_size
        return int(min(64, max(4, math.ceil(n_points / 64))))


def _jsonable(obj: Any) -> Any:
    """Plain JSON types (for identities and comparisons)."""
    return json.loads(json.dumps(obj, default=lambda o: o.tolist() if hasattr(o, "tolist") else o))


def identity_hash(identity: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of a run identity."""
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


def identity_differences(stored: dict[str, Any], given: dict[str, Any]) -> list[str]:
    """Fields (dotted names) whose values differ, as ``name (stored X, given Y)``."""
    a, b = _flatten(stored), _flatten(given)
    out = []
    for key in sorted(set(a) | set(b)):
        if a.get(key, "<absent>") != b.get(key, "<absent>"):
            out.append(
                f"{key} (stored {a.get(key, '<absent>')!r}, given {b.get(key, '<absent>')!r})"
            )
    return out
