"""Test problems with known optima from the literature, in scipy's form.

Used by the tests (``tests/scp``) and the benchmark (``benchmarks/bench_scp.py``). Each
problem cites its source and the known optimum. Derivatives are exact.

References
----------
HS : W. Hock and K. Schittkowski (1981), *Test Examples for Nonlinear Programming Codes*,
     Lecture Notes in Economics and Mathematical Systems 187, Springer.
NW : J. Nocedal and S. J. Wright (2006), *Numerical Optimization*, 2nd ed., Springer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._typing import Array


@dataclass(frozen=True)
class TestProblem:
    """A constrained NLP with its known optimum (scipy form)."""

    name: str
    source: str
    fun: Callable[[Array], float]
    jac: Callable[[Array], Array]
    x0: Array
    x_star: Array
    f_star: float
    constraints: list[Any] = field(default_factory=list)
    bounds: list[tuple[float | None, float | None]] | None = None
    hess: Callable[[Array], Array] | None = None
    con_hess: tuple[Callable[[Array, Array], Array], ...] | None = None

    def nonlinear_constraints(self) -> list[Any]:
        """The constraints as ``NonlinearConstraint`` with their Hessians (``con_hess``)."""
        from scipy.optimize import NonlinearConstraint

        out = []
        for con, h in zip(self.constraints, self.con_hess, strict=True):
            ub = 0.0 if con["type"] == "eq" else np.inf
            out.append(NonlinearConstraint(con["fun"], 0.0, ub, jac=con["jac"], hess=h))
        return out


def _zero_hess(n: int) -> Callable[[Array, Array], Array]:
    return lambda x, v: np.zeros((n, n))


def _eq(f: Callable, j: Callable) -> dict:
    return {"type": "eq", "fun": f, "jac": j}


def _ineq(f: Callable, j: Callable) -> dict:
    return {"type": "ineq", "fun": f, "jac": j}


def hs006() -> TestProblem:
    """HS6: min (1 - x1)^2 s.t. 10 (x2 - x1^2) = 0; x* = (1, 1), f* = 0 (HS p. 29)."""
    return TestProblem(
        "HS6",
        "Hock & Schittkowski (1981), problem 6",
        lambda x: (1 - x[0]) ** 2,
        lambda x: np.array([-2 * (1 - x[0]), 0.0]),
        np.array([-1.2, 1.0]),
        np.array([1.0, 1.0]),
        0.0,
        [
            _eq(
                lambda x: np.array([10 * (x[1] - x[0] ** 2)]),
                lambda x: np.array([[-20 * x[0], 10.0]]),
            )
        ],
    )


def hs007() -> TestProblem:
    """HS7: min ln(1 + x1^2) - x2 s.t. (1 + x1^2)^2 + x2^2 = 4; x* = (0, sqrt 3), f* = -sqrt 3."""
    return TestProblem(
        "HS7",
        "Hock & Schittkowski (1981), problem 7",
        lambda x: np.log1p(x[0] ** 2) - x[1],
        lambda x: np.array([2 * x[0] / (1 + x[0] ** 2), -1.0]),
        np.array([2.0, 2.0]),
        np.array([0.0, np.sqrt(3.0)]),
        -np.sqrt(3.0),
        [
            _eq(
                lambda x: np.array([(1 + x[0] ** 2) ** 2 + x[1] ** 2 - 4]),
                lambda x: np.array([[4 * x[0] * (1 + x[0] ** 2), 2 * x[1]]]),
            )
        ],
    )


def hs021() -> TestProblem:
    """HS21: min 0.01 x1^2 + x2^2 - 100 s.t. 10 x1 - x2 >= 10, 2 <= x1 <= 50, |x2| <= 50.

    x* = (2, 0), f* = -99.96; the start (-1, -1) violates the bounds.
    """
    return TestProblem(
        "HS21",
        "Hock & Schittkowski (1981), problem 21",
        lambda x: 0.01 * x[0] ** 2 + x[1] ** 2 - 100,
        lambda x: np.array([0.02 * x[0], 2 * x[1]]),
        np.array([-1.0, -1.0]),
        np.array([2.0, 0.0]),
        -99.96,
        [_ineq(lambda x: np.array([10 * x[0] - x[1] - 10]), lambda x: np.array([[10.0, -1.0]]))],
        [(2.0, 50.0), (-50.0, 50.0)],
        hess=lambda x: np.diag([0.02, 2.0]),
        con_hess=(_zero_hess(2),),
    )


def hs035() -> TestProblem:
    """HS35 (Beale): convex QP; x* = (4/3, 7/9, 4/9), f* = 1/9."""
    H = np.array([[4.0, 2.0, 2.0], [2.0, 4.0, 0.0], [2.0, 0.0, 2.0]])
    c = np.array([-8.0, -6.0, -4.0])
    return TestProblem(
        "HS35",
        "Hock & Schittkowski (1981), problem 35",
        lambda x: 9 + c @ x + 0.5 * x @ H @ x,
        lambda x: c + H @ x,
        np.array([0.5, 0.5, 0.5]),
        np.array([4 / 3, 7 / 9, 4 / 9]),
        1 / 9,
        [
            _ineq(
                lambda x: np.array([3 - x[0] - x[1] - 2 * x[2]]),
                lambda x: np.array([[-1.0, -1.0, -2.0]]),
            )
        ],
        [(0.0, None)] * 3,
        hess=lambda x: H,
        con_hess=(_zero_hess(3),),
    )


def hs071() -> TestProblem:
    """HS71: x1 x4 (x1 + x2 + x3) + x3, prod x >= 25, sum x^2 = 40, 1 <= x <= 5.

    x* = (1, 4.7429994, 3.8211503, 1.3794082), f* = 17.0140173.
    """
    return TestProblem(
        "HS71",
        "Hock & Schittkowski (1981), problem 71",
        lambda x: x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2],
        lambda x: np.array(
            [
                x[3] * (2 * x[0] + x[1] + x[2]),
                x[0] * x[3],
                x[0] * x[3] + 1,
                x[0] * (x[0] + x[1] + x[2]),
            ]
        ),
        np.array([1.0, 5.0, 5.0, 1.0]),
        np.array([1.0, 4.7429994, 3.8211503, 1.3794082]),
        17.0140173,
        [
            _ineq(
                lambda x: np.array([np.prod(x) - 25.0]),
                lambda x: np.array(
                    [
                        [
                            x[1] * x[2] * x[3],
                            x[0] * x[2] * x[3],
                            x[0] * x[1] * x[3],
                            x[0] * x[1] * x[2],
                        ]
                    ]
                ),
            ),
            _eq(lambda x: np.array([x @ x - 40.0]), lambda x: 2 * x[None, :]),
        ],
        [(1.0, 5.0)] * 4,
    )


def maratos(theta: float = 0.8) -> TestProblem:
    """N&W Example 15.4 (Maratos): min 2(x1^2 + x2^2 - 1) - x1 s.t. x1^2 + x2^2 = 1.

    x* = (1, 0), f* = -1; started on the circle at angle ``theta`` [rad].
    """
    return TestProblem(
        "Maratos",
        "Nocedal & Wright (2006), Example 15.4",
        lambda x: 2 * (x @ x - 1) - x[0],
        lambda x: 4 * x - np.array([1.0, 0.0]),
        np.array([np.cos(theta), np.sin(theta)]),
        np.array([1.0, 0.0]),
        -1.0,
        [_eq(lambda x: np.array([x @ x - 1.0]), lambda x: 2 * x[None, :])],
        hess=lambda x: 4 * np.eye(2),
        con_hess=(lambda x, v: 2 * v[0] * np.eye(2),),
    )


def rosenbrock_disk() -> TestProblem:
    """Rosenbrock in the unit disk (MathWorks fmincon example, "Solve a Constrained Nonlinear
    Problem"): x* = (0.7864, 0.6177), f* = 0.04567 to the 4-5 digits quoted there; the
    digits below are from the KKT system solved to 1e-14.
    """
    return TestProblem(
        "Rosenbrock-disk",
        "MathWorks, Optimization Toolbox: fmincon on the unit disk",
        lambda x: 100 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2,
        lambda x: np.array(
            [-400 * x[0] * (x[1] - x[0] ** 2) - 2 * (1 - x[0]), 200 * (x[1] - x[0] ** 2)]
        ),
        np.array([0.0, 0.0]),
        np.array([0.78641515, 0.61769831]),
        0.04567481,
        [_ineq(lambda x: np.array([1 - x @ x]), lambda x: -2 * x[None, :])],
    )


LITERATURE = (hs006, hs007, hs021, hs035, hs071, maratos, rosenbrock_disk)


# --------------------------------------------------------------------------- minimax signals
def chebyshev_signal(n: int = 4, m: int = 360, periodic: bool = True) -> Any:
    """``s(x, t) = u^n + sum_{i<n} x_i u^i`` with ``u = cos t`` (periodic) or ``u = t``.

    ``min_x max |s|`` is the Chebyshev problem: the optimum is ``2^(1-n)``, at the
    coefficients of ``2^(1-n) T_n(u)`` (Chebyshev alternation theorem; e.g. Rivlin (1974),
    *The Chebyshev Polynomials*, Wiley, Thm. 2.1). The periodic grid is offset by half a
    step so that no extremum lies on a grid point.
    """
    from pressopt.scp.signals import Signal

    def horner(c: Array, u: Array) -> Array:  # sum_i c_i u^i (lean np.polynomial.polyval)
        out = np.full_like(u, c[-1])
        for ci in c[-2::-1]:
            out *= u
            out += ci
        return out

    def coef(x: Array) -> Array:
        return np.concatenate([x, [1.0]])

    k1, k2 = np.arange(1.0, n + 1), np.arange(2.0, n + 1) * np.arange(1.0, n)

    def der1(x: Array) -> Array:
        return coef(x)[1:] * k1

    def der2(x: Array) -> Array:
        return coef(x)[2:] * k2

    powers = np.arange(n)
    if periodic:
        grid = (np.arange(m) + 0.5) * (2 * np.pi / m)

        def fun(x: Array, t: Array) -> Array:
            return horner(coef(x), np.cos(t))

        def jac(x: Array, t: Array) -> Array:
            return np.cos(t)[:, None] ** powers

        def dt(x: Array, t: Array) -> Array:
            return horner(der1(x), np.cos(t)) * -np.sin(t)

        def d2t(x: Array, t: Array) -> Array:
            u = np.cos(t)
            return horner(der2(x), u) * (1.0 - u * u) - horner(der1(x), u) * u

        return Signal(fun, jac, grid, dt=dt, d2t=d2t, period=2 * np.pi, name=f"cheb{n}")
    grid = np.linspace(-1.0, 1.0, m)
    return Signal(
        lambda x, t: horner(coef(x), t),
        lambda x, t: t[:, None] ** powers,
        grid,
        dt=lambda x, t: horner(der1(x), t),
        d2t=lambda x, t: horner(der2(x), t),
        name=f"cheb{n}-interval",
    )


def chebyshev_optimum(n: int = 4) -> tuple[Array, float]:
    """Coefficients ``x*`` (n,) of ``2^(1-n) T_n`` below the leading term, and ``2^(1-n)``."""
    c = np.polynomial.chebyshev.cheb2poly(np.eye(n + 1)[n]) / 2 ** (n - 1)
    return c[:n], 2.0 ** (1 - n)
