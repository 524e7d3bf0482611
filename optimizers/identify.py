"""Fitting plant parameters to a measured record with Ipopt, through the open-loop rollout.

The recorded road ``z_r`` and valve current ``i_v`` drive the plant of
:mod:`models.open_loop` (the closed loop with the controller replaced by the record). The
decision variables are ``theta = log(value/start)`` of the fitted parameters (bounds from
:data:`models.parameters.PARAM_BOUNDS`) and the plant state at the start of every shooting
segment (multiple shooting): the fitted part of the record is cut into segments of about
``segment`` seconds, each simulated from its own initial state, and continuity between
segments is an equality constraint. A poor start then cannot send a long simulation far
away from the record, and every segment's sensitivities stay short.

Cost: ``0.5 * sum_s w_s * mean_k((y_s,k - m_s,k)/rms(m_s))^2``, the weighted sum of squared
normalised RMS errors (NRMSE) of the fitted signals ``s`` over the fitted samples ``k``.

Hessian: Gauss-Newton, ``J^T J`` of the residual vector (the constraints' curvature is left
out, constrained Gauss-Newton). Confidence intervals: the same ``J``, computed by single
shooting over the fitted part at the result (parameters and initial state), gives the
covariance of ``theta`` as the sandwich ``H^-1 (sum_s v_s J_s^T J_s) H^-1`` with
``H = J^T J`` and ``v_s`` the residual variance of signal ``s`` (so weights that are not
the inverse noise variances still give honest intervals). It assumes white measurement
noise and a correct model structure: coloured noise or model error make the intervals too
narrow. 95 % intervals are ``value * exp(+-1.96 * std(theta))``.

Tyre contact: the model has the tyre law of the start set (``tyre``,
:data:`models.parameters.TYRES`). With the unilateral tyre (the default) the fit is solved in
two stages. The first uses the linear tyre, whose equations are smooth everywhere: in an
early iterate a shooting segment can start with the wheel in the air, where the unilateral
tyre's force and all its derivatives vanish, and Ipopt then wanders (from a poor start on a
10 s skyhook record it spent 200 iterations and reached a wrong point at the search bounds,
where the linear stage converges in 27). If the first stage's trajectory keeps a firm contact
the two laws are the same equations on it, and its result is the unilateral law's result;
otherwise a second stage refits with the unilateral law, starting from the first stage's
result. Firm contact: the contact force of the fitted trajectory stays above the unilateral
law's smooth corner (:data:`models.plant.CONTACT_BLEND` of the static load) by more than its
largest change over one sample among the neighbouring samples, so it stays above it at every
RK4 stage between samples too (at a minimum the change is small and the curvature over one
sample is bounded by the neighbours' changes).
Intervals and the reported time series are always those of the start set's law.
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pandas as pd

from suspension_study.models.open_loop import (
    OPEN_LOOP_OUTPUTS,
    OpenLoop,
    build_open_loop,
    open_loop_rollout,
    record_inputs,
    simulate_open_loop,
)
from suspension_study.models.parameters import (
    PARAM_BOUNDS,
    PARAM_NAMES,
    PARAM_UNITS,
    PlantParams,
)
from suspension_study.models.plant import CONTACT_BLEND
from suspension_study.models.simulator import compiler_available, jit_options
from suspension_study.optimizers.callback import IterationCallback

#: Signals a record may provide for fitting, in the default order.
FIT_SIGNALS: tuple[str, ...] = ("p_L", "force", "zs_ddot", "susp_defl", "zu_ddot")
#: Ipopt return statuses counted as converged.
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
Z95 = 1.959963984540054  #: two-sided 95 % quantile of the standard normal distribution
#: std(log value) above which a parameter is declared not identifiable: its 95 % interval
#: then spans more than a factor exp(1.96*0.35) = 2 either side of the estimate.
IDENTIFIABLE_STD_LOG = 0.35
#: Lag-1 autocorrelation of a residual above which it is reported as not white (white noise
#: gives 0 +- 1/sqrt(N), 0.02 for 2400 samples; fitting alpha alone with tau and k_v wrong
#: left a residual with 0.82-0.99 on a 3 s record).
WHITE_LAG1 = 0.5
#: NRMSE below which a fit is exact (noise-free record) and its residual is rounding only.
NRMSE_EXACT = 1e-6
#: A fitted record must cover at least this many periods of the plant's slowest oscillatory
#: mode (at the start parameters).
MIN_PERIODS = 5.0
#: Longest record fitted (samples; 100 s at 1 kHz): the multiple-shooting problem and its
#: derivatives grow linearly with the samples (benchmarks/bench_identify.py times it), and
#: far longer records end in an out-of-memory error after minutes.
MAX_RECORD_SAMPLES = 100_000


class IdentifyError(ValueError):
    """An identification that cannot be posed (one-line message naming the field)."""


@dataclass(frozen=True)
class Record:
    """A measured record, uniformly sampled (SI units).

    Attributes
    ----------
    t : numpy.ndarray
        Sample instants, s (N,), uniformly spaced.
    z_r : numpy.ndarray
        Road (or shaker) displacement, m (N,).
    i_v : numpy.ndarray
        Valve current, A (N,), held constant from each sample to the next.
    signals : mapping of name -> numpy.ndarray
        Measured outputs (names from :data:`FIT_SIGNALS`), each (N,).
    name : str
        Where the record comes from (file name).
    """

    t: np.ndarray
    z_r: np.ndarray
    i_v: np.ndarray
    signals: Mapping[str, np.ndarray]
    name: str = "record"

    @property
    def dt(self) -> float:
        """Sample spacing, s."""
        return float((self.t[-1] - self.t[0]) / (self.t.size - 1))

    @property
    def duration(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.t[-1] - self.t[0])


@dataclass(frozen=True)
class IdentifyProblem:
    """What to fit and how.

    Attributes
    ----------
    record : Record
    fit : tuple of str
        Names of the fitted parameters (from :data:`models.parameters.PARAM_NAMES`).
    start : PlantParams
        Start values of the fitted parameters and values of all the others.
    signals : tuple of str
        Fitted signals (each must be in the record).
    weights : mapping of str -> float
        Weight of each signal (default 1) on its normalised squared error.
    validation : float
        Fraction of the record at its end held out for validation (0 <= v < 1).
    segment : float
        Length of a shooting segment, s.
    n_sub : int
        RK4 sub-steps per sample.
    smooth : bool
        Smooth valve terms (see :mod:`models.plant`).
    bounds : mapping of str -> (float, float)
        Bounds replacing :data:`PARAM_BOUNDS` for some parameters.
    """

    record: Record
    fit: tuple[str, ...]
    start: PlantParams
    signals: tuple[str, ...]
    weights: Mapping[str, float] = field(default_factory=dict)
    validation: float = 0.2
    segment: float = 0.1
    n_sub: int = 4
    smooth: bool = True
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    def bounds_of(self, name: str) -> tuple[float, float]:
        """Search bounds of parameter ``name`` (SI units)."""
        return tuple(self.bounds.get(name, PARAM_BOUNDS[name]))  # type: ignore[return-value]

    def check(self) -> None:
        """Raise :class:`IdentifyError` naming the field if the problem cannot be posed."""
        if not self.fit:
            raise IdentifyError("fit: name at least one plant parameter")
        if self.record.t.size > MAX_RECORD_SAMPLES:
            raise IdentifyError(
                f"data: the record has {self.record.t.size} samples; identify fits at most "
                f"{MAX_RECORD_SAMPLES} (memory and time grow with the record)"
            )
        for name in self.fit:
            if name not in PARAM_NAMES:
                raise IdentifyError(
                    f"fit: unknown plant parameter {name!r} (allowed: {', '.join(PARAM_NAMES)})"
                )
        if len(set(self.fit)) != len(self.fit):
            raise IdentifyError("fit: a parameter is named twice")
        if not self.signals:
            raise IdentifyError(
                f"signals: the record has none of the fittable signals ({', '.join(FIT_SIGNALS)})"
            )
        for s in self.signals:
            if s not in FIT_SIGNALS:
                raise IdentifyError(
                    f"signals: unknown signal {s!r} (allowed: {', '.join(FIT_SIGNALS)})"
                )
            if s not in self.record.signals:
                raise IdentifyError(f"signals: {s} is not a column of the record")
        for s, w in self.weights.items():
            if s not in self.signals:
                raise IdentifyError(f"weights: {s} is not a fitted signal")
            if not (math.isfinite(w) and w > 0):
                raise IdentifyError(f"weights: weight of {s} must be > 0, got {w}")
        if not (0 <= self.validation < 1):
            raise IdentifyError(f"validation: must be in [0, 1), got {self.validation}")
        for name in self.fit:
            lo, hi = self.bounds_of(name)
            v = getattr(self.start, name)
            if not (0 < lo < hi):
                raise IdentifyError(f"bounds: {name} needs 0 < lower < upper, got {lo}, {hi}")
            if not (lo <= v <= hi):
                raise IdentifyError(
                    f"params.{name}: start value {v:g} {PARAM_UNITS[name]} is outside the "
                    f"identification bounds [{lo:g}, {hi:g}]"
                )
        n_fit = self.n_fit
        seg = max(1, round(self.segment / self.record.dt))
        if n_fit - 1 < seg:
            raise IdentifyError(
                f"segment: {self.segment:g} s is longer than the fitted part of the record"
            )
        for s in self.signals:
            m = np.asarray(self.record.signals[s][:n_fit], float)
            if not np.any(m != m[0]):
                raise IdentifyError(f"data: column {s} is constant over the fitted part")
        loop = build_open_loop(self.record.dt, self.n_sub, self.smooth)
        period = slowest_period(loop, self.start)
        fit_time = (n_fit - 1) * self.record.dt
        if fit_time < MIN_PERIODS * period:
            raise IdentifyError(
                f"data: the fitted part of the record is {fit_time:.3g} s, shorter than "
                f"{MIN_PERIODS:g} periods ({MIN_PERIODS * period:.3g} s) of the plant's slowest "
                f"mode ({1 / period:.3g} Hz)"
            )

    @property
    def n_fit(self) -> int:
        """Number of samples in the fitted part (the rest is validation)."""
        n = self.record.t.size
        return n - math.floor(self.validation * n)


@dataclass(frozen=True)
class ParameterEstimate:
    """One fitted parameter (SI units).

    Attributes
    ----------
    name, unit : str
    estimate, start : float
    ci95_low, ci95_high : float
        95 % confidence interval, never past the search bounds: an end that would reach
        past a bound is cut there (``ci95_truncated``); 0 and inf (cut to the bounds) when
        the parameter is not identifiable.
    std_log : float
        Standard deviation of log(estimate) (relative standard error for small values).
    lower, upper : float
        Search bounds.
    at_bound : bool
        The estimate is within 0.1 % (in log) of a bound: it is that bound, not an estimate
        (the record asks for a value the search did not allow), and its interval only says
        on which side of the bound the value lies.
    identifiable : bool
        ``std_log <= IDENTIFIABLE_STD_LOG``.
    ci95_truncated : str
        ``''``, or the ends of the interval cut at a search bound: ``low``, ``high``,
        ``both``.
    """

    name: str
    unit: str
    estimate: float
    start: float
    ci95_low: float
    ci95_high: float
    std_log: float
    lower: float
    upper: float
    at_bound: bool
    identifiable: bool
    ci95_truncated: str = ""

    @property
    def reported_as(self) -> str:
        """``estimate``, or ``bound`` when the value is a search bound (:attr:`at_bound`)."""
        return "bound" if self.at_bound else "estimate"


def interval_within(
    value: float, std_log: float, lower: float, upper: float
) -> tuple[float, float, str]:
    """The 95 % interval ``value * exp(+-1.96 std_log)`` cut to ``[lower, upper]``.

    Returns ``(low, high, truncated)`` with ``truncated`` naming the ends cut (``''``,
    ``low``, ``high``, ``both``); an unknown ``std_log`` (not finite) gives the bounds.
    """
    if math.isfinite(std_log):
        lo, hi = value * math.exp(-Z95 * std_log), value * math.exp(Z95 * std_log)
    else:
        lo, hi = 0.0, math.inf
    cut = [end for end, past in (("low", lo < lower), ("high", hi > upper)) if past]
    return max(lo, lower), min(hi, upper), "both" if len(cut) == 2 else "".join(cut)


@dataclass(frozen=True)
class IdentifyResult:
    """Outcome of an identification.

    Attributes
    ----------
    params : PlantParams
        The start set with the fitted values in place.
    estimates : tuple of ParameterEstimate
    correlation : numpy.ndarray
        Correlation matrix of the fitted parameters' logs (order ``estimates``).
    status : str
        Ipopt's return status.
    success : bool
        Converged with a finite cost.
    iterations : int
    wall_s : float
        Wall time of building and solving, s.
    cost_initial, cost_final : float
        Cost at the start and at the result (module docstring).
    nrmse_fit, nrmse_validation, nrmse_start : dict
        NRMSE per signal (RMS error over RMS of the measurement) on the fitted part and on
        the validation part at the result, and on the fitted part at the start (NaN when
        there is no validation part).
    residual_lag1 : dict
        Lag-1 autocorrelation of each signal's residual on the fitted part (about 0 for white
        measurement noise and a right model).
    warnings : list of str
        Identifiability and residual warnings.
    x0 : numpy.ndarray
        Estimated (scaled) plant state at the first sample.
    segments : int
        Number of shooting segments.
    timeseries : pandas.DataFrame
        ``t``, ``part`` ('fit' or 'validation') and per signal the measurement ``<s>``,
        the simulation at the result ``<s>_model`` and at the start ``<s>_start``.
    tyre : str
        Tyre law of the fitted model (the start set's, :data:`models.parameters.TYRES`).
    stages : tuple of str
        Tyre laws of the solves in order (module docstring): ``('linear',)`` or
        ``('linear', 'unilateral')``; ``iterations`` is their sum.
    min_contact_ratio : float
        Smallest tyre contact force over the static load on the fitted part at the result
        (1 at rest; 0 or below: the tyre left the road, or the linear tyre pulled on it).
    message : str
    """

    params: PlantParams
    estimates: tuple[ParameterEstimate, ...]
    correlation: np.ndarray
    status: str
    success: bool
    iterations: int
    wall_s: float
    cost_initial: float
    cost_final: float
    nrmse_fit: dict[str, float]
    nrmse_validation: dict[str, float]
    nrmse_start: dict[str, float]
    residual_lag1: dict[str, float]
    warnings: list[str]
    x0: np.ndarray
    segments: int
    timeseries: pd.DataFrame
    tyre: str
    stages: tuple[str, ...]
    min_contact_ratio: float
    message: str = ""

    def to_pandas(self) -> pd.DataFrame:
        """One row per fitted parameter (columns of :class:`ParameterEstimate`)."""
        return pd.DataFrame([e.__dict__ for e in self.estimates])

    def estimate(self, name: str) -> ParameterEstimate:
        """The estimate of parameter ``name``."""
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(name)


def slowest_period(loop: OpenLoop, params: PlantParams) -> float:
    """Period of the slowest oscillatory mode of the plant at rest, s (inf if none)."""
    lam = np.linalg.eigvals(loop.state_jacobian_at_rest(params))
    omega = np.abs(lam.imag[lam.imag > 1e-9])
    return float(2 * np.pi / omega.min()) if omega.size else math.inf


def _nrmse(model: np.ndarray, meas: np.ndarray) -> float:
    if meas.size == 0:
        return float("nan")
    return float(np.sqrt(np.mean((model - meas) ** 2)) / np.sqrt(np.mean(meas**2)))


class _Nlp:
    """The multiple-shooting NLP of a problem (symbols, scalings, solver)."""

    def __init__(
        self,
        prob: IdentifyProblem,
        loop: OpenLoop,
        x_start: np.ndarray,
        build_solver_parts: bool = True,
    ):
        rec = prob.record
        n_fit = prob.n_fit
        steps = n_fit - 1
        self.seg_len = max(1, round(prob.segment / rec.dt))
        self.m = max(1, steps // self.seg_len)
        self.k = self.m * self.seg_len  # fitted steps (a remainder < seg_len samples is dropped)
        self.nx = loop.nx
        self.nth = len(prob.fit)
        self.sig_idx = [OPEN_LOOP_OUTPUTS.index(s) for s in prob.signals]
        self.p_start = prob.start.to_vector()
        self.fit_idx = [PARAM_NAMES.index(n) for n in prob.fit]
        w = record_inputs(rec.z_r[: self.k + 1], rec.i_v[: self.k + 1])
        meas = np.vstack([np.asarray(rec.signals[s], float)[: self.k] for s in prob.signals])
        rms = np.sqrt(np.mean(meas**2, axis=1))
        wts = np.array([float(prob.weights.get(s, 1.0)) for s in prob.signals])
        self.row_scale = np.sqrt(wts / self.k) / rms  # residual r = row_scale*(y - m)
        self.meas, self.w = meas, w
        if not build_solver_parts:
            return
        # state scaling of the shooting variables: typical size of each state at the start
        xs = x_start[:, : self.k]
        self.x_scale = np.maximum(np.sqrt(np.mean(xs**2, axis=1)), 1e-6)
        self.x_scale = np.maximum(self.x_scale, 1e-3 * self.x_scale.max())
        self._build_residuals(loop)
        self._build_derivatives()
        self._build_box(prob, x_start)

    def _build_residuals(self, loop: OpenLoop) -> None:
        """The shooting segments mapped over the record, the weighted residuals ``r`` and
        the continuity gaps ``g`` in the decision vector ``z = [theta, scaled nodes]``."""
        th = ca.MX.sym("theta", self.nth)
        s = ca.MX.sym("s", self.nx, self.m)
        z = ca.vertcat(th, ca.vec(s))
        p = self.params_expr(th)
        seg = loop.step.mapaccum("segment", self.seg_len)
        xi = ca.MX.sym("xi", self.nx)
        wi = ca.MX.sym("wi", 3, self.seg_len)
        pi = ca.MX.sym("pi", len(PARAM_NAMES))
        xseg, yseg = seg(xi, wi, pi)
        one = ca.Function(
            "shoot",
            [xi, wi, pi],
            [xseg[:, -1], yseg[self.sig_idx, :]],
            ["x", "w", "p"],
            ["x_end", "y"],
        )
        shoot = one.map(self.m)
        scale = ca.DM(self.x_scale)
        s_phys = ca.diag(scale) @ s
        # the record enters as the NLP parameter (not as constants): the compiled code then
        # does not grow with the record, and JIT compilation takes seconds, not minutes
        ns = len(self.sig_idx)
        data = ca.MX.sym("data", (3 + ns) * self.k)
        w_sym = ca.reshape(data[: 3 * self.k], 3, self.k)
        m_sym = ca.reshape(data[3 * self.k :], ns, self.k)
        self.data = data
        self.data_value = np.concatenate([self.w.ravel("F"), self.meas.ravel("F")])
        x_end, y = shoot(s_phys, w_sym, p)
        # diagonal scaling matrices, not repmat: no constant grows with the record
        r = ca.vec(ca.diag(ca.DM(self.row_scale)) @ (y - m_sym))
        end = ca.vec(ca.diag(1 / scale) @ x_end[:, :-1])
        self.z, self.r, self.g = z, r, end - ca.vec(s[:, 1:])
        self._end = end

    def _build_derivatives(self) -> None:
        """The constraint Jacobian, the cost and the Gauss-Newton Hessian."""
        z, end = self.z, self._end
        # constraint Jacobian: d(end)/dz depends on each segment's own state and theta only
        # (9 forward directions); the -I of the next segment's state is added as a constant
        # (CasADi's colouring of the whole gap would need 15 directions)
        n_gap = self.nx * (self.m - 1)
        rows = list(range(n_gap))
        shift = ca.DM(
            ca.Sparsity.triplet(n_gap, z.numel(), rows, [self.nth + self.nx + i for i in rows]), 1.0
        )
        self.jac_g_x = ca.jacobian(end, z) - shift
        self.f = 0.5 * ca.sumsqr(self.r)
        self.lam_f = ca.MX.sym("lam_f")
        self.lam_g = ca.MX.sym("lam_g", self.g.numel())
        jac = ca.jacobian(self.r, z)
        self.hess = ca.triu(self.lam_f * (jac.T @ jac))
        self.cost_fn = ca.Function("identify_cost", [z, self.data], [self.f])

    def _build_box(self, prob: IdentifyProblem, x_start: np.ndarray) -> None:
        """The search box (log-ratio bounds of theta, free nodes) and the start."""
        lo = [
            math.log(prob.bounds_of(n)[0] / self.p_start[i])
            for n, i in zip(prob.fit, self.fit_idx, strict=True)
        ]
        hi = [
            math.log(prob.bounds_of(n)[1] / self.p_start[i])
            for n, i in zip(prob.fit, self.fit_idx, strict=True)
        ]
        self.lbz = np.concatenate([lo, np.full(self.nx * self.m, -np.inf)])
        self.ubz = np.concatenate([hi, np.full(self.nx * self.m, np.inf)])
        nodes = x_start[:, : self.k : self.seg_len] / self.x_scale[:, None]
        self.z0 = np.concatenate([np.zeros(self.nth), nodes.T.ravel()])

    def params_expr(self, th):
        """The full parameter vector with fitted entries ``start*exp(theta)``."""
        entries = [ca.MX(float(v)) for v in self.p_start]
        for j, i in enumerate(self.fit_idx):
            entries[i] = float(self.p_start[i]) * ca.exp(th[j])
        return ca.vertcat(*entries)

    def params_of(self, theta: np.ndarray) -> np.ndarray:
        p = self.p_start.copy()
        p[self.fit_idx] = self.p_start[self.fit_idx] * np.exp(theta)
        return p


#: Relative eigenvalue of the column-normalised Gauss-Newton Hessian below which its
#: eigenvector is a flat direction (the fitted signals do not change along it): the signals
#: then move 1e-4 as much along it as along a typical parameter. Measured: gamma with k_v
#: (a product but for the smooth valve sign) 2e-10; the weakest direction of alpha, tau,
#: k_v on a 3 s skyhook record 1e-2.
FLAT_EIGENVALUE = 1e-8


def _covariance(
    loop: OpenLoop, prob: IdentifyProblem, nlp: _Nlp, theta: np.ndarray, x0: np.ndarray
) -> tuple[np.ndarray, list[dict[str, float]]]:
    """Covariance of theta (sandwich, module docstring) and the flat directions.

    The Jacobian of the residuals with respect to theta and the initial state is that of a
    single-shooting rollout over the fitted part; its columns are normalised to unit length
    before the (pseudo-)inverse, so the flat test does not depend on units.
    """
    th = ca.MX.sym("theta", nlp.nth)
    x0s = ca.MX.sym("x0", nlp.nx)
    roll = open_loop_rollout(loop, nlp.k)
    _, y = roll(x0s, ca.DM(nlp.w), nlp.params_expr(th))
    res = (y[nlp.sig_idx, :] - ca.DM(nlp.meas)) * ca.repmat(ca.DM(nlp.row_scale), 1, nlp.k)
    r = ca.vec(res)  # column-major: the signal index varies fastest
    dec = ca.vertcat(th, x0s)
    fn = ca.Function("identify_jacobian", [dec], [r, ca.jacobian(r, dec)])
    rv, jv = fn(np.concatenate([theta, x0]))
    rv = np.asarray(rv).ravel()
    jv = np.asarray(ca.densify(jv))
    norms = np.linalg.norm(jv, axis=0)
    norms[norms == 0] = 1.0
    jn = jv / norms
    ns = len(prob.signals)
    dof = max(ns * nlp.k - jv.shape[1], 1) / (ns * nlp.k)
    h = jn.T @ jn
    meat = np.zeros_like(h)
    for j in range(ns):
        rows = slice(j, None, ns)
        var = np.mean(rv[rows] ** 2) / dof  # variance of one scaled residual of signal j
        meat += var * (jn[rows].T @ jn[rows])
    evals, evecs = np.linalg.eigh(h)
    flat = evals <= FLAT_EIGENVALUE * evals.max()
    keep = ~flat
    hinv = (evecs[:, keep] / evals[keep]) @ evecs[:, keep].T
    cov = (hinv @ meat @ hinv) / np.outer(norms, norms)
    cov_th = cov[: nlp.nth, : nlp.nth].copy()
    directions = []
    for v in evecs[:, flat].T:
        # a direction H cannot see carries no information: infinite variance, not zero
        comp = v[: nlp.nth] / norms[: nlp.nth]
        if np.linalg.norm(comp) == 0:
            continue
        comp = comp / np.linalg.norm(comp)
        big = np.abs(comp) > 1e-3
        cov_th[np.ix_(big, big)] = np.inf
        directions.append({prob.fit[i]: float(comp[i]) for i in np.flatnonzero(big)})
    return cov_th, directions


def _direction_text(direction: Mapping[str, float]) -> str:
    return " ".join(f"{c:+.2f}*log({n})" for n, c in direction.items())


def flat_directions(prob: IdentifyProblem) -> list[str]:
    """Combinations of the fitted parameters the signals cannot see, at the start values.

    A warning text per flat direction of the Gauss-Newton Hessian (moving the parameters
    along it leaves every fitted signal unchanged), empty if there is none.

    Raises
    ------
    IdentifyError
        If the problem cannot be posed.
    """
    prob.check()
    rec = prob.record
    loop = build_open_loop(rec.dt, prob.n_sub, prob.smooth, prob.start.tyre)
    x_init = loop.initial_state(float(rec.z_r[0]))
    xs, _ = simulate_open_loop(
        loop, rec.z_r[: prob.n_fit], rec.i_v[: prob.n_fit], prob.start, x_init
    )
    nlp = _Nlp(prob, loop, xs, build_solver_parts=False)
    _, dirs = _covariance(loop, prob, nlp, np.zeros(nlp.nth), x_init)
    return [
        f"{', '.join(d)} are not identifiable together from {', '.join(prob.signals)}: "
        f"the fitted signals do not change along {_direction_text(d)}"
        for d in dirs
    ]


class _Progress(IterationCallback):
    """Ipopt iteration callback: one line per iteration (cost, continuity gap)."""

    def __init__(self, nz: int, ng: int, stream=None):
        IterationCallback.__init__(self)
        self.nz, self.ng, self.k = nz, ng, 0
        self.stream = stream or sys.stdout
        self.construct("identify_progress", {})

    def eval(self, arg):
        g = np.asarray(arg[2]).ravel()
        gap = float(np.max(np.abs(g), initial=0.0))
        print(
            f"   iter {self.k:3d}  cost {float(arg[1]):.6e}  continuity gap {gap:.2e}",
            file=self.stream,
            flush=True,
        )
        self.k += 1
        return [0]


@contextlib.contextmanager
def _watch_interrupts():
    """Note a Ctrl-C that CasADi catches inside Ipopt (it ends the solve with a status)."""
    state = {"hit": False}

    def handler(signum, frame):
        state["hit"] = True
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread: nothing to watch
        yield state
        return
    try:
        yield state
    finally:
        signal.signal(signal.SIGINT, previous)


def _build_solver(nlp: _Nlp, opts: dict, jit: dict) -> ca.Function:
    """Ipopt with the Gauss-Newton Hessian and the cheap constraint Jacobian of ``nlp``.

    ``jit`` (JIT options or empty) applies to the functions Ipopt's CasADi interface builds
    (cost, gradient, constraints); the Hessian and constraint Jacobian given here stay in the
    virtual machine: compiling them took longer than it saved on 3-10 s records (measured
    29.7 s against 9.7 s in total for 3 s, 57.5 s against 35.8 s for 10 s).
    """
    jac_g = ca.Function(
        "nlp_jac_g", [nlp.z, nlp.data], [nlp.g, nlp.jac_g_x], ["x", "p"], ["g", "jac_g_x"]
    )
    hess_lag = ca.Function(
        "nlp_hess_l",
        [nlp.z, nlp.data, nlp.lam_f, nlp.lam_g],
        [nlp.hess],
        ["x", "p", "lam_f", "lam_g"],
        ["triu_hess_gamma_x_x"],
    )
    problem = {"x": nlp.z, "p": nlp.data, "f": nlp.f, "g": nlp.g}
    return ca.nlpsol(
        "identify", "ipopt", problem, {**opts, **jit, "jac_g": jac_g, "hess_lag": hess_lag}
    )


def _solver(nlp: _Nlp, opts: dict, jit: bool) -> ca.Function:
    if not (jit and compiler_available()):
        return _build_solver(nlp, opts, {})
    try:
        # CasADi's JIT writes its C source into the working directory: build in the temp dir
        with contextlib.chdir(tempfile.gettempdir()):
            return _build_solver(nlp, opts, jit_options("-O1"))
    except RuntimeError:
        # a compiler that cannot build this NLP costs speed, never the result
        return _build_solver(nlp, opts, {})


def _solve(
    nlp: _Nlp, z0: np.ndarray, opts: dict, print_level: int, jit: bool
) -> tuple[np.ndarray, float, str, int]:
    """One Ipopt solve of ``nlp`` from ``z0``: (result, cost, status, iterations).

    Raises KeyboardInterrupt after a Ctrl-C that CasADi turned into a solver status.
    """
    opts = dict(opts)
    if print_level == 1:
        opts["iteration_callback"] = _Progress(nlp.z.numel(), nlp.g.numel())
    solver = _solver(nlp, opts, jit)
    with _watch_interrupts() as interrupted:
        sol = solver(x0=z0, p=nlp.data_value, lbx=nlp.lbz, ubx=nlp.ubz, lbg=0.0, ubg=0.0)
    st = solver.stats()
    status = str(st["return_status"])
    if interrupted["hit"] or status == "User_Requested_Stop":
        # CasADi turns Ctrl-C inside Ipopt into a solver status: stop like any interrupted run
        raise KeyboardInterrupt
    return np.asarray(sol["x"]).ravel(), float(sol["f"]), status, int(st["iter_count"])


def _contact(
    loop: OpenLoop, prob: IdentifyProblem, p: np.ndarray, x0: np.ndarray
) -> tuple[float, bool]:
    """Smallest contact force over the static load on the fitted part, and whether the
    contact is firm (module docstring), for parameter vector ``p`` from state ``x0``."""
    rec = prob.record
    params = prob.start.with_values(**dict(zip(PARAM_NAMES, map(float, p), strict=True)))
    _, y = simulate_open_loop(loop, rec.z_r[: prob.n_fit], rec.i_v[: prob.n_fit], params, x0)
    ratio = 1.0 + y[OPEN_LOOP_OUTPUTS.index("dyn_tyre_load")] / params.static_tyre_load
    if not np.all(np.isfinite(ratio)):
        return float("nan"), False
    if ratio.size < 2:
        return float(ratio.min()), bool(ratio.min() >= CONTACT_BLEND)
    # between samples k and k+1 the force stays above the lower end less the largest change
    # over the neighbouring samples (which also covers the curvature at a minimum)
    d = np.abs(np.diff(ratio))
    pad = np.concatenate([d[:1], d, d[-1:]])
    local = np.maximum(np.maximum(pad[:-2], pad[1:-1]), pad[2:])
    lower = np.minimum(ratio[:-1], ratio[1:]) - local
    return float(ratio.min()), bool(lower.min() >= CONTACT_BLEND)


def identify(
    prob: IdentifyProblem,
    max_iter: int = 100,
    print_level: int = 0,
    max_time: float | None = None,
    jit: bool = False,
) -> IdentifyResult:
    """Fit ``prob.fit`` to ``prob.record`` (module docstring).

    Parameters
    ----------
    prob : IdentifyProblem
    max_iter : int
        Ipopt iteration limit.
    print_level : int
        0 silent; 1 one line per Ipopt iteration; 2 Ipopt's own output.
    max_time : float, optional
        Ipopt wall-time limit, s.
    jit : bool
        Compile the cost, its gradient and the constraints with the system C compiler
        (see :func:`_build_solver`; benchmarks/bench_identify.py measures both).

    Raises
    ------
    IdentifyError
        If the problem cannot be posed (message names the field).
    """
    t0 = time.perf_counter()
    prob.check()
    fit = _fit_in_stages(prob, max_iter, print_level, max_time, jit, t0)
    nlp, theta, x0, law = fit.nlp, fit.theta, fit.x0, prob.start.tyre
    loop = build_open_loop(prob.record.dt, prob.n_sub, prob.smooth, law)
    p_fit = nlp.params_of(theta)
    status, cost = fit.status, fit.cost
    success = status in SUCCESS_STATUSES and math.isfinite(cost)
    fitted = prob.start.with_values(
        name=f"identified-{prob.record.name}",
        **{n: float(p_fit[i]) for n, i in zip(prob.fit, nlp.fit_idx, strict=True)},
    )
    cov, dirs = _covariance(loop, prob, nlp, theta, x0)
    std = np.sqrt(np.clip(np.diag(cov), 0, np.inf))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    corr[~np.isfinite(corr)] = np.nan
    np.fill_diagonal(corr, 1.0)
    estimates, warnings = _estimates(prob, p_fit[nlp.fit_idx], std, corr)
    for d in dirs:
        warnings.append(
            f"flat direction: the fitted signals do not change along {_direction_text(d)}"
        )
    ts = _timeseries(loop, prob, nlp, fitted, x0, fit.x_init)
    nr_fit, nr_val, nr_start, lag1 = _fit_quality(prob, ts, warnings)
    message = "" if success else f"Ipopt did not converge ({status})"
    return IdentifyResult(
        params=fitted,
        estimates=tuple(estimates),
        correlation=corr,
        status=status,
        success=success,
        iterations=fit.iterations,
        wall_s=time.perf_counter() - t0,
        cost_initial=fit.cost_initial,
        cost_final=cost,
        nrmse_fit=nr_fit,
        nrmse_validation=nr_val,
        nrmse_start=nr_start,
        residual_lag1=lag1,
        warnings=warnings,
        x0=x0,
        segments=nlp.m,
        timeseries=ts,
        tyre=law,
        stages=fit.stages,
        min_contact_ratio=fit.min_contact_ratio,
        message=message,
    )


@dataclass
class _StagedFit:
    """The solution of :func:`_fit_in_stages`: the problem last solved and its optimum."""

    nlp: _Nlp
    theta: np.ndarray
    x0: np.ndarray
    x_init: np.ndarray
    status: str
    cost: float
    cost_initial: float
    iterations: int
    stages: tuple[str, ...]
    min_contact_ratio: float


def _fit_in_stages(
    prob: IdentifyProblem,
    max_iter: int,
    print_level: int,
    max_time: float | None,
    jit: bool,
    t0: float,
) -> _StagedFit:
    """Solve with the linear tyre, then again with the record's tyre law from that optimum
    when the fitted trajectory leaves firm contact (module docstring)."""
    rec = prob.record
    law = prob.start.tyre
    first = build_open_loop(rec.dt, prob.n_sub, prob.smooth, "linear")
    x_init = first.initial_state(float(rec.z_r[0]))
    xs_start, _ = simulate_open_loop(
        first, rec.z_r[: prob.n_fit], rec.i_v[: prob.n_fit], prob.start, x_init
    )
    if not np.all(np.isfinite(xs_start)):
        xs_start = np.repeat(x_init[:, None], prob.n_fit - 1, axis=1)
    opts = {
        "ipopt.max_iter": int(max_iter),
        "ipopt.print_level": 5 if print_level > 1 else 0,
        "ipopt.sb": "yes",
        "ipopt.tol": 1e-10,
        "ipopt.acceptable_tol": 1e-7,
        "ipopt.acceptable_iter": 5,
        "print_time": False,
    }
    if max_time is not None:
        opts["ipopt.max_wall_time"] = float(max_time)
    nlp = _Nlp(prob, first, xs_start)
    cost0 = float(nlp.cost_fn(nlp.z0, nlp.data_value))
    zopt, cost, status, iterations = _solve(nlp, nlp.z0, opts, print_level, jit)
    stages = ["linear"]
    theta, x0 = zopt[: nlp.nth], zopt[nlp.nth : nlp.nth + nlp.nx] * nlp.x_scale
    contact, firm = _contact(first, prob, nlp.params_of(theta), x0)
    if law != "linear" and not firm:
        if print_level == 1:
            print(
                f"   the tyre leaves firm contact (min contact force {contact:.3f} of static): "
                f"refitting with the {law} tyre",
                flush=True,
            )
        loop = build_open_loop(rec.dt, prob.n_sub, prob.smooth, law)
        nlp = _Nlp(prob, loop, xs_start)
        if max_time is not None:
            opts["ipopt.max_wall_time"] = max(float(max_time) - (time.perf_counter() - t0), 1.0)
        zopt, cost, status, more = _solve(nlp, zopt, opts, print_level, jit)
        iterations += more
        stages.append(law)
        theta, x0 = zopt[: nlp.nth], zopt[nlp.nth : nlp.nth + nlp.nx] * nlp.x_scale
        contact, _ = _contact(loop, prob, nlp.params_of(theta), x0)
    return _StagedFit(
        nlp, theta, x0, x_init, status, cost, cost0, iterations, tuple(stages), contact
    )


def _estimates(
    prob: IdentifyProblem, values: np.ndarray, std: np.ndarray, corr: np.ndarray
) -> tuple[list[ParameterEstimate], list[str]]:
    """The estimate of each fitted parameter with its 95 % interval, and the warnings: not
    identifiable (with its most correlated partner), at a search bound, interval cut."""
    estimates = []
    warnings = []
    for j, name in enumerate(prob.fit):
        lo, hi = prob.bounds_of(name)
        v = float(values[j])
        sd = float(std[j])
        at_bound = bool(min(abs(math.log(v / lo)), abs(math.log(hi / v))) < 1e-3)
        ok = bool(math.isfinite(sd) and sd <= IDENTIFIABLE_STD_LOG)
        ci_lo, ci_hi, cut = interval_within(v, sd, lo, hi)
        estimates.append(
            ParameterEstimate(
                name=name,
                unit=PARAM_UNITS[name],
                estimate=v,
                start=float(getattr(prob.start, name)),
                ci95_low=ci_lo,
                ci95_high=ci_hi,
                std_log=sd,
                lower=lo,
                upper=hi,
                at_bound=at_bound,
                identifiable=ok,
                ci95_truncated=cut,
            )
        )
        if not ok:
            partner = ""
            others = [k for k in range(len(prob.fit)) if k != j and np.isfinite(corr[j, k])]
            if others:
                k = max(others, key=lambda k: abs(corr[j, k]))
                partner = f"; most correlated with {prob.fit[k]} (r = {corr[j, k]:+.3f})"
            warnings.append(
                f"{name} is not identifiable from {', '.join(prob.signals)}: std(log {name}) = "
                f"{sd:.3g}, 95 % interval wider than a factor 2 either side{partner}"
            )
        unit = PARAM_UNITS[name]
        if at_bound:
            warnings.append(
                f"{name} ended at a search bound ({v:g} {unit}): that is the bound, not an "
                "estimate; the record asks for a value the search did not allow"
            )
        elif cut and ok:
            warnings.append(
                f"{name}: the 95 % interval reaches past the search bound"
                f"{'s' if cut == 'both' else ''} [{lo:g}, {hi:g}] {unit}; it is cut there "
                f"([{ci_lo:.6g}, {ci_hi:.6g}] {unit})"
            )
    return estimates, warnings


def _fit_quality(
    prob: IdentifyProblem, ts: pd.DataFrame, warnings: list[str]
) -> tuple[dict[str, float], dict[str, float], dict[str, float], dict[str, float]]:
    """NRMSE of the fit, the validation part and the start, and the residuals' lag-1
    autocorrelation, per fitted signal; a warning (appended) where the residuals are not
    white."""
    fit_mask = ts["part"] == "fit"
    nr_fit, nr_val, nr_start = {}, {}, {}
    for s in prob.signals:
        nr_fit[s] = _nrmse(ts[f"{s}_model"][fit_mask].to_numpy(), ts[s][fit_mask].to_numpy())
        nr_val[s] = _nrmse(ts[f"{s}_model"][~fit_mask].to_numpy(), ts[s][~fit_mask].to_numpy())
        nr_start[s] = _nrmse(ts[f"{s}_start"][fit_mask].to_numpy(), ts[s][fit_mask].to_numpy())
    lag1 = {}
    for s in prob.signals:
        e = (ts[f"{s}_model"] - ts[s])[fit_mask].to_numpy()
        lag1[s] = float(np.corrcoef(e[:-1], e[1:])[0, 1]) if np.std(e) > 0 else 0.0
        if nr_fit[s] > NRMSE_EXACT and lag1[s] > WHITE_LAG1:
            warnings.append(
                f"residuals of {s} are not white (lag-1 autocorrelation {lag1[s]:.2f}): the "
                "model does not explain the record (local minimum, model error) or the noise "
                "is coloured; the 95 % intervals assume white noise"
            )
    return nr_fit, nr_val, nr_start, lag1


def _timeseries(
    loop: OpenLoop,
    prob: IdentifyProblem,
    nlp: _Nlp,
    fitted: PlantParams,
    x0: np.ndarray,
    x_init: np.ndarray,
) -> pd.DataFrame:
    """Measured and simulated signals over the whole record (single shooting from x0)."""
    rec = prob.record
    _, y_fit = simulate_open_loop(loop, rec.z_r, rec.i_v, fitted, x0)
    _, y_start = simulate_open_loop(loop, rec.z_r, rec.i_v, prob.start, x_init)
    n = y_fit.shape[1]
    part = np.where(np.arange(n) < prob.n_fit - 1, "fit", "validation")
    data: dict[str, np.ndarray] = {"t": rec.t[:n], "part": part}
    for s in prob.signals:
        i = OPEN_LOOP_OUTPUTS.index(s)
        data[s] = np.asarray(rec.signals[s], float)[:n]
        data[f"{s}_model"] = y_fit[i]
        data[f"{s}_start"] = y_start[i]
    return pd.DataFrame(data)
