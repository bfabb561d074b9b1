"""Re-solves: a start at a KKT point, warm starts, and the curvature term a result carries."""

from __future__ import annotations

import numpy as np
import pytest

from pressopt.errors import ModelError
from pressopt.scp import Constraint, Problem, SmoothTerm, Status, solve


def _steep_multiplier_problem() -> Problem:
    """min -x1 + x0^2/2  s.t.  0.1 x1 + 0.05 x0^2 <= 0.1: x* = (0, 1), lambda* = 10.

    The constraint's gradient (0.1) is below the row scale's threshold, so its multiplier
    stays 10 in the solver's scaled units: ten times the initial penalty.
    """
    prob = Problem(2)
    prob.add_objective(
        SmoothTerm(lambda x: -x[1] + 0.5 * x[0] ** 2, lambda x: np.array([x[0], -1.0]))
    )
    prob.add_constraint(
        Constraint(
            lambda x: np.array([0.1 * x[1] + 0.05 * x[0] ** 2]),
            lambda x: np.array([[0.1 * x[0], 0.1]]),
            ub=0.1,
        )
    )
    return prob


def test_a_solve_started_at_a_kkt_point_stops_there():
    """With the penalty below the multiplier the QP would trade feasibility for objective
    at x*: the steering keeps a step from a feasible point linearly feasible, so x* is
    recognised at once."""
    r = solve(_steep_multiplier_problem(), np.array([0.0, 1.0]))
    assert r.success and r.nit == 0
    np.testing.assert_allclose(r.x, [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(r.multipliers.constraints[0], [10.0], rtol=1e-8)


def test_iterates_from_a_feasible_start_stay_feasible():
    r = solve(_steep_multiplier_problem(), np.array([0.5, 0.0]))
    assert r.success
    np.testing.assert_allclose(r.x, [0.0, 1.0], atol=1e-7)
    assert r.history.max_violation.max() <= 1e-9


def _disk(radius: float, a: float = 1.0, c: float = 1.0) -> Problem:
    """Rosenbrock on the disk |x| <= radius, in variables ``y = a x`` and objective ``c f``
    (``a``, ``c`` exercise the variable and objective scales of the warm start)."""

    def f(y):
        x = y / a
        return c * (100 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2)

    def g(y):
        x = y / a
        return (
            c
            / a
            * np.array(
                [-400 * x[0] * (x[1] - x[0] ** 2) - 2 * (1 - x[0]), 200 * (x[1] - x[0] ** 2)]
            )
        )

    prob = Problem(2)
    prob.add_objective(SmoothTerm(f, g))
    prob.add_constraint(
        Constraint(lambda y: np.array([y @ y]), lambda y: 2 * y[None, :], ub=(a * radius) ** 2)
    )
    return prob


@pytest.mark.parametrize(("a", "c"), [(1.0, 1.0), (100.0, 1000.0)])
def test_warm_start_re_solves_a_nearby_problem_in_fewer_iterations(a, c):
    """At least twice as fast as a cold re-solve; with a = 100, c = 1000 the scales differ
    between the first solve (from 0) and the re-solve (from x*), so a curvature carried in
    the wrong units, or the identity, does not do it (measured 5 and 14 iterations at
    radius 1.1 against 14 cold)."""
    first = solve(_disk(1.0, a, c), np.zeros(2))
    assert first.success
    for radius in (1.01, 1.1):
        cold = solve(_disk(radius, a, c), first.x)
        warm = solve(_disk(radius, a, c), first.x, warm_start=first)
        assert cold.success and warm.success
        np.testing.assert_allclose(warm.x, cold.x, atol=1e-7 * a)
        assert abs(warm.fun - cold.fun) <= 1e-10 * c
        assert 2 * warm.nit <= cold.nit, (radius, warm.nit, cold.nit)
    # the multiplier agrees with the change of the optimum (envelope theorem, d f*/d(R^2);
    # central difference of two warm re-solves)
    up = solve(_disk(1.01, a, c), first.x, warm_start=first)
    down = solve(_disk(0.99, a, c), first.x, warm_start=first)
    lam = first.multipliers.constraints[0][0]
    slope = (up.fun - down.fun) / (a**2 * (1.01**2 - 0.99**2))
    np.testing.assert_allclose(slope, -lam, rtol=1e-3)


def test_result_hessian_is_the_curvature_in_physical_units():
    """With the exact Hessian the curvature term is its PSD part (here, a convex quadratic,
    the Hessian itself), whatever the variable scaling (x_scale 100 and 0.01 here)."""
    H = np.array([[4.0, 1.0], [1.0, 3.0]])
    prob = Problem(2, x_scale=np.array([100.0, 0.01]))
    prob.add_objective(
        SmoothTerm(lambda x: 0.5 * x @ H @ x - x[0], lambda x: H @ x - [1, 0], hess=lambda x: H)
    )
    r = solve(prob, np.array([1.0, 1.0]), hessian="exact")
    assert r.success
    np.testing.assert_allclose(r.hessian, H, rtol=1e-12)
    r_bfgs = solve(prob, np.array([1.0, 1.0]))
    assert r_bfgs.success
    assert np.allclose(r_bfgs.hessian, r_bfgs.hessian.T)
    assert np.linalg.eigvalsh(r_bfgs.hessian).min() > 0


def test_a_warm_start_of_the_wrong_size_is_an_error():
    first = solve(_disk(1.0), np.zeros(2))
    other = Problem(3).add_objective(SmoothTerm(lambda x: x @ x, lambda x: 2 * x))
    with pytest.raises(ModelError, match="warm_start.hessian"):
        solve(other, np.ones(3), warm_start=first)


@pytest.mark.parametrize("curvature", [None, "zero"])
def test_a_warm_start_without_curvature_starts_cold(curvature):
    """No matrix, or one without positive curvature: the run equals a cold one."""
    from dataclasses import replace

    first = solve(_disk(1.0), np.zeros(2))
    cold = solve(_disk(1.01), first.x)
    H = None if curvature is None else np.zeros((2, 2))
    r = solve(_disk(1.01), first.x, warm_start=replace(first, hessian=H))
    assert r.status is Status.CONVERGED and r.nit == cold.nit
    np.testing.assert_array_equal(r.x, cold.x)


def test_minimize_takes_a_warm_start_option():
    from pressopt.scp.minimize import minimize

    def fun(x):
        return 100 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2

    def jac(x):
        return np.array(
            [-400 * x[0] * (x[1] - x[0] ** 2) - 2 * (1 - x[0]), 200 * (x[1] - x[0] ** 2)]
        )

    def disk(r):
        return [
            {
                "type": "ineq",
                "fun": lambda x: np.array([r**2 - x @ x]),
                "jac": lambda x: -2 * x[None, :],
            }
        ]

    first = minimize(fun, np.zeros(2), jac=jac, constraints=disk(1.0))
    cold = minimize(fun, first.x, jac=jac, constraints=disk(1.01))
    warm = minimize(fun, first.x, jac=jac, constraints=disk(1.01), options={"warm_start": first})
    assert warm.success and cold.success and warm.nit < cold.nit
    np.testing.assert_allclose(warm.x, cold.x, atol=1e-7)


def test_starts_near_the_optimum_converge_with_constraint_values_at_rounding_noise():
    """The press model's values carry rounding noise of about 1e-14. Near a KKT point the
    predicted reductions are then at the QP's accuracy and the ratio test is noise: such
    steps are taken when they keep the objective within rounding and the violation far
    below the tolerance, instead of shrinking the region until its barrier pollutes the
    multipliers. Of these 100 starts 1e-6 from x*, 2 end as STEP_TOO_SMALL (with the
    former thresholds, ratio tests down to 1e-14 and rounding 1e-14: 24); the merit's
    noise there is the penalty (100) times the constraint's noise."""
    prob = Problem(2)
    prob.add_objective(
        SmoothTerm(lambda x: -x[1] + 0.5 * x[0] ** 2, lambda x: np.array([x[0], -1.0]))
    )
    prob.add_constraint(
        Constraint(
            lambda x: np.array(
                [0.1 * x[1] + 0.05 * x[0] ** 2 + 1e-14 * np.sin(1e12 * x[0] + 7e11 * x[1])]
            ),
            lambda x: np.array([[0.1 * x[0], 0.1]]),
            ub=0.1,
        )
    )
    rng = np.random.default_rng(0)
    failed = 0
    for _ in range(100):
        r = solve(prob, np.array([0.0, 1.0]) + 1e-6 * rng.normal(size=2))
        if r.success:
            np.testing.assert_allclose(r.x, [0.0, 1.0], atol=1e-8)
        else:
            failed += 1
            np.testing.assert_allclose(r.x, [0.0, 1.0], atol=1e-6)  # where it stopped
    assert failed <= 5, failed


@pytest.mark.parametrize("offset", [1e-9, 5e-9])
def test_stop_objective_ends_where_only_the_penalty_predicts_a_decrease(offset):
    """At (0, 1 + offset) the constraint is violated by offset/10 (within tol) and the KKT
    residual is within tol: the merit stop takes one more step, because the penalty (at
    least twice lambda = 10) times the violation predicts a decrease above a hundredth of
    tol; the objective stop ends there (nit 0), a KKT point within tol."""
    x0 = np.array([0.0, 1.0 + offset])
    merit = solve(_steep_multiplier_problem(), x0)
    obj = solve(_steep_multiplier_problem(), x0, stop="objective")
    assert merit.success and merit.nit == 1
    assert obj.success and obj.nit == 0 and obj.kkt.max <= 1e-8
    np.testing.assert_allclose(obj.x, [0.0, 1.0], atol=1.01 * offset)
    np.testing.assert_allclose(obj.multipliers.constraints[0], [10.0], rtol=1e-6)
    # further out the residual is above tol: both stops take the step
    far = solve(_steep_multiplier_problem(), np.array([0.0, 1.0 + 2e-8]), stop="objective")
    assert far.success and far.nit == 1


def test_an_unknown_stop_is_an_error():
    with pytest.raises(ValueError, match="unknown stop 'kkt'; known: \\['merit', 'objective'\\]"):
        solve(_steep_multiplier_problem(), np.zeros(2), stop="kkt")
