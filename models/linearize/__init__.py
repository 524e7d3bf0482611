"""Linear models of the closed loops, from CasADi Jacobians of the very step Function.

There is no second model: every matrix here is a CasADi Jacobian of
:attr:`models.closed_loop.ClosedLoop.step` (or of the plant and controller Functions it is
built from), evaluated at an operating point, and the frequency responses and margins are
python-control's.

Choices (stated once, used throughout)
--------------------------------------
Discrete time.
    The closed loop is linearised as the *discrete* system it is: one step of
    ``step(x, w, p, g)`` is one control period Ts (controller sample, zero-order hold on the
    valve current, ``n_sub`` RK4 sub-steps of the plant with the road linearly interpolated
    between z_r(t_k) and z_r(t_k+1), exactly as the simulator does). With
    ``w = [z_r(t_k), z_r(t_k+1), ref]`` the Jacobians at ``(x_op, w = 0)`` give::

        x_k+1 = A x_k + B_k z_r,k + B_k1 z_r,k+1,     y_k = C x_k + D_k z_r,k

    The substitution ``xi_k = x_k - B_k1 z_r,k`` turns this into the proper system (same A)::

        xi_k+1 = A xi_k + (B_k + A B_k1) z_r,k,       y_k = C xi_k + (D_k + C B_k1) z_r,k

    which is :attr:`LinearModel.A`, ``B``, ``C``, ``D`` with ``dt = Ts``: its transfer function
    is exactly ``C (zI - A)^-1 (B_k + z B_k1) + D_k``. Frequencies must lie below the
    Nyquist frequency 0.5/Ts. The reference input is held at 0.
Sensors.
    With a measurement model (:mod:`models.sensors`) the low-pass and delay states are states
    of the loop like any other, and the "plant" of both broken loops is the plant followed by
    the sensors (valve current or force command to *measured* signals), so the margins include
    the sensors' gain errors, filters and delays. Biases are set to 0 (gains given as a dict,
    default operating point): a bias moves the operating point, it does not change the linear
    laws; noise is 0.
Operating point.
    By default ``loop.initial_state(0)``: plant at rest (x_v = 0, p_L = 0), PI integrator 0,
    previous samples 0, learning states at their initial values. It is checked to be an
    equilibrium: ``||step(x_op, 0, p, g)[0] - x_op||_inf`` over the linearised states must
    be below ``tol`` (default :data:`EQUILIBRIUM_TOL`), else :class:`LinearisationError`
    with the residual.
Valve term.
    At x_v = 0, p_L = 0 the smooth flow term ``x_v*sqrt~(P_s - tanh(x_v/eps)*p_L)`` has
    ``d/dx_v = sqrt~(P_s)`` (the derivative of tanh is multiplied by p_L = 0) and
    ``d/dp_L = 0`` (multiplied by x_v = 0); the smooth root is
    ``sqrt~(P_s) = sqrt(P_s)*(1 + (EPS_P/P_s)^2/8 + ...)``, a relative 1e-5 above sqrt(P_s)
    with EPS_P = 1e5 Pa. The exact variant gives ``sqrt(P_s)`` and 0 (sign(0) = 0 and
    P_s > 0), so both variants linearise the valve as the flow gain ``gamma*sqrt(P_s)*x_v``.
Frozen learning.
    The fuzzy parameters of AF1/AF2 (states ``*_ybar_*``, ``*_xbar_*``, ``*_sigma_*``) are
    held at their values at the operating point: the Jacobians are taken with respect to the
    other states only (plant, PI integrator ``q_pi``, ``e_prev``, ``a_prev_n``), so the
    learned rule bases act as static maps linearised at the operating point and no
    spurious unit poles appear. AFC's estimated mass m' = m_min + K_o2*(f2 + 1)/2 enters as
    ``Q' = f_a - m'*a``; at the equilibrium a = 0, so dQ' = df_a - m' da exactly: m' is
    frozen at its operating-point value automatically. ``a_prev_n`` only feeds AF2 learning
    and gives an unobservable pole at z = 0.
Loops broken for margins.
    *Force loop*: broken at the valve current i_v (plant input),
    ``L_f = -K(z) P(z)`` with ``P`` the plant over one period (RK4 with i_v held, from
    i_v to the measurements) and ``K`` the whole controller (measurements to i_v).
    *Outer loop*: broken at the force command (between the outer law and the PI loop),
    ``L_o = -O(z) T(z)`` with ``T`` the plant closed by the PI force loop (force command to
    measurements; the PI linearisation is that of
    :func:`models.controllers.force_tracking`, the same code) and ``O`` the outer law
    (skyhook, LQR, AF1, AF1 + AFC) from the measurements to the force command. Closing
    either loop with unit negative feedback gives the poles of :attr:`LinearModel.A` again.
    Margins are python-control's ``stability_margins`` on the loop's frequency response on
    a dense grid below Nyquist; disk margins are ``control.disk_margins`` (skew 0) on the
    same grid.
Wk path.
    ``road_to_body_acc_wk`` is the body-acceleration response times the analog ISO 2631-1
    Wk weighting at the same frequency: magnitude from
    :func:`models.metrics.wk_magnitude`, phase from the polynomials of
    :func:`models.metrics.wk_weighting_tf`.

The package is split by role: :mod:`.model` (Jacobians at an equilibrium, poles),
:mod:`.frequency` (road-to-output responses), :mod:`.margins` (loop transfers and their
margins) and :mod:`.batch` (the stability summary of many samples at once); everything, the
shared internals included, is importable from here.
"""

from __future__ import annotations

from suspension_study.models.linearize.batch import (  # noqa: F401
    StabilitySummaries,
    stability_summaries,
)
from suspension_study.models.linearize.frequency import (  # noqa: F401
    _check_freq,
    check_paths,
    complex_response,
    frequency_response,
    wk_response,
)
from suspension_study.models.linearize.margins import (  # noqa: F401
    _SUMMARY_GRID,
    LoopTransfer,
    _none_if_inf,
    _pole_counts,
    _refine,
    _series,
    fast_margins,
    loop_margins,
    loop_transfers,
    margin_grid,
    margins_of,
    stability_summary,
)
from suspension_study.models.linearize.model import (  # noqa: F401
    _ALIVE,
    _COMPILED,
    EQUILIBRIUM_TOL,
    LEARNING_MARKERS,
    PASSIVE_OUTPUTS,
    PATH_UNITS,
    PATHS,
    PI_GAINS,
    STABILITY_TOL,
    LinearisationError,
    LinearModel,
    _Compiled,
    _compiled,
    _evaluate,
    _frozen_names,
    _g_vector,
    _p_vector,
    _residual,
    _x_vector,
    continuous_passive,
    eigen_table,
    equilibrium,
    learning_states,
    linearise,
    s_plane,
)
