"""The constraint explorer (pressopt.analysis.explore): price curves checked against
independent results.

* ``toy``: a crank-slider with r and omega free and only the peak acceleration as the
  objective. With e = 0 the peak is at TDC, ``max|a| = r omega^2 (1 + r/l)`` (MODEL.md,
  closed form), so the optimum sits on the lowest r and the lowest omega the limits
  allow: with the stroke-rate limit ``omega >= b`` between the design bounds of omega,
  ``f*(b) = r_lo max(b, w_lo)^2 (1 + r_lo/l)``. Its price curve is known exactly: a
  parabola that turns flat where the limit leaves the active set (``b = w_lo``, the
  variable's own lower bound takes over), and infeasible beyond ``w_hi`` (the boundary).
* the paper study's four active limits (slow): every point a KKT point, cold starts
  find no lower branch, the slope equals a central difference of re-solves.
"""

import numpy as np
import pytest
from helpers import RPM, base

from pressopt.analysis import explore as E
from pressopt.design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from pressopt.errors import StudyError
from pressopt.scp import solve

L = 0.2
R_LO, R_HI = 0.04, 0.06
W_LO, W_HI = 200 * RPM, 300 * RPM
B0 = 250 * RPM
TOL = 1e-9
OPTS = {"backend": "clarabel", "tol": TOL}


def f_star(b, r=R_LO):
    """Closed-form optimum of the toy: max|a| at TDC of the smallest r and omega."""
    w = np.maximum(b, W_LO)
    return r * w**2 * (1 + r / L)


def toy_problem(bound=B0):
    space = DesignSpace(
        [
            Variable("r", R_LO, R_HI),
            Variable("l", L, L, fixed=True),
            Variable("e", 0.0, 0.0, fixed=True),
            Variable("omega", W_LO, W_HI),
            Variable("phi", 0.0, 0.0, fixed=True),
        ]
    )
    return DesignProblem(
        base(e=0.0, phi=0.0, l=L, r=0.05, omega=B0),
        space,
        weights={"delta_a": 1.0},
        constraints=[ConstraintSpec("strokes_per_minute_min", bound)],
        normalisation={"delta_a": 1.0, "delta_v": 1.0, "p_loss": 1.0},
    )


@pytest.fixture(scope="module")
def toy():
    prob = toy_problem()
    res = solve(prob.to_scp(), np.array([0.05, 260 * RPM]), **OPTS)
    assert res.success, res.message
    np.testing.assert_allclose(res.fun, f_star(B0), rtol=1e-9)
    return prob, res


@pytest.fixture(scope="module")
def toy_curve(toy):
    prob, res = toy
    lim = E.limit(prob, "strokes_per_minute_min")
    # from below the variable's lower bound to beyond its upper bound (infeasible there)
    return E.price_curve(prob, res, lim, lo=170 * RPM, hi=335 * RPM, n=17, options=OPTS)


def test_limits_of_a_problem(toy):
    prob, res = toy
    lims = E.default_limits(prob, res.x)
    assert [lim.name for lim in lims] == ["strokes_per_minute_min", "r_min"]
    lim = lims[0]
    assert lim.kind == "constraint" and lim.tighten == 1.0 and lim.bound == B0
    r = E.limit(prob, "r_min")
    assert (r.kind, r.index, r.tighten, r.bound) == ("lower", 0, 1.0, R_LO)
    assert E.limit(prob, "omega_max").tighten == -1.0
    with pytest.raises(StudyError, match="unknown limit 'stroke_tolerance'"):
        E.limit(prob, "stroke_tolerance")


def test_plan_holds_the_limit_and_spreads_the_points(toy):
    prob, _ = toy
    lim = E.limit(prob, "strokes_per_minute_min")
    relax, tight = E.plan(lim, n=21)  # half to twice the limit
    assert len(relax) + len(tight) == 20
    assert relax[-1] == pytest.approx(B0 / 2) and tight[-1] == pytest.approx(2 * B0)
    assert np.all(np.diff(relax) < 0) and np.all(np.diff(tight) > 0)  # away from b0
    # the longer side gets more points: 0.5 b0 below, 1.0 b0 above
    assert len(tight) == pytest.approx(2 * len(relax), abs=1)
    up = E.limit(prob, "omega_max")
    relax, tight = E.plan(up, n=5)
    assert relax[0] > up.bound and tight[0] < up.bound  # an upper limit relaxes upwards
    with pytest.raises(StudyError, match="must hold its value"):
        E.plan(lim, lo=B0 * 1.1, hi=B0 * 2)


def test_toy_curve_is_the_closed_form(toy_curve):
    c = toy_curve
    pts = [p for p in c.points if p.kind != "boundary"]
    b = np.array([p.bound for p in pts])
    assert b.min() == pytest.approx(170 * RPM) and b.max() < W_HI
    assert all(p.success and p.kkt <= TOL for p in pts)  # every point a KKT point
    np.testing.assert_allclose([p.fun for p in pts], f_star(b), rtol=1e-8)
    # the slope of the curve from the multipliers: d f*/d b = 2 r b (1 + r/l) while the
    # limit binds, 0 once the variable bound of omega has taken over
    slope = np.where(b > W_LO, 2 * R_LO * b * (1 + R_LO / L), 0.0)
    s = np.array([p.slope for p in pts])
    kink = np.isclose(b, W_LO, rtol=1e-12)  # a grid point on the kink: both limits bind
    assert kink.sum() == 1
    np.testing.assert_allclose(s[~kink], slope[~kink], rtol=1e-6, atol=1e-9)
    # there the multipliers split the price between them: a slope between the one-sided ones
    assert 0 <= s[kink][0] <= 2 * R_LO * W_LO * (1 + R_LO / L) * (1 + 1e-9)
    for p in pts:
        assert ("strokes_per_minute_min" in p.active) == (p.bound >= W_LO * (1 - 1e-12))
        assert ("omega_min" in p.active) == (p.bound <= W_LO * (1 + 1e-12))
        np.testing.assert_allclose(p.metrics["delta_a"], p.fun, rtol=1e-9)


def test_toy_curve_names_and_locates_the_active_set_change(toy_curve):
    c = toy_curve
    assert len(c.changes) == 1
    ch = c.changes[0]
    assert ch.lo < W_LO < ch.hi
    assert ch.enter == ("strokes_per_minute_min",) and ch.leave == ("omega_min",)
    # the slack of the limit is linear in b on its inactive side: the secant is exact
    assert ch.at == pytest.approx(W_LO, rel=1e-9)
    assert "strokes_per_minute_min becomes active" in ch.text
    assert "omega_min leaves the active set" in ch.text


def test_toy_curve_ends_at_the_infeasibility_boundary(toy_curve):
    c = toy_curve
    assert c.boundary is not None and c.boundary.success
    # the tightest feasible stroke rate is the top of the design range of omega
    assert c.boundary.bound == pytest.approx(W_HI, rel=1e-9)
    last = c.points[-1]
    assert last.kind == "boundary" and last.bound == c.boundary.bound
    assert last.fun == pytest.approx(f_star(W_HI), rel=1e-9)
    # no point beyond it, and the curve still has all its points
    assert len(c.points) == 17 and all(p.bound <= c.boundary.bound for p in c.points)
    assert not any(p.status == "INFEASIBLE" for p in c.points)


def test_finite_difference_slopes_agree_away_from_the_change(toy_curve):
    fds = toy_curve.fd_slopes()
    clean = [d for d in fds if d["clean"]]
    assert len(clean) >= 10
    # the three-point derivative is exact for the parabola
    assert max(d["rel"] for d in clean) < 1e-6
    # across the kink the chord is not the slope: such stencils are not clean
    dirty = [d for d in fds if not d["clean"]]
    assert dirty and max(d["rel"] for d in dirty) > 0.05


def test_slope_check_by_re_solves(toy, toy_curve):
    prob, _ = toy
    lim = toy_curve.limit
    p = next(q for q in toy_curve.points if q.bound > 1.05 * W_LO and q.kind == "grid")
    chk = E.slope_check(prob, lim, p, options=OPTS)
    assert chk["success"] and chk["same_set"]
    assert chk["rel"] < 1e-6
    np.testing.assert_allclose(chk["fd"], 2 * R_LO * p.bound * (1 + R_LO / L), rtol=1e-6)


def test_interpolation_between_points(toy_curve):
    b = 0.5 * (toy_curve.points[10].bound + toy_curve.points[11].bound)
    assert toy_curve.at(b) == pytest.approx(f_star(b), rel=1e-6)  # Hermite, on a parabola
    with pytest.raises(StudyError, match="outside the curve"):
        toy_curve.at(400 * RPM)


def test_branch_check_flags_a_worse_branch(toy, toy_curve):
    prob, _ = toy
    lim = toy_curve.limit
    p = toy_curve.points[5]
    starts = [np.array([R_HI, W_HI]), np.array([0.05, 0.5 * (W_LO + W_HI)])]
    good = E.check_branch(prob, lim, p, starts, OPTS)
    assert all(good["success"]) and not good["lower"]
    assert good["best"] == pytest.approx(p.fun, rel=1e-8)
    # a point on a worse branch (its objective raised by 1 %) is caught
    from dataclasses import replace

    worse = E.check_branch(prob, lim, replace(p, fun=1.01 * p.fun), starts, OPTS)
    assert worse["lower"]


def test_variable_bound_curve(toy):
    prob, res = toy
    lim = E.limit(prob, "r_min")
    c = E.price_curve(prob, res, lim, lo=0.03, hi=0.05, n=5, options=OPTS, metrics=False)
    b = c.bounds
    np.testing.assert_allclose(c.funs, f_star(B0, r=b), rtol=1e-8)
    # d f*/d r_lo = omega^2 (1 + 2 r/l): the same sign convention as a constraint bound
    np.testing.assert_allclose(c.slopes, B0**2 * (1 + 2 * b / L), rtol=1e-6)
    assert not c.changes and c.boundary is None


def test_continuation_starts_from_the_predictor_only_where_it_proved_accurate(toy):
    """The previous design (its evaluation in the problem's cache) is the first start,
    unless the predictor was within PREDICT_TOL at the last point or a moved variable
    bound cuts the previous design off; the other one follows, then a cold start."""
    prob, res = toy
    lim = E.limit(prob, "r_min")
    x = np.asarray(res.x, float)
    pts = [(R_LO, x, res, np.inf), (R_LO - 0.001, x - [0.001, 0], res)]
    moved = lim.set(prob, R_LO - 0.002)
    pred_x = x - [0.002, 0]
    (s1, w1), (s2, w2), (s3, w3) = E._starts(moved, [*pts[:1], (*pts[1], 1.0)], R_LO - 0.002)[0]
    np.testing.assert_allclose(s1, x - [0.001, 0])  # the predictor's last error was large
    np.testing.assert_allclose(s2, pred_x, rtol=1e-12)
    assert w1 is res and w2 is res and w3 is None
    first = E._starts(moved, [*pts[:1], (*pts[1], 0.5 * E.PREDICT_TOL)], R_LO - 0.002)[0]
    np.testing.assert_allclose(first[0][0], pred_x, rtol=1e-12)  # it was accurate
    # tightening r >= lb beyond the previous design: the predictor first, clipped
    up = lim.set(prob, R_LO + 0.002)
    pts = [(R_LO, x, res, np.inf), (R_LO + 0.001, x + [0.001, 0], res, 1.0)]
    tries, pred = E._starts(up, pts, R_LO + 0.002)
    np.testing.assert_allclose(tries[0][0], x + [0.002, 0], rtol=1e-12)
    np.testing.assert_allclose(tries[1][0], x + [0.002, 0], rtol=1e-12)  # the clipped design
    assert E._predictor_error(up, pred, x + [0.002, 0]) == 0.0
    assert E._predictor_error(up, None, x) == np.inf
    # the first step of a direction: the previous design, warm and then cold
    tries, pred = E._starts(up, pts[:1], R_LO + 0.001)
    assert pred is None and len(tries) == 2 and tries[1][1] is None
    # with the boundary found, the predictor interpolates through the last two designs
    # and the boundary's, and goes first
    pts = [(R_LO, x, res, np.inf), (R_LO - 0.001, x - [0.001, 0], res, 1.0)]
    anchor = (R_LO - 0.004, x - [0.004, 0])
    tries, pred = E._starts(moved, pts, R_LO - 0.002, anchor)
    np.testing.assert_allclose(pred, pred_x, rtol=1e-12)
    np.testing.assert_allclose(tries[0][0], pred_x, rtol=1e-12)
    # the cubic through four designs is exact for designs cubic in the bound
    bs = R_LO - 0.001 * np.arange(4)
    pts = [(bi, x + [0, 1e3 * (bi - R_LO) ** 3], res, 1.0) for bi in bs]
    b = R_LO - 0.004
    pred = E._starts(lim.set(prob, b), pts, b)[1]
    np.testing.assert_allclose(pred, x + [0, 1e3 * (b - R_LO) ** 3], rtol=1e-12)


# ----- the paper study --------------------------------------------------------------------
@pytest.fixture(scope="module")
def paper():
    from pathlib import Path

    from pressopt.study import load_study

    study = load_study(Path(__file__).parents[1] / "studies" / "paper.toml")
    prob = study.problem()
    opts = {
        "backend": study.solver.backend,
        "tol": study.solver.tol,
        "max_iter": study.solver.max_iter,
    }
    res = solve(prob.to_scp(), study.start(), **opts)
    assert res.success
    return study, prob, res, opts


@pytest.mark.slow
def test_paper_price_curves_meet_the_bars(paper):
    study, prob, res, opts = paper
    lims = E.default_limits(prob, res.x)
    assert [lim.name for lim in lims] == [
        "stroke_tolerance",
        "feed_window_min",
        "e_max",
        "omega_min",
    ]
    starts = [
        study.start(),
        prob.space.vector(prob.base),
        0.5 * (prob.space.lower + prob.space.upper),
    ]
    for lim in lims:
        c = E.price_curve(prob, res, lim, n=21, options=opts, metrics=False)
        assert len(c.points) == 21
        v = E.verify(prob, c, starts, every=5, options=opts)
        assert v["kkt_ok"] and v["failed"] == 0, (lim.name, v["kkt_max"])
        assert v["branch_ok"], (lim.name, [(ch["fun"], ch["best"]) for ch in v["checks"]])
        assert v["fd_ok"], (lim.name, v["fd_max"])
        assert c.optimum.fun == res.fun and c.optimum.bound == lim.bound
        # f* falls as the limit relaxes, whichever way that is
        order = np.argsort(lim.tighten * c.bounds)  # from relaxed to tight
        assert np.all(np.diff(c.funs[order]) >= -1e-9 * abs(res.fun))
    feed = E.price_curve(prob, res, "feed_window_min", n=21, options=opts, metrics=False)
    # tightening the feed window runs out of designs near 264 deg: the boundary ends it
    assert feed.boundary is not None
    assert 255 < np.degrees(feed.boundary.bound) < 275
    # relaxing it below about 200 deg lets phi reach its upper bound: the window leaves
    names = [(ch.enter, ch.leave) for ch in feed.changes]
    assert (("feed_window_min",), ("phi_max",)) in names


# ----- first-order statements (pressopt.analysis.sensitivity.first_order_check) ------------
@pytest.mark.parametrize(
    "b0, relax, flag",
    [
        (B0, 0.02, "reliable"),  # f* = C b^2: a 2 % move misses 1 % of the change
        (B0, 0.15, "curved"),  # a 15 % move misses 8 %
        (1.05 * W_LO, 0.1, "active-set change"),  # the move passes w_lo: omega_min takes over
    ],
)
def test_first_order_statements_say_when_they_hold(b0, relax, flag):
    from pressopt.analysis.sensitivity import constraint_sensitivity

    prob = toy_problem(b0)
    res = solve(prob.to_scp(), np.array([0.05, 260 * RPM]), **OPTS)
    rec = next(
        r
        for r in constraint_sensitivity(prob, res, relax=relax, solve_options=OPTS)
        if r.name == "strokes_per_minute_min"
    )
    # one sign convention: the slope of f*(b), positive for a lower limit
    assert rec.slope == pytest.approx(2 * R_LO * b0 * (1 + R_LO / L), rel=1e-6)
    assert rec.predicted == pytest.approx(-rec.slope * relax * b0, rel=1e-12)
    b = max((1 - relax) * b0, W_LO)
    assert rec.resolved == pytest.approx(f_star(b) - f_star(b0), rel=1e-6)
    assert rec.first_order == flag
    assert rec.second_order == pytest.approx(rec.resolved - rec.predicted, rel=1e-12)
    if flag == "active-set change":
        assert rec.changes == ("omega_min enters", "strokes_per_minute_min leaves")
        assert (
            "NOT RELIABLE, the active set changes within the move: omega_min enters; "
            "strokes_per_minute_min leaves" in rec.check
        )
    elif flag == "curved":
        assert "NOT RELIABLE, the curve bends" in rec.check
    else:
        assert "NOT RELIABLE" not in rec.check and rec.changes == ()
    assert "slope df*/db = " in rec.check and " per spm" in rec.check


# ----- the command ---------------------------------------------------------------------------
def _tiny(tmp_path):
    from helpers import TINY

    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    return f


def _pressopt(*args):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "pressopt", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_explore_command_refuses_an_unknown_limit(tmp_path, capsys):
    from pressopt.app.cli import main

    study = _tiny(tmp_path)
    code = main(
        ["explore", str(study), "--limit", "feed_window_min", "-q", "-o", str(tmp_path / "out")]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert "unknown limit 'feed_window_min'" in err and "rod_ratio_min" in err
    assert not (tmp_path / "out" / "explore.json").exists()  # nothing computed
    code = main(
        ["explore", str(study), "--limit", "l_max=300 mm:200", "-q", "-o", str(tmp_path / "out")]
    )
    assert code == 2 and "limit l_max" in capsys.readouterr().err


def test_explore_table_of_a_study(tmp_path):
    from helpers import TINY

    from pressopt.study import parse_study

    s = parse_study(
        TINY + '\n[explore]\nlimits = ["rod_ratio_min=2.5:4.5:9", "l_max"]\n'
        "points = 11\ncheck_every = 0\n"
    )
    assert s.explore.points == 11 and s.explore.check_every == 0 and s.explore.active
    assert [(r.name, r.lo, r.hi, r.n) for r in s.explore.limits] == [
        ("rod_ratio_min", "2.5", "4.5", 9),
        ("l_max", None, None, None),
    ]
    prob = s.problem()
    lim, lo, hi = s.explore.limits[0].resolve(prob)
    assert (lim.name, lo, hi) == ("rod_ratio_min", 2.5, 4.5)
    lim, lo, hi = E.LimitRange.parse("l_max=350mm:0.5 m").resolve(prob)
    assert (lo, hi) == pytest.approx((0.35, 0.5))
    with pytest.raises(StudyError, match="explore.points"):
        parse_study(TINY + "\n[explore]\npoints = 2\n")
    with pytest.raises(StudyError, match="unknown key 'explore.limit'"):
        parse_study(TINY + "\n[explore]\nlimit = []\n")


@pytest.mark.slow
def test_explore_command_end_to_end_resumes_and_runs_on_workers(tmp_path):
    import json

    study = _tiny(tmp_path)
    args = [
        "explore",
        study,
        "--curves-only",
        "--points",
        "7",
        "--check-every",
        "3",
        "--limit",
        "rod_ratio_min=3:5.5:6",
        "-q",
    ]
    r = _pressopt(*args, "-o", tmp_path / "serial")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "serial" / "explore.json").read_text())
    by = {c["limit"]: c for c in doc["curves"]}
    assert set(by) == {"e_min", "rod_ratio_min"}  # the active bound, and the one named
    rr = by["rod_ratio_min"]
    assert len(rr["points"]) == 6 and rr["points"][0]["bound"] == pytest.approx(3.0)
    assert rr["points"][-1]["bound"] == pytest.approx(5.5)
    # l/r >= b binds only above the optimum's l/r (4.82): flat, then rising
    flat = [p for p in rr["points"] if p["bound"] < 4.8]
    assert all(p["fun"] == pytest.approx(rr["fstar"], rel=1e-9) for p in flat)
    assert rr["points"][-1]["fun"] > rr["fstar"]
    assert any("rod_ratio_min becomes active" in c["text"] for c in rr["changes"])
    for c in doc["curves"]:
        s = c["summary"]
        assert s["kkt_ok"] and s["branch_ok"] and s["failed"] == 0
    rows = (tmp_path / "serial" / "explore.csv").read_text().splitlines()
    assert len(rows) == 1 + sum(len(c["points"]) for c in doc["curves"])
    assert "price curves (pressopt explore):" in r.stdout
    assert "rod_ratio_min becomes active" in r.stdout
    # resumed: every task is reused
    r2 = _pressopt(*args, "-o", tmp_path / "serial", "--resume")
    assert r2.returncode == 0 and "0 computed" in r2.stdout
    # two worker processes give the same curves
    r3 = _pressopt(*args, "-o", tmp_path / "workers", "--workers", "2")
    assert r3.returncode == 0, r3.stderr
    doc3 = json.loads((tmp_path / "workers" / "explore.json").read_text())
    for a, b in zip(doc["curves"], doc3["curves"], strict=True):
        assert [p["fun"] for p in a["points"]] == [p["fun"] for p in b["points"]]


# ----- the report's section ------------------------------------------------------------------
@pytest.fixture(scope="module")
def explore_page(toy, toy_curve, tmp_path_factory):
    from pressopt.report import ReportContext, write_report

    prob, res = toy
    lim = E.limit(prob, "r_min")
    r_curve = E.price_curve(prob, res, lim, lo=0.03, hi=0.05, n=5, options=OPTS)
    ctx = ReportContext(
        study_name="toy",
        study_hash="0" * 64,
        version="test",
        problem=prob,
        baseline_x=prob.space.vector(prob.base),
        optimum=res,
        explore=[(toy_curve, None), (r_curve, None)],
    )
    path = write_report(tmp_path_factory.mktemp("explore") / "report.html", ctx)
    return path, path.read_text(), ctx


def _explore_blob(text):
    import json
    import re

    from pressopt.report.explore import EXPLORE_BLOB_ID

    m = re.search(
        f'<script type="application/json" id="{EXPLORE_BLOB_ID}">(.*?)</script>', text, re.S
    )
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_report_section_holds_every_point_of_every_curve(explore_page, toy_curve):
    _, text, ctx = explore_page
    assert '<section id="explore">' in text
    blob = _explore_blob(text)
    assert [c["limit"] for c in blob["curves"]] == ["strokes_per_minute_min", "r_min"]
    c0 = blob["curves"][0]
    assert len(c0["points"]) == len(toy_curve.points)
    assert c0["points"][c0["start"]]["kind"] == "optimum"
    assert c0["points"][-1]["kind"] == "boundary"
    # the slider's numbers are the curve's, in display units (spm for the stroke rate)
    np.testing.assert_allclose(
        [p["b"] for p in c0["points"]], toy_curve.bounds * 30 / np.pi, rtol=1e-6
    )
    np.testing.assert_allclose([p["f"] for p in c0["points"]], toy_curve.funs, rtol=1e-7)
    # the design table: r [mm], omega [rpm] first, then the measures
    rows = [r["label"] for r in blob["rows"]]
    assert rows[0].startswith("crank radius") and rows[1].startswith("crank speed")
    om = [p["design"][1] for p in c0["points"]]
    np.testing.assert_allclose(om, np.maximum(toy_curve.bounds, W_LO) * 30 / np.pi, rtol=1e-6)
    # motion and drive precomputed per point, and they differ along the curve
    a = [max(abs(v) for v in p["motion"]["a"]) for p in c0["points"]]
    np.testing.assert_allclose(a, [p.fun for p in toy_curve.points], rtol=2e-3)  # 3-deg grid
    # the stroke rate leaves the geometry alone; the bound of r moves the crank pin
    assert len({tuple(p["drive"]["y"]) for p in c0["points"]}) == 1
    c1 = blob["curves"][1]
    ys = [p["drive"]["y"] for p in c1["points"]]
    np.testing.assert_allclose(
        [y[1] for y in ys], [p["design"][0] for p in c1["points"]], rtol=1e-4
    )  # the crank pin at TDC is r above the pivot
    for k in (0, 1):
        assert f'id="explore-slider-{k}"' in text and f'id="fig-explore-curve-{k}"' in text
    assert (
        "http://" not in text.split("<main>")[1]
        and "https://" not in text.split("<main>")[1].split("plotly-js")[0]
    )


@pytest.mark.slow
def test_report_sliders_in_headless_chromium(explore_page):
    import re

    from browser import DevTools, chromium, console_errors, needs_chromium, open_report

    if chromium() is None:
        pytest.skip(needs_chromium.kwargs["reason"])
    path, text, _ = explore_page
    blob = _explore_blob(text)
    n_figures = int(re.search(r'data-figures="(\d+)"', text).group(1))
    dt = DevTools(chromium())
    try:
        open_report(dt, path.resolve().as_uri(), n_figures)
        c0 = blob["curves"][0]
        start = c0["start"]
        assert dt.js("document.body.getAttribute('data-explore-selected')") == f"0:{start}"
        before = dt.js("document.getElementById('fig-explore-motion').data[3].y")
        for target in (0, len(c0["points"]) - 1):
            # a real drag of the slider's thumb would do the same: set it, fire `input`
            dt.js(
                f"(function(){{var s=document.getElementById('explore-slider-0');"
                f"s.value={target};s.dispatchEvent(new Event('input'));}})()"
            )
            assert dt.wait(
                f"document.body.getAttribute('data-explore-selected') === '0:{target}'", timeout=10
            )
            p = c0["points"][target]
            cell = dt.js("document.getElementById('explore-sel-1').textContent")
            assert float(cell) == pytest.approx(p["design"][1], rel=1e-5)  # crank speed
            marker = dt.js(
                "(function(){var d=document.getElementById('fig-explore-curve-0')"
                ".data[2];return [d.x[0], d.y[0]];})()"
            )
            assert marker == pytest.approx([p["b"], p["f"]], rel=1e-9)
            v = dt.js("document.getElementById('fig-explore-motion').data[3].y")
            assert v == pytest.approx(p["motion"]["v"], rel=1e-9)
            drive = dt.js("document.getElementById('fig-explore-drive').data[1].y")
            assert [d for d in drive if d is not None] == pytest.approx(
                [d for d in p["drive"]["y"] if d is not None], rel=1e-9
            )
            label = dt.js("document.getElementById('explore-value-0').textContent")
            assert label.startswith("minimum stroke rate = ")
        assert v != before  # the motion moved with the slider
        assert "infeasible beyond" in label  # the last point is the boundary
        assert console_errors(dt.events) == []
        urls = [
            e["params"]["request"]["url"]
            for e in dt.events
            if e.get("method") == "Network.requestWillBeSent"
        ]
        assert all(u.startswith(("file:", "data:")) for u in urls), urls
    finally:
        dt.close()
