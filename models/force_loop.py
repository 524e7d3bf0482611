"""Design of the PI force loop with load-flow compensation (Alleyne & Liu style).

The actuator's pressure equation (``models.plant``) is

    dp_L/dt = -beta*p_L - alpha*A*v + gamma*x_v*sqrt(P_s - sgn(x_v)*p_L),   v = zs_dot - zu_dot

so with the valve closed the piston motion ``v`` builds pressure: a zero force command then
still produces the force ``-alpha*A^2/K_f * v`` through a proportional loop of force gain
``K_f`` (a parasitic damper of ~390 N s/m with the paper's loop). The **load-flow
compensation** opens the valve by the amount that supplies the flow the piston displaces::

    i_ff = ff_flow*(v + ff_lead*a_rel + ff_leak*p_L) / sqrt(P_s - sgn(.)*p_L)

with ``ff_flow = alpha*A/(gamma*k_v)``, ``ff_leak = beta/(alpha*A)`` and
``a_rel = zs_ddot - zu_ddot``; ``ff_lead = tau + Ts/2`` is a first-order prediction that makes up
for the servo-valve lag tau and the half-period delay of the zero-order hold. All of them are
*designed* constants computed from the nominal parameter set the designer knows, held as
(non-tunable) gains; the plant in a Monte Carlo sample may differ.

With the compensation the valve-current-to-force plant is, near the operating point,

    F(s)/i(s) = K_v / (s*(tau*s + 1)),   K_v = A*gamma*k_v*sqrt(P_s)  (N/s per A)

and the PI (on normalised signals, :mod:`models.controllers`) is designed by this rule, on the
full linearised closed loop of the nominal plant (the same CasADi step the simulator runs,
:mod:`models.linearize`), broken at the valve current so that the compensation path is part of
the loop the margins are measured on:

1. the PI zero sits at ``PI_ZERO_HZ`` (0.5 Hz): ``Ki = 2*pi*0.5*Kp``;
2. ``Kp`` is the value on a log grid (0.02 .. 2) that maximises the disk margin (skew 0) among
   those with a phase margin >= ``PM_TARGET_DEG`` (45 deg) and a stable closed loop;
3. the compensation weight ``K_ff`` starts at 1 (full compensation) and is lowered in steps of
   0.1 only while no ``Kp`` reaches a disk margin of ``DM_TARGET`` (0.5); if none does at any
   weight, the design with the largest disk margin is kept and flagged ``fragile``.

Why a numerical rule: with full compensation the loop at the valve contains the positive
feedback of the compensated flow through the body and wheel, and its return difference is
about ``(1 + L_PI)/(1 + alpha*A^2/k_mech(s))`` (``k_mech`` the dynamic stiffness of the
suspension between the piston's ends), which no closed-form PI rule on the bare valve model
captures. With the paper set the rule keeps K_ff = 1; with ``alleyne1995`` (ten times the
hydraulic stiffness, seven times the valve lag) it cannot reach the targets (docs/MODEL.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from suspension_study.models.parameters import PlantParams

#: Force scale and command limit of the normalised PI, N.
F_MAX = 2000.0
#: Target phase margin of the design rule, deg.
PM_TARGET_DEG = 45.0
#: Target disk margin (skew 0) of the design rule.
DM_TARGET = 0.5
#: Frequency of the PI zero, Hz.
PI_ZERO_HZ = 0.5
#: Log grid of the proportional gain searched by the rule (normalised units).
KP_GRID = tuple(float(v) for v in np.geomspace(0.02, 2.0, 25))

#: The paper's force loop as printed: no compensation, Kp = 1, Ki = 0.5 (normalised units).
PAPER_FORCE_LOOP: dict[str, float] = {"K_ff": 0.0, "Kp": 1.0, "Ki": 0.5}


@dataclass(frozen=True)
class ForceLoopDesign:
    """Designed constants of the force loop (module docstring), SI units.

    Attributes
    ----------
    Kp, Ki : float
        PI gains on the normalised error (1 and 1/s).
    K_ff : float
        Weight of the load-flow compensation (1 = full).
    f_max, i_max : float
        Force scale N and valve-current limit A.
    ff_flow : float
        ``alpha*A/(gamma*k_v)``, A Pa^0.5 s/m.
    ff_leak : float
        ``beta/(alpha*A)``, m/(s Pa).
    ff_lead : float
        ``tau + Ts/2``, s.
    P_s : float
        Supply pressure used by the compensation, Pa.
    phase_margin_deg, disk_margin : float
        Margins of the designed loop at the nominal plant (broken at the valve current).
    fragile : bool
        The targets (``PM_TARGET_DEG``, ``DM_TARGET``) were not reached.
    """

    Kp: float
    Ki: float
    K_ff: float
    f_max: float
    i_max: float
    ff_flow: float
    ff_leak: float
    ff_lead: float
    P_s: float
    phase_margin_deg: float
    disk_margin: float
    fragile: bool

    def gains(self) -> dict[str, float]:
        """The force-loop gains by name (as in :mod:`models.controllers`)."""
        return {
            "Kp": self.Kp,
            "Ki": self.Ki,
            "K_ff": self.K_ff,
            "f_max": self.f_max,
            "i_max": self.i_max,
            "ff_flow": self.ff_flow,
            "ff_leak": self.ff_leak,
            "ff_lead": self.ff_lead,
            "ff_P_s": self.P_s,
        }


def flow_gain(params: PlantParams) -> float:
    """``K_v = A*gamma*k_v*sqrt(P_s)``: force rate per ampere at no load, N/(s A)."""
    return params.A * params.gamma * params.k_v * math.sqrt(params.P_s)


def compensation_constants(params: PlantParams, ts: float) -> dict[str, float]:
    """``ff_flow``, ``ff_leak``, ``ff_lead``, ``ff_P_s`` of the load-flow compensation."""
    return {
        "ff_flow": params.alpha * params.A / (params.gamma * params.k_v),
        "ff_leak": params.beta / (params.alpha * params.A),
        "ff_lead": params.tau + ts / 2,
        "ff_P_s": params.P_s,
    }


def design_force_loop(
    params: PlantParams, ts: float = 1e-3, f_max: float = F_MAX
) -> ForceLoopDesign:
    """The force loop designed by the rule of the module docstring for ``params`` at ``ts`` s.

    Cached per parameter values and period (the search takes a fraction of a second).
    """
    key = (params.to_vector().tobytes(), params.i_max, float(ts), float(f_max))
    if key not in _DESIGNS:
        _DESIGNS[key] = _search(params, float(ts), float(f_max))
    return _DESIGNS[key]


#: Designs by (parameter vector, i_max, ts, f_max).
_DESIGNS: dict[tuple, ForceLoopDesign] = {}


def _search(params: PlantParams, ts: float, f_max: float) -> ForceLoopDesign:
    # imported here: the controllers import this module for their defaults
    from suspension_study.models import controllers as c
    from suspension_study.models.closed_loop import build_closed_loop
    from suspension_study.models.linearize import (
        STABILITY_TOL,
        fast_margins,
        loop_transfers,
        margin_grid,
    )

    const = compensation_constants(params, ts)
    provisional = ForceLoopDesign(
        Kp=1.0,
        Ki=0.5,
        K_ff=1.0,
        f_max=f_max,
        i_max=params.i_max,
        ff_flow=const["ff_flow"],
        ff_leak=const["ff_leak"],
        ff_lead=const["ff_lead"],
        P_s=const["ff_P_s"],
        phase_margin_deg=float("nan"),
        disk_margin=float("nan"),
        fragile=True,
    )
    loop = build_closed_loop(c.force_tracking(ts, provisional))
    grid = margin_grid(ts, 600)
    w_i = 2 * math.pi * PI_ZERO_HZ
    best: tuple[float, float, float, float] | None = None  # (dm, pm, kp, k_ff)
    for k_ff in np.round(np.arange(1.0, -0.05, -0.1), 2):
        best_here: tuple[float, float, float, float] | None = None
        for kp in KP_GRID:
            gains = {"Kp": kp, "Ki": kp * w_i, "K_ff": float(k_ff)}
            lt = loop_transfers(loop, params, gains)["force_loop"]
            if np.max(np.abs(lt.closed_loop_poles())) >= 1.0 - STABILITY_TOL:
                continue
            m = fast_margins(lt, grid)
            pm = m["phase_margin_deg"]
            pm = 180.0 if pm is None else pm
            cand = (m["disk_margin"], pm, kp, float(k_ff))
            if pm >= PM_TARGET_DEG and (best_here is None or cand[0] > best_here[0]):
                best_here = cand
            if best is None or cand[0] > best[0]:
                best = cand
        if best_here is not None and best_here[0] >= DM_TARGET:
            best = best_here
            break
    if best is None:
        raise ValueError(f"params: no stable force loop found for parameter set {params.name!r}")
    dm, pm, kp, k_ff = best
    return ForceLoopDesign(
        Kp=kp,
        Ki=kp * w_i,
        K_ff=k_ff,
        f_max=f_max,
        i_max=params.i_max,
        ff_flow=const["ff_flow"],
        ff_leak=const["ff_leak"],
        ff_lead=const["ff_lead"],
        P_s=const["ff_P_s"],
        phase_margin_deg=pm,
        disk_margin=dm,
        fragile=bool(dm < DM_TARGET or pm < PM_TARGET_DEG),
    )
