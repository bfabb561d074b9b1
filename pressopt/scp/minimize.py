"""A scipy-compatible front to the SCP solver: :func:`minimize`.

``pressopt.minimize(fun, x0, jac=..., constraints=..., bounds=..., method="scp")`` takes
scipy's constraint forms (dicts with ``'eq'``/``'ineq'``, ``NonlinearConstraint``,
``LinearConstraint``) and bounds (``Bounds`` or ``(lo, hi)`` pairs) and returns an
:class:`~pressopt.scp.solver.SCPResult`, which has the fields of ``OptimizeResult`` (``x,
fun, success, status, message, nit, nfev, njev``) plus the multipliers, the KKT residual
and the iteration history. Derivatives must be exact (``jac`` callable or ``True``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from pressopt.errors import ModelError

from .._typing import Array

_OPTIONS = (
    "maxiter",
    "backend",
    "path",
    "radius",
    "x_scale",
    "max_rows",
    "soc",
    "hessian",
    "disp",
    "warm_start",
)


def _bounds(bounds: Any, n: int) -> tuple[Array, Array]:
    if bounds is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    if hasattr(bounds, "lb") and hasattr(bounds, "ub"):  # scipy.optimize.Bounds
        lb = np.broadcast_to(np.asarray(bounds.lb, float), (n,)).copy()
        ub = np.broadcast_to(np.asarray(bounds.ub, float), (n,)).copy()
        return lb, ub
    pairs = list(bounds)
    if len(pairs) != n:
        raise ModelError(f"bounds has {len(pairs)} pairs for {n} variables")
    lb = np.array([-np.inf if p[0] is None else float(p[0]) for p in pairs])
    ub = np.array([np.inf if p[1] is None else float(p[1]) for p in pairs])
    return lb, ub


def _constraint(con: Any, n: int, index: int) -> Any:
    """Convert one scipy constraint to a :class:`pressopt.scp.Constraint`."""
    from scipy.optimize import LinearConstraint, NonlinearConstraint

    from pressopt.scp.model import Constraint

    name = f"constraints[{index}]"
    if isinstance(con, dict):
        kind = con.get("type")
        if kind not in ("eq", "ineq"):
            raise ModelError(f"{name}: 'type' must be 'eq' or 'ineq', got {kind!r}")
        if not callable(con.get("fun")):
            raise ModelError(f"{name}: 'fun' must be callable")
        if not callable(con.get("jac")):
            raise ModelError(
                f"{name}: pressopt needs an exact 'jac' callable (no finite differences)"
            )
        args = tuple(con.get("args", ()))
        f, j = con["fun"], con["jac"]
        return Constraint(
            fun=lambda x: np.atleast_1d(np.asarray(f(x, *args), float)),
            jac=lambda x: np.atleast_2d(np.asarray(j(x, *args), float)),
            lb=0.0,
            ub=0.0 if kind == "eq" else np.inf,
            name=name,
        )
    if isinstance(con, NonlinearConstraint):
        if not callable(con.jac):
            raise ModelError(f"{name}: pressopt needs an exact jac callable (got {con.jac!r})")
        f, j, h = con.fun, con.jac, con.hess
        return Constraint(
            fun=lambda x: np.atleast_1d(np.asarray(f(x), float)),
            jac=lambda x: np.atleast_2d(np.asarray(j(x), float)),
            lb=np.asarray(con.lb, float),
            ub=np.asarray(con.ub, float),
            hess=(lambda x, v: np.asarray(h(x, v), float)) if callable(h) else None,
            name=name,
        )
    if isinstance(con, LinearConstraint):
        dense = con.A.toarray() if hasattr(con.A, "toarray") else con.A
        A = np.atleast_2d(np.asarray(dense, float))
        if A.shape[1] != n:
            raise ModelError(f"{name}: A has {A.shape[1]} columns for {n} variables")
        return Constraint(
            fun=lambda x: A @ x,
            jac=lambda x: A,
            lb=np.asarray(con.lb, float),
            ub=np.asarray(con.ub, float),
            hess=lambda x, v: np.zeros((n, n)),
            name=name,
        )
    raise ModelError(f"{name}: unknown constraint type {type(con).__name__}")


def minimize(
    fun: Callable[..., Any],
    x0: npt.ArrayLike,
    args: tuple = (),
    method: str = "scp",
    jac: Callable[..., Array] | bool | None = None,
    hess: Callable[..., Array] | None = None,
    bounds: Any = None,
    constraints: Any = (),
    tol: float | None = None,
    callback: Callable[[Array], object] | None = None,
    options: dict[str, Any] | None = None,
) -> Any:
    """Minimise a smooth function subject to smooth constraints by trust-region SCP.

    Parameters
    ----------
    fun : callable ``fun(x, *args) -> float`` (or ``(float, ndarray)`` with ``jac=True``)
        The objective; with ``jac=True`` it returns the value and the gradient together.
    x0 : array_like, shape (n,)
        Starting point (raveled); it need not be feasible.
    args : tuple
        Extra arguments passed to ``fun``, ``jac`` and ``hess``.
    method : {"scp"}
        The trust-region sequential convex programming method, the only one offered.
    jac : callable ``jac(x, *args) -> ndarray, shape (n,)`` or True
        Exact gradient; finite differences are not offered.
    hess : callable ``hess(x, *args) -> ndarray, shape (n, n)``, optional
        With it and a ``hess`` on every ``NonlinearConstraint``, the PSD part of the exact
        Hessian of the Lagrangian is the QP curvature (else damped BFGS).
    bounds : scipy.optimize.Bounds or sequence of (lo, hi), optional
        Bounds on the variables; ``None`` in a pair (or no bounds) is unbounded. A
        sequence has one pair per variable.
    constraints : dict, NonlinearConstraint, LinearConstraint or a sequence of them
        scipy's forms: a dict with ``'type'`` (``'eq'``: ``c(x) = 0``, ``'ineq'``:
        ``c(x) >= 0``), ``'fun'``, an exact ``'jac'`` and optional ``'args'``; a
        ``NonlinearConstraint`` with a callable ``jac`` (and optional ``hess``); a
        ``LinearConstraint``.
    tol : float, optional
        KKT tolerance (scaled), default 1e-8.
    callback : callable ``callback(x)``, optional
        Called with a copy of the iterate after each accepted step; its return value
        is ignored.
    options : dict, optional
        ``maxiter`` (200), ``backend`` ("clarabel" or "osqp"), ``path`` ("direct" or
        "cvxpy"), ``radius`` (1.0), ``x_scale``, ``max_rows`` (32), ``soc`` (True),
        ``hessian`` ("bfgs" or "exact"), ``warm_start`` (the result of a nearby problem:
        its curvature term starts the BFGS matrix).

    Returns
    -------
    SCPResult
        ``multipliers.constraints[i]`` belongs to ``constraints[i]``; the sign convention is
        ``L = f + sum lam c``: ``lam <= 0`` on an active ``'ineq'`` (``c(x) >= 0``).
    """
    from pressopt.scp.model import Problem, SmoothTerm
    from pressopt.scp.solver import solve

    if str(method).lower() != "scp":
        raise ValueError(f"unknown method {method!r}; pressopt.minimize offers 'scp'")
    opts = dict(options or {})
    unknown = sorted(set(opts) - set(_OPTIONS))
    if unknown:
        raise ValueError(f"unknown options {unknown}; allowed: {list(_OPTIONS)}")
    x0 = np.array(x0, dtype=float).ravel()
    n = x0.size
    if jac is True:
        cache: dict[str, Any] = {}

        def both(x: Array) -> tuple[float, Array]:
            if cache.get("x") is None or not np.array_equal(cache["x"], x):
                f, g = fun(x, *args)
                cache.update(x=x.copy(), f=f, g=g)
            return cache["f"], cache["g"]

        f_obj, g_obj = (lambda x: both(x)[0]), (lambda x: both(x)[1])
    elif callable(jac):
        f_obj, g_obj = (lambda x: fun(x, *args)), (lambda x: jac(x, *args))
    else:
        raise ModelError(
            f"pressopt.minimize needs exact derivatives: pass jac=callable or jac=True, not {jac!r}"
        )
    h_obj = (lambda x: hess(x, *args)) if callable(hess) else None
    lb, ub = _bounds(bounds, n)
    cons = (
        [constraints]
        if isinstance(constraints, dict) or not isinstance(constraints, Sequence)
        else list(constraints)
    )
    problem = Problem(n, lb=lb, ub=ub)
    problem.add_objective(SmoothTerm(f_obj, g_obj, h_obj, name="fun"))
    for i, c in enumerate(cons):
        problem.add_constraint(_constraint(c, n, i))
    hessian = opts.get("hessian")
    if hessian is None:
        exact = h_obj is not None and all(c.hess is not None for c in problem.constraints)
        hessian = "exact" if exact else "bfgs"
    return solve(
        problem,
        x0,
        backend=opts.get("backend", "clarabel"),
        path=opts.get("path", "direct"),
        tol=1e-8 if tol is None else float(tol),
        max_iter=int(opts.get("maxiter", 200)),
        radius=float(opts.get("radius", 1.0)),
        hessian=hessian,
        max_rows=int(opts.get("max_rows", 32)),
        soc=bool(opts.get("soc", True)),
        x_scale=opts.get("x_scale"),
        callback=callback,
        warm_start=opts.get("warm_start"),
    )
