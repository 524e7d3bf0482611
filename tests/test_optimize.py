"""Tuning through the symbolic closed loop: gradients, solver behaviour, outputs, bad input."""

from __future__ import annotations

import json
import tomllib
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from suspension_study.models.catalog import make_loop
from suspension_study.models.parameters import get_params
from suspension_study.models.roads import make_road
from suspension_study.optimizers.ipopt import solve
from suspension_study.optimizers.problem import (
    Decision,
    TuningError,
    TuningProblem,
    TuningScenario,
    build_nlp,
)
from suspension_study.optimizers.result import FEAS_TOL
from suspension_study.study.cli import main
from suspension_study.study.infra.output import claim_out
from tests import fdcheck

PARAMS = get_params("paper")


def _problem(name: str, duration: float = 1.0, tune: tuple[str, ...] | None = None):
    loop = make_loop(name, PARAMS)
    passive = make_loop("passive", PARAMS)
    c = loop.controller
    scen = (
        TuningScenario("sine", make_road("sine", duration, 1e-3)),
        TuningScenario("iso", make_road("iso8608", duration, 1e-3, seed=1, fade=0.2)),
    )
    names = tune or tuple(s.name for s in c.gains if s.tunable)
    dec = tuple(
        Decision(s.name, s.lower, s.upper, s.default, s.scale) for s in c.gains if s.name in names
    )
    fixed = {s.name: s.default for s in c.gains if s.name not in names}
    return TuningProblem(c, dec, fixed, scen, (PARAMS,)), loop, passive


@pytest.mark.parametrize("name", ["skyhook", "af-afc"])
def test_ad_gradient_matches_central_differences(name):
    """Cost and constraint Jacobian from CasADi AD vs central finite differences, judged by
    the differences' own error (tests/fdcheck.py: steps h, 2h and h/2).

    Step h = 1e-6 in the scaled variables. The clipped signals (valve current, fuzzy inputs,
    projections) make the functions piecewise smooth, and a difference that straddles a
    kink is wrong by O(1): at the af-afc start, h = 1e-5 straddles one in H (8 % error on
    one lift-off entry) while h = 1e-6 does not; such a straddle shows as a large measured
    error (D(2h) far from D(h)) and fails the "too coarse" check instead of passing.
    """
    prob, loop, passive = _problem(name)
    parts = build_nlp(prob, loop, passive)
    f = ca.Function("f", [parts.z], [ca.vertcat(parts.cost, parts.constraints)])
    jac = ca.Function(
        "j", [parts.z], [ca.jacobian(ca.vertcat(parts.cost, parts.constraints), parts.z)]
    )
    z0 = prob.start_z()
    j_ad = np.array(jac(z0))
    d_h, err = fdcheck.with_error(lambda z: np.array(f(z)).ravel(), z0, np.full(z0.size, 1e-6))
    fdcheck.assert_matches(j_ad, d_h, err)


def _start_is_feasible(prob, loop, passive) -> bool:
    parts = build_nlp(prob, loop, passive)
    g = ca.Function("g", [parts.z], [parts.constraints])
    return bool(np.max(np.array(g(prob.start_z()))) <= 1.0)


def test_solve_reports_status_and_improves_on_a_feasible_start():
    """A short skyhook tuning from a feasible start (margin constraints on) ends feasible and
    strictly better.

    Ipopt stops at its 8-iteration limit (status reported); the result it returns must still be
    an improvement. A tuning that ends worse than it started (a decoding or sign error in the
    cost) fails here whatever the status.
    """
    prob, loop, passive = _problem("skyhook", duration=1.0)
    assert _start_is_feasible(prob, loop, passive)
    res = solve(prob, loop, passive, max_iter=8, print_level=0)
    assert isinstance(res.status, str) and res.status
    assert res.iterations <= 8
    assert res.feasible_initial and res.feasible_final
    assert res.cost_final < res.cost_initial - 1e-3, (res.cost_initial, res.cost_final)


def test_ipopt_reaches_the_optimum_of_a_one_gain_problem_found_by_grid_scan():
    """Skyhook, c_sky only (1 s sine + ISO roads): Ipopt's optimum vs a grid scan of the NLP.

    The reference is computed here on the same cost and constraint Function, without Ipopt:
    a 41-point scan of the scaled variable over its bounds locates the best feasible grid
    point; the optimum is then refined by scipy (brentq on the active constraint when the
    next grid point is infeasible, else a bounded scalar minimisation of the cost). Ipopt
    may end with the active constraint up to FEAS_TOL (1e-4) beyond 1, where the cost is
    lower by its slope times that width (measured 3e-5 relative with the force limit
    active under the physical limits), so the reference solves the constraint at the level
    Ipopt reached, after checking that level is within FEAS_TOL. Bounds: |z - z*| < 1e-4 and
    the cost within 1e-6 relative. Catches Ipopt stopping at a non-optimal point (a wrong
    gradient, a constraint scaled wrongly) or a result decoded from the wrong variable.
    """
    from scipy.optimize import brentq, minimize_scalar

    prob, loop, passive = _problem("skyhook", duration=1.0, tune=("c_sky",))
    parts = build_nlp(prob, loop, passive)
    f = ca.Function("f", [parts.z], [parts.cost, parts.constraints])

    def cost(z: float) -> float:
        return float(f(z)[0])

    def gmax(z: float) -> float:
        return float(np.max(np.array(f(z)[1])))

    d = prob.decisions[0]
    grid = np.linspace(d.to_z(d.lower), d.to_z(d.upper), 41)
    costs = np.array([cost(z) for z in grid])
    feasible = np.array([gmax(z) <= 1.0 for z in grid])
    assert feasible.any()
    k = int(np.flatnonzero(feasible)[np.argmin(costs[feasible])])
    neighbours = [j for j in (k - 1, k + 1) if 0 <= j < grid.size]
    infeasible = [j for j in neighbours if not feasible[j]]
    res = solve(prob, loop, passive, max_iter=50, print_level=0)
    assert res.success and res.feasible_final, res.status
    level = gmax(float(res.z[0]))
    assert level <= 1.0 + FEAS_TOL  # Ipopt may use the feasibility tolerance, no more
    if infeasible:  # the optimum sits on the constraint between k and that neighbour
        # the reference solves the constraint at the level Ipopt reached (<= 1 + FEAS_TOL):
        # at exactly 1 the cost differs by its slope times the tolerance's width in z
        target = max(level, 1.0)
        z_ref = brentq(lambda z: gmax(z) - target, grid[k], grid[infeasible[0]], xtol=1e-10)
    else:
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        z_ref = minimize_scalar(cost, bounds=(lo, hi), method="bounded").x
    assert abs(float(res.z[0]) - z_ref) < 1e-4, (res.z, z_ref)
    assert res.cost_final == pytest.approx(cost(z_ref), rel=1e-6)
    assert res.cost_final <= costs[feasible].min() + 1e-9  # no feasible grid point is better


def test_multistart_is_seeded():
    """Same seed, same starts; the nominal start is always the first."""
    prob, loop, passive = _problem("skyhook", duration=0.5, tune=("c_sky",))
    a = solve(prob, loop, passive, max_iter=2, print_level=0, starts=3, seed=4)
    b = solve(prob, loop, passive, max_iter=2, print_level=0, starts=3, seed=4)
    assert [s["z"] for s in a.starts] == [s["z"] for s in b.starts]
    assert len(a.starts) == 3


def test_problem_validation():
    loop = make_loop("skyhook", PARAMS)
    c = loop.controller
    scen = (TuningScenario("sine", make_road("sine", 0.5, 1e-3)),)
    with pytest.raises(TuningError, match=r"^c_sky: lower bound"):
        TuningProblem(c, (Decision("c_sky", 10.0, 1.0, 5.0),), {}, scen, (PARAMS,))
    with pytest.raises(TuningError, match=r"^c_sky: start"):
        TuningProblem(c, (Decision("c_sky", 10.0, 100.0, 5.0),), {}, scen, (PARAMS,))
    with pytest.raises(TuningError, match=r"^nope: unknown gain"):
        TuningProblem(c, (Decision("nope", 1.0, 2.0, 1.5),), {}, scen, (PARAMS,))
    flat = (TuningScenario("flat", make_road("sine", 0.5, 1e-3, amplitude=0.0)),)
    fixed = {k: v for k, v in c.default_gains().items() if k != "c_sky"}
    prob = TuningProblem(c, (Decision("c_sky", 10.0, 1e4, 100.0),), fixed, flat, (PARAMS,))
    with pytest.raises(TuningError, match=r"^scenarios.flat"):
        build_nlp(prob, loop, make_loop("passive", PARAMS))


def _run_cli(args, capsys):
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


@pytest.mark.parametrize(
    ("config", "field"),
    [
        ("[bounds.skyhook]\nnope = [1.0, 2.0]\n", "config.bounds.skyhook.nope"),
        ("[bounds.skyhook]\nc_sky = [100.0, 10.0]\n", "config.bounds.skyhook.c_sky"),
        ("[start.skyhook]\nc_sky = 1e6\n", "start.skyhook.c_sky"),
        ('[tune]\nskyhook = ["bogus"]\n', "tune"),
        ("[limits]\ntravel = -1.0\n", "limits.travel"),
        ("[limits]\npeak_allowance = 1.5\n", "config.limits.peak_allowance"),
        ('colour = "red"\n', "config.colour"),
        ("[bounds.skyhook\n", "config"),
        ("bounds = 3\n", "config.bounds"),
        ("limits = 3\n", "config.limits"),
        ('[[scenarios]]\nroad = "sine"\nsettings = "x"\n', "config.scenarios[0].settings"),
    ],
)
def test_cli_bad_config(tmp_path, capsys, config, field):
    cfg = tmp_path / "tune.toml"
    cfg.write_text(config)
    out = tmp_path / "out"
    code, err = _run_cli(
        [
            "optimize",
            "--nominal-margins",
            "--controller",
            "skyhook",
            "--config",
            str(cfg),
            "--duration",
            "0.5",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 2
    assert len(err) == 1 and field in err[0], err
    assert not out.exists()


def test_cli_optimize_writes_outputs_and_never_overwrites_good_gains(tmp_path, capsys):
    out = tmp_path / "opt"
    # a config's limits: a fixed 12 cm travel limit and no lift-off constraint (the nominal
    # skyhook meets them: a feasible start)
    cfg = tmp_path / "limits.toml"
    cfg.write_text("[limits]\ntravel = 0.12\nlift_off = false\n")
    args = [
        "optimize",
        "--nominal-margins",
        "--controller",
        "skyhook",
        "--config",
        str(cfg),
        "--duration",
        "1",
        "--max-iter",
        "6",
        "--quiet",
        "--out",
        str(out),
    ]
    code = main(args)
    capsys.readouterr()
    result = json.loads((out / "result.json").read_text())
    r = result["controllers"]["skyhook"]
    for key in ("status", "success", "cost_initial", "cost_final", "iterations", "wall_s", "gains"):
        assert key in r
    assert (out / "history.csv").is_file() and (out / "manifest.json").is_file()
    # Ipopt's own log (print level 5) is kept in a file, one iteration row per iteration
    log = (out / "ipopt-skyhook.log").read_text()
    assert "iter    objective    inf_pr" in log and "EXIT:" in log
    # From the feasible nominal start 6 iterations give a usable, better result: success,
    # exit 0, a gains file with the tuned section.
    assert r["success"] and code == 0, r["status"]
    assert r["cost_final"] < r["cost_initial"]
    gains = tomllib.loads((out / "gains.toml").read_text())
    assert gains["meta"]["params"] == "paper"
    assert gains["meta"]["dt"] == 0.001
    assert gains["skyhook"]["gains"]["c_sky"] == pytest.approx(r["gains"]["c_sky"], rel=1e-12)
    # A run that cannot succeed (0.5 mm travel limit) must not replace a good section.
    good = {"meta": {"params": "paper"}, "skyhook": {"success": True, "gains": {"c_sky": 1234.0}}}
    import tomli_w

    (out / "gains.toml").write_bytes(tomli_w.dumps(good).encode())
    code = main(
        [
            "optimize",
            "--nominal-margins",
            "--controller",
            "skyhook",
            "--duration",
            "1",
            "--max-iter",
            "1",
            "--travel",
            "0.0005",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    capsys.readouterr()
    after = tomllib.loads((out / "gains.toml").read_text())
    # the failed run's record goes to failed/; the earlier result.json stays
    assert json.loads((out / "result.json").read_text())["controllers"]["skyhook"]["success"]
    r2 = json.loads((out / "failed" / "result.json").read_text())["controllers"]["skyhook"]
    assert not r2["success"], r2["status"]  # 0.5 mm of travel cannot be met: a real failure
    assert code == 1
    assert after["skyhook"]["gains"]["c_sky"] == 1234.0


def test_powell_alternative_judged_like_ipopt():
    """Powell on the same problem: result judged on the true cost and constraints."""
    from suspension_study.optimizers.powell import solve_powell

    prob, loop, passive = _problem("skyhook", duration=0.5, tune=("c_sky", "Kp"))
    res = solve_powell(prob, loop, passive, max_iter=2, print_level=0)
    assert res.status.startswith("Powell")
    parts = build_nlp(prob, loop, passive)
    f = ca.Function("f", [parts.z], [parts.cost, parts.constraints])
    cost, g = (np.array(v).ravel() for v in f(np.array(res.z)))
    assert np.isclose(cost[0], res.cost_final, rtol=1e-12)
    assert res.feasible_final == bool(np.max(g) <= 1 + 1e-4)
    if res.success:
        assert res.feasible_final
        if res.feasible_initial:
            assert res.cost_final <= res.cost_initial + 1e-12


def test_cli_robust_and_pareto(tmp_path, capsys):
    """--robust K reports nominal and robust designs side by side; --pareto writes the front."""
    out = tmp_path / "rob"
    cfg = tmp_path / "limits.toml"  # a feasible nominal start, as in the test above
    cfg.write_text("[limits]\ntravel = 0.12\nlift_off = false\n")
    code = main(
        [
            "optimize",
            "--nominal-margins",
            "--controller",
            "skyhook",
            "--config",
            str(cfg),
            "--tune",
            "c_sky",
            "--duration",
            "1",
            "--max-iter",
            "2",
            "--robust",
            "2",
            "--pareto",
            "2",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    r = json.loads((out / "result.json").read_text())["controllers"]["skyhook"]
    assert code == (0 if r["success"] else 1), err  # the exit code follows the result
    assert code == 0, (r["status"], err)
    side = r["robust"]["side_by_side"]
    assert set(side) == {"nominal", "robust"}
    for v in side.values():
        assert np.isfinite(v["cost_on_nominal"]) and np.isfinite(v["cost_on_scatter_mean"])
    assert r["robust"]["k"] == 2
    import pandas as pd

    front = pd.read_csv(out / "pareto.csv")
    assert list(front["travel_factor"]) == [1.0, 0.5]
    assert (out / "pareto.png").is_file()


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[skyhook]\ngains = 3\n", "gains.skyhook.gains"),
        ("meta = 3\n", "gains.meta"),
        ('[meta]\ndt = "fast"\n', "gains.meta.dt"),
    ],
)
def test_bad_gains_file_types_are_user_errors(tmp_path, capsys, text, field):
    gains = tmp_path / "g.toml"
    gains.write_text(text)
    code, err = _run_cli(
        [
            "simulate",
            "--controller",
            "skyhook",
            "--road",
            "sine",
            "--duration",
            "0.2",
            "--gains",
            str(gains),
            "--out",
            str(tmp_path / "o"),
        ],
        capsys,
    )
    assert code == 2 and len(err) == 1 and field in err[0], err


def test_failed_run_leaves_existing_gains_file_untouched(tmp_path, capsys):
    """A failing tuning for another parameter set must not drop gains tuned before."""
    import tomli_w

    out = tmp_path / "opt"
    out.mkdir()
    good = {
        "meta": {"params": "paper", "dt": 0.001},
        "skyhook": {"success": True, "gains": {"c_sky": 1234.0}},
    }
    (out / "gains.toml").write_bytes(tomli_w.dumps(good).encode())
    claim_out(out, "optimize", force=True, notes=False).adopt(["gains.toml"])  # an earlier run
    before = (out / "gains.toml").read_bytes()
    code = main(
        [
            "optimize",
            "--nominal-margins",
            "--controller",
            "skyhook",
            "--tune",
            "c_sky",
            "--duration",
            "1",
            "--max-iter",
            "1",
            "--travel",
            "0.0005",
            "--params",
            "alleyne1995",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    # issue 17: a gains file of another parameter set is refused before any tuning (it
    # used to run, fail with exit 1, and a success would have dropped the paper sections)
    assert code == 2
    assert "'paper'" in err and "'alleyne1995'" in err and "--force" in err
    assert (out / "gains.toml").read_bytes() == before


# ------------------------------------------------------------------ margins in the problem


def test_every_problem_has_margin_and_damping_constraints():
    """Default limits add disk margins of both loops and the pole damping, at every plant
    of the problem and at margin_params (robust tuning adds the nominal plant there); None
    switches them off."""
    from dataclasses import replace

    from suspension_study.optimizers.problem import Limits

    prob, loop, passive = _problem("skyhook", duration=0.3, tune=("c_sky", "Kp"))
    names = build_nlp(prob, loop, passive).constraint_names
    heads = [n.split(" (")[0] for n in names]
    assert {"disk_margin[force_loop]", "disk_margin[outer_loop]", "min_damping"} <= set(heads)
    off = replace(prob, limits=Limits(disk_margin=None, min_damping=None))
    assert not any(
        "margin" in n or "damping" in n for n in build_nlp(off, loop, passive).constraint_names
    )
    other = PARAMS.with_values(name="heavy", m_s=1.2 * PARAMS.m_s)
    robust = replace(prob, params=(other,), margin_params=(PARAMS,))
    heads = [n.split(" (")[0] for n in build_nlp(robust, loop, passive).constraint_names]
    assert "disk_margin[force_loop]#0" in heads and "disk_margin[force_loop]#paper" in heads
    with pytest.raises(TuningError, match=r"limits\.disk_margin"):
        replace(prob, limits=Limits(disk_margin=2.5))
    with pytest.raises(TuningError, match=r"limits\.min_damping"):
        replace(prob, limits=Limits(min_damping=-0.1))


def test_violations_name_the_real_peak_and_limit():
    """A design that violates the force limit: the violation reports the true peak |f_a| of
    the simulated run (models.simulator, not the NLP) to 1e-9 relative, and the limit."""
    from dataclasses import replace

    from suspension_study.models.simulator import simulate
    from suspension_study.optimizers.ipopt import judged
    from suspension_study.optimizers.problem import Limits

    prob, loop, passive = _problem("skyhook", duration=0.5, tune=("c_sky",))
    prob = replace(prob, limits=Limits(force=100.0))
    parts = build_nlp(prob, loop, passive)
    _, _, violated = judged(parts, prob.start_z())
    force = [v for v in violated if v["name"].startswith("force[sine]")]
    assert force and force[0]["real_violated"] and force[0]["limit"] == 100.0
    run = simulate(loop, prob.scenarios[0].road, PARAMS, prob.gains_of(prob.start_z()))
    peak = float(np.max(np.abs(run["force"][:-1])))
    assert force[0]["value"] == pytest.approx(peak, rel=1e-9)


def test_powell_budget_stops_inside_an_iteration():
    """max_time = 0: the objective raises at its first evaluation, Powell returns the start."""
    from suspension_study.optimizers.powell import solve_powell

    prob, loop, passive = _problem("skyhook", duration=0.3, tune=("c_sky", "Kp"))
    res = solve_powell(prob, loop, passive, max_iter=50, max_time=0.0, print_level=0)
    assert res.status == "Powell: maximum wall time exceeded"
    assert res.iterations == 0 and not res.converged
    np.testing.assert_array_equal(res.z, prob.start_z())


@pytest.mark.parametrize(
    ("value", "field"),
    [("2.5", "--disk-margin"), ("x", "--min-damping"), ("-0.1", "--peak-allowance")],
)
def test_cli_bad_margin_options(tmp_path, capsys, value, field):
    with pytest.raises(SystemExit) as exc:
        main(["optimize", field, value, "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert field in capsys.readouterr().err


def test_margin_feasible_start_meets_the_margins_off_the_grid():
    """Phase 1 moves a fragile skyhook start (Kp = 1) to a point whose disk
    margins, refined off the tuning grid (fast_margins on 3000 points), and numpy pole
    damping meet the limits (0.3, 0.1); a start that already meets them is left alone."""
    from suspension_study.optimizers.ipopt import _margin_solver, margin_feasible_start
    from suspension_study.optimizers.margins import margin_verdict

    prob, loop, passive = _problem("skyhook", duration=0.3, tune=("c_sky", "Kp", "Ki"))
    # a fragile start: the designed loop's PI at the paper's Kp = 1 (disk margin < 0.3),
    # outside the default tuning range (PI_RANGE around the design), so the range is widened
    prob = replace(
        prob,
        decisions=tuple(
            replace(d, start=1.0, upper=2.0) if d.name == "Kp" else d for d in prob.decisions
        ),
    )
    parts = build_nlp(prob, loop, passive)
    lbz = np.array([d.z_bounds[0] for d in prob.decisions])
    ubz = np.array([d.z_bounds[1] for d in prob.decisions])
    phase1 = _margin_solver(parts, lbz, ubz)
    z0 = prob.start_z()
    assert margin_verdict(loop, PARAMS, prob.gains_of(z0)).verdict == "fragile"
    z1, note = margin_feasible_start(phase1, parts, z0, lbz, ubz)
    assert note.startswith("moved")
    v = margin_verdict(loop, PARAMS, prob.gains_of(z1))
    assert v.verdict == "robust", v.summary()
    z2, note = margin_feasible_start(phase1, parts, z1, lbz, ubz)
    assert note == "not needed" and np.array_equal(z2, z1)


def test_margin_verdict_calls_fragile_and_unstable_by_name():
    """Skyhook with the paper's force loop (K_ff 0, Kp 1, Ki 0.5): stable but force-loop disk
    margin ~0.13 (python-control disk_margins on the loop transfer agrees to 1e-3) -> fragile,
    with the reason; the designed nominal is robust; Kp = 10 -> unstable."""
    import control

    from suspension_study.models.force_loop import PAPER_FORCE_LOOP
    from suspension_study.models.linearize import loop_transfers
    from suspension_study.optimizers.margins import margin_verdict

    loop = make_loop("skyhook", PARAMS)
    assert margin_verdict(loop, PARAMS, {}).verdict == "robust"
    v = margin_verdict(loop, PARAMS, PAPER_FORCE_LOOP)
    assert v.verdict == "fragile"
    assert any(r.startswith("force_loop disk margin") for r in v.reasons)
    lt = loop_transfers(loop, PARAMS, PAPER_FORCE_LOOP)["force_loop"]
    w = 2 * np.pi * np.logspace(-2, np.log10(499.5), 20000)
    dm = float(control.disk_margins(lt.to_ss(), w, skew=0.0)[0])
    assert v.disk_margin["force_loop"] == pytest.approx(dm, rel=1e-3)
    bad = margin_verdict(loop, PARAMS, {"Kp": 10.0})
    assert bad.verdict == "unstable" and bad.max_abs_pole >= 1
    assert "unstable" in bad.summary()


def test_zero_command_active_hardware_exceeds_passive_peaks_within_the_allowance():
    """Why the peak limits referenced to passive carry an allowance: skyhook with its
    controller off (c_sky = 0.1 N s/m; the force loop holds f_a near 0) still exceeds passive's
    peak travel on every default scenario (measured +0.15 % step, +0.07 % sine, +0.03 % ISO
    C). With no allowance no skyhook design could meet them; the default 5 % covers it with
    room for the KS aggregate (<= 2 % above the true peak of the travel)."""
    from suspension_study.optimizers.problem import Limits
    from suspension_study.study.runs import RunSettings, run_controller
    from suspension_study.study.tuning import TuningConfig, make_scenarios

    # c_sky = 0.1 N s/m: a skyhook force below 0.1 N (and not far enough outside the tuning
    # range to be warned about, which would hide that warning from later tests)
    off = RunSettings(params=PARAMS, gains={"skyhook": {"c_sky": 0.1}})
    passive = RunSettings(params=PARAMS)
    allowance = Limits().peak_allowance
    for s in make_scenarios(TuningConfig(), 1e-3):
        _, m_off = run_controller("skyhook", s.road, off)
        _, m_p = run_controller("passive", s.road, passive)
        ratio = m_off["peak_susp_defl"] / m_p["peak_susp_defl"]
        assert 1.0 < ratio < 1.0 + allowance / 2, (s.name, ratio)


def test_progress_line_interprets_an_iteration():
    """One console line per iteration: cost against passive, largest violation, feasible."""
    from suspension_study.optimizers.ipopt import _Progress

    p = _Progress(1, 1, "skyhook", verbose=False)
    assert "8.0 % better than passive" in p.line(3, 0.92, 0.0) and "(feasible" in p.line(
        3, 0.92, 0.0
    )
    assert "(infeasible" in p.line(3, 1.02, 0.5) and "2.0 % worse than passive" in p.line(
        3, 1.02, 0.5
    )
    assert p.line(3, 0.92, 0.0).startswith("   skyhook iter   3")  # which tuning it is


def test_tuning_side_by_side_in_processes_gives_the_same_results(capfd):
    """tune_many with two worker processes returns, per controller, exactly the gains and
    costs of the serial run (each job is the same deterministic tune_one call), and every
    iteration line the two interleave names its controller (issue 28)."""
    from suspension_study.study.runs import RunSettings
    from suspension_study.study.tuning import SolverOptions, TuningConfig, tune_many

    settings = RunSettings(params=PARAMS)
    cfg = TuningConfig(duration=0.8)
    opts = SolverOptions(max_iter=3, quiet=False, margin_plants=0)
    names = ["skyhook", "lqr"]
    serial = {n: r for n, r, _, _ in tune_many(names, settings, cfg, opts, workers=1)}
    capfd.readouterr()
    parallel = {n: r for n, r, _, _ in tune_many(names, settings, cfg, opts, workers=2)}
    lines = [x for x in capfd.readouterr().out.splitlines() if " iter " in x]
    assert lines and all(x.split()[0] in names for x in lines), lines[:5]
    assert {x.split()[0] for x in lines} == set(names)
    assert set(parallel) == set(names)
    for n in names:
        assert parallel[n].gains == serial[n].gains
        assert parallel[n].cost_final == serial[n].cost_final
        assert parallel[n].status == serial[n].status
