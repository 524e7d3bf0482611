"""Linear analysis of the closed loops: operating points, poles, margins, frequency responses.

The linear models are the CasADi Jacobians of the same discrete closed-loop step that
simulation and tuning use (:mod:`models.linearize`: discrete time at Ts, zero-order hold on
the valve current, road linearly interpolated between samples as in the simulator, valve
linearised at x_v = 0, p_L = 0 as the flow gain gamma*sqrt(P_s), learning frozen).

Operating points (:attr:`LinearSpec.at`):

- ``None`` (``initial``): ``loop.initial_state(0)``, everything at rest, learning states at
  their initial values; checked to be an equilibrium.
- a road name (``end-of:ROAD``): the controller is simulated on the default ROAD for
  :attr:`LinearSpec.duration` s; its learning states at the end are frozen, the plant, the PI
  integrator and the previous-sample states are reset to rest and then moved to the
  equilibrium of the loop with those frozen parameters over a flat road (Newton's method;
  with a learned rule base whose output at zero error is not zero, that equilibrium holds a
  small static force and body offset). Controllers without learning states use the initial
  point.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from suspension_study.models.catalog import make_loop
from suspension_study.models.controllers import ControllerError
from suspension_study.models.linearize import (
    PATH_UNITS,
    PATHS,
    LinearisationError,
    LinearModel,
    eigen_table,
    equilibrium,
    frequency_response,
    learning_states,
    linearise,
    loop_margins,
)
from suspension_study.study.errors import UserError
from suspension_study.study.runs import RunSettings, build_road, run_controller

#: Extra closed-loop outputs reported at the operating point when a controller has them.
OP_OUTPUTS = ("force", "force_cmd", "f_outer", "m_est", "q_est")


def frequency_grid(f_min: float, f_max: float, points: int, dt: float) -> np.ndarray:
    """Log-spaced frequencies (Hz), checked against the Nyquist frequency 0.5/dt.

    Raises
    ------
    UserError
        ``freq-max`` at or above Nyquist, or ``freq-min`` not below ``freq-max``.
    """
    nyquist = 0.5 / dt
    if f_max >= nyquist:
        raise UserError(f"freq-max: must be below the Nyquist frequency {nyquist:g} Hz")
    if f_min >= f_max:
        raise UserError(f"freq-min: must be below freq-max ({f_max:g} Hz), got {f_min:g}")
    return np.logspace(np.log10(f_min), np.log10(f_max), points)


@dataclass(frozen=True)
class LinearSpec:
    """What to linearise, where, and on which frequencies.

    Attributes
    ----------
    controllers : tuple of str
        Controller names of the registry.
    freq_hz : tuple of float
        Frequencies of the responses, Hz (:func:`frequency_grid`).
    paths : tuple of str
        Transfer paths of :data:`models.linearize.PATHS`.
    at : str or None
        ``None``: at rest with the initial learning state; a road name: the learning state
        at the end of a simulation on that road with its default settings.
    duration : float
        Length of that simulation, s.
    """

    controllers: tuple[str, ...]
    freq_hz: tuple[float, ...]
    paths: tuple[str, ...] = tuple(PATHS)
    at: str | None = None
    duration: float = 5.0

    @property
    def at_label(self) -> str:
        """``initial`` or ``end-of:ROAD`` (the command line's ``--at``)."""
        return "initial" if self.at is None else f"end-of:{self.at}"


@dataclass(frozen=True, eq=False)
class LinearAnalysis:
    """Everything the linear analysis finds for one controller.

    Attributes
    ----------
    name : str
    model : LinearModel
    poles : pandas.DataFrame
        :func:`models.linearize.eigen_table`.
    margins : dict
        :func:`models.linearize.loop_margins` (empty for the passive suspension).
    bode : pandas.DataFrame
        Long-format frequency responses.
    operating_point : dict
        How the operating point was chosen, its residual, and signals there.
    design : dict
        For a designed law (H-infinity, LQG): its record with the checks
        (:meth:`models.controllers.Derivation.describe`); empty otherwise.
    """

    name: str
    model: LinearModel
    poles: pd.DataFrame
    margins: dict
    bode: pd.DataFrame
    operating_point: dict
    design: dict = field(default_factory=dict)

    @property
    def verdict(self) -> str:
        """``stable`` or ``UNSTABLE`` with the largest |z|."""
        word = "stable" if self.model.is_stable else "UNSTABLE"
        return f"{word} (max |z| = {self.model.max_abs_pole:.6f})"

    def summary(self) -> dict:
        """JSON-able stability verdict, operating point and margins."""
        return {
            "stable": bool(self.model.is_stable),
            "max_abs_pole": float(self.model.max_abs_pole),
            "n_states": len(self.model.state_names),
            "states": list(self.model.state_names),
            "frozen_states": len(self.model.frozen),
            "operating_point": self.operating_point,
            "loops": self.margins,
            **({"design": self.design} if self.design else {}),
        }


@dataclass(frozen=True, eq=False)
class LinearStudy:
    """The linear analysis of several controllers.

    Attributes
    ----------
    spec : LinearSpec
    analyses : dict
        Controller name -> :class:`LinearAnalysis`.
    settings : RunSettings
    """

    spec: LinearSpec
    analyses: dict[str, LinearAnalysis]
    settings: RunSettings = field(repr=False)

    @property
    def poles(self) -> pd.DataFrame:
        """Every controller's poles (poles.csv)."""
        return pd.concat([r.poles for r in self.analyses.values()], ignore_index=True)

    @property
    def bode(self) -> pd.DataFrame:
        """Every controller's frequency responses, long format (bode.csv)."""
        return pd.concat([r.bode for r in self.analyses.values()], ignore_index=True)

    def margins_document(self) -> dict[str, Any]:
        """margins.json: the settings (``meta``) and each controller's summary."""
        return {
            "meta": {
                "params": self.settings.params.name,
                "dt": self.settings.dt,
                "at": self.spec.at_label,
                "model": "discrete closed loop at Ts, ZOH valve current, learning frozen",
                "null_means": "no crossover on the grid (infinite margin)",
                "path_units": {p: PATH_UNITS[p] for p in self.spec.paths},
            },
            **{n: r.summary() for n, r in self.analyses.items()},
        }

    def to_pandas(self) -> pd.DataFrame:
        """The poles of every controller (column ``controller``; poles.csv)."""
        return self.poles


def _loop(name: str, settings: RunSettings):
    return make_loop(
        name,
        settings.params,
        settings.dt,
        settings.n_sub,
        settings.smooth,
        sensors=settings.sensors.without_bias(),
    )


def operating_point(
    name: str, settings: RunSettings, road_name: str | None, duration: float
) -> tuple[np.ndarray | None, dict]:
    """The operating point of ``road_name`` for controller ``name`` and its description."""
    loop = _loop(name, settings)
    learned = learning_states(loop)
    if road_name is None or not learned:
        note = "initial" if road_name is None else f"initial (no learning states, {road_name})"
        return None, {"at": note}
    road = build_road(road_name, duration, settings.dt, {})
    res, _ = run_controller(name, road, settings)
    x_guess = loop.initial_state(0.0)
    idx = [loop.state_names.index(n) for n in learned]
    x_guess[idx] = res.states[idx, -1]
    gains = settings.gains.get(name)
    try:
        x_op = equilibrium(loop, settings.params, gains, x_guess)
    except LinearisationError as exc:
        raise UserError(f"at: end-of:{road_name}: {exc}") from None
    return x_op, {"at": f"end-of:{road_name}", "road": {"name": road.name, **road.settings}}


def analyse_controller(
    name: str,
    settings: RunSettings,
    freq_hz: np.ndarray,
    paths: tuple[str, ...] = tuple(PATHS),
    x_op: np.ndarray | None = None,
    op_info: dict | None = None,
) -> LinearAnalysis:
    """Linearise controller ``name`` and compute its poles, margins and responses.

    Parameters
    ----------
    x_op : numpy.ndarray, optional
        Full closed-loop operating point (default rest, initial learning state).

    Raises
    ------
    UserError
        Unknown controller or gain, an operating point that is not an equilibrium (the
        message gives the residual), an unknown path or frequencies beyond Nyquist.
    """
    try:
        loop = _loop(name, settings)
        gains = settings.gains.get(name)
        model = linearise(loop, settings.params, gains, x_op)
        margins = loop_margins(loop, settings.params, gains, model.x_op)
        bode = frequency_response(model, freq_hz, paths)
    except (LinearisationError, ControllerError) as exc:
        raise UserError(str(exc)) from None
    info = dict(op_info or {"at": "initial" if x_op is None else "given"})
    info["residual"] = model.residual
    op = model.operating_point()
    info["signals"] = {n: v for n, v in op["outputs"].items() if n in OP_OUTPUTS}
    info["states"] = op["states"]
    design = {}
    der = loop.controller.derivation
    if der is not None:
        values = {**loop.controller.default_gains(), **(gains or {})}
        design = der.describe(np.array([float(values[k]) for k in der.inputs]))
        design["scatter"] = scatter_stability(loop, settings, gains)
    return LinearAnalysis(name, model, eigen_table(model), margins, bode, info, design)


#: Plants of the scattered-stability record: the study's Monte Carlo points (default scatter,
#: its default sampler and seed, n = 500).
SCATTER_N = 500


def scatter_stability(loop, settings: RunSettings, gains: dict | None) -> dict[str, Any]:
    """Stability and disk margins of ``loop`` at the Monte Carlo's plants (linearised at rest).

    Returns
    -------
    dict
        ``n``, ``sampler``, ``seed``, ``stable`` (count), ``disk_margin_ok`` (stable with both
        disk margins >= 0.3, count), ``min_disk_margin`` (1).
    """
    from suspension_study.models.hinf import one_blas_thread
    from suspension_study.models.linearize import stability_summaries
    from suspension_study.study.montecarlo.sampling import draw_samples, load_scatter

    samples = draw_samples(load_scatter(None, settings.params), SCATTER_N, "random", 0)
    g = loop.gain_vector(gains, {n: 0.0 for n in loop.sensors.param_names if n.endswith(".bias")})
    with one_blas_thread():  # 500 small eigenproblems: threads only cost here
        res = stability_summaries(loop, samples.P, g)
    dm = np.where(np.isfinite(res.disk_margin), res.disk_margin, 0.0)
    return {
        "n": len(samples.P),
        "sampler": "random",
        "seed": 0,
        "scatter": "default",
        "stable": int(np.sum(res.stable)),
        "disk_margin_ok": int(np.sum(res.stable & (dm >= 0.3))),
        "min_disk_margin": float(np.min(dm)),
    }


def run_linear(spec: LinearSpec, settings: RunSettings) -> LinearStudy:
    """Linearise every controller of ``spec`` at its operating point.

    Raises
    ------
    UserError
        As :func:`analyse_controller`, and an end-of-road point that is not reached.
    RunFailed
        The simulation to an end-of-road point diverged.
    """
    freq = np.asarray(spec.freq_hz, dtype=float)
    analyses = {}
    for name in spec.controllers:
        x_op, info = operating_point(name, settings, spec.at, spec.duration)
        analyses[name] = analyse_controller(name, settings, freq, spec.paths, x_op, info)
    return LinearStudy(spec, analyses, settings)
