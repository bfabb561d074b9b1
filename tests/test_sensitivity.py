"""Post-optimal sensitivity (pressopt.analysis.sensitivity): multipliers and envelope checked
by re-solves.

Two reduced forms of the paper problem keep the file fast:

* ``paper``: r, l, omega free (e, phi fixed), l/r >= 3 (inactive) and the 1 %
  stroke limit (active, lower side); l ends on its upper and omega on its lower
  bound.
* ``capped``: r, phi free, plus a 165 N m crank-torque limit. The peak torque falls
  and then rises again with phi while p_loss keeps falling, so the limit binds
  at an interior phi (about 33 deg): a cycle maximum with an active peak.
"""

import numpy as np
import pytest
from helpers import ALL, RPM, base, fd

from pressopt.analysis.sensitivity import (
    METRICS,
    ScaledLoad,
    constraint_sensitivity,
    elasticities,
    elasticity_records,
    morris_screening,
    parameter,
    parameter_sensitivity,
    trust_region_bound,
)
from pressopt.design.problem import ConstraintSpec, DesignProblem, DesignSpace, Variable
from pressopt.errors import StudyError
from pressopt.model.loads import BlankingLoad
from pressopt.scp import Status, solve

AGREE = 0.02  # issue 5: multiplier and envelope predictions within 2 % of the re-solves
OMEGA = (0.95 * 250 * RPM, 1.05 * 250 * RPM)


def space(free):
    return DesignSpace(
        [
            Variable("r", 0.03, 0.07, fixed="r" not in free),
            Variable("l", 0.15, 0.35, fixed="l" not in free),
            Variable("e", -0.02, 0.02, fixed="e" not in free),
            Variable("omega", *OMEGA, fixed="omega" not in free),
            Variable("phi", 0, np.radians(40), fixed="phi" not in free),
        ]
    )


@pytest.fixture(scope="module")
def paper():
    prob = DesignProblem(base(phi=0.0), space(("r", "l", "omega")), constraints=ALL[:2])
    res = solve(prob.to_scp(), prob.space.vector(prob.base))
    assert res.status is Status.CONVERGED and res.success
    return prob, res


@pytest.fixture(scope="module")
def capped():
    prob = DesignProblem(
        base(phi=0.0),
        space(("r", "phi")),
        constraints=[*ALL[:2], ConstraintSpec("torque_max", 165.0)],
    )
    res = solve(prob.to_scp(), np.array([0.0495, np.radians(30)]))
    assert res.status is Status.CONVERGED and res.success
    return prob, res


@pytest.fixture(scope="module")
def paper_records(paper):
    prob, res = paper
    return {r.name: r for r in constraint_sensitivity(prob, res, relax=0.1)}


@pytest.mark.slow
def test_active_stroke_limit_multiplier_matches_resolve(paper, paper_records):
    prob, res = paper
    rec = paper_records["stroke_tolerance"]
    assert rec.active and not rec.trust_region_bound and rec.kkt
    # the optimum sits on the lower side of the two-sided limit: lam < 0
    assert rec.multiplier < 0
    assert rec.value == pytest.approx(-0.01, rel=1e-9)
    assert rec.delta == pytest.approx(0.001)  # 1 % -> 1.1 %
    assert rec.predicted == pytest.approx(rec.multiplier * rec.delta, rel=1e-12)
    assert rec.predicted < 0 and rec.resolved < 0 and rec.resolved_success
    assert rec.agreement <= AGREE
    assert abs(rec.predicted - rec.resolved) <= AGREE * abs(rec.resolved)
    assert "from 1 to 1.1 %" in rec.sentence and "lowers f by" in rec.sentence
    # a looser stroke limit lets r shrink: the stroke of the new optimum is 98.9 % of target
    H0 = float(prob.base.stroke)
    x_new = res.x + np.array(list(rec.resolved_design.values()))
    assert rec.resolved_design["r"] < 0
    assert float(prob.press(x_new).stroke) == pytest.approx(0.989 * H0, rel=1e-8)
    assert rec.display_unit == "%" and rec.display_bound == pytest.approx(1.0)


@pytest.mark.slow
def test_inactive_rod_ratio_has_no_multiplier_and_resolve_changes_nothing(paper, paper_records):
    prob, res = paper
    rec = paper_records["rod_ratio_min"]
    assert not rec.active
    assert rec.value == pytest.approx(res.x[1] / res.x[0], rel=1e-12) and rec.value > 3.0
    assert abs(rec.multiplier) * rec.delta <= 1e-12 * abs(res.fun)
    assert abs(rec.resolved) <= 1e-12 * abs(res.fun)
    assert rec.agreement <= AGREE  # zero against re-solver noise
    for v, dx in rec.resolved_design.items():  # the optimum does not move
        assert abs(dx) <= 1e-7 * prob.space.scale[prob.space.names.index(v)], v
    assert "inactive" in rec.sentence


@pytest.mark.slow
def test_active_variable_bounds_are_reported(paper, paper_records):
    prob, res = paper
    assert set(paper_records) == {
        "rod_ratio_min",
        "stroke_tolerance",
        "l upper bound",
        "omega lower bound",
    }
    l_up, om_lo = paper_records["l upper bound"], paper_records["omega lower bound"]
    assert l_up.multiplier > 0 and om_lo.multiplier < 0  # the solver's sign convention
    assert l_up.display_bound == pytest.approx(350.0) and l_up.display_unit == "mm"
    # a 10 % move of a bound is beyond the linear range: the re-solve gains less than
    # predicted (f* is convex along these directions), never more
    for rec in (l_up, om_lo):
        assert rec.resolved < 0 and abs(rec.resolved) <= abs(rec.predicted)


@pytest.mark.slow
def test_small_bound_moves_agree_with_their_multipliers(paper):
    prob, res = paper
    recs = parameter_sensitivity(
        prob, res, ["l_max", "omega_min", "omega_max", "bound.stroke_tolerance"]
    )
    nu = res.multipliers.bounds
    lam = res.multipliers.constraints[1][0]
    # omega sits on its lower bound: its upper bound is worth nothing
    expect = {"l_max": -nu[1], "omega_min": -nu[2], "omega_max": 0.0, "bound.stroke_tolerance": lam}
    for rec in recs:
        assert rec.derivative == pytest.approx(expect[rec.name], rel=1e-12)
        assert rec.resolved_success and rec.agreement <= AGREE, rec


@pytest.mark.slow
@pytest.mark.parametrize(
    "names",
    [
        ("masses.slide", "friction.guide", "target_stroke"),
        ("peak_force[1]", "masses.rod"),
    ],
)
def test_envelope_theorem_matches_resolve(paper, names):
    prob, res = paper
    recs = parameter_sensitivity(prob, res, names)
    assert [r.name for r in recs] == list(names)
    for rec in recs:
        assert rec.resolved_success
        assert rec.derivative != 0
        assert abs(rec.derivative - rec.resolved) <= AGREE * abs(rec.resolved), rec
        assert rec.elasticity == pytest.approx(rec.value / res.fun * rec.derivative)


@pytest.mark.slow
def test_envelope_through_an_active_cycle_maximum(capped):
    """The torque limit binds at a refined peak: its multiplier enters dL/dp there."""
    prob, res = capped
    # a 0.1 % move of the limit: the multiplier as a derivative, not f*'s curvature
    (torque,) = constraint_sensitivity(prob, res, relax=1e-3, kinds=["torque_max"], bounds=False)
    assert torque.name == "torque_max"
    assert torque.resolved_success and torque.agreement <= AGREE, torque
    assert torque.active and torque.multiplier > 0
    # the record holds the continuous peak of the torque (a fine grid's maximum is a
    # lower bound of it, within the grid's quadratic error)
    th = np.linspace(0.0, 2 * np.pi, 200_000, endpoint=False)
    brute = np.max(prob.press(res.x).response(th).torque)
    assert brute <= torque.value <= brute * (1 + 1e-6)
    assert torque.violated == (torque.value > 165.0 * (1 + 1e-6))
    assert 0.3 < res.x[1] < np.radians(40) - 0.05  # phi interior: the limit sets it
    # the process load acts through the torque peak: lam_T dT/dp there
    (load,) = parameter_sensitivity(prob, res, ["load_scale"])
    assert load.resolved_success
    assert abs(load.derivative - load.resolved) <= AGREE * abs(load.resolved), load
    (cap,) = parameter_sensitivity(prob, res, ["bound.torque_max"], verify=False)
    assert cap.derivative == pytest.approx(-torque.multiplier, rel=1e-12)


@pytest.mark.slow
def test_trust_region_bound_flags_an_unfinished_solve(paper, paper_records):
    prob, res = paper
    assert not trust_region_bound(res)
    early = solve(prob.to_scp(), prob.space.vector(prob.base), radius=1e-3, max_iter=2)
    assert early.status is Status.MAX_ITER
    assert trust_region_bound(early)
    recs = constraint_sensitivity(prob, early, verify=False, bounds=False)
    assert all(r.trust_region_bound and not r.kkt for r in recs)
    assert all("not a KKT multiplier" in r.sentence for r in recs)
    assert "not a KKT" not in paper_records["stroke_tolerance"].sentence


@pytest.mark.slow
@pytest.mark.parametrize("where", ["baseline", "optimum"])
def test_elasticities_match_finite_differences(paper, where):
    prob, res = paper
    x = prob.space.vector(prob.base) if where == "baseline" else res.x
    names = [
        "objective",
        "delta_a",
        "delta_v",
        "stroke",
        "peak_torque",
        "input_work",
        "max_pressure_angle",
        "impact_speed",
    ]
    rows = elasticities(prob, x, metrics=names)
    scale = prob.space.scale
    for row in rows:
        g = np.array([row.gradient[v] for v in prob.space.names])
        ref = fd(lambda xx, m=row.metric: METRICS[m][1](prob, xx)[0], x, scale, h=1e-5)
        np.testing.assert_allclose(
            g, ref, rtol=1e-6, atol=1e-6 * np.max(np.abs(g)), err_msg=row.metric
        )
        el = np.array([row.elasticity[v] for v in prob.space.names])
        np.testing.assert_allclose(el, x * g / row.value, rtol=1e-14)
        rng = np.array([row.range_effect[v] for v in prob.space.names])
        np.testing.assert_allclose(rng, scale * g / row.value, rtol=1e-14)
    by = {r.metric: r for r in rows}
    # delta_a = max|a|, every a is omega^2 times a function of the geometry
    assert by["delta_a"].elasticity["omega"] == pytest.approx(2.0, rel=1e-12)
    assert by["stroke"].elasticity["omega"] == 0.0
    assert by["objective"].value == pytest.approx(prob.objective(x), rel=1e-14)


def test_elasticity_records_tabulate_designs(paper):
    prob, res = paper
    designs = {"baseline": prob.space.vector(prob.base), "optimum": res.x}
    rows = elasticity_records(prob, designs, metrics=["delta_a", "stroke"])
    assert len(rows) == 2 * 2 * prob.n
    by = {(r["at"], r["metric"], r["variable"]): r for r in rows}
    (opt,) = elasticities(prob, res.x, metrics=["delta_a"])
    for v in prob.space.names:
        assert by["optimum", "delta_a", v]["value"] == opt.elasticity[v]
    assert by["baseline", "delta_a", "omega"]["value"] == pytest.approx(2.0, rel=1e-12)


def test_inline_stroke_elasticity_is_one():
    """Inline crank-slider: H = 2 r exactly, so dH/dr r / H = 1 and l has no influence."""
    prob = DesignProblem(base(phi=0.0, e=0.0), space(("r", "l")), constraints=ALL[:2])
    (row,) = elasticities(prob, metrics=["stroke"])
    assert row.value == pytest.approx(0.1, rel=1e-14)
    assert row.elasticity["r"] == pytest.approx(1.0, rel=1e-13)
    assert abs(row.elasticity["l"]) <= 1e-13


def test_morris_screening_ranks_phi_as_non_influential_on_delta_a():
    """delta_a depends on r, l, e and omega only: phi's elementary effects vanish."""
    prob = DesignProblem(base(phi=0.0), space(("r", "l", "e", "omega", "phi")))
    idx = {i.variable: i for i in morris_screening(prob, ["delta_a"], n_trajectories=10, seed=3)}
    assert set(idx) == {"r", "l", "e", "omega", "phi"}
    assert idx["phi"].mu_star == 0.0 and idx["phi"].sigma == 0.0
    for v in ("r", "omega"):
        assert idx[v].mu_star_rel > 0.1
        assert idx[v].mu_star > 10 * idx["e"].mu_star
    assert idx["r"].mu > 0 and idx["omega"].mu > 0 and idx["l"].mu < 0
    ranking = sorted(idx, key=lambda v: -idx[v].mu_star)
    assert ranking[0] == "r" and ranking[-1] == "phi"


@pytest.mark.parametrize(
    "k, n_traj, levels, seed", [(5, 20, 4, 0), (3, 7, 6, 11), (1, 4, 2, 5), (7, 30, 4, 2)]
)
def test_morris_sampling_and_statistics_are_salibs(k, n_traj, levels, seed):
    """pressopt's Morris trajectories and statistics equal SALib's to the last bit (the
    same draws from the same generator, the same operations), so a screening does not
    depend on SALib being installed, nor change with it."""
    ms = pytest.importorskip("SALib.sample.morris")
    ma = pytest.importorskip("SALib.analyze.morris")
    from pressopt.analysis.sensitivity import morris_analyze, morris_sample

    lo = np.arange(k) * 0.3 + 0.1
    hi = lo + np.arange(1, k + 1) * 0.7
    spec = {
        "num_vars": k,
        "names": [f"v{i}" for i in range(k)],
        "bounds": [[a, b] for a, b in zip(lo, hi, strict=True)],
    }
    X = morris_sample(lo, hi, n_traj, levels, seed)
    assert np.array_equal(X, ms.sample(spec, n_traj, num_levels=levels, seed=seed))
    y = np.sin(X @ np.arange(1, k + 1)) + X[:, 0] ** 2
    ours = morris_analyze(X, y, levels, seed)
    ref = ma.analyze(spec, X, y, num_levels=levels, seed=seed)
    for key, v in ours.items():
        assert np.array_equal(v, np.asarray(ref[key])), key


def test_morris_constant_is_the_normal_quantile():
    stats = pytest.importorskip("scipy.stats")
    from pressopt.analysis.sensitivity import Z_95

    assert stats.norm.ppf(0.975) == Z_95


def test_morris_effects_of_a_linear_function_are_its_slopes():
    """y = sum c_j u_j on the unit cube: every elementary effect of u_j is c_j exactly
    (an independent check of the effects' signs and the step delta)."""
    from pressopt.analysis.sensitivity import morris_analyze, morris_sample

    c = np.array([2.0, -3.0, 0.5])
    X = morris_sample(np.zeros(3), np.ones(3), 12, 4, 7)
    st = morris_analyze(X, X @ c, 4, 7)
    np.testing.assert_allclose(st["mu"], c, rtol=1e-12)
    np.testing.assert_allclose(st["mu_star"], np.abs(c), rtol=1e-12)
    np.testing.assert_allclose(st["sigma"], 0.0, atol=1e-12)
    # every trajectory moves each variable once by delta = 2/3 (4 levels), on the grid
    steps = np.diff(X.reshape(12, 4, 3), axis=1)
    assert np.all(np.count_nonzero(steps, axis=2) == 1)
    np.testing.assert_allclose(np.abs(steps[steps != 0]), 2.0 / 3.0, rtol=1e-14)


def test_morris_batch_matches_exact_metrics():
    """The vectorised screening metrics agree with the exact ones of the problem."""
    from pressopt.analysis.sensitivity import _batch_metrics

    prob = DesignProblem(base(), space(("r", "l", "omega", "phi")))
    X = np.array([prob.space.vector(prob.base), [0.04, 0.3, 25.0, 0.3]])
    names = ["delta_a", "delta_v", "p_loss", "peak_torque", "stroke", "objective"]
    Y = _batch_metrics(prob, X, names)
    for k, x in enumerate(X):
        for m in names:
            exact = METRICS[m][1](prob, x)[0]
            assert Y[m][k] == pytest.approx(exact, rel=1e-4), m


def test_scaled_load_scales_force_and_work():
    load = BlankingLoad(12e3, 0.0015, 0.004, reverse=0.1)
    s = ScaledLoad(ScaledLoad(load, 2.0), 1.5)
    h = np.linspace(0.0, 0.004, 9)
    np.testing.assert_allclose(s.force(h), 3.0 * load.force(h), rtol=1e-15)
    assert s.work == pytest.approx(3.0 * load.work, rel=1e-15)
    assert s.peak_force == pytest.approx(36e3, rel=1e-12)
    c = ScaledLoad(load, 1.0 + 1e-30j)
    assert np.imag(c.work) / 1e-30 == pytest.approx(load.work, rel=1e-15)


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda p, r: constraint_sensitivity(p, r, relax=0.0), "relax must be"),
        (lambda p, r: parameter_sensitivity(p, r, ["masses.wheel"]), "unknown parameter"),
        (lambda p, r: parameter_sensitivity(p, r, ["peak_force[7]"]), "station index"),
        (lambda p, r: parameter_sensitivity(p, r, ["phi_max"]), "unknown parameter"),
        (lambda p, r: parameter_sensitivity(p, r, ["bound.torque_max"]), "has no constraint"),
        (lambda p, r: parameter_sensitivity(p, r, ["masses.slide"], rel_step=0.5), "rel_step"),
        (lambda p, r: elasticities(p, r.x, metrics=["peak_speed"]), "unknown metrics"),
        (lambda p, r: elasticities(p, r.x[:2]), "free variables"),
        (lambda p, r: morris_screening(p, n_trajectories=1), "n_trajectories"),
        (lambda p, r: constraint_sensitivity(p, r, kinds=["torque_max"]), "not constraints"),
        (
            lambda p, r: constraint_sensitivity(p.with_(weights={"delta_a": 1.0}), r),
            "not a solve of problem.to_scp",
        ),
        (
            lambda p, r: constraint_sensitivity(
                p.with_(constraints=ALL[:1], normalisation=p.normalisation), r
            ),
            "multipliers of 2 constraints",
        ),
    ],
)
def test_bad_requests_name_the_parameter(paper, call, words):
    prob, res = paper
    with pytest.raises(StudyError, match=words):
        call(prob, res)


def test_parameter_values_are_the_problem_s(paper):
    prob, _ = paper
    assert parameter(prob, "masses.slide").value == prob.base.masses.slide
    assert parameter(prob, "target_stroke").value == pytest.approx(float(prob.base.stroke))
    assert parameter(prob, "omega_min").value == OMEGA[0]
    assert parameter(prob, "peak_force[1]").value == pytest.approx(12e3, rel=1e-6)


@pytest.mark.slow
def test_feed_window_multiplier_is_the_first_order_change_of_the_paper_optimum():
    """The paper study's active feed-window limit: the re-solve's change of f* over the
    multiplier's prediction tends to 1 linearly in the move (f* curves strongly in this
    limit: 23 % apart at a 2 % move, 1.5 % at 0.1 %), so the multiplier is the derivative."""
    from pathlib import Path

    from pressopt.study import load_study

    study = load_study(Path(__file__).parents[1] / "studies" / "paper.toml")
    prob = study.problem()
    res = solve(prob.to_scp(), study.start())
    assert res.success
    agree = {}
    for relax in (5e-3, 1e-3):
        (rec,) = constraint_sensitivity(
            prob, res, relax=relax, kinds=["feed_window_min"], bounds=False
        )
        assert rec.active and rec.resolved_success
        agree[relax] = rec.agreement
    assert agree[1e-3] <= AGREE
    assert 3.0 < agree[5e-3] / agree[1e-3] < 7.0  # first order in the move
