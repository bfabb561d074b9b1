"""Multipliers are the sensitivities of the optimum: df*/d(bound) = -lambda.

For each active constraint the optimum is re-solved with that bound moved by +-delta and
the central difference of f* is compared with the reported multiplier (relative 1e-3).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import NonlinearConstraint

from pressopt.scp import AggregationConstraint, Problem, SmoothTerm, solve
from pressopt.scp import testing as T
from pressopt.scp.minimize import minimize

DELTA = 1e-5


def _hs071(shift_prod=0.0, shift_sum=0.0, lb1=1.0):
    p = T.hs071()
    cons = [
        NonlinearConstraint(
            lambda x: np.prod(x),
            25.0 + shift_prod,
            np.inf,
            jac=lambda x: p.constraints[0]["jac"](x),
        ),
        NonlinearConstraint(
            lambda x: x @ x, 40.0 + shift_sum, 40.0 + shift_sum, jac=lambda x: 2 * x[None, :]
        ),
    ]
    bounds = [(lb1, 5.0)] + [(1.0, 5.0)] * 3
    return minimize(
        p.fun,
        p.x0,
        jac=p.jac,
        constraints=cons,
        bounds=bounds,
        tol=1e-10,
        options={"backend": "clarabel"},
    )


def _fd(solve_at):
    return (solve_at(DELTA).fun - solve_at(-DELTA).fun) / (2 * DELTA)


def test_hs071_constraint_and_bound_multipliers_match_finite_differences():
    base = _hs071()
    assert base.success
    lam_prod = base.multipliers.constraints[0][0]
    lam_sum = base.multipliers.constraints[1][0]
    nu_1 = base.multipliers.bounds[0]
    assert lam_prod < 0 and nu_1 < 0  # active lower sides
    np.testing.assert_allclose(base.multipliers.bounds[1:], 0.0, atol=1e-9)  # inactive
    for lam, at in (
        (lam_prod, lambda d: _hs071(shift_prod=d)),
        (lam_sum, lambda d: _hs071(shift_sum=d)),
        (nu_1, lambda d: _hs071(lb1=1.0 + d)),
    ):
        np.testing.assert_allclose(_fd(at), -lam, rtol=1e-3)


@pytest.mark.parametrize("backend", ["clarabel", "osqp"])
def test_aggregation_constraint_multiplier_matches_finite_differences(backend):
    """min |x - c|^2 subject to max_t |s(x, t)| <= u (Chebyshev quartic signal)."""
    sig = T.chebyshev_signal(4, 360)
    c = np.array([0.3, -0.1, -0.4, 0.2])

    def run(u):
        prob = Problem(4).add_objective(
            SmoothTerm(lambda x: (x - c) @ (x - c), lambda x: 2 * (x - c))
        )
        prob.add_constraint(AggregationConstraint(sig.maxabs(), ub=u))
        res = solve(prob, np.zeros(4), backend=backend, tol=1e-10)
        assert res.success, res.message
        return res

    base = run(0.25)
    lam = base.multipliers.constraints[0][0]
    assert lam > 0
    fd = (run(0.25 + DELTA).fun - run(0.25 - DELTA).fun) / (2 * DELTA)
    np.testing.assert_allclose(fd, -lam, rtol=1e-3)
    # stationarity in tau: the peak multipliers of the family add up to lam
    np.testing.assert_allclose(base.multipliers.peaks[0].value.sum(), lam, rtol=1e-8)


def test_objective_peak_weights_follow_the_objective_weight():
    """For w * max|s| the peak multipliers sum to w (stationarity in the epigraph variable)."""
    sig = T.chebyshev_signal(4, 360)
    res = solve(Problem(4).add_objective(sig.maxabs(), weight=3.0), np.zeros(4))
    assert res.success
    np.testing.assert_allclose(res.multipliers.peaks[0].value.sum(), 3.0, rtol=1e-8)
    assert abs(res.fun - 3.0 / 8) < 1e-12
