"""Feasibility maps (pressopt.analysis.feasibility) against closed forms and cold solves.

The toy: a crank-slider (e = 0, one phase) with r, l and omega free and only the peak
acceleration as the objective, ``max|a| = r omega^2 (1 + r/l)`` at TDC (MODEL.md). Two
limits: the feed window above the strip height h, ``W(r, l) = 2 acos(c)`` with
``c = ((h - r)(2l - r + h) + r^2) / (2 r (l - r + h))`` (the slide is above h for
``|psi| < acos c``; e = 0), which grows with r and l, so ``W >= b`` is a lower limit
``r >= R(l)`` (the smaller root of ``r^2 - (h + l) r + (2 l h + h^2) / (2 (1 + cos b/2))``);
and the stroke rate ``omega >= s``. The map of (l, omega) re-optimises r: it goes to
``R(l)``, so ``f*(l, omega) = R(l) omega^2 (1 + R(l)/l)``, feasible where
``R(l) <= r_hi`` (``l >= L_min``, ``W(r_hi, L_min) = b``) and ``omega >= s``; where
infeasible, the least violation is ``max((s - omega)/s, (b - W(r_hi, l))/b)``. The slice
keeps r at the optimum's ``R(l_hi)``: feasible only on the column ``l = l_hi``.
"""

import numpy as np
import pytest
from helpers import RPM, base

from pressopt.analysis import feasibility as M
from pressopt.design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from pressopt.errors import StudyError
from pressopt.scp import solve

H = 0.015
B = np.radians(255.0)
S = 230 * RPM
R_LO, R_HI, L_LO, L_HI, W_LO, W_HI = 0.04, 0.06, 0.12, 0.30, 200 * RPM, 300 * RPM
TOL = 1e-9
OPTS = {"backend": "clarabel", "tol": TOL}


def window(r, l):
    c = ((H - r) * (2 * l - r + H) + r * r) / (2 * r * (l - r + H))
    return 2 * np.arccos(c)


def r_star(l):
    q = (2 * l * H + H * H) / (2 * (1 + np.cos(B / 2)))
    with np.errstate(invalid="ignore"):  # NaN where no r reaches the window (short rods)
        return 0.5 * ((H + l) - np.sqrt((H + l) ** 2 - 4 * q))


def f_star(l, w):
    r = r_star(l)
    return r * w**2 * (1 + r / l)


def l_min():
    from scipy.optimize import brentq

    return brentq(lambda l: window(R_HI, l) - B, L_LO, L_HI, xtol=1e-14)


def toy_problem():
    space = DesignSpace(
        [
            Variable("r", R_LO, R_HI),
            Variable("l", L_LO, L_HI),
            Variable("e", 0.0, 0.0, fixed=True),
            Variable("omega", W_LO, W_HI),
            Variable("phi", 0.0, 0.0, fixed=True),
        ]
    )
    return DesignProblem(
        base(e=0.0, phi=0.0, l=0.25, r=0.05, omega=250 * RPM),
        space,
        weights={"delta_a": 1.0},
        constraints=[
            ConstraintSpec("feed_window_min", B, height=H),
            ConstraintSpec("strokes_per_minute_min", S),
        ],
        normalisation={"delta_a": 1.0, "delta_v": 1.0, "p_loss": 1.0},
    )


@pytest.fixture(scope="module")
def toy():
    prob = toy_problem()
    res = solve(prob.to_scp(), np.array([0.05, 0.25, 250 * RPM]), **OPTS)
    assert res.success, res.message
    np.testing.assert_allclose(res.x, [r_star(L_HI), L_HI, S], rtol=1e-9)
    return prob, res


@pytest.fixture(scope="module")
def toy_map(toy):
    prob, res = toy
    return M.projection_map(prob, res, ("l", "omega"), n=15, options=OPTS)


def test_closed_forms_of_the_toy_are_the_model(toy):
    prob, _ = toy
    for r, l in ((0.045, 0.2), (0.06, 0.13), (r_star(0.25), 0.25)):
        x = np.array([r, l, 240 * RPM])
        assert prob.constraint_values(x)["feed_window_min"] == pytest.approx(
            window(r, l), rel=1e-12
        )
        assert prob.objective(x) == pytest.approx(r * (240 * RPM) ** 2 * (1 + r / l), rel=1e-9)
    assert window(r_star(0.2), 0.2) == pytest.approx(B, rel=1e-12)


def test_batch_objective_is_the_pointwise_one():
    prob = DesignProblem(
        base(),
        DesignSpace(
            [
                Variable("r", 0.04, 0.06),
                Variable("l", 0.15, 0.3),
                Variable("e", 0.0, 0.012),
                Variable("omega", 200 * RPM, 300 * RPM),
                Variable("phi", 0.0, 0.5),
            ]
        ),
    )
    rng = np.random.default_rng(3)
    X = prob.space.lower + rng.random((12, prob.n)) * (prob.space.upper - prob.space.lower)
    vb = prob.objective_values_batch(X)
    for k, x in enumerate(X):
        v = prob.objective_values(x)
        for key in v:  # p_loss: the batch brackets the kink roots of all designs at once
            tol = 1e-8 if key == "p_loss" else 1e-12
            assert vb[key][k] == pytest.approx(v[key], rel=tol), key
    np.testing.assert_allclose(prob.objective_batch(X), [prob.objective(x) for x in X], rtol=1e-8)


def test_default_pair_is_the_largest_effect_across_the_ranges(toy):
    prob, res = toy
    r, l, w = res.x
    # |df/dx| (ub - lb) from the closed form r w^2 (1 + r/l)
    effect = {
        "r": w**2 * (1 + 2 * r / l) * (R_HI - R_LO),
        "l": r**2 * w**2 / l**2 * (L_HI - L_LO),
        "omega": 2 * r * w * (1 + r / l) * (W_HI - W_LO),
    }
    top = sorted(effect, key=effect.get)[-2:]
    assert M.default_pair(prob, res.x) == tuple(n for n in ("r", "l", "omega") if n in top)


def test_grid_passes_through_the_optimum(toy):
    prob, res = toy
    g = M.map_grid(prob, res.x, ("l", "omega"), n=15, window=False)
    assert g.u[0] == L_LO and g.v[0] == W_LO and g.v[-1] == W_HI
    assert g.u[-1] == res.x[1] == pytest.approx(L_HI, rel=1e-12)  # the optimum's l
    assert g.at is not None
    assert g.v[g.at[0]] == res.x[2] and g.u[g.at[1]] == res.x[1]
    assert np.all(np.diff(g.u) > 0) and np.all(np.diff(g.v) > 0)
    w = M.map_grid(prob, res.x, ("r", "l"), [(0.042, 0.05), (None, None)], n=5)
    assert w.u[0] == 0.042 and w.u[-1] == 0.05 and w.u[w.at[1]] == res.x[0]
    # an optimum outside a range: no node of its own
    assert M.map_grid(prob, res.x, ("r", "l"), [(0.045, 0.05), (None, None)], n=5).at is None
    with pytest.raises(StudyError, match="not a free design variable"):
        M.map_grid(prob, res.x, ("r", "e"))


def test_feasible_extent_and_default_window_are_the_closed_forms(toy):
    """The feasible designs reach l down to L_min (r at r_hi just meets the window) and
    omega down to s, each up to its bound; r reaches down to R(l_hi) (the longest rod),
    up to its bound. A default axis spans that extent and MAP_MARGIN of it beyond each
    end a limit sets, within the bounds."""
    prob, res = toy
    lo, hi, limited = M.feasible_extent(prob, res.x, "l", OPTS)
    assert lo == pytest.approx(l_min(), rel=1e-7) and hi == pytest.approx(L_HI, rel=1e-12)
    assert limited == (True, False)
    lo, hi, limited = M.feasible_extent(prob, res.x, "omega", OPTS)
    assert lo == pytest.approx(S, rel=1e-9) and hi == pytest.approx(W_HI, rel=1e-12)
    assert limited == (True, False)
    lo, hi, limited = M.feasible_extent(prob, res.x, "r", OPTS)
    assert lo == pytest.approx(r_star(L_HI), rel=1e-7) and hi == pytest.approx(R_HI, rel=1e-12)
    assert limited == (True, False)
    pad = M.MAP_MARGIN * (W_HI - S)
    assert M.default_window(prob, res.x, "omega", OPTS) == pytest.approx((S - pad, W_HI))
    lo = max(R_LO, r_star(L_HI) - M.MAP_MARGIN * (R_HI - r_star(L_HI)))
    assert M.default_window(prob, res.x, "r", OPTS) == pytest.approx((lo, R_HI))
    # l's margin would reach below its bound: the bound
    assert l_min() - M.MAP_MARGIN * (L_HI - l_min()) < L_LO
    assert M.default_window(prob, res.x, "l", OPTS) == pytest.approx((L_LO, L_HI))
    # the grid's default: the window; a given end is kept, the other from the window
    g = M.map_grid(prob, res.x, ("l", "omega"), n=15, options=OPTS)
    assert g.v[0] == pytest.approx(S - M.MAP_MARGIN * (W_HI - S)) and g.v[-1] == W_HI
    assert g.at is not None and g.v[g.at[0]] == res.x[2]
    g = M.map_grid(prob, res.x, ("omega", "r"), [(None, 290 * RPM), (0.05, None)], 5, OPTS)
    assert g.u[0] == pytest.approx(S - M.MAP_MARGIN * (W_HI - S)) and g.u[-1] == 290 * RPM
    assert g.v[0] == 0.05 and g.v[-1] == R_HI
    # a variable the limits pin to a point: a window of MAP_MIN_EXTENT of its bounds
    pinned = prob.with_(
        constraints=[*prob.constraints, ConstraintSpec("strokes_per_minute_min", W_HI)]
    )
    lo, hi = M.default_window(pinned, [res.x[0], res.x[1], W_HI], "omega", OPTS)
    assert hi == W_HI
    assert lo == pytest.approx(W_HI - M.MAP_MARGIN * M.MAP_MIN_EXTENT * (W_HI - W_LO))


def test_boundary_field_on_a_grid_that_is_not_uniform():
    """A projection's slack, linear in v and violated below v = 1.0, zero (active) above:
    the field's zero level is at 1.0 on a grid whose node nearest 1.0 moved onto it
    (as map_grid moves the optimum's), whether that node moved up or down (down: a
    secant taken on uniform steps overshoots to a positive field, 0.2 at 1.0, and puts
    the crossing at 0.88)."""
    for v in ([0.2, 0.7, 1.0, 1.3, 1.6], [0.0, 0.25, 0.5, 1.0, 1.5]):
        v = np.array(v)
        grid = M.MapGrid(("a", "b"), (0, 1), np.array([0.0, 1.0]), v, None)
        pts = [
            [
                M.MapPoint(i, j, u, w, np.zeros(2), 0.0, w >= 1.0, 0.0, {"k": min(w - 1.0, 0.0)})
                for j, u in enumerate(grid.u)
            ]
            for i, w in enumerate(v)
        ]
        f = M.FeasibilityMap(grid, "projection", pts, ("k",)).boundary_field("k")[:, 0]
        k = int(np.flatnonzero(f[:-1] * f[1:] < 0)[0])
        at = v[k] - f[k] * (v[k + 1] - v[k]) / (f[k + 1] - f[k])
        assert at == pytest.approx(1.0, abs=1e-8), (v, f)


def test_small_projection_is_the_closed_form(toy):
    prob, res = toy
    fm = M.projection_map(
        prob, res, ("l", "omega"), [(0.2, None), (220 * RPM, 240 * RPM)], n=3, options=OPTS
    )
    U, V = np.meshgrid(fm.grid.u, fm.grid.v)
    np.testing.assert_array_equal(fm.feasible, V >= S)
    np.testing.assert_allclose(fm.fun[V >= S], f_star(U, V)[V >= S], rtol=1e-9)
    np.testing.assert_allclose(fm.violation[V < S], ((S - V) / S)[V < S], rtol=1e-7)


@pytest.mark.slow
def test_projection_is_the_closed_form(toy, toy_map):
    prob, res = toy
    fm = toy_map
    U, V = np.meshgrid(fm.grid.u, fm.grid.v)
    feasible = (U >= l_min()) & (V >= S * (1 - 1e-12))
    assert not fm.failed.any()
    np.testing.assert_array_equal(fm.feasible, feasible)
    assert 0 < feasible.sum() < feasible.size
    np.testing.assert_allclose(fm.fun[feasible], f_star(U, V)[feasible], rtol=1e-9)
    assert np.all(np.isnan(fm.fun[~feasible]))
    # the re-optimised r is R(l), not the optimum's (the slice's)
    r = np.array([[p.x[0] for p in row] for row in fm.points])
    np.testing.assert_allclose(r[feasible], r_star(U)[feasible], rtol=1e-9)
    assert np.ptp(r[feasible]) > 0.005
    # every point a KKT point; the optimum is a node, unsolved
    assert all(p.kkt <= TOL for row in fm.points for p in row if p.feasible)
    i, j = fm.grid.at
    assert fm.points[i][j].status == "OPTIMUM" and fm.fun[i, j] == res.fun
    # the least violation where no r helps: the larger of the two relative deficits
    viol = np.maximum((S - V) / S, (B - window(R_HI, U)) / B).clip(min=0)
    np.testing.assert_allclose(fm.violation[~feasible], viol[~feasible], rtol=1e-7, atol=1e-9)
    # where feasible, the feed window binds (r > r_lo everywhere) and the slack is zero
    g = fm.gaps("feed_window_min")
    assert np.all(np.abs(g[feasible]) <= 1e-8)
    # the constraints' values at the re-optimised designs: W(r, l) and omega
    win = np.array([[p.values["feed_window_min"] for p in row] for row in fm.points])
    np.testing.assert_allclose(win, window(r, U), rtol=1e-10)
    np.testing.assert_allclose(
        [[p.values["strokes_per_minute_min"] for p in row] for row in fm.points], V, rtol=1e-12
    )
    assert all("feed_window_min" in p.active for row in fm.points for p in row if p.feasible)


@pytest.mark.slow
def test_projection_gradient_from_the_multipliers(toy_map):
    fm = toy_map
    h = 1e-6
    for row in fm.points[::3]:
        for p in row[::3]:
            if not p.feasible or abs(p.v - S) < 1e-9:  # the kink: omega_min binds too
                continue
            du = (f_star(p.u + h, p.v) - f_star(p.u - h, p.v)) / (2 * h)
            dv = (f_star(p.u, p.v + h * 100) - f_star(p.u, p.v - h * 100)) / (200 * h)
            assert p.grad[0] == pytest.approx(du, rel=1e-5)
            assert p.grad[1] == pytest.approx(dv, rel=1e-5)


@pytest.mark.slow
def test_boundaries_on_the_projection(toy_map):
    fm = toy_map
    u, v = fm.grid.u, fm.grid.v
    # the feed window: along a row with omega >= s, the field's zero lies at L_min (the
    # secant through the two violated nodes: its error is second order in the step, 7 %
    # of it here; the first feasible node is 61 % of a step away)
    f = fm.boundary_field("feed_window_min")
    i = int(np.argmax(v >= S)) + 2
    row = f[i]
    k = int(np.flatnonzero(row[:-1] * row[1:] < 0)[0])
    at = u[k] - row[k] * (u[k + 1] - u[k]) / (row[k + 1] - row[k])
    assert at == pytest.approx(l_min(), abs=0.1 * (u[1] - u[0]))
    assert u[k + 1] - l_min() > 0.5 * (u[1] - u[0])
    # the stroke rate: its violation is linear in omega, the crossing exact
    g = fm.boundary_field("strokes_per_minute_min")[:, -1]
    k = int(np.flatnonzero(g[:-1] * g[1:] < 0)[0])
    at = v[k] - g[k] * (v[k + 1] - v[k]) / (g[k + 1] - g[k])
    assert at == pytest.approx(S, rel=1e-9)
    reg = fm.region_field()
    np.testing.assert_array_equal(reg < 0, ~fm.feasible)


@pytest.mark.slow
def test_slice_keeps_the_others_at_the_optimum(toy, toy_map):
    prob, res = toy
    sl = M.slice_map(prob, res.x, ("l", "omega"), n=15)
    assert sl.mode == "slice"
    U, V = np.meshgrid(sl.grid.u, sl.grid.v)
    r0 = res.x[0]
    fun = np.array([[p.fun for p in row] for row in sl.points])
    np.testing.assert_allclose(fun, r0 * V**2 * (1 + r0 / U), rtol=1e-9)
    np.testing.assert_allclose(
        sl.gaps("feed_window_min"), (window(r0, U) - B) / B, rtol=1e-9, atol=1e-12
    )
    np.testing.assert_allclose(sl.gaps("strokes_per_minute_min"), (V - S) / S, atol=1e-12)
    np.testing.assert_allclose(
        [[p.values["feed_window_min"] for p in row] for row in sl.points], window(r0, U), rtol=1e-10
    )
    # only the optimum's column l = l_hi holds the feed window at r = R(l_hi)
    assert not sl.feasible[:, :-1].any()
    # the slice is a subset of the projection's feasible region, and its objective is
    # no lower where both are feasible
    fm = toy_map
    assert np.all(fm.feasible[sl.feasible])
    both = sl.feasible & fm.feasible
    assert np.all(sl.fun[both] >= fm.fun[both] * (1 - 1e-9))
    # the slice's zero level of the feed window is where W(r0, l) = b: at l_hi
    assert np.all(sl.boundary_field("feed_window_min")[:, :-1] < 0)


def test_map_range_parsing():
    p = M.MapRange.parse
    assert p("r,omega") == M.MapRange(("r", "omega"))
    assert p("l , omega:11").n == 11 and p("l,omega:11").names == ("l", "omega")
    m = p("r=48 mm:52 mm,omega:9")
    assert m.names == ("r", "omega") and m.ranges == (("48 mm", "52 mm"), (None, None))
    assert m.n == 9
    m = p("r,omega=240 rpm:260 rpm:7")
    assert m.ranges[1] == ("240 rpm", "260 rpm") and m.n == 7
    assert p("auto").names is None and p("auto:9").n == 9 and p("").n is None
    for bad, msg in (
        ("r", "two design variables"),
        ("r,r", "must differ"),
        ("r:5,omega", "N goes at the end"),
        ("r,omega:x", "not an integer"),
        ("r,omega:2", "3 to 201"),
        ("r=1 mm,omega", "LO:HI"),
        ("studies/paper.toml", "after the study"),
    ):
        with pytest.raises(StudyError, match=msg):
            p(bad)


def test_map_range_resolves_units(toy):
    prob, res = toy
    names, rng = M.MapRange.parse("l=150mm:0.25 m,omega=210 rpm:").resolve(prob, res.x)
    assert names == ("l", "omega")
    assert rng[0] == pytest.approx((0.15, 0.25)) and rng[1][0] == pytest.approx(210 * RPM)
    assert rng[1][1] is None
    assert M.MapRange.parse("auto").resolve(prob, res.x)[0] == M.default_pair(prob, res.x)
    with pytest.raises(StudyError, match="not a free design variable"):
        M.MapRange.parse("r,phi").resolve(prob, res.x)


@pytest.mark.slow
def test_rows_are_independent_tasks(toy, toy_map):
    """The command line's split: the column, then any row alone from its seed, gives the
    serial map's points."""
    prob, res = toy
    grid = M.map_grid(prob, res.x, ("l", "omega"), n=15)
    tasks = M.map_tasks(prob, res, grid)
    assert tasks[0]["line"] == "column" and len(tasks) == 1 + grid.v.size
    assert len({t["key"] for t in tasks}) == len(tasks)
    column = M.run_line(prob, res, tasks[0], OPTS)
    assert [p.i for p in column] == list(range(grid.v.size))
    t = tasks[1 + 10]
    row = M.run_line(prob, res, t, OPTS, seed=column[t["k"]])
    assert [p.j for p in row] == [j for j in range(grid.u.size) if j != grid.at[1]]
    for p in row:
        q = toy_map.points[10][p.j]
        assert p.feasible == q.feasible
        if p.feasible:
            assert p.fun == pytest.approx(q.fun, rel=1e-12)


# ----- the paper study ----------------------------------------------------------------------
@pytest.mark.slow
def test_paper_map_agrees_with_cold_solves():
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
    # the objective is most sensitive to r (pinned by the stroke tolerance) and omega
    assert M.default_pair(prob, res.x) == ("r", "omega")
    fm = M.projection_map(prob, res, ("l", "phi"), n=5, options=opts)
    assert not fm.failed.any() and 0 < fm.feasible.sum() < fm.feasible.size
    i0, j0 = fm.grid.at
    assert fm.fun[i0, j0] == res.fun
    # phi = 0 leaves the whole feed window: every l is feasible there; at the optimum's
    # phi the short rods are not
    assert fm.feasible[0].all() and not fm.feasible[i0, 0]
    starts = [
        study.start(),
        prob.space.vector(prob.base),
        0.5 * (prob.space.lower + prob.space.upper),
    ]
    for i in range(0, 5, 2):
        for j in range(0, 5, 2):
            p = fm.points[i][j]
            fixed = M.fix(prob, fm.grid, p.u, p.v)
            cold = [
                solve(fixed.to_scp(), np.clip(s, fixed.space.lower, fixed.space.upper), **opts)
                for s in starts
            ]
            ok = [c for c in cold if c.success]
            assert bool(ok) == p.feasible, (i, j, [c.status.name for c in cold])
            if p.feasible:  # no cold start finds a lower f*: the chain followed the best
                assert min(c.fun for c in ok) == pytest.approx(p.fun, rel=1e-9), (i, j)
            else:  # every start ends infeasible, with the map's least violation
                assert min(fixed.violation(c.x) for c in cold) == pytest.approx(
                    p.violation, rel=1e-6
                ), (i, j)
    # the feed window's boundary line on the longest rod against a bisection of phi by
    # feasibility verdicts of cold solves
    col = fm.boundary_field("feed_window_min")[:, -1]
    v = fm.grid.v
    k = int(np.flatnonzero(col[:-1] * col[1:] < 0)[0])
    at = v[k] - col[k] * (v[k + 1] - v[k]) / (col[k + 1] - col[k])
    lo, hi = v[k], v[k + 1]
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        fixed = M.fix(prob, fm.grid, fm.grid.u[-1], mid)
        c = solve(fixed.to_scp(), np.clip(res.x, fixed.space.lower, fixed.space.upper), **opts)
        lo, hi = (mid, hi) if c.success else (lo, mid)
    assert at == pytest.approx(0.5 * (lo + hi), abs=0.3 * (v[k + 1] - v[k]))


# ----- study, command line and report ---------------------------------------------------------
def test_explore_table_maps():
    from helpers import TINY

    from pressopt.study import parse_study

    s = parse_study(TINY + '\n[explore]\nmaps = ["l,e:5", "auto"]\nmap_mode = "slice"\n')
    assert s.explore.maps == (M.MapRange(("l", "e"), n=5), M.MapRange(None))
    assert s.explore.map_mode == "slice"
    assert (
        parse_study(TINY).explore.maps == () and parse_study(TINY).explore.map_mode == "projection"
    )
    with pytest.raises(StudyError, match="explore.map_mode"):
        parse_study(TINY + '\n[explore]\nmap_mode = "cut"\n')
    with pytest.raises(StudyError, match="explore.maps"):
        parse_study(TINY + '\n[explore]\nmaps = ["l"]\n')


def _pressopt(*args):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "pressopt", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_explore_command_refuses_a_wrong_map(tmp_path, capsys):
    from helpers import TINY

    from pressopt.app.cli import main

    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    out = tmp_path / "out"
    assert main(["explore", str(f), "--map", "r,l", "-q", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "'r' is not a free design variable" in err and "['l', 'e']" in err
    assert main(["explore", str(f), "--map", "l=1 rpm:2 rpm,e", "-q", "-o", str(out)]) == 2
    assert "map l:" in capsys.readouterr().err
    assert not (out / "maps.json").exists() and not (out / "report.html").exists()


def test_explore_maps_only_computes_a_map_and_no_curve(tmp_path, capsys):
    """``--maps-only``: the map (here the default pair of a two-variable study), no price
    curve, front or sensitivity; it excludes ``--curves-only``."""
    import json

    from helpers import TINY

    from pressopt.app.cli import main

    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    out = tmp_path / "out"
    with pytest.raises(SystemExit):
        main(["explore", str(f), "--maps-only", "--curves-only", "-q", "-o", str(out)])
    assert "not allowed with argument" in capsys.readouterr().err
    args = ["explore", str(f), "--maps-only", "--slice", "-q", "-o", str(out)]
    assert main([*args, "--map", "l,e:3"]) == 0
    (m,) = json.loads((out / "maps.json").read_text())["maps"]
    assert m["names"] == ["l", "e"] and m["mode"] == "slice" and len(m["points"]) == 9
    assert not (out / "curves.json").exists()
    doc = json.loads((out / "results.json").read_text())
    assert doc.get("front") is None and not any((doc.get("sensitivity") or {}).values())
    out_text = capsys.readouterr().out  # e's optimum lies within round-off of its bound 0
    assert "0 to 10 mm" in out_text and "e-1" not in out_text.split("feasibility maps")[1]
    assert main(args) == 0  # no map named: the default pair
    (m,) = json.loads((out / "maps.json").read_text())["maps"]
    assert sorted(m["names"]) == ["e", "l"]


@pytest.mark.slow
def test_explore_command_maps_resume_and_run_on_workers(tmp_path):
    import json

    from helpers import TINY

    f = tmp_path / "tiny.toml"
    f.write_text(TINY + '[design.r]\nbounds = ["45 mm", "55 mm"]\n')
    args = [
        "explore",
        f,
        "--curves-only",
        "--points",
        "3",
        "--check-every",
        "0",
        "--map",
        "r,l:4",
        "-q",
    ]
    r = _pressopt(*args, "-o", tmp_path / "serial")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "serial" / "maps.json").read_text())
    (m,) = doc["maps"]
    assert m["names"] == ["r", "l"] and m["mode"] == "projection" and len(m["points"]) == 16
    assert m["u"][0] == pytest.approx(45) and m["u"][-1] == pytest.approx(55)
    # l/r >= 3 at r = 55 mm needs l >= 165 mm: the grid's l = 150 mm there is infeasible
    bad = [p for p in m["points"] if not p["feasible"]]
    assert bad and all(p["v"] < 3 * p["u"] for p in bad)
    assert all(p["v"] >= 3 * p["u"] for p in m["points"] if p["feasible"])
    assert "feasibility maps (pressopt explore --map):" in r.stdout
    html = (tmp_path / "serial" / "report.html").read_text()
    assert '<section id="maps">' in html and 'id="fig-map-0"' in html
    rows = (tmp_path / "serial" / "maps.csv").read_text().splitlines()
    assert len(rows) == 1 + 16
    # resumed: every task reused; the report command finds the map in the store
    r2 = _pressopt(*args, "-o", tmp_path / "serial", "--resume")
    assert r2.returncode == 0 and "0 computed" in r2.stdout
    r3 = _pressopt("report", f, "-o", tmp_path / "serial")
    assert r3.returncode == 0, r3.stderr
    assert 'id="fig-map-0"' in (tmp_path / "serial" / "report.html").read_text()
    # two worker processes give the same map
    r4 = _pressopt(*args, "-o", tmp_path / "workers", "--workers", "2")
    assert r4.returncode == 0, r4.stderr
    doc4 = json.loads((tmp_path / "workers" / "maps.json").read_text())
    assert [p["fun"] for p in doc4["maps"][0]["points"]] == [p["fun"] for p in m["points"]]
    # a slice of the same pair: one task
    r5 = _pressopt(*args, "--slice", "-o", tmp_path / "serial", "--resume")
    assert r5.returncode == 0 and "1 computed" in r5.stdout
    assert json.loads((tmp_path / "serial" / "maps.json").read_text())["maps"][0]["mode"] == "slice"


@pytest.fixture(scope="module")
def map_page(toy, tmp_path_factory):
    from pressopt.report import ReportContext, write_report

    prob, res = toy
    fm = M.projection_map(prob, res, ("l", "omega"), n=5, options=OPTS)
    sl = M.slice_map(prob, res.x, ("l", "omega"), n=5)
    front = type(
        "Front",
        (),
        {"X": np.array([[0.045, 0.28, 240 * RPM], [0.05, 0.25, 260 * RPM]]), "F": np.ones((2, 3))},
    )()
    ctx = ReportContext(
        study_name="toy",
        study_hash="0" * 64,
        version="test",
        problem=prob,
        baseline_x=prob.space.vector(prob.base),
        optimum=res,
        maps=[fm, sl],
        front=front,
    )
    path = write_report(tmp_path_factory.mktemp("maps") / "report.html", ctx)
    return path, path.read_text(), fm


def _figure(text, fid):
    import json
    import re

    m = re.search(
        f'<div id="{fid}".*?<script>\\(function\\(\\){{var s=(.*?);Plotly.newPlot', text, re.S
    )
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_report_map_figure(map_page):
    _, text, fm = map_page
    assert '<section id="maps">' in text and "Feasibility maps" in text
    fig = _figure(text, "fig-map-0")
    names = [t.get("name", "") for t in fig["data"]]
    assert names[0].startswith("f*") and names[1].startswith("infeasible")
    # f* where feasible, blank elsewhere (display units: mm and rpm on the axes)
    z = np.array([[np.nan if v is None else v for v in row] for row in fig["data"][0]["z"]])
    np.testing.assert_allclose(z, fm.fun, rtol=1e-5)
    np.testing.assert_allclose(fig["data"][0]["x"], fm.grid.u * 1e3, rtol=1e-5)  # 6 digits
    np.testing.assert_allclose(fig["data"][0]["y"], fm.grid.v * 30 / np.pi, rtol=1e-5)
    # both limits cut the map: two labelled boundary lines
    bounds = [n for n in names if n.startswith("boundary:")]
    assert bounds == [
        "boundary: minimum feed window (feed_window_min)",
        "boundary: minimum stroke rate (strokes_per_minute_min)",
    ]
    labels = {a["text"] for a in fig["layout"]["annotations"]}
    assert {"minimum feed window", "minimum stroke rate"} <= labels
    assert {"optimum", "baseline", "Pareto front designs"} <= set(names)
    opt = fig["data"][names.index("optimum")]
    assert opt["x"][0] == pytest.approx(L_HI * 1e3) and opt["y"][0] == pytest.approx(230)
    front = fig["data"][names.index("Pareto front designs")]
    assert front["x"] == pytest.approx([280, 250]) and front["y"] == pytest.approx([240, 260])
    # the slice draws its objective everywhere
    sl = _figure(text, "fig-map-1")
    assert all(v is not None for row in sl["data"][0]["z"] for v in row)
    assert "http://" not in text.split("<main>")[1]


@pytest.mark.slow
def test_report_maps_in_headless_chromium(map_page):
    import re

    from browser import DevTools, chromium, console_errors, needs_chromium, open_report

    if chromium() is None:
        pytest.skip(needs_chromium.kwargs["reason"])
    path, text, fm = map_page
    n_figures = int(re.search(r'data-figures="(\d+)"', text).group(1))
    dt = DevTools(chromium())
    try:
        open_report(dt, path.resolve().as_uri(), n_figures)
        for k in (0, 1):
            n = dt.js(f"document.getElementById('fig-map-{k}').querySelectorAll('.contour').length")
            assert n >= 3  # f*, the infeasible fill, the boundaries
            # the infeasible region is filled (plotly draws the failing side of the
            # constraint contour)
            fills = dt.js(
                f"(function(){{var a=[];document.getElementById('fig-map-{k}')"
                ".querySelectorAll('.contour path').forEach(function(p){"
                "a.push(p.style.fill||'')});return a;})()"
            )
            assert any("134, 142, 150" in f for f in fills)
        assert console_errors(dt.events) == []
        urls = [
            e["params"]["request"]["url"]
            for e in dt.events
            if e.get("method") == "Network.requestWillBeSent"
        ]
        assert all(u.startswith(("file:", "data:")) for u in urls), urls
    finally:
        dt.close()
