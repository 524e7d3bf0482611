"""Force tracking of the hydraulic actuator under the PI loop (paper Fig. 8)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from suspension_study.models.roads import Road
from suspension_study.models.simulator import SimResult
from suspension_study.study.errors import UserError
from suspension_study.study.runs import RunSettings, run_controller

#: The test signals: sine, square and sawtooth force commands.
SIGNALS: tuple[str, ...] = ("sine", "square", "sawtooth")


def force_command(kind: str, t: np.ndarray, amplitude: float, frequency: float) -> np.ndarray:
    """Force command (N) of a test signal at times ``t`` (s)."""
    from scipy import signal  # here: scipy.signal takes a second to import

    phase = 2 * np.pi * frequency * t
    if kind == "sine":
        return amplitude * np.sin(phase)
    if kind == "square":
        return amplitude * signal.square(phase)
    if kind == "sawtooth":
        return amplitude * signal.sawtooth(phase)
    raise ValueError(f"signal: unknown test signal {kind!r} (allowed: {', '.join(SIGNALS)})")


def tracking_metrics(res: SimResult, settle: float = 0.0) -> dict[str, float]:
    """RMS tracking error (N and relative to the command's RMS) and lag (s).

    The lag is the shift that maximises the cross-correlation of command and force (a
    positive lag means the force follows the command late). Samples before ``settle`` (s)
    are ignored.
    """
    from scipy import signal

    keep = res.t >= settle
    cmd = res["force_cmd"][keep]
    f = res["force"][keep]
    err = f - cmd
    dt = float(res.t[1] - res.t[0])
    cc = signal.correlate(f - f.mean(), cmd - cmd.mean(), mode="full")
    lags = signal.correlation_lags(f.size, cmd.size, mode="full")
    window = np.abs(lags) <= int(0.25 / dt)  # search within +-0.25 s
    lag = float(lags[window][np.argmax(cc[window])] * dt)
    rms_cmd = float(np.sqrt(np.mean(cmd**2)))
    rms_err = float(np.sqrt(np.mean(err**2)))
    return {
        "rms_error": rms_err,
        "rms_error_rel": rms_err / rms_cmd if rms_cmd > 0 else float("nan"),
        "peak_error": float(np.max(np.abs(err))),
        "lag": lag,
        "max_valve_current": float(np.max(np.abs(res["i_v"]))),
    }


def run_force_tracking(
    settings: RunSettings,
    duration: float = 3.0,
    amplitude: float = 1000.0,
    frequency: float = 1.0,
    settle: float = 1.0,
) -> dict[str, tuple[SimResult, dict[str, float]]]:
    """Drive the actuator (on the quarter car, flat road) with each test signal.

    Returns
    -------
    dict
        signal name -> (simulation result, tracking metrics).
    """
    n = round(duration / settings.dt)
    t = np.arange(n + 1) * settings.dt
    road = Road("flat", t, np.zeros_like(t), {"name": "flat"})
    out = {}
    for kind in SIGNALS:
        ref = force_command(kind, t, amplitude, frequency)
        res, _ = run_controller("force-tracking", road, settings, ref=ref)
        out[kind] = (res, tracking_metrics(res, settle))
    return out


@dataclass(frozen=True)
class ForceTrackingSpec:
    """The force-tracking test: command amplitude and frequency, run length, settling time.

    Attributes
    ----------
    amplitude : float
        Command amplitude, N.
    frequency : float
        Command frequency, Hz.
    duration : float
        Simulated time, s.
    settle : float
        The metrics ignore the first ``settle`` seconds (0 <= settle < duration).

    Raises
    ------
    UserError
        ``settle`` outside [0, duration).
    """

    amplitude: float = 1000.0
    frequency: float = 1.0
    duration: float = 3.0
    settle: float = 1.0

    def __post_init__(self) -> None:
        if self.settle < 0 or self.settle >= self.duration:
            raise UserError(f"settle: must be >= 0 s and below the duration, got {self.settle}")


@dataclass(frozen=True, eq=False)
class ForceTracking:
    """The PI force loop on each test signal.

    Attributes
    ----------
    spec : ForceTrackingSpec
    runs : dict
        Signal name (:data:`SIGNALS`) -> (simulation result, tracking metrics).
    """

    spec: ForceTrackingSpec
    runs: dict[str, tuple[SimResult, dict[str, float]]]

    @property
    def metrics(self) -> dict[str, dict[str, float]]:
        """Signal -> tracking metric -> value (N, s, A; relative error as a fraction)."""
        return {k: m for k, (_, m) in self.runs.items()}

    @property
    def gains(self) -> dict[str, float]:
        """The force loop's gains (``Kp``, ``Ki``, ...)."""
        return next(iter(self.runs.values()))[0].gains

    def to_pandas(self) -> pd.DataFrame:
        """One row per test signal (index ``signal``), one column per tracking metric."""
        return pd.DataFrame.from_dict(self.metrics, orient="index").rename_axis("signal")


def force_tracking(spec: ForceTrackingSpec, settings: RunSettings) -> ForceTracking:
    """Run the force-tracking test of ``spec`` (:func:`run_force_tracking`)."""
    runs = run_force_tracking(settings, spec.duration, spec.amplitude, spec.frequency, spec.settle)
    return ForceTracking(spec, runs)
