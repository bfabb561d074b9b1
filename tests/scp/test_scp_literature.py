"""SCP on constrained test problems of the literature, with both QP back ends.

Sources and known optima are in :mod:`pressopt.scp.testing` (Hock & Schittkowski (1981);
Nocedal & Wright (2006) Example 15.4; the MathWorks fmincon example for Rosenbrock on the
unit disk). Each run must reach the known optimum and agree with scipy's SLSQP run to a
tight tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize as scipy_minimize

from pressopt.scp import Status
from pressopt.scp import testing as T
from pressopt.scp.minimize import minimize

# problem   source                                         known optimum x*, f*
# HS6       Hock & Schittkowski (1981), No. 6               (1, 1), 0
# HS7       Hock & Schittkowski (1981), No. 7               (0, sqrt 3), -sqrt 3
# HS21      Hock & Schittkowski (1981), No. 21              (2, 0), -99.96
# HS35      Hock & Schittkowski (1981), No. 35 (Beale)      (4/3, 7/9, 4/9), 1/9
# HS71      Hock & Schittkowski (1981), No. 71              (1, 4.7429994, 3.8211503,
#                                                            1.3794082), 17.0140173
# Maratos   Nocedal & Wright (2006), Example 15.4           (1, 0), -1
# Rosenbrock on the unit disk, MathWorks fmincon example   (0.7864, 0.6177), 0.04567
PROBLEMS = [T.hs006, T.hs007, T.hs021, T.hs035, T.hs071, T.maratos, T.rosenbrock_disk]
# digits of the reference optimum as published: HS71 to 7-8 digits, the others exact or
# from the KKT system (see testing.py)
REF_TOL = {"HS71": 5e-7}


def _slsqp(p: T.TestProblem):
    return scipy_minimize(
        p.fun,
        p.x0,
        jac=p.jac,
        constraints=p.constraints,
        bounds=p.bounds,
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 1000},
    )


@pytest.mark.parametrize("backend", ["clarabel", "osqp"])
@pytest.mark.parametrize("make", PROBLEMS, ids=lambda f: f.__name__)
def test_reaches_known_optimum_and_agrees_with_slsqp(make, backend):
    p = make()
    res = minimize(
        p.fun,
        p.x0,
        jac=p.jac,
        constraints=p.constraints,
        bounds=p.bounds,
        options={"backend": backend},
    )
    assert res.status is Status.CONVERGED, res.message
    assert res.success
    assert res.kkt.max <= 1e-8
    tol = REF_TOL.get(p.name, 1e-6)
    np.testing.assert_allclose(res.x, p.x_star, atol=tol)
    assert abs(res.fun - p.f_star) <= tol * max(1.0, abs(p.f_star))
    ref = _slsqp(p)
    np.testing.assert_allclose(res.x, ref.x, atol=1e-6)
    assert abs(res.fun - ref.fun) <= 1e-6 * max(1.0, abs(ref.fun))


@pytest.mark.parametrize("make", [T.hs021, T.hs035, T.maratos], ids=lambda f: f.__name__)
def test_exact_hessian_converges_in_fewer_iterations_than_bfgs(make):
    """The PSD part of the exact Hessian of the Lagrangian gives Newton-SQP steps."""
    p = make()
    kw = dict(jac=p.jac, hess=p.hess, constraints=p.nonlinear_constraints(), bounds=p.bounds)
    exact = minimize(p.fun, p.x0, **kw, options={"hessian": "exact"})
    bfgs = minimize(p.fun, p.x0, **kw, options={"hessian": "bfgs"})
    assert exact.success and bfgs.success
    np.testing.assert_allclose(exact.x, p.x_star, atol=1e-7)
    assert exact.nit <= bfgs.nit


def test_second_order_correction_keeps_maratos_fast():
    """N&W Example 15.4 from a start on the circle: the merit rejects the full SQP steps
    near the solution (Maratos effect); with the second-order correction the solve takes
    no more iterations and ends at the optimum."""
    p = T.maratos(theta=0.3)
    kw = dict(jac=p.jac, hess=p.hess, constraints=p.nonlinear_constraints())
    with_soc = minimize(p.fun, p.x0, **kw, options={"hessian": "exact", "soc": True})
    without = minimize(p.fun, p.x0, **kw, options={"hessian": "exact", "soc": False})
    assert with_soc.success
    np.testing.assert_allclose(with_soc.x, [1.0, 0.0], atol=1e-8)
    assert with_soc.nit <= without.nit
    assert with_soc.nit <= 6


def test_cvxpy_and_direct_paths_give_the_same_iterates():
    """The DPP cvxpy model and the direct back-end path solve the same QP."""
    p = T.hs071()
    runs = [
        minimize(
            p.fun,
            p.x0,
            jac=p.jac,
            constraints=p.constraints,
            bounds=p.bounds,
            options={"path": path, "backend": "clarabel"},
        )
        for path in ("cvxpy", "direct")
    ]
    assert runs[0].nit == runs[1].nit
    np.testing.assert_allclose(runs[0].history.x, runs[1].history.x, atol=1e-8)
    np.testing.assert_allclose(runs[0].history.radius, runs[1].history.radius)


def test_result_behaves_like_optimize_result():
    p = T.hs035()
    res = minimize(p.fun, p.x0, jac=p.jac, constraints=p.constraints, bounds=p.bounds)
    for key in ("x", "fun", "success", "status", "message", "nit", "nfev", "njev"):
        assert key in res.keys()
        assert res[key] is not None
    assert int(res.status) == 0
    assert res.history.x.shape == (res.nit + 1, 3)
    assert res.nfev >= res.nit and res.njev >= 1
