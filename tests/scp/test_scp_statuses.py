"""Statuses, messages and bad input: never a silent wrong answer."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import Bounds, LinearConstraint, NonlinearConstraint

from pressopt.errors import ModelError
from pressopt.scp import Constraint, Problem, SmoothTerm, Status, solve
from pressopt.scp import testing as T
from pressopt.scp.minimize import minimize


def _quad(x):
    return (x[0] - 3) ** 2 + (x[1] + 1) ** 2


def _quad_grad(x):
    return np.array([2 * (x[0] - 3), 2 * (x[1] + 1)])


def test_nan_or_inf_start_is_an_error():
    with pytest.raises(ModelError, match="NaN or inf"):
        minimize(_quad, [np.nan, 0.0], jac=_quad_grad)
    with pytest.raises(ModelError, match="NaN or inf"):
        minimize(_quad, [np.inf, 0.0], jac=_quad_grad)


def test_inverted_bounds_are_an_error():
    with pytest.raises(ModelError, match="lb > ub"):
        minimize(_quad, [0.0, 0.0], jac=_quad_grad, bounds=[(1.0, 0.0), (None, None)])
    with pytest.raises(ModelError, match="lb > ub"):
        minimize(
            _quad,
            [0.0, 0.0],
            jac=_quad_grad,
            constraints=NonlinearConstraint(
                lambda x: x[0], 2.0, 1.0, jac=lambda x: np.array([[1.0, 0.0]])
            ),
        )


def test_mismatched_jacobian_shape_is_an_error():
    con = {"type": "ineq", "fun": lambda x: np.array([x[0], x[1]]), "jac": lambda x: np.eye(3)}
    with pytest.raises(ModelError, match="shape"):
        minimize(_quad, [0.0, 0.0], jac=_quad_grad, constraints=con)
    with pytest.raises(ModelError, match="shape"):
        minimize(_quad, [0.0, 0.0], jac=lambda x: np.zeros(3))


def test_missing_derivatives_are_refused():
    with pytest.raises(ModelError, match="exact derivatives"):
        minimize(_quad, [0.0, 0.0])
    with pytest.raises(ModelError, match="jac"):
        minimize(
            _quad,
            [0.0, 0.0],
            jac=_quad_grad,
            constraints=NonlinearConstraint(lambda x: x[0], 0, 1, jac="2-point"),
        )


def test_unknown_method_option_and_backend_are_errors():
    with pytest.raises(ValueError, match="method"):
        minimize(_quad, [0.0, 0.0], jac=_quad_grad, method="slsqp")
    with pytest.raises(ValueError, match="unknown options"):
        minimize(_quad, [0.0, 0.0], jac=_quad_grad, options={"max_iter": 3})
    with pytest.raises(ValueError, match="unknown QP backend"):
        minimize(_quad, [0.0, 0.0], jac=_quad_grad, options={"backend": "gurobi"})


def test_objective_nan_at_start_is_an_error():
    with pytest.raises(ModelError, match="cannot be evaluated at x0"):
        minimize(lambda x: np.nan, [0.0, 0.0], jac=_quad_grad)


def test_objective_nan_beyond_a_region_is_not_a_success():
    """f is NaN for x0 > 2.5 and its unconstrained minimiser is x0 = 3: the solver must not
    report success (a NaN region is not a constraint it knows of) and must not return NaN."""

    def f(x):
        return np.nan if x[0] > 2.5 else _quad(x)

    res = minimize(f, [0.0, 0.0], jac=_quad_grad)
    assert not res.success
    assert res.status in (Status.STEP_TOO_SMALL, Status.EVALUATION_FAILED)
    assert np.isfinite(res.fun) and res.x[0] <= 2.5


def test_locally_infeasible_problem_reports_the_least_violation():
    """x^2 + y^2 <= 1 and x + y >= 3 cannot both hold; the least l1 violation lies on the
    diagonal x = y."""
    cons = [
        NonlinearConstraint(lambda x: x @ x, -np.inf, 1.0, jac=lambda x: 2 * x[None, :]),
        LinearConstraint(np.array([[1.0, 1.0]]), 3.0, np.inf),
    ]
    for backend in ("clarabel", "osqp"):
        res = minimize(
            _quad, [0.0, 0.5], jac=_quad_grad, constraints=cons, options={"backend": backend}
        )
        assert res.status is Status.INFEASIBLE, res.message
        assert not res.success
        assert "infeasible" in res.message
        # least violation 3 - sqrt(2) of the line, on the circle at the diagonal; along the
        # circle the violation grows with the square of the distance, so x is known to
        # about the square root of the violation's accuracy
        assert abs(res.max_violation - (3 - np.sqrt(2))) < 1e-8
        np.testing.assert_allclose(res.x, [np.sqrt(0.5)] * 2, atol=1e-4)


def test_iteration_limit_is_reported():
    p = T.hs071()
    res = minimize(
        p.fun, p.x0, jac=p.jac, constraints=p.constraints, bounds=p.bounds, options={"maxiter": 2}
    )
    assert res.status is Status.MAX_ITER and not res.success
    assert res.nit == 2 and "iteration limit" in res.message


def test_success_is_never_true_while_violated():
    """Stopped early on HS71, the start violates the equality: success must be False."""
    p = T.hs071()
    res = minimize(
        p.fun, p.x0, jac=p.jac, constraints=p.constraints, bounds=p.bounds, options={"maxiter": 1}
    )
    assert res.max_violation > 1e-3
    assert not res.success


def test_start_outside_bounds_is_moved_inside():
    """min (x0 - 3)^2 + (x1 + 2)^2 on [-1, 2]^2: optimum (2, -1) on two bounds, with
    multipliers nu = -grad f = (2, -2) (upper side positive, lower side negative)."""

    def f(x):
        return (x[0] - 3) ** 2 + (x[1] + 2) ** 2

    def g(x):
        return np.array([2 * (x[0] - 3), 2 * (x[1] + 2)])

    res = minimize(f, [10.0, 10.0], jac=g, bounds=Bounds([-1, -1], [2, 2]))
    assert res.success, res.message
    np.testing.assert_allclose(res.x, [2.0, -1.0], atol=1e-9)
    np.testing.assert_allclose(res.multipliers.bounds, [2.0, -2.0], atol=1e-7)


def test_qp_failure_falls_back_to_the_other_backend(monkeypatch):
    """A back end that always fails: the other one takes over and the solve still works."""
    from pressopt.scp import backends

    class Broken(backends.Clarabel):
        def solve(self, P, q, A, l, u):
            return backends.QPSolution(backends.QPStatus.ERROR, backend="clarabel")

    monkeypatch.setitem(backends.QP_BACKENDS, "clarabel", Broken)
    p = T.hs035()
    res = minimize(
        p.fun,
        p.x0,
        jac=p.jac,
        constraints=p.constraints,
        bounds=p.bounds,
        options={"backend": "clarabel"},
    )
    assert res.success
    assert res.timing["fallbacks"] == res.timing["qp_solves"]
    np.testing.assert_allclose(res.x, p.x_star, atol=1e-7)


def test_every_backend_failing_is_a_subproblem_failure(monkeypatch):
    from pressopt.scp import backends

    def broken(name):
        base = backends.QP_BACKENDS[name]
        return type(
            "Broken" + name,
            (base,),
            {"solve": lambda self, *a: backends.QPSolution(backends.QPStatus.ERROR)},
        )

    for name in list(backends.QP_BACKENDS):
        monkeypatch.setitem(backends.QP_BACKENDS, name, broken(name))
    prob = Problem(2).add_objective(SmoothTerm(_quad, _quad_grad))
    prob.add_constraint(
        Constraint(lambda x: np.array([x[0]]), lambda x: np.array([[1.0, 0.0]]), ub=1.0)
    )
    res = solve(prob, [0.0, 0.0])
    assert res.status is Status.SUBPROBLEM_FAILED and not res.success
    assert "QP solver failure" in res.message


def test_import_pressopt_does_not_import_cvxpy_or_solvers():
    code = (
        "import sys, pressopt, pressopt.scp, pressopt.scp.minimize; "
        "bad = [m for m in ('cvxpy', 'clarabel', 'osqp') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=str(__import__("pathlib").Path(__file__).parents[2]),
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_elastic_mode_steps_through_an_infeasible_linearisation():
    """min (x - 2)^2 s.t. x^2 = 1 from x0 = 0: the linearised constraint -1 + 0 d = 0 has no
    solution, the elastic QP still gives a step, and the solve ends at x = 1."""
    res = minimize(
        lambda x: (x[0] - 2) ** 2,
        [0.0],
        jac=lambda x: np.array([2 * (x[0] - 2)]),
        constraints={
            "type": "eq",
            "fun": lambda x: np.array([x[0] ** 2 - 1]),
            "jac": lambda x: np.array([[2 * x[0]]]),
        },
    )
    assert res.success, res.message
    np.testing.assert_allclose(res.x, [1.0], atol=1e-9)
    np.testing.assert_allclose(res.multipliers.constraints[0], [1.0], atol=1e-7)  # -f'/c'


def test_infeasible_problem_at_a_jump_of_the_constraint_reports_infeasibility():
    """c(x) = x0 + 5 [x0 < 0] + 0.1 x1^2 <= -1 on [-2, 2] x [-1, 1] cannot hold (c >= 0 for
    x0 >= 0, c >= 3 below). The least violation, 1, is at x = (0, 0), on the edge of the
    jump: the linearisation (slope 1 in x0) promises a reduction that every step across the
    jump turns into an increase, so the trust region collapses. The solver must call it
    infeasible (no nearby point reduces the violation), not a step that is too small."""

    def c(x):
        return np.array([x[0] + (5.0 if x[0] < 0 else 0.0) + 0.1 * x[1] ** 2])

    con = NonlinearConstraint(c, -np.inf, -1.0, jac=lambda x: np.array([[1.0, 0.2 * x[1]]]))
    for backend in ("clarabel", "osqp"):
        res = minimize(
            lambda x: (x[0] - 1) ** 2 + x[1] ** 2,
            [0.3, 1.0],
            jac=lambda x: np.array([2 * (x[0] - 1), 2 * x[1]]),
            constraints=con,
            bounds=[(-2, 2), (-1, 1)],
            options={"backend": backend},
        )
        assert res.status is Status.INFEASIBLE, res.message
        assert not res.success and "locally infeasible" in res.message
        assert "no nearby point reduces the violation" in res.message
        assert abs(res.max_violation - 1.0) < 1e-9
        np.testing.assert_allclose(res.x, [0.0, 0.0], atol=1e-9)


def test_stuck_point_with_a_reducible_violation_says_so():
    """The problem above from (1, 0.5): the QP steps keep crossing the jump in x0 and the
    trust region collapses at x0 = 0 while x1 is still about 0.04, where a step in x1
    alone would reduce the violation. Not infeasible, then: a step too small, with the
    probe that reduces the violation in the message."""

    def c(x):
        return np.array([x[0] + (5.0 if x[0] < 0 else 0.0) + 0.1 * x[1] ** 2])

    con = NonlinearConstraint(c, -np.inf, -1.0, jac=lambda x: np.array([[1.0, 0.2 * x[1]]]))
    res = minimize(
        lambda x: (x[0] - 1) ** 2 + x[1] ** 2,
        [1.0, 0.5],
        jac=lambda x: np.array([2 * (x[0] - 1), 2 * x[1]]),
        constraints=con,
        bounds=[(-2, 2), (-1, 1)],
    )
    assert res.status is Status.STEP_TOO_SMALL and not res.success
    assert "a probe step of" in res.message and "not smooth" in res.message
    assert res.max_violation > 1.0


def test_unbounded_problem_is_called_unbounded():
    """Issue 15, item 11: min -x0 - x1 s.t. x0 - x1 <= 1 decreases without limit along
    x0 = x1; it ended "iteration limit (200) reached" at f = -3.8e5."""
    res = minimize(
        lambda x: -x[0] - x[1],
        [0.0, 0.0],
        jac=lambda x: np.array([-1.0, -1.0]),
        constraints=LinearConstraint(np.array([[1.0, -1.0]]), -np.inf, 1.0),
    )
    assert res.status.name == "UNBOUNDED" and not res.success, res.message
    assert res.message.startswith("unbounded: the objective decreases without limit")
    assert res.nit < 50 and res.fun < -1e4 and res.max_violation <= 1e-8
    # a cubic falls faster; without any constraint too
    res = minimize(
        lambda x: x[0] ** 3 + x[1] ** 2,
        [0.5, 0.5],
        jac=lambda x: np.array([3 * x[0] ** 2, 2 * x[1]]),
    )
    assert res.status.name == "UNBOUNDED", res.message


@pytest.mark.parametrize(
    "c, status", [(1e5, Status.CONVERGED), (1e6, Status.MAX_ITER), (1e8, Status.MAX_ITER)]
)
def test_a_far_minimum_is_not_called_unbounded(c, status):
    """min (x0 - c)^2 + x1^2 from 0 with x_scale 1: every step is one of the largest trust
    region (1000 scaled units), but the model has its minimum c / 1000 radii away."""
    res = minimize(
        lambda x: (x[0] - c) ** 2 + x[1] ** 2,
        [0.0, 1.0],
        jac=lambda x: np.array([2 * (x[0] - c), 2 * x[1]]),
    )
    assert res.status is status, res.message
