"""Pareto fronts (pressopt.analysis.pareto): dominance, sweeps on fronts known in closed form,
front quality, and a small press front of verified local optima."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import TINY, base
from hypothesis import given, settings
from hypothesis import strategies as st

from pressopt.analysis import pareto
from pressopt.design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from pressopt.errors import StudyError
from pressopt.scp import Problem, SmoothTerm, Status


# ----------------------------------------------------------------- test problems
def convex():
    """min (|x|^2, |x - (1, 0)|^2): front x = (t, 0), F = (t^2, (1 - t)^2), t in [0, 1]."""
    base_ = Problem(n=2, lb=np.array([-1.0, -1.0]), ub=np.array([2.0, 2.0]))
    terms = {
        "f1": SmoothTerm(lambda x: x @ x, lambda x: 2 * x, name="f1"),
        "f2": SmoothTerm(
            lambda x: (x[0] - 1) ** 2 + x[1] ** 2,
            lambda x: np.array([2 * (x[0] - 1), 2 * x[1]]),
            name="f2",
        ),
    }
    return pareto.Objectives.from_terms(base_, terms, x0=np.array([0.3, 0.4]), scales=np.ones(2))


def nonconvex():
    """min (x1, 1 - (x1 + x1^2)/2 + x2^2), x1 in [0, 1]: the front f2 = 1 - (f1 + f1^2)/2
    is concave (no point but the ends minimises a weighted sum)."""
    base_ = Problem(n=2, lb=np.array([0.0, -1.0]), ub=np.array([1.0, 1.0]))
    terms = {
        "f1": SmoothTerm(lambda x: x[0], lambda x: np.array([1.0, 0.0]), name="f1"),
        "f2": SmoothTerm(
            lambda x: 1 - (x[0] + x[0] ** 2) / 2 + x[1] ** 2,
            lambda x: np.array([-0.5 - x[0], 2 * x[1]]),
            name="f2",
        ),
    }
    return pareto.Objectives.from_terms(base_, terms, x0=np.array([0.3, 0.5]))


def concave_f2(f1):
    return 1 - (f1 + f1**2) / 2


def staircase_hv(Z, ref):
    """Closed-form hypervolume of a 2-D non-dominated set: the sum of its rectangles."""
    Z = Z[np.argsort(Z[:, 0])]
    right = np.append(Z[1:, 0], ref[0])
    return float(np.sum((right - Z[:, 0]) * (ref[1] - Z[:, 1])))


# ----------------------------------------------------------------- dominance
@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.integers(0, 4)] * 3), min_size=1, max_size=25))
def test_nondominated_matches_pairwise_definition(rows):
    F = np.array(rows, float)
    mask = pareto.nondominated(F)
    for i in range(len(F)):
        dominated = any(np.all(F[j] <= F[i]) and np.any(F[j] < F[i]) for j in range(len(F)))
        assert mask[i] == (not dominated)


def test_nondominated_ignores_invalid_rows():
    F = np.array([[0.0, 0.0], [1.0, 1.0], [np.nan, 0.0], [2.0, -1.0], [0.0, 0.0]])
    # equal rows both stay; a NaN row is neither kept nor dominates
    np.testing.assert_array_equal(pareto.nondominated(F), [True, False, False, True, True])
    valid = np.array([False, True, True, True, True])
    np.testing.assert_array_equal(pareto.nondominated(F, valid), [False, False, False, True, True])


@pytest.mark.parametrize("m, h", [(2, 4), (3, 9), (4, 3)])
def test_simplex_lattice_counts_and_sums(m, h):
    W = pareto.simplex_lattice(m, h)
    assert W.shape == (math.comb(h + m - 1, m - 1), m)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    assert np.all(W >= 0) and np.unique(np.round(W * h), axis=0).shape[0] == W.shape[0]


# ----------------------------------------------------------------- convex front
@pytest.fixture(scope="module")
def convex_fronts():
    obj = convex()
    anc = pareto.anchors(obj)
    return (
        obj,
        anc,
        pareto.weighted_sum(obj, 10, anchor_front=anc),
        pareto.nbi(obj, 10, anchor_front=anc, augment=0.0),
    )


def test_weighted_sum_points_are_the_closed_form_minimisers(convex_fronts):
    _, anc, ws, _ = convex_fronts
    rho = pareto.AUGMENT
    assert np.all(ws.success) and len(ws) == 11 and np.all(ws.kkt <= 1e-8)
    sweep = np.array([k == "weighted_sum" for k in ws.kinds])
    w1 = ws.targets[sweep, 0]
    t = (1 - w1 + rho) / (1 + 2 * rho)  # stationarity of (w1 + rho) f1 + (w2 + rho) f2
    np.testing.assert_allclose(ws.X[sweep, 0], t, atol=1e-8)
    np.testing.assert_allclose(ws.F[sweep], np.c_[t**2, (1 - t) ** 2], atol=1e-8)
    # the anchors: min f1 + rho f2 -> t = rho / (1 + rho); a stationarity residual of
    # 1e-8 on a Hessian of 2 (1 + rho) leaves x within 5e-9
    t0 = rho / (1 + rho)
    np.testing.assert_allclose(anc.X[0], [t0, 0.0], atol=1e-8)
    np.testing.assert_allclose(anc.utopia, [t0**2] * 2, atol=1e-12)
    np.testing.assert_allclose(anc.nadir, [(1 - t0) ** 2] * 2, rtol=1e-8)


def test_hypervolume_is_the_staircase_closed_form(convex_fronts):
    _, _, ws, nb = convex_fronts
    for f in (ws, nb):
        Z = f.normalise(f.F[f.nondominated])
        assert f.hypervolume() == pytest.approx(staircase_hv(Z, [1.1, 1.1]), rel=1e-12)
        ref = np.array([1.3, 1.2])
        assert f.hypervolume(ref) == pytest.approx(staircase_hv(Z, ref), rel=1e-12)
        # in SI, the same volume times the product of the ranges
        rng = f.nadir - f.utopia
        assert f.hypervolume(normalise=False) == pytest.approx(
            f.hypervolume() * np.prod(rng), rel=1e-10
        )
    # below the continuous front's volume, 5/6 with ref (1, 1) (integral of 1 - (1-sqrt u)^2)
    assert ws.hypervolume([1.0, 1.0]) < 5 / 6
    dense = pareto.weighted_sum(convex(), 200, anchor_front=convex_fronts[1], metrics=False)
    # the staircase misses a sliver of area O(1/n): with 201 points below 1e-2
    assert 5 / 6 - 1e-2 < dense.hypervolume([1.0, 1.0]) < 5 / 6


def test_knee_is_the_farthest_point_below_the_chim(convex_fronts):
    _, _, ws, nb = convex_fronts
    # the CHIM is f1 + f2 = const; (t^2, (1-t)^2) is farthest below it at t = 1/2
    for f in (ws, nb):
        np.testing.assert_allclose(f.F[f.knee()], [0.25, 0.25], atol=1e-7)


def test_spacing_is_schotts_formula():
    F = np.array([[0.0, 1.0], [0.1, 0.9], [0.3, 0.7], [1.0, 0.0]])
    f = _bare_front(F)
    d = np.array([0.2, 0.2, 0.4, 1.4])  # L1 distance to the nearest other point
    assert f.spacing() == pytest.approx(np.sqrt(np.sum((d - d.mean()) ** 2) / 3), rel=1e-12)
    even = _bare_front(np.c_[np.linspace(0, 1, 7), 1 - np.linspace(0, 1, 7)])
    assert even.spacing() == pytest.approx(0.0, abs=1e-14)
    assert even.max_gap() == pytest.approx(np.sqrt(2) / 6, rel=1e-12)


def _bare_front(F):
    n, m = F.shape
    res = [_ok_result()] * n
    return pareto.ParetoFront(
        X=F.copy(),
        F=F,
        objectives=tuple(f"f{i}" for i in range(m)),
        method="test",
        results=res,
        status=[Status.CONVERGED] * n,
        messages=[""] * n,
        metrics=[{}] * n,
        targets=np.zeros((n, 0)),
        kinds=["test"] * n,
        utopia=F.min(axis=0),
        nadir=F.max(axis=0),
        payoff=np.eye(m)[::-1],
        nfev=np.zeros(n, int),
        njev=np.zeros(n, int),
    )


# ----------------------------------------------------------------- coincident designs
# The paper study's weighted-sum front as `pressopt run studies/paper.toml` computed it
# before the merge (results.json: the 15 points' x [SI], f [SI] and weights): rows 0, 1, 9,
# 12 and 14 are one design (1e-7 of the ranges apart at most), and so are rows 7 and 10;
# the distinct designs differ by 1e-2 of a range or more.
PAPER_X = np.array(
    [
        [
            0.04950114084041878,
            0.399999999999999,
            0.011999999999373566,
            24.870941840919198,
            0.28760617678884337,
        ],
        [
            0.04950114084041667,
            0.39999999999999764,
            0.011999999999996427,
            24.870941852404563,
            0.28760611016406473,
        ],
        [
            0.04952377864538847,
            0.24638978214394394,
            1.0155298481098766e-16,
            24.87094184091923,
            0.25431692546229434,
        ],
        [
            0.04952377864538854,
            0.29522881531099343,
            6.274633281387001e-15,
            24.870941840919244,
            0.26900716383149986,
        ],
        [
            0.04949092424384186,
            0.3331956525987734,
            0.011999999999998852,
            24.870941840919198,
            0.277311649401175,
        ],
        [
            0.04949717513542485,
            0.36948647341079366,
            0.01199999999999991,
            24.870941840919194,
            0.28339970085757166,
        ],
        [
            0.04952377864538846,
            0.29780215266462223,
            2.3777106960410775e-15,
            24.870941840919198,
            0.2696340845523234,
        ],
        [
            0.049523778645388435,
            0.3275821816272188,
            7.176586484239894e-14,
            24.8709418409192,
            0.27610782719781146,
        ],
        [
            0.04949848115036788,
            0.37873447855169573,
            0.01199999999999963,
            24.870941840919194,
            0.28475128882162504,
        ],
        [
            0.049501140840416326,
            0.3999999999999999,
            0.011999999999999813,
            24.870941840919194,
            0.2876061763254351,
        ],
        [
            0.04952377864538845,
            0.32758218162719305,
            4.958648132601834e-16,
            24.870941840919194,
            0.27610782719780536,
        ],
        [
            0.04949967086244639,
            0.3878088512438348,
            0.011999999999992551,
            24.870941840919194,
            0.2860104828113313,
        ],
        [
            0.04950114084041878,
            0.399999999999999,
            0.011999999999373566,
            24.870941840919198,
            0.28760617678884337,
        ],
        [
            0.049523778645388435,
            0.395825027130803,
            1.699347656598202e-16,
            24.870941840919194,
            0.28699961270429936,
        ],
        [
            0.04950114084041878,
            0.399999999999999,
            0.011999999999373566,
            24.870941840919198,
            0.28760617678884337,
        ],
    ]
)
PAPER_F = np.array(
    [
        [34.42242027601851, 0.20112075110019118, 71.48489546368519],
        [34.42242030781075, 0.20112075109999936, 71.48489648861654],
        [36.790900012824636, 0.2538286876000697, 61.760591393943706],
        [35.77231417862719, 0.23182064273391925, 62.34308449433157],
        [35.180201928766216, 0.21446604690561302, 64.37012253220158],
        [34.734653432250475, 0.20657034281432213, 68.0156799658525],
        [35.72791017197813, 0.23089157023384033, 62.4021054026135],
        [35.264794984452294, 0.22135081331374779, 63.25977407711267],
        [34.63472416308512, 0.20481875202363717, 69.02830545522899],
        [34.422420276017995, 0.20112075109999752, 71.48489547059413],
        [35.26479498445265, 0.22135081331378723, 63.25977407710627],
        [34.54129042144032, 0.20318737985832663, 70.05466956520041],
        [34.42242027601851, 0.20112075110019118, 71.48489546368519],
        [34.4663488594492, 0.20553383423777538, 70.50978901326799],
        [34.42242027601851, 0.20112075110019118, 71.48489546368519],
    ]
)
PAPER_W = np.array(
    [
        [1, 0, 0],
        [0, 1, 0],
        [0, 0, 1],
        [0, 0.25, 0.75],
        [0, 0.5, 0.5],
        [0, 0.75, 0.25],
        [0.25, 0, 0.75],
        [0.25, 0.25, 0.5],
        [0.25, 0.5, 0.25],
        [0.25, 0.75, 0],
        [0.5, 0, 0.5],
        [0.5, 0.25, 0.25],
        [0.5, 0.5, 0],
        [0.75, 0, 0.25],
        [0.75, 0.25, 0],
    ]
)
#: the widths of the paper study's bounds: r, l, e, speed (25 rpm), phi (30 deg)
PAPER_RANGE = np.array([0.01, 0.25, 0.012, 25 * np.pi / 30, np.radians(30)])


def _paper_front(**kw):
    n = len(PAPER_X)
    return pareto.ParetoFront(
        X=PAPER_X,
        F=PAPER_F,
        objectives=("delta_a", "delta_v", "p_loss"),
        method="weighted_sum",
        results=[_ok_result()] * n,
        status=[Status.CONVERGED] * n,
        messages=[f"solve {i}" for i in range(n)],
        metrics=[{"row": i} for i in range(n)],
        targets=PAPER_W,
        kinds=["anchor"] * 3 + ["weighted_sum"] * (n - 3),
        utopia=PAPER_F.min(axis=0),
        nadir=PAPER_F.max(axis=0),
        payoff=PAPER_F[:3],
        nfev=np.arange(n) + 10,
        njev=np.ones(n, int),
        variables=("r", "l", "e", "omega", "phi"),
        x_scale=PAPER_RANGE,
        **kw,
    )


def test_paper_front_merges_coincident_designs(tmp_path):
    """Issue item 4: the paper front had 15 points, 14 of them non-dominated, but 10
    designs. Merged, each design is one point with every weight that led to it, all
    non-dominated (row 1 was "dominated" by its own twin, 1e-6 J worse in p_loss)."""
    raw = _paper_front(x_range=PAPER_RANGE)
    assert len(raw) == 15 and raw.nondominated.sum() == 14
    assert raw.distinct() == raw.distinct(mask=np.ones(15, bool)) == 10
    f = raw.merged()
    assert len(f) == f.distinct() == 10 and np.all(f.nondominated)
    assert f.n_solves == 15 and f.info["merge_tol"] == pareto.MERGE_TOL
    groups = {m: i for i, m in enumerate(f.members)}
    assert set(groups) == {
        (0, 1, 9, 12, 14),
        (7, 10),
        (2,),
        (3,),
        (4,),
        (5,),
        (6,),
        (8,),
        (11,),
        (13,),
    }
    i = groups[(0, 1, 9, 12, 14)]
    np.testing.assert_array_equal(f.X[i], PAPER_X[0])  # the first solve's design, unchanged
    np.testing.assert_array_equal(f.member_targets[i], PAPER_W[[0, 1, 9, 12, 14]])
    assert f.kinds[i] == "anchor" and f.metrics[i] == {"row": 0}
    assert f.nfev[i] == (10 + 0) + (10 + 1) + (10 + 9) + (10 + 12) + (10 + 14)  # its solves
    assert f.kinds[groups[(7, 10)]] == "weighted_sum"
    # the rows kept are rows of the raw front: the front changes only by the merge
    for m, x, F in zip(f.members, f.X, f.F, strict=True):
        np.testing.assert_array_equal(x, PAPER_X[m[0]])
        np.testing.assert_array_equal(F, PAPER_F[m[0]])
    # the same volume: duplicates add none
    assert f.hypervolume() == pytest.approx(raw.hypervolume(), rel=1e-12)
    # merging twice changes nothing
    again = f.merged()
    assert again.members == f.members and len(again.member_targets[i]) == 5
    # the records and the CSV carry every weight of a point
    rec = f.to_records()[i]
    assert rec["solves"] == 5 and rec["members"] == [0, 1, 9, 12, 14]
    assert rec["member_targets"][3] == [0.5, 0.5, 0.0]
    import csv

    f.to_csv(tmp_path / "front.csv")
    rows = list(csv.DictReader(open(tmp_path / "front.csv")))
    assert len(rows) == 10 and json.loads(rows[i]["member_targets"])[1] == [0.0, 1.0, 0.0]


def test_coincidence_tolerance_is_relative_to_the_ranges():
    rng = np.array([0.01, 2.0])
    X = np.array(
        [
            [0.0, 0.0],
            [0.9e-5 * 0.01, 0.9e-5 * 2.0],  # within 1e-5 of each range: same
            [1.1e-5 * 0.01, 0.0],  # 1.1e-5 of r's range from row 0 ...
            [0.0, 3e-5 * 2.0],  # ... 3e-5 of l's: its own design
            [np.nan, 0.0],
            [0.0, 0.0],
        ]
    )
    label = pareto.coincident(X, rng)
    # row 2 is within tolerance of row 1 (0.2e-5): single linkage puts it in row 0's group
    np.testing.assert_array_equal(label, [0, 0, 0, 3, 4, 0])
    np.testing.assert_array_equal(pareto.coincident(X, rng, tol=1e-6), [0, 1, 2, 3, 4, 0])
    np.testing.assert_array_equal(
        pareto.coincident(X, rng, valid=[1, 1, 1, 1, 1, 0]), [0, 0, 0, 3, 4, 5]
    )
    # the order of the rows does not change the grouping
    perm = np.array([3, 5, 1, 4, 0, 2])
    lab = pareto.coincident(X[perm], rng)
    same = lab[:, None] == lab[None, :]
    ref = label[perm][:, None] == label[perm][None, :]
    np.testing.assert_array_equal(same, ref)


def test_failed_points_are_not_merged():
    f = _paper_front(x_range=PAPER_RANGE)
    f.results = list(f.results)
    f.results[9] = None  # a failed solve at the same design as row 0
    f.status = list(f.status)
    f.status[9] = Status.MAX_ITER
    m = f.merged()
    assert len(m) == 11 and (9,) in m.members and (0, 1, 12, 14) in m.members
    assert not m.success[m.members.index((9,))]


def _ok_result():
    from pressopt.scp import solve

    prob = Problem(n=1, lb=np.array([-1.0]), ub=np.array([1.0]))
    prob.add_objective(SmoothTerm(lambda x: float(x[0] ** 2), lambda x: 2 * x))
    return solve(prob, np.array([0.5]))


# ----------------------------------------------------------------- nonconvex front
@pytest.fixture(scope="module")
def nonconvex_fronts():
    obj = nonconvex()
    anc = pareto.anchors(obj)
    return (
        obj,
        anc,
        pareto.weighted_sum(obj, 10, anchor_front=anc),
        pareto.nbi(obj, 10, anchor_front=anc, augment=0.0),
        pareto.epsilon_constraint(obj, 9, anchor_front=anc, primary="f1"),
    )


def test_anchors_are_pareto_points_after_the_tie_break(nonconvex_fronts):
    from pressopt.scp import solve

    obj, anc, *_ = nonconvex_fronts
    # min f1 alone leaves x2 free (started at x2 = 0.5: weakly Pareto, f2 = 1.25) ...
    alone = solve(obj.build({"f1": 1.0}, {}), obj.x0)
    assert alone.success and alone.x[1] == pytest.approx(0.5)
    # ... the tie-break gives the Pareto point (0, 1)
    np.testing.assert_allclose(anc.F[0], [0.0, 1.0], atol=1e-10)
    np.testing.assert_allclose(anc.F[1], [1.0, 0.0], atol=1e-10)
    np.testing.assert_allclose(anc.utopia, [0.0, 0.0], atol=1e-10)
    np.testing.assert_allclose(anc.nadir, [1.0, 1.0], atol=1e-10)


def test_weighted_sum_misses_the_nonconvex_part(nonconvex_fronts):
    _, anc, ws, *_ = nonconvex_fronts
    assert np.all(ws.success)
    # every weighted-sum point is one of the two anchors
    d = np.linalg.norm(ws.F[:, None, :] - anc.F[None, :, :], axis=2).min(axis=1)
    assert np.all(d < 1e-8)
    assert ws.distinct() == 2
    merged = ws.merged()  # one point per anchor, holding all eleven weights
    assert len(merged) == 2 and merged.n_solves == len(ws) == 11
    assert sum(len(t) for t in merged.member_targets) == 11
    assert ws.max_gap() == pytest.approx(np.sqrt(2), rel=1e-8)


def test_nbi_and_epsilon_constraint_cover_the_nonconvex_part(nonconvex_fronts):
    _, _, ws, nb, ec = nonconvex_fronts
    for f in (nb, ec):
        assert np.all(f.success) and np.all(f.kkt <= 1e-8) and np.all(f.nondominated)
        np.testing.assert_allclose(f.F[:, 1], concave_f2(f.F[:, 0]), atol=1e-9)
    inner = np.array([k == "nbi" for k in nb.kinds])
    beta2 = nb.targets[inner, 1]
    # NBI's normal through (beta2, beta1) meets the front where f1^2 + 3 f1 = 4 beta2
    np.testing.assert_allclose(nb.F[inner, 0], (-3 + np.sqrt(9 + 16 * beta2)) / 2, atol=1e-9)
    sweep = np.array([k == "epsilon_constraint" for k in ec.kinds])
    eps = ec.targets[sweep, 0]
    np.testing.assert_allclose(ec.F[sweep, 1], eps, atol=1e-9)  # the bound is active
    np.testing.assert_allclose(ec.F[sweep, 0], (-1 + np.sqrt(1 + 8 * (1 - eps))) / 2, atol=1e-9)
    # NBI fills the weighted sum's gap, evenly (consecutive distances within 10 %)
    assert pareto.gap_coverage(ws, nb, radius=0.1) == inner.sum() == 9
    Z = nb.normalise(nb.F)
    Z = Z[np.argsort(Z[:, 0])]
    steps = np.linalg.norm(np.diff(Z, axis=0), axis=1)
    assert steps.max() / steps.min() < 1.1
    assert nb.max_gap() < 0.2 and nb.hypervolume() > ws.hypervolume() + 0.2
    # a concave front has no knee below its CHIM: the knee is an anchor (distance 0)
    assert nb.kinds[nb.knee()] == "anchor"


def test_failed_points_are_kept_and_reported(tmp_path):
    obj = nonconvex()
    anc = pareto.anchors(obj)
    f = pareto.nbi(obj, 6, anchor_front=anc, max_iter=1, retries=1)
    assert len(f) == 7  # 2 anchors + 5 sweep points, none dropped
    bad = f.failed
    assert bad and all(f.status[i] is Status.MAX_ITER for i in bad)
    # each was tried again from another start, and both attempts are on record
    assert all(
        "2 attempts" in f.messages[i] and "after MAX_ITER, MAX_ITER" in f.messages[i] for i in bad
    )
    assert all(f.njev[i] > f.results[i].njev for i in bad)  # both attempts counted
    assert not np.any(f.nondominated[bad]) and not np.any(f.success[bad])
    recs = json.loads(json.dumps(f.to_records()))
    assert [r["status"] for r in recs] == [s.name for s in f.status]
    assert all(not recs[i]["success"] and "iteration limit" in recs[i]["message"] for i in bad)
    import csv

    f.to_csv(tmp_path / "front.csv")
    rows = list(csv.DictReader(open(tmp_path / "front.csv")))
    assert [r["status"] for r in rows] == [s.name for s in f.status]
    np.testing.assert_allclose([float(r["f.f1"]) for r in rows], f.F[:, 0], rtol=1e-15)


def test_clear_errors():
    obj = convex()
    with pytest.raises(StudyError, match="exactly one of divisions"):
        pareto.weighted_sum(obj)
    with pytest.raises(StudyError, match="unknown objective 'f3'"):
        pareto.epsilon_constraint(obj, 3, primary="f3")
    same = pareto.Objectives.from_terms(
        Problem(n=2, lb=np.array([-1.0, -1.0]), ub=np.array([2.0, 2.0])),
        {"f1": obj.terms[0], "g1": SmoothTerm(lambda x: 2 * (x @ x), lambda x: 4 * x)},
        x0=np.array([0.3, 0.4]),
    )
    with pytest.raises(StudyError, match=r"\['f1', 'g1'\].*do not conflict"):
        pareto.nbi(same, 4)
    with pytest.raises(StudyError, match="unknown objectives"):
        pareto.Objectives.from_design(_press_problem(), ["delta_a", "K_a"])


# ----------------------------------------------------------------- a press front
def _press_problem():
    space = DesignSpace(
        [
            Variable("r", 0.03, 0.07, fixed=True),
            Variable("l", 0.15, 0.35),
            Variable("e", -0.02, 0.02),
            Variable("omega", 20.0, 30.0, fixed=True),
            Variable("phi", 0.0, 0.7, fixed=True),
        ]
    )
    return DesignProblem(
        base(phi=0.3),
        space,
        constraints=[
            ConstraintSpec("rod_ratio_min", 3.0),
            ConstraintSpec("stroke_tolerance", 0.01),
        ],
    )


@pytest.mark.slow
def test_press_front_points_are_verified_local_optima():
    prob = _press_problem()
    f = pareto.nbi(prob, 4, ["delta_a", "p_loss"])
    assert len(f) == 5 and f.failed == []
    assert np.all(f.kkt <= 1e-8)  # every point a KKT point of its subproblem
    assert all(f.results[i].kkt.feasibility <= 1e-8 for i in range(5))
    assert max(prob.violation(x) for x in f.X) <= 1e-9
    assert np.all(f.nondominated) and f.distinct() == 5
    # the objectives are the model's, the metrics each design's own
    for x, F, met in zip(f.X, f.F, f.metrics, strict=True):
        v = prob.objective_values(x)
        np.testing.assert_allclose(F, [v["delta_a"], v["p_loss"]], rtol=1e-12)
        assert met["delta_a"] == pytest.approx(F[0], rel=1e-12)
        assert met["stroke"] > 0 and 0 < met["efficiency"] < 1
    # a trade-off: along the front delta_a rises as p_loss falls
    order = np.argsort(f.F[:, 0])
    assert np.all(np.diff(f.F[order, 1]) < 0)
    rec = f.to_records()[2]
    assert {"x.l", "x.e", "f.delta_a", "f.p_loss", "kkt", "metric.peak_torque"} <= set(rec)


# ----------------------------------------------------------------- three objectives
def triangle():
    """min |x - a_i|^2 for the corners a_i of a triangle: the Pareto set is the triangle."""
    A = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    terms = {
        f"f{i}": SmoothTerm(
            lambda x, a=a: float((x - a) @ (x - a)), lambda x, a=a: 2 * (x - a), name=f"f{i}"
        )
        for i, a in enumerate(A)
    }
    base_ = Problem(n=2, lb=np.array([-1.0, -1.0]), ub=np.array([2.0, 2.0]))
    return pareto.Objectives.from_terms(base_, terms, x0=np.array([0.6, 0.6])), A


def slab_hv(Z, ref):
    """Exact 3-D hypervolume by slices in the third objective, each a 2-D staircase."""
    Z = Z[np.argsort(Z[:, 2])]
    levels = np.append(Z[:, 2], ref[2])
    total = 0.0
    for i in range(len(Z)):
        S = Z[: i + 1, :2]
        S = S[pareto.nondominated(S)]
        S = np.unique(S, axis=0)
        total += staircase_hv(S, ref[:2]) * (levels[i + 1] - levels[i])
    return total


def test_three_objective_fronts_lie_on_the_triangle():
    obj, A = triangle()
    anc = pareto.anchors(obj)
    nb = pareto.nbi(obj, 4, anchor_front=anc)
    ws = pareto.weighted_sum(obj, n_points=15, anchor_front=anc)
    ec = pareto.epsilon_constraint(obj, 3, anchor_front=anc)
    assert nb.info["plane"] == "chim" and len(nb) == len(ws) == 15 and len(ec) == 3 + 9
    for f in (nb, ws):
        assert f.failed == [] and np.all(f.kkt <= 1e-8) and np.all(f.nondominated)
    for f in (nb, ws, ec):
        ok = f.success
        # barycentric coordinates of the designs: inside the triangle
        lam = np.linalg.solve(np.c_[A, np.ones(3)].T, np.c_[f.X[ok], np.ones(ok.sum())].T)
        assert np.all(lam >= -1e-8)
        assert all(f.status[i] is not Status.CONVERGED for i in f.failed)
        Z = f.normalise(f.F[f.nondominated])
        assert f.hypervolume() == pytest.approx(slab_hv(Z, np.full(3, 1.1)), rel=1e-12)
    # epsilon bounds f1 <= e1, f2 <= e2 are discs about a_1, a_2: the solves that fail are
    # exactly those whose discs are disjoint (kept, with their status)
    e = ec.targets[3:]
    disjoint = np.sqrt(e[:, 0]) + np.sqrt(e[:, 1]) < np.sqrt(2.0)
    assert ec.failed == [3 + i for i in np.flatnonzero(disjoint)] and disjoint.sum() == 1
    # NBI spreads evenly: its nearest-neighbour distances vary less than the weighted sum's
    assert nb.spacing() < ws.spacing()


def test_coincident_anchors_use_the_unit_simplex():
    """f0 = |x|^2 and f1 = 2 |x|^2 share their minimiser: the CHIM of (f0, f1, f2) is a
    segment, NBI switches to the unit simplex, and the front is the segment [a0, a2]."""
    a2 = np.array([1.0, 0.5])
    terms = {
        "f0": SmoothTerm(lambda x: float(x @ x), lambda x: 2 * x),
        "f1": SmoothTerm(lambda x: float(2 * x @ x), lambda x: 4 * x),
        "f2": SmoothTerm(lambda x: float((x - a2) @ (x - a2)), lambda x: 2 * (x - a2)),
    }
    obj = pareto.Objectives.from_terms(
        Problem(n=2, lb=np.array([-1.0, -1.0]), ub=np.array([2.0, 2.0])),
        terms,
        x0=np.array([0.2, 0.7]),
    )
    anc = pareto.anchors(obj)
    with pytest.raises(StudyError, match="CHIM is degenerate; use plane='simplex'"):
        pareto.nbi(obj, 3, anchor_front=anc, plane="chim")
    f = pareto.nbi(obj, 3, anchor_front=anc)
    assert f.info["plane"] == "simplex" and f.failed == [] and np.all(f.kkt <= 1e-8)
    # on the segment: x parallel to a2, between 0 and a2
    cross = f.X[:, 0] * a2[1] - f.X[:, 1] * a2[0]
    s = f.X @ a2 / (a2 @ a2)
    np.testing.assert_allclose(cross, 0.0, atol=1e-8)
    assert np.all((s > -1e-8) & (s < 1 + 1e-8)) and f.distinct() >= 4


def test_refine_fills_the_widest_gaps_on_the_front(nonconvex_fronts):
    obj, anc, ws, nb, _ = nonconvex_fronts
    # from the two-point weighted-sum front: the gap midpoints halve the front
    r = pareto.refine(obj, ws, 3)
    new = [i for i, k in enumerate(r.kinds) if k == "refine"]
    assert len(r) == len(ws) + 3 and len(new) == 3 and r.failed == []
    assert np.all(r.kkt[new] <= 1e-8)
    np.testing.assert_allclose(r.F[new, 1], concave_f2(r.F[new, 0]), atol=1e-9)
    assert r.distinct() == 5 and r.max_gap() < ws.max_gap() / 2
    assert r.evaluations() > ws.evaluations()  # the new solves are counted


# ----------------------------------------------------------------- parallel fronts
def test_anchors_are_independent_solves():
    """One anchor per objective, solved in any order, gives the front of anchors()."""
    obj = nonconvex()
    anc = pareto.anchors(obj)
    pts = [pareto.anchor(obj, k) for k in reversed(range(obj.m))][::-1]
    merged = pareto.anchor_front(obj, pts)
    for name in ("X", "F", "utopia", "nadir", "payoff", "targets"):
        np.testing.assert_array_equal(getattr(merged, name), getattr(anc, name))
    assert merged.status == anc.status and merged.kinds == ["anchor"] * obj.m
    with pytest.raises(StudyError, match="one per objective"):
        pareto.anchor_front(obj, pts[:1])
    with pytest.raises(StudyError, match="out of range"):
        pareto.anchor(obj, obj.m)


def _tiny():
    from pressopt.study import parse_study

    return parse_study(TINY, None)


def _run_front(study, out, **kw):
    from pressopt.app.runner import Runner

    runner = Runner(study, out, quiet=True, **kw)
    try:
        runner.optimum()
        front = runner.pareto()
        return front, set(runner.store.keys()), runner.computed, runner.reused
    finally:
        runner.close()


def _same_front(a, b):
    assert a.kinds == b.kinds and a.status == b.status
    for name in ("X", "F", "utopia", "nadir", "payoff", "targets"):
        np.testing.assert_allclose(
            getattr(a, name), getattr(b, name), rtol=1e-10, atol=1e-12, err_msg=name
        )


@pytest.fixture(scope="module")
def tiny_serial(tmp_path_factory):
    study = _tiny()
    return (study, *_run_front(study, tmp_path_factory.mktemp("serial")))


@pytest.mark.slow
@pytest.mark.parametrize("where", ["workers", "dask"])
def test_parallel_front_is_the_serial_front(tiny_serial, tmp_path, where):
    """The anchors (one task per objective, spares ahead) and the sweep on 2 worker
    processes or a local Dask cluster of 2 give the serial front; the store holds the
    same records (the anchors merged into one, no spare left over)."""
    study, ref, ref_keys, _, _ = tiny_serial
    if where == "workers":
        front, keys, _, _ = _run_front(study, tmp_path, workers=2)
    else:
        distributed = pytest.importorskip("distributed")
        with distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
        ) as cluster:
            front, keys, _, _ = _run_front(study, tmp_path, scheduler=cluster.scheduler_address)
    _same_front(front, ref)
    assert keys == ref_keys and "pareto/anchors" in keys
    assert not [k for k in keys if k.startswith(("pareto/anchors/", "pareto/anchors-from-start/"))]


@pytest.mark.slow
def test_resume_reuses_a_finished_anchor(tiny_serial, tmp_path, monkeypatch):
    """A run stopped after one anchor of the front: --resume solves only the others."""
    from pressopt.app import executor as app_executor
    from pressopt.app import runner as app_runner
    from pressopt.app import tasks as app_tasks

    study, ref, _, _, _ = tiny_serial
    runner = app_runner.Runner(study, tmp_path, quiet=True)
    try:
        runner.optimum()
        names = list(study.pareto.objectives)
        runner.store.put(
            app_tasks.run_task(
                runner.text,
                runner.path,
                dict(
                    kind="anchor",
                    key=f"pareto/anchors/{names[0]}",
                    objectives=names,
                    index=0,
                    x0=runner._start().tolist(),
                ),
            )
        )
    finally:
        runner.close()
    ran = []
    run_task = app_tasks.run_task

    def counted(text, path, spec):
        ran.append(spec["key"])
        return run_task(text, path, spec)

    for module in (app_executor, app_runner):  # the serial executor's calls and the runner's
        monkeypatch.setattr(module, "run_task", counted)
    front, keys, computed, reused = _run_front(study, tmp_path, resume=True)
    assert "optimum" not in ran and f"pareto/anchors/{names[0]}" not in ran
    assert f"pareto/anchors/{names[1]}" in ran and reused == 2  # the optimum, one anchor
    assert computed == len(ran)
    _same_front(front, ref)
    assert "pareto/anchors" in keys and f"pareto/anchors/{names[0]}" not in keys


@pytest.mark.slow
def test_spare_tasks_run_ahead_and_are_adopted_not_repeated():
    """Executor: a spare still running when its map ends is adopted by a later map, so
    each task starts once; at most one task per worker is in flight."""
    from pressopt.app import executor as app_executor
    from pressopt.app import tasks as app_tasks

    study = _tiny()
    text = study.text
    x = study.start()
    specs = [dict(kind="evaluate", key=f"e/{i}", x=(x * (1 + 0.01 * i)).tolist()) for i in range(5)]
    serial = {s["key"]: app_tasks.run_task(text, None, s) for s in specs}
    ex = app_executor.Executor(2)
    submitted, in_flight = [], []
    submit = ex._submit

    def counting(text, path, spec):
        submitted.append(spec["key"])
        in_flight.append(len(ex._flight) + 1)
        return submit(text, path, spec)

    ex._submit = counting
    try:
        first = {r.key: r for r in ex.map(text, None, specs[:1], spare=specs[1:])}
        rest = {r.key: r for r in ex.map(text, None, [s for s in specs if s["key"] not in first])}
    finally:
        ex.close()
    assert "e/0" in first and set(first) | set(rest) == set(serial)
    assert sorted(submitted) == sorted(serial)  # each task started once
    assert max(in_flight) <= 2
    for k, r in {**first, **rest}.items():
        assert r.metrics == serial[k].metrics


@pytest.mark.slow
def test_an_abandoned_spare_stops_and_frees_its_worker(tmp_path):
    """A spare anchor nobody needs stops at its next accepted step (its flag file), and
    the executor goes on with the next sweep."""
    from pressopt.app import executor as app_executor
    from pressopt.app import tasks as app_tasks

    study = _tiny()
    names = list(study.pareto.objectives)
    spec = dict(
        kind="anchor",
        key=f"pareto/anchors-from-start/{names[0]}",
        objectives=names,
        index=0,
        x0=study.start().tolist(),
    )
    flag = tmp_path / "stop"
    flag.touch()
    rec = app_tasks.run_task(study.text, None, {**spec, "stop": str(flag)})
    assert rec.status == "ABANDONED" and not rec.success
    ex = app_executor.Executor(2)
    x = study.start()
    ev = [dict(kind="evaluate", key=f"e/{i}", x=(x * (1 + 0.01 * i)).tolist()) for i in range(3)]
    spares = [{**spec, "key": f"s/{k}", "index": k} for k in range(len(names))]
    try:
        first = [r.key for r in ex.map(study.text, None, ev[:1], spare=spares)]
        ex.abandon(s["key"] for s in spares)
        assert not ex._flight  # the spares are stopping, not awaited by a sweep
        rest = [r.key for r in ex.map(study.text, None, ev[1:])]
    finally:
        ex.close()
    assert first[-1] == "e/0" and set(first) <= {"e/0", *(s["key"] for s in spares)}
    assert sorted(rest) == ["e/1", "e/2"]


@pytest.mark.slow
def test_spares_can_wait_for_a_need():
    """Executor.map(spare_when=...): no spare starts before a record shows the need."""
    from pressopt.app import executor as app_executor

    study = _tiny()
    x = study.start()
    ev = [dict(kind="evaluate", key=f"e/{i}", x=(x * (1 + 0.01 * i)).tolist()) for i in range(4)]
    ex = app_executor.Executor(2)
    submitted = []
    submit = ex._submit
    ex._submit = lambda text, path, spec: (submitted.append(spec["key"]), submit(text, path, spec))[
        1
    ]
    try:
        got = [
            r.key
            for r in ex.map(study.text, None, ev[:1], spare=ev[1:], spare_when=lambda r: False)
        ]
    finally:
        ex.close()
    assert got == ["e/0"] and submitted == ["e/0"]


@pytest.mark.slow
def test_a_failed_anchor_falls_back_to_the_start_design(tmp_path, monkeypatch):
    """One anchor from the optimum fails: every anchor is solved from the start design
    (pareto/anchors-from-start); each set is stored merged, no part left over."""
    import dataclasses

    from pressopt.app import executor as app_executor
    from pressopt.app import runner as app_runner
    from pressopt.app import tasks as app_tasks

    study = _tiny()
    names = list(study.pareto.objectives)
    run_task = app_tasks.run_task

    def failing(text, path, spec):
        rec = run_task(text, path, spec)
        if spec["key"] == f"pareto/anchors/{names[1]}":
            pt = rec.payload
            pt.result = dataclasses.replace(pt.result, status=Status.MAX_ITER)
            pt.status = Status.MAX_ITER
            rec.status, rec.success = "MAX_ITER", False
        return rec

    for module in (app_executor, app_runner):
        monkeypatch.setattr(module, "run_task", failing)
    front, keys, _, _ = _run_front(study, tmp_path)
    assert {"pareto/anchors", "pareto/anchors-from-start"} <= keys
    assert not [k for k in keys if k.startswith(("pareto/anchors/", "pareto/anchors-from-start/"))]
    runner = app_runner.Runner(study, tmp_path, quiet=True, compute=False)
    try:
        first, second = (
            runner.store.get(k) for k in ("pareto/anchors", "pareto/anchors-from-start")
        )
    finally:
        runner.close()
    assert not first.success and second.success
    np.testing.assert_array_equal(front.X[: len(names)], second.payload.X)
    direct = pareto.anchors(
        study.problem(),
        names,
        x0=study.start(),
        metrics=False,
        backend=study.solver.backend,
        tol=study.solver.tol,
        max_iter=study.solver.max_iter,
    )
    np.testing.assert_allclose(second.payload.X, direct.X, rtol=1e-10, atol=1e-12)
