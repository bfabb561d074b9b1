"""QP back ends on the epigraph QP of a sampled minimax problem (720 rows, no pruning)."""

from __future__ import annotations

import numpy as np
import pytest

from pressopt.scp import Problem, Signal, Status, solve
from pressopt.scp import testing as T
from pressopt.scp.backends import QP_BACKENDS, QPStatus
from pressopt.scp.model import Model
from pressopt.scp.solver import Options, _Builder
from pressopt.scp.subproblem import CvxpyQP, DirectQP


def _epigraph_qp(x0):
    """The SCP QP of min max|s| (Chebyshev quartic, 360 samples, both signs) at ``x0`` with
    every grid row kept (a signal without dt: the sampled problem): 720 signal rows."""
    base = T.chebyshev_signal(4, 360)
    sig = Signal(base.fun, base.jac, base.grid, period=2 * np.pi, name="samples")
    prob = Problem(4).add_objective(sig.maxabs())
    model = Model(prob, x0)
    pt = model.calibrate(x0)
    builder = _Builder(model, Options(max_rows=720), "clarabel", "direct")
    box = np.full(4, 1.0)
    q, cands = builder.data(pt, 1e-2 * np.eye(4), 1.0, -box, box)
    return builder, q, cands


@pytest.mark.parametrize("x0", [np.zeros(4), np.array([0.1, 0.05, -0.9, 0.02])])
def test_osqp_matches_clarabel_on_the_720_row_epigraph_qp(x0):
    """Cold OSQP on all 720 rows. When it reports OPTIMAL (polished) it is Clarabel's answer
    to 1e-9; when polishing fails it must say so (INACCURATE), and ADMM's answer at
    eps 1e-7 is then within 1e-6. At x1 it polishes."""
    builder, q, cands = _epigraph_qp(x0)
    assert builder.shape.M == 720 and np.unique(q.c).size > 300  # distinct rows
    ref = DirectQP(builder.shape).solve_with("clarabel", q)
    got = DirectQP(builder.shape).solve_with("osqp", q)
    assert ref.status is QPStatus.OPTIMAL and got.status.ok
    if x0.any():
        assert got.status is QPStatus.OPTIMAL
    tol = 1e-9 if got.status is QPStatus.OPTIMAL else 1e-6
    np.testing.assert_allclose(got.d, ref.d, atol=tol)
    np.testing.assert_allclose(got.e, ref.e, atol=tol)
    assert abs(got.model(q) - ref.model(q)) < tol
    # the multipliers of the epigraph rows sum to the objective weight (stationarity in e)
    assert abs(got.y_sig.sum() - 1.0) < tol and abs(ref.y_sig.sum() - 1.0) < 1e-8
    # and the cvxpy (DPP) model of the same QP gives the same step
    via = CvxpyQP(builder.shape)
    assert via.problem.is_dpp()
    r2 = via.solve_with("clarabel", q)
    np.testing.assert_allclose(r2.d, ref.d, atol=1e-8)


def test_warm_started_osqp_resolve_equals_a_fresh_solve():
    """Updating the data of a set-up OSQP and warm-starting gives the fresh answer."""
    builder, q1, _ = _epigraph_qp(np.zeros(4))
    _, q2, _ = _epigraph_qp(np.array([0.1, 0.05, -0.9, 0.02]))
    warm = DirectQP(builder.shape)
    warm.solve_with("osqp", q1)
    again = warm.solve_with("osqp", q2)
    fresh = DirectQP(builder.shape).solve_with("osqp", q2)
    np.testing.assert_allclose(again.d, fresh.d, atol=1e-9)


def test_registry_is_in_preference_order_with_mapped_statuses():
    assert list(QP_BACKENDS) == ["clarabel", "osqp"]
    for cls in QP_BACKENDS.values():
        assert cls.available()
        assert cls.status_map.get("no such status", QPStatus.ERROR) is QPStatus.ERROR


def _slider():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
    from bench_scp import _slider

    return _slider()


def test_osqp_equals_clarabel_on_the_720_row_crank_slider_qp():
    """The scaled QP of min l s.t. max|a| <= 40 m/s^2 at (60 mm, 250 mm) with all 720 grid
    rows (benchmarks/bench_scp.py): the linearised cap cannot be met in the region, so the
    elastic slack is positive and every signal-row multiplier comes from the penalty. OSQP
    needed 18,500 iterations here while the aggregation row carried the family scale (30)
    as its coefficient on tau (multipliers 300 times the objective's); with the unit
    coefficient and rho = 1 it polishes to Clarabel's answer in under 3,000."""
    from pressopt.scp import AggregationConstraint, SmoothTerm

    x0 = np.array([0.06, 0.25])
    prob = Problem(2, lb=np.array([0.05, 0.15]), ub=np.array([0.08, 0.6]))
    prob.add_objective(SmoothTerm(lambda x: x[1], lambda x: np.array([0.0, 1.0])))
    prob.add_constraint(AggregationConstraint(_slider().maxabs(), ub=40.0))
    model = Model(prob, x0)
    pt = model.calibrate(x0)
    assert np.abs(model.E_scaled).max() <= 1.0
    builder = _Builder(model, Options(max_rows=720), "clarabel", "direct")
    q, _ = builder.data(pt, np.eye(2), 10.0, np.full(2, -0.2), np.full(2, 0.2))
    assert builder.shape.M == 720
    ref = DirectQP(builder.shape).solve_with("clarabel", q)
    got = DirectQP(builder.shape).solve_with("osqp", q)
    assert ref.status is QPStatus.OPTIMAL and got.status is QPStatus.OPTIMAL
    assert got.iterations < 3000
    assert ref.s.sum() > 1e-2  # elastic mode
    np.testing.assert_allclose(got.d, ref.d, atol=1e-9)
    np.testing.assert_allclose(got.s, ref.s, atol=1e-9)
    np.testing.assert_allclose(got.lam, ref.lam, rtol=1e-7)
    assert abs(got.model(q) - ref.model(q)) < 1e-9


def test_osqp_backend_solves_the_crank_slider_problem_without_fallback():
    """min l s.t. max|a| <= 40 m/s^2 on sampled accelerations (no dt: grid rows, pruned
    to those that can be active in the trust region, then row generation). On the pruned
    QPs of the loop OSQP needs no fall-back and ends where Clarabel does."""
    from pressopt.scp import AggregationConstraint, SmoothTerm

    def run(backend):
        prob = Problem(2, lb=np.array([0.05, 0.15]), ub=np.array([0.08, 0.6]))
        prob.add_objective(SmoothTerm(lambda x: x[1], lambda x: np.array([0.0, 1.0])))
        prob.add_constraint(AggregationConstraint(_slider().maxabs(), ub=40.0))
        return solve(prob, np.array([0.06, 0.25]), backend=backend)

    ref, got = run("clarabel"), run("osqp")
    assert ref.status is Status.CONVERGED and got.status is Status.CONVERGED
    assert got.timing["fallbacks"] == 0
    np.testing.assert_allclose(got.x, ref.x, rtol=1e-9)


@pytest.mark.parametrize(
    ("backend", "path"), [("clarabel", "direct"), ("osqp", "direct"), ("clarabel", "cvxpy")]
)
def test_timing_splits_the_back_end_time_out_of_the_qp_time(backend, path):
    """``qp_core`` (the solver's own calls) is positive and within ``qp`` (all QP work),
    which is within the total."""
    prob = Problem(4).add_objective(T.chebyshev_signal(4, 90).maxabs())
    r = solve(prob, np.zeros(4), backend=backend, path=path)
    t = r.timing
    assert r.success and t["qp_solves"] >= r.nit
    assert 0.0 < t["qp_core"] <= t["qp"] <= t["total"]
    assert 0.0 < t["model"] <= t["total"] and t["setup"] <= t["total"]
