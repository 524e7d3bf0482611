"""Discrete-time controllers as CasADi Functions: PI force loop, skyhook, LQR, AF and AF-AFC.

Every controller is a :class:`Controller` whose ``step`` Function has the fixed argument
order ``(xc, y, ref, g) -> (xc_next, u, aux)``:

- ``xc``: controller state (integrators, previous samples, fuzzy parameters being learned);
- ``y``: measurements :data:`MEAS_NAMES` at the sample instant (SI units);
- ``ref``: the reference signal of the run (body displacement reference for AF1 in m, or the
  force command in N for force tracking);
- ``g``: the gain vector (order ``gain_names``), a symbolic input like the plant parameters;
- ``u``: valve current i_v (A); ``aux``: ``force_cmd`` (N) followed by ``extra_names``.

Force loop (``models.force_loop``): a PI on normalised signals plus load-flow compensation.
The PI acts on the force error over the force scale ``f_max`` (N) and outputs the valve
current over the current limit ``i_max`` (A)::

    e_n = (force_cmd - f_a')/f_max,   u_n = Kp*e_n + q + K_ff*i_ff/i_max,
    i_v = i_max*sat(u_n, -1, 1),      q <- clip(q + Ki*Ts*e_n, -1, 1)   (anti-windup)

with the load-flow feed-forward ``i_ff`` of :mod:`models.force_loop` (valve current that
supplies the flow the moving piston displaces, from the measured relative velocity,
relative acceleration and load pressure). By default ``K_ff = 1`` and ``Kp``, ``Ki`` come
from the design rule of :func:`models.force_loop.design_force_loop` for the nominal plant.
The paper's loop as printed is ``K_ff = 0, Kp = 1, Ki = 0.5``
(:data:`models.force_loop.PAPER_FORCE_LOOP`; with f_max = 2000 N and i_max = 0.1 A, Kp = 1
is 5e-5 A/N and Ki = 0.5 is in 1/s on the normalised error, MODEL_NOTES sec. 2); the
``*-paper`` controllers use it. The force command is saturated to +-f_max. ``sat`` is the
smooth C1 saturation of :mod:`models.smooth` (exact bounds, identity inside, quadratic blend
over 5 % of the range), used for the valve current, the force command, the fuzzy inputs and
the learning signals, so that the tuning cost is continuously differentiable; state clamps
(the integrator, the fuzzy projections) stay hard.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from suspension_study.models import fuzzy
from suspension_study.models.force_loop import PAPER_FORCE_LOOP, ForceLoopDesign, design_force_loop
from suspension_study.models.parameters import PlantParams, get_params
from suspension_study.models.plant import PLANT_OUTPUTS
from suspension_study.models.smooth import smooth_clip

#: Measurements available to every controller (plant outputs plus the road displacement).
MEAS_NAMES: tuple[str, ...] = (*PLANT_OUTPUTS, "z_r")


class ControllerError(ValueError):
    """A controller name or gain value a user gave is not allowed (one-line message)."""


@dataclass(frozen=True)
class GainSpec:
    """One controller gain.

    Attributes
    ----------
    name, unit, description : str
    default : float
        Nominal value.
    lower, upper : float
        Default tuning bounds.
    tunable : bool
        Tuned by ``study optimize`` unless a subset is chosen.
    positive : bool
        Whether the value must be > 0 (else >= 0 is allowed where ``nonnegative``).
    nonnegative : bool
        Whether the value must be >= 0.
    scale : {'log', 'linear'}
        How the optimizer scales this decision variable.
    derived : bool
        An entry computed from other gains by the controller's :class:`Derivation` (the
        matrices of a designed state-space law): part of the gain vector, never given by a
        user, never tuned directly nor written to a gains file.
    """

    name: str
    default: float
    unit: str
    description: str
    lower: float
    upper: float
    tunable: bool = True
    positive: bool = False
    nonnegative: bool = True
    scale: str = "log"
    derived: bool = False


class Derivation:
    """How a controller's derived gains follow from its design gains.

    A designed law (the H-infinity controller's realisation, the LQG's Kalman filter) is a
    set of numbers computed from a few design gains by a numerical design (``hinfsyn``, a
    Riccati equation), not by an expression CasADi can differentiate. The numbers are entries
    of the gain vector like any gain (the step stays a Function of a symbolic ``g``); this
    object computes them, numerically (:meth:`values`) and, for tuning, as a CasADi
    Function of the design gains being tuned with a central-difference Jacobian
    (:meth:`function`).

    Subclasses implement :meth:`values` (in coordinates that move smoothly with the design
    gains: the differences need one realisation of nearby designs) and set :attr:`fd_step`
    and :attr:`fd_order` (justified by their design's noise and smoothness).

    Attributes
    ----------
    inputs : tuple of str
        The design gains the derived entries depend on.
    outputs : tuple of str
        The derived gains, in the order :meth:`values` returns them.
    """

    #: Central-difference step per input, relative to ``max(|value|, fd_floor)``.
    fd_step: float = 1e-4
    #: Order of the central difference: 2 (two points) or 4 (four points, error O(h^4)).
    fd_order: int = 2
    #: Absolute floor of the finite-difference scale (inputs near zero).
    fd_floor: float = 1e-3

    def __init__(self, inputs: tuple[str, ...], outputs: tuple[str, ...]) -> None:
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        self._functions: dict[tuple, ca.Function] = {}
        self._jacobians: dict[tuple, np.ndarray] = {}

    def __getstate__(self) -> dict:
        # the CasADi Callbacks (and the cached Jacobians) stay in the process that made them:
        # a pickled controller (spawned or Dask workers) rebuilds them when it tunes
        return {**self.__dict__, "_functions": {}, "_jacobians": {}}

    def values(self, design: np.ndarray) -> np.ndarray:
        """The derived entries (order :attr:`outputs`) for the design gains ``design``."""
        raise NotImplementedError

    def describe(self, design: np.ndarray) -> dict:
        """A JSON-able record of the design at ``design`` (what the report shows)."""
        return {}

    def jacobian(self, design: np.ndarray, free: tuple[int, ...] | None = None) -> np.ndarray:
        """The derivative with respect to the inputs ``free`` (all by default).

        ``len(outputs) x len(free)``, by :meth:`_derivative` (:meth:`differences` unless a
        subclass knows better); the last few are cached.
        """
        design = np.asarray(design, float)
        free = tuple(range(len(self.inputs))) if free is None else tuple(free)
        key = (design.tobytes(), free)
        hit = self._jacobians.get(key)
        if hit is not None:
            return hit
        jac = self._derivative(design, free)
        if len(self._jacobians) > 8:
            self._jacobians.clear()
        self._jacobians[key] = jac
        return jac

    def _derivative(self, design: np.ndarray, free: tuple[int, ...]) -> np.ndarray:
        return self.differences(design, free)

    def differences(self, design: np.ndarray, free: tuple[int, ...]) -> np.ndarray:
        """Central differences of :meth:`values` of order :attr:`fd_order` (not cached)."""
        design = np.asarray(design, float)
        jac = np.zeros((len(self.outputs), len(free)))

        def at(j: int, step: float) -> np.ndarray:
            x = design.copy()
            x[j] += step
            return self.values(x)

        for col, j in enumerate(free):
            h = self.fd_step * max(abs(design[j]), self.fd_floor)
            d1 = (at(j, h) - at(j, -h)) / (2 * h)
            if self.fd_order == 4:
                d2 = (at(j, 2 * h) - at(j, -2 * h)) / (4 * h)
                d1 = (4 * d1 - d2) / 3  # Richardson: the h^2 terms cancel
            jac[:, col] = d1
        return jac

    def function(self, free: tuple[int, ...], fixed: np.ndarray) -> ca.Function:
        """``design[free] -> derived`` as a CasADi Function, the other inputs at ``fixed``.

        A :class:`casadi.Callback` whose Jacobian is :meth:`jacobian` (central differences);
        built once per ``(free, fixed)`` and kept alive by this object.
        """
        fixed = np.asarray(fixed, float)
        key = (tuple(free), fixed.tobytes())
        if key not in self._functions:
            self._functions[key] = _DerivationCallback(self, tuple(free), fixed)
        return self._functions[key]


class _DerivationCallback(ca.Callback):
    """A :class:`Derivation` as a CasADi Function of its free inputs (FD Jacobian)."""

    def __init__(self, derivation: Derivation, free: tuple[int, ...], fixed: np.ndarray) -> None:
        ca.Callback.__init__(self)
        self.derivation = derivation
        self.free = free
        self.fixed = fixed
        self._jac: ca.Callback | None = None
        self.construct(f"derive_{id(self):x}", {})

    def full(self, z) -> np.ndarray:
        """The full input vector from the free entries ``z``."""
        x = self.fixed.copy()
        x[list(self.free)] = np.array(z, dtype=float).ravel()
        return x

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(len(self.free), 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(len(self.derivation.outputs), 1)

    def eval(self, arg):
        return [ca.DM(self.derivation.values(self.full(arg[0])))]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _DerivationJacobian(self, name, opts)
        return self._jac


class _DerivationJacobian(ca.Callback):
    """``(free inputs, derived) -> d derived / d free`` by central differences."""

    def __init__(self, parent: _DerivationCallback, name: str, opts: dict) -> None:
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, opts)

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i):
        n = len(self.parent.free) if i == 0 else len(self.parent.derivation.outputs)
        return ca.Sparsity.dense(n, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(len(self.parent.derivation.outputs), len(self.parent.free))

    def eval(self, arg):
        x = self.parent.full(arg[0])
        return [ca.DM(self.parent.derivation.jacobian(x, self.parent.free))]


def default_design(ts: float = 1e-3, params: PlantParams | None = None) -> ForceLoopDesign:
    """The force-loop design for ``params`` (default: the ``paper`` set) at period ``ts``."""
    return design_force_loop(params or get_params("paper"), ts)


#: Tuning range of the PI gains: a factor of the designed values either way. Far outside it
#: the force loop leaves the region its linearised margins describe: at 24 times the designed
#: Kp (AF, paper set) the valve saturates into a chaotic cycle whose sensitivities overflow
#: and Ipopt stops with Invalid_Number_Detected (docs/MODEL.md, tuning).
PI_RANGE = 4.0


def force_loop_specs(design: ForceLoopDesign, paper: bool = False) -> list[GainSpec]:
    """Gains of the force loop of ``design``; ``paper``: the paper's loop (K_ff 0, Kp 1, Ki 0.5).

    Every active controller appends these to its own gains; :func:`force_loop` reads them.
    """
    kp = PAPER_FORCE_LOOP["Kp"] if paper else design.Kp
    ki = PAPER_FORCE_LOOP["Ki"] if paper else design.Ki
    k_ff = PAPER_FORCE_LOOP["K_ff"] if paper else design.K_ff
    return [
        GainSpec(
            "Kp",
            kp,
            "1",
            "PI proportional gain (normalised)",
            kp / PI_RANGE,
            kp * PI_RANGE,
            positive=True,
        ),
        GainSpec("Ki", ki, "1/s", "PI integral gain (normalised)", ki / PI_RANGE, ki * PI_RANGE),
        GainSpec(
            "f_max",
            design.f_max,
            "N",
            "force scale and command limit",
            100.0,
            5000.0,
            tunable=False,
            positive=True,
        ),
        GainSpec(
            "i_max",
            design.i_max,
            "A",
            "valve current limit",
            1e-3,
            1.0,
            tunable=False,
            positive=True,
        ),
        GainSpec(
            "K_ff",
            k_ff,
            "1",
            "weight of the load-flow compensation (1 on, 0 off)",
            0.0,
            1.5,
            tunable=False,
            scale="linear",
        ),
        GainSpec(
            "ff_flow",
            design.ff_flow,
            "A Pa^0.5 s/m",
            "compensation flow gain alpha*A/(gamma*k_v)",
            1e-3,
            1e6,
            tunable=False,
            positive=True,
        ),
        GainSpec(
            "ff_leak",
            design.ff_leak,
            "m/(s Pa)",
            "compensation leakage term beta/(alpha*A)",
            0.0,
            1.0,
            tunable=False,
        ),
        GainSpec(
            "ff_lead",
            design.ff_lead,
            "s",
            "compensation lead tau + Ts/2",
            0.0,
            1.0,
            tunable=False,
        ),
        GainSpec(
            "ff_P_s",
            design.P_s,
            "Pa",
            "supply pressure assumed by the compensation",
            1e5,
            1e9,
            tunable=False,
            positive=True,
        ),
    ]


@dataclass(frozen=True, eq=False)
class Controller:
    """A compiled discrete-time controller (see module docstring).

    Attributes
    ----------
    name : str
    gains : tuple of GainSpec
    state_names : tuple of str
    x0 : numpy.ndarray
        Initial controller state.
    extra_names : tuple of str
        Names of the auxiliary outputs after ``force_cmd``.
    step : casadi.Function or None
        ``(xc, y, ref, g) -> (xc_next, u, aux)``; ``None`` for the passive suspension.
    sample_time : float
        Control period Ts, s.
    """

    name: str
    gains: tuple[GainSpec, ...]
    state_names: tuple[str, ...]
    x0: np.ndarray
    extra_names: tuple[str, ...]
    step: ca.Function | None
    sample_time: float
    info: dict = field(default_factory=dict)
    derivation: Derivation | None = None

    @property
    def gain_names(self) -> tuple[str, ...]:
        """Names of the gain vector entries, in order (derived entries included)."""
        return tuple(s.name for s in self.gains)

    @property
    def user_gains(self) -> tuple[GainSpec, ...]:
        """The gains a user sets (every gain but the derived entries)."""
        return tuple(s for s in self.gains if not s.derived)

    def derived_values(self, values: dict[str, float]) -> dict[str, float]:
        """The derived entries for the user gains ``values`` (empty without a derivation)."""
        if self.derivation is None:
            return {}
        design = np.array([float(values[n]) for n in self.derivation.inputs])
        out = self.derivation.values(design)
        return dict(zip(self.derivation.outputs, map(float, out), strict=True))

    def symbolic_gain_vector(self, values: dict) -> ca.MX:
        """The gain vector from user gains that may be CasADi symbols (tuning).

        Derived entries follow through :meth:`Derivation.function` when one of its inputs is
        a symbol, as numbers otherwise.
        """
        values = dict(values)
        if self.derivation is not None:
            ins = [values[n] for n in self.derivation.inputs]
            free = tuple(i for i, v in enumerate(ins) if not isinstance(v, numbers.Real))
            if not free:
                values.update(self.derived_values(values))
            else:
                fixed = np.array([0.0 if i in free else float(v) for i, v in enumerate(ins)])
                fun = self.derivation.function(free, fixed)
                out = fun(ca.vertcat(*[ins[i] for i in free]))
                values.update({n: out[i] for i, n in enumerate(self.derivation.outputs)})
        return ca.vertcat(*[values[n] for n in self.gain_names])

    @property
    def nxc(self) -> int:
        """Number of controller states."""
        return len(self.state_names)

    def default_gains(self) -> dict[str, float]:
        """Nominal gains by name (the user gains; derived entries follow from them)."""
        return {s.name: float(s.default) for s in self.user_gains}

    def gain_vector(self, gains: dict[str, float] | None = None) -> np.ndarray:
        """Gain vector from defaults updated by ``gains`` (validated).

        Derived entries are computed from the user gains; ``gains`` may hold them (a gain
        vector turned into a dict and back) only with the values they follow from.
        """
        values = self.default_gains()
        given_derived = {}
        derived_names = {s.name for s in self.gains if s.derived}
        for k, v in (gains or {}).items():
            if k in derived_names:
                given_derived[k] = v
                continue
            if k not in values:
                allowed = ", ".join(values) or "none"
                raise ControllerError(
                    f"{k}: unknown gain for controller {self.name!r} (allowed: {allowed})"
                )
            values[k] = v
        spec = {s.name: s for s in self.gains}
        for k, v in values.items():
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not np.isfinite(v):
                raise ControllerError(f"{k}: gain must be a finite number, got {v!r}")
            unit = "" if spec[k].unit == "1" else f" {spec[k].unit}"
            if spec[k].positive and v <= 0:
                raise ControllerError(f"{k}: gain must be > 0{unit}, got {v}")
            if spec[k].nonnegative and v < 0:
                raise ControllerError(f"{k}: gain must be >= 0{unit}, got {v}")
        if derived_names:
            derived = self.derived_values(values)
            for k, v in given_derived.items():
                ok = isinstance(v, numbers.Real) and not isinstance(v, bool)
                if not ok or not np.isclose(float(v), derived[k], rtol=1e-9, atol=1e-12):
                    inputs = ", ".join(self.derivation.inputs) if self.derivation else ""
                    raise ControllerError(
                        f"{k}: a derived entry of controller {self.name!r}, computed from "
                        f"{inputs}; set those instead"
                    )
            values.update(derived)
        return np.array([float(values[s.name]) for s in self.gains])


def _clip(v, lo, hi):
    return ca.fmin(ca.fmax(v, lo), hi)


def _named(vec, names):
    return {n: vec[i] for i, n in enumerate(names)}


def load_flow_current(y, g):
    """Valve current ``i_ff`` (A) that feeds the flow of the moving piston (models.force_loop).

    ``y`` are the named measurements, ``g`` the named gains.
    """
    v_rel = y["zs_dot"] - y["zu_dot"]
    a_rel = y["zs_ddot"] - y["zu_ddot"]
    q_dem = v_rel + g["ff_lead"] * a_rel + g["ff_leak"] * y["p_L"]
    sgn = ca.tanh(q_dem / FF_SIGN_WIDTH)
    d = g["ff_P_s"] - sgn * y["p_L"]
    floor = FF_ROOT_FLOOR * g["ff_P_s"]
    root = ca.sqrt(0.5 * (d + ca.sqrt(d * d + floor * floor)))
    return g["ff_flow"] * q_dem / root


#: m/s: width of the smooth sign of the demanded flow in the compensation.
FF_SIGN_WIDTH = 1e-3
#: The compensation's square root of the valve pressure drop is floored smoothly at
#: sqrt(FF_ROOT_FLOOR*P_s/2) so that it never divides by zero near |p_L| = P_s.
FF_ROOT_FLOOR = 0.1


def force_loop(force_cmd, y, q_int, g, ts):
    """PI force loop with load-flow compensation (module docstring), symbolic.

    Parameters
    ----------
    force_cmd : casadi.SX
        Force command of the outer law, N.
    y, g : dict
        Named measurements (:data:`MEAS_NAMES`, SI units) and named gains (at least those of
        :func:`force_loop_specs`).
    q_int : casadi.SX
        PI integrator state (normalised).
    ts : float
        Control period, s.

    Returns
    -------
    (i_v, q_next, f_cmd)
        Valve current A, next integrator state, saturated command N.
    """
    f_cmd = smooth_clip(force_cmd, -g["f_max"], g["f_max"])
    e_n = (f_cmd - y["force"]) / g["f_max"]
    u_n = g["Kp"] * e_n + q_int + g["K_ff"] * load_flow_current(y, g) / g["i_max"]
    i_v = g["i_max"] * smooth_clip(u_n, -1, 1)
    q_next = _clip(q_int + g["Ki"] * ts * e_n, -1, 1)
    return i_v, q_next, f_cmd


def _build(
    name, specs, state_names, x0, extra_names, outer, ts, info=None, derivation=None
) -> Controller:
    """Assemble a controller from an outer law ``outer(xc, y, ref, g) -> (f_cmd, xc_next, extra)``.

    The last controller state is always the PI integrator ``q_pi``.
    """
    nxc = len(state_names)
    xc = ca.SX.sym("xc", nxc)
    y = ca.SX.sym("y", len(MEAS_NAMES))
    ref = ca.SX.sym("ref")
    g = ca.SX.sym("g", len(specs))
    gn = _named(g, [s.name for s in specs])
    yn = _named(y, MEAS_NAMES)
    f_cmd, xc_outer_next, extra = outer(xc, yn, ref, gn)
    i_v, q_next, f_cmd_sat = force_loop(f_cmd, yn, xc[nxc - 1], gn, ts)
    xc_next = ca.vertcat(xc_outer_next, q_next) if nxc > 1 else q_next
    aux = ca.vertcat(f_cmd_sat, *extra)
    step = ca.Function(
        f"{name.replace('-', '_')}_step",
        [xc, y, ref, g],
        [xc_next, i_v, aux],
        ["xc", "y", "ref", "g"],
        ["xc_next", "u", "aux"],
    )
    return Controller(
        name=name,
        gains=tuple(specs),
        state_names=tuple(state_names),
        x0=np.asarray(x0, dtype=float),
        extra_names=tuple(extra_names),
        step=step,
        sample_time=ts,
        info=info or {},
        derivation=derivation,
    )


def build_controller(
    name: str,
    law: Callable[..., Any],
    gains: Sequence[GainSpec] = (),
    *,
    ts: float = 1e-3,
    params: PlantParams | None = None,
    design: ForceLoopDesign | None = None,
    states: Sequence[str] = (),
    x0: Sequence[float] | None = None,
    outputs: Sequence[str] = (),
    info: dict | None = None,
) -> Controller:
    """A controller from an outer law and its gains, behind the package's force loop.

    The law gives the force command; the PI force loop with load-flow compensation
    (:func:`force_loop`, designed on ``params`` at ``ts``) turns it into the valve current,
    exactly as in the built-in active controllers. Registered with
    :func:`models.registry.register_controller`, the controller runs in every command.

    Parameters
    ----------
    name : str
        The controller's name (as registered).
    law : callable
        ``law(y, g, xc)``, symbolic: ``y`` the named measurements (:data:`MEAS_NAMES`, SI
        units, e.g. ``y["zu_dot"]`` the wheel velocity in m/s) and ``y["ref"]`` the run's
        reference signal; ``g`` the named gains (``gains`` and the force loop's); ``xc`` the
        law's own states (a CasADi column of ``len(states)``, empty without ``states``).
        Returns the force command (N), or, with ``states`` or ``outputs``, a tuple
        ``(force_cmd, xc_next, extras)``: the next states (same length as ``states``) and one
        expression per name of ``outputs``.
    gains : sequence of GainSpec
        The law's gains (defaults, units, tuning bounds); the force loop's
        (:func:`force_loop_specs`) are appended.
    ts : float
        Control period, s.
    params : PlantParams, optional
        Nominal plant the force loop is designed on (default: the ``paper`` set); ignored
        when ``design`` is given.
    design : ForceLoopDesign, optional
        The force-loop design (default ``design_force_loop(params, ts)``).
    states : sequence of str
        Names of the law's states (the force loop's integrator ``q_pi`` is appended).
    x0 : sequence of float, optional
        Initial values of ``states`` (default zeros).
    outputs : sequence of str
        Names of the law's extra outputs (recorded after ``force_cmd`` in every run).
    info : dict, optional
        JSON-able description of the design (the report shows it).

    Returns
    -------
    Controller

    Raises
    ------
    ControllerError
        For a gain name that is the force loop's or given twice, a state count that does
        not match ``x0``, or a law that returns the wrong shape.

    Examples
    --------
    A groundhook damper, ``force_cmd = -c_gh*zu_dot``::

        def groundhook(params, ts):
            gain = GainSpec("c_gh", 2000.0, "N s/m", "groundhook damping", 10.0, 2e4)
            law = lambda y, g, xc: -g["c_gh"] * y["zu_dot"]
            return build_controller("groundhook", law, [gain], ts=ts, params=params)
    """
    design = design or design_force_loop(params or get_params("paper"), ts)
    loop = force_loop_specs(design)
    own = [s.name for s in gains]
    if not all(isinstance(s, GainSpec) for s in gains):
        raise ControllerError("gains: must be a sequence of GainSpec")
    clash = sorted({n for n in own if own.count(n) > 1} | (set(own) & {s.name for s in loop}))
    if clash:
        raise ControllerError(
            f"gains: {', '.join(clash)} given twice or a gain of the force loop "
            f"({', '.join(s.name for s in loop)})"
        )
    states = tuple(states)
    outputs = tuple(outputs)
    x0 = np.zeros(len(states)) if x0 is None else np.asarray(x0, dtype=float).ravel()
    if x0.size != len(states):
        raise ControllerError(f"x0: {x0.size} values for {len(states)} states")
    n_own = len(states)

    def outer(xc, y, ref, g):
        out = law({**y, "ref": ref}, g, xc[0:n_own])
        if not states and not outputs and not isinstance(out, tuple):
            return out, ca.SX(0, 1), []
        if not isinstance(out, tuple) or len(out) != 3:
            raise ControllerError(
                f"law: controller {name!r} has states or outputs, so its law must return "
                "(force_cmd, xc_next, extras)"
            )
        f_cmd, xc_next, extras = out
        xc_next = ca.SX(0, 1) if not states else ca.vertcat(xc_next)
        if xc_next.numel() != n_own:
            raise ControllerError(f"law: returned {xc_next.numel()} next states for {n_own}")
        if len(extras) != len(outputs):
            raise ControllerError(f"law: returned {len(extras)} extras for outputs {outputs}")
        return f_cmd, xc_next, list(extras)

    return _build(
        name,
        [*gains, *loop],
        (*states, "q_pi"),
        np.concatenate([x0, [0.0]]),
        outputs,
        outer,
        ts,
        info,
    )


def passive(ts: float = 1e-3) -> Controller:
    """The passive suspension: no actuator, no controller."""
    return Controller("passive", (), (), np.zeros(0), (), None, ts)


def force_tracking(
    ts: float = 1e-3, design: ForceLoopDesign | None = None, paper: bool = False
) -> Controller:
    """The force loop alone, tracking the run's reference signal as force command (N).

    Parameters
    ----------
    ts : float
        Control period, s.
    design : ForceLoopDesign, optional
        Designed force loop (default :func:`default_design`).
    paper : bool
        The paper's loop as printed (no compensation, Kp = 1, Ki = 0.5).
    """
    design = design or default_design(ts)

    def outer(xc, y, ref, g):
        return ref, ca.SX(0, 1), []

    name = "force-tracking-paper" if paper else "force-tracking"
    return _build(name, force_loop_specs(design, paper), ("q_pi",), [0.0], (), outer, ts)


def skyhook(ts: float = 1e-3, design: ForceLoopDesign | None = None) -> Controller:
    """Skyhook damper ``force_cmd = -c_sky*zs_dot`` with the force loop."""
    design = design or default_design(ts)
    specs = [
        GainSpec("c_sky", 2500.0, "N s/m", "skyhook damping", 10.0, 2e4, positive=True),
        *force_loop_specs(design),
    ]

    def outer(xc, y, ref, g):
        return -g["c_sky"] * y["zs_dot"], ca.SX(0, 1), []

    return _build("skyhook", specs, ("q_pi",), [0.0], (), outer, ts)


LQR_STATE_NAMES = ("susp_defl", "zs_dot", "tyre_defl", "zu_dot")


def lqr(
    k_gain: np.ndarray,
    ts: float = 1e-3,
    info: dict | None = None,
    design: ForceLoopDesign | None = None,
) -> Controller:
    """State feedback ``force_cmd = -K [zs - zu, zs_dot, zu - z_r, zu_dot]`` with the force loop.

    Parameters
    ----------
    k_gain : numpy.ndarray
        The gain row (N/m, N s/m, N/m, N s/m), normally from :func:`models.lqr.lqr_design`.
    """
    design = design or default_design(ts)
    k_gain = np.asarray(k_gain, dtype=float).ravel()
    units = ("N/m", "N s/m", "N/m", "N s/m")
    specs = []
    for i, (sname, unit) in enumerate(zip(LQR_STATE_NAMES, units, strict=True)):
        k = float(k_gain[i])
        span = max(abs(k), 1.0)
        specs.append(
            GainSpec(
                f"K_{i + 1}",
                k,
                unit,
                f"state feedback on {sname}",
                -20 * span,
                20 * span,
                nonnegative=False,
                scale="linear",
            )
        )
    specs += force_loop_specs(design)

    def outer(xc, y, ref, g):
        xs = ca.vertcat(y["zs"] - y["zu"], y["zs_dot"], y["zu"] - y["z_r"], y["zu_dot"])
        kv = ca.vertcat(*(g[f"K_{i + 1}"] for i in range(4)))
        return -ca.dot(kv, xs), ca.SX(0, 1), []

    return _build("lqr", specs, ("q_pi",), [0.0], (), outer, ts, info)


N_RULES = 9
N_INPUTS = 2

#: Nominal AFC weight H of the corrected AF-AFC. Rule: the largest H on a 0.05 grid for which
#: the force loop and the outer loop both keep a disk margin >= 0.3 at the nominal plant
#: (paper set: 0.32 and 0.64 at H = 0.5, 0.29 at H = 0.55; tests/test_fair.py checks it). The
#: paper's H = 1 with m' = m_s cancels f_a in the force error: disk margins 0.007 / 0.011.
AFC_WEIGHT = 0.5

#: m/s^2: regularisation of the normalised gradient of the AF2 mass estimator.
AF2_ACC_REG = 1.0


def _af1_specs() -> list[GainSpec]:
    return [
        GainSpec("K_e", 10.0, "1/m", "AF1 error scale", 0.5, 1000.0, positive=True),
        GainSpec("K_de", 1.0, "s/m", "AF1 change-of-error scale", 0.01, 100.0, positive=True),
        GainSpec("K_o1", 2000.0, "N", "AF1 output scale", 10.0, 2000.0, positive=True),
        GainSpec("alpha_1", 1e-3, "1", "AF1 learning rate per sample", 0.0, 1.0, tunable=False),
    ]


def _af2_paper_specs() -> list[GainSpec]:
    """AF2 as the paper prints it: output range m_min + 0..100 kg (floor m_min = 5 kg)."""
    return [
        GainSpec("K_sa", 0.2, "s^2/m", "AF2 body-acceleration scale", 1e-3, 10.0, positive=True),
        GainSpec(
            "K_sd", 20.0, "1/m", "AF2 suspension-deflection scale", 0.5, 1000.0, positive=True
        ),
        GainSpec("K_o2", 100.0, "kg", "AF2 output (mass) range", 1.0, 500.0, positive=True),
        GainSpec(
            "m_min",
            5.0,
            "kg",
            "floor of the estimated mass",
            1.0,
            100.0,
            tunable=False,
            positive=True,
        ),
        GainSpec("alpha_2", 1e-3, "1", "AF2 learning rate per sample", 0.0, 1.0, tunable=False),
        GainSpec("H", 1.0, "1", "AFC weighting of Q'", 0.0, 1.5, scale="linear"),
    ]


def _af2_estimator_specs(params: PlantParams) -> list[GainSpec]:
    """AF2 as a mass estimator, its range and force-balance model designed on ``params``.

    Range ``m_min .. m_min + K_o2`` = 0.4 .. 1.6 nominal m_s, inside the AFC stability bound
    0 < m' < 2 m_s for any true mass above 0.8 nominal m_s.
    """
    m_nom = params.m_s
    # K_sa and K_sd scale the estimator's inputs: they set how it learns the mass, not the
    # control law, so they are not tuned against comfort by default (``--tune`` still can)
    return [
        GainSpec(
            "K_sa",
            0.2,
            "s^2/m",
            "AF2 body-acceleration scale",
            1e-3,
            10.0,
            tunable=False,
            positive=True,
        ),
        GainSpec(
            "K_sd",
            20.0,
            "1/m",
            "AF2 suspension-deflection scale",
            0.5,
            1000.0,
            tunable=False,
            positive=True,
        ),
        GainSpec(
            "K_o2",
            1.2 * m_nom,
            "kg",
            "AF2 output (mass) range",
            0.4 * m_nom,
            1.5 * m_nom,
            positive=True,
        ),
        GainSpec(
            "m_min",
            0.4 * m_nom,
            "kg",
            "lower end of the estimated mass",
            1.0,
            m_nom,
            tunable=False,
            positive=True,
        ),
        GainSpec("alpha_2", 1e-2, "1", "AF2 learning rate per sample", 0.0, 1.0, tunable=False),
        GainSpec("H", AFC_WEIGHT, "1", "AFC weighting of Q'", 0.0, 1.5, scale="linear"),
        GainSpec(
            "k_s_hat",
            params.k_s,
            "N/m",
            "suspension stiffness of AF2's force balance",
            0.0,
            1e7,
            tunable=False,
        ),
        GainSpec(
            "b_s_hat",
            params.b_s,
            "N s/m",
            "suspension damping of AF2's force balance",
            0.0,
            1e6,
            tunable=False,
        ),
    ]


def _af1(xc_theta, e_prev, y, ref, g, ts):
    """AF1 outer loop: returns (f_outer, theta_next, e)."""
    e = ref - y["zs"]
    de = (e - e_prev) / ts
    x1 = smooth_clip(g["K_e"] * e, -1, 1)
    x2 = smooth_clip(g["K_de"] * de, -1, 1)
    xin = [x1, x2]
    fzb = fuzzy.evaluate(xin, xc_theta, N_RULES, N_INPUTS)
    f = fzb[0]
    # Learning signal (documented choice): the normalised sliding variable s = clip(x1 + x2)
    # tells how much higher the output should have been, so f - d = -s.
    s = smooth_clip(x1 + x2, -1, 1)
    theta_next = fuzzy.update(xin, xc_theta, -s, g["alpha_1"], N_RULES, N_INPUTS, fzb)
    return g["K_o1"] * f, theta_next, e


def _af2_paper(xc_theta, a_prev_n, y, g):
    """AF2 as in the paper: returns (m_est, theta_next, a_n)."""
    a_n = smooth_clip(g["K_sa"] * y["zs_ddot"], -1, 1)
    x2 = smooth_clip(g["K_sd"] * (y["zs"] - y["zu"]), -1, 1)
    xin = [a_n, x2]
    fzb = fuzzy.evaluate(xin, xc_theta, N_RULES, N_INPUTS)
    f2 = fzb[0]
    m_est = g["m_min"] + g["K_o2"] * (f2 + 1) / 2
    # Learning signal (the paper gives none; this toolkit's earlier choice, kept for the paper
    # variant): one-step gradient of 0.5*a^2 with respect to m', f - d = -a_n,k * a_n,k-1.
    theta_next = fuzzy.update(xin, xc_theta, -a_n * a_prev_n, g["alpha_2"], N_RULES, N_INPUTS, fzb)
    return m_est, theta_next, a_n


def af2_prediction_error(m_est, y, g):
    """Body force-balance prediction error ``m'*a - (f_a - k_s_hat*d - b_s_hat*d_dot)``, N.

    ``d = zs - zu``; zero when ``m'`` is the mass the actuator and suspension accelerate.
    """
    defl = y["zs"] - y["zu"]
    defl_rate = y["zs_dot"] - y["zu_dot"]
    f_body = y["force"] - g["k_s_hat"] * defl - g["b_s_hat"] * defl_rate
    return m_est * y["zs_ddot"] - f_body


def _af2_estimator(xc_theta, a_prev_n, y, g):
    """AF2 as a mass estimator (docs/MODEL.md): returns (m_est, theta_next, a_n).

    Learning signal: the normalised gradient of 0.5*eps^2 with respect to the fuzzy output,
    ``eps = m'*a - (f_a + f_susp)`` (:func:`af2_prediction_error`), d eps/d f2 = a*K_o2/2,
    normalised by ``(a^2 + a_0^2)*(K_o2/2)^2`` (NLMS), clipped to [-1, 1]. It is sign-indefinite
    and zero at m' = m_s: f - d = 2*eps*a / (K_o2*(a^2 + a_0^2)).
    """
    a = y["zs_ddot"]
    a_n = smooth_clip(g["K_sa"] * a, -1, 1)
    x2 = smooth_clip(g["K_sd"] * (y["zs"] - y["zu"]), -1, 1)
    xin = [a_n, x2]
    fzb = fuzzy.evaluate(xin, xc_theta, N_RULES, N_INPUTS)
    f2 = fzb[0]
    m_est = g["m_min"] + g["K_o2"] * (f2 + 1) / 2
    eps = af2_prediction_error(m_est, y, g)
    err = smooth_clip(2 * eps * a / (g["K_o2"] * (a * a + AF2_ACC_REG**2)), -1, 1)
    theta_next = fuzzy.update(xin, xc_theta, err, g["alpha_2"], N_RULES, N_INPUTS, fzb)
    return m_est, theta_next, a_n


def _theta_names(prefix):
    names = [f"{prefix}_ybar_{l}" for l in range(N_RULES)]
    names += [f"{prefix}_xbar_{l}_{i}" for l in range(N_RULES) for i in range(N_INPUTS)]
    names += [f"{prefix}_sigma_{l}_{i}" for l in range(N_RULES) for i in range(N_INPUTS)]
    return names


def af(ts: float = 1e-3, design: ForceLoopDesign | None = None, paper: bool = False) -> Controller:
    """AF: adaptive fuzzy outer loop AF1 with the force loop, no AFC.

    ``paper`` selects the paper's force loop as printed (controller ``af-paper``).
    """
    design = design or default_design(ts)
    nt = fuzzy.n_theta(N_RULES, N_INPUTS)
    theta0 = fuzzy.grid_rule_base(N_INPUTS, consequent="sum")
    specs = [*_af1_specs(), *force_loop_specs(design, paper)]

    def outer(xc, y, ref, g):
        f_outer, th1, e = _af1(xc[0:nt], xc[nt], y, ref, g, ts)
        return f_outer, ca.vertcat(th1, e), [f_outer]

    names = (*_theta_names("af1"), "e_prev", "q_pi")
    x0 = np.concatenate([theta0, [0.0, 0.0]])
    return _build("af-paper" if paper else "af", specs, names, x0, ("f_outer",), outer, ts)


def af_afc(
    ts: float = 1e-3,
    design: ForceLoopDesign | None = None,
    paper: bool = False,
    params: PlantParams | None = None,
) -> Controller:
    """AF-AFC (paper Fig. 5): AF1 outer loop + AFC with AF2 mass estimate + force loop.

    ``force_cmd = f_outer + H*Q'`` with ``Q' = f_a' - m'*a'`` (eq. 12).

    Parameters
    ----------
    paper : bool
        The paper's design as printed (controller ``af-afc-paper``): AF2 with its 5-105 kg
        range and the a_k*a_(k-1) learning signal, and the paper's force loop. Otherwise AF2 is
        the mass estimator designed on ``params`` (default ``paper`` set) and the force loop is
        compensated.
    """
    design = design or default_design(ts)
    params = params or get_params("paper")
    nt = fuzzy.n_theta(N_RULES, N_INPUTS)
    theta1 = fuzzy.grid_rule_base(N_INPUTS, consequent="sum")
    theta2 = fuzzy.grid_rule_base(N_INPUTS, consequent="zero")
    af2_specs = _af2_paper_specs() if paper else _af2_estimator_specs(params)
    af2 = _af2_paper if paper else _af2_estimator
    specs = [*_af1_specs(), *af2_specs, *force_loop_specs(design, paper)]

    def outer(xc, y, ref, g):
        f_outer, th1, e = _af1(xc[0:nt], xc[nt], y, ref, g, ts)
        m_est, th2, a_n = af2(xc[nt + 1 : 2 * nt + 1], xc[2 * nt + 1], y, g)
        q_est = y["force"] - m_est * y["zs_ddot"]
        f_cmd = f_outer + g["H"] * q_est
        return f_cmd, ca.vertcat(th1, e, th2, a_n), [f_outer, m_est, q_est]

    names = (*_theta_names("af1"), "e_prev", *_theta_names("af2"), "a_prev_n", "q_pi")
    x0 = np.concatenate([theta1, [0.0], theta2, [0.0, 0.0]])
    name = "af-afc-paper" if paper else "af-afc"
    return _build(name, specs, names, x0, ("f_outer", "m_est", "q_est"), outer, ts)
