"""H-infinity output feedback from the signals a car measures (docs/MODEL.md sec. 5b).

The controller reads the suspension deflection and the body acceleration (through the
sensor model, like every measurement) and commands the PI force loop, like the other outer
laws. It is designed with python-control's ``hinfsyn`` solver (SLICOT ``SB10AD`` through
slycot, called directly so that the gamma iteration can be verified, below) on the plant the
toolkit already builds: the quarter car closed by the force loop, linearised from the very
step the simulator runs (:mod:`models.outer_plant`), turned into the continuous system whose
zero-order-hold equivalent it is.

Generalised plant (continuous, SI units; ``rho`` moves along the comfort-handling direction)::

    road        z_r = W_r d,             W_r = V_ROAD/(s + 2 pi F_ROAD)      (m per unit d)
    actuator    f   = H(s) (u + F_UNC w_unc)   (the command the force loop receives, N)
    z_acc = (1 - rho)/acc_ref * W_ride(s) zs_ddot     ride band (ISO 2631-1 Wk, 2nd order fit)
    z_sd  = susp_defl / travel_ref                    against the rattle space
    z_td  = rho * tyre_defl / tyre_ref                road holding
    z_unc = W_unc(s) u / F_UNC                        actuator and scatter: multiplicative
                                                      input uncertainty, unc_low -> unc_high
    y     = [susp_defl + noise_sd n_1, zs_ddot + noise_acc n_2]

and ``H(s) = (1 - s Ts/4)/(1 + s Ts/4)``, the first-order Pade approximation of the half
period of delay the sampled controller adds (its measurements are sampled, its command held:
the discrete plant is the ZOH equivalent of the continuous one, whose response is the
continuous plant's delayed by Ts/2 below Nyquist). Without it the implemented loop's swept
norm differed from the design's gamma by 3 % with a tuned, faster force loop (the peak then
sits in the uncertainty channel near 70 Hz, where half a period is 13 deg); with it the two
agree within 0.05 % (measured, tests/test_hinf.py).

``W_unc(s) = unc_low (s/w_u + 1)/(s/(w_u unc_high/unc_low) + 1)``, ``w_u = 2 pi
unc_hz``: the relative error of the force loop's response that the controller must tolerate,
``unc_low`` at low frequency (the Monte Carlo scatters the actuator's alpha, beta, gamma and
tau by up to 20 %) rising through ``unc_hz`` (where the force loop rolls off and its valve lag
and hydraulic stiffness dominate) to ``unc_high``. ``w_unc -> z_unc`` is the
input complementary sensitivity: ``gamma < 1`` there is robust stability against that
uncertainty. The weights are gains of the controller (:data:`DESIGN_GAINS`); ``rho`` and
``travel_ref`` are the ones ``study optimize`` tunes (with the force loop's Kp, Ki, as for every
controller); ``--tune`` can add any other.

Gamma iteration. ``SB10AD``'s own bisection (python-control's ``hinfsyn`` calls it with the
default job) stops where the central controller stops stabilising, which on this plant is
below the true optimum: the controller it returns has a closed loop whose H-infinity norm is
above the gamma it reports (tests/test_hinf.py, slow tier; benchmarks/bench_hinf.py prints
both). Here gamma is found by
bisection on the verified criterion "SB10AD's suboptimal controller at gamma (job 4) exists,
stabilises, and its closed loop's norm (SLICOT ``AB13DD``) is <= gamma", to a relative
:data:`GAMMA_RTOL`; the controller is then the central one at ``backoff * gamma_opt``
(default 1.1: near the optimum the central controller has poles far beyond the sampling rate
and ill-conditioned Riccati solutions).

Realisation and discretisation. The controller has the order of the generalised plant (12:
7 of the plant with the force loop, 1 road, 2 ride band, 1 uncertainty weight, 1 hold). It is
not reduced: its smallest Hankel singular value over the largest (in the report) says a state
or two could go, but 12 states cost little in the loop and in C (``study export``), and the
generalised plant's coordinates, which the design parameters do not change (``rho`` scales
output rows only), keep the realisation a smooth function of them: the tuning differentiates
it by central differences (:class:`HinfDerivation`); a balanced realisation's states may
swap or flip sign from one design to the next. It is discretised at
the control period with its poles mapped exactly, ``Ak = expm(A_c Ts)``, ``Ck = C_c``, and the
numerator (``Bk``, ``Dk``) chosen by weighted least squares so that the discrete frequency
response matches the continuous one: relative error weighted 1 up to a tenth of the sampling
rate and :data:`FIT_OUTSIDE` above (a frequency-weighted discretisation in the sense of Keller
& Anderson, IEEE TAC 37(2), 1992). Tustin's method, the usual choice, warps the frequency axis
by (w Ts)^2/12 (3.3 % at fs/10), which on this controller's slopes is a 3-4 % error of its
response at fs/10 (measured, tests/test_hinf.py); the fit is within 1 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from suspension_study.models import controllers as c
from suspension_study.models import outer_plant, state_space
from suspension_study.models.force_loop import design_force_loop
from suspension_study.models.parameters import PlantParams

#: Measured signals of the H-infinity controller (columns of Bk, Dk).
INPUTS: tuple[str, ...] = ("susp_defl", "body_acc")

#: Road weight: displacement of V_ROAD/(s + 2 pi F_ROAD) per unit input, m/s and Hz. The ISO
#: 8608 displacement spectrum falls as 1/f (white road velocity); below F_ROAD it is flat.
V_ROAD = 0.05
F_ROAD = 0.2
#: Scale of the uncertainty channel, N: w_unc enters the force command as F_UNC w_unc.
F_UNC = 300.0
#: Corners of the ride-band weight W_ride = 0.5 (s/w1 + 1)/((s/w2 + 1)(s/w3 + 1)), Hz: a
#: second-order fit of the ISO 2631-1 Wk magnitude (within 25 % from 0.5 to 40 Hz).
RIDE_CORNERS_HZ = (2.0, 5.0, 12.0)
#: Unit of the hold state (the delayed command) in the synthesis. SB10AD solves its Riccati
#: equations unbalanced, and with the hold's fast pole (4/Ts) their conditioning depends on
#: it: 1 gave reciprocal condition numbers of 6e-14 and a realisation noisy at 1e-3 from one
#: design to the next; from 1e5 to 1e7 they are 2e-6 to 8e-6, as without the hold (measured).
HOLD_SCALE = 1.0e6
#: Relative tolerance of the gamma bisection (the realisation moves with gamma; below 1e-10
#: SB10AD's rounding decides, :class:`HinfDerivation`).
GAMMA_RTOL = 1e-10
#: Relative half-width of the gamma bisection's first bracket at a difference point of
#: :class:`HinfDerivation` (the point moves gamma_opt by about 1e-3 of it, measured; a
#: narrower bracket is widened, never wrong).
GUESS_SPREAD = 2e-3
#: Weight of the discretisation fit above a tenth of the sampling rate (relative error).
FIT_OUTSIDE = 0.01
#: Internal signal scales of the synthesis (conditioning only): force command kN, deflection
#: cm, acceleration m/s^2.
_U_SCALE, _Y_SCALE = 1000.0, (0.01, 1.0)

#: Named designs along the comfort-handling direction (values of ``rho``).
NAMED_DESIGNS: dict[str, float] = {"comfort": 0.1, "balanced": 0.3, "handling": 0.9}


def design_specs(rho: float = NAMED_DESIGNS["balanced"]) -> list[c.GainSpec]:
    """The design gains (weights) of the H-infinity controller; ``rho`` and ``travel_ref``
    tunable (the comfort-handling direction and how much travel the design may spend; the
    tuning's peak-travel constraint, not the weight, then bounds the travel)."""
    return [
        c.GainSpec(
            "rho",
            rho,
            "1",
            "comfort (0) to handling (1) weighting of the H-infinity design",
            0.02,
            0.98,
            scale="linear",
        ),
        c.GainSpec(
            "acc_ref",
            1.0,
            "m/s^2",
            "H-inf: body acceleration reference",
            0.01,
            100.0,
            tunable=False,
            positive=True,
        ),
        c.GainSpec(
            "travel_ref",
            0.03,
            "m",
            "H-inf: suspension travel reference (rattle space)",
            3e-3,
            1.0,
            positive=True,
        ),
        c.GainSpec(
            "tyre_ref",
            0.006,
            "m",
            "H-inf: tyre deflection reference",
            1e-4,
            0.1,
            tunable=False,
            positive=True,
        ),
        c.GainSpec(
            "unc_low",
            0.2,
            "1",
            "H-inf: relative force-loop uncertainty at low frequency",
            0.01,
            0.9,
            tunable=False,
            positive=True,
        ),
        c.GainSpec(
            "unc_high",
            2.0,
            "1",
            "H-inf: relative force-loop uncertainty at high frequency",
            0.1,
            10.0,
            tunable=False,
            positive=True,
        ),
        c.GainSpec(
            "unc_hz",
            30.0,
            "Hz",
            "H-inf: corner of the uncertainty weight",
            1.0,
            200.0,
            tunable=False,
            positive=True,
        ),
        c.GainSpec(
            "noise_sd",
            3e-4,
            "m",
            "H-inf: deflection sensor noise weight",
            1e-6,
            0.01,
            tunable=False,
            positive=True,
        ),
        c.GainSpec(
            "noise_acc",
            0.1,
            "m/s^2",
            "H-inf: accelerometer noise weight",
            1e-4,
            10.0,
            tunable=False,
            positive=True,
        ),
        c.GainSpec(
            "backoff",
            1.1,
            "1",
            "H-inf: design gamma over the optimal gamma",
            1.001,
            3.0,
            tunable=False,
            positive=True,
        ),
    ]


#: Names of the design gains, in order.
DESIGN_GAINS: tuple[str, ...] = tuple(s.name for s in design_specs())


class HinfError(ValueError):
    """A design the synthesis cannot produce (one-line message naming the field)."""


@dataclass(frozen=True, eq=False)
class HinfDesign:
    """One H-infinity design (module docstring).

    Attributes
    ----------
    weights : dict
        The design gains it was made with.
    gamma_opt : float
        Smallest gamma with a verified controller (bisection, :data:`GAMMA_RTOL`).
    gamma : float
        The design's gamma, ``backoff * gamma_opt``.
    gamma_achieved : float
        H-infinity norm of the continuous design's closed loop (<= gamma).
    continuous : tuple of numpy.ndarray
        ``(A, B, C, D)`` of the continuous controller, measurements (m, m/s^2) -> force
        command (N), positive feedback ``f = K y``.
    discrete : tuple of numpy.ndarray
        ``(Ak, Bk, Ck, Dk)`` at the control period ``ts``.
    ts : float
    generalised : tuple of numpy.ndarray
        ``(A, B, C, D)`` of the generalised plant in SI units, inputs
        ``[d, w_unc, n_sd, n_acc, u]``, outputs ``[z_acc, z_sd, z_td, z_unc, y_sd, y_acc]``.
    rcond : numpy.ndarray
        SB10AD's reciprocal condition numbers at the design gamma.
    """

    weights: dict
    gamma_opt: float
    gamma: float
    gamma_achieved: float
    continuous: tuple
    discrete: tuple
    ts: float
    generalised: tuple
    rcond: np.ndarray = field(default_factory=lambda: np.zeros(4))

    @property
    def order(self) -> int:
        """Number of states of the controller."""
        return int(self.continuous[0].shape[0])


def _weight_ss(num: np.ndarray, den: np.ndarray):
    """Controllable-canonical realisation of a proper SISO rational function (numbers)."""
    num = np.atleast_1d(np.asarray(num, float))
    den = np.atleast_1d(np.asarray(den, float))
    num = num / den[0]
    den = den / den[0]
    n = den.size - 1
    num = np.concatenate([np.zeros(n + 1 - num.size), num])
    d = num[0]
    rest = num[1:] - d * den[1:]
    a = np.zeros((n, n))
    a[0, :] = -den[1:]
    a[1:, :-1] = np.eye(n - 1)
    b = np.zeros((n, 1))
    b[0, 0] = 1.0
    return a, b, rest.reshape(1, n), np.array([[d]])


def _ride_weight():
    w1, w2, w3 = (2 * math.pi * f for f in RIDE_CORNERS_HZ)
    num = 0.5 * np.array([1 / w1, 1.0])
    den = np.polymul([1 / w2, 1.0], [1 / w3, 1.0])
    return _weight_ss(num, den)


def _unc_weight(low: float, high: float, hz: float):
    w = 2 * math.pi * hz
    return _weight_ss(low * np.array([1 / w, 1.0]), np.array([low / (w * high), 1.0]))


def generalised_plant(
    plant: outer_plant.OuterPlant, w: dict, ts_hold: float
) -> tuple[np.ndarray, ...]:
    """The generalised plant of the module docstring (continuous, SI units).

    Parameters
    ----------
    plant : OuterPlant
        The continuous plant with the force loop (:func:`models.outer_plant.continuous`).
    w : dict
        The design gains (:data:`DESIGN_GAINS`).
    ts_hold : float
        The control period whose hold the design models (the Pade delay H(s)), s.

    Returns
    -------
    A, B, C, D : numpy.ndarray
        States ``[plant (7), road (1), ride band (2), uncertainty (1), hold (1)]``; inputs
        ``[d, w_unc, n_sd, n_acc, u]``; outputs ``[z_acc, z_sd, z_td, z_unc, y_sd, y_acc]``.
    """
    if plant.dt != 0:
        raise ValueError("generalised_plant: needs the continuous plant")
    ap, bp, cp, dp = plant.A, plant.B, plant.C, plant.D
    i_r, i_f, i_nsd, i_nacc = (plant.input(k) for k in outer_plant.OUTER_INPUTS)
    np_ = ap.shape[0]
    aw, bw, cw, dw = _ride_weight()
    au, bu, cu, du = _unc_weight(w["unc_low"], w["unc_high"], w["unc_hz"])
    nw, nu = aw.shape[0], au.shape[0]
    n = np_ + 1 + nw + nu + 1
    ir, iw, iu, ih = np_, np_ + 1, np_ + 1 + nw, np_ + 1 + nw + nu
    tau = ts_hold / 4  # first-order Pade of the hold's half-period delay: (1 - s tau)/(1 + s tau)
    # the plant's inputs in terms of [X; d, w_unc, n_sd, n_acc, u]: z_r = x_r,
    # f_cmd = hold(u + F_UNC w_unc) = 2 x_h - (u + F_UNC w_unc), noise = weight * n
    in_x = np.zeros((4, n))
    in_x[i_r, ir] = 1.0
    in_x[i_f, ih] = 2.0 * HOLD_SCALE
    in_w = np.zeros((4, 5))
    in_w[i_f, 1], in_w[i_f, 4] = -F_UNC, -1.0
    in_w[i_nsd, 2] = w["noise_sd"]
    in_w[i_nacc, 3] = w["noise_acc"]

    def row(c_row, d_row):
        return np.concatenate([c_row, np.zeros(n - np_)]) + d_row @ in_x, d_row @ in_w

    acc_x, acc_in = row(cp[plant.output("zs_ddot")], dp[plant.output("zs_ddot")])
    sd_x, sd_in = row(cp[plant.output("susp_defl")], dp[plant.output("susp_defl")])
    td_x, td_in = row(cp[plant.output("tyre_defl")], dp[plant.output("tyre_defl")])
    ysd_x, ysd_in = row(*plant.measured("susp_defl"))
    yacc_x, yacc_in = row(*plant.measured("body_acc"))
    a = np.zeros((n, n))
    b = np.zeros((n, 5))
    a[:np_, :np_] = ap
    a[:np_] += bp @ in_x
    b[:np_] = bp @ in_w
    a[ir, ir] = -2 * math.pi * F_ROAD
    b[ir, 0] = V_ROAD
    a[iw:iu, iw:iu] = aw
    a[iw:iu, :] += bw @ acc_x[None, :]
    b[iw:iu, :] += bw @ acc_in[None, :]
    a[iu:ih, iu:ih] = au
    b[iu:ih, 4] = bu[:, 0]
    a[ih, ih] = -1.0 / tau
    b[ih, 1], b[ih, 4] = F_UNC / (tau * HOLD_SCALE), 1.0 / (tau * HOLD_SCALE)
    k_acc = (1 - w["rho"]) / w["acc_ref"]
    c = np.zeros((6, n))
    d = np.zeros((6, 5))
    c[0, iw:iu] = k_acc * cw[0]
    c[0] += k_acc * dw[0, 0] * acc_x
    d[0] = k_acc * dw[0, 0] * acc_in
    c[1], d[1] = sd_x / w["travel_ref"], sd_in / w["travel_ref"]
    c[2], d[2] = w["rho"] * td_x / w["tyre_ref"], w["rho"] * td_in / w["tyre_ref"]
    c[3, iu:ih] = cu[0] / F_UNC
    d[3, 4] = du[0, 0] / F_UNC
    c[4], d[4] = ysd_x, ysd_in
    c[5], d[5] = yacc_x, yacc_in
    return a, b, c, d


def _scaled(p: tuple, states: np.ndarray | None = None) -> tuple:
    """The generalised plant with u in kN and y in cm, m/s^2, and the states scaled by
    ``states`` (``x = diag(states) x_scaled``; conditioning of SB10AD)."""
    a, b, c_, d = p
    si = np.diag([1.0, 1.0, 1.0, 1.0, _U_SCALE])
    so = np.diag([1.0, 1.0, 1.0, 1.0, 1 / _Y_SCALE[0], 1 / _Y_SCALE[1]])
    if states is not None:
        t, ti = np.diag(states), np.diag(1.0 / states)
        a, b, c_ = ti @ a @ t, ti @ b, c_ @ t
    return a, b @ si, so @ c_, so @ d @ si


def _unscaled_controller(k: tuple) -> tuple:
    a, b, c_, d = k
    sy = np.diag([1 / _Y_SCALE[0], 1 / _Y_SCALE[1]])
    return a, b @ sy, _U_SCALE * c_, _U_SCALE * d @ sy


def _hinf_norm(a, b, c_, d) -> float:
    import control

    return float(control.linfnorm(control.ss(a, b, c_, d))[0])


def one_blas_thread():
    """A context running BLAS/LAPACK on one thread (threadpoolctl).

    slycot bundles its own OpenBLAS, which by default starts a thread per core: on the
    11-state problems here a call of SB10AD took 187 ms with two threads on a loaded 2-core
    machine against 5 ms on one (measured), and the bisection makes about 35 of them.

    The libraries are found once per process (a :class:`threadpoolctl.ThreadpoolController`,
    made after slycot is imported so that its OpenBLAS is among them): finding them anew costs
    3.6 ms a call, about 2 % of a design near a known gamma.
    """
    global _THREADPOOLS
    if _THREADPOOLS is None:
        import slycot  # noqa: F401  (its bundled BLAS must be loaded when the libraries are found)
        from threadpoolctl import ThreadpoolController

        _THREADPOOLS = ThreadpoolController()
    return _THREADPOOLS.limit(limits=1, user_api="blas")


_THREADPOOLS = None


def suboptimal(p: tuple, gamma: float):
    """SB10AD's central controller at ``gamma`` with its closed loop, or None.

    None when SB10AD finds none, or its closed loop is unstable or has a norm above
    ``gamma`` (relative 1e-6): the verified criterion of the module docstring.
    """
    from slycot import sb10ad
    from slycot.exceptions import SlycotError

    a, b, c_, d = p
    n, m, nz = a.shape[0], b.shape[1], c_.shape[0]
    try:
        out = sb10ad(n, m, nz, 1, 2, float(gamma), a, b, c_, d, job=4)
    except (SlycotError, ValueError, ArithmeticError):
        return None
    k = tuple(np.asarray(v, float) for v in out[1:5])
    cl = tuple(np.asarray(v, float) for v in out[5:9])
    if cl[0].size and np.max(np.linalg.eigvals(cl[0]).real) >= 0:
        return None
    if not _hinf_norm(*cl) <= gamma * (1 + 1e-6):
        return None
    return k, cl, np.asarray(out[9], float)


def gamma_optimum(
    p: tuple, guess: float | None = None, rtol: float | None = None, spread: float | None = None
) -> float:
    """Smallest gamma with a verified controller, by bisection (module docstring).

    The bisection starts from ``guess * (1 + spread)`` and ``guess / (1 + spread)`` when both
    are given (widened until they bracket it), else from ``1.05 * guess`` and a tenth below.

    Raises
    ------
    HinfError
        If no gamma up to 1e6 gives a controller.
    """
    rtol = GAMMA_RTOL if rtol is None else rtol
    if guess and spread:
        lo, hi = _bracket(p, guess, 1.0 + spread)
        return _bisect(p, lo, hi, rtol)
    hi = 1.05 * guess if guess else 1.0
    for _ in range(40):
        if suboptimal(p, hi) is not None:
            break
        hi *= 2.0
        if hi > 1e6:
            raise HinfError("weights: no stabilising H-infinity controller up to gamma = 1e6")
    lo = hi / 1.1 if guess else hi / 2.0
    for _ in range(60):
        if suboptimal(p, lo) is None:
            break
        hi, lo = lo, lo / 2.0
    return _bisect(p, lo, hi, rtol)


def _bisect(p: tuple, lo: float, hi: float, rtol: float) -> float:
    """Bisect (geometrically) a bracket ``lo`` (no controller) < ``hi`` (a verified one)."""
    while hi / lo > 1 + rtol:
        mid = math.sqrt(hi * lo)
        if suboptimal(p, mid) is not None:
            hi = mid
        else:
            lo = mid
    return hi


def _bracket(p: tuple, guess: float, factor: float) -> tuple[float, float]:
    """``(lo, hi)`` around ``guess``, ``hi / lo = factor**2`` at first, widened (the factor
    squared each time) until ``lo`` has no verified controller and ``hi`` has one."""
    hi = guess * factor
    if suboptimal(p, hi) is None:
        lo = hi
        for _ in range(60):
            factor *= factor
            hi = lo * factor
            if hi > 1e6:
                break
            if suboptimal(p, hi) is not None:
                return lo, hi
            lo = hi
        raise HinfError("weights: no stabilising H-infinity controller up to gamma = 1e6")
    lo = guess / factor
    for _ in range(60):
        if suboptimal(p, lo) is None:
            return lo, hi
        hi = lo
        factor *= factor
        lo = hi / factor
    return lo, hi


def frequency_matched(k: tuple, ts: float, outside: float = FIT_OUTSIDE) -> tuple:
    """Discretise the controller ``k`` at ``ts`` (module docstring): exact poles, fitted zeros.

    ``Ak = expm(A Ts)``, ``Ck = C``; ``[Bk; Dk]`` per input by linear least squares of the
    relative error ``(K_d(exp(j w Ts)) - K(j w))/|K(j w)|`` on 600 log-spaced frequencies from
    1e-3 Hz to 0.45/Ts, weighted 1 up to 0.1/Ts and ``outside`` above.
    """
    a, b, c_, d = k
    n, ni = b.shape
    ad = scipy.linalg.expm(a * ts)
    f = np.logspace(-3, math.log10(0.45 / ts), 600)
    w = 2 * math.pi * f
    s = 1j * w
    z = np.exp(s * ts)
    eye = np.eye(n)
    kc = c_ @ np.linalg.solve(s[:, None, None] * eye - a, np.broadcast_to(b, (f.size, n, ni)))
    kc = kc[:, 0, :] + d[0]  # (n_f, ni)
    basis = c_ @ np.linalg.solve(z[:, None, None] * eye - ad, np.broadcast_to(eye, (f.size, n, n)))
    basis = np.concatenate([basis[:, 0, :], np.ones((f.size, 1))], axis=1)  # (n_f, n + 1)
    weight = np.where(f <= 0.1 / ts, 1.0, outside)
    bd = np.zeros((n, ni))
    dd = np.zeros((1, ni))
    for j in range(ni):
        wj = weight / np.maximum(np.abs(kc[:, j]), 1e-300)
        m = basis * wj[:, None]
        r = kc[:, j] * wj
        # LAPACK's plain SVD driver with numpy's cutoff: numpy's lstsq (divide and conquer)
        # to 1e-14 relative, 4x faster on these 1200 x 13 systems
        rows = np.vstack([m.real, m.imag])
        sol = scipy.linalg.lstsq(
            rows,
            np.concatenate([r.real, r.imag]),
            cond=np.finfo(float).eps * max(rows.shape),
            lapack_driver="gelss",
            check_finite=False,
        )[0]
        bd[:, j], dd[0, j] = sol[:n], sol[n]
    return ad, bd, c_.copy(), dd


_DESIGNS: dict[tuple, HinfDesign] = {}
_GAMMA_GUESS: dict[tuple, float] = {}
_RECORDS: dict[tuple, dict] = {}


def _design_key(params: PlantParams, ts: float, weights: dict, force_gains: dict) -> tuple:
    """The cache key of a design (its first three entries: of the plant and period)."""
    return (
        params.to_vector().tobytes(),
        params.i_max,
        float(ts),
        tuple((k, float(weights[k])) for k in DESIGN_GAINS),
        tuple(sorted((k, float(v)) for k, v in force_gains.items())),
    )


def design(
    params: PlantParams, ts: float, weights: dict[str, float], force_gains: dict[str, float]
) -> HinfDesign:
    """The H-infinity design for ``weights`` on the plant ``params`` with ``force_gains``.

    Cached per inputs (a design takes about 0.3 s: the bisection's SB10AD calls).

    Parameters
    ----------
    params : PlantParams
        The nominal plant the designer knows.
    ts : float
        Control period, s.
    weights : dict
        The design gains :data:`DESIGN_GAINS`.
    force_gains : dict
        The gains of the force loop the controller commands.

    Raises
    ------
    HinfError
        If no controller exists for these weights.
    """
    w = {k: float(weights[k]) for k in DESIGN_GAINS}
    key = _design_key(params, ts, weights, force_gains)
    hit = _DESIGNS.get(key)
    if hit is not None:
        return hit
    guess_key = key[:3]
    # every step on one BLAS thread: the plant's logm and the fit's least squares too (on a
    # loaded 2-core machine multi-threaded BLAS made them 5-10x slower, measured)
    with one_blas_thread():
        p_si = _generalised(params, ts, w, {k: float(v) for k, v in force_gains.items()})
        p = _scaled(p_si)
        g_opt = gamma_optimum(p, _GAMMA_GUESS.get(guess_key))
        gamma = w["backoff"] * g_opt
        sol = suboptimal(p, gamma)
        achieved = _hinf_norm(*sol[1]) if sol is not None else math.nan
        _GAMMA_GUESS[guess_key] = g_opt
        if sol is None:  # cannot happen above a verified gamma, but never trust it silently
            raise HinfError(f"backoff: no controller at gamma = {gamma:.6g}")
        k_s, _, rcond = sol
        k = _unscaled_controller(k_s)
        discrete = frequency_matched(k, ts)
    out = HinfDesign(
        weights=w,
        gamma_opt=g_opt,
        gamma=gamma,
        gamma_achieved=achieved,
        continuous=k,
        discrete=discrete,
        ts=float(ts),
        generalised=p_si,
        rcond=rcond,
    )
    if len(_DESIGNS) > 256:
        _DESIGNS.clear()
    _DESIGNS[key] = out
    return out


def _generalised(params: PlantParams, ts: float, w: dict, fg: dict) -> tuple:
    """The generalised plant (SI units) of the design for weights ``w``, force gains ``fg``."""
    plant = outer_plant.continuous(outer_plant.discrete(params, ts, fg))
    return generalised_plant(plant, w, ts)


def realisation_at(
    params: PlantParams, ts: float, weights: dict, force_gains: dict, gamma: float
) -> np.ndarray | None:
    """The packed discrete realisation of the central controller at a given ``gamma`` (not
    ``backoff * gamma_opt``): the fixed-gamma part of :class:`HinfDerivation`'s derivative.
    None when SB10AD's controller at ``gamma`` fails the verified criterion."""
    w = {k: float(weights[k]) for k in DESIGN_GAINS}
    with one_blas_thread():
        p = _scaled(_generalised(params, ts, w, {k: float(v) for k, v in force_gains.items()}))
        sol = suboptimal(p, gamma)
        if sol is None:
            return None
        return state_space.pack(*frequency_matched(_unscaled_controller(sol[0]), ts))


def design_gamma_opt(
    params: PlantParams,
    ts: float,
    weights: dict[str, float],
    force_gains: dict[str, float],
    guess: float,
    spread: float,
) -> float:
    """The design's ``gamma_opt`` (:func:`design` without its controller), bisected from
    ``guess`` within ``spread`` relative (:func:`gamma_optimum`)."""
    hit = _DESIGNS.get(_design_key(params, ts, weights, force_gains))
    if hit is not None:
        return hit.gamma_opt
    w = {k: float(weights[k]) for k in DESIGN_GAINS}
    with one_blas_thread():
        p = _scaled(_generalised(params, ts, w, {k: float(v) for k, v in force_gains.items()}))
        return gamma_optimum(p, guess, spread=spread)


#: Gains of the force loop the design is made with (the plant it commands).
FORCE_LOOP_NAMES: tuple[str, ...] = (
    "Kp",
    "Ki",
    "f_max",
    "i_max",
    "K_ff",
    "ff_flow",
    "ff_leak",
    "ff_lead",
    "ff_P_s",
)


class HinfDerivation(c.Derivation):
    """The discrete realisation from the design and force-loop gains (:func:`design`).

    Derivative: four-point central differences (Richardson, error O(h^4)) with a step of
    3e-3 of each input's value (``rho`` 0.3: 9e-4). Two errors bound the step. Truncation:
    the tuning's constraints are sensitive to the controller's slow poles, onto which a
    difference's truncation error projects (with two-point differences at 1e-2 the outer-loop
    disk margin's derivative was 5 % off). Noise: the realisation carries SB10AD's rounding
    and the gamma bisection's resolution, which make it noisy at about 1e-8 of its size
    (measured: gamma_opt moves in the eighth digit with the state scaling alone), so a
    difference over a relative step h errs by about 1e-8/h. At 3e-3 the tuning derivative of
    every constraint is within 2e-4 of central differences of the whole problem, the level of
    those differences' own spread (tests/test_hinf.py).

    Cost: a whole design is the gamma bisection (about 30 SB10AD calls, each with its
    verification) and one controller. The derivative is therefore split at the design's
    gamma, ``R(x) = R(x, gamma(x))`` with ``gamma = backoff * gamma_opt``:
    ``dR/dx = dR/dx|gamma + dR/dgamma * dgamma/dx``. The fixed-gamma parts are four-point
    differences of single SB10AD controllers (no bisection: the differences carry none of its
    noise); ``dR/dgamma`` at a relative step :attr:`gamma_step` (the realisation moves with
    gamma smoothly: relative change over relative step 3.4 to 3.9 for steps from 1e-10 to
    1e-4, measured at the nominal design); ``dgamma/dx``, a scalar per input, is a two-point
    difference of bisected gammas at the relative step :attr:`gamma_opt_step` (its
    truncation against four points at the same step: 1e-6 to 1e-3 of the slope, measured at
    the nominal design and at a design of the fronts). Two bisections per input instead of
    four; the split derivative agrees with four-point differences of whole designs within
    their own spread (tests/test_hinf.py).
    """

    fd_step = 3e-3
    fd_order = 4
    #: Relative step in gamma of the fixed-weights differences of the realisation.
    gamma_step = 1e-4
    #: Relative step (of each input) of the two-point difference of the design's gamma.
    gamma_opt_step = 3e-3

    def __init__(self, params: PlantParams, ts: float, n: int) -> None:
        outputs = state_space.matrix_names("hinf", n, INPUTS)
        super().__init__((*DESIGN_GAINS, *FORCE_LOOP_NAMES), outputs)
        self.params = params
        self.ts = float(ts)
        self.n = n

    def _design(self, values: np.ndarray) -> HinfDesign:
        v = dict(zip(self.inputs, map(float, values), strict=True))
        return design(self.params, self.ts, v, {k: v[k] for k in FORCE_LOOP_NAMES})

    def values(self, values: np.ndarray) -> np.ndarray:
        d = self._design(values)
        if d.order != self.n:
            raise HinfError(f"weights: the design has {d.order} states, not {self.n}")
        return state_space.pack(*d.discrete)

    def _split(self, values: np.ndarray) -> tuple[dict, dict]:
        v = dict(zip(self.inputs, map(float, values), strict=True))
        return v, {k: v[k] for k in FORCE_LOOP_NAMES}

    def _at_gamma(self, values: np.ndarray, gamma: float) -> np.ndarray | None:
        w, fg = self._split(values)
        r = realisation_at(self.params, self.ts, w, fg, gamma)
        return r if r is not None and r.size == len(self.outputs) else None

    def _gamma(self, values: np.ndarray, guess: float, spread: float) -> float:
        """The design's gamma at ``values``, ``gamma_opt`` bisected from ``guess``."""
        w, fg = self._split(values)
        return w["backoff"] * design_gamma_opt(self.params, self.ts, w, fg, guess, spread)

    def _derivative(self, design: np.ndarray, free: tuple[int, ...]) -> np.ndarray:
        """The realisation's derivative split at the design's gamma (class docstring):
        ``dR/dx = dR/dx|gamma + dR/dgamma * dgamma/dx``. A column whose fixed-gamma
        controller fails the verified criterion falls back to :meth:`differences` of whole
        designs."""
        base = self._design(design)
        gamma = base.gamma

        def four_point(fun, h: float) -> np.ndarray | None:
            pts = [fun(k * h) for k in (1, -1, 2, -2)]
            if any(q is None for q in pts):
                return None
            d1 = (pts[0] - pts[1]) / (2 * h)
            d2 = (pts[2] - pts[3]) / (4 * h)
            return (4 * d1 - d2) / 3

        def moved(j: int, step: float) -> np.ndarray:
            x = design.copy()
            x[j] += step
            return x

        d_gamma = four_point(lambda e: self._at_gamma(design, gamma + e), self.gamma_step * gamma)
        jac = np.zeros((len(self.outputs), len(free)))
        for col, j in enumerate(free):
            h = self.fd_step * max(abs(design[j]), self.fd_floor)
            h_g = self.gamma_opt_step * max(abs(design[j]), self.fd_floor)
            partial = four_point(lambda e, j=j: self._at_gamma(moved(j, e), gamma), h)
            if partial is None or d_gamma is None:
                jac[:, col] = self.differences(design, (j,))[:, 0]
                continue
            slope = self._gamma_slope(moved, j, h_g, base)
            jac[:, col] = partial + d_gamma * slope
        return jac

    def _gamma_slope(self, moved, j: int, h: float, base: HinfDesign) -> float:
        """``d gamma / d x_j`` by two bisected designs at ``x_j +- h``: the first from the
        base design's gamma_opt within :data:`GUESS_SPREAD`, the second from the straight
        line through the base and the first (its error is second order in ``h``) within a
        tenth of the change the first showed (the bisection's result is the same to
        :data:`GAMMA_RTOL` from any bracket; a narrower one saves SB10AD calls)."""
        g0 = base.gamma_opt
        up = self._gamma(moved(j, h), g0, GUESS_SPREAD)
        b_up = float(moved(j, h)[self.inputs.index("backoff")])
        change = abs(up / b_up - g0) / g0
        down = self._gamma(moved(j, -h), 2 * g0 - up / b_up, max(0.1 * change, 1e-5))
        return (up - down) / (2 * h)

    def describe(self, design: np.ndarray) -> dict:
        """The design's gammas, order and checks (:func:`design_record`), and the same for
        the named designs (:data:`NAMED_DESIGNS`, nominal gains) with their disk margins
        (:func:`models.linearize.fast_margins`, 600 frequencies, as the Monte Carlo's)."""
        from suspension_study.models.catalog import make_loop
        from suspension_study.models.linearize import fast_margins, loop_transfers, margin_grid

        v = dict(zip(self.inputs, map(float, design), strict=True))
        out = design_record(self.params, self.ts, v)
        named = {}
        grid = margin_grid(self.ts, 600)
        for label, rho in NAMED_DESIGNS.items():
            name = "hinf" if label == "balanced" else f"hinf-{label}"
            loop = make_loop(name, self.params, self.ts)
            rec = design_record(self.params, self.ts, loop.controller.default_gains())
            loops = loop_transfers(loop, self.params)
            rec["disk_margin"] = {
                k: float(fast_margins(lt, grid)["disk_margin"]) for k, lt in loops.items()
            }
            rec["controller"] = name
            rec["rho"] = rho
            named[label] = rec
        out["named_designs"] = named
        return out


def hinf(
    params: PlantParams,
    ts: float = 1e-3,
    rho: float = NAMED_DESIGNS["balanced"],
    name: str = "hinf",
) -> c.Controller:
    """H-infinity output feedback from suspension deflection and body acceleration.

    Parameters
    ----------
    params : PlantParams
        The nominal plant the design (and its force loop) is made on.
    ts : float
        Control period, s.
    rho : float
        Comfort (0) to handling (1) weighting (:data:`NAMED_DESIGNS`).
    name : str
        Controller name.
    """
    fl = design_force_loop(params, ts)
    dspecs = design_specs(rho)
    weights = {s.name: s.default for s in dspecs}
    d = design(params, ts, weights, fl.gains())
    n = d.order
    values = state_space.pack(*d.discrete)
    specs = [
        *dspecs,
        *c.force_loop_specs(fl),
        *state_space.matrix_specs("hinf", values, n, INPUTS),
    ]
    info = {
        "designed_on": params.name,
        "gamma_opt": d.gamma_opt,
        "gamma": d.gamma,
        "gamma_achieved": d.gamma_achieved,
        "order": n,
    }
    return state_space.state_space_controller(
        name, "hinf", n, INPUTS, specs, HinfDerivation(params, ts, n), ts, fl, info
    )


def _weight_response(w: tuple, s: np.ndarray) -> np.ndarray:
    a, b, c_, d = w
    n = a.shape[0]
    x = np.linalg.solve(s[:, None, None] * np.eye(n) - a, np.broadcast_to(b, (s.size, n, 1)))
    return (c_ @ x)[:, 0, 0] + d[0, 0]


def weighted_response(
    design_: HinfDesign, g: np.ndarray, freq_hz: np.ndarray, dt: float
) -> np.ndarray:
    """``W_out(jw) G(.) W_in(jw)`` of a closed loop ``g`` (inputs ``[z_r, f_offset, n_sd,
    n_acc]``, outputs ``[zs_ddot, susp_defl, tyre_defl, u]``) at ``freq_hz``.

    ``g`` is the complex response, shape (n_freq, 4, 4); the weights of ``design_`` are applied
    at the same frequencies (continuous, exact), so a discrete loop (``dt > 0``) and the
    continuous design are weighted alike. Returns shape (n_freq, 4, 4).
    """
    w = design_.weights
    s = 2j * math.pi * np.asarray(freq_hz, float)
    road = V_ROAD / (s + 2 * math.pi * F_ROAD)
    ride = _weight_response(_ride_weight(), s)
    unc = _weight_response(_unc_weight(w["unc_low"], w["unc_high"], w["unc_hz"]), s)
    one = np.ones_like(s)
    w_in = np.stack([road, F_UNC * one, w["noise_sd"] * one, w["noise_acc"] * one], axis=1)
    w_out = np.stack(
        [
            (1 - w["rho"]) / w["acc_ref"] * ride,
            one / w["travel_ref"],
            w["rho"] / w["tyre_ref"] * one,
            unc / F_UNC,
        ],
        axis=1,
    )
    return w_out[:, :, None] * g * w_in[:, None, :]


def closed_loop_gamma(
    params: PlantParams, ts: float, gains: dict[str, float] | None = None, n_freq: int = 20000
) -> tuple[float, float, HinfDesign]:
    """H-infinity norm of the implemented discrete closed loop, from the toolkit's linearisation.

    The ``hinf`` loop is built with the unit-noise sensors of :mod:`models.outer_plant` and
    linearised at rest by the Jacobians of its step (:mod:`models.linearize`): inputs road
    (linearly interpolated between samples, as simulated), the run's reference (a force offset
    at the command, the design's ``F_UNC w_unc``) and the two sensor noises; outputs body
    acceleration, suspension and tyre deflection and the controller's command (``force_cmd``
    minus the offset). Weighted by the design's weights (:func:`weighted_response`), its largest
    singular value is swept on ``n_freq`` log-spaced frequencies from 1e-3 Hz to 0.9999 of
    Nyquist and refined around the peak.

    Returns
    -------
    (gamma, freq_hz, design)
        The swept norm, the frequency of its peak (Hz) and the design it belongs to.
    """
    from suspension_study.models.catalog import make_loop
    from suspension_study.models.linearize.model import _compiled, _evaluate, _x_vector
    from suspension_study.models.sensors import SENSOR_SIGNALS

    loop = make_loop("hinf", params, ts, sensors=outer_plant.UNIT_NOISE)
    g = loop.gain_vector(gains)
    values = dict(zip(loop.gain_names, g, strict=True))
    d = design(
        params,
        ts,
        {k: values[k] for k in DESIGN_GAINS},
        {k: values[k] for k in FORCE_LOOP_NAMES},
    )
    comp = _compiled(loop, ())
    a, bw, c_, dw, _, _ = _evaluate(comp, _x_vector(loop, None), params.to_vector(), g)
    names = loop.output_names
    rows = [names.index(k) for k in ("zs_ddot", "susp_defl", "tyre_defl", "force_cmd")]
    noise = [3 + SENSOR_SIGNALS.index(s) for s in INPUTS]
    # proper form of the interpolated road: xi = x - B_k1 z_r (models.linearize)
    b_road = bw[:, 0:1] + a @ bw[:, 1:2]
    d_road = dw[:, 0:1] + c_ @ bw[:, 1:2]
    b = np.hstack([b_road, bw[:, 2:3], bw[:, noise]])
    dd = np.hstack([d_road, dw[:, 2:3], dw[:, noise]])[rows]
    dd[3, 1] -= 1.0  # u = force_cmd - offset
    cc = c_[rows]

    # modal form: (zI - A)^-1 B = V diag(1/(z - lambda)) V^-1 B, O(n^2) per frequency (a
    # solve per frequency where the eigenvectors are ill-conditioned)
    lam, vec = np.linalg.eig(a)
    modal = np.linalg.cond(vec) < 1e8
    if modal:
        cv, vb = cc @ vec, np.linalg.solve(vec, b)

    def sigma(f):
        z = np.exp(2j * math.pi * f * ts)
        if modal:
            g = np.einsum("ok,fk,ki->foi", cv, 1.0 / (z[:, None] - lam[None, :]), vb) + dd
        else:
            n = a.shape[0]
            x = np.linalg.solve(
                z[:, None, None] * np.eye(n) - a, np.broadcast_to(b, (f.size, n, 4))
            )
            g = cc @ x + dd
        return np.linalg.svd(weighted_response(d, g, f, ts), compute_uv=False)[:, 0]

    f = np.logspace(-3, math.log10(0.9999 * 0.5 / ts), n_freq)
    s = sigma(f)
    k = int(np.argmax(s))
    lo, hi = f[max(k - 1, 0)], f[min(k + 1, f.size - 1)]
    best, f_best = float(s[k]), float(f[k])
    for _ in range(3):
        ff = np.linspace(lo, hi, 201)
        ss = sigma(ff)
        j = int(np.argmax(ss))
        if ss[j] > best:
            best, f_best = float(ss[j]), float(ff[j])
        lo, hi = ff[max(j - 1, 0)], ff[min(j + 1, ff.size - 1)]
    return best, f_best, d


def response_errors(d: HinfDesign, n_freq: int = 5000) -> dict[str, float]:
    """Largest relative error of the discrete controller's frequency response against the
    continuous design's, per channel and frequency, on ``n_freq`` log-spaced frequencies from
    1e-3 Hz to a tenth of the sampling rate; for the realisation used (``fit``) and for
    Tustin's method (``tustin``, for comparison)."""
    f = np.logspace(-3, math.log10(0.1 / d.ts), n_freq)
    s = 2j * math.pi * f
    z = np.exp(s * d.ts)

    def resp(k, x):
        a, b, c_, dd = k
        n = a.shape[0]
        r = np.linalg.solve(
            x[:, None, None] * np.eye(n) - a, np.broadcast_to(b, (x.size, *b.shape))
        )
        return (c_ @ r)[:, 0, :] + dd[0]

    kc = resp(d.continuous, s)
    # Tustin: s = (2/Ts)(z - 1)/(z + 1), the continuous response at the warped frequency
    warped = (2 / d.ts) * (z - 1) / (z + 1)
    out = {
        "fit": float(np.max(np.abs(resp(d.discrete, z) - kc) / np.abs(kc))),
        "tustin": float(np.max(np.abs(resp(d.continuous, warped) - kc) / np.abs(kc))),
    }
    return out


def design_record(params: PlantParams, ts: float, values: dict[str, float]) -> dict:
    """JSON-able record of the H-infinity design at the gains ``values`` with its checks.

    ``gamma_opt``, ``gamma``, ``gamma_achieved`` (1); ``gamma_discrete``: the swept norm of
    the implemented discrete loop (:func:`closed_loop_gamma`) at ``gamma_peak_hz`` (Hz),
    ``gamma_check`` = gamma_discrete/gamma_achieved - 1; ``response_error_fit`` and
    ``response_error_tustin`` (:func:`response_errors`, below a tenth of the sampling rate);
    ``order``; ``hsv_ratio`` (smallest over largest Hankel singular value of the continuous
    controller); ``design_s`` (wall time of one design from scratch: plant, generalised plant
    and the gamma bisection without a start guess, s); the weights.
    """
    import time

    import control

    w = {k: float(values[k]) for k in DESIGN_GAINS}
    fg = {k: float(values[k]) for k in FORCE_LOOP_NAMES}
    key = (params.to_vector().tobytes(), params.i_max, float(ts), tuple(w.items()),
           tuple(sorted(fg.items())))  # fmt: skip
    hit = _RECORDS.get(key)
    if hit is not None:
        return dict(hit)
    t0 = time.perf_counter()
    plant = outer_plant.continuous(outer_plant.discrete(params, ts, fg))
    p = _scaled(generalised_plant(plant, w, ts))
    with one_blas_thread():
        g_opt = gamma_optimum(p)
    elapsed = time.perf_counter() - t0
    d = design(params, ts, w, fg)
    gamma_d, f_peak, _ = closed_loop_gamma(params, ts, values)
    err = response_errors(d)
    with one_blas_thread():
        hsv = control.hsvd(control.ss(*d.continuous))
    out = {
        "kind": "hinf",
        "weights": w,
        "gamma_opt": d.gamma_opt,
        "gamma": d.gamma,
        "gamma_achieved": d.gamma_achieved,
        "gamma_discrete": gamma_d,
        "gamma_peak_hz": f_peak,
        "gamma_check": gamma_d / d.gamma_achieved - 1,
        "response_error_fit": err["fit"],
        "response_error_tustin": err["tustin"],
        "order": d.order,
        "hsv_ratio": float(hsv[-1] / hsv[0]),
        "design_s": elapsed,
        "gamma_opt_from_scratch": g_opt,
    }
    _RECORDS[key] = out
    return dict(out)
