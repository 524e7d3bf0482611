"""Trade-off fronts (study.tradeoff): the walk along a front, its repair, the grid, the table.

The default tier checks the bookkeeping with a stand-in for the tuning (a known monotone
function of epsilon, or one that a warm start can improve), so that the rules are tested on
numbers computed here; the slow tier runs real fronts and checks the acceptance: every ok
point meets its epsilon within 1e-3 and the cost is monotone in epsilon within 1e-3.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from suspension_study.models.parameters import get_params
from suspension_study.study import tradeoff as tr
from suspension_study.study.errors import UserError
from suspension_study.study.runs import RunSettings

PARAMS = get_params("paper")


def _spec(**kw) -> tr.TradeoffSpec:
    base = dict(
        settings=RunSettings(params=PARAMS, jit=False),
        controllers=("skyhook", "lqr"),
        points=5,
        duration=1.0,
        margin_plants=0,
        max_iter=3,
        ablation=(),
        mc_samples=0,
    )
    base.update(kw)
    return tr.TradeoffSpec(**base)


def _point(controller, front, index, eps, status, cost, x):
    q = tr.FRONTS[front].quantity if front in tr.FRONTS else "rattle_space_use"
    return {
        "controller": controller,
        "front": front,
        "index": index,
        "epsilon": eps,
        "status": status,
        "ipopt_status": "Solve_Succeeded",
        "cost": cost,
        "metrics": {q: x, "iso2631_awk": cost, "rattle_space_use": x, "rms_dyn_tyre_load_ratio": x},
        "gains": {},
        "z": [cost],
        "constraints": {},
        "message": "",
        "iterations": 1,
        "wall_s": 0.0,
    }


class _FakeSolver:
    """Cost of a point: 1 + (x_anchor - eps)^2 for eps >= reach, else infeasible; the
    forward pass (warm start from the looser point) ends 0.05 too high at point 2, and a
    start from the tighter neighbour fixes it (a tuned result is never worse than a feasible
    start), so the repair pass must run there."""

    def __init__(self, anchor_x=0.3, reach=0.2):
        self.anchor_x, self.reach = anchor_x, reach
        self.calls: list[tuple] = []
        self.starts: list[tuple] = []
        self.anchor_gains = {"H": 0.168, "K_e": 2.0}

    def __call__(
        self,
        spec,
        controller,
        front,
        index,
        epsilon,
        z,
        quiet=True,
        fixed=None,
        objective=None,
        start_gains=None,
    ):
        self.calls.append((controller, front, index, epsilon, None if z is None else z[0]))
        self.starts.append((controller, front, index, start_gains, fixed))
        if front is None:
            anchor = _point(controller, "anchor", 0, None, "ok", 1.0, self.anchor_x)
            return anchor | {"gains": dict(self.anchor_gains)}
        if front == "ablation":
            return _point(controller, front, index, None, "ok", 1.1, self.anchor_x) | {
                "fixed": fixed,
                "plants": {},
            }
        if index == -1:
            return _point(controller, front, -1, None, "ok", 2.0, self.reach)
        if epsilon < self.reach:
            return _point(controller, front, index, epsilon, "infeasible", 3.0, self.reach)
        cost = 1.0 + (self.anchor_x - epsilon) ** 2
        repaired = z is not None and z[0] < cost
        if index == 2 and not repaired:
            cost += 0.05
        return _point(controller, front, index, epsilon, "ok", cost, epsilon)


@pytest.fixture
def fake(monkeypatch):
    solver = _FakeSolver()
    monkeypatch.setattr(tr, "solve_point", solver)
    monkeypatch.setattr(tr, "reference_points", lambda spec: [])
    monkeypatch.setattr(
        tr,
        "passive_point",
        lambda spec: _point("passive", "passive", 0, None, "ok", 1.0, 0.35) | {"front": "passive"},
    )
    return solver


def test_walk_repairs_and_skips_below_the_tight_end(fake, tmp_path):
    """Loose to tight, warm-started from the looser neighbour; point 2 (worse than its tighter
    neighbour) is solved again from that neighbour and ends no worse; points below the
    controller's tight end (0.2) are not attempted, and say why. Grid: anchor 0.3 down to
    the tightest end 0.2, 5 points."""
    res = tr.run_tradeoff(_spec(fronts=("rattle",)), tmp_path / "run")
    df = res.to_pandas()
    front = df[(df.front == "rattle") & (df.controller == "skyhook")].sort_values("index")
    grid = res.grids["rattle"]
    np.testing.assert_allclose(grid, np.linspace(0.3, 0.2, 5))
    ok = front[(front.status == "ok") & (front["index"] >= 0)]
    assert list(ok["index"]) == [0, 1, 2, 3, 4]
    costs = ok.sort_values("epsilon")["cost"].to_numpy()
    assert np.all(np.diff(costs) <= 1e-12)  # tighter -> no cheaper
    repairs = [c for c in fake.calls if c[1] == "rattle" and c[2] == 2]
    assert len(repairs) == 2 and repairs[1][4] is not None  # forward, then from point 3
    assert (front["index"] == -1).sum() == 1  # the tight end is on the front


def test_infeasible_points_stop_the_walk_with_a_reason(monkeypatch, tmp_path):
    """Without a tight end, two infeasible points in a row: the rest are 'not attempted'."""
    solver = _FakeSolver(reach=0.28)

    def no_end(spec, controller, front, index, epsilon, z, quiet=True, fixed=None, **kw):
        if index == -1:
            return _point(controller, front, -1, None, "failed", math.nan, math.nan)
        return solver(spec, controller, front, index, epsilon, z)

    monkeypatch.setattr(tr, "solve_point", no_end)
    monkeypatch.setattr(tr, "reference_points", lambda spec: [])
    monkeypatch.setattr(
        tr, "passive_point", lambda spec: _point("passive", "passive", 0, None, "ok", 1.0, 0.35)
    )
    res = tr.run_tradeoff(
        _spec(controllers=("skyhook",), fronts=("rattle",), points=8), tmp_path / "r"
    )
    df = res.to_pandas()
    f = df[(df.front == "rattle") & (df["index"] >= 0)].sort_values("index")
    assert len(f) == 8  # every grid point is in the table
    statuses = list(f.status)
    first_bad = statuses.index("infeasible")
    assert statuses[first_bad + 1] == "infeasible"
    assert set(statuses[first_bad + 2 :]) == {"not attempted"}
    assert all("infeasible" in m for m in f.message[first_bad + 2 :])


def test_points_the_chain_lost_are_solved_from_the_tight_end(monkeypatch, tmp_path):
    """The run of issue 24's fronts: LQR's rattle chain ended infeasible at two points between
    a feasible anchor and a reachable tight end, and the tighter points were 'not attempted'.
    Here warm starts from the looser side fail at points 2 and 3; the tight end (0.2) meets
    every bound of the grid, so each lost point is solved again from its design, and the
    points after them are attempted instead of skipped."""
    solver = _FakeSolver()
    end_z = 2.0  # the tight end's design (its z is its cost in the fake)

    def lossy(spec, controller, front, index, epsilon, z, quiet=True, fixed=None, **kw):
        if front is not None and index in (2, 3) and (z is None or z[0] != end_z):
            solver.calls.append((controller, front, index, epsilon, None if z is None else z[0]))
            return _point(controller, front, index, epsilon, "infeasible", 3.0, 0.4)
        return solver(spec, controller, front, index, epsilon, z)

    monkeypatch.setattr(tr, "solve_point", lossy)
    monkeypatch.setattr(tr, "reference_points", lambda spec: [])
    monkeypatch.setattr(
        tr, "passive_point", lambda spec: _point("passive", "passive", 0, None, "ok", 1.0, 0.35)
    )
    res = tr.run_tradeoff(
        _spec(controllers=("skyhook",), fronts=("rattle",), points=6), tmp_path / "r"
    )
    df = res.to_pandas()
    f = df[(df.front == "rattle") & (df["index"] >= 0)].sort_values("index")
    assert list(f.status.str.startswith("ok")) == [True] * 6, list(f.status)
    from_end = [c for c in solver.calls if c[2] in (2, 3) and c[4] == end_z]
    assert len(from_end) >= 2
    # (monotonicity is the repair pass's, tested above; this fake refuses every start of
    # points 2 and 3 but the tight end's, the repair's included)


def test_ablation_starts_from_the_anchor_design(fake, tmp_path):
    """Every fixed AFC weight is tuned from the anchor's design (feasible for the same
    problem but for H), with H held at the weight."""
    spec = _spec(controllers=("af-afc",), fronts=("rattle",), ablation=(0.0, 0.5))
    tr.run_tradeoff(spec, tmp_path / "run")
    abl = [s for s in fake.starts if s[1] == "ablation"]
    assert [s[2] for s in sorted(abl, key=lambda s: s[2])] == [0, 1]
    for _, _, i, start, fixed in abl:
        assert start == fake.anchor_gains and fixed == {"H": spec.ablation[i]}


def test_resume_keeps_finished_points_and_refuses_other_arguments(fake, tmp_path):
    out = tmp_path / "run"
    tr.run_tradeoff(_spec(fronts=("rattle",)), out)
    n_calls = len(fake.calls)
    files = sorted(p.name for p in (out / "points").glob("*.json"))
    res = tr.run_tradeoff(_spec(fronts=("rattle",)), out, resume=True)
    assert len(fake.calls) == n_calls  # nothing solved again
    assert sorted(p.name for p in (out / "points").glob("*.json")) == files
    assert len(res.points) > 0
    with pytest.raises(UserError, match="resume: arguments differ"):
        tr.run_tradeoff(_spec(fronts=("rattle",), points=6), out, resume=True)
    with pytest.raises(UserError, match="already holds a trade-off run"):
        tr.run_tradeoff(_spec(fronts=("rattle",)), out)
    # a damaged point file is solved again, not trusted
    victim = out / "points" / files[0]
    victim.write_text("{ not json")
    tr.run_tradeoff(_spec(fronts=("rattle",)), out, resume=True)
    assert len(fake.calls) == n_calls + 1
    assert json.loads(victim.read_text())["controller"]
    # a point stored at another bound (the grid of other anchors) is solved again
    moved = out / "points" / "skyhook__rattle__01.json"
    point = json.loads(moved.read_text())
    moved.write_text(json.dumps(point | {"epsilon": point["epsilon"] + 0.01}))
    n_calls = len(fake.calls)
    tr.run_tradeoff(_spec(fronts=("rattle",)), out, resume=True)
    assert [c[2] for c in fake.calls[n_calls:]] == [1]
    assert json.loads(moved.read_text())["epsilon"] == pytest.approx(point["epsilon"])


def test_dominated_points_and_ties():
    """A point another beats in both comfort and quantity is dominated; comfort within 0.5 %
    is a tie in the headline."""
    pts = [
        _point("lqr", "rattle", 0, 0.3, "ok", 1.00, 0.30),
        _point("lqr", "rattle", 1, 0.25, "ok", 0.99, 0.25),  # beats point 0 in both
        _point("lqr", "rattle", 2, 0.2, "ok", 1.20, 0.20),
        _point("skyhook", "rattle", 1, 0.25, "ok", 0.992, 0.25),
        _point("lqr", "anchor", 0, None, "ok", 0.80, 0.3),
        _point("skyhook", "anchor", 0, None, "ok", 0.803, 0.3),
    ]
    spec = _spec()
    df = tr.points_frame(pts, spec)
    dom = df[(df.front == "rattle") & (df.controller == "lqr")].set_index("index")["dominated"]
    assert list(dom) == [True, False, False]
    # the anchor competes: a point at the anchor's quantity but worse comfort is dominated
    # (the spur of AF-AFC's road-holding front in a full run: a_w 0.979 against 0.912)
    spur = [_point("lqr", "rattle", 0, 0.3, "ok", 0.95, 0.30), pts[4]]
    assert bool(tr.points_frame(spur, spec).query("front == 'rattle'")["dominated"].iloc[0])
    even = [_point("lqr", "rattle", 0, 0.3, "ok", 0.80, 0.30), pts[4]]  # equal: not dominated
    assert not bool(tr.points_frame(even, spec).query("front == 'rattle'")["dominated"].iloc[0])
    result = tr.TradeoffResult(spec, pts, {"rattle": [0.3, 0.25, 0.2]}, 0.0)
    head = tr.headline(result, df)
    assert sorted(head["default"]["best"]) == ["lqr", "skyhook"]  # 0.80 vs 0.803: a tie
    at = head["rattle"][1]
    assert sorted(at["best"]) == ["lqr", "skyhook"] and at["epsilon"] == 0.25
    assert head["rattle"][2]["best"] == ["lqr"]


def test_columns_are_documented_and_spec_refuses_bad_input():
    df = tr.points_frame([_point("lqr", "rattle", 0, 0.3, "ok", 1.0, 0.3)], _spec())
    assert list(df.columns) == list(tr.COLUMNS)
    assert all(isinstance(u, str) and d for u, d in tr.COLUMNS.values())
    for bad, field in (
        (dict(controllers=("passive",)), "controllers"),
        (dict(fronts=("comfort",)), "fronts"),
        (dict(points=1), "points"),
        (dict(cost="vdv"), "cost"),
        (dict(ablation=(2.0,)), "ablation"),
        (dict(mc_samples=-1), "mc_samples"),
    ):
        with pytest.raises(UserError, match=field):
            _spec(**bad)


@pytest.mark.slow
def test_real_fronts_meet_their_epsilon_and_are_monotone(tmp_path):
    """Skyhook and LQR, both fronts, 8 points, 2 s scenarios, the default limits: every ok
    point's true front quantity (from a simulation of its design) is within 1e-3 of its
    bound, and along each front the cost does not fall as the bound tightens (by more than
    1e-3): the acceptance of the issue, at a reduced length."""
    spec = _spec(points=8, duration=2.0, max_iter=40, fronts=tuple(tr.FRONTS))
    res = tr.run_tradeoff(spec, tmp_path / "run", workers=2)
    df = res.to_pandas()
    for (c, f), g in df[df.front.isin(tuple(tr.FRONTS)) & (df["index"] >= 0)].groupby(
        ["controller", "front"]
    ):
        assert len(g) == 8, (c, f)
        q = tr.FRONTS[f].quantity
        ok = g[g.status == "ok"].sort_values("epsilon", ascending=False)
        assert (ok[q] <= ok["epsilon"] + 1e-3).all(), (c, f)
        assert np.all(np.diff(ok["cost"].to_numpy()) >= -1e-3), (c, f)
    assert isinstance(res.ablation(), pd.DataFrame)
