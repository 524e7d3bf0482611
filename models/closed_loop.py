"""The one symbolic closed loop: plant + discrete controller + fixed-step RK4 between samples.

:func:`build_closed_loop` returns the step Function

    step(x, w, p, g) -> (x_next, y)

with ``x = [plant state; controller state; sensor state]``, ``w = [z_r(t_k), z_r(t_k+1), ref_k]``
(the road is linearly interpolated between control samples, in the RK4 sub-steps as well), the
plant parameter vector ``p`` and the gain vector ``g``. With a measurement model
(:mod:`models.sensors`, any non-ideal sensor set) ``w`` has the unit noise rows of
:func:`models.sensors.noise_rows` after these three, ``g`` the sensor parameters after the
controller's gains (:meth:`ClosedLoop.gain_vector`), and ``x`` the sensor states last; with
ideal sensors the loop is exactly the one without a measurement model. ``y`` holds the signals
:attr:`ClosedLoop.output_names` at the sample instant t_k. Simulation, tuning, linearisation
and Monte Carlo all call this Function (or its rollout, :mod:`models.simulator`).

The controller samples the plant at t_k, and its valve current is held constant over
[t_k, t_k+1) (zero-order hold). The passive suspension has no actuator: its plant is the
quarter car with zero actuator force, and its actuator columns are zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from suspension_study.models.controllers import Controller
from suspension_study.models.parameters import PARAM_NAMES, G, PlantParams
from suspension_study.models.plant import (
    DEFAULT_TYRE,
    EPS_P,
    Plant,
    hydraulic_quarter_car,
    quarter_car,
    tyre_contact_force,
    unpack_params,
    valve_load_flow,
)
from suspension_study.models.sensors import IDEAL, N_NOISE, SensorSet, measure

#: Signals every closed loop outputs at each sample, SI units (controller extras follow).
OUTPUT_NAMES: tuple[str, ...] = (
    "zs",
    "zu",
    "zr",
    "zs_dot",
    "zu_dot",
    "zs_ddot",
    "zu_ddot",
    "susp_defl",
    "tyre_defl",
    "force",
    "force_cmd",
    "p_L",
    "x_v",
    "i_v",
    "q_valve",
    "dyn_tyre_load",
)

OUTPUT_UNITS: dict[str, str] = {
    "t": "s",
    "zs": "m",
    "zu": "m",
    "zr": "m",
    "zs_dot": "m/s",
    "zu_dot": "m/s",
    "zs_ddot": "m/s^2",
    "zu_ddot": "m/s^2",
    "susp_defl": "m",
    "tyre_defl": "m",
    "force": "N",
    "force_cmd": "N",
    "p_L": "Pa",
    "x_v": "m",
    "i_v": "A",
    "q_valve": "m^3/s",
    "dyn_tyre_load": "N",
    "f_outer": "N",
    "m_est": "kg",
    "q_est": "N",
}

DEFAULT_SUBSTEPS = 4  #: RK4 sub-steps per control period (h = 0.25 ms at 1 kHz)


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """A compiled closed loop (see module docstring)."""

    plant: Plant
    controller: Controller
    step: ca.Function
    n_sub: int
    output_names: tuple[str, ...]
    sensors: SensorSet = IDEAL

    @property
    def sample_time(self) -> float:
        """Control period Ts, s."""
        return self.controller.sample_time

    @property
    def nx(self) -> int:
        """Number of closed-loop states."""
        return len(self.state_names)

    @property
    def nw(self) -> int:
        """Rows of ``w``: road at t_k and t_k+1, reference, then the sensor noise rows."""
        return 3 + (0 if self.sensors.ideal else N_NOISE)

    @property
    def state_names(self) -> tuple[str, ...]:
        """Plant states, then controller states, then sensor states."""
        return self.plant.state_names + self.controller.state_names + self.sensors.state_names

    @property
    def gain_names(self) -> tuple[str, ...]:
        """Entries of ``g``: the controller's gains, then the sensor parameters."""
        return self.controller.gain_names + self.sensors.param_names

    def gain_vector(
        self, gains: dict[str, float] | None = None, sensor_values: dict[str, float] | None = None
    ) -> np.ndarray:
        """``g`` from the controller's gains and the loop's sensor set (both validated).

        ``sensor_values`` overrides entries of :attr:`models.sensors.SensorSet.param_names`.
        """
        return np.concatenate(
            [self.controller.gain_vector(gains), self.sensors.vector(sensor_values)]
        )

    def initial_state(self, z_r0: float = 0.0) -> np.ndarray:
        """Plant at rest at the static equilibrium over road height ``z_r0`` (m)."""
        xp = np.zeros(self.plant.nx)
        xp[0] = xp[2] = z_r0
        return np.concatenate([xp, self.controller.x0, self.sensors.initial_state()])

    def rk4_amplification(self, params: PlantParams, gains: dict | None = None) -> float:
        """Largest |R(h*lambda)| of RK4 over the plant's fastest modes (open loop).

        The eigenvalues at rest, plus for the hydraulic plant the pressure mode with the
        valve fully open (``-beta - gamma*k_v*i_max*r'_max``, where ``r'_max`` is the
        largest slope of the smooth square root, at d = EPS_P/sqrt(3)). A value above 1
        means the sub-step h = Ts/n_sub is too long and the integration would blow up.
        """
        i_max = 0.0
        if self.plant.name == "hydraulic":
            i_max = float({**self.controller.default_gains(), **(gains or {})}["i_max"])
        p_vec = params.to_vector()
        key = (id(self.plant), p_vec.tobytes(), i_max, self.sample_time, self.n_sub)
        hit = _AMPLIFICATIONS.get(key)
        if hit is not None and hit[0] is self.plant:  # simulate() asks on every run
            return hit[1]
        jac = _plant_state_jacobian(self.plant)
        a = jac(np.zeros(self.plant.nx), np.zeros(self.plant.nu), p_vec).full()
        lam = list(np.linalg.eigvals(a))
        if self.plant.name == "hydraulic":
            r_max = 3**0.75 / (8 * np.sqrt(EPS_P / 2))
            lam.append(-params.beta - params.gamma * params.k_v * i_max * r_max)
        lam = np.asarray(lam) * self.sample_time / self.n_sub
        amp = float(np.max(np.abs(1 + lam + lam**2 / 2 + lam**3 / 6 + lam**4 / 24)))
        if len(_AMPLIFICATIONS) > 256:
            _AMPLIFICATIONS.clear()
        _AMPLIFICATIONS[key] = (self.plant, amp)
        return amp


_JACOBIANS: dict[int, tuple[Plant, ca.Function]] = {}
_AMPLIFICATIONS: dict[tuple, tuple[Plant, float]] = {}


def _plant_state_jacobian(plant: Plant) -> ca.Function:
    """``(x, u, p) -> d rhs / d x`` at zero road, built once per plant (simulate() calls it
    on every run)."""
    hit = _JACOBIANS.get(id(plant))
    if hit is None or hit[0] is not plant:
        x = ca.SX.sym("x", plant.nx)
        u = ca.SX.sym("u", plant.nu)
        p = ca.SX.sym("p", len(PARAM_NAMES))
        jac = ca.Function(
            "plant_state_jacobian", [x, u, p], [ca.jacobian(plant.rhs(x, u, 0, p), x)]
        )
        hit = _JACOBIANS[id(plant)] = (plant, jac)
    return hit[1]


def _rk4(plant: Plant, xp, u, zr0, zr1, p, ts: float, n_sub: int):
    h = ts / n_sub

    def road(tau):
        return zr0 + (zr1 - zr0) * (tau / ts)

    for j in range(n_sub):
        t0 = j * h
        k1 = plant.rhs(xp, u, road(t0), p)
        k2 = plant.rhs(xp + h / 2 * k1, u, road(t0 + h / 2), p)
        k3 = plant.rhs(xp + h / 2 * k2, u, road(t0 + h / 2), p)
        k4 = plant.rhs(xp + h * k3, u, road(t0 + h), p)
        xp = xp + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return xp


def build_closed_loop(
    controller: Controller,
    smooth: bool = True,
    n_sub: int = DEFAULT_SUBSTEPS,
    sensors: SensorSet = IDEAL,
    tyre: str = DEFAULT_TYRE,
) -> ClosedLoop:
    """Join a plant and ``controller`` into the closed-loop step Function.

    Parameters
    ----------
    controller : Controller
        From :mod:`models.controllers`; ``passive`` selects the plant without actuator.
    smooth : bool
        Smooth (default) or exact valve terms, see :mod:`models.plant`.
    n_sub : int
        RK4 sub-steps per control period.
    sensors : SensorSet
        Measurement model between plant and controller (:mod:`models.sensors`); the passive
        suspension measures nothing and ignores it.
    tyre : {'unilateral', 'linear'}
        Tyre contact law (:data:`models.parameters.TYRES`); the output ``dyn_tyre_load`` is
        the contact force F_c of that law minus the static load (N; -static load when the
        tyre is off the road).
    """
    if not isinstance(n_sub, int) or n_sub < 1:
        raise ValueError(f"substeps: must be an integer >= 1, got {n_sub!r}")
    ts = controller.sample_time
    if not np.isfinite(ts) or ts <= 0:
        raise ValueError(f"dt: control period must be > 0 s, got {ts}")
    if controller.step is None:
        plant = quarter_car(tyre, smooth)
    else:
        plant = hydraulic_quarter_car(smooth, tyre)
    if controller.step is None:
        sensors = IDEAL
    nxp, nxc, nxs = plant.nx, controller.nxc, len(sensors.state_names)
    nw = 3 + (0 if sensors.ideal else N_NOISE)
    ngc = len(controller.gains)
    x = ca.SX.sym("x", nxp + nxc + nxs)
    w = ca.SX.sym("w", nw)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    g = ca.SX.sym("g", ngc + len(sensors.param_names))
    xp, xc, xs = x[:nxp], x[nxp : nxp + nxc], x[nxp + nxc :]
    zr0, zr1, ref = w[0], w[1], w[2]
    u0 = ca.SX.zeros(plant.nu)
    yp = plant.outputs(xp, u0, zr0, p)
    xs_next = ca.SX(0, 1)
    if controller.step is None:
        u = u0
        aux = ca.SX.zeros(1)
        xc_next = ca.SX(0, 1)
    else:
        meas = ca.vertcat(yp, zr0)
        if not sensors.ideal:
            meas, xs_next = measure(meas, xs, w[3:], g[ngc:], sensors, ts)
        xc_next, u, aux = controller.step(xc, meas, ref, g[:ngc])
    xp_next = _rk4(plant, xp, u, zr0, zr1, p, ts, n_sub)
    zs, zs_dot, zu, zu_dot, zs_ddot, zu_ddot, force, p_l, x_v = (yp[i] for i in range(9))
    q = unpack_params(p)
    i_v = u[0] if controller.step is not None else ca.SX(0)
    q_valve = ca.SX(0)
    if controller.step is not None:
        q_valve = valve_load_flow(x_v, p_l, p, plant.smooth)
    y = ca.vertcat(
        zs,
        zu,
        zr0,
        zs_dot,
        zu_dot,
        zs_ddot,
        zu_ddot,
        zs - zu,
        zu - zr0,
        force,
        aux[0],
        p_l,
        x_v,
        i_v,
        q_valve,
        tyre_contact_force(zu, zr0, q, tyre, plant.smooth) - (q["m_s"] + q["m_u"]) * G,
        *[aux[i] for i in range(1, aux.numel())],
    )
    # common-subexpression elimination: the RK4 stages and the fuzzy rule bases repeat
    # expressions; sharing them makes the step about a quarter cheaper (same operations)
    x_next, y = ca.cse([ca.vertcat(xp_next, xc_next, xs_next), y])
    step = ca.Function(
        f"{controller.name.replace('-', '_')}_loop_step",
        [x, w, p, g],
        [x_next, y],
        ["x", "w", "p", "g"],
        ["x_next", "y"],
    )
    names = OUTPUT_NAMES + controller.extra_names
    return ClosedLoop(plant, controller, step, n_sub, names, sensors)
